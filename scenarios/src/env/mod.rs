//! The world as a reinforcement-learning environment: one tick per step, every agent acting,
//! observations, action masks and rewards written into the caller's buffers. The Python
//! package (`scenarios/python`, `xface`) wraps these types; they are plain Rust so that the
//! native speed and the semantics are tested and measured without Python.
//!
//! - [`SearchEnv`]: one mission, all agents (PettingZoo's ParallelEnv).
//! - [`SoloEnv`]: one learning agent, the others driven by a baseline (Gymnasium's Env).
//! - [`VecEnv`]: many missions stepped in one call, autoreset on the next step.
//!
//! # Observation (per agent, `f32`, [`EnvConfig::obs_len`] values)
//!
//! 1. The local view: a `window x window` square centred on the agent, row by row (north
//!    first), each cell [`features::CHANNELS`] values in steps of 1/255: blocked (obstacle or off the map),
//!    heat `min(P / prior, 4) / 4` (the team's survivor probability relative to the prior:
//!    a pending detection reads high, a well-scanned cell low), scans `min(scans, 4) / 4`,
//!    and a teammate stands here.
//! 2. The coarse map: the area cut into `coarse x coarse` blocks, each block's mean heat
//!    relative to the prior, scaled as above (where the probability mass lies beyond the view).
//! 3. Scalars: battery, mission time left, scan in progress (ticks left over the scan's
//!    ticks), flying, x / (width - 1), y / (height - 1), team coverage, team confirmations
//!    over the expected survivors (capped at 1).
//!
//! All of it is the team's knowledge (the nominal picture folded from scans, as the baselines
//! see it) and the agent's own state; nothing comes from the world's ground truth.
//!
//! # Actions and masks
//!
//! `0..5` = North, East, South, West, Scan (the protocol's `Action::ALL`). The mask allows
//! the moves that stay on the map and, for walkers, off obstacles, and Scan always. An agent that is
//! scanning (busy) or out of battery ignores its action: its mask is Scan alone. A masked-out
//! move is not an error: the agent stays where it is and pays the bump penalty.
//!
//! # Reward (per agent, per tick; [`RewardWeights`], the shipped learner's weights)
//!
//! `confirm` per cell the team confirms from the agent's scan, `detect` per positive reading of
//! the agent's scan on an unconfirmed cell, `expected` times the scan's expected detections on
//! the picture before it (the footprint's sum of `P · pd`), minus `revisit` times the share of
//! the footprint already scanned 3 times or more, minus `time` per tick while the battery
//! lasts, minus `bump` per move that left the agent in place. The scan terms are paid on the
//! tick the scan completes.
//!
//! # Episodes
//!
//! An episode is one mission: reset with a seed builds the world exactly as `xface-eval` does
//! for that mission seed. It terminates when every survivor is found or every battery is
//! empty, and is truncated when the mission's time (or `max_cycles` ticks) is over.

mod features;
mod render;
mod search;
mod solo;
mod vec;

#[cfg(test)]
mod tests;

pub use features::{CHANNELS, SCALARS};
pub use render::CELL_PX;
pub use search::{EnvConfig, EnvError, RewardWeights, SearchEnv, StepEnd};
pub use solo::SoloEnv;
pub use vec::{Buffers, OwnedBuffers, VecEnv};
