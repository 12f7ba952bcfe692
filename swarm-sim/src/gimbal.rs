//! The pod's two-axis gimbal: a closed tracking loop with servo dynamics.
//!
//! The controller sees only what a real one sees: the tracker's (delayed, noisy) pixel,
//! converted to the target's pod-frame direction with the encoder angles of that frame.
//! It holds the last measured direction, extrapolated with an estimated rate (the
//! "extended state" of an ADRC-style observer, here a low-passed finite difference), and
//! a second-order, rate-limited servo follows it. The target therefore sits near the image
//! centre but not on it: lag, latency and noise leave a real servo deviation in the pixels.

use crate::rotation::wrap_pi;

/// Servo and limit parameters, SI.
#[derive(Clone, Copy, Debug)]
pub struct ServoParams {
    /// Natural frequency, rad/s.
    pub omega_rad_s: f64,
    /// Damping ratio.
    pub damping: f64,
    /// Slew-rate limit, rad/s.
    pub max_rate_rad_s: f64,
    /// Yaw limits, rad.
    pub yaw_limits_rad: [f64; 2],
    /// Pitch limits, rad.
    pub pitch_limits_rad: [f64; 2],
}

/// Gimbal state and controller memory.
#[derive(Clone, Debug)]
pub struct Gimbal {
    params: ServoParams,
    /// Angles (yaw, pitch) of `R_cam_pod`, rad.
    angle_rad: [f64; 2],
    rate_rad_s: [f64; 2],
    command_rad: [f64; 2],
    command_rate_rad_s: [f64; 2],
    command_time_s: f64,
    has_command: bool,
}

/// Time constant of the command-rate low-pass filter, s.
const RATE_FILTER_S: f64 = 0.3;

impl Gimbal {
    /// A gimbal at rest pointing at `angle_rad` (yaw, pitch).
    pub fn new(params: ServoParams, angle_rad: [f64; 2]) -> Self {
        let mut g = Self {
            params,
            angle_rad: [0.0; 2],
            rate_rad_s: [0.0; 2],
            command_rad: [0.0; 2],
            command_rate_rad_s: [0.0; 2],
            command_time_s: 0.0,
            has_command: false,
        };
        g.angle_rad = g.clamp(angle_rad);
        g.command_rad = g.angle_rad;
        g
    }

    fn clamp(&self, a: [f64; 2]) -> [f64; 2] {
        let p = &self.params;
        // Limits spanning the full circle mean a continuous (slip-ring) pan axis.
        let continuous = p.yaw_limits_rad[1] - p.yaw_limits_rad[0] >= std::f64::consts::TAU - 1e-9;
        [
            if continuous {
                wrap_pi(a[0])
            } else {
                a[0].clamp(p.yaw_limits_rad[0], p.yaw_limits_rad[1])
            },
            a[1].clamp(p.pitch_limits_rad[0], p.pitch_limits_rad[1]),
        ]
    }

    /// Current (yaw, pitch), rad.
    pub fn angle_rad(&self) -> [f64; 2] {
        self.angle_rad
    }

    /// A new measurement of where the target was (pod-frame azimuth, elevation) at `time_s`.
    pub fn measure(&mut self, time_s: f64, target_rad: [f64; 2]) {
        if self.has_command && time_s > self.command_time_s {
            let dt = time_s - self.command_time_s;
            let alpha = (dt / RATE_FILTER_S).min(1.0);
            for (axis, target) in target_rad.iter().enumerate() {
                let raw = wrap_pi(target - self.command_rad[axis]) / dt;
                self.command_rate_rad_s[axis] += alpha * (raw - self.command_rate_rad_s[axis]);
            }
        }
        self.command_rad = target_rad;
        self.command_time_s = time_s;
        self.has_command = true;
    }

    /// Points the loop at a direction with a known rate (acquisition from geocoordinates).
    pub fn hand_over(&mut self, time_s: f64, target_rad: [f64; 2], rate_rad_s: [f64; 2]) {
        self.command_rad = target_rad;
        self.command_rate_rad_s = rate_rad_s;
        self.command_time_s = time_s;
        self.has_command = true;
    }

    /// Integrates the servo over `dt_s` ending at `time_s` (semi-implicit Euler).
    pub fn step(&mut self, time_s: f64, dt_s: f64) {
        let p = self.params;
        let w = p.omega_rad_s;
        for axis in 0..2 {
            let ahead = time_s - self.command_time_s;
            let command = self.command_rad[axis] + self.command_rate_rad_s[axis] * ahead;
            let error = wrap_pi(command - self.angle_rad[axis]);
            let accel = w * w * error
                + 2.0 * p.damping * w * (self.command_rate_rad_s[axis] - self.rate_rad_s[axis]);
            self.rate_rad_s[axis] =
                (self.rate_rad_s[axis] + accel * dt_s).clamp(-p.max_rate_rad_s, p.max_rate_rad_s);
            self.angle_rad[axis] += self.rate_rad_s[axis] * dt_s;
        }
        let clamped = self.clamp(self.angle_rad);
        for (axis, c) in clamped.iter().enumerate() {
            if wrap_pi(*c - self.angle_rad[axis]).abs() > 1e-12 {
                self.rate_rad_s[axis] = 0.0;
            }
        }
        self.angle_rad = clamped;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn follows_a_ramp_with_small_lag_and_respects_limits() {
        let params = ServoParams {
            omega_rad_s: std::f64::consts::TAU * 2.0,
            damping: 0.8,
            max_rate_rad_s: 1.5,
            yaw_limits_rad: [-1.0, 1.0],
            pitch_limits_rad: [-1.5, 0.5],
        };
        let mut g = Gimbal::new(params, [0.0, 0.0]);
        let rate = 0.05;
        let dt = 0.001;
        for k in 1..=5000 {
            let t = k as f64 * dt;
            if k % 17 == 0 {
                g.measure(t, [rate * t, -0.3]);
            }
            g.step(t, dt);
        }
        let [yaw, pitch] = g.angle_rad();
        assert!((yaw - rate * 5.0).abs() < 1e-3, "yaw {yaw}");
        assert!((pitch + 0.3).abs() < 1e-3, "pitch {pitch}");
        g.measure(5.0, [3.0, 0.0]);
        for k in 1..=10000 {
            g.step(5.0 + k as f64 * dt, dt);
        }
        assert!(g.angle_rad()[0] <= 1.0);
    }
}
