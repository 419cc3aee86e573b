//! Boustrophedon sweep over a balanced partition of the area.
//!
//! The free cells are split, column by column, into one vertical strip per agent with equal
//! free-cell counts. Scan points lie on a global lattice (lanes every `L` rows, a point every
//! `s` cells along a lane, each lane shifted by `o`) chosen as the sparsest lattice that gives
//! every interior cell `ceil(scan_requirement / pd)` looks: the expected number of looks for
//! `scan_requirement` positives. Each agent visits its strip's points lane by lane, alternating
//! direction, scanning once at each, and starts again when done. It adapts to nothing.

use xface_protocol::picture::grid::{Action, Cell, Direction, Footprint};
use xface_protocol::picture::map::Map;

use super::searcher::{MissionStart, Policy};
use crate::knowledge::Observation;
use crate::path::PathFinder;

#[derive(Clone, Debug, Default)]
pub struct Sweep {
    routes: Vec<Vec<Cell>>,
    next: Vec<usize>,
    paths: Vec<Vec<Direction>>,
    heading: Vec<Option<Cell>>,
    finder: PathFinder,
}

/// Lane spacing, point spacing, per-lane shift and repeats per point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Lattice {
    lane: u32,
    step: u32,
    shift: u32,
    repeats: u32,
}

impl Lattice {
    fn contains(&self, x: i64, y: i64) -> bool {
        let (l, s) = (i64::from(self.lane), i64::from(self.step));
        if y.rem_euclid(l) != 0 {
            return false;
        }
        let lane_no = y.div_euclid(l);
        (x - lane_no * i64::from(self.shift)).rem_euclid(s) == 0
    }

    /// The sparsest lattice giving every cell at least `looks` looks with `footprint`.
    fn choose(footprint: &Footprint, looks: u32) -> Lattice {
        let r = footprint.radius() as i64;
        let max = 2 * footprint.radius() + 1;
        let fp_len = footprint.len() as u32;
        if looks > fp_len {
            return Lattice {
                lane: 1,
                step: 1,
                shift: 0,
                repeats: looks.div_ceil(fp_len),
            };
        }
        let mut best = Lattice {
            lane: 1,
            step: 1,
            shift: 0,
            repeats: 1,
        };
        for lane in 1..=max {
            for step in 1..=max {
                for shift in 0..step {
                    let cand = Lattice {
                        lane,
                        step,
                        shift,
                        repeats: 1,
                    };
                    // One period of the pattern is enough; check a generous window.
                    let span = i64::from(lane * step * max);
                    let min_looks = (0..span.min(60))
                        .flat_map(|y| (0..span.min(60)).map(move |x| (x, y)))
                        .map(|(x, y)| {
                            let mut n = 0;
                            for dy in -r..=r {
                                let w = r - dy.abs();
                                for dx in -w..=w {
                                    if cand.contains(x + dx, y + dy) {
                                        n += 1;
                                    }
                                }
                            }
                            n
                        })
                        .min()
                        .unwrap_or(0);
                    let area = lane * step;
                    let better = area > best.lane * best.step
                        || (area == best.lane * best.step && lane > best.lane);
                    if min_looks >= looks && better {
                        best = cand;
                    }
                }
            }
        }
        best
    }
}

/// Splits free cells into `n` vertical strips of equal free-cell counts: `(x0, x1)` inclusive.
fn strips(map: &Map, n: usize) -> Vec<(u16, u16)> {
    let dims = map.dims;
    let per_column: Vec<usize> = (0..dims.width)
        .map(|x| {
            (0..dims.height)
                .filter(|&y| map.is_free(Cell::new(x, y)))
                .count()
        })
        .collect();
    let total: usize = per_column.iter().sum();
    let mut out = Vec::with_capacity(n);
    let mut x0 = 0u16;
    let mut acc = 0usize;
    for (x, &c) in per_column.iter().enumerate() {
        acc += c;
        let k = out.len() + 1;
        let remaining_columns = dims.width as usize - x - 1;
        let remaining_strips = n - k;
        if k < n && (acc * n >= total * k || remaining_columns == remaining_strips) {
            out.push((x0, x as u16));
            x0 = x as u16 + 1;
        }
    }
    out.push((x0.min(dims.width - 1), dims.width - 1));
    while out.len() < n {
        let last = *out.last().unwrap_or(&(0, dims.width - 1));
        out.push(last);
    }
    out
}

impl Policy for Sweep {
    fn name(&self) -> String {
        "sweep".into()
    }

    fn start(&mut self, m: &MissionStart<'_>) {
        let map = m.map;
        let dims = map.dims;
        let n = m.scenario.agents.len();
        let footprint = Footprint::new(m.scenario.scan_range);
        let pd = m.scenario.detection_prob.max(1e-6);
        let looks = (f64::from(m.scenario.scan_requirement) / pd).ceil() as u32;
        let lattice = Lattice::choose(&footprint, looks);
        // Lanes start half a spacing in so that edge rows get looks from both sides.
        let y_off = i64::from(lattice.lane / 2);
        self.routes = strips(map, n)
            .into_iter()
            .enumerate()
            .map(|(agent, (x0, x1))| {
                let flying = m.scenario.kind_params(m.scenario.agents[agent]).flying;
                let mut route = Vec::new();
                // Lattice lanes and points just outside the grid or strip are clamped onto its
                // edge, so edge cells get their looks too.
                let (h, l) = (i64::from(dims.height), i64::from(lattice.lane));
                let mut lanes: Vec<i64> = (-l..h + l)
                    .filter(|&y| (y - y_off).rem_euclid(l) == 0)
                    .collect();
                let raw_lanes = lanes.clone();
                for y in &mut lanes {
                    *y = (*y).clamp(0, h - 1);
                }
                lanes.dedup();
                for (lane_no, &y) in lanes.iter().enumerate() {
                    let raw_y = raw_lanes
                        .iter()
                        .copied()
                        .find(|&r| r.clamp(0, h - 1) == y)
                        .unwrap_or(y);
                    let s = i64::from(lattice.step);
                    let mut xs: Vec<u16> = (i64::from(x0) - s..=i64::from(x1) + s)
                        .filter(|&x| lattice.contains(x, raw_y - y_off))
                        .map(|x| x.clamp(i64::from(x0), i64::from(x1)) as u16)
                        .collect();
                    xs.dedup();
                    if lane_no % 2 == 1 {
                        xs.reverse();
                    }
                    for x in xs {
                        let c = Cell::new(x, y as u16);
                        let c = if flying { c } else { nearest_free(map, c) };
                        for _ in 0..lattice.repeats {
                            route.push(c);
                        }
                    }
                }
                if route.is_empty() {
                    route.push(map.base);
                }
                route
            })
            .collect();
        self.next = vec![0; n];
        self.paths = vec![Vec::new(); n];
        self.heading = vec![None; n];
    }

    fn decide(&mut self, obs: &Observation<'_>, actions: &mut [Action]) {
        for (i, agent) in obs.agents.iter().enumerate() {
            if !agent.needs_action() {
                continue;
            }
            let route = &self.routes[i];
            let target = route[self.next[i] % route.len()];
            if agent.pos == target {
                self.next[i] = (self.next[i] + 1) % route.len();
                self.heading[i] = None;
                actions[i] = Action::Scan;
                continue;
            }
            if self.heading[i] != Some(target) || self.paths[i].is_empty() {
                self.finder.search(obs.map, agent.pos, agent.flying());
                self.finder.path_to(obs.map, target, &mut self.paths[i]);
                self.heading[i] = Some(target);
                if self.paths[i].is_empty() {
                    // Unreachable point (should not happen on a generated map): skip it.
                    self.next[i] = (self.next[i] + 1) % route.len();
                    actions[i] = Action::Scan;
                    continue;
                }
            }
            actions[i] = self.paths[i].pop().map_or(Action::Scan, Action::Move);
        }
    }
}

/// The free cell nearest to `c` (by Manhattan distance, ties by index).
fn nearest_free(map: &Map, c: Cell) -> Cell {
    if map.is_free(c) {
        return c;
    }
    map.free_cells()
        .min_by_key(|f| f.manhattan(c))
        .unwrap_or(map.base)
}

#[cfg(test)]
mod tests {
    use super::*;
    use xface_protocol::picture::grid::Dims;

    #[test]
    fn lattice_gives_the_required_looks() {
        for r in 1..4 {
            let fp = Footprint::new(r);
            for looks in 1..8 {
                let l = Lattice::choose(&fp, looks);
                // Check an interior window by brute force.
                for y in 10..30i64 {
                    for x in 10..30i64 {
                        let mut n = 0;
                        for dy in -(r as i64)..=(r as i64) {
                            let w = r as i64 - dy.abs();
                            for dx in -w..=w {
                                n += u32::from(l.contains(x + dx, y + dy));
                            }
                        }
                        assert!(n * l.repeats >= looks, "r={r} looks={looks} {l:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn strips_cover_every_column_once() {
        let map = Map::open(Dims::new(10, 4), Cell::new(0, 0));
        let s = strips(&map, 3);
        assert_eq!(s.len(), 3);
        assert_eq!(s[0].0, 0);
        assert_eq!(s[2].1, 9);
        for w in s.windows(2) {
            assert_eq!(w[0].1 + 1, w[1].0);
        }
    }
}
