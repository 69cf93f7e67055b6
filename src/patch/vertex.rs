//! Per-vertex patches: one per mesh vertex, at the vertex, facing its normal.

use super::{Patch, first_of_equal};
use crate::scene::Mesh;
use glam::{DVec3, Vec3};
use rayon::prelude::*;

/// Vertex normals: the file's where present, else area-weighted face normals welded across
/// UV seams ([`welded_normals`]).
///
/// Area weighting is the sum of the unnormalised face normals (|cross| = 2·area) of the
/// triangles around the vertex, so large faces dominate and slivers do not tilt the normal.
/// A vertex no kept triangle uses gets a zero normal.
pub fn vertex_normals(mesh: &Mesh) -> Vec<Vec3> {
    if let Some(n) = &mesh.normals {
        return n.clone();
    }
    welded_normals(mesh)
}

/// Area-weighted vertex normals, unit length (zero for a vertex no triangle uses), per vertex
/// index: the GLB writer's repair of bad file normals, which must not reach past the vertex's
/// own triangles.
pub fn area_weighted_normals(mesh: &Mesh) -> Vec<Vec3> {
    face_normal_sums(mesh, mesh.vertex_count(), |i| i)
        .into_iter()
        .map(|n| n.normalize_or_zero().as_vec3())
        .collect()
}

/// The unnormalised face normals of each vertex's triangles (|cross| = 2·area), summed into
/// `groups` sums by `group(vertex index)`, in triangle order.
fn face_normal_sums(mesh: &Mesh, groups: usize, group: impl Fn(usize) -> usize) -> Vec<DVec3> {
    let mut acc = vec![DVec3::ZERO; groups];
    for (t, tri) in mesh.indices().iter().enumerate() {
        let [a, b, c] = mesh.triangle(t).map(|v| v.as_dvec3());
        let n = (b - a).cross(c - a);
        for &i in tri {
            acc[group(i as usize)] += n;
        }
    }
    acc
}

/// The bake's normals for a file without its own: area-weighted, summed over all the
/// triangles at the vertex's position within its object, as if the object were welded there
/// (Blender's and Assimp's smooth normals do the same). A file without normals says nothing
/// about creases, so a seam in its UV layout (one corner split into several vertices) must not
/// become a seam in its shading; the twins then share one patch ([`vertex_patches`]). Other
/// objects touching the position (a box's corner on a floor) are not welded in. A vertex no
/// triangle uses gets a zero normal.
pub fn welded_normals(mesh: &Mesh) -> Vec<Vec3> {
    let group = position_groups(mesh);
    // An unused vertex's group gets no triangle (its object is none), so its sum stays zero.
    let acc = face_normal_sums(mesh, mesh.vertex_count(), |i| group[i] as usize);
    group
        .iter()
        .map(|&g| acc[g as usize].normalize_or_zero().as_vec3())
        .collect()
}

/// Each vertex's weld group: the index of the first vertex at its position (bit for bit) in
/// its object, the object being that of the first triangle using the vertex. Vertices no
/// triangle uses form groups that no triangle reaches.
pub(crate) fn position_groups(mesh: &Mesh) -> Vec<u32> {
    let n_v = mesh.vertex_count();
    let mut object = vec![u32::MAX; n_v];
    for (t, tri) in mesh.indices().iter().enumerate() {
        let s = mesh.tri_source.get(t).copied().unwrap_or(0);
        for &i in tri {
            if object[i as usize] == u32::MAX {
                object[i as usize] = s;
            }
        }
    }
    // The sums of `welded_normals` run in triangle order whatever the groups are called, so
    // any naming gives the same bits.
    first_of_equal(
        (0..n_v)
            .into_par_iter()
            .map(|i| {
                (
                    mesh.vertex(i as u32).to_array().map(f32::to_bits),
                    object[i],
                )
            })
            .collect(),
    )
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
    // Twins (the same position and normal, as a UV seam makes them) choose among the triangles
    // around all of them, so they choose alike and are one patch to the bake.
    let twin = first_of_equal(
        (0..mesh.vertex_count())
            .into_par_iter()
            .map(|i| {
                let bits = |v: Vec3| v.to_array().map(f32::to_bits);
                (bits(mesh.vertex(i as u32)), bits(normals[i]))
            })
            .collect(),
    );
    let mut tri_of = vec![u32::MAX; mesh.vertex_count()];
    let mut best = vec![f32::NEG_INFINITY; mesh.vertex_count()];
    for (t, tri) in mesh.indices().iter().enumerate() {
        let [a, b, c] = mesh.triangle(t);
        let face = (b - a).cross(c - a).normalize_or_zero();
        for &i in tri {
            let g = twin[i as usize] as usize;
            let along = face.dot(normals[g]);
            // Strictly greater: the first of equally aligned triangles, as before.
            if tri_of[g] == u32::MAX || along > best[g] {
                tri_of[g] = t as u32;
                best[g] = along;
            }
        }
    }
    (0..mesh.vertex_count())
        .into_par_iter()
        .map(|i| {
            let t = tri_of[twin[i] as usize];
            Patch {
                position: mesh.vertex(i as u32),
                normal: normals[i],
                tri: (t != u32::MAX).then_some(t),
            }
        })
        .collect()
}
