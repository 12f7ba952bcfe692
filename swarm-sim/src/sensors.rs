//! The open-loop sensors of one vehicle, as incremental sources: GNSS fixes and
//! flight-controller attitude, each at its own rate and phase, produced sample by sample
//! up to a requested time so that a stream never holds more than one vehicle's next
//! sample.

use boresight_schemas::{Attitude, Geo, Message, VehicleId};
use nalgebra::Vector3;
use rand_chacha::ChaCha20Rng;

use crate::geodesy::Geodetic;
use crate::kinematics::VehicleModel;
use crate::rotation::to_euler_321;
use crate::scenario::{AttitudeSpec, GnssMode, GnssSpec, YawSource};
use crate::sim::{gauss, rng_for};

/// Nanoseconds per second.
pub(crate) const NS_PER_S: f64 = 1e9;

/// Seconds from the start of a sample offset in ns.
pub(crate) fn secs(offset_ns: u64) -> f64 {
    offset_ns as f64 / NS_PER_S
}

/// Sample offsets (ns from the start) of a stream at `rate_hz` from `phase_s`, up to and
/// including `end_ns`: `phase + round(j · period)`, so rounding never accumulates.
#[derive(Clone, Debug)]
pub(crate) struct Sampler {
    phase_ns: f64,
    period_ns: f64,
    end_ns: u64,
    j: u64,
    next: Option<u64>,
}

impl Sampler {
    pub(crate) fn new(rate_hz: f64, phase_s: f64, end_ns: u64) -> Self {
        let mut s = Self {
            phase_ns: (phase_s * NS_PER_S).round(),
            period_ns: NS_PER_S / rate_hz,
            end_ns,
            j: 0,
            next: None,
        };
        s.next = s.offset(0);
        s
    }

    fn offset(&self, j: u64) -> Option<u64> {
        let offset = self.phase_ns + (j as f64 * self.period_ns).round();
        (offset <= self.end_ns as f64).then_some(offset as u64)
    }

    /// The next sample's offset, `None` once past the end.
    pub(crate) fn peek(&self) -> Option<u64> {
        self.next
    }

    /// The next sample's offset if it is before `until_ns` (and moves past it).
    pub(crate) fn next_before(&mut self, until_ns: u64) -> Option<u64> {
        let offset = self.next.filter(|o| *o < until_ns)?;
        self.j += 1;
        self.next = self.offset(self.j);
        Some(offset)
    }
}

/// A GNSS receiver (or a surveyed point's broadcast).
pub(crate) struct GnssSource {
    id: VehicleId,
    sampler: Sampler,
    rng: ChaCha20Rng,
    sigma_m: f64,
    tau_s: f64,
    white_sigma_m: f64,
    /// Reported 1σ per horizontal axis (`h_acc_m`) and vertically (`v_acc_m`), m.
    accuracy_m: f64,
    v_accuracy_m: f64,
    /// Down-axis error over a horizontal axis's.
    vertical_scale: f64,
    /// First-order Gauss–Markov error per NED axis.
    correlated: Vector3<f64>,
    last_t_s: f64,
    /// The one fix of a surveyed point.
    surveyed: Option<Geodetic>,
    /// Broadcast displacement (NED, m) and the offset from the start (ns) it begins at.
    spoof: Option<(Vector3<f64>, u64)>,
}

impl GnssSource {
    pub(crate) fn new(
        gnss: &GnssSpec,
        model: &VehicleModel,
        id: &VehicleId,
        seed: u64,
        end_ns: u64,
    ) -> Self {
        let mut rng = rng_for(seed, id.as_str(), "gnss");
        // Started in its stationary distribution.
        let scale = Vector3::new(1.0, 1.0, gnss.vertical_scale);
        let correlated = Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng))
            .component_mul(&scale)
            * gnss.sigma_m;
        let surveyed = match gnss.mode {
            GnssMode::Surveyed => Some(offset_geodetic(&model.geodetic(0.0), &correlated)),
            GnssMode::Moving => None,
        };
        Self {
            id: id.clone(),
            sampler: Sampler::new(gnss.rate_hz, gnss.phase_s, end_ns),
            rng,
            sigma_m: gnss.sigma_m,
            tau_s: gnss.tau_s,
            white_sigma_m: gnss.white_sigma_m,
            accuracy_m: gnss.sigma_m.hypot(gnss.white_sigma_m),
            v_accuracy_m: gnss.sigma_m.hypot(gnss.white_sigma_m) * gnss.vertical_scale,
            vertical_scale: gnss.vertical_scale,
            correlated,
            last_t_s: 0.0,
            surveyed,
            // Scenario offsets are local north, east, up; the fix error is NED.
            spoof: gnss.spoof.as_ref().map(|s| {
                (
                    Vector3::new(s.offset_m[0], s.offset_m[1], -s.offset_m[2]),
                    (s.from_s * NS_PER_S).round() as u64,
                )
            }),
        }
    }

    /// Whether every fix has been produced.
    pub(crate) fn is_done(&self) -> bool {
        self.sampler.peek().is_none()
    }

    /// Appends every fix with offset < `until_ns`.
    pub(crate) fn produce(
        &mut self,
        model: &VehicleModel,
        start_ns: u64,
        until_ns: u64,
        out: &mut Vec<Message>,
    ) {
        while let Some(offset) = self.sampler.next_before(until_ns) {
            let t = crate::sensors::secs(offset);
            let (mut fix, vel) = match self.surveyed {
                Some(p) => (p, None),
                None => {
                    let rng = &mut self.rng;
                    let phi = (-(t - self.last_t_s).max(0.0) / self.tau_s).exp();
                    let drive = self.sigma_m * (1.0 - phi * phi).sqrt();
                    let scale = Vector3::new(1.0, 1.0, self.vertical_scale);
                    self.correlated = self.correlated * phi
                        + Vector3::new(gauss(rng), gauss(rng), gauss(rng)).component_mul(&scale)
                            * drive;
                    self.last_t_s = t;
                    let white = Vector3::new(gauss(rng), gauss(rng), gauss(rng))
                        .component_mul(&scale)
                        * self.white_sigma_m;
                    let state = model.state(t);
                    (
                        offset_geodetic(&state.geodetic, &(self.correlated + white)),
                        Some(state.vel_ned_mps),
                    )
                }
            };
            if let Some((offset_ned_m, from_ns)) = &self.spoof
                && offset >= *from_ns
            {
                fix = offset_geodetic(&fix, offset_ned_m);
            }
            out.push(Message::Geo(Geo {
                vehicle: self.id.clone(),
                stamp_ns: start_ns + offset,
                lat_deg: fix.lat_rad.to_degrees(),
                lon_deg: fix.lon_rad.to_degrees(),
                alt_m: fix.height_m,
                vel_ned_mps: vel.map(|v| [v.x, v.y, v.z]),
                h_acc_m: Some(self.accuracy_m),
                v_acc_m: Some(self.v_accuracy_m),
            }));
        }
    }
}

/// A geodetic point displaced by a NED error (exact, through ECEF).
fn offset_geodetic(p: &Geodetic, error_ned_m: &Vector3<f64>) -> Geodetic {
    if error_ned_m.norm() == 0.0 {
        return *p;
    }
    let ned_from_ecef = crate::geodesy::ned_from_ecef(p.lat_rad, p.lon_rad);
    Geodetic::from_ecef(&(p.to_ecef() + ned_from_ecef.transpose() * error_ned_m))
}

/// The flight controller's attitude output.
pub(crate) struct AttitudeSource {
    id: VehicleId,
    sampler: Sampler,
    rng: ChaCha20Rng,
    noise_rad: f64,
    bias_rad: [f64; 3],
    yaw_source: YawSource,
    delay_s: f64,
}

impl AttitudeSource {
    pub(crate) fn new(att: &AttitudeSpec, id: &VehicleId, seed: u64, end_ns: u64) -> Self {
        Self {
            id: id.clone(),
            sampler: Sampler::new(att.rate_hz, att.phase_s, end_ns),
            rng: rng_for(seed, id.as_str(), "attitude"),
            noise_rad: att.noise_deg.to_radians(),
            bias_rad: att.bias_deg.map(f64::to_radians),
            yaw_source: att.yaw_source,
            delay_s: att.delay_s,
        }
    }

    /// Whether every sample has been produced.
    pub(crate) fn is_done(&self) -> bool {
        self.sampler.peek().is_none()
    }

    /// Appends every sample with offset < `until_ns`.
    pub(crate) fn produce(
        &mut self,
        model: &VehicleModel,
        start_ns: u64,
        until_ns: u64,
        out: &mut Vec<Message>,
    ) {
        let bias = self.bias_rad;
        while let Some(offset) = self.sampler.next_before(until_ns) {
            let t = (secs(offset) - self.delay_s).max(0.0);
            // The velocity costs two more positions: only a course-reporting autopilot
            // needs it.
            let (body_from_ned, vel_ned_mps) = match self.yaw_source {
                YawSource::Heading => (model.pose(t).body_from_ned, None),
                YawSource::Course => {
                    let state = model.state(t);
                    (state.body_from_ned, Some(state.vel_ned_mps))
                }
            };
            let [mut yaw, pitch, roll] = to_euler_321(&body_from_ned);
            if let Some(v) = vel_ned_mps.filter(|v| v.xy().norm() > 1.0) {
                yaw = v.y.atan2(v.x);
            }
            let mut angles = [yaw + bias[0], pitch + bias[1], roll + bias[2]];
            if self.noise_rad > 0.0 {
                for a in &mut angles {
                    *a += self.noise_rad * gauss(&mut self.rng);
                }
            }
            out.push(Message::Attitude(Attitude {
                vehicle: self.id.clone(),
                stamp_ns: start_ns + offset,
                yaw_rad: crate::rotation::wrap_pi(angles[0]),
                pitch_rad: angles[1],
                roll_rad: angles[2],
            }));
        }
    }
}
