//! `xface-core init`: the files it writes, kits against a live core, revocation and addition
//! by reload (the function SIGHUP calls, and a real SIGHUP to the real binary).

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use serde_json::{Value, json};
use tokio::sync::oneshot;
use x509_parser::extensions::GeneralName;
use x509_parser::pem::parse_x509_pem;
use xface_core::Application;
use xface_core::api::auth::TokenStore;
use xface_core::security::provision::{self, Layout, NewMission, TOKEN_PREFIX};

use crate::harness::{Fixture, TestApp, free_cells};

fn mission(dir: &Path, agents: u32, sans: &[&str]) -> provision::InitReport {
    provision::init(&NewMission {
        out: dir.to_path_buf(),
        agents,
        sans: sans.iter().map(|s| (*s).to_owned()).collect(),
        valid_days: 30,
        force: false,
    })
    .unwrap()
}

fn read(path: impl AsRef<Path>) -> String {
    std::fs::read_to_string(path.as_ref())
        .unwrap_or_else(|e| panic!("{}: {e}", path.as_ref().display()))
}

fn token_of(l: &Layout, id: u32) -> String {
    read(l.agent_token(id)).trim_end().to_owned()
}

#[cfg(unix)]
fn mode(path: impl AsRef<Path>) -> u32 {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(path).unwrap().permissions().mode() & 0o777
}

#[test]
fn init_writes_a_ca_a_core_certificate_for_the_sans_and_hashed_tokens() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("mission");
    let report = mission(&dir, 3, &["10.1.2.3", "Core.Example", "fd00::7"]);
    let l = Layout::new(&dir);

    // PEMs with the right headers; rcgen reads both keys back.
    let ca_pem = read(l.ca_pem());
    let core_pem = read(l.core_pem());
    for (file, text, header) in [
        (l.ca_pem(), &ca_pem, "-----BEGIN CERTIFICATE-----"),
        (l.core_pem(), &core_pem, "-----BEGIN CERTIFICATE-----"),
        (l.ca_key(), &read(l.ca_key()), "-----BEGIN PRIVATE KEY-----"),
        (
            l.core_key(),
            &read(l.core_key()),
            "-----BEGIN PRIVATE KEY-----",
        ),
    ] {
        assert!(text.starts_with(header), "{}: {text}", file.display());
    }
    for key in [l.ca_key(), l.core_key()] {
        let k = rcgen::KeyPair::from_pem(&read(&key)).unwrap();
        assert_eq!(k.algorithm(), &rcgen::PKCS_ECDSA_P256_SHA256);
    }

    let (_, ca) = parse_x509_pem(ca_pem.as_bytes()).unwrap();
    let ca = ca.parse_x509().unwrap();
    let (_, core) = parse_x509_pem(core_pem.as_bytes()).unwrap();
    let core = core.parse_x509().unwrap();
    // The CA signs end-entity certificates only; the core's is signed by it, for a server.
    let bc = ca.basic_constraints().unwrap().unwrap().value;
    assert!(bc.ca);
    assert_eq!(bc.path_len_constraint, Some(0));
    assert!(ca.verify_signature(None).is_ok(), "the CA is self-signed");
    assert_eq!(core.issuer(), ca.subject());
    core.verify_signature(Some(ca.public_key())).unwrap();
    assert!(!core.is_ca());
    assert!(
        core.extended_key_usage()
            .unwrap()
            .unwrap()
            .value
            .server_auth
    );
    let validity = core.validity();
    assert!(validity.is_valid(), "valid now");
    assert!(validity.not_after <= ca.validity().not_after);
    let days = (validity.not_after.timestamp() - validity.not_before.timestamp()) / 86_400;
    assert!((30..=31).contains(&days), "{days} days");

    let mut dns = Vec::new();
    let mut ips = Vec::new();
    for name in &core
        .subject_alternative_name()
        .unwrap()
        .unwrap()
        .value
        .general_names
    {
        match name {
            GeneralName::DNSName(d) => dns.push((*d).to_owned()),
            GeneralName::IPAddress(b) => ips.push(match b.len() {
                4 => std::net::IpAddr::from(<[u8; 4]>::try_from(*b).unwrap()),
                _ => std::net::IpAddr::from(<[u8; 16]>::try_from(*b).unwrap()),
            }),
            other => panic!("unexpected SAN {other:?}"),
        }
    }
    dns.sort();
    assert_eq!(dns, ["core.example", "localhost"]);
    let want_ips: Vec<std::net::IpAddr> = ["10.1.2.3", "fd00::7", "127.0.0.1"]
        .iter()
        .map(|s| s.parse().unwrap())
        .collect();
    assert_eq!(ips, want_ips);
    assert_eq!(
        report.sans,
        [
            "10.1.2.3",
            "core.example",
            "fd00::7",
            "localhost",
            "127.0.0.1"
        ]
    );

    // The token file keeps hashes only; each kit has its token and the CA.
    let file = read(l.tokens());
    let parsed = xface_core::api::auth::Tokens::parse(&file, "tokens").unwrap();
    assert_eq!(parsed.ids(), vec![1, 2, 3]);
    assert!(parsed.plain_lines().is_empty());
    for id in 1..=3 {
        let token = token_of(&l, id);
        assert!(
            token.starts_with(TOKEN_PREFIX) && token.len() == 4 + 64,
            "{token}"
        );
        assert!(
            !file.contains(&token[TOKEN_PREFIX.len()..]),
            "token {id} in clear"
        );
        assert_eq!(parsed.check_token(&token).unwrap(), id);
        assert_eq!(read(l.agent_ca(id)), ca_pem);
        assert_eq!(read(l.agent_token(id)).lines().count(), 1);
    }
    // The commander's token: in its own kit, hashed in the file, and no agent's.
    let commander = read(l.commander_token()).trim_end().to_owned();
    assert!(commander.starts_with(TOKEN_PREFIX) && commander.len() == 4 + 64);
    assert!(
        !file.contains(&commander[TOKEN_PREFIX.len()..]),
        "commander token in clear"
    );
    assert!(
        file.lines()
            .any(|line| line.starts_with("commander sha256:"))
    );
    assert!(parsed.is_commander(&commander) && parsed.check_token(&commander).is_err());
    assert_eq!(read(l.commander_dir().join("ca.pem")), ca_pem);
    #[cfg(unix)]
    {
        for secret in [
            l.ca_key(),
            l.core_key(),
            l.tokens(),
            l.agent_token(1),
            l.commander_token(),
        ] {
            assert_eq!(mode(&secret), 0o600, "{}", secret.display());
        }
        assert_eq!(mode(l.ca_pem()), 0o644);
    }
    // Nothing temporary is left behind.
    for d in [l.dir.clone(), l.core_dir(), l.agent_dir(1)] {
        for e in std::fs::read_dir(&d).unwrap() {
            let name = e.unwrap().file_name();
            assert!(!name.to_string_lossy().contains(".tmp"), "{name:?}");
        }
    }

    // A finished mission is not overwritten without --force; with it, everything is new.
    let again = NewMission {
        out: dir.clone(),
        agents: 2,
        sans: Vec::new(),
        valid_days: 30,
        force: false,
    };
    let e = provision::init(&again).unwrap_err().to_string();
    assert!(e.contains("ca.pem exists") && e.contains("--force"), "{e}");
    assert_eq!(read(l.ca_pem()), ca_pem, "untouched");
    let old_token = token_of(&l, 1);
    let replaced = provision::init(&NewMission {
        force: true,
        ..again
    })
    .unwrap();
    assert_ne!(read(l.ca_pem()), ca_pem);
    assert_ne!(token_of(&l, 1), old_token);
    assert_eq!(replaced.stale_kits, vec![l.agent_dir(3)]);
    assert!(replaced.to_string().contains("agent-3 is left"));
}

#[test]
fn bad_requests_are_refused_with_a_reason_and_write_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("m");
    for (agents, sans, days, why) in [
        (0, vec![], 30, "--agents 0: must be in 1..=64"),
        (65, vec![], 30, "--agents 65"),
        (2, vec!["core:8443".to_owned()], 30, "--san `core:8443`"),
        (2, vec![], 0, "--days 0"),
    ] {
        let e = provision::init(&NewMission {
            out: dir.clone(),
            agents,
            sans,
            valid_days: days,
            force: false,
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains(why), "{e}");
        assert!(!dir.exists(), "{why}: wrote something");
    }
    let e = provision::revoke(&dir, 1).unwrap_err().to_string();
    assert!(e.contains("no mission here"), "{e}");
    mission(&dir, 2, &[]);
    let e = provision::add_agent(&dir, 2).unwrap_err().to_string();
    assert!(e.contains("agent 2 is already in"), "{e}");
    let e = provision::add_agent(&dir, 0).unwrap_err().to_string();
    assert!(e.contains("start at 1"), "{e}");
    let e = provision::revoke(&dir, 9).unwrap_err().to_string();
    assert!(
        e.contains("agent 9 is not in") && e.contains("agents 1, 2"),
        "{e}"
    );
    // A token file the core would refuse is not edited either.
    let l = Layout::new(&dir);
    std::fs::write(l.tokens(), "1 sha256:00\n").unwrap();
    let e = provision::revoke(&dir, 1).unwrap_err().to_string();
    assert!(e.contains("tokens:1:"), "{e}");
    assert_eq!(read(l.tokens()), "1 sha256:00\n");
}

#[test]
fn revoke_keeps_the_other_lines_and_comments_as_they_were() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("m");
    mission(&dir, 3, &[]);
    let l = Layout::new(&dir);
    let mut file = read(l.tokens());
    // A hand-written plain line and a comment survive the edit untouched.
    file.push_str("# the spare radio\n12 spare-radio-token\n");
    std::fs::write(l.tokens(), &file).unwrap();
    let change = provision::revoke(&dir, 2).unwrap();
    assert_eq!(change.agents, vec![1, 3, 12]);
    let text = change.to_string();
    assert!(text.contains("agent 2 revoked"), "{text}");
    assert!(text.contains("token is now dead"), "{text}");
    assert!(text.contains("kill -HUP"), "{text}");
    let after = read(l.tokens());
    let removed: Vec<&str> = file.lines().filter(|x| !after.contains(x)).collect();
    assert_eq!(removed.len(), 1);
    assert!(removed[0].starts_with("2 sha256:"));
    assert!(l.agent_dir(2).exists(), "the kit stays");
    // The token file keeps the mode and owner the operator gave it (deploy/README.md).
    #[cfg(unix)]
    {
        use std::os::unix::fs::{MetadataExt, PermissionsExt};
        let tokens = l.tokens();
        std::fs::set_permissions(&tokens, std::fs::Permissions::from_mode(0o640)).unwrap();
        let as_root = std::fs::metadata(&tokens).unwrap().uid() == 0;
        if as_root {
            std::os::unix::fs::chown(&tokens, Some(65534), Some(65534)).unwrap();
        }
        provision::revoke(&dir, 3).unwrap();
        provision::add_agent(&dir, 3).unwrap();
        let m = std::fs::metadata(&tokens).unwrap();
        assert_eq!(m.permissions().mode() & 0o777, 0o640);
        if as_root {
            assert_eq!((m.uid(), m.gid()), (65534, 65534));
        }
    }
    // Revoked, then added again: a new token.
    let old = token_of(&l, 2);
    provision::add_agent(&dir, 2).unwrap();
    assert_ne!(token_of(&l, 2), old);
    for id in [1, 3] {
        provision::revoke(&dir, id).unwrap();
    }
    provision::revoke(&dir, 2).unwrap();
    let last = provision::revoke(&dir, 12).unwrap();
    assert!(last.agents.is_empty());
    assert!(last.to_string().contains("refuse every write"));
}

/// A core on the mission's token file, and the handle the SIGHUP handler reloads.
struct Live {
    app: TestApp,
    tokens: std::sync::Arc<TokenStore>,
    stop: oneshot::Sender<()>,
    handle: tokio::task::JoinHandle<()>,
}

async fn live(fx: &Fixture, tokens: &Path) -> Live {
    let mut settings = fx.settings();
    settings.token_file = Some(tokens.to_path_buf());
    let app = Application::build(settings).await.unwrap();
    let addr = app.addr();
    let store = app.tokens();
    let (stop, rx) = oneshot::channel::<()>();
    let handle = tokio::spawn(async move {
        app.run_until(async {
            let _ = rx.await;
        })
        .await
        .unwrap();
    });
    Live {
        app: TestApp::remote(addr),
        tokens: store,
        stop,
        handle,
    }
}

async fn post(app: &TestApp, token: &str, path: &str, body: &Value) -> u16 {
    app.http
        .post(app.url(path))
        .bearer_auth(token)
        .json(body)
        .send()
        .await
        .unwrap()
        .status()
        .as_u16()
}

async fn join(app: &TestApp, token: &str, id: u32) -> u16 {
    let body = json!({"kind": "responder", "position": [0, 0], "battery": 1.0});
    post(app, token, &format!("/v1/agents/{id}/join"), &body).await
}

async fn report(app: &TestApp, token: &str, id: u32, seq: u64, cell: [u64; 2]) -> u16 {
    let body = json!({"seq": seq, "step": seq, "position": [0, 0], "battery": 0.9,
                      "scans": [{"cell": cell, "detected": false}]});
    post(app, token, &format!("/v1/agents/{id}/report"), &body).await
}

#[tokio::test]
async fn kits_authenticate_and_a_reload_revokes_and_adds_agents() {
    let fx = Fixture::new();
    let dir = fx.path("mission");
    mission(&dir, 3, &[]);
    let l = Layout::new(&dir);
    let core = live(&fx, &l.tokens()).await;
    let app = &core.app;
    let t: Vec<String> = (0..=3)
        .map(|id| {
            if id == 0 {
                String::new()
            } else {
                token_of(&l, id)
            }
        })
        .collect();
    for id in 1..=3 {
        assert_eq!(join(app, &t[id as usize], id).await, 200, "agent {id}");
    }
    assert_eq!(
        join(app, &t[1], 2).await,
        403,
        "an agent writes only as itself"
    );
    assert_eq!(join(app, "xf1_not-a-token-of-this-mission", 1).await, 401);
    let hash = read(l.tokens())
        .lines()
        .find(|x| x.starts_with("1 "))
        .unwrap()
        .split_whitespace()
        .nth(1)
        .unwrap()
        .to_owned();
    assert_eq!(
        join(app, &hash, 1).await,
        401,
        "the stored hash is no token"
    );

    let free = free_cells(&app.get_json("/coverage").await);
    let w = app.get_json("/coverage").await["width"].as_u64().unwrap();
    let cell = free[7];
    assert_eq!(report(app, &t[2], 2, 1, cell).await, 200);
    assert_eq!(report(app, &t[1], 1, 1, free[9]).await, 200);

    // Revoked in the file: in force only after the reload.
    provision::revoke(&dir, 2).unwrap();
    assert_eq!(report(app, &t[2], 2, 2, cell).await, 200);
    let r = core.tokens.reload().unwrap();
    assert_eq!(
        (r.agents, r.removed.clone(), r.added.clone()),
        (2, vec![2], vec![])
    );
    assert_eq!(report(app, &t[2], 2, 3, cell).await, 401);
    assert_eq!(join(app, &t[2], 2).await, 401);
    assert_eq!(
        report(app, &t[1], 1, 2, free[9]).await,
        200,
        "agent 1 unaffected"
    );
    // Agent 2's acknowledged reports are still in the picture.
    let cov = app.get_json("/coverage").await;
    let at = (cell[1] * w + cell[0]) as usize;
    assert_eq!(cov["scans"][at], 2, "{}", cov["scans"]);
    let status = app.get_json("/status").await;
    assert!(
        status["agents"]
            .as_array()
            .unwrap()
            .iter()
            .any(|a| a["id"] == 2)
    );

    // Added: works after the reload.
    provision::add_agent(&dir, 5).unwrap();
    let t5 = token_of(&l, 5);
    assert_eq!(join(app, &t5, 5).await, 401, "not before the reload");
    let r = core.tokens.reload().unwrap();
    assert_eq!(r.added, vec![5]);
    assert_eq!(join(app, &t5, 5).await, 200);

    // A broken file changes nothing, and says where it is broken.
    std::fs::write(l.tokens(), read(l.tokens()) + "7 sha256:12345\n").unwrap();
    let e = core.tokens.reload().unwrap_err().to_string();
    assert!(e.contains("tokens:") && e.contains("64 hex digits"), "{e}");
    assert_eq!(join(app, &t5, 5).await, 200);
    assert_eq!(join(app, &t[2], 2).await, 401);

    let _ = core.stop.send(());
    core.handle.await.unwrap();
}

#[tokio::test]
async fn an_empty_token_file_refuses_writes_rather_than_opening_the_core() {
    let fx = Fixture::new();
    let dir = fx.path("mission");
    mission(&dir, 1, &[]);
    provision::revoke(&dir, 1).unwrap();
    let core = live(&fx, &Layout::new(&dir).tokens()).await;
    assert_eq!(join(&core.app, "anything-at-all", 1).await, 401);
    let body = json!({"kind": "responder", "position": [0, 0], "battery": 1.0});
    let r = core
        .app
        .http
        .post(core.app.url("/v1/agents/1/join"))
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 401);
    let _ = core.stop.send(());
    core.handle.await.unwrap();
}

#[test]
fn the_init_command_prints_what_it_wrote_and_the_next_commands() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("m");
    let bin = env!("CARGO_BIN_EXE_xface-core");
    let out = Command::new(bin)
        .args(["init", "--out"])
        .arg(&dir)
        .args(["--agents", "2", "--san", "10.9.8.7,core.lan"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let d = dir.display();
    for want in [
        format!("{d}/ca.pem"),
        format!("{d}/core/tokens"),
        format!(
            "--tls-cert {d}/core/core.pem --tls-key {d}/core/core.key --token-file {d}/core/tokens"
        ),
        format!("--token \"$(cat {d}/agent-1/token)\" --ca {d}/agent-1/ca.pem"),
        "--core https://10.9.8.7:8443".to_owned(),
        "10.9.8.7, core.lan, localhost, 127.0.0.1".to_owned(),
    ] {
        assert!(text.contains(&want), "{want}\n{text}");
    }
    assert!(
        !text.contains(&token_of(&Layout::new(&dir), 1)),
        "no token on stdout"
    );
    // Errors: exit 1 with one line naming the problem.
    for (args, why) in [
        (vec!["--agents", "2"], "--force"),
        (vec!["--revoke", "7"], "agent 7 is not in"),
        (vec!["--add-agent", "1"], "agent 1 is already in"),
    ] {
        let out = Command::new(bin)
            .args(["init", "--out"])
            .arg(&dir)
            .args(&args)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(1), "{args:?}");
        let err = String::from_utf8(out.stderr).unwrap();
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(
            err.starts_with("xface-core: init: ") && err.contains(why),
            "{err}"
        );
    }
    let out = Command::new(bin)
        .args(["init", "--out"])
        .arg(&dir)
        .args(["--revoke", "2"])
        .output()
        .unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("systemctl reload xface-core / kill -HUP PID"),
        "{text}"
    );
}

/// The real binary: `kill -HUP` after `--revoke` and `--add-agent`; a broken file is logged
/// with its line and changes nothing; the core never dies of it.
#[cfg(unix)]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sighup_makes_the_real_binary_reload_its_token_file() {
    let fx = Fixture::new();
    let dir = fx.path("mission");
    mission(&dir, 2, &[]);
    let l = Layout::new(&dir);
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let log = std::fs::File::create(fx.path("core.log")).unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_xface-core"))
        .args(["--bind", &format!("127.0.0.1:{port}")])
        .arg("--data-dir")
        .arg(fx.path("data"))
        .arg("--scenario")
        .arg(fx.path("scenario.toml"))
        .arg("--token-file")
        .arg(l.tokens())
        .args(["--rate-per-s", "0"])
        .env_remove("XFACE_PRIOR")
        .env("RUST_LOG", "info")
        // The log goes to stdout.
        .stdout(log)
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Whatever happens, the child does not outlive the test.
    let mut child = KillOnDrop(child);
    let pid = child.0.id();
    let app = TestApp::remote(format!("127.0.0.1:{port}").parse().unwrap());
    let mut up = false;
    for _ in 0..200 {
        if let Ok(r) = app.http.get(app.url("/health")).send().await {
            if r.status() == 200 {
                up = true;
                break;
            }
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(up, "the core did not come up");
    let hup = || {
        let ok = Command::new("kill")
            .args(["-HUP", &pid.to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill -HUP {pid}");
    };
    let (t1, t2) = (token_of(&l, 1), token_of(&l, 2));
    assert_eq!(join(&app, &t1, 1).await, 200);
    assert_eq!(join(&app, &t2, 2).await, 200);

    provision::revoke(&dir, 2).unwrap();
    provision::add_agent(&dir, 3).unwrap();
    let t3 = token_of(&l, 3);
    hup();
    let mut revoked = false;
    for _ in 0..100 {
        if join(&app, &t2, 2).await == 401 {
            revoked = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(revoked, "agent 2 still accepted after SIGHUP");
    assert_eq!(join(&app, &t3, 3).await, 200);
    assert_eq!(join(&app, &t1, 1).await, 200);

    // A broken file: logged with file:line, the old tokens stay, the process lives.
    std::fs::write(l.tokens(), "1 sha256:nothex\n").unwrap();
    hup();
    let log_path = fx.path("core.log");
    let mut logged = String::new();
    for _ in 0..100 {
        logged = read(&log_path);
        if logged.contains("token reload failed") {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(
        logged.contains("token reload failed") && logged.contains("core/tokens:1:"),
        "{logged}"
    );
    assert!(logged.contains("token file reloaded"), "{logged}");
    assert_eq!(join(&app, &t3, 3).await, 200);
    assert!(child.0.try_wait().unwrap().is_none(), "the core died");
}

struct KillOnDrop(std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
