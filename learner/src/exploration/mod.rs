//! Pseudocount exploration (thesis Chapter 4; Bellemare et al. 2016): a density model over
//! the histories the policy sees, and the reward bonus its pseudocounts give
//! (`docs/algorithms.md` Section 6).
//!
//! * [`cts`]: one context tree switching model.
//! * [`history`]: a history's rows of observation symbols and actions, as the env's spec
//!   declares its window.
//! * [`Exploration`]: the factored models over those (timestep-dependent CTS, thesis Figure
//!   4.2; FAC-CTS, Figure 4.3) and the bonus of each step of a batch.
//!
//! The learner owns the model, so the counts are global over actors. A batch is seen in its
//! deterministic order (slot, episode, step), never in arrival order; the factors are
//! independent, so they learn in parallel, each over the whole batch in that order, and the
//! per-step sums over factors are taken in factor order: the bonuses do not depend on the
//! number of actors or threads.

pub mod cts;
pub mod history;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::batch::IterationBatch;
use crate::checkpoint::{CheckpointError, TensorReader, TensorWriter};
use cts::{Cts, Prior};
use history::{Row, Window};
use protocol::EnvSpec;

/// Which density model, if any.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModelKind {
    #[default]
    None,
    /// One CTS per history row, predicting the row's (observation, action) symbol from the
    /// rows before it (thesis 4.3, Figure 4.2).
    CtsTimestep,
    /// One binary CTS per observation bit, over every row, conditioned on the row's action,
    /// the same bit of the rows before it and the row's earlier bits (thesis 4.3, Figure
    /// 4.3, after FAC-CTW).
    FacCts,
}

/// How a pseudocount becomes a bonus.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Bonus {
    /// Bellemare et al.: `c / sqrt(N + 0.01)`.
    #[default]
    Pseudocount,
    /// The thesis' equation 4.1: `c sqrt(ln max(N(h), 1) / (N(h, a) + 0.01))`, with `N(h, a)`
    /// from the model extended by one factor predicting the action.
    Ucb,
}

/// `[exploration]`: every key but `model` is an option of the models, and an error when
/// `model = "none"`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExplorationConfig {
    #[serde(default)]
    pub model: ModelKind,
    /// The bonus scale (default 0.01).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub c: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bonus: Option<Bonus>,
    /// The history rows before a row that its context holds (default 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prior: Option<Prior>,
    /// The nodes the whole model may hold, shared evenly by its factors (default 10 M,
    /// about 1 GB at most); a factor at its share stops growing and predicts from the nodes
    /// it has (`explore/refused` counts the nodes it did not make).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub node_budget: Option<usize>,
}

pub const DEFAULT_C: f64 = 0.01;
pub const DEFAULT_DEPTH: usize = 1;
pub const DEFAULT_NODE_BUDGET: usize = 10_000_000;

impl ExplorationConfig {
    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }

    /// Checks the values, and that no option is named without a model to read it.
    pub fn validate(&self) -> Result<(), String> {
        if self.model == ModelKind::None {
            let named: Vec<&str> = [
                ("c", self.c.is_some()),
                ("bonus", self.bonus.is_some()),
                ("depth", self.depth.is_some()),
                ("prior", self.prior.is_some()),
                ("node_budget", self.node_budget.is_some()),
            ]
            .iter()
            .filter(|(_, set)| *set)
            .map(|(k, _)| *k)
            .collect();
            if let Some(key) = named.first() {
                return Err(format!(
                    "[exploration] {key}: no model reads it (model = \"none\"); set model = \
                     \"cts-timestep\" or \"fac-cts\", or remove it"
                ));
            }
        }
        if let Some(c) = self.c
            && !(c.is_finite() && c >= 0.0)
        {
            return Err(format!(
                "[exploration] c = {c}: must be a finite number >= 0"
            ));
        }
        if self.node_budget == Some(0) {
            return Err("[exploration] node_budget = 0: must be at least 1".into());
        }
        if let Some(d) = self.depth
            && d > 15
        {
            return Err(format!(
                "[exploration] depth = {d}: at most 15 history rows"
            ));
        }
        Ok(())
    }
}

/// What a factor predicts.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Target {
    /// The symbol of row `r` (timestep model).
    Row(usize),
    /// The position (RockSample, FVRS): no context.
    Position,
    /// Bit `j` of every filled row (FAC-CTS).
    Bit(usize),
    /// The step's action, after the newest row (the `ucb` bonus' `N(h, a)`).
    Action,
}

#[derive(Clone, Debug, PartialEq)]
struct Factor {
    target: Target,
    tree: Cts,
}

/// The per-iteration figures of the model (deterministic).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ExplorationMetrics {
    pub bonus_mean: f64,
    pub bonus_max: f64,
    pub nodes: u64,
    pub bytes: u64,
    pub refused: u64,
}

/// A factored density model over histories and its bonus.
#[derive(Clone, Debug, PartialEq)]
pub struct Exploration {
    kind: ModelKind,
    bonus: Bonus,
    c: f64,
    depth: usize,
    budget: usize,
    window: Window,
    factors: Vec<Factor>,
}

/// A step's rows, newest first.
type Rows = Vec<Row>;

impl Exploration {
    /// The model `config` names for `spec`'s env; `None` when it names none.
    pub fn new(config: &ExplorationConfig, spec: &EnvSpec) -> Result<Option<Self>, String> {
        config.validate()?;
        if config.model == ModelKind::None {
            return Ok(None);
        }
        let window = Window::of(spec)?;
        let depth = config.depth.unwrap_or(DEFAULT_DEPTH);
        let prior = config.prior.unwrap_or_default();
        let bonus = config.bonus.unwrap_or_default();
        let mut targets = Vec::new();
        if window.positions() > 0 {
            targets.push(Target::Position);
        }
        match config.model {
            ModelKind::CtsTimestep => targets.extend((0..window.rows).map(Target::Row)),
            ModelKind::FacCts => targets.extend((0..window.obs_bits()).map(Target::Bit)),
            ModelKind::None => unreachable!("handled above"),
        }
        if bonus == Bonus::Ucb {
            targets.push(Target::Action);
        }
        // FAC-CTS keys a row by its context and symbol packed into 64 bits (`Factor::learn`):
        // at most 3 + 2 * 15 + 10 bits for the built-in envs.
        let action_bits = (u64::BITS - (window.row_actions as u64).leading_zeros()) as usize;
        if config.model == ModelKind::FacCts && action_bits + 2 * depth + window.obs_bits() > 64 {
            return Err(format!(
                "[exploration] depth = {depth}: too deep a FAC-CTS context for env `{}` ({} \
                 observation bits)",
                spec.id,
                window.obs_bits()
            ));
        }
        // The timestep model's symbols pack an observation with the action before it.
        if config.model == ModelKind::CtsTimestep
            && window
                .obs_codes()
                .checked_mul(window.row_actions as u32 + 1)
                .and_then(|n| n.checked_add(1))
                .is_none()
        {
            return Err(format!(
                "[exploration] model = \"cts-timestep\": env `{}`'s {} observations with {} \
                 actions are more symbols than a tree takes (2^32)",
                spec.id,
                window.obs_codes(),
                window.row_actions
            ));
        }
        let share = config.node_budget.unwrap_or(DEFAULT_NODE_BUDGET) / targets.len();
        let mut factors = Vec::with_capacity(targets.len());
        for target in targets {
            let (tree_depth, alphabet) = shape(target, &window, depth, spec.n_actions);
            factors.push(Factor {
                target,
                tree: Cts::new(tree_depth, alphabet, prior, share.max(1)),
            });
        }
        Ok(Some(Self {
            kind: config.model,
            bonus,
            c: config.c.unwrap_or(DEFAULT_C),
            depth,
            budget: config.node_budget.unwrap_or(DEFAULT_NODE_BUDGET),
            window,
            factors,
        }))
    }

    /// The model for a run of `algo` on `spec`'s env: as [`Exploration::new`], and an error
    /// for the evolution strategies, which rank candidates by their returns and take no
    /// bonus.
    pub fn for_run(
        config: &ExplorationConfig,
        spec: &EnvSpec,
        algo: crate::Algo,
    ) -> Result<Option<Self>, String> {
        let model = Self::new(config, spec)?;
        if model.is_some() && matches!(algo, crate::Algo::Cem | crate::Algo::CmaEs) {
            return Err(format!(
                "[exploration] model: {} ranks candidates by their returns and takes no bonus; \
                 use a gradient method, or model = \"none\"",
                algo.name()
            ));
        }
        Ok(model)
    }

    pub fn kind(&self) -> ModelKind {
        self.kind
    }

    /// The bonus of every step of a batch, in the batch's order, learning each history as
    /// it goes; with the model's figures. The history is the batch's observation symbols
    /// and actions, episode by episode (the batch's symbols were checked against the spec
    /// when their slots arrived).
    pub fn bonuses(&mut self, batch: &IterationBatch) -> (Vec<f64>, ExplorationMetrics) {
        let n = batch.len();
        let actions = &batch.actions[..];
        let steps: Vec<Rows> = self.window.rows_of(batch);
        let positions = &batch.visible[..];
        let (window, depth) = (&self.window, self.depth);
        // Each factor's (rho, rho') per step; factors are independent.
        let per_factor: Vec<Vec<(LogProduct, LogProduct)>> = self
            .factors
            .par_iter_mut()
            .map(|f| f.learn(window, depth, &steps, positions, actions))
            .collect();
        let mut bonuses = Vec::with_capacity(n);
        for i in 0..n {
            let (mut before, mut after) = (LogProduct::default(), LogProduct::default());
            let mut action = (0.0, 0.0);
            for (f, gains) in self.factors.iter().zip(&per_factor) {
                if f.target == Target::Action {
                    action = (gains[i].0.ln(), gains[i].1.ln());
                } else {
                    before.times_all(gains[i].0);
                    after.times_all(gains[i].1);
                }
            }
            let (before, after) = (before.ln(), after.ln());
            let history = pseudocount(before, after);
            bonuses.push(match self.bonus {
                Bonus::Pseudocount => self.c / (history + 0.01).sqrt(),
                Bonus::Ucb => {
                    let with_action = pseudocount(before + action.0, after + action.1);
                    self.c * (history.max(1.0).ln() / (with_action + 0.01)).sqrt()
                }
            });
        }
        let metrics = ExplorationMetrics {
            bonus_mean: bonuses.iter().sum::<f64>() / n.max(1) as f64,
            bonus_max: bonuses.iter().copied().fold(0.0, f64::max),
            nodes: self.factors.iter().map(|f| f.tree.nodes() as u64).sum(),
            bytes: self.factors.iter().map(|f| f.tree.bytes() as u64).sum(),
            refused: self.factors.iter().map(|f| f.tree.refused()).sum(),
        };
        (bonuses, metrics)
    }

    /// The settings the model was made from, every default filled in (a checkpoint keeps
    /// them, and a resumed run must have the same).
    pub fn resolved(&self) -> ExplorationConfig {
        let shape = &self.factors[0].tree;
        ExplorationConfig {
            model: self.kind,
            c: Some(self.c),
            bonus: Some(self.bonus),
            depth: Some(self.depth),
            prior: Some(shape.prior()),
            node_budget: Some(self.budget),
        }
    }

    /// The model's state: its settings and trees.
    pub fn state(&self) -> SavedModel {
        SavedModel {
            config: self.resolved(),
            trees: self.factors.iter().map(|f| f.tree.clone()).collect(),
        }
    }

    /// Continues from a saved state; refuses one made with other settings.
    pub fn restore(&mut self, saved: SavedModel) -> Result<(), String> {
        let fits = saved.config == self.resolved()
            && saved.trees.len() == self.factors.len()
            && saved
                .trees
                .iter()
                .zip(&self.factors)
                .all(|(t, f)| t.same_shape(&f.tree));
        if !fits {
            return Err(format!(
                "its exploration model ({}) is not the config's ({})",
                saved.config.describe(),
                self.resolved().describe()
            ));
        }
        for (f, tree) in self.factors.iter_mut().zip(saved.trees) {
            f.tree = tree;
        }
        Ok(())
    }
}

/// A density model as a checkpoint holds it.
#[derive(Clone, Debug, PartialEq)]
pub struct SavedModel {
    pub config: ExplorationConfig,
    pub trees: Vec<Cts>,
}

impl SavedModel {
    /// Writes the trees as `explore.f{i}.*` tensors; the settings go in the metadata as a
    /// TOML document ([`SavedModel::metadata`]).
    pub fn save(&self, out: &mut TensorWriter) {
        for (i, tree) in self.trees.iter().enumerate() {
            tree.save(&format!("explore.f{i}"), out);
        }
    }

    /// The settings as the checkpoint's metadata holds them.
    pub fn metadata(&self) -> String {
        toml::to_string(&self.config).unwrap_or_default()
    }

    /// Reads back what [`SavedModel::save`] wrote, with the settings from the metadata.
    pub fn load(config: &str, input: &TensorReader<'_>) -> Result<Self, CheckpointError> {
        let config: ExplorationConfig = toml::from_str(config)
            .map_err(|e| input.error(format!("exploration metadata: {}", e.message().trim())))?;
        let mut trees = Vec::new();
        while Cts::saved(&format!("explore.f{}", trees.len()), input) {
            trees.push(Cts::load(&format!("explore.f{}", trees.len()), input)?);
        }
        if trees.is_empty() {
            return Err(input.error("an exploration model without trees"));
        }
        Ok(Self { config, trees })
    }
}

impl ExplorationConfig {
    /// The settings on one line, for messages.
    pub fn describe(&self) -> String {
        let table = toml::Table::try_from(self).unwrap_or_default();
        let items: Vec<String> = table.iter().map(|(k, v)| format!("{k} = {v}")).collect();
        items.join(", ")
    }
}

/// `N = (1 - rho') / max(e^PG - 1, 1e-10)` from `ln rho` and `ln rho'`.
pub fn pseudocount(log_before: f64, log_after: f64) -> f64 {
    let gain = log_after - log_before;
    -log_after.exp_m1() / gain.exp_m1().max(1e-10)
}

/// A timestep symbol: 0 for an empty row, else `1 + obs (A + 1) + action` (`A` the actions a
/// row can name, `action = A` for none).
fn row_symbol(row: &Row, row_actions: usize) -> u32 {
    if row.filled {
        1 + row.obs * (row_actions as u32 + 1) + row.action
    } else {
        0
    }
}

/// A factor's tree depth and alphabet.
fn shape(target: Target, window: &Window, depth: usize, n_actions: usize) -> (usize, u32) {
    let has_action = usize::from(window.row_actions > 0);
    match target {
        Target::Row(_) => (
            depth,
            1 + window.obs_codes() * (window.row_actions as u32 + 1),
        ),
        Target::Position => (0, window.positions().max(2)),
        Target::Bit(j) => (has_action + depth + j, 2),
        Target::Action => (1, n_actions as u32),
    }
}

impl cts::Recoding {
    fn products(self) -> (LogProduct, LogProduct) {
        (LogProduct::of(self.before), LogProduct::of(self.after))
    }
}

/// The log of a product of probabilities, multiplied out and taken with one `ln` (a
/// symbol's probability is at least the prior's share of its node's count, so a product of
/// a few is far from underflow; it is folded into the log before it could be).
#[derive(Clone, Copy, Debug)]
struct LogProduct {
    log: f64,
    product: f64,
}

impl Default for LogProduct {
    fn default() -> Self {
        Self {
            log: 0.0,
            product: 1.0,
        }
    }
}

impl LogProduct {
    fn of(p: f64) -> Self {
        let mut product = Self::default();
        product.times(p);
        product
    }

    fn times_all(&mut self, other: LogProduct) {
        self.log += other.log;
        self.times(other.product);
    }

    fn times(&mut self, p: f64) {
        self.product *= p;
        if self.product < 1e-200 {
            self.log += self.product.ln();
            self.product = 1.0;
        }
    }

    fn ln(self) -> f64 {
        self.log + self.product.ln()
    }
}

impl Factor {
    /// Learns every step's part of this factor in order; per step the probabilities before
    /// and after (as products, for one `ln` per history). A factor with several symbols per
    /// history (a FAC-CTS bit, one per row) gives the product of their probabilities under
    /// the tree before it learns any of them and the product under the tree after it has
    /// learnt them all, oldest row first.
    fn learn(
        &mut self,
        window: &Window,
        depth: usize,
        steps: &[Rows],
        positions: &[u32],
        actions: &[u32],
    ) -> Vec<(LogProduct, LogProduct)> {
        let mut context = Vec::with_capacity(self.tree.depth());
        let (mut contexts, mut symbols) = (Vec::new(), Vec::new());
        let mut distinct: Vec<(usize, i32)> = Vec::new();
        let mut keys: Vec<u64> = Vec::new();
        // The rows (by key) asked of the tree after the previous history, and the answers:
        // valid while the tree has not learnt since.
        let mut asked: Vec<(u64, f64)> = Vec::new();
        let empty = Row {
            filled: false,
            obs: 0,
            action: window.row_actions as u32,
        };
        let row = |rows: &Rows, r: usize| rows.get(r).copied().unwrap_or(empty);
        steps
            .iter()
            .enumerate()
            .map(|(i, rows)| match self.target {
                Target::Position => self.tree.update(&[], positions[i]).products(),
                Target::Row(r) => {
                    context.clear();
                    context.extend(
                        (1..=depth).map(|d| row_symbol(&row(rows, r + d), window.row_actions)),
                    );
                    self.tree
                        .update(&context, row_symbol(&row(rows, r), window.row_actions))
                        .products()
                }
                Target::Action => {
                    let newest = row_symbol(&row(rows, 0), window.row_actions);
                    self.tree.update(&[newest], actions[i]).products()
                }
                Target::Bit(j) => {
                    // The history's symbols of this tree (one per filled row, oldest first),
                    // their contexts back to back, and per row a key packing its context and
                    // symbol (fixed fields, so equal keys are equal rows: no slice compares).
                    let width = self.tree.depth();
                    contexts.clear();
                    symbols.clear();
                    keys.clear();
                    for r in (0..window.rows).rev() {
                        let here = row(rows, r);
                        if !here.filled {
                            continue;
                        }
                        let mut key = 0u64;
                        if window.row_actions > 0 {
                            contexts.push(here.action);
                            key = u64::from(here.action);
                        }
                        for d in 1..=depth {
                            let older = row(rows, r + d);
                            let bit = if older.filled {
                                window.bit(older.obs, j)
                            } else {
                                2
                            };
                            contexts.push(bit);
                            key = key << 2 | u64::from(bit);
                        }
                        for b in (0..j).rev() {
                            let bit = window.bit(here.obs, b);
                            contexts.push(bit);
                            key = key << 1 | u64::from(bit);
                        }
                        let x = window.bit(here.obs, j);
                        symbols.push(x);
                        keys.push(key << 1 | u64::from(x));
                    }
                    // rho: every symbol under the tree as it was before this history; then
                    // the tree learns them all; rho': every symbol under the tree after.
                    // Rows that repeat (symbol and context) are asked once, their
                    // probability raised to their count.
                    let context = |i: usize| &contexts[i * width..(i + 1) * width];
                    distinct.clear();
                    for (i, &key) in keys.iter().enumerate() {
                        match distinct.iter_mut().find(|(k, _)| keys[*k] == key) {
                            Some((_, count)) => *count += 1,
                            None => distinct.push((i, 1)),
                        }
                    }
                    // The tree before this history is the tree the previous step's rho' was
                    // asked of, and consecutive histories share all rows but one or two: a
                    // row asked then is not asked again (the same value, so bit for bit the
                    // same products).
                    let mut before = LogProduct::default();
                    for &(i, count) in distinct.iter() {
                        let p = match asked.iter().find(|(k, _)| *k == keys[i]) {
                            Some(&(_, p)) => p,
                            None => self.tree.prob(context(i), symbols[i]),
                        };
                        before.times(p.powi(count));
                    }
                    for (i, &x) in symbols.iter().enumerate() {
                        self.tree.update(context(i), x);
                    }
                    asked.clear();
                    let mut after = LogProduct::default();
                    for &(i, count) in distinct.iter() {
                        let p = self.tree.prob(context(i), symbols[i]);
                        asked.push((keys[i], p));
                        after.times(p.powi(count));
                    }
                    (before, after)
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests;
