//! Skipping patches that cannot be obscured: a patch with no triangle that rises above its
//! tangent plane within L_max sees open sky in every direction, so w = 1 exactly with no rays.
//!
//! The test is exact and conservative, never a heuristic. A triangle can block a ray leaving
//! the (offset) patch origin upward only if it has a point above the patch's plane, closer than
//! L_max. So a triangle is a possible occluder when (a) one of its vertices is higher above the
//! plane than a tolerance below the origin offset, and (b) its distance to the patch is below
//! L_max (plus the same tolerance). Coplanar neighbours and everything below the plane fail (a);
//! everything farther than L_max fails (b). A bounding-volume tree over the triangles (Morton
//! order, built bottom-up) prunes whole boxes by the same two tests.

use crate::patch::Patch;
use crate::scene::Mesh;
use glam::{DVec3, Vec3};

/// Triangles per leaf of the proximity tree.
const LEAF: usize = 8;

/// A bounding-volume tree over the mesh's triangles for box queries: triangles sorted by the
/// Morton code of their centroid, grouped into leaves of [`LEAF`], and merged pairwise bottom-up.
pub struct Proximity {
    /// Triangle ids in Morton order.
    order: Vec<u32>,
    /// Level 0 = leaves; each level's boxes bound pairs of the level below.
    levels: Vec<Vec<(Vec3, Vec3)>>,
}

impl Proximity {
    pub fn build(mesh: &Mesh) -> Proximity {
        let n = mesh.triangle_count();
        let mut keyed: Vec<(u32, u32)> = (0..n)
            .map(|t| {
                let [a, b, c] = mesh.triangle(t);
                let centroid = (a + b + c) / 3.0;
                (
                    crate::patch::morton(centroid, mesh.bounds_min, mesh.bounds_max),
                    t as u32,
                )
            })
            .collect();
        keyed.sort_unstable();
        let order: Vec<u32> = keyed.into_iter().map(|(_, t)| t).collect();
        let mut leaves = Vec::with_capacity(n.div_ceil(LEAF));
        for chunk in order.chunks(LEAF) {
            let mut lo = Vec3::splat(f32::INFINITY);
            let mut hi = Vec3::splat(f32::NEG_INFINITY);
            for &t in chunk {
                for v in mesh.triangle(t as usize) {
                    lo = lo.min(v);
                    hi = hi.max(v);
                }
            }
            leaves.push((lo, hi));
        }
        let mut levels = vec![leaves];
        while levels.last().is_some_and(|l| l.len() > 1) {
            let below = &levels[levels.len() - 1];
            let up = below
                .chunks(2)
                .map(|p| {
                    p.iter().fold(
                        (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
                        |(lo, hi), b| (lo.min(b.0), hi.max(b.1)),
                    )
                })
                .collect();
            levels.push(up);
        }
        Proximity { order, levels }
    }

    /// Whether `patch` provably sees open sky within `lmax`: no triangle has a point above its
    /// plane (beyond the tolerance) closer than `lmax`. A depth-first walk, nearest child first,
    /// that prunes every box lying entirely below the plane or out of reach, and stops at the
    /// first possible occluder.
    pub fn is_open(&self, mesh: &Mesh, patch: &Patch, lmax: f64) -> bool {
        if patch.normal == Vec3::ZERO {
            return false;
        }
        let pos = patch.position.as_dvec3();
        let n = patch.normal.as_dvec3();
        // Half of the smallest origin offset (see `backend::offset_origin`): a triangle no
        // higher than this above the plane lies below every ray origin, and rays only go up.
        let tol = f64::from(patch.position.abs().max_element().max(mesh.radius())) / 2_097_152.0;
        let reach = lmax * (1.0 + 1e-9) + tol;
        // Squared distance to the box, or None when the box cannot hold an occluder.
        let visit = |(lo, hi): (Vec3, Vec3)| -> Option<f64> {
            let (lo, hi) = (lo.as_dvec3(), hi.as_dvec3());
            let d2 = (lo - pos).max(pos - hi).max(DVec3::ZERO).length_squared();
            let centre = (lo + hi) * 0.5;
            let half = (hi - lo) * 0.5;
            let highest = (centre - pos).dot(n) + half.dot(n.abs());
            (d2 < reach * reach && highest > tol).then_some(d2)
        };
        let top = self.levels.len() - 1;
        let mut stack = vec![(top, 0usize)];
        while let Some((level, i)) = stack.pop() {
            let Some(&b) = self.levels[level].get(i) else {
                continue;
            };
            if visit(b).is_none() {
                continue;
            }
            if level == 0 {
                let start = i * LEAF;
                for &t in &self.order[start..(start + LEAF).min(self.order.len())] {
                    let v = mesh.triangle(t as usize).map(|x| x.as_dvec3());
                    let highest = v
                        .iter()
                        .map(|x| (*x - pos).dot(n))
                        .fold(f64::NEG_INFINITY, f64::max);
                    if highest > tol && closest_distance(pos, v) < reach {
                        return false;
                    }
                }
            } else {
                let (a, b) = ((level - 1, 2 * i), (level - 1, 2 * i + 1));
                let da = self.levels[level - 1].get(a.1).and_then(|&bb| visit(bb));
                let db = self.levels[level - 1].get(b.1).and_then(|&bb| visit(bb));
                // Push the farther first so the nearer is explored first.
                match (da, db) {
                    (Some(x), Some(y)) if x <= y => stack.extend([b, a]),
                    (Some(_), Some(_)) => stack.extend([a, b]),
                    (Some(_), None) => stack.push(a),
                    (None, Some(_)) => stack.push(b),
                    (None, None) => {}
                }
            }
        }
        true
    }
}

impl Proximity {
    /// The triangle a point lies on: the nearest triangle within `tol` of `p` (ties go to the
    /// lower index), if any.
    pub fn triangle_under(&self, mesh: &Mesh, p: Vec3, tol: f64) -> Option<u32> {
        let pos = p.as_dvec3();
        let mut best: Option<(f64, u32)> = None;
        let top = self.levels.len() - 1;
        let mut stack = vec![(top, 0usize)];
        while let Some((level, i)) = stack.pop() {
            let Some(&(lo, hi)) = self.levels[level].get(i) else {
                continue;
            };
            let d = (lo.as_dvec3() - pos)
                .max(pos - hi.as_dvec3())
                .max(DVec3::ZERO)
                .length();
            if d > tol || best.is_some_and(|(bd, _)| d > bd) {
                continue;
            }
            if level == 0 {
                let start = i * LEAF;
                for &t in &self.order[start..(start + LEAF).min(self.order.len())] {
                    let dt = closest_distance(pos, mesh.triangle(t as usize).map(|x| x.as_dvec3()));
                    let better = match best {
                        None => true,
                        Some((bd, bt)) => dt < bd || (dt == bd && t < bt),
                    };
                    if dt <= tol && better {
                        best = Some((dt, t));
                    }
                }
            } else {
                stack.push((level - 1, 2 * i));
                stack.push((level - 1, 2 * i + 1));
            }
        }
        best.map(|(_, t)| t)
    }
}

/// Distance from `p` to triangle `v` (Ericson, Real-Time Collision Detection §5.1.5), in f64.
fn closest_distance(p: DVec3, v: [DVec3; 3]) -> f64 {
    let [a, b, c] = v;
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return ap.length();
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return bp.length();
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let t = d1 / (d1 - d3);
        return (p - (a + ab * t)).length();
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return cp.length();
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let t = d2 / (d2 - d6);
        return (p - (a + ac * t)).length();
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let t = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (p - (b + (c - b) * t)).length();
    }
    let denom = 1.0 / (va + vb + vc);
    let (s, t) = (vb * denom, vc * denom);
    (p - (a + ab * s + ac * t)).length()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closest_distance_regions() {
        let v = [DVec3::ZERO, DVec3::X, DVec3::Y];
        assert!((closest_distance(DVec3::new(0.2, 0.2, 1.0), v) - 1.0).abs() < 1e-12);
        assert!((closest_distance(DVec3::new(-1.0, -1.0, 0.0), v) - 2f64.sqrt()).abs() < 1e-12);
        assert!((closest_distance(DVec3::new(0.5, -2.0, 0.0), v) - 2.0).abs() < 1e-12);
        assert!((closest_distance(DVec3::new(1.0, 1.0, 0.0), v) - 0.5f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn coplanar_floor_is_open_and_a_wall_within_lmax_is_not() {
        // A floor of two triangles and a wall 3 units away.
        let mesh = Mesh::from_triangles(
            vec![
                DVec3::new(-10.0, -10.0, 0.0),
                DVec3::new(10.0, -10.0, 0.0),
                DVec3::new(10.0, 10.0, 0.0),
                DVec3::new(-10.0, 10.0, 0.0),
                DVec3::new(3.0, -10.0, 0.0),
                DVec3::new(3.0, 10.0, 0.0),
                DVec3::new(3.0, 10.0, 5.0),
            ],
            vec![[0, 1, 2], [0, 2, 3], [4, 5, 6]],
        )
        .unwrap();
        let prox = Proximity::build(&mesh);
        let patch = |x: f64| Patch {
            position: mesh.to_local(DVec3::new(x, 0.0, 0.0)),
            normal: Vec3::Z,
            tri: Some(0),
        };
        let (near, far) = (patch(1.0), patch(-5.0));
        assert!(!prox.is_open(&mesh, &near, 2.5));
        assert!(prox.is_open(&mesh, &far, 2.5));
        assert!(prox.is_open(&mesh, &near, 1.9));
        // Facing down, the floor is above the plane... no: the floor is the plane itself, and
        // the wall rises on the other side, so only the wall's lower edge matters.
        let down = Patch {
            normal: -Vec3::Z,
            ..near
        };
        assert!(prox.is_open(&mesh, &down, 2.5));
        // The floor point at x = 1 lies on floor triangle 0 or 1; it is on the diagonal shared
        // by both (y = x line? no: (1, 0) is inside triangle 0 of the split (0,1,2)/(0,2,3)).
        assert_eq!(prox.triangle_under(&mesh, near.position, 1e-6), Some(0));
        let above = Patch {
            position: near.position + Vec3::Z * 0.1,
            ..near
        };
        assert_eq!(prox.triangle_under(&mesh, above.position, 1e-6), None);
    }
}
