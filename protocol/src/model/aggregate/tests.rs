//! Tests of the `aggregate` module.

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
    let fx: Value = serde_json::from_str(include_str!("../../../fixtures/eq3.json")).unwrap();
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
