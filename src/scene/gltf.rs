//! glTF 2.0 (.gltf with external or data-URI buffers) and GLB through the `gltf` crate.
//! Every triangle primitive of every node of the default scene is taken: each mesh once (a
//! [`Proto`]), each node that uses it (and each element of its `EXT_mesh_gpu_instancing`) an
//! [`Instance`] with its world transform composed in f64. The document itself, its buffers, its
//! images and the primitive each vertex range came from are kept ([`super::document`]) for
//! the round trip.
//!
//! The file is hostile until validated: external buffers are read through
//! [`Resources`](super::confine::Resources) (inside the scene's folder, at most `byteLength`
//! bytes); every accessor we read is checked against its buffer view and the buffer's bytes
//! before the crate's readers touch it ([`check_accessor`]); and the crate is fenced
//! ([`fenced`]) so a panic it still has on malformed input becomes a parse error naming the file.

use super::confine::Resources;
use super::document::{Document, GltfDocument};
use super::instanced::{INSTANCE_BYTES, Instance, Proto, Scene, Source, SourceTag};
use crate::error::{Error, Result};
use base64::Engine;
use glam::{DMat4, DVec3};
use gltf::accessor::{DataType, Dimensions};
use gltf::mesh::Mode;
use std::path::Path;

/// Parse `bytes` (the file at `path`) into a two-level scene, reading external buffers and
/// images through `res`.
pub(super) fn load(
    path: &Path,
    bytes: &[u8],
    res: &Resources,
    budget: Option<u64>,
) -> Result<Scene> {
    // What we cannot decode is refused first, in one line, before the crate's validation
    // (which lists every accessor such a file leaves without data).
    let (json_bytes, _) = super::document::split_glb(path, bytes)?;
    let source: Option<serde_json::Value> = serde_json::from_slice(json_bytes).ok();
    if let Some(j) = &source {
        super::document::check_required_extensions(path, j)?;
    }
    let doc = gltf::Gltf::from_slice_without_validation(bytes)
        .map_err(|e| Error::parse(path, None, format!("invalid glTF: {e}")))?;
    precheck(path, &doc)?;
    let gltf::Gltf { document, blob } = doc;
    let json = document.into_json();
    let document = fenced(path, "validating", || gltf::Document::from_json(json))?
        .map_err(|e| Error::parse(path, None, format!("invalid glTF: {e}")))?;
    let doc = gltf::Gltf { document, blob };
    let buffers = load_buffers(path, &doc, res)?;
    let (protos, instances) = fenced(path, "reading", || {
        read(path, &doc, &buffers, source.as_ref(), budget)
    })??;
    let document = match source {
        Some(json) => Some(Document::Gltf(GltfDocument {
            images: super::document::read_images(res, &json)?,
            json,
            buffers,
            prims: Vec::new(),
        })),
        None => None,
    };
    Ok(Scene {
        path: path.to_path_buf(),
        file_hash: 0,
        protos,
        instances,
        document,
    })
}

/// Run `f` (a call into the `gltf` crate); a panic in it becomes a parse error naming the file.
/// A last resort: [`precheck`] and [`check_accessor`] keep known panics from being reached.
fn fenced<T>(path: &Path, what: &str, f: impl FnOnce() -> T) -> Result<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).map_err(|p| {
        let msg = p
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        Error::parse(
            path,
            None,
            format!("invalid glTF: the gltf crate failed while {what} it ({msg})"),
        )
    })
}

/// What the crate's validation indexes without checking first (gltf-json 1.4 `mesh.rs:151`:
/// a primitive's POSITION accessor index): checked here so validation cannot panic.
fn precheck(path: &Path, doc: &gltf::Gltf) -> Result<()> {
    let json = doc.document.as_json();
    let n = json.accessors.len();
    for (m, mesh) in json.meshes.iter().enumerate() {
        for (p, prim) in mesh.primitives.iter().enumerate() {
            for (sem, idx) in &prim.attributes {
                if idx.value() >= n {
                    return Err(Error::parse(
                        path,
                        None,
                        format!(
                            "invalid glTF: meshes[{m}].primitives[{p}].attributes.{} refers to accessor {} but the file has {n}",
                            match sem {
                                gltf::json::validation::Checked::Valid(s) => s.to_string(),
                                _ => "?".into(),
                            },
                            idx.value()
                        ),
                    ));
                }
            }
        }
    }
    Ok(())
}

/// The (component type, dimensions) pairs an accessor may have to be read as one thing.
type AccessorTypes = [(DataType, Dimensions)];

/// Bytes one element of `a` occupies, and whether it is what we read it as: `want` lists
/// the acceptable (component type, dimensions) pairs.
fn check_accessor(
    path: &Path,
    a: &gltf::Accessor,
    want: &AccessorTypes,
    what: &str,
    buffers: &[Vec<u8>],
) -> Result<()> {
    let bad = |m: String| {
        Error::parse(
            path,
            None,
            format!("invalid glTF: accessor {} ({what}): {m}", a.index()),
        )
    };
    if !want.contains(&(a.data_type(), a.dimensions())) {
        return Err(bad(format!(
            "has type {:?} {:?}, which {what} cannot be",
            a.dimensions(),
            a.data_type()
        )));
    }
    let size = (a.data_type().size() * a.dimensions().multiplicity()) as u128;
    let count = a.count() as u128;
    if count == 0 {
        return Err(bad("has count 0 (glTF requires at least 1)".into()));
    }
    let total: u128 = buffers.iter().map(|b| b.len() as u128).sum();
    // Declared sizes against the bytes the file holds, before anything is allocated: an
    // accessor yields `count` elements even where sparse storage or zeros stand in for data.
    if count * size > total.max(1) * 16 {
        return Err(bad(format!(
            "declares {count} elements ({} bytes), but the file's buffers hold {total} bytes",
            count * size
        )));
    }
    let view_fits = |v: &gltf::buffer::View, offset: u128, count: u128, size: u128| -> Result<()> {
        let stride = v.stride().map_or(size, |s| s as u128);
        if stride < size {
            return Err(bad(format!(
                "buffer view {} has stride {stride}, below the element size {size}",
                v.index()
            )));
        }
        let end = offset + stride * (count - 1) + size;
        if end > v.length() as u128 {
            return Err(bad(format!(
                "needs {end} bytes of buffer view {}, which has {}",
                v.index(),
                v.length()
            )));
        }
        let have = buffers.get(v.buffer().index()).map_or(0, |b| b.len()) as u128;
        let vend = v.offset() as u128 + v.length() as u128;
        if vend > have {
            return Err(bad(format!(
                "buffer view {} ends at byte {vend} of buffer {}, which holds {have}",
                v.index(),
                v.buffer().index()
            )));
        }
        Ok(())
    };
    if let Some(v) = a.view() {
        view_fits(&v, a.offset() as u128, count, size)?;
    }
    if let Some(s) = a.sparse() {
        let sc = s.count() as u128;
        if sc == 0 || sc > count {
            return Err(bad(format!(
                "has {sc} sparse elements for {count} elements"
            )));
        }
        let isize = s.indices().index_type().size() as u128;
        view_fits(&s.indices().view(), s.indices().offset() as u128, sc, isize)?;
        view_fits(&s.values().view(), s.values().offset() as u128, sc, size)?;
    }
    Ok(())
}

/// The unique meshes (one proto per glTF mesh that a node of the scene uses) and their
/// instances: one per node with a mesh, or one per element of its `EXT_mesh_gpu_instancing`.
///
/// Instances are cheap to declare, so their number is checked first ([`check_declared`]).
/// Every world transform must be finite; an instance with a zero
/// scale (a singular transform) is kept: its triangles have no area and are dropped as
/// degenerate when flattened, and a two-level backend leaves it out.
fn read(
    path: &Path,
    doc: &gltf::Gltf,
    buffers: &[Vec<u8>],
    json: Option<&serde_json::Value>,
    budget: Option<u64>,
) -> Result<(Vec<Proto>, Vec<Instance>)> {
    let mut protos: Vec<Proto> = Vec::new();
    let mut proto_of: std::collections::HashMap<usize, u32> = Default::default();
    let mut instances = Vec::new();

    let roots: Vec<gltf::Node> = match doc.default_scene().or_else(|| doc.scenes().next()) {
        Some(scene) => scene.nodes().collect(),
        None => doc.nodes().collect(),
    };
    // Iterative walk; depth is bounded by the number of nodes (a cycle is invalid glTF, and the
    // visit count guards against it anyway).
    check_declared(path, doc, json, &roots, budget)?;
    let mut stack: Vec<(gltf::Node, DMat4)> =
        roots.into_iter().map(|n| (n, DMat4::IDENTITY)).collect();
    let mut visits = 0usize;
    while let Some((node, parent)) = stack.pop() {
        visits += 1;
        if visits > max_visits(doc) {
            return Err(cycle(path));
        }
        let local = DMat4::from_cols_array_2d(&node.transform().matrix().map(|c| c.map(f64::from)));
        let world = parent * local;
        if !world.is_finite() {
            return Err(Error::parse(
                path,
                None,
                format!(
                    "invalid glTF: nodes[{}] has a transform that is not finite (with its parents')",
                    node.index()
                ),
            ));
        }
        for child in node.children() {
            stack.push((child, world));
        }
        let Some(mesh) = node.mesh() else { continue };
        let proto = match proto_of.get(&mesh.index()) {
            Some(&p) => p,
            None => {
                let p = read_mesh(path, &mesh, buffers)?;
                protos.push(p);
                let id = (protos.len() - 1) as u32;
                proto_of.insert(mesh.index(), id);
                id
            }
        };
        let name = node.name().unwrap_or("").to_string();
        match gpu_instances(path, doc, buffers, json, node.index())? {
            Some(list) => {
                for (k, m) in list.into_iter().enumerate() {
                    let transform = world * m;
                    if !transform.is_finite() {
                        return Err(Error::parse(
                            path,
                            None,
                            format!(
                                "invalid glTF: nodes[{}] EXT_mesh_gpu_instancing: instance {k}'s transform (with the node's) is not finite",
                                node.index()
                            ),
                        ));
                    }
                    instances.push(Instance {
                        proto,
                        transform,
                        node: Some(node.index()),
                        name: name.clone(),
                    });
                }
            }
            None => instances.push(Instance {
                proto,
                transform: world,
                node: Some(node.index()),
                name,
            }),
        }
    }
    Ok((protos, instances))
}

/// Node visits a walk of the hierarchy may make: a tree visits each node once; more means a
/// cycle (or a node with several parents, which glTF forbids too).
fn max_visits(doc: &gltf::Gltf) -> usize {
    16 * doc.nodes().len().max(1) + 1024
}

fn cycle(path: &Path) -> Error {
    Error::parse(
        path,
        None,
        "invalid glTF: the node hierarchy has a cycle (a node is its own ancestor)",
    )
}

/// The instances and instanced triangles the scene declares (nodes with a mesh, each element
/// of an `EXT_mesh_gpu_instancing`, triangles from the accessors' counts), counted from the
/// JSON before anything is read: a few bytes of nodes sharing one instancing accessor can
/// declare billions. Refused over `budget` / [`INSTANCE_BYTES`] instances or over `u32::MAX`
/// instanced triangles (what hit indices can number).
fn check_declared(
    path: &Path,
    doc: &gltf::Gltf,
    json: Option<&serde_json::Value>,
    roots: &[gltf::Node],
    budget: Option<u64>,
) -> Result<()> {
    let mesh_tris: Vec<u64> = doc
        .meshes()
        .map(|m| {
            m.primitives()
                .map(|p| {
                    let n = p
                        .indices()
                        .or_else(|| p.get(&gltf::Semantic::Positions))
                        .map_or(0, |a| a.count() as u64);
                    match p.mode() {
                        Mode::Triangles => n / 3,
                        Mode::TriangleStrip | Mode::TriangleFan => n.saturating_sub(2),
                        _ => 0,
                    }
                })
                .sum()
        })
        .collect();
    let (mut instances, mut tris) = (0u64, 0u64);
    let mut stack: Vec<gltf::Node> = roots.to_vec();
    let mut visits = 0usize;
    while let Some(node) = stack.pop() {
        visits += 1;
        if visits > max_visits(doc) {
            return Err(cycle(path));
        }
        stack.extend(node.children());
        let Some(mesh) = node.mesh() else { continue };
        // The largest attribute's count (differing counts are refused when they are read).
        let n = json
            .and_then(|j| {
                j.pointer(&format!(
                    "/nodes/{}/extensions/EXT_mesh_gpu_instancing/attributes",
                    node.index()
                ))
            })
            .and_then(|a| a.as_object())
            .and_then(|a| {
                a.values()
                    .filter_map(|v| v.as_u64())
                    .filter_map(|i| doc.accessors().nth(i as usize))
                    .map(|a| a.count() as u64)
                    .max()
            })
            .unwrap_or(1);
        instances = instances.saturating_add(n);
        tris = tris.saturating_add(n.saturating_mul(mesh_tris[mesh.index()]));
    }
    let max_instances = budget.map_or(u64::MAX, |b| b / INSTANCE_BYTES);
    if instances > max_instances {
        return Err(Error::parse(
            path,
            None,
            format!(
                "the scene declares {instances} instances, more than the {max_instances} the memory budget of {} holds at {INSTANCE_BYTES} B each (--max-memory SIZE raises it)",
                super::human_bytes(budget.unwrap_or(0))
            ),
        ));
    }
    if tris > u64::from(u32::MAX) {
        return Err(Error::parse(
            path,
            None,
            format!(
                "the scene declares {tris} instanced triangles ({instances} instances), more than the {} hit indices can number",
                u32::MAX
            ),
        ));
    }
    Ok(())
}

/// The per-instance transforms of a node's `EXT_mesh_gpu_instancing` (TRANSLATION, ROTATION,
/// SCALE; float accessors), if it has the extension (its count was checked by
/// [`check_declared`]). Every value must be finite and every rotation a
/// quaternion of non-zero length (it is normalised).
fn gpu_instances(
    path: &Path,
    doc: &gltf::Gltf,
    buffers: &[Vec<u8>],
    json: Option<&serde_json::Value>,
    node: usize,
) -> Result<Option<Vec<DMat4>>> {
    let Some(attrs) = json
        .and_then(|j| {
            j.pointer(&format!(
                "/nodes/{node}/extensions/EXT_mesh_gpu_instancing/attributes"
            ))
        })
        .and_then(|a| a.as_object())
    else {
        return Ok(None);
    };
    let bad = |m: String| {
        Error::parse(
            path,
            None,
            format!("invalid glTF: nodes[{node}] EXT_mesh_gpu_instancing: {m}"),
        )
    };
    let accessor = |key: &str, dims: Dimensions| -> Result<Option<Vec<Vec<f32>>>> {
        let Some(v) = attrs.get(key) else {
            return Ok(None);
        };
        let idx = v
            .as_u64()
            .ok_or_else(|| bad(format!("{key} is not an accessor index")))?
            as usize;
        let a = doc.accessors().nth(idx).ok_or_else(|| {
            bad(format!(
                "{key} refers to accessor {idx}, which does not exist"
            ))
        })?;
        check_accessor(path, &a, &[(DataType::F32, dims)], key, buffers)?;
        let get = |b: gltf::Buffer| buffers.get(b.index()).map(|v| v.as_slice());
        let out: Option<Vec<Vec<f32>>> = match dims {
            Dimensions::Vec4 => gltf::accessor::Iter::<[f32; 4]>::new(a, get)
                .map(|it| it.map(|x| x.to_vec()).collect()),
            _ => gltf::accessor::Iter::<[f32; 3]>::new(a, get)
                .map(|it| it.map(|x| x.to_vec()).collect()),
        };
        let out = out.ok_or_else(|| bad(format!("{key}'s accessor has no data")))?;
        if let Some(k) = out.iter().position(|v| !v.iter().all(|x| x.is_finite())) {
            return Err(bad(format!(
                "{key} of instance {k} is not finite ({:?})",
                out[k]
            )));
        }
        Ok(Some(out))
    };
    let t = accessor("TRANSLATION", Dimensions::Vec3)?;
    let r = accessor("ROTATION", Dimensions::Vec4)?;
    let s = accessor("SCALE", Dimensions::Vec3)?;
    let counts: Vec<usize> = [&t, &r, &s]
        .iter()
        .filter_map(|x| x.as_ref().map(Vec::len))
        .collect();
    let Some(&n) = counts.first() else {
        return Ok(None);
    };
    if counts.iter().any(|&c| c != n) {
        return Err(bad(format!(
            "its attributes have different counts ({counts:?})"
        )));
    }
    let d3 = |v: &[f32]| DVec3::new(v[0].into(), v[1].into(), v[2].into());
    (0..n)
        .map(|k| {
            let tr = t.as_ref().map_or(DVec3::ZERO, |t| d3(&t[k]));
            let sc = s.as_ref().map_or(DVec3::ONE, |s| d3(&s[k]));
            let q = match &r {
                None => glam::DQuat::IDENTITY,
                Some(r) => {
                    let v = &r[k];
                    let q =
                        glam::DQuat::from_xyzw(v[0].into(), v[1].into(), v[2].into(), v[3].into());
                    // Squares of f32 values in f64 cannot overflow: a length of 0 (or one
                    // too small to normalise) is the only way this fails.
                    if !(q.length() > 1e-30) {
                        return Err(bad(format!(
                            "ROTATION of instance {k} ({v:?}) is not a rotation (zero length)"
                        )));
                    }
                    q.normalize()
                }
            };
            Ok(DMat4::from_scale_rotation_translation(sc, q, tr))
        })
        .collect::<Result<Vec<_>>>()
        .map(Some)
}

/// One glTF mesh, every triangle primitive, in mesh space.
fn read_mesh(path: &Path, mesh: &gltf::Mesh, buffers: &[Vec<u8>]) -> Result<Proto> {
    let mut proto = Proto::new(mesh.name().unwrap_or("").to_string());
    for prim in mesh.primitives() {
        use gltf::Semantic as S;
        let f32x = |d| (DataType::F32, d);
        let uv_types = [
            f32x(Dimensions::Vec2),
            (DataType::U8, Dimensions::Vec2),
            (DataType::U16, Dimensions::Vec2),
        ];
        let index_types = [
            (DataType::U8, Dimensions::Scalar),
            (DataType::U16, Dimensions::Scalar),
            (DataType::U32, Dimensions::Scalar),
        ];
        let attrs: [(S, &AccessorTypes, &str); 4] = [
            (S::Positions, &[f32x(Dimensions::Vec3)], "POSITION"),
            (S::Normals, &[f32x(Dimensions::Vec3)], "NORMAL"),
            (S::TexCoords(0), &uv_types, "TEXCOORD_0"),
            (S::TexCoords(1), &uv_types, "TEXCOORD_1"),
        ];
        for (sem, want, what) in attrs {
            if let Some(a) = prim.get(&sem) {
                check_accessor(path, &a, want, what, buffers)?;
            }
        }
        if let Some(a) = prim.indices() {
            check_accessor(path, &a, &index_types, "indices", buffers)?;
        }
        let reader = prim.reader(|b| buffers.get(b.index()).map(|v| v.as_slice()));
        let Some(pos) = reader.read_positions() else {
            continue;
        };
        let base = proto.positions.len() as u32;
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
        proto.positions.extend(
            pos.iter()
                .map(|p| DVec3::new(p[0].into(), p[1].into(), p[2].into())),
        );
        let nv = n as usize;
        let has_normals = match reader.read_normals() {
            Some(ns) => {
                let before = proto.normals.len();
                proto.normals.extend(
                    ns.take(nv)
                        .map(|v| DVec3::new(v[0].into(), v[1].into(), v[2].into())),
                );
                let got = proto.normals.len() - before;
                proto.normals.resize(before + nv, DVec3::ZERO);
                got == nv
            }
            None => {
                proto.normals.resize(proto.normals.len() + nv, DVec3::ZERO);
                false
            }
        };
        let mut has_uv = [false; 2];
        for (k, has) in has_uv.iter_mut().enumerate() {
            let set = &mut proto.uv[k];
            let before = set.len();
            if let Some(t) = reader.read_tex_coords(k as u32) {
                set.extend(t.into_f32().take(nv));
            }
            *has = set.len() - before == nv;
            set.resize(before + nv, [0.0; 2]);
        }
        let src = proto.sources.len() as u32;
        proto.sources.push(Source {
            name: format!("{}#{}", mesh.name().unwrap_or("mesh"), prim.index()),
            first: base,
            count: n,
            tag: SourceTag::Gltf {
                mesh: mesh.index(),
                primitive: prim.index(),
            },
            normals: has_normals,
            uv: has_uv,
        });
        for t in tris {
            proto.triangles.push(t.map(|i| base + i));
            proto.tri_source.push(src);
        }
    }
    Ok(proto)
}

fn load_buffers(path: &Path, doc: &gltf::Gltf, res: &Resources) -> Result<Vec<Vec<u8>>> {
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
                    res.read(uri, Some(buffer.length() as u64))?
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
