//! The update figure: move the small chair of scenes/table-and-chair.obj by 40 cm
//! (along x) with L_max = 50 cm, and compare a full bake of the edited room with an update of
//! the original bake. Rays are deterministic; seconds depend on the machine and its load.
//!
//! `cargo run --release --example update_chair [-- SAMPLES [lightmap]]` (default 64 samples,
//! per-vertex).

use obscurance::job::{BakeOptions, measure_update};
use obscurance::patch::Target;
use std::fmt::Write as _;
use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let samples: u32 = args.get(1).map_or(Ok(64), |s| s.parse())?;
    let lightmap = args.get(2).is_some_and(|s| s == "lightmap");
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/table-and-chair.obj");
    let text = std::fs::read_to_string(&scene)?;
    // Shift every vertex of the object "chair" by +40 cm in x (the file uses global indices,
    // so only its `v` lines change).
    let mut moved = String::with_capacity(text.len());
    let mut obj = "";
    for line in text.lines() {
        if let Some(n) = line.strip_prefix("o ") {
            obj = n;
        }
        match line.strip_prefix("v ") {
            Some(rest) if obj == "chair" => {
                let c: Vec<f64> = rest
                    .split_whitespace()
                    .map(str::parse)
                    .collect::<Result<_, _>>()?;
                writeln!(moved, "v {:.6} {:.6} {:.6}", c[0] + 40.0, c[1], c[2])?;
            }
            _ => {
                moved.push_str(line);
                moved.push('\n');
            }
        }
    }
    let work = std::env::temp_dir().join(format!("obscurance-update-chair-{}", std::process::id()));
    std::fs::create_dir_all(&work)?;
    let after = work.join("table-and-chair-moved.obj");
    std::fs::write(&after, moved)?;
    let mut opts = BakeOptions::preview();
    opts.params.samples = samples;
    opts.params.lmax = Some(50.0);
    opts.preview = false;
    opts.target = if lightmap {
        Target::Lightmap { resolution: 512 }
    } else {
        Target::Vertex
    };
    let m = measure_update(&scene, &after, &work, &opts)?;
    println!(
        "table-and-chair, chair moved 40 cm, L_max 50, {samples} samples, {}: {} patches, {} triangles changed",
        if lightmap {
            "lightmap 512"
        } else {
            "per-vertex"
        },
        m.patches,
        m.triangles_changed
    );
    println!("full bake: {} rays, {:.3} s", m.full_rays, m.full_seconds);
    println!(
        "update:    {} rays ({:.2} % of the full bake's, {:.1}x fewer), {} patches re-traced, {:.3} s ({:.1}x)",
        m.update_rays,
        100.0 * m.update_rays as f64 / m.full_rays.max(1) as f64,
        m.full_rays as f64 / m.update_rays.max(1) as f64,
        m.patches_retraced,
        m.update_seconds,
        m.full_seconds / m.update_seconds.max(1e-9)
    );
    println!("outputs byte-identical (but report.json): {}", m.identical);
    let _ = std::fs::remove_dir_all(&work);
    Ok(())
}
