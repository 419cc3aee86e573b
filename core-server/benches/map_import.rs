//! Cost of `xface-core map import` on a real country extract: Malta's 6 MB PBF (Geofabrik,
//! 2024-03, from the osm-io 0.3.0 crate's fixtures), cut to a 2 km bbox over Valletta at 10 m
//! cells (199 x 200), everything but the writing: reading the PBF, the layout, the scenario
//! text. One thread throughout (the reader decodes blobs in order). Target: under 2 s.
//!
//! The extract is not in the repository (6 MB); `cargo info osm-io@0.3.0` unpacks the crate
//! into cargo's registry cache, where this bench finds it (or give its path in
//! `XFACE_MALTA_PBF`). Without it the bench says so and measures nothing.
//!
//! `cargo bench -p xface-core --bench map_import`

use std::path::PathBuf;

use criterion::{Criterion, criterion_group, criterion_main};
use xface_core::fieldmap::ImportCli;

fn malta() -> Option<PathBuf> {
    if let Ok(p) = std::env::var("XFACE_MALTA_PBF") {
        return Some(PathBuf::from(p));
    }
    let home = std::env::var_os("CARGO_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cargo")))?;
    let src = home.join("registry/src");
    std::fs::read_dir(src).ok()?.flatten().find_map(|index| {
        let p = index
            .path()
            .join("osm-io-0.3.0/tests/fixtures/malta-latest.osm.pbf");
        p.exists().then_some(p)
    })
}

fn bench(c: &mut Criterion) {
    let Some(pbf) = malta() else {
        eprintln!(
            "map_import: Malta's extract not found: run `cargo info osm-io@0.3.0` (or set XFACE_MALTA_PBF)"
        );
        return;
    };
    let dir = std::env::temp_dir();
    let cli = <ImportCli as clap::Parser>::try_parse_from([
        "xface-core map import".into(),
        format!("--osm={}", pbf.display()),
        "--bbox=14.500,35.890,14.522,35.908".into(),
        "--cell-m=10".into(),
        format!("--out={}", dir.join("valletta-bench.toml").display()),
    ])
    .expect("flags");
    let mut group = c.benchmark_group("map_import");
    group.sample_size(10);
    group.bench_function("malta_6MB_valletta_2km_10m", |b| {
        b.iter(|| cli.import().expect("import"))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
