//! The lightmap as an OpenEXR file: 32-bit float, linear, one layer, ZIP-compressed scan lines.
//!
//! Channels:
//! - `Y`: the obscurance w (a luminance channel, so viewers show it as grey);
//! - `A`: coverage, as alpha (1 where a patch was baked, 0 in padding and background), so a
//!   compositor or a merge can tell baked texels from dilated ones;
//! - `R`, `G`, `B`: the lit result I(P), only when the bake had lights.
//!
//! The extras (`bent-normals.exr`, `albedo.exr`, [`write_rgb`]) hold `R`, `G`, `B` (the bent
//! normal's x, y, z in object space, or W_r, W_g, W_b) and the same `A` coverage.
//!
//! Row 0 of the [`Lightmap`] is the first (top) scan line, as EXR stores it.
//!
//! May use: `error`, `output::lightmap`, `output::write_atomic`.

use super::lightmap::Lightmap;
use crate::error::{Error, Result};
use ::exr::prelude::*;
use std::io::Cursor;
use std::path::Path;

/// Write `map` to `path` (atomically: encoded in memory, then [`super::write_atomic`]).
pub fn write_lightmap(path: &Path, map: &Lightmap) -> Result<()> {
    write_channels(
        path,
        map,
        true,
        "Y = obscurance w (linear), A = coverage (1 = baked texel)",
    )
}

/// Write `map.rgb` as `R`, `G`, `B` with the coverage `A` (no `Y`), saying `comment`.
pub fn write_rgb(path: &Path, map: &Lightmap, comment: &str) -> Result<()> {
    if map.rgb.is_none() {
        return Err(Error::InvalidArgument(format!(
            "{}: the map has no RGB values",
            path.display()
        )));
    }
    write_channels(path, map, false, comment)
}

fn write_channels(path: &Path, map: &Lightmap, with_w: bool, comment: &str) -> Result<()> {
    map.validate(&path.display().to_string())?;
    let mut channels: SmallVec<[AnyChannel<FlatSamples>; 4]> = SmallVec::new();
    if with_w {
        channels.push(AnyChannel::new("Y", FlatSamples::F32(map.w.clone())));
    }
    channels.push(AnyChannel::new("A", FlatSamples::F32(map.coverage.clone())));
    if let Some(rgb) = &map.rgb {
        for (c, name) in ["R", "G", "B"].into_iter().enumerate() {
            channels.push(AnyChannel::new(
                name,
                FlatSamples::F32(rgb.iter().map(|p| p[c]).collect()),
            ));
        }
    }
    let attributes = LayerAttributes {
        software_name: Some(Text::from(concat!(
            "obscurance ",
            env!("CARGO_PKG_VERSION")
        ))),
        comments: Some(Text::from(comment)),
        ..LayerAttributes::default()
    };
    let layer = Layer::new(
        (map.width as usize, map.height as usize),
        attributes,
        Encoding::SMALL_LOSSLESS,
        AnyChannels::sort(channels),
    );
    let image = Image::from_layer(layer);
    let mut bytes = Cursor::new(Vec::new());
    image
        .write()
        .to_buffered(&mut bytes)
        .map_err(|e| Error::Encode {
            path: path.to_path_buf(),
            format: "EXR",
            reason: e.to_string(),
        })?;
    super::write_atomic(path, bytes.get_ref())
}

/// Read a lightmap written by [`write_lightmap`] (or any single-layer EXR with a `Y` channel;
/// `A` is optional and defaults to full coverage, `R`,`G`,`B` are read when all three exist).
pub fn read_lightmap(path: &Path) -> Result<Lightmap> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_buffered(Cursor::new(bytes))
        .map_err(|e| Error::parse(path, None, format!("not a readable EXR file: {e}")))?;
    let layer = &image.layer_data;
    let (width, height) = (layer.size.width(), layer.size.height());
    let n = width * height;
    let (Ok(w32), Ok(h32)) = (u32::try_from(width), u32::try_from(height)) else {
        return Err(Error::parse(
            path,
            None,
            format!("EXR size {width}x{height} is too large"),
        ));
    };
    let channel = |name: &str| -> Option<Vec<f32>> {
        layer
            .channel_data
            .list
            .iter()
            .find(|c| c.name == *name)
            .map(|c| c.sample_data.values_as_f32().collect())
    };
    let w = channel("Y").ok_or_else(|| {
        let names: Vec<String> = layer
            .channel_data
            .list
            .iter()
            .map(|c| c.name.to_string())
            .collect();
        Error::parse(
            path,
            None,
            format!(
                "EXR has no 'Y' (obscurance) channel; channels: {}",
                names.join(", ")
            ),
        )
    })?;
    let coverage = channel("A").unwrap_or_else(|| vec![1.0; n]);
    let rgb = match (channel("R"), channel("G"), channel("B")) {
        (Some(r), Some(g), Some(b)) if r.len() == n && g.len() == n && b.len() == n => Some(
            r.iter()
                .zip(&g)
                .zip(&b)
                .map(|((&r, &g), &b)| [r, g, b])
                .collect(),
        ),
        (Some(_), Some(_), Some(_)) => {
            return Err(Error::parse(
                path,
                None,
                "EXR R/G/B channels do not match the image size",
            ));
        }
        _ => None,
    };
    let map = Lightmap {
        width: w32,
        height: h32,
        w,
        coverage,
        rgb,
    };
    map.validate(&path.display().to_string())
        .map_err(|e| Error::parse(path, None, e.to_string()))?;
    Ok(map)
}
