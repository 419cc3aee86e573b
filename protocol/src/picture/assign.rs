//! Search assignment: sectors for the team and the next cell to scan for each agent.
//!
//! Pure and shared: the core answers every report with it, and offline training and
//! evaluation compute exactly the same assignment in-process, so a model trained on
//! simulated assignments sees the same inputs in the field.
//!
//! # Sectors: mass-balanced k-means regions matched to agents
//!
//! The *open* cells (free, not confirmed, P(survivor) at least `exhausted_ratio * prior`) are
//! split into one region per agent: centres start spread out (farthest-point sampling), move
//! by a few rounds of mass-weighted k-means (Manhattan), then each agent takes the region
//! whose anchor cell it reaches first on foot (pairs matched greedily by walking distance),
//! and additive offsets on the centres move cells between regions until each region's
//! probability mass is within 5 % of its agent's share (proportional to its performance:
//! battery times communication success, floored at 0.05), damped, keeping the best split.
//! Regions come from the cells, not from where agents stand, so a team that enters together
//! at the base still fans out.
//! Cost: `O(k N)` per k-means or balancing pass (6 + at most 30 passes) plus one BFS per
//! agent, for `k` agents and `N` cells: a few hundred thousand cell visits for 40x40 with 8
//! agents, about a millisecond.
//!
//! # Next target: expected detections per tick, de-conflicted
//!
//! The value of scanning from `c` is `sum over free, unconfirmed f in footprint(c) of
//! P(f) * pd`, counting only cells no other agent's current target claims. The next target
//! is the cell with the most value per tick of travel plus scan, cells of the agent's own
//! sector counted `sector_preference` times (1.5 by default: a hard "sector first" rule lost
//! 8 % of `audc_2h` on scenario D against no sectors at all). Cost: `O(N)` per choice (one
//! pass to find changed weights) plus a footprint sum for each cell near a change, plus a BFS
//! that stops as soon as no farther cell can beat the best found. On scenario D (35x35) that is
//! about 16 µs per choice against 59 µs for a full BFS and `N` footprint sums
//! (`cargo bench -p xface-protocol --bench assign`, run on both versions).

use std::collections::VecDeque;

use crate::picture::grid::{Cell, Footprint};
use crate::picture::map::Map;
use crate::picture::shared::Picture;

/// The default [`AssignConfig::sector_preference`]. Measured against 1.0, 1.25 and 2.0 in
/// RESULTS.md ("After the weighing"): below it the nominal files gain up to 0.25 pt of
/// `audc_2h`, inside the intervals; 2.0 costs 0.7-0.8 pt.
pub const SECTOR_PREFERENCE: f64 = 1.5;

/// Balancing iterations of the sector allocation (times three).
pub const ITERATIONS: usize = 10;

/// What the assigner needs to know of one active agent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Seat {
    pub id: u32,
    pub position: Cell,
    pub flying: bool,
    /// Relative capacity in (0, 1]: battery times communication success rate.
    pub perf: f64,
    /// Detection probability of this agent's scans.
    pub pd: f64,
}

/// Tunables.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AssignConfig {
    /// Cells whose P fell below this share of the prior count as searched out.
    pub exhausted_ratio: f64,
    /// Whether targets favour the agent's sector.
    pub use_sectors: bool,
    /// How much a cell in the agent's own sector is favoured: its rate is multiplied by this
    /// before comparing with cells elsewhere (`f64::INFINITY`: the sector strictly first).
    pub sector_preference: f64,
}

impl Default for AssignConfig {
    fn default() -> Self {
        Self {
            exhausted_ratio: 0.05,
            use_sectors: true,
            sector_preference: SECTOR_PREFERENCE,
        }
    }
}

/// Sector and target state of one mission, with reusable buffers.
#[derive(Clone, Debug)]
pub struct Assigner {
    config: AssignConfig,
    prior: f64,
    scan_ticks: u32,
    footprint: Footprint,
    /// Owner id per cell (row-major), `-1` for none.
    owner: Vec<i64>,
    /// Claimed target per agent id.
    targets: Vec<(u32, Cell)>,
    claims: Vec<u16>,
    caches: Vec<ValueCache>,
    /// Scratch of [`Assigner::refresh_values`]: cells to recompute, deduplicated by epoch.
    mark: Vec<u32>,
    epoch: u32,
    dirty: Vec<usize>,
    dist: Vec<u32>,
    queue: VecDeque<Cell>,
    /// [`Assigner::next_target`]'s BFS queue, by cell index.
    frontier: VecDeque<u32>,
    /// Cells nobody can be sent to (a responder could not reach them): never a target, in no
    /// sector. Empty until the first. Their heat still counts in the footprints of targets
    /// around them: a drone or a scan from the edge may still see in.
    blocked: Vec<bool>,
}

impl Assigner {
    pub fn new(
        map: &Map,
        prior: f64,
        scan_range: u32,
        scan_ticks: u32,
        config: AssignConfig,
    ) -> Self {
        let n = map.dims.cells();
        Self {
            config,
            prior,
            scan_ticks,
            footprint: Footprint::new(scan_range),
            owner: vec![-1; n],
            targets: Vec::new(),
            claims: vec![0; n],
            caches: Vec::new(),
            mark: vec![0; n],
            epoch: 0,
            dirty: Vec::new(),
            dist: Vec::new(),
            queue: VecDeque::new(),
            frontier: VecDeque::new(),
            blocked: Vec::new(),
        }
    }

    /// Takes `cell` out of planning: no agent is sent to it, no sector holds it. Returns
    /// whether it was new; off-grid cells are ignored.
    pub fn block(&mut self, map: &Map, cell: Cell) -> bool {
        if !map.dims.contains(cell) {
            return false;
        }
        let i = map.dims.index(cell);
        if self.blocked.is_empty() {
            self.blocked = vec![false; map.dims.cells()];
        }
        !std::mem::replace(&mut self.blocked[i], true)
    }

    fn is_blocked(&self, i: usize) -> bool {
        self.blocked.get(i).copied().unwrap_or(false)
    }

    /// Owner id per cell, `-1` for none.
    pub fn owner(&self) -> &[i64] {
        &self.owner
    }

    /// The current target of agent `id`, if it holds one.
    pub fn target_of(&self, id: u32) -> Option<Cell> {
        self.targets.iter().find(|(a, _)| *a == id).map(|&(_, c)| c)
    }

    fn open(&self, picture: &Picture, i: usize) -> bool {
        !picture.obstacles[i]
            && !self.is_blocked(i)
            && !picture.confirmed[i]
            && picture.heat[i] >= self.config.exhausted_ratio * self.prior
    }

    fn distances(&mut self, map: &Map, from: Cell, flying: bool) {
        if flying {
            let dims = map.dims;
            self.dist.clear();
            self.dist
                .extend((0..dims.cells()).map(|i| dims.cell(i).manhattan(from)));
        } else {
            map.distances_from(from, &mut self.dist, &mut self.queue);
        }
    }

    /// Recomputes the sectors for `seats` (on join, on loss, and periodically).
    pub fn allocate(&mut self, map: &Map, picture: &Picture, seats: &[Seat]) {
        let n = map.dims.cells();
        self.owner.clear();
        self.owner.resize(n, -1);
        let seated: Vec<u32> = seats.iter().map(|s| s.id).collect();
        let gone: Vec<u32> = self
            .targets
            .iter()
            .map(|&(a, _)| a)
            .filter(|a| !seated.contains(a))
            .collect();
        for a in gone {
            self.release(map, a);
        }
        let open: Vec<usize> = (0..n).filter(|&i| self.open(picture, i)).collect();
        if seats.is_empty() || open.is_empty() {
            return;
        }
        let dims = map.dims;
        let xy = |i: usize| {
            let c = dims.cell(i);
            (f64::from(c.x), f64::from(c.y))
        };
        let mass = |i: usize| picture.heat[i];
        let k = seats.len().min(open.len());
        let centres = farthest_points(&open, k, xy);
        let mut regions = Regions::new(centres);
        for _ in 0..LLOYD_ROUNDS {
            regions.assign(&open, xy);
            regions.recentre(&open, xy, mass);
        }
        // Match agents to regions: shortest walking distance to a region's anchor first.
        let anchors: Vec<usize> = regions.anchors(&open, xy);
        let mut pairs = Vec::with_capacity(seats.len() * k);
        for (a, s) in seats.iter().enumerate() {
            self.distances(map, s.position, s.flying);
            for (r, &anchor) in anchors.iter().enumerate() {
                pairs.push((self.dist[anchor], a, r));
            }
        }
        pairs.sort_unstable();
        let mut agent_of = vec![usize::MAX; k];
        let mut matched = vec![false; seats.len()];
        for (_, a, r) in pairs {
            if agent_of[r] == usize::MAX && !matched[a] {
                agent_of[r] = a;
                matched[a] = true;
            }
        }
        // Balance each region's mass against its agent's share (performance-weighted).
        let perf: Vec<f64> = agent_of
            .iter()
            .map(|&a| seats.get(a).map_or(0.05, |s| s.perf.max(0.05)))
            .collect();
        regions.balance(&open, xy, mass, &perf, f64::from(dims.width + dims.height));
        for (&i, &r) in open.iter().zip(&regions.best_assignment) {
            if let Some(s) = agent_of.get(r).and_then(|&a| seats.get(a)) {
                self.owner[i] = i64::from(s.id);
            }
        }
    }

    /// Sets agent `id`'s claimed target without choosing it (another team's agent, whose
    /// core chose it): its footprint counts as claimed in every target choice here, as a
    /// teammate's does. `None` drops the claim.
    pub fn claim(&mut self, map: &Map, id: u32, target: Option<Cell>) {
        self.release(map, id);
        let dims = map.dims;
        if let Some(t) = target.filter(|&t| dims.contains(t)) {
            for f in self.footprint.cells(dims, t) {
                self.claims[dims.index(f)] += 1;
            }
            self.targets.push((id, t));
        }
    }

    /// Drops agent `id`'s target and its claim.
    pub fn release(&mut self, map: &Map, id: u32) {
        if let Some(k) = self.targets.iter().position(|&(a, _)| a == id) {
            let (_, c) = self.targets.swap_remove(k);
            let dims = map.dims;
            for f in self.footprint.cells(dims, c) {
                let i = dims.index(f);
                self.claims[i] = self.claims[i].saturating_sub(1);
            }
        }
    }

    /// Chooses, claims and returns agent `seat.id`'s next target (releasing its previous
    /// one). `None` when nothing on the map is worth a scan.
    ///
    /// Exactly the cell with the highest rate (lowest index among equals), found without a
    /// full pass: footprint values are cached and patched where weights changed, and a
    /// walking agent's BFS stops once no farther cell can beat the best rate found.
    pub fn next_target(&mut self, map: &Map, picture: &Picture, seat: &Seat) -> Option<Cell> {
        self.release(map, seat.id);
        let dims = map.dims;
        let k = self.refresh_values(picture, seat.pd, dims);
        let values = &self.caches[k].value;
        let me = i64::from(seat.id);
        let scan = f64::from(self.scan_ticks);
        let pref = self.config.sector_preference;
        let rate_of = |i: usize, d: u32| -> Option<f64> {
            let value = values[i];
            if value <= 0.0 {
                return None;
            }
            let rate = value / (f64::from(d) + scan);
            Some(if self.config.use_sectors && self.owner[i] == me {
                if pref.is_finite() {
                    rate * pref
                } else {
                    // Strictly first: any in-sector rate beats any outside one.
                    rate + 1e12
                }
            } else {
                rate
            })
        };
        let mut best: Option<(f64, usize)> = None;
        let blocked = &self.blocked;
        let consider = |best: &mut Option<(f64, usize)>, i: usize, d: u32| {
            if blocked.get(i).copied().unwrap_or(false) {
                return;
            }
            if let Some(rate) = rate_of(i, d) {
                if best.is_none_or(|(r, j)| rate > r || (rate == r && i < j)) {
                    *best = Some((rate, i));
                }
            }
        };
        if seat.flying {
            for i in 0..dims.cells() {
                consider(&mut best, i, dims.cell(i).manhattan(seat.position));
            }
        } else if dims.contains(seat.position) {
            // Every unvisited cell is at least `d` steps away, so its rate is at most
            // `vmax / (d + scan)` times the largest preference factor: once that falls below
            // the best rate, stop. Rounding is monotone, so the bound computed the same way
            // as a rate is a true bound. No bound for the strict sector rule.
            let factor = if !self.config.use_sectors {
                Some(1.0)
            } else if pref.is_finite() {
                Some(pref.max(1.0))
            } else {
                None
            };
            let vmax = values.iter().copied().fold(0.0f64, f64::max);
            self.dist.clear();
            self.dist.resize(dims.cells(), u32::MAX);
            self.frontier.clear();
            let start = dims.index(seat.position);
            self.dist[start] = 0;
            self.frontier.push_back(start as u32);
            let (w, h) = (dims.width as usize, dims.height as usize);
            // The bound changes with the BFS level only: one division per level.
            let mut level = u32::MAX;
            let mut bound = f64::INFINITY;
            while let Some(i) = self.frontier.pop_front() {
                let i = i as usize;
                let d = self.dist[i];
                if let Some(f) = factor {
                    if d != level {
                        level = d;
                        bound = vmax / (f64::from(d) + scan) * f;
                    }
                    if best.is_some_and(|(r, _)| bound < r) {
                        break;
                    }
                }
                if !picture.obstacles[i] {
                    consider(&mut best, i, d);
                }
                // The four neighbours in `Direction::ALL`'s order (N, E, S, W), by index.
                let (x, y) = (i % w, i / w);
                let neighbours = [
                    (y > 0).then(|| i - w),
                    (x + 1 < w).then_some(i + 1),
                    (y + 1 < h).then_some(i + w),
                    (x > 0).then(|| i - 1),
                ];
                for ni in neighbours.into_iter().flatten() {
                    if !map.obstacles[ni] && self.dist[ni] == u32::MAX {
                        self.dist[ni] = d + 1;
                        self.frontier.push_back(ni as u32);
                    }
                }
            }
        }
        let (_, i) = best?;
        let target = dims.cell(i);
        for f in self.footprint.cells(dims, target) {
            self.claims[dims.index(f)] += 1;
        }
        self.targets.push((seat.id, target));
        Some(target)
    }

    /// Brings the cached footprint values for detection probability `pd` up to date with
    /// `picture` and the claims, recomputing only around cells whose weight changed; returns
    /// the cache's index.
    fn refresh_values(
        &mut self,
        picture: &Picture,
        pd: f64,
        dims: crate::picture::grid::Dims,
    ) -> usize {
        let n = dims.cells();
        let k = match self
            .caches
            .iter()
            .position(|c| c.pd.to_bits() == pd.to_bits())
        {
            Some(k) => k,
            None => {
                if self.caches.len() >= MAX_VALUE_CACHES {
                    self.caches.remove(0);
                }
                self.caches.push(ValueCache {
                    pd,
                    // NaN differs from every weight: the first refresh computes everything.
                    weight: vec![f64::NAN; n],
                    value: vec![0.0; n],
                });
                self.caches.len() - 1
            }
        };
        self.epoch = self.epoch.wrapping_add(1);
        if self.epoch == 0 {
            self.mark.fill(0);
            self.epoch = 1;
        }
        self.mark.resize(n, 0);
        self.dirty.clear();
        let cache = &mut self.caches[k];
        for i in 0..n {
            // Every unconfirmed cell counts here, searched-out ones too (their small P keeps
            // them last): a survivor missed by a few looks must stay findable.
            let w = if self.claims[i] == 0 && !picture.obstacles[i] && !picture.confirmed[i] {
                picture.heat[i] * pd
            } else {
                0.0
            };
            if w.to_bits() != cache.weight[i].to_bits() {
                cache.weight[i] = w;
                // The footprint is symmetric: the cells whose footprint holds `i`.
                for f in self.footprint.cells(dims, dims.cell(i)) {
                    let j = dims.index(f);
                    if self.mark[j] != self.epoch {
                        self.mark[j] = self.epoch;
                        self.dirty.push(j);
                    }
                }
            }
        }
        for &j in &self.dirty {
            cache.value[j] = self
                .footprint
                .cells(dims, dims.cell(j))
                .map(|f| cache.weight[dims.index(f)])
                .sum();
        }
        k
    }
}

/// Detection probabilities with cached footprint values (one per agent kind in practice).
const MAX_VALUE_CACHES: usize = 4;

/// Footprint values for one detection probability: `weight[i]` is cell `i`'s expected
/// detections if scanned (0 when claimed, an obstacle or confirmed), `value[i]` the sum of
/// the weights in the footprint around `i`.
#[derive(Clone, Debug)]
struct ValueCache {
    pd: f64,
    weight: Vec<f64>,
    value: Vec<f64>,
}

/// Lloyd rounds of the sector k-means.
const LLOYD_ROUNDS: usize = 6;

/// `k` spread-out cells of `open`: the first nearest the centre of the cells, each next one
/// the farthest (Manhattan) from those chosen; ties go to the lower index.
fn farthest_points(open: &[usize], k: usize, xy: impl Fn(usize) -> (f64, f64)) -> Vec<(f64, f64)> {
    let (sx, sy) = open
        .iter()
        .map(|&i| xy(i))
        .fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y));
    let m = open.len() as f64;
    let centre = (sx / m, sy / m);
    let l1 = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).abs() + (a.1 - b.1).abs();
    let first = open
        .iter()
        .map(|&i| xy(i))
        .min_by(|a, b| l1(*a, centre).total_cmp(&l1(*b, centre)))
        .unwrap_or(centre);
    let mut chosen = vec![first];
    let mut nearest: Vec<f64> = open.iter().map(|&i| l1(xy(i), first)).collect();
    while chosen.len() < k {
        let (j, _) = nearest
            .iter()
            .enumerate()
            .fold((0, f64::NEG_INFINITY), |best, (j, &d)| {
                if d > best.1 { (j, d) } else { best }
            });
        let p = xy(open[j]);
        chosen.push(p);
        for (d, &i) in nearest.iter_mut().zip(open) {
            *d = d.min(l1(xy(i), p));
        }
    }
    chosen
}

/// Region centres with additive offsets (a power diagram in the Manhattan metric).
struct Regions {
    centres: Vec<(f64, f64)>,
    offsets: Vec<f64>,
    assignment: Vec<usize>,
    best_assignment: Vec<usize>,
}

impl Regions {
    fn new(centres: Vec<(f64, f64)>) -> Self {
        let k = centres.len();
        Self {
            centres,
            offsets: vec![0.0; k],
            assignment: Vec::new(),
            best_assignment: Vec::new(),
        }
    }

    fn assign(&mut self, open: &[usize], xy: impl Fn(usize) -> (f64, f64)) {
        self.assignment.clear();
        for &i in open {
            let (x, y) = xy(i);
            let mut best = (f64::INFINITY, 0);
            for (r, &(cx, cy)) in self.centres.iter().enumerate() {
                let cost = (x - cx).abs() + (y - cy).abs() + self.offsets[r];
                if cost < best.0 {
                    best = (cost, r);
                }
            }
            self.assignment.push(best.1);
        }
    }

    fn recentre(
        &mut self,
        open: &[usize],
        xy: impl Fn(usize) -> (f64, f64),
        mass: impl Fn(usize) -> f64,
    ) {
        let k = self.centres.len();
        let mut acc = vec![(0.0, 0.0, 0.0); k];
        for (&i, &r) in open.iter().zip(&self.assignment) {
            let (x, y) = xy(i);
            let m = mass(i).max(1e-12);
            acc[r].0 += m * x;
            acc[r].1 += m * y;
            acc[r].2 += m;
        }
        for (c, (sx, sy, m)) in self.centres.iter_mut().zip(acc) {
            if m > 0.0 {
                *c = (sx / m, sy / m);
            }
        }
    }

    /// The open cell nearest each centre.
    fn anchors(&self, open: &[usize], xy: impl Fn(usize) -> (f64, f64)) -> Vec<usize> {
        self.centres
            .iter()
            .map(|&(cx, cy)| {
                open.iter()
                    .copied()
                    .min_by(|&a, &b| {
                        let da = (xy(a).0 - cx).abs() + (xy(a).1 - cy).abs();
                        let db = (xy(b).0 - cx).abs() + (xy(b).1 - cy).abs();
                        da.total_cmp(&db)
                    })
                    .unwrap_or(0)
            })
            .collect()
    }

    /// Moves the offsets so each region's mass approaches `share_r = total * perf_r / sum`,
    /// keeping the most balanced assignment seen (damped steps never oscillate into a worse
    /// answer than the start).
    fn balance(
        &mut self,
        open: &[usize],
        xy: impl Fn(usize) -> (f64, f64) + Copy,
        mass: impl Fn(usize) -> f64 + Copy,
        perf: &[f64],
        scale: f64,
    ) {
        let k = self.centres.len();
        let total: f64 = open.iter().map(|&i| mass(i)).sum();
        let perf_sum: f64 = perf.iter().sum();
        let mut best = f64::INFINITY;
        let mut step = 0.1 * scale / k as f64;
        for _ in 0..ITERATIONS * 3 {
            self.assign(open, xy);
            let mut m = vec![0.0; k];
            for (&i, &r) in open.iter().zip(&self.assignment) {
                m[r] += mass(i);
            }
            let shares: Vec<f64> = perf.iter().map(|p| total * p / perf_sum).collect();
            let imbalance = m
                .iter()
                .zip(&shares)
                .map(|(a, b)| (a / b.max(1e-12) - 1.0).abs())
                .fold(0.0, f64::max);
            if imbalance < best {
                best = imbalance;
                self.best_assignment.clone_from(&self.assignment);
            }
            if imbalance < 0.05 {
                break;
            }
            for r in 0..k {
                self.offsets[r] += step * (m[r] / shares[r].max(1e-12) - 1.0).clamp(-1.0, 1.0);
            }
            step *= 0.85;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::picture::confirm::ConfirmRule;
    use crate::picture::grid::Dims;

    fn seat(id: u32, x: u16, y: u16) -> Seat {
        Seat {
            id,
            position: Cell::new(x, y),
            flying: false,
            perf: 1.0,
            pd: 0.8,
        }
    }

    #[test]
    fn two_agents_split_an_open_grid_evenly() {
        let map = Map::open(Dims::new(20, 20), Cell::new(0, 0));
        let pic = Picture::new(&map, 0.01, ConfirmRule::new(2, 0.995));
        let strict = AssignConfig {
            sector_preference: f64::INFINITY,
            ..AssignConfig::default()
        };
        let mut a = Assigner::new(&map, 0.01, 2, 6, strict);
        a.allocate(&map, &pic, &[seat(1, 0, 0), seat(2, 1, 0)]);
        let n1 = a.owner().iter().filter(|&&o| o == 1).count();
        let n2 = a.owner().iter().filter(|&&o| o == 2).count();
        assert_eq!(n1 + n2, 400);
        assert!(n1.abs_diff(n2) < 60, "{n1} vs {n2}");
        let t = a.next_target(&map, &pic, &seat(1, 0, 0)).unwrap();
        assert_eq!(a.owner()[map.dims.index(t)], 1);
    }

    #[test]
    fn a_team_entering_together_still_fans_out() {
        let map = Map::open(Dims::new(20, 20), Cell::new(0, 0));
        let pic = Picture::new(&map, 0.05, ConfirmRule::new(2, 0.995));
        let mut a = Assigner::new(&map, 0.05, 2, 6, AssignConfig::default());
        let seats: Vec<Seat> = (1..=4).map(|id| seat(id, 0, 0)).collect();
        a.allocate(&map, &pic, &seats);
        for id in 1..=4 {
            let n = a.owner().iter().filter(|&&o| o == i64::from(id)).count();
            assert!((80..=120).contains(&n), "agent {id} owns {n} of 400");
        }
    }

    #[test]
    fn targets_do_not_overlap_and_pending_detections_attract() {
        let map = Map::open(Dims::new(12, 12), Cell::new(0, 0));
        let mut pic = Picture::new(&map, 0.05, ConfirmRule::new(3, 0.995));
        pic.apply(Cell::new(8, 8), true, 0.8, 0.0);
        let cfg = AssignConfig {
            use_sectors: false,
            ..AssignConfig::default()
        };
        let mut a = Assigner::new(&map, 0.05, 1, 6, cfg);
        let t1 = a.next_target(&map, &pic, &seat(1, 6, 6)).unwrap();
        assert!(t1.manhattan(Cell::new(8, 8)) <= 1, "{t1}");
        let t2 = a.next_target(&map, &pic, &seat(2, 6, 6)).unwrap();
        assert!(
            t1.manhattan(t2) > 2,
            "footprints of radius 1 must not overlap: {t1} {t2}"
        );
        a.release(&map, 1);
        assert_eq!(a.target_of(1), None);
        assert_eq!(a.target_of(2), Some(t2));
    }

    impl Assigner {
        /// The plain definition of [`Assigner::next_target`]: every cell's footprint value
        /// from scratch, a full BFS, the first cell of the highest rate in index order.
        fn next_target_reference(
            &mut self,
            map: &Map,
            picture: &Picture,
            seat: &Seat,
        ) -> Option<Cell> {
            self.release(map, seat.id);
            let dims = map.dims;
            let weight: Vec<f64> = (0..dims.cells())
                .map(|i| {
                    if self.claims[i] == 0 && !picture.obstacles[i] && !picture.confirmed[i] {
                        picture.heat[i] * seat.pd
                    } else {
                        0.0
                    }
                })
                .collect();
            self.distances(map, seat.position, seat.flying);
            let me = i64::from(seat.id);
            let scan = f64::from(self.scan_ticks);
            let mut best: Option<(f64, usize)> = None;
            for i in 0..dims.cells() {
                let d = self.dist[i];
                if d == u32::MAX || (!seat.flying && picture.obstacles[i]) {
                    continue;
                }
                let value: f64 = self
                    .footprint
                    .cells(dims, dims.cell(i))
                    .map(|f| weight[dims.index(f)])
                    .sum();
                if value <= 0.0 {
                    continue;
                }
                let mut rate = value / (f64::from(d) + scan);
                if self.config.use_sectors && self.owner[i] == me {
                    rate = if self.config.sector_preference.is_finite() {
                        rate * self.config.sector_preference
                    } else {
                        rate + 1e12
                    };
                }
                if best.is_none_or(|(r, _)| rate > r) {
                    best = Some((rate, i));
                }
            }
            let (_, i) = best?;
            let target = dims.cell(i);
            for f in self.footprint.cells(dims, target) {
                self.claims[dims.index(f)] += 1;
            }
            self.targets.push((seat.id, target));
            Some(target)
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]

        /// The cached, early-stopping search picks exactly what the plain definition picks,
        /// through a mission's worth of scans, confirmations, claims and reallocations.
        #[test]
        fn next_target_matches_its_plain_definition(
            seed in 0u64..u64::MAX,
            width in 3u16..24,
            height in 3u16..24,
            obstacle_pct in 0u32..35,
            radius in 0u32..4,
            preference in proptest::sample::select(vec![0.5, 1.0, 1.5, 3.0, f64::INFINITY]),
            use_sectors in proptest::bool::ANY,
        ) {
            use rand::{RngExt, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let dims = Dims::new(width, height);
            let mut map = Map::open(dims, Cell::new(0, 0));
            for i in 1..dims.cells() {
                map.obstacles[i] = rng.random_range(0..100) < obstacle_pct;
            }
            let mut pic = Picture::new(&map, 0.02, ConfirmRule::new(2, 0.995));
            let cfg = AssignConfig {
                use_sectors,
                sector_preference: preference,
                ..AssignConfig::default()
            };
            let mut fast = Assigner::new(&map, 0.02, radius, 3, cfg);
            let mut plain = fast.clone();
            let pds = [0.9, 0.6, 0.75];
            let seats: Vec<Seat> = (0..4u32)
                .map(|id| Seat {
                    id: id + 1,
                    position: dims.cell(rng.random_range(0..dims.cells())),
                    flying: id == 3,
                    perf: 1.0,
                    pd: pds[id as usize % 3],
                })
                .collect();
            fast.allocate(&map, &pic, &seats);
            plain.allocate(&map, &pic, &seats);
            for step in 0..60 {
                let mut seat = seats[rng.random_range(0..seats.len())];
                seat.position = dims.cell(rng.random_range(0..dims.cells()));
                let a = fast.next_target(&map, &pic, &seat);
                let b = plain.next_target_reference(&map, &pic, &seat);
                proptest::prop_assert_eq!(a, b, "step {}", step);
                for _ in 0..rng.random_range(0..6) {
                    let c = dims.cell(rng.random_range(0..dims.cells()));
                    pic.apply(c, rng.random_bool(0.3), seat.pd, 0.05);
                }
                if step % 17 == 16 {
                    fast.allocate(&map, &pic, &seats);
                    plain.allocate(&map, &pic, &seats);
                }
                if step % 11 == 10 {
                    fast.release(&map, seat.id);
                    plain.release(&map, seat.id);
                }
            }
        }
    }

    #[test]
    fn nothing_open_means_no_target() {
        let map = Map::open(Dims::new(4, 4), Cell::new(0, 0));
        let pic = Picture::new(&map, 0.0, ConfirmRule::new(2, 0.995));
        let mut a = Assigner::new(&map, 0.0, 1, 6, AssignConfig::default());
        a.allocate(&map, &pic, &[seat(1, 0, 0)]);
        assert_eq!(a.next_target(&map, &pic, &seat(1, 0, 0)), None);
    }
}
