//! A preview render of the baked scene, shaded by w, so a person sees the result at a glance.
//!
//! The camera looks at the scene bounds from the front, above and to the right (+Y up, from
//! +Z), like a modeller's default view. Faces turned away from the camera are looked through,
//! so a closed room shows its inside (a cut-away) instead of its outer walls.
//!
//! The shading of the previews (by w, and lit by exposure) is here too: [`render_w`],
//! [`render_lit`].

use crate::backend::{Backend, Ray};
use crate::output::lightmap::Lightmap;
use crate::output::png::srgb_encode;
use crate::patch::Layout;
use crate::scene::Mesh;
use glam::Vec3;
use rayon::prelude::*;

/// Size of `render.png`.
pub const RENDER_SIZE: (u32, u32) = (960, 720);

/// `render.png`: the scene shaded by w (per vertex, or from the dilated lightmap `map`).
pub fn render_w(
    tracer: &dyn Backend,
    mesh: &Mesh,
    layout: &Layout,
    w: &[f32],
    map: Option<&Lightmap>,
) -> Vec<u8> {
    let (wd, ht) = RENDER_SIZE;
    match (layout, map) {
        (Layout::Lightmap { uv_set, .. }, Some(map)) => {
            let shade = LightmapShade {
                mesh,
                map,
                uv_set: *uv_set,
            };
            render(tracer, mesh, &shade, wd, ht)
        }
        _ => render(tracer, mesh, &VertexShade { mesh, w }, wd, ht),
    }
}

/// `render-lit.png`: the lit result, exposed for people ([`exposure_for`]); `None` without
/// lights.
pub fn render_lit(
    tracer: &dyn Backend,
    mesh: &Mesh,
    layout: &Layout,
    rgb: Option<&[[f32; 3]]>,
    map: Option<&Lightmap>,
) -> Option<Vec<u8>> {
    let (wd, ht) = RENDER_SIZE;
    match (layout, map) {
        (Layout::Lightmap { uv_set, .. }, Some(map)) => {
            let lit_rgb = map.rgb.as_ref()?;
            let exposure = exposure_for(
                lit_rgb
                    .iter()
                    .zip(&map.coverage)
                    .filter(|(_, c)| **c > 0.0)
                    .map(|(v, _)| *v),
            );
            let shade = LitLightmapShade {
                mesh,
                map,
                uv_set: *uv_set,
                exposure,
            };
            Some(render(tracer, mesh, &shade, wd, ht))
        }
        _ => {
            let rgb = rgb?;
            let exposure = exposure_for(rgb.iter().copied());
            let shade = LitVertexShade {
                mesh,
                rgb,
                exposure,
            };
            Some(render(tracer, mesh, &shade, wd, ht))
        }
    }
}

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

struct VertexShade<'a> {
    mesh: &'a Mesh,
    w: &'a [f32],
}

impl Shade for VertexShade<'_> {
    fn shade(&self, tri: u32, b: [f32; 3]) -> [f32; 3] {
        let idx = self.mesh.indices()[tri as usize];
        let v = (0..3).map(|k| self.w[idx[k] as usize] * b[k]).sum::<f32>();
        [v; 3]
    }
}

struct LightmapShade<'a> {
    mesh: &'a Mesh,
    map: &'a Lightmap,
    uv_set: usize,
}

impl Shade for LightmapShade<'_> {
    fn shade(&self, tri: u32, b: [f32; 3]) -> [f32; 3] {
        let (u, v) = interp_uv(self.mesh, self.uv_set, tri, b);
        [bilinear(self.map.width, self.map.height, |k| self.map.w[k], u, v); 3]
    }
}

/// Bilinear lookup at UV (u, v) of a `width × height` texel function, as a GPU samples a
/// lightmap (clamp to edge).
fn bilinear(width: u32, height: u32, at: impl Fn(usize) -> f32, u: f32, v: f32) -> f32 {
    let (w, h) = (i64::from(width), i64::from(height));
    let x = u * width as f32 - 0.5;
    let y = v * height as f32 - 0.5;
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let px = |xi: i64, yi: i64| at((yi.clamp(0, h - 1) * w + xi.clamp(0, w - 1)) as usize);
    let (x0, y0) = (x0 as i64, y0 as i64);
    let top = px(x0, y0) * (1.0 - fx) + px(x0 + 1, y0) * fx;
    let bot = px(x0, y0 + 1) * (1.0 - fx) + px(x0 + 1, y0 + 1) * fx;
    top * (1.0 - fy) + bot * fy
}

/// Exposure for lit previews: the 95th percentile of luminance maps to 0.9, so a bright light
/// does not wash out the image. Documented in README (previews are for people, not data).
fn exposure_for(values: impl Iterator<Item = [f32; 3]>) -> f32 {
    let mut lum: Vec<f32> = values
        .map(|c| 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2])
        .filter(|l| l.is_finite())
        .collect();
    if lum.is_empty() {
        return 1.0;
    }
    let k = (lum.len() - 1) * 95 / 100;
    let (_, p95, _) = lum.select_nth_unstable_by(k, f32::total_cmp);
    if *p95 > 0.0 { 0.9 / *p95 } else { 1.0 }
}

struct LitVertexShade<'a> {
    mesh: &'a Mesh,
    rgb: &'a [[f32; 3]],
    exposure: f32,
}

impl Shade for LitVertexShade<'_> {
    fn shade(&self, tri: u32, b: [f32; 3]) -> [f32; 3] {
        let idx = self.mesh.indices()[tri as usize];
        [0, 1, 2].map(|c| {
            (0..3)
                .map(|k| self.rgb[idx[k] as usize][c] * b[k])
                .sum::<f32>()
                * self.exposure
        })
    }
}

struct LitLightmapShade<'a> {
    mesh: &'a Mesh,
    map: &'a Lightmap,
    uv_set: usize,
    exposure: f32,
}

impl Shade for LitLightmapShade<'_> {
    fn shade(&self, tri: u32, b: [f32; 3]) -> [f32; 3] {
        let (u, v) = interp_uv(self.mesh, self.uv_set, tri, b);
        let Some(rgb) = &self.map.rgb else {
            return [0.0; 3];
        };
        [0, 1, 2]
            .map(|c| bilinear(self.map.width, self.map.height, |k| rgb[k][c], u, v) * self.exposure)
    }
}

fn interp_uv(mesh: &Mesh, uv_set: usize, tri: u32, b: [f32; 3]) -> (f32, f32) {
    let uvs = &mesh.uv_sets[uv_set];
    let idx = mesh.indices()[tri as usize];
    let (mut u, mut v) = (0.0, 0.0);
    for k in 0..3 {
        u += uvs[idx[k] as usize][0] * b[k];
        v += uvs[idx[k] as usize][1] * b[k];
    }
    (u, v)
}
