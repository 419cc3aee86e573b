//! HTTPS for the core (`--tls-cert F --tls-key F`): rustls with the ring provider, and a
//! listener that hands TLS streams to `axum::serve`.
//!
//! Why a listener rather than another server: `axum::serve` already drains connections on
//! shutdown (and the live streams are ended by `EventHub::close()`), so HTTPS keeps exactly
//! the shutdown path of plain HTTP. Handshakes run in their own tasks, so a slow or silent
//! client never holds up the accept loop.

use std::io;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use rustls::ServerConfig;
use rustls::pki_types::pem::{self, PemObject};
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Semaphore, mpsc};
use tokio_rustls::TlsAcceptor;
use tokio_rustls::server::TlsStream;

/// A handshake not done by then is dropped: it holds a task and a permit.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);
/// Handshakes in flight at most; past that the accept loop waits (a flood of half-open
/// connections cannot exhaust memory).
const MAX_HANDSHAKES: usize = 256;
/// At most one log line about failed handshakes per this many milliseconds (a misconfigured
/// agent retries every few seconds; a port scan would flood the log).
const FAILURE_LOG_EVERY_MS: u64 = 10_000;

/// Why the certificate or key cannot be used; every message names the file.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    #[error("TLS certificate {path}: {reason}")]
    Cert { path: String, reason: String },
    #[error("TLS key {path}: {reason}")]
    Key { path: String, reason: String },
    #[error("TLS key {key} does not match the certificate {cert}")]
    Mismatch { cert: String, key: String },
}

/// Reads a PEM certificate chain and its private key into a server configuration (ring,
/// TLS 1.2 and 1.3, ALPN `h2` then `http/1.1`).
pub fn server_config(cert: &Path, key: &Path) -> Result<Arc<ServerConfig>, TlsError> {
    let cert_name = cert.display().to_string();
    let key_name = key.display().to_string();
    let cert_err = |reason: String| TlsError::Cert {
        path: cert_name.clone(),
        reason,
    };
    let key_err = |reason: String| TlsError::Key {
        path: key_name.clone(),
        reason,
    };
    let cert_pem = std::fs::read(cert).map_err(|e| cert_err(format!("cannot read it: {e}")))?;
    let key_pem = std::fs::read(key).map_err(|e| key_err(format!("cannot read it: {e}")))?;
    let chain = CertificateDer::pem_slice_iter(&cert_pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| cert_err(pem_reason(&e)))?;
    if chain.is_empty() {
        return Err(cert_err(
            "not a PEM certificate (no `BEGIN CERTIFICATE` block)".into(),
        ));
    }
    let private = PrivateKeyDer::from_pem_slice(&key_pem).map_err(|e| {
        key_err(match e {
            pem::Error::NoItemsFound => {
                "not a PEM private key (no `BEGIN ... PRIVATE KEY` block)".into()
            }
            e => pem_reason(&e),
        })
    })?;
    // ring is the project's one provider (no aws-lc-rs C build, so the ARM64 cross build stays
    // a linker away); rustls deprecates it only for lacking post-quantum key exchange.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    // Loaded once here only to blame the right file: `with_single_cert` reports a bad key and
    // a bad certificate alike.
    provider
        .key_provider
        .load_private_key(private.clone_key())
        .map_err(|e| key_err(format!("unusable key: {e}")))?;
    let mut config = ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| cert_err(e.to_string()))?
        .with_no_client_auth()
        .with_single_cert(chain, private)
        .map_err(|e| match e {
            rustls::Error::InconsistentKeys(rustls::InconsistentKeys::KeyMismatch) => {
                TlsError::Mismatch {
                    cert: cert_name.clone(),
                    key: key_name.clone(),
                }
            }
            e => cert_err(format!("unusable certificate: {e}")),
        })?;
    config.alpn_protocols = vec![b"h2".to_vec(), b"http/1.1".to_vec()];
    Ok(Arc::new(config))
}

/// The PEM parser's errors in words (its own text prints byte arrays).
fn pem_reason(e: &pem::Error) -> String {
    match e {
        pem::Error::MissingSectionEnd { .. } => "not valid PEM: a block has no END line".into(),
        pem::Error::IllegalSectionStart { .. } => "not valid PEM: a malformed BEGIN line".into(),
        pem::Error::Base64Decode(d) => format!("not valid PEM: bad base64 ({d})"),
        pem::Error::NoItemsFound => "no PEM block of the expected kind".into(),
        e => format!("not valid PEM: {e}"),
    }
}

/// A TCP listener whose connections are TLS streams once their handshake is done.
pub struct TlsListener {
    incoming: mpsc::Receiver<(TlsStream<TcpStream>, SocketAddr)>,
    local: SocketAddr,
    accepting: tokio::task::JoinHandle<()>,
}

impl TlsListener {
    /// Starts accepting on `tcp`; must be called inside a tokio runtime.
    pub fn new(tcp: TcpListener, config: Arc<ServerConfig>) -> io::Result<Self> {
        let local = tcp.local_addr()?;
        let (tx, incoming) = mpsc::channel(64);
        let accepting = tokio::spawn(accept_loop(tcp, TlsAcceptor::from(config), tx));
        Ok(Self {
            incoming,
            local,
            accepting,
        })
    }
}

impl Drop for TlsListener {
    fn drop(&mut self) {
        // axum drops the listener when shutdown begins: stop taking connections then.
        self.accepting.abort();
    }
}

impl axum::serve::Listener for TlsListener {
    type Io = TlsStream<TcpStream>;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        match self.incoming.recv().await {
            Some(conn) => conn,
            // The accept loop only ends when this listener is dropped, so this is never
            // reached while serving; waiting forever is what a listener with nothing to
            // accept does.
            None => std::future::pending().await,
        }
    }

    fn local_addr(&self) -> io::Result<Self::Addr> {
        Ok(self.local)
    }
}

async fn accept_loop(
    tcp: TcpListener,
    acceptor: TlsAcceptor,
    tx: mpsc::Sender<(TlsStream<TcpStream>, SocketAddr)>,
) {
    let permits = Arc::new(Semaphore::new(MAX_HANDSHAKES));
    let failures = Arc::new(FailureLog::default());
    loop {
        let Ok(permit) = Arc::clone(&permits).acquire_owned().await else {
            return;
        };
        let (stream, peer) = tokio::select! {
            r = tcp.accept() => match r {
                Ok(conn) => conn,
                Err(e) => {
                    accept_error(e).await;
                    continue;
                }
            },
            () = tx.closed() => return,
        };
        // Small answers go out at once rather than waiting for the client's delayed ACK.
        let _ = stream.set_nodelay(true);
        let (acceptor, tx, failures) = (acceptor.clone(), tx.clone(), Arc::clone(&failures));
        tokio::spawn(async move {
            let _permit = permit;
            match tokio::time::timeout(HANDSHAKE_TIMEOUT, acceptor.accept(stream)).await {
                Ok(Ok(tls)) => {
                    let _ = tx.send((tls, peer)).await;
                }
                Ok(Err(e)) => failures.note(peer, &e.to_string()),
                Err(_) => failures.note(peer, "handshake timed out"),
            }
        });
    }
}

/// As `axum::serve` does for plain TCP: a peer's reset is nothing; anything else (out of
/// file descriptors) is logged and waited out, so the loop does not spin.
async fn accept_error(e: io::Error) {
    if matches!(
        e.kind(),
        io::ErrorKind::ConnectionRefused
            | io::ErrorKind::ConnectionAborted
            | io::ErrorKind::ConnectionReset
    ) {
        return;
    }
    tracing::error!(error = %e, "accept failed; retrying in 1 s");
    tokio::time::sleep(Duration::from_secs(1)).await;
}

/// Rate-limited log of failed handshakes (wrong CA in an agent's kit, plain HTTP on the TLS
/// port, scanners).
#[derive(Default)]
struct FailureLog {
    last_ms: AtomicU64,
    suppressed: AtomicU64,
}

impl FailureLog {
    fn note(&self, peer: SocketAddr, reason: &str) {
        let now = crate::operation::state::now_ms();
        let last = self.last_ms.load(Ordering::Relaxed);
        if last != 0 && now.saturating_sub(last) < FAILURE_LOG_EVERY_MS {
            self.suppressed.fetch_add(1, Ordering::Relaxed);
            return;
        }
        if self
            .last_ms
            .compare_exchange(last, now.max(1), Ordering::Relaxed, Ordering::Relaxed)
            .is_err()
        {
            self.suppressed.fetch_add(1, Ordering::Relaxed);
            return;
        }
        let suppressed = self.suppressed.swap(0, Ordering::Relaxed);
        tracing::warn!(
            %peer,
            reason,
            more_since_last_line = suppressed,
            "TLS handshake failed (a client without the mission CA, or plain HTTP on the HTTPS port?)"
        );
    }
}
