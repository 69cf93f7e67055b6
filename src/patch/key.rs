//! Patch keys: what a patch's sample sequence is keyed by. A key is a hash of the patch's own
//! geometry (its file-space position and its normal), never of its index, so an edit elsewhere
//! in the file (an object deleted before it, triangles reordered) leaves its samples, and so
//! its estimate, unchanged. Equal geometry on different triangles (overlapping texels) would
//! give equal keys for different rays: [`patch_keys`] detects every such duplicate and
//! disambiguates it by its rank among its equals in patch order (a stable tiebreak), counting
//! them. Twins, equal geometry on the same triangle (a UV seam's split vertices), trace the
//! same rays and keep one key; [`twins`] finds them so the bake traces each once.
//!
//! [`ray_inputs`] hashes everything besides the geometry around it that fixes a patch's rays
//! (key, position, normal, its triangle's corners, the frame's shift and scale): two patches
//! with the same value trace the same rays, which is what an incremental update checks before
//! it reuses an estimate.

use super::Patch;
use crate::scene::Mesh;
use rayon::prelude::*;
use std::collections::{HashMap, HashSet};
use std::hash::{BuildHasherDefault, Hasher};

/// A hasher for keys that are already [`mix`] outputs: the key is its own hash (SipHash on a
/// million lightmap texels cost a second).
#[derive(Default)]
struct PreMixed(u64);

impl Hasher for PreMixed {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        // Only u64 keys are hashed here; fold anything else in, byte by byte.
        for &b in bytes {
            self.0 = (self.0.rotate_left(8)) ^ u64::from(b);
        }
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = v;
    }
}

type KeyMap<V> = HashMap<u64, V, BuildHasherDefault<PreMixed>>;
type KeySet = HashSet<u64, BuildHasherDefault<PreMixed>>;

/// The key of every patch of a set, and how many duplicates had to be disambiguated.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct PatchKeys {
    pub keys: Vec<u64>,
    /// Patches whose geometry key equalled an earlier patch's on another triangle (re-keyed
    /// by rank; twins on the same triangle are not counted).
    pub collisions: u64,
}

/// A 64-bit mix of a sequence of words (a SplitMix64 finaliser per word): stable across
/// platforms and builds.
pub fn mix(words: impl IntoIterator<Item = u64>) -> u64 {
    let mut h: u64 = 0x6a09_e667_f3bc_c909;
    for w in words {
        let mut z = (h ^ w).wrapping_add(0x9e37_79b9_7f4a_7c15);
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        h = z ^ (z >> 31);
    }
    h
}

/// The raw (not yet disambiguated) key of one patch: its position in file coordinates (f64
/// bits) and its normal (f32 bits).
fn raw_key(mesh: &Mesh, p: &Patch) -> u64 {
    let f = mesh.to_file(p.position);
    mix([
        f.x.to_bits(),
        f.y.to_bits(),
        f.z.to_bits(),
        u64::from(p.normal.x.to_bits()),
        u64::from(p.normal.y.to_bits()),
        u64::from(p.normal.z.to_bits()),
    ])
}

/// The keys of `patches` (a whole bake's set: a shard selects from it). Unique: the k-th
/// patch (k ≥ 1, in patch order) with an already-seen raw key gets `mix(raw, k)`, re-mixed
/// until unused.
pub fn patch_keys(mesh: &Mesh, patches: &[Patch]) -> PatchKeys {
    let raw: Vec<u64> = patches.par_iter().map(|p| raw_key(mesh, p)).collect();
    // Almost always every raw key is unique: a parallel sort proves it, in a third of the time
    // the single-threaded count below takes on a million texels.
    let mut sorted = raw.clone();
    sorted.par_sort_unstable();
    if sorted.windows(2).all(|w| w[0] != w[1]) {
        return PatchKeys {
            keys: raw,
            collisions: 0,
        };
    }
    // Only patches whose raw key recurs need a second look, in patch order (ranks go by first
    // occurrence); the sorted keys answer "does it recur" and "is it taken" by bisection.
    let recurs = |r: u64| {
        let lo = sorted.partition_point(|&x| x < r);
        sorted.get(lo + 1) == Some(&r)
    };
    let repeated: Vec<usize> = (0..raw.len())
        .into_par_iter()
        .filter(|&i| recurs(raw[i]))
        .collect();
    let mut keys = raw;
    // Keys made here, beyond the raw ones in `sorted`.
    let mut made: KeySet = KeySet::default();
    let mut rank: KeyMap<u64> = KeyMap::default();
    // Twins (equal geometry and the same triangle) trace the same rays: they share a key, so
    // the bake traces them once (`twins`). Only patches on different triangles are re-keyed.
    let mut twin: HashMap<(u64, Option<u32>), u64, BuildHasherDefault<PreMixed>> =
        HashMap::default();
    let mut collisions = 0;
    for i in repeated {
        let r = keys[i];
        let tri = patches[i].tri;
        if let Some(&key) = twin.get(&(r, tri)) {
            keys[i] = key;
            continue;
        }
        let k = rank.entry(r).or_insert(0);
        *k += 1;
        let key = if *k == 1 {
            r
        } else {
            collisions += 1;
            let mut key = mix([r, *k]);
            while sorted.binary_search(&key).is_ok() || !made.insert(key) {
                key = mix([key, *k]);
            }
            key
        };
        twin.insert((r, tri), key);
        keys[i] = key;
    }
    PatchKeys { keys, collisions }
}

/// For each patch the index of the first patch with the same key, position, normal and
/// triangle (itself when it is the first): twins trace the same rays, so the bake traces the
/// first and copies its estimate. `None` when every patch is the only one of its kind.
pub fn twins(patches: &[Patch], keys: &[u64]) -> Option<Vec<u32>> {
    let mut rep = super::first_of_equal(keys.to_vec());
    let mut any = false;
    for (i, r) in rep.iter_mut().enumerate() {
        if *r as usize == i {
            continue;
        }
        let (a, b) = (&patches[i], &patches[*r as usize]);
        // Equal keys of different geometry (a 64-bit hash collision) are not twins.
        let same = a.position.to_array().map(f32::to_bits)
            == b.position.to_array().map(f32::to_bits)
            && a.normal.to_array().map(f32::to_bits) == b.normal.to_array().map(f32::to_bits)
            && a.tri == b.tri;
        if same {
            any = true;
        } else {
            *r = i as u32;
        }
    }
    any.then_some(rep)
}

/// A hash of what fixes the rays of patch `p` keyed `key` in `mesh`'s frame, besides the
/// geometry they may hit and the bake parameters: equal values trace equal rays.
pub fn ray_inputs(mesh: &Mesh, p: &Patch, key: u64) -> u64 {
    let v = |x: glam::Vec3| [x.x, x.y, x.z].map(|c| u64::from(c.to_bits()));
    // The triangle's 9 corner words, or one u64::MAX word without a triangle (on the stack: this
    // runs once per patch, a million times for a 1024² lightmap).
    let (tri, tri_len) = match p.tri {
        Some(t) if (t as usize) < mesh.triangle_count() => {
            let mut w = [0u64; 9];
            for (i, &c) in mesh.triangle(t as usize).iter().enumerate() {
                w[3 * i..3 * i + 3].copy_from_slice(&v(c));
            }
            (w, 9)
        }
        _ => ([u64::MAX; 9], 1),
    };
    mix([key]
        .into_iter()
        .chain(v(p.position))
        .chain(v(p.normal))
        .chain(tri.into_iter().take(tri_len))
        .chain([
            mesh.shift.x.to_bits(),
            mesh.shift.y.to_bits(),
            mesh.shift.z.to_bits(),
            u64::from(mesh.radius().to_bits()),
            mesh.diagonal().to_bits(),
        ]))
}
