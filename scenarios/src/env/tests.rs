use std::sync::Arc;

use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use xface_protocol::picture::grid::Action;

use super::features::Features;
use super::vec::Buffers;
use super::*;
use crate::episode;
use crate::policy::{self, Greedy, Policy};
use crate::truth::WorldFile;
use xface_protocol::seed;

const SMALL: &str = "name = \"s\"\nwidth = 12\nheight = 10\nhours = 2.0\nsurvivors = 6\n\
    detection_prob = 0.8\nfalse_alarm_prob = 0.02\nscan_requirement = 2\nscan_range = 1\n\
    scan_s = 40.0\nobstacle_ratio = 0.2\n[agents]\nresponder = 2\ndrone = 1\n";

fn file(src: &str) -> Arc<WorldFile> {
    Arc::new(WorldFile::parse(src, "s.toml").unwrap())
}

fn eval_c() -> Arc<WorldFile> {
    Arc::new(WorldFile::parse(include_str!("../../eval/C.toml"), "C.toml").unwrap())
}

fn obs_of(env: &SearchEnv) -> Vec<f32> {
    let len = env.config().obs_len();
    let mut out = vec![0.0; len * env.n_agents()];
    for (i, o) in out.chunks_exact_mut(len).enumerate() {
        env.write_observation(i, o);
    }
    out
}

fn masks_of(env: &SearchEnv) -> Vec<i8> {
    let mut out = vec![0; Action::COUNT * env.n_agents()];
    for (i, m) in out.chunks_exact_mut(Action::COUNT).enumerate() {
        env.write_mask(i, m);
    }
    out
}

/// Random actions drawn within each agent's mask.
fn masked_random(env: &SearchEnv, rng: &mut ChaCha8Rng) -> Vec<u8> {
    masks_of(env)
        .chunks_exact(Action::COUNT)
        .map(|m| {
            let valid: Vec<u8> = (0..5u8).filter(|&k| m[usize::from(k)] == 1).collect();
            valid[rng.random_range(0..valid.len())]
        })
        .collect()
}

/// Plays `steps` ticks of masked random actions; returns every observation and reward.
fn trajectory(seed: u64, steps: usize) -> (Vec<f32>, Vec<f32>) {
    let mut env = SearchEnv::new(file(SMALL), "s", EnvConfig::default(), seed).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut obs, mut rewards) = (obs_of(&env), Vec::new());
    let mut r = vec![0.0; env.n_agents()];
    for _ in 0..steps {
        let a = masked_random(&env, &mut rng);
        let end = env.step(&a, &mut r).unwrap();
        obs.extend(obs_of(&env));
        rewards.extend_from_slice(&r);
        if end.done() {
            env.reset(None).unwrap();
        }
    }
    (obs, rewards)
}

#[test]
fn observations_have_the_documented_shape_and_range() {
    let env = SearchEnv::new(file(SMALL), "s", EnvConfig::default(), 3).unwrap();
    let len = env.config().obs_len();
    assert_eq!(len, 5 * 5 * CHANNELS + 4 * 4 + SCALARS);
    let obs = obs_of(&env);
    assert!(obs.iter().all(|v| (0.0..=1.0).contains(v)), "{obs:?}");
    // Every agent starts at the base (0, 0): the view's north-west is off the map, blocked.
    assert_eq!(obs[0], 1.0);
    // Battery full, all the mission's time left, not scanning.
    let s = &obs[len - SCALARS..len];
    assert_eq!(&s[..3], &[1.0, 1.0, 0.0]);
    assert_eq!(env.agent_names(), ["responder_0", "responder_1", "drone_2"]);
    // At the base corner, north and west lead off the map.
    let m = masks_of(&env);
    assert_eq!((m[0], m[3], m[4]), (0, 0, 1));
}

#[test]
fn the_same_seed_gives_the_same_trajectory() {
    let a = trajectory(11, 400);
    assert_eq!(a, trajectory(11, 400));
    assert_ne!(a.0, trajectory(12, 400).0);
}

#[test]
fn updated_views_match_views_rebuilt_from_the_picture() {
    let mut env = SearchEnv::new(file(SMALL), "s", EnvConfig::default(), 5).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut r = vec![0.0; env.n_agents()];
    for _ in 0..300 {
        let a = masked_random(&env, &mut rng);
        if env.step(&a, &mut r).unwrap().done() {
            break;
        }
    }
    assert!(env.team().picture.scans.iter().any(|&s| s > 0));
    let mut fresh = Features::new(5, 4);
    fresh.rebuild(
        &env.team().picture,
        env.scenario().prior(),
        env.agents().iter().map(|a| a.pos),
    );
    fresh.refresh_coarse();
    let views = env.features.views_len();
    let mut want = vec![0.0; views];
    let mut got = vec![0.0; env.config().obs_len()];
    for i in 0..env.n_agents() {
        fresh.write_views(env.agents()[i].pos, &mut want);
        env.write_observation(i, &mut got);
        for (k, (g, w)) in got[..views].iter().zip(&want).enumerate() {
            assert!((g - w).abs() < 1e-5, "agent {i} value {k}: {g} vs {w}");
        }
    }
}

/// Greedy played through the environment is the same mission `xface-eval` plays: same world,
/// same finds at the same ticks.
#[test]
fn a_baseline_through_the_env_plays_the_evaluated_mission() {
    let file = eval_c();
    for seed in [1u64, 7] {
        let mut env = SearchEnv::new(file.clone(), "C", EnvConfig::default(), seed).unwrap();
        let mut greedy = Greedy::anywhere();
        greedy.start(&env.mission_start());
        let n = env.n_agents();
        let mut planned = vec![Action::Scan; n];
        let mut r = vec![0.0; n];
        loop {
            greedy.decide(&env.observation(), &mut planned);
            let a: Vec<u8> = planned.iter().map(|a| a.index() as u8).collect();
            let end = env.step(&a, &mut r).unwrap();
            greedy.absorb(env.events());
            if end.done() {
                break;
            }
        }
        let (scenario, truth) = file.resolve_seeded(seed);
        let want =
            episode::run_with_truth(&scenario, truth, seed, &mut Greedy::anywhere()).unwrap();
        let got = env.metrics();
        assert_eq!(got.survivors_found, want.survivors_found, "seed {seed}");
        assert_eq!(got.audc_2h, want.audc_2h, "seed {seed}");
        assert_eq!(got.ttfd_h, want.ttfd_h, "seed {seed}");
    }
}

#[test]
fn finds_and_scans_are_rewarded_and_bumps_cost() {
    let mut env = SearchEnv::new(file(SMALL), "s", EnvConfig::default(), 2).unwrap();
    let n = env.n_agents();
    let mut r = vec![0.0; n];
    // North from the base corner leaves every agent in place.
    env.step(&vec![0; n], &mut r).unwrap();
    let w = RewardWeights::default();
    assert_eq!(r, vec![-w.time - w.bump; n]);
    // Over a mission of random play some scan pays more than its tick.
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut best = f32::MIN;
    for _ in 0..200 {
        let a = masked_random(&env, &mut rng);
        env.step(&a, &mut r).unwrap();
        best = best.max(r.iter().copied().fold(f32::MIN, f32::max));
    }
    assert!(best > 0.0, "{best}");
}

#[test]
fn bad_actions_are_refused_and_change_nothing() {
    let mut env = SearchEnv::new(file(SMALL), "s", EnvConfig::default(), 2).unwrap();
    let before = obs_of(&env);
    let mut r = vec![0.0; 3];
    assert!(matches!(
        env.step(&[4, 5, 4], &mut r),
        Err(EnvError::Action { agent: 1, value: 5 })
    ));
    assert!(matches!(
        env.step(&[4, 4], &mut r[..2]),
        Err(EnvError::ActionCount { .. })
    ));
    assert_eq!(env.cycles(), 0);
    assert_eq!(obs_of(&env), before);
    let bad = EnvConfig {
        window: 4,
        ..EnvConfig::default()
    };
    assert!(SearchEnv::new(file(SMALL), "s", bad, 0).is_err());
    let ranged = SMALL.replace("responder = 2", "responder = [1, 3]");
    let err = SearchEnv::new(file(&ranged), "r", EnvConfig::default(), 0).unwrap_err();
    assert!(err.to_string().contains("fixed agent counts"), "{err}");
}

#[test]
fn max_cycles_truncates_and_the_vector_resets_on_the_next_step() {
    let config = EnvConfig {
        max_cycles: Some(3),
        ..EnvConfig::default()
    };
    let (n_envs, seed) = (2, 9);
    let mut v = VecEnv::new(file(SMALL), "s", config, n_envs, seed).unwrap();
    let rows = n_envs * v.n_agents();
    let mut obs = vec![0.0; rows * v.obs_len()];
    let mut masks = vec![0; rows * Action::COUNT];
    let (mut rew, mut term, mut trunc) = (vec![0.0; rows], vec![false; rows], vec![false; rows]);
    macro_rules! bufs {
        () => {
            Buffers {
                observations: &mut obs,
                action_masks: &mut masks,
                rewards: &mut rew,
                terminals: &mut term,
                truncations: &mut trunc,
            }
        };
    }
    v.reset(Some(seed), bufs!()).unwrap();
    let scan = vec![4u8; rows];
    for _ in 0..2 {
        v.step(&scan, bufs!()).unwrap();
        assert!(!trunc.iter().any(|&t| t));
    }
    v.step(&scan, bufs!()).unwrap();
    assert!(trunc.iter().all(|&t| t) && !term.iter().any(|&t| t));
    v.step(&scan, bufs!()).unwrap();
    assert!(!trunc.iter().any(|&t| t) && rew.iter().all(|&r| r == 0.0));
    // The reset mission is env 0's next one.
    let mut single = SearchEnv::new(file(SMALL), "s", config, seed::derive(seed, 0)).unwrap();
    single.reset(None).unwrap();
    assert_eq!(&obs[..v.n_agents() * v.obs_len()], &obs_of(&single)[..]);
    assert_eq!(v.envs()[0].cycles(), 0);
    let mut bad = scan.clone();
    bad[1] = 7;
    assert!(v.step(&bad, bufs!()).is_err());
    assert_eq!(v.envs()[0].cycles(), 0);
}

#[test]
fn the_solo_learner_decides_once_per_free_moment() {
    let companions = policy::baseline("greedy").unwrap();
    let mut solo = SoloEnv::new(file(SMALL), "s", EnvConfig::default(), 4, companions).unwrap();
    let scan_ticks = solo.env().scenario().scan_ticks();
    let (_, end) = solo.step(4).unwrap();
    assert!(!end.done());
    // A scan keeps the learner busy: one decision spans its ticks.
    assert_eq!(solo.env().cycles(), scan_ticks);
    assert!(solo.env().agents()[0].needs_action());
    let mut steps = 0;
    loop {
        steps += 1;
        if solo.step(1).unwrap().1.done() {
            break;
        }
    }
    assert!(steps > 1);
    solo.reset(Some(4)).unwrap();
    assert_eq!(solo.env().cycles(), 0);
}

#[test]
fn renders_have_the_map_size() {
    let env = SearchEnv::new(file(SMALL), "s", EnvConfig::default(), 1).unwrap();
    let (h, w, rgb) = env.render_rgb();
    assert_eq!((h, w, rgb.len()), (10 * CELL_PX, 12 * CELL_PX, h * w * 3));
    let text = env.render_ansi();
    assert_eq!(text.lines().count(), 11);
    assert!(
        text.starts_with('2'),
        "the last agent drawn at the base: {text}"
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    /// Any actions, any seed: observations stay in [0, 1] and masks allow only real moves.
    #[test]
    fn any_play_keeps_observations_in_range(seed in 0u64..1000, actions in prop::collection::vec(0u8..5, 3 * 60)) {
        let mut env = SearchEnv::new(file(SMALL), "s", EnvConfig::default(), seed).unwrap();
        let mut r = vec![0.0; 3];
        for a in actions.chunks_exact(3) {
            env.step(a, &mut r).unwrap();
            prop_assert!(obs_of(&env).iter().all(|v| (0.0..=1.0).contains(v)));
            for (i, m) in masks_of(&env).chunks_exact(5).enumerate() {
                let me = env.agents()[i];
                for (k, d) in xface_protocol::picture::grid::Direction::ALL.iter().enumerate() {
                    let ok = env.map().dims.step(me.pos, *d).is_some_and(|c| me.flying() || env.map().is_free(c));
                    prop_assert!(m[k] == 0 || (ok && me.needs_action()));
                }
            }
        }
    }
}
