//! The first pure-Rust BVH: binary, binned SAH, scalar traversal nearest-child first. The
//! product uses the wide [`Bvh`](super::Bvh); this one stays as the reference the wide BVH is
//! tested against (identical rays must give identical answers) and as the baseline its
//! benchmark reports speed-ups over.
//!
//! May use: `scene`, and the scalar watertight test in `triangle`.

use super::builder::Aabb;
use super::triangle::{self, RayPre, Tri};
use crate::backend::{Backend, Hit, Ray};
use crate::scene::Mesh;
use glam::Vec3;

/// SAH bins per axis.
const BINS: usize = 16;
/// Leaves never hold more than this, unless all centroids coincide.
const MAX_LEAF: u32 = 8;
/// Deeper than this, a node becomes a leaf (keeps the fixed traversal stack safe).
const MAX_DEPTH: u32 = 60;
const STACK: usize = 64;

#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(32))]
struct Node {
    min: [f32; 3],
    /// Interior: index of the left child (the right is `left_first + 1`). Leaf: first triangle.
    left_first: u32,
    max: [f32; 3],
    /// Triangles in a leaf; 0 for an interior node.
    count: u32,
}

/// A binary BVH over one mesh's triangles (the reference and benchmark baseline).
pub struct BinaryBvh {
    nodes: Vec<Node>,
    /// Triangles in leaf order.
    tris: Vec<Tri>,
    /// Original triangle index of each entry of `tris`.
    prim_ids: Vec<u32>,
}

impl BinaryBvh {
    /// Build over `mesh` with a binned SAH.
    pub fn build(mesh: &Mesh) -> BinaryBvh {
        let n = mesh.triangle_count();
        let mut boxes = Vec::with_capacity(n);
        let mut cent = Vec::with_capacity(n);
        for t in 0..n {
            let [a, b, c] = mesh.triangle(t);
            let mut bb = Aabb::EMPTY;
            bb.grow(a);
            bb.grow(b);
            bb.grow(c);
            boxes.push(bb);
            cent.push((bb.min + bb.max) * 0.5);
        }
        let mut b = Builder {
            boxes,
            cent,
            prims: (0..n as u32).collect(),
            nodes: Vec::with_capacity(2 * n.max(1)),
        };
        b.nodes.push(Node::default());
        b.subdivide(0, 0, n as u32, 0);
        let tris = b
            .prims
            .iter()
            .map(|&p| Tri::new(mesh.triangle(p as usize)))
            .collect();
        BinaryBvh {
            nodes: b.nodes,
            tris,
            prim_ids: b.prims,
        }
    }

    /// Memory held by nodes and triangles, in bytes.
    pub fn bytes(&self) -> usize {
        self.nodes.len() * std::mem::size_of::<Node>()
            + self.tris.len() * std::mem::size_of::<Tri>()
            + self.prim_ids.len() * 4
    }

    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// Walk the tree; `leaf` returns true to stop early.
    #[inline]
    fn traverse(
        &self,
        ray: &Ray,
        t_max: &mut f32,
        mut leaf: impl FnMut(&Self, u32, u32, &RayPre, &mut f32) -> bool,
    ) {
        let pre = RayPre::new(ray);
        // A zero direction component would make 0·∞ = NaN in the slab test at a box face.
        let inv = Vec3::select(
            ray.dir.abs().cmplt(Vec3::splat(1e-30)),
            Vec3::splat(1e30).copysign(ray.dir),
            ray.dir.recip(),
        );
        let org = ray.origin;
        let mut stack = [0u32; STACK];
        let mut sp = 0usize;
        let mut idx = 0u32;
        let root = &self.nodes[0];
        if slab(root, org, inv, *t_max).is_none() {
            return;
        }
        loop {
            let node = &self.nodes[idx as usize];
            if node.count > 0 {
                if leaf(self, node.left_first, node.count, &pre, t_max) {
                    return;
                }
            } else {
                let l = node.left_first;
                let tl = slab(&self.nodes[l as usize], org, inv, *t_max);
                let tr = slab(&self.nodes[l as usize + 1], org, inv, *t_max);
                match (tl, tr) {
                    (Some(a), Some(b)) => {
                        let (near, far) = if a <= b { (l, l + 1) } else { (l + 1, l) };
                        stack[sp] = far;
                        sp += 1;
                        idx = near;
                        continue;
                    }
                    (Some(_), None) => {
                        idx = l;
                        continue;
                    }
                    (None, Some(_)) => {
                        idx = l + 1;
                        continue;
                    }
                    (None, None) => {}
                }
            }
            if sp == 0 {
                return;
            }
            sp -= 1;
            idx = stack[sp];
        }
    }
}

/// Entry distance of the ray into the node's box, if it enters before `t_max`. The exit
/// distance is widened by 2γ₃ (Ize 2013) so rounding can never cull a box the ray touches.
#[inline(always)]
fn slab(node: &Node, org: Vec3, inv: Vec3, t_max: f32) -> Option<f32> {
    let t0 = (Vec3::from_array(node.min) - org) * inv;
    let t1 = (Vec3::from_array(node.max) - org) * inv;
    let tnear = t0.min(t1).max_element().max(0.0);
    let tfar = t0.max(t1).min_element().min(t_max) * (1.0 + 2.0 * triangle::gamma(3));
    (tnear <= tfar).then_some(tnear)
}

impl Backend for BinaryBvh {
    fn name(&self) -> &'static str {
        "bvh-binary"
    }

    fn closest(&self, ray: &Ray, t_max: f32) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let mut t = t_max;
        self.traverse(ray, &mut t, |bvh, first, count, pre, t| {
            for i in first..first + count {
                if let Some(th) = bvh.tris[i as usize].intersect(pre, *t) {
                    *t = th;
                    best = Some(Hit {
                        t: th,
                        prim: bvh.prim_ids[i as usize],
                    });
                }
            }
            false
        });
        best
    }

    fn occluded(&self, ray: &Ray, t_max: f32) -> bool {
        let mut hit = false;
        let mut t = t_max;
        self.traverse(ray, &mut t, |bvh, first, count, pre, t| {
            hit = (first..first + count).any(|i| bvh.tris[i as usize].intersect(pre, *t).is_some());
            hit
        });
        hit
    }

    fn describe(&self) -> String {
        format!("bvh (binary, binned SAH, {} nodes)", self.nodes.len())
    }
}

struct Builder {
    boxes: Vec<Aabb>,
    cent: Vec<Vec3>,
    prims: Vec<u32>,
    nodes: Vec<Node>,
}

impl Builder {
    fn subdivide(&mut self, ni: usize, first: u32, count: u32, depth: u32) {
        let range = first as usize..(first + count) as usize;
        let mut bb = Aabb::EMPTY;
        let mut cb = Aabb::EMPTY;
        for &p in &self.prims[range.clone()] {
            bb.merge(&self.boxes[p as usize]);
            cb.grow(self.cent[p as usize]);
        }
        self.nodes[ni].min = bb.min.to_array();
        self.nodes[ni].max = bb.max.to_array();
        let make_leaf = |nodes: &mut Vec<Node>| {
            nodes[ni].left_first = first;
            nodes[ni].count = count;
        };
        if count <= 2 || depth >= MAX_DEPTH {
            return make_leaf(&mut self.nodes);
        }
        // Best split over all axes by binned SAH.
        let ext = cb.max - cb.min;
        let mut best: Option<(usize, usize, f32)> = None; // axis, split bin, cost
        for axis in 0..3 {
            if !(ext[axis] > 0.0) {
                continue;
            }
            let scale = BINS as f32 / ext[axis];
            let mut bins = [(Aabb::EMPTY, 0u32); BINS];
            for &p in &self.prims[range.clone()] {
                let b =
                    (((self.cent[p as usize][axis] - cb.min[axis]) * scale) as usize).min(BINS - 1);
                bins[b].0.merge(&self.boxes[p as usize]);
                bins[b].1 += 1;
            }
            let mut left_area = [0.0f32; BINS - 1];
            let mut left_count = [0u32; BINS - 1];
            let mut acc = Aabb::EMPTY;
            let mut cnt = 0;
            for i in 0..BINS - 1 {
                acc.merge(&bins[i].0);
                cnt += bins[i].1;
                left_area[i] = acc.area();
                left_count[i] = cnt;
            }
            let mut acc = Aabb::EMPTY;
            let mut cnt = 0;
            for i in (1..BINS).rev() {
                acc.merge(&bins[i].0);
                cnt += bins[i].1;
                let lc = left_count[i - 1];
                if lc == 0 || cnt == 0 {
                    continue;
                }
                let cost = left_area[i - 1] * lc as f32 + acc.area() * cnt as f32;
                if best.is_none_or(|(_, _, c)| cost < c) {
                    best = Some((axis, i, cost));
                }
            }
        }
        let Some((axis, split, cost)) = best else {
            return make_leaf(&mut self.nodes);
        };
        // Traversal of one more level costs about one triangle test per unit of area.
        let leaf_cost = bb.area() * count as f32;
        if cost + bb.area() >= leaf_cost && count <= MAX_LEAF {
            return make_leaf(&mut self.nodes);
        }
        let scale = BINS as f32 / ext[axis];
        let (cmin, cent) = (cb.min[axis], &self.cent);
        let slice = &mut self.prims[range];
        let mut i = 0;
        let mut j = slice.len();
        while i < j {
            let b = (((cent[slice[i] as usize][axis] - cmin) * scale) as usize).min(BINS - 1);
            if b < split {
                i += 1;
            } else {
                j -= 1;
                slice.swap(i, j);
            }
        }
        let left_count = i as u32;
        if left_count == 0 || left_count == count {
            return make_leaf(&mut self.nodes);
        }
        let l = self.nodes.len();
        self.nodes.push(Node::default());
        self.nodes.push(Node::default());
        self.nodes[ni].left_first = l as u32;
        self.nodes[ni].count = 0;
        self.subdivide(l, first, left_count, depth + 1);
        self.subdivide(l + 1, first + left_count, count - left_count, depth + 1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    fn brute(mesh: &Mesh, ray: &Ray, t_max: f32) -> Option<f32> {
        let pre = RayPre::new(ray);
        let mut best: Option<f32> = None;
        for t in 0..mesh.triangle_count() {
            if let Some(th) = Tri::new(mesh.triangle(t)).intersect(&pre, best.unwrap_or(t_max)) {
                best = Some(th);
            }
        }
        best
    }

    #[test]
    fn matches_brute_force_on_random_soup() {
        let mut pos = Vec::new();
        let mut tris = Vec::new();
        let mut s = 1u64;
        let mut rnd = || {
            s = crate::sampling::hash3(s, 1, 2);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        for i in 0..500u32 {
            let c = DVec3::new(rnd(), rnd(), rnd()) * 10.0;
            for _ in 0..3 {
                pos.push(c + DVec3::new(rnd(), rnd(), rnd()) - 0.5);
            }
            tris.push([3 * i, 3 * i + 1, 3 * i + 2]);
        }
        let mesh = Mesh::from_triangles(pos, tris).unwrap();
        let bvh = BinaryBvh::build(&mesh);
        for k in 0..2000 {
            let o = Vec3::new(rnd() as f32, rnd() as f32, rnd() as f32) * 12.0 - 6.0;
            let d =
                Vec3::new(rnd() as f32 - 0.5, rnd() as f32 - 0.5, rnd() as f32 - 0.5).normalize();
            let ray = Ray { origin: o, dir: d };
            let t_max = if k % 2 == 0 { 3.0 } else { f32::INFINITY };
            let a = bvh.closest(&ray, t_max).map(|h| h.t);
            assert_eq!(a, brute(&mesh, &ray, t_max));
            assert_eq!(bvh.occluded(&ray, t_max), a.is_some());
        }
    }
}
