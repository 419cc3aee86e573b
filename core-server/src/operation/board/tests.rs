//! Tests of the board: joins, reports and their replays, confirmations, sectors and targets.

#![allow(clippy::unwrap_used)]

use crate::operation::exchange::Scan;
use xface_protocol::scenario::ScenarioFile;

use super::*;

const SCENARIO: &str = r#"
name = "unit"
width = 10
height = 10
hours = 6.0
survivors = 5
detection_prob = 0.8
scan_requirement = 2
confirm_posterior = 0.9
scan_range = 1
obstacle_ratio = 0.0
base = [0, 0]
[agents]
responder = 2
"#;

fn mission(config: MissionConfig) -> Mission {
    let scenario = ScenarioFile::parse(SCENARIO, "unit.toml")
        .unwrap()
        .resolve_seeded(1);
    let map = Map::generate(&scenario, 1).unwrap();
    Mission::new(scenario, map, &PriorModel::default(), config)
}

fn join(m: &mut Mission, id: u32, at_ms: u64) {
    let req = Joining {
        kind: AgentKind::Responder,
        position: Cell::new(0, 0),
        battery: 1.0,
    };
    m.apply_join(id, &req, at_ms);
}

fn report(m: &mut Mission, id: u32, seq: u64, pos: Cell, scans: &[(Cell, bool)]) -> ReportAnswer {
    let req = AgentReport {
        seq,
        step: seq,
        position: pos,
        battery: 1.0,
        scans: scans
            .iter()
            .map(|&(cell, detected)| Scan { cell, detected })
            .collect(),
    };
    let outcome = m.apply_report(id, &req, seq).unwrap();
    m.answer(id, &outcome, Held::default(), None)
}

fn footprint(m: &Mission, c: Cell) -> Vec<(Cell, bool)> {
    xface_protocol::picture::grid::Footprint::new(m.scenario.scan_range)
        .cells(m.map.dims, c)
        .map(|f| (f, false))
        .collect()
}

#[test]
fn remote_ground_reaches_answers_targets_and_confirmations_once() {
    let mut m = mission(MissionConfig::default());
    join(&mut m, 1, 0);
    let r = report(&mut m, 1, 1, Cell::new(0, 0), &[(Cell::new(0, 0), false)]);
    let target = r.tasking.next_target.unwrap();
    // Another team searched everything around the agent's target thoroughly.
    let searched = CellCounts {
        pos: [0; 3],
        neg: [6, 0, 0],
    };
    let around: Vec<(Cell, CellCounts)> = footprint(&m, target)
        .into_iter()
        .map(|(c, _)| (c, searched))
        .collect();
    let v = m.version();
    let confirmed = [Cell::new(9, 9)];
    let n = m.apply_remote(&around, &confirmed);
    assert_eq!(n, around.len() + 1);
    assert_eq!(m.version(), v + 1, "one version for the batch");
    assert_eq!(m.apply_remote(&around, &confirmed), 0, "idempotent");
    assert_eq!(m.version(), v + 1);
    // Agents are sent the remote cells; a confirmed cell shows once, in the picture only.
    let (changes, _) = m.changes_since(v);
    assert_eq!(changes.len(), n);
    assert_eq!(m.picture().confirmed_count(), 1);
    assert!(
        m.confirmations().is_empty(),
        "the own list stays the team's own"
    );
    let i = m.map.dims.index(target);
    assert_eq!(m.picture().scans[i], 6);
    // The next target avoids the ground searched by the other team.
    let r = report(&mut m, 1, 2, Cell::new(0, 0), &[(Cell::new(0, 1), false)]);
    let next = r.tasking.next_target.unwrap();
    assert!(
        !around.iter().any(|&(c, _)| c == next),
        "{next:?} lies on ground another team searched around {target:?}"
    );
}

#[test]
fn another_teams_target_is_claimed_like_a_teammates() {
    // The agent's second target, with another team's agent heading for `claimed` first.
    let second_target = |claimed: Option<Cell>| {
        let mut m = mission(MissionConfig::default());
        join(&mut m, 1, 0);
        report(&mut m, 1, 1, Cell::new(0, 0), &[(Cell::new(0, 0), false)]);
        if let Some(cell) = claimed {
            let remote = Seat {
                id: 9,
                position: cell,
                flying: false,
                perf: 1.0,
                pd: 0.8,
            };
            m.set_remote_seats(&[(remote, Some(cell))]);
        }
        // A completed scan: the agent is due a new target.
        let r = report(&mut m, 1, 2, Cell::new(0, 0), &[(Cell::new(0, 1), false)]);
        r.tasking.next_target.unwrap()
    };
    let alone = second_target(None);
    let claimed = second_target(Some(alone));
    assert_ne!(claimed, alone, "another team's agent holds {alone:?}");
}

#[test]
fn other_teams_agents_keep_their_share_of_the_ground() {
    let mut m = mission(MissionConfig::default());
    join(&mut m, 1, 0);
    let dims = m.map.dims;
    let far = Cell::new(dims.width - 1, dims.height - 1);
    let own = |m: &Mission| m.sectors().iter().filter(|&&o| o == 1).count();
    let alone = own(&m);
    assert_eq!(alone, m.sectors.get(&1).map_or(0, |s| s.cells.len()));
    let remote = Seat {
        id: 77,
        position: far,
        flying: false,
        perf: 1.0,
        pd: 0.85,
    };
    m.set_remote_seats(&[(remote, None)]);
    assert!(m.sweep(1).is_empty());
    assert_eq!(own(&m), alone, "a new seat waits for the sector period");
    assert!(m.sweep(m.config.sector_period_ms).is_empty());
    let shared = own(&m);
    assert!(
        shared * 10 < alone * 7,
        "with a second team's agent the own sector shrinks: {shared} of {alone} cells"
    );
    // The ground near the other team's agent is not this team's, and the views show the
    // team's own sectors only.
    assert_eq!(m.sectors()[dims.index(far)], -1);
    assert!(m.sectors().iter().all(|&o| o == 1 || o == -1));
    assert_eq!(m.sectors[&1].cells.len(), shared);
    // A team that is planned around no more gives the ground back.
    m.set_remote_seats(&[]);
    assert!(m.sweep(2 * m.config.sector_period_ms).is_empty());
    assert_eq!(own(&m), alone);
}

#[test]
fn a_sector_the_agent_holds_is_left_out_until_it_changes() {
    let mut m = mission(MissionConfig::default());
    join(&mut m, 1, 0);
    let full = m.tasking(1, None);
    let full_cells = full.sector.clone().unwrap();
    assert!(!full_cells.is_empty());
    assert_eq!(full.fingerprint, sector_fingerprint(&full_cells));
    let print = Some(full.fingerprint);
    let same = m.tasking(1, print);
    assert!(same.sector.is_none());
    assert_eq!(same.fingerprint, full.fingerprint);
    // A second agent splits the map: agent 1's sector changes and is sent again.
    join(&mut m, 2, 1);
    let split = m.tasking(1, print);
    let split_cells = split.sector.unwrap();
    assert!(!split_cells.is_empty() && split_cells.len() < full_cells.len());
    // A wrong fingerprint never withholds the cells.
    assert!(m.tasking(2, print).sector.is_some());
}

#[test]
fn answers_name_where_the_active_teammates_stand() {
    let mut m = mission(MissionConfig::default());
    for id in 1..=3 {
        join(&mut m, id, 0);
    }
    report(&mut m, 2, 1, Cell::new(4, 5), &[]);
    report(&mut m, 3, 1, Cell::new(7, 1), &[]);
    let mut mates = report(&mut m, 1, 1, Cell::new(0, 1), &[]).teammates;
    mates.sort_by_key(|c| (c.x, c.y));
    assert_eq!(mates, vec![Cell::new(4, 5), Cell::new(7, 1)]);
    // A lost agent is no teammate any more.
    let timeout = m.config.agent_timeout_ms;
    report(&mut m, 1, 2, Cell::new(0, 1), &[]);
    report(&mut m, 2, 2, Cell::new(4, 6), &[]);
    assert_eq!(m.sweep(timeout + 2), vec![3]);
    let after = report(&mut m, 1, 3, Cell::new(0, 1), &[]);
    assert_eq!(after.teammates, vec![Cell::new(4, 6)]);
}

#[test]
fn a_target_is_kept_until_a_completed_scan() {
    let mut m = mission(MissionConfig::default());
    join(&mut m, 1, 0);
    let t0 = m.tasking(1, None).next_target.unwrap();
    // Moving (no scans) keeps the target, even from a place where another would be better.
    let r = report(&mut m, 1, 1, Cell::new(9, 9), &[]);
    assert_eq!(r.tasking.next_target, Some(t0));
    let r = report(&mut m, 1, 2, Cell::new(5, 0), &[]);
    assert_eq!(r.tasking.next_target, Some(t0));
    // A replay of a scan report changes nothing either.
    let scans = footprint(&m, t0);
    let r = report(&mut m, 1, 3, t0, &scans);
    let t1 = r.tasking.next_target.unwrap();
    assert_ne!(
        t1, t0,
        "a completed scan there makes the target choose anew"
    );
    let r = report(&mut m, 1, 3, t0, &scans);
    assert!(r.duplicate);
    assert_eq!(r.tasking.next_target, Some(t1));
    assert_eq!(m.target_of(1), Some(t1));
}

/// `/status` finds: a positive makes a pending find with its posterior, the rule's
/// confirmation turns it confirmed, and negatives dismiss a lone positive.
#[test]
fn finds_are_pending_then_confirmed_or_dismissed() {
    let mut m = mission(MissionConfig::default());
    join(&mut m, 1, 0);
    let (a, b) = (Cell::new(3, 3), Cell::new(5, 4));
    for c in [a, b] {
        assert!(m.map.is_free(c));
    }
    report(&mut m, 1, 1, a, &[(a, true), (b, true)]);
    let finds = m.finds();
    assert_eq!(finds.len(), 2, "{finds:?}");
    assert!(
        finds
            .iter()
            .all(|f| f.status == FindStatus::Pending && f.posterior > 0.5)
    );
    assert_eq!((finds[0].positives, finds[0].scans), (1, 1));
    report(
        &mut m,
        1,
        2,
        a,
        &[(a, true), (b, false), (b, false), (b, false)],
    );
    let finds = m.finds();
    assert_eq!(finds.len(), 1, "b dismissed: {finds:?}");
    assert_eq!((finds[0].cell, finds[0].status), (a, FindStatus::Confirmed));
    assert!(finds[0].posterior >= 0.9);
    assert_eq!(m.confirmations()[0].posterior, finds[0].posterior);
    assert!(finds[0].first_s > 0.0);
}

#[test]
fn a_confirmed_target_is_replaced_and_teammates_are_deconflicted() {
    let mut m = mission(MissionConfig::default());
    join(&mut m, 1, 0);
    join(&mut m, 2, 0);
    let t1 = m.tasking(1, None).next_target.unwrap();
    let t2 = m.tasking(2, None).next_target.unwrap();
    assert!(
        t1.manhattan(t2) > 2,
        "claimed footprints overlap: {t1} {t2}"
    );
    // Agent 2 confirms agent 1's target (two positives).
    report(&mut m, 2, 1, t1, &[(t1, true)]);
    report(&mut m, 2, 2, t1, &[(t1, true)]);
    assert!(m.picture().confirmed[m.map.dims.index(t1)]);
    let r = report(&mut m, 1, 1, Cell::new(0, 0), &[]);
    assert_ne!(r.tasking.next_target, Some(t1));
    assert!(r.tasking.next_target.is_some());
}

#[test]
fn sectors_follow_joins_and_losses() {
    let mut m = mission(MissionConfig::default());
    join(&mut m, 1, 0);
    let v1 = m.tasking(1, None).sector_version;
    assert_eq!(m.tasking(1, None).sector.unwrap().len(), 100);
    join(&mut m, 2, 0);
    let a1 = m.tasking(1, None);
    let a2 = m.tasking(2, None);
    assert!(a1.sector_version > v1);
    let (n1, n2) = (a1.sector.unwrap().len(), a2.sector.unwrap().len());
    assert_eq!(n1 + n2, 100);
    assert!(n1.abs_diff(n2) < 30);
    assert!(m.target_of(2).is_some());
    // Agent 1 keeps reporting, agent 2 falls silent: lost, sector and claim handed over.
    report(&mut m, 1, 1, Cell::new(0, 0), &[]);
    let timeout = m.config.agent_timeout_ms;
    m.state.agents.get_mut(&1).unwrap().last_seen_ms = timeout + 1;
    assert_eq!(m.sweep(timeout + 1), vec![2]);
    assert!(m.sectors().iter().all(|&o| o != 2));
    assert_eq!(m.target_of(2), None);
    assert_eq!(m.tasking(1, None).sector.unwrap().len(), 100);
    // It comes back: a report from a lost agent reallocates.
    let before = m.tasking(1, None).sector_version;
    let r = report(&mut m, 2, 1, Cell::new(0, 0), &[]);
    assert!(r.tasking.sector_version > before);
    assert!(!r.tasking.sector.unwrap().is_empty());
    assert!(r.tasking.next_target.is_some());
}

#[test]
fn changes_are_bounded_and_paged() {
    let mut m = mission(MissionConfig {
        max_changes: 3,
        ..MissionConfig::default()
    });
    join(&mut m, 1, 0);
    join(&mut m, 2, 0);
    // Agent 2 makes 5 reports of 2 cells each; cell (0, 0) is scanned again in the last.
    for seq in 1..=5u64 {
        let x = seq as u16;
        let second = if seq == 5 {
            Cell::new(0, 0)
        } else {
            Cell::new(x, 1)
        };
        let cells = [(Cell::new(x, 0), false), (second, false)];
        report(&mut m, 2, seq, Cell::new(x, 0), &cells);
    }
    assert_eq!(m.changes_since(0).1, 2, "cut after two whole versions");
    m.config.max_changes = 1000;
    let (all, through) = m.changes_since(0);
    m.config.max_changes = 3;
    assert_eq!(through, 5);
    assert_eq!(all.len(), 10, "every changed cell once");
    assert_eq!(all.last().unwrap().cell, Cell::new(0, 0));
    // Agent 1 pages through them by default: 4 cells (whole versions), 4, then the rest.
    let mut seen = Vec::new();
    let mut pages = 0;
    for seq in 1..=4u64 {
        let r = report(&mut m, 1, seq, Cell::new(0, 0), &[]);
        pages += 1;
        assert!(r.changes.len() <= 4);
        seen.extend(r.changes.iter().map(|c| c.cell));
        let truncated = r.changes_through < r.map_version;
        if !truncated {
            break;
        }
    }
    assert_eq!(pages, 3);
    seen.sort_unstable();
    let mut want: Vec<Cell> = all.iter().map(|c| c.cell).collect();
    want.sort_unstable();
    assert_eq!(seen, want);
    let r = report(&mut m, 1, 5, Cell::new(0, 0), &[]);
    assert!(r.changes.is_empty() && r.changes_through == r.map_version);
}

/// Agent 1's picture as it applies the changes of its answers.
fn track(mirror: &mut [f64], m: &Mission, r: &ReportAnswer) {
    for c in &r.changes {
        mirror[m.map.dims.index(c.cell)] = c.heat;
    }
}

/// Two rows a report, scanned negatively (the cell `hot` left out).
fn sweep_rows(seq: u64, hot: Cell) -> Vec<(Cell, bool)> {
    let rows = [(2 * seq % 10) as u16, (2 * seq % 10 + 1) as u16];
    rows.iter()
        .flat_map(|&y| (0..10).map(move |x| (Cell::new(x, y), false)))
        .filter(|&(c, _)| c != hot)
        .collect()
}

#[test]
fn refits_send_every_cell_whose_heat_moved() {
    let mut m = mission(MissionConfig {
        max_changes: 100_000,
        ..MissionConfig::default()
    });
    join(&mut m, 1, 0);
    let mut mirror = m.picture().heat.clone();
    let hot = Cell::new(5, 5);
    let ih = m.map.dims.index(hot);
    let r = report(&mut m, 1, 1, hot, &[(hot, true)]);
    track(&mut mirror, &m, &r);
    let pending = m.picture().heat[ih];
    assert!(pending > 0.5 && pending < 0.99, "{pending}");
    let mut refits_seen = 0;
    for seq in 2..=13u64 {
        let before = m.belief().refits();
        let r = report(&mut m, 1, seq, Cell::new(0, 0), &sweep_rows(seq, hot));
        track(&mut mirror, &m, &r);
        assert_eq!(r.belief, SensorReading::of(m.belief()));
        if m.belief().refits() > before {
            refits_seen += 1;
            // The refit lowered the false-alarm estimate: the pending cell, not scanned
            // in this report, is sent with its new posterior once it moved enough.
            if let Some(sent) = r.changes.iter().find(|c| c.cell == hot) {
                assert_eq!(sent.heat, m.picture().heat[ih]);
            }
        }
        // Whatever the refits did, the agent holds every cell within the tolerance.
        for (i, (&core, &agent)) in m.picture().heat.iter().zip(&mirror).enumerate() {
            assert!(!moved(core, agent), "cell {i}: core {core} agent {agent}");
        }
    }
    assert!(refits_seen >= 2, "{refits_seen}");
    let est = m.belief().estimate();
    assert!(est.fa < BeliefConfig::default().fa_floor, "{est:?}");
    assert!(m.picture().heat[ih] > pending);
    // Seats use the calibrated detection probability.
    let seat = m.seat(&m.state.agents[&1]);
    assert_eq!(seat.pd, m.belief().pd(AgentKind::Responder));
    assert_ne!(seat.pd, m.scenario.detection_prob_of(AgentKind::Responder));
}

#[test]
fn a_restored_snapshot_continues_the_same_belief() {
    let mut m = mission(MissionConfig::default());
    join(&mut m, 1, 0);
    let hot = Cell::new(5, 5);
    report(&mut m, 1, 1, hot, &[(hot, true)]);
    for seq in 2..=5u64 {
        report(&mut m, 1, seq, Cell::new(0, 0), &sweep_rows(seq, hot));
    }
    assert!(m.belief().refits() > 0);
    let mut back = mission(MissionConfig::default());
    assert!(back.restore(m.snapshot()));
    assert_eq!(back.belief(), m.belief());
    for seq in 6..=12u64 {
        let a = report(&mut m, 1, seq, Cell::new(0, 0), &sweep_rows(seq, hot));
        let b = report(&mut back, 1, seq, Cell::new(0, 0), &sweep_rows(seq, hot));
        assert_eq!(a.changes, b.changes);
        assert_eq!(a.belief, b.belief);
    }
    assert_eq!(back.picture().heat, m.picture().heat);
    assert_eq!(back.belief(), m.belief());
    // A snapshot that does not fit the map is refused.
    let mut snap = m.snapshot();
    snap.sent_heat.pop();
    assert!(!back.restore(snap));
}

#[test]
fn the_change_log_survives_a_snapshot_and_compaction() {
    let mut m = mission(MissionConfig::default());
    join(&mut m, 1, 0);
    for seq in 1..=1300u64 {
        let c = Cell::new((seq % 3) as u16, 0);
        report(&mut m, 1, seq, c, &[(c, false)]);
    }
    assert!(m.change_log.len() <= 2 * 100 + 1024);
    let (before, v) = m.changes_since(0);
    assert_eq!(before.len(), 3);
    let mut back = mission(MissionConfig::default());
    assert!(back.restore(m.snapshot()));
    assert_eq!(back.changes_since(0), (before, v));
    assert_eq!(back.changes_since(1299).0.len(), 1);
}

fn order(cell: Cell, verdict: Verdict, by: Actor) -> VerdictOrder {
    VerdictOrder {
        cell,
        verdict,
        by,
        note: "seen".into(),
    }
}

/// The commander's word: a rejection empties the cell and undoes its confirmation, a
/// verification is final, the same verdict twice is no change, and only finds are judged.
#[test]
fn verdicts_settle_finds_and_the_log_says_who_and_when() {
    let mut m = mission(MissionConfig::default());
    join(&mut m, 1, 0);
    let (a, b) = (Cell::new(3, 3), Cell::new(6, 6));
    report(&mut m, 1, 1, a, &[(a, true), (a, true), (b, true)]);
    assert!(m.picture().confirmed[m.map.dims.index(a)]);
    let confirmed = m.picture().confirmed_count();
    let v = m.version();
    // Nobody detected (1, 8): the commander judges finds only.
    let nothing = order(Cell::new(1, 8), Verdict::Verified, Actor::Commander);
    assert_eq!(
        m.apply_verdict(&nothing, 10),
        Err(WordError::NotAFind(Cell::new(1, 8)))
    );
    let reject = order(a, Verdict::Rejected, Actor::Commander);
    let answer = m.apply_verdict(&reject, 20).unwrap();
    assert_eq!(
        (answer.status, answer.unchanged),
        (FindStatus::Rejected, false)
    );
    assert!(answer.map_version > v);
    let i = m.map.dims.index(a);
    assert!(!m.picture().confirmed[i] && m.picture().heat[i] == 0.0);
    assert_eq!(m.picture().confirmed_count(), confirmed - 1);
    assert!(m.confirmations().iter().all(|c| c.cell != a));
    // The cell goes to agents like any change.
    let (changes, _) = m.changes_since(v);
    assert!(
        changes
            .iter()
            .any(|c| c.cell == a && !c.confirmed && c.heat == 0.0)
    );
    // Retried: unchanged, same version.
    let again = m.apply_verdict(&reject, 21).unwrap();
    assert!(again.unchanged && again.map_version == answer.map_version);
    // Rejected, then a person finds someone after all: verified, and final.
    let verify = order(a, Verdict::Verified, Actor::Commander);
    assert_eq!(
        m.apply_verdict(&verify, 30).unwrap().status,
        FindStatus::Verified
    );
    assert_eq!(
        m.apply_verdict(&reject, 40),
        Err(WordError::VerifiedIsFinal(a))
    );
    assert!(m.picture().confirmed[i]);
    let find = m.finds().into_iter().find(|f| f.cell == a).unwrap();
    assert_eq!(find.status, FindStatus::Verified);
    assert_eq!(
        find.verdict.as_ref().map(|v| (v.by, v.at_ms)),
        Some((Actor::Commander, 30))
    );
    // A rejected pending find stays listed, as rejected.
    m.apply_verdict(&order(b, Verdict::Rejected, Actor::Commander), 50)
        .unwrap();
    let find_b = m.finds().into_iter().find(|f| f.cell == b).unwrap();
    assert_eq!(
        (find_b.status, find_b.posterior),
        (FindStatus::Rejected, 0.0)
    );
    // A responder on the spot may report someone where nobody detected anyone.
    let found = order(Cell::new(1, 8), Verdict::Verified, Actor::Agent(1));
    assert_eq!(
        m.apply_verdict(&found, 60).unwrap().status,
        FindStatus::Verified
    );
    // Off the grid: refused.
    let off = order(Cell::new(40, 40), Verdict::Verified, Actor::Commander);
    assert!(matches!(
        m.apply_verdict(&off, 70),
        Err(WordError::NotFree(_))
    ));
    // The log: detections and the confirmation by agent 1, then each verdict by its author.
    let (log, thinned) = m.log();
    assert_eq!(thinned, 0);
    let judged: Vec<(Actor, u64)> = log
        .iter()
        .filter(|e| matches!(e.activity, Activity::Judged { .. }))
        .map(|e| (e.by, e.at_ms))
        .collect();
    assert_eq!(
        judged,
        [
            (Actor::Commander, 20),
            (Actor::Commander, 30),
            (Actor::Commander, 50),
            (Actor::Agent(1), 60)
        ]
    );
    assert!(log.iter().any(|e| e.by == Actor::Agent(1)
        && matches!(e.activity, Activity::Confirmed { cell, .. } if cell == a)));
}

/// A blocked cell leaves planning: nobody is sent there again, and the restored mission
/// keeps it out.
#[test]
fn a_blocked_cell_is_no_target_and_stays_blocked_after_a_restore() {
    let mut m = mission(MissionConfig::default());
    join(&mut m, 1, 0);
    let r = report(&mut m, 1, 1, Cell::new(0, 0), &[(Cell::new(0, 0), false)]);
    let target = r.tasking.next_target.unwrap();
    assert!(m.apply_blocked(target, 1, "gas leak".into(), 5).unwrap());
    assert!(!m.apply_blocked(target, 1, String::new(), 6).unwrap());
    assert!(m.blocked().contains(&(m.map.dims.index(target) as u32)));
    // The next answer sends it elsewhere, even without a completed scan.
    let r = report(&mut m, 1, 2, Cell::new(0, 0), &[]);
    assert_ne!(r.tasking.next_target, Some(target));
    let mut restored = mission(MissionConfig::default());
    assert!(restored.restore(m.snapshot()));
    join(&mut restored, 1, 10);
    let scans = footprint(&restored, Cell::new(0, 0));
    for seq in 3..40 {
        let r = report(&mut restored, 1, seq, Cell::new(0, 0), &scans);
        assert_ne!(r.tasking.next_target, Some(target));
    }
    assert!(m.log().0.iter().any(|e| matches!(&e.activity,
        Activity::Blocked { cell, note } if *cell == target && note == "gas leak")));
}

/// Assignments reach the log through the writer's hand-off, once per new target.
#[test]
fn new_targets_are_handed_to_the_writer_once() {
    let mut m = mission(MissionConfig::default());
    join(&mut m, 1, 0);
    let first = m.join_answer(1, None).tasking.next_target;
    let given = m.take_assigned();
    assert_eq!(given, vec![(1, first)]);
    assert!(m.take_assigned().is_empty());
    // A report without a scan keeps the target: nothing new to log.
    report(&mut m, 1, 1, Cell::new(0, 0), &[]);
    assert!(m.take_assigned().is_empty());
    m.log_assignment(1, first, 7);
    assert!(matches!(
        m.log().0.last().unwrap().activity,
        Activity::Assigned { agent: 1, .. }
    ));
}
