//! A target's GNSS track from anywhere (`calibrate ugv-1=car.gpx`, `car.nmea`): any bytes
//! read by the GPX and the NMEA reader to geo messages that pass validation, or to bad
//! records whose offsets lie in the input; never a panic, a hang or unbounded memory.
//! The first byte chooses the reader; for GPX, an odd one wraps the rest in a GPX
//! document's head and track, so that the fuzzer explores points rather than
//! rediscovering the root element.
#![no_main]

use boresight_inputs::gnss_track::{GpxReader, NmeaReader};
use boresight_inputs::source::Record;
use boresight_inputs::vehicle::{ReadOptions, VehicleSettings};
use boresight_schemas::VehicleId;
use libfuzzer_sys::fuzz_target;

const HEAD: &[u8] = b"<?xml version=\"1.0\"?><gpx version=\"1.1\"><trk><trkseg><trkpt lat=\"31.5\" lon=\"104.7\">";

fn check(records: impl Iterator<Item = Record>, len: usize) {
    for record in records {
        match record {
            Record::Message(m) => assert!(m.validate().is_ok(), "{m:?}"),
            Record::Bad(b) => assert!(b.offset as usize <= len, "{b:?} past {len}"),
            Record::Horizon(h) => panic!("a GNSS track has no gimbal: {h:?}"),
        }
    }
}

fuzz_target!(|bytes: &[u8]| {
    let Some((&mode, rest)) = bytes.split_first() else {
        return;
    };
    let options = ReadOptions {
        vehicle: VehicleId::new("ugv-1").unwrap(),
        settings: VehicleSettings::default(),
        clock_offset_ns: (mode & 4 != 0).then_some(18_000_000_000),
    };
    match mode & 3 {
        0 => check(NmeaReader::from_reader(rest, &options), rest.len()),
        1 => {
            let input = [HEAD, rest].concat();
            check(GpxReader::from_reader(&input[..], &options), input.len());
        }
        _ => check(GpxReader::from_reader(rest, &options), rest.len()),
    }
});
