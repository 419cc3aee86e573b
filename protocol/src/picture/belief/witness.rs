//! A person's word on a cell: a commander's verdict, or a responder who searched it (the
//! module docs of [`super`], "A person's word").

use super::team::{Belief, Mode};
use crate::picture::grid::Cell;
use crate::picture::shared::Picture;

impl Belief {
    /// What a person established at cell `i`, if anyone did.
    pub(super) fn witnessed_at(&self, i: usize) -> Option<bool> {
        self.witnessed.get(i).copied().flatten()
    }

    /// What a person established at `cell`: `Some(true)` someone is there, `Some(false)`
    /// nobody is, `None` no word (or off the grid).
    pub fn witnessed(&self, cell: Cell) -> Option<bool> {
        if !self.dims.contains(cell) {
            return None;
        }
        self.witnessed_at(self.dims.index(cell))
    }

    /// Takes a person's word that someone is (`present`) or nobody is at `cell` as the cell's
    /// truth, and rewrites `pic`: a cell found is confirmed, a cell found empty is
    /// unconfirmed with heat 0. An adaptive belief refits at once, so the sensor estimate, the
    /// prior and every cell's heat follow (a rejected cell's positives become false alarms).
    /// Returns whether anything changed; off-grid cells and obstacles are ignored, and so is
    /// the same word twice.
    pub fn witness(&mut self, pic: &mut Picture, cell: Cell, present: bool) -> bool {
        if !self.dims.contains(cell) {
            return false;
        }
        let i = self.dims.index(cell);
        if !self.free[i] || self.witnessed_at(i) == Some(present) {
            return false;
        }
        if self.witnessed.is_empty() {
            self.witnessed = vec![None; self.free.len()];
        }
        self.witnessed[i] = Some(present);
        let was_confirmed = pic.confirmed[i];
        pic.set_cell(cell, pic.scans[i], pic.positives[i], 0.0, present);
        if self.mode == Mode::Adaptive {
            if present && !was_confirmed {
                self.add_near_confirmed(cell);
            } else if !present && was_confirmed {
                self.rebuild_near_base(pic);
            }
            self.refit(pic);
        }
        true
    }

    /// The "near confirmed" feature from `pic`'s confirmed cells alone, after a cell left them.
    fn rebuild_near_base(&mut self, pic: &Picture) {
        let mut base = vec![0.0; self.free.len()];
        for i in (0..pic.confirmed.len()).filter(|&i| pic.confirmed[i]) {
            self.spread(self.dims.cell(i), 1.0, &mut base);
        }
        for (x, &b) in self.features.iter_mut().zip(&base) {
            x[super::survivor_prior::NEAR_CONFIRMED] = b;
        }
        self.near_base = base;
    }
}
