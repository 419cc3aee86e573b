//! The observation's feature planes, kept up to date cell by cell as scans change the picture.
//!
//! An agent's local view is a `window x window` square of a padded plane (`window / 2` cells of
//! blocked border around the map), stored cell-major with [`CHANNELS`] values per cell, so a
//! view row is one contiguous read. The plane holds each value in a byte (`round(255 v)`):
//! a quarter of the memory a batch of missions walks through every step, which is what
//! bounds the batched speed; views are read out as `q / 255`. Only cells a tick touched are rewritten, and the coarse
//! map's block means move by the change of each touched cell: writing an observation costs
//! `window` short copies, whatever the map's size.

use xface_protocol::picture::Picture;
use xface_protocol::picture::grid::{Cell, Dims};

/// Values per cell of the local view: blocked, heat, scans, teammate.
pub const CHANNELS: usize = 4;
/// Scalar features after the views (see [`super`]).
pub const SCALARS: usize = 8;

/// Heat is shown relative to the prior, capped at this many priors, then scaled to [0, 1]:
/// the same reading across scenarios of different survivor density (as the learner's).
const HEAT_CAP: f64 = 4.0;
/// Scans are shown as `min(scans, SCAN_CAP) / SCAN_CAP`.
const SCAN_CAP: u32 = 4;
/// A plane value of 1.
const FULL: u8 = 255;

/// `round(255 v)` for v in [0, 1] (adding one half and truncating: no `round` call).
fn quantize(v: f64) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
}

#[derive(Clone, Debug)]
pub(crate) struct Features {
    window: usize,
    half: usize,
    coarse: usize,
    dims: Dims,
    padded_width: usize,
    padded_height: usize,
    /// `(height + 2 half) x (width + 2 half) x CHANNELS`, border blocked, `round(255 v)`.
    plane: Vec<u8>,
    occupancy: Vec<u8>,
    inv_prior: f64,
    /// Per coarse block: the sum of heat over its free cells, and their count.
    block_heat: Vec<f64>,
    block_free: Vec<u32>,
    /// The block column of each map column, and the block row (times `coarse`) of each map
    /// row: two short tables instead of one entry per cell.
    block_column: Vec<u16>,
    block_row: Vec<u16>,
    coarse_values: Vec<f32>,
    /// Blocks whose heat changed since the last [`Features::refresh_coarse`].
    dirty_blocks: Vec<u32>,
    block_dirty: Vec<bool>,
}

impl Features {
    pub(crate) fn new(window: usize, coarse: usize) -> Self {
        Self {
            window,
            half: window / 2,
            coarse,
            dims: Dims::new(0, 0),
            padded_width: 0,
            padded_height: 0,
            plane: Vec::new(),
            occupancy: Vec::new(),
            inv_prior: 1.0,
            block_heat: Vec::new(),
            block_free: Vec::new(),
            block_column: Vec::new(),
            block_row: Vec::new(),
            coarse_values: vec![0.0; coarse * coarse],
            dirty_blocks: Vec::with_capacity(coarse * coarse),
            block_dirty: vec![false; coarse * coarse],
        }
    }

    /// Length of one agent's observation.
    pub(crate) fn obs_len(window: usize, coarse: usize) -> usize {
        window * window * CHANNELS + coarse * coarse + SCALARS
    }

    /// Rebuilds every plane from a fresh picture and the agents' cells.
    pub(crate) fn rebuild(
        &mut self,
        picture: &Picture,
        prior: f64,
        agents: impl Iterator<Item = Cell>,
    ) {
        let dims = picture.dims;
        self.dims = dims;
        self.inv_prior = 1.0 / prior.max(1e-9);
        let (w, h) = (usize::from(dims.width), usize::from(dims.height));
        self.padded_width = w + 2 * self.half;
        let padded_height = h + 2 * self.half;
        self.padded_height = padded_height;
        self.plane.clear();
        self.plane
            .resize(self.padded_width * padded_height * CHANNELS, 0);
        for cell in self.plane.chunks_exact_mut(CHANNELS) {
            cell[0] = FULL;
        }
        self.occupancy.clear();
        self.occupancy.resize(dims.cells(), 0);
        let g = self.coarse;
        self.block_heat.clear();
        self.block_heat.resize(g * g, 0.0);
        self.block_free.clear();
        self.block_free.resize(g * g, 0);
        self.block_column.clear();
        self.block_column
            .extend((0..w).map(|x| (x * g / w.max(1)) as u16));
        self.block_row.clear();
        self.block_row
            .extend((0..h).map(|y| (y * g / h.max(1) * g) as u16));
        for i in 0..dims.cells() {
            let cell = dims.cell(i);
            let b = self.block_of(cell);
            if !picture.obstacles[i] {
                self.block_free[b] += 1;
                self.block_heat[b] += picture.heat[i];
            }
            self.write_cell(picture, i, cell);
        }
        for a in agents {
            self.enter(a);
        }
        self.dirty_blocks.clear();
        self.dirty_blocks.extend(0..(g * g) as u32);
        self.block_dirty.fill(true);
    }

    fn block_of(&self, cell: Cell) -> usize {
        usize::from(self.block_row[usize::from(cell.y)] + self.block_column[usize::from(cell.x)])
    }

    fn slot(&self, cell: Cell) -> usize {
        ((usize::from(cell.y) + self.half) * self.padded_width + usize::from(cell.x) + self.half)
            * CHANNELS
    }

    /// Writes cell `cell` (index `i`) of the planes from the picture.
    fn write_cell(&mut self, picture: &Picture, i: usize, cell: Cell) {
        let s = self.slot(cell);
        let occupied = self.occupancy[i] > 0;
        let v = &mut self.plane[s..s + CHANNELS];
        if picture.obstacles[i] {
            v[..3].copy_from_slice(&[FULL, 0, 0]);
        } else {
            v[0] = 0;
            v[1] = quantize((picture.heat[i] * self.inv_prior).min(HEAT_CAP) / HEAT_CAP);
            v[2] = quantize(f64::from(picture.scans[i].min(SCAN_CAP)) / f64::from(SCAN_CAP));
        }
        v[3] = if occupied { FULL } else { 0 };
    }

    /// Cell `i`'s heat went from `before` to what the picture holds now (a scan or a
    /// confirmation): its view values and its block's mean follow.
    pub(crate) fn changed(&mut self, picture: &Picture, cell: Cell, before: f64) {
        let i = self.dims.index(cell);
        let b = self.block_of(cell);
        self.block_heat[b] += picture.heat[i] - before;
        if !self.block_dirty[b] {
            self.block_dirty[b] = true;
            self.dirty_blocks.push(b as u32);
        }
        self.write_cell(picture, i, cell);
    }

    fn set_occupancy(&mut self, cell: Cell, count: u8) {
        let i = self.dims.index(cell);
        self.occupancy[i] = count;
        let s = self.slot(cell) + 3;
        self.plane[s] = if count > 0 { FULL } else { 0 };
    }

    pub(crate) fn enter(&mut self, cell: Cell) {
        let n = self.occupancy[self.dims.index(cell)].saturating_add(1);
        self.set_occupancy(cell, n);
    }

    pub(crate) fn leave(&mut self, cell: Cell) {
        let n = self.occupancy[self.dims.index(cell)].saturating_sub(1);
        self.set_occupancy(cell, n);
    }

    /// Whether a walker could step onto `cell` (the map's obstacles; the border is blocked).
    pub(crate) fn blocked_at(&self, x: i32, y: i32) -> bool {
        let h = self.half as i32;
        let (px, py) = (x + h, y + h);
        let (pw, ph) = (self.padded_width as i32, self.padded_height as i32);
        if px < 0 || py < 0 || px >= pw || py >= ph {
            return true;
        }
        self.plane[(py * pw + px) as usize * CHANNELS] > FULL / 2
    }

    /// Recomputes the coarse means of the blocks whose heat changed.
    pub(crate) fn refresh_coarse(&mut self) {
        for &b in &self.dirty_blocks {
            let b = b as usize;
            self.block_dirty[b] = false;
            let free = self.block_free[b];
            self.coarse_values[b] = if free == 0 {
                0.0
            } else {
                ((self.block_heat[b] / f64::from(free) * self.inv_prior).clamp(0.0, HEAT_CAP)
                    / HEAT_CAP) as f32
            };
        }
        self.dirty_blocks.clear();
    }

    /// Writes the local view around `at` and the coarse map into the head of `out`
    /// (`window² · CHANNELS + coarse²` values); the teammate channel does not count the agent
    /// itself.
    pub(crate) fn write_views(&self, at: Cell, out: &mut [f32]) {
        let w = self.window;
        let row = w * CHANNELS;
        // The window's top-left in padded coordinates is the agent's own cell in map ones.
        let mut src = (usize::from(at.y) * self.padded_width + usize::from(at.x)) * CHANNELS;
        let stride = self.padded_width * CHANNELS;
        for dst in out[..w * row].chunks_exact_mut(row) {
            for (o, &q) in dst.iter_mut().zip(&self.plane[src..src + row]) {
                *o = f32::from(q) * (1.0 / 255.0);
            }
            src += stride;
        }
        let centre = (self.half * w + self.half) * CHANNELS + 3;
        let here = self.occupancy[self.dims.index(at)];
        out[centre] = f32::from(u8::from(here > 1));
        let g = self.coarse * self.coarse;
        out[w * row..w * row + g].copy_from_slice(&self.coarse_values);
    }

    pub(crate) fn views_len(&self) -> usize {
        self.window * self.window * CHANNELS + self.coarse * self.coarse
    }
}
