//! The sampling path of a bake that also wants bent normals or colour-bleeding obscurances
//! (`--bent-normals`, `--albedo`; [`crate::model::extras`]). The same rays as the plain path,
//! keyed the same way (so w is the same), traced with closest hits: the hit's triangle and
//! barycentrics give the reflectivity of what is hit ([`Materials`]). The plain-w path
//! (`PatchCtx::sample_range`) stays as it is and pays nothing for this.
//!
//! Barycentrics are computed here from the hit's `t` and triangle, for hits only and the same
//! way whatever the backend, so no backend's closest hit has to carry them.

use super::{
    BATCH, Control, Phase, REPLICATES, SUBNETS, TraceOutput, TraceStats, ray_origin,
    resolve_triangles, skip, tile_jobs, tile_order, with_pool,
};
use crate::backend::{Backend, Hit, Ray};
use crate::baked::BakeParams;
use crate::error::{Error, Result};
use crate::model::extras::{Extra, ExtraAccumulator};
use crate::model::{Accumulator, Estimate};
use crate::patch::Patch;
use crate::sampling::{Frame, PatchSequence};
use crate::scene::Mesh;
use crate::scene::material::Materials;
use glam::Vec3;
use rayon::prelude::*;
use std::sync::atomic::Ordering;
use std::time::Instant;

/// [`super::trace_patch_ids`] with the extras: w as the plain path gives it, and one [`Extra`]
/// per patch.
pub(super) fn trace(
    backend: &dyn Backend,
    mesh: &Mesh,
    patches: &[Patch],
    keys: &[u64],
    params: &BakeParams,
    control: &Control,
) -> Result<TraceOutput> {
    let start = Instant::now();
    let materials = if params.albedo {
        Materials::of(mesh)?
    } else {
        Materials::default()
    };
    let lmax = params.lmax_for(mesh);
    // `fetch_max`: a twin-skipping caller has already set the whole set's count.
    control
        .patches_total
        .fetch_max(patches.len() as u64, Ordering::Relaxed);
    control.set_phase(Phase::Tracing);
    let order = tile_order(mesh, patches);
    let prox = params.skip_open.then(|| skip::Proximity::build(mesh));
    let tris = resolve_triangles(mesh, patches, prox.as_ref());
    let ctx = Ctx {
        backend,
        mesh,
        params,
        materials: &materials,
        lmax,
        scale: mesh.radius(),
    };
    type Tile = Vec<(u32, Estimate, Extra, bool, bool)>;
    let run = || -> Vec<Option<Tile>> {
        tile_jobs(&order, params)
            .map(|ids| {
                let mut out = Vec::with_capacity(ids.len());
                let mut rays = 0u64;
                for &id in ids {
                    if control.is_cancelled() {
                        return None;
                    }
                    let p = &patches[id as usize];
                    let skipped = p.normal != Vec3::ZERO
                        && prox.as_ref().is_some_and(|x| x.is_open(mesh, p, lmax));
                    let (e, x, open) = if skipped || p.normal == Vec3::ZERO {
                        let e = Estimate {
                            w: 1.0,
                            stderr: 0.0,
                            samples: 0,
                        };
                        (e, Extra::open(p.normal), true)
                    } else {
                        ctx.evaluate(keys[id as usize], p, tris[id as usize])
                    };
                    rays += u64::from(e.samples);
                    out.push((id, e, x, open, skipped));
                }
                control
                    .patches_done
                    .fetch_add(ids.len() as u64, Ordering::Relaxed);
                control.rays_done.fetch_add(rays, Ordering::Relaxed);
                Some(out)
            })
            .collect()
    };
    let tiles = with_pool(params.threads, run)?;
    let mut estimates = vec![Estimate::default(); patches.len()];
    let mut extras = vec![Extra::default(); patches.len()];
    let mut stats = TraceStats {
        patches: patches.len() as u64,
        ..TraceStats::default()
    };
    for t in tiles {
        let t = t.ok_or(Error::Cancelled)?;
        for (id, e, x, open, skipped) in t {
            let p = &patches[id as usize];
            if p.normal == Vec3::ZERO {
                stats.patches_skipped_no_normal += 1;
            }
            stats.patches_skipped_open += u64::from(skipped);
            stats.patches_no_open_direction += u64::from(!open);
            stats.rays_traced += u64::from(e.samples);
            estimates[id as usize] = e;
            extras[id as usize] = x;
        }
    }
    stats.rays_skipped_open = stats.patches_skipped_open * u64::from(params.samples);
    stats.trace_seconds = start.elapsed().as_secs_f64();
    Ok(TraceOutput {
        estimates,
        stats,
        extras: Some(extras),
    })
}

struct Ctx<'a> {
    backend: &'a dyn Backend,
    mesh: &'a Mesh,
    params: &'a BakeParams,
    materials: &'a Materials,
    lmax: f64,
    scale: f32,
}

impl Ctx<'_> {
    /// w, the extras and whether any direction is open, at one patch, with the plain path's
    /// adaptive rounds (growing by √2 in whole error-estimator blocks).
    fn evaluate(&self, id: u64, patch: &Patch, tri: Option<u32>) -> (Estimate, Extra, bool) {
        let p = self.params;
        let frame = Frame::new(patch.normal);
        let seq = p.sampler.sequence(id, p.seed);
        let origin = ray_origin(self.mesh, patch, tri, self.scale);
        let iid = p.sampler.is_iid();
        let mut acc = if iid {
            Accumulator::new(1, 1)
        } else {
            Accumulator::new(REPLICATES as usize, SUBNETS as usize)
        };
        let mut ex = ExtraAccumulator::default();
        let mut done = 0u32;
        let mut round_end = match p.error {
            Some(_) => p.min_samples.clamp(1, p.samples),
            None => p.samples,
        };
        loop {
            self.sample_range(&seq, &frame, origin, done..round_end, &mut acc, &mut ex);
            done = round_end;
            let e = acc.estimate(iid);
            match p.error {
                Some(target) if done < p.samples && e.stderr > target => {
                    round_end = super::next_round(done, p.samples);
                }
                _ => {
                    let (x, open) = ex.finish(patch.normal);
                    return (e, x, open);
                }
            }
        }
    }

    /// Trace samples `range` of one patch into both accumulators, [`BATCH`] rays at a time.
    fn sample_range(
        &self,
        seq: &PatchSequence,
        frame: &Frame,
        origin: Vec3,
        range: std::ops::Range<u32>,
        acc: &mut Accumulator,
        ex: &mut ExtraAccumulator,
    ) {
        let p = self.params;
        let lmax32 = self.lmax as f32;
        let mut rays = [Ray {
            origin,
            dir: frame.n,
        }; BATCH];
        let mut dirs = [Vec3::ZERO; BATCH];
        let mut hits: [Option<Hit>; BATCH] = [None; BATCH];
        let mut i = range.start;
        while i < range.end {
            let m = ((range.end - i) as usize).min(BATCH);
            // The plain path's generator (16 directions at a time, the same bits).
            seq.world_directions(frame, i, &mut dirs[..m]);
            for (r, d) in rays[..m].iter_mut().zip(&dirs[..m]) {
                r.dir = *d;
            }
            self.backend
                .closest_batch(&rays[..m], lmax32, &mut hits[..m]);
            for (r, h) in rays[..m].iter().zip(&hits[..m]) {
                let l = h.map_or(f64::INFINITY, |h| f64::from(h.t));
                let rho = p.rho.eval(l, self.lmax);
                acc.push(rho);
                let refl = match h {
                    Some(h) if p.albedo && rho < 1.0 => {
                        let (u, v) = barycentrics(self.mesh, r, h);
                        self.materials.reflectivity(self.mesh, h.prim, u, v)
                    }
                    _ => [0.0; 3],
                };
                ex.push(r.dir, rho, refl);
            }
            i += m as u32;
        }
    }
}

/// Barycentrics `(u, v)` (weights of the second and third vertex) of the point at `hit.t` on
/// `ray`, on the hit's triangle: the point projected onto the triangle's plane, solved in f64,
/// and clamped into the triangle (the hit lies on it up to rounding).
pub fn barycentrics(mesh: &Mesh, ray: &Ray, hit: &Hit) -> (f32, f32) {
    let [a, b, c] = mesh.triangle(hit.prim as usize).map(|v| v.as_dvec3());
    let q = ray.origin.as_dvec3() + ray.dir.as_dvec3() * f64::from(hit.t);
    let (e1, e2, d) = (b - a, c - a, q - a);
    let (d11, d12, d22) = (e1.dot(e1), e1.dot(e2), e2.dot(e2));
    let (d1, d2) = (d.dot(e1), d.dot(e2));
    let den = d11 * d22 - d12 * d12;
    // A degenerate triangle (or NaN) has no barycentrics: its first vertex's.
    if den.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return (0.0, 0.0);
    }
    let u = ((d22 * d1 - d12 * d2) / den).clamp(0.0, 1.0);
    let v = ((d11 * d2 - d12 * d1) / den).clamp(0.0, 1.0 - u);
    (u as f32, v as f32)
}

/// I(P) for every patch by eq. (5), with the colour-bleeding obscurance when given:
/// `I_c = (I_A,c + I_S,c)·W_c + I_S,c` ([`crate::model::extras::illuminate_albedo`]); without
/// it, [`super::light_patches`] with w. The shadow rays are the same either way: the direct
/// term I_S is [`super::light_patches`] of w = 0.
pub fn light_patches_albedo(
    backend: &dyn Backend,
    mesh: &Mesh,
    patches: &[Patch],
    (w, albedo): (&[f32], Option<&[[f32; 3]]>),
    lights: &crate::model::light::Lights,
    params: &BakeParams,
    control: &Control,
) -> Result<(Vec<[f32; 3]>, crate::model::light::ShadowStats)> {
    let Some(albedo) = albedo else {
        return super::light_patches(backend, mesh, patches, w, lights, params, control);
    };
    if albedo.len() != patches.len() {
        return Err(Error::InvalidArgument(format!(
            "{} values of W_c for {} patches",
            albedo.len(),
            patches.len()
        )));
    }
    let zeros = vec![0f32; patches.len()];
    let (i_s, stats) =
        super::light_patches(backend, mesh, patches, &zeros, lights, params, control)?;
    let rgb = albedo
        .iter()
        .zip(&i_s)
        .map(|(&wc, &s)| crate::model::extras::illuminate_albedo(wc, lights.ambient, s))
        .collect();
    Ok((rgb, stats))
}
