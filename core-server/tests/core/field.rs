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
    scans.extend(
        cells[50..70]
            .iter()
            .map(|e| json!({"cell": e, "detected": false})),
    );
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
