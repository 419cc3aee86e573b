//! Whole missions from outside: a real `xface-core` and real `xface-agent` processes on
//! loopback sockets with injected link loss, as missions run: HTTPS with a mission kit's
//! certificate, agents trusting its CA, writes authenticated by the kit's tokens.

use std::path::{Path, PathBuf};
use std::time::Duration;

use xface_agent::learner::{Dqn, DqnConfig};
use xface_agent::search::observation::ObsConfig;
use xface_protocol::model::params::DuelingSpec;
use xface_protocol::model::{ModelMeta, QuantModel};
use xface_tests::{
    Core, Kit, assert_acknowledged_match, free_port, start_agent, summary, trained_model, wait_all,
    workspace_root,
};

fn scenario_a() -> PathBuf {
    workspace_root().join("scenarios/eval/A.toml")
}

/// An untrained model of the live agent's shape (for tests that check plumbing, not skill).
fn random_model(dir: &Path) -> PathBuf {
    let spec = DuelingSpec {
        input: ObsConfig::default().input_len() as u32,
        trunk: vec![32],
        value_hidden: vec![],
        advantage_hidden: vec![],
        actions: 5,
    };
    let dqn = Dqn::new(DqnConfig::new(spec)).expect("learner");
    let model = QuantModel::f32(&dqn.export_params(), ModelMeta::default()).expect("model");
    let path = dir.join("random.xfm");
    std::fs::write(&path, model.to_bytes().expect("bytes")).expect("write model");
    path
}

#[test]
fn four_agents_with_20pc_loss_complete_scenario_a() {
    let Some(model) = trained_model() else {
        panic!(
            "no trained model: agent-client/models/default.xfm is missing (or set XFACE_TEST_MODEL)"
        );
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let kit = Kit::generate(&dir.path().join("kit"), 4, &[]).expect("kit");
    let core = Core::start_kit(
        free_port(),
        &dir.path().join("core"),
        &scenario_a(),
        7,
        &model,
        &kit,
        &[],
    );
    assert!(core.url().starts_with("https://"));
    let dirs: Vec<(u32, PathBuf)> = (1..=4)
        .map(|id| (id, dir.path().join(format!("agent-{id}"))))
        .collect();
    let mut agents: Vec<_> = dirs
        .iter()
        .map(|(id, d)| {
            let mut args = kit.agent_args(*id);
            args.extend(["--loss", "0.2", "--tick-ms", "5"].map(String::from));
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            start_agent(&core.url(), *id, &scenario_a(), 7, d, &args)
        })
        .collect();
    let codes = wait_all(&mut agents, Duration::from_secs(100));
    assert_eq!(codes, vec![0, 0, 0, 0]);
    let status = core.get("/status").expect("status");
    assert_eq!(status["agents"].as_array().map(Vec::len), Some(4));
    assert!(
        status["rounds"].as_u64() >= Some(1),
        "no round closed: {status}"
    );
    assert!(status["coverage_ratio"].as_f64() >= Some(0.9), "{status}");
    assert!(
        status["confirmed_survivors"].as_u64() >= Some(12),
        "{status}"
    );
    let coverage = core.get("/coverage").expect("coverage");
    assert_acknowledged_match(&status, &coverage, &dirs);
    for (id, d) in &dirs {
        assert_eq!(
            summary(d)["model_version"],
            status["model_version"],
            "agent {id} did not end on the newest global model"
        );
    }
}

#[test]
fn core_and_agent_restarts_lose_nothing_acknowledged() {
    let dir = tempfile::tempdir().expect("tempdir");
    let model = random_model(dir.path());
    let port = free_port();
    let core_dir = dir.path().join("core");
    let kit = Kit::generate(&dir.path().join("kit"), 2, &[]).expect("kit");
    let mut core = Core::start_kit(port, &core_dir, &scenario_a(), 3, &model, &kit, &[]);
    let dirs: Vec<(u32, PathBuf)> = (1..=2)
        .map(|id| (id, dir.path().join(format!("agent-{id}"))))
        .collect();
    let args = |id: u32| {
        let mut a = kit.agent_args(id);
        a.extend(["--loss", "0.1", "--tick-ms", "8", "--sync-every", "100"].map(String::from));
        a
    };
    let start = |core: &Core, id: u32, d: &Path| {
        let a = args(id);
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        start_agent(&core.url(), id, &scenario_a(), 3, d, &a)
    };
    let mut agents: Vec<_> = dirs.iter().map(|(id, d)| start(&core, *id, d)).collect();
    std::thread::sleep(Duration::from_millis(2500));
    // The core dies mid-mission; the agents keep searching and queue their reports.
    core.kill();
    std::thread::sleep(Duration::from_millis(1000));
    // Agent 2 dies too and is restarted on its queue.
    let _ = agents[1].kill();
    let _ = agents[1].wait();
    core = Core::start_kit(port, &core_dir, &scenario_a(), 3, &model, &kit, &[]);
    agents[1] = start(&core, 2, &dirs[1].1);
    let codes = wait_all(&mut agents, Duration::from_secs(100));
    assert_eq!(codes, vec![0, 0]);
    let status = core.get("/status").expect("status");
    let coverage = core.get("/coverage").expect("coverage");
    assert_acknowledged_match(&status, &coverage, &dirs);
    let resumed = summary(&dirs[1].1);
    assert!(
        resumed["start_tick"].as_u64() > Some(0),
        "agent 2 did not resume: {resumed}"
    );
    assert!(status["sim_time_s"].as_f64() >= Some(21_000.0), "{status}");
}
