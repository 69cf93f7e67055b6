//! Scene loading and validation. Owns files and geometry; knows nothing of rays.
//!
//! Loaders read positions in f64 into a [`RawMesh`]; [`Mesh::from_raw`] validates it, drops
//! degenerate triangles (counted, never fatal), re-centres in f64 on the bounds centre and only
//! then rounds to f32. Every query point goes through the same shift ([`Mesh::to_local`]), so a
//! scene far from the origin loses no precision.
//!
//! Scenes come from strangers: external resources are read only through [`confine`]; declared
//! sizes are checked against the file before anything is allocated; a scene whose estimated
//! peak memory exceeds [`LoadOptions::max_memory`] is refused before it is built; and
//! coordinates outside the supported range ([`MAX_EXTENT`]) are refused before any backend
//! sees them. [`Mesh::parse`] takes the file's bytes (the path is for messages and for
//! resolving references), so the parsers can be fuzzed without a filesystem.
//!
//! May use: `error`, and `model`'s plain light types (which `lights` parses into).

pub mod confine;
pub mod document;
mod gltf;
pub mod instanced;
pub mod lights;
pub mod material;
mod obj;
mod ply;

use crate::error::{Error, Result};
use glam::{DVec3, Vec3};
use std::path::{Path, PathBuf};
use std::sync::Arc;

pub use instanced::{Instance, Placed, Scene, Selection, Split, Targets};

/// Geometry as a loader produced it, in the file's own (f64) coordinates.
#[derive(Clone, Debug, Default)]
pub struct RawMesh {
    pub positions: Vec<DVec3>,
    /// Per-vertex normals from the file, if every vertex has one.
    pub normals: Option<Vec<DVec3>>,
    /// Per-vertex UV sets (set 0 first). Each set has one entry per vertex.
    pub uv_sets: Vec<Vec<[f32; 2]>>,
    pub triangles: Vec<[u32; 3]>,
    /// Per triangle, the index into `sources` of the object / primitive it came from.
    pub tri_source: Vec<u32>,
    pub sources: Vec<String>,
    /// For OBJ: the 1-based line of each vertex's `v` statement, for error messages.
    pub vertex_lines: Option<Vec<usize>>,
    /// The source document, for outputs that give the scene back whole.
    pub document: Option<document::Document>,
}

/// The largest supported distance of any vertex from the scene's centre, and the largest
/// bounding-box diagonal, in scene units: 2⁶⁰ ≈ 1.15e18. Embree silently drops triangles with
/// a coordinate beyond ±1.844e18 (its `FLT_LARGE`), so both backends take the same scenes only
/// within it; squared lengths (dot products, areas) stay finite in f32 (2¹²⁰ < 3.4e38); the BVH
/// is tested against brute force on scenes 1e16 across. Beyond it a scene is refused before
/// anything is built (a 1e38 vertex once made the BVH index out of bounds).
pub const MAX_EXTENT: f64 = (1u64 << 60) as f64;
/// The smallest supported bounding-box diagonal, 2⁻⁶⁰ ≈ 8.7e-19: squared lengths must stay
/// above f32's smallest normal number (1.2e-38 ≈ 2⁻¹²⁶), or hits and normals are lost.
pub const MIN_EXTENT: f64 = 1.0 / (1u64 << 60) as f64;

/// Limits and trust for loading a scene from a file.
#[derive(Clone, Debug, Default)]
pub struct LoadOptions {
    /// More folders (besides the scene file's own) that its external resources may lie in
    /// (`--allow-path DIR`).
    pub allow_paths: Vec<PathBuf>,
    /// Refuse scenes whose estimated peak memory ([`estimate_peak_bytes`]) exceeds this many
    /// bytes (`--max-memory`); `None`: what the machine has ([`machine_memory`]).
    pub max_memory: Option<u64>,
}

impl LoadOptions {
    /// The budget in bytes: [`LoadOptions::max_memory`], else the machine's memory, else none.
    pub fn budget(&self) -> Option<u64> {
        self.max_memory.or_else(machine_memory)
    }
}

/// The machine's memory (`MemTotal` of /proc/meminfo), if it can be read.
pub fn machine_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kib.checked_mul(1024)
}

/// A rough upper bound of a bake's peak memory for a scene of `vertices` and `triangles`:
/// the loader's f64 copy and the validated f32 mesh (≈ 100 B per vertex with normals and UVs),
/// the BVH with its spatial-split references and the triangle blocks (≈ 300 B per triangle),
/// and per-vertex patches, estimates and output rows (≈ 200 B per vertex).
pub fn estimate_peak_bytes(vertices: u64, triangles: u64) -> u64 {
    vertices
        .saturating_mul(300)
        .saturating_add(triangles.saturating_mul(300))
}

/// `n` bytes for messages: "1.5 GiB".
pub fn human_bytes(n: u64) -> String {
    let units = ["B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
    let mut v = n as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < units.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{n} B")
    } else {
        format!("{v:.1} {}", units[u])
    }
}

/// A size as `--max-memory` takes it: bytes, or with a suffix K, M, G, T (powers of 1024;
/// `KiB`, `KB`, `k` … are read the same).
pub fn parse_size(s: &str) -> std::result::Result<u64, String> {
    let t = s.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let v: f64 = num
        .parse()
        .map_err(|_| format!("'{s}' is not a size (expected e.g. 512M, 8G, 1000000)"))?;
    let mul = match unit
        .trim()
        .to_ascii_lowercase()
        .trim_end_matches("ib")
        .trim_end_matches('b')
    {
        "" => 1u64,
        "k" => 1 << 10,
        "m" => 1 << 20,
        "g" => 1 << 30,
        "t" => 1 << 40,
        _ => {
            return Err(format!(
                "'{s}': unknown size unit '{unit}' (use K, M, G or T)"
            ));
        }
    };
    let bytes = v * mul as f64;
    if !(bytes.is_finite() && (1.0..1.8e19).contains(&bytes)) {
        return Err(format!("'{s}' is not a usable size"));
    }
    Ok(bytes as u64)
}

/// What loading found and dropped.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct LoadStats {
    /// Triangles in the file after triangulation.
    pub triangles_read: usize,
    /// Zero-area triangles or triangles with a repeated vertex, dropped.
    pub degenerate_dropped: usize,
}

/// Shared handles to a mesh's padded positions and its triangles ([`Mesh::shared_buffers`]).
pub type SharedBuffers = (Arc<[[f32; 3]]>, Arc<[[u32; 3]]>);

/// One immutable, validated, re-centred triangle mesh.
#[derive(Clone, Debug)]
pub struct Mesh {
    /// Where it was loaded from (empty for meshes built in memory).
    pub path: PathBuf,
    /// Positions in f32, re-centred: `local = (file − shift) as f32`. The storage holds one
    /// extra zero vertex after the last so that Embree may read 16 bytes at the last float3.
    /// Shared (`Arc`) so a backend can keep the buffers alive without copying them.
    pos_storage: Arc<[[f32; 3]]>,
    /// Vertex normals from the file (unit length, local frame is a pure translation so they are
    /// unchanged), if present.
    pub normals: Option<Vec<Vec3>>,
    /// UV sets, one entry per vertex each, in glTF's convention: (0,0) is the image's top-left
    /// corner (OBJ's `vt` are flipped on load).
    pub uv_sets: Vec<Vec<[f32; 2]>>,
    /// Non-degenerate triangles.
    indices: Arc<[[u32; 3]]>,
    /// Per triangle, which source object / primitive it came from (index into `sources`).
    pub tri_source: Vec<u32>,
    pub sources: Vec<String>,
    /// The f64 shift subtracted from file coordinates.
    pub shift: DVec3,
    /// Bounds of the re-centred positions.
    pub bounds_min: Vec3,
    pub bounds_max: Vec3,
    pub stats: LoadStats,
    /// FNV-1a hash of the file bytes (0 for in-memory meshes): the cache checks it.
    pub file_hash: u64,
    /// The source document (glTF JSON and buffers, OBJ objects and materials), if loaded from
    /// a file that has one.
    pub document: Option<Arc<document::Document>>,
    /// When vertices were split after loading (generated UV charts): the loaded vertex each
    /// vertex was copied from, so writers can find its attributes in the document.
    pub vertex_origin: Option<Arc<[u32]>>,
}

impl Mesh {
    /// Load an OBJ, glTF, GLB or PLY file with the default [`LoadOptions`]. The extension
    /// decides the format.
    pub fn load(path: &Path) -> Result<Mesh> {
        Mesh::load_with(path, &LoadOptions::default())
    }

    /// Load an OBJ, glTF, GLB or PLY file: only a regular file is read, and its size counts
    /// against the memory budget before it is read. Every instance is flattened
    /// ([`Scene::flatten_all`]).
    pub fn load_with(path: &Path, opts: &LoadOptions) -> Result<Mesh> {
        Scene::load_with(path, opts)?.flatten_checked(opts.budget())
    }

    /// Parse a scene file's `bytes`: `path` names it in messages and its extension decides
    /// the format; external resources are read through `res` ([`confine::Resources::none`]
    /// reads none); a scene whose [`estimate_peak_bytes`] exceeds `budget` is refused before
    /// it is built.
    pub fn parse(
        path: &Path,
        bytes: &[u8],
        res: &confine::Resources,
        budget: Option<u64>,
    ) -> Result<Mesh> {
        Scene::parse(path, bytes, res, budget)?.flatten_checked(budget)
    }

    /// Validate, drop degenerate triangles, re-centre and round to f32.
    pub fn from_raw(path: &Path, raw: RawMesh) -> Result<Mesh> {
        let RawMesh {
            positions,
            normals,
            uv_sets,
            triangles,
            tri_source,
            sources,
            vertex_lines,
            document,
        } = raw;
        let line_of = |v: usize| vertex_lines.as_ref().and_then(|l| l.get(v).copied());
        if positions.is_empty() || triangles.is_empty() {
            return Err(Error::parse(path, None, "the scene has no triangles"));
        }
        for (i, p) in positions.iter().enumerate() {
            if !p.is_finite() {
                return Err(Error::parse(
                    path,
                    line_of(i),
                    format!(
                        "vertex {} has a non-finite coordinate ({}, {}, {})",
                        i + 1,
                        p.x,
                        p.y,
                        p.z
                    ),
                ));
            }
        }
        let nv = positions.len() as u64;
        let mut kept = Vec::with_capacity(triangles.len());
        let mut kept_src = Vec::with_capacity(triangles.len());
        let mut degenerate = 0usize;
        for (t, tri) in triangles.iter().enumerate() {
            if let Some(&bad) = tri.iter().find(|&&i| u64::from(i) >= nv) {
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
            let [a, b, c] = tri.map(|i| positions[i as usize]);
            let area2 = (b - a).cross(c - a).length_squared();
            if tri[0] == tri[1]
                || tri[1] == tri[2]
                || tri[0] == tri[2]
                || area2 == 0.0
                || !area2.is_finite()
            {
                degenerate += 1;
                continue;
            }
            kept.push(*tri);
            kept_src.push(tri_source.get(t).copied().unwrap_or(0));
        }
        if kept.is_empty() {
            return Err(Error::parse(
                path,
                None,
                format!(
                    "the scene has no triangles with non-zero area ({degenerate} degenerate dropped)"
                ),
            ));
        }
        // Bounds over the vertices the kept triangles use, in f64.
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        for tri in &kept {
            for &i in tri {
                lo = lo.min(positions[i as usize]);
                hi = hi.max(positions[i as usize]);
            }
        }
        // Halves first: the sum of two large coordinates must not overflow (same bits else).
        let shift = lo * 0.5 + hi * 0.5;
        check_extent(path, &positions, lo, hi, shift, &line_of)?;
        let mut pos_storage: Vec<[f32; 3]> = Vec::with_capacity(positions.len() + 1);
        pos_storage.extend(positions.iter().map(|p| (*p - shift).as_vec3().to_array()));
        pos_storage.push([0.0; 3]);
        let normals = normals
            .filter(|n| n.len() == positions.len())
            .map(|n| n.iter().map(|v| v.normalize_or_zero().as_vec3()).collect());
        let uv_sets = uv_sets
            .into_iter()
            .filter(|s| s.len() == positions.len())
            .collect();
        Ok(Mesh {
            path: path.to_path_buf(),
            pos_storage: pos_storage.into(),
            normals,
            uv_sets,
            tri_source: kept_src,
            sources,
            shift,
            bounds_min: (lo - shift).as_vec3(),
            bounds_max: (hi - shift).as_vec3(),
            stats: LoadStats {
                triangles_read: triangles.len(),
                degenerate_dropped: degenerate,
            },
            indices: kept.into(),
            file_hash: 0,
            document: document.map(Arc::new),
            vertex_origin: None,
        })
    }

    /// Build a mesh in memory from f64 positions and triangles (tests, procedural scenes).
    pub fn from_triangles(positions: Vec<DVec3>, triangles: Vec<[u32; 3]>) -> Result<Mesh> {
        let n = triangles.len();
        Mesh::from_raw(
            Path::new("<memory>"),
            RawMesh {
                positions,
                triangles,
                tri_source: vec![0; n],
                sources: vec!["mesh".into()],
                ..RawMesh::default()
            },
        )
    }

    /// Re-centred f32 positions, one per vertex.
    pub fn positions(&self) -> &[[f32; 3]] {
        &self.pos_storage[..self.pos_storage.len() - 1]
    }

    /// The positions followed by one zero vertex (Embree's shared-buffer padding rule).
    pub fn positions_padded(&self) -> &[[f32; 3]] {
        &self.pos_storage
    }

    /// The triangles (vertex indices), degenerate ones already dropped.
    pub fn indices(&self) -> &[[u32; 3]] {
        &self.indices
    }

    /// Shared handles to the padded position buffer and the index buffer, for backends that
    /// reference them instead of copying (Embree's shared buffers).
    pub fn shared_buffers(&self) -> SharedBuffers {
        (self.pos_storage.clone(), self.indices.clone())
    }

    pub fn vertex(&self, i: u32) -> Vec3 {
        Vec3::from_array(self.pos_storage[i as usize])
    }

    /// The three corners of triangle `t`, re-centred.
    pub fn triangle(&self, t: usize) -> [Vec3; 3] {
        self.indices[t].map(|i| self.vertex(i))
    }

    pub fn triangle_count(&self) -> usize {
        self.indices.len()
    }

    pub fn vertex_count(&self) -> usize {
        self.pos_storage.len() - 1
    }

    /// Half the bounding-box diagonal: every re-centred vertex lies within this distance of the
    /// origin, so it bounds the magnitude of any coordinate rounding error.
    pub fn radius(&self) -> f32 {
        (self.bounds_max - self.bounds_min).length() * 0.5
    }

    /// Bounding-box diagonal, in scene units.
    pub fn diagonal(&self) -> f64 {
        f64::from((self.bounds_max - self.bounds_min).length())
    }

    /// A point in file coordinates to the re-centred f32 frame (shift in f64 first).
    pub fn to_local(&self, p: DVec3) -> Vec3 {
        (p - self.shift).as_vec3()
    }

    /// A re-centred point back to file coordinates.
    pub fn to_file(&self, p: Vec3) -> DVec3 {
        p.as_dvec3() + self.shift
    }
}

impl Scene {
    /// Load an OBJ, glTF, GLB or PLY file as a two-level scene (see [`Mesh::load_with`] for
    /// the checks).
    pub fn load_with(path: &Path, opts: &LoadOptions) -> Result<Scene> {
        let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
        if meta.is_dir() {
            return Err(Error::parse(
                path,
                None,
                "is a directory, expected a scene file",
            ));
        }
        if !meta.is_file() {
            return Err(Error::parse(
                path,
                None,
                "is not a regular file (a device, FIFO or socket), expected a scene file",
            ));
        }
        if let Some(budget) = opts.budget()
            && meta.len() > budget
        {
            return Err(Error::parse(
                path,
                None,
                format!(
                    "the file is {} but the memory budget is {} (--max-memory)",
                    human_bytes(meta.len()),
                    human_bytes(budget)
                ),
            ));
        }
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        let res = confine::Resources::new(path, &opts.allow_paths);
        Scene::parse(path, &bytes, &res, opts.budget())
    }

    /// Parse a scene file's `bytes` (see [`Mesh::parse`]). The budget is checked against the
    /// unique geometry plus a few hundred bytes per instance; flattening checks it again.
    pub fn parse(
        path: &Path,
        bytes: &[u8],
        res: &confine::Resources,
        budget: Option<u64>,
    ) -> Result<Scene> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .unwrap_or_default();
        let mut scene = match ext.as_str() {
            "obj" => Scene::single(path, obj::load(path, bytes, budget, res)?)?,
            "gltf" | "glb" => gltf::load(path, bytes, res, budget)?,
            "ply" => Scene::single(path, ply::load(path, bytes, budget)?)?,
            other => {
                return Err(Error::parse(
                    path,
                    None,
                    format!(
                        "unsupported scene format '{}' (expected .obj, .gltf, .glb or .ply)",
                        if other.is_empty() { "<none>" } else { other }
                    ),
                ));
            }
        };
        let vertices: u64 = scene.protos.iter().map(|p| p.vertex_count() as u64).sum();
        check_budget(
            path,
            vertices,
            scene.unique_triangles(),
            budget.map(|b| {
                b.saturating_sub(
                    instanced::INSTANCE_BYTES.saturating_mul(scene.instances.len() as u64),
                )
            }),
        )?;
        scene.file_hash = fnv1a(bytes);
        Ok(scene)
    }

    /// [`Scene::flatten_all`] after checking the flattened size against `budget`.
    pub fn flatten_checked(&self, budget: Option<u64>) -> Result<Mesh> {
        let vertices: u64 = self
            .instances
            .iter()
            .map(|i| self.protos[i.proto as usize].vertex_count() as u64)
            .sum();
        check_budget(&self.path, vertices, self.instanced_triangles(), budget)?;
        self.flatten_all()
    }
}

/// Refuse a scene of `vertices` and `triangles` whose estimated peak exceeds `budget`.
pub fn check_budget(path: &Path, vertices: u64, triangles: u64, budget: Option<u64>) -> Result<()> {
    let est = estimate_peak_bytes(vertices, triangles);
    match budget {
        Some(b) if est > b => Err(Error::parse(
            path,
            None,
            format!(
                "the scene ({vertices} vertices, {triangles} triangles) needs an estimated {} at its peak, above the memory budget of {} (--max-memory SIZE raises it)",
                human_bytes(est),
                human_bytes(b)
            ),
        )),
        _ => Ok(()),
    }
}

/// The supported coordinate range ([`MAX_EXTENT`], [`MIN_EXTENT`]), checked in f64.
fn check_extent(
    path: &Path,
    positions: &[DVec3],
    lo: DVec3,
    hi: DVec3,
    shift: DVec3,
    line_of: &dyn Fn(usize) -> Option<usize>,
) -> Result<()> {
    let why = "rays and triangles are tested in f32 around the scene's centre, where squared lengths must stay finite and normal, and Embree drops triangles beyond ±1.8e18";
    let diag = (hi - lo).length();
    if !(diag <= MAX_EXTENT) {
        return Err(Error::parse(
            path,
            None,
            format!(
                "the scene spans {diag:e} units (bounds ({:e}, {:e}, {:e}) to ({:e}, {:e}, {:e})); supported are scenes up to {MAX_EXTENT:e} units across (2^60): {why}; scale it down",
                lo.x, lo.y, lo.z, hi.x, hi.y, hi.z
            ),
        ));
    }
    if diag < MIN_EXTENT {
        return Err(Error::parse(
            path,
            None,
            format!(
                "the scene spans only {diag:e} units; supported are scenes at least {MIN_EXTENT:e} units across (2^-60): {why}; scale it up"
            ),
        ));
    }
    for (i, p) in positions.iter().enumerate() {
        let d = (*p - shift).abs().max_element();
        if !(d <= MAX_EXTENT) {
            return Err(Error::parse(
                path,
                line_of(i),
                format!(
                    "vertex {} ({}, {}, {}) lies {d:e} units from the scene's centre; supported are up to {MAX_EXTENT:e} (2^60): {why}",
                    i + 1,
                    p.x,
                    p.y,
                    p.z
                ),
            ));
        }
    }
    Ok(())
}

/// FNV-1a, 64 bit: a dependency-free content hash for the cache's scene check.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}
