//! Physical sanity checks applied to every message read from a log or the wire.
//!
//! Decoding proves a message is well formed; validation proves it is usable. A message
//! that fails here is rejected whole and never reaches an estimate.

use std::f64::consts::{FRAC_PI_2, TAU};

use crate::{Attitude, Camera, Geo, Gimbal, Message, Mount, Track};

/// Lowest accepted ellipsoidal height, metres (below any terrain plus geoid undulation).
pub const MIN_ALT_M: f64 = -11_000.0;
/// Highest accepted ellipsoidal height, metres (far above any UAV or balloon).
pub const MAX_ALT_M: f64 = 100_000.0;
/// Largest accepted lever arm magnitude, metres.
pub const MAX_LEVER_ARM_M: f64 = 100.0;
/// Slack on the ±π/2 pitch limit, radians, so a value printed at π/2 still passes.
const PITCH_SLACK_RAD: f64 = 1e-9;

/// Why a well-formed message is physically unusable.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ValidationError {
    /// A number is NaN or infinite.
    #[error("{field} is not a finite number")]
    NonFinite {
        /// The offending field.
        field: &'static str,
    },
    /// Latitude outside [-90, 90] degrees.
    #[error("lat_deg {0} is outside [-90, 90]")]
    LatitudeOutOfRange(f64),
    /// Longitude outside [-180, 180] degrees.
    #[error("lon_deg {0} is outside [-180, 180]")]
    LongitudeOutOfRange(f64),
    /// Ellipsoidal height outside [MIN_ALT_M, MAX_ALT_M].
    #[error("alt_m {0} is outside [{MIN_ALT_M}, {MAX_ALT_M}]")]
    AltitudeOutOfRange(f64),
    /// A 1σ accuracy is negative.
    #[error("{field} {value} is negative")]
    NegativeAccuracy {
        /// The offending field.
        field: &'static str,
        /// Its value.
        value: f64,
    },
    /// Focal length is zero or negative.
    #[error("focal_length_m {0} is not positive")]
    NonPositiveFocalLength(f64),
    /// A pixel pitch is zero or negative.
    #[error("pixel_pitch_m {0:?} is not positive")]
    NonPositivePixelPitch([f64; 2]),
    /// Image width or height is zero.
    #[error("resolution_px {0:?} has a zero dimension")]
    ZeroResolution([u32; 2]),
    /// Principal point not inside the image.
    #[error("principal_point_px {point:?} is outside the {resolution:?} image")]
    PrincipalPointOutsideImage {
        /// The principal point, pixels.
        point: [f64; 2],
        /// The image size, pixels.
        resolution: [u32; 2],
    },
    /// An Euler angle outside its 3-2-1 range (yaw and roll within ±2π, pitch within ±π/2).
    #[error("{field} {value} rad is outside [{min}, {max}]")]
    AngleOutOfRange {
        /// The offending field.
        field: &'static str,
        /// Its value, radians.
        value: f64,
        /// Smallest accepted value, radians.
        min: f64,
        /// Largest accepted value, radians.
        max: f64,
    },
    /// Lever arm longer than MAX_LEVER_ARM_M.
    #[error("lever_arm_m {0:?} is longer than {MAX_LEVER_ARM_M} m")]
    LeverArmTooLong([f64; 3]),
    /// A rotation quaternion whose norm is not 1.
    #[error("quaternion norm {0} is not 1")]
    NotUnitQuaternion(f64),
    /// A track names its own vehicle as the target.
    #[error("track of {0} names itself as its target")]
    SelfTarget(String),
}

fn finite(field: &'static str, v: f64) -> Result<(), ValidationError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(ValidationError::NonFinite { field })
    }
}

fn angle(field: &'static str, value: f64, limit: f64) -> Result<(), ValidationError> {
    finite(field, value)?;
    if value.abs() > limit {
        return Err(ValidationError::AngleOutOfRange {
            field,
            value,
            min: -limit,
            max: limit,
        });
    }
    Ok(())
}

fn euler(yaw: f64, pitch: f64, roll: f64) -> Result<(), ValidationError> {
    angle("yaw_rad", yaw, TAU)?;
    angle("pitch_rad", pitch, FRAC_PI_2 + PITCH_SLACK_RAD)?;
    angle("roll_rad", roll, TAU)
}

impl Camera {
    /// Checks the intrinsics.
    pub fn validate(&self) -> Result<(), ValidationError> {
        finite("focal_length_m", self.focal_length_m)?;
        finite("pixel_pitch_m", self.pixel_pitch_m[0])?;
        finite("pixel_pitch_m", self.pixel_pitch_m[1])?;
        finite("principal_point_px", self.principal_point_px[0])?;
        finite("principal_point_px", self.principal_point_px[1])?;
        if self.focal_length_m <= 0.0 {
            return Err(ValidationError::NonPositiveFocalLength(self.focal_length_m));
        }
        if self.pixel_pitch_m.iter().any(|p| *p <= 0.0) {
            return Err(ValidationError::NonPositivePixelPitch(self.pixel_pitch_m));
        }
        if self.resolution_px.contains(&0) {
            return Err(ValidationError::ZeroResolution(self.resolution_px));
        }
        let inside = |c: f64, n: u32| (-0.5..=f64::from(n) - 0.5).contains(&c);
        if !inside(self.principal_point_px[0], self.resolution_px[0])
            || !inside(self.principal_point_px[1], self.resolution_px[1])
        {
            return Err(ValidationError::PrincipalPointOutsideImage {
                point: self.principal_point_px,
                resolution: self.resolution_px,
            });
        }
        Ok(())
    }
}

impl Mount {
    /// Checks the lever arm.
    pub fn validate(&self) -> Result<(), ValidationError> {
        for v in self.lever_arm_m {
            finite("lever_arm_m", v)?;
        }
        let norm = self.lever_arm_m.iter().map(|v| v * v).sum::<f64>().sqrt();
        if norm > MAX_LEVER_ARM_M {
            return Err(ValidationError::LeverArmTooLong(self.lever_arm_m));
        }
        Ok(())
    }
}

impl Attitude {
    /// Checks the Euler angles.
    pub fn validate(&self) -> Result<(), ValidationError> {
        euler(self.yaw_rad, self.pitch_rad, self.roll_rad)
    }
}

impl Gimbal {
    /// Checks the Euler angles.
    pub fn validate(&self) -> Result<(), ValidationError> {
        euler(self.yaw_rad, self.pitch_rad, self.roll_rad)
    }
}

impl Geo {
    /// Checks the fix.
    pub fn validate(&self) -> Result<(), ValidationError> {
        finite("lat_deg", self.lat_deg)?;
        finite("lon_deg", self.lon_deg)?;
        finite("alt_m", self.alt_m)?;
        if !(-90.0..=90.0).contains(&self.lat_deg) {
            return Err(ValidationError::LatitudeOutOfRange(self.lat_deg));
        }
        if !(-180.0..=180.0).contains(&self.lon_deg) {
            return Err(ValidationError::LongitudeOutOfRange(self.lon_deg));
        }
        if !(MIN_ALT_M..=MAX_ALT_M).contains(&self.alt_m) {
            return Err(ValidationError::AltitudeOutOfRange(self.alt_m));
        }
        if let Some(v) = self.vel_ned_mps {
            for c in v {
                finite("vel_ned_mps", c)?;
            }
        }
        for (field, acc) in [("h_acc_m", self.h_acc_m), ("v_acc_m", self.v_acc_m)] {
            if let Some(value) = acc {
                finite(field, value)?;
                if value < 0.0 {
                    return Err(ValidationError::NegativeAccuracy { field, value });
                }
            }
        }
        Ok(())
    }
}

impl Track {
    /// Checks the pixel (whether it lies inside the image needs the camera; the engine
    /// checks that).
    pub fn validate(&self) -> Result<(), ValidationError> {
        finite("pixel", self.pixel[0])?;
        finite("pixel", self.pixel[1])?;
        if self.target == self.vehicle {
            return Err(ValidationError::SelfTarget(self.vehicle.to_string()));
        }
        Ok(())
    }
}

impl Message {
    /// Checks whichever message this is.
    pub fn validate(&self) -> Result<(), ValidationError> {
        match self {
            Self::Camera(m) => m.validate(),
            Self::Mount(m) => m.validate(),
            Self::Attitude(m) => m.validate(),
            Self::Gimbal(m) => m.validate(),
            Self::Geo(m) => m.validate(),
            Self::Track(m) => m.validate(),
        }
    }
}
