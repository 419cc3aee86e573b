//! AASQ, Adaptive Action-Set Quantization (Eq. 4): per layer `j`,
//! `b_j = round(b_min + (b_max - b_min) * sigma_j^p)`, defaults `b_min = 4`, `b_max = 8`,
//! `p = 0.5` ([`AasqConfig`]).
//!
//! A layer is the `NAME.weight` / `NAME.bias` pair sharing the prefix `NAME`; the weight gets
//! `b_j`, the bias [`AasqConfig::bias_bits`] (8 by default: biases are under 1 % of the
//! parameters, and a bias error shifts every output of the layer for every state).
//!
//! # sigma_j
//!
//! [`LayerActivityWindow`] keeps the last `capacity` output vectors of every layer (for the
//! output layers, the value and the per-action advantages, i.e. the Q-value streams). For layer
//! `j` with outputs `y_jk` (`k` over its neurons):
//!
//! `s_j = sqrt(mean_k Var_t(y_jk))`, the RMS over neurons of each neuron's standard deviation
//! over the window, and `sigma_j = s_j / max_l s_l`.
//!
//! So the layer whose outputs move most across recent states gets `b_max`, a layer whose
//! outputs barely change gets close to `b_min`, and the result lies in `[0, 1]` by
//! construction. Dividing by the maximum (rather than, say, a coefficient of variation) keeps
//! sigma well defined for zero-mean outputs and follows the paper's "normalised standard
//! deviation"; it is relative, so it ranks layers within one network at one time. If every
//! layer is constant (max `s = 0`) every sigma is 0; with fewer than 2 observations there is
//! no estimate ([`LayerActivityWindow::sigmas`] returns `None`).
//!
//! # Without activity statistics
//!
//! Offline re-quantization (`xface-train quantize --scheme aasq`) uses, in this order:
//! 1. the sigmas stored in the file's [`ModelMeta::layer_sigmas`] (the learner writes the ones it
//!    used), so re-quantizing reproduces the learner's bit allocation;
//! 2. otherwise [`sigmas_from_weights`]: the same max-normalisation applied to the standard
//!    deviation of each layer's weight tensor, a proxy for how strongly the layer's outputs vary.
//!
//! Measured (`model::file::tests::reference_file_sizes`, Kaiming-uniform weights, input 605, trunk
//! [128, 64], 86,214 parameters): the fallback gives `trunk.0` sigma 0.33, so 6 bits, and a
//! 67.7 KB file (uniform8 88.0 KB, f32 345 KB). Reaching 64 KiB needs `trunk.0` (90 % of the
//! parameters) at 5 bits, i.e. sigma < 0.14: expected once trained Q-value heads vary more than
//! the trunk, or with `p = 1` (58.1 KB).

use crate::model::file::{ModelMeta, QuantModel};
use crate::model::params::{Architecture, ParamSet};
use crate::model::quant::{Granularity, Precision, QuantError};

/// Eq. 4's constants and how biases are treated.
#[derive(Clone, Debug, PartialEq)]
pub struct AasqConfig {
    pub b_min: u8,
    pub b_max: u8,
    pub p: f64,
    /// Bits for bias (and other rank-1) tensors; `None` gives them the layer's `b_j`.
    pub bias_bits: Option<u8>,
}

impl Default for AasqConfig {
    fn default() -> Self {
        Self {
            b_min: 4,
            b_max: 8,
            p: 0.5,
            bias_bits: Some(8),
        }
    }
}

impl AasqConfig {
    /// Checks `2 <= b_min <= b_max <= 8`, `p > 0` and finite, bias bits in 2..=8.
    pub fn validate(&self) -> Result<(), QuantError> {
        let ok_bits = |b: u8| (2..=8).contains(&b);
        if !ok_bits(self.b_min) || !ok_bits(self.b_max) || self.b_min > self.b_max {
            return Err(QuantError::Config(format!(
                "need 2 <= b_min <= b_max <= 8, got {}..{}",
                self.b_min, self.b_max
            )));
        }
        if !(self.p.is_finite() && self.p > 0.0) {
            return Err(QuantError::Config(format!("p must be > 0, got {}", self.p)));
        }
        if let Some(b) = self.bias_bits {
            if !ok_bits(b) {
                return Err(QuantError::Config(format!("bias bits {b} outside 2..=8")));
            }
        }
        Ok(())
    }

    /// Eq. 4 for one layer. `sigma` is clamped to `[0, 1]`; a NaN sigma gets `b_max`
    /// (unknown activity is treated as important).
    pub fn bits_for(&self, sigma: f64) -> u8 {
        let s = if sigma.is_nan() {
            1.0
        } else {
            sigma.clamp(0.0, 1.0)
        };
        let b = self.b_min as f64 + (self.b_max - self.b_min) as f64 * s.powf(self.p);
        (b.round() as u8).clamp(self.b_min, self.b_max)
    }
}

/// The layer a tensor belongs to: its name without `.weight` / `.bias`.
pub fn layer_of(tensor: &str) -> &str {
    tensor
        .strip_suffix(".weight")
        .or_else(|| tensor.strip_suffix(".bias"))
        .unwrap_or(tensor)
}

/// The layer prefixes of `arch`, in first-appearance order.
pub fn layers(arch: &Architecture) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for t in &arch.tensors {
        let l = layer_of(&t.name);
        if !out.iter().any(|o| o == l) {
            out.push(l.to_string());
        }
    }
    out
}

/// Per tensor precision from per layer sigmas (`(layer prefix, sigma)`); every layer of
/// `arch` must have a sigma.
pub fn plan(
    arch: &Architecture,
    sigmas: &[(String, f32)],
    cfg: &AasqConfig,
) -> Result<Vec<Precision>, QuantError> {
    cfg.validate()?;
    arch.tensors
        .iter()
        .map(|t| {
            let layer = layer_of(&t.name);
            let sigma = sigmas
                .iter()
                .find(|(n, _)| n == layer)
                .map(|&(_, s)| s)
                .ok_or_else(|| QuantError::Config(format!("no sigma for layer `{layer}`")))?;
            let granularity = Granularity::for_shape(&t.shape);
            let bits = match (t.shape.len(), cfg.bias_bits) {
                (1, Some(b)) => b,
                _ => cfg.bits_for(sigma as f64),
            };
            Ok(Precision::Affine { bits, granularity })
        })
        .collect()
}

/// Quantizes with AASQ and records the sigmas used in the metadata.
pub fn quantize(
    params: &ParamSet,
    sigmas: &[(String, f32)],
    cfg: &AasqConfig,
    meta: ModelMeta,
) -> Result<QuantModel, QuantError> {
    let precisions = plan(&params.arch, sigmas, cfg)?;
    let meta = ModelMeta {
        scheme: "aasq".into(),
        layer_sigmas: sigmas.to_vec(),
        ..meta
    };
    QuantModel::quantize(params, &precisions, meta)
}

/// Max-normalises per-layer standard deviations into sigmas in `[0, 1]`.
fn normalise(layers: Vec<String>, stds: Vec<f64>) -> Vec<(String, f32)> {
    let max = stds.iter().copied().fold(0.0f64, f64::max);
    layers
        .into_iter()
        .zip(stds)
        .map(|(l, s)| {
            let sigma = if max > 0.0 { s / max } else { 0.0 };
            (l, sigma.clamp(0.0, 1.0) as f32)
        })
        .collect()
}

/// The fallback sigmas when no activity was observed: per layer, the standard deviation of its
/// weight tensor (the first tensor of rank >= 2 in the layer; a layer without one counts as 0),
/// max-normalised over layers.
pub fn sigmas_from_weights(params: &ParamSet) -> Vec<(String, f32)> {
    let names = layers(&params.arch);
    let stds = names
        .iter()
        .map(|l| {
            params
                .arch
                .tensors
                .iter()
                .zip(&params.values)
                .find(|(t, _)| layer_of(&t.name) == l && t.shape.len() >= 2)
                .map(|(_, v)| std_of(v.iter().map(|&x| x as f64), v.len()))
                .unwrap_or(0.0)
        })
        .collect();
    normalise(names, stds)
}

fn std_of(values: impl Iterator<Item = f64> + Clone, n: usize) -> f64 {
    if n < 2 {
        return 0.0;
    }
    let mean = values.clone().sum::<f64>() / n as f64;
    let var = values.map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
    var.sqrt()
}

/// Why an observation was refused.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ActivityError {
    #[error("expected {expected} layer outputs, got {got}")]
    LayerCount { expected: usize, got: usize },
    #[error("layer `{layer}` output has {got} values, expected {expected}")]
    Width {
        layer: String,
        expected: usize,
        got: usize,
    },
    #[error("layer `{layer}` output holds a non-finite value")]
    NonFinite { layer: String },
    #[error("window capacity must be at least 2")]
    Capacity,
}

/// A fixed-capacity ring buffer of every layer's recent outputs, for `sigma_j`.
///
/// All storage is allocated in [`Self::new`]; [`Self::push`] copies into it (no allocation).
/// Statistics are computed on demand with a two-pass f64 mean/variance over the window, which
/// is exact and cheap at the once-per-round rate sigmas are needed.
#[derive(Clone, Debug)]
pub struct LayerActivityWindow {
    names: Vec<String>,
    widths: Vec<usize>,
    /// Per layer `capacity * width` values; observation `t` of layer `j` at `t * width`.
    rings: Vec<Vec<f32>>,
    capacity: usize,
    len: usize,
    head: usize,
}

impl LayerActivityWindow {
    /// A window over layers `(name prefix, output width)`, holding `capacity` observations.
    pub fn new(layers: &[(String, usize)], capacity: usize) -> Result<Self, ActivityError> {
        if capacity < 2 {
            return Err(ActivityError::Capacity);
        }
        Ok(Self {
            names: layers.iter().map(|(n, _)| n.clone()).collect(),
            widths: layers.iter().map(|&(_, w)| w).collect(),
            rings: layers
                .iter()
                .map(|&(_, w)| vec![0.0; w * capacity])
                .collect(),
            capacity,
            len: 0,
            head: 0,
        })
    }

    /// A window over the dense layers of a dueling network, in [`DuelingSpec::layers`] order.
    ///
    /// [`DuelingSpec::layers`]: crate::model::params::DuelingSpec::layers
    pub fn for_dueling(
        spec: &crate::model::params::DuelingSpec,
        capacity: usize,
    ) -> Result<Self, ActivityError> {
        let layers: Vec<(String, usize)> = spec
            .layers()
            .into_iter()
            .map(|(n, _, out)| (n, out as usize))
            .collect();
        Self::new(&layers, capacity)
    }

    /// Layer names, in the order [`Self::push`] expects outputs.
    pub fn layer_names(&self) -> &[String] {
        &self.names
    }

    /// Observations held (at most the capacity).
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Records one observed state: `outputs[j]` is layer `j`'s output vector. Refused whole
    /// (nothing recorded) if any layer has the wrong width or a non-finite value.
    pub fn push(&mut self, outputs: &[&[f32]]) -> Result<(), ActivityError> {
        if outputs.len() != self.names.len() {
            return Err(ActivityError::LayerCount {
                expected: self.names.len(),
                got: outputs.len(),
            });
        }
        for (j, out) in outputs.iter().enumerate() {
            if out.len() != self.widths[j] {
                return Err(ActivityError::Width {
                    layer: self.names[j].clone(),
                    expected: self.widths[j],
                    got: out.len(),
                });
            }
            if !out.iter().all(|v| v.is_finite()) {
                return Err(ActivityError::NonFinite {
                    layer: self.names[j].clone(),
                });
            }
        }
        for ((ring, &w), out) in self.rings.iter_mut().zip(&self.widths).zip(outputs) {
            ring[self.head * w..(self.head + 1) * w].copy_from_slice(out);
        }
        self.head = (self.head + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        Ok(())
    }

    /// `s_j` per layer: RMS over neurons of the per-neuron standard deviation over the window.
    pub fn layer_stds(&self) -> Vec<f64> {
        let n = self.len;
        self.rings
            .iter()
            .zip(&self.widths)
            .map(|(ring, &w)| {
                if n < 2 || w == 0 {
                    return 0.0;
                }
                // Only the first `n` slots are filled until the ring wraps; order is irrelevant.
                let obs = &ring[..n * w];
                let mut var_sum = 0.0f64;
                for k in 0..w {
                    let col = obs.iter().skip(k).step_by(w).map(|&v| v as f64);
                    let mean = col.clone().sum::<f64>() / n as f64;
                    var_sum += col.map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
                }
                (var_sum / w as f64).sqrt()
            })
            .collect()
    }

    /// `sigma_j` in `[0, 1]` per layer (see the module doc), or `None` before 2 observations.
    pub fn sigmas(&self) -> Option<Vec<(String, f32)>> {
        if self.len < 2 {
            return None;
        }
        Some(normalise(self.names.clone(), self.layer_stds()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::params::DuelingSpec;

    fn spec() -> DuelingSpec {
        DuelingSpec {
            input: 6,
            trunk: vec![4],
            value_hidden: vec![],
            advantage_hidden: vec![],
            actions: 3,
        }
    }

    #[test]
    fn eq4_bits() {
        let c = AasqConfig::default();
        assert_eq!(c.bits_for(0.0), 4);
        assert_eq!(c.bits_for(1.0), 8);
        assert_eq!(c.bits_for(0.25), 6); // 4 + 4 * 0.5
        assert_eq!(c.bits_for(2.0), 8);
        assert_eq!(c.bits_for(-1.0), 4);
        assert_eq!(c.bits_for(f64::NAN), 8);
        let c = AasqConfig {
            b_min: 2,
            b_max: 6,
            p: 1.0,
            bias_bits: None,
        };
        assert_eq!(c.bits_for(0.5), 4);
        assert!(
            AasqConfig {
                b_min: 9,
                ..c.clone()
            }
            .validate()
            .is_err()
        );
        assert!(
            AasqConfig {
                b_min: 7,
                ..c.clone()
            }
            .validate()
            .is_err()
        );
        assert!(AasqConfig { p: 0.0, ..c }.validate().is_err());
    }

    #[test]
    fn window_sigmas() {
        let mut w = LayerActivityWindow::for_dueling(&spec(), 4).unwrap();
        assert_eq!(w.layer_names(), ["trunk.0", "value.out", "advantage.out"]);
        assert!(w.sigmas().is_none());
        // trunk constant, value varies by +-1, advantage by +-2.
        for t in 0..10 {
            let s = if t % 2 == 0 { 1.0 } else { -1.0 };
            let trunk = [0.5f32; 4];
            let value = [s];
            let adv = [2.0 * s, -2.0 * s, 2.0 * s];
            w.push(&[&trunk, &value, &adv]).unwrap();
        }
        assert_eq!(w.len(), 4);
        let stds = w.layer_stds();
        assert!((stds[0]).abs() < 1e-12);
        assert!((stds[1] - 1.0).abs() < 1e-12);
        assert!((stds[2] - 2.0).abs() < 1e-12);
        let sig = w.sigmas().unwrap();
        assert_eq!(sig[0].1, 0.0);
        assert_eq!(sig[1].1, 0.5);
        assert_eq!(sig[2].1, 1.0);
        assert!(w.push(&[&[0.0; 4], &[0.0]]).is_err());
        assert!(w.push(&[&[0.0; 3], &[0.0], &[0.0; 3]]).is_err());
        assert!(w.push(&[&[f32::NAN; 4], &[0.0], &[0.0; 3]]).is_err());
        assert!(LayerActivityWindow::new(&[], 1).is_err());
    }

    #[test]
    fn window_forgets_old_observations() {
        let mut w = LayerActivityWindow::new(&[("a".into(), 1)], 3).unwrap();
        for v in [100.0f32, -100.0, 1.0, 1.0, 1.0] {
            w.push(&[&[v]]).unwrap();
        }
        assert_eq!(w.layer_stds()[0], 0.0);
        assert_eq!(w.sigmas().unwrap()[0].1, 0.0);
    }

    #[test]
    fn plan_and_fallback() {
        let arch = spec().architecture();
        let mut p = ParamSet::zeros(arch.clone());
        // Weight std: trunk 1, value 0.5, advantage 0 (constant).
        p.values[0]
            .iter_mut()
            .enumerate()
            .for_each(|(i, v)| *v = if i % 2 == 0 { 1.0 } else { -1.0 });
        p.values[2]
            .iter_mut()
            .enumerate()
            .for_each(|(i, v)| *v = if i % 2 == 0 { 0.5 } else { -0.5 });
        let sig = sigmas_from_weights(&p);
        assert_eq!(
            sig,
            [
                ("trunk.0".into(), 1.0),
                ("value.out".into(), 0.5),
                ("advantage.out".into(), 0.0)
            ]
        );
        let plan = plan(&arch, &sig, &AasqConfig::default()).unwrap();
        let bits: Vec<u8> = plan.iter().map(Precision::bits).collect();
        // weight b_j, bias 8; 4 + 4 * sqrt(0.5) = 6.83 -> 7.
        assert_eq!(bits, [8, 8, 7, 8, 4, 8]);
        assert!(super::plan(&arch, &sig[..1], &AasqConfig::default()).is_err());
        let m = quantize(&p, &sig, &AasqConfig::default(), ModelMeta::default()).unwrap();
        assert_eq!(m.meta.scheme, "aasq");
        assert_eq!(m.meta.layer_sigmas, sig);
    }
}
