//! The search agent's brain around the learner: what it observes and how it is rewarded.
//!
//! - [`observation`]: the egocentric window and scalars, identical offline and live.
//! - [`reward`]: the paper's weighted reward.

pub mod observation;
pub mod reward;
