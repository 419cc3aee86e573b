//! Starting cores for tests.

use std::net::SocketAddr;
use std::path::PathBuf;

use serde_json::{Value, json};
use tokio::sync::oneshot;
use xface_core::Application;
use xface_core::settings::Settings;

pub const SCENARIO: &str = r#"
name = "test"
width = 10
height = 10
hours = 6.0
survivors = 5
detection_prob = 0.8
scan_requirement = 2
scan_range = 1
obstacle_ratio = 0.2
base = [0, 0]
[agents]
responder = 4
"#;

/// A temp dir with a scenario and a token file for agents 1..=64 (`token-N`).
pub struct Fixture {
    pub dir: tempfile::TempDir,
}

impl Fixture {
    pub fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("scenario.toml"), SCENARIO).unwrap();
        let tokens: String = (1..=64).map(|i| format!("{i} token-{i:04}\n")).collect();
        std::fs::write(dir.path().join("tokens.txt"), tokens).unwrap();
        Self { dir }
    }

    /// How many snapshot files the data directory holds.
    pub fn snapshots(&self) -> usize {
        std::fs::read_dir(self.path("data"))
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .starts_with("snapshot-")
            })
            .count()
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    pub fn settings(&self) -> Settings {
        let mut s = Settings::new(self.path("data"), self.path("scenario.toml"));
        s.bind = SocketAddr::from(([127, 0, 0, 1], 0));
        s.token_file = Some(self.path("tokens.txt"));
        s.rate_per_s = 0.0;
        s
    }
}

/// An HTTPS client whose only root is the CA certificate in `ca_pem`.
pub fn client_trusting(ca_pem: &std::path::Path) -> reqwest::Client {
    let pem = std::fs::read(ca_pem).unwrap();
    reqwest::Client::builder()
        .use_rustls_tls()
        .tls_built_in_root_certs(false)
        .add_root_certificate(reqwest::Certificate::from_pem(&pem).unwrap())
        .build()
        .unwrap()
}

pub fn token(id: u32) -> String {
    format!("token-{id:04}")
}

/// A running core.
pub struct TestApp {
    pub addr: SocketAddr,
    pub http: reqwest::Client,
    /// `http` or `https`.
    pub scheme: &'static str,
    stop: Option<oneshot::Sender<()>>,
    handle: Option<tokio::task::JoinHandle<()>>,
}

impl TestApp {
    pub async fn spawn(settings: Settings) -> Self {
        Self::spawn_with(settings, reqwest::Client::new(), "http").await
    }

    /// A core serving HTTPS (the settings name the certificate), and a client trusting only
    /// the CA in `ca_pem`.
    pub async fn spawn_tls(settings: Settings, ca_pem: &std::path::Path) -> Self {
        assert!(settings.tls());
        Self::spawn_with(settings, client_trusting(ca_pem), "https").await
    }

    async fn spawn_with(settings: Settings, http: reqwest::Client, scheme: &'static str) -> Self {
        let app = Application::build(settings).await.unwrap();
        let addr = app.addr();
        let (tx, rx) = oneshot::channel::<()>();
        let handle = tokio::spawn(async move {
            app.run_until(async {
                let _ = rx.await;
            })
            .await
            .unwrap();
        });
        Self {
            addr,
            http,
            scheme,
            stop: Some(tx),
            handle: Some(handle),
        }
    }

    /// A client for a core running elsewhere (another process).
    pub fn remote(addr: SocketAddr) -> Self {
        Self {
            addr,
            http: reqwest::Client::new(),
            scheme: "http",
            stop: None,
            handle: None,
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}://{}{}", self.scheme, self.addr, path)
    }

    /// Graceful stop (final snapshot).
    pub async fn stop(mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(h) = self.handle.take() {
            h.await.unwrap();
        }
    }

    /// The body of `GET path` as text (e.g. `/metrics`).
    pub async fn get_text(&self, path: &str) -> String {
        self.http
            .get(self.url(path))
            .send()
            .await
            .unwrap()
            .text()
            .await
            .unwrap()
    }

    pub async fn get_json(&self, path: &str) -> Value {
        let r = self.http.get(self.url(path)).send().await.unwrap();
        assert_eq!(r.status(), 200, "GET {path}");
        r.json().await.unwrap()
    }

    pub async fn post(&self, path: &str, id: u32, body: &Value) -> (u16, Value) {
        let r = self
            .http
            .post(self.url(path))
            .bearer_auth(token(id))
            .json(body)
            .send()
            .await
            .unwrap();
        let status = r.status().as_u16();
        (status, r.json().await.unwrap_or(Value::Null))
    }

    pub async fn join(&self, id: u32) -> Value {
        let (s, v) = self
            .post(
                &format!("/v1/agents/{id}/join"),
                id,
                &json!({"kind": "responder", "position": [0, 0], "battery": 1.0}),
            )
            .await;
        assert_eq!(s, 200, "{v}");
        v
    }

    pub async fn report(&self, id: u32, seq: u64, scans: Value) -> (u16, Value) {
        self.post(
            &format!("/v1/agents/{id}/report"),
            id,
            &json!({"seq": seq, "step": seq * 2, "position": [0, 0], "battery": 0.9, "scans": scans}),
        )
        .await
    }
}

/// Free cells of the test map, row-major, from `/coverage`.
pub fn free_cells(coverage: &Value) -> Vec<[u64; 2]> {
    let w = coverage["width"].as_u64().unwrap();
    coverage["obstacles"]
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
        .filter(|(_, o)| !o.as_bool().unwrap())
        .map(|(i, _)| [i as u64 % w, i as u64 / w])
        .collect()
}
