//! Incremental update: re-bake only what an edit changed (`bake EDITED --update PREV`).
//!
//! The paper's ρ is 1 beyond L_max, so a patch's w depends only on the geometry within L_max
//! of its ray origin. An update compares the edited scene's triangles with the previous
//! bake's (by [`triangle_hash`], as multisets: file order does not matter), and re-traces a
//! patch only when
//! - the previous bake has no patch with the same [`ray_inputs`] (key, position, normal, own
//!   triangle, frame): a new or moved patch, or a frame change (then every patch), or
//! - a changed triangle (an added one at its new place, a removed one at its old place) has its
//!   bounding box within L_max (plus the origin offset and a margin) of the patch: a
//!   conservative test, over a uniform grid of the changed triangles.
//!
//! Every other patch takes its estimate from the previous bake. Since sample sequences are
//! keyed by the patch's geometry, not its index, those estimates are the ones a full bake of
//! the edited scene computes, and the written files are byte-identical to a full bake's (all
//! but report.json, which gains `update`). With lights, every patch is re-lit (`relit_all`):
//! shadow rays are cheap next to obscurance rays and may reach past L_max.
//!
//! May use: what `job` may use.

use super::{BakeOptions, Opened, check_output_dir, open_scene};
use crate::bake::{BakeParams, Control, trace_patch_ids};
use crate::baked::{Baked, Counters};
use crate::error::{Error, Result};
use crate::model::Estimate;
use crate::model::extras::Extra;
use crate::output::cache::{self, Cache, triangle_hash};
use crate::output::report::{Report, UpdateReport};
use crate::patch::{Layout, Patch, PatchKeys, patch_keys, ray_inputs};
use crate::scene::Mesh;
use glam::DVec3;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A previous bake, read and checked.
pub struct UpdateSource {
    pub path: PathBuf,
    pub cache: Cache,
    pub prev: Baked,
}

impl UpdateSource {
    /// Read `prev` (a bake's output folder or its `obscurance.cache`) for an update with
    /// `params`. A damaged or foreign file, a shard's partial, or different result-defining
    /// parameters (naming the first that differs) are errors.
    pub fn open(prev: &Path, params: &BakeParams) -> Result<UpdateSource> {
        let path = if prev.is_dir() {
            prev.join("obscurance.cache")
        } else {
            prev.to_path_buf()
        };
        let c = cache::read(&path)?;
        let (baked, stored) = c.baked(&path)?;
        if stored.shard.is_some() {
            return Err(Error::parse(
                &path,
                None,
                "this is a shard's partial cache: --update needs a whole bake's obscurance.cache (merge the shards first)",
            ));
        }
        if !stored.targets.is_all() {
            return Err(Error::parse(
                &path,
                None,
                "this cache was baked with --targets/--exclude: --update needs a bake of the whole scene",
            ));
        }
        if c.tri_hash.is_empty() {
            return Err(Error::parse(
                &path,
                None,
                "the cache records no triangles, so an update cannot tell what changed",
            ));
        }
        let want = params.result_defining();
        if let Some(d) = first_difference(&baked.params, &want) {
            return Err(Error::InvalidArgument(format!(
                "--update {}: the result-defining parameter {d}; an update must bake with the parameters of the bake it updates",
                path.display()
            )));
        }
        Ok(UpdateSource {
            path,
            cache: c,
            prev: baked,
        })
    }
}

/// The first field (alphabetically) in which `prev` and `now` differ, as `name (PREV x, now y)`.
fn first_difference(prev: &BakeParams, now: &BakeParams) -> Option<String> {
    let a = serde_json::to_value(prev).unwrap_or_default();
    let b = serde_json::to_value(now).unwrap_or_default();
    let (Some(a), Some(b)) = (a.as_object(), b.as_object()) else {
        return (prev != now).then(|| "parameters differ".to_string());
    };
    let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter().find_map(|k| {
        let (x, y) = (a.get(k), b.get(k));
        (x != y).then(|| {
            let show = |v: Option<&serde_json::Value>| v.map_or("none".into(), |v| v.to_string());
            format!("{k} differs (PREV {}, now {})", show(x), show(y))
        })
    })
}

/// Which patches of the edited scene can keep their previous estimate.
pub struct Plan {
    /// Per patch of the edited scene: the previous estimate to keep, or `None` to trace.
    pub reuse: Vec<Option<Estimate>>,
    /// Per patch, the previous bent normal / W_c to keep with its estimate, where the previous
    /// bake has them (a patch whose estimate is kept but has none is re-traced when they are
    /// wanted: [`trace_missing`]).
    pub reuse_extras: Vec<Option<Extra>>,
    /// Per patch, its sample key (and the set's key collisions, for the report).
    pub keys: PatchKeys,
    pub report: UpdateReport,
}

/// Decide, for every patch of `patches` (the whole prepared set of the edited `mesh`), whether
/// `src`'s estimate still holds.
pub fn plan(
    src: &UpdateSource,
    mesh: &Mesh,
    layout: &Layout,
    patches: &[Patch],
    lmax: f64,
) -> Plan {
    let c = &src.cache;
    let keys = patch_keys(mesh, patches);
    // Triangles as multisets: +1 per edited triangle, −1 per previous one.
    let mut net: HashMap<u64, i64> = HashMap::new();
    let new_hash: Vec<u64> = (0..mesh.triangle_count())
        .map(|t| triangle_hash(mesh, t))
        .collect();
    for &h in &new_hash {
        *net.entry(h).or_insert(0) += 1;
    }
    for &h in &c.tri_hash {
        *net.entry(h).or_insert(0) -= 1;
    }
    let old_shift = DVec3::from_array(c.shift);
    let mut changed: Vec<(DVec3, DVec3)> = Vec::new();
    let mut objects: Vec<String> = Vec::new();
    let (mut added, mut removed) = (0u64, 0u64);
    for (t, h) in new_hash.iter().enumerate() {
        if net[h] > 0 {
            added += 1;
            let v = mesh.triangle(t).map(|x| x.as_dvec3());
            changed.push(bounds(&v));
            if let Some(name) = mesh
                .tri_source
                .get(t)
                .and_then(|&s| mesh.sources.get(s as usize))
            {
                objects.push(name.clone());
            }
        }
    }
    // Which previous object each previous triangle belonged to, from the object counts.
    let mut owner: Vec<&str> = Vec::with_capacity(c.tri_hash.len());
    let mut unchanged_objects = std::collections::HashSet::new();
    let new_objects: HashMap<String, String> = cache::objects_of(mesh, &new_hash)
        .into_iter()
        .map(|o| (o.name, o.hash))
        .collect();
    for o in &c.objects {
        if new_objects.get(&o.name) == Some(&o.hash) {
            unchanged_objects.insert(o.name.as_str());
        }
        for _ in 0..o.triangles {
            owner.push(o.name.as_str());
        }
    }
    for (t, h) in c.tri_hash.iter().enumerate() {
        if net[h] < 0 {
            removed += 1;
            let v = c.tri_corners[t];
            let to_new = |k: usize| {
                DVec3::new(f64::from(v[k]), f64::from(v[k + 1]), f64::from(v[k + 2])) + old_shift
                    - mesh.shift
            };
            changed.push(bounds(&[to_new(0), to_new(3), to_new(6)]));
            if let Some(name) = owner.get(t) {
                objects.push(name.to_string());
            }
        }
    }
    objects.retain(|o| !unchanged_objects.contains(o.as_str()));
    objects.sort();
    objects.dedup();

    // Previous patches by ray inputs. Twins (the same key and ray inputs) traced the same rays
    // and hold the same estimate, so the first stands for them all; a value seen twice with
    // different keys is not trusted.
    let mut by_rays: HashMap<u64, Option<usize>> = HashMap::with_capacity(c.rays.len());
    for (j, &r) in c.rays.iter().enumerate() {
        by_rays
            .entry(r)
            .and_modify(|e| {
                if e.is_some_and(|i| c.keys[i] != c.keys[j]) {
                    *e = None;
                }
            })
            .or_insert(Some(j));
    }
    let scale = f64::from(mesh.radius());
    let reach = lmax * (1.0 + 1e-6) + 1e-5 * scale;
    let grid = Grid::new(&changed, reach);
    let mut new = 0u64;
    let mut reuse_extras = Vec::with_capacity(patches.len());
    let reuse: Vec<Option<Estimate>> = patches
        .iter()
        .zip(&keys.keys)
        .map(|(p, &k)| {
            let j = by_rays.get(&ray_inputs(mesh, p, k)).copied().flatten();
            reuse_extras.push(None);
            let Some(j) = j.filter(|&j| c.keys[j] == k) else {
                new += 1;
                return None;
            };
            let pos = p.position.as_dvec3();
            let m = pos.abs().max_element().max(scale);
            if grid.near(pos, reach + 1e-5 * m) {
                return None;
            }
            if let Some(slot) = reuse_extras.last_mut() {
                *slot = src.prev.extras.as_ref().and_then(|x| x.get(j).copied());
            }
            Some(src.prev.estimates[j])
        })
        .collect();
    // The bounds' centre moved: every re-centred coordinate, and so every ray, changed.
    let frame_changed = old_shift != mesh.shift;
    let reused: u64 = reuse.iter().filter(|r| r.is_some()).count() as u64;
    // A reused patch saves the rays a bake traces for it: its samples, or for one skipped as
    // open (no samples) the batch traced before the skip; a twin (`patch::twins`) none, as its
    // first, which shares its rays and so its reuse, was traced for both.
    let before_skip = u64::from(crate::bake::rays_before_open_skip(&src.prev.params));
    let rep = crate::patch::twins(patches, &keys.keys);
    let rays_saved = reuse
        .iter()
        .zip(patches)
        .enumerate()
        .filter(|(i, _)| rep.as_ref().is_none_or(|r| r[*i] as usize == *i))
        .filter_map(|(_, (r, p))| r.map(|e| (e, p)))
        .map(|(e, p)| match e.samples {
            0 if p.normal != glam::Vec3::ZERO => before_skip,
            n => u64::from(n),
        })
        .sum();
    let report = UpdateReport {
        from: src.path.display().to_string(),
        patches_reused: reused,
        patches_retraced: patches.len() as u64 - reused,
        patches_new: new,
        triangles_changed: added + removed,
        triangles_added: added,
        triangles_removed: removed,
        objects_changed: objects,
        rays_traced: 0,
        rays_saved,
        frame_changed,
        layout_changed: frame_of(&src.prev.layout) != frame_of(layout),
        relit_all: false,
    };
    Plan {
        reuse,
        reuse_extras,
        keys,
        report,
    }
}

/// What decides a layout's slots: mode, lightmap size and UV set.
fn frame_of(l: &Layout) -> (u8, u32, u32, usize) {
    match l {
        Layout::Vertex { .. } => (0, 0, 0, 0),
        Layout::Lightmap {
            width,
            height,
            uv_set,
            ..
        } => (1, *width, *height, *uv_set),
    }
}

fn bounds(v: &[DVec3; 3]) -> (DVec3, DVec3) {
    (v[0].min(v[1]).min(v[2]), v[0].max(v[1]).max(v[2]))
}

/// Boxes in a uniform grid of cells `reach` wide, each box entered in every cell its
/// `reach`-grown box touches (boxes spanning too many cells are kept in a list checked
/// always).
struct Grid {
    cell: f64,
    cells: HashMap<[i64; 3], Vec<u32>>,
    big: Vec<u32>,
    boxes: Vec<(DVec3, DVec3)>,
}

/// Cells one box may occupy before it goes to the always-checked list.
const MAX_CELLS: i64 = 512;

impl Grid {
    fn new(boxes: &[(DVec3, DVec3)], reach: f64) -> Grid {
        let cell = reach.max(1e-300);
        let mut g = Grid {
            cell,
            cells: HashMap::new(),
            big: Vec::new(),
            boxes: boxes.to_vec(),
        };
        for (i, &(lo, hi)) in boxes.iter().enumerate() {
            let a = g.index(lo - DVec3::splat(reach));
            let b = g.index(hi + DVec3::splat(reach));
            let span = (0..3).map(|k| b[k] - a[k] + 1).product::<i64>();
            if !(1..=MAX_CELLS).contains(&span) {
                g.big.push(i as u32);
                continue;
            }
            for x in a[0]..=b[0] {
                for y in a[1]..=b[1] {
                    for z in a[2]..=b[2] {
                        g.cells.entry([x, y, z]).or_default().push(i as u32);
                    }
                }
            }
        }
        g
    }

    fn index(&self, p: DVec3) -> [i64; 3] {
        let q = p / self.cell;
        [q.x, q.y, q.z].map(|c| c.floor().clamp(-1e15, 1e15) as i64)
    }

    /// Whether some box lies within `r` of `p`.
    fn near(&self, p: DVec3, r: f64) -> bool {
        let hit = |&i: &u32| {
            let (lo, hi) = self.boxes[i as usize];
            (lo - p).max(p - hi).max(DVec3::ZERO).length() <= r
        };
        self.big.iter().any(hit)
            || self
                .cells
                .get(&self.index(p))
                .is_some_and(|v| v.iter().any(hit))
    }
}

/// Bake `scene` into `out_dir` reusing `prev` (a previous bake's folder or cache) wherever
/// the edit cannot reach: the same files as [`bake_scene`](super::bake_scene), with
/// report.json's `update`.
pub fn update_scene(
    scene: &Path,
    out_dir: &Path,
    prev: &Path,
    opts: &BakeOptions,
    control: &Control,
) -> Result<Report> {
    let t0 = Instant::now();
    opts.params.validate()?;
    let src = UpdateSource::open(prev, &opts.params)?;
    check_output_dir(out_dir)?;
    let Opened {
        mesh,
        tracer,
        prepared,
        seconds: [t_load, t_build, t_patches],
    } = open_scene(scene, opts, control)?;
    let lmax = opts.params.lmax_for(&mesh);
    let mut plan = plan(&src, &mesh, &prepared.layout, &prepared.patches, lmax);

    let (estimates, stats, extras) = trace_missing(
        tracer.as_ref(),
        &mesh,
        &prepared.patches,
        &plan.keys.keys,
        (&plan.reuse, &plan.reuse_extras),
        &opts.params,
        control,
    )?;
    plan.report.rays_traced = stats.rays_traced;
    super::bake::finish(
        &mesh,
        tracer.as_ref(),
        prepared,
        (estimates, stats, extras),
        opts,
        out_dir,
        control,
        (t0, [t_load, t_build, t_patches]),
        Some(plan.report),
        super::Known {
            keys: plan.keys,
            inside_out: None,
        },
    )
}

/// Estimates for `patches` (sample keys `keys`): `reuse[i]` where given, else traced; with
/// the counters of what was traced (`patches`: all of them), and the extras when `params`
/// wants them (`reuse_extras[i]` kept with `reuse[i]`; a patch with no kept extra is traced).
pub(super) fn trace_missing(
    tracer: &dyn crate::backend::Backend,
    mesh: &Mesh,
    patches: &[Patch],
    keys: &[u64],
    (reuse, reuse_extras): (&[Option<Estimate>], &[Option<Extra>]),
    params: &BakeParams,
    control: &Control,
) -> Result<(Vec<Estimate>, Counters, Option<Vec<Extra>>)> {
    let wants = params.wants_extras();
    let kept = |i: usize| {
        reuse.get(i).is_some_and(|r| r.is_some())
            && (!wants || reuse_extras.get(i).is_some_and(|x| x.is_some()))
    };
    let todo: Vec<usize> = (0..patches.len()).filter(|&i| !kept(i)).collect();
    let sub: Vec<Patch> = todo.iter().map(|&i| patches[i]).collect();
    let sub_keys: Vec<u64> = todo.iter().map(|&i| keys[i]).collect();
    let traced = trace_patch_ids(tracer, mesh, &sub, Some(&sub_keys), params, control)?;
    let mut estimates: Vec<Estimate> = (0..patches.len())
        .map(|i| reuse.get(i).copied().flatten().unwrap_or_default())
        .collect();
    for (&i, e) in todo.iter().zip(&traced.estimates) {
        estimates[i] = *e;
    }
    let extras = traced.extras.map(|x| {
        let mut all: Vec<Extra> = (0..patches.len())
            .map(|i| reuse_extras.get(i).copied().flatten().unwrap_or_default())
            .collect();
        for (&i, e) in todo.iter().zip(x) {
            all[i] = e;
        }
        all
    });
    let stats = Counters {
        patches: patches.len() as u64,
        ..traced.stats
    };
    Ok((estimates, stats, extras))
}

/// What [`measure_update`] found: a full bake of the edited scene against an update to it.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct UpdateMeasure {
    pub patches: u64,
    pub full_rays: u64,
    pub full_seconds: f64,
    pub update_rays: u64,
    pub update_seconds: f64,
    pub patches_retraced: u64,
    pub triangles_changed: u64,
    /// Whether every output but report.json came out byte-identical.
    pub identical: bool,
}

/// Bake `before` into `work/prev`, then `after` in full (`work/full`) and as an update of
/// the first (`work/update`), and compare: the figures of the update row (a bench
/// can call this with its own scenes and edits).
pub fn measure_update(
    before: &Path,
    after: &Path,
    work: &Path,
    opts: &BakeOptions,
) -> Result<UpdateMeasure> {
    let control = Control::default();
    let (prev, full, upd) = (work.join("prev"), work.join("full"), work.join("update"));
    super::bake_scene(before, &prev, opts, &control)?;
    let t = Instant::now();
    let f = super::bake_scene(after, &full, opts, &control)?;
    let full_seconds = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let u = update_scene(after, &upd, &prev, opts, &control)?;
    let update_seconds = t.elapsed().as_secs_f64();
    let mut identical = true;
    for name in &f.outputs {
        if name != "report.json" {
            let a = std::fs::read(full.join(name)).map_err(|e| Error::io(&full.join(name), e))?;
            let b = std::fs::read(upd.join(name)).map_err(|e| Error::io(&upd.join(name), e))?;
            identical &= a == b;
        }
    }
    let r = u.update.unwrap_or_default();
    Ok(UpdateMeasure {
        patches: f.patches,
        full_rays: f.rays_traced,
        full_seconds,
        update_rays: u.rays_traced,
        update_seconds,
        patches_retraced: r.patches_retraced,
        triangles_changed: r.triangles_changed,
        identical,
    })
}
