#![no_main]
mod scene_common;
libfuzzer_sys::fuzz_target!(|data: &[u8]| scene_common::run("fuzz.ply", data));
