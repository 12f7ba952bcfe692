//! Pinhole camera model of MODEL.md step 1: `P_cam = (1, (u − c_u)·s_u/f, (v − c_v)·s_v/f)`.

use boresight_schemas::Camera;
use nalgebra::{Unit, Vector3};

/// Intrinsics of a pod camera (lens distortion is assumed corrected upstream).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CameraModel {
    /// Focal length, metres.
    pub focal_length_m: f64,
    /// Pixel pitch along u and v, metres.
    pub pixel_pitch_m: [f64; 2],
    /// Image size, pixels (width, height).
    pub resolution_px: [u32; 2],
    /// Principal point, pixels, (0,0) = centre of the top-left pixel.
    pub principal_point_px: [f64; 2],
}

impl From<&Camera> for CameraModel {
    fn from(c: &Camera) -> Self {
        Self {
            focal_length_m: c.focal_length_m,
            pixel_pitch_m: c.pixel_pitch_m,
            resolution_px: c.resolution_px,
            principal_point_px: c.principal_point_px,
        }
    }
}

impl CameraModel {
    /// Whether a pixel lies on the sensor (pixel centres run from 0 to n − 1).
    pub fn contains(&self, pixel: [f64; 2]) -> bool {
        (-0.5..=f64::from(self.resolution_px[0]) - 0.5).contains(&pixel[0])
            && (-0.5..=f64::from(self.resolution_px[1]) - 0.5).contains(&pixel[1])
    }

    /// Unit ray through `pixel`, camera frame (X optical axis, Y image right, Z image down).
    pub fn ray_cam(&self, pixel: [f64; 2]) -> Unit<Vector3<f64>> {
        Unit::new_normalize(Vector3::new(
            1.0,
            (pixel[0] - self.principal_point_px[0]) * self.pixel_pitch_m[0] / self.focal_length_m,
            (pixel[1] - self.principal_point_px[1]) * self.pixel_pitch_m[1] / self.focal_length_m,
        ))
    }

    /// The pixel a camera-frame direction projects to, if it lies in front of the camera.
    pub fn project(&self, direction_cam: &Vector3<f64>) -> Option<[f64; 2]> {
        if direction_cam.x <= 0.0 {
            return None;
        }
        Some([
            self.principal_point_px[0]
                + direction_cam.y / direction_cam.x * self.focal_length_m / self.pixel_pitch_m[0],
            self.principal_point_px[1]
                + direction_cam.z / direction_cam.x * self.focal_length_m / self.pixel_pitch_m[1],
        ])
    }

    /// Angle subtended by one pixel at the image centre, radians (mean of u and v).
    pub fn pixel_angle_rad(&self) -> f64 {
        0.5 * (self.pixel_pitch_m[0] + self.pixel_pitch_m[1]) / self.focal_length_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_inverts_ray() {
        let cam = CameraModel {
            focal_length_m: 0.025,
            pixel_pitch_m: [2.9e-6, 2.9e-6],
            resolution_px: [1920, 1080],
            principal_point_px: [959.5, 539.5],
        };
        let pixel = [1003.2, 551.7];
        let back = cam.project(&cam.ray_cam(pixel)).unwrap_or([f64::NAN; 2]);
        assert!((back[0] - pixel[0]).abs() < 1e-9 && (back[1] - pixel[1]).abs() < 1e-9);
        // Right of centre is +Y, below centre is +Z.
        let r = cam.ray_cam([1500.0, 900.0]);
        assert!(r.y > 0.0 && r.z > 0.0);
        assert!(cam.project(&Vector3::new(-1.0, 0.0, 0.0)).is_none());
        assert!(cam.contains([-0.5, 1079.5]) && !cam.contains([1920.0, 0.0]));
    }
}
