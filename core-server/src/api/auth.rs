//! Bearer tokens (`--token-file`), their reload on SIGHUP, and the per-agent rate bound.
//!
//! The token file has one `AGENT_ID SECRET` pair a line (or `commander SECRET`: the one token
//! that may judge finds, `POST /v1/finds/verdict`, and nothing an agent does), where SECRET is either
//! `sha256:<64 hex digits>`, the SHA-256 of the agent's token (what `xface-core init` writes,
//! so a stolen token file authenticates nobody), or the token itself in clear (the format of
//! earlier releases; still accepted, with a warning at every load).
//!
//! A presented token is hashed, and the hash is compared with every entry in constant time
//! ([`subtle`]), never stopping at the first differing byte or the first match. Strictly, a
//! map keyed by the hash would already be safe enough, since an attacker cannot choose the
//! bits of the SHA-256 they make the core compare; the full scan costs one comparison of 32
//! bytes per listed agent a request and leaves nothing to argue about.
//!
//! [`TokenStore`] holds the current [`Tokens`] behind a std `RwLock` (taken only to clone an
//! `Arc`, never across an `.await`), so a reload swaps them without a restart: a revoked
//! agent gets 401 on its next request, and the mission state is not touched.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, RwLock};
use std::time::Instant;

use axum::http::HeaderMap;
use sha2::{Digest, Sha256};
use subtle::{Choice, ConditionallySelectable, ConstantTimeEq};

use crate::api::error::AppError;

/// The prefix of a hashed secret in the token file.
pub const HASH_PREFIX: &str = "sha256:";

/// The SHA-256 of a token.
pub type TokenHash = [u8; 32];

/// The hash the token file keeps for `token`.
pub fn hash_token(token: &str) -> TokenHash {
    Sha256::digest(token.as_bytes()).into()
}

/// `sha256:<hex>`, as a token file line holds it.
pub fn format_hash(hash: &TokenHash) -> String {
    let mut s = String::with_capacity(HASH_PREFIX.len() + 64);
    s.push_str(HASH_PREFIX);
    for b in hash {
        s.push_str(&format!("{b:02x}"));
    }
    s
}

/// The 32 bytes of 64 hex digits (either case).
fn parse_hex_hash(hex: &str) -> Result<TokenHash, String> {
    if hex.len() != 64 {
        return Err(format!(
            "`{HASH_PREFIX}` must be followed by 64 hex digits (a SHA-256), found {} characters",
            hex.len()
        ));
    }
    let mut out = [0u8; 32];
    for (i, pair) in hex.as_bytes().chunks_exact(2).enumerate() {
        let digits = std::str::from_utf8(pair).ok();
        out[i] = digits
            .and_then(|d| u8::from_str_radix(d, 16).ok())
            .ok_or_else(|| {
                format!("`{HASH_PREFIX}` hash holds a character that is not a hex digit")
            })?;
    }
    Ok(out)
}

/// A hash as four native-endian words, for [`Tokens::lookup`]'s comparison.
fn hash_words(hash: &TokenHash) -> [u64; 4] {
    std::array::from_fn(|w| {
        let mut word = [0u8; 8];
        word.copy_from_slice(&hash[8 * w..8 * w + 8]);
        u64::from_ne_bytes(word)
    })
}

/// Why a token file was refused.
#[derive(Debug, thiserror::Error)]
pub enum TokenFileError {
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}:{line}: {reason}")]
    Line {
        file: String,
        line: usize,
        reason: String,
    },
}

/// Who may write: the hash of each agent's token.
#[derive(Clone, Debug, Default)]
pub struct Tokens {
    entries: Vec<(TokenHash, u32)>,
    /// The commander's token: it judges finds and views, and writes as no agent.
    commander: Option<TokenHash>,
    /// Lines (1-based) whose token is stored in clear.
    plain_lines: Vec<usize>,
}

impl Tokens {
    /// Parses `AGENT_ID sha256:HEX` and `AGENT_ID TOKEN` lines; blank lines and `#` comments
    /// are skipped. Duplicate ids or tokens, malformed hashes and tokens shorter than 8
    /// characters are errors naming the line.
    pub fn parse(src: &str, file: &str) -> Result<Self, TokenFileError> {
        let mut entries: Vec<(TokenHash, u32)> = Vec::new();
        let mut plain_lines = Vec::new();
        let mut ids = HashSet::new();
        let mut seen: HashMap<TokenHash, (u32, usize)> = HashMap::new();
        let mut commander: Option<(TokenHash, usize)> = None;
        for (n, line) in src.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let err = |reason: String| TokenFileError::Line {
                file: file.to_owned(),
                line: n + 1,
                reason,
            };
            let mut parts = line.split_whitespace();
            let (Some(id), Some(secret), None) = (parts.next(), parts.next(), parts.next()) else {
                return Err(err(
                    "expected `AGENT_ID sha256:HASH` (or `AGENT_ID TOKEN`)".into()
                ));
            };
            let is_commander = id == COMMANDER;
            let id: u32 = if is_commander {
                0
            } else {
                id.parse().map_err(|_| {
                    err(format!(
                        "agent id `{id}` is not a number (nor `{COMMANDER}`)"
                    ))
                })?
            };
            let hash = match secret.strip_prefix(HASH_PREFIX) {
                Some(hex) => parse_hex_hash(hex).map_err(err)?,
                None => {
                    if secret.len() < 8 {
                        return Err(err("token shorter than 8 characters".into()));
                    }
                    plain_lines.push(n + 1);
                    hash_token(secret)
                }
            };
            if is_commander {
                if commander.is_some() {
                    return Err(err(format!("`{COMMANDER}` listed twice")));
                }
                if let Some((other, at)) = seen.get(&hash) {
                    return Err(err(format!(
                        "token used twice (agent {other} on line {at} has the same one)"
                    )));
                }
                commander = Some((hash, n + 1));
                continue;
            }
            if !ids.insert(id) {
                return Err(err(format!("agent {id} listed twice")));
            }
            if commander.is_some_and(|(h, _)| h == hash) {
                return Err(err(format!(
                    "token used twice (`{COMMANDER}` has the same one)"
                )));
            }
            if let Some((other, at)) = seen.insert(hash, (id, n + 1)) {
                return Err(err(format!(
                    "token used twice (agent {other} on line {at} has the same one)"
                )));
            }
            entries.push((hash, id));
        }
        Ok(Self {
            entries,
            commander: commander.map(|(h, _)| h),
            plain_lines,
        })
    }

    /// Reads and parses a token file, and warns (once for the file) about tokens kept in
    /// clear and about a file that lets nobody in.
    pub fn load(path: &Path) -> Result<Self, TokenFileError> {
        let file = path.display().to_string();
        let src = std::fs::read_to_string(path).map_err(|source| TokenFileError::Io {
            file: file.clone(),
            source,
        })?;
        let tokens = Self::parse(&src, &file)?;
        if !tokens.plain_lines.is_empty() {
            tracing::warn!(
                file = %file,
                lines = ?tokens.plain_lines,
                "{} token(s) stored in clear in the token file: anyone who reads it can write as \
                 those agents; `xface-core init` writes SHA-256 hashes only",
                tokens.plain_lines.len()
            );
        }
        if tokens.is_empty() {
            tracing::warn!(file = %file, "the token file lists no agent: every write is refused");
        }
        Ok(tokens)
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// How many agents may write.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// The agents listed, ascending.
    pub fn ids(&self) -> Vec<u32> {
        let mut ids: Vec<u32> = self.entries.iter().map(|(_, id)| *id).collect();
        ids.sort_unstable();
        ids
    }

    /// The lines (1-based) whose token is stored in clear.
    pub fn plain_lines(&self) -> &[usize] {
        &self.plain_lines
    }

    /// Whether the file names a commander.
    pub fn has_commander(&self) -> bool {
        self.commander.is_some()
    }

    /// Whether `token` is the commander's (compared in constant time).
    pub fn is_commander(&self, token: &str) -> bool {
        self.commander
            .is_some_and(|h| bool::from(h.ct_eq(&hash_token(token))))
    }

    /// The commander's `Authorization: Bearer` token, or why not: 401 for none or an unknown
    /// one, 403 for an agent's (it is valid, and still may not judge finds).
    pub fn check_commander(&self, token: Option<&str>) -> Result<(), AppError> {
        let token = token.ok_or_else(|| {
            AppError::Unauthorized("missing the commander's `Authorization: Bearer TOKEN`".into())
        })?;
        if self.is_commander(token) {
            return Ok(());
        }
        match self.lookup(token) {
            Some(id) => Err(AppError::Forbidden(format!(
                "agent {id}'s token cannot judge finds: the commander's token (DIR/commander/token from `xface-core init`) can"
            ))),
            None => Err(AppError::Unauthorized("unknown token".into())),
        }
    }

    /// Whether `token` may read (an agent's or the commander's).
    pub fn may_view(&self, token: &str) -> bool {
        self.is_commander(token) || self.lookup(token).is_some()
    }

    /// The caller named by the `Authorization: Bearer` header.
    pub fn check(&self, headers: &HeaderMap) -> Result<u32, AppError> {
        self.check_token(bearer(headers)?)
    }

    /// The agent a bare token belongs to.
    pub fn check_token(&self, token: &str) -> Result<u32, AppError> {
        self.lookup(token)
            .ok_or_else(|| AppError::Unauthorized("unknown token".into()))
    }

    /// Hashes `token` and compares it with every entry in constant time (module doc).
    ///
    /// Each entry is compared as four 64-bit words, their differences OR-ed together without a
    /// branch, and one constant-time test of the result: the same answer in the same time for
    /// every entry as a byte-wise `ct_eq`, whose barrier per byte made this scan a visible
    /// share of a report's CPU time under load (256 entries, 8 KiB of barriers a request).
    fn lookup(&self, token: &str) -> Option<u32> {
        let presented = hash_words(&hash_token(token));
        let mut found = Choice::from(0);
        let mut id = 0u32;
        for (hash, entry) in &self.entries {
            let entry_words = hash_words(hash);
            let diff = (0..4).fold(0u64, |acc, w| acc | (entry_words[w] ^ presented[w]));
            let same = diff.ct_eq(&0);
            id.conditional_assign(entry, same);
            found |= same;
        }
        bool::from(found).then_some(id)
    }

    /// Agents whose entry differs between `self` (old) and `new`: added, removed, changed.
    fn diff(&self, new: &Tokens) -> (Vec<u32>, Vec<u32>, Vec<u32>) {
        let old: HashMap<u32, TokenHash> = self.entries.iter().map(|(h, i)| (*i, *h)).collect();
        let new: HashMap<u32, TokenHash> = new.entries.iter().map(|(h, i)| (*i, *h)).collect();
        let mut added: Vec<u32> = new
            .keys()
            .filter(|i| !old.contains_key(i))
            .copied()
            .collect();
        let mut removed: Vec<u32> = old
            .keys()
            .filter(|i| !new.contains_key(i))
            .copied()
            .collect();
        let mut changed: Vec<u32> = new
            .iter()
            .filter(|(i, h)| old.get(i).is_some_and(|o| o != *h))
            .map(|(i, _)| *i)
            .collect();
        added.sort_unstable();
        removed.sort_unstable();
        changed.sort_unstable();
        (added, removed, changed)
    }
}

/// The commander's name in the token file.
pub const COMMANDER: &str = "commander";

/// The token of an `Authorization: Bearer TOKEN` header.
pub fn bearer_token(headers: &HeaderMap) -> Option<&str> {
    bearer(headers).ok()
}

/// The token of an `Authorization: Bearer TOKEN` header.
fn bearer(headers: &HeaderMap) -> Result<&str, AppError> {
    let value = headers
        .get(axum::http::header::AUTHORIZATION)
        .ok_or_else(|| {
            AppError::Unauthorized("missing `Authorization: Bearer TOKEN` header".into())
        })?;
    value
        .to_str()
        .ok()
        .and_then(|v| v.strip_prefix("Bearer "))
        .map(str::trim)
        .ok_or_else(|| AppError::Unauthorized("malformed Authorization header".into()))
}

/// Why a reload changed nothing.
#[derive(Debug, thiserror::Error)]
pub enum ReloadError {
    #[error("no --token-file: writes are not authenticated and there is nothing to reload")]
    NoFile,
    #[error("{0} (the previous tokens stay in force)")]
    File(#[from] TokenFileError),
}

/// What a successful reload changed.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Reloaded {
    /// Agents listed now.
    pub agents: usize,
    pub added: Vec<u32>,
    /// Revoked: their next request gets 401.
    pub removed: Vec<u32>,
    /// Listed before and now, with another token.
    pub changed: Vec<u32>,
}

/// The tokens in force, swappable at run time (SIGHUP, [`TokenStore::reload`]).
#[derive(Debug)]
pub struct TokenStore {
    file: Option<PathBuf>,
    current: RwLock<Arc<Tokens>>,
}

impl TokenStore {
    /// Loads `file`; without one, nobody is listed (the core then runs open, see `AppState`).
    pub fn open(file: Option<&Path>) -> Result<Self, TokenFileError> {
        let tokens = match file {
            Some(p) => Tokens::load(p)?,
            None => Tokens::default(),
        };
        Ok(Self {
            file: file.map(Path::to_path_buf),
            current: RwLock::new(Arc::new(tokens)),
        })
    }

    /// Fixed tokens, not backed by a file (tests, embedding).
    pub fn fixed(tokens: Tokens) -> Self {
        Self {
            file: None,
            current: RwLock::new(Arc::new(tokens)),
        }
    }

    /// The token file reloads read, if any.
    pub fn file(&self) -> Option<&Path> {
        self.file.as_deref()
    }

    /// The tokens in force now.
    pub fn current(&self) -> Arc<Tokens> {
        // A poisoned lock still holds a whole `Arc` (a swap cannot half-happen): use it.
        Arc::clone(&self.current.read().unwrap_or_else(|e| e.into_inner()))
    }

    pub fn check(&self, headers: &HeaderMap) -> Result<u32, AppError> {
        self.current().check(headers)
    }

    pub fn check_token(&self, token: &str) -> Result<u32, AppError> {
        self.current().check_token(token)
    }

    /// Re-reads the token file and swaps it in; a file that does not load changes nothing.
    /// This is what SIGHUP does ([`reload_on_hangup`]).
    pub fn reload(&self) -> Result<Reloaded, ReloadError> {
        let file = self.file.as_deref().ok_or(ReloadError::NoFile)?;
        let new = Arc::new(Tokens::load(file)?);
        let mut slot = self.current.write().unwrap_or_else(|e| e.into_inner());
        let (added, removed, changed) = slot.diff(&new);
        let agents = new.len();
        *slot = new;
        Ok(Reloaded {
            agents,
            added,
            removed,
            changed,
        })
    }

    /// [`TokenStore::reload`], with its outcome logged.
    pub fn reload_logged(&self) {
        let file = self
            .file
            .as_deref()
            .map(|p| p.display().to_string())
            .unwrap_or_default();
        match self.reload() {
            Ok(r) => tracing::info!(
                file = %file,
                agents = r.agents,
                added = ?r.added,
                revoked = ?r.removed,
                changed = ?r.changed,
                "token file reloaded"
            ),
            Err(ReloadError::NoFile) => tracing::warn!("token reload: {}", ReloadError::NoFile),
            Err(e) => tracing::error!("token reload failed: {e}"),
        }
    }
}

/// Installs the SIGHUP handler now (so that a SIGHUP from here on can no longer kill the
/// process) and returns the task that reloads `store` on each one.
#[cfg(unix)]
pub fn reload_on_hangup(store: Arc<TokenStore>) -> std::io::Result<HangupReloader> {
    let signal = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::hangup())?;
    Ok(HangupReloader { signal, store })
}

/// A SIGHUP handler installed but not yet running ([`reload_on_hangup`]).
#[cfg(unix)]
#[derive(Debug)]
pub struct HangupReloader {
    signal: tokio::signal::unix::Signal,
    store: Arc<TokenStore>,
}

#[cfg(unix)]
impl HangupReloader {
    /// Reloads on every SIGHUP until aborted.
    pub fn spawn(mut self) -> tokio::task::JoinHandle<()> {
        tokio::spawn(async move {
            while self.signal.recv().await.is_some() {
                tracing::info!("SIGHUP: reloading the token file");
                let store = Arc::clone(&self.store);
                // A small file, but a blocking read does not belong on a runtime worker.
                let _ = tokio::task::spawn_blocking(move || store.reload_logged()).await;
            }
        })
    }
}

/// A token bucket per agent: `rate` requests a second on average, bursts up to `burst`.
#[derive(Debug)]
pub struct RateLimiter {
    rate: f64,
    burst: f64,
    buckets: Mutex<HashMap<u32, (f64, Instant)>>,
}

impl RateLimiter {
    pub fn new(rate: f64, burst: f64) -> Self {
        Self {
            rate: rate.max(0.0),
            burst: burst.max(1.0),
            buckets: Mutex::new(HashMap::new()),
        }
    }

    /// Takes one token for `id`, or refuses with 429.
    pub fn take(&self, id: u32) -> Result<(), AppError> {
        if self.rate <= 0.0 {
            return Ok(());
        }
        let now = Instant::now();
        let mut buckets = self.buckets.lock().unwrap_or_else(|e| e.into_inner());
        let (tokens, at) = buckets.entry(id).or_insert((self.burst, now));
        *tokens = (*tokens + now.duration_since(*at).as_secs_f64() * self.rate).min(self.burst);
        *at = now;
        if *tokens >= 1.0 {
            *tokens -= 1.0;
            Ok(())
        } else {
            Err(AppError::RateLimited(format!(
                "agent {id} exceeds {} requests/s (burst {})",
                self.rate, self.burst
            )))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn token_file_lines_are_checked() {
        let t = Tokens::parse("# team\n1 secret-one\n\n2 secret-two\n", "t").unwrap();
        let mut h = HeaderMap::new();
        h.insert("authorization", "Bearer secret-two".parse().unwrap());
        assert_eq!(t.check(&h).unwrap(), 2);
        assert_eq!(t.plain_lines(), &[2, 4]);
        assert!(
            Tokens::parse("x secret-one\n", "t")
                .unwrap_err()
                .to_string()
                .contains("t:1")
        );
        assert!(Tokens::parse("1 a\n", "t").is_err());
        assert!(Tokens::parse("1 secret-one\n1 secret-two\n", "t").is_err());
    }

    #[test]
    fn hashed_lines_authenticate_and_mix_with_plain_ones() {
        let hash = format_hash(&hash_token("xf1_secret-of-agent-seven"));
        assert!(
            hash.starts_with("sha256:") && hash.len() == 7 + 64,
            "{hash}"
        );
        // Upper-case hex is the same hash.
        let upper = format!("sha256:{}", hash[7..].to_uppercase());
        for line in [&hash, &upper] {
            let t = Tokens::parse(&format!("7 {line}\n3 plain-token-3\n"), "t").unwrap();
            assert_eq!(t.check_token("xf1_secret-of-agent-seven").unwrap(), 7);
            assert_eq!(t.check_token("plain-token-3").unwrap(), 3);
            assert_eq!(t.plain_lines(), &[2]);
            assert_eq!(t.ids(), vec![3, 7]);
            // The hash itself is not a token.
            assert!(t.check_token(line).is_err());
            assert!(t.check_token("xf1_secret-of-agent-sevem").is_err());
            assert!(t.check_token("").is_err());
        }
    }

    #[test]
    fn bad_hashes_and_duplicates_name_the_line() {
        let good = format_hash(&hash_token("token-one"));
        let cases = [
            (
                format!("1 {}\n", &good[..good.len() - 1]),
                "t:1",
                "64 hex digits",
            ),
            (format!("1 {good}0\n"), "t:1", "64 hex digits"),
            ("1 sha256:\n".to_owned(), "t:1", "found 0 characters"),
            (
                format!("1 sha256:{}\n", "g".repeat(64)),
                "t:1",
                "not a hex digit",
            ),
            // 64 bytes but not 64 digits; and no panic on the multi-byte character.
            (
                format!("1 sha256:{}é\n", "a".repeat(62)),
                "t:1",
                "not a hex digit",
            ),
            (
                format!("# c\n1 {good}\n2 {good}\n"),
                "t:3",
                "agent 1 on line 2",
            ),
            // The same token in clear and hashed is still one token used twice.
            (
                format!("1 {good}\n2 token-one\n"),
                "t:2",
                "token used twice",
            ),
            (
                format!("1 {good}\n1 token-two\n"),
                "t:2",
                "agent 1 listed twice",
            ),
            (
                "1 token-one extra\n".to_owned(),
                "t:1",
                "expected `AGENT_ID",
            ),
            ("-1 token-one\n".to_owned(), "t:1", "not a number"),
        ];
        for (src, at, reason) in cases {
            let e = Tokens::parse(&src, "t").unwrap_err().to_string();
            assert!(e.starts_with(at) && e.contains(reason), "{src:?}: {e}");
        }
    }

    #[test]
    fn the_shipped_example_is_hashed_and_parses() {
        let t = Tokens::parse(
            include_str!("../../../deploy/tokens.example"),
            "tokens.example",
        )
        .unwrap();
        assert_eq!(t.ids(), vec![1, 2, 3, 4]);
        assert!(t.plain_lines().is_empty());
    }

    #[test]
    fn a_reload_swaps_the_tokens_and_a_bad_file_keeps_the_old_ones() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tokens");
        let line = |id: u32, t: &str| format!("{id} {}\n", format_hash(&hash_token(t)));
        std::fs::write(&path, line(1, "token-one") + &line(2, "token-two")).unwrap();
        let store = TokenStore::open(Some(&path)).unwrap();
        assert_eq!(store.check_token("token-two").unwrap(), 2);
        std::fs::write(&path, line(1, "token-one") + &line(3, "token-three")).unwrap();
        let r = store.reload().unwrap();
        assert_eq!((r.agents, r.added, r.removed), (2, vec![3], vec![2]));
        assert!(store.check_token("token-two").is_err());
        assert_eq!(store.check_token("token-three").unwrap(), 3);
        std::fs::write(&path, "1 sha256:abc\n").unwrap();
        let e = store.reload().unwrap_err().to_string();
        assert!(
            e.contains("tokens:1:") && e.contains("previous tokens stay"),
            "{e}"
        );
        assert_eq!(store.check_token("token-three").unwrap(), 3);
        std::fs::remove_file(&path).unwrap();
        assert!(store.reload().is_err());
        assert_eq!(store.check_token("token-one").unwrap(), 1);
        assert!(matches!(
            TokenStore::fixed(Tokens::default()).reload(),
            Err(ReloadError::NoFile)
        ));
    }

    #[test]
    fn bucket_refuses_past_the_burst() {
        let r = RateLimiter::new(1.0, 3.0);
        for _ in 0..3 {
            r.take(1).unwrap();
        }
        assert!(r.take(1).is_err());
        r.take(2).unwrap();
    }
}
