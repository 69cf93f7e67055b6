//! BVH benchmark: build time per preset and Mrays/s on obscurance rays (origins on surface
//! points, 64 cosine-distributed Sobol rays per origin, t_max = 0.1 × scene diagonal), the old
//! binary BVH against the 8-wide one in the same run, on one thread. See benches/README.md.
//!
//! cargo bench --bench bvh -- --warm-up-time 1 --measurement-time 3
//!
//! Times are CPU time of the process (on Linux), not wall time: the machine is shared, and
//! time spent descheduled would otherwise land in whichever variant was running.

use criterion::measurement::{Measurement, ValueFormatter, WallTime};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use glam::{DVec3, Vec3};
use obscurance::backend::bvh::{BinaryBvh, BuildPreset, Bvh, Simd};
use obscurance::backend::{Backend, Hit, Ray, offset_origin};
use obscurance::patch::morton;
use obscurance::sampling::{Frame, Sampler, hash3};
use obscurance::scene::Mesh;
use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

/// CPU time consumed by this process (all threads), where the OS offers it; else wall time.
struct CpuTime(WallTime);

#[cfg(target_os = "linux")]
fn process_cpu_time() -> Duration {
    #[repr(C)]
    struct Timespec {
        tv_sec: i64,
        tv_nsec: i64,
    }
    unsafe extern "C" {
        fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
    }
    const CLOCK_PROCESS_CPUTIME_ID: i32 = 2;
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec (two longs on 64-bit Linux) to a valid pointer.
    let rc = unsafe { clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_PROCESS_CPUTIME_ID) failed");
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

impl Measurement for CpuTime {
    type Intermediate = (Duration, std::time::Instant);
    type Value = Duration;
    fn start(&self) -> Self::Intermediate {
        #[cfg(target_os = "linux")]
        return (process_cpu_time(), std::time::Instant::now());
        #[cfg(not(target_os = "linux"))]
        return (Duration::ZERO, std::time::Instant::now());
    }
    fn end(&self, i: Self::Intermediate) -> Duration {
        #[cfg(target_os = "linux")]
        return process_cpu_time().saturating_sub(i.0);
        #[cfg(not(target_os = "linux"))]
        return i.1.elapsed();
    }
    fn add(&self, a: &Duration, b: &Duration) -> Duration {
        *a + *b
    }
    fn zero(&self) -> Duration {
        Duration::ZERO
    }
    fn to_f64(&self, v: &Duration) -> f64 {
        v.as_nanos() as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        self.0.formatter()
    }
}

const RAYS_PER_ORIGIN: usize = 64;
const ORIGINS: usize = 2048;
const SCENES: &str = "/work/shared/scenes/table-and-chair";

/// A 1M-triangle height field with ridges and pits at several scales.
fn terrain() -> Mesh {
    let n = 708u32; // 2 · 708² ≈ 1.0M triangles
    let mut pos = Vec::with_capacity(((n + 1) * (n + 1)) as usize);
    for j in 0..=n {
        for i in 0..=n {
            let (x, y) = (f64::from(i) / f64::from(n), f64::from(j) / f64::from(n));
            let h = 0.08 * (x * 9.0).sin() * (y * 7.0).cos()
                + 0.03 * (x * 41.0 + 1.0).sin() * (y * 37.0).sin()
                + 0.01 * ((x * 160.0).sin() + (y * 170.0).cos())
                + 0.004 * (hash3(u64::from(i), u64::from(j), 9) >> 40) as f64 / (1u64 << 24) as f64;
            pos.push(DVec3::new(x, y, h));
        }
    }
    let at = |i: u32, j: u32| j * (n + 1) + i;
    let mut tris = Vec::with_capacity((2 * n * n) as usize);
    for j in 0..n {
        for i in 0..n {
            tris.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
            tris.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
        }
    }
    Mesh::from_triangles(pos, tris).expect("terrain is a valid mesh")
}

/// The scenes to run: all, or those named in `BVH_SCENES` (comma-separated).
fn scenes() -> Vec<(String, Mesh)> {
    let only = std::env::var("BVH_SCENES").ok();
    let wanted = |n: &str| only.as_deref().is_none_or(|o| o.split(',').any(|w| w == n));
    let mut v = Vec::new();
    for name in ["chair", "oakChair"].into_iter().filter(|n| wanted(n)) {
        let path = Path::new(SCENES).join(name).join(format!("{name}.obj"));
        match Mesh::load(&path) {
            Ok(m) => v.push((name.to_string(), m)),
            Err(e) => eprintln!("skipping {name}: {e}"),
        }
    }
    if wanted("terrain1M") {
        v.push(("terrain1M".to_string(), terrain()));
    }
    v
}

/// ORIGINS surface points × 64 cosine-distributed directions, grouped by origin, origins in
/// Morton order as the bake visits its patches.
fn ao_rays(mesh: &Mesh) -> Vec<Ray> {
    let n = mesh.triangle_count() as u64;
    let mut origins: Vec<(u32, u64, Vec3, Vec3)> = (0..ORIGINS as u64)
        .map(|o| {
            let h = hash3(o, 77, 5);
            let [a, b, c] = mesh.triangle((h % n) as usize);
            let (mut u, mut v) = (
                (h >> 20 & 0xffff) as f32 / 65536.0,
                (h >> 40 & 0xffff) as f32 / 65536.0,
            );
            if u + v > 1.0 {
                (u, v) = (1.0 - u, 1.0 - v);
            }
            let p = a + (b - a) * u + (c - a) * v;
            let nrm = (b - a).cross(c - a).normalize();
            (morton(p, mesh.bounds_min, mesh.bounds_max), o, p, nrm)
        })
        .collect();
    origins.sort_unstable_by_key(|&(m, o, _, _)| (m, o));
    let mut rays = Vec::with_capacity(ORIGINS * RAYS_PER_ORIGIN);
    for (_, o, p, nrm) in origins {
        let frame = Frame::new(nrm);
        let origin = offset_origin(p, nrm, mesh.radius());
        for i in 0..RAYS_PER_ORIGIN as u32 {
            let dir = frame.to_world(Sampler::Sobol.local_direction(o, i, 1));
            rays.push(Ray { origin, dir });
        }
    }
    rays
}

fn closest_all(b: &dyn Backend, rays: &[Ray], t_max: f32, batch: bool) -> usize {
    let mut out = [None::<Hit>; RAYS_PER_ORIGIN];
    let mut hits = 0;
    for chunk in rays.chunks(RAYS_PER_ORIGIN) {
        if batch {
            b.closest_batch(chunk, t_max, &mut out[..chunk.len()]);
        } else {
            for (o, r) in out.iter_mut().zip(chunk) {
                *o = b.closest(r, t_max);
            }
        }
        hits += out[..chunk.len()].iter().filter(|h| h.is_some()).count();
    }
    hits
}

fn occluded_all(b: &dyn Backend, rays: &[Ray], t_max: f32, batch: bool) -> usize {
    let mut out = [false; RAYS_PER_ORIGIN];
    let mut hits = 0;
    for chunk in rays.chunks(RAYS_PER_ORIGIN) {
        if batch {
            b.occluded_batch(chunk, t_max, &mut out[..chunk.len()]);
        } else {
            for (o, r) in out.iter_mut().zip(chunk) {
                *o = b.occluded(r, t_max);
            }
        }
        hits += out[..chunk.len()].iter().filter(|&&h| h).count();
    }
    hits
}

/// Per-ray agreement of `b` with the binary BVH (printed, not timed).
fn agreement(name: &str, what: &str, bin: &BinaryBvh, b: &dyn Backend, rays: &[Ray], t_max: f32) {
    let (mut hit_miss, mut t_off) = (0, 0);
    let mut out = vec![None; RAYS_PER_ORIGIN];
    for chunk in rays.chunks(RAYS_PER_ORIGIN) {
        b.closest_batch(chunk, t_max, &mut out[..chunk.len()]);
        for (r, h) in chunk.iter().zip(&out) {
            match (bin.closest(r, t_max), h) {
                (None, None) => {}
                (Some(x), Some(y)) if (x.t - y.t).abs() <= 1e-5 * x.t => {}
                (Some(_), Some(_)) => t_off += 1,
                _ => hit_miss += 1,
            }
        }
    }
    eprintln!(
        "{name} {what}: {} rays, {hit_miss} hit/miss and {t_off} distance disagreements with the binary BVH",
        rays.len()
    );
}

fn bench(c: &mut Criterion<CpuTime>) {
    // One thread for everything, the build included.
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global();
    for (name, mesh) in scenes() {
        let tris = mesh.triangle_count();
        let t_max = (0.1 * mesh.diagonal()) as f32;
        let rays = ao_rays(&mesh);

        let mut g = c.benchmark_group(format!("build/{name}"));
        g.sample_size(10);
        g.throughput(Throughput::Elements(tris as u64));
        g.bench_function("binary", |b| b.iter(|| black_box(BinaryBvh::build(&mesh))));
        for p in [
            BuildPreset::Fast,
            BuildPreset::Balanced,
            BuildPreset::Quality,
        ] {
            g.bench_function(BenchmarkId::new("wide", format!("{p:?}")), |b| {
                b.iter(|| black_box(Bvh::build_with(&mesh, p)))
            });
        }
        g.finish();

        let bin = BinaryBvh::build(&mesh);
        eprintln!(
            "{name}: {tris} triangles, binary {:.1} B/tri",
            bin.bytes() as f64 / tris as f64
        );
        let mut wide: Vec<(String, Bvh)> = Vec::new();
        for p in [
            BuildPreset::Fast,
            BuildPreset::Balanced,
            BuildPreset::Quality,
        ] {
            let b = Bvh::build_with(&mesh, p);
            eprintln!("{name}: {}", b.describe());
            agreement(&name, &format!("{p:?}"), &bin, &b, &rays, t_max);
            wide.push((format!("{p:?}"), b));
        }
        let mut scalar = Bvh::build(&mesh);
        let scalar_simd = scalar.set_simd(Simd::Scalar);
        let mut avx2 = Bvh::build(&mesh);
        let avx2_simd = avx2.set_simd(Simd::Avx2);

        let mut g = c.benchmark_group(format!("trace/{name}"));
        g.throughput(Throughput::Elements(rays.len() as u64));
        g.bench_function("closest/binary", |b| {
            b.iter(|| closest_all(&bin, &rays, t_max, false))
        });
        g.bench_function(format!("closest/wide-{scalar_simd:?}"), |b| {
            b.iter(|| closest_all(&scalar, &rays, t_max, false))
        });
        for (p, w) in &wide {
            g.bench_function(format!("closest/wide-{p}"), |b| {
                b.iter(|| closest_all(w, &rays, t_max, false))
            });
        }
        let (_, def) = &wide[1];
        g.bench_function("closest/wide-Balanced-batch", |b| {
            b.iter(|| closest_all(def, &rays, t_max, true))
        });
        g.bench_function(format!("closest/wide-Balanced-batch-{avx2_simd:?}"), |b| {
            b.iter(|| closest_all(&avx2, &rays, t_max, true))
        });
        g.bench_function(format!("closest/wide-Balanced-{avx2_simd:?}"), |b| {
            b.iter(|| closest_all(&avx2, &rays, t_max, false))
        });
        g.bench_function(
            format!("closest/wide-Balanced-batch-{scalar_simd:?}"),
            |b| b.iter(|| closest_all(&scalar, &rays, t_max, true)),
        );
        g.bench_function("occluded/binary", |b| {
            b.iter(|| occluded_all(&bin, &rays, t_max, false))
        });
        g.bench_function(format!("occluded/wide-{scalar_simd:?}"), |b| {
            b.iter(|| occluded_all(&scalar, &rays, t_max, false))
        });
        for (p, w) in &wide {
            g.bench_function(format!("occluded/wide-{p}"), |b| {
                b.iter(|| occluded_all(w, &rays, t_max, false))
            });
        }
        g.bench_function("occluded/wide-Balanced-batch", |b| {
            b.iter(|| occluded_all(def, &rays, t_max, true))
        });
        g.bench_function(format!("occluded/wide-Balanced-batch-{avx2_simd:?}"), |b| {
            b.iter(|| occluded_all(&avx2, &rays, t_max, true))
        });
        g.finish();
        let hit = occluded_all(def, &rays, t_max, false);
        eprintln!(
            "{name}: {:.1}% of rays hit before t_max",
            100.0 * hit as f64 / rays.len() as f64
        );
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().with_measurement(CpuTime(WallTime));
    targets = bench
}
criterion_main!(benches);
