//! A PX4 ULog from anywhere (`calibrate flight.ulg`): any bytes open to a clear error or
//! read to records, every message valid, every bad record counted, without a panic, a
//! hang (libFuzzer's -timeout) or unbounded memory (-rss_limit_mb). Inputs without the
//! ULog magic get a prefix (header, the mapped topics' formats and subscriptions, one GPS
//! time), so that the fuzzer explores data messages rather than rediscovering the header.
#![no_main]

use std::path::Path;

use boresight_inputs::horizon::References;
use boresight_inputs::source::Record;
use boresight_inputs::ulog::{MAGIC, UlogReader};
use boresight_inputs::vehicle::{GimbalKind, ReadOptions, VehicleSettings, YawFrame};
use boresight_schemas::VehicleId;
use libfuzzer_sys::fuzz_target;

fn message(out: &mut Vec<u8>, kind: u8, body: &[u8]) {
    out.extend_from_slice(&(body.len() as u16).to_le_bytes());
    out.push(kind);
    out.extend_from_slice(body);
}

fn prefix() -> Vec<u8> {
    let mut out = MAGIC.to_vec();
    out.push(1);
    out.extend_from_slice(&0u64.to_le_bytes());
    message(&mut out, b'B', &[0; 40]);
    for def in [
        "vehicle_attitude:uint64_t timestamp;uint64_t timestamp_sample;float[4] q;uint8_t c;uint8_t[7] _padding0;",
        "vehicle_global_position:uint64_t timestamp;double lat;double lon;float alt;float alt_ellipsoid;float vel_n;float vel_e;float vel_d;float eph;float epv;bool lat_lon_valid;uint8_t[3] _padding0;",
        "gimbal_device_attitude_status:uint64_t timestamp;uint16_t device_flags;uint8_t[2] _padding0;float[4] q;uint32_t failure_flags;",
        "sensor_gps:uint64_t timestamp;uint64_t time_utc_usec;",
    ] {
        message(&mut out, b'F', def.as_bytes());
    }
    for (id, name) in [
        (0u16, "vehicle_attitude"),
        (1, "vehicle_global_position"),
        (2, "gimbal_device_attitude_status"),
        (3, "sensor_gps"),
    ] {
        let mut body = vec![0];
        body.extend_from_slice(&id.to_le_bytes());
        body.extend_from_slice(name.as_bytes());
        message(&mut out, b'A', &body);
    }
    let mut gps = 3u16.to_le_bytes().to_vec();
    gps.extend_from_slice(&1_000_000u64.to_le_bytes());
    gps.extend_from_slice(&1_780_000_000_000_000u64.to_le_bytes());
    message(&mut out, b'D', &gps);
    out
}

/// What the reference vehicle's builder hands on must be as valid as what it was given.
fn checked(record: Record) {
    if let Record::Message(m) = record {
        m.validate().expect("the reference vehicle's messages are valid");
    }
}

fuzz_target!(|bytes: &[u8]| {
    let owned;
    let input = if bytes.starts_with(&MAGIC) {
        bytes
    } else {
        owned = [prefix().as_slice(), bytes].concat();
        &owned[..]
    };
    // Odd lengths read the gimbal as horizon-stabilised, its yaw frame from the flags,
    // and pass every record through the reference vehicle's builder.
    let horizon = bytes.len() % 2 == 1;
    let gimbal = if horizon {
        GimbalKind::HorizonStabilised {
            yaw_frame: YawFrame::FromFlags,
            reference_vehicle: None,
        }
    } else {
        GimbalKind::JointAngles
    };
    let options = ReadOptions {
        vehicle: VehicleId::new("uav-1").unwrap(),
        settings: VehicleSettings {
            gimbal: Some(gimbal),
            lever_arm_m: Some([0.5, 0.0, 0.2]),
            ..VehicleSettings::default()
        },
        clock_offset_ns: None,
    };
    let mut references = References::new([(&options.vehicle, &options.settings)]).unwrap();
    let Ok(mut reader) = UlogReader::new(Path::new("fuzz.ulg"), input, input, &options) else {
        return;
    };
    let mut bad = 0u64;
    let mut good = 0u64;
    for record in &mut reader {
        match record {
            Record::Message(m) => {
                m.validate().expect("only valid messages are handed over");
                good += 1;
                references.push(Record::Message(m), &mut checked);
            }
            Record::Horizon(h) => {
                assert!(horizon, "joint angles give no horizon samples");
                good += 1;
                references.push(Record::Horizon(h), &mut checked);
            }
            Record::Bad(b) => {
                assert!(b.offset < input.len() as u64, "{b:?}");
                bad += 1;
            }
        }
    }
    let summary = reader.summary();
    assert_eq!(summary.bad.values().sum::<u64>(), bad);
    assert_eq!(summary.messages.values().sum::<u64>(), good);
});
