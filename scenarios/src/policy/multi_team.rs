//! Two teams in one world, in process: what sharing between cores buys, without the noise of
//! live processes (`xface-eval --policy teams-single,teams-shared,teams-isolated`).
//!
//! The scenario's agents are split in two halves: team 0 starts at the base, team 1 at the
//! base mirrored across the map's width (on `deploy/teams-a.toml`, the north-west and the
//! north-east corners, as `deploy/teams.sh` flies them). Each team plans as its own core does (`adaptive`: the shipped
//! belief and the core's sectors and targets) on a picture folded from its own agents' scans:
//!
//! - `teams-single`: one core with every agent (the ceiling, as `deploy/teams.sh`'s `single`);
//! - `teams-shared`: two cores sharing as `core-server/src/teams` does: each team's running
//!   per-cell totals, confirmations and agent seats with their current targets reach the
//!   other after
//!   [`SHARE_DELAY_TICKS`] (publish, stream, fold), stored and forwarded through a cut link
//!   (from [`CUT`]`.0` to `.1` of the mission nothing arrives, then everything does); the other
//!   team's seats take part in the sector allocation, and its targets are claimed as
//!   teammates' are, for [`SEAT_TTL_TICKS`] after it was last heard from; and, as the cores'
//!   team priors go through the object store, each team's adapted prior weights (sent at each
//!   refit, rounded to f32 like the `.xfm` object) reach the other, and each core installs the
//!   Eq. 3 merge of both teams' newest priors (weighted by their labelled cells) as its
//!   belief's anchor whenever either is new;
//! - `teams-shared-maps`: as `teams-shared` without the priors (an ablation);
//! - `teams-isolated`: two cores that know nothing of each other.
//!
//! The world still confirms a survivor when the scan requirement is met by any agents, so an
//! isolated pair is credited with confirmations that needed both teams' positives: a slight
//! advantage to `teams-isolated`, never to sharing.

use std::collections::VecDeque;
use std::sync::Arc;

use xface_protocol::picture::assign::{AssignConfig, Assigner, Seat};
use xface_protocol::picture::belief::{Belief, BeliefConfig, CellCounts, FEATURES, PriorModel};
use xface_protocol::picture::grid::{Action, Cell};
use xface_protocol::picture::map::Map;
use xface_protocol::picture::{Picture, ScanEffect};
use xface_protocol::scenario::{AgentKind, Scenario};

use super::greedy::{self, SECTOR_PERIOD, Walker};
use super::searcher::{MissionStart, Policy};
use crate::knowledge::{Knowledge, Observation};
use crate::world::Event;

/// Ticks from a scan at one core to its fold at the other: at most one publish period (1 s)
/// plus one fold period (200 ms) plus the NATS path, well under the 20 s tick; one tick.
pub const SHARE_DELAY_TICKS: u32 = 1;
/// The link between the teams is cut over this share of the mission (as `deploy/teams.sh`).
pub const CUT: (f64, f64) = (0.3, 0.6);
/// `core-server`'s `REMOTE_SEAT_TTL` (120 s) in 20 s ticks.
pub const SEAT_TTL_TICKS: u32 = 6;
/// Seat ids of the other team's agents start here (as the core's `REMOTE_SEAT_BASE`).
const REMOTE_SEAT_BASE: u32 = 1 << 31;

/// How the two teams are organised.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sharing {
    Single,
    Shared,
    /// As [`Sharing::Shared`] without the priors: the ablation that measures what the
    /// federated prior adds.
    SharedMaps,
    Isolated,
}

impl Sharing {
    pub fn name(self) -> &'static str {
        match self {
            Sharing::Single => "teams-single",
            Sharing::Shared => "teams-shared",
            Sharing::SharedMaps => "teams-shared-maps",
            Sharing::Isolated => "teams-isolated",
        }
    }
}

/// The sharing of a `teams-*` policy name.
pub fn sharing_of(name: &str) -> Option<Sharing> {
    match name {
        "teams-single" => Some(Sharing::Single),
        "teams-shared" => Some(Sharing::Shared),
        "teams-shared-maps" => Some(Sharing::SharedMaps),
        "teams-isolated" => Some(Sharing::Isolated),
        _ => None,
    }
}

/// What one team's core sends the other.
#[derive(Clone, Debug)]
enum Message {
    Counts(Cell, CellCounts),
    Confirmed(Cell),
    /// Each agent's seat and current target.
    Seats(Vec<(Seat, Option<Cell>)>),
    /// The team's adapted prior after a refit.
    Prior(TeamPrior),
}

/// One team's adapted prior as published: refit count, labelled cells (its Eq. 3 samples;
/// reliability 1) and weights.
#[derive(Clone, Copy, Debug, PartialEq)]
struct TeamPrior {
    version: u64,
    samples: u64,
    weights: [f64; FEATURES],
}

/// Eq. 3 over the teams' priors: the mean of the weights, each team's weighted by its
/// labelled cells (`core-server`'s `teams::models::merge` with reliability 1). `None` when no
/// team has labelled a cell.
fn merge_priors(priors: &[TeamPrior]) -> Option<[f64; FEATURES]> {
    let total: f64 = priors.iter().map(|p| p.samples as f64).sum();
    if total <= 0.0 {
        return None;
    }
    let mut merged = [0.0; FEATURES];
    for p in priors {
        for (m, w) in merged.iter_mut().zip(p.weights) {
            *m += p.samples as f64 / total * w;
        }
    }
    Some(merged)
}

/// One core: its belief and picture, its assigner and its agents' plans.
#[derive(Clone, Debug)]
struct Core {
    members: Vec<usize>,
    belief: Belief,
    picture: Picture,
    assigner: Assigner,
    remote_seats: Vec<Seat>,
    remote_targets: Vec<Option<Cell>>,
    /// How many remote agents' targets the assigner holds as claims.
    claimed_remote: usize,
    remote_heard: Option<u32>,
    last_sectors: Option<u32>,
    /// Messages for this core, with the tick they arrive.
    inbox: VecDeque<(u32, Message)>,
    /// This team's prior as last published, and the other team's as last received.
    own_prior: Option<TeamPrior>,
    other_prior: Option<TeamPrior>,
    /// The (own, other) prior versions of the merge installed last.
    merged_priors: Option<(u64, u64)>,
}

impl Core {
    /// After a refit, this team's adapted prior as its core publishes it (and takes it as the
    /// merge's own input); `None` when there was no refit since the last.
    fn publish_prior(&mut self) -> Option<TeamPrior> {
        let refits = self.belief.refits();
        if refits == 0 || self.own_prior.is_some_and(|p| p.version == refits) {
            return None;
        }
        let prior = TeamPrior {
            version: refits,
            samples: self.belief.labelled_cells(),
            // The object holds f32 weights.
            weights: self
                .belief
                .prior_model()
                .0
                .weights
                .map(|w| f64::from(w as f32)),
        };
        self.own_prior = Some(prior);
        self.install_region_prior();
        Some(prior)
    }

    /// Installs the merge of both teams' newest priors as the belief's anchor, when either
    /// changed since the last install (the cores' rule: any input, own included, newer).
    fn install_region_prior(&mut self) {
        let (Some(own), Some(other)) = (self.own_prior, self.other_prior) else {
            return;
        };
        let inputs = (own.version, other.version);
        if self.merged_priors == Some(inputs) {
            return;
        }
        if let Some(weights) = merge_priors(&[own, other]) {
            self.belief.set_anchor(&mut self.picture, weights);
            self.merged_priors = Some(inputs);
        }
    }
}

/// See the module docs.
#[derive(Clone, Debug)]
pub struct Teams {
    sharing: Sharing,
    prior: Arc<PriorModel>,
    config: BeliefConfig,
    cores: Vec<Core>,
    team_of: Vec<usize>,
    kinds: Vec<AgentKind>,
    walker: Walker,
    /// Each agent's current target (what its core shares with the other).
    targets: Vec<Option<Cell>>,
    tick: u32,
    mission_ticks: u32,
}

impl Teams {
    pub fn new(sharing: Sharing, prior: Arc<PriorModel>, config: BeliefConfig) -> Self {
        Self {
            sharing,
            prior,
            config,
            cores: Vec::new(),
            team_of: Vec::new(),
            kinds: Vec::new(),
            walker: Walker::default(),
            targets: Vec::new(),
            tick: 0,
            mission_ticks: 0,
        }
    }

    /// Team 1's base: the scenario's base mirrored across the map's width (the nearest free
    /// cell to it), as `deploy/teams-b.toml` is to `teams-a.toml`.
    pub fn second_base(map: &Map) -> Cell {
        let d = map.dims;
        let far = Cell::new(d.width - 1 - map.base.x, map.base.y);
        (0..d.cells())
            .filter(|&i| !map.obstacles[i])
            .map(|i| d.cell(i))
            .min_by_key(|c| (c.manhattan(far), d.index(*c)))
            .unwrap_or(map.base)
    }

    fn link_up(&self, tick: u32) -> bool {
        let t = f64::from(tick) / f64::from(self.mission_ticks.max(1));
        !(CUT.0..CUT.1).contains(&t)
    }

    /// Sends `msg` from team `from` to every other team (nothing when not sharing).
    fn send(&mut self, from: usize, msg: Message) {
        if !matches!(self.sharing, Sharing::Shared | Sharing::SharedMaps) {
            return;
        }

        let at = self.tick + SHARE_DELAY_TICKS;
        for (t, core) in self.cores.iter_mut().enumerate() {
            if t != from {
                core.inbox.push_back((at, msg.clone()));
            }
        }
    }

    /// Folds what has arrived at each core by now (everything queued, once the link is up).
    fn deliver(&mut self) {
        if !self.link_up(self.tick) {
            return;
        }
        let now = self.tick;
        for core in &mut self.cores {
            while core.inbox.front().is_some_and(|(at, _)| *at <= now) {
                let Some((_, msg)) = core.inbox.pop_front() else {
                    break;
                };
                match msg {
                    Message::Counts(cell, counts) => {
                        core.belief.set_remote(&mut core.picture, cell, counts);
                    }
                    Message::Confirmed(cell) => {
                        core.belief.confirm_remote(&mut core.picture, cell);
                    }
                    Message::Prior(prior) => {
                        core.other_prior = Some(prior);
                        core.install_region_prior();
                    }
                    Message::Seats(seats) => {
                        if seats.len() != core.remote_seats.len() {
                            // A change in who is there reallocates at the next sweep.
                            core.last_sectors = None;
                        }
                        core.remote_seats = seats.iter().map(|(s, _)| *s).collect();
                        core.remote_targets = seats.iter().map(|(_, t)| *t).collect();
                        core.remote_heard = Some(now);
                    }
                }
            }
        }
    }

    /// Agent `i`'s seat with the detection probability its own core believes in.
    fn seat(obs: &Observation<'_>, core: &Core, i: usize) -> Seat {
        Seat {
            pd: core.belief.pd(obs.agents[i].kind),
            ..greedy::seat(obs, i)
        }
    }
}

impl Teams {
    /// The region prior team `t`'s core installed last: the (own, other) prior versions it
    /// merged and the anchor its belief now pulls to (for tests and reports).
    pub fn region_prior(&self, t: usize) -> Option<((u64, u64), [f64; FEATURES])> {
        let core = self.cores.get(t)?;
        core.merged_priors
            .map(|v| (v, core.belief.prior_model().1.weights))
    }

    /// Scans team `t`'s core has folded, own and shared (for tests and reports).
    pub fn known_scans(&self, t: usize) -> u64 {
        self.cores
            .get(t)
            .map_or(0, |c| c.picture.scans.iter().map(|&s| u64::from(s)).sum())
    }
}

impl Policy for Teams {
    fn name(&self) -> String {
        self.sharing.name().into()
    }

    /// The mission's confirmations (what metrics count) come from one belief over both
    /// teams' scans: the union of what the cores would confirm, with the same rule.
    fn knowledge(&self) -> Knowledge {
        Knowledge::Belief {
            prior: self.prior.clone(),
            config: self.config,
        }
    }

    fn starts(&self, scenario: &Scenario, map: &Map) -> Option<Vec<Cell>> {
        let n = scenario.agents.len();
        let second = Self::second_base(map);
        Some(
            (0..n)
                .map(|i| if i < n / 2 { map.base } else { second })
                .collect(),
        )
    }

    fn start(&mut self, m: &MissionStart<'_>) {
        let n = m.scenario.agents.len();
        let teams = if self.sharing == Sharing::Single {
            1
        } else {
            2
        };
        self.team_of = (0..n)
            .map(|i| if i < n / 2 { 0 } else { teams - 1 })
            .collect();
        let core = |members: Vec<usize>| {
            let belief = Belief::adaptive(m.scenario, m.map, &self.prior, self.config);
            Core {
                members,
                picture: belief.picture(m.map, m.scenario.confirm_rule()),
                belief,
                assigner: Assigner::new(
                    m.map,
                    m.scenario.prior(),
                    m.scenario.scan_range,
                    m.scenario.scan_ticks(),
                    AssignConfig::default(),
                ),
                remote_seats: Vec::new(),
                remote_targets: Vec::new(),
                claimed_remote: 0,
                remote_heard: None,
                last_sectors: None,
                inbox: VecDeque::new(),
                own_prior: None,
                other_prior: None,
                merged_priors: None,
            }
        };
        self.cores = (0..teams)
            .map(|t| core((0..n).filter(|&i| self.team_of[i] == t).collect()))
            .collect();
        self.kinds = m.scenario.agents.clone();
        self.walker.reset(n);
        self.targets = vec![None; n];
        self.tick = 0;
        self.mission_ticks = m.scenario.mission_ticks();
    }

    fn decide(&mut self, obs: &Observation<'_>, actions: &mut [Action]) {
        self.tick = obs.tick;
        self.mission_ticks = obs.mission_ticks;
        self.deliver();
        for t in 0..self.cores.len() {
            let own: Vec<Seat> = self.cores[t]
                .members
                .iter()
                .filter(|&&i| obs.agents[i].active)
                .map(|&i| Self::seat(obs, &self.cores[t], i))
                .collect();
            if matches!(self.sharing, Sharing::Shared | Sharing::SharedMaps) {
                let with_targets = own
                    .iter()
                    .map(|s| (*s, self.targets[s.id as usize]))
                    .collect();
                self.send(t, Message::Seats(with_targets));
            }
            let core = &mut self.cores[t];
            let fresh = core
                .remote_heard
                .is_some_and(|h| obs.tick.saturating_sub(h) <= SEAT_TTL_TICKS);
            let due = core
                .last_sectors
                .is_none_or(|s| obs.tick >= s + SECTOR_PERIOD);
            if due && !own.is_empty() {
                let mut seats = own;
                if fresh {
                    seats.extend(
                        core.remote_seats
                            .iter()
                            .zip(REMOTE_SEAT_BASE..)
                            .map(|(s, id)| Seat { id, ..*s }),
                    );
                }
                core.assigner.allocate(obs.map, &core.picture, &seats);
                core.last_sectors = Some(obs.tick);
            }
            // The other team's targets are claimed here as teammates' are.
            let claims = if fresh { core.remote_targets.len() } else { 0 };
            for k in 0..core.claimed_remote.max(claims) {
                let target = core
                    .remote_targets
                    .get(k)
                    .copied()
                    .flatten()
                    .filter(|_| k < claims);
                core.assigner
                    .claim(obs.map, REMOTE_SEAT_BASE + k as u32, target);
            }
            core.claimed_remote = claims;
            for k in 0..self.cores[t].members.len() {
                let i = self.cores[t].members[k];
                let agent = &obs.agents[i];
                if i >= actions.len() || !agent.needs_action() {
                    continue;
                }
                if let Some(step) = self.walker.step(i) {
                    actions[i] = step;
                    continue;
                }
                let seat = Self::seat(obs, &self.cores[t], i);
                let core = &mut self.cores[t];
                let next = core.assigner.next_target(obs.map, &core.picture, &seat);
                self.targets[i] = next;
                actions[i] = self.walker.head_for(obs.map, agent, i, next);
            }
        }
    }

    fn absorb(&mut self, events: &[Event]) {
        let mut changed: Vec<Vec<Cell>> = vec![Vec::new(); self.cores.len()];
        let mut confirmed: Vec<Vec<Cell>> = vec![Vec::new(); self.cores.len()];
        for e in events {
            if let Event::Scan {
                agent,
                cell,
                detected,
            } = *e
            {
                let (Some(&t), Some(&kind)) = (self.team_of.get(agent), self.kinds.get(agent))
                else {
                    continue;
                };
                let core = &mut self.cores[t];
                match core.belief.apply(&mut core.picture, cell, kind, detected) {
                    ScanEffect::Ignored => {}
                    ScanEffect::Confirmed => {
                        changed[t].push(cell);
                        confirmed[t].push(cell);
                    }
                    _ => changed[t].push(cell),
                }
            }
        }
        for t in 0..self.cores.len() {
            let core = &mut self.cores[t];
            core.belief.maybe_refit(&mut core.picture);
            let published = if self.sharing == Sharing::Shared {
                core.publish_prior()
            } else {
                None
            };
            let dims = core.picture.dims;
            let counts: Vec<(Cell, CellCounts)> = changed[t]
                .iter()
                .map(|&c| (c, core.belief.local_counts(dims.index(c))))
                .collect();
            for (cell, c) in counts {
                self.send(t, Message::Counts(cell, c));
            }
            for &cell in &confirmed[t] {
                self.send(t, Message::Confirmed(cell));
            }
            if let Some(prior) = published {
                self.send(t, Message::Prior(prior));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_region_prior_weights_each_team_by_its_labelled_cells() {
        let prior = |samples, w: f64| TeamPrior {
            version: 1,
            samples,
            weights: [w; FEATURES],
        };
        let merged = merge_priors(&[prior(30, 1.0), prior(10, -1.0)]).unwrap();
        assert!(merged.iter().all(|&m| (m - 0.5).abs() < 1e-12));
        assert_eq!(merge_priors(&[prior(0, 1.0), prior(0, 2.0)]), None);
    }
}
