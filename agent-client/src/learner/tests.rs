//! Learner tests: finite differences, the PyTorch fixture, ParamSet round trips, CartPole
//! dynamics against gymnasium.

use std::collections::HashMap;

use nalgebra::DMatrix;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use xface_protocol::model::params::{DuelingSpec, ParamSet};

use super::cartpole::CartPole;
use super::dqn::{net_to_params, params_into};
use super::*;

fn small_spec(value_hidden: Vec<u32>, advantage_hidden: Vec<u32>) -> DuelingSpec {
    DuelingSpec {
        input: 7,
        trunk: vec![16, 8],
        value_hidden,
        advantage_hidden,
        actions: 5,
    }
}

struct Batch {
    s: Vec<f32>,
    a: Vec<u8>,
    r: Vec<f32>,
    s2: Vec<f32>,
    d: Vec<bool>,
}

fn batch(input: usize, n: usize, seed: u64) -> Batch {
    use rand::RngExt;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut v = |k: usize| {
        (0..k)
            .map(|_| rng.random_range(-1.5f32..1.5))
            .collect::<Vec<_>>()
    };
    Batch {
        s: v(input * n),
        s2: v(input * n),
        a: (0..n).map(|i| (i * 3 % 5) as u8).collect(),
        // Magnitudes above and below the Huber threshold, away from |td| = 1 kinks.
        r: [0.0, 1.6, -2.3, 3.1, 0.3, -0.4]
            .iter()
            .copied()
            .cycle()
            .take(n)
            .collect(),
        d: (0..n).map(|i| i % 3 == 1).collect(),
    }
}

/// The double-DQN Huber loss computed from forward passes only, in f64 from f32 Q-values.
fn loss_of(online: &DuelingNet, target: &DuelingNet, b: &Batch, gamma: f64) -> f64 {
    let input = online.spec().input as usize;
    let n = b.a.len();
    let s = DMatrix::from_column_slice(input, n, &b.s);
    let s2 = DMatrix::from_column_slice(input, n, &b.s2);
    let q = online.forward_batch(&s).unwrap();
    let qn = online.forward_batch(&s2).unwrap();
    let qt = target.forward_batch(&s2).unwrap();
    let mut loss = 0.0;
    for i in 0..n {
        let col = qn.column(i);
        let a_star = (0..col.len()).fold(0, |m, k| if col[k] > col[m] { k } else { m });
        let done = if b.d[i] { 1.0 } else { 0.0 };
        let y = f64::from(b.r[i]) + gamma * (1.0 - done) * f64::from(qt[(a_star, i)]);
        let td = f64::from(q[(usize::from(b.a[i]), i)]) - y;
        loss += if td.abs() <= 1.0 {
            0.5 * td * td
        } else {
            td.abs() - 0.5
        };
    }
    loss / n as f64
}

#[test]
fn gradient_matches_finite_differences() {
    for (vh, ah) in [(vec![], vec![]), (vec![4], vec![6, 3])] {
        let spec = small_spec(vh, ah);
        let mut cfg = DqnConfig::new(spec.clone());
        cfg.batch_size = 6;
        cfg.max_grad_norm = None;
        cfg.seed = 3;
        let mut dqn = Dqn::new(cfg).unwrap();
        // A target different from the online net, so selection and evaluation differ.
        let mut rng = ChaCha8Rng::seed_from_u64(77);
        let other = DuelingNet::new(&spec, &mut rng).unwrap();
        dqn.import_target_params(&net_to_params(&other)).unwrap();
        let online = dqn.online().clone();
        let target = dqn.target().clone();
        let b = batch(7, 6, 5);
        let stats = dqn.update_with(&b.s, &b.a, &b.r, &b.s2, &b.d).unwrap();
        let analytic = dqn.last_grads().to_vec();
        let l0 = loss_of(&online, &target, &b, 0.95);
        assert!(
            (f64::from(stats.loss) - l0).abs() < 1e-5,
            "{} vs {l0}",
            stats.loss
        );

        let eps = 1e-3f32;
        let mut probe = online.clone();
        let base = online.params().to_vec();
        let mut worst = 0.0f64;
        for (k, &g) in analytic.iter().enumerate() {
            let mut p = base.clone();
            p[k] = base[k] + eps;
            probe.params.copy_from_slice(&p);
            let lp = loss_of(&probe, &target, &b, 0.95);
            p[k] = base[k] - eps;
            probe.params.copy_from_slice(&p);
            let lm = loss_of(&probe, &target, &b, 0.95);
            let fd = (lp - lm) / (2.0 * f64::from(eps));
            let err = (fd - f64::from(g)).abs();
            worst = worst.max(err);
            assert!(
                err <= 2e-3 + 2e-2 * fd.abs(),
                "param {k}: analytic {g}, finite difference {fd}"
            );
        }
        assert!(
            analytic.iter().any(|g| g.abs() > 1e-2),
            "gradient is trivially small"
        );
        eprintln!("FD check ok, worst abs error {worst:.2e}");
    }
}

#[derive(Deserialize)]
struct FixtureBatch {
    states: Vec<f32>,
    actions: Vec<u8>,
    rewards: Vec<f32>,
    next_states: Vec<f32>,
    dones: Vec<bool>,
}

#[derive(Deserialize)]
struct FixtureStep {
    q: Vec<f64>,
    q_next_online: Vec<f64>,
    q_next_target: Vec<f64>,
    a_star: Vec<usize>,
    targets: Vec<f64>,
    loss: f64,
    td_abs_mean: f64,
    grads: HashMap<String, Vec<f64>>,
    grad_norm: f64,
    params_after: HashMap<String, Vec<f64>>,
}

#[derive(Deserialize)]
struct Fixture {
    spec: DuelingSpec,
    gamma: f32,
    lr: f32,
    huber_delta: f32,
    max_grad_norm: f32,
    online: HashMap<String, Vec<f32>>,
    target: HashMap<String, Vec<f32>>,
    batch: FixtureBatch,
    step1: FixtureStep,
    step2: FixtureStep,
}

fn to_paramset(spec: &DuelingSpec, m: &HashMap<String, Vec<f32>>) -> ParamSet {
    let arch = spec.architecture();
    let values = arch.tensors.iter().map(|t| m[&t.name].clone()).collect();
    ParamSet::new(arch, values).unwrap()
}

/// `|a - b| <= rel * max(|b|, scale)`: relative, floored by the tensor's own magnitude so
/// entries that cancel to ~0 are not held to an impossible f32 relative error.
fn close(what: &str, got: &[f32], want: &[f64], rel: f64) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs())) * 1e-2;
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        let tol = rel * w.abs().max(scale).max(1e-12);
        assert!(
            (f64::from(g) - w).abs() <= tol,
            "{what}[{i}]: rust {g}, torch {w}"
        );
    }
}

#[test]
fn update_matches_pytorch_fixture() {
    let fx: Fixture =
        serde_json::from_str(include_str!("../../fixtures/dueling_grad.json")).unwrap();
    let b = &fx.batch;
    let n = b.actions.len();
    let mut cfg = DqnConfig::new(fx.spec.clone());
    cfg.batch_size = n;
    cfg.gamma = fx.gamma;
    cfg.lr = fx.lr;
    cfg.huber_delta = fx.huber_delta;
    cfg.max_grad_norm = Some(fx.max_grad_norm);
    cfg.target_update = TargetUpdate::Hard { every: 1_000_000 };
    let mut dqn = Dqn::new(cfg).unwrap();
    dqn.import_params(&to_paramset(&fx.spec, &fx.online))
        .unwrap();
    dqn.import_target_params(&to_paramset(&fx.spec, &fx.target))
        .unwrap();
    let input = fx.spec.input as usize;

    for step in [&fx.step1, &fx.step2] {
        // Forward quantities, from the public batch forward (rows = samples in torch).
        let sm = DMatrix::from_column_slice(input, n, &b.states);
        let s2m = DMatrix::from_column_slice(input, n, &b.next_states);
        let q = dqn.online().forward_batch(&sm).unwrap();
        let qn = dqn.online().forward_batch(&s2m).unwrap();
        let qt = dqn.target().forward_batch(&s2m).unwrap();
        // Column-major [actions, batch] is torch's row-major [batch, actions].
        close("q", q.as_slice(), &step.q, 1e-4);
        close("q_next_online", qn.as_slice(), &step.q_next_online, 1e-4);
        close("q_next_target", qt.as_slice(), &step.q_next_target, 1e-4);
        for i in 0..n {
            let col = qn.column(i);
            let a = (0..col.len()).fold(0, |m, k| if col[k] > col[m] { k } else { m });
            assert_eq!(a, step.a_star[i], "a_star[{i}]");
            let done = if b.dones[i] { 0.0 } else { 1.0 };
            let y = b.rewards[i] + fx.gamma * done * qt[(a, i)];
            close("target", &[y], &[step.targets[i]], 1e-4);
        }

        let before = dqn.clone();
        let stats = dqn
            .update_with(&b.states, &b.actions, &b.rewards, &b.next_states, &b.dones)
            .unwrap();
        close("loss", &[stats.loss], &[step.loss], 1e-4);
        close(
            "td_abs_mean",
            &[stats.td_abs_mean],
            &[step.td_abs_mean],
            1e-4,
        );
        close("grad_norm", &[stats.grad_norm], &[step.grad_norm], 1e-4);
        // last_grads is post-clip; undo the clip factor to compare with torch's raw grads.
        let coef = (fx.max_grad_norm / (stats.grad_norm + 1e-6)).min(1.0);
        assert!(coef < 1.0, "the fixture should exercise clipping");
        let raw: Vec<f32> = dqn.last_grads().iter().map(|g| g / coef).collect();
        let mut off = 0;
        for t in &before.online().architecture().tensors {
            let len = t.len();
            close(&t.name, &raw[off..off + len], &step.grads[&t.name], 1e-4);
            off += len;
        }
        let after = dqn.export_params();
        for (t, v) in after.arch.tensors.iter().zip(&after.values) {
            // Adam moves each weight by ~lr; compare the step itself at 1e-3 of lr.
            let want = &step.params_after[&t.name];
            for (i, (&g, &w)) in v.iter().zip(want).enumerate() {
                assert!(
                    (f64::from(g) - w).abs() <= 1e-3 * f64::from(fx.lr) + 1e-6 * w.abs(),
                    "{}[{i}] after Adam: rust {g}, torch {w}",
                    t.name
                );
            }
        }
    }
}

#[test]
fn single_state_forward_matches_batch_and_exposes_layers() {
    let spec = small_spec(vec![4], vec![6]);
    let mut net = DuelingNet::new(&spec, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
    let b = batch(7, 3, 2);
    let q = net
        .forward_batch(&DMatrix::from_column_slice(7, 3, &b.s))
        .unwrap();
    for i in 0..3 {
        let q1 = net.forward_one(&b.s[i * 7..(i + 1) * 7]).unwrap().to_vec();
        for (k, v) in q1.iter().enumerate() {
            assert!((v - q[(k, i)]).abs() < 1e-5);
        }
        // Eq. 1's centring: Q - V has zero mean over actions.
        let v = net
            .layer_outputs()
            .find(|(n, _)| *n == "value.out")
            .unwrap()
            .1[0];
        let mean: f32 = q1.iter().map(|q| q - v).sum::<f32>() / 5.0;
        assert!(mean.abs() < 1e-5);
    }
    let names: Vec<(&str, usize)> = net.layer_outputs().map(|(n, o)| (n, o.len())).collect();
    assert_eq!(
        names,
        [
            ("trunk.0", 16),
            ("trunk.1", 8),
            ("value.0", 4),
            ("value.out", 1),
            ("advantage.0", 6),
            ("advantage.out", 5)
        ]
    );
    assert!(net.forward_one(&[0.0; 3]).is_err());
}

#[test]
fn paramset_round_trip_and_refusals() {
    let spec = DuelingSpec {
        input: 605,
        trunk: vec![128, 64],
        value_hidden: vec![],
        advantage_hidden: vec![],
        actions: 5,
    };
    let mut a = Dqn::new(DqnConfig::new(spec.clone())).unwrap();
    let mut cfg = DqnConfig::new(spec.clone());
    cfg.seed = 9;
    cfg.replay_capacity = 10;
    let mut b = Dqn::new(cfg).unwrap();
    let p = a.export_params();
    assert_eq!(p.arch, spec.architecture());
    assert_eq!(p.param_count(), 86_214);
    // Row-major [out, in]: weight (o, i) of trunk.0 is what the net multiplies by x_i.
    let mut x = vec![0.0; 605];
    x[3] = 1.0;
    a.q_values(&x).unwrap();
    let h0 = a.online().layer_outputs().next().unwrap().1[7];
    let expect = (p.values[0][7 * 605 + 3] + p.values[1][7]).max(0.0);
    assert!((h0 - expect).abs() < 1e-6);

    b.import_params(&p).unwrap();
    assert_eq!(b.export_params(), p);
    assert_eq!(net_to_params(b.target()), p, "import re-syncs the target");
    assert_eq!(b.q_values(&x).unwrap(), a.q_values(&x).unwrap());

    let other = DuelingSpec {
        trunk: vec![64, 64],
        ..spec.clone()
    };
    let wrong = ParamSet::zeros(other.architecture());
    assert!(matches!(
        b.import_params(&wrong),
        Err(LearnerError::Layout(_))
    ));
    let mut nan = p.clone();
    nan.values[2][0] = f32::NAN;
    assert!(matches!(
        b.import_params(&nan),
        Err(LearnerError::NonFinite { .. })
    ));
    let mut net = b.online().clone();
    let mut short = p.clone();
    short.values[1].pop();
    assert!(params_into(&mut net, &short).is_err());
    assert!(matches!(
        Dqn::new(DqnConfig::new(DuelingSpec {
            trunk: vec![],
            ..spec
        })),
        Err(LearnerError::InvalidSpec(_))
    ));
}

#[test]
fn learner_is_seeded_and_updates_after_learning_starts() {
    let spec = small_spec(vec![], vec![]);
    let run = || {
        let mut cfg = DqnConfig::new(spec.clone());
        cfg.batch_size = 8;
        cfg.learning_starts = 20;
        cfg.replay_capacity = 64;
        cfg.target_update = TargetUpdate::Polyak { tau: 0.1 };
        let mut dqn = Dqn::new(cfg).unwrap();
        let b = batch(7, 40, 4);
        let mut stats = Vec::new();
        for i in 0..40 {
            let s = &b.s[i * 7..(i + 1) * 7];
            let a = dqn.act(s).unwrap();
            dqn.push(s, a, b.r[i], &b.s2[i * 7..(i + 1) * 7], b.d[i])
                .unwrap();
            stats.push(dqn.update());
        }
        assert!(dqn.push(&b.s[..7], 5, 0.0, &b.s[..7], false).is_err());
        (stats, dqn.export_params())
    };
    let (s1, p1) = run();
    let (s2, p2) = run();
    assert_eq!(s1, s2);
    assert_eq!(p1, p2);
    assert!(s1[..19].iter().all(Option::is_none));
    assert!(s1[19..].iter().all(|s| s.is_some_and(|s| s.applied)));
}

/// A 2-input, 3-action learner that trains from 16 transitions on, fast (lr 1e-2).
fn toy_config() -> DqnConfig {
    let mut cfg = DqnConfig::new(DuelingSpec {
        input: 2,
        trunk: vec![16],
        value_hidden: vec![],
        advantage_hidden: vec![],
        actions: 3,
    });
    cfg.batch_size = 16;
    cfg.learning_starts = 16;
    cfg.lr = 1e-2;
    cfg
}

#[test]
fn learns_a_tiny_bandit() {
    // One state, reward = action index, terminal: Q(s, a) must approach a.
    let mut dqn = Dqn::new(toy_config()).unwrap();
    let s = [1.0, -1.0];
    for i in 0..300 {
        let a = i % 3;
        dqn.push(&s, a, a as f32, &s, true).unwrap();
        dqn.update();
    }
    let q = dqn.q_values(&s).unwrap();
    for (a, v) in q.iter().enumerate() {
        assert!((v - a as f32).abs() < 0.05, "{q:?}");
    }
    assert_eq!(dqn.greedy_action(&s).unwrap(), 2);
}

#[test]
fn imitation_margin_overrides_a_reward_it_cannot_see() {
    // Two states, rewards that favour action 2 everywhere, and a demonstrator that picks
    // action 0 in state A. With the margin term on, Q(A, 0) must beat every other action
    // by about the margin, while state B (no demonstration) keeps following the reward.
    let mut cfg = toy_config();
    cfg.imitation = crate::learner::dqn::Imitation {
        margin: 0.8,
        weight: 5.0,
    };
    let mut dqn = Dqn::new(cfg).unwrap();
    let (sa, sb) = ([1.0, 0.0], [0.0, 1.0]);
    for i in 0..600 {
        let a = i % 3;
        let r = if a == 2 { 0.3 } else { 0.0 };
        dqn.push_demo(&sa, a, r, &sa, true, 0).unwrap();
        dqn.push(&sb, a, r, &sb, true).unwrap();
        dqn.update();
    }
    assert_eq!(dqn.greedy_action(&sa).unwrap(), 0);
    assert_eq!(dqn.greedy_action(&sb).unwrap(), 2);
    let q = dqn.q_values(&sa).unwrap().to_vec();
    assert!(q[0] > q[1] + 0.5 && q[0] > q[2] + 0.5, "{q:?}");
    assert!(dqn.push_demo(&sa, 0, 0.0, &sa, true, 7).is_err());
}

#[derive(Deserialize)]
struct CpStep {
    action: usize,
    state: [f64; 4],
    obs: [f32; 4],
    reward: f32,
    terminated: bool,
    truncated: bool,
}

#[derive(Deserialize)]
struct CpEpisode {
    initial_state: [f64; 4],
    steps: Vec<CpStep>,
}

#[derive(Deserialize)]
struct CpFixture {
    episodes: Vec<CpEpisode>,
}

#[test]
fn cartpole_matches_gymnasium() {
    let fx: CpFixture =
        serde_json::from_str(include_str!("../../fixtures/cartpole_traj.json")).unwrap();
    let mut env = CartPole::new(0);
    assert!(fx.episodes.iter().any(|e| e.steps.len() == 500));
    for ep in &fx.episodes {
        env.reset_to(ep.initial_state);
        for (t, st) in ep.steps.iter().enumerate() {
            let out = env.step(st.action);
            for k in 0..4 {
                assert!(
                    (env.state()[k] - st.state[k]).abs() < 1e-6,
                    "step {t} state {k}"
                );
                assert!((out.obs[k] - st.obs[k]).abs() < 1e-6, "step {t} obs {k}");
            }
            assert_eq!(out.reward, st.reward);
            assert_eq!(out.terminated, st.terminated, "step {t}");
            assert_eq!(out.truncated, st.truncated, "step {t}");
        }
    }
    // Seeded resets are reproducible and inside U(-0.05, 0.05).
    let (mut a, mut b) = (CartPole::new(5), CartPole::new(5));
    let o = a.reset();
    assert_eq!(o, b.reset());
    assert!(o.iter().all(|v| v.abs() <= 0.05));
}
