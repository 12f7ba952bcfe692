//! The final solve streamed over spilled frames (the engine's `frames` module) against the
//! solve of the same frames held in memory and the batch calibration of the messages: the
//! same report, bit for bit (but for the observations, which a report solved from a spill
//! does not carry, only their count), on a simulated flight that exercises every pass of
//! the solve — wrong locks (consensus and gating), a second target whose broadcast
//! positions are 40 m off (the suspect-target search), a moving target, a jackknife and
//! the GNSS consider term — and, against the simulation's truth, within its own σ.

mod common;

use boresight_engine::calibrate::{CalibrationConfig, CalibrationReport, calibrate_messages};
use boresight_engine::rotation::from_euler_321;
use boresight_engine::spill::MemorySpill;
use boresight_engine::streaming::{
    LogCalibration, Selection, StreamConfig, calibrate_log, calibrate_log_each,
};
use boresight_engine::wahba::Prior;
use boresight_schemas::fate::FrameReject;
use boresight_schemas::{Message, VehicleId};
use common::flight::Flight;

fn id(s: &str) -> VehicleId {
    VehicleId::new(s).unwrap()
}

/// The flight: 0.5 px of pixel noise, a target driving a 300 m circle, a wrong lock (200 px
/// off) on one frame in 40, and one frame in 3 attributed to `ugv-2`, whose broadcasts are
/// `ugv-1`'s moved 40 m north (a wrong datum: its frames see the true target).
fn flight() -> (Flight, Vec<Message>) {
    let flight = Flight {
        pixel_sigma_px: 0.5,
        target_circle_m: 300.0,
        duration_s: 120.0,
        seed: 7,
        ..Flight::default()
    };
    let (ugv1, ugv2) = (id("ugv-1"), id("ugv-2"));
    let mut messages = Vec::new();
    let mut frame = 0usize;
    for m in flight.messages() {
        match m {
            Message::Geo(g) if g.vehicle == ugv1 => {
                let mut moved = g.clone();
                moved.vehicle = ugv2.clone();
                moved.lat_deg += 40.0 / 111_000.0;
                messages.push(Message::Geo(g));
                messages.push(Message::Geo(moved));
            }
            Message::Track(mut t) => {
                if frame.is_multiple_of(40) {
                    t.pixel[0] += 200.0;
                }
                if frame % 3 == 1 {
                    t.target = ugv2.clone();
                }
                frame += 1;
                messages.push(Message::Track(t));
            }
            other => messages.push(other),
        }
    }
    // A log in time order (the flight lists each stream whole), as the one pass reads it.
    messages.sort_by_key(Message::stamp_ns);
    (flight, messages)
}

fn one(mut results: Vec<LogCalibration>) -> CalibrationReport {
    assert_eq!(results.len(), 1, "one vehicle");
    let r = results.remove(0);
    assert_eq!(r.vehicle, id("uav-1"));
    assert_eq!(r.full_pass, None, "solved in the one pass");
    r.result.expect("calibrates")
}

#[test]
fn the_solve_streamed_over_spilled_frames_is_the_in_memory_solve_and_near_the_truth() {
    let (flight, messages) = flight();
    let config = CalibrationConfig::default();
    let prior = Prior::default();
    let batch = calibrate_messages(&messages, &id("uav-1"), &config, &prior).expect("calibrates");
    let read = |sink: &mut dyn FnMut(&Message)| {
        messages.iter().for_each(sink);
        Ok::<(), ()>(())
    };
    let in_memory = one(calibrate_log(
        Selection::All,
        &config,
        StreamConfig::default(),
        &prior,
        read,
    )
    .expect("reads"));
    // Blocks of 37 frames: block boundaries everywhere, and frames that waited for the
    // target's fixes read back out of spill order.
    let mut spilled = Vec::new();
    calibrate_log_each(
        Selection::All,
        &config,
        StreamConfig {
            spill_frames: 37,
            ..StreamConfig::default()
        },
        &prior,
        Some(Box::new(MemorySpill::default())),
        read,
        |r| spilled.push(r),
    )
    .expect("reads");
    let spilled = one(spilled);

    // The passes this flight must exercise.
    assert_eq!(
        batch.suspect_targets.len(),
        1,
        "{:?}",
        batch.suspect_targets
    );
    assert_eq!(batch.suspect_targets[0].target, id("ugv-2"));
    let outliers = batch
        .rejected
        .get(&FrameReject::Outlier)
        .copied()
        .unwrap_or(0);
    assert!(outliers >= 55, "wrong locks gated: {:?}", batch.rejected);
    assert!(batch.optimal.correlation_inflation >= 1.0);
    assert_eq!(in_memory, batch, "streamed in memory vs batch");
    assert_eq!(batch.used(), batch.observations.len());
    assert!(
        spilled.observations.is_empty(),
        "a spilled report keeps no frames"
    );
    let mut expected = batch.clone();
    expected.observations.clear();
    assert_eq!(spilled, expected, "streamed over the spill vs in memory");

    // Independent truth: the simulation's mount, within the estimate's own covariance
    // (Mahalanobis distance² under 16.3, the 99.9 % point of χ² with 3 degrees of freedom).
    let truth = from_euler_321(
        flight.mount_rad[0],
        flight.mount_rad[1],
        flight.mount_rad[2],
    );
    let estimate = spilled.optimal.pod_from_body.to_rotation_matrix();
    let delta = (truth.inverse() * estimate).scaled_axis();
    let information = spilled
        .optimal
        .covariance_body_rad2
        .try_inverse()
        .expect("a full covariance");
    let d2 = (delta.transpose() * information * delta)[(0, 0)];
    assert!(
        d2 < 16.3,
        "error {:?}° is {:.1}σ² from the truth (σ {:?}°)",
        delta.map(f64::to_degrees),
        d2,
        spilled.optimal.sigma_rad.map(f64::to_degrees)
    );
    assert!(spilled.optimal.observable);
}
