//! The single writer: every state change passes through one OS thread, and every journal
//! write through a second one that owns the journal.
//!
//! Handlers validate their input, then send a [`Command`] ([`crate::operation::command`]) and
//! await its answer. The *apply*
//! thread takes whatever commands are queued (up to [`MAX_BATCH`]), applies each under the
//! state lock and hands the resulting records and held-back answers to the *sync* thread,
//! which appends every batch queued by then with one write and one `fdatasync` (group commit)
//! and only then answers: **an answer means durable**. The two threads form a pipeline: batch
//! `k + 1` is applied while batch `k` syncs, and answers leave in batch order. Replays write
//! nothing but are answered after the same sync, so they never overtake the write they repeat.
//!
//! A failed sync poisons the store: memory may now be ahead of disk, so every pending and later
//! write is answered `503`. Then, about once a second, the apply thread asks the sync thread to
//! recover in process, exactly as a restart would: reopen the journal (cutting the torn tail
//! of the failed write), check that it takes writes again ([`Journal::probe`]), rebuild the
//! state from snapshot and journal, and put it in place of the one that ran ahead. Nothing
//! acknowledged is lost (it is on disk), nothing refused stays applied (it is not), and agents
//! resend what was refused; their `(id, seq)` makes a resent report that did reach the disk a
//! replay. Recovery runs between batches, so no batch sees two states.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tokio::sync::mpsc;
use xface_protocol::picture::belief::PriorModel;
use xface_protocol::wire::UploadResponse;

use crate::operation::board::{Mission, MissionError};
use crate::operation::command::{Command, Reply, WriteError};
use crate::operation::exchange::{FieldWord, JoinAnswer, ReportAnswer, VerdictAnswer};
use crate::operation::federation::{Admission, RegionMerge};
use crate::operation::state::{Core, Shared, now_ms};
use crate::store::journal::{Journal, Record};
use crate::teams::region_merge::{Kind, Merged};

/// Most commands folded into one group commit.
pub const MAX_BATCH: usize = 512;

/// How often a poisoned store tries to recover.
pub const RECOVER_EVERY: Duration = Duration::from_secs(1);

/// Reopens the data dir after a failed write: the journal, checked writable, and the state it
/// holds. An error says why it cannot yet (the disk still failing, say).
pub type Rebuild = Box<dyn FnMut() -> Result<(Journal, Core), String> + Send>;

/// An answer held back until the batch is durable.
enum Pending {
    Join(Reply<JoinAnswer>, Result<JoinAnswer, WriteError>),
    /// Boxed: an answer is several times the size of the others, and batches hold hundreds.
    Report(Reply<ReportAnswer>, Box<Result<ReportAnswer, WriteError>>),
    Upload(Reply<UploadResponse>, Result<UploadResponse, WriteError>),
    Verdict(Reply<VerdictAnswer>, Result<VerdictAnswer, WriteError>),
    Word(Reply<bool>, Result<bool, WriteError>),
}

impl Pending {
    /// Sends the answer, or [`WriteError::NotDurable`] when the batch's sync failed.
    fn send(self, durable: bool) {
        fn or_failed<T>(r: Result<T, WriteError>, durable: bool) -> Result<T, WriteError> {
            if durable {
                r
            } else {
                Err(WriteError::NotDurable)
            }
        }
        match self {
            Pending::Join(tx, r) => {
                let _ = tx.send(or_failed(r, durable));
            }
            Pending::Report(tx, r) => {
                let _ = tx.send(or_failed(*r, durable));
            }
            Pending::Upload(tx, r) => {
                let _ = tx.send(or_failed(r, durable));
            }
            Pending::Verdict(tx, r) => {
                let _ = tx.send(or_failed(r, durable));
            }
            Pending::Word(tx, r) => {
                let _ = tx.send(or_failed(r, durable));
            }
        }
    }
}

/// Journals and logs the targets the last answer gave (`Mission::take_assigned`).
fn log_assigned(mission: &mut Mission, records: &mut Vec<Record>, at_ms: u64) {
    for (agent, target) in mission.take_assigned() {
        mission.log_assignment(agent, target, at_ms);
        records.push(Record::Assigned {
            agent,
            target: target.map(Into::into),
            at_ms,
        });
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
    rebuild: Rebuild,
    rx: mpsc::Receiver<Command>,
    config: WriterConfig,
) -> std::io::Result<JoinHandle<()>> {
    let (jobs, job_rx) = std::sync::mpsc::sync_channel(8);
    let sync_shared = Arc::clone(&shared);
    let syncer = std::thread::Builder::new()
        .name("xface-sync".into())
        .spawn(move || {
            Syncer {
                shared: sync_shared,
                journal,
                rebuild,
            }
            .run(job_rx)
        })?;
    let since_snapshot = 0;
    std::thread::Builder::new()
        .name("xface-apply".into())
        .spawn(move || {
            Writer {
                shared,
                jobs,
                config,
                since_snapshot,
                last_recovery: None,
            }
            .run(rx);
            let _ = syncer.join();
        })
}

/// Work for the sync thread.
enum Job {
    /// Make these records durable, then send these answers; the map version after them.
    Batch(Vec<Record>, Vec<Pending>, u64),
    /// Make these records durable now and say whether that worked (round close).
    Flush(Vec<Record>, std::sync::mpsc::Sender<bool>),
    Snapshot(Vec<u8>),
    /// After a failed write: rebuild from disk and send the state back, or `None`.
    Recover(std::sync::mpsc::Sender<Option<Box<Core>>>),
}

struct Syncer {
    shared: Arc<Shared>,
    journal: Journal,
    rebuild: Rebuild,
}

impl Syncer {
    fn run(mut self, rx: std::sync::mpsc::Receiver<Job>) {
        let mut records = Vec::new();
        let mut replies = Vec::new();
        let mut version = 0;
        while let Ok(first) = rx.recv() {
            let mut next = Some(first);
            while let Some(job) = next.take() {
                match job {
                    Job::Batch(r, p, v) => {
                        records.extend(r);
                        replies.extend(p);
                        version = version.max(v);
                        // Coalesce every batch already queued into this sync.
                        next = rx.try_recv().ok();
                        if next.as_ref().is_some_and(|j| !matches!(j, Job::Batch(..))) {
                            let other = next.take();
                            self.commit(&mut records, &mut replies, version);
                            next = other;
                        }
                    }
                    Job::Flush(r, done) => {
                        records.extend(r);
                        let ok = self.append(&mut records);
                        let _ = done.send(ok);
                    }
                    Job::Recover(reply) => {
                        self.commit(&mut records, &mut replies, version);
                        // The rebuilt state starts at its own version.
                        version = 0;
                        let _ = reply.send(self.recover());
                    }
                    Job::Snapshot(bytes) => {
                        self.commit(&mut records, &mut replies, version);
                        if !self.shared.is_poisoned() {
                            if let Err(e) = self.journal.snapshot(&bytes) {
                                tracing::error!(error = %e, "snapshot failed (the journal still holds everything)");
                            }
                        }
                    }
                }
            }
            self.commit(&mut records, &mut replies, version);
        }
    }

    fn recover(&mut self) -> Option<Box<Core>> {
        match (self.rebuild)() {
            Ok((journal, core)) => {
                self.journal = journal;
                Some(Box::new(core))
            }
            Err(e) => {
                tracing::warn!(error = %e, "journal still not writable; writes stay refused");
                None
            }
        }
    }

    /// Appends and syncs; `false` (and the store poisoned) on failure.
    fn append(&mut self, records: &mut Vec<Record>) -> bool {
        if self.shared.is_poisoned() {
            records.clear();
            return false;
        }
        if records.is_empty() {
            return true;
        }
        self.shared
            .metrics
            .journal_batch
            .observe(records.len() as f64);
        let ok = match self.journal.append(records) {
            Ok(()) => true,
            Err(e) => {
                tracing::error!(error = %e, "journal append failed; refusing writes until it recovers");
                self.shared.metrics.journal_failures.inc();
                self.shared.poisoned.store(true, Ordering::Release);
                false
            }
        };
        records.clear();
        ok
    }

    /// Appends and syncs `records`, then sends the answers (or 503 if the sync failed) and
    /// tells the live views that map `version` is durable.
    fn commit(&mut self, records: &mut Vec<Record>, replies: &mut Vec<Pending>, version: u64) {
        let ok = self.append(records);
        if ok {
            self.shared.mark_durable(version);
        }
        for r in replies.drain(..) {
            r.send(ok);
        }
    }
}

struct Writer {
    shared: Arc<Shared>,
    jobs: std::sync::mpsc::SyncSender<Job>,
    config: WriterConfig,
    since_snapshot: u64,
    last_recovery: Option<Instant>,
}

impl Writer {
    fn run(mut self, mut rx: mpsc::Receiver<Command>) {
        let mut batch = Vec::with_capacity(MAX_BATCH);
        while let Some(first) = rx.blocking_recv() {
            if self.shared.is_poisoned() {
                self.try_recover();
            }
            batch.clear();
            batch.push(first);
            while batch.len() < MAX_BATCH {
                match rx.try_recv() {
                    Ok(c) => batch.push(c),
                    Err(_) => break,
                }
            }
            let mut records = Vec::with_capacity(batch.len());
            let mut replies = Vec::with_capacity(batch.len());
            let mut shutdown = None;
            for cmd in batch.drain(..) {
                if let Command::Shutdown { done } = cmd {
                    shutdown = Some(done);
                    continue;
                }
                self.process(cmd, &mut records, &mut replies);
            }
            self.since_snapshot += records.len() as u64;
            let version = self.shared.lock().mission.version();
            let _ = self.jobs.send(Job::Batch(records, replies, version));
            if self.since_snapshot >= self.config.snapshot_every {
                self.snapshot();
            }
            if let Some(done) = shutdown {
                self.snapshot();
                // The sync thread answers in order: once this flush returns, all is durable.
                let (tx, rx) = std::sync::mpsc::channel();
                let _ = self.jobs.send(Job::Flush(Vec::new(), tx));
                let _ = rx.recv();
                let _ = done.send(());
                return;
            }
        }
    }

    /// At most every [`RECOVER_EVERY`] (the ticker wakes this thread five times a second).
    fn try_recover(&mut self) {
        if self
            .last_recovery
            .is_some_and(|at| at.elapsed() < RECOVER_EVERY)
        {
            return;
        }
        self.last_recovery = Some(Instant::now());
        let (tx, rx) = std::sync::mpsc::channel();
        if self.jobs.send(Job::Recover(tx)).is_err() {
            return;
        }
        let Ok(Some(core)) = rx.recv() else { return };
        let m = &self.shared.metrics;
        m.agents_active.set(core.mission.active_count() as i64);
        m.store_recoveries.inc();
        let reports = core.mission.reports_total();
        self.shared.recovered(*core);
        // The next snapshot compacts whatever the journal holds now.
        self.since_snapshot = self.config.snapshot_every;
        tracing::warn!(
            reports,
            "journal writable again: state rebuilt from it, writes accepted"
        );
    }

    fn snapshot(&mut self) {
        if self.shared.is_poisoned() {
            return;
        }
        let bytes = {
            let core = self.shared.lock();
            xface_protocol::codec::encode_body(&core.snapshot())
        };
        match bytes {
            Ok(b) => {
                self.since_snapshot = 0;
                let _ = self.jobs.send(Job::Snapshot(b));
            }
            Err(e) => tracing::error!(error = %e, "snapshot failed to encode"),
        }
    }

    fn process(&mut self, cmd: Command, records: &mut Vec<Record>, replies: &mut Vec<Pending>) {
        let at_ms = now_ms();
        let shared = Arc::clone(&self.shared);
        let m = &shared.metrics;
        match cmd {
            Command::Join { id, joining, reply } => {
                let mut core = shared.lock();
                core.mission.apply_join(id, &joining, at_ms);
                let model_version = core.fed.version();
                let answer = core.mission.join_answer(id, model_version);
                m.agents_active.set(core.mission.active_count() as i64);
                records.push(Record::Join {
                    id,
                    kind: joining.kind.into(),
                    position: joining.position.into(),
                    battery: joining.battery,
                    at_ms,
                });
                log_assigned(&mut core.mission, records, at_ms);
                drop(core);
                m.joins.inc();
                replies.push(Pending::Join(reply, Ok(answer)));
            }
            Command::Report {
                id,
                report,
                held,
                reply,
            } => {
                let mut core = shared.lock();
                let result = match core.mission.apply_report(id, &report, at_ms) {
                    Ok(outcome) => {
                        let mv = core.fed.version();
                        let answer = core.mission.answer(id, &outcome, held, mv);
                        if !outcome.duplicate {
                            records.push(Record::Report {
                                id,
                                at_ms,
                                report: report.into(),
                            });
                        }
                        // After the report: replay applies them in this order.
                        log_assigned(&mut core.mission, records, at_ms);
                        drop(core);
                        if outcome.duplicate {
                            m.report_replays.inc();
                        } else {
                            m.reports.inc();
                            m.scans.inc_by(outcome.scans_applied);
                            m.confirmations.inc_by(outcome.confirmed.len() as u64);
                        }
                        Ok(answer)
                    }
                    Err(MissionError::UnknownAgent(id)) => Err(WriteError::UnknownAgent(id)),
                };
                replies.push(Pending::Report(reply, Box::new(result)));
            }
            Command::Upload {
                id,
                decoded,
                body,
                reply,
            } => {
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
                        records.push(Record::Upload {
                            agent: id,
                            at_ms,
                            body,
                        });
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
                        Err(WriteError::Upload(e))
                    }
                };
                replies.push(Pending::Upload(reply, result));
            }
            Command::Verdict { order, reply } => {
                let mut core = shared.lock();
                let result = core.mission.apply_verdict(&order, at_ms);
                drop(core);
                if let Ok(answer) = &result
                    && !answer.unchanged
                {
                    records.push(Record::Verdict {
                        cell: order.cell.into(),
                        verdict: order.verdict.into(),
                        by: order.by.into(),
                        note: order.note,
                        at_ms,
                    });
                }
                replies.push(Pending::Verdict(reply, result.map_err(WriteError::Word)));
            }
            Command::Word {
                agent,
                cell,
                word,
                reply,
            } => {
                let mut core = shared.lock();
                let result = match word {
                    FieldWord::Searched => {
                        let logged = core.mission.log_searched(cell, agent, at_ms);
                        if logged {
                            records.push(Record::Searched {
                                cell: cell.into(),
                                agent,
                                at_ms,
                            });
                        }
                        Ok(logged)
                    }
                    FieldWord::Blocked { note } => {
                        let r = core.mission.apply_blocked(cell, agent, note.clone(), at_ms);
                        if let Ok(true) = r {
                            records.push(Record::Blocked {
                                cell: cell.into(),
                                agent,
                                note,
                                at_ms,
                            });
                        }
                        r.map_err(WriteError::Word)
                    }
                };
                drop(core);
                replies.push(Pending::Word(reply, result));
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
            Command::RegionMerge { kind, merge, reply } => {
                let installed = self.install_region(kind, *merge, records, at_ms);
                let _ = reply.send(installed);
            }
            Command::Shutdown { .. } => {}
        }
    }

    /// Journals a region merge and installs it, like a round close: durable before served.
    fn install_region(
        &mut self,
        kind: Kind,
        merge: Merged,
        records: &mut Vec<Record>,
        at_ms: u64,
    ) -> Option<u64> {
        let (version, due) = {
            let core = self.shared.lock();
            (kind.next_version(&core), kind.due(&core, &merge))
        };
        // Another merge may have been installed since this one was computed.
        if !due {
            return None;
        }
        // Only this thread installs, so `version` is still the next one.
        let model = match merge.model(version) {
            Ok(m) => m,
            Err(e) => {
                tracing::error!(error = %e, kind = kind.label(), "region merge could not be encoded");
                return None;
            }
        };
        let teams = merge.inputs.iter().cloned().map(Into::into).collect();
        let skipped = merge.skipped.clone();
        let bytes = model.bytes.to_vec();
        let (record, prior) = match kind {
            Kind::Model => (
                Record::RegionMerged {
                    version,
                    at_ms,
                    teams,
                    skipped,
                    model: bytes,
                },
                None,
            ),
            Kind::Prior => {
                // Decoded from the journaled bytes, as replay does: the same weights.
                let prior = match PriorModel::from_bytes(&bytes) {
                    Ok(p) => p,
                    Err(e) => {
                        tracing::error!(error = %e, "region prior does not decode");
                        return None;
                    }
                };
                let record = Record::RegionPriorMerged {
                    version,
                    at_ms,
                    teams,
                    skipped,
                    model: bytes,
                };
                (record, Some(prior))
            }
        };
        records.push(record);
        let (tx, rx) = std::sync::mpsc::channel();
        let _ = self.jobs.send(Job::Flush(std::mem::take(records), tx));
        if !rx.recv().unwrap_or(false) {
            return None;
        }
        tracing::info!(
            kind = kind.label(),
            version,
            teams = ?merge.inputs.iter().map(|i| (&i.team, i.version)).collect::<Vec<_>>(),
            skipped = ?merge.skipped,
            "region merge installed"
        );
        let mut core = self.shared.lock();
        match prior {
            None => {
                core.fed.install_region(model, merge.inputs, merge.skipped);
                self.shared.metrics.region_merges.inc();
            }
            Some(prior) => {
                let merge = RegionMerge {
                    version,
                    inputs: merge.inputs,
                    skipped: merge.skipped,
                };
                core.mission.install_region_prior(prior.weights, merge);
                self.shared.metrics.region_prior_merges.inc();
            }
        }
        Some(version)
    }

    /// Aggregates the open round; the `RoundClosed` record (with the model) joins the batch
    /// and the pending records are synced before the new model is published, so a served
    /// version is always durable. Returns whether a round closed.
    fn close_round(
        &mut self,
        core: std::sync::MutexGuard<'_, Core>,
        records: &mut Vec<Record>,
        at_ms: u64,
    ) -> bool {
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
            reliability: closed.reliability,
        });
        // Everything before the close (earlier batches, this batch so far) and the close itself
        // become durable together before the new model is published.
        let (tx, rx) = std::sync::mpsc::channel();
        let _ = self.jobs.send(Job::Flush(std::mem::take(records), tx));
        if !rx.recv().unwrap_or(false) {
            return false;
        }
        tracing::info!(
            round = closed.round,
            version = closed.model.version,
            merged = closed.merged,
            contributors = ?closed.contributors,
            "federation round closed"
        );
        let samples = closed.contributors.len() as u64;
        self.shared
            .lock()
            .fed
            .commit(closed.model, samples, closed.reliability);
        self.shared.metrics.rounds.inc();
        true
    }
}
