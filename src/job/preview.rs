//! The preview images' shading: `render.png` by w and `render-lit.png` by the lit result,
//! per vertex or from the dilated lightmap, through [`render`](super::render::render).

use super::render::{Shade, render};
use crate::backend::Backend;
use crate::output::lightmap::Lightmap;
use crate::patch::Layout;
use crate::scene::Mesh;

/// Size of `render.png`.
pub const RENDER_SIZE: (u32, u32) = (960, 720);

/// `render.png`, `size` pixels: the scene shaded by w (per vertex, or from the dilated
/// lightmap `map`), in the AO convention ([`Shade::obscurance`]).
pub fn render_w(
    tracer: &dyn Backend,
    mesh: &Mesh,
    layout: &Layout,
    w: &[f32],
    map: Option<&Lightmap>,
    (wd, ht): (u32, u32),
) -> Vec<u8> {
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

/// `render-lit.png`, `size` pixels: the lit result scaled by `exposure` ([`exposure_for`]);
/// `None` without lights.
pub fn render_lit(
    tracer: &dyn Backend,
    mesh: &Mesh,
    layout: &Layout,
    rgb: Option<&[[f32; 3]]>,
    map: Option<&Lightmap>,
    exposure: f32,
    (wd, ht): (u32, u32),
) -> Option<Vec<u8>> {
    match (layout, map) {
        (Layout::Lightmap { uv_set, .. }, Some(map)) => {
            map.rgb.as_ref()?;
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
            let shade = LitVertexShade {
                mesh,
                rgb,
                exposure,
            };
            Some(render(tracer, mesh, &shade, wd, ht))
        }
    }
}

struct VertexShade<'a> {
    mesh: &'a Mesh,
    w: &'a [f32],
}

impl Shade for VertexShade<'_> {
    fn obscurance(&self) -> bool {
        true
    }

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
    fn obscurance(&self) -> bool {
        true
    }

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
pub fn exposure_for(values: impl Iterator<Item = [f32; 3]>) -> f32 {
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
