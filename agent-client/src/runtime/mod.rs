//! The live agent (`xface-agent`): one responder, drone or robot searching with the core.
//!
//! Per tick the agent advances its own [`body::Body`] by the world's rules; at each decision
//! it queues a report (position, battery, the scans since the last one) on disk, sends the
//! queue head-first through the lossy [`link::Link`], folds the core's answer (assignment, map
//! changes and the sensor estimates of the team's belief) into its local picture, encodes the
//! observation with the core's assignment, chooses an action with its DDQN (small masked
//! epsilon), stores the transition and learns online, and every `sync_every` decisions
//! uploads its AASQ-quantized parameters and fetches the global model when a newer version
//! exists. When the core cannot be reached it keeps searching on its local picture (the last
//! map plus its own scans, folded with the last estimates) and catches up later.
//!
//! The simulated sensor senses the world as the scenario file's `[truth]` says it is; every
//! decision is made from the nominal scenario and the belief (`xface_protocol::picture::belief`), never
//! from the truth.
//!
//! # Layout
//!
//! - [`body`]: position, scan dwell and battery (pure; the world's rules).
//! - [`link`]: HTTP calls, the loss injector, backoff, byte counters.
//! - [`queue`]: the on-disk store-and-forward queue of unacknowledged reports.
//! - [`config`]: the agent's settings, its error and its summary.
//! - [`gps`]: positions from gpsd (`--gpsd`), its parser, and the guidance printed.
//! - [`agent`]: the loop tying them to the sensor and the learner; with `--gpsd` the loop
//!   that follows the device's fixes instead of simulating moves.

pub mod agent;
pub mod body;
pub mod config;
pub mod gps;
pub mod link;
pub mod queue;

pub use agent::run;
pub use config::{AgentConfig, RuntimeError, Summary};
