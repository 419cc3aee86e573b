//! `xface-lab`: X-FACE's offline tools, apart from the field agent so that the device binary
//! links none of their dependencies.
//!
//! # Layout
//!
//! - [`train`]: offline federated multi-grid training (`xface-train run`) and the survivor
//!   prior's federated fit (`xface-train prior`).
//! - [`eval`]: offline evaluation of search policies over seeded runs (`xface-eval`).
//! - [`plot`]: PNG charts of training curves, policy comparisons and heatmaps (plotters).
//!
//! Binaries: `xface-eval` (policy evaluation), `xface-train` (model tools and training). The
//! learner, the search agent's observation and the trained policy they drive come from
//! `xface-agent`, the same code the field agent runs.

pub mod eval;
pub mod plot;
pub mod train;
