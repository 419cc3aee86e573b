//! Durability: kill -9 of the real binary, graceful restarts with snapshots, torn tails.

use std::process::{Child, Command, Stdio};
use std::time::Duration;

use serde_json::{Value, json};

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

async fn start_binary(fx: &Fixture, port: u16) -> Daemon {
    let mut child = Command::new(env!("CARGO_BIN_EXE_xface-core"))
        .args(["--bind", &format!("127.0.0.1:{port}")])
        .arg("--data-dir")
        .arg(fx.path("data"))
        .arg("--scenario")
        .arg(fx.path("scenario.toml"))
        .arg("--token-file")
        .arg(fx.path("tokens.txt"))
        .arg("--model")
        .arg(fx.path("init.xfm"))
        .args(["--rate-per-s", "0"])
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
    app.stop().await;
    let snaps = std::fs::read_dir(fx.path("data"))
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with("snapshot-")
        })
        .count();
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
    assert_eq!(app.get_json("/status").await["reports"], 30);
    let (s, r) = app.report(1, 31, json!([])).await;
    assert_eq!((s, r["duplicate"].as_bool()), (200, Some(false)));
    app.stop().await;
}
