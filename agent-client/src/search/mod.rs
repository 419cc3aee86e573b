//! The search agent's brain around the learner: what it observes and how it is rewarded.
//!
//! - [`observation`]: the egocentric window and scalars, identical offline and live.
//! - [`reward`]: the paper's weighted reward.
//! - [`brain`]: per-mission assignment, features, action mask and teacher.
//! - [`ddqn_policy`]: the trained model as a team policy for evaluation.

pub mod brain;
pub mod ddqn_policy;
pub mod observation;
pub mod reward;
