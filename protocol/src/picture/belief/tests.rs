//! The belief's tests: the closed form against the sequential rule, EM, the prior's fit
//! and weighing, and the heat as a probability whatever the scans.

use proptest::prelude::*;

use super::config::{BeliefConfig, SensorEstimate};
use super::odds::{log_mixture, logistic};
use super::survivor_prior::{
    FEATURE_NAMES, FEATURES, NEAR_CONFIRMED, PriorData, PriorModel, accumulate_prior_step,
    accumulate_prior_step_masked,
};
use super::team::{Belief, CellCounts};
use super::told::{SensorLogs, beta_occam, ln_gamma};
use crate::picture::grid::Cell;
use crate::picture::map::Map;
use crate::picture::shared::{Picture, ScanEffect};
use crate::scenario::{AgentKind, Scenario, ScenarioFile};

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

#[test]
fn ln_gamma_matches_an_independent_reference() {
    // Python 3.11's math.lgamma.
    let reference = [
        (0.1, 2.252_712_651_734_205_5),
        (0.5, 0.572_364_942_924_700_4),
        (1.0, 0.0),
        (1.5, -0.120_782_237_635_245_43),
        (2.5, 0.284_682_870_472_919_6),
        (10.0, 12.801_827_480_081_467),
        (100.5, 361.435_540_467_777_6),
        (2000.25, 13_200.823_626_792_197),
    ];
    for (x, want) in reference {
        let got = ln_gamma(x);
        assert!(
            (got - want).abs() <= 1e-12 * want.abs().max(1.0),
            "{x}: {got} vs {want}"
        );
    }
}

#[test]
fn the_occam_term_is_the_exact_marginal_gap_and_grows_slowly() {
    // No data, no cost; a Beta(1, 1) rate after 0 of n: plug-in (n ln(n/(n+1))...) against
    // the marginal 1/(n+1), exactly.
    assert_eq!(beta_occam(2.0, 198.0, 0.0, 0.0), 0.0);
    let n = 99.0;
    let theta: f64 = 1.0 / (n + 2.0);
    let exact = n * (1.0 - theta).ln() - (1.0 / (n + 1.0)).ln();
    assert!((beta_occam(1.0, 1.0, 0.0, n) - exact).abs() < 1e-9);
    let (small, large) = (
        beta_occam(2.0, 198.0, 10.0, 1e3),
        beta_occam(2.0, 198.0, 100.0, 1e4),
    );
    assert!(
        small > 0.0 && large > small && large < small + 2.0,
        "{small} {large}"
    );
}

/// A field whose file says no false alarms, and the belief after `looks` negative scans
/// spread over the first half of its free cells (a refit after them).
fn told_after(looks: usize, weigh_told: bool) -> (Map, Belief, Picture) {
    let mut s = scenario(0.0);
    s.scan_requirement = 1;
    let map = Map::generate(&s, 5).unwrap();
    let config = BeliefConfig {
        weigh_told,
        ..BeliefConfig::default()
    };
    let mut b = Belief::adaptive(&s, &map, &PriorModel::default(), config);
    let mut pic = b.picture(&map, s.confirm_rule());
    let free: Vec<Cell> = map.free_cells().collect();
    for j in 0..looks {
        b.apply(
            &mut pic,
            free[j % (free.len() / 2)],
            AgentKind::Responder,
            false,
        );
    }
    b.refit(&mut pic);
    (map, b, pic)
}

#[test]
fn where_the_file_is_borne_out_one_positive_is_proof_again() {
    let (map, mut b, mut pic) = told_after(3000, true);
    assert!(b.told_share() > 0.99, "told share {}", b.told_share());
    // A cell not scanned yet: its first positive confirms (scan_requirement 1). (A cell
    // that many scans found empty would not: its positive is likelier a false alarm than a
    // survivor missed again and again, and the told model would lose by it.)
    let unscanned = map.free_cells().count() - 1;
    let c = map.free_cells().nth(unscanned).unwrap();
    assert_eq!(
        b.apply(&mut pic, c, AgentKind::Responder, true),
        ScanEffect::Confirmed
    );
    // The learned sensor alone would not: fa stays floored at a small positive rate.
    let (map, mut alone, mut pic) = told_after(3000, false);
    let c = map.free_cells().nth(unscanned).unwrap();
    assert_eq!(alone.told_share(), 0.0);
    assert_ne!(
        alone.apply(&mut pic, c, AgentKind::Responder, true),
        ScanEffect::Confirmed
    );
}

#[test]
fn before_the_scans_bear_the_file_out_one_positive_is_not_proof() {
    let (map, mut b, mut pic) = told_after(0, true);
    assert!((b.told_share() - 0.5).abs() < 1e-9);
    let c = map.free_cells().nth(7).unwrap();
    assert_ne!(
        b.apply(&mut pic, c, AgentKind::Responder, true),
        ScanEffect::Confirmed
    );
}

#[test]
fn unexplained_positives_sink_the_told_model() {
    // Positives that rescans contradict: under a told fa = 0 each is a survivor missed again
    // and again, under the learned model a false alarm.
    let (map, mut b, mut pic) = told_after(3000, true);
    let free: Vec<Cell> = map.free_cells().collect();
    for &c in free.iter().skip(20).step_by(9).take(20) {
        b.apply(&mut pic, c, AgentKind::Drone, true);
        for _ in 0..4 {
            b.apply(&mut pic, c, AgentKind::Responder, false);
        }
    }
    b.refit(&mut pic);
    assert!(b.told_share() < 0.01, "told share {}", b.told_share());
    // And a new positive is judged by the learned sensor again.
    let c = free[5];
    assert_ne!(
        b.apply(&mut pic, c, AgentKind::Responder, true),
        ScanEffect::Confirmed
    );
}

/// The refit's passes take each sensor's logs and each cell's prior log odds once; the values
/// must be those of the per-cell arithmetic of the report path, bit for bit (a stored told
/// term is later subtracted from a fresh one), also for a file with no false alarms.
#[test]
fn the_refits_cached_logs_give_the_per_cell_arithmetic_bit_for_bit() {
    for fa in [0.0, 0.03] {
        let (_, map, mut b, mut pic) = setup(fa);
        let free: Vec<Cell> = map.free_cells().collect();
        let mut state = 0x2545_f491_4f6c_dd1d_u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for _ in 0..600 {
            let c = free[(next() % free.len() as u64) as usize];
            let kind = AgentKind::ALL[(next() % 3) as usize];
            b.apply(&mut pic, c, kind, next() % 9 == 0);
            b.maybe_refit(&mut pic);
        }
        let told = b.told_sensor();
        let told_logs = SensorLogs::of(&told.0, told.1);
        let learned = (b.estimate().pd, b.estimate().fa);
        let learned_logs = SensorLogs::of(&learned.0, learned.1);
        let (ratios, told_ratios) = (b.log_ratios(), b.told_ratios());
        let logits = b.scanned_prior_logits();
        assert_eq!(logits.len(), b.scanned.len());
        for (&i, &logit) in b.scanned.iter().zip(&logits) {
            let i = i as usize;
            for (logs, (pd, fa)) in [(&told_logs, told), (&learned_logs, learned)] {
                let (cached, fresh) = (b.cell_log_lik_logs(i, logs), b.cell_log_lik(i, &pd, fa));
                assert_eq!(cached.to_bits(), fresh.to_bits(), "cell {i}, fa {fa}");
            }
            let at = b.posterior_at_logit(i, logit, &told_ratios);
            assert_eq!(at.to_bits(), b.told_posterior(i).to_bits());
            let at = b.posterior_at_logit(i, logit, &ratios);
            assert_eq!(at.to_bits(), b.posterior(i, &ratios).to_bits());
        }
    }
}

/// The belief's prior step touches only the weights it adapts, with exactly the full step's
/// sums there.
#[test]
fn a_masked_prior_step_is_the_full_step_on_its_weights() {
    let (_, map, b, _) = setup(0.02);
    let labels: Vec<(f64, f64)> = (0..map.dims.cells())
        .map(|i| ((i % 7) as f64 / 7.0, f64::from(u8::from(i % 3 != 0))))
        .collect();
    let data = PriorData {
        features: &b.features,
        free: &b.free,
        expected: 20.0,
        labels: &labels,
        offset: &[],
    };
    let weights = [0.1, -0.2, 0.3, 0.05, -0.1, 0.2, 0.0, 0.4];
    let mut pi = Vec::new();
    let (mut grad, mut fisher) = ([0.0; FEATURES], [0.0; FEATURES * FEATURES]);
    let ll = accumulate_prior_step(&data, &weights, &mut pi, &mut grad, &mut fisher);
    assert!(ll < 0.0);
    let mask = 0b1010_0100u32;
    let (mut g, mut f) = ([0.0; FEATURES], [0.0; FEATURES * FEATURES]);
    let none = accumulate_prior_step_masked(&data, &weights, mask, false, &mut pi, &mut g, &mut f);
    assert_eq!(none, Some(0.0), "no log-likelihood asked for");
    for a in 0..FEATURES {
        let on = mask & (1 << a) != 0;
        assert_eq!(g[a].to_bits(), if on { grad[a] } else { 0.0 }.to_bits());
        for c in 0..FEATURES {
            let both = on && mask & (1 << c) != 0;
            let want = if both { fisher[a * FEATURES + c] } else { 0.0 };
            assert_eq!(f[a * FEATURES + c].to_bits(), want.to_bits());
        }
    }
}

/// On a real area the prior follows its occupancy (with the shipped weights at 0, exactly),
/// the nominal prior it is weighed against is the occupancy too, and `area_prior = false` is
/// the uniform prior again.
#[test]
fn a_real_areas_occupancy_shapes_the_prior() {
    let src = "name = \"g\"\nmap = \"grid\"\nwidth = 4\nheight = 2\nhours = 2.0\nsurvivors = 1\n\
        expected_survivors = 2.0\ndetection_prob = 0.8\nscan_requirement = 1\nscan_range = 0\n\
        [agents]\nresponder = 1\n[grid]\nrows = [\"..bd\", \"..bw\"]\n\
        occupancy = [[1.0, 1.0, 4.0, 8.0], [1.0, 1.0, 4.0, 0.0]]\n";
    let s = ScenarioFile::parse(src, "g.toml")
        .unwrap()
        .resolve_seeded(0);
    let map = Map::generate(&s, 0).unwrap();
    let b = Belief::adaptive(&s, &map, &PriorModel::default(), BeliefConfig::default());
    let p = b.prior();
    assert_eq!(p[7], 0.0, "water");
    // Occupancies 1, 1, 4, 8, 1, 1, 4 over the free cells, summing to the expected 2. Before
    // any scan both weighings are at their prior odds (e^2 each): the occupancy against
    // uniform for the nominal prior, the learned (here the occupancy, weights 0) against it.
    let total: f64 = p.iter().sum();
    assert!((total - 2.0).abs() < 1e-9, "{total}");
    let odds = logistic(2.0);
    for (i, w) in [(0, 1.0), (2, 4.0), (3, 8.0)] {
        let area = 2.0 * w / 20.0;
        let nominal = odds * area + (1.0 - odds) * 2.0 / 7.0;
        let want = odds * area + (1.0 - odds) * nominal;
        assert!((p[i] - want).abs() < 1e-9, "{i}: {} against {want}", p[i]);
    }
    assert!(p[3] > p[2] && p[2] > p[0]);
    let flat = BeliefConfig {
        area_prior: false,
        ..BeliefConfig::default()
    };
    let u = Belief::adaptive(&s, &map, &PriorModel::default(), flat);
    assert!(u.prior()[..7].iter().all(|&q| (q - 2.0 / 7.0).abs() < 1e-9));
}

/// Scans that contradict a real area's occupancy (its buildings empty, survivors in the open)
/// move the prior back towards uniform: the occupancy is weighed, not trusted.
#[test]
fn scans_against_the_occupancy_move_the_prior_back_to_uniform() {
    let rows: Vec<String> = (0..10)
        .map(|y| format!("\"{}\"", if y < 5 { "bbbbbbbbbb" } else { ".........." }))
        .collect();
    let occ: Vec<String> = (0..10)
        .map(|y| format!("[{}]", [if y < 5 { "10.0" } else { "0.1" }; 10].join(", ")))
        .collect();
    let src = format!(
        "name = \"g\"\nmap = \"grid\"\nwidth = 10\nheight = 10\nhours = 2.0\nsurvivors = 5\n\
         expected_survivors = 5.0\ndetection_prob = 0.9\nscan_requirement = 1\nscan_range = 0\n\
         [agents]\nresponder = 1\n[grid]\nrows = [{}]\noccupancy = [{}]\n",
        rows.join(", "),
        occ.join(", ")
    );
    let s = ScenarioFile::parse(&src, "g.toml")
        .unwrap()
        .resolve_seeded(0);
    let map = Map::generate(&s, 0).unwrap();
    let mut b = Belief::adaptive(&s, &map, &PriorModel::default(), BeliefConfig::default());
    let mut pic = b.picture(&map, s.confirm_rule());
    let open = map.dims.index(Cell::new(3, 8));
    let before = b.prior()[open];
    // Every building cell scanned twice, empty; three open cells positive twice.
    for _ in 0..2 {
        for y in 0..5 {
            for x in 0..10 {
                b.apply(&mut pic, Cell::new(x, y), AgentKind::Responder, false);
            }
        }
        for x in [1, 5, 8] {
            b.apply(&mut pic, Cell::new(x, 7), AgentKind::Responder, true);
        }
    }
    b.refit(&mut pic);
    let after = b.prior()[open];
    assert!(
        after > 3.0 * before,
        "an open cell's prior {before} -> {after}"
    );
}

#[test]
fn a_rejected_find_is_empty_and_its_positives_become_false_alarms() {
    let (_, map, mut b, mut pic) = setup(0.02);
    let mut cells = map.free_cells();
    let (c, other) = (cells.nth(30).unwrap(), cells.nth(50).unwrap());
    let (i, j) = (map.dims.index(c), map.dims.index(other));
    // Two positives at each of two cells, and enough empty looks elsewhere for EM to have
    // something to weigh them against.
    for cell in [c, other] {
        for _ in 0..2 {
            b.apply(&mut pic, cell, AgentKind::Drone, true);
        }
    }
    for empty in map.free_cells().skip(100).take(60) {
        b.apply(&mut pic, empty, AgentKind::Drone, false);
    }
    b.refit(&mut pic);
    let (fa_before, heat_other) = (b.estimate().fa, pic.heat[j]);
    assert!(pic.heat[i] > 0.1, "{}", pic.heat[i]);
    assert!(b.witness(&mut pic, c, false));
    assert_eq!(b.witnessed(c), Some(false));
    assert_eq!(pic.heat[i], 0.0);
    assert_eq!(b.confirm_posterior(i), 0.0);
    // Its two positives were false alarms: the estimate rises, and the other cell's
    // positives are believed less.
    assert!(
        b.estimate().fa > fa_before,
        "{} <= {fa_before}",
        b.estimate().fa
    );
    assert!(pic.heat[j] < heat_other, "{} >= {heat_other}", pic.heat[j]);
    // Later positives there change nothing: a person looked.
    for _ in 0..5 {
        let effect = b.apply(&mut pic, c, AgentKind::Drone, true);
        assert!(!matches!(effect, ScanEffect::Confirmed));
    }
    assert_eq!(pic.heat[i], 0.0);
    assert!(!pic.confirmed[i]);
    // The same word twice is no change; an obstacle or an off-grid cell takes none.
    assert!(!b.witness(&mut pic, c, false));
    assert!(!b.witness(&mut pic, Cell::new(500, 500), true));
}

#[test]
fn a_verified_find_is_confirmed_and_a_rejected_confirmation_is_undone() {
    let (_, map, mut b, mut pic) = setup(0.02);
    let c = map.free_cells().nth(12).unwrap();
    let i = map.dims.index(c);
    b.apply(&mut pic, c, AgentKind::Responder, true);
    assert!(!pic.confirmed[i]);
    let before = pic.confirmed_count();
    assert!(b.witness(&mut pic, c, true));
    assert!(pic.confirmed[i] && pic.confirmed_count() == before + 1);
    assert_eq!(b.confirm_posterior(i), 1.0);
    // A sensor-confirmed cell rejected: no longer confirmed, the count follows, and its
    // "near confirmed" pull on the neighbours is gone.
    let d = map.free_cells().nth(200).unwrap();
    let k = map.dims.index(d);
    for _ in 0..20 {
        b.apply(&mut pic, d, AgentKind::Drone, true);
    }
    assert!(pic.confirmed[k]);
    let near = |b: &Belief| {
        map.dims
            .neighbours(d)
            .map(|n| b.features()[map.dims.index(n)][NEAR_CONFIRMED])
            .fold(0.0f32, f32::max)
    };
    assert!(near(&b) > 0.0);
    let count = pic.confirmed_count();
    assert!(b.witness(&mut pic, d, false));
    assert!(!pic.confirmed[k] && pic.confirmed_count() == count - 1);
    assert_eq!(pic.heat[k], 0.0);
    assert!(near(&b) < 1e-3, "{}", near(&b));
}
