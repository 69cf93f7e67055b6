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
//! One ray per pixel centre, then adaptive anti-aliasing (`antialias`): where neighbouring
//! pixels differ by more than smooth shading does (edges, silhouettes, a crack thinner than a
//! pixel), four sub-samples replace the centre's, averaged as light (before the transfer
//! curve), and refinement follows a feature from pixel to pixel while it keeps differing. A
//! 0.3 px gap between two boards then shows as a faint unbroken line, not as dots.
//!
//! What the pixels show (w, or the lit result) is in `preview.rs`.

use crate::backend::{Backend, Ray};
use crate::output::png::{linear_encode, srgb_decode, srgb_encode};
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
    // Camera rays share the eye: blocks of TILE × TILE pixels go to the backend as one call
    // from there (packets of neighbouring pixels, which enter the same nodes).
    const TILE: usize = 8;
    // Pixels are computed as display values in [0, 1] before the look's transfer (none for
    // obscurance, sRGB for light), so sub-samples average as light does, not as codes do.
    let encode = |v: [f32; 3]| {
        v.map(if obscurance {
            linear_encode
        } else {
            srgb_encode
        })
    };
    let backdrop = BACKDROP.map(|c| {
        if obscurance {
            f32::from(c) / 255.0
        } else {
            srgb_decode(c)
        }
    });
    let display = |front: Option<([f32; 3], Vec3)>| -> [f32; 3] {
        let v = match front {
            Some((c, n)) if obscurance => {
                let k = KEY_AMBIENT + (1.0 - KEY_AMBIENT) * n.dot(key).max(0.0);
                c.map(|v| v * k)
            }
            Some((c, _)) => c,
            None => return backdrop,
        };
        // Clamped per sample: one over-exposed sub-sample must not brighten its neighbours.
        v.map(|x| if x.is_nan() { 0.0 } else { x.clamp(0.0, 1.0) })
    };
    // A block of rays from the eye (at most TILE × TILE): their display values.
    let block = |dirs: &[Vec3], out: &mut [[f32; 3]]| {
        let mut fronts = [None; TILE * TILE];
        trace_front(
            backend,
            mesh,
            shade,
            eye,
            dirs,
            t_max,
            &mut fronts[..dirs.len()],
        );
        for (o, f) in out.iter_mut().zip(fronts) {
            *o = display(f);
        }
    };
    // `(x, y)`: a point of the image plane in pixels (pixel centres at + 0.5).
    let dir_at = |x: f32, y: f32| {
        let sx = (2.0 * x / width as f32 - 1.0) * tan * aspect;
        let sy = (1.0 - 2.0 * y / height as f32) * tan;
        (fwd + right * sx + up * sy).normalize()
    };
    let w = width as usize;
    let h = height as usize;
    let mut value = vec![[0f32; 3]; w * h];
    value
        .par_chunks_mut(w * TILE)
        .enumerate()
        .for_each(|(ty, rows)| {
            let rows_here = rows.len() / w;
            let mut dirs = Vec::with_capacity(TILE * TILE);
            let mut at = Vec::with_capacity(TILE * TILE);
            let mut vals = [[0f32; 3]; TILE * TILE];
            for tx in (0..w).step_by(TILE) {
                dirs.clear();
                at.clear();
                for dy in 0..rows_here {
                    for x in tx..(tx + TILE).min(w) {
                        dirs.push(dir_at(x as f32 + 0.5, (ty * TILE + dy) as f32 + 0.5));
                        at.push(dy * w + x);
                    }
                }
                block(&dirs, &mut vals[..dirs.len()]);
                for (&i, v) in at.iter().zip(vals) {
                    rows[i] = v;
                }
            }
        });
    let codes = antialias(&mut value, w, h, &encode, |pixels, out| {
        // The pixels' sub-samples (a fixed pattern: the same image for any thread count),
        // traced from the eye as one call, averaged.
        let mut dirs = [Vec3::ZERO; AA_BATCH * AA_PATTERN.len()];
        let mut n = 0;
        for &i in pixels {
            let (x, y) = ((i % w) as f32 + 0.5, (i / w) as f32 + 0.5);
            for (ox, oy) in AA_PATTERN {
                dirs[n] = dir_at(x + ox, y + oy);
                n += 1;
            }
        }
        let mut vals = [[0f32; 3]; AA_BATCH * AA_PATTERN.len()];
        block(&dirs[..n], &mut vals[..n]);
        for (v, sub) in out.iter_mut().zip(vals.chunks(AA_PATTERN.len())) {
            let mut sum = [0f32; 3];
            for d in sub {
                for c in 0..3 {
                    sum[c] += d[c];
                }
            }
            *v = sum.map(|s| s / AA_PATTERN.len() as f32);
        }
    });
    codes.into_iter().flatten().collect()
}

/// Sub-sample offsets from a pixel's centre, in pixels, for the pixels [`antialias`] refines:
/// the 4× MSAA pattern of Direct3D (a rotated grid: no two share a row or a column of the
/// 4 × 4 grid, so near-horizontal and near-vertical edges get four distinct steps).
const AA_PATTERN: [(f32, f32); 4] = [
    (-2.0 / 16.0, -6.0 / 16.0),
    (6.0 / 16.0, -2.0 / 16.0),
    (-6.0 / 16.0, 2.0 / 16.0),
    (2.0 / 16.0, 6.0 / 16.0),
];
/// Pixels refined per backend call (their sub-samples make one 64-ray call).
const AA_BATCH: usize = 16;
/// Neighbouring codes (of 255, any channel) further apart than this mark both pixels for
/// sub-samples: an edge, a silhouette, or a feature thinner than a pixel that the centre
/// sample caught. Smooth shading changes by a few codes a pixel, so it is left alone.
const AA_EDGE: i32 = 10;
/// Rounds of refinement after the first: a pixel is refined when its refined neighbour now
/// differs from it, so a sub-pixel crack whose centre samples caught it only here and there
/// (a dotted line) is followed along its length.
const AA_ROUNDS: usize = 16;

/// Adaptive anti-aliasing of an image of display values; returns the codes. Pixels whose code
/// differs from a 4-neighbour's by more than [`AA_EDGE`] are replaced by `refine` (a batch of
/// pixel indices, their values out) instead of their centre sample; then, for up to
/// [`AA_ROUNDS`] rounds, the not yet refined neighbours of the pixels the last round refined,
/// where they now differ. Deterministic: each round's choice reads the image as the previous
/// round left it.
fn antialias(
    value: &mut [[f32; 3]],
    w: usize,
    h: usize,
    encode: &(impl Fn([f32; 3]) -> [u8; 3] + Sync),
    refine: impl Fn(&[usize], &mut [[f32; 3]]) + Sync,
) -> Vec<[u8; 3]> {
    let differ = |a: [u8; 3], b: [u8; 3]| {
        (0..3).any(|c| (i32::from(a[c]) - i32::from(b[c])).abs() > AA_EDGE)
    };
    let neighbours = move |i: usize| {
        let (x, y) = (i % w, i / w);
        [
            (x > 0).then(|| i - 1),
            (x + 1 < w).then(|| i + 1),
            (y > 0).then(|| i - w),
            (y + 1 < h).then(|| i + w),
        ]
        .into_iter()
        .flatten()
    };
    let mut codes: Vec<[u8; 3]> = value.par_iter().map(|v| encode(*v)).collect();
    let mut refined = vec![false; w * h];
    let mut pick: Vec<usize> = {
        let codes = &codes;
        (0..w * h)
            .into_par_iter()
            .filter(|&i| neighbours(i).any(|j| differ(codes[i], codes[j])))
            .collect()
    };
    for _ in 0..=AA_ROUNDS {
        if pick.is_empty() {
            break;
        }
        // Batches of nearby pixels: their sub-samples enter the same nodes.
        pick.sort_unstable_by_key(|&i| ((i / w) / 4, (i % w) / 4, i));
        let mut new = vec![[0f32; 3]; pick.len()];
        new.par_chunks_mut(AA_BATCH)
            .zip(pick.par_chunks(AA_BATCH))
            .for_each(|(out, pixels)| refine(pixels, out));
        for (&i, v) in pick.iter().zip(new) {
            value[i] = v;
            codes[i] = encode(v);
            refined[i] = true;
        }
        let mut next: Vec<usize> = pick
            .iter()
            .flat_map(|&i| {
                let codes = &codes;
                neighbours(i).filter(move |&j| differ(codes[i], codes[j]))
            })
            .filter(|&j| !refined[j])
            .collect();
        next.sort_unstable();
        next.dedup();
        pick = next;
    }
    codes
}

/// The backdrop where no surface is hit: a dark blue-grey, below any lit w.
const BACKDROP: [u8; 3] = [20, 23, 31];

/// The first camera-facing surface along each ray from the eye (at most 64): its shade and
/// its unit normal (the file's vertex normals interpolated when it has them, else the face
/// normal), turned to the camera; `None` where there is none within `t_max`. Rays that meet a
/// back face or an occluder first continue just past it, together (one batch call a round).
fn trace_front(
    backend: &dyn Backend,
    mesh: &Mesh,
    shade: &dyn Shade,
    eye: Vec3,
    dirs: &[Vec3],
    t_max: f32,
    out: &mut [Option<([f32; 3], Vec3)>],
) {
    const MAX: usize = 64;
    // Surfaces met along a ray (back faces, occluders, then the front) before it gives up.
    const LAYERS: usize = 16;
    let n = dirs.len();
    assert!(n <= MAX && out.len() == n);
    let mut hits = [None; MAX];
    let order: [u16; MAX] = std::array::from_fn(|i| i as u16);
    backend.closest_from(eye, dirs, &order[..n], t_max, &mut hits[..n]);
    // The rays still going: their index, origin and the length left of their segment.
    let mut going: Vec<(usize, Vec3, f32)> = (0..n).map(|i| (i, eye, t_max)).collect();
    let mut rays = Vec::with_capacity(n);
    for round in 0..LAYERS {
        let mut k = 0;
        for g in 0..going.len() {
            let (i, origin, left) = going[g];
            let dir = dirs[i];
            out[i] = None;
            // A continuation traced with the whole `t_max` stops at `left` as its own call did.
            let Some(hit) = hits[g].filter(|h| h.t <= left) else {
                continue;
            };
            // An occluder traced as an instance around the receivers has no corners here (and
            // no result): look through it.
            let own = (hit.prim as usize) < mesh.triangle_count();
            let [a, b, c] = if own {
                mesh.triangle(hit.prim as usize)
            } else {
                [Vec3::ZERO; 3]
            };
            let nrm = (b - a).cross(c - a);
            let p = origin + dir * hit.t;
            if own && nrm.dot(dir) < 0.0 {
                let bary = barycentric(a, b, c, p);
                out[i] = Some((
                    shade.shade(hit.prim, bary),
                    shading_normal(mesh, hit.prim, bary, nrm, dir),
                ));
                continue;
            }
            // Back face: continue just past it.
            let step = hit.t + 1e-4 * mesh.radius();
            if left - step > 0.0 && round + 1 < LAYERS {
                going[k] = (i, origin + dir * step, left - step);
                k += 1;
            }
        }
        going.truncate(k);
        if going.is_empty() {
            return;
        }
        rays.clear();
        rays.extend(going.iter().map(|&(i, origin, _)| Ray {
            origin,
            dir: dirs[i],
        }));
        backend.closest_batch(&rays, t_max, &mut hits[..rays.len()]);
    }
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
