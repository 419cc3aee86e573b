//! The charts' tests: files written, empty input, malformed panels, formatting helpers.

use plotters::prelude::*;
use std::path::{Path, PathBuf};

use super::bars::*;
use super::canvas::*;
use super::curves::*;
use super::heatmap::*;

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
                survivors_found: ((p + jitter).clamp(0.0, 1.0) * f64::from(total)).round() as u32,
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
