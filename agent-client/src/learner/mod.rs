//! The dueling double DQN learner (Eq. 1, Eq. 2). Pure computation: no IO, no clocks.
//!
//! - [`net`]: the dueling MLP over one flat parameter vector (layout = the protocol's
//!   [`xface_protocol::model::params::DuelingSpec::architecture`]), a fast allocation-free
//!   single-state forward, batched forward/backward on nalgebra `gemm` (matrixmultiply).
//! - [`dqn`]: [`Dqn`], the learner: online + target nets, double-DQN targets, Huber loss,
//!   global-norm clipping, [`adam`], [`replay`], epsilon-greedy with a [`schedule`], and
//!   [`xface_protocol::model::params::ParamSet`] export/import for federation.
//! - [`cartpole`]: a CartPole-v1 port, the sanity task for the learner.
//!
//! Everything random takes an explicit seed (ChaCha8), so runs are reproducible.

pub mod adam;
pub mod cartpole;
pub mod dqn;
mod error;
pub mod net;
pub mod replay;
pub mod schedule;

#[cfg(test)]
mod tests;

pub use adam::{Adam, AdamConfig};
pub use dqn::{Dqn, DqnConfig, TargetUpdate, UpdateStats};
pub use error::LearnerError;
pub use net::DuelingNet;
pub use replay::ReplayBuffer;
pub use schedule::EpsilonSchedule;
