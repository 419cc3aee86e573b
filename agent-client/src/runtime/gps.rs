//! Positions from gpsd (`xface-agent --gpsd HOST:PORT`): the client, its TPV parser, and the
//! guidance the agent prints.
//!
//! gpsd speaks newline-delimited JSON over TCP (gpsd_json(5)): after `?WATCH={"enable":true,
//! "json":true}` it sends `VERSION`, `DEVICES` and `WATCH`, then a `TPV` per fix cycle (and
//! `SKY` and others, ignored here). A TPV with `mode` 2 (2D) or 3 (3D) carries `lat`, `lon`
//! and usually `eph` (estimated horizontal error, metres); without a fix the fields are
//! absent. [`read_gpsd`] keeps the newest state in a `watch` channel, so the agent loop sees
//! only the latest fix and never a backlog, and it reconnects with backoff when gpsd goes
//! away. The agent decides freshness itself ([`GpsReading::now`]): a fix older than its
//! `--gps-stale-s` counts as none.
//!
//! A small typed reader over tokio rather than the `gpsd_proto` crate: that crate's API is
//! blocking (`BufRead`) and reads lines without a bound, while the agent is async and must
//! not let any input grow its memory or panic it. Every line here is bounded
//! ([`MAX_LINE`]); an over-long line, bad JSON, a wrong type or a non-finite or impossible
//! coordinate is skipped and counted, never trusted.

use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use thiserror::Error;
use tokio::io::{AsyncBufRead, AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;
use tokio::sync::watch;
use xface_protocol::geo::{GeoFrame, LatLonDeg};
use xface_protocol::picture::grid::Cell;
use xface_protocol::seed::{self, Stream};

use super::link::Backoff;

/// Longest line taken from gpsd. Its longest objects (SKY with every satellite, DEVICES) stay
/// well under 16 KiB; anything longer is not gpsd talking.
pub const MAX_LINE: usize = 64 * 1024;

/// What the client asks gpsd for: JSON reports of every device.
const WATCH: &[u8] = b"?WATCH={\"enable\":true,\"json\":true}\n";

/// How long a connection attempt to gpsd may take.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(3);

/// Why one line from gpsd was not used.
#[derive(Debug, Error, PartialEq)]
pub enum LineError {
    #[error("line over {MAX_LINE} bytes")]
    TooLong,
    #[error("not JSON: {0}")]
    NotJson(String),
    #[error("not a gpsd object (no class)")]
    NoClass,
    #[error("TPV of the wrong shape: {0}")]
    BadTpv(String),
}

/// The fields of a TPV the agent uses (all optional on the wire: absent without a fix).
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
pub struct Tpv {
    #[serde(default)]
    pub device: Option<String>,
    /// 0 unknown, 1 no fix, 2 2D, 3 3D. A TPV without one is mode 0.
    #[serde(default)]
    pub mode: u8,
    #[serde(default)]
    pub time: Option<String>,
    #[serde(default)]
    pub lat: Option<f64>,
    #[serde(default)]
    pub lon: Option<f64>,
    /// Estimated horizontal position error, metres (95 %).
    #[serde(default)]
    pub eph: Option<f64>,
}

/// A gpsd object.
#[derive(Clone, Debug, PartialEq)]
pub enum Message {
    Tpv(Tpv),
    /// VERSION, DEVICES, WATCH, SKY, ...: nothing the agent needs.
    Other,
}

/// Reads one line of gpsd's stream.
pub fn parse_line(line: &[u8]) -> Result<Message, LineError> {
    if line.len() > MAX_LINE {
        return Err(LineError::TooLong);
    }
    let v: serde_json::Value =
        serde_json::from_slice(line).map_err(|e| LineError::NotJson(e.to_string()))?;
    match v.get("class").and_then(serde_json::Value::as_str) {
        Some("TPV") => Tpv::deserialize(&v)
            .map(Message::Tpv)
            .map_err(|e| LineError::BadTpv(e.to_string())),
        Some(_) => Ok(Message::Other),
        None => Err(LineError::NoClass),
    }
}

impl Tpv {
    /// The position, if this TPV is a fix (mode 2 or 3) with a possible coordinate; else why
    /// not.
    pub fn position(&self) -> Result<LatLonDeg, String> {
        if self.mode < 2 {
            let what = if self.mode == 1 { "no fix" } else { "unknown" };
            return Err(format!("gpsd reports mode {} ({what})", self.mode));
        }
        match (self.lat, self.lon) {
            (Some(lat), Some(lon))
                if lat.is_finite()
                    && lon.is_finite()
                    && (-90.0..=90.0).contains(&lat)
                    && (-180.0..=180.0).contains(&lon) =>
            {
                Ok(LatLonDeg { lat, lon })
            }
            (Some(lat), Some(lon)) => Err(format!("gpsd gave an impossible position {lat}, {lon}")),
            _ => Err(format!(
                "gpsd reports mode {} without a position",
                self.mode
            )),
        }
    }

    /// `eph` when it is a usable error estimate.
    pub fn accuracy_m(&self) -> Option<f64> {
        self.eph.filter(|e| {
            e.is_finite() && (0.0..=xface_protocol::wire::PositionFix::MAX_ACCURACY_M).contains(e)
        })
    }
}

/// One line read with a bound.
#[derive(Debug, PartialEq)]
pub enum Line {
    /// A complete line, in the caller's buffer without its newline.
    Read,
    /// A line longer than the bound: its bytes were dropped through its newline.
    TooLong,
    Eof,
}

/// Reads up to and through the next newline into `buf` (cleared first), keeping at most
/// `max` bytes: a longer line is consumed and dropped, so no input grows memory.
pub async fn read_line_bounded<R: AsyncBufRead + Unpin>(
    r: &mut R,
    buf: &mut Vec<u8>,
    max: usize,
) -> std::io::Result<Line> {
    buf.clear();
    let mut over = false;
    loop {
        let chunk = r.fill_buf().await?;
        if chunk.is_empty() {
            // A last line without its newline is incomplete: gpsd always ends its lines.
            return Ok(Line::Eof);
        }
        let (take, done) = match chunk.iter().position(|&b| b == b'\n') {
            Some(i) => (i + 1, true),
            None => (chunk.len(), false),
        };
        let body = if done { &chunk[..take - 1] } else { chunk };
        if !over && buf.len() + body.len() <= max {
            buf.extend_from_slice(body);
        } else {
            over = true;
            buf.clear();
        }
        r.consume(take);
        if done {
            if buf.last() == Some(&b'\r') {
                buf.pop();
            }
            return Ok(if over { Line::TooLong } else { Line::Read });
        }
    }
}

/// A fix as the agent received it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fix {
    pub at: LatLonDeg,
    pub accuracy_m: Option<f64>,
    /// gpsd's mode: 2 or 3.
    pub mode: u8,
    pub received: Instant,
}

/// The connection to gpsd.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum Feed {
    #[default]
    Connecting,
    /// Connected; the last TPV was a fix ([`GpsReading::last_fix`]).
    Fixed,
    /// Connected; the last TPV was not a fix, for this reason.
    NoFix(String),
    /// The connection failed or ended; reconnecting.
    Down(String),
}

/// What the agent loop reads from the client: the newest state only.
#[derive(Clone, Debug, Default)]
pub struct GpsReading {
    pub feed: Feed,
    pub last_fix: Option<Fix>,
    pub counters: GpsCounters,
}

/// What the client saw, for the summary.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct GpsCounters {
    /// TPVs with a usable fix.
    pub fixes: u64,
    /// TPVs without one (mode 0 or 1, or no usable position).
    pub no_fix: u64,
    /// Lines skipped: over-long, not JSON, or a TPV of the wrong shape.
    pub bad_lines: u64,
    /// Connections made to gpsd.
    pub connects: u64,
}

/// The GPS as the agent should take it at `now`.
#[derive(Clone, Debug, PartialEq)]
pub enum Now {
    Fixed(Fix),
    /// No fix now, and why (said to the operator).
    Lost(String),
}

impl GpsReading {
    /// A fix counts only while it is at most `stale` old: a silent gpsd is no fix.
    pub fn now(&self, now: Instant, stale: Duration) -> Now {
        match (&self.feed, self.last_fix) {
            (Feed::Fixed, Some(f)) => {
                let age = now.saturating_duration_since(f.received);
                if age <= stale {
                    Now::Fixed(f)
                } else {
                    Now::Lost(format!("no fix from gpsd for {:.1} s", age.as_secs_f64()))
                }
            }
            (Feed::Fixed, None) | (Feed::Connecting, _) => Now::Lost("connecting to gpsd".into()),
            (Feed::NoFix(why), _) => Now::Lost(why.clone()),
            (Feed::Down(why), _) => Now::Lost(format!("gpsd unreachable: {why}")),
        }
    }
}

/// Runs the gpsd client until the receiver is gone: connects to `addr`, watches, and
/// publishes every TPV's outcome; reconnects with backoff (0.2 s doubling to 5 s).
pub async fn read_gpsd(addr: String, tx: watch::Sender<GpsReading>, seed: u64) {
    let mut rng = seed::rng(seed, Stream::Link);
    let mut backoff = Backoff::new(Duration::from_millis(200), Duration::from_secs(5));
    while !tx.is_closed() {
        let why = match session(&addr, &tx, &mut backoff).await {
            Ok(()) => "gpsd closed the connection".to_string(),
            Err(e) => e.to_string(),
        };
        tracing::debug!(addr, why, "gpsd connection ended");
        tx.send_modify(|r| r.feed = Feed::Down(why));
        tokio::time::sleep(backoff.next_delay(&mut rng)).await;
    }
}

async fn session(
    addr: &str,
    tx: &watch::Sender<GpsReading>,
    backoff: &mut Backoff,
) -> std::io::Result<()> {
    let stream = tokio::time::timeout(CONNECT_TIMEOUT, TcpStream::connect(addr))
        .await
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::TimedOut, "connect timed out"))??;
    stream.set_nodelay(true)?;
    let (read, mut write) = stream.into_split();
    write.write_all(WATCH).await?;
    tx.send_modify(|r| {
        r.counters.connects += 1;
        if r.feed != Feed::Fixed {
            r.feed = Feed::NoFix("connected to gpsd, no position yet".into());
        }
    });
    let mut reader = BufReader::new(read);
    let mut buf = Vec::with_capacity(1024);
    loop {
        if tx.is_closed() {
            return Ok(());
        }
        match read_line_bounded(&mut reader, &mut buf, MAX_LINE).await? {
            Line::Eof => return Ok(()),
            Line::TooLong => tx.send_modify(|r| r.counters.bad_lines += 1),
            Line::Read => match parse_line(&buf) {
                Ok(Message::Tpv(tpv)) => {
                    backoff.reset();
                    publish(tx, &tpv, Instant::now());
                }
                Ok(Message::Other) => backoff.reset(),
                Err(e) => {
                    tracing::debug!(error = %e, "gpsd line skipped");
                    tx.send_modify(|r| r.counters.bad_lines += 1);
                }
            },
        }
    }
}

/// Folds one TPV into the published state.
fn publish(tx: &watch::Sender<GpsReading>, tpv: &Tpv, now: Instant) {
    tx.send_modify(|r| match tpv.position() {
        Ok(at) => {
            r.counters.fixes += 1;
            r.feed = Feed::Fixed;
            r.last_fix = Some(Fix {
                at,
                accuracy_m: tpv.accuracy_m(),
                mode: tpv.mode,
                received: now,
            });
        }
        Err(why) => {
            r.counters.no_fix += 1;
            r.feed = Feed::NoFix(why);
        }
    });
}

/// Where the core wants the device to go, from where it is: what the operator (or an
/// autopilot) is told, and what the summary holds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Guidance {
    /// The core's next target for this agent.
    pub target: Cell,
    /// The target cell's centre.
    pub target_lat: f64,
    pub target_lon: f64,
    /// True bearing from the fix to the target's centre, degrees clockwise from north.
    pub bearing_deg: f64,
    pub distance_m: f64,
    /// The cell the fix is in (the last fixed one when `fix_valid` is false).
    pub from: Cell,
    pub from_lat: f64,
    pub from_lon: f64,
    /// The device has a fix now; false: the bearing is from the last fix.
    pub fix_valid: bool,
}

impl Guidance {
    pub fn new(
        frame: &GeoFrame,
        from: LatLonDeg,
        from_cell: Cell,
        target: Cell,
        valid: bool,
    ) -> Self {
        let to = frame.cell_centre(target);
        let (bearing_deg, distance_m) = frame.bearing_distance(from, to);
        Self {
            target,
            target_lat: to.lat,
            target_lon: to.lon,
            bearing_deg,
            distance_m,
            from: from_cell,
            from_lat: from.lat,
            from_lon: from.lon,
            fix_valid: valid,
        }
    }
}

impl std::fmt::Display for Guidance {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "guidance: go to cell {} ({:.6}, {:.6}): bearing {:.0} deg true, {:.0} m from {} cell {}",
            self.target,
            self.target_lat,
            self.target_lon,
            self.bearing_deg,
            self.distance_m,
            if self.fix_valid {
                "the fix in"
            } else {
                "the LAST fix (no fix now) in"
            },
            self.from
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tpv(line: &str) -> Tpv {
        match parse_line(line.as_bytes()) {
            Ok(Message::Tpv(t)) => t,
            other => panic!("{line}: {other:?}"),
        }
    }

    #[test]
    fn tpv_modes_give_a_position_only_with_a_fix() {
        // Lines as gpsd 3.22 sends them.
        let unknown = tpv(r#"{"class":"TPV","device":"tcp://127.0.0.1:1","mode":0}"#);
        assert!(unknown.position().unwrap_err().contains("mode 0"));
        let none = tpv(
            r#"{"class":"TPV","device":"tcp://127.0.0.1:1","mode":1,"time":"2026-12-24T04:40:43.950Z"}"#,
        );
        assert!(none.position().unwrap_err().contains("no fix"));
        let two = tpv(
            r#"{"class":"TPV","mode":2,"lat":38.2682,"lon":140.8694,"eph":5.5,"epx":3.1,"epy":4.2}"#,
        );
        assert_eq!(
            two.position(),
            Ok(LatLonDeg {
                lat: 38.2682,
                lon: 140.8694
            })
        );
        assert_eq!(two.accuracy_m(), Some(5.5));
        let three = tpv(
            r#"{"class":"TPV","device":"tcp://127.0.0.1:29472","mode":3,"time":"2026-12-24T04:40:18.470Z","ept":0.005,"lat":38.2644,"lon":140.8694,"altHAE":50.0,"eph":17.1,"track":90.0,"speed":0.257}"#,
        );
        assert!(three.position().is_ok());
        assert_eq!(three.time.as_deref(), Some("2026-12-24T04:40:18.470Z"));
    }

    #[test]
    fn missing_or_impossible_fields_are_no_fix() {
        // A fix mode without coordinates, or with one missing.
        assert!(tpv(r#"{"class":"TPV","mode":3}"#).position().is_err());
        assert!(
            tpv(r#"{"class":"TPV","mode":2,"lat":1.0}"#)
                .position()
                .is_err()
        );
        assert!(
            tpv(r#"{"class":"TPV","mode":2,"lat":91.0,"lon":0.0}"#)
                .position()
                .is_err()
        );
        assert!(
            tpv(r#"{"class":"TPV","mode":2,"lat":1.0,"lon":-181.0}"#)
                .position()
                .is_err()
        );
        // NaN cannot be written in JSON; an overflowing literal is refused by the parser.
        assert!(parse_line(br#"{"class":"TPV","mode":2,"lat":NaN,"lon":0}"#).is_err());
        assert!(parse_line(br#"{"class":"TPV","mode":2,"lat":1e999,"lon":0}"#).is_err());
        // No mode at all: unknown.
        assert_eq!(tpv(r#"{"class":"TPV","lat":1.0,"lon":2.0}"#).mode, 0);
        // A negative or NaN-like error estimate is dropped, not trusted.
        let t = tpv(r#"{"class":"TPV","mode":2,"lat":1.0,"lon":2.0,"eph":-3}"#);
        assert_eq!((t.position().is_ok(), t.accuracy_m()), (true, None));
        let t = tpv(r#"{"class":"TPV","mode":2,"lat":1.0,"lon":2.0}"#);
        assert_eq!(t.accuracy_m(), None);
    }

    #[test]
    fn garbage_and_other_classes_are_skipped_without_panicking() {
        for line in [
            &b""[..],
            b"not json",
            b"{",
            b"[1,2,3]",
            b"{\"mode\":3}",
            b"\xff\xfe\x00",
            b"{\"class\":7}",
        ] {
            assert!(parse_line(line).is_err(), "{line:?}");
        }
        assert!(matches!(
            parse_line(br#"{"class":"TPV","mode":"3"}"#),
            Err(LineError::BadTpv(_))
        ));
        assert!(matches!(
            parse_line(br#"{"class":"TPV","mode":300}"#),
            Err(LineError::BadTpv(_))
        ));
        assert!(matches!(
            parse_line(br#"{"class":"TPV","lat":"north","mode":2}"#),
            Err(LineError::BadTpv(_))
        ));
        for other in [
            r#"{"class":"VERSION","release":"3.22","rev":"3.22","proto_major":3,"proto_minor":14}"#,
            r#"{"class":"DEVICES","devices":[]}"#,
            r#"{"class":"WATCH","enable":true,"json":true}"#,
            r#"{"class":"SKY","satellites":[{"PRN":1,"used":true}]}"#,
        ] {
            assert_eq!(parse_line(other.as_bytes()), Ok(Message::Other));
        }
        let deep = "[".repeat(10_000);
        assert!(parse_line(deep.as_bytes()).is_err());
        assert_eq!(
            parse_line(&vec![b' '; MAX_LINE + 1]),
            Err(LineError::TooLong)
        );
    }

    #[tokio::test]
    async fn an_over_long_line_is_dropped_and_the_next_one_read() {
        let mut input = Vec::new();
        input.extend_from_slice(b"{\"class\":\"WATCH\"}\r\n");
        input.extend(std::iter::repeat_n(b'x', 3 * MAX_LINE));
        input.extend_from_slice(b"\n{\"class\":\"TPV\",\"mode\":1}\npartial");
        let mut r = BufReader::with_capacity(1000, &input[..]);
        let mut buf = Vec::new();
        assert_eq!(
            read_line_bounded(&mut r, &mut buf, MAX_LINE).await.unwrap(),
            Line::Read
        );
        assert_eq!(buf, b"{\"class\":\"WATCH\"}");
        assert_eq!(
            read_line_bounded(&mut r, &mut buf, MAX_LINE).await.unwrap(),
            Line::TooLong
        );
        assert!(buf.capacity() <= 2 * MAX_LINE, "the long line was kept");
        assert_eq!(
            read_line_bounded(&mut r, &mut buf, MAX_LINE).await.unwrap(),
            Line::Read
        );
        assert_eq!(parse_line(&buf).map(|_| ()), Ok(()));
        assert_eq!(
            read_line_bounded(&mut r, &mut buf, MAX_LINE).await.unwrap(),
            Line::Eof
        );
    }

    #[test]
    fn a_fix_goes_stale_and_every_other_state_is_no_fix() {
        let t0 = Instant::now();
        let fix = Fix {
            at: LatLonDeg { lat: 1.0, lon: 2.0 },
            accuracy_m: None,
            mode: 3,
            received: t0,
        };
        let mut r = GpsReading {
            feed: Feed::Fixed,
            last_fix: Some(fix),
            ..GpsReading::default()
        };
        let stale = Duration::from_secs(3);
        assert_eq!(r.now(t0 + Duration::from_secs(1), stale), Now::Fixed(fix));
        assert!(matches!(
            r.now(t0 + Duration::from_secs(4), stale),
            Now::Lost(_)
        ));
        r.feed = Feed::NoFix("gpsd reports mode 1 (no fix)".into());
        assert!(matches!(r.now(t0, stale), Now::Lost(w) if w.contains("mode 1")));
        r.feed = Feed::Down("refused".into());
        assert!(matches!(r.now(t0, stale), Now::Lost(w) if w.contains("unreachable")));
        assert!(matches!(GpsReading::default().now(t0, stale), Now::Lost(_)));
    }

    #[test]
    fn guidance_points_from_the_fix_to_the_target() {
        let frame = GeoFrame::new(
            &xface_protocol::scenario::Geo {
                origin: [38.2682, 140.8694],
                rotation_deg: 0.0,
            },
            20.0,
            xface_protocol::picture::grid::Dims::new(10, 10),
        );
        let here = frame.cell_centre(Cell::new(1, 1));
        let g = Guidance::new(&frame, here, Cell::new(1, 1), Cell::new(4, 1), true);
        assert!((g.bearing_deg - 90.0).abs() < 0.1, "{g:?}");
        assert!((g.distance_m - 60.0).abs() < 0.01, "{g:?}");
        let line = g.to_string();
        assert!(
            line.contains("[4, 1]") && line.contains("bearing 90 deg"),
            "{line}"
        );
    }
}
