//! Fuzzing the frame path and the bridge: random bytes, random corruptions of a valid
//! log, random field values. Nothing may panic, every emitted message must validate, and
//! corruption may only cost the records it touches. Fixed seed: reproducible in CI.

use boresight_mavlink::StreamDecoder;
use boresight_mavlink::mavlink::dialects::common::{
    ATTITUDE_DATA, ATTITUDE_QUATERNION_DATA, CAMERA_TRACKING_IMAGE_STATUS_DATA,
    CameraTrackingStatusFlags, FOLLOW_TARGET_DATA, GIMBAL_DEVICE_ATTITUDE_STATUS_DATA,
    GLOBAL_POSITION_INT_DATA, GPS_RAW_INT_DATA, GimbalDeviceFlags, MavMessage, SYSTEM_TIME_DATA,
};
use boresight_mavlink::tlog::write_record;
use boresight_mavlink::{
    Bridge, BridgeConfig, CameraConfig, GimbalConfig, GimbalKind, SystemConfig, TlogReader,
    TrackerConfig, YawFrame, encode_frame_v2,
};
use boresight_schemas::VehicleId;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};

fn config() -> Config {
    Config {
        cases: 256,
        rng_seed: RngSeed::Fixed(0xB0E5_16A7),
        ..Config::default()
    }
}

/// Any f32, with the special values over-represented.
fn any_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        3 => -10.0f32..10.0,
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
        1 => any::<f32>(),
    ]
}

fn message() -> impl Strategy<Value = MavMessage> {
    prop_oneof![
        (any::<u32>(), any_f32(), any_f32(), any_f32()).prop_map(|(t, r, p, y)| {
            MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: t,
                roll: r,
                pitch: p,
                yaw: y,
                ..Default::default()
            })
        }),
        (any::<u32>(), [any_f32(), any_f32(), any_f32(), any_f32()]).prop_map(|(t, q)| {
            MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                time_boot_ms: t,
                q1: q[0],
                q2: q[1],
                q3: q[2],
                q4: q[3],
                ..Default::default()
            })
        }),
        (
            any::<u32>(),
            any::<i32>(),
            any::<i32>(),
            any::<i32>(),
            any::<i16>()
        )
            .prop_map(|(t, lat, lon, alt, vx)| {
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: t,
                    lat,
                    lon,
                    alt,
                    vx,
                    ..Default::default()
                })
            }),
        (any::<i32>(), any::<i32>(), any::<u32>()).prop_map(|(alt, alt_ellipsoid, h_acc)| {
            MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                alt,
                alt_ellipsoid,
                h_acc,
                fix_type:
                    boresight_mavlink::mavlink::dialects::common::GpsFixType::GPS_FIX_TYPE_3D_FIX,
                ..Default::default()
            })
        }),
        (
            any::<u32>(),
            [any_f32(), any_f32(), any_f32(), any_f32()],
            any::<u16>(),
            any_f32()
        )
            .prop_map(|(t, q, flags, delta_yaw)| {
                MavMessage::GIMBAL_DEVICE_ATTITUDE_STATUS(GIMBAL_DEVICE_ATTITUDE_STATUS_DATA {
                    time_boot_ms: t,
                    q,
                    flags: GimbalDeviceFlags::from_bits_truncate(flags),
                    delta_yaw,
                    ..Default::default()
                })
            }),
        (any_f32(), any_f32(), any_f32(), any_f32(), any::<u8>()).prop_map(|(x, y, rx, ry, s)| {
            MavMessage::CAMERA_TRACKING_IMAGE_STATUS(CAMERA_TRACKING_IMAGE_STATUS_DATA {
                point_x: x,
                point_y: y,
                rec_top_x: rx,
                rec_top_y: ry,
                rec_bottom_x: rx,
                rec_bottom_y: ry,
                tracking_status: CameraTrackingStatusFlags::from_bits_truncate(s),
                ..Default::default()
            })
        }),
        (
            any::<u64>(),
            any::<i32>(),
            any::<i32>(),
            any_f32(),
            any::<u8>(),
            any_f32()
        )
            .prop_map(|(t, lat, lon, alt, caps, v)| {
                MavMessage::FOLLOW_TARGET(FOLLOW_TARGET_DATA {
                    timestamp: t,
                    lat,
                    lon,
                    alt,
                    est_capabilities: caps,
                    vel: [v, v, v],
                    position_cov: [v, v, v],
                    ..Default::default()
                })
            }),
        (any::<u64>(), any::<u32>()).prop_map(|(u, b)| {
            MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: u,
                time_boot_ms: b,
            })
        }),
    ]
}

fn id(s: &str) -> VehicleId {
    VehicleId::new(s).expect("valid id")
}

fn bridge() -> Bridge {
    Bridge::new(BridgeConfig {
        systems: vec![SystemConfig {
            system_id: 1,
            vehicle: id("uav-1"),
            camera: Some(CameraConfig {
                focal_length_m: 0.025,
                pixel_pitch_m: [2.9e-6; 2],
                resolution_px: [1920, 1080],
                principal_point_px: None,
            }),
            lever_arm_body_m: [0.5, 0.0, 0.2],
            tracker: Some(TrackerConfig {
                component_id: None,
                target: id("ugv-1"),
                latency_s: 0.05,
                accept_coasting: true,
                target_alt_m: None,
            }),
            gimbals: vec![
                GimbalConfig {
                    component_id: 154,
                    gimbal_device_id: None,
                    kind: GimbalKind::JointAngles,
                },
                GimbalConfig {
                    component_id: 155,
                    gimbal_device_id: None,
                    kind: GimbalKind::HorizonStabilised {
                        yaw_frame: YawFrame::FromFlags,
                        reference_vehicle: None,
                    },
                },
            ],
        }],
        ..BridgeConfig::default()
    })
    .expect("valid config")
}

fn valid_log(messages: &[MavMessage]) -> (Vec<u8>, Vec<usize>) {
    let mut out = Vec::new();
    let mut starts = Vec::new();
    for (i, m) in messages.iter().enumerate() {
        starts.push(out.len());
        write_record(
            &mut out,
            1_780_000_000_000_000 + i as u64 * 1000,
            &encode_frame_v2(1, 1, i as u8, m),
        );
    }
    (out, starts)
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..3000)) {
        let mut reader = TlogReader::new(&bytes);
        let records = reader.by_ref().count() as u64;
        prop_assert_eq!(reader.stats().records, records);
        // The smallest record is 8 + 12 bytes.
        prop_assert!(records as usize <= bytes.len() / 20);
    }

    #[test]
    fn corruption_costs_only_the_records_it_touches(
        messages in proptest::collection::vec(message(), 1..40),
        flips in proptest::collection::vec((any::<prop::sample::Index>(), 1u8..=255), 0..4),
        cut in any::<prop::sample::Index>(),
        truncate in any::<bool>(),
    ) {
        let (mut bytes, starts) = valid_log(&messages);
        let mut touched = std::collections::BTreeSet::new();
        for (at, mask) in &flips {
            let i = at.index(bytes.len());
            bytes[i] ^= mask;
            touched.insert(starts.partition_point(|&s| s <= i) - 1);
        }
        if truncate {
            let i = cut.index(bytes.len());
            bytes.truncate(i);
            touched.insert(starts.partition_point(|&s| s < i).saturating_sub(1));
            touched.extend(starts.iter().enumerate().filter(|(_, s)| **s >= i).map(|(k, _)| k));
        }
        let mut reader = TlogReader::new(&bytes);
        let records: Vec<_> = reader.by_ref().collect();
        // Each corrupted record may also cost its successor (its length byte can be hit);
        // everything else must come through.
        let lost_allowed = 2 * touched.len();
        prop_assert!(
            records.len() + lost_allowed >= messages.len(),
            "{} of {} records back, {} touched", records.len(), messages.len(), touched.len()
        );
        if touched.is_empty() {
            prop_assert_eq!(records.len(), messages.len());
            prop_assert_eq!(reader.stats().refused_total(), 0);
        }
    }

    #[test]
    fn the_bridge_forwards_only_valid_messages(
        inputs in proptest::collection::vec((any::<u64>(), prop_oneof![Just(1u8), any::<u8>()],
            prop_oneof![Just(1u8), Just(154u8), Just(155u8), any::<u8>()], message()), 1..60),
    ) {
        let mut bridge = bridge();
        for (receipt_ns, sys, comp, m) in &inputs {
            for out in bridge.push(*receipt_ns, *sys, *comp, m) {
                prop_assert!(out.validate().is_ok(), "forwarded an invalid {:?}", out);
            }
        }
    }

    #[test]
    fn live_stream_and_datagrams_never_panic_and_keep_untouched_frames(
        messages in proptest::collection::vec(message(), 1..30),
        noise in proptest::collection::vec(any::<u8>(), 0..200),
        chunk in 1usize..300,
    ) {
        let mut bytes = Vec::new();
        for (i, m) in messages.iter().enumerate() {
            bytes.extend(encode_frame_v2(1, 1, i as u8, m));
        }
        // Noise in front: every frame after it must still come through, however cut.
        let mut noisy = noise.clone();
        noisy.extend(&bytes);
        let mut stream = StreamDecoder::new();
        // A bogus header near the end waits for the bytes it announces: a live stream goes
        // on, here one frame's worth of idle bytes follows.
        noisy.extend([0u8; boresight_mavlink::stream::MAX_FRAME_LEN]);
        let got: usize = noisy.chunks(chunk).map(|c| stream.push_stream(c).len()).sum();
        prop_assert!(got >= messages.len(), "{} of {} frames", got, messages.len());
        let mut datagrams = StreamDecoder::new();
        let _ = datagrams.push_datagram(&noise);
        prop_assert_eq!(datagrams.push_datagram(&bytes).len(), messages.len());
    }
}
