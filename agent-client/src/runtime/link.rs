//! The agent's HTTP link to the core: typed calls over reqwest, an injector that makes the
//! link lossy on purpose (tests, demos, measurements), retries with exponential backoff and
//! jitter, and byte counters for the bandwidth figures.
//!
//! Loss model (`--loss P`): each exchange is lost with probability `P`, half the time before
//! the request leaves (the core never sees it), half the time after the core processed it (the
//! answer is dropped). The second kind is what makes idempotency necessary: a retried report
//! carries its `seq`, a retried upload its idempotency key, so the core applies each once. A
//! lost exchange fails immediately (no timeout is waited out) after the injected delay.
//!
//! TLS: for an `https://` core the client trusts exactly one root, the mission CA of the
//! agent's startup kit (`--ca`), never the system's or webpki's roots, so a server with any
//! other certificate is refused; rustls with the ring provider, as on the core.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use reqwest::header::HeaderMap;
use thiserror::Error;
use xface_protocol::seed::{self, Stream};
use xface_protocol::wire::{
    ErrorBody, JoinRequest, JoinResponse, MODEL_VERSION_HEADER, ReportRequest, ReportResponse,
    StatusResponse, UploadResponse,
};

/// Why one exchange failed.
#[derive(Debug, Error)]
pub enum LinkError {
    #[error("request dropped by the injected link loss")]
    DroppedRequest,
    #[error("answer dropped by the injected link loss")]
    DroppedAnswer,
    #[error("transport: {0}")]
    Transport(String),
    #[error("core answered {status}: {body}")]
    Status { status: u16, body: String },
    #[error("unreadable answer: {0}")]
    Decode(String),
    /// The TLS handshake failed: retried like any transport error (the core may be swapped
    /// back), and logged loudly, as it will not heal by itself.
    #[error("TLS: {0}")]
    Tls(String),
}

/// Why the link cannot be set up: bad flags or files, never retried.
#[derive(Debug, Error)]
pub enum LinkSetupError {
    #[error("--ca is required for an https core: use the ca.pem of your startup kit")]
    CaRequired,
    #[error("--core `{0}`: expected an http:// or https:// URL")]
    BadUrl(String),
    #[error("--ca {path}: {reason}")]
    Ca { path: String, reason: String },
    #[error("HTTP client: {0}")]
    Client(String),
}

impl LinkError {
    /// Worth trying again: losses, transport failures, timeouts, overload and server errors.
    /// A 4xx other than 408/429 is the caller's fault and will not heal by retrying.
    pub fn retryable(&self) -> bool {
        match self {
            Self::Status { status, .. } => matches!(*status, 408 | 429) || *status >= 500,
            _ => true,
        }
    }

    /// The HTTP status of a refused call.
    pub fn status(&self) -> Option<u16> {
        match self {
            Self::Status { status, .. } => Some(*status),
            _ => None,
        }
    }

    /// The core's refusal of this agent's protocol version (`409`, error code
    /// `incompatible_protocol`), with its detail: no retry can fix that, only an upgrade.
    pub fn incompatible_protocol(&self) -> Option<String> {
        let Self::Status { status: 409, body } = self else {
            return None;
        };
        match serde_json::from_str::<ErrorBody>(body) {
            Ok(e) if e.error == "incompatible_protocol" => Some(e.detail),
            Ok(_) => None,
            // The body is cut to 300 characters for the log: recognise the code in what is left.
            Err(_) => body
                .contains("\"incompatible_protocol\"")
                .then(|| body.clone()),
        }
    }

    /// A core from before protocol 1.1 refusing the join's `protocol` field as unknown.
    pub fn unknown_protocol_field(&self) -> bool {
        matches!(self, Self::Status { status: 422, body } if body.contains("unknown field `protocol`"))
    }
}

/// Link settings.
#[derive(Clone, Debug)]
pub struct LinkConfig {
    /// Base URL of the core, e.g. `https://10.0.0.1:8443`.
    pub core: String,
    pub token: Option<String>,
    /// The mission CA (PEM), the only root trusted for an `https://` core.
    pub ca: Option<PathBuf>,
    /// Probability that an exchange is lost, in `[0, 1]`.
    pub loss: f64,
    /// Added one-way delay per exchange.
    pub delay: Duration,
    /// Uniform extra delay in `[0, jitter]`.
    pub jitter: Duration,
    /// Per-request timeout.
    pub timeout: Duration,
    /// Seeds the injector (the `Link` stream of it).
    pub seed: u64,
}

/// Exponential backoff with jitter: attempt `k` waits a uniform time in `[d/2, d]` with
/// `d = min(cap, base * 2^k)`.
#[derive(Clone, Debug)]
pub struct Backoff {
    pub base: Duration,
    pub cap: Duration,
    attempt: u32,
}

impl Backoff {
    pub fn new(base: Duration, cap: Duration) -> Self {
        Self {
            base,
            cap,
            attempt: 0,
        }
    }

    /// The next wait; grows the exponent.
    pub fn next_delay(&mut self, rng: &mut ChaCha8Rng) -> Duration {
        let d = self
            .base
            .saturating_mul(1u32 << self.attempt.min(20))
            .min(self.cap);
        self.attempt = self.attempt.saturating_add(1);
        let half = d / 2;
        half + d.saturating_sub(half).mul_f64(rng.random::<f64>())
    }

    pub fn reset(&mut self) {
        self.attempt = 0;
    }

    pub fn attempts(&self) -> u32 {
        self.attempt
    }
}

/// Counters of the link's traffic.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LinkStats {
    /// Exchanges attempted (each retry counts).
    pub requests: u64,
    pub ok: u64,
    pub failed: u64,
    /// Exchanges lost by the injector.
    pub injected_losses: u64,
    /// Bytes put on the wire (request line, headers, body; dropped-before-send requests count
    /// nothing).
    pub bytes_sent: u64,
    /// Bytes received (status line, headers, body).
    pub bytes_received: u64,
}

impl LinkStats {
    /// Successful exchanges over attempted ones (1 before any).
    pub fn success_rate(&self) -> f64 {
        if self.requests == 0 {
            1.0
        } else {
            self.ok as f64 / self.requests as f64
        }
    }
}

/// A raw answer.
struct Answer {
    headers: HeaderMap,
    body: Vec<u8>,
}

/// How often at most a refused TLS handshake is logged.
const TLS_LOG_EVERY: Duration = Duration::from_secs(30);

/// The agent's lossy HTTP link.
pub struct Link {
    cfg: LinkConfig,
    http: reqwest::Client,
    rng: ChaCha8Rng,
    pub stats: LinkStats,
    /// When a TLS failure was last logged.
    tls_logged: Option<Instant>,
}

impl Link {
    pub fn new(cfg: LinkConfig) -> Result<Self, LinkSetupError> {
        let http = client(&cfg.core, cfg.ca.as_deref(), cfg.timeout)?;
        Ok(Self {
            rng: seed::rng(cfg.seed, Stream::Link),
            cfg: LinkConfig {
                core: cfg.core.trim_end_matches('/').to_string(),
                ..cfg
            },
            http,
            stats: LinkStats::default(),
            tls_logged: None,
        })
    }

    /// The injector's and the backoff's random stream.
    pub fn rng(&mut self) -> &mut ChaCha8Rng {
        &mut self.rng
    }

    async fn injected_delay(&mut self) {
        let jitter = self.cfg.jitter.mul_f64(self.rng.random::<f64>());
        let d = self.cfg.delay + jitter;
        if !d.is_zero() {
            tokio::time::sleep(d).await;
        }
    }

    /// One exchange through the injector.
    async fn exchange(
        &mut self,
        post: Option<(&[u8], &'static str)>,
        path: &str,
    ) -> Result<Answer, LinkError> {
        self.stats.requests += 1;
        let roll: f64 = self.rng.random();
        let loss = self.cfg.loss.clamp(0.0, 1.0);
        self.injected_delay().await;
        if roll < loss / 2.0 {
            self.stats.injected_losses += 1;
            self.stats.failed += 1;
            return Err(LinkError::DroppedRequest);
        }
        let drop_answer = roll < loss;
        let url = format!("{}{path}", self.cfg.core);
        let mut req = match post {
            Some((body, ctype)) => self
                .http
                .post(&url)
                .header(reqwest::header::CONTENT_TYPE, ctype)
                .body(body.to_vec()),
            None => self.http.get(&url),
        };
        if let Some(t) = &self.cfg.token {
            req = req.bearer_auth(t);
        }
        // Request line + Host + the headers set here + body: HTTP/1.1 framing as sent.
        let body_len = post.map_or(0, |(b, _)| b.len());
        let auth = self.cfg.token.as_ref().map_or(0, |t| t.len() + 24);
        let header_len = path.len() + 16 + self.cfg.core.len() + 10 + auth + 13;
        let framing = if post.is_some() { 50 } else { 0 };
        self.stats.bytes_sent += (header_len + framing + body_len) as u64;
        let result = async {
            let resp = req.send().await.map_err(transport)?;
            let status = resp.status();
            let headers = resp.headers().clone();
            let body = resp.bytes().await.map_err(transport)?.to_vec();
            Ok::<_, LinkError>((status, headers, body))
        }
        .await;
        let (status, headers, body) = match result {
            Ok(r) => r,
            Err(e) => {
                self.stats.failed += 1;
                if matches!(e, LinkError::Tls(_))
                    && self.tls_logged.is_none_or(|t| t.elapsed() >= TLS_LOG_EVERY)
                {
                    self.tls_logged = Some(Instant::now());
                    tracing::error!(core = %self.cfg.core, error = %e, "cannot talk to the core; retrying");
                }
                return Err(e);
            }
        };
        let head: usize = headers
            .iter()
            .map(|(k, v)| k.as_str().len() + v.len() + 4)
            .sum();
        self.stats.bytes_received += (17 + head + body.len()) as u64;
        if drop_answer {
            self.stats.injected_losses += 1;
            self.stats.failed += 1;
            return Err(LinkError::DroppedAnswer);
        }
        if !status.is_success() {
            self.stats.failed += 1;
            return Err(LinkError::Status {
                status: status.as_u16(),
                body: String::from_utf8_lossy(&body).chars().take(300).collect(),
            });
        }
        self.stats.ok += 1;
        Ok(Answer { headers, body })
    }

    /// An exchange retried up to `attempts` times with backoff while the error is retryable.
    async fn exchange_retrying(
        &mut self,
        post: Option<(&[u8], &'static str)>,
        path: &str,
        attempts: u32,
        backoff: &mut Backoff,
    ) -> Result<Answer, LinkError> {
        let mut tries = 0;
        loop {
            tries += 1;
            match self.exchange(post, path).await {
                Ok(a) => return Ok(a),
                Err(e) if e.retryable() && tries < attempts.max(1) => {
                    let d = backoff.next_delay(&mut self.rng);
                    tokio::time::sleep(d).await;
                }
                Err(e) => return Err(e),
            }
        }
    }

    fn json<T: serde::de::DeserializeOwned>(a: &Answer) -> Result<T, LinkError> {
        serde_json::from_slice(&a.body).map_err(|e| LinkError::Decode(e.to_string()))
    }

    fn body<T: serde::Serialize>(v: &T) -> Result<Vec<u8>, LinkError> {
        serde_json::to_vec(v).map_err(|e| LinkError::Decode(e.to_string()))
    }

    /// `POST /v1/agents/{id}/join`.
    pub async fn join(
        &mut self,
        id: u32,
        req: &JoinRequest,
        attempts: u32,
        backoff: &mut Backoff,
    ) -> Result<JoinResponse, LinkError> {
        self.post_json(&format!("/v1/agents/{id}/join"), req, attempts, backoff)
            .await
    }

    /// `POST /v1/agents/{id}/report`.
    pub async fn report(
        &mut self,
        id: u32,
        req: &ReportRequest,
        attempts: u32,
        backoff: &mut Backoff,
    ) -> Result<ReportResponse, LinkError> {
        self.post_json(&format!("/v1/agents/{id}/report"), req, attempts, backoff)
            .await
    }

    async fn post_json<Req: serde::Serialize, Resp: serde::de::DeserializeOwned>(
        &mut self,
        path: &str,
        req: &Req,
        attempts: u32,
        backoff: &mut Backoff,
    ) -> Result<Resp, LinkError> {
        let body = Self::body(req)?;
        let a = self
            .exchange_retrying(Some((&body, "application/json")), path, attempts, backoff)
            .await?;
        Self::json(&a)
    }

    /// `POST /v1/model` with an upload envelope.
    pub async fn upload(
        &mut self,
        envelope: &[u8],
        attempts: u32,
        backoff: &mut Backoff,
    ) -> Result<UploadResponse, LinkError> {
        let a = self
            .exchange_retrying(
                Some((envelope, "application/octet-stream")),
                "/v1/model",
                attempts,
                backoff,
            )
            .await?;
        Self::json(&a)
    }

    /// `GET /v1/model`: the global model's version and `.xfm` bytes; `None` when the core has
    /// no model yet.
    pub async fn fetch_model(
        &mut self,
        attempts: u32,
        backoff: &mut Backoff,
    ) -> Result<Option<(u64, Vec<u8>)>, LinkError> {
        match self
            .exchange_retrying(None, "/v1/model", attempts, backoff)
            .await
        {
            Ok(a) => {
                let version = a
                    .headers
                    .get(MODEL_VERSION_HEADER)
                    .and_then(|v| v.to_str().ok())
                    .and_then(|v| v.parse::<u64>().ok())
                    .ok_or_else(|| {
                        LinkError::Decode(format!("missing or bad {MODEL_VERSION_HEADER} header"))
                    })?;
                Ok(Some((version, a.body)))
            }
            Err(e) if e.status() == Some(404) => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// `GET /status`.
    pub async fn status(
        &mut self,
        attempts: u32,
        backoff: &mut Backoff,
    ) -> Result<StatusResponse, LinkError> {
        let a = self
            .exchange_retrying(None, "/status", attempts, backoff)
            .await?;
        Self::json(&a)
    }
}

/// The HTTP client for `core`: for `https://`, rustls trusting only the CA in `ca`.
pub fn client(
    core: &str,
    ca: Option<&Path>,
    timeout: Duration,
) -> Result<reqwest::Client, LinkSetupError> {
    let url = reqwest::Url::parse(core).map_err(|_| LinkSetupError::BadUrl(core.into()))?;
    let builder = reqwest::Client::builder()
        .timeout(timeout)
        .connect_timeout(timeout)
        // No root but the one added below, whatever reqwest's features bring in.
        .tls_built_in_root_certs(false);
    let builder = match url.scheme() {
        "https" => {
            let path = ca.ok_or(LinkSetupError::CaRequired)?;
            mission_ca(path)?
                .into_iter()
                .fold(builder.use_rustls_tls().https_only(true), |b, c| {
                    b.add_root_certificate(c)
                })
        }
        "http" => {
            if ca.is_some() {
                tracing::warn!(core, "--ca is ignored: the core URL is plain http://");
            }
            if !is_loopback(&url) {
                tracing::warn!(
                    core,
                    "PLAIN HTTP to a core off this machine: the token and every scan cross the \
                     network in clear; use the https:// URL and --ca of the startup kit"
                );
            }
            builder
        }
        _ => return Err(LinkSetupError::BadUrl(core.into())),
    };
    builder
        .build()
        .map_err(|e| LinkSetupError::Client(xface_protocol::errors::one_line(&e)))
}

/// The startup kit's CA certificate(s), checked here so a wrong file is named at start.
fn mission_ca(path: &Path) -> Result<Vec<reqwest::Certificate>, LinkSetupError> {
    use rustls::pki_types::CertificateDer;
    use rustls::pki_types::pem::PemObject;
    let err = |reason: String| LinkSetupError::Ca {
        path: path.display().to_string(),
        reason,
    };
    let pem = std::fs::read(path).map_err(|e| err(format!("cannot read it: {e}")))?;
    let ders = CertificateDer::pem_slice_iter(&pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|_| err("not valid PEM".into()))?;
    if ders.is_empty() {
        return Err(err(
            "not a PEM certificate (no `BEGIN CERTIFICATE` block)".into()
        ));
    }
    ders.into_iter()
        .map(|der| {
            // The store parses the certificate as a trust anchor, as the handshake will.
            rustls::RootCertStore::empty()
                .add(der.clone())
                .map_err(|e| err(format!("not a usable CA certificate: {e}")))?;
            reqwest::Certificate::from_der(&der).map_err(|e| err(e.to_string()))
        })
        .collect()
}

fn is_loopback(url: &reqwest::Url) -> bool {
    // An IPv6 host comes bracketed.
    let host = url.host_str().unwrap_or_default();
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host.eq_ignore_ascii_case("localhost")
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.to_canonical().is_loopback())
}

/// The rustls error in `e`, also when wrapped in (nested) `io::Error`s, whose `source()`
/// skips the error they wrap.
fn rustls_error<'a>(e: &'a (dyn std::error::Error + 'static)) -> Option<&'a rustls::Error> {
    if let Some(r) = e.downcast_ref::<rustls::Error>() {
        return Some(r);
    }
    let inner = e.downcast_ref::<std::io::Error>()?.get_ref()?;
    rustls_error(inner)
}

/// A failed send: TLS handshake failures apart (they need a person), the rest transport.
fn transport(e: reqwest::Error) -> LinkError {
    let text = xface_protocol::errors::one_line(&e);
    let mut next: Option<&(dyn std::error::Error + 'static)> = Some(&e);
    while let Some(cause) = next {
        match rustls_error(cause) {
            Some(rustls::Error::InvalidCertificate(why)) => {
                return LinkError::Tls(format!(
                    "the core's certificate is refused ({why:?}): it is not from the mission CA \
                     in --ca, or not for this address (wrong startup kit, or another server)"
                ));
            }
            Some(other) => return LinkError::Tls(other.to_string()),
            None => next = cause.source(),
        }
    }
    LinkError::Transport(text)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn backoff_grows_to_its_cap_with_jitter() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut b = Backoff::new(Duration::from_millis(10), Duration::from_millis(100));
        let waits: Vec<Duration> = (0..8).map(|_| b.next_delay(&mut rng)).collect();
        assert!(waits[0] >= Duration::from_millis(5) && waits[0] <= Duration::from_millis(10));
        assert!(waits[3] >= Duration::from_millis(40) && waits[3] <= Duration::from_millis(80));
        assert!(waits.iter().all(|w| *w <= Duration::from_millis(100)));
        b.reset();
        assert_eq!(b.attempts(), 0);
    }

    #[test]
    fn an_https_core_needs_a_readable_pem_ca() {
        let t = Duration::from_secs(1);
        let err = |core: &str, ca: Option<&Path>| client(core, ca, t).unwrap_err().to_string();
        assert_eq!(
            err("https://10.0.0.1:8080", None),
            "--ca is required for an https core: use the ca.pem of your startup kit"
        );
        assert!(err("ftp://10.0.0.1", None).contains("expected an http:// or https:// URL"));
        assert!(err("10.0.0.1:8080", None).contains("--core `10.0.0.1:8080`"));
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("ca.pem");
        let e = err("https://127.0.0.1:1", Some(&missing));
        assert!(
            e.starts_with("--ca ") && e.contains("ca.pem: cannot read it"),
            "{e}"
        );
        let key = dir.path().join("core.key");
        std::fs::write(
            &key,
            "-----BEGIN PRIVATE KEY-----\nMC4CAQAwBQYDK2VwBCIEIA==\n-----END PRIVATE KEY-----\n",
        )
        .unwrap();
        let e = err("https://127.0.0.1:1", Some(&key));
        assert!(e.contains("core.key: not a PEM certificate"), "{e}");
        let junk = dir.path().join("junk.pem");
        std::fs::write(
            &junk,
            "-----BEGIN CERTIFICATE-----\nAAAA\n-----END CERTIFICATE-----\n",
        )
        .unwrap();
        let e = err("https://127.0.0.1:1", Some(&junk));
        assert!(e.contains("junk.pem: not a usable CA certificate"), "{e}");
        // Plain HTTP needs no CA (off loopback it is allowed with a warning).
        assert!(client("http://127.0.0.1:8080", None, t).is_ok());
        assert!(client("http://10.0.0.1:8080", None, t).is_ok());
    }

    #[test]
    fn loopback_hosts_are_recognised() {
        let lo = |u: &str| is_loopback(&reqwest::Url::parse(u).unwrap());
        assert!(lo("http://127.0.0.1:8080") && lo("http://LOCALHOST/") && lo("http://[::1]:1"));
        assert!(lo("http://127.2.0.1"));
        assert!(!lo("http://10.0.0.1:8080") && !lo("http://[::]:1") && !lo("http://core.lan"));
    }

    #[test]
    fn an_incompatible_protocol_is_told_apart_from_other_refusals() {
        let refused = LinkError::Status {
            status: 409,
            body: r#"{"error":"incompatible_protocol","detail":"agent speaks protocol 2.0, this core 1.x (1.1): upgrade this core to protocol 2.x"}"#.into(),
        };
        assert!(refused.incompatible_protocol().unwrap().contains("upgrade"));
        let cut = LinkError::Status {
            status: 409,
            body: r#"{"error":"incompatible_protocol","detail":"agent sp"#.into(),
        };
        assert!(cut.incompatible_protocol().is_some());
        let stale = LinkError::Status {
            status: 409,
            body: r#"{"error":"conflict","detail":"stale upload"}"#.into(),
        };
        assert_eq!(stale.incompatible_protocol(), None);
        assert_eq!(LinkError::DroppedAnswer.incompatible_protocol(), None);
        let old_core = LinkError::Status {
            status: 422,
            body: "Failed to deserialize the JSON body into the target type: unknown field \
                   `protocol`, expected one of `kind`, `position`, `battery`"
                .into(),
        };
        assert!(old_core.unknown_protocol_field());
        assert!(!stale.unknown_protocol_field());
    }

    #[test]
    fn only_transient_errors_are_retried() {
        assert!(LinkError::DroppedAnswer.retryable());
        assert!(
            LinkError::Status {
                status: 503,
                body: String::new()
            }
            .retryable()
        );
        assert!(
            !LinkError::Status {
                status: 422,
                body: String::new()
            }
            .retryable()
        );
    }
}
