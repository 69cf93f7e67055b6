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
pub fn vertex_patches(mesh: &Mesh, normals: &[Vec3]) -> Vec<Patch> {
    let mut tri_of = vec![u32::MAX; mesh.vertex_count()];
    for (t, tri) in mesh.indices().iter().enumerate() {
        for &i in tri {
            if tri_of[i as usize] == u32::MAX {
                tri_of[i as usize] = t as u32;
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
