//! The patch layout: what a scene is baked into ([`Target`]), how its patches map to the
//! outputs ([`Layout`]), and [`prepare`], which turns a mesh into both.

use super::atlas::{
    self, AtlasInfo, Density as AtlasDensity, Generated, Unusable, out_of_range_triangles,
};
use super::{Patch, TexelPatches, default_uv_set, texel_patches, vertex_normals, vertex_patches};
use crate::error::{Error, Result};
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

/// Rings of padding the lightmap writers' dilation adds around every chart by default: enough
/// that bilinear filtering (which reads one texel beyond the sample point) and the first mip
/// level stay inside baked or padded data at a chart's border. Generated charts leave room for
/// it (dilation + 1).
pub const DEFAULT_DILATE: u32 = 2;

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
        /// Where the UV set came from (older manifests: a file set).
        #[serde(default)]
        uv: UvInfo,
    },
}

/// Where a lightmap's UV set came from, for the report and to make a generated one again.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UvInfo {
    /// `file` or `generated` (empty: an older record, a file set).
    pub source: String,
    /// Pages of a generated set, stacked in v (one for a file set).
    pub pages: u32,
    /// Charts of a generated set.
    pub charts: Option<u32>,
    /// Scene units per texel (for a file set the mean, from areas).
    pub texel_size: f64,
    /// Triangles of the file set with a corner outside 0–1.
    pub out_of_range_triangles: usize,
    /// Why a set was generated although the file had one.
    pub why: Option<String>,
    /// How a generated set was asked for: page size, padding, texel size (to make it again).
    pub request: Option<(u32, u32, Option<f64>)>,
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
                uv,
            } => Layout::Lightmap {
                width: *width,
                height: *height,
                uv_set: *uv_set,
                texel: ids.iter().map(|&i| texel[i as usize]).collect(),
                overlapping_texels: *overlapping_texels,
                uv_degenerate_triangles: *uv_degenerate_triangles,
                uv: uv.clone(),
            },
        }
    }
}

/// A scene turned into patches, ready to trace.
#[derive(Clone, Debug, PartialEq)]
pub struct Prepared {
    pub layout: Layout,
    pub patches: Vec<Patch>,
    /// The mesh with generated UVs (vertices split at chart seams; same triangles in the same
    /// order, so a tracer built on the loaded mesh serves it), when the lightmap uses them.
    pub atlas: Option<std::sync::Arc<Generated>>,
}

/// How a lightmap's UV set is chosen.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UvRequest {
    /// `--uv-set N`: this file set, whatever it holds.
    pub uv_set: Option<usize>,
    /// `--uv-set generate`: generated even when the file has a usable set.
    pub generate: bool,
    /// Scene units per texel of a generated set; `None`: the density that fills the page.
    pub texel_size: Option<f64>,
    /// Empty texels around generated charts (the dilation plus one).
    pub padding: u32,
}

/// Turn `mesh` into patches for `target`, file UV sets chosen as [`prepare_with`] does.
pub fn prepare(mesh: &Mesh, target: Target, uv_set: Option<usize>) -> Result<Prepared> {
    let padding = DEFAULT_DILATE + 1;
    prepare_with(
        mesh,
        target,
        &UvRequest {
            uv_set,
            padding,
            ..UvRequest::default()
        },
    )
}

/// Turn `mesh` into patches for `target`. [`Target::Auto`] bakes a lightmap, through generated
/// UVs when the file has no usable set, except for a PLY without UVs (a scan: its vertices are
/// dense enough for per-vertex values). A lightmap uses the file's set when it is usable (not
/// all degenerate, inside 0–1, no overlap) or forced by `--uv-set N`, else a generated one.
pub fn prepare_with(mesh: &Mesh, target: Target, uv: &UvRequest) -> Result<Prepared> {
    let scan = mesh.uv_sets.is_empty()
        && mesh
            .path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("ply"));
    let target = match target {
        Target::Auto if scan => Target::Vertex,
        Target::Auto => Target::Lightmap {
            resolution: DEFAULT_LIGHTMAP_RESOLUTION,
        },
        t => t,
    };
    let Target::Lightmap { resolution } = target else {
        let normals = vertex_normals(mesh);
        let patches = vertex_patches(mesh, &normals);
        return Ok(Prepared {
            layout: Layout::Vertex { normals },
            patches,
            atlas: None,
        });
    };
    let file_set = match uv.uv_set {
        Some(s) => Some(s),
        None if uv.generate => None,
        None => default_uv_set(mesh),
    };
    let mut why = None;
    if let Some(set) = file_set {
        let tp = texel_patches(mesh, set, resolution, resolution)?;
        let out_of_range = out_of_range_triangles(mesh, set);
        let unusable = if tp.uv_degenerate_triangles == mesh.triangle_count() {
            Some(Unusable::AllDegenerate)
        } else if out_of_range > 0 {
            Some(Unusable::OutOfRange)
        } else if tp.overlapping_texels > 0 {
            Some(Unusable::Overlapping)
        } else {
            None
        };
        match unusable {
            Some(u) if uv.uv_set.is_none() => {
                why = Some(format!(
                    "UV set {set} is not usable as a lightmap: {}",
                    u.describe()
                ));
            }
            _ => {
                if tp.patches.is_empty() {
                    return Err(Error::InvalidArgument(format!(
                        "{}: the lightmap in UV set {set} covers no texel (every triangle is degenerate or outside 0–1 in it); use --uv-set generate",
                        mesh.path.display()
                    )));
                }
                let info = UvInfo {
                    source: "file".into(),
                    pages: 1,
                    charts: None,
                    texel_size: mean_texel_size(mesh, set, resolution, resolution),
                    out_of_range_triangles: out_of_range,
                    why: None,
                    request: None,
                };
                return Ok(lightmap_prepared(tp, info, None));
            }
        }
    }
    let request = (resolution, uv.padding, uv.texel_size);
    let g = generate(mesh, request)?;
    let (w, h) = (g.info.width, g.info.height * g.info.pages);
    let tp = texel_patches(&g.mesh, g.uv_set, w, h)?;
    if tp.patches.is_empty() {
        return Err(Error::InvalidArgument(format!(
            "{}: the generated lightmap covers no texel",
            mesh.path.display()
        )));
    }
    let info = generated_info(&g.info, why, request);
    Ok(lightmap_prepared(tp, info, Some(std::sync::Arc::new(g))))
}

fn generate(
    mesh: &Mesh,
    (page, padding, texel_size): (u32, u32, Option<f64>),
) -> Result<Generated> {
    let density = match texel_size {
        Some(texel_size) => AtlasDensity::TexelSize { texel_size, page },
        None => AtlasDensity::FillPage { page },
    };
    atlas::generate(mesh, density, padding)
}

fn generated_info(a: &AtlasInfo, why: Option<String>, request: (u32, u32, Option<f64>)) -> UvInfo {
    UvInfo {
        source: "generated".into(),
        pages: a.pages,
        charts: Some(a.charts),
        texel_size: a.texel_size,
        out_of_range_triangles: 0,
        why,
        request: Some(request),
    }
}

/// The mesh a `layout` was baked on: for a generated UV set, `mesh` with the same atlas made
/// again (deterministic), as `relight` and `merge` need it; `None` when the loaded mesh is it.
pub fn regenerate_atlas(mesh: &Mesh, layout: &Layout) -> Result<Option<Mesh>> {
    match layout {
        Layout::Lightmap {
            uv: UvInfo {
                request: Some(r), ..
            },
            ..
        } => Ok(Some(generate(mesh, *r)?.mesh)),
        _ => Ok(None),
    }
}

/// Scene units per texel of UV set `set` on a `w × h` map: √(surface area / texel area).
fn mean_texel_size(mesh: &Mesh, set: usize, w: u32, h: u32) -> f64 {
    let uvs = &mesh.uv_sets[set];
    let (mut a3, mut a2) = (0.0f64, 0.0f64);
    for (t, tri) in mesh.indices().iter().enumerate() {
        let [p0, p1, p2] = mesh.triangle(t).map(|p| p.as_dvec3());
        a3 += (p1 - p0).cross(p2 - p0).length() * 0.5;
        let q = tri.map(|i| {
            let [u, v] = uvs[i as usize];
            (f64::from(u) * f64::from(w), f64::from(v) * f64::from(h))
        });
        a2 += ((q[1].0 - q[0].0) * (q[2].1 - q[0].1) - (q[2].0 - q[0].0) * (q[1].1 - q[0].1)).abs()
            * 0.5;
    }
    if a2 > 0.0 { (a3 / a2).sqrt() } else { 0.0 }
}

fn lightmap_prepared(
    tp: TexelPatches,
    uv: UvInfo,
    atlas: Option<std::sync::Arc<Generated>>,
) -> Prepared {
    Prepared {
        layout: Layout::Lightmap {
            width: tp.width,
            height: tp.height,
            uv_set: tp.uv_set,
            texel: tp.texel,
            overlapping_texels: tp.overlapping_texels,
            uv_degenerate_triangles: tp.uv_degenerate_triangles,
            uv,
        },
        patches: tp.patches,
        atlas,
    }
}
