//! Fixed-size `#[repr(C)]` payloads for a vehicle's own streams over iceoryx2 shared
//! memory (feature `shm`). One service per stream; the vehicle is implied by the service
//! name (see the transport crate's `names` module), so it is not repeated per sample.
//!
//! Conversion to the serde types validates: a sample from shared memory is input like
//! any other.
// The ZeroCopySend derive emits an `unsafe impl`; no unsafe code is written here.
#![allow(unsafe_code)]

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

use crate::{
    Attitude, Camera, Geo, Gimbal, Message, Mount, Track, ValidationError, VehicleId,
    VehicleIdError,
};

/// Why a shared-memory sample is not a usable message.
#[derive(Debug, thiserror::Error)]
pub enum SampleError {
    /// The target id bytes are not a valid vehicle id.
    #[error("bad target id: {0}")]
    TargetId(#[from] VehicleIdError),
    /// The target id length field exceeds the buffer.
    #[error("target id length {0} exceeds 32")]
    TargetLength(u8),
    /// The vehicle id length field of a fleet sample exceeds the buffer.
    #[error("vehicle id length {0} exceeds 32")]
    VehicleLength(u8),
    /// The sample decodes but is physically unusable.
    #[error(transparent)]
    Invalid(#[from] ValidationError),
}

/// Vehicle attitude sample: 3-2-1 angles of `R_body_ned`.
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("boresight.v1.AttitudeSample")]
#[repr(C)]
pub struct AttitudeSample {
    /// Sample time, ns since the Unix epoch (GNSS time).
    pub stamp_ns: u64,
    /// Yaw, radians.
    pub yaw_rad: f64,
    /// Pitch, radians.
    pub pitch_rad: f64,
    /// Roll, radians.
    pub roll_rad: f64,
}

/// Gimbal encoder sample: 3-2-1 angles of `R_cam_pod`.
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("boresight.v1.GimbalSample")]
#[repr(C)]
pub struct GimbalSample {
    /// Sample time, ns since the Unix epoch (GNSS time).
    pub stamp_ns: u64,
    /// Yaw, radians.
    pub yaw_rad: f64,
    /// Pitch, radians.
    pub pitch_rad: f64,
    /// Roll, radians.
    pub roll_rad: f64,
}

/// Own GNSS fix (WGS84).
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("boresight.v1.GeoSample")]
#[repr(C)]
pub struct GeoSample {
    /// Fix time, ns since the Unix epoch (GNSS time).
    pub stamp_ns: u64,
    /// Latitude, degrees.
    pub lat_deg: f64,
    /// Longitude, degrees.
    pub lon_deg: f64,
    /// Ellipsoidal height, metres.
    pub alt_m: f64,
    /// Velocity NED, m/s (valid if `flags & HAS_VELOCITY`).
    pub vel_ned_mps: [f64; 3],
    /// Horizontal 1σ, metres (valid if `flags & HAS_H_ACC`).
    pub h_acc_m: f64,
    /// Vertical 1σ, metres (valid if `flags & HAS_V_ACC`).
    pub v_acc_m: f64,
    /// Which optional fields are present.
    pub flags: u32,
}

impl GeoSample {
    /// `vel_ned_mps` is present.
    pub const HAS_VELOCITY: u32 = 1;
    /// `h_acc_m` is present.
    pub const HAS_H_ACC: u32 = 2;
    /// `v_acc_m` is present.
    pub const HAS_V_ACC: u32 = 4;
}

/// Tracker output for one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("boresight.v1.TrackSample")]
#[repr(C)]
pub struct TrackSample {
    /// Exposure time, ns since the Unix epoch (GNSS time).
    pub stamp_ns: u64,
    /// Tracked centre, pixels.
    pub pixel: [f64; 2],
    /// Target id, UTF-8, `target_len` bytes used.
    pub target: [u8; 32],
    /// Bytes of `target` in use.
    pub target_len: u8,
}

/// Camera intrinsics.
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("boresight.v1.CameraSample")]
#[repr(C)]
pub struct CameraSample {
    /// Valid from, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// Focal length, metres.
    pub focal_length_m: f64,
    /// Pixel pitch u, v, metres.
    pub pixel_pitch_m: [f64; 2],
    /// Principal point, pixels.
    pub principal_point_px: [f64; 2],
    /// Width, height, pixels.
    pub resolution_px: [u32; 2],
}

/// Pod lever arm.
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[type_name("boresight.v1.MountSample")]
#[repr(C)]
pub struct MountSample {
    /// Valid from, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// Pod centre − antenna, body FRD, metres.
    pub lever_arm_m: [f64; 3],
}

fn checked(message: Message) -> Result<Message, SampleError> {
    message.validate()?;
    Ok(message)
}

impl AttitudeSample {
    /// The validated message of `vehicle`.
    pub fn to_message(&self, vehicle: &VehicleId) -> Result<Message, SampleError> {
        checked(Message::Attitude(Attitude {
            vehicle: vehicle.clone(),
            stamp_ns: self.stamp_ns,
            yaw_rad: self.yaw_rad,
            pitch_rad: self.pitch_rad,
            roll_rad: self.roll_rad,
        }))
    }
}

impl From<&Attitude> for AttitudeSample {
    fn from(m: &Attitude) -> Self {
        Self {
            stamp_ns: m.stamp_ns,
            yaw_rad: m.yaw_rad,
            pitch_rad: m.pitch_rad,
            roll_rad: m.roll_rad,
        }
    }
}

impl GimbalSample {
    /// The validated message of `vehicle`.
    pub fn to_message(&self, vehicle: &VehicleId) -> Result<Message, SampleError> {
        checked(Message::Gimbal(Gimbal {
            vehicle: vehicle.clone(),
            stamp_ns: self.stamp_ns,
            yaw_rad: self.yaw_rad,
            pitch_rad: self.pitch_rad,
            roll_rad: self.roll_rad,
        }))
    }
}

impl From<&Gimbal> for GimbalSample {
    fn from(m: &Gimbal) -> Self {
        Self {
            stamp_ns: m.stamp_ns,
            yaw_rad: m.yaw_rad,
            pitch_rad: m.pitch_rad,
            roll_rad: m.roll_rad,
        }
    }
}

impl GeoSample {
    /// The validated message of `vehicle`.
    pub fn to_message(&self, vehicle: &VehicleId) -> Result<Message, SampleError> {
        let has = |bit: u32| self.flags & bit != 0;
        checked(Message::Geo(Geo {
            vehicle: vehicle.clone(),
            stamp_ns: self.stamp_ns,
            lat_deg: self.lat_deg,
            lon_deg: self.lon_deg,
            alt_m: self.alt_m,
            vel_ned_mps: has(Self::HAS_VELOCITY).then_some(self.vel_ned_mps),
            h_acc_m: has(Self::HAS_H_ACC).then_some(self.h_acc_m),
            v_acc_m: has(Self::HAS_V_ACC).then_some(self.v_acc_m),
        }))
    }
}

impl From<&Geo> for GeoSample {
    fn from(m: &Geo) -> Self {
        let mut flags = 0;
        if m.vel_ned_mps.is_some() {
            flags |= Self::HAS_VELOCITY;
        }
        if m.h_acc_m.is_some() {
            flags |= Self::HAS_H_ACC;
        }
        if m.v_acc_m.is_some() {
            flags |= Self::HAS_V_ACC;
        }
        Self {
            stamp_ns: m.stamp_ns,
            lat_deg: m.lat_deg,
            lon_deg: m.lon_deg,
            alt_m: m.alt_m,
            vel_ned_mps: m.vel_ned_mps.unwrap_or_default(),
            h_acc_m: m.h_acc_m.unwrap_or_default(),
            v_acc_m: m.v_acc_m.unwrap_or_default(),
            flags,
        }
    }
}

impl TrackSample {
    /// The validated message of `vehicle`.
    pub fn to_message(&self, vehicle: &VehicleId) -> Result<Message, SampleError> {
        let len = usize::from(self.target_len);
        let bytes = self
            .target
            .get(..len)
            .ok_or(SampleError::TargetLength(self.target_len))?;
        let target = VehicleId::new(String::from_utf8_lossy(bytes).into_owned())?;
        checked(Message::Track(Track {
            vehicle: vehicle.clone(),
            stamp_ns: self.stamp_ns,
            target,
            pixel: self.pixel,
        }))
    }
}

impl From<&Track> for TrackSample {
    fn from(m: &Track) -> Self {
        // A VehicleId is at most 32 ASCII bytes: it always fits.
        let id = m.target.as_str().as_bytes();
        let mut target = [0u8; 32];
        target[..id.len()].copy_from_slice(id);
        Self {
            stamp_ns: m.stamp_ns,
            pixel: m.pixel,
            target,
            target_len: id.len() as u8,
        }
    }
}

impl CameraSample {
    /// The validated message of `vehicle`.
    pub fn to_message(&self, vehicle: &VehicleId) -> Result<Message, SampleError> {
        checked(Message::Camera(Camera {
            vehicle: vehicle.clone(),
            stamp_ns: self.stamp_ns,
            focal_length_m: self.focal_length_m,
            pixel_pitch_m: self.pixel_pitch_m,
            resolution_px: self.resolution_px,
            principal_point_px: self.principal_point_px,
        }))
    }
}

impl From<&Camera> for CameraSample {
    fn from(m: &Camera) -> Self {
        Self {
            stamp_ns: m.stamp_ns,
            focal_length_m: m.focal_length_m,
            pixel_pitch_m: m.pixel_pitch_m,
            principal_point_px: m.principal_point_px,
            resolution_px: m.resolution_px,
        }
    }
}

impl MountSample {
    /// The validated message of `vehicle`.
    pub fn to_message(&self, vehicle: &VehicleId) -> Result<Message, SampleError> {
        checked(Message::Mount(Mount {
            vehicle: vehicle.clone(),
            stamp_ns: self.stamp_ns,
            lever_arm_m: self.lever_arm_m,
        }))
    }
}

impl From<&Mount> for MountSample {
    fn from(m: &Mount) -> Self {
        Self {
            stamp_ns: m.stamp_ns,
            lever_arm_m: m.lever_arm_m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::jsonl::parse_line;

    fn id(s: &str) -> VehicleId {
        VehicleId::new(s).unwrap()
    }

    #[test]
    fn every_kind_round_trips_through_its_sample() {
        let lines = [
            r#"{"type":"camera","vehicle":"uav-1","stamp_ns":0,"focal_length_m":0.025,"pixel_pitch_m":[2.9e-6,2.9e-6],"resolution_px":[1920,1080],"principal_point_px":[959.5,539.5]}"#,
            r#"{"type":"mount","vehicle":"uav-1","stamp_ns":0,"lever_arm_m":[0.8,0.0,0.2]}"#,
            r#"{"type":"attitude","vehicle":"uav-1","stamp_ns":17,"yaw_rad":0.1,"pitch_rad":0.03,"roll_rad":-0.01}"#,
            r#"{"type":"gimbal","vehicle":"uav-1","stamp_ns":18,"yaw_rad":0.2,"pitch_rad":-0.4,"roll_rad":0.0}"#,
            r#"{"type":"geo","vehicle":"uav-1","stamp_ns":19,"lat_deg":31.46,"lon_deg":104.68,"alt_m":720.0,"vel_ned_mps":[25.0,0.0,0.0]}"#,
            r#"{"type":"geo","vehicle":"uav-1","stamp_ns":19,"lat_deg":31.46,"lon_deg":104.68,"alt_m":720.0,"h_acc_m":1.5,"v_acc_m":2.5}"#,
            r#"{"type":"track","vehicle":"uav-1","stamp_ns":20,"target":"ugv-1","pixel":[1003.2,551.7]}"#,
            r#"{"type":"track","vehicle":"uav-1","stamp_ns":20,"target":"abcdefghijklmnopqrstuvwxyz012345","pixel":[1.0,2.0]}"#,
        ];
        let v = id("uav-1");
        for line in lines {
            let m = parse_line(line).unwrap();
            let back = match &m {
                Message::Camera(x) => CameraSample::from(x).to_message(&v),
                Message::Mount(x) => MountSample::from(x).to_message(&v),
                Message::Attitude(x) => AttitudeSample::from(x).to_message(&v),
                Message::Gimbal(x) => GimbalSample::from(x).to_message(&v),
                Message::Geo(x) => GeoSample::from(x).to_message(&v),
                Message::Track(x) => TrackSample::from(x).to_message(&v),
            }
            .unwrap();
            assert_eq!(back, m, "{line}");
        }
    }

    #[test]
    fn bad_samples_are_errors_not_messages() {
        let v = id("uav-1");
        let nan = AttitudeSample {
            stamp_ns: 1,
            yaw_rad: f64::NAN,
            ..Default::default()
        };
        assert!(matches!(nan.to_message(&v), Err(SampleError::Invalid(_))));
        let mut t = TrackSample {
            stamp_ns: 1,
            target_len: 40,
            ..Default::default()
        };
        assert!(matches!(
            t.to_message(&v),
            Err(SampleError::TargetLength(40))
        ));
        t.target_len = 0;
        assert!(matches!(t.to_message(&v), Err(SampleError::TargetId(_))));
        t.target[..2].copy_from_slice(b"A!");
        t.target_len = 2;
        assert!(matches!(t.to_message(&v), Err(SampleError::TargetId(_))));
        let geo = GeoSample {
            lat_deg: 91.0,
            ..Default::default()
        };
        assert!(matches!(
            geo.to_message(&v),
            Err(SampleError::Invalid(ValidationError::LatitudeOutOfRange(_)))
        ));
    }
}

/// The user header of every own-stream sample: how many samples (slice elements, on a
/// fleet service) its publisher port had sent on that service before this one. A
/// subscriber that sees the count jump from one sample to the next of the same publisher
/// knows how many it lost (iceoryx2's safe overflow drops the oldest samples of a
/// subscriber that falls behind, silently).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("boresight.v1.SentBefore")]
#[repr(C)]
pub struct SentBefore {
    /// Samples sent before this one by the same publisher port.
    pub samples: u64,
}

/// A vehicle id in a fixed-size slot: what fleet samples carry instead of a service name.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, ZeroCopySend)]
#[type_name("boresight.v1.IdSlot")]
#[repr(C)]
pub struct IdSlot {
    /// The id, UTF-8, `len` bytes used.
    pub bytes: [u8; 32],
    /// Bytes of `bytes` in use.
    pub len: u8,
}

impl IdSlot {
    /// The slot of `vehicle` (a [`VehicleId`] is at most 32 ASCII bytes: it always fits).
    pub fn new(vehicle: &VehicleId) -> Self {
        let id = vehicle.as_str().as_bytes();
        let mut bytes = [0u8; 32];
        bytes[..id.len()].copy_from_slice(id);
        Self {
            bytes,
            len: id.len() as u8,
        }
    }

    /// The id, checked like any other input.
    pub fn to_id(&self) -> Result<VehicleId, SampleError> {
        let bytes = self
            .bytes
            .get(..usize::from(self.len))
            .ok_or(SampleError::VehicleLength(self.len))?;
        Ok(VehicleId::new(String::from_utf8_lossy(bytes).into_owned())?)
    }
}

/// One sample of one vehicle's own stream on a fleet service: many vehicles share one
/// service per stream (see the transport crate's `shm` module for why).
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct FleetSample<T: ZeroCopySend> {
    /// Whose sample it is.
    pub vehicle: IdSlot,
    /// The sample, as on the vehicle's own service.
    pub sample: T,
}

/// Converts a fixed-size sample to the validated message of a vehicle.
pub trait ToMessage {
    /// The validated message of `vehicle`.
    fn to_message(&self, vehicle: &VehicleId) -> Result<Message, SampleError>;
}

macro_rules! to_message {
    ($($t:ty),*) => {$(
        impl ToMessage for $t {
            fn to_message(&self, vehicle: &VehicleId) -> Result<Message, SampleError> {
                <$t>::to_message(self, vehicle)
            }
        }
    )*};
}
to_message!(
    AttitudeSample,
    GimbalSample,
    GeoSample,
    TrackSample,
    CameraSample,
    MountSample
);

impl<T: ZeroCopySend + ToMessage> FleetSample<T> {
    /// The vehicle and its validated message.
    pub fn to_message(&self) -> Result<Message, SampleError> {
        let vehicle = self.vehicle.to_id()?;
        self.sample.to_message(&vehicle)
    }
}
