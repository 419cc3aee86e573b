//! The shared mission picture and the Bayesian scan update.
//!
//! Every component that folds scans into knowledge uses this one rule: the core's heatmap,
//! the baselines' team belief and the learner's observation. Per free cell it keeps
//! P(survivor), the team's scan count, the positive detections awaiting confirmation, and
//! whether the cell is confirmed.
//!
//! Update on a scan of a cell by an agent with detection probability `pd` and false-alarm
//! probability `fa` (docs/cli.md, policies):
//! - negative: `p <- p (1 - pd) / (1 - p pd)` (after k misses from `p0`:
//!   `p0 (1-pd)^k / (1 - p0 + p0 (1-pd)^k)`), with a false-alarm term when `fa > 0`:
//!   `p <- p (1 - pd) / (p (1 - pd) + (1 - p)(1 - fa))`;
//! - positive: `p <- p pd / (p pd + (1 - p) fa)` (1 when `fa = 0`);
//! - a cell is confirmed when its posterior reaches [`ConfirmRule::posterior`] and it has at
//!   least [`ConfirmRule::scan_requirement`] positives from any agents (negatives count
//!   against it through the posterior); a confirmed cell has found its survivor and drops to
//!   `p = 0`; further scans of it change nothing. With no false alarms one positive makes
//!   `p = 1`, so the rule is then the count alone.
//!
//! Why the posterior: under a correct sensor model the posterior is a martingale, so the
//! expected share of empty cells among those confirmed at `P >= c` is at most `1 - c`; a
//! count alone confirms an empty cell once enough rescans of it come back positive, which
//! after full coverage they keep doing.

use serde::{Deserialize, Serialize};

use crate::picture::confirm::ConfirmRule;
use crate::picture::grid::{Cell, Dims};
use crate::picture::map::Map;

/// Posterior after one negative scan.
pub fn negative_update(p: f64, pd: f64, fa: f64) -> f64 {
    let miss = p * (1.0 - pd);
    let denom = miss + (1.0 - p) * (1.0 - fa);
    if denom <= 0.0 { p } else { miss / denom }
}

/// Posterior after one positive scan.
pub fn positive_update(p: f64, pd: f64, fa: f64) -> f64 {
    let hit = p * pd;
    let denom = hit + (1.0 - p) * fa;
    if denom <= 0.0 { p } else { hit / denom }
}

/// What one scanned cell did to the picture.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ScanEffect {
    /// Obstacle, off the grid, or already confirmed: nothing changed.
    Ignored,
    Negative,
    /// A positive that leaves the cell unconfirmed with this many positives so far.
    Pending(u32),
    /// This positive completed the confirmation (count and posterior).
    Confirmed,
}

/// The team's knowledge of the area.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Picture {
    pub dims: Dims,
    /// Row-major; `true` = impassable.
    pub obstacles: Vec<bool>,
    /// P(survivor) per cell (0 on obstacles and confirmed cells).
    pub heat: Vec<f64>,
    /// Team scans per cell.
    pub scans: Vec<u32>,
    /// Positive detections per cell (kept once confirmed; a remote confirmation sets 0).
    pub positives: Vec<u32>,
    pub confirmed: Vec<bool>,
    pub scan_requirement: u32,
    /// The posterior a confirmation needs ([`ConfirmRule::posterior`]).
    pub confirm_posterior: f64,
    scanned_cells: usize,
    free_cells: usize,
    confirmed_count: usize,
}

impl Picture {
    /// A fresh picture: every free cell at `prior`, confirming by `rule`.
    pub fn new(map: &Map, prior: f64, rule: ConfirmRule) -> Self {
        let rule = ConfirmRule::new(rule.scan_requirement, rule.posterior);
        let heat = map
            .obstacles
            .iter()
            .map(|&o| if o { 0.0 } else { prior })
            .collect();
        let n = map.dims.cells();
        Self {
            dims: map.dims,
            obstacles: map.obstacles.clone(),
            heat,
            scans: vec![0; n],
            positives: vec![0; n],
            confirmed: vec![false; n],
            scan_requirement: rule.scan_requirement,
            confirm_posterior: rule.posterior,
            scanned_cells: 0,
            free_cells: map.free_count(),
            confirmed_count: 0,
        }
    }

    /// The rule this picture confirms by.
    pub fn rule(&self) -> ConfirmRule {
        ConfirmRule {
            scan_requirement: self.scan_requirement,
            posterior: self.confirm_posterior,
        }
    }

    /// Folds one scanned cell into the picture with the sequential Bayes update under `pd`
    /// and `fa` (the nominal rule; a [`crate::picture::belief::Belief`] computes the posterior itself
    /// and calls [`Picture::record`] and [`Picture::settle`]).
    pub fn apply(&mut self, cell: Cell, detected: bool, pd: f64, fa: f64) -> ScanEffect {
        let Some(i) = self.record(cell, detected) else {
            return ScanEffect::Ignored;
        };
        let p = if detected {
            positive_update(self.heat[i], pd, fa)
        } else {
            negative_update(self.heat[i], pd, fa)
        };
        self.settle(i, detected, p)
    }

    /// Counts one scan of `cell` (coverage, scans, positives) and returns its index, or
    /// `None` for an obstacle, an off-grid or an already confirmed cell (nothing changes).
    /// The caller then settles the cell with its posterior.
    pub fn record(&mut self, cell: Cell, detected: bool) -> Option<usize> {
        if !self.dims.contains(cell) {
            return None;
        }
        let i = self.dims.index(cell);
        if self.obstacles[i] || self.confirmed[i] {
            return None;
        }
        if self.scans[i] == 0 {
            self.scanned_cells += 1;
        }
        self.scans[i] = self.scans[i].saturating_add(1);
        if detected {
            self.positives[i] = self.positives[i].saturating_add(1);
        }
        Some(i)
    }

    /// Writes the posterior `p` of cell `i`, just scanned ([`Picture::record`]), and confirms
    /// it when the rule holds.
    pub fn settle(&mut self, i: usize, detected: bool, p: f64) -> ScanEffect {
        self.settle_with(i, detected, p, p)
    }

    /// [`Picture::settle`] with the rule judged on `confirm_p`, a posterior under a more
    /// cautious sensor model than the heat's `p` (the belief's, when its estimates are
    /// uncertain).
    pub fn settle_with(&mut self, i: usize, detected: bool, p: f64, confirm_p: f64) -> ScanEffect {
        if self.rule().holds(self.positives[i], confirm_p.min(p)) {
            self.confirmed[i] = true;
            self.confirmed_count += 1;
            self.heat[i] = 0.0;
            return ScanEffect::Confirmed;
        }
        self.heat[i] = if p.is_finite() {
            p.clamp(0.0, 1.0)
        } else {
            0.0
        };
        if detected {
            ScanEffect::Pending(self.positives[i])
        } else {
            ScanEffect::Negative
        }
    }

    /// Sets one free cell to the state another holder of the picture (the core) reports,
    /// keeping the coverage and confirmation counts right. Off-grid cells, obstacles and a
    /// non-finite `heat` are ignored; heat is clamped to `[0, 1]` and 0 once confirmed.
    pub fn set_cell(&mut self, cell: Cell, scans: u32, positives: u32, heat: f64, confirmed: bool) {
        if !self.dims.contains(cell) || !heat.is_finite() {
            return;
        }
        let i = self.dims.index(cell);
        if self.obstacles[i] {
            return;
        }
        match (self.scans[i] > 0, scans > 0) {
            (false, true) => self.scanned_cells += 1,
            (true, false) => self.scanned_cells -= 1,
            _ => {}
        }
        match (self.confirmed[i], confirmed) {
            (false, true) => self.confirmed_count += 1,
            (true, false) => self.confirmed_count -= 1,
            _ => {}
        }
        self.scans[i] = scans;
        self.positives[i] = positives;
        self.confirmed[i] = confirmed;
        self.heat[i] = if confirmed { 0.0 } else { heat.clamp(0.0, 1.0) };
    }

    /// Share of free cells scanned at least once.
    pub fn coverage(&self) -> f64 {
        if self.free_cells == 0 {
            0.0
        } else {
            self.scanned_cells as f64 / self.free_cells as f64
        }
    }

    pub fn confirmed_count(&self) -> usize {
        self.confirmed_count
    }

    pub fn free_count(&self) -> usize {
        self.free_cells
    }

    pub fn is_free(&self, cell: Cell) -> bool {
        self.dims.contains(cell) && !self.obstacles[self.dims.index(cell)]
    }

    /// Cells with positives, not confirmed (whatever their posterior now).
    pub fn pending(&self) -> impl Iterator<Item = Cell> + '_ {
        (0..self.dims.cells())
            .filter(|&i| self.positives[i] > 0 && !self.confirmed[i])
            .map(|i| self.dims.cell(i))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Under a correct sensor model, cells confirmed at posterior >= c are empty at most
        /// a share 1 - c of the time (the posterior is a martingale): simulated here on a
        /// sample of cells whose survivors are drawn from the prior.
        #[test]
        fn confirmed_cells_are_rarely_empty(seed in 0u64..8) {
            use rand::{RngExt, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let (prior, pd, fa, c) = (0.1, 0.6, 0.05, 0.95);
            let map = Map::open(Dims::new(100, 100), Cell::new(0, 0));
            let mut pic = Picture::new(&map, prior, ConfirmRule::new(1, c));
            let truth: Vec<bool> = (0..10_000).map(|_| rng.random::<f64>() < prior).collect();
            for _ in 0..60 {
                for (i, &t) in truth.iter().enumerate() {
                    let hit = rng.random::<f64>() < if t { pd } else { fa };
                    pic.apply(map.dims.cell(i), hit, pd, fa);
                }
            }
            let confirmed = pic.confirmed.iter().filter(|&&x| x).count();
            let empty = pic.confirmed.iter().zip(&truth).filter(|&(&x, &t)| x && !t).count();
            prop_assert!(confirmed > 800);
            prop_assert!((empty as f64) <= (1.0 - c) * confirmed as f64 + 3.0 * (confirmed as f64 * (1.0 - c)).sqrt(),
                "{} empty of {}", empty, confirmed);
        }

        /// The closed form: after k misses, p_k = p0 (1-q)^k / (1 - p0 + p0 (1-q)^k).
        #[test]
        fn k_misses_match_closed_form(p0 in 0.0f64..1.0, q in 0.0f64..1.0, k in 0u32..40) {
            let mut p = p0;
            for _ in 0..k {
                p = negative_update(p, q, 0.0);
            }
            let m = (1.0 - q).powi(k as i32);
            let closed = p0 * m / (1.0 - p0 + p0 * m);
            prop_assert!((p - closed).abs() <= 1e-9 * closed.max(1e-12) + 1e-15, "{} vs {}", p, closed);
        }

        #[test]
        fn posteriors_stay_probabilities(p in 0.0f64..=1.0, pd in 0.0f64..=1.0, fa in 0.0f64..0.5) {
            for v in [negative_update(p, pd, fa), positive_update(p, pd, fa)] {
                prop_assert!((0.0..=1.0).contains(&v));
            }
        }
    }

    #[test]
    fn confirmation_needs_the_required_positives() {
        let map = Map::open(Dims::new(3, 3), Cell::new(0, 0));
        let mut pic = Picture::new(&map, 0.1, ConfirmRule::new(3, 0.995));
        let c = Cell::new(1, 1);
        assert_eq!(pic.apply(c, true, 0.8, 0.0), ScanEffect::Pending(1));
        assert_eq!(pic.apply(c, false, 0.8, 0.0), ScanEffect::Negative);
        assert_eq!(
            pic.heat[4], 1.0,
            "with no false alarms a positive is certain"
        );
        assert_eq!(pic.apply(c, true, 0.8, 0.0), ScanEffect::Pending(2));
        assert_eq!(pic.apply(c, true, 0.8, 0.0), ScanEffect::Confirmed);
        assert_eq!(pic.apply(c, true, 0.8, 0.0), ScanEffect::Ignored);
        assert_eq!(pic.confirmed_count(), 1);
        assert_eq!(pic.heat[4], 0.0);
        assert!((pic.coverage() - 1.0 / 9.0).abs() < 1e-12);
    }

    /// With false alarms the count is not enough: negatives between positives hold the
    /// posterior under the threshold, and the cell waits for more evidence.
    #[test]
    fn confirmation_needs_the_posterior_too() {
        let map = Map::open(Dims::new(3, 3), Cell::new(0, 0));
        let mut pic = Picture::new(&map, 0.02, ConfirmRule::new(2, 0.995));
        let c = Cell::new(1, 1);
        let (pd, fa) = (0.6, 0.02);
        assert_eq!(pic.apply(c, true, pd, fa), ScanEffect::Pending(1));
        assert_eq!(pic.apply(c, false, pd, fa), ScanEffect::Negative);
        assert_eq!(pic.apply(c, false, pd, fa), ScanEffect::Negative);
        // Two positives, two negatives: logit 0.02 + 2 ln 30 + 2 ln(0.4/0.98) < logit 0.995.
        assert_eq!(pic.apply(c, true, pd, fa), ScanEffect::Pending(2));
        assert!(pic.heat[4] < 0.995 && pic.heat[4] > 0.5, "{}", pic.heat[4]);
        // Three and two: logit 0.989, still short; a fourth positive settles it.
        assert_eq!(pic.apply(c, true, pd, fa), ScanEffect::Pending(3));
        assert_eq!(pic.apply(c, true, pd, fa), ScanEffect::Confirmed);
        // A high posterior alone does not confirm: the count is needed as well.
        let mut strict = Picture::new(&map, 0.5, ConfirmRule::new(3, 0.9));
        assert_eq!(strict.apply(c, true, 0.9, 0.001), ScanEffect::Pending(1));
        assert!(strict.heat[4] > 0.99);
        assert_eq!(strict.confirmed_count(), 0);
    }

    #[test]
    fn set_cell_takes_another_picture_state_and_keeps_the_counts() {
        let mut map = Map::open(Dims::new(3, 3), Cell::new(0, 0));
        map.obstacles[8] = true;
        let mut pic = Picture::new(&map, 0.1, ConfirmRule::new(3, 0.995));
        let c = Cell::new(1, 1);
        pic.set_cell(c, 4, 2, 0.7, false);
        assert_eq!((pic.scans[4], pic.positives[4], pic.heat[4]), (4, 2, 0.7));
        assert!((pic.coverage() - 1.0 / 8.0).abs() < 1e-12);
        pic.set_cell(c, 5, 3, 0.9, true);
        assert_eq!((pic.confirmed_count(), pic.heat[4]), (1, 0.0));
        assert_eq!(pic.apply(c, true, 0.8, 0.0), ScanEffect::Ignored);
        // Set twice, counted once; obstacles, off-grid cells and NaN heat change nothing.
        pic.set_cell(c, 5, 3, 0.0, true);
        pic.set_cell(Cell::new(2, 2), 1, 0, 0.5, false);
        pic.set_cell(Cell::new(7, 7), 1, 0, 0.5, false);
        pic.set_cell(Cell::new(0, 1), 1, 0, f64::NAN, false);
        assert_eq!(pic.confirmed_count(), 1);
        assert!((pic.coverage() - 1.0 / 8.0).abs() < 1e-12);
        assert_eq!(pic.heat[8], 0.0);
        pic.set_cell(Cell::new(0, 1), 2, 0, 1.5, false);
        assert_eq!(pic.heat[3], 1.0, "clamped");
    }
}
