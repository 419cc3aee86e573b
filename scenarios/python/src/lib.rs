//! `xface._core`: the native half of the `xface` Python package.
//!
//! Thin wrappers over [`xface_scenarios::env`]: PyO3 classes cannot subclass PettingZoo's
//! `ParallelEnv` or `gymnasium.Env`, so the plain Python classes of `python/xface` hold these
//! and give them the interfaces. Everything here converts arguments, checks them (a bad
//! scenario, shape, dtype or value raises `ValueError` or `TypeError`, never a panic), and
//! releases the GIL around the batched step and evaluation.
//!
//! - [`env`]: `Env`, one mission, every agent (the ParallelEnv's core), with the policies
//!   acting in it.
//! - [`solo`]: `Solo`, one learner among companions (the Gymnasium env's core).
//! - [`vec`]: `VecCore`, many missions into caller-owned numpy buffers (`xface.VecWorld`),
//!   and `native_bench`, the same batched work without Python.
//! - [`policy`]: `Policy`, `policy`, `evaluate`: the baselines and the shipped DDQN, and
//!   `xface-eval`'s evaluation.
//! - [`args`]: the scenarios by name, keywords to settings, errors to exceptions, action
//!   arrays.

mod args;
mod env;
mod policy;
mod solo;
mod vec;

use pyo3::prelude::*;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<env::Env>()?;
    m.add_class::<solo::Solo>()?;
    m.add_class::<vec::VecCore>()?;
    m.add_class::<policy::Policy>()?;
    m.add_function(wrap_pyfunction!(policy::policy, m)?)?;
    m.add_function(wrap_pyfunction!(policy::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(vec::native_bench, m)?)?;
    m.add_function(wrap_pyfunction!(policy::baselines, m)?)?;
    m.add(
        "EVALUATION_SCENARIOS",
        args::EVALUATION.map(|(n, _)| n).to_vec(),
    )?;
    Ok(())
}
