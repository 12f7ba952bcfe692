//! The pointing rule against hand-computed cases, and against an independent forward
//! model: the gimbal turned by the command, its optical axis traced in ECEF.

use boresight_engine::rotation::wrap_pi;
use nalgebra::{Matrix3, UnitQuaternion};
use proptest::prelude::*;

use super::*;
use crate::config::YawFrame;

const FRAMES: [GimbalFrame; 3] = [
    GimbalFrame::PodBase,
    GimbalFrame::HorizonVehicleYaw,
    GimbalFrame::HorizonEarthYaw,
];

fn deg(d: f64) -> f64 {
    d.to_radians()
}

/// Attitude `R_body_ned` from yaw, pitch, roll in degrees, through nalgebra's own
/// (active, `R_ned_body = Rz·Ry·Rx`) convention rather than the engine's.
fn attitude(yaw_deg: f64, pitch_deg: f64, roll_deg: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(deg(roll_deg), deg(pitch_deg), deg(yaw_deg)).inverse()
}

fn pose(body_from_ned: UnitQuaternion<f64>, lever_arm_body_m: [f64; 3]) -> VehiclePose {
    VehiclePose {
        antenna: Geodetic::from_degrees(31.46, 104.68, 1200.0),
        body_from_ned,
        lever_arm_body_m: Vector3::from(lever_arm_body_m),
    }
}

fn command(
    frame: GimbalFrame,
    calibration: &Rotation3<f64>,
    pose: &VehiclePose,
    target: &Geodetic,
) -> PitchYaw {
    pitch_yaw(frame, calibration, pose, target, GeodesyModel::Wgs84)
}

/// |a − b| of two angles, wrapped.
fn off(a: f64, b: f64) -> f64 {
    wrap_pi(a - b).abs()
}

// The hand-computed cases are exact up to rounding: 1e-12 rad is ~1000 ulps of π.
const EXACT_RAD: f64 = 1e-12;

#[test]
fn no_installation_error_in_level_flight_gives_the_plain_azimuth_and_elevation() {
    // 1 km north, 1 km east, 1 km below the antenna (NED at the antenna): azimuth 45°,
    // elevation −atan(1/√2) = −35.26°. Heading 30°: 15° right of the nose.
    for heading_deg in [0.0, 30.0, -150.0] {
        let pose = pose(attitude(heading_deg, 0.0, 0.0), [0.0; 3]);
        let target = pose
            .antenna
            .offset_ned(&Vector3::new(1000.0, 1000.0, 1000.0));
        let elevation = -(1.0f64).atan2(2f64.sqrt());
        for frame in FRAMES {
            let c = command(frame, &Rotation3::identity(), &pose, &target);
            let azimuth = match frame {
                GimbalFrame::HorizonEarthYaw => deg(45.0),
                GimbalFrame::PodBase | GimbalFrame::HorizonVehicleYaw => deg(45.0 - heading_deg),
            };
            assert!(off(c.angles.yaw_rad, azimuth) < 1e-9, "{frame:?} {c:?}");
            assert!(off(c.angles.pitch_rad, elevation) < 1e-9, "{frame:?} {c:?}");
            // Without an installation error the compensation changes nothing.
            assert_eq!(c.angles, c.uncompensated, "{frame:?}");
        }
    }
}

#[test]
fn a_pure_yaw_error_shifts_the_commanded_yaw_by_exactly_that() {
    // MODEL.md: a pod turned δ right sees everything δ further left, so it must be
    // commanded δ less; the elevation is untouched (the rotation is about the vertical
    // in level flight, and about the horizon frame's vertical always).
    let delta = deg(1.7);
    let error = Rotation3::from_axis_angle(&Vector3::z_axis(), delta).inverse();
    for frame in FRAMES {
        for (n, e, d) in [
            (2000.0, -300.0, 400.0),
            (-50.0, 800.0, 10.0),
            (10.0, 0.0, 3000.0),
        ] {
            let pose = pose(attitude(-72.0, 0.0, 0.0), [0.0; 3]);
            let target = pose.antenna.offset_ned(&Vector3::new(n, e, d));
            let c = command(frame, &error, &pose, &target);
            assert!(
                off(c.angles.yaw_rad, c.uncompensated.yaw_rad - delta) < EXACT_RAD,
                "{frame:?} {c:?}"
            );
            assert!(
                (c.angles.pitch_rad - c.uncompensated.pitch_rad).abs() < EXACT_RAD,
                "{frame:?} {c:?}"
            );
        }
    }
}

#[test]
fn a_pure_pitch_error_lowers_a_target_dead_ahead_by_exactly_that() {
    let theta = deg(-2.3);
    let error = Rotation3::from_axis_angle(&Vector3::y_axis(), theta).inverse();
    let pose = pose(UnitQuaternion::identity(), [0.0; 3]);
    let target = pose.antenna.offset_ned(&Vector3::new(1500.0, 0.0, 200.0));
    for frame in FRAMES {
        let c = command(frame, &error, &pose, &target);
        assert!(c.angles.yaw_rad.abs() < EXACT_RAD, "{frame:?} {c:?}");
        assert!(
            (c.angles.pitch_rad - (c.uncompensated.pitch_rad - theta)).abs() < EXACT_RAD,
            "{frame:?} {c:?}"
        );
    }
}

#[test]
fn the_lever_arm_moves_the_origin_of_the_line_of_sight_to_the_pod() {
    // The target is 100 m straight below the antenna, the pod 10 m ahead of it (nose
    // north): seen from the pod it is behind (azimuth 180°) and atan(100/10) down.
    let pose = pose(UnitQuaternion::identity(), [10.0, 0.0, 0.0]);
    let target = pose.antenna.offset_ned(&Vector3::new(0.0, 0.0, 100.0));
    // A horizon-stabilised gimbal levels at the pod, whose vertical is turned from the
    // antenna's by 10 m over the meridian's radius of curvature (plus height): the
    // target, south of the pod, is that much further below its horizon.
    let lat = pose.antenna.lat_rad;
    let meridian_m = WGS84_A_M * (1.0 - e2()) / (1.0 - e2() * lat.sin().powi(2)).powf(1.5);
    let tilt_rad = 10.0 / (meridian_m + pose.antenna.alt_m);
    for frame in FRAMES {
        let c = command(frame, &Rotation3::identity(), &pose, &target);
        let pitch_rad = match frame {
            GimbalFrame::PodBase => -(100.0f64).atan2(10.0),
            _ => -(100.0f64).atan2(10.0) - tilt_rad,
        };
        assert!(off(c.angles.yaw_rad, deg(180.0)) < 1e-9, "{frame:?} {c:?}");
        assert!(off(c.angles.pitch_rad, pitch_rad) < 1e-9, "{frame:?} {c:?}");
    }
}

#[test]
fn horizon_stabilised_angles_ignore_roll_and_pitch_a_pod_base_does_not() {
    let target_at =
        |pose: &VehiclePose| pose.antenna.offset_ned(&Vector3::new(900.0, 400.0, 500.0));
    let level = pose(attitude(20.0, 0.0, 0.0), [0.0; 3]);
    let banked = pose(attitude(20.0, 8.0, -25.0), [0.0; 3]);
    let (t_level, t_banked) = (target_at(&level), target_at(&banked));
    for frame in [GimbalFrame::HorizonVehicleYaw, GimbalFrame::HorizonEarthYaw] {
        let a = command(frame, &Rotation3::identity(), &level, &t_level).angles;
        let b = command(frame, &Rotation3::identity(), &banked, &t_banked).angles;
        assert!(off(a.yaw_rad, b.yaw_rad) < EXACT_RAD && off(a.pitch_rad, b.pitch_rad) < EXACT_RAD);
    }
    let a = command(
        GimbalFrame::PodBase,
        &Rotation3::identity(),
        &level,
        &t_level,
    )
    .angles;
    let b = command(
        GimbalFrame::PodBase,
        &Rotation3::identity(),
        &banked,
        &t_banked,
    )
    .angles;
    assert!(off(a.yaw_rad, b.yaw_rad) > deg(1.0) || off(a.pitch_rad, b.pitch_rad) > deg(1.0));
}

#[test]
fn each_frame_has_the_flags_of_the_gimbal_protocol() {
    // GIMBAL_MANAGER_FLAGS of the MAVLink common dialect: ROLL_LOCK 4, PITCH_LOCK 8,
    // YAW_LOCK 16, YAW_IN_VEHICLE_FRAME 32, YAW_IN_EARTH_FRAME 64.
    assert_eq!(GimbalFrame::PodBase.flags().bits(), 32);
    assert_eq!(GimbalFrame::HorizonVehicleYaw.flags().bits(), 4 | 8 | 32);
    assert_eq!(GimbalFrame::HorizonEarthYaw.flags().bits(), 4 | 8 | 16 | 64);

    let horizon = GimbalKind::HorizonStabilised {
        yaw_frame: YawFrame::FromFlags,
        reference_vehicle: None,
    };
    assert_eq!(
        GimbalFrame::of(&GimbalKind::JointAngles, None),
        Some(GimbalFrame::PodBase)
    );
    assert_eq!(
        GimbalFrame::of(&horizon, Some(true)),
        Some(GimbalFrame::HorizonEarthYaw)
    );
    assert_eq!(
        GimbalFrame::of(&horizon, Some(false)),
        Some(GimbalFrame::HorizonVehicleYaw)
    );
    // Before the gimbal has said its yaw frame there is nothing to aim in.
    assert_eq!(GimbalFrame::of(&horizon, None), None);
}

#[test]
fn the_message_carries_the_angles_to_the_gimbal_manager() {
    let c = PitchYaw {
        frame: GimbalFrame::HorizonEarthYaw,
        angles: PointingAngles {
            yaw_rad: 1.25,
            pitch_rad: -0.5,
        },
        uncompensated: PointingAngles {
            yaw_rad: 0.0,
            pitch_rad: 0.0,
        },
    };
    let MavMessage::GIMBAL_MANAGER_SET_PITCHYAW(m) = c.message(7, 154) else {
        panic!("not a GIMBAL_MANAGER_SET_PITCHYAW");
    };
    assert_eq!(
        (m.target_system, m.target_component, m.gimbal_device_id),
        (7, 1, 154)
    );
    assert_eq!((m.yaw, m.pitch), (1.25, -0.5));
    assert!(m.yaw_rate.is_nan() && m.pitch_rate.is_nan());
    assert_eq!(m.flags, GimbalFrame::HorizonEarthYaw.flags());
}

#[test]
fn a_horizon_gimbal_is_aimed_in_the_frame_its_reference_vehicle_was_calibrated_in() {
    // The bridge publishes a horizon-stabilised gimbal's reference vehicle with attitude
    // Rz(ψ) (or identity) and position = pod centre, no lever arm; its calibration E is
    // estimated there. Aiming that reference pose as if it were a pod base must give the
    // same angles as aiming the vehicle's own pose in the horizon frame.
    let body_from_ned = attitude(63.0, 7.0, -19.0);
    let pose = pose(body_from_ned, [0.7, -0.2, 0.4]);
    let e = Rotation3::from_euler_angles(deg(0.3), deg(-0.4), deg(1.2)).inverse();
    let target = pose
        .antenna
        .offset_ned(&Vector3::new(-1200.0, 2100.0, 900.0));
    let pod = pose
        .antenna
        .offset_ned(&(body_from_ned.inverse() * pose.lever_arm_body_m));
    for (frame, yaw_deg) in [
        (GimbalFrame::HorizonVehicleYaw, 63.0),
        (GimbalFrame::HorizonEarthYaw, 0.0),
    ] {
        let reference = VehiclePose {
            antenna: pod,
            body_from_ned: attitude(yaw_deg, 0.0, 0.0),
            lever_arm_body_m: Vector3::zeros(),
        };
        let ours = command(frame, &e, &pose, &target).angles;
        let theirs = command(GimbalFrame::PodBase, &e, &reference, &target).angles;
        assert!(off(ours.yaw_rad, theirs.yaw_rad) < 1e-11, "{frame:?}");
        assert!(off(ours.pitch_rad, theirs.pitch_rad) < 1e-11, "{frame:?}");
    }
}

// The independent forward model: textbook WGS84 and nalgebra's active rotations.

const WGS84_A_M: f64 = 6_378_137.0;
const WGS84_F: f64 = 1.0 / 298.257_223_563;

fn e2() -> f64 {
    WGS84_F * (2.0 - WGS84_F)
}

fn ecef_m(lat_rad: f64, lon_rad: f64, h_m: f64) -> Vector3<f64> {
    let n = WGS84_A_M / (1.0 - e2() * lat_rad.sin().powi(2)).sqrt();
    Vector3::new(
        (n + h_m) * lat_rad.cos() * lon_rad.cos(),
        (n + h_m) * lat_rad.cos() * lon_rad.sin(),
        (n * (1.0 - e2()) + h_m) * lat_rad.sin(),
    )
}

/// Geodetic latitude and longitude of an ECEF point near the surface (fixed-point
/// iteration on the latitude; 10 rounds are far below a nanoradian at these heights).
fn lat_lon(p: &Vector3<f64>) -> (f64, f64) {
    let q = p.x.hypot(p.y);
    let mut lat = p.z.atan2(q * (1.0 - e2()));
    for _ in 0..10 {
        let n = WGS84_A_M / (1.0 - e2() * lat.sin().powi(2)).sqrt();
        let h = q / lat.cos() - n;
        lat = p.z.atan2(q * (1.0 - e2() * n / (n + h)));
    }
    (lat, p.y.atan2(p.x))
}

/// Columns: the local north, east and down unit vectors in ECEF.
fn ecef_from_ned(lat_rad: f64, lon_rad: f64) -> Matrix3<f64> {
    let (sl, cl) = lat_rad.sin_cos();
    let (so, co) = lon_rad.sin_cos();
    Matrix3::new(
        -sl * co,
        -so,
        -cl * co, //
        -sl * so,
        co,
        -cl * so, //
        cl,
        0.0,
        -sl,
    )
}

/// A flight state and a physical gimbal with its true errors; everything as active
/// rotations (`a_from_b` maps b-coordinates into a).
#[derive(Debug, Clone)]
struct World {
    lat_deg: f64,
    lon_deg: f64,
    alt_m: f64,
    /// Vehicle yaw, pitch, roll, degrees.
    attitude_deg: [f64; 3],
    lever_arm_body_m: [f64; 3],
    /// The true error of the gimbal's frame (pod installation, or horizon reference),
    /// yaw, pitch, roll in degrees.
    error_deg: [f64; 3],
    /// The target, NED metres from the antenna.
    target_ned_m: [f64; 3],
}

impl World {
    fn ned_from_body(&self) -> Rotation3<f64> {
        let [y, p, r] = self.attitude_deg.map(deg);
        Rotation3::from_euler_angles(r, p, y)
    }

    /// The gimbal's actual frame in its nominal one: `body_from_pod` or `Gnom_from_G`.
    fn nominal_from_actual(&self) -> Rotation3<f64> {
        let [y, p, r] = self.error_deg.map(deg);
        Rotation3::from_euler_angles(r, p, y)
    }

    fn antenna_ecef(&self) -> Vector3<f64> {
        ecef_m(deg(self.lat_deg), deg(self.lon_deg), self.alt_m)
    }

    fn target_ecef(&self) -> Vector3<f64> {
        self.antenna_ecef()
            + ecef_from_ned(deg(self.lat_deg), deg(self.lon_deg)) * Vector3::from(self.target_ned_m)
    }

    fn pod_ecef(&self) -> Vector3<f64> {
        self.antenna_ecef()
            + ecef_from_ned(deg(self.lat_deg), deg(self.lon_deg))
                * (self.ned_from_body() * Vector3::from(self.lever_arm_body_m))
    }

    /// The optical axis (camera X) in ECEF once the gimbal has turned to `(yaw, pitch)`
    /// in its frame: the pod base, or the horizon frame levelled at the pod centre with
    /// north or the vehicle heading as yaw zero.
    fn optical_axis_ecef(&self, frame: GimbalFrame, yaw_rad: f64, pitch_rad: f64) -> Vector3<f64> {
        let frame_from_cam = Rotation3::from_euler_angles(0.0, pitch_rad, yaw_rad);
        let in_frame = self.nominal_from_actual() * (frame_from_cam * Vector3::x());
        match frame {
            GimbalFrame::PodBase => {
                ecef_from_ned(deg(self.lat_deg), deg(self.lon_deg))
                    * (self.ned_from_body() * in_frame)
            }
            GimbalFrame::HorizonVehicleYaw | GimbalFrame::HorizonEarthYaw => {
                let heading = if frame == GimbalFrame::HorizonVehicleYaw {
                    // The heading: the azimuth of the nose's horizontal projection.
                    let nose = self.ned_from_body() * Vector3::x();
                    nose.y.atan2(nose.x)
                } else {
                    0.0
                };
                let (lat, lon) = lat_lon(&self.pod_ecef());
                ecef_from_ned(lat, lon)
                    * (Rotation3::from_axis_angle(&Vector3::z_axis(), heading) * in_frame)
            }
        }
    }

    /// The angle between the optical axis and the direction to the target, radians.
    fn miss_rad(&self, frame: GimbalFrame, yaw_rad: f64, pitch_rad: f64) -> f64 {
        let axis = self.optical_axis_ecef(frame, yaw_rad, pitch_rad);
        let sight = self.target_ecef() - self.pod_ecef();
        // Not acos of the dot product: it cannot resolve angles below ~1e-8 rad.
        axis.cross(&sight).norm().atan2(axis.dot(&sight))
    }

    /// What the rule is given: the vehicle's pose, the calibration (the inverse of the
    /// true error), the target as a geocoordinate.
    fn inputs(&self) -> (VehiclePose, Rotation3<f64>, Geodetic) {
        let (lat, lon) = lat_lon(&self.target_ecef());
        let target_alt_m = {
            let t = self.target_ecef();
            let n = WGS84_A_M / (1.0 - e2() * lat.sin().powi(2)).sqrt();
            t.x.hypot(t.y) / lat.cos() - n
        };
        let pose = VehiclePose {
            antenna: Geodetic::from_degrees(self.lat_deg, self.lon_deg, self.alt_m),
            body_from_ned: UnitQuaternion::from_rotation_matrix(&self.ned_from_body().inverse()),
            lever_arm_body_m: Vector3::from(self.lever_arm_body_m),
        };
        let target = Geodetic {
            lat_rad: lat,
            lon_rad: lon,
            alt_m: target_alt_m,
        };
        (pose, self.nominal_from_actual().inverse(), target)
    }
}

fn world() -> impl Strategy<Value = World> {
    (
        (-80.0..80.0f64, -180.0..180.0f64, -100.0..5000.0f64),
        (-180.0..180.0f64, -40.0..40.0f64, -60.0..60.0f64),
        prop::array::uniform3(-2.0..2.0f64),
        (-6.0..6.0f64, -6.0..6.0f64, -6.0..6.0f64),
        (-5000.0..5000.0f64, -5000.0..5000.0f64, -3000.0..3000.0f64),
    )
        .prop_filter("target at least 50 m away", |w| {
            let (n, e, d) = w.4;
            (n * n + e * e + d * d).sqrt() > 50.0
        })
        .prop_map(|(geo, att, lever, err, t)| World {
            lat_deg: geo.0,
            lon_deg: geo.1,
            alt_m: geo.2,
            attitude_deg: [att.0, att.1, att.2],
            lever_arm_body_m: lever,
            error_deg: [err.0, err.1, err.2],
            target_ned_m: [t.0, t.1, t.2],
        })
}

fn frame() -> impl Strategy<Value = GimbalFrame> {
    prop::sample::select(FRAMES.to_vec())
}

// Tolerances. The forward model and the rule compute the same geometry by different
// routes (textbook ECEF and an iterated inverse here; map_3d's closed forms, the engine's
// Euler code and quaternions there): their rounding differs by ~1e-16 relative at
// 6.4e6 m, i.e. nanometres, ≲ 1e-11 rad at the 50 m minimum range (measured: below 4e-12 rad
// in runs of 512 cases). 1e-9 rad (6e-8°) leaves that margin and is still a million times
// below any frame or sign error (the errors drawn are up to 6°, ~0.1 rad).
const FORWARD_RAD: f64 = 1e-9;
// The message carries f32 angles: each is off by at most half an ulp at π, 1.2e-7 rad.
const MESSAGE_RAD: f64 = 4e-7;

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn the_command_puts_the_target_on_the_optical_axis(w in world(), frame in frame()) {
        let (pose, calibration, target) = w.inputs();
        let c = pitch_yaw(frame, &calibration, &pose, &target, GeodesyModel::Wgs84);
        prop_assert!(c.angles.yaw_rad.is_finite() && c.angles.pitch_rad.is_finite());
        let miss = w.miss_rad(frame, c.angles.yaw_rad, c.angles.pitch_rad);
        prop_assert!(miss < FORWARD_RAD, "{frame:?} misses by {miss:e} rad: {c:?}");

        // What actually goes on the wire.
        let MavMessage::GIMBAL_MANAGER_SET_PITCHYAW(m) = c.message(1, 154) else {
            unreachable!("the rule builds GIMBAL_MANAGER_SET_PITCHYAW");
        };
        let miss = w.miss_rad(frame, f64::from(m.yaw), f64::from(m.pitch));
        prop_assert!(miss < MESSAGE_RAD, "{frame:?} f32 command misses by {miss:e} rad");

        // The uncompensated command is the plain one: it misses by at most the error
        // (a rotation's angle is at most the sum of its Euler angles'; by less when the
        // error turns about the line of sight).
        let error_rad = w.error_deg.iter().map(|d| deg(d.abs())).sum::<f64>();
        let raw = w.miss_rad(frame, c.uncompensated.yaw_rad, c.uncompensated.pitch_rad);
        prop_assert!(raw <= error_rad + 1e-9, "raw {raw:e} > error {error_rad:e}");
    }
}
