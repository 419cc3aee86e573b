//! What the team believes: a calibrated sensor model and a learned survivor prior, and the
//! posterior heatmap they give. One implementation for the core, the live agent, training and
//! evaluation.
//!
//! # The model
//!
//! Each free cell holds a survivor with prior probability `pi_i`, independently. A scan of the
//! cell by an agent of kind `k` is positive with probability `pd_k` if it holds one and `fa`
//! if not. So the posterior of a cell is closed-form in its per-kind positive and negative
//! counts:
//!
//! `logit P_i = logit pi_i + sum_k pos_ik ln(pd_k / fa) + neg_ik ln((1 - pd_k) / (1 - fa))`.
//!
//! The nominal values of the scenario file (`detection_prob`, `false_alarm_prob`) are a
//! prior on `pd_k` and `fa`, never a certainty: `fa` is floored at a small positive prior mean
//! (a planner that assumes no false alarms turns one false positive into P = 1 and holds an
//! agent on it forever; `research/headroom.md`), so no single positive makes P = 1.
//!
//! # Calibration (EM over the scan history)
//!
//! Every [`BeliefConfig::refit_every`] scanned cells, a few EM rounds re-estimate the sensor:
//! the E-step is the posterior `r_i` of every scanned cell (confirmed cells too: under false
//! alarms some confirmations are false), the M-step the conjugate Beta update
//! `pd_k = (s n_k + sum r pos_k) / (s + sum r scans_k)`, `fa` likewise with `1 - r`. Only the
//! scanned cells carry data, so a refit costs `O(scanned cells)` plus one pass to refresh the
//! heat.
//!
//! # The survivor prior
//!
//! `pi_i = min(E softmax(theta . x)_i, 0.999)`: a log-linear intensity over map features
//! `x_i` ([`FEATURES`]: obstacle density at three radii, nearness to dense and loose rubble,
//! building edges, distance to the base, and nearness to confirmed survivors), scaled so the
//! prior expects the commander's count `E` (`expected_survivors`). `theta` ships in
//! `agent-client/models/prior.xfm` (trained across missions, federated like the policy), and
//! is adapted online by the same EM: damped Newton steps ([`BeliefConfig::prior_steps`]) on
//! the expected log-likelihood `sum_i r_i ln pi_i + (1 - r_i) ln(1 - pi_i)`, with a Gaussian
//! pull `lambda/2 |theta - theta_shipped|^2` back to the shipped model, over the weights of
//! [`BeliefConfig::adapt_mask`] (by default the dense-rubble weight alone). Unscanned cells
//! have `r_i = pi_i` and contribute nothing but the normalisation, so the data decide where
//! the team has looked, and the shipped model elsewhere.
//!
//! Opt-in ([`BeliefConfig::cluster`]), a find-driven component is mixed into the prior at
//! every refit ([`fit_cluster`]): a kernel density over the positive cells, with a share and
//! width fitted to the scanned cells (leave-one-out), for survivors clustered where no map
//! feature says. It is off by default: on the hotspot file it gained 0.7 pt of `audc_2h`, and
//! lost up to 1.6 pt elsewhere (RESULTS.md, "A find-driven prior").
//!
//! # Departing from the nominal model only as far as the scans bear out
//!
//! The prior in use is a mixture, `alpha pi_learned + (1 - alpha) E / free cells`: the learned
//! prior above weighed against the nominal (uniform) prior of the scenario file. `alpha` is
//! recomputed at every refit as the posterior probability of the learned prior given the
//! team's own scans (their likelihood under each prior, the weights fitted online charged a
//! share of the BIC; [`Belief::learned_share`]), so a uniform world returns to the nominal
//! prior and a clustered one keeps what was learnt ([`BeliefConfig::weigh_nominal`]).
//!
//! A [`Belief::fixed`] belief keeps the values it is given (the evaluation ceiling
//! `greedy-truth` is a fixed belief built from the truth, by the world's crate).

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::codec::DecodeError;
use crate::grid::{Cell, Dims};
use crate::map::Map;
use crate::model::{ModelMeta, QuantModel};
use crate::params::{Architecture, ParamSet, TensorSpec};
use crate::picture::{ConfirmRule, Picture, ScanEffect};
use crate::scenario::{AgentKind, Scenario};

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
const NEAR_SIGMA: f64 = 3.0;
/// The kernel is cut at this Chebyshev radius (3 sigma).
const NEAR_RADIUS: i32 = 9;
/// "Near" rubble: within this Chebyshev distance of a rubble cell.
const RUBBLE_REACH: u32 = 2;

/// Name of the prior model's one weight tensor in the `.xfm` file.
pub const PRIOR_TENSOR: &str = "prior.weight";

/// Tunables of the adaptive belief (absent keys take the defaults, so `xface-eval --belief`
/// can name only what it changes).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BeliefConfig {
    /// Pseudo-scans behind the nominal detection probability.
    pub pd_strength: f64,
    /// Pseudo-scans behind the false-alarm prior.
    pub fa_strength: f64,
    /// Prior mean of the false-alarm rate when the nominal value is lower (0 in most files).
    pub fa_floor: f64,
    /// Scanned cells between refits.
    pub refit_every: u32,
    /// EM rounds per refit.
    pub em_rounds: u32,
    /// Pull of the online prior back to the shipped one (`lambda`).
    pub prior_pull: f64,
    /// Whether the prior adapts online (the sensor always calibrates).
    pub adapt_prior: bool,
    /// Whether pending detections count towards "near confirmed", weighted by their
    /// posterior (a find is evidence of its neighbourhood before it is confirmed).
    pub pending_evidence: bool,
    /// Newton steps of the prior per refit.
    pub prior_steps: u32,
    /// Which weights adapt online (bit `j` for feature `j`); the others keep the shipped
    /// value. Few free weights keep a uniform world from being fitted to noise.
    pub adapt_mask: u32,
    /// Whether the prior gains a find-driven spatial component: a kernel density over the
    /// positive cells, mixed in with a share estimated from the scans (see
    /// [`ClusterFit`]). Survivors that cluster where no map feature says (hotspots) can only
    /// be learnt from where they are found.
    pub cluster: bool,
    /// Upper bound of the component's share: the rest stays on the feature prior, so the
    /// clusters not found yet remain worth searching for.
    pub cluster_max: f64,
    /// Cost (nats per unit share) of the component in its fit: a prior `exp(-cost share)`
    /// that keeps chance clumps of a uniform placement from moving the prior.
    pub cluster_cost: f64,
    /// Positive cells whose posterior is below this are no evidence of a cluster.
    pub cluster_min: f64,
    /// Width of the find-driven component; 0: chosen by the fit from [`CLUSTER_SIGMAS`].
    pub cluster_sigma: f64,
    /// After a cell's first positive scan, refit once this many cells were scanned since the
    /// last refit (0: only every `refit_every`), so that a find reshapes the prior while the
    /// team is still near it.
    pub refit_on_find: u32,
    /// Whether the learned prior is weighed against the nominal (uniform) one by the evidence
    /// of the team's scans ([`Belief::learned_share`]); `false`: the learned prior alone.
    pub weigh_nominal: bool,
    /// Log odds of the learned prior against the nominal one before any scan.
    pub learned_log_odds: f64,
    /// Evidence charged per weight fitted online, in units of `ln(scanned cells) / 2` nats
    /// (1: the BIC), so a fit to a uniform world's noise does not pass for structure.
    pub fit_penalty: f64,
    /// Confirmation judges a cell's scans under a false-alarm rate this many standard
    /// deviations above its estimate (the estimate's Beta posterior): early in a mission, and
    /// wherever the data are few, the estimate is mostly its prior, and a confirmation that
    /// sends a crew to dig should not rest on it. 0: the point estimate. The heat (planning)
    /// always uses the point estimate.
    pub confirm_fa_z: f64,
}

impl Default for BeliefConfig {
    fn default() -> Self {
        Self {
            pd_strength: 20.0,
            fa_strength: 200.0,
            fa_floor: 0.01,
            refit_every: 64,
            em_rounds: 3,
            prior_pull: 0.5,
            adapt_prior: true,
            pending_evidence: false,
            prior_steps: 3,
            // Only the dense-rubble weight (RESULTS.md: freeing all eight fitted noise in
            // uniform worlds and cost up to 2.4 pt of `audc_2h` on C).
            adapt_mask: 1 << NEAR_DENSE_RUBBLE,
            cluster: false,
            cluster_max: 0.9,
            cluster_cost: 2.0,
            cluster_min: 0.05,
            cluster_sigma: 0.0,
            refit_on_find: 0,
            // Both chosen on the tuning seeds 999 and 4242 (200-400 runs, RESULTS.md "Weighing
            // the learned prior"): even odds cost the rubble file 11-12 pt of the gap it
            // closes, odds 2 with the full BIC about 4 pt; this pair keeps the rubble gain and most
            // of the nominal files' recovery.
            weigh_nominal: true,
            learned_log_odds: 2.0,
            fit_penalty: 0.5,
            confirm_fa_z: 2.0,
        }
    }
}

/// Current sensor estimates.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensorEstimate {
    /// Detection probability per kind, `[responder, drone, robot]`.
    pub pd: [f64; 3],
    /// False-alarm probability per scanned empty cell.
    pub fa: f64,
}

const PD_RANGE: (f64, f64) = (0.02, 0.995);
const FA_RANGE: (f64, f64) = (1e-6, 0.5);
const MAX_PRIOR: f64 = 0.999;
/// Weights are kept in this box, so `exp` never overflows whatever the data.
const MAX_WEIGHT: f64 = 8.0;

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
        crate::model::check_arch(&Self::architecture(), &p.arch)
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
    pub fn to_model(&self, created_by: &str) -> Result<QuantModel, crate::quant::QuantError> {
        let params = self.to_params();
        let sigmas = crate::aasq::sigmas_from_weights(&params);
        crate::aasq::quantize(
            &params,
            &sigmas,
            &crate::aasq::AasqConfig::default(),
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
    let dense = crate::urban::rubble_zone(&map.obstacles, dims, RUBBLE_REACH, 5);
    let loose = crate::urban::rubble_zone(&map.obstacles, dims, RUBBLE_REACH, 4);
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
    out.clear();
    out.resize(features.len(), 0.0);
    let score = |x: &[f32; FEATURES]| -> f64 {
        weights
            .iter()
            .zip(x)
            .map(|(w, &v)| w * f64::from(v))
            .sum::<f64>()
    };
    let max = features
        .iter()
        .zip(free)
        .filter(|(_, f)| **f)
        .map(|(x, _)| score(x))
        .fold(f64::NEG_INFINITY, f64::max);
    if !max.is_finite() {
        return;
    }
    let mut z = 0.0;
    for ((o, x), &f) in out.iter_mut().zip(features).zip(free) {
        if f {
            *o = (score(x) - max).exp();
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
    prior_map(data.features, data.free, weights, data.expected, pi);
    // Softmax-weighted feature mean: the normalisation's share of every derivative.
    let total: f64 = pi.iter().sum();
    if total <= 0.0 {
        return 0.0;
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
    let mut ll = 0.0;
    for ((x, &p), &(r, wt)) in data.features.iter().zip(pi.iter()).zip(data.labels) {
        if wt <= 0.0 || p <= 0.0 {
            continue;
        }
        let p = p.min(MAX_PRIOR);
        ll += wt * (r * p.ln() + (1.0 - r) * (1.0 - p).ln());
        let c = wt * (r - p) / (1.0 - p);
        let f = wt * p / (1.0 - p);
        let mut d = [0.0; FEATURES];
        for ((d, &v), m) in d.iter_mut().zip(x).zip(&mean) {
            *d = f64::from(v) - m;
        }
        for a in 0..FEATURES {
            grad[a] += c * d[a];
            for b in 0..FEATURES {
                fisher[a * FEATURES + b] += f * d[a] * d[b];
            }
        }
    }
    ll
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

/// `1 / (1 + e^-z)`: a probability from its log odds.
fn logistic(z: f64) -> f64 {
    1.0 / (1.0 + (-z).exp())
}

/// `ln(1 - p + p e^llr)`: the log-likelihood of a cell's scans under prior `p`, less that of
/// an empty cell (stable for large ratios of either sign).
fn log_mixture(p: f64, llr: f64) -> f64 {
    let p = p.clamp(1e-300, 1.0 - 1e-12);
    if llr > 0.0 {
        llr + (p + (1.0 - p) * (-llr).exp()).ln()
    } else {
        (p * llr.exp_m1()).ln_1p()
    }
}

/// Widths (cells) the find-driven component may take; the data choose one at every refit
/// (training hotspots range over 2-5 cells).
pub const CLUSTER_SIGMAS: [f64; 3] = [2.0, 3.0, 4.5];

/// The find-driven component of the prior: `prior_i = (1 - share) base_i + share E k_i`,
/// where `base` is the feature prior (expecting `E` survivors) and `k` a Gaussian kernel
/// density of width `sigma` over the positive cells, each weighted by its posterior. `share`
/// is 0 until the scans say that survivors are found near each other.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ClusterFit {
    pub share: f64,
    pub sigma: f64,
}

/// One scanned cell as the cluster fit sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScannedCell {
    /// Row-major index.
    pub cell: usize,
    /// Posterior `r_i` (the E-step's soft label).
    pub r: f64,
    /// Whether the cell is a source of the kernel density (a positive cell; its weight is
    /// `r`).
    pub source: bool,
}

/// Adds the kernel of width `sigma` around every source (weight `r`) into `field` (free cells
/// only, the source's own cell included with kernel 1) and returns, per source in order, the
/// kernel's mass on free cells.
fn kernel_field(
    dims: Dims,
    free: &[bool],
    cells: &[ScannedCell],
    sigma: f64,
    field: &mut Vec<f64>,
    mass: &mut Vec<f64>,
) {
    let (w, h) = (i32::from(dims.width), i32::from(dims.height));
    // Cut at 2.5 sigma (1.5 % of the peak); separable, so one 1-D table per width.
    let reach = (2.5 * sigma).ceil() as i32;
    let table: Vec<f64> = (-reach..=reach)
        .map(|d| (-f64::from(d * d) / (2.0 * sigma * sigma)).exp())
        .collect();
    field.clear();
    field.resize(free.len(), 0.0);
    mass.clear();
    for s in cells.iter().filter(|s| s.source) {
        let c = dims.cell(s.cell);
        let (cx, cy) = (i32::from(c.x), i32::from(c.y));
        let mut m = 0.0;
        for y in (cy - reach).max(0)..=(cy + reach).min(h - 1) {
            let ey = table[(y - cy + reach) as usize];
            let row = (y * w) as usize;
            for x in (cx - reach).max(0)..=(cx + reach).min(w - 1) {
                let i = row + x as usize;
                if free[i] {
                    let k = ey * table[(x - cx + reach) as usize];
                    field[i] += s.r * k;
                    m += k;
                }
            }
        }
        mass.push(m);
    }
}

/// The share in `[0, max]` maximising `sum r ln pi + (1 - r) ln(1 - pi) - cost share` with
/// `pi = (1 - share) b + share x` per point `(b, x, r)`, and that maximum. The objective is
/// concave in the share, so a safeguarded Newton search on its derivative finds it.
fn best_share(points: &[(f64, f64, f64)], cost: f64, max: f64) -> (f64, f64) {
    let pi = |b: f64, x: f64, l: f64| ((1.0 - l) * b + l * x).clamp(1e-12, MAX_PRIOR);
    let ll = |l: f64| -> f64 {
        points
            .iter()
            .map(|&(b, x, r)| {
                let p = pi(b, x, l);
                r * p.ln() + (1.0 - r) * (1.0 - p).ln()
            })
            .sum::<f64>()
            - cost * l
    };
    // Derivative and (negated) second derivative: no logarithms, so the search is cheap and
    // the objective is evaluated once, at the end.
    let slope = |l: f64| -> (f64, f64) {
        let (mut g, mut hs) = (-cost, 0.0);
        for &(b, x, r) in points {
            let p = pi(b, x, l);
            let d = x - b;
            let (a, c) = (r / p, (1.0 - r) / (1.0 - p));
            g += (a - c) * d;
            hs += (a / p + c / (1.0 - p)) * d * d;
        }
        (g, hs)
    };
    if max <= 0.0 || slope(0.0).0 <= 0.0 {
        return (0.0, ll(0.0));
    }
    if slope(max).0 >= 0.0 {
        return (max, ll(max));
    }
    // The root of the derivative lies in (lo, hi); Newton steps that leave it bisect.
    let (mut lo, mut hi) = (0.0, max);
    let mut l = 0.5 * max;
    for _ in 0..12 {
        let (g, hs) = slope(l);
        if g > 0.0 {
            lo = l;
        } else {
            hi = l;
        }
        if hi - lo < 1e-3 {
            break;
        }
        let step = if hs > 0.0 { l + g / hs } else { f64::NAN };
        l = if step > lo && step < hi {
            step
        } else {
            0.5 * (lo + hi)
        };
    }
    (l, ll(l))
}

/// Fits the find-driven component to the scanned cells: for every width of
/// [`CLUSTER_SIGMAS`], the share that maximises the expected log-likelihood of the scanned
/// cells' posteriors, each source cell predicted by the others only (leave-one-out, so that a
/// lone find proves nothing); then the best width. Writes the chosen density `k` (summing to
/// 1 over free cells) into `density`, all zeros when the share is 0.
///
/// Only scanned cells carry data, as in the feature prior's fit: where the team has looked
/// and found nobody says as much as a find. Finds of a uniform placement lie where the team
/// searched, but so do its negatives, so they do not make a cluster.
pub fn fit_cluster(
    dims: Dims,
    free: &[bool],
    expected: f64,
    base: &[f64],
    cells: &[ScannedCell],
    config: &BeliefConfig,
    density: &mut Vec<f64>,
) -> ClusterFit {
    density.clear();
    density.resize(free.len(), 0.0);
    let weight: f64 = cells.iter().filter(|s| s.source).map(|s| s.r).sum();
    // Fewer than two finds' worth of evidence cannot say that finds are near each other.
    if weight < 2.0 || expected <= 0.0 {
        return ClusterFit::default();
    }
    let mut best = (ClusterFit::default(), f64::NEG_INFINITY);
    let (mut field, mut mass, mut points) = (Vec::new(), Vec::new(), Vec::new());
    let fixed = [config.cluster_sigma];
    let sigmas: &[f64] = if config.cluster_sigma > 0.0 {
        &fixed
    } else {
        &CLUSTER_SIGMAS
    };
    for &sigma in sigmas {
        kernel_field(dims, free, cells, sigma, &mut field, &mut mass);
        let z: f64 = cells
            .iter()
            .filter(|s| s.source)
            .zip(&mass)
            .map(|(s, m)| s.r * m)
            .sum();
        if z <= 0.0 {
            continue;
        }
        points.clear();
        let mut own = mass.iter();
        for s in cells {
            let (f, zz) = if s.source {
                let m = own.next().copied().unwrap_or(0.0);
                ((field[s.cell] - s.r).max(0.0), z - s.r * m)
            } else {
                (field[s.cell], z)
            };
            let x = if zz > 0.0 { expected * f / zz } else { 0.0 };
            points.push((base[s.cell], x, s.r));
        }
        let (share, ll) = best_share(&points, config.cluster_cost, config.cluster_max);
        if ll > best.1 {
            best = (ClusterFit { share, sigma }, ll);
        }
    }
    let fit = best.0;
    if fit.share > 0.0 {
        kernel_field(dims, free, cells, fit.sigma, &mut field, &mut mass);
        let z: f64 = field.iter().sum();
        if z > 0.0 {
            for (d, f) in density.iter_mut().zip(&field) {
                *d = f / z;
            }
            return fit;
        }
    }
    ClusterFit::default()
}

/// Whether the belief learns or keeps what it is given.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Mode {
    /// Calibrates the sensor and adapts the prior from the scans.
    Adaptive,
    /// Keeps the given sensor values and prior (the evaluation ceiling).
    Fixed,
}

/// The team's belief about the area: sensor estimates, survivor prior and per-kind scan
/// counts. It writes the posterior into a [`Picture`]'s heat.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Belief {
    mode: Mode,
    config: BeliefConfig,
    dims: Dims,
    free: Vec<bool>,
    expected: f64,
    nominal: SensorEstimate,
    estimate: SensorEstimate,
    shipped: PriorModel,
    model: PriorModel,
    features: Vec<[f32; FEATURES]>,
    /// "Near confirmed" from confirmed cells alone (features hold it plus pending evidence).
    near_base: Vec<f32>,
    prior: Vec<f64>,
    /// Per cell and kind: positives and negatives.
    pos: Vec<[u32; 3]>,
    neg: Vec<[u32; 3]>,
    /// Cells with at least one scan, in first-scan order.
    scanned: Vec<u32>,
    since_refit: u32,
    refits: u64,
    /// Per cell, the scans other teams reported (summed over teams, each team's count its
    /// largest running total): their negatives enter the posterior but not the sensor refit,
    /// whose estimates are this team's own. Their positives do not: a cell another team
    /// detected and has not confirmed yet is that team's to confirm (it comes back for it), and
    /// counting its positive here sent this team's agents across the map to the same cell
    /// (in process, `teams-shared` on `deploy/teams-a.toml`: 0.425 with remote positives,
    /// 0.440 without; see RESULTS.md). Its confirmation arrives by `confirm_remote`. Empty until the first remote scan. Not serialised: it
    /// is derived from the shared log (re-folded after a restart), and leaving it out keeps
    /// the snapshot layout unchanged.
    #[serde(skip)]
    remote: Vec<CellCounts>,
    /// The find-driven component of the prior as of the last refit. Not serialised (the
    /// snapshot layout stays as it was): the prior it shaped is, and the next refit fits it
    /// again.
    #[serde(skip)]
    cluster: ClusterFit,
    /// A cell got its first positive since the last refit (not serialised, as `cluster`).
    #[serde(skip)]
    new_find: bool,
    /// The learned prior's share of `prior` against the nominal one, as last weighed.
    learned_share: f64,
    /// The false-alarm rate confirmation judges by ([`BeliefConfig::confirm_fa_z`]).
    fa_confirm: f64,
}

/// One cell's scan counts by agent kind: what a team shares of its map.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CellCounts {
    pub pos: [u32; 3],
    pub neg: [u32; 3],
}

impl CellCounts {
    /// All scans of the cell.
    pub fn total(&self) -> u32 {
        self.pos
            .iter()
            .chain(&self.neg)
            .fold(0u32, |a, &b| a.saturating_add(b))
    }

    /// Element-wise maximum: merging two copies of one team's running totals.
    pub fn max(self, other: Self) -> Self {
        let m = |a: [u32; 3], b: [u32; 3]| std::array::from_fn(|k| a[k].max(b[k]));
        Self {
            pos: m(self.pos, other.pos),
            neg: m(self.neg, other.neg),
        }
    }

    /// Element-wise saturating sum: counts of different teams add up.
    pub fn plus(self, other: Self) -> Self {
        let s = |a: [u32; 3], b: [u32; 3]| std::array::from_fn(|k| a[k].saturating_add(b[k]));
        Self {
            pos: s(self.pos, other.pos),
            neg: s(self.neg, other.neg),
        }
    }
}

fn kind_index(kind: AgentKind) -> usize {
    kind as usize
}

impl Belief {
    /// The adaptive belief of a mission: nominal sensor values from `scenario`, the survivor
    /// prior from `model`.
    pub fn adaptive(
        scenario: &Scenario,
        map: &Map,
        model: &PriorModel,
        config: BeliefConfig,
    ) -> Self {
        let nominal = SensorEstimate {
            pd: AgentKind::ALL.map(|k| scenario.detection_prob_of(k)),
            fa: scenario.false_alarm_prob,
        };
        let mut b = Self::build(
            Mode::Adaptive,
            config,
            map,
            scenario.expected_survivors,
            nominal,
        );
        b.shipped = model.clone();
        b.model = model.clone();
        b.estimate = SensorEstimate {
            pd: nominal.pd.map(|p| p.clamp(PD_RANGE.0, PD_RANGE.1)),
            fa: nominal
                .fa
                .max(config.fa_floor)
                .clamp(FA_RANGE.0, FA_RANGE.1),
        };
        b.fa_confirm = b.upper_fa(b.estimate.fa, config.fa_strength);
        b.refresh_prior();
        b
    }

    /// `fa` raised by [`BeliefConfig::confirm_fa_z`] standard deviations of a Beta posterior
    /// with `looks` (pseudo-)looks behind it.
    fn upper_fa(&self, fa: f64, looks: f64) -> f64 {
        let sd = (fa * (1.0 - fa) / (looks.max(0.0) + 1.0)).sqrt();
        (fa + self.config.confirm_fa_z.max(0.0) * sd).clamp(FA_RANGE.0, FA_RANGE.1)
    }

    /// A belief that keeps `prior` (per cell) and the sensor values `pd` (per kind) and `fa`.
    pub fn fixed(map: &Map, prior: Vec<f64>, pd: [f64; 3], fa: f64) -> Self {
        let sensor = SensorEstimate { pd, fa };
        let mut b = Self::build(
            Mode::Fixed,
            BeliefConfig::default(),
            map,
            prior.iter().sum(),
            sensor,
        );
        b.estimate = SensorEstimate {
            pd: pd.map(|p| p.clamp(PD_RANGE.0, PD_RANGE.1)),
            fa: fa.clamp(1e-12, FA_RANGE.1),
        };
        // A fixed belief is told its sensor: nothing to be uncertain about.
        b.fa_confirm = b.estimate.fa;
        b.load_prior(&prior);
        b
    }

    /// Replaces a fixed belief's prior (per cell; ignored unless one value per cell) and
    /// rewrites the heat of every free unconfirmed cell in `pic`: an evaluation ceiling that
    /// is told more of the truth during the mission (`greedy-revealed`). An adaptive belief
    /// keeps its own prior (it is the fit's to change).
    pub fn set_prior(&mut self, pic: &mut Picture, prior: &[f64]) {
        if self.mode != Mode::Fixed || prior.len() != self.prior.len() {
            return;
        }
        self.expected = prior.iter().sum();
        self.load_prior(prior);
        self.rewrite_heat(pic);
    }

    /// Copies `prior` (same length) into the free cells, clamped to a probability.
    fn load_prior(&mut self, prior: &[f64]) {
        if prior.len() != self.prior.len() {
            return;
        }
        for ((o, &p), &f) in self.prior.iter_mut().zip(prior).zip(&self.free) {
            *o = if f && p.is_finite() {
                p.clamp(0.0, MAX_PRIOR)
            } else {
                0.0
            };
        }
    }

    /// Writes the posterior of every free unconfirmed cell into `pic`'s heat.
    fn rewrite_heat(&self, pic: &mut Picture) {
        let ratios = self.log_ratios();
        for i in 0..self.prior.len() {
            if self.free[i] && !pic.confirmed[i] {
                pic.heat[i] = self.posterior(i, &ratios);
            }
        }
    }

    fn build(
        mode: Mode,
        config: BeliefConfig,
        map: &Map,
        expected: f64,
        nominal: SensorEstimate,
    ) -> Self {
        let n = map.dims.cells();
        let free: Vec<bool> = map.obstacles.iter().map(|&o| !o).collect();
        let features = match mode {
            Mode::Adaptive => map_features(map),
            Mode::Fixed => Vec::new(),
        };
        Self {
            mode,
            config,
            dims: map.dims,
            free,
            expected,
            nominal,
            estimate: nominal,
            shipped: PriorModel::default(),
            model: PriorModel::default(),
            features,
            near_base: vec![0.0; n],
            prior: vec![0.0; n],
            pos: vec![[0; 3]; n],
            neg: vec![[0; 3]; n],
            scanned: Vec::new(),
            since_refit: 0,
            refits: 0,
            remote: Vec::new(),
            cluster: ClusterFit::default(),
            new_find: false,
            learned_share: 1.0,
            fa_confirm: nominal.fa,
        }
    }

    /// A fresh picture whose heat is this belief's prior, confirming by `rule`.
    pub fn picture(&self, map: &Map, rule: ConfirmRule) -> Picture {
        let mut pic = Picture::new(map, 0.0, rule);
        pic.heat.clone_from(&self.prior);
        pic
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The current sensor estimates.
    pub fn estimate(&self) -> SensorEstimate {
        self.estimate
    }

    /// The nominal sensor values (the scenario's top level).
    pub fn nominal(&self) -> SensorEstimate {
        self.nominal
    }

    /// The current detection probability of a `kind` agent's scans.
    pub fn pd(&self, kind: AgentKind) -> f64 {
        self.estimate.pd[kind_index(kind)]
    }

    /// The prior model in use (adapted online) and its anchor, the weights the online steps
    /// pull towards: the shipped model, or the region prior last set by [`Belief::set_anchor`].
    pub fn prior_model(&self) -> (&PriorModel, &PriorModel) {
        (&self.model, &self.shipped)
    }

    /// Per cell features (the near-confirmed slot as of now; empty for a fixed belief).
    pub fn features(&self) -> &[[f32; FEATURES]] {
        &self.features
    }

    /// Free cells (row-major).
    pub fn free(&self) -> &[bool] {
        &self.free
    }

    /// The prior count of survivors `E`.
    pub fn expected(&self) -> f64 {
        self.expected
    }

    /// The current prior per cell.
    pub fn prior(&self) -> &[f64] {
        &self.prior
    }

    /// The find-driven component of the prior (share 0: none).
    pub fn cluster(&self) -> ClusterFit {
        self.cluster
    }

    /// The learned prior's share of the prior in use, the rest being the nominal (uniform)
    /// prior: the posterior probability, given the team's scans, that the learned prior and not
    /// the nominal one describes the area ([`BeliefConfig::weigh_nominal`]). 1 for a fixed
    /// belief or with the weighing off.
    pub fn learned_share(&self) -> f64 {
        self.learned_share
    }

    /// Refits so far.
    pub fn refits(&self) -> u64 {
        self.refits
    }

    /// Free cells with at least one own scan: the labels of the online prior fit (other
    /// teams' scans are theirs), so a team prior's Eq. 3 sample count.
    pub fn labelled_cells(&self) -> u64 {
        self.scanned
            .iter()
            .filter(|&&i| self.free.get(i as usize).copied().unwrap_or(false))
            .count() as u64
    }

    /// Moves the anchor of the online prior (the weights its Newton steps pull towards, at
    /// first the shipped model) to `weights`: a region merge of the teams' adapted priors
    /// (`xface-core --team`). Like federated averaging, the adapted weights restart from the
    /// anchor and take [`BeliefConfig::prior_steps`] steps on this team's own scans, so the
    /// prior is the team's fit under the region's pull; then the prior and the heat of every
    /// free unconfirmed cell are rewritten, as at a refit. Sensor estimates, the refit count
    /// and the shipped model's version stay: setting an anchor is no refit, so it never makes
    /// a team publish a new prior by itself (which would make every other team merge again,
    /// and so on). Returns `false`, changing nothing, for a fixed belief or a non-finite weight.
    pub fn set_anchor(&mut self, pic: &mut Picture, weights: [f64; FEATURES]) -> bool {
        if self.mode != Mode::Adaptive || weights.iter().any(|w| !w.is_finite()) {
            return false;
        }
        let weights = weights.map(|w| w.clamp(-MAX_WEIGHT, MAX_WEIGHT));
        self.shipped.weights = weights;
        self.model.weights = weights;
        if self.config.adapt_prior {
            for _ in 0..self.config.prior_steps.max(1) {
                self.adapt_prior();
            }
        }
        self.refresh_prior();
        self.rewrite_heat(pic);
        true
    }

    /// Per kind, the log-likelihood ratio of a positive and of a negative scan under the
    /// current estimates: computed once per pass over the cells, not once per cell.
    fn log_ratios(&self) -> [(f64, f64); 3] {
        let fa = self.estimate.fa;
        self.estimate
            .pd
            .map(|pd| ((pd / fa).ln(), ((1.0 - pd) / (1.0 - fa)).ln()))
    }

    /// The posterior of cell `i` given the log ratios of the current estimates (a pass over
    /// many cells).
    fn posterior(&self, i: usize, ratios: &[(f64, f64); 3]) -> f64 {
        self.posterior_by(i, |k| ratios[k].0, |k| ratios[k].1)
    }

    /// The posterior of one cell: only the ratios its counts need (the report path).
    fn posterior_of(&self, i: usize) -> f64 {
        self.posterior_with_fa(i, self.estimate.fa)
    }

    /// [`Belief::posterior_of`] under the false-alarm rate `fa` instead of the estimate's.
    fn posterior_with_fa(&self, i: usize, fa: f64) -> f64 {
        let pd = self.estimate.pd;
        self.posterior_by(
            i,
            |k| (pd[k] / fa).ln(),
            |k| ((1.0 - pd[k]) / (1.0 - fa)).ln(),
        )
    }

    /// `logit pi_i + sum_k pos_ik hit(k) + neg_ik miss(k)`, through the logistic.
    fn posterior_by(
        &self,
        i: usize,
        hit: impl Fn(usize) -> f64,
        miss: impl Fn(usize) -> f64,
    ) -> f64 {
        let p = self.prior[i];
        if p <= 0.0 {
            return 0.0;
        }
        let logit = (p / (1.0 - p)).ln() + self.llr_by(i, hit, miss);
        logistic(logit)
    }

    /// The log-likelihood ratio of cell `i`'s scans, survivor against none:
    /// `sum_k pos_ik hit(k) + neg_ik miss(k)`.
    fn llr_by(&self, i: usize, hit: impl Fn(usize) -> f64, miss: impl Fn(usize) -> f64) -> f64 {
        let mut llr = 0.0;
        let remote = self.remote.get(i).copied().unwrap_or_default();
        for k in 0..3 {
            // Adding zero remote counts leaves a single team's arithmetic exactly as it was.
            // Remote positives stay the other team's (see `remote`).
            let pos = self.pos[i][k];
            let neg = self.neg[i][k].saturating_add(remote.neg[k]);
            if pos > 0 {
                llr += f64::from(pos) * hit(k);
            }
            if neg > 0 {
                llr += f64::from(neg) * miss(k);
            }
        }
        llr
    }

    /// Folds one scanned cell into the belief and `pic`: the picture counts the scan, its heat
    /// becomes this belief's posterior, and the cell is confirmed when the picture's
    /// [`ConfirmRule`] holds for that posterior (the sensor model as estimated now).
    pub fn apply(
        &mut self,
        pic: &mut Picture,
        cell: Cell,
        kind: AgentKind,
        detected: bool,
    ) -> ScanEffect {
        let k = kind_index(kind);
        let Some(i) = pic.record(cell, detected) else {
            return ScanEffect::Ignored;
        };
        if self.pos[i] == [0; 3] && self.neg[i] == [0; 3] {
            self.scanned.push(i as u32);
        }
        if detected {
            self.new_find |= self.pos[i] == [0; 3];
            self.pos[i][k] = self.pos[i][k].saturating_add(1);
        } else {
            self.neg[i][k] = self.neg[i][k].saturating_add(1);
        }
        let effect = pic.settle_with(i, detected, self.posterior_of(i), self.confirm_posterior(i));
        if effect == ScanEffect::Confirmed && self.mode == Mode::Adaptive {
            self.add_near_confirmed(cell);
        }
        self.since_refit += 1;
        effect
    }

    /// The posterior confirmation compares with [`ConfirmRule::posterior`]: cell `i`'s scans
    /// under the cautious false-alarm rate ([`BeliefConfig::confirm_fa_z`]).
    pub fn confirm_posterior(&self, i: usize) -> f64 {
        if i >= self.prior.len() || !self.free[i] {
            return 0.0;
        }
        self.posterior_with_fa(i, self.fa_confirm.max(self.estimate.fa))
    }

    /// This team's own scan counts of cell `i` (row-major), what it shares with other teams.
    pub fn local_counts(&self, i: usize) -> CellCounts {
        CellCounts {
            pos: self.pos.get(i).copied().unwrap_or_default(),
            neg: self.neg.get(i).copied().unwrap_or_default(),
        }
    }

    /// The other teams' scans of cell `i` as last set by [`Belief::set_remote`].
    pub fn remote_counts(&self, i: usize) -> CellCounts {
        self.remote.get(i).copied().unwrap_or_default()
    }

    /// Sets the other teams' total scans of `cell` (replacing the previous total, so it is
    /// idempotent) and rewrites the cell in `pic`: its scan count becomes own plus remote scans
    /// and its heat the posterior over both (remote negatives only, see `remote`). Returns
    /// whether anything changed; off-grid cells and obstacles are ignored. Confirmation stays each team's own rule
    /// ([`Belief::confirm_remote`] takes another team's confirmations).
    pub fn set_remote(&mut self, pic: &mut Picture, cell: Cell, total: CellCounts) -> bool {
        if !self.dims.contains(cell) {
            return false;
        }
        let i = self.dims.index(cell);
        if !self.free[i] || self.remote_counts(i) == total {
            return false;
        }
        if self.remote.is_empty() {
            self.remote = vec![CellCounts::default(); self.free.len()];
        }
        self.remote[i] = total;
        let scans = self.local_counts(i).total().saturating_add(total.total());
        let heat = if pic.confirmed[i] {
            0.0
        } else {
            self.posterior_of(i)
        };
        pic.set_cell(cell, scans, pic.positives[i], heat, pic.confirmed[i]);
        true
    }

    /// Marks `cell` confirmed because another team confirmed it (a union of confirmations).
    /// Returns whether it was new.
    pub fn confirm_remote(&mut self, pic: &mut Picture, cell: Cell) -> bool {
        if !self.dims.contains(cell) {
            return false;
        }
        let i = self.dims.index(cell);
        if !self.free[i] || pic.confirmed[i] {
            return false;
        }
        pic.set_cell(cell, pic.scans[i], 0, 0.0, true);
        if self.mode == Mode::Adaptive {
            self.add_near_confirmed(cell);
        }
        true
    }

    fn add_near_confirmed(&mut self, cell: Cell) {
        let mut base = std::mem::take(&mut self.near_base);
        self.spread(cell, 1.0, &mut base);
        for (x, &b) in self.features.iter_mut().zip(&base) {
            x[NEAR_CONFIRMED] = x[NEAR_CONFIRMED].max(b);
        }
        self.near_base = base;
    }

    /// Adds `weight` times the kernel around `cell` (not at it) into `near`, saturating at 3:
    /// a dense cluster says "here", a bigger number says no more.
    fn spread(&self, cell: Cell, weight: f64, near: &mut [f32]) {
        let (w, h) = (i32::from(self.dims.width), i32::from(self.dims.height));
        let (cx, cy) = (i32::from(cell.x), i32::from(cell.y));
        for dy in -NEAR_RADIUS..=NEAR_RADIUS {
            for dx in -NEAR_RADIUS..=NEAR_RADIUS {
                let (x, y) = (cx + dx, cy + dy);
                if (dx, dy) == (0, 0) || x < 0 || y < 0 || x >= w || y >= h {
                    continue;
                }
                let d2 = f64::from(dx * dx + dy * dy);
                let v = &mut near[(y * w + x) as usize];
                *v = (f64::from(*v) + weight * (-d2 / (2.0 * NEAR_SIGMA * NEAR_SIGMA)).exp())
                    .min(3.0) as f32;
            }
        }
    }

    /// The near-confirmed feature: confirmed cells, plus pending detections weighted by their
    /// posterior when configured.
    fn refresh_near(&mut self, pic: &Picture) {
        if !self.config.pending_evidence {
            // The feature already holds `near_base` (kept by `add_near_confirmed`).
            return;
        }
        let ratios = self.log_ratios();
        let mut near = self.near_base.clone();
        for &i in &self.scanned {
            let i = i as usize;
            if self.pos[i] != [0; 3] && !pic.confirmed[i] {
                let r = self.posterior(i, &ratios);
                if r > 0.05 {
                    self.spread(self.dims.cell(i), r, &mut near);
                }
            }
        }
        for (x, v) in self.features.iter_mut().zip(near) {
            x[NEAR_CONFIRMED] = v;
        }
    }

    /// Refits when enough new scans arrived since the last refit; `true` when it did (the
    /// heat of any cell may then have changed).
    pub fn maybe_refit(&mut self, pic: &mut Picture) -> bool {
        let early = self.config.refit_on_find > 0
            && self.new_find
            && self.since_refit >= self.config.refit_on_find;
        if self.mode != Mode::Adaptive || (self.since_refit < self.config.refit_every && !early) {
            return false;
        }
        self.refit(pic);
        true
    }

    /// EM: re-estimates the sensor (and adapts the prior), then rewrites every cell's heat.
    pub fn refit(&mut self, pic: &mut Picture) {
        if self.mode != Mode::Adaptive {
            return;
        }
        self.since_refit = 0;
        self.new_find = false;
        self.refits += 1;
        let s_pd = self.config.pd_strength.max(1e-6);
        let s_fa = self.config.fa_strength.max(1e-6);
        let fa0 = self.nominal.fa.max(self.config.fa_floor);
        for _ in 0..self.config.em_rounds.max(1) {
            let ratios = self.log_ratios();
            let mut hit = [0.0; 3];
            let mut looks = [0.0; 3];
            let (mut false_pos, mut empty_looks) = (0.0, 0.0);
            for &i in &self.scanned {
                let i = i as usize;
                let r = self.posterior(i, &ratios);
                for k in 0..3 {
                    let (p, n) = (f64::from(self.pos[i][k]), f64::from(self.neg[i][k]));
                    hit[k] += r * p;
                    looks[k] += r * (p + n);
                    false_pos += (1.0 - r) * p;
                    empty_looks += (1.0 - r) * (p + n);
                }
            }
            for k in 0..3 {
                let pd = (s_pd * self.nominal.pd[k] + hit[k]) / (s_pd + looks[k]);
                self.estimate.pd[k] = pd.clamp(PD_RANGE.0, PD_RANGE.1);
            }
            let fa = (s_fa * fa0 + false_pos) / (s_fa + empty_looks);
            self.estimate.fa = fa.clamp(FA_RANGE.0, FA_RANGE.1);
            self.fa_confirm = self.upper_fa(self.estimate.fa, s_fa + empty_looks);
        }
        self.refresh_near(pic);
        if self.config.adapt_prior {
            for _ in 0..self.config.prior_steps.max(1) {
                self.adapt_prior();
            }
        }
        self.refresh_prior();
        self.rewrite_heat(pic);
    }

    /// One damped Newton step of the prior weights on the scanned cells' posteriors.
    fn adapt_prior(&mut self) {
        let ratios = self.log_ratios();
        let labels: Vec<(f64, f64)> = (0..self.prior.len())
            .map(|i| {
                if self.free[i] && (self.pos[i] != [0; 3] || self.neg[i] != [0; 3]) {
                    (self.posterior(i, &ratios), 1.0)
                } else {
                    (0.0, 0.0)
                }
            })
            .collect();
        let data = PriorData {
            features: &self.features,
            free: &self.free,
            expected: self.expected,
            labels: &labels,
        };
        let mut grad = [0.0; FEATURES];
        let mut fisher = [0.0; FEATURES * FEATURES];
        let mut pi = Vec::new();
        accumulate_prior_step(&data, &self.model.weights, &mut pi, &mut grad, &mut fisher);
        // A frozen weight: no gradient, no coupling, unit curvature, so its step is 0.
        for j in 0..FEATURES {
            if self.config.adapt_mask & (1 << j) == 0 {
                grad[j] = 0.0;
                for k in 0..FEATURES {
                    fisher[j * FEATURES + k] = 0.0;
                    fisher[k * FEATURES + j] = 0.0;
                }
                fisher[j * FEATURES + j] = 1.0;
            }
        }
        self.model.weights = newton_update(
            &self.model.weights,
            &self.shipped.weights,
            &grad,
            &fisher,
            self.config.prior_pull,
            1.0,
        );
    }

    fn refresh_prior(&mut self) {
        if self.mode != Mode::Adaptive {
            return;
        }
        // The soft labels of the cluster fit are the posteriors under the prior as it was.
        let cells = if self.config.cluster {
            self.cluster_cells()
        } else {
            Vec::new()
        };
        let mut prior = std::mem::take(&mut self.prior);
        prior_map(
            &self.features,
            &self.free,
            &self.model.weights,
            self.expected,
            &mut prior,
        );
        self.cluster = ClusterFit::default();
        if !cells.is_empty() {
            let mut density = Vec::new();
            self.cluster = fit_cluster(
                self.dims,
                &self.free,
                self.expected,
                &prior,
                &cells,
                &self.config,
                &mut density,
            );
            let l = self.cluster.share;
            if l > 0.0 {
                // A mixture of two densities that each expect E survivors expects E.
                for (p, k) in prior.iter_mut().zip(&density) {
                    *p = ((1.0 - l) * *p + l * self.expected * k).min(MAX_PRIOR);
                }
            }
        }
        self.prior = prior;
        self.weigh_against_nominal();
    }

    /// Mixes the nominal prior (uniform, expecting `E`) into the learned one in `prior`, each
    /// weighed by the evidence of the team's own scans ([`Belief::learned_share`]).
    ///
    /// The learned prior is a hypothesis about the area; the nominal model is the other. A
    /// prior that departs from uniform costs search time wherever the world is uniform (on
    /// D, 1.3 pt of `audc_2h` in 400 paired runs, RESULTS.md), so the team departs only as far
    /// as its scans bear out: the share is the posterior probability of the learned prior,
    /// `sigmoid(log odds + ln L(learned) - ln L(nominal) - penalty)`, with `L` the likelihood
    /// of every own-scanned cell's counts under that prior (per cell `pi A + (1 - pi) B`) and
    /// a BIC-style penalty for the weights fitted online ([`BeliefConfig::fit_penalty`]). Both
    /// likelihoods use the same sensor estimates, so the sensor's own term cancels.
    fn weigh_against_nominal(&mut self) {
        if !self.config.weigh_nominal {
            self.learned_share = 1.0;
            return;
        }
        let free = self.free.iter().filter(|&&f| f).count();
        if free == 0 {
            return;
        }
        let uniform = (self.expected.max(0.0) / free as f64).min(MAX_PRIOR);
        let ratios = self.log_ratios();
        let (mut delta, mut cells) = (0.0, 0u32);
        for &i in &self.scanned {
            let i = i as usize;
            if !self.free[i] {
                continue;
            }
            let llr = self.llr_by(i, |k| ratios[k].0, |k| ratios[k].1);
            delta += log_mixture(self.prior[i], llr) - log_mixture(uniform, llr);
            cells += 1;
        }
        let online = if self.config.adapt_prior {
            (self.config.adapt_mask & ((1 << FEATURES) - 1)).count_ones()
        } else {
            0
        };
        let fitted = online + if self.config.cluster { 2 } else { 0 };
        let penalty =
            self.config.fit_penalty * f64::from(fitted) * f64::from(cells.max(1)).ln() / 2.0;
        let z = self.config.learned_log_odds + delta - penalty;
        let share = logistic(z);
        self.learned_share = share;
        for (p, &f) in self.prior.iter_mut().zip(&self.free) {
            if f {
                *p = share * *p + (1.0 - share) * uniform;
            }
        }
    }

    /// The scanned cells with their posteriors; the sources of the kernel density are those
    /// with a positive scan (own or remote) and a posterior of at least `cluster_min`.
    fn cluster_cells(&self) -> Vec<ScannedCell> {
        let ratios = self.log_ratios();
        self.scanned
            .iter()
            .map(|&i| {
                let i = i as usize;
                let r = self.posterior(i, &ratios);
                let positive =
                    self.pos[i] != [0; 3] || self.remote.get(i).is_some_and(|c| c.pos != [0; 3]);
                ScannedCell {
                    cell: i,
                    r,
                    source: positive && r >= self.config.cluster_min,
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::ScenarioFile;
    use proptest::prelude::*;

    fn scenario(fa: f64) -> Scenario {
        let src = format!(
            "name = \"t\"\nwidth = 20\nheight = 20\nhours = 6.0\nsurvivors = 20\n\
             detection_prob = 0.7\nfalse_alarm_prob = {fa}\nscan_requirement = 3\n\
             scan_range = 2\nobstacle_ratio = 0.2\n[agents]\nresponder = 2\ndrone = 1\n"
        );
        ScenarioFile::parse(&src, "t.toml")
            .unwrap()
            .resolve_seeded(0)
    }

    fn setup(fa: f64) -> (Scenario, Map, Belief, Picture) {
        let s = scenario(fa);
        let map = Map::generate(&s, 5).unwrap();
        let b = Belief::adaptive(&s, &map, &PriorModel::default(), BeliefConfig::default());
        let pic = b.picture(&map, s.confirm_rule());
        (s, map, b, pic)
    }

    #[test]
    fn remote_negatives_weigh_like_own_and_remote_positives_stay_theirs() {
        let (_, map, mut own, mut own_pic) = setup(0.02);
        let (_, _, mut shared, mut shared_pic) = setup(0.02);
        let c = map.free_cells().nth(40).unwrap();
        let i = map.dims.index(c);
        for d in [false, false, true, false] {
            own.apply(&mut own_pic, c, AgentKind::Drone, d);
        }
        let total = own.local_counts(i);
        assert_eq!(total.total(), 4);
        // Another team's pending find does not draw this team: only its negatives count.
        let (_, _, mut negatives, mut negatives_pic) = setup(0.02);
        for _ in 0..3 {
            negatives.apply(&mut negatives_pic, c, AgentKind::Drone, false);
        }
        let (_, _, mut theirs, mut theirs_pic) = setup(0.02);
        assert!(theirs.set_remote(&mut theirs_pic, c, total));
        assert!((theirs_pic.heat[i] - negatives_pic.heat[i]).abs() < 1e-12);
        assert!(theirs_pic.heat[i] < own_pic.heat[i]);
        assert_eq!(theirs_pic.scans[i], 4);
        assert_eq!(
            theirs_pic.positives[i], 0,
            "positives shown are the team's own"
        );
        // Without positives, remote scans weigh exactly like own ones.
        let (_, _, mut own, mut own_pic) = setup(0.02);
        for _ in 0..4 {
            own.apply(&mut own_pic, c, AgentKind::Drone, false);
        }
        let total = own.local_counts(i);
        assert!(shared.set_remote(&mut shared_pic, c, total));
        assert!(
            !shared.set_remote(&mut shared_pic, c, total),
            "same total: no change"
        );
        assert!((shared_pic.heat[i] - own_pic.heat[i]).abs() < 1e-12);
        assert_eq!(shared_pic.scans[i], 4);
        assert_eq!(shared.local_counts(i), CellCounts::default());
        // An own scan adds on top; a refit keeps the remote evidence in the heat.
        shared.apply(&mut shared_pic, c, AgentKind::Drone, false);
        own.apply(&mut own_pic, c, AgentKind::Drone, false);
        assert_eq!(shared_pic.scans[i], 5);
        assert!((shared_pic.heat[i] - own_pic.heat[i]).abs() < 1e-12);
        shared.refit(&mut shared_pic);
        let before = shared_pic.heat[i];
        assert!(
            before < shared.prior()[i],
            "remote negatives still lower the heat"
        );
        // Another team's confirmation is taken once and zeroes the heat.
        assert!(shared.confirm_remote(&mut shared_pic, c));
        assert!(!shared.confirm_remote(&mut shared_pic, c));
        assert_eq!(shared_pic.heat[i], 0.0);
        assert_eq!(shared_pic.confirmed_count(), 1);
        // Off-grid cells are refused, never applied.
        let off = Cell::new(map.dims.width, 0);
        assert!(!shared.set_remote(&mut shared_pic, off, total));
        assert!(!shared.confirm_remote(&mut shared_pic, off));
    }

    #[test]
    fn counts_merge_by_max_within_a_team_and_sum_across_teams() {
        let a = CellCounts {
            pos: [1, 0, 2],
            neg: [3, 0, 0],
        };
        let b = CellCounts {
            pos: [0, 1, 2],
            neg: [4, 0, 0],
        };
        assert_eq!(
            a.max(b),
            CellCounts {
                pos: [1, 1, 2],
                neg: [4, 0, 0]
            }
        );
        assert_eq!(a.plus(b).total(), 13);
        assert_eq!(a.max(a), a);
    }

    #[test]
    fn the_uniform_model_gives_the_scenario_prior() {
        let (s, map, b, pic) = setup(0.0);
        for c in map.free_cells() {
            let i = map.dims.index(c);
            assert!((b.prior()[i] - s.prior()).abs() < 1e-12);
            assert!((pic.heat[i] - s.prior()).abs() < 1e-12);
        }
    }

    #[test]
    fn no_single_positive_is_a_certainty_even_when_the_file_says_no_false_alarms() {
        let (_, map, mut b, mut pic) = setup(0.0);
        let c = map.free_cells().nth(30).unwrap();
        b.apply(&mut pic, c, AgentKind::Responder, true);
        let p = pic.heat[map.dims.index(c)];
        assert!(p < 0.99 && p > 0.5, "{p}");
        // Negatives bring it down again.
        for _ in 0..4 {
            b.apply(&mut pic, c, AgentKind::Responder, false);
        }
        assert!(pic.heat[map.dims.index(c)] < 0.2);
    }

    #[test]
    fn the_posterior_matches_the_sequential_rule_at_fixed_estimates() {
        let (_, map, mut b, mut pic) = setup(0.05);
        let mut seq = pic.clone();
        let c = map.free_cells().nth(7).unwrap();
        let i = map.dims.index(c);
        let est = b.estimate();
        for (k, d) in [
            (AgentKind::Responder, true),
            (AgentKind::Drone, false),
            (AgentKind::Responder, false),
        ] {
            b.apply(&mut pic, c, k, d);
            seq.apply(c, d, est.pd[k as usize], est.fa);
        }
        assert!((pic.heat[i] - seq.heat[i]).abs() < 1e-12);
    }

    /// Simulates scans of a world with known truth and checks that EM recovers it.
    fn calibrate(true_pd: f64, true_fa: f64, nominal_fa: f64) -> SensorEstimate {
        use rand::{RngExt, SeedableRng};
        let (_, map, mut b, mut pic) = setup(nominal_fa);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let cells: Vec<Cell> = map.free_cells().collect();
        let survivor: Vec<bool> = cells.iter().map(|_| rng.random_bool(0.06)).collect();
        for _ in 0..6 {
            for (c, &s) in cells.iter().zip(&survivor) {
                let d = if s {
                    rng.random_bool(true_pd)
                } else {
                    rng.random_bool(true_fa)
                };
                b.apply(&mut pic, *c, AgentKind::Responder, d);
                b.maybe_refit(&mut pic);
            }
        }
        b.refit(&mut pic);
        b.estimate()
    }

    #[test]
    fn em_finds_unknown_false_alarms_and_a_wrong_pd() {
        let e = calibrate(0.45, 0.04, 0.0);
        assert!((e.fa - 0.04).abs() < 0.012, "fa {}", e.fa);
        assert!((e.pd[0] - 0.45).abs() < 0.12, "pd {}", e.pd[0]);
        let e = calibrate(0.7, 0.0, 0.0);
        assert!(e.fa < 0.004, "fa {}", e.fa);
        assert!((e.pd[0] - 0.7).abs() < 0.1, "pd {}", e.pd[0]);
        // Kinds without data keep their nominal values.
        assert!((e.pd[2] - 0.7).abs() < 1e-9);
    }

    #[test]
    fn the_prior_adapts_to_where_survivors_are_found() {
        // Survivors only in the left half; the feature "near confirmed" should learn it.
        let (s, map, _, _) = setup(0.0);
        let config = BeliefConfig {
            adapt_mask: u32::MAX,
            ..BeliefConfig::default()
        };
        let mut b = Belief::adaptive(&s, &map, &PriorModel::default(), config);
        let mut pic = b.picture(&map, s.confirm_rule());
        let left: Vec<Cell> = map.free_cells().filter(|c| c.x < 4).collect();
        for (n, c) in left.iter().enumerate().take(12) {
            if n % 2 == 0 {
                for _ in 0..3 {
                    b.apply(&mut pic, *c, AgentKind::Responder, true);
                }
            }
        }
        for c in map.free_cells().filter(|c| c.x >= 14) {
            for _ in 0..3 {
                b.apply(&mut pic, c, AgentKind::Responder, false);
            }
        }
        for _ in 0..5 {
            b.refit(&mut pic);
        }
        let w = b.prior_model().0.weights;
        assert!(w[NEAR_CONFIRMED] > 0.2, "{w:?}");
        let near = left[1];
        let far = map.free_cells().find(|c| c.x == 10).unwrap();
        assert!(b.prior()[map.dims.index(near)] > b.prior()[map.dims.index(far)]);
    }

    fn base_distance() -> usize {
        FEATURE_NAMES
            .iter()
            .position(|&n| n == "base_distance")
            .unwrap()
    }

    /// A belief on a prior model that says "near the base" (weights on the base distance
    /// only, fixed), after every free cell was scanned three times in a world whose survivors
    /// are `near_base` or spread evenly.
    fn weighed(near_base: bool, config: BeliefConfig) -> (Map, Belief, Picture) {
        use rand::{RngExt, SeedableRng};
        let (s, map, _, _) = setup(0.0);
        let mut model = PriorModel::default();
        model.weights[base_distance()] = -6.0;
        let mut b = Belief::adaptive(&s, &map, &model, config);
        let mut pic = b.picture(&map, s.confirm_rule());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let cells: Vec<Cell> = map.free_cells().collect();
        let base = map.base;
        for &c in &cells {
            let chance = if near_base {
                if c.manhattan(base) < 8 { 0.3 } else { 0.0 }
            } else {
                0.06
            };
            let survivor = rng.random_bool(chance);
            for _ in 0..3 {
                let detected = survivor && rng.random_bool(0.7);
                b.apply(&mut pic, c, AgentKind::Responder, detected);
            }
        }
        b.refit(&mut pic);
        (map, b, pic)
    }

    #[test]
    fn the_scans_decide_between_the_learned_prior_and_the_nominal_one() {
        let fixed = BeliefConfig {
            adapt_prior: false,
            ..BeliefConfig::default()
        };
        // Before any scan: the prior odds.
        let (s, map, _, _) = setup(0.0);
        let fresh = Belief::adaptive(&s, &map, &PriorModel::default(), fixed);
        let odds = fixed.learned_log_odds;
        assert!((fresh.learned_share() - logistic(odds)).abs() < 1e-12);
        let (_, clustered, _) = weighed(true, fixed);
        let (_, uniform, _) = weighed(false, fixed);
        let (c, u) = (clustered.learned_share(), uniform.learned_share());
        assert!(c > 0.99, "a world like the learned prior keeps it: {c}");
        assert!(
            u < 0.01,
            "a uniform world returns to the nominal prior: {u}"
        );
        // The prior in use is the mixture, and still expects E survivors.
        let (map, alone, _) = weighed(
            false,
            BeliefConfig {
                weigh_nominal: false,
                ..fixed
            },
        );
        assert_eq!(alone.learned_share(), 1.0);
        let free = map.free_cells().count() as f64;
        let nominal = alone.expected() / free;
        for c in map.free_cells() {
            let i = map.dims.index(c);
            let mixed = u * alone.prior()[i] + (1.0 - u) * nominal;
            assert!((uniform.prior()[i] - mixed).abs() < 1e-12);
        }
        let total: f64 = uniform.prior().iter().sum();
        assert!((total - uniform.expected()).abs() < 1e-6, "{total}");
    }

    #[test]
    fn a_fitted_weight_pays_for_itself_in_evidence() {
        // With the base-distance weight free, a uniform world's noise could be fitted; the
        // penalty keeps the share lower than without it.
        let free = BeliefConfig {
            adapt_mask: 1 << base_distance(),
            ..BeliefConfig::default()
        };
        let (_, charged, _) = weighed(false, free);
        let (_, uncharged, _) = weighed(
            false,
            BeliefConfig {
                fit_penalty: 0.0,
                ..free
            },
        );
        let (a, b) = (charged.learned_share(), uncharged.learned_share());
        assert!(a < b, "{a} {b}");
    }

    #[test]
    fn the_log_mixture_is_exact_and_finite() {
        for p in [1e-6, 0.04, 0.5, 0.999] {
            for llr in [-30.0, -2.0, 0.0, 1.5, 40.0] {
                let naive = (1.0 - p + p * f64::exp(llr)).ln();
                assert!((log_mixture(p, llr) - naive).abs() < 1e-9, "{p} {llr}");
            }
        }
        assert!(log_mixture(0.0, 800.0).is_finite());
        assert!(log_mixture(1.0, -800.0).is_finite());
    }

    #[test]
    fn a_new_anchor_moves_the_prior_and_the_heat_and_is_no_refit() {
        let (s, map, mut b, mut pic) = setup(0.02);
        let scanned = map.free_cells().nth(10).unwrap();
        for _ in 0..2 {
            b.apply(&mut pic, scanned, AgentKind::Drone, false);
        }
        let (heat, prior, refits, estimate) = (
            pic.heat.clone(),
            b.prior().to_vec(),
            b.refits(),
            b.estimate(),
        );
        let mut w = [0.0; FEATURES];
        w[0] = 1.5;
        w[6] = -0.5;
        assert!(b.set_anchor(&mut pic, w));
        assert_eq!(b.prior_model().1.weights, w, "the anchor");
        // Frozen weights (all but dense rubble by default) take the anchor's values.
        assert!((b.prior_model().0.weights[0] - 1.5).abs() < 1e-12);
        assert_eq!(b.prior_model().1.version, 0, "the shipped version stays");
        assert_ne!(b.prior(), &prior[..]);
        assert_ne!(pic.heat, heat);
        assert_eq!((b.refits(), b.estimate()), (refits, estimate));
        // The heat is the posterior under the new prior.
        let i = map.dims.index(scanned);
        assert!(pic.heat[i] < b.prior()[i]);
        let other = map.dims.index(map.free_cells().nth(200).unwrap());
        assert!((pic.heat[other] - b.prior()[other]).abs() < 1e-9);
        // Refused, changing nothing: a non-finite weight, a fixed belief.
        let before = b.clone();
        w[2] = f64::NAN;
        assert!(!b.set_anchor(&mut pic, w));
        assert_eq!(b, before);
        let mut fixed = Belief::fixed(&map, vec![0.05; map.dims.cells()], [0.7; 3], 0.0);
        let mut fixed_pic = fixed.picture(&map, s.confirm_rule());
        assert!(!fixed.set_anchor(&mut fixed_pic, [0.0; FEATURES]));
        assert_eq!(b.labelled_cells(), 1);
    }

    #[test]
    fn a_fixed_belief_keeps_its_values() {
        let (s, map, _, _) = setup(0.0);
        let prior = vec![0.05; map.dims.cells()];
        let mut b = Belief::fixed(&map, prior, [0.7, 0.6, 0.7], 0.0);
        let mut pic = b.picture(&map, s.confirm_rule());
        let c = map.free_cells().nth(3).unwrap();
        b.apply(&mut pic, c, AgentKind::Responder, true);
        assert!(pic.heat[map.dims.index(c)] > 0.999_999, "fa 0: certain");
        assert!(!b.maybe_refit(&mut pic));
        assert_eq!(b.estimate().pd, [0.7, 0.6, 0.7]);
    }

    #[test]
    fn a_new_fixed_prior_rewrites_the_heat_with_the_scans_kept() {
        let (s, map, mut adaptive, _) = setup(0.0);
        let n = map.dims.cells();
        let mut b = Belief::fixed(&map, vec![0.05; n], [0.7, 0.6, 0.7], 0.0);
        let mut pic = b.picture(&map, s.confirm_rule());
        let mut free = map.free_cells();
        let (c, d) = (free.next().unwrap(), free.next().unwrap());
        b.apply(&mut pic, c, AgentKind::Responder, false);
        b.set_prior(&mut pic, &vec![0.5; n]);
        let (i, j) = (map.dims.index(c), map.dims.index(d));
        assert!((pic.heat[j] - 0.5).abs() < 1e-12);
        // One miss at pd 0.7: 0.5 * 0.3 / (0.5 * 0.3 + 0.5).
        assert!((pic.heat[i] - 0.15 / 0.65).abs() < 1e-9, "{}", pic.heat[i]);
        assert!((b.expected() - 0.5 * n as f64).abs() < 1e-9);
        // A wrong length is ignored; an adaptive belief keeps its prior.
        b.set_prior(&mut pic, &[0.9]);
        assert!((pic.heat[j] - 0.5).abs() < 1e-12);
        let before = adaptive.prior().to_vec();
        adaptive.set_prior(&mut pic, &vec![0.5; n]);
        assert_eq!(adaptive.prior(), &before[..]);
    }

    #[test]
    fn prior_models_round_trip_through_aasq() {
        let m = PriorModel {
            weights: [0.5, -1.0, 2.0, 1.5, 0.25, -0.5, -2.0, 1.0],
            version: 3,
        };
        let bytes = m.to_model("test").unwrap().to_bytes().unwrap();
        assert!(bytes.len() < 16 * 1024);
        let back = PriorModel::from_bytes(&bytes).unwrap();
        assert_eq!(back.version, 3);
        for (a, b) in back.weights.iter().zip(m.weights) {
            assert!((a - b).abs() < 0.02, "{a} vs {b}");
        }
        assert!(PriorModel::from_bytes(&bytes[..bytes.len() - 1]).is_err());
    }

    /// A 30x30 open area fully scanned once: survivors (r = 1) where `hit` says, every other
    /// cell a soft negative; the base is uniform with `expected` survivors.
    fn scanned_area(
        hit: impl Fn(u16, u16) -> bool,
    ) -> (Dims, Vec<bool>, Vec<f64>, Vec<ScannedCell>) {
        let dims = Dims::new(30, 30);
        let free = vec![true; dims.cells()];
        let base = vec![20.0 / dims.cells() as f64; dims.cells()];
        let cells = (0..dims.cells())
            .map(|i| {
                let c = dims.cell(i);
                let found = hit(c.x, c.y);
                ScannedCell {
                    cell: i,
                    r: if found { 1.0 } else { 0.01 },
                    source: found,
                }
            })
            .collect();
        (dims, free, base, cells)
    }

    #[test]
    fn clustered_finds_give_a_share_and_mass_near_them() {
        // Finds within 2 cells of (8, 8) and of (22, 20).
        let near = |x: u16, y: u16, cx: u16, cy: u16| x.abs_diff(cx) + y.abs_diff(cy) <= 2;
        let (dims, free, base, cells) =
            scanned_area(|x, y| (near(x, y, 8, 8) || near(x, y, 22, 20)) && (x + y) % 2 == 0);
        let mut density = Vec::new();
        let config = BeliefConfig::default();
        let fit = fit_cluster(dims, &free, 20.0, &base, &cells, &config, &mut density);
        assert!(fit.share > 0.3, "{fit:?}");
        assert!(CLUSTER_SIGMAS.contains(&fit.sigma));
        assert!((density.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        let at = |x, y| density[dims.index(Cell::new(x, y))];
        assert!(at(9, 8) > 50.0 * at(15, 3), "{} vs {}", at(9, 8), at(15, 3));
    }

    #[test]
    fn finds_spread_evenly_give_no_share() {
        // One find every 7 cells in both directions: no two near each other.
        let (dims, free, base, cells) = scanned_area(|x, y| x % 7 == 3 && y % 7 == 3);
        let mut density = Vec::new();
        let fit = fit_cluster(
            dims,
            &free,
            20.0,
            &base,
            &cells,
            &BeliefConfig::default(),
            &mut density,
        );
        assert_eq!(fit, ClusterFit::default());
        assert!(density.iter().all(|&d| d == 0.0));
        // A lone find proves nothing either.
        let (dims, free, base, cells) = scanned_area(|x, y| (x, y) == (5, 5));
        let fit = fit_cluster(
            dims,
            &free,
            20.0,
            &base,
            &cells,
            &BeliefConfig::default(),
            &mut density,
        );
        assert_eq!(fit.share, 0.0);
    }

    #[test]
    fn the_share_maximises_a_concave_objective() {
        // Two kinds of points: where x > b the labels say "more", elsewhere "less".
        let points: Vec<(f64, f64, f64)> = (0..200)
            .map(|i| {
                if i % 4 == 0 {
                    (0.05, 0.15, 0.1)
                } else {
                    (0.05, 0.0, 0.05)
                }
            })
            .collect();
        let (l, ll) = best_share(&points, 0.0, 0.9);
        assert!(l > 0.05 && l < 0.5, "{l}");
        // Bounded below the optimum, the search stops at the bound, and does worse.
        let (at, other) = best_share(&points, 0.0, 0.5 * l);
        assert!((at - 0.5 * l).abs() < 1e-12 && other < ll);
        // A cost pulls it down; the bound caps it.
        assert!(best_share(&points, 20.0, 0.9).0 < l);
        assert!(best_share(&points, 0.0, 0.1).0 <= 0.1);
    }

    /// A belief with the find-driven component on, after confirming a tight cluster of
    /// survivors and scanning the rest of the map empty.
    fn clustered_belief() -> (Map, Belief) {
        let (s, map, _, _) = setup(0.0);
        let config = BeliefConfig {
            cluster: true,
            ..BeliefConfig::default()
        };
        let mut b = Belief::adaptive(&s, &map, &PriorModel::default(), config);
        let mut pic = b.picture(&map, s.confirm_rule());
        let centre = Cell::new(6, 6);
        for c in map.free_cells() {
            let d = c.manhattan(centre);
            let found = d <= 2 && (c.x + c.y) % 2 == 0;
            if d > 6 || found {
                for _ in 0..3 {
                    b.apply(&mut pic, c, AgentKind::Responder, found);
                }
            }
        }
        for _ in 0..3 {
            b.refit(&mut pic);
        }
        (map, b)
    }

    #[test]
    fn the_component_moves_the_prior_towards_finds_and_keeps_its_mass() {
        let (map, b) = clustered_belief();
        assert!(b.cluster().share > 0.0, "{:?}", b.cluster());
        let sum: f64 = b.prior().iter().sum();
        assert!((sum - b.expected()).abs() < 1e-6 * b.expected(), "{sum}");
        // An unscanned cell next to the cluster against one far from it.
        let near = map
            .free_cells()
            .find(|c| c.manhattan(Cell::new(6, 6)) == 3)
            .unwrap();
        let far = map
            .free_cells()
            .filter(|c| c.manhattan(Cell::new(6, 6)) == 6)
            .last()
            .unwrap();
        assert!(b.prior()[map.dims.index(near)] > 2.0 * b.prior()[map.dims.index(far)]);
        // Deterministic: the same scans give the same prior, bit for bit.
        assert_eq!(clustered_belief().1.prior(), b.prior());
    }

    #[test]
    fn the_component_is_off_by_default() {
        let (_, map, mut b, mut pic) = setup(0.0);
        let c = map.free_cells().nth(30).unwrap();
        for n in map.free_cells().take(40) {
            for _ in 0..3 {
                b.apply(
                    &mut pic,
                    n,
                    AgentKind::Responder,
                    n == c || n.manhattan(c) == 2,
                );
            }
        }
        b.refit(&mut pic);
        assert_eq!(b.cluster(), ClusterFit::default());
    }

    proptest! {
        #[test]
        fn heat_stays_a_probability(scans in prop::collection::vec((0usize..400, 0usize..3, any::<bool>()), 0..300)) {
            let (_, map, mut b, mut pic) = setup(0.0);
            for (i, k, d) in scans {
                let c = map.dims.cell(i);
                b.apply(&mut pic, c, AgentKind::ALL[k], d);
                b.maybe_refit(&mut pic);
            }
            b.refit(&mut pic);
            for (h, &o) in pic.heat.iter().zip(&map.obstacles) {
                prop_assert!(h.is_finite() && (0.0..=1.0).contains(h));
                if o { prop_assert_eq!(*h, 0.0); }
            }
            let e = b.estimate();
            prop_assert!(e.fa > 0.0 && e.pd.iter().all(|p| (0.0..1.0).contains(p)));
        }
    }
}
