//! Log format v1: any line parses to a validated message or a clear error, never a panic;
//! a message that parsed prints back to a line that parses to the same message.
#![no_main]

use boresight_schemas::jsonl::{parse_line, to_line};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let Ok(text) = std::str::from_utf8(bytes) else {
        return;
    };
    if let Ok(message) = parse_line(text) {
        let line = to_line(&message).expect("a parsed message prints");
        assert_eq!(parse_line(&line).expect("its line parses"), message);
    }
});
