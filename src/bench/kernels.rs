//! Kernel throughput: every backend of the registry on one fixed ray set per scene, at every
//! width (one-ray loop, Embree packets, the BVH's batch call), robust and non-robust Embree,
//! the BVH's build presets, on 1 thread and all; plus the BVH-versus-Embree summary
//! ([`versus`]).

use super::*;

/// One kernel measurement: `rays` identical rays, best of the repetitions.
#[derive(Clone, Debug, serde::Serialize)]
pub struct KernelRow {
    pub scene: String,
    /// The scene file measured (absolute when it could be resolved); `null` for the
    /// procedural scene. Extends the schema: `scene` stays its name (the file stem).
    pub scene_path: Option<String>,
    pub triangles: usize,
    pub backend: String,
    /// `closest` or `occluded`.
    pub query: String,
    /// Rays per call: 1 (single-ray loop), 4, 8 or 16 (Embree packets), 64 (the BVH's batch
    /// call, Embree streams).
    pub width: usize,
    /// The call timed: `single` (one-ray queries in a loop), `packet` (Embree's `rtcOccluded4/8/16`
    /// and intersect equivalents), `stream` (Embree 3's `rtcOccluded1M` / `rtcIntersect1M`,
    /// incoherent context) or `batch` (the BVH's batch traversal). Extends the schema: rows
    /// of older files lack it (compare infers it from `backend` and `width`).
    pub api: String,
    pub threads: usize,
    /// Embree: `RTC_SCENE_FLAG_ROBUST` set (what the backend runs); the BVH is always
    /// watertight (`true`).
    pub robust: bool,
    /// BVH build preset (`fast`, `balanced`, `quality`); `null` for Embree.
    pub preset: Option<String>,
    pub rays: usize,
    pub mrays_per_s: f64,
    /// Fraction of the rays that hit something before t_max (equal across backends up to
    /// rounding at grazing hits: a correctness check on the timed work).
    pub hit_fraction: f64,
    pub build_seconds: f64,
}

#[derive(Clone, Copy, PartialEq)]
pub(super) enum Query {
    Closest,
    Occluded,
}

impl Query {
    fn name(self) -> &'static str {
        match self {
            Query::Closest => "closest",
            Query::Occluded => "occluded",
        }
    }
}

/// Trace `rays` once; returns (seconds, rays that hit). `single` loops the one-ray queries;
/// otherwise the batch calls get [`BATCH`] rays each. `pool`: run chunks on it, else inline.
pub(super) fn trace_once(
    b: &dyn Backend,
    rays: &[Ray],
    t_max: f32,
    q: Query,
    single: bool,
    pool: Option<&rayon::ThreadPool>,
) -> (f64, usize) {
    const CHUNK: usize = BATCH * 64;
    let chunk = |rs: &[Ray]| -> usize {
        let mut hits = 0;
        let mut hit_buf: [Option<Hit>; BATCH] = [None; BATCH];
        let mut occ_buf = [false; BATCH];
        for r in rs.chunks(BATCH) {
            let m = r.len();
            hits += match (q, single) {
                (Query::Closest, true) => {
                    r.iter().filter(|r| b.closest(r, t_max).is_some()).count()
                }
                (Query::Occluded, true) => r.iter().filter(|r| b.occluded(r, t_max)).count(),
                (Query::Closest, false) => {
                    b.closest_batch(r, t_max, &mut hit_buf[..m]);
                    hit_buf[..m].iter().filter(|h| h.is_some()).count()
                }
                (Query::Occluded, false) => {
                    b.occluded_batch(r, t_max, &mut occ_buf[..m]);
                    occ_buf[..m].iter().filter(|&&o| o).count()
                }
            };
        }
        hits
    };
    let t = Instant::now();
    let hits = match pool {
        // One job per chunk, for every backend alike: rayon's adaptive split would leave one
        // thread tracing its last piece alone (the bake's tiles do the same, `bake::tile_jobs`).
        Some(pool) => pool.install(|| rays.par_chunks(CHUNK).with_max_len(1).map(chunk).sum()),
        None => chunk(rays),
    };
    (t.elapsed().as_secs_f64(), hits)
}

/// The BVH: the default preset at width 1 (the one-ray queries) and 64 (the batch calls with
/// one origin's rays); the other presets in batches only, for their trace gain.
fn bvh_cases(mesh: &Mesh, set: &mut Vec<KernelCase>) {
    for preset in [
        BuildPreset::default(),
        BuildPreset::Fast,
        BuildPreset::Quality,
    ] {
        let t = Instant::now();
        let bvh: Arc<dyn Backend> = Arc::new(Bvh::build_with(mesh, preset));
        let build = t.elapsed().as_secs_f64();
        let widths: &[(usize, bool)] = if preset == BuildPreset::default() {
            &[(1, true), (BATCH, false)]
        } else {
            &[(BATCH, false)]
        };
        for &(width, single) in widths {
            set.push(KernelCase {
                name: "bvh",
                preset: Some(preset),
                width,
                single,
                robust: true,
                backend: bvh.clone(),
                build,
            });
        }
    }
}

/// Embree at every packet width and, where the library has them (Embree 3), in streams of 64;
/// robust (what the Embree backend runs: watertight, like the BVH) and non-robust, so the
/// comparison does not rest on a handicapped Embree.
fn embree_cases(s: &BenchScene, set: &mut Vec<KernelCase>, notes: &mut Vec<String>) {
    let mut calls: Vec<(usize, Api)> = [1, 4, 8, 16].map(|w| (w, Api::Packet)).to_vec();
    if embree::HAS_STREAMS {
        calls.push((BATCH, Api::Stream));
    }
    for robust in [true, false] {
        for &(w, api) in &calls {
            let opts = EmbreeOptions {
                packet_width: Some(if api == Api::Stream { 16 } else { w }),
                api,
                robust,
                ..EmbreeOptions::default()
            };
            let t = Instant::now();
            match EmbreeBackend::with_options(&s.mesh, &opts) {
                Ok(e) => set.push(KernelCase {
                    name: "embree",
                    preset: None,
                    width: w,
                    single: w == 1,
                    robust,
                    backend: Arc::new(e),
                    build: t.elapsed().as_secs_f64(),
                }),
                Err(e) => notes.push(format!("{}: embree width {w} unavailable: {e}", s.name)),
            }
        }
    }
}

/// A backend under test: name, width, single-ray loop, robust, backend, build seconds.
struct KernelCase {
    name: &'static str,
    /// BVH build preset (`None` for Embree).
    preset: Option<BuildPreset>,
    width: usize,
    single: bool,
    robust: bool,
    backend: Arc<dyn Backend>,
    build: f64,
}

pub(super) fn kernels(
    s: &BenchScene,
    rays: &[Ray],
    thread_counts: &[usize],
    reps: usize,
    notes: &mut Vec<String>,
) -> Result<Vec<KernelRow>> {
    let mesh = &s.mesh;
    let t_max = s.t_max();
    let mut set: Vec<KernelCase> = Vec::new();
    // Every backend this build has, from the registry; the two known ones with the options
    // the registry's variants do not cover (BVH presets, non-robust Embree).
    for entry in be::REGISTRY.iter().filter(|e| e.available) {
        match entry.kind {
            BackendKind::Bvh => bvh_cases(mesh, &mut set),
            BackendKind::Embree => embree_cases(s, &mut set, notes),
            _ => {
                let t = Instant::now();
                let variants = (entry.variants)(mesh)?;
                let build = t.elapsed().as_secs_f64() / variants.len().max(1) as f64;
                for (_, b) in variants {
                    set.push(KernelCase {
                        name: entry.name,
                        preset: None,
                        width: BATCH,
                        single: false,
                        robust: true,
                        backend: Arc::from(b),
                        build,
                    });
                }
            }
        }
    }
    let pools: Vec<(usize, Option<rayon::ThreadPool>)> = thread_counts
        .iter()
        .map(|&n| Ok((n, if n > 1 { Some(pool(n)?) } else { None })))
        .collect::<Result<_>>()?;
    // Every configuration once per round, best over the rounds: a slow spell on a shared
    // machine then hits all configurations alike instead of one.
    let mut configs = Vec::new();
    for c in &set {
        for q in [Query::Closest, Query::Occluded] {
            for (n, p) in &pools {
                configs.push((c, q, *n, p.as_ref(), f64::INFINITY, 0usize));
            }
        }
    }
    for _ in 0..reps.max(1) {
        for (c, q, _, p, best, hits) in configs.iter_mut() {
            let (secs, h) = trace_once(c.backend.as_ref(), rays, t_max, *q, c.single, *p);
            *best = best.min(secs);
            *hits = h;
        }
    }
    Ok(configs
        .into_iter()
        .map(|(c, q, n, _, secs, hits)| KernelRow {
            scene: s.name.clone(),
            scene_path: s.path.clone(),
            triangles: mesh.triangle_count(),
            backend: c.name.into(),
            query: q.name().into(),
            width: c.width,
            api: if c.single {
                "single".into()
            } else {
                c.backend.batch_api(q == Query::Occluded).into()
            },
            threads: n,
            robust: c.robust,
            preset: c.preset.map(preset_name),
            rays: rays.len(),
            mrays_per_s: rays.len() as f64 / secs.max(1e-12) / 1e6,
            hit_fraction: hits as f64 / rays.len().max(1) as f64,
            build_seconds: c.build,
        })
        .collect())
}

pub(super) fn preset_name(p: BuildPreset) -> String {
    format!("{p:?}").to_lowercase()
}

/// One line of the BVH-versus-Embree summary.
pub struct Versus<'a> {
    pub scene: &'a str,
    pub query: &'a str,
    pub threads: usize,
    /// The fastest BVH row of the default preset (any width).
    pub bvh: &'a KernelRow,
    /// The fastest robust Embree row (what the Embree backend runs), any API.
    pub embree: &'a KernelRow,
    /// The fastest non-robust Embree row, if measured, any API.
    pub embree_fast: Option<&'a KernelRow>,
}

impl Versus<'_> {
    /// Embree's best row of any API and mode: the one the BVH must beat.
    pub fn embree_best(&self) -> &KernelRow {
        match self.embree_fast {
            Some(f) if f.mrays_per_s > self.embree.mrays_per_s => f,
            _ => self.embree,
        }
    }

    /// BVH / Embree's best ([`Self::embree_best`]).
    pub fn ratio_to_best(&self) -> f64 {
        self.bvh.mrays_per_s / self.embree_best().mrays_per_s.max(1e-12)
    }
}

/// Per (scene, query, threads): the fastest BVH row against the fastest Embree rows.
pub fn versus(r: &Report) -> Vec<Versus<'_>> {
    let best = |k: &KernelRow, backend: &str, robust: bool| {
        r.kernels
            .iter()
            .filter(|x| {
                x.backend == backend
                    && x.robust == robust
                    && (backend != "bvh"
                        || x.preset.as_deref() == Some(&preset_name(BuildPreset::default())))
                    && x.scene == k.scene
                    && x.query == k.query
                    && x.threads == k.threads
            })
            .max_by(|a, b| a.mrays_per_s.total_cmp(&b.mrays_per_s))
    };
    let mut out: Vec<Versus> = Vec::new();
    for k in &r.kernels {
        let seen = out
            .iter()
            .any(|o| o.scene == k.scene && o.query == k.query && o.threads == k.threads);
        if seen {
            continue;
        }
        if let (Some(bvh), Some(embree)) = (best(k, "bvh", true), best(k, "embree", true)) {
            out.push(Versus {
                scene: &k.scene,
                query: &k.query,
                threads: k.threads,
                bvh,
                embree,
                embree_fast: best(k, "embree", false),
            });
        }
    }
    out
}
