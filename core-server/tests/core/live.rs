//! The live views: the page, `/v1/events` (snapshot, deltas, resumption, shutdown) and
//! viewer authentication with `--protect-reads`.

use std::time::Duration;

use serde_json::{Value, json};

use crate::harness::{Fixture, TestApp, free_cells, token};

/// One parsed server-sent event.
#[derive(Debug)]
struct Sse {
    id: Option<u64>,
    event: String,
    data: Value,
}

/// Reads events off a streaming response.
struct SseReader {
    resp: reqwest::Response,
    buf: String,
}

impl SseReader {
    async fn open(app: &TestApp, last_event_id: Option<u64>) -> Self {
        let mut req = app.http.get(app.url("/v1/events"));
        if let Some(id) = last_event_id {
            req = req.header("Last-Event-ID", id.to_string());
        }
        let resp = req.send().await.unwrap();
        assert_eq!(resp.status(), 200);
        let ct = resp.headers()["content-type"].to_str().unwrap().to_owned();
        assert!(ct.starts_with("text/event-stream"), "{ct}");
        Self {
            resp,
            buf: String::new(),
        }
    }

    /// The next event, or `None` when the stream ends or `limit` passes.
    async fn next(&mut self, limit: Duration) -> Option<Sse> {
        let deadline = tokio::time::Instant::now() + limit;
        loop {
            if let Some(end) = self.buf.find("\n\n") {
                let block: String = self.buf.drain(..end + 2).collect();
                let (mut id, mut event, mut data) = (None, String::from("message"), String::new());
                for line in block.lines() {
                    if let Some(v) = line.strip_prefix("id:") {
                        id = v.trim().parse().ok();
                    } else if let Some(v) = line.strip_prefix("event:") {
                        event = v.trim().to_owned();
                    } else if let Some(v) = line.strip_prefix("data:") {
                        data.push_str(v.trim_start());
                    }
                }
                if data.is_empty() {
                    continue; // a keep-alive comment
                }
                return Some(Sse {
                    id,
                    event,
                    data: serde_json::from_str(&data).unwrap(),
                });
            }
            let chunk = tokio::time::timeout_at(deadline, self.resp.chunk())
                .await
                .ok()?
                .ok()??;
            self.buf.push_str(std::str::from_utf8(&chunk).unwrap());
        }
    }

    /// Skips events until one of `kind` satisfies `pred`.
    async fn until(&mut self, kind: &str, pred: impl Fn(&Value) -> bool) -> Sse {
        loop {
            let e = self
                .next(Duration::from_secs(5))
                .await
                .unwrap_or_else(|| panic!("no `{kind}` event came"));
            if e.event == kind && pred(&e.data) {
                return e;
            }
        }
    }
}

async fn report_at(app: &TestApp, id: u32, seq: u64, cell: [u64; 2]) {
    let (s, v) = app
        .post(
            &format!("/v1/agents/{id}/report"),
            id,
            &json!({"seq": seq, "step": seq * 2, "position": cell, "battery": 0.8,
                    "scans": [{"cell": cell, "detected": false}]}),
        )
        .await;
    assert_eq!(s, 200, "{v}");
}

#[tokio::test]
async fn the_page_is_served_from_the_binary() {
    let fx = Fixture::new();
    let app = TestApp::spawn(fx.settings()).await;
    let r = app.http.get(app.url("/")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let csp = r.headers()["content-security-policy"].to_str().unwrap();
    assert!(csp.contains("default-src 'self'"), "{csp}");
    let html = r.text().await.unwrap();
    for id in [
        "id=\"map\"",
        "id=\"confirmed\"",
        "id=\"agents-active\"",
        "id=\"sim-time\"",
    ] {
        assert!(html.contains(id), "the page lacks {id}");
    }
    assert!(!html.contains("http://") && !html.contains("https://"));
    app.stop().await;
}

#[tokio::test]
async fn a_viewer_gets_a_snapshot_then_the_deltas_of_each_durable_report() {
    let fx = Fixture::new();
    let app = TestApp::spawn(fx.settings()).await;
    app.join(1).await;
    let mut sse = SseReader::open(&app, None).await;
    let snap = sse.next(Duration::from_secs(5)).await.unwrap();
    assert_eq!(snap.event, "snapshot");
    let d = &snap.data;
    for key in [
        "agents",
        "agents_active",
        "confirmed_survivors",
        "coverage_ratio",
        "sim_time_s",
        "width",
        "height",
        "obstacles",
        "scans",
        "heatmap",
        "sectors",
        "confirmed",
        "positives",
        "tracks",
        "sector_summary",
        "geo",
    ] {
        assert!(d.get(key).is_some(), "snapshot lacks {key}");
    }
    assert_eq!(d["agents"].as_array().unwrap().len(), 1);
    assert!(d["geo"].is_null(), "the test scenario has no [geo]");

    let cov = app.get_json("/coverage").await;
    let cell = free_cells(&cov)[7];
    report_at(&app, 1, 1, cell).await;
    let index = cell[1] * 10 + cell[0];
    let cells = sse
        .until("cells", |d| {
            d["cells"]
                .as_array()
                .unwrap()
                .iter()
                .any(|c| c[0] == index && c[2] == 1)
        })
        .await;
    let agents = sse
        .until("agents", |d| d["agents"][0]["position"] == json!(cell))
        .await;
    assert_ne!(agents.id, cells.id);
    assert!(cells.id.unwrap() > snap.id.unwrap());
    app.stop().await;
}

#[tokio::test]
async fn a_reconnecting_viewer_gets_what_it_missed_or_a_new_snapshot() {
    let fx = Fixture::new();
    let app = TestApp::spawn(fx.settings()).await;
    app.join(1).await;
    let cov = app.get_json("/coverage").await;
    let free = free_cells(&cov);
    let mut first = SseReader::open(&app, None).await;
    let snap = first.next(Duration::from_secs(5)).await.unwrap();
    report_at(&app, 1, 1, free[3]).await;
    let seen = first.until("cells", |_| true).await.id.unwrap();
    drop(first);
    // Missed while away: two more reports.
    report_at(&app, 1, 2, free[4]).await;
    report_at(&app, 1, 3, free[5]).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut back = SseReader::open(&app, Some(seen)).await;
    let e = back.next(Duration::from_secs(5)).await.unwrap();
    assert_ne!(e.event, "snapshot", "the ring holds what it missed");
    assert_eq!(e.id, Some(seen + 1));
    let index = |c: [u64; 2]| c[1] * 10 + c[0];
    let mut missed = vec![index(free[4]), index(free[5])];
    while !missed.is_empty() {
        let e = back.until("cells", |_| true).await;
        for c in e.data["cells"].as_array().unwrap() {
            missed.retain(|&i| c[0] != i);
        }
    }
    // An id the core never issued (a restarted core's viewer): a new snapshot.
    let mut stale = SseReader::open(&app, Some(snap.id.unwrap() + 1_000_000)).await;
    assert_eq!(
        stale.next(Duration::from_secs(5)).await.unwrap().event,
        "snapshot"
    );
    app.stop().await;
}

#[tokio::test]
async fn shutdown_is_not_held_up_by_a_connected_viewer() {
    let fx = Fixture::new();
    let app = TestApp::spawn(fx.settings()).await;
    let mut sse = SseReader::open(&app, None).await;
    assert_eq!(
        sse.next(Duration::from_secs(5)).await.unwrap().event,
        "snapshot"
    );
    tokio::time::timeout(Duration::from_secs(10), app.stop())
        .await
        .expect("the core stopped with a viewer connected");
    assert!(sse.next(Duration::from_secs(5)).await.is_none());
}

#[tokio::test]
async fn protected_views_take_a_header_a_cookie_or_a_query_token() {
    let fx = Fixture::new();
    let mut settings = fx.settings();
    settings.protect_reads = true;
    let app = TestApp::spawn(settings).await;
    let no_redirect = reqwest::Client::builder()
        .redirect(reqwest::redirect::Policy::none())
        .build()
        .unwrap();
    let get = |path: &str| no_redirect.get(app.url(path));
    let r = get("/").send().await.unwrap();
    assert_eq!(r.status(), 401);
    let body: Value = r.json().await.unwrap();
    assert!(body["error"].is_string() && body["detail"].is_string());
    assert_eq!(
        get("/?token=wrong-token").send().await.unwrap().status(),
        401
    );

    let r = get(&format!("/?token={}", token(3))).send().await.unwrap();
    assert_eq!(r.status(), 303);
    assert_eq!(r.headers()["location"], "/");
    let cookie = r.headers()["set-cookie"].to_str().unwrap().to_owned();
    assert!(cookie.contains("HttpOnly") && cookie.contains("SameSite=Strict"));
    assert!(!cookie.contains("Secure"), "plain HTTP: {cookie}");
    let pair = cookie.split(';').next().unwrap().to_owned();
    let r = get("/").header("cookie", &pair).send().await.unwrap();
    assert_eq!(r.status(), 200);
    let r = get("/v1/events")
        .header("cookie", &pair)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    drop(r);
    let r = get(&format!("/v1/events?token={}", token(3)))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    drop(r);
    let r = get("/v1/events")
        .bearer_auth(token(5))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    drop(r);
    assert_eq!(get("/v1/events").send().await.unwrap().status(), 401);
    app.stop().await;
}

#[tokio::test]
async fn exports_need_geo_and_place_the_picture_on_the_globe() {
    let fx = Fixture::new();
    let app = TestApp::spawn(fx.settings()).await;
    for path in ["/v1/export/geojson", "/v1/export/gpx", "/v1/export/kml"] {
        let r = app.http.get(app.url(path)).send().await.unwrap();
        assert_eq!(r.status(), 409, "{path}");
        let body: Value = r.json().await.unwrap();
        assert!(body["detail"].as_str().unwrap().contains("[geo]"));
    }
    app.stop().await;

    let fx = Fixture::new();
    let scenario = format!(
        "{}\n[geo]\norigin = [38.24, 140.9]\nrotation_deg = 10.0\n",
        crate::harness::SCENARIO
    );
    std::fs::write(fx.path("scenario.toml"), scenario).unwrap();
    let app = TestApp::spawn(fx.settings()).await;
    app.join(1).await;
    let cov = app.get_json("/coverage").await;
    let cell = free_cells(&cov)[5];
    report_at(&app, 1, 1, cell).await;
    let r = app
        .http
        .get(app.url("/v1/export/geojson"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-type"], "application/geo+json");
    let fc: Value = r.json().await.unwrap();
    assert_eq!(fc["type"], "FeatureCollection");
    let features = fc["features"].as_array().unwrap();
    let layer = |name: &str| {
        features
            .iter()
            .filter(|f| f["properties"]["layer"] == name)
            .count()
    };
    assert_eq!(layer("agent"), 1);
    assert!(layer("sector") >= 1);
    // Every coordinate is near the origin (a 10x10 grid of 20 m cells: within 0.01 degrees).
    let text = fc.to_string();
    assert!(!text.contains("\"crs\""));
    for f in features {
        if let Some(c) = f["geometry"]["coordinates"].as_array() {
            if f["geometry"]["type"] == "Point" {
                let (lon, lat) = (c[0].as_f64().unwrap(), c[1].as_f64().unwrap());
                assert!((lon - 140.9).abs() < 0.01 && (lat - 38.24).abs() < 0.01);
            }
        }
    }
    for (path, media, root) in [
        ("/v1/export/gpx", "application/gpx+xml", "<gpx"),
        (
            "/v1/export/kml",
            "application/vnd.google-earth.kml+xml",
            "<kml",
        ),
    ] {
        let r = app.http.get(app.url(path)).send().await.unwrap();
        assert_eq!(r.status(), 200, "{path}");
        assert_eq!(r.headers()["content-type"], media);
        assert!(r.text().await.unwrap().contains(root), "{path}");
    }
    app.stop().await;
}
