//! [`heatmap_panels`]: grids of values side by side, each on its own colour scale, with
//! blocked, no-data and marked cells.

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::{Path, PathBuf};

use super::canvas::{
    LABEL_SIZE, LEGEND_SIZE, PANEL_TITLE_SIZE, PlotError, TITLE_SIZE, centered, draw_message,
    format_value, prepare_dir, render, text, valid_stem,
};

/// One panel of a heatmap figure: a row-major grid of values.
///
/// Cells follow the protocol's convention: `(x, y)` with x the column and y the row, `(0, 0)`
/// the north-west corner, and row-major slices indexed `y * width + x`.
pub struct HeatPanel<'a> {
    pub title: String,
    pub width: usize,
    pub height: usize,
    /// Row-major values, `width * height`; NaN = no data (drawn grey).
    pub values: &'a [f64],
    /// Row-major; blocked cells drawn dark grey/black regardless of value.
    pub blocked: &'a [bool],
    /// Cells to mark with a small ring/cross (e.g. true survivors or confirmed cells); may be empty.
    pub marks: &'a [(usize, usize)],
}

/// The width of one heatmap panel's column.
pub(super) const HEAT_PANEL_W: u32 = 400;
/// The longest side of a panel's grid, in pixels (cells are square, so the other side is
/// shorter when the grid is not square).
pub(super) const HEAT_GRID_MAX: u32 = 360;
/// The figure title band.
pub(super) const HEAT_TITLE_H: u32 = 56;
/// A panel's title and "max" line, above its grid.
pub(super) const HEAT_HEADER_H: u32 = 60;
/// Below the grids: a gap, the colour bars and their end labels.
pub(super) const HEAT_BAR_BAND_H: u32 = 62;
pub(super) const HEAT_BAR_W: u32 = 240;
pub(super) const HEAT_BAR_H: u32 = 14;
/// The legend row (blocked, no data, marked), drawn when any panel has such cells.
pub(super) const HEAT_LEGEND_H: u32 = 40;
pub(super) const HEAT_BOTTOM_MARGIN: u32 = 8;
/// The figure written for an empty `panels` slice.
pub(super) const HEAT_EMPTY_SIZE: (u32, u32) = (800, 500);

pub(super) const NO_DATA_COLOR: RGBColor = RGBColor(0xBE, 0xBE, 0xBE);
pub(super) const BLOCKED_COLOR: RGBColor = RGBColor(0x22, 0x22, 0x22);
pub(super) const GRID_BORDER_COLOR: RGBColor = RGBColor(0x88, 0x88, 0x88);
pub(super) const SUBTITLE_COLOR: RGBColor = RGBColor(0x44, 0x44, 0x44);

/// Viridis (matplotlib's perceptual sequential map) at nine evenly spaced stops; colours in
/// between are interpolated linearly.
pub(super) const VIRIDIS: [RGBColor; 9] = [
    RGBColor(0x44, 0x01, 0x54),
    RGBColor(0x47, 0x2D, 0x7B),
    RGBColor(0x3B, 0x52, 0x8B),
    RGBColor(0x2C, 0x72, 0x8E),
    RGBColor(0x21, 0x90, 0x8C),
    RGBColor(0x27, 0xAD, 0x81),
    RGBColor(0x5D, 0xC8, 0x63),
    RGBColor(0xAA, 0xDC, 0x32),
    RGBColor(0xFD, 0xE7, 0x25),
];

/// The viridis colour of `t` in `0..=1` (clamped; a non-finite `t` reads as 0).
pub(super) fn viridis(t: f64) -> RGBColor {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let s = t * (VIRIDIS.len() - 1) as f64;
    let i = (s.floor() as usize).min(VIRIDIS.len() - 2);
    let f = s - i as f64;
    let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
    let lerp = |a: u8, b: u8| (f64::from(a) + (f64::from(b) - f64::from(a)) * f).round() as u8;
    RGBColor(lerp(a.0, b.0), lerp(a.1, b.1), lerp(a.2, b.2))
}

/// Checks that a panel's slices match its grid and its marks lie inside it.
pub(super) fn check_panel(index: usize, panel: &HeatPanel<'_>) -> Result<(), PlotError> {
    let malformed = |reason: String| PlotError::MalformedPanel {
        index,
        title: panel.title.clone(),
        reason,
    };
    let (w, h) = (panel.width, panel.height);
    let cells = w.checked_mul(h).ok_or_else(|| {
        malformed(format!(
            "a {w} × {h} grid has more cells than fit in memory"
        ))
    })?;
    for (name, len) in [
        ("values", panel.values.len()),
        ("blocked", panel.blocked.len()),
    ] {
        if len != cells {
            return Err(malformed(format!(
                "`{name}` has {len} entries, expected width × height = {w} × {h} = {cells}"
            )));
        }
    }
    if let Some(&(x, y)) = panel.marks.iter().find(|&&(x, y)| x >= w || y >= h) {
        return Err(malformed(format!(
            "mark ({x}, {y}) lies outside the {w} × {h} grid"
        )));
    }
    Ok(())
}

/// The largest finite value of a panel's free (not blocked) cells, `None` if it has none.
pub(super) fn panel_max(panel: &HeatPanel<'_>) -> Option<f64> {
    panel
        .values
        .iter()
        .zip(panel.blocked)
        .filter(|&(v, &b)| !b && v.is_finite())
        .map(|(&v, _)| v)
        .reduce(f64::max)
}

/// The top of a panel's colour scale: its maximum if positive, else 1 (so an all-zero or
/// all-negative panel draws every cell at the bottom colour instead of dividing by zero).
pub(super) fn scale_top(max: Option<f64>) -> f64 {
    match max {
        Some(m) if m > 0.0 => m,
        _ => 1.0,
    }
}

/// The fill colour of one cell: blocked first, then no data (non-finite), then the scale.
pub(super) fn cell_color(value: f64, blocked: bool, top: f64) -> RGBColor {
    if blocked {
        BLOCKED_COLOR
    } else if !value.is_finite() {
        NO_DATA_COLOR
    } else {
        viridis(value / top)
    }
}

/// Where one panel's grid goes, in figure pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct GridPlacement {
    pub(super) left: i32,
    pub(super) top: i32,
    /// Pixels per cell side: a whole number when cells are at least a pixel wide, so every cell
    /// is the same square.
    pub(super) cell: f64,
    pub(super) width: usize,
    pub(super) height: usize,
}

impl GridPlacement {
    /// The pixel size of the drawn grid; a grid with no cells reserves a full square for its
    /// "no data" message.
    pub(super) fn size_px(&self) -> (u32, u32) {
        if self.width == 0 || self.height == 0 {
            return (HEAT_GRID_MAX, HEAT_GRID_MAX);
        }
        (
            (self.width as f64 * self.cell).round() as u32,
            (self.height as f64 * self.cell).round() as u32,
        )
    }

    /// Cell `(x, y)`'s pixel rectangle, upper-left inclusive and lower-right exclusive (the
    /// bitmap backend's filled rectangles): row 0 at the top, x to the right, neighbours
    /// sharing edges without overlap.
    pub(super) fn cell_rect(&self, x: usize, y: usize) -> [(i32, i32); 2] {
        let edge = |i: usize| (i as f64 * self.cell).round() as i32;
        [
            (self.left + edge(x), self.top + edge(y)),
            (self.left + edge(x + 1), self.top + edge(y + 1)),
        ]
    }

    pub(super) fn center(&self, x: usize, y: usize) -> (i32, i32) {
        let c = |i: usize| ((i as f64 + 0.5) * self.cell).round() as i32;
        (self.left + c(x), self.top + c(y))
    }
}

/// The figure's layout: one column of [`HEAT_PANEL_W`] per panel, grids top-aligned under
/// their headers, colour bars on one line under the tallest grid, then the legend.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct HeatLayout {
    pub(super) size: (u32, u32),
    pub(super) grids: Vec<GridPlacement>,
    /// The top of the colour-bar band.
    pub(super) bars_top: i32,
    /// The legend's centre line, when there is one.
    pub(super) legend_y: Option<i32>,
}

impl HeatLayout {
    pub(super) fn new(panels: &[HeatPanel<'_>]) -> Self {
        if panels.is_empty() {
            return Self {
                size: HEAT_EMPTY_SIZE,
                grids: Vec::new(),
                bars_top: 0,
                legend_y: None,
            };
        }
        let grid_top = (HEAT_TITLE_H + HEAT_HEADER_H) as i32;
        let mut grids: Vec<GridPlacement> = panels
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let side = p.width.max(p.height).max(1) as f64;
                let cell = f64::from(HEAT_GRID_MAX) / side;
                let mut g = GridPlacement {
                    left: 0,
                    top: grid_top,
                    cell: if cell >= 1.0 { cell.floor() } else { cell },
                    width: p.width,
                    height: p.height,
                };
                let (w, _) = g.size_px();
                g.left =
                    (i as u32 * HEAT_PANEL_W + (HEAT_PANEL_W - w.min(HEAT_PANEL_W)) / 2) as i32;
                g
            })
            .collect();
        let grids_h = grids.iter().map(|g| g.size_px().1).max().unwrap_or(0);
        // Centre shorter grids on the tallest one.
        for g in &mut grids {
            g.top += ((grids_h - g.size_px().1) / 2) as i32;
        }
        let bars_top = grid_top + grids_h as i32;
        let legend = panels.iter().any(|p| {
            !p.marks.is_empty()
                || p.blocked.iter().any(|&b| b)
                || p.values.iter().any(|v| !v.is_finite())
        });
        let mut height = bars_top as u32 + HEAT_BAR_BAND_H;
        let legend_y = legend.then(|| {
            height += HEAT_LEGEND_H;
            (height - HEAT_LEGEND_H / 2) as i32
        });
        Self {
            size: (
                panels.len() as u32 * HEAT_PANEL_W,
                height + HEAT_BOTTOM_MARGIN,
            ),
            grids,
            bars_top,
            legend_y,
        }
    }
}

/// The largest font size up to `size` (and down to 10) at which `s` fits in `max_w` pixels.
pub(super) fn fitted_size<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    s: &str,
    size: u32,
    max_w: u32,
) -> u32 {
    let mut size = size;
    while size > 10 {
        match area.estimate_text_size(s, &text(size)) {
            Ok((w, _)) if w > max_w => size -= 1,
            _ => break,
        }
    }
    size
}

/// Heatmap panels side by side in one PNG, `dir/{file_stem}.png`: each panel with its own
/// colour scale from 0 to its own maximum (viridis: dark purple for 0, yellow for the maximum),
/// its title and maximum above it and a colour bar below, and `figure_title` on top.
///
/// Row 0 is drawn at the top (north) and x grows to the right; cells are square, each panel's
/// grid at most 360 pixels on its longer side in a 400-pixel column. Blocked cells are drawn
/// near-black whatever their value; non-finite values (NaN, ±∞) of free cells are "no data",
/// drawn grey; negative values get the bottom colour. A panel whose free cells are all zero,
/// negative or missing is drawn on a 0 to 1 scale. Marked cells get a ring. A legend row
/// explains blocked, no-data and marked cells when any panel has them.
///
/// Empty `panels` writes a "no data" chart. A `file_stem` that is not a plain file name, or a
/// panel whose `values` or `blocked` is not `width * height` long or whose mark lies outside
/// its grid, is an error and nothing is written.
pub fn heatmap_panels(
    figure_title: &str,
    file_stem: &str,
    panels: &[HeatPanel<'_>],
    dir: &Path,
) -> Result<PathBuf, PlotError> {
    if !valid_stem(file_stem) {
        return Err(PlotError::InvalidFileStem(file_stem.to_owned()));
    }
    for (i, p) in panels.iter().enumerate() {
        check_panel(i, p)?;
    }
    prepare_dir(dir)?;
    let path = dir.join(format!("{file_stem}.png"));
    let layout = HeatLayout::new(panels);
    render(&path, layout.size, |root| {
        if panels.is_empty() {
            return draw_message(root, Some(figure_title), "no data");
        }
        draw_heatmaps(root, figure_title, panels, &layout)
    })?;
    Ok(path)
}

/// Draws checked, non-empty `panels` onto `root` (sized `layout.size`).
pub(super) fn draw_heatmaps<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    figure_title: &str,
    panels: &[HeatPanel<'_>],
    layout: &HeatLayout,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let (w, _) = root.dim_in_pixel();
    let size = fitted_size(root, figure_title, TITLE_SIZE, w.saturating_sub(20));
    root.draw(&Text::new(
        figure_title,
        (w as i32 / 2, HEAT_TITLE_H as i32 / 2),
        centered(size),
    ))
    .map_err(err)?;
    for (i, (panel, grid)) in panels.iter().zip(&layout.grids).enumerate() {
        let column_mid = (i as u32 * HEAT_PANEL_W + HEAT_PANEL_W / 2) as i32;
        draw_heat_panel(root, panel, grid, column_mid, layout.bars_top)?;
    }
    if let Some(y) = layout.legend_y {
        draw_heat_legend(root, panels, y)?;
    }
    Ok(())
}

/// One panel: header (title, maximum), grid, marks and colour bar.
pub(super) fn draw_heat_panel<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    panel: &HeatPanel<'_>,
    grid: &GridPlacement,
    column_mid: i32,
    bars_top: i32,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let header_top = HEAT_TITLE_H as i32;
    let size = fitted_size(root, &panel.title, PANEL_TITLE_SIZE, HEAT_PANEL_W - 16);
    root.draw(&Text::new(
        panel.title.as_str(),
        (column_mid, header_top + 16),
        centered(size),
    ))
    .map_err(err)?;
    let max = panel_max(panel);
    let top = scale_top(max);
    let subtitle = max.map_or_else(
        || "no data".to_owned(),
        |m| format!("max {}", format_value(m)),
    );
    root.draw(&Text::new(
        subtitle,
        (column_mid, header_top + 42),
        centered(LABEL_SIZE).color(&SUBTITLE_COLOR),
    ))
    .map_err(err)?;

    let (gw, gh) = grid.size_px();
    let frame = [
        (grid.left - 1, grid.top - 1),
        (grid.left + gw as i32, grid.top + gh as i32),
    ];
    if panel.width == 0 || panel.height == 0 {
        root.draw(&Rectangle::new(frame, GRID_BORDER_COLOR))
            .map_err(err)?;
        return root
            .draw(&Text::new(
                "no data",
                (column_mid, grid.top + gh as i32 / 2),
                centered(PANEL_TITLE_SIZE).color(&RGBColor(0x80, 0x80, 0x80)),
            ))
            .map_err(err);
    }
    for y in 0..panel.height {
        for x in 0..panel.width {
            let i = y * panel.width + x;
            let color = cell_color(panel.values[i], panel.blocked[i], top);
            root.draw(&Rectangle::new(grid.cell_rect(x, y), color.filled()))
                .map_err(err)?;
        }
    }
    root.draw(&Rectangle::new(frame, GRID_BORDER_COLOR))
        .map_err(err)?;
    // Small marks: about a cell across, but no bigger than a 22-pixel ring on coarse grids.
    let radius = ((grid.cell * 0.45).round() as u32).min(10);
    for &(x, y) in panel.marks {
        let i = y * panel.width + x;
        let inside = cell_color(panel.values[i], panel.blocked[i], top);
        draw_mark(root, grid.center(x, y), radius, inside)?;
    }
    draw_colour_bar(root, column_mid, bars_top + 14, top)
}

/// A ring around `center`: white between black edges, so it shows on every colour of the map,
/// with the cell's own colour `inside` left visible in the middle. Drawn as stacked filled
/// discs, which the bitmap backend rasterises more cleanly than wide circle strokes.
pub(super) fn draw_mark<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    center: (i32, i32),
    radius: u32,
    inside: RGBColor,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let r = radius.max(4);
    for (r, color) in [(r + 1, BLACK), (r, WHITE), (r - 2, BLACK), (r - 3, inside)] {
        root.draw(&Circle::new(center, r, color.filled()))
            .map_err(err)?;
    }
    Ok(())
}

/// A horizontal colour bar centred on `mid` with its top at `top`, labelled 0 and `max`.
pub(super) fn draw_colour_bar<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    mid: i32,
    top: i32,
    max: f64,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let left = mid - HEAT_BAR_W as i32 / 2;
    let bottom = top + HEAT_BAR_H as i32;
    for k in 0..HEAT_BAR_W as i32 {
        let t = f64::from(k) / f64::from(HEAT_BAR_W - 1);
        root.draw(&Rectangle::new(
            [(left + k, top), (left + k + 1, bottom)],
            viridis(t).filled(),
        ))
        .map_err(err)?;
    }
    root.draw(&Rectangle::new(
        [(left - 1, top - 1), (left + HEAT_BAR_W as i32, bottom)],
        GRID_BORDER_COLOR,
    ))
    .map_err(err)?;
    let label = |s: String, x: i32, h: HPos| {
        Text::new(
            s,
            (x, bottom + 5),
            text(LABEL_SIZE).pos(Pos::new(h, VPos::Top)),
        )
    };
    root.draw(&label("0".to_owned(), left, HPos::Center))
        .map_err(err)?;
    root.draw(&label(
        format_value(max),
        left + HEAT_BAR_W as i32,
        HPos::Center,
    ))
    .map_err(err)
}

/// The legend row: a swatch or ring and a name for each kind of cell some panel has.
pub(super) fn draw_heat_legend<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    panels: &[HeatPanel<'_>],
    y: i32,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let blocked = panels.iter().any(|p| p.blocked.iter().any(|&b| b));
    let no_data = panels.iter().any(|p| {
        p.values
            .iter()
            .zip(p.blocked)
            .any(|(v, &b)| !b && !v.is_finite())
    });
    let marked = panels.iter().any(|p| !p.marks.is_empty());
    let entries: Vec<(&str, Option<RGBColor>)> = [
        (blocked, "blocked", Some(BLOCKED_COLOR)),
        (no_data, "no data", Some(NO_DATA_COLOR)),
        (marked, "marked cell", None),
    ]
    .into_iter()
    .filter(|e| e.0)
    .map(|(_, name, color)| (name, color))
    .collect();
    let style = text(LEGEND_SIZE).pos(Pos::new(HPos::Left, VPos::Center));
    let (swatch, gap, spacing) = (18, 8, 32);
    let widths: Vec<i32> = entries
        .iter()
        .map(|(name, _)| {
            root.estimate_text_size(name, &style)
                .map_or(80, |(w, _)| w as i32)
        })
        .collect();
    let total: i32 = widths.iter().map(|w| swatch + gap + w).sum::<i32>()
        + spacing * (entries.len() as i32 - 1).max(0);
    let (fig_w, _) = root.dim_in_pixel();
    let mut x = (fig_w as i32 - total) / 2;
    for ((name, color), w) in entries.iter().zip(widths) {
        let (l, r) = (x, x + swatch);
        match color {
            Some(c) => {
                root.draw(&Rectangle::new([(l, y - 9), (r, y + 9)], c.filled()))
                    .map_err(err)?;
                root.draw(&Rectangle::new([(l, y - 9), (r, y + 9)], GRID_BORDER_COLOR))
                    .map_err(err)?;
            }
            None => {
                root.draw(&Rectangle::new(
                    [(l, y - 9), (r, y + 9)],
                    viridis(0.5).filled(),
                ))
                .map_err(err)?;
                draw_mark(root, (x + swatch / 2, y), 6, viridis(0.5))?;
            }
        }
        root.draw(&Text::new(*name, (r + gap, y), style.clone()))
            .map_err(err)?;
        x = r + gap + w + spacing;
    }
    Ok(())
}
