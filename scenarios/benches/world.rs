//! World benchmarks: step throughput with random actions on scenario D (policy cost
//! excluded), and a whole greedy mission on D.
//!
//! `cargo bench -p xface-scenarios --bench world`

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::RngExt;
use xface_protocol::picture::grid::Action;
use xface_protocol::scenario::ScenarioFile;
use xface_protocol::seed::{self, Stream};
use xface_scenarios::{World, episode, policy};

const STEPS: usize = 10_000;

fn scenario_d() -> xface_protocol::scenario::Scenario {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/eval/D.toml");
    ScenarioFile::load(path)
        .expect("scenario D")
        .resolve_seeded(0)
}

fn world_step(c: &mut Criterion) {
    let s = scenario_d();
    let agents = s.agents.len();
    let mut world = World::new(s, 1).expect("world");
    // Pre-drawn actions, so the timing is the world's alone.
    let mut rng = seed::rng(1, Stream::Policy);
    let plan: Vec<[Action; 8]> = (0..STEPS)
        .map(|_| std::array::from_fn(|_| Action::ALL[rng.random_range(0..5)]))
        .collect();
    let mut group = c.benchmark_group("world");
    group.throughput(Throughput::Elements((STEPS * agents) as u64));
    group.bench_function("step_D_random_10k_ticks", |b| {
        b.iter(|| {
            world.reset(1).expect("reset");
            for actions in &plan {
                std::hint::black_box(world.step(actions));
            }
        })
    });
    group.finish();
}

fn greedy_episode(c: &mut Criterion) {
    let s = scenario_d();
    let mut group = c.benchmark_group("mission");
    group.sample_size(20);
    group.bench_function("greedy_D", |b| {
        let mut seed = 0;
        b.iter(|| {
            seed += 1;
            let mut p = policy::baseline("greedy").expect("greedy");
            episode::run(&s, seed, p.as_mut()).expect("mission")
        })
    });
    group.finish();
}

criterion_group!(benches, world_step, greedy_episode);
criterion_main!(benches);
