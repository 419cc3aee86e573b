//! The mission as ICS forms a Documentation Unit files: the ICS 214 activity log and an
//! ICS 204-style assignment list, both CSV (RFC 4180, through the `csv` crate: quoting of
//! notes with commas, quotes and line breaks is its job, not ours).
//!
//! ICS 214's blocks 1 (incident name), 3 (name: the unit or resource), 4 (ICS position) and 7
//! (activity log: date/time, notable activities) become columns, one row per entry of the
//! mission's log ([`crate::operation::exchange::LogEntry`]): every find, confirmation, verdict,
//! assignment and blocked cell, with who and when. ICS 204's block 5 (resources assigned) and
//! 6 (work assignments) become one row per agent: its sector, its current target and where it
//! reports from; block 7 (special instructions) lists the blocked cells to keep clear of.
//!
//! Times are UTC, RFC 3339 with milliseconds (`iso8601_ms`, the TAK events' form: one fixed
//! width, so a spreadsheet sorts them as text too). Places are cells with their MGRS reference when the mission has
//! `[geo]` (empty without).

use xface_protocol::picture::grid::Cell;
use xface_protocol::scenario::AgentKind;

use crate::operation::exchange::{Activity, Actor, LogEntry, Verdict};
use crate::outputs::cot::iso8601_ms;
use crate::outputs::geo::{CellMgrs, GeoFrame};

/// What the ICS 204 list needs of one agent.
#[derive(Clone, Debug, PartialEq)]
pub struct AssignedResource {
    pub id: u32,
    pub kind: AgentKind,
    pub active: bool,
    pub position: Cell,
    pub sector_cells: usize,
    pub target: Option<Cell>,
}

/// The ICS 214 activity log as CSV: a header row, then one row per log entry, oldest first.
/// `thinned` old assignments dropped from the log (past its bound) are named in a last row.
pub fn ics214(incident: &str, log: &[LogEntry], thinned: u64, frame: Option<&GeoFrame>) -> String {
    let mut w = csv::Writer::from_writer(Vec::new());
    let header = [
        "incident_name",
        "date_time_utc",
        "mission_time_s",
        "name",
        "ics_position",
        "activity",
        "cell",
        "mgrs",
        "notable_activities",
    ];
    // Writing to a Vec cannot fail; a record that could not be written is left out.
    let _ = w.write_record(header);
    for e in log {
        let (activity, cell, text) = describe(&e.activity);
        let row = [
            incident.to_owned(),
            iso8601_ms(e.at_ms),
            format!("{:.0}", e.time_s),
            e.by.to_string(),
            position_of(e.by).to_owned(),
            activity.to_owned(),
            cell.map(cell_text).unwrap_or_default(),
            cell.and_then(|c| frame.and_then(|f| f.mgrs(c)))
                .unwrap_or_default(),
            text,
        ];
        let _ = w.write_record(&row);
    }
    if thinned > 0 {
        let note = format!(
            "{thinned} older assignments were thinned out of the log (finds, verdicts and \
             blocked cells never are)"
        );
        let _ = w.write_record([incident, "", "", "core", "", "note", "", "", &note]);
    }
    finish(w)
}

/// The ICS 204-style assignment list as CSV: one row per agent, by id.
pub fn ics204(
    incident: &str,
    period: (u64, u64),
    resources: &[AssignedResource],
    blocked: &[Cell],
    frame: Option<&GeoFrame>,
) -> String {
    let mut w = csv::Writer::from_writer(Vec::new());
    let _ = w.write_record([
        "incident_name",
        "operational_period_from_utc",
        "operational_period_to_utc",
        "resource_identifier",
        "kind",
        "status",
        "reporting_location_cell",
        "reporting_location_mgrs",
        "work_assignment",
        "target_cell",
        "target_mgrs",
        "special_instructions",
    ]);
    let mgrs = |c: Cell| frame.and_then(|f| f.mgrs(c)).unwrap_or_default();
    let keep_clear = if blocked.is_empty() {
        String::new()
    } else {
        let cells: Vec<String> = blocked
            .iter()
            .map(|&c| match frame.and_then(|f| f.mgrs(c)) {
                Some(m) => format!("{} {m}", cell_text(c)),
                None => cell_text(c),
            })
            .collect();
        format!("keep clear, reported unreachable: {}", cells.join("; "))
    };
    for r in resources {
        let work = match (r.active, r.sector_cells) {
            (false, _) => "out of contact: sector handed to the others".to_owned(),
            (true, 0) => "no sector (nothing left to search for it)".to_owned(),
            (true, n) => format!("search sector of {n} cells"),
        };
        let row = [
            incident.to_owned(),
            iso8601_ms(period.0),
            iso8601_ms(period.1),
            format!("agent {}", r.id),
            kind_name(r.kind).to_owned(),
            if r.active { "assigned" } else { "lost" }.to_owned(),
            cell_text(r.position),
            mgrs(r.position),
            work,
            r.target.map(cell_text).unwrap_or_default(),
            r.target.map(mgrs).unwrap_or_default(),
            keep_clear.clone(),
        ];
        let _ = w.write_record(&row);
    }
    finish(w)
}

fn finish(w: csv::Writer<Vec<u8>>) -> String {
    let bytes = w.into_inner().unwrap_or_default();
    // Every field written is a Rust string: the bytes are UTF-8.
    String::from_utf8(bytes).unwrap_or_default()
}

/// An entry's activity name, cell and words.
fn describe(a: &Activity) -> (&'static str, Option<Cell>, String) {
    match a {
        Activity::Detected { cell } => (
            "detected",
            Some(*cell),
            "first positive detection: a find opened".into(),
        ),
        Activity::Confirmed { cell, posterior } => (
            "sensor_confirmed",
            Some(*cell),
            format!("the sensors' confirmation rule held at P = {posterior:.4}; unverified"),
        ),
        Activity::Judged {
            cell,
            verdict,
            note,
        } => {
            let what = match verdict {
                Verdict::Verified => "verified: someone is there",
                Verdict::Rejected => "rejected: nobody there, a false alarm",
            };
            let text = if note.is_empty() {
                what.to_owned()
            } else {
                format!("{what} ({note})")
            };
            (
                match verdict {
                    Verdict::Verified => "verified",
                    Verdict::Rejected => "rejected",
                },
                Some(*cell),
                text,
            )
        }
        Activity::Assigned { agent, target } => match target {
            Some(c) => (
                "assigned",
                Some(*c),
                format!("agent {agent} sent to search here"),
            ),
            None => (
                "assigned",
                None,
                format!("agent {agent}: no target left to search"),
            ),
        },
        Activity::Searched { cell } => (
            "searched",
            Some(*cell),
            "searched on foot: nobody here".into(),
        ),
        Activity::Blocked { cell, note } => (
            "blocked",
            Some(*cell),
            if note.is_empty() {
                "can't reach: left out of planning".into()
            } else {
                format!("can't reach: left out of planning ({note})")
            },
        ),
    }
}

fn position_of(by: Actor) -> &'static str {
    match by {
        Actor::Commander => "Incident Commander",
        Actor::Agent(_) => "Search resource",
        Actor::Core => "Planning (X-FACE core)",
    }
}

fn kind_name(k: AgentKind) -> &'static str {
    match k {
        AgentKind::Responder => "responder",
        AgentKind::Drone => "drone",
        AgentKind::Robot => "robot",
    }
}

fn cell_text(c: Cell) -> String {
    format!("({}, {})", c.x, c.y)
}

#[cfg(test)]
mod tests {
    use xface_protocol::picture::grid::Dims;
    use xface_protocol::scenario::Geo;

    use super::*;

    fn entry(at_ms: u64, by: Actor, activity: Activity) -> LogEntry {
        LogEntry {
            at_ms,
            time_s: at_ms as f64 / 1000.0,
            by,
            activity,
        }
    }

    fn frame() -> GeoFrame {
        GeoFrame::new(
            &Geo {
                origin: [-19.05, -169.92],
                rotation_deg: 0.0,
            },
            20.0,
            Dims::new(10, 10),
        )
    }

    #[test]
    fn the_activity_log_reads_back_as_csv_with_who_when_and_where() {
        let c = Cell::new(3, 4);
        let log = vec![
            entry(
                1_766_000_000_000,
                Actor::Agent(2),
                Activity::Detected { cell: c },
            ),
            entry(
                1_766_000_060_000,
                Actor::Commander,
                Activity::Judged {
                    cell: c,
                    verdict: Verdict::Rejected,
                    note: "dog team: \"nothing\", checked twice\nline two".into(),
                },
            ),
            entry(
                1_766_000_061_000,
                Actor::Core,
                Activity::Assigned {
                    agent: 2,
                    target: None,
                },
            ),
        ];
        let f = frame();
        let text = ics214("Alofi quake", &log, 7, Some(&f));
        let mut r = csv::Reader::from_reader(text.as_bytes());
        let rows: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), 4);
        assert_eq!(&rows[0][1], "2025-12-17T19:33:20.000Z");
        assert_eq!(
            (&rows[0][3], &rows[0][5], &rows[0][6]),
            ("agent 2", "detected", "(3, 4)")
        );
        assert_eq!(rows[0][7], f.mgrs(c).unwrap());
        assert_eq!(
            (&rows[1][3], &rows[1][4]),
            ("commander", "Incident Commander")
        );
        // The note survives its quotes, comma and line break.
        assert!(
            rows[1][8].contains("\"nothing\", checked twice\nline two"),
            "{}",
            &rows[1][8]
        );
        assert_eq!((&rows[2][6], &rows[2][7]), ("", ""));
        assert!(rows[3][8].starts_with("7 older assignments"));
        // No geo: no MGRS, the rest the same.
        let plain = ics214("x", &log[..1], 0, None);
        assert!(plain.lines().nth(1).unwrap().contains("\"(3, 4)\","));
    }

    #[test]
    fn the_assignment_list_has_a_row_per_resource_and_the_blocked_cells() {
        let resources = [
            AssignedResource {
                id: 1,
                kind: AgentKind::Responder,
                active: true,
                position: Cell::new(0, 0),
                sector_cells: 12,
                target: Some(Cell::new(2, 2)),
            },
            AssignedResource {
                id: 4,
                kind: AgentKind::Drone,
                active: false,
                position: Cell::new(9, 9),
                sector_cells: 0,
                target: None,
            },
        ];
        let f = frame();
        let text = ics204(
            "t",
            (0, 3_600_000),
            &resources,
            &[Cell::new(5, 5)],
            Some(&f),
        );
        let mut r = csv::Reader::from_reader(text.as_bytes());
        let rows: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), 2);
        assert_eq!(
            (&rows[0][1], &rows[0][2]),
            ("1970-01-01T00:00:00.000Z", "1970-01-01T01:00:00.000Z")
        );
        assert_eq!((&rows[0][3], &rows[0][5]), ("agent 1", "assigned"));
        assert_eq!(&rows[0][8], "search sector of 12 cells");
        assert_eq!(rows[0][10], f.mgrs(Cell::new(2, 2)).unwrap());
        assert_eq!((&rows[1][4], &rows[1][5]), ("drone", "lost"));
        assert!(
            rows[1][11].contains("(5, 5)")
                && rows[1][11].contains(&f.mgrs(Cell::new(5, 5)).unwrap())
        );
    }
}
