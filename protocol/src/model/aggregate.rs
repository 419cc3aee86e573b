//! Federated aggregation: reliability weights, Eq. 3, robust alternatives, and the validation
//! every upload passes before it is merged.
//!
//! # Reliability weight (Eq. 3's `w_i`)
//!
//! With `c` the communication success rate, `b` the battery level (both clamped to `[0, 1]`,
//! NaN counts as 0) and `r` the recent episode return min-max normalised over the round's
//! participants (`(R_i - min R) / (max R - min R)`; every `r = 1` when the spread is below
//! `1e-9 * max(1, |R|)` or there is one participant; a non-finite return counts as `r = 0`):
//!
//! `w_i = floor + (1 - floor) * (a c + g b + h r) / (a + g + h)`
//!
//! with defaults `a = 0.4` (comm), `g = 0.2` (battery), `h = 0.4` (return), `floor = 0.1`
//! ([`ReliabilityConfig`]). Additive rather than multiplicative so that one poor factor (a
//! nearly empty battery) lowers but does not erase an otherwise good model. Every weight lies in
//! `[floor, 1]`: the cap is 1, the most reliable agent counts at most `1 / floor = 10` times the
//! least, and the sum over any non-empty round is at least `floor * N > 0`. Min-max normalising
//! the returns makes them comparable across grid sizes and reward scales.
//!
//! # Validation ([`validate`]), in order, each with a [`RejectReason`]
//!
//! 1. architecture equal to the global model's (names, shapes, order);
//! 2. (weighted mean only) weight finite and `>= 0`;
//! 3. every value finite;
//! 4. update norm bound `||theta_i - theta_global||_2 <= k * ref`, `k =`
//!    [`ValidationConfig::max_update_ratio`] (default 2), `ref = ||theta_global||_2` when that
//!    is at least [`ValidationConfig::min_reference_norm`], otherwise (a zero or tiny global,
//!    as before the first round) the median of the uploads' own norms, floored at
//!    `min_reference_norm`. One local sync period (1000 steps) moves a network far less than
//!    its own norm, so honest uploads pass with a wide margin while an upload scaled by 1000
//!    (distance `999 ||theta||`) is refused; a sign-flipped one (distance `2 ||theta||`) sits
//!    at the default bound, so lower `k` for stricter rounds.
//!
//! If no upload survives, or the surviving weights sum to 0, the previous global model is
//! returned unchanged and [`Outcome::KeptPrevious`] says why.
//!
//! All sums are in f64; scratch buffers are allocated once per call, never per element.

use crate::model::file::check_arch;
use crate::model::params::{Architecture, LayoutError, ParamSet};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// What an agent reports about itself with an upload.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReliabilityInputs {
    /// Share of the agent's recent requests to the core that succeeded, in `[0, 1]`.
    pub comm_success_rate: f32,
    /// Battery level in `[0, 1]`.
    pub battery: f32,
    /// Mean return of the agent's recent episodes (any scale).
    pub recent_return: f32,
}

/// Coefficients of the reliability weight (see the module doc).
#[derive(Clone, Debug, PartialEq)]
pub struct ReliabilityConfig {
    pub comm_coef: f64,
    pub battery_coef: f64,
    pub return_coef: f64,
    /// Smallest weight, in `(0, 1]`.
    pub floor: f64,
}

impl Default for ReliabilityConfig {
    fn default() -> Self {
        Self {
            comm_coef: 0.4,
            battery_coef: 0.2,
            return_coef: 0.4,
            floor: 0.1,
        }
    }
}

fn unit(x: f32) -> f64 {
    if x.is_nan() {
        0.0
    } else {
        (x as f64).clamp(0.0, 1.0)
    }
}

/// The reliability weight `w_i` of every participant of a round, each in `[floor, 1]`.
pub fn reliability_weights(inputs: &[ReliabilityInputs], cfg: &ReliabilityConfig) -> Vec<f64> {
    let floor = if cfg.floor.is_finite() {
        cfg.floor.clamp(1e-6, 1.0)
    } else {
        0.1
    };
    let coef = |c: f64| if c.is_finite() { c.max(0.0) } else { 0.0 };
    let (a, g, h) = (
        coef(cfg.comm_coef),
        coef(cfg.battery_coef),
        coef(cfg.return_coef),
    );
    let total = a + g + h;
    let (lo, hi) = inputs
        .iter()
        .map(|i| i.recent_return as f64)
        .filter(|r| r.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), r| {
            (lo.min(r), hi.max(r))
        });
    let spread = hi - lo;
    let informative = spread.is_finite() && spread > 1e-9 * lo.abs().max(hi.abs()).max(1.0);
    inputs
        .iter()
        .map(|i| {
            let ret = i.recent_return as f64;
            let r = if !ret.is_finite() {
                0.0
            } else if informative {
                (ret - lo) / spread
            } else {
                1.0
            };
            let score = if total > 0.0 {
                (a * unit(i.comm_success_rate) + g * unit(i.battery) + h * r) / total
            } else {
                1.0
            };
            floor + (1.0 - floor) * score.clamp(0.0, 1.0)
        })
        .collect()
}

/// How uploads are combined.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Rule {
    /// Eq. 3: `sum(w_i theta_i) / sum(w_i)`.
    WeightedMean,
    /// Plain FedAvg: every accepted upload weighs the same.
    FedAvg,
    /// Coordinate-wise median (weights ignored).
    Median,
    /// Coordinate-wise mean after dropping `floor(trim * n)` values at each end (weights
    /// ignored); `trim` in `[0, 0.5)`.
    TrimmedMean { trim: f64 },
}

/// Bounds applied by [`validate`].
#[derive(Clone, Debug, PartialEq)]
pub struct ValidationConfig {
    /// `k` in `||theta_i - theta_global|| <= k * ref`; `f64::INFINITY` disables the check.
    pub max_update_ratio: f64,
    /// Below this global norm the reference becomes the median upload norm.
    pub min_reference_norm: f64,
}

impl Default for ValidationConfig {
    fn default() -> Self {
        Self {
            max_update_ratio: 2.0,
            min_reference_norm: 1e-3,
        }
    }
}

/// One agent's contribution to a round.
#[derive(Clone, Copy, Debug)]
pub struct Upload<'a> {
    pub agent_id: u32,
    pub params: &'a ParamSet,
    /// Eq. 3's `w_i` (e.g. from [`reliability_weights`]).
    pub weight: f64,
}

/// Why an upload was left out.
#[derive(Debug, Error, PartialEq)]
pub enum RejectReason {
    #[error("architecture differs from the global model: {0}")]
    Architecture(LayoutError),
    #[error("weight {weight} is not a finite non-negative number")]
    InvalidWeight { weight: f64 },
    #[error("non-finite value in `{tensor}` at index {index}")]
    NonFinite { tensor: String, index: usize },
    #[error("update norm {norm:.4e} exceeds the bound {bound:.4e}")]
    UpdateTooLarge { norm: f64, bound: f64 },
}

/// An upload left out, and why.
#[derive(Debug, PartialEq)]
pub struct Rejection {
    pub agent_id: u32,
    pub reason: RejectReason,
}

/// Why the previous global model was kept.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KeepReason {
    NoValidUpload,
    ZeroWeightSum,
}

/// Whether the round produced a new model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    Merged,
    KeptPrevious(KeepReason),
}

/// The result of [`aggregate`].
#[derive(Debug)]
pub struct Aggregated {
    /// The new global model, or a copy of the previous one.
    pub params: ParamSet,
    pub outcome: Outcome,
    /// Accepted uploads with their normalised weight (sums to 1 when merged; for the median
    /// and trimmed mean, the nominal `1 / n`).
    pub accepted: Vec<(u32, f64)>,
    pub rejected: Vec<Rejection>,
}

/// Why [`combine`] could not produce parameters.
#[derive(Debug, Error, PartialEq)]
pub enum CombineError {
    #[error("nothing to combine")]
    Empty,
    #[error("weights sum to zero")]
    ZeroWeightSum,
    #[error("member {index}: {reason}")]
    Invalid { index: usize, reason: RejectReason },
}

/// Sum of squares with 8 independent f64 accumulators, so the loop vectorises (a single
/// running sum would serialise on the add latency).
fn sum_sq(a: &[f32], b: Option<&[f32]>) -> f64 {
    let mut lanes = [0f64; 8];
    match b {
        None => {
            let mut it = a.chunks_exact(8);
            for c in &mut it {
                for (l, &x) in lanes.iter_mut().zip(c) {
                    *l += x as f64 * x as f64;
                }
            }
            for (l, &x) in lanes.iter_mut().zip(it.remainder()) {
                *l += x as f64 * x as f64;
            }
        }
        Some(b) => {
            let (mut ia, mut ib) = (a.chunks_exact(8), b.chunks_exact(8));
            for (ca, cb) in (&mut ia).zip(&mut ib) {
                for ((l, &x), &y) in lanes.iter_mut().zip(ca).zip(cb) {
                    let d = x as f64 - y as f64;
                    *l += d * d;
                }
            }
            for ((l, &x), &y) in lanes.iter_mut().zip(ia.remainder()).zip(ib.remainder()) {
                let d = x as f64 - y as f64;
                *l += d * d;
            }
        }
    }
    lanes.iter().sum()
}

/// L2 norm over all values, in f64.
pub fn l2_norm(p: &ParamSet) -> f64 {
    p.values.iter().map(|v| sum_sq(v, None)).sum::<f64>().sqrt()
}

/// L2 distance between two parameter sets of the same architecture, in f64.
pub fn l2_distance(a: &ParamSet, b: &ParamSet) -> f64 {
    a.values
        .iter()
        .zip(&b.values)
        .map(|(x, y)| sum_sq(x, Some(y)))
        .sum::<f64>()
        .sqrt()
}

/// The first non-finite value, found cheaply: a tensor's sum of squares is finite unless it
/// holds a non-finite value (or overflows, which the exact scan then tells apart).
fn first_non_finite(p: &ParamSet) -> Option<(String, usize)> {
    for (spec, v) in p.arch.tensors.iter().zip(&p.values) {
        if sum_sq(v, None).is_finite() {
            continue;
        }
        if let Some(index) = v.iter().position(|x| !x.is_finite()) {
            return Some((spec.name.clone(), index));
        }
    }
    None
}

/// Checks architecture, (for `rule == WeightedMean`) weight, and finiteness. The norm bound
/// needs the whole round's reference and is applied in [`aggregate`].
fn check_basic(arch: &Architecture, u: &Upload<'_>, rule: Rule) -> Result<(), RejectReason> {
    check_arch(arch, &u.params.arch).map_err(RejectReason::Architecture)?;
    // The values must match the declared shapes too (a hand-built ParamSet could lie).
    for (spec, v) in arch.tensors.iter().zip(&u.params.values) {
        if spec.checked_len() != Some(v.len()) {
            return Err(RejectReason::Architecture(LayoutError::TensorLen {
                name: spec.name.clone(),
                expected: spec.len(),
                got: v.len(),
            }));
        }
    }
    if u.params.values.len() != arch.tensors.len() {
        return Err(RejectReason::Architecture(LayoutError::TensorCount {
            expected: arch.tensors.len(),
            got: u.params.values.len(),
        }));
    }
    if rule == Rule::WeightedMean && !(u.weight.is_finite() && u.weight >= 0.0) {
        return Err(RejectReason::InvalidWeight { weight: u.weight });
    }
    if let Some((tensor, index)) = first_non_finite(u.params) {
        return Err(RejectReason::NonFinite { tensor, index });
    }
    Ok(())
}

/// Validates one upload against `global` with an explicit reference norm (see module doc).
pub fn validate(
    global: &ParamSet,
    upload: &Upload<'_>,
    rule: Rule,
    cfg: &ValidationConfig,
    reference_norm: f64,
) -> Result<(), RejectReason> {
    check_basic(&global.arch, upload, rule)?;
    check_norm(global, upload, cfg, reference_norm)
}

fn check_norm(
    global: &ParamSet,
    upload: &Upload<'_>,
    cfg: &ValidationConfig,
    reference_norm: f64,
) -> Result<(), RejectReason> {
    if cfg.max_update_ratio.is_finite() {
        let norm = l2_distance(upload.params, global);
        let bound = cfg.max_update_ratio * reference_norm;
        if norm.is_nan() || norm > bound {
            return Err(RejectReason::UpdateTooLarge { norm, bound });
        }
    }
    Ok(())
}

/// Validates every upload, then combines the accepted ones with `rule`; keeps `global` when
/// nothing valid (or no weight) is left.
pub fn aggregate(
    global: &ParamSet,
    uploads: &[Upload<'_>],
    rule: Rule,
    cfg: &ValidationConfig,
) -> Aggregated {
    let mut rejected = Vec::new();
    let mut basic_ok: Vec<&Upload<'_>> = Vec::with_capacity(uploads.len());
    for u in uploads {
        match check_basic(&global.arch, u, rule) {
            Ok(()) => basic_ok.push(u),
            Err(reason) => rejected.push(Rejection {
                agent_id: u.agent_id,
                reason,
            }),
        }
    }
    let global_norm = l2_norm(global);
    let min_ref = if cfg.min_reference_norm.is_finite() {
        cfg.min_reference_norm.max(0.0)
    } else {
        0.0
    };
    let reference = if global_norm >= min_ref {
        global_norm
    } else {
        let mut norms: Vec<f64> = basic_ok.iter().map(|u| l2_norm(u.params)).collect();
        norms.sort_unstable_by(f64::total_cmp);
        norms
            .get(norms.len() / 2)
            .copied()
            .unwrap_or(0.0)
            .max(min_ref)
    };
    let mut members: Vec<(u32, &ParamSet, f64)> = Vec::with_capacity(basic_ok.len());
    for u in basic_ok {
        match check_norm(global, u, cfg, reference) {
            Ok(()) => members.push((u.agent_id, u.params, u.weight)),
            Err(reason) => rejected.push(Rejection {
                agent_id: u.agent_id,
                reason,
            }),
        }
    }
    let kept = |why, rejected| Aggregated {
        params: global.clone(),
        outcome: Outcome::KeptPrevious(why),
        accepted: Vec::new(),
        rejected,
    };
    if members.is_empty() {
        return kept(KeepReason::NoValidUpload, rejected);
    }
    let pairs: Vec<(&ParamSet, f64)> = members.iter().map(|&(_, p, w)| (p, w)).collect();
    let weights = effective_weights(&pairs, rule);
    let total: f64 = weights.iter().sum();
    if !positive(total) {
        return kept(KeepReason::ZeroWeightSum, rejected);
    }
    match combine_unchecked(&global.arch, &pairs, &weights, rule) {
        Some(params) => Aggregated {
            params,
            outcome: Outcome::Merged,
            accepted: members
                .iter()
                .zip(&weights)
                .map(|(&(id, _, _), &w)| (id, w / total))
                .collect(),
            rejected,
        },
        None => kept(KeepReason::ZeroWeightSum, rejected),
    }
}

/// Combines parameter sets with `rule` after checking architecture (against the first),
/// weights and finiteness; no norm bound (there is no reference). Used for merging model files.
pub fn combine(members: &[(&ParamSet, f64)], rule: Rule) -> Result<ParamSet, CombineError> {
    let Some(&(first, _)) = members.first() else {
        return Err(CombineError::Empty);
    };
    for (index, &(p, weight)) in members.iter().enumerate() {
        let u = Upload {
            agent_id: index as u32,
            params: p,
            weight,
        };
        check_basic(&first.arch, &u, rule)
            .map_err(|reason| CombineError::Invalid { index, reason })?;
    }
    let weights = effective_weights(members, rule);
    if !positive(weights.iter().sum::<f64>()) {
        return Err(CombineError::ZeroWeightSum);
    }
    combine_unchecked(&first.arch, members, &weights, rule).ok_or(CombineError::ZeroWeightSum)
}

/// A usable weight sum: finite and above zero (an overflowing sum counts as unusable).
fn positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

fn effective_weights(members: &[(&ParamSet, f64)], rule: Rule) -> Vec<f64> {
    match rule {
        Rule::WeightedMean => members.iter().map(|&(_, w)| w).collect(),
        _ => vec![1.0; members.len()],
    }
}

/// The combination itself; members are known valid and share `arch`.
fn combine_unchecked(
    arch: &Architecture,
    members: &[(&ParamSet, f64)],
    weights: &[f64],
    rule: Rule,
) -> Option<ParamSet> {
    let n = members.len();
    if n == 0 {
        return None;
    }
    let max_len = arch.tensors.iter().map(|t| t.len()).max().unwrap_or(0);
    let mut values = Vec::with_capacity(arch.tensors.len());
    match rule {
        Rule::WeightedMean | Rule::FedAvg => {
            let total: f64 = weights.iter().sum();
            if !positive(total) {
                return None;
            }
            let mut acc = vec![0f64; max_len];
            for t in 0..arch.tensors.len() {
                let len = members[0].0.values[t].len();
                let acc = &mut acc[..len];
                acc.fill(0.0);
                for (&(p, _), &w) in members.iter().zip(weights) {
                    // Normalising each weight first keeps the sum within f64's comfort zone.
                    let w = w / total;
                    if w == 0.0 {
                        continue;
                    }
                    for (a, &v) in acc.iter_mut().zip(&p.values[t]) {
                        *a += w * v as f64;
                    }
                }
                values.push(acc.iter().map(|&a| a as f32).collect());
            }
        }
        Rule::Median | Rule::TrimmedMean { .. } => {
            let trim = match rule {
                Rule::TrimmedMean { trim } if trim.is_finite() => trim.clamp(0.0, 0.5),
                _ => 0.0,
            };
            // Drop k at each end but always keep at least one value.
            let k = (((trim * n as f64).floor()) as usize).min((n - 1) / 2);
            // Sort every coordinate at once: copy the members into n rows and run an odd-even
            // transposition network of elementwise min/max between rows (vectorises; n rounds
            // of n/2 row pairs). Row r then holds the r-th smallest value of each coordinate.
            let mut rows: Vec<Vec<f32>> = vec![Vec::with_capacity(max_len); n];
            for t in 0..arch.tensors.len() {
                let len = members[0].0.values[t].len();
                for (row, &(p, _)) in rows.iter_mut().zip(members) {
                    row.clear();
                    row.extend_from_slice(&p.values[t][..len]);
                }
                for round in 0..n {
                    let mut i = round % 2;
                    while i + 1 < n {
                        let (lo, hi) = rows.split_at_mut(i + 1);
                        for (a, b) in lo[i].iter_mut().zip(hi[0].iter_mut()) {
                            let (x, y) = (*a, *b);
                            *a = x.min(y);
                            *b = x.max(y);
                        }
                        i += 2;
                    }
                }
                let out: Vec<f32> = if matches!(rule, Rule::Median) {
                    if n % 2 == 1 {
                        rows[n / 2].clone()
                    } else {
                        rows[n / 2 - 1]
                            .iter()
                            .zip(&rows[n / 2])
                            .map(|(&a, &b)| ((a as f64 + b as f64) / 2.0) as f32)
                            .collect()
                    }
                } else {
                    let kept = &rows[k..n - k];
                    let inv = 1.0 / kept.len() as f64;
                    let mut acc = vec![0f64; len];
                    for row in kept {
                        for (a, &v) in acc.iter_mut().zip(row) {
                            *a += v as f64;
                        }
                    }
                    acc.iter().map(|&a| (a * inv) as f32).collect()
                };
                values.push(out);
            }
        }
    }
    ParamSet::new(arch.clone(), values).ok()
}

#[cfg(test)]
mod tests;
