//! The shared state handle: mission and federation behind one lock, plus recovery.
//!
//! Why a std `Mutex` rather than tokio's: every critical section is short, CPU-only work (fold a
//! report, build a status body) and never awaits, so a blocking lock is cheaper and cannot be
//! held across an `.await` by construction. The journal's writer thread takes it per command;
//! read handlers take it to copy out what they serve and serialise outside it.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use xface_protocol::picture::belief::PriorModel;

use crate::metrics::Metrics;
use crate::operation::board::{Mission, MissionSnapshot};
use crate::operation::exchange::{AgentReport, Joining, VerdictOrder};
use crate::operation::federation::{self, FedSnapshot, Federation, RegionMerge};
use crate::store::journal::Record;

/// Mission plus federation: everything the journal rebuilds.
#[derive(Debug)]
pub struct Core {
    pub mission: Mission,
    pub fed: Federation,
}

/// What a snapshot file holds.
#[derive(Serialize, Deserialize)]
pub struct CoreSnapshot {
    pub mission: MissionSnapshot,
    pub fed: FedSnapshot,
}

/// Why recovery could not rebuild the state.
#[derive(Debug, thiserror::Error)]
pub enum RecoverError {
    #[error("snapshot does not decode: {0}")]
    Snapshot(String),
    #[error("snapshot was taken for another map (scenario or seed changed)")]
    WrongMap,
    #[error("journal round {version} holds a bad model: {reason}")]
    Model { version: u64, reason: String },
    #[error("journal region prior {version} holds a bad prior model: {reason}")]
    Prior { version: u64, reason: String },
}

impl Core {
    /// Applies one journal record during recovery (the same functions the live path uses).
    pub fn replay(&mut self, record: Record) -> Result<(), RecoverError> {
        match record {
            Record::Join {
                id,
                kind,
                position,
                battery,
                at_ms,
            } => {
                let joining = Joining {
                    kind: kind.into(),
                    position: position.into(),
                    battery,
                };
                self.mission.apply_join(id, &joining, at_ms);
            }
            Record::Report { id, at_ms, report } => {
                // Only acknowledged reports are journaled; each applied once at write time.
                let _ = self
                    .mission
                    .apply_report(id, &AgentReport::from(report), at_ms);
            }
            Record::Upload { agent, at_ms, body } => {
                let arch = self.fed.architecture();
                if let Ok(up) = federation::decode(&body, arch.as_ref()) {
                    let rate = self.comm_rate(agent);
                    let _ = self.fed.admit(agent, up, body, rate, at_ms);
                }
            }
            Record::RoundClosed {
                version,
                model,
                contributors,
                reliability,
                ..
            } => {
                self.fed
                    .replay_close(version, model, contributors.len() as u64, reliability)
                    .map_err(|e| RecoverError::Model {
                        version,
                        reason: e.to_string(),
                    })?;
            }
            Record::RegionMerged {
                version,
                teams,
                skipped,
                model,
                ..
            } => {
                let inputs = teams.into_iter().map(Into::into).collect();
                self.fed
                    .replay_region(version, model, inputs, skipped)
                    .map_err(|e| RecoverError::Model {
                        version,
                        reason: e.to_string(),
                    })?;
            }
            Record::RegionPriorMerged {
                version,
                teams,
                skipped,
                model,
                ..
            } => {
                // The same decode the live install used on the same bytes: the same weights.
                let prior = PriorModel::from_bytes(&model).map_err(|e| RecoverError::Prior {
                    version,
                    reason: e.to_string(),
                })?;
                let merge = RegionMerge {
                    version,
                    inputs: teams.into_iter().map(Into::into).collect(),
                    skipped,
                };
                self.mission.install_region_prior(prior.weights, merge);
            }
            Record::Verdict {
                cell,
                verdict,
                by,
                note,
                at_ms,
            } => {
                let order = VerdictOrder {
                    cell: cell.into(),
                    verdict: verdict.into(),
                    by: by.into(),
                    note,
                };
                // Journaled only once applied: it applies again the same way.
                let _ = self.mission.apply_verdict(&order, at_ms);
            }
            Record::Assigned {
                agent,
                target,
                at_ms,
            } => self
                .mission
                .log_assignment(agent, target.map(Into::into), at_ms),
            Record::Blocked {
                cell,
                agent,
                note,
                at_ms,
            } => {
                let _ = self.mission.apply_blocked(cell.into(), agent, note, at_ms);
            }
            Record::Searched { cell, agent, at_ms } => {
                self.mission.log_searched(cell.into(), agent, at_ms);
            }
        }
        Ok(())
    }

    /// Restores from a snapshot payload.
    pub fn restore(&mut self, payload: &[u8]) -> Result<(), RecoverError> {
        let snap: CoreSnapshot = xface_protocol::codec::decode_body(payload)
            .map_err(|e| RecoverError::Snapshot(e.to_string()))?;
        if !self.mission.restore(snap.mission) {
            return Err(RecoverError::WrongMap);
        }
        let rates: std::collections::BTreeMap<u32, f64> = self
            .mission
            .agents()
            .values()
            .map(|a| (a.id, a.comm_success_rate()))
            .collect();
        self.fed
            .restore(snap.fed, |id| rates.get(&id).copied().unwrap_or(1.0))
            .map_err(|e| RecoverError::Snapshot(e.to_string()))
    }

    pub fn snapshot(&self) -> CoreSnapshot {
        CoreSnapshot {
            mission: self.mission.snapshot(),
            fed: self.fed.snapshot(),
        }
    }

    /// The core's view of an agent's communication success rate.
    pub fn comm_rate(&self, id: u32) -> f64 {
        self.mission
            .agents()
            .get(&id)
            .map_or(1.0, |a| a.comm_success_rate())
    }

    /// Ids of the active agents.
    pub fn active_ids(&self) -> Vec<u32> {
        self.mission
            .agents()
            .values()
            .filter(|a| a.active)
            .map(|a| a.id)
            .collect()
    }
}

/// Everything handlers and the writer share.
#[derive(Debug)]
pub struct Shared {
    core: Mutex<Core>,
    pub metrics: Metrics,
    /// Set when a journal write failed: memory may be ahead of disk, writes are refused.
    pub poisoned: AtomicBool,
    /// The map version the journal holds on disk: the live views publish cells up to it.
    durable: AtomicU64,
    /// Woken when `durable` (or anything else worth publishing) moved.
    pub durable_notify: tokio::sync::Notify,
    /// The other teams (`crate::teams`), as `/status` lists them; empty without `--nats`.
    pub teams: crate::teams::roster::Roster,
    /// The agents' last GPS fixes, as `/status` shows them: live, not journaled.
    pub positions: crate::operation::positions::Positions,
    /// How many times the state was rebuilt from the journal in process: what is not
    /// journaled (other teams' cells) must then be applied again.
    rebuilds: AtomicU64,
}

impl Shared {
    pub fn new(core: Core, metrics: Metrics) -> Arc<Self> {
        Arc::new(Self {
            core: Mutex::new(core),
            metrics,
            poisoned: AtomicBool::new(false),
            durable: AtomicU64::new(0),
            durable_notify: tokio::sync::Notify::new(),
            teams: crate::teams::roster::Roster::default(),
            positions: crate::operation::positions::Positions::default(),
            rebuilds: AtomicU64::new(0),
        })
    }

    /// The map version on disk (everything at or below it survives a crash).
    pub fn durable_version(&self) -> u64 {
        self.durable.load(Ordering::Acquire)
    }

    /// Records that the journal now holds map version `version`, and wakes the live views.
    pub fn mark_durable(&self, version: u64) {
        self.durable.fetch_max(version, Ordering::AcqRel);
        self.durable_notify.notify_one();
    }

    /// Locks the state. A poisoned lock (a panic elsewhere) still yields the data: every
    /// mutation is a sequence of plain field updates that leaves it consistent.
    pub fn lock(&self) -> MutexGuard<'_, Core> {
        self.core.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Puts a state rebuilt from the journal in place of one that ran ahead of it (after a
    /// failed write), and accepts writes again.
    pub fn recovered(&self, core: Core) {
        let version = core.mission.version();
        *self.lock() = core;
        self.durable.store(version, Ordering::Release);
        self.rebuilds.fetch_add(1, Ordering::AcqRel);
        self.poisoned.store(false, Ordering::Release);
        self.durable_notify.notify_one();
    }

    /// Counts in-process rebuilds of the state ([`Shared::recovered`]).
    pub fn rebuilds(&self) -> u64 {
        self.rebuilds.load(Ordering::Acquire)
    }

    pub fn is_poisoned(&self) -> bool {
        self.poisoned.load(Ordering::Acquire)
    }
}

/// Unix time in milliseconds.
pub fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

#[cfg(test)]
mod tests;
