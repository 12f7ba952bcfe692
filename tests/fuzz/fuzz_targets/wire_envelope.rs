//! The postcard envelope every zenoh payload travels in: any bytes decode to a typed
//! value or an error, never a panic; what decodes re-encodes to bytes that decode to the
//! same bytes again (no two readings of one payload; bytes, not values, because an
//! unvalidated NaN is not equal to itself).
#![no_main]

use boresight_schemas::wire::{decode, decode_message, encode};
use boresight_schemas::{Calibration, PointReply, PointRequest, Status};
use libfuzzer_sys::fuzz_target;

fn round_trips<T: serde::Serialize + serde::de::DeserializeOwned>(bytes: &[u8]) {
    if let Ok(value) = decode::<T>(bytes) {
        let again = encode(&value).expect("a decoded value encodes");
        let back: T = decode(&again).expect("what was encoded decodes");
        assert_eq!(encode(&back).expect("encodes"), again);
    }
}

fuzz_target!(|bytes: &[u8]| {
    if let Ok(message) = decode_message(bytes) {
        let again = encode(&message).expect("a decoded message encodes");
        assert_eq!(decode_message(&again).expect("decodes again"), message);
    }
    round_trips::<Calibration>(bytes);
    round_trips::<Status>(bytes);
    round_trips::<PointRequest>(bytes);
    round_trips::<PointReply>(bytes);
});
