//! Every iceoryx2 payload of the own streams and the fleet services, read from arbitrary
//! bytes as shared memory would hold them: the conversion to a message validates (NaN,
//! infinities, out-of-range angles, bad ids, lengths past the buffer) and never panics.
#![no_main]

use boresight_schemas::VehicleId;
use boresight_schemas::shm::{
    AttitudeSample, CameraSample, FleetSample, GeoSample, GimbalSample, IdSlot, MountSample,
    TrackSample,
};
use libfuzzer_sys::fuzz_target;

/// Reads fields off the input in order, zero once it runs out.
struct Fields<'a>(&'a [u8]);

impl Fields<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        let n = N.min(self.0.len());
        out[..n].copy_from_slice(&self.0[..n]);
        self.0 = &self.0[n..];
        out
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
    fn f64s<const N: usize>(&mut self) -> [f64; N] {
        std::array::from_fn(|_| self.f64())
    }
    fn slot(&mut self) -> IdSlot {
        IdSlot {
            bytes: self.take(),
            len: self.u8(),
        }
    }
}

/// The sample on its own service and on a fleet service.
macro_rules! check {
    ($sample:expr, $slot:expr, $vehicle:expr $(,)?) => {{
        let sample = $sample;
        if let Ok(message) = sample.to_message($vehicle) {
            message.validate().expect("a converted sample is valid");
        }
        let fleet = FleetSample {
            vehicle: $slot,
            sample,
        };
        if let Ok(message) = fleet.to_message() {
            message
                .validate()
                .expect("a converted fleet sample is valid");
        }
    }};
}

fuzz_target!(|bytes: &[u8]| {
    let vehicle = VehicleId::new("uav-1").expect("a valid id");
    let mut f = Fields(bytes);
    let slot = f.slot();
    match f.u8() % 6 {
        0 => check!(
            AttitudeSample {
                stamp_ns: f.u64(),
                yaw_rad: f.f64(),
                pitch_rad: f.f64(),
                roll_rad: f.f64()
            },
            slot,
            &vehicle,
        ),
        1 => check!(
            GimbalSample {
                stamp_ns: f.u64(),
                yaw_rad: f.f64(),
                pitch_rad: f.f64(),
                roll_rad: f.f64()
            },
            slot,
            &vehicle,
        ),
        2 => check!(
            GeoSample {
                stamp_ns: f.u64(),
                lat_deg: f.f64(),
                lon_deg: f.f64(),
                alt_m: f.f64(),
                vel_ned_mps: f.f64s(),
                h_acc_m: f.f64(),
                v_acc_m: f.f64(),
                flags: f.u32(),
            },
            slot,
            &vehicle,
        ),
        3 => check!(
            TrackSample {
                stamp_ns: f.u64(),
                pixel: f.f64s(),
                target: f.take(),
                target_len: f.u8()
            },
            slot,
            &vehicle,
        ),
        4 => check!(
            CameraSample {
                stamp_ns: f.u64(),
                focal_length_m: f.f64(),
                pixel_pitch_m: f.f64s(),
                principal_point_px: f.f64s(),
                resolution_px: [f.u32(), f.u32()],
            },
            slot,
            &vehicle,
        ),
        _ => check!(
            MountSample {
                stamp_ns: f.u64(),
                lever_arm_m: f.f64s()
            },
            slot,
            &vehicle
        ),
    }
});
