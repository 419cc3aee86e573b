//! `xface-eval` from outside: the JSON contract, determinism, and clean errors.

use std::process::Command;

use serde_json::Value;
use xface_tests::{binary, workspace_root};

fn eval(args: &[&str]) -> std::process::Output {
    Command::new(binary("xface-lab", "xface-eval"))
        .current_dir(workspace_root())
        .args(args)
        .output()
        .expect("run xface-eval")
}

#[test]
fn json_follows_the_contract_and_is_deterministic() {
    let args = [
        "--scenario",
        "scenarios/eval/A.toml",
        "--policy",
        "greedy",
        "--runs",
        "6",
        "--seed",
        "7",
        "--json",
    ];
    let first = eval(&args);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let mut a: Value = serde_json::from_slice(&first.stdout).expect("one JSON object");
    for key in [
        "scenario",
        "policy",
        "runs",
        "survivors_total",
        "agent_steps",
        "wall_s",
    ] {
        assert!(a.get(key).is_some(), "missing {key}");
    }
    for key in [
        "audc",
        "audc_2h",
        "ttfd_h",
        "t90_h",
        "survivors_found",
        "false_confirmations",
        "coverage",
    ] {
        assert!(a[key]["mean"].is_number(), "{key}.mean");
        assert!(a[key]["ci95"].is_number(), "{key}.ci95");
    }
    assert_eq!(a["scenario"], "A");
    assert_eq!(a["policy"], "greedy");
    assert_eq!(a["run_count"], 6);
    let runs = a["runs"].as_array().expect("runs: one record per run");
    assert_eq!(runs.len(), 6);
    for r in runs {
        for key in [
            "seed",
            "audc_2h",
            "ttfd_h",
            "t90_h",
            "survivors_found",
            "false_confirmations",
        ] {
            assert!(r[key].is_number(), "runs[].{key}");
        }
    }
    let mean = runs
        .iter()
        .map(|r| r["audc_2h"].as_f64().unwrap())
        .sum::<f64>()
        / 6.0;
    assert!((mean - a["audc_2h"]["mean"].as_f64().unwrap()).abs() < 1e-9);
    let mut b: Value = serde_json::from_slice(&eval(&args).stdout).expect("json");
    a.as_object_mut().map(|o| o.remove("wall_s"));
    b.as_object_mut().map(|o| o.remove("wall_s"));
    assert_eq!(a, b, "same seed, same numbers");
}

#[test]
fn bad_input_gives_a_one_line_error_and_nonzero_exit() {
    let dir = std::env::temp_dir().join(format!("xface-eval-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.toml");
    let a = std::fs::read_to_string(workspace_root().join("scenarios/eval/A.toml")).unwrap();
    std::fs::write(&bad, a.replace("scan_range = 3", "scan_rnage = 3")).unwrap();
    let bad = bad.to_str().unwrap();
    let cases: [(&[&str], &str); 4] = [
        (
            &["--scenario", "scenarios/eval/A.toml", "--policy", "oracle"],
            "unknown policy",
        ),
        (
            &["--scenario", "nope.toml", "--policy", "greedy"],
            "nope.toml",
        ),
        (&["--scenario", bad, "--policy", "greedy"], "scan_rnage"),
        (
            &[
                "--scenario",
                "scenarios/eval/A.toml",
                "--policy",
                "greedy",
                "--runs",
                "x",
            ],
            "--runs",
        ),
    ];
    for (args, needle) in cases {
        let out = eval(args);
        assert!(!out.status.success(), "{args:?} should fail");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    let out = eval(&["--scenario", bad, "--policy", "greedy"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains(":12:"), "names the line: {err}");
}

/// `--judge`: a live mission's confirmed cells against the world of its file and seed.
#[test]
fn judge_counts_true_and_false_confirmations_from_the_world() {
    use std::io::Write;
    let judge = |confirmed: Vec<bool>| {
        let mut child = Command::new(binary("xface-lab", "xface-eval"))
            .current_dir(workspace_root())
            .args([
                "--judge",
                "-",
                "--scenario",
                "scenarios/eval/A.toml",
                "--seed",
                "7",
            ])
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("run xface-eval --judge");
        let body = serde_json::json!({ "confirmed": confirmed }).to_string();
        child
            .stdin
            .take()
            .unwrap()
            .write_all(body.as_bytes())
            .unwrap();
        child.wait_with_output().unwrap()
    };
    let none: Value = serde_json::from_slice(&judge(vec![false; 100]).stdout).expect("json");
    assert_eq!(none["confirmed"], 0);
    assert_eq!(none["survivors"], 15);
    let all: Value = serde_json::from_slice(&judge(vec![true; 100]).stdout).expect("json");
    assert_eq!(
        (all["confirmed"].clone(), all["true_confirmations"].clone()),
        (100.into(), 15.into())
    );
    assert_eq!(all["false_confirmations"], 85);
    let wrong = judge(vec![true; 7]);
    assert!(!wrong.status.success());
    assert!(String::from_utf8_lossy(&wrong.stderr).contains("100"));
}
