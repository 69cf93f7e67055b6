//! Ray kernels on identical rays: the BVH against Embree at every packet width (and Embree's
//! build options), closest hit with `t_max = L_max` and occlusion. One thread, so the ratios
//! are the kernels', not the scheduler's.
//!
//! Rays: 256 surface points of the chair mesh (triangle centroids, face normals, offset as the
//! bake offsets them), 64 cosine-distributed directions each (Owen-scrambled Sobol, fixed
//! seed), traced per point in batches of 64 as the bake does. Throughput is in rays
//! ("elements"/s, so criterion's Melem/s reads as Mrays/s).
//!
//! Compiles and runs without Embree too (then only the BVH is measured).
//!
//! `cargo bench --bench kernels -- --warm-up-time 1 --measurement-time 3`

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
#[cfg(embree)]
use obscurance::backend::embree::{BuildQuality, EmbreeBackend, EmbreeOptions};
use obscurance::backend::{Backend, Hit, Ray, bvh::Bvh, offset_origin};
use obscurance::bake::DEFAULT_LMAX_FRACTION;
use obscurance::sampling::{Frame, Sampler};
use obscurance::scene::Mesh;
use std::hint::black_box;
use std::path::PathBuf;

const POINTS: usize = 256;
const DIRS: u32 = 64;
const BATCH: usize = 64;
const SEED: u64 = 1;

/// The chair: beside the repository in CI (`../shared`), else the development machine's copy.
fn chair() -> Mesh {
    let rel = "scenes/table-and-chair/chair/chair.obj";
    let beside = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared")).join(rel);
    let path = if beside.exists() {
        beside
    } else {
        PathBuf::from("/work/shared").join(rel)
    };
    Mesh::load(&path).unwrap_or_else(|e| panic!("the kernels bench needs the chair mesh: {e}"))
}

fn rays(mesh: &Mesh) -> Vec<Ray> {
    let nt = mesh.triangle_count();
    let mut rays = Vec::with_capacity(POINTS * DIRS as usize);
    for p in 0..POINTS {
        let t = p * nt / POINTS;
        let [a, b, c] = mesh.triangle(t);
        let n = (b - a).cross(c - a).normalize();
        let frame = Frame::new(n);
        let origin = offset_origin((a + b + c) / 3.0, n, mesh.radius());
        for i in 0..DIRS {
            rays.push(Ray {
                origin,
                dir: frame.to_world(Sampler::Sobol.local_direction(p as u64, i, SEED)),
            });
        }
    }
    rays
}

/// Every backend to compare: the BVH, then Embree at each forced width and on auto.
fn backends(mesh: &Mesh) -> Vec<(String, Box<dyn Backend>)> {
    let mut v: Vec<(String, Box<dyn Backend>)> = vec![("bvh".into(), Box::new(Bvh::build(mesh)))];
    embree_backends(mesh, &mut v);
    v
}

#[cfg(not(embree))]
fn embree_backends(_mesh: &Mesh, _v: &mut [(String, Box<dyn Backend>)]) {
    eprintln!("kernels: this build has no Embree; measuring the BVH only");
}

/// Embree at each forced width and on auto.
#[cfg(embree)]
fn embree_backends(mesh: &Mesh, v: &mut Vec<(String, Box<dyn Backend>)>) {
    for width in [Some(1), Some(4), Some(8), Some(16), None] {
        let opts = EmbreeOptions {
            packet_width: width,
            ..EmbreeOptions::default()
        };
        match EmbreeBackend::with_options(mesh, &opts) {
            Ok(e) => {
                let name = match width {
                    Some(w) => format!("embree-w{w}"),
                    None => format!("embree-auto-w{}", e.packet_width()),
                };
                v.push((name, Box::new(e)));
            }
            Err(e) => eprintln!("kernels: skipping Embree width {width:?}: {e}"),
        }
    }
}

fn closest_all(b: &dyn Backend, rays: &[Ray], lmax: f32, out: &mut [Option<Hit>]) {
    for (r, o) in rays.chunks(BATCH).zip(out.chunks_mut(BATCH)) {
        b.closest_batch(r, lmax, o);
    }
}

fn occluded_all(b: &dyn Backend, rays: &[Ray], lmax: f32, out: &mut [bool]) {
    for (r, o) in rays.chunks(BATCH).zip(out.chunks_mut(BATCH)) {
        b.occluded_batch(r, lmax, o);
    }
}

fn kernels(c: &mut Criterion) {
    let mesh = chair();
    let rays = rays(&mesh);
    let lmax = (DEFAULT_LMAX_FRACTION * mesh.diagonal()) as f32;
    let all = backends(&mesh);
    let mut hits = vec![None; rays.len()];
    let mut occ = vec![false; rays.len()];
    closest_all(all[0].1.as_ref(), &rays, lmax, &mut hits);
    let n_hit = hits.iter().filter(|h| h.is_some()).count();
    eprintln!(
        "kernels: chair, {} triangles, {} rays, L_max {lmax}, {:.1}% hit before L_max",
        mesh.triangle_count(),
        rays.len(),
        100.0 * n_hit as f64 / rays.len() as f64
    );

    let mut g = c.benchmark_group("closest");
    g.throughput(Throughput::Elements(rays.len() as u64));
    for (name, b) in &all {
        g.bench_function(BenchmarkId::from_parameter(name), |bench| {
            bench.iter(|| closest_all(b.as_ref(), black_box(&rays), lmax, &mut hits))
        });
    }
    g.finish();

    let mut g = c.benchmark_group("occluded");
    g.throughput(Throughput::Elements(rays.len() as u64));
    for (name, b) in &all {
        g.bench_function(BenchmarkId::from_parameter(name), |bench| {
            bench.iter(|| occluded_all(b.as_ref(), black_box(&rays), lmax, &mut occ))
        });
    }
    g.finish();

    embree_options(c, &mesh, &rays, lmax, &mut hits);

    let mut g = c.benchmark_group("build");
    g.throughput(Throughput::Elements(mesh.triangle_count() as u64));
    g.bench_function("bvh", |bench| bench.iter(|| Bvh::build(black_box(&mesh))));
    #[cfg(embree)]
    embree_builds(&mut g, &mesh);
    g.finish();
}

#[cfg(not(embree))]
fn embree_options(
    _c: &mut Criterion,
    _mesh: &Mesh,
    _rays: &[Ray],
    _lmax: f32,
    _hits: &mut [Option<Hit>],
) {
}

#[cfg(embree)]
fn embree_options(
    c: &mut Criterion,
    mesh: &Mesh,
    rays: &[Ray],
    lmax: f32,
    hits: &mut [Option<Hit>],
) {
    // The build options behind `EmbreeOptions::default()`: trace speed per quality and
    // robustness (at the automatic width), and what each build costs.
    let mut g = c.benchmark_group("embree-options-closest");
    g.throughput(Throughput::Elements(rays.len() as u64));
    for quality in [BuildQuality::Low, BuildQuality::Medium, BuildQuality::High] {
        for robust in [false, true] {
            let opts = EmbreeOptions {
                quality,
                robust,
                packet_width: None,
                ..EmbreeOptions::default()
            };
            let Ok(e) = EmbreeBackend::with_options(mesh, &opts) else {
                continue;
            };
            let name = format!("{quality:?}{}", if robust { "-robust" } else { "" });
            g.bench_function(BenchmarkId::from_parameter(name), |bench| {
                bench.iter(|| closest_all(&e, black_box(rays), lmax, hits))
            });
        }
    }
    g.finish();
}

/// Embree's build cost per quality.
#[cfg(embree)]
fn embree_builds(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    mesh: &Mesh,
) {
    for quality in [BuildQuality::Low, BuildQuality::Medium, BuildQuality::High] {
        let opts = EmbreeOptions {
            quality,
            ..EmbreeOptions::default()
        };
        g.bench_function(
            BenchmarkId::new("embree", format!("{quality:?}")),
            |bench| {
                bench.iter(|| {
                    EmbreeBackend::with_options(black_box(mesh), &opts).map(|e| e.packet_width())
                })
            },
        );
    }
}

/// plotters is built with `ab_glyph` (for `obscurance bench`): criterion's plots need its font
/// registered, else they are skipped.
fn config() -> Criterion {
    #[cfg(embree)]
    let font = obscurance::bench::plot::font_ready();
    #[cfg(not(embree))]
    let font = false;
    if font {
        Criterion::default()
    } else {
        Criterion::default().without_plots()
    }
}

criterion_group! {
    name = benches;
    config = config();
    targets = kernels
}
criterion_main!(benches);
