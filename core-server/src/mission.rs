//! The mission state: map, heatmap, scans, confirmations, agents and sectors.
//!
//! Pure state with no IO: [`Mission`] folds journal records ([`crate::store::Record`]) in order,
//! so replaying the journal after a restart rebuilds exactly the acknowledged state. Wall-clock
//! time enters only through the `at_ms` stamp carried by each record and the `now_ms` handed to
//! [`Mission::sweep`].

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use xface_protocol::grid::Cell;
use xface_protocol::map::Map;
use xface_protocol::picture::{Picture, ScanEffect};
use xface_protocol::scenario::{AgentKind, Scenario};
use xface_protocol::wire::{
    AgentStatus, Assignment, CellChange, Confirmation, CoverageResponse, JoinRequest,
    ReportRequest, ReportResponse,
};

use crate::sectors::{self, Scratch, Seat};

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
}

impl Default for MissionConfig {
    fn default() -> Self {
        Self {
            agent_timeout_ms: 30_000,
            exhausted_ratio: 0.05,
            sector_period_ms: 5_000,
        }
    }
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
        let tried = numbered + self.duplicates;
        (self.reports as f64 / tried as f64).clamp(0.0, 1.0)
    }
}

/// Why a write was refused by the state (the HTTP layer maps these to 4xx).
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum MissionError {
    #[error("agent {0} has not joined")]
    UnknownAgent(u32),
}

/// What applying a report did.
#[derive(Debug)]
pub struct ReportOutcome {
    pub duplicate: bool,
    pub scans_applied: u64,
    pub confirmed: Vec<Cell>,
}

/// The persisted part of the mission (a snapshot).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MissionSnapshot {
    pub picture: Picture,
    pub changed_at: Vec<u64>,
    pub version: u64,
    pub agents: BTreeMap<u32, AgentRecord>,
    pub confirmations: Vec<Confirmation>,
    pub pending_agents: BTreeMap<u32, Vec<u32>>,
    pub reports_total: u64,
    pub scans_total: u64,
    pub max_step: u64,
}

/// The whole mission picture on the core.
#[derive(Debug)]
pub struct Mission {
    pub scenario: Scenario,
    pub map: Map,
    pub config: MissionConfig,
    state: MissionSnapshot,
    /// Owner agent id per cell, `-1` for none. Derived, never persisted.
    sectors: Vec<i64>,
    sector_version: u64,
    sectors_at_ms: u64,
    sectors_at_version: u64,
    threshold: f64,
    scratch: Scratch,
}

impl Mission {
    pub fn new(scenario: Scenario, map: Map, config: MissionConfig) -> Self {
        let picture = Picture::new(&map, scenario.prior(), scenario.scan_requirement);
        let n = map.dims.cells();
        let state = MissionSnapshot {
            picture,
            changed_at: vec![0; n],
            version: 0,
            agents: BTreeMap::new(),
            confirmations: Vec::new(),
            pending_agents: BTreeMap::new(),
            reports_total: 0,
            scans_total: 0,
            max_step: 0,
        };
        let threshold = scenario.prior() * config.exhausted_ratio;
        Self {
            scenario,
            map,
            config,
            state,
            sectors: vec![-1; n],
            sector_version: 0,
            sectors_at_ms: 0,
            sectors_at_version: 0,
            threshold,
            scratch: Scratch::default(),
        }
    }

    /// Replaces the state with a snapshot; `false` when it does not fit this map.
    pub fn restore(&mut self, snap: MissionSnapshot) -> bool {
        let n = self.map.dims.cells();
        let fits = snap.picture.dims == self.map.dims
            && snap.picture.obstacles == self.map.obstacles
            && snap.changed_at.len() == n;
        if fits {
            self.state = snap;
        }
        fits
    }

    pub fn snapshot(&self) -> MissionSnapshot {
        self.state.clone()
    }

    pub fn picture(&self) -> &Picture {
        &self.state.picture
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

    pub fn confirmations(&self) -> &[Confirmation] {
        &self.state.confirmations
    }

    pub fn sim_time_s(&self) -> f64 {
        self.state.max_step as f64 * self.scenario.tick_s()
    }

    pub fn active_count(&self) -> usize {
        self.state.agents.values().filter(|a| a.active).count()
    }

    /// An agent (re)joins: registered or refreshed, active, sectors recomputed.
    pub fn apply_join(&mut self, id: u32, req: &JoinRequest, at_ms: u64) {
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
            last_seen_ms: at_ms,
            active: true,
            synced_version: 0,
        });
        rec.kind = req.kind;
        rec.position = req.position;
        rec.battery = req.battery;
        rec.last_seen_ms = rec.last_seen_ms.max(at_ms);
        rec.active = true;
        self.reallocate(at_ms);
    }

    /// Folds one report in. A `seq` at or below the agent's last applied one is a replay:
    /// nothing but the replay counter changes.
    pub fn apply_report(
        &mut self,
        id: u32,
        req: &ReportRequest,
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
        let pd = self.scenario.detection_prob_of(kind);
        let fa = self.scenario.false_alarm_prob;
        let st = &mut self.state;
        st.version += 1;
        st.reports_total += 1;
        st.max_step = st.max_step.max(req.step);
        let mut confirmed = Vec::new();
        let mut applied = 0;
        for scan in &req.scans {
            let effect = st.picture.apply(scan.cell, scan.detected, pd, fa);
            if effect == ScanEffect::Ignored {
                continue;
            }
            applied += 1;
            let i = st.picture.dims.index(scan.cell);
            st.changed_at[i] = st.version;
            let key = i as u32;
            match effect {
                ScanEffect::Pending(_) => st.pending_agents.entry(key).or_default().push(id),
                ScanEffect::Confirmed => {
                    let mut agents = st.pending_agents.remove(&key).unwrap_or_default();
                    agents.push(id);
                    st.confirmations.push(Confirmation {
                        cell: scan.cell,
                        time_s,
                        agents,
                    });
                    confirmed.push(scan.cell);
                }
                ScanEffect::Negative | ScanEffect::Ignored => {}
            }
        }
        st.scans_total += applied;
        if !was_active {
            self.reallocate(at_ms);
        }
        Ok(ReportOutcome {
            duplicate: false,
            scans_applied: applied,
            confirmed,
        })
    }

    /// The answer to agent `id`'s report: assignment and the cells changed after
    /// `known_version` (default: what the core last told this agent).
    pub fn answer(
        &mut self,
        id: u32,
        seq: u64,
        outcome: &ReportOutcome,
        known_version: Option<u64>,
        model_version: Option<u64>,
    ) -> ReportResponse {
        let assignment = self.assignment(id);
        let since = known_version
            .or_else(|| self.state.agents.get(&id).map(|a| a.synced_version))
            .unwrap_or(0);
        let dims = self.map.dims;
        let pic = &self.state.picture;
        let changes = self
            .state
            .changed_at
            .iter()
            .enumerate()
            .filter(|&(_, &v)| v > since)
            .map(|(i, _)| CellChange {
                cell: dims.cell(i),
                heat: pic.heat[i],
                scans: pic.scans[i],
                positives: pic.positives[i],
                confirmed: pic.confirmed[i],
            })
            .collect();
        let version = self.state.version;
        if let Some(a) = self.state.agents.get_mut(&id) {
            a.synced_version = version;
        }
        ReportResponse {
            seq,
            duplicate: outcome.duplicate,
            assignment,
            map_version: version,
            changes,
            confirmed: outcome.confirmed.clone(),
            model_version,
        }
    }

    /// Agent `id`'s sector and next target, now.
    pub fn assignment(&mut self, id: u32) -> Assignment {
        let Some(rec) = self.state.agents.get(&id) else {
            return Assignment::default();
        };
        let me = i64::from(id);
        let dims = self.map.dims;
        let sector = self
            .sectors
            .iter()
            .enumerate()
            .filter(|&(_, &o)| o == me)
            .map(|(i, _)| dims.cell(i))
            .collect();
        let flying = self.scenario.kind_params(rec.kind).flying;
        let next_target = sectors::next_target(
            &self.map,
            &self.state.picture,
            &self.sectors,
            id,
            rec.position,
            flying,
            self.scenario.detection_prob_of(rec.kind),
            self.scenario.scan_ticks(),
            self.threshold,
            &mut self.scratch,
        );
        Assignment {
            sector_version: self.sector_version,
            sector,
            next_target,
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
            && self.sectors_at_version != self.state.version;
        if !lost.is_empty() || stale {
            self.reallocate(now_ms);
        }
        lost
    }

    /// Recomputes every sector over the active agents.
    pub fn reallocate(&mut self, now_ms: u64) {
        let seats: Vec<Seat> = self
            .state
            .agents
            .values()
            .filter(|a| a.active)
            .map(|a| Seat {
                id: a.id,
                position: a.position,
                flying: self.scenario.kind_params(a.kind).flying,
                perf: (a.battery.clamp(0.0, 1.0) * a.comm_success_rate()).max(0.05),
            })
            .collect();
        self.sectors = sectors::allocate(&self.map, &self.state.picture, self.threshold, &seats);
        self.sector_version += 1;
        self.sectors_at_ms = now_ms;
        self.sectors_at_version = self.state.version;
    }

    pub fn sectors(&self) -> &[i64] {
        &self.sectors
    }

    /// Agent rows for `/status`.
    pub fn agent_statuses(&self, now_ms: u64) -> Vec<AgentStatus> {
        self.state
            .agents
            .values()
            .map(|a| {
                let me = i64::from(a.id);
                AgentStatus {
                    id: a.id,
                    kind: a.kind,
                    position: a.position,
                    battery: a.battery,
                    active: a.active,
                    last_seen_s: now_ms.saturating_sub(a.last_seen_ms) as f64 / 1000.0,
                    comm_success_rate: a.comm_success_rate(),
                    reports: a.reports,
                    last_seq: a.last_seq,
                    step: a.step,
                    sector_size: self.sectors.iter().filter(|&&o| o == me).count(),
                    next_target: None,
                }
            })
            .collect()
    }

    /// The `/coverage` body.
    pub fn coverage(&self) -> CoverageResponse {
        let pic = &self.state.picture;
        CoverageResponse {
            width: pic.dims.width,
            height: pic.dims.height,
            obstacles: pic.obstacles.clone(),
            scans: pic.scans.clone(),
            heatmap: pic.heat.clone(),
            sectors: self.sectors.clone(),
            confirmed: pic.confirmed.clone(),
            confirmations: self.state.confirmations.clone(),
            map_version: self.state.version,
        }
    }
}
