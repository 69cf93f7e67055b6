//! Ray-by-ray agreement of the default BVH with Embree on the kernel rays (the bake's own
//! rays: cosine directions from surface points): hit or miss, the largest hit-distance
//! difference, and the leak rate of robust and non-robust Embree against the watertight BVH.

use super::*;

/// Per-ray agreement of the default BVH with Embree (default options) on the kernel rays.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AgreementRow {
    pub scene: String,
    /// The scene file measured (absolute when it could be resolved); `null` for the
    /// procedural scene. Extends the schema: `scene` stays its name (the file stem).
    pub scene_path: Option<String>,
    /// `closest` or `occluded`.
    pub query: String,
    pub rays: usize,
    /// Rays where the two disagree on hit or miss before t_max.
    pub disagreements: usize,
    /// 1 − disagreements / rays.
    pub agreement: f64,
    /// Closest only: largest |t_bvh − t_embree| / t_max over the rays both hit.
    pub max_t_difference: f64,
    /// Embree with `RTC_SCENE_FLAG_ROBUST` (the backend's default) or without. Extends the
    /// schema: older files have robust rows only, without the field.
    pub robust: bool,
    /// Leaks: rays the watertight BVH finds hit (occluded) that Embree misses.
    pub leaks: usize,
    /// `leaks` / the rays the BVH finds hit.
    pub leak_rate: f64,
}

/// The default BVH against Embree (default options, and the same without
/// `RTC_SCENE_FLAG_ROBUST`), ray by ray, through the batch calls.
pub(super) fn agreement(
    s: &BenchScene,
    rays: &[Ray],
    notes: &mut Vec<String>,
) -> Vec<AgreementRow> {
    if !embree::AVAILABLE {
        return Vec::new();
    }
    let b = Bvh::build(&s.mesh);
    let mut out = Vec::new();
    for robust in [true, false] {
        let opts = EmbreeOptions {
            robust,
            ..EmbreeOptions::default()
        };
        match EmbreeBackend::with_options(&s.mesh, &opts) {
            Ok(e) => out.extend(against(s, rays, &b, &e, robust)),
            Err(e) => notes.push(format!("{}: agreement skipped, embree failed: {e}", s.name)),
        }
    }
    out
}

/// The BVH `b` against the Embree backend `e` (built `robust` or not).
fn against(
    s: &BenchScene,
    rays: &[Ray],
    b: &Bvh,
    e: &EmbreeBackend,
    robust: bool,
) -> Vec<AgreementRow> {
    let t_max = s.t_max();
    let (mut closest_diff, mut max_dt, mut occluded_diff) = (0, 0f64, 0);
    let (mut closest_leaks, mut occluded_leaks, mut bvh_hits, mut bvh_occluded) = (0, 0, 0, 0);
    let mut hb: [Option<Hit>; BATCH] = [None; BATCH];
    let mut he: [Option<Hit>; BATCH] = [None; BATCH];
    let (mut ob, mut oe) = ([false; BATCH], [false; BATCH]);
    for r in rays.chunks(BATCH) {
        let m = r.len();
        b.closest_batch(r, t_max, &mut hb[..m]);
        e.closest_batch(r, t_max, &mut he[..m]);
        b.occluded_batch(r, t_max, &mut ob[..m]);
        e.occluded_batch(r, t_max, &mut oe[..m]);
        for i in 0..m {
            match (hb[i], he[i]) {
                (Some(x), Some(y)) => {
                    max_dt = max_dt.max((x.t as f64 - y.t as f64).abs() / t_max as f64)
                }
                (None, None) => {}
                (Some(_), None) => {
                    closest_diff += 1;
                    closest_leaks += 1;
                }
                (None, Some(_)) => closest_diff += 1,
            }
            bvh_hits += usize::from(hb[i].is_some());
            bvh_occluded += usize::from(ob[i]);
            occluded_diff += usize::from(ob[i] != oe[i]);
            occluded_leaks += usize::from(ob[i] && !oe[i]);
        }
    }
    let n = rays.len();
    let row = |query: &str, d: usize, dt: f64, leaks: usize, hits: usize| AgreementRow {
        scene: s.name.clone(),
        scene_path: s.path.clone(),
        query: query.into(),
        rays: n,
        disagreements: d,
        agreement: 1.0 - d as f64 / n.max(1) as f64,
        max_t_difference: dt,
        robust,
        leaks,
        leak_rate: leaks as f64 / hits.max(1) as f64,
    };
    vec![
        row("closest", closest_diff, max_dt, closest_leaks, bvh_hits),
        row("occluded", occluded_diff, 0.0, occluded_leaks, bvh_occluded),
    ]
}
