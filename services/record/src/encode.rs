//! What each recorded channel carries, as JSON: Foxglove's well-known `LocationFix` and
//! `FrameTransform` for the views, and boresight's own types for everything else.
//!
//! Pure functions of the wire types; `write` puts their output in the file.

use boresight_schemas::jsonl::to_line;
use boresight_schemas::{Calibration, Geo, Message, Status, ValidationError, VehicleId};
use serde_json::{Value, json};

/// A schema of the recording: its MCAP name and its JSON Schema text.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SchemaDef {
    /// The schema's name (Foxglove recognises `foxglove.*` by name).
    pub name: &'static str,
    /// The JSON Schema (encoding `jsonschema`).
    pub text: &'static str,
}

/// `foxglove.LocationFix`.
pub const LOCATION_FIX: SchemaDef = SchemaDef {
    name: "foxglove.LocationFix",
    text: include_str!("../schemas/foxglove.LocationFix.json"),
};
/// `foxglove.FrameTransform`.
pub const FRAME_TRANSFORM: SchemaDef = SchemaDef {
    name: "foxglove.FrameTransform",
    text: include_str!("../schemas/foxglove.FrameTransform.json"),
};
/// `boresight.Calibration`: the whole calibration (σ, state, counts).
pub const CALIBRATION: SchemaDef = SchemaDef {
    name: "boresight.Calibration",
    text: include_str!("../schemas/boresight.Calibration.json"),
};
/// `boresight.Status`.
pub const STATUS: SchemaDef = SchemaDef {
    name: "boresight.Status",
    text: include_str!("../schemas/boresight.Status.json"),
};
/// `boresight.Message`: one log format v1 line.
pub const MESSAGE: SchemaDef = SchemaDef {
    name: "boresight.Message",
    text: include_str!("../schemas/boresight.Message.json"),
};

/// Every schema a recording may hold.
pub const SCHEMAS: [SchemaDef; 5] = [LOCATION_FIX, FRAME_TRANSFORM, CALIBRATION, STATUS, MESSAGE];

/// Foxglove's `time`: whole seconds and nanoseconds since the Unix epoch.
pub fn time(stamp_ns: u64) -> Value {
    json!({ "sec": stamp_ns / 1_000_000_000, "nsec": stamp_ns % 1_000_000_000 })
}

/// `LocationFix.position_covariance_type`: unknown, approximated, diagonal known.
const COVARIANCE_UNKNOWN: u8 = 0;
const COVARIANCE_APPROXIMATED: u8 = 1;
const COVARIANCE_DIAGONAL_KNOWN: u8 = 2;

/// A fix as `foxglove.LocationFix` in frame `frame_id`. The covariance is diagonal
/// (east, north, up) from the receiver's 1σ accuracies: known when both are given,
/// approximated (the missing one 0) when one is, unknown (zeros) when neither is.
/// Refuses an invalid (e.g. non-finite) fix: JSON has no NaN, and serde_json would
/// write it as `null`.
pub fn location_fix(geo: &Geo, frame_id: &str) -> Result<Value, EncodeError> {
    geo.validate().map_err(|source| EncodeError::Invalid {
        what: "a fix",
        source,
    })?;
    let h = geo.h_acc_m.map(|s| s * s);
    let v = geo.v_acc_m.map(|s| s * s);
    let kind = match (h, v) {
        (Some(_), Some(_)) => COVARIANCE_DIAGONAL_KNOWN,
        (None, None) => COVARIANCE_UNKNOWN,
        _ => COVARIANCE_APPROXIMATED,
    };
    let (h, v) = (h.unwrap_or(0.0), v.unwrap_or(0.0));
    Ok(json!({
        "timestamp": time(geo.stamp_ns),
        "frame_id": frame_id,
        "latitude": geo.lat_deg,
        "longitude": geo.lon_deg,
        "altitude": geo.alt_m,
        "position_covariance": [h, 0.0, 0.0, 0.0, h, 0.0, 0.0, 0.0, v],
        "position_covariance_type": kind,
    }))
}

/// The body frame's id of `vehicle` in the recording's transform tree.
pub fn body_frame(vehicle: &VehicleId) -> String {
    format!("{vehicle}/body")
}

/// The pod frame's id of `vehicle`.
pub fn pod_frame(vehicle: &VehicleId) -> String {
    format!("{vehicle}/pod")
}

/// A calibration as `foxglove.FrameTransform` from `<vehicle>/body` (parent) to
/// `<vehicle>/pod` (child). Foxglove, like ROS tf, gives the child frame's pose in its
/// parent: a vector in pod coordinates times `rotation` is that vector in body
/// coordinates. That is R_body_pod, the inverse of the wire's `pod_from_body_wxyz`
/// (R_pod_body), so the vector part is negated. The translation is zero: the lever arm
/// travels on the vehicle's own `mount` stream, not with the calibration.
pub fn frame_transform(calibration: &Calibration) -> Result<Value, EncodeError> {
    calibration
        .validate()
        .map_err(|source| EncodeError::Invalid {
            what: "a calibration",
            source,
        })?;
    let [w, x, y, z] = calibration.pod_from_body_wxyz;
    Ok(json!({
        "timestamp": time(calibration.stamp_ns),
        "parent_frame_id": body_frame(&calibration.vehicle),
        "child_frame_id": pod_frame(&calibration.vehicle),
        "translation": { "x": 0.0, "y": 0.0, "z": 0.0 },
        "rotation": { "x": -x, "y": -y, "z": -z, "w": w },
    }))
}

/// Why a value could not be rendered as JSON (a non-finite number cannot be).
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    /// serde_json refused it.
    #[error("cannot render {what} as JSON")]
    Json {
        /// What was rendered.
        what: &'static str,
        /// serde_json's error.
        #[source]
        source: serde_json::Error,
    },
    /// The value is not valid (a NaN, which JSON cannot hold and serde_json would write
    /// as `null`; an out-of-range field).
    #[error("{what} is invalid")]
    Invalid {
        /// What was rendered.
        what: &'static str,
        /// Why.
        #[source]
        source: ValidationError,
    },
}

/// The bytes of a JSON value.
pub fn to_bytes(what: &'static str, value: &Value) -> Result<Vec<u8>, EncodeError> {
    serde_json::to_vec(value).map_err(|source| EncodeError::Json { what, source })
}

/// A calibration as `boresight.Calibration` (its serde form, radians); an invalid one
/// (non-finite numbers, not a unit quaternion) is refused.
pub fn calibration(calibration: &Calibration) -> Result<Vec<u8>, EncodeError> {
    calibration
        .validate()
        .map_err(|source| EncodeError::Invalid {
            what: "a calibration",
            source,
        })?;
    let value = serde_json::to_value(calibration).map_err(|source| EncodeError::Json {
        what: "a calibration",
        source,
    })?;
    to_bytes("a calibration", &value)
}

/// A status as `boresight.Status`.
pub fn status(status: &Status) -> Result<Vec<u8>, EncodeError> {
    let value = serde_json::to_value(status).map_err(|source| EncodeError::Json {
        what: "a status",
        source,
    })?;
    to_bytes("a status", &value)
}

/// A message as `boresight.Message`: exactly its log format v1 line; an invalid one is
/// refused (a reader would refuse it).
pub fn message(message: &Message) -> Result<Vec<u8>, EncodeError> {
    message.validate().map_err(|source| EncodeError::Invalid {
        what: "a message",
        source,
    })?;
    let line = to_line(message).map_err(|source| EncodeError::Json {
        what: "a message",
        source,
    })?;
    let value: Value = serde_json::from_str(&line).map_err(|source| EncodeError::Json {
        what: "a message",
        source,
    })?;
    to_bytes("a message", &value)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geo(h: Option<f64>, v: Option<f64>) -> Geo {
        Geo {
            vehicle: VehicleId::new("ugv-1").unwrap(),
            stamp_ns: 1_780_000_000_250_000_000,
            lat_deg: 31.46,
            lon_deg: 104.68,
            alt_m: 480.5,
            vel_ned_mps: Some([1.0, 2.0, 0.0]),
            h_acc_m: h,
            v_acc_m: v,
        }
    }

    #[test]
    fn every_schema_is_json_named_as_its_title() {
        for s in SCHEMAS {
            let v: Value = serde_json::from_str(s.text).unwrap();
            assert_eq!(v["title"], s.name);
            assert_eq!(v["type"], "object");
        }
    }

    #[test]
    fn a_fix_keeps_position_time_and_accuracy() {
        let v = location_fix(&geo(Some(0.5), Some(2.0)), "ugv-1").unwrap();
        assert_eq!(v["timestamp"]["sec"], 1_780_000_000u64);
        assert_eq!(v["timestamp"]["nsec"], 250_000_000u64);
        assert_eq!(v["latitude"], 31.46);
        assert_eq!(v["longitude"], 104.68);
        assert_eq!(v["altitude"], 480.5);
        assert_eq!(v["frame_id"], "ugv-1");
        let c: Vec<f64> = serde_json::from_value(v["position_covariance"].clone()).unwrap();
        assert_eq!(c, vec![0.25, 0.0, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0, 4.0]);
        assert_eq!(v["position_covariance_type"], 2);
        let kind =
            |h, v| location_fix(&geo(h, v), "x").unwrap()["position_covariance_type"].clone();
        assert_eq!(kind(None, None), 0);
        assert_eq!(kind(Some(1.0), None), 1);
    }

    fn calibration_of(q: [f64; 4]) -> Calibration {
        Calibration {
            vehicle: VehicleId::new("uav-1").unwrap(),
            stamp_ns: 5_000_000_001,
            pod_from_body_wxyz: q,
            yaw_rad: 0.1,
            pitch_rad: -0.2,
            roll_rad: 0.03,
            sigma_rad: [1e-3, 2e-3, 3e-3],
            observable: true,
            held_axis_body: None,
            converged: true,
            change_detected: false,
            observations_used: 10,
            observations_rejected: 1,
            statistical_yaw_rad: 0.1,
            statistical_pitch_rad: -0.2,
            suspect_targets: Vec::new(),
            time_offsets_s: None,
            targets: vec![],
        }
    }

    /// Rotates `v` by the unit quaternion (w, x, y, z): q v q*.
    fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
        let [w, x, y, z] = q;
        let u = [x, y, z];
        let cross = |a: [f64; 3], b: [f64; 3]| {
            [
                a[1] * b[2] - a[2] * b[1],
                a[2] * b[0] - a[0] * b[2],
                a[0] * b[1] - a[1] * b[0],
            ]
        };
        let t = cross(u, v).map(|c| 2.0 * c);
        let ut = cross(u, t);
        [0, 1, 2].map(|i| v[i] + w * t[i] + ut[i])
    }

    #[test]
    fn the_transform_is_the_pod_pose_in_the_body_frame() {
        // R_pod_body: a yaw of +90° of the pod against the body (MODEL.md, 3-2-1): the
        // body's x axis is the pod's -y axis, and the pod's x axis is the body's y axis.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let pod_from_body = [h, 0.0, 0.0, -h];
        assert!(
            rotate(pod_from_body, [1.0, 0.0, 0.0])
                .iter()
                .zip([0.0, -1.0, 0.0])
                .all(|(a, b)| (a - b).abs() < 1e-12)
        );
        let t = frame_transform(&calibration_of(pod_from_body)).unwrap();
        assert_eq!(t["parent_frame_id"], "uav-1/body");
        assert_eq!(t["child_frame_id"], "uav-1/pod");
        assert_eq!(t["timestamp"]["sec"], 5);
        assert_eq!(t["timestamp"]["nsec"], 1);
        let r = &t["rotation"];
        let q = ["w", "x", "y", "z"].map(|k| r[k].as_f64().unwrap());
        // The pod's x axis, in body coordinates, is the body's y axis.
        let got = rotate(q, [1.0, 0.0, 0.0]);
        assert!(
            got.iter()
                .zip([0.0, 1.0, 0.0])
                .all(|(a, b)| (a - b).abs() < 1e-12),
            "{got:?}"
        );
        assert_eq!(t["translation"]["x"], 0.0);
    }

    #[test]
    fn a_calibration_keeps_sigma_and_state() {
        let bytes = calibration(&calibration_of([1.0, 0.0, 0.0, 0.0])).unwrap();
        let v: Value = serde_json::from_slice(&bytes).unwrap();
        assert_eq!(v["sigma_rad"][2], 3e-3);
        assert_eq!(v["converged"], true);
        assert_eq!(v["held_axis_body"], Value::Null);
        let back: Calibration = serde_json::from_value(v).unwrap();
        assert_eq!(back, calibration_of([1.0, 0.0, 0.0, 0.0]));
    }

    #[test]
    fn non_finite_numbers_are_refused_not_written_as_null() {
        let mut c = calibration_of([1.0, 0.0, 0.0, 0.0]);
        c.sigma_rad[0] = f64::NAN;
        assert!(matches!(calibration(&c), Err(EncodeError::Invalid { .. })));
        assert!(matches!(
            frame_transform(&c),
            Err(EncodeError::Invalid { .. })
        ));
        let mut g = geo(None, None);
        g.lat_deg = f64::NAN;
        assert!(matches!(
            location_fix(&g, "x"),
            Err(EncodeError::Invalid { .. })
        ));
        assert!(matches!(
            message(&Message::Geo(g)),
            Err(EncodeError::Invalid { .. })
        ));
    }

    #[test]
    fn a_message_is_its_log_line() {
        let m = Message::Geo(geo(Some(0.5), None));
        let bytes = message(&m).unwrap();
        let text = std::str::from_utf8(&bytes).unwrap();
        assert_eq!(boresight_schemas::jsonl::parse_line(text).unwrap(), m);
    }
}
