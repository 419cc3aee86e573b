//! Quantizers and bit packing: f32 passthrough, uniform affine `b`-bit quantization per tensor
//! or per output row, and the LSB-first bit packing every width 1..=8 uses.
//!
//! Affine quantization of a group of values with range `[lo, hi]` at `b` bits:
//! `scale = (hi - lo) / (2^b - 1)` (rounded *up* to the next f32 so no in-range value clamps),
//! `q = round((w - lo) / scale)`, `deq(q) = lo + q * scale` computed in f64 then rounded to
//! f32. Guarantee: `|w - deq(q(w))| <= scale / 2`, up to the final f32 rounding of the result
//! (half an ulp of `|w|`). `lo` is stored as an f32 offset (the value of code 0) rather than an
//! integer zero point: it makes the error bound exact and costs the same 4 bytes.
//!
//! A constant group has `scale = 0`: every code is 0 and dequantizes to `lo` exactly.
//!
//! # Granularity: why per output row for weights
//!
//! Measured by `tests::granularity_measurement` (RMSE of `deq(q(w)) - w`, 605x128 weights):
//!
//! | weights | bits | per tensor | per row |
//! | --- | --- | --- | --- |
//! | Kaiming-uniform init | 4 | 1.56e-3 | 1.56e-3 |
//! | init, rows rescaled by log-normal(0, 0.5) (trained-like) | 4 | 5.35e-3 | 1.86e-3 |
//! | Kaiming-uniform init | 8 | 9.21e-5 | 9.17e-5 |
//! | init, rows rescaled by log-normal(0, 0.5) | 8 | 3.16e-4 | 1.10e-4 |
//!
//! On freshly initialised weights the two are equal (every row spans the same range), but
//! trained rows drift apart in scale and one global range then wastes codes on every small row:
//! per row cuts the error about 3x for 8 bytes per row (2.6 % of a 4-bit 605-wide row, 1.3 % at
//! 8 bits). So weight tensors (rank >= 2) use one (scale, offset) per output row; biases and other
//! rank-1 tensors one per tensor, because a per-element scale would cost more than f32.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Bit widths the packer supports.
pub const MIN_BITS: u8 = 1;
pub const MAX_BITS: u8 = 8;

/// Values whose magnitude exceeds this are refused by the quantizers: far beyond any network
/// weight, and it keeps `lo + levels * scale` comfortably inside f32 range.
pub const MAX_ABS_VALUE: f32 = 1e30;

/// Why values could not be quantized.
#[derive(Debug, Error, PartialEq)]
pub enum QuantError {
    #[error("tensor `{tensor}` holds a non-finite value at index {index}")]
    NonFinite { tensor: String, index: usize },
    #[error("tensor `{tensor}` holds {value} at index {index}, beyond +-{MAX_ABS_VALUE}")]
    OutOfRange {
        tensor: String,
        index: usize,
        value: f32,
    },
    #[error("bit width {0} is outside {MIN_BITS}..={MAX_BITS}")]
    Bits(u8),
    #[error("{0}")]
    Config(String),
}

/// How one tensor's values are grouped for affine quantization.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Granularity {
    /// One (scale, offset) for the whole tensor.
    PerTensor,
    /// One (scale, offset) per output row (`shape[0]` groups of contiguous values).
    PerRow,
}

impl Granularity {
    /// The default for a tensor of `shape`: per row for rank >= 2, per tensor otherwise.
    pub fn for_shape(shape: &[u32]) -> Self {
        if shape.len() >= 2 {
            Self::PerRow
        } else {
            Self::PerTensor
        }
    }
}

/// The precision a quantizer gives one tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Precision {
    /// Raw little-endian f32, bit exact.
    F32,
    /// Affine `bits`-bit codes.
    Affine { bits: u8, granularity: Granularity },
}

impl Precision {
    /// Bits per stored value (32 for f32).
    pub fn bits(&self) -> u8 {
        match self {
            Self::F32 => 32,
            Self::Affine { bits, .. } => *bits,
        }
    }
}

/// Scale and offset of one affine group: `deq(q) = offset + q * scale`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Affine {
    pub scale: f32,
    pub offset: f32,
}

/// Bytes needed to pack `n` values of `bits` bits (`None` on overflow).
pub fn packed_len(n: usize, bits: u8) -> Option<usize> {
    n.checked_mul(bits as usize).map(|b| b.div_ceil(8))
}

/// Appends `codes` packed at `bits` bits each, LSB first: code `i` occupies bits
/// `i*bits .. (i+1)*bits` of the little-endian bit stream. Codes are masked to `bits` bits;
/// padding bits of the last byte are zero.
pub fn pack_into(codes: &[u8], bits: u8, out: &mut Vec<u8>) -> Result<(), QuantError> {
    if !(MIN_BITS..=MAX_BITS).contains(&bits) {
        return Err(QuantError::Bits(bits));
    }
    if bits == 8 {
        out.extend_from_slice(codes);
        return Ok(());
    }
    let mask = (1u32 << bits) - 1;
    out.reserve(packed_len(codes.len(), bits).unwrap_or(0));
    // Eight codes of `bits` bits fill exactly `bits` bytes: pack whole blocks through a u64.
    let mut blocks = codes.chunks_exact(8);
    for block in &mut blocks {
        let mut word = 0u64;
        for (k, &c) in block.iter().enumerate() {
            word |= ((c as u32 & mask) as u64) << (k as u32 * bits as u32);
        }
        out.extend_from_slice(&word.to_le_bytes()[..bits as usize]);
    }
    let mut acc: u32 = 0;
    let mut nbits: u32 = 0;
    for &c in blocks.remainder() {
        acc |= (c as u32 & mask) << nbits;
        nbits += bits as u32;
        // At most 7 + 8 bits are pending, so a u32 never overflows.
        while nbits >= 8 {
            out.push(acc as u8);
            acc >>= 8;
            nbits -= 8;
        }
    }
    if nbits > 0 {
        out.push(acc as u8);
    }
    Ok(())
}

/// Packs `codes` into a new buffer; see [`pack_into`].
pub fn pack(codes: &[u8], bits: u8) -> Result<Vec<u8>, QuantError> {
    let mut out = Vec::new();
    pack_into(codes, bits, &mut out)?;
    Ok(out)
}

/// Why packed bytes could not be unpacked.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum UnpackError {
    #[error("bit width {0} is outside {MIN_BITS}..={MAX_BITS}")]
    Bits(u8),
    #[error("{n} values of {bits} bits need {expected} bytes, got {got}")]
    Length {
        n: usize,
        bits: u8,
        expected: usize,
        got: usize,
    },
    #[error("padding bits of the last byte are not zero")]
    Padding,
}

/// Checks that `packed` holds exactly `n` codes of `bits` bits with zero padding.
pub fn check_packed(packed: &[u8], bits: u8, n: usize) -> Result<(), UnpackError> {
    if !(MIN_BITS..=MAX_BITS).contains(&bits) {
        return Err(UnpackError::Bits(bits));
    }
    let expected = packed_len(n, bits).unwrap_or(usize::MAX);
    if packed.len() != expected {
        return Err(UnpackError::Length {
            n,
            bits,
            expected,
            got: packed.len(),
        });
    }
    let used = (n * bits as usize) % 8;
    if used != 0 {
        if let Some(&last) = packed.last() {
            if last >> used != 0 {
                return Err(UnpackError::Padding);
            }
        }
    }
    Ok(())
}

/// Unpacks `out.len()` codes from `packed` (checked with [`check_packed`]) into `out`.
pub fn unpack_into(packed: &[u8], bits: u8, out: &mut [u8]) -> Result<(), UnpackError> {
    let n = out.len();
    check_packed(packed, bits, n)?;
    let b = bits as usize;
    if b == 8 {
        out.copy_from_slice(packed);
        return Ok(());
    }
    let mask = (1u64 << bits) - 1;
    // Whole blocks: eight codes from `bits` bytes through a u64 (see `pack_into`).
    let mut outs = out.chunks_exact_mut(8);
    for (o, chunk) in (&mut outs).zip(packed.chunks_exact(b)) {
        let mut buf = [0u8; 8];
        buf[..b].copy_from_slice(chunk);
        let word = u64::from_le_bytes(buf);
        for (k, o) in o.iter_mut().enumerate() {
            *o = ((word >> (k * b)) & mask) as u8;
        }
    }
    // The tail (fewer than 8 codes) sits in the remaining bytes.
    let rest = outs.into_remainder();
    let mut buf = [0u8; 8];
    let tail = packed.get((n / 8) * b..).unwrap_or(&[]);
    buf[..tail.len()].copy_from_slice(tail);
    let word = u64::from_le_bytes(buf);
    for (k, o) in rest.iter_mut().enumerate() {
        *o = ((word >> (k * b)) & mask) as u8;
    }
    Ok(())
}

/// Unpacks `n` codes into a new vector.
pub fn unpack(packed: &[u8], bits: u8, n: usize) -> Result<Vec<u8>, UnpackError> {
    check_packed(packed, bits, n)?;
    let mut out = vec![0u8; n];
    unpack_into(packed, bits, &mut out)?;
    Ok(out)
}

/// Checks that every value is finite and within [`MAX_ABS_VALUE`].
pub fn check_values(tensor: &str, values: &[f32]) -> Result<(), QuantError> {
    // Fast path: one vectorisable pass (NaN fails the comparison); locate only on failure.
    if values
        .iter()
        .fold(true, |ok, v| ok & (v.abs() <= MAX_ABS_VALUE))
    {
        return Ok(());
    }
    for (index, &v) in values.iter().enumerate() {
        if !v.is_finite() {
            return Err(QuantError::NonFinite {
                tensor: tensor.to_string(),
                index,
            });
        }
        if v.abs() > MAX_ABS_VALUE {
            return Err(QuantError::OutOfRange {
                tensor: tensor.to_string(),
                index,
                value: v,
            });
        }
    }
    Ok(())
}

/// The affine parameters for a group of (checked, finite) values at `bits` bits.
pub fn affine_for(values: &[f32], bits: u8) -> Affine {
    let (lo, hi) = values
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    if values.is_empty() || hi <= lo {
        let offset = if values.is_empty() { 0.0 } else { lo };
        return Affine { scale: 0.0, offset };
    }
    let levels = ((1u32 << bits) - 1) as f64;
    let range = hi as f64 - lo as f64;
    let mut scale = (range / levels) as f32;
    // Round the scale up so that lo + levels * scale >= hi: no in-range value is clamped, which
    // is what makes the scale/2 bound hold at the top of the range too.
    if scale <= 0.0 || (scale as f64) * levels < range {
        scale = f32::from_bits(scale.to_bits() + 1);
    }
    Affine { scale, offset: lo }
}

/// Quantizes one group to codes (appended to `codes`) with the given affine parameters.
#[inline]
pub fn quantize_group(values: &[f32], a: Affine, bits: u8, codes: &mut Vec<u8>) {
    let levels = ((1u32 << bits) - 1) as f64;
    if a.scale == 0.0 {
        codes.extend(std::iter::repeat_n(0u8, values.len()));
        return;
    }
    let inv = 1.0 / a.scale as f64;
    let lo = a.offset as f64;
    let top = levels as u32;
    codes.extend(values.iter().map(|&v| {
        // v >= lo, so x >= 0 and truncating x + 0.5 is round-half-up, which equals `round()`
        // here without its libm call (baseline x86-64 has no SSE4.1 rounding instruction).
        let x = (v as f64 - lo) * inv;
        ((x.max(0.0) + 0.5) as u32).min(top) as u8
    }));
}

/// Dequantizes one code.
#[inline]
pub fn dequantize_code(code: u8, a: Affine) -> f32 {
    (a.offset as f64 + code as f64 * a.scale as f64) as f32
}

/// The largest value an affine group can dequantize to, in f64 (used to refuse forged groups
/// whose codes would overflow f32).
pub fn affine_max(a: Affine, bits: u8) -> f64 {
    a.offset as f64 + ((1u32 << bits) - 1) as f64 * a.scale as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn pack_unpack_every_width() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for bits in MIN_BITS..=MAX_BITS {
            for n in [0usize, 1, 2, 3, 7, 8, 9, 63, 64, 65, 1000] {
                let codes: Vec<u8> = (0..n)
                    .map(|_| rng.random_range(0..(1u32 << bits)) as u8)
                    .collect();
                let packed = pack(&codes, bits).unwrap();
                assert_eq!(packed.len(), packed_len(n, bits).unwrap());
                assert_eq!(
                    unpack(&packed, bits, n).unwrap(),
                    codes,
                    "bits {bits} n {n}"
                );
            }
        }
    }

    #[test]
    fn pack_layout_is_lsb_first() {
        assert_eq!(pack(&[1, 2, 3], 4).unwrap(), [0x21, 0x03]);
        assert_eq!(pack(&[0b11, 0b01, 0b10, 0b00], 2).unwrap(), [0b0010_0111]);
        assert_eq!(pack(&[0b101, 0b110, 0b111], 3).unwrap(), [0b1111_0101, 0b1]);
    }

    #[test]
    fn unpack_refuses_bad_input() {
        assert_eq!(unpack(&[0], 0, 1), Err(UnpackError::Bits(0)));
        assert_eq!(unpack(&[0], 9, 1), Err(UnpackError::Bits(9)));
        assert!(matches!(
            unpack(&[0], 4, 3),
            Err(UnpackError::Length { .. })
        ));
        assert_eq!(unpack(&[0xF0], 4, 1), Err(UnpackError::Padding));
        assert!(pack(&[1], 0).is_err());
    }

    #[test]
    fn constant_group_is_exact() {
        let v = [0.25f32; 10];
        let a = affine_for(&v, 4);
        assert_eq!(a.scale, 0.0);
        let mut codes = Vec::new();
        quantize_group(&v, a, 4, &mut codes);
        assert!(codes.iter().all(|&c| dequantize_code(c, a) == 0.25));
    }

    fn round_trip_ok(values: &[f32], bits: u8) {
        let a = affine_for(values, bits);
        let mut codes = Vec::new();
        quantize_group(values, a, bits, &mut codes);
        for (&w, &c) in values.iter().zip(&codes) {
            assert!((c as u32) < (1 << bits));
            let d = dequantize_code(c, a);
            let err = (w as f64 - d as f64).abs();
            let bound = a.scale as f64 / 2.0 + f32::EPSILON as f64 * (w.abs() as f64);
            assert!(err <= bound, "w {w} d {d} scale {} bits {bits}", a.scale);
        }
    }

    proptest! {
        #[test]
        fn pack_round_trip(bits in 1u8..=8, codes in proptest::collection::vec(any::<u8>(), 0..300)) {
            let masked: Vec<u8> = codes.iter().map(|&c| (c as u32 & ((1u32 << bits) - 1)) as u8).collect();
            let packed = pack(&codes, bits).unwrap();
            prop_assert_eq!(unpack(&packed, bits, codes.len()).unwrap(), masked);
        }

        #[test]
        fn affine_error_within_half_scale(
            bits in 2u8..=8,
            exp in -30i32..30,
            values in proptest::collection::vec(-1.0f32..1.0, 1..200),
        ) {
            let s = 2f32.powi(exp);
            let v: Vec<f32> = values.iter().map(|x| x * s).collect();
            round_trip_ok(&v, bits);
        }

        #[test]
        fn affine_extreme_ranges(bits in 2u8..=8, a in -1e30f32..1e30, b in -1e30f32..1e30) {
            round_trip_ok(&[a, b, (a + b) / 2.0], bits);
        }
    }

    fn rmse(values: &[f32], rows: usize, bits: u8, per_row: bool) -> f64 {
        let groups: Vec<&[f32]> = if per_row {
            values.chunks(values.len() / rows).collect()
        } else {
            vec![values]
        };
        let mut se = 0.0;
        for g in groups {
            let a = affine_for(g, bits);
            let mut codes = Vec::new();
            quantize_group(g, a, bits, &mut codes);
            for (&w, &c) in g.iter().zip(&codes) {
                se += (w as f64 - dequantize_code(c, a) as f64).powi(2);
            }
        }
        (se / values.len() as f64).sqrt()
    }

    /// The measurement behind the granularity choice in the module doc
    /// (`cargo test -p xface-protocol granularity_measurement -- --nocapture`).
    #[test]
    fn granularity_measurement() {
        let (rows, cols) = (128usize, 605usize);
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let bound = 1.0 / (cols as f32).sqrt();
        let init: Vec<f32> = (0..rows * cols)
            .map(|_| rng.random_range(-bound..bound))
            .collect();
        // Trained-like: each row rescaled by a log-normal factor (Box-Muller for the normal).
        let mut trained = init.clone();
        for row in trained.chunks_mut(cols) {
            let (u1, u2): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random());
            let z = (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos();
            let f = (0.5 * z).exp() as f32;
            row.iter_mut().for_each(|w| *w *= f);
        }
        for bits in [4u8, 8] {
            let (it, ir) = (
                rmse(&init, rows, bits, false),
                rmse(&init, rows, bits, true),
            );
            let (tt, tr) = (
                rmse(&trained, rows, bits, false),
                rmse(&trained, rows, bits, true),
            );
            println!(
                "bits {bits}: init tensor {it:.3e} row {ir:.3e}; trained tensor {tt:.3e} row {tr:.3e}"
            );
            assert!(ir <= it * 1.001);
            assert!(tr < tt);
        }
    }
}
