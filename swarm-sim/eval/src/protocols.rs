//! The paper's emergency calibration protocols (Section 4.2), flown in simulation:
//! (a) rotary take-off and egress beside a cooperative marker, (b) fixed-wing take-off
//! roll toward a target, (c) swarm opportunistic calibration on peers and ground units.
//!
//! For each, the engine calibrates on the first T seconds of tracking, T = 1, 2, 3, ...;
//! reported is the first T at which the engine's σ on yaw and pitch are both ≤ 0.05°, and
//! the true error at that moment (which says whether that σ can be believed): per axis for
//! yaw and pitch, the axes the criterion is about, and as the total rotation angle, which
//! also carries roll, the weak axis of these short, nearly straight flights.

use std::fmt::Write as _;

use boresight_engine::calibrate::CalibrationConfig;
use boresight_engine::rotation::{Euler321, wrap_pi};

use boresight_engine::online::OnlineConfig;

use crate::ExperimentError;
use crate::common::{angle_between_deg, calibrate_window, true_mount};
use crate::coverage::{SolvePoint, judge_messages, truth_yaw_pitch};
use swarm_sim::scenario::Scenario;
use swarm_sim::simulate;

/// σ threshold on yaw and pitch, degrees.
pub const SIGMA_THRESHOLD_DEG: f64 = 0.05;
/// Resolution of the time-to-threshold search, s (each step is a full offline calibration).
const STEP_S: f64 = 2.0;

/// The shipped protocol scenarios, built into the binary.
pub const PROTOCOLS: [(&str, &str, &str); 4] = [
    (
        "(a) rotary take-off/egress",
        "uav-1",
        include_str!("../../scenarios/rotary-takeoff.toml"),
    ),
    (
        "(b) fixed-wing take-off roll",
        "uav-1",
        include_str!("../../scenarios/taxi-takeoff.toml"),
    ),
    (
        "(c) swarm: follower on peer UAV",
        "uav-2",
        include_str!("../../scenarios/swarm-peers.toml"),
    ),
    (
        "(c) swarm: rotary on moving ground unit",
        "uav-3",
        include_str!("../../scenarios/swarm-peers.toml"),
    ),
];

/// One protocol's outcome (averaged over runs where it converged).
#[derive(Clone, Debug)]
pub struct ProtocolResult {
    /// Protocol name.
    pub name: String,
    /// Calibrated vehicle.
    pub vehicle: String,
    /// Per run: seconds of tracking until σ ≤ threshold (None = never within the flight).
    pub seconds_to_threshold: Vec<Option<f64>>,
    /// Per converged run: true error then (angle of `R̂·R_trueᵀ`), degrees.
    pub true_error_deg: Vec<f64>,
    /// Per converged run: true error then per axis, estimate minus truth of the 3-2-1
    /// angles `[yaw, pitch, roll]`, degrees.
    pub true_axis_error_deg: Vec<[f64; 3]>,
    /// Per converged run: (σ yaw, σ pitch) then, degrees.
    pub sigma_deg: Vec<[f64; 2]>,
    /// Per converged run: observable then.
    pub observable: Vec<bool>,
}

/// Runs every protocol `runs` times.
pub fn run(runs: u64) -> Result<(Vec<ProtocolResult>, String), ExperimentError> {
    let mut results = Vec::new();
    for (name, vehicle, text) in PROTOCOLS {
        let scenario = Scenario::from_toml(text)
            .map_err(|e| ExperimentError::Setup(format!("{name}: {e}")))?;
        let mut r = ProtocolResult {
            name: name.into(),
            vehicle: vehicle.into(),
            seconds_to_threshold: vec![],
            true_error_deg: vec![],
            true_axis_error_deg: vec![],
            sigma_deg: vec![],
            observable: vec![],
        };
        for seed in 1..=runs {
            let out =
                simulate(&scenario, seed).map_err(|e| ExperimentError::Setup(e.to_string()))?;
            let truth = true_mount(&out, vehicle)?;
            let truth_deg = out
                .truth
                .vehicles
                .get(vehicle)
                .map(|t| t.mount_deg)
                .ok_or_else(|| ExperimentError::Setup(format!("{vehicle} has no pod")))?;
            let first = out
                .frames
                .iter()
                .find(|f| f.vehicle == vehicle)
                .map(|f| (f.exposure_ns - scenario.start_unix_ns) as f64 * 1e-9)
                .ok_or_else(|| ExperimentError::Setup(format!("{name}: {vehicle} never tracks")))?;
            let mut found = None;
            let mut t = 1.0;
            while first + t <= scenario.duration_s {
                if let Ok(report) = calibrate_window(
                    &out,
                    scenario.start_unix_ns,
                    vehicle,
                    (first, first + t),
                    &CalibrationConfig::default(),
                ) {
                    let sy = report.optimal.sigma_rad[0].to_degrees();
                    let sp = report.optimal.sigma_rad[1].to_degrees();
                    if sy <= SIGMA_THRESHOLD_DEG && sp <= SIGMA_THRESHOLD_DEG {
                        found = Some((t, report));
                        break;
                    }
                }
                t += STEP_S;
            }
            match found {
                Some((t, report)) => {
                    r.seconds_to_threshold.push(Some(t));
                    r.true_error_deg.push(angle_between_deg(
                        &report.optimal.pod_from_body.to_rotation_matrix(),
                        &truth,
                    ));
                    r.true_axis_error_deg
                        .push(axis_errors_deg(&report.optimal.euler, truth_deg));
                    r.sigma_deg.push([
                        report.optimal.sigma_rad[0].to_degrees(),
                        report.optimal.sigma_rad[1].to_degrees(),
                    ]);
                    r.observable.push(report.optimal.observable);
                }
                None => {
                    r.seconds_to_threshold.push(None);
                    // Say how far it got: the whole flight's calibration.
                    if let Ok(report) = calibrate_window(
                        &out,
                        scenario.start_unix_ns,
                        vehicle,
                        (first, scenario.duration_s),
                        &CalibrationConfig::default(),
                    ) {
                        r.true_error_deg.push(angle_between_deg(
                            &report.optimal.pod_from_body.to_rotation_matrix(),
                            &truth,
                        ));
                        r.true_axis_error_deg
                            .push(axis_errors_deg(&report.optimal.euler, truth_deg));
                        r.sigma_deg.push([
                            report.optimal.sigma_rad[0].to_degrees(),
                            report.optimal.sigma_rad[1].to_degrees(),
                        ]);
                        r.observable.push(report.optimal.observable);
                    }
                }
            }
        }
        results.push(r);
    }
    let text = render(&results, runs);
    Ok((results, text))
}

/// Estimate minus truth of the 3-2-1 angles, degrees, wrapped to (−180, 180].
fn axis_errors_deg(estimate: &Euler321, truth_deg: [f64; 3]) -> [f64; 3] {
    let e = [estimate.yaw_rad, estimate.pitch_rad, estimate.roll_rad];
    [0, 1, 2].map(|i| wrap_pi(e[i] - truth_deg[i].to_radians()).to_degrees())
}

fn render(results: &[ProtocolResult], runs: u64) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Emergency calibration protocols ({runs} run(s) each)\n"
    );
    let _ = writeln!(
        s,
        "Seconds of tracking until the engine's σ(yaw) and σ(pitch) ≤ {SIGMA_THRESHOLD_DEG}°, and the true error at that moment: \
         yaw and pitch (estimate − truth), the axes the criterion is about, and the total rotation angle, which also \
         carries roll, the weak axis of these protocols (short, nearly straight flights spread the lines of sight little). \
         A run that never reaches the threshold shows the whole flight's values.\n"
    );
    let _ = writeln!(
        s,
        "| protocol | vehicle | seconds (per run) | true yaw, pitch error then | total angle then | σ yaw, pitch then | all axes observable |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for r in results {
        let secs: Vec<String> = r
            .seconds_to_threshold
            .iter()
            .map(|t| t.map_or("never".into(), |t| format!("{t:.0}")))
            .collect();
        let errs: Vec<String> = r
            .true_error_deg
            .iter()
            .map(|e| format!("{e:.4}°"))
            .collect();
        let axes: Vec<String> = r
            .true_axis_error_deg
            .iter()
            .map(|[y, p, _]| format!("{y:+.4}°/{p:+.4}°"))
            .collect();
        let sig: Vec<String> = r
            .sigma_deg
            .iter()
            .map(|[a, b]| format!("{a:.4}°/{b:.4}°"))
            .collect();
        let obs: Vec<String> = r.observable.iter().map(|o| o.to_string()).collect();
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} |",
            r.name,
            r.vehicle,
            secs.join(", "),
            axes.join(", "),
            errs.join(", "),
            sig.join(", "),
            obs.join(", ")
        );
    }
    s
}

// ---------------------------------------------------------------------------------------
// Online, with standard and with RTK positioning.
// ---------------------------------------------------------------------------------------

/// Positioning grade of every receiver and surveyed point of a protocol flight.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Positioning {
    /// The scenario's own GNSS (metre-level on UAVs and ground units, 2 cm markers).
    Standard,
    /// Every `gnss` replaced by [`GnssSpec::rtk`](swarm_sim::scenario::GnssSpec::rtk).
    Rtk,
}

/// One way of flying a protocol: positioning, and the calibrated vehicle's noise scaled
/// (for ablations; 1 = as shipped).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Variant {
    /// Positioning of every vehicle.
    pub positioning: Positioning,
    /// Tracker pixel noise factor.
    pub pixel_noise_scale: f64,
    /// Flight-controller attitude noise factor.
    pub attitude_noise_scale: f64,
    /// Gimbal encoder noise factor.
    pub gimbal_noise_scale: f64,
    /// GNSS error factor (correlated and white, every vehicle and marker; `h_acc_m`,
    /// `v_acc_m` follow).
    pub gnss_scale: f64,
}

impl Variant {
    /// The scenario as shipped.
    pub const STANDARD: Self = Self {
        positioning: Positioning::Standard,
        pixel_noise_scale: 1.0,
        attitude_noise_scale: 1.0,
        gimbal_noise_scale: 1.0,
        gnss_scale: 1.0,
    };
    /// RTK positioning everywhere, noise as shipped.
    pub const RTK: Self = Self {
        positioning: Positioning::Rtk,
        ..Self::STANDARD
    };

    /// The ablations of the RTK case: one noise source at a time halved, then all three
    /// sensor noises, then the positioning error.
    pub fn rtk_ablations() -> [Self; 5] {
        [
            Self {
                pixel_noise_scale: 0.5,
                ..Self::RTK
            },
            Self {
                attitude_noise_scale: 0.5,
                ..Self::RTK
            },
            Self {
                gimbal_noise_scale: 0.5,
                ..Self::RTK
            },
            Self {
                pixel_noise_scale: 0.5,
                attitude_noise_scale: 0.5,
                gimbal_noise_scale: 0.5,
                ..Self::RTK
            },
            Self {
                gnss_scale: 0.5,
                ..Self::RTK
            },
        ]
    }

    /// Table label.
    pub fn label(&self) -> String {
        let mut s = match self.positioning {
            Positioning::Standard => "standard".to_string(),
            Positioning::Rtk => "RTK".to_string(),
        };
        for (scale, what) in [
            (self.pixel_noise_scale, "pixel"),
            (self.attitude_noise_scale, "attitude"),
            (self.gimbal_noise_scale, "gimbal"),
        ] {
            if scale != 1.0 {
                let _ = write!(s, ", {what} noise ×{scale}");
            }
        }
        if self.gnss_scale != 1.0 {
            let _ = write!(s, ", GNSS error ×{}", self.gnss_scale);
        }
        s
    }

    /// `scenario` flown this way: positioning on every vehicle, noise on `vehicle`.
    pub fn apply(&self, scenario: &Scenario, vehicle: &str) -> Scenario {
        let mut s = scenario.clone();
        for v in &mut s.vehicles {
            if self.positioning == Positioning::Rtk {
                v.gnss = v.gnss.as_ref().map(swarm_sim::scenario::GnssSpec::rtk);
            }
            if let Some(g) = &mut v.gnss {
                g.sigma_m *= self.gnss_scale;
                g.white_sigma_m *= self.gnss_scale;
            }
            if v.id != vehicle {
                continue;
            }
            if let Some(a) = &mut v.attitude {
                a.noise_deg *= self.attitude_noise_scale;
            }
            if let Some(p) = &mut v.pod {
                p.tracker.pixel_noise_px *= self.pixel_noise_scale;
                p.gimbal.noise_deg *= self.gimbal_noise_scale;
            }
        }
        s
    }
}

/// Step of [`OnlineRun::sigma_timeline_deg`], s.
const TIMELINE_STEP_S: f64 = 5.0;

/// One seed of one protocol, flown through the online calibrator.
#[derive(Clone, Debug)]
pub struct OnlineRun {
    /// Simulation seed.
    pub seed: u64,
    /// The first solve that said `converged` (σ yaw and pitch ≤ 0.05°), if any; its
    /// `t_s` is seconds since the first track.
    pub first_converged: Option<SolvePoint>,
    /// The last solve (end of the flight).
    pub last: Option<SolvePoint>,
    /// Seconds of tracking in the flight.
    pub tracked_s: f64,
    /// (seconds since the first track, [σ yaw, σ pitch] degrees) of the first solve at or
    /// after every 5 s.
    pub sigma_timeline_deg: Vec<(f64, [f64; 2])>,
}

/// Every seed of one protocol × variant.
#[derive(Clone, Debug)]
pub struct OnlineProtocolResult {
    /// Protocol name.
    pub name: String,
    /// Calibrated vehicle.
    pub vehicle: String,
    /// How it was flown.
    pub variant: Variant,
    /// Per seed.
    pub runs: Vec<OnlineRun>,
}

impl OnlineProtocolResult {
    /// Seconds to the first converged solve of converging seeds, sorted.
    pub fn times_s(&self) -> Vec<f64> {
        let mut t: Vec<f64> = self
            .runs
            .iter()
            .filter_map(|r| r.first_converged.map(|p| p.t_s))
            .collect();
        t.sort_by(f64::total_cmp);
        t
    }
}

/// Flies protocol `PROTOCOLS[index]` on `seed` as `variant` through the engine's online
/// calibrator (a solve every second of stream time, the service's path).
pub fn run_online_one(
    index: usize,
    variant: &Variant,
    seed: u64,
) -> Result<OnlineRun, ExperimentError> {
    let (name, vehicle, text) = *PROTOCOLS
        .get(index)
        .ok_or_else(|| ExperimentError::Setup(format!("no protocol {index}")))?;
    let scenario =
        Scenario::from_toml(text).map_err(|e| ExperimentError::Setup(format!("{name}: {e}")))?;
    let scenario = variant.apply(&scenario, vehicle);
    scenario
        .validate()
        .map_err(|e| ExperimentError::Setup(format!("{name}: {e}")))?;
    let out = simulate(&scenario, seed).map_err(|e| ExperimentError::Setup(e.to_string()))?;
    let truth = truth_yaw_pitch(&out, vehicle)?;
    let (online, _) = judge_messages(
        &out.messages,
        vehicle,
        truth,
        &OnlineConfig::default(),
        &CalibrationConfig::default(),
        0.0,
    )?;
    let tracked: Vec<f64> = out
        .frames
        .iter()
        .filter(|f| f.vehicle == vehicle)
        .map(|f| f.exposure_ns as f64 * 1e-9)
        .collect();
    let tracked_s = match (tracked.first(), tracked.last()) {
        (Some(a), Some(b)) => b - a,
        _ => 0.0,
    };
    let mut sigma_timeline_deg = Vec::new();
    let mut next_s = TIMELINE_STEP_S;
    for p in &online {
        if p.t_s >= next_s {
            sigma_timeline_deg.push((p.t_s, p.sigma_rad.map(f64::to_degrees)));
            next_s = (p.t_s / TIMELINE_STEP_S).floor() * TIMELINE_STEP_S + TIMELINE_STEP_S;
        }
    }
    Ok(OnlineRun {
        seed,
        first_converged: online.iter().find(|p| p.converged).copied(),
        last: online.last().copied(),
        tracked_s,
        sigma_timeline_deg,
    })
}

/// Every protocol × variant on seeds `1..=seeds`, on `threads` threads.
pub fn run_online(
    seeds: u64,
    variants: &[Variant],
    threads: usize,
) -> Result<Vec<OnlineProtocolResult>, ExperimentError> {
    let mut jobs = Vec::new();
    for index in 0..PROTOCOLS.len() {
        for (k, v) in variants.iter().enumerate() {
            for seed in 1..=seeds.max(1) {
                jobs.push((index, k, *v, seed));
            }
        }
    }
    let threads = threads.max(1);
    let done: Vec<Result<(usize, usize, OnlineRun), ExperimentError>> =
        std::thread::scope(|scope| {
            let handles: Vec<_> = (0..threads)
                .map(|t| {
                    let jobs = &jobs;
                    scope.spawn(move || {
                        jobs.iter()
                            .skip(t)
                            .step_by(threads)
                            .map(|(i, k, v, seed)| {
                                run_online_one(*i, v, *seed).map(|r| (*i, *k, r))
                            })
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            let mut all = Vec::new();
            for h in handles {
                match h.join() {
                    Ok(v) => all.extend(v),
                    Err(_) => all.push(Err(ExperimentError::Setup(
                        "a protocol thread panicked".into(),
                    ))),
                }
            }
            all
        });
    let mut results: Vec<OnlineProtocolResult> = Vec::new();
    for (name, vehicle, _) in PROTOCOLS {
        for v in variants {
            results.push(OnlineProtocolResult {
                name: name.into(),
                vehicle: vehicle.into(),
                variant: *v,
                runs: vec![],
            });
        }
    }
    for d in done {
        let (i, k, r) = d?;
        if let Some(slot) = results.get_mut(i * variants.len() + k) {
            slot.runs.push(r);
        }
    }
    for r in &mut results {
        r.runs.sort_by_key(|x| x.seed);
    }
    Ok(results)
}

/// The Markdown table of [`run_online`].
pub fn render_online(results: &[OnlineProtocolResult]) -> String {
    let mut s = String::new();
    let seeds = results.first().map_or(0, |r| r.runs.len());
    let _ = writeln!(
        s,
        "# Emergency protocols online, standard and RTK positioning ({seeds} seed(s) each)\n"
    );
    let _ = writeln!(
        s,
        "The engine's online calibrator (solve every 1 s of stream time, the service's path). \
         converged = σ yaw and σ pitch ≤ {SIGMA_THRESHOLD_DEG}°; seconds from the first track. \
         Truth error at the first converged solve: worst |estimate − truth| over the converging seeds, \
         yaw / pitch, and the worst |error|/σ. Seeds that never converge: median σ yaw / pitch at the \
         flight's end (the last solve; 'converged at end' counts seeds whose last solve is converged).\n"
    );
    let _ = writeln!(
        s,
        "| protocol | positioning | converged | s to converge median / max | worst truth error then yaw / pitch | worst \\|error\\|/σ then | converged at end | σ at end when not converged (median) | tracked s |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|");
    for r in results {
        let times = r.times_s();
        let firsts: Vec<SolvePoint> = r.runs.iter().filter_map(|x| x.first_converged).collect();
        let (time_txt, err_txt, z_txt) = if times.is_empty() {
            ("—".to_string(), "—".to_string(), "—".to_string())
        } else {
            let median = times[times.len() / 2];
            let max = times[times.len() - 1];
            let worst = [0, 1].map(|k| {
                firsts
                    .iter()
                    .map(|p| p.error_rad[k].abs().to_degrees())
                    .fold(0.0, f64::max)
            });
            let z = firsts
                .iter()
                .map(|p| p.z()[0].max(p.z()[1]))
                .fold(0.0, f64::max);
            (
                format!("{median:.0} / {max:.0}"),
                format!("{:.3}° / {:.3}°", worst[0], worst[1]),
                format!("{z:.2}"),
            )
        };
        let mut end_sigma: Vec<[f64; 2]> = r
            .runs
            .iter()
            .filter(|x| x.first_converged.is_none())
            .filter_map(|x| x.last.map(|p| p.sigma_rad.map(f64::to_degrees)))
            .collect();
        let end_txt = if end_sigma.is_empty() {
            "—".to_string()
        } else {
            let mut y: Vec<f64> = end_sigma.iter().map(|a| a[0]).collect();
            y.sort_by(f64::total_cmp);
            end_sigma.sort_by(|a, b| a[1].total_cmp(&b[1]));
            format!(
                "{:.3}° / {:.3}°",
                y[y.len() / 2],
                end_sigma[end_sigma.len() / 2][1]
            )
        };
        let tracked = r.runs.iter().map(|x| x.tracked_s).fold(0.0, f64::max);
        let at_end = r
            .runs
            .iter()
            .filter(|x| x.last.is_some_and(|p| p.converged))
            .count();
        let _ = writeln!(
            s,
            "| {} ({}) | {} | {}/{} | {} | {} | {} | {}/{} | {} | {:.0} |",
            r.name,
            r.vehicle,
            r.variant.label(),
            times.len(),
            r.runs.len(),
            time_txt,
            err_txt,
            z_txt,
            at_end,
            r.runs.len(),
            end_txt,
            tracked
        );
    }
    let _ = writeln!(
        s,
        "\nPer seed, the first converged solve: seconds, truth error yaw / pitch (estimate − truth), σ yaw / pitch.\n"
    );
    let _ = writeln!(s, "| protocol | positioning | per seed |");
    let _ = writeln!(s, "|---|---|---|");
    for r in results {
        let per: Vec<String> = r
            .runs
            .iter()
            .map(|x| match x.first_converged {
                Some(p) => format!(
                    "{}: {:.0} s {:+.3}°/{:+.3}° σ {:.3}°/{:.3}°",
                    x.seed,
                    p.t_s,
                    p.error_rad[0].to_degrees(),
                    p.error_rad[1].to_degrees(),
                    p.sigma_rad[0].to_degrees(),
                    p.sigma_rad[1].to_degrees()
                ),
                None => format!("{}: never", x.seed),
            })
            .collect();
        let _ = writeln!(
            s,
            "| {} ({}) | {} | {} |",
            r.name,
            r.vehicle,
            r.variant.label(),
            per.join("; ")
        );
    }
    let _ = writeln!(
        s,
        "\nσ yaw / pitch of the first seed against seconds since the first track (every 5 s).\n"
    );
    let _ = writeln!(s, "| protocol | positioning | s: σ yaw / σ pitch |");
    let _ = writeln!(s, "|---|---|---|");
    for r in results {
        let Some(first) = r.runs.first() else {
            continue;
        };
        let line: Vec<String> = first
            .sigma_timeline_deg
            .iter()
            .map(|(t, [y, p])| format!("{t:.0}: {y:.3}/{p:.3}"))
            .collect();
        let _ = writeln!(
            s,
            "| {} ({}) | {} | {} |",
            r.name,
            r.vehicle,
            r.variant.label(),
            line.join(", ")
        );
    }
    s
}
