//! The single writer: every state change passes through one OS thread that owns the journal.
//!
//! Handlers validate their input, then send a [`Command`] and await its answer. The writer
//! takes whatever commands are queued (up to [`MAX_BATCH`]), applies each under the state lock,
//! appends the resulting records with one write and one `fdatasync` (group commit), and only
//! then answers: **an answer means durable**. Replays write nothing but are answered after the
//! same sync, so they never overtake the write they repeat.
//!
//! A failed sync poisons the store: memory may now be ahead of disk, so every pending and later
//! write is answered `503` until the daemon restarts and recovers from the journal.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::thread::JoinHandle;

use tokio::sync::{mpsc, oneshot};
use xface_protocol::wire::{JoinRequest, JoinResponse, ReportRequest, ReportResponse, UploadResponse};

use crate::error::AppError;
use crate::federation::{Admission, Decoded};
use crate::mission::MissionError;
use crate::state::{now_ms, Shared};
use crate::store::{Journal, Record};

/// Most commands folded into one group commit.
pub const MAX_BATCH: usize = 512;

type Reply<T> = oneshot::Sender<Result<T, AppError>>;

/// A request for a state change.
#[derive(Debug)]
pub enum Command {
    Join {
        id: u32,
        req: JoinRequest,
        reply: Reply<JoinResponse>,
    },
    Report {
        id: u32,
        req: ReportRequest,
        reply: Reply<ReportResponse>,
    },
    Upload {
        id: u32,
        decoded: Box<Decoded>,
        body: Vec<u8>,
        reply: Reply<UploadResponse>,
    },
    /// Periodic upkeep: lost agents, sector refresh, round deadlines.
    Tick,
    /// Write a final snapshot and stop.
    Shutdown { done: oneshot::Sender<()> },
}

/// An answer held back until the batch is durable.
enum Pending {
    Join(Reply<JoinResponse>, Result<JoinResponse, AppError>),
    Report(Reply<ReportResponse>, Result<ReportResponse, AppError>),
    Upload(Reply<UploadResponse>, Result<UploadResponse, AppError>),
}

impl Pending {
    fn send(self, fail: Option<&str>) {
        match self {
            Pending::Join(tx, r) => {
                let _ = tx.send(fail.map_or(r, |f| Err(AppError::Unavailable(f.to_owned()))));
            }
            Pending::Report(tx, r) => {
                let _ = tx.send(fail.map_or(r, |f| Err(AppError::Unavailable(f.to_owned()))));
            }
            Pending::Upload(tx, r) => {
                let _ = tx.send(fail.map_or(r, |f| Err(AppError::Unavailable(f.to_owned()))));
            }
        }
    }
}

/// Tunables of the writer.
#[derive(Clone, Debug)]
pub struct WriterConfig {
    /// Snapshot after this many journal records.
    pub snapshot_every: u64,
}

/// Starts the writer thread.
pub fn spawn(
    shared: Arc<Shared>,
    journal: Journal,
    rx: mpsc::Receiver<Command>,
    config: WriterConfig,
) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new()
        .name("xface-writer".into())
        .spawn(move || Writer { shared, journal, config }.run(rx))
}

struct Writer {
    shared: Arc<Shared>,
    journal: Journal,
    config: WriterConfig,
}

impl Writer {
    fn run(mut self, mut rx: mpsc::Receiver<Command>) {
        let mut batch = Vec::with_capacity(MAX_BATCH);
        while let Some(first) = rx.blocking_recv() {
            batch.clear();
            batch.push(first);
            while batch.len() < MAX_BATCH {
                match rx.try_recv() {
                    Ok(c) => batch.push(c),
                    Err(_) => break,
                }
            }
            let mut records = Vec::new();
            let mut replies = Vec::with_capacity(batch.len());
            let mut shutdown = None;
            for cmd in batch.drain(..) {
                if let Command::Shutdown { done } = cmd {
                    shutdown = Some(done);
                    continue;
                }
                self.process(cmd, &mut records, &mut replies);
            }
            self.commit(&mut records, replies);
            if self.journal.since_snapshot >= self.config.snapshot_every {
                self.snapshot();
            }
            if let Some(done) = shutdown {
                self.snapshot();
                let _ = done.send(());
                return;
            }
        }
    }

    /// Appends and syncs `records`, then sends the answers (or 503 if the sync failed).
    fn commit(&mut self, records: &mut Vec<Record>, replies: Vec<Pending>) {
        let poisoned = self.shared.is_poisoned();
        let mut fail = poisoned.then_some("store is poisoned by an earlier write failure; restart the core");
        if !records.is_empty() && !poisoned {
            self.shared.metrics.journal_batch.observe(records.len() as f64);
            if let Err(e) = self.journal.append(records) {
                tracing::error!(error = %e, "journal append failed; refusing writes until restart");
                self.shared.poisoned.store(true, Ordering::Release);
                fail = Some("journal write failed; restart the core");
            }
        }
        records.clear();
        for r in replies {
            r.send(fail);
        }
    }

    fn snapshot(&mut self) {
        if self.shared.is_poisoned() {
            return;
        }
        let bytes = {
            let core = self.shared.lock();
            postcard::to_stdvec(&core.snapshot())
        };
        match bytes.map_err(|e| e.to_string()).and_then(|b| self.journal.snapshot(&b).map_err(|e| e.to_string())) {
            Ok(()) => {}
            Err(e) => tracing::error!(error = %e, "snapshot failed (the journal still holds everything)"),
        }
    }

    fn process(&mut self, cmd: Command, records: &mut Vec<Record>, replies: &mut Vec<Pending>) {
        let at_ms = now_ms();
        let shared = Arc::clone(&self.shared);
        let m = &shared.metrics;
        match cmd {
            Command::Join { id, req, reply } => {
                let mut core = shared.lock();
                core.mission.apply_join(id, &req, at_ms);
                let rec = &core.mission.agents()[&id];
                let last_seq = rec.last_seq;
                let model_version = core.fed.version();
                let assignment = core.mission.assignment(id);
                let map_version = core.mission.version();
                m.agents_active.set(core.mission.active_count() as i64);
                drop(core);
                m.joins.inc();
                records.push(Record::Join {
                    id,
                    kind: req.kind,
                    position: req.position,
                    battery: req.battery,
                    at_ms,
                });
                replies.push(Pending::Join(
                    reply,
                    Ok(JoinResponse {
                        id,
                        last_seq,
                        assignment,
                        map_version,
                        model_version,
                    }),
                ));
            }
            Command::Report { id, req, reply } => {
                let mut core = shared.lock();
                let result = match core.mission.apply_report(id, &req, at_ms) {
                    Ok(outcome) => {
                        let mv = core.fed.version();
                        let answer = core.mission.answer(id, req.seq, &outcome, req.known_version, mv);
                        drop(core);
                        if outcome.duplicate {
                            m.report_replays.inc();
                        } else {
                            m.reports.inc();
                            m.scans.inc_by(outcome.scans_applied);
                            m.confirmations.inc_by(outcome.confirmed.len() as u64);
                            records.push(Record::Report { id, at_ms, report: req });
                        }
                        Ok(answer)
                    }
                    Err(MissionError::UnknownAgent(id)) => {
                        Err(AppError::NotFound(format!("agent {id} has not joined; POST /v1/agents/{id}/join first")))
                    }
                };
                replies.push(Pending::Report(reply, result));
            }
            Command::Upload { id, decoded, body, reply } => {
                let mut core = shared.lock();
                let rate = core.comm_rate(id);
                let admitted = core.fed.admit(id, *decoded, body.clone(), rate, at_ms);
                let result = match admitted {
                    Ok(Admission::Duplicate { round }) => Ok(UploadResponse {
                        duplicate: true,
                        round,
                        model_version: core.fed.version(),
                        round_closed: false,
                    }),
                    Ok(Admission::Accepted { round }) => {
                        m.uploads.inc();
                        records.push(Record::Upload { agent: id, at_ms, body });
                        let active = core.active_ids();
                        let closed = if core.fed.due(&active, at_ms) {
                            self.close_round(core, records, at_ms)
                        } else {
                            drop(core);
                            false
                        };
                        let core = shared.lock();
                        Ok(UploadResponse {
                            duplicate: false,
                            round,
                            model_version: core.fed.version(),
                            round_closed: closed,
                        })
                    }
                    Err(e) => {
                        m.reject(e.label());
                        Err(match e {
                            crate::federation::UploadError::Stale { .. } | crate::federation::UploadError::FutureRound { .. } => {
                                AppError::Conflict(e.to_string())
                            }
                            crate::federation::UploadError::WrongAgent { .. } => AppError::Forbidden(e.to_string()),
                            _ => AppError::Invalid(e.to_string()),
                        })
                    }
                };
                replies.push(Pending::Upload(reply, result));
            }
            Command::Tick => {
                let mut core = shared.lock();
                let lost = core.mission.sweep(at_ms);
                for id in &lost {
                    tracing::warn!(agent = id, "agent lost; sectors redistributed");
                }
                m.agents_lost.inc_by(lost.len() as u64);
                m.agents_active.set(core.mission.active_count() as i64);
                let active = core.active_ids();
                if core.fed.due(&active, at_ms) {
                    self.close_round(core, records, at_ms);
                }
            }
            Command::Shutdown { .. } => {}
        }
    }

    /// Aggregates the open round; the `RoundClosed` record (with the model) joins the batch
    /// and the pending records are synced before the new model is published, so a served
    /// version is always durable. Returns whether a round closed.
    fn close_round(&mut self, core: std::sync::MutexGuard<'_, crate::state::Core>, records: &mut Vec<Record>, at_ms: u64) -> bool {
        let prepared = core.fed.prepare_close();
        drop(core);
        let closed = match prepared {
            Ok(c) => c,
            Err(e) => {
                tracing::error!(error = %e, "round could not be aggregated");
                return false;
            }
        };
        for (agent, reason) in &closed.rejected {
            tracing::warn!(agent, %reason, "upload left out of the round");
            self.shared.metrics.reject("validation");
        }
        records.push(Record::RoundClosed {
            round: closed.round,
            version: closed.model.version,
            at_ms,
            contributors: closed.contributors.clone(),
            model: closed.model.bytes.to_vec(),
        });
        if self.shared.is_poisoned() {
            return false;
        }
        if let Err(e) = self.journal.append(records) {
            tracing::error!(error = %e, "journal append failed; refusing writes until restart");
            self.shared.poisoned.store(true, Ordering::Release);
            records.clear();
            return false;
        }
        records.clear();
        tracing::info!(
            round = closed.round,
            version = closed.model.version,
            merged = closed.merged,
            contributors = ?closed.contributors,
            "federation round closed"
        );
        self.shared.lock().fed.commit(closed.model);
        self.shared.metrics.rounds.inc();
        true
    }
}
