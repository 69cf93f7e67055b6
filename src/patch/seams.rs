//! Lightmap seams: an edge shared by two triangles in 3D that lies in two places of the UV set
//! (two charts' borders). Both sides sample the same surface, but their texels are baked
//! independently, so a bilinear lookup shows a step across the seam. [`seam_texel_pairs`]
//! finds, along every smooth seam (faces within 25° of each other), the texel on each side at the same surface point; [`stitch`] makes
//! each pair agree (their mean, a few Gauss–Seidel sweeps in a fixed order, so the result is
//! deterministic); [`seam_difference`] measures the mean |w_a − w_b| over the pairs.
//!
//! May use: `scene`.

use crate::scene::Mesh;
use rayon::prelude::*;

/// Faces meeting at a seam are stitched when their normals are within about 25° (cos ≥ 0.9).
pub const SMOOTH: f32 = 0.9;

/// Texel pairs `(a, b)` (indices `y * width + x`) that see the same surface point from the two
/// sides of a seam of UV set `set` on a `width × height` map.
pub fn seam_texel_pairs(mesh: &Mesh, set: usize, width: u32, height: u32) -> Vec<(u32, u32)> {
    let Some(uvs) = mesh.uv_sets.get(set) else {
        return Vec::new();
    };
    let pos = mesh.positions();
    let key = |i: u32| pos[i as usize].map(f32::to_bits);
    // Every triangle edge as (3D edge ordered by position bits, its place 3t + k, the UV edge
    // in that order, the face normal), sorted by edge then place: each 3D edge's UV edges lie
    // together in triangle order. A parallel sort, where a map of per-edge lists took 50–75 ms
    // (one thread) of a 1M-texel lightmap's writing.
    type Side = ([u32; 3], [u32; 3], u32, [f32; 2], [f32; 2], glam::Vec3);
    let mut sides: Vec<Side> = mesh
        .indices()
        .par_iter()
        .enumerate()
        .flat_map_iter(|(t, tri)| {
            let [p0, p1, p2] = mesh.triangle(t);
            let n = (p1 - p0).cross(p2 - p0).normalize_or_zero();
            (0..3).filter_map(move |k| {
                let (i, j) = (tri[k], tri[(k + 1) % 3]);
                let (ki, kj) = (key(i), key(j));
                let (a, b, ua, ub) = if ki <= kj {
                    (ki, kj, uvs[i as usize], uvs[j as usize])
                } else {
                    (kj, ki, uvs[j as usize], uvs[i as usize])
                };
                (a != b).then_some((a, b, (3 * t + k) as u32, ua, ub, n))
            })
        })
        .collect();
    sides.par_sort_unstable_by_key(|s| (s.0, s.1, s.2));
    let (w, h) = (width as f32, height as f32);
    let texel = |uv: [f32; 2]| -> u32 {
        let x = ((uv[0] * w).floor().max(0.0) as u32).min(width - 1);
        let y = ((uv[1] * h).floor().max(0.0) as u32).min(height - 1);
        y * width + x
    };
    let mut pairs = Vec::new();
    for edge in sides.chunk_by(|x, y| (x.0, x.1) == (y.0, y.1)) {
        let [(_, _, _, a0, a1, na), (_, _, _, b0, b1, nb)] = edge[..] else {
            continue;
        };
        // Only smooth seams: across a crease the two faces see different hemispheres and
        // rightly differ.
        if na.dot(nb) < SMOOTH {
            continue;
        }
        let same =
            |p: [f32; 2], q: [f32; 2]| (p[0] - q[0]).abs() < 1e-7 && (p[1] - q[1]).abs() < 1e-7;
        if same(a0, b0) && same(a1, b1) {
            continue;
        }
        let len = |p: [f32; 2], q: [f32; 2]| ((p[0] - q[0]) * w).hypot((p[1] - q[1]) * h);
        let n = (len(a0, a1).max(len(b0, b1)) * 2.0)
            .ceil()
            .clamp(1.0, 4096.0) as usize;
        for s in 0..n {
            let t = (s as f32 + 0.5) / n as f32;
            let lerp =
                |p: [f32; 2], q: [f32; 2]| [p[0] + (q[0] - p[0]) * t, p[1] + (q[1] - p[1]) * t];
            let (ta, tb) = (texel(lerp(a0, a1)), texel(lerp(b0, b1)));
            if ta != tb && pairs.last() != Some(&(ta, tb)) {
                pairs.push((ta, tb));
            }
        }
    }
    pairs
}

/// Mean |value(a) − value(b)| over the pairs whose texels are both covered (0 for none).
pub fn seam_difference(w: &[f32], covered: &[f32], pairs: &[(u32, u32)]) -> f64 {
    let (mut sum, mut n) = (0.0f64, 0usize);
    for &(a, b) in pairs {
        let (a, b) = (a as usize, b as usize);
        if covered[a] > 0.0 && covered[b] > 0.0 {
            sum += f64::from((w[a] - w[b]).abs());
            n += 1;
        }
    }
    if n == 0 { 0.0 } else { sum / n as f64 }
}

/// Make the covered texels of every pair agree: `sweeps` passes, each setting both to their
/// mean in pair order, for w and (with lights) the lit rgb.
pub fn stitch(
    w: &mut [f32],
    mut rgb: Option<&mut [[f32; 3]]>,
    covered: &[f32],
    pairs: &[(u32, u32)],
    sweeps: usize,
) {
    for _ in 0..sweeps {
        for &(a, b) in pairs {
            let (a, b) = (a as usize, b as usize);
            if !(covered[a] > 0.0 && covered[b] > 0.0) {
                continue;
            }
            let m = (w[a] + w[b]) * 0.5;
            w[a] = m;
            w[b] = m;
            if let Some(c) = rgb.as_deref_mut() {
                let m = [0, 1, 2].map(|k| (c[a][k] + c[b][k]) * 0.5);
                c[a] = m;
                c[b] = m;
            }
        }
    }
}
