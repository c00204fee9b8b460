//! Any bytes as a controller config: never a panic; what is accepted validates.
#![no_main]

use libfuzzer_sys::fuzz_target;
use controller::config::ControllerConfig;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(cfg) = ControllerConfig::from_toml(text) {
        assert!(cfg.validate().is_ok());
    }
});
