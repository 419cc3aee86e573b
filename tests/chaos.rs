//! The chaos run of `deploy/chaos.sh`, scaled down for CI (issue 12): a real `xface-core`
//! (HTTPS, tokens) and four real agents with 30 % injected loss on a short scenario D, while
//! the core is SIGKILLed and restarted twice, one agent is SIGKILLed and restarted on its
//! queue, and the journal's disk fails for two seconds (a file-size limit set with `prlimit`
//! on a core that ignores SIGXFSZ): the core answers 503 while it cannot write and recovers by
//! itself after. At the end every agent has exited 0 and every acknowledged scan is in the map
//! exactly once.
//!
//! Without `prlimit` (util-linux) the test says why and passes, unless
//! `XFACE_EXTERNAL=require`, which makes it a failure.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use xface_tests::disk_fault::{journal_bytes, limit_file_size};
use xface_tests::{
    Core, Kit, assert_acknowledged_match, external_program, free_port, missing_external,
    start_agent, summary, trained_model, wait_all, workspace_root,
};

const AGENTS: u32 = 4;

/// Scenario D, four responders and four mission hours (720 ticks).
fn short_d(dir: &Path) -> PathBuf {
    let d = std::fs::read_to_string(workspace_root().join("scenarios/eval/D.toml")).expect("D");
    assert!(
        d.contains("hours = 24.0") && d.contains("responder = 8"),
        "D.toml no longer has the lines this test shortens"
    );
    let short = d
        .replace("hours = 24.0", "hours = 4.0")
        .replace("responder = 8", &format!("responder = {AGENTS}"));
    let path = dir.join("D-short.toml");
    std::fs::write(&path, short).expect("write the scenario");
    path
}

#[test]
fn chaos_core_and_agent_kills_and_a_failing_disk_lose_no_acknowledged_scan() {
    if let Err(why) = external_program(None, "prlimit") {
        missing_external(&format!("prlimit is missing ({why}; install util-linux)"));
        return;
    }
    let Some(model) = trained_model() else {
        panic!(
            "no trained model: agent-client/models/default.xfm is missing (or set XFACE_TEST_MODEL)"
        );
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let scenario = short_d(dir.path());
    let kit = Kit::generate(&dir.path().join("kit"), AGENTS, &[]).expect("kit");
    let port = free_port();
    let data = dir.path().join("core");
    let start_core = || Core::start_kit_xfsz(port, &data, &scenario, 7, &model, &kit, &[]);
    let mut core = start_core();
    let dirs: Vec<(u32, PathBuf)> = (1..=AGENTS)
        .map(|id| (id, dir.path().join(format!("agent-{id}"))))
        .collect();
    let url = core.url();
    let start = |id: u32, d: &Path| {
        let mut args = kit.agent_args(id);
        args.extend(["--loss", "0.3", "--tick-ms", "15"].map(String::from));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        start_agent(&url, id, &scenario, 7, d, &args)
    };
    let mut agents: Vec<_> = dirs.iter().map(|(id, d)| start(*id, d)).collect();

    // The core dies mid-mission and comes back on the same data dir and port.
    std::thread::sleep(Duration::from_millis(1500));
    core.kill();
    std::thread::sleep(Duration::from_millis(700));
    core = start_core();

    // An agent dies and comes back on its report queue.
    std::thread::sleep(Duration::from_millis(800));
    let _ = agents[1].kill();
    let _ = agents[1].wait();
    std::thread::sleep(Duration::from_millis(700));
    agents[1] = start(2, &dirs[1].1);

    // The journal's disk fails for two seconds: 503 while it cannot write.
    std::thread::sleep(Duration::from_millis(800));
    limit_file_size(core.child.id(), Some(journal_bytes(&data)));
    let fault = Instant::now();
    let (mut samples, mut unavailable) = (0, 0);
    while fault.elapsed() < Duration::from_secs(2) {
        samples += 1;
        if core.status("/health") == Some(503) {
            unavailable += 1;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let failures = core.metric("xface_journal_failures_total");
    limit_file_size(core.child.id(), None);
    let lifted = Instant::now();
    while core.status("/health") != Some(200) {
        assert!(
            lifted.elapsed() < Duration::from_secs(10),
            "the core did not recover within 10 s of the disk's return"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let recovery = lifted.elapsed();
    assert!(
        unavailable > 0,
        "no 503 from /health in {samples} samples while the disk failed"
    );
    assert!(failures >= Some(1.0), "journal failures {failures:?}");
    assert!(
        core.metric("xface_store_recoveries_total") >= Some(1.0),
        "no in-process recovery counted"
    );
    eprintln!(
        "disk fault: {unavailable}/{samples} health samples 503, {failures:?} journal \
         failures, healthy {recovery:?} after the limit was lifted"
    );

    // The core dies once more.
    std::thread::sleep(Duration::from_millis(800));
    core.kill();
    std::thread::sleep(Duration::from_millis(500));
    core = start_core();

    let codes = wait_all(&mut agents, Duration::from_secs(45));
    assert_eq!(codes, vec![0; AGENTS as usize], "every agent finishes");
    let status = core.get("/status").expect("status");
    let coverage = core.get("/coverage").expect("coverage");
    assert_acknowledged_match(&status, &coverage, &dirs);
    let resumed = summary(&dirs[1].1);
    assert!(
        resumed["start_tick"].as_u64() > Some(0),
        "agent 2 did not resume: {resumed}"
    );
    assert!(
        status["sim_time_s"].as_f64() >= Some(4.0 * 3600.0),
        "{status}"
    );
}
