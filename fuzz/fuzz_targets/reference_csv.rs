#![no_main]
//! Fuzz target `reference_csv`: see `glassbox::fuzzing::reference_csv`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| glassbox::fuzzing::reference_csv(data));
