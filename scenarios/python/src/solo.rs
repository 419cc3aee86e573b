//! One learner among companions: the core of `xface.gym_env`.

use std::collections::HashMap;
use std::sync::Mutex;

use numpy::{IntoPyArray, PyArray3, PyArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use xface_protocol::picture::grid::Action;
use xface_scenarios::env::SoloEnv;

use crate::args::{env_error, lock, metrics_dict, setup, value_error};
use crate::policy::Policy;

/// One learner (agent 0) among companions: the core of `xface.gym_env`.
#[pyclass(module = "xface._core")]
pub(crate) struct Solo {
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
        let (file, label, config) = setup(scenario, window, coarse, max_cycles, reward)?;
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
