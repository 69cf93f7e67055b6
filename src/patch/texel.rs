//! Lightmap texels as patches: every triangle is rasterised into UV space with conservative
//! coverage (any overlap of the triangle with a texel's square counts, so thin triangles still
//! get texels). The coverage of each (texel, triangle) pair is the exact area of the triangle
//! clipped to the texel square; a texel claimed by several triangles takes the one covering most.
//!
//! The patch sits on the surface: at the texel centre's barycentric position when the centre is
//! inside the triangle, else at the centroid of the clipped part (inside the triangle by
//! construction), never at a texel centre off the surface.

use super::Patch;
use crate::error::{Error, Result};
use crate::scene::Mesh;
use glam::{DVec2, DVec3, Vec3};
use rayon::prelude::*;

/// The lightmap's patches and how they map to texels.
#[derive(Clone, Debug)]
pub struct TexelPatches {
    pub width: u32,
    pub height: u32,
    pub uv_set: usize,
    /// Patches in texel order (row-major, row 0 at v = 0).
    pub patches: Vec<Patch>,
    /// Texel index (`y * width + x`) of each patch.
    pub texel: Vec<u32>,
    /// Texels claimed by several triangles that overlap in UV space at different 3D positions.
    pub overlapping_texels: usize,
    /// Triangles with zero area in UV space (they get no texels).
    pub uv_degenerate_triangles: usize,
}

/// Which UV set a lightmap uses by default: the second (glTF TEXCOORD_1, conventionally the
/// lightmap set) when present, else the first.
pub fn default_uv_set(mesh: &Mesh) -> Option<usize> {
    match mesh.uv_sets.len() {
        0 => None,
        1 => Some(0),
        _ => Some(1),
    }
}

/// Rasterise `mesh` into a `width × height` lightmap using UV set `uv_set`.
pub fn texel_patches(mesh: &Mesh, uv_set: usize, width: u32, height: u32) -> Result<TexelPatches> {
    let Some(uvs) = mesh.uv_sets.get(uv_set) else {
        return Err(if mesh.uv_sets.is_empty() {
            Error::parse(
                &mesh.path,
                None,
                "the scene has no UV coordinates, so it cannot be baked to a lightmap in a file UV set; use --uv-set generate (or leave --uv-set out) or --per-vertex",
            )
        } else {
            Error::InvalidArgument(format!(
                "--uv-set {uv_set}: {} has only {} UV set(s) (0-based)",
                mesh.path.display(),
                mesh.uv_sets.len()
            ))
        });
    };
    if width == 0 || height == 0 || u64::from(width) * u64::from(height) > (1 << 28) {
        return Err(Error::InvalidArgument(format!(
            "lightmap size {width}x{height} must be positive and at most 16384x16384"
        )));
    }
    let (w, h) = (width as usize, height as usize);
    let n_tex = w * h;
    let radius = f64::from(mesh.radius());
    let uv_of = |t: usize| uv_triangle(mesh, t, uvs, w, h);
    // Rows are rasterised in bands, concurrently; each band visits its triangles in file order,
    // so every texel sees the same updates in the same order as a single pass (identical
    // patches). A triangle is binned into every band its UV bounds touch.
    const BAND_ROWS: usize = 16;
    let bands = h.div_ceil(BAND_ROWS);
    let mut bins: Vec<Vec<u32>> = vec![Vec::new(); bands];
    let mut uv_degenerate = 0usize;
    for t in 0..mesh.triangle_count() {
        let q = uv_of(t);
        let area = cross2(q[1] - q[0], q[2] - q[0]) * 0.5;
        if !(area.abs() > 0.0) || !area.is_finite() {
            uv_degenerate += 1;
            continue;
        }
        let (lo, hi) = (q[0].min(q[1]).min(q[2]), q[0].max(q[1]).max(q[2]));
        let y0 = (lo.y.floor().max(0.0)) as usize;
        let y1 = (hi.y.ceil().min(h as f64)) as usize;
        if y1 > y0 {
            for bin in &mut bins[y0 / BAND_ROWS..=(y1 - 1) / BAND_ROWS] {
                bin.push(t as u32);
            }
        }
    }
    // Per texel: best (coverage, triangle, sample point in texel units) and total coverage.
    // Filled on the pool: 32 bytes a texel is 32 MB at 1024², whose first touch (page faults)
    // was a serial spell.
    let mut cells: Vec<Cell> = (0..n_tex)
        .into_par_iter()
        .map(|_| Cell::default())
        .collect();
    cells
        .par_chunks_mut(BAND_ROWS * w)
        .zip(&bins)
        .enumerate()
        .for_each(|(band, (cells, bin))| {
            let (band_lo, band_hi) = (band * BAND_ROWS, ((band + 1) * BAND_ROWS).min(h));
            for &t in bin {
                let t = t as usize;
                let q = uv_of(t);
                let area = cross2(q[1] - q[0], q[2] - q[0]) * 0.5;
                let lo = q[0].min(q[1]).min(q[2]);
                let hi = q[0].max(q[1]).max(q[2]);
                let x0 = (lo.x.floor().max(0.0)) as usize;
                let y0 = (lo.y.floor().max(0.0)) as usize;
                let x1 = (hi.x.ceil().min(w as f64)) as usize;
                let y1 = (hi.y.ceil().min(h as f64)) as usize;
                for y in y0.max(band_lo)..y1.min(band_hi) {
                    for x in x0..x1 {
                        let (cov_area, centroid) = clip_to_square(&q, x as f64, y as f64);
                        // Conservative: any positive overlap counts, however small.
                        if !(cov_area > 0.0) {
                            continue;
                        }
                        let c = &mut cells[(y - band_lo) * w + x];
                        let centre = DVec2::new(x as f64 + 0.5, y as f64 + 0.5);
                        let pt = if inside(&q, area, centre) {
                            centre
                        } else {
                            centroid
                        };
                        let cov = cov_area as f32;
                        if c.best_tri != u32::MAX && c.sum_cov + cov > 1.0 + 1e-3 && !c.overlap {
                            // Two triangles overlap inside this texel; a real overlap only if
                            // they put the texel at different places on the surface.
                            let a = surface_point(mesh, c.best_tri as usize, uvs, c.best_pt, w, h);
                            let b = surface_point(mesh, t, uvs, pt, w, h);
                            if a.distance(b) > 1e-4 * radius {
                                c.overlap = true;
                            }
                        }
                        c.sum_cov += cov;
                        if cov > c.best_cov {
                            c.best_cov = cov;
                            c.best_tri = t as u32;
                            c.best_pt = pt;
                        }
                    }
                }
            }
        });

    // The covered texels first, then their patches through an indexed collect that writes
    // each in place: a filtered unzip gathered per-thread pieces and joined them on one thread
    // (26 MB of patches at 1024²).
    let texel: Vec<u32> = cells
        .par_iter()
        .enumerate()
        .filter(|(_, c)| c.best_tri != u32::MAX)
        .map(|(k, _)| k as u32)
        .collect();
    let patches: Vec<Patch> = texel
        .par_iter()
        .map(|&k| {
            let c = &cells[k as usize];
            let t = c.best_tri;
            let (position, normal) = surface_point_normal(mesh, t as usize, uvs, c.best_pt, w, h);
            Patch {
                position: position.as_vec3(),
                normal,
                tri: Some(t),
            }
        })
        .collect();
    let overlap = cells.par_iter().filter(|c| c.overlap).count();
    Ok(TexelPatches {
        width,
        height,
        uv_set,
        patches,
        texel,
        overlapping_texels: overlap,
        uv_degenerate_triangles: uv_degenerate,
    })
}

/// One texel's rasterisation state: the triangle covering most of it (its coverage and sample
/// point in texel units), the total coverage, and whether a real overlap was seen.
#[derive(Clone, Copy)]
struct Cell {
    best_cov: f32,
    best_tri: u32,
    best_pt: DVec2,
    sum_cov: f32,
    overlap: bool,
}

impl Default for Cell {
    fn default() -> Cell {
        Cell {
            best_cov: 0.0,
            best_tri: u32::MAX,
            best_pt: DVec2::ZERO,
            sum_cov: 0.0,
            overlap: false,
        }
    }
}

fn cross2(a: DVec2, b: DVec2) -> f64 {
    a.x * b.y - a.y * b.x
}

/// Barycentric coordinates of `p` in the UV triangle `q` (signed area `area`).
fn barycentric(q: &[DVec2; 3], area: f64, p: DVec2) -> [f64; 3] {
    let b0 = cross2(q[1] - p, q[2] - p) * 0.5 / area;
    let b1 = cross2(q[2] - p, q[0] - p) * 0.5 / area;
    [b0, b1, 1.0 - b0 - b1]
}

fn inside(q: &[DVec2; 3], area: f64, p: DVec2) -> bool {
    barycentric(q, area, p).iter().all(|&b| b >= 0.0)
}

fn uv_triangle(mesh: &Mesh, t: usize, uvs: &[[f32; 2]], w: usize, h: usize) -> [DVec2; 3] {
    mesh.indices()[t].map(|i| {
        let uv = uvs[i as usize];
        DVec2::new(f64::from(uv[0]) * w as f64, f64::from(uv[1]) * h as f64)
    })
}

fn surface_point(mesh: &Mesh, t: usize, uvs: &[[f32; 2]], pt: DVec2, w: usize, h: usize) -> DVec3 {
    surface_point_normal(mesh, t, uvs, pt, w, h).0
}

/// The 3D point (re-centred frame, f64) and unit normal at UV point `pt` of triangle `t`. The
/// barycentrics are clamped into the triangle so the point is always on its surface.
fn surface_point_normal(
    mesh: &Mesh,
    t: usize,
    uvs: &[[f32; 2]],
    pt: DVec2,
    w: usize,
    h: usize,
) -> (DVec3, Vec3) {
    let q = uv_triangle(mesh, t, uvs, w, h);
    let area = cross2(q[1] - q[0], q[2] - q[0]) * 0.5;
    let mut b = barycentric(&q, area, pt).map(|x| x.max(0.0));
    let s: f64 = b.iter().sum();
    b = b.map(|x| x / s);
    let v = mesh.triangle(t).map(|p| p.as_dvec3());
    let p = v[0] * b[0] + v[1] * b[1] + v[2] * b[2];
    let face = (v[1] - v[0]).cross(v[2] - v[0]).normalize_or_zero();
    let normal = match &mesh.normals {
        Some(ns) => {
            let idx = mesh.indices()[t];
            let n = idx.iter().zip(b).fold(DVec3::ZERO, |acc, (&i, bi)| {
                acc + ns[i as usize].as_dvec3() * bi
            });
            let n = n.normalize_or_zero();
            // Interpolated normals may cancel out or disagree with the winding; fall back to
            // the face normal, oriented like the file's normals.
            let face = if face.dot(n) < 0.0 { -face } else { face };
            if n == DVec3::ZERO || n.dot(face) < 0.1 {
                face
            } else {
                n
            }
        }
        None => face,
    };
    (p, normal.as_vec3())
}

/// Area and centroid of triangle `q` clipped to the unit square at (x, y) (Sutherland–Hodgman).
/// The polygons live on the stack: this runs once per (texel, triangle) pair, a million times
/// or more per lightmap, and two heap vectors per call were a good part of the texel set-up.
/// A triangle cut by four half-planes keeps at most 7 vertices; should rounding ever make more
/// (each cut at most doubles them: 48 after four), the larger buffers take the same steps.
fn clip_to_square(q: &[DVec2; 3], x: f64, y: f64) -> (f64, DVec2) {
    clip_in::<8>(q, x, y).unwrap_or_else(|| clip_in::<48>(q, x, y).unwrap_or((0.0, DVec2::ZERO)))
}

/// [`clip_to_square`] in polygons of at most `CAP` vertices (`None` if a cut makes more).
fn clip_in<const CAP: usize>(q: &[DVec2; 3], x: f64, y: f64) -> Option<(f64, DVec2)> {
    // Two buffers, read and written in turn (`bufs[pass & 1]` → `bufs[!pass & 1]`): swapping
    // them moved 2 × 128 bytes per cut and was a fifth of this function's time; the vertex
    // after the last wraps to the first by a compare, not a `%` (an integer division per
    // vertex).
    let mut bufs = [[DVec2::ZERO; CAP]; 2];
    bufs[0][..3].copy_from_slice(q);
    let mut len = 3;
    // Each edge of the square as (axis, bound, keep-if-greater).
    for (pass, (axis, bound, greater)) in [
        (0, x, true),
        (0, x + 1.0, false),
        (1, y, true),
        (1, y + 1.0, false),
    ]
    .into_iter()
    .enumerate()
    {
        let inside = |p: DVec2| {
            if greater {
                p[axis] >= bound
            } else {
                p[axis] <= bound
            }
        };
        let [b0, b1] = &mut bufs;
        let (poly, next) = if pass & 1 == 0 {
            (&*b0, b1)
        } else {
            (&*b1, b0)
        };
        let mut n = 0;
        for i in 0..len {
            let a = poly[i];
            let b = poly[if i + 1 == len { 0 } else { i + 1 }];
            let (ia, ib) = (inside(a), inside(b));
            if ia {
                *next.get_mut(n)? = a;
                n += 1;
            }
            if ia != ib {
                let s = (bound - a[axis]) / (b[axis] - a[axis]);
                *next.get_mut(n)? = a + (b - a) * s;
                n += 1;
            }
        }
        len = n;
        if len == 0 {
            return Some((0.0, DVec2::ZERO));
        }
    }
    // Four passes: the last one wrote the first buffer.
    let poly = &bufs[0][..len];
    // Shoelace area and centroid.
    let mut a2 = 0.0;
    let mut c = DVec2::ZERO;
    for (i, &p) in poly.iter().enumerate() {
        let q = poly[if i + 1 == len { 0 } else { i + 1 }];
        let cr = cross2(p, q);
        a2 += cr;
        c += (p + q) * cr;
    }
    if a2 == 0.0 {
        // Touches the texel along an edge or at a corner only: no coverage.
        return Some((0.0, DVec2::ZERO));
    }
    Some((a2.abs() * 0.5, c / (3.0 * a2)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::RawMesh;
    use std::path::Path;

    fn quad_mesh(uv_scale: f32) -> Mesh {
        let raw = RawMesh {
            positions: vec![
                DVec3::new(0.0, 0.0, 0.0),
                DVec3::new(1.0, 0.0, 0.0),
                DVec3::new(1.0, 1.0, 0.0),
                DVec3::new(0.0, 1.0, 0.0),
            ],
            uv_sets: vec![vec![
                [0.0, 0.0],
                [uv_scale, 0.0],
                [uv_scale, uv_scale],
                [0.0, uv_scale],
            ]],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            tri_source: vec![0, 0],
            sources: vec!["q".into()],
            ..RawMesh::default()
        };
        Mesh::from_raw(Path::new("q.obj"), raw).unwrap()
    }

    #[test]
    fn full_quad_covers_every_texel_once_without_overlap() {
        let m = quad_mesh(1.0);
        let tp = texel_patches(&m, 0, 8, 8).unwrap();
        assert_eq!(tp.patches.len(), 64);
        assert_eq!(tp.overlapping_texels, 0);
        for p in &tp.patches {
            assert!(p.position.z.abs() < 1e-6 && p.normal.z.abs() > 0.999);
        }
    }

    /// Clipping a triangle to a texel: known areas and centroids (a triangle over the whole
    /// square, half of it, a corner of it, none of it), and on random triangles the 8-vertex
    /// buffers give exactly what the 48-vertex ones do, which can hold any cut.
    #[test]
    fn texel_clip_areas_and_buffers_agree() {
        let v = |x: f64, y: f64| DVec2::new(x, y);
        let big = [v(-10.0, -10.0), v(10.0, -10.0), v(0.0, 10.0)];
        let (a, c) = clip_to_square(&big, 0.0, 0.0);
        assert!((a - 1.0).abs() < 1e-12 && (c - v(0.5, 0.5)).length() < 1e-12);
        let half = [v(3.0, 4.0), v(4.0, 4.0), v(4.0, 5.0)];
        let (a, c) = clip_to_square(&half, 3.0, 4.0);
        assert!((a - 0.5).abs() < 1e-12, "{a}");
        assert!(
            (c - v(3.0 + 2.0 / 3.0, 4.0 + 1.0 / 3.0)).length() < 1e-12,
            "{c}"
        );
        let corner = [v(0.5, 0.5), v(2.0, 0.5), v(0.5, 2.0)];
        assert!((clip_to_square(&corner, 0.0, 0.0).0 - 0.25).abs() < 1e-12);
        assert_eq!(clip_to_square(&half, 7.0, 7.0).0, 0.0);
        let mut r = 12345u64;
        let mut f = || {
            // SplitMix64 (the layers below `sampling` keep their own).
            r = r.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = r;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 * 4.0 - 1.0
        };
        for _ in 0..20_000 {
            let q = [v(f(), f()), v(f(), f()), v(f(), f())];
            let (x, y) = ((f() * 0.5).floor(), (f() * 0.5).floor());
            let small = clip_in::<8>(&q, x, y).expect("a triangle's cut fits in 8");
            let large = clip_in::<48>(&q, x, y).expect("48 holds any cut");
            assert_eq!(small.0.to_bits(), large.0.to_bits());
            assert_eq!(
                small.1.to_array().map(f64::to_bits),
                large.1.to_array().map(f64::to_bits)
            );
        }
    }

    #[test]
    fn thin_triangle_still_gets_texels() {
        let raw = RawMesh {
            positions: vec![
                DVec3::ZERO,
                DVec3::new(1.0, 0.0, 0.0),
                DVec3::new(0.0, 1.0, 0.0),
            ],
            uv_sets: vec![vec![[0.1, 0.5], [0.9, 0.5], [0.1, 0.5001]]],
            triangles: vec![[0, 1, 2]],
            tri_source: vec![0],
            sources: vec!["t".into()],
            ..RawMesh::default()
        };
        let m = Mesh::from_raw(Path::new("t.obj"), raw).unwrap();
        let tp = texel_patches(&m, 0, 16, 16).unwrap();
        assert!(tp.patches.len() >= 12, "{}", tp.patches.len());
    }

    #[test]
    fn stacked_uvs_are_reported_as_overlap() {
        // Two quads at different heights sharing the same UVs.
        let mut raw = RawMesh::default();
        for z in [0.0, 1.0] {
            let b = raw.positions.len() as u32;
            raw.positions.extend([
                DVec3::new(0.0, 0.0, z),
                DVec3::new(1.0, 0.0, z),
                DVec3::new(1.0, 1.0, z),
                DVec3::new(0.0, 1.0, z),
            ]);
            raw.triangles.extend([[b, b + 1, b + 2], [b, b + 2, b + 3]]);
        }
        raw.uv_sets = vec![[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]].repeat(2)];
        raw.tri_source = vec![0; 4];
        let m = Mesh::from_raw(Path::new("s.obj"), raw).unwrap();
        let tp = texel_patches(&m, 0, 4, 4).unwrap();
        assert_eq!(tp.overlapping_texels, 16);
    }

    #[test]
    fn no_uvs_is_a_clear_error() {
        let m =
            Mesh::from_triangles(vec![DVec3::ZERO, DVec3::X, DVec3::Y], vec![[0, 1, 2]]).unwrap();
        let e = texel_patches(&m, 0, 8, 8).unwrap_err().to_string();
        assert!(e.contains("--per-vertex"), "{e}");
    }
}
