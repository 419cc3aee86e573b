//! Breadth-first path finding on the grid with reusable buffers.

use std::collections::VecDeque;

use xface_protocol::picture::grid::{Cell, Direction};
use xface_protocol::picture::map::Map;

/// BFS distances and parents from one origin; buffers are kept between searches.
#[derive(Clone, Debug, Default)]
pub struct PathFinder {
    dist: Vec<u32>,
    parent: Vec<u8>,
    queue: VecDeque<Cell>,
}

const NO_PARENT: u8 = u8::MAX;

impl PathFinder {
    /// Distances from `from` to every cell; a walker enters only free cells, a flyer any.
    pub fn search(&mut self, map: &Map, from: Cell, flying: bool) {
        let dims = map.dims;
        self.dist.clear();
        self.dist.resize(dims.cells(), u32::MAX);
        self.parent.clear();
        self.parent.resize(dims.cells(), NO_PARENT);
        self.queue.clear();
        if !dims.contains(from) {
            return;
        }
        self.dist[dims.index(from)] = 0;
        self.queue.push_back(from);
        while let Some(c) = self.queue.pop_front() {
            let d = self.dist[dims.index(c)] + 1;
            for (k, dir) in Direction::ALL.into_iter().enumerate() {
                let Some(n) = dims.step(c, dir) else { continue };
                let ni = dims.index(n);
                if self.dist[ni] != u32::MAX || (!flying && map.obstacles[ni]) {
                    continue;
                }
                self.dist[ni] = d;
                self.parent[ni] = k as u8;
                self.queue.push_back(n);
            }
        }
    }

    /// Distance from the last origin to the cell with row-major index `i` (`u32::MAX` when
    /// unreachable).
    pub fn dist(&self, i: usize) -> u32 {
        self.dist.get(i).copied().unwrap_or(u32::MAX)
    }

    /// All distances of the last search, row-major.
    pub fn distances(&self) -> &[u32] {
        &self.dist
    }

    /// The moves from the last origin to `target`, last move first (pop to walk). Empty when
    /// `target` is the origin or unreachable.
    pub fn path_to(&self, map: &Map, target: Cell, out: &mut Vec<Direction>) {
        out.clear();
        let dims = map.dims;
        if !dims.contains(target) || self.dist(dims.index(target)) == u32::MAX {
            return;
        }
        let mut c = target;
        loop {
            let k = self.parent[dims.index(c)];
            if k == NO_PARENT {
                break;
            }
            let dir = Direction::ALL[k as usize];
            out.push(dir);
            let (dx, dy) = dir.delta();
            match dims.checked(i32::from(c.x) - dx, i32::from(c.y) - dy) {
                Some(prev) => c = prev,
                None => break,
            }
        }
    }
}
