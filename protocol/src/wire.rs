//! The JSON wire types of the core's HTTP API (docs/http-api.md).
//!
//! Plain serde types shared by `xface-core` (which answers them) and `xface-agent` (which sends
//! them). Cells travel as `[x, y]`; row-major arrays index `y * width + x`. Binary traffic (model
//! uploads and the global model) does not live here: see the model format and the envelope.
//!
//! Field names are a contract; new fields are added with `#[serde(default)]` so an older peer
//! still parses a newer body.
//!
//! # Compatibility
//!
//! The protocol has a version, [`PROTOCOL_MAJOR`]`.`[`PROTOCOL_MINOR`], that an agent sends in
//! its join (an agent from before 1.1 sends none and counts as 1.0) and the core answers with
//! its own. Within one major version changes are additive: a peer ignores the fields it does
//! not know (no type here denies unknown fields), so a newer agent's extra fields reach an
//! older core harmlessly. A different major version is refused at join with `409` and the
//! error code `incompatible_protocol`. What still fails is what would change meaning: a wrong
//! type, an out-of-range value, an unknown agent kind.
//!
//! Integers in requests are at most [`MAX_JSON_INT`] (2^53 - 1) and may be written with a zero
//! fraction (`3.0`): JSON has one number type, and a peer that reads numbers as doubles (a
//! browser, many JSON libraries) can only hold integers that large exactly.

use serde::{Deserialize, Serialize};

use crate::picture::grid::Cell;
use crate::scenario::AgentKind;

/// HTTP header carrying the global model's version on `GET /v1/model` and on upload answers.
pub const MODEL_VERSION_HEADER: &str = "x-xface-model-version";

/// The protocol's major version: peers of different majors cannot talk (the core refuses the
/// join). Bumped only by a change an older peer would misread.
pub const PROTOCOL_MAJOR: u16 = 1;
/// The protocol's minor version: additive changes (new optional fields) within the major.
/// 1.1 added the version itself and the tolerance of unknown fields; 1.2 the report's
/// [`PositionFix`] and the `position_*` fields of [`AgentStatus`].
pub const PROTOCOL_MINOR: u16 = 2;

/// Largest integer a request may carry, 2^53 - 1: the largest that survives a JSON parser
/// reading numbers as doubles, and the largest a zero-fraction number (`3.0`) holds exactly.
pub const MAX_JSON_INT: u64 = (1 << 53) - 1;

/// A protocol version, `{"major": 1, "minor": 1}` on the wire.
///
/// An object rather than a `"1.1"` string: each part is a plain bounded integer that any JSON
/// schema states exactly, and there is no string syntax to parse or get wrong. Unknown fields
/// in it (a future `patch`) are ignored like everywhere else.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct ProtocolVersion {
    #[serde(deserialize_with = "json_int::u16")]
    pub major: u16,
    #[serde(deserialize_with = "json_int::u16")]
    pub minor: u16,
}

impl ProtocolVersion {
    /// What this build speaks.
    pub const CURRENT: Self = Self {
        major: PROTOCOL_MAJOR,
        minor: PROTOCOL_MINOR,
    };
    /// What a peer that sends no version speaks: everything before versions existed.
    pub const LEGACY: Self = Self { major: 1, minor: 0 };

    /// Whether a peer speaking `self` and one speaking `other` understand each other: the
    /// same major (minors differ only by fields the other side ignores).
    pub fn compatible_with(self, other: Self) -> bool {
        self.major == other.major
    }
}

impl std::fmt::Display for ProtocolVersion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{}", self.major, self.minor)
    }
}

/// `POST /v1/agents/{id}/join`: an agent announces itself (again) to the core.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JoinRequest {
    pub kind: AgentKind,
    /// Where the agent is now (normally the base).
    #[serde(deserialize_with = "json_int::cell")]
    pub position: Cell,
    /// Battery level in `[0, 1]`.
    pub battery: f64,
    /// The protocol version the agent speaks; absent (or `null`) from an agent before 1.1,
    /// which counts as [`ProtocolVersion::LEGACY`]. Left out when `None`, so such a join is
    /// byte for byte what a 1.0 core accepts.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub protocol: Option<ProtocolVersion>,
}

impl JoinRequest {
    /// The version the agent speaks, [`ProtocolVersion::LEGACY`] when it sent none.
    pub fn protocol(&self) -> ProtocolVersion {
        self.protocol.unwrap_or(ProtocolVersion::LEGACY)
    }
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
    /// The protocol version the core speaks; absent from a core before 1.1.
    #[serde(default)]
    pub protocol: Option<ProtocolVersion>,
}

/// One scanned cell in a report.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ScanReport {
    #[serde(deserialize_with = "json_int::cell")]
    pub cell: Cell,
    pub detected: bool,
}

/// `POST /v1/agents/{id}/report`: what an agent did since its last report.
///
/// Idempotent by `(id, seq)`: `seq` increases by one per new report; a report whose `seq` is at or
/// below the last applied one is a replay, answered but not applied again.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReportRequest {
    /// Per-agent report number, starting at 1, at most [`MAX_JSON_INT`].
    #[serde(deserialize_with = "json_int::u64")]
    pub seq: u64,
    /// The agent's step counter (one per decision); with the scenario's tick it gives mission
    /// time. At most [`MAX_JSON_INT`].
    #[serde(deserialize_with = "json_int::u64")]
    pub step: u64,
    #[serde(deserialize_with = "json_int::cell")]
    pub position: Cell,
    /// Battery level in `[0, 1]`.
    pub battery: f64,
    /// Cells scanned since the previous report (may be empty).
    #[serde(default)]
    pub scans: Vec<ScanReport>,
    /// The map version the agent already holds: the answer lists the cells changed after it.
    /// Absent: how far the core's last answer to this agent got (its `changes_through`).
    #[serde(default, deserialize_with = "json_int::opt_u64")]
    pub known_version: Option<u64>,
    /// The [`Assignment::sector_fingerprint`] of the sector the agent holds: while that is
    /// still its sector, the answer leaves the cells out (`sector_omitted`).
    #[serde(default, deserialize_with = "json_int::opt_u64")]
    pub known_sector: Option<u64>,
    /// Where `position` came from, when a positioning device (GPS) gave it; absent: the
    /// position is the agent's own (simulated), as before 1.2. Left out when `None`, so a
    /// simulated agent's report is what a 1.0 core accepts.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fix: Option<PositionFix>,
}

/// The state of an agent's positioning device at a report (`xface-agent --gpsd`).
///
/// With `valid` false the device has no fix now and `position` is the last cell it had one
/// in: the core shows it stale. An agent never reports a position it did not measure.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PositionFix {
    /// The device has a fix now (gpsd: a TPV with mode 2 or 3 on the grid, fresh).
    pub valid: bool,
    /// Estimated horizontal error of the last fix, metres (gpsd's `eph`); `None` when the
    /// device gives none. In `[0, MAX_ACCURACY_M]`.
    #[serde(default)]
    pub accuracy_m: Option<f64>,
    /// Seconds since the last valid fix when the report was made (0 while fixed); in
    /// `[0, MAX_AGE_S]`.
    pub age_s: f64,
}

impl PositionFix {
    /// Largest `accuracy_m` a report may carry: 1000 km, past any meaningful GPS error.
    pub const MAX_ACCURACY_M: f64 = 1.0e6;
    /// Largest `age_s` a report may carry: about 115 days, longer than any mission.
    pub const MAX_AGE_S: f64 = 1.0e7;

    /// Why the values are out of bounds, if they are.
    pub fn invalid_reason(&self) -> Option<String> {
        if let Some(a) = self.accuracy_m
            && !(a.is_finite() && (0.0..=Self::MAX_ACCURACY_M).contains(&a))
        {
            return Some(format!(
                "fix.accuracy_m {a} is not in [0, {}]",
                Self::MAX_ACCURACY_M
            ));
        }
        if !(self.age_s.is_finite() && (0.0..=Self::MAX_AGE_S).contains(&self.age_s)) {
            return Some(format!(
                "fix.age_s {} is not in [0, {}]",
                self.age_s,
                Self::MAX_AGE_S
            ));
        }
        None
    }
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
    /// The learned prior's share of the prior in use against the nominal (uniform) one: the
    /// posterior probability, given the team's scans, that the learned prior describes the
    /// area (`Belief::learned_share`). A core without the weighing sends none: its prior was
    /// the learned one alone, 1.
    #[serde(default = "whole_share")]
    pub learned_prior_share: f64,
}

fn whole_share() -> f64 {
    1.0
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
    pub fn of(b: &crate::picture::belief::Belief) -> Self {
        let (model, shipped) = b.prior_model();
        Self {
            false_alarm_prob: b.estimate().fa,
            detection_prob: KindValues::from_array(b.estimate().pd),
            nominal_false_alarm_prob: b.nominal().fa,
            nominal_detection_prob: KindValues::from_array(b.nominal().pd),
            prior_version: shipped.version,
            prior_weights: model.weights.to_vec(),
            refits: b.refits(),
            learned_prior_share: b.learned_share(),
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
    /// The agent's last report said its positioning device has no fix: `position` is the
    /// last cell it had one in. `false`: it had a fix. `None`: its reports carry no fix (the
    /// position is its own, simulated), or not known since the core started (the fix state
    /// is live, not journaled: it returns with the agent's next report).
    #[serde(default)]
    pub position_stale: Option<bool>,
    /// Estimated horizontal error of the agent's last fix, metres; `None` when unknown.
    #[serde(default)]
    pub position_accuracy_m: Option<f64>,
    /// Seconds since the agent's last valid fix, as of this answer; `None` when unknown.
    #[serde(default)]
    pub position_age_s: Option<f64>,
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
    /// The hierarchical federation (`--team`/`--nats`): the team's own model and the last
    /// region merge of all teams' models.
    #[serde(default)]
    pub region_model: RegionModelStatus,
    /// The same for the survivor prior: the team's own adapted prior and the last region
    /// merge of all teams' priors, the belief's anchor.
    #[serde(default)]
    pub region_prior: RegionPriorStatus,
    /// Every cell the team thinks may hold a survivor: confirmed cells, and pending finds
    /// (unconfirmed, posterior above 0.5), in order of their first positive.
    #[serde(default)]
    pub finds: Vec<Find>,
}

/// Where a find stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FindState {
    /// Posterior above 0.5, not (yet) confirmed: worth a rescan.
    Pending,
    /// The confirmation rule held: `scan_requirement` positives and the posterior at
    /// `confirm_posterior`. Still a sensor's word: a crew is sent on a verified find.
    Confirmed,
    /// A person confirmed it: the commander's verdict (`POST /v1/finds/verdict`) or a
    /// responder who found someone there. Final.
    Verified,
    /// The commander judged it a false alarm: the belief takes the cell as empty.
    Rejected,
}

/// What a responder pressed on the phone page (`GET /responder`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PressAction {
    /// Where the phone is, nothing else.
    Position,
    /// Searched here, nobody: a negative scan by a responder.
    Nobody,
    /// Found someone here (alive or deceased): a verified find.
    Found,
    /// Can't reach here (a hazard): the cell leaves planning.
    Blocked,
}

/// The state of a person a responder found.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FoundState {
    Alive,
    Deceased,
}

/// `POST /v1/responder/press`: one press (or position fix) from a responder's phone. The
/// core places it on the grid through `[geo]`; it counts as that responder's report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PressRequest {
    /// Numbered by the page from the assignment's `last_seq + 1`; at or below the last
    /// applied one it is a replay: answered, not applied again. At most [`MAX_JSON_INT`].
    #[serde(deserialize_with = "json_int::u64")]
    pub seq: u64,
    /// WGS84 degrees, from the phone's Geolocation API.
    pub lat: f64,
    pub lon: f64,
    /// The fix's accuracy (metres), as the phone reports it.
    #[serde(default)]
    pub accuracy_m: Option<f64>,
    pub action: PressAction,
    /// With `found`: alive (default) or deceased.
    #[serde(default)]
    pub found: Option<FoundState>,
    /// At most [`MAX_NOTE_CHARS`].
    #[serde(default)]
    pub note: Option<String>,
    /// The responder's id, on a core without a token file only (with one, the token names
    /// it).
    #[serde(default, deserialize_with = "json_int::opt_u64")]
    pub id: Option<u64>,
}

/// Where a responder is sent: the target cell, its MGRS reference and its centre.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TargetPlace {
    pub cell: Cell,
    pub mgrs: Option<String>,
    pub lat: f64,
    pub lon: f64,
}

/// A responder's assignment (`GET /v1/responder/assignment`, and every press's answer).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResponderAssignment {
    pub id: u32,
    /// The last press number applied (0: none): the page numbers on from it.
    pub last_seq: u64,
    /// The cell the core has the responder in (none before its first press).
    pub cell: Option<Cell>,
    /// Where to search next (none: nothing left, or not joined yet).
    pub target: Option<TargetPlace>,
    /// With a press: it had been applied before (a replay).
    #[serde(default)]
    pub duplicate: bool,
    pub map_version: u64,
}

/// The commander's word on a find (`POST /v1/finds/verdict`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// Someone is there (seen, heard, reached): the find is confirmed for good.
    Verified,
    /// Nobody is there: the sensors that saw the cell raised false alarms.
    Rejected,
}

/// Longest note a verdict or a responder's press may carry, in characters.
pub const MAX_NOTE_CHARS: usize = 500;

/// `POST /v1/finds/verdict`: the commander's verdict on a pending or sensor-confirmed find.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VerdictRequest {
    #[serde(deserialize_with = "json_int::cell")]
    pub cell: Cell,
    pub verdict: Verdict,
    /// On what evidence, in the commander's words (at most [`MAX_NOTE_CHARS`]).
    #[serde(default)]
    pub note: Option<String>,
}

/// The answer to a verdict.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VerdictResponse {
    pub cell: Cell,
    /// The find's state now: `verified` or `rejected`.
    pub state: FindState,
    /// The map version the change was made at.
    pub map_version: u64,
    /// `true` when the find already stood so: nothing changed.
    pub unchanged: bool,
}

/// Who settled a find and how (`/status` `finds[].verdict`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FindVerdict {
    pub verdict: Verdict,
    /// `commander`, or `agent N` for a responder who found someone.
    pub by: String,
    #[serde(default)]
    pub note: String,
    /// Wall-clock time, milliseconds since the Unix epoch.
    pub at_ms: u64,
    /// Mission time when it was given.
    pub time_s: f64,
}

/// Posterior above which an unconfirmed cell is a pending find.
pub const PENDING_FIND_POSTERIOR: f64 = 0.5;

/// One find of `/status`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Find {
    pub cell: Cell,
    pub state: FindState,
    /// P(survivor | the cell's scans) as confirmation judges it (the belief's sensor model,
    /// its false-alarm rate taken cautiously high while uncertain); for a confirmed cell, as
    /// it stood when it was confirmed.
    pub posterior: f64,
    /// Positive detections of the cell, all agents.
    pub positives: u32,
    /// Scans of the cell, all agents (and other teams').
    pub scans: u32,
    /// Mission time of its first positive.
    pub first_s: f64,
    /// The person's word on it, for `verified` and `rejected`.
    #[serde(default)]
    pub verdict: Option<FindVerdict>,
}

/// `/status`'s `region_prior`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RegionPriorStatus {
    /// The version of the team's own adapted prior (its belief's refit count: what the team
    /// shares); `None` before the first refit.
    pub team_prior_version: Option<u64>,
    /// The last region prior's version (installs counted from 1).
    pub version: Option<u64>,
    /// The teams it took in, by id (`samples`: their labelled cells; `reliability`: 1).
    pub teams: Vec<RegionTeamStatus>,
    /// Teams it left out (another architecture, bad values).
    pub skipped: Vec<String>,
    /// Its weights, the belief's anchor, in `belief::FEATURE_NAMES` order (empty before).
    pub weights: Vec<f64>,
}

/// `/status`'s `region_model`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RegionModelStatus {
    /// The global version of the newest model made by a local round (what the team shares).
    pub team_model_version: Option<u64>,
    /// The global version the last region merge was installed as.
    pub version: Option<u64>,
    /// The teams that merge took in, by id.
    pub teams: Vec<RegionTeamStatus>,
    /// Teams it left out (another architecture, bad values).
    pub skipped: Vec<String>,
}

/// One team's model (or prior) as the last region merge took it in.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RegionTeamStatus {
    pub id: String,
    /// That team's own model (or prior) version.
    pub version: u64,
    /// Uploads merged into it (a prior: the free cells the team scanned).
    pub samples: u64,
    /// Their mean Eq. 3 weight; the team weighs `samples x reliability`.
    pub reliability: f64,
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
    /// The team's agents this core's sectors make room for (0 once the team went silent for
    /// longer than the seats are kept).
    #[serde(default)]
    pub agents: usize,
}

/// One confirmed survivor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Confirmation {
    pub cell: Cell,
    /// Mission time of the confirming report.
    pub time_s: f64,
    /// Agents whose positives confirmed the cell, in order.
    pub agents: Vec<u32>,
    /// The posterior when it was confirmed (1 for another team's confirmation).
    #[serde(default = "one")]
    pub posterior: f64,
}

fn one() -> f64 {
    1.0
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

/// Lenient readers of the integers in requests.
///
/// JSON has one number type: `3`, `3.0` and `3e0` are the same number, and a JSON Schema
/// `integer` admits all three. serde's own readers refuse the last two, so these accept any
/// number with a zero fraction, within bounds (at most [`MAX_JSON_INT`] for `u64`, where a
/// double is still exact). Each asks the format for the integer type it wants
/// (`deserialize_u64`, ...), so a non-self-describing format such as postcard still works.
mod json_int {
    use std::fmt;

    use serde::Deserializer;
    use serde::de::{self, DeserializeSeed, Error, IgnoredAny, SeqAccess, Unexpected, Visitor};

    use super::MAX_JSON_INT;
    use crate::picture::grid::Cell;

    /// An integer in `[0, max]`, written as an integer or as a number with a zero fraction.
    struct UpTo(u64);

    impl<'de> Visitor<'de> for UpTo {
        type Value = u64;

        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            write!(f, "an integer in [0, {}]", self.0)
        }

        fn visit_u64<E: Error>(self, v: u64) -> Result<u64, E> {
            if v <= self.0 {
                Ok(v)
            } else {
                Err(E::invalid_value(Unexpected::Unsigned(v), &self))
            }
        }

        fn visit_i64<E: Error>(self, v: i64) -> Result<u64, E> {
            match u64::try_from(v) {
                Ok(u) => self.visit_u64(u),
                Err(_) => Err(E::invalid_value(Unexpected::Signed(v), &self)),
            }
        }

        fn visit_f64<E: Error>(self, v: f64) -> Result<u64, E> {
            // `max` is at most 2^53 - 1, exact as a double, so the comparison is exact too.
            if v.fract() == 0.0 && v >= 0.0 && v <= self.0 as f64 {
                Ok(v as u64)
            } else {
                Err(E::invalid_value(Unexpected::Float(v), &self))
            }
        }
    }

    pub fn u64<'de, D: Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
        d.deserialize_u64(UpTo(MAX_JSON_INT))
    }

    pub fn u16<'de, D: Deserializer<'de>>(d: D) -> Result<u16, D::Error> {
        // UpTo(u16::MAX) only yields values that fit.
        d.deserialize_u16(UpTo(u64::from(u16::MAX)))
            .map(|v| u16::try_from(v).unwrap_or(u16::MAX))
    }

    struct Opt;

    impl<'de> Visitor<'de> for Opt {
        type Value = Option<u64>;

        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            write!(f, "null or an integer in [0, {MAX_JSON_INT}]")
        }

        fn visit_none<E: Error>(self) -> Result<Self::Value, E> {
            Ok(None)
        }

        fn visit_unit<E: Error>(self) -> Result<Self::Value, E> {
            Ok(None)
        }

        fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
            u64(d).map(Some)
        }
    }

    pub fn opt_u64<'de, D: Deserializer<'de>>(d: D) -> Result<Option<u64>, D::Error> {
        d.deserialize_option(Opt)
    }

    /// One coordinate of a cell.
    struct Coord;

    impl<'de> DeserializeSeed<'de> for Coord {
        type Value = u16;

        fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<u16, D::Error> {
            u16(d)
        }
    }

    struct CellVisitor;

    impl<'de> Visitor<'de> for CellVisitor {
        type Value = Cell;

        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str("a cell [x, y] of two integers in [0, 65535]")
        }

        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Cell, A::Error> {
            let x = seq
                .next_element_seed(Coord)?
                .ok_or_else(|| de::Error::invalid_length(0, &self))?;
            let y = seq
                .next_element_seed(Coord)?
                .ok_or_else(|| de::Error::invalid_length(1, &self))?;
            if seq.next_element::<IgnoredAny>()?.is_some() {
                return Err(de::Error::invalid_length(3, &self));
            }
            Ok(Cell::new(x, y))
        }
    }

    /// A cell as [`Cell`]'s own `[x, y]` form, with lenient coordinates.
    pub fn cell<'de, D: Deserializer<'de>>(d: D) -> Result<Cell, D::Error> {
        d.deserialize_tuple(2, CellVisitor)
    }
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
        // Sent by an agent from before versions: 1.0.
        assert_eq!(r.protocol(), ProtocolVersion::LEGACY);
    }

    #[test]
    fn unknown_fields_of_a_newer_peer_are_ignored() {
        let r: JoinRequest = serde_json::from_str(
            r#"{"kind":"robot","position":[1,2],"battery":0.5,"wings":2,
                "protocol":{"major":1,"minor":9,"patch":3}}"#,
        )
        .unwrap();
        assert_eq!(r.protocol(), ProtocolVersion { major: 1, minor: 9 });
        assert!(r.protocol().compatible_with(ProtocolVersion::CURRENT));
        let r: ReportRequest = serde_json::from_str(
            r#"{"seq":1,"step":2,"position":[0,0],"battery":1,"heading":90,
                "scans":[{"cell":[0,1],"detected":false,"confidence":0.9}]}"#,
        )
        .unwrap();
        assert_eq!(r.scans.len(), 1);
        assert!(!ProtocolVersion { major: 2, minor: 0 }.compatible_with(ProtocolVersion::CURRENT));
    }

    #[test]
    fn a_join_from_this_build_names_its_version_and_one_without_leaves_it_out() {
        let mut r = JoinRequest {
            kind: AgentKind::Drone,
            position: Cell::new(0, 0),
            battery: 1.0,
            protocol: Some(ProtocolVersion::CURRENT),
        };
        let v = serde_json::to_value(&r).unwrap();
        assert_eq!(
            v["protocol"],
            serde_json::json!({"major": PROTOCOL_MAJOR, "minor": PROTOCOL_MINOR})
        );
        r.protocol = None;
        let v = serde_json::to_value(&r).unwrap();
        assert!(v.get("protocol").is_none(), "{v}");
    }

    #[test]
    fn a_report_without_a_fix_is_what_older_cores_read_and_one_with_a_fix_is_bounded() {
        let mut r: ReportRequest =
            serde_json::from_str(r#"{"seq":1,"step":0,"position":[0,0],"battery":1}"#).unwrap();
        assert_eq!(r.fix, None);
        assert!(serde_json::to_value(&r).unwrap().get("fix").is_none());
        r = serde_json::from_str(
            r#"{"seq":1,"step":0,"position":[0,0],"battery":1,"fix":{"valid":true,"age_s":0}}"#,
        )
        .unwrap();
        let fix = r.fix.unwrap();
        assert_eq!((fix.valid, fix.accuracy_m), (true, None));
        assert_eq!(fix.invalid_reason(), None);
        for (accuracy_m, age_s) in [
            (Some(-1.0), 0.0),
            (Some(f64::NAN), 0.0),
            (Some(2.0e6), 0.0),
            (None, -0.5),
            (None, f64::INFINITY),
            (None, 2.0e7),
        ] {
            let f = PositionFix {
                valid: false,
                accuracy_m,
                age_s,
            };
            assert!(f.invalid_reason().is_some(), "{f:?}");
        }
    }

    #[test]
    fn integers_may_have_a_zero_fraction_but_stay_in_bounds() {
        let parse = |seq: &str, cell: &str| {
            serde_json::from_str::<ReportRequest>(&format!(
                r#"{{"seq":{seq},"step":0,"position":{cell},"battery":0.5,"known_version":2.0}}"#
            ))
        };
        let r = parse("3.0", "[1.0, 2e0]").unwrap();
        assert_eq!(
            (r.seq, r.position, r.known_version),
            (3, Cell::new(1, 2), Some(2))
        );
        assert_eq!(
            parse("9007199254740991", "[0,0]").unwrap().seq,
            MAX_JSON_INT
        );
        for (seq, cell) in [
            ("3.5", "[0,0]"),
            ("-1", "[0,0]"),
            ("9007199254740992", "[0,0]"),
            ("9007199254740992.0", "[0,0]"),
            ("1", "[0.5,0]"),
            ("1", "[65536,0]"),
            ("1", "[-1,0]"),
            ("1", "[0]"),
            ("1", "[0,0,0]"),
            ("1", "\"0,0\""),
        ] {
            assert!(parse(seq, cell).is_err(), "{seq} {cell}");
        }
        let r: ReportRequest = serde_json::from_str(
            r#"{"seq":1,"step":0,"position":[0,0],"battery":0.5,"known_version":null}"#,
        )
        .unwrap();
        assert_eq!((r.known_version, r.known_sector), (None, None));
    }

    #[test]
    fn lenient_fields_still_round_trip_through_postcard() {
        let r = ReportRequest {
            seq: 7,
            step: 9,
            position: Cell::new(3, 4),
            battery: 0.25,
            scans: vec![ScanReport {
                cell: Cell::new(5, 6),
                detected: true,
            }],
            known_version: Some(11),
            known_sector: None,
            // Present: postcard is not self-describing, so a field left out when `None`
            // (`skip_serializing_if`) only round-trips when it is there.
            fix: Some(PositionFix {
                valid: false,
                accuracy_m: Some(3.5),
                age_s: 12.0,
            }),
        };
        let bytes = postcard::to_stdvec(&r).unwrap();
        assert_eq!(postcard::from_bytes::<ReportRequest>(&bytes).unwrap(), r);
    }
}
