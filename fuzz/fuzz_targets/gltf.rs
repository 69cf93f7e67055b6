#![no_main]
mod scene_common;
// GLB when the bytes say so (the crate decides by the magic, not the name), else .gltf JSON.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let name = if data.starts_with(b"glTF") {
        "fuzz.glb"
    } else {
        "fuzz.gltf"
    };
    scene_common::run(name, data)
});
