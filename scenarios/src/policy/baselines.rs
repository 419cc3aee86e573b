//! The baseline searchers by the names `xface-eval --policy` takes.

use super::greedy::Greedy;
use super::multi_team::{self, Teams};
use super::random_walk::RandomWalk;
use super::searcher::Policy;
use super::sweep::Sweep;

/// The baseline names `by_name` knows.
pub const BASELINES: [&str; 11] = [
    "random-walk",
    "sweep",
    "greedy",
    "assigned",
    "adaptive",
    "greedy-truth",
    "greedy-revealed",
    "teams-single",
    "teams-shared",
    "teams-shared-maps",
    "teams-isolated",
];

/// A fresh baseline by name.
pub fn baseline(name: &str) -> Option<Box<dyn Policy>> {
    match name {
        "random-walk" => Some(Box::new(RandomWalk::default())),
        "sweep" => Some(Box::new(Sweep::default())),
        "greedy" => Some(Box::new(Greedy::anywhere())),
        "assigned" => Some(Box::new(Greedy::in_sectors())),
        // With the uniform prior (calibration only); `xface-eval` hands it the shipped prior.
        "adaptive" => Some(Box::new(Greedy::adaptive(
            Default::default(),
            Default::default(),
        ))),
        "greedy-truth" => Some(Box::new(Greedy::on_truth())),
        "greedy-revealed" => Some(Box::new(Greedy::on_revealed())),
        _ => multi_team::sharing_of(name).map(|sharing| {
            Box::new(Teams::new(sharing, Default::default(), Default::default())) as Box<dyn Policy>
        }),
    }
}
