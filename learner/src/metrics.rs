//! The metrics row written every iteration, and `metrics.csv` (docs/algorithms.md Section 7).
//!
//! Deterministic columns are bit-identical for a seed whatever the number of actors;
//! diagnostic columns (timings, fault counters) are not. Floats are written in Rust's
//! shortest round-trip form, so two runs can be compared as text.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::Path;

pub use crate::exploration::ExplorationMetrics;

/// The deterministic part of a row.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrainMetrics {
    pub iteration: u64,
    pub env_steps: u64,
    pub return_mean: f64,
    pub disc_return_mean: f64,
    pub ep_len_mean: f64,
    pub episodes: u64,
    pub entropy: f64,
    pub kl: f64,
    pub kl_dual: f64,
    pub entropy_drop: f64,
    pub eta: f64,
    pub omega: f64,
    pub step_scale: f64,
    pub line_search_ok: bool,
    pub eta_floored: bool,
    pub cg_residual: f64,
    /// Updates rejected so far because something in them was not finite.
    pub non_finite_updates: u64,
    /// The exploration model's figures, when the run has one ([`EXPLORATION_COLUMNS`]).
    pub exploration: Option<ExplorationMetrics>,
}

/// The machine-dependent part of a row.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Diagnostics {
    pub wall_s: f64,
    pub sample_s: f64,
    pub update_s: f64,
    pub steps_per_s: f64,
    pub actor_restarts: u64,
    pub rejected_batches: u64,
    pub slot_retries: u64,
    /// Seconds the exploration model took, in runs that have one.
    pub explore_s: Option<f64>,
}

/// The deterministic columns, in order.
pub const DETERMINISTIC_COLUMNS: [&str; 17] = [
    "iteration",
    "env_steps",
    "rollout/return_mean",
    "rollout/disc_return_mean",
    "rollout/ep_len_mean",
    "rollout/episodes",
    "policy/entropy",
    "train/kl",
    "train/kl_dual",
    "train/entropy_drop",
    "train/eta",
    "train/omega",
    "train/step_scale",
    "train/line_search_ok",
    "train/eta_floored",
    "train/cg_residual",
    "train/non_finite_updates",
];

/// The deterministic columns a run with an exploration model adds, after the others.
pub const EXPLORATION_COLUMNS: [&str; 5] = [
    "explore/bonus_mean",
    "explore/bonus_max",
    "explore/nodes",
    "explore/bytes",
    "explore/refused",
];

/// The diagnostic column a run with an exploration model adds, after the others.
pub const EXPLORATION_TIME_COLUMN: &str = "time/explore_s";

/// The diagnostic columns, in order, after the deterministic ones.
pub const DIAGNOSTIC_COLUMNS: [&str; 7] = [
    "wall_s",
    "time/sample_s",
    "time/update_s",
    "time/sps",
    "actors/restarts",
    "actors/rejected_batches",
    "actors/slot_retries",
];

impl TrainMetrics {
    pub fn values(&self) -> Vec<String> {
        let b = |v: bool| u8::from(v).to_string();
        vec![
            self.iteration.to_string(),
            self.env_steps.to_string(),
            self.return_mean.to_string(),
            self.disc_return_mean.to_string(),
            self.ep_len_mean.to_string(),
            self.episodes.to_string(),
            self.entropy.to_string(),
            self.kl.to_string(),
            self.kl_dual.to_string(),
            self.entropy_drop.to_string(),
            self.eta.to_string(),
            self.omega.to_string(),
            self.step_scale.to_string(),
            b(self.line_search_ok),
            b(self.eta_floored),
            self.cg_residual.to_string(),
            self.non_finite_updates.to_string(),
        ]
    }

    /// The exploration columns' values, if the row has them.
    pub fn exploration_values(&self) -> Option<Vec<String>> {
        self.exploration.map(|e| {
            vec![
                e.bonus_mean.to_string(),
                e.bonus_max.to_string(),
                e.nodes.to_string(),
                e.bytes.to_string(),
                e.refused.to_string(),
            ]
        })
    }
}

impl Diagnostics {
    pub fn values(&self) -> Vec<String> {
        vec![
            format!("{:.4}", self.wall_s),
            format!("{:.4}", self.sample_s),
            format!("{:.4}", self.update_s),
            format!("{:.1}", self.steps_per_s),
            self.actor_restarts.to_string(),
            self.rejected_batches.to_string(),
            self.slot_retries.to_string(),
        ]
    }
}

/// The columns of a run, in order: the deterministic ones (with the exploration columns
/// when `exploring`), then the diagnostic ones.
pub fn header(exploring: bool) -> Vec<&'static str> {
    let mut columns: Vec<&str> = DETERMINISTIC_COLUMNS.to_vec();
    if exploring {
        columns.extend(EXPLORATION_COLUMNS);
    }
    columns.extend(DIAGNOSTIC_COLUMNS);
    if exploring {
        columns.push(EXPLORATION_TIME_COLUMN);
    }
    columns
}

/// Appends rows to `metrics.csv`, writing the header when the file is new.
pub struct MetricsWriter {
    out: BufWriter<File>,
}

impl MetricsWriter {
    /// Opens `path` for appending; a new file gets the header of [`header`].
    pub fn open(path: &Path, exploring: bool) -> std::io::Result<Self> {
        let fresh = !path.exists() || std::fs::metadata(path)?.len() == 0;
        let file = OpenOptions::new().create(true).append(true).open(path)?;
        let mut out = BufWriter::new(file);
        if fresh {
            writeln!(out, "{}", header(exploring).join(","))?;
            out.flush()?;
        }
        Ok(Self { out })
    }

    /// Writes one row and flushes it, so that a crash loses at most the current iteration.
    pub fn write(
        &mut self,
        train: &TrainMetrics,
        diagnostics: &Diagnostics,
    ) -> std::io::Result<()> {
        let mut row = train.values();
        row.extend(train.exploration_values().unwrap_or_default());
        row.extend(diagnostics.values());
        row.extend(diagnostics.explore_s.map(|s| format!("{s:.4}")));
        writeln!(self.out, "{}", row.join(","))?;
        self.out.flush()
    }
}

/// One iteration as the learner reports it to whoever watches (`learner --progress json`
/// prints one per line; the launcher turns them into its progress bar).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ProgressLine {
    pub iteration: u64,
    pub iterations: u64,
    pub env_steps: u64,
    pub return_mean: f64,
    pub disc_return_mean: f64,
    pub entropy: f64,
    pub kl: f64,
    pub steps_per_s: f64,
    pub seconds: f64,
}

impl ProgressLine {
    pub fn new(row: &TrainMetrics, d: &Diagnostics, iterations: u64) -> Self {
        Self {
            iteration: row.iteration,
            iterations,
            env_steps: row.env_steps,
            return_mean: row.return_mean,
            disc_return_mean: row.disc_return_mean,
            entropy: row.entropy,
            kl: row.kl,
            steps_per_s: d.steps_per_s,
            seconds: d.sample_s + d.update_s,
        }
    }

    /// The iteration a line of the `text` form reports; `None` for any other line.
    pub fn iteration_of_text(line: &str) -> Option<u64> {
        line.strip_prefix("iter ")?
            .split_whitespace()
            .next()?
            .parse()
            .ok()
    }

    /// The plain one-line form, for logs and pipes.
    pub fn text(&self) -> String {
        format!(
            "iter {:>4}  steps {:>9}  return {:>9.4}  disc {:>8.4}  entropy {:.4}  kl {:.5}  {:.2}s",
            self.iteration,
            self.env_steps,
            self.return_mean,
            self.disc_return_mean,
            self.entropy,
            self.kl,
            self.seconds
        )
    }
}

#[cfg(test)]
mod tests {
    use super::ProgressLine;

    #[test]
    fn the_text_line_gives_back_its_iteration_and_other_lines_none() {
        for iteration in [0, 7, 999, 12_345] {
            let line = ProgressLine {
                iteration,
                iterations: 20_000,
                env_steps: 5000 * iteration,
                return_mean: -1.5,
                disc_return_mean: 0.25,
                entropy: 1.2,
                kl: 0.004,
                steps_per_s: 1e5,
                seconds: 0.3,
            };
            assert_eq!(
                ProgressLine::iteration_of_text(&line.text()),
                Some(iteration)
            );
        }
        for other in [
            "",
            "iter",
            "iter x  steps 5",
            "resumed from iter 5",
            " iter 5",
        ] {
            assert_eq!(ProgressLine::iteration_of_text(other), None, "{other:?}");
        }
    }
}
