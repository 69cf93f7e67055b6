//! The workflows: what a command (or a server embedding the library) runs from files to files.
//! Each is a short composition of the compute in [`crate::bake`] and the writers in
//! [`crate::output`] around one value, [`Baked`]:
//!
//! - [`bake_scene`] (`bake.rs`): load → prepare → trace → light → write;
//! - [`relight`] (`relight.rs`): cache → [`Baked`] → light → write;
//! - [`update_scene`] (`update.rs`): a previous bake's cache + an edited scene → re-trace only
//!   the patches the edit can reach → the same files a full bake writes;
//! - [`shard`]: bake a [`Baked::select`]ion of the patches, and merge the parts back with
//!   [`Baked::scatter`] → write;
//! - [`write_outputs`] (`write.rs`): the writers' fan-out, one list entry per output file;
//! - [`render`] and `preview.rs`: the preview renders and their shading.
//!
//! May use: everything below it (`bake`, `output`, `backend`, `model`, `patch`, `scene`).

mod bake;
mod preview;
mod relight;
pub mod render;
pub mod shard;
mod update;
mod write;

pub use bake::bake_scene;
pub use preview::RENDER_SIZE;
pub use relight::{relight, relight_scene, scene_of};
pub use update::{UpdateMeasure, UpdateSource, measure_update, update_scene};
pub use write::{
    Known, OUTPUT_KINDS, WRITERS, Writer, lightmap_image, write_outputs, write_outputs_keyed,
};

use crate::backend::{Backend, BackendKind};
use crate::bake::{BakeParams, Control, Phase, ShadowStats};
use crate::baked::Baked;
use crate::error::{Error, Result};
use crate::model::light::Lights;
use crate::output::lightmap::DEFAULT_DILATE;
use crate::patch::{Prepared, Target, UvRequest, prepare_with};
use crate::scene::{Mesh, Scene, Targets};
use std::path::Path;
use std::time::Instant;

/// Everything a bake needs besides the scene.
#[derive(Clone, Debug)]
pub struct BakeOptions {
    pub params: BakeParams,
    pub target: Target,
    /// Which UV set a lightmap uses (0-based); `None`: TEXCOORD_1 if present, else TEXCOORD_0.
    pub uv_set: Option<usize>,
    /// Texels of padding around lightmap charts.
    pub dilate: u32,
    /// Write `lightmap.png` and `render.png`.
    pub preview: bool,
    /// Size of `render.png` (and `render-lit.png`), width × height.
    pub preview_size: (u32, u32),
    pub backend: BackendKind,
    /// Lights for the full model, eq. (5)–(6); `None` bakes obscurances only.
    pub lights: Option<Lights>,
    /// `--uv-set generate`: generate lightmap UVs even when the file has a usable set.
    pub generate_uvs: bool,
    /// `--texel-size S`: scene units per texel of generated UVs; `None` fills the page.
    pub texel_size: Option<f64>,
    /// `--outputs`: the kinds of file to write, by extension (exr, png, glb, csv, ply, cache);
    /// `None`: every one that applies. report.json is always written.
    pub outputs: Option<Vec<String>>,
    /// Trusted folders and the memory budget for loading the scene (`--allow-path`,
    /// `--max-memory`).
    pub load: crate::scene::LoadOptions,
    /// What receives patches (`--targets`, `--exclude`); the rest only occludes, traced as
    /// instances of its unique meshes ([`crate::backend::instanced`]).
    pub targets: Targets,
}

impl BakeOptions {
    /// Quick look ([`BakeParams::preview`]), previews on.
    pub fn preview() -> Self {
        BakeOptions {
            params: BakeParams::preview(),
            target: Target::Auto,
            uv_set: None,
            dilate: DEFAULT_DILATE,
            preview: true,
            preview_size: RENDER_SIZE,
            backend: BackendKind::Auto,
            lights: None,
            generate_uvs: false,
            texel_size: None,
            outputs: None,
            load: Default::default(),
            targets: Targets::default(),
        }
    }

    /// How this bake chooses its lightmap UV set (generated charts padded by dilation + 1).
    pub fn uv_request(&self) -> UvRequest {
        UvRequest {
            uv_set: self.uv_set,
            generate: self.generate_uvs,
            texel_size: self.texel_size,
            padding: self.dilate + 1,
        }
    }

    /// Final quality ([`BakeParams::production`]).
    pub fn production() -> Self {
        BakeOptions {
            params: BakeParams::production(),
            ..BakeOptions::preview()
        }
    }
}

/// Make sure `dir` exists and accepts files, before any tracing.
pub fn check_output_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let probe = dir.join(format!(".obscurance-write-test.{}", std::process::id()));
    std::fs::write(&probe, b"").map_err(|e| Error::io(dir, e))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// A scene loaded, its backend built and its patches prepared, with the seconds each took.
pub struct Opened {
    /// The receivers: every triangle by default, the targets' with [`BakeOptions::targets`].
    pub mesh: Mesh,
    /// Traces the whole scene: the receivers' mesh, and the other parts as instances
    /// ([`crate::backend::instanced::Instanced`]) when targets leave some out.
    pub tracer: Box<dyn Backend>,
    pub prepared: Prepared,
    /// Seconds: load, build, patches.
    pub seconds: [f64; 3],
}

/// The first steps of a bake (and of a shard): load `scene`, pick its receivers
/// (`opts.targets`), build `opts.backend` over the whole of it, prepare `opts.target`;
/// `control` names each phase for progress displays.
pub fn open_scene(scene: &Path, opts: &BakeOptions, control: &Control) -> Result<Opened> {
    let t = Instant::now();
    control.set_phase(Phase::Loading);
    let two = Scene::load_with(scene, &opts.load)?;
    let (mesh, occluders) = receivers(&two, &opts.targets, opts.load.budget())?;
    drop(two);
    if occluders.is_some() && opts.params.albedo {
        // The colour-bleeding path reads the hit triangle's material and UVs from the
        // receivers' mesh; occluders traced as instances have neither there.
        return Err(Error::invalid(
            "albedo",
            "colour bleeding needs the materials of what rays hit, and parts left out by \
             --targets/--exclude are traced without them: bake with --albedo over the whole scene",
        ));
    }
    let t_load = t.elapsed().as_secs_f64();
    let t = Instant::now();
    control.set_phase(Phase::Building);
    let tracer = build_tracer(opts.backend, &mesh, occluders.as_deref())?;
    let t_build = t.elapsed().as_secs_f64();
    let t = Instant::now();
    control.set_phase(Phase::Preparing);
    let prepared = prepare_with(&mesh, opts.target, &opts.uv_request())?;
    Ok(Opened {
        mesh,
        tracer,
        prepared,
        seconds: [t_load, t_build, t.elapsed().as_secs_f64()],
    })
}

/// The receivers' mesh of `scene` under `targets`, and the occluders when the targets leave
/// something out (`None`: everything receives, one flat mesh as always).
pub fn receivers(
    scene: &Scene,
    targets: &Targets,
    budget: Option<u64>,
) -> Result<(Mesh, Option<Vec<crate::scene::Placed>>)> {
    if targets.is_all() {
        return Ok((scene.flatten_checked(budget)?, None));
    }
    let sel = scene.select(targets)?;
    if sel.is_all() {
        return Ok((scene.flatten_checked(budget)?, None));
    }
    let split = scene.split(&sel, false)?;
    Ok((split.receivers, Some(split.occluders)))
}

/// `kind` over the receivers' `mesh`, with the `occluders` around them as instances when the
/// targets left some out: the whole scene, whatever receives.
pub fn build_tracer(
    kind: crate::backend::BackendKind,
    mesh: &Mesh,
    occluders: Option<&[crate::scene::Placed]>,
) -> Result<Box<dyn Backend>> {
    match occluders {
        None => crate::backend::build(kind, mesh),
        Some(occ) => crate::backend::instanced::build(kind, mesh, occ),
    }
}

/// Load the scene a file made from it names (`from`: a cache or a shard manifest), refusing
/// it with [`Error::Stale`] when the scene's hash is no longer `hash`: the one "scene changed"
/// check.
pub fn load_unchanged(
    scene: &Path,
    hash: u64,
    from: &Path,
    load: &crate::scene::LoadOptions,
) -> Result<Mesh> {
    load_receivers_unchanged(scene, hash, from, load, &Targets::default())
}

/// [`load_unchanged`] giving the receivers' mesh of `targets` (what a bake with them traced).
pub fn load_receivers_unchanged(
    scene: &Path,
    hash: u64,
    from: &Path,
    load: &crate::scene::LoadOptions,
    targets: &Targets,
) -> Result<Mesh> {
    Ok(load_split_unchanged(scene, hash, from, load, targets)?.0)
}

/// [`load_receivers_unchanged`] with the occluders the targets leave out (`None`: none), so
/// a tracer over the whole scene can be built again ([`build_tracer`]).
pub fn load_split_unchanged(
    scene: &Path,
    hash: u64,
    from: &Path,
    load: &crate::scene::LoadOptions,
    targets: &Targets,
) -> Result<(Mesh, Option<Vec<crate::scene::Placed>>)> {
    let two = Scene::load_with(scene, load)?;
    let (mesh, occluders) = receivers(&two, targets, load.budget())?;
    if mesh.file_hash != hash {
        return Err(Error::Stale {
            path: from.to_path_buf(),
            what: format!("the scene {}", scene.display()),
            expected: format!("{hash:016x}"),
            found: format!("{:016x}", mesh.file_hash),
        });
    }
    Ok((mesh, occluders))
}

/// The lit result of eq. (5) per patch, and what its shadow rays cost.
#[derive(Clone, Debug)]
pub struct Lit {
    pub rgb: Vec<[f32; 3]>,
    pub stats: ShadowStats,
    /// I_A of the lights, so the report can split I(P) into its ambient and direct terms.
    pub ambient: [f64; 3],
}

/// Light the patches of a traced (or cached) bake.
pub fn light(
    tracer: &dyn Backend,
    mesh: &Mesh,
    baked: &Baked,
    lights: &Lights,
    params: &BakeParams,
    control: &Control,
) -> Result<Lit> {
    // With --albedo, eq. (5) per channel with W_c (bake::light_patches_albedo).
    let albedo = baked.albedo();
    let (rgb, stats) = crate::bake::light_patches_albedo(
        tracer,
        mesh,
        &baked.patches,
        (&baked.w(), albedo.as_deref()),
        lights,
        params,
        control,
    )?;
    Ok(Lit {
        rgb,
        stats,
        ambient: lights.ambient,
    })
}
