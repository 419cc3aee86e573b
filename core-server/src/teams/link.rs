//! The teams task: this core's link to the others over NATS JetStream (`--team`, `--nats`).
//!
//! Each core talks to its own JetStream leaf node (a domain named after the team), which keeps
//! working when the radio link to the hub is down:
//!
//! - **Publishing.** Every [`TeamsConfig::publish_every`] the task copies, under the state lock,
//!   the own scan counts of the cells changed since its last look (only up to the map version
//!   the journal has synced) and the new confirmations, then publishes them outside the lock
//!   into `MAP_<team>` ([`super::messages`] for subjects and payloads). Only cells whose totals changed
//!   go out; a failed publish stays pending and is retried. The journal stays the copy of
//!   record of the team's own data: NATS is never its only copy.
//! - **Topology.** The hub's `REGION` stream sources every `MAP_<team>` (each core adds its own
//!   source, and re-adds it if missing); `VIEW_<team>` on the leaf sources `REGION` back.
//!   Sources resume by sequence number when a link returns; all three streams keep one message
//!   per subject, so a stream holds the latest totals per (team, cell), not the history.
//! - **Folding.** An ordered consumer reads `VIEW_<team>` from its start on every connection
//!   (after a restart that rebuilds the other teams' state), folds each message into
//!   [`super::fold::Remote`] (max per (team, cell), union of confirmations; a malformed message is
//!   counted and dropped), and every [`FOLD_EVERY`] hands the changed cells to
//!   [`crate::operation::board::Mission::apply_remote`] in one short critical section. The heatmap,
//!   sectors and targets then see the other teams' ground like the team's own scans.
//! - **Seats.** Each publish also sends where the team's active agents are (`super::messages::SeatMsg`,
//!   only when one moved or changed), and every fold hands the other teams' latest seats to
//!   [`crate::operation::board::Mission::set_remote_seats`]: sectors are drawn over every team's
//!   agents, so this team's agents take the ground nearest them and leave the rest to the
//!   others, as one core with all the agents would. A team unheard for [`REMOTE_SEAT_TTL`] is
//!   planned around no more.
//! - **Watchdog.** [`super::recovery`]: the sources that run through the hub (`VIEW`'s of `REGION`
//!   and the leaf's copies of the other teams' models, looked at every [`HUB_PROBE_EVERY`]
//!   with local requests; this team's in the hub's `REGION` and the hub's copy of its models,
//!   every [`WATCH_EVERY`], or every [`HUB_PROBE_EVERY`] while something is stalled or a
//!   recovery is under way) are compared with those they should have: a missing one is added
//!   back, one silent for [`super::recovery::SOURCE_SILENT`] is removed and added back (after the hub or a leaf
//!   restarted, the server would otherwise retry only after a back-off of tens of seconds).
//!   Nothing is restarted unless the hub answers (a cut link silences sources too). The
//!   policy waits from 2 s, doubling to 16 s, only between recoveries of one source that did
//!   not take, and forgets them once the source stayed healthy. When the hub answers again
//!   after being away, a new incident starts: every source through it is restarted at once,
//!   every team's in `REGION` included (a core that did not see the hub go away would find
//!   its own only at its next check), and the others are told ([`super::messages::hub_back_subject`],
//!   [`HUB_BACK_SIGNALS`] times): a core that did not see the hub go does the same on the
//!   first such signal (not on its repeats, nor when it restarted them itself a moment ago).
//!
//! - **Models.** [`super::region_models`]: each team's model and adapted prior through the object store;
//!   the region merge of all teams' models is installed as the next global version, that of
//!   their priors as the belief's anchor.
//!
//! The report path never waits for any of this: the task takes the same std lock as a read
//! handler, for copies only, and all network IO happens outside it.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use async_nats::jetstream::{self, consumer, stream};
use tokio_stream::StreamExt;
use xface_protocol::picture::assign::Seat;
use xface_protocol::picture::belief::CellCounts;
use xface_protocol::picture::grid::Cell;

use super::config::*;
use super::fold::Remote;
use super::messages::SeatMsg;
use super::recovery::{
    Health, NatsControl, ObservedSource, Place, PolicyConfig, Wanted, Watchdog, Watched, source_in,
};
use super::roster::Roster;
use crate::operation::region_sender::RegionMergeSender;
use crate::operation::state::{Shared, now_ms};

/// What the publisher has sent and still owes; kept across sessions.
#[derive(Debug, Default)]
struct Outbox {
    /// The map version looked at so far.
    through: u64,
    sent: HashMap<u32, CellCounts>,
    pending: BTreeMap<u32, CellCounts>,
    confirmations_seen: usize,
    pending_confirmed: BTreeSet<u32>,
    sent_seats: BTreeMap<u32, SeatMsg>,
    /// `None`: the agent left.
    pending_seats: BTreeMap<u32, Option<SeatMsg>>,
    last_heartbeat: Option<Instant>,
}

impl Outbox {
    /// Copies what changed since the last look, under the lock, up to the durable version.
    fn collect(&mut self, shared: &Shared) {
        let core = shared.lock();
        let m = &core.mission;
        let upto = shared.durable_version().min(m.version());
        if upto > self.through {
            for i in m.cells_changed(self.through, upto) {
                let c = m.belief().local_counts(i);
                let i = i as u32;
                if c.total() > 0 && self.sent.get(&i) != Some(&c) {
                    self.pending.insert(i, c);
                }
            }
            self.through = upto;
        }
        let dims = m.picture().dims;
        let seats: BTreeMap<u32, SeatMsg> = m
            .own_seats()
            .iter()
            .filter(|(s, _)| dims.contains(s.position))
            .map(|(s, target)| {
                let cell = dims.index(s.position) as u32;
                let target = target
                    .filter(|&t| dims.contains(t))
                    .map(|t| dims.index(t) as u32);
                (s.id, SeatMsg::new(cell, s.flying, s.perf, s.pd, target))
            })
            .collect();
        for c in m.confirmations().iter().skip(self.confirmations_seen) {
            if dims.contains(c.cell) {
                self.pending_confirmed.insert(dims.index(c.cell) as u32);
            }
        }
        self.confirmations_seen = m.confirmations().len();
        drop(core);
        for (&id, seat) in &seats {
            if self.sent_seats.get(&id) == Some(seat) {
                self.pending_seats.remove(&id);
            } else {
                self.pending_seats.insert(id, Some(*seat));
            }
        }
        for &id in self.sent_seats.keys() {
            if !seats.contains_key(&id) {
                self.pending_seats.insert(id, None);
            }
        }
    }
}

/// Starts the sharing task; it runs (reconnecting as needed) until aborted.
pub fn spawn(
    shared: Arc<Shared>,
    config: TeamsConfig,
    writer: RegionMergeSender,
) -> tokio::task::JoinHandle<()> {
    let ttl_ms = u64::try_from(config.remote_seat_ttl.as_millis()).unwrap_or(u64::MAX);
    shared
        .teams
        .seat_ttl_ms
        .store(ttl_ms.max(1), Ordering::Relaxed);
    tokio::spawn(async move {
        let cells = shared.lock().mission.picture().dims.cells();
        let mut remote = Remote::new(&config.team);
        let mut outbox = Outbox::default();
        let mut models = super::region_models::Models::default();
        loop {
            let state = (&mut remote, &mut outbox, &mut models);
            match session(&shared, &config, cells, state, &writer).await {
                Ok(()) => tracing::info!("NATS session ended; reconnecting"),
                Err(e) => tracing::warn!(error = %e, "NATS session failed; retrying in 1 s"),
            }
            tokio::time::sleep(Duration::from_secs(1)).await;
        }
    })
}

fn map_stream(team: &str) -> String {
    format!("MAP_{team}")
}

fn view_stream(team: &str) -> String {
    format!("VIEW_{team}")
}

/// Latest-value streams: one message per subject, on disk, bounded.
fn latest_only(
    name: String,
    subjects: Vec<String>,
    sources: Option<Vec<stream::Source>>,
) -> stream::Config {
    stream::Config {
        name,
        subjects,
        sources,
        max_messages_per_subject: 1,
        max_bytes: 256 << 20,
        storage: stream::StorageType::File,
        duplicate_window: Duration::from_secs(120),
        ..Default::default()
    }
}

/// One NATS session; `state` (remote fold, outbox, models) outlives it.
async fn session(
    shared: &Arc<Shared>,
    cfg: &TeamsConfig,
    cells: usize,
    state: (&mut Remote, &mut Outbox, &mut super::region_models::Models),
    writer: &RegionMergeSender,
) -> Result<(), TeamsError> {
    let (remote, outbox, models) = state;
    let addr: async_nats::ServerAddr = cfg
        .url
        .parse()
        .map_err(|e: std::io::Error| TeamsError::Url(e.to_string()))?;
    let mut options = async_nats::ConnectOptions::new();
    // The client does not send credentials written in the URL by itself.
    if let (Some(user), Some(pass)) = (addr.username(), addr.password()) {
        options = options.user_and_password(user.to_owned(), pass.to_owned());
    }
    let client = options
        .name(format!("xface-core {}", cfg.team))
        // A radio link that died should be noticed in seconds, not minutes.
        .ping_interval(Duration::from_secs(10))
        .connection_timeout(Duration::from_secs(5))
        .connect(addr)
        .await?;
    let js = jetstream::new(client.clone());
    let hub = jetstream::with_domain(client.clone(), &cfg.hub_domain);
    let team = &cfg.team;
    let mut hub_back = client
        .subscribe(super::messages::hub_back_filter())
        .await
        .map_err(|e| TeamsError::Consumer(e.to_string()))?;
    js.create_or_update_stream(latest_only(
        map_stream(team),
        vec![format!("{}.{team}.>", super::messages::ROOT)],
        None,
    ))
    .await
    .map_err(|e| TeamsError::Stream("MAP", e.to_string()))?;
    js.create_or_update_stream(latest_only(
        view_stream(team),
        Vec::new(),
        Some(vec![source_in(REGION, &cfg.hub_domain)]),
    ))
    .await
    .map_err(|e| TeamsError::Stream("VIEW", e.to_string()))?;
    let view = js
        .get_stream(view_stream(team))
        .await
        .map_err(|e| TeamsError::Stream("VIEW", e.to_string()))?;
    let mut messages = view
        .create_consumer(consumer::pull::OrderedConfig {
            deliver_policy: consumer::DeliverPolicy::All,
            ..Default::default()
        })
        .await
        .map_err(|e| TeamsError::Consumer(e.to_string()))?
        .messages()
        .await
        .map_err(|e| TeamsError::Consumer(e.to_string()))?;
    models
        .start(&js, team)
        .await
        .map_err(|e| TeamsError::Stream("models", e))?;
    tracing::info!(team = %team, "sharing the map over NATS");
    // A new session re-reads VIEW from its start; whatever the mission was rebuilt from, the
    // next fold re-applies every known remote cell (idempotent).
    remote.mark_all();
    let mut rebuilds_seen = shared.rebuilds();
    let mut seats_given = Vec::new();
    let roster = &shared.teams;
    let mut fold_tick = tokio::time::interval(FOLD_EVERY);
    let mut publish_tick = tokio::time::interval(cfg.publish_every);
    let mut watch_tick = tokio::time::interval(HUB_PROBE_EVERY);
    // The first tick checks at once.
    let mut since_check = WATCH_EVERY;
    let mut hub_away = false;
    let mut hub_back_signals_left = 0;
    // When this core last restarted its sources for a return of the hub, and when each
    // other core last signalled one.
    let mut hub_back_acted: Option<Instant> = None;
    let mut hub_back_heard: HashMap<String, Instant> = HashMap::new();
    let mut models_tick = tokio::time::interval(MODELS_EVERY);
    for t in [
        &mut fold_tick,
        &mut publish_tick,
        &mut watch_tick,
        &mut models_tick,
    ] {
        t.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    }
    // Per session: a new connection sets every source up anew. Seeded by the team, so that
    // two cores' jittered retries do not fall in step.
    let mut watchdog = Watchdog::new(PolicyConfig::default(), super::recovery::seed_of(team));
    let ctl = NatsControl {
        leaf: &js,
        hub: &hub,
    };
    let hub_side = hub_watched(team);
    loop {
        tokio::select! {
            msg = messages.next() => {
                let Some(msg) = msg else { return Ok(()) };
                let msg = msg.map_err(|e| TeamsError::Consumer(e.to_string()))?;
                let heard = msg
                    .info()
                    .map(|i| (i.published.unix_timestamp_nanos() / 1_000_000).max(0) as u64)
                    .unwrap_or_else(|_| now_ms());
                let accepted = match super::messages::decode(msg.subject.as_str(), &msg.payload, cells) {
                    Ok((from, shared_msg)) => remote.fold(from, &shared_msg, heard),
                    Err(e) => {
                        tracing::debug!(error = %e, "dropped a shared message");
                        false
                    }
                };
                // Own echoes come back through REGION; they are expected, not errors.
                let own = msg.subject.as_str().split('.').nth(1) == Some(team.as_str());
                if accepted {
                    roster.folded.fetch_add(1, Ordering::Relaxed);
                } else if !own {
                    roster.rejected.fetch_add(1, Ordering::Relaxed);
                }
            }
            Some(signal) = hub_back.next() => {
                // Another core saw the hub come back. This one may not have seen it go (its
                // link stayed up, or the hub was away between two of its checks), and its
                // sources through the hub then wait out the servers' back-off: restart them
                // now rather than when the watchdog finds them silent. Several cores, or
                // repeats, signal one return, and this core may have seen it too: act once.
                let Some(from) = super::messages::hub_back_team(signal.subject.as_str())
                    .filter(|&t| t != team.as_str())
                else {
                    continue;
                };
                let repeat = hub_back_heard
                    .insert(from.to_owned(), Instant::now())
                    .is_some_and(|t| t.elapsed() < HUB_BACK_REPEAT_GAP);
                let fresh = hub_back_acted.is_some_and(|t| t.elapsed() < HUB_BACK_FRESH);
                if !hub_away && !repeat && !fresh {
                    hub_back_acted = Some(Instant::now());
                    tracing::info!(subject = %signal.subject, "another core saw the hub come back; restarting the sources");
                    let mut all = leaf_watched(&js, team, &cfg.hub_domain).await;
                    all.extend(hub_side.iter().cloned());
                    let now = tokio::time::Instant::now();
                    if !watchdog.hub_back(&ctl, &all, &[], now, &roster.recovery).await {
                        // Gone again: its next return starts a new incident.
                        hub_away = true;
                    }
                }
            }
            _ = fold_tick.tick() => flush(shared, remote, &mut rebuilds_seen, &mut seats_given),
            _ = publish_tick.tick() => {
                outbox.collect(shared);
                publish(&js, team, outbox, roster).await;
            }
            _ = watch_tick.tick() => {
                if hub_back_signals_left > 0 {
                    hub_back_signals_left -= 1;
                    signal_hub_back(&client, team).await;
                }
                // While the hub answers, the leaf's sources are looked at every
                // HUB_PROBE_EVERY (local requests: nothing crosses the radio link). A stalled
                // one may be a cut as well as a restarted hub, so the hub is looked for at
                // once, and sources are restarted only if it answers.
                let now = tokio::time::Instant::now();
                let leaf = leaf_watched(&js, team, &cfg.hub_domain).await;
                let mut observations = if hub_away {
                    Vec::new()
                } else {
                    watchdog.observe(&ctl, &leaf).await
                };
                let stalled = observations.iter().any(|o| o.health != Health::Healthy);
                // While the hub is away, look for it every HUB_PROBE_EVERY (the request then
                // ends at the own leaf); while it answers, every WATCH_EVERY, or every
                // HUB_PROBE_EVERY while a recovery is under way (a hub-side restart that did
                // not take is then tried again after the policy's wait, not the check's).
                since_check += HUB_PROBE_EVERY;
                if !hub_away
                    && !stalled
                    && !watchdog.policy().recovering()
                    && since_check < WATCH_EVERY
                {
                    continue;
                }
                since_check = Duration::ZERO;
                // Bounded like the watchdog's calls: a hub going away mid-request must not hold
                // the task for the client's 5 s.
                let check = tokio::time::timeout(super::recovery::CALL_TIMEOUT, ensure_region(&hub, team))
                    .await
                    .unwrap_or(HubCheck::Away);
                let mut away = matches!(check, HubCheck::Away);
                match &check {
                    HubCheck::Up { .. } if hub_away => {
                        // Sources through a hub that came back resume only after their retry
                        // back-off (tens of seconds): restart ours now.
                        tracing::info!("the hub answers again; restarting the sources");
                        let mut all = leaf;
                        all.extend(hub_side.iter().cloned());
                        let everyone = [(Place::Hub, REGION.to_owned())];
                        if watchdog.hub_back(&ctl, &all, &everyone, now, &roster.recovery).await {
                            signal_hub_back(&client, team).await;
                            hub_back_signals_left = HUB_BACK_SIGNALS - 1;
                            // The others' signals of this same return change nothing now.
                            hub_back_acted = Some(Instant::now());
                        } else {
                            away = true;
                        }
                    }
                    HubCheck::Up { region } => {
                        // `REGION`'s from the info the check fetched anyway: one request less
                        // across the radio link.
                        observations.extend(Watchdog::judge(&hub_side[0], region));
                        observations.extend(watchdog.observe(&ctl, &hub_side[1..]).await);
                        let pass = watchdog.act(&ctl, &observations, true, now, &roster.recovery);
                        away |= pass.await.unreachable;
                    }
                    HubCheck::Away => {
                        watchdog.act(&ctl, &observations, false, now, &roster.recovery).await;
                    }
                }
                if !away {
                    let discover = models.discover(&hub, &js, team, &cfg.hub_domain);
                    // Bounded too; what it did not create yet, the next check does.
                    let _ = tokio::time::timeout(super::recovery::CALL_TIMEOUT, discover).await;
                }
                hub_away = away;
            }
            _ = models_tick.tick() => models.tick(&js, shared, team, writer).await,
        }
    }
}

/// Tells the other cores that this one saw the hub come back (a plain message: nothing keeps
/// it for a core not listening now).
async fn signal_hub_back(client: &async_nats::Client, team: &str) {
    let payload = now_ms().to_string().into_bytes();
    if let Err(e) = client
        .publish(super::messages::hub_back_subject(team), payload.into())
        .await
    {
        tracing::debug!(error = %e, "cannot signal the hub's return");
    }
}

/// Hands the changed remote cells to the mission in one critical section.
fn flush(shared: &Shared, remote: &mut Remote, rebuilds_seen: &mut u64, given: &mut Vec<SeatMsg>) {
    // A state rebuilt from the journal after a disk failure holds no remote cells (they are
    // not journaled) and no remote seats: apply them all again.
    let rebuilds = shared.rebuilds();
    if rebuilds != *rebuilds_seen {
        *rebuilds_seen = rebuilds;
        remote.mark_all();
        given.clear();
    }
    let (scans, confirmed) = remote.take_changes();
    // Heartbeats move `last_heard` without changing cells: the roster follows every tick.
    shared.teams.set(remote);
    let seats = remote.seats(now_ms(), shared.teams.seat_ttl_ms());
    let seats_changed = seats != *given;
    if scans.is_empty() && confirmed.is_empty() && !seats_changed {
        return;
    }
    let mut core = shared.lock();
    let dims = core.mission.picture().dims;
    if seats_changed {
        // `decode` bounded every index by the cell count, so these are on the grid.
        let seated: Vec<(Seat, Option<Cell>)> = seats
            .iter()
            .map(|s| {
                let seat = Seat {
                    id: 0,
                    position: dims.cell(s.cell as usize),
                    flying: s.flying,
                    perf: s.perf(),
                    pd: s.pd(),
                };
                (seat, s.target.map(|t| dims.cell(t as usize)))
            })
            .collect();
        core.mission.set_remote_seats(&seated);
        *given = seats;
    }
    if scans.is_empty() && confirmed.is_empty() {
        return;
    }
    // `decode` bounded every index by the cell count, so these are on the grid.
    let scans: Vec<_> = scans
        .into_iter()
        .map(|(i, c)| (dims.cell(i as usize), c))
        .collect();
    let confirmed: Vec<_> = confirmed
        .into_iter()
        .map(|i| dims.cell(i as usize))
        .collect();
    let before = core.mission.version();
    // All local versions up to `before` are synced: the new one holds remote cells only,
    // which NATS keeps, so the live views may show it at once. Otherwise the next group
    // commit publishes it.
    let caught_up = shared.durable_version() >= before;
    let changed = core.mission.apply_remote(&scans, &confirmed);
    let after = core.mission.version();
    drop(core);
    if changed > 0 && caught_up {
        shared.mark_durable(after);
    }
}

/// Publishes what the outbox holds; what fails stays pending.
async fn publish(js: &jetstream::Context, team: &str, outbox: &mut Outbox, roster: &Roster) {
    let mut acks = Vec::new();
    for &cell in outbox.pending_confirmed.iter().take(MAX_PUBLISH_PER_TICK) {
        let subject = super::messages::conf_subject(team, cell as usize);
        let mut headers = async_nats::HeaderMap::new();
        headers.insert("Nats-Msg-Id", subject.as_str());
        let len = subject.len();
        let ack = js
            .publish_with_headers(subject, headers, Vec::new().into())
            .await;
        acks.push((Item::Confirmed(cell), len, ack));
    }
    let room = MAX_PUBLISH_PER_TICK.saturating_sub(acks.len());
    for (&cell, counts) in outbox.pending.iter().take(room) {
        let subject = super::messages::scan_subject(team, cell as usize);
        let payload = super::messages::encode_counts(counts);
        let len = subject.len() + payload.len();
        let ack = js.publish(subject, payload.into()).await;
        acks.push((Item::Scan(cell, *counts), len, ack));
    }
    let room = MAX_PUBLISH_PER_TICK.saturating_sub(acks.len());
    for (&agent, seat) in outbox.pending_seats.iter().take(room) {
        let subject = super::messages::pos_subject(team, agent);
        let payload = super::messages::encode_seat(seat.as_ref());
        let len = subject.len() + payload.len();
        let ack = js.publish(subject, payload.into()).await;
        acks.push((Item::Seat(agent, *seat), len, ack));
    }
    if outbox
        .last_heartbeat
        .is_none_or(|t| t.elapsed() >= HEARTBEAT_EVERY)
    {
        let subject = super::messages::heartbeat_subject(team);
        let payload = now_ms().to_string().into_bytes();
        let len = subject.len() + payload.len();
        let ack = js.publish(subject, payload.into()).await;
        acks.push((Item::Heartbeat, len, ack));
    }
    // One deadline for the whole tick: a leaf that stopped answering costs 5 s, not 5 s per
    // message; whatever was not acknowledged stays pending for the next tick.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
    for (item, len, ack) in acks {
        let ok = match ack {
            Ok(fut) => tokio::time::timeout_at(deadline, fut)
                .await
                .is_ok_and(|r| r.is_ok()),
            Err(_) => false,
        };
        if !ok {
            continue;
        }
        roster.published.fetch_add(1, Ordering::Relaxed);
        roster
            .published_bytes
            .fetch_add(len as u64, Ordering::Relaxed);
        match item {
            Item::Confirmed(cell) => {
                outbox.pending_confirmed.remove(&cell);
            }
            Item::Scan(cell, counts) => {
                // A newer total may have been queued meanwhile: only retire what was sent.
                if outbox.pending.get(&cell) == Some(&counts) {
                    outbox.pending.remove(&cell);
                }
                outbox.sent.insert(cell, counts);
            }
            Item::Seat(agent, seat) => {
                if outbox.pending_seats.get(&agent) == Some(&seat) {
                    outbox.pending_seats.remove(&agent);
                }
                match seat {
                    Some(seat) => outbox.sent_seats.insert(agent, seat),
                    None => outbox.sent_seats.remove(&agent),
                };
            }
            Item::Heartbeat => outbox.last_heartbeat = Some(Instant::now()),
        }
    }
}

enum Item {
    Confirmed(u32),
    Scan(u32, CellCounts),
    Seat(u32, Option<SeatMsg>),
    Heartbeat,
}

/// What a look at the hub found.
#[derive(Clone, Debug, PartialEq, Eq)]
enum HubCheck {
    /// The hub did not answer.
    Away,
    /// The hub answered; `REGION`'s sources as it reported them.
    Up { region: Vec<ObservedSource> },
}

/// Looks at the hub's `REGION` stream (creating it with this team's source if no core has
/// yet; a missing source of ours the watchdog adds back). Fails quietly while the hub is
/// unreachable (the next check retries).
async fn ensure_region(hub: &jetstream::Context, team: &str) -> HubCheck {
    match hub.get_stream(REGION).await {
        // `get_stream` fetched the info already: one request per check on a radio link.
        Ok(s) => HubCheck::Up {
            region: super::recovery::observed(s.cached_info()),
        },
        Err(e)
            if matches!(
                e.kind(),
                jetstream::context::GetStreamErrorKind::JetStream(_)
            ) =>
        {
            // Not found (or refused): try to create it with our source.
            let ours = source_in(&map_stream(team), team);
            let config = latest_only(REGION.into(), Vec::new(), Some(vec![ours]));
            match hub.create_stream(config).await {
                Ok(s) => HubCheck::Up {
                    region: super::recovery::observed(s.cached_info()),
                },
                Err(e) => {
                    tracing::debug!(error = %e, "cannot create REGION yet");
                    HubCheck::Away
                }
            }
        }
        Err(e) => {
            tracing::debug!(error = %e, "hub unreachable");
            HubCheck::Away
        }
    }
}

/// The hub's streams with this team's sources: its `MAP` in `REGION` (first: the hub check
/// fetches `REGION`'s info anyway), and the hub's copy of its models' bucket.
fn hub_watched(team: &str) -> Vec<Watched> {
    let bucket = super::region_merge::bucket_stream(team);
    vec![
        Watched {
            place: Place::Hub,
            stream: REGION.to_owned(),
            wanted: vec![Wanted {
                name: map_stream(team),
                domain: team.to_owned(),
            }],
        },
        Watched {
            place: Place::Hub,
            stream: bucket.clone(),
            wanted: vec![Wanted {
                name: bucket,
                domain: team.to_owned(),
            }],
        },
    ]
}

/// The leaf's streams that source through the hub: `VIEW` (from `REGION`) and the copies of
/// the other teams' models (each from the hub's copy).
async fn leaf_watched(js: &jetstream::Context, team: &str, hub_domain: &str) -> Vec<Watched> {
    let mut watched = vec![Watched {
        place: Place::Leaf,
        stream: view_stream(team),
        wanted: vec![Wanted {
            name: REGION.to_owned(),
            domain: hub_domain.to_owned(),
        }],
    }];
    for t in super::region_models::other_teams(js, team).await {
        let name = super::region_merge::bucket_stream(&t);
        watched.push(Watched {
            place: Place::Leaf,
            stream: name.clone(),
            wanted: vec![Wanted {
                name,
                domain: hub_domain.to_owned(),
            }],
        });
    }
    watched
}
