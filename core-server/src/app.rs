//! The application: settings to a running core (state recovered, writer running, listener
//! bound), and its orderly shutdown.

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::{mpsc, oneshot};
use xface_protocol::picture::belief::{PriorError, PriorModel};
use xface_protocol::picture::map::Map;
use xface_protocol::scenario::{Scenario, ScenarioFile};

use crate::api::auth::{RateLimiter, TokenStore};
use crate::api::context::{AppState, Limits};
use crate::api::live::{EventHub, Publisher};
use crate::metrics::Metrics;
use crate::operation::board::{Mission, MissionConfig};
use crate::operation::command::Command;
use crate::operation::federation::{FedConfig, Federation};
use crate::operation::region_sender::RegionMergeSender;
use crate::operation::state::{Core, Shared};
use crate::operation::writer::WriterConfig;
use crate::outputs::geo::GeoFrame;
use crate::settings::{PriorSource, Settings};
use crate::store::journal::Journal;

/// Why the core could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum CoreError {
    #[error("scenario: {0}")]
    Scenario(#[from] xface_protocol::scenario::ScenarioError),
    #[error("map: {0}")]
    Map(#[from] xface_protocol::picture::map::MapError),
    #[error("token file: {0}")]
    Tokens(#[from] crate::api::auth::TokenFileError),
    #[error("initial model {path}: {reason}")]
    Model { path: String, reason: String },
    #[error("prior model {path}: {reason}")]
    Prior { path: String, reason: String },
    #[error("data dir: {0}")]
    Store(#[from] crate::store::journal::StoreError),
    #[error("recovery: {0}")]
    Recover(#[from] crate::operation::state::RecoverError),
    #[error("settings: {0}")]
    Settings(#[from] crate::settings::SettingsError),
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("--cot-url needs the scenario's [geo] table: {0} has none")]
    CotNeedsGeo(String),
    #[error(transparent)]
    Tls(#[from] crate::security::tls::TlsError),
}

/// A built core: state recovered, writer running, listener bound.
pub struct Application {
    listener: TcpListener,
    /// With `--tls-cert`: connections are TLS streams.
    tls: Option<Arc<rustls::ServerConfig>>,
    router: axum::Router,
    shared: Arc<Shared>,
    tx: mpsc::Sender<Command>,
    writer: std::thread::JoinHandle<()>,
    addr: SocketAddr,
    events: Arc<EventHub>,
    scenario_name: Arc<str>,
    /// The Cursor-on-Target stream, with `--cot-url`.
    cot: Option<crate::outputs::cot::CotStream>,
    /// The tokens in force, reloaded on SIGHUP.
    tokens: Arc<TokenStore>,
    /// Map sharing with other teams, with `--team`/`--nats`.
    teams: Option<crate::teams::TeamsConfig>,
    #[cfg(unix)]
    hangup: crate::api::auth::HangupReloader,
}

impl Application {
    /// Loads the scenario and map, recovers the data dir, starts the writer, binds.
    pub async fn build(settings: Settings) -> Result<Self, CoreError> {
        settings.validate()?;
        // Before anything is opened: a bad certificate is a startup error naming the file.
        let tls = match (&settings.tls_cert, &settings.tls_key) {
            (Some(cert), Some(key)) => Some(crate::security::tls::server_config(cert, key)?),
            _ => {
                if settings.insecure_http && !settings.bind.ip().to_canonical().is_loopback() {
                    tracing::warn!(
                        bind = %settings.bind,
                        "--insecure-http: serving PLAIN HTTP off loopback; agents' tokens and \
                         scans cross the network in clear"
                    );
                }
                None
            }
        };
        let scenario = ScenarioFile::load(&settings.scenario)?.resolve_seeded(settings.seed);
        let map = Map::generate(&scenario, settings.seed)?;
        // Checked before anything is opened: a stream that cannot place the grid is a
        // startup error, not a silent no-op.
        let cot_frame = match (&settings.cot_url, &scenario.geo) {
            (None, _) => None,
            (Some(_), Some(geo)) => Some(GeoFrame::new(geo, scenario.cell_m, map.dims)),
            (Some(_), None) => {
                return Err(CoreError::CotNeedsGeo(
                    settings.scenario.display().to_string(),
                ));
            }
        };
        if settings.token_file.is_none() {
            tracing::warn!("no --token-file: writes are NOT authenticated");
        }
        let tokens = Arc::new(TokenStore::open(settings.token_file.as_deref())?);
        // Installed before anything is served: from here on a SIGHUP reloads, never kills.
        #[cfg(unix)]
        let hangup = crate::api::auth::reload_on_hangup(Arc::clone(&tokens)).map_err(|e| {
            std::io::Error::new(
                e.kind(),
                format!("cannot handle SIGHUP (token reload): {e}"),
            )
        })?;
        let initial = match &settings.model {
            Some(p) => Some(std::fs::read(p).map_err(|e| CoreError::Model {
                path: p.display().to_string(),
                reason: e.to_string(),
            })?),
            None => None,
        };
        let prior = load_prior(&settings.prior)?;
        let fed_config = FedConfig {
            quorum: settings.quorum,
            deadline_ms: (settings.round_deadline_s * 1000.0) as u64,
            max_staleness: settings.max_staleness,
            keep_models: settings.keep_models,
        };
        let mission_config = MissionConfig {
            agent_timeout_ms: (settings.agent_timeout_s * 1000.0) as u64,
            exhausted_ratio: settings.exhausted_ratio,
            sector_period_ms: (settings.sector_period_s * 1000.0) as u64,
            max_changes: settings.max_changes,
        };
        let dims = map.dims;
        let scenario_name: Arc<str> = scenario.name.as_str().into();
        let geo = scenario
            .geo
            .as_ref()
            .map(|g| Arc::new(GeoFrame::new(g, scenario.cell_m, map.dims)));
        let events = Arc::new(EventHub::new(
            geo.as_deref(),
            scenario.hours,
            scenario.expected_survivors,
        ));
        let blank = Blank {
            scenario,
            map,
            prior,
            mission_config,
            fed_config,
            initial,
            model_path: settings
                .model
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_default(),
        };
        let (journal, core, restored) = blank.recover(&settings.data_dir)?;
        tracing::info!(
            records = restored,
            agents = core.mission.agents().len(),
            reports = core.mission.reports_total(),
            model_version = ?core.fed.version(),
            "state recovered"
        );
        let metrics = Metrics::new();
        metrics
            .agents_active
            .set(core.mission.active_count() as i64);
        let durable = core.mission.version();
        let shared = Shared::new(core, metrics);
        shared.mark_durable(durable);
        let (tx, rx) = mpsc::channel(4096);
        let data_dir = settings.data_dir.clone();
        let rebuild: crate::operation::writer::Rebuild = Box::new(move || {
            let (mut journal, core, _) = blank.recover(&data_dir).map_err(|e| e.to_string())?;
            journal.probe().map_err(|e| e.to_string())?;
            Ok((journal, core))
        });
        let writer = crate::operation::writer::spawn(
            Arc::clone(&shared),
            journal,
            rebuild,
            rx,
            WriterConfig {
                snapshot_every: settings.snapshot_every,
            },
        )?;
        let cot = match (settings.cot_url.clone(), cot_frame) {
            (Some(target), Some(frame)) => {
                tracing::info!(target = %target, "streaming Cursor-on-Target");
                Some(crate::outputs::cot::spawn(
                    target,
                    Arc::clone(&shared),
                    frame,
                    Arc::clone(&scenario_name),
                    // validate() keeps the period in (0, 3600] s, so this never falls back.
                    Duration::try_from_secs_f64(settings.cot_period_s)
                        .unwrap_or(Duration::from_secs(2)),
                ))
            }
            _ => None,
        };
        let state = AppState {
            shared: Arc::clone(&shared),
            tx: tx.clone(),
            // Open only without a token file: one that lists nobody refuses every write.
            open: settings.token_file.is_none(),
            tokens: Arc::clone(&tokens),
            protect_reads: settings.protect_reads,
            tls: tls.is_some(),
            limiter: Arc::new(RateLimiter::new(settings.rate_per_s, settings.rate_burst)),
            dims,
            scenario_name: Arc::clone(&scenario_name),
            events: Arc::clone(&events),
            geo,
        };
        let router = crate::api::router::app(
            state,
            Limits {
                json_bytes: settings.max_json_bytes,
                upload_bytes: settings.max_upload_bytes,
                timeout: Duration::from_secs_f64(settings.request_timeout_s),
            },
        );
        let listener = TcpListener::bind(settings.bind).await?;
        let addr = listener.local_addr()?;
        Ok(Self {
            listener,
            tls,
            router,
            shared,
            tx,
            writer,
            addr,
            events,
            scenario_name,
            cot,
            tokens,
            teams: settings.teams.clone(),
            #[cfg(unix)]
            hangup,
        })
    }

    /// The tokens in force; [`TokenStore::reload`] is what SIGHUP calls.
    pub fn tokens(&self) -> Arc<TokenStore> {
        Arc::clone(&self.tokens)
    }

    /// Serves HTTPS.
    pub fn tls(&self) -> bool {
        self.tls.is_some()
    }

    /// The bound address (port 0 resolved).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    pub fn shared(&self) -> Arc<Shared> {
        Arc::clone(&self.shared)
    }

    /// Serves until `shutdown` resolves, then drains requests, writes a final snapshot and
    /// stops the writer.
    pub async fn run_until(
        self,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> Result<(), CoreError> {
        let ticker_tx = self.tx.clone();
        let ticker = tokio::spawn(async move {
            let mut every = tokio::time::interval(Duration::from_millis(200));
            every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            loop {
                every.tick().await;
                if ticker_tx.is_closed() {
                    break;
                }
                let _ = ticker_tx.try_send(Command::Tick);
            }
        });
        let publisher = tokio::spawn(
            Publisher::new(
                Arc::clone(&self.events),
                Arc::clone(&self.shared),
                self.scenario_name,
            )
            .run(),
        );
        let sharing = self.teams.map(|cfg| {
            crate::teams::spawn(
                Arc::clone(&self.shared),
                cfg,
                RegionMergeSender::new(self.tx.clone()),
            )
        });
        #[cfg(unix)]
        let reloader = self.hangup.spawn();
        let hub = Arc::clone(&self.events);
        let shutdown = async move {
            shutdown.await;
            // Live streams never end by themselves: end them, or the drain waits forever.
            hub.close();
        };
        let served = match self.tls {
            None => {
                axum::serve(self.listener, self.router)
                    .with_graceful_shutdown(shutdown)
                    .await
            }
            Some(config) => match crate::security::tls::TlsListener::new(self.listener, config) {
                Ok(listener) => {
                    axum::serve(listener, self.router)
                        .with_graceful_shutdown(shutdown)
                        .await
                }
                Err(e) => Err(e),
            },
        };
        ticker.abort();
        publisher.abort();
        if let Some(s) = sharing {
            s.abort();
        }
        #[cfg(unix)]
        reloader.abort();
        drop(self.cot);
        let (done_tx, done_rx) = oneshot::channel();
        if self
            .tx
            .send(Command::Shutdown { done: done_tx })
            .await
            .is_ok()
        {
            let _ = done_rx.await;
        }
        drop(self.tx);
        let writer = self.writer;
        let _ = tokio::task::spawn_blocking(move || writer.join()).await;
        tracing::info!("xface-core stopped; state flushed");
        served.map_err(CoreError::Io)
    }
}

/// Reads the survivor prior model (`--prior`); the uniform one for `none`.
/// What a blank core is made of. The state is recovered from it at start and again, in
/// process, after a failed journal write ([`writer`]).
struct Blank {
    scenario: Scenario,
    map: Map,
    prior: PriorModel,
    mission_config: MissionConfig,
    fed_config: FedConfig,
    initial: Option<Vec<u8>>,
    /// `--model`, for the error naming it.
    model_path: String,
}

impl Blank {
    /// Opens the journal in `dir` and rebuilds the state it holds: the newest snapshot, then
    /// every entry after it. Also returns how many entries were replayed.
    fn recover(&self, dir: &std::path::Path) -> Result<(Journal, Core, usize), CoreError> {
        let fed = Federation::new(self.fed_config.clone(), self.initial.clone()).map_err(|e| {
            CoreError::Model {
                path: self.model_path.clone(),
                reason: e.to_string(),
            }
        })?;
        let mut core = Core {
            mission: Mission::new(
                self.scenario.clone(),
                self.map.clone(),
                &self.prior,
                self.mission_config.clone(),
            ),
            fed,
        };
        let (journal, recovered) = Journal::open(dir)?;
        let restored = recovered.records.len();
        if let Some((lsn, payload)) = &recovered.snapshot {
            core.restore(payload)?;
            tracing::info!(lsn, "snapshot restored");
            // A region prior (`--nats`) replaces the anchor on purpose.
            if core.mission.region_prior().is_none()
                && core.mission.belief().prior_model().1 != &self.prior
            {
                tracing::warn!(
                    "the snapshot's belief started from another prior model than --prior; \
                     it is kept (the prior applies to a new data dir)"
                );
            }
        }
        for record in recovered.records {
            core.replay(record)?;
        }
        core.mission.reallocate(crate::operation::state::now_ms());
        Ok((journal, core, restored))
    }
}

fn load_prior(source: &PriorSource) -> Result<PriorModel, CoreError> {
    let path = match source {
        PriorSource::Uniform => {
            tracing::info!("survivor prior: uniform (no --prior file)");
            return Ok(PriorModel::default());
        }
        PriorSource::File(p) => p,
    };
    let err = |reason: String| CoreError::Prior {
        path: path.display().to_string(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    let model = PriorModel::from_bytes(&bytes).map_err(|e| {
        err(match e {
            PriorError::Decode(d) => d.to_string(),
            PriorError::Layout(l) => l,
        })
    })?;
    tracing::info!(path = %path.display(), version = model.version, "survivor prior loaded");
    Ok(model)
}

/// Resolves on SIGINT (ctrl-c) or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => tracing::info!("SIGINT: shutting down"),
        () = term => tracing::info!("SIGTERM: shutting down"),
    }
}

/// Human-readable logs by default, JSON lines with `json`; `RUST_LOG` filters (default
/// `info`).
pub fn init_tracing(json: bool) {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt().with_env_filter(filter);
    let _ = if json {
        builder.json().try_init()
    } else {
        builder.try_init()
    };
}
