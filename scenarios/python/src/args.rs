//! What every class shares: the scenarios by name, the settings from Python's keywords,
//! the errors as Python exceptions, and reading an action array.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard};

use numpy::{PyArrayDescrMethods, PyReadonlyArrayDyn, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use xface_protocol::picture::grid::Action;
use xface_scenarios::env::{EnvConfig, EnvError, RewardWeights};
use xface_scenarios::metrics::Metrics;
use xface_scenarios::truth::WorldFile;

/// The evaluation scenarios, embedded so that an installed wheel needs no checkout.
pub(crate) const EVALUATION: [(&str, &str); 4] = [
    ("A", include_str!("../../eval/A.toml")),
    ("B", include_str!("../../eval/B.toml")),
    ("C", include_str!("../../eval/C.toml")),
    ("D", include_str!("../../eval/D.toml")),
];

pub(crate) fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

pub(crate) fn env_error(e: EnvError) -> PyErr {
    value_error(e)
}

/// `A`-`D` (embedded) or a scenario file's path, and the name its errors and reports use.
pub(crate) fn load_scenario(scenario: &str) -> PyResult<(Arc<WorldFile>, String)> {
    if let Some((name, src)) = EVALUATION.iter().find(|(n, _)| *n == scenario) {
        let label = format!("{name}.toml");
        let file = WorldFile::parse(src, &label).map_err(value_error)?;
        return Ok((Arc::new(file), label));
    }
    let path = std::path::Path::new(scenario);
    if !path.exists() {
        return Err(PyValueError::new_err(format!(
            "unknown scenario {scenario:?}: expected A, B, C, D or the path of a scenario file"
        )));
    }
    let file = WorldFile::load(path).map_err(value_error)?;
    Ok((Arc::new(file), scenario.to_owned()))
}

/// The scenario and the environment settings of a constructor's keywords.
pub(crate) fn setup(
    scenario: &str,
    window: u16,
    coarse: u16,
    max_cycles: Option<u32>,
    reward: Option<HashMap<String, f32>>,
) -> PyResult<(Arc<WorldFile>, String, EnvConfig)> {
    let (file, label) = load_scenario(scenario)?;
    Ok((file, label, config(window, coarse, max_cycles, reward)?))
}

/// The environment settings from the Python keywords.
fn config(
    window: u16,
    coarse: u16,
    max_cycles: Option<u32>,
    reward: Option<HashMap<String, f32>>,
) -> PyResult<EnvConfig> {
    let mut weights = RewardWeights::default();
    for (key, value) in reward.unwrap_or_default() {
        let slot = match key.as_str() {
            "confirm" => &mut weights.confirm,
            "detect" => &mut weights.detect,
            "expected" => &mut weights.expected,
            "revisit" => &mut weights.revisit,
            "time" => &mut weights.time,
            "bump" => &mut weights.bump,
            _ => {
                return Err(PyValueError::new_err(format!(
                    "unknown reward weight {key:?}: expected confirm, detect, expected, revisit, time or bump"
                )));
            }
        };
        if !value.is_finite() {
            return Err(PyValueError::new_err(format!(
                "reward weight {key:?} must be finite"
            )));
        }
        *slot = value;
    }
    let config = EnvConfig {
        window,
        coarse,
        max_cycles,
        reward: weights,
    };
    config.validate().map_err(env_error)?;
    Ok(config)
}

pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic cannot leave these half-written in a way a later call would misread: each call
    // rebuilds what it reads, so a poisoned lock is taken as it is.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Copies an integer array of `shape` with values in `0..5` into `out`; a float, bool or
/// object array is a `TypeError`, a wrong shape or value a `ValueError`.
pub(crate) fn read_actions(
    actions: &Bound<'_, PyAny>,
    shape: &[usize],
    out: &mut Vec<u8>,
) -> PyResult<()> {
    let Ok(array) = actions.cast::<PyUntypedArray>() else {
        return Err(PyTypeError::new_err(format!(
            "actions must be a numpy integer array, got {}",
            actions.get_type().name()?
        )));
    };
    let kind = array.dtype().kind();
    if kind != b'i' && kind != b'u' {
        return Err(PyTypeError::new_err(format!(
            "actions must be an integer array, got dtype {}",
            array.dtype()
        )));
    }
    if array.shape() != shape {
        return Err(PyValueError::new_err(format!(
            "actions must have shape {shape:?}, got {:?}",
            array.shape()
        )));
    }
    out.clear();
    macro_rules! take {
        ($($t:ty),*) => {$(
            if let Ok(a) = actions.extract::<PyReadonlyArrayDyn<'_, $t>>() {
                for (k, &v) in a.as_array().iter().enumerate() {
                    match u8::try_from(v) {
                        Ok(v) if usize::from(v) < Action::COUNT => out.push(v),
                        _ => {
                            return Err(PyValueError::new_err(format!(
                                "action {v} at flat index {k} is not one of 0..5 (N, E, S, W, Scan)"
                            )));
                        }
                    }
                }
                return Ok(());
            }
        )*};
    }
    take!(i64, i32, u8, i8, i16, u16, u32, u64);
    Err(PyTypeError::new_err(format!(
        "actions must be an integer array, got dtype {}",
        array.dtype()
    )))
}

/// A mission's figures as `xface-eval` measures a run, by name.
pub(crate) fn metrics_dict(m: &Metrics) -> HashMap<&'static str, f64> {
    HashMap::from([
        ("audc", m.audc),
        ("audc_2h", m.audc_2h),
        ("ttfd_h", m.ttfd_h),
        ("t90_h", m.t90_h),
        ("survivors_found", f64::from(m.survivors_found)),
        ("survivors_total", f64::from(m.survivors_total)),
        ("false_confirmations", f64::from(m.false_confirmations)),
        ("coverage", m.coverage),
        ("agent_steps", m.agent_steps as f64),
    ])
}
