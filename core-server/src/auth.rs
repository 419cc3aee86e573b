//! Bearer tokens (`--token-file`, one `AGENT_ID TOKEN` pair a line) and the per-agent rate
//! bound.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Mutex;
use std::time::Instant;

use axum::http::HeaderMap;

use crate::error::AppError;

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

/// Who may write.
#[derive(Clone, Debug, Default)]
pub struct Tokens {
    by_token: HashMap<String, u32>,
}

impl Tokens {
    /// Parses `AGENT_ID TOKEN` lines; blank lines and `#` comments are skipped. Duplicate ids or
    /// tokens are errors.
    pub fn parse(src: &str, file: &str) -> Result<Self, TokenFileError> {
        let mut by_token = HashMap::new();
        let mut ids = std::collections::HashSet::new();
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
            let (Some(id), Some(token), None) = (parts.next(), parts.next(), parts.next()) else {
                return Err(err("expected `AGENT_ID TOKEN`".into()));
            };
            let id: u32 = id
                .parse()
                .map_err(|_| err(format!("agent id `{id}` is not a number")))?;
            if token.len() < 8 {
                return Err(err("token shorter than 8 characters".into()));
            }
            if !ids.insert(id) {
                return Err(err(format!("agent {id} listed twice")));
            }
            if by_token.insert(token.to_owned(), id).is_some() {
                return Err(err("token used twice".into()));
            }
        }
        Ok(Self { by_token })
    }

    pub fn load(path: &Path) -> Result<Self, TokenFileError> {
        let file = path.display().to_string();
        let src = std::fs::read_to_string(path).map_err(|source| TokenFileError::Io {
            file: file.clone(),
            source,
        })?;
        Self::parse(&src, &file)
    }

    pub fn is_empty(&self) -> bool {
        self.by_token.is_empty()
    }

    /// The caller named by the `Authorization: Bearer` header.
    pub fn check(&self, headers: &HeaderMap) -> Result<u32, AppError> {
        let value = headers
            .get(axum::http::header::AUTHORIZATION)
            .ok_or_else(|| {
                AppError::Unauthorized("missing `Authorization: Bearer TOKEN` header".into())
            })?;
        let token = value
            .to_str()
            .ok()
            .and_then(|v| v.strip_prefix("Bearer "))
            .map(str::trim)
            .ok_or_else(|| AppError::Unauthorized("malformed Authorization header".into()))?;
        self.check_token(token)
    }

    /// The agent a bare token belongs to.
    pub fn check_token(&self, token: &str) -> Result<u32, AppError> {
        self.by_token
            .get(token)
            .copied()
            .ok_or_else(|| AppError::Unauthorized("unknown token".into()))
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
    fn bucket_refuses_past_the_burst() {
        let r = RateLimiter::new(1.0, 3.0);
        for _ in 0..3 {
            r.take(1).unwrap();
        }
        assert!(r.take(1).is_err());
        r.take(2).unwrap();
    }
}
