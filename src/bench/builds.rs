//! Acceleration-structure builds: each BVH preset (with its bytes per triangle) and Embree's
//! default build, best of the repetitions, on all threads.

use super::kernels::preset_name;
use super::*;

/// One acceleration-structure build: best of the repetitions, on all threads.
#[derive(Clone, Debug, serde::Serialize)]
pub struct BuildRow {
    pub scene: String,
    /// The scene file measured (absolute when it could be resolved); `null` for the
    /// procedural scene. Extends the schema: `scene` stays its name (the file stem).
    pub scene_path: Option<String>,
    pub triangles: usize,
    /// `bvh` or `embree`.
    pub backend: String,
    /// BVH preset (`fast`, `balanced`, `quality`) or `default` (Embree's medium-quality build).
    pub preset: String,
    pub threads: usize,
    pub build_seconds: f64,
    /// Bytes of the structure per input triangle (BVH only; `null` for Embree).
    pub bytes_per_triangle: Option<f64>,
}

/// BVH builds per preset and Embree's default build, best of `reps`, on all threads.
pub(super) fn builds(s: &BenchScene, reps: usize, notes: &mut Vec<String>) -> Vec<BuildRow> {
    let mesh = &s.mesh;
    let threads = rayon::current_num_threads();
    let mut rows = Vec::new();
    let tris = mesh.triangle_count().max(1) as f64;
    for preset in [
        BuildPreset::Fast,
        BuildPreset::Balanced,
        BuildPreset::Quality,
    ] {
        let mut best = f64::INFINITY;
        let mut bytes = 0;
        for _ in 0..reps.max(1) {
            let t = Instant::now();
            let b = Bvh::build_with(mesh, preset);
            best = best.min(t.elapsed().as_secs_f64());
            bytes = b.bytes();
        }
        rows.push(BuildRow {
            scene: s.name.clone(),
            scene_path: s.path.clone(),
            triangles: mesh.triangle_count(),
            backend: "bvh".into(),
            preset: preset_name(preset),
            threads,
            build_seconds: best,
            bytes_per_triangle: Some(bytes as f64 / tris),
        });
    }
    if embree::AVAILABLE {
        let mut best = f64::INFINITY;
        for _ in 0..reps.max(1) {
            let t = Instant::now();
            match EmbreeBackend::with_options(mesh, &EmbreeOptions::default()) {
                Ok(_) => best = best.min(t.elapsed().as_secs_f64()),
                Err(e) => {
                    notes.push(format!("{}: embree build failed: {e}", s.name));
                    return rows;
                }
            }
        }
        rows.push(BuildRow {
            scene: s.name.clone(),
            scene_path: s.path.clone(),
            triangles: mesh.triangle_count(),
            backend: "embree".into(),
            preset: "default".into(),
            threads,
            build_seconds: best,
            bytes_per_triangle: None,
        });
    }
    rows
}
