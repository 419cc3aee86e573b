//! Search policies: the trait every searcher implements and the three baselines.
//!
//! - [`RandomWalk`]: the paper's mobility model (non-revisit random walk, scan on first entry).
//! - [`Sweep`]: boustrophedon lanes over a balanced partition of the area.
//! - [`Greedy`]: Bayesian search on the shared heatmap (`greedy`), or within the core's
//!   sectors (`assigned`); on the shipped belief (`adaptive`, what the core assigns); on the
//!   truth (`greedy-truth`, the evaluation ceiling); on the truth as finds reveal it
//!   (`greedy-revealed`, the ceiling of learning from finds).
//! - [`Teams`]: two teams' cores in one world, single, sharing or isolated (`teams-*`).
//!
//! Policies see an [`Observation`] (the team's knowledge and the agents' own states), never the
//! world's ground truth.

pub mod greedy;
mod random_walk;
mod sweep;
pub mod teams;

pub use greedy::Greedy;
pub use random_walk::RandomWalk;
pub use sweep::Sweep;
pub use teams::Teams;

use xface_protocol::grid::{Action, Cell};
use xface_protocol::map::Map;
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

/// The baseline names `by_name` knows.
pub const BASELINES: [&str; 11] = [
    "random-walk",
    "sweep",
    "greedy",
    "assigned",
    "adaptive",
    "greedy-truth",
    "greedy-revealed",
    "teams-single",
    "teams-shared",
    "teams-shared-maps",
    "teams-isolated",
];

/// A fresh baseline by name.
pub fn baseline(name: &str) -> Option<Box<dyn Policy>> {
    match name {
        "random-walk" => Some(Box::new(RandomWalk::default())),
        "sweep" => Some(Box::new(Sweep::default())),
        "greedy" => Some(Box::new(Greedy::anywhere())),
        "assigned" => Some(Box::new(Greedy::in_sectors())),
        // With the uniform prior (calibration only); `xface-eval` hands it the shipped prior.
        "adaptive" => Some(Box::new(Greedy::adaptive(
            Default::default(),
            Default::default(),
        ))),
        "greedy-truth" => Some(Box::new(Greedy::on_truth())),
        "greedy-revealed" => Some(Box::new(Greedy::on_revealed())),
        _ => teams::sharing_of(name).map(|sharing| {
            Box::new(Teams::new(sharing, Default::default(), Default::default())) as Box<dyn Policy>
        }),
    }
}
