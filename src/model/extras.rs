//! What else a patch's obscurance rays say (issue #17): the **bent normal** and the
//! **colour-bleeding obscurance** per RGB channel, with the accumulator that gathers them from
//! the same cosine-distributed samples as w, and eq. (5) applied per channel.
//!
//! - Bent normal: `b(P) = normalise(Σ ρ(L_i)·d_i)`, the cosine- and ρ-weighted mean open
//!   direction (with step ρ the mean unoccluded direction). A patch with no open direction
//!   (every ρ = 0) gets its own normal and is counted ([`ExtraAccumulator::finish`] says so).
//! - Colour-bleeding obscurance: `W_c(P) = (1/π)∫[ρ(L) + (1 − ρ(L))·R_c(Q)] cos α dω` with Q the
//!   hit point and R_c its diffuse reflectivity; misses contribute 1. With cosine-weighted
//!   samples it is the mean of `ρ_i + (1 − ρ_i)·R_c(Q_i)`, so it is w when every R is 0 and 1
//!   when every R is 1.
//!
//! May use: nothing else in the crate.

use glam::{DVec3, Vec3};

/// The extra results of one patch, as the outputs store them (f32, scene directions).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Extra {
    /// The bent normal, unit length (the patch's normal when nothing is open).
    pub bent: [f32; 3],
    /// W_r, W_g, W_b.
    pub albedo: [f32; 3],
}

impl Extra {
    /// A patch that sees open sky in every direction (or has no normal): its bent normal is its
    /// normal (the cosine-weighted mean of the hemisphere) and W_c = 1.
    pub fn open(normal: Vec3) -> Extra {
        Extra {
            bent: normal.to_array(),
            albedo: [1.0; 3],
        }
    }
}

/// Sums of one patch's samples for [`Extra`].
#[derive(Clone, Copy, Debug, Default)]
pub struct ExtraAccumulator {
    dir: DVec3,
    rgb: [f64; 3],
    n: u32,
}

impl ExtraAccumulator {
    /// Record a sample: direction `d` (unit), its ρ, and the reflectivity of what it hit
    /// (ignored when ρ = 1, as for a miss).
    #[inline]
    pub fn push(&mut self, d: Vec3, rho: f64, reflectivity: [f32; 3]) {
        self.dir += d.as_dvec3() * rho;
        for (s, r) in self.rgb.iter_mut().zip(reflectivity) {
            *s += rho + (1.0 - rho) * f64::from(r);
        }
        self.n += 1;
    }

    /// The patch's [`Extra`], and whether it has an open direction. With none (Σ ρ·d = 0), the
    /// bent normal is `normal`.
    pub fn finish(&self, normal: Vec3) -> (Extra, bool) {
        if self.n == 0 {
            return (Extra::open(normal), true);
        }
        let n = f64::from(self.n);
        let len = self.dir.length();
        let open = len > 0.0 && len.is_finite();
        let bent = if open {
            (self.dir / len).as_vec3().to_array()
        } else {
            normal.to_array()
        };
        let albedo = self.rgb.map(|s| (s / n).clamp(0.0, 1.0) as f32);
        (Extra { bent, albedo }, open)
    }
}

/// Eq. (5) per channel with the colour-bleeding obscurance:
/// `I_c(P) = (I_A,c + I_S,c)·W_c(P) + I_S,c`. The indirect light the gas brings is tinted by what
/// it is seen through, W_c in place of w; the direct term I_S is unchanged.
#[inline]
pub fn illuminate_albedo(wc: [f32; 3], ambient: [f64; 3], i_s: [f32; 3]) -> [f32; 3] {
    [0, 1, 2].map(|c| {
        let s = f64::from(i_s[c]);
        ((ambient[c] + s) * f64::from(wc[c]) + s) as f32
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn albedo_is_w_for_black_and_one_for_white_hits() {
        let rhos = [0.0, 0.25, 1.0, 0.5];
        let w: f64 = rhos.iter().sum::<f64>() / 4.0;
        for (r, want) in [(0.0f32, w), (1.0, 1.0)] {
            let mut a = ExtraAccumulator::default();
            for &rho in &rhos {
                a.push(Vec3::Z, rho, [r; 3]);
            }
            let (e, open) = a.finish(Vec3::Z);
            assert!(open);
            for c in e.albedo {
                assert!((f64::from(c) - want).abs() < 1e-6, "{c} vs {want}");
            }
        }
    }

    #[test]
    fn closed_patch_keeps_its_normal() {
        let mut a = ExtraAccumulator::default();
        a.push(Vec3::X, 0.0, [0.5; 3]);
        a.push(Vec3::Y, 0.0, [0.5; 3]);
        let (e, open) = a.finish(Vec3::Z);
        assert!(!open);
        assert_eq!(e.bent, [0.0, 0.0, 1.0]);
        assert_eq!(e.albedo, [0.5; 3]);
    }
}
