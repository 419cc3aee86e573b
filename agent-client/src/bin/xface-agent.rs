//! `xface-agent`: one live X-FACE agent (docs/cli.md). Parses flags
//! and runs [`xface_agent::runtime::run`]; exits 0 when its mission time is over.
//!
//! With `--gpsd HOST:PORT` the agent follows a real device's GPS instead of simulating its
//! moves, and prints the core's target as guidance (`xface_agent::runtime::gps`).
//!
//! The simulated sensor senses the world as the scenario's `[truth]` table says it is; the
//! agent decides on its belief (the nominal scenario, the survivor prior of `--prior FILE|none`,
//! absent = the shipped prior, and the sensor estimates the core calibrates and sends back).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use xface_agent::runtime::{AgentConfig, run};
use xface_protocol::scenario::AgentKind;

#[derive(Debug, Parser)]
#[command(name = "xface-agent", version, about = "One live X-FACE search agent")]
struct Cli {
    /// This agent's id (the core's token file pairs ids with tokens).
    #[arg(long)]
    id: u32,
    /// Base URL of the core, e.g. https://10.0.0.1:8080 (with --ca) or http://127.0.0.1:8080.
    #[arg(long)]
    core: String,
    /// Scenario file (the same as the core's).
    #[arg(long)]
    scenario: PathBuf,
    /// Bearer token for the write API.
    #[arg(long)]
    token: Option<String>,
    /// The mission CA of the startup kit (its ca.pem): the only certificate authority an
    /// https:// core is trusted by; required for https://.
    #[arg(long, value_name = "FILE")]
    ca: Option<PathBuf>,
    /// responder, drone or robot (default: the scenario's kind for index id-1).
    #[arg(long, value_parser = parse_kind)]
    kind: Option<AgentKind>,
    /// Start from this model (.xfm) instead of the core's global model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Survivor prior of the agent's local belief: a prior model file (.xfm), or `none` for
    /// the uniform prior (default: the shipped prior). Give the same as the core's --prior.
    #[arg(long, value_name = "FILE|none")]
    prior: Option<String>,
    /// Injected link loss probability per exchange, in [0, 1].
    #[arg(long, default_value_t = 0.0)]
    loss: f64,
    /// Wall milliseconds per tick (0 = as fast as possible; default: the scenario's tick).
    #[arg(long)]
    tick_ms: Option<u64>,
    /// The team's mission seed (the core's --seed).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Where the report queue and the summary live (default: ./xface-agent-ID).
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// Injected one-way delay per exchange, ms.
    #[arg(long, default_value_t = 0)]
    delay_ms: u64,
    /// Injected extra delay, uniform in [0, jitter] ms.
    #[arg(long, default_value_t = 0)]
    jitter_ms: u64,
    /// Decisions between model uploads (default: 1000 team steps over the team size).
    #[arg(long)]
    sync_every: Option<u64>,
    /// Exploration rate.
    #[arg(long, default_value_t = 0.02)]
    epsilon: f32,
    /// Seconds to wait for a model at start and for the queue and the last round at the end.
    #[arg(long, default_value_t = 120.0)]
    wait_s: f64,
    /// At the end: seconds the global version must stay unchanged, every agent done, before
    /// it is taken as final (longer than the core's --round-deadline-s).
    #[arg(long, default_value_t = 35.0)]
    settle_s: f64,
    /// Per-request timeout, seconds.
    #[arg(long, default_value_t = 5.0)]
    timeout_s: f64,
    /// Print the summary as JSON on stdout at the end.
    #[arg(long)]
    json: bool,
    /// Take the position from gpsd at HOST:PORT (e.g. 127.0.0.1:2947) in real time: the
    /// core's next target is printed as guidance instead of being moved to. Needs a scenario
    /// with [geo].
    #[arg(long, value_name = "HOST:PORT")]
    gpsd: Option<String>,
    /// With --gpsd: seconds after which a fix without a newer one counts as no fix.
    #[arg(long, default_value_t = 3.0)]
    gps_stale_s: f64,
}

fn parse_kind(s: &str) -> Result<AgentKind, String> {
    AgentKind::ALL
        .into_iter()
        .find(|k| k.as_str() == s)
        .ok_or_else(|| format!("unknown kind `{s}` (responder, drone, robot)"))
}

fn seconds(name: &str, v: f64) -> anyhow::Result<Duration> {
    Duration::try_from_secs_f64(v).map_err(|_| anyhow::anyhow!("--{name} {v} is not a duration"))
}

fn main() -> std::process::ExitCode {
    match run_cli() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!(
                "xface-agent: {}",
                xface_protocol::errors::one_line(e.as_ref())
            );
            std::process::ExitCode::FAILURE
        }
    }
}

fn run_cli() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let mut cfg = AgentConfig::new(cli.id, cli.core, cli.scenario);
    cfg.token = cli.token;
    cfg.ca = cli.ca;
    cfg.kind = cli.kind;
    cfg.model = cli.model;
    cfg.prior = cli.prior;
    cfg.loss = cli.loss;
    cfg.tick = cli.tick_ms.map(Duration::from_millis);
    cfg.seed = cli.seed;
    if let Some(d) = cli.data_dir {
        cfg.data_dir = d;
    }
    cfg.delay = Duration::from_millis(cli.delay_ms);
    cfg.jitter = Duration::from_millis(cli.jitter_ms);
    cfg.sync_every = cli.sync_every;
    cfg.epsilon = cli.epsilon;
    cfg.wait = seconds("wait-s", cli.wait_s)?;
    cfg.timeout = seconds("timeout-s", cli.timeout_s)?;
    cfg.settle = seconds("settle-s", cli.settle_s)?;
    cfg.gps_stale = seconds("gps-stale-s", cli.gps_stale_s)?;
    cfg.gpsd = cli.gpsd;
    let id = cfg.id;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let summary = rt
        .block_on(run(cfg))
        .with_context(|| format!("agent {id}"))?;
    if cli.json {
        println!("{}", serde_json::to_string(&summary)?);
    }
    Ok(())
}
