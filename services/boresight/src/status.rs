//! `boresight status [--vehicle ID] [--json]`: the latest calibrations, asked over zenoh.

use std::time::Duration;

use boresight_schemas::wire::decode;
use boresight_schemas::{Calibration, VehicleId};
use zenoh::query::ConsolidationMode;

use crate::config::Config;
use crate::serve::ZenohContext;

/// Queries the calibration of `vehicle` (or of every vehicle) and returns those that
/// answered within `timeout`, in vehicle order. Replies that do not decode are skipped
/// and counted in the second value.
pub async fn query(
    session: &zenoh::Session,
    config: &Config,
    vehicle: Option<&VehicleId>,
    timeout: Duration,
) -> anyhow::Result<(Vec<Calibration>, usize)> {
    let names = config.names();
    let key = vehicle.map_or_else(|| names.all_calibrations(), |v| names.calibration(v));
    // Every calibrator answers on its own key; don't let zenoh collapse the replies.
    let querier = session
        .declare_querier(key)
        .consolidation(ConsolidationMode::None)
        .timeout(timeout)
        .await
        .zctx("calibration querier")?;
    // A query sent before a fresh session has learnt of the calibrators' queryables
    // reaches nobody: wait (bounded) until one matches.
    let deadline = std::time::Instant::now() + timeout;
    while !querier
        .matching_status()
        .await
        .zctx("calibration querier")?
        .matching()
        && std::time::Instant::now() < deadline
    {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let replies = querier.get().await.zctx("calibration query")?;
    let mut out: Vec<Calibration> = Vec::new();
    let mut bad = 0;
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else {
            bad += 1;
            continue;
        };
        match decode::<Calibration>(&sample.payload().to_bytes()) {
            Ok(c) if c.validate().is_ok() => out.push(c),
            _ => bad += 1,
        }
    }
    out.sort_by(|a, b| a.vehicle.cmp(&b.vehicle));
    out.dedup_by(|a, b| a.vehicle == b.vehicle);
    Ok((out, bad))
}

/// One calibration as JSON (degrees: an edge).
pub fn to_json(c: &Calibration) -> serde_json::Value {
    let deg = |r: f64| r.to_degrees();
    serde_json::json!({
        "vehicle": c.vehicle.to_string(),
        "yaw_deg": deg(c.yaw_rad),
        "pitch_deg": deg(c.pitch_rad),
        "roll_deg": deg(c.roll_rad),
        "sigma_deg": c.sigma_rad.map(deg),
        "observable": c.observable,
        "held_axis_body": c.held_axis_body,
        "converged": c.converged,
        "change_detected": c.change_detected,
        "observations": {"used": c.observations_used, "rejected": c.observations_rejected},
        "targets": c.targets.iter().map(|t| (t.target.to_string(), t.observations)).collect::<std::collections::BTreeMap<_, _>>(),
        "quaternion_wxyz": c.pod_from_body_wxyz,
        "stamp_ns": c.stamp_ns,
    })
}

/// Prints calibrations as a table.
pub fn print_table(calibrations: &[Calibration]) {
    println!(
        "{:<12} {:>9} {:>9} {:>9}  {:>21}  {:<9} {:>7}  targets",
        "vehicle", "yaw °", "pitch °", "roll °", "1σ (y, p, r) °", "state", "used"
    );
    for c in calibrations {
        let state = if c.change_detected {
            "CHANGED"
        } else if c.converged {
            "converged"
        } else if !c.observable {
            "held"
        } else {
            "learning"
        };
        let targets: Vec<String> = c.targets.iter().map(|t| t.target.to_string()).collect();
        println!(
            "{:<12} {:>9.4} {:>9.4} {:>9.4}  {:>6.3} {:>6.3} {:>6.3}  {:<9} {:>7}  {}",
            c.vehicle.as_str(),
            c.yaw_rad.to_degrees(),
            c.pitch_rad.to_degrees(),
            c.roll_rad.to_degrees(),
            c.sigma_rad[0].to_degrees(),
            c.sigma_rad[1].to_degrees(),
            c.sigma_rad[2].to_degrees(),
            state,
            c.observations_used,
            targets.join(",")
        );
    }
}
