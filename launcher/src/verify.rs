//! `launcher verify RUN_DIR...`: a finished run re-run from its own resolved `config.toml`,
//! in one process, and its deterministic metrics compared with the recorded ones, value for
//! value. Metrics are written in Rust's shortest round-trip form, so equal text is equal
//! bits. This is how a reader checks a committed result, and how a refactoring shows that it
//! changed no result.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use learner::metrics::{DETERMINISTIC_COLUMNS, EXPLORATION_COLUMNS};

use crate::config::{ConfigError, RunConfig};
use crate::run::train_in_process_until;

/// The first deterministic value that differs.
#[derive(Clone, Debug, PartialEq)]
pub struct Difference {
    pub iteration: usize,
    pub column: String,
    pub recorded: String,
    pub now: String,
}

/// What a re-run showed.
#[derive(Clone, Debug, PartialEq)]
pub struct Verdict {
    pub run: PathBuf,
    /// Iterations re-run and compared.
    pub iterations: usize,
    /// Deterministic columns both files hold.
    pub columns: usize,
    pub difference: Option<Difference>,
}

impl Verdict {
    pub fn summary(&self) -> String {
        match &self.difference {
            None => format!(
                "{}: {} iterations x {} deterministic columns identical",
                self.run.display(),
                self.iterations,
                self.columns
            ),
            Some(d) => format!(
                "{}: differs at iteration {}, `{}`: recorded {}, now {}",
                self.run.display(),
                d.iteration,
                d.column,
                d.recorded,
                d.now
            ),
        }
    }
}

/// A run's metrics as text (`metrics.csv`, or a sweep's `metrics.csv.gz`).
pub(crate) fn metrics_text(dir: &Path) -> Result<String, ConfigError> {
    let plain = dir.join("metrics.csv");
    let path = if plain.exists() {
        plain
    } else {
        dir.join("metrics.csv.gz")
    };
    if !path.exists() {
        return Err(ConfigError(format!(
            "{}: not a finished run (no metrics.csv or metrics.csv.gz)",
            dir.display()
        )));
    }
    crate::report::read_text(&path).map_err(ConfigError)
}

/// The deterministic columns of a metrics text: (names, rows of values), in the order of
/// [`DETERMINISTIC_COLUMNS`] and [`EXPLORATION_COLUMNS`], for the columns the header holds.
fn deterministic(text: &str) -> (Vec<String>, Vec<Vec<String>>) {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let picked: Vec<(usize, &str)> = DETERMINISTIC_COLUMNS
        .iter()
        .chain(&EXPLORATION_COLUMNS)
        .filter_map(|c| header.iter().position(|h| h == c).map(|i| (i, *c)))
        .collect();
    let rows = lines
        .map(|l| {
            let values: Vec<&str> = l.split(',').collect();
            picked
                .iter()
                .map(|(i, _)| values.get(*i).copied().unwrap_or("").to_string())
                .collect()
        })
        .collect();
    (picked.iter().map(|(_, c)| c.to_string()).collect(), rows)
}

/// Compares two metrics texts over their first `iterations` rows, in the columns both hold.
pub fn compare(recorded: &str, now: &str, iterations: usize) -> (usize, Option<Difference>) {
    let (rec_cols, rec_rows) = deterministic(recorded);
    let (now_cols, now_rows) = deterministic(now);
    let shared: Vec<(usize, usize, &String)> = rec_cols
        .iter()
        .enumerate()
        .filter_map(|(i, c)| now_cols.iter().position(|n| n == c).map(|j| (i, j, c)))
        .collect();
    for row in 0..iterations {
        let (Some(r), Some(n)) = (rec_rows.get(row), now_rows.get(row)) else {
            let missing = |rows: &Vec<Vec<String>>| {
                if rows.get(row).is_some() {
                    "a row".to_string()
                } else {
                    "no row".to_string()
                }
            };
            return (
                shared.len(),
                Some(Difference {
                    iteration: row,
                    column: "(row)".into(),
                    recorded: missing(&rec_rows),
                    now: missing(&now_rows),
                }),
            );
        };
        for &(i, j, column) in &shared {
            if r[i] != n[j] {
                return (
                    shared.len(),
                    Some(Difference {
                        iteration: row,
                        column: column.clone(),
                        recorded: r[i].clone(),
                        now: n[j].clone(),
                    }),
                );
            }
        }
    }
    (shared.len(), None)
}

/// Re-runs the finished run in `dir` for `iterations` iterations (default: as many as it
/// recorded) into `scratch` (which must not exist), and compares.
pub fn verify(
    dir: &Path,
    iterations: Option<u64>,
    scratch: &Path,
    threads: usize,
    stop: &AtomicBool,
) -> crate::Result<Verdict> {
    let recorded = metrics_text(dir)?;
    let path = dir.join("config.toml");
    let text = std::fs::read_to_string(&path)
        .map_err(|e| ConfigError(format!("{}: {e}", path.display())))?;
    let mut config: RunConfig = toml::from_str(&text)
        .map_err(|e| ConfigError(format!("{}: {}", path.display(), e.message().trim())))?;
    let rows = recorded.lines().count().saturating_sub(1) as u64;
    let iterations = iterations.unwrap_or(rows).min(rows);
    if iterations == 0 {
        return Err(ConfigError(format!("{}: no iterations recorded", dir.display())).into());
    }
    config.run.iterations = iterations;
    crate::run::create_run_dir(scratch, &config)?;
    train_in_process_until(&config, scratch, threads, false, stop, |_, _| {})?;
    let now = std::fs::read_to_string(scratch.join("metrics.csv"))?;
    let (columns, difference) = compare(&recorded, &now, iterations as usize);
    Ok(Verdict {
        run: dir.to_path_buf(),
        iterations: iterations as usize,
        columns,
        difference,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEAD: &str = "iteration,env_steps,wall_s,rollout/return_mean";

    #[test]
    fn only_deterministic_columns_are_compared_and_the_first_difference_is_named() {
        let recorded = format!("{HEAD}\n0,10,1.5,0.25\n1,20,3.0,0.5\n");
        // Other timings, same metrics: identical.
        let same = format!("{HEAD}\n0,10,9.9,0.25\n1,20,7.0,0.5\n");
        assert_eq!(compare(&recorded, &same, 2), (3, None));
        let other = format!("{HEAD}\n0,10,1.5,0.25\n1,20,3.0,0.50000001\n");
        let (_, d) = compare(&recorded, &other, 2);
        let d = d.expect("a difference");
        assert_eq!((d.iteration, d.column.as_str()), (1, "rollout/return_mean"));
        // Only the first row asked for: the second does not count.
        assert_eq!(compare(&recorded, &other, 1).1, None);
        // A missing row is a difference.
        let short = format!("{HEAD}\n0,10,1.5,0.25\n");
        assert_eq!(compare(&recorded, &short, 2).1.unwrap().column, "(row)");
    }

    #[test]
    fn a_column_one_side_lacks_is_left_out() {
        let old = "iteration,env_steps\n0,10\n";
        let new = "iteration,env_steps,train/non_finite_updates\n0,10,0\n";
        assert_eq!(compare(old, new, 1), (2, None));
    }
}
