//! `boresight demo`: an embedded simulated swarm calibrating itself over real zenoh and
//! real iceoryx2, in one process.
//!
//! swarm-sim flies `swarm-demo.toml` (6 UAVs, 2 ground units, UAVs tracking ground units
//! and each other, switching targets mid-flight); one calibrator per UAV runs the same
//! code as `boresight serve`; the log is replayed live (each UAV's own streams over its
//! iceoryx2 services, the ground units' GNSS over zenoh); the table is built from the
//! calibrations and statuses the calibrators publish on zenoh.

use std::collections::BTreeMap;
use std::io::Write;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use boresight_engine::rotation::from_euler_321;
use boresight_schemas::wire::decode;
use boresight_schemas::{Calibration, Message, Status, VehicleId};
use boresight_transport::zconfig::{ZenohSettings, locators};
use serde::Serialize;

use crate::config::Config;
use crate::serve::{ZenohContext, run as serve};
use crate::{replay, status};

/// Demo settings.
pub struct DemoOptions {
    /// Print the summary as a JSON array (the live table goes to stderr).
    pub json: bool,
    /// Replay speed (the flight is 75 s of simulated time).
    pub speed: f64,
    /// Simulation seed.
    pub seed: u64,
}

/// One line of the summary.
#[derive(Debug, Serialize)]
pub struct Summary {
    /// The UAV.
    pub vehicle: String,
    /// True installation error [yaw, pitch, roll], degrees.
    pub truth_deg: [f64; 3],
    /// Estimated installation error, degrees.
    pub estimate_deg: [f64; 3],
    /// Angle of the rotation between estimate and truth, degrees.
    pub error_deg: f64,
    /// Whether yaw and pitch σ reached the convergence threshold.
    pub converged: bool,
}

#[derive(Default)]
struct Live {
    calibrations: BTreeMap<VehicleId, Calibration>,
    statuses: BTreeMap<VehicleId, Status>,
}

fn error_deg(c: &Calibration, truth_deg: [f64; 3]) -> f64 {
    let [w, x, y, z] = c.pod_from_body_wxyz;
    let est = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
    let [ty, tp, tr] = truth_deg.map(f64::to_radians);
    let truth = nalgebra::UnitQuaternion::from_rotation_matrix(&from_euler_321(ty, tp, tr));
    est.angle_to(&truth).to_degrees()
}

/// Runs the demo to its summary.
pub fn run(options: &DemoOptions) -> anyhow::Result<Vec<Summary>> {
    let scenario = swarm_sim::Scenario::from_toml(swarm_sim::scenario::DEMO_SCENARIO)
        .map_err(|e| anyhow::anyhow!("demo scenario: {e}"))?;
    let flight = swarm_sim::simulate(&scenario, options.seed)
        .map_err(|e| anyhow::anyhow!("simulation: {e}"))?;
    let mut uavs: Vec<VehicleId> = flight
        .messages
        .iter()
        .filter_map(|m| match m {
            Message::Track(t) => Some(t.vehicle.clone()),
            _ => None,
        })
        .collect();
    uavs.sort();
    uavs.dedup();
    let truth: BTreeMap<VehicleId, [f64; 3]> = flight
        .truth
        .vehicles
        .iter()
        .filter_map(|(id, t)| VehicleId::new(id.clone()).ok().map(|v| (v, t.mount_deg)))
        .collect();

    let state_dir = std::env::temp_dir().join(format!("boresight-demo-{}", std::process::id()));
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("tokio runtime")?;
    let result = runtime.block_on(fly(options, &flight.messages, &uavs, &truth, &state_dir));
    let _ = std::fs::remove_dir_all(&state_dir);
    result
}

async fn fly(
    options: &DemoOptions,
    messages: &[Message],
    uavs: &[VehicleId],
    truth: &BTreeMap<VehicleId, [f64; 3]>,
    state_dir: &std::path::Path,
) -> anyhow::Result<Vec<Summary>> {
    // Everything on loopback, multicast off, in a namespace of this process's own.
    let monitor = zenoh::open(ZenohSettings::loopback(vec![]).to_zenoh()?)
        .await
        .zctx("monitor session")?;
    let seed = locators(&monitor).await;
    let mut config = Config::default();
    config.serve.root = format!("boresight-demo/{}", std::process::id());
    config.serve.state_dir = state_dir.to_path_buf();
    config.zenoh = ZenohSettings::loopback(seed);
    let names = config.names();

    let live = Arc::new(Mutex::new(Live::default()));
    let _cal_sub = {
        let live = live.clone();
        monitor
            .declare_subscriber(names.all_calibrations())
            .callback(move |s| {
                if let (Ok(c), Ok(mut l)) =
                    (decode::<Calibration>(&s.payload().to_bytes()), live.lock())
                {
                    l.calibrations.insert(c.vehicle.clone(), c);
                }
            })
            .await
            .zctx("calibration subscriber")?
    };
    let _status_sub = {
        let live = live.clone();
        monitor
            .declare_subscriber(format!("{}/*/status", names.root()))
            .callback(move |s| {
                if let (Ok(st), Ok(mut l)) =
                    (decode::<Status>(&s.payload().to_bytes()), live.lock())
                {
                    l.statuses.insert(st.vehicle.clone(), st);
                }
            })
            .await
            .zctx("status subscriber")?
    };

    let (shutdown_tx, shutdown_rx) = tokio::sync::watch::channel(false);
    let mut calibrators = Vec::new();
    for uav in uavs {
        calibrators.push(tokio::spawn(serve(
            uav.clone(),
            config.clone(),
            shutdown_rx.clone(),
        )));
    }

    let stop = Arc::new(AtomicBool::new(false));
    let replay_thread = {
        let (messages, config, stop) = (messages.to_vec(), config.clone(), stop.clone());
        let options = replay::ReplayOptions {
            speed: options.speed,
            vehicles: uavs.to_vec(),
            wait_for_calibrators_s: 20.0,
        };
        std::thread::spawn(move || replay::run(&messages, &options, &config, &stop))
    };

    let started = Instant::now();
    while !replay_thread.is_finished() {
        tokio::time::sleep(Duration::from_secs(2)).await;
        let table = render(&live, uavs, truth, started.elapsed());
        if options.json {
            eprint!("{table}");
        } else {
            print!("{table}");
            let _ = std::io::stdout().flush();
        }
    }
    let replayed = replay_thread
        .join()
        .map_err(|_| anyhow::anyhow!("the replay thread panicked"))??;
    tracing::info!(
        shm = replayed.shm_messages,
        zenoh = replayed.zenoh_fixes,
        "replay finished"
    );
    // The calibrators align their last frames once the streams have been quiet for
    // frame_wait_s, then publish on their next solve.
    tokio::time::sleep(Duration::from_secs_f64(config.online.frame_wait_s + 1.5)).await;

    let (final_calibrations, _) =
        status::query(&monitor, &config, None, Duration::from_secs(3)).await?;
    let _ = shutdown_tx.send(true);
    for task in calibrators {
        match task.await {
            Ok(Ok(())) => {}
            Ok(Err(e)) => tracing::warn!("a calibrator failed: {e:#}"),
            Err(e) => tracing::warn!("a calibrator task failed: {e}"),
        }
    }
    monitor.close().await.zctx("closing the monitor session")?;

    let by_vehicle: BTreeMap<&VehicleId, &Calibration> =
        final_calibrations.iter().map(|c| (&c.vehicle, c)).collect();
    let mut summary = Vec::new();
    for uav in uavs {
        let truth_deg = truth.get(uav).copied().unwrap_or([f64::NAN; 3]);
        let (estimate_deg, error, converged) = match by_vehicle.get(uav) {
            Some(c) => (
                [c.yaw_rad, c.pitch_rad, c.roll_rad].map(f64::to_degrees),
                error_deg(c, truth_deg),
                c.converged,
            ),
            None => ([f64::NAN; 3], f64::NAN, false),
        };
        summary.push(Summary {
            vehicle: uav.to_string(),
            truth_deg,
            estimate_deg,
            error_deg: error,
            converged,
        });
    }
    Ok(summary)
}

fn render(
    live: &Mutex<Live>,
    uavs: &[VehicleId],
    truth: &BTreeMap<VehicleId, [f64; 3]>,
    elapsed: Duration,
) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "\n── boresight demo · {:>4.0} s ──────────────────────────────────────────────────────────────────",
        elapsed.as_secs_f64()
    );
    let _ = writeln!(
        out,
        "{:<7} {:<8} {:>23} {:>13} {:>23} {:>7}  state",
        "uav", "target", "estimate y/p/r °", "σ y/p °", "truth y/p/r °", "error °"
    );
    let Ok(l) = live.lock() else { return out };
    for uav in uavs {
        let target = l
            .statuses
            .get(uav)
            .and_then(|s| s.current_target.as_ref())
            .map_or("-".into(), ToString::to_string);
        let t = truth.get(uav).copied().unwrap_or([f64::NAN; 3]);
        match l.calibrations.get(uav) {
            Some(c) => {
                let e = [c.yaw_rad, c.pitch_rad, c.roll_rad].map(f64::to_degrees);
                let state = if c.converged {
                    "converged"
                } else if c.observable {
                    "learning"
                } else {
                    "held axis"
                };
                let _ = writeln!(
                    out,
                    "{:<7} {:<8} {:>7.3} {:>7.3} {:>7.3} {:>6.3} {:>6.3} {:>7.2} {:>7.2} {:>7.2} {:>7.3}  {state} ({} obs)",
                    uav.as_str(),
                    target,
                    e[0],
                    e[1],
                    e[2],
                    c.sigma_rad[0].to_degrees(),
                    c.sigma_rad[1].to_degrees(),
                    t[0],
                    t[1],
                    t[2],
                    error_deg(c, t),
                    c.observations_used
                );
            }
            None => {
                let _ = writeln!(
                    out,
                    "{:<7} {:<8} {:>23} {:>13} {:>7.2} {:>7.2} {:>7.2} {:>7}  waiting",
                    uav.as_str(),
                    target,
                    "-",
                    "-",
                    t[0],
                    t[1],
                    t[2],
                    "-"
                );
            }
        }
    }
    out
}

/// Prints the summary table.
pub fn print_summary(summary: &[Summary]) {
    println!("\nsummary: true vs estimated installation error");
    println!(
        "{:<7} {:>23} {:>23} {:>8}  converged",
        "uav", "truth y/p/r °", "estimate y/p/r °", "error °"
    );
    for s in summary {
        println!(
            "{:<7} {:>7.2} {:>7.2} {:>7.2} {:>7.3} {:>7.3} {:>7.3} {:>8.3}  {}",
            s.vehicle,
            s.truth_deg[0],
            s.truth_deg[1],
            s.truth_deg[2],
            s.estimate_deg[0],
            s.estimate_deg[1],
            s.estimate_deg[2],
            s.error_deg,
            if s.converged { "yes" } else { "no" }
        );
    }
}
