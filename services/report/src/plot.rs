//! The report's SVG plots (plotters, SVG backend: no fonts, deterministic text).
//!
//! Each plot is drawn into a string; the caller writes it. Series are drawn so that a
//! reader of the SVG can find them again: a target's used frames are `<polyline>`s in the
//! target's colour (split where the target was not tracked for more than [`GAP_S`]), one
//! point per frame; rejected frames are filled red `<polygon>` triangles, one per frame;
//! legends use rectangles only. Values beyond a panel's range are drawn at its edge.

use boresight_engine::calibrate::LedgerEntry;
use boresight_engine::rotation::{azimuth_elevation, wrap_pi};
use boresight_schemas::VehicleId;
use boresight_schemas::fate::{FrameFate, FrameReject};
use nalgebra::{Rotation3, Vector3};
use plotters::coord::Shift;
use plotters::drawing::DrawingAreaErrorKind;
use plotters::prelude::*;

use crate::convergence::PrefixSolution;

/// A drawing error of the SVG backend.
pub type DrawError = DrawingAreaErrorKind<std::io::Error>;

/// A target's frames more than this far apart, s, are drawn as separate lines.
pub const GAP_S: f64 = 1.0;

/// Size of every plot, px.
const SIZE: (u32, u32) = (1000, 460);

/// The colour of rejected frames.
pub const REJECTED: RGBColor = RGBColor(220, 0, 0);

/// Target colours, in the order of the targets' names (never red: rejected; never black:
/// axes and reference lines).
const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
    RGBColor(140, 86, 75),
];

/// The colour of the `index`-th target by name.
pub fn target_colour(index: usize) -> RGBColor {
    PALETTE[index % PALETTE.len()]
}

/// Yaw, pitch, roll colours of the convergence plot.
const AXIS_COLOURS: [RGBColor; 3] = [
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
];

/// A residual component.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Component {
    /// Azimuth in the pod frame.
    Azimuth,
    /// Elevation in the pod frame.
    Elevation,
}

impl Component {
    fn name(self) -> &'static str {
        match self {
            Self::Azimuth => "azimuth",
            Self::Elevation => "elevation",
        }
    }
}

/// Measured minus calibrated direction of `obs`'s line of sight, pod frame, degrees.
pub fn residual_deg(
    observation: &boresight_engine::observation::Observation,
    pod_from_body: &Rotation3<f64>,
    component: Component,
) -> f64 {
    let (az_pred, el_pred) = azimuth_elevation(&(pod_from_body * observation.l_body));
    let (az_meas, el_meas) = azimuth_elevation(&observation.p_pod);
    match component {
        Component::Azimuth => wrap_pi(az_meas - az_pred).to_degrees(),
        Component::Elevation => (el_meas - el_pred).to_degrees(),
    }
}

/// Azimuth and elevation of a body-frame direction, degrees.
pub fn body_az_el_deg(l_body: &Vector3<f64>) -> (f64, f64) {
    let (az, el) = azimuth_elevation(l_body);
    (az.to_degrees(), el.to_degrees())
}

fn svg(
    draw: impl FnOnce(&DrawingArea<SVGBackend<'_>, Shift>) -> Result<(), DrawError>,
) -> Result<String, DrawError> {
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, SIZE).into_drawing_area();
        root.fill(&WHITE)?;
        draw(&root)?;
        root.present()?;
    }
    Ok(without_negative_zero(&out))
}

/// The SVG with every tick label that reads as a negative zero (`-0`, `-0.0`, `-0.00`:
/// a tick a rounding error below zero) written as zero.
fn without_negative_zero(svg: &str) -> String {
    let mut out = String::with_capacity(svg.len());
    let mut rest = svg;
    while let Some(at) = rest.find('>') {
        let (head, tail) = rest.split_at(at + 1);
        out.push_str(head);
        let text_end = tail.find('<').unwrap_or(tail.len());
        let text = &tail[..text_end];
        let label = text.trim();
        let negative_zero = label.strip_prefix("-0").is_some_and(|r| {
            r.is_empty()
                || r.strip_prefix('.')
                    .is_some_and(|z| z.bytes().all(|b| b == b'0'))
        });
        if negative_zero {
            out.push_str(&text.replacen("-0", "0", 1));
        } else {
            out.push_str(text);
        }
        rest = &tail[text_end..];
    }
    out.push_str(rest);
    out
}

/// Splits a target's points into runs without gaps longer than [`GAP_S`] (and, for
/// azimuths, without a wrap across ±180°: `max_step`).
fn runs(points: &[(f64, f64, f64)], max_step: f64) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut last: Option<(f64, f64)> = None;
    for &(t, x, y) in points {
        let split = last.is_none_or(|(lt, lx)| t - lt > GAP_S || (x - lx).abs() > max_step);
        if split {
            out.push(Vec::new());
        }
        if let Some(run) = out.last_mut() {
            run.push((x, y));
        }
        last = Some((t, x));
    }
    out
}

fn clamp(v: f64, range: (f64, f64)) -> f64 {
    v.max(range.0).min(range.1)
}

/// The residual plot of one component: per target over time, rejected frames marked.
pub fn residuals(
    vehicle: &VehicleId,
    frames: &[LedgerEntry],
    targets: &[VehicleId],
    pod_from_body: &Rotation3<f64>,
    first_ns: u64,
    component: Component,
) -> Result<String, DrawError> {
    let t_s = |f: &LedgerEntry| f.stamp_ns.saturating_sub(first_ns) as f64 * 1e-9;
    let res = |f: &LedgerEntry| {
        f.observation
            .as_ref()
            .map(|o| residual_deg(o, pod_from_body, component))
    };
    let used_max = frames
        .iter()
        .filter(|f| f.fate.is_used())
        .filter_map(res)
        .fold(0.0f64, |m, r| m.max(r.abs()));
    // Headroom above the data for the legend.
    let half = (used_max * 1.6).max(1e-3);
    let y = (-half, half);
    let t_max = frames.iter().map(t_s).fold(0.0f64, f64::max).max(1e-3);
    svg(|root| {
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!(
                    "{vehicle}: {} residual (measured − calibrated) per frame",
                    component.name()
                ),
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..t_max, y.0..y.1)?;
        chart
            .configure_mesh()
            .x_desc("time since the first frame, s")
            .y_desc(format!("{} residual, °", component.name()))
            .draw()?;
        // Off-scale frames sit just inside the edges, clear of the caption above.
        let inside = (0.97 * y.0, 0.97 * y.1);
        for (i, target) in targets.iter().enumerate() {
            let colour = target_colour(i);
            // Each axis of this plot is one coordinate: the time is the run key.
            let points: Vec<(f64, f64, f64)> = frames
                .iter()
                .filter(|f| &f.target == target && f.fate.is_used())
                .filter_map(|f| res(f).map(|r| (t_s(f), t_s(f), r)))
                .collect();
            // A suspect target's frames are all left out: its own thin line shows how far
            // off they are.
            let suspect: Vec<(f64, f64, f64)> = frames
                .iter()
                .filter(|f| {
                    &f.target == target && f.fate == FrameFate::Rejected(FrameReject::SuspectTarget)
                })
                .filter_map(|f| res(f).map(|r| (t_s(f), t_s(f), clamp(r, inside))))
                .collect();
            let left_out = suspect.len();
            for (k, run) in runs(&suspect, f64::INFINITY).into_iter().enumerate() {
                let drawn =
                    chart.draw_series(LineSeries::new(run, colour.mix(0.5).stroke_width(1)))?;
                if k == 0 {
                    drawn
                        .label(format!("{target}: suspect, {left_out} frames left out"))
                        .legend(move |(x, y)| {
                            Rectangle::new([(x, y - 1), (x + 14, y + 1)], colour.mix(0.5).filled())
                        });
                }
            }
            let n = points.len();
            for (k, run) in runs(&points, f64::INFINITY).into_iter().enumerate() {
                let drawn = chart.draw_series(LineSeries::new(run, colour.stroke_width(1)))?;
                if k == 0 {
                    drawn
                        .label(format!("{target}: {n} frames used"))
                        .legend(move |(x, y)| {
                            Rectangle::new([(x, y - 4), (x + 14, y + 4)], colour.filled())
                        });
                }
            }
        }
        let rejected: Vec<(f64, f64)> = frames
            .iter()
            .filter(|f| !f.fate.is_used())
            .map(|f| (t_s(f), res(f).map_or(inside.0, |r| clamp(r, inside))))
            .collect();
        if !rejected.is_empty() {
            let n = rejected.len();
            chart
                .draw_series(
                    rejected
                        .into_iter()
                        .map(|p| TriangleMarker::new(p, 4, REJECTED.filled())),
                )?
                .label(format!(
                    "rejected: {n} frames (off the scale: on its edges; without an \
                     observation: on the lower edge)"
                ))
                .legend(|(x, y)| Rectangle::new([(x, y - 4), (x + 14, y + 4)], REJECTED.filled()));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
        Ok(())
    })
}

/// Yaw, pitch and roll with ±1σ, and the three σ on a log scale, over the prefix cuts.
pub fn convergence(vehicle: &VehicleId, points: &[PrefixSolution]) -> Result<String, DrawError> {
    let t_max = points
        .iter()
        .map(|p| p.t_s)
        .fold(0.0f64, f64::max)
        .max(1e-3);
    let names = ["yaw", "pitch", "roll"];
    svg(|root| {
        let root = root.titled(
            &format!("{vehicle}: the calibration of the log cut at each instant"),
            ("sans-serif", 18),
        )?;
        let panels = root.split_evenly((2, 2));
        let Some(last) = points.last() else {
            return Ok(());
        };
        for (axis, panel) in panels.iter().take(3).enumerate() {
            let colour = AXIS_COLOURS[axis];
            let final_deg = last.euler_rad[axis].to_degrees();
            let final_sigma_deg = last.sigma_rad[axis].to_degrees();
            // Wide enough for the final ±4σ and for the second half's wander.
            let wander = points
                .iter()
                .filter(|p| p.t_s >= t_max / 2.0)
                .map(|p| (p.euler_rad[axis].to_degrees() - final_deg).abs())
                .fold(0.0f64, f64::max);
            let half = (4.0 * final_sigma_deg).max(wander * 1.2).max(1e-3);
            let y = (final_deg - half, final_deg + half);
            let mut chart = ChartBuilder::on(panel)
                .caption(
                    format!(
                        "{} (final {:.4}° ± {:.4}°)",
                        names[axis], final_deg, final_sigma_deg
                    ),
                    ("sans-serif", 14),
                )
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(60)
                .build_cartesian_2d(0.0..t_max, y.0..y.1)?;
            chart
                .configure_mesh()
                .x_desc("data up to, s")
                .y_desc("°")
                .draw()?;
            let at = |sign: f64| {
                points
                    .iter()
                    .map(|p| {
                        let v = (p.euler_rad[axis] + sign * p.sigma_rad[axis]).to_degrees();
                        (p.t_s, clamp(v, y))
                    })
                    .collect::<Vec<_>>()
            };
            chart.draw_series(LineSeries::new(
                [(0.0, final_deg), (t_max, final_deg)],
                BLACK.mix(0.5).stroke_width(1),
            ))?;
            chart.draw_series(LineSeries::new(at(1.0), colour.mix(0.45).stroke_width(1)))?;
            chart.draw_series(LineSeries::new(at(-1.0), colour.mix(0.45).stroke_width(1)))?;
            chart.draw_series(LineSeries::new(at(0.0), colour.stroke_width(2)))?;
        }
        let sigma_deg = |p: &PrefixSolution, axis: usize| p.sigma_rad[axis].to_degrees();
        let (lo, hi) = points
            .iter()
            .flat_map(|p| (0..3).map(move |a| sigma_deg(p, a)))
            .filter(|s| s.is_finite() && *s > 0.0)
            .fold((f64::INFINITY, 0.0f64), |(lo, hi), s| {
                (lo.min(s), hi.max(s))
            });
        let (lo, hi) = if lo.is_finite() {
            (lo / 1.3, hi * 1.3)
        } else {
            (1e-4, 1.0)
        };
        let mut chart = ChartBuilder::on(&panels[3])
            .caption("1σ of yaw, pitch, roll", ("sans-serif", 14))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_max, (lo..hi).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("data up to, s")
            .y_desc("1σ, °")
            .draw()?;
        for (axis, name) in names.iter().enumerate() {
            let colour = AXIS_COLOURS[axis];
            chart
                .draw_series(LineSeries::new(
                    points
                        .iter()
                        .map(|p| (p.t_s, clamp(sigma_deg(p, axis), (lo, hi)))),
                    colour.stroke_width(2),
                ))?
                .label(*name)
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 4), (x + 14, y + 4)], colour.filled())
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
        Ok(())
    })
}

/// The body-frame lines of sight (azimuth, elevation) per target, rejected frames marked,
/// and the axis held at the prior, if any.
pub fn lines_of_sight(
    vehicle: &VehicleId,
    frames: &[LedgerEntry],
    targets: &[VehicleId],
    held_axis_body: Option<&Vector3<f64>>,
    spread_deg: f64,
    min_spread_deg: f64,
    first_ns: u64,
) -> Result<String, DrawError> {
    let t_s = |f: &LedgerEntry| f.stamp_ns.saturating_sub(first_ns) as f64 * 1e-9;
    let seen: Vec<(&LedgerEntry, (f64, f64))> = frames
        .iter()
        .filter_map(|f| f.observation.map(|o| (f, body_az_el_deg(&o.l_body))))
        .collect();
    // The held axis, the sign that points along the lines of sight (a rotation about −a
    // is one about a).
    let mean_los: Vector3<f64> = seen
        .iter()
        .filter_map(|(f, _)| f.observation.map(|o| o.l_body))
        .sum();
    let held = held_axis_body.map(|a| {
        let a = if a.dot(&mean_los) < 0.0 { -a } else { *a };
        body_az_el_deg(&a)
    });
    let mut x = (f64::INFINITY, f64::NEG_INFINITY);
    let mut y = (f64::INFINITY, f64::NEG_INFINITY);
    for (az, el) in seen.iter().map(|(_, p)| *p).chain(held) {
        x = (x.0.min(az), x.1.max(az));
        y = (y.0.min(el), y.1.max(el));
    }
    let pad = |r: (f64, f64)| {
        if !r.0.is_finite() {
            return (-1.0, 1.0);
        }
        let d = ((r.1 - r.0) * 0.08).max(0.5);
        (r.0 - d, r.1 + d)
    };
    let (x, y) = (pad(x), pad(y));
    svg(|root| {
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!(
                    "{vehicle}: lines of sight in the body frame (spread {spread_deg:.2}°, \
                     {min_spread_deg:.2}° needed for all three axes)"
                ),
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(x.0..x.1, y.0..y.1)?;
        chart
            .configure_mesh()
            .x_desc("body azimuth (right of the nose), °")
            .y_desc("body elevation (above the body's x–y plane), °")
            .draw()?;
        for (i, target) in targets.iter().enumerate() {
            let colour = target_colour(i);
            let points: Vec<(f64, f64, f64)> = seen
                .iter()
                .filter(|(f, _)| &f.target == target && f.fate.is_used())
                .map(|(f, (az, el))| (t_s(f), *az, *el))
                .collect();
            let n = points.len();
            for (k, run) in runs(&points, 90.0).into_iter().enumerate() {
                let drawn = chart.draw_series(LineSeries::new(run, colour.stroke_width(2)))?;
                if k == 0 {
                    drawn
                        .label(format!("{target}: {n} frames used"))
                        .legend(move |(x, y)| {
                            Rectangle::new([(x, y - 4), (x + 14, y + 4)], colour.filled())
                        });
                }
            }
        }
        let rejected: Vec<(f64, f64)> = seen
            .iter()
            .filter(|(f, _)| !f.fate.is_used())
            .map(|(_, p)| *p)
            .collect();
        if !rejected.is_empty() {
            let n = rejected.len();
            chart
                .draw_series(
                    rejected
                        .into_iter()
                        .map(|p| TriangleMarker::new(p, 4, REJECTED.filled())),
                )?
                .label(format!("rejected with an observation: {n} frames"))
                .legend(|(x, y)| Rectangle::new([(x, y - 4), (x + 14, y + 4)], REJECTED.filled()));
        }
        if let Some(p) = held {
            // The label beside the cross, in pixels from it.
            chart.draw_series([EmptyElement::at(p)
                + Cross::new((0, 0), 10, BLACK.stroke_width(3))
                + Text::new(
                    "axis held at the prior",
                    (14, -22),
                    ("sans-serif", 14).into_font().color(&BLACK),
                )])?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_negative_zero_tick_reads_as_zero_and_nothing_else_changes() {
        let svg = "<text x=\"1\">\n-0.0\n</text><text>-0.05</text><text>-0</text>\
                   <text>-0.000</text><text>-10.0</text><text>a -0.0 b</text>";
        assert_eq!(
            without_negative_zero(svg),
            "<text x=\"1\">\n0.0\n</text><text>-0.05</text><text>0</text>\
             <text>0.000</text><text>-10.0</text><text>a -0.0 b</text>"
        );
    }
}
