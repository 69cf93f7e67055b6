//! Error against time: w from Owen-Sobol, random and adaptive (`error`) sampling against a
//! high-sample reference of the scene, cached as an ordinary obscurance cache.

use super::*;
use crate::baked::{Baked, Counters};
use crate::output::cache::{self, Cache};
use crate::patch::Layout;

/// One convergence point: a trace of the convergence patches at one sample count.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ConvergenceRow {
    pub scene: String,
    /// The scene file measured (absolute when it could be resolved); `null` for the
    /// procedural scene. Extends the schema: `scene` stays its name (the file stem).
    pub scene_path: Option<String>,
    pub backend: String,
    /// `random`, `sobol` or `adaptive` (Sobol with a target standard error).
    pub sampler: String,
    /// Samples per patch: the fixed count, or for `adaptive` the mean rays per traced patch.
    pub samples: f64,
    /// The target standard error of `adaptive` rows (absent otherwise).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error_target: Option<f64>,
    /// Wall time of `bake::trace_patches`.
    pub seconds: f64,
    pub rmse: f64,
    pub max_error: f64,
    pub patches: usize,
}

/// w at every patch from the reference trace, cached under `<out>/.bench-cache/` as an
/// ordinary obscurance cache (`output::cache`, vertex layout: one patch per convergence
/// point), named by a hash of the scene's hash, the reference parameters and the patches. A
/// cache whose scene hash, parameters or patches differ is traced again, never trusted.
fn reference(
    s: &BenchScene,
    patches: &[Patch],
    opts: &BenchOptions,
    log: &mut dyn FnMut(&str),
) -> Result<Vec<f64>> {
    let params = BakeParams {
        samples: REFERENCE_SAMPLES,
        sampler: Sampler::Sobol,
        seed: REF_SEED,
        error: None,
        ..s.params.clone()
    };
    let hash = scene_hash(&s.mesh);
    let mut key = Vec::new();
    key.extend_from_slice(b"obscurance-bench-reference-v2");
    key.extend_from_slice(&hash.to_le_bytes());
    key.extend_from_slice(&serde_json::to_vec(&params.result_defining()).unwrap_or_default());
    for p in patches {
        for v in [p.position, p.normal] {
            for c in v.to_array() {
                key.extend_from_slice(&c.to_le_bytes());
            }
        }
        key.extend_from_slice(&p.tri.map_or(u32::MAX, |t| t).to_le_bytes());
    }
    let dir = opts.out.join(".bench-cache");
    let path = dir.join(format!("reference-{:016x}.cache", fnv1a(&key)));
    if let Some(w) = read_reference(&path, hash, &params, patches) {
        log(&format!("  reference from {}", path.display()));
        return Ok(w);
    }
    log(&format!(
        "  reference: {} samples x {} patches (cached to {})",
        REFERENCE_SAMPLES,
        patches.len(),
        path.display()
    ));
    let tracer = be::build(BackendKind::Auto, &s.mesh)?;
    let out = bake::trace_patches(
        tracer.as_ref(),
        &s.mesh,
        patches,
        &params,
        &Control::default(),
    )?;
    let baked = Baked {
        layout: Layout::Vertex {
            normals: patches.iter().map(|p| p.normal).collect(),
        },
        patches: patches.to_vec(),
        estimates: out.estimates,
        params: params.result_defining(),
        stats: Counters::default(),
        extras: None,
    };
    let keys = crate::patch::patch_keys(&s.mesh, &baked.patches).keys;
    let mut record = Cache::record(&s.mesh, &baked, &keys, &Default::default(), None, None);
    record.scene_hash = hash;
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    cache::write(&path, &record)?;
    // What the cache holds (f32), so a run that reads it back judges against the same values.
    Ok(record.w.iter().map(|&w| f64::from(w)).collect())
}

/// A cached reference, if the file is there, reads as a cache, and was traced for this scene
/// hash, these parameters and exactly these patches.
fn read_reference(
    path: &Path,
    hash: u64,
    params: &BakeParams,
    patches: &[Patch],
) -> Option<Vec<f64>> {
    if !path.is_file() {
        return None;
    }
    let c = cache::read(path).ok()?;
    let p = c.params(path).ok()?;
    let same_patches = c.patches() == patches.len()
        && patches.iter().enumerate().all(|(i, q)| {
            c.positions[i] == q.position.to_array()
                && c.normals[i] == q.normal.to_array()
                && c.tris[i] == q.tri.unwrap_or(u32::MAX)
        });
    (c.scene_hash == hash && p.bake == params.result_defining() && same_patches)
        .then(|| c.w.iter().map(|&w| f64::from(w)).collect())
}

/// The file's hash, or for an in-memory mesh a hash of its buffers.
fn scene_hash(mesh: &Mesh) -> u64 {
    if mesh.file_hash != 0 {
        return mesh.file_hash;
    }
    let mut b = Vec::with_capacity(12 * (mesh.vertex_count() + mesh.triangle_count()));
    for p in mesh.positions() {
        for c in p {
            b.extend_from_slice(&c.to_le_bytes());
        }
    }
    for t in mesh.indices() {
        for i in t {
            b.extend_from_slice(&i.to_le_bytes());
        }
    }
    fnv1a(&b)
}

fn errors(w: &[f64], reference: &[f64]) -> (f64, f64) {
    let mut sq = 0.0;
    let mut max = 0.0f64;
    for (a, r) in w.iter().zip(reference) {
        let d = a - r;
        sq += d * d;
        max = max.max(d.abs());
    }
    ((sq / w.len().max(1) as f64).sqrt(), max)
}

pub(super) fn convergence(
    s: &BenchScene,
    opts: &BenchOptions,
    log: &mut dyn FnMut(&str),
) -> Result<Vec<ConvergenceRow>> {
    let patches = surface_patches(&s.mesh, opts.conv_patches());
    let reference = reference(s, &patches, opts, log)?;
    let kinds = be::available();
    let mut rows = Vec::new();
    for kind in kinds {
        let tracer = be::build(kind, &s.mesh)?;
        let run = |sampler: Sampler, samples: u32, error: Option<f64>| -> Result<ConvergenceRow> {
            let params = BakeParams {
                samples,
                sampler,
                seed: SEED,
                error,
                ..s.params.clone()
            };
            let out = bake::trace_patches(
                tracer.as_ref(),
                &s.mesh,
                &patches,
                &params,
                &Control::default(),
            )?;
            let w: Vec<f64> = out.estimates.iter().map(|e| e.w).collect();
            let (rmse, max_error) = errors(&w, &reference);
            let traced = out.estimates.iter().filter(|e| e.samples > 0).count();
            Ok(ConvergenceRow {
                scene: s.name.clone(),
                scene_path: s.path.clone(),
                backend: tracer.name().into(),
                sampler: if error.is_some() {
                    "adaptive"
                } else {
                    sampler.name()
                }
                .into(),
                samples: if error.is_some() {
                    out.stats.rays_traced as f64 / traced.max(1) as f64
                } else {
                    f64::from(samples)
                },
                error_target: error,
                seconds: out.stats.trace_seconds,
                rmse,
                max_error,
                patches: patches.len(),
            })
        };
        for sampler in [Sampler::Random, Sampler::Sobol] {
            let mut n = 16;
            while n <= opts.max_samples() {
                rows.push(run(sampler, n, None)?);
                n *= 2;
            }
        }
        // Adaptive runs start from the product's default first round (64): from 16 samples
        // (8 blocks of 2) the error estimate of a patch is often 0 and it stops far too early.
        for &e in opts.adaptive_errors() {
            rows.push(run(Sampler::Sobol, opts.max_samples(), Some(e))?);
        }
    }
    Ok(rows)
}
