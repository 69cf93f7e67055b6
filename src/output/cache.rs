//! The obscurance cache: everything `relight` and cluster merges need to reuse a bake without
//! tracing again, in one binary, versioned, checksummed file.
//!
//! Format (version 1), all integers little-endian:
//!
//! | bytes | content |
//! | --- | --- |
//! | 8 | magic [`MAGIC`] |
//! | 4 | u32 format version ([`VERSION`]) |
//! | 4 | u32 length H of the JSON header |
//! | H | UTF-8 JSON header: scene path and hash, shift, bake parameters, layout, patch count N, array names |
//! | 0–7 | zero padding, so the arrays start at a multiple of 8 from the file start |
//! | 12·N | positions, f32 × 3 per patch (re-centred frame) |
//! | 12·N | normals, f32 × 3 |
//! | 4·N | tris, u32 (`u32::MAX` = none) |
//! | 4·N | w, f32 |
//! | 4·N | stderr, f32 |
//! | 4·N | samples, u32 |
//! | 4·N | texel, u32 (lightmap layout only) |
//! | 8 | u64 FNV-1a 64 ([`crate::scene::fnv1a`]) of every byte before it |
//!
//! Reading checks, in order: size, magic, version, that the header's patch count accounts for
//! the file size exactly (before anything is allocated from it), the checksum, then the
//! layout's consistency. Each failure is an [`Error::Parse`] naming the file.
//!
//! The header's `params` is a [`CacheParams`] record; [`Cache::record`] builds a cache from
//! a [`Baked`] and [`Cache::baked`] turns one back, the only two conversions.
//!
//! May use: `error`, `scene`, `patch` and `model` (plain data), `output::write_atomic`.

use crate::baked::{BakeParams, Baked, Counters};
use crate::error::{Error, Result};
use crate::model::Estimate;
use crate::patch::{Layout, Patch};
use crate::scene::{Mesh, fnv1a};
use glam::Vec3;
use serde::{Deserialize, Serialize};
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
/// The format version this build writes and the newest it reads.
pub const VERSION: u32 = 1;

/// The array names of version 1, in file order, as listed in the header.
const ARRAYS: [&str; 7] = [
    "positions:f32x3",
    "normals:f32x3",
    "tris:u32",
    "w:f32",
    "stderr:f32",
    "samples:u32",
    "texel:u32",
];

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
    /// The cache record of `baked`, a bake of `mesh`: the one place a cache is built. For a
    /// full bake `dilate` is the lightmap padding; a shard's part names its `shard` instead.
    pub fn record(
        mesh: &Mesh,
        baked: &Baked,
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
        let params = CacheParams {
            bake: baked.params.result_defining(),
            dilate: dilate.filter(|_| shard.is_none()),
            overlapping_texels: counts.as_ref().map(|c| c.0),
            shard,
            uv_degenerate_triangles: counts.as_ref().map(|c| c.1),
            uv: counts.map(|c| c.2).filter(|u| u.request.is_some()),
        };
        // Absolute, so `relight` finds the scene from any working directory.
        let scene = std::fs::canonicalize(&mesh.path).unwrap_or_else(|_| mesh.path.clone());
        Cache {
            scene_path: scene.display().to_string(),
            scene_hash: mesh.file_hash,
            shift: mesh.shift.to_array(),
            // Through a JSON value, so keys are sorted as they always were.
            params: serde_json::to_value(&params).unwrap_or_default(),
            layout,
            positions: p.iter().map(|q| q.position.to_array()).collect(),
            normals: p.iter().map(|q| q.normal.to_array()).collect(),
            tris: p.iter().map(|q| q.tri.unwrap_or(u32::MAX)).collect(),
            w: est.iter().map(|e| e.w as f32).collect(),
            stderr: est.iter().map(|e| e.stderr as f32).collect(),
            samples: est.iter().map(|e| e.samples).collect(),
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
        for (name, len) in [
            ("positions", self.positions.len()),
            ("normals", self.normals.len()),
            ("tris", self.tris.len()),
            ("stderr", self.stderr.len()),
            ("samples", self.samples.len()),
        ] {
            if len != n {
                return Err(format!("{name} has {len} entries but w has {n}"));
            }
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

/// Write `cache` to `path` atomically.
pub fn write(path: &Path, cache: &Cache) -> Result<()> {
    let bytes = encode_for(path, cache)?;
    super::write_atomic(path, &bytes)
}

/// [`encode`] for the file `path`: a cache whose arrays do not fit together is refused
/// ([`Error::InvalidArgument`]) rather than written unreadable.
pub fn encode_for(path: &Path, cache: &Cache) -> Result<Vec<u8>> {
    encode(cache).map_err(|m| Error::InvalidArgument(format!("{}: {m}", path.display())))
}

/// The bytes [`write()`] writes.
pub fn encode(cache: &Cache) -> std::result::Result<Vec<u8>, String> {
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
        arrays: ARRAYS[..if lightmap { 7 } else { 6 }]
            .iter()
            .map(|s| s.to_string())
            .collect(),
    };
    let json = serde_json::to_vec(&header)
        .map_err(|e| format!("could not serialize the cache header: {e}"))?;
    let json_len =
        u32::try_from(json.len()).map_err(|_| "cache header exceeds 4 GiB".to_string())?;
    let mut b = Vec::with_capacity(PREFIX + json.len() + 8 + n * per_patch(lightmap) + CHECKSUM);
    b.extend_from_slice(&MAGIC);
    b.extend_from_slice(&VERSION.to_le_bytes());
    b.extend_from_slice(&json_len.to_le_bytes());
    b.extend_from_slice(&json);
    b.resize(b.len().next_multiple_of(8), 0);
    for v in cache.positions.iter().chain(&cache.normals).flatten() {
        b.extend_from_slice(&v.to_le_bytes());
    }
    for v in &cache.tris {
        b.extend_from_slice(&v.to_le_bytes());
    }
    for v in cache.w.iter().chain(&cache.stderr) {
        b.extend_from_slice(&v.to_le_bytes());
    }
    for v in &cache.samples {
        b.extend_from_slice(&v.to_le_bytes());
    }
    if let CacheLayout::Lightmap { texel, .. } = &cache.layout {
        for v in texel {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
    let sum = fnv1a(&b);
    b.extend_from_slice(&sum.to_le_bytes());
    Ok(b)
}

/// Bytes per patch in the arrays.
fn per_patch(lightmap: bool) -> usize {
    12 + 12 + 4 + 4 + 4 + 4 + if lightmap { 4 } else { 0 }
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
    if version == 0 || version > VERSION {
        return Err(format!(
            "cache format version {version} is not supported: this build reads versions 1 to {VERSION} \
             (re-bake, or use the obscurance that wrote it)"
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
        // u128: a corrupt patch count cannot overflow, and nothing is allocated from it.
        let expected = arrays_at as u128
            + u128::from(h.patches) * per_patch(lightmap) as u128
            + CHECKSUM as u128;
        if expected != len as u128 {
            return Err(format!(
                "truncated or corrupt cache: the header describes {} patches ({expected} bytes) but the file has {len} bytes",
                h.patches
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
    let want: Vec<&str> = ARRAYS[..if lightmap { 7 } else { 6 }].to_vec();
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
    let mut take = |bytes_each: usize| {
        let s = &bytes[at..at + n * bytes_each];
        at += n * bytes_each;
        s
    };
    let vec3 = |s: &[u8]| -> Vec<[f32; 3]> {
        s.chunks_exact(12)
            .map(|c| [f32_at(c, 0), f32_at(c, 4), f32_at(c, 8)])
            .collect()
    };
    let f32s = |s: &[u8]| -> Vec<f32> { s.chunks_exact(4).map(|c| f32_at(c, 0)).collect() };
    let u32s = |s: &[u8]| -> Vec<u32> { s.chunks_exact(4).map(|c| u32_at(c, 0)).collect() };
    let positions = vec3(take(12));
    let normals = vec3(take(12));
    let tris = u32s(take(4));
    let w = f32s(take(4));
    let stderr = f32s(take(4));
    let samples = u32s(take(4));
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
            texel: u32s(take(4)),
        },
    };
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
