//! The MAVLink frame path of `boresight mavlink` and of tlog reading: bytes as a stream
//! cut anywhere, as datagrams and as a tlog, through the decoder and every decoded frame
//! through the bridge. Nothing panics; every message the bridge emits is valid; the
//! decoder accounts for every frame.
#![no_main]

use boresight_mavlink::mavlink::dialects::common::MavMessage;
use boresight_mavlink::{Bridge, BridgeConfig, StreamDecoder, TlogReader};
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;

const CONFIG: &str = r#"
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

fn bridge(frames: impl IntoIterator<Item = (u8, u8, MavMessage)>) {
    static PARSED: OnceLock<BridgeConfig> = OnceLock::new();
    let config = PARSED.get_or_init(|| toml::from_str(CONFIG).expect("the fixed config parses"));
    let mut bridge = Bridge::new(config.clone()).expect("the fixed config is valid");
    let mut receipt_ns = 1_700_000_000_000_000_000u64;
    for (system, component, message) in frames {
        receipt_ns += 10_000_000;
        for out in bridge.push(receipt_ns, system, component, &message) {
            out.validate()
                .expect("the bridge emits only valid messages");
        }
    }
}

fuzz_target!(|bytes: &[u8]| {
    // A stream cut at a point the input chooses.
    let cut = bytes
        .first()
        .map_or(0, |&b| usize::from(b))
        .min(bytes.len());
    let mut stream = StreamDecoder::new();
    let mut frames = stream.push_stream(&bytes[..cut]);
    frames.extend(stream.push_stream(&bytes[cut..]));
    assert_eq!(stream.stats().frames as usize, frames.len());
    bridge(
        frames
            .into_iter()
            .map(|f| (f.system_id, f.component_id, f.message)),
    );

    let mut datagrams = StreamDecoder::new();
    let frames = datagrams.push_datagram(bytes);
    bridge(
        frames
            .into_iter()
            .map(|f| (f.system_id, f.component_id, f.message)),
    );

    let records: Vec<_> = TlogReader::new(bytes).collect();
    bridge(
        records
            .into_iter()
            .map(|r| (r.frame.system_id, r.frame.component_id, r.frame.message)),
    );
});
