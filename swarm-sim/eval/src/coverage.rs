//! Monte Carlo coverage of the reported σ: many simulated flights over
//! varied geometry, each judged at every solve, online and offline.
//!
//! A flight is one of [`FlightKind`] with its parameters drawn from a seeded ChaCha
//! stream: a straight approach, a partial or a full orbit, a rotary or a fixed-wing
//! take-off, a moving peer (UAV or ground unit) or a target switch. GNSS error is the
//! simulator's first-order Gauss–Markov process (σ 0.1–1.5 m per axis, τ 20–120 s) with
//! white noise on top, for the calibrated UAV and for its moving targets; a marker's
//! survey error is one constant draw. Every fix reports `h_acc_m` honestly
//! (`hypot(σ, white)`), as a receiver does.
//!
//! The online calibrator is fed the flight in stamp order and solved once a second of
//! stream time; the offline calibration is run on the tracks of the first T seconds,
//! every [`OFFLINE_STEP_S`]. At every solve that says `converged` (σ yaw and σ pitch ≤
//! 0.05°), the true yaw and pitch errors are compared with the σ then reported.

use std::fmt::Write as _;
use std::path::Path;

use boresight_engine::calibrate::{CalibrationConfig, calibrate_messages};
use boresight_engine::online::{OnlineCalibrator, OnlineConfig};
use boresight_engine::rotation::wrap_pi;
use boresight_engine::time_offset::applied_lateness_ns;
use boresight_engine::wahba::Prior;
use boresight_schemas::{Message, VehicleId};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;

use crate::ExperimentError;
use crate::common::{rounded, site_origin, surveyed_marker, validated};
use crate::plot::{Series, Style, chart};
use swarm_sim::scenario::{
    AttitudeSpec, CameraSpec, GimbalSpec, GnssMode, GnssSpec, PodSpec, Scenario, ScheduleEntry,
    TrackerSpec, TrajectorySpec, TurnDirection, VehicleKind, VehicleSpec,
};
use swarm_sim::simulate;

/// The converged criterion (OnlineConfig's default), degrees.
pub const CONVERGE_SIGMA_DEG: f64 = 0.05;
/// Online solve period, s of stream time.
pub const ONLINE_STEP_S: f64 = 1.0;
/// Offline calibrations every this many seconds of tracking, by default.
pub const OFFLINE_STEP_S: f64 = 10.0;
/// The calibrated vehicle of every flight.
pub const VEHICLE: &str = "uav-1";

/// The geometry of one flight.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum FlightKind {
    /// Level, straight toward a point near the marker (never overflying it).
    StraightApproach,
    /// A straight approach that joins an orbit about the marker, flown in part.
    PartialOrbit,
    /// A whole orbit about the marker (fixed-wing or rotary).
    FullOrbit,
    /// A rotary take-off beside a marker, climb and egress.
    RotaryTakeoff,
    /// A fixed-wing take-off roll toward a marker ahead.
    TakeoffRoll,
    /// Tracking a moving peer: a leader UAV flown in formation, or a ground unit.
    MovingPeer,
    /// Waypoints, switching from a marker to a ground unit mid-flight.
    TargetSwitch,
}

impl FlightKind {
    /// Every kind, in the order flights cycle through them.
    pub const ALL: [FlightKind; 7] = [
        Self::StraightApproach,
        Self::PartialOrbit,
        Self::FullOrbit,
        Self::RotaryTakeoff,
        Self::TakeoffRoll,
        Self::MovingPeer,
        Self::TargetSwitch,
    ];

    /// Short name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Self::StraightApproach => "straight approach",
            Self::PartialOrbit => "partial orbit",
            Self::FullOrbit => "full orbit",
            Self::RotaryTakeoff => "rotary take-off",
            Self::TakeoffRoll => "take-off roll",
            Self::MovingPeer => "moving peer",
            Self::TargetSwitch => "target switch",
        }
    }
}

/// One solve of one calibration, judged against the truth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolvePoint {
    /// Seconds since the flight's first track.
    pub t_s: f64,
    /// σ yaw and σ pitch both ≤ the criterion.
    pub converged: bool,
    /// All three axes observable.
    pub observable: bool,
    /// Estimate minus truth, yaw and pitch, radians.
    pub error_rad: [f64; 2],
    /// Reported 1σ, yaw and pitch, radians.
    pub sigma_rad: [f64; 2],
}

impl SolvePoint {
    /// |error| / σ per axis.
    pub fn z(&self) -> [f64; 2] {
        [0, 1].map(|k| self.error_rad[k].abs() / self.sigma_rad[k])
    }
}

/// Everything measured on one flight.
#[derive(Clone, Debug)]
pub struct FlightResult {
    /// Index in the campaign (also keys its random draws).
    pub index: u64,
    /// Geometry.
    pub kind: FlightKind,
    /// Online solves, once a second.
    pub online: Vec<SolvePoint>,
    /// Offline solves on growing prefixes.
    pub offline: Vec<SolvePoint>,
    /// Decoy share of the track messages (0 here; see the breakdown experiment).
    pub wrong_lock_share: f64,
    /// Whether the last online and the last offline calibration apply a stream time
    /// offset (beyond 5σ; none of these flights has one).
    pub offsets_applied: [bool; 2],
}

/// The counts that make a coverage figure.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Coverage {
    /// Converged solves.
    pub converged: usize,
    /// Converged solves with yaw within kσ, k = 2, 3.
    pub yaw_within: [usize; 2],
    /// Same for pitch.
    pub pitch_within: [usize; 2],
    /// Converged solves with both axes within kσ.
    pub both_within: [usize; 2],
    /// Flights with at least one converged solve.
    pub flights_converging: usize,
    /// Flights with a converged solve beyond 3σ on yaw or pitch.
    pub flights_with_miss_3sigma: usize,
    /// Flights.
    pub flights: usize,
    /// Flights converged at their last solve.
    pub converged_at_end: usize,
    /// Median seconds from the first track to the first converged solve (converging
    /// flights).
    pub median_time_to_converge_s: f64,
    /// RMS of the true yaw, pitch error at the last solve of flights converged there, rad.
    pub rms_final_error_rad: [f64; 2],
    /// RMS of error / σ over the converged solves, yaw and pitch: 1 for an honest σ,
    /// below it for a timid one.
    pub rms_z: [f64; 2],
}

impl Coverage {
    /// Share of converged solves with yaw and pitch each within kσ (index 0: 2σ, 1: 3σ),
    /// the worse of the two axes.
    pub fn share_within(&self, k: usize) -> f64 {
        let n = self.converged.max(1) as f64;
        (self.yaw_within[k].min(self.pitch_within[k])) as f64 / n
    }

    /// Share of converged solves with both axes within kσ.
    pub fn share_both_within(&self, k: usize) -> f64 {
        self.both_within[k] as f64 / self.converged.max(1) as f64
    }
}

/// Counts coverage over the chosen solves of `flights`.
pub fn coverage<'a>(
    flights: impl IntoIterator<Item = &'a FlightResult>,
    pick: impl Fn(&FlightResult) -> &[SolvePoint],
) -> Coverage {
    let mut c = Coverage::default();
    let mut times = Vec::new();
    let mut final_sq = [0.0; 2];
    let mut z_sq = [0.0; 2];
    for f in flights {
        c.flights += 1;
        let solves = pick(f);
        let mut first = None;
        let mut missed = false;
        for s in solves.iter().filter(|s| s.converged) {
            first.get_or_insert(s.t_s);
            c.converged += 1;
            let z = s.z();
            for (sq, z) in z_sq.iter_mut().zip(z) {
                *sq += z * z;
            }
            for (k, limit) in [2.0, 3.0].into_iter().enumerate() {
                c.yaw_within[k] += usize::from(z[0] <= limit);
                c.pitch_within[k] += usize::from(z[1] <= limit);
                c.both_within[k] += usize::from(z[0] <= limit && z[1] <= limit);
            }
            missed |= z[0] > 3.0 || z[1] > 3.0;
        }
        if let Some(t) = first {
            c.flights_converging += 1;
            times.push(t);
        }
        c.flights_with_miss_3sigma += usize::from(missed);
        if let Some(last) = solves.last().filter(|s| s.converged) {
            c.converged_at_end += 1;
            for (sq, e) in final_sq.iter_mut().zip(last.error_rad) {
                *sq += e.powi(2);
            }
        }
    }
    times.sort_by(f64::total_cmp);
    c.median_time_to_converge_s = times.get(times.len() / 2).copied().unwrap_or(f64::NAN);
    let n = c.converged_at_end.max(1) as f64;
    c.rms_final_error_rad = final_sq.map(|s| (s / n).sqrt());
    let n = c.converged.max(1) as f64;
    c.rms_z = z_sq.map(|s| (s / n).sqrt());
    c
}

fn uniform(rng: &mut ChaCha20Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

fn log_uniform(rng: &mut ChaCha20Rng, lo: f64, hi: f64) -> f64 {
    (lo.ln() + (hi.ln() - lo.ln()) * rng.random::<f64>()).exp()
}

/// The random parts every flight shares: GNSS, noise, mount.
struct Common {
    gnss: GnssSpec,
    attitude: AttitudeSpec,
    mount_deg: [f64; 3],
    /// Noise, latency and faults; no target.
    tracker: TrackerSpec,
}

fn common(rng: &mut ChaCha20Rng, rotary: bool) -> Common {
    let sigma = log_uniform(rng, 0.1, 1.5);
    let tau = uniform(rng, 20.0, 120.0);
    let white = uniform(rng, 0.05, 0.3);
    let att_noise = uniform(rng, 0.01, 0.03);
    let mount = [
        uniform(rng, -3.0, 3.0),
        uniform(rng, -3.0, 3.0),
        uniform(rng, -1.5, 1.5),
    ];
    let px = uniform(rng, 0.5, 1.5);
    let latency = uniform(rng, 0.02, 0.06);
    Common {
        gnss: GnssSpec {
            phase_s: 0.03,
            sigma_m: rounded(sigma, 3),
            tau_s: rounded(tau, 1),
            white_sigma_m: rounded(white, 3),
            ..GnssSpec::moving(5.0)
        },
        attitude: AttitudeSpec {
            phase_s: 0.004,
            noise_deg: rounded(att_noise, 4),
            ..AttitudeSpec::new(if rotary { 100.0 } else { 50.0 })
        },
        mount_deg: mount.map(|m| rounded(m, 3)),
        tracker: TrackerSpec {
            pixel_noise_px: rounded(px, 2),
            latency_s: rounded(latency, 3),
            dropout_rate_hz: 0.02,
            wrong_lock_rate_hz: 0.01,
            ..TrackerSpec::default()
        },
    }
}

/// A flight's scenario before its vehicles: `wind` is north, east, m/s.
fn header(name: &str, duration_s: f64, wind: [f64; 2]) -> Scenario {
    Scenario {
        wind_ned_mps: [rounded(wind[0], 2), rounded(wind[1], 2), 0.0],
        ..Scenario::new(name, rounded(duration_s, 1), site_origin())
    }
}

fn marker(rng: &mut ChaCha20Rng, id: &str, position_m: [f64; 3]) -> VehicleSpec {
    let survey = log_uniform(rng, 0.02, 0.5);
    surveyed_marker(id, position_m.map(|x| rounded(x, 1)), rounded(survey, 3))
}

fn ground_unit(rng: &mut ChaCha20Rng, id: &str, around_m: [f64; 2]) -> VehicleSpec {
    let heading = uniform(rng, 0.0, std::f64::consts::TAU);
    let leg = uniform(rng, 200.0, 500.0);
    let (n, e) = (around_m[0], around_m[1]);
    let p1 = [n + leg * heading.cos(), e + leg * heading.sin()];
    let turn = heading + std::f64::consts::FRAC_PI_2;
    let p2 = [p1[0] + leg * turn.cos(), p1[1] + leg * turn.sin()];
    let sigma = log_uniform(rng, 0.1, 1.0);
    let tau = uniform(rng, 20.0, 120.0);
    let speed = uniform(rng, 3.0, 10.0);
    let on_ground = |p: [f64; 2]| [rounded(p[0], 1), rounded(p[1], 1), 0.0];
    VehicleSpec {
        gnss: Some(GnssSpec {
            sigma_m: rounded(sigma, 3),
            tau_s: rounded(tau, 1),
            white_sigma_m: 0.1,
            ..GnssSpec::moving(2.0)
        }),
        ..VehicleSpec::new(
            id,
            VehicleKind::Ground,
            TrajectorySpec::Waypoints {
                points_m: vec![on_ground([n, e]), on_ground(p1), on_ground(p2)],
                speed_mps: rounded(speed, 1),
                turn_radius_m: 15.0,
            },
        )
    }
}

/// The calibrated UAV: `targets` gives whom its tracker follows when (`target`,
/// `windows_s`, `schedule`), `c` the rest.
fn uav(
    c: &Common,
    kind: VehicleKind,
    trajectory: TrajectorySpec,
    focal_length_m: f64,
    lever_arm_m: [f64; 3],
    targets: TrackerSpec,
) -> VehicleSpec {
    let tracker = TrackerSpec {
        target: targets.target,
        windows_s: targets.windows_s,
        schedule: targets.schedule,
        ..c.tracker.clone()
    };
    VehicleSpec {
        angle_of_attack_deg: if kind == VehicleKind::FixedWing {
            2.0
        } else {
            0.0
        },
        attitude: Some(c.attitude.clone()),
        gnss: Some(c.gnss.clone()),
        pod: Some(PodSpec {
            lever_arm_m,
            ..PodSpec::new(
                c.mount_deg,
                CameraSpec {
                    phase_s: 0.002,
                    ..CameraSpec::new(focal_length_m)
                },
                GimbalSpec {
                    noise_deg: 0.01,
                    yaw_limits_deg: [-180.0, 180.0],
                    ..GimbalSpec::default()
                },
                tracker,
            )
        }),
        ..VehicleSpec::new(VEHICLE, kind, trajectory)
    }
}

/// A tracker on `target` from 1 s on (a take-off's first second has no lock yet).
fn tracking_from_1_s(target: &str) -> TrackerSpec {
    TrackerSpec {
        windows_s: vec![[1.0, 1000.0]],
        ..TrackerSpec::tracking(target)
    }
}

fn turn(clockwise: bool) -> TurnDirection {
    if clockwise {
        TurnDirection::Cw
    } else {
        TurnDirection::Ccw
    }
}

/// The scenario of flight `index` of a campaign seeded `seed`, validated.
pub fn flight_scenario(seed: u64, index: u64) -> Result<(FlightKind, Scenario), ExperimentError> {
    let kind = FlightKind::ALL[(index % FlightKind::ALL.len() as u64) as usize];
    let mut rng = ChaCha20Rng::seed_from_u64(seed.wrapping_mul(1_000_003).wrapping_add(index));
    let wind = [uniform(&mut rng, -3.0, 3.0), uniform(&mut rng, -3.0, 3.0)];
    let fw_lever_m = [0.8, 0.0, 0.2];
    let rot_lever_m = [0.1, 0.0, 0.15];
    let scenario = match kind {
        FlightKind::StraightApproach => {
            let c = common(&mut rng, false);
            let d = uniform(&mut rng, 1500.0, 3500.0);
            let lateral = uniform(&mut rng, -600.0, 600.0);
            let course = uniform(&mut rng, 0.0, 360.0_f64).to_radians();
            let speed = uniform(&mut rng, 20.0, 30.0);
            let height = uniform(&mut rng, 150.0, 500.0);
            let start = [
                -d * course.cos() - lateral * course.sin(),
                -d * course.sin() + lateral * course.cos(),
            ];
            let duration = ((d - 300.0) / speed).min(100.0);
            let marker = marker(&mut rng, "car-1", [0.0, 0.0, 0.0]);
            let uav = uav(
                &c,
                VehicleKind::FixedWing,
                TrajectorySpec::LevelPass {
                    start_m: [start[0], start[1], height].map(|x| rounded(x, 1)),
                    course_deg: rounded(course.to_degrees(), 2),
                    speed_mps: rounded(speed, 1),
                },
                0.025,
                fw_lever_m,
                TrackerSpec::tracking("car-1"),
            );
            Scenario {
                vehicles: vec![marker, uav],
                ..header("straight-approach", duration, wind)
            }
        }
        FlightKind::PartialOrbit => {
            let c = common(&mut rng, false);
            let radius = uniform(&mut rng, 400.0, 1500.0);
            let approach = uniform(&mut rng, 500.0, 2000.0);
            let speed = uniform(&mut rng, 20.0, 28.0);
            let height = uniform(&mut rng, 150.0, 500.0);
            let fraction = uniform(&mut rng, 0.15, 0.6);
            let duration =
                (approach / speed + fraction * std::f64::consts::TAU * radius / speed).min(150.0);
            let course = uniform(&mut rng, 0.0, 360.0);
            let direction = turn(rng.random::<bool>());
            let marker = marker(&mut rng, "car-1", [0.0, 0.0, 0.0]);
            let uav = uav(
                &c,
                VehicleKind::FixedWing,
                TrajectorySpec::ApproachOrbit {
                    centre_m: [0.0, 0.0, rounded(height, 1)],
                    radius_m: rounded(radius, 1),
                    speed_mps: rounded(speed, 1),
                    direction,
                    approach_course_deg: rounded(course, 1),
                    approach_length_m: rounded(approach, 1),
                },
                0.025,
                fw_lever_m,
                TrackerSpec::tracking("car-1"),
            );
            Scenario {
                vehicles: vec![marker, uav],
                ..header("partial-orbit", duration, wind)
            }
        }
        FlightKind::FullOrbit => {
            let rotary = rng.random::<bool>();
            let c = common(&mut rng, rotary);
            let (radius, speed, height) = if rotary {
                (
                    uniform(&mut rng, 120.0, 300.0),
                    uniform(&mut rng, 10.0, 14.0),
                    uniform(&mut rng, 80.0, 200.0),
                )
            } else {
                (
                    uniform(&mut rng, 250.0, 600.0),
                    uniform(&mut rng, 20.0, 28.0),
                    uniform(&mut rng, 150.0, 400.0),
                )
            };
            let duration = (1.05 * std::f64::consts::TAU * radius / speed).min(160.0);
            let bearing = uniform(&mut rng, 0.0, 360.0);
            let direction = turn(rng.random::<bool>());
            let marker = marker(&mut rng, "car-1", [0.0, 0.0, 0.0]);
            let uav = uav(
                &c,
                if rotary {
                    VehicleKind::Rotary
                } else {
                    VehicleKind::FixedWing
                },
                TrajectorySpec::Orbit {
                    centre_m: [0.0, 0.0, rounded(height, 1)],
                    radius_m: rounded(radius, 1),
                    speed_mps: rounded(speed, 1),
                    direction,
                    start_bearing_deg: rounded(bearing, 1),
                },
                0.025,
                if rotary { rot_lever_m } else { fw_lever_m },
                TrackerSpec::tracking("car-1"),
            );
            Scenario {
                vehicles: vec![marker, uav],
                ..header("full-orbit", duration, wind)
            }
        }
        FlightKind::RotaryTakeoff => {
            let c = common(&mut rng, true);
            let bearing = uniform(&mut rng, 0.0, 360.0_f64).to_radians();
            let dist = uniform(&mut rng, 20.0, 60.0);
            let climb = uniform(&mut rng, 40.0, 100.0);
            let egress = uniform(&mut rng, 0.0, 360.0);
            let yaw = uniform(&mut rng, 0.0, 360.0);
            let duration = uniform(&mut rng, 40.0, 60.0);
            let marker = marker(
                &mut rng,
                "marker-1",
                [dist * bearing.cos(), dist * bearing.sin(), 0.0],
            );
            let uav = uav(
                &c,
                VehicleKind::Rotary,
                TrajectorySpec::VerticalTakeoff {
                    start_m: [0.0, 0.0, 0.5],
                    climb_rate_mps: 3.0,
                    climb_height_m: rounded(climb, 1),
                    egress_course_deg: rounded(egress, 1),
                    egress_accel_mps2: 2.0,
                    egress_speed_mps: 12.0,
                    yaw_deg: Some(rounded(yaw, 1)),
                },
                0.0072,
                rot_lever_m,
                tracking_from_1_s("marker-1"),
            );
            Scenario {
                vehicles: vec![marker, uav],
                ..header("rotary-takeoff", duration, wind)
            }
        }
        FlightKind::TakeoffRoll => {
            let c = common(&mut rng, false);
            let ahead = uniform(&mut rng, 300.0, 1500.0);
            let side = uniform(&mut rng, -150.0, 150.0);
            let duration = uniform(&mut rng, 30.0, 50.0);
            let marker = marker(&mut rng, "marker-1", [ahead, side, 0.0]);
            let uav = uav(
                &c,
                VehicleKind::FixedWing,
                TrajectorySpec::TakeoffRoll {
                    start_m: [0.0, 0.0, 0.0],
                    course_deg: 0.0,
                    accel_mps2: 2.5,
                    rotate_speed_mps: 20.0,
                    climb_deg: 8.0,
                    level_off_m: 120.0,
                },
                0.025,
                fw_lever_m,
                tracking_from_1_s("marker-1"),
            );
            Scenario {
                vehicles: vec![marker, uav],
                ..header("takeoff-roll", duration, wind)
            }
        }
        FlightKind::MovingPeer => {
            let peer_uav = rng.random::<bool>();
            if peer_uav {
                let c = common(&mut rng, false);
                let leader_sigma = log_uniform(&mut rng, 0.1, 1.5);
                let leader_tau = uniform(&mut rng, 20.0, 120.0);
                let radius = uniform(&mut rng, 300.0, 600.0);
                let offset = [
                    uniform(&mut rng, -400.0, -150.0),
                    uniform(&mut rng, -200.0, 200.0),
                    uniform(&mut rng, -40.0, 40.0),
                ];
                let duration = uniform(&mut rng, 80.0, 120.0);
                let leader = VehicleSpec {
                    angle_of_attack_deg: 2.0,
                    attitude: Some(AttitudeSpec {
                        noise_deg: 0.02,
                        ..AttitudeSpec::new(50.0)
                    }),
                    gnss: Some(GnssSpec {
                        sigma_m: rounded(leader_sigma, 3),
                        tau_s: rounded(leader_tau, 1),
                        white_sigma_m: 0.2,
                        ..GnssSpec::moving(5.0)
                    }),
                    ..VehicleSpec::new(
                        "uav-0",
                        VehicleKind::FixedWing,
                        TrajectorySpec::FigureEight {
                            centre_m: [0.0, 0.0, 300.0],
                            radius_m: rounded(radius, 1),
                            speed_mps: 22.0,
                            course_deg: 0.0,
                        },
                    )
                };
                let uav = uav(
                    &c,
                    VehicleKind::FixedWing,
                    TrajectorySpec::Follow {
                        leader: "uav-0".into(),
                        offset_m: offset.map(|x| rounded(x, 1)),
                    },
                    0.0072,
                    fw_lever_m,
                    TrackerSpec::tracking("uav-0"),
                );
                Scenario {
                    vehicles: vec![leader, uav],
                    ..header("moving-peer-uav", duration, wind)
                }
            } else {
                let c = common(&mut rng, true);
                let radius = uniform(&mut rng, 200.0, 500.0);
                let height = uniform(&mut rng, 100.0, 250.0);
                let duration = uniform(&mut rng, 80.0, 120.0);
                let ground = ground_unit(&mut rng, "ugv-1", [0.0, 0.0]);
                let uav = uav(
                    &c,
                    VehicleKind::Rotary,
                    TrajectorySpec::Orbit {
                        centre_m: [0.0, 0.0, rounded(height, 1)],
                        radius_m: rounded(radius, 1),
                        speed_mps: 12.0,
                        direction: TurnDirection::Ccw,
                        start_bearing_deg: 0.0,
                    },
                    0.025,
                    rot_lever_m,
                    TrackerSpec::tracking("ugv-1"),
                );
                Scenario {
                    vehicles: vec![ground, uav],
                    ..header("moving-peer-ground", duration, wind)
                }
            }
        }
        FlightKind::TargetSwitch => {
            let c = common(&mut rng, false);
            let duration = uniform(&mut rng, 70.0, 110.0);
            let switch = uniform(&mut rng, 0.3, 0.6) * duration;
            let height = rounded(uniform(&mut rng, 250.0, 500.0), 1);
            let east = rounded(uniform(&mut rng, 800.0, 1500.0), 1);
            let ground_at = [
                uniform(&mut rng, 1000.0, 2500.0),
                uniform(&mut rng, -500.0, 500.0),
            ];
            let marker = marker(&mut rng, "car-1", [0.0, 0.0, 0.0]);
            let ground = ground_unit(&mut rng, "ugv-1", ground_at);
            let uav = uav(
                &c,
                VehicleKind::FixedWing,
                TrajectorySpec::Waypoints {
                    points_m: vec![
                        [-1500.0, -east, height],
                        [-1500.0, east, height],
                        [1000.0, east, height],
                    ],
                    speed_mps: 25.0,
                    turn_radius_m: 150.0,
                },
                0.025,
                fw_lever_m,
                TrackerSpec {
                    schedule: vec![
                        ScheduleEntry {
                            target: "car-1".into(),
                            from_s: 1.0,
                            to_s: rounded(switch, 1),
                        },
                        ScheduleEntry {
                            target: "ugv-1".into(),
                            from_s: rounded(switch + 2.0, 1),
                            to_s: rounded(duration, 1),
                        },
                    ],
                    ..TrackerSpec::default()
                },
            );
            Scenario {
                vehicles: vec![marker, ground, uav],
                ..header("target-switch", duration, wind)
            }
        }
    };
    // The check a scenario file gets from `Scenario::from_toml`.
    scenario
        .validate()
        .map_err(|e| ExperimentError::Setup(format!("flight {index} ({}): {e}", kind.name())))?;
    Ok((kind, scenario))
}

/// Truth of a vehicle's mount, yaw and pitch, radians.
pub fn truth_yaw_pitch(
    out: &swarm_sim::SimOutput,
    vehicle: &str,
) -> Result<[f64; 2], ExperimentError> {
    let t = out
        .truth
        .vehicles
        .get(vehicle)
        .ok_or_else(|| ExperimentError::Setup(format!("{vehicle} has no pod")))?;
    Ok([t.mount_deg[0].to_radians(), t.mount_deg[1].to_radians()])
}

fn point(
    t_s: f64,
    yaw_pitch_rad: [f64; 2],
    sigma_rad: [f64; 2],
    observable: bool,
    truth: [f64; 2],
) -> SolvePoint {
    let converged_limit = CONVERGE_SIGMA_DEG.to_radians();
    SolvePoint {
        t_s,
        converged: sigma_rad[0] <= converged_limit && sigma_rad[1] <= converged_limit,
        observable,
        error_rad: [
            wrap_pi(yaw_pitch_rad[0] - truth[0]),
            yaw_pitch_rad[1] - truth[1],
        ],
        sigma_rad,
    }
}

/// Flies one flight's messages through `vehicle`'s online calibrator (a solve every
/// [`ONLINE_STEP_S`] of stream time) and the offline one (prefixes every
/// `offline_step_s` of tracking; 0 = none), judging each solve against `truth` (yaw,
/// pitch, radians).
pub fn judge_messages(
    messages: &[Message],
    vehicle: &str,
    truth: [f64; 2],
    online_config: &OnlineConfig,
    offline_config: &CalibrationConfig,
    offline_step_s: f64,
) -> Result<(Vec<SolvePoint>, Vec<SolvePoint>), ExperimentError> {
    judge_flight(
        messages,
        vehicle,
        truth,
        online_config,
        offline_config,
        offline_step_s,
    )
    .map(|j| (j.online, j.offline))
}

/// What [`judge_flight`] finds.
#[derive(Clone, Debug)]
pub struct Judged {
    /// Online solves.
    pub online: Vec<SolvePoint>,
    /// Offline solves.
    pub offline: Vec<SolvePoint>,
    /// Whether the last online and the last offline calibration apply a stream offset.
    pub offsets_applied: [bool; 2],
}

/// [`judge_messages`], and whether the last calibrations apply a stream time offset.
pub fn judge_flight(
    messages: &[Message],
    vehicle: &str,
    truth: [f64; 2],
    online_config: &OnlineConfig,
    offline_config: &CalibrationConfig,
    offline_step_s: f64,
) -> Result<Judged, ExperimentError> {
    let id = VehicleId::new(vehicle).map_err(|e| ExperimentError::Setup(e.to_string()))?;
    let first_ns = messages
        .iter()
        .find_map(|m| match m {
            Message::Track(t) if t.vehicle == id => Some(t.stamp_ns),
            _ => None,
        })
        .ok_or_else(|| ExperimentError::Setup(format!("{vehicle} never tracks")))?;
    let since = |ns: u64| (ns.saturating_sub(first_ns)) as f64 * 1e-9;

    let mut online = OnlineCalibrator::new(id.clone(), *online_config, Prior::default());
    let mut online_points = Vec::new();
    let step_ns = (ONLINE_STEP_S * 1e9) as u64;
    let mut next_ns = first_ns + step_ns;
    for m in messages {
        online.push(m);
        if m.stamp_ns() >= next_ns {
            online.process();
            if let Some(c) = online.solve() {
                online_points.push(point(
                    since(m.stamp_ns()),
                    [c.yaw_rad, c.pitch_rad],
                    [c.sigma_rad[0], c.sigma_rad[1]],
                    c.observable,
                    truth,
                ));
            }
            next_ns = m.stamp_ns() + step_ns;
        }
    }
    online.flush();
    let mut offsets_applied = [false; 2];
    if let Some(c) = online.solve() {
        offsets_applied[0] = c
            .time_offsets_s
            .as_ref()
            .is_some_and(|o| applied_lateness_ns(o) != [0, 0]);
        let last_ns = messages.last().map_or(first_ns, Message::stamp_ns);
        online_points.push(point(
            since(last_ns),
            [c.yaw_rad, c.pitch_rad],
            [c.sigma_rad[0], c.sigma_rad[1]],
            c.observable,
            truth,
        ));
    }

    let mut offline_points = Vec::new();
    if offline_step_s > 0.0 {
        let last_track_ns = messages
            .iter()
            .filter_map(|m| match m {
                Message::Track(t) if t.vehicle == id => Some(t.stamp_ns),
                _ => None,
            })
            .max()
            .unwrap_or(first_ns);
        let span_s = since(last_track_ns);
        let mut t = offline_step_s.min(span_s);
        loop {
            let until_ns = first_ns + (t * 1e9) as u64;
            let selected = messages.iter().filter(|m| match m {
                Message::Track(tr) => tr.stamp_ns <= until_ns,
                _ => true,
            });
            if let Ok(r) = calibrate_messages(selected, &id, offline_config, &Prior::default()) {
                offsets_applied[1] = r.time_offsets.is_some_and(|o| o.applied);
                let s = &r.optimal;
                offline_points.push(point(
                    t,
                    [s.euler.yaw_rad, s.euler.pitch_rad],
                    [s.sigma_rad[0], s.sigma_rad[1]],
                    s.observable,
                    truth,
                ));
            }
            if t >= span_s {
                break;
            }
            t = (t + offline_step_s).min(span_s);
        }
    }
    Ok(Judged {
        online: online_points,
        offline: offline_points,
        offsets_applied,
    })
}

/// The positioning a campaign's vehicles have.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Positioning {
    /// The campaign's draws as they are: GNSS σ 0.1–1.5 m, markers surveyed to 0.02–0.5 m.
    #[default]
    Standard,
    /// RTK-grade: every draw's correlated GNSS error scaled by 1/50 (0.2–3 cm per axis),
    /// its white part and a marker's survey error by 1/20 (2.5–15 mm, 1–25 mm), the
    /// vertical twice the horizontal (what an RTK fix gives and reports).
    Rtk,
}

impl Positioning {
    /// `scenario` with its vehicles' GNSS at this grade.
    pub fn apply(self, mut scenario: Scenario) -> Scenario {
        if self == Self::Rtk {
            for gnss in scenario.vehicles.iter_mut().filter_map(|v| v.gnss.as_mut()) {
                let moving = gnss.mode == GnssMode::Moving;
                gnss.sigma_m = rounded(gnss.sigma_m / if moving { 50.0 } else { 20.0 }, 5);
                gnss.white_sigma_m = rounded(gnss.white_sigma_m / 20.0, 5);
                if moving {
                    gnss.vertical_scale = 2.0;
                }
            }
        }
        scenario
    }
}

/// Simulates and judges flight `index` of campaign `seed`.
pub fn run_flight(
    seed: u64,
    index: u64,
    positioning: Positioning,
    online_config: &OnlineConfig,
    offline_config: &CalibrationConfig,
    offline_step_s: f64,
) -> Result<FlightResult, ExperimentError> {
    let (kind, scenario) = flight_scenario(seed, index)?;
    let scenario = validated(positioning.apply(scenario))?;
    let out = simulate(&scenario, seed.wrapping_add(index))
        .map_err(|e| ExperimentError::Setup(e.to_string()))?;
    let truth = truth_yaw_pitch(&out, VEHICLE)?;
    let judged = judge_flight(
        &out.messages,
        VEHICLE,
        truth,
        online_config,
        offline_config,
        offline_step_s,
    )?;
    Ok(FlightResult {
        index,
        kind,
        online: judged.online,
        offline: judged.offline,
        wrong_lock_share: 0.0,
        offsets_applied: judged.offsets_applied,
    })
}

/// A whole campaign: `flights` flights of campaign `seed`, on `threads` threads, offline
/// calibrations every `offline_step_s` (0 = none), with the given engine settings
/// (`online_config.calibration` is used offline too).
pub fn campaign(
    seed: u64,
    flights: u64,
    threads: usize,
    offline_step_s: f64,
    positioning: Positioning,
    online_config: &OnlineConfig,
) -> Result<Vec<FlightResult>, ExperimentError> {
    let online_config = *online_config;
    let offline_config = online_config.calibration;
    let threads = threads.max(1) as u64;
    let mut results: Vec<FlightResult> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let (on, off) = (&online_config, &offline_config);
                scope.spawn(move || {
                    (t..flights)
                        .step_by(threads as usize)
                        .map(|i| run_flight(seed, i, positioning, on, off, offline_step_s))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        let mut all = Vec::new();
        for h in handles {
            match h.join() {
                Ok(v) => all.extend(v),
                Err(_) => all.push(Err(ExperimentError::Setup(
                    "a campaign thread panicked".into(),
                ))),
            }
        }
        all.into_iter().collect::<Result<Vec<_>, _>>()
    })?;
    results.sort_by_key(|r| r.index);
    Ok(results)
}

/// The campaign's report (markdown), and with `out` a plot of the coverage.
pub fn report(results: &[FlightResult], out: Option<&Path>) -> Result<String, ExperimentError> {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Coverage of σ at every solve ({} flights)\n",
        results.len()
    );
    let _ = writeln!(
        s,
        "| path | flights | converging | converged at end | median s to converge | converged solves | yaw ≤2σ / ≤3σ | pitch ≤2σ / ≤3σ | both ≤2σ / ≤3σ | flights with a >3σ solve | RMS final error yaw/pitch | RMS error/σ yaw/pitch |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|---|");
    let row = |s: &mut String, name: &str, c: &Coverage| {
        let n = c.converged.max(1) as f64;
        let _ = writeln!(
            s,
            "| {name} | {} | {} ({:.0} %) | {} | {:.0} | {} | {:.1} % / {:.2} % | {:.1} % / {:.2} % | {:.1} % / {:.2} % | {} | {:.4}° / {:.4}° | {:.2} / {:.2} |",
            c.flights,
            c.flights_converging,
            100.0 * c.flights_converging as f64 / c.flights.max(1) as f64,
            c.converged_at_end,
            c.median_time_to_converge_s,
            c.converged,
            100.0 * c.yaw_within[0] as f64 / n,
            100.0 * c.yaw_within[1] as f64 / n,
            100.0 * c.pitch_within[0] as f64 / n,
            100.0 * c.pitch_within[1] as f64 / n,
            100.0 * c.both_within[0] as f64 / n,
            100.0 * c.both_within[1] as f64 / n,
            c.flights_with_miss_3sigma,
            c.rms_final_error_rad[0].to_degrees(),
            c.rms_final_error_rad[1].to_degrees(),
            c.rms_z[0],
            c.rms_z[1],
        );
    };
    row(&mut s, "online", &coverage(results, |f| &f.online));
    row(&mut s, "offline", &coverage(results, |f| &f.offline));
    let applied = |k: usize| results.iter().filter(|f| f.offsets_applied[k]).count();
    let _ = writeln!(
        s,
        "\nFlights whose last calibration applies a stream time offset (none has one): online {} of {}, offline {} of {}.",
        applied(0),
        results.len(),
        applied(1),
        results.len()
    );
    let _ = writeln!(s, "\nBy geometry (online):\n");
    let _ = writeln!(
        s,
        "| geometry | flights | converging | converged at end | median s to converge | converged solves | yaw ≤2σ / ≤3σ | pitch ≤2σ / ≤3σ | both ≤2σ / ≤3σ | flights with a >3σ solve | RMS final error yaw/pitch | RMS error/σ yaw/pitch |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|---|");
    for kind in FlightKind::ALL {
        let c = coverage(results.iter().filter(|f| f.kind == kind), |f| &f.online);
        row(&mut s, kind.name(), &c);
    }
    let mut worst: Vec<(f64, u64, FlightKind, SolvePoint)> = results
        .iter()
        .flat_map(|f| {
            f.online
                .iter()
                .filter(|p| p.converged)
                .map(move |p| (p.z()[0].max(p.z()[1]), f.index, f.kind, *p))
        })
        .collect();
    worst.sort_by(|a, b| b.0.total_cmp(&a.0));
    let _ = writeln!(s, "\nWorst converged online solves:\n");
    for (z, index, kind, p) in worst.iter().take(8) {
        let _ = writeln!(
            s,
            "- flight {index} ({}), t = {:.0} s: {z:.1}σ (yaw {:+.4}° σ {:.4}°, pitch {:+.4}° σ {:.4}°, observable {})",
            kind.name(),
            p.t_s,
            p.error_rad[0].to_degrees(),
            p.sigma_rad[0].to_degrees(),
            p.error_rad[1].to_degrees(),
            p.sigma_rad[1].to_degrees(),
            p.observable
        );
    }
    if let Some(dir) = out {
        std::fs::create_dir_all(dir)
            .map_err(|e| ExperimentError::Plot(format!("{}: {e}", dir.display())))?;
        plot_coverage(results, &dir.join("coverage.svg"))?;
    }
    Ok(s)
}

/// Share of converged solves with |error| ≤ kσ against k, per axis and path, next to the
/// Gaussian's (what an honest σ gives).
fn plot_coverage(results: &[FlightResult], path: &Path) -> Result<(), ExperimentError> {
    let ks: Vec<f64> = (0..=50).map(|i| f64::from(i) * 0.1).collect();
    let curve = |pick: &dyn Fn(&FlightResult) -> &[SolvePoint], axis: usize| {
        let z: Vec<f64> = results
            .iter()
            .flat_map(|f| pick(f).iter().filter(|p| p.converged).map(|p| p.z()[axis]))
            .collect();
        let n = z.len().max(1) as f64;
        ks.iter()
            .map(|k| (*k, z.iter().filter(|v| **v <= *k).count() as f64 / n))
            .collect::<Vec<_>>()
    };
    let gauss: Vec<(f64, f64)> = ks.iter().map(|k| (*k, erf(k / 2f64.sqrt()))).collect();
    let series = vec![
        Series {
            name: "online yaw".into(),
            colour: 0,
            points: curve(&|f| &f.online, 0),
            style: Style::Line,
        },
        Series {
            name: "online pitch".into(),
            colour: 1,
            points: curve(&|f| &f.online, 1),
            style: Style::Line,
        },
        Series {
            name: "offline yaw".into(),
            colour: 2,
            points: curve(&|f| &f.offline, 0),
            style: Style::Line,
        },
        Series {
            name: "offline pitch".into(),
            colour: 4,
            points: curve(&|f| &f.offline, 1),
            style: Style::Line,
        },
        Series {
            name: "Gaussian (honest σ)".into(),
            colour: 3,
            points: gauss,
            style: Style::Points,
        },
    ];
    chart(
        path,
        &format!(
            "Converged solves with |true error| <= k sigma ({} flights)",
            results.len()
        ),
        "k (reported sigma)",
        "share of converged solves",
        &series,
    )
}

/// The error function (Abramowitz & Stegun 7.1.26, |error| < 1.5e-7).
fn erf(x: f64) -> f64 {
    let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
    let y = 1.0
        - (((((1.061_405_429 * t - 1.453_152_027) * t) + 1.421_413_741) * t - 0.284_496_736) * t
            + 0.254_829_592)
            * t
            * (-x * x).exp();
    if x >= 0.0 { y } else { -y }
}

/// The swarm demo (`scenarios/swarm-demo.toml`) for each seed: every UAV's online
/// calibration judged at every solve (the live table `boresight demo` prints), and its
/// offline one on growing prefixes.
pub fn demo_campaign(
    seeds: std::ops::RangeInclusive<u64>,
    config: &OnlineConfig,
) -> Result<Vec<(u64, String, FlightResult)>, ExperimentError> {
    let scenario =
        swarm_sim::scenario::demo_scenario().map_err(|e| ExperimentError::Setup(e.to_string()))?;
    let mut results = Vec::new();
    for seed in seeds {
        let out = simulate(&scenario, seed).map_err(|e| ExperimentError::Setup(e.to_string()))?;
        for vehicle in out.truth.vehicles.keys() {
            let truth = truth_yaw_pitch(&out, vehicle)?;
            let judged = judge_flight(
                &out.messages,
                vehicle,
                truth,
                config,
                &config.calibration,
                OFFLINE_STEP_S,
            )?;
            results.push((
                seed,
                vehicle.clone(),
                FlightResult {
                    index: seed,
                    kind: FlightKind::TargetSwitch,
                    online: judged.online,
                    offline: judged.offline,
                    wrong_lock_share: 0.0,
                    offsets_applied: judged.offsets_applied,
                },
            ));
        }
    }
    Ok(results)
}

/// The demo's live table, judged: per seed and UAV, converged rows and those beyond 3σ.
pub fn demo_report(results: &[(u64, String, FlightResult)]) -> String {
    let mut s = String::new();
    let c = coverage(results.iter().map(|(_, _, f)| f), |f| &f.online);
    let n = c.converged.max(1) as f64;
    let _ = writeln!(
        s,
        "\n## The demo's live table ({} UAV-seeds)\n\nConverged rows: {}; yaw/pitch within 2σ {:.1} % / {:.1} %, within 3σ {:.2} % / {:.2} %; UAV-seeds with a converged row beyond 3σ: {}; converged at the end: {}/{}; median seconds to the first converged row: {:.0}; RMS error/σ yaw / pitch {:.2} / {:.2}; UAV-seeds whose last calibration applies a stream offset: online {}, offline {}.\n",
        c.flights,
        c.converged,
        100.0 * c.yaw_within[0] as f64 / n,
        100.0 * c.pitch_within[0] as f64 / n,
        100.0 * c.yaw_within[1] as f64 / n,
        100.0 * c.pitch_within[1] as f64 / n,
        c.flights_with_miss_3sigma,
        c.converged_at_end,
        c.flights,
        c.median_time_to_converge_s,
        c.rms_z[0],
        c.rms_z[1],
        results
            .iter()
            .filter(|(_, _, f)| f.offsets_applied[0])
            .count(),
        results
            .iter()
            .filter(|(_, _, f)| f.offsets_applied[1])
            .count(),
    );
    for (seed, vehicle, f) in results {
        let worst = f
            .online
            .iter()
            .filter(|p| p.converged)
            .map(|p| p.z()[0].max(p.z()[1]))
            .fold(0.0, f64::max);
        if worst > 3.0 {
            let _ = writeln!(
                s,
                "- seed {seed} {vehicle}: worst converged row {worst:.2}σ"
            );
        }
    }
    s
}
