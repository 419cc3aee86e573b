//! Sector allocation and next-target choice.
//!
//! # Algorithm: mass-balanced weighted Voronoi over walking distance
//!
//! The cells to share are the *open* cells: free, reachable by some active agent, and not yet
//! exhausted (not confirmed and P(survivor) still at least `exhausted_ratio` of the prior).
//!
//! 1. Each active agent `i` gets its distance field `d_i` (a BFS around obstacles for walkers,
//!    Manhattan for flyers).
//! 2. Each open cell goes to the agent minimising `w_i * (d_i(c) + 1) * b_i(c)` (ties to the
//!    lower id): a multiplicatively weighted Voronoi diagram, so sectors are compact around the
//!    agents and travel stays short. `b_i` is 1 for an agent alone at its cell; agents sharing
//!    a cell (everyone at the base at the start) each get a bearing, the angular quantiles of
//!    the open cells around them, and `b_i(c) = 1 + (1 - cos(angle(c) - bearing_i)) / 2`, so
//!    they fan out in wedges instead of tying on every cell.
//! 3. The probability mass `M_i` (sum of P(survivor) over agent `i`'s cells) is compared with its
//!    share `T_i = M * perf_i / sum(perf)`, where `perf_i` is the agent's performance (battery
//!    times communication success rate, floored at 0.05). Weights move,
//!    damped, as `w_i *= (M_i/T_i)^(0.5/(1+t))` at iteration `t` and clamped to `[0.8, 1.25]`
//!    (far cells cost nearly the same for every agent, so full steps oscillate): an
//!    overloaded agent's cost grows and it cedes its far cells. Steps 2-3 repeat up to
//!    [`ITERATIONS`] times or until every agent is within 5 % of its share, and the best
//!    partition seen is kept, in the spirit of DARP's iterative balancing without its
//!    connectivity term.
//!
//! Cost: `A` BFS of `O(N)`, one `O(A N)` pass for the base costs (the only trigonometry),
//! plus at most `ITERATIONS` passes of `O(A N)`, for `A` agents and `N` cells:
//! about 25 k cell visits for 40x40 with 8 agents per iteration, well under a millisecond in
//! total. It runs on join, on loss and periodically, never per report.
//!
//! # Next target
//!
//! Per report the core runs one BFS from the agent's position (`O(N)`) and picks, within its
//! sector, the cell maximising `p * pd / (d + scan_ticks)`: expected detections per tick of
//! travel plus scan. An agent whose sector is empty falls back to the best open cell anywhere.

use std::collections::VecDeque;

use xface_protocol::grid::{Cell, Dims};
use xface_protocol::map::Map;
use xface_protocol::picture::Picture;

/// How much a co-located agent's cost grows away from its bearing (opposite: `1 + this`).
pub const BEARING_PENALTY: f64 = 1.0;

/// Balancing iterations.
pub const ITERATIONS: usize = 16;

/// What the allocator needs to know of one active agent.
#[derive(Clone, Copy, Debug)]
pub struct Seat {
    pub id: u32,
    pub position: Cell,
    pub flying: bool,
    /// Relative capacity in `(0, 1]`.
    pub perf: f64,
}

/// Reusable buffers for distance fields.
#[derive(Debug, Default)]
pub struct Scratch {
    queue: VecDeque<Cell>,
    dist: Vec<u32>,
}

impl Scratch {
    /// The distance field from `from` (BFS for walkers, Manhattan for flyers) into `self.dist`.
    pub fn distances(&mut self, map: &Map, from: Cell, flying: bool) -> &[u32] {
        if flying {
            let dims = map.dims;
            self.dist.clear();
            self.dist
                .extend((0..dims.cells()).map(|i| dims.cell(i).manhattan(from)));
        } else {
            map.distances_from(from, &mut self.dist, &mut self.queue);
        }
        &self.dist
    }
}

/// Whether a cell is still worth searching.
pub fn is_open(picture: &Picture, i: usize, threshold: f64) -> bool {
    !picture.obstacles[i] && !picture.confirmed[i] && picture.heat[i] >= threshold
}

/// Partitions the open cells among `seats`: the owner's agent id per cell, `-1` for none.
pub fn allocate(map: &Map, picture: &Picture, threshold: f64, seats: &[Seat]) -> Vec<i64> {
    let n = map.dims.cells();
    let mut owner = vec![-1i64; n];
    if seats.is_empty() {
        return owner;
    }
    let mut scratch = Scratch::default();
    let fields: Vec<Vec<u32>> = seats
        .iter()
        .map(|s| scratch.distances(map, s.position, s.flying).to_vec())
        .collect();
    let open: Vec<usize> = (0..n)
        .filter(|&i| is_open(picture, i, threshold) && fields.iter().any(|f| f[i] != u32::MAX))
        .collect();
    let total_mass: f64 = open.iter().map(|&i| picture.heat[i]).sum();
    let perf_sum: f64 = seats.iter().map(|s| s.perf.max(0.05)).sum();
    let mut weight: Vec<f64> = seats.iter().map(|s| 1.0 / s.perf.max(0.05)).collect();
    let bearings = bearings(map.dims, &open, seats);
    // Base cost per seat and cell: walking distance, times the bearing penalty for agents
    // sharing a cell (all of them at the start, at the base).
    let base_cost: Vec<Vec<f64>> = seats
        .iter()
        .zip(&fields)
        .zip(&bearings)
        .map(|((s, f), bearing)| {
            (0..n)
                .map(|i| {
                    if f[i] == u32::MAX {
                        return f64::INFINITY;
                    }
                    let d = f64::from(f[i]) + 1.0;
                    match bearing {
                        Some(theta) => {
                            let c = map.dims.cell(i);
                            let (dx, dy) = (
                                f64::from(c.x) - f64::from(s.position.x),
                                f64::from(c.y) - f64::from(s.position.y),
                            );
                            if dx == 0.0 && dy == 0.0 {
                                d
                            } else {
                                d * (1.0
                                    + BEARING_PENALTY * (1.0 - (dy.atan2(dx) - theta).cos()) / 2.0)
                            }
                        }
                        None => d,
                    }
                })
                .collect()
        })
        .collect();
    let mut assigned = vec![usize::MAX; n];
    let mut best_assigned = vec![usize::MAX; n];
    let mut best_imbalance = f64::INFINITY;
    for iter in 0..ITERATIONS {
        let mut mass = vec![0.0f64; seats.len()];
        for &i in &open {
            let mut best = usize::MAX;
            let mut best_cost = f64::INFINITY;
            for (k, c) in base_cost.iter().enumerate() {
                if !c[i].is_finite() {
                    continue;
                }
                let cost = weight[k] * c[i];
                if cost < best_cost {
                    best_cost = cost;
                    best = k;
                }
            }
            assigned[i] = best;
            if best != usize::MAX {
                mass[best] += picture.heat[i];
            }
        }
        // Worst relative deviation from the fair share; keep the best partition seen.
        let imbalance = seats
            .iter()
            .zip(&mass)
            .map(|(s, &m)| {
                let target = total_mass * s.perf.max(0.05) / perf_sum;
                if target > 0.0 {
                    (m - target).abs() / target
                } else {
                    0.0
                }
            })
            .fold(0.0, f64::max);
        if imbalance < best_imbalance {
            best_imbalance = imbalance;
            best_assigned.copy_from_slice(&assigned);
        }
        if total_mass <= 0.0 || imbalance < 0.05 {
            break;
        }
        // Damped multiplicative step: far cells have nearly equal costs for every agent, so
        // full steps would oscillate.
        let eta = 0.5 / (1.0 + iter as f64);
        for (k, s) in seats.iter().enumerate() {
            let target = total_mass * s.perf.max(0.05) / perf_sum;
            let ratio = if mass[k] <= 0.0 {
                0.8
            } else {
                (mass[k] / target).powf(eta).clamp(0.8, 1.25)
            };
            weight[k] *= ratio;
        }
    }
    let assigned = best_assigned;
    for &i in &open {
        if let Some(s) = seats.get(assigned[i]) {
            owner[i] = i64::from(s.id);
        }
    }
    owner
}

/// For agents sharing a position, one bearing each: the angular quantiles of the open cells
/// around that position, so co-located agents fan out instead of tying on every cell. `None`
/// for an agent alone at its position.
fn bearings(dims: Dims, open: &[usize], seats: &[Seat]) -> Vec<Option<f64>> {
    let mut out = vec![None; seats.len()];
    let mut groups: std::collections::BTreeMap<Cell, Vec<usize>> =
        std::collections::BTreeMap::new();
    for (k, s) in seats.iter().enumerate() {
        groups.entry(s.position).or_default().push(k);
    }
    for (pos, members) in groups {
        if members.len() < 2 {
            continue;
        }
        let mut angles: Vec<f64> = open
            .iter()
            .map(|&i| dims.cell(i))
            .filter(|&c| c != pos)
            .map(|c| (f64::from(c.y) - f64::from(pos.y)).atan2(f64::from(c.x) - f64::from(pos.x)))
            .collect();
        if angles.is_empty() {
            continue;
        }
        angles.sort_unstable_by(f64::total_cmp);
        let m = members.len() as f64;
        for (j, &k) in members.iter().enumerate() {
            let q = ((j as f64 + 0.5) / m * angles.len() as f64) as usize;
            out[k] = angles.get(q.min(angles.len() - 1)).copied();
        }
    }
    out
}

/// The best cell to scan next for agent `id` at `from`: within its sector if that has any open
/// cell, else anywhere open. `None` when nothing is open.
#[allow(clippy::too_many_arguments)]
pub fn next_target(
    map: &Map,
    picture: &Picture,
    owner: &[i64],
    id: u32,
    from: Cell,
    flying: bool,
    pd: f64,
    scan_ticks: u32,
    threshold: f64,
    scratch: &mut Scratch,
) -> Option<Cell> {
    let dims: Dims = map.dims;
    let dist = scratch.distances(map, from, flying);
    let me = i64::from(id);
    let mut best: Option<(f64, usize)> = None;
    let mut best_any: Option<(f64, usize)> = None;
    for (i, &d) in dist.iter().enumerate() {
        if d == u32::MAX || !is_open(picture, i, threshold) {
            continue;
        }
        let score = picture.heat[i] * pd / (f64::from(d) + f64::from(scan_ticks));
        let slot = if owner.get(i) == Some(&me) {
            &mut best
        } else {
            &mut best_any
        };
        if slot.is_none_or(|(s, _)| score > s) {
            *slot = Some((score, i));
        }
    }
    best.or(best_any).map(|(_, i)| dims.cell(i))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_agents_split_an_open_grid_evenly() {
        let map = Map::open(Dims::new(20, 20), Cell::new(0, 0));
        let pic = Picture::new(&map, 0.01, 2);
        let seats = [
            Seat {
                id: 1,
                position: Cell::new(0, 0),
                flying: false,
                perf: 1.0,
            },
            Seat {
                id: 2,
                position: Cell::new(1, 0),
                flying: false,
                perf: 1.0,
            },
        ];
        let together = [
            Seat {
                id: 1,
                position: Cell::new(0, 0),
                flying: false,
                perf: 1.0,
            },
            Seat {
                id: 2,
                position: Cell::new(0, 0),
                flying: false,
                perf: 1.0,
            },
            Seat {
                id: 3,
                position: Cell::new(0, 0),
                flying: false,
                perf: 1.0,
            },
        ];
        let owner = allocate(&map, &pic, 0.0005, &together);
        for id in 1..=3 {
            let k = owner.iter().filter(|&&o| o == id).count();
            assert!((100..=170).contains(&k), "agent {id} got {k} of 400");
        }
        let owner = allocate(&map, &pic, 0.0005, &seats);
        let a = owner.iter().filter(|&&o| o == 1).count();
        let b = owner.iter().filter(|&&o| o == 2).count();
        assert_eq!(a + b, 400);
        assert!((a as i64 - b as i64).abs() < 60, "{a} vs {b}");
        let mut scratch = Scratch::default();
        let t = next_target(
            &map,
            &pic,
            &owner,
            1,
            Cell::new(0, 0),
            false,
            0.8,
            6,
            0.0005,
            &mut scratch,
        );
        assert_eq!(owner[map.dims.index(t.unwrap())], 1);
    }

    #[test]
    fn no_agents_no_sectors() {
        let map = Map::open(Dims::new(4, 4), Cell::new(0, 0));
        let pic = Picture::new(&map, 0.1, 2);
        assert!(allocate(&map, &pic, 0.0, &[]).iter().all(|&o| o == -1));
    }
}
