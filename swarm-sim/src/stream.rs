//! The flight as a stream: messages in stamp order, produced incrementally, for live
//! flights with no intermediate log.
//!
//! [`FlightStream`] is *the* forward model: [`crate::simulate`] collects it. Each vehicle
//! is a handful of sources (camera and mount at the start, GNSS, attitude, the pod's
//! tracks and encoders), each producing in stamp order and holding only its next samples
//! and the pod's last few ticks, so memory grows with the number of vehicles and
//! streams, never with the flight's duration.
//!
//! Order: [`FlightStream::advance_to`] takes every source's messages with stamp < `until`,
//! in generation order (vehicle by vehicle in scenario order, and per vehicle camera,
//! mount, GNSS, attitude, tracks, encoders), and sorts that batch stably by stamp.
//! Every earlier batch holds only smaller stamps, so the concatenation of the batches is
//! the stable stamp sort of the whole flight in generation order, whatever the batch
//! boundaries: a stream advanced in 1 ms steps and one advanced to the end in one call
//! give the same sequence (`tests/stream.rs`).

use std::collections::{BTreeMap, VecDeque};

use boresight_schemas::{Camera, Message, Mount, VehicleId};

use crate::SimError;
use crate::kinematics::VehicleModel;
use crate::pod::{Flight, PodRun, Segment, intrinsics};
use crate::scenario::{Scenario, TrackStamp};
use crate::sensors::{AttitudeSource, GnssSource, NS_PER_S};
use crate::sim::{FrameTruth, PodTruth, TrackerStats, Truth, build_models};

/// The sources of one vehicle.
struct VehicleRun {
    id: String,
    /// Camera and mount, stamped at the start.
    prelude: VecDeque<Message>,
    gnss: Option<GnssSource>,
    attitude: Option<AttitudeSource>,
    pod: Option<PodRun>,
}

impl VehicleRun {
    fn is_done(&self) -> bool {
        self.prelude.is_empty()
            && self.gnss.as_ref().is_none_or(GnssSource::is_done)
            && self.attitude.as_ref().is_none_or(AttitudeSource::is_done)
            && self
                .pod
                .as_ref()
                .is_none_or(|p| p.is_exhausted() && p.tracks.is_empty() && p.encoders.is_empty())
    }
}

/// A simulated flight, yielding its messages in stamp order as simulated time advances.
///
/// ```
/// # fn main() -> Result<(), swarm_sim::SimError> {
/// let scenario = swarm_sim::scenario::demo_scenario()?;
/// let mut stream = swarm_sim::stream::FlightStream::new(&scenario, 1)?;
/// let mut batch = Vec::new();
/// let mut until = stream.start_ns();
/// while !stream.is_done() {
///     until += 10_000_000; // 10 ms of simulated time
///     batch.clear();
///     stream.advance_to(until, &mut batch);
///     // ... hand `batch` (stamp order) to the transports ...
/// }
/// # Ok(())
/// # }
/// ```
pub struct FlightStream {
    models: Vec<VehicleModel>,
    vehicles: Vec<VehicleRun>,
    truth: Truth,
    start_ns: u64,
    /// Offsets (ns from the start) of samples run up to and including this.
    end_offset_ns: u64,
    /// Exclusive upper bound of every stamp.
    end_ns: u64,
    /// Offsets before this have been yielded.
    yielded_to_ns: u64,
    /// Scratch of `advance_to`'s sort, kept to reuse their allocations.
    sort_keys: Vec<(u64, usize)>,
    sort_slots: Vec<Option<Message>>,
}

impl FlightStream {
    /// A stream of `scenario` (validated here) with `seed`; nothing is simulated yet.
    pub fn new(scenario: &Scenario, seed: u64) -> Result<Self, SimError> {
        Self::build(scenario, seed, false)
    }

    /// Like [`FlightStream::new`], also keeping the truth behind every track message
    /// (which grows with the flight: for offline runs and experiments).
    pub(crate) fn recording_frames(scenario: &Scenario, seed: u64) -> Result<Self, SimError> {
        Self::build(scenario, seed, true)
    }

    fn build(scenario: &Scenario, seed: u64, record_frames: bool) -> Result<Self, SimError> {
        scenario.validate()?;
        let by_id = build_models(scenario);
        let index: BTreeMap<&str, usize> = scenario
            .vehicles
            .iter()
            .enumerate()
            .map(|(i, v)| (v.id.as_str(), i))
            .collect();
        let mut models = Vec::with_capacity(scenario.vehicles.len());
        for v in &scenario.vehicles {
            let Some(model) = by_id.get(&v.id) else {
                return Err(SimError::Invalid {
                    field: format!("vehicle {:?} trajectory", v.id),
                    reason: "has no model (a follower without its leader)".into(),
                });
            };
            models.push(model.clone());
        }
        let start_ns = scenario.start_unix_ns;
        let end_offset_ns = (scenario.duration_s * NS_PER_S).round() as u64;
        let flight = Flight {
            models: &models,
            tick_s: scenario.tick_s,
            duration_s: scenario.duration_s,
            start_ns,
            end_ns: end_offset_ns,
            seed,
        };
        let mut truth = Truth::default();
        let mut vehicles = Vec::with_capacity(scenario.vehicles.len());
        let mut max_latency_ns = 0u64;
        for (i, spec) in scenario.vehicles.iter().enumerate() {
            let id = vid(&spec.id)?;
            let model = &models[i];
            let mut prelude = VecDeque::new();
            let mut pod_run = None;
            if let Some(pod) = &spec.pod {
                // The intrinsics the log reports (a camera model that may not match).
                let cam = intrinsics(pod);
                prelude.push_back(Message::Camera(Camera {
                    vehicle: id.clone(),
                    stamp_ns: start_ns,
                    focal_length_m: pod
                        .camera
                        .reported_focal_length_m
                        .unwrap_or(cam.focal_length_m),
                    pixel_pitch_m: cam.pixel_pitch_m,
                    resolution_px: cam.resolution_px,
                    principal_point_px: pod
                        .camera
                        .reported_principal_point_px
                        .unwrap_or(cam.principal_point_px),
                }));
                prelude.push_back(Message::Mount(Mount {
                    vehicle: id.clone(),
                    stamp_ns: start_ns,
                    lever_arm_m: pod.reported_lever_arm_m.unwrap_or(pod.lever_arm_m),
                }));
                truth.vehicles.insert(
                    spec.id.clone(),
                    PodTruth {
                        mount_deg: pod.mount_deg,
                        lever_arm_m: pod.lever_arm_m,
                    },
                );
                let mut segments = Vec::new();
                for entry in pod.tracker.segments() {
                    let Some(&target) = index.get(entry.target.as_str()) else {
                        return Err(SimError::Invalid {
                            field: format!("vehicle {:?} pod.tracker target", spec.id),
                            reason: format!("{:?} is not a vehicle of the scenario", entry.target),
                        });
                    };
                    segments.push(Segment {
                        from_s: entry.from_s,
                        to_s: entry.to_s,
                        target_id: vid(&entry.target)?,
                        target,
                    });
                }
                if segments.is_empty() {
                    return Err(SimError::Invalid {
                        field: format!("vehicle {:?} pod.tracker", spec.id),
                        reason: "no target".into(),
                    });
                }
                if pod.tracker.stamp == TrackStamp::Output {
                    max_latency_ns =
                        max_latency_ns.max((pod.tracker.latency_s * NS_PER_S).round() as u64);
                }
                pod_run = Some(PodRun::new(&flight, i, &id, pod, segments, record_frames));
            }
            vehicles.push(VehicleRun {
                id: spec.id.clone(),
                prelude,
                gnss: spec
                    .gnss
                    .as_ref()
                    .map(|g| GnssSource::new(g, model, &id, seed, end_offset_ns)),
                attitude: spec
                    .attitude
                    .as_ref()
                    .map(|a| AttitudeSource::new(a, &id, seed, end_offset_ns)),
                pod: pod_run,
            });
        }
        Ok(Self {
            models,
            vehicles,
            truth,
            start_ns,
            end_offset_ns,
            end_ns: start_ns + end_offset_ns + max_latency_ns + 1,
            yielded_to_ns: 0,
            sort_keys: Vec::new(),
            sort_slots: Vec::new(),
        })
    }

    /// The pod truth of every vehicle with a pod (known before the flight).
    pub fn truth(&self) -> &Truth {
        &self.truth
    }

    /// The first stamp (the scenario's `start_unix_ns`), ns since the Unix epoch.
    pub fn start_ns(&self) -> u64 {
        self.start_ns
    }

    /// A stamp above every message's: `advance_to(end_ns())` yields the rest of the flight.
    pub fn end_ns(&self) -> u64 {
        self.end_ns
    }

    /// The flight's simulated duration, ns (samples run up to and including its end).
    pub fn duration_ns(&self) -> u64 {
        self.end_offset_ns
    }

    /// Whether every message has been yielded.
    pub fn is_done(&self) -> bool {
        self.vehicles.iter().all(VehicleRun::is_done)
    }

    /// Appends to `out`, in stamp order (ties in generation order), every message with
    /// stamp < `until_stamp_ns` not yielded yet. A smaller `until` than before yields
    /// nothing.
    pub fn advance_to(&mut self, until_stamp_ns: u64, out: &mut Vec<Message>) {
        let until = until_stamp_ns.saturating_sub(self.start_ns);
        if until <= self.yielded_to_ns {
            return;
        }
        self.yielded_to_ns = until;
        let first = out.len();
        let start_ns = self.start_ns;
        let until_stamp = start_ns.saturating_add(until);
        for (i, v) in self.vehicles.iter_mut().enumerate() {
            if until > 0 {
                out.extend(v.prelude.drain(..));
            }
            let model = &self.models[i];
            if let Some(g) = &mut v.gnss {
                g.produce(model, start_ns, until, out);
            }
            if let Some(a) = &mut v.attitude {
                a.produce(model, start_ns, until, out);
            }
            if let Some(p) = &mut v.pod {
                p.advance(&self.models, until);
                drain_before(&mut p.tracks, until_stamp, out);
                drain_before(&mut p.encoders, until_stamp, out);
            }
        }
        self.sort_batch(out, first);
    }

    /// Sorts `out[first..]` by stamp, equal stamps in generation order (see the module
    /// doc). A batch of a large fleet has thousands of ~100-byte messages from thousands
    /// of sources, nearly random in stamp: sorting (stamp, index) keys and moving each
    /// message twice is ~3× cheaper than sorting the messages themselves. The index
    /// makes every key unique, so an unstable sort gives the stable order.
    fn sort_batch(&mut self, out: &mut Vec<Message>, first: usize) {
        let keys = &mut self.sort_keys;
        keys.clear();
        keys.extend(
            out[first..]
                .iter()
                .enumerate()
                .map(|(i, m)| (m.stamp_ns(), i)),
        );
        if keys.windows(2).all(|w| w[0].0 <= w[1].0) {
            return;
        }
        keys.sort_unstable();
        let slots = &mut self.sort_slots;
        slots.clear();
        slots.extend(out.drain(first..).map(Some));
        out.extend(keys.iter().filter_map(|&(_, i)| slots[i].take()));
    }

    /// Messages produced but not yet yielded (held until their stamp is reached: tracks
    /// and encoder samples of the current tick, camera and mount before the start).
    /// Bounded by the number of vehicles, not by the flight's duration.
    pub fn queued_messages(&self) -> usize {
        self.vehicles
            .iter()
            .map(|v| {
                v.prelude.len()
                    + v.pod
                        .as_ref()
                        .map_or(0, |p| p.tracks.len() + p.encoders.len())
            })
            .sum()
    }

    /// Tracker statistics by vehicle, so far.
    pub fn tracker_stats(&self) -> BTreeMap<String, TrackerStats> {
        self.vehicles
            .iter()
            .filter_map(|v| v.pod.as_ref().map(|p| (v.id.clone(), p.stats().clone())))
            .collect()
    }

    /// Ends the stream: the truth, the recorded frame truth (generation order: vehicle
    /// by vehicle), the tracker statistics and the vehicle models by id.
    pub(crate) fn into_parts(
        self,
    ) -> (
        Truth,
        Vec<FrameTruth>,
        BTreeMap<String, TrackerStats>,
        BTreeMap<String, VehicleModel>,
    ) {
        let stats = self.tracker_stats();
        let mut frames = Vec::new();
        for v in &self.vehicles {
            if let Some(recorded) = v.pod.as_ref().and_then(|p| p.frame_truth.as_ref()) {
                frames.extend_from_slice(recorded);
            }
        }
        let models = self
            .vehicles
            .iter()
            .map(|v| v.id.clone())
            .zip(self.models)
            .collect();
        (self.truth, frames, stats, models)
    }
}

fn drain_before(queue: &mut VecDeque<Message>, until_stamp_ns: u64, out: &mut Vec<Message>) {
    while queue.front().is_some_and(|m| m.stamp_ns() < until_stamp_ns) {
        out.extend(queue.pop_front());
    }
}

pub(crate) fn vid(id: &str) -> Result<VehicleId, SimError> {
    VehicleId::new(id).map_err(|e| SimError::Invalid {
        field: "vehicle.id".into(),
        reason: e.to_string(),
    })
}
