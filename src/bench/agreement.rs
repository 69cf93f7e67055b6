//! Ray-by-ray agreement of the default BVH with Embree on the kernel rays: hit or miss, and
//! the largest hit-distance difference.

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
}

/// The default BVH against Embree (default options), ray by ray, through the batch calls.
pub(super) fn agreement(
    s: &BenchScene,
    rays: &[Ray],
    notes: &mut Vec<String>,
) -> Vec<AgreementRow> {
    if !embree::AVAILABLE {
        return Vec::new();
    }
    let mesh = &s.mesh;
    let e = match EmbreeBackend::with_options(mesh, &EmbreeOptions::default()) {
        Ok(e) => e,
        Err(e) => {
            notes.push(format!("{}: agreement skipped, embree failed: {e}", s.name));
            return Vec::new();
        }
    };
    let b = Bvh::build(mesh);
    let t_max = s.t_max();
    let (mut closest_diff, mut max_dt, mut occluded_diff) = (0, 0f64, 0);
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
                _ => closest_diff += 1,
            }
            occluded_diff += usize::from(ob[i] != oe[i]);
        }
    }
    let n = rays.len();
    let row = |query: &str, d: usize, dt: f64| AgreementRow {
        scene: s.name.clone(),
        scene_path: s.path.clone(),
        query: query.into(),
        rays: n,
        disagreements: d,
        agreement: 1.0 - d as f64 / n.max(1) as f64,
        max_t_difference: dt,
    };
    vec![
        row("closest", closest_diff, max_dt),
        row("occluded", occluded_diff, 0.0),
    ]
}
