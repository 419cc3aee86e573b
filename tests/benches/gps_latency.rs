//! From a GPS fix to the core's picture: how long after an NMEA cycle that moves the device
//! into a new cell does the core's `/status` show the agent there?
//!
//! The chain is the field one: NMEA over TCP into a real `gpsd`, its JSON into a real
//! `xface-agent --gpsd` (release build), a report over HTTP to a real `xface-core`, which
//! answers once the report is journaled and fsynced; `/status` is polled every 2 ms. The time
//! runs from writing the NMEA cycle to the first `/status` showing the new cell.
//!
//! `cargo bench -p xface-tests --bench gps_latency [-- --moves N --gap-ms MS]` (default 60
//! moves, one every 1000 ms as a 1 Hz receiver gives them). Needs gpsd, found as the tests
//! find it. Prints p50, p95 and max; the target is at most 1 s.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use xface_protocol::geo::GeoFrame;
use xface_protocol::picture::grid::{Cell, Dims};
use xface_protocol::scenario::Geo;
use xface_tests::gps_feed::{Gpsd, NmeaFeed, find_gpsd};
use xface_tests::{Core, KillOnDrop, binary, free_port, trained_model};

const ORIGIN: [f64; 2] = [38.2682, 140.8694];
const SIDE: u16 = 12;
const CELL_M: f64 = 20.0;

fn scenario_toml() -> String {
    format!(
        "name = \"gps-latency\"\nwidth = {SIDE}\nheight = {SIDE}\ncell_m = {CELL_M:.1}\n\
         speed_mps = 1.0\nhours = 8.0\nsurvivors = 6\ndetection_prob = 0.85\n\
         false_alarm_prob = 0.0\nscan_requirement = 2\nscan_range = 2\nscan_s = 60.0\n\
         obstacle_ratio = 0.1\nbase = [0, 0]\n\n[agents]\nresponder = 1\n\n\
         [geo]\norigin = [{}, {}]\nrotation_deg = 0.0\n",
        ORIGIN[0], ORIGIN[1]
    )
}

fn shown(core: &Core) -> Option<Cell> {
    let s = core.get("/status")?;
    let r = s["agents"]
        .as_array()?
        .iter()
        .find(|r| r["id"] == 1)?
        .clone();
    let p = r["position"].as_array()?;
    Some(Cell::new(
        u16::try_from(p.first()?.as_u64()?).ok()?,
        u16::try_from(p.get(1)?.as_u64()?).ok()?,
    ))
}

fn arg(name: &str, default: u64) -> u64 {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    // Nearest rank.
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

fn main() {
    // `cargo bench` passes `--bench`; a plain `cargo test --benches` run must not measure.
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let moves = arg("--moves", 60) as usize;
    let gap = Duration::from_millis(arg("--gap-ms", 1000));
    let exe = match find_gpsd() {
        Ok(p) => p,
        Err(e) => {
            eprintln!("gps_latency: no gpsd ({e}); nothing measured");
            return;
        }
    };
    let model = trained_model().expect("agent-client/models/default.xfm");
    let dir = tempfile::tempdir().expect("tempdir");
    let scenario = dir.path().join("gps.toml");
    std::fs::write(&scenario, scenario_toml()).expect("write scenario");
    let frame = GeoFrame::new(
        &Geo {
            origin: ORIGIN,
            rotation_deg: 0.0,
        },
        CELL_M,
        Dims::new(SIDE, SIDE),
    );

    let mut feed = NmeaFeed::bind().expect("NMEA feed");
    let gpsd_port = free_port();
    let _gpsd = Gpsd::start(&exe, gpsd_port, feed.port()).expect("start gpsd");
    feed.accept(Duration::from_secs(10))
        .expect("gpsd reads the feed");
    let core = Core::start(free_port(), &dir.path().join("core"), &scenario, 1, &model);
    // The scenario's own 20 s tick: reports between ticks are what a new cell triggers.
    let _agent = KillOnDrop(
        Command::new(binary("xface-agent", "xface-agent"))
            .args(["--id", "1", "--core", &core.url()])
            .arg("--scenario")
            .arg(&scenario)
            .args(["--seed", "1", "--gpsd", &format!("127.0.0.1:{gpsd_port}")])
            .arg("--data-dir")
            .arg(dir.path().join("agent"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start xface-agent"),
    );

    // A loop around the grid's inner ring, one cell per move.
    let ring: Vec<Cell> = (2..9)
        .map(|x| Cell::new(x, 2))
        .chain((3..9).map(|y| Cell::new(8, y)))
        .chain((2..8).rev().map(|x| Cell::new(x, 8)))
        .chain((3..8).rev().map(|y| Cell::new(2, y)))
        .collect();
    let at = |c: Cell| frame.cell_centre(c);
    // Until the agent has joined and the core shows it in the first cell.
    let t0 = Instant::now();
    while shown(&core) != Some(ring[0]) {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the agent never showed up"
        );
        let p = at(ring[0]);
        feed.fix(p.lat, p.lon).expect("feed");
        std::thread::sleep(Duration::from_millis(250));
    }
    let mut lat_ms = Vec::with_capacity(moves);
    let mut missed = 0;
    for k in 1..=moves {
        let cell = ring[k % ring.len()];
        let p = at(cell);
        let sent = Instant::now();
        feed.fix(p.lat, p.lon).expect("feed");
        let mut seen = None;
        while sent.elapsed() < gap.max(Duration::from_secs(3)) {
            if shown(&core) == Some(cell) {
                seen = Some(sent.elapsed());
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        match seen {
            Some(d) => lat_ms.push(d.as_secs_f64() * 1000.0),
            None => missed += 1,
        }
        if let Some(rest) = gap.checked_sub(sent.elapsed()) {
            std::thread::sleep(rest);
        }
    }
    lat_ms.sort_by(f64::total_cmp);
    if lat_ms.is_empty() {
        println!("gps_latency: no move was seen by the core ({missed} missed)");
        return;
    }
    println!(
        "gps_latency: {} moves ({} not seen within the gap), fix to /status: p50 {:.1} ms, p95 {:.1} ms, max {:.1} ms (target <= 1000 ms)",
        lat_ms.len(),
        missed,
        percentile(&lat_ms, 50.0),
        percentile(&lat_ms, 95.0),
        lat_ms[lat_ms.len() - 1]
    );
}
