//! What each live channel is called and carries: pure functions of the wire types.
//!
//! The recording's encoders (`boresight_record::encode`) give the GNSS and target fixes
//! (`foxglove.LocationFix`), the calibration and the status, so that a Foxglove layout
//! made on a recording shows the live swarm too. The transform is the ROS 2 one
//! (`boresight_ros2::tf::transform`: `<vehicle>/base_link` → `<vehicle>/pod_mount`,
//! REP-103), so that Foxglove's 3D panel and rviz2 show the same frames; the
//! diagnostic is `/diagnostics`' status of the vehicle
//! (`boresight_ros2::diagnostics::vehicle_status`) as JSON.

use boresight_record::encode::{self, EncodeError, SchemaDef};
use boresight_ros2::diagnostics::{self, VehicleDiagnostic};
use boresight_ros2::tf::{self, StampOutOfRange, VehicleMount};
use boresight_schemas::{Calibration, Geo, Status, VehicleId};
use nalgebra::Vector3;
use serde_json::{Value, json};

/// `boresight.Diagnostic`: one vehicle's `diagnostic_msgs/DiagnosticStatus` as JSON.
pub const DIAGNOSTIC: SchemaDef = SchemaDef {
    name: "boresight.Diagnostic",
    text: include_str!("../schemas/boresight.Diagnostic.json"),
};

/// The channels of one vehicle.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Stream {
    /// Its GNSS fixes (`foxglove.LocationFix`), `/<vehicle>/geo`.
    Geo,
    /// The target fixes its bridge located (`foxglove.LocationFix`),
    /// `/<vehicle>/target_fix`.
    TargetFix,
    /// Its calibration (`boresight.Calibration`), `/<vehicle>/calibration`.
    Calibration,
    /// Its calibrator's status (`boresight.Status`), `/<vehicle>/status`.
    Status,
    /// Its converged mount (`foxglove.FrameTransform`, base_link → pod_mount),
    /// `/<vehicle>/tf`.
    Transform,
    /// Its diagnostic (`boresight.Diagnostic`), `/<vehicle>/diagnostic`.
    Diagnostic,
}

impl Stream {
    /// Every stream, in the order they are advertised.
    pub const ALL: [Stream; 6] = [
        Self::Geo,
        Self::TargetFix,
        Self::Calibration,
        Self::Status,
        Self::Transform,
        Self::Diagnostic,
    ];

    /// The channel's topic for `vehicle` (the recording's, and `/<vehicle>/tf`,
    /// `/<vehicle>/diagnostic` for the two the recording does not have).
    pub fn topic(self, vehicle: &VehicleId) -> String {
        let tail = match self {
            Self::Geo => "geo",
            Self::TargetFix => "target_fix",
            Self::Calibration => "calibration",
            Self::Status => "status",
            Self::Transform => "tf",
            Self::Diagnostic => "diagnostic",
        };
        format!("/{vehicle}/{tail}")
    }

    /// The channel's schema (JSON Schema; the message encoding is `json`).
    pub fn schema(self) -> SchemaDef {
        match self {
            Self::Geo | Self::TargetFix => encode::LOCATION_FIX,
            Self::Calibration => encode::CALIBRATION,
            Self::Status => encode::STATUS,
            Self::Transform => encode::FRAME_TRANSFORM,
            Self::Diagnostic => DIAGNOSTIC,
        }
    }
}

/// Why a value could not go out on its channel.
#[derive(Debug, thiserror::Error)]
pub enum ChannelError {
    /// The recording's encoder refused it (not finite, out of range).
    #[error("cannot encode it")]
    Encode(#[from] EncodeError),
    /// Its stamp is not a ROS time.
    #[error("cannot stamp the transform")]
    Stamp(#[from] StampOutOfRange),
    /// serde_json refused it.
    #[error("cannot render it as JSON")]
    Json(#[from] serde_json::Error),
}

/// A GNSS fix (or a target fix) as `foxglove.LocationFix` in the fixed vehicle's frame,
/// as the recording writes it.
pub fn location_fix(geo: &Geo) -> Result<Vec<u8>, ChannelError> {
    let value = encode::location_fix(geo, geo.vehicle.as_str())?;
    Ok(encode::to_bytes("a fix", &value)?)
}

/// A calibration as `boresight.Calibration`, as the recording writes it.
pub fn calibration(calibration: &Calibration) -> Result<Vec<u8>, ChannelError> {
    Ok(encode::calibration(calibration)?)
}

/// A status as `boresight.Status`, as the recording writes it.
pub fn status(status: &Status) -> Result<Vec<u8>, ChannelError> {
    Ok(encode::status(status)?)
}

/// The mount of a converged calibration as `foxglove.FrameTransform`: the `/tf_static`
/// transform of the vehicle (parent `<prefix><vehicle>/base_link`, child
/// `<prefix><vehicle>/pod_mount`, rotation `C · pod_from_bodyᵀ · C`, translation the
/// lever arm in FLU, stamp in UTC). `None` while the calibration is not converged: like
/// `/tf_static`, the channel carries only a mount that can be used.
pub fn frame_transform(
    frame_prefix: &str,
    calibration: &Calibration,
    lever_arm_body_m: Vector3<f64>,
) -> Result<Option<Vec<u8>>, ChannelError> {
    calibration
        .validate()
        .map_err(|source| EncodeError::Invalid {
            what: "a calibration",
            source,
        })?;
    let Some(mount) = VehicleMount::from_calibration(calibration, lever_arm_body_m) else {
        return Ok(None);
    };
    let t = tf::transform(frame_prefix, &mount)?;
    let [tx, ty, tz] = t.translation_m;
    let [x, y, z, w] = t.rotation_xyzw;
    let value = json!({
        "timestamp": { "sec": t.header.stamp.sec, "nsec": t.header.stamp.nanosec },
        "parent_frame_id": t.header.frame_id,
        "child_frame_id": t.child_frame_id,
        "translation": { "x": tx, "y": ty, "z": tz },
        "rotation": { "x": x, "y": y, "z": z, "w": w },
    });
    Ok(Some(serde_json::to_vec(&value)?))
}

/// A vehicle's diagnostic as `boresight.Diagnostic`: `/diagnostics`' status of it
/// (level 0 OK, 1 WARN, 2 ERROR; values keyed `yaw_deg` … `state`), with the level's
/// name beside its number for Foxglove's panels.
pub fn diagnostic(
    calibration: &Calibration,
    status: Option<&Status>,
) -> Result<Vec<u8>, ChannelError> {
    calibration
        .validate()
        .map_err(|source| EncodeError::Invalid {
            what: "a calibration",
            source,
        })?;
    let d = diagnostics::vehicle_status(&VehicleDiagnostic {
        calibration,
        status,
        // One calibration per key is all a subscriber sees; the web view's queries
        // find conflicts.
        conflict: false,
    });
    let level_name = match d.level {
        diagnostics::level::OK => "OK",
        diagnostics::level::WARN => "WARN",
        _ => "ERROR",
    };
    let values: serde_json::Map<String, Value> = d
        .values
        .into_iter()
        .map(|kv| (kv.key, Value::String(kv.value)))
        .collect();
    let value = json!({
        "timestamp": encode::time(calibration.stamp_ns),
        "name": d.name,
        "hardware_id": d.hardware_id,
        "level": d.level,
        "level_name": level_name,
        "message": d.message,
        "values": values,
    });
    Ok(serde_json::to_vec(&value)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use boresight_schemas::TargetCount;
    use nalgebra::{Quaternion, UnitQuaternion};

    fn calibration_of(q: UnitQuaternion<f64>, converged: bool) -> Calibration {
        Calibration {
            vehicle: VehicleId::new("uav-1").unwrap(),
            stamp_ns: 1_704_067_218_250_000_000,
            pod_from_body_wxyz: [q.w, q.i, q.j, q.k],
            yaw_rad: 2f64.to_radians(),
            pitch_rad: 0.0,
            roll_rad: 0.0,
            sigma_rad: [1e-4, 2e-4, 3e-4],
            observable: true,
            held_axis_body: None,
            converged,
            change_detected: false,
            observations_used: 42,
            observations_rejected: 0,
            statistical_yaw_rad: 0.0,
            statistical_pitch_rad: 0.0,
            suspect_targets: vec![],
            time_offsets_s: None,
            targets: vec![TargetCount {
                target: VehicleId::new("uav-2").unwrap(),
                observations: 42,
            }],
        }
    }

    #[test]
    fn every_topic_is_the_vehicles_and_every_schema_is_json() {
        let v = VehicleId::new("uav-7").unwrap();
        let topics: Vec<String> = Stream::ALL.iter().map(|s| s.topic(&v)).collect();
        assert_eq!(
            topics,
            [
                "/uav-7/geo",
                "/uav-7/target_fix",
                "/uav-7/calibration",
                "/uav-7/status",
                "/uav-7/tf",
                "/uav-7/diagnostic"
            ]
        );
        let schema: Value = serde_json::from_str(DIAGNOSTIC.text).unwrap();
        assert_eq!(schema["title"], DIAGNOSTIC.name);
    }

    #[test]
    fn the_transform_is_the_ros2_one_and_only_when_converged() {
        // e_yaw = +2° (MODEL.md: R_pod_body a frame rotation of +2° about body z down):
        // in FLU the pod mount is base_link turned −2° about z up.
        let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -2f64.to_radians());
        let lever = Vector3::new(0.30, 0.05, 0.20);
        assert!(
            frame_transform("", &calibration_of(q, false), lever)
                .unwrap()
                .is_none()
        );
        let bytes = frame_transform("swarm/", &calibration_of(q, true), lever)
            .unwrap()
            .unwrap();
        let t: Value = serde_json::from_slice(&bytes).unwrap();
        assert_eq!(t["parent_frame_id"], "swarm/uav-1/base_link");
        assert_eq!(t["child_frame_id"], "swarm/uav-1/pod_mount");
        // UTC = GNSS − 18 s.
        assert_eq!(t["timestamp"]["sec"], 1_704_067_200);
        assert_eq!(t["timestamp"]["nsec"], 250_000_000);
        let r = &t["rotation"];
        let got = Quaternion::new(
            r["w"].as_f64().unwrap(),
            r["x"].as_f64().unwrap(),
            r["y"].as_f64().unwrap(),
            r["z"].as_f64().unwrap(),
        );
        let want = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -2f64.to_radians());
        assert!(UnitQuaternion::from_quaternion(got).angle_to(&want) < 1e-12);
        assert_eq!(t["translation"]["y"], -0.05);
        assert_eq!(t["translation"]["z"], -0.20);
    }

    #[test]
    fn the_diagnostic_is_the_ros2_status_and_refuses_nan() {
        let q = UnitQuaternion::identity();
        let d: Value =
            serde_json::from_slice(&diagnostic(&calibration_of(q, false), None).unwrap()).unwrap();
        assert_eq!(d["name"], "boresight: uav-1");
        assert_eq!(d["level"], 1);
        assert_eq!(d["level_name"], "WARN");
        assert_eq!(d["values"]["yaw_deg"], "2.0000");
        assert_eq!(d["values"]["observations"], "42");
        assert_eq!(d["values"]["state"], "learning");
        let mut bad = calibration_of(q, true);
        bad.sigma_rad[1] = f64::NAN;
        assert!(diagnostic(&bad, None).is_err());
        assert!(frame_transform("", &bad, Vector3::zeros()).is_err());
    }
}
