//! What the agent is told ([`AgentConfig`]), why it stops early ([`RuntimeError`]) and what
//! it did ([`Summary`], `DATA_DIR/summary.json`).

use std::path::PathBuf;
use std::time::Duration;

use serde::Serialize;
use thiserror::Error;
use xface_protocol::scenario::AgentKind;
use xface_protocol::wire::ProtocolVersion;

use super::gps::{GpsCounters, Guidance};
use super::link::{LinkError, LinkSetupError, LinkStats};
use super::queue::QueueError;
use crate::shipped_prior::PriorLoadError;

/// Everything `xface-agent` is told.
#[derive(Clone, Debug)]
pub struct AgentConfig {
    pub id: u32,
    /// Base URL of the core.
    pub core: String,
    pub scenario: PathBuf,
    pub token: Option<String>,
    /// The mission CA of the startup kit (PEM): the only root an `https://` core may use.
    pub ca: Option<PathBuf>,
    /// Default: the scenario's kind for this agent's index (`id - 1`).
    pub kind: Option<AgentKind>,
    /// Start from this model instead of the core's global one.
    pub model: Option<PathBuf>,
    /// The survivor prior of the local belief: a prior model file (`.xfm`), `none` for the
    /// uniform prior, `None` for the shipped one (the same as the core's `--prior`).
    pub prior: Option<String>,
    pub loss: f64,
    pub delay: Duration,
    pub jitter: Duration,
    /// Wall time of one tick; `None`: the scenario's real tick (20 s).
    pub tick: Option<Duration>,
    /// The team's mission seed (the core's `--seed`).
    pub seed: u64,
    pub data_dir: PathBuf,
    /// Decisions between model uploads; `None`: 1000 team steps shared over the scenario's
    /// team (docs/paper.md: "every 1000 agent steps").
    pub sync_every: Option<u64>,
    /// Exploration rate of the live agent.
    pub epsilon: f32,
    /// One learner update every this many decisions.
    pub train_every: u64,
    /// How long the agent waits at start for a model and at the end for its queue to drain
    /// and the last round to close.
    pub wait: Duration,
    pub timeout: Duration,
    pub queue_capacity: usize,
    /// At the end, how long the global version must stay unchanged (with every agent done)
    /// before the agent takes it as final; longer than the core's round deadline.
    pub settle: Duration,
    /// `HOST:PORT` of gpsd: the position comes from its fixes, in real time, and the core's
    /// target is guidance for the operator (`runtime::gps`); `None`: simulated moves.
    pub gpsd: Option<String>,
    /// With `gpsd`: a fix older than this counts as none.
    pub gps_stale: Duration,
}

impl AgentConfig {
    /// Defaults for everything but the identity, the core and the scenario.
    pub fn new(id: u32, core: impl Into<String>, scenario: impl Into<PathBuf>) -> Self {
        Self {
            id,
            core: core.into(),
            scenario: scenario.into(),
            token: None,
            ca: None,
            kind: None,
            model: None,
            prior: None,
            loss: 0.0,
            delay: Duration::ZERO,
            jitter: Duration::ZERO,
            tick: None,
            seed: 0,
            data_dir: PathBuf::from(format!("xface-agent-{id}")),
            sync_every: None,
            epsilon: 0.02,
            train_every: 4,
            wait: Duration::from_secs(120),
            settle: Duration::from_secs(35),
            timeout: Duration::from_secs(5),
            queue_capacity: 4096,
            gpsd: None,
            gps_stale: Duration::from_secs(3),
        }
    }
}

/// Why the agent stopped before the end of its mission.
#[derive(Debug, Error)]
pub enum RuntimeError {
    #[error("{0}")]
    Config(String),
    #[error(transparent)]
    Scenario(#[from] xface_protocol::scenario::ScenarioError),
    #[error("prior: {0}")]
    Prior(#[from] PriorLoadError),
    #[error("model: {0}")]
    Model(String),
    #[error(transparent)]
    Queue(#[from] QueueError),
    #[error("link: {0}")]
    Link(#[from] LinkError),
    #[error(transparent)]
    LinkSetup(#[from] LinkSetupError),
    /// The core speaks another major protocol version: retrying cannot help.
    #[error("the core refused this agent's protocol {ours} (incompatible_protocol): {0}", ours = ProtocolVersion::CURRENT)]
    IncompatibleProtocol(String),
    #[error("learner: {0}")]
    Learner(String),
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
}

/// What the agent did, written to `DATA_DIR/summary.json` at the end.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub id: u32,
    pub kind: AgentKind,
    /// Ticks run in this process (a restarted agent resumes at its last report's tick).
    pub ticks: u32,
    pub start_tick: u32,
    pub decisions: u64,
    pub acked_seq: u64,
    pub acked_reports: u64,
    pub acked_scans: u64,
    pub pending_reports: usize,
    pub model_version: Option<u64>,
    pub uploads: u64,
    pub uploads_ok: u64,
    pub fetches: u64,
    pub learner_updates: u64,
    pub last_upload_bytes: usize,
    pub coverage_local: f64,
    pub link: LinkStats,
    pub wall_s: f64,
    /// Bytes sent plus received per simulated mission hour.
    pub bytes_per_mission_hour: f64,
    /// With `--gpsd`: the last guidance given (`None` before the core gave a target).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub guidance: Option<Guidance>,
    /// With `--gpsd`: what the gpsd client saw.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gps: Option<GpsCounters>,
}
