//! Per-vertex patches: one per mesh vertex, at the vertex, facing its normal.

use super::Patch;
use crate::scene::Mesh;
use glam::{DVec3, Vec3};

/// Vertex normals: the file's where present, else area-weighted face normals.
///
/// Area weighting is the sum of the unnormalised face normals (|cross| = 2·area) of the
/// triangles around the vertex, so large faces dominate and slivers do not tilt the normal.
/// A vertex no kept triangle uses gets a zero normal.
pub fn vertex_normals(mesh: &Mesh) -> Vec<Vec3> {
    if let Some(n) = &mesh.normals {
        return n.clone();
    }
    area_weighted_normals(mesh)
}

/// Area-weighted vertex normals, unit length (zero for a vertex no triangle uses): the one
/// computation, for the bake and for the GLB writer's repair of bad file normals.
pub fn area_weighted_normals(mesh: &Mesh) -> Vec<Vec3> {
    let mut acc = vec![DVec3::ZERO; mesh.vertex_count()];
    for (t, tri) in mesh.indices().iter().enumerate() {
        let [a, b, c] = mesh.triangle(t).map(|v| v.as_dvec3());
        let n = (b - a).cross(c - a);
        for &i in tri {
            acc[i as usize] += n;
        }
    }
    acc.into_iter()
        .map(|n| n.normalize_or_zero().as_vec3())
        .collect()
}

/// One patch per vertex, id = vertex index. Vertices with a zero normal (unused by any
/// triangle) still get a patch, with a zero normal, so ids stay vertex indices; the bake skips
/// them.
///
/// A patch's triangle is the incident triangle facing most nearly along the vertex normal: the
/// bake steps the ray origin into it (`bake::ray_origin`), so at a crease where the object
/// stands on another (a chair leg's bottom edge on the floor) the step must go up the leg's
/// side, not into the leg's bottom face, which lies in the floor's plane and would leave the
/// origin on the floor.
pub fn vertex_patches(mesh: &Mesh, normals: &[Vec3]) -> Vec<Patch> {
    let mut tri_of = vec![u32::MAX; mesh.vertex_count()];
    let mut best = vec![f32::NEG_INFINITY; mesh.vertex_count()];
    for (t, tri) in mesh.indices().iter().enumerate() {
        let [a, b, c] = mesh.triangle(t);
        let face = (b - a).cross(c - a).normalize_or_zero();
        for &i in tri {
            let i = i as usize;
            let along = face.dot(normals[i]);
            // Strictly greater: the first of equally aligned triangles, as before.
            if tri_of[i] == u32::MAX || along > best[i] {
                tri_of[i] = t as u32;
                best[i] = along;
            }
        }
    }
    (0..mesh.vertex_count())
        .map(|i| Patch {
            position: mesh.vertex(i as u32),
            normal: normals[i],
            tri: (tri_of[i] != u32::MAX).then_some(tri_of[i]),
        })
        .collect()
}
