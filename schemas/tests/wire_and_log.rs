//! Round trips, golden bytes and every rejection path of the schemas crate.

use boresight_schemas::jsonl::{LineError, parse_line, read_log, to_line};
use boresight_schemas::validate::ValidationError;
use boresight_schemas::wire::{DecodeError, WIRE_VERSION, decode, decode_message, encode};
use boresight_schemas::*;

fn id(s: &str) -> VehicleId {
    VehicleId::new(s).unwrap()
}

/// One message of each kind, with the values of the log format's documentation.
fn samples() -> Vec<Message> {
    vec![
        Message::Camera(Camera {
            vehicle: id("uav-1"),
            stamp_ns: 0,
            focal_length_m: 0.025,
            pixel_pitch_m: [2.9e-6, 2.9e-6],
            resolution_px: [1920, 1080],
            principal_point_px: [959.5, 539.5],
        }),
        Message::Mount(Mount {
            vehicle: id("uav-1"),
            stamp_ns: 0,
            lever_arm_m: [0.8, 0.0, 0.2],
        }),
        Message::Attitude(Attitude {
            vehicle: id("uav-1"),
            stamp_ns: 1_780_000_000_010_000_000,
            yaw_rad: 0.1,
            pitch_rad: 0.03,
            roll_rad: -0.01,
        }),
        Message::Gimbal(Gimbal {
            vehicle: id("uav-1"),
            stamp_ns: 1_780_000_000_005_000_000,
            yaw_rad: 0.2,
            pitch_rad: -0.4,
            roll_rad: 0.0,
        }),
        Message::Geo(Geo {
            vehicle: id("uav-1"),
            stamp_ns: 1_780_000_000_000_000_000,
            lat_deg: 31.46,
            lon_deg: 104.68,
            alt_m: 720.0,
            vel_ned_mps: Some([25.0, 0.0, 0.0]),
            h_acc_m: None,
            v_acc_m: None,
        }),
        Message::Track(Track {
            vehicle: id("uav-1"),
            stamp_ns: 1_780_000_000_500_000_000,
            target: id("ugv-1"),
            pixel: [1003.2, 551.7],
        }),
    ]
}

#[test]
fn postcard_round_trips_every_kind() {
    for m in samples() {
        let bytes = encode(&m).unwrap();
        assert_eq!(decode_message(&bytes).unwrap(), m);
    }
}

#[test]
fn jsonl_round_trips_every_kind_and_matches_the_documented_lines() {
    let documented = [
        r#"{"type":"camera","vehicle":"uav-1","stamp_ns":0,"focal_length_m":0.025,"pixel_pitch_m":[2.9e-6,2.9e-6],"resolution_px":[1920,1080],"principal_point_px":[959.5,539.5]}"#,
        r#"{"type":"mount","vehicle":"uav-1","stamp_ns":0,"lever_arm_m":[0.8,0.0,0.2]}"#,
        r#"{"type":"attitude","vehicle":"uav-1","stamp_ns":1780000000010000000,"yaw_rad":0.1,"pitch_rad":0.03,"roll_rad":-0.01}"#,
        r#"{"type":"gimbal","vehicle":"uav-1","stamp_ns":1780000000005000000,"yaw_rad":0.2,"pitch_rad":-0.4,"roll_rad":0.0}"#,
        r#"{"type":"geo","vehicle":"uav-1","stamp_ns":1780000000000000000,"lat_deg":31.46,"lon_deg":104.68,"alt_m":720.0,"vel_ned_mps":[25.0,0.0,0.0]}"#,
        r#"{"type":"track","vehicle":"uav-1","stamp_ns":1780000000500000000,"target":"ugv-1","pixel":[1003.2,551.7]}"#,
    ];
    for (m, line) in samples().iter().zip(documented) {
        assert_eq!(&parse_line(line).unwrap(), m, "{line}");
        let written = to_line(m).unwrap();
        assert_eq!(&parse_line(&written).unwrap(), m);
        // Field order and spelling are part of the interface.
        let written_value: serde_json::Value = serde_json::from_str(&written).unwrap();
        let documented_value: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(written_value, documented_value);
        assert!(written.starts_with(r#"{"type":"#), "{written}");
    }
}

/// Unsigned LEB128, the varint postcard uses, written out independently.
fn leb128(mut v: u64) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let byte = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            out.push(byte);
            return out;
        }
        out.push(byte | 0x80);
    }
}

#[test]
fn golden_bytes_pin_the_wire_format() {
    // version 1, variant 5 (track), "uav-1", stamp varint, "ugv-1", two f64 LE.
    let m = &samples()[5];
    let bytes = encode(m).unwrap();
    let mut expected = vec![WIRE_VERSION as u8, 5, 5];
    expected.extend(b"uav-1");
    expected.extend(leb128(1_780_000_000_500_000_000));
    expected.push(5);
    expected.extend(b"ugv-1");
    expected.extend(1003.2f64.to_le_bytes());
    expected.extend(551.7f64.to_le_bytes());
    assert_eq!(bytes, expected, "{bytes:02x?}");
    // And the literal bytes, so a change to the varint scheme cannot pass silently.
    assert_eq!(
        &bytes[8..17],
        &[0x80, 0xca, 0xfd, 0x8f, 0x9d, 0x92, 0xf5, 0xd9, 0x18]
    );

    let m = &samples()[1];
    let mut expected = vec![1, 1, 5];
    expected.extend(b"uav-1");
    expected.push(0);
    for v in [0.8f64, 0.0, 0.2] {
        expected.extend(v.to_le_bytes());
    }
    assert_eq!(encode(m).unwrap(), expected);
}

#[test]
fn wire_rejections_each_have_their_variant() {
    let good = encode(&samples()[2]).unwrap();
    assert!(matches!(
        decode::<Message>(&[]),
        Err(DecodeError::MissingVersion)
    ));
    let mut v2 = good.clone();
    v2[0] = 2;
    assert!(matches!(
        decode::<Message>(&v2),
        Err(DecodeError::UnsupportedVersion { found: 2 })
    ));
    let mut trailing = good.clone();
    trailing.push(0);
    assert!(matches!(
        decode::<Message>(&trailing),
        Err(DecodeError::TrailingBytes(1))
    ));
    assert!(matches!(
        decode::<Message>(&good[..good.len() - 3]),
        Err(DecodeError::Malformed(_))
    ));
    let mut bad_variant = good.clone();
    bad_variant[1] = 99;
    assert!(matches!(
        decode::<Message>(&bad_variant),
        Err(DecodeError::Malformed(_))
    ));
    let nan = Message::Attitude(Attitude {
        vehicle: id("uav-1"),
        stamp_ns: 1,
        yaw_rad: f64::NAN,
        pitch_rad: 0.0,
        roll_rad: 0.0,
    });
    assert!(matches!(
        decode_message(&encode(&nan).unwrap()),
        Err(DecodeError::Invalid(ValidationError::NonFinite {
            field: "yaw_rad"
        }))
    ));
    // A vehicle id that breaks the alphabet does not decode.
    let mut bad_id = good.clone();
    bad_id[3] = b'U';
    assert!(matches!(
        decode::<Message>(&bad_id),
        Err(DecodeError::Malformed(_))
    ));
}

fn invalid(line: &str) -> ValidationError {
    match parse_line(line) {
        Err(LineError::Invalid(e)) => e,
        other => panic!("{line}: expected a validation error, got {other:?}"),
    }
}

#[test]
fn every_validation_error_path() {
    use ValidationError as V;
    let geo = |lat: &str, lon: &str, alt: &str, extra: &str| {
        format!(
            r#"{{"type":"geo","vehicle":"a","stamp_ns":1,"lat_deg":{lat},"lon_deg":{lon},"alt_m":{alt}{extra}}}"#
        )
    };
    assert_eq!(
        invalid(&geo("90.5", "0", "0", "")),
        V::LatitudeOutOfRange(90.5)
    );
    assert_eq!(
        invalid(&geo("0", "-180.1", "0", "")),
        V::LongitudeOutOfRange(-180.1)
    );
    assert_eq!(
        invalid(&geo("0", "0", "200000", "")),
        V::AltitudeOutOfRange(200000.0)
    );
    assert!(matches!(
        invalid(&geo("0", "0", "0", r#","h_acc_m":-1"#)),
        V::NegativeAccuracy {
            field: "h_acc_m",
            ..
        }
    ));
    assert!(matches!(
        invalid(&geo("0", "0", "0", r#","v_acc_m":-0.5"#)),
        V::NegativeAccuracy {
            field: "v_acc_m",
            ..
        }
    ));
    let cam = |f: &str, pitch: &str, res: &str, pp: &str| {
        format!(
            r#"{{"type":"camera","vehicle":"a","stamp_ns":0,"focal_length_m":{f},"pixel_pitch_m":{pitch},"resolution_px":{res},"principal_point_px":{pp}}}"#
        )
    };
    assert_eq!(
        invalid(&cam("0", "[1e-6,1e-6]", "[10,10]", "[5,5]")),
        V::NonPositiveFocalLength(0.0)
    );
    assert!(matches!(
        invalid(&cam("0.01", "[1e-6,-1e-6]", "[10,10]", "[5,5]")),
        V::NonPositivePixelPitch(_)
    ));
    assert!(matches!(
        invalid(&cam("0.01", "[1e-6,1e-6]", "[0,10]", "[5,5]")),
        V::ZeroResolution(_)
    ));
    assert!(matches!(
        invalid(&cam("0.01", "[1e-6,1e-6]", "[10,10]", "[50,5]")),
        V::PrincipalPointOutsideImage { .. }
    ));
    let att = |y: &str, p: &str, r: &str| {
        format!(
            r#"{{"type":"attitude","vehicle":"a","stamp_ns":1,"yaw_rad":{y},"pitch_rad":{p},"roll_rad":{r}}}"#
        )
    };
    assert!(matches!(
        invalid(&att("0", "1.6", "0")),
        V::AngleOutOfRange {
            field: "pitch_rad",
            ..
        }
    ));
    assert!(matches!(
        invalid(&att("7", "0", "0")),
        V::AngleOutOfRange {
            field: "yaw_rad",
            ..
        }
    ));
    assert!(matches!(
        invalid(&att("0", "0", "-7")),
        V::AngleOutOfRange {
            field: "roll_rad",
            ..
        }
    ));
    let gim =
        r#"{"type":"gimbal","vehicle":"a","stamp_ns":1,"yaw_rad":0,"pitch_rad":-2,"roll_rad":0}"#;
    assert!(matches!(
        invalid(gim),
        V::AngleOutOfRange {
            field: "pitch_rad",
            ..
        }
    ));
    let mount = r#"{"type":"mount","vehicle":"a","stamp_ns":0,"lever_arm_m":[200,0,0]}"#;
    assert!(matches!(invalid(mount), V::LeverArmTooLong(_)));
    let track = r#"{"type":"track","vehicle":"a","stamp_ns":0,"target":"a","pixel":[1,1]}"#;
    assert_eq!(invalid(track), V::SelfTarget("a".into()));
    // JSON has no NaN literal, but a Message built in code does: validation catches it.
    let nan_track = Message::Track(Track {
        vehicle: id("a"),
        stamp_ns: 0,
        target: id("b"),
        pixel: [f64::NAN, 0.0],
    });
    assert_eq!(nan_track.validate(), Err(V::NonFinite { field: "pixel" }));
    let inf_cam = Message::Camera(Camera {
        vehicle: id("a"),
        stamp_ns: 0,
        focal_length_m: f64::INFINITY,
        pixel_pitch_m: [1.0, 1.0],
        resolution_px: [1, 1],
        principal_point_px: [0.0, 0.0],
    });
    assert_eq!(
        inf_cam.validate(),
        Err(V::NonFinite {
            field: "focal_length_m"
        })
    );
    // A missing lever arm is zero.
    let m = parse_line(r#"{"type":"mount","vehicle":"a","stamp_ns":0}"#).unwrap();
    assert_eq!(
        m,
        Message::Mount(Mount {
            vehicle: id("a"),
            stamp_ns: 0,
            lever_arm_m: [0.0; 3]
        })
    );
}

#[test]
fn read_log_keeps_good_lines_and_numbers_bad_ones() {
    let good = to_line(&samples()[5]).unwrap();
    let text = format!(
        "{good}\nnot json\n\n{{\"type\":\"warp\",\"vehicle\":\"a\",\"stamp_ns\":0}}\n{good}\n{{\"type\":\"track\",\"vehicle\":\"UAV\",\"stamp_ns\":0,\"target\":\"b\",\"pixel\":[1,1]}}\n{{\"type\":\"mount\",\"vehicle\":\"a\",\"stamp_ns\":0,\"lever_arm_m\":[0,0,0],\"extra\":1}}\n"
    );
    let mut bytes = text.into_bytes();
    bytes.extend(b"\xff\xfe\n");
    bytes.extend(good.as_bytes());
    let log = read_log(bytes.as_slice());
    assert_eq!(
        log.messages.iter().map(|(n, _)| *n).collect::<Vec<_>>(),
        vec![1, 5, 9]
    );
    let bad: Vec<usize> = log.rejected.iter().map(|r| r.line).collect();
    assert_eq!(bad, vec![2, 4, 6, 7, 8]);
    let text: Vec<String> = log.rejected.iter().map(|r| r.to_string()).collect();
    assert!(text[0].starts_with("line 2: does not parse"), "{}", text[0]);
    assert!(text[1].contains("warp"), "{}", text[1]);
    assert!(text[2].contains("UAV"), "{}", text[2]);
    assert!(text[3].contains("extra"), "{}", text[3]);
    assert!(text[4].contains("cannot be read"), "{}", text[4]);
}
