//! An ArduPilot DataFlash log from anywhere (`calibrate` reads them): any bytes read to
//! records whose messages validate, a summary, or an open error; never a panic, a hang
//! (libFuzzer's -timeout) or unbounded memory (-rss_limit_mb). The first byte chooses
//! whether the input gets a prefix of FMT definitions (FMT, ATT, POS, GPS, GPA, MNT, FMTU,
//! MULT) so that the fuzzer explores data messages rather than rediscovering the layouts.
#![no_main]

use std::io::Cursor;
use std::path::Path;

use boresight_inputs::dataflash::DataFlashReader;
use boresight_inputs::horizon::References;
use boresight_inputs::source::Record;
use boresight_inputs::vehicle::{GimbalKind, ReadOptions, VehicleSettings, YawFrame};
use boresight_schemas::VehicleId;
use libfuzzer_sys::fuzz_target;

fn fmt(out: &mut Vec<u8>, ty: u8, name: &str, format: &str, columns: &str) {
    let size: usize = format
        .bytes()
        .map(|c| match c {
            b'b' | b'B' | b'M' => 1,
            b'h' | b'H' | b'c' | b'C' => 2,
            b'i' | b'I' | b'e' | b'E' | b'f' | b'L' | b'n' => 4,
            b'q' | b'Q' | b'd' => 8,
            b'N' => 16,
            _ => 64,
        })
        .sum();
    let mut payload = [0u8; 86];
    payload[0] = ty;
    payload[1] = (3 + size) as u8;
    payload[2..2 + name.len()].copy_from_slice(name.as_bytes());
    payload[6..6 + format.len()].copy_from_slice(format.as_bytes());
    payload[22..22 + columns.len()].copy_from_slice(columns.as_bytes());
    out.extend_from_slice(&[0xA3, 0x95, 128]);
    out.extend_from_slice(&payload);
}

fn prefix() -> Vec<u8> {
    let mut out = Vec::new();
    fmt(&mut out, 128, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns");
    fmt(&mut out, 1, "ATT", "QffffffB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,AEKF");
    fmt(&mut out, 2, "POS", "QLLfff", "TimeUS,Lat,Lng,Alt,RelHomeAlt,RelOriginAlt");
    fmt(&mut out, 3, "GPS", "QBBIHBcLLeffffB",
        "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U");
    fmt(&mut out, 4, "GPA", "QBCCCCfBIH", "TimeUS,I,VDop,HAcc,VAcc,SAcc,YAcc,VV,SMS,Delta");
    fmt(&mut out, 5, "MNT", "QBfffffffff",
        "TimeUS,I,DRoll,Roll,DPitch,Pitch,DYawB,YawB,DYawE,YawE,Dist");
    fmt(&mut out, 6, "FMTU", "QBNN", "TimeUS,FmtType,UnitIds,MultIds");
    fmt(&mut out, 7, "MULT", "Qbd", "TimeUS,Id,Mult");
    fmt(&mut out, 8, "GPS2", "QBIHBcLLe", "TimeUS,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt");
    out
}

fuzz_target!(|bytes: &[u8]| {
    let Some((&choice, rest)) = bytes.split_first() else {
        return;
    };
    let input = if choice & 1 == 1 {
        [prefix(), rest.to_vec()].concat()
    } else {
        rest.to_vec()
    };
    let options = ReadOptions {
        vehicle: VehicleId::new("uav-1").unwrap(),
        settings: VehicleSettings {
            // Bits 3-4: the mount as joint angles, or horizon-stabilised in the vehicle's
            // or the earth's yaw frame.
            gimbal: Some(match (choice >> 3) & 3 {
                1 => GimbalKind::HorizonStabilised {
                    yaw_frame: YawFrame::Vehicle,
                    reference_vehicle: None,
                },
                2 => GimbalKind::HorizonStabilised {
                    yaw_frame: YawFrame::Earth,
                    reference_vehicle: None,
                },
                _ => GimbalKind::JointAngles,
            }),
            lever_arm_m: Some([0.5, 0.0, 0.2]),
            gps_instance: (choice >> 1) & 1,
            ..VehicleSettings::default()
        },
        clock_offset_ns: (choice & 4 != 0).then_some(1_700_000_000_000_000_000),
    };
    let Ok(mut reader) = DataFlashReader::new(Cursor::new(&input[..]), Path::new("f.bin"), &options)
    else {
        return;
    };
    let mut references = References::new([(&options.vehicle, &options.settings)]).unwrap();
    let mut n = 0u64;
    for record in reader.by_ref() {
        n += 1;
        if let Record::Message(m) = &record {
            m.validate().expect("handed-over messages validate");
        }
        references.push(record, &mut |r| {
            if let Record::Message(m) = r {
                m.validate().expect("the reference vehicle's messages validate");
            }
        });
    }
    let summary = reader.summary();
    let counted: u64 = summary.messages.values().sum::<u64>() + summary.bad.values().sum::<u64>();
    assert_eq!(counted, n, "every record is counted once");
});
