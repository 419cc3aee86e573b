//! The live fix table: what each agent's positioning device said at its last report.
//!
//! An agent reading GPS (`xface-agent --gpsd`) sends a [`PositionFix`] with each report: has
//! it a fix now, how accurate, how old. That is a property of the moment, not of the mission,
//! so it is kept here, beside the journaled state and not in it: no record, snapshot or
//! replay carries it, and the journal's format does not move. After a restart the core does
//! not know it until each agent's next report (`/status` shows `null` until then).
//!
//! The table is updated after the writer's durable answer, and only by reports the board
//! applied (never by a replay), and only forward in `seq`: the fix shown always belongs to
//! the report whose position the board holds.

use std::collections::BTreeMap;
use std::sync::Mutex;

use xface_protocol::wire::{AgentStatus, PositionFix};

/// One agent's last fix as the core received it.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Entry {
    seq: u64,
    fix: PositionFix,
    received_ms: u64,
}

/// Per agent, the fix of its newest applied report (agents without a device have none).
#[derive(Debug, Default)]
pub struct Positions {
    entries: Mutex<BTreeMap<u32, Entry>>,
}

impl Positions {
    /// Records the fix of agent `id`'s applied report `seq` (`None`: the report carried none,
    /// so its position is the agent's own and the entry goes).
    pub fn note(&self, id: u32, seq: u64, fix: Option<PositionFix>, now_ms: u64) {
        let mut entries = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        if entries.get(&id).is_some_and(|e| e.seq > seq) {
            // An older report answered after a newer one: the newer one's fix stands.
            return;
        }
        match fix {
            Some(fix) => {
                entries.insert(
                    id,
                    Entry {
                        seq,
                        fix,
                        received_ms: now_ms,
                    },
                );
            }
            None => {
                entries.remove(&id);
            }
        }
    }

    /// Fills in the `position_*` fields of the agents in the table; the others keep `None`.
    pub fn annotate(&self, agents: &mut [AgentStatus], now_ms: u64) {
        let entries = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        for a in agents {
            let Some(e) = entries.get(&a.id) else {
                continue;
            };
            let since_s = now_ms.saturating_sub(e.received_ms) as f64 / 1000.0;
            a.position_stale = Some(!e.fix.valid);
            a.position_accuracy_m = e.fix.accuracy_m;
            a.position_age_s = Some(e.fix.age_s + since_s);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use xface_protocol::picture::grid::Cell;
    use xface_protocol::scenario::AgentKind;

    fn row(id: u32) -> AgentStatus {
        AgentStatus {
            id,
            kind: AgentKind::Responder,
            position: Cell::new(1, 1),
            battery: 1.0,
            active: true,
            last_seen_s: 0.0,
            comm_success_rate: 1.0,
            reports: 1,
            scans: 0,
            scans_applied: 0,
            last_seq: 1,
            step: 1,
            sector_size: 0,
            next_target: None,
            position_stale: None,
            position_accuracy_m: None,
            position_age_s: None,
        }
    }

    fn fix(valid: bool, age_s: f64) -> PositionFix {
        PositionFix {
            valid,
            accuracy_m: Some(4.0),
            age_s,
        }
    }

    #[test]
    fn a_fix_shows_with_its_age_growing_and_an_agent_without_one_shows_nothing() {
        let t = Positions::default();
        t.note(1, 3, Some(fix(true, 0.5)), 10_000);
        let mut rows = [row(1), row(2)];
        t.annotate(&mut rows, 12_000);
        assert_eq!(rows[0].position_stale, Some(false));
        assert_eq!(rows[0].position_accuracy_m, Some(4.0));
        assert_eq!(rows[0].position_age_s, Some(2.5));
        assert_eq!(
            (rows[1].position_stale, rows[1].position_age_s),
            (None, None)
        );
        // Lost fix: stale; a report without a fix (the agent runs simulated now): unknown.
        t.note(1, 4, Some(fix(false, 7.0)), 12_000);
        let mut rows = [row(1)];
        t.annotate(&mut rows, 12_000);
        assert_eq!(rows[0].position_stale, Some(true));
        t.note(1, 5, None, 13_000);
        let mut rows = [row(1)];
        t.annotate(&mut rows, 13_000);
        assert_eq!(rows[0].position_stale, None);
    }

    #[test]
    fn an_older_report_never_replaces_a_newer_fix() {
        let t = Positions::default();
        t.note(1, 9, Some(fix(false, 3.0)), 1_000);
        t.note(1, 8, Some(fix(true, 0.0)), 2_000);
        let mut rows = [row(1)];
        t.annotate(&mut rows, 2_000);
        assert_eq!(rows[0].position_stale, Some(true));
    }
}
