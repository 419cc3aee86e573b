//! How a core shares with the other teams: its team, its leaf node, the periods and bounds of
//! sharing, and why a NATS session ends.

use std::time::Duration;

/// How often remote changes are folded into the mission.
pub const FOLD_EVERY: Duration = Duration::from_millis(200);
/// How often the watchdog and the hub's `REGION` source are checked.
pub const WATCH_EVERY: Duration = Duration::from_secs(5);
/// How often the hub is looked for while it does not answer.
pub const HUB_PROBE_EVERY: Duration = Duration::from_secs(1);
/// How many times (at once, then one per [`HUB_PROBE_EVERY`]) a core that saw the hub come
/// back tells the others ([`super::messages::hub_back_subject`]): a plain message is lost while a leaf
/// is still reconnecting to the hub. The first to arrive is acted on, the repeats are not.
pub const HUB_BACK_SIGNALS: u32 = 3;
/// A core's signals closer together than this repeat one return of the hub.
pub const HUB_BACK_REPEAT_GAP: Duration = Duration::from_millis(1500);
/// Sources restarted through the hub this recently were set up with the hub back already:
/// a signal then changes nothing. Short, so that a second return soon after is not missed.
pub const HUB_BACK_FRESH: Duration = Duration::from_secs(1);
/// Heartbeat period.
pub const HEARTBEAT_EVERY: Duration = Duration::from_secs(5);
/// Most messages published per tick (the rest wait for the next).
pub const MAX_PUBLISH_PER_TICK: usize = 2048;
/// How long another team's agents keep their seats in this core's sectors after the team
/// was last heard from, by default (`remote_seat_ttl_s`): through a radio gap of a couple of
/// minutes the plan holds; after a longer silence this team searches that ground again.
pub const REMOTE_SEAT_TTL: Duration = Duration::from_secs(120);
/// How often the team models are looked at (own put, others read, merge).
pub const MODELS_EVERY: Duration = Duration::from_secs(1);
/// The hub's region stream.
pub const REGION: &str = "REGION";

/// Where and as whom this core shares.
#[derive(Clone, Debug)]
pub struct TeamsConfig {
    /// This team's id (`[a-z0-9_-]{1,32}`), also its leaf's JetStream domain.
    pub team: String,
    /// The leaf node's URL (credentials may be in it: `nats://user:pass@host:port`).
    pub url: String,
    /// The hub's JetStream domain.
    pub hub_domain: String,
    pub publish_every: Duration,
    /// How long another team's agents keep their seats after it was last heard from
    /// (`remote_seat_ttl_s`, default [`REMOTE_SEAT_TTL`]).
    pub remote_seat_ttl: Duration,
}

impl TeamsConfig {
    pub fn new(team: impl Into<String>, url: impl Into<String>) -> Self {
        Self {
            team: team.into(),
            url: url.into(),
            hub_domain: "hub".into(),
            publish_every: Duration::from_secs(1),
            remote_seat_ttl: REMOTE_SEAT_TTL,
        }
    }
}

/// Why a NATS session ended (the task logs it and starts another).
#[derive(Debug, thiserror::Error)]
pub enum TeamsError {
    #[error("--nats URL: {0}")]
    Url(String),
    #[error("connect: {0}")]
    Connect(#[from] async_nats::ConnectError),
    #[error("stream {0}: {1}")]
    Stream(&'static str, String),
    #[error("consumer: {0}")]
    Consumer(String),
}
