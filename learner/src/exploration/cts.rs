//! Context tree switching (Veness, Ng, Hutter & Bowling 2012) over a multi-symbol alphabet:
//! the density model behind the pseudocounts (`docs/algorithms.md` Section 9.1).
//!
//! A tree of depth `D` predicts a symbol from a context of `D` symbols; `context[0]` picks
//! the root's child, `context[1]` that child's, and so on, so the most informative symbol
//! goes first. Every node holds a Dirichlet estimator over the alphabet and two switching
//! weights (stay: predict with this node's estimator; split: defer to the child the context
//! picks). The weights follow the paper's recursion, both from the **old** values:
//!
//! ```text
//! stay'  = t/(t+1) stay rho + 1/(t+1) split z        (rho: this node's estimator on x,
//! split' = t/(t+1) split z  + 1/(t+1) stay rho        z: the child's mixture on x)
//! ```
//!
//! with `t` the symbols this tree has processed, counting the current one.
//!
//! **Normalised weights, in linear space.** `stay' + split'` equals the node's mixture
//! probability `stay rho + split z`, so dividing both by it is free and keeps them a
//! distribution; the prediction `stay rho + split z` is then the paper's
//! `(stay rho + split z) / (stay + split)`. Unnormalised weights fall by the code length of
//! the node's whole history, which is why implementations keep their logs; normalised ones
//! stay in [1/(t+1) min(rho, z) / max(rho, z), 1] and cannot underflow, so the node
//! arithmetic needs no `exp` or `ln` (ten fewer per node and update: the difference between
//! meeting the speed target and missing it, `docs/performance.md` Section 6). What can
//! underflow, a history's probability, a product over many symbols, is summed in logs by
//! the caller. A test checks the recursion against a literal log-space implementation.
//!
//! A child that was never allocated is a fresh subtree: every estimator in it is at its
//! prior, so it predicts exactly `1/K` and needs no nodes. That is also the node budget's
//! rule: a tree at its budget allocates no more nodes, and a missing child keeps predicting
//! `1/K` (its parent's weights then learn to stay).

use crate::checkpoint::{CheckpointError, TensorReader, TensorWriter};

/// The Dirichlet estimator's pseudo-observations per symbol.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Prior {
    /// Perks: `1/K` per symbol, one pseudo-observation in all (the default: with thousands of
    /// symbols, KT's `K/2` pseudo-observations would drown a node's counts).
    #[default]
    Perks,
    /// Krichevsky-Trofimov: `1/2` per symbol.
    Kt,
}

impl Prior {
    /// The pseudo-count per symbol for an alphabet of `k` symbols.
    pub fn per_symbol(self, k: u32) -> f64 {
        match self {
            Prior::Perks => 1.0 / f64::from(k),
            Prior::Kt => 0.5,
        }
    }
}

/// One node: its estimator's counts and its normalised switching weights.
#[derive(Clone, Debug, PartialEq)]
struct Node {
    /// `(symbol, count)`, sorted by symbol; symbols never seen here are absent.
    counts: Vec<(u32, u32)>,
    total: u32,
    /// The normalised switching weights: `stay + split = 1`.
    stay: f64,
    split: f64,
    /// `(context symbol, node index)`, sorted by symbol.
    children: Vec<(u32, u32)>,
}

impl Node {
    fn new() -> Self {
        Self {
            counts: Vec::new(),
            total: 0,
            stay: 0.5,
            split: 0.5,
            children: Vec::new(),
        }
    }

    fn count(&self, x: u32) -> u32 {
        self.counts
            .binary_search_by_key(&x, |&(s, _)| s)
            .map_or(0, |i| self.counts[i].1)
    }

    /// `rho(x)` of this node's estimator.
    fn estimate(&self, x: u32, a: f64, ka: f64) -> f64 {
        (f64::from(self.count(x)) + a) / (f64::from(self.total) + ka)
    }

    fn observe(&mut self, x: u32) {
        match self.counts.binary_search_by_key(&x, |&(s, _)| s) {
            Ok(i) => self.counts[i].1 += 1,
            Err(i) => self.counts.insert(i, (x, 1)),
        }
        self.total += 1;
    }

    fn child(&self, symbol: u32) -> Option<u32> {
        self.children
            .binary_search_by_key(&symbol, |&(s, _)| s)
            .ok()
            .map(|i| self.children[i].1)
    }
}

/// One context tree.
#[derive(Clone, Debug, PartialEq)]
pub struct Cts {
    depth: usize,
    alphabet: u32,
    prior: Prior,
    /// Node 0 is the root; a node's children come after it.
    nodes: Vec<Node>,
    /// Symbols processed.
    time: u64,
    budget: usize,
    /// Nodes the budget refused.
    refused: u64,
    /// The current update's path, root first (kept to spare an allocation per update).
    path: Vec<u32>,
}

/// An update's two log-probabilities of the symbol: before and right after learning it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Recoding {
    pub before: f64,
    pub after: f64,
}

impl Cts {
    /// A tree over `alphabet` symbols with contexts of `depth` symbols, allowed `budget`
    /// nodes (at least the root).
    pub fn new(depth: usize, alphabet: u32, prior: Prior, budget: usize) -> Self {
        assert!(alphabet >= 2, "a CTS alphabet has at least two symbols");
        Self {
            depth,
            alphabet,
            prior,
            nodes: vec![Node::new()],
            time: 0,
            budget: budget.max(1),
            refused: 0,
            path: Vec::with_capacity(depth + 1),
        }
    }

    pub fn depth(&self) -> usize {
        self.depth
    }

    pub fn alphabet(&self) -> u32 {
        self.alphabet
    }

    pub fn nodes(&self) -> usize {
        self.nodes.len()
    }

    /// Nodes the budget has refused so far.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// The heap bytes the tree holds (nodes, counts and children, at their capacities).
    pub fn bytes(&self) -> usize {
        let node = std::mem::size_of::<Node>();
        let pair = std::mem::size_of::<(u32, u32)>();
        self.nodes.capacity() * node
            + self
                .nodes
                .iter()
                .map(|n| (n.counts.capacity() + n.children.capacity()) * pair)
                .sum::<usize>()
    }

    fn prior_terms(&self) -> (f64, f64) {
        let a = self.prior.per_symbol(self.alphabet);
        (a, a * f64::from(self.alphabet))
    }

    /// `ln` of the model's probability of `x` after `context`, changing nothing.
    pub fn log_prob(&self, context: &[u32], x: u32) -> f64 {
        debug_assert!(context.len() >= self.depth && x < self.alphabet);
        let (a, ka) = self.prior_terms();
        let mut path = Vec::with_capacity(self.depth + 1);
        let mut node = 0u32;
        path.push(node);
        for &symbol in &context[..self.depth] {
            match self.nodes[node as usize].child(symbol) {
                Some(c) => {
                    node = c;
                    path.push(c);
                }
                None => break,
            }
        }
        // Below a missing child the subtree is fresh: it predicts 1/K.
        let mut below = (path.len() <= self.depth).then(|| 1.0 / f64::from(self.alphabet));
        for &n in path.iter().rev() {
            let node = &self.nodes[n as usize];
            let est = node.estimate(x, a, ka);
            below = Some(match below {
                None => est,
                Some(z) => node.stay * est + node.split * z,
            });
        }
        below.expect("the root is on every path").ln()
    }

    /// Learns `x` after `context` and returns its log-probability before and after.
    pub fn update(&mut self, context: &[u32], x: u32) -> Recoding {
        debug_assert!(context.len() >= self.depth && x < self.alphabet);
        self.time += 1;
        let t = self.time as f64;
        let (keep, switch) = (t / (t + 1.0), 1.0 / (t + 1.0));
        let (a, ka) = self.prior_terms();

        let mut path = std::mem::take(&mut self.path);
        path.clear();
        let mut node = 0u32;
        path.push(node);
        for &symbol in &context[..self.depth] {
            node = match self.nodes[node as usize].child(symbol) {
                Some(c) => c,
                None if self.nodes.len() < self.budget => {
                    let c = self.nodes.len() as u32;
                    self.nodes.push(Node::new());
                    let parent = &mut self.nodes[node as usize];
                    let i = parent
                        .children
                        .binary_search_by_key(&symbol, |&(s, _)| s)
                        .unwrap_err();
                    parent.children.insert(i, (symbol, c));
                    c
                }
                None => {
                    self.refused += 1;
                    break;
                }
            };
            path.push(node);
        }

        let fresh = (path.len() <= self.depth).then(|| 1.0 / f64::from(self.alphabet));
        let (mut below_before, mut below_after) = (fresh, fresh);
        for &n in path.iter().rev() {
            let node = &mut self.nodes[n as usize];
            let est_before = node.estimate(x, a, ka);
            node.observe(x);
            let est_after = node.estimate(x, a, ka);
            let (before, after) = match (below_before, below_after) {
                (Some(z_before), Some(z_after)) => {
                    let (stay, split) = (node.stay * est_before, node.split * z_before);
                    let mixture = stay + split;
                    node.stay = (keep * stay + switch * split) / mixture;
                    node.split = (keep * split + switch * stay) / mixture;
                    (mixture, node.stay * est_after + node.split * z_after)
                }
                // A leaf at full depth only estimates.
                _ => (est_before, est_after),
            };
            below_before = Some(before);
            below_after = Some(after);
        }
        self.path = path;
        Recoding {
            before: below_before.expect("the root is on every path").ln(),
            after: below_after.expect("the root is on every path").ln(),
        }
    }

    /// Writes the tree as tensors named `{name}.*`: per node its weights (`f64`, stay and split), count
    /// total, counts and children (flat `u32` pairs with per-node offsets).
    pub fn save(&self, name: &str, out: &mut TensorWriter) {
        let mut weights = Vec::with_capacity(2 * self.nodes.len());
        let mut offsets = Vec::with_capacity(2 * self.nodes.len() + 3);
        let (mut counts, mut children) = (Vec::new(), Vec::new());
        for n in &self.nodes {
            weights.extend([n.stay, n.split]);
            offsets.extend([n.total, n.counts.len() as u32, n.children.len() as u32]);
            counts.extend(n.counts.iter().flat_map(|&(s, c)| [s, c]));
            children.extend(n.children.iter().flat_map(|&(s, c)| [s, c]));
        }
        out.vector(&format!("{name}.weights"), &weights);
        out.u32_vector(&format!("{name}.sizes"), &offsets);
        out.u32_vector(&format!("{name}.counts"), &counts);
        out.u32_vector(&format!("{name}.children"), &children);
        out.u32_vector(
            &format!("{name}.clock"),
            &[
                self.time as u32,
                (self.time >> 32) as u32,
                self.refused as u32,
                (self.refused >> 32) as u32,
            ],
        );
    }

    /// Reads back a tree [`Cts::save`] wrote, into one made with the same settings; refuses
    /// tensors that do not form a tree of its depth and alphabet.
    pub fn load(&mut self, name: &str, input: &TensorReader<'_>) -> Result<(), CheckpointError> {
        let bad = |why: &str| input.error(format!("{name}: {why}"));
        let weights = input.required(&format!("{name}.weights"))?;
        let sizes = input.required_u32(&format!("{name}.sizes"))?;
        let counts = input.required_u32(&format!("{name}.counts"))?;
        let children = input.required_u32(&format!("{name}.children"))?;
        let clock = input.required_u32(&format!("{name}.clock"))?;
        let n = weights.len() / 2;
        if n == 0 || weights.len() != 2 * n || sizes.len() != 3 * n || clock.len() != 4 {
            return Err(bad("tensor sizes do not agree"));
        }
        if n > self.budget {
            return Err(bad("more nodes than the node budget allows"));
        }
        let (mut c, mut h) = (counts.chunks_exact(2), children.chunks_exact(2));
        let mut nodes = Vec::with_capacity(n);
        for (i, (w, s)) in weights
            .chunks_exact(2)
            .zip(sizes.chunks_exact(3))
            .enumerate()
        {
            let node_counts: Vec<(u32, u32)> = c
                .by_ref()
                .take(s[1] as usize)
                .map(|p| (p[0], p[1]))
                .collect();
            let node_children: Vec<(u32, u32)> = h
                .by_ref()
                .take(s[2] as usize)
                .map(|p| (p[0], p[1]))
                .collect();
            let sorted = |v: &[(u32, u32)]| v.windows(2).all(|p| p[0].0 < p[1].0);
            if node_counts.len() != s[1] as usize
                || node_children.len() != s[2] as usize
                || !sorted(&node_counts)
                || !sorted(&node_children)
                || node_counts.iter().any(|&(x, _)| x >= self.alphabet)
                || node_counts.iter().map(|&(_, k)| u64::from(k)).sum::<u64>() != u64::from(s[0])
                || node_children
                    .iter()
                    .any(|&(_, k)| k as usize <= i || k as usize >= n)
                || !w.iter().all(|v| (0.0..=1.0).contains(v))
                || (w[0] + w[1] - 1.0).abs() > 1e-9
            {
                return Err(bad(&format!("node {i} is malformed")));
            }
            nodes.push(Node {
                counts: node_counts,
                total: s[0],
                stay: w[0],
                split: w[1],
                children: node_children,
            });
        }
        if c.next().is_some() || h.next().is_some() {
            return Err(bad("tensor sizes do not agree"));
        }
        self.nodes = nodes;
        self.time = u64::from(clock[0]) | (u64::from(clock[1]) << 32);
        self.refused = u64::from(clock[2]) | (u64::from(clock[3]) << 32);
        Ok(())
    }
}
