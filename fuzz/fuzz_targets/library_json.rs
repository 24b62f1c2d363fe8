#![no_main]
//! Fuzz target `library_json`: see `glassbox::fuzzing::library_json`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| glassbox::fuzzing::library_json(data));
