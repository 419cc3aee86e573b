//! What the other teams shared, folded: per (team, cell) the largest running totals seen,
//! per team the union of its confirmations, and per (team, agent) the latest seat. Pure state,
//! no IO.
//!
//! `max` per (team, cell) makes the fold idempotent and order-free: the same message arriving
//! through two paths, twice after a reconnect, or out of order leaves the same state, so no
//! path needs exactly-once delivery. Teams' counts are summed: they are different scans.

use std::collections::{BTreeMap, BTreeSet, HashMap};

use xface_protocol::picture::belief::CellCounts;

use super::messages::{SeatMsg, Shared};

/// Most other teams one core tracks; messages of further teams are refused (a bound on memory
/// whatever arrives).
pub const MAX_TEAMS: usize = 64;

/// Most agents one other team may seat here (a core holds at most 64; the rest is slack).
pub const MAX_SEATS_PER_TEAM: usize = 256;

#[derive(Debug, Default)]
struct Team {
    counts: HashMap<u32, CellCounts>,
    confirmed: BTreeSet<u32>,
    /// The latest seat per agent id. Positions have no order of their own, so "latest" is the
    /// order of the stream (one path: REGION into VIEW), which is also the order of a replay.
    seats: BTreeMap<u32, SeatMsg>,
    last_heard_ms: u64,
}

/// The other teams' state as this core knows it.
#[derive(Debug)]
pub struct Remote {
    own: String,
    teams: BTreeMap<String, Team>,
    /// Cells whose sum over teams may have changed since the last [`Remote::take_changes`].
    dirty: BTreeSet<u32>,
    dirty_confirmed: BTreeSet<u32>,
}

impl Remote {
    pub fn new(own: &str) -> Self {
        Self {
            own: own.to_owned(),
            teams: BTreeMap::new(),
            dirty: BTreeSet::new(),
            dirty_confirmed: BTreeSet::new(),
        }
    }

    /// Folds one message of `team` heard at `heard_ms`. Returns `false` when it was refused
    /// (this core's own echo, or one team too many); a repeat is accepted and changes nothing.
    pub fn fold(&mut self, team: &str, msg: &Shared, heard_ms: u64) -> bool {
        if team == self.own {
            return false;
        }
        if !self.teams.contains_key(team) && self.teams.len() >= MAX_TEAMS {
            return false;
        }
        let t = self.teams.entry(team.to_owned()).or_default();
        t.last_heard_ms = t.last_heard_ms.max(heard_ms);
        match *msg {
            Shared::Scan { cell, counts } => {
                let slot = t.counts.entry(cell).or_default();
                let merged = slot.max(counts);
                if merged != *slot {
                    *slot = merged;
                    self.dirty.insert(cell);
                }
            }
            Shared::Confirmed { cell } => {
                if t.confirmed.insert(cell) {
                    self.dirty_confirmed.insert(cell);
                }
            }
            Shared::Position { agent, seat } => match seat {
                Some(seat) => {
                    if t.seats.len() >= MAX_SEATS_PER_TEAM && !t.seats.contains_key(&agent) {
                        return false;
                    }
                    t.seats.insert(agent, seat);
                }
                None => {
                    t.seats.remove(&agent);
                }
            },
            Shared::Heartbeat => {}
        }
        true
    }

    /// The seats of the teams heard from at most `ttl_ms` before `now_ms`, by team id then
    /// agent id. A team silent for longer (a long cut, or gone) is planned around no more: its
    /// ground is then this team's to search again.
    pub fn seats(&self, now_ms: u64, ttl_ms: u64) -> Vec<SeatMsg> {
        self.teams
            .values()
            .filter(|t| now_ms.saturating_sub(t.last_heard_ms) <= ttl_ms)
            .flat_map(|t| t.seats.values().copied())
            .collect()
    }

    /// The other teams' scans of `cell`, summed over teams.
    pub fn total(&self, cell: u32) -> CellCounts {
        self.teams
            .values()
            .filter_map(|t| t.counts.get(&cell))
            .fold(CellCounts::default(), |a, &b| a.plus(b))
    }

    /// The cells whose totals changed since the last call (with their new totals) and the
    /// newly confirmed cells, both in cell order.
    pub fn take_changes(&mut self) -> (Vec<(u32, CellCounts)>, Vec<u32>) {
        let cells = std::mem::take(&mut self.dirty);
        let scans = cells.into_iter().map(|c| (c, self.total(c))).collect();
        let confirmed = std::mem::take(&mut self.dirty_confirmed)
            .into_iter()
            .collect();
        (scans, confirmed)
    }

    /// Marks every known cell changed, so the next [`Remote::take_changes`] re-sends all
    /// (after the mission was rebuilt underneath).
    pub fn mark_all(&mut self) {
        for t in self.teams.values() {
            self.dirty.extend(t.counts.keys());
            self.dirty_confirmed.extend(&t.confirmed);
        }
    }

    /// Per other team: id, last heard (Unix ms), cells scanned, cells confirmed, agents
    /// seated.
    pub fn rows(&self) -> impl Iterator<Item = (&str, u64, usize, usize, usize)> + '_ {
        self.teams.iter().map(|(id, t)| {
            (
                id.as_str(),
                t.last_heard_ms,
                t.counts.values().filter(|c| c.total() > 0).count(),
                t.confirmed.len(),
                t.seats.len(),
            )
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    fn scan(cell: u32, neg: u32) -> Shared {
        Shared::Scan {
            cell,
            counts: CellCounts {
                pos: [0; 3],
                neg: [neg, 0, 0],
            },
        }
    }

    #[test]
    fn repeats_and_reordering_fold_to_the_same_state() {
        let msgs = [
            ("t2", scan(5, 1)),
            ("t2", scan(5, 3)),
            ("t3", scan(5, 2)),
            ("t2", Shared::Confirmed { cell: 9 }),
            ("t3", Shared::Confirmed { cell: 9 }),
        ];
        let mut a = Remote::new("t1");
        for (t, m) in &msgs {
            assert!(a.fold(t, m, 10));
        }
        let mut b = Remote::new("t1");
        // Reversed and every message twice: an older total after a newer one is harmless.
        for (t, m) in msgs.iter().rev().chain(msgs.iter()) {
            b.fold(t, m, 10);
        }
        assert_eq!(
            a.total(5).neg[0],
            5,
            "max per team (3), summed over teams (+2)"
        );
        assert_eq!(a.take_changes(), b.take_changes());
        assert_eq!(a.take_changes(), (vec![], vec![]), "taken once");
        let rows: Vec<_> = a.rows().collect();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0], ("t2", 10, 1, 1, 0));
        a.mark_all();
        assert_eq!(a.take_changes().0, vec![(5, a.total(5))]);
    }

    #[test]
    fn seats_follow_the_latest_message_and_go_stale_with_their_team() {
        let at = |cell| SeatMsg::new(cell, false, 1.0, 0.85, None);
        let pos = |agent, cell: Option<u32>| Shared::Position {
            agent,
            seat: cell.map(at),
        };
        let mut r = Remote::new("t1");
        assert!(r.fold("t3", &pos(1, Some(10)), 1_000));
        assert!(r.fold("t2", &pos(2, Some(20)), 1_000));
        assert!(r.fold("t2", &pos(1, Some(5)), 1_000));
        assert!(r.fold("t2", &pos(1, Some(6)), 2_000));
        let cells = |v: Vec<SeatMsg>| v.into_iter().map(|s| s.cell).collect::<Vec<_>>();
        assert_eq!(
            cells(r.seats(2_000, 10_000)),
            vec![6, 20, 10],
            "by team, then agent"
        );
        assert!(r.fold("t2", &pos(2, None), 3_000));
        assert_eq!(cells(r.seats(3_000, 10_000)), vec![6, 10]);
        // t3 last heard at 1 000, t2 at 3 000.
        assert_eq!(cells(r.seats(12_000, 10_000)), vec![6]);
        assert!(r.fold("t3", &Shared::Heartbeat, 12_000));
        assert_eq!(cells(r.seats(12_000, 10_000)), vec![6, 10], "heard again");
        assert!(!r.fold("t1", &pos(9, Some(1)), 12_000), "own echo");
        for a in 0..MAX_SEATS_PER_TEAM as u32 {
            assert!(r.fold("t4", &pos(100 + a, Some(1)), 12_000));
        }
        assert!(
            !r.fold("t4", &pos(99, Some(1)), 12_000),
            "one seat too many"
        );
        assert!(
            r.fold("t4", &pos(100, Some(2)), 12_000),
            "a known agent moves"
        );
    }

    #[test]
    fn own_echo_and_too_many_teams_are_refused() {
        let mut r = Remote::new("t1");
        assert!(!r.fold("t1", &scan(1, 1), 0));
        for k in 0..MAX_TEAMS {
            assert!(r.fold(&format!("x{k}"), &Shared::Heartbeat, 0));
        }
        assert!(!r.fold("late", &scan(1, 1), 0));
        assert!(r.fold("x0", &scan(1, 1), 0), "a known team still folds");
        assert_eq!(r.total(1).neg[0], 1);
    }
}
