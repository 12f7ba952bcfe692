//! A synthetic fleet for measuring the page at scale, without zenoh:
//! `cargo run -p boresight-view --example synthetic_fleet -- 1000 127.0.0.1:8090` serves
//! N UAVs (and N/3 ground units) whose calibrations, statuses and positions change once
//! a second, as a large swarm's would.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use boresight_schemas::{Calibration, Geo, Status, TargetCount, VehicleId};
use boresight_view::feed::lock;
use boresight_view::{Fleet, Limits, ServerOptions, SharedFleet};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let uavs: usize = args.next().map_or(Ok(1000), |a| a.parse())?;
    let listen = args
        .next()
        .unwrap_or_else(|| "127.0.0.1:8090".into())
        .parse()?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let fleet: SharedFleet = Arc::new(Mutex::new(Fleet::new(Limits::default())));
        let bound = boresight_view::server::bind(listen).await?;
        eprintln!("view: http://{}/", bound.local_addr());
        let (_stop, stopped) = tokio::sync::watch::channel(false);
        let feeder = {
            let fleet = fleet.clone();
            tokio::spawn(async move {
                let start = Instant::now();
                let mut tick = tokio::time::interval(Duration::from_secs(1));
                loop {
                    tick.tick().await;
                    feed(&fleet, uavs, start.elapsed().as_secs_f64());
                }
            })
        };
        bound
            .serve(fleet, ServerOptions::default(), stopped)
            .await?;
        feeder.abort();
        Ok(())
    })
}

fn id(s: String) -> VehicleId {
    VehicleId::new(s).unwrap_or_else(|_| VehicleId::new("bad").expect("a valid id"))
}

fn feed(fleet: &SharedFleet, uavs: usize, t_s: f64) {
    let ground = (uavs / 3).max(2);
    let mut f = lock(fleet);
    let now_ns = (t_s * 1e9) as u64;
    let stamp_ns = 1_700_000_000_000_000_000 + now_ns;
    for g in 0..ground {
        let a = g as f64 / ground as f64 * std::f64::consts::TAU;
        f.on_geo(
            &geo(
                id(format!("ugv-{g}")),
                stamp_ns,
                0.05 * a.cos(),
                0.05 * a.sin(),
            ),
            now_ns,
        );
    }
    for u in 0..uavs {
        let v = id(format!("uav-{u}"));
        let a = u as f64 / uavs as f64 * std::f64::consts::TAU + 0.01 * t_s;
        f.on_geo(
            &geo(v.clone(), stamp_ns, 0.08 * a.cos(), 0.08 * a.sin()),
            now_ns,
        );
        let target = id(format!("ugv-{}", u % ground));
        let sigma_rad = (0.5 / (1.0 + t_s * (1.0 + (u % 7) as f64) / 10.0)).to_radians();
        f.on_calibration(
            Calibration {
                vehicle: v.clone(),
                stamp_ns,
                pod_from_body_wxyz: [1.0, 0.0, 0.0, 0.0],
                yaw_rad: 0.01 * (u % 5) as f64,
                pitch_rad: -0.02,
                roll_rad: 0.003 * (u % 3) as f64,
                sigma_rad: [sigma_rad, sigma_rad * 1.5, sigma_rad * 2.0],
                observable: t_s > 5.0,
                held_axis_body: None,
                converged: sigma_rad.to_degrees() < 0.05,
                change_detected: u % 97 == 0 && t_s > 30.0,
                observations_used: (t_s * 30.0) as u64,
                observations_rejected: u as u64 % 4,
                statistical_yaw_rad: 0.0,
                statistical_pitch_rad: 0.0,
                suspect_targets: Vec::new(),
                time_offsets_s: None,
                targets: vec![TargetCount {
                    target: target.clone(),
                    observations: (t_s * 30.0) as u64,
                }],
            },
            now_ns,
        );
        f.on_status(
            Status {
                vehicle: v,
                stamp_ns,
                current_target: Some(target),
                subscribed_targets: vec![],
                lost_targets: vec![],
                own_messages: 0,
                peer_fixes: 0,
                bad_payloads: 0,
                rejected: vec![],
                suspect_targets: vec![],
                rejected_samples: vec![],
                lost_own_samples: 0,
                multiple_producers: vec![],
                state_write_failures: 0,
                state_write_error: None,
            },
            now_ns,
        );
    }
}

fn geo(vehicle: VehicleId, stamp_ns: u64, dlat_deg: f64, dlon_deg: f64) -> Geo {
    Geo {
        vehicle,
        stamp_ns,
        lat_deg: 31.46 + dlat_deg,
        lon_deg: 104.68 + dlon_deg,
        alt_m: 600.0,
        vel_ned_mps: None,
        h_acc_m: None,
        v_acc_m: None,
    }
}
