//! The mission state: map, heatmap, scans, confirmations, agents and sectors.
//!
//! # The heatmap is the belief's posterior: [`xface_protocol::picture::belief`]
//!
//! The mission keeps an adaptive [`Belief`] (sensor calibrated online by EM, survivor prior
//! from the model given to [`Mission::new`], `--prior`). The picture starts at that prior,
//! scans are folded with [`Belief::apply`], and [`Belief::maybe_refit`] runs once per applied
//! report. A refit may move any cell's heat: every free unconfirmed cell that moved from what
//! agents were last sent by more than max([`REFIT_REL`] of it, [`REFIT_ABS`]) is logged at the
//! report's version like a scanned cell. Belief and sent heat are in the snapshot (pure folds).
//!
//! # Sectors and targets: [`xface_protocol::picture::assign`]
//!
//! The core computes assignments with the same [`Assigner`] that offline training and
//! evaluation use (`agent-client/src/search/brain.rs`), so a model trained in simulation sees
//! the same sector and target inputs in the field. See the `protocol::assign` docs for the
//! algorithms and their cost; in short:
//!
//! - **Sectors** (`Assigner::allocate`): mass-balanced k-means regions over the open cells,
//!   matched to agents by walking distance and balanced to each agent's performance share,
//!   `O(k N)` per pass (about a millisecond for 40x40 with 8 agents). Recomputed on a join, on
//!   a loss (the sweep), when a lost agent reports again, and on the periodic sweep when new
//!   scans arrived since the last allocation ([`MissionConfig::sector_period_ms`]); never per
//!   report. Each agent's sector cell list is cached at allocation time.
//! - **Seats**: `Seat { id, position, flying, perf, pd }` with `flying` from the agent kind,
//!   `pd = belief.pd(kind)` (calibrated) and `perf = battery * comm_success_rate` floored at
//!   0.05. (Offline, `Brain` uses the battery alone: the simulated link is not measured
//!   there; the core measures the real one, so it uses it.)
//! - **Targets** (`Assigner::next_target`): the cell with the most expected detections per
//!   tick of travel plus scan, own-sector cells favoured (`AssignConfig::sector_preference`,
//!   the offline default), de-conflicted by claimed footprints; `O(N)` plus footprint sums
//!   near changed cells and a BFS that stops early (cost in the `protocol::assign` docs). The rule is the offline one: an agent keeps its target
//!   until it sends a report with a completed scan (non-empty `scans`) or its target is
//!   confirmed; only then is `next_target` run. Replays change nothing. Targets are derived
//!   state (not journaled): after a restart every agent gets a fresh one on its next answer.
//!
//! # Changes in answers
//!
//! Every answer lists the cells changed after the agent's known version. A change log (cells
//! in the order of their last change) makes that `O(changes)` rather than `O(N)`, and the list
//! is bounded by [`MissionConfig::max_changes`] (cut at a version boundary): when cut, the
//! answer says `truncated` and `changes_through`, and the agent's default known version
//! advances only that far, so the next answers page through the rest.
//!
//! Pure state with no IO: [`Mission`] folds journal records ([`crate::store::Record`]) in order,
//! so replaying the journal after a restart rebuilds exactly the acknowledged state. Wall-clock
//! time enters only through the `at_ms` stamp carried by each record and the `now_ms` handed to
//! [`Mission::sweep`].

use std::collections::{BTreeMap, BTreeSet};

use serde::{Deserialize, Serialize};
use xface_protocol::picture::assign::{AssignConfig, Assigner, Seat};
use xface_protocol::picture::belief::{Belief, BeliefConfig, CellCounts, FEATURES, PriorModel};
use xface_protocol::picture::grid::Cell;
use xface_protocol::picture::map::Map;
use xface_protocol::picture::{Picture, ScanEffect};
use xface_protocol::scenario::{AgentKind, Scenario};
use xface_protocol::wire::{PENDING_FIND_POSTERIOR, sector_fingerprint};

use crate::operation::exchange::{
    Activity, Actor, AgentReport, CellState, ConfirmedCell, FindStatus, Finding, Held, JoinAnswer,
    Joining, LogEntry, ReportAnswer, SensorReading, Tasking, Verdict, VerdictAnswer, VerdictOrder,
    VerdictRecord,
};
use crate::operation::federation::RegionMerge;

/// Tunables of the mission state.
#[derive(Clone, Debug)]
pub struct MissionConfig {
    /// An agent not heard from for this long is lost and its sector redistributed.
    pub agent_timeout_ms: u64,
    /// A cell whose P(survivor) fell below `exhausted_ratio * prior` leaves the sectors.
    pub exhausted_ratio: f64,
    /// Sectors are recomputed at most this often on the periodic sweep (and always on join and
    /// loss).
    pub sector_period_ms: u64,
    /// Most changed cells one answer lists (more are paged, see the module docs). An answer
    /// may exceed it by the cells of one report, since it is cut at version boundaries only
    /// (a report that triggered a refit may carry up to every free cell).
    pub max_changes: usize,
}

impl Default for MissionConfig {
    fn default() -> Self {
        Self {
            agent_timeout_ms: 30_000,
            exhausted_ratio: 0.05,
            sector_period_ms: 5_000,
            max_changes: DEFAULT_MAX_CHANGES,
        }
    }
}

/// Default of [`MissionConfig::max_changes`]: about 40 kB of JSON.
pub const DEFAULT_MAX_CHANGES: usize = 512;

/// A refit re-sends a cell whose heat moved by more than this share of what agents hold...
pub const REFIT_REL: f64 = 0.10;
/// ...and by more than this much.
pub const REFIT_ABS: f64 = 1e-3;

/// Whether a refit moved a cell's heat from `sent` to `now` enough to send it again.
fn moved(now: f64, sent: f64) -> bool {
    (now - sent).abs() > (REFIT_REL * sent.abs()).max(REFIT_ABS)
}

/// One agent as the core knows it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgentRecord {
    pub id: u32,
    pub kind: AgentKind,
    pub position: Cell,
    pub battery: f64,
    pub step: u64,
    /// Highest applied report seq (0 = none).
    pub last_seq: u64,
    /// First applied seq, for the communication success rate.
    pub first_seq: u64,
    /// Reports applied.
    pub reports: u64,
    /// Replays received (a lost answer costs one).
    pub duplicates: u64,
    /// Scans in applied reports, ignored ones included (a cell confirmed meanwhile): what
    /// the agent holds as acknowledged.
    #[serde(default)]
    pub scans_received: u64,
    /// Of those, the scans that changed the picture.
    #[serde(default)]
    pub scans_applied: u64,
    /// Unix ms of the last record from this agent.
    pub last_seen_ms: u64,
    pub active: bool,
    /// The map version of the core's last answer to this agent.
    pub synced_version: u64,
}

impl AgentRecord {
    /// Applied reports over the reports the agent numbered plus replays: seq gaps (reports
    /// that never arrived) and replays (answers that never arrived) both lower it.
    pub fn comm_success_rate(&self) -> f64 {
        if self.reports == 0 {
            return 1.0;
        }
        let numbered = self.last_seq.saturating_sub(self.first_seq) + 1;
        let tried = numbered.saturating_add(self.duplicates);
        (self.reports as f64 / tried as f64).clamp(0.0, 1.0)
    }
}

/// One agent's sector: its cells in row-major order and their [`sector_fingerprint`].
#[derive(Clone, Debug)]
struct Sector {
    cells: Vec<Cell>,
    fingerprint: u64,
}

/// Why a write was refused by the state (the HTTP layer maps these to 4xx).
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum MissionError {
    #[error("agent {0} has not joined")]
    UnknownAgent(u32),
}

/// Why the mission refused a person's word (a verdict, a blocked cell).
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum WordError {
    /// A verdict on a cell that is no find: nobody detected it and nobody judged it.
    #[error("cell ({}, {}) is not a find: no agent detected anyone there", .0.x, .0.y)]
    NotAFind(Cell),
    /// A verdict against a verified find: someone was found there, for good.
    #[error("cell ({}, {}) was verified: a verification is final", .0.x, .0.y)]
    VerifiedIsFinal(Cell),
    /// A cell that cannot hold anyone: off the grid or an obstacle.
    #[error("cell ({}, {}) is not a free cell of this map", .0.x, .0.y)]
    NotFree(Cell),
}

/// What applying a report did.
#[derive(Debug)]
pub struct ReportOutcome {
    /// The report's number.
    pub seq: u64,
    pub duplicate: bool,
    pub scans_applied: u64,
    pub confirmed: Vec<Cell>,
}

/// The persisted part of the mission (a snapshot).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MissionSnapshot {
    /// Its heat is the belief's posterior.
    pub picture: Picture,
    /// Sensor estimates, survivor prior and per-kind scan counts.
    pub belief: Belief,
    /// Per cell, its heat as of its last change-log entry (for an unlogged cell, the initial
    /// prior): what agents were last sent, which refits compare with.
    pub sent_heat: Vec<f64>,
    pub changed_at: Vec<u64>,
    pub version: u64,
    pub agents: BTreeMap<u32, AgentRecord>,
    pub confirmations: Vec<ConfirmedCell>,
    pub pending_agents: BTreeMap<u32, Vec<u32>>,
    /// Per cell with a positive of this team's agents, the mission time of the first one:
    /// the cells `/status` lists as finds.
    pub first_positive_s: BTreeMap<u32, f64>,
    pub reports_total: u64,
    pub scans_total: u64,
    pub max_step: u64,
    /// Where each agent has been, for the live views and exports.
    pub tracks: BTreeMap<u32, Track>,
    /// The last region merge of the teams' priors set as the belief's anchor (`--nats`):
    /// beside the belief it changed, so a snapshot holds both or neither.
    pub region_prior: Option<RegionMerge>,
    /// People's verdicts by cell (row-major index): the commander's, and responders' finds.
    pub verdicts: BTreeMap<u32, VerdictRecord>,
    /// Cells a responder could not reach: left out of planning, shown on the map.
    pub blocked: BTreeSet<u32>,
    /// The activity log (ICS 214), oldest first; assignments thinned past
    /// [`MAX_LOG_ENTRIES`] (counted in `log_thinned`), nothing else ever dropped.
    pub log: Vec<LogEntry>,
    pub log_thinned: u64,
}

/// Past this many log entries, the oldest assignments are dropped (finds, verdicts and blocked
/// cells never are): a field mission assigns a few targets an hour per responder, a simulated
/// one thousands a minute.
pub const MAX_LOG_ENTRIES: usize = 50_000;

/// Most points kept per agent track; past it the older half is thinned to every other point,
/// so a track of any length stays within this bound and keeps its shape.
pub const MAX_TRACK_POINTS: usize = 2048;

/// One point of an agent's track: where it was at a mission time.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrackPoint {
    /// Mission time (s) from the report's step.
    pub t_s: f64,
    pub cell: Cell,
}

/// Where one agent has been: a point at each move (a cell change), thinned past
/// [`MAX_TRACK_POINTS`].
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Track {
    pub points: Vec<TrackPoint>,
}

impl Track {
    /// Records a position; a report that did not move adds nothing.
    pub fn push(&mut self, t_s: f64, cell: Cell) {
        if self.points.last().is_some_and(|p| p.cell == cell) {
            return;
        }
        if self.points.len() >= MAX_TRACK_POINTS {
            let half = self.points.len() / 2;
            let mut i = 0;
            self.points.retain(|_| {
                i += 1;
                i > half || i % 2 == 1
            });
        }
        self.points.push(TrackPoint { t_s, cell });
    }
}

/// The whole mission picture on the core.
#[derive(Debug)]
pub struct Mission {
    pub scenario: Scenario,
    pub map: Map,
    pub config: MissionConfig,
    state: MissionSnapshot,
    /// Sectors (owner per cell) and claimed targets. Derived, never persisted.
    assigner: Assigner,
    /// Each agent's sector, cached at allocation.
    sectors: BTreeMap<u32, Sector>,
    /// Agents due a new target (completed a scan or (re)joined since their last answer).
    needs_target: BTreeSet<u32>,
    /// `(version, cell index)` in the order of the cells' last changes; entries superseded by a
    /// later change of the same cell are skipped on read and dropped on compaction.
    change_log: Vec<(u64, u32)>,
    sector_version: u64,
    sectors_at_ms: u64,
    sectors_at_version: u64,
    /// Other teams' agents (`crate::teams`), seated in the allocation under ids from
    /// [`REMOTE_SEAT_BASE`] so that this team's sectors leave them their share of the ground.
    remote_seats: Vec<Seat>,
    /// Their targets, by the same index.
    remote_targets: Vec<Option<Cell>>,
    /// Targets given since the writer last took them ([`Mission::take_assigned`]): it
    /// journals each and logs it through [`Mission::log_assignment`], as replay does.
    assigned: Vec<(u32, Option<Cell>)>,
    /// Whether the set of remote seats changed since the last allocation.
    remote_seats_changed: bool,
    /// The assigner's owners with remote seats shown as `-1` (what `/coverage` and the views
    /// publish: this team's sectors only).
    public_owner: Vec<i64>,
}

/// Remote seats take ids from here up (agent ids of a core are far below: it holds at most
/// [`crate::teams`]' limit of agents, and ids come from its scenario).
pub const REMOTE_SEAT_BASE: u32 = 1 << 31;

impl Mission {
    /// A fresh mission whose belief starts from the survivor prior `prior`
    /// ([`PriorModel::default`]: uniform).
    pub fn new(scenario: Scenario, map: Map, prior: &PriorModel, config: MissionConfig) -> Self {
        let belief = Belief::adaptive(&scenario, &map, prior, BeliefConfig::default());
        let picture = belief.picture(&map, scenario.confirm_rule());
        let n = map.dims.cells();
        let state = MissionSnapshot {
            sent_heat: picture.heat.clone(),
            picture,
            belief,
            changed_at: vec![0; n],
            version: 0,
            agents: BTreeMap::new(),
            confirmations: Vec::new(),
            pending_agents: BTreeMap::new(),
            first_positive_s: BTreeMap::new(),
            reports_total: 0,
            scans_total: 0,
            max_step: 0,
            tracks: BTreeMap::new(),
            region_prior: None,
            verdicts: BTreeMap::new(),
            blocked: BTreeSet::new(),
            log: Vec::new(),
            log_thinned: 0,
        };
        let assigner = Self::new_assigner(&scenario, &map, &config);
        Self {
            scenario,
            map,
            config,
            state,
            assigner,
            sectors: BTreeMap::new(),
            needs_target: BTreeSet::new(),
            change_log: Vec::new(),
            sector_version: 0,
            sectors_at_ms: 0,
            sectors_at_version: 0,
            remote_seats: Vec::new(),
            remote_targets: Vec::new(),
            assigned: Vec::new(),
            remote_seats_changed: false,
            public_owner: vec![-1; n],
        }
    }

    fn new_assigner(scenario: &Scenario, map: &Map, config: &MissionConfig) -> Assigner {
        Assigner::new(
            map,
            scenario.prior(),
            scenario.scan_range,
            scenario.scan_ticks(),
            // The offline defaults (what training uses), but the configured exhaustion.
            AssignConfig {
                exhausted_ratio: config.exhausted_ratio,
                ..AssignConfig::default()
            },
        )
    }

    /// Replaces the state with a snapshot; `false` when it does not fit this map.
    pub fn restore(&mut self, snap: MissionSnapshot) -> bool {
        let n = self.map.dims.cells();
        let fits = snap.picture.dims == self.map.dims
            && snap.picture.obstacles == self.map.obstacles
            && snap.changed_at.len() == n
            && snap.sent_heat.len() == n
            && snap.belief.free().len() == n
            && snap
                .belief
                .free()
                .iter()
                .zip(&self.map.obstacles)
                .all(|(&f, &o)| f != o);
        if fits {
            self.state = snap;
            self.assigner = Self::new_assigner(&self.scenario, &self.map, &self.config);
            for &i in &self.state.blocked {
                self.assigner
                    .block(&self.map, self.map.dims.cell(i as usize));
            }
            self.sectors.clear();
            self.public_owner = vec![-1; n];
            self.needs_target.clear();
            let mut log: Vec<(u64, u32)> = (0..n)
                .filter(|&i| self.state.changed_at[i] > 0)
                .map(|i| (self.state.changed_at[i], i as u32))
                .collect();
            log.sort_unstable();
            self.change_log = log;
        }
        fits
    }

    pub fn snapshot(&self) -> MissionSnapshot {
        self.state.clone()
    }

    pub fn picture(&self) -> &Picture {
        &self.state.picture
    }

    /// Each agent's track.
    pub fn tracks(&self) -> &BTreeMap<u32, Track> {
        &self.state.tracks
    }

    /// The team's belief (sensor estimates and survivor prior) behind the heatmap.
    pub fn belief(&self) -> &Belief {
        &self.state.belief
    }

    pub fn agents(&self) -> &BTreeMap<u32, AgentRecord> {
        &self.state.agents
    }

    pub fn version(&self) -> u64 {
        self.state.version
    }

    pub fn reports_total(&self) -> u64 {
        self.state.reports_total
    }

    pub fn scans_total(&self) -> u64 {
        self.state.scans_total
    }

    pub fn confirmations(&self) -> &[ConfirmedCell] {
        &self.state.confirmations
    }

    /// The team's finds: every cell its agents detected that is confirmed, or unconfirmed
    /// with a posterior above [`PENDING_FIND_POSTERIOR`], and every cell a person gave a
    /// verdict on, in order of the first positive (or of the verdict).
    pub fn finds(&self) -> Vec<Finding> {
        let st = &self.state;
        let pic = &st.picture;
        let posterior_at_confirmation: BTreeMap<usize, f64> = st
            .confirmations
            .iter()
            .filter(|c| pic.dims.contains(c.cell))
            .map(|c| (pic.dims.index(c.cell), c.posterior))
            .collect();
        let judged_only = st
            .verdicts
            .iter()
            .filter(|(k, _)| !st.first_positive_s.contains_key(k))
            .map(|(&k, v)| (k, v.time_s));
        let mut finds: Vec<Finding> = st
            .first_positive_s
            .iter()
            .map(|(&k, &t)| (k, t))
            .chain(judged_only)
            .filter_map(|(key, first_s)| {
                let i = key as usize;
                let cell = pic.dims.cell(i);
                let verdict = st.verdicts.get(&key).cloned();
                let (status, posterior) = match verdict.as_ref().map(|v| v.verdict) {
                    Some(Verdict::Verified) => (FindStatus::Verified, 1.0),
                    Some(Verdict::Rejected) => (FindStatus::Rejected, 0.0),
                    None if pic.confirmed[i] => (
                        FindStatus::Confirmed,
                        posterior_at_confirmation.get(&i).copied().unwrap_or(1.0),
                    ),
                    None => {
                        // What confirmation compares: the cautious posterior, not the heat.
                        let p = st.belief.confirm_posterior(i);
                        if p <= PENDING_FIND_POSTERIOR {
                            return None;
                        }
                        (FindStatus::Pending, p)
                    }
                };
                let counts = st.belief.local_counts(i);
                Some(Finding {
                    cell,
                    status,
                    posterior,
                    positives: counts.pos.iter().sum(),
                    scans: pic.scans[i],
                    first_s,
                    verdict,
                })
            })
            .collect();
        finds.sort_by(|a, b| a.first_s.total_cmp(&b.first_s));
        finds
    }

    /// The activity log, oldest first, and how many old assignments were thinned out of it.
    pub fn log(&self) -> (&[LogEntry], u64) {
        (&self.state.log, self.state.log_thinned)
    }

    /// A person's verdict on a find: the belief takes the cell as its truth
    /// ([`Belief::witness`]), the cell (and every cell a refit moved) is logged at a new map
    /// version, confirmations follow, and the log records who and when. The same verdict
    /// again changes nothing (a retried request); a verified find is final.
    pub fn apply_verdict(
        &mut self,
        order: &VerdictOrder,
        at_ms: u64,
    ) -> Result<VerdictAnswer, WordError> {
        let cell = order.cell;
        if !self.map.is_free(cell) {
            return Err(WordError::NotFree(cell));
        }
        let i = self.map.dims.index(cell);
        let time_s = self.sim_time_s();
        let key = i as u32;
        let status = match order.verdict {
            Verdict::Verified => FindStatus::Verified,
            Verdict::Rejected => FindStatus::Rejected,
        };
        let st = &mut self.state;
        match st.verdicts.get(&key).map(|v| v.verdict) {
            Some(v) if v == order.verdict => {
                return Ok(VerdictAnswer {
                    status,
                    map_version: st.version,
                    unchanged: true,
                });
            }
            Some(Verdict::Verified) => return Err(WordError::VerifiedIsFinal(cell)),
            _ => {}
        }
        // The commander judges finds; a responder on the spot may report anyone anywhere.
        let is_find = st.first_positive_s.contains_key(&key) || st.verdicts.contains_key(&key);
        if order.by == Actor::Commander && !is_find {
            return Err(WordError::NotAFind(cell));
        }
        let was_confirmed = st.picture.confirmed[i];
        let present = order.verdict == Verdict::Verified;
        st.belief.witness(&mut st.picture, cell, present);
        st.version += 1;
        if present && !was_confirmed {
            let agents = st.pending_agents.remove(&key).unwrap_or_default();
            st.confirmations.push(ConfirmedCell {
                cell,
                time_s,
                agents,
                posterior: 1.0,
            });
        } else if !present {
            st.pending_agents.remove(&key);
            st.confirmations.retain(|c| c.cell != cell);
        }
        st.verdicts.insert(
            key,
            VerdictRecord {
                verdict: order.verdict,
                by: order.by,
                note: order.note.clone(),
                at_ms,
                time_s,
            },
        );
        st.changed_at[i] = st.version;
        st.sent_heat[i] = st.picture.heat[i];
        self.change_log.push((st.version, key));
        // The witness refitted the belief: other cells' heat may have moved.
        Self::log_moved(st, &mut self.change_log);
        let activity = Activity::Judged {
            cell,
            verdict: order.verdict,
            note: order.note.clone(),
        };
        push_log(st, at_ms, time_s, order.by, activity);
        Ok(VerdictAnswer {
            status,
            map_version: st.version,
            unchanged: false,
        })
    }

    /// A responder could not reach `cell` (a hazard, rubble, water): it leaves planning (no
    /// target, no sector) and is shown blocked; the cell is logged at a new map version and
    /// the log says who and when. Returns whether it was new (the same cell again changes
    /// nothing).
    pub fn apply_blocked(
        &mut self,
        cell: Cell,
        agent: u32,
        note: String,
        at_ms: u64,
    ) -> Result<bool, WordError> {
        if !self.map.is_free(cell) {
            return Err(WordError::NotFree(cell));
        }
        let key = self.map.dims.index(cell) as u32;
        let time_s = self.sim_time_s();
        if !self.state.blocked.insert(key) {
            return Ok(false);
        }
        self.assigner.block(&self.map, cell);
        // Whoever was headed there is sent elsewhere on its next answer.
        for a in self.state.agents.keys() {
            if self.assigner.target_of(*a) == Some(cell) {
                self.needs_target.insert(*a);
            }
        }
        let st = &mut self.state;
        st.version += 1;
        st.changed_at[key as usize] = st.version;
        self.change_log.push((st.version, key));
        let activity = Activity::Blocked { cell, note };
        push_log(st, at_ms, time_s, Actor::Agent(agent), activity);
        self.sectors_at_version = 0;
        Ok(true)
    }

    /// Logs that responder `agent` searched `cell` and found nobody (its negative scan comes
    /// in its report). `false` for a cell that is not free.
    pub fn log_searched(&mut self, cell: Cell, agent: u32, at_ms: u64) -> bool {
        if !self.map.is_free(cell) {
            return false;
        }
        let time_s = self.sim_time_s();
        let activity = Activity::Searched { cell };
        push_log(
            &mut self.state,
            at_ms,
            time_s,
            Actor::Agent(agent),
            activity,
        );
        true
    }

    /// Cells responders could not reach, row-major indices ascending.
    pub fn blocked(&self) -> &BTreeSet<u32> {
        &self.state.blocked
    }

    /// The targets given since the last call, for the writer to journal and log.
    pub fn take_assigned(&mut self) -> Vec<(u32, Option<Cell>)> {
        std::mem::take(&mut self.assigned)
    }

    /// Logs that agent `agent` was given `target` (live after [`Mission::take_assigned`], and
    /// on replay of its record).
    pub fn log_assignment(&mut self, agent: u32, target: Option<Cell>, at_ms: u64) {
        let time_s = self.sim_time_s();
        let activity = Activity::Assigned { agent, target };
        push_log(&mut self.state, at_ms, time_s, Actor::Core, activity);
    }

    pub fn sim_time_s(&self) -> f64 {
        self.state.max_step as f64 * self.scenario.tick_s()
    }

    pub fn active_count(&self) -> usize {
        self.state.agents.values().filter(|a| a.active).count()
    }

    /// An agent (re)joins: registered or refreshed, active, sectors recomputed.
    pub fn apply_join(&mut self, id: u32, req: &Joining, at_ms: u64) {
        let rec = self.state.agents.entry(id).or_insert_with(|| AgentRecord {
            id,
            kind: req.kind,
            position: req.position,
            battery: req.battery,
            step: 0,
            last_seq: 0,
            first_seq: 0,
            reports: 0,
            duplicates: 0,
            scans_received: 0,
            scans_applied: 0,
            last_seen_ms: at_ms,
            active: true,
            synced_version: 0,
        });
        rec.kind = req.kind;
        rec.position = req.position;
        rec.battery = req.battery;
        rec.last_seen_ms = rec.last_seen_ms.max(at_ms);
        rec.active = true;
        self.needs_target.insert(id);
        self.reallocate(at_ms);
    }

    /// Folds one report in. A `seq` at or below the agent's last applied one is a replay:
    /// nothing but the replay counter changes.
    pub fn apply_report(
        &mut self,
        id: u32,
        req: &AgentReport,
        at_ms: u64,
    ) -> Result<ReportOutcome, MissionError> {
        let rec = self
            .state
            .agents
            .get_mut(&id)
            .ok_or(MissionError::UnknownAgent(id))?;
        rec.last_seen_ms = rec.last_seen_ms.max(at_ms);
        let was_active = rec.active;
        rec.active = true;
        if req.seq <= rec.last_seq {
            rec.duplicates += 1;
            if !was_active {
                self.reallocate(at_ms);
            }
            return Ok(ReportOutcome {
                seq: req.seq,
                duplicate: true,
                scans_applied: 0,
                confirmed: Vec::new(),
            });
        }
        if rec.reports == 0 {
            rec.first_seq = req.seq;
        }
        rec.last_seq = req.seq;
        rec.reports += 1;
        rec.position = req.position;
        rec.battery = req.battery;
        rec.step = rec.step.max(req.step);
        let kind = rec.kind;
        let time_s = req.step as f64 * self.scenario.tick_s();
        let st = &mut self.state;
        st.tracks.entry(id).or_default().push(time_s, req.position);
        st.version += 1;
        st.reports_total += 1;
        st.max_step = st.max_step.max(req.step);
        let mut confirmed = Vec::new();
        let mut applied = 0;
        let logged_from = self.change_log.len();
        for scan in &req.scans {
            let effect = st
                .belief
                .apply(&mut st.picture, scan.cell, kind, scan.detected);
            if effect == ScanEffect::Ignored {
                continue;
            }
            applied += 1;
            let i = st.picture.dims.index(scan.cell);
            if st.changed_at[i] != st.version {
                st.changed_at[i] = st.version;
                self.change_log.push((st.version, i as u32));
            }
            let key = i as u32;
            let by = Actor::Agent(id);
            if scan.detected && !st.first_positive_s.contains_key(&key) {
                st.first_positive_s.insert(key, time_s);
                let activity = Activity::Detected { cell: scan.cell };
                push_log(st, at_ms, time_s, by, activity);
            }
            match effect {
                ScanEffect::Pending(_) => st.pending_agents.entry(key).or_default().push(id),
                ScanEffect::Confirmed => {
                    let mut agents = st.pending_agents.remove(&key).unwrap_or_default();
                    agents.push(id);
                    let posterior = st.belief.confirm_posterior(i);
                    st.confirmations.push(ConfirmedCell {
                        cell: scan.cell,
                        time_s,
                        agents,
                        posterior,
                    });
                    confirmed.push(scan.cell);
                    let activity = Activity::Confirmed {
                        cell: scan.cell,
                        posterior,
                    };
                    push_log(st, at_ms, time_s, by, activity);
                }
                ScanEffect::Negative | ScanEffect::Ignored => {}
            }
        }
        st.scans_total += applied;
        let refit = st.belief.maybe_refit(&mut st.picture);
        // The cells of this report are sent as they stand now (after the refit).
        for &(_, i) in &self.change_log[logged_from..] {
            st.sent_heat[i as usize] = st.picture.heat[i as usize];
        }
        if refit {
            Self::log_moved(st, &mut self.change_log);
        }
        if let Some(rec) = st.agents.get_mut(&id) {
            rec.scans_received += req.scans.len() as u64;
            rec.scans_applied += applied;
        }
        if !req.scans.is_empty() {
            // A completed scan: the next answer chooses a new target (the offline rule).
            self.needs_target.insert(id);
        }
        if self.change_log.len() > 2 * self.state.changed_at.len() + 1024 {
            let changed_at = &self.state.changed_at;
            self.change_log
                .retain(|&(v, i)| changed_at[i as usize] == v);
        }
        if !was_active {
            self.reallocate(at_ms);
        }
        Ok(ReportOutcome {
            seq: req.seq,
            duplicate: false,
            scans_applied: applied,
            confirmed,
        })
    }

    /// Logs at the current version every free unconfirmed cell whose heat moved enough from
    /// what agents were last sent (after a refit or a new prior anchor); returns how many.
    fn log_moved(st: &mut MissionSnapshot, change_log: &mut Vec<(u64, u32)>) -> usize {
        let pic = &st.picture;
        let mut logged = 0;
        for i in 0..st.changed_at.len() {
            if st.changed_at[i] == st.version
                || pic.obstacles[i]
                || pic.confirmed[i]
                || !moved(pic.heat[i], st.sent_heat[i])
            {
                continue;
            }
            st.changed_at[i] = st.version;
            st.sent_heat[i] = pic.heat[i];
            change_log.push((st.version, i as u32));
            logged += 1;
        }
        logged
    }

    /// Sets a region merge of the teams' priors (`crate::teams::region_models`) as the belief's
    /// anchor ([`Belief::set_anchor`]): the prior and every cell's heat are rewritten, and
    /// the cells that moved are logged at one new map version, as after a refit. Journaled
    /// (`Record::RegionPriorMerged`) and replayed through here. Returns the cells logged.
    pub fn install_region_prior(&mut self, weights: [f64; FEATURES], merge: RegionMerge) -> usize {
        let st = &mut self.state;
        st.region_prior = Some(merge);
        if !st.belief.set_anchor(&mut st.picture, weights) {
            return 0;
        }
        st.version += 1;
        let logged = Self::log_moved(st, &mut self.change_log);
        if logged == 0 {
            // Nothing for agents to fetch: no empty version.
            st.version -= 1;
        }
        logged
    }

    /// The region prior last installed, if any.
    pub fn region_prior(&self) -> Option<&RegionMerge> {
        self.state.region_prior.as_ref()
    }

    /// Folds what other teams share (`crate::teams`): per cell the other teams' total scans
    /// and the cells they confirmed. Not journaled (the shared log holds it and it is folded
    /// again after a restart); changed cells are logged at one new map version, so agents and
    /// views receive them like scans, and the next sweep reallocates sectors around them.
    /// Returns the number of cells that changed.
    pub fn apply_remote(&mut self, scans: &[(Cell, CellCounts)], confirmed: &[Cell]) -> usize {
        let st = &mut self.state;
        let v = st.version + 1;
        let mut changed = 0;
        let log = |st: &mut MissionSnapshot, log: &mut Vec<(u64, u32)>, cell: Cell| {
            let i = st.picture.dims.index(cell);
            st.sent_heat[i] = st.picture.heat[i];
            if st.changed_at[i] != v {
                st.changed_at[i] = v;
                log.push((v, i as u32));
            }
        };
        for &cell in confirmed {
            if st.belief.confirm_remote(&mut st.picture, cell) {
                st.pending_agents
                    .remove(&(st.picture.dims.index(cell) as u32));
                log(st, &mut self.change_log, cell);
                changed += 1;
            }
        }
        for &(cell, total) in scans {
            if st.belief.set_remote(&mut st.picture, cell, total) {
                log(st, &mut self.change_log, cell);
                changed += 1;
            }
        }
        if changed > 0 {
            st.version = v;
        }
        changed
    }

    /// The answer to agent `id`'s report: its tasking and the cells changed after the version
    /// it holds (default: how far the core's last answer to this agent got), at most about
    /// [`MissionConfig::max_changes`] of them.
    pub fn answer(
        &mut self,
        id: u32,
        outcome: &ReportOutcome,
        held: Held,
        model_version: Option<u64>,
    ) -> ReportAnswer {
        let tasking = self.tasking(id, held.sector);
        let since = held
            .map_version
            .or_else(|| self.state.agents.get(&id).map(|a| a.synced_version))
            .unwrap_or(0);
        let (changes, through) = self.changes_since(since);
        if let Some(a) = self.state.agents.get_mut(&id) {
            a.synced_version = through;
        }
        let teammates = self
            .state
            .agents
            .values()
            .filter(|a| a.active && a.id != id)
            .map(|a| a.position)
            .collect();
        ReportAnswer {
            seq: outcome.seq,
            duplicate: outcome.duplicate,
            tasking,
            map_version: self.state.version,
            changes,
            changes_through: through,
            confirmed: outcome.confirmed.clone(),
            model_version,
            teammates,
            belief: SensorReading::of(&self.state.belief),
        }
    }

    /// The answer to agent `id`'s join (after [`Mission::apply_join`]): its tasking with the
    /// whole sector, and where its numbering and the map stand.
    pub fn join_answer(&mut self, id: u32, model_version: Option<u64>) -> JoinAnswer {
        let tasking = self.tasking(id, None);
        JoinAnswer {
            id,
            last_seq: self.state.agents.get(&id).map_or(0, |a| a.last_seq),
            tasking,
            map_version: self.state.version,
            model_version,
        }
    }

    /// The cells changed after version `since`, oldest change first, and the version the list
    /// is complete through: the current version, or less when it was cut at
    /// [`MissionConfig::max_changes`] (always at a version boundary).
    pub fn changes_since(&self, since: u64) -> (Vec<CellState>, u64) {
        let version = self.state.version;
        let st = &self.state;
        let dims = self.map.dims;
        let pic = &st.picture;
        let start = self.change_log.partition_point(|&(v, _)| v <= since);
        let mut out = Vec::new();
        let mut last = since.min(version);
        for &(v, i) in &self.change_log[start..] {
            let i = i as usize;
            if st.changed_at[i] != v {
                continue;
            }
            if v != last && out.len() >= self.config.max_changes {
                return (out, last);
            }
            last = v;
            out.push(CellState {
                cell: dims.cell(i),
                heat: pic.heat[i],
                scans: pic.scans[i],
                positives: pic.positives[i],
                confirmed: pic.confirmed[i],
            });
        }
        (out, version)
    }

    /// Row-major indices of the cells whose last change has a map version in `(after, upto]`.
    pub fn cells_changed(&self, after: u64, upto: u64) -> Vec<usize> {
        let st = &self.state;
        let start = self.change_log.partition_point(|&(v, _)| v <= after);
        self.change_log[start..]
            .iter()
            .take_while(|&&(v, _)| v <= upto)
            .filter(|&&(v, i)| st.changed_at[i as usize] == v)
            .map(|&(_, i)| i as usize)
            .collect()
    }

    /// Agent `id`'s sector and target: the one way answers enter the [`Assigner`]. The target
    /// is kept until the agent completes a scan (or (re)joins) or the target is confirmed;
    /// then [`Assigner::next_target`] chooses and claims the next one. The sector's cells are
    /// left out when `held_sector` is its fingerprint (the agent holds them already).
    fn tasking(&mut self, id: u32, held_sector: Option<u64>) -> Tasking {
        let Some(rec) = self.state.agents.get(&id) else {
            return Tasking {
                sector_version: self.sector_version,
                sector: Some(Vec::new()),
                fingerprint: 0,
                next_target: None,
            };
        };
        let pic = &self.state.picture;
        let current = self.assigner.target_of(id);
        let stale = current.is_none_or(|t| pic.confirmed[pic.dims.index(t)]);
        let next_target = if self.needs_target.remove(&id) || stale {
            let seat = self.seat(rec);
            self.assigner.next_target(&self.map, pic, &seat)
        } else {
            current
        };
        if next_target != current {
            self.assigned.push((id, next_target));
        }
        let (cells, fingerprint) = match self.sectors.get(&id) {
            Some(s) => (&s.cells[..], s.fingerprint),
            None => (&[][..], sector_fingerprint(&[])),
        };
        Tasking {
            sector_version: self.sector_version,
            sector: (held_sector != Some(fingerprint)).then(|| cells.to_vec()),
            fingerprint,
            next_target,
        }
    }

    /// What the assigner knows of agent `a`.
    fn seat(&self, a: &AgentRecord) -> Seat {
        Seat {
            id: a.id,
            position: a.position,
            flying: self.scenario.kind_params(a.kind).flying,
            perf: (a.battery.clamp(0.0, 1.0) * a.comm_success_rate()).max(0.05),
            pd: self.state.belief.pd(a.kind),
        }
    }

    /// Periodic upkeep: marks agents silent for longer than the timeout as lost, and
    /// recomputes sectors on a loss or when the period has passed with new scans. Returns the
    /// ids newly lost.
    pub fn sweep(&mut self, now_ms: u64) -> Vec<u32> {
        let timeout = self.config.agent_timeout_ms;
        let mut lost = Vec::new();
        for a in self.state.agents.values_mut() {
            if a.active && now_ms.saturating_sub(a.last_seen_ms) > timeout {
                a.active = false;
                lost.push(a.id);
            }
        }
        let stale = now_ms.saturating_sub(self.sectors_at_ms) >= self.config.sector_period_ms
            && (self.sectors_at_version != self.state.version || self.remote_seats_changed);
        if !lost.is_empty() || stale {
            self.reallocate(now_ms);
        }
        lost
    }

    /// Recomputes every sector over the active agents (releasing the targets of inactive
    /// ones).
    pub fn reallocate(&mut self, now_ms: u64) {
        let mut seats: Vec<Seat> = self
            .state
            .agents
            .values()
            .filter(|a| a.active)
            .map(|a| self.seat(a))
            .collect();
        // Without an agent of its own a team plans nothing, whoever else is around.
        if !seats.is_empty() {
            seats.extend_from_slice(&self.remote_seats);
        }
        self.assigner
            .allocate(&self.map, &self.state.picture, &seats);
        let mut cells: BTreeMap<u32, Vec<Cell>> = BTreeMap::new();
        let dims = self.map.dims;
        self.public_owner.clear();
        for (i, &o) in self.assigner.owner().iter().enumerate() {
            match u32::try_from(o) {
                Ok(id) if id < REMOTE_SEAT_BASE => {
                    cells.entry(id).or_default().push(dims.cell(i));
                    self.public_owner.push(o);
                }
                _ => self.public_owner.push(-1),
            }
        }
        self.remote_seats_changed = false;
        self.sectors = cells
            .into_iter()
            .map(|(id, cells)| {
                let fingerprint = sector_fingerprint(&cells);
                (id, Sector { cells, fingerprint })
            })
            .collect();
        self.sector_version += 1;
        self.sectors_at_ms = now_ms;
        self.sectors_at_version = self.state.version;
        let n = self.remote_targets.len();
        self.claim_remote_targets(n);
    }

    /// Owner agent id per cell, `-1` for none (and for ground left to other teams' agents).
    pub fn sectors(&self) -> &[i64] {
        &self.public_owner
    }

    /// Replaces the other teams' agents seated in the allocation (`crate::teams`; `flying`,
    /// `position`, `perf` and `pd` as they reported, ids ignored) and claims their targets as
    /// teammates' targets are claimed, so that no agent here is sent to the footprint one of
    /// them is about to scan. A change in how many there are reallocates at the next sweep;
    /// moves only are picked up by the periodic one.
    pub fn set_remote_seats(&mut self, seats: &[(Seat, Option<Cell>)]) {
        let before = self.remote_seats.len();
        self.remote_seats = seats
            .iter()
            .zip(REMOTE_SEAT_BASE..)
            .map(|((s, _), id)| Seat { id, ..*s })
            .collect();
        self.remote_targets = seats.iter().map(|&(_, t)| t).collect();
        if self.remote_seats.len() != before {
            self.remote_seats_changed = true;
        }
        self.claim_remote_targets(before);
    }

    /// Claims the remote seats' targets (releasing those of the first `before` ids first).
    fn claim_remote_targets(&mut self, before: usize) {
        // Without an own agent nothing is seated (the allocation released every claim), and
        // nothing here would choose a target anyway.
        let claims = if self.state.agents.values().any(|a| a.active) {
            self.remote_targets.len()
        } else {
            0
        };
        for (k, id) in (0..before.max(claims)).zip(REMOTE_SEAT_BASE..) {
            let target = self.remote_targets.get(k).copied().flatten();
            self.assigner
                .claim(&self.map, id, target.filter(|_| k < claims));
        }
    }

    /// Own active agents as the allocation seats them, with their current targets (what
    /// `crate::teams` shares).
    pub fn own_seats(&self) -> Vec<(Seat, Option<Cell>)> {
        self.state
            .agents
            .values()
            .filter(|a| a.active)
            .map(|a| (self.seat(a), self.assigner.target_of(a.id)))
            .collect()
    }

    /// Agent `id`'s current target, if it holds one.
    pub fn target_of(&self, id: u32) -> Option<Cell> {
        self.assigner.target_of(id)
    }

    /// The number of cells in agent `id`'s sector (0 without one).
    pub fn sector_size(&self, id: u32) -> usize {
        self.sectors.get(&id).map_or(0, |s| s.cells.len())
    }
}

/// Appends to the activity log, thinning the oldest assignments past [`MAX_LOG_ENTRIES`].
fn push_log(st: &mut MissionSnapshot, at_ms: u64, time_s: f64, by: Actor, activity: Activity) {
    st.log.push(LogEntry {
        at_ms,
        time_s,
        by,
        activity,
    });
    if st.log.len() > MAX_LOG_ENTRIES {
        // Drop the oldest assignments until a quarter of the room is free again.
        let mut excess = st.log.len() - MAX_LOG_ENTRIES * 3 / 4;
        let before = st.log.len();
        st.log.retain(|e| {
            if excess > 0 && matches!(e.activity, Activity::Assigned { .. }) {
                excess -= 1;
                false
            } else {
                true
            }
        });
        st.log_thinned += (before - st.log.len()) as u64;
    }
}

#[cfg(test)]
mod tests;
