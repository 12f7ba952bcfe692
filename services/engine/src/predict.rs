//! A vehicle's pose predicted to the moment a command acts.
//!
//! A gimbal command computed from the newest samples is already late by their age: the
//! link latency, plus up to one sample period (GNSS arrives at 5–10 Hz). At 50 m/s and
//! 2 km a 0.2 s old position alone turns the line of sight by 0.3°, which is more than
//! the calibration corrects on a well-mounted pod. So the position is carried forward
//! with the GNSS velocity and the attitude with its rate over the last
//! [`PredictLimits::rate_baseline_s`], over at most [`PredictLimits::max_extrapolation_s`].

use std::collections::VecDeque;

use nalgebra::{UnitQuaternion, Vector3};

use crate::compensate::VehiclePose;
use crate::geodesy::Geodetic;

/// How far a prediction may reach.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PredictLimits {
    /// Samples older than this make the prediction fail, seconds (default 1.0): the
    /// link is down and no command should be sent.
    pub max_age_s: f64,
    /// Extrapolation beyond this is clamped, seconds (default 0.5): velocity and rate
    /// are not constant for longer.
    pub max_extrapolation_s: f64,
    /// The attitude rate is the rotation over at least this long, seconds (default
    /// 0.05): between consecutive samples 0.01° of noise would be a 0.7°/s rate at
    /// 50 Hz, while over 50 ms the angular acceleration of a manoeuvre adds less.
    pub rate_baseline_s: f64,
    /// Attitude samples further apart than this give no rate, seconds (default 0.5):
    /// the rotation between them is no longer one rate.
    pub max_rate_baseline_s: f64,
}

impl Default for PredictLimits {
    fn default() -> Self {
        Self {
            max_age_s: 1.0,
            max_extrapolation_s: 0.5,
            rate_baseline_s: 0.05,
            max_rate_baseline_s: 0.5,
        }
    }
}

/// Why no pose could be predicted.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum PredictError {
    /// No attitude sample yet.
    #[error("no attitude received yet")]
    NoAttitude,
    /// No position sample yet.
    #[error("no position received yet")]
    NoPosition,
    /// The newest attitude is older than [`PredictLimits::max_age_s`].
    #[error("the attitude is {age_s:.2} s old (limit {limit_s} s)")]
    StaleAttitude {
        /// Its age, seconds.
        age_s: f64,
        /// The limit, seconds.
        limit_s: f64,
    },
    /// The newest position is older than [`PredictLimits::max_age_s`].
    #[error("the position is {age_s:.2} s old (limit {limit_s} s)")]
    StalePosition {
        /// Its age, seconds.
        age_s: f64,
        /// The limit, seconds.
        limit_s: f64,
    },
}

/// A predicted pose and how far it was carried.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Predicted {
    /// The pose at the requested time.
    pub pose: VehiclePose,
    /// Age of the newest attitude sample at that time, seconds (negative: the sample is
    /// newer than the requested time).
    pub attitude_age_s: f64,
    /// Age of the newest position sample at that time, seconds.
    pub position_age_s: f64,
}

/// The newest samples of one vehicle (stamps in ns since the Unix epoch).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PosePredictor {
    /// Newest last, at most [`ATTITUDE_HISTORY`] samples.
    attitudes: VecDeque<(u64, UnitQuaternion<f64>)>,
    position: Option<(u64, Geodetic, Option<Vector3<f64>>)>,
    /// Pod centre relative to the antenna, body axes, metres.
    pub lever_arm_body_m: Vector3<f64>,
}

/// Attitude samples kept: 1 s at 64 Hz, enough for any sensible rate baseline.
const ATTITUDE_HISTORY: usize = 64;

fn seconds(from_ns: u64, to_ns: u64) -> f64 {
    (i128::from(to_ns) - i128::from(from_ns)) as f64 * 1e-9
}

impl PosePredictor {
    /// Records an attitude `R_body_ned`; one not newer than the newest is ignored
    /// (a reordered datagram).
    pub fn push_attitude(&mut self, stamp_ns: u64, body_from_ned: UnitQuaternion<f64>) {
        if self.attitudes.back().is_some_and(|(t, _)| stamp_ns <= *t) {
            return;
        }
        if self.attitudes.len() == ATTITUDE_HISTORY {
            self.attitudes.pop_front();
        }
        self.attitudes.push_back((stamp_ns, body_from_ned));
    }

    /// Records an antenna position and, if known, its velocity (NED, m/s).
    pub fn push_position(
        &mut self,
        stamp_ns: u64,
        antenna: Geodetic,
        vel_ned_mps: Option<Vector3<f64>>,
    ) {
        if self.position.is_some_and(|(t, _, _)| stamp_ns <= t) {
            return;
        }
        self.position = Some((stamp_ns, antenna, vel_ned_mps));
    }

    /// Stamp of the newest attitude, if any.
    pub fn attitude_stamp_ns(&self) -> Option<u64> {
        self.attitudes.back().map(|(t, _)| *t)
    }

    /// The rate increment per second (left, body rates), over the newest sample at least
    /// `rate_baseline_s` older than the newest (or the oldest kept, if none is).
    fn rate(&self, limits: &PredictLimits) -> Option<Vector3<f64>> {
        let &(t_last, last) = self.attitudes.back()?;
        let baseline = |t: u64| seconds(t, t_last);
        let &(t_prev, prev) = self
            .attitudes
            .iter()
            .rev()
            .skip(1)
            .find(|(t, _)| baseline(*t) >= limits.rate_baseline_s)
            .or_else(|| self.attitudes.front())?;
        let baseline_s = baseline(t_prev);
        (baseline_s > 0.0 && baseline_s <= limits.max_rate_baseline_s)
            .then(|| (last * prev.inverse()).scaled_axis() / baseline_s)
    }

    /// The pose at `at_ns`.
    pub fn predict(&self, at_ns: u64, limits: &PredictLimits) -> Result<Predicted, PredictError> {
        let &(t_att, last) = self.attitudes.back().ok_or(PredictError::NoAttitude)?;
        let (t_pos, antenna, velocity) = self.position.ok_or(PredictError::NoPosition)?;
        let attitude_age_s = seconds(t_att, at_ns);
        if attitude_age_s > limits.max_age_s {
            return Err(PredictError::StaleAttitude {
                age_s: attitude_age_s,
                limit_s: limits.max_age_s,
            });
        }
        let position_age_s = seconds(t_pos, at_ns);
        if position_age_s > limits.max_age_s {
            return Err(PredictError::StalePosition {
                age_s: position_age_s,
                limit_s: limits.max_age_s,
            });
        }
        let clamp = |h: f64| h.clamp(-limits.max_extrapolation_s, limits.max_extrapolation_s);

        // Body rates are what a gyro holds constant, and a constant body rate makes the
        // left increment R(t2)·R(t1)ᵀ the same over every equal interval: carry it on.
        let body_from_ned = match self.rate(limits) {
            Some(rate) => UnitQuaternion::from_scaled_axis(rate * clamp(attitude_age_s)) * last,
            None => last,
        };
        let antenna = match velocity {
            Some(v) => antenna.offset_ned(&(v * clamp(position_age_s))),
            None => antenna,
        };
        Ok(Predicted {
            pose: VehiclePose {
                antenna,
                body_from_ned,
                lever_arm_body_m: self.lever_arm_body_m,
            },
            attitude_age_s,
            position_age_s,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geodesy::GeodesyModel;

    const T0: u64 = 1_780_000_000_000_000_000;
    const MS: u64 = 1_000_000;

    fn at(t_s: f64) -> u64 {
        T0 + (t_s * 1e9).round() as u64
    }

    /// A constant body rate: R(t) = exp(−ω t) R0 in the left-increment form.
    fn spinning(t_s: f64) -> UnitQuaternion<f64> {
        let increment = Vector3::new(0.3, -0.2, 0.5); // rad/s
        UnitQuaternion::from_scaled_axis(increment * t_s)
            * UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3)
    }

    #[test]
    fn a_constant_rate_and_velocity_are_carried_forward_exactly() {
        let mut p = PosePredictor::default();
        p.push_attitude(at(0.0), spinning(0.0));
        p.push_attitude(at(0.02), spinning(0.02));
        let start = Geodetic::from_degrees(31.0, 104.0, 900.0);
        let v = Vector3::new(40.0, -30.0, 2.0);
        p.push_position(at(0.0), start, Some(v));
        let out = p.predict(at(0.22), &PredictLimits::default()).unwrap();
        let angle = out.pose.body_from_ned.angle_to(&spinning(0.22));
        assert!(angle < 1e-12, "attitude off by {angle} rad");
        let moved = start.ned_to(&out.pose.antenna, GeodesyModel::Wgs84);
        assert!((moved - v * 0.22).norm() < 1e-6, "{moved:?}");
        assert!((out.attitude_age_s - 0.2).abs() < 1e-9);
        assert!((out.position_age_s - 0.22).abs() < 1e-9);
    }

    #[test]
    fn extrapolation_is_clamped_and_stale_samples_refused() {
        let mut p = PosePredictor::default();
        assert_eq!(
            p.predict(at(0.0), &PredictLimits::default()),
            Err(PredictError::NoAttitude)
        );
        p.push_attitude(at(0.0), spinning(0.0));
        p.push_attitude(at(0.02), spinning(0.02));
        assert_eq!(
            p.predict(at(0.0), &PredictLimits::default()),
            Err(PredictError::NoPosition)
        );
        let start = Geodetic::from_degrees(31.0, 104.0, 900.0);
        p.push_position(at(0.0), start, Some(Vector3::new(10.0, 0.0, 0.0)));
        let limits = PredictLimits {
            max_extrapolation_s: 0.1,
            ..PredictLimits::default()
        };
        let out = p.predict(at(0.9), &limits).unwrap();
        assert!(out.pose.body_from_ned.angle_to(&spinning(0.12)) < 1e-12);
        let moved = start.ned_to(&out.pose.antenna, GeodesyModel::Wgs84);
        assert!((moved.x - 1.0).abs() < 1e-6, "{moved:?}");
        assert!(matches!(
            p.predict(at(1.5), &limits),
            Err(PredictError::StaleAttitude { .. })
        ));
        p.push_attitude(at(1.5), spinning(1.5));
        assert!(matches!(
            p.predict(at(1.5), &limits),
            Err(PredictError::StalePosition { .. })
        ));
    }

    #[test]
    fn the_rate_is_taken_over_the_baseline_not_between_neighbours() {
        // A still vehicle sampled at 100 Hz, one sample (the second newest) 0.01° off in
        // roll: between neighbours that is a 1°/s rate, 0.1° after 0.1 s; over the 50 ms
        // baseline it is no rate at all.
        let mut p = PosePredictor::default();
        p.push_position(at(0.0), Geodetic::from_degrees(31.0, 104.0, 900.0), None);
        let still = spinning(0.0);
        for k in 0..=20u32 {
            let noise = if k == 19 { 0.01f64.to_radians() } else { 0.0 };
            let q = UnitQuaternion::from_euler_angles(noise, 0.0, 0.0) * still;
            p.push_attitude(at(f64::from(k) * 0.01), q);
        }
        let out = p.predict(at(0.3), &PredictLimits::default()).unwrap();
        let off = out.pose.body_from_ned.angle_to(&still);
        assert!(off < 1e-12, "extrapolated the noise: {off} rad");
    }

    #[test]
    fn no_rate_across_a_gap_and_reordered_samples_are_ignored() {
        let mut p = PosePredictor::default();
        p.push_position(at(0.0), Geodetic::from_degrees(31.0, 104.0, 900.0), None);
        p.push_attitude(at(0.0), spinning(0.0));
        p.push_attitude(at(0.8), spinning(0.8)); // a dropout: no rate over 0.8 s
        let out = p.predict(at(0.9), &PredictLimits::default()).unwrap();
        assert!(out.pose.body_from_ned.angle_to(&spinning(0.8)) < 1e-12);
        // An older datagram arriving late changes nothing.
        p.push_attitude(at(0.0) + 400 * MS, spinning(5.0));
        assert_eq!(p.attitude_stamp_ns(), Some(at(0.8)));
        let again = p.predict(at(0.9), &PredictLimits::default()).unwrap();
        assert_eq!(again, out);
    }
}
