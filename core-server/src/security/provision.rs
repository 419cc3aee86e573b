//! `xface-core init`: provisions a mission, and changes its team afterwards.
//!
//! ```text
//! DIR/ca.pem            the mission CA's certificate (every agent trusts it)
//! DIR/ca.key            its private key (0600); needed only to issue certificates again
//! DIR/core/core.pem     the core's certificate: the --san names plus localhost and
//!                       127.0.0.1, serverAuth, signed by the CA
//! DIR/core/core.key     its private key (0600)
//! DIR/core/tokens       the token file: `AGENT_ID sha256:HEX` lines, hashes only (0600)
//! DIR/agent-N/token     agent N's token, one line (0600)
//! DIR/agent-N/ca.pem    a copy of the CA certificate: with the token, agent N's startup kit
//! DIR/commander/token   the commander's token (0600): it alone judges finds
//!                       (`POST /v1/finds/verdict`); it reads and views, and writes as no agent
//! DIR/commander/ca.pem  the CA certificate, to install on the commander's device
//! ```
//!
//! Keys are ECDSA P-256 (rcgen on ring, the project's one crypto provider). The CA may sign
//! end-entity certificates only (path length 0) and lives as long as a mission (30 days by
//! default); both certificates start a day in the past, so that a device whose clock lags
//! (no NTP in the field) still accepts them. Tokens are 256 bits from the operating system's
//! generator, hex-encoded behind the `xf1_` prefix, and never stored by the core: it keeps
//! their SHA-256 ([`crate::api::auth`]).
//!
//! Every file is written to a temporary file beside it, synced and renamed into place, so a
//! reader (the core on SIGHUP, an operator copying a kit) never sees half a file. `init`
//! writes `ca.pem` last: it marks a finished mission, so an `init` that failed midway is
//! simply run again, while one that finished is never overwritten without `--force`.
//! `--add-agent` and `--revoke` edit the token file line by line, keeping the others and
//! every comment as they were.

use std::fmt;
use std::fs::OpenOptions;
use std::io::Write;
use std::net::IpAddr;
use std::path::{Path, PathBuf};

use rand::TryRng;
use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose,
};
use time::OffsetDateTime;
use xface_protocol::scenario::MAX_AGENTS;

use crate::api::auth::{COMMANDER, Tokens, format_hash, hash_token};

/// What every token starts with: says what it is, and its format version.
pub const TOKEN_PREFIX: &str = "xf1_";
/// Random bytes in a token (256 bits).
pub const TOKEN_BYTES: usize = 32;
/// A mission's default length, in days of certificate validity.
pub const DEFAULT_VALID_DAYS: u32 = 30;
/// The longest validity `--days` accepts.
pub const MAX_VALID_DAYS: u32 = 365;
/// The names every core certificate holds, beside the `--san` ones.
pub const ALWAYS_SANS: [&str; 2] = ["localhost", "127.0.0.1"];
/// The port the printed commands use.
pub const EXAMPLE_PORT: u16 = 8443;

/// Why provisioning stopped. Nothing is left half-written: see the module doc.
#[derive(Debug, thiserror::Error)]
pub enum ProvisionError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{path} exists: {dir} already holds a mission; --force replaces its CA, certificate \
         and every token (all kits of that mission stop working), --add-agent N / --revoke N \
         change its team"
    )]
    Exists { path: String, dir: String },
    #[error(
        "{dir}: no mission here ({missing} is missing); run `xface-core init --out {dir} --agents N` first"
    )]
    NoMission { dir: String, missing: String },
    #[error(
        "--agents {0}: must be in 1..={MAX_AGENTS} (the core holds at most {MAX_AGENTS} agents)"
    )]
    Agents(u32),
    #[error("--days {0}: must be in 1..={MAX_VALID_DAYS}")]
    Days(u32),
    #[error("--san `{san}`: {reason}")]
    San { san: String, reason: String },
    #[error("agent id 0: agent ids start at 1")]
    ZeroId,
    #[error(
        "agent {id} is already in {file}: --revoke {id} first to give it a new token, or pick another id"
    )]
    AgentExists { id: u32, file: String },
    #[error("agent {id} is not in {file} (already revoked?); it lists {listed}")]
    NoSuchAgent {
        id: u32,
        file: String,
        listed: String,
    },
    #[error("{file} already lists {MAX_AGENTS} agents, the most the core holds; revoke one first")]
    Full { file: String },
    #[error("token file: {0}")]
    Tokens(#[from] crate::api::auth::TokenFileError),
    #[error("certificate: {0}")]
    Cert(#[from] rcgen::Error),
    #[error("the operating system's random number generator failed: {0}")]
    Random(String),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ProvisionError + '_ {
    move |source| ProvisionError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Where each file of a mission directory lives.
#[derive(Clone, Debug)]
pub struct Layout {
    pub dir: PathBuf,
}

impl Layout {
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }
    pub fn ca_pem(&self) -> PathBuf {
        self.dir.join("ca.pem")
    }
    pub fn ca_key(&self) -> PathBuf {
        self.dir.join("ca.key")
    }
    pub fn core_dir(&self) -> PathBuf {
        self.dir.join("core")
    }
    pub fn core_pem(&self) -> PathBuf {
        self.core_dir().join("core.pem")
    }
    pub fn core_key(&self) -> PathBuf {
        self.core_dir().join("core.key")
    }
    pub fn tokens(&self) -> PathBuf {
        self.core_dir().join("tokens")
    }
    pub fn commander_dir(&self) -> PathBuf {
        self.dir.join("commander")
    }
    pub fn commander_token(&self) -> PathBuf {
        self.commander_dir().join("token")
    }
    pub fn agent_dir(&self, id: u32) -> PathBuf {
        self.dir.join(format!("agent-{id}"))
    }
    pub fn agent_token(&self, id: u32) -> PathBuf {
        self.agent_dir(id).join("token")
    }
    pub fn agent_ca(&self, id: u32) -> PathBuf {
        self.agent_dir(id).join("ca.pem")
    }
}

/// A fresh token: `xf1_` and 64 hex digits (256 bits from the OS generator).
pub fn generate_token() -> Result<String, ProvisionError> {
    let mut bytes = [0u8; TOKEN_BYTES];
    rand::rngs::SysRng
        .try_fill_bytes(&mut bytes)
        .map_err(|e| ProvisionError::Random(e.to_string()))?;
    let mut token = String::with_capacity(TOKEN_PREFIX.len() + 2 * TOKEN_BYTES);
    token.push_str(TOKEN_PREFIX);
    for b in bytes {
        token.push_str(&format!("{b:02x}"));
    }
    Ok(token)
}

/// The token file line of agent `id`.
pub fn token_line(id: u32, token: &str) -> String {
    format!("{id} {}", format_hash(&hash_token(token)))
}

/// What `xface-core init --agents N` is asked to make.
#[derive(Clone, Debug)]
pub struct NewMission {
    pub out: PathBuf,
    pub agents: u32,
    /// Host names or IP addresses of the core, beyond [`ALWAYS_SANS`].
    pub sans: Vec<String>,
    pub valid_days: u32,
    /// Replace a finished mission in `out`.
    pub force: bool,
}

/// What `init` wrote, printed as its summary.
#[derive(Clone, Debug)]
pub struct InitReport {
    pub layout: Layout,
    pub agents: u32,
    /// The core certificate's names, in order.
    pub sans: Vec<String>,
    pub not_after: OffsetDateTime,
    pub valid_days: u32,
    /// Kits of a replaced mission (`--force`) for agents beyond `agents`: their tokens are
    /// dead.
    pub stale_kits: Vec<PathBuf>,
}

/// Provisions a mission: CA, core certificate and key, token file, one kit per agent.
pub fn init(m: &NewMission) -> Result<InitReport, ProvisionError> {
    if !(1..=MAX_AGENTS).contains(&m.agents) {
        return Err(ProvisionError::Agents(m.agents));
    }
    if !(1..=MAX_VALID_DAYS).contains(&m.valid_days) {
        return Err(ProvisionError::Days(m.valid_days));
    }
    let sans = core_sans(&m.sans)?;
    let layout = Layout::new(&m.out);
    if !m.force {
        for path in [layout.ca_pem(), layout.ca_key(), layout.tokens()] {
            if path.exists() {
                return Err(ProvisionError::Exists {
                    path: path.display().to_string(),
                    dir: layout.dir.display().to_string(),
                });
            }
        }
    }
    // Everything that can fail without touching the disk comes first.
    let now = OffsetDateTime::now_utc();
    let issued = issue(&sans, m.valid_days, now)?;
    let tokens = (1..=m.agents)
        .map(|_| generate_token())
        .collect::<Result<Vec<_>, _>>()?;
    let commander = generate_token()?;

    make_dir(&layout.dir, None)?;
    make_dir(&layout.core_dir(), Some(0o700))?;
    write_file(&layout.core_key(), issued.core_key.as_bytes(), 0o600)?;
    write_file(&layout.core_pem(), issued.core_cert.as_bytes(), 0o644)?;
    for (id, token) in (1..).zip(&tokens) {
        write_kit(&layout, id, token, &issued.ca_cert)?;
    }
    make_dir(&layout.commander_dir(), Some(0o700))?;
    write_file(
        &layout.commander_token(),
        format!("{commander}\n").as_bytes(),
        0o600,
    )?;
    write_file(
        &layout.commander_dir().join("ca.pem"),
        issued.ca_cert.as_bytes(),
        0o644,
    )?;
    let mut file = format!(
        "# xface-core token file, written by `xface-core init` on {}.\n\
         # One `AGENT_ID sha256:HEX` line per agent: the SHA-256 of its token, never the token\n\
         # (that is in the agent's kit, agent-N/token). Change the team with\n\
         # `xface-core init --out DIR --add-agent N` or `--revoke N`, then send the core SIGHUP.\n\
         # The `commander` line is the commander's token (commander/token): it judges finds.\n",
        utc_minutes(now)
    );
    file.push_str(&format!(
        "{COMMANDER} {}\n",
        format_hash(&hash_token(&commander))
    ));
    for (id, token) in (1..).zip(&tokens) {
        file.push_str(&token_line(id, token));
        file.push('\n');
    }
    write_file(&layout.tokens(), file.as_bytes(), 0o600)?;
    write_file(&layout.ca_key(), issued.ca_key.as_bytes(), 0o600)?;
    // Last: a finished mission is one with a CA certificate (module doc).
    write_file(&layout.ca_pem(), issued.ca_cert.as_bytes(), 0o644)?;
    let stale_kits = stale_kits(&layout, m.agents);
    Ok(InitReport {
        layout,
        agents: m.agents,
        sans,
        not_after: issued.not_after,
        valid_days: m.valid_days,
        stale_kits,
    })
}

/// What `--add-agent` or `--revoke` did, printed as its summary.
#[derive(Clone, Debug)]
pub struct TeamChange {
    pub layout: Layout,
    pub id: u32,
    /// Added (a new kit), or revoked.
    pub added: bool,
    /// Agents listed in the token file now.
    pub agents: Vec<u32>,
}

/// Adds agent `id` to a provisioned mission: a new kit, and its line in the token file.
pub fn add_agent(dir: &Path, id: u32) -> Result<TeamChange, ProvisionError> {
    if id == 0 {
        return Err(ProvisionError::ZeroId);
    }
    let layout = Layout::new(dir);
    let (src, tokens) = read_tokens(&layout)?;
    let file = layout.tokens().display().to_string();
    if tokens.ids().contains(&id) {
        return Err(ProvisionError::AgentExists { id, file });
    }
    if tokens.len() >= MAX_AGENTS as usize {
        return Err(ProvisionError::Full { file });
    }
    let ca_path = layout.ca_pem();
    let ca = std::fs::read_to_string(&ca_path).map_err(io_err(&ca_path))?;
    let token = generate_token()?;
    // The kit first: a token file never lists an agent whose token was not written.
    write_kit(&layout, id, &token, &ca)?;
    let mut new = src;
    if !new.is_empty() && !new.ends_with('\n') {
        new.push('\n');
    }
    new.push_str(&token_line(id, &token));
    new.push('\n');
    let agents = rewrite_tokens(&layout, &new)?;
    Ok(TeamChange {
        layout,
        id,
        added: true,
        agents,
    })
}

/// Removes agent `id`'s line from the token file; its kit stays, with a dead token.
pub fn revoke(dir: &Path, id: u32) -> Result<TeamChange, ProvisionError> {
    let layout = Layout::new(dir);
    let (src, tokens) = read_tokens(&layout)?;
    if !tokens.ids().contains(&id) {
        let listed = tokens.ids();
        return Err(ProvisionError::NoSuchAgent {
            id,
            file: layout.tokens().display().to_string(),
            listed: if listed.is_empty() {
                "no agent".into()
            } else {
                format!("agents {}", join_ids(&listed))
            },
        });
    }
    // The parse above checked every line, so the one whose first field is `id` is its own.
    let kept: String = src
        .split_inclusive('\n')
        .filter(|line| {
            let first = line.split_whitespace().next();
            first.and_then(|f| f.parse::<u32>().ok()) != Some(id)
        })
        .collect();
    let agents = rewrite_tokens(&layout, &kept)?;
    Ok(TeamChange {
        layout,
        id,
        added: false,
        agents,
    })
}

/// The token file's text and its parse (refusing to edit a file the core would refuse).
fn read_tokens(layout: &Layout) -> Result<(String, Tokens), ProvisionError> {
    let path = layout.tokens();
    let missing = [layout.ca_pem(), path.clone()]
        .into_iter()
        .find(|p| !p.exists());
    if let Some(missing) = missing {
        return Err(ProvisionError::NoMission {
            dir: layout.dir.display().to_string(),
            missing: missing.display().to_string(),
        });
    }
    let src = std::fs::read_to_string(&path).map_err(io_err(&path))?;
    let tokens = Tokens::parse(&src, &path.display().to_string())?;
    Ok((src, tokens))
}

/// Writes the new token file atomically, after checking that it parses; returns its agents.
fn rewrite_tokens(layout: &Layout, src: &str) -> Result<Vec<u32>, ProvisionError> {
    let path = layout.tokens();
    let tokens = Tokens::parse(src, &path.display().to_string())?;
    write_file(&path, src.as_bytes(), 0o600)?;
    Ok(tokens.ids())
}

fn write_kit(layout: &Layout, id: u32, token: &str, ca: &str) -> Result<(), ProvisionError> {
    make_dir(&layout.agent_dir(id), Some(0o700))?;
    write_file(
        &layout.agent_token(id),
        format!("{token}\n").as_bytes(),
        0o600,
    )?;
    write_file(&layout.agent_ca(id), ca.as_bytes(), 0o644)
}

/// `agent-M` folders beyond `agents` (left from a replaced mission).
fn stale_kits(layout: &Layout, agents: u32) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(&layout.dir) else {
        return Vec::new();
    };
    let mut ids: Vec<u32> = entries
        .filter_map(Result::ok)
        .filter_map(|e| e.file_name().to_str()?.strip_prefix("agent-")?.parse().ok())
        .filter(|&id: &u32| id == 0 || id > agents)
        .collect();
    ids.sort_unstable();
    ids.into_iter().map(|id| layout.agent_dir(id)).collect()
}

/// The certificates and keys of a mission, PEM-encoded.
struct Issued {
    ca_cert: String,
    ca_key: String,
    core_cert: String,
    core_key: String,
    not_after: OffsetDateTime,
}

fn issue(sans: &[String], days: u32, now: OffsetDateTime) -> Result<Issued, rcgen::Error> {
    let not_before = now - time::Duration::days(1);
    let not_after = now + time::Duration::days(i64::from(days));
    let name = |cn: String| {
        let mut dn = DistinguishedName::new();
        dn.push(DnType::OrganizationName, "X-FACE");
        dn.push(DnType::CommonName, cn);
        dn
    };

    let ca_key = KeyPair::generate_for(&rcgen::PKCS_ECDSA_P256_SHA256)?;
    // Two missions provisioned in the same minute must not share an issuer name, or an agent
    // of one would see the other's core as a bad signature rather than an unknown issuer: the
    // CA's key names it too.
    let key_id: String = ca_key.public_key_raw()[1..5]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    let mut ca = CertificateParams::default();
    ca.distinguished_name = name(format!("X-FACE mission CA {} {key_id}", utc_minutes(now)));
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    ca.not_before = not_before;
    ca.not_after = not_after;
    let ca_cert = ca.self_signed(&ca_key)?;

    let mut core = CertificateParams::new(sans.to_vec())?;
    core.distinguished_name = name("xface-core".into());
    core.is_ca = IsCa::ExplicitNoCa;
    core.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    core.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth];
    core.use_authority_key_identifier_extension = true;
    core.not_before = not_before;
    core.not_after = not_after;
    let core_key = KeyPair::generate_for(&rcgen::PKCS_ECDSA_P256_SHA256)?;
    let issuer = Issuer::new(ca, &ca_key);
    let core_cert = core.signed_by(&core_key, &issuer)?;

    Ok(Issued {
        ca_cert: ca_cert.pem(),
        ca_key: ca_key.serialize_pem(),
        core_cert: core_cert.pem(),
        core_key: core_key.serialize_pem(),
        not_after,
    })
}

/// The core certificate's names: the `--san` ones (checked, lower-cased, deduplicated), then
/// [`ALWAYS_SANS`].
fn core_sans(given: &[String]) -> Result<Vec<String>, ProvisionError> {
    let mut out: Vec<String> = Vec::new();
    for raw in given {
        let san = check_san(raw).map_err(|reason| ProvisionError::San {
            san: raw.clone(),
            reason,
        })?;
        if !out.contains(&san) {
            out.push(san);
        }
    }
    for s in ALWAYS_SANS {
        if !out.iter().any(|o| o == s) {
            out.push(s.to_owned());
        }
    }
    Ok(out)
}

/// A host name or IP address as a certificate names it, or why not.
fn check_san(raw: &str) -> Result<String, String> {
    let s = raw.trim();
    if s.is_empty() {
        return Err("empty name (two commas in a row?)".into());
    }
    if let Ok(ip) = s.parse::<IpAddr>() {
        return Ok(ip.to_string());
    }
    if s.contains("://") || s.contains('/') {
        return Err("a host name or IP address only, without scheme or path".into());
    }
    if s.starts_with('[') {
        return Err("write an IPv6 address without brackets (and without port)".into());
    }
    if s.contains(':') {
        return Err("a host name or IP address only, without port".into());
    }
    if s.len() > 253 {
        return Err("longer than 253 characters".into());
    }
    for label in s.trim_end_matches('.').split('.') {
        let ok_chars = label
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-');
        if label.is_empty() || label.len() > 63 || !ok_chars {
            return Err(format!(
                "`{label}` is not a DNS label (1 to 63 letters, digits or `-`)"
            ));
        }
        if label.starts_with('-') || label.ends_with('-') {
            return Err(format!("DNS label `{label}` starts or ends with `-`"));
        }
    }
    Ok(s.trim_end_matches('.').to_ascii_lowercase())
}

fn make_dir(path: &Path, mode: Option<u32>) -> Result<(), ProvisionError> {
    let mut b = std::fs::DirBuilder::new();
    b.recursive(true);
    #[cfg(unix)]
    if let Some(mode) = mode {
        use std::os::unix::fs::DirBuilderExt;
        b.mode(mode);
    }
    #[cfg(not(unix))]
    let _ = mode;
    b.create(path).map_err(io_err(path))
}

/// Writes `path` atomically: a temporary file beside it, synced, renamed over it, then the
/// directory synced, so a crash leaves the old file or the new one, never half.
///
/// A new file gets `mode`. A file that exists keeps its mode, owner and group: an operator who
/// gave the core's group read access to the token file (deploy/README.md) must not find it
/// unreadable to the core after a `--revoke`, which would silently keep the revoked token in
/// force.
fn write_file(path: &Path, contents: &[u8], mode: u32) -> Result<(), ProvisionError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        #[cfg(unix)]
        let (mode, owner) = {
            use std::os::unix::fs::{MetadataExt, PermissionsExt};
            match std::fs::metadata(path) {
                Ok(m) => (m.permissions().mode() & 0o7777, Some((m.uid(), m.gid()))),
                Err(_) => (mode, None),
            }
        };
        let mut opts = OpenOptions::new();
        opts.write(true).create(true).truncate(true);
        #[cfg(unix)]
        {
            use std::os::unix::fs::OpenOptionsExt;
            // Created private, widened (if at all) by the explicit mode below.
            opts.mode(0o600);
        }
        #[cfg(not(unix))]
        let _ = mode;
        let mut f = opts.open(&tmp)?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::{MetadataExt, PermissionsExt};
            if let Some((uid, gid)) = owner {
                let now = f.metadata()?;
                if (now.uid(), now.gid()) != (uid, gid) {
                    std::os::unix::fs::fchown(&f, Some(uid), Some(gid)).map_err(|e| {
                        std::io::Error::new(
                            e.kind(),
                            format!(
                                "cannot keep its owner {uid}:{gid} ({e}); run as that user or root"
                            ),
                        )
                    })?;
                }
            }
            // After the chown, which may clear set-id bits; a temp file left by a crashed
            // run may also have had another mode.
            f.set_permissions(std::fs::Permissions::from_mode(mode))?;
        }
        f.write_all(contents)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        #[cfg(unix)]
        std::fs::File::open(dir)?.sync_all()?;
        Ok(())
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io_err(path)(e)
    })
}

/// `2026-05-01 09:30 UTC`.
fn utc_minutes(t: OffsetDateTime) -> String {
    format!(
        "{}-{:02}-{:02} {:02}:{:02} UTC",
        t.year(),
        u8::from(t.month()),
        t.day(),
        t.hour(),
        t.minute()
    )
}

fn join_ids(ids: &[u32]) -> String {
    ids.iter()
        .map(u32::to_string)
        .collect::<Vec<_>>()
        .join(", ")
}

/// A path as a shell word (quoted when it needs to be), for the printed commands.
fn shell(path: &Path) -> String {
    let s = path.display().to_string();
    let plain = !s.is_empty()
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"/._-+=:,@%".contains(&b));
    if plain {
        s
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// The command that starts agent `id` from its kit.
fn agent_command(layout: &Layout, id: u32, core: &str) -> String {
    format!(
        "xface-agent --id {id} --scenario SCENARIO.toml --core {core} \\\n      \
         --token \"$(cat {})\" --ca {}",
        shell(&layout.agent_token(id)),
        shell(&layout.agent_ca(id)),
    )
}

/// What a team change must be followed by.
pub const RELOAD_HINT: &str =
    "send SIGHUP to the core (systemctl reload xface-core / kill -HUP PID)";

impl fmt::Display for InitReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let l = &self.layout;
        let p = |path: PathBuf| path.display().to_string();
        // The first name is the one agents are most likely to use: the first --san.
        let first = self.sans.first().map_or("localhost", String::as_str);
        let host = if first.contains(':') {
            format!("[{first}]")
        } else {
            first.to_owned()
        };
        // Without --san the core is reachable on this machine only: bind accordingly.
        let bind = if ALWAYS_SANS.contains(&first) {
            "127.0.0.1"
        } else {
            "0.0.0.0"
        };
        writeln!(
            f,
            "mission provisioned in {} ({} agents; certificates valid until {}, {} days)",
            l.dir.display(),
            self.agents,
            utc_minutes(self.not_after),
            self.valid_days
        )?;
        writeln!(f, "  {:<28} the mission CA certificate", p(l.ca_pem()))?;
        writeln!(
            f,
            "  {:<28} its key (0600): keep it off the field network",
            p(l.ca_key())
        )?;
        writeln!(
            f,
            "  {:<28} the core's certificate for {}",
            p(l.core_pem()),
            self.sans.join(", ")
        )?;
        writeln!(f, "  {:<28} its key (0600)", p(l.core_key()))?;
        writeln!(
            f,
            "  {:<28} the token file: {} SHA-256 hashes, no token",
            p(l.tokens()),
            self.agents
        )?;
        writeln!(
            f,
            "  {:<28} the commander's token (0600): verdicts on finds, ICS exports",
            p(l.commander_token())
        )?;
        let kits = if self.agents == 1 {
            p(l.agent_dir(1))
        } else {
            format!("{} .. agent-{}", p(l.agent_dir(1)), self.agents)
        };
        writeln!(
            f,
            "  {kits:<28} one startup kit per agent: token (0600) and ca.pem"
        )?;
        if !self.stale_kits.is_empty() {
            let names: Vec<String> = self.stale_kits.iter().map(|k| p(k.clone())).collect();
            let (is, its) = if names.len() == 1 {
                ("is", "its token is")
            } else {
                ("are", "their tokens are")
            };
            writeln!(
                f,
                "  note: {} {is} left from the replaced mission: {its} dead",
                names.join(", ")
            )?;
        }
        writeln!(f, "start the core:")?;
        writeln!(
            f,
            "  xface-core --bind {bind}:{EXAMPLE_PORT} --data-dir DATA_DIR --scenario SCENARIO.toml \\\n      \
             --tls-cert {} --tls-key {} --token-file {}",
            shell(&l.core_pem()),
            shell(&l.core_key()),
            shell(&l.tokens())
        )?;
        let more = match self.agents {
            1 => String::new(),
            2 => " (agent 2 alike, with its own kit)".to_owned(),
            n => format!(" (agents 2..{n} alike, each with its own kit)"),
        };
        writeln!(f, "start agent 1{more}:")?;
        writeln!(
            f,
            "  {}",
            agent_command(l, 1, &format!("https://{host}:{EXAMPLE_PORT}"))
        )
    }
}

impl fmt::Display for TeamChange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let l = &self.layout;
        let tokens = l.tokens();
        let listed = if self.agents.is_empty() {
            "no agent is left: the core will refuse every write".to_owned()
        } else {
            format!("it lists agents {}", join_ids(&self.agents))
        };
        if self.added {
            writeln!(
                f,
                "agent {} added to {} ({listed})",
                self.id,
                tokens.display()
            )?;
            writeln!(
                f,
                "  {:<28} its token (0600)",
                l.agent_token(self.id).display()
            )?;
            writeln!(f, "  {:<28} the mission CA", l.agent_ca(self.id).display())?;
        } else {
            writeln!(
                f,
                "agent {} revoked in {} ({listed})",
                self.id,
                tokens.display()
            )?;
            writeln!(
                f,
                "  {} may stay on disk, but its token is now dead",
                l.agent_dir(self.id).display()
            )?;
        }
        writeln!(f, "{RELOAD_HINT} to apply it")?;
        if self.added {
            writeln!(f, "start agent {}:", self.id)?;
            writeln!(
                f,
                "  {}",
                agent_command(l, self.id, &format!("https://CORE_HOST:{EXAMPLE_PORT}"))
            )?;
        }
        Ok(())
    }
}

/// `xface-core init`: the command line.
#[derive(Debug, clap::Parser)]
#[command(
    name = "xface-core init",
    bin_name = "xface-core init",
    about = "Provision a mission: its CA, the core's certificate, the token file and one \
             startup kit per agent; or add or revoke an agent of it",
    group(clap::ArgGroup::new("action").required(true).args(["agents", "add_agent", "revoke"]))
)]
pub struct InitCli {
    /// The mission directory.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// A new mission with agents 1..=N (at most 64).
    #[arg(long, value_name = "N")]
    pub agents: Option<u32>,
    /// The core's host names or IP addresses for its certificate, comma-separated
    /// (localhost and 127.0.0.1 are always in it).
    #[arg(
        long,
        value_name = "HOST_OR_IP,...",
        value_delimiter = ',',
        conflicts_with_all = ["add_agent", "revoke"]
    )]
    pub san: Vec<String>,
    /// Days the certificates stay valid (default 30: a mission).
    #[arg(long, value_name = "DAYS", conflicts_with_all = ["add_agent", "revoke"])]
    pub days: Option<u32>,
    /// Replace the mission already in DIR (all its kits stop working).
    #[arg(long, conflicts_with_all = ["add_agent", "revoke"])]
    pub force: bool,
    /// Add agent N to the mission in DIR: a new kit and its token file line.
    #[arg(long, value_name = "N")]
    pub add_agent: Option<u32>,
    /// Remove agent N's line from the token file: its token stops working.
    #[arg(long, value_name = "N")]
    pub revoke: Option<u32>,
}

impl InitCli {
    /// Does what the flags ask; the summary to print.
    pub fn run(self) -> Result<String, ProvisionError> {
        if let Some(agents) = self.agents {
            let report = init(&NewMission {
                out: self.out,
                agents,
                sans: self.san,
                valid_days: self.days.unwrap_or(DEFAULT_VALID_DAYS),
                force: self.force,
            })?;
            return Ok(report.to_string());
        }
        if let Some(id) = self.add_agent {
            return Ok(add_agent(&self.out, id)?.to_string());
        }
        match self.revoke {
            Some(id) => Ok(revoke(&self.out, id)?.to_string()),
            // clap's group makes one of the three required.
            None => Err(ProvisionError::Agents(0)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_256_bit_hex_with_the_prefix_and_differ() {
        let a = generate_token().unwrap();
        let b = generate_token().unwrap();
        assert_ne!(a, b);
        for t in [&a, &b] {
            let hex = t.strip_prefix(TOKEN_PREFIX).unwrap();
            assert_eq!(hex.len(), 64, "{t}");
            assert!(
                hex.bytes()
                    .all(|c| c.is_ascii_hexdigit() && !c.is_ascii_uppercase())
            );
        }
        // A crude entropy check: 32 random bytes almost never repeat one many times.
        let bytes: Vec<u8> = (0..64)
            .map(|_| generate_token().unwrap())
            .flat_map(|t| {
                (0..32)
                    .map(|i| u8::from_str_radix(&t[4 + 2 * i..6 + 2 * i], 16).unwrap())
                    .collect::<Vec<_>>()
            })
            .collect();
        let mut counts = [0u32; 256];
        for b in &bytes {
            counts[*b as usize] += 1;
        }
        // 2048 bytes over 256 values: 8 expected per value, 40 is far beyond chance.
        assert!(counts.iter().all(|&c| c < 40), "{counts:?}");
        let line = token_line(3, &a);
        let parsed = Tokens::parse(&line, "t").unwrap();
        assert_eq!(parsed.check_token(&a).unwrap(), 3);
        assert!(!line.contains(&a[TOKEN_PREFIX.len()..]));
    }

    #[test]
    fn sans_are_checked_normalised_and_completed() {
        let sans = core_sans(&[
            "Core.Local".into(),
            "10.0.0.1".into(),
            "fe80::1".into(),
            "core.local".into(),
            "127.0.0.1".into(),
        ])
        .unwrap();
        assert_eq!(
            sans,
            [
                "core.local",
                "10.0.0.1",
                "fe80::1",
                "127.0.0.1",
                "localhost"
            ]
        );
        for (bad, why) in [
            ("", "empty"),
            ("https://core", "scheme"),
            ("core:8443", "port"),
            ("[::1]", "brackets"),
            ("a..b", "DNS label"),
            ("-core", "starts or ends"),
            ("cœur", "DNS label"),
            ("under_score", "DNS label"),
        ] {
            let e = core_sans(&[bad.into()]).unwrap_err().to_string();
            assert!(
                e.starts_with(&format!("--san `{bad}`")) && e.contains(why),
                "{e}"
            );
        }
    }

    #[test]
    fn shell_words_are_quoted_only_when_needed() {
        assert_eq!(
            shell(Path::new("/tmp/m/agent-1/token")),
            "/tmp/m/agent-1/token"
        );
        assert_eq!(shell(Path::new("my mission/x")), "'my mission/x'");
        assert_eq!(shell(Path::new("it's")), r"'it'\''s'");
    }
}
