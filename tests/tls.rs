//! The agent's side of TLS: it trusts only its kit's CA, and an https:// core needs `--ca`.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use xface_tests::{Core, Kit, binary, free_port, workspace_root};

fn agent(core: &str, args: &[&str], data: &std::path::Path) -> Command {
    let mut cmd = Command::new(binary("xface-agent", "xface-agent"));
    cmd.args(["--id", "1", "--core", core])
        .arg("--scenario")
        .arg(workspace_root().join("scenarios/eval/A.toml"))
        .arg("--data-dir")
        .arg(data)
        .args(["--tick-ms", "5"])
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    cmd
}

fn run(mut cmd: Command, limit: Duration) -> (i32, String) {
    let mut child = cmd.spawn().expect("start xface-agent");
    let deadline = Instant::now() + limit;
    while child.try_wait().expect("wait").is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("xface-agent did not stop within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().expect("output");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn an_agent_refuses_a_core_whose_certificate_is_from_another_ca() {
    let dir = tempfile::tempdir().expect("tempdir");
    let kit = Kit::generate(&dir.path().join("kit"), 1, &[]).expect("kit");
    let other = Kit::generate(&dir.path().join("other"), 1, &[]).expect("other kit");
    let model = workspace_root().join("agent-client/models/default.xfm");
    let core = Core::start_kit(
        free_port(),
        &dir.path().join("core"),
        &workspace_root().join("scenarios/eval/A.toml"),
        7,
        &model,
        &kit,
        &[],
    );
    // The right token, the wrong CA: the agent must not talk to this core at all.
    let ca = other.ca_pem().display().to_string();
    let token = kit.token(1).expect("token");
    let cmd = agent(
        &core.url(),
        &["--ca", &ca, "--token", &token, "--wait-s", "2"],
        &dir.path().join("agent-1"),
    );
    let (code, stderr) = run(cmd, Duration::from_secs(60));
    assert_ne!(code, 0, "{stderr}");
    assert!(
        stderr.contains("certificate is refused") && stderr.contains("UnknownIssuer"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    // It logged the refusal while retrying, then gave up on its start-up wait.
    let lines: Vec<&str> = stderr.lines().collect();
    assert!(lines.len() >= 2, "{stderr}");
    let status = core.get("/status").expect("the core still answers");
    assert_eq!(
        status["agents"].as_array().map(Vec::len),
        Some(0),
        "{status}"
    );
}

#[test]
fn an_https_core_without_ca_is_refused_at_start() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cmd = agent("https://127.0.0.1:9", &[], &dir.path().join("agent-1"));
    let (code, stderr) = run(cmd, Duration::from_secs(30));
    assert_eq!(code, 1, "{stderr}");
    assert_eq!(
        stderr.trim(),
        "xface-agent: agent 1: --ca is required for an https core: use the ca.pem of your \
         startup kit"
    );
}
