//! Positions from GPS: a real `gpsd` reading NMEA that this test serves along a known path,
//! a real `xface-agent --gpsd` and a real core. The core's picture must follow the path
//! within one cell; when the fix goes (no-fix sentences, then silence) the core must show the
//! position stale and keep it where the last fix was.
//!
//! Without gpsd (`XFACE_GPSD` or `GPSD`, `gpsd` on PATH, or `/usr/sbin/gpsd`; Debian package
//! `gpsd`) the test says why and passes, unless `XFACE_EXTERNAL=require`.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use xface_protocol::geo::GeoFrame;
use xface_protocol::picture::grid::{Cell, Dims};
use xface_protocol::scenario::Geo;
use xface_tests::gps_feed::{Gpsd, NmeaFeed, find_gpsd};
use xface_tests::small_geo::{CELL_M, ORIGIN, ROTATION_DEG, SIDE, scenario_toml as small_scenario};
use xface_tests::{Core, KillOnDrop, binary, free_port, missing_external, trained_model};

/// Wall time of the agent's tick: the scenario's 20 s tick, sped up so a scan (3 ticks)
/// finishes while the test dwells.
const TICK_MS: u64 = 500;
/// The agent's `--gps-stale-s`.
const STALE_S: f64 = 2.0;

fn scenario_toml() -> String {
    small_scenario("gps", "responder = 1")
}

fn frame() -> GeoFrame {
    GeoFrame::new(
        &Geo {
            origin: ORIGIN,
            rotation_deg: ROTATION_DEG,
        },
        CELL_M,
        Dims::new(SIDE, SIDE),
    )
}

/// East along row 2, then south down column 8.
fn path() -> Vec<Cell> {
    let mut p: Vec<Cell> = (2..=8).map(|x| Cell::new(x, 2)).collect();
    p.extend((3..=6).map(|y| Cell::new(8, y)));
    p
}

/// The agent's `/status` row, if the core knows it.
fn row(core: &Core, id: u32) -> Option<serde_json::Value> {
    core.get("/status")?["agents"]
        .as_array()?
        .iter()
        .find(|r| r["id"] == id)
        .cloned()
}

fn cell_of(row: &serde_json::Value) -> Option<Cell> {
    let p = row["position"].as_array()?;
    Some(Cell::new(
        u16::try_from(p.first()?.as_u64()?).ok()?,
        u16::try_from(p.get(1)?.as_u64()?).ok()?,
    ))
}

fn chebyshev(a: Cell, b: Cell) -> u16 {
    a.x.abs_diff(b.x).max(a.y.abs_diff(b.y))
}

/// A point inside `cell`, off its centre as a real fix would be (a quarter cell at most).
fn inside(f: &GeoFrame, cell: Cell, k: usize) -> (f64, f64) {
    let dx = [0.2, -0.15, 0.1, -0.25][k % 4];
    let dy = [-0.1, 0.2, -0.2, 0.05][k % 4];
    let p = f.point(f64::from(cell.x) + dx, f64::from(cell.y) + dy);
    (p.lat, p.lon)
}

#[test]
fn the_cores_picture_follows_a_gps_path_and_shows_a_lost_fix_stale() {
    let exe = match find_gpsd() {
        Ok(p) => p,
        Err(e) => return missing_external(&format!("gpsd: {e}")),
    };
    let Some(model) = trained_model() else {
        return missing_external("no trained model (agent-client/models/default.xfm)");
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let scenario = dir.path().join("gps.toml");
    std::fs::write(&scenario, scenario_toml()).expect("write scenario");
    let f = frame();
    let started = Instant::now();

    let mut feed = NmeaFeed::bind().expect("NMEA feed");
    let gpsd_port = free_port();
    let _gpsd = Gpsd::start(&exe, gpsd_port, feed.port()).expect("start gpsd");
    feed.accept(Duration::from_secs(10))
        .expect("gpsd reads the feed");

    let core_port = free_port();
    let core = Core::start(core_port, &dir.path().join("core"), &scenario, 3, &model);
    let out = dir.path().join("agent.out");
    let _agent = KillOnDrop(
        Command::new(binary("xface-agent", "xface-agent"))
            .args(["--id", "1", "--core", &core.url()])
            .arg("--scenario")
            .arg(&scenario)
            .args(["--seed", "3", "--tick-ms", &TICK_MS.to_string()])
            .args(["--gpsd", &format!("127.0.0.1:{gpsd_port}")])
            .args(["--gps-stale-s", &STALE_S.to_string()])
            .arg("--data-dir")
            .arg(dir.path().join("agent"))
            .stdout(Stdio::from(std::fs::File::create(&out).expect("agent.out")))
            .stderr(Stdio::null())
            .spawn()
            .expect("start xface-agent"),
    );

    // Walk the path: fixes five times a second in each cell until the core shows it there.
    // Every position the core shows on the way is within one cell of the fix being fed.
    let mut k = 0;
    let mut latest = Duration::ZERO;
    for (i, &cell) in path().iter().enumerate() {
        // The first cell also waits for the agent to start, fetch its model and join.
        let limit = Duration::from_secs(if i == 0 { 40 } else { 8 });
        let t0 = Instant::now();
        let mut last_sent: Option<Instant> = None;
        loop {
            if last_sent.is_none_or(|t| t.elapsed() >= Duration::from_millis(200)) {
                let (lat, lon) = inside(&f, cell, k);
                k += 1;
                feed.fix(lat, lon).expect("feed a fix");
                last_sent = Some(Instant::now());
            }
            if let Some(r) = row(&core, 1)
                && let Some(shown) = cell_of(&r)
            {
                if i > 0 {
                    assert!(
                        chebyshev(shown, cell) <= 1,
                        "the core shows {shown} while the fix is in {cell}"
                    );
                }
                if shown == cell {
                    assert_eq!(r["position_stale"], false, "{r}");
                    assert!(r["position_accuracy_m"].as_f64().is_some(), "{r}");
                    break;
                }
            }
            assert!(
                t0.elapsed() < limit,
                "the core did not show the agent in {cell} within {limit:?} (row: {:?}); agent said:\n{}",
                row(&core, 1),
                std::fs::read_to_string(&out).unwrap_or_default()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        if i == 0 {
            eprintln!("agent in its first cell after {:?}", started.elapsed());
        } else {
            latest = latest.max(t0.elapsed());
        }
    }
    eprintln!("slowest cell change seen by the core: {latest:?}");
    let end = *path().last().expect("a path");

    // Stay: the agent scans where it stands (three ticks in one fixed cell is a scan).
    let dwell = Instant::now();
    while dwell.elapsed() < Duration::from_millis(3 * TICK_MS + 1500) {
        let (lat, lon) = inside(&f, end, k);
        k += 1;
        feed.fix(lat, lon).expect("feed a fix");
        std::thread::sleep(Duration::from_millis(200));
    }
    let r = row(&core, 1).expect("the agent's row");
    assert!(
        r["scans"].as_u64() > Some(0),
        "no scans at the fixed cell: {r}"
    );
    assert_eq!(r["next_target"].as_array().map(Vec::len), Some(2), "{r}");

    // The receiver loses the fix: the core shows the position stale, and where it was.
    lost_fix_is_stale(&core, end, Duration::from_secs(5), || {
        feed.no_fix().expect("feed no fix");
    });
    // A fix again, then the receiver falls silent: stale after --gps-stale-s.
    let t0 = Instant::now();
    loop {
        let (lat, lon) = inside(&f, end, k);
        k += 1;
        feed.fix(lat, lon).expect("feed a fix");
        std::thread::sleep(Duration::from_millis(200));
        if row(&core, 1).is_some_and(|r| r["position_stale"] == false) {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "the fix came back unseen"
        );
    }
    lost_fix_is_stale(&core, end, Duration::from_secs_f64(STALE_S + 3.0), || {});

    eprintln!("done after {:?}", started.elapsed());
    let said = std::fs::read_to_string(&out).unwrap_or_default();
    assert!(said.contains("gps: first fix"), "{said}");
    assert!(said.contains("guidance: go to cell"), "{said}");
    assert!(said.contains("gps: NO FIX"), "{said}");
}

/// Calls `step` every 200 ms until the core shows agent 1 stale (within `limit`), then two
/// seconds more: the position never leaves `at`, and its age grows.
fn lost_fix_is_stale(core: &Core, at: Cell, limit: Duration, mut step: impl FnMut()) {
    let t0 = Instant::now();
    let mut stale_since: Option<(Instant, f64)> = None;
    loop {
        step();
        std::thread::sleep(Duration::from_millis(200));
        let r = row(core, 1).expect("the agent's row");
        assert_eq!(
            cell_of(&r),
            Some(at),
            "the position moved without a fix: {r}"
        );
        if r["position_stale"] == true {
            let age = r["position_age_s"].as_f64().expect("an age");
            match stale_since {
                None => stale_since = Some((Instant::now(), age)),
                Some((since, first)) if since.elapsed() > Duration::from_secs(2) => {
                    assert!(age > first, "the fix's age does not grow: {r}");
                    return;
                }
                Some(_) => {}
            }
        } else {
            assert!(
                stale_since.is_none(),
                "stale, then fixed without a fix: {r}"
            );
        }
        assert!(
            stale_since.is_some() || t0.elapsed() < limit,
            "not shown stale within {limit:?}: {r}"
        );
    }
}

/// `--gpsd` on a scenario without `[geo]` fails at once, saying what is missing.
#[test]
fn gpsd_without_geo_is_refused_with_the_reason() {
    let scenario = xface_tests::workspace_root().join("scenarios/eval/A.toml");
    let dir = tempfile::tempdir().expect("tempdir");
    let out = Command::new(binary("xface-agent", "xface-agent"))
        .args(["--id", "1", "--core", "http://127.0.0.1:9"])
        .arg("--scenario")
        .arg(&scenario)
        .args(["--gpsd", "127.0.0.1:9"])
        .arg("--data-dir")
        .arg(dir.path().join("a"))
        .output()
        .expect("run xface-agent");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("[geo]") && err.contains("A.toml"), "{err}");
}
