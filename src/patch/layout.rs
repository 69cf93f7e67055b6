//! The patch layout: what a scene is baked into ([`Target`]), how its patches map to the
//! outputs ([`Layout`]), and [`prepare`], which turns a mesh into both.

use super::{Patch, default_uv_set, texel_patches, vertex_normals, vertex_patches};
use crate::error::Result;
use crate::scene::Mesh;
use glam::Vec3;
use serde::{Deserialize, Serialize};

/// `--lightmap` default resolution (square), when a scene with UVs is baked without one.
pub const DEFAULT_LIGHTMAP_RESOLUTION: u32 = 512;

/// What to bake the scene into.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
// Tagged by `target`, so a shard manifest's `outputs` reads `"target": "lightmap",
// "resolution": 512` as it always has.
#[serde(tag = "target", rename_all = "lowercase")]
pub enum Target {
    /// A lightmap when the scene has UVs, else per-vertex values.
    #[default]
    Auto,
    /// A square lightmap of this many texels per side.
    Lightmap { resolution: u32 },
    /// One value per vertex.
    Vertex,
}

/// How patches map to the outputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Layout {
    Vertex {
        /// The normal of each vertex (from the file, or area-weighted).
        normals: Vec<Vec3>,
    },
    Lightmap {
        width: u32,
        height: u32,
        uv_set: usize,
        /// Texel index of each patch.
        texel: Vec<u32>,
        overlapping_texels: usize,
        uv_degenerate_triangles: usize,
    },
}

impl Layout {
    /// `lightmap` or `vertex`, as report.json names the mode.
    pub fn mode(&self) -> &'static str {
        match self {
            Layout::Lightmap { .. } => "lightmap",
            Layout::Vertex { .. } => "vertex",
        }
    }

    /// The layout of patches `ids` of this one, in that order.
    pub fn select(&self, ids: &[u32]) -> Layout {
        match self {
            Layout::Vertex { normals } => Layout::Vertex {
                normals: ids.iter().map(|&i| normals[i as usize]).collect(),
            },
            Layout::Lightmap {
                width,
                height,
                uv_set,
                texel,
                overlapping_texels,
                uv_degenerate_triangles,
            } => Layout::Lightmap {
                width: *width,
                height: *height,
                uv_set: *uv_set,
                texel: ids.iter().map(|&i| texel[i as usize]).collect(),
                overlapping_texels: *overlapping_texels,
                uv_degenerate_triangles: *uv_degenerate_triangles,
            },
        }
    }
}

/// A scene turned into patches, ready to trace.
#[derive(Clone, Debug, PartialEq)]
pub struct Prepared {
    pub layout: Layout,
    pub patches: Vec<Patch>,
}

/// Turn `mesh` into patches for `target`.
pub fn prepare(mesh: &Mesh, target: Target, uv_set: Option<usize>) -> Result<Prepared> {
    let target = match target {
        Target::Auto if !mesh.uv_sets.is_empty() => Target::Lightmap {
            resolution: DEFAULT_LIGHTMAP_RESOLUTION,
        },
        Target::Auto => Target::Vertex,
        t => t,
    };
    match target {
        Target::Lightmap { resolution } => {
            let set = match uv_set {
                Some(s) => s,
                None => default_uv_set(mesh).unwrap_or(0),
            };
            let tp = texel_patches(mesh, set, resolution, resolution)?;
            Ok(Prepared {
                layout: Layout::Lightmap {
                    width: tp.width,
                    height: tp.height,
                    uv_set: tp.uv_set,
                    texel: tp.texel,
                    overlapping_texels: tp.overlapping_texels,
                    uv_degenerate_triangles: tp.uv_degenerate_triangles,
                },
                patches: tp.patches,
            })
        }
        _ => {
            let normals = vertex_normals(mesh);
            let patches = vertex_patches(mesh, &normals);
            Ok(Prepared {
                layout: Layout::Vertex { normals },
                patches,
            })
        }
    }
}
