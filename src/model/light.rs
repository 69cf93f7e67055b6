//! The full model of the paper, eq. (5)–(6):
//! `I(P) = (I_A + I_S)·w(P) + I_S`, `I_S = Σ_j δ_j I_j cos α_j / r_j²`, with δ_j = 1 for a
//! visible light and β otherwise. A light behind the surface (cos α_j ≤ 0) contributes 0.

use glam::DVec3;

/// Where a light is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LightKind {
    /// A point light at this position (scene file coordinates).
    Point(DVec3),
    /// A light at infinity whose light travels along this unit direction.
    Directional(DVec3),
}

/// One light of eq. (6).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Light {
    pub kind: LightKind,
    /// I_j, RGB.
    pub intensity: [f64; 3],
}

/// The lights of a scene and the ambient term of eq. (5).
#[derive(Clone, Debug, PartialEq)]
pub struct Lights {
    /// I_A, RGB.
    pub ambient: [f64; 3],
    /// δ_j for a light that is not visible (1 for visible ones).
    pub beta: f64,
    pub lights: Vec<Light>,
}

/// The unshadowed term `I_j cos α_j / r_j²` of light `l` at point `p` with unit normal `n`
/// (all in one frame), and the vector from `p` toward the light (its length is r for a point
/// light; a unit vector for a directional one). `None` when the light is behind the surface.
pub fn unshadowed(l: &Light, p: DVec3, n: DVec3) -> Option<([f64; 3], DVec3)> {
    let (to_light, falloff) = match l.kind {
        LightKind::Point(pos) => {
            let d = pos - p;
            let r2 = d.length_squared();
            if r2 == 0.0 {
                return None;
            }
            (d, 1.0 / r2)
        }
        LightKind::Directional(dir) => (-dir, 1.0),
    };
    let cos = n.dot(to_light) / to_light.length();
    if !(cos > 0.0) {
        return None;
    }
    let g = cos * falloff;
    Some((l.intensity.map(|i| i * g), to_light))
}

/// Eq. (5): the lit result from w, the ambient term and the summed direct term I_S.
#[inline]
pub fn illuminate(w: f64, ambient: [f64; 3], i_s: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|c| (ambient[c] + i_s[c]) * w + i_s[c])
}

/// What lighting traced and skipped.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ShadowStats {
    pub lights: u64,
    pub shadow_rays: u64,
    /// (patch, light) pairs with the light behind the patch: contributes 0, no ray.
    pub skipped_behind: u64,
    /// (tile, light) pairs skipped whole because the light is behind every patch of the tile.
    pub tiles_skipped: u64,
    /// Rays not needed because β = 1 makes visibility irrelevant.
    pub skipped_beta_one: u64,
}

impl ShadowStats {
    /// Every shadow ray that was not traced, for report.json.
    pub fn rays_skipped(&self) -> u64 {
        self.skipped_behind + self.skipped_beta_one
    }
}

/// Adds the counts of another run over the same lights (tiles, shards); `lights` stays.
impl std::ops::AddAssign for ShadowStats {
    fn add_assign(&mut self, o: ShadowStats) {
        self.shadow_rays += o.shadow_rays;
        self.skipped_behind += o.skipped_behind;
        self.tiles_skipped += o.tiles_skipped;
        self.skipped_beta_one += o.skipped_beta_one;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overhead_point_light_on_open_floor() {
        let l = Light {
            kind: LightKind::Point(DVec3::new(0.0, 0.0, 2.0)),
            intensity: [4.0; 3],
        };
        let (t, _) = unshadowed(&l, DVec3::ZERO, DVec3::Z).unwrap();
        assert_eq!(t, [1.0; 3]);
        assert_eq!(illuminate(1.0, [0.2; 3], t), [2.2; 3]);
        assert!(unshadowed(&l, DVec3::ZERO, -DVec3::Z).is_none());
    }
}
