//! `obscurance bench`: kernel throughput, pipeline overhead, convergence against a cached
//! reference, and relighting versus a full bake, on the bundled, shared and procedural scenes.
//! Produces a [`Report`] (written as `bench.json`, whose fields `benches/README.md` documents)
//! and an error-versus-time plot ([`plot`]).
//!
//! Owns no algorithm: it times the public pieces (`backend`, `bake`, `sampling`) on fixed
//! inputs. Every ray set and patch set is a pure function of the scene and the options, so two
//! runs measure the same work. Timings are the best of a few repetitions (the least disturbed
//! by other load), never asserted on.
//!
//! May use: `backend`, `bake`, `model`, `patch`, `sampling`, `scene`, `output`, `error`.

pub mod plot;
mod scenes;

pub use scenes::{BenchScene, procedural_scene};

use crate::backend::bvh::{BuildPreset, Bvh};
use crate::backend::embree::{self, EmbreeBackend, EmbreeOptions};
use crate::backend::{self as be, Backend, BackendKind, Hit, Ray};
use crate::bake::{self, BakeParams, Control};
use crate::error::{Error, Result};
use crate::model::light::{Light, LightKind, Lights};
use crate::patch::{Patch, vertex_normals, vertex_patches};
use crate::sampling::{Frame, Sampler};
use crate::scene::{Mesh, fnv1a};
use glam::Vec3;
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// Rays per backend call in the kernel runs: one origin's directions, as the bake batches them.
const BATCH: usize = 64;
/// Directions per origin in the kernel ray set (and samples per patch in the pipeline run).
const DIRS: u32 = 64;
/// Seed of the kernel and convergence sample sequences.
const SEED: u64 = 1;
/// Seed of the reference: independent of the runs it judges.
const REF_SEED: u64 = 0x5_eed0_f2ef;
/// Samples per patch of the convergence reference (Sobol).
pub const REFERENCE_SAMPLES: u32 = 65536;

/// What to run.
#[derive(Clone, Debug)]
pub struct BenchOptions {
    /// Smoke run: small ray sets, one convergence scene, lower sample counts (< 30 s).
    pub quick: bool,
    /// Where `bench.json`, the plots and `.bench-cache/` go.
    pub out: PathBuf,
    /// Triangles of the procedural scene (`None`: 1M full, 50k quick).
    pub triangles: Option<usize>,
    /// The repository root (for `scenes/`).
    pub repo: PathBuf,
    /// The shared scenes folder (`None`: `<repo>/../shared/scenes`).
    pub shared: Option<PathBuf>,
    /// Parts to run (`None`: all of them).
    pub parts: Option<Vec<Part>>,
    /// Scenes to measure, by name (`None`: every scene found).
    pub scenes: Option<Vec<String>>,
}

/// One part of the benchmark, selectable with `obscurance bench --only`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Part {
    /// Kernel throughput, BVH/Embree builds and per-ray agreement.
    Kernels,
    /// `trace_patches` against the raw kernel.
    Pipeline,
    /// Error of w against the cached reference, per sampler.
    Convergence,
    /// Relighting the store against a full bake.
    Relight,
}

impl Part {
    /// Every part, in run order.
    pub const ALL: [Part; 4] = [
        Part::Kernels,
        Part::Pipeline,
        Part::Convergence,
        Part::Relight,
    ];

    /// The name `--only` takes.
    pub fn name(self) -> &'static str {
        match self {
            Part::Kernels => "kernels",
            Part::Pipeline => "pipeline",
            Part::Convergence => "convergence",
            Part::Relight => "relight",
        }
    }

    /// Parse a name `--only` takes.
    pub fn parse(s: &str) -> Result<Part> {
        Part::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                Error::InvalidArgument(format!(
                    "unknown bench part `{s}` (expected one of: kernels, pipeline, convergence, relight)"
                ))
            })
    }
}

impl BenchOptions {
    fn origins(&self) -> usize {
        if self.quick { 1024 } else { 16384 }
    }
    fn reps(&self) -> usize {
        if self.quick { 2 } else { 3 }
    }
    fn kernel_reps(&self) -> usize {
        if self.quick { 2 } else { 5 }
    }
    fn conv_patches(&self) -> usize {
        if self.quick { 128 } else { 256 }
    }
    fn max_samples(&self) -> u32 {
        if self.quick { 1024 } else { 4096 }
    }
    fn adaptive_errors(&self) -> &'static [f64] {
        if self.quick {
            &[0.02, 0.01]
        } else {
            &[0.04, 0.02, 0.01, 0.005, 0.0025]
        }
    }
    fn runs(&self, part: Part) -> bool {
        self.parts.as_ref().is_none_or(|ps| ps.contains(&part))
    }
    /// Whether `scene` is selected (`procedural` stands for the procedural scene of any size).
    pub(crate) fn wants(&self, scene: &str) -> bool {
        self.scenes
            .as_ref()
            .is_none_or(|ns| ns.iter().any(|n| n == scene))
    }
    /// Triangles of the procedural scene.
    pub fn procedural_triangles(&self) -> usize {
        self.triangles
            .unwrap_or(if self.quick { 50_000 } else { 1_000_000 })
    }
}

/// One acceleration-structure build: best of the repetitions, on all threads.
#[derive(Clone, Debug, serde::Serialize)]
pub struct BuildRow {
    pub scene: String,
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

/// Per-ray agreement of the default BVH with Embree (default options) on the kernel rays.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AgreementRow {
    pub scene: String,
    /// `closest` or `occluded`.
    pub query: String,
    pub rays: usize,
    /// Rays where the two disagree on hit or miss before t_max.
    pub disagreements: usize,
    /// 1 − disagreements / rays.
    pub agreement: f64,
    /// Closest only: largest |t_bvh − t_embree| / t_max over the rays both hit.
    pub max_t_difference: f64,
}

/// One kernel measurement: `rays` identical rays, best of the repetitions.
#[derive(Clone, Debug, serde::Serialize)]
pub struct KernelRow {
    pub scene: String,
    pub triangles: usize,
    pub backend: String,
    /// `closest` or `occluded`.
    pub query: String,
    /// 1 (single-ray loop, or the BVH's batch call), 4, 8 or 16 (Embree packets).
    pub width: usize,
    pub threads: usize,
    /// Embree: `RTC_SCENE_FLAG_ROBUST` set (what the backend runs); the BVH is always
    /// watertight (`true`).
    pub robust: bool,
    /// BVH build preset (`fast`, `balanced`, `quality`); `null` for Embree.
    pub preset: Option<String>,
    pub rays: usize,
    pub mrays_per_s: f64,
    /// Fraction of the rays that hit something before t_max (equal across backends up to
    /// rounding at grazing hits: a correctness check on the timed work).
    pub hit_fraction: f64,
    pub build_seconds: f64,
}

/// One convergence point: a trace of the convergence patches at one sample count.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ConvergenceRow {
    pub scene: String,
    pub backend: String,
    /// `random`, `sobol` or `adaptive` (Sobol with a target standard error).
    pub sampler: String,
    /// Samples per patch: the fixed count, or for `adaptive` the mean rays per traced patch.
    pub samples: f64,
    /// The target standard error of `adaptive` rows (absent otherwise).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error_target: Option<f64>,
    /// Wall time of `bake::trace_patches`.
    pub seconds: f64,
    pub rmse: f64,
    pub max_error: f64,
    pub patches: usize,
}

/// End-to-end `bake::trace_patches` against the raw kernel on the same rays.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PipelineRow {
    pub scene: String,
    pub backend: String,
    pub threads: usize,
    pub rays: u64,
    pub bake_mrays_per_s: f64,
    pub kernel_mrays_per_s: f64,
    /// bake / kernel (1 = no overhead).
    pub efficiency: f64,
}

/// A full bake against relighting from its stored w.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RelightRow {
    pub scene: String,
    pub patches: usize,
    pub samples: u32,
    pub bake_seconds: f64,
    pub relight_seconds: f64,
    /// bake_seconds / relight_seconds.
    pub ratio: f64,
    pub shadow_rays: u64,
}

/// Everything a run measured: serialised as `bench.json`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Report {
    pub version: String,
    pub mode: String,
    pub cpu: String,
    pub threads: usize,
    pub embree_version: Option<String>,
    /// `/proc/loadavg` (1, 5, 15 min) before and after the run: the machine may be shared.
    pub load_average_start: Option<[f64; 3]>,
    pub load_average_end: Option<[f64; 3]>,
    pub seconds: f64,
    /// Which statistic the timings are: `best of N`.
    pub timing: String,
    pub kernel_rays_per_scene: usize,
    pub reference_samples: u32,
    pub kernels: Vec<KernelRow>,
    /// Acceleration-structure builds (extends the schema; `kernels[].build_seconds` stays).
    pub builds: Vec<BuildRow>,
    /// BVH against Embree, ray by ray.
    pub agreement: Vec<AgreementRow>,
    pub pipeline: Vec<PipelineRow>,
    pub convergence: Vec<ConvergenceRow>,
    pub relight: Vec<RelightRow>,
    /// Scenes skipped and other remarks.
    pub notes: Vec<String>,
}

/// Run every part of the benchmark. `log` receives progress lines.
pub fn run(opts: &BenchOptions, log: &mut dyn FnMut(&str)) -> Result<Report> {
    let start = Instant::now();
    let load_average_start = load_average();
    let threads = rayon::current_num_threads();
    let mut notes = Vec::new();
    let scenes = scenes::collect(opts, &mut notes, log)?;
    let mut report = Report {
        version: env!("CARGO_PKG_VERSION").into(),
        mode: if opts.quick { "quick" } else { "full" }.into(),
        cpu: cpu_model(),
        threads,
        embree_version: embree::version(),
        load_average_start,
        load_average_end: None,
        seconds: 0.0,
        timing: format!(
            "best of {} (kernels: best of {} interleaved rounds)",
            opts.reps(),
            opts.kernel_reps()
        ),
        kernel_rays_per_scene: opts.origins() * DIRS as usize,
        reference_samples: REFERENCE_SAMPLES,
        kernels: Vec::new(),
        builds: Vec::new(),
        agreement: Vec::new(),
        pipeline: Vec::new(),
        convergence: Vec::new(),
        relight: Vec::new(),
        notes: Vec::new(),
    };
    let thread_counts: Vec<usize> = if threads > 1 {
        vec![1, threads]
    } else {
        vec![1]
    };
    for s in &scenes {
        log(&format!(
            "kernels: {} ({} triangles)",
            s.name,
            s.mesh.triangle_count()
        ));
        let patches = surface_patches(&s.mesh, opts.origins());
        let rays = patch_rays(&s.mesh, &patches, DIRS, Sampler::Sobol, SEED);
        if opts.runs(Part::Kernels) {
            report.kernels.extend(kernels(
                s,
                &rays,
                &thread_counts,
                opts.kernel_reps(),
                &mut notes,
            )?);
            report.builds.extend(builds(s, opts.reps(), &mut notes));
            report.agreement.extend(agreement(s, &rays, &mut notes));
        }
        if opts.runs(Part::Pipeline) {
            report
                .pipeline
                .push(pipeline(s, &patches, &rays, opts.reps())?);
        }
    }
    let conv = opts.runs(Part::Convergence);
    for s in scenes.iter().filter(|s| conv && s.convergence) {
        log(&format!("convergence: {}", s.name));
        report.convergence.extend(convergence(s, opts, log)?);
    }
    match scenes.iter().find(|s| s.name == "table-and-chair") {
        _ if !opts.runs(Part::Relight) => {}
        Some(s) => {
            log("relight: table-and-chair");
            report.relight.push(relight(s, opts.quick)?);
        }
        None => notes.push("relight: scenes/table-and-chair.obj not found, skipped".into()),
    }
    report.notes = notes;
    report.load_average_end = load_average();
    report.seconds = start.elapsed().as_secs_f64();
    Ok(report)
}

/// Write `bench.json`, `convergence.svg` and `convergence.png` into `dir` (created if
/// missing). Returns remarks (e.g. a plot without text when the font is missing).
pub fn write_outputs(report: &Report, dir: &Path) -> Result<Vec<String>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let json = serde_json::to_vec_pretty(report)
        .map_err(|e| Error::io(&dir.join("bench.json"), std::io::Error::other(e)))?;
    crate::output::write_atomic(&dir.join("bench.json"), &json)?;
    plot::write_convergence(&report.convergence, dir)
}

/// One patch at the centroid of each of `n` evenly spaced triangles (all of them if fewer),
/// with the face normal; triangles whose f32 normal vanishes are passed over.
pub fn surface_patches(mesh: &Mesh, n: usize) -> Vec<Patch> {
    let nt = mesh.triangle_count();
    let n = n.min(nt);
    (0..n)
        .filter_map(|i| {
            let t = i * nt / n;
            let [a, b, c] = mesh.triangle(t);
            let normal = (b - a).cross(c - a).normalize_or_zero();
            (normal != Vec3::ZERO).then_some(Patch {
                position: (a + b + c) / 3.0,
                normal,
                tri: Some(t as u32),
            })
        })
        .collect()
}

/// The rays `bake::trace_patches` traces for these patches at `dirs` samples each with
/// `sampler` and `seed` (patch id = index), in the same order: origins offset as the bake
/// offsets them, cosine-weighted directions in each patch's frame.
pub fn patch_rays(
    mesh: &Mesh,
    patches: &[Patch],
    dirs: u32,
    sampler: Sampler,
    seed: u64,
) -> Vec<Ray> {
    let scale = mesh.radius();
    let mut rays = Vec::with_capacity(patches.len() * dirs as usize);
    for (id, p) in patches.iter().enumerate() {
        let origin = bake::ray_origin(mesh, p, p.tri, scale);
        let frame = Frame::new(p.normal);
        for i in 0..dirs {
            rays.push(Ray {
                origin,
                dir: frame.to_world(sampler.local_direction(id as u64, i, seed)),
            });
        }
    }
    rays
}

#[derive(Clone, Copy, PartialEq)]
enum Query {
    Closest,
    Occluded,
}

impl Query {
    fn name(self) -> &'static str {
        match self {
            Query::Closest => "closest",
            Query::Occluded => "occluded",
        }
    }
}

/// Trace `rays` once; returns (seconds, rays that hit). `single` loops the one-ray queries;
/// otherwise the batch calls get [`BATCH`] rays each. `pool`: run chunks on it, else inline.
fn trace_once(
    b: &dyn Backend,
    rays: &[Ray],
    t_max: f32,
    q: Query,
    single: bool,
    pool: Option<&rayon::ThreadPool>,
) -> (f64, usize) {
    const CHUNK: usize = BATCH * 64;
    let chunk = |rs: &[Ray]| -> usize {
        let mut hits = 0;
        let mut hit_buf: [Option<Hit>; BATCH] = [None; BATCH];
        let mut occ_buf = [false; BATCH];
        for r in rs.chunks(BATCH) {
            let m = r.len();
            hits += match (q, single) {
                (Query::Closest, true) => {
                    r.iter().filter(|r| b.closest(r, t_max).is_some()).count()
                }
                (Query::Occluded, true) => r.iter().filter(|r| b.occluded(r, t_max)).count(),
                (Query::Closest, false) => {
                    b.closest_batch(r, t_max, &mut hit_buf[..m]);
                    hit_buf[..m].iter().filter(|h| h.is_some()).count()
                }
                (Query::Occluded, false) => {
                    b.occluded_batch(r, t_max, &mut occ_buf[..m]);
                    occ_buf[..m].iter().filter(|&&o| o).count()
                }
            };
        }
        hits
    };
    let t = Instant::now();
    let hits = match pool {
        Some(pool) => pool.install(|| rays.par_chunks(CHUNK).map(chunk).sum()),
        None => chunk(rays),
    };
    (t.elapsed().as_secs_f64(), hits)
}

/// Best time of `reps` runs, and the hit count (checked equal across repetitions).
fn best_of(reps: usize, mut f: impl FnMut() -> (f64, usize)) -> (f64, usize) {
    let mut best = f64::INFINITY;
    let mut hits = 0;
    for _ in 0..reps.max(1) {
        let (s, h) = f();
        best = best.min(s);
        hits = h;
    }
    (best, hits)
}

fn pool(threads: usize) -> Result<rayon::ThreadPool> {
    bake::thread_pool(threads)
}

/// The bake's default L_max for `mesh`, as the kernels trace it (f32).
fn lmax32(mesh: &Mesh) -> f32 {
    BakeParams::default().lmax_for(mesh) as f32
}

/// A backend under test: name, width, single-ray loop, robust, backend, build seconds.
struct KernelCase {
    name: &'static str,
    /// BVH build preset (`None` for Embree).
    preset: Option<BuildPreset>,
    width: usize,
    single: bool,
    robust: bool,
    backend: Arc<dyn Backend>,
    build: f64,
}

fn kernels(
    s: &BenchScene,
    rays: &[Ray],
    thread_counts: &[usize],
    reps: usize,
    notes: &mut Vec<String>,
) -> Result<Vec<KernelRow>> {
    let mesh = &s.mesh;
    let t_max = lmax32(mesh);
    let mut set: Vec<KernelCase> = Vec::new();
    // The default preset at width 1 (the one-ray queries) and 64 (the batch calls with one
    // origin's rays); the other presets in batches only, for their trace gain.
    for preset in [
        BuildPreset::default(),
        BuildPreset::Fast,
        BuildPreset::Quality,
    ] {
        let t = Instant::now();
        let bvh: Arc<dyn Backend> = Arc::new(Bvh::build_with(mesh, preset));
        let build = t.elapsed().as_secs_f64();
        let widths: &[(usize, bool)] = if preset == BuildPreset::default() {
            &[(1, true), (BATCH, false)]
        } else {
            &[(BATCH, false)]
        };
        for &(width, single) in widths {
            set.push(KernelCase {
                name: "bvh",
                preset: Some(preset),
                width,
                single,
                robust: true,
                backend: bvh.clone(),
                build,
            });
        }
    }
    if embree::AVAILABLE {
        // Robust is what the Embree backend runs (watertight, like the BVH); the fast mode
        // is measured too, so the comparison does not rest on a handicapped Embree.
        for robust in [true, false] {
            for w in [1, 4, 8, 16] {
                let opts = EmbreeOptions {
                    packet_width: Some(w),
                    robust,
                    ..EmbreeOptions::default()
                };
                let t = Instant::now();
                match EmbreeBackend::with_options(mesh, &opts) {
                    Ok(e) => set.push(KernelCase {
                        name: "embree",
                        preset: None,
                        width: w,
                        single: w == 1,
                        robust,
                        backend: Arc::new(e),
                        build: t.elapsed().as_secs_f64(),
                    }),
                    Err(e) => notes.push(format!("{}: embree width {w} unavailable: {e}", s.name)),
                }
            }
        }
    }
    let pools: Vec<(usize, Option<rayon::ThreadPool>)> = thread_counts
        .iter()
        .map(|&n| Ok((n, if n > 1 { Some(pool(n)?) } else { None })))
        .collect::<Result<_>>()?;
    // Every configuration once per round, best over the rounds: a slow spell on a shared
    // machine then hits all configurations alike instead of one.
    let mut configs = Vec::new();
    for c in &set {
        for q in [Query::Closest, Query::Occluded] {
            for (n, p) in &pools {
                configs.push((c, q, *n, p.as_ref(), f64::INFINITY, 0usize));
            }
        }
    }
    for _ in 0..reps.max(1) {
        for (c, q, _, p, best, hits) in configs.iter_mut() {
            let (secs, h) = trace_once(c.backend.as_ref(), rays, t_max, *q, c.single, *p);
            *best = best.min(secs);
            *hits = h;
        }
    }
    Ok(configs
        .into_iter()
        .map(|(c, q, n, _, secs, hits)| KernelRow {
            scene: s.name.clone(),
            triangles: mesh.triangle_count(),
            backend: c.name.into(),
            query: q.name().into(),
            width: c.width,
            threads: n,
            robust: c.robust,
            preset: c.preset.map(preset_name),
            rays: rays.len(),
            mrays_per_s: rays.len() as f64 / secs.max(1e-12) / 1e6,
            hit_fraction: hits as f64 / rays.len().max(1) as f64,
            build_seconds: c.build,
        })
        .collect())
}

fn preset_name(p: BuildPreset) -> String {
    format!("{p:?}").to_lowercase()
}

/// BVH builds per preset and Embree's default build, best of `reps`, on all threads.
fn builds(s: &BenchScene, reps: usize, notes: &mut Vec<String>) -> Vec<BuildRow> {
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

/// The default BVH against Embree (default options), ray by ray, through the batch calls.
fn agreement(s: &BenchScene, rays: &[Ray], notes: &mut Vec<String>) -> Vec<AgreementRow> {
    if !embree::AVAILABLE {
        return Vec::new();
    }
    let mesh = &s.mesh;
    let e = match EmbreeBackend::with_options(mesh, &EmbreeOptions::default()) {
        Ok(e) => e,
        Err(e) => {
            notes.push(format!("{}: agreement skipped, embree failed: {e}", s.name));
            return Vec::new();
        }
    };
    let b = Bvh::build(mesh);
    let t_max = lmax32(mesh);
    let (mut closest_diff, mut max_dt, mut occluded_diff) = (0, 0f64, 0);
    let mut hb: [Option<Hit>; BATCH] = [None; BATCH];
    let mut he: [Option<Hit>; BATCH] = [None; BATCH];
    let (mut ob, mut oe) = ([false; BATCH], [false; BATCH]);
    for r in rays.chunks(BATCH) {
        let m = r.len();
        b.closest_batch(r, t_max, &mut hb[..m]);
        e.closest_batch(r, t_max, &mut he[..m]);
        b.occluded_batch(r, t_max, &mut ob[..m]);
        e.occluded_batch(r, t_max, &mut oe[..m]);
        for i in 0..m {
            match (hb[i], he[i]) {
                (Some(x), Some(y)) => {
                    max_dt = max_dt.max((x.t as f64 - y.t as f64).abs() / t_max as f64)
                }
                (None, None) => {}
                _ => closest_diff += 1,
            }
            occluded_diff += usize::from(ob[i] != oe[i]);
        }
    }
    let n = rays.len();
    let row = |query: &str, d: usize, dt: f64| AgreementRow {
        scene: s.name.clone(),
        query: query.into(),
        rays: n,
        disagreements: d,
        agreement: 1.0 - d as f64 / n.max(1) as f64,
        max_t_difference: dt,
    };
    vec![
        row("closest", closest_diff, max_dt),
        row("occluded", occluded_diff, 0.0),
    ]
}

/// `trace_patches` (64 samples, no skipping, all threads) against the default backend's batch
/// kernel on exactly the rays it traces.
fn pipeline(s: &BenchScene, patches: &[Patch], rays: &[Ray], reps: usize) -> Result<PipelineRow> {
    let mesh = &s.mesh;
    let tracer = be::build(BackendKind::Auto, mesh)?;
    let params = BakeParams {
        samples: DIRS,
        sampler: Sampler::Sobol,
        seed: SEED,
        skip_open: false,
        ..BakeParams::production()
    };
    let threads = rayon::current_num_threads();
    let p = if threads > 1 {
        Some(pool(threads)?)
    } else {
        None
    };
    let (kernel, _) = best_of(reps, || {
        trace_once(
            tracer.as_ref(),
            rays,
            lmax32(mesh),
            Query::Closest,
            false,
            p.as_ref(),
        )
    });
    let mut bake_best = f64::INFINITY;
    let mut traced = 0;
    for _ in 0..reps.max(1) {
        let out =
            bake::trace_patches(tracer.as_ref(), mesh, patches, &params, &Control::default())?;
        bake_best = bake_best.min(out.stats.trace_seconds);
        traced = out.stats.rays_traced;
    }
    if traced != rays.len() as u64 {
        return Err(Error::InvalidArgument(format!(
            "bench: the bake traced {traced} rays where the kernel set has {}",
            rays.len()
        )));
    }
    let bake_m = traced as f64 / bake_best.max(1e-12) / 1e6;
    let kernel_m = rays.len() as f64 / kernel.max(1e-12) / 1e6;
    Ok(PipelineRow {
        scene: s.name.clone(),
        backend: tracer.name().into(),
        threads,
        rays: traced,
        bake_mrays_per_s: bake_m,
        kernel_mrays_per_s: kernel_m,
        efficiency: bake_m / kernel_m,
    })
}

/// w at every patch from the reference trace, cached under `<out>/.bench-cache/`.
fn reference(
    s: &BenchScene,
    patches: &[Patch],
    opts: &BenchOptions,
    log: &mut dyn FnMut(&str),
) -> Result<Vec<f64>> {
    let params = BakeParams {
        samples: REFERENCE_SAMPLES,
        sampler: Sampler::Sobol,
        seed: REF_SEED,
        ..BakeParams::production()
    };
    let mut key = Vec::new();
    key.extend_from_slice(b"obscurance-bench-reference-v1");
    key.extend_from_slice(&scene_hash(&s.mesh).to_le_bytes());
    key.extend_from_slice(&serde_json::to_vec(&params.result_defining()).unwrap_or_default());
    for p in patches {
        for v in [p.position, p.normal] {
            for c in v.to_array() {
                key.extend_from_slice(&c.to_le_bytes());
            }
        }
        key.extend_from_slice(&p.tri.map_or(u32::MAX, |t| t).to_le_bytes());
    }
    let dir = opts.out.join(".bench-cache");
    let path = dir.join(format!("reference-{:016x}.bin", fnv1a(&key)));
    if let Some(w) = read_reference(&path, patches.len()) {
        log(&format!("  reference from {}", path.display()));
        return Ok(w);
    }
    log(&format!(
        "  reference: {} samples x {} patches (cached to {})",
        REFERENCE_SAMPLES,
        patches.len(),
        path.display()
    ));
    let tracer = be::build(BackendKind::Auto, &s.mesh)?;
    let out = bake::trace_patches(
        tracer.as_ref(),
        &s.mesh,
        patches,
        &params,
        &Control::default(),
    )?;
    let w: Vec<f64> = out.estimates.iter().map(|e| e.w).collect();
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let mut bytes = Vec::with_capacity(16 + 8 * w.len());
    bytes.extend_from_slice(b"OBSREF01");
    bytes.extend_from_slice(&(w.len() as u64).to_le_bytes());
    for v in &w {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    crate::output::write_atomic(&path, &bytes)?;
    Ok(w)
}

/// A cached reference, if the file is there and whole.
fn read_reference(path: &Path, n: usize) -> Option<Vec<f64>> {
    let bytes = std::fs::read(path).ok()?;
    if bytes.len() != 16 + 8 * n || &bytes[..8] != b"OBSREF01" {
        return None;
    }
    let count = u64::from_le_bytes(bytes[8..16].try_into().ok()?);
    if count != n as u64 {
        return None;
    }
    bytes[16..]
        .chunks_exact(8)
        .map(|c| c.try_into().ok().map(f64::from_le_bytes))
        .collect()
}

/// The file's hash, or for an in-memory mesh a hash of its buffers.
fn scene_hash(mesh: &Mesh) -> u64 {
    if mesh.file_hash != 0 {
        return mesh.file_hash;
    }
    let mut b = Vec::with_capacity(12 * (mesh.vertex_count() + mesh.triangle_count()));
    for p in mesh.positions() {
        for c in p {
            b.extend_from_slice(&c.to_le_bytes());
        }
    }
    for t in mesh.indices() {
        for i in t {
            b.extend_from_slice(&i.to_le_bytes());
        }
    }
    fnv1a(&b)
}

fn errors(w: &[f64], reference: &[f64]) -> (f64, f64) {
    let mut sq = 0.0;
    let mut max = 0.0f64;
    for (a, r) in w.iter().zip(reference) {
        let d = a - r;
        sq += d * d;
        max = max.max(d.abs());
    }
    ((sq / w.len().max(1) as f64).sqrt(), max)
}

fn convergence(
    s: &BenchScene,
    opts: &BenchOptions,
    log: &mut dyn FnMut(&str),
) -> Result<Vec<ConvergenceRow>> {
    let patches = surface_patches(&s.mesh, opts.conv_patches());
    let reference = reference(s, &patches, opts, log)?;
    let kinds = be::available();
    let mut rows = Vec::new();
    for kind in kinds {
        let tracer = be::build(kind, &s.mesh)?;
        let run = |sampler: Sampler, samples: u32, error: Option<f64>| -> Result<ConvergenceRow> {
            let params = BakeParams {
                samples,
                sampler,
                seed: SEED,
                error,
                ..BakeParams::production()
            };
            let out = bake::trace_patches(
                tracer.as_ref(),
                &s.mesh,
                &patches,
                &params,
                &Control::default(),
            )?;
            let w: Vec<f64> = out.estimates.iter().map(|e| e.w).collect();
            let (rmse, max_error) = errors(&w, &reference);
            let traced = out.estimates.iter().filter(|e| e.samples > 0).count();
            Ok(ConvergenceRow {
                scene: s.name.clone(),
                backend: tracer.name().into(),
                sampler: if error.is_some() {
                    "adaptive"
                } else {
                    sampler.name()
                }
                .into(),
                samples: if error.is_some() {
                    out.stats.rays_traced as f64 / traced.max(1) as f64
                } else {
                    f64::from(samples)
                },
                error_target: error,
                seconds: out.stats.trace_seconds,
                rmse,
                max_error,
                patches: patches.len(),
            })
        };
        for sampler in [Sampler::Random, Sampler::Sobol] {
            let mut n = 16;
            while n <= opts.max_samples() {
                rows.push(run(sampler, n, None)?);
                n *= 2;
            }
        }
        // Adaptive runs start from the product's default first round (64): from 16 samples
        // (8 blocks of 2) the error estimate of a patch is often 0 and it stops far too early.
        for &e in opts.adaptive_errors() {
            rows.push(run(Sampler::Sobol, opts.max_samples(), Some(e))?);
        }
    }
    Ok(rows)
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
fn relight(s: &BenchScene, quick: bool) -> Result<RelightRow> {
    let mesh = &s.mesh;
    let mut patches = vertex_patches(mesh, &vertex_normals(mesh));
    if quick {
        patches = patches.into_iter().step_by(16).collect();
    }
    let params = BakeParams::production();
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
        patches: patches.len(),
        samples: params.samples,
        bake_seconds,
        relight_seconds,
        ratio: bake_seconds / relight_seconds.max(1e-12),
        shadow_rays: stats.shadow_rays,
    })
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

fn load_average() -> Option<[f64; 3]> {
    let s = std::fs::read_to_string("/proc/loadavg").ok()?;
    let mut it = s.split_whitespace().map(|v| v.parse::<f64>().ok());
    Some([it.next()??, it.next()??, it.next()??])
}

/// One line of the BVH-versus-Embree summary.
pub struct Versus<'a> {
    pub scene: &'a str,
    pub query: &'a str,
    pub threads: usize,
    /// The fastest BVH row of the default preset (any width).
    pub bvh: &'a KernelRow,
    /// The fastest robust Embree row (what the Embree backend runs).
    pub embree: &'a KernelRow,
    /// The fastest non-robust Embree row, if measured.
    pub embree_fast: Option<&'a KernelRow>,
}

/// Per (scene, query, threads): the fastest BVH row against the fastest Embree rows.
pub fn versus(r: &Report) -> Vec<Versus<'_>> {
    let best = |k: &KernelRow, backend: &str, robust: bool| {
        r.kernels
            .iter()
            .filter(|x| {
                x.backend == backend
                    && x.robust == robust
                    && (backend != "bvh"
                        || x.preset.as_deref() == Some(&preset_name(BuildPreset::default())))
                    && x.scene == k.scene
                    && x.query == k.query
                    && x.threads == k.threads
            })
            .max_by(|a, b| a.mrays_per_s.total_cmp(&b.mrays_per_s))
    };
    let mut out: Vec<Versus> = Vec::new();
    for k in &r.kernels {
        let seen = out
            .iter()
            .any(|o| o.scene == k.scene && o.query == k.query && o.threads == k.threads);
        if seen {
            continue;
        }
        if let (Some(bvh), Some(embree)) = (best(k, "bvh", true), best(k, "embree", true)) {
            out.push(Versus {
                scene: &k.scene,
                query: &k.query,
                threads: k.threads,
                bvh,
                embree,
                embree_fast: best(k, "embree", false),
            });
        }
    }
    out
}

/// The report as plain-text tables for the terminal.
pub fn table(r: &Report) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "cpu: {} ({} threads); embree {}; timings: {}",
        r.cpu,
        r.threads,
        r.embree_version.as_deref().unwrap_or("absent"),
        r.timing
    );
    let _ = writeln!(
        s,
        "\nkernels (Mrays/s, {} rays per scene, t_max = L_max)",
        r.kernel_rays_per_scene
    );
    let _ = writeln!(
        s,
        "{:<22} {:>9} {:<7} {:<8} {:<9} {:>5} {:>7} {:>9} {:>6}",
        "scene", "triangles", "backend", "mode", "query", "width", "threads", "Mrays/s", "hits"
    );
    for k in &r.kernels {
        let _ = writeln!(
            s,
            "{:<22} {:>9} {:<7} {:<8} {:<9} {:>5} {:>7} {:>9.2} {:>6.3}",
            k.scene,
            k.triangles,
            k.backend,
            match (&k.preset, k.robust) {
                (Some(p), _) => p.as_str(),
                (None, true) => "robust",
                (None, false) => "fast",
            },
            k.query,
            k.width,
            k.threads,
            k.mrays_per_s,
            k.hit_fraction
        );
    }
    let _ = writeln!(
        s,
        "\nbvh vs embree (best width of each, same rays, same run; ratio = bvh / embree)"
    );
    let _ = writeln!(
        s,
        "{:<18} {:<9} {:>7} {:>9} {:>5} {:>9} {:>5} {:>6} {:>11} {:>6}",
        "scene",
        "query",
        "threads",
        "bvh Mr/s",
        "width",
        "embree",
        "width",
        "ratio",
        "non-robust",
        "ratio"
    );
    for v in versus(r) {
        let ratio = |e: &KernelRow| v.bvh.mrays_per_s / e.mrays_per_s.max(1e-12);
        let (fast, fast_ratio) = v.embree_fast.map_or(("-".into(), "-".into()), |e| {
            (
                format!("{:.2} w{}", e.mrays_per_s, e.width),
                format!("{:.2}x", ratio(e)),
            )
        });
        let _ = writeln!(
            s,
            "{:<18} {:<9} {:>7} {:>9.2} {:>5} {:>9.2} {:>5} {:>5.2}x {:>11} {:>6}",
            v.scene,
            v.query,
            v.threads,
            v.bvh.mrays_per_s,
            v.bvh.width,
            v.embree.mrays_per_s,
            v.embree.width,
            ratio(v.embree),
            fast,
            fast_ratio
        );
    }
    let _ = writeln!(s, "\nbuilds (all threads, best of the repetitions)");
    let _ = writeln!(
        s,
        "{:<22} {:>9} {:<7} {:<9} {:>9} {:>8}",
        "scene", "triangles", "backend", "preset", "seconds", "B/tri"
    );
    for b in &r.builds {
        let _ = writeln!(
            s,
            "{:<22} {:>9} {:<7} {:<9} {:>9.4} {:>8}",
            b.scene,
            b.triangles,
            b.backend,
            b.preset,
            b.build_seconds,
            b.bytes_per_triangle
                .map_or("-".to_string(), |x| format!("{x:.1}"))
        );
    }
    let _ = writeln!(s, "\nagreement (bvh vs embree, ray by ray)");
    let _ = writeln!(
        s,
        "{:<22} {:<9} {:>9} {:>8} {:>10} {:>10}",
        "scene", "query", "rays", "differ", "agreement", "max dt/L"
    );
    for a in &r.agreement {
        let _ = writeln!(
            s,
            "{:<22} {:<9} {:>9} {:>8} {:>9.5}% {:>10.2e}",
            a.scene,
            a.query,
            a.rays,
            a.disagreements,
            100.0 * a.agreement,
            a.max_t_difference
        );
    }
    let _ = writeln!(
        s,
        "\npipeline (trace_patches vs the raw batch kernel on the same rays, all threads)"
    );
    let _ = writeln!(
        s,
        "{:<22} {:<7} {:>12} {:>12} {:>6}",
        "scene", "backend", "bake Mr/s", "kernel Mr/s", "ratio"
    );
    for p in &r.pipeline {
        let _ = writeln!(
            s,
            "{:<22} {:<7} {:>12.2} {:>12.2} {:>6.2}",
            p.scene, p.backend, p.bake_mrays_per_s, p.kernel_mrays_per_s, p.efficiency
        );
    }
    let _ = writeln!(
        s,
        "\nconvergence (error of w against {} Sobol samples)",
        r.reference_samples
    );
    let _ = writeln!(
        s,
        "{:<22} {:<7} {:<9} {:>8} {:>9} {:>10} {:>10}",
        "scene", "backend", "sampler", "samples", "seconds", "rmse", "max"
    );
    for c in &r.convergence {
        let _ = writeln!(
            s,
            "{:<22} {:<7} {:<9} {:>8.0} {:>9.3} {:>10.2e} {:>10.2e}",
            c.scene, c.backend, c.sampler, c.samples, c.seconds, c.rmse, c.max_error
        );
    }
    for x in &r.relight {
        let _ = writeln!(
            s,
            "\nrelight: {} ({} patches, {} samples): bake {:.2} s, relight {:.3} s, {:.0}x faster",
            x.scene, x.patches, x.samples, x.bake_seconds, x.relight_seconds, x.ratio
        );
    }
    for n in &r.notes {
        let _ = writeln!(s, "note: {n}");
    }
    s
}
