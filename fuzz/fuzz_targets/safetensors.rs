#![no_main]
//! Fuzz target `safetensors`: see `glassbox::fuzzing::safetensors`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| glassbox::fuzzing::safetensors(data));
