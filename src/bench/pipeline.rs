//! Pipeline efficiency: `bake::trace_patches` against the raw batch kernel on exactly the
//! rays it traces, per backend.
//!
//! The patches are the kernel set's origins ([`super::surface_patches`]) at
//! [`pipeline_samples`] samples each: at least 4.2M rays in a full run (16384 × 256), 1M with
//! `--quick` (1024 × 1024), so the bake's set-up (patch keys, Morton order, tiles) is measured
//! but does not dominate. A scene with fewer origins (the Cornell box's 3144 triangles) gets
//! more samples per patch to reach that count. The kernel's rays are generated the way the
//! bake generates them (the bake's patch keys, origins, frames and Sobol sequences), so both
//! sides trace the same rays; the kernel side is a timed loop of batch calls over a prepared
//! array (`closest_batch` / `occluded_batch`, the calls of the kernel table), the bake side is
//! the whole `trace_patches` call, which hands each chunk to the backend as one origin and its
//! directions (`distances_from` / `occluded_from`: no rays built, no origins compared).

use super::kernels::{Query, trace_once};
use super::*;

/// Samples per patch in the pipeline run over `patches` origins: 256 on the full run's 16384
/// origins, 1024 on the quick run's 1024, doubled until the row has as many rays as a full
/// scene's (4.2M; 1M quick), at most 16384. At 805k rays (3144 × 256) the Cornell box's row
/// took 20–40 ms and its efficiency moved between 0.70 and 0.92 from run to run.
pub fn pipeline_samples(quick: bool, patches: usize) -> u32 {
    let (mut samples, rays) = if quick {
        (1024u32, 1usize << 20)
    } else {
        (256, 1 << 22)
    };
    while patches.saturating_mul(samples as usize) < rays && samples < 16384 {
        samples *= 2;
    }
    samples
}

/// End-to-end `bake::trace_patches` against the raw kernel on the same rays.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PipelineRow {
    pub scene: String,
    /// The scene file measured (absolute when it could be resolved); `null` for the
    /// procedural scene. Extends the schema: `scene` stays its name (the file stem).
    pub scene_path: Option<String>,
    pub backend: String,
    pub threads: usize,
    pub rays: u64,
    pub bake_mrays_per_s: f64,
    pub kernel_mrays_per_s: f64,
    /// bake / kernel (1 = no overhead).
    pub efficiency: f64,
    /// Patches traced (the kernel set's origins).
    pub patches: usize,
    /// Samples per patch.
    pub samples_per_patch: u32,
    /// The kernel query both sides run: `closest` (ρ needs the distance) or `occluded` (step).
    pub query: String,
}

/// `trace_patches` (`samples` Sobol samples per patch, no skipping, all threads,
/// timed as a whole call) against each available backend's batch kernel on exactly the rays
/// it traces, all threads; best of `reps` each, the two sides alternated.
pub(super) fn pipeline(
    s: &BenchScene,
    patches: &[Patch],
    samples: u32,
    reps: usize,
) -> Result<Vec<PipelineRow>> {
    let mesh = &s.mesh;
    let params = BakeParams {
        samples,
        sampler: Sampler::Sobol,
        seed: SEED,
        skip_open: false,
        ..s.params.clone()
    };
    let keys = crate::patch::patch_keys(mesh, patches).keys;
    let rays = keyed_patch_rays(mesh, patches, &keys, samples, Sampler::Sobol, SEED);
    let query = if params.rho.needs_distance() {
        Query::Closest
    } else {
        Query::Occluded
    };
    let threads = rayon::current_num_threads();
    let p = if threads > 1 {
        Some(pool(threads)?)
    } else {
        None
    };
    let mut rows = Vec::new();
    for kind in be::available() {
        let tracer = be::build(kind, mesh)?;
        // The two sides alternate, rep by rep (kernel first, then bake first, ...), so a
        // machine whose speed drifts during the row (a shared host's) slows both alike and
        // the ratio stays a ratio of neighbours.
        let (mut kernel_best, mut bake_best) = (f64::INFINITY, f64::INFINITY);
        let mut traced = 0;
        for rep in 0..reps.max(1) {
            for side in [rep % 2, 1 - rep % 2] {
                if side == 0 {
                    let (k, _) =
                        trace_once(tracer.as_ref(), &rays, s.t_max(), query, false, p.as_ref());
                    kernel_best = kernel_best.min(k);
                } else {
                    let start = Instant::now();
                    let out = bake::trace_patches(
                        tracer.as_ref(),
                        mesh,
                        patches,
                        &params,
                        &Control::default(),
                    )?;
                    bake_best = bake_best.min(start.elapsed().as_secs_f64());
                    traced = out.stats.rays_traced;
                }
            }
        }
        if traced != rays.len() as u64 {
            return Err(Error::InvalidArgument(format!(
                "bench: the bake traced {traced} rays where the kernel set has {}",
                rays.len()
            )));
        }
        let bake_m = traced as f64 / bake_best.max(1e-12) / 1e6;
        let kernel_m = rays.len() as f64 / kernel_best.max(1e-12) / 1e6;
        rows.push(PipelineRow {
            scene: s.name.clone(),
            scene_path: s.path.clone(),
            backend: tracer.name().into(),
            threads,
            rays: traced,
            bake_mrays_per_s: bake_m,
            kernel_mrays_per_s: kernel_m,
            efficiency: bake_m / kernel_m,
            patches: patches.len(),
            samples_per_patch: samples,
            query: match query {
                Query::Closest => "closest",
                Query::Occluded => "occluded",
            }
            .into(),
        });
    }
    Ok(rows)
}
