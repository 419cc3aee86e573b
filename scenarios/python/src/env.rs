//! One mission with every agent acting: the core of `xface.parallel_env`.

use std::collections::HashMap;
use std::sync::Mutex;

use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyString};
use xface_protocol::picture::grid::Action;
use xface_scenarios::env::SearchEnv;

use crate::args::{env_error, lock, metrics_dict, setup};
use crate::policy::Policy;

/// One mission with every agent acting: the core of `xface.parallel_env`.
#[pyclass(module = "xface._core")]
pub(crate) struct Env {
    env: SearchEnv,
    /// Policies acting in this mission (`Policy.act`), by name, fed its events.
    followers: Mutex<Vec<(String, Box<dyn xface_scenarios::policy::Policy>)>>,
    actions: Vec<u8>,
    rewards: Vec<f32>,
    /// The agents' names as Python strings, the keys of a step's dict.
    names: Vec<Py<PyString>>,
}

/// One agent's action from a step's dict: an int (or numpy integer) 0-4, not a bool.
fn action_value(v: &Bound<'_, PyAny>, agent: &Bound<'_, PyString>) -> PyResult<u8> {
    if v.is_instance_of::<PyBool>() {
        return Err(PyTypeError::new_err(format!(
            "action of {agent} must be an int 0-4, got bool"
        )));
    }
    let a: i64 = v.extract().map_err(|_| {
        let kind = v
            .get_type()
            .name()
            .map(|n| n.to_string())
            .unwrap_or_default();
        PyTypeError::new_err(format!("action of {agent} must be an int 0-4, got {kind}"))
    })?;
    u8::try_from(a)
        .ok()
        .filter(|&a| usize::from(a) < Action::COUNT)
        .ok_or_else(|| {
            PyValueError::new_err(format!(
                "action {a} of {agent} is not one of 0..5 (N, E, S, W, Scan)"
            ))
        })
}

#[pymethods]
impl Env {
    #[new]
    #[pyo3(signature = (scenario, seed = 0, window = 5, coarse = 4, max_cycles = None, reward = None))]
    fn new(
        py: Python<'_>,
        scenario: &str,
        seed: u64,
        window: u16,
        coarse: u16,
        max_cycles: Option<u32>,
        reward: Option<HashMap<String, f32>>,
    ) -> PyResult<Self> {
        let (file, label, config) = setup(scenario, window, coarse, max_cycles, reward)?;
        let env = SearchEnv::new(file, &label, config, seed).map_err(env_error)?;
        let n = env.n_agents();
        let names = env
            .agent_names()
            .iter()
            .map(|n| PyString::intern(py, n).unbind())
            .collect();
        Ok(Self {
            names,
            env,
            followers: Mutex::new(Vec::new()),
            actions: Vec::with_capacity(n),
            rewards: vec![0.0; n],
        })
    }

    #[pyo3(signature = (seed = None))]
    fn reset(&mut self, seed: Option<u64>) -> PyResult<()> {
        self.env.reset(seed).map_err(env_error)?;
        for (_, p) in lock(&self.followers).iter_mut() {
            p.start(&self.env.mission_start());
        }
        Ok(())
    }

    #[pyo3(signature = (max_cycles))]
    fn set_max_cycles(&mut self, max_cycles: Option<u32>) -> PyResult<()> {
        self.env.set_max_cycles(max_cycles).map_err(env_error)
    }

    /// Steps with a dict of actions by agent name (a missing agent scans); returns the
    /// rewards and whether the episode terminated or was truncated. The ParallelEnv's step:
    /// checked here, as Python would check it, at a fraction of the cost.
    fn step_dict<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyDict>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, bool, bool)> {
        self.actions.clear();
        let mut found = 0;
        for name in &self.names {
            let a = match actions.get_item(name.bind(py))? {
                None => Action::Scan.index() as u8,
                Some(v) => {
                    found += 1;
                    action_value(&v, name.bind(py))?
                }
            };
            self.actions.push(a);
        }
        if found != actions.len() {
            let known: Vec<String> = self.env.agent_names();
            let unknown: Vec<String> = actions
                .keys()
                .iter()
                .map(|k| k.str().map(|s| s.to_string()).unwrap_or_default())
                .filter(|k| !known.contains(k))
                .collect();
            return Err(PyValueError::new_err(format!(
                "unknown agents in actions: {unknown:?}"
            )));
        }
        let end = self
            .env
            .step(&self.actions, &mut self.rewards)
            .map_err(env_error)?;
        for (_, p) in lock(&self.followers).iter_mut() {
            p.absorb(self.env.events());
        }
        Ok((
            PyArray1::from_slice(py, &self.rewards),
            end.terminated,
            end.truncated,
        ))
    }

    /// Every agent's observation and action mask, fresh arrays `(n_agents, obs_len)` float32
    /// and `(n_agents, 5)` int8.
    #[allow(clippy::type_complexity)]
    fn observe<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(Bound<'py, PyArray2<f32>>, Bound<'py, PyArray2<i8>>)> {
        Ok((self.observations(py)?, self.action_masks(py)?))
    }

    /// Every agent's observation, `(n_agents, obs_len)` float32, a fresh array.
    fn observations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let len = self.env.config().obs_len();
        let mut out = vec![0.0f32; len * self.env.n_agents()];
        for (i, o) in out.chunks_exact_mut(len).enumerate() {
            self.env.write_observation(i, o);
        }
        out.into_pyarray(py).reshape([self.env.n_agents(), len])
    }

    /// What `policy` does now for every agent (Scan for agents that cannot act).
    fn policy_actions<'py>(
        &self,
        py: Python<'py>,
        policy: &Policy,
    ) -> PyResult<Bound<'py, PyArray1<i64>>> {
        let mut followers = lock(&self.followers);
        let k = match followers.iter().position(|(n, _)| *n == policy.name) {
            Some(k) => k,
            None => {
                let mut p = policy.acting()?;
                p.start(&self.env.mission_start());
                followers.push((policy.name.clone(), p));
                followers.len() - 1
            }
        };
        let mut planned = vec![Action::Scan; self.env.n_agents()];
        followers[k].1.decide(&self.env.observation(), &mut planned);
        let out: Vec<i64> = planned.iter().map(|a| a.index() as i64).collect();
        Ok(out.into_pyarray(py))
    }

    /// The map as an `(H, W, 3)` uint8 picture.
    fn render_rgb<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let (h, w, rgb) = self.env.render_rgb();
        rgb.into_pyarray(py).reshape([h, w, 3])
    }

    fn render_ansi(&self) -> String {
        self.env.render_ansi()
    }

    /// The mission's figures so far, as `xface-eval` measures a run.
    fn metrics(&self) -> HashMap<&'static str, f64> {
        metrics_dict(&self.env.metrics())
    }

    #[getter]
    fn agent_names(&self) -> Vec<String> {
        self.env.agent_names()
    }

    #[getter]
    fn n_agents(&self) -> usize {
        self.env.n_agents()
    }

    #[getter]
    fn obs_len(&self) -> usize {
        self.env.config().obs_len()
    }

    #[getter]
    fn cycles(&self) -> u32 {
        self.env.cycles()
    }

    #[getter]
    fn mission_ticks(&self) -> u32 {
        self.env.scenario().mission_ticks()
    }

    #[getter]
    fn episode_seed(&self) -> u64 {
        self.env.episode_seed()
    }

    #[getter]
    fn scenario_name(&self) -> String {
        self.env.scenario().name.clone()
    }
}

impl Env {
    /// Every agent's action mask, `(n_agents, 5)` int8, a fresh array.
    fn action_masks<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<i8>>> {
        let mut out = vec![0i8; Action::COUNT * self.env.n_agents()];
        for (i, m) in out.chunks_exact_mut(Action::COUNT).enumerate() {
            self.env.write_mask(i, m);
        }
        out.into_pyarray(py)
            .reshape([self.env.n_agents(), Action::COUNT])
    }
}
