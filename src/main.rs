//! The `obscurance` command line: parses, calls the library, prints. Everything it does is
//! reachable through the library too.

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use obscurance::backend::{self, BackendKind};
use obscurance::bake::{self, BakeParams, Control, DEFAULT_LMAX_FRACTION};
use obscurance::model::Rho;
use obscurance::patch::read_points_csv;
use obscurance::sampling::Sampler;
use obscurance::scene::Mesh;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "obscurance", version, about = "Bakes ambient obscurances (Zhukov, Iones, Kronin 1998) on the CPU")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Evaluate w at given surface points; CSV on stdout, one row per point, in input order.
    Probe(ProbeArgs),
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
    /// Ray backend: auto (Embree when built with it, else bvh), bvh or embree
    #[arg(long, default_value = "auto", value_name = "NAME")]
    backend: String,
}

impl ModelArgs {
    fn params(&self) -> Result<(BakeParams, BackendKind)> {
        let rho = Rho::parse(&self.rho, self.tau)?;
        let sampler = Sampler::parse(&self.sampler)
            .with_context(|| format!("unknown sampler '{}' (expected sobol or random)", self.sampler))?;
        let params = BakeParams {
            lmax: self.lmax,
            rho,
            samples: self.samples,
            seed: self.seed,
            sampler,
            threads: self.threads,
            ..BakeParams::production()
        };
        params.validate()?;
        Ok((params, BackendKind::parse(&self.backend)?))
    }
}

#[derive(Args)]
struct ProbeArgs {
    /// Scene file (.obj, .gltf or .glb)
    scene: PathBuf,
    /// CSV of points with header x,y,z,nx,ny,nz (scene coordinates; the normal points outward)
    #[arg(long, value_name = "POINTS.csv")]
    points: PathBuf,
    #[command(flatten)]
    model: ModelArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Probe(a) => probe(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn probe(a: ProbeArgs) -> Result<ExitCode> {
    // Options first: a bad option must fail before any work.
    let (params, kind) = a.model.params()?;
    let mesh = Mesh::load(&a.scene)?;
    let points = read_points_csv(&a.points, &mesh)?;
    let tracer = backend::build(kind, &mesh)?;
    let lmax = params.lmax_for(&mesh);
    eprintln!(
        "obscurance: backend {}; {} triangles ({} degenerate dropped); L_max {lmax}{}; rho {}; {} samples",
        tracer.describe(),
        mesh.triangle_count(),
        mesh.stats.degenerate_dropped,
        if params.lmax.is_none() { format!(" (default: {DEFAULT_LMAX_FRACTION} x diagonal)") } else { String::new() },
        params.rho.name(),
        params.samples,
    );
    let out = bake::trace_patches(tracer.as_ref(), &mesh, &points, &params, &Control::default())?;
    // Build the whole CSV before printing so an error never leaves partial output on stdout.
    let mut csv = String::with_capacity(32 * points.len() + 32);
    csv.push_str("index,w,w_stderr,samples\n");
    for (i, e) in out.estimates.iter().enumerate() {
        csv.push_str(&format!("{i},{},{},{}\n", e.w, e.stderr, e.samples));
    }
    let mut stdout = std::io::stdout().lock();
    stdout.write_all(csv.as_bytes()).context("writing to stdout")?;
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
