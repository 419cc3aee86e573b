//! Pictures of a mission for `render()`: an RGB image (headless, no window system) and text.

use xface_protocol::picture::grid::Cell;

use super::search::SearchEnv;

/// Pixels per cell side of [`SearchEnv::render_rgb`].
pub const CELL_PX: usize = 8;

const OBSTACLE: [u8; 3] = [60, 60, 60];
const CONFIRMED: [u8; 3] = [30, 170, 60];
const AGENT: [u8; 3] = [30, 90, 220];
const DRONE: [u8; 3] = [140, 60, 200];

impl SearchEnv {
    /// The map as `height · CELL_PX` rows of `width · CELL_PX` RGB pixels: obstacles dark,
    /// free cells from white (no survivor expected) to red (the team's heat relative to the
    /// prior), scanned cells greyed, confirmed finds green, agents as blue (walkers) or purple
    /// (flyers) squares.
    pub fn render_rgb(&self) -> (usize, usize, Vec<u8>) {
        let pic = &self.team().picture;
        let dims = pic.dims;
        let (w, h) = (usize::from(dims.width), usize::from(dims.height));
        let (pw, ph) = (w * CELL_PX, h * CELL_PX);
        let mut img = vec![0u8; pw * ph * 3];
        let prior = self.scenario().prior().max(1e-9);
        let paint = |img: &mut [u8], cell: Cell, inset: usize, rgb: [u8; 3]| {
            let (x0, y0) = (usize::from(cell.x) * CELL_PX, usize::from(cell.y) * CELL_PX);
            for y in y0 + inset..y0 + CELL_PX - inset {
                for x in x0 + inset..x0 + CELL_PX - inset {
                    let p = (y * pw + x) * 3;
                    img[p..p + 3].copy_from_slice(&rgb);
                }
            }
        };
        for i in 0..dims.cells() {
            let cell = dims.cell(i);
            let rgb = if pic.obstacles[i] {
                OBSTACLE
            } else if pic.confirmed[i] {
                CONFIRMED
            } else {
                let heat = (pic.heat[i] / prior / 4.0).clamp(0.0, 1.0);
                let fade = if pic.scans[i] > 0 { 0.85 } else { 1.0 };
                let g = ((1.0 - heat) * 255.0 * fade) as u8;
                [(255.0 * fade) as u8, g, g]
            };
            paint(&mut img, cell, 0, rgb);
        }
        for a in self.agents() {
            let rgb = if a.flying() { DRONE } else { AGENT };
            paint(&mut img, a.pos, CELL_PX / 4, rgb);
        }
        (ph, pw, img)
    }

    /// The map as text, one line per row: `#` obstacle, `.` unscanned, `:` scanned, `?` a
    /// pending detection, `+` a confirmed find, agents by their index (0-9, then `@`); then a
    /// line with the tick and the team's counts.
    pub fn render_ansi(&self) -> String {
        let pic = &self.team().picture;
        let dims = pic.dims;
        let mut rows: Vec<Vec<u8>> = (0..dims.height)
            .map(|y| {
                (0..dims.width)
                    .map(|x| {
                        let i = dims.index(Cell::new(x, y));
                        if pic.obstacles[i] {
                            b'#'
                        } else if pic.confirmed[i] {
                            b'+'
                        } else if pic.positives[i] > 0 {
                            b'?'
                        } else if pic.scans[i] > 0 {
                            b':'
                        } else {
                            b'.'
                        }
                    })
                    .collect()
            })
            .collect();
        for (k, a) in self.agents().iter().enumerate() {
            let mark = if k < 10 { b'0' + k as u8 } else { b'@' };
            rows[usize::from(a.pos.y)][usize::from(a.pos.x)] = mark;
        }
        let mut out = String::with_capacity(rows.len() * (usize::from(dims.width) + 1) + 80);
        for r in rows {
            out.push_str(&String::from_utf8_lossy(&r));
            out.push('\n');
        }
        out.push_str(&format!(
            "tick {}/{}  confirmed {}  coverage {:.1}%\n",
            self.world.tick(),
            self.world.mission_ticks(),
            pic.confirmed_count(),
            pic.coverage() * 100.0
        ));
        out
    }
}
