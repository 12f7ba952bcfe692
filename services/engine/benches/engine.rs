//! Per-frame and per-solve costs of the engine. Targets (2-core machine):
//! accumulate ≤ 5 ns, build ≤ 300 ns, solve ≤ 2 µs. Results: docs/PERFORMANCE.md.
#![allow(missing_docs)]

use std::hint::black_box;

use boresight_engine::calibrate::CalibrationConfig;
use boresight_engine::camera::CameraModel;
use boresight_engine::geodesy::{GeodesyModel, Geodetic};
use boresight_engine::observation::{FrameInputs, Observation, build_observation};
use boresight_engine::rotation::from_euler_321;
use boresight_engine::wahba::{Prior, SolveConfig, WahbaAccumulator};
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{UnitQuaternion, Vector3};

fn inputs() -> FrameInputs {
    let own = Geodetic::from_degrees(31.46, 104.68, 720.0);
    FrameInputs {
        stamp_ns: 0,
        body_from_ned: UnitQuaternion::from_rotation_matrix(&from_euler_321(0.1, 0.03, -0.01)),
        cam_from_pod: from_euler_321(0.2, -0.4, 0.0),
        own,
        target: own.offset_ned(&Vector3::new(900.0, 300.0, 700.0)),
        pixel: [1003.2, 551.7],
        camera: CameraModel {
            focal_length_m: 0.025,
            pixel_pitch_m: [2.9e-6, 2.9e-6],
            resolution_px: [1920, 1080],
            principal_point_px: [959.5, 539.5],
        },
        lever_arm_body_m: Vector3::new(0.8, 0.0, 0.2),
        own_position_sigma_m: 1.0,
        target_position_sigma_m: 0.05,
        motion: Default::default(),
    }
}

fn observations(n: usize) -> Vec<Observation> {
    let truth = from_euler_321(0.07, -0.14, 0.035);
    (0..n)
        .map(|i| {
            let a = i as f64 * 0.37;
            let l = Vector3::new(1.0, 0.6 * a.sin(), 0.3 + 0.4 * (1.3 * a).cos()).normalize();
            Observation::pair(truth * l, l, 1e8)
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let obs = observations(1024);
    c.bench_function("accumulate one observation", |b| {
        let mut acc = WahbaAccumulator::default();
        let mut i = 0;
        b.iter(|| {
            acc.add(black_box(&obs[i & 1023]));
            i += 1;
        });
        black_box(acc);
    });

    let frame = inputs();
    let weights = CalibrationConfig::default().weights;
    c.bench_function("build one observation", |b| {
        b.iter(|| build_observation(black_box(&frame), GeodesyModel::Wgs84, &weights))
    });

    let mut acc = WahbaAccumulator::default();
    for o in &obs {
        acc.add(o);
    }
    let (cfg, prior) = (SolveConfig::default(), Prior::default());
    c.bench_function("solve (rotation, covariance, observability)", |b| {
        b.iter(|| black_box(&acc).solve(&cfg, &prior))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
