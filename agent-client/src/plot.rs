//! PNG charts of training curves and policy comparisons.
//!
//! Plain data in, PNG files out: the callers (training and evaluation tools) turn their logs
//! into [`UpdateRow`], [`EpisodeRow`] and [`Bar`] values, and each function here writes one
//! chart into a directory (created if missing) and returns the file's path.
//!
//! - [`training_curves`]: loss, TD error and gradient norm over update steps (the paper's Fig. 2).
//! - [`episode_curves`]: survivors found and coverage ratio per episode (Fig. 3).
//! - [`comparison_bars`]: grouped bars with 95% confidence intervals, one group per scenario and
//!   one bar per policy (Fig. 4); called once per metric.
//!
//! # Conventions
//!
//! - **Empty input is not an error**: a function given no rows (or no finite values) still
//!   writes its file, a chart with its title and the words "no data", so a pipeline always finds
//!   the files it expects. Errors are reserved for what the caller can fix (an unwritable
//!   directory, a bad file stem).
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
    /// The file stem given to [`comparison_bars`] is not a plain file name.
    #[error(
        "invalid chart file stem {0:?}: use a non-empty name of ASCII letters, digits, '_', '-' or '.'"
    )]
    InvalidFileStem(String),
    /// The embedded font could not be parsed (a corrupt build).
    #[error("the embedded chart font could not be loaded")]
    Font,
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
}
