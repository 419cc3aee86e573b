//! Many missions stepped in one call into the caller's buffers: the core of
//! `xface.VecWorld`, and the native side of `python -m xface.bench`.

use std::collections::HashMap;
use std::time::Instant;

use numpy::{PyReadwriteArray2, PyReadwriteArray3};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use rand::RngExt;
use xface_protocol::seed::{self, Stream};
use xface_scenarios::env::{Buffers, EnvConfig, EnvError, OwnedBuffers, VecEnv};

use crate::args::{env_error, load_scenario, read_actions, setup, value_error};

/// The most missions one `VecWorld` holds, and the most cells in all of them: a mission
/// holds about 60 bytes a cell, so the caps keep a typo from asking for terabytes.
const MAX_ENVS: usize = 1 << 16;
const MAX_CELLS: usize = 1 << 26;

/// Many missions stepped in one call into the caller's buffers: the core of `xface.VecWorld`.
#[pyclass(module = "xface._core")]
pub(crate) struct VecCore {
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
        if n_envs == 0 || n_envs > MAX_ENVS {
            return Err(PyValueError::new_err(format!(
                "n_envs must be 1 to {MAX_ENVS}, got {n_envs}"
            )));
        }
        let (file, label, config) = setup(scenario, window, coarse, max_cycles, reward)?;
        let cells =
            file.scenario.width.bounds().1 as usize * file.scenario.height.bounds().1 as usize;
        if n_envs.saturating_mul(cells) > MAX_CELLS {
            return Err(PyValueError::new_err(format!(
                "{n_envs} missions of {cells} cells are more than one VecWorld holds \
                 ({MAX_CELLS} cells in all, about 60 bytes each)"
            )));
        }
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
pub(crate) fn native_bench(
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
