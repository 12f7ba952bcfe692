//! `/diagnostics`: one `DiagnosticStatus` per vehicle, for rqt_robot_monitor and every
//! diagnostic aggregator.

use boresight_schemas::{Calibration, Status};

use crate::cdr::{DiagnosticStatus, KeyValue};

/// `diagnostic_msgs/msg/DiagnosticStatus` levels.
pub mod level {
    /// OK.
    pub const OK: u8 = 0;
    /// WARN.
    pub const WARN: u8 = 1;
    /// ERROR.
    pub const ERROR: u8 = 2;
}

pub use boresight_schemas::CalibrationState;

/// The level of a state: OK when converged, WARN while learning or holding an axis,
/// ERROR for a change or a conflict. (A status's lost targets go into its message, not
/// its level: `vehicle_status` judges the calibration alone.)
pub fn state_level(state: CalibrationState) -> u8 {
    use CalibrationState as S;
    match state {
        S::Converged => level::OK,
        S::None | S::Learning | S::HeldAxis | S::TargetLost => level::WARN,
        S::ChangeDetected | S::Conflict => level::ERROR,
    }
}

/// One vehicle's inputs to its status.
#[derive(Clone, Copy, Debug)]
pub struct VehicleDiagnostic<'a> {
    /// Its newest calibration.
    pub calibration: &'a Calibration,
    /// Its calibrator's newest status, if any (lost targets go into the message).
    pub status: Option<&'a Status>,
    /// Whether two calibrators disagree about it.
    pub conflict: bool,
}

fn deg(rad: f64) -> String {
    format!("{:.4}", rad.to_degrees())
}

/// The status of one vehicle: name `boresight: <vehicle>`, hardware id the vehicle, the
/// level of its [`CalibrationState`], values `yaw_deg`, `pitch_deg`, `roll_deg`,
/// `sigma_yaw_deg`, `sigma_pitch_deg`, `sigma_roll_deg` (4 decimals), `observations`,
/// `targets` (the contributing targets with their counts) and `state`.
pub fn vehicle_status(v: &VehicleDiagnostic<'_>) -> DiagnosticStatus {
    let c = v.calibration;
    let state = CalibrationState::of(Some(c), None, v.conflict);
    let targets: Vec<String> = c
        .targets
        .iter()
        .map(|t| format!("{} ({})", t.target, t.observations))
        .collect();
    let mut message = state.words().to_owned();
    if !c.suspect_targets.is_empty() {
        let s: Vec<&str> = c.suspect_targets.iter().map(|t| t.as_str()).collect();
        message.push_str(&format!("; suspect targets: {}", s.join(", ")));
    }
    if let Some(status) = v.status
        && !status.lost_targets.is_empty()
    {
        let s: Vec<&str> = status.lost_targets.iter().map(|t| t.as_str()).collect();
        message.push_str(&format!("; lost targets: {}", s.join(", ")));
    }
    let kv = |key: &str, value: String| KeyValue {
        key: key.to_owned(),
        value,
    };
    DiagnosticStatus {
        level: state_level(state),
        name: format!("boresight: {}", c.vehicle),
        message,
        hardware_id: c.vehicle.to_string(),
        values: vec![
            kv("yaw_deg", deg(c.yaw_rad)),
            kv("pitch_deg", deg(c.pitch_rad)),
            kv("roll_deg", deg(c.roll_rad)),
            kv("sigma_yaw_deg", deg(c.sigma_rad[0])),
            kv("sigma_pitch_deg", deg(c.sigma_rad[1])),
            kv("sigma_roll_deg", deg(c.sigma_rad[2])),
            kv("observations", c.observations_used.to_string()),
            kv("targets", targets.join(", ")),
            kv("state", state.words().to_owned()),
        ],
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use boresight_schemas::{TargetCount, VehicleId};

    pub(crate) fn calibration(vehicle: &str) -> Calibration {
        Calibration {
            vehicle: VehicleId::new(vehicle).unwrap(),
            stamp_ns: 1_704_067_218_000_000_000,
            pod_from_body_wxyz: [1.0, 0.0, 0.0, 0.0],
            yaw_rad: 2f64.to_radians(),
            pitch_rad: -1.5f64.to_radians(),
            roll_rad: 0.25f64.to_radians(),
            sigma_rad: [
                0.01f64.to_radians(),
                0.02f64.to_radians(),
                0.5f64.to_radians(),
            ],
            observable: true,
            held_axis_body: None,
            converged: true,
            change_detected: false,
            observations_used: 1234,
            observations_rejected: 5,
            statistical_yaw_rad: 0.0,
            statistical_pitch_rad: 0.0,
            targets: vec![
                TargetCount {
                    target: VehicleId::new("uav-2").unwrap(),
                    observations: 1000,
                },
                TargetCount {
                    target: VehicleId::new("uav-3").unwrap(),
                    observations: 234,
                },
            ],
            suspect_targets: vec![],
            time_offsets_s: None,
        }
    }

    #[test]
    fn a_converged_vehicle_is_ok_with_every_value() {
        let c = calibration("uav-1");
        let s = vehicle_status(&VehicleDiagnostic {
            calibration: &c,
            status: None,
            conflict: false,
        });
        assert_eq!(s.level, level::OK);
        assert_eq!(s.name, "boresight: uav-1");
        assert_eq!(s.hardware_id, "uav-1");
        let get = |k: &str| {
            s.values
                .iter()
                .find(|kv| kv.key == k)
                .map(|kv| kv.value.as_str())
        };
        assert_eq!(get("yaw_deg"), Some("2.0000"));
        assert_eq!(get("pitch_deg"), Some("-1.5000"));
        assert_eq!(get("roll_deg"), Some("0.2500"));
        assert_eq!(get("sigma_yaw_deg"), Some("0.0100"));
        assert_eq!(get("sigma_pitch_deg"), Some("0.0200"));
        assert_eq!(get("sigma_roll_deg"), Some("0.5000"));
        assert_eq!(get("observations"), Some("1234"));
        assert_eq!(get("targets"), Some("uav-2 (1000), uav-3 (234)"));
        assert_eq!(get("state"), Some("converged"));
        assert_eq!(s.values.len(), 9);
    }

    #[test]
    fn levels_follow_the_state() {
        let mut c = calibration("uav-1");
        let level_of = |c: &Calibration, conflict| {
            vehicle_status(&VehicleDiagnostic {
                calibration: c,
                status: None,
                conflict,
            })
            .level
        };
        assert_eq!(level_of(&c, true), level::ERROR);
        c.converged = false;
        assert_eq!(level_of(&c, false), level::WARN);
        assert_eq!(
            CalibrationState::of(Some(&c), None, false),
            CalibrationState::Learning
        );
        c.observable = false;
        assert_eq!(
            CalibrationState::of(Some(&c), None, false),
            CalibrationState::HeldAxis
        );
        assert_eq!(level_of(&c, false), level::WARN);
        c.change_detected = true;
        assert_eq!(level_of(&c, false), level::ERROR);
        assert_eq!(
            CalibrationState::of(Some(&c), None, false).words(),
            "change detected"
        );
    }
}
