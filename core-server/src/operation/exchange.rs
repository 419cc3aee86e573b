//! What the board takes from an agent and answers it, and what it holds of its finds, in the
//! mission's own terms.
//!
//! The API layer maps these from and to the wire types (`crate::api::mapping` for agents'
//! requests and answers, `crate::outputs::view` for `/status` and `/coverage`), and the journal
//! keeps its own layout of them (`crate::store::layout`): a field added to the JSON API changes
//! neither the board nor the journal, and the board never sees what only shapes the HTTP body
//! (a `truncated` flag that follows from two versions, the protocol version of a join).

use serde::{Deserialize, Serialize};
use xface_protocol::picture::belief::{Belief, FEATURES};
use xface_protocol::picture::grid::Cell;
use xface_protocol::scenario::AgentKind;

/// An agent joining (or joining again): what it is and where it stands.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Joining {
    pub kind: AgentKind,
    pub position: Cell,
    /// In `[0, 1]` (checked at the edge).
    pub battery: f64,
}

/// One scan an agent completed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Scan {
    pub cell: Cell,
    pub detected: bool,
}

/// What an agent did since its last report: all that the state is folded from. Numbered per
/// agent from 1; a number at or below the last applied one is a replay.
#[derive(Clone, Debug, PartialEq)]
pub struct AgentReport {
    pub seq: u64,
    /// The agent's decision counter: with the scenario's tick, mission time.
    pub step: u64,
    pub position: Cell,
    pub battery: f64,
    pub scans: Vec<Scan>,
}

/// What the agent says it already holds. It shapes the answer only, never the state, so it is
/// neither folded nor journaled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Held {
    /// The map version it holds: the answer lists the cells changed after it. `None`: how far
    /// the core's last answer to this agent got.
    pub map_version: Option<u64>,
    /// The fingerprint of the sector it holds: while that is still its sector, the cells are
    /// left out of the answer.
    pub sector: Option<u64>,
}

/// An agent's sector and where it should go next.
#[derive(Clone, Debug, PartialEq)]
pub struct Tasking {
    /// Increases whenever the sectors are recomputed.
    pub sector_version: u64,
    /// The sector's cells in row-major order, or `None` when the agent holds them already
    /// ([`Held::sector`] is `fingerprint`).
    pub sector: Option<Vec<Cell>>,
    /// The sector's fingerprint (`xface_protocol::wire::sector_fingerprint`).
    pub fingerprint: u64,
    pub next_target: Option<Cell>,
}

/// One cell as it stands after a change.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CellState {
    pub cell: Cell,
    /// P(survivor): the belief's posterior.
    pub heat: f64,
    pub scans: u32,
    pub positives: u32,
    pub confirmed: bool,
}

/// The team's sensor model and survivor prior as one answer reports them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorReading {
    /// The calibrated false-alarm rate and detection rate per kind (responder, drone, robot).
    pub false_alarm_prob: f64,
    pub detection_prob: [f64; 3],
    /// What the scenario file states.
    pub nominal_false_alarm_prob: f64,
    pub nominal_detection_prob: [f64; 3],
    /// The shipped prior's version and the learned prior's weights.
    pub prior_version: u64,
    pub prior_weights: [f64; FEATURES],
    pub refits: u64,
    /// The learned prior's share against the shipped one.
    pub learned_prior_share: f64,
}

impl SensorReading {
    pub fn of(b: &Belief) -> Self {
        let (model, shipped) = b.prior_model();
        Self {
            false_alarm_prob: b.estimate().fa,
            detection_prob: b.estimate().pd,
            nominal_false_alarm_prob: b.nominal().fa,
            nominal_detection_prob: b.nominal().pd,
            prior_version: shipped.version,
            prior_weights: model.weights,
            refits: b.refits(),
            learned_prior_share: b.learned_share(),
        }
    }
}

/// The answer to an agent's report.
#[derive(Clone, Debug, PartialEq)]
pub struct ReportAnswer {
    /// The report's number, echoed.
    pub seq: u64,
    /// It had been applied before: nothing changed.
    pub duplicate: bool,
    pub tasking: Tasking,
    /// The current map version.
    pub map_version: u64,
    /// The cells changed after the version the agent holds, oldest change first...
    pub changes: Vec<CellState>,
    /// ...complete through this version: `map_version`, or less when the list was cut
    /// (`MissionConfig::max_changes`) and the next answers page through the rest.
    pub changes_through: u64,
    /// Cells this report confirmed.
    pub confirmed: Vec<Cell>,
    /// The global model's version, for the agent to fetch when it is behind.
    pub model_version: Option<u64>,
    /// Where the other active agents of the team stand.
    pub teammates: Vec<Cell>,
    pub belief: SensorReading,
}

/// The answer to a join.
#[derive(Clone, Debug, PartialEq)]
pub struct JoinAnswer {
    pub id: u32,
    /// The last report number applied for this agent (0: none), so a restarted agent goes on
    /// numbering after it.
    pub last_seq: u64,
    pub tasking: Tasking,
    pub map_version: u64,
    pub model_version: Option<u64>,
}

/// One confirmed survivor. Part of the snapshot: its serde layout is the journal's (the golden
/// bytes in `crate::store::layout`'s tests).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConfirmedCell {
    pub cell: Cell,
    /// Mission time of the confirming report.
    pub time_s: f64,
    /// Agents whose positives confirmed the cell, in order (empty for another team's).
    pub agents: Vec<u32>,
    /// The posterior when it was confirmed (1 for another team's confirmation).
    pub posterior: f64,
}

/// Where a find stands, in the board's terms (the wire's `FindState`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FindStatus {
    Pending,
    /// The sensors' confirmation rule held.
    Confirmed,
    /// A person's word: someone is there.
    Verified,
    /// The commander's word: nobody is there.
    Rejected,
}

/// A cell the team's agents detected that is confirmed, or pending with a posterior above
/// `xface_protocol::wire::PENDING_FIND_POSTERIOR`, or that a person gave a verdict on.
#[derive(Clone, Debug, PartialEq)]
pub struct Finding {
    pub cell: Cell,
    pub status: FindStatus,
    /// What confirmation judges: the cautious posterior (for a confirmed cell, as it stood
    /// when it was confirmed; 1 verified, 0 rejected).
    pub posterior: f64,
    /// Positives and scans of the cell, all agents.
    pub positives: u32,
    pub scans: u32,
    /// Mission time of its first positive (of the verdict, for a cell nobody detected).
    pub first_s: f64,
    pub verdict: Option<VerdictRecord>,
}

/// Who did what the mission log records. Part of the snapshot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Actor {
    /// The holder of the commander token.
    Commander,
    /// An agent, a responder's phone included, by id.
    Agent(u32),
    /// The core itself (assignments).
    Core,
}

impl std::fmt::Display for Actor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Commander => f.write_str("commander"),
            Self::Agent(id) => write!(f, "agent {id}"),
            Self::Core => f.write_str("core"),
        }
    }
}

/// A person's word on a find.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Verdict {
    Verified,
    Rejected,
}

/// A verdict as the board keeps it (snapshot layout: the journal's golden bytes).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VerdictRecord {
    pub verdict: Verdict,
    pub by: Actor,
    pub note: String,
    /// Wall clock (ms since the Unix epoch) and mission time when it was given.
    pub at_ms: u64,
    pub time_s: f64,
}

/// A verdict to apply.
#[derive(Clone, Debug, PartialEq)]
pub struct VerdictOrder {
    pub cell: Cell,
    pub verdict: Verdict,
    pub by: Actor,
    pub note: String,
}

/// What applying a verdict did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct VerdictAnswer {
    pub status: FindStatus,
    pub map_version: u64,
    /// The find already stood so: nothing changed (a retried request).
    pub unchanged: bool,
}

/// A responder's word on a cell, besides its scans.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum FieldWord {
    /// Searched, nobody here.
    Searched,
    /// Can't reach (a hazard): the cell leaves planning.
    Blocked { note: String },
}

/// One line of the mission's activity log (`GET /v1/export/ics214`). Part of the snapshot.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogEntry {
    /// Wall clock, ms since the Unix epoch, of the record that made it.
    pub at_ms: u64,
    /// Mission time.
    pub time_s: f64,
    pub by: Actor,
    pub activity: Activity,
}

/// What happened.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Activity {
    /// A cell's first positive: a find opened.
    Detected { cell: Cell },
    /// The sensors' confirmation rule held at a posterior.
    Confirmed { cell: Cell, posterior: f64 },
    /// A person's verdict.
    Judged {
        cell: Cell,
        verdict: Verdict,
        note: String,
    },
    /// An agent was given a target (none: nothing left to search for it).
    Assigned { agent: u32, target: Option<Cell> },
    /// A responder searched a cell and found nobody.
    Searched { cell: Cell },
    /// A responder could not reach a cell: it is blocked for planning.
    Blocked { cell: Cell, note: String },
}
