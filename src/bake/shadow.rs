//! Lighting patches with eq. (5)–(6): shadow rays from each patch to each light, run over the
//! same Morton-ordered tiles as the obscurance trace. Shadow rays are not capped at L_max: a
//! point light's ray is `dir = light − origin` with `t_max` just below 1, so it stops just short
//! of the light; a directional light's ray is unbounded.
//!
//! Skips, each counted: no lights → nothing; β = 1 → visibility cannot matter, no rays; a light
//! behind every patch of a tile → that tile is skipped for that light; a light behind one patch
//! → no ray for it.

use super::{Control, ray_origin, resolve_triangles, tile_jobs, tile_order, with_pool};
use crate::backend::{Backend, Ray};
use crate::baked::BakeParams;
use crate::error::{Error, Result};
use crate::model::light::{Light, LightKind, Lights, ShadowStats, illuminate, unshadowed};
use crate::patch::Patch;
use crate::scene::Mesh;
use rayon::prelude::*;
use std::sync::atomic::Ordering;

/// Shadow rays end this fraction of the way short of a point light.
const SHORT_OF_LIGHT: f32 = 1.0 / 16384.0;

/// I(P) for every patch, from its obscurance `w` (by patch id). `w` is taken as stored (f32)
/// so that relighting from the cache gives exactly what the bake gave.
pub fn light_patches(
    backend: &dyn Backend,
    mesh: &Mesh,
    patches: &[Patch],
    w: &[f32],
    lights: &Lights,
    params: &BakeParams,
    control: &Control,
) -> Result<(Vec<[f32; 3]>, ShadowStats)> {
    if w.len() != patches.len() {
        return Err(Error::InvalidArgument(format!(
            "{} values of w for {} patches",
            w.len(),
            patches.len()
        )));
    }
    control.set_phase(super::Phase::Lighting);
    // Lights in the mesh's re-centred frame, in f64.
    let local: Vec<Light> = lights
        .lights
        .iter()
        .map(|l| Light {
            kind: match l.kind {
                LightKind::Point(p) => LightKind::Point(p - mesh.shift),
                d => d,
            },
            intensity: l.intensity,
        })
        .collect();
    let order = tile_order(mesh, patches);
    let scale = mesh.radius();
    let tris = if lights.lights.is_empty() {
        vec![None; patches.len()]
    } else {
        resolve_triangles(mesh, patches, None)
    };
    let tiles: Vec<Option<LitTile>> = with_pool(params.threads, || {
        tile_jobs(&order, params)
            .map(|ids| {
                if control.cancel.load(Ordering::Relaxed) {
                    return None;
                }
                Some(light_tile(
                    backend, mesh, patches, &tris, w, lights, &local, ids, scale,
                ))
            })
            .collect()
    })?;
    let mut rgb = vec![[0f32; 3]; patches.len()];
    let mut stats = ShadowStats {
        lights: lights.lights.len() as u64,
        ..ShadowStats::default()
    };
    for t in tiles {
        let Some((vals, s)) = t else {
            return Err(Error::Cancelled);
        };
        stats += s;
        for (id, c) in vals {
            rgb[id as usize] = c;
        }
    }
    Ok((rgb, stats))
}

/// One lit tile: each patch id with its I(P) (RGB), and what lighting the tile traced and skipped.
type LitTile = (Vec<(u32, [f32; 3])>, ShadowStats);

#[allow(clippy::too_many_arguments)]
fn light_tile(
    backend: &dyn Backend,
    mesh: &Mesh,
    patches: &[Patch],
    tris: &[Option<u32>],
    w: &[f32],
    lights: &Lights,
    local: &[Light],
    ids: &[u32],
    scale: f32,
) -> LitTile {
    let mut stats = ShadowStats::default();
    let mut i_s = vec![[0f64; 3]; ids.len()];
    let mut rays = Vec::with_capacity(ids.len());
    let mut slots = Vec::with_capacity(ids.len());
    let mut terms = Vec::with_capacity(ids.len());
    let mut occ = Vec::with_capacity(ids.len());
    for l in local {
        rays.clear();
        slots.clear();
        terms.clear();
        for (k, &id) in ids.iter().enumerate() {
            let p = &patches[id as usize];
            if let Some((term, to_light)) =
                unshadowed(l, p.position.as_dvec3(), p.normal.as_dvec3())
            {
                slots.push(k);
                terms.push(term);
                let origin = ray_origin(mesh, p, tris[id as usize], scale);
                let dir = match l.kind {
                    LightKind::Point(pos) => (pos - origin.as_dvec3()).as_vec3(),
                    LightKind::Directional(_) => to_light.as_vec3(),
                };
                rays.push(Ray { origin, dir });
            }
        }
        let behind = (ids.len() - slots.len()) as u64;
        if slots.is_empty() {
            // The light is behind every patch of this tile.
            stats.tiles_skipped += 1;
        }
        stats.skipped_behind += behind;
        if slots.is_empty() {
            continue;
        }
        if lights.beta >= 1.0 {
            stats.skipped_beta_one += slots.len() as u64;
            for (&k, t) in slots.iter().zip(&terms) {
                for c in 0..3 {
                    i_s[k][c] += t[c];
                }
            }
            continue;
        }
        let t_max = match l.kind {
            LightKind::Point(_) => 1.0 - SHORT_OF_LIGHT,
            LightKind::Directional(_) => f32::INFINITY,
        };
        occ.clear();
        occ.resize(rays.len(), false);
        backend.occluded_batch(&rays, t_max, &mut occ);
        stats.shadow_rays += rays.len() as u64;
        for ((&k, t), &o) in slots.iter().zip(&terms).zip(&occ) {
            let delta = if o { lights.beta } else { 1.0 };
            for c in 0..3 {
                i_s[k][c] += delta * t[c];
            }
        }
    }
    let out = ids
        .iter()
        .zip(&i_s)
        .map(|(&id, is)| {
            let c = illuminate(f64::from(w[id as usize]), lights.ambient, *is);
            (id, c.map(|x| x as f32))
        })
        .collect();
    (out, stats)
}
