//! The Cursor-on-Target stream through a real TAK server: `taky` (PyPI, `taky==0.10`) on
//! loopback with plain TCP, a real `xface-core --cot-url` and two real agents, and a second
//! TCP client of the server that must see every agent and a sector drawn where the scenario's
//! `[geo]` puts the grid.
//!
//! Without `taky` (on PATH, or `XFACE_TAKY=/path/to/taky`) the test says why and passes,
//! unless `XFACE_EXTERNAL=require`, which makes a missing server a failure (CI that installs
//! it sets that, so a broken install cannot pass silently).

use std::collections::BTreeMap;
use std::io::Read;
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use quick_xml::events::{BytesStart, Event};
use xface_core::outputs::geo::GeoFrame;
use xface_protocol::picture::grid::Dims;
use xface_protocol::scenario::Geo;
use xface_tests::small_geo::{CELL_M, ORIGIN, ROTATION_DEG, SIDE, scenario_toml as small_scenario};
use xface_tests::{
    Core, KillOnDrop, external_program, free_port, missing_external, start_agent, trained_model,
};

fn scenario_toml() -> String {
    small_scenario("tak", "responder = 1\ndrone = 1")
}

/// taky's INI config: loopback only, plain TCP, state in `dir`.
fn taky_config(dir: &Path, port: u16) -> PathBuf {
    let root = dir.join("taky");
    std::fs::create_dir_all(root.join("dp-user")).expect("taky dirs");
    let cfg = format!(
        "[taky]\nhostname = localhost\nnode_id = XFACE-TEST\nbind_ip = 127.0.0.1\n\
         root_dir = {root}\n\n[cot_server]\nport = {port}\n\n[dp_server]\n\
         upload_path = {root}/dp-user\n\n[ssl]\nenabled = false\n",
        root = root.display()
    );
    let path = dir.join("taky.conf");
    std::fs::write(&path, cfg).expect("write taky.conf");
    path
}

/// Connects to `port`, retrying while the server starts.
fn connect(port: u16, limit: Duration) -> Option<TcpStream> {
    let deadline = Instant::now() + limit;
    while Instant::now() < deadline {
        if let Ok(s) = TcpStream::connect(("127.0.0.1", port)) {
            return Some(s);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    None
}

/// One element read back by quick-xml.
#[derive(Debug, Default)]
struct Node {
    name: String,
    attrs: BTreeMap<String, String>,
    children: Vec<Node>,
}

impl Node {
    fn attr(&self, k: &str) -> Option<&str> {
        self.attrs.get(k).map(String::as_str)
    }

    fn child(&self, name: &str) -> Option<&Node> {
        self.children.iter().find(|c| c.name == name)
    }
}

fn node(e: &BytesStart<'_>) -> Node {
    Node {
        name: String::from_utf8_lossy(e.name().as_ref()).into_owned(),
        attrs: e
            .attributes()
            .filter_map(Result::ok)
            .filter_map(|a| {
                let v = a
                    .normalized_value(quick_xml::XmlVersion::Implicit1_0)
                    .ok()?;
                Some((
                    String::from_utf8_lossy(a.key.as_ref()).into_owned(),
                    v.into_owned(),
                ))
            })
            .collect(),
        children: Vec::new(),
    }
}

/// Parses one `<event>` document; `None` if it is not well-formed.
fn parse(xml: &str) -> Option<Node> {
    let mut r = quick_xml::Reader::from_str(xml);
    let mut stack = vec![Node::default()];
    loop {
        match r.read_event().ok()? {
            Event::Start(e) => stack.push(node(&e)),
            Event::Empty(e) => stack.last_mut()?.children.push(node(&e)),
            Event::End(_) => {
                let n = stack.pop()?;
                stack.last_mut()?.children.push(n);
            }
            Event::Eof => break,
            _ => {}
        }
    }
    let mut root = stack.pop()?;
    (stack.is_empty() && root.children.len() == 1).then(|| root.children.remove(0))
}

/// The lat/lon box of the grid (its four outer corners) with a margin of one cell.
fn area() -> (f64, f64, f64, f64) {
    let frame = GeoFrame::new(
        &Geo {
            origin: ORIGIN,
            rotation_deg: ROTATION_DEG,
        },
        CELL_M,
        Dims::new(SIDE, SIDE),
    );
    let far = f64::from(SIDE) - 0.5;
    let corners = [
        (-1.5, -1.5),
        (far + 1.0, -1.5),
        (-1.5, far + 1.0),
        (far + 1.0, far + 1.0),
    ]
    .map(|(x, y)| frame.point(x, y));
    let lats = corners.map(|p| p.lat);
    let lons = corners.map(|p| p.lon);
    let min = |v: [f64; 4]| v.into_iter().fold(f64::INFINITY, f64::min);
    let max = |v: [f64; 4]| v.into_iter().fold(f64::NEG_INFINITY, f64::max);
    (min(lats), max(lats), min(lons), max(lons))
}

fn inside(lat: f64, lon: f64) -> bool {
    let (lat0, lat1, lon0, lon1) = area();
    (lat0..=lat1).contains(&lat) && (lon0..=lon1).contains(&lon)
}

/// What the TAK client has seen so far.
#[derive(Default)]
struct Seen {
    responder: bool,
    drone: bool,
    sector: bool,
    events: usize,
    problems: Vec<String>,
}

impl Seen {
    fn done(&self) -> bool {
        self.responder && self.drone && self.sector
    }

    fn take(&mut self, e: &Node) {
        self.events += 1;
        let kind = e.attr("type").unwrap_or_default();
        let point = e.child("point").and_then(|p| {
            Some((
                p.attr("lat")?.parse::<f64>().ok()?,
                p.attr("lon")?.parse::<f64>().ok()?,
            ))
        });
        let callsign = e
            .child("detail")
            .and_then(|d| d.child("contact"))
            .and_then(|c| c.attr("callsign"))
            .unwrap_or_default();
        match kind {
            "a-f-G-U-C" | "a-f-A-M-H-Q" => {
                let Some((lat, lon)) = point else {
                    self.problems.push(format!("{kind} without a point"));
                    return;
                };
                if !inside(lat, lon) {
                    self.problems
                        .push(format!("{callsign} at {lat},{lon} is off the grid"));
                    return;
                }
                match (kind, callsign, e.attr("uid")) {
                    ("a-f-G-U-C", "XF-tak-responder-1", Some("xface-tak-agent-1")) => {
                        self.responder = true;
                    }
                    ("a-f-A-M-H-Q", "XF-tak-drone-2", Some("xface-tak-agent-2")) => {
                        self.drone = true;
                    }
                    other => self
                        .problems
                        .push(format!("unexpected agent event {other:?}")),
                }
            }
            "u-d-f" => {
                let Some(detail) = e.child("detail") else {
                    return;
                };
                let vertices: Vec<(f64, f64)> = detail
                    .children
                    .iter()
                    .filter(|c| c.name == "link")
                    .filter_map(|l| {
                        let (a, b) = l.attr("point")?.split_once(',')?;
                        Some((a.trim().parse().ok()?, b.trim().parse().ok()?))
                    })
                    .collect();
                let closed = vertices.len() >= 4 && vertices.first() == vertices.last();
                if closed && vertices.iter().all(|&(la, lo)| inside(la, lo)) {
                    self.sector = true;
                } else {
                    self.problems
                        .push(format!("bad polygon {:?}: {vertices:?}", e.attr("uid")));
                }
            }
            _ => {}
        }
    }
}

#[test]
fn a_tak_server_relays_agents_and_sectors_to_its_clients() {
    let taky = match external_program(Some("XFACE_TAKY"), "taky") {
        Ok(t) => t,
        Err(why) => {
            missing_external(&format!(
                "taky is missing, no TAK server to test against ({why}; pip install taky==0.10)"
            ));
            return;
        }
    };
    let Some(model) = trained_model() else {
        panic!("no trained model: agent-client/models/default.xfm is missing");
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let tak_port = free_port();
    let log = std::fs::File::create(dir.path().join("taky.log")).expect("taky log");
    let _taky = KillOnDrop(
        Command::new(&taky)
            .arg("-c")
            .arg(taky_config(dir.path(), tak_port))
            .args(["-l", "info"])
            .current_dir(dir.path())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("start taky"),
    );
    let taky_log = || std::fs::read_to_string(dir.path().join("taky.log")).unwrap_or_default();
    // The client connects first: it sees the stream live (late joiners get taky's replay,
    // which this test does not rely on).
    let Some(mut client) = connect(tak_port, Duration::from_secs(20)) else {
        panic!("taky did not listen on {tak_port}:\n{}", taky_log());
    };
    let scenario = dir.path().join("tak.toml");
    std::fs::write(&scenario, scenario_toml()).expect("write scenario");
    let cot_url = format!("tcp://127.0.0.1:{tak_port}");
    let core = Core::start_with(
        free_port(),
        &dir.path().join("core"),
        &scenario,
        11,
        &model,
        &["--cot-url", &cot_url, "--cot-period-s", "0.5"],
    );
    let _agents: Vec<KillOnDrop> = (1..=2)
        .map(|id| {
            KillOnDrop(start_agent(
                &core.url(),
                id,
                &scenario,
                11,
                &dir.path().join(format!("agent-{id}")),
                &["--tick-ms", "30"],
            ))
        })
        .collect();

    client
        .set_read_timeout(Some(Duration::from_millis(500)))
        .expect("read timeout");
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut pending = String::new();
    let mut seen = Seen::default();
    let mut buf = [0u8; 8192];
    while !seen.done() && Instant::now() < deadline {
        match client.read(&mut buf) {
            Ok(0) => panic!("taky closed the client connection:\n{}", taky_log()),
            Ok(n) => pending.push_str(&String::from_utf8_lossy(&buf[..n])),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue;
            }
            Err(e) => panic!("reading from taky: {e}"),
        }
        // taky writes each event as one `<event>...</event>` element, back to back.
        while let Some(end) = pending.find("</event>") {
            let doc: String = pending.drain(..end + "</event>".len()).collect();
            let doc = doc.trim_start();
            match parse(doc) {
                Some(e) => seen.take(&e),
                None => seen.problems.push(format!("not well-formed: {doc}")),
            }
        }
    }
    let metrics = core_metrics(&core);
    assert!(
        seen.done() && seen.problems.is_empty(),
        "after {} events from taky: responder {}, drone {}, sector {}; problems {:?}\n\
         core metrics: {metrics}\ntaky log:\n{}",
        seen.events,
        seen.responder,
        seen.drone,
        seen.sector,
        seen.problems,
        taky_log()
    );
    println!("taky relayed {} CoT events; core: {metrics}", seen.events);
}

/// The core's CoT counters, for the failure message.
fn core_metrics(core: &Core) -> String {
    use std::io::Write;
    let Ok(mut s) = TcpStream::connect(("127.0.0.1", core.port)) else {
        return "(core unreachable)".into();
    };
    let _ = s.set_read_timeout(Some(Duration::from_secs(5)));
    let _ = write!(
        s,
        "GET /metrics HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n"
    );
    let mut body = String::new();
    let _ = s.read_to_string(&mut body);
    body.lines()
        .filter(|l| l.starts_with("xface_cot_"))
        .collect::<Vec<_>>()
        .join(", ")
}
