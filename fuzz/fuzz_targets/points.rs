#![no_main]
use glam::DVec3;
use obscurance::patch::parse_points_csv;
use obscurance::scene::Mesh;
use std::sync::OnceLock;
static MESH: OnceLock<Mesh> = OnceLock::new();
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let mesh = MESH.get_or_init(|| {
        let p = vec![DVec3::ZERO, DVec3::X, DVec3::Y];
        Mesh::from_triangles(p, vec![[0, 1, 2]]).expect("a valid triangle")
    });
    let _ = parse_points_csv(std::path::Path::new("fuzz.csv"), data, mesh);
});
