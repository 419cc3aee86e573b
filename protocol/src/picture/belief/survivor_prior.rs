//! The survivor prior: a log-linear intensity over map features, its `.xfm` model, and the
//! Newton step that fits it (online, and across missions in training).

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::codec::DecodeError;
use crate::model::file::{ModelMeta, QuantModel};
use crate::model::params::{Architecture, ParamSet, TensorSpec};
use crate::picture::map::Map;

/// Number of prior features per cell.
pub const FEATURES: usize = 8;

/// The features, in order (the prior model's input layout).
pub const FEATURE_NAMES: [&str; FEATURES] = [
    "blocked_r1",
    "blocked_r2",
    "blocked_r4",
    "near_dense_rubble",
    "near_loose_rubble",
    "building_edge",
    "base_distance",
    "near_confirmed",
];

/// Index of the one feature that changes during a mission.
pub const NEAR_CONFIRMED: usize = 7;
/// Index of the dense-rubble feature, the one weight adapted online by default.
pub const NEAR_DENSE_RUBBLE: usize = 3;
/// Kernel width (cells) of the nearness to confirmed survivors.
pub(super) const NEAR_SIGMA: f64 = 3.0;
/// The kernel is cut at this Chebyshev radius (3 sigma).
pub(super) const NEAR_RADIUS: i32 = 9;
/// "Near" rubble: within this Chebyshev distance of a rubble cell.
const RUBBLE_REACH: u32 = 2;

/// Name of the prior model's one weight tensor in the `.xfm` file.
pub const PRIOR_TENSOR: &str = "prior.weight";

/// No cell's prior is a certainty.
pub(super) const MAX_PRIOR: f64 = 0.999;
/// Weights are kept in this box, so `exp` never overflows whatever the data.
pub(super) const MAX_WEIGHT: f64 = 8.0;

/// A prior model that could not be read.
#[derive(Debug, Error)]
pub enum PriorError {
    #[error("prior model: {0}")]
    Decode(#[from] DecodeError),
    #[error("prior model: {0}")]
    Layout(String),
}

/// The survivor prior's parameters: one weight per feature.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PriorModel {
    pub weights: [f64; FEATURES],
    /// Version of the federated model it came from (0: never federated).
    pub version: u64,
}

impl Default for PriorModel {
    /// All weights 0: the uniform prior.
    fn default() -> Self {
        Self {
            weights: [0.0; FEATURES],
            version: 0,
        }
    }
}

impl PriorModel {
    /// The `.xfm` architecture: one `[1, FEATURES]` weight tensor.
    pub fn architecture() -> Architecture {
        Architecture {
            tensors: vec![TensorSpec::new(PRIOR_TENSOR, &[1, FEATURES as u32])],
        }
    }

    pub fn to_params(&self) -> ParamSet {
        ParamSet {
            arch: Self::architecture(),
            values: vec![self.weights.iter().map(|&w| w as f32).collect()],
        }
    }

    pub fn from_params(p: &ParamSet, version: u64) -> Result<Self, PriorError> {
        crate::model::file::check_arch(&Self::architecture(), &p.arch)
            .map_err(|e| PriorError::Layout(e.to_string()))?;
        let mut weights = [0.0; FEATURES];
        for (w, &v) in weights.iter_mut().zip(&p.values[0]) {
            if !v.is_finite() {
                return Err(PriorError::Layout("non-finite weight".into()));
            }
            *w = f64::from(v).clamp(-MAX_WEIGHT, MAX_WEIGHT);
        }
        Ok(Self { weights, version })
    }

    /// Decodes an `.xfm` prior model file.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, PriorError> {
        let q = QuantModel::from_bytes(bytes, Some(&Self::architecture()))?;
        Self::from_params(&q.dequantize()?, q.meta.model_version)
    }

    /// Encodes with AASQ (Eq. 4; one layer, so it gets `b_max` bits).
    pub fn to_model(
        &self,
        created_by: &str,
    ) -> Result<QuantModel, crate::model::quant::QuantError> {
        let params = self.to_params();
        let sigmas = crate::model::aasq::sigmas_from_weights(&params);
        crate::model::aasq::quantize(
            &params,
            &sigmas,
            &crate::model::aasq::AasqConfig::default(),
            ModelMeta {
                model_version: self.version,
                created_by: created_by.into(),
                ..ModelMeta::default()
            },
        )
    }
}

/// The static features of every cell of `map` (the near-confirmed slot is 0).
pub fn map_features(map: &Map) -> Vec<[f32; FEATURES]> {
    let dims = map.dims;
    let (w, h) = (i32::from(dims.width), i32::from(dims.height));
    let blocked = |x: i32, y: i32| -> bool {
        x >= 0 && y >= 0 && x < w && y < h && map.obstacles[(y * w + x) as usize]
    };
    let share = |x: i32, y: i32, r: i32| -> f32 {
        let mut n = 0;
        for dy in -r..=r {
            for dx in -r..=r {
                if (dx, dy) != (0, 0) && blocked(x + dx, y + dy) {
                    n += 1;
                }
            }
        }
        n as f32 / ((2 * r + 1) * (2 * r + 1) - 1) as f32
    };
    let dense = crate::picture::urban::rubble_zone(&map.obstacles, dims, RUBBLE_REACH, 5);
    let loose = crate::picture::urban::rubble_zone(&map.obstacles, dims, RUBBLE_REACH, 4);
    let base = map.base;
    let span = f32::from(dims.width) + f32::from(dims.height);
    (0..dims.cells())
        .map(|i| {
            let c = dims.cell(i);
            let (x, y) = (i32::from(c.x), i32::from(c.y));
            let edges = [(1, 0), (-1, 0), (0, 1), (0, -1)]
                .iter()
                .filter(|&&(dx, dy)| blocked(x + dx, y + dy))
                .count();
            [
                share(x, y, 1),
                share(x, y, 2),
                share(x, y, 4),
                f32::from(u8::from(dense[i])),
                f32::from(u8::from(loose[i])),
                edges as f32 / 4.0,
                c.manhattan(base) as f32 / span,
                0.0,
            ]
        })
        .collect()
}

/// The prior `pi_i` of every cell under `weights`, scaled to expect `expected` survivors,
/// written into `out` (0 on obstacles).
pub fn prior_map(
    features: &[[f32; FEATURES]],
    free: &[bool],
    weights: &[f64; FEATURES],
    expected: f64,
    out: &mut Vec<f64>,
) {
    prior_map_offset(features, free, weights, &[], expected, out);
}

/// [`prior_map`] with a log-weight `offset` per cell added to every score: `pi_i` in
/// proportion to `e^offset_i exp(w x_i)` (a real area's occupancy). An empty `offset` is
/// [`prior_map`] exactly.
pub fn prior_map_offset(
    features: &[[f32; FEATURES]],
    free: &[bool],
    weights: &[f64; FEATURES],
    offset: &[f64],
    expected: f64,
    out: &mut Vec<f64>,
) {
    out.clear();
    out.resize(features.len(), 0.0);
    let linear = |x: &[f32; FEATURES]| -> f64 {
        weights
            .iter()
            .zip(x)
            .map(|(w, &v)| w * f64::from(v))
            .sum::<f64>()
    };
    let score = |i: usize, x: &[f32; FEATURES]| -> f64 {
        match offset.get(i) {
            Some(o) => linear(x) + o,
            None => linear(x),
        }
    };
    let max = features
        .iter()
        .zip(free)
        .enumerate()
        .filter(|(_, (_, f))| **f)
        .map(|(i, (x, _))| score(i, x))
        .fold(f64::NEG_INFINITY, f64::max);
    if !max.is_finite() {
        return;
    }
    let mut z = 0.0;
    for (i, ((o, x), &f)) in out.iter_mut().zip(features).zip(free).enumerate() {
        if f {
            *o = (score(i, x) - max).exp();
            z += *o;
        }
    }
    let scale = expected.max(0.0) / z;
    for o in out.iter_mut() {
        *o = (*o * scale).min(MAX_PRIOR);
    }
}

/// One Newton step of the prior weights on soft labels (the M-step, also used to train the
/// shipped model across missions). Per mission: features, free mask, expected count and per
/// cell a label `r_i` in [0, 1] with a weight (0 = no data about the cell, which then only
/// enters through the normalisation).
pub struct PriorData<'a> {
    pub features: &'a [[f32; FEATURES]],
    pub free: &'a [bool],
    pub expected: f64,
    /// `(r_i, weight_i)` per cell.
    pub labels: &'a [(f64, f64)],
    /// A log-weight per cell added to every score ([`prior_map_offset`]); empty for none.
    pub offset: &'a [f64],
}

/// Accumulates gradient and Fisher information of one mission's expected log-likelihood at
/// `weights` into `grad` and `fisher` (row-major `FEATURES x FEATURES`); returns the
/// log-likelihood.
pub fn accumulate_prior_step(
    data: &PriorData<'_>,
    weights: &[f64; FEATURES],
    pi: &mut Vec<f64>,
    grad: &mut [f64; FEATURES],
    fisher: &mut [f64; FEATURES * FEATURES],
) -> f64 {
    let all = (1 << FEATURES) - 1;
    accumulate_prior_step_masked(data, weights, all, true, pi, grad, fisher).unwrap_or(0.0)
}

/// [`accumulate_prior_step`] for the weights in `mask` (bit `j`: weight `j`) only: the other
/// entries of `grad` and `fisher` are left as they are. The belief adapts one weight by
/// default, so its refit skips 63 of the Fisher's 64 products per cell, and the
/// log-likelihood (two `ln` per cell) unless `with_ll`. The entries it does touch get exactly
/// the sums the full step would.
pub fn accumulate_prior_step_masked(
    data: &PriorData<'_>,
    weights: &[f64; FEATURES],
    mask: u32,
    with_ll: bool,
    pi: &mut Vec<f64>,
    grad: &mut [f64; FEATURES],
    fisher: &mut [f64; FEATURES * FEATURES],
) -> Option<f64> {
    prior_map_offset(
        data.features,
        data.free,
        weights,
        data.offset,
        data.expected,
        pi,
    );
    // Softmax-weighted feature mean: the normalisation's share of every derivative.
    let total: f64 = pi.iter().sum();
    if total <= 0.0 {
        return None;
    }
    let mut mean = [0.0; FEATURES];
    for (x, &p) in data.features.iter().zip(pi.iter()) {
        for (m, &v) in mean.iter_mut().zip(x) {
            *m += p * f64::from(v);
        }
    }
    for m in &mut mean {
        *m /= total;
    }
    let mut active = [0usize; FEATURES];
    let mut n_active = 0;
    for j in (0..FEATURES).filter(|j| mask & (1 << j) != 0) {
        active[n_active] = j;
        n_active += 1;
    }
    let active = &active[..n_active];
    let mut ll = 0.0;
    for ((x, &p), &(r, wt)) in data.features.iter().zip(pi.iter()).zip(data.labels) {
        if wt <= 0.0 || p <= 0.0 {
            continue;
        }
        let p = p.min(MAX_PRIOR);
        if with_ll {
            ll += wt * (r * p.ln() + (1.0 - r) * (1.0 - p).ln());
        }
        let c = wt * (r - p) / (1.0 - p);
        let f = wt * p / (1.0 - p);
        let mut d = [0.0; FEATURES];
        for ((d, &v), m) in d.iter_mut().zip(x).zip(&mean) {
            *d = f64::from(v) - m;
        }
        for &a in active {
            grad[a] += c * d[a];
            for &b in active {
                fisher[a * FEATURES + b] += f * d[a] * d[b];
            }
        }
    }
    Some(ll)
}

/// Solves `(fisher + lambda I) delta = grad - lambda (w - anchor)` and returns the weights
/// moved by `delta`, the step's length capped at `max_step`.
pub fn newton_update(
    weights: &[f64; FEATURES],
    anchor: &[f64; FEATURES],
    grad: &[f64; FEATURES],
    fisher: &[f64; FEATURES * FEATURES],
    lambda: f64,
    max_step: f64,
) -> [f64; FEATURES] {
    let lambda = lambda.max(1e-6);
    let mut a = *fisher;
    let mut b = [0.0; FEATURES];
    for i in 0..FEATURES {
        a[i * FEATURES + i] += lambda;
        b[i] = grad[i] - lambda * (weights[i] - anchor[i]);
    }
    let Some(delta) = solve_spd(&mut a, &mut b) else {
        return *weights;
    };
    let norm = delta.iter().map(|d| d * d).sum::<f64>().sqrt();
    let scale = if norm > max_step {
        max_step / norm
    } else {
        1.0
    };
    let mut out = *weights;
    for (o, d) in out.iter_mut().zip(delta) {
        *o = (*o + scale * d).clamp(-MAX_WEIGHT, MAX_WEIGHT);
    }
    out
}

/// Cholesky solve of a small symmetric positive-definite system; `None` if it is not.
fn solve_spd(
    a: &mut [f64; FEATURES * FEATURES],
    b: &mut [f64; FEATURES],
) -> Option<[f64; FEATURES]> {
    let n = FEATURES;
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if d.is_nan() || d <= 0.0 || !d.is_finite() {
            return None;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
        }
    }
    let mut y = [0.0; FEATURES];
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= a[i * n + k] * y[k];
        }
        y[i] = s / a[i * n + i];
    }
    let mut x = [0.0; FEATURES];
    for i in (0..n).rev() {
        let mut s = y[i];
        for k in i + 1..n {
            s -= a[k * n + i] * x[k];
        }
        x[i] = s / a[i * n + i];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}
