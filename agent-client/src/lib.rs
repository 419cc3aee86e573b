//! `xface-agent`: the responder's side of X-FACE.
//!
//! # Layout
//!
//! - [`learner`]: the dueling double DQN on nalgebra (Eq. 1, Eq. 2), its optimiser and replay
//!   buffer. Pure computation: no IO, no clocks, no HTTP.
//! - [`search`]: the search agent's observation and reward, shared by training and the live
//!   agent.
//! - [`runtime`]: the live agent (`xface-agent`): its body, the lossy HTTP link with retries,
//!   the on-disk report queue, and the loop of sensing, reporting, deciding, learning, syncing.
//! - [`train`]: offline federated multi-grid training (`xface-train run`).
//! - [`eval`]: offline evaluation of search policies over seeded runs (`xface-eval`).
//! - [`prior`]: the shipped survivor prior (embedded) and `--prior FILE|none`.
//! - [`plot`]: PNG charts of training curves and policy comparisons (plotters).
//!
//! Binaries: `xface-eval` (policy evaluation), `xface-train` (model tools and training).

pub mod eval;
pub mod learner;
pub mod plot;
pub mod prior;
pub mod runtime;
pub mod search;
pub mod train;
