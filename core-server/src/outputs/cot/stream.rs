//! The stream: a producer capturing the view under the lock into a bounded queue, and a TCP or
//! UDP sender that owns the link (reconnects with backoff, one warning per outage).

use std::io;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpStream, UdpSocket};
use tokio::sync::mpsc;
use tokio::sync::mpsc::error::TrySendError;
use tokio::task::JoinHandle;

use super::planner::*;
use super::target::*;
use crate::metrics::Metrics;
use crate::operation::state::{Shared, now_ms};
use crate::outputs::geo::GeoFrame;
use crate::outputs::view::MissionView;

/// Events waiting for the link; past this the producer drops rather than waits.
pub const QUEUE_CAPACITY: usize = 512;

pub(super) const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);
/// A TAK server that stops reading must not hold the queue forever.
pub(super) const WRITE_TIMEOUT: Duration = Duration::from_secs(10);
pub(super) const MIN_BACKOFF: Duration = Duration::from_millis(500);
pub(super) const MAX_BACKOFF: Duration = Duration::from_secs(30);

/// Puts events in the queue without waiting: a full queue drops (counted in `cot_dropped`).
/// Returns `false` once the sender is gone. Each event is followed by a newline, which TAK
/// servers accept between events and which keeps a captured stream readable.
pub fn enqueue(tx: &mpsc::Sender<Vec<u8>>, events: Vec<String>, metrics: &Metrics) -> bool {
    for e in events {
        let mut bytes = e.into_bytes();
        bytes.push(b'\n');
        match tx.try_send(bytes) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => {
                metrics.cot_dropped.inc();
            }
            Err(TrySendError::Closed(_)) => return false,
        }
    }
    true
}

/// The running stream; dropping it stops both tasks.
pub struct CotStream {
    pub(super) producer: JoinHandle<()>,
    pub(super) sender: JoinHandle<()>,
}

impl CotStream {
    /// Stops the stream (events still queued are not sent).
    pub fn abort(&self) {
        self.producer.abort();
        self.sender.abort();
    }
}

impl Drop for CotStream {
    fn drop(&mut self) {
        self.abort();
    }
}

/// Starts the stream: every `period` a view of `shared` becomes events for `target`.
pub fn spawn(
    target: CotTarget,
    shared: Arc<Shared>,
    frame: GeoFrame,
    scenario_name: Arc<str>,
    period: Duration,
) -> CotStream {
    let (tx, rx) = mpsc::channel(QUEUE_CAPACITY);
    let resync = Arc::new(AtomicBool::new(false));
    let sender = spawn_sender(target, rx, Arc::clone(&shared), Arc::clone(&resync));
    let producer = tokio::spawn(async move {
        let mut planner = Planner::new(frame, Arc::clone(&scenario_name), period);
        let mut every = tokio::time::interval(period.max(Duration::from_millis(10)));
        every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            every.tick().await;
            // The lock is held for the copy only; the guard is gone before any await.
            let view = {
                let core = shared.lock();
                MissionView::capture(&core, &scenario_name, now_ms())
            };
            let events = planner.plan(&view, resync.swap(false, Ordering::AcqRel));
            if !enqueue(&tx, events, &shared.metrics) {
                break;
            }
        }
    });
    CotStream { producer, sender }
}

/// Starts the task that owns the link: it takes events from `rx` and counts `cot_sent`,
/// `cot_dropped` and `cot_connects` in `shared`'s metrics; it sets `resync` on each new TCP
/// connection so the producer sends the whole picture to it.
pub fn spawn_sender(
    target: CotTarget,
    rx: mpsc::Receiver<Vec<u8>>,
    shared: Arc<Shared>,
    resync: Arc<AtomicBool>,
) -> JoinHandle<()> {
    tokio::spawn(async move {
        let metrics = &shared.metrics;
        match target.transport {
            Transport::Tcp => tcp_sender(&target, rx, metrics, &resync).await,
            Transport::Udp => udp_sender(&target, rx, metrics).await,
        }
    })
}

/// Waits `pause` while the link is down, dropping (and counting) what arrives meanwhile so
/// the queue holds fresh events when it is back. `false` once the producer is gone.
pub(super) async fn drain_for(
    rx: &mut mpsc::Receiver<Vec<u8>>,
    pause: Duration,
    metrics: &Metrics,
) -> bool {
    let until = tokio::time::Instant::now() + pause;
    loop {
        tokio::select! {
            () = tokio::time::sleep_until(until) => return true,
            e = rx.recv() => match e {
                Some(_) => {
                    metrics.cot_dropped.inc();
                }
                None => return false,
            },
        }
    }
}

/// Logs the first failure of an outage at warn and the rest at debug.
pub(super) struct Outage {
    pub(super) target: String,
    pub(super) down: bool,
}

impl Outage {
    pub(super) fn fail(&mut self, why: &str) {
        if self.down {
            tracing::debug!(target = %self.target, reason = why, "CoT link still down");
        } else {
            tracing::warn!(
                target = %self.target,
                reason = why,
                "CoT link down; events are dropped until it is back (retrying)"
            );
            self.down = true;
        }
    }

    pub(super) fn up(&mut self) {
        if self.down {
            tracing::info!(target = %self.target, "CoT link back");
        } else {
            tracing::info!(target = %self.target, "CoT link up");
        }
        self.down = false;
    }
}

pub(super) async fn tcp_sender(
    target: &CotTarget,
    mut rx: mpsc::Receiver<Vec<u8>>,
    metrics: &Metrics,
    resync: &AtomicBool,
) {
    let mut backoff = MIN_BACKOFF;
    let mut outage = Outage {
        target: target.to_string(),
        down: false,
    };
    let mut buf = vec![0u8; 4096];
    loop {
        let connect = TcpStream::connect((target.host.as_str(), target.port));
        let stream = match tokio::time::timeout(CONNECT_TIMEOUT, connect).await {
            Ok(Ok(s)) => Some(s),
            Ok(Err(e)) => {
                outage.fail(&format!("connect: {e}"));
                None
            }
            Err(_) => {
                outage.fail("connect timed out");
                None
            }
        };
        if let Some(stream) = stream {
            metrics.cot_connects.inc();
            outage.up();
            // Events are small and should reach the map now, not with the next one.
            let _ = stream.set_nodelay(true);
            resync.store(true, Ordering::Release);
            let (mut rd, mut wr) = stream.into_split();
            let why = loop {
                tokio::select! {
                    e = rx.recv() => {
                        let Some(e) = e else { return };
                        match tokio::time::timeout(WRITE_TIMEOUT, wr.write_all(&e)).await {
                            Ok(Ok(())) => {
                                metrics.cot_sent.inc();
                                // A connection that carried an event was a good one.
                                backoff = MIN_BACKOFF;
                            }
                            Ok(Err(err)) => {
                                metrics.cot_dropped.inc();
                                break format!("write: {err}");
                            }
                            Err(_) => {
                                metrics.cot_dropped.inc();
                                break "write timed out".to_owned();
                            }
                        }
                    }
                    // Reading notices a closed connection before an event is lost to it;
                    // what a TAK server sends (pings, other clients' events) is not ours.
                    r = rd.read(&mut buf) => match r {
                        Ok(0) => break "closed by the peer".to_owned(),
                        Ok(_) => {}
                        Err(err) => break format!("read: {err}"),
                    },
                }
            };
            outage.fail(&why);
        }
        if !drain_for(&mut rx, backoff, metrics).await {
            return;
        }
        backoff = (backoff * 2).min(MAX_BACKOFF);
    }
}

/// A socket and the address it sends to, resolved afresh after a failure.
pub(super) async fn udp_socket(target: &CotTarget) -> io::Result<(UdpSocket, SocketAddr)> {
    let addr = tokio::net::lookup_host((target.host.as_str(), target.port))
        .await?
        .next()
        .ok_or_else(|| io::Error::new(io::ErrorKind::NotFound, "no address"))?;
    let local: SocketAddr = if addr.is_ipv4() {
        ([0, 0, 0, 0], 0).into()
    } else {
        ([0u16; 8], 0).into()
    };
    Ok((UdpSocket::bind(local).await?, addr))
}

pub(super) async fn udp_sender(
    target: &CotTarget,
    mut rx: mpsc::Receiver<Vec<u8>>,
    metrics: &Metrics,
) {
    let mut backoff = MIN_BACKOFF;
    let mut outage = Outage {
        target: target.to_string(),
        down: false,
    };
    let mut socket = None;
    loop {
        if socket.is_none() {
            match udp_socket(target).await {
                Ok(s) => socket = Some(s),
                Err(e) => {
                    outage.fail(&format!("resolve/bind: {e}"));
                    if !drain_for(&mut rx, backoff, metrics).await {
                        return;
                    }
                    backoff = (backoff * 2).min(MAX_BACKOFF);
                    continue;
                }
            }
        }
        let Some(e) = rx.recv().await else { return };
        let Some((sock, addr)) = &socket else {
            continue;
        };
        match sock.send_to(&e, addr).await {
            Ok(_) => {
                metrics.cot_sent.inc();
                if outage.down {
                    outage.up();
                }
                backoff = MIN_BACKOFF;
            }
            Err(err) => {
                metrics.cot_dropped.inc();
                outage.fail(&format!("send: {err}"));
                socket = None;
            }
        }
    }
}
