//! Where the stream goes: a `--cot-url` (TCP or UDP, host and port), parsed and checked.

use std::fmt;
use std::io;

/// Why a CoT URL was refused, or an event could not be written.
#[derive(Debug, thiserror::Error)]
pub enum CotError {
    #[error("`{0}` is not a CoT URL: expected tcp://HOST:PORT or udp://HOST:PORT")]
    Scheme(String),
    #[error("`{0}` has no host: expected tcp://HOST:PORT or udp://HOST:PORT")]
    Host(String),
    #[error("`{url}` has a bad port: {reason}")]
    Port { url: String, reason: String },
    #[error("`{0}` has more than HOST:PORT (no user, path, query or fragment)")]
    Extra(String),
    /// Writing to memory does not fail, but the XML writer's API is fallible.
    #[error("writing CoT XML: {0}")]
    Xml(#[from] io::Error),
}

/// How events travel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Transport {
    /// A stream of events to a TAK server (plain TCP, 8087 by convention).
    Tcp,
    /// One datagram per event.
    Udp,
}

/// Where the stream goes: `tcp://HOST:PORT` or `udp://HOST:PORT`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CotTarget {
    pub transport: Transport,
    /// A name or an address (IPv6 without its brackets); resolved at each connect.
    pub host: String,
    pub port: u16,
}

impl CotTarget {
    /// Parses `tcp://HOST:PORT` or `udp://HOST:PORT` (IPv6 as `[::1]`).
    pub fn parse(url: &str) -> Result<Self, CotError> {
        let url = url.trim();
        let (scheme, rest) = url
            .split_once("://")
            .ok_or_else(|| CotError::Scheme(url.to_owned()))?;
        let transport = match scheme.to_ascii_lowercase().as_str() {
            "tcp" => Transport::Tcp,
            "udp" => Transport::Udp,
            _ => return Err(CotError::Scheme(url.to_owned())),
        };
        // A trailing slash is what people paste; anything else after the port is a mistake.
        let rest = rest.strip_suffix('/').unwrap_or(rest);
        if rest.contains(['/', '?', '#', '@']) || rest.chars().any(char::is_whitespace) {
            return Err(CotError::Extra(url.to_owned()));
        }
        let (host, port) = rest.rsplit_once(':').ok_or_else(|| CotError::Port {
            url: url.to_owned(),
            reason: "missing (`:PORT`)".into(),
        })?;
        let host = match host.strip_prefix('[') {
            Some(h) => h
                .strip_suffix(']')
                .ok_or_else(|| CotError::Host(url.to_owned()))?,
            // An unbracketed colon leaves the port ambiguous (IPv6 needs brackets).
            None if host.contains(':') => return Err(CotError::Host(url.to_owned())),
            None => host,
        };
        if host.is_empty() || host.contains(['[', ']']) {
            return Err(CotError::Host(url.to_owned()));
        }
        let port: u16 = port.parse().map_err(|e| CotError::Port {
            url: url.to_owned(),
            reason: format!("`{port}`: {e}"),
        })?;
        if port == 0 {
            return Err(CotError::Port {
                url: url.to_owned(),
                reason: "0 is not a destination port".into(),
            });
        }
        Ok(Self {
            transport,
            host: host.to_owned(),
            port,
        })
    }
}

impl fmt::Display for CotTarget {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let scheme = match self.transport {
            Transport::Tcp => "tcp",
            Transport::Udp => "udp",
        };
        if self.host.contains(':') {
            write!(f, "{scheme}://[{}]:{}", self.host, self.port)
        } else {
            write!(f, "{scheme}://{}:{}", self.host, self.port)
        }
    }
}

impl std::str::FromStr for CotTarget {
    type Err = CotError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::parse(s)
    }
}
