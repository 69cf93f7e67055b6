//! A preview render of the baked scene, so a person sees the result at a glance.
//!
//! The camera looks at the scene bounds from the front, above and to the right (+Y up, from
//! +Z), like a modeller's default view, at the nearest distance that keeps the whole bounding
//! box in the frame (any size, any aspect). Faces turned away from the camera are looked
//! through, so a closed room shows its inside (a cut-away) instead of its outer walls.
//!
//! Two looks ([`Shade::obscurance`]): obscurance is shown in the AO convention, as its value
//! (code = 255·w·k, no transfer curve, like a "Non-Color" AO map), times a soft key light
//! k = [`KEY_AMBIENT`] + (1 − [`KEY_AMBIENT`])·max(0, n·key) from above-left-front of the
//! camera, so faces of equal w (white blocks on white walls) still read apart. Light (the lit
//! result) is shown as it is, sRGB-encoded.
//!
//! Parts that only occlude (outside a bake's `--targets`: the tracer's triangles past the
//! receivers' mesh) have no result to show and are looked through like back faces, so the
//! preview shows the targets (framed on them) with the shadows the occluders cast.
//!
//! What the pixels show (w, or the lit result) is in `preview.rs`.

use crate::backend::{Backend, Hit, Ray};
use crate::output::png::{linear_encode, srgb_encode};
use crate::scene::Mesh;
use glam::Vec3;
use rayon::prelude::*;

/// What the renderer asks of the bake: the value at a surface point.
pub trait Shade: Sync {
    /// Linear RGB at barycentric `b` of triangle `tri`.
    fn shade(&self, tri: u32, b: [f32; 3]) -> [f32; 3];
    /// Whether the values are obscurance (shown as their value times the soft key light)
    /// rather than light (shown sRGB-encoded, as is).
    fn obscurance(&self) -> bool {
        false
    }
}

/// The key light's floor: a face turned away from the key still shows 60% of its w.
pub const KEY_AMBIENT: f32 = 0.6;

/// Direction of the key light in the camera's frame (right, up, toward the camera); the
/// viewer page (assets/viewer/viewer.js) uses the same.
pub const KEY_DIR: [f32; 3] = [0.4, 1.0, 0.6];

/// Render `width × height` pixels; returns 8-bit RGB, rows top to bottom (see the module doc
/// for the two looks).
pub fn render(
    backend: &dyn Backend,
    mesh: &Mesh,
    shade: &dyn Shade,
    width: u32,
    height: u32,
) -> Vec<u8> {
    let centre = (mesh.bounds_min + mesh.bounds_max) * 0.5;
    let radius = mesh.radius().max(f32::MIN_POSITIVE);
    let view = Vec3::new(0.55, 0.5, 1.0).normalize();
    let fov = 40f32.to_radians();
    let fwd = -view;
    let right = fwd.cross(Vec3::Y).normalize();
    let up = right.cross(fwd);
    let aspect = width as f32 / height as f32;
    let tan = (fov * 0.5).tan();
    // The nearest eye distance that keeps all eight corners of the bounds in the frame.
    let mut dist = 0.0f32;
    for k in 0..8 {
        let c = Vec3::new(
            if k & 1 == 0 {
                mesh.bounds_min.x
            } else {
                mesh.bounds_max.x
            },
            if k & 2 == 0 {
                mesh.bounds_min.y
            } else {
                mesh.bounds_max.y
            },
            if k & 4 == 0 {
                mesh.bounds_min.z
            } else {
                mesh.bounds_max.z
            },
        ) - centre;
        let along = c.dot(view);
        let need = (c.dot(right).abs() / (tan * aspect)).max(c.dot(up).abs() / tan);
        dist = dist.max(along + need * 1.04);
    }
    let dist = dist.max(radius * 0.1);
    let eye = centre + view * dist;
    let t_max = 2.0 * dist + 4.0 * radius;
    let key = (right * KEY_DIR[0] + up * KEY_DIR[1] + view * KEY_DIR[2]).normalize();
    let obscurance = shade.obscurance();
    let pixel = |x: usize, y: usize| {
        let sx = (2.0 * (x as f32 + 0.5) / width as f32 - 1.0) * tan * aspect;
        let sy = (1.0 - 2.0 * (y as f32 + 0.5) / height as f32) * tan;
        (fwd + right * sx + up * sy).normalize()
    };
    // Camera rays share the eye: blocks of TILE × TILE pixels go to the backend as one call
    // from there (packets of neighbouring pixels, which enter the same nodes); only rays
    // that first meet a back face or an occluder continue one at a time.
    const TILE: usize = 8;
    let order: Vec<u16> = (0..(TILE * TILE) as u16).collect();
    let w = width as usize;
    let mut px = vec![0u8; w * height as usize * 3];
    px.par_chunks_mut(w * 3 * TILE)
        .enumerate()
        .for_each(|(ty, rows)| {
            let rows_here = rows.len() / (w * 3);
            let mut dirs = Vec::with_capacity(TILE * TILE);
            let mut at = Vec::with_capacity(TILE * TILE);
            let mut hits = vec![None; TILE * TILE];
            for tx in (0..w).step_by(TILE) {
                dirs.clear();
                at.clear();
                for dy in 0..rows_here {
                    for x in tx..(tx + TILE).min(w) {
                        dirs.push(pixel(x, ty * TILE + dy));
                        at.push(dy * w * 3 + 3 * x);
                    }
                }
                let n = dirs.len();
                backend.closest_from(eye, &dirs, &order[..n], t_max, &mut hits[..n]);
                for j in 0..n {
                    let code = match trace_front(backend, mesh, shade, eye, dirs[j], t_max, hits[j])
                    {
                        Some((c, n)) if obscurance => {
                            let k = KEY_AMBIENT + (1.0 - KEY_AMBIENT) * n.dot(key).max(0.0);
                            c.map(|v| linear_encode(v * k))
                        }
                        Some((c, _)) => c.map(srgb_encode),
                        None => BACKDROP,
                    };
                    rows[at[j]..at[j] + 3].copy_from_slice(&code);
                }
            }
        });
    px
}

/// The backdrop where no surface is hit: a dark blue-grey, below any lit w.
const BACKDROP: [u8; 3] = [20, 23, 31];

/// The first camera-facing surface along the ray: its shade and its unit normal (the file's
/// vertex normals interpolated when it has them, else the face normal), turned to the camera.
/// `first`: the ray's closest hit from the eye, already traced.
fn trace_front(
    backend: &dyn Backend,
    mesh: &Mesh,
    shade: &dyn Shade,
    eye: Vec3,
    dir: Vec3,
    t_max: f32,
    first: Option<Hit>,
) -> Option<([f32; 3], Vec3)> {
    let mut origin = eye;
    let mut left = t_max;
    for i in 0..16 {
        let hit = if i == 0 {
            first?
        } else {
            backend.closest(&Ray { origin, dir }, left)?
        };
        // An occluder traced as an instance around the receivers has no corners here (and no
        // result): look through it.
        let own = (hit.prim as usize) < mesh.triangle_count();
        let [a, b, c] = if own {
            mesh.triangle(hit.prim as usize)
        } else {
            [Vec3::ZERO; 3]
        };
        let n = (b - a).cross(c - a);
        let p = origin + dir * hit.t;
        if own && n.dot(dir) < 0.0 {
            let bary = barycentric(a, b, c, p);
            return Some((
                shade.shade(hit.prim, bary),
                shading_normal(mesh, hit.prim, bary, n, dir),
            ));
        }
        // Back face: continue just past it.
        let step = hit.t + 1e-4 * mesh.radius();
        origin += dir * step;
        left -= step;
        if left <= 0.0 {
            return None;
        }
    }
    None
}

fn shading_normal(mesh: &Mesh, tri: u32, b: [f32; 3], face: Vec3, dir: Vec3) -> Vec3 {
    let face = face.normalize_or_zero();
    let smooth = mesh.normals.as_ref().and_then(|ns| {
        let idx = mesh.indices().get(tri as usize)?;
        let mut s = Vec3::ZERO;
        for k in 0..3 {
            s += *ns.get(idx[k] as usize)? * b[k];
        }
        Some(s.normalize_or_zero())
    });
    // A file normal that faces away from the camera (bad normals) would shade black: use the
    // face's own.
    match smooth {
        Some(n) if n.dot(dir) < 0.0 => n,
        _ => face,
    }
}

fn barycentric(a: Vec3, b: Vec3, c: Vec3, p: Vec3) -> [f32; 3] {
    // In f64: the products of four lengths overflow f32 on a scene 1e10 across (∞ − ∞ = NaN,
    // and `clamp` panics on a NaN bound).
    let (a, b, c, p) = (a.as_dvec3(), b.as_dvec3(), c.as_dvec3(), p.as_dvec3());
    let (v0, v1, v2) = (b - a, c - a, p - a);
    let (d00, d01, d11) = (v0.dot(v0), v0.dot(v1), v1.dot(v1));
    let (d20, d21) = (v2.dot(v0), v2.dot(v1));
    let den = d00 * d11 - d01 * d01;
    let v = (d11 * d20 - d01 * d21) / den;
    let w = (d00 * d21 - d01 * d20) / den;
    if !(v.is_finite() && w.is_finite()) {
        return [1.0 / 3.0; 3];
    }
    let v = v.clamp(0.0, 1.0);
    let w = w.clamp(0.0, 1.0 - v);
    [(1.0 - v - w) as f32, v as f32, w as f32]
}
