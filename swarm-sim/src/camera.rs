//! The forward model: where a target appears in the image (MODEL.md steps 1–5, inverted).

use nalgebra::{Matrix3, Vector3};

use crate::geodesy::{Geodetic, los_ned_m};

/// Pinhole camera intrinsics.
#[derive(Clone, Copy, Debug)]
pub struct Intrinsics {
    /// Focal length, m.
    pub focal_length_m: f64,
    /// Pixel pitch (u, v), m.
    pub pixel_pitch_m: [f64; 2],
    /// Image size (u, v), px.
    pub resolution_px: [u32; 2],
    /// Principal point (u, v), px.
    pub principal_point_px: [f64; 2],
}

impl Intrinsics {
    /// Pixel of a direction in the camera frame (x = optical axis), or `None` behind the camera.
    pub fn project(&self, dir_cam: &Vector3<f64>) -> Option<[f64; 2]> {
        if dir_cam.x <= 1e-9 {
            return None;
        }
        let u = self.principal_point_px[0]
            + dir_cam.y / dir_cam.x * self.focal_length_m / self.pixel_pitch_m[0];
        let v = self.principal_point_px[1]
            + dir_cam.z / dir_cam.x * self.focal_length_m / self.pixel_pitch_m[1];
        Some([u, v])
    }

    /// Unit ray of a pixel in the camera frame (MODEL.md step 1).
    pub fn ray(&self, pixel: [f64; 2]) -> Vector3<f64> {
        Vector3::new(
            1.0,
            (pixel[0] - self.principal_point_px[0]) * self.pixel_pitch_m[0] / self.focal_length_m,
            (pixel[1] - self.principal_point_px[1]) * self.pixel_pitch_m[1] / self.focal_length_m,
        )
        .normalize()
    }

    /// Whether a pixel centre lies on the sensor (pixel centres run 0..=size−1; half a
    /// pixel of margin on each side).
    pub fn contains(&self, pixel: [f64; 2]) -> bool {
        pixel[0] >= -0.5
            && pixel[1] >= -0.5
            && pixel[0] <= f64::from(self.resolution_px[0]) - 0.5
            && pixel[1] <= f64::from(self.resolution_px[1]) - 0.5
    }
}

/// Line of sight from the pod centre to the target in the body frame (MODEL.md steps 3–4),
/// not normalised.
pub fn los_body_m(
    vehicle: &Geodetic,
    body_from_ned: &Matrix3<f64>,
    lever_arm_body_m: &Vector3<f64>,
    target: &Geodetic,
) -> Vector3<f64> {
    body_from_ned * los_ned_m(vehicle, target) - lever_arm_body_m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_and_ray_are_inverse() {
        let cam = Intrinsics {
            focal_length_m: 0.025,
            pixel_pitch_m: [2.9e-6, 2.9e-6],
            resolution_px: [1920, 1080],
            principal_point_px: [959.5, 539.5],
        };
        let dir = Vector3::new(1.0, 0.02, -0.01).normalize();
        let px = cam.project(&dir).unwrap_or([f64::NAN; 2]);
        assert!((cam.ray(px) - dir).norm() < 1e-12);
        // 0.02 rad right at 25 mm / 2.9 µm is 172.4 px right of centre.
        assert!((px[0] - 959.5 - 0.02 * 0.025 / 2.9e-6).abs() < 1e-9);
        assert!(cam.project(&Vector3::new(-1.0, 0.0, 0.0)).is_none());
    }
}
