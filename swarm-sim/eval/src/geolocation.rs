//! Geolocation measured end to end: a target of known height located frame by frame from
//! the compensated line of sight, exactly as the bridge publishes target fixes
//! ([`boresight_engine::locate::Locator`] with the online calibration in force), against
//! the simulator's truth.
//!
//! The flight: a fixed-wing at 25 m/s flies a hexagon 500 m above a surveyed marker, its
//! corners 900 m from it on the ground, so the slant range is 0.93–1.03 km and the line of
//! sight 29–33° below the horizon; each leg turns the target's bearing in the body frame
//! by 60° and each corner banks, so the calibration is observable on every axis from the
//! first corner. GNSS is RTK-grade (2 cm correlated, 1 cm white per axis, the vertical
//! twice that; the marker surveyed to 2 cm). From the first converged online calibration
//! on (σ yaw and σ pitch ≤ 0.05°, what the bridge requires by default), every track is
//! located three times: with the calibration then in force, with the true mount, and with
//! none (the pod taken as mounted square), each against the marker's true position.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use boresight_engine::align::{Aligner, SyncConfig};
use boresight_engine::geodesy::{GeodesyModel, Geodetic};
use boresight_engine::locate::Locator;
use boresight_engine::online::{OnlineCalibrator, OnlineConfig};
use boresight_engine::rotation::from_euler_321;
use boresight_engine::time_offset::applied_lateness_ns;
use boresight_engine::wahba::Prior;
use boresight_schemas::{Calibration, VehicleId};
use nalgebra::UnitQuaternion;
use swarm_sim::scenario::{
    AttitudeSpec, CameraSpec, GimbalSpec, GnssSpec, PodSpec, Scenario, TrackerSpec, TrajectorySpec,
    VehicleKind, VehicleSpec,
};
use swarm_sim::simulate;

use crate::ExperimentError;
use crate::common::{site_origin, surveyed_marker, validated};

/// The located (calibrated) vehicle.
pub const VEHICLE: &str = "uav-1";
/// The target it tracks and locates.
pub const TARGET: &str = "car-1";
/// The attitude noise of the flight as measured by default, degrees (1σ per angle, white).
pub const ATTITUDE_NOISE_DEG: f64 = 0.02;
/// Flight height above the marker, m.
const HEIGHT_M: f64 = 500.0;
/// The hexagon's corners' ground distance from the marker, m.
const CORNER_M: f64 = 900.0;
/// Flight time, s (one lap is 216 s; the route is a lap and a third).
const DURATION_S: f64 = 240.0;

/// How a frame was located: index into [`FrameFix::error_ne_m`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mount {
    /// The online calibration in force when the frame arrived.
    Calibrated = 0,
    /// The simulator's true `pod_from_body`.
    True = 1,
    /// No calibration: the pod taken as mounted square to the body.
    Uncalibrated = 2,
}

impl Mount {
    /// Every way a frame is located, in index order.
    pub const ALL: [Self; 3] = [Self::Calibrated, Self::True, Self::Uncalibrated];

    /// Its name in the report.
    pub fn name(self) -> &'static str {
        match self {
            Self::Calibrated => "calibrated (online, as the bridge locates)",
            Self::True => "true mount (the sensors' floor)",
            Self::Uncalibrated => "uncalibrated",
        }
    }
}

/// One located frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameFix {
    /// Seconds since the flight's start.
    pub t_s: f64,
    /// Pod-to-target distance, m.
    pub slant_m: f64,
    /// Located minus true position, north and east, m, per [`Mount`].
    pub error_ne_m: [[f64; 2]; 3],
}

/// One run of the flight.
#[derive(Clone, Debug)]
pub struct GeolocationRun {
    /// Its seed.
    pub seed: u64,
    /// Seconds from the start to the first converged online calibration.
    pub converged_at_s: Option<f64>,
    /// The last calibration's rotation error against the truth, degrees.
    pub final_error_deg: f64,
    /// Frames of the true target located with all three mounts, in time order.
    pub fixes: Vec<FrameFix>,
    /// Frames the tracker had on a wrong object (located, but not the target: left out).
    pub wrong_lock_fixes: usize,
    /// Tracks the calibrated locator could not locate.
    pub unlocated: u64,
}

/// The flight's scenario with attitude noise `attitude_noise_deg` (1σ per angle).
pub fn scenario(attitude_noise_deg: f64) -> Result<Scenario, ExperimentError> {
    let corners: Vec<[f64; 3]> = (0..=8)
        .map(|k| {
            let bearing = (f64::from(k) * 60.0 - 90.0).to_radians();
            [CORNER_M * bearing.cos(), CORNER_M * bearing.sin(), HEIGHT_M]
        })
        .collect();
    let mut marker = surveyed_marker(TARGET, [0.0, 0.0, 0.0], 0.02);
    if let Some(g) = marker.gnss.as_mut() {
        g.rate_hz = 1.0;
    }
    let tracker = TrackerSpec {
        windows_s: vec![[1.0, DURATION_S]],
        pixel_noise_px: 1.0,
        latency_s: 0.04,
        dropout_rate_hz: 0.02,
        wrong_lock_rate_hz: 0.01,
        aim_wander_px: [40.0, 30.0],
        ..TrackerSpec::tracking(TARGET)
    };
    let gimbal = GimbalSpec {
        noise_deg: 0.01,
        yaw_limits_deg: [-180.0, 180.0],
        ..GimbalSpec::default()
    };
    let uav = VehicleSpec {
        angle_of_attack_deg: 2.0,
        attitude: Some(AttitudeSpec {
            noise_deg: attitude_noise_deg,
            ..AttitudeSpec::new(50.0)
        }),
        gnss: Some(GnssSpec {
            sigma_m: 0.02,
            tau_s: 60.0,
            white_sigma_m: 0.01,
            vertical_scale: 2.0,
            ..GnssSpec::moving(5.0)
        }),
        pod: Some(PodSpec {
            lever_arm_m: [0.8, 0.0, 0.2],
            ..PodSpec::new([1.7, -0.9, 0.4], CameraSpec::new(0.025), gimbal, tracker)
        }),
        ..VehicleSpec::new(
            VEHICLE,
            VehicleKind::FixedWing,
            TrajectorySpec::Waypoints {
                points_m: corners,
                speed_mps: 25.0,
                turn_radius_m: 150.0,
            },
        )
    };
    validated(Scenario {
        wind_ned_mps: [1.0, -1.5, 0.0],
        vehicles: vec![marker, uav],
        ..Scenario::new("geolocation-1km", DURATION_S, site_origin())
    })
}

fn id(s: &str) -> Result<VehicleId, ExperimentError> {
    VehicleId::new(s).map_err(|e| ExperimentError::Setup(format!("{s}: {e}")))
}

/// `calibration` with its rotation replaced by `pod_from_body` and no stream offsets.
fn with_rotation(calibration: &Calibration, pod_from_body: &UnitQuaternion<f64>) -> Calibration {
    let q = pod_from_body.quaternion();
    Calibration {
        pod_from_body_wxyz: [q.w, q.i, q.j, q.k],
        time_offsets_s: None,
        ..calibration.clone()
    }
}

/// Flies the flight once with `seed` and locates every frame after the first converged
/// calibration.
pub fn run(seed: u64, attitude_noise_deg: f64) -> Result<GeolocationRun, ExperimentError> {
    let scenario = scenario(attitude_noise_deg)?;
    let out = simulate(&scenario, seed).map_err(|e| ExperimentError::Setup(e.to_string()))?;
    let pod = out
        .truth
        .vehicles
        .get(VEHICLE)
        .ok_or_else(|| ExperimentError::Setup(format!("no truth for {VEHICLE}")))?;
    let [y, p, r] = pod.mount_deg.map(f64::to_radians);
    let true_mount = UnitQuaternion::from_rotation_matrix(&from_euler_321(y, p, r));
    let marker = out
        .models
        .get(TARGET)
        .ok_or_else(|| ExperimentError::Setup(format!("no model for {TARGET}")))?
        .geodetic(0.0);
    let marker = Geodetic {
        lat_rad: marker.lat_rad,
        lon_rad: marker.lon_rad,
        alt_m: marker.height_m,
    };
    // The truth behind each track, by its stamp.
    let frames: BTreeMap<u64, _> = out
        .frames
        .iter()
        .filter(|f| f.vehicle == VEHICLE)
        .map(|f| (f.stamp_ns, f))
        .collect();
    let start_ns = scenario.start_unix_ns;
    let (uav, target) = (id(VEHICLE)?, id(TARGET)?);
    let mut calibrator =
        OnlineCalibrator::new(uav.clone(), OnlineConfig::default(), Prior::default());
    let mut locators = Mount::ALL.map(|_| {
        Locator::new(
            Aligner::new(uav.clone(), SyncConfig::default()),
            target.clone(),
            marker.alt_m,
        )
    });
    let mut in_force: Option<[Calibration; 3]> = None;
    let mut next_solve_ns = start_ns + 1_000_000_000;
    let mut converged_at_s = None;
    // Located positions per mount, by the track's stamp: a frame counts once all three
    // located it.
    let mut located: BTreeMap<u64, [Option<[f64; 2]>; 3]> = BTreeMap::new();
    let mut unlocated = 0;
    for m in &out.messages {
        let now_ns = m.stamp_ns();
        if now_ns >= next_solve_ns {
            next_solve_ns += 1_000_000_000;
            if let Some(c) = calibrator.solve().filter(|c| c.converged) {
                converged_at_s.get_or_insert((now_ns - start_ns) as f64 * 1e-9);
                let identity = UnitQuaternion::identity();
                in_force = Some([
                    c.clone(),
                    with_rotation(&c, &true_mount),
                    with_rotation(&c, &identity),
                ]);
            }
        }
        calibrator.push(m);
        calibrator.process();
        if m.vehicle() != &uav {
            continue;
        }
        for l in &mut locators {
            l.push(m);
        }
        let Some(calibrations) = in_force.as_ref() else {
            continue;
        };
        for (k, (l, c)) in locators.iter_mut().zip(calibrations).enumerate() {
            let track_late_ns = c
                .time_offsets_s
                .as_ref()
                .map_or(0, |o| applied_lateness_ns(o)[0]);
            let (fixes, failed) = l.locate(now_ns, Some(c));
            if k == Mount::Calibrated as usize {
                unlocated += failed;
            }
            for fix in fixes {
                let stamp_ns = fix.stamp_ns.saturating_add_signed(track_late_ns);
                let here = Geodetic {
                    lat_rad: fix.lat_deg.to_radians(),
                    lon_rad: fix.lon_deg.to_radians(),
                    alt_m: fix.alt_m,
                };
                let e = marker.ned_to(&here, GeodesyModel::Wgs84);
                located.entry(stamp_ns).or_default()[k] = Some([e.x, e.y]);
            }
        }
    }
    let mut fixes = Vec::new();
    let mut wrong_lock_fixes = 0;
    for (stamp_ns, errors) in located {
        let (Some(truth), [Some(a), Some(b), Some(c)]) = (frames.get(&stamp_ns), errors) else {
            continue;
        };
        if truth.wrong_lock {
            wrong_lock_fixes += 1;
            continue;
        }
        fixes.push(FrameFix {
            t_s: truth.exposure_ns.saturating_sub(start_ns) as f64 * 1e-9,
            slant_m: truth.range_m,
            error_ne_m: [a, b, c],
        });
    }
    let final_error_deg = calibrator.solve().map_or(f64::NAN, |c| {
        let [w, x, y, z] = c.pod_from_body_wxyz;
        let got = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
        got.angle_to(&true_mount).to_degrees()
    });
    Ok(GeolocationRun {
        seed,
        converged_at_s,
        final_error_deg,
        fixes,
        wrong_lock_fixes,
        unlocated,
    })
}

/// Median, mean and 95th percentile of a set of horizontal errors, m.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stats {
    /// Median, m.
    pub median_m: f64,
    /// Mean, m.
    pub mean_m: f64,
    /// 95th percentile, m.
    pub p95_m: f64,
    /// How many.
    pub count: usize,
}

impl Stats {
    /// Of `errors_m` (NaN-free; empty gives NaN).
    pub fn of(mut errors_m: Vec<f64>) -> Self {
        errors_m.sort_by(f64::total_cmp);
        let n = errors_m.len();
        let at = |q: f64| {
            errors_m
                .get(((n as f64 * q) as usize).min(n.saturating_sub(1)))
                .copied()
                .unwrap_or(f64::NAN)
        };
        Self {
            median_m: at(0.5),
            mean_m: if n == 0 {
                f64::NAN
            } else {
                errors_m.iter().sum::<f64>() / n as f64
            },
            p95_m: at(0.95),
            count: n,
        }
    }
}

/// Horizontal errors of every located frame of `runs`, located with `mount`, m.
pub fn per_frame(runs: &[GeolocationRun], mount: Mount) -> Stats {
    Stats::of(
        runs.iter()
            .flat_map(|r| &r.fixes)
            .map(|f| f.error_ne_m[mount as usize])
            .map(|[n, e]| n.hypot(e))
            .collect(),
    )
}

/// Horizontal errors of the mean position over each whole second of stream time (what a
/// filter averaging a static target's fixes for a second reports), m.
pub fn per_second(runs: &[GeolocationRun], mount: Mount) -> Stats {
    let mut errors = Vec::new();
    for r in runs {
        let mut seconds: BTreeMap<u64, ([f64; 2], usize)> = BTreeMap::new();
        for f in &r.fixes {
            let [n, e] = f.error_ne_m[mount as usize];
            let (sum, count) = seconds.entry(f.t_s as u64).or_insert(([0.0; 2], 0));
            sum[0] += n;
            sum[1] += e;
            *count += 1;
        }
        errors.extend(
            seconds
                .values()
                .map(|([n, e], count)| (n / *count as f64).hypot(e / *count as f64)),
        );
    }
    Stats::of(errors)
}

/// How far the calibrated fix of each frame lies from the same frame located with the true
/// mount, m: the calibration's own share of the error, without the sensors' noise.
pub fn calibration_share(runs: &[GeolocationRun]) -> Stats {
    Stats::of(
        runs.iter()
            .flat_map(|r| &r.fixes)
            .map(|f| {
                let [a, b] = [f.error_ne_m[0], f.error_ne_m[1]];
                (a[0] - b[0]).hypot(a[1] - b[1])
            })
            .collect(),
    )
}

/// Flies seeds `1..=seeds` with `attitude_noise_deg`.
pub fn campaign(
    seeds: u64,
    attitude_noise_deg: f64,
) -> Result<Vec<GeolocationRun>, ExperimentError> {
    (1..=seeds.max(1))
        .map(|seed| run(seed, attitude_noise_deg))
        .collect()
}

/// The report (markdown) of `runs` flown with `attitude_noise_deg`.
pub fn report(runs: &[GeolocationRun], attitude_noise_deg: f64) -> String {
    let mut s = String::new();
    let (lo, hi) = runs
        .iter()
        .flat_map(|r| &r.fixes)
        .fold((f64::INFINITY, 0.0_f64), |(lo, hi), f| {
            (lo.min(f.slant_m), hi.max(f.slant_m))
        });
    let _ = writeln!(
        s,
        "# Geolocation at {:.2}–{:.2} km, RTK-grade GNSS, attitude noise {attitude_noise_deg}° ({} runs)\n",
        lo / 1000.0,
        hi / 1000.0,
        runs.len()
    );
    let _ = writeln!(
        s,
        "| located with | frames | per frame median / mean / 95 % | 1 s means | 1 s means median / mean / 95 % |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|");
    for mount in Mount::ALL {
        let (f, m) = (per_frame(runs, mount), per_second(runs, mount));
        let _ = writeln!(
            s,
            "| {} | {} | {:.2} / {:.2} / {:.2} m | {} | {:.2} / {:.2} / {:.2} m |",
            mount.name(),
            f.count,
            f.median_m,
            f.mean_m,
            f.p95_m,
            m.count,
            m.median_m,
            m.mean_m,
            m.p95_m
        );
    }
    let c = calibration_share(runs);
    let _ = writeln!(
        s,
        "\nThe calibration's own share (calibrated fix minus the same frame's fix with the true mount): median {:.3} m, mean {:.3} m, 95 % {:.3} m.",
        c.median_m, c.mean_m, c.p95_m
    );
    let _ = writeln!(s, "\nPer run:\n");
    for r in runs {
        let _ = writeln!(
            s,
            "- seed {}: first converged at {}, final calibration error {:.4}°, {} frames located, {} wrong-lock frames left out, {} not located; calibrated per frame median {:.2} m",
            r.seed,
            r.converged_at_s
                .map_or("never".to_string(), |t| format!("{t:.0} s")),
            r.final_error_deg,
            r.fixes.len(),
            r.wrong_lock_fixes,
            r.unlocated,
            per_frame(std::slice::from_ref(r), Mount::Calibrated).median_m
        );
    }
    s
}
