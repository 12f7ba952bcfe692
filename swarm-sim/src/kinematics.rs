//! True vehicle state at an instant: exact WGS84 position, NED velocity and attitude.
//!
//! Velocity and acceleration come from central differences of the ECEF position, rotated
//! into the NED frame at the vehicle, so attitude is referred to the vehicle's own local
//! level (not the origin's), as MODEL.md requires.

use nalgebra::{Matrix3, Vector3};

use crate::geodesy::{Geodetic, LocalFrame, ned_from_ecef};
use crate::rotation::from_euler_321;
use crate::scenario::VehicleKind;
use crate::trajectory::Trajectory;

/// Standard gravity, m/s².
pub const GRAVITY_MPS2: f64 = 9.806_65;

/// Step of the central differences, s. Small enough to resolve a roll-in within a
/// tenth of a second, large enough that ECEF rounding (~1e-9 m) stays far below 1e-4 m/s².
const DIFF_STEP_S: f64 = 0.02;

/// Half-width of the window over which attitude is derived, s. Trajectories are built
/// from straight lines and arcs, so their acceleration steps at every junction; deriving
/// attitude from a second difference over ±0.75 s ramps a roll-in (or a take-off
/// rotation) over 1.5 s, as a real airframe's finite roll rate would, while changing a
/// steady turn's bank by less than 0.1 % (sin(ωH)/ωH).
const ATTITUDE_HALF_WINDOW_S: f64 = 0.75;

/// Horizontal air speed below which the heading is taken from the trajectory.
const MIN_AIRSPEED_MPS: f64 = 1.0;

/// The truth about one vehicle at one instant.
#[derive(Clone, Copy, Debug)]
pub struct VehicleState {
    /// Position of the GNSS antenna.
    pub geodetic: Geodetic,
    /// The same, ECEF, m.
    pub ecef_m: Vector3<f64>,
    /// Ground velocity, NED at the vehicle, m/s.
    pub vel_ned_mps: Vector3<f64>,
    /// `R_body_ned` at the vehicle.
    pub body_from_ned: Matrix3<f64>,
}

/// Position and attitude at one instant (a [`VehicleState`] without the velocity).
#[derive(Clone, Copy, Debug)]
pub struct VehiclePose {
    /// Position of the GNSS antenna.
    pub geodetic: Geodetic,
    /// The same, ECEF, m.
    pub ecef_m: Vector3<f64>,
    /// `R_body_ned` at the vehicle.
    pub body_from_ned: Matrix3<f64>,
}

/// Everything needed to evaluate one vehicle's truth.
#[derive(Clone, Debug)]
pub struct VehicleModel {
    /// Kind (decides the attitude law).
    pub kind: VehicleKind,
    /// Its trajectory.
    pub trajectory: Trajectory,
    /// Fixed-wing angle of attack, rad.
    pub angle_of_attack_rad: f64,
    /// Fixed-wing sideslip in turns: the nose is yawed into the turn by this times the
    /// bank angle (0 = perfectly coordinated). A steady turn then has a constant
    /// heading-minus-course offset, which is what biases a course-reporting autopilot in
    /// circling flight but not in level flight (the paper's explanation of Table 2).
    pub sideslip_per_bank: f64,
    /// The scenario frame.
    pub frame: LocalFrame,
    /// Steady wind, NED, m/s.
    pub wind_ned_mps: Vector3<f64>,
}

impl VehicleModel {
    /// The vehicle's geodetic position at `t_s` (no derivatives: cheap).
    pub fn geodetic(&self, t_s: f64) -> Geodetic {
        self.frame.to_geodetic(&self.trajectory.position_m(t_s))
    }

    /// Full state at `t_s`.
    pub fn state(&self, t_s: f64) -> VehicleState {
        let (pose, ned_from_ecef_here) = self.pose_and_ned(t_s);
        let before = self.geodetic(t_s - DIFF_STEP_S).to_ecef() - pose.ecef_m;
        let after = self.geodetic(t_s + DIFF_STEP_S).to_ecef() - pose.ecef_m;
        let vel_ned_mps = ned_from_ecef_here * (after - before) / (2.0 * DIFF_STEP_S);
        VehicleState {
            geodetic: pose.geodetic,
            ecef_m: pose.ecef_m,
            vel_ned_mps,
            body_from_ned: pose.body_from_ned,
        }
    }

    /// Position and attitude at `t_s`, without the velocity: what a camera frame or an
    /// attitude sample needs, for three positions evaluated instead of five. Exactly
    /// [`VehicleModel::state`]'s values.
    pub fn pose(&self, t_s: f64) -> VehiclePose {
        self.pose_and_ned(t_s).0
    }

    fn pose_and_ned(&self, t_s: f64) -> (VehiclePose, Matrix3<f64>) {
        let geodetic = self.geodetic(t_s);
        let ecef_m = geodetic.to_ecef();
        let ned_from_ecef_here = ned_from_ecef(geodetic.lat_rad, geodetic.lon_rad);
        let h = ATTITUDE_HALF_WINDOW_S;
        let before = self.geodetic(t_s - h).to_ecef() - ecef_m;
        let after = self.geodetic(t_s + h).to_ecef() - ecef_m;
        let smooth_vel = ned_from_ecef_here * (after - before) / (2.0 * h);
        let smooth_acc = ned_from_ecef_here * (after + before) / (h * h);
        let body_from_ned = self.attitude(t_s, &smooth_vel, &smooth_acc);
        (
            VehiclePose {
                geodetic,
                ecef_m,
                body_from_ned,
            },
            ned_from_ecef_here,
        )
    }

    fn attitude(&self, t_s: f64, vel: &Vector3<f64>, acc: &Vector3<f64>) -> Matrix3<f64> {
        let hint = self.trajectory.heading_hint_rad(t_s);
        // Direction of apparent gravity ("down" felt on board): −(a − g)/|a − g|.
        let specific = acc - Vector3::new(0.0, 0.0, GRAVITY_MPS2);
        let felt_down = -specific / specific.norm().max(1e-9);
        match self.kind {
            VehicleKind::Marker => Matrix3::identity(),
            VehicleKind::Ground => {
                let yaw = if vel.xy().norm() > MIN_AIRSPEED_MPS {
                    vel.y.atan2(vel.x)
                } else {
                    hint
                };
                from_euler_321(yaw, 0.0, 0.0)
            }
            VehicleKind::Rotary => {
                let yaw = if self.trajectory.commanded_yaw() || vel.xy().norm() < MIN_AIRSPEED_MPS {
                    hint
                } else {
                    vel.y.atan2(vel.x)
                };
                // Tilt the body down axis onto the felt-down direction (thrust makes the
                // acceleration): in the heading frame z_b = (cφ·sθ, −sφ, cφ·cθ).
                let u = from_euler_321(yaw, 0.0, 0.0) * felt_down;
                let roll = (-u.y).clamp(-1.0, 1.0).asin();
                let pitch = u.x.atan2(u.z);
                from_euler_321(yaw, pitch, roll)
            }
            VehicleKind::FixedWing => {
                let Some(airborne_s) = self.trajectory.airborne_for_s(t_s) else {
                    return from_euler_321(hint, 0.0, 0.0);
                };
                // The nose comes up to the angle of attack over the rotation, not at once.
                let alpha = self.angle_of_attack_rad
                    * (airborne_s / (2.0 * ATTITUDE_HALF_WINDOW_S)).min(1.0);
                // Nose along the air velocity (no sideslip), pitch = flight path + α, and
                // the bank that puts the felt gravity in the body x–z plane (coordinated).
                let air = vel - self.wind_ned_mps;
                let yaw = if air.xy().norm() > MIN_AIRSPEED_MPS {
                    air.y.atan2(air.x)
                } else {
                    hint
                };
                let gamma = (-air.z).atan2(air.xy().norm());
                let pitch = gamma + alpha;
                let u = from_euler_321(yaw, pitch, 0.0) * felt_down;
                let roll = (-u.y).atan2(u.z);
                if self.sideslip_per_bank == 0.0 {
                    return from_euler_321(yaw, pitch, roll);
                }
                let yaw = yaw + self.sideslip_per_bank * roll;
                let u = from_euler_321(yaw, pitch, 0.0) * felt_down;
                from_euler_321(yaw, pitch, (-u.y).atan2(u.z))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::to_euler_321;
    use crate::scenario::{TrajectorySpec, TurnDirection};

    fn frame() -> LocalFrame {
        LocalFrame::new(Geodetic {
            lat_rad: 31.46f64.to_radians(),
            lon_rad: 104.68f64.to_radians(),
            height_m: 500.0,
        })
    }

    #[test]
    fn coordinated_orbit_has_the_right_bank() {
        let spec = TrajectorySpec::Orbit {
            centre_m: [0.0, 0.0, 200.0],
            radius_m: 400.0,
            speed_mps: 25.0,
            direction: TurnDirection::Cw,
            start_bearing_deg: 0.0,
        };
        let model = VehicleModel {
            kind: VehicleKind::FixedWing,
            trajectory: Trajectory::new(&spec, None),
            angle_of_attack_rad: 0.0,
            sideslip_per_bank: 0.0,
            frame: frame(),
            wind_ned_mps: Vector3::zeros(),
        };
        let s = model.state(10.0);
        let [_, pitch, roll] = to_euler_321(&s.body_from_ned);
        let expected = (25.0f64 * 25.0 / (400.0 * GRAVITY_MPS2)).atan();
        assert!((roll - expected).abs() < 1e-4, "roll {roll} vs {expected}");
        assert!(pitch.abs() < 1e-4);
        assert!((s.vel_ned_mps.norm() - 25.0).abs() < 1e-3);
    }

    #[test]
    fn crosswind_crabs_the_nose_into_the_wind() {
        let spec = TrajectorySpec::LevelPass {
            start_m: [0.0, 0.0, 200.0],
            course_deg: 0.0,
            speed_mps: 25.0,
        };
        let model = VehicleModel {
            kind: VehicleKind::FixedWing,
            trajectory: Trajectory::new(&spec, None),
            angle_of_attack_rad: 0.0,
            sideslip_per_bank: 0.0,
            frame: frame(),
            wind_ned_mps: Vector3::new(0.0, 5.0, 0.0),
        };
        let [yaw, _, roll] = to_euler_321(&model.state(5.0).body_from_ned);
        assert!((yaw - (-5.0f64 / 25.0).atan()).abs() < 1e-3, "{yaw}");
        assert!(roll.abs() < 1e-4);
    }
}
