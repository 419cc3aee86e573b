//! One consistent copy of the mission picture for the read-only outputs: the live page's
//! snapshot, the exports and the Cursor-on-Target stream.
//!
//! It is taken under the state lock in one go ([`MissionView::capture`]) and used outside it,
//! so a slow export never holds up the report path. Search-theory figures per sector are
//! derived here, once, so the page, GeoJSON and TAK agree:
//!
//! - POA (probability of area) = the sector's share of the survivor prior's mass, `Σ prior /
//!   Σ prior over the map`: where the team believed survivors were before searching;
//! - POD (probability of detection so far) = `1 - Σ posterior / Σ prior` within the sector,
//!   clamped to [0, 1]: how much of that mass the scans (and finds) have removed;
//! - POS (probability of success) = POA x POD.

use std::collections::BTreeMap;

use serde::Serialize;
use xface_protocol::picture::grid::Cell;
use xface_protocol::scenario::AgentKind;
use xface_protocol::wire::{
    AgentStatus, BeliefStatus, Confirmation, CoverageResponse, Find, FindState, FindVerdict,
    RegionModelStatus, RegionPriorStatus, RegionTeamStatus, StatusResponse, Verdict as WireVerdict,
};

use crate::operation::board::{Mission, TrackPoint};
use crate::operation::exchange::{ConfirmedCell, FindStatus, Finding, Verdict};
use crate::operation::state::Core;

/// The mission picture at one moment.
#[derive(Clone, Debug, Serialize)]
pub struct MissionView {
    pub status: StatusResponse,
    pub coverage: CoverageResponse,
    /// Unconfirmed positive detections per cell (row-major): the pending finds.
    pub positives: Vec<u32>,
    /// Cells a responder could not reach, row-major indices ascending.
    pub blocked: Vec<u32>,
    /// The belief's survivor prior per cell (row-major), before any scan.
    pub prior: Vec<f64>,
    /// Scans a cell needs to count as covered (and positives to confirm).
    pub scan_requirement: u32,
    /// The posterior a confirmation needs as well.
    pub confirm_posterior: f64,
    /// Each agent's track, oldest point first.
    pub tracks: BTreeMap<u32, Vec<TrackPoint>>,
    pub cell_m: f64,
    /// Mission seconds per agent step.
    pub tick_s: f64,
    /// Wall-clock time (ms since the Unix epoch) of the capture.
    pub captured_ms: u64,
}

/// Search-theory figures of one agent's sector.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SectorSummary {
    pub agent: u32,
    /// `None` when the owner is not (or no longer) a known agent.
    pub kind: Option<AgentKind>,
    pub cells: Vec<Cell>,
    pub poa: f64,
    pub pod: f64,
    pub pos: f64,
}

impl MissionView {
    /// Copies the picture out of the state (call with the lock held, as briefly as this).
    pub fn capture(core: &Core, scenario_name: &str, now_ms: u64) -> Self {
        let m = &core.mission;
        Self {
            status: status(core, scenario_name, now_ms),
            coverage: coverage(m),
            positives: m.picture().positives.clone(),
            blocked: m.blocked().iter().copied().collect(),
            prior: m.belief().prior().to_vec(),
            scan_requirement: m.picture().scan_requirement,
            confirm_posterior: m.picture().confirm_posterior,
            tracks: m
                .tracks()
                .iter()
                .map(|(&id, t)| (id, t.points.clone()))
                .collect(),
            cell_m: m.scenario.cell_m,
            tick_s: m.scenario.tick_s(),
            captured_ms: now_ms,
        }
    }

    /// Wall-clock time (ms since the epoch) of a mission time, on a clock that ends at the
    /// capture: `captured_ms - (sim_time_s - t_s)`. In a real-time mission that is when it
    /// happened; in an accelerated simulation it keeps order and spacing in mission seconds.
    pub fn wall_ms(&self, t_s: f64) -> u64 {
        let back_ms = ((self.status.sim_time_s - t_s).max(0.0) * 1000.0) as u64;
        self.captured_ms.saturating_sub(back_ms)
    }

    /// Every sector (one per owning agent, by id) with its POA, POD and POS.
    pub fn sectors(&self) -> Vec<SectorSummary> {
        let dims =
            xface_protocol::picture::grid::Dims::new(self.coverage.width, self.coverage.height);
        let total_prior: f64 = self.prior.iter().sum();
        let mut by_agent: BTreeMap<u32, (Vec<Cell>, f64, f64)> = BTreeMap::new();
        for (i, &owner) in self.coverage.sectors.iter().enumerate() {
            let Ok(agent) = u32::try_from(owner) else {
                continue;
            };
            let e = by_agent.entry(agent).or_default();
            e.0.push(dims.cell(i));
            e.1 += self.prior.get(i).copied().unwrap_or(0.0);
            e.2 += self.coverage.heatmap.get(i).copied().unwrap_or(0.0);
        }
        by_agent
            .into_iter()
            .map(|(agent, (cells, prior, post))| {
                let poa = if total_prior > 0.0 {
                    prior / total_prior
                } else {
                    0.0
                };
                let pod = if prior > 0.0 {
                    (1.0 - post / prior).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let kind = self
                    .status
                    .agents
                    .iter()
                    .find(|a| a.id == agent)
                    .map(|a| a.kind);
                SectorSummary {
                    agent,
                    kind,
                    cells,
                    poa,
                    pod,
                    pos: poa * pod,
                }
            })
            .collect()
    }
}

/// A region merge's teams, as `/status` shows them.
fn region_teams(
    region: Option<&crate::operation::federation::RegionMerge>,
) -> Vec<RegionTeamStatus> {
    region
        .map(|r| {
            r.inputs
                .iter()
                .map(|i| RegionTeamStatus {
                    id: i.team.clone(),
                    version: i.version,
                    samples: i.samples,
                    reliability: i.reliability,
                })
                .collect()
        })
        .unwrap_or_default()
}

/// The team model and the last region merge, as `/status` shows them.
fn region_status(fed: &crate::operation::federation::Federation) -> RegionModelStatus {
    let region = fed.region();
    RegionModelStatus {
        team_model_version: fed.team_model().map(|t| t.version),
        version: region.map(|r| r.version),
        teams: region_teams(region),
        skipped: region.map(|r| r.skipped.clone()).unwrap_or_default(),
    }
}

/// The team prior and the last region prior, as `/status` shows them.
fn region_prior_status(m: &crate::operation::board::Mission) -> RegionPriorStatus {
    let region = m.region_prior();
    let b = m.belief();
    RegionPriorStatus {
        team_prior_version: Some(b.refits()).filter(|&r| r > 0),
        version: region.map(|r| r.version),
        teams: region_teams(region),
        skipped: region.map(|r| r.skipped.clone()).unwrap_or_default(),
        weights: region
            .map(|_| b.prior_model().1.weights.to_vec())
            .unwrap_or_default(),
    }
}

/// The `/status` body.
pub fn status(core: &Core, scenario_name: &str, now_ms: u64) -> StatusResponse {
    let m = &core.mission;
    StatusResponse {
        agents: agent_statuses(m, now_ms),
        agents_active: m.active_count(),
        confirmed_survivors: m.picture().confirmed_count(),
        coverage_ratio: m.picture().coverage(),
        model_version: core.fed.version(),
        rounds: core.fed.rounds_closed(),
        sim_time_s: m.sim_time_s(),
        map_version: m.version(),
        reports: m.reports_total(),
        scenario: scenario_name.to_owned(),
        belief: Some(BeliefStatus::of(m.belief())),
        // Filled in by the `/status` handler from `Shared::teams` (not mission state).
        teams: Vec::new(),
        region_model: region_status(&core.fed),
        region_prior: region_prior_status(m),
        finds: m.finds().into_iter().map(find).collect(),
    }
}

/// Agent rows for `/status` and the live page.
pub fn agent_statuses(m: &Mission, now_ms: u64) -> Vec<AgentStatus> {
    m.agents()
        .values()
        .map(|a| AgentStatus {
            id: a.id,
            kind: a.kind,
            position: a.position,
            battery: a.battery,
            active: a.active,
            last_seen_s: now_ms.saturating_sub(a.last_seen_ms) as f64 / 1000.0,
            comm_success_rate: a.comm_success_rate(),
            reports: a.reports,
            scans: a.scans_received,
            scans_applied: a.scans_applied,
            last_seq: a.last_seq,
            step: a.step,
            sector_size: m.sector_size(a.id),
            next_target: m.target_of(a.id),
            // The live fix table fills these in (`operation::positions`): not journaled.
            position_stale: None,
            position_accuracy_m: None,
            position_age_s: None,
        })
        .collect()
}

/// The `/coverage` body.
pub fn coverage(m: &Mission) -> CoverageResponse {
    let pic = m.picture();
    CoverageResponse {
        width: pic.dims.width,
        height: pic.dims.height,
        obstacles: pic.obstacles.clone(),
        scans: pic.scans.clone(),
        heatmap: pic.heat.clone(),
        sectors: m.sectors().to_vec(),
        confirmed: pic.confirmed.clone(),
        confirmations: m.confirmations().iter().map(confirmation).collect(),
        map_version: m.version(),
    }
}

pub fn confirmation(c: &ConfirmedCell) -> Confirmation {
    Confirmation {
        cell: c.cell,
        time_s: c.time_s,
        agents: c.agents.clone(),
        posterior: c.posterior,
    }
}

pub fn find(f: Finding) -> Find {
    Find {
        cell: f.cell,
        state: find_state(f.status),
        posterior: f.posterior,
        positives: f.positives,
        scans: f.scans,
        first_s: f.first_s,
        verdict: f.verdict.map(|v| FindVerdict {
            verdict: wire_verdict(v.verdict),
            by: v.by.to_string(),
            note: v.note,
            at_ms: v.at_ms,
            time_s: v.time_s,
        }),
    }
}

pub fn find_state(s: FindStatus) -> FindState {
    match s {
        FindStatus::Pending => FindState::Pending,
        FindStatus::Confirmed => FindState::Confirmed,
        FindStatus::Verified => FindState::Verified,
        FindStatus::Rejected => FindState::Rejected,
    }
}

pub fn wire_verdict(v: Verdict) -> WireVerdict {
    match v {
        Verdict::Verified => WireVerdict::Verified,
        Verdict::Rejected => WireVerdict::Rejected,
    }
}
