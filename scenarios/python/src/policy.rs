//! The baselines and the shipped DDQN as Python policies, and `xface-eval`'s evaluation.

use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use xface_agent::search::ddqn_policy::DdqnPolicy;
use xface_lab::eval::{self, LoadedPolicy, SeedPlan};
use xface_scenarios::knowledge::Knowledge;

use crate::args::{load_scenario, value_error};

/// The shipped model (`agent-client/models/default.xfm`), `ddqn:default`.
const DEFAULT_MODEL: &[u8] = include_bytes!("../../../agent-client/models/default.xfm");

/// A search policy by name: a baseline, `ddqn:default` (the shipped model) or `ddqn:PATH`,
/// each optionally with belief settings in brackets (as `xface-eval --policy`).
#[pyclass(module = "xface._core", frozen)]
pub(crate) struct Policy {
    pub(crate) spec: LoadedPolicy,
    pub(crate) name: String,
}

#[pymethods]
impl Policy {
    #[getter]
    fn name(&self) -> &str {
        &self.name
    }

    fn __repr__(&self) -> String {
        format!("xface.policy({:?})", self.name)
    }

    /// The name it was made from, so that a pickled policy is made again from it.
    fn __reduce__<'py>(&self, py: Python<'py>) -> PyResult<(Bound<'py, PyAny>, (String,))> {
        let f = py.import("xface._core")?.getattr("policy")?;
        Ok((f, (self.name.clone(),)))
    }
}

impl Policy {
    /// A fresh instance for acting in an environment, refusing the evaluation-only ceilings
    /// (they read the world's truth) and the two-team policies (they place agents).
    pub(crate) fn acting(&self) -> PyResult<Box<dyn xface_scenarios::policy::Policy>> {
        let p = self.spec.instantiate();
        if matches!(p.knowledge(), Knowledge::Truth | Knowledge::Revealed) {
            return Err(PyValueError::new_err(format!(
                "{} plans on the world's truth: evaluation only (xface.evaluate)",
                self.name
            )));
        }
        if matches!(self.spec, LoadedPolicy::Teams(..)) {
            return Err(PyValueError::new_err(format!(
                "{} runs two teams' cores: evaluation only (xface.evaluate)",
                self.name
            )));
        }
        Ok(p)
    }
}

/// `xface.policy(name)`.
#[pyfunction]
pub(crate) fn policy(name: &str) -> PyResult<Policy> {
    let prior = xface_agent::shipped_prior::shipped().map_err(value_error)?;
    let (base, own) = eval::split_settings(name).map_err(value_error)?;
    if base == "ddqn:default" {
        let belief =
            eval::parse_belief_layers(&own.into_iter().collect::<Vec<_>>()).map_err(value_error)?;
        let model = DdqnPolicy::from_bytes(DEFAULT_MODEL, "default")
            .map_err(value_error)?
            .with_belief(prior, belief);
        return Ok(Policy {
            spec: LoadedPolicy::Ddqn(Box::new(model)),
            name: name.trim().to_owned(),
        });
    }
    let (spec, _) = eval::load_policy_arg(name, &prior, None).map_err(value_error)?;
    Ok(Policy {
        spec,
        name: name.trim().to_owned(),
    })
}

/// `xface.evaluate`: the `xface-eval --json` report of `policy` on `scenario`, as JSON text.
#[pyfunction]
#[pyo3(signature = (policy, scenario, runs = 30, seed = 1, consecutive_seeds = false))]
pub(crate) fn evaluate(
    py: Python<'_>,
    policy: &Policy,
    scenario: &str,
    runs: usize,
    seed: u64,
    consecutive_seeds: bool,
) -> PyResult<String> {
    let (file, label) = load_scenario(scenario)?;
    let plan = if consecutive_seeds {
        SeedPlan::Consecutive
    } else {
        SeedPlan::Derived
    };
    let report = py
        .detach(|| {
            eval::evaluate_file(
                &file,
                &label,
                &policy.spec,
                &policy.name,
                runs,
                seed,
                plan,
                &|| {},
            )
        })
        .map_err(value_error)?;
    serde_json::to_string(&report).map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

/// The names `xface.policy` takes besides `ddqn:default` and `ddqn:PATH`.
#[pyfunction]
pub(crate) fn baselines() -> Vec<&'static str> {
    xface_scenarios::policy::BASELINES.to_vec()
}
