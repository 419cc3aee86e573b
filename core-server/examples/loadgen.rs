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
//! 5. `--only tls`: the same report load against a core on plain HTTP and one on HTTPS (a
//!    throwaway kit's certificate, the client trusting only its CA), alternating runs; p50,
//!    p99 and throughput of both, their differences, and one request on a fresh connection
//!    each (TCP plus, for HTTPS, the handshake). With `--core-bin`, the two cores are that
//!    daemon as child processes, and their own CPU time per request is printed too.
//! 6. `--only durable [--json]`: the core's report route against the anchor ([`anchor`]: a
//!    bare handler that parses the same request, journals it and group-commits with
//!    `fdatasync` before answering), both in this process, over plain HTTP and over HTTPS,
//!    the same clients alternating between the four. With `--json`, one line:
//!    `{"clients", "core_rps", "anchor_rps", "core_p99_ms", "anchor_p99_ms", "core_tls_rps",
//!    "anchor_tls_rps", "core_tls_p99_ms", "anchor_tls_p99_ms", ...}` (the p50s, the core's
//!    shares of the anchor's throughput and the run's shape follow).

#![allow(clippy::unwrap_used, clippy::print_stdout)]

#[path = "loadgen/anchor.rs"]
mod anchor;
#[path = "../tests/kit.rs"]
mod kit;

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::routing::post;
use axum::{Json, Router};
use serde_json::json;
use xface_core::Application;
use xface_core::settings::Settings;
use xface_protocol::model::aggregate::ReliabilityInputs;
use xface_protocol::model::envelope::{UploadEnvelope, idempotency_key};
use xface_protocol::model::params::{DuelingSpec, ParamSet};
use xface_protocol::model::{ModelMeta, QuantModel};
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
    /// Alternating pairs of runs for `--only viewers` and `--only tls`, alternating rounds of
    /// the four runs for `--only durable`.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..))]
    rounds: u64,
    /// Share the measured core's map over this NATS leaf (as team `load`): the report path's
    /// cost with sharing on (issue 13).
    #[arg(long, value_name = "URL")]
    nats: Option<String>,
    /// `--only durable`: print one JSON line instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq)]
enum Only {
    Both,
    Bare,
    Core,
    /// Throughput without and with live viewers, and the event latency.
    Viewers,
    /// The same load over plain HTTP and over HTTPS, alternating runs.
    Tls,
    /// The core's report route against the durable anchor, plain and HTTPS, alternating.
    Durable,
    /// The durable anchor alone over plain HTTP, for profiling.
    Anchor,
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
    /// Answer body bytes, all requests.
    bytes: u64,
}

/// The load loop: `clients` tasks, each posting `body(id, seq)` to `base + path(id)` for
/// `secs` (`base` is `http://ADDR` or `https://ADDR`).
async fn load(
    client: &reqwest::Client,
    base: &str,
    clients: u32,
    secs: f64,
    path: fn(u32) -> String,
    shape: Shape,
) -> Run {
    let stop = Instant::now() + Duration::from_secs_f64(secs);
    let mut tasks = Vec::new();
    for id in 1..=clients {
        let client = client.clone();
        let url = format!("{base}{}", path(id));
        tasks.push(tokio::spawn(async move {
            let mut lat = Vec::with_capacity(20_000);
            let mut bytes = 0u64;
            let mut seq = 1u64;
            let cell = [(id % 40) as u16, (id / 40) as u16];
            // The largest integer a request may carry (`MAX_JSON_INT`): past every version.
            let known = shape.known.then_some(xface_protocol::wire::MAX_JSON_INT);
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
                bytes += r.bytes().await.unwrap().len() as u64;
                lat.push(t.elapsed());
                seq += 1;
            }
            (lat, bytes)
        }));
    }
    let start = Instant::now();
    let (mut all, mut bytes) = (Vec::new(), 0);
    for t in tasks {
        let (lat, b) = t.await.unwrap();
        all.extend(lat);
        bytes += b;
    }
    let wall = start.elapsed().as_secs_f64().max(secs);
    all.sort();
    Run {
        rps: all.len() as f64 / wall,
        p50_ms: pct(&all, 0.5),
        p99_ms: pct(&all, 0.99),
        n: all.len(),
        bytes,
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
    let _ = load(
        client,
        &format!("http://{addr}"),
        a.clients,
        0.5,
        report_path,
        shape,
    )
    .await;
    // Alternate runs without and with viewers, so drift (a growing journal, a warming cache)
    // falls on both alike.
    let (mut alone, mut with) = (Vec::new(), Vec::new());
    let mut lat: Vec<Duration> = Vec::new();
    let (mut answered_n, mut bytes, mut watched) = (0, Vec::new(), 0.0);
    for _ in 0..a.rounds {
        alone.push(
            load(
                client,
                &format!("http://{addr}"),
                a.clients,
                a.secs,
                report_path,
                shape,
            )
            .await,
        );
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
                    "known_version": xface_protocol::wire::MAX_JSON_INT, "scans": [{"cell": probe_cell, "detected": false}]});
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
        with.push(
            load(
                client,
                &format!("http://{addr}"),
                a.clients,
                a.secs,
                report_path,
                shape,
            )
            .await,
        );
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
    let (alone, with) = (mean(&alone), mean(&with));
    let answered = vec![(); answered_n];
    let mean_bytes = bytes.iter().sum::<u64>() as f64 / bytes.len().max(1) as f64;
    println!(
        "# live viewers: {} clients of load, {} alternating pairs of {} s runs, {} viewers",
        a.clients, a.rounds, a.secs, a.viewers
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

/// Mean of runs (the request count summed).
fn mean(runs: &[Run]) -> Run {
    let n = runs.len().max(1) as f64;
    Run {
        rps: runs.iter().map(|r| r.rps).sum::<f64>() / n,
        p50_ms: runs.iter().map(|r| r.p50_ms).sum::<f64>() / n,
        p99_ms: runs.iter().map(|r| r.p99_ms).sum::<f64>() / n,
        n: runs.iter().map(|r| r.n).sum(),
        bytes: runs.iter().map(|r| r.bytes).sum(),
    }
}

/// A core of `setup` on its own temp dir: in this process, or with `--core-bin` the real
/// daemon as a child process (then its CPU time is its own).
struct BenchCore {
    _tmp: tempfile::TempDir,
    base: String,
    served: Served,
}

enum Served {
    InProcess {
        stop: tokio::sync::oneshot::Sender<()>,
        task: tokio::task::JoinHandle<Result<(), xface_core::CoreError>>,
    },
    Child(std::process::Child),
}

impl BenchCore {
    /// Starts it; with a kit, serving HTTPS. `client` must be able to reach it.
    async fn start(
        parent: &std::path::Path,
        kit: Option<&kit::Kit>,
        bin: Option<&std::path::Path>,
        client: &reqwest::Client,
    ) -> Self {
        let tmp = tempfile::tempdir_in(parent).unwrap();
        let mut s = setup(tmp.path());
        if let Some(k) = kit {
            s.tls_cert = Some(k.core_cert());
            s.tls_key = Some(k.core_key());
        }
        let scheme = if kit.is_some() { "https" } else { "http" };
        let Some(bin) = bin else {
            let app = Application::build(s).await.unwrap();
            let base = format!("{scheme}://{}", app.addr());
            let (stop, stop_rx) = tokio::sync::oneshot::channel::<()>();
            let task = tokio::spawn(app.run_until(async {
                let _ = stop_rx.await;
            }));
            return Self {
                _tmp: tmp,
                base,
                served: Served::InProcess { stop, task },
            };
        };
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let mut cmd = std::process::Command::new(bin);
        cmd.args(["--bind", &format!("127.0.0.1:{port}")])
            .arg("--data-dir")
            .arg(&s.data_dir)
            .arg("--scenario")
            .arg(&s.scenario)
            .arg("--token-file")
            .arg(s.token_file.as_ref().unwrap())
            .arg("--model")
            .arg(s.model.as_ref().unwrap())
            .args(["--rate-per-s", "0", "--agent-timeout-s", "600"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null());
        if let (Some(c), Some(k)) = (&s.tls_cert, &s.tls_key) {
            cmd.arg("--tls-cert").arg(c).arg("--tls-key").arg(k);
        }
        let child = cmd.spawn().unwrap();
        let base = format!("{scheme}://127.0.0.1:{port}");
        for _ in 0..200 {
            if client.get(format!("{base}/health")).send().await.is_ok() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        Self {
            _tmp: tmp,
            base,
            served: Served::Child(child),
        }
    }

    /// CPU seconds of the daemon process, when it is one.
    fn cpu_s(&self) -> Option<f64> {
        match &self.served {
            Served::Child(c) => Some(cpu_s(&format!("/proc/{}/stat", c.id()))),
            Served::InProcess { .. } => None,
        }
    }

    async fn stop(self) {
        match self.served {
            Served::InProcess { stop, task } => {
                let _ = stop.send(());
                task.await.unwrap().unwrap();
            }
            Served::Child(mut c) => {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

/// `n` sequential `GET /health`, each on a new connection: p50 in ms.
async fn fresh_connections(client: &reqwest::Client, base: &str, n: usize) -> f64 {
    let mut lat = Vec::with_capacity(n);
    for _ in 0..n {
        let t = Instant::now();
        let r = client.get(format!("{base}/health")).send().await.unwrap();
        assert!(r.status().is_success());
        let _ = r.bytes().await.unwrap();
        lat.push(t.elapsed());
    }
    lat.sort();
    pct(&lat, 0.5)
}

/// User plus system CPU seconds of a process so far (`/proc/PID/stat`, in USER_HZ = 100).
fn cpu_s(stat: &str) -> f64 {
    let stat = std::fs::read_to_string(stat).unwrap_or_default();
    // Fields after the `(comm)`, which may hold spaces: utime and stime are the 12th and 13th.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<f64> = rest
        .split_whitespace()
        .skip(11)
        .take(2)
        .filter_map(|v| v.parse().ok())
        .collect();
    f.iter().sum::<f64>() / 100.0
}

/// `--only tls`: plain HTTP against HTTPS under the same load.
async fn tls_run(a: &Args, shape: Shape) {
    let parent = a.data_dir.clone().unwrap_or_else(std::env::temp_dir);
    let kit_dir = tempfile::tempdir_in(&parent).unwrap();
    let kit = kit::Kit::generate(kit_dir.path(), 1, &[]).unwrap();
    let ca = reqwest::Certificate::from_pem(&std::fs::read(kit.ca_pem()).unwrap()).unwrap();
    // As an agent's client: rustls (ring), only the mission CA, HTTP/1.1 keep-alive.
    let tls_builder = || {
        reqwest::Client::builder()
            .use_rustls_tls()
            .tls_built_in_root_certs(false)
            .add_root_certificate(ca.clone())
    };
    let plain = reqwest::Client::builder()
        .pool_max_idle_per_host(256)
        .build()
        .unwrap();
    let tls = tls_builder().pool_max_idle_per_host(256).build().unwrap();
    let bin = a.core_bin.as_deref();
    let plain_core = BenchCore::start(&parent, None, bin, &plain).await;
    let tls_core = BenchCore::start(&parent, Some(&kit), bin, &tls).await;
    let (plain_base, tls_base) = (plain_core.base.clone(), tls_core.base.clone());
    for (client, base) in [(&plain, &plain_base), (&tls, &tls_base)] {
        join_agents(client, base, a.clients.max(8)).await;
        let _ = load(client, base, a.clients, 0.5, report_path, shape).await;
    }
    // Alternate, so drift (growing journals, a warming cache, other work on the machine)
    // falls on both alike. CPU time per request says what TLS costs even when other work
    // shares the machine: of this process (load generator, and the cores when in-process),
    // and with --core-bin of each daemon alone.
    let self_stat = "/proc/self/stat";
    let (mut p, mut t) = (Vec::new(), Vec::new());
    let (mut p_cpu, mut t_cpu, mut p_core, mut t_core) = (0.0, 0.0, 0.0, 0.0);
    for _ in 0..a.rounds {
        let (c0, k0) = (cpu_s(self_stat), plain_core.cpu_s().unwrap_or(0.0));
        p.push(load(&plain, &plain_base, a.clients, a.secs, report_path, shape).await);
        let (c1, k1) = (cpu_s(self_stat), plain_core.cpu_s().unwrap_or(0.0));
        let k2 = tls_core.cpu_s().unwrap_or(0.0);
        t.push(load(&tls, &tls_base, a.clients, a.secs, report_path, shape).await);
        let (c3, k3) = (cpu_s(self_stat), tls_core.cpu_s().unwrap_or(0.0));
        p_cpu += c1 - c0;
        t_cpu += c3 - c1;
        p_core += k1 - k0;
        t_core += k3 - k2;
    }
    let (p, t) = (mean(&p), mean(&t));
    let per = |cpu: f64, r: &Run| 1e6 * cpu / r.n.max(1) as f64;
    let fresh_plain = reqwest::Client::builder()
        .pool_max_idle_per_host(0)
        .build()
        .unwrap();
    let fresh_tls = tls_builder().pool_max_idle_per_host(0).build().unwrap();
    let fresh_p = fresh_connections(&fresh_plain, &plain_base, 300).await;
    let fresh_t = fresh_connections(&fresh_tls, &tls_base, 300).await;
    println!(
        "# plain HTTP against HTTPS (TLS 1.3, ring, keep-alive): {} clients, {} alternating pairs of {} s runs, core {}",
        a.clients,
        a.rounds,
        a.secs,
        if bin.is_some() {
            "as its own process"
        } else {
            "in process"
        }
    );
    for (name, r) in [("plain HTTP", &p), ("HTTPS     ", &t)] {
        println!(
            "{name}: {:>8.0} req/s  p50 {:.2} ms  p99 {:.2} ms  ({} requests)",
            r.rps, r.p50_ms, r.p99_ms, r.n
        );
    }
    println!(
        "HTTPS: p50 {:+.2} ms, p99 {:+.2} ms, throughput {:.1} % of plain",
        t.p50_ms - p.p50_ms,
        t.p99_ms - p.p99_ms,
        100.0 * t.rps / p.rps
    );
    println!(
        "answers: {:.0} bytes on average",
        (p.bytes + t.bytes) as f64 / (p.n + t.n).max(1) as f64
    );
    let show_cpu = |what: &str, pc: f64, tc: f64| {
        let (pu, tu) = (per(pc, &p), per(tc, &t));
        println!(
            "CPU per request, {what}: plain {pu:.0} us, HTTPS {tu:.0} us ({:+.1} %)",
            100.0 * (tu / pu - 1.0)
        );
    };
    if bin.is_some() {
        show_cpu("the daemon alone", p_core, t_core);
        show_cpu("the load generator", p_cpu, t_cpu);
    } else {
        show_cpu("load generator and core together", p_cpu, t_cpu);
    }
    println!(
        "one GET /health on a new connection (300 sequential): p50 plain {fresh_p:.2} ms, \
         HTTPS {fresh_t:.2} ms (handshake included)"
    );
    plain_core.stop().await;
    tls_core.stop().await;
}

/// Joins agents `1..=n` (token `token-NNNN` each) to the core at `base`.
async fn join_agents(client: &reqwest::Client, base: &str, n: u32) {
    for id in 1..=n {
        let r = client
            .post(format!("{base}/v1/agents/{id}/join"))
            .bearer_auth(format!("token-{id:04}"))
            .json(&json!({"kind": "responder", "position": [0, 0], "battery": 1.0}))
            .send()
            .await
            .unwrap();
        assert!(r.status().is_success());
    }
}

/// What `--only durable --json` prints: each of the four runs' means (over the rounds), the
/// core's share of the anchor's throughput and its p99 as a multiple of the anchor's, and the
/// run's shape. Throughput in reports/s, latencies in ms.
#[derive(serde::Serialize)]
struct DurableFigures {
    clients: u32,
    core_rps: f64,
    anchor_rps: f64,
    core_p99_ms: f64,
    anchor_p99_ms: f64,
    core_tls_rps: f64,
    anchor_tls_rps: f64,
    core_tls_p99_ms: f64,
    anchor_tls_p99_ms: f64,
    core_p50_ms: f64,
    anchor_p50_ms: f64,
    core_tls_p50_ms: f64,
    anchor_tls_p50_ms: f64,
    /// `core_rps / anchor_rps` (target >= 0.7).
    core_share: f64,
    core_tls_share: f64,
    /// `core_p99_ms / anchor_p99_ms` (target <= 2).
    core_p99_ratio: f64,
    core_tls_p99_ratio: f64,
    /// CPU time per report, in µs, of this process (load generator and anchors, and the
    /// cores unless `--core-bin`) plus the core's own process with `--core-bin`.
    core_cpu_us: f64,
    anchor_cpu_us: f64,
    core_tls_cpu_us: f64,
    anchor_tls_cpu_us: f64,
    /// The core's mean answer body (the anchor answers `{"seq":N}`).
    core_answer_bytes: f64,
    secs: f64,
    rounds: u64,
    scan_every: u64,
    known: bool,
    /// Whether the cores ran as their own processes (`--core-bin`); the anchors always run
    /// in this process.
    core_own_process: bool,
}

/// Rounded to `digits` decimals, for a readable JSON line.
fn round_to(x: f64, digits: i32) -> f64 {
    let f = 10f64.powi(digits);
    (x * f).round() / f
}

/// `--only durable`: the core's report route against the anchor, over plain HTTP and HTTPS.
async fn durable_run(a: &Args, shape: Shape) {
    let parent = a.data_dir.clone().unwrap_or_else(std::env::temp_dir);
    let kit_dir = tempfile::tempdir_in(&parent).unwrap();
    let kit = kit::Kit::generate(kit_dir.path(), 1, &[]).unwrap();
    let ca = reqwest::Certificate::from_pem(&std::fs::read(kit.ca_pem()).unwrap()).unwrap();
    let plain = reqwest::Client::builder()
        .pool_max_idle_per_host(256)
        .build()
        .unwrap();
    // As an agent's client: rustls (ring), only the mission CA, HTTP/1.1 keep-alive.
    let tls = reqwest::Client::builder()
        .use_rustls_tls()
        .tls_built_in_root_certs(false)
        .add_root_certificate(ca)
        .pool_max_idle_per_host(256)
        .build()
        .unwrap();
    let bin = a.core_bin.as_deref();
    let plain_core = BenchCore::start(&parent, None, bin, &plain).await;
    let tls_core = BenchCore::start(&parent, Some(&kit), bin, &tls).await;
    let anchor_dir = tempfile::tempdir_in(&parent).unwrap();
    let plain_anchor = anchor::Anchor::start(&anchor_dir.path().join("plain"), None).await;
    // The core's own TLS configuration, from the same certificate.
    let config =
        xface_core::security::tls::server_config(&kit.core_cert(), &kit.core_key()).unwrap();
    let tls_anchor = anchor::Anchor::start(&anchor_dir.path().join("tls"), Some(config)).await;
    join_agents(&plain, &plain_core.base, a.clients.max(8)).await;
    join_agents(&tls, &tls_core.base, a.clients.max(8)).await;
    let targets = [
        (&plain, plain_core.base.clone()),
        (&plain, plain_anchor.base.clone()),
        (&tls, tls_core.base.clone()),
        (&tls, tls_anchor.base.clone()),
    ];
    for (client, base) in &targets {
        let _ = load(client, base, a.clients, 0.5, report_path, shape).await;
    }
    // Alternate, and reverse the order every other round, so drift (growing journals, other
    // work on the machine) falls on all four alike.
    // CPU time says what each costs even when other work shares the machine: of this process
    // (the load generator, the anchors, and the cores when in process) plus a core's own
    // process with --core-bin.
    let cores = [Some(&plain_core), None, Some(&tls_core), None];
    let cpu_now =
        |k: usize| cpu_s("/proc/self/stat") + cores[k].and_then(|c| c.cpu_s()).unwrap_or(0.0);
    let mut runs: [Vec<Run>; 4] = Default::default();
    let mut cpu = [0.0; 4];
    for round in 0..a.rounds {
        let mut order = [0, 1, 2, 3];
        if round % 2 == 1 {
            order.reverse();
        }
        for k in order {
            let (client, base) = &targets[k];
            let before = cpu_now(k);
            runs[k].push(load(client, base, a.clients, a.secs, report_path, shape).await);
            cpu[k] += cpu_now(k) - before;
        }
    }
    let [core, anchor, core_tls, anchor_tls] = runs.map(|r| mean(&r));
    let cpu_us = |k: usize, r: &Run| round_to(1e6 * cpu[k] / r.n.max(1) as f64, 1);
    let cpu_us = [
        cpu_us(0, &core),
        cpu_us(1, &anchor),
        cpu_us(2, &core_tls),
        cpu_us(3, &anchor_tls),
    ];
    plain_core.stop().await;
    tls_core.stop().await;
    plain_anchor.stop().await;
    tls_anchor.stop().await;
    let answer_bytes = |r: &Run| r.bytes as f64 / r.n.max(1) as f64;
    let share = |c: &Run, b: &Run| c.rps / b.rps.max(f64::MIN_POSITIVE);
    let p99_ratio = |c: &Run, b: &Run| c.p99_ms / b.p99_ms.max(f64::MIN_POSITIVE);
    if a.json {
        let figures = DurableFigures {
            clients: a.clients,
            core_rps: round_to(core.rps, 0),
            anchor_rps: round_to(anchor.rps, 0),
            core_p99_ms: round_to(core.p99_ms, 2),
            anchor_p99_ms: round_to(anchor.p99_ms, 2),
            core_tls_rps: round_to(core_tls.rps, 0),
            anchor_tls_rps: round_to(anchor_tls.rps, 0),
            core_tls_p99_ms: round_to(core_tls.p99_ms, 2),
            anchor_tls_p99_ms: round_to(anchor_tls.p99_ms, 2),
            core_p50_ms: round_to(core.p50_ms, 2),
            anchor_p50_ms: round_to(anchor.p50_ms, 2),
            core_tls_p50_ms: round_to(core_tls.p50_ms, 2),
            anchor_tls_p50_ms: round_to(anchor_tls.p50_ms, 2),
            core_share: round_to(share(&core, &anchor), 3),
            core_tls_share: round_to(share(&core_tls, &anchor_tls), 3),
            core_p99_ratio: round_to(p99_ratio(&core, &anchor), 2),
            core_tls_p99_ratio: round_to(p99_ratio(&core_tls, &anchor_tls), 2),
            core_cpu_us: cpu_us[0],
            anchor_cpu_us: cpu_us[1],
            core_tls_cpu_us: cpu_us[2],
            anchor_tls_cpu_us: cpu_us[3],
            core_answer_bytes: round_to(answer_bytes(&core), 0),
            secs: a.secs,
            rounds: a.rounds,
            scan_every: a.scan_every,
            known: a.known,
            core_own_process: bin.is_some(),
        };
        println!("{}", serde_json::to_string(&figures).unwrap());
        return;
    }
    println!(
        "# durable reports, core against the anchor (parse, journal, group-commit fdatasync): \
         {} clients, {} alternating rounds of {} s runs, core {}",
        a.clients,
        a.rounds,
        a.secs,
        if bin.is_some() {
            "as its own process"
        } else {
            "in process"
        }
    );
    for ((name, r), cpu) in [
        ("plain core  ", &core),
        ("plain anchor", &anchor),
        ("HTTPS core  ", &core_tls),
        ("HTTPS anchor", &anchor_tls),
    ]
    .into_iter()
    .zip(cpu_us)
    {
        println!(
            "{name}: {:>8.0} reports/s  p50 {:.2} ms  p99 {:.2} ms  CPU {cpu:.0} us/report  \
             ({} requests)",
            r.rps, r.p50_ms, r.p99_ms, r.n
        );
    }
    println!(
        "answers: core {:.0} bytes on average, anchor {:.0}",
        answer_bytes(&core),
        answer_bytes(&anchor)
    );
    for (name, c, b) in [("plain", &core, &anchor), ("HTTPS", &core_tls, &anchor_tls)] {
        println!(
            "{name}: core at {:.1} % of the anchor's reports/s (target >= 70 %), p99 {:.2}x the \
             anchor's (target <= 2x)",
            100.0 * share(c, b),
            p99_ratio(c, b)
        );
    }
}

/// `--only anchor`: the anchor alone over plain HTTP, for profiling against `--only core`.
async fn anchor_run(a: &Args, shape: Shape) {
    let parent = a.data_dir.clone().unwrap_or_else(std::env::temp_dir);
    let dir = tempfile::tempdir_in(&parent).unwrap();
    let client = reqwest::Client::builder()
        .pool_max_idle_per_host(256)
        .build()
        .unwrap();
    let anchor = anchor::Anchor::start(dir.path(), None).await;
    let _ = load(&client, &anchor.base, a.clients, 0.5, report_path, shape).await;
    let r = load(&client, &anchor.base, a.clients, a.secs, report_path, shape).await;
    println!(
        "anchor: {:>8.0} reports/s  p50 {:.2} ms  p99 {:.2} ms  ({} requests)",
        r.rps, r.p50_ms, r.p99_ms, r.n
    );
    anchor.stop().await;
}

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
    if a.only == Only::Tls {
        tls_run(&a, shape).await;
        return;
    }
    if a.only == Only::Durable {
        durable_run(&a, shape).await;
        return;
    }
    if a.only == Only::Anchor {
        anchor_run(&a, shape).await;
        return;
    }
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
    join_agents(&client, &format!("http://{addr}"), a.clients.max(8)).await;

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
    let warm = load(
        &client,
        &format!("http://{bare_addr}"),
        a.clients,
        0.5,
        bare_path,
        shape,
    )
    .await;
    let _ = warm.n;
    let show = |name: &str, r: &Run| {
        println!(
            "{name}: {:>8.0} req/s  p50 {:.2} ms  p99 {:.2} ms  ({} requests)",
            r.rps, r.p50_ms, r.p99_ms, r.n
        );
    };
    // `if`, not `then_some`: the load must not run at all for the run left out.
    let b = if a.only == Only::Core {
        None
    } else {
        Some(
            load(
                &client,
                &format!("http://{bare_addr}"),
                a.clients,
                a.secs,
                bare_path,
                shape,
            )
            .await,
        )
    };
    let c = if a.only == Only::Bare {
        None
    } else {
        Some(
            load(
                &client,
                &format!("http://{addr}"),
                a.clients,
                a.secs,
                report_path,
                shape,
            )
            .await,
        )
    };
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
    join_agents(&client, &format!("http://{addr}"), 8).await;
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
