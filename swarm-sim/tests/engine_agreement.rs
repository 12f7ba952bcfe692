//! The simulator agrees with MODEL.md as implemented by the engine: a noise-free log
//! calibrates to the truth within 1e-4°, and the paper's spherical geodesy is measurably
//! worse than exact WGS84 at 2.8 km.
//!
//! Tolerance: with every stream sampled at the frame stamps, the only differences between
//! the two implementations are floating-point rounding (~1e-12 rad) and the JSON round
//! trip (exact with shortest round-trip floats), so 1e-4° leaves five orders of margin
//! while any convention error (a sign, a transposed rotation, a dropped lever arm) gives
//! errors of degrees or at least ~1e-3°.

mod common;

use boresight_engine::calibrate::{CalibrationConfig, calibrate_messages};
use boresight_engine::geodesy::GeodesyModel;
use boresight_engine::rotation::from_euler_321;
use boresight_engine::wahba::Prior;
use boresight_schemas::VehicleId;
use swarm_sim::{Scenario, simulate};

fn run(uav: &str, duration_s: f64, wind: [f64; 3]) -> swarm_sim::SimOutput {
    let scenario = Scenario::from_toml(&common::scenario(duration_s, wind, uav)).expect("scenario");
    simulate(&scenario, 1).expect("simulates")
}

/// Angle between the engine's estimate and the true mount, degrees, and the report.
fn calibrate(
    out: &swarm_sim::SimOutput,
    mount_deg: [f64; 3],
    geodesy: GeodesyModel,
) -> (f64, boresight_engine::calibrate::CalibrationReport) {
    let config = CalibrationConfig {
        geodesy,
        ..CalibrationConfig::default()
    };
    let vehicle = VehicleId::new("uav-1").expect("id");
    let report = calibrate_messages(&out.messages, &vehicle, &config, &Prior::default())
        .expect("calibrates");
    let truth = from_euler_321(
        mount_deg[0].to_radians(),
        mount_deg[1].to_radians(),
        mount_deg[2].to_radians(),
    );
    let estimate = report.optimal.pod_from_body.to_rotation_matrix();
    let d = estimate * truth.inverse();
    // Clamped: `Rotation3::angle` is NaN when rounding pushes the cosine past 1.
    (
        ((d.matrix().trace() - 1.0) / 2.0)
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees(),
        report,
    )
}

#[test]
fn noise_free_orbit_and_pass_calibrate_to_truth() {
    // A pass close by (lines of sight sweep widely) and a banked orbit in wind (attitude
    // far from level, heading away from the track): both exercise every rotation.
    let cases = [
        (
            r#"{ type = "level_pass", start_m = [-900.0, 250.0, 200.0], course_deg = 10.0, speed_mps = 25.0 }"#,
            [4.0, 8.0, 0.5],
            40.0,
        ),
        (
            r#"{ type = "figure_eight", centre_m = [0.0, 600.0, 300.0], radius_m = 350.0, speed_mps = 25.0, course_deg = 30.0 }"#,
            [-0.73, 0.5, 0.25],
            60.0,
        ),
    ];
    for (trajectory, mount, duration) in cases {
        let out = run(
            &common::noise_free_uav(trajectory, mount),
            duration,
            [2.0, -3.0, 0.0],
        );
        let (error_deg, report) = calibrate(&out, mount, GeodesyModel::Wgs84);
        assert!(report.optimal.observable, "{trajectory}: not observable");
        assert!(
            report.used() > 1000,
            "{trajectory}: only {} observations",
            report.used()
        );
        assert_eq!(
            report.rejected_total(),
            0,
            "{trajectory}: rejected {:?}",
            report.rejected
        );
        assert!(
            error_deg < 1e-4,
            "{trajectory}: engine is {error_deg}° from the truth"
        );
    }
}

#[test]
fn a_wrong_forward_model_would_be_caught() {
    // The same log judged against a mount 0.001° off must fail the 1e-4° test: the
    // tolerance is tight enough to mean something.
    let mount = [4.0, 8.0, 0.5];
    let out = run(
        &common::noise_free_uav(
            r#"{ type = "level_pass", start_m = [-900.0, 250.0, 200.0], course_deg = 10.0, speed_mps = 25.0 }"#,
            mount,
        ),
        40.0,
        [0.0; 3],
    );
    let (error_deg, _) = calibrate(&out, [4.001, 8.0, 0.5], GeodesyModel::Wgs84);
    assert!(error_deg > 5e-4, "{error_deg}");
}

#[test]
fn spherical_geodesy_is_measurably_worse_at_2800_m() {
    // Noise-free pass abeam at 2.55–2.72 km from the target: exact WGS84 recovers the truth,
    // the paper's spherical formula (which drops the curvature drop of ~0.6 m at 2.8 km)
    // is off by roughly 0.6 m / 2.8 km ≈ 0.01°.
    let mount = [-0.73, 0.5, 0.25];
    let out = run(
        &common::noise_free_uav(
            r#"{ type = "level_pass", start_m = [-900.0, 2550.0, 200.0], course_deg = 0.0, speed_mps = 25.0 }"#,
            mount,
        ),
        80.0,
        [0.0; 3],
    );
    let (exact_deg, _) = calibrate(&out, mount, GeodesyModel::Wgs84);
    let (spherical_deg, _) = calibrate(&out, mount, GeodesyModel::PaperSpherical);
    assert!(exact_deg < 1e-4, "exact WGS84 off by {exact_deg}°");
    assert!(spherical_deg > 3e-3, "spherical only {spherical_deg}° off");
    assert!(spherical_deg > 30.0 * exact_deg);
}
