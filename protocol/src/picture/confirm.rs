//! When the team calls a cell confirmed: the rule every picture and belief applies, read from
//! the scenario file (`scan_requirement`, `confirm_posterior`).

use serde::{Deserialize, Serialize};

/// Default [`ConfirmRule::posterior`] (the scenario key `confirm_posterior`).
pub const DEFAULT_CONFIRM_POSTERIOR: f64 = 0.995;

/// When the team calls a cell confirmed (docs/metrics.md).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConfirmRule {
    /// Positive detections needed, from any agents (at least 1).
    pub scan_requirement: u32,
    /// Posterior P(survivor | the cell's scans) needed, in (0.5, 1).
    pub posterior: f64,
}

impl ConfirmRule {
    pub fn new(scan_requirement: u32, posterior: f64) -> Self {
        Self {
            scan_requirement: scan_requirement.max(1),
            posterior: if posterior.is_finite() {
                posterior.clamp(0.5, 1.0)
            } else {
                DEFAULT_CONFIRM_POSTERIOR
            },
        }
    }

    /// Whether a cell with `positives` and posterior `p` is confirmed.
    pub fn holds(&self, positives: u32, p: f64) -> bool {
        positives >= self.scan_requirement && p >= self.posterior
    }
}
