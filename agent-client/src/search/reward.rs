//! The search agent's reward (paper III-B): positive for confirmations and detections,
//! negative per tick of time, for scans of well-scanned ground, for battery use and for
//! bumping into walls, with a term for communication success. All weights are configurable.
//!
//! A decision's reward covers every tick until the agent's next decision (a scan keeps it
//! busy for several), so a transition is one decision, as in "every 1000 agent steps".

use serde::{Deserialize, Serialize};

/// Reward weights.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardWeights {
    /// Per confirmation completed by the agent's scan.
    pub confirm: f32,
    /// Per positive detection (awaiting confirmation) from the agent's scan.
    pub detect: f32,
    /// Per expected detection of a scan, judged on the picture before it (rewards scanning
    /// where survivors are likely, the dense signal behind the sparse finds).
    pub expected: f32,
    /// Per tick spent.
    pub time: f32,
    /// Per scan, times the share of its footprint the team has already scanned 3+ times.
    pub revisit: f32,
    /// Per unit of battery (battery is a fraction in [0, 1]).
    pub battery: f32,
    /// Per successful model sync with the core.
    pub comm: f32,
    /// Per move that left the agent in place (obstacle or edge).
    pub bump: f32,
}

impl Default for RewardWeights {
    fn default() -> Self {
        Self {
            confirm: 10.0,
            detect: 2.0,
            expected: 4.0,
            time: 0.05,
            revisit: 0.5,
            battery: 1.0,
            comm: 0.1,
            bump: 0.5,
        }
    }
}

/// What happened to one agent between two of its decisions.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Outcome {
    pub confirmations: u32,
    pub detections: u32,
    pub expected_detections: f32,
    pub ticks: u32,
    pub revisited_share: f32,
    pub battery_used: f32,
    pub syncs_ok: u32,
    pub bumped: bool,
}

impl RewardWeights {
    pub fn reward(&self, o: &Outcome) -> f32 {
        self.confirm * o.confirmations as f32
            + self.detect * o.detections as f32
            + self.expected * o.expected_detections
            - self.time * o.ticks as f32
            - self.revisit * o.revisited_share
            - self.battery * o.battery_used
            + self.comm * o.syncs_ok as f32
            - if o.bumped { self.bump } else { 0.0 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_are_worth_more_than_their_time() {
        let w = RewardWeights::default();
        let scan_and_confirm = Outcome {
            confirmations: 1,
            detections: 1,
            ticks: 6,
            ..Outcome::default()
        };
        assert!(w.reward(&scan_and_confirm) > 0.0);
        let idle_scan = Outcome {
            ticks: 6,
            revisited_share: 1.0,
            ..Outcome::default()
        };
        assert!(w.reward(&idle_scan) < 0.0);
        let bump = Outcome {
            ticks: 1,
            bumped: true,
            ..Outcome::default()
        };
        assert!(
            w.reward(&bump)
                < w.reward(&Outcome {
                    ticks: 1,
                    ..Outcome::default()
                })
        );
    }
}
