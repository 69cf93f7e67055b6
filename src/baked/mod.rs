//! What a bake produced, as one value: [`Baked`] (the patch layout, the patches, one estimate
//! each, the parameters that decided them, and the [`Counters`] of the trace). Every workflow
//! passes it on: the writers take it, the cache stores it, shards are [`Baked::select`]ions of
//! it and a merge [`Baked::scatter`]s them back. Also the parameters that decide a bake
//! ([`BakeParams`]).
//!
//! May use: `error`, `model`, `scene`, `patch`, `sampling` (plain data only).

mod params;

pub use params::{BakeParams, DEFAULT_LMAX_FRACTION};

use crate::error::{Error, Result};
use crate::model::Estimate;
use crate::model::extras::Extra;
use crate::patch::{Layout, Patch, Prepared};
use serde::{Deserialize, Serialize};

/// Counts of a trace. They add up: tiles into a bake, shards into a merge.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Counters {
    pub patches: u64,
    pub rays_traced: u64,
    /// Patches with no normal (a vertex no triangle uses): w = 1, no rays.
    pub patches_skipped_no_normal: u64,
    /// Patches with no geometry above their plane within L_max: w = 1 exactly, no rays.
    pub patches_skipped_open: u64,
    /// Rays the open patches would have taken at the fixed sample count after the first batch
    /// (traced before the exact test, see `bake`).
    pub rays_skipped_open: u64,
    /// Seconds spent tracing (summed, for shards).
    #[serde(default)]
    pub trace_seconds: f64,
    /// With bent normals: patches with no open direction (their bent normal is their normal).
    #[serde(default)]
    pub patches_no_open_direction: u64,
    /// Twins: patches with the same position, normal, triangle and key as an earlier one (a
    /// UV seam's split vertices), given its estimate without rays of their own.
    #[serde(default)]
    pub patches_skipped_twin: u64,
    /// Rays the twins would have traced.
    #[serde(default)]
    pub rays_skipped_twin: u64,
}

impl Counters {
    pub fn mrays_per_s(&self) -> f64 {
        if self.trace_seconds > 0.0 {
            self.rays_traced as f64 / self.trace_seconds / 1e6
        } else {
            0.0
        }
    }
}

impl std::ops::AddAssign<&Counters> for Counters {
    fn add_assign(&mut self, o: &Counters) {
        self.patches += o.patches;
        self.rays_traced += o.rays_traced;
        self.patches_skipped_no_normal += o.patches_skipped_no_normal;
        self.patches_skipped_open += o.patches_skipped_open;
        self.rays_skipped_open += o.rays_skipped_open;
        self.trace_seconds += o.trace_seconds;
        self.patches_no_open_direction += o.patches_no_open_direction;
        self.patches_skipped_twin += o.patches_skipped_twin;
        self.rays_skipped_twin += o.rays_skipped_twin;
    }
}

/// The result of a bake, by patch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Baked {
    pub layout: Layout,
    pub patches: Vec<Patch>,
    /// One per patch.
    pub estimates: Vec<Estimate>,
    /// [`BakeParams::result_defining`] of the bake.
    pub params: BakeParams,
    pub stats: Counters,
    /// With `--bent-normals` or `--albedo`: one per patch ([`crate::model::extras`]).
    #[serde(default)]
    pub extras: Option<Vec<Extra>>,
}

impl Baked {
    /// A prepared scene with its estimates.
    pub fn new(
        prepared: Prepared,
        estimates: Vec<Estimate>,
        params: &BakeParams,
        stats: Counters,
    ) -> Baked {
        Baked {
            layout: prepared.layout,
            patches: prepared.patches,
            estimates,
            params: params.result_defining(),
            stats,
            extras: None,
        }
    }

    /// This bake with the traced extras (`None` when the bake took none).
    pub fn with_extras(mut self, extras: Option<Vec<Extra>>) -> Baked {
        self.extras = extras;
        self
    }

    /// The bent normals per patch, when they were baked.
    pub fn bent(&self) -> Option<Vec<[f32; 3]>> {
        let x = self.extras.as_ref().filter(|_| self.params.bent_normals)?;
        Some(x.iter().map(|e| e.bent).collect())
    }

    /// W_r, W_g, W_b per patch, when they were baked.
    pub fn albedo(&self) -> Option<Vec<[f32; 3]>> {
        let x = self.extras.as_ref().filter(|_| self.params.albedo)?;
        Some(x.iter().map(|e| e.albedo).collect())
    }

    /// w per patch as the outputs store it (f32).
    pub fn w(&self) -> Vec<f32> {
        self.estimates.iter().map(|e| e.w as f32).collect()
    }

    /// Patches `ids` of this bake, in that order (a shard's part). Counters are not split:
    /// the part keeps none.
    pub fn select(&self, ids: &[u32]) -> Baked {
        Baked {
            layout: self.layout.select(ids),
            patches: ids.iter().map(|&i| self.patches[i as usize]).collect(),
            estimates: ids.iter().map(|&i| self.estimates[i as usize]).collect(),
            params: self.params.clone(),
            stats: Counters::default(),
            extras: self
                .extras
                .as_ref()
                .map(|x| ids.iter().map(|&i| x[i as usize]).collect()),
        }
    }

    /// Put `part` (a [`select`](Baked::select)ion of patches `ids`) back: its estimates go
    /// to their patches and its counters are added. Fails naming the first patch of `part`
    /// that is not the patch it claims to be (another scene or split).
    pub fn scatter(&mut self, ids: &[u32], part: &Baked) -> Result<()> {
        if part.patches.len() != ids.len() || part.estimates.len() != ids.len() {
            return Err(Error::Invalid {
                param: "part",
                reason: format!("{} patches for {} ids", part.patches.len(), ids.len()),
            });
        }
        let want = self.layout.select(ids);
        let texel_of = |l: &Layout| match l {
            Layout::Lightmap { texel, .. } => Some(texel.clone()),
            Layout::Vertex { .. } => None,
        };
        let (wt, pt) = (texel_of(&want), texel_of(&part.layout));
        if wt.is_some() != pt.is_some() {
            return Err(Error::Invalid {
                param: "part",
                reason: "it has another layout than the bake".into(),
            });
        }
        for (k, &id) in ids.iter().enumerate() {
            let p = &self.patches[id as usize];
            let q = &part.patches[k];
            let same = p.position == q.position
                && p.normal == q.normal
                && wt
                    .as_ref()
                    .zip(pt.as_ref())
                    .is_none_or(|(a, b)| a[k] == b[k]);
            if !same {
                return Err(Error::Invalid {
                    param: "part",
                    reason: format!(
                        "its patch {k} is not patch {id} of the scene (baked from another scene or split)"
                    ),
                });
            }
            self.estimates[id as usize] = part.estimates[k];
            if let Some(theirs) = part.extras.as_ref() {
                let n = self.patches.len();
                self.extras.get_or_insert_with(|| vec![Extra::default(); n])[id as usize] =
                    theirs[k];
            }
        }
        self.stats += &part.stats;
        Ok(())
    }
}
