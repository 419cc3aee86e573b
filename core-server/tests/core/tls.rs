//! HTTPS (`--tls-cert`, `--tls-key`) and the refusal of plain HTTP off loopback.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use serde_json::json;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use xface_core::Application;
use xface_core::settings::Settings;

use crate::harness::{Fixture, TestApp, client_trusting};
use crate::kit::{Ca, Kit};

/// The fixture's settings serving HTTPS with a fresh kit's core certificate.
fn tls_settings(fx: &Fixture) -> (Settings, Kit) {
    let kit = Kit::generate(&fx.path("kit"), 4, &[]).unwrap();
    let mut s = fx.settings();
    s.tls_cert = Some(kit.core_cert());
    s.tls_key = Some(kit.core_key());
    (s, kit)
}

async fn build_error(settings: Settings) -> String {
    match Application::build(settings).await {
        Ok(_) => panic!("the core started"),
        Err(e) => xface_protocol::errors::one_line(&e),
    }
}

#[tokio::test]
async fn https_serves_health_and_reports_with_a_certificate_from_the_mission_ca() {
    let fx = Fixture::new();
    let (settings, kit) = tls_settings(&fx);
    let app = TestApp::spawn_tls(settings, &kit.ca_pem()).await;
    assert!(app.url("/").starts_with("https://"));
    assert_eq!(app.get_json("/health").await["status"], "ok");
    app.join(1).await;
    let (status, answer) = app
        .report(1, 1, json!([{"cell": [0, 0], "detected": false}]))
        .await;
    assert_eq!(status, 200, "{answer}");
    assert!(answer["assignment"].is_object(), "{answer}");
    // Several requests on one connection: keep-alive over TLS.
    for _ in 0..5 {
        assert_eq!(app.get_json("/status").await["reports"], 1);
    }
    // Plain HTTP on the HTTPS port gets no answer.
    let plain = reqwest::Client::new()
        .get(format!("http://{}/health", app.addr))
        .send()
        .await;
    assert!(plain.is_err(), "{plain:?}");
    app.stop().await;
}

#[tokio::test]
async fn the_viewer_cookie_is_secure_over_https() {
    let fx = Fixture::new();
    let (mut settings, kit) = tls_settings(&fx);
    settings.protect_reads = true;
    let app = TestApp::spawn_tls(settings, &kit.ca_pem()).await;
    let pem = std::fs::read(kit.ca_pem()).unwrap();
    let no_redirect = reqwest::Client::builder()
        .use_rustls_tls()
        .tls_built_in_root_certs(false)
        .add_root_certificate(reqwest::Certificate::from_pem(&pem).unwrap())
        .redirect(reqwest::redirect::Policy::none())
        .build()
        .unwrap();
    let r = no_redirect
        .get(app.url(&format!("/?token={}", crate::harness::token(2))))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 303);
    let cookie = r.headers()["set-cookie"].to_str().unwrap();
    assert!(
        cookie.contains("; Secure") && cookie.contains("HttpOnly"),
        "{cookie}"
    );
    app.stop().await;
}

#[tokio::test]
async fn a_client_trusting_another_ca_is_refused() {
    let fx = Fixture::new();
    let (settings, kit) = tls_settings(&fx);
    let app = TestApp::spawn_tls(settings, &kit.ca_pem()).await;
    let other = Kit::generate(&fx.path("other"), 1, &[]).unwrap();
    let err = client_trusting(&other.ca_pem())
        .get(app.url("/health"))
        .send()
        .await
        .unwrap_err();
    let text = xface_protocol::errors::one_line(&err);
    assert!(text.contains("UnknownIssuer"), "{text}");
    // The core is unaffected.
    assert_eq!(app.get_json("/health").await["status"], "ok");
    app.stop().await;
}

#[tokio::test]
async fn h2_is_offered_by_alpn_and_served() {
    let fx = Fixture::new();
    let (settings, kit) = tls_settings(&fx);
    let app = TestApp::spawn_tls(settings, &kit.ca_pem()).await;
    let mut roots = rustls::RootCertStore::empty();
    let pem = std::fs::read(kit.ca_pem()).unwrap();
    for c in rustls::pki_types::pem::PemObject::pem_slice_iter(&pem) {
        roots.add(c.unwrap()).unwrap();
    }
    #[allow(deprecated)] // ring, the project's provider (see core-server/src/tls.rs)
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let mut config = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots)
        .with_no_client_auth();
    config.alpn_protocols = vec![b"h2".to_vec(), b"http/1.1".to_vec()];
    let tcp = tokio::net::TcpStream::connect(app.addr).await.unwrap();
    let name = rustls::pki_types::ServerName::try_from("localhost").unwrap();
    let mut tls = tokio_rustls::TlsConnector::from(Arc::new(config))
        .connect(name, tcp)
        .await
        .unwrap();
    assert_eq!(tls.get_ref().1.alpn_protocol(), Some(&b"h2"[..]));
    // The client preface and an empty SETTINGS frame; an HTTP/2 server answers with its own
    // SETTINGS frame (type 4).
    tls.write_all(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n\0\0\0\x04\0\0\0\0\0")
        .await
        .unwrap();
    let mut head = [0u8; 9];
    tokio::time::timeout(Duration::from_secs(5), tls.read_exact(&mut head))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(head[3], 4, "first frame {head:?}");
    drop(tls);
    app.stop().await;
}

#[tokio::test]
async fn a_graceful_stop_over_https_ends_live_streams_and_writes_the_snapshot() {
    let fx = Fixture::new();
    let (settings, kit) = tls_settings(&fx);
    let app = TestApp::spawn_tls(settings, &kit.ca_pem()).await;
    app.join(1).await;
    let mut events = app.http.get(app.url("/v1/events")).send().await.unwrap();
    assert_eq!(events.status(), 200);
    let first = tokio::time::timeout(Duration::from_secs(5), events.chunk())
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    assert!(String::from_utf8_lossy(&first).contains("snapshot"));
    tokio::time::timeout(Duration::from_secs(10), app.stop())
        .await
        .expect("the core stopped with a viewer connected over TLS");
    // The stream has ended (the hub closed it), not merely stalled.
    let rest = tokio::time::timeout(Duration::from_secs(5), async {
        while let Ok(Some(_)) = events.chunk().await {}
    })
    .await;
    assert!(rest.is_ok(), "the live stream was not ended");
    let snapshots = fx.snapshots();
    assert_eq!(snapshots, 1, "no final snapshot");
}

#[tokio::test]
async fn bad_certificate_or_key_files_are_named_with_the_reason() {
    let fx = Fixture::new();
    let (good, _kit) = tls_settings(&fx);
    let (cert, key) = (
        good.tls_cert.clone().unwrap(),
        good.tls_key.clone().unwrap(),
    );
    let (other_cert, other_key) = Ca::new("other").unwrap().issue(&["localhost"]).unwrap();
    std::fs::write(fx.path("other.key"), other_key).unwrap();
    std::fs::write(fx.path("other.pem"), other_cert).unwrap();
    std::fs::write(fx.path("garbage.pem"), "hello\n").unwrap();
    std::fs::write(fx.path("torn.pem"), "-----BEGIN CERTIFICATE-----\nMIIB\n").unwrap();
    let with = |c: std::path::PathBuf, k: std::path::PathBuf| {
        let mut s = good.clone();
        s.tls_cert = Some(c);
        s.tls_key = Some(k);
        s
    };
    let cases = [
        (
            with(fx.path("garbage.pem"), key.clone()),
            "garbage.pem",
            "not a PEM certificate",
        ),
        (
            with(fx.path("torn.pem"), key.clone()),
            "torn.pem",
            "no END line",
        ),
        (
            with(key.clone(), key.clone()),
            "core.key",
            "not a PEM certificate",
        ),
        (
            with(cert.clone(), cert.clone()),
            "core.pem",
            "not a PEM private key",
        ),
        (
            with(cert.clone(), fx.path("missing.key")),
            "missing.key",
            "cannot read it",
        ),
        (
            with(cert.clone(), fx.path("other.key")),
            "other.key",
            "does not match the certificate",
        ),
        (
            with(fx.path("other.pem"), key.clone()),
            "core.key",
            "does not match the certificate",
        ),
    ];
    for (settings, file, reason) in cases {
        let err = build_error(settings).await;
        assert!(err.contains(file) && err.contains(reason), "{file}: {err}");
        assert!(!err.contains('\n'), "{err}");
    }
    // Nothing was opened: the data dir was never created.
    assert!(!fx.path("data").exists());
}

#[tokio::test]
async fn plain_http_off_loopback_is_refused_unless_insecure_http() {
    let fx = Fixture::new();
    for bind in ["0.0.0.0:0", "[::]:0"] {
        let mut s = fx.settings();
        s.bind = bind.parse().unwrap();
        let err = build_error(s).await;
        assert!(
            err.contains(&format!("refusing plain HTTP on {bind}"))
                && err.contains("in clear")
                && err.contains("--tls-cert")
                && err.contains("xface-core init")
                && err.contains("--insecure-http"),
            "{err}"
        );
    }
    // Refused before anything was opened or bound.
    assert!(!fx.path("data").exists());
    let mut s = fx.settings();
    s.bind = SocketAddr::from(([0, 0, 0, 0], 0));
    s.insecure_http = true;
    let app = Application::build(s).await.unwrap();
    assert!(!app.tls());
    drop(app);
    // With TLS any address is fine.
    let (mut s, _kit) = tls_settings(&fx);
    s.bind = SocketAddr::from(([0, 0, 0, 0], 0));
    let app = Application::build(s).await.unwrap();
    assert!(app.tls());
}
