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
mod tests {
    use super::*;
    use crate::model::params::TensorSpec;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use serde_json::Value;

    fn close(got: f64, exp: f64, scale: f64) -> bool {
        (got - exp).abs() <= 1e-6 * exp.abs() + 1e-12 * scale
    }

    #[test]
    fn eq3_matches_numpy() {
        let fx: Value = serde_json::from_str(include_str!("../../fixtures/eq3.json")).unwrap();
        let arch = Architecture {
            tensors: fx["tensors"]
                .as_array()
                .unwrap()
                .iter()
                .map(|t| {
                    let shape: Vec<u32> = t["shape"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|d| d.as_u64().unwrap() as u32)
                        .collect();
                    TensorSpec::new(t["name"].as_str().unwrap(), &shape)
                })
                .collect(),
        };
        let f = |v: &Value| v.as_f64().unwrap();
        let uploads = fx["uploads"].as_array().unwrap();
        let params: Vec<ParamSet> = uploads
            .iter()
            .map(|u| {
                let values = u["values"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|t| t.as_array().unwrap().iter().map(|x| f(x) as f32).collect())
                    .collect();
                ParamSet::new(arch.clone(), values).unwrap()
            })
            .collect();
        let inputs: Vec<ReliabilityInputs> = uploads
            .iter()
            .map(|u| {
                let r = &u["reliability"];
                ReliabilityInputs {
                    comm_success_rate: f(&r["comm_success_rate"]) as f32,
                    battery: f(&r["battery"]) as f32,
                    recent_return: f(&r["recent_return"]) as f32,
                }
            })
            .collect();
        let c = &fx["config"];
        let cfg = ReliabilityConfig {
            comm_coef: f(&c["comm_coef"]),
            battery_coef: f(&c["battery_coef"]),
            return_coef: f(&c["return_coef"]),
            floor: f(&c["floor"]),
        };
        let w = reliability_weights(&inputs, &cfg);
        for (got, exp) in w.iter().zip(fx["expected_weights"].as_array().unwrap()) {
            assert!((got - f(exp)).abs() < 1e-12, "weight {got} vs {}", f(exp));
        }
        let scale = params
            .iter()
            .flat_map(|p| p.flat())
            .fold(0.0f64, |m, v| m.max(v.abs() as f64));
        for (weights, key) in [
            (w.clone(), "expected"),
            (
                fx["explicit_weights"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(f)
                    .collect(),
                "expected_explicit",
            ),
        ] {
            let members: Vec<(&ParamSet, f64)> = params.iter().zip(weights).collect();
            let got = combine(&members, Rule::WeightedMean).unwrap();
            let exp = fx[key].as_array().unwrap();
            for (gt, et) in got.values.iter().zip(exp) {
                for (g, e) in gt.iter().zip(et.as_array().unwrap()) {
                    assert!(close(*g as f64, f(e), scale), "{key}: {g} vs {}", f(e));
                }
            }
        }
    }

    #[test]
    fn reliability_weights_floors_and_caps() {
        let cfg = ReliabilityConfig::default();
        let r = |c, b, ret| ReliabilityInputs {
            comm_success_rate: c,
            battery: b,
            recent_return: ret,
        };
        let w = reliability_weights(
            &[
                r(1.0, 1.0, 10.0),
                r(0.0, 0.0, -5.0),
                r(f32::NAN, 2.0, f32::NAN),
            ],
            &cfg,
        );
        assert!((w[0] - 1.0).abs() < 1e-12);
        assert!((w[1] - 0.1).abs() < 1e-12);
        // NaN comm -> 0, battery capped at 1, NaN return -> 0: 0.1 + 0.9 * 0.2.
        assert!((w[2] - 0.28).abs() < 1e-9);
        // One participant, or no spread: the return factor is neutral (1).
        let w = reliability_weights(&[r(0.0, 0.0, 3.0)], &cfg);
        assert!((w[0] - (0.1 + 0.9 * 0.4)).abs() < 1e-12);
        assert!(reliability_weights(&[], &cfg).is_empty());
        let degenerate = ReliabilityConfig {
            comm_coef: 0.0,
            battery_coef: f64::NAN,
            return_coef: -1.0,
            floor: f64::NAN,
        };
        assert_eq!(reliability_weights(&[r(0.5, 0.5, 0.0)], &degenerate), [1.0]);
    }

    fn arch() -> Architecture {
        Architecture {
            tensors: vec![
                TensorSpec::new("l.weight", &[50, 40]),
                TensorSpec::new("l.bias", &[50]),
            ],
        }
    }

    fn noisy(base: &ParamSet, rng: &mut ChaCha8Rng, rel: f32) -> ParamSet {
        let mut p = base.clone();
        for v in p.values.iter_mut().flatten() {
            *v += rel * rng.random_range(-1.0f32..1.0) * v.abs().max(0.01);
        }
        p
    }

    fn base(seed: u64) -> ParamSet {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let a = arch();
        let values = a
            .tensors
            .iter()
            .map(|t| {
                (0..t.len())
                    .map(|_| rng.random_range(-0.2f32..0.2))
                    .collect()
            })
            .collect();
        ParamSet::new(a, values).unwrap()
    }

    fn rel_l2(a: &ParamSet, b: &ParamSet) -> f64 {
        l2_distance(a, b) / l2_norm(b)
    }

    #[test]
    fn robust_to_one_scaled_or_nan_upload() {
        let global = base(1);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let honest: Vec<ParamSet> = (0..7).map(|_| noisy(&global, &mut rng, 0.05)).collect();
        let mut scaled = noisy(&global, &mut rng, 0.05);
        scaled
            .values
            .iter_mut()
            .flatten()
            .for_each(|v| *v *= 1000.0);
        let mut nan = noisy(&global, &mut rng, 0.05);
        nan.values[1][7] = f32::NAN;
        let weights = [1.0, 0.5, 0.8, 0.9, 0.3, 1.0, 0.7, 0.6];
        let ups = |bad: &ParamSet| -> Vec<(u32, ParamSet)> {
            honest
                .iter()
                .cloned()
                .chain([bad.clone()])
                .enumerate()
                .map(|(i, p)| (i as u32, p))
                .collect()
        };
        let cfg = ValidationConfig::default();
        for bad in [&scaled, &nan] {
            let all = ups(bad);
            let uploads: Vec<Upload<'_>> = all
                .iter()
                .zip(weights)
                .map(|((id, p), w)| Upload {
                    agent_id: *id,
                    params: p,
                    weight: w,
                })
                .collect();
            for rule in [
                Rule::WeightedMean,
                Rule::FedAvg,
                Rule::Median,
                Rule::TrimmedMean { trim: 0.125 },
            ] {
                let honest_only = aggregate(&global, &uploads[..7], rule, &cfg);
                let got = aggregate(&global, &uploads, rule, &cfg);
                assert_eq!(got.outcome, Outcome::Merged);
                assert_eq!(got.rejected.len(), 1, "{rule:?}");
                assert_eq!(got.rejected[0].agent_id, 7);
                let expected_reason = if bad.flat().any(f32::is_nan) {
                    matches!(got.rejected[0].reason, RejectReason::NonFinite { .. })
                } else {
                    matches!(got.rejected[0].reason, RejectReason::UpdateTooLarge { .. })
                };
                assert!(expected_reason, "{:?}", got.rejected[0]);
                assert!(rel_l2(&got.params, &honest_only.params) < 0.01);
                let s: f64 = got.accepted.iter().map(|&(_, w)| w).sum();
                assert!((s - 1.0).abs() < 1e-12);
            }
        }
        // Trimmed mean alone (norm bound off) also absorbs the scaled upload.
        let off = ValidationConfig {
            max_update_ratio: f64::INFINITY,
            ..cfg
        };
        let all = ups(&scaled);
        let uploads: Vec<Upload<'_>> = all
            .iter()
            .map(|(id, p)| Upload {
                agent_id: *id,
                params: p,
                weight: 1.0,
            })
            .collect();
        let honest_only = aggregate(&global, &uploads[..7], Rule::FedAvg, &off);
        let trimmed = aggregate(&global, &uploads, Rule::TrimmedMean { trim: 0.125 }, &off);
        assert!(trimmed.rejected.is_empty());
        assert!(rel_l2(&trimmed.params, &honest_only.params) < 0.01);
        // While the plain mean without the bound is ruined, which is why the bound exists.
        let ruined = aggregate(&global, &uploads, Rule::FedAvg, &off);
        assert!(rel_l2(&ruined.params, &honest_only.params) > 10.0);
    }

    #[test]
    fn keeps_previous_when_nothing_valid() {
        let global = base(3);
        let other = ParamSet::zeros(Architecture {
            tensors: vec![TensorSpec::new("x.weight", &[2, 2])],
        });
        let cfg = ValidationConfig::default();
        let up = |p, w| Upload {
            agent_id: 1,
            params: p,
            weight: w,
        };
        let r = aggregate(&global, &[up(&other, 1.0)], Rule::WeightedMean, &cfg);
        assert_eq!(r.outcome, Outcome::KeptPrevious(KeepReason::NoValidUpload));
        assert!(matches!(
            r.rejected[0].reason,
            RejectReason::Architecture(_)
        ));
        assert_eq!(r.params, global);
        let r = aggregate(&global, &[], Rule::Median, &cfg);
        assert_eq!(r.outcome, Outcome::KeptPrevious(KeepReason::NoValidUpload));
        let g2 = noisy(&global, &mut ChaCha8Rng::seed_from_u64(4), 0.01);
        let r = aggregate(
            &global,
            &[up(&g2, 0.0), up(&g2, 0.0)],
            Rule::WeightedMean,
            &cfg,
        );
        assert_eq!(r.outcome, Outcome::KeptPrevious(KeepReason::ZeroWeightSum));
        assert_eq!(r.params, global);
        let r = aggregate(
            &global,
            &[up(&g2, -1.0), up(&g2, f64::NAN)],
            Rule::WeightedMean,
            &cfg,
        );
        assert!(
            r.rejected
                .iter()
                .all(|x| matches!(x.reason, RejectReason::InvalidWeight { .. }))
        );
        // FedAvg ignores weights.
        let r = aggregate(&global, &[up(&g2, 0.0)], Rule::FedAvg, &cfg);
        assert_eq!(r.outcome, Outcome::Merged);
        assert_eq!(r.params, g2);
    }

    #[test]
    fn zero_global_uses_median_upload_norm() {
        let zero = ParamSet::zeros(arch());
        let b = base(5);
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let honest: Vec<ParamSet> = (0..3).map(|_| noisy(&b, &mut rng, 0.05)).collect();
        let mut huge = b.clone();
        huge.values.iter_mut().flatten().for_each(|v| *v *= 1000.0);
        let uploads: Vec<Upload<'_>> = honest
            .iter()
            .chain([&huge])
            .enumerate()
            .map(|(i, p)| Upload {
                agent_id: i as u32,
                params: p,
                weight: 1.0,
            })
            .collect();
        let r = aggregate(
            &zero,
            &uploads,
            Rule::WeightedMean,
            &ValidationConfig::default(),
        );
        assert_eq!(r.outcome, Outcome::Merged);
        assert_eq!(r.rejected.len(), 1);
        assert_eq!(r.rejected[0].agent_id, 3);
    }

    #[test]
    fn median_and_trimmed_small_cases() {
        let a = Architecture {
            tensors: vec![TensorSpec::new("v", &[2])],
        };
        let ps: Vec<ParamSet> = [[1.0f32, -4.0], [2.0, 0.0], [30.0, 1.0], [4.0, 2.0]]
            .iter()
            .map(|v| ParamSet::new(a.clone(), vec![v.to_vec()]).unwrap())
            .collect();
        let m: Vec<(&ParamSet, f64)> = ps.iter().map(|p| (p, 1.0)).collect();
        assert_eq!(combine(&m, Rule::Median).unwrap().values[0], [3.0, 0.5]);
        assert_eq!(
            combine(&m, Rule::TrimmedMean { trim: 0.25 })
                .unwrap()
                .values[0],
            [3.0, 0.5]
        );
        assert_eq!(
            combine(&m[..3], Rule::Median).unwrap().values[0],
            [2.0, 0.0]
        );
        assert_eq!(
            combine(&m, Rule::TrimmedMean { trim: 0.0 }).unwrap().values[0],
            [9.25, -0.25]
        );
        assert_eq!(combine(&[], Rule::Median), Err(CombineError::Empty));
    }
}
