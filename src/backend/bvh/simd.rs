//! The two inner loops of the wide BVH, once per instruction set: a ray against the eight child
//! boxes of a node, and a ray against the four triangles of a leaf block. The portable scalar
//! kernel is always there and is the reference; the x86-64 kernels are chosen at run time only
//! when the CPU reports their features.
//!
//! Both tests are conservative in the same way as the scalar code: box exits are widened by
//! 2γ₃ (the slab distances are computed as `(plane − o) · inv`, three roundings, no FMA), and
//! the triangle test is the watertight shear test evaluated with exactly the scalar's operations
//! in the scalar's order, so every lane is bit-identical to [`Tri::intersect`](super::triangle::Tri).

use super::triangle::{RayPre, TriBlock};
use super::{Node8, PACKET, WIDEN};
use glam::Vec3;

/// One instruction set's node and leaf tests.
///
/// # Safety
/// The methods may execute instructions of the kernel's instruction set: the caller must make
/// sure the CPU supports it (the scalar kernel has no requirement).
pub(super) trait Kernel {
    /// Per-ray constants of the box test.
    type RayBox: Copy;
    /// # Safety
    /// See the trait.
    unsafe fn ray_box(org: Vec3, inv: Vec3) -> Self::RayBox;
    /// Mask of the children whose boxes the ray enters before `t_max`, and their entry
    /// distances (≥ 0) in `tn`.
    ///
    /// # Safety
    /// See the trait.
    unsafe fn node(n: &Node8, rb: &Self::RayBox, t_max: f32, tn: &mut [f32; 8]) -> u32;
    /// Mask of the lanes of `b` hit in `(0, t_max)`, and their distances in `t`.
    ///
    /// # Safety
    /// See the trait.
    unsafe fn block(b: &TriBlock, r: &RayPre, t_max: f32, t: &mut [f32; 4]) -> u32;
    /// The rays of `active` (all sharing `org`) against the eight children of `n`, each ray
    /// with its own `t[r]`: sets bit `r` of `rays[c]` for every child `c` ray `r` enters, and
    /// `near[c]` to the smallest entry distance into child `c` over those rays. Returns the
    /// mask of children entered by any ray. Per ray, the same arithmetic as [`Kernel::node`].
    ///
    /// # Safety
    /// See the trait.
    unsafe fn node_packet(
        n: &Node8,
        org: Vec3,
        pr: &[PacketRay; PACKET],
        t: &[f32; PACKET],
        active: u64,
        rays: &mut [u64; 8],
        near: &mut [f32; 8],
    ) -> u32;
}

/// Per-ray constants of the packet box test (the origin is shared).
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct PacketRay {
    pub(super) inv: [f32; 3],
    pub(super) near: [usize; 3],
}

impl PacketRay {
    #[inline(always)]
    pub(super) fn new(inv: Vec3) -> PacketRay {
        PacketRay {
            inv: inv.to_array(),
            near: near_planes(inv),
        }
    }
}

/// Per axis, the index in `Node8::b` of the plane a ray with these inverse directions enters
/// a box through (the exit plane is the other one, `^ 1`).
#[inline(always)]
fn near_planes(inv: Vec3) -> [usize; 3] {
    [
        usize::from(inv.x.is_sign_negative()),
        2 + usize::from(inv.y.is_sign_negative()),
        4 + usize::from(inv.z.is_sign_negative()),
    ]
}

/// Portable kernel: plain loops, always correct, used where no SIMD kernel applies.
pub(super) struct Scalar;

#[derive(Clone, Copy)]
pub(super) struct ScalarRayBox {
    org: [f32; 3],
    inv: [f32; 3],
    /// Per axis, the index of the near plane in `Node8::b` (the far one is the other).
    near: [usize; 3],
}

impl Kernel for Scalar {
    type RayBox = ScalarRayBox;

    #[inline(always)]
    unsafe fn ray_box(org: Vec3, inv: Vec3) -> ScalarRayBox {
        ScalarRayBox {
            org: org.to_array(),
            inv: inv.to_array(),
            near: near_planes(inv),
        }
    }

    #[inline(always)]
    unsafe fn node(n: &Node8, rb: &ScalarRayBox, t_max: f32, tn: &mut [f32; 8]) -> u32 {
        let mut mask = 0;
        for lane in 0..8 {
            let mut near = 0.0f32;
            let mut far = t_max;
            for a in 0..3 {
                let i = rb.near[a];
                let tn_a = (n.b[i][lane] - rb.org[a]) * rb.inv[a];
                let tf_a = (n.b[i ^ 1][lane] - rb.org[a]) * rb.inv[a];
                near = near.max(tn_a);
                far = far.min(tf_a);
            }
            tn[lane] = near;
            if near <= far * WIDEN {
                mask |= 1 << lane;
            }
        }
        mask
    }

    #[inline(always)]
    unsafe fn block(b: &TriBlock, r: &RayPre, t_max: f32, t: &mut [f32; 4]) -> u32 {
        b.intersect_scalar(r, t_max, t)
    }

    #[inline(always)]
    unsafe fn node_packet(
        n: &Node8,
        org: Vec3,
        pr: &[PacketRay; PACKET],
        t: &[f32; PACKET],
        active: u64,
        rays: &mut [u64; 8],
        near: &mut [f32; 8],
    ) -> u32 {
        let mut any = 0;
        let mut m = active;
        let mut tn = [0.0; 8];
        while m != 0 {
            let r = m.trailing_zeros() as usize;
            m &= m - 1;
            let rb = ScalarRayBox {
                org: org.to_array(),
                inv: pr[r].inv,
                near: pr[r].near,
            };
            // SAFETY: the scalar kernel has no precondition.
            let mut hit = unsafe { Scalar::node(n, &rb, t[r], &mut tn) };
            any |= hit;
            while hit != 0 {
                let c = hit.trailing_zeros() as usize;
                hit &= hit - 1;
                rays[c] |= 1 << r;
                near[c] = near[c].min(tn[c]);
            }
        }
        any
    }
}

#[cfg(target_arch = "x86_64")]
pub(super) use x86::Avx2;

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::*;
    use crate::backend::bvh::triangle::gamma;
    use std::arch::x86_64::*;

    /// AVX2: eight boxes in one 256-bit register per plane, four triangles in 128-bit ones.
    pub(in crate::backend::bvh) struct Avx2;

    #[derive(Clone, Copy)]
    pub(in crate::backend::bvh) struct Avx2RayBox {
        org: [__m256; 3],
        inv: [__m256; 3],
        near: [usize; 3],
    }

    impl Kernel for Avx2 {
        type RayBox = Avx2RayBox;

        #[inline(always)]
        unsafe fn ray_box(org: Vec3, inv: Vec3) -> Avx2RayBox {
            // SAFETY: the caller guarantees AVX (trait contract); set1 only broadcasts.
            unsafe {
                Avx2RayBox {
                    org: [
                        _mm256_set1_ps(org.x),
                        _mm256_set1_ps(org.y),
                        _mm256_set1_ps(org.z),
                    ],
                    inv: [
                        _mm256_set1_ps(inv.x),
                        _mm256_set1_ps(inv.y),
                        _mm256_set1_ps(inv.z),
                    ],
                    near: near_planes(inv),
                }
            }
        }

        #[inline(always)]
        unsafe fn node(n: &Node8, rb: &Avx2RayBox, t_max: f32, tn: &mut [f32; 8]) -> u32 {
            // SAFETY: the caller guarantees AVX2 (trait contract). `Node8` is 32-byte aligned and
            // each `b[i]` is 8 f32 at a multiple of 32 bytes, so the aligned loads are in bounds;
            // `tn` is 8 f32, written with an unaligned store.
            unsafe {
                macro_rules! slab {
                    ($a:expr) => {{
                        let i = rb.near[$a];
                        let lo = _mm256_load_ps(n.b[i].as_ptr());
                        let hi = _mm256_load_ps(n.b[i ^ 1].as_ptr());
                        (
                            _mm256_mul_ps(_mm256_sub_ps(lo, rb.org[$a]), rb.inv[$a]),
                            _mm256_mul_ps(_mm256_sub_ps(hi, rb.org[$a]), rb.inv[$a]),
                        )
                    }};
                }
                let (nx, fx) = slab!(0);
                let (ny, fy) = slab!(1);
                let (nz, fz) = slab!(2);
                // max/min return the second operand on NaN: keep the constants second.
                let near = _mm256_max_ps(
                    _mm256_max_ps(nx, ny),
                    _mm256_max_ps(nz, _mm256_setzero_ps()),
                );
                let far = _mm256_min_ps(
                    _mm256_min_ps(fx, fy),
                    _mm256_min_ps(fz, _mm256_set1_ps(t_max)),
                );
                let far = _mm256_mul_ps(far, _mm256_set1_ps(WIDEN));
                _mm256_storeu_ps(tn.as_mut_ptr(), near);
                _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(near, far)) as u32
            }
        }

        #[inline(always)]
        unsafe fn block(b: &TriBlock, r: &RayPre, t_max: f32, t: &mut [f32; 4]) -> u32 {
            // SAFETY: the caller guarantees AVX2, which implies SSE4.1 (trait contract).
            unsafe { block_sse(b, r, t_max, t) }
        }

        #[inline(always)]
        unsafe fn node_packet(
            n: &Node8,
            org: Vec3,
            pr: &[PacketRay; PACKET],
            t: &[f32; PACKET],
            active: u64,
            rays: &mut [u64; 8],
            near: &mut [f32; 8],
        ) -> u32 {
            // SAFETY: the caller guarantees AVX2 (trait contract). The node's planes are
            // 32-byte aligned (aligned loads in bounds); `rays` (8 u64) and `near` (8 f32) are
            // read and written whole with unaligned loads and stores.
            unsafe {
                // `plane − o` is shared by all the rays: only the products are per ray.
                let o = [
                    _mm256_set1_ps(org.x),
                    _mm256_set1_ps(org.y),
                    _mm256_set1_ps(org.z),
                ];
                macro_rules! rel {
                    ($i:expr) => {
                        _mm256_sub_ps(_mm256_load_ps(n.b[$i].as_ptr()), o[$i / 2])
                    };
                }
                let d: [__m256; 6] = [rel!(0), rel!(1), rel!(2), rel!(3), rel!(4), rel!(5)];
                let zero = _mm256_setzero_ps();
                let widen = _mm256_set1_ps(WIDEN);
                let inf = _mm256_set1_ps(f32::INFINITY);
                let mut nmin = _mm256_loadu_ps(near.as_ptr());
                let mut lo = _mm256_loadu_si256(rays.as_ptr().cast());
                let mut hi = _mm256_loadu_si256(rays.as_ptr().add(4).cast());
                let mut any = 0u32;
                let mut m = active;
                while m != 0 {
                    let r = m.trailing_zeros() as usize;
                    m &= m - 1;
                    let p = &pr[r];
                    let ix = _mm256_set1_ps(p.inv[0]);
                    let iy = _mm256_set1_ps(p.inv[1]);
                    let iz = _mm256_set1_ps(p.inv[2]);
                    let nx = _mm256_mul_ps(d[p.near[0]], ix);
                    let fx = _mm256_mul_ps(d[p.near[0] ^ 1], ix);
                    let ny = _mm256_mul_ps(d[p.near[1]], iy);
                    let fy = _mm256_mul_ps(d[p.near[1] ^ 1], iy);
                    let nz = _mm256_mul_ps(d[p.near[2]], iz);
                    let fz = _mm256_mul_ps(d[p.near[2] ^ 1], iz);
                    let tn = _mm256_max_ps(_mm256_max_ps(nx, ny), _mm256_max_ps(nz, zero));
                    let tf = _mm256_min_ps(
                        _mm256_min_ps(fx, fy),
                        _mm256_min_ps(fz, _mm256_set1_ps(t[r])),
                    );
                    let hit = _mm256_cmp_ps::<_CMP_LE_OQ>(tn, _mm256_mul_ps(tf, widen));
                    any |= _mm256_movemask_ps(hit) as u32;
                    nmin = _mm256_min_ps(nmin, _mm256_blendv_ps(inf, tn, hit));
                    // Transpose: bit r into the 64-bit ray mask of every child hit.
                    let bit = _mm256_set1_epi64x(1i64 << r);
                    let h = _mm256_castps_si256(hit);
                    lo = _mm256_or_si256(
                        lo,
                        _mm256_and_si256(bit, _mm256_cvtepi32_epi64(_mm256_castsi256_si128(h))),
                    );
                    hi = _mm256_or_si256(
                        hi,
                        _mm256_and_si256(
                            bit,
                            _mm256_cvtepi32_epi64(_mm256_extracti128_si256::<1>(h)),
                        ),
                    );
                }
                _mm256_storeu_ps(near.as_mut_ptr(), nmin);
                _mm256_storeu_si256(rays.as_mut_ptr().cast(), lo);
                _mm256_storeu_si256(rays.as_mut_ptr().add(4).cast(), hi);
                any
            }
        }
    }

    /// The watertight test of `Tri::intersect` on four lanes: the same operations in the same
    /// order (no FMA: a fused `a·b − c·d` would break the antisymmetry of shared edges), ordered
    /// comparisons where the scalar code has `<`, `>`, `==`, and unordered ones where it negates.
    /// Lanes where an edge function is exactly zero take the scalar path with its f64 fallback.
    ///
    /// # Safety
    /// The CPU must support SSE4.1.
    #[inline(always)]
    unsafe fn block_sse(b: &TriBlock, r: &RayPre, t_max: f32, t: &mut [f32; 4]) -> u32 {
        // SAFETY: the caller guarantees SSE4.1. `TriBlock` is 16-byte aligned and every
        // `v[j][k]` is 4 f32 at a multiple of 16 bytes, so the aligned loads are in bounds;
        // `t` is 4 f32, written with an unaligned store.
        unsafe {
            let (kx, ky, kz) = (r.kx, r.ky, r.kz);
            let (ox, oy, oz) = (
                _mm_set1_ps(r.org[kx]),
                _mm_set1_ps(r.org[ky]),
                _mm_set1_ps(r.org[kz]),
            );
            let (sx, sy, sz) = (_mm_set1_ps(r.sx), _mm_set1_ps(r.sy), _mm_set1_ps(r.sz));
            macro_rules! shear {
                ($j:expr) => {{
                    let v = &b.v[$j];
                    let pz = _mm_sub_ps(_mm_load_ps(v[kz].as_ptr()), oz);
                    let px = _mm_add_ps(
                        _mm_sub_ps(_mm_load_ps(v[kx].as_ptr()), ox),
                        _mm_mul_ps(sx, pz),
                    );
                    let py = _mm_add_ps(
                        _mm_sub_ps(_mm_load_ps(v[ky].as_ptr()), oy),
                        _mm_mul_ps(sy, pz),
                    );
                    (px, py, pz)
                }};
            }
            let (p0x, p0y, p0z) = shear!(0);
            let (p1x, p1y, p1z) = shear!(1);
            let (p2x, p2y, p2z) = shear!(2);
            let e0 = _mm_sub_ps(_mm_mul_ps(p1x, p2y), _mm_mul_ps(p1y, p2x));
            let e1 = _mm_sub_ps(_mm_mul_ps(p2x, p0y), _mm_mul_ps(p2y, p0x));
            let e2 = _mm_sub_ps(_mm_mul_ps(p0x, p1y), _mm_mul_ps(p0y, p1x));
            let zero = _mm_setzero_ps();
            let any_zero = _mm_or_ps(
                _mm_or_ps(
                    _mm_cmp_ps::<_CMP_EQ_OQ>(e0, zero),
                    _mm_cmp_ps::<_CMP_EQ_OQ>(e1, zero),
                ),
                _mm_cmp_ps::<_CMP_EQ_OQ>(e2, zero),
            );
            if _mm_movemask_ps(any_zero) != 0 {
                return b.intersect_scalar(r, t_max, t);
            }
            let neg = _mm_or_ps(
                _mm_or_ps(
                    _mm_cmp_ps::<_CMP_LT_OQ>(e0, zero),
                    _mm_cmp_ps::<_CMP_LT_OQ>(e1, zero),
                ),
                _mm_cmp_ps::<_CMP_LT_OQ>(e2, zero),
            );
            let pos = _mm_or_ps(
                _mm_or_ps(
                    _mm_cmp_ps::<_CMP_GT_OQ>(e0, zero),
                    _mm_cmp_ps::<_CMP_GT_OQ>(e1, zero),
                ),
                _mm_cmp_ps::<_CMP_GT_OQ>(e2, zero),
            );
            let mut reject = _mm_and_ps(neg, pos);
            let det = _mm_add_ps(_mm_add_ps(e0, e1), e2);
            reject = _mm_or_ps(reject, _mm_cmp_ps::<_CMP_EQ_OQ>(det, zero));
            let (p0z, p1z, p2z) = (
                _mm_mul_ps(p0z, sz),
                _mm_mul_ps(p1z, sz),
                _mm_mul_ps(p2z, sz),
            );
            let ts = _mm_add_ps(
                _mm_add_ps(_mm_mul_ps(e0, p0z), _mm_mul_ps(e1, p1z)),
                _mm_mul_ps(e2, p2z),
            );
            let tmax = _mm_set1_ps(t_max);
            let tmax_det = _mm_mul_ps(tmax, det);
            let bad_neg = _mm_and_ps(
                _mm_cmp_ps::<_CMP_LT_OQ>(det, zero),
                _mm_or_ps(
                    _mm_cmp_ps::<_CMP_GE_OQ>(ts, zero),
                    _mm_cmp_ps::<_CMP_LT_OQ>(ts, tmax_det),
                ),
            );
            let bad_pos = _mm_and_ps(
                _mm_cmp_ps::<_CMP_GT_OQ>(det, zero),
                _mm_or_ps(
                    _mm_cmp_ps::<_CMP_LE_OQ>(ts, zero),
                    _mm_cmp_ps::<_CMP_GT_OQ>(ts, tmax_det),
                ),
            );
            reject = _mm_or_ps(reject, _mm_or_ps(bad_neg, bad_pos));
            if _mm_movemask_ps(reject) == 0xf {
                return 0;
            }
            let inv_det = _mm_div_ps(_mm_set1_ps(1.0), det);
            let tt = _mm_mul_ps(ts, inv_det);
            // `!(t < t_max)` rejects: keep lanes where the ordered `<` holds.
            let mut ok = _mm_andnot_ps(reject, _mm_cmp_ps::<_CMP_LT_OQ>(tt, tmax));
            let abs_mask = _mm_castsi128_ps(_mm_set1_epi32(0x7fff_ffff));
            macro_rules! abs {
                ($x:expr) => {
                    _mm_and_ps($x, abs_mask)
                };
            }
            // NaN can only come from overflow (|coordinates| ≳ 1e19), in lanes already rejected.
            macro_rules! max3 {
                ($a:expr, $b:expr, $c:expr) => {
                    _mm_max_ps($c, _mm_max_ps($b, $a))
                };
            }
            let max_zt = max3!(abs!(p0z), abs!(p1z), abs!(p2z));
            let delta_z = _mm_mul_ps(_mm_set1_ps(gamma(3)), max_zt);
            let max_xt = max3!(abs!(p0x), abs!(p1x), abs!(p2x));
            let max_yt = max3!(abs!(p0y), abs!(p1y), abs!(p2y));
            let g5 = _mm_set1_ps(gamma(5));
            let delta_x = _mm_mul_ps(g5, _mm_add_ps(max_xt, max_zt));
            let delta_y = _mm_mul_ps(g5, _mm_add_ps(max_yt, max_zt));
            let delta_e = _mm_mul_ps(
                _mm_set1_ps(2.0),
                _mm_add_ps(
                    _mm_add_ps(
                        _mm_mul_ps(_mm_mul_ps(_mm_set1_ps(gamma(2)), max_xt), max_yt),
                        _mm_mul_ps(delta_y, max_xt),
                    ),
                    _mm_mul_ps(delta_x, max_yt),
                ),
            );
            let max_e = max3!(abs!(e0), abs!(e1), abs!(e2));
            let sum = _mm_add_ps(
                _mm_add_ps(
                    _mm_mul_ps(_mm_mul_ps(_mm_set1_ps(gamma(3)), max_e), max_zt),
                    _mm_mul_ps(delta_e, max_zt),
                ),
                _mm_mul_ps(delta_z, max_e),
            );
            let delta_t = _mm_mul_ps(_mm_mul_ps(_mm_set1_ps(3.0), sum), abs!(inv_det));
            // Within `delta_t` the f32 distance is not trusted: those lanes take the scalar
            // test, which recomputes the distance in f64 (long slivers have genuine hits there).
            let uncertain =
                _mm_movemask_ps(_mm_and_ps(ok, _mm_cmp_ps::<_CMP_LE_OQ>(tt, delta_t))) as u32;
            ok = _mm_and_ps(ok, _mm_cmp_ps::<_CMP_NLE_UQ>(tt, delta_t));
            _mm_storeu_ps(t.as_mut_ptr(), tt);
            let mut mask = _mm_movemask_ps(ok) as u32;
            if uncertain != 0 {
                for lane in 0..4 {
                    if uncertain & (1 << lane) != 0 {
                        if let Some(th) = b.tri(lane).intersect(r, t_max) {
                            t[lane] = th;
                            mask |= 1 << lane;
                        }
                    }
                }
            }
            mask
        }
    }
}
