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
pub fn coherent_order(cells: &[u8], order: &mut [u16]) {
    let n = cells.len();
    debug_assert!(n <= TRACE_CHUNK && order.len() >= n);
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
