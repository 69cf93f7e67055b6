//! Relight: an obscurance cache → [`Baked`](crate::baked::Baked) → shadow rays for new
//! lights → the same files as `bake --lights`. No obscurance ray is traced.
//!
//! A bake with `--targets`/`--exclude` is relit on the same receivers (the cache records
//! them), and its shadow rays see the whole scene: the other parts traced as instances, as
//! the bake traced them.

use super::{
    BakeOptions, build_tracer, check_output_dir, light, load_split_unchanged, write_outputs,
};
use crate::bake::{BakeParams, Control};
use crate::error::{Error, Result};
use crate::model::light::Lights;
use crate::output::cache;
use crate::output::report::{Report, Timings};
use std::path::{Path, PathBuf};

/// The scene a cache names: a relative path is relative to the cache's folder.
pub fn scene_of(c: &cache::Cache, cache_path: &Path) -> PathBuf {
    let p = PathBuf::from(&c.scene_path);
    if p.is_absolute() {
        return p;
    }
    cache_path.parent().unwrap_or(Path::new(".")).join(p)
}
use std::time::Instant;

/// Recompute I(P) from an obscurance cache for new lights: no obscurance rays, only shadow
/// rays against the scene the cache names (whose file must be unchanged). Writes the same
/// outputs as `bake --lights`.
pub fn relight(
    cache_path: &Path,
    lights: &Lights,
    out_dir: &Path,
    opts: &BakeOptions,
    control: &Control,
) -> Result<Report> {
    relight_scene(cache_path, None, lights, out_dir, opts, control)
}

/// [`relight`] with the scene at `scene` (`--scene`) instead of where the cache names it.
pub fn relight_scene(
    cache_path: &Path,
    scene: Option<&Path>,
    lights: &Lights,
    out_dir: &Path,
    opts: &BakeOptions,
    control: &Control,
) -> Result<Report> {
    let t0 = Instant::now();
    check_output_dir(out_dir)?;
    let c = cache::read(cache_path)?;
    let scene = match scene {
        Some(s) => s.to_path_buf(),
        None => scene_of(&c, cache_path),
    };
    let stored = c.params(cache_path)?;
    let (mesh, occluders) = load_split_unchanged(
        &scene,
        c.scene_hash,
        cache_path,
        &opts.load,
        &stored.targets,
    )?;
    let t_load = t0.elapsed().as_secs_f64();
    check_receivers(&c, &mesh, cache_path)?;
    let (baked, stored) = c.baked(cache_path)?;
    let t = Instant::now();
    let tracer = build_tracer(opts.backend, &mesh, occluders.as_deref())?;
    drop(occluders);
    let t_build = t.elapsed().as_secs_f64();
    let t = Instant::now();
    // What ran comes from this call, what decides the numbers from the cache.
    let params = BakeParams {
        threads: opts.params.threads,
        tile_size: opts.params.tile_size,
        skip_open: opts.params.skip_open,
        ..baked.params.clone()
    };
    let lit = light(tracer.as_ref(), &mesh, &baked, lights, &params, control)?;
    let t_light = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let opts = BakeOptions {
        params,
        dilate: stored.dilate.unwrap_or(opts.dilate),
        // The cache written again records the receivers it holds.
        targets: stored.targets.clone(),
        ..opts.clone()
    };
    // A generated UV set is made again, exactly as the bake made it.
    let split = crate::patch::regenerate_atlas(&mesh, &baked.layout)?;
    let out_mesh = split.as_ref().unwrap_or(&mesh);
    let mut report = write_outputs(
        out_mesh,
        tracer.as_ref(),
        &baked,
        Some(&lit),
        &opts,
        out_dir,
    )?;
    report.timings = Timings {
        load: t_load,
        build: t_build,
        light: t_light,
        write: t.elapsed().as_secs_f64(),
        total: t0.elapsed().as_secs_f64(),
        ..Timings::default()
    };
    report.relit_from = Some(cache_path.display().to_string());
    report.write(&out_dir.join("report.json"))?;
    Ok(report)
}

/// The cache's patches lie on `mesh` (the receivers it names): a cache that does not fit them
/// (one whose bake chose receivers it did not record) is refused before anything is traced.
fn check_receivers(c: &cache::Cache, mesh: &crate::scene::Mesh, path: &Path) -> Result<()> {
    let tris = c.tri_hash.len();
    let vertices = match c.layout {
        cache::CacheLayout::Vertex { vertices } => Some(vertices as usize),
        cache::CacheLayout::Lightmap { .. } => None,
    };
    let mismatch = if tris != 0 && tris != mesh.triangle_count() {
        Some(format!(
            "{tris} triangles but the scene's receivers have {}",
            mesh.triangle_count()
        ))
    } else if let Some(v) = vertices.filter(|&v| v != mesh.vertex_count()) {
        Some(format!(
            "per-vertex results for {v} vertices but the scene's receivers have {}",
            mesh.vertex_count()
        ))
    } else {
        c.tris
            .iter()
            .find(|&&t| t != u32::MAX && t as usize >= mesh.triangle_count())
            .map(|t| {
                format!(
                    "a patch on triangle {t} of a scene whose receivers have {}",
                    mesh.triangle_count()
                )
            })
    };
    match mismatch {
        None => Ok(()),
        Some(m) => Err(Error::parse(
            path,
            None,
            format!(
                "the cache holds {m}: it was baked from other receivers (a --targets/--exclude \
                 bake from a build that did not record them?); bake again"
            ),
        )),
    }
}
