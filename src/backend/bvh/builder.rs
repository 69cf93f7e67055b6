//! Building the wide BVH: a binary SAH tree (binned, or a full sweep for small nodes in the
//! quality preset, which also pre-splits large triangles) built in parallel with `rayon::join`,
//! then collapsed top-down into 8-wide nodes by repeatedly opening the child with the largest
//! surface area.
//!
//! The binary tree lives in one preallocated array: a subtree over `c` primitives owns exactly
//! `2c − 1` consecutive slots (its root, then the left subtree, then the right), so the two
//! halves of a split are disjoint slices that two threads can fill without locks.

use super::triangle::TriBlock;
use super::{EMPTY, LEAF, Node8, WIDTH};
use crate::scene::Mesh;
use glam::{Vec3, Vec4};

/// Triangles per leaf block, and the most a leaf holds.
pub(super) const LEAF_SIZE: usize = 4;
/// From this binary depth on, nodes split at the object median: the tree stays under
/// `MEDIAN_DEPTH + 32` levels for any input, which bounds the traversal stack.
const MEDIAN_DEPTH: u32 = 40;
pub(super) const MAX_DEPTH: usize = MEDIAN_DEPTH as usize + 33;
/// Subtrees at least this large are built on two threads.
const PAR_MIN: usize = 4096;

/// Knobs of one preset.
#[derive(Clone, Copy, Debug)]
pub(super) struct Settings {
    /// SAH bins per axis.
    pub bins: usize,
    /// Nodes with at most this many triangles use the exact sweep SAH instead of bins.
    pub sweep_max: usize,
    /// Cost of one more level relative to one leaf block test, in the SAH.
    pub trav_cost: f32,
    /// Extra references allowed by pre-splitting large triangles, as a fraction of the
    /// triangle count (0: no splitting).
    pub split_budget: f32,
}

/// An axis-aligned box, shared by this builder and the binary reference BVH (`binary.rs`).
#[derive(Clone, Copy, Debug)]
pub(super) struct Aabb {
    pub min: Vec3,
    pub max: Vec3,
}

impl Aabb {
    pub const EMPTY: Aabb = Aabb {
        min: Vec3::splat(f32::INFINITY),
        max: Vec3::splat(f32::NEG_INFINITY),
    };
    #[inline]
    pub(super) fn grow(&mut self, p: Vec3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }
    #[inline]
    pub(super) fn merge(&mut self, b: &Aabb) {
        self.min = self.min.min(b.min);
        self.max = self.max.max(b.max);
    }
    /// Half the surface area (the SAH only compares ratios).
    #[inline]
    pub(super) fn area(&self) -> f32 {
        let d = self.max - self.min;
        if d.x < 0.0 {
            0.0
        } else {
            d.x * d.y + d.y * d.z + d.z * d.x
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct BNode {
    bb: Aabb,
    /// Interior: offset of the right child from this node (the left is the next slot).
    /// Leaf: 0.
    right: u32,
    /// Leaf: first primitive (into the permuted primitive array) and count.
    first: u32,
    count: u32,
}

impl Default for BNode {
    fn default() -> Self {
        BNode {
            bb: Aabb::EMPTY,
            right: 0,
            first: 0,
            count: 0,
        }
    }
}

/// One triangle reference as the build moves it: its box, with the triangle index in the
/// `w` lane of `lo` (as bits). 32 contiguous bytes, so the binning and partition passes
/// stream memory instead of chasing indices. The accessors clear `w`: the index bits are a
/// denormal float, and arithmetic on denormals takes a microcode assist (it made the whole
/// build 4× slower).
#[derive(Clone, Copy, Debug)]
struct PrimRef {
    lo_tri: Vec4,
    hi: Vec4,
}

impl PrimRef {
    fn new(bb: &Aabb, tri: u32) -> PrimRef {
        PrimRef {
            lo_tri: bb.min.extend(f32::from_bits(tri)),
            hi: bb.max.extend(0.0),
        }
    }
    #[inline(always)]
    fn tri(&self) -> u32 {
        self.lo_tri.w.to_bits()
    }
    #[inline(always)]
    fn lo(&self) -> Vec4 {
        self.lo_tri.with_w(0.0)
    }
    /// Twice the box centre (the factor 2 cancels in every comparison).
    #[inline(always)]
    fn c2(&self) -> Vec4 {
        self.lo() + self.hi
    }
}

/// Bounds of boxes (`lo`/`hi`) and of their doubled centres (`clo`/`chi`), in SIMD lanes;
/// `w` lanes carry no meaning.
#[derive(Clone, Copy, Debug)]
struct Bounds {
    lo: Vec4,
    hi: Vec4,
    clo: Vec4,
    chi: Vec4,
}

impl Bounds {
    const EMPTY: Bounds = Bounds {
        lo: Vec4::splat(f32::INFINITY),
        hi: Vec4::splat(f32::NEG_INFINITY),
        clo: Vec4::splat(f32::INFINITY),
        chi: Vec4::splat(f32::NEG_INFINITY),
    };
    #[inline(always)]
    fn add(&mut self, r: &PrimRef) {
        let lo = r.lo();
        self.lo = self.lo.min(lo);
        self.hi = self.hi.max(r.hi);
        let c = lo + r.hi;
        self.clo = self.clo.min(c);
        self.chi = self.chi.max(c);
    }
    fn merge(mut self, o: &Bounds) -> Bounds {
        self.lo = self.lo.min(o.lo);
        self.hi = self.hi.max(o.hi);
        self.clo = self.clo.min(o.clo);
        self.chi = self.chi.max(o.chi);
        self
    }
    fn aabb(&self) -> Aabb {
        Aabb {
            min: self.lo.truncate(),
            max: self.hi.truncate(),
        }
    }
    fn of(refs: &[PrimRef]) -> Bounds {
        let mut b = Bounds::EMPTY;
        for r in refs {
            b.add(r);
        }
        b
    }
}

/// Half the surface area of a SIMD box (`w` ignored).
#[inline(always)]
fn area4(lo: Vec4, hi: Vec4) -> f32 {
    let d = (hi - lo).truncate();
    if d.x < 0.0 {
        0.0
    } else {
        d.x * d.y + d.y * d.z + d.z * d.x
    }
}

const MAX_BINS: usize = 32;
/// Nodes with more references than this bin on several threads.
const PAR_BIN_MIN: usize = 1 << 16;

/// Maps doubled centres to bins, per axis; one mapping serves binning and partitioning, so
/// the two always agree.
#[derive(Clone, Copy)]
struct Binner {
    nb: usize,
    origin: Vec4,
    scale: Vec4,
}

impl Binner {
    fn new(b: &Bounds, nb: usize) -> Binner {
        let ext = b.chi - b.clo;
        let scale = Vec4::select(
            ext.cmpgt(Vec4::ZERO),
            Vec4::splat(nb as f32) / ext,
            Vec4::ZERO,
        );
        Binner {
            nb,
            origin: b.clo,
            scale,
        }
    }
    /// Whether `r` falls in a bin below `split` along `axis`: the same as
    /// `bins(r)[axis] < split`, for bins are the floor of this product.
    #[inline(always)]
    fn below(&self, r: &PrimRef, axis: usize, split: usize) -> bool {
        (r.c2()[axis] - self.origin[axis]) * self.scale[axis] < split as f32
    }
    #[inline(always)]
    fn bins(&self, r: &PrimRef) -> [usize; 3] {
        // max/min also send NaN to bin 0.
        let f = ((r.c2() - self.origin) * self.scale)
            .max(Vec4::ZERO)
            .min(Vec4::splat((self.nb - 1) as f32))
            .to_array();
        // SAFETY: every lane is finite and in [0, nb − 1] after the clamp above, so the
        // truncating conversion cannot overflow.
        [0, 1, 2].map(|a| unsafe { f[a].to_int_unchecked::<u32>() } as usize)
    }
}

/// Per-axis bins: bounds and counts.
#[derive(Clone, Copy)]
struct Bins {
    lo: [[Vec4; MAX_BINS]; 3],
    hi: [[Vec4; MAX_BINS]; 3],
    n: [[u32; MAX_BINS]; 3],
}

impl Bins {
    fn empty() -> Bins {
        Bins {
            lo: [[Vec4::INFINITY; MAX_BINS]; 3],
            hi: [[Vec4::NEG_INFINITY; MAX_BINS]; 3],
            n: [[0; MAX_BINS]; 3],
        }
    }
    #[inline(always)]
    fn add(&mut self, binner: &Binner, r: &PrimRef) {
        let b = binner.bins(r);
        let lo = r.lo();
        for (a, &i) in b.iter().enumerate() {
            self.lo[a][i] = self.lo[a][i].min(lo);
            self.hi[a][i] = self.hi[a][i].max(r.hi);
            self.n[a][i] += 1;
        }
    }
    fn fill(mut self, binner: &Binner, refs: &[PrimRef]) -> Bins {
        if refs.len() < 256 {
            for r in refs {
                self.add(binner, r);
            }
            return self;
        }
        // Neighbouring references tend to fall in the same bins; two sets of bins break the
        // chain of dependent loads and stores through them.
        let mut other = Bins::empty();
        let mut pairs = refs.chunks_exact(2);
        for p in pairs.by_ref() {
            self.add(binner, &p[0]);
            other.add(binner, &p[1]);
        }
        for r in pairs.remainder() {
            self.add(binner, r);
        }
        self.merge(other)
    }
    fn merge(mut self, o: Bins) -> Bins {
        for a in 0..3 {
            for i in 0..MAX_BINS {
                self.lo[a][i] = self.lo[a][i].min(o.lo[a][i]);
                self.hi[a][i] = self.hi[a][i].max(o.hi[a][i]);
                self.n[a][i] += o.n[a][i];
            }
        }
        self
    }
}

struct Ctx {
    s: Settings,
}

/// Leaf blocks needed for `n` triangles: the SAH counts blocks, not triangles, so splits that
/// fill blocks are preferred.
#[inline]
fn blocks(n: usize) -> f32 {
    n.div_ceil(LEAF_SIZE) as f32
}

/// Build the wide nodes and the leaf blocks over `mesh`; also returns the number of triangle
/// references the tree was built over (> triangles where some were split).
pub(super) fn build(mesh: &Mesh, s: Settings) -> (Vec<Node8>, Vec<TriBlock>, usize) {
    use rayon::prelude::*;
    let n = mesh.triangle_count();
    let tri_box = |t: usize| {
        let mut bb = Aabb::EMPTY;
        for v in mesh.triangle(t) {
            bb.grow(v);
        }
        bb
    };
    let mut refs: Vec<PrimRef> = if s.split_budget > 0.0 {
        let tri_boxes: Vec<Aabb> = (0..n).into_par_iter().map(tri_box).collect();
        let (boxes, ids) = presplit(mesh, &tri_boxes, s.split_budget);
        boxes
            .iter()
            .zip(&ids)
            .map(|(b, &t)| PrimRef::new(b, t))
            .collect()
    } else {
        (0..n)
            .into_par_iter()
            .map(|t| PrimRef::new(&tri_box(t), t as u32))
            .collect()
    };
    let n = refs.len();
    let mut bnodes = vec![BNode::default(); (2 * n).saturating_sub(1).max(1)];
    let ctx = Ctx { s };
    if n > 0 {
        let bounds = refs
            .par_chunks(PAR_BIN_MIN)
            .map(Bounds::of)
            .reduce(|| Bounds::EMPTY, |a, b| a.merge(&b));
        build_rec(&ctx, &mut refs, bounds, 0, &mut bnodes, 0);
    }
    // From here on, primitives are triangles.
    let prims: Vec<u32> = refs.iter().map(PrimRef::tri).collect();
    drop(refs);
    let (nodes, blocks) = collapse(mesh, &bnodes, &prims);
    (nodes, blocks, n)
}

/// Build the subtree over `refs` (whose bounds are `b`) into `nodes`; `first` is the index of
/// `refs[0]` in the whole array.
fn build_rec(
    ctx: &Ctx,
    refs: &mut [PrimRef],
    b: Bounds,
    first: u32,
    nodes: &mut [BNode],
    depth: u32,
) {
    let c = refs.len();
    debug_assert_eq!(nodes.len(), 2 * c - 1);
    let bb = b.aabb();
    let leaf = |nodes: &mut [BNode]| {
        nodes[0] = BNode {
            bb,
            right: 0,
            first,
            count: c as u32,
        };
    };
    if c == 1 {
        return leaf(nodes);
    }
    let split = if depth >= MEDIAN_DEPTH {
        None
    } else if c <= ctx.s.sweep_max {
        sweep_split(refs)
    } else {
        binned_split(ctx, refs, &b)
    };
    let (lc, lb, rb) = match split {
        Some((cost, lc, lb, rb)) => {
            let leaf_cost = bb.area() * blocks(c);
            if c <= LEAF_SIZE && leaf_cost <= cost + ctx.s.trav_cost * bb.area() {
                return leaf(nodes);
            }
            (lc, lb, rb)
        }
        None if c <= LEAF_SIZE => return leaf(nodes),
        None => median_split(refs, &b),
    };
    nodes[0] = BNode {
        bb,
        right: 2 * lc as u32,
        first: 0,
        count: 0,
    };
    let (lp, rp) = refs.split_at_mut(lc);
    let (ln, rn) = nodes[1..].split_at_mut(2 * lc - 1);
    let lf = first + lc as u32;
    if c >= PAR_MIN {
        rayon::join(
            || build_rec(ctx, lp, lb, first, ln, depth + 1),
            || build_rec(ctx, rp, rb, lf, rn, depth + 1),
        );
    } else {
        build_rec(ctx, lp, lb, first, ln, depth + 1);
        build_rec(ctx, rp, rb, lf, rn, depth + 1);
    }
}

/// A split: SAH cost, references on the left, bounds of the left and right sides.
type Split = (f32, usize, Bounds, Bounds);

/// Binned SAH over all three axes in one pass (on several threads for large nodes);
/// partitions `refs`.
fn binned_split(ctx: &Ctx, refs: &mut [PrimRef], b: &Bounds) -> Option<Split> {
    use rayon::prelude::*;
    // Small nodes need few bins: more would mostly stay empty, at the same cost each.
    let nb = ctx.s.bins.min(refs.len().max(8)).clamp(2, MAX_BINS);
    let binner = Binner::new(b, nb);
    let bins = if refs.len() >= PAR_BIN_MIN {
        refs.par_chunks(PAR_BIN_MIN / 4)
            .map(|ch| Bins::empty().fill(&binner, ch))
            .reduce(Bins::empty, Bins::merge)
    } else {
        Bins::empty().fill(&binner, refs)
    };
    let mut best: Option<(usize, usize, f32)> = None; // axis, first bin of the right side, cost
    for axis in 0..3 {
        if !(binner.scale[axis] > 0.0) {
            continue;
        }
        let mut left_cost = [0.0f32; MAX_BINS];
        let mut left_count = [0u32; MAX_BINS];
        let (mut lo, mut hi, mut cnt) = (Vec4::INFINITY, Vec4::NEG_INFINITY, 0);
        for i in 0..nb - 1 {
            lo = lo.min(bins.lo[axis][i]);
            hi = hi.max(bins.hi[axis][i]);
            cnt += bins.n[axis][i];
            left_cost[i] = area4(lo, hi) * blocks(cnt as usize);
            left_count[i] = cnt;
        }
        let (mut lo, mut hi, mut cnt) = (Vec4::INFINITY, Vec4::NEG_INFINITY, 0);
        for i in (1..nb).rev() {
            lo = lo.min(bins.lo[axis][i]);
            hi = hi.max(bins.hi[axis][i]);
            cnt += bins.n[axis][i];
            if left_count[i - 1] == 0 || cnt == 0 {
                continue;
            }
            let cost = left_cost[i - 1] + area4(lo, hi) * blocks(cnt as usize);
            if best.is_none_or(|(_, _, c)| cost < c) {
                best = Some((axis, i, cost));
            }
        }
    }
    let (axis, split, cost) = best?;
    let (lc, lb, rb) = partition(refs, |r| binner.below(r, axis, split));
    (lc > 0 && lc < refs.len()).then_some((cost, lc, lb, rb))
}

/// Move the references for which `left` holds to the front (Hoare: one swap per misplaced
/// pair); returns their count and the bounds of both sides.
fn partition(refs: &mut [PrimRef], left: impl Fn(&PrimRef) -> bool) -> (usize, Bounds, Bounds) {
    let (mut lb, mut rb) = (Bounds::EMPTY, Bounds::EMPTY);
    let (mut i, mut j) = (0, refs.len());
    loop {
        while i < j && left(&refs[i]) {
            lb.add(&refs[i]);
            i += 1;
        }
        while i < j && !left(&refs[j - 1]) {
            j -= 1;
            rb.add(&refs[j]);
        }
        if i >= j {
            break;
        }
        // refs[i] goes right, refs[j - 1] goes left.
        j -= 1;
        refs.swap(i, j);
        lb.add(&refs[i]);
        rb.add(&refs[j]);
        i += 1;
    }
    (i, lb, rb)
}

/// Order of references along `axis`: by centre, ties by triangle, so the tree does not depend
/// on the sort algorithm.
fn along(axis: usize) -> impl Fn(&PrimRef, &PrimRef) -> std::cmp::Ordering {
    move |a, b| {
        a.c2()[axis]
            .total_cmp(&b.c2()[axis])
            .then(a.tri().cmp(&b.tri()))
    }
}

/// Exact SAH: every split between consecutive centres along each axis.
fn sweep_split(refs: &mut [PrimRef]) -> Option<Split> {
    let c = refs.len();
    let mut best: Option<(usize, usize, f32)> = None;
    let mut sorted: [Vec<PrimRef>; 3] = [refs.to_vec(), refs.to_vec(), refs.to_vec()];
    let mut right_cost = vec![0.0f32; c];
    for (axis, order) in sorted.iter_mut().enumerate() {
        order.sort_unstable_by(along(axis));
        let (mut lo, mut hi) = (Vec4::INFINITY, Vec4::NEG_INFINITY);
        for i in (1..c).rev() {
            lo = lo.min(order[i].lo());
            hi = hi.max(order[i].hi);
            right_cost[i] = area4(lo, hi) * blocks(c - i);
        }
        let (mut lo, mut hi) = (Vec4::INFINITY, Vec4::NEG_INFINITY);
        for i in 1..c {
            lo = lo.min(order[i - 1].lo());
            hi = hi.max(order[i - 1].hi);
            let cost = area4(lo, hi) * blocks(i) + right_cost[i];
            if best.is_none_or(|(_, _, b)| cost < b) {
                best = Some((axis, i, cost));
            }
        }
    }
    let (axis, lc, cost) = best?;
    refs.copy_from_slice(&sorted[axis]);
    let (l, r) = refs.split_at(lc);
    Some((cost, lc, Bounds::of(l), Bounds::of(r)))
}

/// Object median along the widest centre axis: used where SAH finds nothing or the tree is
/// already deep.
fn median_split(refs: &mut [PrimRef], b: &Bounds) -> (usize, Bounds, Bounds) {
    let ext = b.chi - b.clo;
    let axis = if ext.x >= ext.y && ext.x >= ext.z {
        0
    } else if ext.y >= ext.z {
        1
    } else {
        2
    };
    let mid = refs.len() / 2;
    refs.select_nth_unstable_by(mid, along(axis));
    let (l, r) = refs.split_at(mid);
    (mid, Bounds::of(l), Bounds::of(r))
}

/// Pre-splitting (Karras & Aila 2013, with midpoint planes): triangles whose boxes are large
/// get several references, each bounding only the part of the triangle inside a sub-box, so
/// long or slanted triangles stop inflating the nodes around them. Each triangle whose box is
/// over 4× the mean box area gets ⌊s · box area⌋ extra pieces (at most 15), with s the largest
/// scale that keeps the total within `budget · n`. The pieces are
/// clipped in f64 and rounded outward, and the halves of a split share the split plane
/// exactly, so every point of the triangle stays inside some piece's box.
fn presplit(mesh: &Mesh, tri_boxes: &[Aabb], budget: f32) -> (Vec<Aabb>, Vec<u32>) {
    const MAX_EXTRA: usize = 15;
    /// Boxes at least this many times the mean area are split.
    const LARGE: f64 = 4.0;
    let n = tri_boxes.len();
    let total: f64 = tri_boxes.iter().map(|b| f64::from(b.area())).sum();
    let mut boxes = Vec::with_capacity(n + (n as f64 * f64::from(budget)) as usize);
    let mut ids = Vec::with_capacity(boxes.capacity());
    // Only boxes far above the mean are worth splitting: a mesh of similar small triangles
    // gets no splits at all.
    let threshold = LARGE * total / n.max(1) as f64;
    let weight = |b: &Aabb| {
        let a = f64::from(b.area());
        if a > threshold { a } else { 0.0 }
    };
    // The largest area scale whose pieces fit the budget (bisection: the count is monotone).
    let want = f64::from(budget) * n as f64;
    let pieces = |scale: f64| -> f64 {
        tri_boxes
            .iter()
            .map(|b| (weight(b) * scale).floor().min(MAX_EXTRA as f64))
            .sum()
    };
    let candidates = tri_boxes.iter().filter(|b| weight(b) > 0.0).count();
    if candidates == 0 || want < 1.0 {
        return (tri_boxes.to_vec(), (0..n as u32).collect());
    }
    // At scale 1/threshold every candidate gets at least one piece; the upper end makes the
    // smallest candidate's count exceed the cap, so all are capped there.
    let (mut lo, mut hi) = (
        0.0,
        (MAX_EXTRA + 1) as f64 / threshold.max(f64::MIN_POSITIVE),
    );
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if pieces(mid) <= want {
            lo = mid
        } else {
            hi = mid
        }
    }
    let scale = lo;
    for (t, bb) in tri_boxes.iter().enumerate() {
        let extra = ((weight(bb) * scale) as usize).min(MAX_EXTRA);
        if extra == 0 {
            boxes.push(*bb);
            ids.push(t as u32);
            continue;
        }
        let poly: Vec<glam::DVec3> = mesh.triangle(t).iter().map(|v| v.as_dvec3()).collect();
        split_piece(&poly, *bb, extra, &mut |b| {
            boxes.push(b);
            ids.push(t as u32);
        });
    }
    (boxes, ids)
}

/// Split `bb` (which bounds `poly`) at the middle of its longest axis, `extra` times in all.
fn split_piece(poly: &[glam::DVec3], bb: Aabb, extra: usize, out: &mut impl FnMut(Aabb)) {
    let ext = bb.max - bb.min;
    let axis = if ext.x >= ext.y && ext.x >= ext.z {
        0
    } else if ext.y >= ext.z {
        1
    } else {
        2
    };
    let mid = 0.5 * (bb.min[axis] + bb.max[axis]);
    if extra == 0 || !(mid > bb.min[axis] && mid < bb.max[axis]) {
        return out(bb);
    }
    let left = clip(poly, axis, f64::from(mid), true);
    let right = clip(poly, axis, f64::from(mid), false);
    let piece = |p: &[glam::DVec3], lo: f32, hi: f32| -> Option<Aabb> {
        if p.is_empty() {
            return None;
        }
        let (mut a, mut b) = (
            glam::DVec3::splat(f64::INFINITY),
            glam::DVec3::splat(f64::NEG_INFINITY),
        );
        for v in p {
            a = a.min(*v);
            b = b.max(*v);
        }
        // Round outward to f32, and keep within the parent box and this side's slab.
        let mut min = Vec3::new(down(a.x), down(a.y), down(a.z)).max(bb.min);
        let mut max = Vec3::new(up(b.x), up(b.y), up(b.z)).min(bb.max);
        min[axis] = min[axis].max(lo);
        max[axis] = max[axis].min(hi);
        (min.cmple(max).all()).then_some(Aabb { min, max })
    };
    let (lb, rb) = (
        piece(&left, bb.min[axis], mid),
        piece(&right, mid, bb.max[axis]),
    );
    match (lb, rb) {
        (Some(l), Some(r)) => {
            let (al, ar) = (f64::from(l.area()), f64::from(r.area()));
            let kl =
                (((extra - 1) as f64) * al / (al + ar).max(f64::MIN_POSITIVE)).round() as usize;
            let kl = kl.min(extra - 1);
            split_piece(&left, l, kl, out);
            split_piece(&right, r, extra - 1 - kl, out);
        }
        (Some(l), None) => split_piece(&left, l, extra - 1, out),
        (None, Some(r)) => split_piece(&right, r, extra - 1, out),
        (None, None) => out(bb),
    }
}

/// The part of a convex polygon with `v[axis] ≤ at` (`keep_below`) or `≥ at` (Sutherland–Hodgman).
fn clip(poly: &[glam::DVec3], axis: usize, at: f64, keep_below: bool) -> Vec<glam::DVec3> {
    let inside = |v: &glam::DVec3| {
        if keep_below {
            v[axis] <= at
        } else {
            v[axis] >= at
        }
    };
    let mut out = Vec::with_capacity(poly.len() + 1);
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
        if inside(&a) {
            out.push(a);
        }
        if inside(&a) != inside(&b) {
            let s = (at - a[axis]) / (b[axis] - a[axis]);
            let mut p = a + (b - a) * s;
            p[axis] = at;
            out.push(p);
        }
    }
    out
}

/// The largest f32 ≤ x, and the smallest f32 ≥ x.
fn down(x: f64) -> f32 {
    let f = x as f32;
    if f64::from(f) > x { f.next_down() } else { f }
}
fn up(x: f64) -> f32 {
    let f = x as f32;
    if f64::from(f) < x { f.next_up() } else { f }
}

/// Collapse the binary tree into 8-wide nodes, depth first, leaves into blocks in the same
/// order. The structure (which binary nodes become lanes of which wide node) is one serial
/// pass that only reads boxes; the leaf blocks, which gather the triangles, are then filled
/// on all threads.
fn collapse(mesh: &Mesh, bnodes: &[BNode], prims: &[u32]) -> (Vec<Node8>, Vec<TriBlock>) {
    use rayon::prelude::*;
    struct Out<'a> {
        bnodes: &'a [BNode],
        nodes: Vec<Node8>,
        /// Binary leaf of each block, in block order.
        leaves: Vec<u32>,
    }
    impl Out<'_> {
        fn child(&mut self, bi: usize) -> u32 {
            if self.bnodes[bi].right == 0 {
                self.leaves.push(bi as u32);
                LEAF | (self.leaves.len() - 1) as u32
            } else {
                self.node(bi)
            }
        }
        fn node(&mut self, bi: usize) -> u32 {
            let b = &self.bnodes[bi];
            let mut kids = [0usize; WIDTH];
            let mut len = if b.right == 0 {
                kids[0] = bi;
                1
            } else {
                kids[0] = bi + 1;
                kids[1] = bi + b.right as usize;
                2
            };
            // Open the interior lane of largest area until the node is full.
            while len < WIDTH {
                let mut open: Option<(usize, f32)> = None;
                for (i, &k) in kids[..len].iter().enumerate() {
                    let a = self.bnodes[k].bb.area();
                    if self.bnodes[k].right != 0 && open.is_none_or(|(_, best)| a > best) {
                        open = Some((i, a));
                    }
                }
                let Some((i, _)) = open else { break };
                let k = kids[i];
                kids[i] = k + 1;
                kids[len] = k + self.bnodes[k].right as usize;
                len += 1;
            }
            let ni = self.nodes.len();
            self.nodes.push(Node8::EMPTY);
            for (lane, &k) in kids[..len].iter().enumerate() {
                let bb = self.bnodes[k].bb;
                let code = self.child(k);
                let n = &mut self.nodes[ni];
                for a in 0..3 {
                    n.b[2 * a][lane] = bb.min[a];
                    n.b[2 * a + 1][lane] = bb.max[a];
                }
                n.child[lane] = code;
            }
            debug_assert!(self.nodes[ni].child.iter().any(|&c| c != EMPTY));
            ni as u32
        }
    }
    let mut out = Out {
        bnodes,
        nodes: Vec::with_capacity(prims.len() / 8 + 1),
        leaves: Vec::with_capacity(prims.len() / 2 + 1),
    };
    if !prims.is_empty() {
        out.node(0);
    }
    let blocks: Vec<TriBlock> = out
        .leaves
        .par_iter()
        .map(|&bi| {
            let b = &bnodes[bi as usize];
            let mut tris = [([Vec3::ZERO; 3], 0u32); LEAF_SIZE];
            let range = &prims[b.first as usize..(b.first + b.count) as usize];
            for (slot, &p) in tris.iter_mut().zip(range) {
                *slot = (mesh.triangle(p as usize), p);
            }
            TriBlock::new(&tris[..range.len()])
        })
        .collect();
    out.nodes.shrink_to_fit();
    (out.nodes, blocks)
}
