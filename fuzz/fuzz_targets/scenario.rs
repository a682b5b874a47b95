//! The scenario loader fed any text: a scenario or a typed error, never a panic; and a
//! scenario it accepts builds a simulation (whose own checks never panic either).
#![no_main]

use host_sim::scenario::Scenario;
use host_sim::sim::Sim;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match Scenario::from_toml_named(text, "fuzz.toml") {
        Ok(s) => {
            // (Only small worlds: the fuzzer would otherwise spend its time simulating.)
            if s.robots.len() <= 8 {
                let _ = Sim::new(s, 1);
            }
        }
        Err(e) => {
            assert!(e.to_string().starts_with("fuzz.toml"), "{e}");
        }
    }
});
