//! Diffuse reflectivity of the surface a ray hits, for the colour-bleeding obscurance
//! (`--albedo`, [`crate::model::extras`]): a material per triangle, from the source document.
//!
//! - glTF: `pbrMetallicRoughness.baseColorFactor` (RGB; default 1, as is the default material
//!   of a primitive without one) × `baseColorTexture` at the hit's UV (set `texCoord`),
//!   sRGB-decoded, sampled bilinearly with the sampler's `wrapS`/`wrapT` (repeat by default).
//! - OBJ: `Kd` × `map_Kd` (repeat, as OBJ texture coordinates tile).
//! - No document (PLY, meshes built in memory): R = 0 everywhere, so W_c = w.
//!
//! Images come from strangers: only PNG and JPEG (8-bit grey or RGB) are decoded, their declared size is checked
//! against [`MAX_TEXELS`] before anything is allocated, and a texture that cannot be decoded is
//! an error naming the scene and the material.
//!
//! May use: `error`, `scene` (the mesh and its document).

use super::Mesh;
use super::document::Document;
use crate::error::{Error, Result};
use serde_json::Value;
use std::path::Path;

/// The most texels a colour texture may have (64 Mi, 768 MiB decoded as f32 RGB… far above
/// any real base-colour map; the check is against the declared size, before decoding).
pub const MAX_TEXELS: u64 = 1 << 26;

/// The most texels one byte of a PNG or JPEG can encode: deflate expands a byte at most
/// 1032-fold and a 1-bit PNG holds 8 texels per byte (8256); a JPEG needs at least one bit of
/// DC code per 8×8 block (512 per byte for grey). Rounded up.
pub const TEXELS_PER_BYTE: u64 = 8448;

/// How a texture coordinate outside [0, 1] is brought back (glTF sampler wrap modes).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Wrap {
    Repeat,
    Clamp,
    Mirror,
}

impl Wrap {
    /// The glTF enum value (10497 repeat, 33071 clamp-to-edge, 33648 mirrored repeat).
    pub fn from_gl(v: Option<u64>) -> Wrap {
        match v {
            Some(33071) => Wrap::Clamp,
            Some(33648) => Wrap::Mirror,
            _ => Wrap::Repeat,
        }
    }

    /// Texel index `i` of a row of `n` brought into `0..n`.
    fn index(self, i: i64, n: usize) -> usize {
        let n = n as i64;
        let r = match self {
            Wrap::Repeat => i.rem_euclid(n),
            Wrap::Clamp => i.clamp(0, n - 1),
            Wrap::Mirror => {
                let m = i.rem_euclid(2 * n);
                if m < n { m } else { 2 * n - 1 - m }
            }
        };
        r as usize
    }
}

/// A decoded colour texture: linear RGB texels, row 0 at the top (glTF's UV convention).
#[derive(Clone, Debug)]
pub struct Texture {
    pub width: usize,
    pub height: usize,
    pub texels: Vec<[f32; 3]>,
    pub wrap_s: Wrap,
    pub wrap_t: Wrap,
}

impl Texture {
    /// Bilinear sample at UV (texel centres at `(i + 0.5) / width`).
    pub fn sample(&self, uv: [f32; 2]) -> [f32; 3] {
        let x = f64::from(uv[0]) * self.width as f64 - 0.5;
        let y = f64::from(uv[1]) * self.height as f64 - 0.5;
        if !(x.is_finite() && y.is_finite()) {
            return [0.0; 3];
        }
        // Far-away UVs: keep the integer part inside i64 (wrap modes are periodic or clamp).
        let (x, y) = (x.clamp(-1e15, 1e15), y.clamp(-1e15, 1e15));
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
        let (x0, y0) = (x0 as i64, y0 as i64);
        let xs = [
            self.wrap_s.index(x0, self.width),
            self.wrap_s.index(x0 + 1, self.width),
        ];
        let ys = [
            self.wrap_t.index(y0, self.height),
            self.wrap_t.index(y0 + 1, self.height),
        ];
        let at = |xi: usize, yi: usize| self.texels[yi * self.width + xi];
        let (a, b, c, d) = (
            at(xs[0], ys[0]),
            at(xs[1], ys[0]),
            at(xs[0], ys[1]),
            at(xs[1], ys[1]),
        );
        [0, 1, 2].map(|k| {
            let top = a[k] + (b[k] - a[k]) * fx;
            let bot = c[k] + (d[k] - c[k]) * fx;
            top + (bot - top) * fy
        })
    }
}

/// One material's diffuse reflectivity: a factor, and a texture with the UV set it reads.
#[derive(Clone, Debug)]
pub struct Material {
    pub factor: [f32; 3],
    /// Index into [`Materials::textures`] and the UV set (`Mesh::uv_sets`) it is read with.
    pub texture: Option<(usize, usize)>,
}

/// The reflectivity of every triangle of a mesh.
#[derive(Clone, Debug, Default)]
pub struct Materials {
    /// Per triangle, its material (index into `materials`), or `None` (R = 0).
    per_triangle: Vec<Option<u32>>,
    pub materials: Vec<Material>,
    pub textures: Vec<Texture>,
}

impl Materials {
    /// The material table of `mesh` from its document (empty, R = 0, without one).
    pub fn of(mesh: &Mesh) -> Result<Materials> {
        let n = mesh.triangle_count();
        let Some(doc) = mesh.document.as_deref() else {
            return Ok(Materials {
                per_triangle: vec![None; n],
                ..Materials::default()
            });
        };
        let mut m = Materials::default();
        // Material of each source (object / primitive instance) of the flattened mesh.
        let per_source: Vec<Option<u32>> = match doc {
            Document::Obj(o) => {
                for (k, om) in o.materials.iter().enumerate() {
                    let texture = match &om.map_kd {
                        Some((bytes, _)) => {
                            let what = format!("map_Kd of material '{}'", om.name);
                            let t = decode(&mesh.path, &what, bytes, Wrap::Repeat, Wrap::Repeat)?;
                            m.textures.push(t);
                            Some((m.textures.len() - 1, 0))
                        }
                        None => None,
                    };
                    m.materials.push(Material {
                        factor: om.kd.map(|c| c.clamp(0.0, 1.0)),
                        texture,
                    });
                    debug_assert_eq!(m.materials.len(), k + 1);
                }
                o.objects
                    .iter()
                    .map(|(_, mat)| mat.filter(|&i| i < o.materials.len()).map(|i| i as u32))
                    .collect()
            }
            Document::Gltf(g) => {
                let json = &g.json;
                let mats = json.get("materials").and_then(Value::as_array);
                let count = mats.map_or(0, Vec::len);
                // Decoded textures by glTF texture index, so materials share them.
                let mut decoded: Vec<Option<usize>> = Vec::new();
                for (k, mat) in mats.into_iter().flatten().enumerate() {
                    let pbr = mat.get("pbrMetallicRoughness");
                    let factor = pbr
                        .and_then(|p| p.get("baseColorFactor"))
                        .and_then(Value::as_array)
                        .map_or([1.0; 3], |a| {
                            [0, 1, 2].map(|c| {
                                a.get(c)
                                    .and_then(Value::as_f64)
                                    .map_or(1.0, |v| v.clamp(0.0, 1.0) as f32)
                            })
                        });
                    let tex = pbr.and_then(|p| p.get("baseColorTexture"));
                    let texture = match tex.and_then(|t| t.get("index")).and_then(Value::as_u64) {
                        Some(ti) => {
                            let set = tex
                                .and_then(|t| t.get("texCoord"))
                                .and_then(Value::as_u64)
                                .unwrap_or(0) as usize;
                            let what = format!("baseColorTexture of material {k}");
                            gltf_texture(mesh, g, ti as usize, &what, &mut m, &mut decoded)?
                                .map(|t| (t, set))
                        }
                        None => None,
                    };
                    m.materials.push(Material { factor, texture });
                }
                // A primitive without a material has glTF's default material: white.
                let default = m.materials.len() as u32;
                m.materials.push(Material {
                    factor: [1.0; 3],
                    texture: None,
                });
                g.prims
                    .iter()
                    .map(|p| {
                        let mat = json
                            .pointer(&format!(
                                "/meshes/{}/primitives/{}/material",
                                p.mesh, p.primitive
                            ))
                            .and_then(Value::as_u64)
                            .filter(|&i| (i as usize) < count);
                        Some(mat.map_or(default, |i| i as u32))
                    })
                    .collect()
            }
        };
        m.per_triangle = (0..n)
            .map(|t| {
                mesh.tri_source
                    .get(t)
                    .and_then(|&s| per_source.get(s as usize).copied().flatten())
            })
            .collect();
        Ok(m)
    }

    /// R of triangle `prim` at barycentrics `(u, v)` (weights of its second and third vertex).
    pub fn reflectivity(&self, mesh: &Mesh, prim: u32, u: f32, v: f32) -> [f32; 3] {
        let Some(Some(mi)) = self.per_triangle.get(prim as usize) else {
            return [0.0; 3];
        };
        let mat = &self.materials[*mi as usize];
        let Some((ti, set)) = mat.texture else {
            return mat.factor;
        };
        let (Some(uvs), Some(tri)) = (mesh.uv_sets.get(set), mesh.indices().get(prim as usize))
        else {
            return mat.factor;
        };
        let at = |i: u32| uvs.get(i as usize).copied().unwrap_or([0.0; 2]);
        let (a, b, c) = (at(tri[0]), at(tri[1]), at(tri[2]));
        let w0 = 1.0 - u - v;
        let uv = [0, 1].map(|k| w0 * a[k] + u * b[k] + v * c[k]);
        let t = self.textures[ti].sample(uv);
        [0, 1, 2].map(|k| (mat.factor[k] * t[k]).clamp(0.0, 1.0))
    }
}

/// glTF texture `ti`: its image decoded (from a URI or a buffer view) with its sampler's wrap
/// modes, once per texture. `None` for a texture or image that does not exist.
fn gltf_texture(
    mesh: &Mesh,
    g: &super::document::GltfDocument,
    ti: usize,
    what: &str,
    m: &mut Materials,
    decoded: &mut Vec<Option<usize>>,
) -> Result<Option<usize>> {
    if decoded.len() <= ti {
        decoded.resize(ti + 1, None);
    }
    if let Some(i) = decoded[ti] {
        return Ok(Some(i));
    }
    let json = &g.json;
    let Some(tex) = json.pointer(&format!("/textures/{ti}")) else {
        return Ok(None);
    };
    let Some(src) = tex.get("source").and_then(Value::as_u64) else {
        return Ok(None);
    };
    let sampler = tex
        .get("sampler")
        .and_then(Value::as_u64)
        .and_then(|s| json.pointer(&format!("/samplers/{s}")));
    let wrap = |k: &str| Wrap::from_gl(sampler.and_then(|s| s.get(k)).and_then(Value::as_u64));
    let Some(img) = json.pointer(&format!("/images/{src}")) else {
        return Ok(None);
    };
    let bytes: Option<&[u8]> = match g.images.get(src as usize) {
        Some(Some((b, _))) => Some(b),
        _ => img
            .get("bufferView")
            .and_then(Value::as_u64)
            .and_then(|bv| json.pointer(&format!("/bufferViews/{bv}")))
            .and_then(|bv| {
                let buf = bv.get("buffer")?.as_u64()? as usize;
                let off = bv.get("byteOffset").and_then(Value::as_u64).unwrap_or(0) as usize;
                let len = bv.get("byteLength")?.as_u64()? as usize;
                g.buffers.get(buf)?.get(off..off.checked_add(len)?)
            }),
    };
    let Some(bytes) = bytes else {
        return Ok(None);
    };
    let t = decode(&mesh.path, what, bytes, wrap("wrapS"), wrap("wrapT"))?;
    m.textures.push(t);
    decoded[ti] = Some(m.textures.len() - 1);
    Ok(decoded[ti])
}

/// sRGB-encoded 8-bit value to linear reflectivity.
fn srgb_to_linear(c: u8) -> f32 {
    let c = f32::from(c) / 255.0;
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Decode the bytes of a colour texture exactly as the loader does for a glTF
/// `baseColorTexture` or an OBJ `map_Kd`: PNG or JPEG (told apart by their magic bytes, not
/// by a name or MIME type), 8-bit grey or RGB after the PNG decoder's expansion, sRGB-decoded
/// to linear, the declared size checked against [`MAX_TEXELS`] before anything is allocated.
/// `path` (the scene file) names the file in the error; wrap modes are repeat. Public for
/// the `texture` fuzz target (fuzz/).
pub fn decode_texture(path: &Path, bytes: &[u8]) -> Result<Texture> {
    decode(path, "texture", bytes, Wrap::Repeat, Wrap::Repeat)
}

/// Decode a PNG or JPEG colour texture (sRGB) into linear RGB, its declared size checked first.
fn decode(path: &Path, what: &str, bytes: &[u8], wrap_s: Wrap, wrap_t: Wrap) -> Result<Texture> {
    let bad = |reason: String| Error::parse(path, None, format!("{what}: {reason}"));
    let lut: Vec<f32> = (0..=255u8).map(srgb_to_linear).collect();
    let check = |w: usize, h: usize| -> Result<()> {
        let n = (w as u64).saturating_mul(h as u64);
        if w == 0 || h == 0 || n > MAX_TEXELS {
            return Err(bad(format!(
                "a {w}×{h} image (at most {MAX_TEXELS} texels are read)"
            )));
        }
        // A header is a few bytes; the texels it declares must be paid for by data. Neither
        // format packs more than TEXELS_PER_BYTE texels into a byte (see there), so a larger
        // claim is a truncated or hostile file, refused before its buffers are allocated.
        let most = (bytes.len() as u64).saturating_mul(TEXELS_PER_BYTE);
        if n > most {
            return Err(bad(format!(
                "a {w}×{h} image in {} bytes: more texels than the file can hold (at most {TEXELS_PER_BYTE} per byte)",
                bytes.len()
            )));
        }
        Ok(())
    };
    // (width, height, channels, 8-bit samples)
    let (w, h, ch, data) = if bytes.starts_with(b"\x89PNG") {
        let mut dec = png::Decoder::new(std::io::Cursor::new(bytes));
        dec.set_transformations(png::Transformations::normalize_to_color8());
        dec.set_limits(png::Limits {
            bytes: (MAX_TEXELS * 4) as usize,
        });
        let mut reader = dec
            .read_info()
            .map_err(|e| bad(format!("not a readable PNG ({e})")))?;
        let (w, h) = {
            let i = reader.info();
            (i.width as usize, i.height as usize)
        };
        check(w, h)?;
        let size = reader
            .output_buffer_size()
            .ok_or_else(|| bad("PNG too large".into()))?;
        let mut buf = vec![0u8; size];
        let frame = reader
            .next_frame(&mut buf)
            .map_err(|e| bad(format!("not a readable PNG ({e})")))?;
        buf.truncate(frame.buffer_size());
        let ch = match frame.color_type {
            png::ColorType::Grayscale => 1,
            png::ColorType::GrayscaleAlpha => 2,
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            png::ColorType::Indexed => {
                return Err(bad("an indexed PNG the decoder did not expand".into()));
            }
        };
        (w, h, ch, buf)
    } else if bytes.starts_with(&[0xff, 0xd8]) {
        let mut dec = jpeg_decoder::Decoder::new(std::io::Cursor::new(bytes));
        dec.set_max_decoding_buffer_size((MAX_TEXELS * 4) as usize);
        dec.read_info()
            .map_err(|e| bad(format!("not a readable JPEG ({e})")))?;
        let info = dec
            .info()
            .ok_or_else(|| bad("not a readable JPEG (no header)".into()))?;
        let (w, h) = (usize::from(info.width), usize::from(info.height));
        check(w, h)?;
        let data = dec
            .decode()
            .map_err(|e| bad(format!("not a readable JPEG ({e})")))?;
        let ch = match info.pixel_format {
            jpeg_decoder::PixelFormat::L8 => 1,
            jpeg_decoder::PixelFormat::RGB24 => 3,
            f => return Err(bad(format!("a JPEG in {f:?}, not 8-bit grey or RGB"))),
        };
        (w, h, ch, data)
    } else {
        return Err(bad("neither a PNG nor a JPEG".into()));
    };
    if data.len() < w * h * ch {
        return Err(bad("truncated image data".into()));
    }
    let texels = data
        .chunks_exact(ch)
        .take(w * h)
        .map(|px| match ch {
            1 | 2 => [lut[usize::from(px[0])]; 3],
            _ => [0, 1, 2].map(|k| lut[usize::from(px[k])]),
        })
        .collect();
    Ok(Texture {
        width: w,
        height: h,
        texels,
        wrap_s,
        wrap_t,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_modes_fold_indices() {
        assert_eq!(Wrap::Repeat.index(-1, 4), 3);
        assert_eq!(Wrap::Repeat.index(5, 4), 1);
        assert_eq!(Wrap::Clamp.index(-3, 4), 0);
        assert_eq!(Wrap::Clamp.index(9, 4), 3);
        assert_eq!(Wrap::Mirror.index(-1, 4), 0);
        assert_eq!(Wrap::Mirror.index(4, 4), 3);
        assert_eq!(Wrap::Mirror.index(8, 4), 0);
    }

    #[test]
    fn bilinear_sample_mixes_neighbours() {
        let t = Texture {
            width: 2,
            height: 1,
            texels: vec![[0.0; 3], [1.0; 3]],
            wrap_s: Wrap::Clamp,
            wrap_t: Wrap::Clamp,
        };
        assert_eq!(t.sample([0.25, 0.5])[0], 0.0);
        assert_eq!(t.sample([0.75, 0.5])[0], 1.0);
        assert!((t.sample([0.5, 0.5])[0] - 0.5).abs() < 1e-6);
    }
}
