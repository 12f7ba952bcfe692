//! Minimal SVG charts (plotters, SVG backend: no fonts needed).

use std::path::Path;

use plotters::prelude::*;

use crate::ExperimentError;

/// How a series is drawn.
#[derive(Clone, Copy, Debug)]
pub enum Style {
    /// Joined points.
    Line,
    /// Dots.
    Points,
}

/// One named series.
pub struct Series {
    /// Legend label.
    pub name: String,
    /// Colour index (0 red, 1 green, 2 blue, 3 black).
    pub colour: usize,
    /// The points.
    pub points: Vec<(f64, f64)>,
    /// Drawing style.
    pub style: Style,
}

fn colour(i: usize) -> RGBColor {
    [RED, GREEN, BLUE, BLACK, MAGENTA][i % 5]
}

fn bounds(series: &[Series]) -> ((f64, f64), (f64, f64)) {
    let mut x = (f64::INFINITY, f64::NEG_INFINITY);
    let mut y = (f64::INFINITY, f64::NEG_INFINITY);
    for s in series {
        for (a, b) in &s.points {
            if a.is_finite() && b.is_finite() {
                x = (x.0.min(*a), x.1.max(*a));
                y = (y.0.min(*b), y.1.max(*b));
            }
        }
    }
    let pad = |r: (f64, f64)| {
        if !r.0.is_finite() {
            return (0.0, 1.0);
        }
        let d = (r.1 - r.0).max(1e-9) * 0.05;
        (r.0 - d, r.1 + d)
    };
    (pad(x), pad(y))
}

/// Writes one chart to `path`.
pub fn chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<(), ExperimentError> {
    let err = |e: String| ExperimentError::Plot(format!("{}: {e}", path.display()));
    let root = SVGBackend::new(path, (900, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let ((x0, x1), (y0, y1)) = bounds(series);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| err(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .draw()
        .map_err(|e| err(e.to_string()))?;
    for s in series {
        let c = colour(s.colour);
        let drawn = match s.style {
            Style::Line => {
                chart.draw_series(LineSeries::new(s.points.iter().copied(), c.stroke_width(1)))
            }
            Style::Points => {
                chart.draw_series(s.points.iter().map(|p| Circle::new(*p, 2, c.filled())))
            }
        };
        drawn
            .map_err(|e| err(e.to_string()))?
            .label(s.name.clone())
            .legend(move |(x, y)| Rectangle::new([(x, y - 4), (x + 14, y + 4)], c.filled()));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))?;
    Ok(())
}
