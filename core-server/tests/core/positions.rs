//! The live fix table: a report's `fix` in `/status`, refused out of range, applied only by
//! applied reports, and unknown after a restart until the agent's next report.

use serde_json::{Value, json};

use crate::harness::{Fixture, TestApp};

fn report(seq: u64, fix: Value) -> Value {
    json!({"seq": seq, "step": seq, "position": [1, 0], "battery": 0.9, "fix": fix})
}

async fn row(app: &TestApp, id: u32) -> Value {
    let status = app.get_json("/status").await;
    status["agents"]
        .as_array()
        .and_then(|a| a.iter().find(|r| r["id"] == id).cloned())
        .unwrap()
}

#[tokio::test]
async fn a_reported_fix_shows_in_status_and_a_lost_one_shows_stale() {
    let fx = Fixture::new();
    let app = TestApp::spawn(fx.settings()).await;
    app.join(1).await;
    app.join(2).await;
    let path = "/v1/agents/1/report";
    let (s, _) = app
        .post(
            path,
            1,
            &report(1, json!({"valid": true, "accuracy_m": 4.5, "age_s": 0.2})),
        )
        .await;
    assert_eq!(s, 200);
    let r = row(&app, 1).await;
    assert_eq!(
        (
            r["position_stale"].clone(),
            r["position_accuracy_m"].clone()
        ),
        (json!(false), json!(4.5))
    );
    assert!(r["position_age_s"].as_f64().unwrap() >= 0.2, "{r}");
    // Agent 2 reports no fix: its position is its own, and the fields say nothing.
    let r2 = row(&app, 2).await;
    assert_eq!(
        (r2["position_stale"].clone(), r2["position_age_s"].clone()),
        (Value::Null, Value::Null)
    );

    let (s, _) = app
        .post(
            path,
            1,
            &report(2, json!({"valid": false, "accuracy_m": null, "age_s": 9.0})),
        )
        .await;
    assert_eq!(s, 200);
    let r = row(&app, 1).await;
    assert_eq!(r["position_stale"], true, "{r}");
    assert_eq!(r["position_accuracy_m"], Value::Null);
    assert!(r["position_age_s"].as_f64().unwrap() >= 9.0, "{r}");
    // A replay of the fixed report is answered but changes nothing.
    let (s, ans) = app
        .post(path, 1, &report(1, json!({"valid": true, "age_s": 0.0})))
        .await;
    assert_eq!((s, ans["duplicate"].clone()), (200, json!(true)));
    assert_eq!(row(&app, 1).await["position_stale"], true);

    // Out of range or of the wrong type: refused with the JSON error, nothing applied.
    for bad in [
        json!({"valid": true, "age_s": -1.0}),
        json!({"valid": true, "age_s": 1.0e8}),
        json!({"valid": true, "accuracy_m": -0.5, "age_s": 0.0}),
        json!({"valid": true, "accuracy_m": 2.0e6, "age_s": 0.0}),
        json!({"valid": "yes", "age_s": 0.0}),
        json!({"valid": true}),
    ] {
        let (s, body) = app.post(path, 1, &report(3, bad.clone())).await;
        assert_eq!(s, 422, "{bad}: {body}");
        assert!(
            body["error"].is_string() && body["detail"].is_string(),
            "{body}"
        );
    }
    assert_eq!(row(&app, 1).await["last_seq"], 2);
    app.stop().await;

    // Live, not journaled: after a restart unknown until the agent's next report.
    let app = TestApp::spawn(fx.settings()).await;
    let r = row(&app, 1).await;
    assert_eq!(
        (r["last_seq"].clone(), r["position_stale"].clone()),
        (json!(2), Value::Null)
    );
    let (s, _) = app
        .post(path, 1, &report(3, json!({"valid": false, "age_s": 30.0})))
        .await;
    assert_eq!(s, 200);
    assert_eq!(row(&app, 1).await["position_stale"], true);
    app.stop().await;
}
