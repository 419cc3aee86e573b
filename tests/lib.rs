//! Shared helpers for the X-FACE end-to-end tests (the tests themselves live in `main.rs` and
//! its modules, so they link as a single test binary).

use std::path::{Path, PathBuf};
use std::process::Command;

/// Throwaway mission kits in the layout of `xface-core init` (CA, core certificate, tokens).
#[path = "../core-server/tests/kit.rs"]
pub mod kit;

pub use kit::Kit;

/// A GPS receiver for tests: NMEA over TCP into a real gpsd.
pub mod gps_feed;

/// A journal disk that fails for a while (`prlimit` on a core ignoring SIGXFSZ).
#[path = "../core-server/tests/disk_fault.rs"]
pub mod disk_fault;

/// An outside program a test drives: the path in the environment variable `var` if given
/// and set, else `name` on PATH; it must answer `--version`. The error says why not.
pub fn external_program(var: Option<&str>, name: &str) -> Result<PathBuf, String> {
    let exe = var
        .and_then(std::env::var_os)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(name));
    match Command::new(&exe)
        .arg("--version")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
    {
        Ok(s) if s.success() => Ok(exe),
        Ok(s) => Err(format!("`{} --version` failed ({s})", exe.display())),
        Err(e) => Err(format!("`{}` cannot run: {e}", exe.display())),
    }
}

/// What a test does when an outside program is missing: says it skips, or fails with
/// `XFACE_EXTERNAL=require` (as `.ci/run` sets after installing everything).
pub fn missing_external(why: &str) {
    assert!(
        std::env::var("XFACE_EXTERNAL").as_deref() != Ok("require"),
        "XFACE_EXTERNAL=require but {why}"
    );
    eprintln!("skipped: {why}");
}

/// A child process killed (and reaped) on drop.
pub struct KillOnDrop(pub std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

/// Path of a workspace binary in the same target profile as this test, building it first if
/// `cargo test` has not (binaries of other packages are not guaranteed to be built for this
/// package's tests).
pub fn binary(package: &str, name: &str) -> PathBuf {
    static BUILT: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/integration-HASH -> target/<profile>/NAME
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .expect("target profile dir");
    let path = profile_dir.join(name);
    // Build once per test process: a no-op when fresh, and never a stale binary from an
    // earlier build of the workspace.
    let mut built = BUILT.lock().unwrap_or_else(|e| e.into_inner());
    if !built.iter().any(|b| b == name) {
        let release = profile_dir.file_name().is_some_and(|n| n == "release");
        let mut cmd = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
        cmd.current_dir(workspace_root())
            .args(["build", "--quiet", "-p", package, "--bin", name]);
        if release {
            cmd.arg("--release");
        }
        let status = cmd.status().expect("run cargo build");
        assert!(status.success(), "cargo build of {name} failed");
        built.push(name.to_string());
    }
    path
}

/// A free loopback port.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// The model the end-to-end missions fly: `XFACE_TEST_MODEL`, else the shipped default.
pub fn trained_model() -> Option<PathBuf> {
    std::env::var_os("XFACE_TEST_MODEL")
        .map(PathBuf::from)
        .or_else(|| Some(workspace_root().join("agent-client/models/default.xfm")))
        .filter(|p| p.exists())
}

/// A running `xface-core` on loopback, killed on drop.
pub struct Core {
    pub child: std::process::Child,
    pub port: u16,
    /// Serves HTTPS with a kit's certificate.
    pub tls: bool,
    /// Trusts only the kit's CA when `tls`.
    http: reqwest::blocking::Client,
}

impl Core {
    /// Starts the core binary on plain HTTP without tokens; waits until `/health` answers.
    pub fn start(port: u16, data: &Path, scenario: &Path, seed: u64, model: &Path) -> Core {
        Self::start_with(port, data, scenario, seed, model, &[])
    }

    /// [`Core::start`] with extra flags (`--cot-url ...`, `--protect-reads`, ...).
    pub fn start_with(
        port: u16,
        data: &Path,
        scenario: &Path,
        seed: u64,
        model: &Path,
        extra: &[&str],
    ) -> Core {
        Self::spawn(port, data, scenario, seed, model, None, false, extra, None)
    }

    /// [`Core::start_with`], its log appended to `log` as JSON lines (`XFACE_LOG_JSON`),
    /// after a line `=== core start ===` that the test can split the restarts by.
    #[allow(clippy::too_many_arguments)]
    pub fn start_logged(
        port: u16,
        data: &Path,
        scenario: &Path,
        seed: u64,
        model: &Path,
        extra: &[&str],
        log: &Path,
    ) -> Core {
        Self::spawn(
            port,
            data,
            scenario,
            seed,
            model,
            None,
            false,
            extra,
            Some(log),
        )
    }

    /// As a mission runs: HTTPS with the kit's core certificate and its token file, so
    /// agents need the kit's `--ca` and `--token` ([`Kit::agent_args`]).
    pub fn start_kit(
        port: u16,
        data: &Path,
        scenario: &Path,
        seed: u64,
        model: &Path,
        kit: &Kit,
        extra: &[&str],
    ) -> Core {
        Self::spawn(
            port,
            data,
            scenario,
            seed,
            model,
            Some(kit),
            false,
            extra,
            None,
        )
    }

    /// [`Core::start_kit`] through `sh -c "trap '' XFSZ; exec ..."`: SIGXFSZ ignored (inherited
    /// through exec, the child's pid is the core's), so a file-size limit set with `prlimit`
    /// makes journal writes fail with EFBIG, as a full disk would, instead of killing it.
    pub fn start_kit_xfsz(
        port: u16,
        data: &Path,
        scenario: &Path,
        seed: u64,
        model: &Path,
        kit: &Kit,
        extra: &[&str],
    ) -> Core {
        Self::spawn(
            port,
            data,
            scenario,
            seed,
            model,
            Some(kit),
            true,
            extra,
            None,
        )
    }

    #[allow(clippy::too_many_arguments)]
    fn spawn(
        port: u16,
        data: &Path,
        scenario: &Path,
        seed: u64,
        model: &Path,
        kit: Option<&Kit>,
        xfsz: bool,
        extra: &[&str],
        log: Option<&Path>,
    ) -> Core {
        let mut cmd = Command::new(binary("xface-core", "xface-core"));
        if let Some(kit) = kit {
            cmd.arg("--tls-cert")
                .arg(kit.core_cert())
                .arg("--tls-key")
                .arg(kit.core_key())
                .arg("--token-file")
                .arg(kit.token_file());
        }
        cmd.args(["--bind", &format!("127.0.0.1:{port}")])
            .arg("--data-dir")
            .arg(data)
            .arg("--scenario")
            .arg(scenario)
            .args(["--seed", &seed.to_string()])
            .arg("--model")
            .arg(model)
            .args(["--round-deadline-s", "2", "--agent-timeout-s", "10"])
            .args(["--rate-per-s", "0"])
            .args(extra);
        if xfsz {
            cmd = disk_fault::ignoring_xfsz(&cmd);
        }
        // The core logs to stdout (tracing's default); its stderr holds what escapes that
        // (a panic message): both go to the log.
        let (stdout, stderr) = match log {
            Some(path) => {
                use std::io::Write;
                let mut file = std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(path)
                    .expect("open the core's log");
                writeln!(file, "=== core start ===").expect("write the core's log");
                cmd.env("XFACE_LOG_JSON", "true")
                    .env("RUST_LOG", "info,xface_core::teams=debug");
                let err = file.try_clone().expect("the core's log");
                (
                    std::process::Stdio::from(file),
                    std::process::Stdio::from(err),
                )
            }
            None => (std::process::Stdio::null(), std::process::Stdio::null()),
        };
        let child = cmd
            .stdout(stdout)
            .stderr(stderr)
            .spawn()
            .expect("start xface-core");
        let http = reqwest::blocking::Client::builder()
            .timeout(std::time::Duration::from_secs(5))
            .tls_built_in_root_certs(false);
        let http = match kit {
            Some(kit) => {
                let pem = std::fs::read(kit.ca_pem()).expect("the kit's ca.pem");
                http.use_rustls_tls().add_root_certificate(
                    reqwest::Certificate::from_pem(&pem).expect("a PEM certificate"),
                )
            }
            None => http,
        }
        .build()
        .expect("an HTTP client");
        let core = Core {
            child,
            port,
            tls: kit.is_some(),
            http,
        };
        for _ in 0..200 {
            if core.get("/health").is_some() {
                return core;
            }
            std::thread::sleep(std::time::Duration::from_millis(25));
        }
        panic!("xface-core did not come up on port {port}");
    }

    pub fn url(&self) -> String {
        let scheme = if self.tls { "https" } else { "http" };
        format!("{scheme}://127.0.0.1:{}", self.port)
    }

    /// `GET path` as JSON; `None` unless it answers 200 with JSON.
    pub fn get(&self, path: &str) -> Option<serde_json::Value> {
        let resp = self.http.get(format!("{}{path}", self.url())).send().ok()?;
        if resp.status() != reqwest::StatusCode::OK {
            return None;
        }
        resp.json().ok()
    }

    /// The HTTP status of `GET path`; `None` if nothing answers.
    pub fn status(&self, path: &str) -> Option<u16> {
        let resp = self.http.get(format!("{}{path}", self.url())).send().ok()?;
        Some(resp.status().as_u16())
    }

    /// A counter or gauge of `/metrics`.
    pub fn metric(&self, name: &str) -> Option<f64> {
        let resp = self
            .http
            .get(format!("{}/metrics", self.url()))
            .send()
            .ok()?;
        let text = resp.text().ok()?;
        text.lines()
            .find_map(|l| l.strip_prefix(name)?.trim().parse().ok())
    }

    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Core {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Starts one `xface-agent`.
pub fn start_agent(
    core: &str,
    id: u32,
    scenario: &Path,
    seed: u64,
    data: &Path,
    extra: &[&str],
) -> std::process::Child {
    Command::new(binary("xface-agent", "xface-agent"))
        .args(["--id", &id.to_string(), "--core", core])
        .arg("--scenario")
        .arg(scenario)
        .args(["--seed", &seed.to_string()])
        .arg("--data-dir")
        .arg(data)
        .args(["--settle-s", "3", "--wait-s", "60"])
        .args(extra)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start xface-agent")
}

impl Kit {
    /// The flags agent `id` needs for a core started with [`Core::start_kit`].
    pub fn agent_args(&self, id: u32) -> Vec<String> {
        vec![
            "--ca".into(),
            self.agent_ca(id).display().to_string(),
            "--token".into(),
            self.token(id).expect("the agent's token file"),
        ]
    }
}

/// An agent's `summary.json`.
pub fn summary(data: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(data.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary json")
}

/// Waits for every child to exit (killing them all and panicking after `limit`); their exit
/// codes.
pub fn wait_all(children: &mut [std::process::Child], limit: std::time::Duration) -> Vec<i32> {
    let deadline = std::time::Instant::now() + limit;
    let mut codes = vec![None; children.len()];
    while codes.iter().any(Option::is_none) {
        for (c, code) in children.iter_mut().zip(codes.iter_mut()) {
            if code.is_none()
                && let Ok(Some(s)) = c.try_wait()
            {
                *code = Some(s.code().unwrap_or(-1));
            }
        }
        if std::time::Instant::now() > deadline {
            for c in children.iter_mut() {
                let _ = c.kill();
            }
            panic!("agents did not finish within {limit:?}");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    codes.into_iter().map(|c| c.unwrap_or(-1)).collect()
}

/// The core's `/status` row of agent `id`.
pub fn agent_row(status: &serde_json::Value, id: u32) -> serde_json::Value {
    status["agents"]
        .as_array()
        .and_then(|a| a.iter().find(|r| r["id"] == id).cloned())
        .unwrap_or_else(|| panic!("the core does not know agent {id}"))
}

/// Every report and scan an agent holds as acknowledged is in the core's state, exactly, and
/// the scans the core applied are exactly the per-cell scan counts of its map.
pub fn assert_acknowledged_match(
    status: &serde_json::Value,
    coverage: &serde_json::Value,
    dirs: &[(u32, PathBuf)],
) {
    let (mut total, mut applied) = (0, 0);
    for (id, dir) in dirs {
        let s = summary(dir);
        let row = agent_row(status, *id);
        assert_eq!(s["pending_reports"], 0, "agent {id} left reports queued");
        assert_eq!(s["acked_seq"], row["last_seq"], "agent {id}: last seq");
        assert_eq!(
            s["acked_reports"], row["reports"],
            "agent {id}: report count"
        );
        assert_eq!(s["acked_scans"], row["scans"], "agent {id}: scan count");
        assert!(row["scans_applied"].as_u64() <= row["scans"].as_u64());
        total += s["acked_reports"].as_u64().unwrap_or(0);
        applied += row["scans_applied"].as_u64().unwrap_or(0);
    }
    assert_eq!(Some(total), status["reports"].as_u64(), "core report total");
    let on_map: u64 = coverage["scans"]
        .as_array()
        .expect("coverage scans")
        .iter()
        .filter_map(serde_json::Value::as_u64)
        .sum();
    assert_eq!(
        applied, on_map,
        "applied scans against the map's scan counts"
    );
}

/// The small mission on the globe that the TAK and GPS tests run: a 12x12 grid of 20 m cells
/// near Sendai, turned 15 degrees, with `agents` as its `[agents]` lines.
pub mod small_geo {
    pub const ORIGIN: [f64; 2] = [38.2682, 140.8694];
    pub const ROTATION_DEG: f64 = 15.0;
    pub const SIDE: u16 = 12;
    pub const CELL_M: f64 = 20.0;

    /// The scenario file, named `name`.
    pub fn scenario_toml(name: &str, agents: &str) -> String {
        format!(
            r#"# A small mission on the globe for the {name} test.
name = "{name}"
width = {SIDE}
height = {SIDE}
cell_m = {CELL_M:.1}
speed_mps = 1.0
hours = 2.0
survivors = 6
detection_prob = 0.85
false_alarm_prob = 0.0
scan_requirement = 2
scan_range = 2
scan_s = 60.0
obstacle_ratio = 0.1
base = [0, 0]

[agents]
{agents}

[geo]
origin = [{}, {}]
rotation_deg = {ROTATION_DEG:.1}
"#,
            ORIGIN[0], ORIGIN[1]
        )
    }
}
