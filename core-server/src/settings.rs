//! Configuration, loaded in layers: defaults, then an optional TOML file (`--config`), then
//! environment variables (`XFACE_*`) and flags, validated once at start-up.

use std::ffi::OsString;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use clap::Parser;
use serde::Deserialize;

use crate::outputs::cot::{CotError, CotTarget};

/// Validated settings of one core.
#[derive(Clone, Debug)]
pub struct Settings {
    pub bind: SocketAddr,
    pub data_dir: PathBuf,
    pub scenario: PathBuf,
    pub seed: u64,
    pub token_file: Option<PathBuf>,
    pub model: Option<PathBuf>,
    /// The survivor prior model (`--prior FILE|none`).
    pub prior: PriorSource,
    pub log_json: bool,
    /// Require a token on the read endpoints too.
    pub protect_reads: bool,
    pub agent_timeout_s: f64,
    pub round_deadline_s: f64,
    pub quorum: Option<usize>,
    pub max_staleness: u64,
    pub keep_models: usize,
    /// Per-agent request rate bound (0 = none).
    pub rate_per_s: f64,
    pub rate_burst: f64,
    pub snapshot_every: u64,
    /// Largest JSON body, bytes.
    pub max_json_bytes: usize,
    /// Largest model upload, bytes.
    pub max_upload_bytes: usize,
    pub request_timeout_s: f64,
    pub sector_period_s: f64,
    pub exhausted_ratio: f64,
    /// Most changed cells listed in one report answer (more are paged).
    pub max_changes: usize,
    /// Where to stream the picture as Cursor-on-Target (`--cot-url`), if anywhere.
    pub cot_url: Option<CotTarget>,
    /// Seconds between two looks at the picture for the CoT stream.
    pub cot_period_s: f64,
    /// PEM certificate chain and key: serve HTTPS (`--tls-cert`, `--tls-key`).
    pub tls_cert: Option<PathBuf>,
    pub tls_key: Option<PathBuf>,
    /// Allow plain HTTP on a non-loopback address (`--insecure-http`).
    pub insecure_http: bool,
    /// Share the map with other teams over NATS (`--team` with `--nats`).
    pub teams: Option<crate::teams::config::TeamsConfig>,
    /// Seconds between two publishes to the other teams (with `--team`).
    pub share_every_s: f64,
    /// Seconds another team's agents keep their seats in this core's sectors after that
    /// team was last heard from (with `--team`).
    pub remote_seat_ttl_s: f64,
}

impl Settings {
    /// Defaults for everything but the three required paths.
    pub fn new(data_dir: impl Into<PathBuf>, scenario: impl Into<PathBuf>) -> Self {
        Self {
            bind: SocketAddr::from(([127, 0, 0, 1], 8080)),
            data_dir: data_dir.into(),
            scenario: scenario.into(),
            seed: 0,
            token_file: None,
            model: None,
            prior: PriorSource::Uniform,
            log_json: false,
            protect_reads: false,
            agent_timeout_s: 30.0,
            round_deadline_s: 30.0,
            quorum: None,
            max_staleness: 2,
            keep_models: 5,
            rate_per_s: 200.0,
            rate_burst: 400.0,
            snapshot_every: 20_000,
            max_json_bytes: 256 << 10,
            max_upload_bytes: xface_protocol::model::envelope::MAX_ENVELOPE_BYTES,
            request_timeout_s: 30.0,
            sector_period_s: 5.0,
            exhausted_ratio: 0.05,
            max_changes: crate::operation::board::DEFAULT_MAX_CHANGES,
            cot_url: None,
            cot_period_s: 2.0,
            tls_cert: None,
            tls_key: None,
            insecure_http: false,
            teams: None,
            share_every_s: 1.0,
            remote_seat_ttl_s: crate::teams::config::REMOTE_SEAT_TTL.as_secs_f64(),
        }
    }

    /// Checks ranges; returns a one-line reason naming the setting.
    pub fn validate(&self) -> Result<(), SettingsError> {
        let pos = |name: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(SettingsError::Invalid(
                    name,
                    format!("{v} must be a positive number"),
                ))
            }
        };
        pos("agent_timeout_s", self.agent_timeout_s)?;
        pos("round_deadline_s", self.round_deadline_s)?;
        pos("request_timeout_s", self.request_timeout_s)?;
        pos("sector_period_s", self.sector_period_s)?;
        pos("share_every_s", self.share_every_s)?;
        pos("remote_seat_ttl_s", self.remote_seat_ttl_s)?;
        pos("rate_burst", self.rate_burst)?;
        pos("cot_period_s", self.cot_period_s)?;
        if self.cot_period_s > 3600.0 {
            return Err(SettingsError::Invalid(
                "cot_period_s",
                format!("{} s is more than an hour", self.cot_period_s),
            ));
        }
        if !(self.rate_per_s.is_finite() && self.rate_per_s >= 0.0) {
            return Err(SettingsError::Invalid("rate_per_s", "must be >= 0".into()));
        }
        if !(0.0..1.0).contains(&self.exhausted_ratio) {
            return Err(SettingsError::Invalid(
                "exhausted_ratio",
                "must be in [0, 1)".into(),
            ));
        }
        if self.keep_models == 0
            || self.snapshot_every == 0
            || self.quorum == Some(0)
            || self.max_changes == 0
        {
            return Err(SettingsError::Invalid(
                "keep_models/snapshot_every/quorum/max_changes",
                "must be at least 1".into(),
            ));
        }
        if self.tls_cert.is_some() != self.tls_key.is_some() {
            return Err(SettingsError::Invalid(
                "tls_cert/tls_key",
                "give both the certificate and its key (--tls-cert F --tls-key F)".into(),
            ));
        }
        // Tokens and scans must not cross the team's radio link in clear; loopback stays open
        // for tests and the local demonstration.
        if self.tls_cert.is_none()
            && !self.insecure_http
            && !self.bind.ip().to_canonical().is_loopback()
        {
            return Err(SettingsError::PlainHttpOffLoopback(self.bind));
        }
        Ok(())
    }

    /// Serves HTTPS.
    pub fn tls(&self) -> bool {
        self.tls_cert.is_some()
    }
}

/// Where the survivor prior model comes from: a `.xfm` file, or `none` for the uniform prior.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum PriorSource {
    /// All weights 0 (`PriorModel::default()`): every free cell equally likely.
    #[default]
    Uniform,
    /// A prior model file (`PriorModel::from_bytes`).
    File(PathBuf),
}

impl From<OsString> for PriorSource {
    /// `none` is the uniform prior, anything else a file.
    fn from(v: OsString) -> Self {
        if v == "none" {
            Self::Uniform
        } else {
            Self::File(v.into())
        }
    }
}

impl From<PathBuf> for PriorSource {
    fn from(p: PathBuf) -> Self {
        p.into_os_string().into()
    }
}

/// Why the settings were refused.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    #[error("{0}: {1}")]
    File(String, String),
    #[error("setting `{0}`: {1}")]
    Invalid(&'static str, String),
    #[error("missing required setting `{0}` (flag, XFACE_* variable or config file)")]
    Missing(&'static str),
    #[error("--cot-url: {0}")]
    CotUrl(#[from] CotError),
    #[error(
        "refusing plain HTTP on {0}: it is not a loopback address, so the agents' tokens and \
         scans would cross the radio link in clear; serve HTTPS with --tls-cert core/core.pem \
         --tls-key core/core.key from `xface-core init --out DIR --agents N`, or pass \
         --insecure-http to accept that"
    )]
    PlainHttpOffLoopback(SocketAddr),
}

/// The command line (every flag also reads an `XFACE_*` environment variable).
#[derive(Debug, Parser)]
#[command(
    name = "xface-core",
    version,
    about = "The X-FACE mission core daemon",
    after_help = "Provision a mission first: xface-core init --out DIR --agents N [--san HOST_OR_IP,...] \
                  (see xface-core init --help)"
)]
pub struct Cli {
    /// Address to listen on.
    #[arg(long, env = "XFACE_BIND")]
    pub bind: Option<SocketAddr>,
    /// Directory of the journal and snapshots.
    #[arg(long, env = "XFACE_DATA_DIR")]
    pub data_dir: Option<PathBuf>,
    /// Scenario file (the map part is used; survivors never are).
    #[arg(long, env = "XFACE_SCENARIO")]
    pub scenario: Option<PathBuf>,
    #[arg(long, env = "XFACE_SEED")]
    pub seed: Option<u64>,
    /// `AGENT_ID sha256:HASH` (or `AGENT_ID TOKEN`) per line, reloaded on SIGHUP; without it
    /// writes are not authenticated.
    #[arg(long, env = "XFACE_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    /// Initial global model (.xfm).
    #[arg(long, env = "XFACE_MODEL")]
    pub model: Option<PathBuf>,
    /// Survivor prior model (.xfm), or `none` for the uniform prior (the default).
    #[arg(long, env = "XFACE_PRIOR", value_name = "FILE|none")]
    pub prior: Option<PriorSource>,
    /// Optional TOML file with any of the settings (flags and env win).
    #[arg(long, env = "XFACE_CONFIG")]
    pub config: Option<PathBuf>,
    /// JSON log lines instead of human-readable ones.
    #[arg(long, env = "XFACE_LOG_JSON")]
    pub log_json: bool,
    /// Require a token on /status, /coverage, /metrics and GET /v1/model too.
    #[arg(long, env = "XFACE_PROTECT_READS")]
    pub protect_reads: bool,
    #[arg(long, env = "XFACE_AGENT_TIMEOUT_S")]
    pub agent_timeout_s: Option<f64>,
    #[arg(long, env = "XFACE_ROUND_DEADLINE_S")]
    pub round_deadline_s: Option<f64>,
    /// Uploads that close a round (default: every active agent).
    #[arg(long, env = "XFACE_QUORUM")]
    pub quorum: Option<usize>,
    #[arg(long, env = "XFACE_MAX_STALENESS")]
    pub max_staleness: Option<u64>,
    #[arg(long, env = "XFACE_KEEP_MODELS")]
    pub keep_models: Option<usize>,
    /// Per-agent requests per second (0 = unbounded).
    #[arg(long, env = "XFACE_RATE_PER_S")]
    pub rate_per_s: Option<f64>,
    #[arg(long, env = "XFACE_RATE_BURST")]
    pub rate_burst: Option<f64>,
    #[arg(long, env = "XFACE_SNAPSHOT_EVERY")]
    pub snapshot_every: Option<u64>,
    /// Also stream the picture as Cursor-on-Target to a TAK server or client
    /// (`tcp://HOST:PORT` or `udp://HOST:PORT`; needs the scenario's `[geo]`).
    #[arg(long, env = "XFACE_COT_URL", value_name = "URL")]
    pub cot_url: Option<String>,
    /// Seconds between CoT updates (default 2).
    #[arg(long, env = "XFACE_COT_PERIOD_S")]
    pub cot_period_s: Option<f64>,
    /// Serve HTTPS with this PEM certificate (chain), e.g. core/core.pem of `xface-core init`.
    #[arg(long, env = "XFACE_TLS_CERT", value_name = "FILE")]
    pub tls_cert: Option<PathBuf>,
    /// The PEM private key of --tls-cert.
    #[arg(long, env = "XFACE_TLS_KEY", value_name = "FILE")]
    pub tls_key: Option<PathBuf>,
    /// Allow plain HTTP on a non-loopback --bind (tokens and scans then travel in clear).
    #[arg(long, env = "XFACE_INSECURE_HTTP")]
    pub insecure_http: bool,
    /// This team's id (`[a-z0-9_-]{1,32}`, also its leaf's JetStream domain); with --nats.
    #[arg(long, env = "XFACE_TEAM", requires = "nats")]
    pub team: Option<String>,
    /// The team's NATS leaf node (`nats://[user:pass@]host:port`); with --team.
    #[arg(long, env = "XFACE_NATS", value_name = "URL", requires = "team")]
    pub nats: Option<String>,
}

/// The TOML file: every key optional, unknown keys refused.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileSettings {
    pub bind: Option<SocketAddr>,
    pub data_dir: Option<PathBuf>,
    pub scenario: Option<PathBuf>,
    pub seed: Option<u64>,
    pub token_file: Option<PathBuf>,
    pub model: Option<PathBuf>,
    /// A file, or `"none"`.
    pub prior: Option<PathBuf>,
    pub log_json: Option<bool>,
    pub protect_reads: Option<bool>,
    pub agent_timeout_s: Option<f64>,
    pub round_deadline_s: Option<f64>,
    pub quorum: Option<usize>,
    pub max_staleness: Option<u64>,
    pub keep_models: Option<usize>,
    pub rate_per_s: Option<f64>,
    pub rate_burst: Option<f64>,
    pub snapshot_every: Option<u64>,
    pub max_json_bytes: Option<usize>,
    pub max_upload_bytes: Option<usize>,
    pub request_timeout_s: Option<f64>,
    pub sector_period_s: Option<f64>,
    pub exhausted_ratio: Option<f64>,
    pub max_changes: Option<usize>,
    pub cot_url: Option<String>,
    pub cot_period_s: Option<f64>,
    pub tls_cert: Option<PathBuf>,
    pub tls_key: Option<PathBuf>,
    pub insecure_http: Option<bool>,
    pub share_every_s: Option<f64>,
    pub remote_seat_ttl_s: Option<f64>,
}

/// `secs` as a duration, or an error naming the setting: zero, negative, not finite or too
/// large.
fn positive_duration(name: &'static str, secs: f64) -> Result<std::time::Duration, SettingsError> {
    std::time::Duration::try_from_secs_f64(secs)
        .ok()
        .filter(|d| !d.is_zero())
        .ok_or_else(|| SettingsError::Invalid(name, format!("{secs} must be a positive number")))
}

impl FileSettings {
    pub fn load(path: &Path) -> Result<Self, SettingsError> {
        let name = path.display().to_string();
        let src = std::fs::read_to_string(path)
            .map_err(|e| SettingsError::File(name.clone(), e.to_string()))?;
        toml::from_str(&src).map_err(|e| SettingsError::File(name, e.to_string()))
    }
}

impl Cli {
    /// Merges defaults, the config file and the flags/environment.
    pub fn settings(self) -> Result<Settings, SettingsError> {
        let file = match &self.config {
            Some(p) => FileSettings::load(p)?,
            None => FileSettings::default(),
        };
        let data_dir = self
            .data_dir
            .or(file.data_dir)
            .ok_or(SettingsError::Missing("data_dir"))?;
        let scenario = self
            .scenario
            .or(file.scenario)
            .ok_or(SettingsError::Missing("scenario"))?;
        let mut s = Settings::new(data_dir, scenario);
        macro_rules! layer {
            ($($f:ident),*) => { $( if let Some(v) = self.$f.or(file.$f) { s.$f = v; } )* };
        }
        layer!(
            bind,
            seed,
            agent_timeout_s,
            round_deadline_s,
            max_staleness,
            keep_models,
            rate_per_s,
            rate_burst,
            snapshot_every,
            cot_period_s
        );
        macro_rules! file_only {
            ($($f:ident),*) => { $( if let Some(v) = file.$f { s.$f = v; } )* };
        }
        file_only!(
            max_json_bytes,
            max_upload_bytes,
            request_timeout_s,
            sector_period_s,
            exhausted_ratio,
            max_changes,
            share_every_s,
            remote_seat_ttl_s
        );
        s.token_file = self.token_file.or(file.token_file);
        s.model = self.model.or(file.model);
        if let Some(p) = self.prior.or(file.prior.map(PriorSource::from)) {
            s.prior = p;
        }
        s.quorum = self.quorum.or(file.quorum);
        if let Some(url) = self.cot_url.or(file.cot_url) {
            s.cot_url = Some(CotTarget::parse(&url)?);
        }
        if let (Some(team), Some(url)) = (self.team, self.nats) {
            if !crate::teams::messages::valid_team(&team) {
                return Err(SettingsError::Invalid(
                    "team",
                    format!("{team:?} is not 1-32 of [a-z0-9_-]"),
                ));
            }
            let mut teams = crate::teams::config::TeamsConfig::new(team, url);
            teams.publish_every = positive_duration("share_every_s", s.share_every_s)?;
            teams.remote_seat_ttl = positive_duration("remote_seat_ttl_s", s.remote_seat_ttl_s)?;
            s.teams = Some(teams);
        }
        s.log_json = self.log_json || file.log_json.unwrap_or(false);
        s.protect_reads = self.protect_reads || file.protect_reads.unwrap_or(false);
        s.tls_cert = self.tls_cert.or(file.tls_cert);
        s.tls_key = self.tls_key.or(file.tls_key);
        s.insecure_http = self.insecure_http || file.insecure_http.unwrap_or(false);
        s.validate()?;
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn the_shipped_example_config_parses_and_validates() {
        let src = include_str!("../../deploy/xface-core.toml");
        let file: FileSettings = toml::from_str(src).unwrap();
        let mut s = Settings::new(file.data_dir.unwrap(), file.scenario.unwrap());
        s.max_changes = file.max_changes.unwrap();
        s.exhausted_ratio = file.exhausted_ratio.unwrap();
        // The shipped config listens on the LAN, so it must serve HTTPS.
        s.bind = file.bind.unwrap();
        assert!(!s.bind.ip().is_loopback());
        s.tls_cert = file.tls_cert;
        s.tls_key = file.tls_key;
        assert_eq!(file.insecure_http, None);
        s.validate().unwrap();
        assert_eq!(s.max_changes, crate::operation::board::DEFAULT_MAX_CHANGES);
        assert!(matches!(
            file.prior.map(PriorSource::from),
            Some(PriorSource::File(_))
        ));
    }

    fn parse(args: &[&str]) -> Settings {
        let mut all = vec!["xface-core", "--data-dir", "d", "--scenario", "s.toml"];
        all.extend_from_slice(args);
        Cli::try_parse_from(all).unwrap().settings().unwrap()
    }

    #[test]
    fn the_seat_ttl_of_other_teams_comes_from_the_file_and_must_be_positive() {
        let dir = tempfile::tempdir().unwrap();
        let conf = dir.path().join("core.toml");
        let with = |body: &str| {
            std::fs::write(&conf, body).unwrap();
            let args = ["--config", conf.to_str().unwrap(), "--team", "a"];
            let mut all = vec!["xface-core", "--data-dir", "d", "--scenario", "s.toml"];
            all.extend_from_slice(&args);
            all.extend_from_slice(&["--nats", "nats://127.0.0.1:4222"]);
            Cli::try_parse_from(all).unwrap().settings()
        };
        let teams = with("").unwrap().teams.unwrap();
        assert_eq!(teams.remote_seat_ttl, crate::teams::config::REMOTE_SEAT_TTL);
        let teams = with("remote_seat_ttl_s = 0.6").unwrap().teams.unwrap();
        assert_eq!(teams.remote_seat_ttl, std::time::Duration::from_millis(600));
        let err = with("remote_seat_ttl_s = 0").unwrap_err().to_string();
        assert!(err.contains("remote_seat_ttl_s"), "{err}");
    }

    #[test]
    fn the_cot_url_is_parsed_and_a_bad_one_names_the_flag() {
        let s = parse(&["--cot-url", "tcp://127.0.0.1:8087", "--cot-period-s", "0.5"]);
        let t = s.cot_url.unwrap();
        assert_eq!((t.host.as_str(), t.port), ("127.0.0.1", 8087));
        assert_eq!(s.cot_period_s, 0.5);
        let all = ["xface-core", "--data-dir", "d", "--scenario", "s.toml"];
        let bad = Cli::try_parse_from(all.iter().chain(&["--cot-url", "http://x:1"]))
            .unwrap()
            .settings()
            .unwrap_err()
            .to_string();
        assert!(bad.starts_with("--cot-url: `http://x:1`"), "{bad}");
        for period in ["0", "-1", "NaN", "1e300"] {
            let flag = format!("--cot-period-s={period}");
            let err = Cli::try_parse_from(all.iter().copied().chain([flag.as_str()]))
                .unwrap()
                .settings()
                .unwrap_err()
                .to_string();
            assert!(err.contains("cot_period_s"), "{period}: {err}");
        }
        let file: FileSettings =
            toml::from_str("cot_url = \"udp://[::1]:6969\"\ncot_period_s = 1.0").unwrap();
        assert_eq!(file.cot_url.as_deref(), Some("udp://[::1]:6969"));
    }

    fn parse_err(args: &[&str]) -> String {
        let mut all = vec!["xface-core", "--data-dir", "d", "--scenario", "s.toml"];
        all.extend_from_slice(args);
        Cli::try_parse_from(all)
            .unwrap()
            .settings()
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn tls_takes_a_certificate_and_its_key_from_flags_or_the_file() {
        let s = parse(&[
            "--tls-cert",
            "c.pem",
            "--tls-key",
            "k.pem",
            "--bind",
            "0.0.0.0:8443",
        ]);
        assert_eq!(s.tls_cert, Some(PathBuf::from("c.pem")));
        assert_eq!(s.tls_key, Some(PathBuf::from("k.pem")));
        assert!(s.tls());
        for half in [["--tls-cert", "c.pem"], ["--tls-key", "k.pem"]] {
            let err = parse_err(&half);
            assert!(err.contains("tls_cert/tls_key"), "{err}");
        }
        let file: FileSettings = toml::from_str(
            "tls_cert = \"/etc/xface/core.pem\"\ntls_key = \"/etc/xface/core.key\"\ninsecure_http = false",
        )
        .unwrap();
        assert_eq!(file.tls_cert, Some(PathBuf::from("/etc/xface/core.pem")));
        assert_eq!(file.insecure_http, Some(false));
    }

    #[test]
    fn plain_http_is_for_loopback_unless_insecure_http() {
        for bind in [
            "127.0.0.1:1",
            "127.1.2.3:1",
            "[::1]:1",
            "[::ffff:127.0.0.1]:1",
        ] {
            let mut s = Settings::new("d", "s.toml");
            s.bind = bind.parse().unwrap();
            s.validate().unwrap();
        }
        for bind in [
            "0.0.0.0:8080",
            "[::]:8080",
            "192.168.1.10:8080",
            "[::ffff:10.0.0.1]:1",
        ] {
            let err = parse_err(&["--bind", bind]);
            assert!(err.starts_with("refusing plain HTTP on "), "{bind}: {err}");
            assert!(
                err.contains("in clear") && err.contains("--insecure-http"),
                "{err}"
            );
            let s = parse(&["--bind", bind, "--insecure-http"]);
            assert!(s.insecure_http && !s.tls());
        }
    }

    #[test]
    fn the_prior_is_a_file_or_none_and_uniform_by_default() {
        // The variable may be set in the environment of whoever runs the tests.
        if std::env::var_os("XFACE_PRIOR").is_none() {
            assert_eq!(parse(&[]).prior, PriorSource::Uniform);
        }
        assert_eq!(parse(&["--prior", "none"]).prior, PriorSource::Uniform);
        assert_eq!(
            parse(&["--prior", "models/prior.xfm"]).prior,
            PriorSource::File("models/prior.xfm".into())
        );
        let file: FileSettings = toml::from_str("prior = \"none\"").unwrap();
        assert_eq!(
            file.prior.map(PriorSource::from),
            Some(PriorSource::Uniform)
        );
    }
}
