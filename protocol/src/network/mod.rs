//! Policy networks: the meaning of a weights message.
//!
//! A policy is `pi(a|x) = softmax_a(z(x))` with logits `z(x) = h_beta(x) theta`: a body of
//! tanh layers with parameters beta ends in features `h_beta(x)`, and an output layer
//! `theta` without bias maps them to one logit per action (docs/algorithms.md Section 1). COPS
//! updates theta and beta by different rules, so the flat parameter vector keeps theta as its
//! last block ([`Network::theta_range`]).
//!
//! Both architectures of the thesis are one structure: an input map that cuts the input into
//! windows (the whole input for the MLP; `kernel_rows` consecutive history rows for the CNN,
//! whose kernel spans the full row width, so a convolution is a dense layer applied to every
//! window), then dense tanh layers, then theta. Each weight matrix is stored row-major as
//! `fan_in x fan_out` (`x W + b`).
//!
//! Two ways to evaluate it:
//! * [`Network::probabilities`], one state at a time with a fixed summation order, for the
//!   actors: a state's probabilities are bit-identical whatever batch it comes in
//!   (docs/design.md Section 4), so an action never depends on which copies ran beside it.
//! * [`Network::forward`], [`Forward::jvp`] and [`Forward::vjp`], batched on faer matrix
//!   products for the learner. Batches are cut into fixed chunks of [`CHUNK`] states, each
//!   chunk computed sequentially and reductions summed in chunk order, so the results do not
//!   depend on the number of threads.

mod cnn;
mod mlp;

use std::borrow::Cow;

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use crate::draw::Draw;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

pub use cnn::CnnConfig;
pub use mlp::MlpConfig;

/// States per chunk of a batched evaluation.
pub const CHUNK: usize = 256;

/// The largest input a network takes (values per state).
pub const MAX_INPUT_DIM: usize = 1 << 24;
/// The most actions a network chooses among.
pub const MAX_ACTIONS: usize = 1 << 16;
/// The widest layer (units, or filters).
pub const MAX_UNITS: usize = 1 << 20;
/// The most parameters a network may have (a weights message of 1 GiB in f32).
pub const MAX_PARAMS: usize = 1 << 28;

/// The policy network of a run (the `[network]` config section).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum NetworkConfig {
    Mlp(MlpConfig),
    Cnn(CnnConfig),
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self::Mlp(MlpConfig::default())
    }
}

/// Why a network cannot be built for an environment.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NetworkError {
    #[error("network: {0}")]
    Shape(String),
}

/// How the input is cut into the rows the first layer sees.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Windows {
    /// Offset between consecutive windows (0 for a single window).
    stride: usize,
    /// Values per window: the first layer's fan-in.
    len: usize,
    /// Windows per state: the first layer's rows per state.
    count: usize,
}

/// A dense tanh layer applied to `rows` rows per state.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Layer {
    weights: usize,
    bias: usize,
    rows: usize,
    fan_in: usize,
    fan_out: usize,
    glorot_limit: f64,
}

/// A named block of the flat parameter vector.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct ParamBlock {
    pub name: String,
    pub offset: usize,
    pub shape: Vec<usize>,
}

impl ParamBlock {
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A policy network's structure and parameter layout (the parameters live outside it).
#[derive(Clone, Debug, PartialEq)]
pub struct Network {
    config: NetworkConfig,
    input_dim: usize,
    n_actions: usize,
    windows: Windows,
    layers: Vec<Layer>,
    theta: usize,
    features: usize,
    n_params: usize,
    blocks: Vec<ParamBlock>,
}

impl Network {
    /// The network `config` describes for inputs of `input_dim` values and `n_actions`
    /// actions.
    pub fn new(
        config: &NetworkConfig,
        input_dim: usize,
        n_actions: usize,
    ) -> Result<Self, NetworkError> {
        if input_dim == 0 || n_actions < 2 {
            return Err(NetworkError::Shape(format!(
                "needs input_dim >= 1 and n_actions >= 2, got {input_dim} and {n_actions}"
            )));
        }
        // Sizes come from the wire too (a spec, a run description): bounded before any
        // arithmetic on them, so that nothing overflows or allocates without end.
        if input_dim > MAX_INPUT_DIM || n_actions > MAX_ACTIONS {
            return Err(NetworkError::Shape(format!(
                "input_dim {input_dim} or n_actions {n_actions} beyond the limits {MAX_INPUT_DIM} and {MAX_ACTIONS}"
            )));
        }
        let widest = match config {
            NetworkConfig::Mlp(mlp) => mlp.hidden.iter().copied().max(),
            NetworkConfig::Cnn(cnn) => cnn.hidden.iter().copied().chain([cnn.filters]).max(),
        };
        if widest.is_some_and(|w| w > MAX_UNITS) {
            return Err(NetworkError::Shape(format!(
                "a layer of more than {MAX_UNITS} units"
            )));
        }
        let (windows, shapes) = match config {
            NetworkConfig::Mlp(mlp) => mlp.shapes(input_dim)?,
            NetworkConfig::Cnn(cnn) => cnn.shapes(input_dim)?,
        };
        let size = shapes.iter().try_fold(0usize, |total, shape| {
            let layer = shape
                .fan_in
                .checked_mul(shape.fan_out)?
                .checked_add(shape.fan_out)?;
            total.checked_add(layer)
        });
        if size.is_none_or(|n| n > MAX_PARAMS) {
            return Err(NetworkError::Shape(format!(
                "more than the {MAX_PARAMS} parameters a network may have"
            )));
        }
        let mut offset = 0;
        let mut layers = Vec::new();
        let mut blocks = Vec::new();
        for (i, shape) in shapes.iter().enumerate() {
            let name = |what: &str| format!("{}{}.{what}", shape.name, i);
            blocks.push(ParamBlock {
                name: name("weight"),
                offset,
                shape: vec![shape.fan_in, shape.fan_out],
            });
            let weights = offset;
            offset += shape.fan_in * shape.fan_out;
            blocks.push(ParamBlock {
                name: name("bias"),
                offset,
                shape: vec![shape.fan_out],
            });
            let bias = offset;
            offset += shape.fan_out;
            layers.push(Layer {
                weights,
                bias,
                rows: shape.rows,
                fan_in: shape.fan_in,
                fan_out: shape.fan_out,
                glorot_limit: shape.glorot_limit,
            });
        }
        let Some(last) = layers.last() else {
            return Err(NetworkError::Shape("no hidden layer".into()));
        };
        let features = last.rows * last.fan_out;
        let total = offset + features * n_actions;
        if total > MAX_PARAMS {
            return Err(NetworkError::Shape(format!(
                "{total} parameters, more than the {MAX_PARAMS} a network may have"
            )));
        }
        blocks.push(ParamBlock {
            name: "theta".into(),
            offset,
            shape: vec![features, n_actions],
        });
        let theta = offset;
        offset += features * n_actions;
        Ok(Self {
            config: config.clone(),
            input_dim,
            n_actions,
            windows,
            layers,
            theta,
            features,
            n_params: offset,
            blocks,
        })
    }

    pub fn config(&self) -> &NetworkConfig {
        &self.config
    }

    pub fn input_dim(&self) -> usize {
        self.input_dim
    }

    pub fn n_actions(&self) -> usize {
        self.n_actions
    }

    /// Length of the flat parameter vector.
    pub fn n_params(&self) -> usize {
        self.n_params
    }

    /// Length of the feature vector `h_beta(x)` that theta maps to logits.
    pub fn n_features(&self) -> usize {
        self.features
    }

    /// Where theta (the output layer, `features x n_actions`) sits: the tail of the vector.
    pub fn theta_range(&self) -> std::ops::Range<usize> {
        self.theta..self.n_params
    }

    /// The named blocks of the parameter vector, in order.
    pub fn blocks(&self) -> &[ParamBlock] {
        &self.blocks
    }

    /// Initial parameters: every weight matrix Glorot-uniform, every bias 0 (rllab's
    /// defaults), theta included, from the stream of `rng`.
    pub fn init(&self, rng: &mut impl Draw) -> Vec<f64> {
        self.init_with_theta_limit(rng, None)
    }

    /// [`Network::init`], but theta uniform in `[-limit, limit]` when `theta_limit` is given
    /// (the COPOS code's near-uniform start). The body's draws come first, so the body is
    /// the same as [`Network::init`]'s for the same stream.
    pub fn init_with_theta_limit(&self, rng: &mut impl Draw, theta_limit: Option<f64>) -> Vec<f64> {
        let mut params = vec![0.0; self.n_params];
        for layer in &self.layers {
            let w = &mut params[layer.weights..layer.weights + layer.fan_in * layer.fan_out];
            for v in w {
                *v = (2.0 * rng.unit() - 1.0) * layer.glorot_limit;
            }
        }
        let limit =
            theta_limit.unwrap_or_else(|| (6.0 / (self.features + self.n_actions) as f64).sqrt());
        for v in &mut params[self.theta..] {
            *v = (2.0 * rng.unit() - 1.0) * limit;
        }
        params
    }

    /// A scratch space for [`Network::probabilities`].
    pub fn row_scratch(&self) -> RowScratch {
        RowScratch {
            layers: self
                .layers
                .iter()
                .map(|l| vec![0.0; l.rows * l.fan_out])
                .collect(),
            logits: vec![0.0; self.n_actions],
        }
    }

    /// The action probabilities of one state, with a fixed summation order: the result is
    /// the same whatever else is being evaluated. `probs` has `n_actions` entries.
    pub fn probabilities(
        &self,
        params: &[f64],
        input: &[f32],
        scratch: &mut RowScratch,
        probs: &mut [f64],
    ) {
        debug_assert_eq!(params.len(), self.n_params);
        debug_assert_eq!(input.len(), self.input_dim);
        for (l, layer) in self.layers.iter().enumerate() {
            let (done, rest) = scratch.layers.split_at_mut(l);
            let out = &mut rest[0];
            let w = &params[layer.weights..layer.weights + layer.fan_in * layer.fan_out];
            let b = &params[layer.bias..layer.bias + layer.fan_out];
            for r in 0..layer.rows {
                let row = &mut out[r * layer.fan_out..(r + 1) * layer.fan_out];
                row.copy_from_slice(b);
                // y += x_k * W[k, :] in k order: vectorises across outputs, and every output
                // is summed in the same order whatever the batch.
                if l == 0 {
                    let start = r * self.windows.stride;
                    let x = &input[start..start + layer.fan_in];
                    for (k, &xk) in x.iter().enumerate() {
                        axpy(
                            f64::from(xk),
                            &w[k * layer.fan_out..(k + 1) * layer.fan_out],
                            row,
                        );
                    }
                } else {
                    let x = &done[l - 1][r * layer.fan_in..(r + 1) * layer.fan_in];
                    for (k, &xk) in x.iter().enumerate() {
                        axpy(xk, &w[k * layer.fan_out..(k + 1) * layer.fan_out], row);
                    }
                }
                for v in row.iter_mut() {
                    *v = tanh(*v);
                }
            }
        }
        let h = scratch.layers.last().expect("at least one layer");
        let theta = &params[self.theta..];
        let logits = &mut scratch.logits;
        logits.fill(0.0);
        let a = self.n_actions;
        for (k, &hk) in h.iter().enumerate() {
            axpy(hk, &theta[k * a..(k + 1) * a], logits);
        }
        softmax(logits, probs);
    }

    /// [`Network::probabilities`] for each row of `inputs` (`n x input_dim`) into `probs`
    /// (`n x n_actions`): row by row, so each row's result is independent of the batch.
    pub fn probabilities_batch(
        &self,
        params: &[f64],
        inputs: &[f32],
        scratch: &mut RowScratch,
        probs: &mut [f64],
    ) {
        for (x, p) in inputs
            .chunks_exact(self.input_dim)
            .zip(probs.chunks_exact_mut(self.n_actions))
        {
            self.probabilities(params, x, scratch, p);
        }
    }

    /// Evaluates a batch of `n` states (`inputs` is `n x input_dim`, row-major) and keeps what
    /// the JVP and VJP need.
    pub fn forward(&self, params: &[f64], inputs: &[f32]) -> Forward<'_> {
        assert_eq!(params.len(), self.n_params, "parameter vector length");
        assert_eq!(inputs.len() % self.input_dim, 0, "inputs is n x input_dim");
        let n = inputs.len() / self.input_dim;
        let a = self.n_actions;
        let mut chunks: Vec<Chunk> = (0..n.div_ceil(CHUNK))
            .map(|c| Chunk::new(self, (n - c * CHUNK).min(CHUNK)))
            .collect();
        let mut logits = vec![0.0; n * a];
        let mut probs = vec![0.0; n * a];
        chunks
            .par_iter_mut()
            .zip(inputs.par_chunks(CHUNK * self.input_dim))
            .zip(
                logits
                    .par_chunks_mut(CHUNK * a)
                    .zip(probs.par_chunks_mut(CHUNK * a)),
            )
            .for_each(|((chunk, x), (z, p))| chunk.forward(self, params, x, z, p));
        Forward {
            net: self,
            params: Cow::Owned(params.to_vec()),
            n,
            chunks,
            logits,
            probs,
        }
    }

    fn window_input(&self, x: &[f32], n: usize, out: &mut [f64]) {
        let w = self.windows;
        let mut o = 0;
        for state in x.chunks_exact(self.input_dim).take(n) {
            for r in 0..w.count {
                for &v in &state[r * w.stride..r * w.stride + w.len] {
                    out[o] = f64::from(v);
                    o += 1;
                }
            }
        }
    }
}

/// Buffers for [`Network::probabilities`], reused across states.
#[derive(Clone, Debug)]
pub struct RowScratch {
    layers: Vec<Vec<f64>>,
    logits: Vec<f64>,
}

/// tanh through `exp`: within 4e-16 of the exact value (absolute), about twice as fast as
/// the C library's, whose `expm1` dominated the forward pass. Both evaluation paths use it,
/// so actor and learner agree to rounding.
#[inline]
pub fn tanh(x: f64) -> f64 {
    1.0 - 2.0 / ((2.0 * x).exp() + 1.0)
}

#[inline]
fn axpy(alpha: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += alpha * xi;
    }
}

/// Numerically stable softmax of `logits` into `probs`.
#[inline]
pub fn softmax(logits: &[f64], probs: &mut [f64]) {
    let max = logits.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut sum = 0.0;
    for (p, &z) in probs.iter_mut().zip(logits) {
        *p = (z - max).exp();
        sum += *p;
    }
    for p in probs.iter_mut() {
        *p /= sum;
    }
}

/// One chunk's activations and the scratch its tangents and cotangents use.
struct Chunk {
    n: usize,
    /// The first layer's input rows: `(n * windows.count) x windows.len`.
    input: Vec<f64>,
    /// Each layer's output `(n * rows) x fan_out`, after tanh.
    hidden: Vec<Vec<f64>>,
    /// Per-layer scratch of the same shapes, for tangents and cotangents.
    scratch: Vec<Vec<f64>>,
}

fn mat(data: &[f64], rows: usize, cols: usize) -> MatRef<'_, f64> {
    MatRef::from_row_major_slice(data, rows, cols)
}

/// The `rows x cols` block of `params` that starts at `offset`.
fn block(params: &[f64], offset: usize, rows: usize, cols: usize) -> MatRef<'_, f64> {
    mat(&params[offset..offset + rows * cols], rows, cols)
}

fn mat_mut(data: &mut [f64], rows: usize, cols: usize) -> MatMut<'_, f64> {
    MatMut::from_row_major_slice_mut(data, rows, cols)
}

/// `dst (+)= lhs * rhs`, sequential (the chunking is the parallelism).
fn gemm(dst: MatMut<'_, f64>, accum: Accum, lhs: MatRef<'_, f64>, rhs: MatRef<'_, f64>) {
    matmul(dst, accum, lhs, rhs, 1.0, Par::Seq);
    clear_upper_vector_state();
}

/// faer's AVX-512 kernels return with the upper halves of the vector registers dirty; the
/// SSE code after them (libm's `exp` among it) then runs many times slower. `vzeroupper`
/// clears that state.
#[inline]
fn clear_upper_vector_state() {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx")]
        fn zero_upper() {
            std::arch::x86_64::_mm256_zeroupper();
        }
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU supports AVX, checked just above.
            unsafe { zero_upper() }
        }
    }
}

impl Chunk {
    fn new(net: &Network, n: usize) -> Self {
        let shapes: Vec<Vec<f64>> = net
            .layers
            .iter()
            .map(|l| vec![0.0; n * l.rows * l.fan_out])
            .collect();
        Self {
            n,
            input: vec![0.0; n * net.windows.count * net.windows.len],
            hidden: shapes.clone(),
            scratch: shapes,
        }
    }

    /// The input of layer `l` as a `(n * rows) x fan_in` matrix.
    fn layer_input<'a>(&'a self, net: &Network, l: usize) -> MatRef<'a, f64> {
        let layer = net.layers[l];
        let data = if l == 0 {
            &self.input
        } else {
            &self.hidden[l - 1]
        };
        mat(data, self.n * layer.rows, layer.fan_in)
    }

    fn forward(&mut self, net: &Network, params: &[f64], x: &[f32], z: &mut [f64], p: &mut [f64]) {
        let n = self.n;
        net.window_input(x, n, &mut self.input);
        for (l, layer) in net.layers.iter().enumerate() {
            let w = block(params, layer.weights, layer.fan_in, layer.fan_out);
            let bias = &params[layer.bias..layer.bias + layer.fan_out];
            let mut out = std::mem::take(&mut self.hidden[l]);
            for row in out.chunks_exact_mut(layer.fan_out) {
                row.copy_from_slice(bias);
            }
            gemm(
                mat_mut(&mut out, n * layer.rows, layer.fan_out),
                Accum::Add,
                self.layer_input(net, l),
                w,
            );
            for v in out.iter_mut() {
                *v = tanh(*v);
            }
            self.hidden[l] = out;
        }
        let a = net.n_actions;
        let h = mat(self.hidden.last().unwrap(), n, net.features);
        let theta = block(params, net.theta, net.features, a);
        gemm(mat_mut(z, n, a), Accum::Replace, h, theta);
        for (zi, pi) in z.chunks_exact(a).zip(p.chunks_exact_mut(a)) {
            softmax(zi, pi);
        }
    }

    /// `out = J v` for this chunk's states (`out` is `n x n_actions`).
    fn jvp(&mut self, net: &Network, params: &[f64], v: &[f64], out: &mut [f64]) {
        let n = self.n;
        for (l, layer) in net.layers.iter().enumerate() {
            let mut d = std::mem::take(&mut self.scratch[l]);
            let db = &v[layer.bias..layer.bias + layer.fan_out];
            for row in d.chunks_exact_mut(layer.fan_out) {
                row.copy_from_slice(db);
            }
            let rows = n * layer.rows;
            let dw = block(v, layer.weights, layer.fan_in, layer.fan_out);
            gemm(
                mat_mut(&mut d, rows, layer.fan_out),
                Accum::Add,
                self.layer_input(net, l),
                dw,
            );
            if l > 0 {
                let w = block(params, layer.weights, layer.fan_in, layer.fan_out);
                let prev = mat(&self.scratch[l - 1], rows, layer.fan_in);
                gemm(mat_mut(&mut d, rows, layer.fan_out), Accum::Add, prev, w);
            }
            for (di, hi) in d.iter_mut().zip(&self.hidden[l]) {
                *di *= 1.0 - hi * hi;
            }
            self.scratch[l] = d;
        }
        let a = net.n_actions;
        let f = net.features;
        let h = mat(self.hidden.last().unwrap(), n, f);
        let dh = mat(self.scratch.last().unwrap(), n, f);
        let theta = block(params, net.theta, f, a);
        let dtheta = block(v, net.theta, f, a);
        gemm(mat_mut(out, n, a), Accum::Replace, h, dtheta);
        gemm(mat_mut(out, n, a), Accum::Add, dh, theta);
    }

    /// `grad += sum_i J_i^T c_i` for this chunk (`cot` is `n x n_actions`).
    fn vjp(&mut self, net: &Network, params: &[f64], cot: &[f64], grad: &mut [f64]) {
        let n = self.n;
        let a = net.n_actions;
        let f = net.features;
        let c = mat(cot, n, a);
        let h = mat(self.hidden.last().unwrap(), n, f);
        let theta = block(params, net.theta, f, a);
        {
            let (_, g_theta) = grad.split_at_mut(net.theta);
            gemm(mat_mut(g_theta, f, a), Accum::Add, h.transpose(), c);
        }
        let last = net.layers.len() - 1;
        gemm(
            mat_mut(&mut self.scratch[last], n, f),
            Accum::Replace,
            c,
            theta.transpose(),
        );
        for l in (0..net.layers.len()).rev() {
            let layer = net.layers[l];
            let rows = n * layer.rows;
            let mut g = std::mem::take(&mut self.scratch[l]);
            for (gi, hi) in g.iter_mut().zip(&self.hidden[l]) {
                *gi *= 1.0 - hi * hi;
            }
            let gm = mat(&g, rows, layer.fan_out);
            {
                let gw = &mut grad[layer.weights..layer.weights + layer.fan_in * layer.fan_out];
                gemm(
                    mat_mut(gw, layer.fan_in, layer.fan_out),
                    Accum::Add,
                    self.layer_input(net, l).transpose(),
                    gm,
                );
            }
            let gb = &mut grad[layer.bias..layer.bias + layer.fan_out];
            for row in g.chunks_exact(layer.fan_out) {
                for (b, v) in gb.iter_mut().zip(row) {
                    *b += v;
                }
            }
            if l > 0 {
                let w = block(params, layer.weights, layer.fan_in, layer.fan_out);
                gemm(
                    mat_mut(&mut self.scratch[l - 1], rows, layer.fan_in),
                    Accum::Replace,
                    gm,
                    w.transpose(),
                );
            }
            self.scratch[l] = g;
        }
    }
}

/// A batch evaluated at fixed parameters: logits, probabilities, and the activations the
/// JVP and VJP reuse.
pub struct Forward<'n> {
    net: &'n Network,
    /// Owned, or borrowed from the batch a selection was taken from.
    params: Cow<'n, [f64]>,
    n: usize,
    chunks: Vec<Chunk>,
    logits: Vec<f64>,
    probs: Vec<f64>,
}

impl Forward<'_> {
    /// Number of states.
    pub fn len(&self) -> usize {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    pub fn network(&self) -> &Network {
        self.net
    }

    /// The parameters the batch was evaluated at.
    pub fn params(&self) -> &[f64] {
        &self.params
    }

    /// Logits, `n x n_actions` row-major.
    pub fn logits(&self) -> &[f64] {
        &self.logits
    }

    /// Probabilities, `n x n_actions` row-major.
    pub fn probs(&self) -> &[f64] {
        &self.probs
    }

    /// The states `rows` (indices into this batch, repeats allowed) as a batch of their own,
    /// without evaluating the network again: the stored activations are copied. Since a
    /// state's activations do not depend on the batch it is in, this equals
    /// `network().forward(params(), those states' inputs)` bit for bit, which is what the
    /// minibatch fits over a fixed batch rely on (a test checks it).
    pub fn select(&self, rows: &[usize]) -> Forward<'_> {
        let net = self.net;
        let a = net.n_actions;
        let in_len = net.windows.count * net.windows.len;
        let chunks: Vec<Chunk> = rows
            .chunks(CHUNK)
            .map(|part| {
                let mut chunk = Chunk::new(net, part.len());
                for (k, &i) in part.iter().enumerate() {
                    assert!(i < self.n, "row {i} of a batch of {}", self.n);
                    let (from, j) = (&self.chunks[i / CHUNK], i % CHUNK);
                    chunk.input[k * in_len..(k + 1) * in_len]
                        .copy_from_slice(&from.input[j * in_len..(j + 1) * in_len]);
                    for (l, layer) in net.layers.iter().enumerate() {
                        let len = layer.rows * layer.fan_out;
                        chunk.hidden[l][k * len..(k + 1) * len]
                            .copy_from_slice(&from.hidden[l][j * len..(j + 1) * len]);
                    }
                }
                chunk
            })
            .collect();
        let pick = |all: &[f64]| -> Vec<f64> {
            rows.iter()
                .flat_map(|&i| all[i * a..(i + 1) * a].iter().copied())
                .collect()
        };
        Forward {
            net,
            params: Cow::Borrowed(&self.params),
            n: rows.len(),
            chunks,
            logits: pick(&self.logits),
            probs: pick(&self.probs),
        }
    }

    /// `out_i = J_i v` for every state: the logits' directional derivative along `v`
    /// (`out` is `n x n_actions`).
    pub fn jvp(&mut self, v: &[f64], out: &mut [f64]) {
        let net = self.net;
        assert_eq!(v.len(), net.n_params);
        assert_eq!(out.len(), self.n * net.n_actions);
        let params = &self.params;
        let a = net.n_actions;
        self.chunks
            .par_iter_mut()
            .zip(out.par_chunks_mut(CHUNK * a))
            .for_each(|(chunk, o)| chunk.jvp(net, params, v, o));
    }

    /// `sum_i J_i^T c_i`: backpropagates per-state logit cotangents (`cot` is
    /// `n x n_actions`) into a parameter-space vector.
    pub fn vjp(&mut self, cot: &[f64]) -> Vec<f64> {
        let net = self.net;
        assert_eq!(cot.len(), self.n * net.n_actions);
        let params = &self.params;
        let a = net.n_actions;
        let partial: Vec<Vec<f64>> = self
            .chunks
            .par_iter_mut()
            .zip(cot.par_chunks(CHUNK * a))
            .map(|(chunk, c)| {
                let mut g = vec![0.0; net.n_params];
                chunk.vjp(net, params, c, &mut g);
                g
            })
            .collect();
        // Summed in chunk order: the same result for any thread count.
        let mut grad = vec![0.0; net.n_params];
        for g in &partial {
            for (acc, v) in grad.iter_mut().zip(g) {
                *acc += v;
            }
        }
        grad
    }
}

/// A layer's shape, as an architecture describes it.
struct LayerShape {
    name: &'static str,
    rows: usize,
    fan_in: usize,
    fan_out: usize,
    glorot_limit: f64,
}

#[cfg(test)]
mod tests;
