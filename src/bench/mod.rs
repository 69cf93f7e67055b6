//! `obscurance bench`: kernel throughput, builds, ray-by-ray agreement, pipeline overhead,
//! convergence against a cached reference, and relighting versus a full bake, on the scenes
//! the user names or else the bundled, shared and procedural ones. Produces a [`Report`]
//! (written as `bench.json`, whose fields `benches/README.md` documents), an error-versus-time
//! plot ([`plot`]) and a self-contained `report.html` ([`html`]); [`compare`] sets two reports
//! side by side.
//!
//! One file per measurement: [`kernels`], [`builds`], [`agreement`], [`pipeline`],
//! [`convergence`], [`relight`]; [`scenes`] finds and loads what is measured.
//!
//! Owns no algorithm: it times the public pieces (`backend`, `bake`, `sampling`) on fixed
//! inputs. Every ray set and patch set is a pure function of the scene and the options, so two
//! runs measure the same work. Timings are the best of a few repetitions (the least disturbed
//! by other load), never asserted on. Behind the `bench` cargo feature (default on), the only
//! user of `plotters`.
//!
//! May use: `backend`, `bake`, `baked`, `model`, `patch`, `sampling`, `scene`, `output`, `job`,
//! `error`.

pub mod agreement;
pub mod builds;
pub mod compare;
pub mod convergence;
pub mod extras;
pub mod forest;
pub mod html;
pub mod kernels;
pub mod pipeline;
pub mod plot;
pub mod relight;
pub mod scenes;
mod table;
pub mod update;

pub use agreement::AgreementRow;
pub use builds::BuildRow;
pub use convergence::ConvergenceRow;
pub use forest::ForestRow;
pub use kernels::{KernelRow, Versus, versus};
pub use pipeline::PipelineRow;
pub use relight::RelightRow;
pub use scenes::{BenchScene, procedural_scene};
pub use table::table;
pub use update::UpdateRow;

use agreement::agreement;
use builds::builds;
use convergence::convergence;
use kernels::kernels;
use pipeline::pipeline;
use relight::relight;
use update::update;

use crate::backend::bvh::{BuildPreset, Bvh};
use crate::backend::embree::{self, Api, EmbreeBackend, EmbreeOptions};
use crate::backend::{self as be, Backend, BackendKind, Hit, Ray};
use crate::bake::{self, BakeParams, Control};
use crate::error::{Error, Result};
use crate::model::light::{Light, LightKind, Lights};
use crate::patch::{Patch, vertex_normals, vertex_patches};
use crate::sampling::{Frame, Sampler, TRACE_CHUNK, trace_order};
use crate::scene::{Mesh, fnv1a};
use glam::Vec3;
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// Rays per backend call in the kernel runs: one origin's directions, as the bake batches them.
const BATCH: usize = 64;
/// Directions per origin in the kernel ray set (the pipeline run has its own,
/// [`pipeline::pipeline_samples`]).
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
    /// Scene files or folders to measure instead of the bundled set (empty: the bundled set).
    pub paths: Vec<PathBuf>,
    /// The bundled scenes folder (`None`: [`scenes::bundled_dir`], found from the executable).
    pub bundled: Option<PathBuf>,
    /// The shared scenes folder (teapot, table, chair, oakChair); only when given.
    pub shared: Option<PathBuf>,
    /// L_max and ρ as `bake` takes them (`--lmax`, `--rho`, `--tau`); every part traces with
    /// them. The sample counts and seeds are the benchmark's own.
    pub params: BakeParams,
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
    /// An incremental update (`bake --update`) after moving one object against a full bake.
    Update,
    /// A procedural forest through the two-level tracer ([`forest`]).
    Forest,
}

impl Part {
    /// Every part, in run order.
    pub const ALL: [Part; 6] = [
        Part::Kernels,
        Part::Pipeline,
        Part::Convergence,
        Part::Relight,
        Part::Update,
        Part::Forest,
    ];

    /// The name `--only` takes.
    pub fn name(self) -> &'static str {
        match self {
            Part::Kernels => "kernels",
            Part::Pipeline => "pipeline",
            Part::Convergence => "convergence",
            Part::Relight => "relight",
            Part::Update => "update",
            Part::Forest => "forest",
        }
    }

    /// Parse a name `--only` takes.
    pub fn parse(s: &str) -> Result<Part> {
        Part::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                Error::InvalidArgument(format!(
                    "unknown bench part `{s}` (expected one of: kernels, pipeline, convergence, relight, update, forest)"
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
    /// Triangles of the procedural scene.
    pub fn procedural_triangles(&self) -> usize {
        self.triangles
            .unwrap_or(if self.quick { 50_000 } else { 1_000_000 })
    }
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
    /// The share of this machine's busy CPU time during the run that its hypervisor gave to
    /// others (`/proc/stat`'s `steal` over user + nice + system + irq + softirq + steal):
    /// about 0 on a machine of its own; at a few percent and more the timings are inflated
    /// and uneven (a 2-thread row more than a 1-thread one). `null` where the kernel does
    /// not report it. Extends the schema.
    pub cpu_steal_fraction: Option<f64>,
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
    /// Incremental updates against full bakes (extends the schema).
    pub update: Vec<UpdateRow>,
    /// The procedural forest through the two-level tracer (extends the schema).
    pub forest: Vec<ForestRow>,
    /// Bent normals and colour-bleeding obscurances over plain w, with the pipeline part
    /// (extends the schema).
    pub extras: Vec<extras::ExtrasRow>,
    /// Scenes skipped and other remarks.
    pub notes: Vec<String>,
}

/// Counts the steps (part × scene) of a run and words progress lines with the time left,
/// estimated from the mean time per step so far.
struct Progress {
    start: Instant,
    done: usize,
    total: usize,
}

impl Progress {
    fn line(&mut self, part: &str, scene: &str) -> String {
        let elapsed = self.start.elapsed().as_secs_f64();
        let left = if self.done == 0 {
            String::new()
        } else {
            let per = elapsed / self.done as f64;
            format!(", ~{:.0} s left", per * (self.total - self.done) as f64)
        };
        self.done += 1;
        format!("{part}: {scene} (step {}/{}{left})", self.done, self.total)
    }
}

/// Run every part of the benchmark. `log` receives progress lines (part, scene, step and an
/// estimate of the time left).
pub fn run(opts: &BenchOptions, log: &mut dyn FnMut(&str)) -> Result<Report> {
    let start = Instant::now();
    let load_average_start = load_average();
    let cpu_start = CpuTicks::read();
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
        cpu_steal_fraction: None,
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
        update: Vec::new(),
        forest: Vec::new(),
        extras: Vec::new(),
        notes: Vec::new(),
    };
    let thread_counts: Vec<usize> = if threads > 1 {
        vec![1, threads]
    } else {
        vec![1]
    };
    let (conv, rel) = (opts.runs(Part::Convergence), opts.runs(Part::Relight));
    let upd = opts.runs(Part::Update);
    let per_scene = |s: &BenchScene| {
        3 * usize::from(opts.runs(Part::Kernels))
            + usize::from(opts.runs(Part::Pipeline))
            + usize::from(conv && s.convergence)
            + usize::from(rel && s.relight)
            + usize::from(upd && s.path.is_some())
    };
    let mut progress = Progress {
        start: Instant::now(),
        done: 0,
        total: scenes.iter().map(per_scene).sum(),
    };
    for s in &scenes {
        let patches = surface_patches(&s.mesh, opts.origins());
        let rays = patch_rays(&s.mesh, &patches, DIRS, Sampler::Sobol, SEED);
        if opts.runs(Part::Kernels) {
            log(&progress.line(
                "kernels",
                &format!("{} ({} triangles)", s.name, s.mesh.triangle_count()),
            ));
            report.kernels.extend(kernels(
                s,
                &rays,
                &thread_counts,
                opts.kernel_reps(),
                &mut notes,
            )?);
            log(&progress.line("builds", &s.name));
            report.builds.extend(builds(s, opts.reps(), &mut notes));
            log(&progress.line("agreement", &s.name));
            report.agreement.extend(agreement(s, &rays, &mut notes));
        }
        if opts.runs(Part::Pipeline) {
            log(&progress.line("pipeline", &s.name));
            report.pipeline.extend(pipeline(
                s,
                &patches,
                pipeline::pipeline_samples(opts.quick, patches.len()),
                opts.reps(),
            )?);
            report
                .extras
                .push(extras::extras(s, &patches, opts.reps())?);
        }
    }
    for s in scenes.iter().filter(|s| conv && s.convergence) {
        log(&progress.line("convergence", &s.name));
        report.convergence.extend(convergence(s, opts, log)?);
    }
    for s in scenes.iter().filter(|s| rel && s.relight) {
        log(&progress.line("relight", &s.name));
        report.relight.push(relight(s, opts.quick)?);
    }
    if rel && !scenes.iter().any(|s| s.relight) {
        notes.push(
            "relight: no scene to relight (the bundled table-and-chair was not found)".into(),
        );
    }
    for s in scenes.iter().filter(|s| upd && s.path.is_some()) {
        log(&progress.line("update", &s.name));
        let work = opts
            .out
            .join(".bench-cache")
            .join(format!("update-{}", s.name));
        report
            .update
            .extend(update(s, opts.quick, &work, &mut notes)?);
    }
    if opts.runs(Part::Forest) {
        log("forest: 50,000 (quick: 5,000) instances of one tree over a ground");
        report.forest = forest::forest(opts, &mut notes)?;
    }
    report.notes = notes;
    report.load_average_end = load_average();
    report.cpu_steal_fraction = cpu_start.and_then(|a| CpuTicks::read()?.steal_since(&a));
    report.seconds = start.elapsed().as_secs_f64();
    Ok(report)
}

/// Write `bench.json`, `convergence.svg`, `convergence.png` and `report.html` into `dir`
/// (created if missing). Returns remarks (e.g. a plot without text when the font is missing).
pub fn write_outputs(report: &Report, dir: &Path) -> Result<Vec<String>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let json = serde_json::to_vec_pretty(report)
        .map_err(|e| Error::io(&dir.join("bench.json"), std::io::Error::other(e)))?;
    crate::output::write_atomic(&dir.join("bench.json"), &json)?;
    let notes = plot::write_convergence(&report.convergence, dir)?;
    let page = html::page(report)?;
    crate::output::write_atomic(&dir.join("report.html"), page.as_bytes())?;
    Ok(notes)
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

/// The rays of these patches at `dirs` samples each with `sampler` and `seed`, patch `i`
/// keyed by its index, in patch order: origins offset as the bake offsets them,
/// cosine-weighted directions in each patch's frame (the kernel ray set).
pub fn patch_rays(
    mesh: &Mesh,
    patches: &[Patch],
    dirs: u32,
    sampler: Sampler,
    seed: u64,
) -> Vec<Ray> {
    let ids: Vec<u64> = (0..patches.len() as u64).collect();
    keyed_patch_rays(mesh, patches, &ids, dirs, sampler, seed)
}

/// [`patch_rays`] with patch `i` keyed `keys[i]`: with the keys of
/// [`crate::patch::patch_keys`], exactly the rays `bake::trace_patches` traces, in the order
/// it traces them on the BVH (chunks of [`TRACE_CHUNK`] in [`trace_order`]: reordered above
/// one 64-ray packet, as generated at 64 or fewer).
pub fn keyed_patch_rays(
    mesh: &Mesh,
    patches: &[Patch],
    keys: &[u64],
    dirs: u32,
    sampler: Sampler,
    seed: u64,
) -> Vec<Ray> {
    let scale = mesh.radius();
    let mut rays = Vec::with_capacity(patches.len() * dirs as usize);
    let mut d = vec![Vec3::ZERO; TRACE_CHUNK];
    let mut cells = vec![0u8; TRACE_CHUNK];
    let mut order = vec![0u16; TRACE_CHUNK];
    for (p, &key) in patches.iter().zip(keys) {
        let origin = bake::ray_origin(mesh, p, p.tri, scale);
        let frame = Frame::new(p.normal);
        let seq = sampler.sequence(key, seed);
        let mut from = 0;
        while from < dirs {
            let m = ((dirs - from) as usize).min(TRACE_CHUNK);
            // The BVH's packet width: the bake's chunks of more rays are reordered.
            let packet = crate::backend::bvh::PACKET;
            trace_order(
                &seq,
                &frame,
                from,
                packet,
                &mut d[..m],
                &mut cells,
                &mut order,
            );
            rays.extend(order[..m].iter().map(|&k| Ray {
                origin,
                dir: d[k as usize],
            }));
            from += m as u32;
        }
    }
    rays
}

fn pool(threads: usize) -> Result<rayon::ThreadPool> {
    bake::thread_pool(threads)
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

/// The first line of `/proc/stat`: CPU time of all CPUs by kind, in clock ticks.
#[derive(Clone, Copy, Debug)]
struct CpuTicks {
    /// user + nice + system + irq + softirq: what this machine ran.
    busy: u64,
    /// Time a CPU of this (virtual) machine was ready to run and the hypervisor ran another.
    steal: u64,
}

impl CpuTicks {
    fn read() -> Option<CpuTicks> {
        CpuTicks::parse(&std::fs::read_to_string("/proc/stat").ok()?)
    }

    /// `cpu  user nice system idle iowait irq softirq steal …`; `None` if the line is not
    /// there or has no steal column (kernels before 2.6.11).
    fn parse(stat: &str) -> Option<CpuTicks> {
        let line = stat.lines().find(|l| l.starts_with("cpu "))?;
        let v: Vec<u64> = line
            .split_whitespace()
            .skip(1)
            .map(|x| x.parse().ok())
            .collect::<Option<_>>()?;
        let at = |i: usize| v.get(i).copied();
        Some(CpuTicks {
            busy: at(0)? + at(1)? + at(2)? + at(5)? + at(6)?,
            steal: at(7)?,
        })
    }

    /// Stolen time over stolen plus busy time since `start` (`None` if nothing ran).
    fn steal_since(&self, start: &CpuTicks) -> Option<f64> {
        let steal = self.steal.checked_sub(start.steal)?;
        let busy = self.busy.checked_sub(start.busy)?;
        (busy + steal > 0).then(|| steal as f64 / (busy + steal) as f64)
    }
}

fn load_average() -> Option<[f64; 3]> {
    let s = std::fs::read_to_string("/proc/loadavg").ok()?;
    let mut it = s.split_whitespace().map(|v| v.parse::<f64>().ok());
    Some([it.next()??, it.next()??, it.next()??])
}

#[cfg(test)]
mod tests {
    use super::CpuTicks;

    #[test]
    fn steal_is_stolen_over_stolen_plus_busy_time() {
        let a = CpuTicks::parse("cpu  100 5 20 9000 7 1 2 30 0 0\ncpu0 1 2 3 4 5 6 7 8\n")
            .expect("a full cpu line");
        assert_eq!((a.busy, a.steal), (128, 30));
        // 72 more busy ticks (60 user, 10 system, 2 softirq) and 24 more stolen ones.
        let b = CpuTicks::parse("cpu  160 5 30 9100 7 1 4 54 0 0\n").expect("a full cpu line");
        let f = b.steal_since(&a).expect("time passed");
        assert!((f - 24.0 / 96.0).abs() < 1e-12, "{f}");
        // Nothing ran, a counter went backwards, no steal column: no figure.
        assert_eq!(a.steal_since(&a), None);
        assert_eq!(a.steal_since(&b), None);
        assert!(CpuTicks::parse("cpu  1 2 3 4 5 6 7\n").is_none());
        assert!(CpuTicks::parse("intr 5\n").is_none());
    }
}
