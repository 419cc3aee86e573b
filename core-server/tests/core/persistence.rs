//! Durability: kill -9 of the real binary, graceful restarts with snapshots, torn tails.

use std::process::{Child, Command, Stdio};
use std::time::Duration;

use serde_json::{Value, json};
use xface_protocol::picture::belief::PriorModel;

use crate::disk_fault::{ignoring_xfsz, journal_bytes, limit_file_size};
use crate::federation::{envelope, global, model_bytes, params, upload};
use crate::harness::{Fixture, TestApp, free_cells};

struct Daemon {
    child: Child,
    app: TestApp,
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The binary with the fixture's paths and `extra` flags.
fn core_command(fx: &Fixture, port: u16, extra: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_xface-core"));
    cmd.args(["--bind", &format!("127.0.0.1:{port}")])
        .arg("--data-dir")
        .arg(fx.path("data"))
        .arg("--scenario")
        .arg(fx.path("scenario.toml"))
        .arg("--token-file")
        .arg(fx.path("tokens.txt"))
        .arg("--model")
        .arg(fx.path("init.xfm"))
        .args(["--rate-per-s", "0"])
        .args(extra)
        .env_remove("XFACE_PRIOR");
    cmd
}

async fn start_binary(fx: &Fixture, port: u16) -> Daemon {
    start_binary_with(fx, port, &[]).await
}

async fn start_binary_with(fx: &Fixture, port: u16, extra: &[&str]) -> Daemon {
    let mut child = core_command(fx, port, extra)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let app = TestApp::remote(format!("127.0.0.1:{port}").parse().unwrap());
    for _ in 0..100 {
        if let Ok(r) = app.http.get(app.url("/health")).send().await {
            if r.status() == 200 {
                return Daemon { child, app };
            }
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let _ = child.kill();
    let _ = child.wait();
    panic!("daemon did not come up");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kill_dash_nine_loses_nothing_acknowledged() {
    let fx = Fixture::new();
    std::fs::write(fx.path("init.xfm"), model_bytes(&params(1.0), 0)).unwrap();
    let port = free_port();
    let mut d = start_binary(&fx, port).await;
    let cov = d.app.get_json("/coverage").await;
    let free = free_cells(&cov);
    d.app.join(1).await;
    d.app.join(2).await;
    for seq in 1..=20u64 {
        let c = free[seq as usize % free.len()];
        let (s, _) = d
            .app
            .report(1, seq, json!([{"cell": c, "detected": seq % 5 == 0}]))
            .await;
        assert_eq!(s, 200);
    }
    assert_eq!(
        upload(&d.app, 1, envelope(1, 0, 0, &params(3.0))).await.0,
        200
    );
    assert_eq!(
        upload(&d.app, 2, envelope(2, 0, 0, &params(5.0))).await.0,
        200
    );
    // Round 1 is open with one upload when the core dies.
    assert_eq!(
        upload(&d.app, 1, envelope(1, 1, 1, &params(4.0))).await.0,
        200
    );
    let before_status: Value = d.app.get_json("/status").await;
    let before_cov: Value = d.app.get_json("/coverage").await;
    let (before_version, before_model) = global(&d.app).await;
    d.child.kill().unwrap(); // SIGKILL
    d.child.wait().unwrap();

    let mut d = start_binary(&fx, port).await;
    let after_status = d.app.get_json("/status").await;
    let after_cov = d.app.get_json("/coverage").await;
    for key in [
        "reports",
        "confirmed_survivors",
        "coverage_ratio",
        "model_version",
        "rounds",
        "sim_time_s",
        "map_version",
        "belief",
    ] {
        assert_eq!(before_status[key], after_status[key], "{key}");
    }
    for key in ["scans", "heatmap", "confirmed", "confirmations"] {
        assert_eq!(before_cov[key], after_cov[key], "{key}");
    }
    let (v, m) = global(&d.app).await;
    assert_eq!((v, &m), (before_version, &before_model));
    // The open round's upload survived: a retry is a duplicate.
    let (s, r) = upload(&d.app, 1, envelope(1, 1, 1, &params(4.0))).await;
    assert_eq!((s, r["duplicate"].as_bool()), (200, Some(true)), "{r}");
    // Acknowledged seqs stay acknowledged.
    let (s, r) = d.app.report(1, 20, json!([])).await;
    assert_eq!((s, r["duplicate"].as_bool()), (200, Some(true)));
    assert_eq!(d.app.join(1).await["last_seq"], 20);
    d.child.kill().unwrap();
    d.child.wait().unwrap();
}

/// A prior model that is not uniform (and says which version it is).
fn prior_file(fx: &Fixture) -> String {
    let mut weights = [0.0; 8];
    weights[0] = 1.5; // blocked_r1: survivors near obstacles
    weights[6] = -1.0; // base_distance: and near the base
    let model = PriorModel {
        weights,
        version: 4,
    };
    let path = fx.path("prior.xfm");
    std::fs::write(&path, model.to_model("test").unwrap().to_bytes().unwrap()).unwrap();
    path.display().to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_core_holds_the_same_belief_and_heatmap() {
    let fx = Fixture::new();
    std::fs::write(fx.path("init.xfm"), model_bytes(&params(1.0), 0)).unwrap();
    let prior = prior_file(&fx);
    let flags = ["--prior", prior.as_str(), "--snapshot-every", "9"];
    let port = free_port();
    let mut d = start_binary_with(&fx, port, &flags).await;
    let cov = d.app.get_json("/coverage").await;
    let heat: Vec<f64> = serde_json::from_value(cov["heatmap"].clone()).unwrap();
    let free = free_cells(&cov);
    let spread = free.iter().map(|c| heat[(c[1] * 10 + c[0]) as usize]);
    let (lo, hi) = spread.fold((1.0f64, 0.0f64), |(lo, hi), h| (lo.min(h), hi.max(h)));
    assert!(
        hi > 1.5 * lo,
        "the prior file's prior is not uniform: {lo}..{hi}"
    );
    d.app.join(1).await;
    d.app.join(2).await;
    // 24 reports of 8 scans (a snapshot every 9 records, refits every 64 scans), a few
    // detections among them.
    for seq in 1..=12u64 {
        for id in [1, 2] {
            let scans: Vec<Value> = (0..8u64)
                .map(|k| {
                    let c = free[((seq * 16 + u64::from(id) * 8 + k) as usize) % free.len()];
                    json!({"cell": c, "detected": (seq + k) % 11 == 0})
                })
                .collect();
            let (s, r) = d.app.report(id, seq, json!(scans)).await;
            assert_eq!(s, 200, "{r}");
        }
    }
    let before = d.app.get_json("/status").await["belief"].clone();
    let before_cov = d.app.get_json("/coverage").await;
    assert!(before["refits"].as_u64().unwrap() >= 2, "{before}");
    assert_eq!(before["prior_version"], 4);
    d.child.kill().unwrap(); // SIGKILL: the newest snapshot plus the journal after it
    d.child.wait().unwrap();

    let mut d = start_binary_with(&fx, port, &flags).await;
    assert_eq!(d.app.get_json("/status").await["belief"], before);
    let after_cov = d.app.get_json("/coverage").await;
    for key in ["heatmap", "scans", "confirmed"] {
        assert_eq!(before_cov[key], after_cov[key], "{key}");
    }
    // The restored belief keeps folding like the one before the restart.
    let (s, r) = d
        .app
        .report(1, 13, json!([{"cell": free[0], "detected": false}]))
        .await;
    assert_eq!(s, 200, "{r}");
    assert_eq!(r["belief"]["prior_version"], 4);
    d.child.kill().unwrap();
    d.child.wait().unwrap();
}

#[test]
fn a_bad_prior_file_is_a_one_line_startup_error_naming_it() {
    let fx = Fixture::new();
    std::fs::write(fx.path("init.xfm"), model_bytes(&params(1.0), 0)).unwrap();
    let bad = fx.path("bad-prior.xfm");
    std::fs::write(&bad, b"not a model").unwrap();
    for path in [bad, fx.path("missing-prior.xfm")] {
        let name = path.display().to_string();
        let out = core_command(&fx, free_port(), &["--prior", &name])
            .output()
            .unwrap();
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        let last = err.lines().last().unwrap_or_default();
        assert!(
            last.starts_with("xface-core: ") && last.contains(&name),
            "{err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[tokio::test]
async fn graceful_restart_through_snapshots_and_a_torn_tail() {
    let fx = Fixture::new();
    let mut settings = fx.settings();
    settings.snapshot_every = 7;
    let app = TestApp::spawn(settings.clone()).await;
    app.join(1).await;
    for seq in 1..=30u64 {
        app.report(1, seq, json!([{"cell": [0, 0], "detected": false}]))
            .await;
    }
    let before = app.get_json("/coverage").await;
    let before_belief = app.get_json("/status").await["belief"].clone();
    app.stop().await;
    let snaps = fx.snapshots();
    assert_eq!(snaps, 1, "old snapshots are pruned");
    // A torn write at the end of the journal is cut off, never loaded.
    let seg = std::fs::read_dir(fx.path("data"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("journal-")
        })
        .unwrap();
    let mut bytes = std::fs::read(&seg).unwrap();
    bytes.extend_from_slice(&[200, 0, 0, 0, 1, 2, 3, 4, 5]);
    std::fs::write(&seg, bytes).unwrap();
    let app = TestApp::spawn(settings).await;
    let after = app.get_json("/coverage").await;
    assert_eq!(before["scans"], after["scans"]);
    assert_eq!(before["heatmap"], after["heatmap"]);
    let status = app.get_json("/status").await;
    assert_eq!(status["reports"], 30);
    assert_eq!(status["belief"], before_belief);
    let (s, r) = app.report(1, 31, json!([])).await;
    assert_eq!((s, r["duplicate"].as_bool()), (200, Some(false)));
    app.stop().await;
}

async fn counter(app: &TestApp, name: &str) -> f64 {
    let text = app.get_text("/metrics").await;
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.trim().parse().ok())
        .unwrap_or_else(|| panic!("{name} not in /metrics:\n{text}"))
}

/// A disk that refuses writes for a while (a file-size limit, as a full or failing disk
/// would): writes are answered 503 and nothing is applied, then the core recovers in process
/// from its journal, and every acknowledged scan is there exactly once, also after a SIGKILL.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failing_disk_answers_503_then_the_core_recovers_by_itself() {
    let fx = Fixture::new();
    std::fs::write(fx.path("init.xfm"), model_bytes(&params(1.0), 0)).unwrap();
    let port = free_port();
    let mut child = ignoring_xfsz(&core_command(&fx, port, &[]))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let app = TestApp::remote(format!("127.0.0.1:{port}").parse().unwrap());
    let mut up = false;
    for _ in 0..100 {
        if app.http.get(app.url("/health")).send().await.is_ok() {
            up = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(up, "daemon did not come up");
    let free = free_cells(&app.get_json("/coverage").await);
    app.join(1).await;
    let mut acked = 0u64;
    let mut seq = 0u64;
    for _ in 0..10 {
        seq += 1;
        let (s, _) = app
            .report(
                1,
                seq,
                json!([{"cell": free[seq as usize], "detected": false}]),
            )
            .await;
        assert_eq!(s, 200);
        acked += 1;
    }

    limit_file_size(child.id(), Some(journal_bytes(&fx.path("data"))));
    seq += 1;
    let refused_seq = seq;
    let refused = json!([{"cell": free[seq as usize], "detected": false}]);
    let (s, r) = app.report(1, refused_seq, refused.clone()).await;
    assert_eq!(s, 503, "{r}");
    assert_eq!(r["error"], "unavailable");
    // Still refused while the disk fails, and the refused scan is not in the picture.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let (s, _) = app.report(1, refused_seq, refused.clone()).await;
    assert_eq!(s, 503);
    let health = app.http.get(app.url("/health")).send().await.unwrap();
    assert_eq!(health.status(), 503);
    assert!(counter(&app, "xface_journal_failures_total").await >= 1.0);

    limit_file_size(child.id(), None);
    let mut recovered = false;
    for _ in 0..60 {
        let (s, r) = app.report(1, refused_seq, refused.clone()).await;
        if s == 200 {
            assert_eq!(
                r["duplicate"], false,
                "the refused report was never applied"
            );
            recovered = true;
            break;
        }
        assert_eq!(s, 503, "{r}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(
        recovered,
        "the core did not recover within 6 s of the disk's return"
    );
    acked += 1;
    assert!(counter(&app, "xface_store_recoveries_total").await >= 1.0);
    let status = app.get_json("/status").await;
    assert_eq!(status["reports"], acked);
    let agent = &status["agents"][0];
    assert_eq!(agent["last_seq"], refused_seq);
    let scans_before = app.get_json("/coverage").await["scans"].clone();
    let total: u64 = scans_before
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap_or(0))
        .sum();
    assert_eq!(total, acked, "every acknowledged scan exactly once");

    // And it is all on disk: a SIGKILL and a restart give the same picture.
    child.kill().unwrap();
    child.wait().unwrap();
    let mut d = start_binary(&fx, port).await;
    assert_eq!(d.app.get_json("/coverage").await["scans"], scans_before);
    assert_eq!(d.app.get_json("/status").await["reports"], acked);
    d.child.kill().unwrap();
    d.child.wait().unwrap();
}
