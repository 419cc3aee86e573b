//! Wire types to the board's own and back: the only place where the two meet.
//!
//! Requests are mapped after the router has checked them (cells on the grid, battery, scan
//! count), answers after the writer has made them durable, outside the state lock.

use xface_protocol::picture::grid::Cell;
use xface_protocol::wire::{
    Assignment, BeliefStatus, CellChange, JoinRequest, JoinResponse, KindValues, ProtocolVersion,
    ReportRequest, ReportResponse, Verdict as WireVerdict, VerdictRequest, VerdictResponse,
};

use crate::operation::exchange::{
    Actor, AgentReport, CellState, Held, JoinAnswer, Joining, ReportAnswer, Scan, SensorReading,
    Tasking, Verdict, VerdictAnswer, VerdictOrder,
};
use crate::outputs::view::find_state;

pub fn joining(req: &JoinRequest) -> Joining {
    Joining {
        kind: req.kind,
        position: req.position,
        battery: req.battery,
    }
}

/// The report, and what the agent says it holds (which shapes the answer only).
pub fn agent_report(req: ReportRequest) -> (AgentReport, Held) {
    let held = Held {
        map_version: req.known_version,
        sector: req.known_sector,
    };
    let report = AgentReport {
        seq: req.seq,
        step: req.step,
        position: req.position,
        battery: req.battery,
        scans: req
            .scans
            .into_iter()
            .map(|s| Scan {
                cell: s.cell,
                detected: s.detected,
            })
            .collect(),
    };
    (report, held)
}

pub fn assignment(t: Tasking) -> Assignment {
    let sector_omitted = t.sector.is_none();
    Assignment {
        sector_version: t.sector_version,
        sector: t.sector.unwrap_or_default(),
        sector_fingerprint: t.fingerprint,
        sector_omitted,
        next_target: t.next_target,
    }
}

pub fn cell_change(c: CellState) -> CellChange {
    CellChange {
        cell: c.cell,
        heat: c.heat,
        scans: c.scans,
        positives: c.positives,
        confirmed: c.confirmed,
    }
}

pub fn belief_status(r: SensorReading) -> BeliefStatus {
    BeliefStatus {
        false_alarm_prob: r.false_alarm_prob,
        detection_prob: KindValues::from_array(r.detection_prob),
        nominal_false_alarm_prob: r.nominal_false_alarm_prob,
        nominal_detection_prob: KindValues::from_array(r.nominal_detection_prob),
        prior_version: r.prior_version,
        prior_weights: r.prior_weights.to_vec(),
        refits: r.refits,
        learned_prior_share: r.learned_prior_share,
    }
}

pub fn report_response(a: ReportAnswer) -> ReportResponse {
    ReportResponse {
        seq: a.seq,
        duplicate: a.duplicate,
        assignment: assignment(a.tasking),
        map_version: a.map_version,
        changes: a.changes.into_iter().map(cell_change).collect(),
        confirmed: a.confirmed,
        model_version: a.model_version,
        truncated: a.changes_through < a.map_version,
        changes_through: Some(a.changes_through),
        teammates: a.teammates,
        belief: Some(belief_status(a.belief)),
    }
}

pub fn join_response(a: JoinAnswer) -> JoinResponse {
    JoinResponse {
        id: a.id,
        last_seq: a.last_seq,
        assignment: assignment(a.tasking),
        map_version: a.map_version,
        model_version: a.model_version,
        protocol: Some(ProtocolVersion::CURRENT),
    }
}

/// A commander's (or a responder's) verdict as the board takes it.
pub fn verdict_order(req: &VerdictRequest, by: Actor, note: String) -> VerdictOrder {
    VerdictOrder {
        cell: req.cell,
        verdict: match req.verdict {
            WireVerdict::Verified => Verdict::Verified,
            WireVerdict::Rejected => Verdict::Rejected,
        },
        by,
        note,
    }
}

/// The wire answer to a verdict.
pub fn verdict_response(cell: Cell, a: VerdictAnswer) -> VerdictResponse {
    VerdictResponse {
        cell,
        state: find_state(a.status),
        map_version: a.map_version,
        unchanged: a.unchanged,
    }
}

#[cfg(test)]
mod tests {
    use xface_protocol::picture::grid::Cell;
    use xface_protocol::wire::ScanReport;

    use super::*;

    #[test]
    fn a_report_keeps_every_field_the_board_needs() {
        let req = ReportRequest {
            seq: 7,
            step: 40,
            position: Cell::new(1, 2),
            battery: 0.5,
            scans: vec![ScanReport {
                cell: Cell::new(3, 4),
                detected: true,
            }],
            known_version: Some(12),
            known_sector: None,
            // Not the board's: the router keeps it in the live fix table.
            fix: None,
        };
        let (report, held) = agent_report(req);
        assert_eq!((report.seq, report.step, report.battery), (7, 40, 0.5));
        assert_eq!(report.position, Cell::new(1, 2));
        assert_eq!(
            report.scans,
            [Scan {
                cell: Cell::new(3, 4),
                detected: true
            }]
        );
        assert_eq!(
            held,
            Held {
                map_version: Some(12),
                sector: None
            }
        );
    }

    #[test]
    fn a_held_sector_is_omitted() {
        let tasking = |sector| Tasking {
            sector_version: 3,
            sector,
            fingerprint: 77,
            next_target: Some(Cell::new(5, 5)),
        };
        let held = assignment(tasking(None));
        assert!(held.sector_omitted && held.sector.is_empty());
        let sent = assignment(tasking(Some(vec![Cell::new(0, 0)])));
        assert!(!sent.sector_omitted);
        assert_eq!(sent.sector, [Cell::new(0, 0)]);
        assert_eq!((sent.sector_fingerprint, sent.sector_version), (77, 3));
    }

    #[test]
    fn a_list_cut_short_of_the_map_version_is_truncated() {
        let answer = |through| ReportAnswer {
            seq: 1,
            duplicate: false,
            tasking: Tasking {
                sector_version: 1,
                sector: None,
                fingerprint: 0,
                next_target: None,
            },
            map_version: 9,
            changes: Vec::new(),
            changes_through: through,
            confirmed: Vec::new(),
            model_version: None,
            teammates: Vec::new(),
            belief: SensorReading {
                false_alarm_prob: 0.02,
                detection_prob: [0.9, 0.8, 0.7],
                nominal_false_alarm_prob: 0.01,
                nominal_detection_prob: [0.9, 0.8, 0.7],
                prior_version: 0,
                prior_weights: [0.0; xface_protocol::picture::belief::FEATURES],
                refits: 2,
                learned_prior_share: 1.0,
            },
        };
        let cut = report_response(answer(4));
        assert!(cut.truncated);
        assert_eq!(cut.changes_through, Some(4));
        assert!(!report_response(answer(9)).truncated);
        assert_eq!(cut.belief.unwrap().detection_prob.drone, 0.8);
    }
}
