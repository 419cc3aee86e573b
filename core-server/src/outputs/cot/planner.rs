//! What is worth sending per captured view: changed agents, new survivors and sectors, their
//! periodic refreshes, and the deletion of sectors that no longer exist.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::Arc;
use std::time::Duration;

use xface_protocol::picture::grid::Cell;
use xface_protocol::scenario::AgentKind;
use xface_protocol::wire::{AgentStatus, FindState};

use super::event::*;
use super::target::*;
use crate::outputs::geo::GeoFrame;
use crate::outputs::view::MissionView;

/// A live agent is sent at least this often even when nothing changed.
pub const AGENT_REFRESH_MS: u64 = 10_000;
/// Every confirmed survivor is sent again this often, so late joiners see them all.
pub const SURVIVOR_REFRESH_MS: u64 = 60_000;
/// Every sector is sent again this often.
pub const SECTOR_REFRESH_MS: u64 = 60_000;

/// What makes an agent's event worth sending again before its refresh.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct AgentPrint {
    pub(super) kind: AgentKind,
    pub(super) position: Cell,
    pub(super) battery_pct: u8,
    pub(super) active: bool,
    pub(super) target: Option<Cell>,
    pub(super) sector_size: usize,
}

impl AgentPrint {
    pub(super) fn of(a: &AgentStatus) -> Self {
        Self {
            kind: a.kind,
            position: a.position,
            battery_pct: (a.battery.clamp(0.0, 1.0) * 100.0).round() as u8,
            active: a.active,
            target: a.next_target,
            sector_size: a.sector_size,
        }
    }
}

/// A sector as last sent: its cells (to reuse the outline while they stay the same), its
/// rings, the figures as shown, and when.
pub(super) struct SectorSent {
    pub(super) cells: Vec<Cell>,
    pub(super) rings: Vec<Vec<(f64, f64)>>,
    pub(super) figures: (i64, i64, i64),
    pub(super) sent_ms: u64,
}

/// Decides what each captured view adds to the stream (module docs).
pub struct Planner {
    pub(super) frame: GeoFrame,
    pub(super) scenario: Arc<str>,
    pub(super) agent_stale_ms: u64,
    pub(super) agents: HashMap<u32, (AgentPrint, u64)>,
    pub(super) survivors: BTreeSet<Cell>,
    pub(super) survivors_all_ms: Option<u64>,
    /// Pending finds on TAK maps, with the posterior (per mille) last sent.
    pub(super) pending: BTreeMap<Cell, i64>,
    /// Finds a person settled, with the state last sent.
    pub(super) judged: BTreeMap<Cell, FindState>,
    pub(super) sectors: BTreeMap<u32, SectorSent>,
}

impl Planner {
    pub fn new(frame: GeoFrame, scenario: Arc<str>, period: Duration) -> Self {
        let three = u64::try_from(period.as_millis().saturating_mul(3)).unwrap_or(u64::MAX);
        Self {
            frame,
            scenario,
            agent_stale_ms: three.max(AGENT_MIN_STALE_MS),
            agents: HashMap::new(),
            survivors: BTreeSet::new(),
            survivors_all_ms: None,
            pending: BTreeMap::new(),
            judged: BTreeMap::new(),
            sectors: BTreeMap::new(),
        }
    }

    /// The events one view adds; `resync` (a new connection) sends everything.
    pub fn plan(&mut self, view: &MissionView, resync: bool) -> Vec<String> {
        let now = view.captured_ms;
        let mut out = Vec::new();
        let scenario = Arc::clone(&self.scenario);
        let ctx = EventContext {
            frame: &self.frame,
            scenario: &scenario,
            now_ms: now,
        };
        // A builder only fails on a writer error, which memory never gives; skip, not stop.
        let mut push = |r: Result<String, CotError>| match r {
            Ok(e) => out.push(e),
            Err(e) => tracing::debug!(error = %e, "CoT event not built"),
        };
        let no_track = Vec::new();
        for a in &view.status.agents {
            let print = AgentPrint::of(a);
            let due = match self.agents.get(&a.id) {
                None => true,
                Some((p, sent)) => {
                    *p != print
                        // A lost agent is left to go stale on TAK maps: that is what stale
                        // means there.
                        || (a.active && now.saturating_sub(*sent) >= AGENT_REFRESH_MS)
                }
            };
            if due || resync {
                let track = view.tracks.get(&a.id).unwrap_or(&no_track);
                push(agent_event(&ctx, a, track, self.agent_stale_ms));
                self.agents.insert(a.id, (print, now));
            }
        }
        let all_survivors = resync
            || self
                .survivors_all_ms
                .is_none_or(|t| now.saturating_sub(t) >= SURVIVOR_REFRESH_MS);
        if all_survivors {
            self.survivors_all_ms = Some(now);
        }
        // A person's verdict replaces the sensors' marker (same uid): verified turns green,
        // rejected grey; sent when new, on the survivors' refresh and on resync.
        let mut judged_now = BTreeSet::new();
        for f in &view.status.finds {
            if !matches!(f.state, FindState::Verified | FindState::Rejected) {
                continue;
            }
            judged_now.insert(f.cell);
            if all_survivors || self.judged.get(&f.cell) != Some(&f.state) {
                if let Some(e) = verdict_event(&ctx, f) {
                    push(e);
                }
                self.judged.insert(f.cell, f.state);
                self.pending.remove(&f.cell);
                self.survivors.insert(f.cell);
            }
        }
        for (i, c) in view.coverage.confirmations.iter().enumerate() {
            if judged_now.contains(&c.cell) {
                continue;
            }
            if all_survivors || !self.survivors.contains(&c.cell) {
                push(survivor_event(&ctx, i + 1, c, view.wall_ms(c.time_s)));
                self.survivors.insert(c.cell);
                // The find's marker (same uid) turns from pending to confirmed.
                self.pending.remove(&c.cell);
            }
        }
        // Pending finds: sent when new or when their posterior moved by 5 points, deleted
        // once dismissed (a confirmation replaces the marker itself).
        let mut still_pending = BTreeSet::new();
        for f in &view.status.finds {
            if f.state != FindState::Pending || self.survivors.contains(&f.cell) {
                continue;
            }
            still_pending.insert(f.cell);
            let permille = (f.posterior * 1000.0).round() as i64;
            let due = resync
                || self
                    .pending
                    .get(&f.cell)
                    .is_none_or(|&sent| (sent - permille).abs() >= PENDING_RESEND_PERMILLE);
            if due {
                push(pending_event(&ctx, f));
                self.pending.insert(f.cell, permille);
            }
        }
        let dismissed: Vec<Cell> = self
            .pending
            .keys()
            .filter(|c| !still_pending.contains(c))
            .copied()
            .collect();
        for c in dismissed {
            // Never a survivor's: a confirmation took its cell out of `pending` above.
            self.pending.remove(&c);
            push(delete_event(&ctx, &survivor_uid(&scenario, c)));
        }
        let sectors = view.sectors();
        let owners: BTreeSet<u32> = sectors.iter().map(|s| s.agent).collect();
        for s in &sectors {
            let figures = (
                (s.poa * 1000.0).round() as i64,
                (s.pod * 1000.0).round() as i64,
                (s.pos * 1000.0).round() as i64,
            );
            let old = self.sectors.get(&s.agent);
            let same_cells = old.is_some_and(|o| o.cells == s.cells);
            let due = resync
                || !same_cells
                || old.is_some_and(|o| {
                    o.figures != figures || now.saturating_sub(o.sent_ms) >= SECTOR_REFRESH_MS
                });
            if !due {
                continue;
            }
            let rings: Vec<Vec<(f64, f64)>> = match old {
                Some(o) if same_cells => o.rings.clone(),
                _ => crate::outputs::outline::outline(&s.cells)
                    .into_iter()
                    .map(|p| p.outer)
                    .filter(|r| r.len() >= 3)
                    .collect(),
            };
            for (k, ring) in rings.iter().enumerate() {
                push(sector_event(&ctx, s, k, ring));
            }
            let before = old.map_or(0, |o| o.rings.len());
            for k in rings.len()..before {
                push(delete_event(&ctx, &sector_uid(&scenario, s.agent, k)));
            }
            self.sectors.insert(
                s.agent,
                SectorSent {
                    cells: s.cells.clone(),
                    rings,
                    figures,
                    sent_ms: now,
                },
            );
        }
        let gone: Vec<u32> = self
            .sectors
            .keys()
            .copied()
            .filter(|a| !owners.contains(a))
            .collect();
        for agent in gone {
            if let Some(old) = self.sectors.remove(&agent) {
                for k in 0..old.rings.len() {
                    push(delete_event(&ctx, &sector_uid(&scenario, agent, k)));
                }
            }
        }
        out
    }
}
