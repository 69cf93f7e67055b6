//! Two-level tracing: a top-level tree (TLAS) over instance bounds above one backend per
//! unique mesh (the BLAS, any [`REGISTRY`](super::REGISTRY) backend, built once and shared by
//! every instance of the mesh), plus the bake's own mesh (the receivers) traced as it is.
//!
//! A ray meets an instance in the instance's own frame: `o' = A⁻¹(o − b)`, `d' = A⁻¹d`, with
//! `(A, b)` the affine map from the BLAS mesh's re-centred frame to the receivers' frame,
//! composed in f64 (so translation by 1e6 cancels before anything is rounded) and rounded
//! once. An affine map keeps the ray parameter, so `t` needs no conversion, and rays that share
//! an origin still share one after it: the BLAS's batch kernels (packets, shared-origin paths)
//! run unchanged on each instance's sub-batch.
//!
//! Hits index the flattened scene: a receiver triangle keeps its index in the receivers'
//! mesh; a triangle of occluder instance `k` is `receivers + Σ_{j<k} triangles(j) + prim`
//! (so the total must fit in u32: about 4.29e9 instanced triangles).
//!
//! May use: `scene` (the meshes and placements), the rest of `backend`.

use super::{Backend, BackendKind, Hit, Ray};
use crate::error::{Error, Result};
use crate::scene::{Mesh, Placed};
use glam::{DMat3, DVec3, Mat3, Vec3};
use std::collections::HashMap;
use std::sync::Arc;

/// Instances per TLAS leaf.
const LEAF: usize = 2;

/// One occluder instance as the TLAS holds it.
#[derive(Clone, Copy, Debug)]
struct Inst {
    blas: u32,
    /// Receivers' frame to the BLAS mesh's frame (linear part).
    inv: Mat3,
    /// Where the BLAS frame's origin lies in the receivers' frame.
    off: Vec3,
    lo: Vec3,
    hi: Vec3,
    prim_base: u32,
}

#[derive(Clone, Copy, Debug)]
struct Node {
    lo: Vec3,
    hi: Vec3,
    /// Leaf: first instance; inner: left child (the right is `left + 1`).
    first: u32,
    /// Instances in a leaf; 0 for an inner node.
    count: u32,
}

/// The receivers' backend and the instanced occluders around them.
pub struct Instanced {
    receivers: Box<dyn Backend>,
    blas: Vec<Arc<dyn Backend>>,
    insts: Vec<Inst>,
    nodes: Vec<Node>,
    /// Unique triangles (each BLAS once) and instanced ones (each instance counted).
    pub unique_triangles: u64,
    pub instanced_triangles: u64,
    /// Instances left out because their transform is singular (they have no area).
    pub singular: usize,
}

impl Instanced {
    /// Build `kind` over `receivers` and over each distinct mesh of `occluders`, and the TLAS.
    pub fn build(kind: BackendKind, receivers: &Mesh, occluders: &[Placed]) -> Result<Instanced> {
        let rx = super::build(kind, receivers)?;
        let frame = receivers.shift;
        let mut blas: Vec<Arc<dyn Backend>> = Vec::new();
        let mut blas_of: HashMap<usize, u32> = HashMap::new();
        let mut insts = Vec::with_capacity(occluders.len());
        let mut base = receivers.triangle_count() as u64;
        let (mut unique, mut instanced, mut singular) = (0u64, 0u64, 0usize);
        for pl in occluders {
            let m = &pl.mesh;
            let Some((a, off)) = placement(frame, pl) else {
                singular += 1;
                continue;
            };
            let key = Arc::as_ptr(m) as usize;
            let b = match blas_of.get(&key) {
                Some(&b) => b,
                None => {
                    blas.push(Arc::from(super::build(kind, m)?));
                    unique += m.triangle_count() as u64;
                    blas_of.insert(key, (blas.len() - 1) as u32);
                    (blas.len() - 1) as u32
                }
            };
            let (lo, hi) = bounds(a, off, m.bounds_min.as_dvec3(), m.bounds_max.as_dvec3());
            let inv = a.inverse().as_mat3();
            if !inv.is_finite() || !lo.is_finite() || !hi.is_finite() {
                singular += 1;
                continue;
            }
            let tris = m.triangle_count() as u64;
            check_numbering(base + tris)?;
            insts.push(Inst {
                blas: b,
                inv,
                off: off.as_vec3(),
                lo,
                hi,
                prim_base: base as u32,
            });
            base += tris;
            instanced += tris;
        }
        let (nodes, insts) = build_tlas(insts);
        Ok(Instanced {
            receivers: rx,
            blas,
            insts,
            nodes,
            unique_triangles: unique,
            instanced_triangles: instanced,
            singular,
        })
    }

    /// Occluder instances the TLAS holds.
    pub fn instance_count(&self) -> usize {
        self.insts.len()
    }

    /// Bytes of the two-level structure itself (TLAS nodes and instance records; the BLASes
    /// and meshes are counted by whoever owns them).
    pub fn tlas_bytes(&self) -> usize {
        self.nodes.len() * std::mem::size_of::<Node>()
            + self.insts.len() * std::mem::size_of::<Inst>()
    }

    /// The ray in instance `k`'s frame.
    fn local(&self, k: usize, r: &Ray) -> Ray {
        let i = &self.insts[k];
        Ray {
            origin: i.inv * (r.origin - i.off),
            dir: i.inv * r.dir,
        }
    }

    /// Instances whose box the ray enters before `t_max`: `f(instance, entry t)`.
    fn visit(&self, r: &Ray, t_max: f32, mut f: impl FnMut(usize, f32) -> bool) {
        if self.nodes.is_empty() {
            return;
        }
        let inv = r.dir.recip();
        let enter = |lo: Vec3, hi: Vec3| -> Option<f32> {
            let t0 = (lo - r.origin) * inv;
            let t1 = (hi - r.origin) * inv;
            // `min`/`max` drop a NaN (0 · ∞ on a box face), keeping the test conservative.
            let tn = t0.min(t1).max_element().max(0.0);
            let tf = t0.max(t1).min_element().min(t_max);
            (tn <= tf).then_some(tn)
        };
        let mut stack = [0u32; 64];
        let mut sp = 1usize;
        while sp > 0 {
            sp -= 1;
            let n = &self.nodes[stack[sp] as usize];
            let Some(tn) = enter(n.lo, n.hi) else {
                continue;
            };
            if n.count > 0 {
                for k in n.first..n.first + n.count {
                    let i = &self.insts[k as usize];
                    if let Some(t) = enter(i.lo, i.hi)
                        && !f(k as usize, t.max(tn))
                    {
                        return;
                    }
                }
            } else if sp + 2 <= stack.len() {
                stack[sp] = n.first;
                stack[sp + 1] = n.first + 1;
                sp += 2;
            }
        }
    }

    /// Candidate (instance, ray, entry t) of a batch, grouped by instance, groups nearest
    /// first.
    fn candidates(&self, rays: &[Ray], t_max: &[f32]) -> Vec<(u32, u32, f32)> {
        let mut c: Vec<(u32, u32, f32)> = Vec::new();
        for (ri, r) in rays.iter().enumerate() {
            if t_max[ri] > 0.0 {
                self.visit(r, t_max[ri], |k, t| {
                    c.push((k as u32, ri as u32, t));
                    true
                });
            }
        }
        c.sort_unstable_by_key(|x| (x.0, x.1));
        c
    }
}

/// The affine map `(A, b)` from `pl`'s mesh frame (re-centred) to the frame shifted by `frame`:
/// local → mesh space (+ shift) → scene (transform) → frame (− `frame`), composed in f64.
/// `None` for a singular transform (the instance has no area).
pub fn placement(frame: DVec3, pl: &Placed) -> Option<(DMat3, DVec3)> {
    let a = DMat3::from_mat4(pl.transform);
    let det = a.determinant();
    if !(det.is_finite() && det != 0.0) {
        return None;
    }
    Some((a, pl.transform.transform_point3(pl.mesh.shift) - frame))
}

/// Hits number the flattened scene's triangles in u32: refuse a scene of more.
pub fn check_numbering(triangles: u64) -> Result<()> {
    if triangles > u64::from(u32::MAX) {
        return Err(Error::invalid(
            "scene",
            format!(
                "has more than {} instanced triangles, which hit indices cannot number",
                u32::MAX
            ),
        ));
    }
    Ok(())
}

/// The two-level backend of `kind`: Embree's own instances for Embree, else [`Instanced`]
/// over the kind's per-mesh backends.
pub fn build(
    kind: BackendKind,
    receivers: &Mesh,
    occluders: &[Placed],
) -> Result<Box<dyn Backend>> {
    #[cfg(embree)]
    if kind.resolve() == BackendKind::Embree {
        return Ok(Box::new(super::embree::EmbreeInstanced::new(
            receivers, occluders,
        )?));
    }
    Ok(Box::new(Instanced::build(kind, receivers, occluders)?))
}

/// Groups of `c` (one instance each), nearest entry first.
fn groups(c: &[(u32, u32, f32)]) -> Vec<std::ops::Range<usize>> {
    let mut g = Vec::new();
    let mut s = 0;
    while s < c.len() {
        let mut e = s + 1;
        while e < c.len() && c[e].0 == c[s].0 {
            e += 1;
        }
        g.push(s..e);
        s = e;
    }
    let near =
        |r: &std::ops::Range<usize>| c[r.clone()].iter().fold(f32::INFINITY, |m, x| m.min(x.2));
    g.sort_by(|a, b| near(a).total_cmp(&near(b)));
    g
}

/// The frame bounds of a box under `p ↦ a·p + off`, widened outward past f32 rounding.
fn bounds(a: DMat3, off: DVec3, lo: DVec3, hi: DVec3) -> (Vec3, Vec3) {
    let mut bl = DVec3::splat(f64::INFINITY);
    let mut bh = DVec3::splat(f64::NEG_INFINITY);
    for k in 0..8 {
        let c = DVec3::new(
            if k & 1 == 0 { lo.x } else { hi.x },
            if k & 2 == 0 { lo.y } else { hi.y },
            if k & 4 == 0 { lo.z } else { hi.z },
        );
        let p = a * c + off;
        bl = bl.min(p);
        bh = bh.max(p);
    }
    // The BLAS tests its triangles in f32 and the ray transform rounds: a margin of 2⁻¹⁶ of the
    // coordinates' magnitude (many ulps) keeps every hit inside the box.
    let pad = (bh - bl).max_element() * 1e-6 + bl.abs().max(bh.abs()).max_element() / 65536.0;
    ((bl - pad).as_vec3(), (bh + pad).as_vec3())
}

/// A median-split tree over the instances' boxes (longest axis of the centroids).
fn build_tlas(mut insts: Vec<Inst>) -> (Vec<Node>, Vec<Inst>) {
    if insts.is_empty() {
        return (Vec::new(), insts);
    }
    let mut nodes = vec![Node {
        lo: Vec3::ZERO,
        hi: Vec3::ZERO,
        first: 0,
        count: 0,
    }];
    // (node, start, end) still to split.
    let mut work = vec![(0usize, 0usize, insts.len())];
    while let Some((ni, s, e)) = work.pop() {
        let part = &mut insts[s..e];
        let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
        let (mut cl, mut ch) = (lo, hi);
        for i in part.iter() {
            lo = lo.min(i.lo);
            hi = hi.max(i.hi);
            let c = (i.lo + i.hi) * 0.5;
            cl = cl.min(c);
            ch = ch.max(c);
        }
        nodes[ni].lo = lo;
        nodes[ni].hi = hi;
        if e - s <= LEAF {
            nodes[ni].first = s as u32;
            nodes[ni].count = (e - s) as u32;
            continue;
        }
        let ext = ch - cl;
        let axis = if ext.x >= ext.y && ext.x >= ext.z {
            0
        } else if ext.y >= ext.z {
            1
        } else {
            2
        };
        let mid = (e - s) / 2;
        part.select_nth_unstable_by(mid, |a, b| {
            let ca = (a.lo + a.hi)[axis];
            let cb = (b.lo + b.hi)[axis];
            ca.total_cmp(&cb)
        });
        let left = nodes.len();
        let blank = Node {
            lo: Vec3::ZERO,
            hi: Vec3::ZERO,
            first: 0,
            count: 0,
        };
        nodes.push(blank);
        nodes.push(blank);
        nodes[ni].first = left as u32;
        work.push((left, s, s + mid));
        work.push((left + 1, s + mid, e));
    }
    (nodes, insts)
}

impl Backend for Instanced {
    fn name(&self) -> &'static str {
        self.receivers.name()
    }

    fn closest(&self, ray: &Ray, t_max: f32) -> Option<Hit> {
        let mut best = self.receivers.closest(ray, t_max);
        let mut bt = best.map_or(t_max, |h| h.t);
        let mut cands: Vec<(f32, usize)> = Vec::new();
        self.visit(ray, bt, |k, t| {
            cands.push((t, k));
            true
        });
        cands.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (tn, k) in cands {
            if tn >= bt {
                break;
            }
            let i = &self.insts[k];
            if let Some(h) = self.blas[i.blas as usize].closest(&self.local(k, ray), bt)
                && h.t < bt
            {
                bt = h.t;
                best = Some(Hit {
                    prim: i.prim_base + h.prim,
                    ..h
                });
            }
        }
        best
    }

    fn occluded(&self, ray: &Ray, t_max: f32) -> bool {
        if self.receivers.occluded(ray, t_max) {
            return true;
        }
        let mut hit = false;
        self.visit(ray, t_max, |k, _| {
            let i = &self.insts[k];
            hit = self.blas[i.blas as usize].occluded(&self.local(k, ray), t_max);
            !hit
        });
        hit
    }

    fn closest_batch(&self, rays: &[Ray], t_max: f32, out: &mut [Option<Hit>]) {
        self.receivers.closest_batch(rays, t_max, out);
        if self.insts.is_empty() {
            return;
        }
        let mut best: Vec<f32> = out.iter().map(|h| h.map_or(t_max, |h| h.t)).collect();
        let c = self.candidates(rays, &best);
        let mut sub_rays = Vec::new();
        let mut sub_ids = Vec::new();
        let mut sub_out = Vec::new();
        for g in groups(&c) {
            let k = c[g.start].0 as usize;
            let i = &self.insts[k];
            sub_rays.clear();
            sub_ids.clear();
            let mut tm = 0.0f32;
            for &(_, r, tn) in &c[g] {
                if tn < best[r as usize] {
                    sub_rays.push(self.local(k, &rays[r as usize]));
                    sub_ids.push(r as usize);
                    tm = tm.max(best[r as usize]);
                }
            }
            if sub_rays.is_empty() {
                continue;
            }
            sub_out.clear();
            sub_out.resize(sub_rays.len(), None);
            self.blas[i.blas as usize].closest_batch(&sub_rays, tm, &mut sub_out);
            for (h, &r) in sub_out.iter().zip(&sub_ids) {
                if let Some(h) = h
                    && h.t < best[r]
                {
                    best[r] = h.t;
                    out[r] = Some(Hit {
                        prim: i.prim_base + h.prim,
                        ..*h
                    });
                }
            }
        }
    }

    fn occluded_batch(&self, rays: &[Ray], t_max: f32, out: &mut [bool]) {
        self.receivers.occluded_batch(rays, t_max, out);
        if self.insts.is_empty() {
            return;
        }
        let live: Vec<f32> = out.iter().map(|&o| if o { 0.0 } else { t_max }).collect();
        let c = self.candidates(rays, &live);
        let mut sub_rays = Vec::new();
        let mut sub_ids = Vec::new();
        let mut sub_out = Vec::new();
        for g in groups(&c) {
            let k = c[g.start].0 as usize;
            sub_rays.clear();
            sub_ids.clear();
            for &(_, r, _) in &c[g] {
                if !out[r as usize] {
                    sub_rays.push(self.local(k, &rays[r as usize]));
                    sub_ids.push(r as usize);
                }
            }
            if sub_rays.is_empty() {
                continue;
            }
            sub_out.clear();
            sub_out.resize(sub_rays.len(), false);
            self.blas[self.insts[k].blas as usize].occluded_batch(&sub_rays, t_max, &mut sub_out);
            for (&o, &r) in sub_out.iter().zip(&sub_ids) {
                out[r] |= o;
            }
        }
    }

    fn packet_width(&self) -> usize {
        self.receivers.packet_width()
    }

    fn describe(&self) -> String {
        format!(
            "{}, two-level: {} instances of {} meshes ({} unique, {} instanced triangles)",
            self.receivers.describe(),
            self.insts.len(),
            self.blas.len(),
            self.unique_triangles,
            self.instanced_triangles
        )
    }

    fn mesh_only(&self) -> Option<&dyn Backend> {
        Some(self.receivers.as_ref())
    }
}
