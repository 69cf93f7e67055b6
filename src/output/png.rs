//! PNG images: the lightmap as an AO map, lit previews for people, a generic RGB writer for
//! renderers, and the linear greyscale encoding that the GLB embeds as its occlusion texture.
//!
//! Obscurance is data, in the AO convention (Blender's "Non-Color", Substance, Marmoset): w is
//! stored as its value, quantised linearly, no transfer curve and no colour-space chunk. So
//! `lightmap.png` ([`write_lightmap_preview`]: 16-bit grey = w, alpha 0 on empty texels) is an
//! AO map an engine takes directly, and so is the GLB's 8-bit occlusion texture. The lit result
//! is light, a picture: it goes through the sRGB OETF (IEC 61966-2-1) and the file carries an
//! `sRGB` chunk.
//!
//! May use: `error`, `output::lightmap`, `output::write_atomic`.

use super::lightmap::Lightmap;
use crate::error::{Error, Result};
use std::path::Path;

/// How every PNG here is compressed: `fdeflate`'s PNG-tuned encoder. On the 1M-texel
/// lightmap it writes `lightmap.png` and the GLB's occlusion texture several times faster than
/// the default level (a single-threaded zlib pass was most of the bake's write time), for files
/// a few percent larger; the pixels are the same either way.
const COMPRESSION: ::png::Compression = ::png::Compression::Fast;

/// Colour of empty texels (neither baked nor dilated) in [`write_lit_preview`]: a dark
/// magenta, which no lit value can be mistaken for. (The viewer page shows the same colour
/// behind `lightmap.png`'s transparent empty texels.)
pub const BACKGROUND: [u8; 3] = [64, 0, 64];

/// The sRGB OETF: linear [0, 1] to an 8-bit code value, rounded to nearest. Values outside
/// [0, 1] are clamped; NaN maps to 0.
pub fn srgb_encode(linear: f32) -> u8 {
    let c = if linear.is_nan() {
        0.0
    } else {
        linear.clamp(0.0, 1.0)
    };
    let e = if c <= 0.003_130_8 {
        12.92 * c
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    };
    (e * 255.0 + 0.5).clamp(0.0, 255.0) as u8
}

/// The inverse of the sRGB OETF for an 8-bit code value (tests, viewers).
pub fn srgb_decode(code: u8) -> f32 {
    let e = f32::from(code) / 255.0;
    if e <= 0.040_45 {
        e / 12.92
    } else {
        ((e + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear [0, 1] to an 8-bit code value without any transfer curve (clamped, rounded; NaN → 0).
pub fn linear_encode(v: f32) -> u8 {
    let c = if v.is_nan() { 0.0 } else { v.clamp(0.0, 1.0) };
    (c * 255.0 + 0.5) as u8
}

/// Write an 8-bit RGB image: `pixels` holds `width × height × 3` bytes, row 0 at the top,
/// already sRGB-encoded (the file is tagged sRGB).
pub fn write_rgb8(path: &Path, width: u32, height: u32, pixels: &[u8]) -> Result<()> {
    let bytes = encode(path, width, height, pixels, ::png::ColorType::Rgb, true)?;
    super::write_atomic(path, &bytes)
}

/// The obscurance as an AO map (`lightmap.png`): 16-bit grey + alpha, grey = w quantised
/// linearly ([`linear_encode16`]), alpha opaque on baked and dilated texels and 0 on empty
/// ones (see [`Lightmap::is_filled`]); no colour-space chunk (the values are data).
pub fn write_lightmap_preview(path: &Path, map: &Lightmap) -> Result<()> {
    map.validate(&path.display().to_string())?;
    let mut px = Vec::with_capacity(map.texel_count() * 4);
    for i in 0..map.texel_count() {
        let (g, a) = if map.is_filled(i) {
            (linear_encode16(map.w[i]), u16::MAX)
        } else {
            (0, 0)
        };
        px.extend(g.to_be_bytes());
        px.extend(a.to_be_bytes());
    }
    let fail = |e: ::png::EncodingError| {
        Error::InvalidArgument(format!("{}: PNG encoding failed: {e}", path.display()))
    };
    let mut out = Vec::new();
    {
        let mut enc = ::png::Encoder::new(&mut out, map.width, map.height);
        enc.set_color(::png::ColorType::GrayscaleAlpha);
        enc.set_depth(::png::BitDepth::Sixteen);
        enc.set_compression(COMPRESSION);
        let mut writer = enc.write_header().map_err(fail)?;
        writer.write_image_data(&px).map_err(fail)?;
        writer.finish().map_err(fail)?;
    }
    super::write_atomic(path, &out)
}

/// Linear [0, 1] to a 16-bit code value without any transfer curve (clamped, rounded; NaN → 0).
pub fn linear_encode16(v: f32) -> u16 {
    let c = if v.is_nan() { 0.0 } else { v.clamp(0.0, 1.0) };
    (f64::from(c) * 65535.0 + 0.5) as u16
}

/// A preview of the lit result I(P), at exposure 0 (see [`write_lit_preview_exposed`]).
pub fn write_lit_preview(path: &Path, map: &Lightmap) -> Result<()> {
    write_lit_preview_exposed(path, map, 0.0)
}

/// A preview of the lit result I(P): each linear channel is scaled by `2^stops`, clamped to
/// [0, 1] (no tone curve: values above 1 after exposure saturate to white), then sRGB-encoded.
/// Empty texels are [`BACKGROUND`]. Fails if the map has no rgb.
pub fn write_lit_preview_exposed(path: &Path, map: &Lightmap, stops: f32) -> Result<()> {
    map.validate(&path.display().to_string())?;
    let Some(rgb) = &map.rgb else {
        return Err(Error::InvalidArgument(format!(
            "{}: the lightmap has no lit (rgb) result to preview",
            path.display()
        )));
    };
    let scale = stops.exp2();
    let mut px = Vec::with_capacity(map.texel_count() * 3);
    for (i, c) in rgb.iter().enumerate() {
        if map.is_filled(i) {
            px.extend(c.map(|v| srgb_encode(v * scale)));
        } else {
            px.extend(BACKGROUND);
        }
    }
    write_rgb8(path, map.width, map.height, &px)
}

/// The GLB's occlusion texture: w quantised *linearly* to 8-bit greyscale (glTF reads
/// occlusion from R as linear data), no colour-space chunk. Empty texels hold w = 0; they are
/// never sampled inside a chart once the map is dilated.
pub fn encode_occlusion(map: &Lightmap) -> Result<Vec<u8>> {
    map.validate("occlusion texture")?;
    let px: Vec<u8> = map.w.iter().map(|&w| linear_encode(w)).collect();
    encode(
        Path::new("occlusion texture"),
        map.width,
        map.height,
        &px,
        ::png::ColorType::Grayscale,
        false,
    )
}

/// Encode 8-bit pixels of `color` (Rgb or Grayscale) to PNG bytes.
fn encode(
    path: &Path,
    width: u32,
    height: u32,
    pixels: &[u8],
    color: ::png::ColorType,
    srgb: bool,
) -> Result<Vec<u8>> {
    let channels = match color {
        ::png::ColorType::Grayscale => 1,
        ::png::ColorType::Rgb => 3,
        ::png::ColorType::Rgba => 4,
        ::png::ColorType::GrayscaleAlpha => 2,
        ::png::ColorType::Indexed => 1,
    };
    let expected = (width as u64) * (height as u64) * channels;
    if width == 0 || height == 0 || pixels.len() as u64 != expected {
        return Err(Error::InvalidArgument(format!(
            "{}: {}x{} image needs {expected} bytes, got {}",
            path.display(),
            width,
            height,
            pixels.len()
        )));
    }
    let fail = |e: ::png::EncodingError| Error::Encode {
        path: path.to_path_buf(),
        format: "PNG",
        reason: e.to_string(),
    };
    let mut out = Vec::new();
    {
        let mut enc = ::png::Encoder::new(&mut out, width, height);
        enc.set_color(color);
        enc.set_depth(::png::BitDepth::Eight);
        enc.set_compression(COMPRESSION);
        if srgb {
            enc.set_source_srgb(::png::SrgbRenderingIntent::Perceptual);
        }
        let mut writer = enc.write_header().map_err(fail)?;
        writer.write_image_data(pixels).map_err(fail)?;
        writer.finish().map_err(fail)?;
    }
    Ok(out)
}
