//! `xface-agent`: the responder's side of X-FACE, what a field device runs.
//!
//! # Layout
//!
//! - [`learner`]: the dueling double DQN on nalgebra (Eq. 1, Eq. 2), its optimiser and replay
//!   buffer. Pure computation: no IO, no clocks, no HTTP.
//! - [`search`]: the search agent's observation and reward, shared by training and the live
//!   agent.
//! - [`runtime`]: the live agent (`xface-agent`): its body, the lossy HTTP link with retries,
//!   the on-disk report queue, and the loop of sensing, reporting, deciding, learning, syncing.
//! - [`shipped_prior`]: the shipped survivor prior (embedded) and `--prior FILE|none`.
//!
//! Binary: `xface-agent`. The offline tools (`xface-eval`, `xface-train`, charts) are the
//! `xface-lab` package beside this one, so the device binary links none of their
//! dependencies (plotters, rayon, indicatif, statrs).

pub mod learner;
pub mod runtime;
pub mod search;
pub mod shipped_prior;
