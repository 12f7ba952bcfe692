//! Running a scenario: truth, closed-loop gimbals, sensors, and the resulting messages.

use std::collections::{BTreeMap, VecDeque};

use boresight_schemas::{
    Attitude, Camera, Geo, Gimbal as GimbalMsg, Message, Mount, Track, VehicleId,
};
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use rand_distr::StandardNormal;
use serde::Serialize;

use crate::SimError;
use crate::camera::{Intrinsics, los_body_m};
use crate::geodesy::{Geodetic, LocalFrame};
use crate::gimbal::{Gimbal, ServoParams};
use crate::kinematics::VehicleModel;
use crate::rotation::{azimuth_elevation, from_euler_321, to_euler_321};
use crate::scenario::{
    GnssMode, GnssSpec, PodSpec, Scenario, TrackStamp, TrajectorySpec, VehicleSpec, YawSource,
};
use crate::trajectory::Trajectory;

const NS_PER_S: f64 = 1e9;

/// The pod truth written to `truth.json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PodTruth {
    /// Installation error `[yaw, pitch, roll]`, degrees (3-2-1 angles of `R_pod_body`).
    pub mount_deg: [f64; 3],
    /// True lever arm, body FRD, m.
    pub lever_arm_m: [f64; 3],
}

/// `truth.json`: `{"vehicles": {id: PodTruth}}` for every vehicle with a pod.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Truth {
    /// By vehicle id (sorted).
    pub vehicles: BTreeMap<String, PodTruth>,
}

/// The truth behind one track message (not written to the log).
#[derive(Clone, Debug)]
pub struct FrameTruth {
    /// Observing vehicle.
    pub vehicle: String,
    /// The frame's exposure time, ns since the Unix epoch.
    pub exposure_ns: u64,
    /// The stamp written on the track message.
    pub stamp_ns: u64,
    /// Tracked target.
    pub target: String,
    /// Noise-free pixel of the true target.
    pub true_pixel: [f64; 2],
    /// Pod-to-target distance, m.
    pub range_m: f64,
    /// Whether this frame tracked a wrong object.
    pub wrong_lock: bool,
}

/// What happened to the frames of one tracker.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct TrackerStats {
    /// Frames exposed inside tracking windows.
    pub frames: u64,
    /// Track messages written.
    pub tracked: u64,
    /// Frames lost to dropouts.
    pub dropped: u64,
    /// Frames where the target was outside the image or behind the camera.
    pub out_of_view: u64,
    /// Track messages on a wrong object.
    pub wrong_lock: u64,
}

/// Everything a run produces.
#[derive(Clone, Debug)]
pub struct SimOutput {
    /// All messages of all vehicles, ordered by stamp (ties in generation order).
    pub messages: Vec<Message>,
    /// Pod truth.
    pub truth: Truth,
    /// Truth behind every track message, in generation order.
    pub frames: Vec<FrameTruth>,
    /// Tracker statistics by vehicle.
    pub stats: BTreeMap<String, TrackerStats>,
    /// The vehicle models, by id, for experiments that need truth at arbitrary times.
    pub models: BTreeMap<String, VehicleModel>,
}

/// A ChaCha stream dedicated to one (vehicle, purpose), so adding a sensor to one vehicle
/// never changes another vehicle's noise.
pub(crate) fn rng_for(seed: u64, vehicle: &str, purpose: &str) -> ChaCha20Rng {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    for b in vehicle.bytes().chain([b'/']).chain(purpose.bytes()) {
        hash ^= u64::from(b);
        hash = hash.wrapping_mul(0x0100_0000_01b3);
    }
    let mut rng = ChaCha20Rng::seed_from_u64(seed);
    rng.set_stream(hash);
    rng
}

fn gauss(rng: &mut ChaCha20Rng) -> f64 {
    rng.sample(StandardNormal)
}

/// Sample offsets (ns from the start) of a stream at `rate_hz` from `phase_s`, up to `end_ns`.
fn sample_offsets_ns(rate_hz: f64, phase_s: f64, end_ns: u64) -> Vec<u64> {
    let mut out = Vec::new();
    let period_ns = NS_PER_S / rate_hz;
    let phase_ns = (phase_s * NS_PER_S).round();
    for j in 0u64.. {
        let offset = phase_ns + (j as f64 * period_ns).round();
        if offset > end_ns as f64 {
            break;
        }
        out.push(offset as u64);
    }
    out
}

fn secs(offset_ns: u64) -> f64 {
    offset_ns as f64 / NS_PER_S
}

fn vid(id: &str) -> Result<VehicleId, SimError> {
    VehicleId::new(id).map_err(|e| SimError::Invalid {
        field: "vehicle.id".into(),
        reason: e.to_string(),
    })
}

/// Builds the truth model of every vehicle (followers after their leaders).
pub fn build_models(scenario: &Scenario) -> BTreeMap<String, VehicleModel> {
    let frame = LocalFrame {
        origin: Geodetic {
            lat_rad: scenario.origin.lat_deg.to_radians(),
            lon_rad: scenario.origin.lon_deg.to_radians(),
            height_m: scenario.origin.alt_m,
        },
    };
    let wind = Vector3::from(scenario.wind_ned_mps);
    let mut trajectories: BTreeMap<String, Trajectory> = BTreeMap::new();
    for v in &scenario.vehicles {
        if !matches!(v.trajectory, TrajectorySpec::Follow { .. }) {
            trajectories.insert(v.id.clone(), Trajectory::new(&v.trajectory, None));
        }
    }
    for v in &scenario.vehicles {
        if let TrajectorySpec::Follow { leader, .. } = &v.trajectory {
            let t = Trajectory::new(&v.trajectory, trajectories.get(leader));
            trajectories.insert(v.id.clone(), t);
        }
    }
    scenario
        .vehicles
        .iter()
        .filter_map(|v| {
            trajectories.get(&v.id).map(|t| {
                (
                    v.id.clone(),
                    VehicleModel {
                        kind: v.kind,
                        trajectory: t.clone(),
                        angle_of_attack_rad: v.angle_of_attack_deg.to_radians(),
                        sideslip_per_bank: v.sideslip_per_bank,
                        frame,
                        wind_ned_mps: wind,
                    },
                )
            })
        })
        .collect()
}

/// Runs a (validated) scenario with a seed.
pub fn simulate(scenario: &Scenario, seed: u64) -> Result<SimOutput, SimError> {
    scenario.validate()?;
    let models = build_models(scenario);
    let end_ns = (scenario.duration_s * NS_PER_S).round() as u64;
    let start = scenario.start_unix_ns;
    let mut messages = Vec::new();
    let mut truth = Truth::default();
    let mut frames = Vec::new();
    let mut stats = BTreeMap::new();

    for spec in &scenario.vehicles {
        let Some(model) = models.get(&spec.id) else {
            continue;
        };
        let id = vid(&spec.id)?;
        if let Some(pod) = &spec.pod {
            let cam = intrinsics(pod);
            messages.push(Message::Camera(Camera {
                vehicle: id.clone(),
                stamp_ns: start,
                focal_length_m: cam.focal_length_m,
                pixel_pitch_m: cam.pixel_pitch_m,
                resolution_px: cam.resolution_px,
                principal_point_px: cam.principal_point_px,
            }));
            messages.push(Message::Mount(Mount {
                vehicle: id.clone(),
                stamp_ns: start,
                lever_arm_m: pod.reported_lever_arm_m.unwrap_or(pod.lever_arm_m),
            }));
            truth.vehicles.insert(
                spec.id.clone(),
                PodTruth {
                    mount_deg: pod.mount_deg,
                    lever_arm_m: pod.lever_arm_m,
                },
            );
        }
        if let Some(gnss) = &spec.gnss {
            gnss_messages(&mut messages, spec, gnss, model, &id, seed, start, end_ns)?;
        }
        if let Some(att) = &spec.attitude {
            let mut rng = rng_for(seed, &spec.id, "attitude");
            let noise = att.noise_deg.to_radians();
            let bias = att.bias_deg.map(f64::to_radians);
            for offset in sample_offsets_ns(att.rate_hz, att.phase_s, end_ns) {
                let state = model.state(secs(offset));
                let [mut yaw, pitch, roll] = to_euler_321(&state.body_from_ned);
                if att.yaw_source == YawSource::Course && state.vel_ned_mps.xy().norm() > 1.0 {
                    yaw = state.vel_ned_mps.y.atan2(state.vel_ned_mps.x);
                }
                let mut angles = [yaw + bias[0], pitch + bias[1], roll + bias[2]];
                if noise > 0.0 {
                    for a in &mut angles {
                        *a += noise * gauss(&mut rng);
                    }
                }
                messages.push(Message::Attitude(Attitude {
                    vehicle: id.clone(),
                    stamp_ns: start + offset,
                    yaw_rad: crate::rotation::wrap_pi(angles[0]),
                    pitch_rad: angles[1],
                    roll_rad: angles[2],
                }));
            }
        }
        if let Some(pod) = &spec.pod {
            let mut segments = Vec::new();
            for entry in pod.tracker.segments() {
                let Some(target_model) = models.get(&entry.target) else {
                    return Err(SimError::Invalid {
                        field: format!("vehicle {:?} pod.tracker target", spec.id),
                        reason: format!("{:?} is not a vehicle of the scenario", entry.target),
                    });
                };
                segments.push(Segment {
                    from_s: entry.from_s,
                    to_s: entry.to_s,
                    target_id: vid(&entry.target)?,
                    target_model,
                });
            }
            if segments.is_empty() {
                return Err(SimError::Invalid {
                    field: format!("vehicle {:?} pod.tracker", spec.id),
                    reason: "no target".into(),
                });
            }
            let run = PodRun {
                scenario,
                spec,
                pod,
                model,
                segments,
                seed,
                end_ns,
                id: &id,
            };
            let (s, history) = run.simulate(&mut messages, &mut frames)?;
            stats.insert(spec.id.clone(), s);
            encoder_messages(
                &mut messages,
                pod,
                &history,
                scenario.tick_s,
                &id,
                seed,
                &spec.id,
                start,
                end_ns,
            );
        }
    }
    // Stable: equal stamps keep generation order, so output is reproducible byte for byte.
    messages.sort_by_key(Message::stamp_ns);
    Ok(SimOutput {
        messages,
        truth,
        frames,
        stats,
        models,
    })
}

fn intrinsics(pod: &PodSpec) -> Intrinsics {
    let c = &pod.camera;
    Intrinsics {
        focal_length_m: c.focal_length_m,
        pixel_pitch_m: c.pixel_pitch_m,
        resolution_px: c.resolution_px,
        principal_point_px: c.principal_point_px.unwrap_or([
            (f64::from(c.resolution_px[0]) - 1.0) / 2.0,
            (f64::from(c.resolution_px[1]) - 1.0) / 2.0,
        ]),
    }
}

#[allow(clippy::too_many_arguments)]
fn gnss_messages(
    out: &mut Vec<Message>,
    spec: &VehicleSpec,
    gnss: &GnssSpec,
    model: &VehicleModel,
    id: &VehicleId,
    seed: u64,
    start: u64,
    end_ns: u64,
) -> Result<(), SimError> {
    let mut rng = rng_for(seed, &spec.id, "gnss");
    let acc = gnss.sigma_m.hypot(gnss.white_sigma_m);
    let offsets = sample_offsets_ns(gnss.rate_hz, gnss.phase_s, end_ns);
    // First-order Gauss–Markov error per NED axis, started in its stationary distribution.
    let mut correlated =
        Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * gnss.sigma_m;
    let surveyed = match gnss.mode {
        GnssMode::Surveyed => Some(offset_geodetic(&model.geodetic(0.0), &correlated)),
        GnssMode::Moving => None,
    };
    let mut last_t = 0.0;
    for offset in offsets {
        let t = secs(offset);
        let (fix, vel) = match surveyed {
            Some(p) => (p, None),
            None => {
                let phi = (-(t - last_t).max(0.0) / gnss.tau_s).exp();
                let drive = gnss.sigma_m * (1.0 - phi * phi).sqrt();
                correlated = correlated * phi
                    + Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * drive;
                last_t = t;
                let white = Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng))
                    * gnss.white_sigma_m;
                let state = model.state(t);
                (
                    offset_geodetic(&state.geodetic, &(correlated + white)),
                    Some(state.vel_ned_mps),
                )
            }
        };
        out.push(Message::Geo(Geo {
            vehicle: id.clone(),
            stamp_ns: start + offset,
            lat_deg: fix.lat_rad.to_degrees(),
            lon_deg: fix.lon_rad.to_degrees(),
            alt_m: fix.height_m,
            vel_ned_mps: vel.map(|v| [v.x, v.y, v.z]),
            h_acc_m: Some(acc),
            v_acc_m: Some(acc),
        }));
    }
    Ok(())
}

/// A geodetic point displaced by a NED error (exact, through ECEF).
fn offset_geodetic(p: &Geodetic, error_ned_m: &Vector3<f64>) -> Geodetic {
    if error_ned_m.norm() == 0.0 {
        return *p;
    }
    let ned_from_ecef = crate::geodesy::ned_from_ecef(p.lat_rad, p.lon_rad);
    Geodetic::from_ecef(&(p.to_ecef() + ned_from_ecef.transpose() * error_ned_m))
}

#[allow(clippy::too_many_arguments)]
fn encoder_messages(
    out: &mut Vec<Message>,
    pod: &PodSpec,
    history: &[[f64; 2]],
    tick_s: f64,
    id: &VehicleId,
    seed: u64,
    vehicle: &str,
    start: u64,
    end_ns: u64,
) {
    let mut rng = rng_for(seed, vehicle, "encoder");
    let noise = pod.gimbal.noise_deg.to_radians();
    for offset in sample_offsets_ns(pod.gimbal.rate_hz, pod.gimbal.phase_s, end_ns) {
        let [mut yaw, mut pitch] = interpolate(history, tick_s, secs(offset));
        let mut roll = 0.0;
        if noise > 0.0 {
            yaw += noise * gauss(&mut rng);
            pitch += noise * gauss(&mut rng);
            roll += noise * gauss(&mut rng);
        }
        out.push(Message::Gimbal(GimbalMsg {
            vehicle: id.clone(),
            stamp_ns: start + offset,
            yaw_rad: yaw,
            pitch_rad: pitch,
            roll_rad: roll,
        }));
    }
}

/// Gimbal angles at `t_s` from the per-tick history (linear between ticks).
fn interpolate(history: &[[f64; 2]], tick_s: f64, t_s: f64) -> [f64; 2] {
    let x = (t_s / tick_s).max(0.0);
    let k = (x.floor() as usize).min(history.len().saturating_sub(2));
    let f = (x - k as f64).clamp(0.0, 1.0);
    let (a, b) = (history[k], history[k + 1]);
    [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]
}

/// One tracking interval of a pod, its target resolved.
struct Segment<'a> {
    from_s: f64,
    to_s: f64,
    target_id: VehicleId,
    target_model: &'a VehicleModel,
}

struct PodRun<'a> {
    scenario: &'a Scenario,
    spec: &'a VehicleSpec,
    pod: &'a PodSpec,
    model: &'a VehicleModel,
    /// Tracking intervals in time order (at least one).
    segments: Vec<Segment<'a>>,
    seed: u64,
    end_ns: u64,
    id: &'a VehicleId,
}

impl PodRun<'_> {
    /// The segment being tracked at `t_s`, if any (the earlier one where two touch).
    fn active(&self, t_s: f64) -> Option<usize> {
        self.segments
            .iter()
            .position(|s| t_s >= s.from_s && t_s <= s.to_s)
    }

    /// The segment whose target the pod points at: the active one, else the next one
    /// (acquisition by geocoordinates before it starts), else the last.
    fn pointing(&self, t_s: f64) -> usize {
        self.active(t_s)
            .or_else(|| self.segments.iter().position(|s| s.from_s > t_s))
            .unwrap_or(self.segments.len() - 1)
    }

    /// True pod-frame azimuth/elevation of the target at `t_s`, and the pod-frame LOS.
    fn true_direction(
        &self,
        segment: usize,
        t_s: f64,
        pod_from_body: &Matrix3<f64>,
        lever: &Vector3<f64>,
    ) -> (Vector3<f64>, f64) {
        let own = self.model.state(t_s);
        let target = self.segments[segment].target_model.geodetic(t_s);
        let los = los_body_m(&own.geodetic, &own.body_from_ned, lever, &target);
        (pod_from_body * los, los.norm())
    }

    fn simulate(
        &self,
        messages: &mut Vec<Message>,
        frames: &mut Vec<FrameTruth>,
    ) -> Result<(TrackerStats, Vec<[f64; 2]>), SimError> {
        let pod = self.pod;
        let tracker = &pod.tracker;
        let tick = self.scenario.tick_s;
        let start = self.scenario.start_unix_ns;
        let cam = intrinsics(pod);
        let [my, mp, mr] = pod.mount_deg.map(f64::to_radians);
        let pod_from_body = from_euler_321(my, mp, mr);
        let lever = Vector3::from(pod.lever_arm_m);
        let g = &pod.gimbal;
        let params = ServoParams {
            omega_rad_s: std::f64::consts::TAU * g.servo_bandwidth_hz,
            damping: g.servo_damping,
            max_rate_rad_s: g.max_rate_dps.to_radians(),
            yaw_limits_rad: g.yaw_limits_deg.map(f64::to_radians),
            pitch_limits_rad: g.pitch_limits_deg.map(f64::to_radians),
        };
        let (dir0, _) = self.true_direction(self.pointing(0.0), 0.0, &pod_from_body, &lever);
        let (az0, el0) = azimuth_elevation(&dir0);
        let mut gimbal = Gimbal::new(params, [az0, el0]);
        let n_ticks = (self.scenario.duration_s / tick).ceil() as usize + 1;
        let mut history = Vec::with_capacity(n_ticks + 1);
        history.push(gimbal.angle_rad());

        let frame_offsets: Vec<u64> =
            sample_offsets_ns(pod.camera.frame_rate_hz, pod.camera.phase_s, self.end_ns)
                .into_iter()
                .filter(|o| self.active(secs(*o)).is_some())
                .collect();
        let frame_dt = 1.0 / pod.camera.frame_rate_hz;
        let p_drop = 1.0 - (-tracker.dropout_rate_hz * frame_dt).exp();
        let p_wrong = 1.0 - (-tracker.wrong_lock_rate_hz * frame_dt).exp();
        let mut rng = rng_for(self.seed, &self.spec.id, "tracker");
        let mut stats = TrackerStats::default();
        let mut dropout_until = f64::NEG_INFINITY;
        let mut wrong_until = f64::NEG_INFINITY;
        let mut pending: VecDeque<(f64, f64, [f64; 2])> = VecDeque::new();
        let mut next_frame = 0;
        // Outside tracking windows the pod is assumed slewed by geocoordinates (acquisition),
        // refreshed at this interval.
        let handover_every = ((0.01 / tick).round() as usize).max(1);
        let mut was_tracking = false;
        let mut was_target: Option<&VehicleId> = None;
        // With no tracker output for this long, the pod re-acquires by geocoordinates.
        const REACQUIRE_S: f64 = 1.0;
        let mut last_command_s = 0.0;

        for k in 1..=n_ticks {
            let t = k as f64 * tick;
            let active = self.active(t);
            let tracking = active.is_some();
            let target = active.map(|i| &self.segments[i].target_id);
            // A target switch: the old target's measurements still in the tracker's
            // pipeline no longer steer the pod, which slews to the new target by its
            // geocoordinates (re-acquisition).
            let switched = tracking && was_tracking && target != was_target;
            if switched {
                pending.clear();
            }
            while let Some((avail, exposure, dir)) = pending.front().copied() {
                if avail > t - tick {
                    break;
                }
                gimbal.measure(exposure, dir);
                last_command_s = t;
                pending.pop_front();
            }
            let lost = tracking && t - last_command_s > REACQUIRE_S;
            if (!tracking && (k % handover_every == 0 || was_tracking)) || lost || switched {
                last_command_s = t;
                let segment = self.pointing(t);
                let (d0, _) = self.true_direction(segment, t, &pod_from_body, &lever);
                let (d1, _) = self.true_direction(segment, t + 0.05, &pod_from_body, &lever);
                let (a0, e0) = azimuth_elevation(&d0);
                let (a1, e1) = azimuth_elevation(&d1);
                let rate = [crate::rotation::wrap_pi(a1 - a0) / 0.05, (e1 - e0) / 0.05];
                gimbal.hand_over(t, [a0, e0], rate);
            }
            was_target = target;
            was_tracking = tracking;
            gimbal.step(t, tick);
            history.push(gimbal.angle_rad());

            while next_frame < frame_offsets.len() && secs(frame_offsets[next_frame]) <= t {
                let offset = frame_offsets[next_frame];
                next_frame += 1;
                let te = secs(offset);
                stats.frames += 1;
                let [gy, gp] = interpolate(&history, tick, te);
                let cam_from_pod = from_euler_321(gy, gp, 0.0);
                let Some(segment) = self.active(te) else {
                    continue;
                };
                let (dir_pod, range_m) = self.true_direction(segment, te, &pod_from_body, &lever);
                let Some(true_pixel) = cam.project(&(cam_from_pod * dir_pod)) else {
                    stats.out_of_view += 1;
                    continue;
                };
                // Episodes start as Poisson events and last a fixed time.
                if te >= dropout_until && te >= wrong_until && rng.random::<f64>() < p_drop {
                    dropout_until = te + tracker.dropout_duration_s;
                }
                if te < dropout_until {
                    stats.dropped += 1;
                    continue;
                }
                if te >= wrong_until && rng.random::<f64>() < p_wrong {
                    wrong_until = te + tracker.wrong_lock_duration_s;
                }
                let wrong = te < wrong_until;
                let mut pixel = true_pixel;
                if wrong {
                    pixel[0] += tracker.wrong_lock_offset_px[0];
                    pixel[1] += tracker.wrong_lock_offset_px[1];
                }
                if tracker.pixel_noise_px > 0.0 {
                    pixel[0] += tracker.pixel_noise_px * gauss(&mut rng);
                    pixel[1] += tracker.pixel_noise_px * gauss(&mut rng);
                }
                if !cam.contains(pixel) {
                    stats.out_of_view += 1;
                    continue;
                }
                let latency_ns = (tracker.latency_s * NS_PER_S).round() as u64;
                let stamp_ns = match tracker.stamp {
                    TrackStamp::Exposure => start + offset,
                    TrackStamp::Output => start + offset + latency_ns,
                };
                let target = &self.segments[segment].target_id;
                messages.push(Message::Track(Track {
                    vehicle: self.id.clone(),
                    stamp_ns,
                    target: target.clone(),
                    pixel,
                }));
                stats.tracked += 1;
                if wrong {
                    stats.wrong_lock += 1;
                }
                frames.push(FrameTruth {
                    vehicle: self.spec.id.clone(),
                    exposure_ns: start + offset,
                    stamp_ns,
                    target: target.to_string(),
                    true_pixel,
                    range_m,
                    wrong_lock: wrong,
                });
                // The controller gets the measurement after the tracker's latency, and
                // converts it with the encoder angles of the frame.
                let measured_pod = cam_from_pod.transpose() * cam.ray(pixel);
                let (az, el) = azimuth_elevation(&measured_pod);
                pending.push_back((te + tracker.latency_s, te, [az, el]));
            }
        }
        history.push(gimbal.angle_rad());
        Ok((stats, history))
    }
}
