#![no_main]
//! Fuzz target `regime`: see `glassbox::fuzzing::regime`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| glassbox::fuzzing::regime(data));
