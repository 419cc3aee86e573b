//! Cost of the belief on the core's report path and of evaluating the survivor prior, on
//! scenario D (35x35, 30 % rubble).
//!
//! - `belief/report_13_scans`: one report of 13 scanned cells (a scan-range-2 footprint)
//!   folded through `Belief::apply`, then `maybe_refit` as the core calls it; amortised over
//!   the refits this triggers (one per 64 scanned cells), on a picture already holding 2 h of
//!   scans.
//! - `belief/refit`: one refit alone (EM over the scanned cells, the prior's Newton steps,
//!   every cell's heat rewritten).
//! - `belief/prior_map_35x35`: the features of a 35x35 map and the prior of every cell.
//!
//! `cargo bench -p xface-protocol --bench belief`

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use std::hint::black_box;
use xface_protocol::picture::belief::{Belief, BeliefConfig, PriorModel, map_features, prior_map};
use xface_protocol::picture::grid::Footprint;
use xface_protocol::picture::map::Map;
use xface_protocol::scenario::{AgentKind, ScenarioFile};

fn bench(c: &mut Criterion) {
    let scenario = ScenarioFile::parse(include_str!("../../scenarios/eval/D.toml"), "D.toml")
        .expect("scenario D")
        .resolve_seeded(7);
    let map = Map::generate(&scenario, 7).expect("map");
    let prior = PriorModel {
        weights: [0.2, 0.7, -1.1, 0.24, 0.13, 0.1, -0.02, 0.4],
        version: 1,
    };
    {
        let mut belief = Belief::adaptive(&scenario, &map, &prior, BeliefConfig::default());
        let mut pic = belief.picture(&map, scenario.confirm_rule());
        let footprint = Footprint::new(scenario.scan_range);
        let free: Vec<_> = map.free_cells().collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        // About 2 h of a D mission: 8 agents, a scan every ~8 ticks, 360 ticks.
        for _ in 0..360 {
            let at = free[rng.random_range(0..free.len())];
            for cell in footprint.cells(map.dims, at) {
                belief.apply(&mut pic, cell, AgentKind::Responder, rng.random_bool(0.03));
            }
            belief.maybe_refit(&mut pic);
        }
        let reports: Vec<Vec<_>> = (0..64)
            .map(|_| {
                let at = free[rng.random_range(0..free.len())];
                footprint
                    .cells(map.dims, at)
                    .filter(|&c| map.is_free(c))
                    .take(13)
                    .map(|c| (c, rng.random_bool(0.03)))
                    .collect()
            })
            .collect();
        c.bench_function("belief/report_13_scans", |b| {
            b.iter_batched(
                || (belief.clone(), pic.clone()),
                |(mut belief, mut pic)| {
                    for r in &reports {
                        for &(cell, d) in r {
                            belief.apply(&mut pic, cell, AgentKind::Responder, d);
                        }
                        black_box(belief.maybe_refit(&mut pic));
                    }
                },
                BatchSize::LargeInput,
            )
        });
        c.bench_function("belief/refit", |b| {
            b.iter_batched(
                || (belief.clone(), pic.clone()),
                |(mut belief, mut pic)| belief.refit(&mut pic),
                BatchSize::LargeInput,
            )
        });
    }
    let free_mask: Vec<bool> = map.obstacles.iter().map(|&o| !o).collect();
    let mut out = Vec::new();
    c.bench_function("belief/prior_map_35x35", |b| {
        b.iter(|| {
            let f = map_features(black_box(&map));
            prior_map(&f, &free_mask, &prior.weights, 35.0, &mut out);
            black_box(out.len())
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
