//! People in the loop against a real core: the commander's verdicts (and only the
//! commander's), their effect on the belief and `/status`, the ICS exports, and a restart.

use serde_json::{Value, json};

use crate::harness::{Fixture, TestApp, free_cells, token};

const COMMANDER: &str = "commander-secret-1";

fn fixture() -> Fixture {
    let fx = Fixture::new();
    let path = fx.path("tokens.txt");
    let mut tokens = std::fs::read_to_string(&path).unwrap();
    tokens.push_str(&format!("commander {COMMANDER}\n"));
    std::fs::write(&path, tokens).unwrap();
    fx
}

async fn verdict(app: &TestApp, bearer: Option<&str>, body: &Value) -> (u16, Value) {
    let mut req = app.http.post(app.url("/v1/finds/verdict")).json(body);
    if let Some(t) = bearer {
        req = req.bearer_auth(t);
    }
    let r = req.send().await.unwrap();
    let status = r.status().as_u16();
    (status, r.json().await.unwrap_or(Value::Null))
}

fn find_at(status: &Value, cell: [u64; 2]) -> Option<Value> {
    status["finds"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["cell"] == json!(cell))
        .cloned()
}

fn csv_rows(text: &str) -> Vec<Vec<String>> {
    csv::Reader::from_reader(text.as_bytes())
        .records()
        .map(|r| r.unwrap().iter().map(str::to_owned).collect())
        .collect()
}

#[tokio::test]
async fn the_commander_judges_finds_the_belief_follows_and_the_log_keeps_it() {
    let fx = fixture();
    let app = TestApp::spawn(fx.settings()).await;
    app.join(1).await;
    let cells = free_cells(&app.get_json("/coverage").await);
    let (a, b, c, empty) = (cells[10], cells[20], cells[30], cells[40]);
    // Positives at a until confirmed, one each at b and c (pending), and empty looks around.
    let mut scans = vec![json!({"cell": a, "detected": true}); 6];
    scans.push(json!({"cell": b, "detected": true}));
    scans.push(json!({"cell": c, "detected": true}));
    // Three looks at each of twenty cells: with the rest, past the belief's refit period, so
    // the "before" below is a refitted belief and the verdict's refit compares like with like.
    for _ in 0..3 {
        scans.extend(
            cells[50..70]
                .iter()
                .map(|e| json!({"cell": e, "detected": false})),
        );
    }
    let (s, _) = app.report(1, 1, Value::Array(scans)).await;
    assert_eq!(s, 200);
    let before = app.get_json("/status").await;
    assert_eq!(find_at(&before, a).unwrap()["state"], "confirmed");
    assert_eq!(find_at(&before, b).unwrap()["state"], "pending");
    let reject_a =
        json!({"cell": a, "verdict": "rejected", "note": "searched by the dog team, nobody"});
    // Only the commander: none, unknown, an agent's token.
    assert_eq!(verdict(&app, None, &reject_a).await.0, 401);
    assert_eq!(
        verdict(&app, Some("not-a-token-at-all"), &reject_a).await.0,
        401
    );
    let (s, body) = verdict(&app, Some(&token(1)), &reject_a).await;
    assert_eq!(s, 403, "{body}");
    assert!(
        body["detail"].as_str().unwrap().contains("commander"),
        "{body}"
    );
    // Bad input: off the grid, a cell nobody detected, a note too long or with a control
    // character.
    let off = json!({"cell": [99, 99], "verdict": "verified"});
    assert_eq!(verdict(&app, Some(COMMANDER), &off).await.0, 422);
    let nobody = json!({"cell": empty, "verdict": "verified"});
    assert_eq!(verdict(&app, Some(COMMANDER), &nobody).await.0, 409);
    let long = json!({"cell": a, "verdict": "rejected", "note": "x".repeat(501)});
    assert_eq!(verdict(&app, Some(COMMANDER), &long).await.0, 422);
    let bell = json!({"cell": a, "verdict": "rejected", "note": "ring\u{7}"});
    assert_eq!(verdict(&app, Some(COMMANDER), &bell).await.0, 422);
    // The rejection: the find is rejected, no longer a confirmed survivor, and the belief
    // counts its positives as false alarms.
    let (s, body) = verdict(&app, Some(COMMANDER), &reject_a).await;
    assert_eq!(
        (s, &body["state"], &body["unchanged"]),
        (200, &json!("rejected"), &json!(false))
    );
    let after = app.get_json("/status").await;
    let fa = |st: &Value| st["belief"]["false_alarm_prob"].as_f64().unwrap();
    assert!(
        fa(&after) > fa(&before),
        "{} <= {}",
        fa(&after),
        fa(&before)
    );
    let posterior =
        |st: &Value, c: [u64; 2]| find_at(st, c).map_or(0.0, |f| f["posterior"].as_f64().unwrap());
    // The other finds' positives are believed less.
    assert!(posterior(&after, c) < posterior(&before, c));
    eprintln!(
        "rejecting a confirmed find: false-alarm estimate {:.4} -> {:.4}; pending find {:.3} -> {:.3}",
        fa(&before),
        fa(&after),
        posterior(&before, b),
        posterior(&after, b)
    );
    assert_eq!(
        after["confirmed_survivors"].as_u64().unwrap() + 1,
        before["confirmed_survivors"].as_u64().unwrap()
    );
    let judged = find_at(&after, a).unwrap();
    assert_eq!(judged["state"], "rejected");
    assert_eq!(judged["verdict"]["by"], "commander");
    assert_eq!(
        judged["verdict"]["note"],
        "searched by the dog team, nobody"
    );
    let coverage = app.get_json("/coverage").await;
    let w = coverage["width"].as_u64().unwrap();
    let ia = (a[1] * w + a[0]) as usize;
    assert_eq!(coverage["heatmap"][ia], 0.0);
    // Retried: unchanged.
    let (_, again) = verdict(&app, Some(COMMANDER), &reject_a).await;
    assert_eq!(again["unchanged"], true);
    // Verified is final.
    let verify_b = json!({"cell": b, "verdict": "verified", "note": "voice contact"});
    assert_eq!(
        verdict(&app, Some(COMMANDER), &verify_b).await.1["state"],
        "verified"
    );
    let reject_b = json!({"cell": b, "verdict": "rejected"});
    assert_eq!(verdict(&app, Some(COMMANDER), &reject_b).await.0, 409);
    let st = app.get_json("/status").await;
    assert_eq!(find_at(&st, b).unwrap()["state"], "verified");
    // The activity log: the detections by agent 1, the verdicts by the commander.
    let ics214 = app.get_text("/v1/export/ics214").await;
    let rows = csv_rows(&ics214);
    let judged: Vec<(&str, &str)> = rows
        .iter()
        .filter(|r| r[5] == "rejected" || r[5] == "verified")
        .map(|r| (r[3].as_str(), r[5].as_str()))
        .collect();
    assert_eq!(
        judged,
        [("commander", "rejected"), ("commander", "verified")]
    );
    assert!(rows.iter().any(|r| r[3] == "agent 1" && r[5] == "detected"));
    assert!(rows.iter().any(|r| r[3] == "core" && r[5] == "assigned"));
    assert!(rows.iter().any(|r| r[8].contains("dog team")));
    let ics204 = csv_rows(&app.get_text("/v1/export/ics204").await);
    assert_eq!(ics204.len(), 1);
    assert_eq!(
        (ics204[0][3].as_str(), ics204[0][5].as_str()),
        ("agent 1", "assigned")
    );
    // The commander's token also reads (a core protecting reads takes it like an agent's).
    let r = app
        .http
        .get(app.url("/status"))
        .bearer_auth(COMMANDER)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    app.stop().await;
    // After a restart the verdicts and the log are as they were.
    let app = TestApp::spawn(fx.settings()).await;
    let st = app.get_json("/status").await;
    assert_eq!(find_at(&st, a).unwrap()["state"], "rejected");
    assert_eq!(find_at(&st, b).unwrap()["state"], "verified");
    assert!((fa(&st) - fa(&after)).abs() < 1e-12 || fa(&st) > fa(&before));
    assert_eq!(app.get_text("/v1/export/ics214").await, ics214);
    app.stop().await;
}

const GEO_SCENARIO: &str = r#"
name = "phones"
width = 10
height = 10
hours = 6.0
survivors = 5
detection_prob = 0.8
scan_requirement = 2
scan_range = 1
obstacle_ratio = 0.0
base = [0, 0]
cell_m = 20.0
[geo]
origin = [-19.05, -169.92]
[agents]
responder = 4
"#;

/// The cell centre's WGS84 position, through the same frame the core uses.
fn centre(x: u16, y: u16) -> (f64, f64) {
    use xface_protocol::geo::GeoFrame;
    use xface_protocol::picture::grid::{Cell, Dims};
    use xface_protocol::scenario::Geo;
    let f = GeoFrame::new(
        &Geo {
            origin: [-19.05, -169.92],
            rotation_deg: 0.0,
        },
        20.0,
        Dims::new(10, 10),
    );
    let p = f.cell_centre(Cell::new(x, y));
    (p.lat, p.lon)
}

async fn press(app: &TestApp, bearer: &str, body: &Value) -> (u16, Value) {
    let r = app
        .http
        .post(app.url("/v1/responder/press"))
        .bearer_auth(bearer)
        .json(body)
        .send()
        .await
        .unwrap();
    let status = r.status().as_u16();
    (status, r.json().await.unwrap_or(Value::Null))
}

#[tokio::test]
async fn a_responders_presses_place_scan_verify_and_block_once_each() {
    let fx = fixture();
    std::fs::write(fx.path("scenario.toml"), GEO_SCENARIO).unwrap();
    let app = TestApp::spawn(fx.settings()).await;
    let me = token(2);
    let (lat, lon) = centre(3, 4);
    let at = |seq: u64, action: &str| json!({"seq": seq, "lat": lat, "lon": lon, "accuracy_m": 4.0, "action": action});
    // The first press joins the responder where the phone is.
    let (s, a) = press(&app, &me, &at(1, "position")).await;
    assert_eq!(s, 200, "{a}");
    assert_eq!(
        (a["id"].as_u64(), a["cell"].clone()),
        (Some(2), json!([3, 4]))
    );
    let target = a["target"].clone();
    assert!(target["mgrs"].as_str().unwrap().len() == 15, "{a}");
    let st = app.get_json("/status").await;
    let agent = st["agents"]
        .as_array()
        .unwrap()
        .iter()
        .find(|x| x["id"] == 2)
        .unwrap()
        .clone();
    assert_eq!(
        (agent["kind"].clone(), agent["position"].clone()),
        (json!("responder"), json!([3, 4]))
    );
    // Nobody here: a responder's negative scan, and the log says so.
    let (_, a) = press(&app, &me, &at(2, "nobody")).await;
    assert_eq!(a["last_seq"], 2);
    let cov = app.get_json("/coverage").await;
    assert_eq!(cov["scans"][4 * 10 + 3], 1);
    // Found someone: a verified find by agent 2, alive.
    let mut found = at(3, "found");
    found["found"] = json!("deceased");
    found["note"] = json!("under the stairs");
    let (s, _) = press(&app, &me, &found).await;
    assert_eq!(s, 200);
    let st = app.get_json("/status").await;
    let f = find_at(&st, [3, 4]).unwrap();
    assert_eq!(f["state"], "verified");
    assert_eq!(f["verdict"]["by"], "agent 2");
    assert_eq!(f["verdict"]["note"], "found deceased: under the stairs");
    // Replayed (a lost answer): answered as a duplicate, nothing applied twice.
    let (s, a) = press(&app, &me, &found).await;
    assert_eq!((s, a["duplicate"].clone()), (200, json!(true)));
    let rows = csv_rows(&app.get_text("/v1/export/ics214").await);
    assert_eq!(rows.iter().filter(|r| r[5] == "verified").count(), 1);
    assert_eq!(
        rows.iter()
            .filter(|r| r[5] == "searched" && r[3] == "agent 2")
            .count(),
        1
    );
    // Can't reach a cell further on: blocked, on the map's feed and out of planning.
    let (blat, blon) = centre(6, 6);
    let blocked = json!({"seq": 4, "lat": blat, "lon": blon, "action": "blocked", "note": "gas"});
    assert_eq!(press(&app, &me, &blocked).await.0, 200);
    assert!(
        rows_after(&app)
            .await
            .iter()
            .any(|r| r[5] == "blocked" && r[6] == "(6, 6)")
    );
    let ics204 = csv_rows(&app.get_text("/v1/export/ics204").await);
    assert!(ics204[0][11].contains("(6, 6)"), "{:?}", ics204[0]);
    // Refused: the commander's token (no responder), off the grid, seq 0, a bad latitude.
    assert_eq!(press(&app, COMMANDER, &at(5, "position")).await.0, 403);
    let off = json!({"seq": 5, "lat": 10.0, "lon": 10.0, "action": "position"});
    assert_eq!(press(&app, &me, &off).await.0, 422);
    assert_eq!(press(&app, &me, &at(0, "position")).await.0, 422);
    let bad = json!({"seq": 5, "lat": 91.0, "lon": 0.0, "action": "position"});
    assert_eq!(press(&app, &me, &bad).await.0, 422);
    // The assignment read alone.
    let r = app
        .http
        .get(app.url("/v1/responder/assignment"))
        .bearer_auth(&me)
        .send()
        .await
        .unwrap();
    let a: Value = r.json().await.unwrap();
    assert_eq!(
        (a["id"].as_u64(), a["last_seq"].as_u64()),
        (Some(2), Some(4))
    );
    app.stop().await;
    // Without [geo] nothing can be placed.
    let fx = fixture();
    let app = TestApp::spawn(fx.settings()).await;
    assert_eq!(press(&app, &token(1), &at(1, "position")).await.0, 409);
    app.stop().await;
}

async fn rows_after(app: &TestApp) -> Vec<Vec<String>> {
    csv_rows(&app.get_text("/v1/export/ics214").await)
}
