//! A real area's ground, cell by cell: what each cell is (`map = "grid"` scenario files, as
//! `xface-core map import` writes them from OpenStreetMap) and what that means for each kind of
//! agent.
//!
//! | letter | class | responders | robots | drones |
//! |---|---|---|---|---|
//! | `.` | open ground | pass | pass | pass |
//! | `r` | road | pass | pass | pass |
//! | `b` | building, intact or lightly damaged | pass (searched on foot) | pass | pass (looks in from above) |
//! | `d` | damaged building | pass | pass | pass |
//! | `x` | rubble, a destroyed building | pass | pass | pass |
//! | `w` | water | blocked | blocked | pass |
//!
//! Only water blocks: the simulator moves every ground agent one cell per tick wherever it may
//! go, and a ground agent cannot scan a cell it cannot stand on, so a building that blocked
//! responders would hide every survivor inside it from them. What a class slows (rubble for
//! robots, a building's floors for responders) is not modelled yet: every passable cell costs
//! one tick.

use serde::{Deserialize, Serialize};

use crate::picture::grid::{Cell, Dims};

/// What one cell of a real area is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Terrain {
    Open,
    Road,
    Building,
    Damaged,
    Rubble,
    Water,
}

impl Terrain {
    /// Every class, in the order of the letters above.
    pub const ALL: [Terrain; 6] = [
        Terrain::Open,
        Terrain::Road,
        Terrain::Building,
        Terrain::Damaged,
        Terrain::Rubble,
        Terrain::Water,
    ];

    /// The class's letter in a scenario file's `[grid] rows`.
    pub const fn letter(self) -> char {
        match self {
            Terrain::Open => '.',
            Terrain::Road => 'r',
            Terrain::Building => 'b',
            Terrain::Damaged => 'd',
            Terrain::Rubble => 'x',
            Terrain::Water => 'w',
        }
    }

    pub fn from_letter(c: char) -> Option<Terrain> {
        Terrain::ALL.into_iter().find(|t| t.letter() == c)
    }

    /// The class's name, as `map import --json` counts cells.
    pub const fn name(self) -> &'static str {
        match self {
            Terrain::Open => "open",
            Terrain::Road => "road",
            Terrain::Building => "building",
            Terrain::Damaged => "damaged",
            Terrain::Rubble => "rubble",
            Terrain::Water => "water",
        }
    }

    /// Whether a ground agent (a responder or a robot) is kept out; drones fly over all.
    pub const fn blocks_ground(self) -> bool {
        matches!(self, Terrain::Water)
    }
}

/// A real area's grid: each cell's class and its survivor weight (occupancy, in expected
/// people trapped; the scale is the file's, only shares matter to a prior), both row-major,
/// and the cells a ground agent cannot reach.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TerrainGrid {
    pub cells: Vec<Terrain>,
    pub occupancy: Vec<f64>,
    /// Water, and land that water cuts off from the base: the map's obstacles, so that every
    /// free cell is reachable from the base on foot (the map's invariant).
    pub blocked: Vec<bool>,
}

impl TerrainGrid {
    /// The grid of `cells` and `occupancy` (row-major on `dims`), entered at `base`.
    pub fn new(cells: Vec<Terrain>, occupancy: Vec<f64>, dims: Dims, base: Cell) -> Self {
        let n = dims.cells();
        let mut reached = vec![false; n];
        let mut queue = std::collections::VecDeque::new();
        if dims.contains(base) && !cells[dims.index(base)].blocks_ground() {
            reached[dims.index(base)] = true;
            queue.push_back(base);
        }
        while let Some(c) = queue.pop_front() {
            for nb in dims.neighbours(c) {
                let j = dims.index(nb);
                if !reached[j] && !cells[j].blocks_ground() {
                    reached[j] = true;
                    queue.push_back(nb);
                }
            }
        }
        Self {
            cells,
            occupancy,
            blocked: reached.into_iter().map(|r| !r).collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn land_cut_off_by_water_is_blocked_with_the_water() {
        // A river down column 2 cuts columns 3..4 off from the base at (0, 0).
        let dims = Dims::new(5, 3);
        let cells: Vec<Terrain> = (0..dims.cells())
            .map(|i| {
                if i % 5 == 2 {
                    Terrain::Water
                } else {
                    Terrain::Open
                }
            })
            .collect();
        let g = TerrainGrid::new(cells, vec![1.0; dims.cells()], dims, Cell::new(0, 0));
        let blocked: Vec<bool> = (0..dims.cells()).map(|i| i % 5 >= 2).collect();
        assert_eq!(g.blocked, blocked);
    }

    #[test]
    fn letters_round_trip_and_are_distinct() {
        for t in Terrain::ALL {
            assert_eq!(Terrain::from_letter(t.letter()), Some(t));
        }
        assert_eq!(Terrain::from_letter('?'), None);
        let mut letters: Vec<char> = Terrain::ALL.iter().map(|t| t.letter()).collect();
        letters.dedup();
        assert_eq!(letters.len(), Terrain::ALL.len());
    }
}
