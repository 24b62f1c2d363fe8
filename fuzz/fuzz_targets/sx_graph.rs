#![no_main]
//! Fuzz target `sx_graph`: see `glassbox::fuzzing::sx_graph`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| glassbox::fuzzing::sx_graph(data));
