//! Tests of the journal's record layout: every record survives postcard, and the layout stays
//! apart from the wire types.

use super::super::journal::{EntryRef, Record};
use super::*;

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn entry(lsn: u64, record: &Record) -> String {
    hex(&xface_protocol::codec::encode_body(&EntryRef { lsn, record }).unwrap())
}

/// The stored layout, pinned: these bytes are what format 7 data dirs hold. If this test
/// fails, the layout changed: bump `FORMAT` (older data is then refused, not misread) and
/// update the bytes in the same commit.
#[test]
fn the_stored_layout_is_pinned_by_golden_bytes() {
    let join = Record::Join {
        id: 3,
        kind: StoredKind::Drone,
        position: StoredCell { x: 2, y: 300 },
        battery: 0.5,
        at_ms: 1_700_000_000_000,
    };
    // lsn 1, variant 0, id 3, Drone, [2, 300] as varints, 0.5 as f64 LE, at_ms varint.
    assert_eq!(
        entry(1, &join),
        "0100030102ac02000000000000e03f80d095ffbc31"
    );
    let report = Record::Report {
        id: 3,
        at_ms: 1_700_000_000_123,
        report: StoredReport {
            seq: 7,
            step: 130,
            position: StoredCell { x: 1, y: 2 },
            battery: 1.0,
            scans: vec![
                StoredScan {
                    cell: StoredCell { x: 0, y: 1 },
                    detected: true,
                },
                StoredScan {
                    cell: StoredCell { x: 9, y: 9 },
                    detected: false,
                },
            ],
        },
    };
    assert_eq!(
        entry(2, &report),
        // lsn 2, variant 1, id 3, at_ms; seq 7, step 130, [1, 2], 1.0 as f64 LE,
        // two scans ([0, 1] true, [9, 9] false).
        "020103fbd095ffbc310782010102000000000000f03f02000101090900"
    );
    let upload = Record::Upload {
        agent: 4,
        at_ms: 5,
        body: vec![0xde, 0xad],
    };
    assert_eq!(entry(3, &upload), "0302040502dead");
    let closed = Record::RoundClosed {
        round: 2,
        version: 3,
        at_ms: 6,
        contributors: vec![1, 4],
        model: vec![0x58],
        reliability: 0.5,
    };
    // ... then the reliability as f64 LE.
    assert_eq!(entry(4, &closed), "04030203060201040158000000000000e03f");
    let region = Record::RegionMerged {
        version: 9,
        at_ms: 7,
        teams: vec![StoredRegionInput {
            team: "t2".into(),
            version: 4,
            samples: 3,
            reliability: 1.0,
        }],
        skipped: vec!["t9".into()],
        model: vec![0x58],
    };
    // lsn 5, variant 4, version 9, at_ms 7; one team ("t2", 4, 3, 1.0 as f64 LE);
    // one skipped ("t9"); the model.
    assert_eq!(
        entry(5, &region),
        "05040907010274320403000000000000f03f010274390158"
    );
    let prior = Record::RegionPriorMerged {
        version: 2,
        at_ms: 8,
        teams: vec![StoredRegionInput {
            team: "t1".into(),
            version: 5,
            samples: 40,
            reliability: 1.0,
        }],
        skipped: Vec::new(),
        model: vec![0x58],
    };
    // lsn 6, variant 5, version 2, at_ms 8; one team ("t1", 5, 40, 1.0); none skipped;
    // the model.
    assert_eq!(
        entry(6, &prior),
        "06050208010274310528000000000000f03f000158"
    );
    let verdict = Record::Verdict {
        cell: StoredCell { x: 1, y: 2 },
        verdict: StoredVerdict::Rejected,
        by: StoredActor::Commander,
        note: "ok".into(),
        at_ms: 9,
    };
    // lsn 7, variant 6, [1, 2], Rejected, Commander, "ok", at_ms 9.
    assert_eq!(entry(7, &verdict), "07060102010002 6f6b09".replace(' ', ""));
    let assigned = Record::Assigned {
        agent: 3,
        target: Some(StoredCell { x: 4, y: 5 }),
        at_ms: 10,
    };
    // lsn 8, variant 7, agent 3, Some([4, 5]), at_ms 10.
    assert_eq!(entry(8, &assigned), "080703010405 0a".replace(' ', ""));
    let blocked = Record::Blocked {
        cell: StoredCell { x: 6, y: 7 },
        agent: 2,
        note: String::new(),
        at_ms: 11,
    };
    // lsn 9, variant 8, [6, 7], agent 2, "", at_ms 11.
    assert_eq!(entry(9, &blocked), "0908060702000b");
    let searched = Record::Searched {
        cell: StoredCell { x: 1, y: 1 },
        agent: 2,
        at_ms: 3,
    };
    assert_eq!(entry(11, &searched), "0b0901010203");
    // An agent as actor: variant 1 and its id.
    let by_agent = Record::Verdict {
        cell: StoredCell { x: 0, y: 0 },
        verdict: StoredVerdict::Verified,
        by: StoredActor::Agent(5),
        note: String::new(),
        at_ms: 0,
    };
    assert_eq!(entry(10, &by_agent), "0a060000000105 0000".replace(' ', ""));
}

/// Snapshots hold a few types of the board and the protocol (`MissionSnapshot`: agents' kinds
/// and cells, the board's `ConfirmedCell`): pinned here too, so a change to them fails this test
/// and gets a `FORMAT` bump instead of silently moving the snapshot layout.
#[test]
fn the_types_inside_snapshots_are_pinned_too() {
    use crate::operation::exchange::ConfirmedCell;
    let c = ConfirmedCell {
        cell: Cell::new(2, 300),
        time_s: 0.5,
        agents: vec![1, 4],
        posterior: 0.5,
    };
    assert_eq!(
        hex(&xface_protocol::codec::encode_body(&c).unwrap()),
        "02ac02000000000000e03f020104000000000000e03f"
    );
    let kinds: Vec<String> = AgentKind::ALL
        .iter()
        .map(|k| hex(&xface_protocol::codec::encode_body(k).unwrap()))
        .collect();
    assert_eq!(kinds, ["00", "01", "02"]);
    use crate::operation::exchange::{Activity, Actor, LogEntry, Verdict, VerdictRecord};
    let v = VerdictRecord {
        verdict: Verdict::Verified,
        by: Actor::Agent(2),
        note: "a".into(),
        at_ms: 3,
        time_s: 0.5,
    };
    // Verified, Agent(2), "a", 3, 0.5 as f64 LE.
    assert_eq!(
        hex(&xface_protocol::codec::encode_body(&v).unwrap()),
        "00010201610 3000000000000e03f".replace(' ', "")
    );
    let e = LogEntry {
        at_ms: 4,
        time_s: 0.5,
        by: Actor::Core,
        activity: Activity::Assigned {
            agent: 1,
            target: Some(Cell::new(2, 3)),
        },
    };
    // 4, 0.5, Core (2), Assigned (3), agent 1, Some([2, 3]).
    assert_eq!(
        hex(&xface_protocol::codec::encode_body(&e).unwrap()),
        "04000000000000e03f 02 03 01 01 02 03".replace(' ', "")
    );
}

#[test]
fn a_report_survives_the_trip_through_the_stored_layout() {
    let report = AgentReport {
        seq: 9,
        step: 11,
        position: Cell::new(4, 5),
        battery: 0.75,
        scans: vec![Scan {
            cell: Cell::new(6, 7),
            detected: true,
        }],
    };
    assert_eq!(
        AgentReport::from(StoredReport::from(report.clone())),
        report
    );
    for k in AgentKind::ALL {
        assert_eq!(AgentKind::from(StoredKind::from(k)), k);
    }
}
