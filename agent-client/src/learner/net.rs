//! The dueling MLP of Eq. 1 over one flat parameter vector.
//!
//! Parameters live in one `Vec<f32>` laid out exactly as
//! [`DuelingSpec::architecture`]: per dense layer `weight` `[out, in]` row-major, then `bias`.
//! One flat vector makes export/import a copy, and Adam, clipping and Polyak averaging a
//! single loop. Matrices are borrowed as nalgebra views with explicit strides, so the same
//! storage serves as `W` (row-major view) and `W^T` (column-major view) without copies.
//!
//! Batched activations are `[features, batch]` column-major (one sample per contiguous
//! column). Only nalgebra's `gemm` dispatches to `matrixmultiply`; its `gemm_tr` and
//! `tr_mul_to` loop over per-column dot products (see `benches/learner.rs`), so transposes are
//! expressed as strided views fed to `gemm`.

use nalgebra::{DMatrix, DMatrixView, Dyn, MatrixView, MatrixViewMut};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use xface_protocol::model::params::{Architecture, DuelingSpec};

use super::error::LearnerError;

/// One dense layer's place in the graph and in the flat parameter vector.
#[derive(Clone, Debug)]
pub(crate) struct LayerInfo {
    pub(crate) name: String,
    pub(crate) fan_in: usize,
    pub(crate) fan_out: usize,
    pub(crate) w_off: usize,
    pub(crate) b_off: usize,
    /// Layer feeding this one; `None` for the network input.
    pub(crate) parent: Option<usize>,
    /// Hidden layers use ReLU; the two stream outputs are linear.
    pub(crate) relu: bool,
}

/// Layer graph derived from a [`DuelingSpec`].
#[derive(Clone, Debug)]
pub(crate) struct Topology {
    pub(crate) spec: DuelingSpec,
    pub(crate) arch: Architecture,
    pub(crate) layers: Vec<LayerInfo>,
    pub(crate) input: usize,
    pub(crate) actions: usize,
    pub(crate) value_out: usize,
    pub(crate) adv_out: usize,
    pub(crate) n_params: usize,
}

impl Topology {
    pub(crate) fn new(spec: &DuelingSpec) -> Result<Self, LearnerError> {
        let bad = |why: &str| Err(LearnerError::InvalidSpec(why.to_string()));
        if spec.input == 0 {
            return bad("input width is 0");
        }
        if spec.trunk.is_empty() {
            return bad("the trunk needs at least one hidden layer");
        }
        if !(1..=255).contains(&spec.actions) {
            return bad("actions must be in 1..=255 (stored as u8)");
        }
        let all_hidden = spec
            .trunk
            .iter()
            .chain(&spec.value_hidden)
            .chain(&spec.advantage_hidden);
        if all_hidden.into_iter().any(|&w| w == 0) {
            return bad("a hidden layer has width 0");
        }
        let nt = spec.trunk.len();
        let nv = spec.value_hidden.len();
        let na = spec.advantage_hidden.len();
        let value_out = nt + nv;
        let adv_out = value_out + 1 + na;
        let mut layers = Vec::new();
        let mut off = 0usize;
        for (i, (name, fan_in, fan_out)) in spec.layers().into_iter().enumerate() {
            let parent = if i == 0 {
                None
            } else if i < nt || (i > nt && i <= value_out) || (i > value_out + 1) {
                // Inside the trunk or inside a stream: fed by the previous layer.
                Some(i - 1)
            } else {
                // First layer of either stream: fed by the last trunk layer.
                Some(nt - 1)
            };
            let (fan_in, fan_out) = (fan_in as usize, fan_out as usize);
            let w_off = off;
            let b_off = w_off + fan_in * fan_out;
            off = b_off + fan_out;
            layers.push(LayerInfo {
                name,
                fan_in,
                fan_out,
                w_off,
                b_off,
                parent,
                relu: i != value_out && i != adv_out,
            });
        }
        let arch = spec.architecture();
        debug_assert_eq!(arch.param_count(), off);
        Ok(Self {
            spec: spec.clone(),
            arch,
            layers,
            input: spec.input as usize,
            actions: spec.actions as usize,
            value_out,
            adv_out,
            n_params: off,
        })
    }

    /// PyTorch's `nn.Linear` default: U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weight and bias,
    /// so learning-rate settings carry over from PyTorch recipes.
    pub(crate) fn init_params(&self, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let mut p = vec![0.0f32; self.n_params];
        for l in &self.layers {
            let bound = 1.0 / (l.fan_in as f32).sqrt();
            for v in &mut p[l.w_off..l.b_off + l.fan_out] {
                *v = rng.random_range(-bound..bound);
            }
        }
        p
    }
}

/// A matrix view with run-time strides (how transposes are expressed without copies).
type Strided<'a> = MatrixView<'a, f32, Dyn, Dyn, Dyn, Dyn>;

/// `W` as an `[out, in]` matrix over its row-major storage.
fn weight_view<'a>(params: &'a [f32], l: &LayerInfo) -> Strided<'a> {
    let w = &params[l.w_off..l.b_off];
    Strided::from_slice_with_strides_generic(
        w,
        Dyn(l.fan_out),
        Dyn(l.fan_in),
        Dyn(l.fan_in),
        Dyn(1),
    )
}

/// `W^T` as an `[in, out]` matrix: row-major `[out, in]` is column-major `[in, out]`.
fn weight_t_view<'a>(params: &'a [f32], l: &LayerInfo) -> DMatrixView<'a, f32> {
    DMatrixView::from_slice(&params[l.w_off..l.b_off], l.fan_in, l.fan_out)
}

/// The first `cols` columns of a `[rows, *]` column-major buffer, transposed: `[cols, rows]`.
fn transposed_prefix(data: &[f32], rows: usize, cols: usize) -> Strided<'_> {
    Strided::from_slice_with_strides_generic(
        &data[..rows * cols],
        Dyn(cols),
        Dyn(rows),
        Dyn(rows),
        Dyn(1),
    )
}

/// Whether nalgebra's `gemm` takes the matrixmultiply path for these dimensions (all > 5).
///
/// Below that it falls back to per-column `gemv`, whose `axcpy_uninit` (nalgebra 0.35.0)
/// iterates over the raw strided slice length instead of the vector length: with a view of
/// row stride != 1 it indexes out of bounds (a debug-build abort, undefined behaviour in
/// release). So strided views only ever reach `gemm` when this holds; small layers use the
/// contiguous loops next to each call.
fn uses_matrixmultiply(dims: &[usize]) -> bool {
    dims.iter().all(|&d| d > 5)
}

/// Dot product with 16 independent accumulators: LLVM vectorises it (SSE2 on the baseline
/// target, 4 registers to hide add latency) without fast-math. Measured faster than 8 lanes
/// and than blocking 4 rows per pass (the latter defeats vectorisation).
#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    const L: usize = 16;
    let mut acc = [0.0f32; L];
    let (ac, ar) = a.split_at(a.len() - a.len() % L);
    let (bc, br) = b.split_at(ac.len());
    for (x, y) in ac.chunks_exact(L).zip(bc.chunks_exact(L)) {
        for k in 0..L {
            acc[k] += x[k] * y[k];
        }
    }
    let mut s = acc.iter().sum::<f32>();
    for (x, y) in ar.iter().zip(br) {
        s += x * y;
    }
    s
}

/// `y = act(W x + b)` for one state.
fn dense_one(params: &[f32], l: &LayerInfo, x: &[f32], y: &mut [f32]) {
    let w = &params[l.w_off..l.b_off];
    let b = &params[l.b_off..l.b_off + l.fan_out];
    for (yo, row) in y.iter_mut().zip(w.chunks_exact(l.fan_in)) {
        *yo = dot(row, x);
    }
    for (v, bias) in y.iter_mut().zip(b) {
        *v += bias;
        if l.relu && *v < 0.0 {
            *v = 0.0;
        }
    }
}

/// Writes Eq. 1, `Q = V + A - mean(A)`, into `q`.
#[inline]
fn combine(v: f32, a: &[f32], q: &mut [f32]) {
    let mean = a.iter().sum::<f32>() / a.len() as f32;
    for (qk, ak) in q.iter_mut().zip(a) {
        *qk = v + ak - mean;
    }
}

/// The dueling Q-network: parameters plus single-state scratch buffers.
#[derive(Clone, Debug)]
pub struct DuelingNet {
    pub(crate) topo: Topology,
    pub(crate) params: Vec<f32>,
    /// Per-layer outputs of the last [`DuelingNet::forward_one`].
    outs: Vec<Vec<f32>>,
    q: Vec<f32>,
}

impl DuelingNet {
    /// A freshly initialised network (PyTorch `nn.Linear` init) from an explicit seed stream.
    pub fn new(spec: &DuelingSpec, rng: &mut ChaCha8Rng) -> Result<Self, LearnerError> {
        let topo = Topology::new(spec)?;
        let params = topo.init_params(rng);
        Ok(Self::from_parts(topo, params))
    }

    pub(crate) fn from_parts(topo: Topology, params: Vec<f32>) -> Self {
        let outs = topo.layers.iter().map(|l| vec![0.0; l.fan_out]).collect();
        let q = vec![0.0; topo.actions];
        Self {
            topo,
            params,
            outs,
            q,
        }
    }

    pub fn spec(&self) -> &DuelingSpec {
        &self.topo.spec
    }

    pub fn architecture(&self) -> &Architecture {
        &self.topo.arch
    }

    pub fn param_count(&self) -> usize {
        self.topo.n_params
    }

    /// All parameters, flat, in [`DuelingSpec::architecture`] order.
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// Q-values of one state. Allocation-free; keeps every layer's output for
    /// [`DuelingNet::layer_outputs`].
    pub fn forward_one(&mut self, state: &[f32]) -> Result<&[f32], LearnerError> {
        if state.len() != self.topo.input {
            return Err(LearnerError::StateLen {
                expected: self.topo.input,
                got: state.len(),
            });
        }
        for (i, l) in self.topo.layers.iter().enumerate() {
            let (done, rest) = self.outs.split_at_mut(i);
            let x: &[f32] = match l.parent {
                None => state,
                Some(p) => &done[p],
            };
            dense_one(&self.params, l, x, &mut rest[0]);
        }
        let v = self.outs[self.topo.value_out][0];
        combine(v, &self.outs[self.topo.adv_out], &mut self.q);
        Ok(&self.q)
    }

    /// Each dense layer's output vector (post-ReLU for hidden layers) from the last
    /// [`DuelingNet::forward_one`], in architecture order, named like `trunk.0`, `value.out`.
    pub fn layer_outputs(&self) -> impl Iterator<Item = (&str, &[f32])> {
        self.topo
            .layers
            .iter()
            .zip(&self.outs)
            .map(|(l, o)| (l.name.as_str(), o.as_slice()))
    }

    /// Q-values of a batch, `[actions, batch]` (allocates; for tools and tests, not the
    /// training loop, which uses preallocated `BatchActs`).
    pub fn forward_batch(&self, states: &DMatrix<f32>) -> Result<DMatrix<f32>, LearnerError> {
        if states.nrows() != self.topo.input {
            return Err(LearnerError::StateLen {
                expected: self.topo.input,
                got: states.nrows(),
            });
        }
        let mut acts = BatchActs::new(&self.topo, states.ncols());
        acts.forward(&self.topo, &self.params, states.as_slice());
        Ok(acts.q)
    }
}

/// Preallocated activations for a batch of `cols` states.
#[derive(Clone, Debug)]
pub(crate) struct BatchActs {
    pub(crate) cols: usize,
    /// Per layer `[out, cols]`: post-ReLU for hidden layers, raw for stream outputs.
    pub(crate) h: Vec<DMatrix<f32>>,
    /// `[actions, cols]`.
    pub(crate) q: DMatrix<f32>,
}

impl BatchActs {
    pub(crate) fn new(topo: &Topology, cols: usize) -> Self {
        Self {
            cols,
            h: topo
                .layers
                .iter()
                .map(|l| DMatrix::zeros(l.fan_out, cols))
                .collect(),
            q: DMatrix::zeros(topo.actions, cols),
        }
    }

    /// Forward pass over `input`, `[in, cols]` column-major; allocation-free.
    pub(crate) fn forward(&mut self, topo: &Topology, params: &[f32], input: &[f32]) {
        debug_assert_eq!(input.len(), topo.input * self.cols);
        for (i, l) in topo.layers.iter().enumerate() {
            let (done, rest) = self.h.split_at_mut(i);
            let z = &mut rest[0];
            let x = match l.parent {
                None => input,
                Some(p) => done[p].as_slice(),
            };
            if uses_matrixmultiply(&[l.fan_out, self.cols, l.fan_in]) {
                let xv = DMatrixView::from_slice(x, l.fan_in, self.cols);
                z.gemm(1.0, &weight_view(params, l), &xv, 0.0);
            } else {
                // Small layer: W rows and x columns are both contiguous, so dot products.
                let w = &params[l.w_off..l.b_off];
                for (j, zc) in z.as_mut_slice().chunks_exact_mut(l.fan_out).enumerate() {
                    let xc = &x[j * l.fan_in..(j + 1) * l.fan_in];
                    for (o, zv) in zc.iter_mut().enumerate() {
                        *zv = dot(&w[o * l.fan_in..(o + 1) * l.fan_in], xc);
                    }
                }
            }
            let b = &params[l.b_off..l.b_off + l.fan_out];
            for col in z.as_mut_slice().chunks_exact_mut(l.fan_out) {
                for (v, bias) in col.iter_mut().zip(b) {
                    *v += bias;
                    if l.relu && *v < 0.0 {
                        *v = 0.0;
                    }
                }
            }
        }
        let a = topo.actions;
        let vs = self.h[topo.value_out].as_slice();
        let advs = self.h[topo.adv_out].as_slice();
        for ((q, &v), adv) in self
            .q
            .as_mut_slice()
            .chunks_exact_mut(a)
            .zip(vs)
            .zip(advs.chunks_exact(a))
        {
            combine(v, adv, q);
        }
    }
}

/// Backward pass over the first `batch` columns of `acts`, given `dz` of both stream
/// outputs already filled in (`dz[value_out]`, `dz[adv_out]`, each `[out, batch]`).
/// Writes every parameter gradient into `grads` (overwrites). Allocation-free.
pub(crate) fn backward(
    topo: &Topology,
    params: &[f32],
    input: &[f32],
    acts: &BatchActs,
    dz: &mut [DMatrix<f32>],
    touched: &mut [bool],
    grads: &mut [f32],
) {
    let batch = dz[topo.value_out].ncols();
    touched.iter_mut().for_each(|t| *t = false);
    for i in (0..topo.layers.len()).rev() {
        let l = &topo.layers[i];
        let (before, rest) = dz.split_at_mut(i);
        let d = &mut rest[0];
        let h = &acts.h[i].as_slice()[..l.fan_out * batch];
        if l.relu {
            // dz currently holds dL/dh; ReLU passes it where the unit was active.
            for (g, &hv) in d.as_mut_slice().iter_mut().zip(h) {
                if hv <= 0.0 {
                    *g = 0.0;
                }
            }
        }
        let (gw, gb) = grads[l.w_off..l.b_off + l.fan_out].split_at_mut(l.fan_in * l.fan_out);
        if uses_matrixmultiply(&[l.fan_out, l.fan_in, batch]) {
            let x_t = match l.parent {
                None => transposed_prefix(input, l.fan_in, batch),
                Some(p) => transposed_prefix(acts.h[p].as_slice(), l.fan_in, batch),
            };
            let mut gw = MatrixViewMut::<f32, Dyn, Dyn, Dyn, Dyn>::from_slice_with_strides_generic(
                gw,
                Dyn(l.fan_out),
                Dyn(l.fan_in),
                Dyn(l.fan_in),
                Dyn(1),
            );
            gw.gemm(1.0, &*d, &x_t, 0.0);
        } else {
            // Small layer: each dW row (contiguous) accumulates contiguous input columns.
            let x = match l.parent {
                None => input,
                Some(p) => acts.h[p].as_slice(),
            };
            gw.iter_mut().for_each(|g| *g = 0.0);
            for (j, dc) in d.as_slice().chunks_exact(l.fan_out).enumerate() {
                let xc = &x[j * l.fan_in..(j + 1) * l.fan_in];
                for (row, &dv) in gw.chunks_exact_mut(l.fan_in).zip(dc) {
                    for (g, &xv) in row.iter_mut().zip(xc) {
                        *g += dv * xv;
                    }
                }
            }
        }
        gb.iter_mut().for_each(|g| *g = 0.0);
        for col in d.as_slice().chunks_exact(l.fan_out) {
            for (g, v) in gb.iter_mut().zip(col) {
                *g += v;
            }
        }
        if let Some(p) = l.parent {
            // The last trunk layer feeds both streams: the second contribution accumulates.
            let beta = if touched[p] { 1.0 } else { 0.0 };
            before[p].gemm(1.0, &weight_t_view(params, l), &*d, beta);
            touched[p] = true;
        }
    }
}
