//! Hand-built logs: each mapping, each refusal, and bad input of every kind (truncated,
//! wrong magic, lying lengths, garbage) read without a panic.

use super::*;
use crate::vehicle::{VehicleSettings, YawFrame};

/// GNSS − boot of the test logs, ns (a whole number of µs, as ULog stamps are).
const OFFSET_NS: u64 = 1_780_000_000_000_000_000;
const LEAP_NS: u64 = 18_000_000_000;

struct W(Vec<u8>);

impl W {
    fn new() -> Self {
        let mut b = MAGIC.to_vec();
        b.push(1);
        b.extend_from_slice(&123u64.to_le_bytes());
        Self(b)
    }
    fn msg(&mut self, kind: u8, body: &[u8]) -> &mut Self {
        self.0
            .extend_from_slice(&u16::try_from(body.len()).unwrap().to_le_bytes());
        self.0.push(kind);
        self.0.extend_from_slice(body);
        self
    }
    fn format(&mut self, def: &str) -> &mut Self {
        self.msg(b'F', def.as_bytes())
    }
    fn add(&mut self, multi_id: u8, msg_id: u16, name: &str) -> &mut Self {
        let mut b = vec![multi_id];
        b.extend_from_slice(&msg_id.to_le_bytes());
        b.extend_from_slice(name.as_bytes());
        self.msg(b'A', &b)
    }
    fn data(&mut self, msg_id: u16, payload: &[u8]) -> &mut Self {
        let mut b = msg_id.to_le_bytes().to_vec();
        b.extend_from_slice(payload);
        self.msg(b'D', &b)
    }
}

#[derive(Default)]
struct P(Vec<u8>);
impl P {
    fn u64(mut self, v: u64) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn u32(mut self, v: u32) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn u16(mut self, v: u16) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn u8(mut self, v: u8) -> Self {
        self.0.push(v);
        self
    }
    fn f32(mut self, v: f32) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn f64(mut self, v: f64) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn q(self, q: [f32; 4]) -> Self {
        q.into_iter().fold(self, P::f32)
    }
}

const ATT_DEF: &str = "vehicle_attitude:uint64_t timestamp;uint64_t timestamp_sample;float[4] q;uint8_t quat_reset_counter;uint8_t[7] _padding0;";
const GPS_DEF: &str =
    "sensor_gps:uint64_t timestamp;uint64_t time_utc_usec;uint8_t fix_type;uint8_t[7] _padding0;";
// A nested type used before it is defined, ahead of the fields read.
const POS_DEF: &str = "vehicle_global_position:uint64_t timestamp;inner extra;double lat;double lon;float alt;float alt_ellipsoid;float vel_n;float vel_e;float vel_d;float eph;float epv;bool lat_lon_valid;bool alt_valid;uint8_t[2] _padding0;";
const INNER_DEF: &str = "inner:uint16_t a;uint8_t[2] _padding0;float[2] b;";
const GIM_DEF: &str = "gimbal_device_attitude_status:uint64_t timestamp;uint16_t device_flags;uint8_t[2] _padding0;float[4] q;uint32_t failure_flags;uint8_t[4] _padding1;";

fn attitude(boot_us: u64, q: [f32; 4]) -> Vec<u8> {
    // The trailing padding is not logged (spec).
    P::default().u64(boot_us + 7).u64(boot_us).q(q).u8(0).0
}

fn gps(boot_us: u64, extra_ns: u64) -> Vec<u8> {
    let utc_us = (boot_us * 1000 + OFFSET_NS + extra_ns - LEAP_NS) / 1000;
    P::default().u64(boot_us).u64(utc_us).u8(3).0
}

fn position(boot_us: u64, lat: f64, valid: u8) -> Vec<u8> {
    P::default()
        .u64(boot_us)
        .u16(9)
        .u16(0)
        .f32(1.0)
        .f32(2.0)
        .f64(lat)
        .f64(104.68)
        .f32(700.0)
        .f32(730.5)
        .f32(25.0)
        .f32(-1.0)
        .f32(0.5)
        .f32(1.5)
        .f32(2.5)
        .u8(valid)
        .u8(valid)
        .0
}

fn gimbal(boot_us: u64, q: [f32; 4], failure: u32) -> Vec<u8> {
    P::default().u64(boot_us).u16(0).u16(0).q(q).u32(failure).0
}

const LEVEL: [f32; 4] = [1.0, 0.0, 0.0, 0.0];

/// A log with every topic, two GPS instances (instance 1 three seconds off), a dropout,
/// a parameter and a logged string.
fn full_log() -> Vec<u8> {
    let mut w = W::new();
    w.msg(b'B', &[0u8; 40])
        .msg(b'I', b"\x0fchar[3] sys_namePX4")
        .format(ATT_DEF)
        .format(GPS_DEF)
        .format(POS_DEF)
        .format(INNER_DEF)
        .format(GIM_DEF)
        .msg(b'P', b"\x0cint32_t TEST\x01\x00\x00\x00")
        .add(0, 0, "vehicle_attitude")
        .add(0, 1, "sensor_gps")
        .add(1, 2, "sensor_gps")
        .add(0, 3, "vehicle_global_position")
        .add(0, 4, "gimbal_device_attitude_status");
    for k in 0..5u64 {
        let t = 1_000_000 + k * 1_000_000;
        w.data(1, &gps(t, 0));
        w.data(2, &gps(t, 3_000_000_000));
        w.data(0, &attitude(t + 100, LEVEL));
        w.data(3, &position(t + 200, 31.46, 1));
        w.data(4, &gimbal(t + 300, LEVEL, 0));
    }
    w.msg(b'O', &250u16.to_le_bytes());
    w.msg(b'L', b"6\x00\x00\x00\x00\x00\x00\x00\x00hello");
    w.0
}

fn options(gimbal: Option<GimbalKind>) -> ReadOptions {
    ReadOptions {
        vehicle: VehicleId::new("uav-1").unwrap(),
        settings: VehicleSettings {
            gimbal,
            ..VehicleSettings::default()
        },
        clock_offset_ns: None,
    }
}

fn joint() -> ReadOptions {
    options(Some(GimbalKind::JointAngles))
}

fn read(bytes: &[u8], options: &ReadOptions) -> Result<(Vec<Record>, Summary), OpenError> {
    let mut reader = UlogReader::new(Path::new("t.ulg"), bytes, bytes, options)?;
    let records: Vec<Record> = reader.by_ref().collect();
    Ok((records, reader.summary().clone()))
}

fn messages(records: &[Record]) -> Vec<&Message> {
    records
        .iter()
        .filter_map(|r| match r {
            Record::Message(m) => Some(m),
            _ => None,
        })
        .collect()
}

fn bads(records: &[Record]) -> Vec<&Bad> {
    records
        .iter()
        .filter_map(|r| match r {
            Record::Bad(b) => Some(b),
            _ => None,
        })
        .collect()
}

#[test]
fn magic_is_detected() {
    assert!(is_ulog(&full_log()));
    assert!(!is_ulog(b"ULog\x01\x12"));
    assert!(!is_ulog(b"{\"type\":\"geo\"}"));
}

#[test]
fn a_full_log_maps_every_topic_in_gnss_time() {
    let (records, summary) = read(&full_log(), &joint()).unwrap();
    assert!(bads(&records).is_empty(), "{:?}", bads(&records));
    let msgs = messages(&records);
    assert_eq!(msgs.len(), 15);
    assert_eq!(summary.messages.get("attitude"), Some(&5));
    assert_eq!(summary.messages.get("geo"), Some(&5));
    assert_eq!(summary.messages.get("gimbal"), Some(&5));
    for m in &msgs {
        m.validate().unwrap();
    }
    // The attitude's timestamp_sample (not its timestamp, 7 µs later) in GNSS time of
    // instance 0 (not instance 1, 3 s off).
    let Message::Attitude(a) = msgs[0] else {
        panic!("{:?}", msgs[0]);
    };
    assert_eq!(a.stamp_ns, 1_000_100_000 + OFFSET_NS);
    assert_eq!((a.yaw_rad, a.pitch_rad, a.roll_rad), (0.0, 0.0, 0.0));
    let Message::Geo(g) = msgs[1] else {
        panic!("{:?}", msgs[1]);
    };
    assert_eq!(g.stamp_ns, 1_000_200_000 + OFFSET_NS);
    assert_eq!((g.lat_deg, g.lon_deg, g.alt_m), (31.46, 104.68, 730.5));
    assert_eq!(g.vel_ned_mps, Some([25.0, -1.0, 0.5]));
    assert_eq!((g.h_acc_m, g.v_acc_m), (Some(1.5), Some(2.5)));
    assert!(matches!(msgs[2], Message::Gimbal(_)));
    assert!(
        summary
            .clock
            .as_deref()
            .unwrap()
            .contains("sensor_gps instance 0")
    );
    assert!(
        summary
            .notes
            .iter()
            .any(|n| n.contains("1 logging dropouts, 250 ms")),
        "{:?}",
        summary.notes
    );
    assert_eq!(summary.ignored.get("sensor_gps"), Some(&5));
    assert_eq!(summary.ignored.get("sensor_gps (instance 1)"), Some(&5));
    assert_eq!(summary.ignored.get("'P' parameter"), Some(&1));
    assert_eq!(summary.ignored.get("'L' logged string"), Some(&1));
    assert_eq!(summary.stopped_early, None);
}

#[test]
fn the_configured_gps_instance_gives_the_clock_and_an_offset_by_hand_overrides() {
    let mut o = joint();
    o.settings.gps_instance = 1;
    let (records, _) = read(&full_log(), &o).unwrap();
    assert_eq!(
        messages(&records)[0].stamp_ns(),
        1_000_100_000 + OFFSET_NS + 3_000_000_000
    );
    let mut o = joint();
    o.clock_offset_ns = Some(-1_000_000_000_000);
    let (records, summary) = read(&full_log(), &o).unwrap();
    // Before the epoch now: every message is refused, by name.
    assert!(messages(&records).is_empty());
    assert_eq!(summary.bad.get("before_epoch"), Some(&15));
    o.clock_offset_ns = Some(i128::from(OFFSET_NS));
    let (records, summary) = read(&full_log(), &o).unwrap();
    assert_eq!(messages(&records)[0].stamp_ns(), 1_000_100_000 + OFFSET_NS);
    assert!(summary.clock.unwrap().contains("by hand"));
}

#[test]
fn no_gps_time_is_no_clock_and_names_what_is_logged() {
    let mut w = W::new();
    w.format(ATT_DEF).add(0, 0, "vehicle_attitude");
    w.data(0, &attitude(5, LEVEL));
    let err = read(&w.0, &joint()).unwrap_err();
    assert!(matches!(err, OpenError::NoClock { .. }), "{err}");
    assert!(
        err.to_string()
            .contains("neither vehicle_gps_position nor sensor_gps"),
        "{err}"
    );
    // A GPS without a time fix (time_utc_usec 0) is no clock either.
    w.format(GPS_DEF)
        .add(2, 1, "sensor_gps")
        .data(1, &P::default().u64(9).u64(0).u8(0).0);
    let mut o = joint();
    o.settings.gps_instance = 2;
    let err = read(&w.0, &o).unwrap_err();
    assert!(err.to_string().contains("sensor_gps instance 2"), "{err}");
}

#[test]
fn a_gimbal_needs_its_kind() {
    let err = read(&full_log(), &options(None)).unwrap_err();
    assert!(matches!(err, OpenError::Settings { .. }));
    assert!(err.to_string().contains("[vehicles.uav-1]"), "{err}");
    // Another instance configured: no gimbal stream, the kind not needed, a note says why.
    let mut o = options(None);
    o.settings.gimbal_instance = 1;
    let (_, summary) = read(&full_log(), &o).unwrap();
    assert!(
        summary
            .notes
            .iter()
            .any(|n| n.contains("only as instance(s) [0]")),
        "{:?}",
        summary.notes
    );
}

/// A horizon-stabilised gimbal's samples are handed on with the yaw frame its
/// `device_flags` say (or the configured one), the angles those of a joint-angle gimbal.
#[test]
fn a_horizon_stabilised_gimbal_gives_samples_with_their_yaw_frame() {
    use boresight_schemas::GimbalYaw;
    let mut w = W::new();
    w.format(ATT_DEF)
        .format(GPS_DEF)
        .format(GIM_DEF)
        .add(0, 0, "vehicle_attitude")
        .add(0, 1, "sensor_gps")
        .add(0, 4, "gimbal_device_attitude_status");
    // 30° about z, then the flags: earth frame, vehicle frame, the lock alone, none.
    let (s, c) = (15f32.to_radians().sin(), 15f32.to_radians().cos());
    let q = [c, 0.0, 0.0, s];
    for (k, flags) in [64u16, 32, 16, 0].into_iter().enumerate() {
        let t = 1_000_000 + k as u64 * 1_000_000;
        w.data(1, &gps(t, 0));
        w.data(0, &attitude(t + 100, LEVEL));
        w.data(
            4,
            &P::default().u64(t + 300).u16(flags).u16(0).q(q).u32(0).0,
        );
    }
    let frames = |yaw_frame| {
        let kind = GimbalKind::HorizonStabilised {
            yaw_frame,
            reference_vehicle: None,
        };
        let (records, summary) = read(&w.0, &options(Some(kind))).unwrap();
        assert_eq!(summary.messages.get("gimbal"), Some(&4), "{summary:?}");
        records
            .iter()
            .filter_map(|r| match r {
                Record::Horizon(h) => {
                    assert_eq!(h.gimbal.vehicle.as_str(), "uav-1");
                    // q rotates camera vectors into G: the camera is 30° right of G's x.
                    assert!((h.gimbal.yaw_rad - 30f64.to_radians()).abs() < 1e-6);
                    Some(h.yaw)
                }
                _ => None,
            })
            .collect::<Vec<_>>()
    };
    use GimbalYaw::{Earth, Vehicle};
    assert_eq!(
        frames(YawFrame::FromFlags),
        [Earth, Vehicle, Earth, Vehicle]
    );
    assert_eq!(frames(YawFrame::Vehicle), [Vehicle; 4]);
    assert_eq!(frames(YawFrame::Earth), [Earth; 4]);

    // Without device_flags, `from_flags` cannot be read: said, and the gimbal not used.
    let mut w = W::new();
    w.format(ATT_DEF)
        .format(GPS_DEF)
        .format("gimbal_device_attitude_status:uint64_t timestamp;float[4] q;")
        .add(0, 1, "sensor_gps")
        .add(0, 4, "gimbal_device_attitude_status")
        .data(1, &gps(1_000_000, 0))
        .data(4, &P::default().u64(1_000_300).q(q).0);
    let kind = GimbalKind::HorizonStabilised {
        yaw_frame: YawFrame::FromFlags,
        reference_vehicle: None,
    };
    let (records, summary) = read(&w.0, &options(Some(kind))).unwrap();
    assert!(!records.iter().any(|r| matches!(r, Record::Horizon(_))));
    assert!(
        summary
            .notes
            .iter()
            .any(|n| n.contains("has no device_flags")),
        "{:?}",
        summary.notes
    );
}

#[test]
fn missing_topics_get_one_note_each() {
    let mut w = W::new();
    w.format(GPS_DEF)
        .add(0, 0, "sensor_gps")
        .data(0, &gps(1, 0));
    let (records, summary) = read(&w.0, &options(None)).unwrap();
    assert!(records.is_empty());
    for topic in [
        "gimbal_device_attitude_status",
        "vehicle_attitude",
        "vehicle_global_position",
    ] {
        assert_eq!(
            summary
                .notes
                .iter()
                .filter(|n| n.contains(&format!("no {topic}")))
                .count(),
            1,
            "{topic}: {:?}",
            summary.notes
        );
    }
}

#[test]
fn faults_invalid_fixes_and_bad_quaternions_are_refused_by_name() {
    let mut w = W::new();
    w.format(ATT_DEF)
        .format(GPS_DEF)
        .format(POS_DEF)
        .format(INNER_DEF)
        .format(GIM_DEF)
        .add(0, 1, "sensor_gps")
        .data(1, &gps(10, 0))
        .add(0, 0, "vehicle_attitude")
        .add(0, 3, "vehicle_global_position")
        .add(0, 4, "gimbal_device_attitude_status")
        .data(0, &attitude(20, [0.0; 4]))
        .data(0, &attitude(20, [f32::NAN, 0.0, 0.0, 0.0]))
        .data(4, &gimbal(30, LEVEL, 0x008))
        .data(4, &gimbal(30, LEVEL, 0x004)) // at a limit: still true
        .data(4, &gimbal(30, [2.0, 0.0, 0.0, 0.0], 0))
        .data(3, &position(40, 31.0, 0))
        .data(3, &position(40, 95.0, 1))
        .data(3, &position(40, 31.0, 1)[..30])
        .data(9, &[1, 2, 3]);
    let (records, summary) = read(&w.0, &joint()).unwrap();
    let reasons: Vec<&str> = bads(&records).iter().map(|b| b.reason).collect();
    assert_eq!(
        reasons,
        [
            "attitude_not_unit",
            "attitude_not_finite",
            "gimbal_failure",
            "gimbal_not_unit",
            "geo_not_valid",
            "invalid",
            "short_data",
            "unknown_msg_id"
        ]
    );
    assert_eq!(messages(&records).len(), 1);
    assert_eq!(summary.bad.values().sum::<u64>(), 8);
}

#[test]
fn msg_ids_in_any_order_and_up_to_65535_map_and_a_reused_one_is_refused() {
    let mut w = W::new();
    w.format(ATT_DEF)
        .format(GPS_DEF)
        .add(0, u16::MAX, "sensor_gps")
        .data(u16::MAX, &gps(10, 0))
        .add(0, 7, "vehicle_attitude")
        .add(0, 0, "sensor_gps")
        .data(7, &attitude(20, LEVEL))
        .data(0, &gps(30, 0))
        .add(0, 7, "vehicle_attitude")
        .data(7, &attitude(40, LEVEL))
        .data(1, &[0; 8]);
    let (records, summary) = read(&w.0, &joint()).unwrap();
    let reasons: Vec<&str> = bads(&records).iter().map(|b| b.reason).collect();
    assert_eq!(reasons, ["duplicate_msg_id", "unknown_msg_id"]);
    let stamps: Vec<u64> = messages(&records).iter().map(|m| m.stamp_ns()).collect();
    assert_eq!(
        stamps.len(),
        2,
        "both attitudes map, by the GPS of msg_id 65535"
    );
    assert_eq!(summary.bad.values().sum::<u64>(), 2);
}

#[test]
fn without_alt_ellipsoid_the_height_goes_through_egm96() {
    let def = "vehicle_global_position:uint64_t timestamp;double lat;double lon;float alt;";
    let mut w = W::new();
    w.format(def)
        .format(GPS_DEF)
        .add(0, 0, "sensor_gps")
        .data(0, &gps(1, 0));
    w.add(0, 1, "vehicle_global_position")
        .data(1, &P::default().u64(2).f64(31.46).f64(104.68).f32(500.0).0);
    let (records, summary) = read(&w.0, &options(None)).unwrap();
    let Message::Geo(g) = messages(&records)[0] else {
        panic!()
    };
    let expected = vehicle::amsl_to_ellipsoid_m(31.46, 104.68, 500.0);
    assert_eq!(g.alt_m, expected);
    assert!(
        (g.alt_m - 500.0).abs() > 1.0,
        "the undulation there is tens of metres"
    );
    assert_eq!((g.vel_ned_mps, g.h_acc_m), (None, None));
    assert!(summary.notes.iter().any(|n| n.contains("no alt_ellipsoid")));
}

#[test]
fn fields_are_found_by_name_through_nesting_and_padding() {
    let mut f = Formats::default();
    f.add(POS_DEF.as_bytes()).unwrap();
    f.add(INNER_DEF.as_bytes()).unwrap();
    // timestamp 8 + inner (2 + 2 padding + 8) = 20.
    assert_eq!(
        f.field("vehicle_global_position", "lat").unwrap().offset,
        20
    );
    let b = f.field("vehicle_global_position", "extra.b").unwrap();
    assert_eq!((b.offset, b.prim, b.len), (12, Prim::F32, 2));
    assert_eq!(
        f.field("vehicle_global_position", "_padding0"),
        Err(LayoutError::Absent)
    );
    assert_eq!(
        f.field("vehicle_global_position", "nope"),
        Err(LayoutError::Absent)
    );
    // A cycle, an undefined type and an array past any message are refused, not followed.
    f.add(b"a:b x;float y;").unwrap();
    f.add(b"b:a x;").unwrap();
    assert!(matches!(f.field("a", "y"), Err(LayoutError::Bad(_))));
    f.add(b"c:nothing x;float y;").unwrap();
    assert!(matches!(f.field("c", "y"), Err(LayoutError::Bad(_))));
    f.add(b"d:float[4000000000] x;float y;").unwrap();
    assert!(matches!(f.field("d", "y"), Err(LayoutError::Bad(_))));
    assert!(matches!(f.field("d", "x"), Err(LayoutError::Bad(_))));
    // Wide nesting is sized once per type.
    let mut wide = String::from("w0:");
    for i in 0..40 {
        wide.push_str(&format!("w1 f{i};"));
    }
    f.add(wide.as_bytes()).unwrap();
    for level in 1..12 {
        let mut def = format!("w{level}:");
        for i in 0..40 {
            def.push_str(&format!("w{} f{i};", level + 1));
        }
        f.add(def.as_bytes()).unwrap();
    }
    f.add(b"w12:uint8_t z;").unwrap();
    assert!(matches!(f.field("w0", "f39"), Err(LayoutError::Bad(_))));
    for bad in [
        &b"no colon"[..],
        b":float x;",
        b"x:",
        b"x:float;",
        b"x:float[z] y;",
        b"\xff:",
    ] {
        assert!(f.add(bad).is_err(), "{bad:?}");
    }
}

#[test]
fn wrong_magic_and_short_headers_are_not_ulog() {
    for (bytes, why) in [
        (&b""[..], "no ULog magic"),
        (b"ULog", "ends inside the 16-byte header"),
        (
            b"ULog\x01\x12\x35\x01\x00\x00",
            "ends inside the 16-byte header",
        ),
        (b"\x89PNG\r\n\x1a\n-------", "no ULog magic"),
    ] {
        let err = read(bytes, &joint()).unwrap_err();
        assert!(matches!(err, OpenError::NotThisFormat { .. }), "{err}");
        assert!(err.to_string().contains(why), "{err}");
    }
}

#[test]
fn unknown_incompat_flags_refuse_the_file() {
    let mut body = [0u8; 40];
    body[8] = 0x02;
    let mut w = W::new();
    w.msg(b'B', &body);
    let err = read(&w.0, &joint()).unwrap_err();
    assert!(err.to_string().contains("incompatible flag bits"), "{err}");
}

#[test]
fn appended_data_is_read_and_the_message_it_cuts_discarded() {
    let mut w = W::new();
    let b_at = w.0.len();
    w.msg(b'B', &[0u8; 40]);
    w.format(ATT_DEF)
        .format(GPS_DEF)
        .format(POS_DEF)
        .format(INNER_DEF);
    w.add(0, 1, "sensor_gps").data(1, &gps(10, 0));
    w.add(0, 0, "vehicle_attitude")
        .data(0, &attitude(20, LEVEL));
    // The logger stopped mid-message: half an attitude, then the appended data.
    let half = {
        let mut h = W(Vec::new());
        h.data(0, &attitude(30, LEVEL));
        h.0
    };
    w.0.extend_from_slice(&half[..10]);
    let appended_at = w.0.len() as u64;
    w.data(0, &attitude(40, LEVEL));
    // Set the flag and the offset.
    w.0[b_at + 3 + 8] = 1;
    w.0[b_at + 3 + 16..b_at + 3 + 24].copy_from_slice(&appended_at.to_le_bytes());
    let (records, summary) = read(&w.0, &options(None)).unwrap();
    let stamps: Vec<u64> = messages(&records)
        .iter()
        .map(|m| m.stamp_ns() - OFFSET_NS)
        .collect();
    assert_eq!(stamps, [20_000, 40_000]);
    assert_eq!(summary.bad.get("cut_message"), Some(&1));
    // Cut inside the message header too.
    let mut v = w.0.clone();
    let at = appended_at as usize;
    v.splice(at - 10..at, [7u8]);
    let new_at = (at - 9) as u64;
    v[b_at + 3 + 16..b_at + 3 + 24].copy_from_slice(&new_at.to_le_bytes());
    let (records, _) = read(&v, &options(None)).unwrap();
    assert_eq!(messages(&records).len(), 2);
}

#[test]
fn a_truncated_log_keeps_what_came_before_at_every_cut() {
    let log = full_log();
    let (all, _) = read(&log, &joint()).unwrap();
    let mut previous = 0;
    for len in 0..log.len() {
        let cut = &log[..len];
        match read(cut, &joint()) {
            Ok((records, summary)) => {
                assert!(bads(&records).is_empty(), "{len}: {:?}", bads(&records));
                let n = records.len();
                assert!(n >= previous && all[..n] == records[..], "{len}");
                previous = n;
                if let Some(why) = &summary.stopped_early {
                    assert!(why.contains("ends inside"), "{why}");
                }
            }
            Err(e) => assert!(
                matches!(
                    e,
                    OpenError::NotThisFormat { .. } | OpenError::NoClock { .. }
                ),
                "{len}: {e}"
            ),
        }
    }
    // A message claiming more than is left stops reading, saying where.
    let mut lying = log.clone();
    lying.extend_from_slice(&[0xff, 0xff, b'D', 1, 2, 3]);
    let (records, summary) = read(&lying, &joint()).unwrap();
    assert_eq!(records, all);
    let why = summary.stopped_early.unwrap();
    assert!(why.contains(&format!("byte {}", log.len())), "{why}");
}

/// A small xorshift, for reproducible garbage.
fn noise(seed: &mut u64) -> u64 {
    *seed ^= *seed << 13;
    *seed ^= *seed >> 7;
    *seed ^= *seed << 17;
    *seed
}

#[test]
fn garbage_and_flipped_bytes_never_panic() {
    let log = full_log();
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    for round in 0..3000 {
        let mut bytes = log.clone();
        if round % 3 == 0 {
            // Garbage after the header.
            bytes.truncate(HEADER);
            let n = (noise(&mut seed) % 600) as usize;
            bytes.extend((0..n).map(|_| noise(&mut seed) as u8));
        } else {
            for _ in 0..1 + noise(&mut seed) % 8 {
                let at = HEADER + (noise(&mut seed) as usize) % (bytes.len() - HEADER);
                bytes[at] = noise(&mut seed) as u8;
            }
        }
        if let Ok((records, summary)) = read(&bytes, &joint()) {
            for r in &records {
                if let Record::Message(m) = r {
                    m.validate().unwrap();
                }
            }
            assert_eq!(
                summary.bad.values().sum::<u64>(),
                bads(&records).len() as u64
            );
        }
    }
}

const HEADER: usize = wire::HEADER_LEN;
