//! Generated lightmap UVs: when a scene has no usable UV set (none, all degenerate, outside
//! 0–1, or overlapping), one is made with the pure-Rust `uvunwrap` crate (xatlas' pipeline:
//! chart segmentation by normal cones, LSCM flattening, shape packing into pages).
//!
//! Why `uvunwrap` and not xatlas itself: the `xatlas-rs` crate does not link on Linux (its
//! bindings carry MSVC-mangled names); a binding of our own would need xatlas' C++ source from
//! a registry package (crates.io's `xatlas-rs` and PyPI's `xatlas` sdist carry it, Debian and
//! npm ship none usable), built with `cc`, plus `unsafe` glue. `uvunwrap` builds here in pure
//! safe Rust, guarantees the same atlas for any thread count (bit-identical; without its
//! `direct-solver` feature also across CPUs, which is why that feature is off), and in
//! measurement reaches utilisation ≥ 0.5 on the bundled scenes (figures in benches/README.md).
//!
//! The atlas splits vertices at chart seams. [`generate`] returns a new [`Mesh`] whose vertices
//! are copies of the loaded ones (exact positions, normals and every file UV set carried
//! along), with the generated set appended last and `vertex_origin` naming the loaded vertex
//! each copy came from; the triangles keep their order, so patches and ray hits refer to the
//! same triangle ids as the loaded mesh.
//!
//! May use: `scene`, `error`.

use crate::error::{Error, Result};
use crate::scene::Mesh;

/// How dense the generated atlas is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Density {
    /// The highest density at which the charts fill one `page × page` page.
    FillPage { page: u32 },
    /// `texel_size` scene units per texel, on as many `page × page` pages as needed.
    TexelSize { texel_size: f64, page: u32 },
}

/// What the unwrap made, for the report.
#[derive(Clone, Debug, PartialEq)]
pub struct AtlasInfo {
    pub width: u32,
    pub height: u32,
    pub pages: u32,
    pub charts: u32,
    /// Chart area over page area, as the unwrapper measures it.
    pub utilisation: f64,
    /// Scene units per texel.
    pub texel_size: f64,
}

/// A mesh with a generated UV set.
#[derive(Clone, Debug)]
pub struct Generated {
    /// The split mesh; its last UV set is the generated one.
    pub mesh: Mesh,
    pub uv_set: usize,
    /// Page of each triangle.
    pub page_of_tri: Vec<u32>,
    pub info: AtlasInfo,
}

/// Unwrap `mesh` into a lightmap atlas with at least `padding` empty texels around each chart.
pub fn generate(mesh: &Mesh, density: Density, padding: u32) -> Result<Generated> {
    let positions = mesh.positions();
    let indices: Vec<u32> = mesh.indices().iter().flatten().copied().collect();
    // Charts never span the scene's objects / primitives: each gets its own seams, as the
    // round trip writes each primitive's vertices separately.
    let materials: Vec<u32> = mesh.tri_source.clone();
    let input = uvunwrap::MeshInput {
        face_materials: Some(&materials),
        ..uvunwrap::MeshInput::new(positions, &indices)
    };
    let page = match density {
        Density::FillPage { page } | Density::TexelSize { page, .. } => page,
    };
    if page <= 2 * padding + 2 {
        return Err(Error::InvalidArgument(format!(
            "a {page}-texel lightmap page cannot hold charts padded by {padding} texels"
        )));
    }
    let opts = uvunwrap::Options {
        padding,
        density: match density {
            Density::FillPage { page } => uvunwrap::Density::Auto { page_size: page },
            Density::TexelSize { texel_size, page } => uvunwrap::Density::Fixed {
                texels_per_unit: (1.0 / texel_size) as f32,
                page_size: Some(page),
            },
        },
        ..uvunwrap::Options::default()
    };
    let atlas = uvunwrap::generate(&[input], &opts).map_err(|e| {
        Error::InvalidArgument(format!(
            "{}: could not generate lightmap UVs: {e}",
            mesh.path.display()
        ))
    })?;
    let out = atlas
        .meshes
        .first()
        .ok_or_else(|| Error::InvalidArgument("the unwrapper returned no mesh".into()))?;
    if out.indices.len() != indices.len() {
        return Err(Error::InvalidArgument(
            "the unwrapper changed the triangle count".into(),
        ));
    }
    // One new vertex per (atlas vertex, loaded corner vertex): the loaded vertex is taken from
    // the triangle itself, so welding inside the unwrapper never mixes two loaded vertices.
    let mut key_to_new: std::collections::HashMap<(u32, u32), u32> = Default::default();
    let mut origin: Vec<u32> = Vec::new();
    let mut uv: Vec<[f32; 2]> = Vec::new();
    let mut new_tris: Vec<[u32; 3]> = Vec::with_capacity(mesh.triangle_count());
    let mut page_of_tri = Vec::with_capacity(mesh.triangle_count());
    for (t, tri) in mesh.indices().iter().enumerate() {
        let mut nt = [0u32; 3];
        let mut page = None;
        for k in 0..3 {
            let av = out.indices[3 * t + k];
            let v = out.vertices.get(av as usize).ok_or_else(|| {
                Error::InvalidArgument("the unwrapper returned a bad vertex index".into())
            })?;
            page = page.or(v.page);
            nt[k] = *key_to_new.entry((av, tri[k])).or_insert_with(|| {
                origin.push(tri[k]);
                uv.push(v.uv);
                origin.len() as u32 - 1
            });
        }
        new_tris.push(nt);
        page_of_tri.push(page.unwrap_or(0));
    }
    // Several pages are stacked into one tall UV space, page k at v ∈ [k, k+1)/pages, so the
    // rasteriser, dilation and previews see one image; writers cut it back into pages (charts
    // keep `padding` texels from page edges, so dilation never crosses a page boundary).
    let pages = atlas.page_count.max(1);
    if pages > 1 {
        let page_of_vertex = {
            let mut p = vec![0u32; uv.len()];
            for (t, tri) in new_tris.iter().enumerate() {
                for &v in tri {
                    p[v as usize] = page_of_tri[t];
                }
            }
            p
        };
        for (v, q) in uv.iter_mut().enumerate() {
            q[1] = (page_of_vertex[v] as f32 + q[1]) / pages as f32;
        }
    }
    let uv_set = mesh.uv_sets.len();
    let split = mesh.split_vertices(&origin, new_tris, uv)?;
    Ok(Generated {
        mesh: split,
        uv_set,
        page_of_tri,
        info: AtlasInfo {
            width: atlas.width,
            height: atlas.height,
            pages,
            charts: atlas.chart_count,
            utilisation: f64::from(atlas.utilization),
            texel_size: 1.0 / f64::from(atlas.texels_per_unit),
        },
    })
}

/// Why a file UV set cannot serve as a lightmap, if it cannot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Unusable {
    Missing,
    AllDegenerate,
    OutOfRange,
    Overlapping,
}

impl Unusable {
    pub fn describe(self) -> &'static str {
        match self {
            Unusable::Missing => "the scene has no UV set",
            Unusable::AllDegenerate => "every triangle has zero area in its UV set",
            Unusable::OutOfRange => "its UV set has triangles outside 0–1",
            Unusable::Overlapping => "its UV set has triangles overlapping each other",
        }
    }
}

/// Triangles of UV set `set` with a corner outside [0, 1] (a lightmap cannot hold them).
pub fn out_of_range_triangles(mesh: &Mesh, set: usize) -> usize {
    let Some(uvs) = mesh.uv_sets.get(set) else {
        return 0;
    };
    // Half a texel of a 16k map: UVs written as 1.0000001 by exporters still count as inside.
    let eps = 3e-5;
    mesh.indices()
        .iter()
        .filter(|tri| {
            tri.iter().any(|&i| {
                let [u, v] = uvs[i as usize];
                !(u >= -eps && u <= 1.0 + eps && v >= -eps && v <= 1.0 + eps)
            })
        })
        .count()
}

impl PartialEq for Generated {
    /// The same atlas: the same UV sets, vertex copies, pages and figures.
    fn eq(&self, o: &Generated) -> bool {
        self.uv_set == o.uv_set
            && self.page_of_tri == o.page_of_tri
            && self.info == o.info
            && self.mesh.uv_sets == o.mesh.uv_sets
            && self.mesh.vertex_origin == o.mesh.vertex_origin
    }
}
