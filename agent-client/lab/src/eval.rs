//! Offline evaluation of search policies over seeded missions (`xface-eval`).
//!
//! Runs are independent missions with seeds derived from one base seed, run in parallel on
//! all cores; each run's result depends only on its seed, so a report is identical however
//! many threads ran it (apart from `wall_s`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;
use statrs::distribution::{ContinuousCDF, StudentsT};
use std::sync::Arc;
use thiserror::Error;

use xface_protocol::picture::belief::{BeliefConfig, PriorModel};
use xface_protocol::scenario::ScenarioError;
use xface_protocol::seed;
use xface_scenarios::episode;
use xface_scenarios::metrics::Metrics;
use xface_scenarios::policy::multi_team::{self, Sharing};
use xface_scenarios::policy::{self, Greedy, Policy, Teams};
use xface_scenarios::truth::WorldFile;

use xface_agent::search::ddqn_policy::{DdqnPolicy, ModelLoadError};

/// Why an evaluation could not run.
#[derive(Debug, Error)]
pub enum EvalError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(
        "unknown policy `{0}` (expected random-walk, sweep, greedy, assigned, adaptive, greedy-truth, greedy-revealed, teams-* or ddqn:PATH)"
    )]
    UnknownPolicy(String),
    #[error(transparent)]
    Model(#[from] ModelLoadError),
    #[error("scenario {file}: run {run} (seed {seed}): {reason}")]
    Run {
        file: String,
        run: usize,
        seed: u64,
        reason: String,
    },
    #[error("--runs must be at least 1")]
    NoRuns,
    #[error("--belief: {0}")]
    Belief(String),
    #[error("--paired {0}: not among the --policy values")]
    UnknownBaseline(String),
    #[error("--judge: {0}")]
    Judge(String),
}

/// Belief tunables from `KEY=VALUE,...` layers (the fields of [`BeliefConfig`], e.g.
/// `prior_pull=2,adapt_mask=255`; others keep their defaults), a later layer's key replacing
/// an earlier one's (`--belief`, then a policy's own `[...]`).
pub fn parse_belief_layers(layers: &[&str]) -> Result<BeliefConfig, EvalError> {
    let mut pairs: Vec<(String, String)> = Vec::new();
    for layer in layers {
        for item in layer.split(',').map(str::trim).filter(|i| !i.is_empty()) {
            let (key, value) = item
                .split_once('=')
                .ok_or_else(|| EvalError::Belief(format!("`{item}` is not KEY=VALUE")))?;
            let key = key.trim().to_owned();
            match pairs.iter_mut().find(|(k, _)| *k == key) {
                Some(p) => p.1 = value.trim().to_owned(),
                None => pairs.push((key, value.trim().to_owned())),
            }
        }
    }
    let doc: String = pairs.iter().map(|(k, v)| format!("{k} = {v}\n")).collect();
    toml::from_str(&doc).map_err(|e| EvalError::Belief(e.message().trim().to_string()))
}

/// Splits a `--policy` list at the commas outside brackets: `adaptive[prior_pull=2,
/// adapt_mask=255],greedy` is two policies.
pub fn split_policies(s: &str) -> Vec<String> {
    let (mut out, mut cur, mut depth) = (Vec::new(), String::new(), 0i32);
    for ch in s.chars() {
        match ch {
            '[' => depth += 1,
            ']' => depth -= 1,
            ',' if depth <= 0 => {
                out.push(std::mem::take(&mut cur).trim().to_owned());
                continue;
            }
            _ => {}
        }
        cur.push(ch);
    }
    out.push(cur.trim().to_owned());
    out.retain(|p| !p.is_empty());
    out
}

/// A `--policy` value split into the policy and its own belief settings: `NAME[KEY=VALUE,...]`
/// (e.g. `adaptive[prior_pull=2]`, `ddqn:default[confirm=...]`); `None` without brackets.
pub fn split_settings(s: &str) -> Result<(&str, Option<&str>), EvalError> {
    let s = s.trim();
    match s.find('[') {
        None => Ok((s, None)),
        Some(open) if s.ends_with(']') => Ok((&s[..open], Some(&s[open + 1..s.len() - 1]))),
        Some(_) => Err(EvalError::Belief(format!(
            "`{s}`: settings go in brackets at the end, as adaptive[prior_pull=2]"
        ))),
    }
}

/// A `--policy` value loaded: `NAME` or `NAME[KEY=VALUE,...]`, the settings layered over
/// `global` (`--belief`). Returns the policy and the name its reports carry (the value as
/// given, settings included, so two settings of one policy stay apart).
pub fn load_policy_arg(
    arg: &str,
    prior: &Arc<PriorModel>,
    global: Option<&str>,
) -> Result<(LoadedPolicy, String), EvalError> {
    let (name, own) = split_settings(arg)?;
    let layers: Vec<&str> = global.into_iter().chain(own).collect();
    let belief = parse_belief_layers(&layers)?;
    let loaded = PolicySpec::parse(name)?.load(prior, belief)?;
    let label = match own {
        Some(own) => format!("{}[{}]", loaded.name(), own),
        None => loaded.name(),
    };
    Ok((loaded, label))
}

/// A parsed `--policy` value.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PolicySpec {
    Baseline(String),
    Ddqn(PathBuf),
}

/// A policy ready to be instantiated per run (a model is loaded once).
#[derive(Clone, Debug)]
pub enum LoadedPolicy {
    Baseline(String),
    /// The shipped belief with greedy planning in the core's sectors, on this prior.
    Adaptive(Arc<PriorModel>, BeliefConfig),
    /// Two teams' cores (`teams-*`) on the shipped belief with this prior.
    Teams(Sharing, Arc<PriorModel>, BeliefConfig),
    Ddqn(Box<DdqnPolicy>),
}

impl LoadedPolicy {
    pub fn instantiate(&self) -> Box<dyn Policy> {
        match self {
            LoadedPolicy::Baseline(n) => {
                policy::baseline(n).unwrap_or_else(|| Box::new(policy::Greedy::anywhere()))
            }
            LoadedPolicy::Adaptive(prior, config) => {
                Box::new(Greedy::adaptive(prior.clone(), *config))
            }
            LoadedPolicy::Teams(sharing, prior, config) => {
                Box::new(Teams::new(*sharing, prior.clone(), *config))
            }
            LoadedPolicy::Ddqn(p) => Box::new((**p).clone()),
        }
    }

    pub fn name(&self) -> String {
        match self {
            LoadedPolicy::Baseline(n) => n.clone(),
            LoadedPolicy::Adaptive(..) => "adaptive".into(),
            LoadedPolicy::Teams(sharing, ..) => sharing.name().into(),
            LoadedPolicy::Ddqn(p) => p.name(),
        }
    }
}

impl PolicySpec {
    pub fn parse(s: &str) -> Result<Self, EvalError> {
        if let Some(path) = s.strip_prefix("ddqn:") {
            return Ok(PolicySpec::Ddqn(PathBuf::from(path)));
        }
        if policy::BASELINES.contains(&s) {
            Ok(PolicySpec::Baseline(s.to_string()))
        } else {
            Err(EvalError::UnknownPolicy(s.to_string()))
        }
    }

    pub fn name(&self) -> String {
        match self {
            PolicySpec::Baseline(n) => n.clone(),
            PolicySpec::Ddqn(p) => format!("ddqn:{}", p.display()),
        }
    }

    /// Loads what the policy needs (a model file for `ddqn:`), once; `prior` and `belief` are
    /// the survivor prior and tunables of the belief (`adaptive`, `ddqn:`).
    pub fn load(
        &self,
        prior: &Arc<PriorModel>,
        belief: BeliefConfig,
    ) -> Result<LoadedPolicy, EvalError> {
        match self {
            PolicySpec::Baseline(n) if n == "adaptive" => {
                Ok(LoadedPolicy::Adaptive(prior.clone(), belief))
            }
            PolicySpec::Baseline(n) => {
                if let Some(sharing) = multi_team::sharing_of(n) {
                    return Ok(LoadedPolicy::Teams(sharing, prior.clone(), belief));
                }
                policy::baseline(n).ok_or_else(|| EvalError::UnknownPolicy(n.clone()))?;
                Ok(LoadedPolicy::Baseline(n.clone()))
            }
            PolicySpec::Ddqn(path) => Ok(LoadedPolicy::Ddqn(Box::new(
                DdqnPolicy::load(path)?.with_belief(prior.clone(), belief),
            ))),
        }
    }
}

/// A live mission's confirmations judged against the simulated world's truth (the core never
/// knows which are true; the world does). `xface-eval --judge`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Judgement {
    /// Cells the core confirmed.
    pub confirmed: usize,
    /// Of those, the cells that hold a survivor.
    pub true_confirmations: usize,
    pub false_confirmations: usize,
    /// Survivors placed in the world.
    pub survivors: usize,
}

/// Judges `confirmed` (row-major, the core's `/coverage` `confirmed`) against the world that
/// scenario file `path` and mission `seed` give (as `xface-agent --seed` builds its sensor).
pub fn judge(path: &Path, seed: u64, confirmed: &[bool]) -> Result<Judgement, EvalError> {
    let file = WorldFile::load(path)?;
    let (scenario, truth) = file.resolve_seeded(seed);
    let world =
        xface_scenarios::World::with_truth(scenario, truth, seed).map_err(|e| EvalError::Run {
            file: path.display().to_string(),
            run: 0,
            seed,
            reason: e.to_string(),
        })?;
    let cells = world.map().dims.cells();
    if confirmed.len() != cells {
        return Err(EvalError::Judge(format!(
            "the coverage has {} cells, {} has {cells}",
            confirmed.len(),
            path.display()
        )));
    }
    let truth = world.truth();
    let true_confirmations = (0..cells)
        .filter(|&i| confirmed[i] && truth.has_survivor(i))
        .count();
    let all = confirmed.iter().filter(|&&c| c).count();
    Ok(Judgement {
        confirmed: all,
        true_confirmations,
        false_confirmations: all - true_confirmations,
        survivors: truth.count(),
    })
}

/// Mean and 95 % confidence half-width over runs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Stat {
    pub mean: f64,
    /// Half-width of the 95 % confidence interval of the mean (Student t); 0 for one run.
    pub ci95: f64,
}

impl Stat {
    pub fn of(values: &[f64]) -> Stat {
        let n = values.len();
        if n == 0 {
            return Stat {
                mean: 0.0,
                ci95: 0.0,
            };
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        if n < 2 {
            return Stat { mean, ci95: 0.0 };
        }
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let t = StudentsT::new(0.0, 1.0, (n - 1) as f64)
            .map(|d| d.inverse_cdf(0.975))
            .unwrap_or(1.96);
        Stat {
            mean,
            ci95: t * (var / n as f64).sqrt(),
        }
    }

    /// The interval `[mean - ci95, mean + ci95]`.
    pub fn interval(&self) -> (f64, f64) {
        (self.mean - self.ci95, self.mean + self.ci95)
    }
}

/// One run of a report: what outside checks pair run by run (the same `seed` is the same
/// mission under every policy).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunRecord {
    /// The mission seed of this run.
    pub seed: u64,
    pub audc_2h: f64,
    pub ttfd_h: f64,
    pub t90_h: f64,
    pub survivors_found: u32,
    /// Cells confirmed where nobody was, over the whole mission.
    pub false_confirmations: u32,
}

/// The `xface-eval --json` object (the documented contract, extended).
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub scenario: String,
    pub scenario_file: String,
    pub policy: String,
    /// Number of runs (`runs` is the list of them).
    pub run_count: usize,
    /// Each run, in run order.
    pub runs: Vec<RunRecord>,
    pub seed: u64,
    pub audc: Stat,
    pub audc_2h: Stat,
    pub ttfd_h: Stat,
    /// Runs with no confirmation, whose `ttfd_h` counts the mission length.
    pub ttfd_censored: usize,
    pub t90_h: Stat,
    pub survivors_found: Stat,
    pub false_confirmations: Stat,
    /// Mean survivors placed per run (constant for evaluation scenarios).
    pub survivors_total: f64,
    pub coverage: Stat,
    /// Decisions taken by all agents over all runs.
    pub agent_steps: u64,
    pub wall_s: f64,
    /// With `--paired BASELINE`: this policy's `audc_2h` against the baseline's on the same
    /// missions.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paired: Option<Paired>,
}

/// A policy's `audc_2h` against a baseline's, run by run. Run `k` of a scenario file has the
/// same mission seed (the same world, survivors and sensor draws up to the policy's first
/// different choice) under every policy, so the difference of each pair is free of the
/// spread between worlds, and its interval is much narrower than the two means' intervals.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Paired {
    pub baseline: String,
    /// Policy minus baseline, mean over the runs and its 95 % CI half-width.
    pub diff: Stat,
    /// The policy's mean over the baseline's.
    pub ratio: f64,
}

/// Fills every report's [`Report::paired`] against the report of policy `baseline` (its name
/// in the reports, or as the table shortens it) on the same scenario file (the baseline's
/// own included: a difference of zero).
pub fn pair(reports: &mut [Report], baseline: &str) -> Result<(), EvalError> {
    let names = display_names(reports);
    let is_baseline = |r: &Report| r.policy == baseline || names[&r.policy] == baseline;
    if !reports.iter().any(is_baseline) {
        return Err(EvalError::UnknownBaseline(baseline.to_owned()));
    }
    let bases: Vec<(String, Vec<f64>, f64)> = reports
        .iter()
        .filter(|r| is_baseline(r))
        .map(|r| {
            (
                r.scenario_file.clone(),
                r.runs.iter().map(|x| x.audc_2h).collect::<Vec<_>>(),
                r.audc_2h.mean,
            )
        })
        .collect();
    for r in reports.iter_mut() {
        let Some((_, base, base_mean)) = bases.iter().find(|(f, ..)| *f == r.scenario_file) else {
            continue;
        };
        let diffs: Vec<f64> = r
            .runs
            .iter()
            .zip(base)
            .map(|(a, b)| a.audc_2h - b)
            .collect();
        r.paired = Some(Paired {
            baseline: baseline.to_owned(),
            diff: Stat::of(&diffs),
            ratio: if *base_mean > 0.0 {
                r.audc_2h.mean / base_mean
            } else {
                f64::NAN
            },
        });
    }
    Ok(())
}

impl Report {
    fn from_runs(
        scenario: String,
        scenario_file: String,
        policy: String,
        seed: u64,
        runs: &[(u64, Metrics)],
        wall_s: f64,
    ) -> Report {
        let records = runs
            .iter()
            .map(|(s, m)| RunRecord {
                seed: *s,
                audc_2h: m.audc_2h,
                ttfd_h: m.ttfd_h,
                t90_h: m.t90_h,
                survivors_found: m.survivors_found,
                false_confirmations: m.false_confirmations,
            })
            .collect();
        let runs: Vec<Metrics> = runs.iter().map(|(_, m)| *m).collect();
        let col = |f: fn(&Metrics) -> f64| Stat::of(&runs.iter().map(f).collect::<Vec<_>>());
        Report {
            scenario,
            scenario_file,
            policy,
            run_count: runs.len(),
            runs: records,
            seed,
            audc: col(|m| m.audc),
            audc_2h: col(|m| m.audc_2h),
            ttfd_h: col(|m| m.ttfd_h),
            ttfd_censored: runs.iter().filter(|m| m.ttfd_censored).count(),
            t90_h: col(|m| m.t90_h),
            survivors_found: col(|m| f64::from(m.survivors_found)),
            false_confirmations: col(|m| f64::from(m.false_confirmations)),
            survivors_total: col(|m| f64::from(m.survivors_total)).mean,
            coverage: col(|m| m.coverage),
            agent_steps: runs.iter().map(|m| m.agent_steps).sum(),
            wall_s,
            paired: None,
        }
    }
}

/// How run seeds follow from the base seed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SeedPlan {
    /// Run k uses `seed::derive(seed, k)`: unrelated seeds (the default).
    #[default]
    Derived,
    /// Run k uses `seed + k`, the mission seed as given to `xface-core --seed` and
    /// `xface-agent --seed`, to compare with live missions seed by seed.
    Consecutive,
}

/// The mission seed of run `k` under base seed `seed`.
pub fn run_seed(seed: u64, k: usize) -> u64 {
    seed::derive(seed, k as u64)
}

impl SeedPlan {
    pub fn seed(self, base: u64, k: usize) -> u64 {
        match self {
            SeedPlan::Derived => run_seed(base, k),
            SeedPlan::Consecutive => base.wrapping_add(k as u64),
        }
    }
}

/// Evaluates `spec` on the scenario file at `path` over `runs` seeded missions, the report
/// naming the policy `name` (as [`load_policy_arg`] labels it), calling `progress` after each
/// finished run (from worker threads).
pub fn evaluate(
    path: &Path,
    spec: &LoadedPolicy,
    name: &str,
    runs: usize,
    seed: u64,
    plan: SeedPlan,
    progress: &(dyn Fn() + Sync),
) -> Result<Report, EvalError> {
    let file = WorldFile::load(path)?;
    evaluate_file(
        &file,
        &path.display().to_string(),
        spec,
        name,
        runs,
        seed,
        plan,
        progress,
    )
}

/// [`evaluate`] on a scenario file already read (`label` is its `scenario_file`): what the
/// Python package runs on the embedded evaluation scenarios.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_file(
    file: &WorldFile,
    label: &str,
    spec: &LoadedPolicy,
    name: &str,
    runs: usize,
    seed: u64,
    plan: SeedPlan,
    progress: &(dyn Fn() + Sync),
) -> Result<Report, EvalError> {
    if runs == 0 {
        return Err(EvalError::NoRuns);
    }
    let name = name.to_owned();
    let started = Instant::now();
    let results: Result<Vec<(u64, Metrics)>, EvalError> = (0..runs)
        .into_par_iter()
        .map(|k| {
            let s = plan.seed(seed, k);
            let (scenario, truth) = file.resolve_seeded(s);
            let mut policy = spec.instantiate();
            let m = episode::run_with_truth(&scenario, truth, s, policy.as_mut()).map_err(|e| {
                EvalError::Run {
                    file: label.to_owned(),
                    run: k,
                    seed: s,
                    reason: e.to_string(),
                }
            })?;
            progress();
            Ok((s, m))
        })
        .collect();
    let results = results?;
    Ok(Report::from_runs(
        file.scenario.name.clone(),
        label.to_owned(),
        name,
        seed,
        &results,
        started.elapsed().as_secs_f64(),
    ))
}

/// Writes the paper's Fig. 4-style charts for `reports` into `dir`: one bar per policy and
/// scenario with 95 % CI bars, for `audc`, `audc_2h`, `ttfd_h`, `t90_h` and `survivors_found`.
pub fn plot(reports: &[Report], dir: &Path) -> Result<Vec<PathBuf>, crate::plot::PlotError> {
    type Pick = fn(&Report) -> Stat;
    let metrics: [(&str, &str, Pick); 5] = [
        ("AUDC per scenario", "audc", |r| r.audc),
        ("AUDC over the first 2 h", "audc_2h", |r| r.audc_2h),
        ("Time to first discovery (h)", "ttfd_h", |r| r.ttfd_h),
        ("Time to 90 % of survivors (h)", "t90_h", |r| r.t90_h),
        ("Survivors found", "survivors_found", |r| r.survivors_found),
    ];
    metrics
        .iter()
        .map(|(title, stem, pick)| {
            let bars: Vec<crate::plot::Bar> = reports
                .iter()
                .map(|r| crate::plot::Bar {
                    scenario: r.scenario.clone(),
                    policy: short_policy_name(&r.policy),
                    mean: pick(r).mean,
                    ci95: pick(r).ci95,
                })
                .collect();
            crate::plot::comparison_bars(title, stem, &bars, dir)
        })
        .collect()
}

/// How the table names each policy of `reports`: [`short_policy_name`], or the full name
/// where two policies would share a short one (two models both called `model.xfm`).
fn display_names(reports: &[Report]) -> std::collections::HashMap<String, String> {
    let mut by_short: std::collections::HashMap<String, Vec<&str>> = Default::default();
    for r in reports {
        let users = by_short.entry(short_policy_name(&r.policy)).or_default();
        if !users.contains(&r.policy.as_str()) {
            users.push(&r.policy);
        }
    }
    by_short
        .into_iter()
        .flat_map(|(short, users)| {
            let unique = users.len() == 1;
            users.into_iter().map(move |full| {
                let name = if unique {
                    short.clone()
                } else {
                    full.to_owned()
                };
                (full.to_owned(), name)
            })
        })
        .collect()
}

/// `ddqn:path/to/default.xfm` -> `ddqn:default`, for legends (settings in brackets kept).
fn short_policy_name(name: &str) -> String {
    if let Ok((base, Some(own))) = split_settings(name) {
        return format!("{}[{own}]", short_policy_name(base));
    }
    match name.strip_prefix("ddqn:") {
        Some(path) => {
            let stem = Path::new(path)
                .file_stem()
                .map_or_else(|| path.to_string(), |s| s.to_string_lossy().into_owned());
            format!("ddqn:{stem}")
        }
        None => name.to_string(),
    }
}

/// A readable comparison table of reports.
pub fn table(reports: &[Report]) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let names = display_names(reports);
    // Names with settings (`adaptive[prior_pull=2]`) widen the column rather than shift it.
    let pw = names.values().map(String::len).max().unwrap_or(0).max(16);
    let _ = writeln!(
        out,
        "{:<9} {:<pw$} {:>5} {:>15} {:>15} {:>15} {:>15} {:>15} {:>13} {:>15}",
        "scenario",
        "policy",
        "runs",
        "audc",
        "audc_2h",
        "ttfd_h",
        "t90_h",
        "found",
        "false conf",
        "coverage"
    );
    let cell = |s: &Stat, prec: usize| format!("{:.p$} ±{:.p$}", s.mean, s.ci95, p = prec);
    for r in reports {
        let found = format!(
            "{:.1}/{:.0} ±{:.1}",
            r.survivors_found.mean, r.survivors_total, r.survivors_found.ci95
        );
        let _ = writeln!(
            out,
            "{:<9} {:<pw$} {:>5} {:>15} {:>15} {:>15} {:>15} {:>15} {:>13} {:>15}",
            r.scenario,
            names[&r.policy],
            r.run_count,
            cell(&r.audc, 3),
            cell(&r.audc_2h, 3),
            cell(&r.ttfd_h, 2),
            cell(&r.t90_h, 2),
            found,
            cell(&r.false_confirmations, 2),
            cell(&r.coverage, 3),
        );
    }
    let paired: Vec<(&Report, &Paired)> = reports
        .iter()
        .filter_map(|r| r.paired.as_ref().map(|p| (r, p)))
        .filter(|(r, p)| r.policy != p.baseline && names[&r.policy] != p.baseline)
        .collect();
    if let Some((_, first)) = paired.first() {
        let _ = writeln!(
            out,
            "\naudc_2h against {} on the same missions (policy - baseline, mean ±95 % CI; ratio of means):",
            first.baseline
        );
        for (r, p) in paired {
            let _ = writeln!(
                out,
                "{:<9} {:<16} {:>+8.4} ±{:.4}   {:>6.1} %",
                r.scenario,
                names[&r.policy],
                p.diff.mean,
                p.diff.ci95,
                100.0 * p.ratio
            );
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(file: &str, policy: &str, audc_2h: &[f64]) -> Report {
        let zero = Stat::of(&[0.0]);
        Report {
            scenario: file.into(),
            scenario_file: file.into(),
            policy: policy.into(),
            run_count: audc_2h.len(),
            runs: audc_2h
                .iter()
                .zip(0..)
                .map(|(&a, seed)| RunRecord {
                    seed,
                    audc_2h: a,
                    ttfd_h: 0.0,
                    t90_h: 0.0,
                    survivors_found: 0,
                    false_confirmations: 0,
                })
                .collect(),
            seed: 7,
            audc: zero,
            audc_2h: Stat::of(audc_2h),
            ttfd_h: zero,
            ttfd_censored: 0,
            t90_h: zero,
            survivors_found: zero,
            false_confirmations: zero,
            survivors_total: 0.0,
            coverage: zero,
            agent_steps: 0,
            wall_s: 0.0,
            paired: None,
        }
    }

    #[test]
    fn paired_differences_are_taken_run_by_run_per_file() {
        let mut reports = vec![
            report("C", "adaptive", &[0.5, 0.7, 0.6]),
            report("C", "ddqn:models/default.xfm", &[0.49, 0.69, 0.59]),
            report("D", "adaptive", &[0.3, 0.5]),
            report("D", "ddqn:models/default.xfm", &[0.35, 0.55]),
        ];
        // The runs' spread is wide, the pairs' is nil: a tight difference.
        pair(&mut reports, "adaptive").unwrap();
        let c = reports[1].paired.as_ref().unwrap();
        assert!((c.diff.mean + 0.01).abs() < 1e-12);
        assert!(c.diff.ci95 < 1e-9);
        assert!(reports[1].audc_2h.ci95 > 0.1);
        assert!((c.ratio - 0.59 / 0.6).abs() < 1e-12);
        let d = reports[3].paired.as_ref().unwrap();
        assert!((d.diff.mean - 0.05).abs() < 1e-12);
        assert_eq!(reports[0].paired.as_ref().unwrap().diff.mean, 0.0);
        // A ddqn baseline by its short name; an unknown one is an error.
        pair(&mut reports, "ddqn:default").unwrap();
        assert!((reports[0].paired.as_ref().unwrap().diff.mean - 0.01).abs() < 1e-12);
        assert!(matches!(
            pair(&mut reports, "greedy"),
            Err(EvalError::UnknownBaseline(_))
        ));
        let text = table(&reports);
        assert!(text.contains("against ddqn:default"), "{text}");
        // Two models with one file name are told apart by their paths.
        let mut two = vec![
            report("C", "adaptive", &[0.5, 0.6]),
            report("C", "ddqn:a/model.xfm", &[0.5, 0.6]),
            report("C", "ddqn:b/model.xfm", &[0.4, 0.6]),
        ];
        pair(&mut two, "ddqn:b/model.xfm").unwrap();
        let t = table(&two);
        assert!(
            t.contains("ddqn:a/model.xfm") && !t.contains("ddqn:model "),
            "{t}"
        );
        assert!((two[1].paired.as_ref().unwrap().diff.mean - 0.05).abs() < 1e-12);
        // The JSON carries the comparison, not the runs.
        let json = serde_json::to_value(&reports[0]).unwrap();
        assert_eq!(json["paired"]["baseline"], "ddqn:default");
        assert!(json.get("audc_2h_runs").is_none());
    }

    #[test]
    fn policy_settings_in_brackets_layer_over_the_global_ones() {
        assert_eq!(
            split_policies("adaptive[prior_pull=2, adapt_mask=255],greedy, ddqn:m.xfm"),
            [
                "adaptive[prior_pull=2, adapt_mask=255]",
                "greedy",
                "ddqn:m.xfm"
            ]
        );
        assert_eq!(split_settings("greedy").unwrap(), ("greedy", None));
        assert_eq!(
            split_settings("adaptive[prior_pull=2]").unwrap(),
            ("adaptive", Some("prior_pull=2"))
        );
        assert!(split_settings("adaptive[prior_pull=2").is_err());
        let c = parse_belief_layers(&["prior_pull=3,adapt_mask=255", "prior_pull=2"]).unwrap();
        assert_eq!((c.prior_pull, c.adapt_mask), (2.0, 255));
        assert!(parse_belief_layers(&["prior_pull"]).is_err());
        let prior = Arc::new(PriorModel::default());
        let (p, label) = load_policy_arg("adaptive[prior_pull=2]", &prior, None).unwrap();
        assert_eq!(label, "adaptive[prior_pull=2]");
        assert!(matches!(p, LoadedPolicy::Adaptive(_, c) if c.prior_pull == 2.0));
        let e = load_policy_arg("adaptive[prior_pul=2]", &prior, None).unwrap_err();
        assert!(e.to_string().contains("prior_pul"), "{e}");
        assert_eq!(
            short_policy_name("ddqn:a/default.xfm[prior_pull=2]"),
            "ddqn:default[prior_pull=2]"
        );
    }

    #[test]
    fn ci95_matches_student_t() {
        // n = 4, sd = 1.2910, t(0.975, 3) = 3.1824.
        let s = Stat::of(&[1.0, 2.0, 3.0, 4.0]);
        assert!((s.mean - 2.5).abs() < 1e-12);
        assert!(
            (s.ci95 - 3.182_446 * 1.290_994 / 2.0).abs() < 1e-4,
            "{}",
            s.ci95
        );
        assert_eq!(Stat::of(&[5.0]).ci95, 0.0);
    }

    #[test]
    fn belief_tunables_parse_and_bad_keys_are_named() {
        let c =
            parse_belief_layers(&["prior_pull=2, adapt_mask=255,pending_evidence=true"]).unwrap();
        assert_eq!(c.prior_pull, 2.0);
        assert_eq!(c.adapt_mask, 255);
        assert!(c.pending_evidence);
        assert_eq!(c.fa_strength, BeliefConfig::default().fa_strength);
        let e = parse_belief_layers(&["prior_pul=2"])
            .unwrap_err()
            .to_string();
        assert!(e.contains("prior_pul"), "{e}");
        assert!(parse_belief_layers(&["prior_pull=x"]).is_err());
    }

    #[test]
    fn policy_names_parse() {
        assert_eq!(
            PolicySpec::parse("greedy").unwrap(),
            PolicySpec::Baseline("greedy".into())
        );
        assert!(matches!(
            PolicySpec::parse("ddqn:m.xfm").unwrap(),
            PolicySpec::Ddqn(_)
        ));
        assert!(matches!(
            PolicySpec::parse("magic"),
            Err(EvalError::UnknownPolicy(_))
        ));
    }
}
