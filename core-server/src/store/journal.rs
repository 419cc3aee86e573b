//! The journal in `--data-dir`: append-only segments with group commit, snapshots, and the
//! global model files.
//!
//! # Why a journal
//!
//! The mission state is a fold of a few kinds of event (join, report, upload, round closed),
//! and [`crate::operation::board::Mission`] replays them deterministically; so the natural store is
//! the event log itself, not tables. A hand-rolled log of length- and CRC-framed postcard
//! records costs one `write` and one `fdatasync` per *batch* of requests (group commit in
//! [`crate::operation::writer`]), needs no dependency beyond the workspace's `postcard` and `crc32fast`,
//! and keeps recovery a plain replay. An embedded database (redb, SQLite) would add a second
//! representation of the same state and, per transaction, at least as many syncs.
//!
//! # Layout
//!
//! - `FORMAT`: `xface-store N`, the layout version ([`FORMAT`]); data of another one is refused.
//! - `journal-{first_lsn:020}.log`: frames `[len u32 LE][crc32 u32 LE][postcard Entry]`;
//!   every entry carries its log sequence number (lsn), consecutive from 1.
//! - `snapshot-{lsn:020}.bin`: one frame holding the full state after entry `lsn`, written to
//!   a temporary file, fsynced, renamed and the directory fsynced; then a new journal segment
//!   starts and older segments and snapshots are deleted.
//! - Global models travel inside their `RoundClosed` entry and in snapshots (the newest few),
//!   so a round and its model become durable with the same fsync.
//!
//! # Recovery
//!
//! Load the newest snapshot, replay the entries after it. In the *last* segment the first
//! frame that is short, oversized or fails its CRC marks a torn tail (a crash mid-write): the
//! file is truncated there, with a warning, and nothing after it is loaded. Such a frame
//! anywhere else is corruption of acknowledged data and recovery refuses to start; so does a
//! frame that passes its CRC but does not decode or breaks the lsn sequence, anywhere: it was
//! written whole, so dropping it would drop acknowledged data.

use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::layout::{StoredCell, StoredKind, StoredReport};

/// Largest frame accepted on recovery (an upload holds a whole model).
pub const MAX_FRAME: usize = 64 << 20;

/// What [`Journal::probe`] writes: enough that a nearly full disk or a file-size limit fails
/// it as it would fail the next batch.
pub const PROBE_BYTES: usize = 64 << 10;

/// One journal event. Only stored types ([`layout`](super::layout)) and plain numbers and bytes: no wire type,
/// so the API can grow without touching what is on disk.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Record {
    Join {
        id: u32,
        kind: StoredKind,
        position: StoredCell,
        battery: f64,
        at_ms: u64,
    },
    Report {
        id: u32,
        at_ms: u64,
        report: StoredReport,
    },
    /// An accepted model upload, as received (the envelope bytes).
    Upload {
        agent: u32,
        at_ms: u64,
        body: Vec<u8>,
    },
    /// A round closed, with the new global model (`.xfm` bytes): one fsync makes the round
    /// and its model durable together.
    RoundClosed {
        round: u64,
        version: u64,
        at_ms: u64,
        contributors: Vec<u32>,
        model: Vec<u8>,
        /// The contributors' mean Eq. 3 weight (the team model's reliability).
        reliability: f64,
    },
    /// A region merge of the teams' models installed as global `version` (`--team`/`--nats`).
    RegionMerged {
        version: u64,
        at_ms: u64,
        teams: Vec<super::layout::StoredRegionInput>,
        skipped: Vec<String>,
        model: Vec<u8>,
    },
    /// A region merge of the teams' priors set as the belief's anchor (`--team`/`--nats`):
    /// the `version`-th such install, its inputs and skipped teams, and the merged prior as an
    /// f32 `.xfm`. Last, so the earlier variants keep their indices.
    RegionPriorMerged {
        version: u64,
        at_ms: u64,
        teams: Vec<super::layout::StoredRegionInput>,
        skipped: Vec<String>,
        model: Vec<u8>,
    },
    /// A person's verdict on a find (`POST /v1/finds/verdict`, a responder's find).
    Verdict {
        cell: StoredCell,
        verdict: super::layout::StoredVerdict,
        by: super::layout::StoredActor,
        note: String,
        at_ms: u64,
    },
    /// A target the core gave an agent (the activity log's assignments; targets themselves
    /// stay derived state).
    Assigned {
        agent: u32,
        target: Option<StoredCell>,
        at_ms: u64,
    },
    /// A cell a responder could not reach.
    Blocked {
        cell: StoredCell,
        agent: u32,
        note: String,
        at_ms: u64,
    },
    /// A responder searched a cell and found nobody (the scan itself is in its report).
    Searched {
        cell: StoredCell,
        agent: u32,
        at_ms: u64,
    },
}

#[derive(Serialize, Deserialize)]
struct Entry {
    lsn: u64,
    record: Record,
}

/// Storage failures.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("{path}: corrupt entry at byte {offset}: {reason}")]
    Corrupt {
        path: PathBuf,
        offset: u64,
        reason: String,
    },
    #[error("cannot encode a journal entry: {0}")]
    Encode(#[from] xface_protocol::codec::EncodeError),
    #[error(
        "{path}: data written in store format {found}, this build reads format {FORMAT}; \
         start with an empty --data-dir (or the build that wrote it)"
    )]
    Format { path: PathBuf, found: String },
}

/// Layout version of the journal entries and snapshots, kept in `DATA_DIR/FORMAT`. Postcard is
/// not self-describing, so data of another layout would decode as garbage: bump this on any
/// change to [`Record`] or the snapshot's types, and such data is refused instead.
///
/// 5: records hold the [`layout`](super::layout) types instead of wire types (a report no longer stores
/// `known_version` and `known_sector`).
/// 6: `RoundClosed` carries the contributors' reliability, `RegionMerged` is new, and the
/// federation snapshot holds the team model and the last region merge.
/// 7: `RegionPriorMerged` is new, and the mission snapshot holds the last region prior (a
/// format 6 journal would still decode, but its snapshots would not).
/// 8: the belief in the mission snapshot holds the learned prior's share (its weighing against
/// the nominal prior).
/// 9: confirmation on the posterior: the picture holds `confirm_posterior`, a confirmation its
/// posterior, and the mission snapshot each find's first positive time.
/// 10: `BeliefConfig` lost the five fields of the opt-in cluster prior, which was removed.
/// 11: a real area's occupancy in the belief (`area`, and `BeliefConfig::area_prior`).
/// 12: people in the loop: `Verdict`, `Assigned` and `Blocked` records; the mission snapshot
/// holds verdicts, blocked cells and the activity log, the belief what people witnessed.
pub const FORMAT: u32 = 12;

const FORMAT_FILE: &str = "FORMAT";

/// Refuses a data dir of another format; marks a new one with ours.
fn check_format(dir: &Path) -> Result<(), StoreError> {
    let path = dir.join(FORMAT_FILE);
    match fs::read_to_string(&path) {
        Ok(text) => {
            let found = text
                .trim()
                .strip_prefix("xface-store ")
                .unwrap_or(text.trim());
            if found == FORMAT.to_string() {
                Ok(())
            } else {
                Err(StoreError::Format {
                    path,
                    found: found.to_owned(),
                })
            }
        }
        Err(e) if e.kind() == io::ErrorKind::NotFound => {
            let has_data = !numbered(dir, "snapshot-", ".bin")?.is_empty()
                || !numbered(dir, "journal-", ".log")?.is_empty();
            if has_data {
                return Err(StoreError::Format {
                    path,
                    found: "1 (no FORMAT file)".into(),
                });
            }
            let mut f = File::create(&path).map_err(io_err(&path))?;
            f.write_all(format!("xface-store {FORMAT}\n").as_bytes())
                .and_then(|()| f.sync_all())
                .map_err(io_err(&path))?;
            sync_dir(dir)
        }
        Err(e) => Err(io_err(&path)(e)),
    }
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> StoreError + '_ {
    move |source| StoreError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// What recovery found.
#[derive(Debug, Default)]
pub struct Recovered {
    /// The newest snapshot's payload and the lsn it covers.
    pub snapshot: Option<(u64, Vec<u8>)>,
    /// Entries after the snapshot, in order.
    pub records: Vec<Record>,
    /// Bytes dropped from a torn tail.
    pub dropped_tail_bytes: u64,
}

/// The open journal.
#[derive(Debug)]
pub struct Journal {
    dir: PathBuf,
    file: File,
    path: PathBuf,
    next_lsn: u64,
    /// Entries appended since the last snapshot.
    pub since_snapshot: u64,
    buf: Vec<u8>,
}

fn frame(payload: &[u8], out: &mut Vec<u8>) {
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
    out.extend_from_slice(payload);
}

/// Parses frames from `bytes`; returns the payloads and the offset after the last good frame,
/// plus why parsing stopped early (if it did).
fn parse_frames(bytes: &[u8]) -> (Vec<&[u8]>, usize, Option<String>) {
    let mut out = Vec::new();
    let mut off = 0usize;
    while off < bytes.len() {
        let rest = &bytes[off..];
        if rest.len() < 8 {
            return (out, off, Some("short frame header".into()));
        }
        let len = u32::from_le_bytes([rest[0], rest[1], rest[2], rest[3]]) as usize;
        let crc = u32::from_le_bytes([rest[4], rest[5], rest[6], rest[7]]);
        if len > MAX_FRAME {
            return (out, off, Some(format!("frame length {len} too large")));
        }
        if rest.len() < 8 + len {
            return (out, off, Some("short frame body".into()));
        }
        let payload = &rest[8..8 + len];
        if crc32fast::hash(payload) != crc {
            return (out, off, Some("crc mismatch".into()));
        }
        out.push(payload);
        off += 8 + len;
    }
    (out, off, None)
}

fn sync_dir(dir: &Path) -> Result<(), StoreError> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io_err(dir))
}

/// Writes `bytes` to `path` atomically and durably (temp file, fsync, rename, fsync dir).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let tmp = path.with_extension("tmp");
    {
        let mut f = File::create(&tmp).map_err(io_err(&tmp))?;
        f.write_all(bytes).map_err(io_err(&tmp))?;
        f.sync_all().map_err(io_err(&tmp))?;
    }
    fs::rename(&tmp, path).map_err(io_err(path))?;
    if let Some(parent) = path.parent() {
        sync_dir(parent)?;
    }
    Ok(())
}

/// Numbered files `{prefix}{n:020}{suffix}` in `dir`, sorted by `n`.
fn numbered(dir: &Path, prefix: &str, suffix: &str) -> Result<Vec<(u64, PathBuf)>, StoreError> {
    let mut out = Vec::new();
    for e in fs::read_dir(dir).map_err(io_err(dir))? {
        let e = e.map_err(io_err(dir))?;
        let name = e.file_name();
        let Some(name) = name.to_str() else { continue };
        if let Some(n) = name
            .strip_prefix(prefix)
            .and_then(|s| s.strip_suffix(suffix))
            .and_then(|s| s.parse::<u64>().ok())
        {
            out.push((n, e.path()));
        }
    }
    out.sort();
    Ok(out)
}

fn read_all(path: &Path) -> Result<Vec<u8>, StoreError> {
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(io_err(path))?;
    Ok(bytes)
}

impl Journal {
    /// Opens (or creates) the journal in `dir` and recovers what it holds.
    pub fn open(dir: &Path) -> Result<(Journal, Recovered), StoreError> {
        fs::create_dir_all(dir).map_err(io_err(dir))?;
        check_format(dir)?;
        let mut rec = Recovered::default();
        let snapshots = numbered(dir, "snapshot-", ".bin")?;
        if let Some((lsn, path)) = snapshots.last() {
            let bytes = read_all(path)?;
            let (frames, _, err) = parse_frames(&bytes);
            match (frames.first(), err) {
                (Some(p), None) if frames.len() == 1 => rec.snapshot = Some((*lsn, p.to_vec())),
                (_, e) => {
                    return Err(StoreError::Corrupt {
                        path: path.clone(),
                        offset: 0,
                        reason: e.unwrap_or_else(|| "not one frame".into()),
                    });
                }
            }
        }
        let base_lsn = rec.snapshot.as_ref().map_or(0, |(l, _)| *l);
        let segments = numbered(dir, "journal-", ".log")?;
        let mut last_lsn = base_lsn;
        let mut expect: Option<u64> = None;
        for (k, (_, path)) in segments.iter().enumerate() {
            let is_last = k + 1 == segments.len();
            let bytes = read_all(path)?;
            let (frames, good, err) = parse_frames(&bytes);
            let mut offset = 0u64;
            for p in frames {
                // The frame passed its CRC, so it was written whole: failing to decode or
                // to follow the sequence is not a torn write but a bug or foreign data, and
                // truncating would throw acknowledged entries away. Refuse instead.
                let bad = |reason: String| StoreError::Corrupt {
                    path: path.clone(),
                    offset,
                    reason,
                };
                let entry = xface_protocol::codec::decode_body::<Entry>(p)
                    .map_err(|e| bad(format!("intact frame, undecodable entry: {e}")))?;
                if expect.is_some_and(|x| x != entry.lsn) {
                    return Err(bad(format!(
                        "intact frame, lsn {} out of sequence",
                        entry.lsn
                    )));
                }
                expect = Some(entry.lsn + 1);
                offset += 8 + p.len() as u64;
                if entry.lsn > base_lsn {
                    last_lsn = entry.lsn;
                    rec.records.push(entry.record);
                }
            }
            if let Some(reason) = err {
                if !is_last {
                    return Err(StoreError::Corrupt {
                        path: path.clone(),
                        offset: good as u64,
                        reason,
                    });
                }
                let dropped = bytes.len() as u64 - good as u64;
                tracing::warn!(file = %path.display(), offset = good, dropped, %reason, "torn journal tail truncated");
                let f = OpenOptions::new()
                    .write(true)
                    .open(path)
                    .map_err(io_err(path))?;
                f.set_len(good as u64).map_err(io_err(path))?;
                f.sync_all().map_err(io_err(path))?;
                rec.dropped_tail_bytes = dropped;
            }
        }
        let next_lsn = last_lsn.max(expect.map_or(0, |e| e - 1)) + 1;
        let (path, file) = match segments.last() {
            Some((_, p)) => {
                let f = OpenOptions::new().append(true).open(p).map_err(io_err(p))?;
                (p.clone(), f)
            }
            None => Self::new_segment(dir, next_lsn)?,
        };
        let since_snapshot = rec.records.len() as u64;
        Ok((
            Journal {
                dir: dir.to_path_buf(),
                file,
                path,
                next_lsn,
                since_snapshot,
                buf: Vec::with_capacity(64 << 10),
            },
            rec,
        ))
    }

    fn new_segment(dir: &Path, first_lsn: u64) -> Result<(PathBuf, File), StoreError> {
        let path = dir.join(format!("journal-{first_lsn:020}.log"));
        let f = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(io_err(&path))?;
        sync_dir(dir)?;
        Ok((path, f))
    }

    /// Appends `records` and makes them durable (one write, one `fdatasync`).
    pub fn append(&mut self, records: &[Record]) -> Result<(), StoreError> {
        if records.is_empty() {
            return Ok(());
        }
        self.buf.clear();
        let mut lsn = self.next_lsn;
        for record in records {
            let payload = xface_protocol::codec::encode_body(&EntryRef { lsn, record })?;
            frame(&payload, &mut self.buf);
            lsn += 1;
        }
        self.file.write_all(&self.buf).map_err(io_err(&self.path))?;
        self.file.sync_data().map_err(io_err(&self.path))?;
        self.next_lsn = lsn;
        self.since_snapshot += records.len() as u64;
        Ok(())
    }

    /// Checks that the journal takes writes again after a failure: appends [`PROBE_BYTES`]
    /// at its end, syncs, and cuts them off again (also after a partial write). A crash
    /// mid-probe leaves `0xFF` bytes, an oversized frame header, which recovery cuts as a torn
    /// tail: the probe can never be read as an entry.
    pub fn probe(&mut self) -> Result<(), StoreError> {
        let len = self.file.metadata().map_err(io_err(&self.path))?.len();
        let wrote = self
            .file
            .write_all(&[0xFF; PROBE_BYTES])
            .and_then(|()| self.file.sync_data());
        let cut = self.file.set_len(len).and_then(|()| self.file.sync_data());
        wrote.map_err(io_err(&self.path))?;
        cut.map_err(io_err(&self.path))
    }

    /// Writes a snapshot of the state after the last appended entry, starts a new segment and
    /// deletes what the snapshot replaces.
    pub fn snapshot(&mut self, payload: &[u8]) -> Result<(), StoreError> {
        let lsn = self.next_lsn - 1;
        let mut framed = Vec::with_capacity(payload.len() + 8);
        frame(payload, &mut framed);
        write_atomic(&self.dir.join(format!("snapshot-{lsn:020}.bin")), &framed)?;
        let (path, file) = Self::new_segment(&self.dir, self.next_lsn)?;
        let old_path = std::mem::replace(&mut self.path, path);
        self.file = file;
        self.since_snapshot = 0;
        for (n, p) in numbered(&self.dir, "journal-", ".log")? {
            if n < self.next_lsn && p != self.path {
                fs::remove_file(&p).map_err(io_err(&p))?;
            }
        }
        for (n, p) in numbered(&self.dir, "snapshot-", ".bin")? {
            if n < lsn {
                fs::remove_file(&p).map_err(io_err(&p))?;
            }
        }
        tracing::info!(lsn, replaced = %old_path.display(), "snapshot written");
        Ok(())
    }

    /// The data directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

#[derive(Serialize)]
pub(super) struct EntryRef<'a> {
    pub(super) lsn: u64,
    pub(super) record: &'a Record,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn join(id: u32) -> Record {
        Record::Join {
            id,
            kind: StoredKind::Responder,
            position: StoredCell { x: 0, y: 0 },
            battery: 1.0,
            at_ms: 7,
        }
    }

    #[test]
    fn appended_records_come_back_and_a_torn_tail_is_cut() {
        let dir = tempfile::tempdir().unwrap();
        {
            let (mut j, rec) = Journal::open(dir.path()).unwrap();
            assert!(rec.records.is_empty());
            j.append(&[join(1), join(2)]).unwrap();
            j.append(&[join(3)]).unwrap();
        }
        let seg = numbered(dir.path(), "journal-", ".log").unwrap()[0]
            .1
            .clone();
        let good_len = fs::metadata(&seg).unwrap().len();
        // A crash mid-write: half a frame at the end.
        let mut f = OpenOptions::new().append(true).open(&seg).unwrap();
        f.write_all(&[40, 0, 0, 0, 1, 2, 3, 4, 9, 9]).unwrap();
        drop(f);
        {
            let (mut j, rec) = Journal::open(dir.path()).unwrap();
            assert_eq!(rec.records, vec![join(1), join(2), join(3)]);
            assert_eq!(rec.dropped_tail_bytes, 10);
            assert_eq!(fs::metadata(&seg).unwrap().len(), good_len);
            j.append(&[join(4)]).unwrap();
        }
        let (_, rec) = Journal::open(dir.path()).unwrap();
        assert_eq!(rec.records.len(), 4);
    }

    #[test]
    fn the_write_probe_leaves_nothing_and_a_crash_mid_probe_is_a_torn_tail() {
        let dir = tempfile::tempdir().unwrap();
        let seg = {
            let (mut j, _) = Journal::open(dir.path()).unwrap();
            j.append(&[join(1), join(2)]).unwrap();
            let len = fs::metadata(&j.path).unwrap().len();
            j.probe().unwrap();
            assert_eq!(fs::metadata(&j.path).unwrap().len(), len);
            j.append(&[join(3)]).unwrap();
            j.path.clone()
        };
        // Killed between the probe's write and its cut: its bytes stay at the end.
        let mut f = OpenOptions::new().append(true).open(&seg).unwrap();
        f.write_all(&[0xFF; PROBE_BYTES / 2]).unwrap();
        drop(f);
        let (_, rec) = Journal::open(dir.path()).unwrap();
        assert_eq!(rec.records, vec![join(1), join(2), join(3)]);
        assert_eq!(rec.dropped_tail_bytes, (PROBE_BYTES / 2) as u64);
    }

    #[test]
    fn a_flipped_byte_in_the_tail_is_not_loaded() {
        let dir = tempfile::tempdir().unwrap();
        {
            let (mut j, _) = Journal::open(dir.path()).unwrap();
            j.append(&[join(1)]).unwrap();
            j.append(&[join(2)]).unwrap();
        }
        let seg = numbered(dir.path(), "journal-", ".log").unwrap()[0]
            .1
            .clone();
        let mut bytes = fs::read(&seg).unwrap();
        let n = bytes.len();
        bytes[n - 2] ^= 0xff;
        fs::write(&seg, &bytes).unwrap();
        let (_, rec) = Journal::open(dir.path()).unwrap();
        assert_eq!(rec.records, vec![join(1)]);
    }

    #[test]
    fn snapshot_replaces_old_segments() {
        let dir = tempfile::tempdir().unwrap();
        {
            let (mut j, _) = Journal::open(dir.path()).unwrap();
            j.append(&[join(1), join(2)]).unwrap();
            j.snapshot(b"state-after-2").unwrap();
            j.append(&[join(3)]).unwrap();
        }
        let (mut j, rec) = Journal::open(dir.path()).unwrap();
        assert_eq!(rec.snapshot, Some((2, b"state-after-2".to_vec())));
        assert_eq!(rec.records, vec![join(3)]);
        assert_eq!(numbered(dir.path(), "journal-", ".log").unwrap().len(), 1);
        j.append(&[join(4)]).unwrap();
        drop(j);
        let (_, rec) = Journal::open(dir.path()).unwrap();
        assert_eq!(rec.records, vec![join(3), join(4)]);
    }

    #[test]
    fn data_of_another_format_is_refused_not_decoded() {
        let dir = tempfile::tempdir().unwrap();
        {
            let (mut j, _) = Journal::open(dir.path()).unwrap();
            j.append(&[join(1)]).unwrap();
        }
        let marker = dir.path().join(FORMAT_FILE);
        assert_eq!(
            fs::read_to_string(&marker).unwrap(),
            format!("xface-store {FORMAT}\n")
        );
        fs::write(&marker, "xface-store 999\n").unwrap();
        let e = Journal::open(dir.path()).err().unwrap();
        assert!(e.to_string().contains("format 999"), "{e}");
        // Format 2 snapshots had no belief: refused, never decoded.
        fs::write(&marker, "xface-store 2\n").unwrap();
        let e = Journal::open(dir.path()).err().unwrap();
        assert!(e.to_string().contains("format 2,"), "{e}");
        // Format 6 snapshots had no region prior: refused too.
        fs::write(&marker, "xface-store 6\n").unwrap();
        let e = Journal::open(dir.path()).err().unwrap();
        assert!(e.to_string().contains("format 6,"), "{e}");
        // Format 4 records held wire types: refused too.
        fs::write(&marker, "xface-store 4\n").unwrap();
        let e = Journal::open(dir.path()).err().unwrap();
        assert!(e.to_string().contains("format 4,"), "{e}");
        // Data from before the marker existed is refused too.
        fs::remove_file(&marker).unwrap();
        assert!(matches!(
            Journal::open(dir.path()),
            Err(StoreError::Format { .. })
        ));
    }

    #[test]
    fn an_intact_frame_that_does_not_decode_stops_recovery_and_is_kept() {
        let dir = tempfile::tempdir().unwrap();
        {
            let (mut j, _) = Journal::open(dir.path()).unwrap();
            j.append(&[join(1)]).unwrap();
        }
        let seg = numbered(dir.path(), "journal-", ".log").unwrap()[0]
            .1
            .clone();
        // A whole frame (right length, right CRC) whose payload is no entry.
        let payload = [0xffu8; 12];
        let mut frame = (payload.len() as u32).to_le_bytes().to_vec();
        frame.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
        frame.extend_from_slice(&payload);
        let mut f = OpenOptions::new().append(true).open(&seg).unwrap();
        f.write_all(&frame).unwrap();
        drop(f);
        let len = fs::metadata(&seg).unwrap().len();
        let e = Journal::open(dir.path()).err().unwrap();
        assert!(matches!(e, StoreError::Corrupt { .. }), "{e}");
        assert_eq!(fs::metadata(&seg).unwrap().len(), len, "nothing truncated");
    }
}
