//! Urban obstacle maps: rectangular buildings on a block grid separated by streets.
//!
//! The scatter generator (`Map::generate`) spreads single
//! obstacles uniformly; a collapsed town looks different, with buildings in blocks, streets
//! between them and rubble along the building edges. [`generate_urban`] builds that in three
//! steps:
//!
//! 1. A street lattice: streets `street_cells` wide, phased so that the base lies on a street
//!    row and a street column. Of the period pairs (one per axis, differing by at most one
//!    cell) the one whose *expected* building count comes closest to `wanted` from below is
//!    taken; the expectation is exact, border clipping included, so buildings carry about the
//!    obstacle ratio and rubble only tops up. When even the widest spacing would overfill (a low ratio),
//!    blocks are left as empty lots at random.
//! 2. One rectangle per block, sides drawn per axis in `building_cells`, at a random offset,
//!    clipped to the grid. Blocks are visited in random order and a building that would exceed
//!    `wanted` is skipped, so buildings never overshoot and nothing has to be torn down.
//! 3. Rubble: single obstacles on free cells 8-adjacent to an obstacle (then, if those run out,
//!    on any free cell), each kept only if the cell's free 4-neighbours stay connected, until
//!    the count is exact.
//!
//! Step 2 needs no connectivity search. Streets are never built on and every street row crosses
//! every street column, so the streets are one free component holding the base. A free cell of
//! a block lies outside its one rectangle's column range or its row range, so it walks straight
//! along its column or row to the block edge, and in each axis a block borders a street on at
//! least one side (the base's street crosses the grid). Step 3 keeps that with the scatter
//! generator's local test.

use rand::seq::SliceRandom;
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use crate::picture::connectivity::{ConnectivityScratch, MapError};
use crate::picture::grid::{Cell, Dims};

/// Shape of an urban map.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UrbanShape {
    /// Smallest and largest building side in cells, drawn per building and axis. Reversed
    /// bounds are swapped, 0 counts as 1, and sides beyond the grid are clipped to it.
    pub building_cells: [u32; 2],
    /// Street width in cells; 0 counts as 1, since the streets are what keeps the map
    /// connected.
    pub street_cells: u32,
}

impl Default for UrbanShape {
    fn default() -> Self {
        Self {
            building_cells: [3, 6],
            street_cells: 1,
        }
    }
}

/// Obstacles of an urban map: row-major, `true` = blocked; exactly `wanted` blocked cells;
/// `base` free; every free cell 4-connected to `base`. Deterministic given `rng`.
pub fn generate_urban(
    dims: Dims,
    base: Cell,
    wanted: usize,
    shape: UrbanShape,
    rng: &mut impl Rng,
) -> Result<Vec<bool>, MapError> {
    build(dims, base, wanted, shape, rng).map(|(obstacles, _)| obstacles)
}

/// Obstacle cells (row-major over `dims`) with at least `neighbours` of their 8 neighbours
/// blocked, off-grid counting as open: the bodies and corners of buildings and rubble heaps as opposed to loose debris,
/// without the map edge making cells along it look dense.
pub fn dense_rubble(obstacles: &[bool], dims: Dims, neighbours: u32) -> Vec<bool> {
    (0..dims.cells())
        .map(|i| {
            obstacles[i] && ring(dims, i).filter(|&j| obstacles[j]).count() as u32 >= neighbours
        })
        .collect()
}

/// Cells within Chebyshev `radius` of a dense-rubble cell ([`dense_rubble`] with
/// `neighbours`), obstacles included: the zone where survivors of a rubble placement lie and
/// the belief's "near rubble" features.
pub fn rubble_zone(obstacles: &[bool], dims: Dims, radius: u32, neighbours: u32) -> Vec<bool> {
    let mut zone = vec![false; dims.cells()];
    let r = radius as i32;
    for (i, _) in dense_rubble(obstacles, dims, neighbours)
        .iter()
        .enumerate()
        .filter(|(_, d)| **d)
    {
        let c = dims.cell(i);
        for dy in -r..=r {
            for dx in -r..=r {
                if let Some(z) = dims.checked(i32::from(c.x) + dx, i32::from(c.y) + dy) {
                    zone[dims.index(z)] = true;
                }
            }
        }
    }
    zone
}

/// [`generate_urban`], also returning how many obstacles are buildings (the rest is rubble),
/// which the tests hold against the wanted count.
fn build(
    dims: Dims,
    base: Cell,
    wanted: usize,
    shape: UrbanShape,
    rng: &mut impl Rng,
) -> Result<(Vec<bool>, usize), MapError> {
    if !dims.contains(base) {
        return Err(MapError::BaseOutside(base));
    }
    let cells = dims.cells();
    let mut obstacles = vec![false; cells];
    if wanted == 0 {
        return Ok((obstacles, 0));
    }
    let [a, b] = shape.building_cells;
    let longest = u32::from(dims.width.max(dims.height));
    let hi = i64::from(a.max(b).clamp(1, longest));
    let lo = i64::from(a.min(b)).clamp(1, hi);
    let street = i64::from(shape.street_cells.max(1));
    let x = Axis::through(dims.width, base.x, street, rng);
    let y = Axis::through(dims.height, base.y, street, rng);
    let (x, y, keep) = choose_periods(x, y, lo, hi, wanted);

    let mut blocks: Vec<(i64, i64)> = x
        .block_starts()
        .flat_map(|bx| y.block_starts().map(move |by| (bx, by)))
        .collect();
    blocks.shuffle(rng);
    let width = usize::from(dims.width);
    let mut buildings = 0;
    for (bx, by) in blocks {
        if keep < 1.0 && !rng.random_bool(keep) {
            continue;
        }
        let (x0, x1) = x.building(bx, lo, hi, rng);
        let (y0, y1) = y.building(by, lo, hi, rng);
        let area = (x1 - x0) * (y1 - y0);
        if area == 0 || buildings + area > wanted {
            continue;
        }
        for row in obstacles[y0 * width..y1 * width].chunks_exact_mut(width) {
            row[x0..x1].fill(true);
        }
        buildings += area;
    }

    let placed = add_rubble(dims, base, wanted, buildings, &mut obstacles, rng);
    if placed < wanted {
        return Err(MapError::TooDense { wanted, placed });
    }
    Ok((obstacles, buildings))
}

/// Blocks single cells until `wanted` are blocked (or no cell can be), returning the count.
/// Cells next to an obstacle are drawn first, and a cell is listed again each time rubble lands
/// next to it, so rubble heaps up in the nooks along the buildings; any free cell comes after
/// those run out.
fn add_rubble(
    dims: Dims,
    base: Cell,
    wanted: usize,
    mut placed: usize,
    obstacles: &mut [bool],
    rng: &mut impl Rng,
) -> usize {
    let base = dims.index(base);
    let mut scratch = ConnectivityScratch::new(dims.cells());
    let mut near: Vec<usize> = (0..dims.cells())
        .filter(|&i| !obstacles[i] && i != base && ring(dims, i).any(|j| obstacles[j]))
        .collect();
    let mut anywhere: Option<Vec<usize>> = None;
    while placed < wanted {
        let i = if near.is_empty() {
            let order = anywhere.get_or_insert_with(|| {
                let mut order: Vec<usize> = (0..dims.cells()).collect();
                order.shuffle(rng);
                order
            });
            match order.pop() {
                Some(i) => i,
                None => break,
            }
        } else {
            near.swap_remove(rng.random_range(0..near.len()))
        };
        if i == base || obstacles[i] {
            continue;
        }
        obstacles[i] = true;
        if scratch.neighbours_still_connected(dims, obstacles, dims.cell(i)) {
            placed += 1;
            near.extend(ring(dims, i).filter(|&j| !obstacles[j] && j != base));
        } else {
            obstacles[i] = false;
        }
    }
    placed
}

/// The street lattice along one axis: position `p` is street when
/// `(p - origin) mod period < street`; the `period - street` positions after a street form a
/// block.
#[derive(Clone, Copy, Debug)]
struct Axis {
    len: i64,
    origin: i64,
    period: i64,
    street: i64,
}

impl Axis {
    /// An axis of length `len` whose streets pass through `base`, at a random place across the
    /// street's width; the period is set later.
    fn through(len: u16, base: u16, street: i64, rng: &mut impl Rng) -> Self {
        Self {
            len: i64::from(len),
            origin: i64::from(base) - rng.random_range(0..street),
            period: street + 1,
            street,
        }
    }

    fn with_period(self, period: i64) -> Self {
        Self { period, ..self }
    }

    fn block_side(self) -> i64 {
        self.period - self.street
    }

    /// Start of every block reaching into `0..len`, the first and last possibly off-grid.
    fn block_starts(self) -> impl Iterator<Item = i64> {
        let first = (self.origin + self.street).rem_euclid(self.period) - self.period;
        let side = self.block_side();
        (0..)
            .map(move |j| first + j * self.period)
            .take_while(move |&start| start < self.len)
            .filter(move |&start| start + side > 0)
    }

    /// The side range of a building in a block: the shape's, cut to the block.
    fn sides(self, lo: i64, hi: i64) -> (i64, i64) {
        let side = self.block_side();
        (lo.min(side), hi.min(side))
    }

    /// A building's extent in the block at `start`: side and offset drawn uniformly, then
    /// clipped to the grid (possibly empty).
    fn building(self, start: i64, lo: i64, hi: i64, rng: &mut impl Rng) -> (usize, usize) {
        let (short, long) = self.sides(lo, hi);
        let side = rng.random_range(short..=long);
        let from = start + rng.random_range(0..=self.block_side() - side);
        let (from, to) = self.clip(from, side);
        (from as usize, to as usize)
    }

    /// `[from, from + side)` cut to `0..len`, `from == to` when disjoint.
    fn clip(self, from: i64, side: i64) -> (i64, i64) {
        let to = (from + side).clamp(0, self.len);
        (from.clamp(0, to), to)
    }

    /// Expected number of building positions along this axis, summed over the blocks. The two
    /// axes are drawn independently, so the expected building count is the product of both.
    fn expected_cover(self, lo: i64, hi: i64) -> f64 {
        let (short, long) = self.sides(lo, hi);
        let side = self.block_side();
        let sides = (long - short + 1) as f64;
        self.block_starts()
            .map(|start| {
                if start >= 0 && start + side <= self.len {
                    return (short + long) as f64 / 2.0;
                }
                let per_side: f64 = (short..=long)
                    .map(|s| {
                        let offsets = side - s + 1;
                        let covered: i64 = (0..offsets)
                            .map(|u| {
                                let (from, to) = self.clip(start + u, s);
                                to - from
                            })
                            .sum();
                        covered as f64 / offsets as f64
                    })
                    .sum();
                per_side / sides
            })
            .sum()
    }
}

/// The periods whose expected building count comes closest to `wanted` from below, and the
/// share of blocks to build on: 1, unless even blocks twice the longest building apart would
/// overfill, when that spacing is kept and lots are left empty at random instead of widening
/// the streets further.
fn choose_periods(x: Axis, y: Axis, lo: i64, hi: i64, wanted: usize) -> (Axis, Axis, f64) {
    let periods = x.street + 1..=x.street + 2 * hi;
    let cover = |axis: Axis| -> Vec<(Axis, f64)> {
        periods
            .clone()
            .map(|p| {
                let axis = axis.with_period(p);
                (axis, axis.expected_cover(lo, hi))
            })
            .collect()
    };
    let (xs, ys) = (cover(x), cover(y));
    let wanted = wanted as f64;
    let mut below: Option<(Axis, Axis, f64)> = None;
    let mut sparsest: Option<(Axis, Axis, f64)> = None;
    for (i, &(xa, xc)) in xs.iter().enumerate() {
        for &(ya, yc) in &ys[i.saturating_sub(1)..(i + 2).min(ys.len())] {
            let expected = xc * yc;
            if expected <= wanted && below.is_none_or(|(_, _, e)| expected > e) {
                below = Some((xa, ya, expected));
            }
            if sparsest.is_none_or(|(_, _, e)| expected < e) {
                sparsest = Some((xa, ya, expected));
            }
        }
    }
    match (below, sparsest) {
        (Some((xa, ya, _)), _) => (xa, ya, 1.0),
        (None, Some((xa, ya, expected))) => (xa, ya, wanted / expected),
        (None, None) => (x, y, 1.0),
    }
}

/// Row-major indices of the on-grid 8-neighbours of cell `i`.
fn ring(dims: Dims, i: usize) -> impl Iterator<Item = usize> {
    const OFFSETS: [(i32, i32); 8] = [
        (-1, -1),
        (0, -1),
        (1, -1),
        (-1, 0),
        (1, 0),
        (-1, 1),
        (0, 1),
        (1, 1),
    ];
    let c = dims.cell(i);
    OFFSETS.into_iter().filter_map(move |(dx, dy)| {
        dims.checked(i32::from(c.x) + dx, i32::from(c.y) + dy)
            .map(|n| dims.index(n))
    })
}

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;

    use super::*;
    use crate::seed::{self, Stream};
    use proptest::prelude::*;

    fn wanted(dims: Dims, ratio: f64) -> usize {
        let cells = dims.cells();
        ((ratio * cells as f64).round() as usize).min(cells - 1)
    }

    /// Obstacles and building count at `ratio`.
    fn urban(
        dims: Dims,
        base: Cell,
        ratio: f64,
        shape: UrbanShape,
        seed: u64,
    ) -> (Vec<bool>, usize) {
        let mut rng = seed::rng(seed, Stream::Map);
        build(dims, base, wanted(dims, ratio), shape, &mut rng).unwrap()
    }

    /// Exact count, base free, every free cell reachable from the base.
    fn check(dims: Dims, base: Cell, wanted: usize, obstacles: &[bool]) -> Result<(), String> {
        let blocked = obstacles.iter().filter(|&&o| o).count();
        if blocked != wanted {
            return Err(format!("{blocked} obstacles, wanted {wanted}"));
        }
        if obstacles[dims.index(base)] {
            return Err(format!("base {base} blocked"));
        }
        // Reachability by a plain breadth-first search here, independent of `Map`'s.
        let mut seen = vec![false; obstacles.len()];
        seen[dims.index(base)] = true;
        let mut queue = VecDeque::from([base]);
        while let Some(c) = queue.pop_front() {
            for n in dims.neighbours(c) {
                let ni = dims.index(n);
                if !obstacles[ni] && !seen[ni] {
                    seen[ni] = true;
                    queue.push_back(n);
                }
            }
        }
        match (0..obstacles.len()).find(|&i| !obstacles[i] && !seen[i]) {
            Some(i) => Err(format!("{} unreachable", dims.cell(i))),
            None => Ok(()),
        }
    }

    /// Share of obstacles inside a fully blocked 2x2 square: every cell of a building at least
    /// two wide each way, but only about a tenth of uniform scatter at a ratio of 0.3.
    fn in_squares(dims: Dims, obstacles: &[bool]) -> f64 {
        let (w, h) = (usize::from(dims.width), usize::from(dims.height));
        let mut covered = vec![false; obstacles.len()];
        for y in 0..h - 1 {
            for x in 0..w - 1 {
                let square = [
                    y * w + x,
                    y * w + x + 1,
                    (y + 1) * w + x,
                    (y + 1) * w + x + 1,
                ];
                if square.iter().all(|&i| obstacles[i]) {
                    square.iter().for_each(|&i| covered[i] = true);
                }
            }
        }
        let blocked = obstacles.iter().filter(|&&o| o).count();
        covered.iter().filter(|&&c| c).count() as f64 / blocked as f64
    }

    proptest! {
        #[test]
        fn every_free_cell_is_reachable(
            w in 2u16..60,
            h in 2u16..60,
            ratio in 0.0f64..0.5,
            (fx, fy) in (0.0f64..1.0, 0.0f64..1.0),
            sides in [1u32..=50, 1u32..=50],
            street in 1u32..=5,
            seed: u64,
        ) {
            let dims = Dims::new(w, h);
            let base = Cell::new((fx * f64::from(w)) as u16, (fy * f64::from(h)) as u16);
            let shape = UrbanShape { building_cells: sides, street_cells: street };
            let wanted = wanted(dims, ratio);
            let map = generate_urban(dims, base, wanted, shape, &mut seed::rng(seed, Stream::Map));
            let map = map.map_err(|e| TestCaseError::fail(e.to_string()))?;
            check(dims, base, wanted, &map).map_err(TestCaseError::fail)?;
            let again = generate_urban(dims, base, wanted, shape, &mut seed::rng(seed, Stream::Map));
            prop_assert_eq!(Ok(map), again);
        }
    }

    #[test]
    fn tiny_grids_and_odd_shapes() {
        let shapes = [
            UrbanShape::default(),
            UrbanShape {
                building_cells: [0, 0],
                street_cells: 0,
            },
            UrbanShape {
                building_cells: [50, 1],
                street_cells: 5,
            },
            UrbanShape {
                building_cells: [1, 1],
                street_cells: 1,
            },
        ];
        for (w, h) in [(1, 1), (1, 5), (2, 2), (3, 2), (4, 4)] {
            let dims = Dims::new(w, h);
            for base in (0..dims.cells()).map(|i| dims.cell(i)) {
                for shape in shapes {
                    for wanted in 0..dims.cells() {
                        let mut rng = seed::rng(u64::from(w * h) + wanted as u64, Stream::Map);
                        let map = generate_urban(dims, base, wanted, shape, &mut rng).unwrap();
                        if let Err(e) = check(dims, base, wanted, &map) {
                            panic!("{w}x{h} base {base} {shape:?} wanted {wanted}: {e}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn impossible_requests_are_errors() {
        let dims = Dims::new(2, 2);
        let mut rng = seed::rng(1, Stream::Map);
        let shape = UrbanShape::default();
        assert_eq!(
            generate_urban(dims, Cell::new(0, 0), 4, shape, &mut rng),
            Err(MapError::TooDense {
                wanted: 4,
                placed: 3
            })
        );
        assert_eq!(
            generate_urban(dims, Cell::new(2, 0), 1, shape, &mut rng),
            Err(MapError::BaseOutside(Cell::new(2, 0)))
        );
    }

    #[test]
    fn looks_urban_and_depends_on_the_seed() {
        let dims = Dims::new(35, 35);
        let base = Cell::new(0, 0);
        let shape = UrbanShape::default();
        let maps: Vec<(Vec<bool>, usize)> =
            (0..5).map(|s| urban(dims, base, 0.3, shape, s)).collect();
        for (obstacles, buildings) in &maps {
            let wanted = wanted(dims, 0.3);
            check(dims, base, wanted, obstacles).unwrap();
            assert!(buildings * 10 >= wanted * 8, "{buildings} building cells");
            assert!(in_squares(dims, obstacles) >= 0.8);
        }
        assert_ne!(maps[0].0, maps[1].0);
    }

    #[test]
    fn scatter_does_not_look_urban() {
        // The check above must tell the generators apart: uniform scatter at the same count.
        let dims = Dims::new(35, 35);
        let mut rng = seed::rng(3, Stream::Map);
        let mut order: Vec<usize> = (1..dims.cells()).collect();
        order.shuffle(&mut rng);
        let mut obstacles = vec![false; dims.cells()];
        for &i in &order[..wanted(dims, 0.3)] {
            obstacles[i] = true;
        }
        assert!(in_squares(dims, &obstacles) < 0.3);
    }

    #[test]
    fn low_ratios_leave_lots_empty() {
        // Far below what the widest spacing fills: buildings still carry most of the count.
        let dims = Dims::new(40, 40);
        let base = Cell::new(17, 23);
        let (obstacles, buildings) = urban(dims, base, 0.05, UrbanShape::default(), 9);
        let wanted = wanted(dims, 0.05);
        check(dims, base, wanted, &obstacles).unwrap();
        assert!(buildings * 2 >= wanted, "{buildings} building cells");
    }

    #[test]
    fn dense_rubble_counts_eight_neighbours_and_the_edge_as_open() {
        // 4x3:   # # # .
        //        # # . .
        //        . . . #
        let o = [
            true, true, true, false, //
            true, true, false, false, //
            false, false, false, true,
        ];
        let dims = Dims::new(4, 3);
        let dense = |n| dense_rubble(&o, dims, n);
        // Blocked 8-neighbours: [0,0] 3, [1,0] 4, [2,0] 2, [0,1] 3, [1,1] 4, [3,2] 0.
        let expect =
            |cells: &[usize]| -> Vec<bool> { (0..12).map(|i| cells.contains(&i)).collect() };
        assert_eq!(dense(0), expect(&[0, 1, 2, 4, 5, 11]));
        assert_eq!(dense(3), expect(&[0, 1, 4, 5]));
        assert_eq!(dense(4), expect(&[1, 5]));
        assert_eq!(dense(5), expect(&[]));
    }
}
