//! The anchor for durable reports: a bare axum handler that does what a durable report needs
//! and nothing more, so the core's report path has an honest yardstick.
//!
//! It parses the body into the core's own request type ([`ReportRequest`], through axum's
//! `Json` as the core's route does), appends it to a journal with the core's own encoding
//! ([`Journal::append`] of a [`Record::Report`]: the same frames, CRC and `fdatasync`), and
//! answers only once the report is durable. Syncs are group commits, as in the core's store:
//! one thread owns the journal, takes every report queued while the previous `fdatasync` ran,
//! and covers them with one write and one `fdatasync`. Served over plain HTTP or over TLS
//! through the core's own listener ([`xface_core::security::tls::TlsListener`]).
//!
//! Left out on purpose, since a durable report does not need them: the mission (heatmap,
//! assignment, the `changes` list of the answer), authentication, metrics and the rest of the
//! core's middleware.

use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::time::SystemTime;

use axum::extract::{Path as UrlPath, State};
use axum::routing::post;
use axum::{Json, Router};
use serde::Serialize;
use tokio::net::TcpListener;
use tokio::sync::{mpsc, oneshot};
use xface_core::store::{Journal, Record};
use xface_protocol::wire::ReportRequest;

/// Most reports one `fdatasync` covers (the core's writer batches as many).
const MAX_BATCH: usize = 512;

/// A report on its way to the journal, and who waits for it to be durable.
type Pending = (Record, oneshot::Sender<bool>);

/// What the anchor answers: the report's `seq`, once it is durable.
#[derive(Serialize)]
struct Ack {
    seq: u64,
}

/// A running anchor: its base URL, and what stops it.
pub struct Anchor {
    pub base: String,
    stop: oneshot::Sender<()>,
    served: tokio::task::JoinHandle<()>,
    syncer: std::thread::JoinHandle<()>,
}

impl Anchor {
    /// Opens a journal in `dir` and serves `POST /v1/agents/{id}/report` on a loopback port;
    /// with `tls`, over HTTPS.
    pub async fn start(dir: &Path, tls: Option<Arc<rustls::ServerConfig>>) -> Self {
        let (journal, _) = Journal::open(dir).unwrap();
        let (tx, rx) = mpsc::channel::<Pending>(4096);
        let syncer = std::thread::Builder::new()
            .name("anchor-sync".into())
            .spawn(move || group_commit(journal, rx))
            .unwrap();
        let router = Router::new()
            .route("/v1/agents/{id}/report", post(report))
            .with_state(tx);
        let listener = TcpListener::bind(SocketAddr::from(([127, 0, 0, 1], 0)))
            .await
            .unwrap();
        let addr = listener.local_addr().unwrap();
        let (stop, stop_rx) = oneshot::channel::<()>();
        let shutdown = async {
            let _ = stop_rx.await;
        };
        let scheme = if tls.is_some() { "https" } else { "http" };
        let served = tokio::spawn(async move {
            match tls {
                None => axum::serve(listener, router)
                    .with_graceful_shutdown(shutdown)
                    .await
                    .unwrap(),
                Some(config) => {
                    let listener =
                        xface_core::security::tls::TlsListener::new(listener, config).unwrap();
                    axum::serve(listener, router)
                        .with_graceful_shutdown(shutdown)
                        .await
                        .unwrap()
                }
            }
        });
        Self {
            base: format!("{scheme}://{addr}"),
            stop,
            served,
            syncer,
        }
    }

    /// Stops serving; the sync thread ends once the last handler has let go of its queue.
    pub async fn stop(self) {
        let _ = self.stop.send(());
        self.served.await.unwrap();
        tokio::task::spawn_blocking(move || self.syncer.join().unwrap())
            .await
            .unwrap();
    }
}

/// `POST /v1/agents/{id}/report`: parse, queue for the journal, answer once durable.
async fn report(
    State(tx): State<mpsc::Sender<Pending>>,
    UrlPath(id): UrlPath<u32>,
    Json(req): Json<ReportRequest>,
) -> Result<Json<Ack>, axum::http::StatusCode> {
    let unavailable = axum::http::StatusCode::SERVICE_UNAVAILABLE;
    let seq = req.seq;
    let record = Record::Report {
        id,
        at_ms: now_ms(),
        report: xface_core::api::mapping::agent_report(req).0.into(),
    };
    let (done, durable) = oneshot::channel();
    tx.send((record, done)).await.map_err(|_| unavailable)?;
    match durable.await {
        Ok(true) => Ok(Json(Ack { seq })),
        _ => Err(unavailable),
    }
}

/// The sync thread: every report queued while the previous `fdatasync` ran goes into the next
/// one (group commit); each is answered after the sync that covers it.
fn group_commit(mut journal: Journal, mut rx: mpsc::Receiver<Pending>) {
    let mut records = Vec::with_capacity(MAX_BATCH);
    let mut waiting = Vec::with_capacity(MAX_BATCH);
    while let Some((record, done)) = rx.blocking_recv() {
        records.push(record);
        waiting.push(done);
        while records.len() < MAX_BATCH {
            let Ok((record, done)) = rx.try_recv() else {
                break;
            };
            records.push(record);
            waiting.push(done);
        }
        let ok = journal.append(&records).is_ok();
        records.clear();
        for done in waiting.drain(..) {
            let _ = done.send(ok);
        }
    }
}

fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}
