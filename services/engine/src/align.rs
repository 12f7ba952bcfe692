//! Stream alignment: every stream interpolated to a camera frame's exposure time.
//!
//! Streams arrive at their own rates and in any order. Attitude is slerped, gimbal angles
//! are interpolated after unwrapping, positions linearly; a moving target may be
//! extrapolated with its velocity up to a limit; a static target (one fix, re-announced)
//! holds. A frame that its streams do not bracket, or bracket with too long a gap, is
//! rejected with a [`RejectReason`] so the caller can count it.

use std::collections::{BTreeMap, VecDeque};

use boresight_schemas::fate::{FrameReject, SampleCounts, SampleReject};
use boresight_schemas::{Geo, Message, Track, VehicleId};
use nalgebra::{Rotation3, UnitQuaternion, Vector3};

use crate::camera::CameraModel;
use crate::geodesy::Geodetic;
use crate::observation::{FrameInputs, FrameMotion, ObservationError};
use crate::rotation::{from_euler_321, wrap_pi};

/// Limits of the alignment, with documented defaults.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SyncConfig {
    /// Longest accepted gap between the attitude samples around a frame, s (default 0.1;
    /// attitude typically comes at 50 Hz).
    pub max_attitude_gap_s: f64,
    /// Longest accepted gap between gimbal samples, s (default 0.1; typically 100 Hz).
    pub max_gimbal_gap_s: f64,
    /// Longest accepted gap between the vehicle's own fixes, s (default 0.5; GNSS at 5 Hz).
    pub max_own_geo_gap_s: f64,
    /// Longest accepted gap between a moving target's fixes, s (default 2.5; 1–10 Hz).
    pub max_target_geo_gap_s: f64,
    /// How far past its last fix a moving target with a velocity may be extrapolated, s
    /// (default 0.5).
    pub max_target_extrapolation_s: f64,
    /// Per-axis 1σ position error assumed for a fix without `h_acc_m`/`v_acc_m`, metres
    /// (default 1.0).
    pub default_position_sigma_m: f64,
    /// A fix stamped further than this from the frames is rejected, s (default 30):
    /// offline, from the span of the vehicle's tracks; live, from the newest sample of the
    /// vehicle's attitude and gimbal streams. One fix stamped days ahead would otherwise
    /// bracket every later frame with a gap too long, and every frame until a
    /// restart would be `target_geo_gap`.
    pub max_geo_stamp_skew_s: f64,
    /// A fix implying a speed above this from the stream's previous accepted fix is
    /// rejected, m/s (default 300), beyond [`GEO_JUMP_TOLERANCE_M`] of position noise.
    /// After [`GEO_REANCHOR_REJECTS`] such rejections in a row the next fix is taken as the
    /// new anchor (the old one was the wrong one, or the target did move).
    pub max_geo_speed_mps: f64,
}

/// Half the baseline over which the attitude's and the gimbal's rates are taken
/// ([`OwnMotion`]), ns: 50 ms. One pair of samples 10–20 ms apart differences their noise
/// into a rate as large as a straight leg's (0.02° of attitude noise over 20 ms is 1.4°/s),
/// and shares it with the frame's own angles, which biases a fit of the rates toward zero;
/// over 100 ms the noise is a fifth of that and mostly other samples', and a 2 Hz gimbal
/// motion keeps 94 % of its rate. Where the baseline is not bracketed (a gap, the ends of
/// the log), the rate is zero: the frame then carries no time-offset information.
pub const RATE_HALF_BASELINE_NS: u64 = 50_000_000;

/// Position noise allowed on top of [`SyncConfig::max_geo_speed_mps`] times the time
/// between two fixes, m.
pub const GEO_JUMP_TOLERANCE_M: f64 = 10.0;
/// Consecutive speed rejections after which a geo stream re-anchors on the next fix.
pub const GEO_REANCHOR_REJECTS: u32 = 5;

/// A target's stream is in conflict at a frame when, within this many seconds either side,
/// it has both accepted fixes and at least [`TARGET_CONFLICT_JUMPS`] fixes rejected as
/// implausible jumps: two tracks interleaved. Whichever came first would otherwise be
/// believed and the other rejected, so a forger who speaks first would win.
pub const TARGET_CONFLICT_WINDOW_S: f64 = 5.0;
/// Jump rejections within the window that make a conflict (a single bad fix is not one).
pub const TARGET_CONFLICT_JUMPS: usize = 3;
/// Jump rejections a stream remembers for the conflict test (bounded memory).
const JUMP_MEMORY: usize = 256;

impl Default for SyncConfig {
    fn default() -> Self {
        Self {
            max_attitude_gap_s: 0.1,
            max_gimbal_gap_s: 0.1,
            max_own_geo_gap_s: 0.5,
            max_target_geo_gap_s: 2.5,
            max_target_extrapolation_s: 0.5,
            default_position_sigma_m: 1.0,
            max_geo_stamp_skew_s: 30.0,
            max_geo_speed_mps: 300.0,
        }
    }
}

pub use boresight_schemas::fate::Stream;

/// Why a frame gave no observation.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum RejectReason {
    /// The stream has no sample on one side of the frame.
    #[error("{} does not bracket the frame", .0.key())]
    NotBracketed(Stream),
    /// The samples around the frame are further apart than the limit.
    #[error("{} gap around the frame exceeds the limit", .0.key())]
    GapTooLong(Stream),
    /// No `geo` message names the tracked target.
    #[error("the tracked target has never sent a fix")]
    UnknownTarget,
    /// The aligned frame does not make an observation.
    #[error(transparent)]
    Observation(#[from] ObservationError),
    /// The residual is too large for the rest of the data (a wrong-object lock).
    #[error("residual too large for the rest of the data (outlier)")]
    Outlier,
    /// The frame's target is a suspect: its broadcast positions disagree with what the
    /// pod sees ([`crate::suspect`]).
    #[error("the target's broadcast positions disagree with the pod (suspect target)")]
    SuspectTarget,
    /// The target's fixes around the frame come from two tracks that cannot both be it
    /// (two sources for one target that disagree, a receiver jumping back and forth):
    /// neither is believed.
    #[error("two sources for the target disagree around the frame (target conflict)")]
    TargetConflict,
}

impl RejectReason {
    /// The reason in the shared vocabulary ([`FrameReject`]), under which it is counted.
    pub fn fate(&self) -> FrameReject {
        match self {
            Self::NotBracketed(s) => FrameReject::NotBracketed(*s),
            Self::GapTooLong(s) => FrameReject::GapTooLong(*s),
            Self::UnknownTarget => FrameReject::UnknownTarget,
            Self::Observation(ObservationError::PixelOutsideImage(_)) => {
                FrameReject::PixelOutsideImage
            }
            Self::Observation(ObservationError::TooClose(_)) => FrameReject::TooClose,
            Self::Outlier => FrameReject::Outlier,
            Self::SuspectTarget => FrameReject::SuspectTarget,
            Self::TargetConflict => FrameReject::TargetConflict,
        }
    }
}

/// A sample and its stamp.
type Sample<'a, T> = Option<&'a (u64, T)>;

/// Samples of one stream, kept sorted by stamp (sorted lazily: logs may be in any order).
/// A deque: online use drops the oldest samples after nearly every frame, and a vector
/// would move the whole history each time.
#[derive(Clone, Debug)]
struct TimeSeries<T> {
    samples: VecDeque<(u64, T)>,
    sorted: bool,
    /// Samples dropped because others shared their stamp with a different value.
    conflicting: u64,
    /// The stamp of the newest conflict, so that a late third sample is dropped too.
    conflicted_ns: Option<u64>,
}

impl<T> Default for TimeSeries<T> {
    fn default() -> Self {
        Self {
            samples: VecDeque::new(),
            sorted: true,
            conflicting: 0,
            conflicted_ns: None,
        }
    }
}

impl<T: PartialEq> TimeSeries<T> {
    fn push(&mut self, stamp_ns: u64, value: T) {
        if self.conflicted_ns == Some(stamp_ns) {
            self.conflicting += 1;
            return;
        }
        // Equal stamps too: sorting is where same-stamp samples are judged.
        if self.samples.back().is_some_and(|(t, _)| *t >= stamp_ns) {
            self.sorted = false;
        }
        self.samples.push_back((stamp_ns, value));
    }

    /// Sorts by stamp; samples that share a stamp are kept once if they agree and dropped
    /// all if they do not (which of two producers is right, the data cannot say).
    fn sort(&mut self) {
        if self.sorted {
            return;
        }
        self.samples.make_contiguous().sort_by_key(|(t, _)| *t);
        self.sorted = true;
        let mut kept: VecDeque<(u64, T)> = VecDeque::with_capacity(self.samples.len());
        let mut dropped_ns: Option<u64> = None;
        for (t, v) in std::mem::take(&mut self.samples) {
            if dropped_ns == Some(t) {
                self.conflicting += 1;
                continue;
            }
            match kept.back() {
                Some((tk, vk)) if *tk == t => {
                    if *vk != v {
                        kept.pop_back();
                        self.conflicting += 2;
                        dropped_ns = Some(t);
                        self.conflicted_ns = Some(t);
                    }
                    // An identical repeat (a re-sent message) is harmless: kept once.
                }
                _ => kept.push_back((t, v)),
            }
        }
        self.samples = kept;
    }

    /// The last sample at or before `t` and the first at or after it.
    fn around(&self, t: u64) -> (Sample<'_, T>, Sample<'_, T>) {
        let after = self.samples.partition_point(|(s, _)| *s < t);
        // The samples stamped `t` follow `after` (one at most: `sort` keeps one per
        // stamp), which is what a second search for `<= t` finds.
        let mut before = after;
        while self.samples.get(before).is_some_and(|(s, _)| *s == t) {
            before += 1;
        }
        (
            before.checked_sub(1).and_then(|i| self.samples.get(i)),
            self.samples.get(after),
        )
    }

    /// The last sample strictly before `t`.
    fn before(&self, t: u64) -> Option<&(u64, T)> {
        let at = self.samples.partition_point(|(s, _)| *s < t);
        at.checked_sub(1).and_then(|i| self.samples.get(i))
    }

    /// The last sample at or before `t`.
    fn latest_at(&self, t: u64) -> Option<&(u64, T)> {
        self.around(t).0
    }

    /// Bracketing pair, interpolation fraction and the pair's gap in seconds, within
    /// `max_gap_ns`.
    fn bracket(
        &self,
        t: u64,
        max_gap_ns: u64,
        stream: Stream,
    ) -> Result<(&T, &T, f64, f64), RejectReason> {
        match self.around(t) {
            (Some((t0, a)), Some((t1, b))) => {
                let gap = t1 - t0;
                if gap > max_gap_ns {
                    return Err(RejectReason::GapTooLong(stream));
                }
                let alpha = if gap == 0 {
                    0.0
                } else {
                    (t - t0) as f64 / gap as f64
                };
                Ok((a, b, alpha, gap as f64 * 1e-9))
            }
            _ => Err(RejectReason::NotBracketed(stream)),
        }
    }

    fn len(&self) -> usize {
        self.samples.len()
    }

    fn newest(&self) -> Option<u64> {
        self.samples
            .iter()
            .map(|(t, _)| *t)
            .next_back()
            .map(|last| {
                if self.sorted {
                    last
                } else {
                    self.samples.iter().map(|(t, _)| *t).max().unwrap_or(last)
                }
            })
    }

    /// Drops samples older than `t`, keeping the last one before it (it still brackets).
    fn prune_before(&mut self, t: u64) {
        self.sort();
        let keep_from = self
            .samples
            .partition_point(|(s, _)| *s < t)
            .saturating_sub(1);
        self.samples.drain(..keep_from);
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct GeoSample {
    position: Geodetic,
    vel_ned_mps: Option<Vector3<f64>>,
    sigma_m: Option<f64>,
}

impl GeoSample {
    fn from_message(g: &Geo) -> Self {
        let sigma_m = match (g.h_acc_m, g.v_acc_m) {
            (Some(h), Some(v)) => Some(((h * h + v * v) / 2.0).sqrt()),
            (Some(a), None) | (None, Some(a)) => Some(a),
            (None, None) => None,
        };
        Self {
            position: Geodetic::from_degrees(g.lat_deg, g.lon_deg, g.alt_m),
            vel_ned_mps: g.vel_ned_mps.map(Vector3::from),
            sigma_m,
        }
    }
}

/// The geo stream of one vehicle or target.
#[derive(Clone, Debug, Default)]
struct GeoStream {
    series: TimeSeries<GeoSample>,
    /// Still true while every fix is the same point: a surveyed, re-announced position.
    is_static: bool,
    /// The newest accepted fix, the reference of the speed test.
    anchor: Option<(u64, Geodetic)>,
    /// Speed rejections in a row since the anchor.
    jumps_in_a_row: u32,
    /// Stamps of the latest speed rejections, oldest first (at most [`JUMP_MEMORY`]).
    jump_stamps_ns: std::collections::VecDeque<u64>,
}

impl GeoStream {
    /// Whether a fix at `stamp_ns` is implausibly far from the anchor (and, if not or if
    /// the stream re-anchors, makes it the anchor). Out-of-order fixes (older than the
    /// anchor) are not judged.
    fn jumps(&mut self, stamp_ns: u64, sample: &GeoSample, max_speed_mps: f64) -> bool {
        if let Some((t0, p0)) = self.anchor {
            if stamp_ns < t0 {
                return false;
            }
            let dt_s = (stamp_ns - t0) as f64 * 1e-9;
            let distance_m = p0
                .ned_to(&sample.position, crate::geodesy::GeodesyModel::Wgs84)
                .norm();
            // A position that is not a number is no plausible fix either.
            let plausible = distance_m <= max_speed_mps * dt_s + GEO_JUMP_TOLERANCE_M;
            let jump = !plausible;
            if jump {
                if self.jump_stamps_ns.len() == JUMP_MEMORY {
                    self.jump_stamps_ns.pop_front();
                }
                self.jump_stamps_ns.push_back(stamp_ns);
            }
            if jump && self.jumps_in_a_row < GEO_REANCHOR_REJECTS {
                self.jumps_in_a_row += 1;
                return true;
            }
        }
        self.anchor = Some((stamp_ns, sample.position));
        self.jumps_in_a_row = 0;
        false
    }

    /// Whether fixes within `window_ns` of `t` are both accepted and rejected as jumps
    /// ([`TARGET_CONFLICT_WINDOW_S`]).
    fn in_conflict(&self, t: u64, window_ns: u64) -> bool {
        let near = |s: u64| s.abs_diff(t) <= window_ns;
        let jumps = self.jump_stamps_ns.iter().filter(|&&s| near(s)).count();
        // The series is sorted (align sorts first): the first fix not before the window.
        let first = self
            .series
            .samples
            .partition_point(|(s, _)| s.saturating_add(window_ns) < t);
        jumps >= TARGET_CONFLICT_JUMPS
            && self
                .series
                .samples
                .get(first)
                .is_some_and(|(s, _)| near(*s))
    }

    fn push(&mut self, stamp_ns: u64, sample: GeoSample) {
        self.is_static = match self.series.samples.front() {
            None => true,
            Some((_, first)) => self.is_static && same_point(&first.position, &sample.position),
        };
        self.series.push(stamp_ns, sample);
    }
}

fn same_point(a: &Geodetic, b: &Geodetic) -> bool {
    // 1e-10 rad is 0.6 mm on the ground.
    (a.lat_rad - b.lat_rad).abs() < 1e-10
        && wrap_pi(a.lon_rad - b.lon_rad).abs() < 1e-10
        && (a.alt_m - b.alt_m).abs() < 1e-3
}

fn lerp_geodetic(a: &Geodetic, b: &Geodetic, alpha: f64) -> Geodetic {
    Geodetic {
        lat_rad: a.lat_rad + alpha * (b.lat_rad - a.lat_rad),
        lon_rad: wrap_pi(a.lon_rad + alpha * wrap_pi(b.lon_rad - a.lon_rad)),
        alt_m: a.alt_m + alpha * (b.alt_m - a.alt_m),
    }
}

/// The rotation vector of a small rotation, from its quaternion: `2·q_xyz` (sign of `w`
/// positive), exact to the cube of the angle.
fn small_angle_of_quaternion(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let v = q.as_ref().imag() * 2.0;
    if q.w < 0.0 { -v } else { v }
}

/// The rotation vector of a small rotation, from its matrix: the skew part's vector
/// (`sin θ` along the axis), exact to the cube of the angle.
fn small_angle_of_matrix(r: &Rotation3<f64>) -> Vector3<f64> {
    let m = r.matrix();
    Vector3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    ) / 2.0
}

/// The velocity of a geo stream at `t` from the pair `w0`, `w1` that brackets it, `gap_s`
/// apart: on a frame stamped exactly at a fix (`w0` = `w1`), the piece that ends there,
/// which both the batch and the streaming pass have by then.
fn geo_velocity_mps(
    series: &TimeSeries<GeoSample>,
    w0: &GeoSample,
    w1: &GeoSample,
    gap_s: f64,
    t: u64,
) -> Vector3<f64> {
    if gap_s > 0.0 {
        return ned_velocity_mps(&w0.position, &w1.position, gap_s);
    }
    match series.before(t) {
        Some((t_prev, prev)) => ned_velocity_mps(
            &prev.position,
            &w0.position,
            t.saturating_sub(*t_prev) as f64 * 1e-9,
        ),
        None => Vector3::zeros(),
    }
}

/// The mean NED velocity from fix `a` to fix `b`, `gap_s` apart, m/s (zero for no gap).
/// Local metres per radian on the WGS-84 ellipsoid at `a`: a rate only, for the
/// time-offset linearisation, where a part in 10⁴ does not matter.
fn ned_velocity_mps(a: &Geodetic, b: &Geodetic, gap_s: f64) -> Vector3<f64> {
    if gap_s <= 0.0 {
        return Vector3::zeros();
    }
    const A_M: f64 = 6_378_137.0;
    const E2: f64 = 6.694_379_990_14e-3;
    let s = a.lat_rad.sin();
    let w2 = 1.0 - E2 * s * s;
    let prime_vertical_m = A_M / w2.sqrt() + a.alt_m;
    let meridian_m = A_M * (1.0 - E2) / (w2 * w2.sqrt()) + a.alt_m;
    Vector3::new(
        (b.lat_rad - a.lat_rad) * meridian_m,
        wrap_pi(b.lon_rad - a.lon_rad) * prime_vertical_m * a.lat_rad.cos(),
        -(b.alt_m - a.alt_m),
    ) / gap_s
}

fn seconds_to_ns(s: f64) -> u64 {
    // Saturating float-to-int cast: negative or NaN limits become 0 (reject everything).
    (s * 1e9) as u64
}

/// The vehicle's own streams at one instant ([`Aligner::own_at`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OwnInputs {
    /// The instant, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// Vehicle attitude `R_body_ned`.
    pub body_from_ned: UnitQuaternion<f64>,
    /// Gimbal encoder rotation `R_cam_pod`.
    pub cam_from_pod: Rotation3<f64>,
    /// The vehicle's GNSS antenna.
    pub own: Geodetic,
    /// Camera intrinsics in force.
    pub camera: CameraModel,
    /// Pod centre relative to the antenna, body axes, metres.
    pub lever_arm_body_m: Vector3<f64>,
    /// 1σ position error per axis of the vehicle's fix, metres.
    pub own_position_sigma_m: f64,
    /// How the vehicle's streams change at the instant (the slopes of the interpolation).
    pub motion: OwnMotion,
}

/// The rates of a vehicle's own streams at an instant: the slopes of the pieces the
/// alignment interpolates on, which is what moving the instant a little changes. What
/// the time-offset estimate ([`crate::time_offset`]) linearises with.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OwnMotion {
    /// Rotation rate of the gimbal's `R_cam_pod`, as a rotation vector per second applied
    /// on the right (`R(t + h) ≈ R(t)·exp([ω h]×)`, ω in pod axes).
    pub cam_from_pod_rate_rad_s: Vector3<f64>,
    /// Rotation rate of `R_body_ned`, as a rotation vector per second applied on the left
    /// (`R(t + h) ≈ exp([ω h]×)·R(t)`): the body's angular velocity against NED, in body
    /// axes, with the opposite sign.
    pub body_from_ned_rate_rad_s: Vector3<f64>,
    /// Velocity of the vehicle's antenna, NED, m/s.
    pub own_velocity_ned_mps: Vector3<f64>,
    /// The gimbal rate over the baseline's second half minus over its first, rad/s: noise,
    /// mostly (see [`crate::observation::FrameMotion`]).
    pub cam_from_pod_rate_split_rad_s: Vector3<f64>,
    /// The same of the attitude rate, rad/s.
    pub body_from_ned_rate_split_rad_s: Vector3<f64>,
}

/// The streams one vehicle's calibration needs: its own attitude, gimbal, camera, mount
/// and geo, and the geo of every vehicle it might track.
#[derive(Clone, Debug)]
pub struct Aligner {
    vehicle: VehicleId,
    config: SyncConfig,
    camera: TimeSeries<CameraModel>,
    mount: TimeSeries<Vector3<f64>>,
    attitude: TimeSeries<UnitQuaternion<f64>>,
    gimbal: TimeSeries<[f64; 3]>,
    geo: BTreeMap<VehicleId, GeoStream>,
    /// How much later the attitude stream's stamps are than the attitude they show, ns
    /// (0: on time; set by the time-offset diagnosis, [`crate::diagnose`]).
    attitude_late_ns: i64,
    /// How much later the gimbal stream's stamps are than the angles they show, ns (0: on
    /// time; set by the time-offset estimate, [`crate::time_offset`]).
    gimbal_late_ns: i64,
    /// Offline: the span of the vehicle's frames, against which fix stamps are judged
    /// (live: the newest attitude/gimbal sample).
    frames_span_ns: Option<(u64, u64)>,
    /// Fixes left out, by reason (same-stamp conflicts are counted by each series).
    rejected_geo: SampleCounts,
}

impl Aligner {
    /// An empty aligner for `vehicle`.
    pub fn new(vehicle: VehicleId, config: SyncConfig) -> Self {
        Self {
            vehicle,
            config,
            camera: TimeSeries::default(),
            mount: TimeSeries::default(),
            attitude: TimeSeries::default(),
            gimbal: TimeSeries::default(),
            geo: BTreeMap::new(),
            attitude_late_ns: 0,
            gimbal_late_ns: 0,
            frames_span_ns: None,
            rejected_geo: BTreeMap::new(),
        }
    }

    /// Judges fix stamps against the span of the frames, `[first, last]` ns (offline,
    /// where messages may come in any order); without it, against the newest attitude and
    /// gimbal samples (live).
    pub fn set_frames_span_ns(&mut self, first_ns: u64, last_ns: u64) {
        self.frames_span_ns = Some((first_ns.min(last_ns), first_ns.max(last_ns)));
    }

    /// Stream samples left out so far, by reason.
    pub fn rejected_samples(&self) -> SampleCounts {
        let mut out = self.rejected_geo.clone();
        let mut add = |stream: Stream, n: u64| {
            if n > 0 {
                *out.entry(SampleReject::ConflictingStamp(stream))
                    .or_default() += n;
            }
        };
        add(Stream::Camera, self.camera.conflicting);
        add(Stream::Attitude, self.attitude.conflicting);
        add(Stream::Gimbal, self.gimbal.conflicting);
        for (vehicle, g) in &self.geo {
            let stream = if vehicle == &self.vehicle {
                Stream::OwnGeo
            } else {
                Stream::TargetGeo
            };
            add(stream, g.series.conflicting);
        }
        out
    }

    /// Whether a fix stamped `stamp_ns` is far from the frames (see
    /// [`SyncConfig::max_geo_stamp_skew_s`]); `false` when there is nothing to judge by.
    fn stamp_implausible(&self, stamp_ns: u64) -> bool {
        let skew_ns = seconds_to_ns(self.config.max_geo_stamp_skew_s);
        let (first, last) = match self.frames_span_ns {
            Some(span) => span,
            None => match [self.attitude.newest(), self.gimbal.newest()]
                .into_iter()
                .flatten()
                .max()
            {
                Some(now) => (now, now),
                None => return false,
            },
        };
        stamp_ns > last.saturating_add(skew_ns) || stamp_ns.saturating_add(skew_ns) < first
    }

    /// Reads the attitude stream as if its stamps were `late_ns` later than the attitude
    /// they show (a flight controller stamping its output on arrival): the attitude of a
    /// frame at `t` is the stream's at `t + late_ns`.
    pub fn set_attitude_late_ns(&mut self, late_ns: i64) {
        self.attitude_late_ns = late_ns;
    }

    /// Reads the gimbal stream as if its stamps were `late_ns` later than the angles they
    /// show (encoders that reach the companion computer over another bus): the gimbal
    /// angles of a frame at `t` are the stream's at `t + late_ns`.
    pub fn set_gimbal_late_ns(&mut self, late_ns: i64) {
        self.gimbal_late_ns = late_ns;
    }

    /// The vehicle being calibrated.
    pub fn vehicle(&self) -> &VehicleId {
        &self.vehicle
    }

    /// Takes in one message. Tracks are not stored (align them with [`Aligner::align`]);
    /// other vehicles' messages other than `geo` are ignored. Returns whether it was kept.
    pub fn push(&mut self, message: &Message) -> bool {
        if let Message::Geo(g) = message {
            if self.stamp_implausible(g.stamp_ns) {
                *self
                    .rejected_geo
                    .entry(SampleReject::GeoStampImplausible)
                    .or_default() += 1;
                return false;
            }
            let sample = GeoSample::from_message(g);
            // Looked up before inserting: cloning the id for `entry` would allocate on
            // every fix.
            if !self.geo.contains_key(&g.vehicle) {
                self.geo.insert(g.vehicle.clone(), GeoStream::default());
            }
            let Some(stream) = self.geo.get_mut(&g.vehicle) else {
                return false;
            };
            if stream.jumps(g.stamp_ns, &sample, self.config.max_geo_speed_mps) {
                *self
                    .rejected_geo
                    .entry(SampleReject::GeoJumpImplausible)
                    .or_default() += 1;
                return false;
            }
            stream.push(g.stamp_ns, sample);
            return true;
        }
        if message.vehicle() != &self.vehicle {
            return false;
        }
        match message {
            Message::Camera(c) => self.camera.push(c.stamp_ns, CameraModel::from(c)),
            Message::Mount(m) => self.mount.push(m.stamp_ns, Vector3::from(m.lever_arm_m)),
            Message::Attitude(a) => self.attitude.push(
                a.stamp_ns,
                UnitQuaternion::from_rotation_matrix(&from_euler_321(
                    a.yaw_rad,
                    a.pitch_rad,
                    a.roll_rad,
                )),
            ),
            Message::Gimbal(g) => self
                .gimbal
                .push(g.stamp_ns, [g.yaw_rad, g.pitch_rad, g.roll_rad]),
            Message::Geo(_) | Message::Track(_) => return false,
        }
        true
    }

    fn sort(&mut self) {
        self.camera.sort();
        self.mount.sort();
        self.attitude.sort();
        self.gimbal.sort();
        for stream in self.geo.values_mut() {
            stream.series.sort();
        }
    }

    /// Number of samples held (all streams), for memory accounting.
    pub fn len(&self) -> usize {
        self.camera.len()
            + self.mount.len()
            + self.attitude.len()
            + self.gimbal.len()
            + self.geo.values().map(|g| g.series.len()).sum::<usize>()
    }

    /// Whether nothing is held.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Interpolates every stream to the track's exposure time.
    pub fn align(&mut self, track: &Track) -> Result<FrameInputs, RejectReason> {
        let own = self.own_at(track.stamp_ns)?;
        self.align_target(&own, track)
    }

    /// The second half of [`Aligner::align`]: the target's position at the frame, given
    /// the vehicle's own streams there (the streaming calibration resolves the two halves
    /// at different times, [`crate::streaming`]).
    pub(crate) fn align_target(
        &mut self,
        own: &OwnInputs,
        track: &Track,
    ) -> Result<FrameInputs, RejectReason> {
        if let Some(stream) = self.geo.get_mut(&track.target) {
            stream.series.sort();
        }
        let cfg = &self.config;
        let target_stream = self
            .geo
            .get(&track.target)
            .ok_or(RejectReason::UnknownTarget)?;
        if target_stream.in_conflict(own.stamp_ns, seconds_to_ns(TARGET_CONFLICT_WINDOW_S)) {
            return Err(RejectReason::TargetConflict);
        }
        let (target, target_sigma, target_velocity) = target_at(target_stream, own.stamp_ns, cfg)?;
        Ok(FrameInputs {
            stamp_ns: own.stamp_ns,
            body_from_ned: own.body_from_ned,
            cam_from_pod: own.cam_from_pod,
            own: own.own,
            target,
            pixel: track.pixel,
            camera: own.camera,
            lever_arm_body_m: own.lever_arm_body_m,
            own_position_sigma_m: own.own_position_sigma_m,
            target_position_sigma_m: target_sigma.unwrap_or(cfg.default_position_sigma_m),
            motion: FrameMotion {
                cam_from_pod_rate_rad_s: own.motion.cam_from_pod_rate_rad_s,
                body_from_ned_rate_rad_s: own.motion.body_from_ned_rate_rad_s,
                cam_from_pod_rate_split_rad_s: own.motion.cam_from_pod_rate_split_rad_s,
                body_from_ned_rate_split_rad_s: own.motion.body_from_ned_rate_split_rad_s,
                relative_velocity_ned_mps: target_velocity - own.motion.own_velocity_ned_mps,
            },
        })
    }

    /// The vehicle's own streams interpolated to `t`: all a frame needs but the target
    /// (a geolocation, which is how the target is found).
    pub fn own_at(&mut self, t: u64) -> Result<OwnInputs, RejectReason> {
        self.sort();
        let cfg = &self.config;
        let camera = self
            .camera
            .latest_at(t)
            .map(|(_, c)| *c)
            .ok_or(RejectReason::NotBracketed(Stream::Camera))?;
        let lever_arm_body_m = self.mount.latest_at(t).map(|(_, m)| *m).unwrap_or_default();

        let attitude_t = t.saturating_add_signed(self.attitude_late_ns);
        let attitude_gap_ns = seconds_to_ns(cfg.max_attitude_gap_s);
        let attitude_bracket =
            |at: u64| self.attitude.bracket(at, attitude_gap_ns, Stream::Attitude);
        let body_from_ned = attitude_bracket(attitude_t).map(|(q0, q1, a, _)| q0.slerp(q1, a))?;
        let h = RATE_HALF_BASELINE_NS;
        let h_s = h as f64 * 1e-9;
        // R(t + h)·R(t)⁻¹ = exp([h·ω_after]×), R(t)·R(t − h)⁻¹ = exp([h·ω_before]×): the
        // rate on the left is their mean (R(t)'s own noise cancels from it to first
        // order); their difference measures the rates' noise. The ends of the baseline
        // only feed a rate: normalised linear interpolation and the rotation's small-angle
        // vector (a part in 10⁵ at a few degrees), not slerp and its logarithm's trigonometry,
        // a tenth of an offline pass's time.
        let (body_from_ned_rate_rad_s, body_from_ned_rate_split_rad_s) = match (
            attitude_bracket(attitude_t.saturating_sub(h)),
            attitude_bracket(attitude_t.saturating_add(h)),
        ) {
            (Ok((b0, b1, ba, _)), Ok((a0, a1, aa, _))) => {
                let before = b0.nlerp(b1, ba);
                let after = a0.nlerp(a1, aa);
                let b = small_angle_of_quaternion(&(body_from_ned * before.inverse())) / h_s;
                let a = small_angle_of_quaternion(&(after * body_from_ned.inverse())) / h_s;
                ((a + b) / 2.0, a - b)
            }
            _ => (Vector3::zeros(), Vector3::zeros()),
        };

        let gimbal_t = t.saturating_add_signed(self.gimbal_late_ns);
        let gimbal_gap_ns = seconds_to_ns(cfg.max_gimbal_gap_s);
        let gimbal_at = |at: u64| {
            self.gimbal
                .bracket(at, gimbal_gap_ns, Stream::Gimbal)
                .map(|(g0, g1, a, _)| {
                    let angle = |i: usize| g0[i] + a * wrap_pi(g1[i] - g0[i]);
                    from_euler_321(angle(0), angle(1), angle(2))
                })
        };
        let cam_from_pod = gimbal_at(gimbal_t)?;
        // The same on the right: R(t)ᵀ·R(t + h) and R(t − h)ᵀ·R(t).
        let (cam_from_pod_rate_rad_s, cam_from_pod_rate_split_rad_s) = match (
            gimbal_at(gimbal_t.saturating_sub(h)),
            gimbal_at(gimbal_t.saturating_add(h)),
        ) {
            (Ok(before), Ok(after)) => {
                let b = small_angle_of_matrix(&(before.transpose() * cam_from_pod)) / h_s;
                let a = small_angle_of_matrix(&(cam_from_pod.transpose() * after)) / h_s;
                ((a + b) / 2.0, a - b)
            }
            _ => (Vector3::zeros(), Vector3::zeros()),
        };

        let own_stream = self
            .geo
            .get(&self.vehicle)
            .ok_or(RejectReason::NotBracketed(Stream::OwnGeo))?;
        let (w0, w1, a, own_gap_s) =
            own_stream
                .series
                .bracket(t, seconds_to_ns(cfg.max_own_geo_gap_s), Stream::OwnGeo)?;
        let own = lerp_geodetic(&w0.position, &w1.position, a);
        let own_sigma = w0.sigma_m.unwrap_or(cfg.default_position_sigma_m);
        Ok(OwnInputs {
            stamp_ns: t,
            body_from_ned,
            cam_from_pod,
            own,
            camera,
            lever_arm_body_m,
            own_position_sigma_m: own_sigma,
            motion: OwnMotion {
                cam_from_pod_rate_rad_s,
                body_from_ned_rate_rad_s,
                cam_from_pod_rate_split_rad_s,
                body_from_ned_rate_split_rad_s,
                own_velocity_ned_mps: geo_velocity_mps(&own_stream.series, w0, w1, own_gap_s, t),
            },
        })
    }

    /// Whether the vehicle's attitude, gimbal and geo each have a sample at or after `t`,
    /// so that [`Aligner::own_at`] interpolates rather than fails.
    pub fn own_ready(&self, t: u64) -> bool {
        let passed = |newest: Option<u64>, at: u64| newest.is_some_and(|s| s >= at);
        // The rates' baseline reaches past the frame ([`RATE_HALF_BASELINE_NS`]).
        let h = RATE_HALF_BASELINE_NS;
        passed(
            self.attitude.newest(),
            t.saturating_add_signed(self.attitude_late_ns)
                .saturating_add(h),
        ) && passed(
            self.gimbal.newest(),
            t.saturating_add_signed(self.gimbal_late_ns)
                .saturating_add(h),
        ) && passed(
            self.geo.get(&self.vehicle).and_then(|g| g.series.newest()),
            t,
        )
    }

    /// Whether every stream the frame needs has a sample at or after its stamp (or, for a
    /// static target, any fix), so that aligning it now gives the final answer. Online
    /// use: a frame waits until this holds, or until its wait limit.
    pub fn is_ready(&self, track: &Track) -> bool {
        self.is_ready_at(track, track.stamp_ns)
    }

    /// [`Aligner::is_ready`] for `track` describing the instant `t` (ns) rather than its
    /// stamp: a tracker stamped late.
    pub fn is_ready_at(&self, track: &Track, t: u64) -> bool {
        let target_ok = self
            .geo
            .get(&track.target)
            .is_some_and(|g| g.is_static || g.series.newest().is_some_and(|s| s >= t));
        self.own_ready(t) && target_ok
    }

    /// Newest stamp of any of the vehicle's own streams (attitude, gimbal, geo).
    pub fn newest_own_ns(&self) -> Option<u64> {
        [
            self.attitude.newest(),
            self.gimbal.newest(),
            self.geo.get(&self.vehicle).and_then(|g| g.series.newest()),
        ]
        .into_iter()
        .flatten()
        .max()
    }

    /// Newest stamps of the attitude, gimbal and own-geo streams (the bracketed own
    /// streams), `None` for a stream without samples.
    pub(crate) fn own_bracket_newest(&self) -> [Option<u64>; 3] {
        [
            self.attitude.newest(),
            self.gimbal.newest(),
            self.geo.get(&self.vehicle).and_then(|g| g.series.newest()),
        ]
    }

    /// Newest stamp of `vehicle`'s geo stream, and whether every fix so far is one point.
    pub(crate) fn geo_state(&self, vehicle: &VehicleId) -> Option<(Option<u64>, bool)> {
        self.geo
            .get(vehicle)
            .map(|g| (g.series.newest(), g.is_static))
    }

    /// A copy of `vehicle`'s geo stream from `other` (replacing any held here).
    pub(crate) fn copy_geo_from(&mut self, other: &Aligner, vehicle: &VehicleId) {
        match other.geo.get(vehicle) {
            Some(stream) => {
                self.geo.insert(vehicle.clone(), stream.clone());
            }
            None => {
                self.geo.remove(vehicle);
            }
        }
    }

    /// [`Aligner::prune_before`] of the camera, mount, attitude and gimbal streams only.
    pub(crate) fn prune_own_before(&mut self, t: u64) {
        self.camera.prune_before(t);
        self.mount.prune_before(t);
        self.attitude.prune_before(t);
        self.gimbal.prune_before(t);
    }

    /// [`Aligner::prune_before`] of one vehicle's geo stream only.
    pub(crate) fn prune_geo_before(&mut self, vehicle: &VehicleId, t: u64) {
        if let Some(stream) = self.geo.get_mut(vehicle)
            && !stream.is_static
        {
            stream.series.prune_before(t);
        }
    }

    /// Forgets samples older than `t` (online use), keeping one before it in each stream
    /// so that frames at or after `t` still have a bracket, and the latest camera/mount.
    pub fn prune_before(&mut self, t: u64) {
        self.camera.prune_before(t);
        self.mount.prune_before(t);
        self.attitude.prune_before(t);
        self.gimbal.prune_before(t);
        for stream in self.geo.values_mut() {
            if !stream.is_static {
                stream.series.prune_before(t);
            }
        }
    }
}

/// A target's position at `t`, its 1σ if the fix gave one, and its velocity (NED, m/s).
fn target_at(
    stream: &GeoStream,
    t: u64,
    cfg: &SyncConfig,
) -> Result<(Geodetic, Option<f64>, Vector3<f64>), RejectReason> {
    if let (true, Some((_, s))) = (stream.is_static, stream.series.samples.front()) {
        return Ok((s.position, s.sigma_m, Vector3::zeros()));
    }
    let interpolated = stream.series.bracket(
        t,
        seconds_to_ns(cfg.max_target_geo_gap_s),
        Stream::TargetGeo,
    );
    match interpolated {
        Ok((q0, q1, a, gap_s)) => Ok((
            lerp_geodetic(&q0.position, &q1.position, a),
            q0.sigma_m,
            geo_velocity_mps(&stream.series, q0, q1, gap_s, t),
        )),
        Err(reason) => {
            // A fix with a velocity may be carried forward a little.
            let Some((t0, last)) = stream.series.latest_at(t) else {
                return Err(reason);
            };
            let dt_ns = t - t0;
            match last.vel_ned_mps {
                Some(v) if dt_ns <= seconds_to_ns(cfg.max_target_extrapolation_s) => {
                    let dt_s = dt_ns as f64 * 1e-9;
                    Ok((last.position.offset_ned(&(v * dt_s)), last.sigma_m, v))
                }
                _ => Err(reason),
            }
        }
    }
}
