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

/// The eight cells around a cell, clockwise from north; even positions are its orthogonal
/// neighbours, and each is orthogonally adjacent to the next.
const RING: [(i32, i32); 8] = [
    (0, -1),
    (1, -1),
    (1, 0),
    (1, 1),
    (0, 1),
    (-1, 1),
    (-1, 0),
    (-1, -1),
];

/// Whether the free orthogonal neighbours of `centre` all lie in one run of free cells around
/// it: then they are joined without it, and no search is needed. When they are not, they may
/// still be joined further away (the search decides), so this only ever answers "joined"
/// where the search would too: the maps stay the same, most blocks skip the search.
fn ring_joins(dims: Dims, obstacles: &[bool], centre: Cell) -> bool {
    let free = RING.map(|(dx, dy)| {
        dims.checked(i32::from(centre.x) + dx, i32::from(centre.y) + dy)
            .is_some_and(|c| !obstacles[dims.index(c)])
    });
    let Some(start) = free.iter().position(|&f| !f) else {
        return true;
    };
    let (mut runs, mut in_run, mut has_orthogonal) = (0, false, false);
    for step in 1..=8 {
        let k = (start + step) % 8;
        if free[k] {
            if !in_run {
                in_run = true;
                has_orthogonal = false;
            }
            has_orthogonal |= k % 2 == 0;
        } else if in_run {
            in_run = false;
            runs += usize::from(has_orthogonal);
        }
    }
    runs <= 1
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
        if n_targets <= 1 || ring_joins(dims, obstacles, blocked) {
            return true;
        }
        self.bfs_joins(dims, obstacles, &targets[..n_targets])
    }

    /// Whether a search from the first of `targets` over free cells reaches all the others.
    fn bfs_joins(&mut self, dims: Dims, obstacles: &[bool], targets: &[Option<Cell>]) -> bool {
        let n_targets = targets.len();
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    /// The ring's shortcut never answers "joined" where the search would not.
    #[test]
    fn the_ring_shortcut_agrees_with_the_search() {
        let dims = Dims::new(9, 7);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut scratch = ConnectivityScratch::new(dims.cells());
        let (mut shortcuts, mut checked) = (0, 0);
        for _ in 0..3000 {
            let density = rng.random_range(0.1..0.6);
            let mut obstacles: Vec<bool> = (0..dims.cells())
                .map(|_| rng.random_bool(density))
                .collect();
            let c = dims.cell(rng.random_range(0..dims.cells()));
            obstacles[dims.index(c)] = true;
            let targets: Vec<Option<Cell>> = dims
                .neighbours(c)
                .filter(|n| !obstacles[dims.index(*n)])
                .map(Some)
                .collect();
            if targets.len() < 2 {
                continue;
            }
            checked += 1;
            if ring_joins(dims, &obstacles, c) {
                shortcuts += 1;
                assert!(
                    scratch.bfs_joins(dims, &obstacles, &targets),
                    "{c} in {obstacles:?}"
                );
            }
        }
        assert!(shortcuts > checked / 4, "{shortcuts} of {checked}");
    }
}
