//! What every chart shares: the embedded font, the palette and sizes, the PNG render and
//! [`PlotError`], number formatting, axis ranges and smoothing.

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{FontStyle, register_font};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The embedded chart font (DejaVu Sans 2.37).
pub(super) const FONT_BYTES: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
/// The family name the font is registered under; plotters' own defaults use it too.
pub(super) const FONT: &str = "sans-serif";

pub(super) const TRAINING_SIZE: (u32, u32) = (1200, 1100);
pub(super) const EPISODE_SIZE: (u32, u32) = (1200, 800);
pub(super) const BARS_SIZE: (u32, u32) = (1200, 800);

pub(super) const TITLE_SIZE: u32 = 30;
pub(super) const PANEL_TITLE_SIZE: u32 = 22;
pub(super) const AXIS_DESC_SIZE: u32 = 19;
pub(super) const LABEL_SIZE: u32 = 16;
pub(super) const LEGEND_SIZE: u32 = 17;

/// Distinct colours (Tableau 10), cycled when there are more series than colours.
pub(super) const PALETTE: [RGBColor; 10] = [
    RGBColor(0x4E, 0x79, 0xA7),
    RGBColor(0xF2, 0x8E, 0x2B),
    RGBColor(0xE1, 0x57, 0x59),
    RGBColor(0x76, 0xB7, 0xB2),
    RGBColor(0x59, 0xA1, 0x4F),
    RGBColor(0xED, 0xC9, 0x48),
    RGBColor(0xB0, 0x7A, 0xA1),
    RGBColor(0xFF, 0x9D, 0xA7),
    RGBColor(0x9C, 0x75, 0x5F),
    RGBColor(0xBA, 0xB0, 0xAC),
];

pub(super) fn palette(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// Why a chart could not be written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The output directory could not be created.
    #[error("cannot create chart directory {path}: {source}")]
    CreateDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file stem given to `comparison_bars` or `heatmap_panels` is not a plain file name.
    #[error(
        "invalid chart file stem {0:?}: use a non-empty name of ASCII letters, digits, '_', '-' or '.'"
    )]
    InvalidFileStem(String),
    /// The embedded font could not be parsed (a corrupt build).
    #[error("the embedded chart font could not be loaded")]
    Font,
    /// A `HeatPanel` given to `heatmap_panels` does not match its own grid: `values` or
    /// `blocked` is not `width * height` long, or a mark lies outside the grid.
    #[error("heatmap panel {index} ({title:?}) is malformed: {reason}")]
    MalformedPanel {
        index: usize,
        title: String,
        reason: String,
    },
    /// Drawing or encoding the PNG failed (e.g. the file could not be written).
    #[error("cannot draw chart {path}: {message}")]
    Draw { path: PathBuf, message: String },
}

/// Registers the embedded font with plotters once per process.
pub(super) fn ensure_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| register_font(FONT, FontStyle::Normal, FONT_BYTES).is_ok());
    if ok { Ok(()) } else { Err(PlotError::Font) }
}

pub(super) fn prepare_dir(dir: &Path) -> Result<(), PlotError> {
    ensure_font()?;
    std::fs::create_dir_all(dir).map_err(|source| PlotError::CreateDir {
        path: dir.to_path_buf(),
        source,
    })
}

/// Draws onto a fresh white bitmap of `size` and writes it to `path`.
pub(super) fn render<F>(path: &Path, size: (u32, u32), draw: F) -> Result<(), PlotError>
where
    F: FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), String>,
{
    let fail = |message: String| PlotError::Draw {
        path: path.to_path_buf(),
        message,
    };
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
    draw(&root).map_err(fail)?;
    root.present().map_err(|e| fail(e.to_string()))
}

pub(super) fn text(size: u32) -> TextStyle<'static> {
    (FONT, size).into_font().color(&BLACK)
}

pub(super) fn centered(size: u32) -> TextStyle<'static> {
    text(size).pos(Pos::new(HPos::Center, VPos::Center))
}

/// Writes `message` in the middle of `area`, under an optional title.
pub(super) fn draw_message<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: Option<&str>,
    message: &str,
) -> Result<(), String> {
    let (w, h) = area.dim_in_pixel();
    let (w, h) = (w as i32, h as i32);
    if let Some(title) = title {
        area.draw(&Text::new(title, (w / 2, 30), centered(TITLE_SIZE)))
            .map_err(|e| e.to_string())?;
    }
    area.draw(&Text::new(
        message,
        (w / 2, h / 2),
        centered(TITLE_SIZE).color(&RGBColor(0x80, 0x80, 0x80)),
    ))
    .map_err(|e| e.to_string())
}

/// The trailing moving-average window used for `n` points: 5% of them, at least 1, at most 500.
pub fn smoothing_window(n: usize) -> usize {
    (n / 20).clamp(1, 500)
}

/// Trailing moving average: point `i` is the mean of points `i + 1 - window ..= i` (fewer at
/// the start).
pub(super) fn moving_average(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    let window = window.max(1);
    let mut out = Vec::with_capacity(points.len());
    let mut sum = 0.0;
    for (i, &(x, y)) in points.iter().enumerate() {
        sum += y;
        if i >= window {
            sum -= points[i - window].1;
        }
        out.push((x, sum / (i + 1).min(window) as f64));
    }
    out
}

/// The smallest and largest finite value, padded by 5% each side (and widened if degenerate).
pub(super) fn padded_range(values: impl IntoIterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        return (0.0, 1.0);
    }
    let span = hi - lo;
    if span <= f64::EPSILON * hi.abs().max(1.0) {
        let pad = (hi.abs() * 0.1).max(0.5);
        return (lo - pad, hi + pad);
    }
    (lo - span * 0.05, hi + span * 0.05)
}

/// The x range of integer keys (steps, episodes); a single key gets a unit of room each side.
pub(super) fn key_range(keys: impl IntoIterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = keys
        .into_iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        (0.0, 1.0)
    } else if lo == hi {
        (lo - 1.0, hi + 1.0)
    } else {
        (lo, hi)
    }
}

/// Formats an axis value compactly: integers as integers, small or huge numbers in scientific
/// notation, the rest with up to three significant decimals.
pub(super) fn format_value(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".to_owned()
    } else if !(1e-3..1e6).contains(&a) {
        format!("{v:.1e}")
    } else if (v - v.round()).abs() < 1e-9 {
        format!("{v:.0}")
    } else if a >= 10.0 {
        format!("{v:.1}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').to_owned()
    }
}

/// A y-axis tick: like [`format_value`], but a tick within rounding error of zero (relative to
/// the axis `span`) reads "0" rather than "-5.6e-17".
pub(super) fn format_tick(v: f64, span: f64) -> String {
    if v.abs() <= span.abs() * 1e-9 {
        "0".to_owned()
    } else {
        format_value(v)
    }
}

/// An x-axis tick of integer keys (steps, episodes): fractional ticks get no label.
pub(super) fn format_key(v: &f64) -> String {
    if (v - v.round()).abs() < 1e-9 {
        format!("{v:.0}")
    } else {
        String::new()
    }
}

/// Series of at most this many points also get a marker per point (so a single point shows).
pub(super) const MARKER_LIMIT: usize = 60;

pub(super) fn markers(points: &[(f64, f64)], color: RGBColor) -> Vec<Circle<(f64, f64), u32>> {
    if points.len() > MARKER_LIMIT {
        return Vec::new();
    }
    points
        .iter()
        .map(|&p| Circle::new(p, 3, color.filled()))
        .collect()
}

/// Whether `stem` is a plain file name (no separators, no `..`).
pub(super) fn valid_stem(stem: &str) -> bool {
    !stem.is_empty()
        && stem != "."
        && stem != ".."
        && stem
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
}
