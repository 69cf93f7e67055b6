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

use super::Frame;
use glam::Vec3;

/// Samples of one patch generated, ordered and traced together: the unit the ordering sorts
/// within (more samples per unit, narrower cones per packet; a multiple of every packet width).
pub const TRACE_CHUNK: usize = 1024;

/// Cells per side of the grid over the disk (`GRID²` buckets, in Morton order).
const GRID: usize = 8;
const CELLS: usize = GRID * GRID;

/// Morton codes of the 8 × 8 cells, row by row (`MORTON[8y + x]`).
const MORTON: [u8; CELLS] = {
    let mut m = [0u8; CELLS];
    let mut i = 0;
    while i < CELLS {
        let (x, y) = (i % GRID, i / GRID);
        let sx = (x & 1) | (x & 2) << 1 | (x & 4) << 2;
        let sy = (y & 1) | (y & 2) << 1 | (y & 4) << 2;
        m[i] = (sx | sy << 1) as u8;
        i += 1;
    }
    m
};

/// `order[k]`: the index in `dirs` of the `k`-th ray to trace: the directions sorted by their
/// cell on the disk of `frame` (tangent-plane coordinates in [-1, 1]² on a `GRID × GRID` grid,
/// cells in Morton order), stably, so ties keep sample order. `dirs.len()` ≤ [`TRACE_CHUNK`].
pub fn coherent_order(frame: &Frame, dirs: &[Vec3], order: &mut [u16]) {
    let n = dirs.len();
    debug_assert!(n <= TRACE_CHUNK && order.len() >= n);
    let mut cells = [0u8; TRACE_CHUNK];
    // A plain loop over f32 and i32 (no saturating float-to-usize casts) so it vectorises.
    let half = GRID as f32 * 0.5;
    let (t, b) = (frame.t, frame.b);
    for (c, d) in cells[..n].iter_mut().zip(dirs) {
        let x = ((d.x * t.x + d.y * t.y + d.z * t.z + 1.0) * half) as i32;
        let y = ((d.x * b.x + d.y * b.y + d.z * b.z + 1.0) * half) as i32;
        let (x, y) = (x.clamp(0, GRID as i32 - 1), y.clamp(0, GRID as i32 - 1));
        *c = (y * GRID as i32 + x) as u8;
    }
    let mut start = [0u16; CELLS + 1];
    for c in &mut cells[..n] {
        *c = MORTON[*c as usize];
        start[*c as usize + 1] += 1;
    }
    for i in 0..CELLS {
        start[i + 1] += start[i];
    }
    for (i, &c) in cells[..n].iter().enumerate() {
        let at = &mut start[c as usize];
        order[*at as usize] = i as u16;
        *at += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::Sampler;

    /// The order is a permutation, and its 64-ray packets are narrow cones: their directions'
    /// spread (1 − the length of their mean) is under a quarter of the sample order's packets,
    /// which each cover the whole hemisphere.
    #[test]
    fn order_is_a_permutation_that_groups_nearby_directions() {
        let frame = Frame::new(Vec3::new(0.3, -0.5, 0.8).normalize());
        let seq = Sampler::Sobol.sequence(42, 7);
        let mut dirs = vec![Vec3::ZERO; 512];
        seq.world_directions(&frame, 0, &mut dirs);
        let mut order = vec![0u16; 512];
        coherent_order(&frame, &dirs, &mut order);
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
