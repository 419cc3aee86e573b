//! Bayesian greedy search on the shared heatmap, and its sector-bound variant.
//!
//! Each agent without a plan asks the protocol's [`Assigner`] for its next target: the cell
//! whose scan yields the most expected detections per tick of travel plus scan, counting only
//! cells no teammate's target claims (docs/cli.md, `greedy`). It walks the shortest path there
//! and scans; a pending detection has P = 1 (no false alarms) and so draws agents back until
//! confirmed. `greedy` looks anywhere; `assigned` looks in the agent's sector first, exactly
//! as the core assigns targets, so it shows what following the core's assignment achieves.
//!
//! Plans happen once per scan, each one BFS plus a footprint sum per cell.

use std::sync::Arc;

use xface_protocol::picture::assign::{AssignConfig, Assigner, Seat};
use xface_protocol::picture::belief::{BeliefConfig, PriorModel};
use xface_protocol::picture::grid::{Action, Cell, Direction};
use xface_protocol::picture::map::Map;

use super::searcher::{MissionStart, Policy};
use crate::knowledge::{Knowledge, Observation};
use crate::path::PathFinder;
use crate::world::AgentState;

/// Sectors are recomputed this often (ticks), as the core does periodically.
pub const SECTOR_PERIOD: u32 = 30;

#[derive(Clone, Debug, Default)]
pub struct Greedy {
    use_sectors: bool,
    knowledge: Knowledge,
    assigner: Option<Assigner>,
    walker: Walker,
    clock: SectorClock,
}

/// Each agent's walk to its target: the shortest path there, then a scan.
#[derive(Clone, Debug, Default)]
pub struct Walker {
    paths: Vec<Vec<Direction>>,
    heading: Vec<bool>,
    finder: PathFinder,
}

impl Walker {
    /// Forgets every plan, for a mission of `n` agents.
    pub fn reset(&mut self, n: usize) {
        self.paths = vec![Vec::new(); n];
        self.heading = vec![false; n];
    }

    /// Agent `i`'s next step while it walks a plan: a move, or the scan on arrival (the
    /// target's claim holds until the next plan). `None` when it has no plan.
    pub fn step(&mut self, i: usize) -> Option<Action> {
        if !self.heading[i] {
            return None;
        }
        Some(match self.paths[i].pop() {
            Some(d) => Action::Move(d),
            None => {
                self.heading[i] = false;
                Action::Scan
            }
        })
    }

    /// Starts agent `i`'s walk to `target` (a scan where it stands when there is none or it is
    /// there already); returns the first action.
    pub fn head_for(
        &mut self,
        map: &Map,
        agent: &AgentState,
        i: usize,
        target: Option<Cell>,
    ) -> Action {
        match target {
            Some(target) if target != agent.pos => {
                self.finder.search(map, agent.pos, agent.flying());
                self.finder.path_to(map, target, &mut self.paths[i]);
                match self.paths[i].pop() {
                    Some(d) => {
                        self.heading[i] = true;
                        Action::Move(d)
                    }
                    None => Action::Scan,
                }
            }
            _ => Action::Scan,
        }
    }
}

/// When sectors are due again, as the core decides: when an agent is lost and every
/// [`SECTOR_PERIOD`] ticks.
#[derive(Clone, Debug, Default)]
pub struct SectorClock {
    last: Option<u32>,
    active: Vec<bool>,
}

impl SectorClock {
    /// True when sectors should be recomputed at this tick (and notes that they are).
    pub fn due(&mut self, obs: &Observation<'_>) -> bool {
        self.active.resize(obs.agents.len(), true);
        let lost = obs
            .agents
            .iter()
            .zip(&self.active)
            .any(|(a, &was)| was && !a.active);
        let periodic = self.last.is_none_or(|t| obs.tick >= t + SECTOR_PERIOD);
        if !(lost || periodic) {
            return false;
        }
        self.last = Some(obs.tick);
        for (was, a) in self.active.iter_mut().zip(obs.agents) {
            *was = a.active;
        }
        true
    }
}

impl Greedy {
    /// Greedy over the whole map (the `greedy` baseline).
    pub fn anywhere() -> Self {
        Self::default()
    }

    /// Greedy within core-style sectors (the `assigned` baseline).
    pub fn in_sectors() -> Self {
        Self {
            use_sectors: true,
            ..Self::default()
        }
    }

    /// The shipped system: the core's assignment (sectors) on the belief with `prior` and
    /// `config` (`adaptive`).
    pub fn adaptive(prior: Arc<PriorModel>, config: BeliefConfig) -> Self {
        Self {
            use_sectors: true,
            knowledge: Knowledge::Belief { prior, config },
            ..Self::default()
        }
    }

    /// Greedy planning on the truth (`greedy-truth`, evaluation only).
    pub fn on_truth() -> Self {
        Self {
            knowledge: Knowledge::Truth,
            ..Self::default()
        }
    }

    /// Greedy planning on the truth as finds reveal it (`greedy-revealed`, evaluation only:
    /// the ceiling of learning the placement from finds).
    pub fn on_revealed() -> Self {
        Self {
            knowledge: Knowledge::Revealed,
            ..Self::default()
        }
    }
}

/// The assigner's view of the agents.
pub fn seats(obs: &Observation<'_>) -> Vec<Seat> {
    (0..obs.agents.len())
        .filter(|&i| obs.agents[i].active)
        .map(|i| seat(obs, i))
        .collect()
}

/// The assigner's view of agent `i`: the detection probability the team believes in.
pub fn seat(obs: &Observation<'_>, i: usize) -> Seat {
    let a = &obs.agents[i];
    Seat {
        id: i as u32,
        position: a.pos,
        flying: a.flying(),
        perf: a.battery.max(0.05),
        pd: obs.team.detection_prob(a),
    }
}

impl Policy for Greedy {
    fn name(&self) -> String {
        match (&self.knowledge, self.use_sectors) {
            (Knowledge::Belief { .. }, _) => "adaptive",
            (Knowledge::Truth, _) => "greedy-truth",
            (Knowledge::Revealed, _) => "greedy-revealed",
            (Knowledge::Nominal, true) => "assigned",
            (Knowledge::Nominal, false) => "greedy",
        }
        .into()
    }

    fn knowledge(&self) -> Knowledge {
        self.knowledge.clone()
    }

    fn start(&mut self, m: &MissionStart<'_>) {
        let n = m.scenario.agents.len();
        self.assigner = Some(Assigner::new(
            m.map,
            m.scenario.prior(),
            m.scenario.scan_range,
            m.scenario.scan_ticks(),
            AssignConfig {
                use_sectors: self.use_sectors,
                ..AssignConfig::default()
            },
        ));
        self.walker.reset(n);
        self.clock = SectorClock::default();
    }

    fn decide(&mut self, obs: &Observation<'_>, actions: &mut [Action]) {
        let Some(assigner) = self.assigner.as_mut() else {
            return;
        };
        let pic = &obs.team.picture;
        if self.use_sectors && self.clock.due(obs) {
            assigner.allocate(obs.map, pic, &seats(obs));
        }
        for (i, action) in actions.iter_mut().enumerate().take(obs.agents.len()) {
            let agent = &obs.agents[i];
            if !agent.needs_action() {
                continue;
            }
            if let Some(step) = self.walker.step(i) {
                *action = step;
                continue;
            }
            let target = assigner.next_target(obs.map, pic, &seat(obs, i));
            *action = self.walker.head_for(obs.map, agent, i, target);
        }
    }
}
