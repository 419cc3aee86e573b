//! Search policies: the trait every searcher implements and the three baselines.
//!
//! - [`RandomWalk`]: the paper's mobility model (non-revisit random walk, scan on first entry).
//! - [`Sweep`]: boustrophedon lanes over a balanced partition of the area.
//! - [`Greedy`]: Bayesian search on the shared heatmap (`greedy`), or within the core's
//!   sectors (`assigned`); on the shipped belief (`adaptive`, what the core assigns); on the
//!   truth (`greedy-truth`, the evaluation ceiling); on the truth as finds reveal it
//!   (`greedy-revealed`, the ceiling of learning from finds).
//! - [`Teams`] ([`multi_team`]): two teams' cores in one world, single, sharing or isolated
//!   (`teams-*`).
//! - [`searcher`]: the [`Policy`] trait and the [`MissionStart`] a policy is given.
//! - [`baselines`]: the baselines by name ([`baseline`], [`BASELINES`]).
//!
//! Policies see an `Observation` (`crate::knowledge`: the team's knowledge and the agents' own states), never the
//! world's ground truth.

pub mod baselines;
pub mod greedy;
pub mod multi_team;
mod random_walk;
pub mod searcher;
mod sweep;

pub use baselines::{BASELINES, baseline};
pub use greedy::Greedy;
pub use multi_team::Teams;
pub use random_walk::RandomWalk;
pub use searcher::{MissionStart, Policy};
pub use sweep::Sweep;
