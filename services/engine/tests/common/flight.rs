//! A message-level flight for pipeline tests: one UAV circling a cooperative target, its
//! streams at their own rates, every sample computed from the continuous truth at its own
//! stamp (so alignment errors show), pixels from the forward model of MODEL.md.

use boresight_engine::camera::CameraModel;
use boresight_engine::geodesy::{GeodesyModel, Geodetic};
use boresight_engine::rotation::{azimuth_elevation, from_euler_321};
use boresight_schemas::{Attitude, Camera, Geo, Gimbal, Message, Mount, Track, VehicleId};
use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

pub const T0_NS: u64 = 1_780_000_000_000_000_000;

pub struct Flight {
    /// Radians: the true 3-2-1 installation error.
    pub mount_rad: [f64; 3],
    pub lever_arm_m: [f64; 3],
    pub duration_s: f64,
    /// Attitude wobble amplitudes (yaw, pitch, roll), radians: zero is a steady orbit.
    pub wobble_rad: [f64; 3],
    pub pixel_sigma_px: f64,
    /// Target drives a circle of this radius at 5 m/s (0: static surveyed marker).
    pub target_circle_m: f64,
    pub seed: u64,
}

impl Default for Flight {
    fn default() -> Self {
        Self {
            mount_rad: [4f64.to_radians(), -8f64.to_radians(), 2f64.to_radians()],
            lever_arm_m: [0.8, 0.0, 0.2],
            duration_s: 60.0,
            wobble_rad: [0.5, 0.15, 0.3],
            pixel_sigma_px: 0.0,
            target_circle_m: 0.0,
            seed: 1,
        }
    }
}

pub fn camera() -> CameraModel {
    CameraModel {
        focal_length_m: 0.025,
        pixel_pitch_m: [2.9e-6, 2.9e-6],
        resolution_px: [1920, 1080],
        principal_point_px: [959.5, 539.5],
    }
}

fn id(s: &str) -> VehicleId {
    VehicleId::new(s).unwrap()
}

impl Flight {
    fn origin() -> Geodetic {
        Geodetic::from_degrees(31.46, 104.68, 500.0)
    }

    pub fn target_at(&self, t: f64) -> Geodetic {
        if self.target_circle_m == 0.0 {
            return Self::origin();
        }
        let w = 5.0 / self.target_circle_m;
        let r = self.target_circle_m;
        Self::origin().offset_ned(&Vector3::new(r * (w * t).cos() - r, r * (w * t).sin(), 0.0))
    }

    fn target_vel(&self, t: f64) -> Vector3<f64> {
        if self.target_circle_m == 0.0 {
            return Vector3::zeros();
        }
        let w = 5.0 / self.target_circle_m;
        Vector3::new(-5.0 * (w * t).sin(), 5.0 * (w * t).cos(), 0.0)
    }

    pub fn uav_at(&self, t: f64) -> Geodetic {
        let (r, h, w) = (800.0, 600.0, 25.0 / 800.0);
        let a = w * t;
        Self::origin().offset_ned(&Vector3::new(r * a.cos(), r * a.sin(), -h))
    }

    fn attitude_at(&self, t: f64) -> [f64; 3] {
        let w = 25.0 / 800.0;
        let bank = (25.0f64 * 25.0 / (9.81 * 800.0)).atan();
        let [ay, ap, ar] = self.wobble_rad;
        [
            w * t + std::f64::consts::FRAC_PI_2 + ay * (0.21 * t).sin(),
            ap * (0.33 * t).sin(),
            bank + ar * (0.27 * t).sin(),
        ]
    }

    fn pod_from_body(&self) -> Rotation3<f64> {
        from_euler_321(self.mount_rad[0], self.mount_rad[1], self.mount_rad[2])
    }

    fn l_body_at(&self, t: f64) -> Vector3<f64> {
        let [y, p, r] = self.attitude_at(t);
        let l_ned = self
            .uav_at(t)
            .ned_to(&self.target_at(t), GeodesyModel::Wgs84);
        from_euler_321(y, p, r) * l_ned - Vector3::from(self.lever_arm_m)
    }

    /// Gimbal angles: pointing at the target with a slowly varying servo deviation.
    fn gimbal_at(&self, t: f64) -> [f64; 3] {
        let (az, el) = azimuth_elevation(&(self.pod_from_body() * self.l_body_at(t)));
        [
            az + 0.003 * (1.3 * t).sin(),
            el + 0.002 * (0.9 * t).cos(),
            0.0,
        ]
    }

    pub fn messages(&self) -> Vec<Message> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let noise = Normal::new(0.0, self.pixel_sigma_px.max(1e-300)).unwrap();
        let uav = id("uav-1");
        let ugv = id("ugv-1");
        // Signed arithmetic: samples start before t = 0.
        let stamp = |t: f64| (T0_NS as i128 + (t * 1e9).round() as i128) as u64;
        let cam = camera();
        let mut out = vec![
            Message::Camera(Camera {
                vehicle: uav.clone(),
                stamp_ns: 0,
                focal_length_m: cam.focal_length_m,
                pixel_pitch_m: cam.pixel_pitch_m,
                resolution_px: cam.resolution_px,
                principal_point_px: cam.principal_point_px,
            }),
            Message::Mount(Mount {
                vehicle: uav.clone(),
                stamp_ns: 0,
                lever_arm_m: self.lever_arm_m,
            }),
        ];
        let steps = |hz: f64| {
            (0..=((self.duration_s + 1.0) * hz) as usize).map(move |i| i as f64 / hz - 0.5)
        };
        for t in steps(50.0) {
            let [yaw_rad, pitch_rad, roll_rad] = self.attitude_at(t);
            let yaw_rad = boresight_engine::rotation::wrap_pi(yaw_rad);
            out.push(Message::Attitude(Attitude {
                vehicle: uav.clone(),
                stamp_ns: stamp(t),
                yaw_rad,
                pitch_rad,
                roll_rad,
            }));
        }
        for t in steps(100.0) {
            let [yaw_rad, pitch_rad, roll_rad] = self.gimbal_at(t);
            out.push(Message::Gimbal(Gimbal {
                vehicle: uav.clone(),
                stamp_ns: stamp(t),
                yaw_rad,
                pitch_rad,
                roll_rad,
            }));
        }
        for t in steps(5.0) {
            let p = self.uav_at(t);
            out.push(Message::Geo(Geo {
                vehicle: uav.clone(),
                stamp_ns: stamp(t),
                lat_deg: p.lat_rad.to_degrees(),
                lon_deg: p.lon_rad.to_degrees(),
                alt_m: p.alt_m,
                vel_ned_mps: None,
                h_acc_m: Some(1.0),
                v_acc_m: Some(1.5),
            }));
        }
        let target_steps: Vec<f64> = if self.target_circle_m == 0.0 {
            vec![0.0, 20.0, 40.0]
        } else {
            steps(2.0).collect()
        };
        for t in target_steps {
            let p = self.target_at(t);
            let v = self.target_vel(t);
            out.push(Message::Geo(Geo {
                vehicle: ugv.clone(),
                stamp_ns: stamp(t),
                lat_deg: p.lat_rad.to_degrees(),
                lon_deg: p.lon_rad.to_degrees(),
                alt_m: p.alt_m,
                vel_ned_mps: Some([v.x, v.y, v.z]),
                h_acc_m: Some(0.02),
                v_acc_m: Some(0.03),
            }));
        }
        let frames = (self.duration_s * 30.0) as usize;
        for i in 0..frames {
            let t = i as f64 / 30.0;
            let [gy, gp, gr] = self.gimbal_at(t);
            let dir = from_euler_321(gy, gp, gr) * self.pod_from_body() * self.l_body_at(t);
            let Some(mut pixel) = cam.project(&dir) else {
                continue;
            };
            if self.pixel_sigma_px > 0.0 {
                pixel[0] += noise.sample(&mut rng);
                pixel[1] += noise.sample(&mut rng);
            }
            out.push(Message::Track(Track {
                vehicle: uav.clone(),
                stamp_ns: stamp(t),
                target: ugv.clone(),
                pixel,
            }));
        }
        // Logs need not be ordered: shuffle deterministically.
        for i in (1..out.len()).rev() {
            let j = rng.random_range(0..=i);
            out.swap(i, j);
        }
        out
    }
}
