//! The outline of a set of grid cells as polygons: what the exports draw for a sector or the
//! scanned ground, instead of one square per cell.
//!
//! Cells are unit squares centred on integer grid coordinates, so their corners lie at
//! half-integers. The union is taken under 4-connectivity: cells sharing a side are one piece,
//! cells touching only at a corner are separate pieces (what a searcher can walk between
//! without leaving the area).
//!
//! # Method
//!
//! Boundary-edge tracing. Every side of a member cell whose neighbour is not a member is a
//! directed edge, oriented so that the cell lies on its left as seen on a north-up map (with
//! y pointing south that is a clockwise turn in (x, y)). Each boundary vertex then has as many
//! edges leaving as arriving, and the edges chain into closed rings. At a vertex where two
//! cells touch only diagonally two edges leave; the ring takes the one turning towards the
//! cell it came along (a left turn on the map), which keeps diagonal pieces apart. That rule
//! may make one ring pass a vertex twice (a piece whose outer boundary touches one of its
//! holes at a point, or two holes touching), so rings are cut at repeated vertices into simple
//! loops, which OGC and RFC 7946 readers accept (rings of one polygon may touch at points).
//! A loop's signed area says what it is: the outer boundary of a piece runs counter-clockwise
//! on the map, a hole clockwise (RFC 7946's rule), by construction of the edge directions.
//! Every edge of a ring belongs to one 4-connected piece (consecutive edges are sides of one
//! cell or of cells joined through a side), so holes are given to the outer ring of their
//! piece without any point-in-polygon search: linear in the number of cells.

use std::collections::{HashMap, HashSet, VecDeque};

use xface_protocol::picture::grid::Cell;

/// A polygon in grid coordinates (cell corners at half-integers; x east, y south before rotation).
/// `outer` and each hole are closed rings (first point == last point).
#[derive(Clone, Debug, PartialEq)]
pub struct GridPolygon {
    pub outer: Vec<(f64, f64)>,
    pub holes: Vec<Vec<(f64, f64)>>,
}

/// A cell corner on the integer lattice: corner `(i, j)` is grid point `(i - 0.5, j - 0.5)`,
/// so cell `(x, y)` spans corners `(x, y)` to `(x + 1, y + 1)`.
type Vertex = (i32, i32);

/// One boundary side of a member cell, inside on its left as seen on the map.
struct Edge {
    from: Vertex,
    /// Unit step `(dx, dy)` in grid coordinates.
    dir: (i32, i32),
    /// The 4-connected piece of the cell the side belongs to.
    piece: usize,
}

impl Edge {
    fn to(&self) -> Vertex {
        (self.from.0 + self.dir.0, self.from.1 + self.dir.1)
    }
}

/// The outline of a set of cells (their union under 4-connectivity): one polygon per 4-connected
/// piece, cells touching only at a corner are separate pieces. Outer rings run counter-clockwise
/// as seen on a north-up map (in (x, y) with y pointing south that is clockwise), holes the
/// other way (RFC 7946). No repeated or collinear vertices. Duplicate cells are fine; empty in, empty out.
pub fn outline(cells: &[Cell]) -> Vec<GridPolygon> {
    let mut members: Vec<Vertex> = cells
        .iter()
        .map(|c| (i32::from(c.x), i32::from(c.y)))
        .collect();
    // Row-major order makes the output deterministic: pieces come in the order of their first
    // cell, the way the grid is read.
    members.sort_unstable_by_key(|&(x, y)| (y, x));
    members.dedup();
    let set: HashSet<Vertex> = members.iter().copied().collect();
    let pieces = pieces(&members, &set);
    let n_pieces = pieces.values().copied().max().map_or(0, |m| m + 1);

    let edges = boundary_edges(&members, &set, &pieces);
    let mut leaving: HashMap<Vertex, Vec<usize>> = HashMap::new();
    for (i, e) in edges.iter().enumerate() {
        leaving.entry(e.from).or_default().push(i);
    }

    let mut outers: Vec<Vec<Vec<Vertex>>> = vec![Vec::new(); n_pieces];
    let mut holes: Vec<Vec<Vec<Vertex>>> = vec![Vec::new(); n_pieces];
    let mut used = vec![false; edges.len()];
    for start in 0..edges.len() {
        if used[start] {
            continue;
        }
        let Some(ring) = trace(start, &edges, &leaving, &mut used) else {
            continue;
        };
        let piece = edges[start].piece;
        for mut lp in split_loops(&ring) {
            drop_collinear(&mut lp);
            if lp.len() < 4 {
                // A lattice loop has at least four corners; anything less cannot come from
                // well-formed edges and is left out rather than drawn wrong.
                continue;
            }
            let area2 = shoelace2(&lp);
            canonical_start(&mut lp);
            // Negative in (x, y-south) is counter-clockwise on the map: an outer boundary.
            if area2 < 0 {
                outers[piece].push(lp);
            } else if area2 > 0 {
                holes[piece].push(lp);
            }
        }
    }

    let mut out = Vec::with_capacity(n_pieces);
    for (piece_outers, mut piece_holes) in outers.into_iter().zip(holes) {
        piece_holes.sort_unstable_by_key(|r| first_key(r));
        // A 4-connected piece has exactly one outer boundary; should that ever fail, every
        // outer loop is still drawn and the holes stay with the largest, which is never worse
        // than dropping them.
        let largest = piece_outers
            .iter()
            .enumerate()
            .max_by_key(|(_, r)| -shoelace2(r))
            .map(|(i, _)| i);
        let mut piece_holes = Some(piece_holes);
        for (i, outer) in piece_outers.into_iter().enumerate() {
            let hs = if Some(i) == largest {
                piece_holes.take().unwrap_or_default()
            } else {
                Vec::new()
            };
            out.push(GridPolygon {
                outer: to_grid_ring(&outer),
                holes: hs.iter().map(|h| to_grid_ring(h)).collect(),
            });
        }
    }
    out
}

/// Piece index of every member cell (4-connected components), numbered in row-major order of
/// their first cell.
fn pieces(members: &[Vertex], set: &HashSet<Vertex>) -> HashMap<Vertex, usize> {
    let mut piece: HashMap<Vertex, usize> = HashMap::with_capacity(members.len());
    let mut next = 0;
    let mut queue = VecDeque::new();
    for &seed in members {
        if piece.contains_key(&seed) {
            continue;
        }
        piece.insert(seed, next);
        queue.push_back(seed);
        while let Some((x, y)) = queue.pop_front() {
            for n in [(x - 1, y), (x + 1, y), (x, y - 1), (x, y + 1)] {
                if set.contains(&n) && !piece.contains_key(&n) {
                    piece.insert(n, next);
                    queue.push_back(n);
                }
            }
        }
        next += 1;
    }
    piece
}

/// The directed boundary sides of all members. For cell `(x, y)` the sides run west (down
/// from NW to SW), south (SW to SE), east (SE up to NE), north (NE to NW): counter-clockwise on
/// the map, the order of `GeoFrame::cell_corners`.
fn boundary_edges(
    members: &[Vertex],
    set: &HashSet<Vertex>,
    pieces: &HashMap<Vertex, usize>,
) -> Vec<Edge> {
    let mut edges = Vec::new();
    for &(x, y) in members {
        let piece = pieces.get(&(x, y)).copied().unwrap_or(0);
        let sides = [
            ((x - 1, y), (x, y), (0, 1)),
            ((x, y + 1), (x, y + 1), (1, 0)),
            ((x + 1, y), (x + 1, y + 1), (0, -1)),
            ((x, y - 1), (x + 1, y), (-1, 0)),
        ];
        for (neighbour, from, dir) in sides {
            if !set.contains(&neighbour) {
                edges.push(Edge { from, dir, piece });
            }
        }
    }
    edges
}

/// Follows edges from `start` until it comes back, marking them used; the vertices in order
/// (the first not repeated at the end). `None` if the chain breaks, which well-formed edges
/// never do.
fn trace(
    start: usize,
    edges: &[Edge],
    leaving: &HashMap<Vertex, Vec<usize>>,
    used: &mut [bool],
) -> Option<Vec<Vertex>> {
    let mut ring = Vec::new();
    let mut cur = start;
    // Every edge is visited at most once, so this bound is never reached by a closing ring.
    for _ in 0..=edges.len() {
        used[cur] = true;
        let e = &edges[cur];
        ring.push(e.from);
        let next = successor(e, edges, leaving)?;
        if next == start {
            return Some(ring);
        }
        if used[next] {
            return None;
        }
        cur = next;
    }
    None
}

/// The edge a ring takes after `e`: the only one leaving its end, or at a diagonal touch the
/// one turning left on the map (towards the cell `e` ran along), so diagonal pieces stay apart.
fn successor(e: &Edge, edges: &[Edge], leaving: &HashMap<Vertex, Vec<usize>>) -> Option<usize> {
    let out = leaving.get(&e.to())?;
    match out.as_slice() {
        [only] => Some(*only),
        many => many.iter().copied().find(|&o| {
            let d = edges[o].dir;
            // With y pointing south, a negative cross product is a left turn on the map.
            e.dir.0 * d.1 - e.dir.1 * d.0 < 0
        }),
    }
}

/// Cuts a closed vertex sequence at repeated vertices into simple loops.
fn split_loops(ring: &[Vertex]) -> Vec<Vec<Vertex>> {
    let mut loops = Vec::new();
    let mut stack: Vec<Vertex> = Vec::with_capacity(ring.len());
    let mut at: HashMap<Vertex, usize> = HashMap::new();
    for &v in ring {
        if let Some(&i) = at.get(&v) {
            // The path since the last visit of `v` closes on itself: one loop, starting at `v`.
            let lp: Vec<Vertex> = stack.drain(i..).collect();
            for w in &lp {
                at.remove(w);
            }
            loops.push(lp);
        }
        at.insert(v, stack.len());
        stack.push(v);
    }
    if !stack.is_empty() {
        loops.push(stack);
    }
    loops
}

/// Removes vertices in the middle of a straight run (the loop is closed implicitly).
fn drop_collinear(lp: &mut Vec<Vertex>) {
    let n = lp.len();
    if n < 3 {
        return;
    }
    let keep: Vec<bool> = (0..n)
        .map(|i| {
            let (p, c, q) = (lp[(i + n - 1) % n], lp[i], lp[(i + 1) % n]);
            let (d1, d2) = ((c.0 - p.0, c.1 - p.1), (q.0 - c.0, q.1 - c.1));
            d1.0 * d2.1 - d1.1 * d2.0 != 0
        })
        .collect();
    let mut k = keep.iter();
    lp.retain(|_| k.next().copied().unwrap_or(true));
}

/// Twice the signed area (shoelace) in raw (x, y-south) lattice coordinates.
fn shoelace2(lp: &[Vertex]) -> i64 {
    let n = lp.len();
    (0..n)
        .map(|i| {
            let (a, b) = (lp[i], lp[(i + 1) % n]);
            i64::from(a.0) * i64::from(b.1) - i64::from(b.0) * i64::from(a.1)
        })
        .sum()
}

fn first_key(lp: &[Vertex]) -> (i32, i32) {
    lp.first().map_or((0, 0), |&(x, y)| (y, x))
}

/// Starts a loop at its north-most, then west-most vertex, so equal inputs give equal text.
fn canonical_start(lp: &mut [Vertex]) {
    if let Some(i) = (0..lp.len()).min_by_key(|&i| (lp[i].1, lp[i].0)) {
        lp.rotate_left(i);
    }
}

fn to_grid_ring(lp: &[Vertex]) -> Vec<(f64, f64)> {
    let corner = |&(i, j): &Vertex| (f64::from(i) - 0.5, f64::from(j) - 0.5);
    let mut ring: Vec<(f64, f64)> = lp.iter().map(corner).collect();
    if let Some(&first) = ring.first() {
        ring.push(first);
    }
    ring
}

/// A closed ring's signed area by the shoelace formula: positive when it runs
/// counter-clockwise in its own axes (in (lon, lat): counter-clockwise on the globe; in grid
/// (x, y-south): clockwise on a north-up map).
pub fn signed_area(ring: &[(f64, f64)]) -> f64 {
    ring.windows(2)
        .map(|w| w[0].0 * w[1].1 - w[1].0 * w[0].1)
        .sum::<f64>()
        / 2.0
}

/// Whether a closed ring holds `p`, by an even-odd ray cast towards +x (a point exactly on
/// an edge may go either way; cell centres never lie on a cell outline).
pub fn ring_contains(ring: &[(f64, f64)], p: (f64, f64)) -> bool {
    let mut inside = false;
    for w in ring.windows(2) {
        let ((x1, y1), (x2, y2)) = (w[0], w[1]);
        if (y1 > p.1) != (y2 > p.1) {
            let x = x1 + (p.1 - y1) / (y2 - y1) * (x2 - x1);
            if x > p.0 {
                inside = !inside;
            }
        }
    }
    inside
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use proptest::prelude::*;

    use super::*;

    fn cells(xy: &[(u16, u16)]) -> Vec<Cell> {
        xy.iter().map(|&(x, y)| Cell::new(x, y)).collect()
    }

    fn in_polygon(poly: &GridPolygon, p: (f64, f64)) -> bool {
        ring_contains(&poly.outer, p) && !poly.holes.iter().any(|h| ring_contains(h, p))
    }

    /// The invariants every outline must hold, for any input.
    fn check(input: &[Cell], polys: &[GridPolygon]) {
        let set: HashSet<Cell> = input.iter().copied().collect();
        let mut total = 0.0;
        for poly in polys {
            let rings = std::iter::once(&poly.outer).chain(&poly.holes);
            for (k, ring) in rings.enumerate() {
                assert!(ring.len() >= 5, "{ring:?}");
                assert_eq!(ring.first(), ring.last(), "ring not closed");
                let open = &ring[..ring.len() - 1];
                let distinct: HashSet<(i64, i64)> = open
                    .iter()
                    .map(|&(x, y)| ((x * 2.0) as i64, (y * 2.0) as i64))
                    .collect();
                assert_eq!(distinct.len(), open.len(), "repeated vertex {ring:?}");
                let n = open.len();
                for i in 0..n {
                    let (p, c, q) = (open[(i + n - 1) % n], open[i], open[(i + 1) % n]);
                    let cross = (c.0 - p.0) * (q.1 - c.1) - (c.1 - p.1) * (q.0 - c.0);
                    assert!(cross != 0.0, "collinear vertex {c:?} in {ring:?}");
                    // Axis-parallel sides only, corners on half-integers.
                    assert!(c.0 == p.0 || c.1 == p.1);
                    assert_eq!((c.0 + 0.5).fract(), 0.0);
                    assert_eq!((c.1 + 0.5).fract(), 0.0);
                }
                let a = signed_area(ring);
                if k == 0 {
                    assert!(a < 0.0, "outer ring must be counter-clockwise on the map");
                    total -= a;
                } else {
                    assert!(a > 0.0, "hole must be clockwise on the map");
                    total -= a;
                }
            }
        }
        assert_eq!(total, set.len() as f64, "area must equal the cell count");
        let (w, h) = input
            .iter()
            .fold((0, 0), |(w, h), c| (w.max(c.x + 2), h.max(c.y + 2)));
        for y in 0..h {
            for x in 0..w {
                let p = (f64::from(x), f64::from(y));
                let hits = polys.iter().filter(|poly| in_polygon(poly, p)).count();
                let member = set.contains(&Cell::new(x, y));
                assert_eq!(hits, usize::from(member), "cell [{x}, {y}]");
            }
        }
    }

    /// Number of 4-connected components, by flood fill.
    fn components(input: &[Cell]) -> usize {
        let all: HashSet<Vertex> = input
            .iter()
            .map(|c| (i32::from(c.x), i32::from(c.y)))
            .collect();
        let members: Vec<Vertex> = all.iter().copied().collect();
        pieces(&members, &all)
            .values()
            .collect::<HashSet<_>>()
            .len()
    }

    #[test]
    fn empty_in_empty_out() {
        assert!(outline(&[]).is_empty());
    }

    #[test]
    fn a_single_cell_is_its_square_counter_clockwise_on_the_map() {
        let polys = outline(&cells(&[(3, 4)]));
        assert_eq!(
            polys,
            vec![GridPolygon {
                // NW, SW, SE, NE: the order of GeoFrame::cell_corners.
                outer: vec![(2.5, 3.5), (2.5, 4.5), (3.5, 4.5), (3.5, 3.5), (2.5, 3.5)],
                holes: vec![],
            }]
        );
        check(&cells(&[(3, 4)]), &polys);
    }

    #[test]
    fn duplicates_and_a_row_give_one_rectangle_without_collinear_vertices() {
        let input = cells(&[(0, 0), (1, 0), (2, 0), (1, 0), (0, 0)]);
        let polys = outline(&input);
        assert_eq!(polys.len(), 1);
        assert_eq!(
            polys[0].outer,
            vec![
                (-0.5, -0.5),
                (-0.5, 0.5),
                (2.5, 0.5),
                (2.5, -0.5),
                (-0.5, -0.5)
            ]
        );
        check(&input, &polys);
    }

    #[test]
    fn an_l_shape_has_six_corners() {
        let input = cells(&[(0, 0), (0, 1), (0, 2), (1, 2)]);
        let polys = outline(&input);
        assert_eq!(polys.len(), 1);
        assert_eq!(
            polys[0].outer,
            vec![
                (-0.5, -0.5),
                (-0.5, 2.5),
                (1.5, 2.5),
                (1.5, 1.5),
                (0.5, 1.5),
                (0.5, -0.5),
                (-0.5, -0.5)
            ]
        );
        assert!(polys[0].holes.is_empty());
        check(&input, &polys);
    }

    #[test]
    fn a_ring_of_cells_has_a_hole() {
        let mut xy = Vec::new();
        for y in 0..3 {
            for x in 0..3 {
                if (x, y) != (1, 1) {
                    xy.push((x, y));
                }
            }
        }
        let input = cells(&xy);
        let polys = outline(&input);
        assert_eq!(polys.len(), 1);
        assert_eq!(
            polys[0].holes,
            vec![vec![
                (0.5, 0.5),
                (1.5, 0.5),
                (1.5, 1.5),
                (0.5, 1.5),
                (0.5, 0.5)
            ]]
        );
        check(&input, &polys);
    }

    #[test]
    fn cells_touching_at_a_corner_are_separate_pieces() {
        let input = cells(&[(0, 0), (1, 1)]);
        let polys = outline(&input);
        assert_eq!(polys.len(), 2);
        assert_eq!(polys[0].outer.len(), 5);
        assert_eq!(polys[1].outer.len(), 5);
        check(&input, &polys);
        // The other diagonal too.
        let input = cells(&[(1, 0), (0, 1)]);
        let polys = outline(&input);
        assert_eq!(polys.len(), 2);
        check(&input, &polys);
    }

    #[test]
    fn a_hole_touching_the_outer_boundary_at_a_point_is_a_separate_ring() {
        //   # # # .
        //   # . . #
        //   # # # #
        // 4-connected round the left and bottom; (2, 0) and (3, 1) touch only at a corner, so
        // the enclosed pair is a hole meeting the outside at that one point.
        let input = cells(&[
            (0, 0),
            (1, 0),
            (2, 0),
            (0, 1),
            (3, 1),
            (0, 2),
            (1, 2),
            (2, 2),
            (3, 2),
        ]);
        let polys = outline(&input);
        assert_eq!(polys.len(), 1);
        assert_eq!(polys[0].holes.len(), 1);
        check(&input, &polys);
    }

    #[test]
    fn two_holes_touching_at_a_corner_are_two_rings() {
        //   # # # #
        //   # . # #
        //   # # . #
        //   # # # #
        let mut xy = Vec::new();
        for y in 0..4 {
            for x in 0..4 {
                if (x, y) != (1, 1) && (x, y) != (2, 2) {
                    xy.push((x, y));
                }
            }
        }
        let input = cells(&xy);
        let polys = outline(&input);
        assert_eq!(polys.len(), 1);
        assert_eq!(polys[0].holes.len(), 2);
        check(&input, &polys);
    }

    #[test]
    fn an_island_in_a_hole_is_its_own_polygon() {
        // A 5x5 frame with a cell in the middle of its 3x3 hole.
        let mut xy = Vec::new();
        for y in 0..5 {
            for x in 0..5 {
                if x == 0 || y == 0 || x == 4 || y == 4 || (x, y) == (2, 2) {
                    xy.push((x, y));
                }
            }
        }
        let input = cells(&xy);
        let polys = outline(&input);
        assert_eq!(polys.len(), 2);
        assert_eq!(polys[0].holes.len(), 1);
        assert!(polys[1].holes.is_empty());
        check(&input, &polys);
    }

    #[test]
    fn the_grid_edge_and_a_checkerboard_hold() {
        let far = cells(&[(u16::MAX, u16::MAX), (u16::MAX - 1, u16::MAX)]);
        let polys = outline(&far);
        assert_eq!(polys.len(), 1);
        assert_eq!(polys[0].outer[0], (65533.5, 65534.5));
        let mut xy = Vec::new();
        for y in 0..6 {
            for x in 0..6 {
                if (x + y) % 2 == 0 {
                    xy.push((x, y));
                }
            }
        }
        let input = cells(&xy);
        let polys = outline(&input);
        assert_eq!(polys.len(), 18);
        check(&input, &polys);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]

        #[test]
        fn outlines_cover_exactly_the_cells(
            xy in prop::collection::vec((0u16..9, 0u16..9), 0..60)
        ) {
            let input = cells(&xy);
            let polys = outline(&input);
            check(&input, &polys);
            prop_assert_eq!(polys.len(), components(&input));
            prop_assert_eq!(outline(&input), polys, "deterministic");
        }

        #[test]
        fn dense_sets_hold_too(bits in prop::collection::vec(any::<bool>(), 64)) {
            let xy: Vec<(u16, u16)> = bits
                .iter()
                .enumerate()
                .filter(|(_, b)| **b)
                .map(|(i, _)| ((i % 8) as u16, (i / 8) as u16))
                .collect();
            let input = cells(&xy);
            let polys = outline(&input);
            check(&input, &polys);
            prop_assert_eq!(polys.len(), components(&input));
        }
    }
}
