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
    /// Benchmark your scenes (or the bundled ones): kernel Mrays/s per backend and packet
    /// width, builds, agreement, pipeline overhead, error against time versus a cached
    /// reference, relight vs bake; writes bench.json, report.html and convergence.{svg,png}.
    /// `bench compare OLD.json NEW.json` checks two runs for regressions.
    Bench(BenchArgs),
    /// Write OUT_DIR/index.html: a page showing a bake (scene.glb, the lightmap, report.json)
    /// that opens from file:// with no server and no network (three.js is inlined). The URL's
    /// query fixes the view: ?ao=0|1 &mode=ao|lit|base|lightmap
    /// &camera=default|front|back|left|right|top|X,Y,Z &target=X,Y,Z &panel=0
    View(ViewArgs),
}

#[derive(Args)]
struct ViewArgs {
    /// Output directory of one scene's bake (holds scene.glb)
    dir: PathBuf,
    /// Also serve the page on http://127.0.0.1:PORT/ until Ctrl-C (for browsers that refuse
    /// file:// pages)
    #[arg(long)]
    serve: bool,
    /// Port for --serve; 0 picks a free one
    #[arg(long, default_value_t = 8000, value_name = "P", requires = "serve")]
    port: u16,
    /// Stop serving after N requests
    #[arg(long, value_name = "N", requires = "serve")]
    max_requests: Option<u64>,
    /// The viewer's script (three.js bundle) to inline [default: the one built in, from
    /// scripts/setup's target/viewer/viewer.bundle.js, or $OBSCURANCE_VIEWER_JS]
    #[arg(long, value_name = "FILE")]
    viewer_js: Option<PathBuf>,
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
    #[arg(long, value_name = "NAME", value_parser = parse_backend)]
    backend: Option<BackendKind>,
    /// Skip the PNG previews
    #[arg(long)]
    no_preview: bool,
}

#[derive(Args)]
#[command(args_conflicts_with_subcommands = true)]
#[cfg_attr(not(embree), allow(dead_code))]
struct BenchArgs {
    #[command(subcommand)]
    action: Option<BenchAction>,
    /// Scene files or folders (any format `bake` reads) to measure instead of the bundled set
    #[arg(value_name = "SCENE")]
    paths: Vec<PathBuf>,
    /// Smoke run: small ray sets, one convergence scene (under 30 s)
    #[arg(long)]
    quick: bool,
    /// Output directory for bench.json, report.html, the plots and the reference cache
    /// (.bench-cache/)
    #[arg(short = 'o', long = "out", default_value = ".", value_name = "DIR")]
    out: PathBuf,
    /// Triangles of the procedural scene [default: 1000000, or 50000 with --quick]
    #[arg(long, value_name = "N")]
    triangles: Option<usize>,
    /// The shared scenes folder (teapot, table, chair, oakChair); measured only when given
    #[arg(long, value_name = "DIR")]
    shared: Option<PathBuf>,
    /// Run only these parts (comma-separated: kernels, pipeline, convergence, relight, update,
    /// forest)
    #[arg(long, value_name = "PARTS", value_delimiter = ',')]
    only: Option<Vec<String>>,
    /// Measure only these scenes (comma-separated names: the stems of the SCENE files, or
    /// cornell-box, table-and-chair, teapot, table, chair, oakChair, bunny, procedural)
    #[arg(long, value_name = "NAMES", value_delimiter = ',')]
    scenes: Option<Vec<String>>,
    /// L_max, in scene units, as in `bake` [default: 0.1 × the scene's bounding-box diagonal]
    #[arg(long, value_name = "L")]
    lmax: Option<f64>,
    /// The mapping ρ(L), as in `bake`: step, linear, sqrt or exp (needs --tau)
    #[arg(long, default_value = "linear", value_name = "RHO")]
    rho: String,
    /// τ for --rho exp, in scene units
    #[arg(long, value_name = "T")]
    tau: Option<f64>,
}

#[derive(Subcommand)]
#[cfg_attr(not(embree), allow(dead_code))]
enum BenchAction {
    /// Compare two bench.json files: per-row ratios; exits 1 when a throughput row got slower
    /// or an error row worse beyond the threshold
    Compare(BenchCompareArgs),
}

#[derive(Args)]
#[cfg_attr(not(embree), allow(dead_code))]
struct BenchCompareArgs {
    /// The baseline bench.json
    old: PathBuf,
    /// The bench.json to judge
    new: PathBuf,
    /// Relative change that counts as a regression (0.1 = 10 %)
    #[arg(long, default_value_t = 0.1, value_name = "F")]
    threshold: f64,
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
    #[arg(long, default_value = "auto", value_name = "NAME", value_parser = parse_backend)]
    backend: BackendKind,
    /// Skip the PNG previews
    #[arg(long)]
    no_preview: bool,
    /// The scene file, when it is no longer where the cache names it (relative paths are
    /// relative to the cache's folder)
    #[arg(long, value_name = "PATH")]
    scene: Option<PathBuf>,
    #[command(flatten)]
    load: LoadArgs,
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
    #[arg(long, default_value = "linear", value_name = "RHO",
          value_parser = clap::builder::PossibleValuesParser::new(Rho::NAMES))]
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
    #[arg(long, default_value = "sobol", value_name = "NAME", value_parser = parse_sampler)]
    sampler: Sampler,
    /// Worker threads; 0 uses every core. Results do not depend on it.
    #[arg(long, default_value_t = 0, value_name = "T")]
    threads: usize,
    /// Ray backend: auto (= bvh, the fastest measured), bvh or embree
    #[arg(long, default_value = "auto", value_name = "NAME", value_parser = parse_backend)]
    backend: BackendKind,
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
    /// Also bake bent normals, the ρ-weighted mean open direction (probe: columns bx,by,bz;
    /// bake: bent-normals.exr or bx,by,bz in vertices.csv/PLY)
    #[arg(long)]
    bent_normals: bool,
    /// Also bake the colour-bleeding obscurance W_r,W_g,W_b: blocked directions weighted by
    /// the diffuse colour of what they hit (probe: columns wr,wg,wb; bake: albedo.exr or
    /// wr,wg,wb in vertices.csv/PLY; with --lights, eq. (5) uses it per channel)
    #[arg(long)]
    albedo: bool,
}

impl ModelArgs {
    fn params(&self) -> Result<(BakeParams, BackendKind)> {
        // The name is checked by clap; whether it needs --tau only now, with --tau known.
        let rho = Rho::parse(&self.rho, self.tau)?;
        let params = BakeParams {
            lmax: self.lmax,
            rho,
            samples: self.samples,
            seed: self.seed,
            sampler: self.sampler,
            threads: self.threads,
            error: self.error,
            min_samples: self.min_samples,
            skip_open: !self.no_skip,
            bent_normals: self.bent_normals,
            albedo: self.albedo,
            ..BakeParams::production()
        };
        params.validate()?;
        Ok((params, self.backend))
    }
}

// Value parsers: clap calls these while parsing, so a bad value is a usage error that names its
// flag; the reason comes from the library's own parser.

fn parse_backend(s: &str) -> std::result::Result<BackendKind, String> {
    BackendKind::parse(s).map_err(|e| match e {
        obscurance::Error::Invalid { reason, .. } => reason,
        e => e.to_string(),
    })
}

fn parse_sampler(s: &str) -> std::result::Result<Sampler, String> {
    Sampler::parse(s).ok_or_else(|| format!("'{s}' is unknown (expected sobol or random)"))
}

/// Trust and limits for reading scenes that come from strangers.
#[derive(Args, Clone)]
struct LoadArgs {
    /// Also trust DIR (repeatable): a scene's external files (glTF buffers, …) must otherwise
    /// lie inside the scene file's own folder
    #[arg(long = "allow-path", value_name = "DIR")]
    allow_path: Vec<PathBuf>,
    /// Refuse, before building, a scene whose estimated peak memory exceeds SIZE (bytes, or
    /// with K, M, G, T) [default: the machine's memory]
    #[arg(long, value_name = "SIZE")]
    max_memory: Option<String>,
}

impl LoadArgs {
    fn options(&self) -> Result<obscurance::scene::LoadOptions> {
        let max_memory = self
            .max_memory
            .as_deref()
            .map(obscurance::scene::parse_size)
            .transpose()
            .map_err(|e| anyhow::anyhow!("--max-memory: {e}"))?;
        Ok(obscurance::scene::LoadOptions {
            allow_paths: self.allow_path.clone(),
            max_memory,
        })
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
    #[command(flatten)]
    load: LoadArgs,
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
    /// No progress. (On a terminal a bar names the phase: loading, building, preparing,
    /// tracing, lighting, writing; otherwise, as in logs, a plain line every
    /// --progress-every seconds: phase, patches done, Mrays/s, time left.)
    #[arg(long, short)]
    quiet: bool,
    /// Seconds between progress lines when stderr is not a terminal
    #[arg(long, default_value_t = 5.0, value_name = "S", value_parser = parse_seconds)]
    progress_every: f64,
    /// Skip lightmap.png and render.png. (Previews follow the AO convention: lightmap.png is
    /// w as its value, 16-bit linear grey with alpha 0 on empty texels, an AO map as is;
    /// render.png shows w times a soft key light, also as its value; the lit previews are
    /// sRGB pictures at the exposure report.json states.)
    #[arg(long)]
    no_preview: bool,
    /// Size of render.png: WxH pixels, or W (height 3/4 of it) [default: 960x720]
    #[arg(long, value_name = "WxH", value_parser = parse_preview_size)]
    preview_size: Option<(u32, u32)>,
    /// Lights (TOML); also writes the lit result I(P) of eq. (5). Intensities are in the
    /// scene's units: a point light of intensity I at distance r (scene units) adds
    /// I·cos α / r² (1/r² falloff; a directional light adds I·cos α). report.json gives the
    /// ambient and direct terms' ranges, and a warning says when the lights add under 1%.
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
    /// Update a previous bake (its OUT_DIR or its obscurance.cache) of this scene before an
    /// edit: re-trace only the patches the changed triangles can reach (same parameters
    /// required); writes the same files as a full bake
    #[arg(long, value_name = "PREV")]
    update: Option<PathBuf>,
    /// Bake only these parts: comma-separated glob patterns (`*`, `?`) on glTF node and mesh
    /// names and OBJ object names; everything else only casts occlusion (traced as instances
    /// of its unique meshes). A pattern that matches nothing is an error [default: everything]
    #[arg(long, value_name = "PATTERNS")]
    targets: Option<String>,
    /// Leave these parts out of the targets (same patterns as --targets); they still occlude
    #[arg(long, value_name = "PATTERNS")]
    exclude: Option<String>,
    #[command(flatten)]
    model: ModelArgs,
    #[command(flatten)]
    load: LoadArgs,
}

/// Run `f` writing into a staging directory beside `out`, and move its outputs into `out` only
/// if it succeeded (`output::outdir`): a failed command leaves `out` as it was.
fn staged(
    out: &std::path::Path,
    f: impl FnOnce(&std::path::Path) -> obscurance::Result<obscurance::output::report::Report>,
) -> obscurance::Result<obscurance::output::report::Report> {
    let stage = obscurance::output::outdir::Staged::begin(out)?;
    let report = f(stage.path())?;
    stage.commit(&report.outputs)?;
    Ok(report)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Probe(a) => probe(a),
        Command::Bake(a) => bake_cmd(a),
        Command::Relight(a) => relight_cmd(a),
        Command::Merge(a) => merge_cmd(a),
        Command::Bench(a) => bench_cmd(a),
        Command::View(a) => view_cmd(a),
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
    let load = a.load.options()?;
    let lights = a.lights.as_deref().map(Lights::load).transpose()?;
    let mesh = Mesh::load_with(&a.scene, &load)?;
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
        let w: Vec<f32> = out.estimates.iter().map(|e| e.w as f32).collect();
        let albedo: Option<Vec<[f32; 3]>> = params
            .albedo
            .then(|| {
                out.extras
                    .as_ref()
                    .map(|x| x.iter().map(|e| e.albedo).collect())
            })
            .flatten();
        let rgb = match &lights {
            Some(l) => Some(
                bake::light_patches_albedo(
                    tracer.as_ref(),
                    &mesh,
                    &points,
                    (&w, albedo.as_deref()),
                    l,
                    &params,
                    control,
                )?
                .0,
            ),
            None => None,
        };
        Ok((out, rgb))
    })?
    else {
        return Ok(ExitCode::from(130));
    };
    let extras = out.extras.as_deref();
    let csv = obscurance::output::probe::csv_with(
        &out.estimates,
        rgb.as_deref(),
        extras.filter(|_| params.bent_normals),
        extras.filter(|_| params.albedo),
    );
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
        preview_size: a.preview_size.unwrap_or(job::RENDER_SIZE),
        backend: kind,
        lights,
        load: a.load.options()?,
        targets: obscurance::scene::Targets {
            include: match &a.targets {
                Some(t) => obscurance::scene::Targets::parse_list("targets", t)?,
                None => Vec::new(),
            },
            exclude: match &a.exclude {
                Some(t) => obscurance::scene::Targets::parse_list("exclude", t)?,
                None => Vec::new(),
            },
        },
    };
    if a.update.is_some() && !opts.targets.is_all() {
        // The update plan compares the receivers' triangles only: an edited occluder would
        // go unseen.
        anyhow::bail!("--update cannot be combined with --targets or --exclude yet: bake in full");
    }
    backend::require(kind)?;
    let (scenes, any_dir) = expand_scenes(&a.scenes, &a.out)?;
    if let Some(spec) = shard {
        let progress = (!a.quiet).then_some(a.progress_every);
        return shard_cmd(
            &scenes,
            any_dir,
            &a.out,
            &opts,
            spec,
            progress,
            a.update.as_deref(),
        );
    }
    if let Some(prev) = &a.update {
        return update_cmd(&scenes, any_dir, &a.out, prev, &opts);
    }
    let batch = any_dir || scenes.len() > 1;
    // Fail on an unwritable OUT_DIR (or one that is a file) before any scene is loaded or
    // traced, without creating it: a failed bake leaves no directory behind.
    obscurance::output::outdir::check(&a.out)?;

    let show_progress = !a.quiet;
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
            let progress = show_progress.then(|| spawn_progress(control.clone(), a.progress_every));
            let result = staged(&out_dir, |dir| job::bake_scene(scene, dir, &opts, control));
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
                if let Some(l) = &r.lighting {
                    eprintln!(
                        "obscurance: lit previews at exposure x{:.4} ({:+.2} stops); direct term up to {:.4e}, ambient term up to {:.4e}",
                        l.preview_exposure,
                        l.preview_exposure_stops,
                        l.direct_term.max.iter().copied().fold(0.0, f64::max),
                        l.ambient_term.max.iter().copied().fold(0.0, f64::max),
                    );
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

/// Progress on stderr fed from the bake's counters: a bar naming the phase on a terminal, else
/// (logs, schedulers) one plain line every `every` seconds. Returns its stop flag and thread.
fn spawn_progress(
    control: std::sync::Arc<Control>,
    every: f64,
) -> (
    std::sync::Arc<std::sync::atomic::AtomicBool>,
    std::thread::JoinHandle<()>,
) {
    use std::io::IsTerminal;
    use std::sync::atomic::{AtomicBool, Ordering};
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let terminal = std::io::stderr().is_terminal();
    let handle = std::thread::spawn(move || {
        let start = std::time::Instant::now();
        let mut rate = Rate::default();
        if !terminal {
            let mut last = start;
            while !s.load(Ordering::Relaxed) {
                std::thread::sleep(std::time::Duration::from_millis(50));
                if last.elapsed().as_secs_f64() >= every {
                    last = std::time::Instant::now();
                    eprintln!("obscurance: {}", rate.line(&control, start));
                }
            }
            return;
        }
        let bar = indicatif::ProgressBar::new(0);
        let counting = indicatif::ProgressStyle::with_template(
            "{prefix:>9} {bar:40} {pos}/{len} patches  {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
        let waiting = indicatif::ProgressStyle::with_template("{prefix:>9} {spinner} {elapsed}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner());
        let mut shown = None;
        while !s.load(Ordering::Relaxed) {
            let phase = control.phase();
            if shown != Some(phase) {
                bar.set_style(if phase.counts_patches() {
                    counting.clone()
                } else {
                    waiting.clone()
                });
                bar.set_prefix(phase.name());
                shown = Some(phase);
            }
            if phase.counts_patches() {
                bar.set_length(control.patches_total.load(Ordering::Relaxed));
                bar.set_position(control.patches_done.load(Ordering::Relaxed));
                let (mrays, left) = rate.update(&control);
                bar.set_message(format!("{mrays:.2} Mrays/s  {left} left"));
            } else {
                bar.tick();
            }
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        bar.finish_and_clear();
    });
    (stop, handle)
}

/// Throughput and time left of the trace, measured from when the trace began.
#[derive(Default)]
struct Rate {
    since: Option<(std::time::Instant, u64, u64)>,
}

impl Rate {
    /// (Mrays/s, time left as h:mm:ss or "?") of the current trace.
    fn update(&mut self, control: &Control) -> (f64, String) {
        use std::sync::atomic::Ordering;
        let done = control.patches_done.load(Ordering::Relaxed);
        let rays = control.rays_done.load(Ordering::Relaxed);
        let total = control.patches_total.load(Ordering::Relaxed);
        let (t0, d0, r0) = *self
            .since
            .get_or_insert((std::time::Instant::now(), done, rays));
        let dt = t0.elapsed().as_secs_f64().max(1e-9);
        let mrays = rays.saturating_sub(r0) as f64 / dt / 1e6;
        let per_s = done.saturating_sub(d0) as f64 / dt;
        let left = if per_s > 0.0 {
            let s = (total.saturating_sub(done) as f64 / per_s).round() as u64;
            format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
        } else {
            "?".into()
        };
        (mrays, left)
    }

    /// One plain progress line for logs.
    fn line(&mut self, control: &Control, start: std::time::Instant) -> String {
        use std::sync::atomic::Ordering;
        let phase = control.phase();
        let elapsed = start.elapsed().as_secs_f64();
        if !phase.counts_patches() {
            return format!("{} ({elapsed:.0} s)", phase.name());
        }
        let done = control.patches_done.load(Ordering::Relaxed);
        let total = control.patches_total.load(Ordering::Relaxed);
        let (mrays, left) = self.update(control);
        format!(
            "{}: {done}/{total} patches ({:.1}%), {mrays:.2} Mrays/s, {left} left ({elapsed:.0} s)",
            phase.name(),
            100.0 * done as f64 / total.max(1) as f64
        )
    }
}

fn relight_cmd(a: RelightArgs) -> Result<ExitCode> {
    let kind = a.backend;
    let lights = Lights::load(&a.lights)?;
    let mut opts = job::BakeOptions::production();
    opts.backend = kind;
    opts.preview = !a.no_preview;
    opts.params.threads = a.threads;
    opts.load = a.load.options()?;
    let Some(r) = cancellable("", |control| {
        staged(&a.out, |dir| {
            job::relight_scene(&a.cache, a.scene.as_deref(), &lights, dir, &opts, control)
        })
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

/// `bake --update PREV`: one scene, re-tracing only what its edit changed.
fn update_cmd(
    scenes: &[PathBuf],
    any_dir: bool,
    out: &std::path::Path,
    prev: &std::path::Path,
    opts: &job::BakeOptions,
) -> Result<ExitCode> {
    if scenes.len() != 1 || any_dir {
        anyhow::bail!("--update bakes one scene file, got {}", scenes.len());
    }
    let scene = &scenes[0];
    let what = format!(" for {}", scene.display());
    let Some(r) = cancellable(&what, |control| {
        staged(out, |dir| {
            job::update_scene(scene, dir, prev, opts, control)
        })
    })?
    else {
        return Ok(ExitCode::from(130));
    };
    for w in &r.warnings {
        eprintln!("warning: {}: {w}", scene.display());
    }
    let u = r.update.clone().unwrap_or_default();
    eprintln!(
        "obscurance: updated {} -> {}: {} patches ({}), {} re-traced, {} reused, {} triangles changed, {} rays ({} saved), {:.2} s",
        scene.display(),
        out.display(),
        r.patches,
        r.mode,
        u.patches_retraced,
        u.patches_reused,
        u.triangles_changed,
        r.rays_traced,
        u.rays_saved,
        r.timings.total
    );
    Ok(ExitCode::SUCCESS)
}

/// `bake --shard`: one scene, one shard; progress as plain lines (schedulers log stderr).
fn shard_cmd(
    scenes: &[PathBuf],
    any_dir: bool,
    out: &std::path::Path,
    opts: &job::BakeOptions,
    spec: shard::ShardSpec,
    progress: Option<f64>,
    prev: Option<&std::path::Path>,
) -> Result<ExitCode> {
    let [scene] = scenes else {
        anyhow::bail!("--shard bakes one scene file, got {}", scenes.len())
    };
    if any_dir {
        anyhow::bail!("--shard bakes one scene file, not a directory");
    }
    let what = format!(" for shard {spec}");
    let Some(m) = cancellable(&what, |control| {
        let progress = progress.map(|every| spawn_progress(control.clone(), every));
        let result = shard::bake_shard_update(scene, out, opts, spec, prev, control);
        if let Some((stop, handle)) = progress {
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
            let _ = handle.join();
        }
        result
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
        backend: a.backend,
        no_preview: a.no_preview,
    };
    let Some(r) = cancellable("", |control| {
        staged(&a.out, |dir| shard::merge(&a.dir, dir, &mopts, control))
    })?
    else {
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

#[cfg(not(embree))]
fn bench_cmd(_a: BenchArgs) -> Result<ExitCode> {
    // Until `bench` has a feature of its own it compares against Embree directly.
    backend::require(BackendKind::Embree)?;
    anyhow::bail!("`obscurance bench` needs the Embree backend in this build")
}

#[cfg(embree)]
fn bench_cmd(a: BenchArgs) -> Result<ExitCode> {
    use obscurance::bench;
    use std::io::IsTerminal;
    if let Some(BenchAction::Compare(c)) = a.action {
        if !(c.threshold.is_finite() && c.threshold >= 0.0) {
            anyhow::bail!("--threshold must be a number >= 0, got {}", c.threshold);
        }
        let old = bench::compare::read(&c.old)?;
        let new = bench::compare::read(&c.new)?;
        let cmp = bench::compare::compare(&old, &new, c.threshold);
        std::io::stdout()
            .lock()
            .write_all(bench::compare::text(&cmp, c.threshold).as_bytes())
            .context("writing to stdout")?;
        return Ok(if cmp.regressed() {
            ExitCode::FAILURE
        } else {
            ExitCode::SUCCESS
        });
    }
    let params = BakeParams {
        lmax: a.lmax,
        rho: Rho::parse(&a.rho, a.tau)?,
        ..BakeParams::production()
    };
    params.validate()?;
    let opts = bench::BenchOptions {
        quick: a.quick,
        out: a.out.clone(),
        triangles: a.triangles,
        paths: a.paths,
        bundled: None,
        shared: a.shared,
        params,
        parts: a
            .only
            .map(|ps| ps.iter().map(|p| bench::Part::parse(p)).collect())
            .transpose()?,
        scenes: a.scenes,
    };
    job::check_output_dir(&a.out)?;
    let start = std::time::Instant::now();
    // A TTY gets one status line rewritten in place; anything else plain lines.
    let bar = std::io::stderr().is_terminal().then(|| {
        let b = indicatif::ProgressBar::new_spinner();
        b.enable_steady_tick(std::time::Duration::from_millis(200));
        b
    });
    let report = bench::run(&opts, &mut |m| {
        let line = format!("bench [{:6.1} s] {m}", start.elapsed().as_secs_f64());
        match &bar {
            Some(b) => b.set_message(line),
            None => eprintln!("{line}"),
        }
    });
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let report = report?;
    let notes = bench::write_outputs(&report, &a.out)?;
    let mut stdout = std::io::stdout().lock();
    stdout
        .write_all(bench::table(&report).as_bytes())
        .context("writing to stdout")?;
    for n in notes {
        eprintln!("note: {n}");
    }
    let stolen = report.cpu_steal_fraction.map_or(String::new(), |f| {
        format!(
            " ({:.1} % of the CPU time stolen by the hypervisor)",
            100.0 * f
        )
    });
    eprintln!(
        "obscurance: bench ({}) in {:.1} s{stolen} -> {} and {}",
        report.mode,
        report.seconds,
        a.out.join("bench.json").display(),
        a.out.join("report.html").display()
    );
    Ok(ExitCode::SUCCESS)
}

/// `--progress-every`: a positive, finite number of seconds.
fn parse_seconds(s: &str) -> Result<f64, String> {
    s.parse::<f64>()
        .ok()
        .filter(|v| v.is_finite() && *v > 0.0)
        .ok_or_else(|| format!("'{s}' is not a positive number of seconds"))
}

/// `--preview-size`: `WxH` or `W` (height 3/4 of W), each 16 to 8192 pixels.
fn parse_preview_size(s: &str) -> Result<(u32, u32), String> {
    let num = |t: &str| {
        t.trim()
            .parse::<u32>()
            .ok()
            .filter(|v| (16..=8192).contains(v))
            .ok_or_else(|| format!("'{t}' is not a size from 16 to 8192 pixels"))
    };
    match s.split_once(['x', 'X']) {
        Some((w, h)) => Ok((num(w)?, num(h)?)),
        None => {
            let w = num(s)?;
            Ok((w, (w * 3 / 4).max(16)))
        }
    }
}

fn view_cmd(a: ViewArgs) -> Result<ExitCode> {
    use obscurance::output::viewer;
    let script = viewer::script(a.viewer_js.as_deref())?;
    let path = viewer::write_page(&a.dir, &script)?;
    eprintln!(
        "obscurance: wrote {} (open it in a browser)",
        path.display()
    );
    if a.serve {
        let html = std::fs::read_to_string(&path).with_context(|| path.display().to_string())?;
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        {
            let s = stop.clone();
            let _ = ctrlc::set_handler(move || s.store(true, std::sync::atomic::Ordering::Relaxed));
        }
        let served = viewer::serve(&html, a.port, a.max_requests, &stop, |addr| {
            eprintln!("obscurance: serving http://{addr}/ (Ctrl-C stops)");
        })?;
        eprintln!("obscurance: served {served} requests");
    }
    Ok(ExitCode::SUCCESS)
}
