//! An MCAP recording from anywhere (`calibrate` and `replay` read them): any bytes read
//! to messages that print back to the same messages, or to a clear error; never a panic
//! that escapes, never a hang (libFuzzer's -timeout) or unbounded memory (-rss_limit_mb).
//! Inputs without the MCAP magic get it prepended, so that the fuzzer explores records
//! rather than rediscovering eight bytes.
#![no_main]

use std::sync::Once;

use boresight_record::read::MAGIC;
use boresight_record::read_bytes;
use boresight_schemas::jsonl::{parse_line, to_line};
use libfuzzer_sys::fuzz_target;

static QUIET: Once = Once::new();

fuzz_target!(|bytes: &[u8]| {
    // The reader catches a panic of the mcap crate on corrupt input and reports the file
    // as corrupt (`read_bytes`): that is handled input, so libFuzzer's abort-on-panic
    // hook is replaced by a silent one. Everything else still fails the run.
    QUIET.call_once(|| std::panic::set_hook(Box::new(|_| {})));
    let owned;
    let input = if bytes.starts_with(MAGIC) {
        bytes
    } else {
        owned = [MAGIC, bytes].concat();
        &owned[..]
    };
    if let Ok(recording) = read_bytes(input) {
        for m in &recording.messages {
            let line = to_line(m).expect("a read message prints");
            assert_eq!(&parse_line(&line).expect("its line parses"), m);
        }
    }
});
