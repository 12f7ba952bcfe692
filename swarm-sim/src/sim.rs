//! Running a scenario offline: the whole flight at once, with the truth behind it.
//!
//! The forward model itself (closed-loop gimbals, sensors, tracker) is
//! [`crate::stream::FlightStream`]; [`simulate`] collects it into one [`SimOutput`].

use std::collections::BTreeMap;

use boresight_schemas::Message;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use rand_distr::StandardNormal;
use serde::Serialize;

use crate::SimError;
use crate::geodesy::{Geodetic, LocalFrame};
use crate::kinematics::VehicleModel;
use crate::scenario::{Scenario, TrajectorySpec};
use crate::stream::FlightStream;
use crate::trajectory::Trajectory;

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

pub(crate) fn gauss(rng: &mut ChaCha20Rng) -> f64 {
    rng.sample(StandardNormal)
}

/// Builds the truth model of every vehicle (followers after their leaders).
pub fn build_models(scenario: &Scenario) -> BTreeMap<String, VehicleModel> {
    let frame = LocalFrame::new(Geodetic {
        lat_rad: scenario.origin.lat_deg.to_radians(),
        lon_rad: scenario.origin.lon_deg.to_radians(),
        height_m: scenario.origin.alt_m,
    });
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

/// Runs a (validated) scenario with a seed: the whole [`FlightStream`], collected.
pub fn simulate(scenario: &Scenario, seed: u64) -> Result<SimOutput, SimError> {
    let mut stream = FlightStream::recording_frames(scenario, seed)?;
    let mut messages = Vec::new();
    let end_ns = stream.end_ns();
    stream.advance_to(end_ns, &mut messages);
    let (truth, frames, stats, models) = stream.into_parts();
    Ok(SimOutput {
        messages,
        truth,
        frames,
        stats,
        models,
    })
}
