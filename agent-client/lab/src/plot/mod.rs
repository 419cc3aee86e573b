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
//!
//! # Files
//!
//! - [`canvas`]: the font, palette, render and formatting every chart shares.
//! - [`curves`], [`bars`], [`heatmap`]: one file per kind of chart.

pub mod bars;
pub mod canvas;
pub mod curves;
pub mod heatmap;

#[cfg(test)]
mod tests;

pub use bars::{Bar, comparison_bars};
pub use canvas::{PlotError, smoothing_window};
pub use curves::{EpisodeRow, UpdateRow, episode_curves, training_curves};
pub use heatmap::{HeatPanel, heatmap_panels};
