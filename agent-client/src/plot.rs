//! PNG charts of training curves, policy comparisons and grid heatmaps.
//!
//! Plain data in, PNG files out: the callers (training and evaluation tools) turn their logs
//! into [`UpdateRow`], [`EpisodeRow`] and [`Bar`] values, and each function here writes one
//! chart into a directory (created if missing) and returns the file's path.
//!
//! - [`training_curves`]: loss, TD error and gradient norm over update steps (the paper's Fig. 2).
//! - [`episode_curves`]: survivors found and coverage ratio per episode (Fig. 3).
//! - [`comparison_bars`]: grouped bars with 95% confidence intervals, one group per scenario and
//!   one bar per policy (Fig. 4); called once per metric.
//! - [`heatmap_panels`]: grids of values (beliefs, visits, ...) side by side, each on its own
//!   colour scale, with blocked, no-data and marked cells.
//!
//! # Conventions
//!
//! - **Empty input is not an error**: a function given no rows (or no finite values) still
//!   writes its file, a chart with its title and the words "no data", so a pipeline always finds
//!   the files it expects. Errors are reserved for what the caller can fix (an unwritable
//!   directory, a bad file stem, a heatmap panel whose slices do not match its grid).
//! - Non-finite values (NaN, ±∞) are skipped point by point; a negative or non-finite
//!   confidence half-width draws no error bar.
//! - Curves show the raw points as a thin pale line and a trailing moving average (window
//!   [`smoothing_window`]) as a bold line on top.
//! - Text uses DejaVu Sans, embedded in the binary (`assets/fonts/DejaVuSans.ttf`, Bitstream
//!   Vera licence, see `assets/fonts/LICENSE-DejaVu.txt`) and registered with plotters'
//!   pure-Rust `ab_glyph` renderer, so no system font library is needed at build or run time.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{FontStyle, register_font};

/// The embedded chart font (DejaVu Sans 2.37).
const FONT_BYTES: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
/// The family name the font is registered under; plotters' own defaults use it too.
const FONT: &str = "sans-serif";

const TRAINING_SIZE: (u32, u32) = (1200, 1100);
const EPISODE_SIZE: (u32, u32) = (1200, 800);
const BARS_SIZE: (u32, u32) = (1200, 800);

const TITLE_SIZE: u32 = 30;
const PANEL_TITLE_SIZE: u32 = 22;
const AXIS_DESC_SIZE: u32 = 19;
const LABEL_SIZE: u32 = 16;
const LEGEND_SIZE: u32 = 17;

/// Distinct colours (Tableau 10), cycled when there are more series than colours.
const PALETTE: [RGBColor; 10] = [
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

fn palette(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// One learner update, as logged by training.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateRow {
    pub step: u64,
    pub loss: f32,
    pub td_error: f32,
    pub grad_norm: f32,
    pub epsilon: f32,
}

/// One training or evaluation episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeRow {
    pub episode: u64,
    pub survivors_found: u32,
    pub survivors_total: u32,
    pub coverage: f64,
    pub audc: f64,
    pub ret: f64,
}

/// One bar of a comparison chart: a policy's mean on a scenario and the half-width of its 95%
/// confidence interval.
#[derive(Debug, Clone, PartialEq)]
pub struct Bar {
    pub scenario: String,
    pub policy: String,
    pub mean: f64,
    pub ci95: f64,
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
    /// The file stem given to [`comparison_bars`] or [`heatmap_panels`] is not a plain file name.
    #[error(
        "invalid chart file stem {0:?}: use a non-empty name of ASCII letters, digits, '_', '-' or '.'"
    )]
    InvalidFileStem(String),
    /// The embedded font could not be parsed (a corrupt build).
    #[error("the embedded chart font could not be loaded")]
    Font,
    /// A [`HeatPanel`] given to [`heatmap_panels`] does not match its own grid: `values` or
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
fn ensure_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| register_font(FONT, FontStyle::Normal, FONT_BYTES).is_ok());
    if ok { Ok(()) } else { Err(PlotError::Font) }
}

fn prepare_dir(dir: &Path) -> Result<(), PlotError> {
    ensure_font()?;
    std::fs::create_dir_all(dir).map_err(|source| PlotError::CreateDir {
        path: dir.to_path_buf(),
        source,
    })
}

/// Draws onto a fresh white bitmap of `size` and writes it to `path`.
fn render<F>(path: &Path, size: (u32, u32), draw: F) -> Result<(), PlotError>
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

fn text(size: u32) -> TextStyle<'static> {
    (FONT, size).into_font().color(&BLACK)
}

fn centered(size: u32) -> TextStyle<'static> {
    text(size).pos(Pos::new(HPos::Center, VPos::Center))
}

/// Writes `message` in the middle of `area`, under an optional title.
fn draw_message<DB: DrawingBackend>(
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
fn moving_average(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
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
fn padded_range(values: impl IntoIterator<Item = f64>) -> (f64, f64) {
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
fn key_range(keys: impl IntoIterator<Item = f64>) -> (f64, f64) {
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
fn format_value(v: f64) -> String {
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
fn format_tick(v: f64, span: f64) -> String {
    if v.abs() <= span.abs() * 1e-9 {
        "0".to_owned()
    } else {
        format_value(v)
    }
}

/// An x-axis tick of integer keys (steps, episodes): fractional ticks get no label.
fn format_key(v: &f64) -> String {
    if (v - v.round()).abs() < 1e-9 {
        format!("{v:.0}")
    } else {
        String::new()
    }
}

/// Series of at most this many points also get a marker per point (so a single point shows).
const MARKER_LIMIT: usize = 60;

fn markers(points: &[(f64, f64)], color: RGBColor) -> Vec<Circle<(f64, f64), u32>> {
    if points.len() > MARKER_LIMIT {
        return Vec::new();
    }
    points
        .iter()
        .map(|&p| Circle::new(p, 3, color.filled()))
        .collect()
}

/// One panel of raw points (thin, pale) under their moving average (bold), with a legend.
fn draw_curve_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    y_desc: &str,
    x_desc: &str,
    points: &[(f64, f64)],
    color: RGBColor,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    if points.is_empty() {
        let (w, _) = area.dim_in_pixel();
        area.draw(&Text::new(
            title,
            (w as i32 / 2, 18),
            centered(PANEL_TITLE_SIZE),
        ))
        .map_err(err)?;
        return draw_message(area, None, "no data");
    }
    let window = smoothing_window(points.len());
    let smooth = moving_average(points, window);
    let (x0, x1) = key_range(points.iter().map(|p| p.0));
    let (y0, y1) = padded_range(points.iter().map(|p| p.1));

    let mut chart = ChartBuilder::on(area)
        .caption(title, text(PANEL_TITLE_SIZE))
        .margin(12)
        .margin_right(30)
        .x_label_area_size(50)
        .y_label_area_size(90)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .axis_desc_style(text(AXIS_DESC_SIZE))
        .label_style(text(LABEL_SIZE))
        .x_label_formatter(&format_key)
        .y_label_formatter(&|v| format_tick(*v, y1 - y0))
        .x_labels(10)
        .y_labels(6)
        .light_line_style(RGBColor(0xEE, 0xEE, 0xEE))
        .draw()
        .map_err(err)?;

    let pale = color.mix(0.35);
    chart
        .draw_series(LineSeries::new(
            points.iter().copied(),
            pale.stroke_width(1),
        ))
        .map_err(err)?
        .label("raw")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], pale.stroke_width(2)));
    chart.draw_series(markers(points, color)).map_err(err)?;
    chart
        .draw_series(LineSeries::new(smooth, color.stroke_width(3)))
        .map_err(err)?
        .label(format!("moving average ({window})"))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(3)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font(text(LABEL_SIZE))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(0xAA, 0xAA, 0xAA))
        .draw()
        .map_err(err)
}

/// Finite `(key, value)` points of one metric.
fn finite_points<T>(
    rows: &[T],
    key: impl Fn(&T) -> f64,
    value: impl Fn(&T) -> f64,
) -> Vec<(f64, f64)> {
    rows.iter()
        .map(|r| (key(r), value(r)))
        .filter(|(_, y)| y.is_finite())
        .collect()
}

/// Like the paper's Fig. 2: three panels (loss, TD error, gradient norm) over update steps;
/// smoothed line (moving average) over the raw points; writes `dir/training.png`.
///
/// Rows are plotted in the order given (they are normally in step order). Empty input writes a
/// "no data" chart.
pub fn training_curves(updates: &[UpdateRow], dir: &Path) -> Result<PathBuf, PlotError> {
    prepare_dir(dir)?;
    let path = dir.join("training.png");
    let title = "Training curves";
    render(&path, TRAINING_SIZE, |root| {
        if updates.is_empty() {
            return draw_message(root, Some(title), "no data");
        }
        let step = |r: &UpdateRow| r.step as f64;
        let panels = [
            (
                "Loss",
                "loss",
                finite_points(updates, step, |r| f64::from(r.loss)),
            ),
            (
                "TD error",
                "mean |TD error|",
                finite_points(updates, step, |r| f64::from(r.td_error)),
            ),
            (
                "Gradient norm",
                "gradient L2 norm",
                finite_points(updates, step, |r| f64::from(r.grad_norm)),
            ),
        ];
        let (w, _) = root.dim_in_pixel();
        root.draw(&Text::new(title, (w as i32 / 2, 26), centered(TITLE_SIZE)))
            .map_err(|e| e.to_string())?;
        let body = root.margin(50, 0, 0, 0);
        let areas = body.split_evenly((3, 1));
        for (i, ((panel_title, y_desc, points), area)) in panels.iter().zip(&areas).enumerate() {
            draw_curve_panel(area, panel_title, y_desc, "update step", points, palette(i))?;
        }
        Ok(())
    })?;
    Ok(path)
}

/// Like the paper's Fig. 3: survivors found (left axis) and coverage ratio (right axis) per
/// episode; writes `dir/episodes.png`.
///
/// The left axis also shows the number of survivors in each episode as a dashed line, so the
/// found count can be read against it. Empty input writes a "no data" chart.
pub fn episode_curves(episodes: &[EpisodeRow], dir: &Path) -> Result<PathBuf, PlotError> {
    prepare_dir(dir)?;
    let path = dir.join("episodes.png");
    let title = "Survivors found and coverage per episode";
    render(&path, EPISODE_SIZE, |root| {
        if episodes.is_empty() {
            return draw_message(root, Some(title), "no data");
        }
        draw_episodes(root, title, episodes)
    })?;
    Ok(path)
}

fn draw_episodes<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    episodes: &[EpisodeRow],
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let ep = |r: &EpisodeRow| r.episode as f64;
    let found = finite_points(episodes, ep, |r| f64::from(r.survivors_found));
    let total = finite_points(episodes, ep, |r| f64::from(r.survivors_total));
    let coverage = finite_points(episodes, ep, |r| r.coverage);
    let window = smoothing_window(episodes.len());

    let (x0, x1) = key_range(episodes.iter().map(ep));
    let survivors_max = total
        .iter()
        .chain(&found)
        .map(|p| p.1)
        .fold(0.0_f64, f64::max)
        .max(1.0);
    let coverage_max = coverage.iter().map(|p| p.1).fold(1.0_f64, f64::max);

    let mut chart = ChartBuilder::on(root)
        .caption(title, text(TITLE_SIZE))
        .margin(20)
        .x_label_area_size(60)
        .y_label_area_size(80)
        .right_y_label_area_size(80)
        .build_cartesian_2d(x0..x1, 0.0..survivors_max * 1.2)
        .map_err(err)?
        .set_secondary_coord(x0..x1, 0.0..coverage_max * 1.2);
    chart
        .configure_mesh()
        .x_desc("episode")
        .y_desc("survivors")
        .axis_desc_style(text(AXIS_DESC_SIZE))
        .label_style(text(LABEL_SIZE))
        .x_label_formatter(&format_key)
        .y_label_formatter(&|v| format_tick(*v, survivors_max))
        .x_labels(10)
        .y_labels(8)
        .light_line_style(RGBColor(0xEE, 0xEE, 0xEE))
        .draw()
        .map_err(err)?;
    chart
        .configure_secondary_axes()
        .y_desc("coverage ratio")
        .axis_desc_style(text(AXIS_DESC_SIZE))
        .label_style(text(LABEL_SIZE))
        .y_label_formatter(&|v| format!("{v:.2}"))
        .y_labels(8)
        .draw()
        .map_err(err)?;

    let found_color = palette(0);
    let total_color = RGBColor(0x55, 0x55, 0x55);
    let coverage_color = palette(1);
    let legend_line = |style: ShapeStyle| {
        move |(x, y): (i32, i32)| PathElement::new(vec![(x, y), (x + 24, y)], style)
    };

    chart
        .draw_series(DashedLineSeries::new(
            total.iter().copied(),
            8,
            5,
            total_color.stroke_width(2),
        ))
        .map_err(err)?
        .label("survivors in scenario (left)")
        .legend(legend_line(total_color.stroke_width(2)));
    chart
        .draw_series(LineSeries::new(
            found.iter().copied(),
            found_color.mix(0.35).stroke_width(1),
        ))
        .map_err(err)?;
    chart
        .draw_series(markers(&total, total_color))
        .map_err(err)?;
    chart
        .draw_series(markers(&found, found_color))
        .map_err(err)?;
    chart
        .draw_secondary_series(markers(&coverage, coverage_color))
        .map_err(err)?;
    chart
        .draw_series(LineSeries::new(
            moving_average(&found, window),
            found_color.stroke_width(3),
        ))
        .map_err(err)?
        .label(format!("survivors found (left), moving avg ({window})"))
        .legend(legend_line(found_color.stroke_width(3)));
    chart
        .draw_secondary_series(LineSeries::new(
            coverage.iter().copied(),
            coverage_color.mix(0.35).stroke_width(1),
        ))
        .map_err(err)?;
    chart
        .draw_secondary_series(LineSeries::new(
            moving_average(&coverage, window),
            coverage_color.stroke_width(3),
        ))
        .map_err(err)?
        .label(format!("coverage ratio (right), moving avg ({window})"))
        .legend(legend_line(coverage_color.stroke_width(3)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font(text(LEGEND_SIZE))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(0xAA, 0xAA, 0xAA))
        .draw()
        .map_err(err)
}

/// Whether `stem` is a plain file name (no separators, no `..`).
fn valid_stem(stem: &str) -> bool {
    !stem.is_empty()
        && stem != "."
        && stem != ".."
        && stem
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
}

/// An x axis of `n` categories centred on 0, 1, ..., n-1, with one tick (and label) at each
/// centre and none in between.
struct CategoryAxis(usize);

impl Ranged for CategoryAxis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        let frac = (value + 0.5) / self.0.max(1) as f64;
        limit.0 + (f64::from(limit.1 - limit.0) * frac).round() as i32
    }

    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            Vec::new()
        } else {
            (0..self.0).map(|i| i as f64).collect()
        }
    }

    fn range(&self) -> Range<f64> {
        -0.5..self.0 as f64 - 0.5
    }
}

/// Names in order of first appearance.
fn first_seen<'a>(names: impl IntoIterator<Item = &'a str>) -> Vec<&'a str> {
    let mut out: Vec<&str> = Vec::new();
    for n in names {
        if !out.contains(&n) {
            out.push(n);
        }
    }
    out
}

/// Like the paper's Fig. 4: a grouped bar chart, one group per scenario, one bar per policy,
/// with 95% CI error bars (`mean ± ci95`); writes `dir/{file_stem}.png`.
///
/// Called once per metric (e.g. `audc`, `audc_2h`, `ttfd_h`, `t90_h`, `survivors_found`).
/// Scenarios and policies keep the order in which they first appear in `bars`; a policy
/// missing from a scenario leaves a gap. Bars with a non-finite mean are skipped. Empty input
/// writes a "no data" chart; a `file_stem` that is not a plain file name is an error.
pub fn comparison_bars(
    metric_title: &str,
    file_stem: &str,
    bars: &[Bar],
    dir: &Path,
) -> Result<PathBuf, PlotError> {
    if !valid_stem(file_stem) {
        return Err(PlotError::InvalidFileStem(file_stem.to_owned()));
    }
    prepare_dir(dir)?;
    let path = dir.join(format!("{file_stem}.png"));
    let title = format!("{metric_title} by scenario and policy (mean ± 95% CI)");
    let bars: Vec<&Bar> = bars.iter().filter(|b| b.mean.is_finite()).collect();
    render(&path, BARS_SIZE, |root| {
        if bars.is_empty() {
            return draw_message(root, Some(&title), "no data");
        }
        draw_bars(root, &title, metric_title, &bars)
    })?;
    Ok(path)
}

fn draw_bars<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    metric_title: &str,
    bars: &[&Bar],
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let scenarios = first_seen(bars.iter().map(|b| b.scenario.as_str()));
    let policies = first_seen(bars.iter().map(|b| b.policy.as_str()));
    let ci = |b: &Bar| {
        if b.ci95.is_finite() && b.ci95 > 0.0 {
            b.ci95
        } else {
            0.0
        }
    };

    let lo = bars.iter().map(|b| b.mean - ci(b)).fold(0.0_f64, f64::min);
    let hi = bars.iter().map(|b| b.mean + ci(b)).fold(0.0_f64, f64::max);
    let span = if hi - lo > 0.0 { hi - lo } else { 1.0 };
    let (y0, y1) = (
        if lo < 0.0 { lo - span * 0.08 } else { 0.0 },
        if hi > 0.0 || lo == hi {
            hi + span * 0.12
        } else {
            0.0
        },
    );

    // Title on top, a legend column on the right, the chart in the rest.
    let (w, _) = root.dim_in_pixel();
    root.draw(&Text::new(title, (w as i32 / 2, 28), centered(TITLE_SIZE)))
        .map_err(err)?;
    let body = root.margin(56, 10, 10, 10);
    let longest = policies
        .iter()
        .map(|p| p.chars().count())
        .max()
        .unwrap_or(0);
    let legend_w = (longest as u32 * 10 + 70).clamp(160, 380);
    let (body_w, _) = body.dim_in_pixel();
    let (plot_area, legend_area) = body.split_horizontally(body_w.saturating_sub(legend_w));

    let n = scenarios.len();
    let mut chart = ChartBuilder::on(&plot_area)
        .margin(10)
        .x_label_area_size(60)
        .y_label_area_size(90)
        .build_cartesian_2d(CategoryAxis(n), y0..y1)
        .map_err(err)?;
    let scenario_label = |x: &f64| {
        let i = x.round();
        if (x - i).abs() < 1e-6 && i >= 0.0 {
            scenarios
                .get(i as usize)
                .map_or_else(String::new, |s| (*s).to_owned())
        } else {
            String::new()
        }
    };
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_desc("scenario")
        .y_desc(metric_title)
        .axis_desc_style(text(AXIS_DESC_SIZE))
        .x_label_style(text(AXIS_DESC_SIZE))
        .y_label_style(text(LABEL_SIZE))
        .x_label_formatter(&scenario_label)
        .y_label_formatter(&|v| format_tick(*v, y1 - y0))
        .y_labels(8)
        .light_line_style(RGBColor(0xEE, 0xEE, 0xEE))
        .draw()
        .map_err(err)?;

    let np = policies.len().max(1) as f64;
    let group_w = 0.8;
    let bar_w = group_w / np;
    let (plot_w, _) = chart.plotting_area().dim_in_pixel();
    let bar_px = (f64::from(plot_w) / n as f64 * bar_w) as u32;
    let show_values = bar_px >= 36;

    for b in bars {
        let (Some(gi), Some(pi)) = (
            scenarios.iter().position(|s| *s == b.scenario),
            policies.iter().position(|p| *p == b.policy),
        ) else {
            continue;
        };
        let color = palette(pi);
        let left = gi as f64 - group_w / 2.0 + pi as f64 * bar_w;
        let (l, r) = (left + bar_w * 0.06, left + bar_w * 0.94);
        let center = left + bar_w / 2.0;
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(l, 0.0), (r, b.mean)],
                color.filled(),
            )))
            .map_err(err)?;
        let half = ci(b);
        if half > 0.0 {
            // A whisker with caps a third of the bar wide (plotters' ErrorBar also draws a
            // marker on the mean, which hides the bar's top).
            let (lo, hi) = (b.mean - half, b.mean + half);
            let cap = bar_w * 0.17;
            let style = BLACK.stroke_width(2);
            chart
                .draw_series([
                    PathElement::new(vec![(center, lo), (center, hi)], style),
                    PathElement::new(vec![(center - cap, lo), (center + cap, lo)], style),
                    PathElement::new(vec![(center - cap, hi), (center + cap, hi)], style),
                ])
                .map_err(err)?;
        }
        if show_values {
            let (y, vpos, dy) = if b.mean >= 0.0 {
                (b.mean + half, VPos::Bottom, -4)
            } else {
                (b.mean - half, VPos::Top, 4)
            };
            chart
                .draw_series(std::iter::once(
                    EmptyElement::at((center, y))
                        + Text::new(
                            format_value(b.mean),
                            (0, dy),
                            text(LABEL_SIZE - 2).pos(Pos::new(HPos::Center, vpos)),
                        ),
                ))
                .map_err(err)?;
        }
    }
    // The zero line, so bars read from it when values go negative.
    if y0 < 0.0 {
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(-0.5, 0.0), (n as f64 - 0.5, 0.0)],
                BLACK.stroke_width(1),
            )))
            .map_err(err)?;
    }

    draw_legend(&legend_area, &policies)
}

/// A legend column: a heading, then one colour swatch and name per policy.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    policies: &[&str],
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let x = 16;
    let mut y = 30;
    area.draw(&Text::new(
        "policy",
        (x, y),
        text(AXIS_DESC_SIZE).pos(Pos::new(HPos::Left, VPos::Center)),
    ))
    .map_err(err)?;
    y += 34;
    for (i, p) in policies.iter().enumerate() {
        area.draw(&Rectangle::new(
            [(x, y - 9), (x + 22, y + 9)],
            palette(i).filled(),
        ))
        .map_err(err)?;
        area.draw(&Text::new(
            *p,
            (x + 32, y),
            text(LEGEND_SIZE).pos(Pos::new(HPos::Left, VPos::Center)),
        ))
        .map_err(err)?;
        y += 30;
    }
    Ok(())
}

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
const HEAT_PANEL_W: u32 = 400;
/// The longest side of a panel's grid, in pixels (cells are square, so the other side is
/// shorter when the grid is not square).
const HEAT_GRID_MAX: u32 = 360;
/// The figure title band.
const HEAT_TITLE_H: u32 = 56;
/// A panel's title and "max" line, above its grid.
const HEAT_HEADER_H: u32 = 60;
/// Below the grids: a gap, the colour bars and their end labels.
const HEAT_BAR_BAND_H: u32 = 62;
const HEAT_BAR_W: u32 = 240;
const HEAT_BAR_H: u32 = 14;
/// The legend row (blocked, no data, marked), drawn when any panel has such cells.
const HEAT_LEGEND_H: u32 = 40;
const HEAT_BOTTOM_MARGIN: u32 = 8;
/// The figure written for an empty `panels` slice.
const HEAT_EMPTY_SIZE: (u32, u32) = (800, 500);

const NO_DATA_COLOR: RGBColor = RGBColor(0xBE, 0xBE, 0xBE);
const BLOCKED_COLOR: RGBColor = RGBColor(0x22, 0x22, 0x22);
const GRID_BORDER_COLOR: RGBColor = RGBColor(0x88, 0x88, 0x88);
const SUBTITLE_COLOR: RGBColor = RGBColor(0x44, 0x44, 0x44);

/// Viridis (matplotlib's perceptual sequential map) at nine evenly spaced stops; colours in
/// between are interpolated linearly.
const VIRIDIS: [RGBColor; 9] = [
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
fn viridis(t: f64) -> RGBColor {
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
fn check_panel(index: usize, panel: &HeatPanel<'_>) -> Result<(), PlotError> {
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
fn panel_max(panel: &HeatPanel<'_>) -> Option<f64> {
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
fn scale_top(max: Option<f64>) -> f64 {
    match max {
        Some(m) if m > 0.0 => m,
        _ => 1.0,
    }
}

/// The fill colour of one cell: blocked first, then no data (non-finite), then the scale.
fn cell_color(value: f64, blocked: bool, top: f64) -> RGBColor {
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
struct GridPlacement {
    left: i32,
    top: i32,
    /// Pixels per cell side: a whole number when cells are at least a pixel wide, so every cell
    /// is the same square.
    cell: f64,
    width: usize,
    height: usize,
}

impl GridPlacement {
    /// The pixel size of the drawn grid; a grid with no cells reserves a full square for its
    /// "no data" message.
    fn size_px(&self) -> (u32, u32) {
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
    fn cell_rect(&self, x: usize, y: usize) -> [(i32, i32); 2] {
        let edge = |i: usize| (i as f64 * self.cell).round() as i32;
        [
            (self.left + edge(x), self.top + edge(y)),
            (self.left + edge(x + 1), self.top + edge(y + 1)),
        ]
    }

    fn center(&self, x: usize, y: usize) -> (i32, i32) {
        let c = |i: usize| ((i as f64 + 0.5) * self.cell).round() as i32;
        (self.left + c(x), self.top + c(y))
    }
}

/// The figure's layout: one column of [`HEAT_PANEL_W`] per panel, grids top-aligned under
/// their headers, colour bars on one line under the tallest grid, then the legend.
#[derive(Debug, Clone, PartialEq)]
struct HeatLayout {
    size: (u32, u32),
    grids: Vec<GridPlacement>,
    /// The top of the colour-bar band.
    bars_top: i32,
    /// The legend's centre line, when there is one.
    legend_y: Option<i32>,
}

impl HeatLayout {
    fn new(panels: &[HeatPanel<'_>]) -> Self {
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
fn fitted_size<DB: DrawingBackend>(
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
fn draw_heatmaps<DB: DrawingBackend>(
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
fn draw_heat_panel<DB: DrawingBackend>(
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
fn draw_mark<DB: DrawingBackend>(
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
fn draw_colour_bar<DB: DrawingBackend>(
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
fn draw_heat_legend<DB: DrawingBackend>(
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

#[cfg(test)]
mod tests {
    use super::*;

    const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1A, b'\n'];

    /// A unique temp directory, removed on drop unless `XFACE_PLOT_KEEP` is set (to look at the
    /// charts).
    struct TestDir(PathBuf);

    impl TestDir {
        fn new(name: &str) -> Self {
            let dir = std::env::temp_dir().join(format!(
                "xface-plot-{}-{}-{name}",
                std::process::id(),
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_nanos())
            ));
            Self(dir)
        }
    }

    impl Drop for TestDir {
        fn drop(&mut self) {
            if std::env::var_os("XFACE_PLOT_KEEP").is_none() {
                let _ = std::fs::remove_dir_all(&self.0);
            } else {
                eprintln!("kept charts in {}", self.0.display());
            }
        }
    }

    /// Checks the PNG signature, the IHDR size and that the image is not trivially small.
    fn assert_png(path: &Path, size: (u32, u32)) {
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(bytes[..8], PNG_SIGNATURE, "{} is not a PNG", path.display());
        assert_eq!(&bytes[12..16], b"IHDR");
        let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
        let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
        assert_eq!((w, h), size);
        assert!(
            bytes.len() > 10_000,
            "{} is only {} bytes",
            path.display(),
            bytes.len()
        );
    }

    fn updates(n: u64) -> Vec<UpdateRow> {
        (0..n)
            .map(|i| {
                let t = i as f32;
                let noise = ((i * 7919 % 101) as f32 / 101.0 - 0.5) * 0.6;
                UpdateRow {
                    step: i * 10,
                    loss: 2.0 * (-t / 300.0).exp() + 0.1 + noise * 0.5,
                    td_error: 1.5 * (-t / 400.0).exp() + 0.2 + noise * 0.4,
                    grad_norm: 5.0 * (-t / 250.0).exp() + 1.0 + noise * 2.0,
                    epsilon: (1.0 - t / n as f32).max(0.05),
                }
            })
            .collect()
    }

    fn episodes(n: u64) -> Vec<EpisodeRow> {
        (0..n)
            .map(|i| {
                let p = 1.0 - (-(i as f64) / 60.0).exp();
                let jitter = ((i * 6151 % 37) as f64 / 37.0 - 0.5) * 0.2;
                let total = 12;
                EpisodeRow {
                    episode: i,
                    survivors_found: ((p + jitter).clamp(0.0, 1.0) * f64::from(total)).round()
                        as u32,
                    survivors_total: total,
                    coverage: (0.2 + 0.7 * p + jitter * 0.5).clamp(0.0, 1.0),
                    audc: 0.5 * p,
                    ret: 10.0 * p,
                }
            })
            .collect()
    }

    fn bars() -> Vec<Bar> {
        let scenarios = ["earthquake", "flood", "wildfire"];
        let policies = [
            ("random", 0.3),
            ("lawnmower", 0.55),
            ("greedy_frontier", 0.62),
            ("dqn", 0.74),
        ];
        let mut out = Vec::new();
        for (si, s) in scenarios.iter().enumerate() {
            for (p, base) in policies {
                out.push(Bar {
                    scenario: (*s).to_owned(),
                    policy: p.to_owned(),
                    mean: base * (1.0 - 0.1 * si as f64),
                    ci95: 0.04 + 0.01 * si as f64,
                });
            }
        }
        out
    }

    #[test]
    fn training_curves_writes_a_png() {
        let dir = TestDir::new("training");
        let path = training_curves(&updates(1500), &dir.0).unwrap();
        assert_eq!(path, dir.0.join("training.png"));
        assert_png(&path, TRAINING_SIZE);
    }

    #[test]
    fn episode_curves_writes_a_png() {
        let dir = TestDir::new("episodes");
        let path = episode_curves(&episodes(300), &dir.0).unwrap();
        assert_eq!(path, dir.0.join("episodes.png"));
        assert_png(&path, EPISODE_SIZE);
    }

    #[test]
    fn comparison_bars_writes_one_png_per_metric() {
        let dir = TestDir::new("bars");
        let metrics = [
            ("AUDC", "audc"),
            ("AUDC at 2 h", "audc_2h"),
            ("Time to first discovery (h)", "ttfd_h"),
            ("Time to 90% found (h)", "t90_h"),
            ("Survivors found", "survivors_found"),
        ];
        for (title, stem) in metrics {
            let path = comparison_bars(title, stem, &bars(), &dir.0).unwrap();
            assert_eq!(path, dir.0.join(format!("{stem}.png")));
            assert_png(&path, BARS_SIZE);
        }
    }

    #[test]
    fn empty_inputs_write_no_data_charts() {
        let dir = TestDir::new("empty");
        assert_png(&training_curves(&[], &dir.0).unwrap(), TRAINING_SIZE);
        assert_png(&episode_curves(&[], &dir.0).unwrap(), EPISODE_SIZE);
        assert_png(
            &comparison_bars("AUDC", "audc", &[], &dir.0).unwrap(),
            BARS_SIZE,
        );
    }

    #[test]
    fn odd_inputs_still_draw() {
        let dir = TestDir::new("odd");
        // One row, non-finite values, negative means, missing bars, no CI.
        let mut rows = updates(1);
        rows.push(UpdateRow {
            step: 20,
            loss: f32::NAN,
            td_error: f32::INFINITY,
            grad_norm: 1.0,
            epsilon: 0.5,
        });
        assert_png(&training_curves(&rows, &dir.0).unwrap(), TRAINING_SIZE);
        assert_png(&episode_curves(&episodes(1), &dir.0).unwrap(), EPISODE_SIZE);
        let mut b = bars();
        b.truncate(6);
        b[0].mean = -0.4;
        b[1].ci95 = f64::NAN;
        b[2].mean = f64::NAN;
        assert_png(
            &comparison_bars("Return", "ret", &b, &dir.0).unwrap(),
            BARS_SIZE,
        );
    }

    #[test]
    fn bad_file_stems_are_rejected() {
        let dir = TestDir::new("stems");
        for stem in ["", "..", "a/b", "../x", "a b"] {
            let err = comparison_bars("AUDC", stem, &bars(), &dir.0).unwrap_err();
            assert!(
                matches!(err, PlotError::InvalidFileStem(_)),
                "{stem:?}: {err}"
            );
        }
        assert!(!dir.0.exists(), "nothing is written for a bad stem");
    }

    #[test]
    fn unwritable_directory_is_an_error() {
        let dir = TestDir::new("file");
        std::fs::create_dir_all(&dir.0).unwrap();
        let file = dir.0.join("not-a-dir");
        std::fs::write(&file, b"x").unwrap();
        let err = training_curves(&updates(10), &file).unwrap_err();
        assert!(matches!(err, PlotError::CreateDir { .. }), "{err}");
    }

    #[test]
    fn moving_average_is_trailing() {
        let pts: Vec<(f64, f64)> = [1.0, 2.0, 3.0, 4.0, 5.0]
            .iter()
            .enumerate()
            .map(|(i, &y)| (i as f64, y))
            .collect();
        let ys: Vec<f64> = moving_average(&pts, 2).iter().map(|p| p.1).collect();
        assert_eq!(ys, [1.0, 1.5, 2.5, 3.5, 4.5]);
        assert_eq!(moving_average(&pts, 1), pts);
        assert_eq!(smoothing_window(0), 1);
        assert_eq!(smoothing_window(1000), 50);
        assert_eq!(smoothing_window(1_000_000), 500);
    }

    #[test]
    fn ranges_are_never_degenerate() {
        assert_eq!(padded_range([]), (0.0, 1.0));
        assert_eq!(padded_range([f64::NAN]), (0.0, 1.0));
        let (lo, hi) = padded_range([3.0, 3.0]);
        assert!(lo < 3.0 && hi > 3.0);
        let (lo, hi) = padded_range([0.0, 10.0, f64::INFINITY]);
        assert!((lo + 0.5).abs() < 1e-12 && (hi - 10.5).abs() < 1e-12);
        assert_eq!(key_range([5.0]), (4.0, 6.0));
    }

    #[test]
    fn values_format_compactly() {
        assert_eq!(format_value(0.0), "0");
        assert_eq!(format_value(3.0), "3");
        assert_eq!(format_value(0.25), "0.25");
        assert_eq!(format_value(12.345), "12.3");
        assert_eq!(format_value(2.5e-5), "2.5e-5");
    }

    /// A test grid's values, blocked cells and marks.
    type TestGrid = (Vec<f64>, Vec<bool>, Vec<(usize, usize)>);

    /// A `n × n` test grid: a wall with a gap (blocked), a blob of belief scaled to `peak`,
    /// a few unscanned (NaN) cells in one corner, and survivors marked on and off the blob.
    fn heat_grid(n: usize, peak: f64, shift: usize) -> TestGrid {
        let (cx, cy) = ((n / 3 + shift) as f64, (n / 4) as f64);
        let mut values = Vec::with_capacity(n * n);
        let mut blocked = Vec::with_capacity(n * n);
        for y in 0..n {
            for x in 0..n {
                let d2 = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2);
                let v = if x + y < 4 {
                    f64::NAN
                } else {
                    peak * (-d2 / 40.0).exp()
                };
                values.push(v);
                blocked.push(x == n / 2 && !(n / 2..n / 2 + 3).contains(&y));
            }
        }
        (
            values,
            blocked,
            vec![(n / 3 + shift, n / 4), (n - 3, n - 5)],
        )
    }

    fn heat_panels<'a>(grids: &'a [TestGrid], n: usize) -> Vec<HeatPanel<'a>> {
        let titles = ["Belief P(survivor)", "Visits", "Shared map"];
        grids
            .iter()
            .zip(titles.iter().cycle())
            .map(|((values, blocked, marks), title)| HeatPanel {
                title: (*title).to_owned(),
                width: n,
                height: n,
                values,
                blocked,
                marks,
            })
            .collect()
    }

    #[test]
    fn heatmap_panels_writes_a_png() {
        let dir = TestDir::new("heat");
        let grids = [
            heat_grid(35, 0.21, 0),
            heat_grid(35, 7.0, 8),
            heat_grid(35, 1.0, 4),
        ];
        let panels = heat_panels(&grids, 35);
        let path = heatmap_panels("Search state at t = 2 h", "heat", &panels, &dir.0).unwrap();
        assert_eq!(path, dir.0.join("heat.png"));
        let layout = HeatLayout::new(&panels);
        assert_eq!(layout.size.0, 3 * HEAT_PANEL_W);
        assert_png(&path, layout.size);
    }

    #[test]
    fn heatmap_cells_are_square_and_do_not_overlap() {
        let dims = [(35, 35), (50, 20), (700, 300)];
        let (values, blocked) = (vec![0.0; 700 * 300], vec![false; 700 * 300]);
        let panels = dims.map(|(w, h)| HeatPanel {
            title: String::new(),
            width: w,
            height: h,
            values: &values[..w * h],
            blocked: &blocked[..w * h],
            marks: &[],
        });
        let layout = HeatLayout::new(&panels);
        for (i, g) in layout.grids.iter().enumerate() {
            let [(x0, y0), (x1, y1)] = g.cell_rect(0, 0);
            assert_eq!(x1 - x0, y1 - y0, "panel {i}: cells are square");
            assert!(x1 > x0);
            // Neighbours share an edge: east is to the right, south (row 1) is below.
            assert_eq!(g.cell_rect(1, 0)[0], (x1, y0));
            assert_eq!(g.cell_rect(0, 1)[0], (x0, y1));
            // The grid fits in its own column.
            let (w, h) = g.size_px();
            let column = i as i32 * HEAT_PANEL_W as i32;
            assert!(g.left >= column && g.left + w as i32 <= column + HEAT_PANEL_W as i32);
            assert!(w <= HEAT_GRID_MAX && h <= HEAT_GRID_MAX);
        }
        assert_eq!(layout.grids[0].size_px(), (350, 350));
        assert_eq!(layout.grids[1].size_px(), (350, 140));
        // Cells narrower than a pixel are not rounded up: the grid still fits.
        assert_eq!(layout.grids[2].size_px(), (HEAT_GRID_MAX, 154));
    }

    /// Draws into memory and reads pixels back: row 0 is at the top, x grows to the right,
    /// each panel on its own scale.
    #[test]
    fn heatmap_draws_north_up_on_each_panels_scale() {
        ensure_font().unwrap();
        // 4 × 3: row 0 at the maximum, (3, 1) at half of it, the rest 0; cell (0, 2) blocked,
        // cell (1, 2) NaN.
        let mut values = vec![0.0; 12];
        values[..4].fill(2.0);
        values[4 + 3] = 1.0;
        values[9] = f64::NAN;
        let mut blocked = vec![false; 12];
        blocked[8] = true;
        let scaled: Vec<f64> = values.iter().map(|v| v * 100.0).collect();
        let panels = [
            HeatPanel {
                title: "a".into(),
                width: 4,
                height: 3,
                values: &values,
                blocked: &blocked,
                marks: &[],
            },
            HeatPanel {
                title: "b".into(),
                width: 4,
                height: 3,
                values: &scaled,
                blocked: &blocked,
                marks: &[],
            },
        ];
        let layout = HeatLayout::new(&panels);
        let (w, h) = layout.size;
        let mut buf = vec![0_u8; (w * h * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            root.fill(&WHITE).unwrap();
            draw_heatmaps(&root, "north up", &panels, &layout).unwrap();
            root.present().unwrap();
        }
        let pixel = |(x, y): (i32, i32)| {
            let i = (y as usize * w as usize + x as usize) * 3;
            RGBColor(buf[i], buf[i + 1], buf[i + 2])
        };
        for g in &layout.grids {
            assert_eq!(pixel(g.center(1, 0)), VIRIDIS[8], "row 0 is the top row");
            assert_eq!(pixel(g.center(1, 1)), VIRIDIS[0]);
            assert_eq!(pixel(g.center(3, 1)), viridis(0.5), "x grows to the right");
            assert_eq!(pixel(g.center(0, 1)), VIRIDIS[0]);
            assert_eq!(pixel(g.center(0, 2)), BLOCKED_COLOR);
            assert_eq!(pixel(g.center(1, 2)), NO_DATA_COLOR);
            // A cell fills its rectangle exactly: its last pixel is its own, the next its
            // neighbour's.
            let [_, (x1, y1)] = g.cell_rect(1, 0);
            assert_eq!(pixel((x1 - 1, y1 - 1)), VIRIDIS[8]);
            assert_eq!(pixel((x1, y1)), VIRIDIS[0]);
        }
    }

    #[test]
    fn heatmap_rejects_malformed_panels() {
        let dir = TestDir::new("heat-bad");
        let (values, blocked) = (vec![0.5; 35 * 35], vec![false; 35 * 35]);
        let panel = |values, blocked, marks| HeatPanel {
            title: "belief".into(),
            width: 35,
            height: 35,
            values,
            blocked,
            marks,
        };
        let cases = [
            panel(&values[1..], &blocked[..], &[][..]),
            panel(&values[..], &blocked[..35], &[]),
            panel(&values[..], &blocked[..], &[(35, 0)]),
            panel(&values[..], &blocked[..], &[(3, 4), (0, 35)]),
            HeatPanel {
                width: usize::MAX,
                height: 2,
                ..panel(&values[..], &blocked[..], &[])
            },
        ];
        for (i, bad) in cases.into_iter().enumerate() {
            let good = panel(&values[..], &blocked[..], &[(34, 34)]);
            let err = heatmap_panels("Beliefs", "heat", &[good, bad], &dir.0).unwrap_err();
            let msg = err.to_string();
            assert!(
                matches!(&err, PlotError::MalformedPanel { index: 1, title, .. } if title == "belief"),
                "case {i}: {msg}"
            );
            assert!(msg.contains("panel 1"), "case {i}: {msg}");
        }
        let err = heatmap_panels(
            "Beliefs",
            "heat",
            &[panel(&values[1..], &blocked[..], &[])],
            &dir.0,
        )
        .unwrap_err();
        assert!(
            err.to_string()
                .contains("`values` has 1224 entries, expected width × height = 35 × 35 = 1225"),
            "{err}"
        );
        for stem in ["", "..", "a/b"] {
            let ok = panel(&values[..], &blocked[..], &[]);
            let err = heatmap_panels("Beliefs", stem, &[ok], &dir.0).unwrap_err();
            assert!(
                matches!(err, PlotError::InvalidFileStem(_)),
                "{stem:?}: {err}"
            );
        }
        assert!(
            !dir.0.exists(),
            "nothing is written for a malformed panel or bad stem"
        );
    }

    #[test]
    fn heatmap_handles_zero_nan_and_empty_input() {
        let dir = TestDir::new("heat-odd");
        let zeros = vec![0.0; 35 * 35];
        let nans = vec![f64::NAN; 35 * 35];
        let mut mixed = vec![-1.0; 35 * 35];
        mixed[0] = f64::INFINITY;
        mixed[1] = f64::NEG_INFINITY;
        let free = vec![false; 35 * 35];
        let all_blocked = vec![true; 35 * 35];
        let panel = |title: &str, values, blocked| HeatPanel {
            title: title.into(),
            width: 35,
            height: 35,
            values,
            blocked,
            marks: &[],
        };
        let panels = [
            panel("all zero", &zeros[..], &free[..]),
            panel("all NaN", &nans[..], &free[..]),
            panel("negative and infinite", &mixed[..], &free[..]),
            panel("all blocked", &zeros[..], &all_blocked[..]),
            HeatPanel {
                width: 0,
                height: 0,
                ..panel("no cells", &[], &[])
            },
        ];
        assert_eq!(panel_max(&panels[0]), Some(0.0));
        assert_eq!(panel_max(&panels[1]), None);
        assert_eq!(panel_max(&panels[2]), Some(-1.0));
        assert_eq!(panel_max(&panels[3]), None);
        for max in [Some(0.0), None, Some(-1.0), Some(f64::MIN_POSITIVE)] {
            let top = scale_top(max);
            assert!(top > 0.0 && top.is_finite());
            assert_eq!(cell_color(0.0, false, top), VIRIDIS[0]);
        }
        let path = heatmap_panels("Odd grids", "odd", &panels, &dir.0).unwrap();
        assert_png(&path, HeatLayout::new(&panels).size);
        let path = heatmap_panels("Odd grids", "empty", &[], &dir.0).unwrap();
        assert_png(&path, HEAT_EMPTY_SIZE);
    }

    #[test]
    fn viridis_runs_dark_purple_to_yellow() {
        assert_eq!(viridis(0.0), VIRIDIS[0]);
        assert_eq!(viridis(1.0), VIRIDIS[8]);
        assert_eq!(viridis(0.5), VIRIDIS[4]);
        assert_eq!(viridis(-3.0), VIRIDIS[0]);
        assert_eq!(viridis(7.0), VIRIDIS[8]);
        assert_eq!(viridis(f64::NAN), VIRIDIS[0]);
        // Lightness grows along the map (a sequential scale).
        let luma =
            |c: RGBColor| 0.299 * f64::from(c.0) + 0.587 * f64::from(c.1) + 0.114 * f64::from(c.2);
        let ls: Vec<f64> = (0..=20)
            .map(|k| luma(viridis(f64::from(k) / 20.0)))
            .collect();
        assert!(ls.windows(2).all(|w| w[1] > w[0]), "{ls:?}");
    }
}
