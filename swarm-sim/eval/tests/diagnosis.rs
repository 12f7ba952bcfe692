//! When the residuals are far above the tracker and GNSS noise, the
//! calibration says so and names the likely cause; a time offset between the tracker and
//! the other streams is estimated with its σ and applied.
//!
//! Truth: the simulator's. A tracker with `stamp = "output"` stamps each frame at exposure +
//! `latency_s`, so the true offset is the latency. Tolerances: the offset estimate within
//! 2 of its own σ of the truth (σ from the residual curvature or the jackknife, the larger);
//! the calibration with the offset applied within 3 of its σ of the truth, while the one
//! without it rejects the turns (so the test can fail); clean flights: no diagnosis at all
//! (also the demo and coverage flights, in `tests/suspect.rs`).

use boresight_engine::calibrate::{
    CalibrationConfig, CalibrationReport, calibrate_messages, calibrate_messages_with_ledger,
};
use boresight_engine::diagnose::{MISFIT_UNIT_WEIGHT_SIGMA, MisfitCause, OffsetStream};
use boresight_engine::online::{OnlineCalibrator, OnlineConfig};
use boresight_engine::wahba::Prior;
use boresight_eval::coverage::truth_yaw_pitch;
use boresight_schemas::fate::{FrameCounts, FrameFate, FrameReject};
use boresight_schemas::{Calibration, Message, VehicleId};
use swarm_sim::scenario::{
    AttitudeSpec, CameraSpec, GimbalSpec, GnssSpec, Origin, PodSpec, Scenario, TrackStamp,
    TrackerSpec, TrajectorySpec, VehicleKind, VehicleSpec, YawSource,
};
use swarm_sim::{SimOutput, simulate};

fn id(s: &str) -> VehicleId {
    VehicleId::new(s).expect("id")
}

fn offline(messages: &[Message], vehicle: &str) -> CalibrationReport {
    calibrate_messages(
        messages,
        &id(vehicle),
        &CalibrationConfig::default(),
        &Prior::default(),
    )
    .expect("calibrates")
}

fn z(r: &CalibrationReport, truth: [f64; 2]) -> [f64; 2] {
    let e = [r.optimal.euler.yaw_rad, r.optimal.euler.pitch_rad];
    [0, 1].map(|k| (e[k] - truth[k]).abs() / r.optimal.sigma_rad[k])
}

/// A fixed-wing on a five-leg route 0.8–1.6 km from a marker, turning every 30–40 s (the
/// turns are where a time offset shows: 0.1 s of a 10°/s turn is a degree), with its
/// tracker's stamps `tracker_late_s` late (stamping output at that latency; 0: exposure
/// stamps, 40 ms latency) and its attitude `attitude_late_s` late.
fn late_streams(tracker_late_s: f64, attitude_late_s: f64, seed: u64) -> SimOutput {
    five_leg(
        tracker_late_s,
        attitude_late_s,
        camera(0.025, 0.025),
        [0.0, 0.0],
        seed,
    )
}

/// The five-leg flight of [`late_streams`] with `camera` (the true intrinsics and what the
/// log reports) and the gimbal loop holding the target up to `wander_px` off the image
/// centre.
fn five_leg(
    tracker_late_s: f64,
    attitude_late_s: f64,
    camera: CameraSpec,
    wander_px: [f64; 2],
    seed: u64,
) -> SimOutput {
    let route = TrajectorySpec::Waypoints {
        points_m: vec![
            [-1300.0, -800.0, 400.0],
            [-1300.0, 200.0, 400.0],
            [-600.0, 1100.0, 400.0],
            [300.0, 1300.0, 400.0],
            [1100.0, 700.0, 400.0],
        ],
        speed_mps: 25.0,
        turn_radius_m: 150.0,
    };
    let flight = Flight {
        name: "late-streams",
        duration_s: 120.0,
        marker_sigma_m: 0.05,
        trajectory: route,
        attitude_late_s,
        gnss_sigma_m: [0.3, 0.1],
        camera,
        gimbal_late_s: 0.0,
        tracker_late_s,
        wander_px,
    };
    simulate(&flight.scenario(), seed).expect("simulates")
}

/// One UAV tracking a surveyed marker `car-1` at the origin: what the flights of this file
/// vary.
struct Flight {
    name: &'static str,
    duration_s: f64,
    marker_sigma_m: f64,
    trajectory: TrajectorySpec,
    attitude_late_s: f64,
    /// The UAV's GNSS: Gauss–Markov σ and white σ, m.
    gnss_sigma_m: [f64; 2],
    camera: CameraSpec,
    gimbal_late_s: f64,
    /// The tracker stamps its output this late (0: exposure stamps, 40 ms latency).
    tracker_late_s: f64,
    wander_px: [f64; 2],
}

impl Flight {
    fn scenario(self) -> Scenario {
        let (latency_s, stamp) = if self.tracker_late_s > 0.0 {
            (self.tracker_late_s, TrackStamp::Output)
        } else {
            (0.04, TrackStamp::Exposure)
        };
        let marker = VehicleSpec {
            gnss: Some(GnssSpec::surveyed(1.0, self.marker_sigma_m)),
            ..VehicleSpec::new(
                "car-1",
                VehicleKind::Marker,
                TrajectorySpec::Static {
                    position_m: [0.0, 0.0, 0.0],
                },
            )
        };
        let tracker = TrackerSpec {
            windows_s: vec![[1.0, 1000.0]],
            pixel_noise_px: 1.0,
            latency_s,
            stamp,
            dropout_rate_hz: 0.02,
            wrong_lock_rate_hz: 0.01,
            aim_wander_px: self.wander_px,
            ..TrackerSpec::tracking("car-1")
        };
        let gimbal = GimbalSpec {
            noise_deg: 0.01,
            yaw_limits_deg: [-180.0, 180.0],
            delay_s: self.gimbal_late_s,
            ..GimbalSpec::default()
        };
        let uav = VehicleSpec {
            angle_of_attack_deg: 2.0,
            attitude: Some(AttitudeSpec {
                noise_deg: 0.02,
                delay_s: self.attitude_late_s,
                ..AttitudeSpec::new(50.0)
            }),
            gnss: Some(GnssSpec {
                sigma_m: self.gnss_sigma_m[0],
                tau_s: 60.0,
                white_sigma_m: self.gnss_sigma_m[1],
                ..GnssSpec::moving(5.0)
            }),
            pod: Some(PodSpec {
                lever_arm_m: [0.8, 0.0, 0.2],
                ..PodSpec::new([1.7, -0.9, 0.4], self.camera, gimbal, tracker)
            }),
            ..VehicleSpec::new("uav-1", VehicleKind::FixedWing, self.trajectory)
        };
        let scenario = Scenario {
            wind_ned_mps: [1.0, -1.5, 0.0],
            vehicles: vec![marker, uav],
            ..Scenario::new(
                self.name,
                self.duration_s,
                Origin::new(31.46, 104.68, 520.0),
            )
        };
        scenario.validate().expect("a valid scenario");
        scenario
    }
}

/// A camera whose true focal length is `true_focal_m`, logged as `logged_focal_m`.
fn camera(true_focal_m: f64, logged_focal_m: f64) -> CameraSpec {
    CameraSpec {
        reported_focal_length_m: (true_focal_m != logged_focal_m).then_some(logged_focal_m),
        ..CameraSpec::new(true_focal_m)
    }
}

fn course_flight(yaw_source: YawSource) -> SimOutput {
    let mut scenario =
        Scenario::from_toml(include_str!("../../scenarios/approach-orbit-course.toml"))
            .expect("scenario");
    for v in &mut scenario.vehicles {
        if let Some(a) = &mut v.attitude {
            a.yaw_source = yaw_source;
        }
    }
    simulate(&scenario, 1).expect("simulates")
}

fn outliers(r: &CalibrationReport) -> usize {
    r.rejected.get(&FrameReject::Outlier).copied().unwrap_or(0) as usize
}

#[test]
fn course_reported_as_heading_is_diagnosed() {
    let out = course_flight(YawSource::Course);
    let truth = truth_yaw_pitch(&out, "uav-1").expect("truth");
    let r = offline(&out.messages, "uav-1");
    eprintln!(
        "course: z {:?} outliers {} used {} diagnosis {:?}",
        z(&r, truth),
        outliers(&r),
        r.used(),
        r.diagnosis
    );
    let d = r.diagnosis.as_ref().expect("diagnosed");
    assert_eq!(d.causes, [MisfitCause::YawFollowsCourse]);
    assert!(d.time_offsets.iter().all(|t| !t.applied), "{d:?}");
    // The same flight with the heading reported fits.
    let honest = offline(&course_flight(YawSource::Heading).messages, "uav-1");
    eprintln!(
        "heading: z {:?} outliers {}",
        z(&honest, truth),
        outliers(&honest)
    );
    assert_eq!(honest.diagnosis, None);
}

/// The offset of `stream` is found within 2σ of `truth_s`, applied, and the calibration
/// with it is within 3σ of the truth and keeps the frames the offset had spoilt.
fn check_offset(out: &SimOutput, stream: OffsetStream, truth_s: f64, what: &str) {
    let truth = truth_yaw_pitch(out, "uav-1").expect("truth");
    let r = offline(&out.messages, "uav-1");
    let d = r.diagnosis.as_ref().expect("diagnosed");
    eprintln!(
        "{what}: z {:?} outliers {} diagnosis {d:?}",
        z(&r, truth),
        outliers(&r)
    );
    assert_eq!(d.causes, [MisfitCause::TimeOffset], "{what}");
    let t = d.time_offsets.first().expect("an offset");
    assert_eq!(t.stream, stream, "{what}");
    assert!(t.applied, "{what}");
    let k = (t.late_s - truth_s).abs() / t.sigma_s;
    eprintln!(
        "{what}: {:.5} s ± {:.5} s for {truth_s} s ({k:.2}σ)",
        t.late_s, t.sigma_s
    );
    assert!(k <= 2.0, "{what}: {k:.2}σ from the truth");
    let zs = z(&r, truth);
    assert!(zs[0] <= 3.0 && zs[1] <= 3.0, "{what}: {zs:?}");
    // As stamped, the offset spoils the turns: their frames are thrown away.
    assert!(
        d.outlier_share > 0.05 && outliers(&r) * 10 < (d.outlier_share * r.used() as f64) as usize,
        "{what}: outlier share {} as stamped, {} outliers with the offset",
        d.outlier_share,
        outliers(&r)
    );
    // The ledger is the calibration with the offset applied, frame by frame.
    let (ledgered, ledger) = calibrate_messages_with_ledger(
        &out.messages,
        &id("uav-1"),
        &CalibrationConfig::default(),
        &Prior::default(),
    )
    .expect("calibrates");
    assert_eq!(ledgered, r, "{what}");
    let mut tally = FrameCounts::new();
    for e in &ledger {
        if let FrameFate::Rejected(reason) = e.fate {
            *tally.entry(reason).or_default() += 1;
        }
    }
    assert_eq!(tally, r.rejected, "{what}");
    let used: Vec<_> = ledger
        .iter()
        .filter(|e| e.fate.is_used())
        .filter_map(|e| e.observation)
        .collect();
    assert_eq!(used, r.observations, "{what}");
}

#[test]
fn a_late_tracker_is_estimated_and_applied() {
    check_offset(
        &late_streams(0.1, 0.0, 1),
        OffsetStream::Tracker,
        0.1,
        "tracker 0.1 s",
    );
    // The diagnosis' search found it from the misfit; the stream-offset estimate, made
    // with it applied, agrees (2σ).
    let out = late_streams(0.1, 0.0, 1);
    let o = offline(&out.messages, "uav-1")
        .time_offsets
        .expect("offsets");
    assert!(
        o.applied && (o.track.late_s - 0.1).abs() <= 2.0 * o.track.sigma_s,
        "{o:?}"
    );
    // 0.04 s: the turns kept as stamped already show it to the stream-offset estimate,
    // which applies it; with it the model fits, so there is nothing to diagnose.
    let out = late_streams(0.04, 0.0, 2);
    let truth = truth_yaw_pitch(&out, "uav-1").expect("truth");
    let r = offline(&out.messages, "uav-1");
    let o = r.time_offsets.expect("offsets");
    eprintln!(
        "tracker 0.04 s: z {:?} outliers {} offsets {o:?} diagnosis {:?}",
        z(&r, truth),
        outliers(&r),
        r.diagnosis
    );
    assert_eq!(r.diagnosis, None);
    assert!(o.applied, "{o:?}");
    assert!(
        (o.track.late_s - 0.04).abs() <= 2.0 * o.track.sigma_s,
        "{o:?}"
    );
    assert!(o.gimbal.late_s.abs() <= 3.0 * o.gimbal.sigma_s, "{o:?}");
    let zs = z(&r, truth);
    assert!(zs[0] <= 3.0 && zs[1] <= 3.0, "{zs:?}");
}

#[test]
fn a_late_attitude_is_estimated_and_applied() {
    check_offset(
        &late_streams(0.0, 0.1, 1),
        OffsetStream::Attitude,
        0.1,
        "attitude 0.1 s",
    );
    check_offset(
        &late_streams(0.0, 0.05, 2),
        OffsetStream::Attitude,
        0.05,
        "attitude 0.05 s",
    );
}

#[test]
fn a_clean_flight_gets_no_diagnosis() {
    // The five-leg flight without offsets; the demo and the coverage flights are checked
    // for no diagnosis together with no suspect in `tests/suspect.rs`.
    let clean = late_streams(0.0, 0.0, 1);
    let r = offline(&clean.messages, "uav-1");
    eprintln!(
        "clean: uw {:.3} outliers {}",
        r.optimal.unit_weight_sigma,
        outliers(&r)
    );
    assert!(r.optimal.unit_weight_sigma < MISFIT_UNIT_WEIGHT_SIGMA);
    assert_eq!(r.diagnosis, None);
}

/// The breakdown test's decoy flights (30–70 % of the frames on a decoy) are a misfit by
/// their outlier share: named `unexplained`, nothing applied (so their calibration is the
/// robust one of item 2). Ignored in the debug suite (the search costs ~1 min per flight
/// there); `cargo test --release -p swarm-sim --test diagnosis -- --ignored`, 2.4 s.
#[test]
#[ignore = "slow in debug; run with --release -- --ignored"]
fn decoy_flights_are_unexplained_and_nothing_is_applied() {
    for share in [0.3, 0.5, 0.7] {
        let scenario = boresight_eval::breakdown::scenario(share, 1).expect("scenario");
        let out = simulate(&scenario, 1).expect("sim");
        let truth = truth_yaw_pitch(&out, "uav-1").expect("truth");
        let r = offline(&out.messages, "uav-1");
        eprintln!(
            "decoy {share}: z {:?} diagnosis {:?}",
            z(&r, truth),
            r.diagnosis
        );
        let d = r.diagnosis.as_ref().expect("diagnosed");
        assert_eq!(d.causes, [MisfitCause::Unexplained], "decoy {share}");
        assert!(d.time_offsets.iter().all(|t| !t.applied), "decoy {share}");
        let zs = z(&r, truth);
        assert!(zs[0] <= 3.0 && zs[1] <= 3.0, "decoy {share}: {zs:?}");
    }
}

/// How far the camera flights' gimbal loop lets the target wander off the image centre, px
/// (RMS ~340 px of a 1920 × 1080 image).
const WANDER_PX: [f64; 2] = [400.0, 250.0];

/// A camera whose focal length is `true_focal_m` while the log says 25 mm.
fn wrong_focal(true_focal_m: f64, wander_px: [f64; 2], seed: u64) -> SimOutput {
    five_leg(0.0, 0.0, camera(true_focal_m, 0.025), wander_px, seed)
}

/// A focal length 3 % long and 5 % short of the logged one, the tracked pixel wandering
/// off-centre: named `camera_model` (and nothing else), the focal scale (true over logged)
/// within 2 of its σ of the truth, and the calibration still within 3σ (the wander is
/// symmetric about the centre, so the scale error mostly averages out of the rotation; the
/// misfit is what shows it).
#[test]
fn a_focal_length_that_does_not_match_is_diagnosed_and_estimated() {
    for (true_focal_m, seed) in [(0.02575, 1), (0.02375, 2)] {
        let out = wrong_focal(true_focal_m, WANDER_PX, seed);
        let truth = truth_yaw_pitch(&out, "uav-1").expect("truth");
        let r = offline(&out.messages, "uav-1");
        let what = format!("focal {true_focal_m} m, seed {seed}");
        let d = r.diagnosis.as_ref().expect("diagnosed");
        eprintln!("{what}: z {:?} diagnosis {d:?}", z(&r, truth));
        assert_eq!(d.causes, [MisfitCause::CameraModel], "{what}");
        let camera = d.camera.expect("a camera mismatch");
        let scale_truth = true_focal_m / 0.025;
        let k = (camera.focal_scale - scale_truth).abs() / camera.focal_scale_sigma;
        eprintln!(
            "{what}: focal scale {:.5} ± {:.5} for {scale_truth:.4} ({k:.2}σ)",
            camera.focal_scale, camera.focal_scale_sigma
        );
        assert!(k <= 2.0, "{what}: {k:.2}σ from the truth");
        // A determined estimate, not a wide σ that covers anything.
        assert!(camera.focal_scale_sigma < 0.005, "{what}: {camera:?}");
        // The principal point was right: the fit does not invent a shift.
        for axis in 0..2 {
            assert!(
                camera.principal_point_offset_px[axis].abs()
                    <= 3.0 * camera.principal_point_offset_sigma_px[axis],
                "{what}: {camera:?}"
            );
        }
        let zs = z(&r, truth);
        assert!(zs[0] <= 3.0 && zs[1] <= 3.0, "{what}: {zs:?}");
    }
}

/// Not claimed where the camera matches: the same flights with the logged focal length
/// right (the pixel wandering as much) fit, and so does a 3 % error with the target held
/// at the image centre, where it is invisible and harmless (within 3σ): a focal error
/// scales the pixel's offset from the centre, and that offset is small. The other causes'
/// flights (course, time offsets, decoys) name exactly their own cause in the tests above.
#[test]
fn a_matching_camera_or_a_centred_target_gets_no_camera_diagnosis() {
    for seed in [1, 2] {
        let out = five_leg(0.0, 0.0, camera(0.025, 0.025), WANDER_PX, seed);
        let r = offline(&out.messages, "uav-1");
        eprintln!(
            "matching camera, seed {seed}: uw {:.3} diagnosis {:?}",
            r.optimal.unit_weight_sigma, r.diagnosis
        );
        assert_eq!(r.diagnosis, None, "seed {seed}");
    }
    let out = wrong_focal(0.02575, [0.0, 0.0], 1);
    let truth = truth_yaw_pitch(&out, "uav-1").expect("truth");
    let r = offline(&out.messages, "uav-1");
    eprintln!(
        "3 % focal error, target centred: uw {:.3} z {:?} diagnosis {:?}",
        r.optimal.unit_weight_sigma,
        z(&r, truth),
        r.diagnosis
    );
    assert_eq!(r.diagnosis, None);
    let zs = z(&r, truth);
    assert!(zs[0] <= 3.0 && zs[1] <= 3.0, "{zs:?}");
}

/// A fixed-wing flying a racetrack whose long legs pass 150 m abeam a marker at 120 m, so
/// that the line of sight sweeps the pod at up to 7°/s and the 2 Hz gimbal loop lags it,
/// the gimbal loop holding the target up to 150 × 100 px off the centre; its tracker
/// stamped `tracker_late_s` late (output stamps at that latency; 0: exposure stamps) and
/// its gimbal encoders `gimbal_late_s` late. `stare`: a straight leg 1.5 km abeam with the
/// target centred instead, where neither offset shows.
fn sweep(tracker_late_s: f64, gimbal_late_s: f64, stare: bool, seed: u64) -> SimOutput {
    let (trajectory, wander_px) = if stare {
        (
            TrajectorySpec::LevelPass {
                start_m: [-1500.0, 1500.0, 300.0],
                course_deg: 0.0,
                speed_mps: 25.0,
            },
            [0.0, 0.0],
        )
    } else {
        (
            TrajectorySpec::Waypoints {
                points_m: vec![
                    [-500.0, -150.0, 120.0],
                    [500.0, -150.0, 120.0],
                    [500.0, 250.0, 120.0],
                    [-500.0, 250.0, 120.0],
                    [-500.0, -150.0, 120.0],
                    [500.0, -150.0, 120.0],
                ],
                speed_mps: 25.0,
                turn_radius_m: 150.0,
            },
            [150.0, 100.0],
        )
    };
    let flight = Flight {
        name: "sweep",
        duration_s: 150.0,
        marker_sigma_m: 0.03,
        trajectory,
        attitude_late_s: 0.0,
        gnss_sigma_m: [0.03, 0.02],
        camera: camera(0.025, 0.025),
        gimbal_late_s,
        tracker_late_s,
        wander_px,
    };
    simulate(&flight.scenario(), seed).expect("simulates")
}

/// The rotation error of a report against the simulation's truth, degrees.
fn error_deg(out: &SimOutput, r: &CalibrationReport) -> f64 {
    let t = &out.truth.vehicles["uav-1"];
    let [y, p, ro] = t.mount_deg.map(f64::to_radians);
    let truth = boresight_engine::rotation::from_euler_321(y, p, ro);
    let got = r.optimal.pod_from_body.to_rotation_matrix();
    (got * truth.inverse()).angle().to_degrees()
}

#[test]
fn tracker_and_gimbal_offsets_are_estimated_and_applied_on_a_sweeping_flight() {
    let clean = sweep(0.0, 0.0, false, 1);
    let r0 = offline(&clean.messages, "uav-1");
    let o0 = r0.time_offsets.expect("offsets");
    let e0 = error_deg(&clean, &r0);
    eprintln!(
        "clean: error {e0:.4}° offsets {o0:?} diagnosis {:?}",
        r0.diagnosis
    );

    let late = sweep(0.08, 0.04, false, 1);
    let r = offline(&late.messages, "uav-1");
    let o = r.time_offsets.expect("offsets");
    let e = error_deg(&late, &r);
    eprintln!(
        "tracker 80 ms, gimbal 40 ms: error {e:.4}° outliers {} offsets {o:?} diagnosis {:?}",
        outliers(&r),
        r.diagnosis
    );
    // No offset: zero within 2σ, nothing applied.
    assert!(o0.track.late_s.abs() <= 2.0 * o0.track.sigma_s, "{o0:?}");
    assert!(o0.gimbal.late_s.abs() <= 2.0 * o0.gimbal.sigma_s, "{o0:?}");
    assert!(!o0.applied);
    assert!(o.applied, "{o:?}");
    for (what, got, truth) in [("track", o.track, 0.08), ("gimbal", o.gimbal, 0.04)] {
        assert!((got.late_s - truth).abs() <= 0.003, "{what}: {got:?}");
        assert!(got.sigma_s <= 0.003, "{what}: {got:?}");
        assert!(
            (got.late_s - truth).abs() <= 3.0 * got.sigma_s,
            "{what}: {got:?}"
        );
    }
    // Compensated, the calibration is as good as the clean flight's (1.2×, and 0.002° for
    // two errors that are each a few thousandths of a degree).
    assert!(
        e <= 1.2 * e0 + 0.002,
        "error {e:.4}° against {e0:.4}° clean"
    );
    // Left in, the offsets cost accuracy: the same flight without the stream-offset
    // estimate applied (the misfit diagnosis then finds the tracker's part of it alone).
    let as_stamped = calibrate_messages(
        &late.messages,
        &id("uav-1"),
        &CalibrationConfig {
            apply_time_offsets: false,
            ..CalibrationConfig::default()
        },
        &Prior::default(),
    )
    .expect("calibrates");
    let e_stamped = error_deg(&late, &as_stamped);
    eprintln!(
        "as stamped: error {e_stamped:.4}° outliers {} offsets {:?}",
        outliers(&as_stamped),
        as_stamped.time_offsets
    );
    assert!(
        e_stamped > 2.0 * e,
        "{e_stamped:.4}° as stamped, {e:.4}° compensated"
    );
}

#[test]
fn an_offset_a_steady_stare_cannot_show_has_a_large_sigma() {
    let out = sweep(0.08, 0.0, true, 1);
    let r = offline(&out.messages, "uav-1");
    let o = r.time_offsets.expect("offsets");
    eprintln!(
        "stare, tracker 80 ms late: offsets {o:?} diagnosis {:?}",
        r.diagnosis
    );
    assert!(!o.track.significant(), "{o:?}");
    assert!(o.track.sigma_s >= 0.03, "{o:?}");
}

/// The sweeping flight through the online calibrator, message by message in stamp order:
/// its calibration at each of `at_s` after the start (if it has one by then) and at the end.
fn online(out: &SimOutput, at_s: &[f64]) -> (Vec<Option<Calibration>>, Calibration) {
    let mut c = OnlineCalibrator::new(id("uav-1"), OnlineConfig::default(), Prior::default());
    let start_ns = out
        .messages
        .iter()
        .map(Message::stamp_ns)
        .min()
        .unwrap_or(0);
    let mut at: Vec<(u64, Option<Option<Calibration>>)> = at_s
        .iter()
        .map(|s| (start_ns + (s * 1e9) as u64, None))
        .collect();
    for m in &out.messages {
        for (at_ns, got) in &mut at {
            if got.is_none() && m.stamp_ns() >= *at_ns {
                *got = Some(c.solve());
            }
        }
        c.push(m);
        c.process();
    }
    c.flush();
    (
        at.into_iter().map(|(_, got)| got.flatten()).collect(),
        c.solve().expect("solves"),
    )
}

fn calibration_error_deg(out: &SimOutput, c: &Calibration) -> f64 {
    let t = &out.truth.vehicles["uav-1"];
    let [y, p, ro] = t.mount_deg.map(f64::to_radians);
    let truth = boresight_engine::rotation::from_euler_321(y, p, ro);
    let [w, x, yy, z] = c.pod_from_body_wxyz;
    let got = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, yy, z))
        .to_rotation_matrix();
    (got * truth.inverse()).angle().to_degrees()
}

#[test]
fn online_the_offsets_are_estimated_within_the_first_minute_and_applied() {
    let clean = sweep(0.0, 0.0, false, 1);
    let (_, c0) = online(&clean, &[]);
    let e0 = calibration_error_deg(&clean, &c0);
    let o0 = c0.time_offsets_s.expect("offsets");
    eprintln!("online clean: error {e0:.4}° offsets {o0:?}");
    for [v, s] in [o0.track, o0.gimbal] {
        assert!(v.abs() <= 2.0 * s, "{o0:?}");
    }

    let late = sweep(0.08, 0.04, false, 1);
    let (at, end) = online(&late, &[8.0, 60.0]);
    // Before 10 s of frames there is no estimate (a jackknife of blocks that short sees
    // little time-correlated error).
    let early = at[0].as_ref().expect("a calibration after 8 s");
    assert_eq!(early.time_offsets_s, None);
    let minute = at[1].clone().expect("a calibration after a minute");
    for (what, c) in [("after 60 s", &minute), ("at the end", &end)] {
        let o = c.time_offsets_s.expect("offsets");
        let e = calibration_error_deg(&late, c);
        eprintln!("online {what}: error {e:.4}° offsets {o:?}");
    }
    for (what, c) in [("after 60 s", &minute), ("at the end", &end)] {
        let o = c.time_offsets_s.expect("offsets");
        for (stream, [v, s], truth) in [("track", o.track, 0.08), ("gimbal", o.gimbal, 0.04)] {
            assert!((v - truth).abs() <= 0.003, "{what} {stream}: {o:?}");
            assert!(s <= 0.003, "{what} {stream}: {o:?}");
        }
    }
    let e = calibration_error_deg(&late, &end);
    assert!(
        e <= 1.2 * e0 + 0.002,
        "error {e:.4}° against {e0:.4}° clean"
    );
}
