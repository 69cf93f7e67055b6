//! Sample directions: (patch key, sample index, seed) → a cosine-weighted direction in the
//! patch's tangent frame. Nothing here depends on threads, tiles or backends, which is what makes
//! every bake reproducible for any thread count.
//!
//! May use: nothing else in the crate.

mod order;
mod sequence;

pub use order::{TRACE_CHUNK, coherent_order, disk_cell, trace_order};
pub use sequence::PatchSequence;

use glam::Vec3;

/// Number of independent Owen scrambles a patch's Sobol samples are split into: sample `i`
/// belongs to scramble `i % REPLICATES` and is point `i / REPLICATES` of that scramble's
/// sequence. Independent scrambles make the error estimable (randomised QMC); each costs
/// accuracy (for AO-like integrands the error of R scrambles of N/R points is about R^0.25 times
/// that of one scramble of N), so we use two, each split into [`SUBNETS`] blocks for the error.
pub const REPLICATES: u32 = 2;

/// Aligned sub-nets per scramble used to estimate the error (see `model::Accumulator`).
pub const SUBNETS: u32 = 4;

/// The largest sample count a patch may take (Sobol index limit × replicates).
pub const MAX_SAMPLES: u32 = 65536 * REPLICATES;

/// How the unit square is sampled before the cosine mapping.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Sampler {
    /// Owen-scrambled Sobol (Burley 2020), in [`REPLICATES`] independent scrambles.
    #[default]
    Sobol,
    /// Hash-based pseudo-random numbers: the baseline for convergence benchmarks.
    Random,
}

impl Sampler {
    pub fn parse(s: &str) -> Option<Sampler> {
        match s {
            "sobol" => Some(Sampler::Sobol),
            "random" => Some(Sampler::Random),
            _ => None,
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            Sampler::Sobol => "sobol",
            Sampler::Random => "random",
        }
    }

    /// Whether samples are i.i.d. (so the per-sample variance formula is honest).
    pub fn is_iid(&self) -> bool {
        matches!(self, Sampler::Random)
    }

    /// The point of the unit square for sample `index` of patch `patch`.
    #[inline]
    pub fn unit_square(&self, patch: u64, index: u32, seed: u64) -> [f32; 2] {
        match self {
            Sampler::Sobol => {
                let rep = index % REPLICATES;
                let k = index / REPLICATES;
                let s = hash3(patch, u64::from(rep), seed) as u32;
                // Dimensions 0 and 1: `sample_4d` computes the same values as two `sample`
                // calls (same index shuffle and per-dimension scrambles) in one SIMD pass.
                let [x, y, _, _] = sobol_burley::sample_4d(k, 0, s);
                [x, y]
            }
            Sampler::Random => {
                let h = hash3(patch, u64::from(index), seed ^ 0x9e37_79b9_7f4a_7c15);
                [to_unit(h as u32), to_unit((h >> 32) as u32)]
            }
        }
    }

    /// A cosine-weighted direction about +z for sample `index` of patch `patch`.
    #[inline]
    pub fn local_direction(&self, patch: u64, index: u32, seed: u64) -> Vec3 {
        cosine_hemisphere(self.unit_square(patch, index, seed))
    }
}

#[inline]
fn to_unit(x: u32) -> f32 {
    // 24 bits: exact in f32 and strictly below 1.
    (x >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// SplitMix64 finaliser over three keys: a stateless hash, so any sample can be drawn in any
/// order on any thread.
#[inline]
pub fn hash3(a: u64, b: u64, c: u64) -> u64 {
    let mut z = a
        .wrapping_mul(0x9e37_79b9_7f4a_7c15)
        .wrapping_add(b.wrapping_mul(0xc2b2_ae3d_27d4_eb4f))
        .wrapping_add(c.wrapping_mul(0x1656_67b1_9e37_79f9))
        .wrapping_add(0x2545_f491_4f6c_dd1d);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Concentric (Shirley–Chiu) map to the disk, lifted to the hemisphere: pdf = cos θ / π. The
/// concentric map keeps the stratification of low-discrepancy points.
///
/// The angle is φ = π/4 · q in the wedge around ±x (q = b/a) and π/2 − π/4 · q around ±y
/// (q = a/b), so its sine and cosine are those of π/4 · q, swapped around ±y: one
/// [`sin_cos_quarter_pi`], our own arithmetic rather than the C library's `sincosf`, so the
/// directions are the same on every platform (and a block of lanes computes it at once,
/// [`PatchSequence`]).
#[inline]
pub fn cosine_hemisphere(u: [f32; 2]) -> Vec3 {
    let a = 2.0 * u[0] - 1.0;
    let b = 2.0 * u[1] - 1.0;
    let zero = a == 0.0 && b == 0.0;
    let wide = a * a > b * b;
    let (r, num) = if wide { (a, b) } else { (b, a) };
    let q = if zero { 0.0 } else { num / r };
    let r = if zero { 0.0 } else { r };
    let (s, c) = sin_cos_quarter_pi(q);
    let (s, c) = if wide { (s, c) } else { (c, s) };
    let x = r * c;
    let y = r * s;
    let z = (1.0 - x * x - y * y).max(0.0).sqrt();
    Vec3::new(x, y, z)
}

/// sin and cos of π/4 · q for q in [−1, 1]: Taylor polynomials of degree 9 and 10 in f32
/// (truncation error below (π/4)¹¹/11! ≈ 2e-9, under a tenth of an f32 ulp near 1; rounding
/// adds at most about one ulp), plain multiplies and adds (no FMA), so every IEEE platform
/// gives the same bits.
#[inline(always)]
pub fn sin_cos_quarter_pi(q: f32) -> (f32, f32) {
    let t = std::f32::consts::FRAC_PI_4 * q;
    let t2 = t * t;
    let s = t
        * (1.0
            + t2 * (-1.0 / 6.0
                + t2 * (1.0 / 120.0 + t2 * (-1.0 / 5040.0 + t2 * (1.0 / 362_880.0)))));
    let c = 1.0
        + t2 * (-0.5
            + t2 * (1.0 / 24.0
                + t2 * (-1.0 / 720.0 + t2 * (1.0 / 40_320.0 + t2 * (-1.0 / 3_628_800.0)))));
    (s, c)
}

/// An orthonormal frame with `n` as its z axis (Duff et al. 2017, branchless).
#[derive(Clone, Copy, Debug)]
pub struct Frame {
    pub t: Vec3,
    pub b: Vec3,
    pub n: Vec3,
}

impl Frame {
    pub fn new(n: Vec3) -> Frame {
        let sign = 1.0f32.copysign(n.z);
        let a = -1.0 / (sign + n.z);
        let b = n.x * n.y * a;
        Frame {
            t: Vec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x),
            b: Vec3::new(b, sign + n.y * n.y * a, -n.y),
            n,
        }
    }

    #[inline]
    pub fn to_world(&self, v: Vec3) -> Vec3 {
        self.t * v.x + self.b * v.y + self.n * v.z
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The 4-wide Sobol call gives exactly the two one-dimension calls it replaced, over the
    /// whole index range a patch can use (bake outputs stay byte for byte what they were).
    #[test]
    fn sobol_4d_matches_two_1d_samples() {
        for seed in [0u32, 1, 0xdead_beef, u32::MAX] {
            for k in (0..MAX_SAMPLES / REPLICATES).step_by(7).chain([65535]) {
                let s = seed.wrapping_add(k.wrapping_mul(0x9e37_79b9));
                let [x, y, _, _] = sobol_burley::sample_4d(k, 0, s);
                assert_eq!(x.to_bits(), sobol_burley::sample(k, 0, s).to_bits());
                assert_eq!(y.to_bits(), sobol_burley::sample(k, 1, s).to_bits());
            }
        }
    }

    #[test]
    fn the_accumulators_unrolled_sizes_are_the_bakes() {
        // `model::Accumulator::estimate` unrolls its block sums for these sizes only.
        assert_eq!(
            (crate::model::BAKE_R, crate::model::BAKE_S),
            (REPLICATES as usize, SUBNETS as usize)
        );
    }

    #[test]
    fn frame_is_orthonormal() {
        for n in [
            Vec3::Z,
            -Vec3::Z,
            Vec3::X,
            Vec3::new(0.3, -0.5, 0.2).normalize(),
            Vec3::new(0.0, 0.0, -1.0),
        ] {
            let f = Frame::new(n);
            assert!((f.t.length() - 1.0).abs() < 1e-5 && (f.b.length() - 1.0).abs() < 1e-5);
            assert!(
                f.t.dot(f.b).abs() < 1e-5 && f.t.dot(n).abs() < 1e-5 && f.b.dot(n).abs() < 1e-5
            );
        }
    }

    #[test]
    fn cosine_directions_have_mean_cos_two_thirds() {
        for s in [Sampler::Sobol, Sampler::Random] {
            let n = 4096;
            let mean: f64 = (0..n)
                .map(|i| f64::from(s.local_direction(7, i, 1).z))
                .sum::<f64>()
                / f64::from(n);
            // E[cos θ] under pdf cos θ/π is 2/3.
            assert!((mean - 2.0 / 3.0).abs() < 0.01, "{s:?}: {mean}");
        }
    }

    /// Our sine and cosine of π/4 · q agree with f64's `sin_cos` to within two f32 ulps, and
    /// the directions stay on the unit hemisphere.
    #[test]
    fn quarter_pi_sin_cos_is_accurate() {
        for i in -100_000..=100_000 {
            let q = i as f32 / 100_000.0;
            let (s, c) = sin_cos_quarter_pi(q);
            let (ws, wc) = (std::f64::consts::FRAC_PI_4 * f64::from(q)).sin_cos();
            let ulp =
                |x: f64| 2.0 * f64::from(f32::EPSILON) * x.abs().max(f64::from(f32::MIN_POSITIVE));
            assert!((f64::from(s) - ws).abs() <= ulp(ws), "sin at {q}");
            assert!((f64::from(c) - wc).abs() <= ulp(wc), "cos at {q}");
        }
        for u in [
            [0.5, 0.5],
            [0.0, 0.0],
            [1.0 - f32::EPSILON, 0.3],
            [0.2, 0.9],
            [0.75, 0.25],
        ] {
            let d = cosine_hemisphere(u);
            assert!((d.length() - 1.0).abs() < 1e-6 && d.z >= 0.0, "{u:?}: {d}");
        }
    }

    #[test]
    fn samples_depend_only_on_keys() {
        let a = Sampler::Sobol.unit_square(42, 17, 3);
        let _ = Sampler::Sobol.unit_square(1, 2, 3);
        assert_eq!(a, Sampler::Sobol.unit_square(42, 17, 3));
        assert_ne!(a, Sampler::Sobol.unit_square(43, 17, 3));
    }
}
