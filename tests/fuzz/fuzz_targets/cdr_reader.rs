//! The ROS 2 bag reader's decoding: a `ros2msg` schema parsed and compiled, then a CDR
//! message decoded by it. The input is `schema text \0 message`; the message is also
//! decoded by two real schemas (vision_msgs 4.x Detection2DArray, PX4's VehicleAttitude),
//! so the decoder sees arbitrary bytes behind a valid definition. Nothing may panic, and a
//! decode touches at most the message's bytes (lengths are checked before use).
#![no_main]

use std::sync::OnceLock;

use boresight_inputs::ros2::cdr::Program;
use boresight_inputs::ros2::msgdef::parse;
use libfuzzer_sys::fuzz_target;

const DETECTIONS: &str = "std_msgs/Header header\nDetection2D[] detections\n\
    ===\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
    ===\nMSG: vision_msgs/Detection2D\nstd_msgs/Header header\nObjectHypothesisWithPose[] results\nBoundingBox2D bbox\nstring id\n\
    ===\nMSG: vision_msgs/ObjectHypothesisWithPose\nObjectHypothesis hypothesis\nfloat64[36] covariance\n\
    ===\nMSG: vision_msgs/ObjectHypothesis\nstring class_id\nfloat64 score\n\
    ===\nMSG: vision_msgs/BoundingBox2D\nPose2D center\nfloat64 size_x\nfloat64 size_y\n\
    ===\nMSG: vision_msgs/Pose2D\nPoint2D position\nfloat64 theta\n\
    ===\nMSG: vision_msgs/Point2D\nfloat64 x\nfloat64 y\n";
const ATTITUDE: &str =
    "uint64 timestamp\nuint64 timestamp_sample\nfloat32[4] q\nfloat32[4] delta_q_reset\nuint8 c\n";
const PATHS: [&str; 6] = [
    "header.stamp.sec",
    "detections.bbox.center.position.x",
    "detections.id",
    "detections.results.hypothesis.class_id",
    "q",
    "timestamp",
];

fn programs() -> &'static [Program; 2] {
    static P: OnceLock<[Program; 2]> = OnceLock::new();
    P.get_or_init(|| {
        let d = parse("vision_msgs/msg/Detection2DArray", DETECTIONS.as_bytes()).unwrap();
        let a = parse("px4_msgs/msg/VehicleAttitude", ATTITUDE.as_bytes()).unwrap();
        [
            Program::compile(&d, &PATHS).unwrap(),
            Program::compile(&a, &PATHS).unwrap(),
        ]
    })
}

fuzz_target!(|data: &[u8]| {
    let mut out = Vec::new();
    let (schema, message) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &[][..]),
    };
    if let Ok(defs) = parse("fuzz_msgs/msg/Root", schema) {
        if let Ok(program) = Program::compile(&defs, &PATHS) {
            let _ = program.decode(message, &mut out);
            assert!(out.len() <= message.len() + 1);
        }
    }
    for p in programs() {
        let _ = p.decode(data, &mut out);
        assert!(out.len() <= data.len());
    }
});
