//! What one core publishes for the others, and the typed parse of what it receives.
//!
//! Subjects (`sar.<team>.>` is the only thing a team may publish, enforced by the servers):
//!
//! - `sar.<team>.scan.<cell>`: the team's own running totals of the cell's scans, per agent
//!   kind, as `p0,p1,p2,n0,n1,n2` (positives then negatives; responder, drone, robot). Absolute
//!   counts, so the newest message of a subject says everything (`max_msgs_per_subject: 1`),
//!   and copies arriving twice or out of order fold to the same state with `max`.
//! - `sar.<team>.conf.<cell>`: the team confirmed the cell; payload the mission time (s).
//!   Sent with `Nats-Msg-Id: <team>.conf.<cell>`, so a retry is stored once.
//! - `sar.<team>.pos.<agent>`: where one of the team's active agents is, what it can do and
//!   where it is headed, as `cell,flying,perf,pd,target` (`flying` 0 or 1, `perf` and `pd` in
//!   `[0, 1]` with 3 decimals, `target` a cell index or `-`; a payload without `target` is
//!   read as `-`), so other cores leave it its share of the ground when they draw sectors and
//!   do not send their agents to the footprint it is about to scan; an empty payload says the
//!   agent left (lost or done). Latest value per subject, like the scan totals.
//! - `sar.<team>.hb`: a heartbeat (payload the sender's Unix ms), so a quiet team is still
//!   heard from.
//!
//! Outside every stream, as plain messages (lost when nobody listens, never replayed):
//!
//! - `sar-signal.<team>.hub-back`: the team's core saw the hub answer again after it was away
//!   (payload the sender's Unix ms). A core that did not see the hub go (its link was up, it
//!   looked between two checks) learns from it that its sources through the hub are stalled.
//!
//! Text payloads: they are a few bytes either way, and a capture stays readable.

use xface_protocol::picture::belief::CellCounts;

/// Subject prefix of everything shared.
pub const ROOT: &str = "sar";

/// Subject prefix of the plain signals between cores (no stream captures it).
pub const SIGNAL_ROOT: &str = "sar-signal";

/// Longest team id (it becomes a subject token and part of stream names).
pub const MAX_TEAM_LEN: usize = 32;

/// Whether `id` can name a team: 1-32 of `[a-z0-9_-]` (a subject token and a stream-name
/// part, so no dots, wildcards or spaces).
pub fn valid_team(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= MAX_TEAM_LEN
        && id
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-')
}

/// One decoded message from another team.
#[derive(Clone, Debug, PartialEq)]
pub enum Shared {
    Scan {
        cell: u32,
        counts: CellCounts,
    },
    Confirmed {
        cell: u32,
    },
    /// `seat: None`: the agent left.
    Position {
        agent: u32,
        seat: Option<SeatMsg>,
    },
    Heartbeat,
}

/// One agent's seat as shared: enough for another core's sector allocation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SeatMsg {
    /// Row-major cell index.
    pub cell: u32,
    pub flying: bool,
    /// Battery times communication success, in thousandths (rounded, so that a battery
    /// draining by a hair is not a new message every tick).
    pub perf_milli: u16,
    /// Calibrated detection probability, in thousandths.
    pub pd_milli: u16,
    /// The cell the agent's core sent it to scan next (row-major), if any.
    pub target: Option<u32>,
}

impl SeatMsg {
    /// Rounds `perf` and `pd` to thousandths (clamped to `[0, 1]`; NaN counts as 0).
    pub fn new(cell: u32, flying: bool, perf: f64, pd: f64, target: Option<u32>) -> Self {
        let milli = |v: f64| (v.clamp(0.0, 1.0) * 1000.0).round() as u16;
        Self {
            cell,
            flying,
            perf_milli: milli(if perf.is_nan() { 0.0 } else { perf }),
            pd_milli: milli(if pd.is_nan() { 0.0 } else { pd }),
            target,
        }
    }

    pub fn perf(&self) -> f64 {
        f64::from(self.perf_milli) / 1000.0
    }

    pub fn pd(&self) -> f64 {
        f64::from(self.pd_milli) / 1000.0
    }
}

/// Why a received message was dropped (counted, never applied).
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum WireError {
    #[error("subject {0:?} is not sar.<team>.<kind>[.<cell>]")]
    Subject(String),
    #[error("bad team id in {0:?}")]
    Team(String),
    #[error("cell {cell} is outside the map of {cells} cells")]
    Cell { cell: u64, cells: usize },
    #[error("payload of {0:?} does not parse")]
    Payload(String),
}

pub fn scan_subject(team: &str, cell: usize) -> String {
    format!("{ROOT}.{team}.scan.{cell}")
}

pub fn conf_subject(team: &str, cell: usize) -> String {
    format!("{ROOT}.{team}.conf.{cell}")
}

pub fn pos_subject(team: &str, agent: u32) -> String {
    format!("{ROOT}.{team}.pos.{agent}")
}

/// `cell,flying,perf,pd,target`; `None` (the agent left) is the empty payload.
pub fn encode_seat(seat: Option<&SeatMsg>) -> Vec<u8> {
    seat.map_or_else(Vec::new, |s| {
        let target = s.target.map_or_else(|| "-".to_owned(), |t| t.to_string());
        format!(
            "{},{},{}.{:03},{}.{:03},{target}",
            s.cell,
            u8::from(s.flying),
            s.perf_milli / 1000,
            s.perf_milli % 1000,
            s.pd_milli / 1000,
            s.pd_milli % 1000
        )
        .into_bytes()
    })
}

/// The inverse of [`encode_seat`]; the outer `None` means malformed.
fn decode_seat(payload: &[u8], cells: usize) -> Option<Option<SeatMsg>> {
    if payload.is_empty() {
        return Some(None);
    }
    let text = std::str::from_utf8(payload).ok()?;
    let mut parts = text.split(',');
    let cell: u32 = parts.next()?.parse().ok()?;
    let flying = match parts.next()? {
        "0" => false,
        "1" => true,
        _ => return None,
    };
    let unit = |p: Option<&str>| -> Option<f64> {
        let v: f64 = p?.parse().ok()?;
        (0.0..=1.0).contains(&v).then_some(v)
    };
    let perf = unit(parts.next())?;
    let pd = unit(parts.next())?;
    let target = match parts.next() {
        None | Some("-") => None,
        Some(t) => Some(t.parse::<u32>().ok().filter(|&t| (t as usize) < cells)?),
    };
    if parts.next().is_some() || cell as usize >= cells {
        return None;
    }
    Some(Some(SeatMsg::new(cell, flying, perf, pd, target)))
}

pub fn heartbeat_subject(team: &str) -> String {
    format!("{ROOT}.{team}.hb")
}

/// The signal that `team` saw the hub come back.
pub fn hub_back_subject(team: &str) -> String {
    format!("{SIGNAL_ROOT}.{team}.hub-back")
}

/// What a core subscribes to for the other cores' hub-back signals.
pub fn hub_back_filter() -> String {
    format!("{SIGNAL_ROOT}.*.hub-back")
}

/// The team a hub-back signal came from, if `subject` is a well-formed one.
pub fn hub_back_team(subject: &str) -> Option<&str> {
    let mut tokens = subject.split('.');
    if tokens.next() != Some(SIGNAL_ROOT) {
        return None;
    }
    let team = tokens.next().filter(|t| valid_team(t))?;
    (tokens.next() == Some("hub-back") && tokens.next().is_none()).then_some(team)
}

/// `p0,p1,p2,n0,n1,n2`.
pub fn encode_counts(c: &CellCounts) -> Vec<u8> {
    let [p0, p1, p2] = c.pos;
    let [n0, n1, n2] = c.neg;
    format!("{p0},{p1},{p2},{n0},{n1},{n2}").into_bytes()
}

fn decode_counts(payload: &[u8]) -> Option<CellCounts> {
    let text = std::str::from_utf8(payload).ok()?;
    let mut v = [0u32; 6];
    let mut parts = text.split(',');
    for slot in &mut v {
        *slot = parts.next()?.parse().ok()?;
    }
    if parts.next().is_some() {
        return None;
    }
    Some(CellCounts {
        pos: [v[0], v[1], v[2]],
        neg: [v[3], v[4], v[5]],
    })
}

/// Parses a message's subject and payload: the team it came from and what it says. `cells`
/// is the map's cell count (a cell index at or past it is refused).
pub fn decode<'a>(
    subject: &'a str,
    payload: &[u8],
    cells: usize,
) -> Result<(&'a str, Shared), WireError> {
    let bad = || WireError::Subject(subject.chars().take(128).collect());
    let mut tokens = subject.split('.');
    if tokens.next() != Some(ROOT) {
        return Err(bad());
    }
    let team = tokens.next().ok_or_else(bad)?;
    if !valid_team(team) {
        return Err(WireError::Team(team.chars().take(64).collect()));
    }
    let kind = tokens.next().ok_or_else(bad)?;
    let cell = tokens.next();
    if tokens.next().is_some() {
        return Err(bad());
    }
    let cell_index = || -> Result<u32, WireError> {
        let c: u64 = cell.and_then(|c| c.parse().ok()).ok_or_else(bad)?;
        if c >= cells as u64 {
            return Err(WireError::Cell { cell: c, cells });
        }
        Ok(c as u32)
    };
    let payload_err = || WireError::Payload(subject.chars().take(128).collect());
    let msg = match (kind, cell.is_some()) {
        ("scan", true) => Shared::Scan {
            cell: cell_index()?,
            counts: decode_counts(payload).ok_or_else(payload_err)?,
        },
        ("conf", true) => Shared::Confirmed {
            cell: cell_index()?,
        },
        ("pos", true) => Shared::Position {
            agent: cell.and_then(|a| a.parse().ok()).ok_or_else(bad)?,
            seat: decode_seat(payload, cells).ok_or_else(payload_err)?,
        },
        ("hb", false) => Shared::Heartbeat,
        _ => return Err(bad()),
    };
    Ok((team, msg))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn counts_round_trip_and_subjects_parse() {
        let c = CellCounts {
            pos: [1, 0, 7],
            neg: [3, 4_000_000_000, 0],
        };
        let subject = scan_subject("t2", 99);
        let (team, msg) = decode(&subject, &encode_counts(&c), 100).unwrap();
        assert_eq!(team, "t2");
        assert_eq!(
            msg,
            Shared::Scan {
                cell: 99,
                counts: c
            }
        );
        assert_eq!(
            decode(&conf_subject("a-b_c", 0), b"12.5", 100).unwrap(),
            ("a-b_c", Shared::Confirmed { cell: 0 })
        );
        assert_eq!(
            decode(&heartbeat_subject("t1"), b"1", 1).unwrap().1,
            Shared::Heartbeat
        );
        let seat = SeatMsg::new(42, true, 0.8125, 0.85, Some(7));
        assert_eq!((seat.perf_milli, seat.pd_milli), (813, 850));
        for s in [
            Some(seat),
            Some(SeatMsg {
                target: None,
                ..seat
            }),
            None,
        ] {
            let payload = encode_seat(s.as_ref());
            assert_eq!(
                decode(&pos_subject("t2", 7), &payload, 100).unwrap(),
                ("t2", Shared::Position { agent: 7, seat: s })
            );
        }
        assert_eq!(
            encode_seat(Some(&SeatMsg::new(3, false, 1.0, 0.05, None))),
            b"3,0,1.000,0.050,-"
        );
        // Without the target field (a core of the previous minor version): no target.
        assert_eq!(
            decode("sar.t2.pos.1", b"3,0,1.000,0.050", 100).unwrap().1,
            Shared::Position {
                agent: 1,
                seat: Some(SeatMsg::new(3, false, 1.0, 0.05, None))
            }
        );
    }

    #[test]
    fn malformed_positions_are_refused() {
        for payload in [
            &b"100,0,0.5,0.5"[..],
            b"1,2,0.5,0.5",
            b"1,0,1.5,0.5",
            b"1,0,0.5,NaN",
            b"1,0,0.5",
            b"1,0,0.5,0.5,100",
            b"1,0,0.5,0.5,x",
            b"1,0,0.5,0.5,9,9",
            b"-1,0,0.5,0.5",
        ] {
            assert!(
                matches!(
                    decode("sar.t2.pos.1", payload, 100),
                    Err(WireError::Payload(_))
                ),
                "{payload:?}"
            );
        }
        assert!(decode("sar.t2.pos.x", b"", 100).is_err());
        assert!(decode("sar.t2.pos", b"", 100).is_err());
    }

    #[test]
    fn malformed_messages_are_refused_with_a_reason() {
        let ok = b"1,0,0,2,0,0";
        assert!(matches!(
            decode("sar.t2.scan.100", ok, 100),
            Err(WireError::Cell { cell: 100, .. })
        ));
        for subject in [
            "xyz.t2.scan.1",
            "sar",
            "sar.t2",
            "sar.t2.scan",
            "sar.t2.scan.1.2",
            "sar.t2.scan.-1",
            "sar.t2.scan.99999999999999999999999",
            "sar.t2.hb.3",
            "sar.t2.what.3",
        ] {
            assert!(decode(subject, ok, 100).is_err(), "{subject}");
        }
        assert!(matches!(
            decode("sar.T2.scan.1", ok, 100),
            Err(WireError::Team(_))
        ));
        for payload in [
            &b""[..],
            b"1,2,3,4,5",
            b"1,2,3,4,5,6,7",
            b"1,2,3,4,5,-6",
            b"1,2,3,4,5,x",
            b"\xff\xfe",
        ] {
            assert!(
                matches!(
                    decode("sar.t2.scan.1", payload, 100),
                    Err(WireError::Payload(_))
                ),
                "{payload:?}"
            );
        }
        assert!(!valid_team(""));
        assert!(!valid_team("a.b"));
        assert!(!valid_team(&"a".repeat(33)));
    }

    #[test]
    fn hub_back_signals_name_their_team() {
        assert_eq!(hub_back_team(&hub_back_subject("t2")), Some("t2"));
        for subject in [
            "sar.t2.hub-back",
            "sar-signal.T2.hub-back",
            "sar-signal.t2.hub-back.x",
            "sar-signal.t2.hb",
            "sar-signal.t2",
            "sar-signal",
        ] {
            assert_eq!(hub_back_team(subject), None, "{subject}");
        }
        // The filter is the subject with the team a wildcard: it matches what the parse accepts.
        assert_eq!(hub_back_filter().replace('*', "t2"), hub_back_subject("t2"));
    }
}
