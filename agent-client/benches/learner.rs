//! Learner speed: one batch-128 double-DQN update (Adam, Huber, clipping, double target) of
//! the default net (355 -> [128, 64] -> V 1 / A 5, 54k params; `XFACE_BENCH_INPUT=605` for the
//! issue's 86k reference net), single-state action
//! selection, and the nalgebra products the update is built from.
//!
//! `cargo bench -p xface-agent --bench learner`; the PyTorch counterpart is
//! `scripts/torch_learner_bench.py`, both together `scripts/learner_vs_torch.sh`.

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group};
use nalgebra::{DMatrix, DVector};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use xface_agent::learner::{Dqn, DqnConfig};
use xface_protocol::model::params::DuelingSpec;

/// Input width: `XFACE_BENCH_INPUT`, default 355 (the shipped default model's 7x7 window);
/// 605 is the reference net.
fn input() -> usize {
    std::env::var("XFACE_BENCH_INPUT")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(355)
}

fn spec() -> DuelingSpec {
    DuelingSpec {
        input: input() as u32,
        trunk: vec![128, 64],
        value_hidden: vec![],
        advantage_hidden: vec![],
        actions: 5,
    }
}

fn filled_learner() -> Dqn {
    let mut cfg = DqnConfig::new(spec());
    // 1e4 transitions (48 MB) instead of Table I's 1e5 to keep the bench light; sampling
    // cost per update does not depend on capacity beyond cache effects.
    cfg.replay_capacity = 10_000;
    let mut dqn = Dqn::new(cfg).expect("valid config");
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut s: Vec<f32> = (0..input()).map(|_| rng.random::<f32>()).collect();
    for i in 0..10_000 {
        let s2: Vec<f32> = (0..input()).map(|_| rng.random::<f32>()).collect();
        let r = rng.random_range(-1.0f32..1.0);
        dqn.push(&s, i % 5, r, &s2, i % 50 == 0)
            .expect("valid transition");
        s = s2;
    }
    dqn
}

/// On-CPU time of this thread in ns (Linux schedstat; advances at scheduler ticks, so it is
/// only read around multi-second loops). The machine is shared: wall time includes waiting
/// for a core, this counts only time spent running, like `time.thread_time()` in the
/// PyTorch script.
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// Runs `f` for about `secs` of wall time; prints wall and CPU time per call.
fn cpu_report(name: &str, secs: f64, mut f: impl FnMut()) {
    for _ in 0..10 {
        f();
    }
    let (c0, w0) = (thread_cpu_ns(), Instant::now());
    let mut n = 0u64;
    while w0.elapsed().as_secs_f64() < secs {
        f();
        n += 1;
    }
    let wall = w0.elapsed().as_secs_f64() / n as f64;
    let cpu = match (c0, thread_cpu_ns()) {
        (Some(a), Some(b)) => format!("{:9.2} us/call", (b - a) as f64 / 1e3 / n as f64),
        _ => "unavailable".to_string(),
    };
    println!(
        "{name:32} wall {:9.2} us/call   cpu {cpu}   ({n} calls)",
        wall * 1e6
    );
}

/// The figures to compare with `scripts/torch_learner_bench.py` (same wall/CPU split).
fn cpu_summary() {
    let secs = std::env::var("XFACE_BENCH_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5.0);
    let mut dqn = filled_learner();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let state: Vec<f32> = (0..input()).map(|_| rng.random::<f32>()).collect();
    println!("-- wall vs on-CPU time, {secs} s each --");
    cpu_report("update_b128", secs, || {
        black_box(dqn.update());
    });
    cpu_report("forward_one", secs, || {
        black_box(dqn.q_values(black_box(&state)).map(|q| q[0]).ok());
    });
}

fn bench_learner(c: &mut Criterion) {
    let mut dqn = filled_learner();
    c.bench_function("update_b128", |b| b.iter(|| black_box(dqn.update())));
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let state: Vec<f32> = (0..input()).map(|_| rng.random::<f32>()).collect();
    c.bench_function("forward_one", |b| {
        b.iter(|| black_box(dqn.q_values(black_box(&state)).map(|q| q[0]).ok()))
    });
    c.bench_function("act_greedy", |b| {
        b.iter(|| black_box(dqn.greedy_action(black_box(&state)).ok()))
    });
}

/// The first layer's products in the shapes the update uses, through nalgebra's entry points:
/// only `gemm` reaches matrixmultiply; `gemm_tr` (a^T b) and `tr_mul_to` are per-column dots.
fn bench_nalgebra(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut m = |r: usize, k: usize| DMatrix::from_fn(r, k, |_, _| rng.random::<f32>());
    let n = input();
    let w = m(128, n);
    let w_t = w.transpose();
    let x = m(n, 256);
    let dz = m(128, 128);
    let mut z = DMatrix::<f32>::zeros(128, 256);
    let mut dw = DMatrix::<f32>::zeros(128, n);
    let mut g = c.benchmark_group("nalgebra_first_layer");
    g.bench_function("gemm_fwd_W_x256", |b| {
        b.iter(|| z.gemm(1.0, &w, black_box(&x), 0.0))
    });
    g.bench_function("gemm_tr_fwd_Wt_x256", |b| {
        b.iter(|| z.gemm_tr(1.0, &w_t, black_box(&x), 0.0))
    });
    let x128 = x.columns(0, 128).into_owned();
    g.bench_function("gemm_dW_dz_xT_via_transposed_copy", |b| {
        b.iter(|| dw.gemm(1.0, &dz, &black_box(&x128).transpose(), 0.0))
    });
    let v = DVector::from_fn(n, |i, _| i as f32 * 1e-3);
    let mut y = DVector::<f32>::zeros(128);
    g.bench_function("gemv_single_state", |b| {
        b.iter(|| y.gemv(1.0, &w, black_box(&v), 0.0))
    });
    g.finish();
}

criterion_group!(benches, bench_learner, bench_nalgebra);
fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    // `cargo bench` passes --bench; `cargo test --benches` does not, and skips this.
    if std::env::args().any(|a| a == "--bench") {
        cpu_summary();
    }
}
