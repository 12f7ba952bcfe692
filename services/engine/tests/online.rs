//! The online calibrator against the offline pipeline and against truth.

mod common;

use boresight_engine::calibrate::{CalibrationConfig, calibrate_messages};
use boresight_engine::online::{OnlineCalibrator, OnlineConfig};
use boresight_engine::rotation::from_euler_321;
use boresight_engine::wahba::Prior;
use boresight_schemas::fate::{FrameReject, Stream};
use boresight_schemas::{Calibration, Message, VehicleId};
use common::flight::Flight;

fn uav() -> VehicleId {
    VehicleId::new("uav-1").unwrap()
}

/// Feeds messages in stamp order (as they would arrive live), solving every 100 messages.
fn run_online(calibrator: &mut OnlineCalibrator, messages: &[Message]) -> Option<Calibration> {
    let mut sorted: Vec<&Message> = messages.iter().collect();
    sorted.sort_by_key(|m| m.stamp_ns());
    let mut last = None;
    for (i, m) in sorted.iter().enumerate() {
        calibrator.push(m);
        if i % 100 == 0 {
            calibrator.process();
            if let Some(c) = calibrator.solve() {
                last = Some(c);
            }
        }
    }
    calibrator.flush();
    calibrator.solve().or(last)
}

fn euler_deg(c: &Calibration) -> [f64; 3] {
    [
        c.yaw_rad.to_degrees(),
        c.pitch_rad.to_degrees(),
        c.roll_rad.to_degrees(),
    ]
}

#[test]
fn online_agrees_with_offline_and_converges() {
    let flight = Flight {
        pixel_sigma_px: 0.5,
        ..Flight::default()
    };
    let messages = flight.messages();
    let offline = calibrate_messages(
        &messages,
        &uav(),
        &CalibrationConfig::default(),
        &Prior::default(),
    )
    .unwrap();
    let mut online = OnlineCalibrator::new(uav(), OnlineConfig::default(), Prior::default());
    let cal = run_online(&mut online, &messages).expect("a calibration");
    let off = offline.optimal.euler.to_degrees();
    let on = euler_deg(&cal);
    for k in 0..3 {
        // Same observations, same solver: only gating order may differ.
        assert!(
            (off[k] - on[k]).abs() < 1e-3,
            "axis {k}: offline {} online {}",
            off[k],
            on[k]
        );
    }
    assert_eq!(cal.observations_used as usize, offline.used());
    // Converged means σ of yaw and pitch at or under the threshold (0.05°).
    let threshold = OnlineConfig::default().converge_sigma_rad;
    assert_eq!(
        cal.converged,
        cal.sigma_rad[0] <= threshold && cal.sigma_rad[1] <= threshold
    );
    assert!(
        cal.observable && cal.sigma_rad[0] < 2.0 * threshold,
        "{cal:?}"
    );
    assert_eq!(cal.targets.len(), 1);
}

#[test]
fn resume_continues_and_change_is_detected() {
    let before = Flight {
        pixel_sigma_px: 0.5,
        duration_s: 40.0,
        ..Flight::default()
    };
    let mut first = OnlineCalibrator::new(uav(), OnlineConfig::default(), Prior::default());
    let cal = run_online(&mut first, &before.messages()).unwrap();
    let state = first.snapshot(Some(cal.clone()));
    let json = serde_json::to_string(&state).unwrap();

    // Same mounting after the restart: the estimate keeps its history and no change.
    let same = Flight { seed: 2, ..before };
    let restored = serde_json::from_str(&json).unwrap();
    let mut resumed = OnlineCalibrator::resume(restored, OnlineConfig::default(), Prior::default());
    let after = run_online(&mut resumed, &same.messages()).unwrap();
    assert!(!after.change_detected, "{after:?}");
    assert!(
        after.observations_used > cal.observations_used + 1000,
        "{:?}",
        resumed.rejected()
    );

    // The pod was re-mounted 1.5° off in yaw: detected, and the estimate follows.
    let moved = Flight {
        seed: 3,
        mount_rad: [5.5f64.to_radians(), -8f64.to_radians(), 2f64.to_radians()],
        ..before
    };
    let restored = serde_json::from_str(&json).unwrap();
    let mut resumed = OnlineCalibrator::resume(restored, OnlineConfig::default(), Prior::default());
    let after = run_online(&mut resumed, &moved.messages()).unwrap();
    assert!(after.change_detected, "{after:?}");
    let truth = from_euler_321(moved.mount_rad[0], moved.mount_rad[1], moved.mount_rad[2]);
    let [w, x, y, z] = after.pod_from_body_wxyz;
    let est = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
    let err = est.angle_to(&nalgebra::UnitQuaternion::from_rotation_matrix(&truth));
    assert!(err.to_degrees() < 0.05, "error {}°", err.to_degrees());
}

#[test]
fn frames_without_their_streams_are_counted_not_kept_forever() {
    let flight = Flight::default();
    let mut messages = flight.messages();
    messages.retain(|m| !matches!(m, Message::Gimbal(_)));
    let mut online = OnlineCalibrator::new(uav(), OnlineConfig::default(), Prior::default());
    assert!(run_online(&mut online, &messages).is_none());
    assert!(
        online
            .rejected()
            .get(&FrameReject::NotBracketed(Stream::Gimbal))
            .copied()
            .unwrap_or(0)
            > 1000
    );
    assert_eq!(online.pending(), 0);
}

/// During the warm-up the estimate rests on the warm-up set: its count says so, never
/// "0 observations" beside an estimate.
#[test]
fn an_estimate_in_the_warm_up_counts_what_it_rests_on() {
    let messages = Flight::default().messages();
    let mut sorted: Vec<&Message> = messages.iter().collect();
    sorted.sort_by_key(|m| m.stamp_ns());
    let mut online = OnlineCalibrator::new(uav(), OnlineConfig::default(), Prior::default());
    let (mut first, mut fed) = (None, 0);
    for (i, m) in sorted.iter().enumerate() {
        online.push(m);
        fed = m.stamp_ns();
        if i % 50 == 0 {
            online.process();
            if let Some(c) = online.solve() {
                first = Some(c);
                break;
            }
        }
    }
    // The first estimate comes from the warm-up set (200 frames by default), before
    // anything is accumulated.
    let cal = first.expect("an estimate during the flight");
    let min = CalibrationConfig::default().min_observations as u64;
    assert!(cal.observations_used >= min, "{cal:?}");
    // Stamped by its newest frame, among the messages fed so far.
    assert!(cal.stamp_ns > 0 && cal.stamp_ns <= fed, "{cal:?}");
}
