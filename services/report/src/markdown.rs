//! `report.md`: the result table, the frames' fate, the plots and a reading in plain words.
//! Degrees at this edge, printed as `calibrate` prints them (4 decimals for angles).

use std::collections::BTreeMap;
use std::fmt::Write;

use boresight_engine::calibrate::LedgerEntry;
use boresight_engine::diagnose::OffsetStream;
use boresight_schemas::VehicleId;
use boresight_schemas::fate::{Count, FrameReject};

use crate::Inputs;
use crate::convergence::PrefixSolution;
use crate::files;
use crate::plot::{Component, residual_deg};

/// A prefix estimate further than this many of its own σ from the final one means the
/// answer was still moving.
const SETTLED_SIGMAS: f64 = 3.0;

fn stream_text(stream: OffsetStream) -> &'static str {
    match stream {
        OffsetStream::Tracker => "tracker",
        OffsetStream::Attitude => "attitude",
    }
}

/// Per target: frames used, rejected, and the mean signed residuals of the used ones, °.
struct TargetRow {
    used: usize,
    rejected: usize,
    mean_deg: [f64; 2],
}

fn target_rows(
    inputs: &Inputs<'_>,
    frames: &[LedgerEntry],
    targets: &[VehicleId],
) -> BTreeMap<VehicleId, TargetRow> {
    let rotation = inputs.report.optimal.pod_from_body.to_rotation_matrix();
    targets
        .iter()
        .map(|t| {
            let mine = || frames.iter().filter(move |f| &f.target == t);
            let used: Vec<_> = mine()
                .filter(|f| f.fate.is_used())
                .filter_map(|f| f.observation)
                .collect();
            let mean = |c| {
                used.iter()
                    .map(|o| residual_deg(o, &rotation, c))
                    .sum::<f64>()
                    / used.len().max(1) as f64
            };
            let row = TargetRow {
                used: used.len(),
                rejected: mine().filter(|f| !f.fate.is_used()).count(),
                mean_deg: [mean(Component::Azimuth), mean(Component::Elevation)],
            };
            (t.clone(), row)
        })
        .collect()
}

/// The report's text.
/// Seconds from `first_ns` to `stamp_ns`, the plots' time axis.
fn since_s(stamp_ns: u64, first_ns: u64) -> f64 {
    stamp_ns.saturating_sub(first_ns) as f64 * 1e-9
}

pub(crate) fn render(
    inputs: &Inputs<'_>,
    frames: &[LedgerEntry],
    targets: &[VehicleId],
    points: &[PrefixSolution],
) -> String {
    let r = inputs.report;
    let s = &r.optimal;
    let deg = f64::to_degrees;
    let e = [s.euler.yaw_rad, s.euler.pitch_rad, s.euler.roll_rad].map(deg);
    let sd = s.sigma_rad.map(deg);
    let spread = deg(s.los_spread_rad);
    let needed = deg(inputs.config.solve.min_los_spread_rad);
    let rejected_frames = r.rejected_total();
    let rows = target_rows(inputs, frames, targets);
    let log_name = inputs.log.display();
    // The plots' time axis: seconds since the first frame.
    let first_ns = frames.iter().map(|f| f.stamp_ns).min().unwrap_or(0);
    let mut o = String::new();
    let mut line = |text: String| {
        o.push_str(&text);
        o.push('\n');
    };

    line(format!("# Pod installation error of {}", r.vehicle));
    line(String::new());
    line(format!(
        "From `{log_name}`: {} camera frames of {}, {} used.",
        frames.len(),
        r.vehicle,
        r.used()
    ));
    line(String::new());
    line("## Result".into());
    line(String::new());
    line("| method | yaw ° | pitch ° | roll ° |".into());
    line("|---|---:|---:|---:|".into());
    line(format!(
        "| optimal | {:.4} | {:.4} | {:.4} |",
        e[0], e[1], e[2]
    ));
    line(format!(
        "| 1σ | {:.4} | {:.4} | {:.4} |",
        sd[0], sd[1], sd[2]
    ));
    line(format!(
        "| statistical | {:.4} | {:.4} | – |",
        deg(r.statistical.yaw_rad),
        deg(r.statistical.pitch_rad)
    ));
    line(String::new());
    line("| quantity | value |".into());
    line("|---|---|".into());
    line(format!(
        "| observable | {} |",
        if s.observable { "yes" } else { "no" }
    ));
    line(format!(
        "| held axis (body) | {} |",
        s.held_axis_body.map_or("–".to_string(), |a| format!(
            "[{:.3}, {:.3}, {:.3}]",
            a.x, a.y, a.z
        ))
    ));
    line(format!("| line-of-sight spread ° | {spread:.2} |"));
    line(format!("| observations used | {} |", r.used()));
    line(format!(
        "| rejected | {} |",
        inputs.bad_records as u64 + rejected_frames
    ));
    line(format!("| bad records | {} |", inputs.bad_records));
    line(format!("| rejected frames | {rejected_frames} |"));
    line(format!(
        "| residual MAE azimuth ° | {:.4} |",
        deg(r.residual_mae.azimuth_rad)
    ));
    line(format!(
        "| residual MAE elevation ° | {:.4} |",
        deg(r.residual_mae.elevation_rad)
    ));
    line(format!("| unit-weight σ | {:.2} |", s.unit_weight_sigma));
    line(String::new());

    line("### Targets".into());
    line(String::new());
    line(
        "| target | used | rejected | mean residual azimuth ° | mean residual elevation ° |".into(),
    );
    line("|---|---:|---:|---:|---:|".into());
    for (t, row) in &rows {
        let mean = |m: f64| {
            if row.used == 0 {
                "–".to_string()
            } else {
                format!("{m:+.4}")
            }
        };
        line(format!(
            "| {t} | {} | {} | {} | {} |",
            row.used,
            row.rejected,
            mean(row.mean_deg[0]),
            mean(row.mean_deg[1])
        ));
    }
    line(String::new());

    line("### Rejected frames by reason".into());
    line(String::new());
    if r.rejected.is_empty() {
        line("None.".into());
    } else {
        line("| reason | frames | meaning |".into());
        line("|---|---:|---|".into());
        for (reason, n) in &r.rejected {
            line(format!("| {reason} | {n} | {} |", reason.sentence()));
        }
    }
    line(String::new());

    if !r.suspect_targets.is_empty() {
        line("### Suspect targets".into());
        line(String::new());
        line("| target | frames left out | inconsistent from, s after the first frame | inconsistent share | median residual ° |".into());
        line("|---|---:|---:|---:|---:|".into());
        for st in &r.suspect_targets {
            line(format!(
                "| {} | {} | {:.1} | {:.3} | {:.4} |",
                st.target,
                st.observations,
                since_s(st.inconsistent_from_ns, first_ns),
                st.inconsistent_share,
                deg(st.median_residual_rad)
            ));
        }
        line(String::new());
    }

    if let Some(d) = &r.diagnosis {
        line("### Diagnosis: the model does not fit".into());
        line(String::new());
        line(format!(
            "Residuals {:.2} × the predicted noise as first solved, {:.1} % of frames rejected \
             as outliers.",
            d.unit_weight_sigma,
            100.0 * d.outlier_share
        ));
        line(String::new());
        for cause in &d.causes {
            line(format!("- likely cause: {}", cause.describe()));
        }
        for t in &d.time_offsets {
            line(format!(
                "- {} stamps late by {:.4} s ± {:.4} s ({})",
                stream_text(t.stream),
                t.late_s,
                t.sigma_s,
                if t.applied {
                    "applied to the result above"
                } else {
                    "not applied"
                }
            ));
        }
        if let Some(a) = d.lever_arm_correction_body_m {
            line(format!(
                "- lever arm correction (body, m): [{:.2}, {:.2}, {:.2}]",
                a[0], a[1], a[2]
            ));
        }
        line(String::new());
    }

    line("## Reading".into());
    line(String::new());
    for paragraph in reading(inputs, &rows, points, spread, needed, first_ns) {
        line(paragraph);
        line(String::new());
    }

    line("## Residuals over time".into());
    line(String::new());
    line(
        "Measured minus calibrated line of sight of every frame, pod frame, one line per \
         target; red triangles are rejected frames (at their residual, clipped to the plot; \
         frames that made no observation on the lower edge)."
            .into(),
    );
    line(String::new());
    line(format!(
        "![azimuth residuals per target]({})",
        files::RESIDUAL_AZIMUTH
    ));
    line(String::new());
    line(format!(
        "![elevation residuals per target]({})",
        files::RESIDUAL_ELEVATION
    ));
    line(String::new());
    line("## Convergence".into());
    line(String::new());
    line(format!(
        "The calibration re-run on the log cut at {} instants ({} of them had enough frames), \
         the last being the whole log: each estimate with ±1σ (light) and the final value \
         (grey), and the three σ.",
        crate::convergence::CUTS,
        points.len()
    ));
    line(String::new());
    line(format!(
        "![estimate and σ over the growing log]({})",
        files::CONVERGENCE
    ));
    line(String::new());
    line("## Lines of sight in the body frame".into());
    line(String::new());
    line(
        "Where the targets were, seen from the airframe: the spread of these directions \
         decides which axes the data determine (all three need the lines of sight to spread \
         about every axis)."
            .into(),
    );
    line(String::new());
    line(format!(
        "![body-frame lines of sight per target]({})",
        files::LOS_BODY
    ));
    o
}

/// The plain-language paragraphs.
fn reading(
    inputs: &Inputs<'_>,
    rows: &BTreeMap<VehicleId, TargetRow>,
    points: &[PrefixSolution],
    spread: f64,
    needed: f64,
    first_ns: u64,
) -> Vec<String> {
    let r = inputs.report;
    let s = &r.optimal;
    let deg = f64::to_degrees;
    let sd = s.sigma_rad.map(deg);
    let mut out = Vec::new();

    out.push(if s.observable {
        format!(
            "**All three axes are determined.** The lines of sight spread {spread:.2}° about \
             their least-constrained axis ({needed:.2}° needed), so yaw, pitch and roll each \
             rest on data: 1σ {:.4}°, {:.4}°, {:.4}°.",
            sd[0], sd[1], sd[2]
        )
    } else {
        let a = s.held_axis_body.unwrap_or_default();
        format!(
            "**Not every axis is determined.** The lines of sight spread only {spread:.2}° \
             ({needed:.2}° needed): rotation about body axis [{:.3}, {:.3}, {:.3}] is held at \
             the prior, and its σ says so. Fly a varied path (a turn, a pass) to determine it.",
            a.x, a.y, a.z
        )
    });

    let total = r.used() as u64 + r.rejected_total();
    let mut fit = format!(
        "The {} used frames ({:.1} % of {total}) fit with a mean absolute residual of {:.4}° \
         in azimuth and {:.4}° in elevation, {:.2} × what the sensors' noise predicts (about 1 \
         when the noise model fits).",
        r.used(),
        100.0 * r.used() as f64 / total.max(1) as f64,
        deg(r.residual_mae.azimuth_rad),
        deg(r.residual_mae.elevation_rad),
        s.unit_weight_sigma
    );
    let worst = rows
        .iter()
        .filter(|(_, row)| row.used > 0)
        .map(|(t, row)| (t, row.mean_deg[0].abs().max(row.mean_deg[1].abs())))
        .max_by(|a, b| a.1.total_cmp(&b.1));
    if let Some((t, m)) = worst
        && rows.len() > 1
    {
        let _ = write!(
            fit,
            " Per target the residuals average out to within {m:.4}° (largest: {t}); a target \
             whose line sits off zero would have a wrong position."
        );
    }
    if r.diagnosis.is_some() {
        fit.push_str(" The residuals are far above the noise: read the diagnosis above.");
    }
    out.push(fit);

    if r.rejected_total() > 0 {
        let mut by: Vec<(&FrameReject, &Count)> = r.rejected.iter().collect();
        by.sort_by(|a, b| b.1.cmp(a.1).then(a.0.cmp(b.0)));
        let list: Vec<String> = by.iter().map(|(k, n)| format!("{n} {k}")).collect();
        let mut text = format!(
            "{} frames were left out ({}); they are the red marks in the plots and none of \
             them is in the estimate.",
            r.rejected_total(),
            list.join(", ")
        );
        for st in &r.suspect_targets {
            let _ = write!(
                text,
                " {} is a suspect target: from {:.1} s after the first frame on, its broadcast \
                 positions disagree with what the pod sees (median residual {:.3}°), so all \
                 its {} frames are excluded.",
                st.target,
                since_s(st.inconsistent_from_ns, first_ns),
                deg(st.median_residual_rad),
                st.observations
            );
        }
        out.push(text);
    } else {
        out.push("No frame was rejected.".into());
    }

    // Did the estimate settle? The earliest cut from which on every estimate lies within
    // SETTLED_SIGMAS of its own σ (or the final σ, the larger) of the final one.
    if let Some(last) = points.last() {
        let far = |p: &PrefixSolution| {
            (0..3).find(|&a| {
                (p.euler_rad[a] - last.euler_rad[a]).abs()
                    > SETTLED_SIGMAS * p.sigma_rad[a].max(last.sigma_rad[a])
            })
        };
        let names = ["yaw", "pitch", "roll"];
        let last_far = points.iter().rposition(|p| far(p).is_some());
        let since = last_far.map_or(0.0, |i| points.get(i + 1).map_or(last.t_s, |p| p.t_s));
        let share = if last.t_s > 0.0 {
            since / last.t_s
        } else {
            0.0
        };
        out.push(match last_far {
            None => format!(
                "Re-solved on the log cut at each of {} instants, every estimate lies within \
                 {SETTLED_SIGMAS}σ of the final one on every axis: the answer did not hinge on \
                 the last frames.",
                points.len()
            ),
            Some(i) => {
                let p = &points[i];
                let axis = far(p).map_or("?", |a| names[a]);
                let mut text = format!(
                    "Re-solved on the log cut at each of {} instants, the estimate has stayed \
                     within {SETTLED_SIGMAS}σ of the final one since {since:.0} s ({:.0} % of \
                     the way); the last cut outside, at {:.0} s, was off in {axis}.",
                    points.len(),
                    100.0 * share,
                    p.t_s
                );
                if share > 0.75 {
                    text.push_str(
                        " It settled only in the last quarter of the data: more data of the \
                         same kind could still move it; treat the σ with care.",
                    );
                }
                text
            }
        });
    }
    out
}
