//! Splitting one bake into shards that a cluster scheduler (Slurm job arrays, Kubernetes
//! Indexed Jobs) runs independently, and merging their partial results into exactly the files
//! a single bake writes.
//!
//! A shard is a contiguous range of the bake's tiles in the scheduler's spatial order
//! (`bake::tile_order`, Morton order, chunks of `tile_size` patches), with boundaries on the
//! tile edge nearest to an equal split of the patch count. Each patch is traced with the key
//! it has in the whole set ([`crate::bake::trace_patch_ids`]), so every estimate is bit-identical to the one an
//! unsharded bake computes, and a merge of any N shards is byte-identical to it.
//!
//! Shard I of N writes two files into the shared output directory:
//! - `shard-I-of-N.cache`: the [`cache`] format holding only this shard's patches, in range
//!   order (its layout describes those patches: `vertex` with the shard's patch count, or
//!   `lightmap` with their texels); its header's `params.shard` names the shard.
//! - `shard-I-of-N.json`: the [`Manifest`] (scene hash, result-defining parameters, shard,
//!   range, counts, per-phase timings, rays, and the FNV-1a 64 of the partial file), written
//!   after the partial so a manifest always has its partial.
//!
//! Both are thin compositions over [`Baked`]: a shard bakes [`Baked::select`] of the patches,
//! a merge [`Baked::scatter`]s the parts back and hands the whole to [`write_outputs`].

use super::{BakeOptions, Opened, check_output_dir, open_scene, write_outputs};
use crate::backend::{self, BackendKind};
use crate::bake::{BakeParams, Control, tile_order, with_pool};
use crate::baked::{Baked, Counters};
use crate::error::{Error, Result};
use crate::model::Estimate;
use crate::output::cache::{self, Cache, ShardRecord};
use crate::output::report::{Report, Timings};
use crate::output::write_atomic;
use crate::patch::{Target, patch_keys, prepare};
use crate::scene::fnv1a;
use serde::{Deserialize, Serialize};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The `kind` of every shard manifest.
pub const MANIFEST_KIND: &str = "obscurance-shard";
/// Manifest format version.
pub const MANIFEST_FORMAT: u32 = 1;

/// Shard `index` (0-based) of `count`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardSpec {
    pub index: u32,
    pub count: u32,
}

impl std::fmt::Display for ShardSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl ShardSpec {
    /// A checked spec: `count ≥ 1`, `index < count`.
    pub fn new(index: u32, count: u32) -> Result<ShardSpec> {
        if count == 0 {
            return Err(Error::InvalidArgument(
                "the shard count must be at least 1".into(),
            ));
        }
        if index >= count {
            return Err(Error::InvalidArgument(format!(
                "shard index {index} is out of range for {count} shards (indices are 0-based: 0 to {})",
                count - 1
            )));
        }
        Ok(ShardSpec { index, count })
    }

    /// Parse `I/N` (0-based I).
    pub fn parse(s: &str) -> Result<ShardSpec> {
        let bad = || {
            Error::InvalidArgument(format!(
                "--shard expects I/N with 0-based I (e.g. 0/4), or auto; got '{s}'"
            ))
        };
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let i: u32 = i.trim().parse().map_err(|_| bad())?;
        let n: u32 = n.trim().parse().map_err(|_| bad())?;
        ShardSpec::new(i, n)
    }

    /// The shard to bake from `--shard` (`I/N` or `auto`) and `--shards N`, taking what is not
    /// given from the scheduler's environment (`env` looks a variable up):
    /// the index from `SLURM_ARRAY_TASK_ID`, else `JOB_COMPLETION_INDEX` (Kubernetes Indexed
    /// Jobs); the count from `--shards`, else `SLURM_ARRAY_TASK_COUNT`. A Slurm retry of one
    /// task (`--array=K`) sees a task count of 1, so scripts should pass `--shards N`.
    pub fn resolve(
        shard: Option<&str>,
        shards: Option<u32>,
        env: impl Fn(&str) -> Option<String>,
    ) -> Result<ShardSpec> {
        if let Some(s) = shard.filter(|s| *s != "auto") {
            let spec = ShardSpec::parse(s)?;
            if let Some(n) = shards.filter(|&n| n != spec.count) {
                return Err(Error::InvalidArgument(format!(
                    "--shard {s} disagrees with --shards {n}"
                )));
            }
            return Ok(spec);
        }
        let var = |name: &str| -> Result<Option<u32>> {
            match env(name) {
                None => Ok(None),
                Some(v) if v.trim().is_empty() => Ok(None),
                Some(v) => v.trim().parse().map(Some).map_err(|_| {
                    Error::InvalidArgument(format!("{name}='{v}' is not a shard index or count"))
                }),
            }
        };
        let (index, from) = match var("SLURM_ARRAY_TASK_ID")? {
            Some(i) => (i, "SLURM_ARRAY_TASK_ID"),
            None => match var("JOB_COMPLETION_INDEX")? {
                Some(i) => (i, "JOB_COMPLETION_INDEX"),
                None => {
                    return Err(Error::InvalidArgument(
                        "no shard index: give --shard I/N, or run as a Slurm array task (SLURM_ARRAY_TASK_ID) \
                         or a Kubernetes Indexed Job (JOB_COMPLETION_INDEX)"
                            .into(),
                    ));
                }
            },
        };
        let count = match shards {
            Some(n) => n,
            None => var("SLURM_ARRAY_TASK_COUNT")?.ok_or_else(|| {
                Error::InvalidArgument(format!(
                    "{from}={index} gives the shard index but no shard count: add --shards N"
                ))
            })?,
        };
        ShardSpec::new(index, count)
    }

    /// `shard-I-of-N`, the stem of this shard's files.
    pub fn stem(&self) -> String {
        format!("shard-{}-of-{}", self.index, self.count)
    }
}

/// The patch ranges (positions in tile order) of `count` shards over `patches` patches in tiles
/// of `tile`: boundary k is the tile edge nearest to k·patches/count, so shards differ by at
/// most one tile and a tile is never split.
pub fn shard_ranges(patches: usize, tile: usize, count: u32) -> Vec<Range<usize>> {
    let tile = tile.max(1) as u128;
    let n = patches as u128;
    let count = u128::from(count.max(1));
    let bound = |k: u128| -> usize {
        if k == count {
            return patches;
        }
        let ideal = k * n / count;
        (((ideal + tile / 2) / tile * tile).min(n)) as usize
    };
    (0..count).map(|k| bound(k)..bound(k + 1)).collect()
}

/// Seconds per phase of one shard. `load + build + patches + order` is the per-shard overhead
/// a single bake pays once.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ShardTimings {
    pub load: f64,
    pub build: f64,
    pub patches: f64,
    /// Tile order and the shard split.
    pub order: f64,
    pub trace: f64,
    pub write: f64,
    pub total: f64,
}

/// How the shard was baked besides the result-defining parameters: what the merge needs to
/// write the same files as a single bake.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShardOutputs {
    /// `"target": "vertex"`, or `"lightmap"` with `"resolution"`.
    #[serde(flatten)]
    pub target: Target,
    pub uv_set: Option<usize>,
    pub dilate: u32,
    pub preview: bool,
    pub backend: BackendKind,
    /// `--targets` / `--exclude` (absent: everything receives).
    #[serde(default, skip_serializing_if = "crate::scene::Targets::is_all")]
    pub targets: crate::scene::Targets,
}

/// `shard-I-of-N.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`MANIFEST_KIND`].
    pub kind: String,
    pub format: u32,
    pub obscurance_version: String,
    /// The scene file, absolute.
    pub scene: String,
    /// FNV-1a 64 of the scene file, hex.
    pub scene_hash: String,
    /// [`BakeParams::result_defining`].
    pub params: BakeParams,
    /// Patches per tile: it decides the split, so every shard of a bake must share it.
    pub tile_size: usize,
    pub outputs: ShardOutputs,
    pub shard: ShardSpec,
    /// Positions `[start, end)` in the tile order of all the bake's patches.
    pub range: [u64; 2],
    /// Patches of the whole bake.
    pub patches_total: u64,
    pub counts: Counters,
    pub timings: ShardTimings,
    /// The ray backend that traced.
    pub backend: String,
    /// File name of the partial cache, next to the manifest.
    pub partial: String,
    pub partial_bytes: u64,
    /// FNV-1a 64 of the partial file's bytes, hex.
    pub partial_checksum: String,
    /// For `bake --shard --update`: what this shard reused.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub update: Option<UpdateRecord>,
}

/// A shard manifest's `update`: the previous bake and what of this shard's range came from it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UpdateRecord {
    pub from: String,
    pub patches_reused: u64,
    pub patches_retraced: u64,
}

fn outputs_of(opts: &BakeOptions) -> ShardOutputs {
    ShardOutputs {
        target: opts.target,
        uv_set: opts.uv_set,
        dilate: opts.dilate,
        preview: opts.preview,
        backend: opts.backend,
        targets: opts.targets.clone(),
    }
}

/// Bake shard `spec` of `scene` into `out_dir` (shared by every shard of the bake): writes
/// `shard-I-of-N.cache` and `shard-I-of-N.json` and returns the manifest. Lights are not
/// sharded: merge the shards, then `relight` the merged cache.
pub fn bake_shard(
    scene: &Path,
    out_dir: &Path,
    opts: &BakeOptions,
    spec: ShardSpec,
    control: &Control,
) -> Result<Manifest> {
    bake_shard_update(scene, out_dir, opts, spec, None, control)
}

/// [`bake_shard`] as an incremental update of `prev` (a previous whole bake's folder or
/// cache, see [`super::update_scene`]): the shard re-traces only the patches of its range
/// the edit can reach and takes the others' estimates from `prev`, so the merge is still
/// byte-identical to a full bake of the edited scene.
pub fn bake_shard_update(
    scene: &Path,
    out_dir: &Path,
    opts: &BakeOptions,
    spec: ShardSpec,
    prev: Option<&Path>,
    control: &Control,
) -> Result<Manifest> {
    let t0 = Instant::now();
    opts.params.validate()?;
    let src = prev
        .map(|p| super::update::UpdateSource::open(p, &opts.params))
        .transpose()?;
    let spec = ShardSpec::new(spec.index, spec.count)?;
    if opts.lights.is_some() {
        return Err(Error::invalid(
            "lights",
            "cannot be sharded: bake the shards without it, merge, then run `relight` on the merged obscurance.cache",
        ));
    }
    check_output_dir(out_dir)?;
    let Opened {
        mesh,
        tracer,
        prepared,
        seconds: [t_load, t_build, t_patches],
    } = open_scene(scene, opts, control)?;

    let t = Instant::now();
    let tile = opts.params.tile_size.max(1);
    let order = tile_order(&mesh, &prepared.patches);
    let range = shard_ranges(order.len(), tile, spec.count)[spec.index as usize].clone();
    let ids: Vec<u32> = order[range.clone()].to_vec();
    let n = prepared.patches.len();
    let whole = Baked::new(
        prepared,
        vec![Estimate::default(); n],
        &opts.params,
        Counters::default(),
    );
    let mut part = whole.select(&ids);
    let plan = src.as_ref().map(|src| {
        super::update::plan(
            src,
            &mesh,
            &whole.layout,
            &whole.patches,
            opts.params.lmax_for(&mesh),
        )
    });
    let all_keys = match &plan {
        Some(p) => p.keys.keys.clone(),
        None => patch_keys(&mesh, &whole.patches).keys,
    };
    let keys: Vec<u64> = ids.iter().map(|&i| all_keys[i as usize]).collect();
    let reuse: Vec<Option<Estimate>> = match &plan {
        Some(p) => ids.iter().map(|&i| p.reuse[i as usize]).collect(),
        None => Vec::new(),
    };
    let reuse_extras: Vec<_> = match &plan {
        Some(p) => ids.iter().map(|&i| p.reuse_extras[i as usize]).collect(),
        None => Vec::new(),
    };
    let t_order = t.elapsed().as_secs_f64();

    let (estimates, stats, extras) = super::update::trace_missing(
        tracer.as_ref(),
        &mesh,
        &part.patches,
        &keys,
        (&reuse, &reuse_extras),
        &opts.params,
        control,
    )?;
    part.estimates = estimates;
    part.stats = stats;
    part.extras = extras;
    let reused = reuse.iter().flatten().count() as u64;

    let t = Instant::now();
    let scene_abs = std::fs::canonicalize(&mesh.path).unwrap_or_else(|_| mesh.path.clone());
    // The part's own keys (as its cache has always recorded them), not the whole set's.
    let partial = Cache::record(
        &mesh,
        &part,
        &patch_keys(&mesh, &part.patches).keys,
        &opts.targets,
        None,
        Some(ShardRecord {
            index: spec.index,
            count: spec.count,
            range: [range.start, range.end],
        }),
    );
    let partial_name = format!("{}.cache", spec.stem());
    let partial_path = out_dir.join(&partial_name);
    let bytes = cache::encode_for(&partial_path, &partial)?;
    write_atomic(&partial_path, &bytes)?;
    let s = &part.stats;
    let mut manifest = Manifest {
        kind: MANIFEST_KIND.into(),
        format: MANIFEST_FORMAT,
        obscurance_version: env!("CARGO_PKG_VERSION").into(),
        scene: scene_abs.display().to_string(),
        scene_hash: format!("{:016x}", mesh.file_hash),
        params: opts.params.result_defining(),
        tile_size: tile,
        outputs: outputs_of(opts),
        shard: spec,
        range: [range.start as u64, range.end as u64],
        patches_total: order.len() as u64,
        counts: s.clone(),
        timings: ShardTimings {
            load: t_load,
            build: t_build,
            patches: t_patches,
            order: t_order,
            trace: s.trace_seconds,
            write: 0.0,
            total: 0.0,
        },
        backend: tracer.describe(),
        partial: partial_name,
        partial_bytes: bytes.len() as u64,
        partial_checksum: format!("{:016x}", fnv1a(&bytes)),
        update: src.map(|s| UpdateRecord {
            from: s.path.display().to_string(),
            patches_reused: reused,
            patches_retraced: ids.len() as u64 - reused,
        }),
    };
    manifest.timings.write = t.elapsed().as_secs_f64();
    manifest.timings.total = t0.elapsed().as_secs_f64();
    let mut text = serde_json::to_string_pretty(&manifest).map_err(|e| Error::Encode {
        path: out_dir.join(format!("{}.json", spec.stem())),
        format: "shard manifest",
        reason: e.to_string(),
    })?;
    text.push('\n');
    write_atomic(
        &out_dir.join(format!("{}.json", spec.stem())),
        text.as_bytes(),
    )?;
    Ok(manifest)
}

/// What a merge may choose; everything else comes from the manifests.
#[derive(Clone, Debug, Default)]
pub struct MergeOptions {
    /// Worker threads for the previews; 0 uses every core.
    pub threads: usize,
    /// Backend for the previews; `None`: the one the shards were baked with.
    pub backend: Option<BackendKind>,
    /// Skip the PNG previews even if the shards asked for them.
    pub no_preview: bool,
}

/// A manifest read from `path`.
struct Found {
    path: PathBuf,
    m: Manifest,
}

impl Found {
    fn name(&self) -> String {
        format!("shard {} ({})", self.m.shard, self.path.display())
    }
}

/// The most shards one bake may be split into: the merge allocates per shard, so a manifest
/// must not make it allocate without bound.
pub const MAX_SHARDS: u32 = 1 << 20;

/// Parse one shard manifest's bytes (`path` is for messages): the kind, the format and the
/// shard spec (`index < count ≤ MAX_SHARDS`) are checked.
pub fn parse_manifest(path: &Path, bytes: &[u8]) -> Result<Manifest> {
    let m: Manifest = serde_json::from_slice(bytes)
        .map_err(|e| Error::parse(path, Some(e.line()), format!("not a shard manifest: {e}")))?;
    if m.kind != MANIFEST_KIND || m.format != MANIFEST_FORMAT {
        return Err(Error::parse(
            path,
            None,
            format!(
                "not a shard manifest of format {MANIFEST_FORMAT} (kind '{}', format {})",
                m.kind, m.format
            ),
        ));
    }
    ShardSpec::new(m.shard.index, m.shard.count)
        .map_err(|e| Error::parse(path, None, e.to_string()))?;
    if m.shard.count > MAX_SHARDS {
        return Err(Error::parse(
            path,
            None,
            format!(
                "shard count {} exceeds the supported {MAX_SHARDS}",
                m.shard.count
            ),
        ));
    }
    Ok(m)
}

/// The shard manifests (`shard-*.json`) in `dir`, by file name.
fn read_manifests(dir: &Path) -> Result<Vec<Found>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension().is_some_and(|e| e == "json")
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("shard-"))
        })
        .collect();
    paths.sort();
    if paths.is_empty() {
        return Err(Error::parse(
            dir,
            None,
            "no shard manifests (shard-*.json) in this directory",
        ));
    }
    paths
        .into_iter()
        .map(|path| {
            let text = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
            let m = parse_manifest(&path, &text)?;
            Ok(Found { path, m })
        })
        .collect()
}

/// The first field in which two manifests disagree on what decides the merged result.
fn difference(a: &Manifest, b: &Manifest) -> Option<String> {
    if a.scene_hash != b.scene_hash {
        return Some(format!(
            "scene hash {} vs {} (scene {} vs {})",
            b.scene_hash, a.scene_hash, b.scene, a.scene
        ));
    }
    if a.shard.count != b.shard.count {
        return Some(format!(
            "shard count {} vs {}",
            b.shard.count, a.shard.count
        ));
    }
    if a.params != b.params {
        let (va, vb) = (
            serde_json::to_value(&a.params).unwrap_or_default(),
            serde_json::to_value(&b.params).unwrap_or_default(),
        );
        let keys: Vec<String> = va
            .as_object()
            .into_iter()
            .flatten()
            .filter(|(k, v)| vb.get(k.as_str()) != Some(*v))
            .map(|(k, v)| {
                format!(
                    "{k} {} vs {v}",
                    vb.get(k.as_str()).cloned().unwrap_or_default()
                )
            })
            .collect();
        return Some(format!("bake parameters differ: {}", keys.join(", ")));
    }
    if a.tile_size != b.tile_size {
        return Some(format!(
            "tile size {} vs {} (it decides the split)",
            b.tile_size, a.tile_size
        ));
    }
    if a.outputs != b.outputs {
        return Some(format!(
            "output options differ: {:?} vs {:?}",
            b.outputs, a.outputs
        ));
    }
    if a.patches_total != b.patches_total {
        return Some(format!(
            "patch count {} vs {}",
            b.patches_total, a.patches_total
        ));
    }
    None
}

/// Check that the manifests in `dir` form one complete, consistent bake: the same scene,
/// parameters and split, each shard exactly once, their ranges tiling every patch. Returns
/// them by shard index.
pub fn check_manifests(dir: &Path) -> Result<Vec<(PathBuf, Manifest)>> {
    let found = read_manifests(dir)?;
    let first = &found[0];
    for f in &found[1..] {
        if let Some(d) = difference(&first.m, &f.m) {
            return Err(Error::parse(
                &f.path,
                None,
                format!("{} does not belong with {}: {d}", f.name(), first.name()),
            ));
        }
    }
    let n = first.m.shard.count;
    let mut by_index: Vec<Option<&Found>> = vec![None; n as usize];
    for f in &found {
        let i = f.m.shard.index;
        let slot = by_index.get_mut(i as usize).ok_or_else(|| {
            Error::parse(
                &f.path,
                None,
                format!("shard index {i} is out of range for {n} shards"),
            )
        })?;
        if let Some(prev) = slot {
            return Err(Error::parse(
                &f.path,
                None,
                format!(
                    "duplicate shard: {} is also given by {}",
                    f.name(),
                    prev.path.display()
                ),
            ));
        }
        *slot = Some(f);
    }
    let missing: Vec<String> = (0..n)
        .filter(|&i| by_index[i as usize].is_none())
        .map(|i| format!("{i}/{n}"))
        .collect();
    if !missing.is_empty() {
        return Err(Error::parse(
            dir,
            None,
            format!(
                "missing shard{} {} (no shard-I-of-{n}.json here): re-run `obscurance bake --shard I/{n}` for {}",
                if missing.len() > 1 { "s" } else { "" },
                missing.join(", "),
                if missing.len() > 1 { "each" } else { "it" }
            ),
        ));
    }
    let expected = shard_ranges(first.m.patches_total as usize, first.m.tile_size, n);
    let mut out = Vec::with_capacity(n as usize);
    let mut covered = 0u64;
    for (i, f) in by_index.into_iter().flatten().enumerate() {
        let [s, e] = f.m.range;
        if s != covered {
            let what = if s < covered {
                "overlaps the shard before it"
            } else {
                "leaves a gap after the shard before it"
            };
            return Err(Error::parse(
                &f.path,
                None,
                format!(
                    "{} covers patches {s}..{e}, which {what} (which ended at {covered})",
                    f.name()
                ),
            ));
        }
        let want = &expected[i];
        if (s as usize, e as usize) != (want.start, want.end) || f.m.counts.patches != e - s {
            return Err(Error::parse(
                &f.path,
                None,
                format!(
                    "{} covers patches {s}..{e} ({} traced), but this split has {}..{}",
                    f.name(),
                    f.m.counts.patches,
                    want.start,
                    want.end
                ),
            ));
        }
        covered = e;
        out.push((f.path.clone(), f.m.clone()));
    }
    if covered != first.m.patches_total {
        return Err(Error::parse(
            dir,
            None,
            format!(
                "the shards cover {covered} of {} patches",
                first.m.patches_total
            ),
        ));
    }
    Ok(out)
}

/// Merge the shards in `dir` into `out_dir`: the same files a single bake writes (through
/// [`write_outputs`]), with report.json's counts and timings summed over the shards.
pub fn merge(
    dir: &Path,
    out_dir: &Path,
    mopts: &MergeOptions,
    control: &Control,
) -> Result<Report> {
    let t0 = Instant::now();
    let shards = check_manifests(dir)?;
    check_output_dir(out_dir)?;
    let (first_path, first) = &shards[0];
    let scene = PathBuf::from(&first.scene);
    let hash = u64::from_str_radix(&first.scene_hash, 16).map_err(|_| {
        Error::parse(
            first_path,
            None,
            format!("bad scene_hash '{}'", first.scene_hash),
        )
    })?;
    let mesh = super::load_receivers_unchanged(
        &scene,
        hash,
        first_path,
        &Default::default(),
        &first.outputs.targets,
    )?;
    let t_load = t0.elapsed().as_secs_f64();
    let target = first.outputs.target;
    let t = Instant::now();
    let prepared = prepare(&mesh, target, first.outputs.uv_set)?;
    if prepared.patches.len() as u64 != first.patches_total {
        return Err(Error::parse(
            first_path,
            None,
            format!(
                "the shards describe {} patches but the scene gives {}",
                first.patches_total,
                prepared.patches.len()
            ),
        ));
    }
    let order = tile_order(&mesh, &prepared.patches);
    let t_patches = t.elapsed().as_secs_f64();

    let n = prepared.patches.len();
    let atlas = prepared.atlas.clone();
    let mut baked = Baked::new(
        prepared,
        vec![Estimate::default(); n],
        &first.params,
        Counters::default(),
    );
    let mut sum = ShardTimings::default();
    for (path, m) in &shards {
        let part_path = path.with_file_name(&m.partial);
        let name = format!("shard {} ({})", m.shard, part_path.display());
        let bytes = std::fs::read(&part_path).map_err(|e| {
            Error::parse(
                &part_path,
                None,
                format!(
                    "cannot read the partial of {name} ({e}); re-run `obscurance bake --shard {}`",
                    m.shard
                ),
            )
        })?;
        let sum_hex = format!("{:016x}", fnv1a(&bytes));
        if bytes.len() as u64 != m.partial_bytes || sum_hex != m.partial_checksum {
            return Err(Error::parse(
                &part_path,
                None,
                format!(
                    "corrupt partial of {name}: {} bytes with checksum {sum_hex}, its manifest says {} bytes with {}; re-run `obscurance bake --shard {}`",
                    bytes.len(),
                    m.partial_bytes,
                    m.partial_checksum,
                    m.shard
                ),
            ));
        }
        let part = cache::decode(&bytes).map_err(|e| {
            Error::parse(&part_path, None, format!("corrupt partial of {name}: {e}"))
        })?;
        let [s, e] = m.range;
        let ids = &order[s as usize..e as usize];
        if part.patches() != ids.len() || part.scene_hash != mesh.file_hash {
            return Err(Error::parse(
                &part_path,
                None,
                format!("partial of {name} does not match its manifest"),
            ));
        }
        let (mut part, _) = part.baked(&part_path)?;
        part.stats = m.counts.clone();
        baked.scatter(ids, &part).map_err(|e| match e {
            Error::Invalid { reason, .. } => {
                Error::parse(&part_path, None, format!("partial of {name}: {reason}"))
            }
            e => e,
        })?;
        let t = &m.timings;
        sum.load += t.load;
        sum.build += t.build;
        sum.patches += t.patches + t.order;
        sum.trace += t.trace;
        sum.write += t.write;
        sum.total += t.total;
    }
    if control.is_cancelled() {
        return Err(Error::Cancelled);
    }
    let t = Instant::now();
    let kind = mopts.backend.unwrap_or(first.outputs.backend);
    let tracer = backend::build(kind, &mesh)?;
    let t_build = t.elapsed().as_secs_f64();
    let opts = BakeOptions {
        params: BakeParams {
            threads: mopts.threads,
            tile_size: first.tile_size,
            ..first.params.clone()
        },
        target,
        uv_set: first.outputs.uv_set,
        dilate: first.outputs.dilate,
        preview: first.outputs.preview && !mopts.no_preview,
        preview_size: super::RENDER_SIZE,
        backend: kind,
        lights: None,
        generate_uvs: false,
        texel_size: None,
        outputs: None,
        load: Default::default(),
        targets: first.outputs.targets.clone(),
    };
    let t = Instant::now();
    let mut report = with_pool(mopts.threads, || {
        write_outputs(
            atlas.as_ref().map_or(&mesh, |g| &g.mesh),
            tracer.as_ref(),
            &baked,
            None,
            &opts,
            out_dir,
        )
    })??;
    let t_write = t.elapsed().as_secs_f64();
    let merge_total = t0.elapsed().as_secs_f64();
    report.timings = Timings {
        load: sum.load + t_load,
        build: sum.build + t_build,
        patches: sum.patches + t_patches,
        trace: sum.trace,
        light: 0.0,
        write: sum.write + t_write,
        total: sum.total + merge_total,
    };
    if let Some(obj) = report.params.as_object_mut() {
        obj.insert(
            "cluster".into(),
            serde_json::json!({
                "shards": first.shard.count,
                "merged_from": std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf()).display().to_string(),
                "merge_seconds": { "load": t_load, "patches": t_patches, "build": t_build, "write": t_write, "total": merge_total },
                "per_shard": shards.iter().map(|(_, m)| serde_json::json!({
                    "shard": m.shard.to_string(), "range": m.range, "rays_traced": m.counts.rays_traced,
                    "timings": m.timings, "backend": m.backend,
                })).collect::<Vec<_>>(),
            }),
        );
    }
    report.write(&out_dir.join("report.json"))?;
    Ok(report)
}
