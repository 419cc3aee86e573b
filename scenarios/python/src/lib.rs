//! `xface._core`: the native half of the `xface` Python package.
//!
//! Thin wrappers over [`xface_scenarios::env`]: PyO3 classes cannot subclass PettingZoo's
//! `ParallelEnv` or `gymnasium.Env`, so the plain Python classes of `python/xface` hold these
//! and give them the interfaces. Everything here converts arguments, checks them (a bad
//! scenario, shape, dtype or value raises `ValueError` or `TypeError`, never a panic), and
//! releases the GIL around the batched step and evaluation.
//!
//! - [`Env`]: one mission, every agent (the ParallelEnv's core), with the policies acting in
//!   it.
//! - [`Solo`]: one learner among companions (the Gymnasium env's core).
//! - [`VecCore`]: many missions into caller-owned numpy buffers (`xface.VecWorld`).
//! - [`Policy`], [`policy`], [`evaluate`]: the baselines and the shipped DDQN, and
//!   `xface-eval`'s evaluation.
//! - [`native_bench`]: the same batched work without Python, for `python -m xface.bench`.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayDescrMethods, PyArrayMethods,
    PyReadonlyArrayDyn, PyReadwriteArray2, PyReadwriteArray3, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyString};
use rand::RngExt;
use xface_agent::search::ddqn_policy::DdqnPolicy;
use xface_lab::eval::{self, LoadedPolicy, SeedPlan};
use xface_protocol::picture::grid::Action;
use xface_protocol::seed::{self, Stream};
use xface_scenarios::env::{
    Buffers, EnvConfig, EnvError, OwnedBuffers, RewardWeights, SearchEnv, SoloEnv, VecEnv,
};
use xface_scenarios::knowledge::Knowledge;
use xface_scenarios::truth::WorldFile;

/// The evaluation scenarios, embedded so that an installed wheel needs no checkout.
const EVALUATION: [(&str, &str); 4] = [
    ("A", include_str!("../../eval/A.toml")),
    ("B", include_str!("../../eval/B.toml")),
    ("C", include_str!("../../eval/C.toml")),
    ("D", include_str!("../../eval/D.toml")),
];

/// The most missions one `VecWorld` holds.
const MAX_ENVS: usize = 1 << 16;

/// The shipped model (`agent-client/models/default.xfm`), `ddqn:default`.
const DEFAULT_MODEL: &[u8] = include_bytes!("../../../agent-client/models/default.xfm");

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

fn env_error(e: EnvError) -> PyErr {
    value_error(e)
}

/// `A`-`D` (embedded) or a scenario file's path, and the name its errors and reports use.
fn load_scenario(scenario: &str) -> PyResult<(Arc<WorldFile>, String)> {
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

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic cannot leave these half-written in a way a later call would misread: each call
    // rebuilds what it reads, so a poisoned lock is taken as it is.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Copies an integer array of `shape` with values in `0..5` into `out`; a float, bool or
/// object array is a `TypeError`, a wrong shape or value a `ValueError`.
fn read_actions(actions: &Bound<'_, PyAny>, shape: &[usize], out: &mut Vec<u8>) -> PyResult<()> {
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

/// A search policy by name: a baseline, `ddqn:default` (the shipped model) or `ddqn:PATH`,
/// each optionally with belief settings in brackets (as `xface-eval --policy`).
#[pyclass(module = "xface._core", frozen)]
struct Policy {
    spec: LoadedPolicy,
    name: String,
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
    fn acting(&self) -> PyResult<Box<dyn xface_scenarios::policy::Policy>> {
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
fn policy(name: &str) -> PyResult<Policy> {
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
fn evaluate(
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

/// One mission with every agent acting: the core of `xface.parallel_env`.
#[pyclass(module = "xface._core")]
struct Env {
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
        let (file, label) = load_scenario(scenario)?;
        let config = config(window, coarse, max_cycles, reward)?;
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

    /// Steps with an integer array of one action per agent; returns the rewards and whether
    /// the episode terminated or was truncated.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, bool, bool)> {
        read_actions(actions, &[self.env.n_agents()], &mut self.actions)?;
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

    /// Every agent's action mask, `(n_agents, 5)` int8, a fresh array.
    fn action_masks<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<i8>>> {
        let mut out = vec![0i8; Action::COUNT * self.env.n_agents()];
        for (i, m) in out.chunks_exact_mut(Action::COUNT).enumerate() {
            self.env.write_mask(i, m);
        }
        out.into_pyarray(py)
            .reshape([self.env.n_agents(), Action::COUNT])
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

fn metrics_dict(m: &xface_scenarios::metrics::Metrics) -> HashMap<&'static str, f64> {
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

/// One learner (agent 0) among companions: the core of `xface.gym_env`.
#[pyclass(module = "xface._core")]
struct Solo {
    solo: Mutex<SoloEnv>,
    obs_len: usize,
}

#[pymethods]
impl Solo {
    #[new]
    #[pyo3(signature = (scenario, companions, seed = 0, window = 5, coarse = 4, max_cycles = None, reward = None))]
    fn new(
        scenario: &str,
        companions: &Policy,
        seed: u64,
        window: u16,
        coarse: u16,
        max_cycles: Option<u32>,
        reward: Option<HashMap<String, f32>>,
    ) -> PyResult<Self> {
        let (file, label) = load_scenario(scenario)?;
        let config = config(window, coarse, max_cycles, reward)?;
        let solo =
            SoloEnv::new(file, &label, config, seed, companions.acting()?).map_err(env_error)?;
        Ok(Self {
            solo: Mutex::new(solo),
            obs_len: config.obs_len(),
        })
    }

    #[pyo3(signature = (seed = None))]
    fn reset(&self, seed: Option<u64>) -> PyResult<()> {
        lock(&self.solo).reset(seed).map_err(env_error)
    }

    /// The learner's action; returns its reward until its next decision, terminated,
    /// truncated.
    fn step(&self, action: i64) -> PyResult<(f32, bool, bool)> {
        let a = u8::try_from(action)
            .ok()
            .filter(|&a| usize::from(a) < Action::COUNT)
            .ok_or_else(|| {
                PyValueError::new_err(format!(
                    "action {action} is not one of 0..5 (N, E, S, W, Scan)"
                ))
            })?;
        let (reward, end) = lock(&self.solo).step(a).map_err(env_error)?;
        Ok((reward, end.terminated, end.truncated))
    }

    /// Writes the learner's observation and action mask into the given arrays.
    fn observe(
        &self,
        mut obs: numpy::PyReadwriteArray1<'_, f32>,
        mut mask: numpy::PyReadwriteArray1<'_, i8>,
    ) -> PyResult<()> {
        let solo = lock(&self.solo);
        let o = obs.as_slice_mut().map_err(value_error)?;
        let m = mask.as_slice_mut().map_err(value_error)?;
        if o.len() != self.obs_len || m.len() != Action::COUNT {
            return Err(PyValueError::new_err(
                "observation or mask of the wrong length",
            ));
        }
        solo.write_observation(o);
        solo.write_mask(m);
        Ok(())
    }

    fn render_rgb<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let (h, w, rgb) = lock(&self.solo).env().render_rgb();
        rgb.into_pyarray(py).reshape([h, w, 3])
    }

    fn render_ansi(&self) -> String {
        lock(&self.solo).env().render_ansi()
    }

    /// The mission's figures so far (the whole team's), as `xface-eval` measures a run.
    fn metrics(&self) -> HashMap<&'static str, f64> {
        metrics_dict(&lock(&self.solo).env().metrics())
    }

    #[getter]
    fn obs_len(&self) -> usize {
        self.obs_len
    }

    #[getter]
    fn n_agents(&self) -> usize {
        lock(&self.solo).env().n_agents()
    }

    #[getter]
    fn episode_seed(&self) -> u64 {
        lock(&self.solo).env().episode_seed()
    }

    #[getter]
    fn cycles(&self) -> u32 {
        lock(&self.solo).env().cycles()
    }
}

/// Many missions stepped in one call into the caller's buffers: the core of `xface.VecWorld`.
#[pyclass(module = "xface._core")]
struct VecCore {
    vec: VecEnv,
    actions: Vec<u8>,
}

/// The caller's buffers, checked for shape (their dtypes are checked by the extraction).
struct Arrays<'py> {
    obs: PyReadwriteArray3<'py, f32>,
    masks: PyReadwriteArray3<'py, i8>,
    rewards: PyReadwriteArray2<'py, f32>,
    terminals: PyReadwriteArray2<'py, bool>,
    truncations: PyReadwriteArray2<'py, bool>,
}

fn not_contiguous(e: impl std::fmt::Display) -> PyErr {
    value_error(format!("buffer: {e}"))
}

fn with_buffers<R: Send>(
    py: Python<'_>,
    mut a: Arrays<'_>,
    run: impl FnOnce(Buffers<'_>) -> Result<R, EnvError> + Send,
) -> PyResult<R> {
    let b = Buffers {
        observations: a.obs.as_slice_mut().map_err(not_contiguous)?,
        action_masks: a.masks.as_slice_mut().map_err(not_contiguous)?,
        rewards: a.rewards.as_slice_mut().map_err(not_contiguous)?,
        terminals: a.terminals.as_slice_mut().map_err(not_contiguous)?,
        truncations: a.truncations.as_slice_mut().map_err(not_contiguous)?,
    };
    py.detach(|| run(b)).map_err(env_error)
}

#[pymethods]
impl VecCore {
    #[new]
    #[pyo3(signature = (n_envs, scenario, seed = 0, window = 5, coarse = 4, max_cycles = None, reward = None))]
    #[allow(clippy::too_many_arguments)] // Python's keywords, one by one.
    fn new(
        py: Python<'_>,
        n_envs: usize,
        scenario: &str,
        seed: u64,
        window: u16,
        coarse: u16,
        max_cycles: Option<u32>,
        reward: Option<HashMap<String, f32>>,
    ) -> PyResult<Self> {
        // A mission of C holds about 40 KB; the cap keeps a typo from asking for terabytes.
        if n_envs == 0 || n_envs > MAX_ENVS {
            return Err(PyValueError::new_err(format!(
                "n_envs must be 1 to {MAX_ENVS}, got {n_envs}"
            )));
        }
        let (file, label) = load_scenario(scenario)?;
        let config = config(window, coarse, max_cycles, reward)?;
        let vec = py
            .detach(|| VecEnv::new(file, &label, config, n_envs, seed))
            .map_err(env_error)?;
        Ok(Self {
            actions: Vec::with_capacity(n_envs * vec.n_agents()),
            vec,
        })
    }

    #[pyo3(signature = (seed, obs, masks, rewards, terminals, truncations))]
    #[allow(clippy::too_many_arguments)] // The five buffers, passed by the Python wrapper.
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<u64>,
        obs: PyReadwriteArray3<'py, f32>,
        masks: PyReadwriteArray3<'py, i8>,
        rewards: PyReadwriteArray2<'py, f32>,
        terminals: PyReadwriteArray2<'py, bool>,
        truncations: PyReadwriteArray2<'py, bool>,
    ) -> PyResult<()> {
        let arrays = Arrays {
            obs,
            masks,
            rewards,
            terminals,
            truncations,
        };
        let vec = &mut self.vec;
        with_buffers(py, arrays, |b| vec.reset(seed, b))
    }

    #[pyo3(signature = (actions, obs, masks, rewards, terminals, truncations))]
    #[allow(clippy::too_many_arguments)] // The five buffers, passed by the Python wrapper.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
        obs: PyReadwriteArray3<'py, f32>,
        masks: PyReadwriteArray3<'py, i8>,
        rewards: PyReadwriteArray2<'py, f32>,
        terminals: PyReadwriteArray2<'py, bool>,
        truncations: PyReadwriteArray2<'py, bool>,
    ) -> PyResult<()> {
        read_actions(
            actions,
            &[self.vec.n_envs(), self.vec.n_agents()],
            &mut self.actions,
        )?;
        let arrays = Arrays {
            obs,
            masks,
            rewards,
            terminals,
            truncations,
        };
        let (vec, actions) = (&mut self.vec, &self.actions);
        with_buffers(py, arrays, |b| vec.step(actions, b))
    }

    #[getter]
    fn n_envs(&self) -> usize {
        self.vec.n_envs()
    }

    #[getter]
    fn n_agents(&self) -> usize {
        self.vec.n_agents()
    }

    #[getter]
    fn obs_len(&self) -> usize {
        self.vec.obs_len()
    }

    #[getter]
    fn agent_names(&self) -> Vec<String> {
        self.vec.envs()[0].agent_names()
    }
}

/// The native side of `python -m xface.bench`: `VecEnv` on `scenario` stepped for about
/// `seconds` with uniformly random actions drawn beforehand (16 plans, cycled), as the Python
/// side times it. Returns (agent-steps, seconds).
#[pyfunction]
#[pyo3(signature = (scenario, n_envs, seconds, seed = 0))]
fn native_bench(
    py: Python<'_>,
    scenario: &str,
    n_envs: usize,
    seconds: f64,
    seed: u64,
) -> PyResult<(u64, f64)> {
    let (file, label) = load_scenario(scenario)?;
    py.detach(|| {
        let mut v = VecEnv::new(file, &label, EnvConfig::default(), n_envs, seed)?;
        let mut bufs = OwnedBuffers::for_env(&v);
        v.reset(Some(seed), bufs.view())?;
        let rows = v.n_envs() * v.n_agents();
        let mut rng = seed::rng(seed, Stream::Policy);
        let plans: Vec<Vec<u8>> = (0..16)
            .map(|_| (0..rows).map(|_| rng.random_range(0..5u8)).collect())
            .collect();
        let started = Instant::now();
        let mut steps = 0u64;
        while started.elapsed().as_secs_f64() < seconds {
            v.step(&plans[steps as usize % plans.len()], bufs.view())?;
            steps += 1;
        }
        Ok((steps * rows as u64, started.elapsed().as_secs_f64()))
    })
    .map_err(env_error)
}

/// The names `xface.policy` takes besides `ddqn:default` and `ddqn:PATH`.
#[pyfunction]
fn baselines() -> Vec<&'static str> {
    xface_scenarios::policy::BASELINES.to_vec()
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Env>()?;
    m.add_class::<Solo>()?;
    m.add_class::<VecCore>()?;
    m.add_class::<Policy>()?;
    m.add_function(wrap_pyfunction!(policy, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(native_bench, m)?)?;
    m.add_function(wrap_pyfunction!(baselines, m)?)?;
    m.add("EVALUATION_SCENARIOS", EVALUATION.map(|(n, _)| n).to_vec())?;
    Ok(())
}
