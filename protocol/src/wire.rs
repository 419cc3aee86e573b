//! The JSON wire types of the core's HTTP API (DESIGN.md, "HTTP API of xface-core").
//!
//! Plain serde types shared by `xface-core` (which answers them) and `xface-agent` (which sends
//! them). Cells travel as `[x, y]`; row-major arrays index `y * width + x`. Binary traffic (model
//! uploads and the global model) does not live here: see the model format and the envelope.
//!
//! Field names are a contract; new fields are added with `#[serde(default)]` so an older peer
//! still parses a newer body.

use serde::{Deserialize, Serialize};

use crate::grid::Cell;
use crate::scenario::AgentKind;

/// HTTP header carrying the global model's version on `GET /v1/model` and on upload answers.
pub const MODEL_VERSION_HEADER: &str = "x-xface-model-version";

/// `POST /v1/agents/{id}/join`: an agent announces itself (again) to the core.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JoinRequest {
    pub kind: AgentKind,
    /// Where the agent is now (normally the base).
    pub position: Cell,
    /// Battery level in `[0, 1]`.
    pub battery: f64,
}

/// The answer to a join.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JoinResponse {
    pub id: u32,
    /// The highest report `seq` the core has applied for this agent (0 when none): a restarted
    /// agent continues numbering after it, since reports at or below it count as replays.
    pub last_seq: u64,
    pub assignment: Assignment,
    /// The shared map's version now (see [`ReportResponse::map_version`]).
    pub map_version: u64,
    /// The newest global model's version, if the core has one.
    #[serde(default)]
    pub model_version: Option<u64>,
}

/// One scanned cell in a report.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScanReport {
    pub cell: Cell,
    pub detected: bool,
}

/// `POST /v1/agents/{id}/report`: what an agent did since its last report.
///
/// Idempotent by `(id, seq)`: `seq` increases by one per new report; a report whose `seq` is at or
/// below the last applied one is a replay, answered but not applied again.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReportRequest {
    /// Per-agent report number, starting at 1.
    pub seq: u64,
    /// The agent's step counter (one per decision); with the scenario's tick it gives mission
    /// time.
    pub step: u64,
    pub position: Cell,
    /// Battery level in `[0, 1]`.
    pub battery: f64,
    /// Cells scanned since the previous report (may be empty).
    #[serde(default)]
    pub scans: Vec<ScanReport>,
    /// The map version the agent already holds: the answer lists the cells changed after it.
    /// Absent: how far the core's last answer to this agent got (its `changes_through`).
    #[serde(default)]
    pub known_version: Option<u64>,
    /// The [`Assignment::sector_fingerprint`] of the sector the agent holds: while that is
    /// still its sector, the answer leaves the cells out (`sector_omitted`).
    #[serde(default)]
    pub known_sector: Option<u64>,
}

/// An agent's assignment: its sector and where to go next.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Assignment {
    /// Increases whenever the sectors are recomputed.
    pub sector_version: u64,
    /// The cells of the agent's sector (reachable, not yet exhausted), row-major order; empty
    /// when `sector_omitted`.
    pub sector: Vec<Cell>,
    /// [`sector_fingerprint`] of the sector's cells.
    #[serde(default)]
    pub sector_fingerprint: u64,
    /// The sector is the one the report's `known_sector` named, so its cells were left out:
    /// keep it.
    #[serde(default)]
    pub sector_omitted: bool,
    /// The cell the core suggests scanning next (most expected detections per tick of travel
    /// within the sector); `None` when the sector is empty.
    pub next_target: Option<Cell>,
}

/// FNV-1a over the cells' coordinates, cut to 53 bits so it survives a JSON number read as a
/// double: names a sector so an answer can leave out one the agent already holds. Stable
/// across builds and platforms (unlike std's hasher).
pub fn sector_fingerprint(cells: &[Cell]) -> u64 {
    const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    let mut h = OFFSET;
    for c in cells {
        for b in c.x.to_le_bytes().into_iter().chain(c.y.to_le_bytes()) {
            h = (h ^ u64::from(b)).wrapping_mul(PRIME);
        }
    }
    h & ((1 << 53) - 1)
}

/// One cell of the shared map as it is now.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CellChange {
    pub cell: Cell,
    /// P(survivor) after the team's scans.
    pub heat: f64,
    /// Team scans of the cell.
    pub scans: u32,
    /// Positive detections awaiting confirmation.
    pub positives: u32,
    pub confirmed: bool,
}

/// The answer to a report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReportResponse {
    pub seq: u64,
    /// `true` when this `(id, seq)` had been applied before: nothing was applied now.
    pub duplicate: bool,
    pub assignment: Assignment,
    /// The shared map's version after this report.
    pub map_version: u64,
    /// Cells changed after the agent's known version, by any agent.
    pub changes: Vec<CellChange>,
    /// Cells this report confirmed.
    #[serde(default)]
    pub confirmed: Vec<Cell>,
    /// The newest global model's version, so the agent knows when to fetch it.
    #[serde(default)]
    pub model_version: Option<u64>,
    /// `true` when `changes` was cut at the core's bound: it then lists only the cells changed
    /// after the known version through [`Self::changes_through`]. Ask again from there (the
    /// core does so by default when `known_version` is omitted) or resync from
    /// `GET /coverage`.
    #[serde(default)]
    pub truncated: bool,
    /// The map version `changes` is complete through: `map_version` unless `truncated`.
    /// Absent (an older core): `map_version`.
    #[serde(default)]
    pub changes_through: Option<u64>,
    /// Where the other active agents last reported standing (the observation's teammate
    /// channel); empty from an older core.
    #[serde(default)]
    pub teammates: Vec<Cell>,
    /// The core's current belief (sensor estimates, prior model); absent from an older core.
    #[serde(default)]
    pub belief: Option<BeliefStatus>,
}

/// What the team currently believes about its sensors and survivor prior
/// (`protocol::belief`), as `/status` and report answers show it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BeliefStatus {
    /// Estimated false-alarm probability per scanned empty cell.
    pub false_alarm_prob: f64,
    /// Estimated detection probability per agent kind.
    pub detection_prob: KindValues,
    /// The nominal values of the scenario file, which the estimates started from.
    pub nominal_false_alarm_prob: f64,
    pub nominal_detection_prob: KindValues,
    /// Version of the shipped (federated) prior model in use; 0 for the uniform prior.
    pub prior_version: u64,
    /// The prior's weights as adapted online, in `belief::FEATURE_NAMES` order.
    pub prior_weights: Vec<f64>,
    /// Refits (EM passes) so far.
    pub refits: u64,
}

/// One number per agent kind.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct KindValues {
    pub responder: f64,
    pub drone: f64,
    pub robot: f64,
}

impl KindValues {
    pub fn from_array(v: [f64; 3]) -> Self {
        Self {
            responder: v[0],
            drone: v[1],
            robot: v[2],
        }
    }

    pub fn to_array(self) -> [f64; 3] {
        [self.responder, self.drone, self.robot]
    }
}

impl BeliefStatus {
    pub fn of(b: &crate::belief::Belief) -> Self {
        let (model, shipped) = b.prior_model();
        Self {
            false_alarm_prob: b.estimate().fa,
            detection_prob: KindValues::from_array(b.estimate().pd),
            nominal_false_alarm_prob: b.nominal().fa,
            nominal_detection_prob: KindValues::from_array(b.nominal().pd),
            prior_version: shipped.version,
            prior_weights: model.weights.to_vec(),
            refits: b.refits(),
        }
    }
}

/// The answer to `POST /v1/model`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UploadResponse {
    /// `true` when this upload had been accepted before (same agent and round).
    pub duplicate: bool,
    /// The round the upload counts in.
    pub round: u64,
    /// The global model version after this upload (bumped when it closed the round).
    pub model_version: Option<u64>,
    /// Whether this upload closed the round.
    pub round_closed: bool,
}

/// `GET /health`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HealthResponse {
    pub status: String,
}

/// One agent as the core sees it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgentStatus {
    pub id: u32,
    pub kind: AgentKind,
    pub position: Cell,
    pub battery: f64,
    /// Heard from within the core's timeout.
    pub active: bool,
    /// Seconds since the core last heard from the agent.
    pub last_seen_s: f64,
    /// Applied reports over reports the agent numbered (seq gaps and replays count as failures).
    #[serde(default)]
    pub comm_success_rate: f64,
    #[serde(default)]
    pub reports: u64,
    /// Scans in the agent's applied reports, those on cells confirmed meanwhile included.
    #[serde(default)]
    pub scans: u64,
    /// Of those, the scans that changed the picture.
    #[serde(default)]
    pub scans_applied: u64,
    #[serde(default)]
    pub last_seq: u64,
    #[serde(default)]
    pub step: u64,
    #[serde(default)]
    pub sector_size: usize,
    #[serde(default)]
    pub next_target: Option<Cell>,
}

/// `GET /status`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StatusResponse {
    pub agents: Vec<AgentStatus>,
    pub agents_active: usize,
    pub confirmed_survivors: usize,
    /// Share of free cells scanned at least once.
    pub coverage_ratio: f64,
    pub model_version: Option<u64>,
    /// Federation rounds closed.
    pub rounds: u64,
    /// Mission time: the largest reported agent step times the scenario's tick.
    pub sim_time_s: f64,
    #[serde(default)]
    pub map_version: u64,
    #[serde(default)]
    pub reports: u64,
    #[serde(default)]
    pub scenario: String,
    /// The current belief: sensor estimates and the prior model's version.
    #[serde(default)]
    pub belief: Option<BeliefStatus>,
    /// Other teams whose shared maps this core folds in (`--team`/`--nats`; empty without).
    #[serde(default)]
    pub teams: Vec<TeamStatus>,
}

/// Another team as `/status` lists it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TeamStatus {
    pub id: String,
    /// Seconds since anything of that team was last received.
    pub last_heard_s: f64,
    /// Cells the team scanned, as far as this core has heard.
    pub cells_scanned: usize,
    /// Cells the team confirmed.
    pub confirmed: usize,
}

/// One confirmed survivor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Confirmation {
    pub cell: Cell,
    /// Mission time of the confirming report.
    pub time_s: f64,
    /// Agents whose positives confirmed the cell, in order.
    pub agents: Vec<u32>,
}

/// `GET /coverage`: the shared map, row-major arrays of `width * height`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CoverageResponse {
    pub width: u16,
    pub height: u16,
    pub obstacles: Vec<bool>,
    /// Team scans per cell.
    pub scans: Vec<u32>,
    /// P(survivor) per cell.
    pub heatmap: Vec<f64>,
    /// Agent id owning each cell's sector, `-1` for none (obstacle, exhausted or no agent).
    pub sectors: Vec<i64>,
    pub confirmed: Vec<bool>,
    /// Confirmations with time and confirming agents.
    #[serde(default)]
    pub confirmations: Vec<Confirmation>,
    #[serde(default)]
    pub map_version: u64,
}

/// The JSON error body of every failed call: a short machine-readable `error` code and a
/// human-readable `detail`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ErrorBody {
    pub error: String,
    pub detail: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_request_parses_the_design_shape() {
        let json = r#"{"seq":3,"step":40,"position":[1,2],"battery":0.9,
            "scans":[{"cell":[1,3],"detected":true}]}"#;
        let r: ReportRequest = serde_json::from_str(json).unwrap();
        assert_eq!(r.seq, 3);
        assert_eq!(r.scans[0].cell, Cell::new(1, 3));
        assert!(r.known_version.is_none());
    }

    #[test]
    fn join_request_uses_lowercase_kinds() {
        let r: JoinRequest =
            serde_json::from_str(r#"{"kind":"drone","position":[0,0],"battery":1.0}"#).unwrap();
        assert_eq!(r.kind, AgentKind::Drone);
    }
}
