//! The parameter layout of the dueling Q-network (Eq. 1) as an ordered list of named tensors.
//!
//! Agent and core agree on the architecture through this list alone, without sharing learner
//! code: a [`ParamSet`] is a list of [`TensorSpec`]s (name and shape) plus one `Vec<f32>` of
//! values per tensor. Dense layers store `weight` as `[out, in]` row-major and `bias` as `[out]`.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Name and shape of one tensor.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct TensorSpec {
    pub name: String,
    pub shape: Vec<u32>,
}

impl TensorSpec {
    pub fn new(name: impl Into<String>, shape: &[u32]) -> Self {
        Self {
            name: name.into(),
            shape: shape.to_vec(),
        }
    }

    /// Number of elements, or `None` if the product overflows `usize`.
    pub fn checked_len(&self) -> Option<usize> {
        self.shape
            .iter()
            .try_fold(1usize, |acc, &d| acc.checked_mul(d as usize))
    }

    /// Number of elements (shapes built by this crate never overflow).
    pub fn len(&self) -> usize {
        self.checked_len().unwrap_or(usize::MAX)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// An ordered list of tensor specs: the architecture.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Architecture {
    pub tensors: Vec<TensorSpec>,
}

impl Architecture {
    /// Total parameter count.
    pub fn param_count(&self) -> usize {
        self.tensors.iter().map(TensorSpec::len).sum()
    }
}

/// The layer sizes of a dueling MLP: a shared trunk, then a value stream ending in 1 output
/// and an advantage stream ending in `actions` outputs (Eq. 1).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct DuelingSpec {
    pub input: u32,
    /// Hidden widths of the shared trunk (at least one layer).
    pub trunk: Vec<u32>,
    /// Hidden widths of the value stream before its 1-unit output (may be empty).
    pub value_hidden: Vec<u32>,
    /// Hidden widths of the advantage stream before its `actions`-unit output (may be empty).
    pub advantage_hidden: Vec<u32>,
    pub actions: u32,
}

impl DuelingSpec {
    /// The dense layers in order, as `(name prefix, in, out)`: `trunk.0`, `trunk.1`, ...,
    /// `value.0`, ..., `value.out`, `advantage.0`, ..., `advantage.out`.
    pub fn layers(&self) -> Vec<(String, u32, u32)> {
        let mut layers = Vec::new();
        let mut width = self.input;
        for (i, &h) in self.trunk.iter().enumerate() {
            layers.push((format!("trunk.{i}"), width, h));
            width = h;
        }
        let trunk_out = width;
        for (stream, hidden, out) in [
            ("value", &self.value_hidden, 1),
            ("advantage", &self.advantage_hidden, self.actions),
        ] {
            let mut w = trunk_out;
            for (i, &h) in hidden.iter().enumerate() {
                layers.push((format!("{stream}.{i}"), w, h));
                w = h;
            }
            layers.push((format!("{stream}.out"), w, out));
        }
        layers
    }

    /// The architecture: per dense layer `NAME.weight` `[out, in]` then `NAME.bias` `[out]`.
    pub fn architecture(&self) -> Architecture {
        let tensors = self
            .layers()
            .into_iter()
            .flat_map(|(name, fan_in, fan_out)| {
                [
                    TensorSpec::new(format!("{name}.weight"), &[fan_out, fan_in]),
                    TensorSpec::new(format!("{name}.bias"), &[fan_out]),
                ]
            })
            .collect();
        Architecture { tensors }
    }
}

impl DuelingSpec {
    /// Recovers the layer sizes from an architecture written by [`DuelingSpec::architecture`]
    /// (a model file), or `None` when it is not such a dueling network.
    pub fn from_architecture(arch: &Architecture) -> Option<DuelingSpec> {
        let weights: Vec<(&str, u32, u32)> = arch
            .tensors
            .iter()
            .filter_map(|t| {
                let name = t.name.strip_suffix(".weight")?;
                match t.shape[..] {
                    [out, fan_in] => Some((name, fan_in, out)),
                    _ => None,
                }
            })
            .collect();
        let input = weights.first()?.1;
        let hidden = |prefix: &str| -> Vec<u32> {
            weights
                .iter()
                .filter(|(n, _, _)| {
                    n.strip_prefix(prefix)
                        .is_some_and(|rest| rest.parse::<u32>().is_ok())
                })
                .map(|&(_, _, out)| out)
                .collect()
        };
        let actions = weights
            .iter()
            .find(|(n, _, _)| *n == "advantage.out")
            .map(|&(_, _, out)| out)?;
        let spec = DuelingSpec {
            input,
            trunk: hidden("trunk."),
            value_hidden: hidden("value."),
            advantage_hidden: hidden("advantage."),
            actions,
        };
        (spec.architecture() == *arch && !spec.trunk.is_empty()).then_some(spec)
    }
}

/// Why a set of values does not fit an architecture.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum LayoutError {
    #[error("expected {expected} tensors, got {got}")]
    TensorCount { expected: usize, got: usize },
    #[error("tensor `{name}` should have {expected} values, has {got}")]
    TensorLen {
        name: String,
        expected: usize,
        got: usize,
    },
    #[error("architecture mismatch at tensor {index}: expected `{expected}`, got `{got}`")]
    Mismatch {
        index: usize,
        expected: String,
        got: String,
    },
}

/// Parameters: an architecture and the values of each tensor, in order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParamSet {
    pub arch: Architecture,
    pub values: Vec<Vec<f32>>,
}

impl ParamSet {
    /// Builds a set after checking that every tensor has the length its shape says.
    pub fn new(arch: Architecture, values: Vec<Vec<f32>>) -> Result<Self, LayoutError> {
        if arch.tensors.len() != values.len() {
            return Err(LayoutError::TensorCount {
                expected: arch.tensors.len(),
                got: values.len(),
            });
        }
        for (spec, v) in arch.tensors.iter().zip(&values) {
            if spec.checked_len() != Some(v.len()) {
                return Err(LayoutError::TensorLen {
                    name: spec.name.clone(),
                    expected: spec.len(),
                    got: v.len(),
                });
            }
        }
        Ok(Self { arch, values })
    }

    /// All zeros for `arch`.
    pub fn zeros(arch: Architecture) -> Self {
        let values = arch.tensors.iter().map(|t| vec![0.0; t.len()]).collect();
        Self { arch, values }
    }

    /// Checks that `other` has exactly this architecture (names and shapes, in order).
    pub fn check_same_arch(&self, other: &Architecture) -> Result<(), LayoutError> {
        if self.arch.tensors.len() != other.tensors.len() {
            return Err(LayoutError::TensorCount {
                expected: self.arch.tensors.len(),
                got: other.tensors.len(),
            });
        }
        for (index, (a, b)) in self.arch.tensors.iter().zip(&other.tensors).enumerate() {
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

    pub fn param_count(&self) -> usize {
        self.values.iter().map(Vec::len).sum()
    }

    /// Iterates over every value of every tensor, in order.
    pub fn flat(&self) -> impl Iterator<Item = f32> + '_ {
        self.values.iter().flat_map(|v| v.iter().copied())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> DuelingSpec {
        DuelingSpec {
            input: 605,
            trunk: vec![128, 64],
            value_hidden: vec![],
            advantage_hidden: vec![],
            actions: 5,
        }
    }

    #[test]
    fn dueling_layout_names_and_counts() {
        let arch = spec().architecture();
        let names: Vec<_> = arch.tensors.iter().map(|t| t.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "trunk.0.weight",
                "trunk.0.bias",
                "trunk.1.weight",
                "trunk.1.bias",
                "value.out.weight",
                "value.out.bias",
                "advantage.out.weight",
                "advantage.out.bias"
            ]
        );
        // 605*128+128 + 128*64+64 + 64+1 + 64*5+5
        assert_eq!(arch.param_count(), 77_568 + 8_256 + 65 + 325);
    }

    #[test]
    fn spec_is_recovered_from_its_architecture() {
        let mut s = spec();
        s.value_hidden = vec![32];
        assert_eq!(
            DuelingSpec::from_architecture(&s.architecture()),
            Some(s.clone())
        );
        let mut arch = s.architecture();
        arch.tensors.pop();
        assert_eq!(DuelingSpec::from_architecture(&arch), None);
    }

    #[test]
    fn wrong_lengths_are_refused() {
        let arch = spec().architecture();
        let mut values: Vec<Vec<f32>> = arch.tensors.iter().map(|t| vec![0.0; t.len()]).collect();
        values[3].pop();
        assert!(matches!(
            ParamSet::new(arch, values),
            Err(LayoutError::TensorLen { .. })
        ));
    }
}
