//! SVG figures (plotters). Kept outside `control/`, which stays free of I/O.
//!
//! - [`stability_svg`]: closed-loop eigenvalues against the unit circle for a sweep of alpha, like
//!   the paper's Figure 2.

use std::path::Path;

use plotters::prelude::*;

use crate::control::stability::StabilityPoint;

/// Why a figure could not be written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The drawing backend failed (e.g. the file could not be written).
    #[error("could not draw {path}: {message}")]
    Draw {
        /// Target file.
        path: String,
        /// Backend message.
        message: String,
    },
}

/// Colour for alpha in [0, 1]: blue (0, fast) to red (1, calm).
fn alpha_colour(alpha: f64) -> RGBColor {
    let t = alpha.clamp(0.0, 1.0);
    RGBColor((40.0 + 200.0 * t) as u8, 60, (240.0 - 200.0 * t) as u8)
}

/// Draws the eigenvalues of the full closed loop (filled dots) and of the paper's eq. 13 matrix
/// (hollow circles) for every point, coloured by alpha, with the unit circle, into an SVG file.
pub fn stability_svg(points: &[StabilityPoint], path: &Path) -> Result<(), PlotError> {
    let err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let root = SVGBackend::new(path, (720, 720)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Closed-loop eigenvalues vs alpha (dots: full loop, circles: paper eq. 13; blue alpha=0, red alpha=1)",
            ("sans-serif", 14),
        )
        .margin(16)
        .x_label_area_size(36)
        .y_label_area_size(44)
        .build_cartesian_2d(-1.2f64..1.2f64, -1.2f64..1.2f64)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("Re")
        .y_desc("Im")
        .draw()
        .map_err(|e| err(&e))?;
    let circle: Vec<(f64, f64)> = (0..=360)
        .map(|i| {
            let t = (i as f64).to_radians();
            (t.cos(), t.sin())
        })
        .collect();
    chart
        .draw_series(LineSeries::new(circle, BLACK.stroke_width(1)))
        .map_err(|e| err(&e))?;
    for p in points {
        let colour = alpha_colour(p.alpha);
        chart
            .draw_series(
                p.closed_loop
                    .iter()
                    .map(|c| Circle::new((c.re, c.im), 4, colour.filled())),
            )
            .map_err(|e| err(&e))?;
        chart
            .draw_series(
                p.paper
                    .iter()
                    .map(|c| Circle::new((c.re, c.im), 6, colour.stroke_width(1))),
            )
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
