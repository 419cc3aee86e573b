//! A responder's phone and the commander's live map, both in headless Chromium against a
//! real core: the phone's position emulated over the DevTools protocol (geolocation
//! override), walked toward the assigned target; each button pressed; a press made while the
//! link is down queued and sent once; a press timed to the live map; and the commander
//! rejecting a find from the live map (with the commander's token, not an agent's).
//!
//! Without Chromium the test says so and passes, unless `XFACE_EXTERNAL=require`.

use std::time::{Duration, Instant};

use headless_chrome::Tab;
use headless_chrome::protocol::cdp::{Browser as BrowserCdp, Emulation, Network};
use serde_json::{Value, json};
use xface_protocol::geo::{GeoFrame, LatLonDeg};
use xface_protocol::picture::grid::{Cell, Dims};
use xface_protocol::scenario::ScenarioFile;
use xface_tests::{Core, free_port, trained_model, workspace_root};

use crate::browser::{chromium, eval_string, launch};

const RESPONDER: &str = "responder-token-0001";
const OTHER: &str = "responder-token-0002";
const COMMANDER: &str = "commander-token-0009";

fn set_position(tab: &Tab, p: LatLonDeg) {
    let cmd: Emulation::SetGeolocationOverride =
        serde_json::from_value(json!({"latitude": p.lat, "longitude": p.lon, "accuracy": 3.0}))
            .expect("a geolocation override");
    tab.call_method(cmd).expect("set the emulated position");
}

fn offline(tab: &Tab, off: bool) {
    let cmd: Network::EmulateNetworkConditions = serde_json::from_value(json!({
        "offline": off, "latency": 0, "downloadThroughput": -1, "uploadThroughput": -1
    }))
    .expect("network conditions");
    tab.call_method(cmd).expect("set the network conditions");
}

fn wait_for(what: &str, limit: Duration, mut ok: impl FnMut() -> bool) -> Duration {
    let start = Instant::now();
    while !ok() {
        assert!(start.elapsed() < limit, "{what}: not within {limit:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
    start.elapsed()
}

/// Clicks an element through the page's own DOM (the tab need not be in front).
fn click(tab: &Tab, selector: &str) {
    let done = eval_string(
        tab,
        &format!(
            "(() => {{ const e = document.querySelector(\"{selector}\"); if (!e) return 'missing'; e.click(); return 'ok'; }})()"
        ),
    );
    assert_eq!(done, "ok", "{selector}");
}

fn text(tab: &Tab, id: &str) -> String {
    eval_string(
        tab,
        &format!("(document.getElementById('{id}') || {{}}).textContent || ''"),
    )
}

fn get(http: &reqwest::blocking::Client, url: &str, token: &str) -> Value {
    http.get(url)
        .bearer_auth(token)
        .send()
        .and_then(|r| r.json())
        .unwrap_or(Value::Null)
}

fn find_state(status: &Value, cell: Cell) -> Option<String> {
    status["finds"].as_array()?.iter().find_map(|f| {
        (f["cell"] == json!([cell.x, cell.y])).then(|| f["state"].as_str().unwrap_or("").to_owned())
    })
}

#[test]
fn a_responders_phone_guides_reports_and_queues_and_the_commander_judges_on_the_map() {
    let Some(chrome) = chromium() else { return };
    let root = workspace_root();
    let scenario_path = root.join("deploy/mission-field.toml");
    let src = std::fs::read_to_string(&scenario_path).unwrap();
    let scenario = ScenarioFile::parse(&src, "mission-field.toml")
        .unwrap()
        .resolve_seeded(7);
    let geo = scenario.geo.expect("the field scenario has [geo]");
    let frame = GeoFrame::new(
        &geo,
        scenario.cell_m,
        Dims::new(scenario.width, scenario.height),
    );
    let dir = tempfile::tempdir().unwrap();
    let tokens = dir.path().join("tokens");
    std::fs::write(
        &tokens,
        format!("1 {RESPONDER}\n2 {OTHER}\ncommander {COMMANDER}\n"),
    )
    .unwrap();
    let model = trained_model().expect("agent-client/models/default.xfm");
    let port = free_port();
    let core = Core::start_with(
        port,
        &dir.path().join("core"),
        &scenario_path,
        7,
        &model,
        &["--token-file", tokens.to_str().unwrap()],
    );
    let http = reqwest::blocking::Client::new();
    let base = core.url();
    let status = || get(&http, &format!("{base}/status"), RESPONDER);

    let browser = launch(chrome, (420, 860));
    let grant: BrowserCdp::GrantPermissions = serde_json::from_value(
        json!({"permissions": ["geolocation"], "origin": format!("http://127.0.0.1:{port}")}),
    )
    .unwrap();
    let phone = browser.new_tab().unwrap();
    phone.call_method(grant).unwrap();
    let start = frame.cell_centre(Cell::new(0, 0));
    set_position(&phone, start);
    phone
        .navigate_to(&format!("{base}/responder?token={RESPONDER}"))
        .unwrap();
    phone.wait_until_navigated().unwrap();
    // The token leaves the address bar; the first fix joins the responder and brings a target.
    wait_for(
        "a target MGRS on the phone",
        Duration::from_secs(20),
        || text(&phone, "target-mgrs").len() > 10,
    );
    assert!(!eval_string(&phone, "location.href").contains("token="));
    let assigned = get(&http, &format!("{base}/v1/responder/assignment"), RESPONDER);
    let target: Cell = serde_json::from_value(assigned["target"]["cell"].clone()).unwrap();
    let target_at = frame.cell_centre(target);
    let raw_mgrs = eval_string(&phone, "document.getElementById('target-mgrs').dataset.raw");
    assert_eq!(raw_mgrs, assigned["target"]["mgrs"].as_str().unwrap());
    let agent = status()["agents"][0].clone();
    assert_eq!(
        (agent["id"].as_u64(), agent["kind"].as_str()),
        (Some(1), Some("responder"))
    );

    // Walk toward the target: the distance shrinks, the bearing is the geodesic one (within
    // a degree: the page uses a sphere), and the core follows the phone's cell.
    let mut last = f64::INFINITY;
    for k in 0..=4 {
        let t = f64::from(k) / 5.0;
        let here = LatLonDeg {
            lat: start.lat + t * (target_at.lat - start.lat),
            lon: start.lon + t * (target_at.lon - start.lon),
        };
        set_position(&phone, here);
        let (want_deg, want_m) = frame.bearing_distance(here, target_at);
        wait_for(
            "the phone's guidance to follow",
            Duration::from_secs(5),
            || {
                text(&phone, "distance-m")
                    .parse::<f64>()
                    .is_ok_and(|d| (d - want_m).abs() <= 0.01 * want_m + 1.0)
            },
        );
        let shown: f64 = text(&phone, "distance-m").parse().unwrap();
        assert!(shown < last, "{shown} m is not nearer than {last} m");
        last = shown;
        if want_m > 5.0 {
            let deg: f64 = text(&phone, "bearing-deg").parse().unwrap();
            let off = (deg - want_deg).rem_euclid(360.0);
            assert!(off.min(360.0 - off) <= 1.0, "bearing {deg} vs {want_deg}");
        }
        let cell = frame.cell_at(here).unwrap();
        wait_for(
            "the core to place the phone",
            Duration::from_secs(5),
            || status()["agents"][0]["position"] == json!([cell.x, cell.y]),
        );
    }
    set_position(&phone, target_at);
    wait_for("the phone at the target", Duration::from_secs(5), || {
        text(&phone, "distance-m")
            .parse::<f64>()
            .is_ok_and(|d| d < 3.0)
    });
    wait_for(
        "the core to place the phone",
        Duration::from_secs(5),
        || status()["agents"][0]["position"] == json!([target.x, target.y]),
    );

    // The commander's live map beside it, in a browser of its own: a page in a background
    // tab gets no position updates and no animation frames.
    let desk = launch(chromium().unwrap(), (1400, 900));
    let map = desk.new_tab().unwrap();
    map.navigate_to(&format!("{base}/")).unwrap();
    map.wait_until_navigated().unwrap();
    map.wait_for_element_with_custom_timeout("body[data-live='1']", Duration::from_secs(20))
        .expect("the live map went live");

    // Searched, nobody: a responder's scan of the cell.
    let i = usize::from(target.y) * usize::from(scenario.width) + usize::from(target.x);
    let scans = |c: &Value| c["scans"][i].as_u64().unwrap_or(0);
    let before = scans(&get(&http, &format!("{base}/coverage"), RESPONDER));
    click(&phone, "#btn-nobody");
    wait_for(
        "the scan to reach /coverage",
        Duration::from_secs(5),
        || scans(&get(&http, &format!("{base}/coverage"), RESPONDER)) == before + 1,
    );

    // Found someone, at several cells: each a verified find, timed from the press to the
    // live map's finds list.
    // Free cells only: the field scenario's buildings are obstacles, where nobody is placed.
    let coverage = get(&http, &format!("{base}/coverage"), RESPONDER);
    let w = usize::from(scenario.width);
    let free = |c: Cell| coverage["obstacles"][usize::from(c.y) * w + usize::from(c.x)] == false;
    let row: Vec<Cell> = (0..scenario.width)
        .map(|x| Cell::new(x, 20))
        .filter(|&c| free(c))
        .collect();
    assert!(row.len() >= 10, "{row:?}");
    let mut latencies = Vec::new();
    for &cell in &row[..8] {
        set_position(&phone, frame.cell_centre(cell));
        wait_for(
            "the core to place the phone",
            Duration::from_secs(5),
            || status()["agents"][0]["position"] == json!([cell.x, cell.y]),
        );
        let selector = format!("#find-{}-{}[data-state='verified']", cell.x, cell.y);
        let pressed = Instant::now();
        click(&phone, "#btn-found");
        wait_for(
            "the verified find on the live map",
            Duration::from_secs(10),
            || {
                eval_string(
                    &map,
                    &format!("String(!!document.querySelector(\"{selector}\"))"),
                ) == "true"
            },
        );
        latencies.push(pressed.elapsed());
        assert_eq!(find_state(&status(), cell).as_deref(), Some("verified"));
    }
    latencies.sort();
    let p50 = latencies[latencies.len() / 2];
    let p95 = latencies[(latencies.len() * 95).div_ceil(100) - 1];
    eprintln!(
        "responder press to live map: p50 {} ms, p95 {} ms, max {} ms over {} presses",
        p50.as_millis(),
        p95.as_millis(),
        latencies.last().unwrap().as_millis(),
        latencies.len()
    );

    // Can't reach: the cell leaves planning, shows blocked on the map and in the log.
    let hazard = row[8];
    set_position(&phone, frame.cell_centre(hazard));
    wait_for(
        "the core to place the phone",
        Duration::from_secs(5),
        || status()["agents"][0]["position"] == json!([hazard.x, hazard.y]),
    );
    click(&phone, "#btn-blocked");
    wait_for(
        "the blocked cell on the live map",
        Duration::from_secs(5),
        || text(&map, "blocked-list").contains(&format!("[{}, {}]", hazard.x, hazard.y)),
    );

    // The link goes down: a press waits in the queue, then goes once when it is back.
    offline(&phone, true);
    let nobody_at = row[9];
    set_position(&phone, frame.cell_centre(nobody_at));
    std::thread::sleep(Duration::from_millis(300));
    click(&phone, "#btn-nobody");
    wait_for("the press queued", Duration::from_secs(5), || {
        text(&phone, "queue").contains("waiting")
    });
    offline(&phone, false);
    wait_for("the queue sent", Duration::from_secs(30), || {
        text(&phone, "queue").contains("nothing waiting")
    });
    let log = http
        .get(format!("{base}/v1/export/ics214"))
        .bearer_auth(COMMANDER)
        .send()
        .unwrap()
        .text()
        .unwrap();
    let searched_there = log
        .lines()
        .filter(|l| {
            l.contains(",searched,")
                && l.contains(&format!("\"({}, {})\"", nobody_at.x, nobody_at.y))
        })
        .count();
    assert_eq!(searched_there, 1, "{log}");
    assert!(
        log.lines()
            .any(|l| l.contains(",blocked,") && l.contains("agent 1"))
    );

    // The commander on the live map: a pending find from another responder's report, rejected
    // with the commander's token (the page asks for it on the 401).
    let pending = (0..scenario.width)
        .map(|x| Cell::new(x, 5))
        .find(|&c| free(c))
        .unwrap();
    let at = json!([pending.x, pending.y]);
    let join = json!({"kind": "responder", "position": at, "battery": 1.0});
    let r = http
        .post(format!("{base}/v1/agents/2/join"))
        .bearer_auth(OTHER)
        .json(&join)
        .send()
        .unwrap();
    assert!(r.status().is_success());
    let report = json!({"seq": 1, "step": 1, "position": at, "battery": 1.0,
        "scans": [{"cell": at, "detected": true}]});
    let r = http
        .post(format!("{base}/v1/agents/2/report"))
        .bearer_auth(OTHER)
        .json(&report)
        .send()
        .unwrap();
    assert!(r.status().is_success());
    let reject = format!("#reject-{}-{}", pending.x, pending.y);
    map.wait_for_element_with_custom_timeout(&reject, Duration::from_secs(10))
        .expect("the live map offers a verdict on the pending find");
    click(&map, &reject);
    map.wait_for_element_with_custom_timeout("#cmd-auth:not([hidden])", Duration::from_secs(5))
        .expect("the map asks for the commander's token");
    eval_string(
        &map,
        &format!("document.getElementById('commander-token').value = '{COMMANDER}'"),
    );
    click(&map, "#commander-save");
    click(&map, &reject);
    wait_for("the rejection in /status", Duration::from_secs(5), || {
        find_state(&status(), pending).as_deref() == Some("rejected")
    });
    map.wait_for_element_with_custom_timeout(
        &format!("#find-{}-{}[data-state='rejected']", pending.x, pending.y),
        Duration::from_secs(5),
    )
    .expect("the live map shows the rejection");
    // An agent's token cannot judge: 403.
    let r = http
        .post(format!("{base}/v1/finds/verdict"))
        .bearer_auth(OTHER)
        .json(&json!({"cell": at, "verdict": "verified"}))
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 403);
}
