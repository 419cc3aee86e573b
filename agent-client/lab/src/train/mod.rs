//! Offline federated training: the policy (`xface-train run`) and the survivor prior
//! (`xface-train prior`).
//!
//! - [`config`]: the TOML configuration.
//! - [`run`]: the training loop and its outputs.
//! - [`plots`]: its charts.
//! - [`prior_fit`]: federated training of the survivor prior.

pub mod config;
pub mod plots;
pub mod prior_fit;
pub mod run;
