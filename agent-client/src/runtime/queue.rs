//! Store-and-forward of reports: every report is on disk before it is sent, and leaves the
//! queue only when the core has acknowledged it, so no report is lost across link outages,
//! core restarts or agent restarts.
//!
//! # Format
//!
//! `DIR/reports.log`, an append-only journal of lines `CRC32HEX JSON`, the CRC32 taken over
//! the JSON bytes. Each JSON is one [`Entry`]: a `base` (counters carried over a compaction),
//! a `report` (a [`ReportRequest`], fsynced before it is sent) or an `ack` (the core applied
//! every report up to `seq`). Replaying the journal gives the pending reports (numbered above
//! the last ack) and the counters. A torn or corrupt line ends the replay: the rest is
//! dropped with a warning and the journal rewritten, so a damaged file never stops the agent.
//! The journal is compacted (rewritten to a temporary file, fsynced, renamed) when it holds
//! many more lines than pending reports.
//!
//! # Bound
//!
//! At most `capacity` reports are kept. When full, the two oldest reports that have never
//! been sent (only the head can have been) are merged into one: scans concatenated, the later
//! seq, position, battery and step kept. No scan is dropped; the core sees a seq gap.

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;
use xface_protocol::wire::ReportRequest;

/// Most scans one report may carry (the core's `MAX_SCANS_PER_REPORT`).
pub const MAX_SCANS_PER_REPORT: usize = 4096;

/// Why the queue could not be used.
#[derive(Debug, Error)]
pub enum QueueError {
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot encode a journal entry: {0}")]
    Encode(String),
}

/// Counters that survive compaction.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Counters {
    /// Highest seq acknowledged by the core.
    pub acked_seq: u64,
    /// Reports acknowledged.
    pub acked_reports: u64,
    /// Scans in acknowledged reports.
    pub acked_scans: u64,
    /// Highest seq ever written (next report gets `last_seq + 1`).
    pub last_seq: u64,
    /// `(step, position, battery)` of the newest report written: where a restarted agent
    /// resumes.
    #[serde(default)]
    pub resume: Option<(u64, xface_protocol::picture::grid::Cell, f64)>,
}

/// One journal line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Entry {
    Base(Counters),
    Report(ReportRequest),
    Ack { seq: u64 },
}

/// The on-disk queue of unacknowledged reports.
pub struct ReportQueue {
    path: PathBuf,
    file: File,
    pending: VecDeque<ReportRequest>,
    counters: Counters,
    capacity: usize,
    lines: usize,
    /// Lines dropped from a damaged journal at open.
    pub recovered_damage: usize,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> QueueError + '_ {
    move |source| QueueError::Io {
        file: path.display().to_string(),
        source,
    }
}

fn encode(e: &Entry) -> Result<String, QueueError> {
    let json = serde_json::to_string(e).map_err(|e| QueueError::Encode(e.to_string()))?;
    Ok(format!("{:08x} {json}\n", crc32fast::hash(json.as_bytes())))
}

fn decode(line: &str) -> Option<Entry> {
    let (crc, json) = line.split_once(' ')?;
    let crc = u32::from_str_radix(crc, 16).ok()?;
    (crc32fast::hash(json.as_bytes()) == crc)
        .then(|| serde_json::from_str(json).ok())
        .flatten()
}

impl ReportQueue {
    /// Opens (or creates) the queue in `dir`, replaying its journal.
    pub fn open(dir: &Path, capacity: usize) -> Result<Self, QueueError> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let path = dir.join("reports.log");
        let mut pending: VecDeque<ReportRequest> = VecDeque::new();
        let mut counters = Counters::default();
        let mut lines = 0;
        let mut damaged = 0;
        if path.exists() {
            let f = File::open(&path).map_err(io(&path))?;
            let mut reader = BufReader::new(f);
            let mut buf = Vec::new();
            loop {
                buf.clear();
                let n = reader.read_until(b'\n', &mut buf).map_err(io(&path))?;
                if n == 0 {
                    break;
                }
                let entry = std::str::from_utf8(&buf)
                    .ok()
                    .filter(|s| s.ends_with('\n'))
                    .and_then(|s| decode(s.trim_end_matches('\n')));
                let Some(entry) = entry else {
                    damaged += 1;
                    // Count what is left so the warning says how much was dropped.
                    damaged += reader.lines().count();
                    break;
                };
                lines += 1;
                match entry {
                    Entry::Base(c) => {
                        counters = c;
                        pending.clear();
                    }
                    Entry::Report(r) => {
                        if r.seq > counters.acked_seq
                            && pending.back().is_none_or(|b| r.seq > b.seq)
                        {
                            counters.last_seq = counters.last_seq.max(r.seq);
                            counters.resume = Some((r.step, r.position, r.battery));
                            pending.push_back(r);
                        }
                    }
                    Entry::Ack { seq } => Self::pop_acked(&mut pending, &mut counters, seq),
                }
            }
        }
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(io(&path))?;
        let mut q = Self {
            path,
            file,
            pending,
            counters,
            capacity: capacity.max(4),
            lines,
            recovered_damage: damaged,
        };
        if damaged > 0 {
            tracing::warn!(
                file = %q.path.display(),
                dropped_lines = damaged,
                "damaged report journal: kept the intact prefix"
            );
            q.compact()?;
        }
        Ok(q)
    }

    fn pop_acked(pending: &mut VecDeque<ReportRequest>, c: &mut Counters, seq: u64) {
        while let Some(front) = pending.front() {
            if front.seq > seq {
                break;
            }
            c.acked_reports += 1;
            c.acked_scans += front.scans.len() as u64;
            pending.pop_front();
        }
        c.acked_seq = c.acked_seq.max(seq);
        c.last_seq = c.last_seq.max(seq);
    }

    fn append(&mut self, e: &Entry, sync: bool) -> Result<(), QueueError> {
        let line = encode(e)?;
        self.file
            .write_all(line.as_bytes())
            .map_err(io(&self.path))?;
        if sync {
            self.file.sync_data().map_err(io(&self.path))?;
        }
        self.lines += 1;
        Ok(())
    }

    /// The seq the next report gets.
    pub fn next_seq(&self) -> u64 {
        self.counters.last_seq + 1
    }

    /// Makes the next seq exceed `seq` (the core has applied reports up to it: a journal that
    /// was lost must not reuse their numbers).
    pub fn ensure_after(&mut self, seq: u64) {
        self.counters.last_seq = self.counters.last_seq.max(seq);
    }

    pub fn counters(&self) -> Counters {
        self.counters
    }

    pub fn len(&self) -> usize {
        self.pending.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }

    /// The oldest unacknowledged report: the only one ever in flight.
    pub fn head(&self) -> Option<&ReportRequest> {
        self.pending.front()
    }

    /// Pending reports, oldest first.
    pub fn pending(&self) -> impl Iterator<Item = &ReportRequest> {
        self.pending.iter()
    }

    /// Durably queues a report; its `seq` must be [`ReportQueue::next_seq`] or higher.
    pub fn push(&mut self, mut r: ReportRequest) -> Result<(), QueueError> {
        r.seq = r.seq.max(self.next_seq());
        r.known_version = None;
        self.append(&Entry::Report(r.clone()), true)?;
        self.counters.last_seq = r.seq;
        self.counters.resume = Some((r.step, r.position, r.battery));
        self.pending.push_back(r);
        if self.pending.len() > self.capacity && self.coalesce_oldest_unsent() {
            self.compact()?;
        }
        Ok(())
    }

    fn coalesce_oldest_unsent(&mut self) -> bool {
        for k in 1..self.pending.len().saturating_sub(1) {
            let total = self.pending[k].scans.len() + self.pending[k + 1].scans.len();
            if total <= MAX_SCANS_PER_REPORT {
                let Some(first) = self.pending.remove(k) else {
                    return false;
                };
                let second = &mut self.pending[k];
                let mut scans = first.scans;
                scans.append(&mut second.scans);
                second.scans = scans;
                return true;
            }
        }
        false
    }

    /// The core applied every report up to `seq`: they leave the queue.
    pub fn ack(&mut self, seq: u64) -> Result<(), QueueError> {
        if seq <= self.counters.acked_seq && self.head().is_none_or(|h| h.seq > seq) {
            return Ok(());
        }
        Self::pop_acked(&mut self.pending, &mut self.counters, seq);
        // Not fsynced: a lost ack only makes the report be replayed, which the core answers
        // as a duplicate.
        self.append(&Entry::Ack { seq }, false)?;
        if self.lines > 4 * self.pending.len() + 512 {
            self.compact()?;
        }
        Ok(())
    }

    /// Drops the head without acknowledging it (the core refused it for good).
    pub fn discard_head(&mut self) -> Result<(), QueueError> {
        if self.pending.pop_front().is_some() {
            self.compact()?;
        }
        Ok(())
    }

    /// Rewrites the journal as `base` + pending reports, atomically.
    pub fn compact(&mut self) -> Result<(), QueueError> {
        let tmp = self.path.with_extension("log.tmp");
        let mut out = String::new();
        out.push_str(&encode(&Entry::Base(self.counters))?);
        for r in &self.pending {
            out.push_str(&encode(&Entry::Report(r.clone()))?);
        }
        {
            let mut f = File::create(&tmp).map_err(io(&tmp))?;
            f.write_all(out.as_bytes()).map_err(io(&tmp))?;
            f.sync_all().map_err(io(&tmp))?;
        }
        std::fs::rename(&tmp, &self.path).map_err(io(&self.path))?;
        self.file = OpenOptions::new()
            .append(true)
            .open(&self.path)
            .map_err(io(&self.path))?;
        self.lines = 1 + self.pending.len();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use xface_protocol::picture::grid::Cell;
    use xface_protocol::wire::ScanReport;

    fn report(seq: u64, scans: usize) -> ReportRequest {
        ReportRequest {
            seq,
            step: seq * 2,
            position: Cell::new(1, 1),
            battery: 0.9,
            scans: (0..scans)
                .map(|k| ScanReport {
                    cell: Cell::new(k as u16 % 10, 0),
                    detected: k % 3 == 0,
                })
                .collect(),
            known_version: None,
            known_sector: None,
            fix: None,
        }
    }

    #[test]
    fn unacknowledged_reports_survive_a_restart() {
        let dir = tempfile::tempdir().unwrap();
        {
            let mut q = ReportQueue::open(dir.path(), 100).unwrap();
            for s in 1..=5 {
                q.push(report(s, 3)).unwrap();
            }
            q.ack(2).unwrap();
        }
        let q = ReportQueue::open(dir.path(), 100).unwrap();
        assert_eq!(q.len(), 3);
        assert_eq!(q.head().map(|r| r.seq), Some(3));
        assert_eq!(q.next_seq(), 6);
        let c = q.counters();
        assert_eq!((c.acked_seq, c.acked_reports, c.acked_scans), (2, 2, 6));
    }

    #[test]
    fn a_torn_or_corrupt_tail_is_dropped_not_fatal() {
        let dir = tempfile::tempdir().unwrap();
        {
            let mut q = ReportQueue::open(dir.path(), 100).unwrap();
            for s in 1..=3 {
                q.push(report(s, 1)).unwrap();
            }
        }
        let path = dir.path().join("reports.log");
        let mut text = std::fs::read_to_string(&path).unwrap();
        text = text.replacen("\"seq\":3", "\"seq\":9", 1); // CRC no longer matches
        text.push_str("deadbeef {\"tor");
        std::fs::write(&path, text).unwrap();
        let q = ReportQueue::open(dir.path(), 100).unwrap();
        assert_eq!(q.len(), 2);
        assert!(q.recovered_damage >= 1);
        drop(q);
        std::fs::write(&path, b"\xff\xfe garbage\n").unwrap();
        let q = ReportQueue::open(dir.path(), 100).unwrap();
        assert!(q.is_empty());
    }

    #[test]
    fn a_full_queue_merges_unsent_reports_and_keeps_every_scan() {
        let dir = tempfile::tempdir().unwrap();
        let mut q = ReportQueue::open(dir.path(), 8).unwrap();
        for s in 1..=40 {
            q.push(report(s, 2)).unwrap();
        }
        assert!(q.len() <= 9);
        assert_eq!(q.pending().map(|r| r.scans.len()).sum::<usize>(), 80);
        assert_eq!(q.head().map(|r| r.seq), Some(1));
        let mut seqs: Vec<u64> = q.pending().map(|r| r.seq).collect();
        let sorted = {
            let mut s = seqs.clone();
            s.sort_unstable();
            s
        };
        assert_eq!(seqs, sorted);
        seqs.dedup();
        assert_eq!(seqs.len(), q.len());
        let again = ReportQueue::open(dir.path(), 8).unwrap();
        assert_eq!(again.pending().map(|r| r.scans.len()).sum::<usize>(), 80);
    }
}
