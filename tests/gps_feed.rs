//! A GPS receiver for tests: NMEA sentences served over TCP to a real `gpsd`.
//!
//! `gpsd -N -n -S PORT tcp://127.0.0.1:FEED` connects to a TCP server and reads NMEA from it
//! as from a receiver; [`NmeaFeed`] is that server, [`Gpsd`] the daemon (loopback only: no
//! `-G`). Sentences carry today's UTC date and time, because gpsd reads an old date through
//! its GPS week-rollover handling and moves it. Used by `tests/gps.rs` and the latency bench
//! (`benches/gps_latency.rs`).

use std::io::Write;
use std::net::{TcpListener, TcpStream};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime};

use crate::{KillOnDrop, external_program};

/// NMEA 0183 sentences.
pub mod nmea {
    use std::time::{SystemTime, UNIX_EPOCH};

    /// XOR of the bytes between `$` and `*`.
    pub fn checksum(body: &str) -> u8 {
        body.bytes().fold(0, |c, b| c ^ b)
    }

    /// `$BODY*HH\r\n`.
    pub fn sentence(body: &str) -> String {
        format!("${body}*{:02X}\r\n", checksum(body))
    }

    /// Days since 1970-01-01 to (year, month, day), proleptic Gregorian (Hinnant's
    /// `civil_from_days`).
    fn civil(days: i64) -> (i64, u32, u32) {
        let z = days + 719_468;
        let era = z.div_euclid(146_097);
        let doe = z.rem_euclid(146_097);
        let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
        let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
        let mp = (5 * doy + 2) / 153;
        let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
        let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
        (yoe + era * 400 + i64::from(m <= 2), m, d)
    }

    /// `hhmmss.ss` and `ddmmyy` of a UTC time.
    pub fn utc_fields(t: SystemTime) -> (String, String) {
        let d = t.duration_since(UNIX_EPOCH).unwrap_or_default();
        let secs = d.as_secs() as i64;
        let (y, mo, da) = civil(secs.div_euclid(86_400));
        let s = secs.rem_euclid(86_400);
        let hms = format!(
            "{:02}{:02}{:02}.{:02}",
            s / 3600,
            s / 60 % 60,
            s % 60,
            d.subsec_millis() / 10
        );
        (hms, format!("{da:02}{mo:02}{:02}", y % 100))
    }

    /// `ddmm.mmmmm,N` or `dddmm.mmmmm,E`.
    fn angle(v: f64, lat: bool) -> String {
        let hemi = match (lat, v >= 0.0) {
            (true, true) => 'N',
            (true, false) => 'S',
            (false, true) => 'E',
            (false, false) => 'W',
        };
        let a = v.abs();
        let deg = a.trunc();
        let min = (a - deg) * 60.0;
        if lat {
            format!("{:02}{:08.5},{hemi}", deg as u32, min)
        } else {
            format!("{:03}{:08.5},{hemi}", deg as u32, min)
        }
    }

    /// A fix at `(lat, lon)` at `t`: RMC (status A) and GGA (quality 1, 8 satellites, HDOP
    /// 0.9), the cycle a receiver sends each second.
    pub fn fix(lat: f64, lon: f64, t: SystemTime) -> String {
        let (hms, date) = utc_fields(t);
        let (la, lo) = (angle(lat, true), angle(lon, false));
        sentence(&format!("GPRMC,{hms},A,{la},{lo},0.5,90.0,{date},,,A"))
            + &sentence(&format!("GPGGA,{hms},{la},{lo},1,08,0.9,10.0,M,40.0,M,,"))
    }

    /// What a receiver sends without a fix: RMC status V and GGA quality 0, no position.
    pub fn no_fix(t: SystemTime) -> String {
        let (hms, date) = utc_fields(t);
        sentence(&format!("GPRMC,{hms},V,,,,,,,{date},,,N"))
            + &sentence(&format!("GPGGA,{hms},,,,,0,00,99.99,,,,,,"))
    }

    #[cfg(test)]
    mod tests {
        use super::*;
        use std::time::Duration;

        #[test]
        fn checksums_match_published_sentences() {
            // The NMEA 0183 examples everyone quotes (gpsd's test logs among them).
            assert_eq!(
                sentence("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"),
                "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\n"
            );
            assert_eq!(
                sentence("GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W"),
                "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A\r\n"
            );
        }

        #[test]
        fn fields_are_the_utc_time_and_date_and_every_sentence_checks() {
            // 2026-12-24 04:40:18.47 UTC.
            let t = UNIX_EPOCH + Duration::from_millis(1_798_087_218_470);
            assert_eq!(
                utc_fields(t),
                ("044018.47".to_string(), "241226".to_string())
            );
            assert_eq!(utc_fields(UNIX_EPOCH).1, "010170");
            let text = fix(38.2682, -140.8694, t) + &no_fix(t);
            assert!(text.contains(",3816.09200,N,14052.16400,W,"), "{text}");
            for line in text.lines() {
                let (body, sum) = line
                    .strip_prefix('$')
                    .and_then(|l| l.split_once('*'))
                    .unwrap();
                assert_eq!(format!("{:02X}", checksum(body)), sum, "{line}");
            }
        }
    }
}

/// The TCP server gpsd reads NMEA from.
pub struct NmeaFeed {
    listener: TcpListener,
    conn: Option<TcpStream>,
}

impl NmeaFeed {
    /// Listens on a free loopback port.
    pub fn bind() -> std::io::Result<Self> {
        let listener = TcpListener::bind("127.0.0.1:0")?;
        Ok(Self {
            listener,
            conn: None,
        })
    }

    pub fn port(&self) -> u16 {
        self.listener.local_addr().map(|a| a.port()).unwrap_or(0)
    }

    /// Waits for gpsd to connect.
    pub fn accept(&mut self, limit: Duration) -> Result<(), String> {
        self.listener
            .set_nonblocking(true)
            .map_err(|e| e.to_string())?;
        let deadline = Instant::now() + limit;
        loop {
            match self.listener.accept() {
                Ok((s, _)) => {
                    s.set_nonblocking(false).map_err(|e| e.to_string())?;
                    s.set_nodelay(true).map_err(|e| e.to_string())?;
                    self.conn = Some(s);
                    return Ok(());
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    if Instant::now() > deadline {
                        return Err(format!("gpsd did not connect within {limit:?}"));
                    }
                    std::thread::sleep(Duration::from_millis(20));
                }
                Err(e) => return Err(e.to_string()),
            }
        }
    }

    /// Sends sentences to gpsd.
    pub fn send(&mut self, text: &str) -> std::io::Result<()> {
        match self.conn.as_mut() {
            Some(c) => c.write_all(text.as_bytes()),
            None => Err(std::io::Error::other("gpsd is not connected")),
        }
    }

    /// A fix at `(lat, lon)` now.
    pub fn fix(&mut self, lat: f64, lon: f64) -> std::io::Result<()> {
        self.send(&nmea::fix(lat, lon, SystemTime::now()))
    }

    /// A cycle without a fix now.
    pub fn no_fix(&mut self) -> std::io::Result<()> {
        self.send(&nmea::no_fix(SystemTime::now()))
    }
}

/// The gpsd binary: `XFACE_GPSD` or `GPSD`, else `gpsd` on PATH, else `/usr/sbin/gpsd`
/// (Debian installs it there, off a non-root PATH).
pub fn find_gpsd() -> Result<PathBuf, String> {
    for var in ["XFACE_GPSD", "GPSD"] {
        if std::env::var_os(var).is_some() {
            return external_program(Some(var), "gpsd");
        }
    }
    external_program(None, "gpsd").or_else(|e| {
        external_program(None, "/usr/sbin/gpsd").map_err(|_| format!("{e} (nor /usr/sbin/gpsd)"))
    })
}

/// A running gpsd reading one NMEA feed, killed on drop.
pub struct Gpsd {
    _child: KillOnDrop,
    /// Where clients connect (JSON).
    pub port: u16,
}

impl Gpsd {
    /// `gpsd -N -n -S port tcp://127.0.0.1:feed`: foreground, polling the feed at once, its
    /// clients on loopback only.
    pub fn start(exe: &std::path::Path, port: u16, feed: u16) -> std::io::Result<Self> {
        let child = Command::new(exe)
            .args(["-N", "-n", "-S", &port.to_string()])
            .arg(format!("tcp://127.0.0.1:{feed}"))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            // "unable to connect to the DBUS system bus" is all it says here: harmless.
            .stderr(Stdio::null())
            .spawn()?;
        Ok(Self {
            _child: KillOnDrop(child),
            port,
        })
    }
}
