//! Load benchmark of `xface-core`.
//!
//! `cargo run --release -p xface-core --example loadgen -- --help`
//!
//! 1. Report throughput: N concurrent clients (default 64, one agent id each) post reports
//!    (each with two scans, or see `--scan-every` and `--known`) to
//!    a real core (journal on, durable acks) for S seconds; the same load loop then hits a bare
//!    axum handler returning a small fixed JSON, in the same process and runtime. Prints
//!    requests/s, p50, p99 of both and the ratio.
//! 2. Round latency: 8 agents upload a ~100k-parameter model; time from sending the last
//!    upload to `GET /v1/model` serving the new version (median of 5 rounds).
//! 3. With `--core-bin`, resident memory of the real daemon on a 40x40 mission with 8 agents.
//! 4. `--only viewers --viewers 50`: the report throughput without and with that many live
//!    viewers on `/v1/events`, and the latency from a probe report's durable answer to its
//!    `cells` delta reaching a viewer (p50, p95), under the same load.

#![allow(clippy::unwrap_used, clippy::print_stdout)]

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::routing::post;
use axum::{Json, Router};
use serde_json::json;
use xface_core::Application;
use xface_core::settings::Settings;
use xface_protocol::aggregate::ReliabilityInputs;
use xface_protocol::envelope::{UploadEnvelope, idempotency_key};
use xface_protocol::model::{ModelMeta, QuantModel};
use xface_protocol::params::{DuelingSpec, ParamSet};
use xface_protocol::wire::MODEL_VERSION_HEADER;

const SCENARIO: &str = r#"
name = "bench40"
width = 40
height = 40
hours = 6.0
survivors = 30
detection_prob = 0.7
scan_requirement = 3
scan_range = 2
obstacle_ratio = 0.2
base = [0, 0]
[agents]
responder = 8
"#;

#[derive(clap::Parser, Debug)]
#[command(about = "Load benchmark of xface-core: report throughput, round latency, memory")]
struct Args {
    /// Seconds of load per measured run.
    #[arg(long, default_value_t = 5.0)]
    secs: f64,
    /// Concurrent clients, one agent id each.
    #[arg(long, default_value_t = 64)]
    clients: u32,
    /// Parent folder of the temporary data dirs (default: the system temp dir).
    #[arg(long)]
    data_dir: Option<std::path::PathBuf>,
    /// Also measure the resident memory of this `xface-core` binary.
    #[arg(long)]
    core_bin: Option<std::path::PathBuf>,
    /// One report in this many carries scans (a completed scan: the core chooses a new
    /// target); the others are moves. 1: every report (the worst case).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    scan_every: u64,
    /// Claim to know every change (the answers carry no `changes` list).
    #[arg(long)]
    known: bool,
    /// Which throughput runs to make (`bare` or `core` alone for profiling); `both` also
    /// measures the round latency.
    #[arg(long, value_enum, default_value_t = Only::Both)]
    only: Only,
    /// Live viewers for `--only viewers`.
    #[arg(long, default_value_t = 50)]
    viewers: u32,
    /// Share the measured core's map over this NATS leaf (as team `load`): the report path's
    /// cost with sharing on (issue 13).
    #[arg(long, value_name = "URL")]
    nats: Option<String>,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq)]
enum Only {
    Both,
    Bare,
    Core,
    /// Throughput without and with live viewers, and the event latency.
    Viewers,
}

/// The shape of every client's reports.
#[derive(Clone, Copy)]
struct Shape {
    scan_every: u64,
    known: bool,
}

fn pct(sorted: &[Duration], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i].as_secs_f64() * 1e3
}

struct Run {
    rps: f64,
    p50_ms: f64,
    p99_ms: f64,
    n: usize,
}

/// The load loop: `clients` tasks, each posting `body(id, seq)` to `url(id)` for `secs`.
async fn load(
    client: &reqwest::Client,
    base: SocketAddr,
    clients: u32,
    secs: f64,
    path: fn(u32) -> String,
    shape: Shape,
) -> Run {
    let stop = Instant::now() + Duration::from_secs_f64(secs);
    let mut tasks = Vec::new();
    for id in 1..=clients {
        let client = client.clone();
        let url = format!("http://{base}{}", path(id));
        tasks.push(tokio::spawn(async move {
            let mut lat = Vec::with_capacity(20_000);
            let mut seq = 1u64;
            let cell = [(id % 40) as u16, (id / 40) as u16];
            let known = shape.known.then_some(u64::MAX / 2);
            let every = shape.scan_every;
            while Instant::now() < stop {
                let scans = if seq % every == 0 {
                    json!([{"cell": cell, "detected": false}, {"cell": [cell[0], cell[1] + 1], "detected": false}])
                } else {
                    json!([])
                };
                let body = json!({"seq": seq, "step": seq, "position": [0, 0], "battery": 0.9, "known_version": known,
                    "scans": scans});
                let t = Instant::now();
                let r = client.post(&url).bearer_auth(format!("token-{id:04}")).json(&body).send().await.unwrap();
                assert!(r.status().is_success(), "{}", r.status());
                let _ = r.bytes().await.unwrap();
                lat.push(t.elapsed());
                seq += 1;
            }
            lat
        }));
    }
    let start = Instant::now();
    let mut all = Vec::new();
    for t in tasks {
        all.extend(t.await.unwrap());
    }
    let wall = start.elapsed().as_secs_f64().max(secs);
    all.sort();
    Run {
        rps: all.len() as f64 / wall,
        p50_ms: pct(&all, 0.5),
        p99_ms: pct(&all, 0.99),
        n: all.len(),
    }
}

/// When the probe cell's scan counts reached the probe viewer.
type Arrivals = Arc<std::sync::Mutex<Vec<(u64, Instant)>>>;

/// One live viewer: reads `/v1/events` until `stop`, counting bytes; the probe viewer also
/// notes when each `cells` event holding `probe_cell` with a new scan count arrives.
async fn viewer(
    client: reqwest::Client,
    addr: SocketAddr,
    stop: Arc<tokio::sync::Notify>,
    probe: Option<(u64, Arrivals)>,
) -> u64 {
    let mut resp = client
        .get(format!("http://{addr}/v1/events"))
        .send()
        .await
        .unwrap();
    assert!(resp.status().is_success());
    let mut bytes = 0u64;
    let mut buf = String::new();
    loop {
        let chunk = tokio::select! {
            c = resp.chunk() => c,
            () = stop.notified() => break,
        };
        let Ok(Some(chunk)) = chunk else { break };
        let at = Instant::now();
        bytes += chunk.len() as u64;
        let Some((index, seen)) = &probe else {
            continue;
        };
        buf.push_str(&String::from_utf8_lossy(&chunk));
        while let Some(end) = buf.find("\n\n") {
            let block: String = buf.drain(..end + 2).collect();
            if !block.contains("event: cells") {
                continue;
            }
            let Some(data) = block.lines().find_map(|l| l.strip_prefix("data: ")) else {
                continue;
            };
            let v: serde_json::Value = serde_json::from_str(data).unwrap();
            for c in v["cells"].as_array().unwrap() {
                if c[0].as_u64() == Some(*index) {
                    seen.lock().unwrap().push((c[2].as_u64().unwrap(), at));
                }
            }
        }
    }
    bytes
}

/// `--only viewers`: throughput without and with viewers, and the answer-to-event latency.
async fn viewers_run(client: &reqwest::Client, addr: SocketAddr, a: &Args, shape: Shape) {
    let cov: serde_json::Value = client
        .get(format!("http://{addr}/coverage"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let width = cov["width"].as_u64().unwrap();
    // The probe scans the last free cell, which no load client touches.
    let probe_index = cov["obstacles"]
        .as_array()
        .unwrap()
        .iter()
        .rposition(|o| o == false)
        .unwrap() as u64;
    let probe_cell = [probe_index % width, probe_index / width];
    let probe_id = a.clients.max(8) + 1;
    client
        .post(format!("http://{addr}/v1/agents/{probe_id}/join"))
        .bearer_auth(format!("token-{probe_id:04}"))
        .json(&json!({"kind": "responder", "position": [0, 0], "battery": 1.0}))
        .send()
        .await
        .unwrap();
    let _ = load(client, addr, a.clients, 0.5, report_path, shape).await;
    // Alternate runs without and with viewers, so drift (a growing journal, a warming cache)
    // falls on both alike.
    let (mut alone, mut with) = (Vec::new(), Vec::new());
    let mut lat: Vec<Duration> = Vec::new();
    let (mut answered_n, mut bytes, mut watched) = (0, Vec::new(), 0.0);
    for _ in 0..ROUNDS {
        alone.push(load(client, addr, a.clients, a.secs, report_path, shape).await);
        let stop = Arc::new(tokio::sync::Notify::new());
        let seen = Arc::new(std::sync::Mutex::new(Vec::new()));
        let mut viewers = Vec::new();
        for i in 0..a.viewers {
            let probe = (i == 0).then(|| (probe_index, Arc::clone(&seen)));
            viewers.push(tokio::spawn(viewer(
                client.clone(),
                addr,
                Arc::clone(&stop),
                probe,
            )));
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        let probe_client = client.clone();
        let probe_stop = Instant::now() + Duration::from_secs_f64(a.secs);
        let probe = tokio::spawn(async move {
            let mut answered = Vec::new();
            while Instant::now() < probe_stop {
                let seq = PROBE_SEQ.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let body = json!({"seq": seq, "step": seq, "position": probe_cell, "battery": 0.9,
                    "known_version": u64::MAX / 2, "scans": [{"cell": probe_cell, "detected": false}]});
                let r = probe_client
                    .post(format!("http://{addr}/v1/agents/{probe_id}/report"))
                    .bearer_auth(format!("token-{probe_id:04}"))
                    .json(&body)
                    .send()
                    .await
                    .unwrap();
                assert!(r.status().is_success());
                let _ = r.bytes().await.unwrap();
                answered.push((seq, Instant::now()));
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
            answered
        });
        let started = Instant::now();
        with.push(load(client, addr, a.clients, a.secs, report_path, shape).await);
        let answered = probe.await.unwrap();
        tokio::time::sleep(Duration::from_millis(500)).await;
        watched += started.elapsed().as_secs_f64();
        stop.notify_waiters();
        for (i, v) in viewers.into_iter().enumerate() {
            let b = v.await.unwrap();
            if bytes.len() <= i {
                bytes.push(0);
            }
            bytes[i] += b;
        }
        // The probe's k-th report makes its cell's scan count k: match answers to arrivals.
        let seen = seen.lock().unwrap().clone();
        answered_n += answered.len();
        lat.extend(answered.iter().filter_map(|&(k, answered_at)| {
            seen.iter()
                .find(|&&(scans, _)| scans >= k)
                .map(|&(_, at)| at.saturating_duration_since(answered_at))
        }));
    }
    lat.sort();
    let mean = |runs: &[Run]| Run {
        rps: runs.iter().map(|r| r.rps).sum::<f64>() / runs.len() as f64,
        p50_ms: runs.iter().map(|r| r.p50_ms).sum::<f64>() / runs.len() as f64,
        p99_ms: runs.iter().map(|r| r.p99_ms).sum::<f64>() / runs.len() as f64,
        n: runs.iter().map(|r| r.n).sum(),
    };
    let (alone, with) = (mean(&alone), mean(&with));
    let answered = vec![(); answered_n];
    let mean_bytes = bytes.iter().sum::<u64>() as f64 / bytes.len().max(1) as f64;
    println!(
        "# live viewers: {} clients of load, {} alternating pairs of {} s runs, {} viewers",
        a.clients, ROUNDS, a.secs, a.viewers
    );
    let show = |name: &str, r: &Run| {
        println!(
            "{name}: {:>8.0} req/s  p50 {:.2} ms  p99 {:.2} ms  ({} requests)",
            r.rps, r.p50_ms, r.p99_ms, r.n
        );
    };
    show("no viewers ", &alone);
    show("with viewers", &with);
    println!(
        "throughput with viewers: {:.1} % of without",
        100.0 * with.rps / alone.rps
    );
    println!(
        "answer -> delta at a viewer: p50 {:.1} ms  p95 {:.1} ms  max {:.1} ms  ({} of {} probes seen)",
        pct(&lat, 0.5),
        pct(&lat, 0.95),
        lat.last().map_or(0.0, |d| d.as_secs_f64() * 1e3),
        lat.len(),
        answered.len()
    );
    println!(
        "events per viewer under this load: {:.0} KB/s",
        mean_bytes / watched / 1000.0
    );
}

/// Alternating pairs of runs in `--only viewers`.
const ROUNDS: usize = 3;

/// The probe's next `seq` (and so its cell's scan count), across rounds.
static PROBE_SEQ: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);

fn report_path(id: u32) -> String {
    format!("/v1/agents/{id}/report")
}

fn bare_path(_: u32) -> String {
    "/bare".into()
}

fn model(value: f32) -> ParamSet {
    let arch = DuelingSpec {
        input: 605,
        trunk: vec![150, 64],
        value_hidden: vec![],
        advantage_hidden: vec![],
        actions: 5,
    }
    .architecture();
    let values = arch.tensors.iter().map(|t| vec![value; t.len()]).collect();
    ParamSet::new(arch, values).unwrap()
}

fn xfm(p: &ParamSet, v: u64) -> Vec<u8> {
    QuantModel::f32(
        p,
        ModelMeta {
            model_version: v,
            ..ModelMeta::default()
        },
    )
    .unwrap()
    .to_bytes()
    .unwrap()
}

fn setup(dir: &std::path::Path) -> Settings {
    std::fs::write(dir.join("scenario.toml"), SCENARIO).unwrap();
    let tokens: String = (1..=256).map(|i| format!("{i} token-{i:04}\n")).collect();
    std::fs::write(dir.join("tokens.txt"), tokens).unwrap();
    std::fs::write(dir.join("init.xfm"), xfm(&model(0.5), 0)).unwrap();
    let mut s = Settings::new(dir.join("data"), dir.join("scenario.toml"));
    s.bind = SocketAddr::from(([127, 0, 0, 1], 0));
    s.token_file = Some(dir.join("tokens.txt"));
    s.model = Some(dir.join("init.xfm"));
    s.rate_per_s = 0.0;
    s.agent_timeout_s = 600.0;
    s
}

#[tokio::main]
async fn main() {
    let a = <Args as clap::Parser>::parse();
    let shape = Shape {
        scan_every: a.scan_every,
        known: a.known,
    };
    let tmp = tempfile::tempdir_in(a.data_dir.clone().unwrap_or_else(std::env::temp_dir)).unwrap();
    let mut settings = setup(tmp.path());
    settings.teams = a
        .nats
        .clone()
        .map(|url| xface_core::teams::TeamsConfig::new("load", url));
    let client = reqwest::Client::builder()
        .pool_max_idle_per_host(256)
        .build()
        .unwrap();

    // Bare axum reference.
    let bare = Router::new().route(
        "/bare",
        post(|_b: axum::body::Bytes| async { Json(json!({"ok": true, "seq": 1})) }),
    );
    let bare_l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let bare_addr = bare_l.local_addr().unwrap();
    tokio::spawn(async move { axum::serve(bare_l, bare).await.unwrap() });

    // The core.
    let app = Application::build(settings.clone()).await.unwrap();
    let addr = app.addr();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let core = tokio::spawn(app.run_until(async {
        let _ = stop_rx.await;
    }));
    for id in 1..=a.clients.max(8) {
        let r = client
            .post(format!("http://{addr}/v1/agents/{id}/join"))
            .bearer_auth(format!("token-{id:04}"))
            .json(&json!({"kind": "responder", "position": [0, 0], "battery": 1.0}))
            .send()
            .await
            .unwrap();
        assert!(r.status().is_success());
    }

    println!(
        "# report throughput, {} clients, {} s each, journal in {}",
        a.clients,
        a.secs,
        tmp.path().display()
    );
    if a.only == Only::Viewers {
        viewers_run(&client, addr, &a, shape).await;
        let _ = stop_tx.send(());
        core.await.unwrap().unwrap();
        return;
    }
    let warm = load(&client, bare_addr, a.clients, 0.5, bare_path, shape).await;
    let _ = warm.n;
    let show = |name: &str, r: &Run| {
        println!(
            "{name}: {:>8.0} req/s  p50 {:.2} ms  p99 {:.2} ms  ({} requests)",
            r.rps, r.p50_ms, r.p99_ms, r.n
        );
    };
    let b = (a.only != Only::Core)
        .then_some(load(&client, bare_addr, a.clients, a.secs, bare_path, shape).await);
    let c = (a.only != Only::Bare)
        .then_some(load(&client, addr, a.clients, a.secs, report_path, shape).await);
    if let Some(b) = &b {
        show("bare axum  ", b);
    }
    if let Some(c) = &c {
        show("core report", c);
    }
    if let (Some(b), Some(c)) = (&b, &c) {
        println!("ratio      : {:.1} %", 100.0 * c.rps / b.rps);
    }
    if a.only != Only::Both {
        let _ = stop_tx.send(());
        core.await.unwrap().unwrap();
        return;
    }

    // Round latency: 8 uploads of a ~100k-parameter model; quorum = every active agent, so mark
    // the extra joiners lost first by using a fresh core with only 8 agents.
    let _ = stop_tx.send(());
    core.await.unwrap().unwrap();
    let tmp2 = tempfile::tempdir_in(a.data_dir.clone().unwrap_or_else(std::env::temp_dir)).unwrap();
    let mut s2 = setup(tmp2.path());
    s2.quorum = Some(8);
    let app = Application::build(s2).await.unwrap();
    let addr = app.addr();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let core = tokio::spawn(app.run_until(async {
        let _ = stop_rx.await;
    }));
    for id in 1..=8u32 {
        client
            .post(format!("http://{addr}/v1/agents/{id}/join"))
            .bearer_auth(format!("token-{id:04}"))
            .json(&json!({"kind": "responder", "position": [0, 0], "battery": 1.0}))
            .send()
            .await
            .unwrap();
    }
    let params = model(0.6);
    println!(
        "# round latency, 8 uploads of {} parameters (f32 envelope {} bytes)",
        params.param_count(),
        xfm(&params, 0).len()
    );
    let mut lat_answer = Vec::new();
    let mut lat_served = Vec::new();
    for round in 0..5u64 {
        let bodies: Vec<Vec<u8>> = (1..=8u32)
            .map(|id| {
                UploadEnvelope {
                    agent_id: id,
                    round,
                    base_model_version: round,
                    steps_since_sync: 1000,
                    reliability: ReliabilityInputs {
                        comm_success_rate: 1.0,
                        battery: 0.8,
                        recent_return: id as f32,
                    },
                    idempotency_key: idempotency_key(id, round, round),
                    model: xfm(&params, round),
                }
                .to_bytes()
                .unwrap()
            })
            .collect();
        let bodies = Arc::new(bodies);
        let mut first = Vec::new();
        for id in 1..=7u32 {
            let (client, bodies) = (client.clone(), bodies.clone());
            first.push(tokio::spawn(async move {
                client
                    .post(format!("http://{addr}/v1/model"))
                    .bearer_auth(format!("token-{id:04}"))
                    .body(bodies[id as usize - 1].clone())
                    .send()
                    .await
                    .unwrap()
                    .status()
            }));
        }
        for t in first {
            assert!(t.await.unwrap().is_success());
        }
        let last = bodies[7].clone();
        let t0 = Instant::now();
        let r = client
            .post(format!("http://{addr}/v1/model"))
            .bearer_auth("token-0008")
            .body(last)
            .send()
            .await
            .unwrap();
        let v: serde_json::Value = r.json().await.unwrap();
        assert_eq!(v["round_closed"], true, "{v}");
        lat_answer.push(t0.elapsed());
        let g = client
            .get(format!("http://{addr}/v1/model"))
            .bearer_auth("token-0001")
            .send()
            .await
            .unwrap();
        let served: u64 = g.headers()[MODEL_VERSION_HEADER]
            .to_str()
            .unwrap()
            .parse()
            .unwrap();
        let _ = g.bytes().await.unwrap();
        lat_served.push(t0.elapsed());
        assert_eq!(served, round + 1);
    }
    lat_answer.sort();
    lat_served.sort();
    println!(
        "last upload -> answer (round closed, durable): median {:.2} ms, max {:.2} ms",
        pct(&lat_answer, 0.5),
        pct(&lat_answer, 1.0)
    );
    println!(
        "last upload -> GET /v1/model serves new version: median {:.2} ms, max {:.2} ms",
        pct(&lat_served, 0.5),
        pct(&lat_served, 1.0)
    );
    let _ = stop_tx.send(());
    core.await.unwrap().unwrap();

    if let Some(bin) = a.core_bin {
        rss(
            &client,
            &bin,
            a.data_dir.clone().unwrap_or_else(std::env::temp_dir),
        )
        .await;
    }
}

/// Resident memory of the real daemon on a 40x40 mission with 8 agents after 8000 reports.
async fn rss(client: &reqwest::Client, bin: &std::path::Path, parent: std::path::PathBuf) {
    let tmp = tempfile::tempdir_in(parent).unwrap();
    let s = setup(tmp.path());
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut child = std::process::Command::new(bin)
        .args(["--bind", &format!("127.0.0.1:{port}")])
        .arg("--data-dir")
        .arg(&s.data_dir)
        .arg("--scenario")
        .arg(&s.scenario)
        .arg("--token-file")
        .arg(s.token_file.as_ref().unwrap())
        .arg("--model")
        .arg(s.model.as_ref().unwrap())
        .args(["--rate-per-s", "0"])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let base = format!("http://127.0.0.1:{port}");
    for _ in 0..100 {
        if client.get(format!("{base}/health")).send().await.is_ok() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let mut tasks = Vec::new();
    for id in 1..=8u32 {
        let (client, base) = (client.clone(), base.clone());
        tasks.push(tokio::spawn(async move {
            client
                .post(format!("{base}/v1/agents/{id}/join"))
                .bearer_auth(format!("token-{id:04}"))
                .json(&json!({"kind": "responder", "position": [0, 0], "battery": 1.0}))
                .send()
                .await
                .unwrap();
            for seq in 1..=1000u64 {
                let c = [((seq * 7 + id as u64) % 40) as u16, ((seq * 3) % 40) as u16];
                client
                    .post(format!("{base}/v1/agents/{id}/report"))
                    .bearer_auth(format!("token-{id:04}"))
                    .json(
                        &json!({"seq": seq, "step": seq, "position": c, "battery": 0.9,
                        "scans": [{"cell": c, "detected": false}]}),
                    )
                    .send()
                    .await
                    .unwrap();
            }
        }));
    }
    for t in tasks {
        t.await.unwrap();
    }
    let _ = client
        .get(format!("{base}/coverage"))
        .send()
        .await
        .unwrap()
        .bytes()
        .await;
    let status =
        std::fs::read_to_string(format!("/proc/{}/status", child.id())).unwrap_or_default();
    let rss = status
        .lines()
        .find(|l| l.starts_with("VmRSS"))
        .unwrap_or("VmRSS: ?");
    let hwm = status
        .lines()
        .find(|l| l.starts_with("VmHWM"))
        .unwrap_or("VmHWM: ?");
    println!("# daemon memory, 40x40, 8 agents, 8000 reports: {rss}; peak {hwm}");
    let _ = child.kill();
    let _ = child.wait();
}
