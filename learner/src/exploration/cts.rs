//! Context tree switching (Veness, Ng, Hutter & Bowling 2012) over a multi-symbol alphabet:
//! the density model behind the pseudocounts (`docs/algorithms.md` Section 6.1).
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
//! meeting the speed target and missing it, `docs/performance.md`). What can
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

/// Where `key` is in `pairs` (sorted by their first), or where it would go: a scan for the
/// few pairs most nodes hold (branches a CPU predicts), a binary search beyond.
fn find(pairs: &[(u32, u32)], key: u32) -> Result<usize, usize> {
    if pairs.len() <= 8 {
        match pairs.iter().position(|&(s, _)| s >= key) {
            Some(i) if pairs[i].0 == key => Ok(i),
            Some(i) => Err(i),
            None => Err(pairs.len()),
        }
    } else {
        pairs.binary_search_by_key(&key, |&(s, _)| s)
    }
}

/// Alphabets up to this size keep their counts in the node, indexed by symbol.
const DENSE: usize = 4;

/// A node's counts: by symbol for a small alphabet (FAC-CTS' bits, where a search would
/// cost more than the arithmetic), else `(symbol, count)` pairs sorted by symbol, only for
/// the symbols seen there.
#[derive(Clone, Debug, PartialEq)]
enum Counts {
    Dense([u32; DENSE]),
    Sparse(Vec<(u32, u32)>),
}

impl Counts {
    fn new(alphabet: u32) -> Self {
        if alphabet as usize <= DENSE {
            Counts::Dense([0; DENSE])
        } else {
            Counts::Sparse(Vec::new())
        }
    }

    fn get(&self, x: u32) -> u32 {
        match self {
            Counts::Dense(c) => c[x as usize],
            Counts::Sparse(p) => find(p, x).map_or(0, |i| p[i].1),
        }
    }

    /// Adds one to `x`'s count; returns the count before.
    fn bump(&mut self, x: u32) -> u32 {
        match self {
            Counts::Dense(c) => {
                c[x as usize] += 1;
                c[x as usize] - 1
            }
            Counts::Sparse(p) => match find(p, x) {
                Ok(i) => {
                    p[i].1 += 1;
                    p[i].1 - 1
                }
                Err(i) => {
                    p.insert(i, (x, 1));
                    0
                }
            },
        }
    }

    /// The nonzero counts as `(symbol, count)`, by symbol.
    fn pairs(&self) -> Vec<(u32, u32)> {
        match self {
            Counts::Dense(c) => (0..DENSE as u32)
                .filter(|&x| c[x as usize] > 0)
                .map(|x| (x, c[x as usize]))
                .collect(),
            Counts::Sparse(p) => p.clone(),
        }
    }

    fn from_pairs(alphabet: u32, pairs: Vec<(u32, u32)>) -> Self {
        match Self::new(alphabet) {
            Counts::Dense(mut c) => {
                for (x, n) in pairs {
                    c[x as usize] = n;
                }
                Counts::Dense(c)
            }
            Counts::Sparse(_) => Counts::Sparse(pairs),
        }
    }

    fn heap_bytes(&self) -> usize {
        match self {
            Counts::Dense(_) => 0,
            Counts::Sparse(p) => p.len() * std::mem::size_of::<(u32, u32)>(),
        }
    }
}

/// One node: its estimator's counts and its normalised switching weights.
#[derive(Clone, Debug, PartialEq)]
struct Node {
    counts: Counts,
    total: u32,
    /// The normalised switching weights: `stay + split = 1`.
    stay: f64,
    split: f64,
    /// `(context symbol, node index)`, sorted by symbol.
    children: Vec<(u32, u32)>,
}

impl Node {
    fn new(alphabet: u32) -> Self {
        Self {
            counts: Counts::new(alphabet),
            total: 0,
            stay: 0.5,
            split: 0.5,
            children: Vec::new(),
        }
    }

    /// `rho(x)` of this node's estimator.
    fn estimate(&self, x: u32, a: f64, ka: f64) -> f64 {
        (f64::from(self.counts.get(x)) + a) / (f64::from(self.total) + ka)
    }

    /// Counts `x`; returns `rho(x)` before and after.
    fn observe(&mut self, x: u32, a: f64, ka: f64) -> (f64, f64) {
        let n = f64::from(self.total) + ka;
        let before = f64::from(self.counts.bump(x));
        self.total += 1;
        ((before + a) / n, (before + 1.0 + a) / (n + 1.0))
    }

    fn child(&self, symbol: u32) -> Option<u32> {
        find(&self.children, symbol)
            .ok()
            .map(|i| self.children[i].1)
    }
}

/// The deepest context a tree takes (the exploration models' deepest is 31: an action, 15
/// rows and 15 bits).
pub const MAX_DEPTH: usize = 48;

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

/// An update's two probabilities of the symbol: before and right after learning it (not
/// logs: a caller with many symbols multiplies first and takes one log).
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
        assert!(
            depth <= MAX_DEPTH,
            "a CTS context has at most {MAX_DEPTH} symbols"
        );
        Self {
            depth,
            alphabet,
            prior,
            nodes: vec![Node::new(alphabet)],
            time: 0,
            budget: budget.max(1),
            refused: 0,
            path: Vec::with_capacity(depth + 1),
        }
    }

    pub fn depth(&self) -> usize {
        self.depth
    }

    pub fn prior(&self) -> Prior {
        self.prior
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

    /// The bytes the tree's nodes, counts and children take (by their lengths, not the
    /// capacities their vectors grew to, so that the figure is the same for a resumed run).
    pub fn bytes(&self) -> usize {
        let node = std::mem::size_of::<Node>();
        let pair = std::mem::size_of::<(u32, u32)>();
        self.nodes.len() * node
            + self
                .nodes
                .iter()
                .map(|n| n.counts.heap_bytes() + n.children.len() * pair)
                .sum::<usize>()
    }

    fn prior_terms(&self) -> (f64, f64) {
        let a = self.prior.per_symbol(self.alphabet);
        (a, a * f64::from(self.alphabet))
    }

    /// `ln` of the model's probability of `x` after `context`, changing nothing.
    pub fn log_prob(&self, context: &[u32], x: u32) -> f64 {
        self.prob(context, x).ln()
    }

    /// The model's probability of `x` after `context`, changing nothing and allocating no
    /// nodes.
    pub fn prob(&self, context: &[u32], x: u32) -> f64 {
        debug_assert!(context.len() >= self.depth && x < self.alphabet);
        let (a, ka) = self.prior_terms();
        // The path on the stack: queries are as frequent as updates (FAC-CTS asks every row
        // twice per history).
        let mut path = [0u32; MAX_DEPTH + 1];
        let mut len = 1;
        for &symbol in &context[..self.depth] {
            match self.nodes[path[len - 1] as usize].child(symbol) {
                Some(c) => {
                    path[len] = c;
                    len += 1;
                }
                None => break,
            }
        }
        // Below a missing child the subtree is fresh: it predicts 1/K.
        let mut below = (len <= self.depth).then(|| 1.0 / f64::from(self.alphabet));
        for &n in path[..len].iter().rev() {
            let node = &self.nodes[n as usize];
            let est = node.estimate(x, a, ka);
            below = Some(match below {
                None => est,
                Some(z) => node.stay * est + node.split * z,
            });
        }
        below.expect("the root is on every path")
    }

    /// Learns `x` after `context` and returns its probability before and after.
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
                    self.nodes.push(Node::new(self.alphabet));
                    let parent = &mut self.nodes[node as usize];
                    let i = find(&parent.children, symbol).unwrap_err();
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
            let (est_before, est_after) = node.observe(x, a, ka);
            let (before, after) = match (below_before, below_after) {
                (Some(z_before), Some(z_after)) => {
                    let (stay, split) = (node.stay * est_before, node.split * z_before);
                    let mixture = stay + split;
                    let scale = 1.0 / mixture;
                    node.stay = (keep * stay + switch * split) * scale;
                    node.split = (keep * split + switch * stay) * scale;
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
            before: below_before.expect("the root is on every path"),
            after: below_after.expect("the root is on every path"),
        }
    }

    /// Writes the tree as tensors named `{name}.*`: its shape (depth, alphabet, prior,
    /// budget), per node its weights (`f64`, stay and split), count total and the lengths of
    /// its counts and children, those as flat `u32` pairs, and its clock.
    pub fn save(&self, name: &str, out: &mut TensorWriter) {
        let mut weights = Vec::with_capacity(2 * self.nodes.len());
        let mut sizes = Vec::with_capacity(3 * self.nodes.len());
        let (mut counts, mut children) = (Vec::new(), Vec::new());
        for n in &self.nodes {
            weights.extend([n.stay, n.split]);
            let pairs = n.counts.pairs();
            sizes.extend([n.total, pairs.len() as u32, n.children.len() as u32]);
            counts.extend(pairs.iter().flat_map(|&(s, c)| [s, c]));
            children.extend(n.children.iter().flat_map(|&(s, c)| [s, c]));
        }
        let halves = |v: u64| [v as u32, (v >> 32) as u32];
        let mut shape = vec![
            self.depth as u32,
            self.alphabet,
            u32::from(self.prior == Prior::Kt),
        ];
        shape.extend(halves(self.budget as u64));
        out.u32_vector(&format!("{name}.shape"), &shape);
        out.vector(&format!("{name}.weights"), &weights);
        out.u32_vector(&format!("{name}.sizes"), &sizes);
        out.u32_vector(&format!("{name}.counts"), &counts);
        out.u32_vector(&format!("{name}.children"), &children);
        let mut clock = halves(self.time).to_vec();
        clock.extend(halves(self.refused));
        out.u32_vector(&format!("{name}.clock"), &clock);
    }

    /// Whether `name`'s tensors are in the checkpoint.
    pub fn saved(name: &str, input: &TensorReader<'_>) -> bool {
        input.required_u32(&format!("{name}.shape")).is_ok()
    }

    /// Reads back a tree [`Cts::save`] wrote; refuses tensors that do not form a tree.
    pub fn load(name: &str, input: &TensorReader<'_>) -> Result<Self, CheckpointError> {
        let bad = |why: &str| input.error(format!("{name}: {why}"));
        let shape = input.required_u32(&format!("{name}.shape"))?;
        let weights = input.required(&format!("{name}.weights"))?;
        let sizes = input.required_u32(&format!("{name}.sizes"))?;
        let counts = input.required_u32(&format!("{name}.counts"))?;
        let children = input.required_u32(&format!("{name}.children"))?;
        let clock = input.required_u32(&format!("{name}.clock"))?;
        let long = |v: &[u32]| u64::from(v[0]) | (u64::from(v[1]) << 32);
        if shape.len() != 5
            || shape[0] as usize > MAX_DEPTH
            || shape[1] < 2
            || shape[2] > 1
            || clock.len() != 4
        {
            return Err(bad("its shape or clock is malformed"));
        }
        let prior = if shape[2] == 1 {
            Prior::Kt
        } else {
            Prior::Perks
        };
        let mut tree = Self::new(
            shape[0] as usize,
            shape[1],
            prior,
            long(&shape[3..]) as usize,
        );
        let n = weights.len() / 2;
        if n == 0 || weights.len() != 2 * n || sizes.len() != 3 * n {
            return Err(bad("tensor sizes do not agree"));
        }
        if n > tree.budget {
            return Err(bad("more nodes than its node budget allows"));
        }
        let (mut c, mut h) = (counts.chunks_exact(2), children.chunks_exact(2));
        let mut nodes = Vec::with_capacity(n);
        for (i, (w, s)) in weights
            .chunks_exact(2)
            .zip(sizes.chunks_exact(3))
            .enumerate()
        {
            let pairs = |it: &mut std::slice::ChunksExact<'_, u32>, k: u32| -> Vec<(u32, u32)> {
                it.take(k as usize).map(|p| (p[0], p[1])).collect()
            };
            let node_counts = pairs(&mut c, s[1]);
            let node_children = pairs(&mut h, s[2]);
            let sorted = |v: &[(u32, u32)]| v.windows(2).all(|p| p[0].0 < p[1].0);
            if node_counts.len() != s[1] as usize
                || node_children.len() != s[2] as usize
                || !sorted(&node_counts)
                || !sorted(&node_children)
                || node_counts.iter().any(|&(x, _)| x >= tree.alphabet)
                || node_counts.iter().any(|&(_, k)| k == 0)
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
                counts: Counts::from_pairs(tree.alphabet, node_counts),
                total: s[0],
                stay: w[0],
                split: w[1],
                children: node_children,
            });
        }
        if c.next().is_some() || h.next().is_some() {
            return Err(bad("tensor sizes do not agree"));
        }
        tree.nodes = nodes;
        tree.time = long(&clock[..2]);
        tree.refused = long(&clock[2..]);
        Ok(tree)
    }

    /// Whether `other` is a tree of the same depth, alphabet, prior and budget.
    pub fn same_shape(&self, other: &Self) -> bool {
        (self.depth, self.alphabet, self.prior, self.budget)
            == (other.depth, other.alphabet, other.prior, other.budget)
    }
}
