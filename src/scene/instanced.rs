//! Two-level scenes: unique geometry stored once ([`Proto`]), placed by [`Instance`]s (a proto
//! and an affine transform in f64). glTF nodes that share a mesh and the instances of
//! `EXT_mesh_gpu_instancing` are instances of one proto; an OBJ or PLY file is one proto with
//! one identity instance.
//!
//! A bake sees two things of a scene: the **receivers** (the triangles that get patches, one
//! flattened [`Mesh`], chosen by [`Targets`]) and the **occluders** (everything else, which a
//! backend traces without copying: [`Placed`] instances of each proto's own [`Mesh`]).
//! Flattening is the loader's old path: positions are transformed in f64 (the transform
//! composed in f64 too) and only then re-centred and rounded ([`Mesh::from_raw`]), so
//! flattening every instance gives exactly the mesh the loader always gave, and the stability
//! guarantees (translation by 1e6, scales 1e-3 and 1e3, rotation) hold as before.
//!
//! May use: `error`, the rest of `scene`.

use super::document::{Document, PrimRef};
use super::{Mesh, RawMesh};
use crate::error::{Error, Result};
use glam::{DMat3, DMat4, DVec3};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

/// What one source (a glTF primitive, an OBJ object) of a proto is in its document.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum SourceTag {
    /// glTF mesh and primitive index.
    Gltf { mesh: usize, primitive: usize },
    /// OBJ object's material.
    Obj { material: Option<usize> },
    /// No document (PLY, meshes built in memory).
    Plain,
}

/// One source of a proto: its name, its contiguous vertex range, and which optional
/// attributes it has.
#[derive(Clone, Debug)]
pub(super) struct Source {
    pub name: String,
    pub first: u32,
    pub count: u32,
    pub tag: SourceTag,
    pub normals: bool,
    /// TEXCOORD_0 and TEXCOORD_1 present.
    pub uv: [bool; 2],
}

/// Unique geometry in its own (mesh-space, f64) coordinates. Attributes a source lacks are
/// zero-filled; each source says which are real.
#[derive(Debug)]
pub struct Proto {
    /// The glTF mesh's name (empty for OBJ and PLY).
    pub name: String,
    pub(super) positions: Vec<DVec3>,
    pub(super) normals: Vec<DVec3>,
    pub(super) uv: [Vec<[f32; 2]>; 2],
    /// Triangles as read, and the source each came from.
    pub(super) triangles: Vec<[u32; 3]>,
    pub(super) tri_source: Vec<u32>,
    pub(super) sources: Vec<Source>,
    pub(super) vertex_lines: Option<Vec<usize>>,
    /// The validated, re-centred mesh, built on first use.
    mesh: OnceLock<std::result::Result<Arc<Mesh>, String>>,
}

impl Proto {
    pub(super) fn new(name: String) -> Proto {
        Proto {
            name,
            positions: Vec::new(),
            normals: Vec::new(),
            uv: [Vec::new(), Vec::new()],
            triangles: Vec::new(),
            tri_source: Vec::new(),
            sources: Vec::new(),
            vertex_lines: None,
            mesh: OnceLock::new(),
        }
    }

    /// Triangles as read (before degenerate ones are dropped).
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// The proto as a validated mesh in its own frame (re-centred on its bounds' centre, so
    /// `Mesh::shift` is that centre in mesh space). Built once, shared by every instance.
    pub fn mesh(&self, path: &Path) -> Result<Arc<Mesh>> {
        self.mesh
            .get_or_init(|| {
                let raw = RawMesh {
                    positions: self.positions.clone(),
                    triangles: self.triangles.clone(),
                    tri_source: self.tri_source.clone(),
                    sources: self.sources.iter().map(|s| s.name.clone()).collect(),
                    ..RawMesh::default()
                };
                Mesh::from_raw(path, raw)
                    .map(Arc::new)
                    .map_err(|e| e.to_string())
            })
            .clone()
            .map_err(|m| Error::parse(path, None, m))
    }
}

/// What one instance is counted as against the memory budget before any is stored (its record,
/// its TLAS entry and its share of the bake's bookkeeping): a few hundred bytes.
pub const INSTANCE_BYTES: u64 = 200;

/// One placement of a proto.
#[derive(Clone, Debug)]
pub struct Instance {
    pub proto: u32,
    /// Mesh space to scene (file) coordinates, composed in f64.
    pub transform: DMat4,
    /// The glTF node it came from.
    pub node: Option<usize>,
    /// The node's name (empty when it has none, and for OBJ and PLY).
    pub name: String,
}

/// A proto's mesh placed in the scene: what a two-level backend traces.
#[derive(Clone, Debug)]
pub struct Placed {
    pub mesh: Arc<Mesh>,
    /// Mesh space (the file's coordinates of the proto, before its re-centring) to scene
    /// coordinates.
    pub transform: DMat4,
}

/// Which parts of a scene receive patches (`--targets`, `--exclude`): glob patterns (`*` any
/// run, `?` one character) on node, mesh and object names. An empty `include` means
/// everything.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Targets {
    pub include: Vec<String>,
    pub exclude: Vec<String>,
}

impl Targets {
    /// Everything receives (the default).
    pub fn is_all(&self) -> bool {
        self.include.is_empty() && self.exclude.is_empty()
    }

    /// Split a comma-separated list of patterns; empty items are refused.
    pub fn parse_list(param: &'static str, s: &str) -> Result<Vec<String>> {
        s.split(',')
            .map(|p| {
                let p = p.trim();
                if p.is_empty() {
                    Err(Error::invalid(
                        param,
                        format!("'{s}' has an empty pattern (patterns are comma-separated)"),
                    ))
                } else {
                    Ok(p.to_string())
                }
            })
            .collect()
    }
}

/// `pattern` matches all of `name`: `*` any run of characters, `?` exactly one.
pub fn glob(pattern: &str, name: &str) -> bool {
    let p: Vec<char> = pattern.chars().collect();
    let n: Vec<char> = name.chars().collect();
    // Iterative matcher with one backtrack point (the last `*`): linear in practice.
    let (mut i, mut j) = (0usize, 0usize);
    let mut star: Option<(usize, usize)> = None;
    while j < n.len() {
        if i < p.len() && (p[i] == '?' || p[i] == n[j]) {
            i += 1;
            j += 1;
        } else if i < p.len() && p[i] == '*' {
            star = Some((i, j));
            i += 1;
        } else if let Some((si, sj)) = star {
            i = si + 1;
            j = sj + 1;
            star = Some((si, sj + 1));
        } else {
            return false;
        }
    }
    p[i..].iter().all(|&c| c == '*')
}

/// Per instance, per source of its proto: whether it receives patches.
#[derive(Clone, Debug)]
pub struct Selection {
    picked: Vec<Vec<bool>>,
}

impl Selection {
    pub fn is_picked(&self, instance: usize, source: usize) -> bool {
        self.picked[instance][source]
    }

    /// Every source of every instance picked.
    pub fn is_all(&self) -> bool {
        self.picked.iter().all(|s| s.iter().all(|&b| b))
    }
}

/// A two-level scene as loaded from one file.
#[derive(Debug)]
pub struct Scene {
    pub path: PathBuf,
    /// FNV-1a hash of the file bytes (see [`Mesh::file_hash`]).
    pub file_hash: u64,
    pub protos: Vec<Proto>,
    pub instances: Vec<Instance>,
    /// The document with its per-source lists (glTF `prims`, OBJ `objects` and `ranges`)
    /// empty: [`Scene::flatten`] fills them for the sources it takes.
    pub(super) document: Option<Document>,
}

/// The receivers of a bake and the occluders around them.
pub struct Split {
    /// The picked sources flattened, with the document (for the round trip).
    pub receivers: Mesh,
    /// The instances nothing of which is picked, by reference to their proto's mesh; and the
    /// unpicked rest of partly picked instances, flattened into one mesh (identity transform).
    pub occluders: Vec<Placed>,
    /// Triangles of the occluders as placed (each instance counted).
    pub occluder_triangles: u64,
}

impl Scene {
    /// A scene of one identity instance of `raw` (OBJ, PLY, meshes built in memory).
    pub fn single(path: &Path, raw: RawMesh) -> Result<Scene> {
        let RawMesh {
            positions,
            normals,
            uv_sets,
            triangles,
            tri_source,
            sources,
            vertex_lines,
            mut document,
        } = raw;
        let nv = positions.len();
        if let Some((t, &bad)) = triangles
            .iter()
            .enumerate()
            .find_map(|(t, tri)| tri.iter().find(|&&i| i as usize >= nv).map(|b| (t, b)))
        {
            return Err(Error::parse(
                path,
                None,
                format!(
                    "triangle {} refers to vertex {} but the scene has {} vertices",
                    t + 1,
                    u64::from(bad) + 1,
                    nv
                ),
            ));
        }
        // OBJ: each object's own vertex range, as the loader recorded it.
        let obj: Option<Vec<(u32, u32, Option<usize>)>> = match &mut document {
            Some(Document::Obj(d)) if d.ranges.len() == sources.len() => {
                let v = d
                    .ranges
                    .iter()
                    .zip(&d.objects)
                    .map(|(&(a, n), o)| (a, n, o.1))
                    .collect();
                d.objects.clear();
                d.ranges.clear();
                Some(v)
            }
            _ => None,
        };
        let mut p = Proto::new(String::new());
        let has_n = normals.as_ref().is_some_and(|n| n.len() == nv);
        let has_uv = [0, 1].map(|k| uv_sets.get(k).is_some_and(|s| s.len() == nv));
        p.normals = normals
            .filter(|_| has_n)
            .unwrap_or_else(|| vec![DVec3::ZERO; nv]);
        let mut sets = uv_sets.into_iter();
        for (uv, has) in p.uv.iter_mut().zip(has_uv) {
            *uv = sets
                .next()
                .filter(|_| has)
                .unwrap_or_else(|| vec![[0.0; 2]; nv]);
        }
        let within = |ranges: &[(u32, u32, Option<usize>)]| {
            triangles.iter().enumerate().all(|(t, tri)| {
                let s = tri_source.get(t).copied().unwrap_or(0) as usize;
                ranges
                    .get(s)
                    .is_some_and(|&(a, n, _)| tri.iter().all(|&i| i >= a && i - a < n))
            })
        };
        let (tri_source, sources) = match &obj {
            Some(r) if within(r) => {
                for (name, &(first, count, material)) in sources.iter().zip(r) {
                    p.sources.push(Source {
                        name: name.clone(),
                        first,
                        count,
                        tag: SourceTag::Obj { material },
                        normals: has_n,
                        uv: has_uv,
                    });
                }
                (tri_source, sources)
            }
            // Sources sharing vertices (or no document): one source over every vertex.
            _ => {
                let name = if sources.len() == 1 {
                    sources[0].clone()
                } else {
                    "mesh".into()
                };
                p.sources.push(Source {
                    name: name.clone(),
                    first: 0,
                    count: nv as u32,
                    tag: SourceTag::Plain,
                    normals: has_n,
                    uv: has_uv,
                });
                (vec![0; triangles.len()], vec![name])
            }
        };
        let _ = sources;
        p.positions = positions;
        p.triangles = triangles;
        p.tri_source = tri_source;
        p.vertex_lines = vertex_lines;
        Ok(Scene {
            path: path.to_path_buf(),
            file_hash: 0,
            protos: vec![p],
            instances: vec![Instance {
                proto: 0,
                transform: DMat4::IDENTITY,
                node: None,
                name: String::new(),
            }],
            document,
        })
    }

    /// Triangles with every instance counted.
    pub fn instanced_triangles(&self) -> u64 {
        self.instances
            .iter()
            .map(|i| self.protos[i.proto as usize].triangles.len() as u64)
            .sum()
    }

    /// Triangles stored once per proto.
    pub fn unique_triangles(&self) -> u64 {
        self.protos.iter().map(|p| p.triangles.len() as u64).sum()
    }

    /// Which sources receive patches. A pattern that matches no name is an error naming it.
    pub fn select(&self, targets: &Targets) -> Result<Selection> {
        let names = |i: &Instance, s: &Source| -> [String; 3] {
            [
                i.name.clone(),
                self.protos[i.proto as usize].name.clone(),
                s.name.clone(),
            ]
        };
        let check = |param: &'static str, pats: &[String]| -> Result<()> {
            for pat in pats {
                let hit = self.instances.iter().any(|i| {
                    self.protos[i.proto as usize]
                        .sources
                        .iter()
                        .any(|s| names(i, s).iter().any(|n| !n.is_empty() && glob(pat, n)))
                });
                if !hit {
                    return Err(Error::invalid(
                        param,
                        format!(
                            "pattern '{pat}' matches no node, mesh or object name of {}",
                            self.path.display()
                        ),
                    ));
                }
            }
            Ok(())
        };
        check("targets", &targets.include)?;
        check("exclude", &targets.exclude)?;
        let any = |pats: &[String], n: &[String; 3]| {
            pats.iter()
                .any(|p| n.iter().any(|x| !x.is_empty() && glob(p, x)))
        };
        let picked: Vec<Vec<bool>> = self
            .instances
            .iter()
            .map(|i| {
                self.protos[i.proto as usize]
                    .sources
                    .iter()
                    .map(|s| {
                        let n = names(i, s);
                        (targets.include.is_empty() || any(&targets.include, &n))
                            && !any(&targets.exclude, &n)
                    })
                    .collect()
            })
            .collect();
        if !picked.iter().flatten().any(|&b| b) {
            return Err(Error::invalid(
                "targets",
                format!(
                    "select nothing of {}: every part is excluded",
                    self.path.display()
                ),
            ));
        }
        Ok(Selection { picked })
    }

    /// Flatten the sources `pick(instance, source)` takes into one mesh in scene coordinates
    /// (the loader's old path: transforms in f64, then [`Mesh::from_raw`]), with the document
    /// when `with_document`.
    pub fn flatten(
        &self,
        pick: &dyn Fn(usize, usize) -> bool,
        with_document: bool,
    ) -> Result<Mesh> {
        let mut raw = RawMesh::default();
        let mut normals = Vec::new();
        let mut uv = [Vec::new(), Vec::new()];
        let (mut all_n, mut all_uv) = (true, [true, true]);
        let mut prims: Vec<PrimRef> = Vec::new();
        let mut objects = Vec::new();
        let mut ranges = Vec::new();
        let mut lines = Vec::new();
        let keep_lines = self.instances.len() == 1;
        for (ii, inst) in self.instances.iter().enumerate() {
            let p = &self.protos[inst.proto as usize];
            let identity = inst.transform == DMat4::IDENTITY;
            let normal_m = inst.transform.inverse().transpose();
            // A mirroring transform (negative determinant) turns the winding around; glTF
            // says the front face then winds the other way, so its triangles are reversed to
            // keep their face normals on the outside (the side the file's normals are on).
            let mirrored = DMat3::from_mat4(inst.transform).determinant() < 0.0;
            // Triangles of each source, in file order.
            let mut tris_of: Vec<Vec<usize>> = vec![Vec::new(); p.sources.len()];
            for (t, &s) in p.tri_source.iter().enumerate() {
                if let Some(v) = tris_of.get_mut(s as usize) {
                    v.push(t);
                }
            }
            for (si, s) in p.sources.iter().enumerate() {
                if !pick(ii, si) {
                    continue;
                }
                let base = raw.positions.len() as u32;
                let r = s.first as usize..(s.first + s.count) as usize;
                if identity {
                    raw.positions.extend_from_slice(&p.positions[r.clone()]);
                } else {
                    raw.positions.extend(
                        p.positions[r.clone()]
                            .iter()
                            .map(|&v| inst.transform.transform_point3(v)),
                    );
                }
                if s.normals && all_n {
                    if identity {
                        normals.extend_from_slice(&p.normals[r.clone()]);
                    } else {
                        normals.extend(
                            p.normals[r.clone()]
                                .iter()
                                .map(|&n| normal_m.transform_vector3(n).normalize_or_zero()),
                        );
                    }
                } else {
                    all_n = false;
                }
                for k in 0..2 {
                    if s.uv[k] && all_uv[k] {
                        uv[k].extend_from_slice(&p.uv[k][r.clone()]);
                    } else {
                        all_uv[k] = false;
                    }
                }
                if keep_lines && let Some(l) = &p.vertex_lines {
                    lines.extend(r.clone().map(|v| l.get(v).copied().unwrap_or(0)));
                }
                let src = raw.sources.len() as u32;
                raw.sources.push(s.name.clone());
                match s.tag {
                    SourceTag::Gltf { mesh, primitive } => prims.push(PrimRef {
                        node: inst.node.unwrap_or(0),
                        mesh,
                        primitive,
                        base,
                        count: s.count,
                    }),
                    SourceTag::Obj { material } => {
                        objects.push((s.name.clone(), material));
                        ranges.push((base, s.count));
                    }
                    SourceTag::Plain => {}
                }
                for &t in &tris_of[si] {
                    let [a, b, c] = p.triangles[t].map(|i| i - s.first + base);
                    raw.triangles
                        .push(if mirrored { [a, c, b] } else { [a, b, c] });
                    raw.tri_source.push(src);
                }
            }
        }
        let nv = raw.positions.len();
        if all_n && normals.len() == nv {
            raw.normals = Some(normals);
        }
        let [uv0, uv1] = uv;
        if all_uv[0] && uv0.len() == nv {
            raw.uv_sets.push(uv0);
            if all_uv[1] && uv1.len() == nv {
                raw.uv_sets.push(uv1);
            }
        }
        if keep_lines && lines.len() == nv && self.protos[0].vertex_lines.is_some() {
            raw.vertex_lines = Some(lines);
        }
        if with_document {
            raw.document = self.document.clone().map(|mut d| {
                match &mut d {
                    Document::Gltf(g) => g.prims = prims,
                    Document::Obj(o) => {
                        o.objects = objects;
                        o.ranges = ranges;
                    }
                }
                d
            });
        }
        let mut mesh = Mesh::from_raw(&self.path, raw)?;
        mesh.file_hash = self.file_hash;
        Ok(mesh)
    }

    /// Every instance flattened with the document: the one mesh [`Mesh::load`] gives.
    pub fn flatten_all(&self) -> Result<Mesh> {
        self.flatten(&|_, _| true, true)
    }

    /// The receivers `sel` picks (flattened, with the document) and the occluders (the rest,
    /// by reference where a whole instance is unpicked). `flatten_occluders` copies every
    /// occluder into one mesh instead: the one-level reference.
    pub fn split(&self, sel: &Selection, flatten_occluders: bool) -> Result<Split> {
        let receivers = self.flatten(&|i, s| sel.is_picked(i, s), true)?;
        let mut occluders = Vec::new();
        let mut occluder_triangles = 0u64;
        let none_picked = |i: usize| sel.picked[i].iter().all(|&b| !b);
        let mut rest = false;
        for (ii, inst) in self.instances.iter().enumerate() {
            let p = &self.protos[inst.proto as usize];
            if sel.picked[ii].iter().all(|&b| b) {
                continue;
            }
            if none_picked(ii) && !flatten_occluders {
                occluder_triangles += p.triangles.len() as u64;
                occluders.push(Placed {
                    mesh: p.mesh(&self.path)?,
                    transform: inst.transform,
                });
            } else {
                rest = true;
            }
        }
        if rest {
            let m = self.flatten(
                &|i, s| !sel.is_picked(i, s) && (flatten_occluders || !none_picked(i)),
                false,
            )?;
            occluder_triangles += m.triangle_count() as u64;
            // The flattened mesh is in scene coordinates re-centred on its own centre: placed
            // by the identity (mesh space = scene coordinates).
            occluders.push(Placed {
                mesh: Arc::new(m),
                transform: DMat4::IDENTITY,
            });
        }
        Ok(Split {
            receivers,
            occluders,
            occluder_triangles,
        })
    }
}
