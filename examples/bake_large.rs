//! The large-scene check: generate the benchmark's procedural scene at any size (10 million
//! triangles by default), build one backend over it, bake one value per vertex, and report the
//! time of each step and the process's peak resident memory (`VmHWM`). One backend per run, so
//! the peak belongs to that backend alone.
//!
//! ```sh
//! cargo run --release --example bake_large -- --backend bvh              # 10M triangles
//! cargo run --release --example bake_large -- --backend embree --triangles 2000000 --samples 32
//! ```
//!
//! Prints one `key=value` line per step and a final summary line; nothing is written to disk.

use obscurance::backend::{self, BackendKind};
use obscurance::bake::{self, BakeParams, Control};
use obscurance::patch::{Target, prepare};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut triangles = 10_000_000usize;
    let mut samples = 64u32;
    let mut kind = BackendKind::Auto;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or(format!("{a} needs a value"));
        match a.as_str() {
            "--triangles" => triangles = value()?.parse()?,
            "--samples" => samples = value()?.parse()?,
            "--backend" => kind = BackendKind::parse(&value()?)?,
            _ => {
                return Err(format!(
                    "unknown argument {a} (--triangles N, --samples N, --backend bvh|embree)"
                )
                .into());
            }
        }
    }
    let start = Instant::now();
    let t = Instant::now();
    let mesh = obscurance::bench::procedural_scene(triangles)?;
    println!(
        "scene triangles={} vertices={} seconds={:.2} rss_gb={:.2}",
        mesh.triangle_count(),
        mesh.vertex_count(),
        t.elapsed().as_secs_f64(),
        rss_gb("VmRSS")
    );
    let t = Instant::now();
    let tracer = backend::build(kind, &mesh)?;
    println!(
        "build backend={} seconds={:.2} rss_gb={:.2} ({})",
        tracer.name(),
        t.elapsed().as_secs_f64(),
        rss_gb("VmRSS"),
        tracer.describe()
    );
    let t = Instant::now();
    let prepared = prepare(&mesh, Target::Vertex, None)?;
    println!(
        "patches count={} seconds={:.2} rss_gb={:.2}",
        prepared.patches.len(),
        t.elapsed().as_secs_f64(),
        rss_gb("VmRSS")
    );
    let params = BakeParams {
        samples,
        ..BakeParams::production()
    };
    let traced = bake::trace_patches(
        tracer.as_ref(),
        &mesh,
        &prepared.patches,
        &params,
        &Control::default(),
    )?;
    let s = &traced.stats;
    let mean =
        traced.estimates.iter().map(|e| e.w).sum::<f64>() / traced.estimates.len().max(1) as f64;
    println!(
        "trace rays={} skipped_open_patches={} seconds={:.2} mrays_per_s={:.2} mean_w={mean:.4}",
        s.rays_traced,
        s.patches_skipped_open,
        s.trace_seconds,
        s.mrays_per_s(),
    );
    println!(
        "summary backend={} triangles={} samples={samples} threads={} total_seconds={:.1} peak_rss_gb={:.2}",
        tracer.name(),
        mesh.triangle_count(),
        rayon::current_num_threads(),
        start.elapsed().as_secs_f64(),
        rss_gb("VmHWM")
    );
    Ok(())
}

/// A `/proc/self/status` memory line in GB (0 where unavailable).
fn rss_gb(key: &str) -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix(key)?.strip_prefix(':'))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1e6)
}
