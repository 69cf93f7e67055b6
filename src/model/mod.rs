//! The maths of the paper: the mapping ρ(L), the estimator of the obscurance w(P) with its
//! standard error, and eq. (5)–(6) of the full model. No I/O and no tracing, so everything here is
//! tested against closed forms.
//!
//! With cosine-weighted directions (pdf cos α / π), `w = (1/π)∫ρ(L) cos α dω` is simply the
//! mean of ρ over the samples; an open point has w = 1.
//!
//! May use: nothing else in the crate but `error`.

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
    /// Parse `step`, `linear`, `sqrt` or `exp` (which takes `tau`, required positive).
    pub fn parse(name: &str, tau: Option<f64>) -> Result<Rho> {
        match name {
            "step" => Ok(Rho::Step),
            "linear" => Ok(Rho::Linear),
            "sqrt" => Ok(Rho::Sqrt),
            "exp" => {
                let tau = tau.ok_or_else(|| Error::InvalidArgument("--rho exp needs --tau T (a distance > 0)".into()))?;
                if !(tau.is_finite() && tau > 0.0) {
                    return Err(Error::InvalidArgument(format!("--tau must be a finite distance > 0, got {tau}")));
                }
                Ok(Rho::Exp { tau })
            }
            other => Err(Error::InvalidArgument(format!(
                "unknown rho '{other}' (expected step, linear, sqrt or exp)"
            ))),
        }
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

/// Running sums of ρ for one patch, split into `R` independent replicates.
///
/// For scrambled QMC the i.i.d. variance formula does not describe the error, so the error is
/// taken from the spread of the replicate means (randomised QMC). For plain random sampling,
/// replicates are i.i.d. too and the same formula holds, but the per-sample variance is more
/// stable, so [`Accumulator::estimate`] uses it there.
#[derive(Clone, Debug)]
pub struct Accumulator {
    sum: Vec<f64>,
    count: Vec<u32>,
    sum_sq: f64,
    n: u32,
}

impl Accumulator {
    pub fn new(replicates: usize) -> Self {
        Accumulator {
            sum: vec![0.0; replicates.max(1)],
            count: vec![0; replicates.max(1)],
            sum_sq: 0.0,
            n: 0,
        }
    }

    /// Add the value ρ of sample `index` (which replicate it feeds is `index % R`).
    #[inline]
    pub fn add(&mut self, index: u32, rho: f64) {
        let r = index as usize % self.sum.len();
        self.sum[r] += rho;
        self.count[r] += 1;
        self.sum_sq += rho * rho;
        self.n += 1;
    }

    pub fn samples(&self) -> u32 {
        self.n
    }

    /// The estimate. `iid` selects the i.i.d. per-sample formula for the error; otherwise the
    /// error comes from the replicate means.
    pub fn estimate(&self, iid: bool) -> Estimate {
        if self.n == 0 {
            return Estimate::default();
        }
        let n = f64::from(self.n);
        let total: f64 = self.sum.iter().sum();
        let w = total / n;
        let stderr = if iid || self.sum.len() < 2 {
            if self.n < 2 {
                0.0
            } else {
                let var = ((self.sum_sq - total * total / n) / (n - 1.0)).max(0.0);
                (var / n).sqrt()
            }
        } else {
            let means: Vec<f64> = self
                .sum
                .iter()
                .zip(&self.count)
                .filter(|(_, c)| **c > 0)
                .map(|(s, c)| s / f64::from(*c))
                .collect();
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
            samples: self.n,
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
    fn estimate_of_constant_has_zero_error() {
        let mut a = Accumulator::new(8);
        for i in 0..64 {
            a.add(i, 0.5);
        }
        let e = a.estimate(false);
        assert!((e.w - 0.5).abs() < 1e-12 && e.stderr < 1e-12 && e.samples == 64);
    }
}
