//! The input geometry with the bake attached, as one binary glTF 2.0 file (GLB) that engines
//! and DCC tools load directly.
//!
//! A mesh loaded from glTF or GLB is given back as the user's document with the bake added
//! (`roundtrip`: every node, material, texture, animation, skin, camera, morph target, extra
//! and extension kept). Any other mesh is written from scratch, laid out as follows:
//! - one scene, one node, one mesh with one triangle primitive (u32 indices);
//! - POSITION holds the re-centred f32 positions and the node's `translation` holds the f64
//!   `mesh.shift`, so geometry far from the origin keeps its precision;
//! - NORMAL (unit length; see [`unit_normals`]) when the mesh has normals or the bake gives them,
//!   and every UV set as `TEXCOORD_n`;
//! - [`GlbBake::Lightmap`]: the obscurance as a PNG embedded in the binary chunk, referenced by
//!   the material's `occlusionTexture` with `texCoord = uv_set`. glTF reads occlusion linearly
//!   from the R channel, so w is quantised linearly to 8-bit grey (see
//!   [`super::png::encode_occlusion`]); the sampler filters linearly and clamps to the edge;
//! - [`GlbBake::Vertex`]: `COLOR_0` (float VEC3), the grey w or the lit rgb, clamped to [0, 1]
//!   (glTF vertex colours multiply the base colour, which is white here).
//! - Per-vertex extras ([`write_glb_with`]), written from scratch and in the round trip alike:
//!   application-specific float VEC3 attributes [`BENT_NORMAL`] (the bent normal, object space,
//!   unit) and [`ALBEDO_OBSCURANCE`] (W_r, W_g, W_b). A lightmap bake's extras are not in the
//!   GLB: they are `bent-normals.exr` and `albedo.exr` beside it, in the same UV set.
//!
//! The JSON is built with `serde_json` directly. Chunks and buffer views are 4-byte aligned.
//!
//! May use: `error`, `scene::Mesh`, `output::lightmap`, `output::png`, `output::write_atomic`.

mod roundtrip;

use super::lightmap::Lightmap;
use crate::error::{Error, Result};
use crate::patch::area_weighted_normals;
use crate::scene::Mesh;
use crate::scene::document::Document;
use glam::Vec3;
use serde_json::{Value, json};
use std::path::Path;

/// What to attach to the geometry.
#[derive(Clone, Copy, Debug)]
pub enum GlbBake<'a> {
    /// A (dilated) lightmap laid out in UV set `uv_set` of the mesh.
    Lightmap { map: &'a Lightmap, uv_set: usize },
    /// A lightmap of `pages` pages stacked vertically (page k at v ∈ [k, k+1)/pages of UV set
    /// `uv_set`), `page_of_tri` naming each triangle's page. The round trip writes one texture
    /// per page with per-page UVs; a scene written from scratch takes the stacked image whole.
    Pages {
        stacked: &'a Lightmap,
        pages: u32,
        page_of_tri: &'a [u32],
        uv_set: usize,
    },
    /// Per-vertex results: w, the normals the bake used, and the lit rgb when lights were given.
    Vertex {
        w: &'a [f32],
        normals: &'a [Vec3],
        rgb: Option<&'a [[f32; 3]]>,
    },
}

// glTF enums.
const FLOAT: u32 = 5126;
const UNSIGNED_INT: u32 = 5125;
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const LINEAR: u32 = 9729;
const CLAMP_TO_EDGE: u32 = 33071;
const TRIANGLES: u32 = 4;

/// The vertex attribute of the bent normals in a per-vertex GLB (float VEC3, unit, object space).
pub const BENT_NORMAL: &str = "_BENT_NORMAL";
/// The vertex attribute of the colour-bleeding obscurance W_r, W_g, W_b (float VEC3, linear).
pub const ALBEDO_OBSCURANCE: &str = "_ALBEDO_OBSCURANCE";

/// Per-vertex float VEC3 attributes added to a [`GlbBake::Vertex`] bake: (name, one per vertex).
pub type ExtraAttributes<'a> = [(&'static str, &'a [[f32; 3]])];

/// Write `mesh` with `bake` attached to `path` as GLB (atomically).
pub fn write_glb(path: &Path, mesh: &Mesh, bake: &GlbBake) -> Result<()> {
    write_glb_with(path, mesh, bake, &[])
}

/// [`write_glb`] with `extra` vertex attributes (only for a [`GlbBake::Vertex`] bake).
pub fn write_glb_with(
    path: &Path,
    mesh: &Mesh,
    bake: &GlbBake,
    extra: &ExtraAttributes,
) -> Result<()> {
    let bytes = encode_glb_with(path, mesh, bake, extra)?;
    super::write_atomic(path, &bytes)
}

/// The GLB bytes [`write_glb`] writes; `path` only names the output in errors.
pub fn encode_glb(path: &Path, mesh: &Mesh, bake: &GlbBake) -> Result<Vec<u8>> {
    encode_glb_with(path, mesh, bake, &[])
}

/// The GLB bytes [`write_glb_with`] writes.
pub fn encode_glb_with(
    path: &Path,
    mesh: &Mesh,
    bake: &GlbBake,
    extra: &ExtraAttributes,
) -> Result<Vec<u8>> {
    let nv = mesh.vertex_count();
    if let Some((name, v)) = extra.iter().find(|(_, v)| v.len() != nv) {
        return Err(Error::InvalidArgument(format!(
            "{}: {} values of {name} for a mesh of {nv} vertices",
            path.display(),
            v.len()
        )));
    }
    if let Some(Document::Gltf(doc)) = mesh.document.as_deref() {
        let nv = mesh.vertex_count();
        let rb = match bake {
            GlbBake::Lightmap { map, uv_set } => roundtrip::Bake::Lightmap {
                pages: vec![(*map).clone()],
                uv_set: *uv_set,
                page_of_tri: None,
            },
            GlbBake::Pages {
                stacked,
                pages,
                page_of_tri,
                uv_set,
            } => roundtrip::Bake::Lightmap {
                pages: stacked.split_pages(*pages),
                uv_set: *uv_set,
                page_of_tri: Some((page_of_tri, *pages)),
            },
            GlbBake::Vertex { w, rgb, .. } => roundtrip::Bake::Vertex {
                colours: vertex_colours(path, nv, w, *rgb)?,
                extra,
            },
        };
        return roundtrip::encode(path, mesh, doc, &rb);
    }
    match bake {
        GlbBake::Pages {
            stacked, uv_set, ..
        } => encode_fresh(
            path,
            mesh,
            &GlbBake::Lightmap {
                map: stacked,
                uv_set: *uv_set,
            },
            extra,
        ),
        _ => encode_fresh(path, mesh, bake, extra),
    }
}

/// Per-vertex colours for COLOR_0: the lit rgb, else grey w, clamped to [0, 1].
fn vertex_colours(
    path: &Path,
    nv: usize,
    w: &[f32],
    rgb: Option<&[[f32; 3]]>,
) -> Result<Vec<[f32; 3]>> {
    let invalid = |msg: String| Error::InvalidArgument(format!("{}: {msg}", path.display()));
    if w.len() != nv {
        return Err(invalid(format!(
            "{} w values for a mesh of {nv} vertices",
            w.len()
        )));
    }
    match rgb {
        Some(rgb) if rgb.len() != nv => Err(invalid(format!(
            "{} rgb values for a mesh of {nv} vertices",
            rgb.len()
        ))),
        Some(rgb) => Ok(rgb.iter().map(|c| c.map(unit)).collect()),
        None => Ok(w.iter().map(|&w| [unit(w); 3]).collect()),
    }
}

/// The GLB of a mesh without a source document: one node, one mesh, one primitive.
fn encode_fresh(
    path: &Path,
    mesh: &Mesh,
    bake: &GlbBake,
    extra: &ExtraAttributes,
) -> Result<Vec<u8>> {
    let invalid = |msg: String| Error::InvalidArgument(format!("{}: {msg}", path.display()));
    let nv = mesh.vertex_count();
    let positions = mesh.positions();
    if positions.iter().flatten().any(|c| !c.is_finite()) {
        return Err(invalid("a re-centred position is not finite in f32".into()));
    }
    for (s, set) in mesh.uv_sets.iter().enumerate() {
        if set.iter().flatten().any(|c| !c.is_finite()) {
            return Err(invalid(format!("UV set {s} has a non-finite coordinate")));
        }
    }

    let mut bin = Bin::default();
    let mut accessors: Vec<Value> = Vec::new();
    let mut attributes = serde_json::Map::new();

    // POSITION, with the exact f32 bounds the validator checks.
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in positions {
        for c in 0..3 {
            lo[c] = lo[c].min(p[c]);
            hi[c] = hi[c].max(p[c]);
        }
    }
    let view = bin.push(
        &f32_bytes(positions.iter().flatten().copied()),
        Some(ARRAY_BUFFER),
    );
    attributes.insert("POSITION".into(), json!(accessors.len()));
    accessors.push(json!({
        "bufferView": view, "componentType": FLOAT, "count": nv, "type": "VEC3",
        "min": lo, "max": hi,
    }));

    // NORMAL.
    let given = match bake {
        GlbBake::Vertex { normals, .. } => Some(*normals),
        GlbBake::Lightmap { .. } | GlbBake::Pages { .. } => None,
    };
    if let Some(n) = given
        && n.len() != nv
    {
        return Err(invalid(format!(
            "{} normals for a mesh of {nv} vertices",
            n.len()
        )));
    }
    if let Some(normals) = unit_normals(mesh, given) {
        let view = bin.push(
            &f32_bytes(normals.iter().flatten().copied()),
            Some(ARRAY_BUFFER),
        );
        attributes.insert("NORMAL".into(), json!(accessors.len()));
        accessors
            .push(json!({"bufferView": view, "componentType": FLOAT, "count": nv, "type": "VEC3"}));
    }

    // TEXCOORD_n, every set.
    for (s, set) in mesh.uv_sets.iter().enumerate() {
        let view = bin.push(
            &f32_bytes(set.iter().flatten().copied()),
            Some(ARRAY_BUFFER),
        );
        attributes.insert(format!("TEXCOORD_{s}"), json!(accessors.len()));
        accessors
            .push(json!({"bufferView": view, "componentType": FLOAT, "count": nv, "type": "VEC2"}));
    }

    let mut material = json!({
        "name": "obscurance",
        "pbrMetallicRoughness": {
            "baseColorFactor": [1.0, 1.0, 1.0, 1.0],
            "metallicFactor": 0.0,
            "roughnessFactor": 1.0,
        },
    });
    let mut root = serde_json::Map::new();
    match bake {
        GlbBake::Pages { .. } => {
            return Err(invalid(
                "stacked pages reach the fresh writer as one map".into(),
            ));
        }
        GlbBake::Lightmap { map, uv_set } => {
            if *uv_set >= mesh.uv_sets.len() {
                return Err(invalid(format!(
                    "the lightmap uses UV set {uv_set} but the mesh has {} UV set(s)",
                    mesh.uv_sets.len()
                )));
            }
            let png = super::png::encode_occlusion(map).map_err(|e| invalid(e.to_string()))?;
            let view = bin.push(&png, None);
            material["occlusionTexture"] = json!({"index": 0, "texCoord": uv_set});
            root.insert(
                "images".into(),
                json!([{"name": "obscurance", "bufferView": view, "mimeType": "image/png"}]),
            );
            root.insert(
                "samplers".into(),
                json!([{"magFilter": LINEAR, "minFilter": LINEAR, "wrapS": CLAMP_TO_EDGE, "wrapT": CLAMP_TO_EDGE}]),
            );
            root.insert("textures".into(), json!([{"sampler": 0, "source": 0}]));
        }
        GlbBake::Vertex { w, rgb, .. } => {
            let colours = vertex_colours(path, nv, w, *rgb)?;
            let colours = colours.into_iter().flatten();
            let view = bin.push(&f32_bytes(colours), Some(ARRAY_BUFFER));
            attributes.insert("COLOR_0".into(), json!(accessors.len()));
            accessors.push(
                json!({"bufferView": view, "componentType": FLOAT, "count": nv, "type": "VEC3"}),
            );
            for (name, values) in extra {
                let view = bin.push(
                    &f32_bytes(values.iter().flatten().copied()),
                    Some(ARRAY_BUFFER),
                );
                attributes.insert((*name).into(), json!(accessors.len()));
                accessors.push(
                    json!({"bufferView": view, "componentType": FLOAT, "count": nv, "type": "VEC3"}),
                );
            }
        }
    }

    let name = mesh
        .path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .filter(|s| !s.is_empty() && !s.starts_with('<'))
        .unwrap_or_else(|| "obscurance".into());
    root.insert(
        "asset".into(),
        json!({"version": "2.0", "generator": concat!("obscurance ", env!("CARGO_PKG_VERSION"))}),
    );
    root.insert("scene".into(), json!(0));
    root.insert("scenes".into(), json!([{"nodes": [0]}]));
    let shift = [mesh.shift.x, mesh.shift.y, mesh.shift.z];
    let obj = match mesh.document.as_deref() {
        Some(Document::Obj(doc)) => Some(doc),
        _ => None,
    };
    // Triangles per primitive: one per OBJ object (a named node each, under one root node that
    // carries the shift), else one for the whole mesh.
    let groups: Vec<(String, Option<usize>, Vec<usize>)> = match obj {
        Some(doc) => {
            let mut g: Vec<Vec<usize>> = vec![Vec::new(); doc.objects.len()];
            for (t, &s) in mesh.tri_source.iter().enumerate() {
                if let Some(v) = g.get_mut(s as usize) {
                    v.push(t);
                }
            }
            doc.objects
                .iter()
                .zip(g)
                .filter(|(_, t)| !t.is_empty())
                .map(|((n, m), t)| (n.clone(), *m, t))
                .collect()
        }
        None => vec![(name.clone(), None, (0..mesh.triangle_count()).collect())],
    };
    let mut meshes = Vec::new();
    let mut materials = Vec::new();
    // OBJ material index (or none) → glTF material index.
    let mut mat_of: std::collections::BTreeMap<Option<usize>, usize> = Default::default();
    let mut images = Vec::new();
    let mut textures: Vec<Value> = Vec::new();
    let tris = mesh.indices();
    for (gname, key, group) in &groups {
        let key = *key;
        let mut idx = Vec::with_capacity(group.len() * 12);
        for &t in group {
            for i in tris[t] {
                idx.extend_from_slice(&i.to_le_bytes());
            }
        }
        let view = bin.push(&idx, Some(ELEMENT_ARRAY_BUFFER));
        let indices = accessors.len();
        accessors.push(json!({"bufferView": view, "componentType": UNSIGNED_INT, "count": group.len() * 3, "type": "SCALAR"}));
        let m = match mat_of.get(&key) {
            Some(&m) => m,
            None => {
                let mut mat = material.clone();
                if let (Some(doc), Some(k)) = (obj, key)
                    && let Some(om) = doc.materials.get(k)
                {
                    mat["name"] = json!(om.name);
                    mat["pbrMetallicRoughness"]["baseColorFactor"] =
                        json!([om.kd[0], om.kd[1], om.kd[2], 1.0]);
                    if let Some((bytes, mime)) = &om.map_kd
                        && !mesh.uv_sets.is_empty()
                    {
                        let view = bin.push(bytes, None);
                        images.push(json!({"name": om.name, "bufferView": view, "mimeType": mime}));
                        textures.push(json!({"sampler": 1, "source": images.len() - 1}));
                        mat["pbrMetallicRoughness"]["baseColorTexture"] =
                            json!({"index": textures.len() - 1, "texCoord": 0});
                    }
                }
                materials.push(mat);
                mat_of.insert(key, materials.len() - 1);
                materials.len() - 1
            }
        };
        meshes.push(json!({"name": gname, "primitives": [{"attributes": attributes, "indices": indices, "material": m, "mode": TRIANGLES}]}));
    }
    bin.pad();
    let nodes: Vec<Value> = if obj.is_some() {
        let mut nodes = vec![
            json!({"name": name, "translation": shift, "children": (1..=meshes.len()).collect::<Vec<_>>()}),
        ];
        for (k, m) in meshes.iter().enumerate() {
            nodes.push(json!({"name": m["name"], "mesh": k}));
        }
        nodes
    } else {
        vec![json!({"name": name, "mesh": 0, "translation": shift})]
    };
    root.insert("nodes".into(), Value::Array(nodes));
    root.insert("meshes".into(), Value::Array(meshes));
    root.insert("materials".into(), Value::Array(materials));
    if !images.is_empty() {
        // The baked occlusion texture (if any) is texture 0 with sampler 0; colour textures
        // use sampler 1 (repeat, as OBJ texture coordinates tile).
        let imgs = root.entry("images").or_insert_with(|| json!([]));
        let base_img = imgs.as_array().map_or(0, Vec::len);
        if let Some(a) = imgs.as_array_mut() {
            a.extend(images);
        }
        let samplers = root.entry("samplers").or_insert_with(|| json!([{"magFilter": LINEAR, "minFilter": LINEAR, "wrapS": CLAMP_TO_EDGE, "wrapT": CLAMP_TO_EDGE}]));
        if let Some(a) = samplers.as_array_mut() {
            a.push(json!({"magFilter": LINEAR, "minFilter": LINEAR}));
        }
        let tex = root.entry("textures").or_insert_with(|| json!([]));
        let base_tex = tex.as_array().map_or(0, Vec::len);
        if let Some(a) = tex.as_array_mut() {
            a.extend(textures.into_iter().map(|mut t| {
                t["source"] = json!(t["source"].as_u64().unwrap_or(0) as usize + base_img);
                t
            }));
        }
        if base_tex > 0
            && let Some(Value::Array(mats)) = root.get_mut("materials")
        {
            for m in mats {
                if let Some(t) = m.pointer_mut("/pbrMetallicRoughness/baseColorTexture/index") {
                    *t = json!(t.as_u64().unwrap_or(0) as usize + base_tex);
                }
            }
        }
    }
    root.insert("accessors".into(), Value::Array(accessors));
    root.insert("bufferViews".into(), Value::Array(bin.views));
    root.insert("buffers".into(), json!([{"byteLength": bin.data.len()}]));

    container(&Value::Object(root), &bin.data, &invalid)
}

/// The GLB container: header, JSON chunk (space-padded), BIN chunk (zero-padded).
fn container(json: &Value, bin: &[u8], invalid: &dyn Fn(String) -> Error) -> Result<Vec<u8>> {
    let mut json_bytes = serde_json::to_vec(json)
        .map_err(|e| invalid(format!("could not serialize the glTF JSON: {e}")))?;
    while json_bytes.len() % 4 != 0 {
        json_bytes.push(b' ');
    }
    let total = 12 + 8 + json_bytes.len() + if bin.is_empty() { 0 } else { 8 + bin.len() };
    let total32 = u32::try_from(total)
        .map_err(|_| invalid(format!("{total} bytes exceed GLB's 4 GiB limit")))?;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&total32.to_le_bytes());
    // Both lengths are below `total`, which fits in u32.
    out.extend_from_slice(&(json_bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json_bytes);
    if !bin.is_empty() {
        out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(bin);
    }
    Ok(out)
}

/// Unit-length normals for NORMAL: `given`, else the mesh's own, else none (glTF clients then
/// compute flat normals). A zero or non-finite normal is replaced by the area-weighted average
/// of the adjacent face normals, or +Z for a vertex no triangle uses, because the validator
/// rejects non-unit normals.
pub fn unit_normals(mesh: &Mesh, given: Option<&[Vec3]>) -> Option<Vec<[f32; 3]>> {
    let src: &[Vec3] = match given {
        Some(g) => g,
        None => mesh.normals.as_deref()?,
    };
    let mut face_avg: Option<Vec<Vec3>> = None;
    let out = src
        .iter()
        .enumerate()
        .map(|(i, n)| {
            let u = n.normalize_or_zero();
            if u != Vec3::ZERO && u.is_finite() {
                return u.to_array();
            }
            let avg = face_avg.get_or_insert_with(|| area_weighted_normals(mesh));
            let a = avg[i].normalize_or_zero();
            if a == Vec3::ZERO { Vec3::Z } else { a }.to_array()
        })
        .collect();
    Some(out)
}

/// Clamp to [0, 1] for a vertex colour; NaN → 0.
fn unit(v: f32) -> f32 {
    if v.is_nan() { 0.0 } else { v.clamp(0.0, 1.0) }
}

/// Little-endian bytes of a run of f32s.
fn f32_bytes(values: impl Iterator<Item = f32>) -> Vec<u8> {
    values.flat_map(f32::to_le_bytes).collect()
}

/// The binary chunk under construction and its buffer views.
#[derive(Default)]
struct Bin {
    data: Vec<u8>,
    views: Vec<Value>,
}

impl Bin {
    /// Append `bytes` as a new buffer view starting on a 4-byte boundary; returns its index.
    fn push(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        self.pad();
        let mut view =
            json!({"buffer": 0, "byteOffset": self.data.len(), "byteLength": bytes.len()});
        if let Some(t) = target {
            view["target"] = json!(t);
        }
        self.data.extend_from_slice(bytes);
        self.views.push(view);
        self.views.len() - 1
    }

    fn pad(&mut self) {
        while !self.data.len().is_multiple_of(4) {
            self.data.push(0);
        }
    }
}
