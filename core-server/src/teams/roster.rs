//! What `/status` shows of the other teams, as the teams task last folded them, and its
//! counters.

use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use xface_protocol::wire::TeamStatus;

use super::config::REMOTE_SEAT_TTL;
use super::fold::Remote;
use super::recovery;

/// One other team as last folded.
#[derive(Clone, Debug)]
struct Row {
    id: String,
    last_heard_ms: u64,
    cells_scanned: usize,
    confirmed: usize,
    agents: usize,
}

/// What `/status` shows of the other teams, plus counters; updated by the task.
#[derive(Debug, Default)]
pub struct Roster {
    rows: Mutex<Vec<Row>>,
    /// Messages folded (accepted).
    pub folded: AtomicU64,
    /// Messages refused (malformed, own echo, too many teams).
    pub rejected: AtomicU64,
    /// Messages published (acknowledged by the leaf).
    pub published: AtomicU64,
    /// Payload plus subject bytes of those.
    pub published_bytes: AtomicU64,
    /// What the watchdog did ([`recovery::RecoveryCounters`]).
    pub recovery: recovery::RecoveryCounters,
    /// [`TeamsConfig::remote_seat_ttl`] in ms; 0 until the task starts: [`REMOTE_SEAT_TTL`].
    pub(super) seat_ttl_ms: AtomicU64,
}

impl Roster {
    /// How long another team's seats count, in ms.
    pub fn seat_ttl_ms(&self) -> u64 {
        match self.seat_ttl_ms.load(Ordering::Relaxed) {
            0 => REMOTE_SEAT_TTL.as_millis() as u64,
            ms => ms,
        }
    }

    pub fn statuses(&self, now_ms: u64) -> Vec<TeamStatus> {
        let ttl_ms = self.seat_ttl_ms();
        let rows = self.rows.lock().unwrap_or_else(|e| e.into_inner());
        rows.iter()
            .map(|r| TeamStatus {
                id: r.id.clone(),
                last_heard_s: now_ms.saturating_sub(r.last_heard_ms) as f64 / 1000.0,
                cells_scanned: r.cells_scanned,
                confirmed: r.confirmed,
                // As `Remote::seats` counts them.
                agents: if now_ms.saturating_sub(r.last_heard_ms) <= ttl_ms {
                    r.agents
                } else {
                    0
                },
            })
            .collect()
    }

    pub(super) fn set(&self, remote: &Remote) {
        let rows = remote
            .rows()
            .map(
                |(id, last_heard_ms, cells_scanned, confirmed, agents)| Row {
                    id: id.to_owned(),
                    last_heard_ms,
                    cells_scanned,
                    confirmed,
                    agents,
                },
            )
            .collect();
        *self.rows.lock().unwrap_or_else(|e| e.into_inner()) = rows;
    }
}
