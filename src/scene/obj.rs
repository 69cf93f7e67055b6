//! Wavefront OBJ through `tobj` (f64 positions, triangulated, every object and group merged;
//! object names and `.mtl` materials kept in the [`super::document`] for the GLB output).
//!
//! `tobj` reports what went wrong but not where, so a light pre-scan checks the statements
//! we rely on (`v`, `f`) first and names the line of the first bad one.

use super::RawMesh;
use crate::error::{Error, Result};
use glam::DVec3;
use std::path::Path;

/// Parse OBJ `bytes`; the declared size (the `v` and `f` statements counted by the pre-scan)
/// is checked against `budget` before `tobj` allocates anything. `.mtl` libraries and their
/// `map_Kd` images are read through `res`.
pub(super) fn load(
    path: &Path,
    bytes: &[u8],
    budget: Option<u64>,
    res: &super::confine::Resources,
) -> Result<RawMesh> {
    let text = std::str::from_utf8(bytes)
        .map_err(|e| Error::parse(path, None, format!("not a text OBJ file ({e})")))?;
    let (vertices, triangles) = prescan(path, text)?;
    super::check_budget(path, vertices, triangles, budget)?;
    let opts = tobj::LoadOptions {
        single_index: true,
        triangulate: true,
        ignore_points: true,
        ignore_lines: true,
        ..Default::default()
    };
    let mut reader = std::io::BufReader::new(bytes);
    // Materials do not change obscurances; they are read (inside the scene's folder) only so
    // that the GLB output can carry them. A missing or unreadable .mtl is not an error; one
    // the confinement refuses is.
    let refused = std::cell::RefCell::new(None);
    let (models, materials) = tobj::load_obj_buf(&mut reader, &opts, |p| {
        super::document::load_mtl(res, p, &refused)
    })
    .map_err(|e| Error::parse(path, None, format!("invalid OBJ: {e}")))?;
    if let Some(e) = refused.into_inner() {
        return Err(e);
    }

    let mut raw = RawMesh::default();
    let all_have_normals = models
        .iter()
        .all(|m| !m.mesh.normals.is_empty() || m.mesh.positions.is_empty());
    let all_have_uvs = models
        .iter()
        .all(|m| !m.mesh.texcoords.is_empty() || m.mesh.positions.is_empty());
    let mut normals = Vec::new();
    let mut uvs = Vec::new();
    let mut doc =
        super::document::ObjDocument::from_materials(res, &materials.unwrap_or_default())?;
    for (src, model) in models.iter().enumerate() {
        let m = &model.mesh;
        let base = raw.positions.len() as u32;
        let nv = m.positions.len() / 3;
        doc.objects.push((model.name.clone(), m.material_id));
        doc.ranges.push((base, nv as u32));
        raw.positions.extend(
            m.positions
                .chunks_exact(3)
                .map(|p| DVec3::new(p[0], p[1], p[2])),
        );
        if all_have_normals && m.normals.len() == m.positions.len() {
            normals.extend(
                m.normals
                    .chunks_exact(3)
                    .map(|n| DVec3::new(n[0], n[1], n[2])),
            );
        }
        if all_have_uvs && m.texcoords.len() / 2 == nv {
            // OBJ's v runs up from the image's bottom; ours (glTF's) runs down from the top.
            uvs.extend(
                m.texcoords
                    .chunks_exact(2)
                    .map(|t| [t[0] as f32, 1.0 - t[1] as f32]),
            );
        }
        for tri in m.indices.chunks_exact(3) {
            raw.triangles
                .push([base + tri[0], base + tri[1], base + tri[2]]);
            raw.tri_source.push(src as u32);
        }
        raw.sources.push(model.name.clone());
    }
    if normals.len() == raw.positions.len() && !normals.is_empty() {
        raw.normals = Some(normals);
    }
    if uvs.len() == raw.positions.len() && !uvs.is_empty() {
        raw.uv_sets.push(uvs);
    }
    raw.document = Some(super::document::Document::Obj(doc));
    Ok(raw)
}

/// Check every `v` and `f` statement so that errors carry a line number; returns the number
/// of vertices and of triangles (after fan triangulation) the file declares.
fn prescan(path: &Path, text: &str) -> Result<(u64, u64)> {
    let mut triangles = 0u64;
    let (mut nv, mut nvt, mut nvn) = (0i64, 0i64, 0i64);
    for line in text.lines() {
        match line.split_whitespace().next() {
            Some("v") => nv += 1,
            Some("vt") => nvt += 1,
            Some("vn") => nvn += 1,
            _ => {}
        }
    }
    let (mut seen_v, mut seen_vt, mut seen_vn) = (0i64, 0i64, 0i64);
    for (i, line) in text.lines().enumerate() {
        let lineno = Some(i + 1);
        let mut it = line.split_whitespace();
        match it.next() {
            Some("v") => {
                seen_v += 1;
                let coords: Vec<&str> = it.collect();
                if coords.len() < 3 {
                    return Err(Error::parse(path, lineno, "vertex needs 3 coordinates"));
                }
                for c in &coords[..3] {
                    let x: f64 = c.parse().map_err(|_| {
                        Error::parse(path, lineno, format!("'{c}' is not a number"))
                    })?;
                    if !x.is_finite() {
                        return Err(Error::parse(
                            path,
                            lineno,
                            format!("non-finite vertex coordinate '{c}'"),
                        ));
                    }
                }
            }
            Some("vt") => seen_vt += 1,
            Some("vn") => seen_vn += 1,
            Some("f") => {
                let corners: Vec<&str> = it.collect();
                if corners.is_empty() {
                    return Err(Error::parse(path, lineno, "face needs at least 3 vertices"));
                }
                // A one- or two-vertex `f` is a point or an edge some exporters write as a
                // face (pybullet's samurai_monastry.obj has 201): no surface, so it adds no
                // triangle (`tobj` drops it with `ignore_points`/`ignore_lines`), but its
                // indices are still checked.
                triangles += (corners.len() as u64).saturating_sub(2);
                for c in corners {
                    for (k, part) in c.split('/').enumerate() {
                        if part.is_empty() {
                            continue;
                        }
                        let (count, seen, what, plural) = match k {
                            0 => (nv, seen_v, "vertex", "vertices"),
                            1 => (nvt, seen_vt, "texture coordinate", "texture coordinates"),
                            _ => (nvn, seen_vn, "normal", "normals"),
                        };
                        let idx: i64 = part.parse().map_err(|_| {
                            Error::parse(
                                path,
                                lineno,
                                format!("face index '{part}' is not an integer"),
                            )
                        })?;
                        // Negative indices are relative to the statements read so far.
                        let abs = if idx < 0 { seen + idx + 1 } else { idx };
                        if idx == 0 || abs < 1 || abs > count {
                            return Err(Error::parse(
                                path,
                                lineno,
                                format!(
                                    "face {what} index {idx} is out of range (the file has {count} {plural})"
                                ),
                            ));
                        }
                    }
                }
            }
            _ => {}
        }
    }
    Ok((nv as u64, triangles))
}
