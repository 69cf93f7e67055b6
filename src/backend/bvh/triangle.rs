//! Watertight ray/triangle intersection (Woop, Benthin, Wald, JCGT 2013), as in pbrt-v4:
//! vertices are sheared into the ray's frame so the edge tests are exact in sign, with an f64
//! fallback when an edge function rounds to zero.
//!
//! pbrt-v4 also rejects hits closer than a bound on the distance's rounding error. That bound
//! grows with the triangle's extent, so on long slivers (a 235-unit table plank) it threw away
//! genuine hits 0.2–0.4 units away, while without it such slivers give false hits at t ≈ 1e-6.
//! So within the bound the distance is recomputed in f64 rather than trusted or rejected.

use super::Ray;
use glam::Vec3;

#[inline(always)]
pub(super) const fn gamma(n: i32) -> f32 {
    let e = f32::EPSILON * 0.5;
    (n as f32 * e) / (1.0 - n as f32 * e)
}

/// Per-ray constants of the shear transform.
#[derive(Clone, Copy)]
pub(super) struct RayPre {
    pub(super) org: Vec3,
    pub(super) dir: Vec3,
    pub(super) kx: usize,
    pub(super) ky: usize,
    pub(super) kz: usize,
    pub(super) sx: f32,
    pub(super) sy: f32,
    pub(super) sz: f32,
}

impl RayPre {
    #[inline]
    pub(super) fn new(ray: &Ray) -> RayPre {
        let a = ray.dir.abs();
        let kz = if a.x > a.y {
            if a.x > a.z { 0 } else { 2 }
        } else if a.y > a.z {
            1
        } else {
            2
        };
        let kx = (kz + 1) % 3;
        let ky = (kx + 1) % 3;
        let d = ray.dir;
        RayPre {
            org: ray.origin,
            dir: ray.dir,
            kx,
            ky,
            kz,
            sx: -d[kx] / d[kz],
            sy: -d[ky] / d[kz],
            sz: 1.0 / d[kz],
        }
    }
}

#[derive(Clone, Copy, Debug)]
pub(super) struct Tri {
    v: [Vec3; 3],
}

impl Tri {
    pub(super) fn new(v: [Vec3; 3]) -> Tri {
        Tri { v }
    }

    /// The distance to this triangle's plane along the ray, in f64, for a ray the watertight
    /// edge tests already found inside the triangle; `None` unless it is safely in (0, t_max).
    #[cold]
    fn distance_f64(&self, r: &RayPre, t_max: f32) -> Option<f32> {
        let v = self.v.map(|x| x.as_dvec3());
        let o = r.org.as_dvec3();
        let d = r.dir.as_dvec3();
        let n = (v[1] - v[0]).cross(v[2] - v[0]);
        let denom = d.dot(n);
        if denom == 0.0 {
            return None;
        }
        let t = (v[0] - o).dot(n) / denom;
        // f64 rounding of f32 inputs: a few ulps of the largest coordinate difference.
        let scale = v
            .iter()
            .map(|x| (*x - o).abs().max_element())
            .fold(0.0, f64::max);
        let eps = 64.0 * f64::EPSILON * scale / d.abs().max_element();
        (t > eps && t < f64::from(t_max)).then_some(t as f32)
    }

    /// The hit distance in `(0, t_max)`, if the ray hits this triangle (either side).
    #[inline]
    pub(super) fn intersect(&self, r: &RayPre, t_max: f32) -> Option<f32> {
        let (kx, ky, kz) = (r.kx, r.ky, r.kz);
        let p0 = self.v[0] - r.org;
        let p1 = self.v[1] - r.org;
        let p2 = self.v[2] - r.org;
        let (mut p0x, mut p0y, p0z) = (p0[kx], p0[ky], p0[kz]);
        let (mut p1x, mut p1y, p1z) = (p1[kx], p1[ky], p1[kz]);
        let (mut p2x, mut p2y, p2z) = (p2[kx], p2[ky], p2[kz]);
        p0x += r.sx * p0z;
        p0y += r.sy * p0z;
        p1x += r.sx * p1z;
        p1y += r.sy * p1z;
        p2x += r.sx * p2z;
        p2y += r.sy * p2z;
        let mut e0 = p1x * p2y - p1y * p2x;
        let mut e1 = p2x * p0y - p2y * p0x;
        let mut e2 = p0x * p1y - p0y * p1x;
        if e0 == 0.0 || e1 == 0.0 || e2 == 0.0 {
            let (p0x, p0y, p1x, p1y, p2x, p2y) = (
                f64::from(p0x),
                f64::from(p0y),
                f64::from(p1x),
                f64::from(p1y),
                f64::from(p2x),
                f64::from(p2y),
            );
            e0 = (p1x * p2y - p1y * p2x) as f32;
            e1 = (p2x * p0y - p2y * p0x) as f32;
            e2 = (p0x * p1y - p0y * p1x) as f32;
        }
        if (e0 < 0.0 || e1 < 0.0 || e2 < 0.0) && (e0 > 0.0 || e1 > 0.0 || e2 > 0.0) {
            return None;
        }
        let det = e0 + e1 + e2;
        if det == 0.0 {
            return None;
        }
        let (p0z, p1z, p2z) = (p0z * r.sz, p1z * r.sz, p2z * r.sz);
        let t_scaled = e0 * p0z + e1 * p1z + e2 * p2z;
        if det < 0.0 && (t_scaled >= 0.0 || t_scaled < t_max * det) {
            return None;
        }
        if det > 0.0 && (t_scaled <= 0.0 || t_scaled > t_max * det) {
            return None;
        }
        let inv_det = 1.0 / det;
        let t = t_scaled * inv_det;
        if !(t < t_max) {
            return None;
        }
        // Is the distance provably positive (pbrt-v4 §6.8.4)? The bound grows with the
        // triangle's extent, so on long slivers it covers genuine hits; there the distance is
        // recomputed in f64 instead of being rejected.
        let max_zt = p0z.abs().max(p1z.abs()).max(p2z.abs());
        let delta_z = gamma(3) * max_zt;
        let max_xt = p0x.abs().max(p1x.abs()).max(p2x.abs());
        let max_yt = p0y.abs().max(p1y.abs()).max(p2y.abs());
        let delta_x = gamma(5) * (max_xt + max_zt);
        let delta_y = gamma(5) * (max_yt + max_zt);
        let delta_e = 2.0 * (gamma(2) * max_xt * max_yt + delta_y * max_xt + delta_x * max_yt);
        let max_e = e0.abs().max(e1.abs()).max(e2.abs());
        let delta_t =
            3.0 * (gamma(3) * max_e * max_zt + delta_e * max_zt + delta_z * max_e) * inv_det.abs();
        if t <= delta_t {
            return self.distance_f64(r, t_max);
        }
        Some(t)
    }
}

/// Four triangles of one leaf, structure of arrays (`v[vertex][axis][lane]`), so the SIMD test
/// reads each sheared coordinate of four triangles with one load. Lanes past the leaf's count
/// repeat its last triangle: a duplicate can only report the same hit again. Aligned to 32
/// bytes so that each 160-byte block spans three cache lines, never four (occlusion on
/// table-and-chair's and the terrain's kernel rays 1–2 % faster than at 16).
#[derive(Clone, Copy, Debug)]
#[repr(C, align(32))]
pub(super) struct TriBlock {
    pub(super) v: [[[f32; 4]; 3]; 3],
    /// Original triangle index per lane.
    pub(super) prim: [u32; 4],
}

impl TriBlock {
    /// A block of 1 to 4 triangles.
    pub(super) fn new(tris: &[([Vec3; 3], u32)]) -> TriBlock {
        debug_assert!((1..=4).contains(&tris.len()));
        let mut b = TriBlock {
            v: [[[0.0; 4]; 3]; 3],
            prim: [0; 4],
        };
        for lane in 0..4 {
            let (v, prim) = tris[lane.min(tris.len() - 1)];
            for (j, vj) in v.iter().enumerate() {
                for k in 0..3 {
                    b.v[j][k][lane] = vj[k];
                }
            }
            b.prim[lane] = prim;
        }
        b
    }

    /// The triangle in `lane`, for the scalar test.
    #[inline(always)]
    pub(super) fn tri(&self, lane: usize) -> Tri {
        let v = |j: usize| Vec3::new(self.v[j][0][lane], self.v[j][1][lane], self.v[j][2][lane]);
        Tri::new([v(0), v(1), v(2)])
    }

    /// The scalar reference for the SIMD block tests: every lane against the same `t_max`.
    /// Returns the mask of lanes hit and their distances.
    #[inline]
    pub(super) fn intersect_scalar(&self, r: &RayPre, t_max: f32, t: &mut [f32; 4]) -> u32 {
        let mut mask = 0;
        for (lane, tl) in t.iter_mut().enumerate() {
            if let Some(th) = self.tri(lane).intersect(r, t_max) {
                *tl = th;
                mask |= 1 << lane;
            }
        }
        mask
    }
}
