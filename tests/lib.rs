//! Shared helpers for the X-FACE end-to-end tests (the tests themselves live in `main.rs` and
//! its modules, so they link as a single test binary).

use std::path::{Path, PathBuf};
use std::process::Command;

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
}

impl Core {
    /// Starts the core binary; waits until `/health` answers.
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
        let child = Command::new(binary("xface-core", "xface-core"))
            .args(["--bind", &format!("127.0.0.1:{port}")])
            .arg("--data-dir")
            .arg(data)
            .arg("--scenario")
            .arg(scenario)
            .args(["--seed", &seed.to_string()])
            .arg("--model")
            .arg(model)
            .args(["--round-deadline-s", "2", "--agent-timeout-s", "10"])
            .args(["--rate-per-s", "0"])
            .args(extra)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("start xface-core");
        let core = Core { child, port };
        for _ in 0..200 {
            if core.get("/health").is_some() {
                return core;
            }
            std::thread::sleep(std::time::Duration::from_millis(25));
        }
        panic!("xface-core did not come up on port {port}");
    }

    pub fn url(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    /// `GET path` as JSON, by a minimal HTTP/1.1 client (no extra dependency).
    pub fn get(&self, path: &str) -> Option<serde_json::Value> {
        use std::io::{Read, Write};
        let mut s = std::net::TcpStream::connect(("127.0.0.1", self.port)).ok()?;
        s.set_read_timeout(Some(std::time::Duration::from_secs(5)))
            .ok()?;
        write!(
            s,
            "GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n"
        )
        .ok()?;
        let mut buf = String::new();
        s.read_to_string(&mut buf).ok()?;
        let (head, body) = buf.split_once("\r\n\r\n")?;
        if !head.starts_with("HTTP/1.1 200") {
            return None;
        }
        serde_json::from_str(body).ok()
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

/// An agent's `summary.json`.
pub fn summary(data: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(data.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary json")
}
