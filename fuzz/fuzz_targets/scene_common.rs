// Shared by the scene targets: what a bake does with a scene that parsed (build the BVH, trace
// a few rays per vertex, render a tiny preview), so that a parse that lets through geometry the
// backend or the renderer cannot handle is found too.
use obscurance::backend::{self, BackendKind};
use obscurance::bake::{self, BakeParams};
use obscurance::job::render;
use obscurance::patch::{vertex_normals, vertex_patches};
use obscurance::scene::material::Materials;
use obscurance::scene::{Mesh, Scene, Targets, confine::Resources};
use std::path::Path;

struct Flat;
impl render::Shade for Flat {
    fn shade(&self, _tri: u32, b: [f32; 3]) -> [f32; 3] {
        b
    }
}

/// One worker: a panic on a second thread at the same moment kept libFuzzer from saving the
/// crashing input (it did, once, for the gltf target).
fn pool() -> &'static rayon::ThreadPool {
    static POOL: std::sync::OnceLock<rayon::ThreadPool> = std::sync::OnceLock::new();
    POOL.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .expect("a one-thread pool")
    })
}

pub fn run(name: &str, data: &[u8]) {
    pool().install(|| run_here(name, data))
}

fn run_here(name: &str, data: &[u8]) {
    let path = Path::new(name);
    let res = Resources::none(path);
    // A small budget keeps a declared-huge scene from eating the fuzzer's memory.
    let Ok(mesh) = Mesh::parse(path, data, &res, Some(256 << 20)) else {
        return;
    };
    if mesh.triangle_count() > 512 {
        return;
    }
    let Ok(tracer) = backend::build(BackendKind::Bvh, &mesh) else {
        return;
    };
    let normals = vertex_normals(&mesh);
    let patches = vertex_patches(&mesh, &normals);
    let mut params = BakeParams::preview();
    params.samples = 4;
    params.threads = 0; // the pool installed around this
    let _ = bake::trace_patches(
        tracer.as_ref(),
        &mesh,
        &patches,
        &params,
        &Default::default(),
    );
    let _ = render::render(tracer.as_ref(), &mesh, &Flat, 8, 6);
    // `--albedo`: the material table (glTF materials, textures in buffer views or data URIs).
    if let Ok(m) = Materials::of(&mesh) {
        for t in 0..mesh.triangle_count().min(16) {
            let _ = m.reflectivity(&mesh, t as u32, 0.25, 0.25);
        }
    }
    // Only glTF has instances (OBJ and PLY are one identity instance: the flat path above).
    if name.ends_with(".gltf") || name.ends_with(".glb") {
        two_level(path, data, &res, &params);
    }
}

/// The two-level load a bake with `--targets` does: the scene's first named instance receives,
/// every other instance is an occluder traced by reference (`instanced::build`), so instance
/// transforms the flattening accepted reach the TLAS and its ray transforms too.
fn two_level(path: &Path, data: &[u8], res: &Resources, params: &BakeParams) {
    let Ok(scene) = Scene::parse(path, data, res, Some(256 << 20)) else {
        return;
    };
    if scene.instanced_triangles() > 4096 || scene.instances.len() > 256 {
        return;
    }
    let Some(first) = scene.instances.iter().find(|i| !i.name.is_empty()) else {
        return;
    };
    let targets = Targets {
        include: vec![first.name.clone()],
        exclude: Vec::new(),
    };
    let Ok(sel) = scene.select(&targets) else {
        return;
    };
    let Ok(split) = scene.split(&sel, false) else {
        return;
    };
    if split.receivers.triangle_count() > 512 {
        return;
    }
    let Ok(tracer) =
        backend::instanced::build(BackendKind::Bvh, &split.receivers, &split.occluders)
    else {
        return;
    };
    let normals = vertex_normals(&split.receivers);
    let patches = vertex_patches(&split.receivers, &normals);
    let _ = bake::trace_patches(
        tracer.as_ref(),
        &split.receivers,
        &patches,
        params,
        &Default::default(),
    );
    let _ = render::render(tracer.as_ref(), &split.receivers, &Flat, 8, 6);
}
