#![no_main]
// The colour-texture decoder behind `--albedo` (glTF baseColorTexture, OBJ map_Kd): PNG or
// JPEG bytes, decided by their magic as the loader does. A texture that decodes is sampled at a
// few UVs (wrap arithmetic, bilinear indexing) so a size the decoder and the texel buffer
// disagree on is found too.
use obscurance::scene::material::decode_texture;
use std::path::Path;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Ok(t) = decode_texture(Path::new("fuzz.gltf"), data) else {
        return;
    };
    assert_eq!(t.texels.len(), t.width * t.height);
    for uv in [
        [0.0, 0.0],
        [0.999, 0.5],
        [-3.25, 7.5],
        [1e30, -1e30],
        [f32::NAN, 0.5],
    ] {
        let _ = t.sample(uv);
    }
});
