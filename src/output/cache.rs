//! The obscurance cache: everything `relight` and cluster merges need to reuse a bake without
//! tracing again, in one binary, versioned, checksummed file.
//!
//! Format (version 4; the layout of version 2), all integers little-endian:
//!
//! | bytes | content |
//! | --- | --- |
//! | 8 | magic [`MAGIC`] |
//! | 4 | u32 format version ([`VERSION`]) |
//! | 4 | u32 length H of the JSON header |
//! | H | UTF-8 JSON header: scene path and hash, shift, bake parameters, layout, patch count N, triangle count T, objects (name, triangles, hash), array names |
//! | 0–7 | zero padding, so the arrays start at a multiple of 8 from the file start |
//! | 12·N | positions, f32 × 3 per patch (re-centred frame) |
//! | 12·N | normals, f32 × 3 |
//! | 4·N | tris, u32 (`u32::MAX` = none) |
//! | 4·N | w, f32 |
//! | 4·N | stderr, f32 |
//! | 4·N | samples, u32 |
//! | 4·N | texel, u32 (lightmap layout only) |
//! | 8·N | keys, u64: each patch's sample key ([`crate::patch::patch_keys`]) |
//! | 8·N | rays, u64: [`crate::patch::ray_inputs`] of each patch |
//! | 8·T | tri_hash, u64: [`triangle_hash`] of each triangle of the scene |
//! | 36·T | tri_corners, f32 × 9: its corners (re-centred frame) |
//! | 12·N | bent, f32 × 3: bent normals (only when baked with `--bent-normals`) |
//! | 12·N | albedo, f32 × 3: W_r, W_g, W_b (only when baked with `--albedo`) |
//! | 8 | u64 FNV-1a 64 ([`crate::scene::fnv1a`]) of every byte before it |
//!
//! Reading checks, in order: size, magic, version, that the header's patch count accounts for
//! the file size exactly (before anything is allocated from it), the checksum, then the
//! layout's consistency. Each failure is an [`Error::Parse`] naming the file.
//!
//! The header's `params` is a [`CacheParams`] record; [`Cache::record`] builds a cache from
//! a [`Baked`] and [`Cache::baked`] turns one back, the only two conversions. The keys, ray
//! hashes and triangles are what an incremental update (`bake --update`) compares against.
//! The scene path is relative to the cache's folder when written by a bake
//! ([`relative_scene`]), so the folder and the scene can move together.
//!
//! The two optional arrays are there exactly when the header's `arrays` lists them
//! (`bent:f32x3`, `albedo:f32x3`): a cache without them has the bytes it always had, so version 2
//! still describes both.
//!
//! Version 1 (before patch keys) is refused with a clear error: its estimates were sampled by
//! patch index and cannot be reused. Version 2 is refused too: same layout, but its directions
//! differ from this build's in the last bits (see [`VERSION`]).
//!
//! May use: `error`, `scene`, `patch` and `model` (plain data), `output::write_atomic`.

use crate::baked::{BakeParams, Baked, Counters};
use crate::error::{Error, Result};
use crate::model::Estimate;
use crate::model::extras::Extra;
use crate::patch::{Layout, Patch};
use crate::scene::{Mesh, Targets, fnv1a};
use glam::Vec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;

/// What the header's `params` holds: the result-defining parameters and what the outputs
/// need to be written again (`relight`, `merge`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CacheParams {
    /// [`BakeParams::result_defining`].
    pub bake: BakeParams,
    /// Texels of padding of the lightmap outputs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dilate: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub overlapping_texels: Option<usize>,
    /// The shard this partial cache holds, if it is one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<ShardRecord>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uv_degenerate_triangles: Option<usize>,
    /// A generated lightmap UV set: how to make it again (absent for a file set, so such
    /// caches keep their bytes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uv: Option<crate::patch::UvInfo>,
    /// `--targets` / `--exclude` of the bake: which parts of the scene its patches lie on
    /// (the rest only occluded). Absent (older caches, and every bake without them): the
    /// whole scene received, as before.
    #[serde(default, skip_serializing_if = "Targets::is_all")]
    pub targets: Targets,
}

/// `params.shard` of a partial cache.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShardRecord {
    pub index: u32,
    pub count: u32,
    /// Positions `[start, end)` in the bake's tile order.
    pub range: [usize; 2],
}

/// First bytes of every cache file. The leading non-ASCII byte catches text-mode mangling.
pub const MAGIC: [u8; 8] = *b"\x89OBSCACH";
/// The format version this build writes and the newest it reads. Version 3 has version 2's
/// layout; its estimates come from directions whose concentric-map sine and cosine are our own
/// polynomial (`sampling::sin_cos_quarter_pi`) instead of the C library's, a last-bit change
/// of every direction, so a version 2 cache's estimates are not what this build would trace
/// (an update would mix the two). Version 4 has the same layout; in its bakes, vertices a UV
/// seam splits are one patch (normals without a file's own are summed per position, twins
/// share a triangle and a key, `patch::twins`), so a version 3 cache's seam vertices are not
/// what this build traces.
pub const VERSION: u32 = 4;

/// The per-patch array names of versions 2 to 4 in file order (texel only for a lightmap layout),
/// then the per-triangle ones, as listed in the header.
const ARRAYS: [&str; 7] = [
    "positions:f32x3",
    "normals:f32x3",
    "tris:u32",
    "w:f32",
    "stderr:f32",
    "samples:u32",
    "texel:u32",
];
const ARRAYS_TAIL: [&str; 4] = ["keys:u64", "rays:u64", "tri_hash:u64", "tri_corners:f32x9"];
/// The optional per-patch arrays after the per-triangle ones.
const ARRAY_BENT: &str = "bent:f32x3";
const ARRAY_ALBEDO: &str = "albedo:f32x3";

/// One object (source) of the scene, as the cache records it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObjectRecord {
    pub name: String,
    pub triangles: u64,
    /// [`crate::patch::mix`] of its triangles' hashes, in file order, hex.
    pub hash: String,
}

/// A triangle's identity for an update: its corners in file coordinates (f64 bits, in order).
pub fn triangle_hash(mesh: &Mesh, t: usize) -> u64 {
    crate::patch::mix(mesh.triangle(t).iter().flat_map(|&c| {
        let f = mesh.to_file(c);
        [f.x.to_bits(), f.y.to_bits(), f.z.to_bits()]
    }))
}

/// The objects of `mesh` with their triangle counts and hashes.
pub fn objects_of(mesh: &Mesh, tri_hash: &[u64]) -> Vec<ObjectRecord> {
    let mut words: Vec<Vec<u64>> = vec![Vec::new(); mesh.sources.len()];
    for (t, &h) in tri_hash.iter().enumerate() {
        if let Some(w) = mesh
            .tri_source
            .get(t)
            .and_then(|&s| words.get_mut(s as usize))
        {
            w.push(h);
        }
    }
    mesh.sources
        .iter()
        .zip(words)
        .map(|(name, w)| ObjectRecord {
            name: name.clone(),
            triangles: w.len() as u64,
            hash: format!("{:016x}", crate::patch::mix(w)),
        })
        .collect()
}

/// `scene` as a path relative to `dir` (the folder a cache is written to) when both resolve,
/// else `scene` as given, absolute if it can be.
pub fn relative_scene(scene: &Path, dir: &Path) -> String {
    let abs = |p: &Path| std::fs::canonicalize(p).ok();
    let (Some(s), Some(d)) = (abs(scene), abs(dir)) else {
        return scene.display().to_string();
    };
    let sc: Vec<_> = s.components().collect();
    let dc: Vec<_> = d.components().collect();
    let common = sc.iter().zip(&dc).take_while(|(a, b)| a == b).count();
    let mut rel = std::path::PathBuf::new();
    for _ in common..dc.len() {
        rel.push("..");
    }
    for c in &sc[common..] {
        rel.push(c);
    }
    rel.display().to_string()
}

/// A finished bake, by patch.
#[derive(Clone, Debug, PartialEq)]
pub struct Cache {
    /// The scene path as given to `bake`.
    pub scene_path: String,
    /// `mesh.file_hash` of the scene baked.
    pub scene_hash: u64,
    /// `mesh.shift`: file coordinates = positions + shift.
    pub shift: [f64; 3],
    /// The bake parameters, serialized by the caller.
    pub params: serde_json::Value,
    /// How patches map to outputs.
    pub layout: CacheLayout,
    /// Per patch, re-centred frame.
    pub positions: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    /// Per patch, the triangle it lies on, `u32::MAX` = none.
    pub tris: Vec<u32>,
    pub w: Vec<f32>,
    pub stderr: Vec<f32>,
    pub samples: Vec<u32>,
    /// Per patch, its sample key.
    pub keys: Vec<u64>,
    /// Per patch, [`crate::patch::ray_inputs`].
    pub rays: Vec<u64>,
    /// Per triangle of the scene, [`triangle_hash`] (empty in a shard's partial).
    pub tri_hash: Vec<u64>,
    /// Per triangle, its corners in the re-centred frame.
    pub tri_corners: Vec<[f32; 9]>,
    pub objects: Vec<ObjectRecord>,
    /// Per patch, the bent normal (empty when not baked).
    pub bent: Vec<[f32; 3]>,
    /// Per patch, W_r, W_g, W_b (empty when not baked).
    pub albedo: Vec<[f32; 3]>,
}

/// How the patches of a [`Cache`] map to outputs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CacheLayout {
    /// Patch i is mesh vertex i; `vertices` patches.
    Vertex { vertices: u32 },
    /// Patch i is texel `texel[i]` (row-major, row 0 at the top) of a `width × height`
    /// lightmap laid out in UV set `uv_set`.
    Lightmap {
        width: u32,
        height: u32,
        uv_set: u32,
        texel: Vec<u32>,
    },
}

#[derive(Serialize, Deserialize)]
struct Header {
    scene_path: String,
    /// Hex, so JSON readers with 53-bit numbers keep it exact.
    scene_hash: String,
    shift: [f64; 3],
    params: serde_json::Value,
    layout: LayoutHeader,
    patches: u64,
    triangles: u64,
    objects: Vec<ObjectRecord>,
    arrays: Vec<String>,
}

#[derive(Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
enum LayoutHeader {
    Vertex {
        vertices: u32,
    },
    Lightmap {
        width: u32,
        height: u32,
        uv_set: u32,
    },
}

/// Bytes before the header: magic, version, header length.
const PREFIX: usize = 16;
/// Bytes of the trailing checksum.
const CHECKSUM: usize = 8;

impl Cache {
    /// The cache record of `baked`, a bake of `mesh` (the receivers of `targets`), whose
    /// patches have the sample keys `keys` ([`crate::patch::patch_keys`] of them): the one
    /// place a cache is built. For a full bake `dilate` is the lightmap padding; a shard's part
    /// names its `shard` instead.
    pub fn record(
        mesh: &Mesh,
        baked: &Baked,
        keys: &[u64],
        targets: &Targets,
        dilate: Option<u32>,
        shard: Option<ShardRecord>,
    ) -> Cache {
        let p = &baked.patches;
        let est = &baked.estimates;
        let (lightmap_counts, layout) = match &baked.layout {
            Layout::Vertex { .. } => (
                None,
                CacheLayout::Vertex {
                    vertices: p.len() as u32,
                },
            ),
            Layout::Lightmap {
                width,
                height,
                uv_set,
                texel,
                overlapping_texels,
                uv_degenerate_triangles,
                uv,
            } => (
                Some((*overlapping_texels, *uv_degenerate_triangles, uv.clone())),
                CacheLayout::Lightmap {
                    width: *width,
                    height: *height,
                    uv_set: *uv_set as u32,
                    texel: texel.clone(),
                },
            ),
        };
        // Only a full bake's header records the lightmap's counts (as it always has).
        let counts = lightmap_counts.filter(|_| shard.is_none());
        let full = shard.is_none();
        let params = CacheParams {
            bake: baked.params.result_defining(),
            dilate: dilate.filter(|_| shard.is_none()),
            overlapping_texels: counts.as_ref().map(|c| c.0),
            shard,
            uv_degenerate_triangles: counts.as_ref().map(|c| c.1),
            uv: counts.map(|c| c.2).filter(|u| u.request.is_some()),
            targets: targets.clone(),
        };
        // Absolute here; a bake's writer makes it relative to its folder.
        let scene = std::fs::canonicalize(&mesh.path).unwrap_or_else(|_| mesh.path.clone());
        assert_eq!(keys.len(), p.len(), "one sample key per patch");
        let rays = p
            .par_iter()
            .zip(keys)
            .map(|(q, &k)| crate::patch::ray_inputs(mesh, q, k))
            .collect();
        let (tri_hash, tri_corners): (Vec<u64>, Vec<[f32; 9]>) = if full {
            (0..mesh.triangle_count())
                .map(|t| {
                    let [a, b, c] = mesh.triangle(t);
                    let mut k = [0f32; 9];
                    k[..3].copy_from_slice(&a.to_array());
                    k[3..6].copy_from_slice(&b.to_array());
                    k[6..].copy_from_slice(&c.to_array());
                    (triangle_hash(mesh, t), k)
                })
                .unzip()
        } else {
            (Vec::new(), Vec::new())
        };
        let objects = if full {
            objects_of(mesh, &tri_hash)
        } else {
            Vec::new()
        };
        Cache {
            scene_path: scene.display().to_string(),
            scene_hash: mesh.file_hash,
            shift: mesh.shift.to_array(),
            // Through a JSON value, so keys are sorted as they always were.
            params: serde_json::to_value(&params).unwrap_or_default(),
            layout,
            // On the pool: the cache is the write phase's longest writer, and these seven
            // copies (48 MB at 1024²) were a serial stretch of it.
            positions: p.par_iter().map(|q| q.position.to_array()).collect(),
            normals: p.par_iter().map(|q| q.normal.to_array()).collect(),
            tris: p.par_iter().map(|q| q.tri.unwrap_or(u32::MAX)).collect(),
            w: est.par_iter().map(|e| e.w as f32).collect(),
            stderr: est.par_iter().map(|e| e.stderr as f32).collect(),
            samples: est.par_iter().map(|e| e.samples).collect(),
            keys: keys.par_iter().copied().collect(),
            rays,
            tri_hash,
            tri_corners,
            objects,
            bent: baked.bent().unwrap_or_default(),
            albedo: baked.albedo().unwrap_or_default(),
        }
    }

    /// The typed `params` of the header; `path` names the file in the error.
    pub fn params(&self, path: &Path) -> Result<CacheParams> {
        serde_json::from_value(self.params.clone()).map_err(|e| {
            Error::parse(
                path,
                None,
                format!("cache has no readable bake parameters: {e}"),
            )
        })
    }

    /// The bake this cache holds (counters: the patch count only), and its typed params.
    /// Vertex normals are the patches' (patch i is vertex i). f32 values are exact: every
    /// output stores w and its error as f32.
    pub fn baked(&self, path: &Path) -> Result<(Baked, CacheParams)> {
        let params = self.params(path)?;
        let patches: Vec<Patch> = (0..self.patches())
            .map(|i| Patch {
                position: Vec3::from_array(self.positions[i]),
                normal: Vec3::from_array(self.normals[i]),
                tri: (self.tris[i] != u32::MAX).then_some(self.tris[i]),
            })
            .collect();
        let layout = match &self.layout {
            CacheLayout::Vertex { .. } => Layout::Vertex {
                normals: patches.iter().map(|p| p.normal).collect(),
            },
            CacheLayout::Lightmap {
                width,
                height,
                uv_set,
                texel,
            } => Layout::Lightmap {
                width: *width,
                height: *height,
                uv_set: *uv_set as usize,
                texel: texel.clone(),
                overlapping_texels: params.overlapping_texels.unwrap_or(0),
                uv_degenerate_triangles: params.uv_degenerate_triangles.unwrap_or(0),
                uv: params.uv.clone().unwrap_or_default(),
            },
        };
        let estimates = (0..self.patches())
            .map(|i| Estimate {
                w: f64::from(self.w[i]),
                stderr: f64::from(self.stderr[i]),
                samples: self.samples[i],
            })
            .collect();
        let baked = Baked {
            layout,
            patches,
            estimates,
            params: params.bake.clone(),
            stats: Counters {
                patches: self.patches() as u64,
                ..Counters::default()
            },
            extras: (!self.bent.is_empty() || !self.albedo.is_empty()).then(|| {
                (0..self.patches())
                    .map(|i| Extra {
                        bent: self.bent.get(i).copied().unwrap_or_default(),
                        albedo: self.albedo.get(i).copied().unwrap_or_default(),
                    })
                    .collect()
            }),
        };
        Ok((baked, params))
    }

    /// Number of patches (the length every per-patch array must have).
    pub fn patches(&self) -> usize {
        self.w.len()
    }

    /// Check that every per-patch array has the same length and the layout agrees with it.
    fn check(&self) -> std::result::Result<(), String> {
        let n = self.patches();
        for (name, len) in [("bent", self.bent.len()), ("albedo", self.albedo.len())] {
            if len != 0 && len != n {
                return Err(format!("{name} has {len} entries but w has {n}"));
            }
        }
        for (name, len) in [
            ("positions", self.positions.len()),
            ("normals", self.normals.len()),
            ("tris", self.tris.len()),
            ("stderr", self.stderr.len()),
            ("samples", self.samples.len()),
            ("keys", self.keys.len()),
            ("rays", self.rays.len()),
        ] {
            if len != n {
                return Err(format!("{name} has {len} entries but w has {n}"));
            }
        }
        if self.tri_corners.len() != self.tri_hash.len() {
            return Err(format!(
                "tri_corners has {} entries but tri_hash has {}",
                self.tri_corners.len(),
                self.tri_hash.len()
            ));
        }
        check_layout(&self.layout, n)
    }
}

fn check_layout(layout: &CacheLayout, n: usize) -> std::result::Result<(), String> {
    match layout {
        CacheLayout::Vertex { vertices } => {
            if *vertices as usize != n {
                return Err(format!(
                    "vertex layout of {vertices} vertices but {n} patches"
                ));
            }
        }
        CacheLayout::Lightmap {
            width,
            height,
            texel,
            ..
        } => {
            if texel.len() != n {
                return Err(format!(
                    "lightmap layout has {} texel indices but {n} patches",
                    texel.len()
                ));
            }
            let texels = u64::from(*width) * u64::from(*height);
            if let Some((i, t)) = texel
                .iter()
                .enumerate()
                .find(|&(_, &t)| u64::from(t) >= texels)
            {
                return Err(format!(
                    "patch {i} maps to texel {t}, outside the {width}x{height} lightmap"
                ));
            }
        }
    }
    Ok(())
}

/// Write `cache` to `path` atomically. The checksum is computed while the bytes before it go
/// to the file: the serial FNV-1a over a 1M-texel lightmap's 58 MB takes about 70 ms, the
/// cache's share of the time that writer alone keeps the bake waiting.
pub fn write(path: &Path, cache: &Cache) -> Result<()> {
    let body = encode_body(cache).map_err(|m| refused(path, m))?;
    super::write_atomic_with(path, |f| {
        let (sum, written) = rayon::join(|| fnv1a(&body), || f.write_all(&body));
        written?;
        f.write_all(&sum.to_le_bytes())
    })
}

/// [`encode`] for the file `path`: a cache whose arrays do not fit together is refused
/// ([`Error::InvalidArgument`]) rather than written unreadable.
pub fn encode_for(path: &Path, cache: &Cache) -> Result<Vec<u8>> {
    encode(cache).map_err(|m| refused(path, m))
}

/// The error of a cache for `path` that could not be encoded (`m` says why).
fn refused(path: &Path, m: String) -> Error {
    Error::InvalidArgument(format!("{}: {m}", path.display()))
}

/// The bytes [`write()`] writes.
pub fn encode(cache: &Cache) -> std::result::Result<Vec<u8>, String> {
    let mut b = encode_body(cache)?;
    let sum = fnv1a(&b);
    b.extend_from_slice(&sum.to_le_bytes());
    Ok(b)
}

/// Every byte of the file before its checksum.
fn encode_body(cache: &Cache) -> std::result::Result<Vec<u8>, String> {
    cache.check()?;
    let n = cache.patches();
    let lightmap = matches!(cache.layout, CacheLayout::Lightmap { .. });
    let header = Header {
        scene_path: cache.scene_path.clone(),
        scene_hash: format!("{:016x}", cache.scene_hash),
        shift: cache.shift,
        params: cache.params.clone(),
        layout: match &cache.layout {
            CacheLayout::Vertex { vertices } => LayoutHeader::Vertex {
                vertices: *vertices,
            },
            CacheLayout::Lightmap {
                width,
                height,
                uv_set,
                ..
            } => LayoutHeader::Lightmap {
                width: *width,
                height: *height,
                uv_set: *uv_set,
            },
        },
        patches: n as u64,
        triangles: cache.tri_hash.len() as u64,
        objects: cache.objects.clone(),
        arrays: array_names(lightmap, !cache.bent.is_empty(), !cache.albedo.is_empty()),
    };
    let json = serde_json::to_vec(&header)
        .map_err(|e| format!("could not serialize the cache header: {e}"))?;
    let json_len =
        u32::try_from(json.len()).map_err(|_| "cache header exceeds 4 GiB".to_string())?;
    let arrays = n * per_patch(lightmap)
        + (cache.bent.len() + cache.albedo.len()) * 12
        + cache.tri_hash.len() * PER_TRIANGLE;
    let start = (PREFIX + json.len()).next_multiple_of(8);
    // Zeroed by the allocator (fresh pages, no serial memset over the 58 MB of a 1M-texel
    // lightmap), with room for the checksum [`encode`] appends.
    let mut b = vec![0u8; start + arrays + CHECKSUM];
    b.truncate(start + arrays);
    b[..8].copy_from_slice(&MAGIC);
    b[8..12].copy_from_slice(&VERSION.to_le_bytes());
    b[12..16].copy_from_slice(&json_len.to_le_bytes());
    b[PREFIX..PREFIX + json.len()].copy_from_slice(&json);
    // The arrays are filled in parallel, each in turn at its place (`check` has tied every
    // array's length to N or T, so together they fill `arrays`).
    let mut rest = &mut b[start..];
    let texel: &[u32] = match &cache.layout {
        CacheLayout::Lightmap { texel, .. } => texel,
        CacheLayout::Vertex { .. } => &[],
    };
    put(&mut rest, cache.positions.as_flattened(), f32::to_le_bytes);
    put(&mut rest, cache.normals.as_flattened(), f32::to_le_bytes);
    put(&mut rest, &cache.tris, u32::to_le_bytes);
    put(&mut rest, &cache.w, f32::to_le_bytes);
    put(&mut rest, &cache.stderr, f32::to_le_bytes);
    put(&mut rest, &cache.samples, u32::to_le_bytes);
    put(&mut rest, texel, u32::to_le_bytes);
    put(&mut rest, &cache.keys, u64::to_le_bytes);
    put(&mut rest, &cache.rays, u64::to_le_bytes);
    put(&mut rest, &cache.tri_hash, u64::to_le_bytes);
    put(
        &mut rest,
        cache.tri_corners.as_flattened(),
        f32::to_le_bytes,
    );
    put(&mut rest, cache.bent.as_flattened(), f32::to_le_bytes);
    put(&mut rest, cache.albedo.as_flattened(), f32::to_le_bytes);
    debug_assert!(rest.is_empty(), "the arrays fill their bytes");
    Ok(b)
}

/// `vals` as little-endian bytes (`W` each) into the front of `rest`, in parallel chunks;
/// `rest` moves past them.
fn put<T: Copy + Sync, const W: usize>(rest: &mut &mut [u8], vals: &[T], le: fn(T) -> [u8; W]) {
    const CHUNK: usize = 1 << 14;
    let (out, tail) = std::mem::take(rest).split_at_mut(W * vals.len());
    *rest = tail;
    out.par_chunks_mut(CHUNK * W)
        .zip(vals.par_chunks(CHUNK))
        .for_each(|(o, v)| {
            for (d, &x) in o.chunks_exact_mut(W).zip(v) {
                d.copy_from_slice(&le(x));
            }
        });
}

/// Bytes per patch in the arrays.
fn per_patch(lightmap: bool) -> usize {
    12 + 12 + 4 + 4 + 4 + 4 + if lightmap { 4 } else { 0 } + 8 + 8
}

/// Bytes per triangle in the arrays.
const PER_TRIANGLE: usize = 8 + 36;

/// The header's `arrays` for a layout, with or without the optional bent and albedo arrays.
fn array_names(lightmap: bool, bent: bool, albedo: bool) -> Vec<String> {
    ARRAYS[..if lightmap { 7 } else { 6 }]
        .iter()
        .chain(&ARRAYS_TAIL)
        .chain(bent.then_some(&ARRAY_BENT))
        .chain(albedo.then_some(&ARRAY_ALBEDO))
        .map(|s| s.to_string())
        .collect()
}

/// Which optional arrays a header's `arrays` lists.
fn optional_arrays(arrays: &[String]) -> (bool, bool) {
    let has = |name: &str| arrays.iter().any(|a| a == name);
    (has(ARRAY_BENT), has(ARRAY_ALBEDO))
}

/// Read a cache written by [`write()`].
pub fn read(path: &Path) -> Result<Cache> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    decode(&bytes).map_err(|m| Error::parse(path, None, m))
}

/// Parse cache bytes; the error is a message for [`Error::Parse`].
pub fn decode(bytes: &[u8]) -> std::result::Result<Cache, String> {
    let len = bytes.len();
    if len < PREFIX + CHECKSUM {
        if len >= MAGIC.len() && bytes[..MAGIC.len()] != MAGIC {
            return Err("not an obscurance cache (wrong magic bytes)".into());
        }
        return Err(format!(
            "truncated cache: {len} bytes, a cache has at least {}",
            PREFIX + CHECKSUM
        ));
    }
    if bytes[..8] != MAGIC {
        return Err("not an obscurance cache (wrong magic bytes)".into());
    }
    let version = u32_at(bytes, 8);
    if version != VERSION {
        let why = match version {
            1 => " (it predates patch keys: its samples were keyed by patch index)",
            2 => " (its directions came from the C library's sine and cosine: re-bake)",
            3 => {
                " (its UV-seam twin vertices were traced apart, with normals per split vertex: re-bake)"
            }
            _ => "",
        };
        return Err(format!(
            "cache format version {version} is not supported{why}: this build reads version {VERSION} \
             only (re-bake, or use the obscurance that wrote it)"
        ));
    }
    let header_len = u32_at(bytes, 12) as usize;
    if header_len > len - PREFIX - CHECKSUM {
        return Err(format!(
            "truncated or corrupt cache: header length {header_len} exceeds the file ({len} bytes)"
        ));
    }
    let header: std::result::Result<Header, String> =
        serde_json::from_slice(&bytes[PREFIX..PREFIX + header_len])
            .map_err(|e| format!("bad cache header: {e}"));
    let arrays_at = (PREFIX + header_len).next_multiple_of(8);
    if let Ok(h) = &header {
        let lightmap = matches!(h.layout, LayoutHeader::Lightmap { .. });
        let (bent, albedo) = optional_arrays(&h.arrays);
        let extra = 12 * (usize::from(bent) + usize::from(albedo));
        // u128: a corrupt patch count cannot overflow, and nothing is allocated from it.
        let expected = arrays_at as u128
            + u128::from(h.patches) * (per_patch(lightmap) + extra) as u128
            + u128::from(h.triangles) * PER_TRIANGLE as u128
            + CHECKSUM as u128;
        if expected != len as u128 {
            return Err(format!(
                "truncated or corrupt cache: the header describes {} patches and {} triangles ({expected} bytes) but the file has {len} bytes",
                h.patches, h.triangles
            ));
        }
    }
    let stored = u64::from(u32_at(bytes, len - 8)) | (u64::from(u32_at(bytes, len - 4)) << 32);
    let actual = fnv1a(&bytes[..len - CHECKSUM]);
    if stored != actual {
        return Err(format!(
            "corrupt cache: checksum mismatch (stored {stored:016x}, computed {actual:016x})"
        ));
    }
    let h = header?;
    let lightmap = matches!(h.layout, LayoutHeader::Lightmap { .. });
    let (has_bent, has_albedo) = optional_arrays(&h.arrays);
    let want = array_names(lightmap, has_bent, has_albedo);
    if h.arrays != want {
        return Err(format!(
            "cache header lists arrays {:?}, version {version} has {:?}",
            h.arrays, want
        ));
    }
    let scene_hash = u64::from_str_radix(&h.scene_hash, 16)
        .map_err(|_| format!("bad scene_hash '{}' in the cache header", h.scene_hash))?;
    // The length check above makes every read below in range.
    let n = h.patches as usize;
    let mut at = arrays_at;
    let nt = h.triangles as usize;
    let mut take_n = |count: usize, bytes_each: usize| {
        let s = &bytes[at..at + count * bytes_each];
        at += count * bytes_each;
        s
    };
    let vec3 = |s: &[u8]| -> Vec<[f32; 3]> {
        s.chunks_exact(12)
            .map(|c| [f32_at(c, 0), f32_at(c, 4), f32_at(c, 8)])
            .collect()
    };
    let f32s = |s: &[u8]| -> Vec<f32> { s.chunks_exact(4).map(|c| f32_at(c, 0)).collect() };
    let u32s = |s: &[u8]| -> Vec<u32> { s.chunks_exact(4).map(|c| u32_at(c, 0)).collect() };
    let positions = vec3(take_n(n, 12));
    let normals = vec3(take_n(n, 12));
    let tris = u32s(take_n(n, 4));
    let w = f32s(take_n(n, 4));
    let stderr = f32s(take_n(n, 4));
    let samples = u32s(take_n(n, 4));
    let layout = match h.layout {
        LayoutHeader::Vertex { vertices } => CacheLayout::Vertex { vertices },
        LayoutHeader::Lightmap {
            width,
            height,
            uv_set,
        } => CacheLayout::Lightmap {
            width,
            height,
            uv_set,
            texel: u32s(take_n(n, 4)),
        },
    };
    let u64s = |s: &[u8]| -> Vec<u64> {
        s.chunks_exact(8)
            .map(|c| u64::from(u32_at(c, 0)) | (u64::from(u32_at(c, 4)) << 32))
            .collect()
    };
    let keys = u64s(take_n(n, 8));
    let rays = u64s(take_n(n, 8));
    let tri_hash = u64s(take_n(nt, 8));
    let tri_corners = take_n(nt, 36)
        .chunks_exact(36)
        .map(|c| std::array::from_fn(|k| f32_at(c, 4 * k)))
        .collect();
    let bent = vec3(take_n(if has_bent { n } else { 0 }, 12));
    let albedo = vec3(take_n(if has_albedo { n } else { 0 }, 12));
    let cache = Cache {
        scene_path: h.scene_path,
        scene_hash,
        shift: h.shift,
        params: h.params,
        layout,
        positions,
        normals,
        tris,
        w,
        stderr,
        samples,
        keys,
        rays,
        tri_hash,
        tri_corners,
        objects: h.objects,
        bent,
        albedo,
    };
    cache
        .check()
        .map_err(|m| format!("inconsistent cache: {m}"))?;
    Ok(cache)
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn f32_at(b: &[u8], at: usize) -> f32 {
    f32::from_bits(u32_at(b, at))
}
