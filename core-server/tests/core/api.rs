//! Routes, validation, auth, idempotency, sectors, lost agents, concurrency.

use std::time::Duration;

use serde_json::{Value, json};

use xface_protocol::scenario::{AgentKind, ScenarioFile};

use crate::harness::{Fixture, SCENARIO, TestApp, free_cells, token};

#[tokio::test]
async fn read_routes_answer() {
    let fx = Fixture::new();
    let app = TestApp::spawn(fx.settings()).await;
    assert_eq!(app.get_json("/health").await["status"], "ok");
    let status = app.get_json("/status").await;
    for key in [
        "agents",
        "agents_active",
        "confirmed_survivors",
        "coverage_ratio",
        "model_version",
        "rounds",
        "sim_time_s",
    ] {
        assert!(status.get(key).is_some(), "status lacks {key}");
    }
    let cov = app.get_json("/coverage").await;
    for key in [
        "width",
        "height",
        "obstacles",
        "scans",
        "heatmap",
        "sectors",
        "confirmed",
    ] {
        assert!(cov.get(key).is_some(), "coverage lacks {key}");
    }
    assert_eq!(cov["heatmap"].as_array().unwrap().len(), 100);
    let free = free_cells(&cov).len();
    assert_eq!(free, 80);
    let doc = app.get_json("/openapi.json").await;
    assert_eq!(doc["openapi"], "3.1.0");
    // Every documented route exists (answers something other than 404/405 without a body).
    for (method, path) in xface_core::api::openapi::ROUTES {
        let url = app.url(&path.replace("{id}", "1"));
        let r = match *method {
            "get" => app
                .http
                .get(url)
                .bearer_auth(token(1))
                .send()
                .await
                .unwrap(),
            _ => app
                .http
                .post(url)
                .bearer_auth(token(1))
                .send()
                .await
                .unwrap(),
        };
        assert_ne!(r.status(), 405, "{method} {path}");
        if *path != "/v1/model" {
            assert_ne!(r.status(), 404, "{method} {path}");
        }
    }
    let metrics = app.get_text("/metrics").await;
    assert!(metrics.contains("xface_reports_total"), "{metrics}");
    assert!(
        metrics.contains("xface_http_request_duration_seconds"),
        "{metrics}"
    );
    app.stop().await;
}

#[tokio::test]
async fn join_report_heatmap_and_confirmation() {
    let fx = Fixture::new();
    let app = TestApp::spawn(fx.settings()).await;
    let j = app.join(1).await;
    assert_eq!(j["last_seq"], 0);
    assert!(!j["assignment"]["sector"].as_array().unwrap().is_empty());
    app.join(2).await;
    let cov = app.get_json("/coverage").await;
    let free = free_cells(&cov);
    let prior = 5.0 / 80.0;
    let (a, b) = (free[3], free[4]);
    let (s, r) = app
        .report(
            1,
            1,
            json!([{"cell": a, "detected": false}, {"cell": b, "detected": true}]),
        )
        .await;
    assert_eq!(s, 200, "{r}");
    assert_eq!(r["duplicate"], false);
    assert!(r["assignment"]["next_target"].is_array());
    assert_eq!(r["changes"].as_array().unwrap().len(), 2);
    let cov = app.get_json("/coverage").await;
    let w = cov["width"].as_u64().unwrap();
    let ia = (a[1] * w + a[0]) as usize;
    // The posterior under the belief: its false-alarm rate is positive even though the
    // scenario says 0.
    let fa = r["belief"]["false_alarm_prob"].as_f64().unwrap();
    let pd = r["belief"]["detection_prob"]["responder"].as_f64().unwrap();
    assert!(fa > 0.0 && pd == 0.8, "{}", r["belief"]);
    let learned = prior * (1.0 - pd) / (prior * (1.0 - pd) + (1.0 - prior) * (1.0 - fa));
    // Mixed with the file's sensor taken exactly (fa = 0), weighed by this cell's evidence
    // at even prior odds (no refit yet).
    let told = prior * (1.0 - pd) / (prior * (1.0 - pd) + (1.0 - prior));
    let evidence = ((1.0 - prior) + prior * (1.0 - pd)).ln()
        - ((1.0 - prior) * (1.0 - fa) + prior * (1.0 - pd)).ln();
    let w = 1.0 / (1.0 + (-evidence).exp());
    let want = w * told + (1.0 - w) * learned;
    let got = cov["heatmap"][ia].as_f64().unwrap();
    assert!((got - want).abs() < 1e-12, "{got} vs {want}");
    // Agent 2's positive on b makes scan_requirement (2) positives, but with a false-alarm
    // rate still uncertain (1 % behind 200 pseudo-looks, judged 2 sd above) the posterior is
    // short of confirm_posterior: b is a pending find.
    let (s, r) = app
        .report(2, 1, json!([{"cell": b, "detected": true}]))
        .await;
    assert_eq!(s, 200, "{r}");
    assert_eq!(r["confirmed"], json!([]));
    let status = app.get_json("/status").await;
    let finds = status["finds"].as_array().unwrap();
    assert_eq!(finds.len(), 1, "{status}");
    assert_eq!(finds[0]["cell"], json!(b));
    assert_eq!(finds[0]["state"], "pending");
    assert_eq!(
        (finds[0]["positives"].clone(), finds[0]["scans"].clone()),
        (json!(2), json!(2))
    );
    let p = finds[0]["posterior"].as_f64().unwrap();
    assert!(p > 0.95 && p < 0.995, "{p}");
    // A third positive settles it, with every agent credited in order.
    let (s, r) = app
        .report(1, 2, json!([{"cell": b, "detected": true}]))
        .await;
    assert_eq!(s, 200, "{r}");
    assert_eq!(r["confirmed"], json!([b]));
    let cov = app.get_json("/coverage").await;
    assert_eq!(cov["confirmations"][0]["agents"], json!([1, 2, 1]));
    assert!(cov["confirmations"][0]["posterior"].as_f64().unwrap() >= 0.995);
    let status = app.get_json("/status").await;
    assert_eq!(status["confirmed_survivors"], 1);
    assert_eq!(status["finds"][0]["state"], "confirmed");
    assert_eq!(status["agents_active"], 2);
    assert!(status["sim_time_s"].as_f64().unwrap() > 0.0);
    app.stop().await;
}

/// Cell `c`'s entry of a row-major `/coverage` array.
fn at(cov: &Value, key: &str, c: [u64; 2]) -> f64 {
    let w = cov["width"].as_u64().unwrap();
    cov[key][(c[1] * w + c[0]) as usize].as_f64().unwrap()
}

#[tokio::test]
async fn one_positive_is_no_certainty_though_the_scenario_says_no_false_alarms() {
    let fx = Fixture::new();
    let app = TestApp::spawn(fx.settings()).await;
    app.join(1).await;
    let free = free_cells(&app.get_json("/coverage").await);
    let c = free[10];
    let (s, r) = app
        .report(1, 1, json!([{"cell": c, "detected": true}]))
        .await;
    assert_eq!(s, 200, "{r}");
    let cov = app.get_json("/coverage").await;
    let heat = at(&cov, "heatmap", c);
    assert!(heat > 5.0 / 80.0 && heat < 0.99, "{heat}");
    assert_eq!(at(&cov, "scans", c), 1.0);
    assert_eq!(r["changes"][0]["heat"].as_f64(), Some(heat));
    app.stop().await;
}

#[tokio::test]
async fn status_shows_the_belief_and_negative_scans_lower_the_false_alarm_estimate() {
    let fx = Fixture::new();
    let app = TestApp::spawn(fx.settings()).await;
    app.join(1).await;
    let b0 = app.get_json("/status").await["belief"].clone();
    let fa0 = b0["false_alarm_prob"].as_f64().unwrap();
    assert!(fa0 > 0.0, "{b0}");
    // The scenario's values (false_alarm_prob unset: 0), which the estimates start from.
    assert_eq!(b0["nominal_false_alarm_prob"], 0.0);
    let scenario = ScenarioFile::parse(SCENARIO, "test.toml")
        .unwrap()
        .resolve_seeded(0);
    for kind in AgentKind::ALL {
        let name = serde_json::to_value(kind).unwrap();
        let name = name.as_str().unwrap();
        let nominal = scenario.detection_prob_of(kind);
        assert_eq!(b0["nominal_detection_prob"][name], nominal, "{b0}");
        assert_eq!(b0["detection_prob"][name], nominal, "{b0}");
    }
    assert_eq!(b0["refits"], 0);
    assert_eq!(b0["prior_version"], 0);
    assert_eq!(b0["prior_weights"], json!(vec![0.0; 8]));
    // Every free cell scanned three times, never a detection: a few refits.
    let free = free_cells(&app.get_json("/coverage").await);
    let scans: Vec<Value> = free
        .iter()
        .map(|c| json!({"cell": c, "detected": false}))
        .collect();
    let mut last = Value::Null;
    for seq in 1..=12u64 {
        let chunk = &scans[(seq as usize - 1) % 4 * 20..][..20];
        let (s, r) = app.report(1, seq, json!(chunk)).await;
        assert_eq!(s, 200, "{r}");
        last = r["belief"].clone();
    }
    let b = app.get_json("/status").await["belief"].clone();
    assert_eq!(b, last, "the last answer and /status show the same belief");
    assert!(b["refits"].as_u64().unwrap() >= 2, "{b}");
    let fa = b["false_alarm_prob"].as_f64().unwrap();
    assert!(fa > 0.0 && fa < fa0, "{fa} vs {fa0}");
    assert_eq!(b["nominal_false_alarm_prob"], 0.0);
    app.stop().await;
}

#[tokio::test]
async fn replays_are_answered_but_applied_once() {
    let fx = Fixture::new();
    let app = TestApp::spawn(fx.settings()).await;
    app.join(1).await;
    let scans = json!([{"cell": [0, 0], "detected": false}]);
    let (s1, r1) = app.report(1, 1, scans.clone()).await;
    let (s2, r2) = app.report(1, 1, scans.clone()).await;
    assert_eq!((s1, s2), (200, 200));
    assert_eq!(
        (r1["duplicate"].clone(), r2["duplicate"].clone()),
        (json!(false), json!(true))
    );
    let cov = app.get_json("/coverage").await;
    assert_eq!(cov["scans"][0], 1);
    // A rejoin tells the agent where its numbering stands.
    assert_eq!(app.join(1).await["last_seq"], 1);
    app.stop().await;
}

async fn expect_error(resp: reqwest::Response, status: u16) {
    assert_eq!(resp.status().as_u16(), status);
    let body: Value = resp.json().await.unwrap();
    assert!(
        body["error"].is_string() && body["detail"].is_string(),
        "{body}"
    );
}

#[tokio::test]
async fn bad_input_is_refused_with_json_errors() {
    let fx = Fixture::new();
    let mut settings = fx.settings();
    settings.max_json_bytes = 4096;
    let app = TestApp::spawn(settings).await;
    app.join(1).await;
    let url = app.url("/v1/agents/1/report");
    let good = json!({"seq": 1, "step": 1, "position": [0, 0], "battery": 0.5, "scans": []});
    let c = &app.http;
    // 401: missing and wrong token.
    expect_error(c.post(&url).json(&good).send().await.unwrap(), 401).await;
    expect_error(
        c.post(&url)
            .bearer_auth("nope-nope-nope")
            .json(&good)
            .send()
            .await
            .unwrap(),
        401,
    )
    .await;
    expect_error(c.get(app.url("/v1/model")).send().await.unwrap(), 401).await;
    // 403: writing as another agent.
    expect_error(
        c.post(&url)
            .bearer_auth(token(2))
            .json(&good)
            .send()
            .await
            .unwrap(),
        403,
    )
    .await;
    // 400: not JSON; bad id.
    expect_error(
        c.post(&url)
            .bearer_auth(token(1))
            .header("content-type", "application/json")
            .body("{nope")
            .send()
            .await
            .unwrap(),
        400,
    )
    .await;
    // An id has one spelling: decimal digits, no sign, no leading zero, within u32.
    for id in ["x", "+1", "01", "-1", "1.0", "4294967296"] {
        expect_error(
            c.post(app.url(&format!("/v1/agents/{id}/report")))
                .bearer_auth(token(1))
                .json(&good)
                .send()
                .await
                .unwrap(),
            400,
        )
        .await;
    }
    // 413: body over the limit.
    let big = json!({"seq": 1, "step": 1, "position": [0, 0], "battery": 0.5,
        "scans": vec![json!({"cell": [0, 0], "detected": false}); 400]});
    expect_error(
        c.post(&url)
            .bearer_auth(token(1))
            .json(&big)
            .send()
            .await
            .unwrap(),
        413,
    )
    .await;
    // 422: shape, range, off-grid, seq 0, integers past 2^53 - 1 or with a fraction. (An
    // unknown field is no error: see `a_newer_agent_is_understood_and_another_major_refused`.)
    for bad in [
        json!({"seq": 1, "step": 1, "position": [0, 0]}),
        json!({"seq": 1, "step": 1, "position": [0, 0], "battery": 1.5, "scans": []}),
        json!({"seq": 1, "step": 1, "position": [10, 0], "battery": 0.5, "scans": []}),
        json!({"seq": 1, "step": 1, "position": [0, 0], "battery": 0.5, "scans": [{"cell": [0, 99], "detected": true}]}),
        json!({"seq": 0, "step": 1, "position": [0, 0], "battery": 0.5}),
        json!({"seq": -1, "step": 1, "position": [0, 0], "battery": 0.5}),
        json!({"seq": 9_007_199_254_740_992u64, "step": 1, "position": [0, 0], "battery": 0.5}),
        json!({"seq": 1, "step": 9_007_199_254_740_992u64, "position": [0, 0], "battery": 0.5}),
        json!({"seq": 1.5, "step": 1, "position": [0, 0], "battery": 0.5}),
        json!({"seq": 1, "step": 1, "position": [0, 0], "battery": 0.5, "known_version": 9_007_199_254_740_992u64}),
        json!({"seq": 1, "step": 1, "position": [0, 0], "battery": 0.5, "known_sector": -1}),
        json!({"seq": 1, "step": 1, "position": [0.5, 0], "battery": 0.5}),
    ] {
        let r = c
            .post(&url)
            .bearer_auth(token(1))
            .json(&bad)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 422, "{bad}");
    }
    let r = c
        .post(&url)
        .bearer_auth(token(1))
        .json(&json!({"seq": 1, "step": 1, "position": [0, 0, 0], "battery": 0.5}))
        .send()
        .await
        .unwrap();
    assert!(matches!(r.status().as_u16(), 400 | 422));
    // Non-finite numbers cannot be written in JSON; an overflowing literal is refused.
    let r = c
        .post(&url)
        .bearer_auth(token(1))
        .header("content-type", "application/json")
        .body(r#"{"seq":1,"step":1,"position":[0,0],"battery":1e999}"#)
        .send()
        .await
        .unwrap();
    assert!(matches!(r.status().as_u16(), 400 | 422));
    // 404: report before join.
    expect_error(
        c.post(app.url("/v1/agents/3/report"))
            .bearer_auth(token(3))
            .json(&good)
            .send()
            .await
            .unwrap(),
        404,
    )
    .await;
    // Nothing above changed the state; the daemon still serves.
    let status = app.get_json("/status").await;
    assert_eq!(status["reports"], 0);
    assert_eq!(app.report(1, 1, json!([])).await.0, 200);
    app.stop().await;
}

#[tokio::test]
async fn a_newer_agent_is_understood_and_another_major_refused() {
    let fx = Fixture::new();
    let app = TestApp::spawn(fx.settings()).await;
    let ours = json!({"major": xface_protocol::wire::PROTOCOL_MAJOR,
                      "minor": xface_protocol::wire::PROTOCOL_MINOR});
    // A join with a field this core does not know, from a newer minor: accepted, and the
    // answer names the core's version.
    let (s, j) = app
        .post(
            "/v1/agents/1/join",
            1,
            &json!({"kind": "drone", "position": [0, 0], "battery": 1.0, "wings": 4,
                    "protocol": {"major": 1, "minor": 9, "patch": 2}}),
        )
        .await;
    assert_eq!(s, 200, "{j}");
    assert_eq!(j["protocol"], ours);
    // A report with unknown fields, at the top and in a scan: applied.
    let (s, r) = app
        .post(
            "/v1/agents/1/report",
            1,
            &json!({"seq": 1, "step": 2, "position": [0, 0], "battery": 0.9, "heading": 90,
                    "scans": [{"cell": [0, 0], "detected": false, "confidence": 0.7}]}),
        )
        .await;
    assert_eq!(s, 200, "{r}");
    assert_eq!(r["duplicate"], false);
    assert_eq!(app.get_json("/coverage").await["scans"][0], 1);
    // An agent from before versions (none sent) is 1.0: accepted.
    assert_eq!(app.join(2).await["protocol"], ours);
    // Another major is refused with its own code, also when the rest of its join has
    // another shape, and nothing is applied.
    for body in [
        json!({"kind": "drone", "position": [0, 0], "battery": 1.0, "protocol": {"major": 2, "minor": 0}}),
        json!({"kind": "helicopter", "where": "base", "protocol": {"major": 2, "minor": 0}}),
    ] {
        let (s, e) = app.post("/v1/agents/3/join", 3, &body).await;
        assert_eq!(s, 409, "{e}");
        assert_eq!(e["error"], "incompatible_protocol", "{e}");
        let detail = e["detail"].as_str().unwrap();
        assert!(
            detail.contains("agent speaks protocol 2.0") && detail.contains("upgrade"),
            "{detail}"
        );
    }
    let (s, e) = app
        .post(
            "/v1/agents/3/join",
            3,
            &json!({"kind": "drone", "position": [0, 0], "battery": 1.0, "protocol": {"major": 0, "minor": 7}}),
        )
        .await;
    assert_eq!(
        (s, e["error"].as_str()),
        (409, Some("incompatible_protocol"))
    );
    // A malformed version is invalid, not a version.
    let (s, _) = app
        .post(
            "/v1/agents/3/join",
            3,
            &json!({"kind": "drone", "position": [0, 0], "battery": 1.0, "protocol": "2.0"}),
        )
        .await;
    assert_eq!(s, 422);
    let status = app.get_json("/status").await;
    assert_eq!(status["agents"].as_array().unwrap().len(), 2, "{status}");
    // Integers may carry a zero fraction, exactly, up to 2^53 - 1.
    let (s, r) = app
        .post(
            "/v1/agents/2/report",
            2,
            &json!({"seq": 2_251_799_813_685_247.0, "step": 4.0, "position": [1.0, 0], "battery": 1}),
        )
        .await;
    assert_eq!(s, 200, "{r}");
    assert_eq!(r["seq"], 2_251_799_813_685_247u64);
    app.stop().await;
}

#[tokio::test]
async fn an_upload_over_the_limit_is_refused_with_a_json_error() {
    let fx = Fixture::new();
    let mut settings = fx.settings();
    settings.max_upload_bytes = 1024;
    let app = TestApp::spawn(settings).await;
    let r = app
        .http
        .post(app.url("/v1/model"))
        .bearer_auth(token(1))
        .header("content-type", "application/octet-stream")
        .body(vec![0u8; 1025])
        .send()
        .await
        .unwrap();
    expect_error(r, 413).await;
    app.stop().await;
}

#[tokio::test]
async fn rate_bound_and_protected_reads() {
    let fx = Fixture::new();
    let mut settings = fx.settings();
    settings.rate_per_s = 1.0;
    settings.rate_burst = 3.0;
    settings.protect_reads = true;
    let app = TestApp::spawn(settings).await;
    let mut codes = Vec::new();
    for _ in 0..5 {
        let (s, _) = app
            .post(
                "/v1/agents/1/join",
                1,
                &json!({"kind": "drone", "position": [0, 0], "battery": 1.0}),
            )
            .await;
        codes.push(s);
    }
    assert_eq!(&codes[..3], &[200, 200, 200]);
    assert_eq!(codes[4], 429);
    let r = app.http.get(app.url("/status")).send().await.unwrap();
    assert_eq!(r.status(), 401);
    let r = app
        .http
        .get(app.url("/status"))
        .bearer_auth(token(5))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(
        app.http
            .get(app.url("/health"))
            .send()
            .await
            .unwrap()
            .status(),
        200
    );
    app.stop().await;
}

#[tokio::test]
async fn lost_agents_hand_their_sector_over() {
    let fx = Fixture::new();
    let mut settings = fx.settings();
    settings.agent_timeout_s = 0.4;
    let app = TestApp::spawn(settings).await;
    app.join(1).await;
    app.join(2).await;
    let cov = app.get_json("/coverage").await;
    let sectors = cov["sectors"].as_array().unwrap();
    assert!(sectors.iter().any(|s| s == 1) && sectors.iter().any(|s| s == 2));
    for seq in 1..=8 {
        app.report(1, seq, json!([])).await;
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let status = app.get_json("/status").await;
    let agents = status["agents"].as_array().unwrap();
    let two = agents.iter().find(|a| a["id"] == 2).unwrap();
    assert_eq!(two["active"], false, "{status}");
    assert_eq!(status["agents_active"], 1);
    let cov = app.get_json("/coverage").await;
    assert!(cov["sectors"].as_array().unwrap().iter().all(|s| s != 2));
    // Agent 2 coming back is active again.
    app.report(2, 1, json!([])).await;
    assert_eq!(app.get_json("/status").await["agents_active"], 2);
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn sixty_four_agents_lose_no_scan() {
    let fx = Fixture::new();
    let app = std::sync::Arc::new(TestApp::spawn(fx.settings()).await);
    let cov = app.get_json("/coverage").await;
    let free = std::sync::Arc::new(free_cells(&cov));
    let reports = 15u64;
    let mut tasks = Vec::new();
    for id in 1..=64u32 {
        let app = app.clone();
        let free = free.clone();
        tasks.push(tokio::spawn(async move {
            app.join(id).await;
            for seq in 1..=reports {
                let cell = free[(id as usize * 7 + seq as usize) % free.len()];
                let (s, v) = app
                    .report(id, seq, json!([{"cell": cell, "detected": false}]))
                    .await;
                assert_eq!(s, 200, "{v}");
            }
        }));
    }
    for t in tasks {
        t.await.unwrap();
    }
    let cov = app.get_json("/coverage").await;
    let total: u64 = cov["scans"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(total, 64 * reports);
    let status = app.get_json("/status").await;
    assert_eq!(status["reports"], 64 * reports);
    std::sync::Arc::try_unwrap(app).ok().unwrap().stop().await;
}

/// Every field a route returns is in `/openapi.json`, and every documented field is returned:
/// the hand-written document is checked against live answers, nested objects included.
#[tokio::test]
async fn openapi_describes_exactly_what_the_routes_return() {
    let fx = Fixture::new();
    let app = TestApp::spawn(fx.settings()).await;
    let doc = app.get_json("/openapi.json").await;
    // The document states this core's bounds: its 10x10 grid, its body limit.
    let position = &doc["components"]["schemas"]["ReportRequest"]["properties"]["position"];
    assert_eq!(position["prefixItems"][0]["maximum"], 9);
    assert_eq!(position["prefixItems"][1]["maximum"], 9);
    assert_eq!(
        doc["components"]["schemas"]["Coverage"]["properties"]["heatmap"]["maxItems"],
        100
    );
    assert_eq!(
        doc["paths"]["/v1/agents/{id}/join"]["post"]["security"],
        json!([{"bearer": []}])
    );
    let join = app.join(1).await;
    app.join(2).await;
    let free = free_cells(&app.get_json("/coverage").await);
    let (s, report) = app
        .report(1, 1, json!([{"cell": free[0], "detected": true}]))
        .await;
    assert_eq!(s, 200, "{report}");
    app.report(2, 1, json!([{"cell": free[0], "detected": true}]))
        .await;
    let (s, bad) = app.report(1, 0, json!([])).await;
    assert_eq!(s, 422, "{bad}");
    for (schema, value) in [
        ("Health", app.get_json("/health").await),
        ("Status", app.get_json("/status").await),
        ("Coverage", app.get_json("/coverage").await),
        ("JoinResponse", join),
        ("ReportResponse", report),
        ("Error", bad),
    ] {
        let mut problems = Vec::new();
        conforms(
            &doc,
            &doc["components"]["schemas"][schema],
            &value,
            schema,
            &mut problems,
        );
        assert!(problems.is_empty(), "{schema}: {problems:#?}");
    }
}

/// Collects where `value` and the documented object properties of `schema` differ.
fn conforms(doc: &Value, schema: &Value, value: &Value, at: &str, problems: &mut Vec<String>) {
    if let Some(r) = schema["$ref"].as_str() {
        let name = r.trim_start_matches("#/components/schemas/");
        return conforms(
            doc,
            &doc["components"]["schemas"][name],
            value,
            at,
            problems,
        );
    }
    if let Some(alts) = schema["oneOf"].as_array() {
        if let Some(alt) = alts
            .iter()
            .find(|a| a["type"] == "array" && value.is_array())
        {
            return conforms(doc, alt, value, at, problems);
        }
        return;
    }
    match value {
        Value::Object(fields) => {
            let Some(props) = schema["properties"].as_object() else {
                problems.push(format!("{at}: an object without documented properties"));
                return;
            };
            for (k, v) in fields {
                match props.get(k) {
                    Some(p) => conforms(doc, p, v, &format!("{at}.{k}"), problems),
                    None => problems.push(format!("{at}.{k}: returned, not documented")),
                }
            }
            for k in props.keys().filter(|k| !fields.contains_key(*k)) {
                problems.push(format!("{at}.{k}: documented, not returned"));
            }
        }
        Value::Array(items) => {
            if let Some(first) = items.first() {
                conforms(doc, &schema["items"], first, &format!("{at}[0]"), problems);
            }
        }
        _ => {}
    }
}
