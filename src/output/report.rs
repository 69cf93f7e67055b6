//! `report.json`: what a bake did, for people and for tools. Fields are only ever added.
//!
//! May use: `error`, `model` (counters).

use crate::baked::Counters;
use crate::error::Result;
use crate::model::light::ShadowStats;
use serde::Serialize;
use std::path::Path;

/// The whole report of one scene's bake.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Report {
    pub obscurance_version: String,
    pub scene: String,
    /// FNV-1a 64 of the scene file, hex.
    pub scene_hash: String,
    pub triangles: usize,
    pub triangles_read: usize,
    pub degenerate_triangles_dropped: usize,
    pub vertices: usize,
    /// Closed parts wound inside out in a file without normals
    /// ([`crate::patch::inside_out_parts`]; a warning names them).
    pub inside_out_parts: usize,
    /// `lightmap` or `vertex`.
    pub mode: String,
    pub lightmap: Option<LightmapReport>,
    pub params: serde_json::Value,
    pub backend: BackendReport,
    pub patches: u64,
    /// Obscurance rays traced.
    pub rays_traced: u64,
    /// Shadow rays, when lights were given.
    pub shadow: Option<ShadowStats>,
    pub skipped: SkipReport,
    pub samples_per_patch: SampleReport,
    /// Seconds per phase.
    pub timings: Timings,
    /// Trace-phase throughput.
    pub mrays_per_s: f64,
    /// Files written, relative to the output directory.
    pub outputs: Vec<String>,
    pub warnings: Vec<String>,
    /// The cache this report's lighting was recomputed from (`relight`), if any.
    pub relit_from: Option<String>,
    /// Patches whose geometry key equalled another's and were re-keyed by rank
    /// ([`crate::patch::patch_keys`]).
    pub patch_key_collisions: u64,
    /// What an incremental update (`bake --update`) reused and re-traced.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub update: Option<UpdateReport>,
    /// The baked w over all patches.
    pub w: ValueRange,
    /// The lit result split into its terms, when lights were given.
    pub lighting: Option<LightingReport>,
    /// With `--bent-normals`: what the bent normals are.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bent_normals: Option<BentReport>,
    /// With `--albedo`: the colour-bleeding obscurance per channel (W_r, W_g, W_b).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub albedo: Option<[ValueRange; 3]>,
}

/// `bent_normals` of the report.
#[derive(Clone, Debug, Default, Serialize)]
pub struct BentReport {
    /// Patches with no open direction (every sample blocked with ρ = 0): their bent normal is
    /// their own normal.
    pub patches_no_open_direction: u64,
    /// Mean angle between the bent normal and the patch normal over the traced patches, degrees.
    pub mean_tilt_degrees: f64,
}

/// Least, greatest and mean of a set of values (0 for an empty set).
#[derive(Clone, Debug, Default, Serialize)]
pub struct ValueRange {
    pub min: f64,
    pub max: f64,
    pub mean: f64,
}

impl ValueRange {
    /// The range of the finite values among `values`.
    pub fn of(values: impl Iterator<Item = f64>) -> ValueRange {
        let (mut lo, mut hi, mut sum, mut n) = (f64::INFINITY, f64::NEG_INFINITY, 0.0, 0usize);
        for v in values.filter(|v| v.is_finite()) {
            lo = lo.min(v);
            hi = hi.max(v);
            sum += v;
            n += 1;
        }
        if n == 0 {
            return ValueRange::default();
        }
        ValueRange {
            min: lo,
            max: hi,
            mean: sum / n as f64,
        }
    }
}

/// Per channel (RGB), the least and greatest value over the patches.
#[derive(Clone, Debug, Default, Serialize)]
pub struct RgbRange {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

/// The lit result I(P) = (I_A + I_S)·w + I_S of eq. (5) split into its two terms, so a user
/// sees what the lights add. Intensities are in the scene's units: a point light of intensity
/// I at distance r (scene units) adds I·cos α / r² to I_S.
#[derive(Clone, Debug, Default, Serialize)]
pub struct LightingReport {
    /// The ambient term I_A·w.
    pub ambient_term: RgbRange,
    /// The direct term I_S·(1 + w) = I(P) − I_A·w.
    pub direct_term: RgbRange,
    /// The greatest ratio direct / ambient term over patches and channels where the ambient
    /// term is positive (`None` when it is nowhere positive): below 0.01 the lights add less
    /// than 1% anywhere.
    pub direct_over_ambient_max: Option<f64>,
    /// The factor `render-lit.png` and `lightmap-lit.png` scale I(P) by before clamping to 1
    /// and sRGB-encoding (the 95th percentile of luminance maps to 0.9).
    pub preview_exposure: f64,
    /// The same exposure in stops (log2 of the factor).
    pub preview_exposure_stops: f64,
}

impl LightingReport {
    /// The terms of per-patch lit results `rgb` for per-patch `w` and ambient `ambient`.
    pub fn new(w: &[f32], rgb: &[[f32; 3]], ambient: [f64; 3], exposure: f32) -> LightingReport {
        let mut amb = RgbRange {
            min: [f64::INFINITY; 3],
            max: [f64::NEG_INFINITY; 3],
        };
        let mut dir = amb.clone();
        let mut ratio: Option<f64> = None;
        for (&wp, c) in w.iter().zip(rgb) {
            for k in 0..3 {
                let a = ambient[k] * f64::from(wp);
                // Non-negative by eq. (5); f32 rounding of I(P) can leave −1e-8.
                let d = (f64::from(c[k]) - a).max(0.0);
                if !(a.is_finite() && d.is_finite()) {
                    continue;
                }
                amb.min[k] = amb.min[k].min(a);
                amb.max[k] = amb.max[k].max(a);
                dir.min[k] = dir.min[k].min(d);
                dir.max[k] = dir.max[k].max(d);
                // f32 rounding of I(P) leaves |d| ~ 1e-7·a where the lights add nothing.
                if a > 0.0 {
                    let r = (d / a).max(0.0);
                    ratio = Some(ratio.map_or(r, |m| m.max(r)));
                }
            }
        }
        for r in [&mut amb, &mut dir] {
            for k in 0..3 {
                if r.min[k] > r.max[k] {
                    (r.min[k], r.max[k]) = (0.0, 0.0);
                }
            }
        }
        LightingReport {
            ambient_term: amb,
            direct_term: dir,
            direct_over_ambient_max: ratio,
            preview_exposure: f64::from(exposure),
            preview_exposure_stops: f64::from(exposure).log2(),
        }
    }

    /// The warning for lights that add less than 1% to the ambient term everywhere.
    pub fn weak_lights_warning(&self) -> Option<String> {
        let r = self.direct_over_ambient_max?;
        (r < 0.01).then(|| {
            format!(
                "the lights add at most {:.3}% to the ambient term anywhere (direct term up to {:.3e},                  ambient term up to {:.3e}): light intensities are in scene units with 1/r² falloff,                  so a light r scene units away needs an intensity of about r² times the irradiance wanted",
                100.0 * r,
                self.direct_term.max.iter().copied().fold(0.0, f64::max),
                self.ambient_term.max.iter().copied().fold(0.0, f64::max),
            )
        })
    }
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct LightmapReport {
    pub width: u32,
    pub height: u32,
    pub uv_set: usize,
    pub covered_texels: usize,
    pub overlapping_texels: usize,
    pub uv_degenerate_triangles: usize,
    pub dilate: u32,
    /// `file` (a UV set of the scene) or `generated` (charts made by the bake).
    pub uv_source: String,
    /// Lightmap pages (`lightmap-K.exr` when more than one; `height` is one page's).
    pub pages: u32,
    /// Charts of a generated set (`null` for a file set).
    pub charts: Option<u32>,
    /// Covered texels over page texels.
    pub utilisation: f64,
    /// Scene units per texel (a file set's mean, from surface and UV areas).
    pub texel_size: f64,
    /// Triangles of the file set with a corner outside 0–1 (their texels outside are lost).
    pub out_of_range_triangles: usize,
    /// Texel pairs that see one surface point from the two sides of a chart seam.
    pub seam_texel_pairs: usize,
    /// Mean |w_a − w_b| over those pairs as baked, and after stitching them together.
    pub seam_difference_before: f64,
    pub seam_difference_after: f64,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct BackendReport {
    pub name: String,
    pub description: String,
    pub packet_width: usize,
}

/// What was not traced, and why.
#[derive(Clone, Debug, Default, Serialize)]
pub struct SkipReport {
    /// Patches without a normal (vertices no triangle uses): w = 1, no rays.
    pub patches_no_normal: u64,
    /// Patches with no geometry within L_max that could occlude them: w = 1, no rays.
    pub patches_open: u64,
    /// Rays those open patches would have taken at the fixed sample count.
    pub rays_skipped_open: u64,
    /// Twins (a UV seam's split vertices: same position, normal and triangle as an earlier
    /// patch), given that patch's estimate without tracing.
    pub patches_twin: u64,
    /// Rays the twins would have traced.
    pub rays_skipped_twin: u64,
    /// Shadow rays not traced: β = 1, or the light behind the patch (or its whole tile).
    pub shadow_rays_skipped: u64,
    /// (tile, light) pairs skipped whole: the light is behind every patch of the tile.
    pub shadow_tiles_skipped: u64,
}

impl SkipReport {
    /// The report's view of the trace's [`Counters`] and the lighting's [`ShadowStats`].
    pub fn new(trace: &Counters, shadow: Option<&ShadowStats>) -> SkipReport {
        SkipReport {
            patches_no_normal: trace.patches_skipped_no_normal,
            patches_open: trace.patches_skipped_open,
            rays_skipped_open: trace.rays_skipped_open,
            patches_twin: trace.patches_skipped_twin,
            rays_skipped_twin: trace.rays_skipped_twin,
            shadow_rays_skipped: shadow.map_or(0, |s| s.rays_skipped()),
            shadow_tiles_skipped: shadow.map_or(0, |s| s.tiles_skipped),
        }
    }
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct SampleReport {
    pub mean: f64,
    pub min: u32,
    pub max: u32,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct Timings {
    pub load: f64,
    pub build: f64,
    pub patches: f64,
    pub trace: f64,
    /// Shadow rays and eq. (5).
    pub light: f64,
    pub write: f64,
    pub total: f64,
}

impl Report {
    /// Write as pretty JSON, atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        let mut text = serde_json::to_string_pretty(self).unwrap_or_else(|_| "{}".into());
        text.push('\n');
        super::write_atomic(path, text.as_bytes())
    }
}

/// report.json `update`: how much of a previous bake an update reused.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct UpdateReport {
    /// The previous bake's cache.
    pub from: String,
    /// Patches whose estimate was taken from the previous bake.
    pub patches_reused: u64,
    /// Patches traced again: new or moved ones, and those within reach of a changed triangle.
    pub patches_retraced: u64,
    /// Of those, patches the previous bake had no identical patch for (new, moved, re-keyed).
    pub patches_new: u64,
    /// Triangles added plus triangles removed (a moved triangle counts once each way).
    pub triangles_changed: u64,
    pub triangles_added: u64,
    pub triangles_removed: u64,
    /// Objects (by name) whose triangles changed, were added or were removed.
    pub objects_changed: Vec<String>,
    /// Rays this update traced (as `rays_traced`).
    pub rays_traced: u64,
    /// Rays a bake traces for the reused patches (a group of twins once, and a patch skipped as
    /// open the batch before its skip): what a full bake would trace on top of `rays_traced`.
    pub rays_saved: u64,
    /// The scene's frame (bounds centre or extent) changed, so every patch's rays changed.
    pub frame_changed: bool,
    /// The patch layout (mode, lightmap size or UV set) differs from the previous bake's.
    pub layout_changed: bool,
    /// With lights: shadow rays are traced again for every patch (not only changed ones).
    pub relit_all: bool,
}
