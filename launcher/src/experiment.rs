//! Experiments as files (`configs/experiments/*.toml`): a grid of envs x algorithms x
//! variants (named override sets, or the cross product of `[axes]`) x seeds, the metrics
//! the table reports, what the figure plots, and the thesis' own numbers for that table.
//!
//! ```toml
//! title = "Table 3.1: ..."
//! seeds = 10
//! iterations = 600
//! envs = ["fvrs-5-5-full", "fvrs-5-5-noise"]
//! algos = ["cops-cg", "trpo"]
//! sets = ["sampling.steps_per_iteration=5000"]   # every run (optional)
//! keep_checkpoint = true                          # keep finished runs' final checkpoints,
//!                                                 # for longer runs to continue (optional)
//! [[variants]]                                    # optional, or [axes] "key" = [values]
//! name = "with-baseline"
//! sets = ['algorithm.baseline="compatible"']
//! iterations = 300                                # shorter than the rest (optional), e.g.
//!                                                 # a reference run of another experiment
//! [[metrics]]
//! name = "rollout/disc_return_mean"
//! label = "discounted return"
//! best = "max"                                    # or "none"; `above = x` counts seeds > x
//! at = [50, 100, 250]                             # the course of the run (optional): means
//! window = 100                                    # there, over the last 100 iterations,
//! first_above = 0.0                               # and when each seed first passes 0
//! [figure]
//! metrics = ["rollout/disc_return_mean", "policy/entropy"]
//! symlog = false                                  # returns: log below 0, linear above
//! return_floor = -12.0                            # returns' axis starts there (optional)
//! panels = "env"                                  # or "env-variant": a panel per variant
//! rows = ["cops-cg/with-baseline"]                # only these rows' curves (optional)
//! smooth = 20                                     # each run's mean over 20 iterations
//!                                                 # before the band over seeds (optional)
//! thesis_runs = 10                                # runs behind the thesis' values
//!                                                 # (optional; default `seeds`)
//! [thesis."cops-cg"."fvrs-5-5-full"]               # row, env
//! "rollout/disc_return_mean" = [2.14, 0.08]       # mean, std
//! ```
//!
//! A row of the table is the algorithm, or `algorithm/variant` when there are variants.

use std::collections::BTreeMap;

use serde::Deserialize;

use crate::config::ConfigError;

/// The experiments shipped with the crate, by name (compiled in, so they work anywhere).
pub const BUILTIN_EXPERIMENTS: [(&str, &str); 34] = [
    (
        "table-3.1",
        include_str!("../../configs/experiments/table-3.1.toml"),
    ),
    (
        "table-3.2",
        include_str!("../../configs/experiments/table-3.2.toml"),
    ),
    (
        "table-3.3",
        include_str!("../../configs/experiments/table-3.3.toml"),
    ),
    (
        "figure-3.2",
        include_str!("../../configs/experiments/figure-3.2.toml"),
    ),
    (
        "figure-3.7",
        include_str!("../../configs/experiments/figure-3.7.toml"),
    ),
    (
        "table-4.1",
        include_str!("../../configs/experiments/table-4.1.toml"),
    ),
    (
        "table-4.2",
        include_str!("../../configs/experiments/table-4.2.toml"),
    ),
    (
        "figure-4.4",
        include_str!("../../configs/experiments/figure-4.4.toml"),
    ),
    (
        "pocman-levers",
        include_str!("../../configs/experiments/pocman-levers.toml"),
    ),
    (
        "pocman-long",
        include_str!("../../configs/experiments/pocman-long.toml"),
    ),
    (
        "pocman-4000",
        include_str!("../../configs/experiments/pocman-4000.toml"),
    ),
    (
        "pocman-combined",
        include_str!("../../configs/experiments/pocman-combined.toml"),
    ),
    (
        "explore-c",
        include_str!("../../configs/experiments/explore-c.toml"),
    ),
    (
        "grid-search",
        include_str!("../../configs/experiments/grid-search.toml"),
    ),
    (
        "grid-floors",
        include_str!("../../configs/experiments/grid-floors.toml"),
    ),
    (
        "discount-from",
        include_str!("../../configs/experiments/discount-from.toml"),
    ),
    (
        "spec-choices",
        include_str!("../../configs/experiments/spec-choices.toml"),
    ),
    (
        "cops-longer",
        include_str!("../../configs/experiments/cops-longer.toml"),
    ),
    (
        "sensor-range",
        include_str!("../../configs/experiments/sensor-range.toml"),
    ),
    (
        "rejected-steps",
        include_str!("../../configs/experiments/rejected-steps.toml"),
    ),
    (
        "cg-damping",
        include_str!("../../configs/experiments/cg-damping.toml"),
    ),
    (
        "gd-settings",
        include_str!("../../configs/experiments/gd-settings.toml"),
    ),
    (
        "kappa-noise",
        include_str!("../../configs/experiments/kappa-noise.toml"),
    ),
    (
        "pocman-cops",
        include_str!("../../configs/experiments/pocman-cops.toml"),
    ),
    (
        "cops-probes",
        include_str!("../../configs/experiments/cops-probes.toml"),
    ),
    (
        "edge-rule",
        include_str!("../../configs/experiments/edge-rule.toml"),
    ),
    (
        "trpo-step",
        include_str!("../../configs/experiments/trpo-step.toml"),
    ),
    (
        "trpo-baseline",
        include_str!("../../configs/experiments/trpo-baseline.toml"),
    ),
    (
        "penalty-scale",
        include_str!("../../configs/experiments/penalty-scale.toml"),
    ),
    (
        "grid-search-p10",
        include_str!("../../configs/experiments/grid-search-p10.toml"),
    ),
    (
        "table-3.1-p100",
        include_str!("../../configs/experiments/table-3.1-p100.toml"),
    ),
    (
        "table-3.2-p100",
        include_str!("../../configs/experiments/table-3.2-p100.toml"),
    ),
    (
        "table-3.3-p100",
        include_str!("../../configs/experiments/table-3.3-p100.toml"),
    ),
    (
        "figure-3.2-p100",
        include_str!("../../configs/experiments/figure-3.2-p100.toml"),
    ),
];

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Best {
    /// The highest mean is best.
    Max,
    /// Nothing is marked.
    #[default]
    None,
}

#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetricSpec {
    /// A column of metrics.csv.
    pub name: String,
    #[serde(default)]
    pub label: Option<String>,
    #[serde(default)]
    pub best: Best,
    /// Also count the seeds whose final value is above this.
    #[serde(default)]
    pub above: Option<f64>,
    /// The course of the run, in a table of its own per env: the mean over seeds at these
    /// iterations (0-based),
    #[serde(default)]
    pub at: Vec<u64>,
    /// each seed's mean over its last `window` iterations (mean +- std over seeds),
    #[serde(default)]
    pub window: Option<u64>,
    /// and the first iteration at which a seed's value is above this (the range over seeds).
    #[serde(default)]
    pub first_above: Option<f64>,
}

impl MetricSpec {
    pub fn label(&self) -> &str {
        self.label.as_deref().unwrap_or(&self.name)
    }

    /// Whether the table follows the runs' course (`at`, `window` or `first_above`).
    pub fn follows_course(&self) -> bool {
        !self.at.is_empty() || self.window.is_some() || self.first_above.is_some()
    }
}

#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Variant {
    pub name: String,
    #[serde(default)]
    pub sets: Vec<String>,
    /// The algorithms this variant runs; absent, all of the experiment's (a setting only
    /// COPS reads need not cost a TRPO run that would only repeat another).
    #[serde(default)]
    pub algos: Option<Vec<String>>,
    /// Fewer iterations than the experiment's: a reference finished elsewhere at its own
    /// length (copied, not rerun) beside longer runs, in one table and figure.
    #[serde(default)]
    pub iterations: Option<u64>,
}

impl Variant {
    /// Whether `algo` runs in this variant.
    pub fn runs(&self, algo: &str) -> bool {
        self.algos
            .as_ref()
            .is_none_or(|algos| algos.iter().any(|a| a == algo))
    }
}

/// How a figure splits the runs into panels.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Panels {
    /// One panel per env, a curve per row (algorithm and variant).
    #[default]
    Env,
    /// A grid: one line of panels per env, one panel per variant in it, a curve per
    /// algorithm (the thesis' Figure 3.7 splits its baselines so).
    EnvVariant,
}

#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FigureSpec {
    #[serde(default)]
    pub metrics: Vec<String>,
    #[serde(default)]
    pub panels: Panels,
    /// Returns on the thesis' Figure 3.7 axis: a log scale below 0, a linear one above.
    #[serde(default)]
    pub symlog: bool,
    /// The return panels' y axis starts here; curves below it run along the bottom edge
    /// (the table has their values).
    #[serde(default)]
    pub return_floor: Option<f64>,
    /// Only these rows get a curve, each in its own colour still; absent, every row (the
    /// table has them all either way).
    #[serde(default)]
    pub rows: Option<Vec<String>>,
    /// Each run's curve as its mean over the last `smooth` iterations before the band is
    /// taken over the seeds, so that the band shows the seeds' spread rather than each
    /// iteration's sampling noise. Absent or 1: every iteration as it is.
    #[serde(default)]
    pub smooth: Option<usize>,
}

#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Experiment {
    pub title: String,
    /// The set of base configs the runs compose from instead of `configs/<env>.toml`:
    /// `"p100"` (`configs/p100/`, the FVRS configs under the penalty of -100).
    #[serde(default)]
    pub base: Option<String>,
    pub seeds: u64,
    pub iterations: u64,
    pub envs: Vec<String>,
    pub algos: Vec<String>,
    #[serde(default)]
    pub sets: Vec<String>,
    #[serde(default)]
    pub variants: Vec<Variant>,
    /// Variants as the cross product of these keys' values (`key=value` overrides).
    #[serde(default)]
    pub axes: BTreeMap<String, Vec<toml::Value>>,
    pub metrics: Vec<MetricSpec>,
    #[serde(default)]
    pub figure: FigureSpec,
    /// Keep each finished run's final checkpoint (`checkpoints/` beside its metrics; 0.4 MB
    /// for Pocman's CNN with its value network), so that a longer experiment with the same
    /// config continues the run instead of running it again from the start.
    #[serde(default)]
    pub keep_checkpoint: bool,
    /// How many runs the thesis averaged its values over (its Tables 3.1-3.3: 10), for
    /// Welch's p against them; without it, the experiment's own `seeds`. A probe of 5 seeds
    /// against a 10-run table needs it, or its p comes out too large.
    #[serde(default)]
    pub thesis_runs: Option<u64>,
    /// row -> env -> metric -> [mean, std]
    #[serde(default)]
    pub thesis: BTreeMap<String, BTreeMap<String, BTreeMap<String, [f64; 2]>>>,
}

/// One run of the grid.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct Cell {
    pub env: String,
    pub algo: String,
    /// The variant's name ("" without variants).
    pub variant: String,
    pub seed: u64,
}

impl Cell {
    /// The table row.
    pub fn row(&self) -> String {
        if self.variant.is_empty() {
            self.algo.clone()
        } else {
            format!("{}/{}", self.algo, self.variant)
        }
    }

    /// A name usable as a directory: `env__row__s<seed>` with `/` replaced.
    pub fn dir_name(&self) -> String {
        format!(
            "{}__{}__s{}",
            self.env,
            self.row().replace(['/', ' ', '"', '='], "_"),
            self.seed
        )
    }
}

fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => format!("\"{s}\""),
        other => other.to_string(),
    }
}

impl Experiment {
    /// A built-in experiment by name, or a file.
    pub fn load(name_or_path: &str) -> Result<Self, ConfigError> {
        let (origin, text) = match BUILTIN_EXPERIMENTS.iter().find(|(n, _)| *n == name_or_path) {
            Some((name, text)) => (format!("configs/experiments/{name}.toml"), text.to_string()),
            None => {
                let text = std::fs::read_to_string(name_or_path).map_err(|e| {
                    let names: Vec<&str> = BUILTIN_EXPERIMENTS.iter().map(|(n, _)| *n).collect();
                    ConfigError(format!(
                        "experiment `{name_or_path}`: {e}; built-in: {}",
                        names.join(", ")
                    ))
                })?;
                (name_or_path.to_string(), text)
            }
        };
        let experiment: Experiment = toml::from_str(&text).map_err(|e| {
            ConfigError(format!(
                "{origin}: {}",
                e.message().trim().replace('\n', " ")
            ))
        })?;
        experiment.check(&origin)?;
        Ok(experiment)
    }

    fn check(&self, origin: &str) -> Result<(), ConfigError> {
        let fail = |what: String| Err(ConfigError(format!("{origin}: {what}")));
        if self.seeds == 0 || self.iterations == 0 {
            return fail("`seeds` and `iterations` must be at least 1".into());
        }
        if let Some(base) = &self.base
            && base != "p100"
        {
            return fail(format!("`base` `{base}`: the only set is \"p100\""));
        }
        if self.envs.is_empty() || self.algos.is_empty() || self.metrics.is_empty() {
            return fail("`envs`, `algos` and `metrics` must not be empty".into());
        }
        if !self.variants.is_empty() && !self.axes.is_empty() {
            return fail("give `variants` or `axes`, not both".into());
        }
        for algo in &self.algos {
            if let Err(e) = algo.parse::<learner::Algo>() {
                return fail(format!("algos: {e}"));
            }
        }
        for v in &self.variants {
            if let Some(it) = v.iterations
                && !(1..=self.iterations).contains(&it)
            {
                return fail(format!(
                    "variants `{}`: iterations = {it}: give 1 to the experiment's {}",
                    v.name, self.iterations
                ));
            }
            for algo in v.algos.iter().flatten() {
                if !self.algos.contains(algo) {
                    return fail(format!(
                        "variants `{}`: algos: `{algo}` is not in the experiment's `algos`",
                        v.name
                    ));
                }
            }
        }
        for metric in &self.metrics {
            if let Some(&it) = metric.at.iter().find(|&&it| it >= self.iterations) {
                return fail(format!(
                    "metrics `{}`: at = {it} is past the last iteration ({})",
                    metric.name,
                    self.iterations - 1
                ));
            }
            if metric.window.is_some_and(|w| w == 0 || w > self.iterations) {
                return fail(format!(
                    "metrics `{}`: window must be 1 to {} iterations",
                    metric.name, self.iterations
                ));
            }
        }
        if let Some(runs) = self.thesis_runs {
            if runs < 2 {
                return fail(format!(
                    "thesis_runs = {runs}: Welch's test needs at least 2 runs"
                ));
            }
            if self.thesis.is_empty() {
                return fail("thesis_runs is given but there are no thesis values".into());
            }
        }
        // A thesis value or a figure row under a name no table row has would be silently
        // left out.
        let rows = self.rows();
        for row in self.figure.rows.iter().flatten() {
            if !rows.contains(row) {
                return fail(format!(
                    "figure.rows: `{row}`: no such row (rows: {})",
                    rows.join(", ")
                ));
            }
        }
        if let Some(w) = self.figure.smooth
            && !(1..=self.iterations as usize).contains(&w)
        {
            return fail(format!(
                "figure.smooth = {w}: give 1 to the experiment's {} iterations",
                self.iterations
            ));
        }
        for (row, envs) in &self.thesis {
            if !rows.contains(row) {
                return fail(format!(
                    "thesis.{row}: no such row (rows: {})",
                    rows.join(", ")
                ));
            }
            for (env, metrics) in envs {
                if !self.envs.contains(env) {
                    return fail(format!("thesis.{row}.{env}: `{env}` is not in `envs`"));
                }
                for metric in metrics.keys() {
                    if !self.metrics.iter().any(|m| &m.name == metric) {
                        return fail(format!(
                            "thesis.{row}.{env}: `{metric}` is not one of the `metrics`"
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// The variants, with their override lists (one unnamed variant when none are given).
    pub fn variants(&self) -> Vec<Variant> {
        if !self.variants.is_empty() {
            return self.variants.clone();
        }
        if self.axes.is_empty() {
            return vec![Variant::default()];
        }
        let mut out = vec![Variant::default()];
        for (key, values) in &self.axes {
            let short = key.rsplit('.').next().unwrap_or(key);
            out = out
                .iter()
                .flat_map(|v| {
                    values.iter().map(move |value| {
                        let text = value_text(value);
                        let name = format!(
                            "{}{}{short}={}",
                            v.name,
                            if v.name.is_empty() { "" } else { "," },
                            text.trim_matches('"')
                        );
                        let mut sets = v.sets.clone();
                        sets.push(format!("{key}={text}"));
                        Variant {
                            name,
                            sets,
                            ..Variant::default()
                        }
                    })
                })
                .collect();
        }
        out
    }

    /// Every run of the grid with `seeds` seeds (1..=seeds), in a fixed order.
    pub fn cells(&self, seeds: u64) -> Vec<Cell> {
        let mut cells = Vec::new();
        for env in &self.envs {
            for algo in &self.algos {
                for variant in self.variants().into_iter().filter(|v| v.runs(algo)) {
                    for seed in 1..=seeds {
                        cells.push(Cell {
                            env: env.clone(),
                            algo: algo.clone(),
                            variant: variant.name.clone(),
                            seed,
                        });
                    }
                }
            }
        }
        cells
    }

    /// The overrides of `cell`'s run: the experiment's, then its variant's.
    /// What `cell` composes from: its env's base config and the experiment's overrides.
    pub fn overrides(&self, cell: &Cell) -> Result<crate::config::Overrides, ConfigError> {
        Ok(crate::config::Overrides {
            env: Some(cell.env.clone()),
            config_text: self
                .base
                .as_deref()
                .and_then(|b| crate::config::base_config(b, &cell.env))
                .map(|(origin, text)| (origin, text.to_string())),
            algo: Some(cell.algo.parse().map_err(ConfigError)?),
            sets: self.sets_for(cell),
            seed: Some(cell.seed),
            iterations: Some(self.iterations_of(cell, self.iterations)),
            ..Default::default()
        })
    }

    /// The iterations of `cell`'s run in a sweep of `sweep` iterations a run: its
    /// variant's own, if it has fewer.
    pub fn iterations_of(&self, cell: &Cell, sweep: u64) -> u64 {
        self.variants()
            .into_iter()
            .find(|v| v.name == cell.variant)
            .and_then(|v| v.iterations)
            .map_or(sweep, |it| it.min(sweep))
    }

    pub fn sets_for(&self, cell: &Cell) -> Vec<String> {
        let mut sets = self.sets.clone();
        if let Some(v) = self.variants().into_iter().find(|v| v.name == cell.variant) {
            sets.extend(v.sets);
        }
        sets
    }

    /// The table rows in order.
    pub fn rows(&self) -> Vec<String> {
        let mut rows = Vec::new();
        for algo in &self.algos {
            for v in self.variants().into_iter().filter(|v| v.runs(algo)) {
                let cell = Cell {
                    env: String::new(),
                    algo: algo.clone(),
                    variant: v.name,
                    seed: 0,
                };
                rows.push(cell.row());
            }
        }
        rows
    }

    /// The thesis' (mean, std) of `metric` for `row` on `env`, if the thesis reports it.
    pub fn thesis_value(&self, row: &str, env: &str, metric: &str) -> Option<[f64; 2]> {
        self.thesis.get(row)?.get(env)?.get(metric).copied()
    }

    /// The runs behind each thesis value.
    pub fn thesis_runs(&self) -> u64 {
        self.thesis_runs.unwrap_or(self.seeds)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_builtin_experiment_parses_and_its_runs_compose() {
        for (name, _) in BUILTIN_EXPERIMENTS {
            let e = Experiment::load(name).unwrap_or_else(|err| panic!("{name}: {err}"));
            for cell in e.cells(1) {
                let o = e.overrides(&cell).unwrap();
                crate::config::compose(&o).unwrap_or_else(|err| panic!("{name} {cell:?}: {err}"));
            }
            // Every thesis row is a row of the table.
            for row in e.thesis.keys() {
                assert!(e.rows().contains(row), "{name}: thesis row {row}");
            }
        }
    }

    #[test]
    fn axes_make_the_cross_product_of_their_values() {
        let e = Experiment::load("grid-search").unwrap();
        let variants = e.variants();
        assert_eq!(variants.len(), 3 * 4 * 2);
        assert!(variants.iter().any(|v| v.name
            == "entropy_loss_bound=0.003,eta_floor=cap,kl_bound=0.02"
            && v.sets
                == [
                    "algorithm.entropy_loss_bound=0.003",
                    "algorithm.eta_floor=\"cap\"",
                    "algorithm.kl_bound=0.02"
                ]));
        assert_eq!(e.cells(5).len(), 2 * 24 * 5);
        assert_eq!(
            Experiment::load("table-3.1").unwrap().cells(10).len(),
            6 * 4 * 10
        );
    }

    #[test]
    fn a_variant_may_run_only_some_algorithms() {
        let e = Experiment::load("penalty-scale").unwrap();
        let cells = e.cells(5);
        // Two variants run both algorithms, five COPS-CG only.
        assert_eq!(cells.len(), 6 * (2 * 2 + 5) * 5);
        assert!(
            cells
                .iter()
                .all(|c| c.algo == "cops-cg" || c.variant == "-100" || c.variant == "-10")
        );
        assert_eq!(e.rows().len(), 7 + 2);
        assert!(e.rows().contains(&"trpo/-10".to_string()));
        assert!(!e.rows().contains(&"trpo/-10 copos 0.005".to_string()));
        let dir = std::env::temp_dir().join(format!("cops-exp-alg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.toml");
        std::fs::write(&path, "title = \"x\"\nseeds = 2\niterations = 3\nenvs = [\"fvrs-5-5-full\"]\nalgos = [\"trpo\"]\n[[variants]]\nname = \"v\"\nalgos = [\"cops-cg\"]\n[[metrics]]\nname = \"policy/entropy\"\n").unwrap();
        let err = Experiment::load(path.to_str().unwrap())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("`cops-cg`") && err.contains("variants `v`"),
            "{err}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_bad_experiment_is_a_one_line_error() {
        let dir = std::env::temp_dir().join(format!("cops-exp-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.toml");
        std::fs::write(&path, "title = \"x\"\nseeds = 2\niterations = 3\nenvs = [\"fvrs-5-5-full\"]\nalgos = [\"ppo\"]\n[[metrics]]\nname = \"policy/entropy\"\n").unwrap();
        let e = Experiment::load(path.to_str().unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("ppo") && !e.contains('\n'), "{e}");
        // A thesis value no row would show: a variant's row is `algo/variant`.
        let base = "title = \"x\"\nseeds = 2\niterations = 3\nenvs = [\"fvrs-5-5-full\"]\nalgos = [\"trpo\"]\n[[variants]]\nname = \"v\"\n[[metrics]]\nname = \"policy/entropy\"\n";
        // Each snippet ends the file: a thesis section, or keys of the last metric.
        let loads = |snippet: &str| {
            std::fs::write(&path, format!("{base}{snippet}\n")).unwrap();
            Experiment::load(path.to_str().unwrap())
        };
        for (snippet, names) in [
            ("[thesis.trpo.fvrs-5-5-full]", "thesis.trpo"),
            ("[thesis.\"trpo/v\".fvrs-5-7-full]", "fvrs-5-7-full"),
            (
                "[thesis.\"trpo/v\".fvrs-5-5-full]\n\"x/y\" = [1.0, 0.1]",
                "x/y",
            ),
            // The course of a run only within the run: iterations are 0, 1 and 2.
            ("at = [1, 3]", "at = 3"),
            ("window = 0", "window"),
            ("window = 4", "window"),
            // A figure row is a table row; a curve's mean spans 1 to all iterations.
            ("[figure]\nrows = [\"trpo\"]", "`trpo`: no such row"),
            ("[figure]\nsmooth = 0", "figure.smooth = 0"),
            ("[figure]\nsmooth = 4", "figure.smooth = 4"),
        ] {
            let e = loads(snippet).unwrap_err().to_string();
            assert!(e.contains(names) && !e.contains('\n'), "{e}");
        }
        assert!(
            loads("[thesis.\"trpo/v\".fvrs-5-5-full]\n\"policy/entropy\" = [1.0, 0.1]").is_ok()
        );
        assert!(loads("at = [0, 2]\nwindow = 3\nfirst_above = 0.5").is_ok());
        assert!(loads("[figure]\nrows = [\"trpo/v\"]\nsmooth = 3").is_ok());
        // The thesis' run count: at least 2, and only beside thesis values.
        let thesis = "[thesis.\"trpo/v\".fvrs-5-5-full]\n\"policy/entropy\" = [1.0, 0.1]";
        let with_runs = |runs: &str, snippet: &str| {
            std::fs::write(&path, format!("thesis_runs = {runs}\n{base}{snippet}\n")).unwrap();
            Experiment::load(path.to_str().unwrap())
        };
        for (runs, snippet) in [("1", thesis), ("10", "")] {
            let e = with_runs(runs, snippet).unwrap_err().to_string();
            assert!(e.contains("thesis_runs") && !e.contains('\n'), "{e}");
        }
        assert_eq!(with_runs("10", thesis).unwrap().thesis_runs(), 10);
        assert_eq!(loads(thesis).unwrap().thesis_runs(), 2);
        assert!(
            Experiment::load("table-9.9")
                .unwrap_err()
                .to_string()
                .contains("table-3.1")
        );
        std::fs::remove_dir_all(dir).unwrap();
    }
}
