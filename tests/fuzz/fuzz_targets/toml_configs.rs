//! The TOML configurations: the bridge's (`--mavlink-config`) and the engine's sections of
//! `boresight.toml`. Any text parses to a configuration or an error, never a panic, and a
//! bridge configuration that parses either validates or says why.
#![no_main]

use boresight_engine::calibrate::CalibrationConfig;
use boresight_engine::online::OnlineConfig;
use boresight_mavlink::BridgeConfig;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let Ok(text) = std::str::from_utf8(bytes) else {
        return;
    };
    if let Ok(config) = toml::from_str::<BridgeConfig>(text) {
        if config.validate().is_ok() {
            boresight_mavlink::Bridge::new(config).expect("a valid config makes a bridge");
        }
    }
    toml::from_str::<CalibrationConfig>(text).ok();
    toml::from_str::<OnlineConfig>(text).ok();
});
