//! Protocol compatibility from the agent's side: an agent told by the core that its protocol
//! major is not spoken there prints the core's error and exits non-zero, instead of retrying
//! the join until its mission time is over.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpListener;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use xface_tests::{binary, trained_model, workspace_root};

/// A stand-in for a core of protocol 2: every request is answered with the 409 a real core
/// gives a join of another major. Returns the base URL; the thread ends with the test binary.
fn core_of_another_major() -> String {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
    let addr = listener.local_addr().expect("addr");
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(mut stream) = stream else { continue };
            let _ = stream.set_read_timeout(Some(Duration::from_secs(5)));
            // Read the head and the body (Content-Length) so the client sees a clean answer.
            let mut reader = BufReader::new(stream.try_clone().expect("clone"));
            let mut length = 0usize;
            let mut line = String::new();
            while reader.read_line(&mut line).is_ok_and(|n| n > 0) {
                let l = line.trim_end().to_ascii_lowercase();
                if l.is_empty() {
                    break;
                }
                if let Some(v) = l.strip_prefix("content-length:") {
                    length = v.trim().parse().unwrap_or(0);
                }
                line.clear();
            }
            let mut body = vec![0u8; length];
            let _ = reader.read_exact(&mut body);
            let answer = r#"{"error":"incompatible_protocol","detail":"agent speaks protocol 1.1, this core 2.x (2.0): upgrade the agent to protocol 2.x"}"#;
            let _ = write!(
                stream,
                "HTTP/1.1 409 Conflict\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{answer}",
                answer.len()
            );
        }
    });
    format!("http://{addr}")
}

#[test]
fn an_agent_refused_for_its_protocol_exits_non_zero_with_the_cores_error() {
    let Some(model) = trained_model() else {
        eprintln!("skipped: no model to start the agent with");
        return;
    };
    let data = tempfile::tempdir().expect("temp dir");
    let core = core_of_another_major();
    // Built before the clock starts: a build is no part of how long the agent keeps going.
    let agent = binary("xface-agent", "xface-agent");
    let started = Instant::now();
    let mut child = Command::new(agent)
        .args(["--id", "1", "--core", &core])
        .arg("--scenario")
        .arg(workspace_root().join("scenarios/eval/A.toml"))
        .arg("--model")
        .arg(&model)
        .arg("--data-dir")
        .arg(data.path())
        .args(["--tick-ms", "5", "--settle-s", "1", "--wait-s", "5"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start xface-agent");
    let deadline = started + Duration::from_secs(60);
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("the agent kept going against a core of another protocol major");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut stderr = String::new();
    if let Some(mut e) = child.stderr.take() {
        let _ = e.read_to_string(&mut stderr);
    }
    assert!(!status.success(), "exit {status}; stderr: {stderr}");
    assert!(
        stderr.contains("incompatible_protocol") && stderr.contains("upgrade the agent"),
        "{stderr}"
    );
}
