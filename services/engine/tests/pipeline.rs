//! The offline pipeline (align → build → gate → solve) on message-level flights.

mod common;

use boresight_engine::calibrate::{
    CalibrateError, CalibrationConfig, calibrate_messages, calibrate_messages_with_ledger,
};
use boresight_engine::rotation::from_euler_321;
use boresight_engine::wahba::Prior;
use boresight_schemas::fate::{FrameCounts, FrameFate, FrameReject, Stream};
use boresight_schemas::{Message, Track, VehicleId};
use common::angle_between;
use common::flight::{Flight, T0_NS};

fn uav() -> VehicleId {
    VehicleId::new("uav-1").unwrap()
}

fn truth(f: &Flight) -> nalgebra::Rotation3<f64> {
    from_euler_321(f.mount_rad[0], f.mount_rad[1], f.mount_rad[2])
}

#[test]
fn noise_free_flight_calibrates_to_truth() {
    // Streams at 50/100/5 Hz around 30 Hz frames: the residual error is interpolation
    // only (attitude slerp over 20 ms of a slow wobble, 5 Hz positions on a 25 m/s orbit).
    let flight = Flight::default();
    let report = calibrate_messages(
        &flight.messages(),
        &uav(),
        &CalibrationConfig::default(),
        &Prior::default(),
    )
    .unwrap();
    let err = angle_between(
        &report.optimal.pod_from_body.to_rotation_matrix(),
        &truth(&flight),
    );
    assert!(err.to_degrees() < 1e-4, "error {:.2e}°", err.to_degrees());
    assert!(report.optimal.observable);
    assert_eq!(report.used(), 1800, "{:?}", report.rejected);
    assert_eq!(report.rejected_total(), 0, "{:?}", report.rejected);
    // The target sits near 90° azimuth, where the statistical method's small-angle
    // approximation mixes pitch and roll: it must be measurably worse than the optimum.
    let stat_err = (report.statistical.yaw_rad - flight.mount_rad[0])
        .abs()
        .max((report.statistical.pitch_rad - flight.mount_rad[1]).abs());
    assert!(
        stat_err > 100.0 * err,
        "statistical {stat_err:e} vs optimal {err:e}"
    );
}

#[test]
fn steady_orbit_is_unobservable_and_holds_an_axis() {
    let flight = Flight {
        wobble_rad: [0.0; 3],
        pixel_sigma_px: 0.3,
        ..Flight::default()
    };
    let report = calibrate_messages(
        &flight.messages(),
        &uav(),
        &CalibrationConfig::default(),
        &Prior::default(),
    )
    .unwrap();
    assert!(!report.optimal.observable);
    assert!(report.optimal.held_axis_body.is_some());
    let varied = Flight {
        pixel_sigma_px: 0.3,
        ..Flight::default()
    };
    let report = calibrate_messages(
        &varied.messages(),
        &uav(),
        &CalibrationConfig::default(),
        &Prior::default(),
    )
    .unwrap();
    assert!(report.optimal.observable);
    // With 0.3 px noise the estimate sits within 4σ of the truth on every axis.
    let t = truth(&varied);
    let e = boresight_engine::rotation::to_euler_321(&t);
    let est = report.optimal.euler;
    for (k, (a, b)) in [
        (est.yaw_rad, e.yaw_rad),
        (est.pitch_rad, e.pitch_rad),
        (est.roll_rad, e.roll_rad),
    ]
    .iter()
    .enumerate()
    {
        assert!(
            (a - b).abs() < 4.0 * report.optimal.sigma_rad[k] + 1e-6,
            "axis {k}: {a} vs {b} σ {}",
            report.optimal.sigma_rad[k]
        );
    }
}

#[test]
fn moving_target_is_interpolated() {
    let flight = Flight {
        target_circle_m: 150.0,
        ..Flight::default()
    };
    let report = calibrate_messages(
        &flight.messages(),
        &uav(),
        &CalibrationConfig::default(),
        &Prior::default(),
    )
    .unwrap();
    let err = angle_between(
        &report.optimal.pod_from_body.to_rotation_matrix(),
        &truth(&flight),
    );
    // 2 Hz fixes of a 5 m/s car on a 150 m circle: linear interpolation sags by at most
    // v²Δt²/(8r) ≈ 5 mm, ≈ 1e-6 rad at 800+ m.
    assert!(err < 2e-5, "error {err:e} rad");
}

#[test]
fn wrong_object_locks_are_gated_and_counted() {
    let flight = Flight {
        pixel_sigma_px: 0.5,
        ..Flight::default()
    };
    let mut messages = flight.messages();
    let mut injected = 0;
    for m in messages.iter_mut() {
        if let Message::Track(t) = m
            && (t.stamp_ns / 33_333_333) % 40 == 0
        {
            t.pixel[0] += 60.0;
            injected += 1;
        }
    }
    assert!(injected > 20);
    let report = calibrate_messages(
        &messages,
        &uav(),
        &CalibrationConfig::default(),
        &Prior::default(),
    )
    .unwrap();
    assert_eq!(
        report
            .rejected
            .get(&FrameReject::Outlier)
            .copied()
            .unwrap_or(0),
        injected
    );
    let err = angle_between(
        &report.optimal.pod_from_body.to_rotation_matrix(),
        &truth(&flight),
    );
    assert!(err < 5e-5, "error {err:e}");
}

#[test]
fn frames_outside_their_streams_are_rejected_by_reason() {
    let flight = Flight::default();
    let mut messages = flight.messages();
    // Remove the gimbal samples between 10 s and 11 s: frames there have a gap.
    messages.retain(|m| !matches!(m, Message::Gimbal(g) if g.stamp_ns > T0_NS + 10_000_000_000 && g.stamp_ns < T0_NS + 11_000_000_000));
    // A frame after the end of every stream, and one naming an unknown target.
    let late = Track {
        vehicle: uav(),
        stamp_ns: T0_NS + 100_000_000_000,
        target: VehicleId::new("ugv-1").unwrap(),
        pixel: [960.0, 540.0],
    };
    let ghost = Track {
        vehicle: uav(),
        stamp_ns: T0_NS + 5_000_000_000,
        target: VehicleId::new("ghost").unwrap(),
        pixel: [960.0, 540.0],
    };
    messages.push(Message::Track(late));
    messages.push(Message::Track(ghost));
    let report = calibrate_messages(
        &messages,
        &uav(),
        &CalibrationConfig::default(),
        &Prior::default(),
    )
    .unwrap();
    // Frames strictly between 10 s and 11 s: 29 at 30 Hz (those at 10 s and 11 s sit on
    // a kept sample).
    assert_eq!(
        report
            .rejected
            .get(&FrameReject::GapTooLong(Stream::Gimbal)),
        Some(&29)
    );
    assert_eq!(
        report
            .rejected
            .get(&FrameReject::NotBracketed(Stream::Attitude)),
        Some(&1)
    );
    assert_eq!(report.rejected.get(&FrameReject::UnknownTarget), Some(&1));
}

#[test]
fn too_few_observations_says_why() {
    let flight = Flight {
        duration_s: 0.5,
        ..Flight::default()
    };
    let err = calibrate_messages(
        &flight.messages(),
        &uav(),
        &CalibrationConfig::default(),
        &Prior::default(),
    )
    .unwrap_err();
    assert!(
        matches!(
            err,
            CalibrateError::TooFewObservations {
                used: 15,
                needed: 20,
                ..
            }
        ),
        "{err}"
    );
    let other = VehicleId::new("uav-9").unwrap();
    let err = calibrate_messages(
        &flight.messages(),
        &other,
        &CalibrationConfig::default(),
        &Prior::default(),
    )
    .unwrap_err();
    assert!(matches!(err, CalibrateError::NoTracks(_)));
}

/// The ledger names each frame's fate: the injected wrong locks and only they are outliers,
/// the frames in a gimbal gap are `gimbal_gap`, the rest are used; its tally is the
/// report's, its used observations the report's, and the report the one
/// `calibrate_messages` gives.
#[test]
fn the_ledger_names_each_frames_fate() {
    let flight = Flight {
        pixel_sigma_px: 0.5,
        ..Flight::default()
    };
    let mut messages = flight.messages();
    let gap = (T0_NS + 10_000_000_000, T0_NS + 11_000_000_000);
    messages
        .retain(|m| !matches!(m, Message::Gimbal(g) if g.stamp_ns > gap.0 && g.stamp_ns < gap.1));
    let mut wrong = std::collections::BTreeSet::new();
    for m in messages.iter_mut() {
        if let Message::Track(t) = m
            && (t.stamp_ns / 33_333_333) % 40 == 0
            && !(gap.0..=gap.1).contains(&t.stamp_ns)
        {
            t.pixel[0] += 60.0;
            wrong.insert(t.stamp_ns);
        }
    }
    let tracks: Vec<u64> = messages
        .iter()
        .filter_map(|m| match m {
            Message::Track(t) => Some(t.stamp_ns),
            _ => None,
        })
        .collect();
    let config = CalibrationConfig::default();
    let (report, ledger) =
        calibrate_messages_with_ledger(&messages, &uav(), &config, &Prior::default()).unwrap();
    assert_eq!(
        report,
        calibrate_messages(&messages, &uav(), &config, &Prior::default()).unwrap()
    );
    assert_eq!(ledger.len(), tracks.len());
    assert!(ledger.windows(2).all(|w| w[0].stamp_ns <= w[1].stamp_ns));
    for entry in &ledger {
        let t = entry.stamp_ns;
        let expected = if wrong.contains(&t) {
            FrameFate::Rejected(FrameReject::Outlier)
        } else if t > gap.0 && t < gap.1 {
            FrameFate::Rejected(FrameReject::GapTooLong(Stream::Gimbal))
        } else {
            FrameFate::Used
        };
        assert_eq!(entry.fate, expected, "frame at {} ns", t - T0_NS);
        assert_eq!(entry.observation.is_some(), entry.residual_rad.is_some());
        assert_eq!(
            entry.observation.is_none(),
            matches!(entry.fate, FrameFate::Rejected(FrameReject::GapTooLong(_)))
        );
    }
    let used: Vec<_> = ledger
        .iter()
        .filter(|e| e.fate.is_used())
        .filter_map(|e| e.observation)
        .collect();
    assert_eq!(used, report.observations);
    let mut tally = FrameCounts::new();
    for e in &ledger {
        if let FrameFate::Rejected(r) = e.fate {
            *tally.entry(r).or_default() += 1;
        }
    }
    assert_eq!(tally, report.rejected);
    // 60 px off at ~0.5 mrad a pixel is ~30 mrad: every wrong lock's residual is beyond
    // every used frame's (0.5 px noise).
    let worst_used = ledger
        .iter()
        .filter(|e| e.fate.is_used())
        .filter_map(|e| e.residual_rad)
        .fold(0.0f64, f64::max);
    let least_wrong = ledger
        .iter()
        .filter(|e| wrong.contains(&e.stamp_ns))
        .filter_map(|e| e.residual_rad)
        .fold(f64::INFINITY, f64::min);
    assert!(
        least_wrong > 3.0 * worst_used,
        "wrong locks from {least_wrong:e} rad, used up to {worst_used:e} rad"
    );
}
