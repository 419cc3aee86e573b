//! Model format and aggregation timings on a ~100k-parameter dueling network
//! (input 605, trunk [150, 64], heads 1 and 5: 100,954 parameters).
//!
//! `CARGO_TARGET_DIR=target-h1 cargo bench -p xface-protocol --bench model`
//! Targets: encode + decode < 1 ms, aggregating 8 uploads < 2 ms (one core).

use criterion::{Criterion, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use xface_protocol::model::aasq::{self, AasqConfig};
use xface_protocol::model::aggregate::{Rule, Upload, ValidationConfig, aggregate};
use xface_protocol::model::params::{DuelingSpec, ParamSet};
use xface_protocol::model::{ModelMeta, QuantModel, decode_params};

fn params(seed: u64) -> ParamSet {
    let spec = DuelingSpec {
        input: 605,
        trunk: vec![150, 64],
        value_hidden: vec![],
        advantage_hidden: vec![],
        actions: 5,
    };
    let arch = spec.architecture();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let values = arch
        .tensors
        .iter()
        .map(|t| {
            let b = 1.0 / (*t.shape.last().unwrap_or(&1) as f32).sqrt();
            (0..t.len()).map(|_| rng.random_range(-b..b)).collect()
        })
        .collect();
    ParamSet::new(arch, values).expect("shapes match")
}

fn bench(c: &mut Criterion) {
    let p = params(1);
    let arch = p.arch.clone();
    let sigmas = aasq::sigmas_from_weights(&p);
    let cfg = AasqConfig::default();
    type Quantizer<'a> = Box<dyn Fn(&ParamSet) -> QuantModel + 'a>;
    let schemes: [(&str, Quantizer<'_>); 3] = [
        (
            "f32",
            Box::new(|p| QuantModel::f32(p, ModelMeta::default()).expect("finite")),
        ),
        (
            "uniform8",
            Box::new(|p| QuantModel::uniform8(p, ModelMeta::default()).expect("finite")),
        ),
        (
            "aasq",
            Box::new(|p| aasq::quantize(p, &sigmas, &cfg, ModelMeta::default()).expect("finite")),
        ),
    ];
    for (name, q) in &schemes {
        let bytes = q(&p).to_bytes().expect("encodes");
        eprintln!("{name}: {} params, {} bytes", p.param_count(), bytes.len());
        c.bench_function(&format!("encode_decode_{name}_100k"), |b| {
            b.iter(|| {
                let bytes = q(black_box(&p)).to_bytes().expect("encodes");
                decode_params(black_box(&bytes), Some(&arch)).expect("decodes")
            })
        });
        c.bench_function(&format!("decode_{name}_100k"), |b| {
            b.iter(|| decode_params(black_box(&bytes), Some(&arch)).expect("decodes"))
        });
    }

    // Eight uploads near the global model, as after one sync period.
    let global = p.clone();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let uploads: Vec<ParamSet> = (0..8)
        .map(|_| {
            let mut u = global.clone();
            u.values
                .iter_mut()
                .flatten()
                .for_each(|v| *v += 0.01 * rng.random_range(-1.0f32..1.0));
            u
        })
        .collect();
    let ups: Vec<Upload<'_>> = uploads
        .iter()
        .enumerate()
        .map(|(i, p)| Upload {
            agent_id: i as u32,
            params: p,
            weight: 0.5 + i as f64 / 8.0,
        })
        .collect();
    let vcfg = ValidationConfig::default();
    for (name, rule) in [
        ("weighted_mean", Rule::WeightedMean),
        ("median", Rule::Median),
        ("trimmed_mean", Rule::TrimmedMean { trim: 0.125 }),
    ] {
        c.bench_function(&format!("aggregate_8x100k_{name}"), |b| {
            b.iter(|| aggregate(black_box(&global), black_box(&ups), rule, &vcfg))
        });
    }
    let files: Vec<Vec<u8>> = uploads
        .iter()
        .map(|u| {
            aasq::quantize(u, &sigmas, &cfg, ModelMeta::default())
                .expect("finite")
                .to_bytes()
                .expect("encodes")
        })
        .collect();
    c.bench_function("decode_and_aggregate_8x100k_aasq", |b| {
        b.iter(|| {
            let decoded: Vec<ParamSet> = files
                .iter()
                .map(|f| decode_params(black_box(f), Some(&arch)).expect("decodes"))
                .collect();
            let ups: Vec<Upload<'_>> = decoded
                .iter()
                .enumerate()
                .map(|(i, p)| Upload {
                    agent_id: i as u32,
                    params: p,
                    weight: 1.0,
                })
                .collect();
            aggregate(&global, &ups, Rule::WeightedMean, &vcfg)
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
