//! The writers' fan-out: every file of a bake, from one [`Baked`] (and its lighting), through
//! one list, [`WRITERS`]. A new output format is a file in [`crate::output`] plus one entry
//! here; the list's order is the order of report.json's `outputs`.

use super::preview;
use super::{BakeOptions, Lit};
use crate::backend::Backend;
use crate::baked::Baked;
use crate::error::{Error, Result};
use crate::output::cache::{self, Cache};
use crate::output::glb::{self, GlbBake};
use crate::output::lightmap::{Lightmap, dilate};
use crate::output::report::{
    BackendReport, BentReport, LightingReport, LightmapReport, Report, SampleReport, SkipReport,
    Timings, ValueRange,
};
use crate::output::{exr, png, vertices};
use crate::patch::{Layout, PatchKeys, seams};
use crate::scene::Mesh;
use glam::Vec3;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// What every writer is given: the bake and what is derived from it once.
pub struct Outputs<'a> {
    pub mesh: &'a Mesh,
    /// For the preview renders.
    pub tracer: &'a dyn Backend,
    pub baked: &'a Baked,
    /// w per patch, as stored (f32).
    pub w: Vec<f32>,
    /// The lit result per patch, when lights were given.
    pub rgb: Option<&'a [[f32; 3]]>,
    /// The dilated lightmap, for a lightmap layout (several pages stacked vertically).
    pub map: Option<Lightmap>,
    /// The pages of `map` when there are several (empty otherwise).
    pub pages: Vec<Lightmap>,
    /// The lit previews' exposure factor (stated in report.json), when lights were given.
    pub exposure: Option<f32>,
    /// Bent normals per patch and, for a lightmap layout, as a dilated map (RGB = b).
    pub bent: Option<(Vec<[f32; 3]>, Option<ExtraMap>)>,
    /// W_r, W_g, W_b per patch and, for a lightmap layout, as a dilated map.
    pub albedo: Option<(Vec<[f32; 3]>, Option<ExtraMap>)>,
    pub opts: &'a BakeOptions,
    pub dir: &'a Path,
    /// The patches' sample keys ([`crate::patch::patch_keys`] in `mesh`).
    pub keys: PatchKeys,
}

/// What one writer sees: the outputs and the page it writes (`None`: the whole, stacked map).
/// The page is the writer's own, not shared state, so writers can run concurrently.
pub struct At<'a> {
    outputs: &'a Outputs<'a>,
    page: Option<usize>,
}

impl<'a> std::ops::Deref for At<'a> {
    type Target = Outputs<'a>;
    fn deref(&self) -> &Outputs<'a> {
        self.outputs
    }
}

impl At<'_> {
    /// The lightmap (the current page, for a per-page writer) and its UV set.
    fn lightmap(&self) -> Option<(&Lightmap, usize)> {
        let map = match self.page {
            Some(k) => self.pages.get(k),
            None => self.map.as_ref(),
        };
        match (map, &self.baked.layout) {
            (Some(m), Layout::Lightmap { uv_set, .. }) => Some((m, *uv_set)),
            _ => None,
        }
    }

    /// The map of an extra (the current page, for a per-page writer).
    fn extra_map<'m>(
        &self,
        extra: &'m Option<(Vec<[f32; 3]>, Option<ExtraMap>)>,
    ) -> Option<&'m Lightmap> {
        let m = extra.as_ref()?.1.as_ref()?;
        match self.page {
            Some(k) => m.pages.get(k),
            None => Some(&m.map),
        }
    }
}

impl Outputs<'_> {
    fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// The vertex normals of a vertex layout.
    fn normals(&self) -> Option<&[Vec3]> {
        match &self.baked.layout {
            Layout::Vertex { normals } => Some(normals),
            Layout::Lightmap { .. } => None,
        }
    }

    /// Lightmap pages (1 for a file UV set).
    fn page_count(&self) -> u32 {
        match &self.baked.layout {
            Layout::Lightmap { uv, .. } => uv.pages.max(1),
            Layout::Vertex { .. } => 1,
        }
    }
}

/// A per-patch RGB quantity (bent normals, W_c) as a lightmap: `map.rgb` holds it, `map.w` and
/// `map.coverage` are the obscurance map's; stitched and dilated like it.
pub struct ExtraMap {
    pub map: Lightmap,
    /// Its pages when the lightmap has several (empty otherwise).
    pub pages: Vec<Lightmap>,
}

/// One output file: its name, and how to write it (`Ok(false)`: not part of this bake). A
/// per-page file of a lightmap with several pages is written once per page K, named
/// `stem-K.ext` (`lightmap-0.exr`, `lightmap-1.exr`, …).
pub struct Writer {
    pub file: &'static str,
    pub write: fn(&At, &Path) -> Result<bool>,
    pub per_page: bool,
}

/// Every output file a bake can write, in report order.
pub const WRITERS: &[Writer] = &[
    Writer {
        file: "lightmap.exr",
        per_page: true,
        write: |o, path| {
            o.lightmap()
                .map(|(m, _)| exr::write_lightmap(path, m))
                .transpose()
                .map(|r| r.is_some())
        },
    },
    Writer {
        file: "vertices.csv",
        per_page: false,
        write: |o, path| vertex_file(o, path, vertices::write_csv_with),
    },
    Writer {
        file: "vertices.ply",
        per_page: false,
        write: |o, path| vertex_file(o, path, vertices::write_ply_with),
    },
    Writer {
        file: "scene.glb",
        per_page: false,
        write: write_glb,
    },
    Writer {
        file: "lightmap.png",
        per_page: true,
        write: |o, path| match o.lightmap() {
            Some((m, _)) if o.opts.preview => png::write_lightmap_preview(path, m).map(|_| true),
            _ => Ok(false),
        },
    },
    Writer {
        file: "render.png",
        per_page: false,
        write: |o, path| match o.opts.preview {
            true => write_render(
                path,
                o.opts.preview_size,
                &preview::render_w(
                    o.tracer,
                    o.mesh,
                    &o.baked.layout,
                    &o.w,
                    o.map.as_ref(),
                    o.opts.preview_size,
                ),
            ),
            false => Ok(false),
        },
    },
    Writer {
        file: "lightmap-lit.png",
        per_page: true,
        write: |o, path| match o.lightmap() {
            Some((m, _)) if o.opts.preview && m.rgb.is_some() => {
                let stops = o.exposure.unwrap_or(1.0).log2();
                png::write_lit_preview_exposed(path, m, stops).map(|_| true)
            }
            _ => Ok(false),
        },
    },
    Writer {
        file: "render-lit.png",
        per_page: false,
        write: |o, path| match o.opts.preview {
            true => match preview::render_lit(
                o.tracer,
                o.mesh,
                &o.baked.layout,
                o.rgb,
                o.map.as_ref(),
                o.exposure.unwrap_or(1.0),
                o.opts.preview_size,
            ) {
                Some(img) => write_render(path, o.opts.preview_size, &img),
                None => Ok(false),
            },
            false => Ok(false),
        },
    },
    Writer {
        file: "bent-normals.exr",
        per_page: true,
        write: |o, path| {
            o.extra_map(&o.bent)
                .map(|m| {
                    exr::write_rgb(
                        path,
                        m,
                        "RGB = bent normal (object space, unit), A = coverage",
                    )
                })
                .transpose()
                .map(|r| r.is_some())
        },
    },
    Writer {
        file: "albedo.exr",
        per_page: true,
        write: |o, path| {
            o.extra_map(&o.albedo)
                .map(|m| {
                    exr::write_rgb(
                        path,
                        m,
                        "RGB = colour-bleeding obscurance W_r, W_g, W_b (linear), A = coverage",
                    )
                })
                .transpose()
                .map(|r| r.is_some())
        },
    },
    Writer {
        file: "albedo.png",
        per_page: true,
        write: |o, path| match o.extra_map(&o.albedo) {
            Some(m) if o.opts.preview => png::write_lit_preview(path, m).map(|_| true),
            _ => Ok(false),
        },
    },
    Writer {
        file: "render-albedo.png",
        per_page: false,
        write: |o, path| match (&o.albedo, o.opts.preview) {
            (Some((values, map)), true) => match preview::render_lit(
                o.tracer,
                o.mesh,
                &o.baked.layout,
                Some(values),
                map.as_ref().map(|m| &m.map),
                1.0,
                o.opts.preview_size,
            ) {
                Some(img) => write_render(path, o.opts.preview_size, &img),
                None => Ok(false),
            },
            _ => Ok(false),
        },
    },
    Writer {
        file: "obscurance.cache",
        per_page: false,
        write: |o, path| {
            let mut c = Cache::record(
                o.mesh,
                o.baked,
                &o.keys.keys,
                &o.opts.targets,
                Some(o.opts.dilate),
                None,
            );
            // Relative, so the folder and the scene can move together (`relight` resolves it
            // against the cache's folder).
            c.scene_path = cache::relative_scene(&o.mesh.path, o.dir);
            cache::write(path, &c).map(|_| true)
        },
    },
];

/// The signature of the per-vertex writers in [`vertices`].
type VertexWriter =
    fn(&Path, &Mesh, &[Vec3], &[f32], Option<&[[f32; 3]]>, &vertices::Extras) -> Result<()>;

/// A per-vertex file (`vertices.csv`, `vertices.ply`).
fn vertex_file(o: &Outputs, path: &Path, write: VertexWriter) -> Result<bool> {
    let Some(normals) = o.normals() else {
        return Ok(false);
    };
    let extras = vertices::Extras {
        bent: o.bent.as_ref().map(|b| b.0.as_slice()),
        albedo: o.albedo.as_ref().map(|a| a.0.as_slice()),
    };
    write(path, o.mesh, normals, &o.w, o.rgb, &extras)?;
    Ok(true)
}

/// A per-patch RGB quantity as a lightmap beside `w` (its texels, seams and padding).
fn extra_map(
    layout: &Layout,
    w: &[f32],
    values: &[[f32; 3]],
    pairs: &[(u32, u32)],
    dilate_by: u32,
    pages: u32,
) -> Option<ExtraMap> {
    let mut m = lightmap_image(layout, w, Some(values))?;
    seams::stitch(&mut m.w, m.rgb.as_deref_mut(), &m.coverage, pairs, 4);
    dilate(&mut m, dilate_by);
    let pages = if pages > 1 {
        m.split_pages(pages)
    } else {
        Vec::new()
    };
    Some(ExtraMap { map: m, pages })
}

fn write_glb(o: &At, path: &Path) -> Result<bool> {
    let pages = o.page_count();
    let page_of_tri = page_of_triangles(o, pages);
    let bake = match (o.lightmap(), o.normals()) {
        (Some((map, uv_set)), _) if pages > 1 => GlbBake::Pages {
            stacked: map,
            pages,
            page_of_tri: &page_of_tri,
            uv_set,
        },
        (Some((map, uv_set)), _) => GlbBake::Lightmap { map, uv_set },
        (None, Some(normals)) => GlbBake::Vertex {
            w: &o.w,
            normals,
            rgb: o.rgb,
        },
        (None, None) => return Err(Error::InvalidArgument("no lightmap".into())),
    };
    let mut extra: Vec<(&'static str, &[[f32; 3]])> = Vec::new();
    if matches!(bake, GlbBake::Vertex { .. }) {
        if let Some((b, _)) = &o.bent {
            extra.push((glb::BENT_NORMAL, b));
        }
        if let Some((a, _)) = &o.albedo {
            extra.push((glb::ALBEDO_OBSCURANCE, a));
        }
    }
    glb::write_glb_with(path, o.mesh, &bake, &extra)?;
    Ok(true)
}

/// Page of each triangle of a stacked multi-page UV set (page k spans v ∈ [k, k+1)/pages):
/// from its UV centroid, which lies inside its chart's page.
fn page_of_triangles(o: &At, pages: u32) -> Vec<u32> {
    let Some(uvs) = o.lightmap().and_then(|(_, s)| o.mesh.uv_sets.get(s)) else {
        return Vec::new();
    };
    if pages <= 1 {
        return vec![0; o.mesh.triangle_count()];
    }
    o.mesh
        .indices()
        .iter()
        .map(|t| {
            let v = t.iter().map(|&i| uvs[i as usize][1]).sum::<f32>() / 3.0;
            ((v * pages as f32).floor().max(0.0) as u32).min(pages - 1)
        })
        .collect()
}

/// The kinds of file `--outputs` names: a writer's file extension.
pub const OUTPUT_KINDS: &[&str] = &["exr", "png", "glb", "csv", "ply", "cache"];

/// Whether `--outputs` asks for `file` (by its extension; no list: every file).
fn wanted(opts: &BakeOptions, file: &str) -> bool {
    let ext = file.rsplit('.').next().unwrap_or("");
    opts.outputs
        .as_ref()
        .is_none_or(|list| list.iter().any(|k| k == ext))
}

/// `stem-K.ext` for page K.
fn page_file(file: &str, k: usize) -> String {
    match file.rsplit_once('.') {
        Some((stem, ext)) => format!("{stem}-{k}.{ext}"),
        None => format!("{file}-{k}"),
    }
}

fn write_render(path: &Path, (wd, ht): (u32, u32), img: &[u8]) -> Result<bool> {
    png::write_rgb8(path, wd, ht, img)?;
    Ok(true)
}

/// Assemble the lightmap image (before dilation) from per-patch values.
pub fn lightmap_image(layout: &Layout, w: &[f32], rgb: Option<&[[f32; 3]]>) -> Option<Lightmap> {
    let Layout::Lightmap {
        width,
        height,
        texel,
        ..
    } = layout
    else {
        return None;
    };
    let n = (*width as usize) * (*height as usize);
    let mut map = Lightmap {
        width: *width,
        height: *height,
        w: vec![0.0; n],
        coverage: vec![0.0; n],
        rgb: rgb.map(|_| vec![[0.0; 3]; n]),
    };
    for (i, &k) in texel.iter().enumerate() {
        map.w[k as usize] = w[i];
        map.coverage[k as usize] = 1.0;
        if let (Some(dst), Some(src)) = (map.rgb.as_mut(), rgb) {
            dst[k as usize] = src[i];
        }
    }
    Some(map)
}

/// Write every output of a bake into `out_dir` (each file of [`WRITERS`] that applies) and
/// return the report (without timings).
pub fn write_outputs(
    mesh: &Mesh,
    tracer: &dyn Backend,
    baked: &Baked,
    lit: Option<&Lit>,
    opts: &BakeOptions,
    out_dir: &Path,
) -> Result<Report> {
    let keys = crate::patch::patch_keys(mesh, &baked.patches);
    let known = Known {
        keys,
        inside_out: None,
    };
    write_outputs_keyed(mesh, tracer, baked, lit, opts, out_dir, known)
}

/// What the caller of [`write_outputs_keyed`] has already: the patches' sample keys in `mesh`
/// ([`crate::patch::patch_keys`]), and the inside-out parts ([`crate::patch::inside_out_parts`])
/// when it found them while doing something else.
pub struct Known {
    pub keys: PatchKeys,
    pub inside_out: Option<Vec<crate::patch::InsideOut>>,
}

/// [`write_outputs`] given what the caller has already ([`Known`]: the bake traced with the
/// keys, and looked for inside-out parts while it traced).
pub fn write_outputs_keyed(
    mesh: &Mesh,
    tracer: &dyn Backend,
    baked: &Baked,
    lit: Option<&Lit>,
    opts: &BakeOptions,
    out_dir: &Path,
    known: Known,
) -> Result<Report> {
    let Known { keys, inside_out } = known;
    assert_eq!(
        keys.keys.len(),
        baked.patches.len(),
        "one sample key per patch"
    );
    let rgb = lit.map(|l| l.rgb.as_slice());
    let w = baked.w();
    let mut warnings = Vec::new();
    let mut lightmap_report = None;
    let mut map = None;
    let (bent, albedo) = (baked.bent(), baked.albedo());
    let (mut bent_map, mut albedo_map) = (None, None);
    if let Layout::Lightmap {
        width,
        height,
        uv_set,
        overlapping_texels,
        uv_degenerate_triangles,
        uv,
        ..
    } = &baked.layout
    {
        if let Some(why) = &uv.why {
            warnings.push(format!(
                "{why}; generated lightmap UVs instead (--uv-set N forces a file set)"
            ));
        }
        if *overlapping_texels > 0 {
            warnings.push(format!(
                "{overlapping_texels} texels are claimed by triangles that overlap in UV set {uv_set}: \
                 their values belong to one of the surfaces only (give the scene a lightmap UV set, or use --per-vertex)"
            ));
        }
        let mut m = lightmap_image(&baked.layout, &w, rgb)
            .ok_or_else(|| Error::InvalidArgument("no lightmap".into()))?;
        // Seams: texels on both sides of a chart border see the same surface; make them agree
        // before dilation pads the charts.
        let pairs = seams::seam_texel_pairs(mesh, *uv_set, *width, *height);
        let seam_before = seams::seam_difference(&m.w, &m.coverage, &pairs);
        seams::stitch(&mut m.w, m.rgb.as_deref_mut(), &m.coverage, &pairs, 4);
        let seam_after = seams::seam_difference(&m.w, &m.coverage, &pairs);
        dilate(&mut m, opts.dilate);
        map = Some(m);
        let pages = uv.pages.max(1);
        let extra = |v: &Option<Vec<[f32; 3]>>| {
            v.as_ref()
                .and_then(|v| extra_map(&baked.layout, &w, v, &pairs, opts.dilate, pages))
        };
        bent_map = extra(&bent);
        albedo_map = extra(&albedo);
        lightmap_report = Some(LightmapReport {
            width: *width,
            height: *height / pages,
            uv_set: *uv_set,
            covered_texels: baked.patches.len(),
            overlapping_texels: *overlapping_texels,
            uv_degenerate_triangles: *uv_degenerate_triangles,
            dilate: opts.dilate,
            uv_source: if uv.source.is_empty() {
                "file"
            } else {
                &uv.source
            }
            .into(),
            pages,
            charts: uv.charts,
            utilisation: baked.patches.len() as f64
                / (f64::from(*width) * f64::from(*height)).max(1.0),
            texel_size: uv.texel_size,
            out_of_range_triangles: uv.out_of_range_triangles,
            seam_texel_pairs: pairs.len(),
            seam_difference_before: seam_before,
            seam_difference_after: seam_after,
        });
    }
    let pages = match (&baked.layout, &map) {
        (Layout::Lightmap { uv, .. }, Some(m)) if uv.pages > 1 => m.split_pages(uv.pages),
        _ => Vec::new(),
    };
    // The lit previews' exposure, from the patches' lit values (a lightmap's patches are its
    // baked texels), and the lit result split into its terms for the report.
    let exposure = rgb.map(|c| preview::exposure_for(c.iter().copied()));
    let lighting = lit
        .zip(exposure)
        .map(|(l, e)| LightingReport::new(&w, &l.rgb, l.ambient, e));
    if let Some(note) = lighting
        .as_ref()
        .and_then(LightingReport::weak_lights_warning)
    {
        warnings.push(note);
    }
    let o = Outputs {
        mesh,
        tracer,
        baked,
        w,
        rgb,
        map,
        pages,
        exposure,
        bent: bent.map(|b| (b, bent_map)),
        albedo: albedo.map(|a| (a, albedo_map)),
        opts,
        dir: out_dir,
        keys,
    };
    // Every (writer, page) to write, in report order; they are independent (each its own file
    // through `write_atomic` into the staging folder), so they run concurrently, and the first
    // error in report order fails the bake (the staging folder is then dropped whole). The
    // report counts the key collisions of the keys given.
    let mut jobs: Vec<(&Writer, Option<usize>, String)> = Vec::new();
    for wr in WRITERS.iter().filter(|wr| wanted(opts, wr.file)) {
        if wr.per_page && !o.pages.is_empty() {
            jobs.extend((0..o.pages.len()).map(|k| (wr, Some(k), page_file(wr.file, k))));
        } else {
            jobs.push((wr, None, wr.file.into()));
        }
    }
    let (written, inside_out) = rayon::join(
        || -> Vec<_> {
            jobs.par_iter()
                .map(|(wr, page, name)| {
                    let at = At {
                        outputs: &o,
                        page: *page,
                    };
                    (wr.write)(&at, &o.path(name))
                })
                .collect()
        },
        // Beside the writers, unless the caller found them already.
        || inside_out.unwrap_or_else(|| crate::patch::inside_out_parts(mesh)),
    );
    warnings.extend(crate::patch::inside_out_warning(mesh, &inside_out));
    let patch_key_collisions = o.keys.collisions;
    let mut outputs: Vec<String> = Vec::new();
    for ((_, _, name), done) in jobs.into_iter().zip(written) {
        if done? {
            outputs.push(name);
        }
    }
    outputs.push("report.json".into());

    let stats = &baked.stats;
    let est = &baked.estimates;
    let mut params = serde_json::json!({ "bake": serde_json::to_value(baked.params.result_defining()).unwrap_or_default() });
    if let Some(obj) = params.as_object_mut() {
        obj.insert("dilate".into(), opts.dilate.into());
        if let Layout::Lightmap {
            overlapping_texels,
            uv_degenerate_triangles,
            ..
        } = &baked.layout
        {
            obj.insert("overlapping_texels".into(), (*overlapping_texels).into());
            obj.insert(
                "uv_degenerate_triangles".into(),
                (*uv_degenerate_triangles).into(),
            );
        }
    }
    let samples: Vec<u32> = est.iter().map(|e| e.samples).collect();
    let lmax = baked.params.lmax_for(mesh);
    if let Some(obj) = params.as_object_mut() {
        obj.insert("lmax_used".into(), lmax.into());
        // What ran, besides what decides the numbers.
        obj.insert("threads".into(), opts.params.threads.into());
        obj.insert("tile_size".into(), opts.params.tile_size.into());
        obj.insert("skip_open".into(), opts.params.skip_open.into());
    }
    Ok(Report {
        obscurance_version: env!("CARGO_PKG_VERSION").into(),
        scene: mesh.path.display().to_string(),
        scene_hash: format!("{:016x}", mesh.file_hash),
        triangles: mesh.triangle_count(),
        triangles_read: mesh.stats.triangles_read,
        degenerate_triangles_dropped: mesh.stats.degenerate_dropped,
        vertices: mesh.vertex_count(),
        mode: baked.layout.mode().into(),
        lightmap: lightmap_report,
        params,
        backend: BackendReport {
            name: tracer.name().into(),
            description: tracer.describe(),
            packet_width: tracer.packet_width(),
        },
        patches: stats.patches,
        rays_traced: stats.rays_traced,
        shadow: lit.map(|l| l.stats.clone()),
        skipped: SkipReport::new(stats, lit.map(|l| &l.stats)),
        samples_per_patch: SampleReport {
            mean: if samples.is_empty() {
                0.0
            } else {
                samples.iter().map(|&s| f64::from(s)).sum::<f64>() / samples.len() as f64
            },
            min: samples.iter().copied().min().unwrap_or(0),
            max: samples.iter().copied().max().unwrap_or(0),
        },
        timings: Timings::default(),
        mrays_per_s: stats.mrays_per_s(),
        outputs,
        warnings,
        inside_out_parts: inside_out.len(),
        relit_from: None,
        patch_key_collisions,
        update: None,
        w: ValueRange::of(o.w.iter().map(|&x| f64::from(x))),
        lighting,
        bent_normals: o.bent.as_ref().map(|(b, _)| BentReport {
            patches_no_open_direction: stats.patches_no_open_direction,
            mean_tilt_degrees: ValueRange::of(
                baked
                    .patches
                    .iter()
                    .zip(b)
                    .filter(|(p, _)| p.normal != Vec3::ZERO)
                    .map(|(p, b)| {
                        f64::from(p.normal.dot(Vec3::from_array(*b)).clamp(-1.0, 1.0))
                            .acos()
                            .to_degrees()
                    }),
            )
            .mean,
        }),
        albedo: o
            .albedo
            .as_ref()
            .map(|(a, _)| [0, 1, 2].map(|c| ValueRange::of(a.iter().map(|v| f64::from(v[c]))))),
    })
}
