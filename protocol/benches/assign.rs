//! Cost of choosing a target on the core's report path: `Assigner::next_target` on scenario D
//! (35x35, 30 % rubble, 8 responders, scan range 2), each agent in turn, the footprint of the
//! previous choice scanned negative in between (so the cached values must be patched); the
//! first choice of a batch fills the cache from scratch. Per choice: the time / 64.
//! `with 6 pending finds`: the same with six far-apart cells made hot by two positives each, as
//! pending finds make them on a mission (the search cannot stop at the first good cell while a
//! hotter one may lie farther on).
//!
//! `cargo bench -p xface-protocol --bench assign`

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use xface_protocol::picture::Picture;
use xface_protocol::picture::assign::{AssignConfig, Assigner, Seat};
use xface_protocol::picture::grid::Footprint;
use xface_protocol::picture::map::Map;
use xface_protocol::scenario::ScenarioFile;

fn bench(c: &mut Criterion) {
    let scenario = ScenarioFile::parse(include_str!("../../scenarios/eval/D.toml"), "D.toml")
        .expect("scenario D")
        .resolve_seeded(7);
    let map = Map::generate(&scenario, 7).expect("map");
    let picture = Picture::new(&map, scenario.prior(), scenario.confirm_rule());
    let footprint = Footprint::new(scenario.scan_range);
    let mut assigner = Assigner::new(
        &map,
        scenario.prior(),
        scenario.scan_range,
        scenario.scan_ticks(),
        AssignConfig::default(),
    );
    let free: Vec<_> = (0..map.dims.cells())
        .filter(|&i| !map.obstacles[i])
        .map(|i| map.dims.cell(i))
        .collect();
    let seats: Vec<Seat> = (0..8u32)
        .map(|id| Seat {
            id,
            position: free[(id as usize * 97) % free.len()],
            flying: false,
            perf: 1.0,
            pd: scenario.detection_prob,
        })
        .collect();
    assigner.allocate(&map, &picture, &seats);
    let mut hot = picture.clone();
    for k in 0..6 {
        let cell = free[(k * 211 + 50) % free.len()];
        for _ in 0..2 {
            hot.apply(cell, true, scenario.detection_prob, 0.05);
        }
    }
    for (name, picture) in [
        ("next_target/D, 64 choices", &picture),
        ("next_target/D with 6 pending finds, 64 choices", &hot),
    ] {
        choices(c, name, &map, &assigner, picture, &seats, &footprint);
    }
}

fn choices(
    c: &mut Criterion,
    name: &str,
    map: &Map,
    assigner: &Assigner,
    picture: &Picture,
    seats: &[Seat],
    footprint: &Footprint,
) {
    // A fresh mission each batch, so the map never wears out: 64 choices, 8 per agent.
    c.bench_function(name, |b| {
        b.iter_batched(
            || (assigner.clone(), picture.clone(), seats.to_vec()),
            |(mut assigner, mut picture, mut seats)| {
                for k in 0..64 {
                    let seat = &mut seats[k % 8];
                    if let Some(t) = assigner.next_target(map, &picture, seat) {
                        for f in footprint.cells(map.dims, t) {
                            picture.apply(f, false, seat.pd, 0.0);
                        }
                        seat.position = t;
                    }
                }
                black_box(seats)
            },
            BatchSize::SmallInput,
        )
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
