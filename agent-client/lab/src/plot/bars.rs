//! [`comparison_bars`]: grouped bars with 95% confidence intervals, one group per scenario and
//! one bar per policy (Fig. 4).

use plotters::coord::Shift;
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::ops::Range;
use std::path::{Path, PathBuf};

use super::canvas::{
    AXIS_DESC_SIZE, BARS_SIZE, LABEL_SIZE, LEGEND_SIZE, PlotError, TITLE_SIZE, centered,
    draw_message, format_tick, format_value, palette, prepare_dir, render, text, valid_stem,
};

/// One bar of a comparison chart: a policy's mean on a scenario and the half-width of its 95%
/// confidence interval.
#[derive(Debug, Clone, PartialEq)]
pub struct Bar {
    pub scenario: String,
    pub policy: String,
    pub mean: f64,
    pub ci95: f64,
}

/// An x axis of `n` categories centred on 0, 1, ..., n-1, with one tick (and label) at each
/// centre and none in between.
pub(super) struct CategoryAxis(usize);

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
pub(super) fn first_seen<'a>(names: impl IntoIterator<Item = &'a str>) -> Vec<&'a str> {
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

pub(super) fn draw_bars<DB: DrawingBackend>(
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
pub(super) fn draw_legend<DB: DrawingBackend>(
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
