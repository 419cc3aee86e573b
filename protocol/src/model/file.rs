//! The `.xfm` model file: an architecture, one quantized tensor per spec, and metadata.
//!
//! Layout (framing by [`crate::codec`]):
//!
//! ```text
//! "XFM\0" | version u16 LE (= FORMAT_VERSION) | body length u32 LE | postcard body | CRC32
//! body = ModelMeta, Architecture (names, shapes), [QuantTensor; tensors]
//! QuantTensor = Encoding (F32 | Affine { bits, groups: [(scale f32, offset f32)] }), payload
//! ```
//!
//! Payload: for `F32` the little-endian f32 values; for `Affine` the codes packed LSB first at
//! `bits` bits ([`crate::model::quant::pack`]), one group per output row or one per tensor, groups
//! contiguous. The served global model is this same file; its version is
//! [`ModelMeta::model_version`].
//!
//! Invariants checked on decode, before any per-tensor allocation: at most [`MAX_TENSORS`]
//! tensors, rank <= [`MAX_RANK`], names unique, non-empty and at most [`MAX_NAME_LEN`] bytes,
//! at most [`MAX_PARAMS`] values in total, every payload exactly as long as its shape and
//! width say, every scale, offset and f32 value finite (and every dequantized value too), and,
//! when the caller gives one, the expected architecture.

use serde::{Deserialize, Serialize};

use crate::codec::{self, DecodeError, EncodeError};
use crate::model::params::{Architecture, LayoutError, ParamSet};
use crate::model::quant::{self, Affine, Granularity, Precision, QuantError};

/// First four bytes of every model file.
pub const MAGIC: [u8; 4] = *b"XFM\0";
/// The body layout this build writes and reads.
pub const FORMAT_VERSION: u16 = 1;
/// Most parameters a file may declare (16 MiB of f32): ~160x the default network.
pub const MAX_PARAMS: usize = 1 << 22;
/// Most tensors a file may declare.
pub const MAX_TENSORS: usize = 256;
/// Highest tensor rank accepted.
pub const MAX_RANK: usize = 4;
/// Longest tensor name, in bytes.
pub const MAX_NAME_LEN: usize = 128;
/// Longest metadata string, in bytes.
pub const MAX_META_LEN: usize = 256;
/// Largest file accepted: all parameters as f32 plus room for names and scales.
pub const MAX_FILE_BYTES: usize = 4 * MAX_PARAMS + (1 << 20);

/// Descriptive fields; none of them affects the values.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ModelMeta {
    /// Global model version (0 for a model that never went through a federation round).
    pub model_version: u64,
    /// `f32`, `uniform8` or `aasq` (free text from other writers).
    pub scheme: String,
    /// The program that wrote the file.
    pub created_by: String,
    /// The `sigma_j` AASQ used per layer (name prefix), so a file can be re-quantized with the
    /// same bit allocation; empty when unknown.
    pub layer_sigmas: Vec<(String, f32)>,
}

/// How one tensor's payload is encoded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Encoding {
    /// Little-endian f32 values.
    F32,
    /// Affine codes of `bits` bits; `groups` has 1 entry (per tensor) or `shape[0]` (per row).
    Affine { bits: u8, groups: Vec<Affine> },
}

/// One tensor as stored.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QuantTensor {
    pub encoding: Encoding,
    #[serde(with = "crate::codec::bytes")]
    pub payload: Vec<u8>,
}

impl QuantTensor {
    /// Bits per value (32 for f32).
    pub fn bits(&self) -> u8 {
        match &self.encoding {
            Encoding::F32 => 32,
            Encoding::Affine { bits, .. } => *bits,
        }
    }
}

/// A decoded (or freshly quantized) model file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QuantModel {
    pub meta: ModelMeta,
    pub arch: Architecture,
    pub tensors: Vec<QuantTensor>,
}

impl QuantModel {
    /// Quantizes `params` with one [`Precision`] per tensor.
    pub fn quantize(
        params: &ParamSet,
        precisions: &[Precision],
        meta: ModelMeta,
    ) -> Result<Self, QuantError> {
        if precisions.len() != params.arch.tensors.len() || params.values.len() != precisions.len()
        {
            return Err(QuantError::Config(format!(
                "{} precisions for {} tensors",
                precisions.len(),
                params.arch.tensors.len()
            )));
        }
        let mut tensors = Vec::with_capacity(precisions.len());
        let mut codes = Vec::new();
        for ((spec, values), prec) in params
            .arch
            .tensors
            .iter()
            .zip(&params.values)
            .zip(precisions)
        {
            quant::check_values(&spec.name, values)?;
            let t = match *prec {
                Precision::F32 => QuantTensor {
                    encoding: Encoding::F32,
                    payload: {
                        let mut b = vec![0u8; values.len() * 4];
                        for (o, v) in b.chunks_exact_mut(4).zip(values) {
                            o.copy_from_slice(&v.to_le_bytes());
                        }
                        b
                    },
                },
                Precision::Affine { bits, granularity } => {
                    if !(quant::MIN_BITS..=quant::MAX_BITS).contains(&bits) {
                        return Err(QuantError::Bits(bits));
                    }
                    let rows = match granularity {
                        Granularity::PerRow if spec.shape.len() >= 2 && !values.is_empty() => {
                            spec.shape[0] as usize
                        }
                        _ => 1,
                    };
                    let row_len = values.len() / rows.max(1);
                    codes.clear();
                    let mut groups = Vec::with_capacity(rows);
                    for g in values.chunks(row_len.max(1)) {
                        let a = quant::affine_for(g, bits);
                        quant::quantize_group(g, a, bits, &mut codes);
                        groups.push(a);
                    }
                    if groups.is_empty() {
                        groups.push(Affine {
                            scale: 0.0,
                            offset: 0.0,
                        });
                    }
                    QuantTensor {
                        encoding: Encoding::Affine { bits, groups },
                        payload: quant::pack(&codes, bits)?,
                    }
                }
            };
            tensors.push(t);
        }
        Ok(Self {
            meta,
            arch: params.arch.clone(),
            tensors,
        })
    }

    /// Every tensor as f32 (bit exact).
    pub fn f32(params: &ParamSet, meta: ModelMeta) -> Result<Self, QuantError> {
        let p = vec![Precision::F32; params.arch.tensors.len()];
        Self::quantize(
            params,
            &p,
            ModelMeta {
                scheme: "f32".into(),
                ..meta
            },
        )
    }

    /// Every tensor at 8 bits (weights per row, biases per tensor).
    pub fn uniform8(params: &ParamSet, meta: ModelMeta) -> Result<Self, QuantError> {
        let p: Vec<_> = params
            .arch
            .tensors
            .iter()
            .map(|t| Precision::Affine {
                bits: 8,
                granularity: Granularity::for_shape(&t.shape),
            })
            .collect();
        Self::quantize(
            params,
            &p,
            ModelMeta {
                scheme: "uniform8".into(),
                ..meta
            },
        )
    }

    /// Parameter count.
    pub fn param_count(&self) -> usize {
        self.arch.param_count()
    }

    /// Dequantizes every tensor. Never fails on a model that passed [`Self::validate`].
    pub fn dequantize(&self) -> Result<ParamSet, DecodeError> {
        self.validate()?;
        self.dequantize_validated()
    }

    fn dequantize_validated(&self) -> Result<ParamSet, DecodeError> {
        let mut values = Vec::with_capacity(self.tensors.len());
        // One code buffer for all tensors, sized by the largest.
        let mut codes: Vec<u8> = Vec::new();
        for (spec, t) in self.arch.tensors.iter().zip(&self.tensors) {
            let n = spec.len();
            let mut out = vec![0f32; n];
            match &t.encoding {
                Encoding::F32 => {
                    for (o, c) in out.iter_mut().zip(t.payload.chunks_exact(4)) {
                        *o = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                    }
                }
                Encoding::Affine { bits, groups } => {
                    codes.resize(n, 0);
                    quant::unpack_into(&t.payload, *bits, &mut codes[..n])
                        .map_err(|e| DecodeError::Malformed(format!("`{}`: {e}", spec.name)))?;
                    let group_len = (n / groups.len().max(1)).max(1);
                    for ((o, c), a) in out
                        .chunks_mut(group_len)
                        .zip(codes[..n].chunks(group_len))
                        .zip(groups)
                    {
                        let (off, sc) = (a.offset as f64, a.scale as f64);
                        for (o, &c) in o.iter_mut().zip(c) {
                            *o = (off + c as f64 * sc) as f32;
                        }
                    }
                }
            }
            values.push(out);
        }
        ParamSet::new(self.arch.clone(), values).map_err(DecodeError::Architecture)
    }

    /// Checks every structural invariant listed in the module doc.
    pub fn validate(&self) -> Result<(), DecodeError> {
        let m = |s: String| DecodeError::Malformed(s);
        for (what, s) in [
            ("scheme", &self.meta.scheme),
            ("created_by", &self.meta.created_by),
        ] {
            if s.len() > MAX_META_LEN {
                return Err(m(format!(
                    "metadata `{what}` longer than {MAX_META_LEN} bytes"
                )));
            }
        }
        if self.meta.layer_sigmas.len() > MAX_TENSORS {
            return Err(m("too many layer sigmas".into()));
        }
        for (name, s) in &self.meta.layer_sigmas {
            if name.len() > MAX_NAME_LEN {
                return Err(m("layer sigma name too long".into()));
            }
            if !s.is_finite() {
                return Err(DecodeError::NonFinite {
                    field: format!("layer_sigmas.{name}"),
                });
            }
        }
        let specs = &self.arch.tensors;
        if specs.len() > MAX_TENSORS {
            return Err(m(format!("{} tensors, at most {MAX_TENSORS}", specs.len())));
        }
        if specs.len() != self.tensors.len() {
            return Err(m(format!(
                "{} tensor specs but {} tensors",
                specs.len(),
                self.tensors.len()
            )));
        }
        let mut total = 0usize;
        for (i, spec) in specs.iter().enumerate() {
            if spec.name.is_empty() || spec.name.len() > MAX_NAME_LEN {
                return Err(m(format!(
                    "tensor {i}: name empty or over {MAX_NAME_LEN} bytes"
                )));
            }
            if specs[..i].iter().any(|s| s.name == spec.name) {
                return Err(m(format!("duplicate tensor name `{}`", spec.name)));
            }
            if spec.shape.is_empty() || spec.shape.len() > MAX_RANK {
                return Err(m(format!("`{}`: rank must be 1..={MAX_RANK}", spec.name)));
            }
            let n = spec.checked_len().unwrap_or(usize::MAX);
            total = total.saturating_add(n);
            if total > MAX_PARAMS {
                return Err(DecodeError::TooManyParams {
                    count: total,
                    max: MAX_PARAMS,
                });
            }
        }
        for (spec, t) in specs.iter().zip(&self.tensors) {
            let n = spec.len();
            match &t.encoding {
                Encoding::F32 => {
                    if t.payload.len() != n * 4 {
                        return Err(m(format!(
                            "`{}`: f32 payload of {} bytes for {n} values",
                            spec.name,
                            t.payload.len()
                        )));
                    }
                    let finite = t
                        .payload
                        .chunks_exact(4)
                        .all(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]).is_finite());
                    if !finite {
                        return Err(DecodeError::NonFinite {
                            field: spec.name.clone(),
                        });
                    }
                }
                Encoding::Affine { bits, groups } => {
                    quant::check_packed(&t.payload, *bits, n)
                        .map_err(|e| m(format!("`{}`: {e}", spec.name)))?;
                    let g = groups.len();
                    let rows_ok = g == 1 || (n > 0 && g == spec.shape[0] as usize && n % g == 0);
                    if !rows_ok {
                        return Err(m(format!(
                            "`{}`: {g} quantization groups for shape {:?}",
                            spec.name, spec.shape
                        )));
                    }
                    for a in groups {
                        let top = quant::affine_max(*a, *bits);
                        let ok = a.scale.is_finite()
                            && a.offset.is_finite()
                            && a.scale >= 0.0
                            && top <= f32::MAX as f64;
                        if !ok {
                            return Err(DecodeError::NonFinite {
                                field: format!("{}.scale", spec.name),
                            });
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// Encodes the model file.
    pub fn to_bytes(&self) -> Result<Vec<u8>, EncodeError> {
        codec::encode_framed(MAGIC, FORMAT_VERSION, self)
    }

    /// Decodes and validates a model file; with `expected`, also checks the architecture.
    pub fn from_bytes(bytes: &[u8], expected: Option<&Architecture>) -> Result<Self, DecodeError> {
        let model: Self = codec::decode_framed(bytes, MAGIC, FORMAT_VERSION, MAX_FILE_BYTES)?;
        model.validate()?;
        if let Some(expected) = expected {
            check_arch(expected, &model.arch)?;
        }
        Ok(model)
    }
}

/// Checks that `got` is exactly `expected` (names and shapes, in order), without allocating a
/// parameter set.
pub fn check_arch(expected: &Architecture, got: &Architecture) -> Result<(), LayoutError> {
    if expected.tensors.len() != got.tensors.len() {
        return Err(LayoutError::TensorCount {
            expected: expected.tensors.len(),
            got: got.tensors.len(),
        });
    }
    for (index, (a, b)) in expected.tensors.iter().zip(&got.tensors).enumerate() {
        if a != b {
            return Err(LayoutError::Mismatch {
                index,
                expected: format!("{} {:?}", a.name, a.shape),
                got: format!("{} {:?}", b.name, b.shape),
            });
        }
    }
    Ok(())
}

/// Decodes a model file straight to parameters.
pub fn decode_params(
    bytes: &[u8],
    expected: Option<&Architecture>,
) -> Result<ParamSet, DecodeError> {
    QuantModel::from_bytes(bytes, expected)?.dequantize_validated()
}

#[cfg(test)]
pub(crate) mod tests;
