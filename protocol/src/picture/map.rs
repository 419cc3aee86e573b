//! The mission map: size, obstacles and base, derived from a scenario and a seed.
//!
//! The core and the simulated world both call [`Map::generate`] with the same scenario and
//! seed and so hold the same map; survivors come from a separate seed stream that only the
//! world reads.

use std::collections::VecDeque;

use rand::seq::SliceRandom;

use crate::picture::grid::{Cell, Dims};
use crate::picture::urban::UrbanShape;
use crate::scenario::{MapKind, Scenario};
use crate::seed::{self, Stream};

use crate::picture::connectivity::ConnectivityScratch;
pub use crate::picture::connectivity::MapError;

/// Obstacles and base of a grid.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Map {
    pub dims: Dims,
    /// Row-major; `true` = impassable.
    pub obstacles: Vec<bool>,
    pub base: Cell,
}

impl Map {
    /// Places `scenario.obstacle_count()` obstacles (seed stream [`Stream::Map`]): for
    /// `map = "urban"` as buildings on a street grid ([`crate::picture::urban`]); otherwise uniformly
    /// at random, skipping any cell whose blocking would cut a free cell off from the base.
    /// Either way every free cell stays reachable.
    pub fn generate(scenario: &Scenario, seed: u64) -> Result<Map, MapError> {
        let dims = scenario.dims();
        let base = scenario.base;
        if !dims.contains(base) {
            return Err(MapError::BaseOutside(base));
        }
        if let Some(grid) = &scenario.grid {
            // A real area: its cells decide (water, and land the water cuts off).
            return Ok(Map {
                dims,
                obstacles: grid.blocked.clone(),
                base,
            });
        }
        let wanted = scenario.obstacle_count();
        let mut rng = seed::rng(seed, Stream::Map);
        if scenario.map == MapKind::Urban {
            let shape = UrbanShape {
                building_cells: scenario.building_cells,
                street_cells: scenario.street_cells,
            };
            let obstacles =
                crate::picture::urban::generate_urban(dims, base, wanted, shape, &mut rng)?;
            return Ok(Map {
                dims,
                obstacles,
                base,
            });
        }
        let mut order: Vec<usize> = (0..dims.cells())
            .filter(|&i| i != dims.index(base))
            .collect();
        order.shuffle(&mut rng);
        let mut obstacles = vec![false; dims.cells()];
        let mut scratch = ConnectivityScratch::new(dims.cells());
        let mut placed = 0;
        for i in order {
            if placed == wanted {
                break;
            }
            obstacles[i] = true;
            if scratch.neighbours_still_connected(dims, &obstacles, dims.cell(i)) {
                placed += 1;
            } else {
                obstacles[i] = false;
            }
        }
        if placed < wanted {
            return Err(MapError::TooDense { wanted, placed });
        }
        Ok(Map {
            dims,
            obstacles,
            base,
        })
    }

    /// A map with no obstacles (tests, benches).
    pub fn open(dims: Dims, base: Cell) -> Map {
        Map {
            dims,
            obstacles: vec![false; dims.cells()],
            base,
        }
    }

    pub fn is_free(&self, cell: Cell) -> bool {
        self.dims.contains(cell) && !self.obstacles[self.dims.index(cell)]
    }

    pub fn free_count(&self) -> usize {
        self.obstacles.iter().filter(|&&o| !o).count()
    }

    /// Free cells in row-major order.
    pub fn free_cells(&self) -> impl Iterator<Item = Cell> + '_ {
        (0..self.dims.cells())
            .filter(|&i| !self.obstacles[i])
            .map(|i| self.dims.cell(i))
    }

    /// Walking distances (4-neighbour, around obstacles) from `from` to every cell; `u32::MAX`
    /// where unreachable. `from` may be an obstacle (a drone over rubble): it starts the search
    /// but only free cells are entered.
    pub fn distances_from(&self, from: Cell, out: &mut Vec<u32>, queue: &mut VecDeque<Cell>) {
        out.clear();
        out.resize(self.dims.cells(), u32::MAX);
        queue.clear();
        if !self.dims.contains(from) {
            return;
        }
        out[self.dims.index(from)] = 0;
        queue.push_back(from);
        while let Some(c) = queue.pop_front() {
            let d = out[self.dims.index(c)] + 1;
            for n in self.dims.neighbours(c) {
                let ni = self.dims.index(n);
                if !self.obstacles[ni] && out[ni] == u32::MAX {
                    out[ni] = d;
                    queue.push_back(n);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_grid_maps_obstacles_are_its_blocked_cells() {
        let s = ScenarioFile::parse(crate::scenario::tests::GRID, "g.toml")
            .unwrap()
            .resolve_seeded(1);
        let map = Map::generate(&s, 1).unwrap();
        assert_eq!(map.obstacles, s.grid.as_ref().unwrap().blocked);
        assert!(map.is_free(map.base));
    }
    use crate::scenario::ScenarioFile;
    use proptest::prelude::*;

    fn scenario(w: u32, h: u32, ratio: f64) -> Scenario {
        let src = format!(
            "name = \"t\"\nwidth = {w}\nheight = {h}\nhours = 1.0\nsurvivors = 1\n\
             detection_prob = 0.8\nscan_requirement = 2\nscan_range = 2\n\
             obstacle_ratio = {ratio}\n[agents]\nresponder = 2\n"
        );
        ScenarioFile::parse(&src, "t.toml")
            .unwrap()
            .resolve_seeded(0)
    }

    proptest! {
        #[test]
        fn every_free_cell_is_reachable(w in 2u32..40, h in 2u32..40, ratio in 0.0f64..0.35, seed: u64) {
            let s = scenario(w, h, ratio);
            let map = Map::generate(&s, seed).unwrap();
            prop_assert_eq!(map.obstacles.iter().filter(|&&o| o).count(), s.obstacle_count());
            prop_assert!(map.is_free(map.base));
            let mut dist = Vec::new();
            map.distances_from(map.base, &mut dist, &mut VecDeque::new());
            for c in map.free_cells() {
                prop_assert!(dist[map.dims.index(c)] != u32::MAX, "{} unreachable", c);
            }
            prop_assert_eq!(&map, &Map::generate(&s, seed).unwrap());
        }
    }

    #[test]
    fn different_seeds_give_different_maps() {
        let s = scenario(25, 25, 0.3);
        assert_ne!(Map::generate(&s, 1).unwrap(), Map::generate(&s, 2).unwrap());
    }
}
