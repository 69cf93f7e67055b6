//! Bake parameters, with named presets.

use crate::error::{Error, Result};
use crate::model::Rho;
use crate::sampling::{Sampler, MAX_SAMPLES};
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
    /// Seed of every sample sequence; with the patch id and sample index it fixes each ray.
    pub seed: u64,
    /// Owen-scrambled Sobol (default) or pseudo-random.
    pub sampler: Sampler,
    /// Worker threads; 0 uses every core.
    pub threads: usize,
    /// Patches per scheduling tile. Changes speed, never results.
    pub tile_size: usize,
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
        }
    }

    /// Final quality: 1024 samples per patch (standard error ≲ 0.005 on typical scenes).
    pub fn production() -> Self {
        BakeParams {
            samples: 1024,
            ..BakeParams::preview()
        }
    }

    /// Check ranges; every failure names the option.
    pub fn validate(&self) -> Result<()> {
        if let Some(l) = self.lmax {
            if !(l.is_finite() && l > 0.0) {
                return Err(Error::InvalidArgument(format!("--lmax must be a finite distance > 0, got {l}")));
            }
        }
        if self.samples == 0 || self.samples > MAX_SAMPLES {
            return Err(Error::InvalidArgument(format!(
                "--samples must be between 1 and {MAX_SAMPLES}, got {}",
                self.samples
            )));
        }
        if let Rho::Exp { tau } = self.rho {
            if !(tau.is_finite() && tau > 0.0) {
                return Err(Error::InvalidArgument(format!("--tau must be a finite distance > 0, got {tau}")));
            }
        }
        Ok(())
    }

    /// L_max for this mesh.
    pub fn lmax_for(&self, mesh: &Mesh) -> f64 {
        self.lmax.unwrap_or_else(|| DEFAULT_LMAX_FRACTION * mesh.diagonal())
    }
}
