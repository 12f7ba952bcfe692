//! Each MAVLink message's mapping against values computed by hand from MODEL.md and the
//! message definitions.

use boresight_mavlink::datum::egm96_undulation_m;
use boresight_mavlink::mavlink::dialects::common::{
    ATTITUDE_DATA, ATTITUDE_QUATERNION_DATA, CAMERA_TRACKING_IMAGE_STATUS_DATA,
    CameraTrackingStatusFlags, FOLLOW_TARGET_DATA, GIMBAL_DEVICE_ATTITUDE_STATUS_DATA,
    GLOBAL_POSITION_INT_DATA, GPS_RAW_INT_DATA, GimbalDeviceErrorFlags, GimbalDeviceFlags,
    GpsFixType, HEARTBEAT_DATA, MavMessage, SYSTEM_TIME_DATA,
};
use boresight_mavlink::{Bridge, BridgeConfig, ConfigError};
use boresight_schemas::{Message, VehicleId};

const T0_NS: u64 = 1_780_000_000_000_000_000;
const BOOT_MS_AT_T0: u32 = 200_000;

/// The configuration of docs/MAVLINK.md, verbatim.
const DOC_CONFIG: &str = r#"
auto_name_peers = true
attitude_source = "auto"

[datum]
use_gps_raw_int = true
share_undulation = true
geoid_model = "egm96"
model_recompute_m = 500.0
when_unknown = "treat_msl_as_ellipsoid"
max_undulation_m = 120.0

[time]
smoothing = 8
reset_threshold_s = 0.2
max_link_latency_s = 1.0
clock_slack_s = 0.05
timesync_max_rtt_s = 0.2
prefer_timesync = false
assumed_link_latency_s = 0.0
require_clock_source = false

[[systems]]
system_id = 1
vehicle = "uav-1"
lever_arm_body_m = [0.6, 0.1, 0.35]
camera = { focal_length_m = 0.025, pixel_pitch_m = [2.9e-6, 2.9e-6], resolution_px = [1920, 1080] }
tracker = { component_id = 100, target = "ugv-1", latency_s = 0.05 }

[[systems.gimbals]]
component_id = 154
kind = { type = "joint_angles" }

[[systems.gimbals]]
component_id = 155
kind = { type = "horizon_stabilised", yaw_frame = "from_flags", reference_vehicle = "uav-1-earth" }

[[systems]]
system_id = 2
vehicle = "ugv-1"
"#;

fn config() -> BridgeConfig {
    toml::from_str(DOC_CONFIG).expect("the documented configuration parses")
}

/// A bridge whose UAV clock is known: boot ms `BOOT_MS_AT_T0` is T0.
fn bridge() -> Bridge {
    let mut b = Bridge::new(config()).expect("valid");
    let st = MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
        time_unix_usec: T0_NS / 1000,
        time_boot_ms: BOOT_MS_AT_T0,
    });
    let preamble = b.push(T0_NS + 10_000_000, 1, 1, &st);
    assert_eq!(
        preamble.len(),
        5,
        "camera+mount for uav-1 and uav-1-earth, mount for ugv-1"
    );
    b
}

fn id(s: &str) -> VehicleId {
    VehicleId::new(s).expect("valid id")
}

/// `[w, x, y, z]` of R_parent_child for 3-2-1 angles (radians), textbook formula.
fn q_of(yaw: f64, pitch: f64, roll: f64) -> [f32; 4] {
    let (sy, cy) = (yaw / 2.0).sin_cos();
    let (sp, cp) = (pitch / 2.0).sin_cos();
    let (sr, cr) = (roll / 2.0).sin_cos();
    [
        (cr * cp * cy + sr * sp * sy) as f32,
        (sr * cp * cy - cr * sp * sy) as f32,
        (cr * sp * cy + sr * cp * sy) as f32,
        (cr * cp * sy - sr * sp * cy) as f32,
    ]
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() < tol
}

#[test]
fn attitude_from_both_messages_agrees_and_is_stamped_by_system_time() {
    let mut b = bridge();
    let att = MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: BOOT_MS_AT_T0 + 500,
        roll: 0.1,
        pitch: -0.2,
        yaw: 2.5,
        ..Default::default()
    });
    let out = b.push(T0_NS + 530_000_000, 1, 1, &att);
    let Message::Attitude(a) = &out[0] else {
        panic!("{out:?}")
    };
    assert_eq!(
        a.stamp_ns,
        T0_NS + 500_000_000,
        "boot time via SYSTEM_TIME, no link delay"
    );
    assert!(close(a.yaw_rad, 2.5, 1e-6) && close(a.pitch_rad, -0.2, 1e-6));
    let [q1, q2, q3, q4] = q_of(2.5, -0.2, 0.1);
    let aq = MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
        time_boot_ms: BOOT_MS_AT_T0 + 520,
        q1,
        q2,
        q3,
        q4,
        ..Default::default()
    });
    let out = b.push(T0_NS + 540_000_000, 1, 1, &aq);
    let Message::Attitude(q) = &out[0] else {
        panic!("{out:?}")
    };
    assert!(close(q.yaw_rad, 2.5, 1e-6) && close(q.pitch_rad, -0.2, 1e-6));
    assert!(close(q.roll_rad, 0.1, 1e-6));
    // From now on ATTITUDE is a duplicate.
    assert!(
        b.push(T0_NS + 550_000_000, 1, 1, &att)
            .iter()
            .all(|m| !matches!(m, Message::Attitude(a) if a.vehicle == id("uav-1")))
    );
    assert_eq!(b.stats().dropped.get("attitude_duplicate"), Some(&1));
}

#[test]
fn tracker_point_becomes_pixels_stamped_at_receipt_minus_latency() {
    let mut b = bridge();
    let status = |x: f32, y: f32, flags| {
        MavMessage::CAMERA_TRACKING_IMAGE_STATUS(CAMERA_TRACKING_IMAGE_STATUS_DATA {
            point_x: x,
            point_y: y,
            rec_top_x: 0.2,
            rec_top_y: 0.4,
            rec_bottom_x: 0.4,
            rec_bottom_y: 0.6,
            tracking_status: flags,
            ..Default::default()
        })
    };
    let active = CameraTrackingStatusFlags::CAMERA_TRACKING_STATUS_FLAGS_ACTIVE;
    let out = b.push(T0_NS + 1_000_000_000, 1, 100, &status(0.5, 0.5, active));
    // One track for the vehicle, one for the reference frame of the horizon gimbal.
    assert_eq!(out.len(), 2);
    let Message::Track(t) = &out[0] else {
        panic!("{out:?}")
    };
    assert_eq!(t.stamp_ns, T0_NS + 950_000_000);
    assert_eq!(t.target, id("ugv-1"));
    assert_eq!(
        t.pixel,
        [959.5, 539.5],
        "the image centre is the principal point"
    );
    let out = b.push(T0_NS, 1, 100, &status(0.0, 1.0, active));
    let Message::Track(t) = &out[0] else { panic!() };
    assert_eq!(
        t.pixel,
        [-0.5, 1079.5],
        "the image edges are half a pixel outside centres"
    );
    let out = b.push(T0_NS, 1, 100, &status(f32::NAN, f32::NAN, active));
    let Message::Track(t) = &out[0] else { panic!() };
    assert!(
        close(t.pixel[0], 0.3 * 1920.0 - 0.5, 1e-3) && close(t.pixel[1], 0.5 * 1080.0 - 0.5, 1e-3)
    );
    assert!(
        b.push(
            T0_NS,
            1,
            100,
            &status(0.5, 0.5, CameraTrackingStatusFlags::empty())
        )
        .is_empty()
    );
    let coasting = active | CameraTrackingStatusFlags::CAMERA_TRACKING_STATUS_FLAGS_COASTING;
    assert!(
        b.push(T0_NS, 1, 100, &status(0.5, 0.5, coasting))
            .is_empty()
    );
    assert!(
        b.push(T0_NS, 1, 77, &status(0.5, 0.5, active)).is_empty(),
        "other component"
    );
    let d = &b.stats().dropped;
    assert_eq!(
        (d.get("track_not_active"), d.get("track_coasting")),
        (Some(&1), Some(&1))
    );
}

#[test]
fn gimbal_kinds_map_to_their_own_streams() {
    let mut b = bridge();
    let (gy, gp, gr) = (0.4, -0.6, 0.05);
    let status = |flags| {
        MavMessage::GIMBAL_DEVICE_ATTITUDE_STATUS(GIMBAL_DEVICE_ATTITUDE_STATUS_DATA {
            time_boot_ms: BOOT_MS_AT_T0 + 100,
            q: q_of(gy, gp, gr),
            flags,
            // The crate's Default for bitflags is the first flag, not empty: an at-limit
            // flag, which must not drop the status.
            failure_flags: GimbalDeviceErrorFlags::GIMBAL_DEVICE_ERROR_FLAGS_AT_PITCH_LIMIT,
            ..Default::default()
        })
    };
    // (a) joint angles: the vehicle's gimbal = the angles of R_cam_pod.
    let out = b.push(
        T0_NS + 120_000_000,
        1,
        154,
        &status(GimbalDeviceFlags::empty()),
    );
    let Message::Gimbal(g) = &out[0] else {
        panic!("{out:?}")
    };
    assert_eq!(g.vehicle, id("uav-1"));
    assert!(
        close(g.yaw_rad, gy, 1e-6) && close(g.pitch_rad, gp, 1e-6) && close(g.roll_rad, gr, 1e-6)
    );
    assert_eq!(
        g.stamp_ns,
        T0_NS + 100_000_000,
        "the gimbal borrows the autopilot's clock"
    );
    // (b) horizon-stabilised: the reference vehicle's gimbal, and its attitude follows
    // the frame the flags name: legacy YAW_LOCK = earth (identity), none = vehicle heading.
    let out = b.push(
        T0_NS + 120_000_000,
        1,
        155,
        &status(GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_YAW_LOCK),
    );
    let Message::Gimbal(g) = &out[0] else {
        panic!("{out:?}")
    };
    assert_eq!(g.vehicle, id("uav-1-earth"));
    let att = MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: BOOT_MS_AT_T0 + 140,
        roll: 0.3,
        pitch: 0.1,
        yaw: -1.0,
        ..Default::default()
    });
    let out = b.push(T0_NS + 150_000_000, 1, 1, &att);
    let refs: Vec<_> = out
        .iter()
        .filter_map(|m| match m {
            Message::Attitude(a) if a.vehicle == id("uav-1-earth") => Some(a.clone()),
            _ => None,
        })
        .collect();
    assert_eq!(refs.len(), 1);
    assert_eq!(
        (refs[0].yaw_rad, refs[0].pitch_rad, refs[0].roll_rad),
        (0.0, 0.0, 0.0)
    );
    b.push(
        T0_NS + 160_000_000,
        1,
        155,
        &status(GimbalDeviceFlags::empty()),
    );
    let out = b.push(T0_NS + 170_000_000, 1, 1, &att);
    let Some(Message::Attitude(r)) = out.iter().find(|m| m.vehicle() == &id("uav-1-earth")) else {
        panic!("{out:?}")
    };
    assert!(close(r.yaw_rad, -1.0, 1e-6) && r.pitch_rad == 0.0 && r.roll_rad == 0.0);
    assert_eq!(b.stats().events.get("gimbal_yaw_frame_switched"), Some(&1));
    // Unlisted gimbals and failing ones are dropped, never guessed.
    assert!(
        b.push(T0_NS, 1, 200, &status(GimbalDeviceFlags::empty()))
            .is_empty()
    );
    assert_eq!(b.stats().dropped.get("gimbal_unconfigured"), Some(&1));
    // ... and named by system and component, so the config lines can be given.
    assert_eq!(
        b.stats().unconfigured_components,
        std::collections::BTreeMap::from([((1, 200, "gimbal"), 1)])
    );
    // A system the config does not list: its gimbal is dropped under its system id.
    assert!(
        b.push(T0_NS, 9, 154, &status(GimbalDeviceFlags::empty()))
            .is_empty()
    );
    assert_eq!(
        b.stats().unmapped_systems,
        std::collections::BTreeMap::from([(9, 1)])
    );
}

#[test]
fn positions_use_the_gps_undulation_and_peers_become_targets() {
    let mut b = bridge();
    let gps = MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
        alt: 700_000,
        alt_ellipsoid: 669_000,
        fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
        h_acc: 300,
        v_acc: 500,
        ..Default::default()
    });
    b.push(T0_NS, 1, 1, &gps);
    let att = MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: BOOT_MS_AT_T0,
        yaw: std::f32::consts::FRAC_PI_2, // heading east
        ..Default::default()
    });
    b.push(T0_NS, 1, 1, &att);
    let pos = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        time_boot_ms: BOOT_MS_AT_T0 + 200,
        lat: 314_600_000,
        lon: 1_046_800_000,
        alt: 1_200_000,
        vx: 2500,
        vy: -100,
        vz: 50,
        ..Default::default()
    });
    let out = b.push(T0_NS + 230_000_000, 1, 1, &pos);
    let Message::Geo(g) = &out[0] else {
        panic!("{out:?}")
    };
    assert!(
        close(g.alt_m, 1200.0 - 31.0, 1e-9),
        "ellipsoidal = MSL + N, N = −31 m"
    );
    assert_eq!(g.vel_ned_mps, Some([25.0, -1.0, 0.5]));
    assert_eq!((g.h_acc_m, g.v_acc_m), (Some(0.3), Some(0.5)));
    assert!(close(g.lat_deg, 31.46, 1e-12));
    // The reference frame sits at the pod centre: heading east, the lever arm's 0.6 m
    // forward is 0.6 m east, its 0.1 m right is 0.1 m south, 0.35 m down is lower.
    let Message::Geo(pod) = &out[1] else {
        panic!("{out:?}")
    };
    assert_eq!(pod.vehicle, id("uav-1-earth"));
    let lat = 31.46f64.to_radians();
    let m_per_deg_lat = 110_861.0; // meridian arc near 31.46°, ±5 m
    let m_per_deg_lon = 95_064.0 * lat.cos() / 31.46f64.to_radians().cos();
    assert!(close(
        (pod.lat_deg - g.lat_deg) * m_per_deg_lat,
        -0.1,
        0.002
    ));
    assert!(close((pod.lon_deg - g.lon_deg) * m_per_deg_lon, 0.6, 0.003));
    assert!(close(pod.alt_m - g.alt_m, -0.35, 1e-4));
    // A peer with no GPS_RAW_INT of its own gets EGM96 at its fix (the model's own
    // accuracy is tested against NGA's values in `datum`).
    let peer = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        time_boot_ms: 5_000,
        lat: 314_610_000,
        lon: 1_046_810_000,
        alt: 500_000,
        ..Default::default()
    });
    let out = b.push(T0_NS + 250_000_000, 7, 1, &peer);
    let Message::Geo(p) = &out[0] else {
        panic!("{out:?}")
    };
    assert_eq!(p.vehicle, id("mav-7"));
    let n = egm96_undulation_m(31.461, 104.681);
    assert!(
        close(p.alt_m, 500.0 + n, 1e-9),
        "{} vs {}",
        p.alt_m,
        500.0 + n
    );
    assert_eq!(b.stats().datum.get("egm96"), Some(&1));
    assert_eq!(
        p.stamp_ns,
        T0_NS + 250_000_000,
        "no clock source: the receipt bound"
    );
    // FOLLOW_TARGET from a listed system is that vehicle's position.
    let follow = MavMessage::FOLLOW_TARGET(FOLLOW_TARGET_DATA {
        timestamp: 0,
        est_capabilities: 0b11,
        lat: 314_620_000,
        lon: 1_046_820_000,
        alt: 480.0,
        vel: [1.0, 2.0, 0.0],
        position_cov: [0.5, 0.8, 0.0],
        ..Default::default()
    });
    let out = b.push(T0_NS + 260_000_000, 2, 1, &follow);
    let Message::Geo(f) = &out[0] else {
        panic!("{out:?}")
    };
    assert_eq!(f.vehicle, id("ugv-1"));
    assert!(close(
        f.alt_m,
        480.0 + egm96_undulation_m(31.462, 104.682),
        1e-9
    ));
    assert_eq!(
        (f.vel_ned_mps, f.h_acc_m),
        (Some([1.0, 2.0, 0.0]), Some(0.5))
    );
    // No fix yet, and nonsense, are counted and not forwarded.
    let nofix = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA::default());
    assert!(b.push(T0_NS, 1, 1, &nofix).is_empty());
    let bad = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        lat: 314_600_000,
        lon: 1_900_000_000,
        ..Default::default()
    });
    assert!(b.push(T0_NS, 2, 1, &bad).is_empty());
    assert_eq!(b.stats().dropped.get("invalid_geo:lon_deg"), Some(&1));
    b.push(
        T0_NS,
        1,
        1,
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
    );
    assert_eq!(b.stats().ignored.get("HEARTBEAT"), Some(&1));
}

#[test]
fn configuration_errors_each_have_their_variant() {
    let mut c = config();
    c.systems[1].system_id = 1;
    assert_eq!(Bridge::new(c).err(), Some(ConfigError::DuplicateSystem(1)));
    let mut c = config();
    c.systems[1].vehicle = id("uav-1-earth");
    assert_eq!(
        Bridge::new(c).err(),
        Some(ConfigError::DuplicateVehicle(id("uav-1-earth")))
    );
    let mut c = config();
    c.systems[0].camera = None;
    assert_eq!(
        Bridge::new(c).err(),
        Some(ConfigError::TrackerWithoutCamera(1))
    );
    let mut c = config();
    if let Some(t) = c.systems[0].tracker.as_mut() {
        t.target = id("uav-1");
    }
    assert_eq!(
        Bridge::new(c).err(),
        Some(ConfigError::SelfTarget(id("uav-1")))
    );
    let mut c = config();
    c.time.smoothing = 0;
    assert_eq!(
        Bridge::new(c).err(),
        Some(ConfigError::OutOfRange("time.smoothing"))
    );
    let mut c = config();
    c.systems[0].lever_arm_body_m = [200.0, 0.0, 0.0];
    assert!(matches!(
        Bridge::new(c).err(),
        Some(ConfigError::LeverArm { .. })
    ));
    assert!(
        toml::from_str::<BridgeConfig>("bogus = 1").is_err(),
        "unknown keys are refused"
    );
}

#[test]
fn timesync_requests_addressed_to_us_are_answered_with_our_clock() {
    use boresight_mavlink::mavlink::dialects::common::TIMESYNC_DATA;
    let request = |target_system, target_component| TIMESYNC_DATA {
        tc1: 0,
        ts1: 123_456_789,
        target_system,
        target_component,
    };
    let (autopilot, us) = ((1, 1), (1, 191));
    // Broadcast, or addressed to our system and component: answered, back to the sender.
    for r in [request(0, 0), request(1, 0), request(1, 191)] {
        let answer = Bridge::timesync_answer(&r, autopilot, us, T0_NS);
        let Some(MavMessage::TIMESYNC(a)) = answer else {
            panic!("{r:?} not answered: {answer:?}");
        };
        assert_eq!(
            (a.tc1, a.ts1, a.target_system, a.target_component),
            (T0_NS as i64, 123_456_789, 1, 1)
        );
    }
    // Another system's or component's request, and an answer (tc1 ≠ 0): no reply.
    let answered = TIMESYNC_DATA {
        tc1: 5,
        ..request(0, 0)
    };
    for r in [request(2, 0), request(1, 190), answered] {
        assert!(
            Bridge::timesync_answer(&r, autopilot, us, T0_NS).is_none(),
            "{r:?}"
        );
    }
}
