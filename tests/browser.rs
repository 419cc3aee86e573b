//! The live map in a real browser: Debian's Chromium, headless, driven over the DevTools
//! protocol (`headless_chrome`, no browser download), against a core with agents running
//! the main job's field scenario.
//!
//! Without Chromium (`$CHROME` or `/usr/bin/chromium`) the test says so and passes, unless
//! `XFACE_EXTERNAL=require` (as `.ci/run` sets, after installing it): then it fails.

use std::ffi::OsStr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use headless_chrome::protocol::cdp::Network;
use headless_chrome::protocol::cdp::Page::CaptureScreenshotFormatOption;
use headless_chrome::protocol::cdp::types::Event;
use headless_chrome::{Browser, LaunchOptions};
use xface_tests::{Core, free_port, missing_external, start_agent, trained_model, workspace_root};

/// The browser to drive, or why there is none.
pub fn chromium() -> Option<PathBuf> {
    let path = std::env::var_os("CHROME")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/usr/bin/chromium"));
    if path.exists() {
        return Some(path);
    }
    missing_external(&format!("no Chromium at {} (set CHROME)", path.display()));
    None
}

pub fn eval_string(tab: &headless_chrome::Tab, js: &str) -> String {
    tab.evaluate(js, false)
        .ok()
        .and_then(|r| r.value)
        .map(|v| match v {
            serde_json::Value::String(s) => s,
            other => other.to_string(),
        })
        .unwrap_or_default()
}

/// Debian's Chromium, headless, with what a test needs off (GPU, QUIC, background traffic).
pub fn launch(chrome: PathBuf, window: (u32, u32)) -> Browser {
    Browser::new(
        LaunchOptions::default_builder()
            .path(Some(chrome))
            .headless(true)
            .sandbox(false)
            .window_size(Some(window))
            .idle_browser_timeout(Duration::from_secs(120))
            .args(
                [
                    "--disable-gpu",
                    "--disable-quic",
                    "--no-first-run",
                    "--disable-background-networking",
                    "--disable-component-update",
                    "--disable-sync",
                ]
                .map(OsStr::new)
                .to_vec(),
            )
            .build()
            .expect("launch options"),
    )
    .expect("launch Chromium")
}

/// Waits until the page shows what `/status` says for `field`, within `limit`.
fn agrees_within(
    tab: &headless_chrome::Tab,
    core: &Core,
    element: &str,
    field: &str,
    limit: Duration,
) -> (String, String) {
    let want = core.get("/status").expect("/status")[field].to_string();
    let start = Instant::now();
    loop {
        let shown = eval_string(
            tab,
            &format!("document.getElementById('{element}').textContent.trim()"),
        );
        if shown == want {
            return (shown, want);
        }
        if start.elapsed() > limit {
            // The mission moved on meanwhile: compare against what it says now.
            let now = core.get("/status").expect("/status")[field].to_string();
            return (shown, now);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn the_live_map_matches_status_in_a_real_browser_and_asks_nothing_of_other_hosts() {
    let Some(chrome) = chromium() else { return };
    let root = workspace_root();
    let scenario = root.join("deploy/mission-field.toml");
    let model = trained_model().expect("agent-client/models/default.xfm");
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let core = Core::start(port, &dir.path().join("core"), &scenario, 7, &model);
    let mut agents: Vec<_> = (1..=8)
        .map(|id| {
            start_agent(
                &core.url(),
                id,
                &scenario,
                7,
                &dir.path().join(format!("agent-{id}")),
                &["--tick-ms", "150"],
            )
        })
        .collect();

    let browser = launch(chrome, (1400, 900));
    let tab = browser.new_tab().unwrap();
    let requested = Arc::new(Mutex::new(Vec::<String>::new()));
    let sink = Arc::clone(&requested);
    tab.add_event_listener(Arc::new(move |event: &Event| {
        if let Event::NetworkRequestWillBeSent(e) = event {
            sink.lock().unwrap().push(e.params.request.url.clone());
        }
    }))
    .unwrap();
    tab.call_method(Network::Enable {
        max_total_buffer_size: None,
        max_resource_buffer_size: None,
        max_post_data_size: None,
        report_direct_socket_traffic: None,
        enable_durable_messages: None,
    })
    .unwrap();

    let url = core.url() + "/";
    tab.navigate_to(&url).unwrap();
    tab.wait_until_navigated().unwrap();
    tab.wait_for_element_with_custom_timeout("body[data-live='1']", Duration::from_secs(20))
        .expect("the page went live");
    let first_draw_ms: f64 =
        eval_string(&tab, "document.getElementById('map').dataset.firstDrawMs")
            .parse()
            .expect("data-first-draw-ms");
    eprintln!("first full draw of the 35x35 mission at {first_draw_ms} ms after navigation start");

    // While the mission runs, the page keeps up with /status.
    let mut checks = 0;
    let mut moved = false;
    let started = Instant::now();
    let mut first_confirmed = None;
    while started.elapsed() < Duration::from_secs(40) {
        let (shown, want) = agrees_within(
            &tab,
            &core,
            "confirmed",
            "confirmed_survivors",
            Duration::from_secs(1),
        );
        assert_eq!(
            shown, want,
            "#confirmed disagrees with /status for over 1 s"
        );
        let (shown_a, want_a) = agrees_within(
            &tab,
            &core,
            "agents-active",
            "agents_active",
            Duration::from_secs(1),
        );
        assert_eq!(
            shown_a, want_a,
            "#agents-active disagrees with /status for over 1 s"
        );
        let n: u64 = shown.parse().unwrap();
        moved |= first_confirmed.is_some_and(|f| n > f);
        first_confirmed.get_or_insert(n);
        checks += 1;
        if checks >= 5 && moved {
            break;
        }
        std::thread::sleep(Duration::from_secs(2));
    }
    assert!(moved, "the confirmed count never moved on the page in 40 s");
    let sim_time: f64 = eval_string(&tab, "document.getElementById('sim-time').textContent")
        .trim()
        .parse()
        .expect("#sim-time is hours");
    assert!(sim_time > 0.0);

    // The canvas is drawn: a good share of its pixels are painted.
    let painted: f64 = eval_string(
        &tab,
        "(() => { const c = document.getElementById('map'); \
           const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; \
           let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; \
           return n / (c.width * c.height); })()",
    )
    .parse()
    .unwrap();
    assert!(painted > 0.5, "only {painted} of the map canvas is painted");

    let png = tab
        .capture_screenshot(CaptureScreenshotFormatOption::Png, None, None, true)
        .unwrap();
    let out = root.join("target/xface-screenshots");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("live-map.png"), &png).unwrap();
    eprintln!("screenshot: {}", out.join("live-map.png").display());

    let origin = format!("http://127.0.0.1:{port}/");
    let requests = requested.lock().unwrap().clone();
    assert!(!requests.is_empty(), "no request was seen at all");
    let foreign: Vec<_> = requests
        .iter()
        .filter(|u| !u.starts_with(&origin) && !u.starts_with("data:"))
        .collect();
    assert!(
        foreign.is_empty(),
        "the page asked other hosts: {foreign:?}"
    );

    // The same live mission's GeoJSON, checked by an independent parser and geodesy.
    check_geojson_independently(&core, &scenario, dir.path());

    for a in &mut agents {
        let _ = a.kill();
        let _ = a.wait();
    }
}

/// Runs `deploy/check_geojson.py` (PyPI `geojson` and `pyproj`) on `/v1/export/geojson`:
/// RFC 7946 rules, and every point where the scenario's `[geo]` puts its cell.
fn check_geojson_independently(core: &Core, scenario: &std::path::Path, dir: &std::path::Path) {
    // `.ci/run` installs both into a venv of its own and names its python here.
    let python = std::env::var("XFACE_GEO_PYTHON").unwrap_or_else(|_| "python3".into());
    let has_libs = std::process::Command::new(&python)
        .args(["-c", "import geojson, pyproj"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_libs {
        missing_external(
            "python3 with the geojson and pyproj packages is not installed \
             (the independent GeoJSON check)",
        );
        return;
    }
    let out = std::process::Command::new(&python)
        .arg(workspace_root().join("deploy/check_geojson.py"))
        .arg(format!("{}/v1/export/geojson", core.url()))
        .arg("--scenario")
        .arg(scenario)
        .args(["--seed", "7"])
        .current_dir(dir)
        .output()
        .expect("run check_geojson.py");
    let say = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    assert!(
        out.status.success(),
        "check_geojson.py failed:\n{}{}",
        say(&out.stdout),
        say(&out.stderr)
    );
    eprintln!("{}", say(&out.stdout).trim());
}
