//! What bent normals and colour-bleeding obscurances cost over plain w (`--bent-normals`,
//! `--albedo`, issue #17): the same patches and samples as the pipeline row, baked four ways
//! (plain, bent, albedo, both), best of N each. Runs with the pipeline part.

use super::*;

/// One scene's extras cost row (`bench.json`'s `extras`).
#[derive(Clone, Debug, serde::Serialize)]
pub struct ExtrasRow {
    pub scene: String,
    pub scene_path: Option<String>,
    pub backend: String,
    pub threads: usize,
    /// The mapping ρ of every run (plain w with step ρ traces occlusion rays instead).
    pub rho: String,
    pub rays: u64,
    /// Best trace seconds of plain w, `--bent-normals`, `--albedo` and both.
    pub plain_seconds: f64,
    pub bent_seconds: f64,
    pub albedo_seconds: f64,
    pub both_seconds: f64,
    /// Each over plain (1 = free).
    pub bent_cost: f64,
    pub albedo_cost: f64,
    pub both_cost: f64,
}

/// The extras row of scene `s` on `patches` (64 samples, no skipping, all threads).
pub(super) fn extras(s: &BenchScene, patches: &[Patch], reps: usize) -> Result<ExtrasRow> {
    let mesh = &s.mesh;
    let tracer = be::build(BackendKind::Auto, mesh)?;
    let base = BakeParams {
        samples: DIRS,
        sampler: Sampler::Sobol,
        seed: SEED,
        skip_open: false,
        ..s.params.clone()
    };
    let mut rays = 0;
    let mut best = |bent_normals: bool, albedo: bool| -> Result<f64> {
        let params = BakeParams {
            bent_normals,
            albedo,
            ..base.clone()
        };
        let mut t = f64::INFINITY;
        for _ in 0..reps.max(1) {
            let out =
                bake::trace_patches(tracer.as_ref(), mesh, patches, &params, &Control::default())?;
            t = t.min(out.stats.trace_seconds);
            rays = out.stats.rays_traced;
        }
        Ok(t.max(1e-12))
    };
    let plain = best(false, false)?;
    let bent = best(true, false)?;
    let albedo = best(false, true)?;
    let both = best(true, true)?;
    Ok(ExtrasRow {
        scene: s.name.clone(),
        scene_path: s.path.clone(),
        backend: tracer.name().into(),
        threads: rayon::current_num_threads(),
        rho: base.rho.name().into(),
        rays,
        plain_seconds: plain,
        bent_seconds: bent,
        albedo_seconds: albedo,
        both_seconds: both,
        bent_cost: bent / plain,
        albedo_cost: albedo / plain,
        both_cost: both / plain,
    })
}
