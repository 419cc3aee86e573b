//! `xface-scenarios`: the simulated disaster world, the only place that knows where the
//! survivors are, with the baseline searchers and the mission metrics.
//!
//! # Layout
//!
//! - [`world`]: [`World`], the multi-agent simulation (`reset(seed)`, `step(&actions)`).
//! - [`sensor`]: ground truth ([`sensor::Truth`]) and the [`sensor::Sensor`] trait an agent
//!   process senses through, with its simulated implementation.
//! - [`truth`]: the `[truth]` table (real sensor values, survivor placement), read only
//!   here.
//! - [`knowledge`]: the team's knowledge (the protocol's shared picture folded from scans) and
//!   the [`knowledge::Observation`] a policy decides from.
//! - [`policy`]: the [`policy::Policy`] trait and the baselines `random-walk`, `sweep`,
//!   `greedy`.
//! - [`metrics`]: the detection curve and `audc`, `audc_2h`, `ttfd_h`, `t90_h`, ...
//! - [`path`]: BFS path finding with reusable buffers.
//! - [`episode`]: one whole seeded mission of a policy in the world.
//! - [`mod@env`]: the world as a reinforcement-learning environment (observations, masks,
//!   rewards into the caller's buffers; single, solo and batched), what the Python package
//!   `xface` wraps.

pub mod env;
pub mod episode;
pub mod knowledge;
pub mod metrics;
pub mod path;
pub mod policy;
pub mod sensor;
pub mod truth;
pub mod world;

#[cfg(test)]
mod tests;

pub use world::{AgentState, Event, World};
