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
        if let Rho::Exp { tau } = *self {
            if !(tau.is_finite() && tau > 0.0) {
                return Err(Error::invalid(
                    "tau",
                    format!("must be a finite distance > 0, got {tau}"),
                ));
            }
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
    replicates: usize,
    subnets: usize,
}

impl Accumulator {
    /// An accumulator for `replicates` independent scrambles of `subnets` blocks each (1, 1 for
    /// i.i.d. samples).
    pub fn new(replicates: usize, subnets: usize) -> Self {
        Accumulator {
            values: Vec::new(),
            replicates: replicates.max(1),
            subnets: subnets.max(1),
        }
    }

    /// Record ρ of the next sample (samples arrive in index order).
    #[inline]
    pub fn push(&mut self, rho: f64) {
        self.values.push(rho);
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
        let total: f64 = self.values.iter().sum();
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
                for rep in 0..r {
                    for j in 0..s {
                        let sum: f64 = (j * block..(j + 1) * block)
                            .map(|k| self.values[k * r + rep])
                            .sum();
                        means.push(sum / block as f64);
                    }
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
    fn estimate_of_constant_has_zero_error() {
        let mut a = Accumulator::new(2, 4);
        for _ in 0..64 {
            a.push(0.5);
        }
        let e = a.estimate(false);
        assert!((e.w - 0.5).abs() < 1e-12 && e.stderr < 1e-12 && e.samples == 64);
    }
}
