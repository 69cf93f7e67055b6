//! The two inner loops of the wide BVH, once per instruction set: a ray against the eight child
//! boxes of a node, and a ray against the four triangles of a leaf block. The portable scalar
//! kernel is always there and is the reference; the x86-64 kernels are chosen at run time only
//! when the CPU reports their features.
//!
//! The vector kernels add transposed packet tests, for the batches of rays sharing an origin:
//! one triangle against eight (AVX2) or sixteen (AVX-512) rays per instruction, and on
//! AVX-512 one child box against sixteen rays, with the rays' constants in
//! structure-of-arrays form ([`PacketSoa`]) computed eight or sixteen rays at a time. Lane for
//! lane they perform the per-ray tests' operations, so every ray gets the same answer either
//! way; the triangle test's arithmetic is written once for both widths (`shear_test`).
//!
//! Both tests are conservative in the same way as the scalar code: box exits are widened by
//! 2γ₃ (the slab distances are computed as `(plane − o) · inv`, three roundings, no FMA), and
//! the triangle test is the watertight shear test evaluated with exactly the scalar's operations
//! in the scalar's order, so every lane is bit-identical to [`Tri::intersect`](super::triangle::Tri).

use super::triangle::{RayPre, TriBlock};
use super::{EMPTY, Node8, PACKET, WIDEN};
use glam::Vec3;

/// A packet's directions, structure of arrays (64-byte aligned rows for the vector
/// set-ups); lanes past the packet hold 1.0, which divides without exceptions.
#[repr(C, align(64))]
pub(super) struct Dirs(pub(super) [[f32; PACKET]; 3]);

impl Dirs {
    /// Lane `r` along `dir(r)` for `r < n` (at most [`PACKET`]).
    #[inline(always)]
    pub(super) fn gather(n: usize, dir: impl Fn(usize) -> Vec3) -> Dirs {
        let mut d = Dirs([[1.0; PACKET]; 3]);
        for r in 0..n.min(PACKET) {
            let v = dir(r);
            d.0[0][r] = v.x;
            d.0[1][r] = v.y;
            d.0[2][r] = v.z;
        }
        d
    }

    /// Lane `r`'s direction.
    #[inline(always)]
    pub(super) fn get(&self, r: usize) -> Vec3 {
        Vec3::new(self.0[0][r], self.0[1][r], self.0[2][r])
    }
}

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
    /// With `ANY` (occlusion: the traversal orders no children) `near` may be left as it was.
    ///
    /// # Safety
    /// See the trait.
    unsafe fn node_packet<const ANY: bool>(
        n: &Node8,
        org: Vec3,
        pr: &[PacketRay; PACKET],
        t: &[f32; PACKET],
        active: u64,
        rays: &mut [u64; 8],
        near: &mut [f32; 8],
    ) -> u32;
    /// Whether [`Kernel::node_packet_soa`] is worth calling when at least this many rays are
    /// active (`usize::MAX`: never; the default).
    const SOA_MIN_RAYS: usize = usize::MAX;
    /// [`Kernel::node_packet`] transposed: each child's box against many rays per instruction,
    /// the rays' inverse directions read from `soa`. The same results bit for bit, except that
    /// with `ANY` (occlusion: the traversal orders no children) `near` may be left as it was.
    ///
    /// # Safety
    /// See the trait.
    // Eight arguments on purpose: the signature mirrors the packet traversal's state (node,
    // origin, per-ray constants in both layouts, limits, active rays, the two outputs).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    unsafe fn node_packet_soa<const ANY: bool>(
        n: &Node8,
        org: Vec3,
        pr: &[PacketRay; PACKET],
        _soa: &PacketSoa,
        t: &[f32; PACKET],
        active: u64,
        rays: &mut [u64; 8],
        near: &mut [f32; 8],
    ) -> u32 {
        // SAFETY: the caller upholds the trait contract.
        unsafe { Self::node_packet::<ANY>(n, org, pr, t, active, rays, near) }
    }
    /// The per-ray constants of a packet of `n` rays (at most [`PACKET`]) from `org`, lane
    /// `r` along `d.get(r)`: `pre[r]`, `pr[r]` and, where the kernel uses it, `soa`. The
    /// default is the scalar code ([`RayPre::new`], [`PacketRay::new`]); a kernel may compute
    /// the same values in SIMD.
    ///
    /// # Safety
    /// See the trait.
    #[inline(always)]
    unsafe fn setup(
        org: Vec3,
        n: usize,
        d: &Dirs,
        pre: &mut [RayPre; PACKET],
        pr: &mut [PacketRay; PACKET],
        soa: &mut PacketSoa,
    ) {
        let soa_used = Self::SOA_MIN_RAYS <= PACKET || Self::LEAF_SOA_MIN_RAYS <= PACKET;
        for r in 0..n.min(PACKET) {
            let ray = &super::Ray {
                origin: org,
                dir: d.get(r),
            };
            pre[r] = RayPre::new(ray);
            pr[r] = PacketRay::new(super::inv_dir(ray.dir));
            if soa_used {
                soa.set(r, &pr[r], &pre[r]);
            }
        }
    }
    /// Whether [`Kernel::block_packet_soa`] is worth calling when at least this many rays
    /// reach a leaf (`usize::MAX`: never; the default).
    const LEAF_SOA_MIN_RAYS: usize = usize::MAX;
    /// The rays of `active` (sharing `org`) against the triangles of `b`, each triangle
    /// against many rays per instruction, in lane order; a ray's `t[r]`/`prim[r]` are
    /// replaced by a strictly nearer hit. Returns the mask of rays hit. Per (ray, triangle),
    /// the same arithmetic as [`Kernel::block`], so the results are those of the per-ray loop.
    /// With `ANY` (occlusion) a ray hit by one triangle is not tested against the rest: the
    /// mask is the same, but `t[r]`/`prim[r]` are then those of a hit, not the nearest.
    ///
    /// # Safety
    /// See the trait.
    #[inline(always)]
    unsafe fn block_packet_soa<const ANY: bool>(
        b: &TriBlock,
        org: Vec3,
        pre: &[RayPre; PACKET],
        soa: &PacketSoa,
        t: &mut [f32; PACKET],
        prim: &mut [u32; PACKET],
        active: u64,
    ) -> u64 {
        let _ = (org, soa);
        // SAFETY: the caller upholds the trait contract.
        unsafe { Self::block_each(b, pre, t, prim, active) }
    }
    /// The rays of `active` against `b` one at a time ([`Kernel::block`]): a ray's
    /// `t[r]`/`prim[r]` are replaced by its nearest hit in the block. Returns the mask of rays
    /// hit. What the packet traversal does where few rays reach a leaf, and the default of
    /// [`Kernel::block_packet_soa`].
    ///
    /// # Safety
    /// See the trait.
    #[inline(always)]
    unsafe fn block_each(
        b: &TriBlock,
        pre: &[RayPre; PACKET],
        t: &mut [f32; PACKET],
        prim: &mut [u32; PACKET],
        active: u64,
    ) -> u64 {
        let mut hit = 0;
        let mut tl = [0.0f32; 4];
        let mut m = active;
        while m != 0 {
            let r = m.trailing_zeros() as usize;
            m &= m - 1;
            // SAFETY: the caller upholds the trait contract.
            let lanes = unsafe { Self::block(b, &pre[r], t[r], &mut tl) };
            if lanes != 0 {
                let best = super::nearest_lane(lanes, &tl);
                t[r] = tl[best];
                prim[r] = b.prim[best];
                hit |= 1 << r;
            }
        }
        hit
    }
}

/// The packet's per-ray constants, structure of arrays (one lane per ray): inverse directions
/// for the box test, and the shear constants and axis permutation of the watertight triangle
/// test (`RayPre`), the permutation as bit masks per group of 16 rays.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(64))]
pub(super) struct PacketSoa {
    pub(super) inv: [[f32; PACKET]; 3],
    /// `sx`, `sy`, `sz`.
    pub(super) shear: [[f32; PACKET]; 3],
    /// The permutation (kx, ky, kz) of each ray as lane indices (the AVX2 transposed test
    /// picks each ray's vertex components with one variable permute).
    pub(super) axis: [[i32; PACKET]; 3],
    /// Per group of 16 rays: bit r of `[2a]` is set where axis `a` of the permutation
    /// (kx, ky, kz) of ray r is 1, of `[2a + 1]` where it is 2.
    pub(super) perm: [[u16; 6]; PACKET / 16],
}

impl PacketSoa {
    pub(super) fn new() -> PacketSoa {
        PacketSoa {
            inv: [[1.0; PACKET]; 3],
            shear: [[1.0; PACKET]; 3],
            perm: [[0; 6]; PACKET / 16],
            axis: [[0; PACKET]; 3],
        }
    }

    /// Record ray `r`.
    #[inline(always)]
    pub(super) fn set(&mut self, r: usize, p: &PacketRay, pre: &RayPre) {
        for a in 0..3 {
            self.inv[a][r] = p.inv[a];
        }
        self.shear[0][r] = pre.sx;
        self.shear[1][r] = pre.sy;
        self.shear[2][r] = pre.sz;
        let (g, bit) = (r / 16, 1u16 << (r % 16));
        // Lanes are rewritten packet after packet (`PacketState`): clear this one first.
        for m in &mut self.perm[g] {
            *m &= !bit;
        }
        for (a, k) in [pre.kx, pre.ky, pre.kz].into_iter().enumerate() {
            self.axis[a][r] = k as i32;
            if k == 1 {
                self.perm[g][2 * a] |= bit;
            } else if k == 2 {
                self.perm[g][2 * a + 1] |= bit;
            }
        }
    }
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
        for (lane, tn_lane) in tn.iter_mut().enumerate() {
            let mut near = 0.0f32;
            let mut far = t_max;
            for a in 0..3 {
                let i = rb.near[a];
                let tn_a = (n.b[i][lane] - rb.org[a]) * rb.inv[a];
                let tf_a = (n.b[i ^ 1][lane] - rb.org[a]) * rb.inv[a];
                near = near.max(tn_a);
                far = far.min(tf_a);
            }
            *tn_lane = near;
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
    unsafe fn node_packet<const ANY: bool>(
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
pub(super) use x86::{Avx2, Avx512};

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::*;
    use crate::backend::bvh::triangle::gamma;
    use std::arch::x86_64::*;

    /// The rest of a vector set-up for its `count` rays from `at` on: the permutation in
    /// `soa.perm` and `soa.axis`, and `pre`/`pr` per ray from the shear and inverse
    /// directions already in `soa`. `kz0`/`kz1`: bit `i` set where ray `at + i` has `kz` = 0 / 1.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn fill_rays(
        org: Vec3,
        d: &Dirs,
        at: usize,
        count: usize,
        kz0: u16,
        kz1: u16,
        pre: &mut [RayPre; PACKET],
        pr: &mut [PacketRay; PACKET],
        soa: &mut PacketSoa,
    ) {
        let lanes = if count >= 16 {
            u16::MAX
        } else {
            (1u16 << count) - 1
        };
        let (kz0, kz1) = (kz0 & lanes, kz1 & lanes);
        let kz2 = !(kz0 | kz1) & lanes;
        // Bit r of [2a] / [2a + 1]: axis a of the permutation is 1 / 2.
        let shift = at % 16;
        let keep = !(lanes << shift);
        for (m, v) in soa.perm[at / 16]
            .iter_mut()
            .zip([kz0, kz1, kz2, kz0, kz1, kz2])
        {
            *m = (*m & keep) | (v << shift);
        }
        for i in 0..count {
            let r = at + i;
            let bit = 1u16 << i;
            let kz = if kz0 & bit != 0 {
                0
            } else if kz1 & bit != 0 {
                1
            } else {
                2
            };
            let kx = (kz + 1) % 3;
            let ky = (kx + 1) % 3;
            for (a, k) in [kx, ky, kz].into_iter().enumerate() {
                soa.axis[a][r] = k as i32;
            }
            let inv = [soa.inv[0][r], soa.inv[1][r], soa.inv[2][r]];
            pr[r] = PacketRay::new(Vec3::from_array(inv));
            pre[r] = RayPre {
                org,
                dir: Vec3::new(d.0[0][r], d.0[1][r], d.0[2][r]),
                kx,
                ky,
                kz,
                sx: soa.shear[0][r],
                sy: soa.shear[1][r],
                sz: soa.shear[2][r],
            };
        }
    }

    /// AVX2: eight boxes in one 256-bit register per plane, four triangles in 128-bit ones;
    /// for packets, the set-up 8 rays at a time and one triangle against 8 rays at a time.
    pub(in crate::backend::bvh) struct Avx2;

    #[derive(Clone, Copy)]
    pub(in crate::backend::bvh) struct Avx2RayBox {
        org: [__m256; 3],
        inv: [__m256; 3],
        near: [usize; 3],
    }

    impl Kernel for Avx2 {
        type RayBox = Avx2RayBox;
        const LEAF_SOA_MIN_RAYS: usize = AVX2_LEAF_SOA_MIN;
        const SOA_MIN_RAYS: usize = AVX2_SOA_MIN;

        /// One child box against 8 rays per instruction, groups of rays outside and children
        /// inside, as the AVX-512 kernel's (its comments hold here).
        #[inline(always)]
        unsafe fn node_packet_soa<const ANY: bool>(
            n: &Node8,
            org: Vec3,
            _pr: &[PacketRay; PACKET],
            soa: &PacketSoa,
            t: &[f32; PACKET],
            active: u64,
            rays: &mut [u64; 8],
            near: &mut [f32; 8],
        ) -> u32 {
            // SAFETY: the caller guarantees AVX2 (trait contract). The node's planes are
            // 32-byte aligned; `soa` rows are 64-byte aligned and each group `8 g .. 8 g + 8`
            // is in bounds, so the aligned loads are valid; `t` is read unaligned in bounds.
            unsafe {
                let (rel, used) = child_planes(n, org);
                let mut cm = [0u64; 8];
                let mut nv = [_mm256_set1_ps(f32::INFINITY); 8];
                for g in 0..PACKET / 8 {
                    let gm = (active >> (8 * g)) as u8;
                    if gm == 0 {
                        continue;
                    }
                    let at = 8 * g;
                    let live = lane_mask(gm);
                    let ix = _mm256_load_ps(soa.inv[0].as_ptr().add(at));
                    let iy = _mm256_load_ps(soa.inv[1].as_ptr().add(at));
                    let iz = _mm256_load_ps(soa.inv[2].as_ptr().add(at));
                    let tg = _mm256_loadu_ps(t.as_ptr().add(at));
                    let mut left = used;
                    while left != 0 {
                        let c = left.trailing_zeros() as usize;
                        left &= left - 1;
                        let (tn, far) = child_slab(&rel, c, [ix, iy, iz], tg);
                        let hit = _mm256_and_ps(live, _mm256_cmp_ps::<_CMP_LE_OQ>(tn, far));
                        cm[c] |= u64::from(_mm256_movemask_ps(hit) as u8) << at;
                        if !ANY {
                            nv[c] = _mm256_min_ps(
                                nv[c],
                                _mm256_blendv_ps(_mm256_set1_ps(f32::INFINITY), tn, hit),
                            );
                        }
                    }
                }
                let mut any = 0u32;
                for c in 0..8 {
                    if cm[c] != 0 {
                        rays[c] |= cm[c];
                        if !ANY {
                            let v = nv[c];
                            let m = _mm_min_ps(
                                _mm256_castps256_ps128(v),
                                _mm256_extractf128_ps::<1>(v),
                            );
                            let m = _mm_min_ps(m, _mm_movehl_ps(m, m));
                            let m = _mm_min_ss(m, _mm_shuffle_ps::<1>(m, m));
                            near[c] = near[c].min(_mm_cvtss_f32(m));
                        }
                        any |= 1 << c;
                    }
                }
                any
            }
        }

        /// Each triangle of the block against 8 rays per instruction ([`tri_rays8`]).
        #[inline(always)]
        unsafe fn block_packet_soa<const ANY: bool>(
            b: &TriBlock,
            org: Vec3,
            pre: &[RayPre; PACKET],
            soa: &PacketSoa,
            t: &mut [f32; PACKET],
            prim: &mut [u32; PACKET],
            active: u64,
        ) -> u64 {
            let mut hit = 0u64;
            for lane in 0..4 {
                // Padding lanes repeat the previous triangle: nothing nearer to find.
                if lane > 0 && b.prim[lane] == b.prim[lane - 1] {
                    continue;
                }
                // Occlusion: a ray one triangle hit is done, and so is the block once every
                // ray is.
                let live = if ANY { active & !hit } else { active };
                if live == 0 {
                    break;
                }
                // SAFETY: the caller guarantees AVX2 (trait contract); SSE only builds the
                // vertex vectors.
                let rel = unsafe {
                    let o = _mm_set_ps(0.0, org.z, org.y, org.x);
                    macro_rules! rel {
                        ($j:expr) => {
                            _mm_sub_ps(
                                _mm_set_ps(
                                    0.0,
                                    b.v[$j][2][lane],
                                    b.v[$j][1][lane],
                                    b.v[$j][0][lane],
                                ),
                                o,
                            )
                        };
                    }
                    [rel!(0), rel!(1), rel!(2)]
                };
                for g in 0..PACKET / 8 {
                    let gm = (live >> (8 * g)) as u8;
                    if gm == 0 {
                        continue;
                    }
                    let at = 8 * g;
                    // SAFETY: as above; `at + 8 ≤ PACKET`, so the 8-lane loads and stores
                    // of `t` and `prim` are in bounds.
                    let (ok, slow) = unsafe {
                        let (ok, slow, tt) = tri_rays8(&rel, soa, t, at, gm);
                        let okb = _mm256_movemask_ps(ok) as u8;
                        if okb != 0 {
                            // Blends, not masked stores (slow on AMD): the other lanes are
                            // written back as they were.
                            let tp = t.as_mut_ptr().add(at);
                            _mm256_storeu_ps(tp, _mm256_blendv_ps(_mm256_loadu_ps(tp), tt, ok));
                            let pp = prim.as_mut_ptr().add(at).cast::<__m256i>();
                            let id = _mm256_castsi256_ps(_mm256_set1_epi32(b.prim[lane] as i32));
                            let old = _mm256_castsi256_ps(_mm256_loadu_si256(pp));
                            _mm256_storeu_si256(
                                pp,
                                _mm256_castps_si256(_mm256_blendv_ps(old, id, ok)),
                            );
                        }
                        (okb, slow)
                    };
                    hit |= u64::from(ok) << at;
                    hit |= scalar_lanes(b, lane, pre, t, prim, at, u64::from(slow));
                }
            }
            hit
        }

        /// [`RayPre::new`] and [`super::inv_dir`] on 8 rays at a time, as the AVX-512 set-up
        /// does on 16: the dominant axis by comparisons and blends instead of two
        /// unpredictable branches, the six divisions per ray in vector form (the same IEEE
        /// operations, so the same bits).
        #[inline(always)]
        unsafe fn setup(
            org: Vec3,
            n: usize,
            d: &Dirs,
            pre: &mut [RayPre; PACKET],
            pr: &mut [PacketRay; PACKET],
            soa: &mut PacketSoa,
        ) {
            let n = n.min(PACKET);
            for g in 0..n.div_ceil(8) {
                let at = 8 * g;
                // SAFETY: the caller guarantees AVX2 (trait contract); the rows of `d` and
                // `soa` are 64-byte aligned and `at + 8 ≤ PACKET` with `at` a multiple of 8,
                // so the aligned loads and stores are in bounds.
                let (kz0, kz1) = unsafe {
                    let dx = _mm256_load_ps(d.0[0].as_ptr().add(at));
                    let dy = _mm256_load_ps(d.0[1].as_ptr().add(at));
                    let dz = _mm256_load_ps(d.0[2].as_ptr().add(at));
                    let sign = _mm256_set1_ps(-0.0);
                    let (ax, ay, az) = (
                        _mm256_andnot_ps(sign, dx),
                        _mm256_andnot_ps(sign, dy),
                        _mm256_andnot_ps(sign, dz),
                    );
                    // kz = 0 if ax > ay && ax > az; 1 if !(ax > ay) && ay > az; else 2.
                    let xy = _mm256_cmp_ps::<_CMP_GT_OQ>(ax, ay);
                    let xz = _mm256_cmp_ps::<_CMP_GT_OQ>(ax, az);
                    let yz = _mm256_cmp_ps::<_CMP_GT_OQ>(ay, az);
                    let kz0 = _mm256_and_ps(xy, xz);
                    let kz1 = _mm256_andnot_ps(xy, yz);
                    // kz = 0: (kx, ky) = (1, 2); kz = 1: (2, 0); kz = 2: (0, 1).
                    macro_rules! pick {
                        ($a:expr, $b:expr, $c:expr) => {
                            _mm256_blendv_ps(_mm256_blendv_ps($c, $a, kz0), $b, kz1)
                        };
                    }
                    let dkz = pick!(dx, dy, dz);
                    let dkx = pick!(dy, dz, dx);
                    let dky = pick!(dz, dx, dy);
                    let one = _mm256_set1_ps(1.0);
                    let sx = _mm256_div_ps(_mm256_xor_ps(dkx, sign), dkz);
                    let sy = _mm256_div_ps(_mm256_xor_ps(dky, sign), dkz);
                    _mm256_store_ps(soa.shear[0].as_mut_ptr().add(at), sx);
                    _mm256_store_ps(soa.shear[1].as_mut_ptr().add(at), sy);
                    _mm256_store_ps(soa.shear[2].as_mut_ptr().add(at), _mm256_div_ps(one, dkz));
                    let tiny = _mm256_set1_ps(1e-30);
                    let big = _mm256_set1_ps(1e30);
                    for (a, (dv, av)) in [(dx, ax), (dy, ay), (dz, az)].into_iter().enumerate() {
                        let small = _mm256_cmp_ps::<_CMP_LT_OQ>(av, tiny);
                        let signed_big = _mm256_or_ps(_mm256_and_ps(dv, sign), big);
                        let inv = _mm256_blendv_ps(_mm256_div_ps(one, dv), signed_big, small);
                        _mm256_store_ps(soa.inv[a].as_mut_ptr().add(at), inv);
                    }
                    (
                        _mm256_movemask_ps(kz0) as u16,
                        _mm256_movemask_ps(kz1) as u16,
                    )
                };
                fill_rays(org, d, at, 8.min(n - at), kz0, kz1, pre, pr, soa);
            }
        }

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
        unsafe fn node_packet<const ANY: bool>(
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
                    if !ANY {
                        nmin = _mm256_min_ps(nmin, _mm256_blendv_ps(inf, tn, hit));
                    }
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

    /// Float lanes of one vector width: the arithmetic the 4-lane ([`block_sse`]), 8-lane
    /// ([`tri_rays8`]) and 16-lane ([`tri_rays16`]) watertight tests share, written once in
    /// [`edges`] and [`distance_bound`]. Each method is one IEEE instruction, so every width
    /// computes the same bits per lane as the scalar test.
    ///
    /// # Safety
    /// The methods execute the width's instructions (SSE4.1 for `__m128`, AVX for `__m256`,
    /// AVX-512 F for `__m512`): the caller must make sure the CPU supports them.
    trait Lanes: Copy {
        unsafe fn splat(x: f32) -> Self;
        unsafe fn add(self, o: Self) -> Self;
        unsafe fn sub(self, o: Self) -> Self;
        unsafe fn mul(self, o: Self) -> Self;
        /// `max_ps(self, o)`: `o` where either is NaN.
        unsafe fn max(self, o: Self) -> Self;
        /// `min_ps(self, o)`: `o` where either is NaN.
        unsafe fn min(self, o: Self) -> Self;
        unsafe fn abs(self) -> Self;
    }

    /// [`Lanes`] for one width from its intrinsics: `$abs` clears the sign bit of `$x`.
    macro_rules! lanes {
        (
            $v:ty, $set1:ident, $add:ident, $sub:ident, $mul:ident, $max:ident, $min:ident,
            |$x:ident| $abs:expr
        ) => {
            impl Lanes for $v {
                #[inline(always)]
                unsafe fn splat(x: f32) -> Self {
                    // SAFETY: the width's instruction set (trait contract).
                    unsafe { $set1(x) }
                }
                #[inline(always)]
                unsafe fn add(self, o: Self) -> Self {
                    // SAFETY: as above.
                    unsafe { $add(self, o) }
                }
                #[inline(always)]
                unsafe fn sub(self, o: Self) -> Self {
                    // SAFETY: as above.
                    unsafe { $sub(self, o) }
                }
                #[inline(always)]
                unsafe fn mul(self, o: Self) -> Self {
                    // SAFETY: as above.
                    unsafe { $mul(self, o) }
                }
                #[inline(always)]
                unsafe fn max(self, o: Self) -> Self {
                    // SAFETY: as above.
                    unsafe { $max(self, o) }
                }
                #[inline(always)]
                unsafe fn min(self, o: Self) -> Self {
                    // SAFETY: as above.
                    unsafe { $min(self, o) }
                }
                #[inline(always)]
                unsafe fn abs(self) -> Self {
                    let $x = self;
                    // SAFETY: as above.
                    unsafe { $abs }
                }
            }
        };
    }

    lanes!(
        __m128,
        _mm_set1_ps,
        _mm_add_ps,
        _mm_sub_ps,
        _mm_mul_ps,
        _mm_max_ps,
        _mm_min_ps,
        |x| _mm_and_ps(x, _mm_castsi128_ps(_mm_set1_epi32(0x7fff_ffff)))
    );
    lanes!(
        __m256,
        _mm256_set1_ps,
        _mm256_add_ps,
        _mm256_sub_ps,
        _mm256_mul_ps,
        _mm256_max_ps,
        _mm256_min_ps,
        |x| _mm256_andnot_ps(_mm256_set1_ps(-0.0), x)
    );
    lanes!(
        __m512,
        _mm512_set1_ps,
        _mm512_add_ps,
        _mm512_sub_ps,
        _mm512_mul_ps,
        _mm512_max_ps,
        _mm512_min_ps,
        |x| _mm512_abs_ps(x)
    );

    /// The lanes of a transposed triangle test (one ray per lane): [`Lanes`] plus the
    /// comparisons and their masks, so [`shear_test`] is written once for the 8-lane (AVX2:
    /// vector masks) and the 16-lane (AVX-512: mask registers) kernels.
    ///
    /// # Safety
    /// As [`Lanes`] (AVX for `__m256`, AVX-512 F for `__m512`).
    trait RayLanes: Lanes {
        /// One bit or one lane per ray.
        type M: Copy;
        unsafe fn div(self, o: Self) -> Self;
        /// The ordered comparisons (false where either is NaN) and `!(self <= o)` (true
        /// there).
        unsafe fn eq(self, o: Self) -> Self::M;
        unsafe fn lt(self, o: Self) -> Self::M;
        unsafe fn gt(self, o: Self) -> Self::M;
        unsafe fn le(self, o: Self) -> Self::M;
        unsafe fn ge(self, o: Self) -> Self::M;
        unsafe fn nle(self, o: Self) -> Self::M;
        unsafe fn or(a: Self::M, b: Self::M) -> Self::M;
        unsafe fn and(a: Self::M, b: Self::M) -> Self::M;
        /// `!a & b`.
        unsafe fn andnot(a: Self::M, b: Self::M) -> Self::M;
        unsafe fn none(m: Self::M) -> bool;
        /// Every lane set (the lanes of rays not tested included).
        unsafe fn all(m: Self::M) -> bool;
    }

    /// The six comparisons of [`RayLanes`] through one compare intrinsic of the width.
    macro_rules! compares {
        ($cmp:ident, $m:ty) => {
            #[inline(always)]
            unsafe fn eq(self, o: Self) -> $m {
                // SAFETY: the width's instruction set (trait contract).
                unsafe { $cmp::<_CMP_EQ_OQ>(self, o) }
            }
            #[inline(always)]
            unsafe fn lt(self, o: Self) -> $m {
                // SAFETY: as above.
                unsafe { $cmp::<_CMP_LT_OQ>(self, o) }
            }
            #[inline(always)]
            unsafe fn gt(self, o: Self) -> $m {
                // SAFETY: as above.
                unsafe { $cmp::<_CMP_GT_OQ>(self, o) }
            }
            #[inline(always)]
            unsafe fn le(self, o: Self) -> $m {
                // SAFETY: as above.
                unsafe { $cmp::<_CMP_LE_OQ>(self, o) }
            }
            #[inline(always)]
            unsafe fn ge(self, o: Self) -> $m {
                // SAFETY: as above.
                unsafe { $cmp::<_CMP_GE_OQ>(self, o) }
            }
            #[inline(always)]
            unsafe fn nle(self, o: Self) -> $m {
                // SAFETY: as above.
                unsafe { $cmp::<_CMP_NLE_UQ>(self, o) }
            }
        };
    }

    impl RayLanes for __m256 {
        type M = __m256;
        compares!(_mm256_cmp_ps, __m256);
        #[inline(always)]
        unsafe fn div(self, o: Self) -> Self {
            // SAFETY: AVX (trait contract).
            unsafe { _mm256_div_ps(self, o) }
        }
        #[inline(always)]
        unsafe fn or(a: __m256, b: __m256) -> __m256 {
            // SAFETY: as above.
            unsafe { _mm256_or_ps(a, b) }
        }
        #[inline(always)]
        unsafe fn and(a: __m256, b: __m256) -> __m256 {
            // SAFETY: as above.
            unsafe { _mm256_and_ps(a, b) }
        }
        #[inline(always)]
        unsafe fn andnot(a: __m256, b: __m256) -> __m256 {
            // SAFETY: as above.
            unsafe { _mm256_andnot_ps(a, b) }
        }
        #[inline(always)]
        unsafe fn none(m: __m256) -> bool {
            // SAFETY: as above.
            unsafe { _mm256_movemask_ps(m) == 0 }
        }
        #[inline(always)]
        unsafe fn all(m: __m256) -> bool {
            // SAFETY: as above.
            unsafe { _mm256_movemask_ps(m) == 0xff }
        }
    }

    impl RayLanes for __m512 {
        type M = u16;
        compares!(_mm512_cmp_ps_mask, u16);
        #[inline(always)]
        unsafe fn div(self, o: Self) -> Self {
            // SAFETY: AVX-512 F (trait contract).
            unsafe { _mm512_div_ps(self, o) }
        }
        #[inline(always)]
        unsafe fn or(a: u16, b: u16) -> u16 {
            a | b
        }
        #[inline(always)]
        unsafe fn and(a: u16, b: u16) -> u16 {
            a & b
        }
        #[inline(always)]
        unsafe fn andnot(a: u16, b: u16) -> u16 {
            !a & b
        }
        #[inline(always)]
        unsafe fn none(m: u16) -> bool {
            m == 0
        }
        #[inline(always)]
        unsafe fn all(m: u16) -> bool {
            m == u16::MAX
        }
    }

    /// The edge cases a transposed leaf test leaves to the scalar test, with its f64
    /// fallbacks: triangle `lane` of `b` against rays `at + i` for the bits `i` of `slow`,
    /// each taking a hit nearer than its `t`. Returns the mask of rays hit.
    #[inline(always)]
    fn scalar_lanes(
        b: &TriBlock,
        lane: usize,
        pre: &[RayPre; PACKET],
        t: &mut [f32; PACKET],
        prim: &mut [u32; PACKET],
        at: usize,
        slow: u64,
    ) -> u64 {
        let mut hit = 0;
        let mut m = slow;
        while m != 0 {
            let r = at + m.trailing_zeros() as usize;
            m &= m - 1;
            if let Some(th) = b.tri(lane).intersect(&pre[r], t[r]) {
                t[r] = th;
                prim[r] = b.prim[lane];
                hit |= 1 << r;
            }
        }
        hit
    }

    /// A node's planes relative to the shared origin (`plane − o`, computed 8 at a time as
    /// the 8-lane kernels do, so every width's products are the same).
    #[repr(C, align(32))]
    struct ChildPlanes([[f32; 8]; 6]);

    /// The planes of `n` relative to `org`, and the mask of its used child slots: empty
    /// slots (inverted boxes) would pass the min/max slab test of [`child_slab`].
    ///
    /// # Safety
    /// The CPU must support AVX.
    #[inline(always)]
    unsafe fn child_planes(n: &Node8, org: Vec3) -> (ChildPlanes, u32) {
        let mut rel = ChildPlanes([[0.0; 8]; 6]);
        let o = [org.x, org.y, org.z];
        for (i, row) in rel.0.iter_mut().enumerate() {
            // SAFETY: AVX (the caller); the node's planes and `rel`'s rows are 32-byte
            // aligned 8-lane rows.
            unsafe {
                let d = _mm256_sub_ps(_mm256_load_ps(n.b[i].as_ptr()), _mm256_set1_ps(o[i / 2]));
                _mm256_store_ps(row.as_mut_ptr(), d);
            }
        }
        let mut used = 0u32;
        for c in 0..8 {
            used |= u32::from(n.child[c] != EMPTY) << c;
        }
        (rel, used)
    }

    /// Child `c`'s box against one ray per lane (inverse directions `inv`, limits `tg`): the
    /// entry distance and the widened exit; a ray enters where `entry <= exit`. min/max pick
    /// the near/far plane the octant picks (products of a valid box's planes are ordered by
    /// the sign of inv; no NaN here), so this equals the per-ray octant test.
    ///
    /// # Safety
    /// As [`Lanes`].
    #[inline(always)]
    unsafe fn child_slab<V: Lanes>(rel: &ChildPlanes, c: usize, inv: [V; 3], tg: V) -> (V, V) {
        // SAFETY: the caller upholds `Lanes`' contract.
        unsafe {
            let r = &rel.0;
            let (ax, bx) = (V::splat(r[0][c]).mul(inv[0]), V::splat(r[1][c]).mul(inv[0]));
            let (ay, by) = (V::splat(r[2][c]).mul(inv[1]), V::splat(r[3][c]).mul(inv[1]));
            let (az, bz) = (V::splat(r[4][c]).mul(inv[2]), V::splat(r[5][c]).mul(inv[2]));
            let tn = ax
                .min(bx)
                .max(ay.min(by))
                .max(az.min(bz).max(V::splat(0.0)));
            let tf = ax.max(bx).min(ay.max(by)).min(az.max(bz).min(tg));
            (tn, tf.mul(V::splat(WIDEN)))
        }
    }

    /// The watertight test of one triangle against one ray per lane, from the triangle's
    /// vertices relative to the shared origin and already permuted per lane by the ray's
    /// axes (`c[j][a]`: vertex `j`, axis `k_a` of the lane's ray) and the rays' shear `s`:
    /// lane for lane the operations of [`block_sse`]. `live`: the lanes tested. Returns (lanes
    /// hit, lanes needing the scalar test, distances).
    ///
    /// # Safety
    /// As [`RayLanes`].
    #[inline(always)]
    unsafe fn shear_test<V: RayLanes>(
        c: [[V; 3]; 3],
        s: [V; 3],
        tmax: V,
        live: V::M,
    ) -> (Option<V::M>, V::M, V) {
        // SAFETY: the caller upholds `RayLanes`' contract.
        unsafe {
            let shear = |p: [V; 3]| [p[0].add(s[0].mul(p[2])), p[1].add(s[1].mul(p[2])), p[2]];
            let (q0, q1, q2) = (shear(c[0]), shear(c[1]), shear(c[2]));
            let [e0, e1, e2] = edges(&[q0, q1, q2]);
            let zero = V::splat(0.0);
            let or3 = |a, b, c| V::or(V::or(a, b), c);
            let any_zero = V::and(or3(e0.eq(zero), e1.eq(zero), e2.eq(zero)), live);
            let neg = or3(e0.lt(zero), e1.lt(zero), e2.lt(zero));
            let pos = or3(e0.gt(zero), e1.gt(zero), e2.gt(zero));
            let det = e0.add(e1).add(e2);
            let reject = V::or(V::or(V::and(neg, pos), det.eq(zero)), any_zero);
            let mut reject = V::or(reject, V::andnot(live, V::eq(zero, zero)));
            if V::all(reject) {
                return (None, any_zero, zero);
            }
            let (p0z, p1z, p2z) = (q0[2].mul(s[2]), q1[2].mul(s[2]), q2[2].mul(s[2]));
            let ts = e0.mul(p0z).add(e1.mul(p1z)).add(e2.mul(p2z));
            let tmax_det = tmax.mul(det);
            let bad_neg = V::and(det.lt(zero), V::or(ts.ge(zero), ts.lt(tmax_det)));
            let bad_pos = V::and(det.gt(zero), V::or(ts.le(zero), ts.gt(tmax_det)));
            reject = V::or(reject, V::or(bad_neg, bad_pos));
            let inv_det = V::splat(1.0).div(det);
            let tt = ts.mul(inv_det);
            let ok = V::andnot(reject, tt.lt(tmax));
            if V::none(ok) {
                return (None, any_zero, tt);
            }
            let p = [
                [q0[0], q0[1], p0z],
                [q1[0], q1[1], p1z],
                [q2[0], q2[1], p2z],
            ];
            let delta_t = distance_bound(&p, &[e0, e1, e2], inv_det);
            let uncertain = V::and(ok, tt.le(delta_t));
            let ok = V::and(ok, tt.nle(delta_t));
            (Some(ok), V::or(uncertain, any_zero), tt)
        }
    }

    /// The edge functions of the shear test from the sheared vertices `p[j] = (x, y, z)`
    /// (no FMA: a fused `a·b − c·d` would break the antisymmetry of shared edges).
    ///
    /// # Safety
    /// As [`Lanes`].
    #[inline(always)]
    unsafe fn edges<V: Lanes>(p: &[[V; 3]; 3]) -> [V; 3] {
        // SAFETY: the caller upholds `Lanes`' contract.
        unsafe {
            let e = |a: usize, b: usize| p[a][0].mul(p[b][1]).sub(p[a][1].mul(p[b][0]));
            [e(1, 2), e(2, 0), e(0, 1)]
        }
    }

    /// pbrt-v4's bound (§6.8.4) on the rounding error of the distance `t`, from the sheared
    /// vertices (z already scaled by `sz`), the edge functions and 1/det: within it the f32
    /// distance is not trusted.
    ///
    /// # Safety
    /// As [`Lanes`].
    #[inline(always)]
    unsafe fn distance_bound<V: Lanes>(p: &[[V; 3]; 3], e: &[V; 3], inv_det: V) -> V {
        // SAFETY: the caller upholds `Lanes`' contract.
        unsafe {
            // NaN can only come from overflow (|coordinates| ≳ 1e19), in lanes already rejected.
            let max3 = |a: V, b: V, c: V| c.max(b.max(a));
            let axis = |k: usize| max3(p[0][k].abs(), p[1][k].abs(), p[2][k].abs());
            let (max_xt, max_yt, max_zt) = (axis(0), axis(1), axis(2));
            let delta_z = V::splat(gamma(3)).mul(max_zt);
            let g5 = V::splat(gamma(5));
            let delta_x = g5.mul(max_xt.add(max_zt));
            let delta_y = g5.mul(max_yt.add(max_zt));
            let delta_e = V::splat(2.0).mul(
                V::splat(gamma(2))
                    .mul(max_xt)
                    .mul(max_yt)
                    .add(delta_y.mul(max_xt))
                    .add(delta_x.mul(max_yt)),
            );
            let max_e = max3(e[0].abs(), e[1].abs(), e[2].abs());
            let sum = V::splat(gamma(3))
                .mul(max_e)
                .mul(max_zt)
                .add(delta_e.mul(max_zt))
                .add(delta_z.mul(max_e));
            V::splat(3.0).mul(sum).mul(inv_det.abs())
        }
    }

    /// AVX-512: the AVX2 kernels (compiled with AVX-512 enabled), plus the transposed packet
    /// box test: one child box against sixteen rays per instruction, the hit mask of each
    /// group of sixteen rays being directly that child's ray-mask bits.
    pub(in crate::backend::bvh) struct Avx512;

    impl Kernel for Avx512 {
        type RayBox = Avx2RayBox;
        const SOA_MIN_RAYS: usize = SOA_MIN;
        const LEAF_SOA_MIN_RAYS: usize = LEAF_SOA_MIN;

        /// [`RayPre::new`] and [`super::inv_dir`] on 16 rays at a time: the dominant-axis
        /// choice by mask logic instead of unpredictable branches, and the six divisions per
        /// ray in vector form (same IEEE operations, so the same bits).
        #[inline(always)]
        unsafe fn setup(
            org: Vec3,
            n: usize,
            d: &Dirs,
            pre: &mut [RayPre; PACKET],
            pr: &mut [PacketRay; PACKET],
            soa: &mut PacketSoa,
        ) {
            let n = n.min(PACKET);
            for g in 0..n.div_ceil(16) {
                let at = 16 * g;
                // SAFETY: the caller guarantees AVX-512 F (trait contract); the rows of `d`
                // and `soa` are 64-byte aligned and `at + 16 ≤ PACKET`, so the aligned loads
                // and stores are in bounds.
                let (kz0, kz1) = unsafe {
                    let dx = _mm512_load_ps(d.0[0].as_ptr().add(at));
                    let dy = _mm512_load_ps(d.0[1].as_ptr().add(at));
                    let dz = _mm512_load_ps(d.0[2].as_ptr().add(at));
                    let (ax, ay, az) = (_mm512_abs_ps(dx), _mm512_abs_ps(dy), _mm512_abs_ps(dz));
                    // kz = 0 if ax > ay && ax > az; 1 if !(ax > ay) && ay > az; else 2.
                    let xy = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(ax, ay);
                    let xz = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(ax, az);
                    let yz = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(ay, az);
                    let kz0 = xy & xz;
                    let kz1 = !xy & yz;
                    // kz = 0: (kx, ky) = (1, 2); kz = 1: (2, 0); kz = 2: (0, 1).
                    // (Macros, not closures: a closure would not inherit the target features.)
                    macro_rules! pick {
                        ($a:expr, $b:expr, $c:expr) => {
                            _mm512_mask_blend_ps(kz1, _mm512_mask_blend_ps(kz0, $c, $a), $b)
                        };
                    }
                    let dkz = pick!(dx, dy, dz);
                    let dkx = pick!(dy, dz, dx);
                    let dky = pick!(dz, dx, dy);
                    let sign = _mm512_set1_ps(-0.0);
                    let one = _mm512_set1_ps(1.0);
                    // −d[kx] / d[kz] etc., as `RayPre::new` (negation flips the sign bit).
                    let sx = _mm512_div_ps(_mm512_xor_ps(dkx, sign), dkz);
                    let sy = _mm512_div_ps(_mm512_xor_ps(dky, sign), dkz);
                    _mm512_store_ps(soa.shear[0].as_mut_ptr().add(at), sx);
                    _mm512_store_ps(soa.shear[1].as_mut_ptr().add(at), sy);
                    _mm512_store_ps(soa.shear[2].as_mut_ptr().add(at), _mm512_div_ps(one, dkz));
                    // inv_dir: 1/d, or ±1e30 where |d| < 1e-30.
                    let tiny = _mm512_set1_ps(1e-30);
                    let big = _mm512_set1_ps(1e30);
                    for (a, (dv, av)) in [(dx, ax), (dy, ay), (dz, az)].into_iter().enumerate() {
                        let small = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(av, tiny);
                        let signed_big = _mm512_or_ps(_mm512_and_ps(dv, sign), big);
                        let inv = _mm512_mask_blend_ps(small, _mm512_div_ps(one, dv), signed_big);
                        _mm512_store_ps(soa.inv[a].as_mut_ptr().add(at), inv);
                    }
                    (kz0, kz1)
                };
                fill_rays(org, d, at, 16.min(n - at), kz0, kz1, pre, pr, soa);
            }
        }

        #[inline(always)]
        unsafe fn block_packet_soa<const ANY: bool>(
            b: &TriBlock,
            org: Vec3,
            pre: &[RayPre; PACKET],
            soa: &PacketSoa,
            t: &mut [f32; PACKET],
            prim: &mut [u32; PACKET],
            active: u64,
        ) -> u64 {
            let mut hit = 0u64;
            for lane in 0..4 {
                // Padding lanes repeat the previous triangle: nothing nearer to find.
                if lane > 0 && b.prim[lane] == b.prim[lane - 1] {
                    continue;
                }
                // Occlusion: a ray one triangle hit is done, and so is the block once every
                // ray is.
                let live = if ANY { active & !hit } else { active };
                if live == 0 {
                    break;
                }
                for g in 0..PACKET / 16 {
                    let gm = (live >> (16 * g)) as u16;
                    if gm == 0 {
                        continue;
                    }
                    let at = 16 * g;
                    // SAFETY: the caller guarantees AVX-512 F (trait contract); the masked
                    // stores write lanes `at .. at + 16` of `t` and `prim`, in bounds.
                    let (ok, slow) = unsafe {
                        let (ok, slow, tt) = tri_rays16(b, lane, org, soa, t, g, gm);
                        if ok != 0 {
                            _mm512_mask_storeu_ps(t.as_mut_ptr().add(at), ok, tt);
                            _mm512_mask_storeu_epi32(
                                prim.as_mut_ptr().add(at).cast(),
                                ok,
                                _mm512_set1_epi32(b.prim[lane] as i32),
                            );
                        }
                        (ok, slow)
                    };
                    hit |= u64::from(ok) << at;
                    hit |= scalar_lanes(b, lane, pre, t, prim, at, u64::from(slow));
                }
            }
            hit
        }

        #[inline(always)]
        unsafe fn ray_box(org: Vec3, inv: Vec3) -> Avx2RayBox {
            // SAFETY: AVX-512 as required here includes AVX2 (trait contract).
            unsafe { Avx2::ray_box(org, inv) }
        }

        #[inline(always)]
        unsafe fn node(n: &Node8, rb: &Avx2RayBox, t_max: f32, tn: &mut [f32; 8]) -> u32 {
            // SAFETY: as above.
            unsafe { Avx2::node(n, rb, t_max, tn) }
        }

        #[inline(always)]
        unsafe fn block(b: &TriBlock, r: &RayPre, t_max: f32, t: &mut [f32; 4]) -> u32 {
            // SAFETY: as above.
            unsafe { block_sse(b, r, t_max, t) }
        }

        #[inline(always)]
        unsafe fn node_packet<const ANY: bool>(
            n: &Node8,
            org: Vec3,
            pr: &[PacketRay; PACKET],
            t: &[f32; PACKET],
            active: u64,
            rays: &mut [u64; 8],
            near: &mut [f32; 8],
        ) -> u32 {
            // SAFETY: as above.
            unsafe { Avx2::node_packet::<ANY>(n, org, pr, t, active, rays, near) }
        }

        #[inline(always)]
        unsafe fn node_packet_soa<const ANY: bool>(
            n: &Node8,
            org: Vec3,
            _pr: &[PacketRay; PACKET],
            soa: &PacketSoa,
            t: &[f32; PACKET],
            active: u64,
            rays: &mut [u64; 8],
            near: &mut [f32; 8],
        ) -> u32 {
            // Groups of rays outside, children inside: each group's inverse directions and
            // distances are loaded once per node, not once per child, and the children's
            // `plane − o` (computed 8 at a time, as the 8-lane kernels do) are broadcast from
            // memory into the products.
            // SAFETY: the caller guarantees AVX-512 F (trait contract), which includes AVX. The
            // node's planes are 32-byte aligned (aligned 8-lane loads in bounds); `soa` is
            // 64-byte aligned and each group `16 g .. 16 g + 16` of a row is in bounds
            // (PACKET = 64), so the aligned loads are valid; `t` is read with unaligned loads
            // in bounds.
            unsafe {
                let (rel, used) = child_planes(n, org);
                let mut cm = [0u64; 8];
                let mut nv = [_mm512_set1_ps(f32::INFINITY); 8];
                for g in 0..PACKET / 16 {
                    let gm = (active >> (16 * g)) as u16;
                    if gm == 0 {
                        continue;
                    }
                    let at = 16 * g;
                    let ix = _mm512_load_ps(soa.inv[0].as_ptr().add(at));
                    let iy = _mm512_load_ps(soa.inv[1].as_ptr().add(at));
                    let iz = _mm512_load_ps(soa.inv[2].as_ptr().add(at));
                    let tg = _mm512_loadu_ps(t.as_ptr().add(at));
                    let mut left = used;
                    while left != 0 {
                        let c = left.trailing_zeros() as usize;
                        left &= left - 1;
                        let (tn, far) = child_slab(&rel, c, [ix, iy, iz], tg);
                        let hit = _mm512_mask_cmp_ps_mask::<_CMP_LE_OQ>(gm, tn, far);
                        cm[c] |= u64::from(hit) << at;
                        if !ANY {
                            nv[c] = _mm512_mask_min_ps(nv[c], hit, nv[c], tn);
                        }
                    }
                }
                let mut any = 0u32;
                for c in 0..8 {
                    if cm[c] != 0 {
                        rays[c] |= cm[c];
                        if !ANY {
                            // Entry distances are ≥ +0 and never NaN: the lane-wise minimum
                            // over groups reduces to the same value as per-group reductions.
                            near[c] = near[c].min(_mm512_reduce_min_ps(nv[c]));
                        }
                        any |= 1 << c;
                    }
                }
                any
            }
        }
    }

    /// From this many active rays on, the AVX2 packet box test is transposed (16, 24 and 48
    /// measured within noise of 32 on Zen 3: benches/README.md, fifteenth round).
    const AVX2_SOA_MIN: usize = 32;
    /// From this many rays at a leaf on, the AVX2 triangle test is transposed (4, 12 and 16
    /// measured within noise of 8, same place).
    const AVX2_LEAF_SOA_MIN: usize = 8;

    /// Bit `i` of `bits` as lane `i` of an AVX2 mask (all ones or zero).
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[inline(always)]
    unsafe fn lane_mask(bits: u8) -> __m256 {
        // SAFETY: AVX2 (the caller).
        unsafe {
            let lanes = _mm256_set_epi32(128, 64, 32, 16, 8, 4, 2, 1);
            let b = _mm256_set1_epi32(i32::from(bits));
            _mm256_castsi256_ps(_mm256_cmpeq_epi32(_mm256_and_si256(b, lanes), lanes))
        }
    }

    /// One triangle against the 8 rays `at .. at + 8` of which `gm` are tested: the
    /// watertight test of [`block_sse`], lane for lane the same operations, with rays in the
    /// lanes. `rel[j]`: vertex `j` − origin, (x, y, z, 0); each ray's components are picked
    /// from it by its permutation (`soa.axis`). Returns (lanes hit, lanes needing the scalar
    /// test, distances).
    ///
    /// # Safety
    /// The CPU must support AVX2; `at` is a multiple of 8 below [`PACKET`].
    #[inline(always)]
    unsafe fn tri_rays8(
        rel: &[__m128; 3],
        soa: &PacketSoa,
        t: &[f32; PACKET],
        at: usize,
        gm: u8,
    ) -> (__m256, u8, __m256) {
        // SAFETY: the caller guarantees AVX2 and `at`. `soa` rows are 64-byte aligned, so the
        // aligned 8-lane loads from `at` are in bounds; `t` is read unaligned.
        unsafe {
            // (Macros, not closures: a closure would not inherit the target features.)
            macro_rules! shear {
                ($a:expr) => {
                    _mm256_load_ps(soa.shear[$a].as_ptr().add(at))
                };
            }
            let s = [shear!(0), shear!(1), shear!(2)];
            macro_rules! index {
                ($a:expr) => {
                    _mm256_load_si256(soa.axis[$a].as_ptr().add(at).cast())
                };
            }
            let k = [index!(0), index!(1), index!(2)];
            macro_rules! vert {
                ($j:expr) => {{
                    let v = _mm256_set_m128(rel[$j], rel[$j]);
                    [
                        _mm256_permutevar_ps(v, k[0]),
                        _mm256_permutevar_ps(v, k[1]),
                        _mm256_permutevar_ps(v, k[2]),
                    ]
                }};
            }
            let c = [vert!(0), vert!(1), vert!(2)];
            let tmax = _mm256_loadu_ps(t.as_ptr().add(at));
            let (ok, slow, tt) = shear_test(c, s, tmax, lane_mask(gm));
            (
                ok.unwrap_or(_mm256_setzero_ps()),
                _mm256_movemask_ps(slow) as u8,
                tt,
            )
        }
    }

    /// From this many active rays on, the AVX-512 packet box test is transposed.
    const SOA_MIN: usize = 32;
    /// From this many rays at a leaf on, the AVX-512 triangle test is transposed.
    const LEAF_SOA_MIN: usize = 8;

    /// One triangle (`lane` of `b`) against the 16 rays of group `g` in `gm`: the watertight
    /// test of [`block_sse`], lane for lane the same operations, with rays in the lanes.
    /// Returns (lanes hit, lanes needing the scalar test, distances).
    ///
    /// # Safety
    /// The CPU must support AVX-512 F.
    #[inline(always)]
    unsafe fn tri_rays16(
        b: &TriBlock,
        lane: usize,
        org: Vec3,
        soa: &PacketSoa,
        t: &[f32; PACKET],
        g: usize,
        gm: u16,
    ) -> (u16, u16, __m512) {
        // SAFETY: the caller guarantees AVX-512 F. `soa` rows are 64-byte aligned and
        // `16 g + 16 ≤ PACKET`, so the aligned loads are in bounds; `t` is read unaligned.
        unsafe {
            let at = 16 * g;
            let pm = &soa.perm[g];
            let sx = _mm512_load_ps(soa.shear[0].as_ptr().add(at));
            let sy = _mm512_load_ps(soa.shear[1].as_ptr().add(at));
            let sz = _mm512_load_ps(soa.shear[2].as_ptr().add(at));
            let o = [org.x, org.y, org.z];
            // `v[k] − org[k]`, picked per lane by the ray's permutation.
            macro_rules! comp {
                ($j:expr, $a:expr) => {{
                    let v = &b.v[$j];
                    let c0 = _mm512_set1_ps(v[0][lane] - o[0]);
                    let c1 = _mm512_set1_ps(v[1][lane] - o[1]);
                    let c2 = _mm512_set1_ps(v[2][lane] - o[2]);
                    _mm512_mask_blend_ps(
                        pm[2 * $a + 1],
                        _mm512_mask_blend_ps(pm[2 * $a], c0, c1),
                        c2,
                    )
                }};
            }
            let c = [
                [comp!(0, 0), comp!(0, 1), comp!(0, 2)],
                [comp!(1, 0), comp!(1, 1), comp!(1, 2)],
                [comp!(2, 0), comp!(2, 1), comp!(2, 2)],
            ];
            let tmax = _mm512_loadu_ps(t.as_ptr().add(at));
            let (ok, slow, tt) = shear_test(c, [sx, sy, sz], tmax, gm);
            (ok.unwrap_or(0), slow, tt)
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
            let [e0, e1, e2] = edges(&[[p0x, p0y, p0z], [p1x, p1y, p1z], [p2x, p2y, p2z]]);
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
            // Most rays that reach a leaf pass beside all four triangles: leave before the
            // distances (occlusion on table-and-chair's kernel rays 1–2.5 % faster).
            if _mm_movemask_ps(reject) == 0xf {
                return 0;
            }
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
            let p = [[p0x, p0y, p0z], [p1x, p1y, p1z], [p2x, p2y, p2z]];
            let delta_t = distance_bound(&p, &[e0, e1, e2], inv_det);
            // Within `delta_t` the f32 distance is not trusted: those lanes take the scalar
            // test, which recomputes the distance in f64 (long slivers have genuine hits there).
            let uncertain =
                _mm_movemask_ps(_mm_and_ps(ok, _mm_cmp_ps::<_CMP_LE_OQ>(tt, delta_t))) as u32;
            ok = _mm_and_ps(ok, _mm_cmp_ps::<_CMP_NLE_UQ>(tt, delta_t));
            _mm_storeu_ps(t.as_mut_ptr(), tt);
            let mut mask = _mm_movemask_ps(ok) as u32;
            if uncertain != 0 {
                for (lane, t_lane) in t.iter_mut().enumerate() {
                    if uncertain & (1 << lane) != 0
                        && let Some(th) = b.tri(lane).intersect(r, t_max)
                    {
                        *t_lane = th;
                        mask |= 1 << lane;
                    }
                }
            }
            mask
        }
    }
}
