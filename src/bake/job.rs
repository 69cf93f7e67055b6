//! A whole bake of one scene, as the `bake` command runs it and as a server embeds it:
//! load → configure → trace → write. Each step is public so callers can stop between them
//! (relight, shard, inspect).

use super::render::{self, Shade};
use super::{BakeParams, Control, ShadowStats, TraceStats, light_patches, trace_patches};
use crate::backend::{self, Backend, BackendKind};
use crate::error::{Error, Result};
use crate::model::Estimate;
use crate::model::light::Lights;
use crate::output::cache::{self, Cache, CacheLayout};
use crate::output::glb::{self, GlbBake};
use crate::output::lightmap::{DEFAULT_DILATE, Lightmap, dilate};
use crate::output::report::{
    BackendReport, LightmapReport, Report, SampleReport, SkipReport, Timings,
};
use crate::output::{exr, png, vertices};
use crate::patch::atlas::{
    Density as AtlasDensity, Generated, Unusable, generate as generate_atlas,
    out_of_range_triangles,
};
use crate::patch::{Patch, default_uv_set, texel_patches, vertex_normals, vertex_patches};
use crate::scene::Mesh;
use glam::Vec3;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// `--lightmap` default resolution (square), when a scene with UVs is baked without one.
pub const DEFAULT_LIGHTMAP_RESOLUTION: u32 = 512;
/// Size of `render.png`.
pub const RENDER_SIZE: (u32, u32) = (960, 720);

/// What to bake the scene into.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Target {
    /// A lightmap when the scene has UVs, else per-vertex values.
    #[default]
    Auto,
    /// A square lightmap of this many texels per side.
    Lightmap { resolution: u32 },
    /// One value per vertex.
    Vertex,
}

/// Everything a bake needs besides the scene.
#[derive(Clone, Debug)]
pub struct BakeOptions {
    pub params: BakeParams,
    pub target: Target,
    /// Which UV set a lightmap uses (0-based); `None`: TEXCOORD_1 if present, else TEXCOORD_0.
    pub uv_set: Option<usize>,
    /// Texels of padding around lightmap charts.
    pub dilate: u32,
    /// Write `lightmap.png` and `render.png`.
    pub preview: bool,
    pub backend: BackendKind,
    /// Lights for the full model, eq. (5)–(6); `None` bakes obscurances only.
    pub lights: Option<Lights>,
    /// `--uv-set generate`: generate lightmap UVs even when the file has a usable set.
    pub generate_uvs: bool,
    /// `--texel-size S`: scene units per texel of generated UVs; `None` fills the page.
    pub texel_size: Option<f64>,
}

impl BakeOptions {
    /// Quick look ([`BakeParams::preview`]), previews on.
    pub fn preview() -> Self {
        BakeOptions {
            params: BakeParams::preview(),
            target: Target::Auto,
            uv_set: None,
            dilate: DEFAULT_DILATE,
            preview: true,
            backend: BackendKind::Auto,
            lights: None,
            generate_uvs: false,
            texel_size: None,
        }
    }

    /// How this bake chooses its lightmap UV set.
    pub fn uv_request(&self) -> UvRequest {
        UvRequest {
            uv_set: self.uv_set,
            generate: self.generate_uvs,
            texel_size: self.texel_size,
            dilate: self.dilate,
        }
    }

    /// Final quality ([`BakeParams::production`]).
    pub fn production() -> Self {
        BakeOptions {
            params: BakeParams::production(),
            ..BakeOptions::preview()
        }
    }
}

/// How patches map to the outputs.
#[derive(Clone, Debug)]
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

/// A scene turned into patches, ready to trace.
#[derive(Clone, Debug)]
pub struct Prepared {
    pub layout: Layout,
    pub patches: Vec<Patch>,
    /// Where the lightmap's UV set came from, for the report.
    pub uv: Option<UvReport>,
    /// The mesh with generated UVs (vertices split at chart seams; same triangles, so the
    /// tracer built on the loaded mesh serves it), when the lightmap uses them.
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
    /// Dilation rings: generated charts are padded by one more.
    pub dilate: u32,
}

/// What the report says about the lightmap's UV set.
#[derive(Clone, Debug, PartialEq)]
pub struct UvReport {
    /// `file` or `generated`.
    pub source: &'static str,
    pub pages: u32,
    /// Charts of a generated set (`None` for a file set).
    pub charts: Option<u32>,
    /// Scene units per texel (for a file set: the mean, from areas).
    pub texel_size: f64,
    /// Triangles of the file set with a corner outside 0–1 (0 for a generated set).
    pub out_of_range_triangles: usize,
    /// Why a set was generated when the file had one.
    pub why: Option<String>,
}

/// Turn `mesh` into patches for `target` (file UV sets as [`UvRequest::default`] picks them).
pub fn prepare(mesh: &Mesh, target: Target, uv_set: Option<usize>) -> Result<Prepared> {
    prepare_with(
        mesh,
        target,
        &UvRequest {
            uv_set,
            dilate: DEFAULT_DILATE,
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
    match target {
        Target::Lightmap { resolution } => {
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
                        let report = UvReport {
                            source: "file",
                            pages: 1,
                            charts: None,
                            texel_size: mean_texel_size(mesh, set, resolution, resolution),
                            out_of_range_triangles: out_of_range,
                            why: None,
                        };
                        return Ok(lightmap_prepared(tp, Some(report), None));
                    }
                }
            }
            let density = match uv.texel_size {
                Some(texel_size) => AtlasDensity::TexelSize {
                    texel_size,
                    page: resolution,
                },
                None => AtlasDensity::FillPage { page: resolution },
            };
            let g = generate_atlas(mesh, density, uv.dilate + 1)?;
            let (w, h) = (g.info.width, g.info.height * g.info.pages);
            let tp = texel_patches(&g.mesh, g.uv_set, w, h)?;
            if tp.patches.is_empty() {
                return Err(Error::InvalidArgument(format!(
                    "{}: the generated lightmap covers no texel",
                    mesh.path.display()
                )));
            }
            let report = UvReport {
                source: "generated",
                pages: g.info.pages,
                charts: Some(g.info.charts),
                texel_size: g.info.texel_size,
                out_of_range_triangles: 0,
                why,
            };
            Ok(lightmap_prepared(
                tp,
                Some(report),
                Some(std::sync::Arc::new(g)),
            ))
        }
        _ => {
            let normals = vertex_normals(mesh);
            let patches = vertex_patches(mesh, &normals);
            Ok(Prepared {
                layout: Layout::Vertex { normals },
                patches,
                uv: None,
                atlas: None,
            })
        }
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
    tp: crate::patch::TexelPatches,
    uv: Option<UvReport>,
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
        },
        patches: tp.patches,
        uv,
        atlas,
    }
}

/// Make sure `dir` exists and accepts files, before any tracing.
pub fn check_output_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let probe = dir.join(format!(".obscurance-write-test.{}", std::process::id()));
    std::fs::write(&probe, b"").map_err(|e| Error::io(dir, e))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// Bake one scene file into `out_dir`: the whole pipeline, with timings, returning the report
/// that was also written as `report.json`.
pub fn bake_scene(
    scene: &Path,
    out_dir: &Path,
    opts: &BakeOptions,
    control: &Control,
) -> Result<Report> {
    let t0 = Instant::now();
    opts.params.validate()?;
    check_output_dir(out_dir)?;
    let mesh = Mesh::load(scene)?;
    let t_load = t0.elapsed().as_secs_f64();

    let t = Instant::now();
    let tracer = backend::build(opts.backend, &mesh)?;
    let t_build = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let prepared = prepare_with(&mesh, opts.target, &opts.uv_request())?;
    let t_patches = t.elapsed().as_secs_f64();

    let traced = trace_patches(
        tracer.as_ref(),
        &mesh,
        &prepared.patches,
        &opts.params,
        control,
    )?;
    let t = Instant::now();
    let lit = match &opts.lights {
        Some(lights) => Some(light(
            tracer.as_ref(),
            &mesh,
            &prepared,
            &traced.estimates,
            lights,
            &opts.params,
            control,
        )?),
        None => None,
    };
    let t_light = t.elapsed().as_secs_f64();

    let t = Instant::now();
    let mut report = write_outputs(
        &mesh,
        tracer.as_ref(),
        &prepared,
        &traced.estimates,
        &traced.stats,
        lit.as_ref(),
        opts,
        out_dir,
    )?;
    report.timings = Timings {
        load: t_load,
        build: t_build,
        patches: t_patches,
        trace: traced.stats.trace_seconds,
        light: t_light,
        write: t.elapsed().as_secs_f64(),
        total: t0.elapsed().as_secs_f64(),
    };
    report.write(&out_dir.join("report.json"))?;
    Ok(report)
}

/// The lit result of eq. (5) per patch, and what its shadow rays cost.
#[derive(Clone, Debug)]
pub struct Lit {
    pub rgb: Vec<[f32; 3]>,
    pub stats: ShadowStats,
}

/// Light the patches of a traced (or cached) bake.
pub fn light(
    tracer: &dyn Backend,
    mesh: &Mesh,
    prepared: &Prepared,
    estimates: &[Estimate],
    lights: &Lights,
    params: &BakeParams,
    control: &Control,
) -> Result<Lit> {
    let w: Vec<f32> = estimates.iter().map(|e| e.w as f32).collect();
    let (rgb, stats) = light_patches(tracer, mesh, &prepared.patches, &w, lights, params, control)?;
    Ok(Lit { rgb, stats })
}

/// Recompute I(P) from an obscurance cache for new lights: no obscurance rays, only shadow
/// rays against the scene the cache names (whose file must be unchanged). Writes the same
/// outputs as `bake --lights`.
pub fn relight(
    cache_path: &Path,
    lights: &Lights,
    out_dir: &Path,
    opts: &BakeOptions,
    control: &Control,
) -> Result<Report> {
    let t0 = Instant::now();
    check_output_dir(out_dir)?;
    let c = cache::read(cache_path)?;
    let scene = PathBuf::from(&c.scene_path);
    let mesh = Mesh::load(&scene)?;
    if mesh.file_hash != c.scene_hash {
        return Err(Error::parse(
            cache_path,
            None,
            format!(
                "the scene {} changed since this cache was baked (hash {:016x}, cache has {:016x}); bake it again",
                scene.display(),
                mesh.file_hash,
                c.scene_hash
            ),
        ));
    }
    let t_load = t0.elapsed().as_secs_f64();
    let params: BakeParams = c
        .params
        .get("bake")
        .cloned()
        .and_then(|v| serde_json::from_value(v).ok())
        .ok_or_else(|| Error::parse(cache_path, None, "cache has no readable bake parameters"))?;
    let count = |k: &str| c.params.get(k).and_then(|v| v.as_u64()).unwrap_or(0) as usize;
    let patches: Vec<Patch> = (0..c.w.len())
        .map(|i| Patch {
            position: Vec3::from_array(c.positions[i]),
            normal: Vec3::from_array(c.normals[i]),
            tri: (c.tris[i] != u32::MAX).then_some(c.tris[i]),
        })
        .collect();
    let layout = match &c.layout {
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
            overlapping_texels: count("overlapping_texels"),
            uv_degenerate_triangles: count("uv_degenerate_triangles"),
        },
    };
    // A generated UV set is made again, exactly as the bake made it (deterministic).
    let atlas = if c.params.get("uv_source").and_then(|v| v.as_str()) == Some("generated") {
        let texel_size = c.params.get("texel_size").and_then(|v| v.as_f64());
        let (w, h) = match &layout {
            Layout::Lightmap { width, height, .. } => (*width, *height),
            Layout::Vertex { .. } => (0, 0),
        };
        let _ = h;
        let dilate = c
            .params
            .get("dilate")
            .and_then(|v| v.as_u64())
            .map_or(opts.dilate, |d| d as u32);
        let density = match texel_size {
            Some(texel_size) => AtlasDensity::TexelSize {
                texel_size,
                page: w,
            },
            None => AtlasDensity::FillPage { page: w },
        };
        Some(std::sync::Arc::new(generate_atlas(
            &mesh,
            density,
            dilate + 1,
        )?))
    } else {
        None
    };
    let uv = atlas.as_ref().map(|g| UvReport {
        source: "generated",
        pages: g.info.pages,
        charts: Some(g.info.charts),
        texel_size: g.info.texel_size,
        out_of_range_triangles: 0,
        why: None,
    });
    let prepared = Prepared {
        layout,
        patches,
        uv,
        atlas,
    };
    let estimates: Vec<Estimate> = (0..c.w.len())
        .map(|i| Estimate {
            w: f64::from(c.w[i]),
            stderr: f64::from(c.stderr[i]),
            samples: c.samples[i],
        })
        .collect();
    let t = Instant::now();
    let tracer = backend::build(opts.backend, &mesh)?;
    let t_build = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let params = BakeParams {
        threads: opts.params.threads,
        tile_size: opts.params.tile_size,
        ..params
    };
    let lit = light(
        tracer.as_ref(),
        &mesh,
        &prepared,
        &estimates,
        lights,
        &params,
        control,
    )?;
    let t_light = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let stats = TraceStats {
        patches: estimates.len() as u64,
        ..TraceStats::default()
    };
    let opts = BakeOptions {
        params,
        dilate: c
            .params
            .get("dilate")
            .and_then(|v| v.as_u64())
            .map_or(opts.dilate, |d| d as u32),
        ..opts.clone()
    };
    let mut report = write_outputs(
        &mesh,
        tracer.as_ref(),
        &prepared,
        &estimates,
        &stats,
        Some(&lit),
        &opts,
        out_dir,
    )?;
    report.timings = Timings {
        load: t_load,
        build: t_build,
        light: t_light,
        write: t.elapsed().as_secs_f64(),
        total: t0.elapsed().as_secs_f64(),
        ..Timings::default()
    };
    report.relit_from = Some(cache_path.display().to_string());
    report.write(&out_dir.join("report.json"))?;
    Ok(report)
}

/// Assemble the lightmap image (before dilation) from per-patch values.
pub fn lightmap_image(
    layout: &Layout,
    estimates: &[Estimate],
    rgb: Option<&[[f32; 3]]>,
) -> Option<Lightmap> {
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
        map.w[k as usize] = estimates[i].w as f32;
        map.coverage[k as usize] = 1.0;
        if let (Some(dst), Some(src)) = (map.rgb.as_mut(), rgb) {
            dst[k as usize] = src[i];
        }
    }
    Some(map)
}

/// Write every output of a traced bake into `out_dir` and return the report (without timings).
#[allow(clippy::too_many_arguments)]
pub fn write_outputs(
    mesh: &Mesh,
    tracer: &dyn Backend,
    prepared: &Prepared,
    est: &[Estimate],
    stats: &TraceStats,
    lit: Option<&Lit>,
    opts: &BakeOptions,
    out_dir: &Path,
) -> Result<Report> {
    // A generated UV set lives on the split mesh (same triangles as `mesh`).
    let mesh = prepared.atlas.as_ref().map_or(mesh, |g| &g.mesh);
    let rgb = lit.map(|l| l.rgb.as_slice());
    let w: Vec<f32> = est.iter().map(|e| e.w as f32).collect();
    let mut outputs: Vec<String> = Vec::new();
    let mut warnings = Vec::new();
    let path = |name: &str| -> PathBuf { out_dir.join(name) };
    let mut lightmap_report = None;

    match &prepared.layout {
        Layout::Lightmap {
            width,
            height,
            uv_set,
            overlapping_texels,
            uv_degenerate_triangles,
            ..
        } => {
            if *overlapping_texels > 0 {
                warnings.push(format!(
                    "{overlapping_texels} texels are claimed by triangles that overlap in UV set {uv_set}: \
                     their values belong to one of the surfaces only (give the scene a lightmap UV set, or use --per-vertex)"
                ));
            }
            let mut map = lightmap_image(&prepared.layout, est, rgb)
                .ok_or_else(|| Error::InvalidArgument("no lightmap".into()))?;
            dilate(&mut map, opts.dilate);
            let pages = prepared.uv.as_ref().map_or(1, |u| u.pages);
            let page_maps = split_pages(&map, pages);
            for (k, page) in page_maps.iter().enumerate() {
                let name = page_name("lightmap", k, pages, "exr");
                exr::write_lightmap(&path(&name), page)?;
                outputs.push(name);
            }
            let bake = match &prepared.atlas {
                Some(g) => GlbBake::Pages {
                    stacked: &map,
                    pages,
                    page_of_tri: &g.page_of_tri,
                    uv_set: *uv_set,
                },
                None => GlbBake::Lightmap {
                    map: &map,
                    uv_set: *uv_set,
                },
            };
            glb::write_glb(&path("scene.glb"), mesh, &bake)?;
            outputs.push("scene.glb".into());
            if opts.preview {
                for (k, page) in page_maps.iter().enumerate() {
                    let name = page_name("lightmap", k, pages, "png");
                    png::write_lightmap_preview(&path(&name), page)?;
                    outputs.push(name);
                }
                let shade = LightmapShade {
                    mesh,
                    map: &map,
                    uv_set: *uv_set,
                };
                let img = render::render(tracer, mesh, &shade, RENDER_SIZE.0, RENDER_SIZE.1);
                png::write_rgb8(&path("render.png"), RENDER_SIZE.0, RENDER_SIZE.1, &img)?;
                outputs.push("render.png".into());
                if let Some(lit_rgb) = &map.rgb {
                    png::write_lit_preview(&path("lightmap-lit.png"), &map)?;
                    outputs.push("lightmap-lit.png".into());
                    let exposure = exposure_for(
                        lit_rgb
                            .iter()
                            .zip(&map.coverage)
                            .filter(|(_, c)| **c > 0.0)
                            .map(|(v, _)| *v),
                    );
                    let shade = LitLightmapShade {
                        mesh,
                        map: &map,
                        uv_set: *uv_set,
                        exposure,
                    };
                    let img = render::render(tracer, mesh, &shade, RENDER_SIZE.0, RENDER_SIZE.1);
                    png::write_rgb8(&path("render-lit.png"), RENDER_SIZE.0, RENDER_SIZE.1, &img)?;
                    outputs.push("render-lit.png".into());
                }
            }
            if let Some(why) = prepared.uv.as_ref().and_then(|u| u.why.as_ref()) {
                warnings.push(format!(
                    "{why}; generated lightmap UVs instead (--uv-set N forces a file set)"
                ));
            }
            let page_texels = f64::from(*width) * f64::from(*height);
            lightmap_report = Some(LightmapReport {
                width: *width,
                height: *height / pages.max(1),
                uv_set: *uv_set,
                covered_texels: prepared.patches.len(),
                overlapping_texels: *overlapping_texels,
                uv_degenerate_triangles: *uv_degenerate_triangles,
                dilate: opts.dilate,
                uv_source: prepared.uv.as_ref().map_or("file", |u| u.source).into(),
                pages,
                charts: prepared.uv.as_ref().and_then(|u| u.charts),
                utilisation: prepared.patches.len() as f64 / page_texels.max(1.0),
                texel_size: prepared.uv.as_ref().map_or(0.0, |u| u.texel_size),
                out_of_range_triangles: prepared
                    .uv
                    .as_ref()
                    .map_or(0, |u| u.out_of_range_triangles),
            });
        }
        Layout::Vertex { normals } => {
            vertices::write_csv(&path("vertices.csv"), mesh, normals, &w, rgb)?;
            vertices::write_ply(&path("vertices.ply"), mesh, normals, &w, rgb)?;
            glb::write_glb(
                &path("scene.glb"),
                mesh,
                &GlbBake::Vertex {
                    w: &w,
                    normals,
                    rgb,
                },
            )?;
            outputs.extend([
                "vertices.csv".into(),
                "vertices.ply".into(),
                "scene.glb".into(),
            ]);
            if opts.preview {
                let shade = VertexShade { mesh, w: &w };
                let img = render::render(tracer, mesh, &shade, RENDER_SIZE.0, RENDER_SIZE.1);
                png::write_rgb8(&path("render.png"), RENDER_SIZE.0, RENDER_SIZE.1, &img)?;
                outputs.push("render.png".into());
                if let Some(rgb) = rgb {
                    let exposure = exposure_for(rgb.iter().copied());
                    let shade = LitVertexShade {
                        mesh,
                        rgb,
                        exposure,
                    };
                    let img = render::render(tracer, mesh, &shade, RENDER_SIZE.0, RENDER_SIZE.1);
                    png::write_rgb8(&path("render-lit.png"), RENDER_SIZE.0, RENDER_SIZE.1, &img)?;
                    outputs.push("render-lit.png".into());
                }
            }
        }
    }
    let mut params = serde_json::json!({ "bake": serde_json::to_value(opts.params.result_defining()).unwrap_or_default() });
    if let Some(obj) = params.as_object_mut() {
        obj.insert("dilate".into(), opts.dilate.into());
        if let Layout::Lightmap {
            overlapping_texels,
            uv_degenerate_triangles,
            ..
        } = &prepared.layout
        {
            obj.insert("overlapping_texels".into(), (*overlapping_texels).into());
            obj.insert(
                "uv_degenerate_triangles".into(),
                (*uv_degenerate_triangles).into(),
            );
            // What `relight` needs to generate the same atlas again.
            if prepared.atlas.is_some() {
                let r = opts.uv_request();
                obj.insert("uv_source".into(), "generated".into());
                obj.insert("texel_size".into(), r.texel_size.into());
            }
        }
    }
    cache::write(
        &path("obscurance.cache"),
        &make_cache(mesh, prepared, est, params.clone()),
    )?;
    outputs.push("obscurance.cache".into());
    outputs.push("report.json".into());

    let samples: Vec<u32> = est.iter().map(|e| e.samples).collect();
    let lmax = opts.params.lmax_for(mesh);
    if let Some(obj) = params.as_object_mut() {
        obj.insert("lmax_used".into(), lmax.into());
        // What ran, besides what decides the numbers.
        obj.insert("threads".into(), opts.params.threads.into());
        obj.insert("tile_size".into(), opts.params.tile_size.into());
    }
    Ok(Report {
        obscurance_version: env!("CARGO_PKG_VERSION").into(),
        scene: mesh.path.display().to_string(),
        scene_hash: format!("{:016x}", mesh.file_hash),
        triangles: mesh.triangle_count(),
        triangles_read: mesh.stats.triangles_read,
        degenerate_triangles_dropped: mesh.stats.degenerate_dropped,
        vertices: mesh.vertex_count(),
        mode: match prepared.layout {
            Layout::Lightmap { .. } => "lightmap".into(),
            Layout::Vertex { .. } => "vertex".into(),
        },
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
        skipped: SkipReport {
            patches_no_normal: stats.patches_skipped_no_normal,
            patches_open: stats.patches_skipped_open,
            rays_skipped_open: stats.rays_skipped_open,
            shadow_rays_skipped: lit.map_or(0, |l| l.stats.rays_skipped()),
            shadow_tiles_skipped: lit.map_or(0, |l| l.stats.tiles_skipped),
            ..SkipReport::default()
        },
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
        relit_from: None,
    })
}

/// `lightmap.exr` for one page, `lightmap-K.exr` for page K of several.
fn page_name(stem: &str, k: usize, pages: u32, ext: &str) -> String {
    if pages > 1 {
        format!("{stem}-{k}.{ext}")
    } else {
        format!("{stem}.{ext}")
    }
}

/// Cut a map of `pages` pages stacked vertically into the pages (one page: itself).
fn split_pages(map: &Lightmap, pages: u32) -> Vec<Lightmap> {
    if pages <= 1 {
        return vec![map.clone()];
    }
    let h = map.height / pages;
    let n = map.width as usize * h as usize;
    (0..pages as usize)
        .map(|k| Lightmap {
            width: map.width,
            height: h,
            w: map.w[k * n..(k + 1) * n].to_vec(),
            coverage: map.coverage[k * n..(k + 1) * n].to_vec(),
            rgb: map.rgb.as_ref().map(|c| c[k * n..(k + 1) * n].to_vec()),
        })
        .collect()
}

/// The cache record of a traced bake.
pub fn make_cache(
    mesh: &Mesh,
    prepared: &Prepared,
    est: &[Estimate],
    params: serde_json::Value,
) -> Cache {
    let p = &prepared.patches;
    // Absolute, so `relight` finds the scene from any working directory.
    let scene = std::fs::canonicalize(&mesh.path).unwrap_or_else(|_| mesh.path.clone());
    Cache {
        scene_path: scene.display().to_string(),
        scene_hash: mesh.file_hash,
        shift: mesh.shift.to_array(),
        params,
        layout: match &prepared.layout {
            Layout::Vertex { .. } => CacheLayout::Vertex {
                vertices: mesh.vertex_count() as u32,
            },
            Layout::Lightmap {
                width,
                height,
                uv_set,
                texel,
                ..
            } => CacheLayout::Lightmap {
                width: *width,
                height: *height,
                uv_set: *uv_set as u32,
                texel: texel.clone(),
            },
        },
        positions: p.iter().map(|q| q.position.to_array()).collect(),
        normals: p.iter().map(|q| q.normal.to_array()).collect(),
        tris: p.iter().map(|q| q.tri.unwrap_or(u32::MAX)).collect(),
        w: est.iter().map(|e| e.w as f32).collect(),
        stderr: est.iter().map(|e| e.stderr as f32).collect(),
        samples: est.iter().map(|e| e.samples).collect(),
    }
}

struct VertexShade<'a> {
    mesh: &'a Mesh,
    w: &'a [f32],
}

impl Shade for VertexShade<'_> {
    fn shade(&self, tri: u32, b: [f32; 3]) -> [f32; 3] {
        let idx = self.mesh.indices()[tri as usize];
        let v = (0..3).map(|k| self.w[idx[k] as usize] * b[k]).sum::<f32>();
        [v; 3]
    }
}

struct LightmapShade<'a> {
    mesh: &'a Mesh,
    map: &'a Lightmap,
    uv_set: usize,
}

impl Shade for LightmapShade<'_> {
    fn shade(&self, tri: u32, b: [f32; 3]) -> [f32; 3] {
        let (u, v) = interp_uv(self.mesh, self.uv_set, tri, b);
        [bilinear(self.map.width, self.map.height, |k| self.map.w[k], u, v); 3]
    }
}

/// Bilinear lookup at UV (u, v) of a `width × height` texel function, as a GPU samples a
/// lightmap (clamp to edge).
fn bilinear(width: u32, height: u32, at: impl Fn(usize) -> f32, u: f32, v: f32) -> f32 {
    let (w, h) = (i64::from(width), i64::from(height));
    let x = u * width as f32 - 0.5;
    let y = v * height as f32 - 0.5;
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let px = |xi: i64, yi: i64| at((yi.clamp(0, h - 1) * w + xi.clamp(0, w - 1)) as usize);
    let (x0, y0) = (x0 as i64, y0 as i64);
    let top = px(x0, y0) * (1.0 - fx) + px(x0 + 1, y0) * fx;
    let bot = px(x0, y0 + 1) * (1.0 - fx) + px(x0 + 1, y0 + 1) * fx;
    top * (1.0 - fy) + bot * fy
}

/// Exposure for lit previews: the 95th percentile of luminance maps to 0.9, so a bright light
/// does not wash out the image. Documented in README (previews are for people, not data).
fn exposure_for(values: impl Iterator<Item = [f32; 3]>) -> f32 {
    let mut lum: Vec<f32> = values
        .map(|c| 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2])
        .filter(|l| l.is_finite())
        .collect();
    if lum.is_empty() {
        return 1.0;
    }
    let k = (lum.len() - 1) * 95 / 100;
    let (_, p95, _) = lum.select_nth_unstable_by(k, f32::total_cmp);
    if *p95 > 0.0 { 0.9 / *p95 } else { 1.0 }
}

struct LitVertexShade<'a> {
    mesh: &'a Mesh,
    rgb: &'a [[f32; 3]],
    exposure: f32,
}

impl Shade for LitVertexShade<'_> {
    fn shade(&self, tri: u32, b: [f32; 3]) -> [f32; 3] {
        let idx = self.mesh.indices()[tri as usize];
        [0, 1, 2].map(|c| {
            (0..3)
                .map(|k| self.rgb[idx[k] as usize][c] * b[k])
                .sum::<f32>()
                * self.exposure
        })
    }
}

struct LitLightmapShade<'a> {
    mesh: &'a Mesh,
    map: &'a Lightmap,
    uv_set: usize,
    exposure: f32,
}

impl Shade for LitLightmapShade<'_> {
    fn shade(&self, tri: u32, b: [f32; 3]) -> [f32; 3] {
        let (u, v) = interp_uv(self.mesh, self.uv_set, tri, b);
        let Some(rgb) = &self.map.rgb else {
            return [0.0; 3];
        };
        [0, 1, 2]
            .map(|c| bilinear(self.map.width, self.map.height, |k| rgb[k][c], u, v) * self.exposure)
    }
}

fn interp_uv(mesh: &Mesh, uv_set: usize, tri: u32, b: [f32; 3]) -> (f32, f32) {
    let uvs = &mesh.uv_sets[uv_set];
    let idx = mesh.indices()[tri as usize];
    let (mut u, mut v) = (0.0, 0.0);
    for k in 0..3 {
        u += uvs[idx[k] as usize][0] * b[k];
        v += uvs[idx[k] as usize][1] * b[k];
    }
    (u, v)
}
