//! Tests of the `file` module.

use super::*;
use crate::model::aasq::{self, AasqConfig, LayerActivityWindow};
use crate::model::params::{DuelingSpec, TensorSpec};
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub(crate) fn dueling(input: u32, trunk: &[u32]) -> DuelingSpec {
    DuelingSpec {
        input,
        trunk: trunk.to_vec(),
        value_hidden: vec![],
        advantage_hidden: vec![],
        actions: 5,
    }
}

/// Kaiming-uniform (PyTorch `Linear` default) weights and biases, seeded.
pub(crate) fn init_params(spec: &DuelingSpec, seed: u64) -> ParamSet {
    let arch = spec.architecture();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let values = arch
        .tensors
        .iter()
        .map(|t| {
            let fan_in = *t.shape.last().unwrap_or(&1) as f32;
            let fan_in = if t.shape.len() == 1 {
                // Bias: bound from the matching weight's fan-in is close enough here.
                64.0
            } else {
                fan_in
            };
            let b = 1.0 / fan_in.sqrt();
            (0..t.len()).map(|_| rng.random_range(-b..b)).collect()
        })
        .collect();
    ParamSet::new(arch, values).unwrap()
}

fn small() -> ParamSet {
    init_params(&dueling(6, &[4]), 3)
}

/// Per-element bound `|w - deq| <= scale / 2` (plus the final f32 rounding).
fn assert_within_half_scale(orig: &ParamSet, m: &QuantModel, deq: &ParamSet) {
    for ((spec, t), (a, b)) in m
        .arch
        .tensors
        .iter()
        .zip(&m.tensors)
        .zip(orig.values.iter().zip(&deq.values))
    {
        match &t.encoding {
            Encoding::F32 => {
                for (x, y) in a.iter().zip(b) {
                    assert_eq!(x.to_bits(), y.to_bits(), "{}", spec.name);
                }
            }
            Encoding::Affine { groups, .. } => {
                let gl = (a.len() / groups.len()).max(1);
                for (i, (x, y)) in a.iter().zip(b).enumerate() {
                    let s = groups[i / gl].scale as f64;
                    let err = (*x as f64 - *y as f64).abs();
                    assert!(
                        err <= s / 2.0 + f32::EPSILON as f64 * x.abs() as f64,
                        "{} [{i}] {x} vs {y} (scale {s})",
                        spec.name
                    );
                }
            }
        }
    }
}

#[test]
fn f32_is_bit_exact() {
    let mut p = small();
    p.values[0][0] = -0.0;
    p.values[0][1] = f32::MIN_POSITIVE / 4.0;
    p.values[0][2] = 1e30;
    let m = QuantModel::f32(&p, ModelMeta::default()).unwrap();
    let bytes = m.to_bytes().unwrap();
    let back = decode_params(&bytes, Some(&p.arch)).unwrap();
    for (x, y) in p.flat().zip(back.flat()) {
        assert_eq!(x.to_bits(), y.to_bits());
    }
}

#[test]
fn uniform8_and_aasq_round_trip() {
    let p = init_params(&dueling(605, &[128, 64]), 1);
    for m in [
        QuantModel::uniform8(&p, ModelMeta::default()).unwrap(),
        aasq::quantize(
            &p,
            &aasq::sigmas_from_weights(&p),
            &AasqConfig::default(),
            ModelMeta::default(),
        )
        .unwrap(),
    ] {
        let bytes = m.to_bytes().unwrap();
        let back = QuantModel::from_bytes(&bytes, Some(&p.arch)).unwrap();
        assert_eq!(back, m);
        assert_within_half_scale(&p, &back, &back.dequantize().unwrap());
    }
}

#[test]
fn quantizer_refuses_non_finite_and_huge() {
    let mut p = small();
    p.values[1][0] = f32::NAN;
    assert!(matches!(
        QuantModel::uniform8(&p, ModelMeta::default()),
        Err(QuantError::NonFinite { .. })
    ));
    assert!(QuantModel::f32(&p, ModelMeta::default()).is_err());
    p.values[1][0] = 1e35;
    assert!(matches!(
        QuantModel::uniform8(&p, ModelMeta::default()),
        Err(QuantError::OutOfRange { .. })
    ));
}

/// Frames an arbitrary body with a valid header and checksum, to reach the checks behind
/// the CRC.
fn frame(body: &[u8]) -> Vec<u8> {
    let mut out = MAGIC.to_vec();
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&(body.len() as u32).to_le_bytes());
    out.extend_from_slice(body);
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

fn forged(m: &QuantModel) -> Vec<u8> {
    // to_bytes does not validate, so it writes whatever the struct holds.
    m.to_bytes().unwrap()
}

#[test]
fn every_decoder_error_class() {
    let p = small();
    let good = QuantModel::uniform8(&p, ModelMeta::default()).unwrap();
    let bytes = good.to_bytes().unwrap();
    let dec = |b: &[u8]| QuantModel::from_bytes(b, Some(&p.arch));

    assert!(matches!(
        dec(&bytes[..3]),
        Err(DecodeError::Truncated { .. })
    ));
    assert!(matches!(
        dec(&bytes[..bytes.len() - 5]),
        Err(DecodeError::Truncated { .. })
    ));
    let mut b = bytes.clone();
    b[HEADER + 3] ^= 0x10;
    assert!(matches!(dec(&b), Err(DecodeError::Checksum { .. })));
    let mut b = bytes.clone();
    b[..4].copy_from_slice(b"PK\x03\x04");
    assert!(matches!(dec(&b), Err(DecodeError::WrongMagic { .. })));
    let mut b = bytes.clone();
    b[4..6].copy_from_slice(&2u16.to_le_bytes());
    assert!(matches!(
        dec(&b),
        Err(DecodeError::WrongVersion {
            found: 2,
            supported: 1
        })
    ));
    let other = dueling(6, &[5]).architecture();
    assert!(matches!(
        QuantModel::from_bytes(&bytes, Some(&other)),
        Err(DecodeError::Architecture(_))
    ));
    assert!(QuantModel::from_bytes(&bytes, None).is_ok());
    let huge = vec![0u8; MAX_FILE_BYTES + 1];
    assert!(matches!(dec(&huge), Err(DecodeError::TooLarge { .. })));

    // Non-finite f32 payload and scale.
    let mut m = QuantModel::f32(&p, ModelMeta::default()).unwrap();
    m.tensors[1].payload[..4].copy_from_slice(&f32::INFINITY.to_le_bytes());
    assert!(matches!(
        dec(&forged(&m)),
        Err(DecodeError::NonFinite { .. })
    ));
    let mut m = good.clone();
    if let Encoding::Affine { groups, .. } = &mut m.tensors[0].encoding {
        groups[0].scale = f32::NAN;
    }
    assert!(matches!(
        dec(&forged(&m)),
        Err(DecodeError::NonFinite { .. })
    ));
    let mut m = good.clone();
    if let Encoding::Affine { groups, .. } = &mut m.tensors[0].encoding {
        groups[0].offset = f32::MAX;
        groups[0].scale = f32::MAX;
    }
    assert!(matches!(
        dec(&forged(&m)),
        Err(DecodeError::NonFinite { .. })
    ));
    let mut m = good.clone();
    m.meta.layer_sigmas = vec![("trunk.0".into(), f32::NAN)];
    assert!(matches!(
        dec(&forged(&m)),
        Err(DecodeError::NonFinite { .. })
    ));

    // Oversized declaration: a huge shape with no payload is refused before allocation.
    let mut m = good.clone();
    m.arch.tensors[0].shape = vec![1 << 20, 1 << 20];
    assert!(matches!(
        QuantModel::from_bytes(&forged(&m), None),
        Err(DecodeError::TooManyParams { .. })
    ));
    m.arch.tensors[0].shape = vec![u32::MAX, u32::MAX, u32::MAX, u32::MAX];
    assert!(matches!(
        QuantModel::from_bytes(&forged(&m), None),
        Err(DecodeError::TooManyParams { .. })
    ));

    // Malformed structure behind a valid checksum.
    let malformed = |m: &QuantModel| {
        matches!(
            QuantModel::from_bytes(&forged(m), None),
            Err(DecodeError::Malformed(_))
        )
    };
    let mut m = good.clone();
    m.tensors[0].payload.pop();
    assert!(malformed(&m));
    let mut m = good.clone();
    if let Encoding::Affine { bits, .. } = &mut m.tensors[0].encoding {
        *bits = 9;
    }
    assert!(malformed(&m));
    let mut m = good.clone();
    if let Encoding::Affine { groups, .. } = &mut m.tensors[0].encoding {
        groups.pop();
    }
    assert!(malformed(&m));
    let mut m = good.clone();
    m.arch.tensors[1].name = m.arch.tensors[0].name.clone();
    assert!(malformed(&m));
    let mut m = good.clone();
    m.tensors.pop();
    assert!(malformed(&m));
    let mut m = good.clone();
    m.arch.tensors[0].shape = vec![];
    assert!(malformed(&m));
    let mut m = good.clone();
    m.meta.created_by = "x".repeat(MAX_META_LEN + 1);
    assert!(malformed(&m));
    assert!(matches!(
        QuantModel::from_bytes(&frame(&[0xff; 7]), None),
        Err(DecodeError::Malformed(_))
    ));
}

const HEADER: usize = crate::codec::HEADER_LEN;

#[test]
fn every_truncation_and_bit_flip_is_an_error() {
    let p = small();
    let bytes = aasq::quantize(
        &p,
        &aasq::sigmas_from_weights(&p),
        &AasqConfig::default(),
        ModelMeta::default(),
    )
    .unwrap()
    .to_bytes()
    .unwrap();
    for cut in 0..bytes.len() {
        assert!(
            QuantModel::from_bytes(&bytes[..cut], None).is_err(),
            "cut {cut}"
        );
    }
    // CRC32 detects every single-bit error, and header bits fail earlier checks.
    for bit in 0..bytes.len() * 8 {
        let mut b = bytes.clone();
        b[bit / 8] ^= 1 << (bit % 8);
        assert!(QuantModel::from_bytes(&b, None).is_err(), "bit {bit}");
    }
}

fn arb_model() -> impl Strategy<Value = (ParamSet, Vec<Precision>)> {
    let tensor = (
        prop_oneof![
            (1u32..40).prop_map(|n| vec![n]),
            (1u32..12, 1u32..12).prop_map(|(a, b)| vec![a, b]),
            (1u32..4, 1u32..4, 1u32..4).prop_map(|(a, b, c)| vec![a, b, c]),
        ],
        prop_oneof![Just(None), (2u8..=8, any::<bool>()).prop_map(Some),],
        -20i32..20,
        any::<u64>(),
    );
    proptest::collection::vec(tensor, 1..5).prop_map(|ts| {
        let mut specs = Vec::new();
        let mut values = Vec::new();
        let mut precs = Vec::new();
        for (i, (shape, prec, exp, seed)) in ts.into_iter().enumerate() {
            let spec = TensorSpec::new(format!("l{i}.weight"), &shape);
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let s = 2f32.powi(exp);
            let offset = rng.random_range(-2.0f32..2.0) * s;
            values.push(
                (0..spec.len())
                    .map(|_| offset + rng.random_range(-1.0f32..1.0) * s)
                    .collect(),
            );
            precs.push(match prec {
                None => Precision::F32,
                Some((bits, per_row)) => Precision::Affine {
                    bits,
                    granularity: if per_row {
                        Granularity::PerRow
                    } else {
                        Granularity::PerTensor
                    },
                },
            });
            specs.push(spec);
        }
        (
            ParamSet::new(Architecture { tensors: specs }, values).unwrap(),
            precs,
        )
    })
}

proptest! {
    #[test]
    fn round_trip_any_shape_width_range((p, precs) in arb_model()) {
        let meta = ModelMeta { model_version: 9, scheme: "test".into(), created_by: "proptest".into(), layer_sigmas: vec![] };
        let m = QuantModel::quantize(&p, &precs, meta).unwrap();
        let bytes = m.to_bytes().unwrap();
        let back = QuantModel::from_bytes(&bytes, Some(&p.arch)).unwrap();
        prop_assert_eq!(&back, &m);
        let deq = back.dequantize().unwrap();
        assert_within_half_scale(&p, &back, &deq);
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        let _ = QuantModel::from_bytes(&bytes, None);
        // The same bytes behind a valid header and checksum reach postcard and validate.
        let _ = QuantModel::from_bytes(&frame(&bytes), None).and_then(|m| m.dequantize());
    }

    #[test]
    fn mutated_bodies_never_panic(
        (p, precs) in arb_model(),
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6),
        cut in any::<prop::sample::Index>(),
    ) {
        let bytes = QuantModel::quantize(&p, &precs, ModelMeta::default()).unwrap().to_bytes().unwrap();
        let mut body = bytes[HEADER..bytes.len() - 4].to_vec();
        for (i, v) in edits {
            let i = i.index(body.len());
            body[i] = v;
        }
        let _ = QuantModel::from_bytes(&frame(&body), None).and_then(|m| m.dequantize());
        let c = cut.index(body.len());
        let _ = QuantModel::from_bytes(&frame(&body[..c]), None).and_then(|m| m.dequantize());
    }
}

/// Forward pass of a dueling MLP (ReLU trunk, linear heads), for realistic activity.
fn forward(p: &ParamSet, spec: &DuelingSpec, x: &[f32]) -> Vec<Vec<f32>> {
    let n_trunk = spec.trunk.len();
    let mut outs: Vec<Vec<f32>> = Vec::new();
    let mut h = x.to_vec();
    for (li, (_, fin, fout)) in spec.layers().into_iter().enumerate() {
        let (w, b) = (&p.values[2 * li], &p.values[2 * li + 1]);
        let input = if li < n_trunk {
            h.clone()
        } else {
            outs[n_trunk - 1].clone()
        };
        let mut y: Vec<f32> = (0..fout as usize)
            .map(|o| {
                b[o] + (0..fin as usize)
                    .map(|i| w[o * fin as usize + i] * input[i])
                    .sum::<f32>()
            })
            .collect();
        if li < n_trunk {
            y.iter_mut().for_each(|v| *v = v.max(0.0));
            h = y.clone();
        }
        outs.push(y);
    }
    outs
}

/// File sizes for the reference networks (`-- --nocapture` prints them).
#[test]
fn reference_file_sizes() {
    for trunk in [[128u32, 64], [150, 64]] {
        let spec = dueling(605, &trunk);
        let p = init_params(&spec, 11);
        let f32b = QuantModel::f32(&p, ModelMeta::default())
            .unwrap()
            .to_bytes()
            .unwrap()
            .len();
        let u8b = QuantModel::uniform8(&p, ModelMeta::default())
            .unwrap()
            .to_bytes()
            .unwrap()
            .len();
        let fallback = aasq::sigmas_from_weights(&p);
        let am =
            aasq::quantize(&p, &fallback, &AasqConfig::default(), ModelMeta::default()).unwrap();
        let ab = am.to_bytes().unwrap().len();
        let fb_bits: Vec<u8> = am.tensors.iter().map(QuantTensor::bits).collect();
        // Activity from sparse binary observations through the network.
        let mut win = LayerActivityWindow::for_dueling(&spec, 256).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..256 {
            let x: Vec<f32> = (0..605)
                .map(|_| {
                    if rng.random_range(0.0f32..1.0) < 0.1 {
                        1.0
                    } else {
                        0.0
                    }
                })
                .collect();
            let outs = forward(&p, &spec, &x);
            let refs: Vec<&[f32]> = outs.iter().map(Vec::as_slice).collect();
            win.push(&refs).unwrap();
        }
        let act = win.sigmas().unwrap();
        let amw = aasq::quantize(&p, &act, &AasqConfig::default(), ModelMeta::default()).unwrap();
        let abw = amw.to_bytes().unwrap().len();
        let w_bits: Vec<u8> = amw.tensors.iter().map(QuantTensor::bits).collect();
        println!(
            "trunk {trunk:?}: params {} f32 {f32b} B, uniform8 {u8b} B, aasq(weight-std fallback) {ab} B bits {fb_bits:?} sigmas {fallback:?}, aasq(activity) {abw} B bits {w_bits:?} sigmas {act:?}",
            p.param_count()
        );
        assert!(u8b <= 110 * 1024);
        assert!(ab < u8b && abw <= u8b);
    }
}
