//! The dueling double DQN learner (Eq. 1, Eq. 2). Pure computation: no IO, no clocks.
//!
//! - [`net`]: the dueling MLP over one flat parameter vector (layout = the protocol's
//!   [`xface_protocol::params::DuelingSpec::architecture`]), a fast allocation-free
//!   single-state forward, batched forward/backward on nalgebra `gemm` (matrixmultiply).
//! - [`dqn`]: [`Dqn`], the learner: online + target nets, double-DQN targets, Huber loss,
//!   global-norm clipping, [`adam`], [`replay`], epsilon-greedy with a [`schedule`], and
//!   [`xface_protocol::params::ParamSet`] export/import for federation.
//! - [`cartpole`]: a CartPole-v1 port, the sanity task for the learner.
//!
//! Everything random takes an explicit seed (ChaCha8), so runs are reproducible.

pub mod adam;
pub mod cartpole;
pub mod dqn;
pub mod net;
pub mod replay;
pub mod schedule;

#[cfg(test)]
mod tests;

pub use adam::{Adam, AdamConfig};
pub use dqn::{Dqn, DqnConfig, TargetUpdate, UpdateStats};
pub use net::DuelingNet;
pub use replay::ReplayBuffer;
pub use schedule::EpsilonSchedule;

use thiserror::Error;
use xface_protocol::params::LayoutError;

/// Why a learner operation was refused.
#[derive(Debug, Error, PartialEq)]
pub enum LearnerError {
    #[error("invalid network spec: {0}")]
    InvalidSpec(String),
    #[error("invalid learner config: {0}")]
    InvalidConfig(String),
    #[error("state has {got} values, the network expects {expected}")]
    StateLen { expected: usize, got: usize },
    #[error("action {action} out of range: the network has {actions} actions")]
    Action { action: usize, actions: usize },
    #[error("batch of {got} transitions, the learner is configured for {expected}")]
    BatchLen { expected: usize, got: usize },
    #[error("parameter set does not fit the network: {0}")]
    Layout(#[from] LayoutError),
    #[error("parameter tensor `{name}` holds a non-finite value")]
    NonFinite { name: String },
}
