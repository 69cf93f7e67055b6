//! A procedural forest through the two-level tracer ([`crate::backend::instanced`]): a ground
//! of ≈10k vertices under 50,000 instances of one ≈20k-triangle tree (≈10⁹ instanced
//! triangles; 5,000 in a quick run), the ground baked alone (the trees only occlude). Reports
//! the build and trace time, the peak RSS of the part, bytes per unique and per instanced
//! triangle, and at a small scale (a patch of the forest both ways) the two-level traversal's
//! cost per ray against one flat BVH over the same triangles.
//!
//! The forest is built in memory (placements, not a file): what is measured is the tracer,
//! not a 50,000-node glTF parser.

use super::*;
use crate::backend::instanced::Instanced;
use crate::scene::Placed;
use glam::{DMat4, DQuat, DVec3};

/// One forest measurement (`bench.json` `forest[]`).
#[derive(Clone, Debug, serde::Serialize)]
pub struct ForestRow {
    pub backend: String,
    /// The tracer's own description (which two-level form, packet width).
    pub tracer: String,
    pub instances: usize,
    pub ground_vertices: usize,
    pub tree_triangles: usize,
    pub unique_triangles: u64,
    pub instanced_triangles: u64,
    pub lmax: f64,
    /// Build of every BLAS, the receivers' tree and the TLAS.
    pub build_seconds: f64,
    /// `bake::trace_patches` over every ground vertex.
    pub trace_seconds: f64,
    pub samples: u32,
    pub rays: u64,
    pub mrays_per_s: f64,
    /// Peak resident memory during the part (VmHWM after resetting it), if readable.
    pub peak_rss_bytes: Option<u64>,
    /// What the tracer holds: for the BVH counted exactly (each BLAS's nodes and triangle
    /// blocks, the meshes' positions and indices, the TLAS); for Embree the resident memory
    /// the build added (an underestimate when the allocator reuses pages freed earlier).
    pub tracer_bytes: Option<u64>,
    /// [`tracer_bytes`](Self::tracer_bytes) over unique and over instanced triangles.
    pub bytes_per_unique_triangle: Option<f64>,
    pub bytes_per_instanced_triangle: Option<f64>,
    /// The small-scale comparison: instances, and rays per second of both on the same rays.
    pub small_instances: usize,
    pub small_two_level_mrays: f64,
    pub small_flat_mrays: f64,
    /// Two-level cost per ray over the flat BVH's (the aim: ≤ 1.5).
    pub small_cost_ratio: f64,
}

/// A tree of ≈`2·rings·segments` triangles: a surface of revolution, trunk then three tiers of
/// crown, base at the origin, 6 units tall.
pub fn tree(rings: usize, segments: usize) -> Mesh {
    let height = 6.0;
    let radius = |z: f64| -> f64 {
        if z < 1.0 {
            0.15
        } else {
            let u = (z - 1.0) / (height - 1.0);
            let tier = (u * 3.0).fract();
            1.6 * (1.0 - u) * (0.55 + 0.45 * (1.0 - tier))
        }
    };
    let mut pos = Vec::with_capacity(rings * segments + 2);
    for r in 0..rings {
        let z = height * r as f64 / rings as f64;
        let rad = radius(z);
        for s in 0..segments {
            let a = std::f64::consts::TAU * s as f64 / segments as f64;
            pos.push(DVec3::new(rad * a.cos(), rad * a.sin(), z));
        }
    }
    let apex = pos.len() as u32;
    pos.push(DVec3::new(0.0, 0.0, height));
    let mut tris = Vec::with_capacity(2 * rings * segments);
    let seg = segments as u32;
    for r in 0..rings as u32 - 1 {
        for s in 0..seg {
            let (a, b) = (r * seg + s, r * seg + (s + 1) % seg);
            let (c, d) = (a + seg, b + seg);
            tris.push([a, b, d]);
            tris.push([a, d, c]);
        }
    }
    let top = (rings as u32 - 1) * seg;
    for s in 0..seg {
        tris.push([top + s, top + (s + 1) % seg, apex]);
    }
    Mesh::from_triangles(pos, tris).expect("the procedural tree is valid")
}

/// A ground of `n × n` cells over [-half, half]², gently rolling (heights ≤ 1.5).
pub fn ground(n: usize, half: f64) -> Mesh {
    let mut pos = Vec::with_capacity((n + 1) * (n + 1));
    for j in 0..=n {
        for i in 0..=n {
            let x = -half + 2.0 * half * i as f64 / n as f64;
            let y = -half + 2.0 * half * j as f64 / n as f64;
            pos.push(DVec3::new(x, y, height(x, y)));
        }
    }
    let w = (n + 1) as u32;
    let mut tris = Vec::with_capacity(2 * n * n);
    for j in 0..n as u32 {
        for i in 0..n as u32 {
            let a = j * w + i;
            tris.push([a, a + 1, a + w + 1]);
            tris.push([a, a + w + 1, a + w]);
        }
    }
    Mesh::from_triangles(pos, tris).expect("the procedural ground is valid")
}

fn height(x: f64, y: f64) -> f64 {
    0.75 * ((x * 0.02).sin() + (y * 0.027).cos())
}

/// `n` trees over [-half, half]², deterministic: position, rotation about z, scale 0.7–1.3.
pub fn placements(tree: &Arc<Mesh>, n: usize, half: f64) -> Vec<Placed> {
    let mut x = 0x2545_f491_4f6c_dd1du64;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..n)
        .map(|_| {
            let (px, py) = ((2.0 * next() - 1.0) * half, (2.0 * next() - 1.0) * half);
            let rot = DQuat::from_rotation_z(next() * std::f64::consts::TAU);
            let s = 0.7 + 0.6 * next();
            Placed {
                mesh: tree.clone(),
                transform: DMat4::from_scale_rotation_translation(
                    DVec3::splat(s),
                    rot,
                    DVec3::new(px, py, height(px, py) - 0.05),
                ),
            }
        })
        .collect()
}

/// Resident memory now (VmRSS) or at its peak (VmHWM), in bytes.
fn status_bytes(key: &str) -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with(key))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Best rays per second (millions) of `closest_batch` over `rays`, in batches of [`BATCH`].
fn mrays(backend: &dyn Backend, rays: &[Ray], t_max: f32, reps: usize) -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        rays.par_chunks(BATCH).for_each(|c| {
            let mut out = [None; BATCH];
            backend.closest_batch(c, t_max, &mut out[..c.len()]);
        });
        best = best.min(t.elapsed().as_secs_f64());
    }
    rays.len() as f64 / best / 1e6
}

/// The forest rows, one per backend this build has.
pub fn forest(opts: &BenchOptions, notes: &mut Vec<String>) -> Result<Vec<ForestRow>> {
    let (instances, small) = if opts.quick {
        (5_000, 40)
    } else {
        (50_000, 200)
    };
    // 100 × 100 cells: 10,201 vertices. Half-width so the density is one tree per ≈20 units².
    let half = (instances as f64 * 20.0).sqrt() / 2.0;
    let lmax = opts.params.lmax.unwrap_or(20.0);
    let samples = if opts.quick { 16 } else { 64 };
    let tree = Arc::new(tree(156, 64));
    let mut rows = Vec::new();
    for kind in be::available() {
        // Peak RSS of this part alone: Linux resets VmHWM when "5" is written to clear_refs.
        let _ = std::fs::write("/proc/self/clear_refs", "5");
        let rss0 = status_bytes("VmRSS:");
        let ground = ground(100, half);
        let occ = placements(&tree, instances, half);
        let t = Instant::now();
        // The kind's own two-level tracer: Embree's instance geometries, the BVH's TLAS.
        let two = crate::backend::instanced::build(kind, &ground, &occ)?;
        let build_seconds = t.elapsed().as_secs_f64();
        let rss1 = status_bytes("VmRSS:");
        let added = match kind {
            // Counted: the same BLASes built again for their sizes (cheap: two meshes).
            BackendKind::Bvh => {
                let mesh_bytes = |m: &Mesh| 12 * m.vertex_count() + 12 * m.triangle_count();
                Some(
                    (Bvh::build(&tree).bytes()
                        + Bvh::build(&ground).bytes()
                        + mesh_bytes(&tree)
                        + mesh_bytes(&ground)
                        + Instanced::build(kind, &ground, &occ)?.tlas_bytes())
                        as u64,
                )
            }
            _ => rss0.zip(rss1).map(|(a, b)| b.saturating_sub(a)),
        };
        let params = BakeParams {
            lmax: Some(lmax),
            samples,
            ..opts.params.clone()
        };
        let patches = vertex_patches(&ground, &vertex_normals(&ground));
        let traced = bake::trace_patches(
            two.as_ref(),
            &ground,
            &patches,
            &params,
            &Control::default(),
        )?;
        let peak = status_bytes("VmHWM:");
        let tracer = two.describe();
        let unique = tree.triangle_count() as u64;
        let inst = unique * instances as u64;
        let unique_all = unique + ground.triangle_count() as u64;
        drop(two);

        // Small scale: the same forest density on a patch, two-level against one flat BVH.
        let sh = (small as f64 * 20.0).sqrt() / 2.0;
        let sground = ground_small(sh);
        let socc = placements(&tree, small, sh);
        let stwo = crate::backend::instanced::build(kind, &sground, &socc)?;
        let flat = flatten(&sground, &socc)?;
        let sflat = be::build(kind, &flat)?;
        let sp = surface_patches(&sground, if opts.quick { 512 } else { 2048 });
        let rays = patch_rays(&sground, &sp, DIRS, Sampler::Sobol, SEED);
        // The same rays in the flat mesh's frame.
        let frays: Vec<Ray> = rays
            .iter()
            .map(|r| Ray {
                origin: flat.to_local(sground.to_file(r.origin)),
                dir: r.dir,
            })
            .collect();
        let reps = opts.reps();
        let two_m = mrays(stwo.as_ref(), &rays, lmax as f32, reps);
        let flat_m = mrays(sflat.as_ref(), &frays, lmax as f32, reps);
        rows.push(ForestRow {
            backend: kind.name().into(),
            tracer,
            instances,
            ground_vertices: ground.vertex_count(),
            tree_triangles: tree.triangle_count(),
            unique_triangles: unique_all,
            instanced_triangles: inst,
            lmax,
            build_seconds,
            trace_seconds: traced.stats.trace_seconds,
            samples,
            rays: traced.stats.rays_traced,
            mrays_per_s: traced.stats.rays_traced as f64 / traced.stats.trace_seconds / 1e6,
            peak_rss_bytes: peak,
            tracer_bytes: added,
            bytes_per_unique_triangle: added.map(|a| a as f64 / unique_all as f64),
            bytes_per_instanced_triangle: added.map(|a| a as f64 / inst.max(1) as f64),
            small_instances: small,
            small_two_level_mrays: two_m,
            small_flat_mrays: flat_m,
            small_cost_ratio: flat_m / two_m,
        });
    }
    if rows.is_empty() {
        notes.push("forest: no backend in this build".into());
    }
    Ok(rows)
}

fn ground_small(half: f64) -> Mesh {
    ground(40, half)
}

/// The ground and every placed tree copied into one mesh (the one-level reference).
fn flatten(ground: &Mesh, occ: &[Placed]) -> Result<Mesh> {
    let mut pos: Vec<DVec3> = ground
        .positions()
        .iter()
        .map(|p| ground.to_file(Vec3::from_array(*p)))
        .collect();
    let mut tris: Vec<[u32; 3]> = ground.indices().to_vec();
    for pl in occ {
        let base = pos.len() as u32;
        let m = &pl.mesh;
        pos.extend(m.positions().iter().map(|p| {
            pl.transform
                .transform_point3(m.to_file(Vec3::from_array(*p)))
        }));
        tris.extend(m.indices().iter().map(|t| t.map(|i| i + base)));
    }
    Mesh::from_triangles(pos, tris)
}
