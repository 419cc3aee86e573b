//! `xface-agent`: the responder's side of X-FACE.
//!
//! # Layout
//!
//! - [`learner`]: the dueling double DQN on nalgebra (Eq. 1, Eq. 2), its optimiser and replay
//!   buffer. Pure computation: no IO, no clocks, no HTTP.
//! - [`search`]: the search agent's observation and reward, shared by training and the live
//!   agent.
//! - [`eval`]: offline evaluation of search policies over seeded runs (`xface-eval`).
//!
//! Binaries: `xface-eval` (policy evaluation), `xface-train` (model tools and training).

pub mod eval;
pub mod learner;
pub mod search;
