//! Compensation: pointing at a geocoordinate and geolocating a tracked pixel, checked
//! against a forward projection built from the model equations.

mod common;

use boresight_engine::camera::CameraModel;
use boresight_engine::compensate::{VehiclePose, geolocate, pointing_angles};
use boresight_engine::geodesy::{GeodesyModel, Geodetic};
use boresight_engine::rotation::from_euler_321;
use nalgebra::{UnitQuaternion, Vector3};

fn camera() -> CameraModel {
    CameraModel {
        focal_length_m: 0.025,
        pixel_pitch_m: [2.9e-6, 2.9e-6],
        resolution_px: [1920, 1080],
        principal_point_px: [959.5, 539.5],
    }
}

fn pose() -> VehiclePose {
    VehiclePose {
        antenna: Geodetic::from_degrees(31.46, 104.68, 1200.0),
        body_from_ned: UnitQuaternion::from_rotation_matrix(&from_euler_321(0.6, 0.05, -0.2)),
        lever_arm_body_m: Vector3::new(0.8, 0.0, 0.2),
    }
}

#[test]
fn pointing_with_the_true_calibration_centres_the_target() {
    let pose = pose();
    let pod_from_body = from_euler_321(4f64.to_radians(), -8f64.to_radians(), 2f64.to_radians());
    let target = pose
        .antenna
        .offset_ned(&Vector3::new(1500.0, 700.0, 1150.0));
    let angles = pointing_angles(&pod_from_body, &pose, &target, GeodesyModel::Wgs84);
    let cam_from_pod = from_euler_321(angles.yaw_rad, angles.pitch_rad, 0.0);
    // Forward model: where the target really appears with those gimbal angles.
    let l_body = pose.body_from_ned * pose.antenna.ned_to(&target, GeodesyModel::Wgs84)
        - pose.lever_arm_body_m;
    let dir_cam = cam_from_pod * pod_from_body * l_body;
    let pixel = camera().project(&dir_cam).unwrap();
    assert!(
        (pixel[0] - 959.5).abs() < 1e-6 && (pixel[1] - 539.5).abs() < 1e-6,
        "{pixel:?}"
    );

    // Uncompensated (identity) pointing misses by the installation error: ~9° is far
    // outside a 25 mm lens's ±6.3° half field of view along u.
    let naive = pointing_angles(
        &nalgebra::Rotation3::identity(),
        &pose,
        &target,
        GeodesyModel::Wgs84,
    );
    let miss = from_euler_321(naive.yaw_rad, naive.pitch_rad, 0.0) * pod_from_body * l_body;
    assert!(
        camera()
            .project(&miss)
            .is_none_or(|p| !camera().contains(p))
    );
}

#[test]
fn geolocation_inverts_the_projection() {
    let pose = pose();
    let pod_from_body = from_euler_321(-3f64.to_radians(), 5f64.to_radians(), 1f64.to_radians());
    let cam_from_pod = from_euler_321(0.3, -0.5, 0.0);
    for ned in [
        Vector3::new(900.0, 400.0, 1180.0),
        Vector3::new(2600.0, -300.0, 1250.0),
        Vector3::new(300.0, 50.0, 1100.0),
    ] {
        let target = pose.antenna.offset_ned(&ned);
        let l_body = pose.body_from_ned * pose.antenna.ned_to(&target, GeodesyModel::Wgs84)
            - pose.lever_arm_body_m;
        let Some(pixel) = camera().project(&(cam_from_pod * pod_from_body * l_body)) else {
            continue;
        };
        let found = geolocate(
            &pod_from_body,
            &pose,
            &cam_from_pod,
            &camera(),
            pixel,
            target.alt_m,
        )
        .unwrap();
        let miss = target.ned_to(&found, GeodesyModel::Wgs84).norm();
        assert!(miss < 1e-3, "{miss} m off at {:.0} m", ned.norm());
    }
}

#[test]
fn a_ray_above_the_horizon_has_no_ground_point() {
    let pose = pose();
    // Gimbal pitched 30° up on a near-level aircraft.
    let cam_from_pod = from_euler_321(0.0, 0.5, 0.0);
    let r = geolocate(
        &nalgebra::Rotation3::identity(),
        &pose,
        &cam_from_pod,
        &camera(),
        [959.5, 539.5],
        0.0,
    );
    assert!(r.is_err());
}
