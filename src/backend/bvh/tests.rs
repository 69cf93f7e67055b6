//! The wide BVH against the scalar watertight test (brute force) and the binary BVH, on every
//! preset and every kernel this CPU has.

use super::triangle::Tri;
use super::*;
use glam::DVec3;

const PRESETS: [BuildPreset; 3] = [
    BuildPreset::Fast,
    BuildPreset::Balanced,
    BuildPreset::Quality,
];

fn kernels() -> Vec<Simd> {
    [Simd::Scalar, Simd::Avx2, Simd::Avx512]
        .into_iter()
        .filter(|s| s.supported())
        .collect()
}

/// The vector kernels this CPU runs ([`kernels`] but the scalar reference).
#[cfg(target_arch = "x86_64")]
fn vector_kernels() -> Vec<Simd> {
    kernels()
        .into_iter()
        .filter(|&s| s != Simd::Scalar)
        .collect()
}

/// Every preset × every kernel.
fn variants(mesh: &Mesh) -> Vec<Bvh> {
    let mut v = Vec::new();
    for p in PRESETS {
        for k in kernels() {
            let mut b = Bvh::build_with(mesh, p);
            assert_eq!(b.set_simd(k), k);
            v.push(b);
        }
    }
    // The packet traversals' prefetching (on by itself only for trees of 32 MiB and more):
    // the same answers, checked by every test that runs the variants.
    for k in kernels() {
        let mut b = Bvh::build(mesh);
        assert_eq!(b.set_simd(k), k);
        assert!(
            !b.set_prefetch(true),
            "a test mesh is far below the prefetch size"
        );
        v.push(b);
    }
    // Occlusion packets in each fixed child order (the others measure and switch between
    // them): the same answers.
    for order in [OcclusionOrder::Lanes, OcclusionOrder::Nearest] {
        for k in kernels() {
            let mut b = Bvh::build(mesh);
            assert_eq!(b.set_simd(k), k);
            assert_eq!(b.set_occlusion_order(order), OcclusionOrder::Measured);
            v.push(b);
        }
    }
    v
}

struct Rng(u64);
impl Rng {
    fn f(&mut self) -> f64 {
        self.0 = crate::sampling::hash3(self.0, 1, 2);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn v(&mut self) -> Vec3 {
        Vec3::new(self.f() as f32, self.f() as f32, self.f() as f32)
    }
    fn dir(&mut self) -> Vec3 {
        loop {
            let d = self.v() * 2.0 - 1.0;
            if d.length_squared() > 1e-4 && d.length_squared() <= 1.0 {
                return d.normalize();
            }
        }
    }
}

/// Closest hit by testing every triangle (the scalar watertight test is the reference).
fn brute(mesh: &Mesh, ray: &Ray, t_max: f32) -> Option<Hit> {
    let pre = RayPre::new(ray);
    let mut best: Option<Hit> = None;
    for t in 0..mesh.triangle_count() {
        if let Some(th) = Tri::new(mesh.triangle(t)).intersect(&pre, best.map_or(t_max, |h| h.t)) {
            best = Some(Hit {
                t: th,
                prim: t as u32,
            });
        }
    }
    best
}

fn soup(n: u32, scale: f64, offset: DVec3, seed: u64) -> Mesh {
    let mut r = Rng(seed);
    let mut pos = Vec::new();
    let mut tris = Vec::new();
    for i in 0..n {
        let c = DVec3::new(r.f(), r.f(), r.f()) * 10.0;
        for _ in 0..3 {
            pos.push(offset + (c + DVec3::new(r.f(), r.f(), r.f()) - 0.5) * scale);
        }
        tris.push([3 * i, 3 * i + 1, 3 * i + 2]);
    }
    Mesh::from_triangles(pos, tris).unwrap()
}

/// A `n × n` grid of unit quads in z = 0 (two triangles each), with shared vertices.
fn grid(n: u32) -> Mesh {
    warped_grid(n, |i, j| DVec3::new(f64::from(i), f64::from(j), 0.0))
}

/// The grid's topology with vertex (i, j) at `at(i, j)`.
fn warped_grid(n: u32, at: impl Fn(u32, u32) -> DVec3) -> Mesh {
    let mut pos = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            pos.push(at(i, j));
        }
    }
    let mut tris = Vec::new();
    let at = |i: u32, j: u32| j * (n + 1) + i;
    for j in 0..n {
        for i in 0..n {
            tris.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
            tris.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
        }
    }
    Mesh::from_triangles(pos, tris).unwrap()
}

/// Same hit or miss, the same distance (the kernels are exact replicas of the scalar test, so
/// only ties between triangles may pick a different one).
fn check_same(what: &str, a: Option<Hit>, b: Option<Hit>) {
    match (a, b) {
        (None, None) => {}
        (Some(x), Some(y)) => assert!(
            x.t == y.t,
            "{what}: t {} vs {} (prims {} {})",
            x.t,
            y.t,
            x.prim,
            y.prim
        ),
        _ => panic!("{what}: {a:?} vs {b:?}"),
    }
}

#[test]
fn matches_brute_force_and_binary_on_random_soups() {
    for (n, seed) in [(1, 3), (3, 5), (7, 9), (500, 1), (3000, 7)] {
        let mesh = soup(n, 1.0, DVec3::ZERO, seed);
        let bin = BinaryBvh::build(&mesh);
        let wide = variants(&mesh);
        let mut r = Rng(seed + 100);
        for k in 0..1500 {
            let ray = Ray {
                origin: r.v() * 12.0 - 6.0,
                dir: r.dir(),
            };
            let t_max = [3.0, 0.5, f32::INFINITY][k % 3];
            let want = brute(&mesh, &ray, t_max);
            check_same("binary", bin.closest(&ray, t_max), want);
            for b in &wide {
                let what = format!("{n} tris, {:?}/{:?}, ray {k}", b.preset, b.simd);
                let got = b.closest(&ray, t_max);
                check_same(&what, got, want);
                if let Some(h) = got {
                    // The reported triangle really is hit at that distance.
                    let pre = RayPre::new(&ray);
                    let th =
                        Tri::new(mesh.triangle(h.prim as usize)).intersect(&pre, f32::INFINITY);
                    assert_eq!(th, Some(h.t), "{what}");
                }
                assert_eq!(b.occluded(&ray, t_max), want.is_some(), "{what}");
            }
        }
    }
}

/// Four random triangles around the origin for the leaf-block tests, triangle 1 sharing an edge
/// (reversed) with triangle 0; each with its index as the triangle id.
fn four_triangles(r: &mut Rng) -> Vec<([Vec3; 3], u32)> {
    let mut tris: Vec<([Vec3; 3], u32)> = (0..4)
        .map(|i| ([r.v() - 0.5, r.v() - 0.5, r.v() - 0.5], i))
        .collect();
    tris[1].0[0] = tris[0].0[1];
    tris[1].0[1] = tris[0].0[0];
    tris
}

#[test]
fn simd_block_test_is_bit_identical_to_scalar() {
    if !Simd::Avx2.supported() {
        return; // no SIMD kernel on this CPU: the scalar one is the reference itself
    }
    let mut r = Rng(11);
    let mut hits = 0;
    for k in 0..20000 {
        // Triangles around the origin, some sharing vertices with each other, rays from all
        // around, including along the axes and aimed at vertices and edge midpoints.
        let tris = four_triangles(&mut r);
        let block = TriBlock::new(&tris);
        let origin = r.v() * 4.0 - 2.0;
        let target = match k % 4 {
            0 => tris[0].0[0],
            1 => (tris[0].0[0] + tris[0].0[1]) * 0.5,
            _ => r.v() - 0.5,
        };
        let mut dir = target - origin;
        if k % 7 == 0 {
            dir[k % 3] = 0.0;
        }
        let ray = Ray { origin, dir };
        let pre = RayPre::new(&ray);
        let t_max = if k % 5 == 0 { 0.7 } else { f32::INFINITY };
        let (mut ts, mut tv) = ([0.0; 4], [0.0; 4]);
        let ms = block.intersect_scalar(&pre, t_max, &mut ts);
        #[cfg(target_arch = "x86_64")]
        // SAFETY: AVX2 was reported by the CPU (`kernels()` only lists supported kernels).
        let mv = unsafe { simd::Avx2::block(&block, &pre, t_max, &mut tv) };
        #[cfg(not(target_arch = "x86_64"))]
        let mv = ms;
        assert_eq!(ms, mv, "ray {k}");
        for lane in 0..4 {
            if ms & (1 << lane) != 0 {
                assert_eq!(
                    ts[lane].to_bits(),
                    tv[lane].to_bits(),
                    "ray {k} lane {lane}"
                );
                hits += 1;
            }
        }
    }
    assert!(hits > 5000, "too few hits to compare: {hits}");
}

/// The transposed leaf tests (one triangle against 8 rays per instruction on AVX2, 16 on
/// AVX-512) against the per-ray loop over the scalar test: same rays hit, same distances to the
/// bit, same triangle, on packets aimed at shared vertices, edge midpoints and axis-parallel
/// directions.
#[test]
fn transposed_leaf_test_matches_the_per_ray_loop() {
    #[cfg(target_arch = "x86_64")]
    for simd in vector_kernels() {
        use simd::{Avx2, Avx512, Kernel, PacketSoa, Scalar};
        // The kernel's transposed leaf test (unsafe: the CPU must support `simd`).
        macro_rules! transposed {
            ($any:expr, $b:expr, $o:expr, $pre:expr, $soa:expr, $t:expr, $p:expr, $act:expr) => {
                match simd {
                    Simd::Avx2 => Avx2::block_packet_soa::<$any>($b, $o, $pre, $soa, $t, $p, $act),
                    _ => Avx512::block_packet_soa::<$any>($b, $o, $pre, $soa, $t, $p, $act),
                }
            };
        }
        let mut r = Rng(23);
        let mut hits = 0;
        for k in 0..3000 {
            let tris = four_triangles(&mut r);
            let n = [4, 3, 1][k % 3].min(tris.len());
            let block = TriBlock::new(&tris[..n]);
            let origin = r.v() * 4.0 - 2.0;
            let len = [64, 40, 16, 9][k % 4];
            let mut pre = [RayPre::new(&Ray {
                origin,
                dir: Vec3::X,
            }); PACKET];
            let mut soa = PacketSoa::new();
            let mut t_soa = [f32::INFINITY; PACKET];
            for i in 0..len {
                let target = match i % 5 {
                    0 => tris[i % n].0[i % 3],
                    1 => (tris[0].0[0] + tris[0].0[1]) * 0.5,
                    _ => r.v() - 0.5,
                };
                let mut dir = target - origin;
                if i % 7 == 0 {
                    dir[i % 3] = 0.0;
                }
                let ray = Ray { origin, dir };
                pre[i] = RayPre::new(&ray);
                soa.set(i, &simd::PacketRay::new(inv_dir(dir)), &pre[i]);
                t_soa[i] = if i % 5 == 3 { 0.7 } else { f32::INFINITY };
            }
            let mut t_ref = t_soa;
            let mut t_any = t_soa;
            let (mut p_soa, mut p_ref) = ([u32::MAX; PACKET], [u32::MAX; PACKET]);
            let mut p_any = [u32::MAX; PACKET];
            let active = if len == 64 {
                u64::MAX
            } else {
                (1u64 << len) - 1
            };
            // SAFETY: the CPU reported `simd`'s features (checked above); the scalar kernel
            // has no requirement.
            let (h_soa, h_ref, h_any) = unsafe {
                (
                    transposed!(
                        false, &block, origin, &pre, &soa, &mut t_soa, &mut p_soa, active
                    ),
                    Scalar::block_packet_soa::<false>(
                        &block, origin, &pre, &soa, &mut t_ref, &mut p_ref, active,
                    ),
                    transposed!(
                        true, &block, origin, &pre, &soa, &mut t_any, &mut p_any, active
                    ),
                )
            };
            assert_eq!(h_soa, h_ref, "{simd:?} packet {k}");
            // Occlusion stops at a ray's first hit: the same rays are hit.
            assert_eq!(h_any, h_ref, "{simd:?} packet {k} (any hit)");
            for i in 0..len {
                let what = format!("{simd:?} packet {k} ray {i}");
                assert_eq!(t_soa[i].to_bits(), t_ref[i].to_bits(), "{what}");
                assert_eq!(p_soa[i], p_ref[i], "{what}");
            }
            hits += h_ref.count_ones();
        }
        assert!(hits > 10000, "too few hits to compare: {hits}");
    }
}

/// The transposed box tests (one child box against 8 rays per instruction on AVX2, 16 on
/// AVX-512) against the per-ray test of the same kernel: the same rays enter each child, the
/// same smallest entry distances to the bit (closest hits; occlusion needs only the rays), on
/// the nodes of a real tree with origins inside and outside it and per-ray limits.
#[test]
fn transposed_box_test_matches_the_per_ray_one() {
    #[cfg(target_arch = "x86_64")]
    for simd in vector_kernels() {
        use simd::{Avx2, Avx512, Kernel, PacketRay, PacketSoa};
        let mesh = soup(2000, 1.0, DVec3::ZERO, 53);
        let bvh = Bvh::build(&mesh);
        let mut r = Rng(59);
        let mut entered = 0u32;
        for k in 0..3000 {
            let node = &bvh.nodes[k * 7 % bvh.nodes.len()];
            let origin = r.v() * 3.0 - 1.0;
            let len = [64, 40, 33, 32][k % 4];
            let dirs: Vec<Vec3> = (0..len).map(|_| r.dir()).collect();
            let blank = RayPre::new(&Ray {
                origin,
                dir: Vec3::X,
            });
            let mut pre = [blank; PACKET];
            let mut pr = [PacketRay::default(); PACKET];
            let mut soa = PacketSoa::new();
            let mut t = [0.0f32; PACKET];
            for (i, ti) in t.iter_mut().enumerate() {
                *ti = [0.3, 1.0, f32::INFINITY][(i + k) % 3];
            }
            let active = if len == 64 {
                u64::MAX
            } else {
                (1u64 << len) - 1
            } & !(1u64 << (k % len));
            // SAFETY: the CPU reported `simd`'s features (checked above).
            unsafe {
                let d = simd::Dirs::gather(len, |i: usize| dirs[i]);
                match simd {
                    Simd::Avx2 => Avx2::setup(origin, len, &d, &mut pre, &mut pr, &mut soa),
                    _ => Avx512::setup(origin, len, &d, &mut pre, &mut pr, &mut soa),
                }
            }
            macro_rules! test {
                ($k:ident, $any:expr) => {{
                    let (mut ra, mut na) = ([0u64; 8], [f32::INFINITY; 8]);
                    let (mut rb, mut nb) = ([0u64; 8], [f32::INFINITY; 8]);
                    let ma = $k::node_packet_soa::<$any>(
                        node, origin, &pr, &soa, &t, active, &mut ra, &mut na,
                    );
                    let mb =
                        $k::node_packet::<$any>(node, origin, &pr, &t, active, &mut rb, &mut nb);
                    (ma, ra, na, mb, rb, nb)
                }};
            }
            for any in [false, true] {
                // SAFETY: as above.
                let (ma, ra, na, mb, rb, nb) = unsafe {
                    match (simd, any) {
                        (Simd::Avx2, false) => test!(Avx2, false),
                        (Simd::Avx2, true) => test!(Avx2, true),
                        (_, false) => test!(Avx512, false),
                        (_, true) => test!(Avx512, true),
                    }
                };
                let what = format!("{simd:?} node {k} any {any}");
                assert_eq!(ma, mb, "{what}: children");
                assert_eq!(ra, rb, "{what}: rays per child");
                if !any {
                    let bits = |n: [f32; 8]| n.map(f32::to_bits);
                    assert_eq!(bits(na), bits(nb), "{what}: entry distances");
                }
                entered += ma.count_ones();
            }
        }
        assert!(
            entered > 3000,
            "{simd:?}: too few children entered to compare: {entered}"
        );
    }
}

/// The AVX2 and AVX-512 packet set-ups against the scalar one: the same per-ray constants,
/// bit for bit, on directions with ties between components, zero and tiny components, and
/// both signs.
#[test]
fn simd_packet_setup_matches_scalar() {
    #[cfg(target_arch = "x86_64")]
    for simd in vector_kernels() {
        use simd::{Avx2, Avx512, PacketRay, PacketSoa, Scalar};
        let mut r = Rng(29);
        for k in 0..500 {
            let len = [64, 1, 17, 33, 48][k % 5];
            let origin = r.v();
            let rays: Vec<Ray> = (0..len)
                .map(|i| {
                    let mut d = r.v() - 0.5;
                    match i % 6 {
                        0 => d.y = d.x,              // tie x = y
                        1 => d.z = -d.x,             // tie |x| = |z|
                        2 => d[i % 3] = 0.0,         // a zero component
                        3 => d[(i + 1) % 3] = 1e-31, // a tiny one
                        4 => d = Vec3::splat(d.x),   // all equal
                        _ => {}
                    }
                    Ray { origin, dir: d }
                })
                .collect();
            let blank = RayPre::new(&rays[0]);
            let (mut pa, mut pb) = ([blank; PACKET], [blank; PACKET]);
            let (mut ra, mut rb) = (
                [PacketRay::default(); PACKET],
                [PacketRay::default(); PACKET],
            );
            let (mut sa, mut sb) = (PacketSoa::new(), PacketSoa::new());
            // SAFETY: the CPU reported `simd`'s features (checked above); the scalar kernel
            // has no requirement.
            unsafe {
                let d = simd::Dirs::gather(len, |r: usize| rays[r].dir);
                match simd {
                    Simd::Avx2 => Avx2::setup(origin, len, &d, &mut pa, &mut ra, &mut sa),
                    _ => Avx512::setup(origin, len, &d, &mut pa, &mut ra, &mut sa),
                }
                // The scalar kernel's default setup fills no SoA; fill it as Avx512's would.
                Scalar::setup(origin, len, &d, &mut pb, &mut rb, &mut sb);
            }
            for i in 0..len {
                let what = format!("{simd:?} packet {k} ray {i} dir {:?}", rays[i].dir);
                let (a, b) = (&pa[i], &pb[i]);
                assert_eq!((a.kx, a.ky, a.kz), (b.kx, b.ky, b.kz), "{what}");
                for (x, y) in [(a.sx, b.sx), (a.sy, b.sy), (a.sz, b.sz)] {
                    assert_eq!(x.to_bits(), y.to_bits(), "{what}");
                }
                assert_eq!(a.org, b.org, "{what}");
                assert_eq!(ra[i].near, rb[i].near, "{what}");
                for c in 0..3 {
                    assert_eq!(ra[i].inv[c].to_bits(), rb[i].inv[c].to_bits(), "{what}");
                }
                for (a, k) in [b.kx, b.ky, b.kz].into_iter().enumerate() {
                    assert_eq!(sa.axis[a][i], k as i32, "{what} axis {a}");
                }
                let mut s = PacketSoa::new();
                s.set(i % 16, &rb[i], &pb[i]);
                let bit = 1u16 << (i % 16);
                for m in 0..6 {
                    assert_eq!(
                        sa.perm[i / 16][m] & bit,
                        s.perm[0][m] & bit,
                        "{what} perm {m}"
                    );
                }
            }
        }
    }
}

#[test]
fn rays_through_shared_edges_and_vertices_never_miss() {
    let n = 16;
    let mesh = grid(n);
    let centre = mesh.to_local(DVec3::new(f64::from(n) / 2.0, f64::from(n) / 2.0, 0.0));
    let wide = variants(&mesh);
    let mut r = Rng(5);
    let mut count = 0;
    for j in 1..n {
        for i in 1..n {
            // Exact grid points (vertices) and points on the shared edges (horizontal,
            // vertical and diagonal), all exactly representable.
            let v = mesh.to_local(DVec3::new(f64::from(i), f64::from(j), 0.0));
            for target in [
                v,
                v + Vec3::new(0.5, 0.0, 0.0),
                v + Vec3::new(0.0, 0.5, 0.0),
                v + Vec3::new(0.5, 0.5, 0.0),
            ] {
                for _ in 0..4 {
                    let mut origin =
                        target + Vec3::new(r.f() as f32 - 0.5, r.f() as f32 - 0.5, 1.0) * 3.0;
                    if count % 5 == 0 {
                        origin = Vec3::new(target.x, target.y, 2.0); // straight down: two zero components
                    }
                    for dir in [target - origin, (target - origin) * 3.7] {
                        let ray = Ray { origin, dir };
                        for b in &wide {
                            let h = b.closest(&ray, f32::INFINITY);
                            assert!(
                                h.is_some(),
                                "{:?}/{:?} missed {target} from {origin}",
                                b.preset,
                                b.simd
                            );
                            assert!(b.occluded(&ray, f32::INFINITY));
                        }
                        count += 1;
                    }
                }
            }
        }
    }
    assert!(count > 3000);
    // Rays from below too, and rays that stay in the plane (grazing) agree with brute force.
    for k in 0..400 {
        let t = centre + Vec3::new(r.f() as f32 - 0.5, r.f() as f32 - 0.5, 0.0) * 10.0;
        let rays = [
            Ray {
                origin: t - Vec3::new(0.3, 0.2, 1.0),
                dir: Vec3::new(0.3, 0.2, 1.0),
            },
            Ray {
                origin: Vec3::new(t.x, t.y, -5.0),
                dir: Vec3::Z,
            },
            Ray {
                origin: Vec3::new(-20.0, t.y, 0.0),
                dir: Vec3::X,
            },
            Ray {
                origin: Vec3::new(t.x, t.y, 1e-6),
                dir: Vec3::new(1.0, (k as f32).sin(), -1e-7),
            },
        ];
        for ray in rays {
            let want = brute(&mesh, &ray, f32::INFINITY);
            for b in &wide {
                check_same("grid", b.closest(&ray, f32::INFINITY), want);
            }
        }
    }
}

#[test]
fn split_triangles_stay_watertight() {
    // Cells growing quadratically and a tilted surface: the large triangles get pre-split
    // (Quality), and rays at every shared vertex and edge midpoint must still hit.
    let n = 24;
    let mesh = warped_grid(n, |i, j| {
        let (x, y) = (
            f64::from(i * i * i) / 50.0,
            f64::from(j) * 0.7 + f64::from(j * j) / 9.0,
        );
        DVec3::new(x, y, 0.3 * x - 0.2 * y)
    });
    let q = Bvh::build_with(&mesh, BuildPreset::Quality);
    assert!(
        q.refs > mesh.triangle_count(),
        "nothing was split: {} references",
        q.refs
    );
    let wide = variants(&mesh);
    let mut r = Rng(9);
    let mut count = 0;
    let v = |i: u32, j: u32| mesh.vertex(j * (n + 1) + i);
    let nrm = {
        let [a, b, c] = mesh.triangle(0);
        (b - a).cross(c - a).normalize()
    };
    // Interior vertices, and midpoints of interior edges (horizontal, vertical, diagonal).
    for j in 1..n {
        for i in 1..n {
            for target in [
                v(i, j),
                (v(i, j) + v(i + 1, j)) * 0.5,
                (v(i, j) + v(i, j + 1)) * 0.5,
                (v(i, j) + v(i + 1, j + 1)) * 0.5,
            ] {
                for _ in 0..3 {
                    let d = (r.dir() + nrm * 2.0).normalize();
                    let ray = Ray {
                        origin: target + d * 5.0,
                        dir: -d,
                    };
                    for w in &wide {
                        assert!(
                            w.closest(&ray, f32::INFINITY).is_some(),
                            "{:?}/{:?} missed {target}",
                            w.preset,
                            w.simd
                        );
                        assert!(w.occluded(&ray, f32::INFINITY));
                    }
                    count += 1;
                }
            }
        }
    }
    assert!(count > 4000);
}

#[test]
fn t_max_exactly_at_a_hit_is_excluded() {
    let mesh = grid(4);
    let wide = variants(&mesh);
    let c = mesh.to_local(DVec3::new(1.3, 2.6, 0.0));
    let ray = Ray {
        origin: c + Vec3::new(0.1, -0.2, 1.5),
        dir: Vec3::new(-0.1, 0.2, -1.5),
    };
    let t_hit = brute(&mesh, &ray, f32::INFINITY).unwrap().t;
    for b in &wide {
        assert_eq!(b.closest(&ray, f32::INFINITY).map(|h| h.t), Some(t_hit));
        assert_eq!(b.closest(&ray, t_hit), None, "t = t_max must not count");
        assert!(!b.occluded(&ray, t_hit));
        let above = f32::from_bits(t_hit.to_bits() + 1);
        assert_eq!(b.closest(&ray, above).map(|h| h.t), Some(t_hit));
        assert!(b.occluded(&ray, above));
    }
}

#[test]
fn huge_and_tiny_coordinates() {
    for (scale, off) in [
        (1e15, DVec3::ZERO),
        (1e-15, DVec3::ZERO),
        (1e-3, DVec3::splat(1e6)),
        (1e12, DVec3::ZERO),
    ] {
        let mesh = soup(300, scale, off, 17);
        let wide = variants(&mesh);
        let s = (mesh.bounds_max - mesh.bounds_min).max_element();
        let mut r = Rng(23);
        for k in 0..500 {
            let ray = Ray {
                origin: (r.v() - 0.5) * s * 1.2,
                dir: r.dir() * if k % 2 == 0 { 1.0 } else { s },
            };
            let want = brute(&mesh, &ray, f32::INFINITY);
            for b in &wide {
                check_same(
                    &format!("scale {scale}"),
                    b.closest(&ray, f32::INFINITY),
                    want,
                );
            }
        }
    }
}

#[test]
fn batches_agree_with_single_rays() {
    // Obscurance-like rays: origins on the surface, hemisphere directions, short t_max, in
    // packets of one origin, runs of a few rays, and batches mixing origins; batches of 512
    // (8 packets of one origin) exercise runs of packets.
    let mesh = soup(3000, 1.0, DVec3::ZERO, 31);
    let bin = BinaryBvh::build(&mesh);
    let mut r = Rng(3);
    for b in variants(&mesh) {
        for k in 0..60 {
            let [a, bb, c] = mesh.triangle(k * 37 % mesh.triangle_count());
            let nrm = (bb - a).cross(c - a).normalize();
            let origin = crate::backend::offset_origin((a + bb + c) / 3.0, nrm, mesh.radius());
            let len = [64, 1, 3, 4, 17, 100, 512][k % 7];
            let mut rays: Vec<Ray> = (0..len)
                .map(|_| {
                    let d = r.dir();
                    Ray {
                        origin,
                        dir: if d.dot(nrm) < 0.0 { -d } else { d },
                    }
                })
                .collect();
            if k % 5 == 0 {
                rays[len / 2].origin += Vec3::splat(0.01); // a batch mixing origins
            }
            let t_max = [0.5, 2.0, f32::INFINITY][k % 3];
            let mut hits = vec![None; len];
            let mut occ = vec![false; len];
            b.closest_batch(&rays, t_max, &mut hits);
            b.occluded_batch(&rays, t_max, &mut occ);
            for (i, ray) in rays.iter().enumerate() {
                let what = format!("{:?}/{:?} batch {k} ray {i}", b.preset, b.simd);
                let want = bin.closest(ray, t_max);
                check_same(&what, hits[i], want);
                check_same(&what, hits[i], b.closest(ray, t_max));
                assert_eq!(occ[i], want.is_some(), "{what}");
                if let Some(h) = hits[i] {
                    let th = Tri::new(mesh.triangle(h.prim as usize))
                        .intersect(&RayPre::new(ray), f32::INFINITY);
                    assert_eq!(th, Some(h.t), "{what}");
                }
            }
        }
    }
}

/// Rays from one origin given as directions and a trace order (`closest_from`,
/// `distances_from`, `occluded_from`: the bake's calls) get the answers the same rays get as a batch, each at its
/// direction's index, whatever the order: chunks of every length around the packet width,
/// directions in every octant and mixed, orders reversed and interleaved.
#[test]
fn shared_origin_calls_answer_each_direction_as_the_batch_does() {
    let mesh = soup(3000, 1.0, DVec3::ZERO, 41);
    let mut r = Rng(43);
    for b in variants(&mesh) {
        for k in 0..40 {
            let [a, bb, c] = mesh.triangle(k * 53 % mesh.triangle_count());
            let nrm = (bb - a).cross(c - a).normalize();
            let origin = crate::backend::offset_origin((a + bb + c) / 3.0, nrm, mesh.radius());
            let len = [64, 1, 3, 4, 63, 65, 200, 1024][k % 8];
            let dirs: Vec<Vec3> = (0..len)
                .map(|i| {
                    let d = r.dir();
                    // Every fourth call in one hemisphere of one axis (few octants).
                    if k % 4 == 0 {
                        d.with_x(d.x.abs())
                    } else if i % 2 == 0 {
                        d
                    } else {
                        -d
                    }
                })
                .collect();
            let order: Vec<u16> = match k % 3 {
                0 => (0..len as u16).collect(),
                1 => (0..len as u16).rev().collect(),
                _ => (0..len as u16)
                    .step_by(2)
                    .chain((1..len as u16).step_by(2))
                    .collect(),
            };
            let t_max = [0.5, 2.0, f32::INFINITY][k % 3];
            let rays: Vec<Ray> = dirs.iter().map(|&dir| Ray { origin, dir }).collect();
            let (mut want_h, mut want_o) = (vec![None; len], vec![false; len]);
            b.closest_batch(&rays, t_max, &mut want_h);
            b.occluded_batch(&rays, t_max, &mut want_o);
            let (mut hits, mut occ) = (vec![None; len], vec![false; len]);
            b.closest_from(origin, &dirs, &order, t_max, &mut hits);
            b.occluded_from(origin, &dirs, &order, t_max, &mut occ);
            let what = format!("{:?}/{:?} call {k}", b.preset, b.simd);
            for i in 0..len {
                check_same(&format!("{what} dir {i}"), hits[i], want_h[i]);
                assert_eq!(occ[i], want_o[i], "{what} dir {i}");
            }
            // The trait's default (rays built in order, then the batch) agrees too.
            let (mut dh, mut dox) = (vec![None; len], vec![false; len]);
            ViaBatch(&b).closest_from(origin, &dirs, &order, t_max, &mut dh);
            ViaBatch(&b).occluded_from(origin, &dirs, &order, t_max, &mut dox);
            assert_eq!(dh, want_h, "{what}: default closest_from");
            assert_eq!(dox, want_o, "{what}: default occluded_from");
            // Distances: the hit's t bit for bit, +∞ for a miss; ours and the default's.
            let want_t: Vec<u32> = want_h
                .iter()
                .map(|h| h.map_or(f32::INFINITY, |h| h.t).to_bits())
                .collect();
            for via in [&b as &dyn Backend, &ViaBatch(&b)] {
                let mut t = vec![0.0f32; len];
                via.distances_from(origin, &dirs, &order, t_max, &mut t);
                let got: Vec<u32> = t.iter().map(|t| t.to_bits()).collect();
                assert_eq!(got, want_t, "{what}: {} distances_from", via.name());
            }
        }
    }
}

/// A backend with only the batch calls of the one it wraps: the trait's default
/// `closest_from` / `occluded_from` / `distances_from`.
struct ViaBatch<'a>(&'a Bvh);

impl Backend for ViaBatch<'_> {
    fn name(&self) -> &'static str {
        "default"
    }
    fn closest(&self, ray: &Ray, t_max: f32) -> Option<Hit> {
        self.0.closest(ray, t_max)
    }
    fn closest_batch(&self, rays: &[Ray], t_max: f32, out: &mut [Option<Hit>]) {
        self.0.closest_batch(rays, t_max, out)
    }
    fn occluded_batch(&self, rays: &[Ray], t_max: f32, out: &mut [bool]) {
        self.0.occluded_batch(rays, t_max, out)
    }
}

#[test]
fn every_triangle_is_in_exactly_one_leaf_and_boxes_nest() {
    for p in PRESETS {
        // Coincident triangles force the median fallback.
        let mut mesh_pos = Vec::new();
        let mut tris = Vec::new();
        for i in 0..50u32 {
            mesh_pos.extend([DVec3::ZERO, DVec3::X, DVec3::Y]);
            tris.push([3 * i, 3 * i + 1, 3 * i + 2]);
        }
        for mesh in [
            soup(5000, 1.0, DVec3::ZERO, 2),
            Mesh::from_triangles(mesh_pos.clone(), tris.clone()).unwrap(),
        ] {
            let b = Bvh::build_with(&mesh, p);
            let split = p.settings().split_budget > 0.0;
            let mut seen = vec![0u32; mesh.triangle_count()];
            #[allow(clippy::too_many_arguments)]
            fn walk(
                b: &Bvh,
                mesh: &Mesh,
                ni: usize,
                lo: Vec3,
                hi: Vec3,
                seen: &mut [u32],
                depth: usize,
                split: bool,
            ) {
                assert!(depth <= builder::MAX_DEPTH);
                let n = &b.nodes[ni];
                for lane in 0..WIDTH {
                    let c = n.child[lane];
                    if c == EMPTY {
                        continue;
                    }
                    let clo = Vec3::new(n.b[0][lane], n.b[2][lane], n.b[4][lane]);
                    let chi = Vec3::new(n.b[1][lane], n.b[3][lane], n.b[5][lane]);
                    assert!(clo.cmpge(lo).all() && chi.cmple(hi).all());
                    if c & LEAF != 0 {
                        let blk = &b.blocks[(c & !LEAF) as usize];
                        let mut prims: Vec<u32> = blk.prim.to_vec();
                        prims.dedup();
                        for (lane, &p) in blk.prim.iter().enumerate() {
                            let t = mesh.triangle(p as usize);
                            for (j, v) in t.iter().enumerate() {
                                assert_eq!(
                                    Vec3::new(
                                        blk.v[j][0][lane],
                                        blk.v[j][1][lane],
                                        blk.v[j][2][lane]
                                    ),
                                    *v
                                );
                            }
                            // A split triangle's piece may leave out vertices; its box still
                            // overlaps the leaf's.
                            let (tlo, thi) = (t[0].min(t[1]).min(t[2]), t[0].max(t[1]).max(t[2]));
                            assert!(tlo.cmple(chi).all() && thi.cmpge(clo).all());
                            if !split {
                                for v in t {
                                    assert!(v.cmpge(clo).all() && v.cmple(chi).all());
                                }
                            }
                        }
                        for p in prims {
                            seen[p as usize] += 1;
                        }
                    } else {
                        walk(b, mesh, c as usize, clo, chi, seen, depth + 1, split);
                    }
                }
            }
            walk(
                &b,
                &mesh,
                0,
                Vec3::splat(f32::NEG_INFINITY),
                Vec3::splat(f32::INFINITY),
                &mut seen,
                0,
                split,
            );
            // Exactly once, or at least once where triangles may be split.
            assert!(
                seen.iter().all(|&s| s == 1 || (split && s > 1)),
                "{p:?}: {:?}",
                seen.iter().filter(|&&s| s != 1).count()
            );
            assert!(b.bytes() > 0 && b.node_count() > 0);
        }
    }
}

#[test]
fn nearest_lane_is_the_entered_child_with_the_smallest_entry() {
    let near = [0.5, 0.25, f32::INFINITY, 0.25, 0.0, 3.0, 1e-30, 0.25];
    assert_eq!(nearest_lane_of(0b1111_1111, &near), 4);
    assert_eq!(nearest_lane_of(0b1110_1111, &near), 6);
    // Ties go to the lowest lane.
    assert_eq!(nearest_lane_of(0b1000_1010, &near), 1);
    assert_eq!(nearest_lane_of(0b1000_1000, &near), 3);
    assert_eq!(nearest_lane_of(0b0010_0001, &near), 0);
    assert_eq!(nearest_lane_of(0b0010_0000, &near), 5);
}

/// Run one measurement of `OcclusionOrder::Measured`: `nanos(pair, nearest)` is the time of
/// each trial packet of 64 rays; returns the order chosen and checks the packets after the
/// trials use it.
fn measured_choice(t: &mut OrderTrial, nanos: impl Fn(u32, bool) -> u64) -> bool {
    for pair in 0..ORDER_TRIALS {
        for expect in [false, true] {
            let (nearest, trial) = t.next();
            assert!(trial);
            assert_eq!(nearest, expect, "trials alternate, lowest lane first");
            t.record(nearest, nanos(pair, nearest), 64);
        }
    }
    let (chosen, trial) = t.next();
    assert!(!trial);
    for _ in 2 * ORDER_TRIALS + 1..ORDER_PERIOD {
        assert_eq!(t.next(), (chosen, false));
    }
    chosen
}

#[test]
fn measured_order_takes_the_order_faster_on_most_trial_pairs() {
    let mut t = OrderTrial::default();
    assert!(measured_choice(&mut t, |_, nearest| if nearest {
        900
    } else {
        1000
    }));
    // The next period measures again.
    assert!(!measured_choice(&mut t, |_, nearest| if nearest {
        1100
    } else {
        1000
    }));
    // One preempted trial does not decide it: a majority of pairs, not a sum.
    let slow_once = |pair, nearest| match (pair, nearest) {
        (7, true) => 5_000_000,
        (_, true) => 950,
        _ => 1000,
    };
    assert!(measured_choice(&mut t, slow_once));
    // Per ray: a trial packet of fewer rays is compared per ray.
    let mut t = OrderTrial::default();
    for _ in 0..ORDER_TRIALS {
        let (n, _) = t.next();
        t.record(n, 1000, 64);
        let (n, _) = t.next();
        t.record(n, 600, 32);
    }
    assert!(
        !t.next().0,
        "600 ns for 32 rays is slower than 1000 ns for 64"
    );
}
