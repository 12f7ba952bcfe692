//! What a telemetry log or a live link costs the bridge: one simulated minute of one UAV's
//! MAVLink traffic at common stream rates (ATTITUDE 50 Hz, GIMBAL_DEVICE_ATTITUDE_STATUS
//! 100 Hz, CAMERA_TRACKING_IMAGE_STATUS 30 Hz, GLOBAL_POSITION_INT and GPS_RAW_INT 5 Hz,
//! SYSTEM_TIME 1 Hz) plus a ground unit's GLOBAL_POSITION_INT at 5 Hz (no GPS_RAW_INT: its
//! datum comes from EGM96), as a tlog. Measured: reading (frame decode, CRC, timestamps)
//! and mapping into log format v1 (clock mapping, datum, gimbal kinds, camera model).
//! docs/PERFORMANCE.md turns them into per-message costs.
#![allow(missing_docs)]

use std::hint::black_box;
use std::time::Duration;

use boresight_mavlink::mavlink::dialects::common::{
    ATTITUDE_DATA, CAMERA_TRACKING_IMAGE_STATUS_DATA, CameraTrackingStatusFlags,
    GIMBAL_DEVICE_ATTITUDE_STATUS_DATA, GLOBAL_POSITION_INT_DATA, GPS_RAW_INT_DATA,
    GimbalDeviceFlags, GpsFixType, MavMessage, SYSTEM_TIME_DATA,
};
use boresight_mavlink::tlog::write_record;
use boresight_mavlink::{BridgeConfig, TlogReader, TlogRecord, bridge_records, encode_frame_v2};
use criterion::{Criterion, criterion_group, criterion_main};

const T0_US: u64 = 1_780_000_000_000_000;
const SECONDS: u64 = 60;

const CONFIG: &str = r#"
[[systems]]
system_id = 1
vehicle = "uav-1"
lever_arm_body_m = [0.5, 0.0, 0.3]
camera = { focal_length_m = 0.035, pixel_pitch_m = [3.45e-6, 3.45e-6], resolution_px = [1440, 1080] }
tracker = { component_id = 100, target = "ugv-1", latency_s = 0.04 }
gimbals = [{ component_id = 154, kind = { type = "joint_angles" } }]

[[systems]]
system_id = 2
vehicle = "ugv-1"
"#;

/// Which message is due at microsecond `t_us` of stream `hz`.
fn every(hz: u64) -> impl Iterator<Item = u64> {
    (0..SECONDS * hz).map(move |i| i * 1_000_000 / hz)
}

fn message_at(kind: usize, t_us: u64) -> (u8, u8, MavMessage) {
    let boot_ms = u32::try_from(10_000 + t_us / 1000).unwrap_or(u32::MAX);
    let s = t_us as f32 * 1e-6;
    let phase = (0.3 * s).sin();
    match kind {
        0 => (
            1,
            1,
            MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: boot_ms,
                roll: 0.2 + 0.05 * phase,
                pitch: 0.03 * phase,
                yaw: (0.5 * s + std::f32::consts::PI).rem_euclid(std::f32::consts::TAU)
                    - std::f32::consts::PI,
                ..Default::default()
            }),
        ),
        1 => {
            let (yaw, pitch) = (0.2 * phase, -0.6 + 0.1 * phase);
            let (cy, sy, cp, sp) = (
                (yaw / 2.0).cos(),
                (yaw / 2.0).sin(),
                (pitch / 2.0).cos(),
                (pitch / 2.0).sin(),
            );
            (
                1,
                154,
                MavMessage::GIMBAL_DEVICE_ATTITUDE_STATUS(GIMBAL_DEVICE_ATTITUDE_STATUS_DATA {
                    time_boot_ms: boot_ms,
                    // Rz(yaw)·Ry(pitch), roll 0: (w, x, y, z).
                    q: [cy * cp, -sy * sp, cy * sp, sy * cp],
                    flags: GimbalDeviceFlags::empty(),
                    ..Default::default()
                }),
            )
        }
        2 => (
            1,
            100,
            MavMessage::CAMERA_TRACKING_IMAGE_STATUS(CAMERA_TRACKING_IMAGE_STATUS_DATA {
                point_x: 0.5 + 0.01 * phase,
                point_y: 0.5 - 0.01 * phase,
                tracking_status: CameraTrackingStatusFlags::CAMERA_TRACKING_STATUS_FLAGS_ACTIVE,
                ..Default::default()
            }),
        ),
        3 => (
            1,
            1,
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: boot_ms,
                lat: 314_600_000 + (t_us / 10_000) as i32,
                lon: 1_046_800_000,
                alt: 1_200_000,
                vx: 2500,
                ..Default::default()
            }),
        ),
        4 => (
            1,
            1,
            MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                time_usec: T0_US + t_us,
                alt: 1_200_000,
                alt_ellipsoid: 1_169_000,
                fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
                h_acc: 300,
                v_acc: 500,
                ..Default::default()
            }),
        ),
        5 => (
            1,
            1,
            MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: T0_US + t_us,
                time_boot_ms: boot_ms,
            }),
        ),
        _ => (
            2,
            1,
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: boot_ms,
                lat: 314_700_000,
                lon: 1_046_900_000 + (t_us / 100_000) as i32,
                alt: 500_000,
                ..Default::default()
            }),
        ),
    }
}

/// The minute as a tlog, in receipt order; returns the bytes and the record count.
fn tlog() -> (Vec<u8>, usize) {
    let rates = [50, 100, 30, 5, 5, 1, 5];
    let mut due: Vec<(u64, usize)> = rates
        .iter()
        .enumerate()
        .flat_map(|(kind, hz)| every(*hz).map(move |t| (t, kind)))
        .collect();
    due.sort_unstable();
    let mut bytes = Vec::new();
    for (seq, (t_us, kind)) in due.iter().enumerate() {
        let (sys, comp, msg) = message_at(*kind, *t_us);
        let frame = encode_frame_v2(sys, comp, (seq % 256) as u8, &msg);
        // Received 20 ms after it was sent.
        write_record(&mut bytes, T0_US + t_us + 20_000, &frame);
    }
    (bytes, due.len())
}

fn bench(c: &mut Criterion) {
    let (bytes, n) = tlog();
    let config: BridgeConfig = toml::from_str(CONFIG).expect("the bench configuration parses");
    let records: Vec<TlogRecord> = TlogReader::new(&bytes).collect();
    assert_eq!(records.len(), n, "every record decodes");
    let (messages, stats) = bridge_records(config.clone(), &records).expect("valid config");
    assert_eq!(stats.dropped_total(), 0, "nothing dropped: {stats:?}");
    // Attitude, gimbal, track, own geo, target geo (GPS_RAW_INT and SYSTEM_TIME map to none).
    assert!(
        messages.len() >= (50 + 100 + 30 + 5 + 5) * 60,
        "{}",
        messages.len()
    );

    let mut g = c.benchmark_group("mavlink");
    g.measurement_time(Duration::from_secs(5));
    g.bench_function(format!("read a one-minute tlog ({n} records)"), |b| {
        b.iter(|| TlogReader::new(black_box(&bytes)).count());
    });
    g.bench_function(format!("map a one-minute tlog ({n} records)"), |b| {
        b.iter(|| bridge_records(config.clone(), black_box(&records)).map(|(m, _)| m.len()));
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
