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
