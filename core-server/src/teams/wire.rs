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
//! - `sar.<team>.hb`: a heartbeat (payload the sender's Unix ms), so a quiet team is still
//!   heard from.
//!
//! Text payloads: they are a few bytes either way, and a capture stays readable.

use xface_protocol::belief::CellCounts;

/// Subject prefix of everything shared.
pub const ROOT: &str = "sar";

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
    Scan { cell: u32, counts: CellCounts },
    Confirmed { cell: u32 },
    Heartbeat,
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

pub fn heartbeat_subject(team: &str) -> String {
    format!("{ROOT}.{team}.hb")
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
}
