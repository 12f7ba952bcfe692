//! Scenario text shared by the integration tests.
#![allow(dead_code)]

/// A scenario around a surveyed car at the origin. `uav` is the TOML of the `uav-1`
/// vehicle table (trajectory, sensors, pod) without its header.
pub fn scenario(duration_s: f64, wind: [f64; 3], uav: &str) -> String {
    format!(
        r#"
name = "test"
duration_s = {duration_s}
wind_ned_mps = [{}, {}, {}]
[origin]
lat_deg = 31.46
lon_deg = 104.68
alt_m = 520.0

[[vehicle]]
id = "car-1"
kind = "marker"
trajectory = {{ type = "static", position_m = [0.0, 0.0, 0.0] }}
gnss = {{ mode = "surveyed", rate_hz = 1.0 }}

[[vehicle]]
id = "uav-1"
{uav}
"#,
        wind[0], wind[1], wind[2]
    )
}

/// A noise-free fixed-wing pod whose streams all share the camera's stamps (50 Hz), so that
/// the engine's interpolation is exact and only the model itself is under test.
pub fn noise_free_uav(trajectory: &str, mount_deg: [f64; 3]) -> String {
    format!(
        r#"
kind = "fixed_wing"
angle_of_attack_deg = 2.0
trajectory = {trajectory}
attitude = {{ rate_hz = 50.0 }}
gnss = {{ rate_hz = 50.0 }}
[vehicle.pod]
mount_deg = [{}, {}, {}]
lever_arm_m = [0.8, -0.1, 0.25]
camera = {{ focal_length_m = 0.025, frame_rate_hz = 50.0 }}
gimbal = {{ rate_hz = 100.0, yaw_limits_deg = [-180.0, 180.0] }}
tracker = {{ target = "car-1", windows_s = [[1.0, 1000.0]] }}
"#,
        mount_deg[0], mount_deg[1], mount_deg[2]
    )
}
