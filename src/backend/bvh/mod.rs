//! The pure-Rust backend: an 8-wide BVH collapsed from a binned-SAH binary build (parallel with
//! rayon), child boxes stored structure-of-arrays and tested eight at a time, leaves of four
//! triangles tested together with the watertight test of Woop, Benthin and Wald (2013). Rays
//! through shared edges and vertices never slip between triangles, and hit distances are only
//! reported when provably > 0 (pbrt-v4's conservative bound).
//!
//! Single rays go nearest child first (hit children sorted by entry distance), with `t_max`
//! culling from the root and an early exit for occlusion. Batches of rays that share an origin
//! (the bake's 64 rays per patch) go as packets: each node is fetched once for all the rays that
//! reach it, and the per-ray tests overlap (see `trace_packet`); that is 1.4–1.9× faster than
//! single rays on obscurance rays (benches/README.md); in trees larger than the last-level
//! cache they prefetch the children they push ([`PREFETCH_MIN_BYTES`]). Which child an
//! occlusion packet visits first is measured per thread ([`OcclusionOrder`]): the nearest
//! pays on terrain, the lowest lane elsewhere, and the answers are the same. The kernels (`simd`)
//! are chosen at run time ([`Simd::detect`]): AVX2, or the same kernels compiled with AVX-512,
//! where the CPU has them, else a portable scalar path that gives the same answers bit for bit.
//!
//! Build presets ([`BuildPreset`]) trade build time for tree quality; `build` uses Balanced.
//!
//! [`BinaryBvh`] is the first, binary version: the reference the tests compare against and the
//! benchmark's baseline.
//!
//! Always built: it is the embedded default when Embree is absent.
//!
//! May use: `scene` (the mesh it is built from), rayon (the build).

mod binary;
mod builder;
mod simd;
mod triangle;

pub use binary::BinaryBvh;

use super::{Backend, Hit, Ray};
use crate::scene::Mesh;
use glam::Vec3;
use simd::{Dirs, Kernel, PacketRay, PacketSoa};
use std::cell::RefCell;
use std::mem::MaybeUninit;
use triangle::{RayPre, TriBlock};

/// Children per node.
const WIDTH: usize = 8;
/// Child code flag: the rest is a leaf block index, else a node index.
const LEAF: u32 = 1 << 31;
/// Child code of an unused slot (its box is empty, so no ray ever reaches it).
const EMPTY: u32 = u32::MAX;
/// Box exits are widened by 2γ₃ (Ize 2013): `(plane − o)·inv` has three roundings, so this
/// never culls a box the ray touches.
const WIDEN: f32 = 1.0 + 2.0 * triangle::gamma(3);
/// Rays traced together by the batch queries (the bake hands over 64 that share an origin).
pub(crate) const PACKET: usize = 64;
/// Each level pushes at most `WIDTH − 1` entries and the tree is at most `MAX_DEPTH` deep.
const STACK: usize = (WIDTH - 1) * builder::MAX_DEPTH + 1;

/// Eight child boxes, structure of arrays: `b[2a]` holds the minima on axis `a` and `b[2a+1]`
/// the maxima, one lane per child. Unused lanes hold an inverted (empty) box.
#[derive(Clone, Copy, Debug)]
#[repr(C, align(32))]
struct Node8 {
    b: [[f32; WIDTH]; 6],
    child: [u32; WIDTH],
}

impl Node8 {
    const EMPTY: Node8 = Node8 {
        b: [
            [f32::INFINITY; WIDTH],
            [f32::NEG_INFINITY; WIDTH],
            [f32::INFINITY; WIDTH],
            [f32::NEG_INFINITY; WIDTH],
            [f32::INFINITY; WIDTH],
            [f32::NEG_INFINITY; WIDTH],
        ],
        child: [EMPTY; WIDTH],
    };
}

/// Build quality: more time spent building for faster tracing.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BuildPreset {
    /// 8 SAH bins.
    Fast,
    /// 32 SAH bins: the default (traces as fast as Quality within a few percent, see
    /// benches/README.md).
    #[default]
    Balanced,
    /// 32 bins at the top, exact sweep SAH in nodes of up to 1024 triangles, and large
    /// triangles pre-split into up to 30 % more references: 2–8× the build time and up to
    /// 30 % more memory, a few percent faster tracing where boxes vary a lot in size.
    Quality,
}

impl BuildPreset {
    fn settings(self) -> builder::Settings {
        match self {
            BuildPreset::Fast => builder::Settings {
                bins: 8,
                sweep_max: 0,
                trav_cost: 1.0,
                split_budget: 0.0,
            },
            BuildPreset::Balanced => builder::Settings {
                bins: 32,
                sweep_max: 0,
                trav_cost: 1.0,
                split_budget: 0.0,
            },
            BuildPreset::Quality => builder::Settings {
                bins: 32,
                sweep_max: 1024,
                trav_cost: 1.0,
                split_budget: 0.3,
            },
        }
    }
}

/// Which kernels traversal runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Simd {
    /// Portable code, no SIMD intrinsics.
    Scalar,
    /// AVX2 (x86-64), with POPCNT and BMI1: 8-wide box tests, and for packets the per-ray
    /// constants computed 8 rays at a time and one triangle against 8 rays per instruction
    /// where ≥ 8 rays reach a leaf; bit-identical per ray.
    Avx2,
    /// AVX-512 (F, VL, BW, DQ): the AVX2 kernels compiled with it, plus transposed packet
    /// tests — one triangle against 16 rays per instruction where ≥ 8 rays reach a leaf, one
    /// child box against 16 rays where ≥ 32 rays reach a node — and the packet's per-ray
    /// constants computed 16 rays at a time; bit-identical per ray.
    Avx512,
}

impl Simd {
    /// The best kernels this CPU supports.
    pub fn detect() -> Simd {
        if Simd::Avx512.supported() {
            return Simd::Avx512;
        }
        if Simd::Avx2.supported() {
            return Simd::Avx2;
        }
        Simd::Scalar
    }

    fn supported(self) -> bool {
        match self {
            Simd::Scalar => true,
            #[cfg(target_arch = "x86_64")]
            // (popcnt and bmi1: the traversal counts and walks ray masks; every CPU with AVX2
            // has them, but they are checked rather than assumed.)
            Simd::Avx2 => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("popcnt")
                    && std::arch::is_x86_feature_detected!("bmi1")
            }
            #[cfg(target_arch = "x86_64")]
            Simd::Avx512 => {
                Simd::Avx2.supported()
                    && std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx512vl")
                    && std::arch::is_x86_feature_detected!("avx512bw")
                    && std::arch::is_x86_feature_detected!("avx512dq")
            }
            #[cfg(not(target_arch = "x86_64"))]
            Simd::Avx2 | Simd::Avx512 => false,
        }
    }
}

/// An 8-wide BVH over one mesh's triangles.
pub struct Bvh {
    nodes: Vec<Node8>,
    blocks: Vec<TriBlock>,
    triangles: usize,
    /// Leaf references (more than `triangles` where the build split triangles).
    refs: usize,
    preset: BuildPreset,
    simd: Simd,
    /// Whether packet traversals prefetch the children they push ([`PREFETCH_MIN_BYTES`]).
    prefetch: bool,
    /// Which entered child an occlusion packet visits first.
    occlusion_order: OcclusionOrder,
}

/// Which of a node's entered children an occlusion packet visits first (the others are
/// pushed). The answers are the same in every order: a ray is occluded when some triangle
/// within its reach is hit, whichever it meets first, and the order changes no ray's reach.
/// Only the time differs, and by scene: on the kernel bench's rays (one thread, alternated
/// runs) the nearest child first is 1.145× faster on the procedural terrain, whose grazing
/// rays cross many boxes before the ground they hit, and 0.96–0.99× on table-and-chair,
/// the bunny, the Cornell box, the engine and the samurai, where it only costs the entry
/// distances (benches/README.md, seventeenth round).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum OcclusionOrder {
    /// The lowest lane: no entry distances computed.
    Lanes,
    /// At the nodes the vector kernels test transposed (those 32 rays or more reach), the
    /// child with the smallest entry distance over the packet's rays; the lowest lane
    /// elsewhere (there, ordering measured no gain on any scene).
    Nearest,
    /// Each thread times both orders on [`ORDER_TRIALS`] pairs of consecutive packets at
    /// the start of every [`ORDER_PERIOD`] packets and uses the order that was faster on
    /// most pairs (a pair's two packets are neighbours, so the comparison is paired; a
    /// majority, not a sum, so one preempted packet cannot decide it).
    #[default]
    Measured,
}

/// Trial pairs per measurement of [`OcclusionOrder::Measured`].
pub const ORDER_TRIALS: u32 = 32;
/// Packets between measurements of [`OcclusionOrder::Measured`] (the trials included): the
/// losing order runs on 32 of every 4096 packets, so it costs at most 0.8 % of its own
/// loss, and a scene whose rays change character is re-measured.
pub const ORDER_PERIOD: u32 = 4096;

/// One thread's measurement behind [`OcclusionOrder::Measured`].
#[derive(Clone, Copy, Debug, Default)]
struct OrderTrial {
    /// Occlusion packets traced by this thread (wrapping; [`ORDER_PERIOD`] divides 2³²).
    packets: u32,
    /// The pending pair's first packet (lowest lane first): nanoseconds and rays.
    lanes: (u64, usize),
    /// Pairs of this measurement the nearest-first packet won.
    wins: u32,
    /// The order in use.
    nearest: bool,
}

impl OrderTrial {
    /// The order of the next occlusion packet, and whether it is a trial to time.
    #[inline(always)]
    fn next(&mut self) -> (bool, bool) {
        let phase = self.packets % ORDER_PERIOD;
        self.packets = self.packets.wrapping_add(1);
        if phase < 2 * ORDER_TRIALS {
            (phase % 2 == 1, true)
        } else {
            (self.nearest, false)
        }
    }

    /// A trial packet of `rays` rays took `nanos` in the order `nearest`.
    fn record(&mut self, nearest: bool, nanos: u64, rays: usize) {
        if !nearest {
            self.lanes = (nanos, rays);
            return;
        }
        // Per ray, cross-multiplied: nearest / rays < lanes / lanes' rays.
        let (lanes_nanos, lanes_rays) = self.lanes;
        if u128::from(nanos) * (lanes_rays as u128) < u128::from(lanes_nanos) * (rays as u128) {
            self.wins += 1;
        }
        if self.packets % ORDER_PERIOD == 2 * ORDER_TRIALS {
            self.nearest = 2 * self.wins > ORDER_TRIALS;
            self.wins = 0;
        }
    }
}

/// Trees of at least this many bytes (nodes and leaf blocks) have packet traversals prefetch
/// each child they push, so that its lines arrive while the packet works through the nearer
/// children. It pays once the tree outgrows the last-level cache (32 MiB on the EPYC servers
/// we measure). In-process, 1 thread, the kernel bench's rays, on against off, median of
/// alternated rounds, occlusion / closest hits: the procedural scene at 1M triangles (60 MB)
/// 0.99× / 0.97×, 4M 0.91× / 0.93×, 10M 0.91× / 0.95×. Below that size the tree stays in
/// cache and the extra instructions cost: the engine (7 MB) 1.015–1.019×, table-and-chair,
/// the bunny and the Cornell box 0.99–1.01× (benches/README.md, ninth round).
pub const PREFETCH_MIN_BYTES: usize = 32 << 20;

impl Bvh {
    /// Build over `mesh` with the default preset.
    pub fn build(mesh: &Mesh) -> Bvh {
        Bvh::build_with(mesh, BuildPreset::default())
    }

    /// Build over `mesh` with the given preset.
    pub fn build_with(mesh: &Mesh, preset: BuildPreset) -> Bvh {
        let (nodes, blocks, refs) = builder::build(mesh, preset.settings());
        let mut bvh = Bvh {
            nodes,
            blocks,
            triangles: mesh.triangle_count(),
            refs,
            preset,
            simd: Simd::detect(),
            prefetch: false,
            occlusion_order: OcclusionOrder::default(),
        };
        bvh.prefetch = bvh.bytes() >= PREFETCH_MIN_BYTES;
        bvh
    }

    /// Prefetch pushed children or not, whatever the tree's size (for tests and benchmarks:
    /// the answers are the same either way); returns the previous setting.
    pub fn set_prefetch(&mut self, on: bool) -> bool {
        std::mem::replace(&mut self.prefetch, on)
    }

    /// Use this child order for occlusion packets (for tests and benchmarks: the answers are
    /// the same in every order); returns the previous one.
    pub fn set_occlusion_order(&mut self, order: OcclusionOrder) -> OcclusionOrder {
        std::mem::replace(&mut self.occlusion_order, order)
    }

    /// Ask the caches for child `c`'s node or leaf block (four lines cover either). A hint:
    /// it never faults, whatever the address, and changes no answer.
    #[inline(always)]
    fn prefetch_child(&self, c: u32) {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
            // `wrapping_add`: an empty slot's code (reached only by non-finite rays) points
            // nowhere, and a prefetch of nowhere is ignored.
            let p: *const i8 = if c & LEAF == 0 {
                self.nodes.as_ptr().wrapping_add(c as usize).cast()
            } else {
                self.blocks
                    .as_ptr()
                    .wrapping_add((c & !LEAF) as usize)
                    .cast()
            };
            for line in 0..4 {
                // SAFETY: a prefetch reads nothing and cannot fault; SSE, which it needs, is
                // part of every x86_64 CPU.
                unsafe { _mm_prefetch(p.wrapping_add(64 * line), _MM_HINT_T0) };
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = c;
    }

    /// Use other kernels (for tests and benchmarks). Kernels the CPU lacks are never used:
    /// returns the kernels actually in effect.
    pub fn set_simd(&mut self, simd: Simd) -> Simd {
        self.simd = if simd.supported() {
            simd
        } else {
            Simd::detect()
        };
        self.simd
    }

    /// Memory held by nodes and leaf blocks, in bytes.
    pub fn bytes(&self) -> usize {
        self.nodes.len() * std::mem::size_of::<Node8>()
            + self.blocks.len() * std::mem::size_of::<TriBlock>()
    }

    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// Leaf blocks of four triangle slots.
    pub fn block_count(&self) -> usize {
        self.blocks.len()
    }
}

/// Reciprocal direction for the slab test. A zero component would make 0·∞ = NaN at a box
/// face: it becomes ±1e30 instead (finite, so the products stay ordered).
#[inline(always)]
pub(super) fn inv_dir(d: Vec3) -> Vec3 {
    Vec3::select(
        d.abs().cmplt(Vec3::splat(1e-30)),
        Vec3::splat(1e30).copysign(d),
        d.recip(),
    )
}

/// Single-ray traversal, nearest child first. `ANY`: stop at the first hit (occlusion).
///
/// # Safety
/// The CPU must support `K`'s instruction set.
#[inline(always)]
unsafe fn trace<K: Kernel, const ANY: bool>(bvh: &Bvh, ray: &Ray, t_max: f32) -> Option<Hit> {
    if bvh.nodes.is_empty() {
        return None;
    }
    let pre = RayPre::new(ray);
    // SAFETY: the caller guarantees K's instruction set (this function's contract).
    let rb = unsafe { K::ray_box(ray.origin, inv_dir(ray.dir)) };
    let mut t = t_max;
    let mut hit: Option<Hit> = None;
    // Not zeroed: 4 KiB per ray would cost more than a short ray's traversal.
    let mut stack = [const { MaybeUninit::<(u32, f32)>::uninit() }; STACK];
    let mut sp = 0usize;
    let mut cur = 0u32;
    let mut tn = [0.0f32; WIDTH];
    let mut tl = [0.0f32; 4];
    loop {
        if cur & LEAF == 0 {
            let node = &bvh.nodes[cur as usize];
            // SAFETY: as above.
            let m = unsafe { K::node(node, &rb, t, &mut tn) };
            if m != 0 {
                if m & (m - 1) == 0 {
                    cur = node.child[m.trailing_zeros() as usize];
                    continue;
                }
                // The farthest is pushed first, the nearest taken.
                let (keys, c) = far_to_near(m, &tn);
                for &k in &keys[..c - 1] {
                    stack[sp].write((node.child[lane(k)], tn[lane(k)]));
                    sp += 1;
                }
                cur = node.child[lane(keys[c - 1])];
                continue;
            }
        } else if let Some(b) = bvh.blocks.get((cur & !LEAF) as usize) {
            // (`get`: an empty child slot, `EMPTY`, is reached only when a non-finite ray
            // makes the box test pass for an empty box; it holds nothing.)
            // SAFETY: as above.
            let m = unsafe { K::block(b, &pre, t, &mut tl) };
            if m != 0 {
                if ANY {
                    return Some(Hit {
                        t: tl[m.trailing_zeros() as usize],
                        prim: b.prim[m.trailing_zeros() as usize],
                    });
                }
                let best = nearest_lane(m, &tl);
                t = tl[best];
                hit = Some(Hit {
                    t,
                    prim: b.prim[best],
                });
            }
        }
        // Pop, skipping entries that a closer hit has since put out of reach.
        let reach = t * WIDEN;
        loop {
            if sp == 0 {
                return hit;
            }
            sp -= 1;
            // SAFETY: every slot below the stack pointer has been written by a push.
            let (c, d) = unsafe { stack[sp].assume_init() };
            if d <= reach {
                cur = c;
                break;
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt,bmi1")]
fn trace_avx2<const ANY: bool>(bvh: &Bvh, ray: &Ray, t_max: f32) -> Option<Hit> {
    // SAFETY: this function is compiled for AVX2 and only called after `Simd::supported`.
    unsafe { trace::<simd::Avx2, ANY>(bvh, ray, t_max) }
}

/// A packet's per-ray constants ([`Kernel::setup`]) and answers (`t`, `prim` per lane), kept
/// across the packets of one batch call: each packet's set-up overwrites the lanes it uses, and
/// the traversal reads no other lane, so nothing needs clearing in between. (Filling the 8 KB
/// of constants afresh for every packet, before the set-up wrote them again, cost as much as
/// the set-up itself.)
struct PacketState {
    pre: [RayPre; PACKET],
    pr: [PacketRay; PACKET],
    soa: PacketSoa,
    t: [f32; PACKET],
    prim: [u32; PACKET],
    order: OrderTrial,
}

impl PacketState {
    fn new() -> PacketState {
        let blank = RayPre::new(&Ray {
            origin: Vec3::ZERO,
            dir: Vec3::Z,
        });
        PacketState {
            pre: [blank; PACKET],
            pr: [PacketRay::default(); PACKET],
            soa: PacketSoa::new(),
            t: [0.0; PACKET],
            prim: [0; PACKET],
            order: OrderTrial::default(),
        }
    }

    /// `f` with this thread's packet state. A batch call of one 64-ray packet (the kernel
    /// bench's calls, any caller's batches of one origin) spent up to 15 % of its time filling
    /// the 10 KB of a fresh state (benches/README.md, ninth round), so each thread keeps one;
    /// a call made while the thread's state is in use (an `emit` that queries again) gets a
    /// fresh one.
    #[inline(always)]
    fn with<R>(f: impl FnOnce(&mut PacketState) -> R) -> R {
        thread_local! {
            static STATE: RefCell<Option<Box<PacketState>>> = const { RefCell::new(None) };
        }
        STATE.with(|c| match c.try_borrow_mut() {
            Ok(mut slot) => f(slot.get_or_insert_with(|| Box::new(PacketState::new()))),
            Err(_) => f(&mut PacketState::new()),
        })
    }

    /// `f(lane, hit, answer)` for the first `n` lanes of a traced packet whose hit mask is
    /// `hit`: `answer` is the lane's hit, or where it has none (`hit` false) a [`MISS`] when
    /// the packet found closest hits, anything when it answered occlusion.
    #[inline(always)]
    fn answers(&self, hit: u64, n: usize, mut f: impl FnMut(usize, bool, Hit)) {
        for i in 0..n.min(PACKET) {
            let h = Hit {
                t: self.t[i],
                prim: self.prim[i],
            };
            f(i, hit >> i & 1 != 0, h);
        }
    }
}

/// What a closest-hit packet leaves in a lane that hit nothing: +∞ is the distance
/// [`Backend::distances_from`] reports for a miss, so its answers are plain copies, with no
/// select on the hit bit (which the compiler turned into a branch, mispredicted on mixed
/// packets).
const MISS: Hit = Hit {
    t: f32::INFINITY,
    prim: EMPTY,
};

/// [`MISS`] into the lanes of `0..n` not in `hit`: a bit scan over the misses (a select per
/// lane became a branch per lane).
#[inline(always)]
fn miss_lanes(hit: u64, n: usize, t: &mut [f32; PACKET], prim: &mut [u32; PACKET]) {
    let mut m = !hit & (u64::MAX >> (64 - n.clamp(1, PACKET)));
    while m != 0 {
        let i = m.trailing_zeros() as usize;
        t[i] = MISS.t;
        prim[i] = MISS.prim;
        m &= m - 1;
    }
}

/// Packet traversal of `n` rays (1 to [`PACKET`]) from one origin `org`, lane `r` along
/// `d.get(r)`: each node is fetched once for all the rays that reach it, and the per-ray box and
/// triangle tests (the same arithmetic as single rays) are independent of each other, so
/// their latencies overlap. Children are visited nearest first by the smallest entry distance
/// over the packet (`ANY`, occlusion: the lowest lane, or with `NEAREST` the nearest at the
/// transposed nodes, [`OcclusionOrder`]). Writes `st.t[r]`, `st.prim[r]` and returns the mask
/// of lanes hit (`ANY`: occluded).
///
/// # Safety
/// The CPU must support `K`'s instruction set.
#[inline(always)]
unsafe fn trace_packet<K: Kernel, const ANY: bool, const NEAREST: bool>(
    bvh: &Bvh,
    org: Vec3,
    n: usize,
    d: &Dirs,
    t_max: f32,
    st: &mut PacketState,
) -> u64 {
    debug_assert!((1..=PACKET).contains(&n));
    if bvh.nodes.is_empty() {
        miss_lanes(0, n, &mut st.t, &mut st.prim);
        return 0;
    }
    let all = if n == PACKET {
        u64::MAX
    } else {
        (1u64 << n) - 1
    };
    let PacketState {
        pre,
        pr,
        soa,
        t,
        prim,
        order: _,
    } = st;
    // SAFETY: the caller guarantees K's instruction set (this function's contract).
    unsafe { K::setup(org, n, d, pre, pr, soa) };
    t[..n].fill(t_max);
    let mut hit = 0u64;
    let mut stack = [const { MaybeUninit::<(u32, u64)>::uninit() }; STACK];
    let mut sp = 0usize;
    let (mut cur, mut mask) = (0u32, all);
    loop {
        if cur & LEAF == 0 {
            let node = &bvh.nodes[cur as usize];
            let mut cm = [0u64; WIDTH];
            let mut near = [f32::INFINITY; WIDTH];
            let transposed = mask.count_ones() as usize >= K::SOA_MIN_RAYS;
            // SAFETY: the caller guarantees K's instruction set (this function's contract).
            let m = unsafe {
                if transposed && ANY && !NEAREST {
                    K::node_packet_soa::<true>(node, org, pr, soa, t, mask, &mut cm, &mut near)
                } else if transposed {
                    // Closest hits and nearest-first occlusion need the entry distances.
                    K::node_packet_soa::<false>(node, org, pr, soa, t, mask, &mut cm, &mut near)
                } else {
                    K::node_packet::<ANY>(node, org, pr, t, mask, &mut cm, &mut near)
                }
            };
            if m != 0 {
                if m & (m - 1) == 0 {
                    let i = m.trailing_zeros() as usize;
                    (cur, mask) = (node.child[i], cm[i]);
                    continue;
                }
                if ANY {
                    // Any hit: no sort (measured: skipping it is 3–10 % faster on
                    // occlusion, benches/README.md); visit the lowest lane or, with
                    // `NEAREST` at a transposed node, the nearest, and push the rest. Pushed
                    // without branches: every lane is written and the stack pointer moves
                    // past the lanes of `rest` only (a loop over the set bits mispredicted
                    // its exit at most nodes; 5 % of the engine's occlusion bake). A lane not
                    // pushed is written at the final stack pointer at most (at most 7 per
                    // level, so within `STACK`) and overwritten before anything reads it.
                    let i = if NEAREST && transposed {
                        nearest_lane_of(m, &near)
                    } else {
                        m.trailing_zeros() as usize
                    };
                    let rest = m & !(1 << i);
                    for (j, (&c, &mk)) in node.child.iter().zip(&cm).enumerate() {
                        stack[sp].write((c, mk));
                        sp += ((rest >> j) & 1) as usize;
                    }
                    if bvh.prefetch {
                        let mut r = rest;
                        while r != 0 {
                            bvh.prefetch_child(node.child[r.trailing_zeros() as usize]);
                            r &= r - 1;
                        }
                    }
                    (cur, mask) = (node.child[i], cm[i]);
                    continue;
                }
                let (keys, c) = far_to_near(m, &near);
                for &k in &keys[..c - 1] {
                    stack[sp].write((node.child[lane(k)], cm[lane(k)]));
                    sp += 1;
                    if bvh.prefetch {
                        bvh.prefetch_child(node.child[lane(k)]);
                    }
                }
                let i = lane(keys[c - 1]);
                (cur, mask) = (node.child[i], cm[i]);
                continue;
            }
        } else if let Some(b) = bvh.blocks.get((cur & !LEAF) as usize) {
            // (`get`: see `trace`; an empty child slot holds nothing.)
            if mask.count_ones() as usize >= K::LEAF_SOA_MIN_RAYS {
                // SAFETY: as above.
                hit |= unsafe { K::block_packet_soa::<ANY>(b, org, pre, soa, t, prim, mask) };
            } else {
                // SAFETY: as above.
                hit |= unsafe { K::block_each(b, pre, t, prim, mask) };
            }
            if ANY && hit == all {
                return hit;
            }
        }
        // Pop; occluded rays need no more work.
        loop {
            if sp == 0 {
                if !ANY {
                    miss_lanes(hit, n, t, prim);
                }
                return hit;
            }
            sp -= 1;
            // SAFETY: every slot below the stack pointer has been written by a push.
            let (c, mk) = unsafe { stack[sp].assume_init() };
            let mk = if ANY { mk & !hit } else { mk };
            if mk != 0 {
                (cur, mask) = (c, mk);
                break;
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt,bmi1,avx512f,avx512vl,avx512bw,avx512dq")]
fn trace_avx512<const ANY: bool>(bvh: &Bvh, ray: &Ray, t_max: f32) -> Option<Hit> {
    // SAFETY: this function is compiled for AVX-512 (which includes AVX2) and only called
    // after `Simd::supported`.
    unsafe { trace::<simd::Avx512, ANY>(bvh, ray, t_max) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt,bmi1,avx512f,avx512vl,avx512bw,avx512dq")]
fn trace_packet_avx512<const ANY: bool, const NEAREST: bool>(
    bvh: &Bvh,
    org: Vec3,
    n: usize,
    d: &Dirs,
    t_max: f32,
    st: &mut PacketState,
) -> u64 {
    // SAFETY: this function is compiled for AVX-512 (which includes AVX2) and only called
    // after `Simd::supported`.
    unsafe { trace_packet::<simd::Avx512, ANY, NEAREST>(bvh, org, n, d, t_max, st) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt,bmi1")]
fn trace_packet_avx2<const ANY: bool, const NEAREST: bool>(
    bvh: &Bvh,
    org: Vec3,
    n: usize,
    d: &Dirs,
    t_max: f32,
    st: &mut PacketState,
) -> u64 {
    // SAFETY: this function is compiled for AVX2 and only called after `Simd::supported`.
    unsafe { trace_packet::<simd::Avx2, ANY, NEAREST>(bvh, org, n, d, t_max, st) }
}

/// The lane of `m` (at least one) with the smallest entry distance in `near`, the lowest
/// on ties: the smallest [`key`] over them, without branches.
#[inline(always)]
fn nearest_lane_of(m: u32, near: &[f32; WIDTH]) -> usize {
    let mut best = u32::MAX;
    for (j, &d) in near.iter().enumerate() {
        best = best.min(if m >> j & 1 != 0 { key(d, j) } else { u32::MAX });
    }
    lane(best)
}

/// Keys of the lanes of `m` (at least one) ordered by `near`, farthest first (see [`lane`]),
/// and their count: the traversal pushes all but the last and visits the last.
#[inline(always)]
fn far_to_near(mut m: u32, near: &[f32; WIDTH]) -> ([u32; WIDTH], usize) {
    let mut keys = [0u32; WIDTH];
    let mut c = 0;
    while m != 0 {
        let i = m.trailing_zeros() as usize;
        keys[c] = key(near[i], i);
        c += 1;
        m &= m - 1;
    }
    sort_descending(&mut keys[..c]);
    (keys, c)
}

/// The sort key of `lane` entered at distance `near`: entry distances are ≥ +0, so their
/// bits order like the floats; the low three bits carry the lane (ties: the lowest).
#[inline(always)]
fn key(near: f32, lane: usize) -> u32 {
    (near.to_bits() & !7) | lane as u32
}

/// The lane a [`key`] stands for.
#[inline(always)]
fn lane(key: u32) -> usize {
    (key & 7) as usize
}

/// Insertion sort, descending (at most eight keys).
#[inline(always)]
fn sort_descending(keys: &mut [u32]) {
    for i in 1..keys.len() {
        let k = keys[i];
        let mut j = i;
        while j > 0 && keys[j - 1] < k {
            keys[j] = keys[j - 1];
            j -= 1;
        }
        keys[j] = k;
    }
}

/// The lane of `mask` with the smallest `t`; ties to the lowest lane.
#[inline(always)]
pub(super) fn nearest_lane(mask: u32, t: &[f32; 4]) -> usize {
    let mut best = mask.trailing_zeros() as usize;
    let mut m = mask & (mask - 1);
    while m != 0 {
        let i = m.trailing_zeros() as usize;
        if t[i] < t[best] {
            best = i;
        }
        m &= m - 1;
    }
    best
}

/// A point as the batch groups origins: bitwise-equal origins are one origin (NaN included);
/// 0.0 and −0.0 part ways, and each is traced as its own.
#[inline(always)]
fn bits(v: Vec3) -> [u32; 3] {
    [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()]
}

/// The lanes of the identity order: lane `r` is ray `r`.
const IDENTITY: [u8; PACKET] = {
    let mut o = [0u8; PACKET];
    let mut i = 0;
    while i < PACKET {
        o[i] = i as u8;
        i += 1;
    }
    o
};

/// The sign bits of lanes `0..n` of `d`, one lane mask per axis, read four lanes at a time
/// (`movmskps`, in every x86-64). A loop over the rays, three loads behind the caller's
/// index per ray, took about 4 % of a Cornell box bake (`perf`, AVX2).
#[inline(always)]
fn sign_masks(d: &Dirs, n: usize) -> [u64; 3] {
    let all = u64::MAX >> (64 - n);
    let mut s = [0u64; 3];
    for (row, m) in d.0.iter().zip(&mut s) {
        #[cfg(target_arch = "x86_64")]
        for (q, four) in row.chunks_exact(4).enumerate() {
            use std::arch::x86_64::{_mm_loadu_ps, _mm_movemask_ps};
            // SAFETY: `four` is 4 floats, what the unaligned load reads; SSE is part of every
            // x86-64 CPU.
            let bits = unsafe { _mm_movemask_ps(_mm_loadu_ps(four.as_ptr())) };
            *m |= (bits as u64) << (4 * q);
        }
        #[cfg(not(target_arch = "x86_64"))]
        for (r, v) in row.iter().enumerate() {
            *m |= u64::from(v.to_bits() >> 31) << r;
        }
        *m &= all;
    }
    s
}

/// The `n` lanes of `d` (at most [`PACKET`]) grouped by their octant, stably (each octant's
/// lanes in ascending order): `order[l]` is the lane of `d` that goes to lane `l`. Same-octant
/// rays enter the same children, so the packet's masks become runs of
/// lanes and the transposed tests' groups are skipped more often. The packet holds the same
/// rays either way: its traversal order and each ray's arithmetic are unchanged (a pure
/// permutation of lanes), so results are the same bit for bit. Measured: 3–6 % faster
/// (benches/README.md). `false` (and nothing changed) when every ray is in one octant
/// already: the bake's coherent order hands over packets that mostly are.
#[inline(always)]
fn by_octant(n: usize, d: &Dirs, order: &mut [u8; PACKET]) -> bool {
    debug_assert!((1..=PACKET).contains(&n));
    let [sx, sy, sz] = sign_masks(d, n);
    let all = u64::MAX >> (64 - n);
    let uniform = |s: u64| s == 0 || s == all;
    if uniform(sx) && uniform(sy) && uniform(sz) {
        return false;
    }
    // Each octant's lanes in ascending order: bit scans in registers. (A counting sort over a
    // byte histogram chained every increment through a store and a reload: a third of the
    // batch wrapper's time on cheap rays.)
    let mut k = 0;
    for o in 0..8 {
        let pick = |s: u64, bit: usize| if o & bit != 0 { s } else { !s };
        let mut m = all & pick(sx, 1) & pick(sy, 2) & pick(sz, 4);
        while m != 0 {
            order[k] = m.trailing_zeros() as u8;
            k += 1;
            m &= m - 1;
        }
    }
    true
}

impl Bvh {
    /// One packet of `n` rays from `org`, lane `r` along `d.get(r)`, through the detected
    /// kernel ([`trace_packet`]); occlusion in the [`OcclusionOrder`] of this tree (timing
    /// the trial packets of `Measured`).
    #[inline(always)]
    fn packet<const ANY: bool>(
        &self,
        org: Vec3,
        n: usize,
        d: &Dirs,
        t_max: f32,
        st: &mut PacketState,
    ) -> u64 {
        let (nearest, trial) = match self.occlusion_order {
            _ if !ANY => (false, false),
            OcclusionOrder::Lanes => (false, false),
            OcclusionOrder::Nearest => (true, false),
            OcclusionOrder::Measured => st.order.next(),
        };
        let start = trial.then(std::time::Instant::now);
        // (`nearest` picks one of two instances: the order is a constant inside each.)
        let hit = match self.simd {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `self.simd` is Avx2 only if the CPU reported AVX2, which is
            // `trace_packet_avx2`'s target-feature precondition.
            Simd::Avx2 => unsafe {
                if nearest {
                    trace_packet_avx2::<ANY, true>(self, org, n, d, t_max, st)
                } else {
                    trace_packet_avx2::<ANY, false>(self, org, n, d, t_max, st)
                }
            },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `self.simd` is Avx512 only if the CPU reported the AVX-512 subsets
            // `trace_packet_avx512` is compiled for.
            Simd::Avx512 => unsafe {
                if nearest {
                    trace_packet_avx512::<ANY, true>(self, org, n, d, t_max, st)
                } else {
                    trace_packet_avx512::<ANY, false>(self, org, n, d, t_max, st)
                }
            },
            // SAFETY: the scalar kernel has no precondition (and no transposed nodes, so
            // both orders are the lowest lane).
            _ => unsafe { trace_packet::<simd::Scalar, ANY, false>(self, org, n, d, t_max, st) },
        };
        if let Some(start) = start {
            let nanos = start.elapsed().as_nanos().try_into().unwrap_or(u64::MAX);
            st.order.record(nearest, nanos, n);
        }
        hit
    }

    /// `n` rays (1 to [`PACKET`]) from `org`, ray `i` along `dir(i)`: one packet in octant
    /// order ([`by_octant`], `oct` its scratch), or single rays where there are fewer than 4;
    /// `emit(i, hit, answer)` for each, as [`PacketState::answers`] gives them.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn chunk<const ANY: bool>(
        &self,
        org: Vec3,
        n: usize,
        dir: impl Fn(usize) -> Vec3 + Copy,
        t_max: f32,
        st: &mut PacketState,
        oct: &mut [u8; PACKET],
        mut emit: impl FnMut(usize, bool, Hit),
    ) {
        if n < 4 {
            for i in 0..n {
                let ray = Ray {
                    origin: org,
                    dir: dir(i),
                };
                match self.query::<ANY>(&ray, t_max) {
                    Some(h) => emit(i, true, h),
                    None => emit(i, false, MISS),
                }
            }
            return;
        }
        // The set-up reads the directions from this array; read again in octant order
        // where they are not in one octant already.
        let mut d = Dirs::gather(n, dir);
        let lanes = if by_octant(n, &d, oct) {
            d = Dirs::gather(n, |l| dir(oct[l] as usize));
            &*oct
        } else {
            &IDENTITY
        };
        let hit = self.packet::<ANY>(org, n, &d, t_max, st);
        st.answers(hit, n, |l, is_hit, h| emit(lanes[l] as usize, is_hit, h));
    }

    /// Batch queries: packets of rays that share an origin, single rays otherwise.
    fn batch<const ANY: bool>(
        &self,
        rays: &[Ray],
        t_max: f32,
        mut emit: impl FnMut(usize, Option<Hit>),
    ) {
        let mut order = [0u8; PACKET];
        PacketState::with(|st| {
            let mut start = 0;
            while start < rays.len() {
                // Origins compared as bits ([`bits`]): integer compares without the float
                // compare's NaN branches (this loop was a third of the batch wrapper's time on
                // cheap rays).
                let o = bits(rays[start].origin);
                let mut end = start + 1;
                while end < rays.len() && end - start < PACKET && bits(rays[end].origin) == o {
                    end += 1;
                }
                let chunk = &rays[start..end];
                let dir = |i: usize| chunk[i].dir;
                self.chunk::<ANY>(
                    chunk[0].origin,
                    chunk.len(),
                    dir,
                    t_max,
                    st,
                    &mut order,
                    |i, is_hit, h| emit(start + i, is_hit.then_some(h)),
                );
                start = end;
            }
        })
    }

    /// Batch queries of rays from one origin ([`Backend::occluded_from`]): packets of
    /// [`PACKET`] consecutive entries of `order`, with no origins to compare and no rays to
    /// build; `out[i] = answer(is_hit, hit)` for direction `i` (`hit` as
    /// [`PacketState::answers`] gives it).
    fn batch_from<const ANY: bool, T>(
        &self,
        origin: Vec3,
        dirs: &[Vec3],
        order: &[u16],
        t_max: f32,
        out: &mut [T],
        answer: impl Fn(bool, Hit) -> T + Copy,
    ) {
        assert_eq!(dirs.len(), order.len(), "one trace position per direction");
        assert_eq!(dirs.len(), out.len(), "one answer per direction");
        let mut oct = [0u8; PACKET];
        PacketState::with(|st| {
            // A local copy of the slice, so the stores through it cannot alias its own
            // pointer and length: they were reloaded after every answer.
            let out = &mut *out;
            for chunk in order.chunks(PACKET) {
                let dir = |i: usize| dirs[chunk[i] as usize];
                self.chunk::<ANY>(
                    origin,
                    chunk.len(),
                    dir,
                    t_max,
                    st,
                    &mut oct,
                    |i, is_hit, h| out[chunk[i] as usize] = answer(is_hit, h),
                );
            }
        })
    }

    #[inline]
    fn query<const ANY: bool>(&self, ray: &Ray, t_max: f32) -> Option<Hit> {
        match self.simd {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `self.simd` is Avx2 only if the CPU reported AVX2 (`Simd::detect`,
            // `set_simd`), which is `trace_avx2`'s target-feature precondition.
            Simd::Avx2 => unsafe { trace_avx2::<ANY>(self, ray, t_max) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `self.simd` is Avx512 only if the CPU reported the AVX-512 subsets
            // `trace_avx512` is compiled for.
            Simd::Avx512 => unsafe { trace_avx512::<ANY>(self, ray, t_max) },
            // SAFETY: the scalar kernel has no precondition.
            _ => unsafe { trace::<simd::Scalar, ANY>(self, ray, t_max) },
        }
    }
}

impl Backend for Bvh {
    fn name(&self) -> &'static str {
        "bvh"
    }

    fn closest(&self, ray: &Ray, t_max: f32) -> Option<Hit> {
        self.query::<false>(ray, t_max)
    }

    fn occluded(&self, ray: &Ray, t_max: f32) -> bool {
        self.query::<true>(ray, t_max).is_some()
    }

    fn closest_batch(&self, rays: &[Ray], t_max: f32, out: &mut [Option<Hit>]) {
        debug_assert_eq!(rays.len(), out.len());
        self.batch::<false>(rays, t_max, |i, h| out[i] = h);
    }

    fn occluded_batch(&self, rays: &[Ray], t_max: f32, out: &mut [bool]) {
        debug_assert_eq!(rays.len(), out.len());
        self.batch::<true>(rays, t_max, |i, h| out[i] = h.is_some());
    }

    fn closest_from(
        &self,
        origin: Vec3,
        dirs: &[Vec3],
        order: &[u16],
        t_max: f32,
        out: &mut [Option<Hit>],
    ) {
        self.batch_from::<false, _>(origin, dirs, order, t_max, out, |is_hit, h| {
            is_hit.then_some(h)
        });
    }

    fn distances_from(
        &self,
        origin: Vec3,
        dirs: &[Vec3],
        order: &[u16],
        t_max: f32,
        out: &mut [f32],
    ) {
        // A miss's `t` is +∞ already (`MISS`): the answer is the lane's `t`, whatever its
        // hit bit.
        self.batch_from::<false, _>(origin, dirs, order, t_max, out, |_, h| h.t);
    }

    fn occluded_from(
        &self,
        origin: Vec3,
        dirs: &[Vec3],
        order: &[u16],
        t_max: f32,
        out: &mut [bool],
    ) {
        self.batch_from::<true, _>(origin, dirs, order, t_max, out, |is_hit, _| is_hit);
    }

    /// Batches of rays sharing an origin are traced as packets of up to this many.
    fn packet_width(&self) -> usize {
        PACKET
    }

    fn describe(&self) -> String {
        format!(
            "bvh (8-wide, {:?} build, {:?} kernels, {} nodes, {} leaf blocks, {:.2} references/triangle, {:.1} bytes/triangle{}, {:?} occlusion order)",
            self.preset,
            self.simd,
            self.nodes.len(),
            self.blocks.len(),
            self.refs as f64 / self.triangles.max(1) as f64,
            self.bytes() as f64 / self.triangles.max(1) as f64,
            if self.prefetch { ", prefetching" } else { "" },
            self.occlusion_order
        )
    }
}

#[cfg(test)]
mod tests;
