//! The paper's statistical method against analytic truth: exact for a pure yaw/pitch
//! error seen straight ahead, biased as the MODEL.md says when the target is off-axis.

mod common;

use boresight_engine::observation::Observation;
use boresight_engine::rotation::from_euler_321;
use boresight_engine::statistical::StatisticalAccumulator;
use common::pod_like_los;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn estimate(
    yaw_deg: f64,
    pitch_deg: f64,
    roll_deg: f64,
    az_deg: f64,
    el: (f64, f64),
) -> (f64, f64) {
    let truth = from_euler_321(
        yaw_deg.to_radians(),
        pitch_deg.to_radians(),
        roll_deg.to_radians(),
    );
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut acc = StatisticalAccumulator::default();
    for _ in 0..500 {
        let l = pod_like_los(&mut rng, az_deg, el);
        acc.add(&Observation::pair(truth * l, l, 1.0));
    }
    let s = acc.solve().unwrap();
    (s.yaw_rad.to_degrees(), s.pitch_rad.to_degrees())
}

#[test]
fn exact_for_pure_yaw_on_the_horizon() {
    // A pure yaw error shifts every azimuth on the horizon by exactly e_yaw.
    let (y, p) = estimate(3.0, 0.0, 0.0, 30.0, (0.0, 0.0));
    assert!((y - 3.0).abs() < 1e-9 && p.abs() < 1e-9, "{y} {p}");
}

#[test]
fn close_for_small_errors_near_the_axis() {
    let (y, p) = estimate(1.0, -1.0, 0.5, 5.0, (-5.0, 5.0));
    assert!((y - 1.0).abs() < 0.02 && (p + 1.0).abs() < 0.02, "{y} {p}");
}

#[test]
fn biased_for_large_errors_off_axis() {
    // The paper's 4°/8° with roll, targets well below and beside the axis.
    let (y, p) = estimate(4.0, -8.0, 2.0, 45.0, (-60.0, -20.0));
    assert!((y - 4.0).abs() > 0.2 || (p + 8.0).abs() > 0.2, "{y} {p}");
}
