//! The order a patch's rays are traced in: its samples regrouped so that each packet the
//! backend makes of them (consecutive rays sharing the origin) is a narrow cone of directions
//! instead of a spread over the whole hemisphere. Sobol samples are stratified: any 64
//! consecutive ones cover the hemisphere evenly, so a packet of them reaches almost every node
//! near the patch. Sorted by where they fall on the disk of the concentric map, a packet's rays
//! enter the same children and a packet traversal visits far fewer nodes.
//!
//! Only the tracing order changes: the bake scatters each ray's answer back to its sample index
//! before anything is summed, so estimates are the same bit for bit.
//!
//! May use: nothing outside `sampling`.

use super::{Frame, PatchSequence};
use glam::Vec3;

/// Samples of one patch generated, ordered and traced together: the unit the ordering sorts
/// within (more samples per unit, narrower cones per packet; a multiple of every packet width).
pub const TRACE_CHUNK: usize = 1024;

/// Cells per side of the grid over the disk (`GRID²` buckets, in Morton order).
const GRID: usize = 8;
const CELLS: usize = GRID * GRID;

/// The bits of `v` (below 8) spread to every other bit: half a Morton code.
#[inline(always)]
fn spread3(v: u32) -> u32 {
    (v & 1) | (v & 2) << 1 | (v & 4) << 2
}

/// The cell of a point `(x, y)` of the unit disk (a sample's tangent-plane coordinates, as
/// the concentric map makes them) on a `GRID × GRID` grid over [-1, 1]², as its Morton code:
/// the key [`coherent_order`] sorts by. The direction generator computes it beside each
/// direction ([`super::PatchSequence::world_directions_cells`]), where `x` and `y` are still
/// in registers.
#[inline(always)]
pub fn disk_cell(x: f32, y: f32) -> u8 {
    // Clamped as floats (`max` first also turns a NaN into 0), then truncated without Rust's
    // saturating cast, whose NaN and range checks keep a loop of these scalar.
    let half = GRID as f32 * 0.5;
    let top = (GRID - 1) as f32;
    let cx = ((x + 1.0) * half).max(0.0).min(top);
    let cy = ((y + 1.0) * half).max(0.0).min(top);
    // SAFETY: `cx` and `cy` are finite and in [0, GRID − 1] (max/min above), so they fit a
    // u32.
    let (cx, cy): (u32, u32) = unsafe { (cx.to_int_unchecked(), cy.to_int_unchecked()) };
    (spread3(cx) | spread3(cy) << 1) as u8
}

/// `order[k]`: the index of the `k`-th ray to trace: the samples sorted by their
/// [`disk_cell`] (`cells[i]`, below `GRID²`), stably, so ties keep sample order.
/// `cells.len()` ≤ [`TRACE_CHUNK`].
///
/// On CPUs with AVX-512 VBMI2, chunks of at least 96 rays (`VECTOR_SORT_MIN`) are sorted by a
/// vector radix sort (`coherent_order_vbmi2`), whose answer is the same permutation: the
/// scalar counting sort costs about 4 cycles a ray (two passes of dependent loads and stores),
/// a twentieth of a cheap ray's whole cost.
pub fn coherent_order(cells: &[u8], order: &mut [u16]) {
    #[cfg(target_arch = "x86_64")]
    if cells.len() >= VECTOR_SORT_MIN && vbmi2() {
        // SAFETY: the CPU has the features `coherent_order_vbmi2` is compiled for (`vbmi2`
        // checked them at run time).
        unsafe { coherent_order_vbmi2(cells, order) };
        return;
    }
    coherent_order_scalar(cells, order);
}

/// [`coherent_order`] as a counting sort: the reference the vector sort must equal.
fn coherent_order_scalar(cells: &[u8], order: &mut [u16]) {
    let n = cells.len();
    assert!(n <= TRACE_CHUNK && order.len() >= n, "at most one chunk");
    let mut start = [0u16; CELLS + 1];
    for &c in cells {
        start[c as usize % CELLS + 1] += 1;
    }
    for i in 0..CELLS {
        start[i + 1] += start[i];
    }
    for (i, &c) in cells.iter().enumerate() {
        let at = &mut start[c as usize % CELLS];
        order[*at as usize] = i as u16;
        *at += 1;
    }
}

/// The smallest chunk the vector sort takes. Measured per ray, one thread, cache-hot cells
/// of Sobol chunks (Zen 4): 64 rays 1.40 (scalar) / 1.60–1.70 ns (vector), 96 rays 1.28 /
/// 0.91, 128 rays 1.26 / 0.82, 448 rays 1.27–1.42 / 0.55–0.59, 1024 rays 1.18–1.29 / 0.67–0.68:
/// below about 96 the vector sort's fixed cost (three passes over four runs) dominates.
#[cfg(target_arch = "x86_64")]
const VECTOR_SORT_MIN: usize = 96;

/// Whether the CPU has what [`coherent_order_vbmi2`] is compiled for.
#[cfg(target_arch = "x86_64")]
fn vbmi2() -> bool {
    use std::arch::is_x86_feature_detected as has;
    use std::sync::OnceLock;
    static HAS: OnceLock<bool> = OnceLock::new();
    *HAS.get_or_init(|| {
        has!("avx512f")
            && has!("avx512bw")
            && has!("avx512vl")
            && has!("avx512vbmi2")
            && has!("popcnt")
    })
}

/// [`coherent_order_scalar`]'s permutation by a least-significant-digit radix sort, 32 rays a
/// vector. Each ray is one 16-bit key, its cell above its index (`cell << 10 | i`: an index
/// of a chunk fits 10 bits, a cell 6), so sorting the keys sorts by cell with ties in index
/// order, the counting sort's stable order. Three passes of two bits each split the keys
/// into four buckets, stably: per bucket a compare, a compress (VBMI2's `vpcompressw`) and a
/// store to that bucket's run, and the runs concatenated are the next pass's input.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vbmi2,popcnt")]
fn coherent_order_vbmi2(cells: &[u8], order: &mut [u16]) {
    use std::arch::x86_64::*;
    use std::mem::MaybeUninit;
    const V: usize = 32;
    // A bucket run's buffer: a whole chunk, and a vector's slack for the 32-lane stores.
    const CAP: usize = TRACE_CHUNK + V;
    let n = cells.len();
    assert!(n <= TRACE_CHUNK && order.len() >= n, "at most one chunk");
    // Two sets of four bucket runs, ping-ponged: a pass reads one set's runs in bucket order
    // (the concatenation, never copied) and splits them into the other set. Uninitialised:
    // only what a run's length covers is ever read (loads are masked to it), and zeroing
    // 17 KB per chunk would cost as much as a 64-ray chunk's sort.
    let mut runs = [[[MaybeUninit::<u16>::uninit(); CAP]; 4]; 2];
    let mut lens = [[0usize; 4]; 2];
    let mask = |left: usize| -> __mmask32 {
        if left >= V {
            u32::MAX
        } else {
            (1u32 << left) - 1
        }
    };
    let lane = _mm512_set_epi16(
        31, 30, 29, 28, 27, 26, 25, 24, 23, 22, 21, 20, 19, 18, 17, 16, 15, 14, 13, 12, 11, 10, 9,
        8, 7, 6, 5, 4, 3, 2, 1, 0,
    );
    for j in 0..n.div_ceil(V) {
        let m = mask(n - j * V);
        // SAFETY: the masked load reads only lanes below `n`, inside `cells`.
        let c = unsafe { _mm256_maskz_loadu_epi8(m, cells.as_ptr().add(j * V).cast()) };
        let c = _mm512_and_si512(_mm512_cvtepu8_epi16(c), _mm512_set1_epi16(CELLS as i16 - 1));
        let k = _mm512_or_si512(
            _mm512_slli_epi16::<10>(c),
            _mm512_add_epi16(lane, _mm512_set1_epi16((j * V) as i16)),
        );
        // SAFETY: the masked store writes lanes below `n` ≤ `CAP` of run 0.
        unsafe { _mm512_mask_storeu_epi16(runs[0][0].as_mut_ptr().add(j * V).cast(), m, k) };
    }
    lens[0][0] = n;
    for (pass, shift) in [10i16, 12, 14].into_iter().enumerate() {
        let (lo, hi) = runs.split_at_mut(1);
        let (src, dst) = if pass % 2 == 0 {
            (&lo[0], &mut hi[0])
        } else {
            (&hi[0], &mut lo[0])
        };
        let (src_len, mut dst_len) = (lens[pass % 2], [0usize; 4]);
        for (run, &len) in src.iter().zip(&src_len) {
            for j in 0..len.div_ceil(V) {
                let m = mask(len - j * V);
                // SAFETY: masked to the run's first `len` entries, all written by the pass
                // before.
                let k = unsafe { _mm512_maskz_loadu_epi16(m, run.as_ptr().add(j * V).cast()) };
                let digit = _mm512_and_si512(
                    _mm512_srlv_epi16(k, _mm512_set1_epi16(shift)),
                    _mm512_set1_epi16(3),
                );
                for (b, (out, at)) in dst.iter_mut().zip(&mut dst_len).enumerate() {
                    let sel = _mm512_mask_cmpeq_epi16_mask(m, digit, _mm512_set1_epi16(b as i16));
                    let packed = _mm512_maskz_compress_epi16(sel, k);
                    // SAFETY: `*at` counts keys already split off, at most `n − 1` before
                    // this block's last, so the 32-lane store ends within `CAP`.
                    unsafe { _mm512_storeu_si512(out.as_mut_ptr().add(*at).cast(), packed) };
                    *at += sel.count_ones() as usize;
                }
            }
        }
        lens[(pass + 1) % 2] = dst_len;
    }
    // Three passes end in set 1: its runs, concatenated and stripped of the cells, are the order.
    let mut at = 0;
    for (run, &len) in runs[1].iter().zip(&lens[1]) {
        for j in 0..len.div_ceil(V) {
            let m = mask(len - j * V);
            // SAFETY: masked to the run's written entries.
            let k = unsafe { _mm512_maskz_loadu_epi16(m, run.as_ptr().add(j * V).cast()) };
            let i = _mm512_and_si512(k, _mm512_set1_epi16(TRACE_CHUNK as i16 - 1));
            // SAFETY: the runs hold `n` keys in all, so lanes below `m` end within
            // `order[..n]`.
            unsafe { _mm512_mask_storeu_epi16(order.as_mut_ptr().add(at + j * V).cast(), m, i) };
        }
        at += len;
    }
}

/// Samples `from .. from + dirs.len()` (at most [`TRACE_CHUNK`]) of `seq` through `frame` into
/// `dirs`, and into `order` the order to trace them in: [`coherent_order`] when they fill more
/// than one packet of `packet` rays, else as generated (one packet holds them all, so their
/// order would change nothing). `cells` is scratch as long as `dirs`. The bake traces its
/// chunks in this order, and the bench's pipeline rows give the kernel the same rays through it.
pub fn trace_order(
    seq: &PatchSequence,
    frame: &Frame,
    from: u32,
    packet: usize,
    dirs: &mut [Vec3],
    cells: &mut [u8],
    order: &mut [u16],
) {
    let m = dirs.len();
    if m > packet {
        seq.world_directions_cells(frame, from, dirs, &mut cells[..m]);
        coherent_order(&cells[..m], &mut order[..m]);
    } else {
        seq.world_directions(frame, from, dirs);
        for (k, o) in order[..m].iter_mut().enumerate() {
            *o = k as u16;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::Sampler;

    /// Cells are Morton codes of the 8 × 8 grid over [-1, 1]²: x in the even bits, y in the
    /// odd ones; the edges and a NaN land in the border cells.
    #[test]
    fn disk_cells_are_morton_codes_of_the_grid() {
        let at = |i: u32| -1.0 + (i as f32 + 0.5) / 4.0;
        for j in 0..8u32 {
            for i in 0..8u32 {
                let mut want = 0u32;
                for b in 0..3 {
                    want |= (i >> b & 1) << (2 * b) | (j >> b & 1) << (2 * b + 1);
                }
                assert_eq!(u32::from(disk_cell(at(i), at(j))), want, "cell ({i}, {j})");
            }
        }
        assert_eq!(disk_cell(-1.0, -1.0), 0);
        assert_eq!(disk_cell(1.0, 1.0), 63);
        assert_eq!(disk_cell(f32::NAN, -2.0), 0);
        assert_eq!(disk_cell(f32::INFINITY, f32::NEG_INFINITY), 0b010101);
    }

    /// The vector radix sort gives the counting sort's permutation: every chunk length up to
    /// [`TRACE_CHUNK`] (whole vectors and tails), cells that repeat in runs or not at all,
    /// and bytes above the cell range (reduced as the counting sort reduces them).
    #[test]
    fn the_vector_sort_equals_the_counting_sort() {
        #[cfg(target_arch = "x86_64")]
        if vbmi2() {
            let mut state = 0x9e37_79b9_7f4a_7c15u64;
            let mut next = || {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                state
            };
            let lens = (0..=70).chain([95, 96, 97, 448, 511, 512, 1000, 1023, 1024]);
            for n in lens {
                for kind in 0..4 {
                    let cells: Vec<u8> = (0..n)
                        .map(|i| match kind {
                            0 => (next() % 64) as u8,
                            1 => next() as u8,
                            2 => (i / 37 % 64) as u8,
                            _ => 63 - (i % 3) as u8,
                        })
                        .collect();
                    let mut want = vec![0u16; n];
                    coherent_order_scalar(&cells, &mut want);
                    let mut got = vec![7u16; n + 3];
                    // SAFETY: `vbmi2` checked the CPU's features.
                    unsafe { coherent_order_vbmi2(&cells, &mut got) };
                    assert_eq!(&got[..n], &want[..], "{n} cells, kind {kind}");
                    assert_eq!(&got[n..], &[7, 7, 7], "nothing written past n");
                }
            }
        }
    }

    /// The order is a permutation, and its 64-ray packets are narrow cones: their directions'
    /// spread (1 − the length of their mean) is under a quarter of the sample order's packets,
    /// which each cover the whole hemisphere.
    #[test]
    fn order_is_a_permutation_that_groups_nearby_directions() {
        let frame = Frame::new(Vec3::new(0.3, -0.5, 0.8).normalize());
        let seq = Sampler::Sobol.sequence(42, 7);
        let mut dirs = vec![Vec3::ZERO; 512];
        let mut cells = vec![0u8; 512];
        seq.world_directions_cells(&frame, 0, &mut dirs, &mut cells);
        let mut order = vec![0u16; 512];
        coherent_order(&cells, &mut order);
        let mut seen = order.clone();
        seen.sort_unstable();
        assert_eq!(seen, (0..512).collect::<Vec<u16>>());
        // Mean angular spread (1 − |mean direction|) per packet, sorted vs as generated.
        let spread = |ids: &[u16]| {
            let packets: Vec<f32> = ids
                .chunks(64)
                .map(|p| 1.0 - (p.iter().map(|&i| dirs[i as usize]).sum::<Vec3>() / 64.0).length())
                .collect();
            packets.iter().sum::<f32>() / packets.len() as f32
        };
        let natural: Vec<u16> = (0..512).collect();
        assert!(
            spread(&order) < 0.25 * spread(&natural),
            "sorted {} vs natural {}",
            spread(&order),
            spread(&natural)
        );
    }
}
