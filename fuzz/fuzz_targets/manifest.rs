#![no_main]
//! Fuzz target `manifest`: see `glassbox::fuzzing::manifest`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| glassbox::fuzzing::manifest(data));
