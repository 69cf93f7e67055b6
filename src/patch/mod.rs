//! Patches: the surface points at which w is evaluated. Each has a position in the mesh's
//! re-centred frame, a unit outward normal and, where known, the triangle it lies on. A key
//! made from its own geometry ([`patch_keys`]) seeds its random sequence, so a patch's result
//! never depends on threads, tiles, shards, backends or on its index in the file.
//!
//! May use: `scene`, `error`.

pub mod atlas;
mod key;
mod layout;
mod orient;
mod points;
pub mod seams;
mod texel;
mod vertex;

pub use key::{PatchKeys, mix, patch_keys, ray_inputs, twins};
pub use layout::{
    DEFAULT_DILATE, DEFAULT_LIGHTMAP_RESOLUTION, Layout, Prepared, Target, UvInfo, UvRequest,
    prepare, prepare_with, regenerate_atlas,
};
pub use orient::{InsideOut, inside_out_parts, inside_out_warning};
pub use points::{parse_points_csv, read_points_csv};
pub use texel::{TexelPatches, default_uv_set, texel_patches};
pub use vertex::{area_weighted_normals, vertex_normals, vertex_patches, welded_normals};

use glam::Vec3;
use rayon::prelude::*;

/// One point to evaluate.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Patch {
    /// Position in the mesh's re-centred f32 frame.
    pub position: Vec3,
    /// Unit outward normal.
    pub normal: Vec3,
    /// The triangle the point lies on, if known.
    pub tri: Option<u32>,
}

/// 30-bit Morton code (10 bits per axis) of `p` inside the box `[lo, hi]`: the tile order that
/// keeps nearby patches (and so coherent rays) together.
pub fn morton(p: Vec3, lo: Vec3, hi: Vec3) -> u32 {
    let ext = (hi - lo).max(Vec3::splat(f32::MIN_POSITIVE));
    let q = ((p - lo) / ext).clamp(Vec3::ZERO, Vec3::ONE) * 1023.0;
    fn spread(mut x: u32) -> u32 {
        x &= 0x3ff;
        x = (x | (x << 16)) & 0x0300_00ff;
        x = (x | (x << 8)) & 0x0300_f00f;
        x = (x | (x << 4)) & 0x030c_30c3;
        x = (x | (x << 2)) & 0x0924_9249;
        x
    }
    spread(q.x as u32) | (spread(q.y as u32) << 1) | (spread(q.z as u32) << 2)
}

/// For each index, the first index whose key is equal. A parallel sort of (key, index), whose
/// runs of equal keys are each led by their lowest index; a serial map of first occurrences
/// took 20–30 ms of the samurai monastery's 160 k vertices, twice, and 75 ms of a million
/// texels' twins.
pub(crate) fn first_of_equal<K: Ord + Send>(keys: Vec<K>) -> Vec<u32> {
    let mut sorted: Vec<(K, u32)> = keys
        .into_par_iter()
        .enumerate()
        .map(|(i, k)| (k, i as u32))
        .collect();
    sorted.par_sort_unstable();
    let mut first: Vec<u32> = (0..sorted.len() as u32).collect();
    for run in sorted.chunk_by(|a, b| a.0 == b.0) {
        let lead = run[0].1;
        for &(_, i) in &run[1..] {
            first[i as usize] = lead;
        }
    }
    first
}
