//! Scenario files (TOML): what is simulated. Documented in `docs/SIMULATOR.md`.
//!
//! Every struct denies unknown fields so that a misspelt key is an error, not a silent
//! default, and [`Scenario::validate`] names the offending field of every bad value.

use serde::{Deserialize, Serialize};

use crate::SimError;

/// Default start of simulated time: 2026-05-28T20:26:40Z, ns since the Unix epoch.
pub const DEFAULT_START_UNIX_NS: u64 = 1_780_000_000_000_000_000;

/// The shipped swarm demo (`scenarios/swarm-demo.toml`, documented in
/// `docs/SIMULATOR.md`): six UAVs and two ground units, UAVs tracking ground units and
/// each other and switching targets mid-flight, every UAV's calibration observable.
/// Embedded so that a binary (`boresight demo`) can fly it without the file:
/// `simulate(&Scenario::from_toml(DEMO_SCENARIO)?, seed)`.
pub const DEMO_SCENARIO: &str = include_str!("../scenarios/swarm-demo.toml");

/// [`DEMO_SCENARIO`], parsed and validated.
pub fn demo_scenario() -> Result<Scenario, SimError> {
    Scenario::from_toml(DEMO_SCENARIO)
}

/// A whole scenario.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Free-text name.
    #[serde(default)]
    pub name: String,
    /// Simulated duration, seconds.
    pub duration_s: f64,
    /// Simulated start time, ns since the Unix epoch (GNSS time).
    #[serde(default = "default_start")]
    pub start_unix_ns: u64,
    /// Origin of the local frame used to write trajectories.
    pub origin: Origin,
    /// Steady wind, NED, m/s (blows toward this direction).
    #[serde(default)]
    pub wind_ned_mps: [f64; 3],
    /// Gimbal / dynamics integration step, seconds.
    #[serde(default = "default_tick")]
    pub tick_s: f64,
    /// Every simulated vehicle, ground unit and marker.
    #[serde(rename = "vehicle")]
    pub vehicles: Vec<VehicleSpec>,
}

fn default_start() -> u64 {
    DEFAULT_START_UNIX_NS
}
fn default_tick() -> f64 {
    0.001
}

/// WGS84 origin of the scenario's local north/east/up frame.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Origin {
    /// Latitude, degrees.
    pub lat_deg: f64,
    /// Longitude, degrees.
    pub lon_deg: f64,
    /// Ellipsoidal height, metres.
    pub alt_m: f64,
}

/// Kind of vehicle: decides how attitude follows from the trajectory.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VehicleKind {
    /// Nose along the air velocity, pitch = flight-path angle + angle of attack,
    /// coordinated turns (bank from the lateral acceleration).
    FixedWing,
    /// Yaw from the trajectory, pitch/roll tilt the thrust to make the acceleration.
    Rotary,
    /// Yaw along the ground track, level.
    Ground,
    /// Does not move.
    Marker,
}

/// One vehicle.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSpec {
    /// Identifier, `[a-z0-9_-]{1,32}`.
    pub id: String,
    /// Kind.
    pub kind: VehicleKind,
    /// Angle of attack of a fixed-wing, degrees (pitch above the flight path).
    #[serde(default)]
    pub angle_of_attack_deg: f64,
    /// Fixed-wing sideslip in turns: nose yawed into the turn by this times the bank
    /// (dimensionless; 0 = coordinated).
    #[serde(default)]
    pub sideslip_per_bank: f64,
    /// Where it goes.
    pub trajectory: TrajectorySpec,
    /// Its own GNSS / geocoordinate broadcast; absent = it publishes no `geo`.
    #[serde(default)]
    pub gnss: Option<GnssSpec>,
    /// Its flight-controller attitude output; absent = none.
    #[serde(default)]
    pub attitude: Option<AttitudeSpec>,
    /// Its electro-optical pod; absent = none.
    #[serde(default)]
    pub pod: Option<PodSpec>,
}

/// Trajectories. Positions are local `[north, east, up]` metres from the origin, `up`
/// being ellipsoidal height above the origin's.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum TrajectorySpec {
    /// Stays at one point.
    Static {
        /// Position.
        position_m: [f64; 3],
    },
    /// Straight and level at constant speed.
    LevelPass {
        /// Position at t = 0.
        start_m: [f64; 3],
        /// Ground track, degrees from north.
        course_deg: f64,
        /// Ground speed, m/s.
        speed_mps: f64,
    },
    /// Circle at constant speed and height (coordinated turn).
    Orbit {
        /// Centre (its `up` is the orbit height).
        centre_m: [f64; 3],
        /// Radius, m.
        radius_m: f64,
        /// Ground speed, m/s.
        speed_mps: f64,
        /// `"cw"` (right turn) or `"ccw"`.
        #[serde(default)]
        direction: TurnDirection,
        /// Bearing of the vehicle from the centre at t = 0, degrees.
        #[serde(default)]
        start_bearing_deg: f64,
    },
    /// A straight approach that joins an orbit tangentially.
    ApproachOrbit {
        /// Orbit centre (its `up` is the height).
        centre_m: [f64; 3],
        /// Radius, m.
        radius_m: f64,
        /// Ground speed, m/s.
        speed_mps: f64,
        /// Turn direction of the orbit.
        #[serde(default)]
        direction: TurnDirection,
        /// Course of the approach leg, degrees.
        approach_course_deg: f64,
        /// Length of the approach leg, m.
        approach_length_m: f64,
    },
    /// Two tangent circles flown in opposite senses.
    FigureEight {
        /// Crossing point (its `up` is the height).
        centre_m: [f64; 3],
        /// Radius of each loop, m.
        radius_m: f64,
        /// Ground speed, m/s.
        speed_mps: f64,
        /// Course at the crossing, degrees.
        #[serde(default)]
        course_deg: f64,
    },
    /// Straight legs between waypoints, corners rounded with arcs.
    Waypoints {
        /// At least two points.
        points_m: Vec<[f64; 3]>,
        /// Ground speed, m/s.
        speed_mps: f64,
        /// Corner radius, m (0 = sharp corners).
        #[serde(default)]
        turn_radius_m: f64,
    },
    /// Fixed-wing take-off: accelerate on the runway, rotate, climb.
    TakeoffRoll {
        /// Start of the roll (on the ground).
        start_m: [f64; 3],
        /// Runway heading, degrees.
        course_deg: f64,
        /// Ground-roll acceleration, m/s².
        accel_mps2: f64,
        /// Speed at rotation, m/s (kept during the climb).
        rotate_speed_mps: f64,
        /// Climb angle after rotation, degrees.
        climb_deg: f64,
        /// Height above the start at which the climb levels off, m.
        level_off_m: f64,
    },
    /// Rotary take-off: climb vertically, then fly away.
    VerticalTakeoff {
        /// Take-off point.
        start_m: [f64; 3],
        /// Climb rate, m/s.
        climb_rate_mps: f64,
        /// Height above the start at the end of the climb, m.
        climb_height_m: f64,
        /// Course of the egress, degrees.
        egress_course_deg: f64,
        /// Egress acceleration, m/s².
        egress_accel_mps2: f64,
        /// Egress speed, m/s.
        egress_speed_mps: f64,
        /// Heading held throughout, degrees (default: the egress course).
        #[serde(default)]
        yaw_deg: Option<f64>,
    },
    /// Keep station on another vehicle: offset in the leader's ground-track frame.
    Follow {
        /// Leader's id (must not itself follow).
        leader: String,
        /// Offset `[forward, right, up]`, m.
        offset_m: [f64; 3],
    },
}

/// Sense of a turn.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TurnDirection {
    /// Clockwise seen from above: a right turn.
    #[default]
    Cw,
    /// Counter-clockwise: a left turn.
    Ccw,
}

/// What the flight controller calls yaw.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum YawSource {
    /// The true heading of the body x axis.
    #[default]
    Heading,
    /// The ground-velocity course (single-GNSS autopilots), biased by wind and turns.
    Course,
}

/// Flight-controller attitude output.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttitudeSpec {
    /// Output rate, Hz.
    pub rate_hz: f64,
    /// First sample's offset from the start, s.
    #[serde(default)]
    pub phase_s: f64,
    /// White noise, 1σ per angle, degrees.
    #[serde(default)]
    pub noise_deg: f64,
    /// Constant bias `[yaw, pitch, roll]`, degrees.
    #[serde(default)]
    pub bias_deg: [f64; 3],
    /// Heading or course.
    #[serde(default)]
    pub yaw_source: YawSource,
    /// Each sample shows the attitude this long before its stamp, s: a flight controller
    /// whose output is stamped on arrival (a time offset between the attitude stream and
    /// the tracker and gimbal). Default 0.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub delay_s: f64,
}

#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

/// How a vehicle publishes its position.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GnssMode {
    /// A receiver streaming fixes at `rate_hz`.
    #[default]
    Moving,
    /// A surveyed static point: one fix, re-announced every `1/rate_hz` s.
    Surveyed,
}

/// GNSS receiver (or surveyed-point broadcast).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GnssSpec {
    /// Moving receiver or surveyed point.
    #[serde(default)]
    pub mode: GnssMode,
    /// Fix (or re-announce) rate, Hz.
    pub rate_hz: f64,
    /// First fix's offset from the start, s.
    #[serde(default)]
    pub phase_s: f64,
    /// Time-correlated (first-order Gauss–Markov) error, 1σ per axis, m. For a
    /// surveyed point: the survey error, drawn once.
    #[serde(default)]
    pub sigma_m: f64,
    /// Correlation time of that error, s.
    #[serde(default = "default_tau")]
    pub tau_s: f64,
    /// White error on top, 1σ per axis, m.
    #[serde(default)]
    pub white_sigma_m: f64,
    /// Vertical (down-axis) error as a multiple of the horizontal one, both the
    /// correlated and the white part (1 = isotropic; RTK: about 2). `v_acc_m` reports it.
    #[serde(default = "default_vertical_scale", skip_serializing_if = "is_one")]
    pub vertical_scale: f64,
    /// A spoofed or wrongly-datumed broadcast: the published fixes are displaced from the
    /// receiver's by this, from a time on (the truth is not). Absent = honest.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spoof: Option<SpoofSpec>,
}

/// A broadcast position that disagrees with where the vehicle is: a constant offset (a
/// wrong datum, a spoofer; `from_s = 0`) or a receiver jump mid-flight (`from_s > 0`).
/// Deterministic: no noise is drawn for it, so the rest of the flight is the same bytes
/// as without it, only the published positions move.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpoofSpec {
    /// Displacement of every published fix, local `[north, east, up]`, m.
    pub offset_m: [f64; 3],
    /// Fixes stamped at or after this time (s from the start) are displaced (default 0:
    /// the whole flight).
    #[serde(default)]
    pub from_s: f64,
}

fn default_tau() -> f64 {
    60.0
}

fn default_vertical_scale() -> f64 {
    1.0
}

#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_one(x: &f64) -> bool {
    *x == 1.0
}

impl GnssSpec {
    /// RTK-grade positioning (fixed carrier-phase solution, a nearby base): 1 cm
    /// Gauss–Markov error per horizontal axis drifting slowly (τ 300 s) with 0.5 cm white
    /// on top, vertical twice that (h_acc 1.1 cm, v_acc 2.2 cm). A surveyed point gets a
    /// 1 cm horizontal, 2 cm vertical survey error. Keeps `mode`, `rate_hz`, `phase_s`.
    pub fn rtk(&self) -> Self {
        let (sigma_m, white_sigma_m) = match self.mode {
            GnssMode::Moving => (RTK_SIGMA_M, RTK_WHITE_SIGMA_M),
            GnssMode::Surveyed => (RTK_SIGMA_M, 0.0),
        };
        Self {
            sigma_m,
            tau_s: RTK_TAU_S,
            white_sigma_m,
            vertical_scale: RTK_VERTICAL_SCALE,
            ..self.clone()
        }
    }
}

/// [`GnssSpec::rtk`]: correlated horizontal error, 1σ per axis, m.
pub const RTK_SIGMA_M: f64 = 0.01;
/// [`GnssSpec::rtk`]: white horizontal error, 1σ per axis, m.
pub const RTK_WHITE_SIGMA_M: f64 = 0.005;
/// [`GnssSpec::rtk`]: correlation time of the drift, s.
pub const RTK_TAU_S: f64 = 300.0;
/// [`GnssSpec::rtk`]: vertical error over horizontal.
pub const RTK_VERTICAL_SCALE: f64 = 2.0;

/// An electro-optical pod.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PodSpec {
    /// True installation error `[yaw, pitch, roll]` (3-2-1 angles of `R_pod_body`), degrees.
    pub mount_deg: [f64; 3],
    /// True pod centre relative to the GNSS antenna, body FRD, m.
    #[serde(default)]
    pub lever_arm_m: [f64; 3],
    /// Lever arm written to the log's `mount` message (default: the true one).
    #[serde(default)]
    pub reported_lever_arm_m: Option<[f64; 3]>,
    /// Camera intrinsics.
    pub camera: CameraSpec,
    /// Gimbal limits, servo and encoders.
    pub gimbal: GimbalSpec,
    /// Tracker.
    pub tracker: TrackerSpec,
}

/// Camera intrinsics (pinhole).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    /// Focal length, m (PLD80A: 0.0072 or 0.025).
    pub focal_length_m: f64,
    /// Pixel pitch, m.
    #[serde(default = "default_pitch")]
    pub pixel_pitch_m: [f64; 2],
    /// Image size, px.
    #[serde(default = "default_resolution")]
    pub resolution_px: [u32; 2],
    /// Principal point, px (default: the image centre).
    #[serde(default)]
    pub principal_point_px: Option<[f64; 2]>,
    /// Focal length written to the log's `camera` message, m (default: the true one). A
    /// lens whose focal length differs by a few % from its data sheet, or a zoom reported
    /// at the wrong step: the model the calibration is given does not match.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reported_focal_length_m: Option<f64>,
    /// Principal point written to the log, px (default: the true one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reported_principal_point_px: Option<[f64; 2]>,
    /// Frame rate, Hz.
    #[serde(default = "default_frame_rate")]
    pub frame_rate_hz: f64,
    /// First frame's offset from the start, s.
    #[serde(default)]
    pub phase_s: f64,
}

fn default_pitch() -> [f64; 2] {
    [2.9e-6, 2.9e-6]
}
fn default_resolution() -> [u32; 2] {
    [1920, 1080]
}
fn default_frame_rate() -> f64 {
    60.0
}

/// Two-axis gimbal: servo dynamics, limits, encoders.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GimbalSpec {
    /// Encoder output rate, Hz.
    #[serde(default = "default_gimbal_rate")]
    pub rate_hz: f64,
    /// First sample's offset from the start, s.
    #[serde(default)]
    pub phase_s: f64,
    /// Encoder white noise, 1σ, degrees.
    #[serde(default)]
    pub noise_deg: f64,
    /// Yaw (pan) limits, degrees; `[-180, 180]` is a continuous pan axis.
    #[serde(default = "default_yaw_limits")]
    pub yaw_limits_deg: [f64; 2],
    /// Pitch (tilt) limits, degrees.
    #[serde(default = "default_pitch_limits")]
    pub pitch_limits_deg: [f64; 2],
    /// Servo closed-loop natural frequency, Hz.
    #[serde(default = "default_bandwidth")]
    pub servo_bandwidth_hz: f64,
    /// Servo damping ratio.
    #[serde(default = "default_damping")]
    pub servo_damping: f64,
    /// Slew-rate limit, degrees per second.
    #[serde(default = "default_max_rate")]
    pub max_rate_dps: f64,
    /// Each encoder sample shows the angles this long before its stamp, s: encoders that
    /// reach the companion computer over another bus and are stamped on arrival (a time
    /// offset between the gimbal stream and the others). Default 0.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub delay_s: f64,
}

fn default_gimbal_rate() -> f64 {
    100.0
}
fn default_yaw_limits() -> [f64; 2] {
    [-170.0, 170.0]
}
fn default_pitch_limits() -> [f64; 2] {
    [-120.0, 30.0]
}
fn default_bandwidth() -> f64 {
    2.0
}
fn default_damping() -> f64 {
    0.8
}
fn default_max_rate() -> f64 {
    90.0
}

/// When the tracker's output is stamped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackStamp {
    /// The frame's exposure time (what log format v1 asks for).
    #[default]
    Exposure,
    /// The time the result came out (exposure + latency): a tracker that ignores latency.
    Output,
}

/// The image tracker: locked on one target (`target`, optionally within `windows_s`), or
/// following a `schedule` that switches between targets mid-flight. Give `target` or
/// `schedule`, not both.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerSpec {
    /// The tracked vehicle's id (single-target form).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<String>,
    /// Tracking windows `[start, end]`, s from the start (single-target form; default:
    /// the whole run).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub windows_s: Vec<[f64; 2]>,
    /// Target schedule: which vehicle is tracked when, in time order, not overlapping.
    /// Between entries (and before the first) the pod slews by geocoordinates to the
    /// next scheduled target; after the last it stays on the last one.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub schedule: Vec<ScheduleEntry>,
    /// Pixel noise, 1σ per axis, px.
    #[serde(default)]
    pub pixel_noise_px: f64,
    /// Processing latency, s (delays the gimbal loop; see `stamp`).
    #[serde(default)]
    pub latency_s: f64,
    /// Exposure or output stamping.
    #[serde(default)]
    pub stamp: TrackStamp,
    /// Mean rate at which dropouts start, per second.
    #[serde(default)]
    pub dropout_rate_hz: f64,
    /// Length of one dropout, s.
    #[serde(default = "default_episode")]
    pub dropout_duration_s: f64,
    /// Mean rate at which the tracker locks onto a wrong object, per second.
    #[serde(default)]
    pub wrong_lock_rate_hz: f64,
    /// Length of one wrong lock, s.
    #[serde(default = "default_episode")]
    pub wrong_lock_duration_s: f64,
    /// Image offset of the wrong object from the true target, px.
    #[serde(default = "default_wrong_offset")]
    pub wrong_lock_offset_px: [f64; 2],
    /// A decoy: during wrong locks the tracker follows a real object at this offset from
    /// the tracked target, local `[north, east, up]`, m (projected through the pod like
    /// the target, so its image offset changes with range and geometry), instead of
    /// `wrong_lock_offset_px`. Absent = the image offset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub decoy_offset_m: Option<[f64; 3]>,
    /// How far the gimbal loop lets the target wander from the image centre, px (u, v):
    /// the pod aims so that the target sits at `amplitude · sin(2π t / period)` (v at a
    /// period 1.37 times longer, a Lissajous figure) off the principal point, as a real
    /// tracking loop with a dead band, or an operator framing the scene, does. Default 0:
    /// the loop centres the target (up to its lag).
    #[serde(default, skip_serializing_if = "is_zero2")]
    pub aim_wander_px: [f64; 2],
    /// Period of that wander, s (default 20).
    #[serde(
        default = "default_wander_period",
        skip_serializing_if = "is_default_wander_period"
    )]
    pub aim_wander_period_s: f64,
    /// Stretches `[start, end]`, s from the start, during which the tracker is locked on
    /// the wrong object (the decoy, or the image offset), besides the random episodes of
    /// `wrong_lock_rate_hz`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub wrong_lock_windows_s: Vec<[f64; 2]>,
}

fn is_zero2(v: &[f64; 2]) -> bool {
    *v == [0.0, 0.0]
}
fn default_wander_period() -> f64 {
    20.0
}
fn is_default_wander_period(v: &f64) -> bool {
    *v == default_wander_period()
}

/// One entry of a tracker's target schedule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduleEntry {
    /// The tracked vehicle's id.
    pub target: String,
    /// Start of tracking, s from the start of the run.
    pub from_s: f64,
    /// End of tracking, s from the start of the run (> `from_s`).
    pub to_s: f64,
}

impl TrackerSpec {
    /// The tracking intervals in time order, whichever form the scenario used: the
    /// schedule as given, or `target` over each of `windows_s` (over the whole run,
    /// `[0, ∞)`, when there are none). Intervals are closed; where two touch, the earlier
    /// wins.
    pub fn segments(&self) -> Vec<ScheduleEntry> {
        if !self.schedule.is_empty() {
            return self.schedule.clone();
        }
        let Some(target) = &self.target else {
            return Vec::new();
        };
        if self.windows_s.is_empty() {
            return vec![ScheduleEntry {
                target: target.clone(),
                from_s: 0.0,
                to_s: f64::INFINITY,
            }];
        }
        let mut out: Vec<ScheduleEntry> = self
            .windows_s
            .iter()
            .map(|w| ScheduleEntry {
                target: target.clone(),
                from_s: w[0],
                to_s: w[1],
            })
            .collect();
        out.sort_by(|a, b| a.from_s.total_cmp(&b.from_s));
        out
    }

    /// The distinct tracked vehicles, in order of first appearance.
    pub fn targets(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for id in self
            .target
            .iter()
            .chain(self.schedule.iter().map(|e| &e.target))
        {
            if !out.contains(id) {
                out.push(id.clone());
            }
        }
        out
    }
}

fn default_episode() -> f64 {
    0.5
}
fn default_wrong_offset() -> [f64; 2] {
    [60.0, 35.0]
}

impl Scenario {
    /// Parses TOML and validates.
    pub fn from_toml(text: &str) -> Result<Self, SimError> {
        let scenario: Self = toml::from_str(text).map_err(|e| SimError::Parse(e.to_string()))?;
        scenario.validate()?;
        Ok(scenario)
    }

    /// Checks every value that the simulation relies on, naming the field on failure.
    pub fn validate(&self) -> Result<(), SimError> {
        positive("duration_s", self.duration_s)?;
        positive("tick_s", self.tick_s)?;
        if self.tick_s > 0.01 {
            return Err(bad(
                "tick_s",
                "must be <= 0.01 s for stable servo integration",
            ));
        }
        finite("origin.lat_deg", self.origin.lat_deg)?;
        if self.origin.lat_deg.abs() > 89.0 {
            return Err(bad("origin.lat_deg", "must be within [-89, 89]"));
        }
        finite("origin.lon_deg", self.origin.lon_deg)?;
        if self.origin.lon_deg.abs() > 180.0 {
            return Err(bad("origin.lon_deg", "must be within [-180, 180]"));
        }
        finite("origin.alt_m", self.origin.alt_m)?;
        finite3("wind_ned_mps", &self.wind_ned_mps)?;
        if self.vehicles.is_empty() {
            return Err(bad("vehicle", "at least one vehicle is required"));
        }
        let ids: Vec<&str> = self.vehicles.iter().map(|v| v.id.as_str()).collect();
        for (i, v) in self.vehicles.iter().enumerate() {
            let p = format!("vehicle[{i}]");
            boresight_schemas::VehicleId::new(v.id.clone())
                .map_err(|e| bad(&format!("{p}.id"), &e.to_string()))?;
            if ids.iter().filter(|id| **id == v.id).count() > 1 {
                return Err(bad(
                    &format!("{p}.id"),
                    &format!("{:?} is used twice", v.id),
                ));
            }
            finite(&format!("{p}.angle_of_attack_deg"), v.angle_of_attack_deg)?;
            finite(&format!("{p}.sideslip_per_bank"), v.sideslip_per_bank)?;
            if v.sideslip_per_bank.abs() > 0.5 {
                return Err(bad(
                    &format!("{p}.sideslip_per_bank"),
                    "must be within [-0.5, 0.5]",
                ));
            }
            validate_trajectory(&format!("{p}.trajectory"), &v.trajectory, self, &v.id)?;
            if let Some(g) = &v.gnss {
                let q = format!("{p}.gnss");
                positive(&format!("{q}.rate_hz"), g.rate_hz)?;
                non_negative(&format!("{q}.phase_s"), g.phase_s)?;
                non_negative(&format!("{q}.sigma_m"), g.sigma_m)?;
                positive(&format!("{q}.tau_s"), g.tau_s)?;
                if let Some(spoof) = &g.spoof {
                    finite3(&format!("{q}.spoof.offset_m"), &spoof.offset_m)?;
                    non_negative(&format!("{q}.spoof.from_s"), spoof.from_s)?;
                }
                non_negative(&format!("{q}.white_sigma_m"), g.white_sigma_m)?;
                positive(&format!("{q}.vertical_scale"), g.vertical_scale)?;
            }
            if let Some(a) = &v.attitude {
                let q = format!("{p}.attitude");
                positive(&format!("{q}.rate_hz"), a.rate_hz)?;
                non_negative(&format!("{q}.phase_s"), a.phase_s)?;
                non_negative(&format!("{q}.noise_deg"), a.noise_deg)?;
                finite3(&format!("{q}.bias_deg"), &a.bias_deg)?;
                non_negative(&format!("{q}.delay_s"), a.delay_s)?;
            }
            if let Some(pod) = &v.pod {
                let q = format!("{p}.pod");
                if v.attitude.is_none() || v.gnss.is_none() {
                    return Err(bad(&q, "a vehicle with a pod needs [attitude] and [gnss]"));
                }
                if v.kind == VehicleKind::Marker {
                    return Err(bad(&q, "a marker cannot carry a pod"));
                }
                finite3(&format!("{q}.mount_deg"), &pod.mount_deg)?;
                finite3(&format!("{q}.lever_arm_m"), &pod.lever_arm_m)?;
                if let Some(r) = &pod.reported_lever_arm_m {
                    finite3(&format!("{q}.reported_lever_arm_m"), r)?;
                }
                let c = &pod.camera;
                positive(&format!("{q}.camera.focal_length_m"), c.focal_length_m)?;
                positive(&format!("{q}.camera.pixel_pitch_m[0]"), c.pixel_pitch_m[0])?;
                positive(&format!("{q}.camera.pixel_pitch_m[1]"), c.pixel_pitch_m[1])?;
                if c.resolution_px[0] == 0 || c.resolution_px[1] == 0 {
                    return Err(bad(&format!("{q}.camera.resolution_px"), "must be > 0"));
                }
                if let Some(pp) = &c.principal_point_px {
                    finite(&format!("{q}.camera.principal_point_px[0]"), pp[0])?;
                    finite(&format!("{q}.camera.principal_point_px[1]"), pp[1])?;
                }
                if let Some(f) = c.reported_focal_length_m {
                    positive(&format!("{q}.camera.reported_focal_length_m"), f)?;
                }
                if let Some(pp) = &c.reported_principal_point_px {
                    finite(&format!("{q}.camera.reported_principal_point_px[0]"), pp[0])?;
                    finite(&format!("{q}.camera.reported_principal_point_px[1]"), pp[1])?;
                }
                positive(&format!("{q}.camera.frame_rate_hz"), c.frame_rate_hz)?;
                non_negative(&format!("{q}.camera.phase_s"), c.phase_s)?;
                let g = &pod.gimbal;
                positive(&format!("{q}.gimbal.rate_hz"), g.rate_hz)?;
                non_negative(&format!("{q}.gimbal.phase_s"), g.phase_s)?;
                non_negative(&format!("{q}.gimbal.noise_deg"), g.noise_deg)?;
                non_negative(&format!("{q}.gimbal.delay_s"), g.delay_s)?;
                if g.delay_s > 1.0 {
                    return Err(bad(&format!("{q}.gimbal.delay_s"), "must be <= 1 s"));
                }
                limits(
                    &format!("{q}.gimbal.yaw_limits_deg"),
                    g.yaw_limits_deg,
                    180.0,
                )?;
                limits(
                    &format!("{q}.gimbal.pitch_limits_deg"),
                    g.pitch_limits_deg,
                    180.0,
                )?;
                positive(
                    &format!("{q}.gimbal.servo_bandwidth_hz"),
                    g.servo_bandwidth_hz,
                )?;
                if g.servo_bandwidth_hz * self.tick_s > 0.05 {
                    return Err(bad(
                        &format!("{q}.gimbal.servo_bandwidth_hz"),
                        "too high for tick_s (needs bandwidth * tick_s <= 0.05)",
                    ));
                }
                positive(&format!("{q}.gimbal.servo_damping"), g.servo_damping)?;
                positive(&format!("{q}.gimbal.max_rate_dps"), g.max_rate_dps)?;
                let t = &pod.tracker;
                self.validate_tracker_targets(&format!("{q}.tracker"), t, &v.id)?;
                non_negative(&format!("{q}.tracker.pixel_noise_px"), t.pixel_noise_px)?;
                non_negative(&format!("{q}.tracker.aim_wander_px[0]"), t.aim_wander_px[0])?;
                non_negative(&format!("{q}.tracker.aim_wander_px[1]"), t.aim_wander_px[1])?;
                positive(
                    &format!("{q}.tracker.aim_wander_period_s"),
                    t.aim_wander_period_s,
                )?;
                non_negative(&format!("{q}.tracker.latency_s"), t.latency_s)?;
                if t.latency_s > 2.0 {
                    return Err(bad(&format!("{q}.tracker.latency_s"), "must be <= 2 s"));
                }
                non_negative(&format!("{q}.tracker.dropout_rate_hz"), t.dropout_rate_hz)?;
                non_negative(
                    &format!("{q}.tracker.dropout_duration_s"),
                    t.dropout_duration_s,
                )?;
                non_negative(
                    &format!("{q}.tracker.wrong_lock_rate_hz"),
                    t.wrong_lock_rate_hz,
                )?;
                non_negative(
                    &format!("{q}.tracker.wrong_lock_duration_s"),
                    t.wrong_lock_duration_s,
                )?;
                finite(
                    &format!("{q}.tracker.wrong_lock_offset_px[0]"),
                    t.wrong_lock_offset_px[0],
                )?;
                finite(
                    &format!("{q}.tracker.wrong_lock_offset_px[1]"),
                    t.wrong_lock_offset_px[1],
                )?;
                if let Some(d) = &t.decoy_offset_m {
                    finite3(&format!("{q}.tracker.decoy_offset_m"), d)?;
                }
                for (k, w) in t.wrong_lock_windows_s.iter().enumerate() {
                    let f = format!("{q}.tracker.wrong_lock_windows_s[{k}]");
                    finite(&f, w[0])?;
                    finite(&f, w[1])?;
                    if w[0] < 0.0 || w[1] <= w[0] {
                        return Err(bad(&f, "must be [start, end] with 0 <= start < end"));
                    }
                }
            }
        }
        Ok(())
    }
}

impl Scenario {
    /// `target` / `windows_s` / `schedule` of one tracker: one form or the other, every
    /// target another vehicle with geocoordinates, schedule entries in order and apart.
    fn validate_tracker_targets(
        &self,
        q: &str,
        t: &TrackerSpec,
        own_id: &str,
    ) -> Result<(), SimError> {
        let check_target = |field: &str, target: &str| -> Result<(), SimError> {
            if target == own_id {
                return Err(bad(
                    field,
                    &format!("{target:?} is the tracking vehicle itself"),
                ));
            }
            let Some(vehicle) = self.vehicles.iter().find(|o| o.id == target) else {
                return Err(bad(
                    field,
                    &format!("{target:?} is not another vehicle of the scenario"),
                ));
            };
            if vehicle.gnss.is_none() {
                return Err(bad(
                    field,
                    &format!("{target:?} publishes no geocoordinates ([gnss] missing)"),
                ));
            }
            Ok(())
        };
        match (&t.target, t.schedule.is_empty()) {
            (Some(_), false) => {
                return Err(bad(
                    &format!("{q}.schedule"),
                    "give either `target` (with optional `windows_s`) or `schedule`, not both",
                ));
            }
            (None, true) => {
                return Err(bad(
                    &format!("{q}.target"),
                    "required (or a `schedule` of targets)",
                ));
            }
            (Some(target), true) => {
                check_target(&format!("{q}.target"), target)?;
                for (k, w) in t.windows_s.iter().enumerate() {
                    let f = format!("{q}.windows_s[{k}]");
                    finite(&f, w[0])?;
                    finite(&f, w[1])?;
                    if w[0] < 0.0 || w[1] <= w[0] {
                        return Err(bad(&f, "must be [start, end] with 0 <= start < end"));
                    }
                }
            }
            (None, false) => {
                if !t.windows_s.is_empty() {
                    return Err(bad(
                        &format!("{q}.windows_s"),
                        "belongs to the single-target form; with a `schedule` give from_s/to_s per entry",
                    ));
                }
                for (k, e) in t.schedule.iter().enumerate() {
                    let f = format!("{q}.schedule[{k}]");
                    check_target(&format!("{f}.target"), &e.target)?;
                    non_negative(&format!("{f}.from_s"), e.from_s)?;
                    finite(&format!("{f}.to_s"), e.to_s)?;
                    if e.to_s <= e.from_s {
                        return Err(bad(&format!("{f}.to_s"), "must be > from_s"));
                    }
                    if k > 0 {
                        let prev = &t.schedule[k - 1];
                        if e.from_s < prev.to_s {
                            return Err(bad(
                                &format!("{f}.from_s"),
                                &format!(
                                    "overlaps (or precedes) schedule[{}], which ends at {} s: entries must be in time order and not overlap",
                                    k - 1,
                                    prev.to_s
                                ),
                            ));
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

fn validate_trajectory(
    p: &str,
    t: &TrajectorySpec,
    scenario: &Scenario,
    own_id: &str,
) -> Result<(), SimError> {
    let f = |name: &str| format!("{p}.{name}");
    match t {
        TrajectorySpec::Static { position_m } => finite3(&f("position_m"), position_m),
        TrajectorySpec::LevelPass {
            start_m,
            course_deg,
            speed_mps,
        } => {
            finite3(&f("start_m"), start_m)?;
            finite(&f("course_deg"), *course_deg)?;
            positive(&f("speed_mps"), *speed_mps)
        }
        TrajectorySpec::Orbit {
            centre_m,
            radius_m,
            speed_mps,
            start_bearing_deg,
            ..
        } => {
            finite3(&f("centre_m"), centre_m)?;
            positive(&f("radius_m"), *radius_m)?;
            positive(&f("speed_mps"), *speed_mps)?;
            finite(&f("start_bearing_deg"), *start_bearing_deg)
        }
        TrajectorySpec::ApproachOrbit {
            centre_m,
            radius_m,
            speed_mps,
            approach_course_deg,
            approach_length_m,
            ..
        } => {
            finite3(&f("centre_m"), centre_m)?;
            positive(&f("radius_m"), *radius_m)?;
            positive(&f("speed_mps"), *speed_mps)?;
            finite(&f("approach_course_deg"), *approach_course_deg)?;
            non_negative(&f("approach_length_m"), *approach_length_m)
        }
        TrajectorySpec::FigureEight {
            centre_m,
            radius_m,
            speed_mps,
            course_deg,
        } => {
            finite3(&f("centre_m"), centre_m)?;
            positive(&f("radius_m"), *radius_m)?;
            positive(&f("speed_mps"), *speed_mps)?;
            finite(&f("course_deg"), *course_deg)
        }
        TrajectorySpec::Waypoints {
            points_m,
            speed_mps,
            turn_radius_m,
        } => {
            if points_m.len() < 2 {
                return Err(bad(&f("points_m"), "needs at least two points"));
            }
            for (i, q) in points_m.iter().enumerate() {
                finite3(&f(&format!("points_m[{i}]")), q)?;
            }
            for (i, w) in points_m.windows(2).enumerate() {
                if (w[0][0] - w[1][0]).hypot(w[0][1] - w[1][1]) < 1e-3 {
                    return Err(bad(
                        &f(&format!("points_m[{}]", i + 1)),
                        "repeats the previous point horizontally",
                    ));
                }
            }
            positive(&f("speed_mps"), *speed_mps)?;
            non_negative(&f("turn_radius_m"), *turn_radius_m)
        }
        TrajectorySpec::TakeoffRoll {
            start_m,
            course_deg,
            accel_mps2,
            rotate_speed_mps,
            climb_deg,
            level_off_m,
        } => {
            finite3(&f("start_m"), start_m)?;
            finite(&f("course_deg"), *course_deg)?;
            positive(&f("accel_mps2"), *accel_mps2)?;
            positive(&f("rotate_speed_mps"), *rotate_speed_mps)?;
            if !(0.0..60.0).contains(climb_deg) {
                return Err(bad(&f("climb_deg"), "must be within [0, 60)"));
            }
            non_negative(&f("level_off_m"), *level_off_m)
        }
        TrajectorySpec::VerticalTakeoff {
            start_m,
            climb_rate_mps,
            climb_height_m,
            egress_course_deg,
            egress_accel_mps2,
            egress_speed_mps,
            yaw_deg,
        } => {
            finite3(&f("start_m"), start_m)?;
            positive(&f("climb_rate_mps"), *climb_rate_mps)?;
            non_negative(&f("climb_height_m"), *climb_height_m)?;
            finite(&f("egress_course_deg"), *egress_course_deg)?;
            positive(&f("egress_accel_mps2"), *egress_accel_mps2)?;
            positive(&f("egress_speed_mps"), *egress_speed_mps)?;
            if let Some(y) = yaw_deg {
                finite(&f("yaw_deg"), *y)?;
            }
            Ok(())
        }
        TrajectorySpec::Follow { leader, offset_m } => {
            finite3(&f("offset_m"), offset_m)?;
            let Some(l) = scenario.vehicles.iter().find(|v| &v.id == leader) else {
                return Err(bad(
                    &f("leader"),
                    &format!("{leader:?} is not a vehicle of the scenario"),
                ));
            };
            if l.id == own_id || matches!(l.trajectory, TrajectorySpec::Follow { .. }) {
                return Err(bad(
                    &f("leader"),
                    "must be another vehicle that does not itself follow",
                ));
            }
            Ok(())
        }
    }
}

fn bad(field: &str, reason: &str) -> SimError {
    SimError::Invalid {
        field: field.to_string(),
        reason: reason.to_string(),
    }
}
fn finite(field: &str, x: f64) -> Result<(), SimError> {
    if x.is_finite() {
        Ok(())
    } else {
        Err(bad(field, "must be a finite number"))
    }
}
fn finite3(field: &str, x: &[f64; 3]) -> Result<(), SimError> {
    for (i, v) in x.iter().enumerate() {
        finite(&format!("{field}[{i}]"), *v)?;
    }
    Ok(())
}
fn positive(field: &str, x: f64) -> Result<(), SimError> {
    finite(field, x)?;
    if x > 0.0 {
        Ok(())
    } else {
        Err(bad(field, "must be > 0"))
    }
}
fn non_negative(field: &str, x: f64) -> Result<(), SimError> {
    finite(field, x)?;
    if x >= 0.0 {
        Ok(())
    } else {
        Err(bad(field, "must be >= 0"))
    }
}
fn limits(field: &str, l: [f64; 2], max_abs: f64) -> Result<(), SimError> {
    finite(field, l[0])?;
    finite(field, l[1])?;
    if l[0] >= l[1] || l[0] < -max_abs || l[1] > max_abs {
        return Err(bad(
            field,
            &format!("must be [min, max] with -{max_abs} <= min < max <= {max_abs}"),
        ));
    }
    Ok(())
}
