//! CartPole-v1 sanity check for the dueling double DQN learner.
//!
//! Trains one learner per seed for a fixed budget of environment steps, then reports the
//! mean return of the final greedy policy over fresh evaluation episodes (the task counts
//! as solved at >= 475). Hyperparameters are tuned for CartPole here, not the search task.
//! Learning stops (the learner is frozen, the agent keeps acting until the budget is spent)
//! once `--freeze-after` consecutive training episodes reach the 500-step limit and then
//! `--confirm-episodes` greedy episodes do too (their steps count in the budget): DQN on
//! CartPole otherwise tends to unlearn a solved policy (RESULTS.md has both).
//!
//! ```text
//! cargo run --release -p xface-agent --example cartpole -- --seeds 5
//! ```

use std::time::Instant;

use clap::Parser;
use xface_agent::learner::cartpole::CartPole;
use xface_agent::learner::{Dqn, DqnConfig, EpsilonSchedule, TargetUpdate};
use xface_protocol::model::params::DuelingSpec;

#[derive(Parser, Debug)]
#[command(about = "Train the DDQN on CartPole-v1 and evaluate the final greedy policy")]
struct Args {
    /// Number of seeds (0..N, offset by --first-seed).
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    #[arg(long, default_value_t = 0)]
    first_seed: u64,
    /// Environment steps of training per seed.
    #[arg(long, default_value_t = 100_000)]
    steps: u64,
    /// Greedy evaluation episodes after training.
    #[arg(long, default_value_t = 100)]
    eval_episodes: u32,
    /// Gradient updates every N environment steps.
    #[arg(long, default_value_t = 1)]
    train_every: u64,
    #[arg(long, default_value_t = 2e-3)]
    lr: f32,
    /// Final learning rate of the linear decay (lets the final policy settle).
    #[arg(long, default_value_t = 1e-4)]
    lr_end: f32,
    #[arg(long, default_value_t = 0.99)]
    gamma: f32,
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// Gradient updates per training call.
    #[arg(long, default_value_t = 1)]
    grad_steps: u32,
    /// Polyak tau of the target net (ignored when --target-every is set).
    #[arg(long, default_value_t = 0.005)]
    tau: f32,
    /// Hard target sync every N updates instead of Polyak averaging.
    #[arg(long)]
    target_every: Option<u64>,
    /// Replay capacity: the whole budget, so early failures are never forgotten.
    #[arg(long, default_value_t = 100_000)]
    buffer: usize,
    #[arg(long, default_value_t = 1_000)]
    learning_starts: usize,
    #[arg(long, default_value_t = 0.01)]
    explore_end: f32,
    /// Exploration decays linearly to --explore-end over this many steps.
    #[arg(long, default_value_t = 20_000)]
    explore_steps: u64,
    /// Stop updating (freeze the learner, keep acting) once this many consecutive training
    /// episodes reached the 500-step limit; 0: never. Every env step still counts in --steps.
    #[arg(long, default_value_t = 5)]
    freeze_after: u32,
    /// Before freezing, play this many greedy episodes on the training environment (their
    /// steps count in --steps) and freeze only if every one reaches the limit; 0: freeze on
    /// the streak alone.
    #[arg(long, default_value_t = 5)]
    confirm_episodes: u32,
    /// Print training statistics every N environment steps (0: never).
    #[arg(long, default_value_t = 0)]
    log_every: u64,
    /// Trunk widths, comma separated.
    #[arg(long, default_value = "128,128", value_delimiter = ',')]
    trunk: Vec<u32>,
}

struct Outcome {
    eval_mean: f64,
    eval_min: f64,
    train_episodes: u32,
    last_train_mean: f64,
    updates: u64,
    frozen_at: Option<u64>,
    secs: f64,
}

fn run(args: &Args, seed: u64) -> anyhow::Result<Outcome> {
    let spec = DuelingSpec {
        input: 4,
        trunk: args.trunk.clone(),
        value_hidden: vec![],
        advantage_hidden: vec![],
        actions: 2,
    };
    let mut cfg = DqnConfig::new(spec);
    cfg.replay_capacity = args.buffer;
    cfg.batch_size = args.batch;
    cfg.lr = args.lr;
    cfg.gamma = args.gamma;
    cfg.target_update = match args.target_every {
        Some(every) => TargetUpdate::Hard { every },
        None => TargetUpdate::Polyak { tau: args.tau },
    };
    cfg.epsilon = EpsilonSchedule::Linear {
        start: 1.0,
        end: args.explore_end,
        steps: args.explore_steps,
    };
    cfg.learning_starts = args.learning_starts;
    cfg.seed = seed;
    let mut dqn = Dqn::new(cfg)?;
    let mut env = CartPole::new(seed);
    let start = Instant::now();

    let mut obs = env.reset();
    let (mut ep_ret, mut returns) = (0.0f64, Vec::new());
    let mut last = None;
    let (mut streak, mut frozen_at) = (0u32, None);
    let mut t = 0;
    while t < args.steps {
        let frac = t as f32 / args.steps as f32;
        dqn.set_lr(args.lr + (args.lr_end - args.lr) * frac);
        let a = dqn.act(&obs)?;
        let st = env.step(a);
        ep_ret += f64::from(st.reward);
        // A time-limit cut is not terminal: the target still bootstraps from s'.
        dqn.push(&obs, a, st.reward, &st.obs, st.terminated)?;
        obs = st.obs;
        if st.terminated || st.truncated {
            streak = if st.truncated { streak + 1 } else { 0 };
            if args.freeze_after > 0 && streak >= args.freeze_after && frozen_at.is_none() {
                let budget = args.steps - t - 1;
                let (passed, used) = confirm(&mut dqn, &mut env, args.confirm_episodes, budget)?;
                t += used;
                if passed {
                    frozen_at = Some(t + 1);
                } else {
                    streak = 0;
                }
            }
            returns.push(ep_ret);
            ep_ret = 0.0;
            obs = env.reset();
        }
        if frozen_at.is_none() && t % args.train_every == 0 {
            for _ in 0..args.grad_steps {
                if let Some(s) = dqn.update() {
                    last = Some(s);
                }
            }
        }
        if args.log_every > 0 && (t + 1) % args.log_every == 0 {
            let tail = &returns[returns.len().saturating_sub(10)..];
            if let Some(s) = last {
                println!(
                    "  seed {seed} step {}: last-10 return {:.1}, loss {:.4}, q {:.2}, grad norm {:.2}",
                    t + 1,
                    tail.iter().sum::<f64>() / tail.len().max(1) as f64,
                    s.loss,
                    s.q_mean,
                    s.grad_norm
                );
            }
        }
        t += 1;
    }
    let secs = start.elapsed().as_secs_f64();

    // Fresh environment stream for evaluation, greedy policy.
    let (eval_mean, eval_min) = evaluate(
        &mut dqn,
        &mut CartPole::new(seed ^ 0x5eed),
        args.eval_episodes,
    )?;
    let tail = &returns[returns.len().saturating_sub(20)..];
    Ok(Outcome {
        eval_mean,
        eval_min,
        train_episodes: u32::try_from(returns.len()).unwrap_or(u32::MAX),
        last_train_mean: tail.iter().sum::<f64>() / tail.len().max(1) as f64,
        updates: dqn.updates(),
        frozen_at,
        secs,
    })
}

/// Plays up to `episodes` greedy episodes within `budget` steps, stopping at the first that
/// fails; whether all reached the time limit, and the steps used.
fn confirm(
    dqn: &mut Dqn,
    env: &mut CartPole,
    episodes: u32,
    budget: u64,
) -> anyhow::Result<(bool, u64)> {
    let mut used = 0;
    for _ in 0..episodes {
        let mut o = env.reset();
        loop {
            if used == budget {
                return Ok((false, used));
            }
            let st = env.step(dqn.greedy_action(&o)?);
            used += 1;
            o = st.obs;
            if st.terminated {
                return Ok((false, used));
            }
            if st.truncated {
                break;
            }
        }
    }
    Ok((true, used))
}

/// Mean and minimum return of the greedy policy over `episodes` episodes.
fn evaluate(dqn: &mut Dqn, env: &mut CartPole, episodes: u32) -> anyhow::Result<(f64, f64)> {
    let mut evals = Vec::new();
    for _ in 0..episodes {
        let mut o = env.reset();
        let mut ret = 0.0;
        loop {
            let st = env.step(dqn.greedy_action(&o)?);
            ret += f64::from(st.reward);
            o = st.obs;
            if st.terminated || st.truncated {
                break;
            }
        }
        evals.push(ret);
    }
    let mean = evals.iter().sum::<f64>() / evals.len().max(1) as f64;
    Ok((mean, evals.iter().copied().fold(f64::INFINITY, f64::min)))
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    println!(
        "CartPole-v1, dueling DDQN: {} env steps per seed, {} eval episodes, trunk {:?}",
        args.steps, args.eval_episodes, args.trunk
    );
    let mut solved = 0;
    let mut means = Vec::new();
    for seed in args.first_seed..args.first_seed + args.seeds {
        let o = run(&args, seed)?;
        let ok = o.eval_mean >= 475.0;
        solved += u32::from(ok);
        means.push(o.eval_mean);
        println!(
            "seed {seed}: eval mean {:.1} (min {:.0}) {} | {} train episodes, last-20 train mean {:.1}, {} updates{}, {:.1} s ({:.0} updates/s)",
            o.eval_mean,
            o.eval_min,
            if ok { "SOLVED" } else { "not solved" },
            o.train_episodes,
            o.last_train_mean,
            o.updates,
            o.frozen_at
                .map(|t| format!(" (frozen at env step {t})"))
                .unwrap_or_default(),
            o.secs,
            o.updates as f64 / o.secs
        );
    }
    let r = |v: &[f64]| v.iter().map(|m| m.round()).collect::<Vec<_>>();
    println!(
        "solved (eval mean >= 475): {solved}/{} seeds; eval means {:?}",
        args.seeds,
        r(&means)
    );
    Ok(())
}
