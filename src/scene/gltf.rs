//! glTF 2.0 (.gltf with external or data-URI buffers) and GLB through the `gltf` crate.
//! Every triangle primitive of every node of the default scene is taken, with node transforms
//! applied in f64, so instanced meshes are expanded. The document itself, its buffers and the
//! primitive each vertex range came from are kept ([`super::document`]) for the round trip.

use super::RawMesh;
use super::document::{Document, GltfDocument, PrimRef};
use crate::error::{Error, Result};
use base64::Engine;
use glam::{DMat4, DVec3};
use gltf::mesh::Mode;
use std::path::Path;

pub(super) fn load(path: &Path, bytes: &[u8]) -> Result<RawMesh> {
    // What we cannot decode is refused first, in one line, before the crate's validation
    // (which lists every accessor such a file leaves without data).
    let (json_bytes, _) = super::document::split_glb(path, bytes)?;
    let json: Option<serde_json::Value> = serde_json::from_slice(json_bytes).ok();
    if let Some(j) = &json {
        super::document::check_required_extensions(path, j)?;
    }
    let doc = gltf::Gltf::from_slice(bytes)
        .map_err(|e| Error::parse(path, None, format!("invalid glTF: {e}")))?;
    let buffers = load_buffers(path, &doc)?;
    let mut raw = RawMesh::default();
    let mut uv0 = Vec::new();
    let mut uv1 = Vec::new();
    let mut normals = Vec::new();
    let mut all_uv0 = true;
    let mut all_uv1 = true;
    let mut all_normals = true;
    let mut prims = Vec::new();

    let roots: Vec<gltf::Node> = match doc.default_scene().or_else(|| doc.scenes().next()) {
        Some(scene) => scene.nodes().collect(),
        None => doc.nodes().collect(),
    };
    // Iterative walk; depth is bounded by the number of nodes (a cycle is invalid glTF, and the
    // visit count guards against it anyway).
    let mut stack: Vec<(gltf::Node, DMat4)> =
        roots.into_iter().map(|n| (n, DMat4::IDENTITY)).collect();
    let mut visits = 0usize;
    while let Some((node, parent)) = stack.pop() {
        visits += 1;
        if visits > 16 * doc.nodes().len().max(1) + 1024 {
            return Err(Error::parse(path, None, "node hierarchy has a cycle"));
        }
        let local = DMat4::from_cols_array_2d(&node.transform().matrix().map(|c| c.map(f64::from)));
        let world = parent * local;
        for child in node.children() {
            stack.push((child, world));
        }
        let Some(mesh) = node.mesh() else { continue };
        let normal_m = world.inverse().transpose();
        for prim in mesh.primitives() {
            let reader = prim.reader(|b| buffers.get(b.index()).map(|v| v.as_slice()));
            let Some(pos) = reader.read_positions() else {
                continue;
            };
            let base = raw.positions.len() as u32;
            let pos: Vec<[f32; 3]> = pos.collect();
            let n = pos.len() as u32;
            let idx: Vec<u32> = match reader.read_indices() {
                Some(i) => i.into_u32().collect(),
                None => (0..n).collect(),
            };
            let tris: Vec<[u32; 3]> = match prim.mode() {
                Mode::Triangles => idx.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect(),
                Mode::TriangleStrip => (2..idx.len())
                    .map(|i| {
                        if i % 2 == 0 {
                            [idx[i - 2], idx[i - 1], idx[i]]
                        } else {
                            [idx[i - 1], idx[i - 2], idx[i]]
                        }
                    })
                    .collect(),
                Mode::TriangleFan => (2..idx.len())
                    .map(|i| [idx[0], idx[i - 1], idx[i]])
                    .collect(),
                _ => continue,
            };
            if let Some(&bad) = tris.iter().flatten().find(|&&i| i >= n) {
                return Err(Error::parse(
                    path,
                    None,
                    format!(
                        "mesh '{}' refers to vertex {} but its primitive has {} vertices",
                        mesh.name().unwrap_or("?"),
                        bad,
                        n
                    ),
                ));
            }
            raw.positions.extend(pos.iter().map(|p| {
                world.transform_point3(DVec3::new(p[0].into(), p[1].into(), p[2].into()))
            }));
            match reader.read_normals() {
                Some(ns) if all_normals => normals.extend(ns.map(|v| {
                    normal_m
                        .transform_vector3(DVec3::new(v[0].into(), v[1].into(), v[2].into()))
                        .normalize_or_zero()
                })),
                _ => all_normals = false,
            }
            match reader.read_tex_coords(0) {
                Some(t) if all_uv0 => uv0.extend(t.into_f32()),
                _ => all_uv0 = false,
            }
            match reader.read_tex_coords(1) {
                Some(t) if all_uv1 => uv1.extend(t.into_f32()),
                _ => all_uv1 = false,
            }
            let src = raw.sources.len() as u32;
            prims.push(PrimRef {
                node: node.index(),
                mesh: mesh.index(),
                primitive: prim.index(),
                base,
                count: n,
            });
            raw.sources.push(format!(
                "{}#{}",
                mesh.name().unwrap_or("mesh"),
                prim.index()
            ));
            for t in tris {
                raw.triangles.push(t.map(|i| base + i));
                raw.tri_source.push(src);
            }
        }
    }
    if let Some(json) = json {
        raw.document = Some(Document::Gltf(GltfDocument {
            images: super::document::read_images(path, &json),
            json,
            buffers,
            prims,
        }));
    }
    let nv = raw.positions.len();
    if all_normals && normals.len() == nv {
        raw.normals = Some(normals);
    }
    if all_uv0 && uv0.len() == nv {
        raw.uv_sets.push(uv0);
        if all_uv1 && uv1.len() == nv {
            raw.uv_sets.push(uv1);
        }
    }
    Ok(raw)
}

fn load_buffers(path: &Path, doc: &gltf::Gltf) -> Result<Vec<Vec<u8>>> {
    let mut out = Vec::new();
    for buffer in doc.buffers() {
        let data = match buffer.source() {
            gltf::buffer::Source::Bin => doc
                .blob
                .clone()
                .ok_or_else(|| Error::parse(path, None, "GLB has no binary chunk"))?,
            gltf::buffer::Source::Uri(uri) => {
                if let Some(rest) = uri.strip_prefix("data:") {
                    let b64 = rest
                        .split_once(";base64,")
                        .map(|(_, d)| d)
                        .ok_or_else(|| Error::parse(path, None, "data URI buffer is not base64"))?;
                    base64::engine::general_purpose::STANDARD
                        .decode(b64)
                        .map_err(|e| Error::parse(path, None, format!("bad base64 buffer: {e}")))?
                } else {
                    let file = path
                        .parent()
                        .unwrap_or(Path::new("."))
                        .join(percent_decode(uri));
                    std::fs::read(&file).map_err(|e| Error::io(&file, e))?
                }
            }
        };
        if data.len() < buffer.length() {
            return Err(Error::parse(
                path,
                None,
                format!(
                    "buffer {} holds {} bytes, {} declared",
                    buffer.index(),
                    data.len(),
                    buffer.length()
                ),
            ));
        }
        out.push(data);
    }
    Ok(out)
}

pub(super) fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let hex = |c: u8| (c as char).to_digit(16).map(|d| d as u8);
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' && i + 2 < b.len() {
            if let (Some(h), Some(l)) = (hex(b[i + 1]), hex(b[i + 2])) {
                out.push(h * 16 + l);
                i += 3;
                continue;
            }
        }
        out.push(b[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}
