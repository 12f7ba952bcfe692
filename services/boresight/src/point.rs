//! `boresight point --vehicle ID --lat .. --lon .. --alt ..`: aim a vehicle's gimbal at a
//! geocoordinate through its running `boresight mavlink`, which applies the calibration.

use std::path::PathBuf;
use std::time::Duration;

use crate::config::Config;
use crate::{runtime, vehicle_arg};
use boresight_bridge::request_point;
use boresight_schemas::PointRequest;
use boresight_transport::bus::Bus;

/// Arguments of the subcommand.
#[derive(clap::Args)]
pub struct Args {
    /// The vehicle.
    #[arg(long)]
    pub vehicle: String,
    /// Target latitude, degrees.
    #[arg(long, allow_hyphen_values = true)]
    pub lat: f64,
    /// Target longitude, degrees.
    #[arg(long, allow_hyphen_values = true)]
    pub lon: f64,
    /// Target WGS84 ellipsoidal height, metres.
    #[arg(long, allow_hyphen_values = true)]
    pub alt: f64,
    /// The gimbal device (component id) to aim (default: the first configured).
    #[arg(long)]
    pub gimbal: Option<u8>,
    /// Keep the geocoordinate in the image centre for this long, seconds: the bridge
    /// re-sends the command from the newest pose (`[point] rate_hz`). 0 sends one
    /// command and ends a running hold of that gimbal.
    #[arg(long, default_value_t = 0.0)]
    pub hold_s: f64,
    /// Print the reply as JSON.
    #[arg(long)]
    pub json: bool,
    /// Seconds to wait for the bridge.
    #[arg(long, default_value_t = 5.0)]
    pub timeout_s: f64,
    /// TOML configuration: the `[serve] root` and `[zenoh]` session of the swarm
    /// (services/boresight/boresight.toml lists every key).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// Sends the request and prints the bridge's reply.
pub fn execute(args: Args) -> anyhow::Result<()> {
    let config = Config::load_or_default(args.config.as_deref())?;
    let vehicle = vehicle_arg(&args.vehicle)?;
    let request = PointRequest {
        lat_deg: args.lat,
        lon_deg: args.lon,
        alt_m: args.alt,
        gimbal_component: args.gimbal,
        hold_s: args.hold_s,
    };
    let rt = runtime()?;
    let _guard = rt.enter();
    let bus = Bus::open_wait(&config.zenoh, config.names())?;
    let reply = request_point(
        bus.session(),
        bus.names(),
        &vehicle,
        &request,
        Duration::from_secs_f64(args.timeout_s.max(0.1)),
    );
    bus.close_wait().ok();
    let reply = reply?;
    if args.json {
        println!("{}", serde_json::to_string(&reply)?);
        return Ok(());
    }
    println!(
        "{} gimbal {}: yaw {:.4}°, pitch {:.4}° (uncompensated {:.4}°, {:.4}°; calibration of {}{})",
        reply.vehicle,
        reply.gimbal_component,
        reply.yaw_deg,
        reply.pitch_deg,
        reply.uncompensated_deg[0],
        reply.uncompensated_deg[1],
        reply.calibration_vehicle,
        if reply.calibration_converged {
            ", converged"
        } else {
            ", NOT converged"
        }
    );
    if let Some(left_s) = reply.replaced_hold_s {
        if reply.hold_s > 0.0 {
            println!("replaced the running hold of this gimbal ({left_s:.1} s were left)");
        } else {
            println!("ended the running hold of this gimbal ({left_s:.1} s were left)");
        }
    }
    if reply.hold_s > 0.0 {
        println!("held for {} s, re-sent from the newest pose", reply.hold_s);
    }
    Ok(())
}
