//! The environment's native speed: `VecEnv` on scenario C, 1024 missions, uniformly random
//! actions drawn beforehand (the work `python -m xface.bench` times from Python).
//!
//! `cargo bench -p xface-scenarios --bench env`

use std::sync::Arc;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::RngExt;
use xface_protocol::seed::{self, Stream};
use xface_scenarios::env::{EnvConfig, OwnedBuffers, VecEnv};
use xface_scenarios::truth::WorldFile;

const N_ENVS: usize = 1024;
const PLANS: usize = 16;

fn vec_step(c: &mut Criterion) {
    for n_envs in [64, N_ENVS] {
        vec_step_n(c, n_envs);
    }
}

fn vec_step_n(c: &mut Criterion, n_envs: usize) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/eval/C.toml");
    let file = Arc::new(WorldFile::load(path).expect("scenario C"));
    let mut v = VecEnv::new(file, "C", EnvConfig::default(), n_envs, 1).expect("env");
    let mut bufs = OwnedBuffers::for_env(&v);
    v.reset(Some(1), bufs.view()).expect("reset");
    let rows = v.n_envs() * v.n_agents();
    let mut rng = seed::rng(1, Stream::Policy);
    let plans: Vec<Vec<u8>> = (0..PLANS)
        .map(|_| (0..rows).map(|_| rng.random_range(0..5u8)).collect())
        .collect();
    let mut group = c.benchmark_group("env");
    group.throughput(Throughput::Elements(rows as u64));
    let mut k = 0;
    group.bench_function(format!("vec_step_C_{n_envs}_envs"), |b| {
        b.iter(|| {
            k = (k + 1) % PLANS;
            v.step(&plans[k], bufs.view()).expect("step");
        })
    });
    group.finish();
}

criterion_group!(benches, vec_step);
criterion_main!(benches);
