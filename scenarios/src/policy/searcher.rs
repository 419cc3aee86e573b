//! The [`Policy`] trait every team searcher implements, and what it is told at a mission's start.

use xface_protocol::picture::grid::{Action, Cell};
use xface_protocol::picture::map::Map;
use xface_protocol::scenario::Scenario;

use crate::knowledge::{Knowledge, Observation};
use crate::world::Event;

/// What a policy learns about the mission before it starts.
#[derive(Clone, Copy, Debug)]
pub struct MissionStart<'a> {
    pub scenario: &'a Scenario,
    pub map: &'a Map,
    /// The policy's own seed (already separated from the world's streams).
    pub seed: u64,
}

/// A team search policy: decides the next action of every agent that needs one.
pub trait Policy: Send {
    /// The policy's name as given to `xface-eval --policy`.
    fn name(&self) -> String;
    /// Prepares for a new mission.
    fn start(&mut self, mission: &MissionStart<'_>);
    /// Writes `actions[i]` for every agent with `obs.agents[i].needs_action()`; other entries
    /// are ignored by the world.
    fn decide(&mut self, obs: &Observation<'_>, actions: &mut [Action]);
    /// Sees the events of the tick just simulated (after the team knowledge absorbed them).
    fn absorb(&mut self, _events: &[Event]) {}
    /// How the team's scans should be folded for this policy (default: nominal).
    fn knowledge(&self) -> Knowledge {
        Knowledge::Nominal
    }
    /// Where each agent starts, when not all at the base (default: at the base).
    fn starts(&self, _scenario: &Scenario, _map: &Map) -> Option<Vec<Cell>> {
        None
    }
}
