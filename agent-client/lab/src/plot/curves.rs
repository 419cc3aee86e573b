//! Line charts over training: [`training_curves`] (loss, TD error, gradient norm; Fig. 2) and
//! [`episode_curves`] (survivors found and coverage per episode; Fig. 3).

use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

use super::canvas::{
    AXIS_DESC_SIZE, EPISODE_SIZE, LABEL_SIZE, LEGEND_SIZE, PANEL_TITLE_SIZE, PlotError, TITLE_SIZE,
    TRAINING_SIZE, centered, draw_message, format_key, format_tick, key_range, markers,
    moving_average, padded_range, palette, prepare_dir, render, smoothing_window, text,
};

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

/// One panel of raw points (thin, pale) under their moving average (bold), with a legend.
pub(super) fn draw_curve_panel<DB: DrawingBackend>(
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
pub(super) fn finite_points<T>(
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

pub(super) fn draw_episodes<DB: DrawingBackend>(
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
