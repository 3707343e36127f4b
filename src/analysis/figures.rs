//! SVG time-series figures (plotters), shaped like the paper's Figures 8-11: stacked panels
//! sharing the time axis, several series per panel, a legend, axis labels with units.
//!
//! Two entry points:
//! - [`time_series_svg`]: any stack of [`Panel`]s of [`Series`].
//! - [`tracking_svg`]: the paper's layout for one or more runs of a profile: depth against the
//!   desired trajectory, tracking error, and thrust u.
//!
//! ```no_run
//! use depthpilot::analysis::figures::{time_series_svg, Panel, Series};
//! let t = [0.0, 1.0, 2.0];
//! let panel = Panel::new("Depth", "depth [m]")
//!     .with(Series::new("desired", &t, &[1.0, 1.0, 1.0]).dashed())
//!     .with(Series::new("actual", &t, &[0.9, 1.0, 1.02]));
//! time_series_svg(std::path::Path::new("fig.svg"), "Example", &[panel]).unwrap();
//! ```
//!
//! Non-finite samples are skipped (a series may have gaps). Depth panels are drawn with depth
//! increasing downwards when [`Panel::inverted`] is set, as depth plots usually are.

use std::path::Path;

use plotters::prelude::*;

/// Why a figure could not be written.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    /// Nothing to draw (no panel, or no finite sample at all).
    #[error("figure {path}: nothing to draw")]
    Empty {
        /// Target file.
        path: String,
    },
    /// The drawing backend failed (e.g. the file could not be written).
    #[error("could not draw {path}: {message}")]
    Draw {
        /// Target file.
        path: String,
        /// Backend message.
        message: String,
    },
}

/// The palette series are coloured from, in order (black is kept for dashed references).
pub const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

/// One line: (t, y) samples, a legend label, a style.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Samples (x = time [s]).
    pub points: Vec<(f64, f64)>,
    /// Dashed line (e.g. a reference).
    pub dashed: bool,
    /// Colour; None = the next palette colour of its panel (black if dashed).
    pub colour: Option<RGBColor>,
}

impl Series {
    /// A series from equally long `t` and `y` (extra samples of the longer one are ignored).
    pub fn new(label: &str, t: &[f64], y: &[f64]) -> Series {
        Series {
            label: label.to_string(),
            points: t.iter().copied().zip(y.iter().copied()).collect(),
            dashed: false,
            colour: None,
        }
    }

    /// Drawn dashed (and black unless coloured).
    pub fn dashed(mut self) -> Series {
        self.dashed = true;
        self
    }

    /// With a fixed colour.
    pub fn colour(mut self, colour: RGBColor) -> Series {
        self.colour = Some(colour);
        self
    }
}

/// One panel: a title, a y-axis label (with units), its series.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    /// Panel title.
    pub title: String,
    /// Y-axis label, with units, e.g. "depth [m]".
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
    /// Y axis grows downwards (depth).
    pub inverted: bool,
}

impl Panel {
    /// An empty panel.
    pub fn new(title: &str, y_label: &str) -> Panel {
        Panel {
            title: title.to_string(),
            y_label: y_label.to_string(),
            series: Vec::new(),
            inverted: false,
        }
    }

    /// Adds a series.
    pub fn with(mut self, series: Series) -> Panel {
        self.series.push(series);
        self
    }

    /// Y axis grows downwards.
    pub fn inverted(mut self) -> Panel {
        self.inverted = true;
        self
    }
}

/// Pixels per panel (height) and figure width.
const PANEL_HEIGHT: u32 = 300;
const WIDTH: u32 = 960;

fn finite(points: &[(f64, f64)]) -> impl Iterator<Item = (f64, f64)> + Clone + '_ {
    points
        .iter()
        .copied()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
}

/// (min, max) of the finite values, padded so a flat line is still visible.
fn range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if !lo.is_finite() || !hi.is_finite() {
        return None;
    }
    let pad = ((hi - lo) * 0.05).max(1e-3 * hi.abs().max(1.0));
    Some((lo - pad, hi + pad))
}

/// Draws `panels` stacked top to bottom, sharing the time axis "time [s]", into an SVG file.
pub fn time_series_svg(path: &Path, title: &str, panels: &[Panel]) -> Result<(), FigureError> {
    let name = path.display().to_string();
    let err = |e: &dyn std::fmt::Display| FigureError::Draw {
        path: name.clone(),
        message: e.to_string(),
    };
    let all_x = || {
        panels
            .iter()
            .flat_map(|p| p.series.iter())
            .flat_map(|s| finite(&s.points).map(|(x, _)| x))
    };
    let Some((x0, x1)) = range(all_x()) else {
        return Err(FigureError::Empty { path: name });
    };
    let x0 = x0.max(all_x().fold(f64::INFINITY, f64::min));
    let x1 = x1
        .min(all_x().fold(f64::NEG_INFINITY, f64::max))
        .max(x0 + 1e-6);
    let height = 40 + PANEL_HEIGHT * panels.len() as u32;
    let root = SVGBackend::new(path, (WIDTH, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root
        .titled(title, ("sans-serif", 18))
        .map_err(|e| err(&e))?;
    let areas = root.split_evenly((panels.len(), 1));
    for (panel, area) in panels.iter().zip(areas.iter()) {
        let (y0, y1) = range(
            panel
                .series
                .iter()
                .flat_map(|s| finite(&s.points).map(|(_, y)| y)),
        )
        .unwrap_or((-1.0, 1.0));
        let y_range = if panel.inverted { y1..y0 } else { y0..y1 };
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, ("sans-serif", 14))
            .margin(8)
            .x_label_area_size(34)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, y_range)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("time [s]")
            .y_desc(&panel.y_label)
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| err(&e))?;
        let mut next_colour = 0usize;
        for series in &panel.series {
            let colour = series.colour.unwrap_or_else(|| {
                if series.dashed {
                    BLACK
                } else {
                    let c = PALETTE[next_colour % PALETTE.len()];
                    next_colour += 1;
                    c
                }
            });
            let style = ShapeStyle::from(colour).stroke_width(if series.dashed { 1 } else { 2 });
            let drawn = if series.dashed {
                chart.draw_series(DashedLineSeries::new(finite(&series.points), 6, 4, style))
            } else {
                chart.draw_series(LineSeries::new(finite(&series.points), style))
            };
            drawn
                .map_err(|e| err(&e))?
                .label(&series.label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                });
        }
        if !panel.series.is_empty() {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.85))
                .border_style(RGBColor(180, 180, 180))
                .label_font(("sans-serif", 12))
                .draw()
                .map_err(|e| err(&e))?;
        }
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// One run in a [`tracking_svg`] figure.
#[derive(Debug, Clone, Copy)]
pub struct TrackingRun<'a> {
    /// Legend label, e.g. "N = 30".
    pub label: &'a str,
    /// Sample times [s].
    pub t: &'a [f64],
    /// Depth [m].
    pub depth: &'a [f64],
    /// Desired depth z_d at the same samples [m] (for the error panel).
    pub desired: &'a [f64],
    /// Thrust u [N, + down].
    pub u: &'a [f64],
}

/// The paper's figure layout (Figs 8-11): depth of every run against the desired trajectory
/// (dashed, taken from the first run), the error `depth - z_d` of each run, and the thrust u.
pub fn tracking_svg(path: &Path, title: &str, runs: &[TrackingRun<'_>]) -> Result<(), FigureError> {
    let Some(first) = runs.first() else {
        return Err(FigureError::Empty {
            path: path.display().to_string(),
        });
    };
    let mut depth = Panel::new("Depth against the desired trajectory", "depth [m]")
        .inverted()
        .with(Series::new("desired z_d", first.t, first.desired).dashed());
    let mut error = Panel::new("Tracking error", "depth - z_d [m]");
    let mut thrust = Panel::new("Net vertical thrust", "u [N, + down]");
    for (i, run) in runs.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let e: Vec<f64> = run
            .depth
            .iter()
            .zip(run.desired)
            .map(|(z, d)| z - d)
            .collect();
        depth = depth.with(Series::new(run.label, run.t, run.depth).colour(colour));
        error = error.with(Series::new(run.label, run.t, &e).colour(colour));
        thrust = thrust.with(Series::new(run.label, run.t, run.u).colour(colour));
    }
    time_series_svg(path, title, &[depth, error, thrust])
}
