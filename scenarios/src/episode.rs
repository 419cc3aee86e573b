//! One whole seeded mission: a policy searching the world until its time is over.

use xface_protocol::picture::grid::Action;
use xface_protocol::picture::map::MapError;
use xface_protocol::scenario::{AgentKind, Scenario};
use xface_protocol::seed;

use crate::knowledge::{Knowledge, Observation, Reveal, TeamKnowledge};
use crate::metrics::{Curve, Metrics};
use crate::policy::searcher::{MissionStart, Policy};
use crate::truth::WorldTruth;
use crate::world::World;

/// Runs `policy` on `scenario` with mission `seed` and returns the mission's metrics.
///
/// The run plays to the mission's end, or until every battery is empty (nothing can change
/// then); after the last survivor is found the team goes on searching, as a real one would,
/// so false confirmations count over the whole mission.
pub fn run(scenario: &Scenario, seed: u64, policy: &mut dyn Policy) -> Result<Metrics, MapError> {
    let mut world = World::new(scenario.clone(), seed)?;
    run_in(&mut world, seed, policy)
}

/// Like [`run`] in a world whose truth differs from what the team is told.
pub fn run_with_truth(
    scenario: &Scenario,
    truth: WorldTruth,
    seed: u64,
    policy: &mut dyn Policy,
) -> Result<Metrics, MapError> {
    let mut world = World::with_truth(scenario.clone(), truth, seed)?;
    run_in(&mut world, seed, policy)
}

/// The team knowledge `policy` asks for in `world` (the truth only for the evaluation-only
/// `Knowledge::Truth` and `Knowledge::Revealed`).
pub fn knowledge_for(world: &World, policy: &dyn Policy) -> TeamKnowledge {
    // The true sensor, read only for the knowledge that is given the truth.
    let sensor = || {
        let t = world.world_truth();
        (
            AgentKind::ALL.map(|k| t.detection_prob_of(k)),
            t.false_alarm_prob,
        )
    };
    match policy.knowledge() {
        Knowledge::Truth => {
            let (pd, fa) = sensor();
            TeamKnowledge::from_truth(
                world.scenario(),
                world.map(),
                world.truth().density(),
                pd,
                fa,
            )
        }
        Knowledge::Revealed => {
            let truth = world.truth();
            let reveal = Reveal {
                parts: truth.parts().to_vec(),
                part_of: (0..world.map().dims.cells())
                    .map(|i| truth.part_of(i))
                    .collect(),
                told: vec![false; truth.parts().len()],
            };
            let (pd, fa) = sensor();
            TeamKnowledge::from_revealed(world.scenario(), world.map(), reveal, pd, fa)
        }
        k => TeamKnowledge::for_policy(&k, world.scenario(), world.map()),
    }
}

/// Like [`run`], reusing a world (it is reset with `seed`).
pub fn run_in(world: &mut World, seed: u64, policy: &mut dyn Policy) -> Result<Metrics, MapError> {
    world.reset(seed)?;
    if let Some(starts) = policy.starts(world.scenario(), world.map()) {
        world.place_agents(&starts);
    }
    play(world, seed, policy, u32::MAX);
    Ok(metrics_of(world))
}

/// Plays `policy` in `world` (fresh for mission `seed`) until tick `until`, the end of the
/// mission, or until nothing can change; returns what the team knows then.
pub fn play(world: &mut World, seed: u64, policy: &mut dyn Policy, until: u32) -> TeamKnowledge {
    let mut team = knowledge_for(world, policy);
    policy.start(&MissionStart {
        scenario: world.scenario(),
        map: world.map(),
        seed: seed::derive(seed, 0x5eed),
    });
    let mut actions = vec![Action::Scan; world.agents().len()];
    while world.tick() < until && !world.done() && !world.settled() {
        let obs = Observation {
            tick: world.tick(),
            mission_ticks: world.mission_ticks(),
            map: world.map(),
            agents: world.agents(),
            team: &team,
        };
        policy.decide(&obs, &mut actions);
        world.step(&actions);
        team.absorb(world.events(), world.agents());
        // The team's rule decides; the world counts each confirmation true or false.
        for &(agent, cell) in team.confirmed_now() {
            world.confirm(agent, cell);
        }
        policy.absorb(world.events());
    }
    team
}

/// The metrics of a world's mission so far.
pub fn metrics_of(world: &World) -> Metrics {
    let curve = Curve {
        confirmation_ticks: world.confirmation_ticks(),
        survivors_total: world.survivors_total() as u32,
        mission_ticks: world.mission_ticks(),
        tick_s: world.scenario().tick_s(),
    };
    let mut m = curve.metrics();
    m.coverage = world.coverage();
    m.false_confirmations = world.false_confirmations();
    m.agent_steps = world.agents().iter().map(|a| a.steps).sum();
    m
}
