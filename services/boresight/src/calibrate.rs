//! `boresight calibrate LOG (--vehicle ID … | --all) [--json]`: LOG is log format v1 (JSON
//! Lines), an MCAP recording (`boresight record`), or a MAVLink `.tlog` (with
//! `--mavlink-config`), read by [`crate::input`] and calibrated in one streaming pass
//! ([`boresight_engine::streaming`]): every selected vehicle from one reading, each with
//! the answer it gets alone.
//!
//! Output: for one `--vehicle`, one JSON object (`--json`) or one table, as before. For
//! several (or `--all`), JSON Lines, one object per vehicle in id order (a vehicle that
//! cannot be calibrated is `{"vehicle": ID, "error": TEXT}`), or one table block per
//! vehicle; the exit status is non-zero when any selected vehicle failed.

use std::cell::RefCell;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::PathBuf;

use anyhow::{Context, bail};
use boresight_engine::calibrate::{CalibrateError, CalibrationReport};
use boresight_engine::diagnose::{MisfitCause, OffsetStream};
use boresight_engine::rotation::from_euler_321;
use boresight_engine::streaming::{
    LogCalibration, LogError, Selection, StreamConfig, calibrate_log_each,
};
use boresight_engine::time_offset::OFFSET_SIGNIFICANCE;
use boresight_engine::wahba::Prior;
use boresight_schemas::fate::{Count, FrameCounts, SampleCounts};
use boresight_schemas::{Message, VehicleId};
use serde::{Deserialize, Serialize};

use crate::config::Config;

/// Arguments of the subcommand.
#[derive(clap::Args)]
pub struct Args {
    /// The inputs, merged in GNSS-time order and read once.
    #[command(flatten)]
    pub input: crate::sources::InputArgs,
    /// A vehicle whose pod to calibrate (repeatable: all of them from one reading).
    #[arg(long = "vehicle", value_name = "ID")]
    pub vehicles: Vec<String>,
    /// Calibrate every vehicle that has tracks in the log, from one reading.
    #[arg(long, conflicts_with = "vehicles")]
    pub all: bool,
    /// JSON instead of a table: one object for one vehicle, JSON Lines (one object per
    /// vehicle) for several or `--all`.
    #[arg(long)]
    pub json: bool,
    /// TOML configuration (services/boresight/boresight.toml lists every key and default).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// A previous `calibrate --json` output (one vehicle's object, or the JSON Lines of
    /// `--all --json`, from which the line of the vehicle calibrated is taken): the prior
    /// an unobservable axis is held at.
    #[arg(long)]
    pub prior: Option<PathBuf>,
    /// Also show the paper's statistical method in the table (mean azimuth and elevation
    /// differences: a small-angle approximation, degrees off for a pod mounted a few
    /// degrees off or seen from a banked or pitched vehicle; `--json` always has it).
    #[arg(long)]
    pub statistical: bool,
    /// Also write DIR/report.md with SVG plots: residuals per target, convergence, the
    /// body-frame lines of sight (made if missing).
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
}

/// Runs the subcommand.
pub fn execute(args: Args) -> anyhow::Result<()> {
    run(&args)
}

/// The `--json` output (and the `--prior` input). Degrees: this is an edge.
#[derive(Serialize, Deserialize)]
pub struct Output {
    /// The calibrated vehicle.
    pub vehicle: String,
    /// Observation counts.
    pub observations: Counts,
    /// The optimal (Wahba) solution.
    pub optimal: Optimal,
    /// The paper's statistical method.
    pub statistical: Statistical,
    /// The paper's accuracy figure.
    pub residual_mae_deg: Mae,
    /// Observations used per target vehicle.
    pub targets: BTreeMap<String, usize>,
    /// Targets whose broadcast positions disagree with what the pod sees, excluded from
    /// the estimate (worst first).
    #[serde(default)]
    pub suspect_targets: Vec<Suspect>,
    /// Targets this vehicle tracked whose positions no input carries (their frames are
    /// `unknown_target`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub unknown_targets: Vec<String>,
    /// When the residuals are far above the noise: by how much and the likely causes.
    /// Absent when the model fits.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diagnosis: Option<DiagnosisOut>,
    /// How late the tracker's and the gimbal's stamps are against the flight controller's
    /// clock, `[value, σ]` in s (positive: stamped late). Absent with too few frames.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_offsets_s: Option<StreamOffsetsOut>,
    /// Whether the calibration above was aligned with the significant ones of them.
    #[serde(default)]
    pub time_offsets_applied: bool,
}

#[derive(Serialize, Deserialize)]
/// The stream offsets, `[value, σ]` in s.
pub struct StreamOffsetsOut {
    /// The tracker's.
    pub track: [f64; 2],
    /// The gimbal encoders'.
    pub gimbal: [f64; 2],
}

#[derive(Serialize, Deserialize)]
/// Why the model does not fit (degrees and seconds: an edge).
pub struct DiagnosisOut {
    /// Unit-weight σ of the residuals as first solved (≈1 when the noise model fits).
    pub unit_weight_sigma: f64,
    /// Share of the frames the outlier gate rejected as first solved.
    pub outlier_share: f64,
    /// Likely causes, most likely first.
    pub causes: Vec<MisfitCause>,
    /// Time offsets the data determine (applied ones are in the calibration above).
    pub time_offsets: Vec<TimeOffsetOut>,
    /// Median |reported yaw − GNSS course|.
    pub yaw_minus_course_deg: Option<f64>,
    /// Fitted correction to the logged lever arm, body axes, m.
    pub lever_arm_correction_body_m: Option<[f64; 3]>,
}

#[derive(Serialize, Deserialize)]
/// A stream's time offset.
pub struct TimeOffsetOut {
    /// The stream whose stamps are late.
    pub stream: OffsetStream,
    /// How late, s.
    pub late_s: f64,
    /// Its 1σ, s.
    pub sigma_s: f64,
    /// Whether the calibration above has it applied.
    pub applied: bool,
}

#[derive(Serialize, Deserialize)]
/// A suspect target (degrees and seconds: an edge).
pub struct Suspect {
    /// The target vehicle.
    pub target: String,
    /// Its frames, all left out.
    pub observations: usize,
    /// Exposure time of the first frame of its inconsistent stretch, ns since the epoch.
    pub inconsistent_from_ns: u64,
    /// Share of its frames from then on that the other targets' rotation does not explain.
    pub inconsistent_share: f64,
    /// Median residual of those frames under that rotation.
    pub median_residual_deg: f64,
}

#[derive(Serialize, Deserialize)]
/// Observation counts.
pub struct Counts {
    /// Observations in the estimate.
    pub used: usize,
    /// Bad lines plus rejected frames.
    pub rejected: Count,
    /// Records that did not parse or validate: JSONL lines, or MAVLink frames and
    /// refused fields of a tlog.
    pub bad_lines: usize,
    /// Rejected frames by reason.
    pub rejected_frames: FrameCounts,
    /// Stream samples left out before any frame used them (implausible fixes,
    /// conflicting stamps), by reason.
    #[serde(default)]
    pub rejected_samples: SampleCounts,
}

#[derive(Serialize, Deserialize)]
/// The optimal solution, degrees.
pub struct Optimal {
    /// 3-2-1 yaw of `R_pod_body`.
    pub yaw_deg: f64,
    /// 3-2-1 pitch.
    pub pitch_deg: f64,
    /// 3-2-1 roll.
    pub roll_deg: f64,
    /// 1σ of yaw, pitch, roll.
    pub sigma_deg: [f64; 3],
    /// All three axes determined by the data.
    pub observable: bool,
    /// Body-frame axis held at the prior when not observable.
    pub held_axis_body: Option<[f64; 3]>,
    /// Spread of the lines of sight about their least-constrained axis.
    pub los_spread_deg: f64,
    /// `R_pod_body` as a unit quaternion, scalar first.
    pub quaternion_wxyz: [f64; 4],
    /// Residual-scale factor on the predicted noise (≈1 when the noise model fits).
    pub unit_weight_sigma: f64,
}

#[derive(Serialize, Deserialize)]
/// The statistical method, degrees.
pub struct Statistical {
    /// Mean azimuth difference.
    pub yaw_deg: f64,
    /// Mean elevation difference.
    pub pitch_deg: f64,
}

#[derive(Serialize, Deserialize)]
/// Mean absolute residuals, degrees.
pub struct Mae {
    /// Azimuth.
    pub azimuth: f64,
    /// Elevation.
    pub elevation: f64,
}

/// Runs the command.
pub fn run(args: &Args) -> anyhow::Result<()> {
    if args.vehicles.is_empty() && !args.all {
        bail!(
            "name the vehicles to calibrate: --vehicle ID (repeatable), or --all for every \
             vehicle with tracks in the inputs"
        );
    }
    let vehicles = crate::vehicle_args(&args.vehicles)?;
    let single = !args.all && vehicles.len() == 1;
    let selection = if args.all {
        Selection::All
    } else {
        Selection::Only(vehicles.into_iter().collect())
    };
    let config = Config::load_or_default(args.config.as_deref())?;
    let inputs = args.input.open()?;
    let prior = match &args.prior {
        Some(path) => prior_from_output(path, &args.vehicles, config.prior.sigma_deg)?,
        None => config.prior.to_prior(),
    };
    let table = Table {
        statistical: args.statistical,
    };
    if args.report.is_some() && !single {
        bail!("--report DIR writes the report of one vehicle: give exactly one --vehicle");
    }
    let report_dir = args
        .report
        .as_deref()
        .map(boresight_report::ReportDir::create);
    let report_dir = report_dir.transpose()?;

    if single {
        let mut results = Vec::new();
        let seen = RefCell::new(Seen::default());
        let bad = calibrate_file(&inputs, selection, &config, &prior, &seen, |r, _| {
            results.push(r);
        })?;
        let seen = seen.into_inner();
        let LogCalibration {
            vehicle, result, ..
        } = results
            .into_iter()
            .next()
            .context("no result for the vehicle")?;
        let report = match result {
            Ok(report) => report,
            Err(e) => bail!(
                "cannot calibrate {vehicle} from {}: {e}{}{}",
                inputs.describe(),
                skipped(bad),
                seen.what_to_do(&vehicle, &e)
            ),
        };
        let mut output = to_output(&report, bad);
        output.unknown_targets = seen.unknown_targets(&vehicle);
        if args.json {
            println!("{}", serde_json::to_string(&output)?);
        } else {
            print_table(&output, table);
        }
        if let Some(dir) = report_dir {
            // The plots replay every frame: the one vehicle's log is read whole for them.
            let (messages, _) = inputs.load(&config)?;
            // They mark each frame's fate, which the streaming pass does not keep (its
            // solve reads the frames back from the spill): the batch calibration of the
            // same messages, the same answer, with its ledger does.
            let (report, ledger) = boresight_engine::calibrate::calibrate_messages_with_ledger(
                &messages,
                &vehicle,
                &config.calibration,
                &prior,
            )
            .with_context(|| format!("cannot calibrate {vehicle} again for the report"))?;
            let written = dir.write(&boresight_report::Inputs {
                log: inputs.first_path(),
                messages: &messages,
                vehicle: &vehicle,
                config: &config.calibration,
                prior: &prior,
                report: &report,
                ledger: &ledger,
                bad_records: bad,
            })?;
            eprintln!("report written to {}", written.display());
        }
        return Ok(());
    }
    // Each vehicle is printed as its report arrives (in id order) and then dropped.
    let mut emitted = 0usize;
    let mut failed = 0usize;
    let mut written: anyhow::Result<()> = Ok(());
    let seen = RefCell::new(Seen::default());
    let bad = calibrate_file(&inputs, selection, &config, &prior, &seen, |r, bad| {
        let LogCalibration {
            vehicle, result, ..
        } = r;
        let i = emitted;
        emitted += 1;
        if written.is_err() {
            return;
        }
        match result {
            Ok(report) => {
                let mut output = to_output(&report, bad);
                output.unknown_targets = seen.borrow().unknown_targets(&vehicle);
                if args.json {
                    written = serde_json::to_string(&output)
                        .map(|line| println!("{line}"))
                        .map_err(Into::into);
                } else {
                    if i > 0 {
                        println!();
                    }
                    print_table(&output, table);
                }
            }
            Err(e) => {
                failed += 1;
                let text = format!(
                    "cannot calibrate {vehicle}: {e}{}",
                    seen.borrow().what_to_do(&vehicle, &e)
                );
                if args.json {
                    println!(
                        "{}",
                        serde_json::json!({"vehicle": vehicle.to_string(), "error": text})
                    );
                }
                eprintln!("{text}");
            }
        }
    })?;
    written?;
    if emitted == 0 {
        bail!(
            "no vehicle in {} has tracks{}",
            inputs.describe(),
            skipped(bad)
        );
    }
    if failed > 0 {
        bail!(
            "{failed} of {emitted} vehicles could not be calibrated from {}{}",
            inputs.describe(),
            skipped(bad)
        );
    }
    Ok(())
}

/// The calibration to take as the prior from a `--json` output: its one object, or, from
/// the JSON Lines of several vehicles, the line of the one vehicle calibrated.
fn prior_line(text: &str, vehicles: &[String]) -> anyhow::Result<Output> {
    let whole = serde_json::from_str::<Output>(text);
    let lines = text.lines().filter(|l| !l.trim().is_empty()).count();
    if whole.is_ok() || lines <= 1 {
        return whole.context("it does not parse");
    }
    let [vehicle] = vehicles else {
        bail!(
            "it holds several vehicles' calibrations: give exactly one --vehicle to take \
             that vehicle's line as the prior"
        );
    };
    for (i, line) in text.lines().enumerate() {
        let value: serde_json::Value =
            serde_json::from_str(line).with_context(|| format!("line {} does not parse", i + 1))?;
        if value.get("vehicle").and_then(serde_json::Value::as_str) == Some(vehicle.as_str()) {
            if value.get("error").is_some() {
                bail!("line {} says {vehicle} could not be calibrated", i + 1);
            }
            return serde_json::from_value(value)
                .with_context(|| format!("line {} does not parse", i + 1));
        }
    }
    bail!("it has no line for {vehicle}")
}

/// A fast hash for the ids `Seen` is asked about with every message, seeded per process
/// (foldhash's minimal resistance to chosen collisions; ids are at most 32 bytes).
type Fold = foldhash::fast::RandomState;

/// What the inputs held, as `calibrate` needs it to say what to do: which vehicles have
/// tracks, and which of their targets have no position. Hashed, not ordered: it is asked
/// for every message and sorted only for the messages it helps to write.
#[derive(Default)]
struct Seen {
    /// The targets of each observer's tracks.
    tracked: HashMap<VehicleId, HashSet<VehicleId, Fold>, Fold>,
    /// Vehicles with a GNSS fix.
    located: HashSet<VehicleId, Fold>,
}

impl Seen {
    fn note(&mut self, message: &Message) {
        match message {
            Message::Track(t) => {
                let targets = match self.tracked.get_mut(&t.vehicle) {
                    Some(targets) => targets,
                    None => self.tracked.entry(t.vehicle.clone()).or_default(),
                };
                if !targets.contains(&t.target) {
                    targets.insert(t.target.clone());
                }
            }
            Message::Geo(g) if !self.located.contains(&g.vehicle) => {
                self.located.insert(g.vehicle.clone());
            }
            _ => {}
        }
    }

    /// Targets `vehicle` tracked that no input locates, in order.
    fn unknown_targets(&self, vehicle: &VehicleId) -> Vec<String> {
        let mut unknown: Vec<String> = self
            .tracked
            .get(vehicle)
            .into_iter()
            .flatten()
            .filter(|t| !self.located.contains(*t))
            .map(ToString::to_string)
            .collect();
        unknown.sort();
        unknown
    }

    /// A sentence to append to why `vehicle` could not be calibrated.
    fn what_to_do(&self, vehicle: &VehicleId, error: &CalibrateError) -> String {
        match error {
            CalibrateError::NoTracks(_) if self.tracked.is_empty() => {
                "; no vehicle in the inputs has tracks".to_owned()
            }
            CalibrateError::NoTracks(_) => {
                let mut with: Vec<String> = self.tracked.keys().map(ToString::to_string).collect();
                with.sort();
                format!("; vehicles with tracks: {} (or --all)", with.join(", "))
            }
            _ => {
                let unknown = self.unknown_targets(vehicle);
                if unknown.is_empty() {
                    String::new()
                } else {
                    format!("; {}", unknown_targets_advice(&unknown))
                }
            }
        }
    }
}

fn unknown_targets_advice(unknown: &[String]) -> String {
    format!(
        "no input gives the position of target {}: add its GNSS as an input \
         ({}=FILE: a GPX or NMEA track, or its own log)",
        unknown.join(", "),
        unknown.first().map_or("ID", String::as_str)
    )
}

fn skipped(bad: usize) -> String {
    if bad == 0 {
        String::new()
    } else {
        format!(" ({bad} bad records skipped)")
    }
}

/// Reads the log (once, or twice for vehicles that need their whole streams) and
/// calibrates the selected vehicles, handing each result (with the count of bad records)
/// to `emit` in id order as soon as it is ready; the aligned frames wait in a temporary
/// file ([`crate::spill`]). Bad records reported on stderr, their count returned.
fn calibrate_file(
    inputs: &crate::sources::Inputs,
    selection: Selection,
    config: &Config,
    prior: &Prior,
    seen: &RefCell<Seen>,
    mut emit: impl FnMut(LogCalibration, usize),
) -> anyhow::Result<usize> {
    let bad = std::cell::Cell::new(None);
    let spill = crate::spill::FileSpill::new()
        .context("cannot make a temporary file for the aligned frames (TMPDIR)")?;
    calibrate_log_each(
        selection,
        &config.calibration,
        StreamConfig::default(),
        prior,
        Some(Box::new(spill)),
        |sink| {
            let first = bad.get().is_none();
            let read = inputs.stream(config, |m| {
                if first {
                    seen.borrow_mut().note(m);
                }
                sink(m);
            })?;
            // The second reading (if any) finds the same bad records: report them once.
            if first {
                for line in &read.report {
                    eprintln!("{line}");
                }
                bad.set(Some(read.bad));
            }
            anyhow::Ok(())
        },
        |r| {
            // A misfit and a time offset are the data's, not the log's order: not news.
            if let Some(reason) = &r.full_pass
                && !matches!(
                    reason,
                    boresight_engine::streaming::FullPassReason::Misfit
                        | boresight_engine::streaming::FullPassReason::TimeOffset
                )
            {
                eprintln!(
                    "{}: {} calibrated from a second reading of its whole streams: {reason}",
                    inputs.describe(),
                    r.vehicle
                );
            }
            emit(r, bad.get().unwrap_or(0));
        },
    )
    .map_err(|e| match e {
        LogError::Read(e) => e,
        LogError::Spill(e) => anyhow::Error::new(e),
    })?;
    Ok(bad.get().unwrap_or(0))
}

fn prior_from_output(path: &PathBuf, vehicles: &[String], sigma_deg: f64) -> anyhow::Result<Prior> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read prior {}", path.display()))?;
    let previous = prior_line(&text, vehicles).with_context(|| {
        format!(
            "{} is not a `calibrate --json` output of the vehicle calibrated",
            path.display()
        )
    })?;
    let o = &previous.optimal;
    Ok(Prior {
        pod_from_body: nalgebra::UnitQuaternion::from_rotation_matrix(&from_euler_321(
            o.yaw_deg.to_radians(),
            o.pitch_deg.to_radians(),
            o.roll_deg.to_radians(),
        )),
        // The previous calibration's own σ, or the configured prior σ if it held an axis.
        sigma_rad: o
            .sigma_deg
            .iter()
            .copied()
            .fold(0.0f64, f64::max)
            .max(1e-6)
            .min(sigma_deg)
            .to_radians(),
    })
}

fn to_output(report: &CalibrationReport, bad_lines: usize) -> Output {
    let s = &report.optimal;
    let deg = |r: f64| r.to_degrees();
    Output {
        vehicle: report.vehicle.to_string(),
        observations: Counts {
            used: report.used(),
            rejected: bad_lines as Count + report.rejected_total(),
            bad_lines,
            rejected_frames: report.rejected.clone(),
            rejected_samples: report.rejected_samples.clone(),
        },
        optimal: Optimal {
            yaw_deg: deg(s.euler.yaw_rad),
            pitch_deg: deg(s.euler.pitch_rad),
            roll_deg: deg(s.euler.roll_rad),
            sigma_deg: s.sigma_rad.map(deg),
            observable: s.observable,
            held_axis_body: s.held_axis_body.map(|a| [a.x, a.y, a.z]),
            los_spread_deg: deg(s.los_spread_rad),
            quaternion_wxyz: [
                s.pod_from_body.w,
                s.pod_from_body.i,
                s.pod_from_body.j,
                s.pod_from_body.k,
            ],
            unit_weight_sigma: s.unit_weight_sigma,
        },
        statistical: Statistical {
            yaw_deg: deg(report.statistical.yaw_rad),
            pitch_deg: deg(report.statistical.pitch_rad),
        },
        residual_mae_deg: Mae {
            azimuth: deg(report.residual_mae.azimuth_rad),
            elevation: deg(report.residual_mae.elevation_rad),
        },
        targets: report
            .targets
            .iter()
            .map(|(k, v)| (k.to_string(), *v))
            .collect(),
        suspect_targets: report
            .suspect_targets
            .iter()
            .map(|s| Suspect {
                target: s.target.to_string(),
                observations: s.observations,
                inconsistent_from_ns: s.inconsistent_from_ns,
                inconsistent_share: s.inconsistent_share,
                median_residual_deg: deg(s.median_residual_rad),
            })
            .collect(),
        unknown_targets: Vec::new(),
        diagnosis: report.diagnosis.as_ref().map(|d| DiagnosisOut {
            unit_weight_sigma: d.unit_weight_sigma,
            outlier_share: d.outlier_share,
            causes: d.causes.clone(),
            time_offsets: d
                .time_offsets
                .iter()
                .map(|t| TimeOffsetOut {
                    stream: t.stream,
                    late_s: t.late_s,
                    sigma_s: t.sigma_s,
                    applied: t.applied,
                })
                .collect(),
            yaw_minus_course_deg: d.yaw_minus_course_rad.map(deg),
            lever_arm_correction_body_m: d.lever_arm_correction_body_m,
        }),
        time_offsets_s: report.time_offsets.map(|t| StreamOffsetsOut {
            track: [t.track.late_s, t.track.sigma_s],
            gimbal: [t.gimbal.late_s, t.gimbal.sigma_s],
        }),
        time_offsets_applied: report.time_offsets.is_some_and(|t| t.applied),
    }
}

fn stream_text(stream: OffsetStream) -> &'static str {
    match stream {
        OffsetStream::Tracker => "tracker stamps",
        OffsetStream::Attitude => "attitude stamps",
    }
}

/// A GNSS stamp as the UTC time of day an operator reads off a clock, `hh:mm:ss.s UTC`.
fn utc_time_of_day(gnss_ns: u64) -> String {
    let utc_ns = boresight_inputs::clock::gnss_to_utc_ns(gnss_ns);
    let of_day_ds = (utc_ns / 100_000_000).rem_euclid(864_000);
    format!(
        "{:02}:{:02}:{:02}.{} UTC",
        of_day_ds / 36_000,
        of_day_ds / 600 % 60,
        of_day_ds / 10 % 60,
        of_day_ds % 10
    )
}

/// What the table shows beyond the estimate.
#[derive(Clone, Copy)]
struct Table {
    /// The paper's statistical method's row.
    statistical: bool,
}

fn print_table(o: &Output, table: Table) {
    let opt = &o.optimal;
    println!("pod installation error of {}", o.vehicle);
    println!(
        "  observations: {} used, {} rejected ({} bad records{})",
        o.observations.used,
        o.observations.rejected,
        o.observations.bad_lines,
        o.observations
            .rejected_frames
            .iter()
            .map(|(k, v)| format!(", {v} {k}"))
            .collect::<String>()
    );
    let targets: Vec<String> = o
        .targets
        .iter()
        .map(|(k, v)| format!("{k} ({v})"))
        .collect();
    println!("  targets: {}", targets.join(", "));
    if !o.observations.rejected_samples.is_empty() {
        let samples: Vec<String> = o
            .observations
            .rejected_samples
            .iter()
            .map(|(k, v)| format!("{v} {k}"))
            .collect();
        println!("  stream samples left out: {}", samples.join(", "));
    }
    if !o.unknown_targets.is_empty() {
        println!("  {}", unknown_targets_advice(&o.unknown_targets));
    }
    for s in &o.suspect_targets {
        println!(
            "  SUSPECT target {}: its broadcast positions disagree with the pod from {} on \
             ({:.0} % of its frames from then, median residual {:.3}°); its {} frames are left \
             out",
            s.target,
            utc_time_of_day(s.inconsistent_from_ns),
            100.0 * s.inconsistent_share,
            s.median_residual_deg,
            s.observations
        );
    }
    println!();
    println!(
        "  {:<12} {:>10} {:>10} {:>10}",
        "method", "yaw °", "pitch °", "roll °"
    );
    println!(
        "  {:<12} {:>10.4} {:>10.4} {:>10.4}",
        "optimal", opt.yaw_deg, opt.pitch_deg, opt.roll_deg
    );
    println!(
        "  {:<12} {:>10.4} {:>10.4} {:>10.4}",
        "  1σ", opt.sigma_deg[0], opt.sigma_deg[1], opt.sigma_deg[2]
    );
    if table.statistical {
        println!(
            "  {:<12} {:>10.4} {:>10.4} {:>10}",
            "statistical", o.statistical.yaw_deg, o.statistical.pitch_deg, "-"
        );
        println!(
            "  (statistical: the paper's mean azimuth and elevation differences, a small-angle \
             method that holds only for a pod mounted within a fraction of a degree, seen \
             from level flight; no roll)"
        );
    }
    println!();
    println!(
        "  residual MAE: azimuth {:.4}°, elevation {:.4}°",
        o.residual_mae_deg.azimuth, o.residual_mae_deg.elevation
    );
    if let Some(t) = &o.time_offsets_s {
        println!(
            "  stamps late: tracker {:.1} ± {:.1} ms, gimbal {:.1} ± {:.1} ms ({})",
            1e3 * t.track[0],
            1e3 * t.track[1],
            1e3 * t.gimbal[0],
            1e3 * t.gimbal[1],
            if o.time_offsets_applied {
                "applied to the calibration above"
            } else if [t.track, t.gimbal]
                .iter()
                .all(|[v, s]| v.abs() <= OFFSET_SIGNIFICANCE * s)
            {
                "within the noise: not applied"
            } else {
                "not applied: apply_time_offsets is off, or the fit with them was no better"
            }
        );
    }
    if let Some(d) = &o.diagnosis {
        println!(
            "  MODEL DOES NOT FIT: residual scale {:.2} × the predicted noise, {:.1} % of frames \
             rejected as outliers",
            d.unit_weight_sigma,
            100.0 * d.outlier_share
        );
        for cause in &d.causes {
            println!("    likely cause: {}", cause.describe());
        }
        for t in &d.time_offsets {
            println!(
                "    {} late by {:.4} s ± {:.4} s ({})",
                stream_text(t.stream),
                t.late_s,
                t.sigma_s,
                if t.applied {
                    "applied to the calibration above"
                } else {
                    "not applied"
                }
            );
        }
        if let Some(a) = d.lever_arm_correction_body_m {
            println!(
                "    lever arm correction (body, m): [{:.2}, {:.2}, {:.2}]",
                a[0], a[1], a[2]
            );
        }
    }
    if opt.observable {
        println!(
            "  observable: yes (line-of-sight spread {:.1}°)",
            opt.los_spread_deg
        );
    } else {
        let a = opt.held_axis_body.unwrap_or([0.0; 3]);
        println!(
            "  observable: NO — the lines of sight spread only {:.2}°; rotation about body axis \
             [{:.3}, {:.3}, {:.3}] is held at the prior. Fly a varied path (turns, a pass) to \
             determine it.",
            opt.los_spread_deg, a[0], a[1], a[2]
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_gnss_stamp_reads_as_the_utc_time_of_day() {
        // 2026-06-01 12:34:56.7 UTC is 18 leap seconds later in GNSS time.
        let utc_s = boresight_inputs::clock::unix_s_of(2026, 6, 1, 12, 34, 56);
        let gnss_ns = (utc_s + 18) as u64 * 1_000_000_000 + 700_000_000;
        assert_eq!(utc_time_of_day(gnss_ns), "12:34:56.7 UTC");
    }
}
