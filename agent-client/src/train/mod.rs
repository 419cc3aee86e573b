//! Offline federated multi-grid training (`xface-train run`).
//!
//! - [`config`]: the TOML configuration.
//! - [`run`]: the training loop and its outputs.
//! - [`plots`]: its charts.

pub mod config;
pub mod plots;
pub mod run;
