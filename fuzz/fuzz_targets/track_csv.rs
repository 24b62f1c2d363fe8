#![no_main]
//! Fuzz target `track_csv`: see `glassbox::fuzzing::track_csv`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| glassbox::fuzzing::track_csv(data));
