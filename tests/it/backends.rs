//! Backends agree with each other on real meshes: Embree (every packet width) against the BVH
//! on identical rays, the bake's w through either, and Embree's resource safety.
//!
//! The Embree tests are compiled only in a build with Embree (`cfg(embree)`); a build without
//! it checks instead that asking for it is a clear error (CI always has Embree).

// In a build without Embree the parity helpers have no caller.
#![cfg_attr(not(embree), allow(dead_code, unused_imports))]

use crate::common;
#[cfg(embree)]
use crate::common::scene_path;
use glam::Vec3;
use obscurance::Error;
use obscurance::backend::embree::{self, EmbreeBackend, EmbreeOptions};
use obscurance::backend::{self, Backend, Hit, Ray, bvh::Bvh, offset_origin};
use obscurance::bake::{BakeParams, Control, DEFAULT_LMAX_FRACTION, trace_patches};
use obscurance::model::Rho;
use obscurance::patch::Patch;
use obscurance::sampling::{Frame, Sampler, hash3};
use obscurance::scene::Mesh;
use std::path::PathBuf;

fn load(rel: &str) -> Mesh {
    let p = scene_path(rel);
    Mesh::load(&p).unwrap_or_else(|e| panic!("loading {}: {e}", p.display()))
}

/// In a build without Embree, asking for it is an error that says how to get it.
#[cfg(not(embree))]
#[test]
fn asking_for_embree_without_it_says_how_to_get_it() {
    let mesh = load("teapot/teapot.obj");
    for r in [
        backend::require(backend::BackendKind::Embree).map(|_| ()),
        backend::build(backend::BackendKind::Embree, &mesh).map(|_| ()),
    ] {
        match r {
            Err(Error::Unavailable {
                backend,
                how_to_get,
            }) => {
                assert_eq!(backend, "embree");
                assert!(how_to_get.contains("libembree-dev"), "{how_to_get}");
            }
            Err(e) => panic!("expected Error::Unavailable, got {e}"),
            Ok(()) => panic!("a build without Embree built an Embree backend"),
        }
    }
    assert_eq!(backend::available(), vec![backend::BackendKind::Bvh]);
}

fn unit(h: u64) -> f32 {
    (h >> 40) as f32 / (1u64 << 24) as f32
}

fn face_normal(mesh: &Mesh, t: usize) -> Vec3 {
    let [a, b, c] = mesh.triangle(t);
    (b - a).cross(c - a).normalize()
}

/// `n` reproducible rays: half leave random surface points (offset as the bake offsets them)
/// into their cosine-weighted hemisphere, half start anywhere in the bounding box in any
/// direction. A quarter get non-unit directions, to check that t is in units of `dir`.
fn parity_rays(mesh: &Mesh, n: usize, seed: u64) -> Vec<Ray> {
    let nt = mesh.triangle_count() as u64;
    (0..n as u64)
        .map(|i| {
            let h = |k: u64| hash3(i, k, seed);
            let mut ray = if i % 2 == 0 {
                let t = (h(0) % nt) as usize;
                let [a, b, c] = mesh.triangle(t);
                let (mut u, mut v) = (unit(h(1)), unit(h(2)));
                if u + v > 1.0 {
                    (u, v) = (1.0 - u, 1.0 - v);
                }
                let p = a + (b - a) * u + (c - a) * v;
                let nrm = face_normal(mesh, t);
                let dir = Frame::new(nrm).to_world(Sampler::Random.local_direction(i, 0, seed));
                Ray {
                    origin: offset_origin(p, nrm, mesh.radius()),
                    dir,
                }
            } else {
                let lo = mesh.bounds_min;
                let ext = mesh.bounds_max - lo;
                let origin = lo + ext * Vec3::new(unit(h(3)), unit(h(4)), unit(h(5)));
                let z = 1.0 - 2.0 * unit(h(6));
                let phi = std::f32::consts::TAU * unit(h(7));
                let r = (1.0 - z * z).max(0.0).sqrt();
                Ray {
                    origin,
                    dir: Vec3::new(r * phi.cos(), r * phi.sin(), z),
                }
            };
            if i % 4 == 1 {
                ray.dir *= 0.5 + 1.5 * unit(h(8));
            }
            ray
        })
        .collect()
}

/// Why two answers may differ without either being wrong.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Excuse {
    /// The hit lies within 1e-4·L_max of L_max: which side of the cap it falls on is rounding.
    NearLmax,
    /// The hit lies on a triangle edge (a barycentric coordinate below 1e-4): two watertight
    /// tests may still give the edge to different triangles, or to none.
    OnEdge,
}

const REL: f32 = 1e-4;

/// Whether two hit distances along `ray` are the same answer: 1e-4 relative, or, for hits so
/// close that f32 coordinates cannot resolve that, within 8 ulps of the scene's coordinates
/// (2^-20 of its radius, the margin `offset_origin` uses), converted to units of `dir`.
fn same_t(mesh: &Mesh, ray: &Ray, a: f32, b: f32) -> bool {
    let floor = mesh.radius() / 1_048_576.0 / ray.dir.length();
    (a - b).abs() <= (REL * a.max(b)).max(floor)
}

fn excuse(mesh: &Mesh, ray: &Ray, hit: Hit, t_max: f32) -> Option<Excuse> {
    if (t_max - hit.t).abs() <= REL * t_max {
        return Some(Excuse::NearLmax);
    }
    let p = ray.origin + ray.dir * hit.t;
    let [a, b, c] = mesh.triangle(hit.prim as usize);
    let (e1, e2, ep) = (b - a, c - a, p - a);
    let (d11, d12, d22) = (e1.dot(e1), e1.dot(e2), e2.dot(e2));
    let (dp1, dp2) = (ep.dot(e1), ep.dot(e2));
    let den = d11 * d22 - d12 * d12;
    let v = (d22 * dp1 - d12 * dp2) / den;
    let w = (d11 * dp2 - d12 * dp1) / den;
    let u = 1.0 - v - w;
    (u.min(v).min(w) < REL).then_some(Excuse::OnEdge)
}

/// The exact closest hit, in f64 over every triangle (Möller–Trumbore on the f32 vertices
/// promoted without rounding): the arbiter when the two backends disagree.
fn exact_closest(mesh: &Mesh, ray: &Ray, t_max: f32) -> Option<Hit> {
    let o = ray.origin.as_dvec3();
    let d = ray.dir.as_dvec3();
    let mut best: Option<(f64, u32)> = None;
    for t in 0..mesh.triangle_count() {
        let [a, b, c] = mesh.triangle(t).map(|v| v.as_dvec3());
        let (e1, e2) = (b - a, c - a);
        let p = d.cross(e2);
        let det = e1.dot(p);
        if det == 0.0 {
            continue;
        }
        let s = o - a;
        let u = s.dot(p) / det;
        let q = s.cross(e1);
        let v = d.dot(q) / det;
        let th = e2.dot(q) / det;
        if u >= 0.0
            && v >= 0.0
            && u + v <= 1.0
            && th > 0.0
            && th < f64::from(t_max)
            && best.is_none_or(|(bt, _)| th < bt)
        {
            best = Some((th, t as u32));
        }
    }
    best.map(|(t, prim)| Hit { t: t as f32, prim })
}

/// Whether `got` is the exact answer, up to the tolerance and the excuses.
fn matches_exact(mesh: &Mesh, ray: &Ray, t_max: f32, got: Option<Hit>, exact: Option<Hit>) -> bool {
    match (got, exact) {
        (None, None) => true,
        (Some(g), Some(x)) if same_t(mesh, ray, g.t, x.t) => true,
        (Some(h), _) | (None, Some(h)) => excuse(mesh, ray, h, t_max).is_some(),
    }
}

/// Tally of one comparison of Embree (`got`) with the BVH (`want`).
#[derive(Default, Debug)]
struct Tally {
    rays: usize,
    near_lmax: usize,
    on_edge: usize,
    /// Embree and the exact f64 answer agree, the BVH does not (a BVH defect, reported).
    bvh_wrong: usize,
    disagreements: Vec<String>,
}

impl Tally {
    fn new(rays: usize) -> Tally {
        Tally {
            rays,
            ..Tally::default()
        }
    }

    fn excused(&self) -> usize {
        self.near_lmax + self.on_edge
    }

    /// Record a difference: excused, or the BVH's fault (Embree is exact), or a failure.
    fn note(&mut self, e: Option<Excuse>, embree_exact: bool, what: impl FnOnce() -> String) {
        match e {
            Some(Excuse::NearLmax) => self.near_lmax += 1,
            Some(Excuse::OnEdge) => self.on_edge += 1,
            None if embree_exact => self.bvh_wrong += 1,
            None => self.disagreements.push(what()),
        }
    }

    /// Neither backend is wrong, and the excused differences are under 0.5% of the rays.
    fn assert_ok(&self, label: &str) {
        assert_eq!(
            self.bvh_wrong, 0,
            "{label}: the BVH is wrong on {} rays (exact f64 check)",
            self.bvh_wrong
        );
        assert!(
            self.disagreements.is_empty(),
            "{label}: Embree wrong on {} rays (exact f64 check), first: {:?}",
            self.disagreements.len(),
            &self.disagreements[..self.disagreements.len().min(5)]
        );
        assert!(
            self.excused() * 200 < self.rays,
            "{label}: {} of {} rays differ at L_max or on edges (limit 0.5%)",
            self.excused(),
            self.rays
        );
    }

    fn summary(&self) -> String {
        format!(
            "{} rays, {} excused ({} at L_max, {} on edges), {} BVH errors confirmed by f64",
            self.rays,
            self.excused(),
            self.near_lmax,
            self.on_edge,
            self.bvh_wrong
        )
    }
}

fn compare_closest(
    mesh: &Mesh,
    rays: &[Ray],
    t_max: f32,
    got: &[Option<Hit>],
    want: &[Option<Hit>],
) -> Tally {
    let mut tally = Tally::new(rays.len());
    for (i, ((ray, g), w)) in rays.iter().zip(got).zip(want).enumerate() {
        let e = match (*g, *w) {
            (None, None) => continue,
            (Some(g), Some(w)) if same_t(mesh, ray, g.t, w.t) => continue,
            // Different distances: the nearer hit was seen by one side only.
            (Some(g), Some(w)) => excuse(mesh, ray, if g.t < w.t { g } else { w }, t_max),
            (Some(h), None) | (None, Some(h)) => excuse(mesh, ray, h, t_max),
        };
        let x = exact_closest(mesh, ray, t_max);
        let ok = e.is_none()
            && matches_exact(mesh, ray, t_max, *g, x)
            && !matches_exact(mesh, ray, t_max, *w, x);
        tally.note(e, ok, || {
            format!("ray {i}: embree {g:?}, bvh {w:?}, exact {x:?}")
        });
    }
    tally
}

fn compare_occluded(
    mesh: &Mesh,
    rays: &[Ray],
    t_max: f32,
    got: &[bool],
    want: &[bool],
    hits: &[Option<Hit>],
) -> Tally {
    let mut tally = Tally::new(rays.len());
    for (i, ray) in rays.iter().enumerate() {
        if got[i] == want[i] {
            continue;
        }
        let x = exact_closest(mesh, ray, t_max);
        let e = x.or(hits[i]).and_then(|h| excuse(mesh, ray, h, t_max));
        tally.note(e, got[i] == x.is_some(), || {
            format!("ray {i}: occluded {} vs {}, exact {x:?}", got[i], want[i])
        });
    }
    tally
}

/// Batch through `b` in slices whose lengths are mostly not multiples of any packet width.
fn batched_closest(b: &dyn Backend, rays: &[Ray], t_max: f32) -> Vec<Option<Hit>> {
    const LENS: [usize; 12] = [1, 2, 3, 5, 7, 13, 16, 17, 31, 33, 64, 100];
    let mut out = vec![None; rays.len()];
    let (mut at, mut k) = (0, 0);
    while at < rays.len() {
        let n = LENS[k % LENS.len()].min(rays.len() - at);
        b.closest_batch(&rays[at..at + n], t_max, &mut out[at..at + n]);
        at += n;
        k += 1;
    }
    out
}

fn batched_occluded(b: &dyn Backend, rays: &[Ray], t_max: f32) -> Vec<bool> {
    const LENS: [usize; 12] = [100, 64, 33, 31, 17, 16, 13, 7, 5, 3, 2, 1];
    let mut out = vec![false; rays.len()];
    let (mut at, mut k) = (0, 0);
    while at < rays.len() {
        let n = LENS[k % LENS.len()].min(rays.len() - at);
        b.occluded_batch(&rays[at..at + n], t_max, &mut out[at..at + n]);
        at += n;
        k += 1;
    }
    out
}

/// Embree at every packet width against the BVH, on 4000 rays, with t_max = the default L_max
/// and with t_max beyond the whole scene.
#[cfg(embree)]
fn parity_on(rel: &str) {
    let mesh = load(rel);
    let bvh = Bvh::build(&mesh);
    let rays = parity_rays(&mesh, 4000, 11);
    let lmax = (DEFAULT_LMAX_FRACTION * mesh.diagonal()) as f32;
    for t_max in [lmax, 2.0 * mesh.diagonal() as f32] {
        let want: Vec<Option<Hit>> = rays.iter().map(|r| bvh.closest(r, t_max)).collect();
        let want_occ: Vec<bool> = rays.iter().map(|r| bvh.occluded(r, t_max)).collect();
        let hits = want.iter().filter(|h| h.is_some()).count();
        // The ray set must exercise both outcomes, or agreement would prove little.
        assert!(
            hits > rays.len() / 10 && hits < rays.len() * 9 / 10,
            "{rel}: {hits} hits of {}",
            rays.len()
        );
        for width in [1, 4, 8, 16] {
            let opts = EmbreeOptions {
                packet_width: Some(width),
                ..EmbreeOptions::default()
            };
            let e = EmbreeBackend::with_options(&mesh, &opts).unwrap();
            assert_eq!(e.packet_width(), width);
            let label = format!("{rel}, width {width}, t_max {t_max}");

            let got = batched_closest(&e, &rays, t_max);
            let t = compare_closest(&mesh, &rays, t_max, &got, &want);
            t.assert_ok(&format!("{label}, closest_batch"));
            eprintln!("{label}: closest, {hits} BVH hits: {}", t.summary());
            // Packets and single rays are the same queries: they must agree exactly.
            let single: Vec<Option<Hit>> = rays.iter().map(|r| e.closest(r, t_max)).collect();
            assert_eq!(got, single, "{label}: batch and single-ray closest differ");

            let occ = batched_occluded(&e, &rays, t_max);
            let t = compare_occluded(&mesh, &rays, t_max, &occ, &want_occ, &want);
            t.assert_ok(&format!("{label}, occluded_batch"));
            eprintln!("{label}: occluded: {}", t.summary());
            let single_occ: Vec<bool> = rays.iter().map(|r| e.occluded(r, t_max)).collect();
            assert_eq!(
                occ, single_occ,
                "{label}: batch and single-ray occluded differ"
            );
            // Within Embree, occlusion is exactly "a closest hit exists".
            let implied: Vec<bool> = got.iter().map(|h| h.is_some()).collect();
            assert_eq!(occ, implied, "{label}: occluded and closest disagree");
        }
    }
}

#[cfg(embree)]
#[test]
fn embree_matches_bvh_on_the_chair_at_every_packet_width() {
    parity_on("table-and-chair/chair/chair.obj");
}

#[cfg(embree)]
#[test]
fn embree_matches_bvh_on_the_teapot_at_every_packet_width() {
    parity_on("teapot/teapot.obj");
}

/// The table is made of long slivers (235 × 0.12 units): the hardest case for both.
#[cfg(embree)]
#[test]
fn embree_matches_bvh_on_the_table_at_every_packet_width() {
    parity_on("table-and-chair/table/table.obj");
}

#[cfg(embree)]
#[test]
fn auto_packet_width_is_one_embree_offers() {
    let mesh = load("teapot/teapot.obj");
    let e = EmbreeBackend::new(&mesh).unwrap();
    assert!([1, 4, 8, 16].contains(&e.packet_width()));
    let d = e.describe();
    let v = embree::version().expect("a build with Embree reports its version");
    assert!(d.starts_with(&format!("embree {v} (")), "{d}");
    assert!(v.starts_with('3') || v.starts_with('4'), "{v}");
    for w in [0, 2, 5, 12, 32] {
        let opts = EmbreeOptions {
            packet_width: Some(w),
            ..EmbreeOptions::default()
        };
        assert!(
            matches!(
                EmbreeBackend::with_options(&mesh, &opts),
                Err(Error::InvalidArgument(_))
            ),
            "width {w} accepted"
        );
    }
}

/// A few hundred surface points of a mesh: triangle centroids with face normals.
fn centroid_patches(mesh: &Mesh, n: usize) -> Vec<Patch> {
    let nt = mesh.triangle_count();
    (0..n)
        .map(|i| {
            let t = i * nt / n;
            let [a, b, c] = mesh.triangle(t);
            Patch {
                position: (a + b + c) / 3.0,
                normal: face_normal(mesh, t),
                tri: Some(t as u32),
            }
        })
        .collect()
}

/// The rays the bake traces for `patch`, whose sample key is `key` (`patch::patch_keys`; its
/// origin offset, its sample directions): used to find which rays make two bakes differ.
fn bake_rays(mesh: &Mesh, key: u64, patch: &Patch, params: &BakeParams) -> Vec<Ray> {
    let frame = Frame::new(patch.normal);
    let origin = offset_origin(patch.position, patch.normal, mesh.radius());
    (0..params.samples)
        .map(|i| Ray {
            origin,
            dir: frame.to_world(params.sampler.local_direction(key, i, params.seed)),
        })
        .collect()
}

/// Same seed, same rays: w through any backend is w through the BVH within 0.01 (one differing
/// ray moves w by at most 1/samples). Where a patch differs by more, every ray that differs is
/// checked against the exact f64 answer: the other backend must be right and the BVH wrong
/// (the BVH rejects some genuine near hits on the table's long slivers; counted and printed).
#[test]
fn bake_gives_the_same_w_on_every_backend() {
    for rel in [
        "table-and-chair/table/table.obj",
        "table-and-chair/chair/chair.obj",
    ] {
        let mesh = load(rel);
        let patches = centroid_patches(&mesh, 300);
        let keys = obscurance::patch::patch_keys(&mesh, &patches).keys;
        let bvh = Bvh::build(&mesh);
        for rho in [Rho::Linear, Rho::Step] {
            let params = BakeParams {
                samples: 256,
                seed: 5,
                rho,
                ..BakeParams::preview()
            };
            let lmax = params.lmax_for(&mesh);
            let reference =
                trace_patches(&bvh, &mesh, &patches, &params, &Control::default()).unwrap();
            let open = reference.estimates.iter().filter(|e| e.w > 0.999).count();
            assert!(
                open + 50 < patches.len(),
                "{rel}: {open} open patches: too few occluded to compare"
            );
            // The rays rebuilt here are the bake's: w from them is the bake's w.
            let rays = bake_rays(&mesh, keys[7], &patches[7], &params);
            let w7 = rays
                .iter()
                .map(|r| {
                    rho.eval(
                        bvh.closest(r, lmax as f32)
                            .map_or(f64::INFINITY, |h| f64::from(h.t)),
                        lmax,
                    )
                })
                .sum::<f64>()
                / rays.len() as f64;
            assert!(
                (w7 - reference.estimates[7].w).abs() < 1e-9,
                "{w7} vs {}",
                reference.estimates[7].w
            );

            for kind in common::backends() {
                let b = backend::build(kind, &mesh).unwrap();
                let out = trace_patches(b.as_ref(), &mesh, &patches, &params, &Control::default())
                    .unwrap();
                assert_eq!(out.stats.rays_traced, reference.stats.rays_traced);
                let (mut worst, mut over, mut bvh_wrong, mut excused) = (0.0f64, 0, 0, 0);
                for (id, (r, o)) in reference.estimates.iter().zip(&out.estimates).enumerate() {
                    let d = (r.w - o.w).abs();
                    worst = worst.max(d);
                    if d <= 0.01 {
                        continue;
                    }
                    over += 1;
                    let mut differing = 0;
                    for (i, ray) in bake_rays(&mesh, keys[id], &patches[id], &params)
                        .iter()
                        .enumerate()
                    {
                        let t_max = lmax as f32;
                        let (wb, got) = (bvh.closest(ray, t_max), b.closest(ray, t_max));
                        let same = match (wb, got) {
                            (None, None) => true,
                            (Some(x), Some(y)) => same_t(&mesh, ray, x.t, y.t),
                            _ => false,
                        };
                        if same && bvh.occluded(ray, t_max) == b.occluded(ray, t_max) {
                            continue;
                        }
                        differing += 1;
                        let x = exact_closest(&mesh, ray, t_max);
                        assert!(
                            matches_exact(&mesh, ray, t_max, got, x),
                            "{rel}, {rho:?}, patch {id}, ray {i}: {kind:?} {got:?}, bvh {wb:?}, exact {x:?}"
                        );
                        if matches_exact(&mesh, ray, t_max, wb, x) {
                            excused += 1;
                        } else {
                            bvh_wrong += 1;
                        }
                    }
                    assert!(
                        differing > 0,
                        "{rel}, patch {id}: w differs by {d} but no ray does"
                    );
                }
                eprintln!(
                    "{rel}, {rho:?}, {}: max |Δw| = {worst:.5}; {over} of {} patches over 0.01, \
                     from {bvh_wrong} rays where the BVH is wrong (f64) and {excused} on edges / at L_max",
                    b.describe(),
                    patches.len()
                );
                assert_eq!(
                    bvh_wrong, 0,
                    "{rel}, {rho:?}: the BVH is wrong on {bvh_wrong} rays"
                );
                assert_eq!(
                    over, 0,
                    "{rel}, {rho:?}: {over} patches differ by more than 0.01"
                );
            }
        }
    }
}

/// Resident set size of this process in kB, from /proc/self/status.
fn rss_kb() -> u64 {
    let s = std::fs::read_to_string("/proc/self/status").expect("/proc/self/status");
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmRSS in /proc/self/status")
}

const RSS_CYCLES: usize = 200;

/// Run by `embree_build_and_drop_keeps_rss_flat` in a child process, so no other test's
/// allocations share its resident set. Prints `rss_probe before=<kB> after=<kB>`.
#[cfg(embree)]
#[test]
#[ignore = "run in a child process by embree_build_and_drop_keeps_rss_flat"]
fn rss_probe() {
    let mesh = load("table-and-chair/chair/chair.obj");
    let rays = parity_rays(&mesh, 256, 3);
    let lmax = (DEFAULT_LMAX_FRACTION * mesh.diagonal()) as f32;
    let cycle = |expect: &mut Option<usize>| {
        let e = EmbreeBackend::new(&mesh).unwrap();
        let mut out = vec![None; rays.len()];
        e.closest_batch(&rays, lmax, &mut out);
        let hits = out.iter().filter(|h| h.is_some()).count();
        // Every cycle is a real, identical scene.
        assert_eq!(*expect.get_or_insert(hits), hits);
    };
    let mut hits = None;
    // Warm-up: Embree's thread pool and the allocator's arenas reach their steady size.
    for _ in 0..20 {
        cycle(&mut hits);
    }
    let before = rss_kb();
    for _ in 0..RSS_CYCLES {
        cycle(&mut hits);
    }
    let after = rss_kb();
    println!("rss_probe before={before} after={after}");
}

/// Building and dropping device + scene 200 times must not leak: a scene of the chair holds
/// about 1 MB, so a leak would add ~200 MB; 16 MB of slack covers allocator noise.
#[cfg(embree)]
#[test]
fn embree_build_and_drop_keeps_rss_flat() {
    let exe = std::env::current_exe().expect("test binary path");
    let out = std::process::Command::new(exe)
        .args([
            "backends::rss_probe",
            "--exact",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .output()
        .expect("running the rss probe");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "rss probe failed: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The harness prints the test's name on the same line, before the probe's output.
    let line = stdout
        .lines()
        .find_map(|l| l.find("rss_probe before=").map(|at| &l[at..]))
        .unwrap_or_else(|| panic!("no rss_probe line in: {stdout}"));
    let field = |k: &str| -> u64 {
        line.split_whitespace()
            .find_map(|f| f.strip_prefix(k))
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no {k} in {line}"))
    };
    let (before, after) = (field("before="), field("after="));
    eprintln!("RSS over {RSS_CYCLES} Embree build/drop cycles: {before} kB -> {after} kB");
    assert!(
        after <= before + 16 * 1024,
        "RSS grew from {before} kB to {after} kB over {RSS_CYCLES} build/drop cycles"
    );
}

/// Embree silently skips triangles with a coordinate beyond ±1.844e18 (its documented valid
/// range), and f32 products of such coordinates overflow in the BVH: the scene layer refuses a
/// mesh beyond the supported range (2^60 across) before any backend sees it, with the range
/// and the reason in the message.
#[test]
fn scenes_beyond_the_supported_range_are_refused_before_any_backend() {
    let big = 1e20;
    let err = Mesh::from_triangles(
        vec![
            glam::DVec3::new(-big, 0.0, 0.0),
            glam::DVec3::new(big, 0.0, 0.0),
            glam::DVec3::new(0.0, big, 0.0),
        ],
        vec![[0, 1, 2]],
    )
    .expect_err("a scene 2e20 across is beyond the supported range");
    let m = err.to_string();
    assert!(m.contains("2^60") && m.contains("f32"), "{m}");
}

/// On the table's 235 × 0.12 slivers the conservative "t provably > 0" bound (pbrt-v4 §6.8.4)
/// grows with the far vertices' distance: rejecting within it lost genuine hits at t ≈ 0.2,
/// trusting it gave false hits at t ≈ 1e-6. The BVH now recomputes such distances in f64.
#[test]
fn bvh_keeps_genuine_near_hits_on_long_slivers() {
    let mesh = load("table-and-chair/table/table.obj");
    let params = BakeParams {
        samples: 256,
        seed: 5,
        ..BakeParams::preview()
    };
    let patch = centroid_patches(&mesh, 300)[4];
    let bvh = Bvh::build(&mesh);
    let t_max = params.lmax_for(&mesh) as f32;
    let wrong = bake_rays(&mesh, 4, &patch, &params)
        .iter()
        .filter(|r| {
            !matches_exact(
                &mesh,
                r,
                t_max,
                bvh.closest(r, t_max),
                exact_closest(&mesh, r, t_max),
            )
        })
        .count();
    assert_eq!(
        wrong, 0,
        "the BVH is wrong on {wrong} of 256 rays of table patch 4"
    );
}

/// A closed UV sphere (shared vertices, poles included), radius 1, off-centre so the local frame
/// has no symmetry to hide rounding in.
fn closed_sphere(nu: u32, nv: u32) -> Mesh {
    let mut pos = vec![glam::DVec3::new(0.0, 0.0, 1.0)];
    for j in 1..nv {
        let th = std::f64::consts::PI * f64::from(j) / f64::from(nv);
        for i in 0..nu {
            let ph = std::f64::consts::TAU * f64::from(i) / f64::from(nu);
            pos.push(glam::DVec3::new(
                th.sin() * ph.cos(),
                th.sin() * ph.sin(),
                th.cos(),
            ));
        }
    }
    pos.push(glam::DVec3::new(0.0, 0.0, -1.0));
    let south = pos.len() as u32 - 1;
    let ring = |j: u32, i: u32| 1 + (j - 1) * nu + i % nu;
    let mut tris = Vec::new();
    for i in 0..nu {
        tris.push([0, ring(1, i), ring(1, i + 1)]);
        tris.push([south, ring(nv - 1, i + 1), ring(nv - 1, i)]);
    }
    for j in 1..nv - 1 {
        for i in 0..nu {
            tris.push([ring(j, i), ring(j + 1, i), ring(j + 1, i + 1)]);
            tris.push([ring(j, i), ring(j + 1, i + 1), ring(j, i + 1)]);
        }
    }
    let shift = glam::DVec3::new(3.25, -1.5, 0.75);
    Mesh::from_triangles(pos.into_iter().map(|p| p + shift).collect(), tris).unwrap()
}

/// Rays aimed exactly at shared edges and at shared vertices of a closed mesh must hit. The
/// BVH is watertight at both. Robust Embree is watertight at edges; at vertices it lets a few
/// through (measured: 36 of 9024 on this sphere, 0.4%, every packet width alike), which the
/// parity tests' edge excuse covers. Non-robust Embree's counts are printed: the measurement
/// behind `EmbreeOptions::default().robust`.
#[cfg(embree)]
#[test]
fn embree_default_is_watertight_on_shared_edges() {
    let mesh = closed_sphere(96, 48);
    let centre = (mesh.bounds_min + mesh.bounds_max) * 0.5;
    // Per triangle: its first vertex, then its three edge midpoints.
    let mut rays = Vec::new();
    for t in 0..mesh.triangle_count() {
        let [a, b, c] = mesh.triangle(t);
        for (k, target) in [a, (a + b) * 0.5, (b + c) * 0.5, (c + a) * 0.5]
            .into_iter()
            .enumerate()
        {
            // From outside, on the target's side, slightly off the radial line.
            let h = hash3(t as u64, k as u64, 9);
            let jitter = Vec3::new(unit(h), unit(h >> 8), unit(h >> 16)) - 0.5;
            let origin = centre + (target - centre) * 3.0 + jitter * 0.5;
            rays.push(Ray {
                origin,
                dir: target - origin,
            });
        }
    }
    let is_vertex = |i: usize| i.is_multiple_of(4);
    let n_vertex = rays.len() / 4;
    let n_edge = rays.len() - n_vertex;
    // (vertex rays missed, edge rays missed), by closest and by occluded alike.
    let slips = |b: &dyn Backend| {
        let closest = batched_closest(b, &rays, 2.0);
        let occ = batched_occluded(b, &rays, 2.0);
        let missed = |i: usize| closest[i].is_none() || !occ[i];
        let v = (0..rays.len())
            .filter(|&i| is_vertex(i) && missed(i))
            .count();
        let e = (0..rays.len())
            .filter(|&i| !is_vertex(i) && missed(i))
            .count();
        (v, e)
    };
    let bvh = slips(&Bvh::build(&mesh));
    assert_eq!(bvh, (0, 0), "the BVH lets (vertex, edge) rays through");
    for width in [1, 4, 8, 16] {
        let opts = EmbreeOptions {
            packet_width: Some(width),
            ..EmbreeOptions::default()
        };
        let (v, e) = slips(&EmbreeBackend::with_options(&mesh, &opts).unwrap());
        eprintln!(
            "robust Embree, width {width}: {v} of {n_vertex} vertex rays and {e} of {n_edge} edge rays slip through"
        );
        assert_eq!(
            e, 0,
            "robust Embree, width {width}: {e} of {n_edge} edge rays slip through"
        );
        assert!(
            v * 100 < n_vertex,
            "robust Embree, width {width}: {v} of {n_vertex} vertex rays slip through"
        );
    }
    let loose = EmbreeOptions {
        robust: false,
        ..EmbreeOptions::default()
    };
    let (v, e) = slips(&EmbreeBackend::with_options(&mesh, &loose).unwrap());
    eprintln!(
        "non-robust Embree: {v} of {n_vertex} vertex rays and {e} of {n_edge} edge rays slip through"
    );
}

/// Vertices where one object stands on another: in `file`, the vertices of objects other than
/// `floor_source` whose height (`axis`, file coordinates) is `floor`.
fn contact_vertices(mesh: &Mesh, floor_source: &str, axis: usize, floor: f64) -> Vec<u32> {
    let mut on = vec![false; mesh.vertex_count()];
    for (t, tri) in mesh.indices().iter().enumerate() {
        let src = &mesh.sources[mesh.tri_source[t] as usize];
        if src == floor_source {
            continue;
        }
        for &v in tri {
            let p = mesh.to_file(mesh.vertex(v));
            if (p[axis] - floor).abs() < 1e-9 {
                on[v as usize] = true;
            }
        }
    }
    (0..mesh.vertex_count() as u32)
        .filter(|&v| on[v as usize])
        .collect()
}

/// Where chair and table feet touch the floor (and the Cornell box's blocks stand on its
/// floor), both backends give the same w. A foot's bottom-edge vertex has a near-horizontal
/// normal and lay, with its first incident triangle being the foot's bottom face, exactly in
/// the floor's plane after the origin offset: Embree (tnear = 0) counted the floor at t = 0 in
/// every direction (w = 0), the BVH (hits in (0, t)) in none (w ≈ 0.75, issue 14). Now the
/// origin steps into the incident face best aligned with the normal (up the leg's side) and
/// Embree's tnear excludes t = 0 too. An independent bound: the floor blocks the lower half of
/// a horizontal normal's hemisphere (half the cosine-weighted measure) at distance ~0, so w
/// at such a vertex is at most about 1/2 (before the fix: 0.49 to 0.75 from the BVH).
#[test]
fn backends_agree_where_objects_touch() {
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    for (rel, floor_source, axis, floor, named) in [
        (
            "scenes/table-and-chair.obj",
            "floor",
            1,
            0.0,
            &[14512u32, 14514, 14600, 14602, 19270][..],
        ),
        ("scenes/cornell-box.obj", "floor", 1, -1.0, &[][..]),
    ] {
        let path = repo.join(rel);
        let mesh = Mesh::load(&path).unwrap_or_else(|e| panic!("{rel}: {e}"));
        let ids = contact_vertices(&mesh, floor_source, axis, floor);
        assert!(ids.len() >= 8, "{rel}: only {} contact vertices", ids.len());
        for v in named {
            assert!(ids.contains(v), "{rel}: vertex {v} is not a contact vertex");
        }
        let normals = obscurance::patch::vertex_normals(&mesh);
        let all = obscurance::patch::vertex_patches(&mesh, &normals);
        let patches: Vec<Patch> = ids.iter().map(|&v| all[v as usize]).collect();
        let params = BakeParams {
            samples: 64,
            ..BakeParams::preview()
        };
        let bvh = Bvh::build(&mesh);
        let reference = trace_patches(&bvh, &mesh, &patches, &params, &Control::default()).unwrap();
        // (The bound holds away from the floor's edges; at the Cornell box's open front a
        // corner vertex also sees past the floor, so it is checked on the named feet only.)
        for (k, e) in reference.estimates.iter().enumerate() {
            let n = patches[k].normal;
            if named.contains(&ids[k]) && n[axis].abs() < 0.1 {
                assert!(
                    e.w <= 0.5 + 0.1,
                    "{rel}: vertex {} (normal {n}) beside the floor has w = {} (the floor blocks half)",
                    ids[k],
                    e.w
                );
            }
        }
        for kind in common::backends() {
            let b = backend::build(kind, &mesh).unwrap();
            let out =
                trace_patches(b.as_ref(), &mesh, &patches, &params, &Control::default()).unwrap();
            let worst = reference
                .estimates
                .iter()
                .zip(&out.estimates)
                .enumerate()
                .map(|(k, (r, o))| ((r.w - o.w).abs(), ids[k]))
                .fold((0.0, 0), |a, b| if b.0 > a.0 { b } else { a });
            eprintln!(
                "{rel}: {} contact vertices, {}: max |Δw| = {:.6} (vertex {})",
                ids.len(),
                b.describe(),
                worst.0,
                worst.1
            );
            // One ray of 64 landing differently at a rounding boundary moves w by 1/64.
            assert!(
                worst.0 <= 1.0 / 64.0 + 1e-9,
                "{rel}, {kind:?}: vertex {} differs by {}",
                worst.1,
                worst.0
            );
        }
    }
}
