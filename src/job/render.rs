//! A preview render of the baked scene, shaded by w, so a person sees the result at a glance.
//!
//! The camera looks at the scene bounds from the front, above and to the right (+Y up, from
//! +Z), like a modeller's default view. Faces turned away from the camera are looked through,
//! so a closed room shows its inside (a cut-away) instead of its outer walls.
//!
//! What the pixels show (w, or the lit result) is in `preview.rs`.

use crate::backend::{Backend, Ray};
use crate::output::png::srgb_encode;
use crate::scene::Mesh;
use glam::Vec3;
use rayon::prelude::*;

/// What the renderer asks of the bake: the value at a surface point.
pub trait Shade: Sync {
    /// Linear RGB at barycentric `b` of triangle `tri`.
    fn shade(&self, tri: u32, b: [f32; 3]) -> [f32; 3];
}

/// Render `width × height` pixels; returns 8-bit sRGB RGB, rows top to bottom.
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
    let mut px = vec![0u8; (width * height * 3) as usize];
    px.par_chunks_mut((width * 3) as usize)
        .enumerate()
        .for_each(|(y, row)| {
            for x in 0..width as usize {
                let sx = (2.0 * (x as f32 + 0.5) / width as f32 - 1.0) * tan * aspect;
                let sy = (1.0 - 2.0 * (y as f32 + 0.5) / height as f32) * tan;
                let dir = (fwd + right * sx + up * sy).normalize();
                let c = trace_front(backend, mesh, shade, eye, dir, t_max)
                    .unwrap_or([0.08, 0.09, 0.12]);
                for k in 0..3 {
                    row[3 * x + k] = srgb_encode(c[k]);
                }
            }
        });
    px
}

/// The first camera-facing surface along the ray, shaded.
fn trace_front(
    backend: &dyn Backend,
    mesh: &Mesh,
    shade: &dyn Shade,
    eye: Vec3,
    dir: Vec3,
    t_max: f32,
) -> Option<[f32; 3]> {
    let mut origin = eye;
    let mut left = t_max;
    for _ in 0..16 {
        let hit = backend.closest(&Ray { origin, dir }, left)?;
        let [a, b, c] = mesh.triangle(hit.prim as usize);
        let n = (b - a).cross(c - a);
        let p = origin + dir * hit.t;
        if n.dot(dir) < 0.0 {
            return Some(shade.shade(hit.prim, barycentric(a, b, c, p)));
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

fn barycentric(a: Vec3, b: Vec3, c: Vec3, p: Vec3) -> [f32; 3] {
    let (v0, v1, v2) = (b - a, c - a, p - a);
    let (d00, d01, d11) = (v0.dot(v0), v0.dot(v1), v1.dot(v1));
    let (d20, d21) = (v2.dot(v0), v2.dot(v1));
    let den = d00 * d11 - d01 * d01;
    if den == 0.0 {
        return [1.0 / 3.0; 3];
    }
    let v = ((d11 * d20 - d01 * d21) / den).clamp(0.0, 1.0);
    let w = ((d00 * d21 - d01 * d20) / den).clamp(0.0, 1.0 - v);
    [1.0 - v - w, v, w]
}
