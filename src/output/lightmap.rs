//! The baked lightmap as plain arrays, and its dilation (seam padding).
//!
//! Owns the [`Lightmap`] type that the EXR, PNG and GLB writers take. Knows nothing of how the
//! texels were baked: `bake` fills it, the writers read it.
//!
//! May use: `error`.

use crate::error::{Error, Result};

/// Rings of padding [`dilate`] adds around every chart by default (defined in `patch`, whose
/// generated charts leave room for it).
pub use crate::patch::DEFAULT_DILATE;

/// A baked lightmap. Row-major, row 0 is the top of the image (v = 0 in glTF's UV convention),
/// so texel `(x, y)` is at index `y * width + x` and covers `u ∈ [x, x+1)/width`,
/// `v ∈ [y, y+1)/height`.
///
/// Invariant the writers rely on: an *empty* texel (neither baked nor filled by [`dilate`])
/// holds `w = 0` and `rgb = [0, 0, 0]`, which is what [`Lightmap::new`] starts with.
#[derive(Clone, Debug, PartialEq)]
pub struct Lightmap {
    pub width: u32,
    pub height: u32,
    /// Obscurance per texel, linear, nominally in [0, 1].
    pub w: Vec<f32>,
    /// 1.0 where a patch was baked, 0.0 elsewhere (dilated texels stay 0).
    pub coverage: Vec<f32>,
    /// Lit result I(P) per texel (linear RGB), when lights were given.
    pub rgb: Option<Vec<[f32; 3]>>,
}

impl Lightmap {
    /// An all-empty map of `width × height` texels (w = 0, coverage = 0, no rgb).
    pub fn new(width: u32, height: u32) -> Lightmap {
        let n = width as usize * height as usize;
        Lightmap {
            width,
            height,
            w: vec![0.0; n],
            coverage: vec![0.0; n],
            rgb: None,
        }
    }

    /// Number of texels, `width × height`.
    pub fn texel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Index of texel `(x, y)` (row 0 at the top).
    pub fn index(&self, x: u32, y: u32) -> usize {
        y as usize * self.width as usize + x as usize
    }

    /// The pages of a map holding `pages` pages stacked vertically (page k in rows
    /// `[k, k+1) · height/pages`); one page: itself.
    pub fn split_pages(&self, pages: u32) -> Vec<Lightmap> {
        let pages = pages.max(1);
        let h = self.height / pages;
        let n = self.width as usize * h as usize;
        (0..pages as usize)
            .map(|k| Lightmap {
                width: self.width,
                height: h,
                w: self.w[k * n..(k + 1) * n].to_vec(),
                coverage: self.coverage[k * n..(k + 1) * n].to_vec(),
                rgb: self.rgb.as_ref().map(|c| c[k * n..(k + 1) * n].to_vec()),
            })
            .collect()
    }

    /// Whether the texel was baked.
    pub fn is_covered(&self, i: usize) -> bool {
        self.coverage[i] > 0.0
    }

    /// Whether the texel holds data: baked, or filled by dilation. Dilated texels are told
    /// apart from empty ones by their value (empty texels hold exactly 0 everywhere, see the
    /// type's invariant); a dilated texel whose neighbours were all exactly 0 reads as empty,
    /// which only matters for previews.
    pub fn is_filled(&self, i: usize) -> bool {
        self.is_covered(i)
            || self.w[i] != 0.0
            || self.rgb.as_ref().is_some_and(|rgb| rgb[i] != [0.0; 3])
    }

    /// Check that the arrays match `width × height` and the size is non-zero, so writers never
    /// index out of range. The error names `what` (usually the output path).
    pub fn validate(&self, what: &str) -> Result<()> {
        let n = self.texel_count();
        if self.width == 0 || self.height == 0 {
            return Err(Error::InvalidArgument(format!(
                "{what}: lightmap size {}x{} is empty",
                self.width, self.height
            )));
        }
        let bad = |name: &str, len: usize| {
            Error::InvalidArgument(format!(
                "{what}: lightmap {}x{} has {len} {name} values, expected {n}",
                self.width, self.height
            ))
        };
        if self.w.len() != n {
            return Err(bad("w", self.w.len()));
        }
        if self.coverage.len() != n {
            return Err(bad("coverage", self.coverage.len()));
        }
        if let Some(rgb) = &self.rgb
            && rgb.len() != n
        {
            return Err(bad("rgb", rgb.len()));
        }
        Ok(())
    }
}

/// Pad the charts by `rings` texels so bilinear filtering across chart seams does not bleed
/// the empty background into the surface.
///
/// Each ring, every unfilled texel with at least one filled 8-neighbour (filled = covered, or
/// filled by an earlier ring) gets the plain average of those neighbours' `w` and `rgb`. Ring
/// k therefore fills exactly the texels at Chebyshev distance k from the covered set, and
/// nothing lies beyond ring `rings`. Coverage is left unchanged (dilated texels stay 0). The
/// result depends only on the input (neighbours are summed in a fixed order, and each ring reads
/// only values fixed by earlier rings).
///
/// A map whose arrays do not match its size is left untouched (the writers report it).
pub fn dilate(map: &mut Lightmap, rings: u32) {
    if map.validate("dilate").is_err() {
        return;
    }
    let (wd, ht) = (map.width as usize, map.height as usize);
    let mut filled: Vec<bool> = map.coverage.iter().map(|&c| c > 0.0).collect();
    // The frontier of the next ring is found by scanning; a map is at most a few megatexels,
    // and the default is two rings, so a full scan per ring is cheap and obviously correct.
    let mut new: Vec<(usize, f32, [f32; 3])> = Vec::new();
    for _ in 0..rings {
        new.clear();
        for y in 0..ht {
            for x in 0..wd {
                let i = y * wd + x;
                if filled[i] {
                    continue;
                }
                let (mut n, mut sw, mut srgb) = (0u32, 0.0f64, [0.0f64; 3]);
                for ny in y.saturating_sub(1)..=(y + 1).min(ht - 1) {
                    for nx in x.saturating_sub(1)..=(x + 1).min(wd - 1) {
                        let j = ny * wd + nx;
                        if j == i || !filled[j] {
                            continue;
                        }
                        n += 1;
                        sw += f64::from(map.w[j]);
                        if let Some(rgb) = &map.rgb {
                            for c in 0..3 {
                                srgb[c] += f64::from(rgb[j][c]);
                            }
                        }
                    }
                }
                if n > 0 {
                    let k = f64::from(n);
                    new.push((i, (sw / k) as f32, srgb.map(|s| (s / k) as f32)));
                }
            }
        }
        if new.is_empty() {
            break;
        }
        for &(i, w, rgb) in &new {
            filled[i] = true;
            map.w[i] = w;
            if let Some(m) = &mut map.rgb {
                m[i] = rgb;
            }
        }
    }
}
