//! Constructors of the scenario types, for code that builds scenarios instead of reading
//! them from a file (the experiments, the tests).
//!
//! Each constructor deserialises the smallest table of its type (the required fields
//! only), so every field it leaves out takes serde's default: the value a scenario file
//! that leaves the key out gets, and it stays so when a field or a default changes.
//! Callers set the rest with struct-update syntax:
//! `GnssSpec { sigma_m: 0.3, ..GnssSpec::moving(5.0) }`.
//!
//! These constructors take no text and no user input: their tables are fixed in the code,
//! so a table that does not deserialise is a programming error, caught by this module's
//! tests, and panics.

use serde::Serialize;
use serde::de::DeserializeOwned;
use toml::{Table, Value};

use crate::scenario::{
    AttitudeSpec, CameraSpec, GimbalSpec, GnssMode, GnssSpec, Origin, PodSpec, Scenario,
    TrackerSpec, TrajectorySpec, VehicleKind, VehicleSpec,
};

/// `T` from a table of `entries`, every other field at its serde default.
fn from_table<T: DeserializeOwned>(what: &str, entries: Vec<(&str, Value)>) -> T {
    let table: Table = entries
        .into_iter()
        .map(|(key, value)| (key.to_string(), value))
        .collect();
    table
        .try_into()
        .unwrap_or_else(|e| panic!("{what} from its smallest table: {e}"))
}

/// A scenario value as TOML, to nest it in a table. The scenario types serialise to
/// TOML (`Scenario::to_toml` writes every one of them).
fn value(what: &str, x: &impl Serialize) -> Value {
    Value::try_from(x).unwrap_or_else(|e| panic!("{what} as a TOML value: {e}"))
}

fn text(s: &str) -> Value {
    Value::String(s.to_string())
}

impl Scenario {
    /// A scenario with no vehicles yet, every optional key at its default: the start time,
    /// no wind, the default tick. Push its vehicles before simulating (validation asks for
    /// at least one).
    pub fn new(name: &str, duration_s: f64, origin: Origin) -> Self {
        from_table(
            "Scenario",
            vec![
                ("name", text(name)),
                ("duration_s", Value::Float(duration_s)),
                ("origin", value("Origin", &origin)),
                ("vehicle", Value::Array(Vec::new())),
            ],
        )
    }
}

impl Origin {
    /// The WGS84 origin at latitude and longitude (degrees) and ellipsoidal height (m).
    pub fn new(lat_deg: f64, lon_deg: f64, alt_m: f64) -> Self {
        from_table(
            "Origin",
            vec![
                ("lat_deg", Value::Float(lat_deg)),
                ("lon_deg", Value::Float(lon_deg)),
                ("alt_m", Value::Float(alt_m)),
            ],
        )
    }
}

impl VehicleSpec {
    /// A vehicle with no sensors (no GNSS, attitude or pod), no angle of attack and no
    /// sideslip.
    pub fn new(id: &str, kind: VehicleKind, trajectory: TrajectorySpec) -> Self {
        from_table(
            "VehicleSpec",
            vec![
                ("id", text(id)),
                ("kind", value("VehicleKind", &kind)),
                ("trajectory", value("TrajectorySpec", &trajectory)),
            ],
        )
    }
}

impl GnssSpec {
    /// A moving receiver at `rate_hz`, error-free until its errors are set.
    pub fn moving(rate_hz: f64) -> Self {
        from_table("GnssSpec", vec![("rate_hz", Value::Float(rate_hz))])
    }

    /// A surveyed point re-announced at `rate_hz`, with a survey error of `sigma_m` per
    /// axis (drawn once).
    pub fn surveyed(rate_hz: f64, sigma_m: f64) -> Self {
        from_table(
            "GnssSpec",
            vec![
                ("mode", value("GnssMode", &GnssMode::Surveyed)),
                ("rate_hz", Value::Float(rate_hz)),
                ("sigma_m", Value::Float(sigma_m)),
            ],
        )
    }
}

impl AttitudeSpec {
    /// Noise-free, unbiased heading output at `rate_hz`.
    pub fn new(rate_hz: f64) -> Self {
        from_table("AttitudeSpec", vec![("rate_hz", Value::Float(rate_hz))])
    }
}

impl PodSpec {
    /// A pod installed at `mount_deg` (`[yaw, pitch, roll]`, degrees) on the GNSS antenna
    /// (no lever arm; the log reports the true one).
    pub fn new(
        mount_deg: [f64; 3],
        camera: CameraSpec,
        gimbal: GimbalSpec,
        tracker: TrackerSpec,
    ) -> Self {
        from_table(
            "PodSpec",
            vec![
                ("mount_deg", value("mount_deg", &mount_deg)),
                ("camera", value("CameraSpec", &camera)),
                ("gimbal", value("GimbalSpec", &gimbal)),
                ("tracker", value("TrackerSpec", &tracker)),
            ],
        )
    }
}

impl CameraSpec {
    /// The default sensor (pixel pitch, resolution, 60 Hz, centred principal point) behind
    /// a lens of `focal_length_m`, reported as it is.
    pub fn new(focal_length_m: f64) -> Self {
        from_table(
            "CameraSpec",
            vec![("focal_length_m", Value::Float(focal_length_m))],
        )
    }
}

impl Default for GimbalSpec {
    /// The default gimbal of a scenario file's `gimbal = {}`.
    fn default() -> Self {
        from_table("GimbalSpec", Vec::new())
    }
}

impl Default for TrackerSpec {
    /// A noise-free tracker with no target yet (validation asks for a `target` or a
    /// `schedule`).
    fn default() -> Self {
        from_table("TrackerSpec", Vec::new())
    }
}

impl TrackerSpec {
    /// A noise-free tracker locked on `target` for the whole run.
    pub fn tracking(target: &str) -> Self {
        from_table("TrackerSpec", vec![("target", text(target))])
    }
}

#[cfg(test)]
mod tests {
    use serde::de::DeserializeOwned;

    use crate::scenario::{
        AttitudeSpec, CameraSpec, GimbalSpec, GnssMode, GnssSpec, Origin, PodSpec, Scenario,
        TrackerSpec, TrajectorySpec, TurnDirection, VehicleKind, VehicleSpec,
    };

    /// `T` as a scenario file writes it.
    fn parsed<T: DeserializeOwned>(text: &str) -> T {
        toml::from_str(text).expect("the test's table parses")
    }

    /// Debug prints every field with full f64 precision, the sign of a zero included.
    fn same(built: &impl std::fmt::Debug, read: &impl std::fmt::Debug) {
        assert_eq!(format!("{built:?}"), format!("{read:?}"));
    }

    #[test]
    fn scenario_new_is_the_table_of_name_duration_origin_and_no_vehicle() {
        let built = Scenario::new("s", 12.5, Origin::new(31.46, 104.68, 520.0));
        let read: Scenario = parsed(
            "name = \"s\"\nduration_s = 12.5\nvehicle = []\n\
             [origin]\nlat_deg = 31.46\nlon_deg = 104.68\nalt_m = 520.0\n",
        );
        same(&built, &read);
        assert_eq!(built.start_unix_ns, crate::scenario::DEFAULT_START_UNIX_NS);
        assert_eq!(built.tick_s, 0.001);
        assert_eq!(built.wind_ned_mps, [0.0; 3]);
    }

    #[test]
    fn origin_new_is_its_table() {
        same(
            &Origin::new(-1.5, 2.25, -0.0),
            &parsed::<Origin>("lat_deg = -1.5\nlon_deg = 2.25\nalt_m = -0.0"),
        );
    }

    #[test]
    fn vehicle_new_is_the_table_of_id_kind_and_trajectory() {
        let built = VehicleSpec::new(
            "uav-1",
            VehicleKind::FixedWing,
            TrajectorySpec::Orbit {
                centre_m: [0.0, 0.0, 200.0],
                radius_m: 450.0,
                speed_mps: 25.0,
                direction: TurnDirection::Ccw,
                start_bearing_deg: 10.0,
            },
        );
        let read: VehicleSpec = parsed(
            "id = \"uav-1\"\nkind = \"fixed_wing\"\n\
             trajectory = { type = \"orbit\", centre_m = [0.0, 0.0, 200.0], radius_m = 450.0, \
             speed_mps = 25.0, direction = \"ccw\", start_bearing_deg = 10.0 }",
        );
        same(&built, &read);
        assert!(built.gnss.is_none() && built.attitude.is_none() && built.pod.is_none());
    }

    #[test]
    fn vehicle_new_keeps_a_trajectory_without_its_optional_keys() {
        let built = VehicleSpec::new(
            "uav-1",
            VehicleKind::Rotary,
            TrajectorySpec::VerticalTakeoff {
                start_m: [0.0, 0.0, 0.5],
                climb_rate_mps: 3.0,
                climb_height_m: 60.0,
                egress_course_deg: 90.0,
                egress_accel_mps2: 2.0,
                egress_speed_mps: 12.0,
                yaw_deg: None,
            },
        );
        let read: VehicleSpec = parsed(
            "id = \"uav-1\"\nkind = \"rotary\"\n\
             trajectory = { type = \"vertical_takeoff\", start_m = [0.0, 0.0, 0.5], \
             climb_rate_mps = 3.0, climb_height_m = 60.0, egress_course_deg = 90.0, \
             egress_accel_mps2 = 2.0, egress_speed_mps = 12.0 }",
        );
        same(&built, &read);
    }

    #[test]
    fn gnss_moving_and_surveyed_are_their_tables() {
        let moving = GnssSpec::moving(5.0);
        same(&moving, &parsed::<GnssSpec>("rate_hz = 5.0"));
        assert_eq!(moving.mode, GnssMode::Moving);
        assert_eq!(moving.tau_s, 60.0);
        assert_eq!(moving.vertical_scale, 1.0);
        let surveyed = GnssSpec::surveyed(1.0, 0.05);
        same(
            &surveyed,
            &parsed::<GnssSpec>("mode = \"surveyed\"\nrate_hz = 1.0\nsigma_m = 0.05"),
        );
        assert_eq!(surveyed.mode, GnssMode::Surveyed);
    }

    #[test]
    fn attitude_new_is_its_table() {
        same(
            &AttitudeSpec::new(50.0),
            &parsed::<AttitudeSpec>("rate_hz = 50.0"),
        );
    }

    #[test]
    fn camera_new_is_its_table() {
        let built = CameraSpec::new(0.025);
        same(&built, &parsed::<CameraSpec>("focal_length_m = 0.025"));
        assert_eq!(built.frame_rate_hz, 60.0);
        assert_eq!(built.resolution_px, [1920, 1080]);
    }

    #[test]
    fn gimbal_and_tracker_defaults_are_the_empty_table() {
        let gimbal = GimbalSpec::default();
        same(&gimbal, &parsed::<GimbalSpec>(""));
        assert_eq!(gimbal.rate_hz, 100.0);
        assert_eq!(gimbal.yaw_limits_deg, [-170.0, 170.0]);
        let tracker = TrackerSpec::default();
        same(&tracker, &parsed::<TrackerSpec>(""));
        assert!(tracker.target.is_none() && tracker.schedule.is_empty());
        assert_eq!(tracker.dropout_duration_s, 0.5);
    }

    #[test]
    fn tracking_is_the_table_of_its_target() {
        let built = TrackerSpec::tracking("car-1");
        same(&built, &parsed::<TrackerSpec>("target = \"car-1\""));
        assert_eq!(built.target.as_deref(), Some("car-1"));
    }

    #[test]
    fn pod_new_is_the_table_of_mount_camera_gimbal_and_tracker() {
        let built = PodSpec::new(
            [2.5, -1.8, 0.6],
            CameraSpec {
                phase_s: 0.002,
                ..CameraSpec::new(0.0072)
            },
            GimbalSpec {
                noise_deg: 0.01,
                ..GimbalSpec::default()
            },
            TrackerSpec {
                windows_s: vec![[1.0, 1000.0]],
                latency_s: 0.04,
                ..TrackerSpec::tracking("marker-1")
            },
        );
        let read: PodSpec = parsed(
            "mount_deg = [2.5, -1.8, 0.6]\n\
             camera = { focal_length_m = 0.0072, phase_s = 0.002 }\n\
             gimbal = { noise_deg = 0.01 }\n\
             tracker = { target = \"marker-1\", windows_s = [[1.0, 1000.0]], latency_s = 0.04 }",
        );
        same(&built, &read);
        assert_eq!(built.lever_arm_m, [0.0; 3]);
        assert!(built.reported_lever_arm_m.is_none());
    }

    /// The comparison these tests rest on tells a changed field apart.
    #[test]
    fn a_changed_field_is_told_apart() {
        let a = format!("{:?}", GimbalSpec::default());
        let b = format!(
            "{:?}",
            GimbalSpec {
                servo_damping: 0.8 + 1e-12,
                ..GimbalSpec::default()
            }
        );
        assert_ne!(a, b);
        let zero = format!("{:?}", Origin::new(0.0, 0.0, 0.0));
        let minus_zero = format!("{:?}", Origin::new(0.0, 0.0, -0.0));
        assert_ne!(zero, minus_zero);
    }
}
