//! Geodesy against recorded pymap3d reference values (fixtures/geodesy.json, made by
//! fixtures/make_geodesy.py): 1 mm at up to 10 km.

use boresight_engine::geodesy::{GeodesyModel, Geodetic};
use nalgebra::Vector3;
use serde_json::Value;

const TOLERANCE_M: f64 = 1e-3;

fn v3(v: &Value) -> Vector3<f64> {
    let a: Vec<f64> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    Vector3::new(a[0], a[1], a[2])
}

fn geodetic(v: &Value) -> Geodetic {
    let a = v3(v);
    Geodetic::from_degrees(a.x, a.y, a.z)
}

#[test]
fn ecef_and_ned_match_pymap3d_to_a_millimetre() {
    let text = include_str!("fixtures/geodesy.json");
    let fixture: Value = serde_json::from_str(text).unwrap();
    let cases = fixture["cases"].as_array().unwrap();
    assert!(cases.len() >= 30);
    for (i, case) in cases.iter().enumerate() {
        let origin = geodetic(&case["origin_deg_m"]);
        let target = geodetic(&case["target_deg_m"]);
        let e0 = (origin.to_ecef() - v3(&case["origin_ecef_m"])).norm();
        let e1 = (target.to_ecef() - v3(&case["target_ecef_m"])).norm();
        let ned = origin.ned_to(&target, GeodesyModel::Wgs84);
        let e2 = (ned - v3(&case["ned_m"])).norm();
        assert!(
            e0 < TOLERANCE_M && e1 < TOLERANCE_M,
            "case {i}: ecef off by {e0} / {e1} m"
        );
        assert!(
            e2 < TOLERANCE_M,
            "case {i}: ned off by {e2} m over {:.0} m",
            ned.norm()
        );
        // And back: ECEF → geodetic.
        let back = Geodetic::from_ecef(&v3(&case["target_ecef_m"]));
        assert!(
            (back.alt_m - target.alt_m).abs() < TOLERANCE_M,
            "case {i}: height"
        );
        assert!(
            (back.lat_rad - target.lat_rad).abs() * 6.4e6 < TOLERANCE_M,
            "case {i}: lat"
        );
    }
}

#[test]
fn paper_spherical_formula_drifts_at_kilometres() {
    // MODEL.md: the spherical formula ignores Earth curvature in height (d²/2R, 0.6 m at
    // 2.8 km) and uses one mean radius for both axes (a ~0.3 % scale error at 31°N).
    let origin = Geodetic::from_degrees(31.46, 104.68, 1000.0);
    let angle_err_deg = |ned: Vector3<f64>| {
        let t = origin.offset_ned(&ned);
        let a = origin.ned_to(&t, GeodesyModel::PaperSpherical);
        let b = origin.ned_to(&t, GeodesyModel::Wgs84);
        a.cross(&b).norm().atan2(a.dot(&b)).to_degrees()
    };
    let drop_m = |ned: Vector3<f64>| {
        let t = origin.offset_ned(&ned);
        origin.ned_to(&t, GeodesyModel::PaperSpherical).z - origin.ned_to(&t, GeodesyModel::Wgs84).z
    };
    let far = Vector3::new(2800.0, 0.0, 900.0);
    let near = Vector3::new(300.0, 0.0, 900.0);
    // Height: the ellipsoid curves away by about d²/(2R) ≈ 0.6 m at 2.8 km.
    let expected_drop = 2800f64.powi(2) / (2.0 * 6.37e6);
    assert!(
        (drop_m(far).abs() - expected_drop).abs() < 0.1,
        "drop {}",
        drop_m(far)
    );
    assert!(drop_m(near).abs() < 0.02, "near drop {}", drop_m(near));
    // Direction: at 2.8 km the error is ~0.01°, the size of the paper's best accuracy.
    assert!(angle_err_deg(far) > 0.008, "far {}", angle_err_deg(far));
}
