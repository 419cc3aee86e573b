//! Per-mission search state around the learner: the core-style assignment (sectors and
//! targets), the per-tick shared features, observation encoding, the action mask and the
//! teacher action ("walk to the assigned target and scan there").
//!
//! One `Brain` serves a whole simulated team (training, evaluation) or a single live agent;
//! the encoding and assignment rules are the same in both.
//!
//! Target rule (the core applies the same): an agent keeps its target until it completes a
//! scan, anywhere, or the target is confirmed; then it is given the next one.

use xface_protocol::picture::assign::{AssignConfig, Assigner};
use xface_protocol::picture::grid::{Action, Cell, Direction, Footprint};
use xface_scenarios::knowledge::Observation;
use xface_scenarios::policy::MissionStart;
use xface_scenarios::policy::greedy::{SectorClock, seat, seats};
use xface_scenarios::world::Event;

use super::observation::{Assignment, Encoder, ObsConfig, SharedFeatures};

/// Search state of one mission.
#[derive(Clone, Debug)]
pub struct Brain {
    encoder: Encoder,
    shared: SharedFeatures,
    assigner: Assigner,
    footprint: Footprint,
    targets: Vec<Option<Cell>>,
    needs_target: Vec<bool>,
    clock: SectorClock,
    positions: Vec<Cell>,
    refreshed_at: Option<u32>,
}

impl Brain {
    pub fn new(config: ObsConfig, m: &MissionStart<'_>) -> Self {
        let n = m.scenario.agents.len();
        Self {
            encoder: Encoder::new(config, m.scenario.prior()),
            shared: SharedFeatures::default(),
            assigner: Assigner::new(
                m.map,
                m.scenario.prior(),
                m.scenario.scan_range,
                m.scenario.scan_ticks(),
                AssignConfig::default(),
            ),
            footprint: Footprint::new(m.scenario.scan_range),
            targets: vec![None; n],
            needs_target: vec![true; n],
            clock: SectorClock::default(),
            positions: Vec::with_capacity(n),
            refreshed_at: None,
        }
    }

    pub fn config(&self) -> ObsConfig {
        self.encoder.config
    }

    /// Once per tick before decisions: periodic sectors and the shared feature maps.
    pub fn prepare(&mut self, obs: &Observation<'_>) {
        if self.refreshed_at == Some(obs.tick) {
            return;
        }
        self.refreshed_at = Some(obs.tick);
        if self.clock.due(obs) {
            self.assigner
                .allocate(obs.map, &obs.team.picture, &seats(obs));
        }
        self.positions.clear();
        self.positions.extend(obs.agents.iter().map(|a| a.pos));
        self.shared
            .refresh(&obs.team.picture, &self.footprint, &self.positions);
    }

    /// Notes a tick's events: an agent that completed a scan gets a new target next time.
    pub fn absorb(&mut self, events: &[Event]) {
        for e in events {
            if let Event::Scan { agent, .. } = *e
                && let Some(flag) = self.needs_target.get_mut(agent)
            {
                *flag = true;
            }
        }
    }

    /// Agent `i`'s current target, choosing a new one when due.
    pub fn target(&mut self, obs: &Observation<'_>, i: usize) -> Option<Cell> {
        let pic = &obs.team.picture;
        let stale = self.targets[i].is_none_or(|t| pic.confirmed[pic.dims.index(t)]);
        if self.needs_target[i] || stale {
            self.targets[i] = self.assigner.next_target(obs.map, pic, &seat(obs, i));
            self.needs_target[i] = false;
        }
        self.targets[i]
    }

    /// Writes agent `i`'s observation into `out`.
    pub fn observe(&mut self, obs: &Observation<'_>, i: usize, out: &mut [f32]) {
        let target = self.target(obs, i);
        let assignment = Assignment {
            owner: Some(self.assigner.owner()),
            me: i as i64,
            target,
        };
        self.encoder.encode(obs, &self.shared, i, &assignment, out);
    }

    /// For a scan by agent `i` from where it stands: the expected detections (footprint sum of
    /// `P * pd` over unconfirmed free cells, before the scan) and the share of the footprint
    /// the team has already scanned three times or more.
    pub fn scan_prospects(&self, obs: &Observation<'_>, i: usize, pd: f64) -> (f32, f32) {
        let pic = &obs.team.picture;
        let dims = pic.dims;
        let pos = obs.agents[i].pos;
        let value = self
            .shared
            .scan_value
            .get(dims.index(pos))
            .copied()
            .unwrap_or(0.0);
        let (mut cells, mut worn) = (0u32, 0u32);
        for c in self.footprint.cells(dims, pos) {
            let k = dims.index(c);
            if !pic.obstacles[k] {
                cells += 1;
                worn += u32::from(pic.scans[k] >= 3);
            }
        }
        let share = if cells == 0 {
            0.0
        } else {
            worn as f32 / cells as f32
        };
        (value * pd as f32, share)
    }

    /// Which of the five actions make sense for agent `i`: moves off the grid or, for a
    /// walker, into an obstacle are masked out.
    pub fn valid_actions(obs: &Observation<'_>, i: usize) -> [bool; Action::COUNT] {
        let a = &obs.agents[i];
        let mut mask = [true; Action::COUNT];
        for d in Direction::ALL {
            let ok = obs
                .map
                .dims
                .step(a.pos, d)
                .is_some_and(|c| a.flying() || obs.map.is_free(c));
            mask[Action::Move(d).index()] = ok;
        }
        mask
    }

    /// The teacher: walk the shortest path to the assigned target and scan there.
    pub fn teacher_action(&mut self, obs: &Observation<'_>, i: usize) -> Action {
        let a = &obs.agents[i];
        match self.target(obs, i) {
            Some(t) if t != a.pos => {
                match self.encoder.first_step(obs.map, a.pos, t, a.flying()).0 {
                    Some(d) => Action::Move(d),
                    None => Action::Scan,
                }
            }
            _ => Action::Scan,
        }
    }
}

/// The index of the best valid action by `q`.
pub fn masked_argmax(q: &[f32], mask: &[bool; Action::COUNT]) -> usize {
    let mut best = (f32::NEG_INFINITY, Action::Scan.index());
    for (k, (&v, &ok)) in q.iter().zip(mask).enumerate() {
        if ok && v > best.0 {
            best = (v, k);
        }
    }
    best.1
}

/// A uniformly drawn valid action (Scan when nothing else is valid; it always is).
pub fn random_valid(rng: &mut impl rand::Rng, mask: &[bool; Action::COUNT]) -> usize {
    use rand::RngExt;
    let valid = mask.iter().filter(|&&m| m).count();
    let mut k = rng.random_range(0..valid.max(1));
    for (i, &m) in mask.iter().enumerate() {
        if m {
            if k == 0 {
                return i;
            }
            k -= 1;
        }
    }
    Action::Scan.index()
}

/// Feeds the layer outputs of `net`'s last single-state forward into an AASQ activity
/// window, without allocating.
pub fn push_activity(
    window: &mut xface_protocol::model::aasq::LayerActivityWindow,
    net: &crate::learner::DuelingNet,
) {
    let mut refs: [&[f32]; 16] = [&[]; 16];
    let mut n = 0;
    for (slot, (_, out)) in refs.iter_mut().zip(net.layer_outputs()) {
        *slot = out;
        n += 1;
    }
    // The window is built from the same spec, so a mismatch cannot happen; if it did, one
    // sample would be skipped.
    let _ = window.push(&refs[..n]);
}
