//! Pipeline efficiency: `bake::trace_patches` against the raw batch kernel on exactly the
//! rays it traces.

use super::kernels::{Query, best_of, trace_once};
use super::*;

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
}

/// `trace_patches` (64 samples, no skipping, all threads) against the default backend's batch
/// kernel on exactly the rays it traces.
pub(super) fn pipeline(
    s: &BenchScene,
    patches: &[Patch],
    rays: &[Ray],
    reps: usize,
) -> Result<PipelineRow> {
    let mesh = &s.mesh;
    let tracer = be::build(BackendKind::Auto, mesh)?;
    let params = BakeParams {
        samples: DIRS,
        sampler: Sampler::Sobol,
        seed: SEED,
        skip_open: false,
        ..s.params.clone()
    };
    let threads = rayon::current_num_threads();
    let p = if threads > 1 {
        Some(pool(threads)?)
    } else {
        None
    };
    let (kernel, _) = best_of(reps, || {
        trace_once(
            tracer.as_ref(),
            rays,
            s.t_max(),
            Query::Closest,
            false,
            p.as_ref(),
        )
    });
    let mut bake_best = f64::INFINITY;
    let mut traced = 0;
    for _ in 0..reps.max(1) {
        let out =
            bake::trace_patches(tracer.as_ref(), mesh, patches, &params, &Control::default())?;
        bake_best = bake_best.min(out.stats.trace_seconds);
        traced = out.stats.rays_traced;
    }
    if traced != rays.len() as u64 {
        return Err(Error::InvalidArgument(format!(
            "bench: the bake traced {traced} rays where the kernel set has {}",
            rays.len()
        )));
    }
    let bake_m = traced as f64 / bake_best.max(1e-12) / 1e6;
    let kernel_m = rays.len() as f64 / kernel.max(1e-12) / 1e6;
    Ok(PipelineRow {
        scene: s.name.clone(),
        scene_path: s.path.clone(),
        backend: tracer.name().into(),
        threads,
        rays: traced,
        bake_mrays_per_s: bake_m,
        kernel_mrays_per_s: kernel_m,
        efficiency: bake_m / kernel_m,
    })
}
