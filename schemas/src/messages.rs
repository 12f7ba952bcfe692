use serde::{Deserialize, Serialize};

use crate::VehicleId;

/// Camera intrinsics of a vehicle's pod camera, valid from `stamp_ns` on (a zoom change
/// is a new message).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    /// Vehicle carrying the camera.
    pub vehicle: VehicleId,
    /// Time from which these intrinsics apply, ns since the Unix epoch (GNSS time).
    pub stamp_ns: u64,
    /// Focal length, metres (> 0).
    pub focal_length_m: f64,
    /// Pixel pitch along image u (right) and v (down), metres (> 0).
    pub pixel_pitch_m: [f64; 2],
    /// Image size, pixels: width (u), height (v).
    pub resolution_px: [u32; 2],
    /// Principal point, pixels, (0,0) = centre of the top-left pixel.
    pub principal_point_px: [f64; 2],
}

/// Where the pod sits on the airframe.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mount {
    /// Vehicle carrying the pod.
    pub vehicle: VehicleId,
    /// Time from which this mount applies, ns since the Unix epoch (GNSS time).
    pub stamp_ns: u64,
    /// Pod rotation centre relative to the GNSS antenna, body FRD axes, metres.
    /// Absent in a log line means zero.
    #[serde(default)]
    pub lever_arm_m: [f64; 3],
}

/// Vehicle attitude: the 3-2-1 Euler angles of `R_body_ned`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Attitude {
    /// Vehicle the attitude belongs to.
    pub vehicle: VehicleId,
    /// Sample time, ns since the Unix epoch (GNSS time).
    pub stamp_ns: u64,
    /// Heading, radians, about NED down, positive nose right.
    pub yaw_rad: f64,
    /// Pitch, radians, positive nose up.
    pub pitch_rad: f64,
    /// Roll, radians, positive right wing down.
    pub roll_rad: f64,
}

/// Pod gimbal encoder angles: the 3-2-1 Euler angles of `R_cam_pod`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gimbal {
    /// Vehicle carrying the pod.
    pub vehicle: VehicleId,
    /// Sample time, ns since the Unix epoch (GNSS time).
    pub stamp_ns: u64,
    /// Gimbal yaw (pan), radians, positive optical axis right, pod frame.
    pub yaw_rad: f64,
    /// Gimbal pitch (tilt), radians, positive optical axis up.
    pub pitch_rad: f64,
    /// Gimbal roll about the optical axis, radians.
    pub roll_rad: f64,
}

/// A geodetic position fix of a vehicle or cooperative target (WGS84).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Geo {
    /// Vehicle (or ground unit, or marker) whose GNSS antenna this is.
    pub vehicle: VehicleId,
    /// Fix time, ns since the Unix epoch (GNSS time).
    pub stamp_ns: u64,
    /// Geodetic latitude, degrees, WGS84, in [-90, 90].
    pub lat_deg: f64,
    /// Longitude, degrees, WGS84, in [-180, 180].
    pub lon_deg: f64,
    /// Height above the WGS84 ellipsoid, metres (not above mean sea level).
    pub alt_m: f64,
    /// Velocity, NED at the antenna, metres per second.
    #[serde(default)]
    pub vel_ned_mps: Option<[f64; 3]>,
    /// Horizontal 1σ position accuracy, metres (>= 0).
    #[serde(default)]
    pub h_acc_m: Option<f64>,
    /// Vertical 1σ position accuracy, metres (>= 0).
    #[serde(default)]
    pub v_acc_m: Option<f64>,
}

/// One tracker output: where the tracked target appears in one camera frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Track {
    /// Vehicle whose camera saw the target.
    pub vehicle: VehicleId,
    /// Exposure time of the frame, ns since the Unix epoch (GNSS time).
    pub stamp_ns: u64,
    /// The vehicle whose `geo` messages give the target's position.
    pub target: VehicleId,
    /// Tracked target centre, pixels (u right, v down), (0,0) = centre of the top-left pixel.
    pub pixel: [f64; 2],
}

/// Every message of log format v1 and of the wire.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Message {
    /// Camera intrinsics.
    Camera(Camera),
    /// Pod lever arm.
    Mount(Mount),
    /// Vehicle attitude.
    Attitude(Attitude),
    /// Gimbal encoder angles.
    Gimbal(Gimbal),
    /// Geodetic fix.
    Geo(Geo),
    /// Tracker output.
    Track(Track),
}

/// The kind of a [`Message`], as written in the log's `"type"` field (serde writes the
/// same string).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MessageKind {
    /// `"camera"`.
    Camera,
    /// `"mount"`.
    Mount,
    /// `"attitude"`.
    Attitude,
    /// `"gimbal"`.
    Gimbal,
    /// `"geo"`.
    Geo,
    /// `"track"`.
    Track,
}

impl MessageKind {
    /// The log's `"type"` string.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Camera => "camera",
            Self::Mount => "mount",
            Self::Attitude => "attitude",
            Self::Gimbal => "gimbal",
            Self::Geo => "geo",
            Self::Track => "track",
        }
    }
}

impl Message {
    /// The vehicle that published the message.
    pub fn vehicle(&self) -> &VehicleId {
        match self {
            Self::Camera(m) => &m.vehicle,
            Self::Mount(m) => &m.vehicle,
            Self::Attitude(m) => &m.vehicle,
            Self::Gimbal(m) => &m.vehicle,
            Self::Geo(m) => &m.vehicle,
            Self::Track(m) => &m.vehicle,
        }
    }

    /// The message's time, ns since the Unix epoch (GNSS time).
    pub fn stamp_ns(&self) -> u64 {
        match self {
            Self::Camera(m) => m.stamp_ns,
            Self::Mount(m) => m.stamp_ns,
            Self::Attitude(m) => m.stamp_ns,
            Self::Gimbal(m) => m.stamp_ns,
            Self::Geo(m) => m.stamp_ns,
            Self::Track(m) => m.stamp_ns,
        }
    }

    /// Which kind of message this is.
    pub fn kind(&self) -> MessageKind {
        match self {
            Self::Camera(_) => MessageKind::Camera,
            Self::Mount(_) => MessageKind::Mount,
            Self::Attitude(_) => MessageKind::Attitude,
            Self::Gimbal(_) => MessageKind::Gimbal,
            Self::Geo(_) => MessageKind::Geo,
            Self::Track(_) => MessageKind::Track,
        }
    }
}
