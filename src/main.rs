//! The `obscurance` command line: parses, calls the library, prints. Everything it does is
//! reachable through the library too. Library errors name parameters; [`flag`] maps them to
//! this command line's flags, and [`cancellable`] is the one Ctrl-C set-up of every command.

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use obscurance::backend::{self, BackendKind};
use obscurance::bake::{self, BakeParams, Control, DEFAULT_LMAX_FRACTION};
use obscurance::job::{self, shard};
use obscurance::model::Rho;
use obscurance::model::light::Lights;
use obscurance::patch::Target;
use obscurance::patch::read_points_csv;
use obscurance::sampling::Sampler;
use obscurance::scene::Mesh;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "obscurance",
    version,
    about = "Bakes ambient obscurances (Zhukov, Iones, Kronin 1998) on the CPU"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Evaluate w at given surface points; CSV on stdout, one row per point, in input order.
    Probe(ProbeArgs),
    /// Bake scenes into lightmaps (EXR) or per-vertex values (CSV, PLY), plus a GLB, previews,
    /// an obscurance cache and report.json.
    Bake(BakeArgs),
    /// Recompute the lit result for new lights from a bake's obscurance cache: only shadow rays
    /// are traced. Writes the same files as `bake --lights`.
    Relight(RelightArgs),
    /// Combine the shards of a cluster bake (`bake --shard I/N`) into the files one bake writes.
    Merge(MergeArgs),
    /// Benchmark: kernel Mrays/s per backend and packet width, pipeline overhead, convergence
    /// against a cached reference, relight vs bake; writes bench.json and convergence.{svg,png}
    Bench(BenchArgs),
}

#[derive(Args)]
struct MergeArgs {
    /// Directory holding every shard's shard-I-of-N.json and shard-I-of-N.cache
    dir: PathBuf,
    /// Output directory (created if missing)
    #[arg(short = 'o', long = "out", value_name = "OUT_DIR")]
    out: PathBuf,
    /// Worker threads for the previews; 0 uses every core
    #[arg(long, default_value_t = 0, value_name = "T")]
    threads: usize,
    /// Ray backend for the previews [default: the shards' backend]
    #[arg(long, value_name = "NAME")]
    backend: Option<String>,
    /// Skip the PNG previews
    #[arg(long)]
    no_preview: bool,
}

#[derive(Args)]
struct BenchArgs {
    /// Smoke run: small ray sets, one convergence scene (under 30 s)
    #[arg(long)]
    quick: bool,
    /// Output directory for bench.json, the plots and the reference cache (.bench-cache/)
    #[arg(short = 'o', long = "out", default_value = ".", value_name = "DIR")]
    out: PathBuf,
    /// Triangles of the procedural scene [default: 1000000, or 50000 with --quick]
    #[arg(long, value_name = "N")]
    triangles: Option<usize>,
    /// The shared scenes folder [default: <repo>/../shared/scenes]
    #[arg(long, value_name = "DIR")]
    shared: Option<PathBuf>,
    /// Run only these parts (comma-separated: kernels, pipeline, convergence, relight)
    #[arg(long, value_name = "PARTS", value_delimiter = ',')]
    only: Option<Vec<String>>,
    /// Measure only these scenes (comma-separated names: cornell-box, table-and-chair, teapot,
    /// table, chair, oakChair, bunny, procedural)
    #[arg(long, value_name = "NAMES", value_delimiter = ',')]
    scenes: Option<Vec<String>>,
}

#[derive(Args)]
struct RelightArgs {
    /// obscurance.cache written by `bake`
    cache: PathBuf,
    /// Lights (TOML: ambient, beta, [[light]] position + intensity)
    #[arg(long, value_name = "FILE")]
    lights: PathBuf,
    /// Output directory (created if missing)
    #[arg(short = 'o', long = "out", value_name = "OUT_DIR")]
    out: PathBuf,
    /// Worker threads; 0 uses every core
    #[arg(long, default_value_t = 0, value_name = "T")]
    threads: usize,
    /// Ray backend for shadow rays: auto, bvh or embree
    #[arg(long, default_value = "auto", value_name = "NAME")]
    backend: String,
    /// Skip the PNG previews
    #[arg(long)]
    no_preview: bool,
}

/// Options that decide the obscurance numbers, shared by every command that traces.
#[derive(Args, Clone)]
struct ModelArgs {
    /// L_max, in scene units: hits farther than this do not obscure [default: 0.1 × the scene's
    /// bounding-box diagonal]
    #[arg(long, value_name = "L")]
    lmax: Option<f64>,
    /// The mapping ρ(L): step (classic AO), linear L/L_max, sqrt √(L/L_max), or exp
    /// (1−e^(−L/τ))/(1−e^(−L_max/τ)), which needs --tau
    #[arg(long, default_value = "linear", value_name = "RHO")]
    rho: String,
    /// τ for --rho exp, in scene units
    #[arg(long, value_name = "T")]
    tau: Option<f64>,
    /// Sample directions per point
    #[arg(long, default_value_t = 1024, value_name = "N")]
    samples: u32,
    /// Seed of the sample sequences (with the point's index it fixes every ray)
    #[arg(long, default_value_t = 0, value_name = "S")]
    seed: u64,
    /// Sampler: sobol (Owen-scrambled Sobol) or random (pseudo-random baseline)
    #[arg(long, default_value = "sobol", value_name = "NAME")]
    sampler: String,
    /// Worker threads; 0 uses every core. Results do not depend on it.
    #[arg(long, default_value_t = 0, value_name = "T")]
    threads: usize,
    /// Ray backend: auto (= bvh, the fastest measured), bvh or embree
    #[arg(long, default_value = "auto", value_name = "NAME")]
    backend: String,
    /// Adaptive sampling: sample each point in rounds growing by √2 until the standard error of w
    /// is at most E (absolute), with --samples as the cap
    #[arg(long, value_name = "E")]
    error: Option<f64>,
    /// First round of adaptive sampling
    #[arg(long, default_value_t = 64, value_name = "N")]
    min_samples: u32,
    /// Trace every point, even those an exact test proves open (w = 1) within L_max
    #[arg(long)]
    no_skip: bool,
}

impl ModelArgs {
    fn params(&self) -> Result<(BakeParams, BackendKind)> {
        let rho = Rho::parse(&self.rho, self.tau)?;
        let sampler = Sampler::parse(&self.sampler).with_context(|| {
            format!(
                "unknown sampler '{}' (expected sobol or random)",
                self.sampler
            )
        })?;
        let params = BakeParams {
            lmax: self.lmax,
            rho,
            samples: self.samples,
            seed: self.seed,
            sampler,
            threads: self.threads,
            error: self.error,
            min_samples: self.min_samples,
            skip_open: !self.no_skip,
            ..BakeParams::production()
        };
        params.validate()?;
        Ok((params, BackendKind::parse(&self.backend)?))
    }
}

#[derive(Args)]
struct ProbeArgs {
    /// Scene file (.obj, .gltf, .glb or .ply)
    scene: PathBuf,
    /// CSV of points with header x,y,z,nx,ny,nz (scene coordinates; the normal points outward)
    #[arg(long, value_name = "POINTS.csv")]
    points: PathBuf,
    /// Lights (TOML); adds the lit result I(P) of eq. (5) as columns r,g,b
    #[arg(long, value_name = "FILE")]
    lights: Option<PathBuf>,
    #[command(flatten)]
    model: ModelArgs,
}

#[derive(Args)]
struct BakeArgs {
    /// Scene files (.obj, .gltf, .glb, .ply) or directories of them (searched recursively). Several scenes bake each into
    /// its own subfolder of OUT_DIR; one scene file bakes into OUT_DIR itself.
    #[arg(required = true, value_name = "SCENE")]
    scenes: Vec<PathBuf>,
    /// Output directory (created if missing)
    #[arg(short = 'o', long = "out", value_name = "OUT_DIR")]
    out: PathBuf,
    /// Bake a square lightmap of RES × RES texels [default when the scene has UVs: 512]
    #[arg(long, value_name = "RES", conflicts_with = "per_vertex")]
    lightmap: Option<u32>,
    /// Bake one value per vertex [default when the scene has no UVs]
    #[arg(long)]
    per_vertex: bool,
    /// UV set for the lightmap: N (0-based) forces a file set; `generate` generates one
    /// [default: TEXCOORD_1 if present, else TEXCOORD_0 / OBJ vt, when it is usable (not all
    /// degenerate, inside 0–1, no overlaps); else generated]
    #[arg(long, value_name = "N|generate")]
    uv_set: Option<String>,
    /// Texel size of generated lightmap UVs, in scene units; several pages (lightmap-K.exr)
    /// when one RES page is not enough [default: the density that fills one page]
    #[arg(long, value_name = "S")]
    texel_size: Option<f64>,
    /// Kinds of file to write, comma-separated: exr, png, glb, csv, ply, cache [default: every
    /// one that applies; report.json is always written]
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    outputs: Option<Vec<String>>,
    /// Texels of padding grown around lightmap charts, so bilinear filtering at chart seams
    /// does not bleed the empty background
    #[arg(long, default_value_t = obscurance::output::lightmap::DEFAULT_DILATE, value_name = "N")]
    dilate: u32,
    /// No progress bar (it is also off when stderr is not a terminal)
    #[arg(long, short)]
    quiet: bool,
    /// Skip lightmap.png and render.png
    #[arg(long)]
    no_preview: bool,
    /// Lights (TOML); also writes the lit result I(P) of eq. (5)
    #[arg(long, value_name = "FILE")]
    lights: Option<PathBuf>,
    /// Bake only shard I of N (0-based I, e.g. 0/4 … 3/4) into OUT_DIR as shard-I-of-N.cache +
    /// shard-I-of-N.json, for `obscurance merge`. `auto`: I (and N) from the scheduler:
    /// SLURM_ARRAY_TASK_ID or JOB_COMPLETION_INDEX, N from --shards or SLURM_ARRAY_TASK_COUNT
    #[arg(long, value_name = "I/N")]
    shard: Option<String>,
    /// Number of shards N, with the index from SLURM_ARRAY_TASK_ID or JOB_COMPLETION_INDEX
    /// (Kubernetes Indexed Jobs) unless --shard gives it
    #[arg(long, value_name = "N")]
    shards: Option<u32>,
    #[command(flatten)]
    model: ModelArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Probe(a) => probe(a),
        Command::Bake(a) => bake_cmd(a),
        Command::Relight(a) => relight_cmd(a),
        Command::Merge(a) => merge_cmd(a),
        Command::Bench(a) => bench_cmd(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            match e.downcast_ref::<obscurance::Error>() {
                Some(le) => eprintln!("error: {}", describe(le)),
                None => eprintln!("error: {e:#}"),
            }
            ExitCode::FAILURE
        }
    }
}

/// The command-line flag of a library parameter.
fn flag(param: &str) -> String {
    format!("--{}", param.replace('_', "-"))
}

/// A library error as this command line words it: parameters by their flags.
fn describe(e: &obscurance::Error) -> String {
    match e {
        obscurance::Error::Invalid { param, reason } => format!("{} {reason}", flag(param)),
        e => e.to_string(),
    }
}

/// Run `f` with a [`Control`] that Ctrl-C cancels (set up once per process). A cancelled run
/// prints that nothing was written for `what` and gives `None` (exit 130).
fn cancellable<T>(
    what: &str,
    f: impl FnOnce(&std::sync::Arc<Control>) -> obscurance::Result<T>,
) -> Result<Option<T>> {
    static CONTROL: std::sync::OnceLock<std::sync::Arc<Control>> = std::sync::OnceLock::new();
    let control = CONTROL.get_or_init(|| {
        let c = std::sync::Arc::new(Control::default());
        let h = c.clone();
        // A second Ctrl-C while finishing up is ignored: outputs are written atomically anyway.
        let _ = ctrlc::set_handler(move || h.cancel());
        c
    });
    match f(control) {
        Ok(v) => Ok(Some(v)),
        Err(obscurance::Error::Cancelled) => {
            eprintln!("obscurance: cancelled; no output written{what}");
            Ok(None)
        }
        Err(e) => Err(anyhow::anyhow!(describe(&e))),
    }
}

fn probe(a: ProbeArgs) -> Result<ExitCode> {
    // Options first: a bad option must fail before any work.
    let (params, kind) = a.model.params()?;
    let lights = a.lights.as_deref().map(Lights::load).transpose()?;
    let mesh = Mesh::load(&a.scene)?;
    let points = read_points_csv(&a.points, &mesh)?;
    let tracer = backend::build(kind, &mesh)?;
    let lmax = params.lmax_for(&mesh);
    eprintln!(
        "obscurance: backend {}; {} triangles ({} degenerate dropped); L_max {lmax}{}; rho {}; {} samples",
        tracer.describe(),
        mesh.triangle_count(),
        mesh.stats.degenerate_dropped,
        if params.lmax.is_none() {
            format!(" (default: {DEFAULT_LMAX_FRACTION} x diagonal)")
        } else {
            String::new()
        },
        params.rho.name(),
        params.samples,
    );
    let Some((out, rgb)) = cancellable("", |control| {
        let out = bake::trace_patches(tracer.as_ref(), &mesh, &points, &params, control)?;
        let rgb = match &lights {
            Some(l) => {
                let w: Vec<f32> = out.estimates.iter().map(|e| e.w as f32).collect();
                Some(
                    bake::light_patches(tracer.as_ref(), &mesh, &points, &w, l, &params, control)?
                        .0,
                )
            }
            None => None,
        };
        Ok((out, rgb))
    })?
    else {
        return Ok(ExitCode::from(130));
    };
    let csv = obscurance::output::probe::csv(&out.estimates, rgb.as_deref());
    let mut stdout = std::io::stdout().lock();
    stdout
        .write_all(csv.as_bytes())
        .context("writing to stdout")?;
    stdout.flush().context("writing to stdout")?;
    eprintln!(
        "obscurance: {} points, {} rays in {:.3} s ({:.2} Mrays/s)",
        out.stats.patches,
        out.stats.rays_traced,
        out.stats.trace_seconds,
        out.stats.mrays_per_s()
    );
    Ok(ExitCode::SUCCESS)
}

/// Scene files named on the command line: files as given, directories searched recursively
/// for scene files (sorted by path, so batch order is stable). Symbolic links to directories
/// are not followed (no loops) and the output directory is not searched (no re-baking our own
/// `scene.glb` or `vertices.ply`).
fn expand_scenes(args: &[PathBuf], out: &std::path::Path) -> Result<(Vec<PathBuf>, bool)> {
    fn walk(
        dir: &std::path::Path,
        skip: Option<&std::path::Path>,
        found: &mut Vec<PathBuf>,
    ) -> Result<()> {
        if skip.is_some_and(|s| std::fs::canonicalize(dir).is_ok_and(|d| d == s)) {
            return Ok(());
        }
        for e in std::fs::read_dir(dir)
            .with_context(|| format!("{}: cannot list directory", dir.display()))?
            .filter_map(|e| e.ok())
        {
            let p = e.path();
            let is_dir = e.file_type().is_ok_and(|t| t.is_dir());
            if is_dir {
                walk(&p, skip, found)?;
            } else if p.is_file()
                && p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    matches!(
                        e.to_ascii_lowercase().as_str(),
                        "obj" | "gltf" | "glb" | "ply"
                    )
                })
            {
                found.push(p);
            }
        }
        Ok(())
    }
    let skip = std::fs::canonicalize(out).ok();
    let mut out = Vec::new();
    let mut any_dir = false;
    for a in args {
        if a.is_dir() {
            any_dir = true;
            let mut found = Vec::new();
            walk(a, skip.as_deref(), &mut found)?;
            found.sort();
            if found.is_empty() {
                anyhow::bail!(
                    "{}: no .obj, .gltf, .glb or .ply files in this directory or below",
                    a.display()
                );
            }
            out.extend(found);
        } else {
            out.push(a.clone());
        }
    }
    Ok((out, any_dir))
}

fn bake_cmd(a: BakeArgs) -> Result<ExitCode> {
    use std::io::IsTerminal;
    use std::sync::atomic::Ordering;

    let (params, kind) = a.model.params()?;
    let shard = (a.shard.is_some() || a.shards.is_some())
        .then(|| shard::ShardSpec::resolve(a.shard.as_deref(), a.shards, |k| std::env::var(k).ok()))
        .transpose()?;
    let target = match (a.lightmap, a.per_vertex) {
        (Some(0), _) => anyhow::bail!("--lightmap must be at least 1 texel"),
        (Some(r), _) => Target::Lightmap { resolution: r },
        (None, true) => Target::Vertex,
        (None, false) => Target::Auto,
    };
    let lights = a.lights.as_deref().map(Lights::load).transpose()?;
    let (uv_set, generate_uvs) = match a.uv_set.as_deref() {
        None => (None, false),
        Some("generate") => (None, true),
        Some(n) => (
            Some(n.parse::<usize>().with_context(|| {
                format!("--uv-set '{n}': expected a 0-based UV set number or 'generate'")
            })?),
            false,
        ),
    };
    if let Some(s) = a.texel_size
        && !(s.is_finite() && s > 0.0)
    {
        anyhow::bail!("--texel-size must be a positive number of scene units, got {s}");
    }
    if let Some(bad) = a
        .outputs
        .iter()
        .flatten()
        .find(|k| !job::OUTPUT_KINDS.contains(&k.as_str()))
    {
        anyhow::bail!(
            "--outputs: unknown kind '{bad}' (expected {})",
            job::OUTPUT_KINDS.join(", ")
        );
    }
    let opts = job::BakeOptions {
        params,
        target,
        uv_set,
        generate_uvs,
        texel_size: a.texel_size,
        outputs: a.outputs,
        dilate: a.dilate,
        preview: !a.no_preview,
        backend: kind,
        lights,
    };
    if kind == BackendKind::Embree && !obscurance::backend::embree::AVAILABLE {
        anyhow::bail!("{}", obscurance::backend::embree::HOW_TO_GET);
    }
    let (scenes, any_dir) = expand_scenes(&a.scenes, &a.out)?;
    if let Some(spec) = shard {
        return shard_cmd(&scenes, any_dir, &a.out, &opts, spec);
    }
    let batch = any_dir || scenes.len() > 1;
    // Fail on an unwritable OUT_DIR before any scene is loaded or traced.
    job::check_output_dir(&a.out)?;

    let show_progress = !a.quiet && std::io::stderr().is_terminal();
    let mut used = std::collections::HashSet::new();
    let mut rows = Vec::new();
    let mut failed = 0usize;
    for scene in &scenes {
        let out_dir = if batch {
            let stem = scene
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "scene".into());
            let mut name = stem.clone();
            let mut k = 2;
            while !used.insert(name.clone()) {
                name = format!("{stem}-{k}");
                k += 1;
            }
            a.out.join(name)
        } else {
            a.out.clone()
        };
        let result = cancellable(&format!(" for {}", scene.display()), |control| {
            control.reset_counters();
            let progress = show_progress.then(|| spawn_progress(control.clone()));
            let result = job::bake_scene(scene, &out_dir, &opts, control);
            if let Some((stop, handle)) = progress {
                stop.store(true, Ordering::Relaxed);
                let _ = handle.join();
            }
            result
        });
        match result {
            Ok(Some(r)) => {
                for w in &r.warnings {
                    eprintln!("warning: {}: {w}", scene.display());
                }
                eprintln!(
                    "obscurance: {} -> {}: {} patches ({}), {} rays, {:.2} s, {:.2} Mrays/s, backend {}",
                    scene.display(),
                    out_dir.display(),
                    r.patches,
                    r.mode,
                    r.rays_traced,
                    r.timings.total,
                    r.mrays_per_s,
                    r.backend.description
                );
                rows.push((
                    scene.display().to_string(),
                    format!("ok ({})", r.mode),
                    r.patches,
                    r.rays_traced,
                    r.timings.total,
                ));
            }
            Ok(None) => return Ok(ExitCode::from(130)),
            Err(e) => {
                failed += 1;
                eprintln!("error: {e}");
                rows.push((
                    scene.display().to_string(),
                    format!("FAILED: {e}"),
                    0,
                    0,
                    0.0,
                ));
            }
        }
    }
    if batch {
        eprintln!(
            "\n{:<40} {:>10} {:>14} {:>9}  status",
            "scene", "patches", "rays", "seconds"
        );
        for (s, status, p, r, t) in &rows {
            eprintln!("{s:<40} {p:>10} {r:>14} {t:>9.2}  {status}");
        }
        eprintln!("{} of {} scenes baked", rows.len() - failed, rows.len());
    }
    Ok(if failed > 0 {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

/// A progress bar on stderr fed from the bake's counters; returns its stop flag and thread.
fn spawn_progress(
    control: std::sync::Arc<Control>,
) -> (
    std::sync::Arc<std::sync::atomic::AtomicBool>,
    std::thread::JoinHandle<()>,
) {
    use std::sync::atomic::{AtomicBool, Ordering};
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let handle = std::thread::spawn(move || {
        let bar = indicatif::ProgressBar::new(0);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:40} {pos}/{len} patches  {msg}  ETA {eta}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        let start = std::time::Instant::now();
        while !s.load(Ordering::Relaxed) {
            bar.set_length(control.patches_total.load(Ordering::Relaxed));
            bar.set_position(control.patches_done.load(Ordering::Relaxed));
            let rays = control.rays_done.load(Ordering::Relaxed) as f64;
            bar.set_message(format!(
                "{:.2} Mrays/s",
                rays / start.elapsed().as_secs_f64().max(1e-9) / 1e6
            ));
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        bar.finish_and_clear();
    });
    (stop, handle)
}

fn relight_cmd(a: RelightArgs) -> Result<ExitCode> {
    let kind = BackendKind::parse(&a.backend)?;
    let lights = Lights::load(&a.lights)?;
    let mut opts = job::BakeOptions::production();
    opts.backend = kind;
    opts.preview = !a.no_preview;
    opts.params.threads = a.threads;
    let Some(r) = cancellable("", |control| {
        job::relight(&a.cache, &lights, &a.out, &opts, control)
    })?
    else {
        return Ok(ExitCode::from(130));
    };
    let s = r.shadow.clone().unwrap_or_default();
    eprintln!(
        "obscurance: relit {} patches from {} -> {}: {} shadow rays ({} skipped), {:.3} s",
        r.patches,
        a.cache.display(),
        a.out.display(),
        s.shadow_rays,
        s.rays_skipped(),
        r.timings.total
    );
    Ok(ExitCode::SUCCESS)
}

/// `bake --shard`: one scene, one shard, no progress bar (schedulers log stderr).
fn shard_cmd(
    scenes: &[PathBuf],
    any_dir: bool,
    out: &std::path::Path,
    opts: &job::BakeOptions,
    spec: shard::ShardSpec,
) -> Result<ExitCode> {
    let [scene] = scenes else {
        anyhow::bail!("--shard bakes one scene file, got {}", scenes.len())
    };
    if any_dir {
        anyhow::bail!("--shard bakes one scene file, not a directory");
    }
    let what = format!(" for shard {spec}");
    let Some(m) = cancellable(&what, |control| {
        shard::bake_shard(scene, out, opts, spec, control)
    })?
    else {
        return Ok(ExitCode::from(130));
    };
    let t = &m.timings;
    eprintln!(
        "obscurance: {} shard {spec} -> {}: patches {}..{} of {}, {} rays, {:.3} s (load {:.3}, build {:.3}, patches {:.3}, trace {:.3}, write {:.3})",
        scene.display(),
        out.join(format!("{}.json", spec.stem())).display(),
        m.range[0],
        m.range[1],
        m.patches_total,
        m.counts.rays_traced,
        t.total,
        t.load,
        t.build,
        t.patches + t.order,
        t.trace,
        t.write
    );
    Ok(ExitCode::SUCCESS)
}

fn merge_cmd(a: MergeArgs) -> Result<ExitCode> {
    let mopts = shard::MergeOptions {
        threads: a.threads,
        backend: a.backend.as_deref().map(BackendKind::parse).transpose()?,
        no_preview: a.no_preview,
    };
    let Some(r) = cancellable("", |control| shard::merge(&a.dir, &a.out, &mopts, control))? else {
        return Ok(ExitCode::from(130));
    };
    eprintln!(
        "obscurance: merged {} -> {}: {} patches ({}), {} rays, {:.2} s summed over shards",
        a.dir.display(),
        a.out.display(),
        r.patches,
        r.mode,
        r.rays_traced,
        r.timings.total
    );
    Ok(ExitCode::SUCCESS)
}

fn bench_cmd(a: BenchArgs) -> Result<ExitCode> {
    // The bundled scenes: the current directory when it is a checkout, else the source tree
    // this binary was built from.
    let repo = if std::path::Path::new("scenes/cornell-box.obj").is_file() {
        PathBuf::from(".")
    } else {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
    };
    let opts = obscurance::bench::BenchOptions {
        quick: a.quick,
        out: a.out.clone(),
        triangles: a.triangles,
        repo,
        shared: a.shared,
        parts: a
            .only
            .map(|ps| {
                ps.iter()
                    .map(|p| obscurance::bench::Part::parse(p))
                    .collect()
            })
            .transpose()?,
        scenes: a.scenes,
    };
    job::check_output_dir(&a.out)?;
    let start = std::time::Instant::now();
    let report = obscurance::bench::run(&opts, &mut |m| {
        eprintln!("bench [{:6.1} s] {m}", start.elapsed().as_secs_f64())
    })?;
    let notes = obscurance::bench::write_outputs(&report, &a.out)?;
    let mut stdout = std::io::stdout().lock();
    stdout
        .write_all(obscurance::bench::table(&report).as_bytes())
        .context("writing to stdout")?;
    for n in notes {
        eprintln!("note: {n}");
    }
    eprintln!(
        "obscurance: bench ({}) in {:.1} s -> {}",
        report.mode,
        report.seconds,
        a.out.join("bench.json").display()
    );
    Ok(ExitCode::SUCCESS)
}
