//! Grid geometry: cells, directions, actions and Manhattan footprints.
//!
//! Cells are `[x, y]` with x the column, y the row and `[0, 0]` the north-west corner; row-major
//! arrays index `y * width + x` (docs/http-api.md).

use serde::{Deserialize, Serialize};

/// One grid cell, `[x, y]` on the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(from = "[u16; 2]", into = "[u16; 2]")]
pub struct Cell {
    pub x: u16,
    pub y: u16,
}

impl Cell {
    pub const fn new(x: u16, y: u16) -> Self {
        Self { x, y }
    }

    /// Manhattan distance between two cells.
    pub fn manhattan(self, other: Cell) -> u32 {
        u32::from(self.x.abs_diff(other.x)) + u32::from(self.y.abs_diff(other.y))
    }
}

impl From<[u16; 2]> for Cell {
    fn from([x, y]: [u16; 2]) -> Self {
        Self { x, y }
    }
}

impl From<Cell> for [u16; 2] {
    fn from(c: Cell) -> Self {
        [c.x, c.y]
    }
}

impl std::fmt::Display for Cell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "[{}, {}]", self.x, self.y)
    }
}

/// The four compass moves.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Direction {
    North,
    East,
    South,
    West,
}

impl Direction {
    pub const ALL: [Direction; 4] = [
        Direction::North,
        Direction::East,
        Direction::South,
        Direction::West,
    ];

    /// `(dx, dy)`; north is towards row 0.
    pub const fn delta(self) -> (i32, i32) {
        match self {
            Direction::North => (0, -1),
            Direction::East => (1, 0),
            Direction::South => (0, 1),
            Direction::West => (-1, 0),
        }
    }
}

/// An agent's decision for one step: the paper's action set `A` (docs/paper.md: 5 actions).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Action {
    Move(Direction),
    Scan,
}

impl Action {
    /// Number of discrete actions (`|A|` in Eq. 1).
    pub const COUNT: usize = 5;
    /// All actions in their index order: North, East, South, West, Scan.
    pub const ALL: [Action; 5] = [
        Action::Move(Direction::North),
        Action::Move(Direction::East),
        Action::Move(Direction::South),
        Action::Move(Direction::West),
        Action::Scan,
    ];

    pub const fn index(self) -> usize {
        match self {
            Action::Move(Direction::North) => 0,
            Action::Move(Direction::East) => 1,
            Action::Move(Direction::South) => 2,
            Action::Move(Direction::West) => 3,
            Action::Scan => 4,
        }
    }

    /// The action with index `i`, or `None` when out of range.
    pub fn from_index(i: usize) -> Option<Action> {
        Action::ALL.get(i).copied()
    }
}

/// Grid dimensions and row-major indexing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dims {
    pub width: u16,
    pub height: u16,
}

impl Dims {
    pub const fn new(width: u16, height: u16) -> Self {
        Self { width, height }
    }

    pub const fn cells(self) -> usize {
        self.width as usize * self.height as usize
    }

    pub fn contains(self, cell: Cell) -> bool {
        cell.x < self.width && cell.y < self.height
    }

    /// Row-major index. The caller guarantees `contains(cell)`.
    pub fn index(self, cell: Cell) -> usize {
        debug_assert!(self.contains(cell));
        cell.y as usize * self.width as usize + cell.x as usize
    }

    /// The cell at row-major index `i` (`i < cells()`).
    pub fn cell(self, i: usize) -> Cell {
        let w = self.width as usize;
        Cell::new((i % w) as u16, (i / w) as u16)
    }

    /// The cell at signed coordinates, if on the grid.
    pub fn checked(self, x: i32, y: i32) -> Option<Cell> {
        if x >= 0 && y >= 0 && x < i32::from(self.width) && y < i32::from(self.height) {
            Some(Cell::new(x as u16, y as u16))
        } else {
            None
        }
    }

    /// The neighbour of `cell` in `dir`, if on the grid.
    pub fn step(self, cell: Cell, dir: Direction) -> Option<Cell> {
        let (dx, dy) = dir.delta();
        self.checked(i32::from(cell.x) + dx, i32::from(cell.y) + dy)
    }

    /// On-grid 4-neighbours of `cell`.
    pub fn neighbours(self, cell: Cell) -> impl Iterator<Item = Cell> {
        Direction::ALL
            .into_iter()
            .filter_map(move |d| self.step(cell, d))
    }
}

/// The offsets of a Manhattan ball of radius `r`, precomputed once so scans iterate without
/// allocating.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Footprint {
    radius: u32,
    offsets: Vec<(i32, i32)>,
}

impl Footprint {
    pub fn new(radius: u32) -> Self {
        let r = radius as i32;
        let mut offsets = Vec::with_capacity((2 * r as usize + 1).pow(2));
        for dy in -r..=r {
            let span = r - dy.abs();
            for dx in -span..=span {
                offsets.push((dx, dy));
            }
        }
        Self { radius, offsets }
    }

    pub fn radius(&self) -> u32 {
        self.radius
    }

    /// Number of offsets in the ball: `2r^2 + 2r + 1`.
    pub fn len(&self) -> usize {
        self.offsets.len()
    }

    pub fn is_empty(&self) -> bool {
        self.offsets.is_empty()
    }

    /// The on-grid cells within the ball around `centre`.
    pub fn cells(&self, dims: Dims, centre: Cell) -> impl Iterator<Item = Cell> + '_ {
        let (cx, cy) = (i32::from(centre.x), i32::from(centre.y));
        self.offsets
            .iter()
            .filter_map(move |&(dx, dy)| dims.checked(cx + dx, cy + dy))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn footprint_size_matches_closed_form() {
        for r in 0..6u32 {
            assert_eq!(Footprint::new(r).len() as u32, 2 * r * r + 2 * r + 1);
        }
    }

    #[test]
    fn footprint_is_clipped_at_the_corner() {
        let dims = Dims::new(10, 10);
        let n = Footprint::new(2).cells(dims, Cell::new(0, 0)).count();
        assert_eq!(n, 6); // (0,0) (1,0) (2,0) (0,1) (1,1) (0,2)
    }

    #[test]
    fn index_round_trips() {
        let dims = Dims::new(7, 5);
        for i in 0..dims.cells() {
            assert_eq!(dims.index(dims.cell(i)), i);
        }
    }

    #[test]
    fn action_indices_round_trip() {
        for (i, a) in Action::ALL.iter().enumerate() {
            assert_eq!(a.index(), i);
            assert_eq!(Action::from_index(i), Some(*a));
        }
        assert_eq!(Action::from_index(5), None);
    }

    #[test]
    fn cell_is_an_array_on_the_wire() {
        let json = serde_json::to_string(&Cell::new(3, 4)).unwrap();
        assert_eq!(json, "[3,4]");
    }
}
