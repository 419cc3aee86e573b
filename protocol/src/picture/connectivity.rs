//! What both obstacle generators (the scatter one in `map`, the street grid in `urban`) share:
//! the local test that keeps every free cell reachable from the base, and the error either
//! reports. Its own file so that `map` and `urban` both read it and neither reads the other's
//! internals.

use std::collections::VecDeque;

use thiserror::Error;

use crate::picture::grid::{Cell, Dims};

/// Why a map could not be built.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum MapError {
    #[error(
        "cannot place {wanted} obstacles with every free cell reachable from the base (placed {placed})"
    )]
    TooDense { wanted: usize, placed: usize },
    #[error("base {0} lies outside the grid")]
    BaseOutside(Cell),
}

/// Reusable buffers for the local connectivity test.
pub(crate) struct ConnectivityScratch {
    mark: Vec<u32>,
    epoch: u32,
    queue: VecDeque<Cell>,
}

impl ConnectivityScratch {
    pub(crate) fn new(cells: usize) -> Self {
        Self {
            mark: vec![0; cells],
            epoch: 0,
            queue: VecDeque::new(),
        }
    }

    /// With `blocked` just made an obstacle, are its free neighbours still connected to each
    /// other? If they are, the free region stays one component (it was one before). The search
    /// stops as soon as every neighbour is reached, so it is usually local.
    pub(crate) fn neighbours_still_connected(
        &mut self,
        dims: Dims,
        obstacles: &[bool],
        blocked: Cell,
    ) -> bool {
        let mut targets = [None; 4];
        let mut n_targets = 0;
        for n in dims.neighbours(blocked) {
            if !obstacles[dims.index(n)] {
                targets[n_targets] = Some(n);
                n_targets += 1;
            }
        }
        if n_targets <= 1 {
            return true;
        }
        self.epoch += 1;
        let epoch = self.epoch;
        let Some(start) = targets[0] else { return true };
        let mut remaining = n_targets - 1;
        self.queue.clear();
        self.mark[dims.index(start)] = epoch;
        self.queue.push_back(start);
        while let Some(c) = self.queue.pop_front() {
            for n in dims.neighbours(c) {
                let ni = dims.index(n);
                if obstacles[ni] || self.mark[ni] == epoch {
                    continue;
                }
                self.mark[ni] = epoch;
                if targets[1..n_targets].contains(&Some(n)) {
                    remaining -= 1;
                    if remaining == 0 {
                        return true;
                    }
                }
                self.queue.push_back(n);
            }
        }
        false
    }
}
