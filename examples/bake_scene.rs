//! Embedding the baker in a server or tool: load a scene, configure, bake, write, and read
//! the numbers back, all through the library (what `obscurance bake` does, step by step).
//!
//! ```sh
//! cargo run --release --example bake_scene -- scenes/cornell-box.obj /tmp/cornell
//! ```

use obscurance::backend::{self, BackendKind};
use obscurance::bake::{self, Control};
use obscurance::baked::Baked;
use obscurance::job::{self, BakeOptions};
use obscurance::patch::{Target, prepare};
use obscurance::scene::Mesh;
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let scene = PathBuf::from(
        args.next()
            .unwrap_or_else(|| "scenes/cornell-box.obj".into()),
    );
    let out = PathBuf::from(args.next().unwrap_or_else(|| "out/example".into()));

    // Configure: start from a preset and change what matters.
    let mut opts = BakeOptions::preview();
    opts.target = Target::Lightmap { resolution: 128 };
    opts.params.samples = 128;
    opts.backend = BackendKind::Auto;

    // Load, build the ray backend, turn the scene into patches.
    let mesh = Mesh::load(&scene)?;
    let tracer = backend::build(opts.backend, &mesh)?;
    let prepared = prepare(&mesh, opts.target, opts.uv_set)?;

    // Trace. `Control` carries progress counters and a cancel flag another thread may set.
    let control = Control::default();
    let traced = bake::trace_patches(
        tracer.as_ref(),
        &mesh,
        &prepared.patches,
        &opts.params,
        &control,
    )?;
    let mean = traced.estimates.iter().map(|e| e.w).sum::<f64>() / traced.estimates.len() as f64;
    println!(
        "{}: {} patches, mean w {mean:.3}, {} rays at {:.1} Mrays/s on {}",
        scene.display(),
        traced.estimates.len(),
        traced.stats.rays_traced,
        traced.stats.mrays_per_s(),
        tracer.describe()
    );

    // Write the same files `obscurance bake` writes.
    job::check_output_dir(&out)?;
    let baked = Baked::new(prepared, traced.estimates, &opts.params, traced.stats);
    let report = job::write_outputs(&mesh, tracer.as_ref(), &baked, None, &opts, &out)?;
    report.write(&out.join("report.json"))?;
    println!("wrote {:?} to {}", report.outputs, out.display());
    Ok(())
}
