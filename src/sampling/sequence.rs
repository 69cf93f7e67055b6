//! One patch's sample directions, a block of lanes at a time: the same values as
//! [`Sampler::local_direction`] followed by [`Frame::to_world`], bit for bit, computed in
//! blocks that the compiler turns into AVX-512 (with GFNI's bit reversal where the CPU has it)
//! or AVX2 code, chosen at run time (with a portable build of the same code for other CPUs:
//! identical arithmetic, so identical answers).
//!
//! Why it is fast: the scramble hashes depend only on the patch, the seed and the replicate, so
//! they are computed once per patch instead of once per sample; the Sobol points of dimensions 0
//! and 1 come from a bit reversal and four shift-and-mask steps (no loop over the bits); the concentric map
//! selects instead of branching, and its sine and cosine are a polynomial
//! ([`super::sin_cos_quarter_pi`]) the vector units evaluate a block at a time.

use super::{Frame, REPLICATES, Sampler, disk_cell, hash3, sin_cos_quarter_pi};
use glam::Vec3;

/// Lanes per block of the AVX-512 build: two registers per operation, so the sine and cosine
/// polynomials' dependent steps (a multiply, then an add: no FMA, for the portable build's
/// bits) overlap in pairs. Measured per direction, one thread, 3144 patches × 2048 samples (the
/// bench's Cornell box row): 16 lanes 3.60–3.67 ns, 32 lanes 2.82–3.20 ns, 64 lanes 2.82–3.15 ns.
const LANES_AVX512: usize = 32;
/// Lanes per block of the AVX2 build (four 8-lane registers per operation). The same harness,
/// the AVX2 build forced on our Zen 4: 32 lanes 5.25–5.57 ns per direction, 16 lanes
/// 5.72–6.65 ns; the portable build 14.9–15.8 ns.
const LANES_AVX2: usize = 32;
/// Lanes per block of the portable build (SSE2 on x86-64): 32 lanes measured slower there
/// (16.3 → 17.9–18.4 ns per direction): sixteen 128-bit registers run out.
const LANES_PORTABLE: usize = 16;

/// Reversed-bit Sobol direction numbers of dimension 1 (dimension 0's are `1 << p`), the
/// first 16 (indices are below 2^16): row `p` of Pascal's triangle mod 2, `v[p] = v[p-1] ^
/// (v[p-1] << 1)`. What [`sobol_block`] computes without a table; the tests check both
/// against `sobol_burley`.
#[cfg(test)]
const DIM1: [u32; 16] = {
    let mut v = [0u32; 16];
    v[0] = 1;
    let mut p = 1;
    while p < 16 {
        v[p] = v[p - 1] ^ (v[p - 1] << 1);
        p += 1;
    }
    v
};

/// `sobol_burley`'s Owen scramble of reversed-bit integers (`parts::owen_scramble_rev`).
#[inline(always)]
fn owen_scramble_rev(mut n: u32, scramble: u32) -> u32 {
    n ^= n.wrapping_mul(0x3d20_adea);
    n = n.wrapping_add(scramble);
    n = n.wrapping_mul((scramble >> 16) | 1);
    n ^= n.wrapping_mul(0x0552_6c56);
    n ^= n.wrapping_mul(0x53a2_2864);
    n
}

/// `sobol_burley::parts::hash`.
#[inline(always)]
fn burley_hash(mut n: u32) -> u32 {
    n ^= 0xe6fe_3beb;
    n ^= n >> 16;
    n = n.wrapping_mul(0x7feb_352d);
    n ^= n >> 15;
    n = n.wrapping_mul(0x846c_a68b);
    n ^= n >> 16;
    n
}

#[inline(always)]
fn u32_to_f32_norm(n: u32) -> f32 {
    f32::from_bits((n >> 9) | 0x3f80_0000) - 1.0
}

/// The per-replicate constants of one patch's Owen-scrambled Sobol sequence: the index
/// shuffle's hash and the two dimensions' scramble hashes (what `sobol_burley::sample_4d`
/// derives from its seed on every call).
#[derive(Clone, Copy, Debug)]
struct Scrambles {
    index: u32,
    dim: [u32; 2],
}

impl Scrambles {
    fn new(seed: u32) -> Scrambles {
        let s = seed.wrapping_mul(0x9c8f_2d3b);
        Scrambles {
            index: burley_hash(seed ^ 0x79c6_8e4a),
            dim: [burley_hash(s ^ 0x912f_69ba), burley_hash(s ^ 0x174f_18ab)],
        }
    }
}

/// The sample sequence of one patch: [`Sampler::sequence`].
#[derive(Clone, Copy, Debug)]
pub struct PatchSequence {
    sampler: Sampler,
    patch: u64,
    seed: u64,
    scrambles: [Scrambles; REPLICATES as usize],
}

impl Sampler {
    /// The sequence of patch `patch` under `seed`: [`PatchSequence::world_directions`] gives
    /// the same directions as [`Sampler::local_direction`] through a frame, in blocks.
    pub fn sequence(&self, patch: u64, seed: u64) -> PatchSequence {
        let scrambles =
            std::array::from_fn(|rep| Scrambles::new(hash3(patch, rep as u64, seed) as u32));
        PatchSequence {
            sampler: *self,
            patch,
            seed,
            scrambles,
        }
    }
}

impl PatchSequence {
    /// World directions of samples `from .. from + out.len()` through `frame`:
    /// `out[k] = frame.to_world(sampler.local_direction(patch, from + k, seed))`, bit for bit.
    pub fn world_directions(&self, frame: &Frame, from: u32, out: &mut [Vec3]) {
        self.directions::<false>(frame, from, out, &mut []);
    }

    /// [`Self::world_directions`], and `cells[k]`: the [`super::disk_cell`] of sample
    /// `from + k`'s tangent-plane point (its local direction's x and y), the key the bake
    /// orders its rays by. `cells.len()` must equal `out.len()`.
    pub fn world_directions_cells(
        &self,
        frame: &Frame,
        from: u32,
        out: &mut [Vec3],
        cells: &mut [u8],
    ) {
        assert_eq!(out.len(), cells.len(), "one cell per direction");
        self.directions::<true>(frame, from, out, cells);
    }

    #[inline(always)]
    fn directions<const CELLS: bool>(
        &self,
        frame: &Frame,
        from: u32,
        out: &mut [Vec3],
        cells: &mut [u8],
    ) {
        match self.sampler {
            Sampler::Sobol => {
                #[cfg(target_arch = "x86_64")]
                match simd() {
                    Simd::Avx512Gfni => {
                        // SAFETY: the CPU has the features `sobol_avx512_gfni` is compiled
                        // for (`simd` checked them at run time).
                        unsafe {
                            sobol_avx512_gfni::<CELLS>(self, frame, from, Out { dirs: out, cells })
                        };
                        return;
                    }
                    Simd::Avx512 => {
                        // SAFETY: the CPU has the features `sobol_avx512` is compiled for
                        // (`simd` checked them at run time).
                        unsafe {
                            sobol_avx512::<CELLS>(self, frame, from, Out { dirs: out, cells })
                        };
                        return;
                    }
                    Simd::Avx2 => {
                        // SAFETY: as above, for `sobol_avx2`'s features.
                        unsafe { sobol_avx2::<CELLS>(self, frame, from, Out { dirs: out, cells }) };
                        return;
                    }
                    Simd::Portable => {}
                }
                sobol_portable::<CELLS>(self, frame, from, Out { dirs: out, cells });
            }
            Sampler::Random => {
                for (k, d) in out.iter_mut().enumerate() {
                    let local =
                        self.sampler
                            .local_direction(self.patch, from + k as u32, self.seed);
                    if CELLS {
                        cells[k] = disk_cell(local.x, local.y);
                    }
                    *d = frame.to_world(local);
                }
            }
        }
    }
}

/// A build of the generator.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy, Debug, PartialEq)]
enum Simd {
    Avx512Gfni,
    Avx512,
    Avx2,
    Portable,
}

#[cfg(target_arch = "x86_64")]
impl Simd {
    /// The vector builds, widest first.
    const VECTOR: [Simd; 3] = [Simd::Avx512Gfni, Simd::Avx512, Simd::Avx2];

    /// Whether the CPU has every feature this build is compiled for (its `target_feature`
    /// list): the one place each build's requirements are written.
    fn runs_here(self) -> bool {
        use std::arch::is_x86_feature_detected as has;
        let avx2 = has!("avx2") && has!("fma");
        let avx512 =
            avx2 && has!("avx512f") && has!("avx512bw") && has!("avx512vl") && has!("avx512dq");
        match self {
            Simd::Avx512Gfni => avx512 && has!("gfni"),
            Simd::Avx512 => avx512,
            Simd::Avx2 => avx2,
            Simd::Portable => true,
        }
    }
}

/// The widest build of the generator the CPU can run.
#[cfg(target_arch = "x86_64")]
fn simd() -> Simd {
    use std::sync::OnceLock;
    static HAS: OnceLock<Simd> = OnceLock::new();
    *HAS.get_or_init(|| {
        Simd::VECTOR
            .into_iter()
            .find(|s| s.runs_here())
            .unwrap_or(Simd::Portable)
    })
}

/// Where a block run writes: the directions, and with `CELLS` each one's disk cell (`cells` as
/// long as `dirs`; empty without).
struct Out<'a> {
    dirs: &'a mut [Vec3],
    cells: &'a mut [u8],
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512dq,avx2,fma")]
fn sobol_avx512<const CELLS: bool>(seq: &PatchSequence, frame: &Frame, from: u32, out: Out) {
    // `fma` is enabled for the vector units only: Rust never contracts a * b + c into an FMA,
    // so the arithmetic (and every bit of the result) is the portable build's.
    sobol_blocks::<CELLS, LANES_AVX512>(seq, frame, from, out);
}

/// [`sobol_avx512`] with GFNI (Ice Lake and Zen 4 on): the compiler reverses each 32-bit
/// lane's bits (four per direction) with one affine byte transform and one byte shuffle instead
/// of nibble table look-ups. The same arithmetic, the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512dq,avx2,fma,gfni")]
fn sobol_avx512_gfni<const CELLS: bool>(seq: &PatchSequence, frame: &Frame, from: u32, out: Out) {
    sobol_blocks::<CELLS, LANES_AVX512>(seq, frame, from, out);
}

/// [`sobol_avx512`] for CPUs with AVX2 but not AVX-512 (most AMD servers before Zen 4): the
/// same code, the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn sobol_avx2<const CELLS: bool>(seq: &PatchSequence, frame: &Frame, from: u32, out: Out) {
    sobol_blocks::<CELLS, LANES_AVX2>(seq, frame, from, out);
}

fn sobol_portable<const CELLS: bool>(seq: &PatchSequence, frame: &Frame, from: u32, out: Out) {
    sobol_blocks::<CELLS, LANES_PORTABLE>(seq, frame, from, out);
}

/// The blocks of `LANES` (the last one partial), each through [`sobol_block`]; with `CELLS`,
/// each direction's disk cell into `out.cells`.
#[inline(always)]
fn sobol_blocks<const CELLS: bool, const LANES: usize>(
    seq: &PatchSequence,
    frame: &Frame,
    from: u32,
    out: Out,
) {
    let mut start = from;
    // Whole blocks are written in place; only the last, partial one goes through a copy
    // (a block built on the stack and copied out cost 7 % of the generator's time).
    let whole = out.dirs.len() / LANES * LANES;
    let (dirs, dirs_tail) = out.dirs.split_at_mut(whole);
    let mut unused = [0u8; LANES];
    let mut cell_blocks = out.cells.chunks_exact_mut(LANES);
    for chunk in dirs.chunks_exact_mut(LANES) {
        let block: &mut [Vec3; LANES] = chunk.try_into().expect("a whole block");
        let cell: &mut [u8; LANES] = match cell_blocks.next() {
            Some(c) => c.try_into().expect("a whole block"),
            None => &mut unused,
        };
        sobol_block::<CELLS, LANES>(seq, frame, start, block, cell);
        start = start.wrapping_add(LANES as u32);
    }
    if !dirs_tail.is_empty() {
        let n = dirs_tail.len();
        let mut block = [Vec3::ZERO; LANES];
        let mut cell = [0u8; LANES];
        sobol_block::<CELLS, LANES>(seq, frame, start, &mut block, &mut cell);
        dirs_tail.copy_from_slice(&block[..n]);
        if CELLS {
            out.cells[whole..whole + n].copy_from_slice(&cell[..n]);
        }
    }
}

/// `LANES` directions, samples `from .. from + LANES`: Burley's Owen-scrambled Sobol (as
/// `sobol_burley::sample_4d`, dimensions 0 and 1), the concentric map and the frame, in the
/// arithmetic of `Sampler::unit_square`, `cosine_hemisphere` and `Frame::to_world`; with
/// `CELLS`, each one's [`disk_cell`].
#[inline(always)]
fn sobol_block<const CELLS: bool, const LANES: usize>(
    seq: &PatchSequence,
    frame: &Frame,
    from: u32,
    out: &mut [Vec3; LANES],
    cells: &mut [u8; LANES],
) {
    let [s0, s1] = seq.scrambles;
    let mut a = [0f32; LANES];
    let mut b = [0f32; LANES];
    for l in 0..LANES {
        let i = from.wrapping_add(l as u32);
        let odd = !i.is_multiple_of(REPLICATES);
        let k = i / REPLICATES;
        let index_hash = if odd { s1.index } else { s0.index };
        let h0 = if odd { s1.dim[0] } else { s0.dim[0] };
        let h1 = if odd { s1.dim[1] } else { s0.dim[1] };
        let rev = owen_scramble_rev(k.reverse_bits(), index_hash);
        // Sobol over the top 16 bits of the shuffled, reversed index (as `sobol_int4_rev`):
        // bit 31 − p of `rev` selects direction number p. Dimension 0's numbers are 1 << p,
        // so its point is those bits reversed; dimension 1's (DIM1[p] has bit j iff j ⊆ p,
        // Lucas) XOR to the superset parity of the selected p, four shift-and-mask steps.
        let x0 = rev.reverse_bits() & 0xffff;
        let mut x1 = x0;
        x1 ^= (x1 >> 1) & 0x5555;
        x1 ^= (x1 >> 2) & 0x3333;
        x1 ^= (x1 >> 4) & 0x0f0f;
        x1 ^= (x1 >> 8) & 0x00ff;
        let u0 = u32_to_f32_norm(owen_scramble_rev(x0, h0).reverse_bits());
        let u1 = u32_to_f32_norm(owen_scramble_rev(x1, h1).reverse_bits());
        a[l] = 2.0 * u0 - 1.0;
        b[l] = 2.0 * u1 - 1.0;
    }
    // The concentric map (`cosine_hemisphere`) with selects instead of branches.
    let mut r = [0f32; LANES];
    let mut q = [0f32; LANES];
    let mut wide = [false; LANES];
    for l in 0..LANES {
        let (al, bl) = (a[l], b[l]);
        let zero = al == 0.0 && bl == 0.0;
        wide[l] = al * al > bl * bl;
        let (rl, num) = if wide[l] { (al, bl) } else { (bl, al) };
        q[l] = if zero { 0.0 } else { num / rl };
        r[l] = if zero { 0.0 } else { rl };
    }
    let mut sin = [0f32; LANES];
    let mut cos = [0f32; LANES];
    for l in 0..LANES {
        let (s, c) = sin_cos_quarter_pi(q[l]);
        (sin[l], cos[l]) = if wide[l] { (s, c) } else { (c, s) };
    }
    let (t, bt, n) = (frame.t, frame.b, frame.n);
    for l in 0..LANES {
        let x = r[l] * cos[l];
        let y = r[l] * sin[l];
        let z = (1.0 - x * x - y * y).max(0.0).sqrt();
        if CELLS {
            cells[l] = disk_cell(x, y);
        }
        out[l] = Vec3::new(
            t.x * x + bt.x * y + n.x * z,
            t.y * x + bt.y * y + n.y * z,
            t.z * x + bt.z * y + n.z * z,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reference(s: Sampler, frame: &Frame, patch: u64, seed: u64, i: u32) -> Vec3 {
        frame.to_world(s.local_direction(patch, i, seed))
    }

    fn bits(v: Vec3) -> [u32; 3] {
        v.to_array().map(f32::to_bits)
    }

    /// A vector build of the generator, as a function pointer.
    #[cfg(target_arch = "x86_64")]
    type Build = unsafe fn(&PatchSequence, &Frame, u32, Out);

    /// Every x86 vector build this CPU can run (the dispatcher picks only the widest).
    #[cfg(target_arch = "x86_64")]
    fn x86_builds() -> Vec<(Simd, Build)> {
        Simd::VECTOR
            .into_iter()
            .filter(|s| s.runs_here())
            .map(|s| {
                let build: Build = match s {
                    Simd::Avx512Gfni => sobol_avx512_gfni::<true>,
                    Simd::Avx512 => sobol_avx512::<true>,
                    Simd::Avx2 => sobol_avx2::<true>,
                    Simd::Portable => unreachable!("not a vector build"),
                };
                (s, build)
            })
            .collect()
    }

    /// Every build (AVX-512 with and without GFNI, AVX2 and portable, as far as the CPU runs
    /// them) gives `local_direction` through the frame bit for bit, for unaligned starts,
    /// partial blocks and the last indices a patch may use, with and without cells; the cells
    /// are the disk cells of the local directions' x and y.
    #[test]
    fn blocks_equal_one_sample_at_a_time() {
        let frames = [
            Frame::new(Vec3::Z),
            Frame::new(-Vec3::Z),
            Frame::new(Vec3::new(0.3, -0.5, 0.2).normalize()),
            Frame::new(Vec3::new(-0.9, 0.1, -0.4).normalize()),
        ];
        for s in [Sampler::Sobol, Sampler::Random] {
            for (patch, seed) in [(0u64, 0u64), (7, 1), (0xdead_beef_1234, 99), (u64::MAX, 3)] {
                let seq = s.sequence(patch, seed);
                for frame in &frames {
                    for (from, len) in [(0u32, 64usize), (5, 37), (1000, 16), (131_000, 72)] {
                        let mut out = vec![Vec3::ZERO; len];
                        seq.world_directions(frame, from, &mut out);
                        let mut with = vec![Vec3::ZERO; len];
                        let mut cells = vec![0u8; len];
                        seq.world_directions_cells(frame, from, &mut with, &mut cells);
                        let mut port = vec![Vec3::ZERO; len];
                        let mut port_cells = vec![0u8; len];
                        if s == Sampler::Sobol {
                            sobol_portable::<true>(
                                &seq,
                                frame,
                                from,
                                Out {
                                    dirs: &mut port,
                                    cells: &mut port_cells,
                                },
                            );
                        } else {
                            port.copy_from_slice(&out);
                            port_cells.copy_from_slice(&cells);
                        }
                        #[cfg(target_arch = "x86_64")]
                        if s == Sampler::Sobol {
                            for (name, build) in x86_builds() {
                                let mut v = vec![Vec3::ZERO; len];
                                let mut c = vec![0u8; len];
                                let to = Out {
                                    dirs: &mut v,
                                    cells: &mut c,
                                };
                                // SAFETY: `x86_builds` lists only the builds whose features
                                // the CPU reported.
                                unsafe { build(&seq, frame, from, to) };
                                for k in 0..len {
                                    assert_eq!(bits(v[k]), bits(out[k]), "{name:?}, sample {k}");
                                    assert_eq!(c[k], cells[k], "{name:?} cell, sample {k}");
                                }
                            }
                        }
                        for k in 0..len {
                            let i = from + k as u32;
                            let want = bits(reference(s, frame, patch, seed, i));
                            assert_eq!(bits(out[k]), want, "{s:?} patch {patch} sample {i}");
                            assert_eq!(bits(with[k]), want, "with cells, sample {i}");
                            assert_eq!(bits(port[k]), want, "portable, sample {i}");
                            let local = s.local_direction(patch, i, seed);
                            assert_eq!(cells[k], disk_cell(local.x, local.y), "cell, sample {i}");
                            assert_eq!(port_cells[k], cells[k], "portable cell, sample {i}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn dimension_1_direction_numbers_are_sobol_burleys() {
        // sobol_burley's unscrambled dimension 1 at index 2^p (reversed bits) is DIM1[p].
        for (p, &v) in DIM1.iter().enumerate() {
            let want = sobol_burley::parts::sobol_rev((1u32 << p).reverse_bits(), 1);
            assert_eq!(v, want, "p = {p}");
            assert_eq!(
                sobol_burley::parts::sobol_rev((1u32 << p).reverse_bits(), 0),
                1 << p
            );
        }
    }
}
