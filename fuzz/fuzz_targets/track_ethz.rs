#![no_main]
//! Fuzz target `track_ethz`: see `glassbox::fuzzing::track_ethz`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| glassbox::fuzzing::track_ethz(data));
