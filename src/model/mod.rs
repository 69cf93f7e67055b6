//! The maths of the paper: the mapping ρ(L), the estimator of the obscurance w(P) with its
//! standard error, and eq. (5)–(6) of the full model. No I/O and no tracing, so everything here is
//! tested against closed forms.
//!
//! With cosine-weighted directions (pdf cos α / π), `w = (1/π)∫ρ(L) cos α dω` is simply the
//! mean of ρ over the samples; an open point has w = 1.
//!
//! May use: nothing else in the crate but `error`.

pub mod extras;
pub mod light;

use crate::error::{Error, Result};

/// The empirical mapping from the distance of the first hit to the energy arriving from that
/// direction. Monotone, bounded, and 1 for L ≥ L_max.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Rho {
    /// 0 for a hit closer than L_max, else 1: classic ambient occlusion.
    Step,
    /// L / L_max.
    Linear,
    /// √(L / L_max).
    Sqrt,
    /// (1 − e^(−L/τ)) / (1 − e^(−L_max/τ)), continuous at L_max.
    Exp { tau: f64 },
}

impl Rho {
    /// The names [`Rho::parse`] accepts.
    pub const NAMES: [&'static str; 4] = ["step", "linear", "sqrt", "exp"];

    /// Parse `step`, `linear`, `sqrt` or `exp` (which takes `tau`, required positive).
    pub fn parse(name: &str, tau: Option<f64>) -> Result<Rho> {
        match name {
            "step" => Ok(Rho::Step),
            "linear" => Ok(Rho::Linear),
            "sqrt" => Ok(Rho::Sqrt),
            "exp" => {
                let tau = tau.ok_or_else(|| {
                    Error::invalid("tau", "is needed by rho exp (a distance > 0)")
                })?;
                let rho = Rho::Exp { tau };
                rho.validate()?;
                Ok(rho)
            }
            other => Err(Error::invalid(
                "rho",
                format!("'{other}' is unknown (expected step, linear, sqrt or exp)"),
            )),
        }
    }

    /// Check the mapping's own parameter (τ of `exp`): the one place it is validated.
    pub fn validate(&self) -> Result<()> {
        if let Rho::Exp { tau } = *self
            && !(tau.is_finite() && tau > 0.0)
        {
            return Err(Error::invalid(
                "tau",
                format!("must be a finite distance > 0, got {tau}"),
            ));
        }
        Ok(())
    }

    pub fn name(&self) -> &'static str {
        match self {
            Rho::Step => "step",
            Rho::Linear => "linear",
            Rho::Sqrt => "sqrt",
            Rho::Exp { .. } => "exp",
        }
    }

    /// Whether ρ depends on the hit distance (so rays need closest-hit, not just occlusion).
    pub fn needs_distance(&self) -> bool {
        !matches!(self, Rho::Step)
    }

    /// ρ(L) for a hit at distance `l` (`l ≥ lmax`, or no hit, gives 1).
    #[inline]
    pub fn eval(&self, l: f64, lmax: f64) -> f64 {
        if !(l < lmax) {
            return 1.0;
        }
        let l = l.max(0.0);
        match *self {
            Rho::Step => 0.0,
            Rho::Linear => l / lmax,
            Rho::Sqrt => (l / lmax).sqrt(),
            Rho::Exp { tau } => (-l / tau).exp_m1() / (-lmax / tau).exp_m1(),
        }
    }

    /// [`eval`](Rho::eval) of every distance in `l` into `out` (same values, bit for bit),
    /// with the kind chosen once and no branch per sample: hit or miss is unpredictable,
    /// so the value is computed for every sample and selected.
    /// The distances may be `f32` (a backend's hit distances, widened here exactly) or `f64`.
    #[inline]
    pub fn eval_batch<T: Copy + Into<f64>>(&self, l: &[T], lmax: f64, out: &mut [f64]) {
        let pick = |l: f64, v: f64| if l < lmax { v } else { 1.0 };
        let pairs = out.iter_mut().zip(l.iter().map(|&l| l.into()));
        match *self {
            Rho::Step => pairs.for_each(|(o, l)| *o = pick(l, 0.0)),
            Rho::Linear => pairs.for_each(|(o, l)| *o = pick(l, l.max(0.0) / lmax)),
            Rho::Sqrt => pairs.for_each(|(o, l)| *o = pick(l, (l.max(0.0) / lmax).sqrt())),
            Rho::Exp { .. } => pairs.for_each(|(o, l)| *o = self.eval(l, lmax)),
        }
    }

    /// The tau, for `exp`.
    pub fn tau(&self) -> Option<f64> {
        match *self {
            Rho::Exp { tau } => Some(tau),
            _ => None,
        }
    }
}

/// An estimate of w with its standard error.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Estimate {
    pub w: f64,
    pub stderr: f64,
    /// Samples taken (0 for patches skipped as provably open).
    pub samples: u32,
}

/// The bake's replicates and sub-nets (`sampling::REPLICATES`, `SUBNETS`, whose tests keep
/// the two equal: `model` may not use `sampling`), whose block sums have their own unrolled
/// loop ([`block_sums`]).
pub(crate) const BAKE_R: usize = 2;
pub(crate) const BAKE_S: usize = 4;

/// The `R·S` block sums of [`Accumulator::estimate`] for sizes known at compile time, entry
/// `rep · S + j` the sum of block `j` of replicate `rep` in index order, as the general loop
/// adds them (the same adds in the same order, so the same bits). With the sizes known the
/// eight sums stay in registers; the general loop kept them in memory, and each add waited
/// for the previous one's store (2 % of a 256-sample table-and-chair bake).
#[inline]
fn block_sums<const R: usize, const S: usize>(values: &[f64], block: usize) -> [[f64; S]; R] {
    let mut sums = [[0.0f64; S]; R];
    for k in 0..block {
        for j in 0..S {
            let row = &values[(j * block + k) * R..][..R];
            for rep in 0..R {
                sums[rep][j] += row[rep];
            }
        }
    }
    sums
}

/// [`block_sums`] for any sizes: all blocks in one pass, each summed in its own index order
/// (`r·s` independent chains of adds in flight instead of one block after another).
fn block_sums_any(values: &[f64], r: usize, s: usize, block: usize) -> Vec<f64> {
    let mut sums = vec![0.0f64; r * s];
    for k in 0..block {
        for j in 0..s {
            let row = &values[(j * block + k) * r..][..r];
            for (rep, &v) in row.iter().enumerate() {
                sums[rep * s + j] += v;
            }
        }
    }
    sums
}

/// The ρ values of one patch's samples, and the estimate they give.
///
/// For i.i.d. (pseudo-random) samples the error is the usual per-sample formula. For scrambled
/// QMC that formula does not describe the error, so it comes from replication instead
/// (randomised QMC): sample `i` belongs to independent scramble `i % R`, and within a scramble
/// the points split into `S` aligned sub-nets of consecutive indices. The spread of those
/// `R·S` block means gives the error. Blocks of one scramble are not independent, but their
/// spread over-estimates the error of their union in expectation (a scrambled net's variance
/// falls at least as fast as 1/n as it grows, so blocks are negatively correlated): honest,
/// slightly conservative, and with `R·S − 1` degrees of freedom instead of `R − 1`.
#[derive(Clone, Debug)]
pub struct Accumulator {
    values: Vec<f64>,
    /// The sum of `values`, kept as they arrive: one add per [`push`](Accumulator::push), one
    /// per batch of [`extend_with`](Accumulator::extend_with) (its values summed in 8 lanes first), so
    /// no long serial chain of adds is left for the end. The order depends only on the calls,
    /// which depend only on the sample indices: deterministic.
    total: f64,
    replicates: usize,
    subnets: usize,
}

impl Accumulator {
    /// An accumulator for `replicates` independent scrambles of `subnets` blocks each (1, 1 for
    /// i.i.d. samples).
    pub fn new(replicates: usize, subnets: usize) -> Self {
        Accumulator {
            values: Vec::new(),
            total: 0.0,
            replicates: replicates.max(1),
            subnets: subnets.max(1),
        }
    }

    /// Record ρ of the next sample (samples arrive in index order).
    #[inline]
    pub fn push(&mut self, rho: f64) {
        self.total += rho;
        self.values.push(rho);
    }

    /// Record ρ of the next samples, in index order.
    #[inline]
    pub fn extend(&mut self, rho: impl IntoIterator<Item = f64>) {
        for v in rho {
            self.push(v);
        }
    }

    /// Record the next `n` samples' ρ, in index order, written in place by `fill` (no buffer
    /// to copy them from), in batches of `batch`: each batch's sum is taken in 8 interleaved
    /// lanes (lane `l` sums values `l, l + 8, …`; lanes added in order), which the vector units
    /// do at once, and added to the total.
    #[inline]
    pub fn extend_with(&mut self, n: usize, batch: usize, fill: impl FnOnce(&mut [f64])) {
        let at = self.values.len();
        self.values.resize(at + n, 0.0);
        let new = &mut self.values[at..];
        fill(new);
        for rho in new.chunks(batch.max(1)) {
            let mut lanes = [0.0f64; 8];
            let mut chunks = rho.chunks_exact(8);
            for c in &mut chunks {
                for (l, v) in lanes.iter_mut().zip(c) {
                    *l += v;
                }
            }
            for (l, v) in lanes.iter_mut().zip(chunks.remainder()) {
                *l += v;
            }
            self.total += lanes.iter().sum::<f64>();
        }
    }

    /// Make room for `n` more samples (one allocation per patch instead of a doubling series).
    pub fn reserve(&mut self, n: usize) {
        self.values.reserve(n);
    }

    /// Whether every sample so far has ρ = 1 (nothing hit within L_max).
    pub fn all_unobscured(&self) -> bool {
        self.values.iter().all(|&v| v == 1.0)
    }

    pub fn samples(&self) -> u32 {
        self.values.len() as u32
    }

    /// The estimate. `iid` selects the i.i.d. per-sample formula for the error; otherwise the
    /// error comes from the block means described above.
    pub fn estimate(&self, iid: bool) -> Estimate {
        let n = self.values.len();
        if n == 0 {
            return Estimate::default();
        }
        let nf = n as f64;
        let total = self.total;
        let w = total / nf;
        let stderr = if iid {
            if n < 2 {
                0.0
            } else {
                let var = self.values.iter().map(|v| (v - w) * (v - w)).sum::<f64>() / (nf - 1.0);
                (var / nf).sqrt()
            }
        } else {
            let r = self.replicates;
            let per = n / r;
            // Blocks need at least one sample each; fewer samples use fewer sub-nets.
            let s = self.subnets.min(per.max(1));
            let block = per / s;
            let mut means = Vec::with_capacity(r * s);
            if block > 0 {
                let values = &self.values[..block * s * r];
                if (r, s) == (BAKE_R, BAKE_S) {
                    let sums = block_sums::<BAKE_R, BAKE_S>(values, block);
                    means.extend(sums.iter().flatten().map(|sum| sum / block as f64));
                } else {
                    let sums = block_sums_any(values, r, s, block);
                    means.extend(sums.iter().map(|sum| sum / block as f64));
                }
            }
            let k = means.len() as f64;
            if k < 2.0 {
                0.0
            } else {
                let m = means.iter().sum::<f64>() / k;
                let var = means.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (k - 1.0);
                (var / k).sqrt()
            }
        };
        Estimate {
            w: w.clamp(0.0, 1.0),
            stderr,
            samples: n as u32,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rho_is_one_at_and_past_lmax_and_continuous() {
        for rho in [Rho::Step, Rho::Linear, Rho::Sqrt, Rho::Exp { tau: 0.3 }] {
            assert_eq!(rho.eval(2.0, 2.0), 1.0);
            assert_eq!(rho.eval(f64::INFINITY, 2.0), 1.0);
            if rho != Rho::Step {
                assert!((rho.eval(2.0 - 1e-9, 2.0) - 1.0).abs() < 1e-6, "{rho:?}");
                assert!(rho.eval(0.0, 2.0).abs() < 1e-12);
            }
            let mut last = -1.0;
            for i in 0..=100 {
                let v = rho.eval(i as f64 * 0.02, 2.0);
                assert!(v >= last && (0.0..=1.0).contains(&v));
                last = v;
            }
        }
    }

    #[test]
    fn batch_evaluation_is_eval_bit_for_bit() {
        let lmax = 2.0;
        let l: Vec<f64> = [f64::INFINITY, 2.0, 1.999, 0.0, -0.0, 1e-300, 0.5, 3.0]
            .into_iter()
            .chain((0..100).map(|i| i as f64 * 0.021))
            .collect();
        for rho in [Rho::Step, Rho::Linear, Rho::Sqrt, Rho::Exp { tau: 0.3 }] {
            let mut out = vec![0.0; l.len()];
            rho.eval_batch(&l, lmax, &mut out);
            for (&x, &v) in l.iter().zip(&out) {
                assert_eq!(v.to_bits(), rho.eval(x, lmax).to_bits(), "{rho:?} at {x}");
            }
        }
    }

    #[test]
    fn unrolled_block_sums_are_the_general_loops_bit_for_bit() {
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        for block in [1, 2, 3, 32, 64, 1000] {
            let values: Vec<f64> = (0..block * BAKE_R * BAKE_S)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    (x >> 11) as f64 / (1u64 << 53) as f64
                })
                .collect();
            let fast: Vec<u64> = block_sums::<BAKE_R, BAKE_S>(&values, block)
                .iter()
                .flatten()
                .map(|v| v.to_bits())
                .collect();
            let any: Vec<u64> = block_sums_any(&values, BAKE_R, BAKE_S, block)
                .iter()
                .map(|v| v.to_bits())
                .collect();
            assert_eq!(fast, any, "block {block}");
        }
    }

    #[test]
    fn estimate_of_constant_has_zero_error() {
        let mut a = Accumulator::new(2, 4);
        for _ in 0..64 {
            a.push(0.5);
        }
        let e = a.estimate(false);
        assert!((e.w - 0.5).abs() < 1e-12 && e.stderr < 1e-12 && e.samples == 64);
    }
}
