//! [`SearchEnv`]: one mission as an environment, and its settings (the module docs of
//! [`super`] say what it observes, rewards and ends on).

use std::sync::Arc;

use thiserror::Error;
use xface_protocol::picture::grid::{Action, Cell, Direction};
use xface_protocol::picture::map::Map;
use xface_protocol::scenario::Scenario;
use xface_protocol::seed;

use crate::knowledge::{Observation, TeamKnowledge};
use crate::policy::MissionStart;
use crate::truth::WorldFile;
use crate::world::{Event, World};

use super::features::Features;

/// Why an environment could not be built or stepped.
#[derive(Debug, Error)]
pub enum EnvError {
    #[error("scenario {file}: {reason}")]
    Scenario { file: String, reason: String },
    #[error("{0}")]
    Config(String),
    #[error("action {value} of agent {agent} is not one of 0..5 (N, E, S, W, Scan)")]
    Action { agent: usize, value: i64 },
    #[error("expected {expected} actions, got {got}")]
    ActionCount { expected: usize, got: usize },
}

/// Reward weights (module docs, "Reward"); the defaults are the shipped learner's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RewardWeights {
    pub confirm: f32,
    pub detect: f32,
    pub expected: f32,
    pub revisit: f32,
    pub time: f32,
    pub bump: f32,
}

impl Default for RewardWeights {
    fn default() -> Self {
        Self {
            confirm: 10.0,
            detect: 2.0,
            expected: 4.0,
            revisit: 0.5,
            time: 0.05,
            bump: 0.5,
        }
    }
}

/// How observations and episodes are shaped.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnvConfig {
    /// Side of the local view, odd, 1..=31.
    pub window: u16,
    /// Blocks per side of the coarse map, 1..=16.
    pub coarse: u16,
    /// Ticks after which an episode is truncated, if sooner than the mission's end.
    pub max_cycles: Option<u32>,
    pub reward: RewardWeights,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            window: 5,
            coarse: 4,
            max_cycles: None,
            reward: RewardWeights::default(),
        }
    }
}

impl EnvConfig {
    pub fn validate(&self) -> Result<(), EnvError> {
        if self.window % 2 == 0 || !(1..=31).contains(&self.window) {
            return Err(EnvError::Config(format!(
                "window must be odd, 1 to 31, got {}",
                self.window
            )));
        }
        if !(1..=16).contains(&self.coarse) {
            return Err(EnvError::Config(format!(
                "coarse must be 1 to 16, got {}",
                self.coarse
            )));
        }
        if self.max_cycles == Some(0) {
            return Err(EnvError::Config("max_cycles must be at least 1".into()));
        }
        Ok(())
    }

    /// Values in one agent's observation.
    pub fn obs_len(&self) -> usize {
        Features::obs_len(usize::from(self.window), usize::from(self.coarse))
    }
}

/// The scalars' scales of one mission, computed once at its reset.
#[derive(Clone, Copy, Debug, Default)]
struct Scales {
    per_tick: f32,
    per_scan_tick: f32,
    per_column: f32,
    per_row: f32,
    per_survivor: f32,
}

impl Scales {
    fn of(world: &World) -> Self {
        let s = world.scenario();
        let dims = world.map().dims;
        Self {
            per_tick: 1.0 / world.mission_ticks().max(1) as f32,
            per_scan_tick: 1.0 / s.scan_ticks().max(1) as f32,
            per_column: 1.0 / f32::from(dims.width.saturating_sub(1).max(1)),
            per_row: 1.0 / f32::from(dims.height.saturating_sub(1).max(1)),
            per_survivor: (1.0 / s.expected_survivors.max(1.0)) as f32,
        }
    }
}

/// How a step ended its episode.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StepEnd {
    pub terminated: bool,
    pub truncated: bool,
}

impl StepEnd {
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// One mission as an environment (module docs).
#[derive(Clone, Debug)]
pub struct SearchEnv {
    file: Arc<WorldFile>,
    label: String,
    config: EnvConfig,
    pub(super) world: World,
    team: TeamKnowledge,
    pub(super) features: Features,
    /// The seed the next seedless reset counts from, and that count.
    base_seed: u64,
    episode: u64,
    episode_seed: u64,
    cycles: u32,
    end: StepEnd,
    pub(super) actions: Vec<Action>,
    before: Vec<Cell>,
    deciding: Vec<bool>,
    expected: Vec<f32>,
    worn: Vec<u32>,
    scanned: Vec<u32>,
    /// The cells this tick's scans read, each with its heat before them.
    heat_before: Vec<(Cell, f64)>,
    scales: Scales,
}

impl SearchEnv {
    /// An environment for the scenario file `file` (named `label` in errors), reset with
    /// mission `seed`.
    pub fn new(
        file: Arc<WorldFile>,
        label: &str,
        config: EnvConfig,
        seed: u64,
    ) -> Result<Self, EnvError> {
        config.validate()?;
        let fixed = |p: xface_protocol::scenario::Param<u32>| {
            let (a, b) = p.bounds();
            a == b
        };
        let counts = &file.scenario.agents;
        if !(fixed(counts.responder) && fixed(counts.drone) && fixed(counts.robot)) {
            return Err(EnvError::Scenario {
                file: label.to_owned(),
                reason: "an environment needs fixed agent counts; [agents] has a range".into(),
            });
        }
        let (scenario, truth) = file.resolve_seeded(seed);
        if scenario.agents.is_empty() {
            return Err(EnvError::Scenario {
                file: label.to_owned(),
                reason: "the scenario has no agents".into(),
            });
        }
        let world = World::with_truth(scenario, truth, seed).map_err(|e| EnvError::Scenario {
            file: label.to_owned(),
            reason: e.to_string(),
        })?;
        let team = TeamKnowledge::new(world.scenario(), world.map());
        let n = world.agents().len();
        let mut env = Self {
            file,
            label: label.to_owned(),
            features: Features::new(usize::from(config.window), usize::from(config.coarse)),
            config,
            world,
            team,
            base_seed: seed,
            episode: 0,
            episode_seed: seed,
            cycles: 0,
            end: StepEnd::default(),
            actions: vec![Action::Scan; n],
            before: vec![Cell::new(0, 0); n],
            deciding: vec![false; n],
            expected: vec![0.0; n],
            worn: vec![0; n],
            scanned: vec![0; n],
            heat_before: Vec::with_capacity(64),
            scales: Scales::default(),
        };
        env.rebuild_features();
        Ok(env)
    }

    /// Starts a new episode: with `Some(seed)` the mission of that seed (and later seedless
    /// resets count from it), with `None` the next mission after the last seeded one
    /// (`seed::derive(seed, k)` for the k-th).
    pub fn reset(&mut self, seed: Option<u64>) -> Result<(), EnvError> {
        let mission = match seed {
            Some(s) => {
                self.base_seed = s;
                self.episode = 0;
                s
            }
            None => {
                self.episode += 1;
                seed::derive(self.base_seed, self.episode)
            }
        };
        self.reset_mission(mission)
    }

    fn reset_mission(&mut self, mission: u64) -> Result<(), EnvError> {
        let (scenario, truth) = self.file.resolve_seeded(mission);
        if scenario.agents.len() != self.actions.len() {
            return Err(EnvError::Scenario {
                file: self.label.clone(),
                reason: "the agent count changed between missions".into(),
            });
        }
        self.world =
            World::with_truth(scenario, truth, mission).map_err(|e| EnvError::Scenario {
                file: self.label.clone(),
                reason: e.to_string(),
            })?;
        self.team = TeamKnowledge::new(self.world.scenario(), self.world.map());
        self.episode_seed = mission;
        self.cycles = 0;
        self.end = StepEnd::default();
        self.rebuild_features();
        Ok(())
    }

    fn rebuild_features(&mut self) {
        let prior = self.world.scenario().prior();
        self.scales = Scales::of(&self.world);
        self.features.rebuild(
            &self.team.picture,
            prior,
            self.world.agents().iter().map(|a| a.pos),
        );
        self.features.refresh_coarse();
    }

    /// Advances one tick with `actions[i]` (an index into [`Action::ALL`]) for agent `i`,
    /// writing each agent's reward into `rewards`. Stepping an ended episode is allowed and
    /// changes nothing but the time (the wrappers reset first).
    pub fn step(&mut self, actions: &[u8], rewards: &mut [f32]) -> Result<StepEnd, EnvError> {
        let n = self.actions.len();
        if actions.len() != n || rewards.len() != n {
            return Err(EnvError::ActionCount {
                expected: n,
                got: actions.len(),
            });
        }
        for (i, (&a, slot)) in actions.iter().zip(&mut self.actions).enumerate() {
            *slot = Action::from_index(usize::from(a)).ok_or(EnvError::Action {
                agent: i,
                value: i64::from(a),
            })?;
        }
        Ok(self.step_checked(rewards))
    }

    /// [`SearchEnv::step`] with `self.actions` already set.
    pub(super) fn step_checked(&mut self, rewards: &mut [f32]) -> StepEnd {
        let w = self.config.reward;
        for (i, a) in self.world.agents().iter().enumerate() {
            self.before[i] = a.pos;
            rewards[i] = if a.active { -w.time } else { 0.0 };
            self.expected[i] = 0.0;
            self.worn[i] = 0;
            self.scanned[i] = 0;
        }
        for (d, a) in self.deciding.iter_mut().zip(self.world.agents()) {
            *d = a.needs_action();
        }
        self.world.step(&self.actions);
        // The scan terms, judged on the picture before this tick's scans are folded in.
        let pic = &self.team.picture;
        self.heat_before.clear();
        let (mut scanners, mut last) = (0, usize::MAX);
        for e in self.world.events() {
            if let Event::Scan {
                agent,
                cell,
                detected,
            } = *e
            {
                // One scan lists each cell once; its readings come together.
                if agent != last {
                    scanners += 1;
                    last = agent;
                }
                let k = pic.dims.index(cell);
                self.heat_before.push((cell, pic.heat[k]));
                if pic.confirmed[k] {
                    continue;
                }
                let pd = self.team.detection_prob(&self.world.agents()[agent]);
                self.expected[agent] += (pic.heat[k] * pd) as f32;
                self.scanned[agent] += 1;
                // Three scans or more, as the shipped learner counts worn ground.
                self.worn[agent] += u32::from(pic.scans[k] >= 3);
                if detected {
                    rewards[agent] += w.detect;
                }
            }
        }
        if scanners > 1 {
            // Two scans of one cell in a tick: its heat before the tick, once (both entries
            // hold the same value, read before any scan was folded in).
            self.heat_before.sort_unstable_by_key(|&(c, _)| c);
            self.heat_before.dedup_by_key(|&mut (c, _)| c);
        }
        self.team.absorb(self.world.events(), self.world.agents());
        for &(agent, cell) in self.team.confirmed_now() {
            if self.world.confirm(agent, cell) {
                rewards[agent] += w.confirm;
            }
        }
        for (i, reward) in rewards.iter_mut().enumerate() {
            if self.scanned[i] > 0 {
                *reward += w.expected * self.expected[i]
                    - w.revisit * self.worn[i] as f32 / self.scanned[i] as f32;
            }
            let now = self.world.agents()[i].pos;
            if now != self.before[i] {
                self.features.leave(self.before[i]);
                self.features.enter(now);
            } else if self.deciding[i] && matches!(self.actions[i], Action::Move(_)) {
                *reward -= w.bump;
            }
        }
        let pic = &self.team.picture;
        for &(cell, before) in &self.heat_before {
            self.features.changed(pic, cell, before);
        }
        self.features.refresh_coarse();
        self.cycles += 1;
        let terminated = self.world.all_found() || self.world.settled();
        let truncated = !terminated
            && (self.world.done() || self.config.max_cycles.is_some_and(|m| self.cycles >= m));
        self.end = StepEnd {
            terminated,
            truncated,
        };
        self.end
    }

    /// Writes agent `i`'s observation (module docs) into `out` ([`EnvConfig::obs_len`]).
    pub fn write_observation(&self, i: usize, out: &mut [f32]) {
        let a = &self.world.agents()[i];
        self.features.write_views(a.pos, out);
        let s = &mut out[self.features.views_len()..];
        let k = &self.scales;
        s[0] = a.battery as f32;
        s[1] = 1.0 - self.world.tick() as f32 * k.per_tick;
        s[2] = a.busy as f32 * k.per_scan_tick;
        s[3] = f32::from(u8::from(a.flying()));
        s[4] = f32::from(a.pos.x) * k.per_column;
        s[5] = f32::from(a.pos.y) * k.per_row;
        s[6] = self.team.picture.coverage() as f32;
        s[7] = (self.team.picture.confirmed_count() as f32 * k.per_survivor).min(1.0);
    }

    /// Writes agent `i`'s action mask (module docs) into `out` (5 values, 0 or 1).
    pub fn write_mask(&self, i: usize, out: &mut [i8]) {
        let a = &self.world.agents()[i];
        if !a.needs_action() {
            out[..4].fill(0);
            out[4] = 1;
            return;
        }
        for d in Direction::ALL {
            let (dx, dy) = d.delta();
            let (x, y) = (i32::from(a.pos.x) + dx, i32::from(a.pos.y) + dy);
            let on_map = x >= 0
                && y >= 0
                && x < i32::from(self.world.map().dims.width)
                && y < i32::from(self.world.map().dims.height);
            let ok = on_map && (a.flying() || !self.features.blocked_at(x, y));
            out[Action::Move(d).index()] = i8::from(ok);
        }
        out[4] = 1;
    }

    /// What a policy sees now: the team's knowledge and the agents' states.
    pub fn observation(&self) -> Observation<'_> {
        Observation {
            tick: self.world.tick(),
            mission_ticks: self.world.mission_ticks(),
            map: self.world.map(),
            agents: self.world.agents(),
            team: &self.team,
        }
    }

    /// What a policy is told at the episode's start (its seed as `episode::play` derives it).
    pub fn mission_start(&self) -> MissionStart<'_> {
        MissionStart {
            scenario: self.world.scenario(),
            map: self.world.map(),
            seed: seed::derive(self.episode_seed, 0x5eed),
        }
    }

    /// The events of the last tick (for a policy's `absorb`).
    pub fn events(&self) -> &[Event] {
        self.world.events()
    }

    /// The world's metrics of this episode so far (as `xface-eval` reports a mission).
    pub fn metrics(&self) -> crate::metrics::Metrics {
        crate::episode::metrics_of(&self.world)
    }

    pub fn n_agents(&self) -> usize {
        self.actions.len()
    }

    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    /// Truncates episodes after `max_cycles` ticks from now on (PettingZoo's API test sets it
    /// on a built env).
    pub fn set_max_cycles(&mut self, max_cycles: Option<u32>) -> Result<(), EnvError> {
        let config = EnvConfig {
            max_cycles,
            ..self.config
        };
        config.validate()?;
        self.config = config;
        Ok(())
    }

    pub fn scenario(&self) -> &Scenario {
        self.world.scenario()
    }

    pub fn map(&self) -> &Map {
        self.world.map()
    }

    pub fn team(&self) -> &TeamKnowledge {
        &self.team
    }

    /// Ticks of this episode so far.
    pub fn cycles(&self) -> u32 {
        self.cycles
    }

    /// The mission seed of this episode.
    pub fn episode_seed(&self) -> u64 {
        self.episode_seed
    }

    /// How the last step ended the episode.
    pub fn end(&self) -> StepEnd {
        self.end
    }

    pub fn agents(&self) -> &[crate::world::AgentState] {
        self.world.agents()
    }

    /// Agent names by kind and index: `responder_0`, `drone_4`, ...
    pub fn agent_names(&self) -> Vec<String> {
        self.world
            .agents()
            .iter()
            .enumerate()
            .map(|(i, a)| format!("{}_{i}", a.kind.as_str()))
            .collect()
    }
}
