//! Live views: `GET /v1/events`, server-sent events of the mission picture.
//!
//! A viewer gets a `snapshot` (everything `/status` and `/coverage` hold, plus tracks,
//! pending detections, blocked cells, sector figures and the grid's MGRS references), then
//! deltas: `cells`, `agents`, `confirmed` (with `replace` when a rejection took one back),
//! `finds` (the whole list and the blocked cells, whenever a find's state changed), `round`
//! and `sectors` (the owner per cell when it changed, and the sectors' POA/POD/POS), each with
//! an increasing `id`. Deltas carry
//! absolute values (a cell's heat, an agent's position), so seeing one twice is harmless.
//!
//! One [`Publisher`] task makes the deltas for all viewers: woken when the writer's sync
//! thread has made a batch durable ([`Shared::durable_version`]), it copies what changed since
//! its last pass under the state lock (brief, no allocation proportional to the map), builds
//! and serialises the events outside it, and hands each to a bounded `broadcast` channel.
//! Passes are at least [`MIN_GAP`] apart, so a busy core costs one pass per gap however many
//! reports arrive, and the report path never waits for a viewer: a viewer that falls
//! [`CHANNEL`] events behind is dropped (its EventSource reconnects by itself). The last
//! [`RING`] events are kept, so a viewer reconnecting with `Last-Event-ID` is sent what it
//! missed; one that missed more gets a new snapshot.
//!
//! Cells are published only up to the durable map version: a viewer never sees a scan that a
//! failed sync could still lose. Agent rows, confirmations and rounds are read as they stand
//! at the pass, at most one group commit ahead of the disk.

use std::collections::{BTreeMap, VecDeque};
use std::convert::Infallible;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::response::sse::{Event, KeepAlive, Sse};
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::gauge::Gauge;
use serde::Serialize;
use serde_json::{Value, json};
use tokio::sync::broadcast;
use tokio_stream::wrappers::BroadcastStream;
use tokio_stream::{Stream, StreamExt};
use xface_protocol::picture::grid::Cell;
use xface_protocol::wire::{AgentStatus, Confirmation, FindState};

use crate::operation::state::{Shared, now_ms};
use crate::outputs::geo::{CellMgrs, GeoFrame};
use crate::outputs::view::MissionView;

/// Events a viewer may fall behind before it is dropped.
pub const CHANNEL: usize = 256;
/// Events kept for `Last-Event-ID` resumption.
pub const RING: usize = 1024;
/// Least time between two publishing passes: the bound on a delta's extra latency.
pub const MIN_GAP: Duration = Duration::from_millis(40);
/// A pass runs at least this often, for changes no journal write announces (lost agents).
pub const IDLE_PASS: Duration = Duration::from_secs(1);
/// Sector figures (POA/POD/POS) are re-sent at most this often while only scans change them.
pub const SECTOR_REFRESH_MS: u64 = 10_000;

/// The kind of the frame that ends every stream; never sent to a viewer.
const CLOSE: &str = "";

/// One serialised event.
#[derive(Debug)]
pub struct Frame {
    pub id: u64,
    pub kind: &'static str,
    pub data: String,
}

impl Frame {
    fn to_event(&self) -> Event {
        Event::default()
            .id(self.id.to_string())
            .event(self.kind)
            .data(&self.data)
    }
}

/// The events every viewer shares: the broadcast channel, the replay ring, and what the
/// snapshot needs beyond the state.
pub struct EventHub {
    tx: broadcast::Sender<Arc<Frame>>,
    ring: Mutex<VecDeque<Arc<Frame>>>,
    last_id: AtomicU64,
    /// `geo` of the snapshot (origin, rotation, cell size, MGRS per cell), built once.
    geo: Value,
    hours: f64,
    expected_survivors: f64,
}

impl std::fmt::Debug for EventHub {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EventHub")
            .field("last_id", &self.last_id.load(Ordering::Relaxed))
            .finish_non_exhaustive()
    }
}

impl EventHub {
    pub fn new(frame: Option<&GeoFrame>, hours: f64, expected_survivors: f64) -> Self {
        let geo = frame.map_or(Value::Null, |f| {
            let dims = f.dims();
            let mgrs: Vec<String> = (0..dims.cells())
                .map(|i| f.mgrs(dims.cell(i)).unwrap_or_default())
                .collect();
            json!({
                "origin": [f.origin().lat, f.origin().lon],
                "rotation_deg": f.rotation_deg(),
                "cell_m": f.cell_m(),
                "mgrs": mgrs,
            })
        });
        Self {
            tx: broadcast::channel(CHANNEL).0,
            ring: Mutex::new(VecDeque::with_capacity(RING)),
            last_id: AtomicU64::new(0),
            geo,
            hours,
            expected_survivors,
        }
    }

    /// Publishes one event to every viewer and the ring.
    fn publish(&self, kind: &'static str, data: String) {
        let mut ring = self.ring.lock().unwrap_or_else(|e| e.into_inner());
        // Ids are assigned under the ring's lock, so the ring and the channel agree on order.
        let id = self.last_id.load(Ordering::Relaxed) + 1;
        self.last_id.store(id, Ordering::Relaxed);
        let frame = Arc::new(Frame { id, kind, data });
        if ring.len() == RING {
            ring.pop_front();
        }
        ring.push_back(Arc::clone(&frame));
        // No receiver is not an error: nobody is watching.
        let _ = self.tx.send(frame);
    }

    /// Ends every viewer's stream (at shutdown, so the server's drain can finish).
    pub fn close(&self) {
        let _ = self.tx.send(Arc::new(Frame {
            id: u64::MAX,
            kind: CLOSE,
            data: String::new(),
        }));
    }

    /// The snapshot event's data for a view.
    pub fn snapshot_data(&self, view: &MissionView) -> String {
        let mut obj = serde_json::Map::new();
        for part in [
            serde_json::to_value(&view.status),
            serde_json::to_value(&view.coverage),
        ] {
            if let Ok(Value::Object(m)) = part {
                obj.extend(m);
            }
        }
        let tracks: BTreeMap<String, Vec<Cell>> = view
            .tracks
            .iter()
            .map(|(id, t)| (id.to_string(), t.iter().map(|p| p.cell).collect()))
            .collect();
        obj.insert("positives".into(), json!(view.positives));
        obj.insert("blocked".into(), json!(view.blocked));
        obj.insert("scan_requirement".into(), json!(view.scan_requirement));
        obj.insert("tracks".into(), json!(tracks));
        obj.insert("sector_summary".into(), json!(summaries(view)));
        obj.insert("hours".into(), json!(self.hours));
        obj.insert("expected_survivors".into(), json!(self.expected_survivors));
        obj.insert("geo".into(), self.geo.clone());
        Value::Object(obj).to_string()
    }

    /// What a viewer connecting now is sent first, and the id it has seen through. `after`
    /// is its `Last-Event-ID`, if any: when the ring still holds every event since, those
    /// are replayed; otherwise a snapshot stands for them.
    fn opening(&self, after: Option<u64>, shared: &Shared, scenario: &str) -> (Vec<Event>, u64) {
        if let Some(after) = after {
            let ring = self.ring.lock().unwrap_or_else(|e| e.into_inner());
            let last = self.last_id.load(Ordering::Relaxed);
            let covered = match ring.front() {
                Some(first) => first.id <= after + 1 && after <= last,
                None => after == last,
            };
            if covered {
                let events = ring
                    .iter()
                    .filter(|f| f.id > after)
                    .map(|f| f.to_event())
                    .collect();
                return (events, last);
            }
        }
        // Read the id before the state: a delta published in between is then sent as well,
        // and is harmless to apply twice.
        let seen = self.last_id.load(Ordering::Relaxed);
        let view = MissionView::capture(&shared.lock(), scenario, now_ms());
        let snapshot = Event::default()
            .id(seen.to_string())
            .event("snapshot")
            .data(self.snapshot_data(&view));
        (vec![snapshot], seen)
    }

    /// A viewer's stream: its opening, then live events until it falls behind.
    pub fn stream(
        self: &Arc<Self>,
        after: Option<u64>,
        shared: Arc<Shared>,
        scenario: &str,
    ) -> Sse<impl Stream<Item = Result<Event, Infallible>> + use<>> {
        // Subscribe first, so nothing published while the opening is built is missed.
        let rx = self.tx.subscribe();
        let (opening, seen) = self.opening(after, &shared, scenario);
        let guard = ViewerGuard::new(
            shared.metrics.viewers.clone(),
            shared.metrics.viewers_dropped.clone(),
        );
        let stream = tokio_stream::iter(opening)
            .chain(live(rx, seen, guard).map(|f| f.to_event()))
            .map(Ok);
        Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(15)))
    }
}

/// The live part of a viewer's stream: frames after `seen`, until the hub closes or the
/// viewer falls [`CHANNEL`] frames behind (then it is dropped, never waited for).
fn live(
    rx: broadcast::Receiver<Arc<Frame>>,
    seen: u64,
    guard: ViewerGuard,
) -> impl Stream<Item = Arc<Frame>> {
    BroadcastStream::new(rx)
        .map_while(move |item| match item {
            Ok(frame) if frame.kind == CLOSE => None,
            Ok(frame) => Some(Some(frame)),
            Err(_lagged) => {
                guard.dropped();
                None
            }
        })
        .filter_map(move |frame| frame.filter(|f| f.id > seen))
}

/// Counts a connected viewer for as long as its stream lives.
struct ViewerGuard {
    viewers: Gauge,
    dropped: Counter,
}

impl ViewerGuard {
    fn new(viewers: Gauge, dropped: Counter) -> Self {
        viewers.inc();
        Self { viewers, dropped }
    }

    fn dropped(&self) {
        self.dropped.inc();
        tracing::info!("live viewer fell behind and was dropped; it will reconnect");
    }
}

impl Drop for ViewerGuard {
    fn drop(&mut self) {
        self.viewers.dec();
    }
}

/// `x` to 4 significant digits, so events stay small (the page draws colours, not digits).
fn sig4(x: f64) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    let scale = 10f64.powi(3 - x.abs().log10().floor() as i32);
    (x * scale).round() / scale
}

#[derive(Serialize)]
struct SummaryRow {
    agent: u32,
    kind: Option<xface_protocol::scenario::AgentKind>,
    poa: f64,
    pod: f64,
    pos: f64,
}

fn summaries(view: &MissionView) -> Vec<SummaryRow> {
    view.sectors()
        .into_iter()
        .map(|s| SummaryRow {
            agent: s.agent,
            kind: s.kind,
            poa: s.poa,
            pod: s.pod,
            pos: s.pos,
        })
        .collect()
}

/// What of an agent row makes it worth re-sending (not `last_seen_s`, which always moves).
#[derive(PartialEq)]
struct AgentKey {
    position: Cell,
    battery_milli: i64,
    active: bool,
    next_target: Option<Cell>,
    reports: u64,
}

impl AgentKey {
    fn of(a: &AgentStatus) -> Self {
        Self {
            position: a.position,
            battery_milli: (a.battery * 1000.0).round() as i64,
            active: a.active,
            next_target: a.next_target,
            reports: a.reports,
        }
    }
}

/// What makes a `finds` event: each find's cell and state, and how many cells are blocked
/// (cells are only ever added to those).
fn finds_key(
    finds: &[crate::operation::exchange::Finding],
    blocked: usize,
) -> (Vec<(Cell, FindState)>, usize) {
    let states = finds
        .iter()
        .map(|f| (f.cell, crate::outputs::view::find_state(f.status)))
        .collect();
    (states, blocked)
}

/// One cell of a `cells` event: `[index, heat, scans, positives, confirmed]`.
type CellRow = (u32, f64, u32, u32, u8);

/// Makes the deltas: one pass per wake-up, at most one per [`MIN_GAP`].
pub struct Publisher {
    hub: Arc<EventHub>,
    shared: Arc<Shared>,
    scenario: Arc<str>,
    cells_through: u64,
    agents: BTreeMap<u32, AgentKey>,
    confirmations: usize,
    /// What the last `finds` event said: each find's cell and state, and the blocked cells.
    finds_key: (Vec<(Cell, FindState)>, usize),
    round: (u64, Option<u64>),
    sectors: Vec<i64>,
    summary_at_ms: u64,
    summary_cells_through: u64,
}

impl Publisher {
    pub fn new(hub: Arc<EventHub>, shared: Arc<Shared>, scenario: Arc<str>) -> Self {
        // Start from the state as it stands: a viewer's snapshot covers everything before.
        let (cells_through, confirmations, finds_key, round, sectors) = {
            let core = shared.lock();
            (
                shared.durable_version(),
                core.mission.confirmations().len(),
                finds_key(&core.mission.finds(), core.mission.blocked().len()),
                (core.fed.rounds_closed(), core.fed.version()),
                core.mission.sectors().to_vec(),
            )
        };
        Self {
            hub,
            shared,
            scenario,
            cells_through,
            agents: BTreeMap::new(),
            confirmations,
            finds_key,
            round,
            sectors,
            summary_at_ms: 0,
            summary_cells_through: cells_through,
        }
    }

    /// Runs until the runtime stops.
    pub async fn run(mut self) {
        loop {
            let started = tokio::time::Instant::now();
            self.pass();
            tokio::time::sleep_until(started + MIN_GAP).await;
            let _ = tokio::time::timeout(IDLE_PASS, self.shared.durable_notify.notified()).await;
        }
    }

    /// One pass: publishes whatever changed since the last.
    pub fn pass(&mut self) {
        let now = now_ms();
        let durable = self.shared.durable_version();
        let mut cells: Vec<CellRow> = Vec::new();
        let mut agents: Vec<AgentStatus> = Vec::new();
        let new_confirmations: Vec<Confirmation>;
        let replace_confirmations;
        let mut finds_event = None;
        let (status_line, round, sectors_changed, view_for_summary);
        {
            let core = self.shared.lock();
            let m = &core.mission;
            let pic = m.picture();
            for i in m.cells_changed(self.cells_through, durable) {
                cells.push((
                    i as u32,
                    sig4(pic.heat[i]),
                    pic.scans[i],
                    pic.positives[i],
                    u8::from(pic.confirmed[i]),
                ));
            }
            for mut a in crate::outputs::view::agent_statuses(m, now) {
                let key = AgentKey::of(&a);
                if self.agents.get(&a.id) != Some(&key) {
                    self.agents.insert(a.id, key);
                    a.battery = sig4(a.battery);
                    a.comm_success_rate = sig4(a.comm_success_rate);
                    agents.push(a);
                }
            }
            // A rejection takes a confirmation back: then the whole list replaces the page's.
            replace_confirmations = m.confirmations().len() < self.confirmations;
            let from = if replace_confirmations {
                0
            } else {
                self.confirmations
            };
            new_confirmations = m
                .confirmations()
                .get(from..)
                .unwrap_or_default()
                .iter()
                .map(crate::outputs::view::confirmation)
                .collect();
            self.confirmations = m.confirmations().len();
            // One pass over the finds: their key, and the event when it changed.
            let finds = m.finds();
            let key = finds_key(&finds, m.blocked().len());
            if key != self.finds_key {
                self.finds_key = key;
                let finds: Vec<_> = finds.into_iter().map(crate::outputs::view::find).collect();
                let blocked: Vec<u32> = m.blocked().iter().copied().collect();
                finds_event = Some(json!({ "finds": finds, "blocked": blocked }));
            }
            status_line = (
                m.active_count(),
                m.sim_time_s(),
                pic.coverage(),
                m.reports_total(),
                pic.confirmed_count(),
            );
            round = (core.fed.rounds_closed(), core.fed.version());
            sectors_changed = m.sectors() != self.sectors.as_slice();
            if sectors_changed {
                self.sectors = m.sectors().to_vec();
            }
            let refresh = durable > self.summary_cells_through
                && now.saturating_sub(self.summary_at_ms) >= SECTOR_REFRESH_MS;
            view_for_summary = (sectors_changed || refresh)
                .then(|| MissionView::capture(&core, &self.scenario, now));
        }
        if durable > self.cells_through {
            self.cells_through = durable;
        }
        let published = self.shared.metrics.events_published.clone();
        let emit = |kind: &'static str, data: Value| {
            self.hub.publish(kind, data.to_string());
            published.inc();
        };
        if !cells.is_empty() {
            emit("cells", json!({ "map_version": durable, "cells": cells }));
        }
        let (active, sim_time_s, coverage, reports, confirmed) = status_line;
        if !agents.is_empty() {
            emit(
                "agents",
                json!({
                    "agents": agents,
                    "agents_active": active,
                    "sim_time_s": sim_time_s,
                    "coverage_ratio": coverage,
                    "reports": reports,
                }),
            );
        }
        if !new_confirmations.is_empty() || replace_confirmations {
            emit(
                "confirmed",
                json!({
                    "confirmations": new_confirmations,
                    "confirmed_survivors": confirmed,
                    "replace": replace_confirmations,
                }),
            );
        }
        if let Some(data) = finds_event {
            emit("finds", data);
        }
        if round != self.round {
            self.round = round;
            emit(
                "round",
                json!({ "rounds": round.0, "model_version": round.1 }),
            );
        }
        if let Some(view) = view_for_summary {
            self.summary_at_ms = now;
            self.summary_cells_through = durable;
            // The owners only when they changed: a refresh of the figures is a tenth the size.
            let data = if sectors_changed {
                json!({ "sectors": view.coverage.sectors, "sector_summary": summaries(&view) })
            } else {
                json!({ "sector_summary": summaries(&view) })
            };
            emit("sectors", data);
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    fn hub() -> Arc<EventHub> {
        Arc::new(EventHub::new(None, 6.0, 5.0))
    }

    #[tokio::test]
    async fn a_viewer_gets_frames_after_what_it_has_seen_and_ends_when_the_hub_closes() {
        let hub = hub();
        let rx = hub.tx.subscribe();
        for i in 0..3 {
            hub.publish("cells", format!("{i}"));
        }
        hub.close();
        let (viewers, dropped) = (Gauge::default(), Counter::default());
        let frames: Vec<_> = live(rx, 1, ViewerGuard::new(viewers.clone(), dropped.clone()))
            .collect()
            .await;
        let ids: Vec<u64> = frames.iter().map(|f| f.id).collect();
        assert_eq!(ids, [2, 3]);
        assert_eq!((viewers.get(), dropped.get()), (0, 0));
    }

    #[tokio::test]
    async fn a_viewer_that_falls_behind_is_dropped_not_waited_for() {
        let hub = hub();
        let rx = hub.tx.subscribe();
        let (viewers, dropped) = (Gauge::default(), Counter::default());
        let stream = live(rx, 0, ViewerGuard::new(viewers.clone(), dropped.clone()));
        assert_eq!(viewers.get(), 1);
        // Publishing never blocks, however far behind the viewer is.
        for i in 0..(CHANNEL + 10) {
            hub.publish("cells", i.to_string());
        }
        let frames: Vec<_> = stream.collect().await;
        assert!(frames.is_empty());
        assert_eq!((viewers.get(), dropped.get()), (0, 1));
        // The ring kept the most recent frames for its reconnection.
        let ring = hub.ring.lock().unwrap();
        assert_eq!(ring.back().unwrap().id, (CHANNEL + 10) as u64);
    }

    #[test]
    fn the_ring_keeps_the_last_frames_in_order() {
        let hub = hub();
        for i in 0..(RING + 5) {
            hub.publish("agents", i.to_string());
        }
        let ring = hub.ring.lock().unwrap();
        assert_eq!(ring.len(), RING);
        assert_eq!(ring.front().unwrap().id, 6);
        assert!(
            ring.iter()
                .zip(ring.iter().skip(1))
                .all(|(a, b)| b.id == a.id + 1)
        );
    }

    #[test]
    fn four_significant_digits() {
        assert_eq!(sig4(0.000_098_546_7), 0.000_098_55);
        assert_eq!(sig4(0.997_000_000_4), 0.997);
        assert_eq!(sig4(1234.5), 1235.0);
        assert_eq!(sig4(0.0), 0.0);
    }
}
