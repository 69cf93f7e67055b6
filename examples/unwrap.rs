//! Measure the lightmap unwrapper on scene files: charts, pages, utilisation, seconds.
//!
//! `cargo run --release --example unwrap -- PAGE SCENE...` (PAGE: texels per page side).
//! Utilisation is the unwrapper's (chart area / page area) and the bake's (texels the
//! rasteriser covers / page texels, with conservative coverage).

use obscurance::patch::atlas::{Density, generate};
use obscurance::patch::texel_patches;
use obscurance::scene::Mesh;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let page: u32 = args.next().ok_or("usage: unwrap PAGE SCENE...")?.parse()?;
    for scene in args {
        let mesh = Mesh::load(std::path::Path::new(&scene))?;
        let t = std::time::Instant::now();
        let g = generate(&mesh, Density::FillPage { page }, 3)?;
        let secs = t.elapsed().as_secs_f64();
        let (w, h) = (g.info.width, g.info.height * g.info.pages);
        let tp = texel_patches(&g.mesh, g.uv_set, w, h)?;
        println!(
            "{scene}: {} triangles, {} charts, {} page(s) {}x{}, unwrapper utilisation {:.3}, covered {:.3}, overlapping texels {}, {:.3} s",
            mesh.triangle_count(),
            g.info.charts,
            g.info.pages,
            w,
            g.info.height,
            g.info.utilisation,
            tp.patches.len() as f64 / (f64::from(w) * f64::from(h)),
            tp.overlapping_texels,
            secs
        );
    }
    Ok(())
}
