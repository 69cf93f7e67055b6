//! Bake parameters, with named presets.

use crate::error::{Error, Result};
use crate::model::Rho;
use crate::sampling::{MAX_SAMPLES, Sampler};
use crate::scene::Mesh;

/// `--lmax` default: this fraction of the scene's bounding-box diagonal. The paper used L_max of
/// 15–25 patch sizes in rooms 500–700 patches across (≈ 1/30 of the diameter); a tenth suits the
/// single objects and small rooms a baker is usually given, and still shows contact shadows.
pub const DEFAULT_LMAX_FRACTION: f64 = 0.1;

/// Everything that decides a bake's numbers.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BakeParams {
    /// L_max in scene units: the distance beyond which geometry no longer obscures. `None`
    /// means [`DEFAULT_LMAX_FRACTION`] × the scene's bounding-box diagonal.
    pub lmax: Option<f64>,
    /// The mapping ρ(L).
    pub rho: Rho,
    /// Sample directions per patch (a cap when adaptive sampling is on).
    pub samples: u32,
    /// Seed of every sample sequence; with the patch key ([`crate::patch::patch_keys`]) and sample index it fixes each ray.
    pub seed: u64,
    /// Owen-scrambled Sobol (default) or pseudo-random.
    pub sampler: Sampler,
    /// Worker threads; 0 uses every core.
    pub threads: usize,
    /// Patches per scheduling tile. Changes speed, never results.
    pub tile_size: usize,
    /// Adaptive sampling: the standard error of w each patch should reach, sampling in rounds
    /// growing by √2 from `min_samples` up to `samples`. `None`: exactly `samples` per patch.
    #[serde(default)]
    pub error: Option<f64>,
    /// The first round of adaptive sampling (a multiple of the QMC replicates works best).
    #[serde(default = "default_min_samples")]
    pub min_samples: u32,
    /// Give w = 1 with no rays to patches that provably see no geometry above their plane
    /// within L_max (an exact test). Never changes a result, only the rays spent.
    #[serde(default = "default_true")]
    pub skip_open: bool,
    /// Also estimate each patch's bent normal ([`crate::model::extras`]).
    #[serde(default)]
    pub bent_normals: bool,
    /// Also estimate the colour-bleeding obscurance W_r, W_g, W_b ([`crate::model::extras`]).
    #[serde(default)]
    pub albedo: bool,
}

fn default_min_samples() -> u32 {
    64
}

fn default_true() -> bool {
    true
}

impl Default for BakeParams {
    fn default() -> Self {
        BakeParams::production()
    }
}

impl BakeParams {
    /// Quick look: 64 samples per patch.
    pub fn preview() -> Self {
        BakeParams {
            lmax: None,
            rho: Rho::Linear,
            samples: 64,
            seed: 0,
            sampler: Sampler::Sobol,
            threads: 0,
            tile_size: 64,
            error: None,
            min_samples: default_min_samples(),
            skip_open: true,
            bent_normals: false,
            albedo: false,
        }
    }

    /// Final quality: 1024 samples per patch (standard error ≲ 0.005 on typical scenes).
    pub fn production() -> Self {
        BakeParams {
            samples: 1024,
            ..BakeParams::preview()
        }
    }

    /// Check ranges; every failure names the parameter ([`Error::Invalid`]).
    pub fn validate(&self) -> Result<()> {
        if let Some(l) = self.lmax
            && !(l.is_finite() && l > 0.0)
        {
            return Err(Error::invalid(
                "lmax",
                format!("must be a finite distance > 0, got {l}"),
            ));
        }
        if self.samples == 0 || self.samples > MAX_SAMPLES {
            return Err(Error::invalid(
                "samples",
                format!("must be between 1 and {MAX_SAMPLES}, got {}", self.samples),
            ));
        }
        if let Some(e) = self.error
            && !(e.is_finite() && e > 0.0)
        {
            return Err(Error::invalid(
                "error",
                format!("must be a finite standard error > 0, got {e}"),
            ));
        }
        if self.min_samples == 0 {
            return Err(Error::invalid("min_samples", "must be at least 1"));
        }
        self.rho.validate()
    }

    /// The parameters that decide the numbers: threads, tile size and skipping open patches
    /// never change a result, so they are set to fixed values here. Caches and shard manifests
    /// record this form.
    pub fn result_defining(&self) -> BakeParams {
        BakeParams {
            threads: 0,
            tile_size: 0,
            skip_open: true,
            ..self.clone()
        }
    }

    /// Whether the bake takes the extras path (closest hits, [`crate::model::extras`]).
    pub fn wants_extras(&self) -> bool {
        self.bent_normals || self.albedo
    }

    /// L_max for this mesh.
    pub fn lmax_for(&self, mesh: &Mesh) -> f64 {
        self.lmax
            .unwrap_or_else(|| DEFAULT_LMAX_FRACTION * mesh.diagonal())
    }
}
