//! Property tests of the world's invariants and of the baselines.

use proptest::prelude::*;
use rand::RngExt;
use xface_protocol::picture::grid::{Action, Cell};
use xface_protocol::scenario::{Scenario, ScenarioFile};
use xface_protocol::seed::{self, Stream};

use crate::episode;
use crate::knowledge::TeamKnowledge;
use crate::policy;
use crate::world::{Event, World};

#[allow(clippy::too_many_arguments)]
fn scenario(
    side: u32,
    responders: u32,
    drones: u32,
    robots: u32,
    survivors: u32,
    pd: f64,
    fa: f64,
    req: u32,
    range: u32,
    ratio: f64,
    hours: f64,
) -> Scenario {
    let src = format!(
        "name = \"p\"\nwidth = {side}\nheight = {side}\nhours = {hours}\nsurvivors = {survivors}\n\
         detection_prob = {pd}\nfalse_alarm_prob = {fa}\nscan_requirement = {req}\n\
         scan_range = {range}\nobstacle_ratio = {ratio}\n\
         [agents]\nresponder = {responders}\ndrone = {drones}\nrobot = {robots}\n"
    );
    ScenarioFile::parse(&src, "p.toml")
        .unwrap()
        .resolve_seeded(0)
}

fn arb_scenario() -> impl Strategy<Value = Scenario> {
    (
        5u32..20,
        1u32..4,
        0u32..3,
        0u32..2,
        0u32..10,
        0.3f64..1.0,
        prop_oneof![Just(0.0), 0.0f64..0.05],
        1u32..4,
        0u32..4,
        0.0f64..0.35,
    )
        .prop_map(|(side, r, d, b, s, pd, fa, req, range, ratio)| {
            scenario(side, r, d, b, s, pd, fa, req, range, ratio, 1.0)
        })
}

/// Drives a world with random actions, checking invariants every tick; returns the events.
fn random_run(s: &Scenario, seed: u64, ticks: u32) -> Vec<Event> {
    let mut world = World::new(s.clone(), seed).unwrap();
    let mut team = TeamKnowledge::new(world.scenario(), world.map());
    let mut rng = seed::rng(seed, Stream::Policy);
    let mut actions = vec![Action::Scan; world.agents().len()];
    let mut log = Vec::new();
    let mut positives = vec![0u32; world.map().dims.cells()];
    for _ in 0..ticks {
        for a in actions.iter_mut() {
            *a = Action::ALL[rng.random_range(0..5)];
        }
        world.step(&actions);
        team.absorb(world.events(), world.agents());
        for &(agent, cell) in team.confirmed_now() {
            assert!(world.confirm(agent, cell), "{cell} confirmed twice");
        }
        let dims = world.map().dims;
        for e in world.events() {
            match *e {
                Event::Scan { cell, detected, .. } => {
                    assert!(world.map().is_free(cell), "scan reported obstacle {cell}");
                    if detected {
                        positives[dims.index(cell)] += 1;
                    }
                }
                Event::Confirmed { cell, .. } => {
                    assert!(
                        positives[dims.index(cell)] >= s.scan_requirement,
                        "{cell} confirmed with {} positives",
                        positives[dims.index(cell)]
                    );
                    // The team counted the same positives (a scan finishing in the same tick
                    // after the confirming one is ignored by the team).
                    assert!(
                        team.picture.positives[dims.index(cell)] <= positives[dims.index(cell)]
                    );
                }
                Event::Exhausted { .. } => {}
            }
        }
        log.extend_from_slice(world.events());
        for a in world.agents() {
            assert!(dims.contains(a.pos), "agent off the grid at {}", a.pos);
            assert!(
                a.flying() || world.map().is_free(a.pos),
                "walker in an obstacle at {}",
                a.pos
            );
            assert!((0.0..=1.0).contains(&a.battery));
        }
        assert!(world.confirmation_ticks().len() <= world.survivors_total());
        // The world's confirmed cells are exactly the team's: it sensed none of them since.
        for i in 0..dims.cells() {
            assert_eq!(team.picture.confirmed[i], world.is_confirmed(dims.cell(i)));
        }
    }
    log
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn invariants_hold_under_random_actions(s in arb_scenario(), seed: u64) {
        random_run(&s, seed, 300);
    }

    #[test]
    fn the_same_seed_gives_the_same_mission(s in arb_scenario(), seed: u64) {
        prop_assert_eq!(random_run(&s, seed, 150), random_run(&s, seed, 150));
        for name in policy::BASELINES {
            let a = episode::run(&s, seed, policy::baseline(name).unwrap().as_mut()).unwrap();
            let b = episode::run(&s, seed, policy::baseline(name).unwrap().as_mut()).unwrap();
            prop_assert_eq!(a, b);
        }
    }

    #[test]
    fn baselines_respect_metric_bounds(s in arb_scenario(), seed: u64) {
        for name in policy::BASELINES {
            let m = episode::run(&s, seed, policy::baseline(name).unwrap().as_mut()).unwrap();
            prop_assert!((0.0..=1.0).contains(&m.audc), "{name} audc {}", m.audc);
            prop_assert!((0.0..=1.0).contains(&m.audc_2h));
            prop_assert!((0.0..=1.0).contains(&m.coverage));
            prop_assert!(m.survivors_found <= m.survivors_total);
            prop_assert!(m.t90_h <= s.hours + 1e-9 && m.ttfd_h <= s.hours + 1e-9);
        }
    }
}

#[test]
fn a_scan_keeps_the_agent_busy_then_reports_its_footprint() {
    let s = scenario(10, 1, 0, 0, 0, 0.8, 0.0, 2, 2, 0.0, 1.0);
    assert_eq!(s.scan_ticks(), 6);
    let mut world = World::new(s, 3).unwrap();
    let scan = [Action::Scan];
    for t in 0..5 {
        assert!(
            world.step(&scan).is_empty(),
            "no report before the dwell ends (tick {t})"
        );
        assert!(!world.agents()[0].needs_action());
    }
    let events = world.step(&scan);
    // Radius 2 around the corner: 6 cells.
    assert_eq!(events.len(), 6);
    assert!(world.agents()[0].needs_action());
    assert_eq!(world.agents()[0].steps, 1);
}

#[test]
fn moves_into_obstacles_or_off_the_grid_leave_the_agent_in_place() {
    let s = scenario(10, 1, 0, 0, 0, 0.8, 0.0, 2, 2, 0.3, 1.0);
    let mut world = World::new(s, 11).unwrap();
    let west = [Action::Move(xface_protocol::picture::grid::Direction::West)];
    world.step(&west);
    assert_eq!(world.agents()[0].pos, Cell::new(0, 0));
    assert_eq!(world.tick(), 1);
}

#[test]
fn a_drone_runs_out_of_battery_and_stops() {
    // Drones drain 25 % an hour: empty after 4 h of a 6 h mission.
    let s = scenario(10, 0, 1, 0, 0, 0.8, 0.0, 2, 2, 0.2, 6.0);
    let mut world = World::new(s, 5).unwrap();
    let mut exhausted_at = None;
    for t in 0..world.mission_ticks() {
        if world
            .step(&[Action::Scan])
            .iter()
            .any(|e| matches!(e, Event::Exhausted { .. }))
        {
            exhausted_at = Some(t);
        }
    }
    let t = exhausted_at.expect("the drone should run out");
    assert!((719..=721).contains(&t), "exhausted at tick {t}");
    assert!(!world.agents()[0].active);
}

#[test]
fn every_survivor_is_found_by_greedy_on_a_small_open_grid() {
    let s = scenario(8, 2, 0, 0, 5, 0.9, 0.0, 2, 2, 0.0, 2.0);
    let m = episode::run(&s, 9, policy::baseline("greedy").unwrap().as_mut()).unwrap();
    assert_eq!(m.survivors_found, 5);
    assert_eq!(m.false_confirmations, 0);
}

/// False alarms the team was not told about confirm empty cells under the nominal rule, and
/// the world counts them apart; told the rate, the posterior rule holds them back.
#[test]
fn false_alarms_can_confirm_empty_cells_and_are_counted_apart() {
    let s = scenario(12, 3, 0, 0, 2, 0.8, 0.0, 1, 2, 0.0, 2.0);
    let mut truth = crate::truth::WorldTruth::nominal(&s);
    truth.false_alarm_prob = 0.3;
    let walk = || policy::baseline("random-walk").unwrap();
    let m = episode::run_with_truth(&s, truth.clone(), 2, walk().as_mut()).unwrap();
    assert!(m.false_confirmations > 0);
    assert!(m.survivors_found <= 2);
    let told = scenario(12, 3, 0, 0, 2, 0.8, 0.3, 1, 2, 0.0, 2.0);
    let m = episode::run_with_truth(&told, truth, 2, walk().as_mut()).unwrap();
    assert!(m.false_confirmations <= 1, "{}", m.false_confirmations);
}

/// Two teams in process: an isolated pair knows exactly its own scans; a sharing pair knows
/// (nearly) everything while the link is up and drifts apart while it is cut.
#[test]
fn sharing_teams_know_each_others_scans_and_isolated_ones_do_not() {
    use crate::policy::multi_team::{CUT, SHARE_DELAY_TICKS, Sharing};
    use crate::policy::{Policy, Teams};
    // Few survivors and a high scan requirement: almost no confirmations, whose rules differ
    // between the world's union and each team.
    let s = scenario(16, 4, 0, 0, 1, 0.8, 0.0, 4, 1, 0.0, 2.0);
    let run = |sharing, share: f64| {
        let mut world = World::new(s.clone(), 5).unwrap();
        world.reset(5).unwrap();
        let mut teams = Teams::new(sharing, Default::default(), Default::default());
        let starts = teams.starts(&s, world.map()).unwrap();
        assert_eq!(starts[0], world.map().base);
        assert_eq!(
            starts[3],
            Cell::new(15, world.map().base.y),
            "mirrored across the width"
        );
        world.place_agents(&starts);
        let until = (f64::from(world.mission_ticks()) * share) as u32;
        let all = episode::play(&mut world, 5, &mut teams, until);
        let total: u64 = all.picture.scans.iter().map(|&n| u64::from(n)).sum();
        (total, teams.known_scans(0), teams.known_scans(1))
    };
    let (total, a, b) = run(Sharing::Isolated, 0.25);
    assert!(total > 50);
    assert_eq!(a + b, total, "each isolated team knows its own scans only");
    let (total, a, b) = run(Sharing::Shared, CUT.0 - 0.05);
    let in_flight = 4 * u64::from(SHARE_DELAY_TICKS + 1);
    for known in [a, b] {
        assert!(
            known <= total && known + in_flight >= total,
            "{known} of {total}"
        );
    }
    let (total, a, b) = run(Sharing::Shared, (CUT.0 + CUT.1) / 2.0);
    assert!(
        a + 10 < total && b + 10 < total,
        "the cut holds: {a}, {b} of {total}"
    );
}

/// Sharing teams federate their adapted priors as the cores do: each core ends on the Eq. 3
/// merge of both teams' priors as its belief's anchor, moved off the shipped weights by what
/// both teams learnt of the rubble; isolated cores, and the ablation that shares maps only,
/// never install one.
#[test]
fn sharing_teams_install_a_region_prior_of_both_teams() {
    use crate::policy::multi_team::Sharing;
    use crate::policy::{Policy, Teams};
    let src = "name = \"r\"\nwidth = 24\nheight = 24\nhours = 2.0\nsurvivors = 20\n\
        detection_prob = 0.85\nscan_requirement = 2\nscan_range = 2\nobstacle_ratio = 0.3\n\
        [agents]\nresponder = 6\n[truth.placement]\nkind = \"rubble\"\nshare = 0.8\n";
    let (s, truth) = crate::truth::WorldFile::parse(src, "r.toml")
        .unwrap()
        .resolve_seeded(4);
    let run = |sharing| {
        let mut world = World::with_truth(s.clone(), truth.clone(), 4).unwrap();
        world.reset(4).unwrap();
        let mut teams = Teams::new(sharing, Default::default(), Default::default());
        let starts = teams.starts(&s, world.map()).unwrap();
        world.place_agents(&starts);
        // Until the cut: both teams' newest priors have reached the other.
        let until = (f64::from(world.mission_ticks()) * 0.25) as u32;
        episode::play(&mut world, 4, &mut teams, until);
        teams
    };
    let shared = run(Sharing::Shared);
    let (versions, anchor) = shared.region_prior(0).expect("team 0 merged");
    let (other_versions, other_anchor) = shared.region_prior(1).expect("team 1 merged");
    assert!(versions.0 > 0 && versions.1 > 0, "{versions:?}");
    assert!(other_versions.0 > 0 && other_versions.1 > 0);
    let shipped = xface_protocol::picture::belief::PriorModel::default().weights;
    assert_ne!(anchor, shipped, "the merge moved the anchor");
    assert!(anchor.iter().chain(&other_anchor).all(|w| w.is_finite()));
    for alone in [Sharing::Isolated, Sharing::SharedMaps] {
        let teams = run(alone);
        assert!(teams.region_prior(0).is_none() && teams.region_prior(1).is_none());
    }
}

/// `greedy-revealed` plans on the uniform spread until a hotspot's survivor is detected, then
/// on that hotspot's true density.
#[test]
fn greedy_revealed_is_told_a_hotspot_once_one_of_its_survivors_is_detected() {
    let src = "name = \"h\"\nwidth = 20\nheight = 20\nhours = 4.0\nsurvivors = 20\n\
        detection_prob = 0.7\nscan_requirement = 2\nscan_range = 2\nobstacle_ratio = 0.2\n\
        [agents]\nresponder = 4\n[truth.placement]\nkind = \"hotspots\"\ncount = 3\nsigma = 2.0\n";
    let (s, t) = crate::truth::WorldFile::parse(src, "h.toml")
        .unwrap()
        .resolve_seeded(3);
    let mut p = policy::baseline("greedy-revealed").unwrap();
    let mut world = World::with_truth(s, t, 3).unwrap();
    let free = world.map().free_count() as f64;
    let start = episode::knowledge_for(&world, p.as_ref());
    let prior0 = start.belief().unwrap().prior();
    let i0 = world
        .map()
        .free_cells()
        .next()
        .map(|c| world.map().dims.index(c));
    assert!(
        (prior0[i0.unwrap()] - 20.0 / free).abs() < 1e-9,
        "uniform before any find"
    );
    let until = world.mission_ticks() / 4;
    let team = episode::play(&mut world, 3, p.as_mut(), until);
    let truth = world.truth();
    let cells = world.map().dims.cells();
    let told: Vec<bool> = (0..truth.parts().len() as u32)
        .map(|j| {
            // No false alarms: a detected survivor is pending (positives) or confirmed.
            let seen = |i: usize| team.picture.confirmed[i] || team.picture.positives[i] > 0;
            (0..cells).any(|i| seen(i) && truth.part_of(i) == Some(j))
        })
        .collect();
    assert!(
        told.iter().any(|&t| t),
        "a quarter of the mission confirms someone"
    );
    let untold: f64 = truth
        .parts()
        .iter()
        .zip(&told)
        .filter(|(_, t)| !**t)
        .map(|(p, _)| p.iter().sum::<f64>())
        .sum();
    let prior = team.belief().unwrap().prior();
    for i in (0..cells).filter(|&i| !world.map().obstacles[i]) {
        let told_mass: f64 = truth
            .parts()
            .iter()
            .zip(&told)
            .filter(|(_, t)| **t)
            .map(|(p, _)| p[i])
            .sum();
        let want = (untold / free + told_mass).min(0.999);
        assert!(
            (prior[i] - want).abs() < 1e-9,
            "cell {i}: {} vs {want}",
            prior[i]
        );
    }
}
