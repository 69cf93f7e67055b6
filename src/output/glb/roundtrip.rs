//! The user's glTF document given back as GLB with the bake added.
//!
//! Everything the input carries is kept as it was: nodes (names, hierarchy, transforms),
//! meshes, materials, textures, images, samplers, animations, skins, cameras, morph targets,
//! `extras` and extensions. What changes:
//! - **Buffers** become the one binary chunk of the GLB: every buffer view that something
//!   still references is copied into it, views nothing references any more are dropped, and
//!   images given by URI (data URIs, files beside the scene) are embedded as buffer views.
//! - **Lightmap bakes**: each baked primitive's material gains an `occlusionTexture` whose
//!   `texCoord` is the lightmap's UV set. An existing `occlusionTexture` (often the R channel
//!   of a packed occlusion-roughness-metallic image) is *replaced*: the bake is the scene's
//!   ambient occlusion, and glTF has one occlusion slot; the packed image stays in place for
//!   roughness and metallic. A material used by primitives that need different occlusion
//!   textures (lightmap pages) or UV sets is split: the first keeps it, the others get a copy
//!   named `"<name> (lightmap K)"`. A primitive without material gets a new white one.
//! - **Generated UV sets** (`vertex_origin` on the mesh): a baked primitive's vertices are
//!   split at chart seams. Its attributes (and morph targets) are rewritten by gathering the
//!   original elements, its indices become u32 triangles, and the new set is appended as the
//!   next free `TEXCOORD_n`. Accessors nothing references any more are dropped.
//! - **Per-vertex bakes** add `COLOR_0` (float RGB) to each baked primitive. glTF engines
//!   multiply the base colour by `COLOR_0` (three.js with `vertexColors`, which GLTFLoader
//!   sets; Godot, Babylon, Filament likewise), so the obscurance darkens the surface as a
//!   lightmap would; an existing `COLOR_0` is multiplied by w, not replaced.
//! - **Instances**: the loader bakes each node's instance of a mesh separately. When a mesh is
//!   used by several baked nodes and the bake is per instance (vertex colours or generated UVs),
//!   the first node keeps the mesh and every further node gets its own copy (same name, same
//!   primitives and materials), so each instance carries its own bake. A mesh that a node
//!   outside the bake's targets also uses stays as it was for that node: every baked node
//!   gets a copy.

use super::{ARRAY_BUFFER, Bin, CLAMP_TO_EDGE, ELEMENT_ARRAY_BUFFER, FLOAT, LINEAR, UNSIGNED_INT};
use crate::error::{Error, Result};
use crate::output::lightmap::Lightmap;
use crate::scene::Mesh;
use crate::scene::document::{GltfDocument, PrimRef};
use serde_json::{Map, Value, json};
use std::collections::BTreeMap;
use std::path::Path;

/// What the round trip attaches.
pub(super) enum Bake<'a> {
    /// Lightmap pages in UV set `uv_set` of the mesh; `page_of_tri[t]` for several pages.
    Lightmap {
        pages: Vec<Lightmap>,
        uv_set: usize,
        /// Page of each triangle and the page count, when the mesh's UV set stacks pages.
        page_of_tri: Option<(&'a [u32], u32)>,
    },
    /// One RGB colour per vertex of the mesh, in [0, 1], and extra float VEC3 attributes.
    Vertex {
        colours: Vec<[f32; 3]>,
        extra: &'a super::ExtraAttributes<'a>,
    },
}

pub(super) fn encode(path: &Path, mesh: &Mesh, doc: &GltfDocument, bake: &Bake) -> Result<Vec<u8>> {
    let invalid = |msg: String| Error::InvalidArgument(format!("{}: {msg}", path.display()));
    let mut json = doc.json.clone();
    if !json.is_object() {
        return Err(invalid("the glTF document is not a JSON object".into()));
    }
    // New binary data, appended after the kept buffer views (index offset resolved at the end).
    let mut fresh = Fresh::default();
    let generated = mesh.vertex_origin.is_some();
    let per_instance = generated || matches!(bake, Bake::Vertex { .. });

    // Which (mesh, primitive) each baked instance writes to, after making instances unique.
    let targets = if per_instance {
        unique_meshes(&mut json, &doc.prims)
    } else {
        doc.prims.iter().map(|p| (p.mesh, p.primitive)).collect()
    };

    // Triangles of each source, in mesh order.
    let mut tris_of: Vec<Vec<usize>> = vec![Vec::new(); doc.prims.len()];
    for (t, &s) in mesh.tri_source.iter().enumerate() {
        if let Some(v) = tris_of.get_mut(s as usize) {
            v.push(t);
        }
    }

    // Per baked instance: its (page, texCoord) for the material pass.
    let mut material_needs: Vec<(usize, usize, u32, usize)> = Vec::new(); // (mesh, prim, page, texcoord)
    let reader = Reader {
        json: &doc.json,
        buffers: &doc.buffers,
        path,
    };
    // GPU instances (`EXT_mesh_gpu_instancing`) of one node share its mesh: the document can
    // carry one bake per primitive, so the first instance's is written (the per-vertex files
    // carry every instance's).
    let mut written = std::collections::BTreeSet::new();
    for (s, pr) in doc.prims.iter().enumerate() {
        let (m, p) = targets[s];
        if tris_of[s].is_empty() || !written.insert((m, p)) {
            continue;
        }
        match bake {
            Bake::Vertex { colours, extra } => {
                let range = pr.base as usize..(pr.base + pr.count) as usize;
                let cols = colours
                    .get(range.clone())
                    .ok_or_else(|| invalid("fewer colours than vertices".into()))?;
                add_colours(&mut json, &reader, &mut fresh, m, p, cols)?;
                for (name, values) in extra.iter() {
                    let v = values
                        .get(range.clone())
                        .ok_or_else(|| invalid(format!("fewer {name} values than vertices")))?;
                    let view = fresh.push(
                        v.iter().flatten().flat_map(|x| x.to_le_bytes()).collect(),
                        Some(ARRAY_BUFFER),
                    );
                    let a = push_accessor(
                        &mut json,
                        json!({"bufferView": view, "componentType": FLOAT, "count": v.len(), "type": "VEC3"}),
                    );
                    json["meshes"][m]["primitives"][p]["attributes"][*name] = json!(a);
                }
            }
            Bake::Lightmap {
                uv_set,
                page_of_tri,
                ..
            } => {
                if !generated {
                    material_needs.push((m, p, 0, *uv_set));
                    continue;
                }
                // Triangles by page: the first page's rewrite the primitive, further pages
                // (charts of one primitive packed on several pages) become new primitives.
                let mut by_page: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
                for &t in &tris_of[s] {
                    by_page
                        .entry(page_of_tri.map_or(0, |(pt, _)| pt[t]))
                        .or_default()
                        .push(t);
                }
                let original = json["meshes"][m]["primitives"][p].clone();
                for (k, (page, tris)) in by_page.into_iter().enumerate() {
                    let target = if k == 0 {
                        p
                    } else {
                        let Some(prims) = json["meshes"][m]["primitives"].as_array_mut() else {
                            break;
                        };
                        prims.push(original.clone());
                        prims.len() - 1
                    };
                    let texcoord = split_primitive(
                        &mut json,
                        &reader,
                        &mut fresh,
                        mesh,
                        pr,
                        &original,
                        (m, target),
                        &tris,
                        *uv_set,
                        *page_of_tri,
                    )?;
                    material_needs.push((m, target, page, texcoord));
                }
            }
        }
    }

    if let Bake::Lightmap { pages, .. } = bake {
        let textures = add_occlusion_textures(&mut json, &mut fresh, pages)?;
        assign_materials(&mut json, &material_needs, &textures);
    }
    if generated {
        drop_unused_accessors(&mut json);
    }
    embed_images(&mut json, doc, &mut fresh);
    let bin = pack_buffers(&mut json, doc, fresh, &invalid)?;
    super::container(&json, &bin, &invalid)
}

/// Binary data added by the round trip, as buffer views to append.
#[derive(Default)]
struct Fresh {
    /// (bytes, target) per new view, numbered from `json.bufferViews.len()` at pack time in
    /// the order pushed; references to them are kept as `NEW_VIEW_BASE + k` until then.
    views: Vec<(Vec<u8>, Option<u32>)>,
}

/// New views are referenced as `NEW_VIEW_BASE + k` until [`pack_buffers`] renumbers them.
const NEW_VIEW_BASE: u64 = 1 << 40;

impl Fresh {
    fn push(&mut self, bytes: Vec<u8>, target: Option<u32>) -> u64 {
        self.views.push((bytes, target));
        NEW_VIEW_BASE + self.views.len() as u64 - 1
    }
}

fn arr<'a>(json: &'a mut Value, key: &str) -> &'a mut Vec<Value> {
    let obj = json
        .as_object_mut()
        .expect("checked: the document is an object");
    let v = obj.entry(key).or_insert_with(|| json!([]));
    if !v.is_array() {
        *v = json!([]);
    }
    v.as_array_mut().expect("just made an array")
}

fn push_accessor(json: &mut Value, acc: Value) -> usize {
    let a = arr(json, "accessors");
    a.push(acc);
    a.len() - 1
}

/// Make every baked instance write to a mesh of its own: returns (mesh, primitive) per source.
fn unique_meshes(json: &mut Value, prims: &[PrimRef]) -> Vec<(usize, usize)> {
    // node → mesh index it now uses
    let mut owner: BTreeMap<usize, usize> = BTreeMap::new(); // mesh → first node
    // A mesh that a node outside the bake uses (`--targets`) stays as it was: every baked
    // node gets a copy.
    let baked: std::collections::BTreeSet<usize> = prims.iter().map(|p| p.node).collect();
    for (n, node) in json["nodes"].as_array().into_iter().flatten().enumerate() {
        if let Some(m) = node.get("mesh").and_then(Value::as_u64)
            && !baked.contains(&n)
        {
            owner.entry(m as usize).or_insert(usize::MAX);
        }
    }
    let mut node_mesh: BTreeMap<usize, usize> = BTreeMap::new();
    let mut out = Vec::with_capacity(prims.len());
    for pr in prims {
        let m = *node_mesh
            .entry(pr.node)
            .or_insert_with(|| match owner.get(&pr.mesh) {
                None => {
                    owner.insert(pr.mesh, pr.node);
                    pr.mesh
                }
                Some(&first) if first == pr.node => pr.mesh,
                Some(_) => {
                    let copy = json["meshes"][pr.mesh].clone();
                    let meshes = arr(json, "meshes");
                    meshes.push(copy);
                    let k = meshes.len() - 1;
                    json["nodes"][pr.node]["mesh"] = json!(k);
                    k
                }
            });
        out.push((m, pr.primitive));
    }
    out
}

// ------------------------------------------------------------------ reading accessors

struct Reader<'a> {
    json: &'a Value,
    buffers: &'a [Vec<u8>],
    path: &'a Path,
}

/// Component size in bytes of a glTF componentType.
fn component_size(ct: u64) -> Option<usize> {
    match ct {
        5120 | 5121 => Some(1),
        5122 | 5123 => Some(2),
        5125 | 5126 => Some(4),
        _ => None,
    }
}

fn components(ty: &str) -> Option<usize> {
    Some(match ty {
        "SCALAR" => 1,
        "VEC2" => 2,
        "VEC3" => 3,
        "VEC4" | "MAT2" => 4,
        "MAT3" => 9,
        "MAT4" => 16,
        _ => return None,
    })
}

/// A dense accessor: its elements packed (`elem` bytes each), sparse substitutions applied.
struct Dense {
    bytes: Vec<u8>,
    elem: usize,
    count: usize,
    component_type: u64,
    ty: String,
    normalized: bool,
}

impl Reader<'_> {
    fn bad(&self, msg: String) -> Error {
        Error::parse(self.path, None, msg)
    }

    fn view(&self, v: u64) -> Result<(&[u8], usize)> {
        let view = &self.json["bufferViews"][v as usize];
        let buf = view["buffer"]
            .as_u64()
            .and_then(|b| self.buffers.get(b as usize))
            .ok_or_else(|| self.bad(format!("bufferViews[{v}] names no loaded buffer")))?;
        let off = view["byteOffset"].as_u64().unwrap_or(0) as usize;
        let len = view["byteLength"].as_u64().unwrap_or(0) as usize;
        let bytes = off
            .checked_add(len)
            .and_then(|end| buf.get(off..end))
            .ok_or_else(|| self.bad(format!("bufferViews[{v}] lies outside its buffer")))?;
        Ok((bytes, view["byteStride"].as_u64().unwrap_or(0) as usize))
    }

    fn dense(&self, a: usize) -> Result<Dense> {
        let acc = &self.json["accessors"][a];
        let ct = acc["componentType"].as_u64().unwrap_or(0);
        let ty = acc["type"].as_str().unwrap_or("").to_string();
        let (Some(cs), Some(nc)) = (component_size(ct), components(&ty)) else {
            return Err(self.bad(format!("accessors[{a}] has an unknown type")));
        };
        let elem = cs * nc;
        let count = acc["count"].as_u64().unwrap_or(0) as usize;
        let total = count
            .checked_mul(elem)
            .ok_or_else(|| self.bad(format!("accessors[{a}] is too large")))?;
        let mut bytes = vec![0u8; 0];
        if let Some(v) = acc["bufferView"].as_u64() {
            let (data, stride) = self.view(v)?;
            let stride = if stride == 0 { elem } else { stride };
            let off = acc["byteOffset"].as_u64().unwrap_or(0) as usize;
            let need = if count == 0 {
                0
            } else {
                off + stride * (count - 1) + elem
            };
            if need > data.len() {
                return Err(self.bad(format!("accessors[{a}] reads past its buffer view")));
            }
            bytes.reserve(total);
            for i in 0..count {
                let s = off + i * stride;
                bytes.extend_from_slice(&data[s..s + elem]);
            }
        } else {
            bytes = vec![0u8; total];
        }
        if let Some(sp) = acc.get("sparse") {
            let n = sp["count"].as_u64().unwrap_or(0) as usize;
            let ict = sp["indices"]["componentType"].as_u64().unwrap_or(0);
            let ics = component_size(ict).unwrap_or(4);
            let (idata, _) = self.view(sp["indices"]["bufferView"].as_u64().unwrap_or(u64::MAX))?;
            let ioff = sp["indices"]["byteOffset"].as_u64().unwrap_or(0) as usize;
            let (vdata, _) = self.view(sp["values"]["bufferView"].as_u64().unwrap_or(u64::MAX))?;
            let voff = sp["values"]["byteOffset"].as_u64().unwrap_or(0) as usize;
            for k in 0..n {
                let ib = idata
                    .get(ioff + k * ics..ioff + (k + 1) * ics)
                    .ok_or_else(|| self.bad(format!("accessors[{a}] sparse indices overrun")))?;
                let i = match ics {
                    1 => ib[0] as usize,
                    2 => u16::from_le_bytes([ib[0], ib[1]]) as usize,
                    _ => u32::from_le_bytes([ib[0], ib[1], ib[2], ib[3]]) as usize,
                };
                let vb = vdata
                    .get(voff + k * elem..voff + (k + 1) * elem)
                    .ok_or_else(|| self.bad(format!("accessors[{a}] sparse values overrun")))?;
                if i < count {
                    bytes[i * elem..(i + 1) * elem].copy_from_slice(vb);
                }
            }
        }
        Ok(Dense {
            bytes,
            elem,
            count,
            component_type: ct,
            ty,
            normalized: acc["normalized"].as_bool().unwrap_or(false),
        })
    }
}

impl Dense {
    /// Component `c` of element `i` as f64 (normalized integers mapped to [0, 1] / [-1, 1]).
    fn get(&self, i: usize, c: usize) -> f64 {
        self.value(i, c, self.normalized)
    }

    /// Component as stored (floats exactly as f32, integers unnormalized): min/max's domain.
    fn raw(&self, i: usize, c: usize) -> f64 {
        self.value(i, c, false)
    }

    fn value(&self, i: usize, c: usize, normalize: bool) -> f64 {
        let cs = component_size(self.component_type).unwrap_or(4);
        let o = i * self.elem + c * cs;
        let Some(b) = self.bytes.get(o..o + cs) else {
            return 0.0;
        };
        let (v, max) = match self.component_type {
            5120 => (f64::from(b[0] as i8), 127.0),
            5121 => (f64::from(b[0]), 255.0),
            5122 => (f64::from(i16::from_le_bytes([b[0], b[1]])), 32767.0),
            5123 => (f64::from(u16::from_le_bytes([b[0], b[1]])), 65535.0),
            5125 => (f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])), 1.0),
            _ => return f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        };
        if normalize { (v / max).max(-1.0) } else { v }
    }

    fn ncomp(&self) -> usize {
        components(&self.ty).unwrap_or(1)
    }

    /// Elements `idx` gathered into a new accessor (with min/max when `bounds`).
    fn gather(&self, idx: &[u32], fresh: &mut Fresh, bounds: bool) -> Result<Value> {
        let mut out = Vec::with_capacity(idx.len() * self.elem);
        for &i in idx {
            let s = i as usize * self.elem;
            let src = self.bytes.get(s..s + self.elem).ok_or_else(|| {
                Error::InvalidArgument(format!("vertex {i} is past an accessor of {}", self.count))
            })?;
            out.extend_from_slice(src);
        }
        let gathered = Dense {
            bytes: out,
            count: idx.len(),
            ty: self.ty.clone(),
            ..*self
        };
        let mut acc = json!({
            "componentType": self.component_type,
            "count": idx.len(),
            "type": self.ty,
        });
        if self.normalized {
            acc["normalized"] = json!(true);
        }
        if bounds && !idx.is_empty() {
            let nc = self.ncomp();
            let (mut lo, mut hi) = (vec![f64::INFINITY; nc], vec![f64::NEG_INFINITY; nc]);
            for i in 0..idx.len() {
                for c in 0..nc {
                    let v = gathered.raw(i, c);
                    lo[c] = lo[c].min(v);
                    hi[c] = hi[c].max(v);
                }
            }
            acc["min"] = json!(lo);
            acc["max"] = json!(hi);
        }
        acc["bufferView"] = json!(fresh.push(gathered.bytes, Some(ARRAY_BUFFER)));
        Ok(acc)
    }
}

// ------------------------------------------------------------------ per-vertex colours

fn add_colours(
    json: &mut Value,
    reader: &Reader,
    fresh: &mut Fresh,
    m: usize,
    p: usize,
    cols: &[[f32; 3]],
) -> Result<()> {
    let prim = &json["meshes"][m]["primitives"][p];
    let existing = prim["attributes"]["COLOR_0"].as_u64();
    let mut out: Vec<f32> = Vec::with_capacity(cols.len() * 4);
    let ty = match existing {
        Some(a) => {
            let d = reader.dense(a as usize)?;
            let nc = d.ncomp();
            for (i, c) in cols.iter().enumerate() {
                for (k, &ck) in c.iter().enumerate() {
                    out.push((d.get(i, k) as f32 * ck).clamp(0.0, 1.0));
                }
                if nc == 4 {
                    out.push(d.get(i, 3) as f32);
                }
            }
            if nc == 4 { "VEC4" } else { "VEC3" }
        }
        None => {
            out.extend(cols.iter().flatten());
            "VEC3"
        }
    };
    let view = fresh.push(
        out.iter().flat_map(|v| v.to_le_bytes()).collect(),
        Some(ARRAY_BUFFER),
    );
    let a = push_accessor(
        json,
        json!({"bufferView": view, "componentType": FLOAT, "count": cols.len(), "type": ty}),
    );
    json["meshes"][m]["primitives"][p]["attributes"]["COLOR_0"] = json!(a);
    Ok(())
}

// ------------------------------------------------------------------ generated UV sets

/// Rewrite primitive (m, p) of instance `pr` with the mesh's split vertices: gather every
/// attribute (and morph target), write the triangles `tris`, append the mesh's UV set `set` as
/// the next free TEXCOORD_n. Returns n.
#[allow(clippy::too_many_arguments)]
fn split_primitive(
    json: &mut Value,
    reader: &Reader,
    fresh: &mut Fresh,
    mesh: &Mesh,
    pr: &PrimRef,
    prim: &Value,
    (m, p): (usize, usize),
    tris: &[usize],
    set: usize,
    stacked: Option<(&[u32], u32)>,
) -> Result<usize> {
    let origin = mesh.vertex_origin.as_deref().unwrap_or(&[]);
    let uvs = mesh
        .uv_sets
        .get(set)
        .ok_or_else(|| Error::InvalidArgument(format!("no UV set {set} to write")))?;
    // Mesh vertex → local vertex of the new primitive, in first-use order.
    let mut local: BTreeMap<u32, u32> = BTreeMap::new();
    let mut order: Vec<u32> = Vec::new();
    let mut indices: Vec<u32> = Vec::with_capacity(tris.len() * 3);
    for &t in tris {
        for v in mesh.indices()[t] {
            let k = *local.entry(v).or_insert_with(|| {
                order.push(v);
                order.len() as u32 - 1
            });
            indices.push(k);
        }
    }
    // Each new vertex's element in the original accessors.
    let src: Vec<u32> = order
        .iter()
        .map(|&v| origin.get(v as usize).copied().unwrap_or(v) - pr.base)
        .collect();
    let mut attrs = Map::new();
    let mut next_tc = 0;
    for (name, a) in prim["attributes"].as_object().into_iter().flatten() {
        let Some(a) = a.as_u64() else { continue };
        let d = reader.dense(a as usize)?;
        let acc = d.gather(&src, fresh, name == "POSITION")?;
        attrs.insert(name.clone(), json!(push_accessor(json, acc)));
        if let Some(n) = name
            .strip_prefix("TEXCOORD_")
            .and_then(|n| n.parse::<usize>().ok())
        {
            next_tc = next_tc.max(n + 1);
        }
    }
    // Stacked pages back to per-page UVs: v_page = v · pages − page.
    let mut page_of_vertex: BTreeMap<u32, u32> = BTreeMap::new();
    if let Some((pt, _)) = stacked {
        for &t in tris {
            for v in mesh.indices()[t] {
                page_of_vertex.insert(v, pt[t]);
            }
        }
    }
    let pages = stacked.map_or(1, |(_, n)| n.max(1)) as f32;
    let uv: Vec<u8> = order
        .iter()
        .flat_map(|&v| {
            let [a, b] = uvs[v as usize];
            let page = page_of_vertex.get(&v).copied().unwrap_or(0) as f32;
            if pages > 1.0 {
                [a, b * pages - page]
            } else {
                [a, b]
            }
        })
        .flat_map(f32::to_le_bytes)
        .collect();
    let view = fresh.push(uv, Some(ARRAY_BUFFER));
    let a = push_accessor(
        json,
        json!({"bufferView": view, "componentType": FLOAT, "count": order.len(), "type": "VEC2"}),
    );
    attrs.insert(format!("TEXCOORD_{next_tc}"), json!(a));
    let mut targets = Vec::new();
    for t in prim["targets"].as_array().into_iter().flatten() {
        let mut nt = Map::new();
        for (name, a) in t.as_object().into_iter().flatten() {
            let Some(a) = a.as_u64() else { continue };
            let d = reader.dense(a as usize)?;
            let acc = d.gather(&src, fresh, name == "POSITION")?;
            nt.insert(name.clone(), json!(push_accessor(json, acc)));
        }
        targets.push(Value::Object(nt));
    }
    let ib: Vec<u8> = indices.iter().flat_map(|i| i.to_le_bytes()).collect();
    let view = fresh.push(ib, Some(ELEMENT_ARRAY_BUFFER));
    let ia = push_accessor(
        json,
        json!({"bufferView": view, "componentType": UNSIGNED_INT, "count": indices.len(), "type": "SCALAR"}),
    );
    let out = &mut json["meshes"][m]["primitives"][p];
    out["attributes"] = Value::Object(attrs);
    out["indices"] = json!(ia);
    out["mode"] = json!(4);
    if !targets.is_empty() {
        out["targets"] = Value::Array(targets);
    }
    Ok(next_tc)
}

/// Drop accessors nothing references (after primitives were rewritten) and renumber the
/// references: primitives' attributes, indices and targets, skins, animation samplers.
fn drop_unused_accessors(json: &mut Value) {
    let n = json["accessors"].as_array().map_or(0, Vec::len);
    let mut used = vec![false; n];
    let mut mark = |v: &Value| {
        if let Some(i) = v.as_u64().filter(|&i| (i as usize) < n) {
            used[i as usize] = true;
        }
    };
    visit_accessor_refs(json, &mut |v| {
        mark(v);
    });
    let mut new_index = vec![u64::MAX; n];
    let mut k = 0;
    for i in 0..n {
        if used[i] {
            new_index[i] = k;
            k += 1;
        }
    }
    let mut i = 0;
    arr(json, "accessors").retain(|_| {
        i += 1;
        used[i - 1]
    });
    visit_accessor_refs_mut(json, &mut |v| {
        if let Some(j) = v.as_u64().filter(|&j| (j as usize) < n) {
            *v = json!(new_index[j as usize]);
        }
    });
}

fn visit_accessor_refs(json: &Value, f: &mut dyn FnMut(&Value)) {
    let mut copy = json.clone();
    visit_accessor_refs_mut(&mut copy, &mut |v| f(v));
}

fn visit_accessor_refs_mut(json: &mut Value, f: &mut dyn FnMut(&mut Value)) {
    // `get_mut`, never `value[key]` on a `&mut`: indexing inserts a null for a missing key.
    fn each<'a>(v: &'a mut Value, key: &str) -> impl Iterator<Item = &'a mut Value> {
        v.get_mut(key)
            .and_then(Value::as_array_mut)
            .into_iter()
            .flatten()
    }
    fn values(v: Option<&mut Value>, f: &mut dyn FnMut(&mut Value)) {
        for (_, a) in v.and_then(Value::as_object_mut).into_iter().flatten() {
            f(a);
        }
    }
    for mesh in each(json, "meshes") {
        for prim in each(mesh, "primitives") {
            values(prim.get_mut("attributes"), f);
            if let Some(i) = prim.get_mut("indices") {
                f(i);
            }
            for t in each(prim, "targets") {
                values(Some(t), f);
            }
        }
    }
    for skin in each(json, "skins") {
        if let Some(i) = skin.get_mut("inverseBindMatrices") {
            f(i);
        }
    }
    for anim in each(json, "animations") {
        for s in each(anim, "samplers") {
            for k in ["input", "output"] {
                if let Some(i) = s.get_mut(k) {
                    f(i);
                }
            }
        }
    }
    for node in each(json, "nodes") {
        values(
            node.pointer_mut("/extensions/EXT_mesh_gpu_instancing/attributes"),
            f,
        );
    }
}

// ------------------------------------------------------------------ materials and textures

/// One occlusion texture per page (PNG, linear sampler clamped to edge); their indices.
fn add_occlusion_textures(
    json: &mut Value,
    fresh: &mut Fresh,
    pages: &[Lightmap],
) -> Result<Vec<usize>> {
    let samplers = arr(json, "samplers");
    samplers.push(json!({"magFilter": LINEAR, "minFilter": LINEAR, "wrapS": CLAMP_TO_EDGE, "wrapT": CLAMP_TO_EDGE}));
    let sampler = samplers.len() - 1;
    let mut out = Vec::with_capacity(pages.len());
    for (k, map) in pages.iter().enumerate() {
        let png = crate::output::png::encode_occlusion(map)?;
        let view = fresh.push(png, None);
        let name = if pages.len() == 1 {
            "obscurance".to_string()
        } else {
            format!("obscurance-{k}")
        };
        let images = arr(json, "images");
        images.push(json!({"name": name, "bufferView": view, "mimeType": "image/png"}));
        let image = images.len() - 1;
        let textures = arr(json, "textures");
        textures.push(json!({"name": name, "sampler": sampler, "source": image}));
        out.push(textures.len() - 1);
    }
    Ok(out)
}

/// Per original material (`None`: the primitive had none), the (page, texcoord) variants made
/// of it, each with its material index.
type MaterialVariants = BTreeMap<Option<u64>, Vec<((u32, usize), usize)>>;

/// Give every baked primitive a material whose occlusionTexture is its page in its UV set,
/// splitting materials shared by primitives that need different ones.
fn assign_materials(json: &mut Value, needs: &[(usize, usize, u32, usize)], textures: &[usize]) {
    // (original material or None) → list of (page, texcoord) variants and their material index.
    let mut variants: MaterialVariants = BTreeMap::new();
    for &(m, p, page, tc) in needs {
        let orig = json["meshes"][m]["primitives"][p]["material"].as_u64();
        let list = variants.entry(orig).or_default();
        let idx = match list.iter().find(|(k, _)| *k == (page, tc)) {
            Some(&(_, i)) => i,
            None => {
                let tex = textures.get(page as usize).copied().unwrap_or(0);
                let mut mat = match orig {
                    Some(o) => json["materials"][o as usize].clone(),
                    None => json!({
                        "name": "obscurance",
                        "pbrMetallicRoughness": {"metallicFactor": 0.0, "roughnessFactor": 1.0},
                    }),
                };
                if !mat.is_object() {
                    mat = json!({});
                }
                mat["occlusionTexture"] = json!({"index": tex, "texCoord": tc});
                let i = match (orig, list.is_empty()) {
                    (Some(o), true) => {
                        json["materials"][o as usize] = mat;
                        o as usize
                    }
                    _ => {
                        if orig.is_some() {
                            let base = mat["name"].as_str().unwrap_or("material").to_string();
                            mat["name"] = json!(format!("{base} (lightmap {})", list.len()));
                        }
                        let mats = arr(json, "materials");
                        mats.push(mat);
                        mats.len() - 1
                    }
                };
                list.push(((page, tc), i));
                i
            }
        };
        json["meshes"][m]["primitives"][p]["material"] = json!(idx);
    }
}

// ------------------------------------------------------------------ images and buffers

/// Images given by URI whose bytes were read become buffer views of the GLB.
fn embed_images(json: &mut Value, doc: &GltfDocument, fresh: &mut Fresh) {
    for (i, img) in doc.images.iter().enumerate() {
        let Some((bytes, mime)) = img else { continue };
        let view = fresh.push(bytes.clone(), None);
        let obj = &mut json["images"][i];
        if let Some(o) = obj.as_object_mut() {
            o.remove("uri");
            o.insert("bufferView".into(), json!(view));
            o.insert("mimeType".into(), json!(mime));
        }
    }
}

/// Every `"bufferView": N` anywhere in the document (accessors, sparse parts, images and
/// extensions alike).
fn visit_view_refs(v: &mut Value, f: &mut dyn FnMut(&mut Value)) {
    match v {
        Value::Object(o) => {
            for (k, x) in o.iter_mut() {
                if k == "bufferView" && x.is_u64() {
                    f(x);
                } else {
                    visit_view_refs(x, f);
                }
            }
        }
        Value::Array(a) => a.iter_mut().for_each(|x| visit_view_refs(x, f)),
        _ => {}
    }
}

/// One binary chunk: the referenced old views copied, then the new ones; every reference
/// renumbered; one buffer without URI.
fn pack_buffers(
    json: &mut Value,
    doc: &GltfDocument,
    fresh: Fresh,
    invalid: &dyn Fn(String) -> Error,
) -> Result<Vec<u8>> {
    let old: Vec<Value> = json["bufferViews"].as_array().cloned().unwrap_or_default();
    let mut used_old = vec![false; old.len()];
    let mut used_new = vec![false; fresh.views.len()];
    visit_view_refs(json, &mut |x| {
        let i = x.as_u64().unwrap_or(u64::MAX);
        if i >= NEW_VIEW_BASE {
            if let Some(u) = used_new.get_mut((i - NEW_VIEW_BASE) as usize) {
                *u = true;
            }
        } else if let Some(u) = used_old.get_mut(i as usize) {
            *u = true;
        }
    });
    let mut bin = Bin::default();
    let mut map_old = vec![u64::MAX; old.len()];
    for (i, v) in old.iter().enumerate() {
        if !used_old[i] {
            continue;
        }
        let buf = v["buffer"]
            .as_u64()
            .and_then(|b| doc.buffers.get(b as usize))
            .ok_or_else(|| invalid(format!("bufferViews[{i}] names no loaded buffer")))?;
        let off = v["byteOffset"].as_u64().unwrap_or(0) as usize;
        let len = v["byteLength"].as_u64().unwrap_or(0) as usize;
        let bytes = off
            .checked_add(len)
            .and_then(|e| buf.get(off..e))
            .ok_or_else(|| invalid(format!("bufferViews[{i}] lies outside its buffer")))?;
        let k = bin.push(bytes, None);
        // Keep the view's own fields (name, byteStride, target, extras), new place.
        let mut nv = v.clone();
        nv["buffer"] = json!(0);
        nv["byteOffset"] = bin.views[k]["byteOffset"].clone();
        bin.views[k] = nv;
        map_old[i] = k as u64;
    }
    let mut map_new = vec![u64::MAX; fresh.views.len()];
    for (i, (bytes, target)) in fresh.views.into_iter().enumerate() {
        if used_new[i] {
            map_new[i] = bin.push(&bytes, target) as u64;
        }
    }
    visit_view_refs(json, &mut |x| {
        let i = x.as_u64().unwrap_or(u64::MAX);
        let n = if i >= NEW_VIEW_BASE {
            map_new.get((i - NEW_VIEW_BASE) as usize)
        } else {
            map_old.get(i as usize)
        };
        let n = n.copied().unwrap_or(i);
        *x = json!(n);
    });
    bin.pad();
    let obj = json.as_object_mut().expect("checked: an object");
    if bin.views.is_empty() {
        obj.remove("bufferViews");
        obj.remove("buffers");
    } else {
        obj.insert(
            "bufferViews".into(),
            Value::Array(std::mem::take(&mut bin.views)),
        );
        obj.insert("buffers".into(), json!([{"byteLength": bin.data.len()}]));
    }
    Ok(bin.data)
}
