//! Watertight ray/triangle intersection (Woop, Benthin, Wald, JCGT 2013), as in pbrt-v4:
//! vertices are sheared into the ray's frame so the edge tests are exact in sign, with an f64
//! fallback when an edge function rounds to zero.
//!
//! pbrt-v4 also rejects hits closer than a bound on the distance's rounding error. That bound
//! grows with the triangle's extent, so on long slivers (a 235-unit table plank) it threw away
//! genuine hits 0.2–0.4 units away; self-intersection is prevented by offsetting ray origins
//! instead (`backend::offset_origin`), so only t > 0 is required here.

use super::Ray;
use glam::Vec3;

#[inline(always)]
pub(super) const fn gamma(n: i32) -> f32 {
    let e = f32::EPSILON * 0.5;
    (n as f32 * e) / (1.0 - n as f32 * e)
}

/// Per-ray constants of the shear transform.
pub(super) struct RayPre {
    org: Vec3,
    kx: usize,
    ky: usize,
    kz: usize,
    sx: f32,
    sy: f32,
    sz: f32,
}

impl RayPre {
    #[inline]
    pub(super) fn new(ray: &Ray) -> RayPre {
        let a = ray.dir.abs();
        let kz = if a.x > a.y { if a.x > a.z { 0 } else { 2 } } else if a.y > a.z { 1 } else { 2 };
        let kx = (kz + 1) % 3;
        let ky = (kx + 1) % 3;
        let d = ray.dir;
        RayPre {
            org: ray.origin,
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
            let (p0x, p0y, p1x, p1y, p2x, p2y) =
                (f64::from(p0x), f64::from(p0y), f64::from(p1x), f64::from(p1y), f64::from(p2x), f64::from(p2y));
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
        Some(t)
    }
}
