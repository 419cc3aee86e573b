//! The search agent's observation: an egocentric window of the shared picture plus scalars.
//!
//! The same code encodes observations for offline training, evaluation and the live agent,
//! so a model sees identical inputs everywhere. Values are scaled to about [0, 1].
//!
//! Window channels, per cell of a `window x window` square centred on the agent (cells off the
//! grid read as blocked and empty):
//! 0. blocked (obstacle or off the grid)
//! 1. team scans, `min(scans, 4) / 4`
//! 2. heat, `min(P / prior, 4) / 4`: relative to the prior, so it reads the same across
//!    scenarios
//! 3. pending detections, `positives / scan_requirement`
//! 4. a teammate stands here
//! 5. in my sector (as the core assigns it)
//! 6. scan value: expected detections of scanning from here (footprint sum of P), relative to
//!    the best on the map
//!
//! Scalars: battery, mission time left, flying, has target, at target, the first step of the
//! shortest path to the assigned target (one-hot N/E/S/W), distance to it over `width +
//! height`, scan value here relative to the best, coverage.

use xface_protocol::picture::Picture;
use xface_protocol::picture::grid::{Cell, Direction, Footprint};
use xface_protocol::picture::map::Map;
use xface_scenarios::knowledge::Observation;
use xface_scenarios::path::PathFinder;

/// Number of window channels.
pub const CHANNELS: usize = 7;
/// Number of scalar features.
pub const SCALARS: usize = 12;

/// Observation settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ObsConfig {
    /// Side of the egocentric window, odd.
    pub window: u16,
}

impl Default for ObsConfig {
    fn default() -> Self {
        Self { window: 9 }
    }
}

impl ObsConfig {
    /// Length of the encoded vector.
    pub fn input_len(&self) -> usize {
        let w = usize::from(self.window);
        w * w * CHANNELS + SCALARS
    }
}

/// What the core told the agent: its sector and its next target.
#[derive(Clone, Copy, Debug)]
pub struct Assignment<'a> {
    /// Owner id per cell (row-major), `-1` for none; `None` when no sector is known.
    pub owner: Option<&'a [i64]>,
    /// This agent's id in `owner`.
    pub me: i64,
    pub target: Option<Cell>,
}

/// Per-tick derived maps, shared by every agent's encoding in that tick.
#[derive(Clone, Debug, Default)]
pub struct SharedFeatures {
    /// Footprint sum of P over free, unconfirmed cells, per cell.
    pub scan_value: Vec<f32>,
    pub max_value: f32,
    pub occupied: Vec<u8>,
}

impl SharedFeatures {
    /// Recomputes the maps from the picture and the agents' positions.
    pub fn refresh(&mut self, picture: &Picture, footprint: &Footprint, agents: &[Cell]) {
        let dims = picture.dims;
        self.scan_value.clear();
        self.scan_value.resize(dims.cells(), 0.0);
        let mut max = 0.0f32;
        for i in 0..dims.cells() {
            let v: f64 = footprint
                .cells(dims, dims.cell(i))
                .map(|f| {
                    let k = dims.index(f);
                    if picture.obstacles[k] || picture.confirmed[k] {
                        0.0
                    } else {
                        picture.heat[k]
                    }
                })
                .sum();
            let v = v as f32;
            self.scan_value[i] = v;
            max = max.max(v);
        }
        self.max_value = max;
        self.occupied.clear();
        self.occupied.resize(dims.cells(), 0);
        for &a in agents {
            if dims.contains(a) {
                let i = dims.index(a);
                self.occupied[i] = self.occupied[i].saturating_add(1);
            }
        }
    }
}

/// Encodes observations into preallocated vectors.
#[derive(Clone, Debug)]
pub struct Encoder {
    pub config: ObsConfig,
    prior: f64,
    finder: PathFinder,
    path: Vec<Direction>,
}

impl Encoder {
    pub fn new(config: ObsConfig, prior: f64) -> Self {
        Self {
            config,
            prior: prior.max(1e-6),
            finder: PathFinder::default(),
            path: Vec::new(),
        }
    }

    /// The first move of the shortest path from `from` to `target` (`None` when there or
    /// unreachable), and the path length.
    pub fn first_step(
        &mut self,
        map: &Map,
        from: Cell,
        target: Cell,
        flying: bool,
    ) -> (Option<Direction>, u32) {
        self.finder.search(map, from, flying);
        self.finder.path_to(map, target, &mut self.path);
        let d = self.finder.dist(map.dims.index(target));
        (self.path.last().copied(), d)
    }

    /// Writes agent `agent`'s observation into `out` (`config.input_len()` values).
    pub fn encode(
        &mut self,
        obs: &Observation<'_>,
        shared: &SharedFeatures,
        agent: usize,
        assignment: &Assignment<'_>,
        out: &mut [f32],
    ) {
        debug_assert_eq!(out.len(), self.config.input_len());
        out.fill(0.0);
        let pic = &obs.team.picture;
        let dims = pic.dims;
        let me = &obs.agents[agent];
        let w = i32::from(self.config.window);
        let half = w / 2;
        let plane = (w * w) as usize;
        let req = f64::from(pic.scan_requirement.max(1));
        let max_value = shared.max_value.max(1e-9);
        for dy in -half..=half {
            for dx in -half..=half {
                let slot = ((dy + half) * w + (dx + half)) as usize;
                let Some(c) = dims.checked(i32::from(me.pos.x) + dx, i32::from(me.pos.y) + dy)
                else {
                    out[slot] = 1.0;
                    continue;
                };
                let i = dims.index(c);
                if pic.obstacles[i] {
                    out[slot] = 1.0;
                    continue;
                }
                out[plane + slot] = pic.scans[i].min(4) as f32 / 4.0;
                out[2 * plane + slot] = ((pic.heat[i] / self.prior).min(4.0) / 4.0) as f32;
                if !pic.confirmed[i] && pic.positives[i] > 0 {
                    out[3 * plane + slot] = (f64::from(pic.positives[i]) / req).min(1.0) as f32;
                }
                let others = shared.occupied[i].saturating_sub(u8::from(c == me.pos));
                out[4 * plane + slot] = f32::from(others.min(1));
                if let Some(owner) = assignment.owner
                    && owner.get(i) == Some(&assignment.me)
                {
                    out[5 * plane + slot] = 1.0;
                }
                out[6 * plane + slot] = shared.scan_value[i] / max_value;
            }
        }
        let s = &mut out[CHANNELS * plane..];
        s[0] = me.battery as f32;
        s[1] = 1.0 - obs.tick as f32 / obs.mission_ticks.max(1) as f32;
        s[2] = f32::from(u8::from(me.flying()));
        if let Some(target) = assignment.target {
            s[3] = 1.0;
            if target == me.pos {
                s[4] = 1.0;
            } else {
                let (step, d) = self.first_step(obs.map, me.pos, target, me.flying());
                if let Some(dir) = step {
                    s[5 + dir_index(dir)] = 1.0;
                }
                if d != u32::MAX {
                    s[9] = d as f32 / f32::from(dims.width + dims.height);
                }
            }
        }
        s[10] = shared.scan_value[dims.index(me.pos)] / max_value;
        s[11] = pic.coverage() as f32;
    }
}

fn dir_index(d: Direction) -> usize {
    match d {
        Direction::North => 0,
        Direction::East => 1,
        Direction::South => 2,
        Direction::West => 3,
    }
}
