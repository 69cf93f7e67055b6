//! The source document a mesh came from, kept so that the outputs can give the user's scene
//! back whole with the bake added (see `output::glb`).
//!
//! Loading flattens a scene into one triangle mesh; this module keeps what the flattening
//! loses: for glTF the whole JSON document with its buffers and images, and for every
//! flattened vertex range the (node, mesh, primitive) it came from; for OBJ the objects' names
//! and their `.mtl` materials (Kd, map_Kd).
//!
//! May use: `error`.

use crate::error::{Error, Result};
use serde_json::Value;
use std::path::Path;

/// An image file's bytes and its MIME type.
pub type ImageBytes = (Vec<u8>, String);

/// What a loader kept of the file besides the geometry.
#[derive(Clone, Debug)]
pub enum Document {
    Gltf(GltfDocument),
    Obj(ObjDocument),
}

/// A glTF document as it was read.
#[derive(Clone, Debug)]
pub struct GltfDocument {
    /// The JSON, untouched.
    pub json: Value,
    /// Every buffer's bytes, in `buffers` order (GLB's BIN chunk, data URIs and external
    /// files resolved).
    pub buffers: Vec<Vec<u8>>,
    /// Per image: bytes and MIME type when it lives outside the buffers (a URI), so the GLB
    /// output can embed it; `None` for images already in a buffer view or unreadable ones.
    pub images: Vec<Option<ImageBytes>>,
    /// Per source of the flattened mesh (`Mesh::sources` order): where its vertices came from.
    pub prims: Vec<PrimRef>,
}

/// One primitive instance of the flattened mesh.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PrimRef {
    pub node: usize,
    pub mesh: usize,
    pub primitive: usize,
    /// First flattened vertex of this instance; it holds `count` vertices in accessor order.
    pub base: u32,
    pub count: u32,
}

/// An OBJ's objects and materials.
#[derive(Clone, Debug, Default)]
pub struct ObjDocument {
    /// Per source (object), its name and material (index into `materials`).
    pub objects: Vec<(String, Option<usize>)>,
    pub materials: Vec<ObjMaterial>,
    /// Per source, its first flattened vertex and vertex count.
    pub ranges: Vec<(u32, u32)>,
}

/// The part of a `.mtl` material glTF can say: diffuse colour and texture.
#[derive(Clone, Debug, Default)]
pub struct ObjMaterial {
    pub name: String,
    pub kd: [f32; 3],
    /// `map_Kd`: bytes and MIME type, when the image could be read inside the scene's folder.
    pub map_kd: Option<ImageBytes>,
}

/// The JSON chunk and the BIN chunk (if any) of a GLB, or the whole text of a `.gltf`.
pub fn split_glb<'a>(path: &Path, bytes: &'a [u8]) -> Result<(&'a [u8], Option<&'a [u8]>)> {
    if bytes.len() < 4 || &bytes[0..4] != b"glTF" {
        return Ok((bytes, None));
    }
    let bad = |m: &str| Error::parse(path, None, format!("invalid GLB: {m}"));
    let u32_at = |o: usize| -> Option<usize> {
        bytes
            .get(o..o + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
    };
    let total = u32_at(8).ok_or_else(|| bad("truncated header"))?;
    if total > bytes.len() {
        return Err(bad("declared length exceeds the file"));
    }
    let jlen = u32_at(12).ok_or_else(|| bad("truncated header"))?;
    if bytes.get(16..20) != Some(b"JSON") {
        return Err(bad("first chunk is not JSON"));
    }
    let json = bytes
        .get(20..20usize.saturating_add(jlen))
        .ok_or_else(|| bad("JSON chunk exceeds the file"))?;
    let at = 20 + jlen;
    let bin = match (u32_at(at), bytes.get(at + 4..at + 8)) {
        (Some(blen), Some(b"BIN\0")) => Some(
            bytes
                .get(at + 8..(at + 8).saturating_add(blen))
                .ok_or_else(|| bad("BIN chunk exceeds the file"))?,
        ),
        _ => None,
    };
    Ok((json, bin))
}

/// Extensions a document may require that change how geometry is stored; we cannot decode
/// them, so they are refused in one line before any other check.
const UNDECODABLE: &[(&str, &str)] = &[
    (
        "KHR_draco_mesh_compression",
        "Draco-compressed geometry is not supported; decompress it first (e.g. `gltf-transform copy IN OUT`, or `gltf-pipeline -i IN -o OUT` without -d)",
    ),
    (
        "EXT_meshopt_compression",
        "meshopt-compressed buffers are not supported; decompress them first (e.g. `gltf-transform copy IN OUT`)",
    ),
];

/// Refuse a document whose `extensionsRequired` we cannot honour (first, in one clear line).
pub fn check_required_extensions(path: &Path, json: &Value) -> Result<()> {
    let required = json
        .get("extensionsRequired")
        .and_then(Value::as_array)
        .into_iter()
        .flatten()
        .filter_map(Value::as_str);
    for ext in required {
        if let Some((_, why)) = UNDECODABLE.iter().find(|(name, _)| *name == ext) {
            return Err(Error::parse(
                path,
                None,
                format!("requires the glTF extension {ext}: {why}"),
            ));
        }
    }
    Ok(())
}

/// The bytes of every image given by URI (data URI or a file inside the scene's folder, read
/// through [`Resources`](super::confine::Resources)), so a GLB output can embed them. A missing
/// file is left out (`None`: the output keeps the image's URI as it was); a URI the
/// confinement refuses (outside the folder, through a symlink, another scheme, a device) is an
/// error, as for a buffer.
pub fn read_images(
    res: &super::confine::Resources,
    json: &Value,
) -> Result<Vec<Option<ImageBytes>>> {
    let images = json.get("images").and_then(Value::as_array);
    let mut out = Vec::new();
    for img in images.into_iter().flatten() {
        let Some(uri) = img.get("uri").and_then(Value::as_str) else {
            out.push(None);
            continue;
        };
        let mime = img.get("mimeType").and_then(Value::as_str);
        out.push(read_uri(res, uri)?.map(|b| {
            let m = mime
                .map(str::to_owned)
                .unwrap_or_else(|| sniff_mime(&b, uri));
            (b, m)
        }));
    }
    Ok(out)
}

/// A data URI's payload, or a file inside the scene's folder through `res`; `None` for a file
/// that does not exist or a data URI that does not decode, an error for a refused one.
pub fn read_uri(res: &super::confine::Resources, uri: &str) -> Result<Option<Vec<u8>>> {
    use base64::Engine;
    if let Some(rest) = uri.strip_prefix("data:") {
        return Ok(rest
            .split_once(";base64,")
            .and_then(|(_, b64)| base64::engine::general_purpose::STANDARD.decode(b64).ok()));
    }
    match res.read(uri, None) {
        Ok(b) => Ok(Some(b)),
        Err(crate::error::Error::Io { cause, .. })
            if cause.kind() == std::io::ErrorKind::NotFound =>
        {
            Ok(None)
        }
        Err(e) => Err(e),
    }
}

/// The MIME type of an image from its magic bytes (PNG or JPEG), else from its name.
pub fn sniff_mime(bytes: &[u8], name: &str) -> String {
    if bytes.starts_with(b"\x89PNG") {
        "image/png".into()
    } else if bytes.starts_with(&[0xff, 0xd8]) {
        "image/jpeg".into()
    } else if name.to_ascii_lowercase().ends_with(".png") {
        "image/png".into()
    } else {
        "image/jpeg".into()
    }
}

/// The materials of an `.mtl` library, read through `res` (never outside the scene's folder)
/// and parsed by `tobj`. A missing or unparsable library yields no materials rather than an
/// error (materials only dress the GLB output); one the confinement refuses is an error.
pub fn load_mtl(res: &super::confine::Resources, lib: &Path) -> Result<Vec<tobj::Material>> {
    let bytes = match lib.to_str().map(|l| read_uri(res, l)) {
        Some(Ok(Some(b))) => b,
        Some(Err(e)) => return Err(e),
        _ => return Ok(Vec::new()),
    };
    Ok(
        tobj::load_mtl_buf(&mut std::io::BufReader::new(bytes.as_slice()))
            .map(|(m, _)| m)
            .unwrap_or_default(),
    )
}

impl ObjDocument {
    /// The materials of an OBJ (Kd and the map_Kd image read through `res`); a map_Kd the
    /// confinement refuses is an error, a missing one is left out.
    pub fn from_materials(
        res: &super::confine::Resources,
        materials: &[tobj::Material],
    ) -> Result<ObjDocument> {
        let mut out = Vec::with_capacity(materials.len());
        for m in materials {
            let map_kd = match m.diffuse_texture.as_deref() {
                Some(t) => read_uri(res, &t.replace('\\', "/"))?.map(|bytes| {
                    let mime = sniff_mime(&bytes, t);
                    (bytes, mime)
                }),
                None => None,
            };
            out.push(ObjMaterial {
                name: m.name.clone(),
                kd: m.diffuse.map_or([0.8; 3], |d| d.map(|c| c as f32)),
                map_kd,
            });
        }
        Ok(ObjDocument {
            materials: out,
            ..ObjDocument::default()
        })
    }
}

impl super::Mesh {
    /// A copy of this mesh whose vertex `v` is a copy of loaded vertex `origin[v]` (exact
    /// position, normal and every UV set), with triangles `triangles` (same order and sources
    /// as this mesh's) and `extra_uv` (one per new vertex) appended as a new UV set. Used when
    /// generated lightmap charts split vertices at their seams.
    pub fn split_vertices(
        &self,
        origin: &[u32],
        triangles: Vec<[u32; 3]>,
        extra_uv: Vec<[f32; 2]>,
    ) -> Result<super::Mesh> {
        let nv = self.vertex_count();
        if triangles.len() != self.triangle_count()
            || extra_uv.len() != origin.len()
            || origin.iter().any(|&o| o as usize >= nv)
            || triangles
                .iter()
                .flatten()
                .any(|&i| i as usize >= origin.len())
        {
            return Err(Error::InvalidArgument(
                "split_vertices: inconsistent vertex mapping".into(),
            ));
        }
        let old = self.positions();
        let mut pos: Vec<[f32; 3]> = origin.iter().map(|&o| old[o as usize]).collect();
        pos.push([0.0; 3]);
        let mut uv_sets: Vec<Vec<[f32; 2]>> = self
            .uv_sets
            .iter()
            .map(|s| origin.iter().map(|&o| s[o as usize]).collect())
            .collect();
        uv_sets.push(extra_uv);
        let loaded: Vec<u32> = match &self.vertex_origin {
            Some(prev) => origin.iter().map(|&o| prev[o as usize]).collect(),
            None => origin.to_vec(),
        };
        Ok(super::Mesh {
            path: self.path.clone(),
            pos_storage: pos.into(),
            normals: self
                .normals
                .as_ref()
                .map(|n| origin.iter().map(|&o| n[o as usize]).collect()),
            uv_sets,
            indices: triangles.into(),
            tri_source: self.tri_source.clone(),
            sources: self.sources.clone(),
            shift: self.shift,
            bounds_min: self.bounds_min,
            bounds_max: self.bounds_max,
            stats: self.stats.clone(),
            file_hash: self.file_hash,
            document: self.document.clone(),
            vertex_origin: Some(loaded.into()),
        })
    }
}
