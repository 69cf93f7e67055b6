//! Closed parts wound inside out. A file without normals leaves the bake to make them from
//! the winding ([`welded_normals`](super::welded_normals)): a closed part whose faces all turn
//! inward then gets normals pointing into its own volume, every ray hits its inside, and it
//! bakes black. Nothing in the file says which way is out except a closed surface's volume,
//! so this finds those parts for the report to name; it changes nothing.

use super::vertex::position_groups;
use crate::scene::Mesh;
use rayon::prelude::*;

/// A closed part whose winding encloses a negative volume.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct InsideOut {
    /// Index into `mesh.sources` of its first triangle's object.
    pub source: u32,
    pub triangles: usize,
}

/// Parts (triangles connected through shared positions within an object, as the welded
/// normals weld them) that are closed and consistently wound (each directed edge once, its
/// reverse once) and enclose a negative volume, in order of their first triangle. A closed
/// sheet of zero volume (a two-sided quad) is not inside out. None in a mesh with normals:
/// they, not the winding, say which way is out.
pub fn inside_out_parts(mesh: &Mesh) -> Vec<InsideOut> {
    let tris = mesh.indices();
    if mesh.normals.is_some() || tris.is_empty() || mesh.vertex_count() >= 1 << 31 {
        return Vec::new();
    }
    let group = position_groups(mesh);
    let corner = |t: usize| tris[t].map(|i| group[i as usize]);
    // Parts: union–find over weld groups, joined through each triangle's corners.
    let mut parent: Vec<u32> = (0..group.len() as u32).collect();
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            let up = parent[parent[x as usize] as usize];
            parent[x as usize] = up;
            x = up;
        }
        x
    }
    for t in 0..tris.len() {
        let [a, b, c] = corner(t);
        let ra = find(&mut parent, a);
        for v in [b, c] {
            let rv = find(&mut parent, v);
            parent[rv as usize] = ra;
        }
    }
    let part: Vec<u32> = (0..tris.len())
        .map(|t| find(&mut parent, corner(t)[0]))
        .collect();
    // Closed and consistently wound: each edge (as an unordered pair) used exactly twice, once
    // in each direction. Sorted, an edge's uses are adjacent.
    // As u64s (low end, high end, direction bit): weld groups are vertex indices, below 2³¹
    // for any mesh that fits in memory.
    let mut edges: Vec<u64> = (0..tris.len())
        .into_par_iter()
        .flat_map_iter(|t| {
            let [a, b, c] = corner(t);
            [(a, b), (b, c), (c, a)].map(|(u, v)| {
                (u64::from(u.min(v)) << 33) | (u64::from(u.max(v)) << 1) | u64::from(u < v)
            })
        })
        .collect();
    edges.par_sort_unstable();
    let mut open = vec![false; group.len()];
    let mut k = 0;
    while k < edges.len() {
        let pair = edges[k] >> 1;
        let mut end = k + 1;
        while end < edges.len() && edges[end] >> 1 == pair {
            end += 1;
        }
        // Sorted, a pair's forward use (bit 1) follows its backward one.
        let (u, v) = ((pair >> 32) as u32, (pair & 0xffff_ffff) as u32);
        if u == v || end - k != 2 || edges[k] & 1 == 1 || edges[k + 1] & 1 == 0 {
            open[find(&mut parent, u) as usize] = true;
        }
        k = end;
    }
    // Signed volumes, about each part's first corner (so a scene far from its origin loses no
    // digits), with the sum of the magnitudes as the scale a zero volume is judged by.
    let mut volume = vec![(0f64, 0f64); group.len()];
    let mut first = vec![u32::MAX; group.len()];
    let mut count = vec![0usize; group.len()];
    for (t, &p) in part.iter().enumerate() {
        let p = p as usize;
        if open[p] {
            continue;
        }
        if first[p] == u32::MAX {
            first[p] = t as u32;
        }
        count[p] += 1;
        let o = mesh.vertex(tris[first[p] as usize][0]).as_dvec3();
        let [a, b, c] = mesh.triangle(t).map(|v| v.as_dvec3() - o);
        let det = a.dot(b.cross(c));
        volume[p].0 += det;
        volume[p].1 += det.abs();
    }
    let mut found: Vec<(u32, usize)> = (0..group.len())
        .filter(|&p| first[p] != u32::MAX && volume[p].0 < -1e-6 * volume[p].1)
        .map(|p| (first[p], p))
        .collect();
    found.sort_unstable();
    found
        .into_iter()
        .map(|(t, p)| InsideOut {
            source: mesh.tri_source.get(t as usize).copied().unwrap_or(0),
            triangles: count[p],
        })
        .collect()
}

/// The report's warning for `parts` of `mesh` (none when there are none).
pub fn inside_out_warning(mesh: &Mesh, parts: &[InsideOut]) -> Option<String> {
    let first = parts.first()?;
    let triangles: usize = parts.iter().map(|p| p.triangles).sum();
    let name = mesh
        .sources
        .get(first.source as usize)
        .filter(|s| !s.is_empty())
        .map(|s| format!(", the first in `{s}`"))
        .unwrap_or_default();
    Some(format!(
        "{n} closed part{s} ({triangles} triangles{name}) {are} wound inside out: the file gives \
         no normals, so the normals made from the winding point into the part{s}, which then \
         bake dark; reverse {their} faces (or export normals)",
        n = parts.len(),
        s = if parts.len() == 1 { "" } else { "s" },
        are = if parts.len() == 1 { "is" } else { "are" },
        their = if parts.len() == 1 { "its" } else { "their" },
    ))
}
