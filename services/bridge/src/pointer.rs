//! Gimbal pointing: the gimbals, their holds, the predicted pose, the calibrations, and
//! what a point request may ask.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use boresight_engine::geodesy::{GeodesyModel, Geodetic};
use boresight_engine::predict::{PosePredictor, PredictLimits};
use boresight_engine::rotation::from_euler_321;
use boresight_mavlink::pointing::{GimbalFrame, pitch_yaw};
use boresight_mavlink::{Bridge, GimbalKind};
use boresight_schemas::{Calibration, Message, PointReply, PointRequest, VehicleId};
use nalgebra::{UnitQuaternion, Vector3};

use crate::vehicle_link::VehicleLink;
use crate::{Counters, now_ns, rotation_of};

/// How `boresight mavlink` aims a gimbal at a geocoordinate, and what it accepts.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PointConfig {
    /// While a request holds a geocoordinate, commands are re-sent this often, Hz
    /// (default 10): a vehicle-frame command is only right for the attitude it was
    /// computed at.
    pub rate_hz: f64,
    /// Time from sending a command to the gimbal acting on it, seconds (default 0.0):
    /// the pose is predicted that far past now, on top of the samples' own age.
    pub lead_s: f64,
    /// Longest hold a request may ask for, seconds (default 3600).
    pub max_hold_s: f64,
    /// Farthest a target may be from the vehicle, metres (default 20 000): a pod sees
    /// no farther, and a request for (0, 0, 0) is a mistake or an attack.
    pub max_target_range_m: f64,
    /// Point requests accepted per second at most, over any one-second window (default
    /// 5); more are refused, so a flood cannot make the gimbal hunt.
    pub max_requests_per_s: f64,
    /// Apply a calibration only once it has converged (default true). Off, a learning
    /// calibration is applied too — and so is any calibration a peer publishes as
    /// learning.
    pub require_converged: bool,
    /// How far the pose may be predicted.
    pub predict: PredictLimits,
}

impl PointConfig {
    /// Refuses a `[point]` setting outside its range, naming its key under `prefix`.
    pub fn validate(
        &self,
        prefix: &str,
    ) -> Result<(), boresight_schemas::settings::InvalidSetting> {
        let t = boresight_schemas::settings::Table::new(prefix);
        t.within("rate_hz", self.rate_hz, 0.1, 100.0)?;
        t.within("lead_s", self.lead_s, 0.0, 10.0)?;
        t.non_negative("max_hold_s", self.max_hold_s)?;
        t.positive("max_target_range_m", self.max_target_range_m)?;
        t.positive("max_requests_per_s", self.max_requests_per_s)?;
        let predict_prefix = t.key("predict");
        let p = boresight_schemas::settings::Table::new(&predict_prefix);
        let limits = &self.predict;
        p.positive("max_age_s", limits.max_age_s)?;
        p.non_negative("max_extrapolation_s", limits.max_extrapolation_s)?;
        p.positive("rate_baseline_s", limits.rate_baseline_s)?;
        p.require(
            "max_rate_baseline_s",
            limits.max_rate_baseline_s,
            limits.max_rate_baseline_s.is_finite()
                && limits.max_rate_baseline_s >= limits.rate_baseline_s,
            "must be a finite number of at least point.predict.rate_baseline_s",
        )
    }
}

impl Default for PointConfig {
    fn default() -> Self {
        Self {
            rate_hz: 10.0,
            lead_s: 0.0,
            max_hold_s: 3600.0,
            max_target_range_m: 20_000.0,
            max_requests_per_s: 5.0,
            require_converged: true,
            predict: PredictLimits::default(),
        }
    }
}

/// Why a point request (or one command of a hold) was not sent.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PointRefusal {
    /// The query carried no payload.
    #[error("a point request needs a JSON payload")]
    NoPayload,
    /// The payload is not a [`PointRequest`] (the parser's words).
    #[error("bad point request: {0}")]
    BadRequest(String),
    /// Latitude, longitude or height not finite or out of range.
    #[error("the target coordinates are out of range")]
    CoordinatesOutOfRange,
    /// The hold is negative, not finite, or longer than `[point] max_hold_s`.
    #[error("hold_s must be between 0 and {max_s} s (got {got_s})")]
    HoldOutOfRange {
        /// `[point] max_hold_s`.
        max_s: f64,
        /// What was asked.
        got_s: f64,
    },
    /// More than `[point] max_requests_per_s` in one second.
    #[error("more than {max_per_s} point requests in one second")]
    TooFrequent {
        /// `[point] max_requests_per_s`.
        max_per_s: f64,
    },
    /// The request names a gimbal the MAVLink config does not have.
    #[error("gimbal component {component} is not configured for {vehicle}")]
    UnknownGimbal {
        /// The component asked for.
        component: u8,
        /// The vehicle.
        vehicle: VehicleId,
    },
    /// The vehicle has no gimbal in the MAVLink config.
    #[error("no gimbal is configured for {0}")]
    NoGimbal(VehicleId),
    /// No calibration of this vehicle has been heard.
    #[error("no calibration of {0} is available")]
    NoCalibration(VehicleId),
    /// The calibration has not converged and `[point] require_converged` holds.
    #[error("the calibration of {0} has not converged ([point] require_converged)")]
    NotConverged(VehicleId),
    /// The target is farther than `[point] max_target_range_m`.
    #[error("the target is {range_m:.0} m from the vehicle (at most {max_m:.0} m)")]
    TooFar {
        /// Distance from the vehicle's predicted position, metres.
        range_m: f64,
        /// `[point] max_target_range_m`.
        max_m: f64,
    },
    /// The pose cannot be predicted (the predictor's words: stale or missing samples).
    #[error("no pose to aim from: {0}")]
    NoPose(String),
    /// A horizon-stabilised gimbal has not reported whether its yaw is earth-fixed.
    #[error("the gimbal has not said its yaw frame yet")]
    YawFrameUnknown,
    /// Nothing has been heard on the link yet, so there is nowhere to send.
    #[error("the link has no peer to send to yet")]
    NoPeer,
}

/// The target of `request`, if its coordinates and hold are in range.
pub fn point_target(request: &PointRequest, max_hold_s: f64) -> Result<Geodetic, PointRefusal> {
    let r = request;
    if !(r.lat_deg.is_finite()
        && r.lat_deg.abs() <= 90.0
        && r.lon_deg.is_finite()
        && r.lon_deg.abs() <= 180.0
        && r.alt_m.is_finite()
        && r.alt_m.abs() < 1.0e5)
    {
        return Err(PointRefusal::CoordinatesOutOfRange);
    }
    if !(r.hold_s.is_finite() && (0.0..=max_hold_s).contains(&r.hold_s)) {
        return Err(PointRefusal::HoldOutOfRange {
            max_s: max_hold_s,
            got_s: r.hold_s,
        });
    }
    Ok(Geodetic::from_degrees(r.lat_deg, r.lon_deg, r.alt_m))
}

/// The calibration to apply for `vehicle`, if there is one the config accepts.
pub fn applicable<'a>(
    calibrations: &'a BTreeMap<VehicleId, Calibration>,
    vehicle: &VehicleId,
    require_converged: bool,
) -> Result<&'a Calibration, PointRefusal> {
    let c = calibrations
        .get(vehicle)
        .ok_or_else(|| PointRefusal::NoCalibration(vehicle.clone()))?;
    if require_converged && !c.converged {
        return Err(PointRefusal::NotConverged(vehicle.clone()));
    }
    Ok(c)
}

/// Requests within the last second, to refuse a flood.
#[derive(Default)]
pub(crate) struct RequestRate {
    recent: VecDeque<Instant>,
}

impl RequestRate {
    /// Counts a request at `now`; false if it is one too many.
    pub(crate) fn admit(&mut self, now: Instant, max_per_s: f64) -> bool {
        while self
            .recent
            .front()
            .is_some_and(|t| now.duration_since(*t) >= Duration::from_secs(1))
        {
            self.recent.pop_front();
        }
        if self.recent.len() as f64 >= max_per_s.max(0.0) {
            return false;
        }
        self.recent.push_back(now);
        true
    }
}

/// One configured gimbal: its kind, and whose calibration applies to it.
pub(crate) struct GimbalAim {
    pub(crate) component: u8,
    pub(crate) kind: GimbalKind,
    /// The vehicle (joint angles) or the gimbal's reference vehicle (horizon-stabilised).
    pub(crate) calibration_vehicle: VehicleId,
}

/// A geocoordinate kept in the image centre of one gimbal.
pub(crate) struct Hold {
    target: Geodetic,
    until: Instant,
    next: Instant,
}

/// Everything a gimbal command needs: the gimbals, the vehicle's pose (predicted to when
/// the command acts), the latest calibrations, and the holds.
pub(crate) struct Pointer {
    pub(crate) vehicle: VehicleId,
    pub(crate) aims: Vec<GimbalAim>,
    /// The vehicle's own attitude, position and lever arm; the pointing rule derives a
    /// horizon-stabilised gimbal's frame from them.
    pub(crate) pose: PosePredictor,
    pub(crate) calibrations: BTreeMap<VehicleId, Calibration>,
    pub(crate) holds: BTreeMap<u8, Hold>,
    pub(crate) config: PointConfig,
}

impl Pointer {
    /// Keeps what the pose needs of one of the vehicle's own messages.
    pub(crate) fn observe(&mut self, message: &Message) {
        match message {
            Message::Attitude(a) => self.pose.push_attitude(
                a.stamp_ns,
                UnitQuaternion::from_rotation_matrix(&from_euler_321(
                    a.yaw_rad,
                    a.pitch_rad,
                    a.roll_rad,
                )),
            ),
            Message::Geo(g) => self.pose.push_position(
                g.stamp_ns,
                Geodetic::from_degrees(g.lat_deg, g.lon_deg, g.alt_m),
                g.vel_ned_mps.map(Vector3::from),
            ),
            Message::Mount(m) => self.pose.lever_arm_body_m = Vector3::from(m.lever_arm_m),
            Message::Camera(_) | Message::Gimbal(_) | Message::Track(_) => {}
        }
    }

    /// The gimbal a request means (default the first configured).
    pub(crate) fn aim_index(&self, component: Option<u8>) -> Result<usize, PointRefusal> {
        match component {
            Some(c) => self
                .aims
                .iter()
                .position(|a| a.component == c)
                .ok_or_else(|| PointRefusal::UnknownGimbal {
                    component: c,
                    vehicle: self.vehicle.clone(),
                }),
            None if self.aims.is_empty() => Err(PointRefusal::NoGimbal(self.vehicle.clone())),
            None => Ok(0),
        }
    }

    fn hold_period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.config.rate_hz.clamp(0.1, 100.0))
    }

    /// Aims gimbal `index` at `target` now and starts, replaces or ends its hold.
    pub(crate) fn start(
        &mut self,
        index: usize,
        target: Geodetic,
        hold_s: f64,
        bridge: &Bridge,
        link: &mut VehicleLink,
        counters: &mut Counters,
    ) -> Result<PointReply, PointRefusal> {
        let component = self.aims[index].component;
        // A refused request leaves a running hold as it is: only a command that was sent
        // replaces or ends it.
        let mut reply = self.aim_once(index, &target, bridge, link, counters)?;
        let now = Instant::now();
        if let Some(previous) = self.holds.remove(&component) {
            let left_s = previous.until.saturating_duration_since(now).as_secs_f64();
            if hold_s > 0.0 {
                tracing::info!(
                    gimbal = component,
                    left_s,
                    "a new request replaced the hold"
                );
            } else {
                tracing::info!(
                    gimbal = component,
                    left_s,
                    "a request with no hold ended the hold"
                );
            }
            reply.replaced_hold_s = Some(left_s);
        }
        tracing::info!(
            gimbal = component,
            yaw_deg = reply.yaw_deg,
            pitch_deg = reply.pitch_deg,
            hold_s,
            "GIMBAL_MANAGER_SET_PITCHYAW sent"
        );
        if hold_s > 0.0 {
            self.holds.insert(
                component,
                Hold {
                    target,
                    until: now + Duration::from_secs_f64(hold_s),
                    next: now + self.hold_period(),
                },
            );
            reply.hold_s = hold_s;
        }
        Ok(reply)
    }

    /// Re-sends the commands of the holds that are due, from the newest pose.
    pub(crate) fn run_holds(
        &mut self,
        bridge: &Bridge,
        link: &mut VehicleLink,
        counters: &mut Counters,
    ) {
        if self.holds.is_empty() {
            return;
        }
        let now = Instant::now();
        self.holds.retain(|_, h| h.until > now);
        let due: Vec<(u8, Geodetic)> = self
            .holds
            .iter()
            .filter(|(_, h)| h.next <= now)
            .map(|(c, h)| (*c, h.target))
            .collect();
        let period = self.hold_period();
        for (component, target) in due {
            if let Some(h) = self.holds.get_mut(&component) {
                // From now, not from the missed slot: a stall must not cause a burst.
                h.next = now + period;
            }
            let Some(index) = self.aims.iter().position(|a| a.component == component) else {
                continue;
            };
            match self.aim_once(index, &target, bridge, link, counters) {
                Ok(_) => counters.hold_commands += 1,
                Err(e) => {
                    counters.hold_skipped += 1;
                    tracing::debug!(gimbal = component, "hold command skipped: {e}");
                }
            }
        }
    }

    /// Computes the compensated angles of one gimbal for `target` from the pose predicted
    /// to when the gimbal acts, and sends GIMBAL_MANAGER_SET_PITCHYAW.
    fn aim_once(
        &self,
        index: usize,
        target: &Geodetic,
        bridge: &Bridge,
        link: &mut VehicleLink,
        counters: &mut Counters,
    ) -> Result<PointReply, PointRefusal> {
        let aim = &self.aims[index];
        let calibration = applicable(
            &self.calibrations,
            &aim.calibration_vehicle,
            self.config.require_converged,
        )?;
        let lead_ns = (self.config.lead_s.clamp(0.0, 10.0) * 1e9) as u64;
        let predicted = self
            .pose
            .predict(now_ns() + lead_ns, &self.config.predict)
            .map_err(|e| PointRefusal::NoPose(e.to_string()))?;
        let range_m = predicted
            .pose
            .antenna
            .ned_to(target, GeodesyModel::Wgs84)
            .norm();
        // NaN (no position) is refused too.
        if range_m.is_nan() || range_m > self.config.max_target_range_m {
            return Err(PointRefusal::TooFar {
                range_m,
                max_m: self.config.max_target_range_m,
            });
        }
        let frame = GimbalFrame::of(
            &aim.kind,
            bridge.reference_yaw_is_earth(&aim.calibration_vehicle),
        )
        .ok_or(PointRefusal::YawFrameUnknown)?;
        let command = pitch_yaw(
            frame,
            &rotation_of(calibration),
            &predicted.pose,
            target,
            GeodesyModel::Wgs84,
        );
        if !link.send(&command.message(link.system_id, aim.component), counters) {
            return Err(PointRefusal::NoPeer);
        }
        let (angles, raw) = (command.angles, command.uncompensated);
        tracing::debug!(
            gimbal = aim.component,
            yaw_deg = angles.yaw_rad.to_degrees(),
            pitch_deg = angles.pitch_rad.to_degrees(),
            "GIMBAL_MANAGER_SET_PITCHYAW sent"
        );
        Ok(PointReply {
            vehicle: self.vehicle.to_string(),
            gimbal_component: aim.component,
            calibration_vehicle: aim.calibration_vehicle.to_string(),
            calibration_converged: calibration.converged,
            yaw_deg: angles.yaw_rad.to_degrees(),
            pitch_deg: angles.pitch_rad.to_degrees(),
            uncompensated_deg: [raw.yaw_rad.to_degrees(), raw.pitch_rad.to_degrees()],
            flags: command.flags().bits(),
            pose_age_s: predicted.attitude_age_s,
            hold_s: 0.0,
            replaced_hold_s: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(lat_deg: f64, lon_deg: f64, alt_m: f64, hold_s: f64) -> PointRequest {
        PointRequest {
            lat_deg,
            lon_deg,
            alt_m,
            gimbal_component: None,
            hold_s,
        }
    }

    #[test]
    fn point_requests_out_of_range_are_refused_with_the_reason() {
        let ok = point_target(&request(47.5, -8.25, 612.0, 4.0), 3600.0).unwrap();
        assert_eq!(ok, Geodetic::from_degrees(47.5, -8.25, 612.0));
        for bad in [
            request(f64::NAN, 0.0, 0.0, 0.0),
            request(90.5, 0.0, 0.0, 0.0),
            request(0.0, -180.5, 0.0, 0.0),
            request(0.0, 0.0, f64::INFINITY, 0.0),
            request(0.0, 0.0, 2.0e5, 0.0),
        ] {
            let e = point_target(&bad, 3600.0).unwrap_err();
            assert_eq!(e, PointRefusal::CoordinatesOutOfRange);
            assert_eq!(e.to_string(), "the target coordinates are out of range");
        }
        for hold_s in [-1.0, 3600.5, f64::NAN] {
            let e = point_target(&request(0.0, 0.0, 0.0, hold_s), 3600.0).unwrap_err();
            assert!(matches!(e, PointRefusal::HoldOutOfRange { .. }), "{e:?}");
            assert!(
                e.to_string()
                    .starts_with("hold_s must be between 0 and 3600 s"),
                "{e}"
            );
        }
    }

    #[test]
    fn a_point_request_is_the_json_point_sends() {
        // The wire form `boresight point` and other clients send (docs/MAVLINK.md).
        let r: PointRequest = serde_json::from_str(
            r#"{"lat_deg":31.5,"lon_deg":104.7,"alt_m":480.0,"gimbal_component":155,"hold_s":4}"#,
        )
        .unwrap();
        assert_eq!(r.gimbal_component, Some(155));
        assert_eq!(r.hold_s, 4.0);
        let r: PointRequest =
            serde_json::from_str(r#"{"lat_deg":31.5,"lon_deg":104.7,"alt_m":480.0}"#).unwrap();
        assert_eq!((r.gimbal_component, r.hold_s), (None, 0.0));
        assert!(
            serde_json::from_str::<PointRequest>(
                r#"{"lat_deg":1,"lon_deg":2,"alt_m":3,"speed":9}"#
            )
            .is_err(),
            "unknown keys are refused"
        );
    }

    fn calibration(vehicle: &VehicleId, converged: bool) -> Calibration {
        let json = serde_json::json!({
            "vehicle": vehicle.as_str(),
            "stamp_ns": 1,
            "pod_from_body_wxyz": [1.0, 0.0, 0.0, 0.0],
            "yaw_rad": 0.0, "pitch_rad": 0.0, "roll_rad": 0.0,
            "sigma_rad": [0.001, 0.001, 0.001],
            "observations_used": 100, "observations_rejected": 0,
            "observable": true, "converged": converged, "change_detected": false,
            "statistical_yaw_rad": 0.0, "statistical_pitch_rad": 0.0, "targets": [],
        });
        serde_json::from_value(json).unwrap()
    }

    #[test]
    fn only_a_converged_calibration_is_applied_unless_configured() {
        let uav: VehicleId = "uav-1".parse().unwrap();
        let mut calibrations = BTreeMap::new();
        assert_eq!(
            applicable(&calibrations, &uav, true).unwrap_err(),
            PointRefusal::NoCalibration(uav.clone())
        );
        calibrations.insert(uav.clone(), calibration(&uav, false));
        assert_eq!(
            applicable(&calibrations, &uav, true).unwrap_err(),
            PointRefusal::NotConverged(uav.clone())
        );
        assert!(!applicable(&calibrations, &uav, false).unwrap().converged);
        calibrations.insert(uav.clone(), calibration(&uav, true));
        assert!(applicable(&calibrations, &uav, true).unwrap().converged);
    }

    #[test]
    fn a_flood_of_requests_is_refused_beyond_the_rate() {
        let mut rate = RequestRate::default();
        let t0 = Instant::now();
        let admitted = (0..20)
            .filter(|k| rate.admit(t0 + Duration::from_millis(10 * k), 5.0))
            .count();
        assert_eq!(admitted, 5, "five within the first second");
        // A second later the window has room again.
        assert!(rate.admit(t0 + Duration::from_millis(1_001), 5.0));
    }
}
