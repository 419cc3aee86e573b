//! Recovery of the JetStream sources that run through the hub: a pure policy, a seam for the
//! NATS calls, and the watchdog that joins them.
//!
//! After the hub (or a leaf) restarts, nats-server sets a stalled source up again only after
//! its own retry back-off (10 s x failures, up to 2 min), so the teams task restarts such a
//! source itself. This module decides when, and proves the decision deterministically:
//!
//! - **[`Policy`]** is pure: it holds per-source state (consecutive failed recoveries, the last
//!   attempt, since when the source is healthy) and every call takes the time as an argument
//!   (a [`tokio::time::Instant`], so a paused tokio clock drives it in tests). A source seen
//!   silent is restarted at once; if it is still not healthy when the next attempt is due the
//!   attempt counts as failed, and only consecutive failed recoveries lengthen the wait
//!   ([`PolicyConfig::base`] doubling up to [`PolicyConfig::cap`], with jitter from an
//!   explicit seed so that two cores do not retry in step). A source healthy for
//!   [`PolicyConfig::healthy_reset`] starts from the base again, and a hub-back event starts a
//!   new incident ([`Policy::new_incident`]): no escalated wait is carried over into it. A
//!   restart counts only once it was applied ([`Policy::applied`]), and is confirmed by the
//!   next healthy look. While the link is cut nothing is restarted and nothing escalates.
//! - **[`SourceControl`]** is the seam for the NATS calls (list a stream's sources, restart
//!   some, add a missing one); [`NatsControl`] is the async-nats implementation, the tests use
//!   a scripted fake.
//! - **[`Watchdog`]** compares, at every look, the sources each watched stream should have
//!   ([`Watched`]) with those it has: a missing one is added back (a restart whose second
//!   update failed leaves one missing), a silent one restarted when the policy says so. It
//!   counts what it did in [`RecoveryCounters`], which it logs whenever they change.

use std::collections::BTreeMap;
use std::future::Future;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use async_nats::jetstream::{self, stream};
use tokio::time::Instant;

/// A source whose last sign of life (a message or the server's heartbeat, about every
/// second) is older than this, or that was never active, is stalled.
pub const SOURCE_SILENT: Duration = Duration::from_secs(3);
/// The longest one NATS call of the watchdog may take. The teams task waits for it (its loop
/// folds, publishes and checks in turn), and a request to a hub that went away mid-call would
/// otherwise wait out the client's 5 s per request (a hub-back restart of several streams
/// stalled the task for 10 s): a call not answered in time means the hub is away, and its
/// return starts a new incident.
pub const CALL_TIMEOUT: Duration = Duration::from_secs(3);

/// Where a stream lives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Place {
    /// The core's own leaf node (local requests).
    Leaf,
    /// The hub, across the radio link.
    Hub,
}

/// One source of one stream.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct SourceKey {
    pub place: Place,
    pub stream: String,
    pub source: String,
}

/// A source a stream should have: the stream `name` in JetStream domain `domain`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Wanted {
    pub name: String,
    pub domain: String,
}

/// A stream to watch and the sources it should have.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Watched {
    pub place: Place,
    pub stream: String,
    pub wanted: Vec<Wanted>,
}

/// One configured source of a stream as the server reports it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ObservedSource {
    pub name: String,
    /// Time since its last sign of life; `None` if it was never active (not set up).
    pub active: Option<Duration>,
}

/// What one look found of a wanted source.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Health {
    Healthy,
    /// Configured, but silent for [`SOURCE_SILENT`] or never active.
    Silent,
    /// Not in the stream's configuration.
    Missing,
}

/// A wanted source as one look found it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Observation {
    pub key: SourceKey,
    pub wanted: Wanted,
    pub health: Health,
}

/// What the policy says about one observation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Decision {
    /// Healthy; nothing to do.
    Healthy,
    /// Healthy for the first time since an applied restart: that restart took.
    Confirmed,
    /// Silent, but first seen less than [`PolicyConfig::grace`] ago (a new source is silent
    /// until the server sets it up).
    Grace,
    /// Silent or missing, but the last attempt was less than the back-off ago.
    HeldBack { until: Instant },
    /// Restart it now (remove and add back).
    Restart,
    /// Add it back now.
    ReAdd,
    /// The link to the hub is cut: a restart now cannot take, and is no failure of one.
    LinkDown,
}

/// The policy's constants.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PolicyConfig {
    /// The wait after an attempt before the next one while no attempt failed yet; it doubles
    /// with each consecutive failed recovery. Short: a restart that did not take (the hub's
    /// side of the link still coming up) is best tried again soon.
    pub base: Duration,
    /// The longest wait between two attempts.
    pub cap: Duration,
    /// How long a source must stay healthy before its failures are forgotten.
    pub healthy_reset: Duration,
    /// How long a silent source first seen is left to the server.
    pub grace: Duration,
    /// Each wait is lengthened by up to this fraction, from the seed.
    pub jitter: f64,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            base: Duration::from_secs(2),
            cap: Duration::from_secs(16),
            healthy_reset: Duration::from_secs(10),
            grace: SOURCE_SILENT,
            jitter: 0.2,
        }
    }
}

/// One source's recovery state.
#[derive(Clone, Debug)]
struct SourceState {
    first_seen: Instant,
    /// Consecutive recoveries that did not take.
    failures: u32,
    last_attempt: Option<Instant>,
    /// The last attempt was applied and no healthy look followed it yet.
    unconfirmed: bool,
    healthy_since: Option<Instant>,
}

/// When to restart which source: a pure function of what was observed and when (see the
/// module's overview). Nothing in it reads a clock or draws a random number on its own.
#[derive(Clone, Debug)]
pub struct Policy {
    config: PolicyConfig,
    seed: u64,
    states: BTreeMap<SourceKey, SourceState>,
}

impl Policy {
    pub fn new(config: PolicyConfig, seed: u64) -> Self {
        Self {
            config,
            seed,
            states: BTreeMap::new(),
        }
    }

    fn state(&mut self, key: &SourceKey, now: Instant) -> &mut SourceState {
        self.states
            .entry(key.clone())
            .or_insert_with(|| SourceState {
                first_seen: now,
                failures: 0,
                last_attempt: None,
                unconfirmed: false,
                healthy_since: None,
            })
    }

    /// The wait after an attempt made with `failures` consecutive failed recoveries behind
    /// it: `base * 2^failures`, jittered, at most `cap`.
    pub fn backoff(&self, key: &SourceKey, failures: u32) -> Duration {
        let doubled = self
            .config
            .base
            .saturating_mul(1u32 << failures.min(16))
            .min(self.config.cap);
        let fraction = unit(mix(self.seed ^ fnv(key) ^ u64::from(failures)));
        doubled
            .mul_f64(1.0 + self.config.jitter * fraction)
            .min(self.config.cap)
    }

    /// Consecutive failed recoveries of a source.
    pub fn failures(&self, key: &SourceKey) -> u32 {
        self.states.get(key).map_or(0, |s| s.failures)
    }

    /// Whether a restart was applied and not yet seen to take, or failed recoveries are not
    /// yet forgotten: the caller then looks more often.
    pub fn recovering(&self) -> bool {
        self.states
            .values()
            .any(|s| s.unconfirmed || s.failures > 0)
    }

    /// Judges one look at a source at `now`; `link_up`: the hub answered this check.
    pub fn observe(
        &mut self,
        key: &SourceKey,
        health: Health,
        link_up: bool,
        now: Instant,
    ) -> Decision {
        let config = self.config;
        let state = self.state(key, now).clone();
        let mut next = state.clone();
        let decision = match health {
            Health::Healthy => {
                let since = *next.healthy_since.get_or_insert(now);
                if now.duration_since(since) >= config.healthy_reset {
                    next.failures = 0;
                }
                if next.unconfirmed {
                    next.unconfirmed = false;
                    Decision::Confirmed
                } else {
                    Decision::Healthy
                }
            }
            _ if !link_up => {
                next.healthy_since = None;
                Decision::LinkDown
            }
            Health::Silent | Health::Missing => {
                next.healthy_since = None;
                let due = state
                    .last_attempt
                    .map(|at| at + self.backoff(key, state.failures));
                match due {
                    Some(until) if now < until => Decision::HeldBack { until },
                    None if health == Health::Silent
                        && now.duration_since(state.first_seen) < config.grace =>
                    {
                        Decision::Grace
                    }
                    _ => {
                        // The last attempt's wait is over and the source never looked
                        // healthy since: that recovery failed.
                        if next.unconfirmed {
                            next.unconfirmed = false;
                            next.failures += 1;
                        }
                        if health == Health::Missing {
                            Decision::ReAdd
                        } else {
                            Decision::Restart
                        }
                    }
                }
            }
        };
        self.states.insert(key.clone(), next);
        decision
    }

    /// A restart (or re-add) of `key` was applied at `now`: the next attempt waits out the
    /// back-off, and the next healthy look confirms it.
    pub fn applied(&mut self, key: &SourceKey, now: Instant) {
        let state = self.state(key, now);
        state.last_attempt = Some(now);
        state.unconfirmed = true;
    }

    /// An attempt at `now` could not be applied (a NATS call failed): a failed recovery.
    pub fn failed(&mut self, key: &SourceKey, now: Instant) {
        let state = self.state(key, now);
        state.last_attempt = Some(now);
        state.unconfirmed = false;
        state.failures += 1;
    }

    /// The hub came back: what went before was another outage, so every source starts from
    /// the base wait with its attempts forgotten.
    pub fn new_incident(&mut self) {
        for state in self.states.values_mut() {
            state.failures = 0;
            state.last_attempt = None;
            state.unconfirmed = false;
            state.healthy_since = None;
        }
    }
}

/// SplitMix64's finaliser: a well-mixed u64 from any input.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A u64 as a fraction in [0, 1).
fn unit(z: u64) -> f64 {
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// FNV-1a of a key: stable across builds and platforms, unlike the std hasher's contract.
fn fnv(key: &SourceKey) -> u64 {
    let place = [key.place as u8];
    let parts: [&[u8]; 4] = [&place, key.stream.as_bytes(), b"\0", key.source.as_bytes()];
    parts
        .iter()
        .flat_map(|p| p.iter())
        .fold(0xcbf2_9ce4_8422_2325, |h, &b| {
            (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
        })
}

/// A seed from a team id (each team its own, so that two cores do not retry in step).
pub fn seed_of(team: &str) -> u64 {
    mix(fnv(&SourceKey {
        place: Place::Leaf,
        stream: team.to_owned(),
        source: String::new(),
    }))
}

/// Why a NATS call of the watchdog did not do its part.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    #[error("stream {0} not found")]
    NotFound(String),
    #[error("stream {stream}: {error}")]
    Request { stream: String, error: String },
    #[error("stream {stream}: update refused: {error}")]
    Update { stream: String, error: String },
    /// The sources were removed but could not be added back (the next look re-adds them).
    #[error("stream {0}: sources removed but not added back")]
    LeftWithout(String),
    #[error("stream {stream}: no source {source_name}")]
    NotConfigured { stream: String, source_name: String },
    /// No answer within [`CALL_TIMEOUT`], or no JetStream to answer.
    #[error("stream {0}: no answer")]
    Unreachable(String),
}

impl ControlError {
    /// Whether the server did not answer (the hub is away; not a failed recovery).
    pub fn unreachable(&self) -> bool {
        matches!(self, Self::Request { .. } | Self::Unreachable(_))
    }
}

/// Which sources of a stream to restart.
#[derive(Clone, Copy, Debug)]
pub enum Which<'a> {
    These(&'a [String]),
    All,
}

impl Which<'_> {
    fn picks(&self, name: &str) -> bool {
        match self {
            Which::These(names) => names.iter().any(|n| n == name),
            Which::All => true,
        }
    }
}

/// The NATS calls the watchdog makes.
pub trait SourceControl {
    /// The configured sources of `stream` with their activity.
    fn sources(
        &self,
        place: Place,
        stream: &str,
    ) -> impl Future<Output = Result<Vec<ObservedSource>, ControlError>> + Send;

    /// Removes the picked sources and adds them back (the server then sets them up at once,
    /// each resuming after the last message the stream holds from it). `Ok` only if both
    /// updates were applied and the picked sources are configured again.
    fn restart(
        &self,
        place: Place,
        stream: &str,
        which: Which<'_>,
    ) -> impl Future<Output = Result<(), ControlError>> + Send;

    /// Adds a missing source.
    fn add(
        &self,
        place: Place,
        stream: &str,
        source: &Wanted,
    ) -> impl Future<Output = Result<(), ControlError>> + Send;
}

/// A source of stream `name` in JetStream domain `domain` (through `external`, not the
/// `domain` field: nats-server 2.15.1 refuses the field as async-nats 0.53 sends it).
pub fn source_in(name: &str, domain: &str) -> stream::Source {
    stream::Source {
        name: name.to_owned(),
        external: Some(stream::External {
            api_prefix: format!("$JS.{domain}.API"),
            delivery_prefix: None,
        }),
        ..Default::default()
    }
}

/// [`SourceControl`] over async-nats: the leaf's JetStream context and the hub's.
pub struct NatsControl<'a> {
    pub leaf: &'a jetstream::Context,
    pub hub: &'a jetstream::Context,
}

impl NatsControl<'_> {
    fn ctx(&self, place: Place) -> &jetstream::Context {
        match place {
            Place::Leaf => self.leaf,
            Place::Hub => self.hub,
        }
    }

    async fn info(&self, place: Place, name: &str) -> Result<stream::Info, ControlError> {
        match self.ctx(place).get_stream(name).await {
            Ok(s) => Ok(s.cached_info().clone()),
            Err(e)
                if matches!(
                    e.kind(),
                    jetstream::context::GetStreamErrorKind::JetStream(_)
                ) =>
            {
                Err(ControlError::NotFound(name.to_owned()))
            }
            Err(e) => Err(ControlError::Request {
                stream: name.to_owned(),
                error: e.to_string(),
            }),
        }
    }

    async fn update(
        &self,
        place: Place,
        config: stream::Config,
    ) -> Result<stream::Info, ControlError> {
        let name = config.name.clone();
        self.ctx(place).update_stream(config).await.map_err(|e| {
            use jetstream::context::CreateStreamErrorKind as Kind;
            match e.kind() {
                Kind::TimedOut | Kind::JetStreamUnavailable => ControlError::Unreachable(name),
                _ => ControlError::Update {
                    stream: name,
                    error: e.to_string(),
                },
            }
        })
    }

    /// `call`, given up on after [`CALL_TIMEOUT`].
    async fn bounded<T>(
        stream: &str,
        call: impl Future<Output = Result<T, ControlError>>,
    ) -> Result<T, ControlError> {
        tokio::time::timeout(CALL_TIMEOUT, call)
            .await
            .unwrap_or_else(|_| Err(ControlError::Unreachable(stream.to_owned())))
    }

    async fn restart_now(
        &self,
        place: Place,
        name: &str,
        which: Which<'_>,
    ) -> Result<(), ControlError> {
        let info = self.info(place, name).await?;
        let mut config = info.config;
        let all = config.sources.take().unwrap_or_default();
        let picked: Vec<String> = all
            .iter()
            .filter(|s| which.picks(&s.name))
            .map(|s| s.name.clone())
            .collect();
        if picked.is_empty() {
            return Err(ControlError::NotConfigured {
                stream: name.to_owned(),
                source_name: format!("{which:?}"),
            });
        }
        config.sources = Some(
            all.iter()
                .filter(|s| !which.picks(&s.name))
                .cloned()
                .collect(),
        );
        // A stream briefly left without sources takes its own name as its subject (the
        // server's default), which no core may publish to; the second update keeps it.
        let info = self.update(place, config).await?;
        let mut config = info.config;
        config.sources = Some(all);
        let info = self
            .update(place, config)
            .await
            .map_err(|_| ControlError::LeftWithout(name.to_owned()))?;
        let back = info.config.sources.unwrap_or_default();
        if picked.iter().all(|p| back.iter().any(|s| &s.name == p)) {
            Ok(())
        } else {
            Err(ControlError::LeftWithout(name.to_owned()))
        }
    }

    async fn add_now(&self, place: Place, name: &str, source: &Wanted) -> Result<(), ControlError> {
        let info = self.info(place, name).await?;
        let mut config = info.config;
        let sources = config.sources.get_or_insert_with(Vec::new);
        if !sources.iter().any(|s| s.name == source.name) {
            sources.push(source_in(&source.name, &source.domain));
            self.update(place, config).await?;
        }
        Ok(())
    }
}

/// The sources of `info`'s configuration, with the activity its state reports.
pub fn observed(info: &stream::Info) -> Vec<ObservedSource> {
    let configured = info.config.sources.as_deref().unwrap_or_default();
    configured
        .iter()
        .map(|c| ObservedSource {
            name: c.name.clone(),
            active: info
                .sources
                .iter()
                .find(|s| s.name == c.name)
                .and_then(|s| s.active),
        })
        .collect()
}

impl SourceControl for NatsControl<'_> {
    async fn sources(
        &self,
        place: Place,
        stream: &str,
    ) -> Result<Vec<ObservedSource>, ControlError> {
        let info = Self::bounded(stream, self.info(place, stream)).await?;
        Ok(observed(&info))
    }

    async fn restart(
        &self,
        place: Place,
        name: &str,
        which: Which<'_>,
    ) -> Result<(), ControlError> {
        // Cut short, the sources may be left out: the next look adds them back.
        Self::bounded(name, self.restart_now(place, name, which)).await
    }

    async fn add(&self, place: Place, name: &str, source: &Wanted) -> Result<(), ControlError> {
        Self::bounded(name, self.add_now(place, name, source)).await
    }
}

/// What the watchdog did, since the core started (`/status` has no room for them; the
/// watchdog logs them, see [`Watchdog`]).
#[derive(Debug, Default)]
pub struct RecoveryCounters {
    /// Restarts applied (both updates accepted, the sources configured again).
    pub restarts_applied: AtomicU64,
    /// Applied restarts and re-adds seen to take (the source healthy at a later look).
    pub restarts_confirmed: AtomicU64,
    /// Attempts that could not be applied, and applied ones that did not take.
    pub restarts_failed: AtomicU64,
    /// Looks at a stalled source that waited out the back-off instead of restarting it.
    pub restarts_held_back: AtomicU64,
    /// Missing sources added back.
    pub sources_recreated: AtomicU64,
    /// Returns of the hub acted on (each starts a new incident).
    pub incidents: AtomicU64,
}

/// A copy of [`RecoveryCounters`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CounterValues {
    pub restarts_applied: u64,
    pub restarts_confirmed: u64,
    pub restarts_failed: u64,
    pub restarts_held_back: u64,
    pub sources_recreated: u64,
    pub incidents: u64,
}

impl RecoveryCounters {
    pub fn values(&self) -> CounterValues {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        CounterValues {
            restarts_applied: get(&self.restarts_applied),
            restarts_confirmed: get(&self.restarts_confirmed),
            restarts_failed: get(&self.restarts_failed),
            restarts_held_back: get(&self.restarts_held_back),
            sources_recreated: get(&self.sources_recreated),
            incidents: get(&self.incidents),
        }
    }
}

fn bump(counter: &AtomicU64) {
    counter.fetch_add(1, Ordering::Relaxed);
}

/// What one [`Watchdog::act`] did.
#[derive(Debug)]
pub struct Pass {
    pub decided: Vec<(SourceKey, Decision)>,
    /// A call found the server not answering: the hub is away.
    pub unreachable: bool,
}

/// The policy applied through a [`SourceControl`]; see the module's overview.
#[derive(Debug)]
pub struct Watchdog {
    policy: Policy,
    /// The counters as last logged.
    logged: CounterValues,
}

impl Watchdog {
    pub fn new(config: PolicyConfig, seed: u64) -> Self {
        Self {
            policy: Policy::new(config, seed),
            logged: CounterValues::default(),
        }
    }

    pub fn policy(&self) -> &Policy {
        &self.policy
    }

    /// Compares what `watched` should have with what the server reports (`actual`: the
    /// configured sources).
    pub fn judge(watched: &Watched, actual: &[ObservedSource]) -> Vec<Observation> {
        watched
            .wanted
            .iter()
            .map(|w| {
                let health = match actual.iter().find(|a| a.name == w.name) {
                    None => Health::Missing,
                    Some(a) if a.active.is_none_or(|t| t >= SOURCE_SILENT) => Health::Silent,
                    Some(_) => Health::Healthy,
                };
                Observation {
                    key: SourceKey {
                        place: watched.place,
                        stream: watched.stream.clone(),
                        source: w.name.clone(),
                    },
                    wanted: w.clone(),
                    health,
                }
            })
            .collect()
    }

    /// Looks at every watched stream; one the server cannot show (not created yet,
    /// unreachable) is left out.
    pub async fn observe<C: SourceControl>(
        &self,
        ctl: &C,
        watched: &[Watched],
    ) -> Vec<Observation> {
        let mut out = Vec::new();
        for w in watched {
            match ctl.sources(w.place, &w.stream).await {
                Ok(actual) => out.extend(Self::judge(w, &actual)),
                Err(e) => tracing::debug!(error = %e, "cannot look at a watched stream"),
            }
        }
        out
    }

    /// Acts on one check's observations at `now`: restarts or re-adds what the policy says,
    /// records each attempt as applied or failed. `link_up`: the hub answered this check.
    /// A call the server does not answer ends the attempts: the rest count as link down.
    pub async fn act<C: SourceControl>(
        &mut self,
        ctl: &C,
        observations: &[Observation],
        link_up: bool,
        now: Instant,
        counters: &RecoveryCounters,
    ) -> Pass {
        let mut pass = Pass {
            decided: Vec::new(),
            unreachable: false,
        };
        for o in observations {
            let before = self.policy.failures(&o.key);
            let reachable = link_up && !pass.unreachable;
            let decision = self.policy.observe(&o.key, o.health, reachable, now);
            match decision {
                Decision::Confirmed => bump(&counters.restarts_confirmed),
                Decision::HeldBack { .. } => bump(&counters.restarts_held_back),
                Decision::Restart | Decision::ReAdd => {
                    if self.policy.failures(&o.key) > before {
                        // The attempt before this one was applied but did not take.
                        bump(&counters.restarts_failed);
                    }
                    let name = std::slice::from_ref(&o.key.source);
                    let result = if decision == Decision::ReAdd {
                        ctl.add(o.key.place, &o.key.stream, &o.wanted).await
                    } else {
                        ctl.restart(o.key.place, &o.key.stream, Which::These(name))
                            .await
                    };
                    pass.unreachable |=
                        self.record(&o.key, decision, result.as_ref().err(), now, counters);
                }
                Decision::Healthy | Decision::Grace | Decision::LinkDown => {}
            }
            pass.decided.push((o.key.clone(), decision));
        }
        self.log(counters);
        pass
    }

    /// The hub came back at `now`: a new incident, and every watched source restarted at
    /// once (those of `everyone` too, every source of those streams: after a hub restart the
    /// cores that did not see it go would otherwise find their own only at their next check).
    /// `false` if the server stopped answering: the rest waits for the hub's next return.
    pub async fn hub_back<C: SourceControl>(
        &mut self,
        ctl: &C,
        watched: &[Watched],
        everyone: &[(Place, String)],
        now: Instant,
        counters: &RecoveryCounters,
    ) -> bool {
        self.policy.new_incident();
        bump(&counters.incidents);
        let mut unreachable = false;
        for w in watched {
            if unreachable {
                break;
            }
            let all = everyone
                .iter()
                .any(|(p, s)| *p == w.place && *s == w.stream);
            let names: Vec<String> = w.wanted.iter().map(|s| s.name.clone()).collect();
            let which = if all {
                Which::All
            } else {
                Which::These(&names)
            };
            let result = ctl.restart(w.place, &w.stream, which).await;
            for name in names {
                let key = SourceKey {
                    place: w.place,
                    stream: w.stream.clone(),
                    source: name,
                };
                unreachable |= self.record(
                    &key,
                    Decision::Restart,
                    result.as_ref().err(),
                    now,
                    counters,
                );
            }
        }
        self.log(counters);
        !unreachable
    }

    fn record(
        &mut self,
        key: &SourceKey,
        decision: Decision,
        error: Option<&ControlError>,
        now: Instant,
        counters: &RecoveryCounters,
    ) -> bool {
        match error {
            None => {
                self.policy.applied(key, now);
                bump(if decision == Decision::ReAdd {
                    &counters.sources_recreated
                } else {
                    &counters.restarts_applied
                });
                tracing::info!(place = ?key.place, stream = %key.stream, source = %key.source,
                    action = ?decision, failures = self.policy.failures(key), "source recovery applied");
            }
            Some(e) if e.unreachable() => {
                // The hub (or the link) went away: no failed recovery; its return starts a
                // new incident.
                tracing::info!(place = ?key.place, stream = %key.stream, error = %e,
                    "no answer; the recovery waits for the hub's return");
                return true;
            }
            Some(ControlError::NotFound(_)) => {
                // Not created yet (the task creates it): nothing to recover, and a failure
                // recorded for a stream no look finds would never be forgotten.
                tracing::debug!(place = ?key.place, stream = %key.stream, "no stream to recover yet");
            }
            Some(e) => {
                self.policy.failed(key, now);
                bump(&counters.restarts_failed);
                tracing::warn!(place = ?key.place, stream = %key.stream, source = %key.source,
                    action = ?decision, error = %e, "source recovery not applied");
            }
        }
        false
    }

    /// Logs the counters when they changed (the end-to-end test reads them from the log).
    fn log(&mut self, counters: &RecoveryCounters) {
        let v = counters.values();
        if v != self.logged {
            self.logged = v;
            tracing::info!(
                restarts_applied = v.restarts_applied,
                restarts_confirmed = v.restarts_confirmed,
                restarts_failed = v.restarts_failed,
                restarts_held_back = v.restarts_held_back,
                sources_recreated = v.sources_recreated,
                incidents = v.incidents,
                "recovery counters"
            );
        }
    }
}

/// Unit tests under tokio's paused clock, against a scripted [`SourceControl`].
#[cfg(test)]
mod tests;
