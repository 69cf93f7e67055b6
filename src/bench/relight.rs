//! Relighting the stored w with moved lights against a full bake (trace and light).

use super::*;

/// A full bake against relighting from its stored w.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RelightRow {
    pub scene: String,
    /// The scene file measured (absolute when it could be resolved); `null` for the
    /// procedural scene. Extends the schema: `scene` stays its name (the file stem).
    pub scene_path: Option<String>,
    pub patches: usize,
    pub samples: u32,
    pub bake_seconds: f64,
    pub relight_seconds: f64,
    /// bake_seconds / relight_seconds.
    pub ratio: f64,
    pub shadow_rays: u64,
}

/// Two point lights of unit-ish intensity placed inside the scene's bounds at fractions `at`.
fn lights_at(mesh: &Mesh, at: [[f32; 3]; 2]) -> Lights {
    let ext = mesh.bounds_max - mesh.bounds_min;
    Lights {
        ambient: [0.2; 3],
        beta: 0.0,
        lights: at
            .iter()
            .map(|f| Light {
                kind: LightKind::Point(mesh.to_file(mesh.bounds_min + ext * Vec3::from_array(*f))),
                intensity: [1.0e4; 3],
            })
            .collect(),
    }
}

/// A full production bake (trace + light) of the per-vertex patches, then relighting the
/// stored w with moved lights. Quick mode uses every 16th vertex.
pub(super) fn relight(s: &BenchScene, quick: bool) -> Result<RelightRow> {
    let mesh = &s.mesh;
    let mut patches = vertex_patches(mesh, &vertex_normals(mesh));
    if quick {
        patches = patches.into_iter().step_by(16).collect();
    }
    let params = s.params.clone();
    let tracer = be::build(BackendKind::Auto, mesh)?;
    let control = Control::default();
    let t = Instant::now();
    let out = bake::trace_patches(tracer.as_ref(), mesh, &patches, &params, &control)?;
    let w: Vec<f32> = out.estimates.iter().map(|e| e.w as f32).collect();
    let before = lights_at(mesh, [[0.3, 0.9, 0.4], [0.7, 0.8, 0.6]]);
    let _ = bake::light_patches(
        tracer.as_ref(),
        mesh,
        &patches,
        &w,
        &before,
        &params,
        &control,
    )?;
    let bake_seconds = t.elapsed().as_secs_f64();
    let moved = lights_at(mesh, [[0.6, 0.85, 0.3], [0.2, 0.7, 0.7]]);
    let t = Instant::now();
    let (_, stats) = bake::light_patches(
        tracer.as_ref(),
        mesh,
        &patches,
        &w,
        &moved,
        &params,
        &control,
    )?;
    let relight_seconds = t.elapsed().as_secs_f64();
    Ok(RelightRow {
        scene: s.name.clone(),
        scene_path: s.path.clone(),
        patches: patches.len(),
        samples: params.samples,
        bake_seconds,
        relight_seconds,
        ratio: bake_seconds / relight_seconds.max(1e-12),
        shadow_rays: stats.shadow_rays,
    })
}
