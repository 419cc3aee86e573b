//! Mission metrics, computed from the detection curve (definitions: docs/metrics.md).
//!
//! `D(t)` is confirmed survivors after tick `t` divided by survivors placed (1 when none were
//! placed: there is nothing left to find). Times are the end of the tick in which the event
//! happened, in simulated hours.

use serde::Serialize;

/// The figures of one mission.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Metrics {
    /// Mean of `D` over the mission's ticks, in [0, 1].
    pub audc: f64,
    /// Mean of `D` over the first two hours' ticks.
    pub audc_2h: f64,
    /// Hours to the first true confirmation; the mission length when there was none.
    pub ttfd_h: f64,
    /// True when no survivor was confirmed and `ttfd_h` is the mission length.
    pub ttfd_censored: bool,
    /// Hours until 90 % of survivors are confirmed (mission length when never reached).
    pub t90_h: f64,
    pub survivors_found: u32,
    pub survivors_total: u32,
    pub false_confirmations: u32,
    /// Share of free cells scanned at least once.
    pub coverage: f64,
    /// Decisions taken by all agents.
    pub agent_steps: u64,
}

/// Detection-curve inputs: the tick of each true confirmation, sorted.
#[derive(Clone, Copy, Debug)]
pub struct Curve<'a> {
    pub confirmation_ticks: &'a [u32],
    pub survivors_total: u32,
    pub mission_ticks: u32,
    pub tick_s: f64,
}

impl Curve<'_> {
    /// `D(t)` after tick `t`.
    pub fn detection_at(&self, t: u32) -> f64 {
        if self.survivors_total == 0 {
            return 1.0;
        }
        let found = self.confirmation_ticks.partition_point(|&c| c <= t);
        found as f64 / f64::from(self.survivors_total)
    }

    /// Mean of `D(t)` over ticks `0..ticks` (the area under the curve, normalised), in closed
    /// form over the confirmation ticks rather than tick by tick.
    pub fn mean_detection(&self, ticks: u32) -> f64 {
        if ticks == 0 {
            return 0.0;
        }
        if self.survivors_total == 0 {
            return 1.0;
        }
        // A survivor confirmed at tick c contributes to D(t) for t in c..ticks.
        let area: u64 = self
            .confirmation_ticks
            .iter()
            .filter(|&&c| c < ticks)
            .map(|&c| u64::from(ticks - c))
            .sum();
        area as f64 / (f64::from(ticks) * f64::from(self.survivors_total))
    }

    fn hours_after(&self, tick: u32) -> f64 {
        f64::from(tick + 1) * self.tick_s / 3600.0
    }

    fn mission_h(&self) -> f64 {
        f64::from(self.mission_ticks) * self.tick_s / 3600.0
    }

    /// All metrics but coverage, false confirmations and steps, which the caller adds.
    pub fn metrics(&self) -> Metrics {
        let two_h = ((2.0 * 3600.0 / self.tick_s).round() as u32).min(self.mission_ticks);
        let in_mission: Vec<u32> = self
            .confirmation_ticks
            .iter()
            .copied()
            .filter(|&c| c < self.mission_ticks)
            .collect();
        let (ttfd_h, ttfd_censored) = match in_mission.first() {
            Some(&c) => (self.hours_after(c), false),
            None => (self.mission_h(), true),
        };
        let need = (0.9 * f64::from(self.survivors_total)).ceil() as usize;
        let t90_h = if need == 0 {
            0.0
        } else {
            in_mission
                .get(need - 1)
                .map_or(self.mission_h(), |&c| self.hours_after(c))
        };
        Metrics {
            audc: self.mean_detection(self.mission_ticks),
            audc_2h: self.mean_detection(two_h),
            ttfd_h,
            ttfd_censored,
            t90_h,
            survivors_found: in_mission.len() as u32,
            survivors_total: self.survivors_total,
            false_confirmations: 0,
            coverage: 0.0,
            agent_steps: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn curve(ticks: &[u32], total: u32, mission: u32) -> Curve<'_> {
        Curve {
            confirmation_ticks: ticks,
            survivors_total: total,
            mission_ticks: mission,
            tick_s: 20.0,
        }
    }

    #[test]
    fn hand_computed_example() {
        // 2 survivors, 4 ticks, found after ticks 1 and 2: D = 0, .5, 1, 1.
        let c = curve(&[1, 2], 2, 4);
        assert!((c.mean_detection(4) - 2.5 / 4.0).abs() < 1e-12);
        let m = c.metrics();
        assert!((m.ttfd_h - 40.0 / 3600.0).abs() < 1e-12);
        assert!((m.t90_h - 60.0 / 3600.0).abs() < 1e-12);
        assert_eq!(m.survivors_found, 2);
        assert!(!m.ttfd_censored);
    }

    #[test]
    fn nothing_found_is_censored_at_mission_length() {
        let m = curve(&[], 3, 1080).metrics();
        assert_eq!(m.audc, 0.0);
        assert!(m.ttfd_censored);
        assert!((m.ttfd_h - 6.0).abs() < 1e-12);
        assert!((m.t90_h - 6.0).abs() < 1e-12);
    }

    proptest! {
        #[test]
        fn curve_is_monotone_and_metrics_bounded(
            mut ticks in proptest::collection::vec(0u32..2000, 0..40),
            extra in 0u32..10,
            mission in 1u32..2000,
        ) {
            ticks.sort_unstable();
            let total = ticks.len() as u32 + extra;
            let c = curve(&ticks, total, mission);
            let mut prev = 0.0;
            for t in 0..mission {
                let d = c.detection_at(t);
                prop_assert!(d >= prev && (0.0..=1.0).contains(&d));
                prev = d;
            }
            let brute: f64 = (0..mission).map(|t| c.detection_at(t)).sum::<f64>() / f64::from(mission);
            let m = c.metrics();
            prop_assert!((m.audc - brute).abs() < 1e-9);
            prop_assert!((0.0..=1.0).contains(&m.audc) && (0.0..=1.0).contains(&m.audc_2h));
            let mission_h = f64::from(mission) * 20.0 / 3600.0;
            prop_assert!(m.ttfd_h > 0.0 && m.ttfd_h <= mission_h + 1e-9);
            prop_assert!(m.t90_h >= 0.0 && m.t90_h <= mission_h + 1e-9);
            prop_assert!(m.survivors_found <= total);
        }
    }
}
