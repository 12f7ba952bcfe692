//! The engine's share of input integrity: one bad stream sample never poisons a flight. A
//! target fix stamped far from the frames, or implausibly far from the target's previous
//! fix, is rejected and counted as its own reason without blocking the frames after it;
//! same-stamp samples of one stream that disagree are all rejected as such. Offline
//! (`calibrate_messages`) and live (`OnlineCalibrator`) alike.
//!
//! Data: the README's demo (seed 1), uav-1, which tracks the ground unit ugv-1 (2 Hz fixes)
//! for its first 34 s. Truth: the same flight without the injected samples — the calibration
//! with them must use the same frames and give the same numbers (within 1e-9 rad, or within
//! a tenth of σ where samples were dropped), and the counters must name each bad sample.
//! Without the checks (the limits set to infinity, as the engine behaved before) the same
//! injections block or poison frames, so the test can fail.

use boresight_engine::calibrate::{CalibrationConfig, CalibrationReport, calibrate_messages};
use boresight_engine::online::{OnlineCalibrator, OnlineConfig};
use boresight_engine::wahba::Prior;
use boresight_schemas::fate::{FrameCounts, FrameReject, SampleCounts, SampleReject, Stream};
use boresight_schemas::{Calibration, Message, VehicleId};
use swarm_sim::scenario::demo_scenario;
use swarm_sim::simulate;

const VEHICLE: &str = "uav-1";
const TARGET: &str = "ugv-1";
/// 11.6 days, a stamp error seen in a real bridge's output (docs/RELIABILITY.md).
const DAYS_AHEAD_NS: u64 = 1_002_240 * 1_000_000_000;

fn id(s: &str) -> VehicleId {
    VehicleId::new(s).expect("id")
}

fn demo() -> Vec<Message> {
    simulate(&demo_scenario().expect("demo"), 1)
        .expect("simulates")
        .messages
}

/// The index and a copy of the target's first fix at or after `t_s` from the start.
fn target_fix_at(messages: &[Message], t_s: f64) -> (usize, boresight_schemas::Geo) {
    let start = messages[0].stamp_ns();
    messages
        .iter()
        .enumerate()
        .find_map(|(i, m)| match m {
            Message::Geo(g)
                if g.vehicle == id(TARGET) && g.stamp_ns >= start + (t_s * 1e9) as u64 =>
            {
                Some((i, g.clone()))
            }
            _ => None,
        })
        .expect("a target fix")
}

fn online(messages: &[Message], config: OnlineConfig) -> (Calibration, OnlineCalibrator) {
    let mut c = OnlineCalibrator::new(id(VEHICLE), config, Prior::default());
    for m in messages {
        c.push(m);
        c.process();
    }
    c.flush();
    (c.solve().expect("a calibration"), c)
}

fn offline(messages: &[Message], config: &CalibrationConfig) -> CalibrationReport {
    calibrate_messages(messages, &id(VEHICLE), config, &Prior::default()).expect("calibrates")
}

fn count(map: &SampleCounts, key: SampleReject) -> u64 {
    map.get(&key).copied().unwrap_or(0)
}

fn frames(map: &FrameCounts, key: FrameReject) -> u64 {
    map.get(&key).copied().unwrap_or(0)
}

/// Online and offline see the same frames and numbers as the clean flight.
fn same_as_clean(
    dirty: &[Message],
    clean: &[Message],
    what: &str,
) -> (OnlineCalibrator, CalibrationReport) {
    let (c0, _) = online(clean, OnlineConfig::default());
    let (c1, cal) = online(dirty, OnlineConfig::default());
    eprintln!(
        "{what} online: used {} / {} rejected {:?} samples {:?}",
        c1.observations_used,
        c0.observations_used,
        cal.rejected(),
        cal.rejected_samples()
    );
    assert_eq!(c1.observations_used, c0.observations_used, "{what}");
    assert_eq!(c1.observations_rejected, c0.observations_rejected, "{what}");
    assert!(
        (c1.yaw_rad - c0.yaw_rad).abs() < 1e-9 && (c1.pitch_rad - c0.pitch_rad).abs() < 1e-9,
        "{what}"
    );
    let r0 = offline(clean, &CalibrationConfig::default());
    let r1 = offline(dirty, &CalibrationConfig::default());
    eprintln!(
        "{what} offline: used {} / {} samples {:?}",
        r1.used(),
        r0.used(),
        r1.rejected_samples
    );
    assert_eq!(r1.used(), r0.used(), "{what}");
    assert_eq!(r1.rejected, r0.rejected, "{what}");
    assert!(
        (r1.optimal.euler.yaw_rad - r0.optimal.euler.yaw_rad).abs() < 1e-9,
        "{what}"
    );
    (cal, r1)
}

#[test]
fn a_target_fix_stamped_days_ahead_is_counted_and_blocks_nothing() {
    // Without velocities (a target that does not report them): a fix with one is carried
    // 0.5 s past itself, which at 2 Hz hides the gap.
    let mut clean = demo();
    for m in &mut clean {
        if let Message::Geo(g) = m
            && g.vehicle == id(TARGET)
        {
            g.vel_ned_mps = None;
        }
    }
    let (at, mut fix) = target_fix_at(&clean, 10.0);
    fix.stamp_ns += DAYS_AHEAD_NS;
    let mut dirty = clean.clone();
    // It arrives at 10 s, stamped 11.6 days later.
    dirty.insert(at, Message::Geo(fix));
    let (cal, report) = same_as_clean(&dirty, &clean, "future fix");
    assert_eq!(
        count(&cal.rejected_samples(), SampleReject::GeoStampImplausible),
        1
    );
    assert_eq!(
        count(&report.rejected_samples, SampleReject::GeoStampImplausible),
        1
    );
    // Without the check the fix brackets every later frame of ugv-1 with a gap of days:
    // online, they are all `target_geo_gap` until a restart.
    let mut unchecked = OnlineConfig::default();
    unchecked.calibration.sync.max_geo_stamp_skew_s = f64::INFINITY;
    let (_, blind) = online(&dirty, unchecked);
    let blocked = frames(blind.rejected(), FrameReject::GapTooLong(Stream::TargetGeo));
    eprintln!("unchecked: {:?}", blind.rejected());
    assert!(
        blocked > 1000,
        "only {blocked} frames blocked without the check"
    );
    assert_eq!(
        frames(cal.rejected(), FrameReject::GapTooLong(Stream::TargetGeo)),
        0
    );
}

#[test]
fn a_target_fix_a_kilometre_off_its_track_is_counted_and_left_out() {
    let clean = demo();
    // A fix between two true ones (2 Hz), 1 km north of where the target is.
    let (at, mut fix) = target_fix_at(&clean, 12.0);
    fix.stamp_ns += 250_000_000;
    fix.lat_deg += 1000.0 / 111_000.0;
    let mut dirty = clean.clone();
    dirty.insert(at + 1, Message::Geo(fix));
    let (cal, report) = same_as_clean(&dirty, &clean, "jump");
    assert_eq!(
        count(&cal.rejected_samples(), SampleReject::GeoJumpImplausible),
        1
    );
    assert_eq!(
        count(&report.rejected_samples, SampleReject::GeoJumpImplausible),
        1
    );
    // Without the check the frames of that second interpolate toward the false fix.
    let mut unchecked = CalibrationConfig::default();
    unchecked.sync.max_geo_speed_mps = f64::INFINITY;
    let blind = offline(&dirty, &unchecked);
    let honest = offline(&clean, &CalibrationConfig::default());
    eprintln!(
        "unchecked: used {} rejected {:?}",
        blind.used(),
        blind.rejected
    );
    assert!(
        blind.rejected != honest.rejected || blind.used() != honest.used(),
        "the false fix changed nothing without the check"
    );
}

#[test]
fn same_stamp_attitude_samples_that_disagree_are_all_rejected() {
    let clean = demo();
    let start = clean[0].stamp_ns();
    // Every fifth attitude sample of uav-1 between 20 and 60 s gets a twin with the same
    // stamp and yaw 0.5 rad off (a second producer).
    let mut dirty = Vec::with_capacity(clean.len() + 500);
    let mut twins = 0u64;
    let mut k = 0;
    for m in &clean {
        dirty.push(m.clone());
        if let Message::Attitude(a) = m
            && a.vehicle == id(VEHICLE)
            && (start + 20_000_000_000..start + 60_000_000_000).contains(&a.stamp_ns)
        {
            k += 1;
            if k % 5 == 0 {
                let mut twin = a.clone();
                twin.yaw_rad += 0.5;
                dirty.push(Message::Attitude(twin));
                twins += 1;
            }
        }
    }
    // Both samples of each pair are dropped; the neighbours 20 ms away still bracket every
    // frame (gap 40 ms, limit 100 ms), so nothing else changes beyond the noise those
    // samples carried.
    let (c0, _) = online(&clean, OnlineConfig::default());
    let (c1, cal) = online(&dirty, OnlineConfig::default());
    let r0 = offline(&clean, &CalibrationConfig::default());
    let r1 = offline(&dirty, &CalibrationConfig::default());
    eprintln!(
        "twins {twins}: online samples {:?}, yaw {:.5}° / {:.5}° σ {:.5}°; offline samples {:?}",
        cal.rejected_samples(),
        c1.yaw_rad.to_degrees(),
        c0.yaw_rad.to_degrees(),
        c0.sigma_rad[0].to_degrees(),
        r1.rejected_samples
    );
    assert_eq!(
        count(
            &cal.rejected_samples(),
            SampleReject::ConflictingStamp(Stream::Attitude)
        ),
        2 * twins
    );
    assert_eq!(
        count(
            &r1.rejected_samples,
            SampleReject::ConflictingStamp(Stream::Attitude)
        ),
        2 * twins
    );
    for (a, b, s) in [
        (c1.yaw_rad, c0.yaw_rad, c0.sigma_rad[0]),
        (c1.pitch_rad, c0.pitch_rad, c0.sigma_rad[1]),
        (
            r1.optimal.euler.yaw_rad,
            r0.optimal.euler.yaw_rad,
            r0.optimal.sigma_rad[0],
        ),
        (
            r1.optimal.euler.pitch_rad,
            r0.optimal.euler.pitch_rad,
            r0.optimal.sigma_rad[1],
        ),
    ] {
        assert!((a - b).abs() < 0.1 * s, "{a} against {b} (σ {s})");
    }
    // Identical repeats (a re-sent message) are no conflict.
    let doubled: Vec<Message> = clean.iter().flat_map(|m| [m.clone(), m.clone()]).collect();
    let r2 = offline(&doubled, &CalibrationConfig::default());
    assert!(r2.rejected_samples.is_empty(), "{:?}", r2.rejected_samples);
}

#[test]
fn a_second_source_for_the_target_that_speaks_first_is_a_target_conflict() {
    let clean = demo();
    // A forger re-publishes every ugv-1 fix 200 m north, each 1 ms before the true one (the
    // issue's second `replay` of the target, shifted): the first fix the calibrator sees is
    // the forger's, so the speed test alone would anchor on it and reject the truth.
    let north_deg = 200.0 / 111_000.0;
    let mut dirty = Vec::with_capacity(clean.len() + 200);
    let mut forged = 0u64;
    for m in &clean {
        if let Message::Geo(g) = m
            && g.vehicle == id(TARGET)
        {
            let mut f = g.clone();
            f.stamp_ns -= 1_000_000;
            f.lat_deg += north_deg;
            dirty.push(Message::Geo(f));
            forged += 1;
        }
        dirty.push(m.clone());
    }
    let (c0, cal0) = online(&clean, OnlineConfig::default());
    let (c1, cal) = online(&dirty, OnlineConfig::default());
    let r0 = offline(&clean, &CalibrationConfig::default());
    let r1 = offline(&dirty, &CalibrationConfig::default());
    let used_on = |c: &Calibration| {
        c.targets
            .iter()
            .find(|t| t.target == id(TARGET))
            .map_or(0, |t| t.observations)
    };
    eprintln!(
        "forged {forged}: online rejected {:?}, ugv-1 frames used {} (clean {}); yaw {:.4}° / \
         {:.4}° σ {:.4}°; offline rejected {:?}",
        cal.rejected(),
        used_on(&c1),
        used_on(&c0),
        c1.yaw_rad.to_degrees(),
        c0.yaw_rad.to_degrees(),
        c1.sigma_rad[0].to_degrees(),
        r1.rejected
    );
    assert!(used_on(&c0) > 500, "the clean flight tracks ugv-1");
    // Neither source is believed: ugv-1's frames are target_conflict, online and offline.
    assert!(frames(cal.rejected(), FrameReject::TargetConflict) > used_on(&c0) / 2);
    assert!(
        used_on(&c1) < used_on(&c0) / 10,
        "frames of a conflicted target were used"
    );
    assert!(
        r1.rejected
            .get(&FrameReject::TargetConflict)
            .copied()
            .unwrap_or(0)
            > used_on(&c0) / 2
    );
    assert!((r1.targets.get(&id(TARGET)).copied().unwrap_or(0) as u64) < used_on(&c0) / 10);
    // What remains (the other targets) still agrees with the clean calibration.
    for (a, b, s) in [
        (c1.yaw_rad, c0.yaw_rad, c1.sigma_rad[0]),
        (c1.pitch_rad, c0.pitch_rad, c1.sigma_rad[1]),
        (
            r1.optimal.euler.yaw_rad,
            r0.optimal.euler.yaw_rad,
            r1.optimal.sigma_rad[0],
        ),
    ] {
        assert!((a - b).abs() < 3.0 * s, "{a} against {b} (σ {s})");
    }
    // The clean flight has none.
    assert_eq!(r0.rejected.get(&FrameReject::TargetConflict), None);
    assert_eq!(frames(cal0.rejected(), FrameReject::TargetConflict), 0);
}
