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
use glam::Vec3;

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
    fn grow(&mut self, p: Vec3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }
    #[inline]
    fn merge(&mut self, b: &Aabb) {
        self.min = self.min.min(b.min);
        self.max = self.max.max(b.max);
    }
    /// Half the surface area (the SAH only compares ratios).
    #[inline]
    fn area(&self) -> f32 {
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

struct Ctx<'a> {
    boxes: &'a [Aabb],
    cent: &'a [Vec3],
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
    let tri_boxes: Vec<Aabb> = (0..n)
        .into_par_iter()
        .map(|t| {
            let mut bb = Aabb::EMPTY;
            for v in mesh.triangle(t) {
                bb.grow(v);
            }
            bb
        })
        .collect();
    let (boxes, ref_tri) = if s.split_budget > 0.0 {
        presplit(mesh, &tri_boxes, s.split_budget)
    } else {
        (tri_boxes, (0..n as u32).collect())
    };
    let n = boxes.len();
    let cent: Vec<Vec3> = boxes.par_iter().map(|b| (b.min + b.max) * 0.5).collect();
    let mut prims: Vec<u32> = (0..n as u32).collect();
    let mut bnodes = vec![BNode::default(); (2 * n).saturating_sub(1).max(1)];
    let ctx = Ctx {
        boxes: &boxes,
        cent: &cent,
        s,
    };
    if n > 0 {
        build_rec(&ctx, &mut prims, 0, &mut bnodes, 0);
    }
    drop((boxes, cent));
    // From here on, primitives are triangles.
    for p in &mut prims {
        *p = ref_tri[*p as usize];
    }
    let (nodes, blocks) = collapse(mesh, &bnodes, &prims);
    (nodes, blocks, n)
}

fn build_rec(ctx: &Ctx, prims: &mut [u32], first: u32, nodes: &mut [BNode], depth: u32) {
    let c = prims.len();
    debug_assert_eq!(nodes.len(), 2 * c - 1);
    let mut bb = Aabb::EMPTY;
    let mut cb = Aabb::EMPTY;
    for &p in prims.iter() {
        bb.merge(&ctx.boxes[p as usize]);
        cb.grow(ctx.cent[p as usize]);
    }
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
        sweep_split(ctx, prims)
    } else {
        binned_split(ctx, prims, &cb)
    };
    let lc = match split {
        Some((cost, lc)) => {
            let leaf_cost = bb.area() * blocks(c);
            if c <= LEAF_SIZE && leaf_cost <= cost + ctx.s.trav_cost * bb.area() {
                return leaf(nodes);
            }
            lc
        }
        None if c <= LEAF_SIZE => return leaf(nodes),
        None => median_split(ctx, prims, &cb),
    };
    nodes[0] = BNode {
        bb,
        right: 2 * lc as u32,
        first: 0,
        count: 0,
    };
    let (lp, rp) = prims.split_at_mut(lc);
    let (ln, rn) = nodes[1..].split_at_mut(2 * lc - 1);
    let lf = first + lc as u32;
    if c >= PAR_MIN {
        rayon::join(
            || build_rec(ctx, lp, first, ln, depth + 1),
            || build_rec(ctx, rp, lf, rn, depth + 1),
        );
    } else {
        build_rec(ctx, lp, first, ln, depth + 1);
        build_rec(ctx, rp, lf, rn, depth + 1);
    }
}

/// Binned SAH over all three axes; partitions `prims` and returns (cost, left count).
fn binned_split(ctx: &Ctx, prims: &mut [u32], cb: &Aabb) -> Option<(f32, usize)> {
    const MAX_BINS: usize = 64;
    let nb = ctx.s.bins.clamp(2, MAX_BINS);
    let ext = cb.max - cb.min;
    let mut best: Option<(usize, usize, f32)> = None; // axis, first bin of the right side, cost
    for axis in 0..3 {
        if !(ext[axis] > 0.0) {
            continue;
        }
        let scale = nb as f32 / ext[axis];
        let mut bins = [(Aabb::EMPTY, 0usize); MAX_BINS];
        for &p in prims.iter() {
            let b = (((ctx.cent[p as usize][axis] - cb.min[axis]) * scale) as usize).min(nb - 1);
            bins[b].0.merge(&ctx.boxes[p as usize]);
            bins[b].1 += 1;
        }
        let mut left_cost = [0.0f32; MAX_BINS];
        let mut left_count = [0usize; MAX_BINS];
        let (mut acc, mut cnt) = (Aabb::EMPTY, 0);
        for i in 0..nb - 1 {
            acc.merge(&bins[i].0);
            cnt += bins[i].1;
            left_cost[i] = acc.area() * blocks(cnt);
            left_count[i] = cnt;
        }
        let (mut acc, mut cnt) = (Aabb::EMPTY, 0);
        for i in (1..nb).rev() {
            acc.merge(&bins[i].0);
            cnt += bins[i].1;
            if left_count[i - 1] == 0 || cnt == 0 {
                continue;
            }
            let cost = left_cost[i - 1] + acc.area() * blocks(cnt);
            if best.is_none_or(|(_, _, c)| cost < c) {
                best = Some((axis, i, cost));
            }
        }
    }
    let (axis, split, cost) = best?;
    let scale = nb as f32 / ext[axis];
    let cmin = cb.min[axis];
    let (mut i, mut j) = (0, prims.len());
    while i < j {
        let b = (((ctx.cent[prims[i] as usize][axis] - cmin) * scale) as usize).min(nb - 1);
        if b < split {
            i += 1;
        } else {
            j -= 1;
            prims.swap(i, j);
        }
    }
    (i > 0 && i < prims.len()).then_some((cost, i))
}

/// Exact SAH: every split between consecutive centroids along each axis.
fn sweep_split(ctx: &Ctx, prims: &mut [u32]) -> Option<(f32, usize)> {
    let c = prims.len();
    let mut best: Option<(usize, usize, f32)> = None;
    let mut sorted: [Vec<u32>; 3] = [prims.to_vec(), prims.to_vec(), prims.to_vec()];
    let mut right_cost = vec![0.0f32; c];
    for (axis, order) in sorted.iter_mut().enumerate() {
        // Ties by index, so the order (and the tree) does not depend on the sort algorithm.
        order.sort_unstable_by(|&a, &b| {
            ctx.cent[a as usize][axis]
                .total_cmp(&ctx.cent[b as usize][axis])
                .then(a.cmp(&b))
        });
        let mut acc = Aabb::EMPTY;
        for i in (1..c).rev() {
            acc.merge(&ctx.boxes[order[i] as usize]);
            right_cost[i] = acc.area() * blocks(c - i);
        }
        let mut acc = Aabb::EMPTY;
        for i in 1..c {
            acc.merge(&ctx.boxes[order[i - 1] as usize]);
            let cost = acc.area() * blocks(i) + right_cost[i];
            if best.is_none_or(|(_, _, b)| cost < b) {
                best = Some((axis, i, cost));
            }
        }
    }
    let (axis, lc, cost) = best?;
    prims.copy_from_slice(&sorted[axis]);
    Some((cost, lc))
}

/// Object median along the widest centroid axis: used where SAH finds nothing or the tree is
/// already deep.
fn median_split(ctx: &Ctx, prims: &mut [u32], cb: &Aabb) -> usize {
    let ext = cb.max - cb.min;
    let axis = if ext.x >= ext.y && ext.x >= ext.z {
        0
    } else if ext.y >= ext.z {
        1
    } else {
        2
    };
    let mid = prims.len() / 2;
    prims.select_nth_unstable_by(mid, |&a, &b| {
        ctx.cent[a as usize][axis]
            .total_cmp(&ctx.cent[b as usize][axis])
            .then(a.cmp(&b))
    });
    mid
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
/// order.
fn collapse(mesh: &Mesh, bnodes: &[BNode], prims: &[u32]) -> (Vec<Node8>, Vec<TriBlock>) {
    struct Out<'a> {
        mesh: &'a Mesh,
        bnodes: &'a [BNode],
        prims: &'a [u32],
        nodes: Vec<Node8>,
        blocks: Vec<TriBlock>,
    }
    impl Out<'_> {
        fn child(&mut self, bi: usize) -> u32 {
            let b = &self.bnodes[bi];
            if b.right == 0 {
                let tris: Vec<([Vec3; 3], u32)> = self.prims
                    [b.first as usize..(b.first + b.count) as usize]
                    .iter()
                    .map(|&p| (self.mesh.triangle(p as usize), p))
                    .collect();
                self.blocks.push(TriBlock::new(&tris));
                LEAF | (self.blocks.len() - 1) as u32
            } else {
                self.node(bi)
            }
        }
        fn node(&mut self, bi: usize) -> u32 {
            let b = &self.bnodes[bi];
            let mut kids: Vec<usize> = if b.right == 0 {
                vec![bi]
            } else {
                vec![bi + 1, bi + b.right as usize]
            };
            while kids.len() < WIDTH {
                let open = kids
                    .iter()
                    .enumerate()
                    .filter(|&(_, &k)| self.bnodes[k].right != 0)
                    .max_by(|a, b| {
                        self.bnodes[*a.1]
                            .bb
                            .area()
                            .total_cmp(&self.bnodes[*b.1].bb.area())
                    });
                let Some((i, &k)) = open else { break };
                kids[i] = k + 1;
                kids.push(k + self.bnodes[k].right as usize);
            }
            let ni = self.nodes.len();
            self.nodes.push(Node8::EMPTY);
            for (lane, &k) in kids.iter().enumerate() {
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
        mesh,
        bnodes,
        prims,
        nodes: Vec::with_capacity(prims.len() / 8 + 1),
        blocks: Vec::with_capacity(prims.len() / 2 + 1),
    };
    if !prims.is_empty() {
        out.node(0);
    }
    out.nodes.shrink_to_fit();
    out.blocks.shrink_to_fit();
    (out.nodes, out.blocks)
}
