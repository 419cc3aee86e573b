//! `xface-eval`: evaluates search policies on scenario files over seeded runs.
//!
//! `xface-eval --scenario FILE --policy NAME --runs N [--seed S] [--json]`; `--scenario` and
//! `--policy` also take comma-separated lists (or repeat) to print one comparison table.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Parser;
use indicatif::{ProgressBar, ProgressStyle};
use xface_lab::eval;

#[derive(Debug, Parser)]
#[command(
    name = "xface-eval",
    version,
    about = "Evaluate X-FACE search policies on scenario files"
)]
struct Args {
    /// Scenario file(s) (TOML); comma-separated or repeated.
    #[arg(long, required = true, value_delimiter = ',')]
    scenario: Vec<PathBuf>,
    /// Policy name(s): random-walk, sweep, greedy, assigned, adaptive, greedy-truth,
    /// greedy-revealed, teams-*, ddqn:PATH; comma-separated or repeated. A policy that reads
    /// the belief (adaptive, ddqn:, teams-*) takes its own belief settings in brackets,
    /// layered over --belief: `adaptive[prior_pull=2,adapt_mask=255]`.
    #[arg(long, required_unless_present = "judge")]
    policy: Vec<String>,
    /// Missions per scenario and policy.
    #[arg(long, default_value_t = 30)]
    runs: usize,
    /// Base seed; run k uses a seed derived from it.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print JSON: one object for one scenario and policy, else one object per line.
    #[arg(long)]
    json: bool,
    /// Run k uses mission seed `seed + k` (as `xface-core --seed`), instead of a seed derived
    /// from the base seed; for seed-by-seed comparison with live missions.
    #[arg(long)]
    consecutive_seeds: bool,
    /// Survivor prior of the belief (`adaptive`, `ddqn:`): a prior model file, or `none` for
    /// the uniform prior; default the shipped `agent-client/models/prior.xfm`.
    #[arg(long)]
    prior: Option<String>,
    /// Belief tunables as `KEY=VALUE,...` (fields of `protocol::belief::BeliefConfig`, e.g.
    /// `prior_pull=2,adapt_mask=255`); default the shipped settings.
    #[arg(long)]
    belief: Option<String>,
    /// Also write Fig. 4-style bar charts (one per metric, 95 % CI bars) into this folder.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Compare every policy's `audc_2h` with this one's (one of the --policy values, as the
    /// table names it, e.g. `adaptive` or `ddqn:default`), run by run on the same missions:
    /// the mean difference with its 95 % CI (the JSON's `paired`).
    #[arg(long)]
    paired: Option<String>,
    /// Judge a live mission instead: read the core's `/coverage` JSON from this file (`-`:
    /// standard input) and print, as one JSON object, how many of its confirmed cells hold a
    /// survivor in the world of `--scenario` (one file) and `--seed` (the mission's seed).
    #[arg(long, value_name = "COVERAGE_JSON")]
    judge: Option<PathBuf>,
}

/// `--judge`: the live mission's confirmations against the simulated world's truth.
fn judge(args: &Args, from: &std::path::Path) -> Result<()> {
    let [scenario] = args.scenario.as_slice() else {
        bail!("--judge takes one --scenario, the mission's");
    };
    let text = if from.as_os_str() == "-" {
        std::io::read_to_string(std::io::stdin()).context("--judge: reading standard input")?
    } else {
        std::fs::read_to_string(from).with_context(|| format!("--judge: {}", from.display()))?
    };
    // The `confirmed` array of the core's /coverage; any other field is ignored, a wrong type
    // is an error (never read as "not confirmed").
    #[derive(serde::Deserialize)]
    struct Coverage {
        confirmed: Vec<bool>,
    }
    let Coverage { confirmed } = serde_json::from_str(&text)
        .context("--judge: not the core's /coverage JSON (a `confirmed` array of booleans)")?;
    let j = eval::judge(scenario, args.seed, &confirmed)?;
    println!("{}", serde_json::to_string(&j)?);
    Ok(())
}

fn main() {
    if let Err(e) = run() {
        eprintln!(
            "xface-eval: {}",
            xface_protocol::errors::one_line(e.as_ref())
        );
        std::process::exit(1);
    }
}

fn run() -> Result<()> {
    let args = Args::parse();
    if let Some(from) = &args.judge {
        return judge(&args, from);
    }
    if args.runs == 0 {
        bail!("--runs must be at least 1");
    }
    // Parse and load every policy before any work, so a bad name or model fails at once.
    let prior = xface_agent::shipped_prior::from_flag(args.prior.as_deref())?;
    let specs: Vec<(eval::LoadedPolicy, String)> = args
        .policy
        .iter()
        .flat_map(|p| eval::split_policies(p))
        .map(|p| eval::load_policy_arg(&p, &prior, args.belief.as_deref()))
        .collect::<Result<_, _>>()?;
    let total = (args.runs * specs.len() * args.scenario.len()) as u64;
    let bar = ProgressBar::new(total).with_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} runs, eta {eta}")
            .context("progress style")?
            .progress_chars("=> "),
    );
    let mut reports = Vec::new();
    for path in &args.scenario {
        for (spec, name) in &specs {
            let plan = if args.consecutive_seeds {
                eval::SeedPlan::Consecutive
            } else {
                eval::SeedPlan::Derived
            };
            let r = eval::evaluate(path, spec, name, args.runs, args.seed, plan, &|| bar.inc(1))?;
            reports.push(r);
        }
    }
    bar.finish_and_clear();
    if let Some(baseline) = &args.paired {
        eval::pair(&mut reports, baseline)?;
    }
    if let Some(dir) = &args.plot {
        for path in eval::plot(&reports, dir)? {
            eprintln!("plot: {}", path.display());
        }
    }
    let mut out = std::io::stdout().lock();
    if args.json {
        if let [one] = reports.as_slice() {
            writeln!(out, "{}", serde_json::to_string(one)?)?;
        } else {
            for r in &reports {
                writeln!(out, "{}", serde_json::to_string(r)?)?;
            }
        }
    } else {
        write!(out, "{}", eval::table(&reports))?;
        let wall: f64 = reports.iter().map(|r| r.wall_s).sum();
        writeln!(
            out,
            "(mean ± 95 % CI half-width over runs; seed {}; {:.1} s)",
            args.seed, wall
        )?;
    }
    Ok(())
}
