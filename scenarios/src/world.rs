//! The simulated world: ground truth plus a multi-agent step API.
//!
//! [`World::reset`] builds the map (protocol's [`Map::generate`], the same as the core's) and
//! places survivors from their own seed stream; [`World::step`] advances every agent one tick
//! and returns the tick's events from a buffer reused across steps, so a learner can drive it
//! at full speed without allocating.

use xface_protocol::picture::grid::{Action, Cell, Footprint};
use xface_protocol::picture::map::{Map, MapError};
use xface_protocol::scenario::{AgentKind, Scenario};
use xface_protocol::seed::{self, Stream};

use rand_chacha::ChaCha8Rng;

use crate::sensor::{Reading, Truth};
use crate::truth::WorldTruth;

/// One agent's physical state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AgentState {
    pub kind: AgentKind,
    pub pos: Cell,
    /// Fraction in [0, 1].
    pub battery: f64,
    /// Ticks left of the scan in progress, after the current one.
    pub busy: u32,
    /// False once the battery is empty.
    pub active: bool,
    /// Decisions taken (docs/metrics.md, "agent steps").
    pub steps: u64,
    flying: bool,
    drain_per_tick: f64,
    detection_prob: f64,
}

impl AgentState {
    /// A `kind` agent of `scenario` at `base`, battery full, before its first decision.
    pub fn fresh(scenario: &Scenario, kind: AgentKind, base: Cell) -> Self {
        let k = scenario.kind_params(kind);
        Self {
            kind,
            pos: base,
            battery: 1.0,
            busy: 0,
            active: true,
            steps: 0,
            flying: k.flying,
            drain_per_tick: k.drain_per_hour * (scenario.tick_s() / 3600.0),
            detection_prob: scenario.detection_prob_of(kind),
        }
    }

    /// Whether this agent takes a decision this tick.
    pub fn needs_action(&self) -> bool {
        self.active && self.busy == 0
    }

    pub fn flying(&self) -> bool {
        self.flying
    }

    /// Detection probability of this agent's scans.
    pub fn detection_prob(&self) -> f64 {
        self.detection_prob
    }
}

/// What happened in one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Event {
    /// An agent's scan finished and reported this cell.
    Scan {
        agent: usize,
        cell: Cell,
        detected: bool,
    },
    /// The team confirmed this cell ([`World::confirm`], after `agent`'s scan; true or false
    /// alarm: the team cannot tell, metrics can).
    Confirmed { agent: usize, cell: Cell },
    /// An agent's battery ran out.
    Exhausted { agent: usize },
}

/// The simulated mission.
#[derive(Clone, Debug)]
pub struct World {
    scenario: Scenario,
    /// What the world really is (the nominal model unless the file has `[truth]`).
    world_truth: WorldTruth,
    /// The real detection probability of each agent's scans.
    true_pd: Vec<f64>,
    map: Map,
    truth: Truth,
    footprint: Footprint,
    agents: Vec<AgentState>,
    tick: u32,
    mission_ticks: u32,
    scan_ticks: u32,
    sensing: ChaCha8Rng,
    /// Cells the team confirmed ([`World::confirm`]): a confirmed survivor is found and
    /// sensed no more; the count of true and false ones is what metrics read.
    confirmed: Vec<bool>,
    scanned: Vec<bool>,
    scanned_count: usize,
    /// Tick of each true confirmation, in order.
    true_confirmations: Vec<u32>,
    false_confirmations: u32,
    events: Vec<Event>,
    readings: Vec<Reading>,
}

impl World {
    /// A world for `scenario` (already resolved) as the team believes it, reset with `seed`.
    pub fn new(scenario: Scenario, seed: u64) -> Result<Self, MapError> {
        let truth = WorldTruth::nominal(&scenario);
        Self::with_truth(scenario, truth, seed)
    }

    /// A world whose truth is `world_truth` while the team is told `scenario`.
    pub fn with_truth(
        scenario: Scenario,
        world_truth: WorldTruth,
        seed: u64,
    ) -> Result<Self, MapError> {
        let map = Map::generate(&scenario, seed)?;
        let footprint = Footprint::new(scenario.scan_range);
        let mut world = World {
            truth: Truth::place_with(
                &map,
                scenario.survivors as usize,
                &world_truth.placement,
                seed,
            ),
            world_truth,
            true_pd: Vec::new(),
            map,
            footprint,
            agents: Vec::with_capacity(scenario.agents.len()),
            tick: 0,
            mission_ticks: scenario.mission_ticks(),
            scan_ticks: scenario.scan_ticks(),
            sensing: seed::rng(seed, Stream::Sensing),
            confirmed: Vec::new(),
            scanned: Vec::new(),
            scanned_count: 0,
            true_confirmations: Vec::with_capacity(scenario.survivors as usize),
            false_confirmations: 0,
            events: Vec::with_capacity(256),
            readings: Vec::with_capacity(256),
            scenario,
        };
        world.reset_state(seed);
        Ok(world)
    }

    /// Starts a new episode of the same scenario with `seed`: new map, survivors and sensing.
    pub fn reset(&mut self, seed: u64) -> Result<(), MapError> {
        self.map = Map::generate(&self.scenario, seed)?;
        self.truth = Truth::place_with(
            &self.map,
            self.scenario.survivors as usize,
            &self.world_truth.placement,
            seed,
        );
        self.reset_state(seed);
        Ok(())
    }

    fn reset_state(&mut self, seed: u64) {
        let cells = self.map.dims.cells();
        self.sensing = seed::rng(seed, Stream::Sensing);
        self.tick = 0;
        self.confirmed.clear();
        self.confirmed.resize(cells, false);
        self.scanned.clear();
        self.scanned.resize(cells, false);
        self.scanned_count = 0;
        self.true_confirmations.clear();
        self.false_confirmations = 0;
        self.events.clear();
        self.agents.clear();
        self.true_pd.clear();
        for &kind in &self.scenario.agents {
            self.agents
                .push(AgentState::fresh(&self.scenario, kind, self.map.base));
            self.true_pd.push(self.world_truth.detection_prob_of(kind));
        }
    }

    /// Moves agent `i` to `starts[i]` before the mission starts (two teams entering from two
    /// bases); cells off the map or blocked are ignored, as are moves after the first tick.
    pub fn place_agents(&mut self, starts: &[Cell]) {
        if self.tick > 0 {
            return;
        }
        for (a, &c) in self.agents.iter_mut().zip(starts) {
            if self.map.dims.contains(c) && !self.map.obstacles[self.map.dims.index(c)] {
                a.pos = c;
            }
        }
    }

    /// Advances one tick. `actions[i]` is agent i's decision; it is ignored for agents that are
    /// busy scanning or out of battery ([`AgentState::needs_action`]). Missing entries count
    /// as `Scan`.
    pub fn step(&mut self, actions: &[Action]) -> &[Event] {
        self.events.clear();
        let dims = self.map.dims;
        for i in 0..self.agents.len() {
            let a = self.agents[i];
            if !a.active {
                continue;
            }
            let mut finished_scan = false;
            if a.busy > 0 {
                self.agents[i].busy -= 1;
                finished_scan = self.agents[i].busy == 0;
            } else {
                self.agents[i].steps += 1;
                match actions.get(i).copied().unwrap_or(Action::Scan) {
                    Action::Move(dir) => {
                        if let Some(to) = dims.step(a.pos, dir)
                            && (a.flying || self.map.is_free(to))
                        {
                            self.agents[i].pos = to;
                        }
                    }
                    Action::Scan => {
                        self.agents[i].busy = self.scan_ticks - 1;
                        finished_scan = self.scan_ticks == 1;
                    }
                }
            }
            if finished_scan {
                self.finish_scan(i);
            }
            let agent = &mut self.agents[i];
            agent.battery -= agent.drain_per_tick;
            if agent.battery <= 0.0 {
                agent.battery = 0.0;
                agent.active = false;
                agent.busy = 0;
                self.events.push(Event::Exhausted { agent: i });
            }
        }
        self.tick += 1;
        &self.events
    }

    fn finish_scan(&mut self, i: usize) {
        let a = self.agents[i];
        let dims = self.map.dims;
        self.readings.clear();
        self.truth.scan_into(
            &self.map,
            &self.footprint,
            a.pos,
            self.true_pd[i],
            self.world_truth.false_alarm_prob,
            &self.confirmed,
            &mut self.sensing,
            &mut self.readings,
        );
        for r in &self.readings {
            let ci = dims.index(r.cell);
            if !self.scanned[ci] {
                self.scanned[ci] = true;
                self.scanned_count += 1;
            }
            self.events.push(Event::Scan {
                agent: i,
                cell: r.cell,
                detected: r.detected,
            });
        }
    }

    /// The team confirms `cell` after `agent`'s scan of this tick (its rule, on its own
    /// belief: the world only counts whether a survivor was there). A confirmed survivor is
    /// found: it is sensed no more and counts in the detection curve at this tick; an empty
    /// cell counts as a false confirmation. Adds an [`Event::Confirmed`] to the tick's events;
    /// `false` (and nothing recorded) for a cell off the map, blocked, or already confirmed.
    pub fn confirm(&mut self, agent: usize, cell: Cell) -> bool {
        let dims = self.map.dims;
        if !dims.contains(cell) {
            return false;
        }
        let ci = dims.index(cell);
        if self.map.obstacles[ci] || self.confirmed[ci] {
            return false;
        }
        self.confirmed[ci] = true;
        // The tick is already counted by `step`: the confirmation belongs to the tick that
        // just ended, as the scan that made it.
        let tick = self.tick.saturating_sub(1);
        if self.truth.has_survivor(ci) {
            self.true_confirmations.push(tick);
        } else {
            self.false_confirmations += 1;
        }
        self.events.push(Event::Confirmed { agent, cell });
        true
    }

    /// The events of the last tick.
    pub fn events(&self) -> &[Event] {
        &self.events
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    pub fn map(&self) -> &Map {
        &self.map
    }

    pub fn agents(&self) -> &[AgentState] {
        &self.agents
    }

    /// Ticks elapsed.
    pub fn tick(&self) -> u32 {
        self.tick
    }

    pub fn mission_ticks(&self) -> u32 {
        self.mission_ticks
    }

    /// Mission time is over.
    pub fn done(&self) -> bool {
        self.tick >= self.mission_ticks
    }

    /// No agent can act: nothing can change any more. A mission whose survivors are all
    /// found goes on (the team cannot know it, and keeps searching: its false confirmations
    /// count to the mission's end).
    pub fn settled(&self) -> bool {
        self.agents.iter().all(|a| !a.active)
    }

    /// Every survivor is confirmed: what training may stop an episode on (the detection curve
    /// is flat from there); evaluation plays on ([`World::settled`]).
    pub fn all_found(&self) -> bool {
        self.true_confirmations.len() == self.truth.count()
    }

    pub fn footprint(&self) -> &Footprint {
        &self.footprint
    }

    /// Ticks of each true confirmation, in order (metrics input).
    pub fn confirmation_ticks(&self) -> &[u32] {
        &self.true_confirmations
    }

    pub fn false_confirmations(&self) -> u32 {
        self.false_confirmations
    }

    pub fn survivors_total(&self) -> usize {
        self.truth.count()
    }

    /// Share of free cells scanned at least once.
    pub fn coverage(&self) -> f64 {
        self.scanned_count as f64 / self.map.free_count().max(1) as f64
    }

    /// Ground truth, for tests and for building a per-agent [`crate::sensor::SimSensor`].
    pub fn truth(&self) -> &Truth {
        &self.truth
    }

    /// The world's real sensor values and placement.
    pub fn world_truth(&self) -> &WorldTruth {
        &self.world_truth
    }

    pub fn is_confirmed(&self, cell: Cell) -> bool {
        self.confirmed[self.map.dims.index(cell)]
    }
}
