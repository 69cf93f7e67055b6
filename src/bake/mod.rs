//! The bake: the only module that knows threads. It orders patches into spatially coherent
//! tiles (Morton order), runs the tiles on a rayon pool, feeds each patch's rays to the backend
//! in batches, and returns plain arrays keyed by patch id, so the result is identical for any
//! thread count or tile size.
//!
//! Knows no files: the workflows that read scenes and write results are in [`crate::job`].
//!
//! May use: `backend`, `model`, `sampling`, `patch`, `scene`.

mod extras;
mod shadow;
mod skip;

pub use crate::baked::{BakeParams, DEFAULT_LMAX_FRACTION};
pub use crate::model::light::ShadowStats;
pub use extras::light_patches_albedo;
pub use shadow::light_patches;

use crate::backend::{Backend, offset_origin};
use crate::error::{Error, Result};
use crate::model::{Accumulator, Estimate};
use crate::patch::{Patch, morton};
use crate::sampling::{Frame, PatchSequence, REPLICATES, SUBNETS, TRACE_CHUNK, trace_order};
use crate::scene::Mesh;
use glam::Vec3;
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Instant;

/// A patch's first batch (traced before the open-sky test) and the blocks its values are
/// summed in: a multiple of every packet width.
const BATCH: usize = 64;

/// Counts a bake reports (the one counters type, [`crate::baked::Counters`]).
pub type TraceStats = crate::baked::Counters;

/// The result of tracing a set of patches.
#[derive(Clone, Debug)]
pub struct TraceOutput {
    /// One estimate per patch, by patch id.
    pub estimates: Vec<Estimate>,
    pub stats: TraceStats,
    /// With `--bent-normals` or `--albedo`: one [`crate::model::extras::Extra`] per patch.
    pub extras: Option<Vec<crate::model::extras::Extra>>,
}

/// Progress reporting and cancellation, shared with the caller (CLI progress bar, Ctrl-C).
#[derive(Default)]
pub struct Control {
    /// Set to stop the bake at the next tile; the bake then returns [`Error::Cancelled`].
    pub cancel: AtomicBool,
    /// Patches finished so far.
    pub patches_done: AtomicU64,
    /// Rays traced so far.
    pub rays_done: AtomicU64,
    /// Patches in the current trace (set when it starts).
    pub patches_total: AtomicU64,
    /// What the bake is doing now ([`Phase`] as u8), for progress displays.
    pub phase: std::sync::atomic::AtomicU8,
}

/// The steps of a bake, as progress displays name them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Phase {
    Starting = 0,
    Loading,
    Building,
    Preparing,
    Tracing,
    Lighting,
    Writing,
}

impl Phase {
    const ALL: [Phase; 7] = [
        Phase::Starting,
        Phase::Loading,
        Phase::Building,
        Phase::Preparing,
        Phase::Tracing,
        Phase::Lighting,
        Phase::Writing,
    ];

    /// The word a progress line shows.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Starting => "starting",
            Phase::Loading => "loading",
            Phase::Building => "building",
            Phase::Preparing => "preparing",
            Phase::Tracing => "tracing",
            Phase::Lighting => "lighting",
            Phase::Writing => "writing",
        }
    }

    /// Whether the patch counters describe this phase (shadow rays are not counted).
    pub fn counts_patches(self) -> bool {
        self == Phase::Tracing
    }
}

impl Control {
    /// Ask the running bake to stop at the next patch; it then returns [`Error::Cancelled`].
    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::Relaxed);
    }

    /// Whether [`cancel`](Control::cancel) was called.
    pub fn is_cancelled(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }

    /// Zero the counters for the next trace (cancellation stays as it is).
    pub fn reset_counters(&self) {
        self.patches_done.store(0, Ordering::Relaxed);
        self.rays_done.store(0, Ordering::Relaxed);
        self.patches_total.store(0, Ordering::Relaxed);
        self.set_phase(Phase::Starting);
    }

    /// Enter `phase` (progress displays read it).
    pub fn set_phase(&self, phase: Phase) {
        self.phase.store(phase as u8, Ordering::Relaxed);
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        Phase::ALL
            .get(usize::from(self.phase.load(Ordering::Relaxed)))
            .copied()
            .unwrap_or(Phase::Starting)
    }
}

/// Evaluate w at every patch. `mesh` gives the scale for origin offsets; `backend` must have been
/// built over the same mesh.
pub fn trace_patches(
    backend: &dyn Backend,
    mesh: &Mesh,
    patches: &[Patch],
    params: &BakeParams,
    control: &Control,
) -> Result<TraceOutput> {
    trace_patch_ids(backend, mesh, patches, None, params, control)
}

/// One traced tile: each patch id with its estimate, and how many of its patches were proven open.
type TracedTile = (Vec<(u32, Estimate)>, u64);

/// [`trace_patches`] for a subset of a larger patch set (a cluster shard, the patches an
/// incremental update re-traces): patch `i` here has sample key `keys[i]`, the key
/// [`crate::patch::patch_keys`] gave it in the whole set, so each estimate equals the one a
/// bake of the whole set computes. `None`: the keys of `patches` as a whole set (the same as
/// [`trace_patches`]). Estimates are returned in the order of `patches`.
pub fn trace_patch_ids(
    backend: &dyn Backend,
    mesh: &Mesh,
    patches: &[Patch],
    keys: Option<&[u64]>,
    params: &BakeParams,
    control: &Control,
) -> Result<TraceOutput> {
    params.validate()?;
    let own;
    let keys = match keys {
        Some(k) if k.len() != patches.len() => {
            return Err(Error::InvalidArgument(format!(
                "{} sample keys for {} patches",
                k.len(),
                patches.len()
            )));
        }
        Some(k) => k,
        None => {
            own = crate::patch::patch_keys(mesh, patches).keys;
            &own
        }
    };
    if let Some(rep) = crate::patch::twins(patches, keys) {
        return trace_twins_once(backend, mesh, patches, keys, &rep, params, control);
    }
    if params.wants_extras() {
        return extras::trace(backend, mesh, patches, keys, params, control);
    }
    let lmax = params.lmax_for(mesh);
    let start = Instant::now();
    // `fetch_max`: a twin-skipping caller has already set the whole set's count.
    control
        .patches_total
        .fetch_max(patches.len() as u64, Ordering::Relaxed);
    control.set_phase(Phase::Tracing);
    let order = tile_order(mesh, patches);
    // The proof of open sky looks at `mesh` alone: off when the backend traces occluders
    // beyond it (a two-level scene's non-targets).
    let prox =
        (params.skip_open && backend.mesh_only().is_none()).then(|| skip::Proximity::build(mesh));
    let tris = resolve_triangles(mesh, patches, prox.as_ref());
    let ctx = PatchCtx {
        backend,
        mesh,
        params,
        lmax,
        scale: mesh.radius(),
    };
    let run = || -> Vec<Option<TracedTile>> {
        tile_jobs(&order, params)
            .map(|ids| {
                if control.is_cancelled() {
                    return None;
                }
                let mut out = Vec::with_capacity(ids.len());
                let mut rays = 0u64;
                let mut n_open = 0u64;
                let mut scratch = Scratch::default();
                for &id in ids {
                    // Checked per patch too: a tile at high sample counts can take seconds.
                    if control.is_cancelled() {
                        return None;
                    }
                    let p = &patches[id as usize];
                    let open = prox
                        .as_ref()
                        .map(|prox| move || prox.is_open(mesh, p, lmax));
                    let (e, was_open) = ctx.evaluate(
                        keys[id as usize],
                        p,
                        tris[id as usize],
                        open.as_ref().map(|f| f as &dyn Fn() -> bool),
                        &mut scratch,
                    );
                    n_open += u64::from(was_open);
                    rays += u64::from(e.samples);
                    out.push((id, e));
                }
                control
                    .patches_done
                    .fetch_add(ids.len() as u64, Ordering::Relaxed);
                control.rays_done.fetch_add(rays, Ordering::Relaxed);
                Some((out, n_open))
            })
            .collect()
    };
    let tiles = with_pool(params.threads, run)?;
    let mut estimates = vec![Estimate::default(); patches.len()];
    let mut stats = TraceStats {
        patches: patches.len() as u64,
        ..TraceStats::default()
    };
    for t in tiles {
        let Some((t, n_open)) = t else {
            return Err(Error::Cancelled);
        };
        stats.patches_skipped_open += n_open;
        for (id, e) in t {
            if e.samples == 0 && patches[id as usize].normal == Vec3::ZERO {
                stats.patches_skipped_no_normal += 1;
            }
            estimates[id as usize] = e;
            stats.rays_traced += u64::from(e.samples);
        }
    }
    // An open patch traced its first batch before the exact test skipped the rest (the rule
    // an update's `rays_saved` counts by, so the two cannot drift apart).
    let first = u64::from(rays_before_open_skip(params));
    stats.rays_traced += stats.patches_skipped_open * first;
    stats.rays_skipped_open =
        stats.patches_skipped_open * (u64::from(params.samples).saturating_sub(first));
    stats.trace_seconds = start.elapsed().as_secs_f64();
    Ok(TraceOutput {
        estimates,
        stats,
        extras: None,
    })
}

/// [`trace_patch_ids`] where some patches are twins (`rep[i]`: the first patch like patch `i`,
/// [`crate::patch::twins`]): only the first of each kind is traced; its twins get its
/// estimate (and extras), the one their own identical rays would give, and are counted as
/// skipped.
fn trace_twins_once(
    backend: &dyn Backend,
    mesh: &Mesh,
    patches: &[Patch],
    keys: &[u64],
    rep: &[u32],
    params: &BakeParams,
    control: &Control,
) -> Result<TraceOutput> {
    let firsts: Vec<usize> = (0..patches.len())
        .filter(|&i| rep[i] as usize == i)
        .collect();
    let mut at = vec![u32::MAX; patches.len()];
    for (k, &i) in firsts.iter().enumerate() {
        at[i] = k as u32;
    }
    let sub: Vec<Patch> = firsts.iter().map(|&i| patches[i]).collect();
    let sub_keys: Vec<u64> = firsts.iter().map(|&i| keys[i]).collect();
    // Progress counts the whole set: the twins are done already.
    control
        .patches_total
        .fetch_max(patches.len() as u64, Ordering::Relaxed);
    control
        .patches_done
        .fetch_add((patches.len() - firsts.len()) as u64, Ordering::Relaxed);
    let out = trace_patch_ids(backend, mesh, &sub, Some(&sub_keys), params, control)?;
    let of = |i: usize| at[rep[i] as usize] as usize;
    let estimates: Vec<Estimate> = (0..patches.len()).map(|i| out.estimates[of(i)]).collect();
    let extras = out
        .extras
        .map(|x| (0..patches.len()).map(|i| x[of(i)]).collect());
    let mut stats = out.stats;
    stats.patches = patches.len() as u64;
    stats.patches_skipped_twin = (patches.len() - firsts.len()) as u64;
    stats.rays_skipped_twin = (0..patches.len())
        .filter(|&i| rep[i] as usize != i)
        .map(|i| u64::from(estimates[i].samples))
        .sum();
    Ok(TraceOutput {
        estimates,
        stats,
        extras,
    })
}

/// Where a patch's rays start: off its surface along the normal (`backend::offset_origin`),
/// and, when its triangle is known, the same distance toward that triangle's centroid. A patch
/// on a triangle's edge or corner may lie on another surface too (a floor vertex where a
/// separate wall stands on the floor's edge): lifting along the normal alone leaves it in the
/// wall's plane, where rays into the wall would start at t = 0 and backends disagree on such
/// hits. Stepping into the own triangle puts the origin strictly in front of the wall.
pub fn ray_origin(mesh: &Mesh, patch: &Patch, tri: Option<u32>, scale: f32) -> Vec3 {
    let lifted = offset_origin(patch.position, patch.normal, scale);
    let Some(t) = tri else { return lifted };
    let [a, b, c] = mesh.triangle(t as usize);
    let to_centre = (a + b + c) / 3.0 - patch.position;
    let len = to_centre.length();
    if !(len > 0.0) {
        return lifted;
    }
    let step = (lifted - patch.position).length().min(0.25 * len);
    lifted + to_centre * (step / len)
}

/// Each patch's triangle: its own, or for points given without one (probe points) the
/// triangle they lie on, found within a few rounding errors of the surface.
pub(crate) fn resolve_triangles(
    mesh: &Mesh,
    patches: &[Patch],
    prox: Option<&skip::Proximity>,
) -> Vec<Option<u32>> {
    let built;
    let prox = match prox {
        Some(p) => Some(p),
        None if patches.iter().any(|p| p.tri.is_none()) => {
            built = skip::Proximity::build(mesh);
            Some(&built)
        }
        None => None,
    };
    patches
        .par_iter()
        .map(|p| {
            p.tri.or_else(|| {
                let m = p.position.abs().max_element().max(mesh.radius());
                prox.and_then(|x| x.triangle_under(mesh, p.position, f64::from(m) / 262_144.0))
            })
        })
        .collect()
}

/// Run `f` on a pool of `threads` workers (0: rayon's global pool, one per core).
/// A pool of `threads` workers: the one place the crate starts threads (bake, lighting,
/// merge previews, bench), failing with [`Error::ThreadPool`].
pub fn thread_pool(threads: usize) -> Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Error::ThreadPool {
            threads,
            cause: e.to_string(),
        })
}

/// Run `f` on a [`thread_pool`] of `threads` workers (0: rayon's global pool, one per core).
pub fn with_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> Result<T> {
    if threads == 0 {
        return Ok(f());
    }
    Ok(thread_pool(threads)?.install(f))
}

/// `order` (from [`tile_order`]) in tiles of `params.tile_size` patches, one rayon job each:
/// rayon's adaptive split stops after a few halvings, and a thread then runs its last piece
/// alone while the others idle (0.13–0.27 s of a 2-thread 1M-texel lightmap's trace, up to
/// 0.32 s of the engine's). Tiles keep their order within each thread's piece; estimates do
/// not depend on which thread traces them.
pub(crate) fn tile_jobs<'a>(
    order: &'a [u32],
    params: &BakeParams,
) -> impl IndexedParallelIterator<Item = &'a [u32]> {
    order.par_chunks(params.tile_size.max(1)).with_max_len(1)
}

/// Patch ids in Morton order of their positions (ties by id, so the order is total and any
/// sort gives it: a parallel one here, a million texels take 50 ms serially).
pub(crate) fn tile_order(mesh: &Mesh, patches: &[Patch]) -> Vec<u32> {
    let mut keyed: Vec<(u32, u32)> = patches
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            (
                morton(p.position, mesh.bounds_min, mesh.bounds_max),
                i as u32,
            )
        })
        .collect();
    keyed.par_sort_unstable();
    keyed.into_par_iter().map(|(_, i)| i).collect()
}

/// The samples a patch traces before the open-sky test may skip the rest: one batch, or the
/// first round if smaller.
fn first_batch(p: &BakeParams) -> u32 {
    let round = match p.error {
        Some(_) => p.min_samples.clamp(1, p.samples),
        None => p.samples,
    };
    round.min(BATCH as u32)
}

/// Rays a bake with `params` has traced for a patch it reports skipped as open (`samples: 0`,
/// with a normal): its first batch, traced before the open-sky test (`PatchCtx::evaluate`);
/// none where the test comes first (bakes with extras). What a reused open patch saved.
pub fn rays_before_open_skip(params: &BakeParams) -> u32 {
    if params.wants_extras() {
        0
    } else {
        first_batch(params)
    }
}

/// Where an adaptive patch's next round of samples ends, `done` taken so far and `cap` at
/// most: grown by √2, in whole blocks of the error estimator (doubling would overshoot the
/// samples a patch needs by 1.4× on average).
pub(crate) fn next_round(done: u32, cap: u32) -> u32 {
    let unit = REPLICATES * SUBNETS;
    let next = ((f64::from(done) * std::f64::consts::SQRT_2 / f64::from(unit)).ceil() as u32)
        .max(1)
        * unit;
    next.max(done + unit).min(cap)
}

struct PatchCtx<'a> {
    backend: &'a dyn Backend,
    mesh: &'a Mesh,
    params: &'a BakeParams,
    lmax: f64,
    scale: f32,
}

impl PatchCtx<'_> {
    /// w at one patch; `samples` is also the number of rays it took. With a target error,
    /// samples come in rounds growing by √2 (from `min_samples`) until the estimated standard
    /// error is at most the target or `samples`, the cap, is reached.
    ///
    /// `open`, when given, is the exact test that the patch sees open sky within L_max
    /// ([`skip::Proximity::is_open`]); such a patch gets w = 1 with no samples (and `true`).
    /// The test is asked only after a first batch of rays all missed: a hit proves the patch
    /// is not open, and the test costs more than the batch on most patches of a closed scene.
    /// The answer is the same as testing first, since the batch's samples are the first ones
    /// the patch would trace anyway. It is not asked when that batch is all the patch traces
    /// (it could save nothing): such a patch keeps its traced estimate (w = 1, error 0).
    /// An open patch reports `samples: 0`, as before; the trace's counters add its first
    /// batch to `rays_traced` and count only the rays after it in `rays_skipped_open`.
    fn evaluate(
        &self,
        id: u64,
        patch: &Patch,
        tri: Option<u32>,
        open: Option<&dyn Fn() -> bool>,
        scratch: &mut Scratch,
    ) -> (Estimate, bool) {
        let p = self.params;
        if patch.normal == Vec3::ZERO {
            let e = Estimate {
                w: 1.0,
                stderr: 0.0,
                samples: 0,
            };
            return (e, false);
        }
        let frame = Frame::new(patch.normal);
        let origin = ray_origin(self.mesh, patch, tri, self.scale);
        let seq = p.sampler.sequence(id, p.seed);
        let iid = p.sampler.is_iid();
        let mut acc = if iid {
            Accumulator::new(1, 1)
        } else {
            Accumulator::new(REPLICATES as usize, SUBNETS as usize)
        };
        acc.reserve(p.samples as usize);
        let mut done = 0u32;
        let mut round_end = match p.error {
            Some(_) => p.min_samples.clamp(1, p.samples),
            None => p.samples,
        };
        if let Some(open) = open {
            let first = first_batch(p);
            self.sample_range(&seq, &frame, origin, 0, first, &mut acc, scratch);
            done = first;
            // Only where it can save rays: with nothing left to trace (64 samples, or an
            // adaptive first round of 64, which stops at a zero error), the traced batch is
            // the estimate.
            if round_end > first && acc.all_unobscured() && open() {
                let e = Estimate {
                    w: 1.0,
                    stderr: 0.0,
                    samples: 0,
                };
                return (e, true);
            }
        }
        loop {
            self.sample_range(&seq, &frame, origin, done, round_end, &mut acc, scratch);
            done = round_end;
            let e = acc.estimate(iid);
            match p.error {
                Some(target) if done < p.samples && e.stderr > target => {
                    round_end = next_round(done, p.samples);
                }
                _ => return (e, false),
            }
        }
    }

    /// Trace samples `from..to` of one patch into `acc`: in chunks of [`TRACE_CHUNK`] whose
    /// directions are generated 32 at a time and traced from the patch's origin in
    /// [`trace_order`] (one backend call per chunk, so its packets are narrow cones), whose
    /// answers come back in sample order and are summed in batches of [`BATCH`]: the estimate
    /// is the one sample order gives, bit for bit.
    #[allow(clippy::too_many_arguments)]
    fn sample_range(
        &self,
        seq: &PatchSequence,
        frame: &Frame,
        origin: Vec3,
        from: u32,
        to: u32,
        acc: &mut Accumulator,
        s: &mut Scratch,
    ) {
        let p = self.params;
        let lmax32 = self.lmax as f32;
        let mut i = from;
        while i < to {
            let m = ((to - i) as usize).min(TRACE_CHUNK);
            s.fit(m);
            let dirs = &mut s.dirs[..m];
            let order = &mut s.order[..m];
            let width = self.backend.packet_width();
            trace_order(seq, frame, i, width, dirs, &mut s.cells[..m], order);
            // Answers come back in sample order: no rays built, nothing to scatter. Their ρ
            // goes straight into the accumulator, summed in batches of `BATCH`.
            if p.rho.needs_distance() {
                let t = &mut s.t[..m];
                self.backend.distances_from(origin, dirs, order, lmax32, t);
                acc.extend_with(m, BATCH, |values| p.rho.eval_batch(t, self.lmax, values));
            } else {
                let occ = &mut s.occ[..m];
                self.backend.occluded_from(origin, dirs, order, lmax32, occ);
                acc.extend_with(m, BATCH, |values| {
                    for (v, &o) in values.iter_mut().zip(occ.iter()) {
                        *v = if o { 0.0 } else { 1.0 };
                    }
                });
            }
            i += m as u32;
        }
    }
}

/// The buffers [`PatchCtx::sample_range`] works in, one set per tile (not per patch), grown
/// to the largest chunk the tile's patches trace: a 64-sample lightmap touches 64 entries, not
/// [`TRACE_CHUNK`] (zeroing 60 KB per tile of 64 texels cost more than their set-up).
#[derive(Default)]
struct Scratch {
    dirs: Vec<Vec3>,
    cells: Vec<u8>,
    order: Vec<u16>,
    t: Vec<f32>,
    occ: Vec<bool>,
}

impl Scratch {
    /// Room for `m` rays.
    fn fit(&mut self, m: usize) {
        if self.dirs.len() >= m {
            return;
        }
        self.dirs.resize(m, Vec3::ZERO);
        self.cells.resize(m, 0);
        self.order.resize(m, 0);
        self.t.resize(m, 0.0);
        self.occ.resize(m, false);
    }
}
