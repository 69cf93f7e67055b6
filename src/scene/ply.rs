//! Stanford PLY (ASCII, binary little- and big-endian) through the `ply-rs-bw` crate (the
//! maintained fork of `ply-rs`).
//!
//! Taken: `vertex` x, y, z (any numeric type), nx, ny, nz when every vertex has them, and a UV
//! pair (u/v, s/t, texture_u/texture_v or texture_s/texture_t; v is flipped to glTF's
//! top-left origin like OBJ's `vt`); `face` vertex_indices / vertex_index lists, fan-triangulated.
//! Other elements (edges, materials, tristrips) and properties (colours, our own `w`) are read
//! past and ignored.
//!
//! The header's element counts are checked against the bytes that follow before anything is
//! read: a record takes at least its fixed binary size, or two characters per property in ASCII,
//! so a header declaring more elements than the file can hold is refused before allocating, and
//! the declared counts are checked against the memory budget (`--max-memory`) like OBJ's.

use super::RawMesh;
use crate::error::{Error, Result};
use glam::DVec3;
use ply_rs_bw::parser::Parser;
use ply_rs_bw::ply::{Encoding, Header, Property, PropertyAccess, PropertyType, ScalarType};
use std::io::Cursor;
use std::path::Path;

/// One `vertex` record: what we keep of it.
#[derive(Default)]
struct Vertex {
    p: [f64; 3],
    n: [f64; 3],
    uv: [f64; 2],
    /// Bits: 0..3 position, 3..6 normal, 6..8 uv components seen.
    seen: u8,
}

impl PropertyAccess for Vertex {
    fn new() -> Self {
        Vertex::default()
    }
    fn set_property(&mut self, name: &str, property: Property) {
        let Some(v) = scalar(&property) else { return };
        let (slot, bit) = match name {
            "x" => (&mut self.p[0], 0),
            "y" => (&mut self.p[1], 1),
            "z" => (&mut self.p[2], 2),
            "nx" => (&mut self.n[0], 3),
            "ny" => (&mut self.n[1], 4),
            "nz" => (&mut self.n[2], 5),
            "u" | "s" | "texture_u" | "texture_s" => (&mut self.uv[0], 6),
            "v" | "t" | "texture_v" | "texture_t" => (&mut self.uv[1], 7),
            _ => return,
        };
        *slot = v;
        self.seen |= 1 << bit;
    }
}

/// One `face` record: its vertex list.
#[derive(Default)]
struct Face {
    idx: Vec<i64>,
    /// A negative or fractional index was seen.
    bad: bool,
}

impl PropertyAccess for Face {
    fn new() -> Self {
        Face::default()
    }
    fn set_property(&mut self, name: &str, property: Property) {
        if name != "vertex_indices" && name != "vertex_index" {
            return;
        }
        let list: Vec<i64> = match property {
            Property::ListChar(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUChar(v) => v.into_iter().map(i64::from).collect(),
            Property::ListShort(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUShort(v) => v.into_iter().map(i64::from).collect(),
            Property::ListInt(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUInt(v) => v.into_iter().map(i64::from).collect(),
            _ => {
                self.bad = true;
                return;
            }
        };
        self.bad |= list.iter().any(|&i| i < 0);
        self.idx = list;
    }
}

/// Any numeric scalar as f64.
fn scalar(p: &Property) -> Option<f64> {
    Some(match *p {
        Property::Char(v) => v.into(),
        Property::UChar(v) => v.into(),
        Property::Short(v) => v.into(),
        Property::UShort(v) => v.into(),
        Property::Int(v) => v.into(),
        Property::UInt(v) => v.into(),
        Property::Float(v) => v.into(),
        Property::Double(v) => v,
        _ => return None,
    })
}

fn scalar_size(t: &ScalarType) -> u64 {
    match t {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

/// Refuse a header whose element counts cannot fit in the `body` bytes that follow it.
fn check_counts(path: &Path, header: &Header, body: u64) -> Result<()> {
    let mut need: u128 = 0;
    for el in header.elements.values() {
        let per: u64 = match header.encoding {
            Encoding::Ascii => 2 * el.properties.len() as u64,
            _ => el
                .properties
                .values()
                .map(|p| match &p.data_type {
                    PropertyType::Scalar(t) => scalar_size(t),
                    // A list takes at least its count (an empty list).
                    PropertyType::List(c, _) => scalar_size(c),
                })
                .sum(),
        };
        need += u128::from(per) * el.count as u128;
        if need > u128::from(body) + 1 {
            return Err(Error::parse(
                path,
                None,
                format!(
                    "the header declares {} '{}' elements, more than the {} bytes after it can hold",
                    el.count, el.name, body
                ),
            ));
        }
    }
    Ok(())
}

/// Parse PLY `bytes`; the header's vertex and face counts are checked against the file's
/// length and against `budget` before any element is read.
pub(super) fn load(path: &Path, bytes: &[u8], budget: Option<u64>) -> Result<RawMesh> {
    let invalid = |e: std::io::Error| Error::parse(path, None, format!("invalid PLY: {e}"));
    let mut cur = Cursor::new(bytes);
    let header = Parser::<Vertex>::new()
        .read_header(&mut cur)
        .map_err(invalid)?;
    let body = bytes.len() as u64 - cur.position();
    check_counts(path, &header, body)?;
    let count = |name: &str| header.elements.get(name).map_or(0, |e| e.count as u64);
    // A face yields at least one triangle; fans of larger polygons are counted again below
    // (Mesh::parse checks the built triangles against the budget too).
    super::check_budget(path, count("vertex"), count("face"), budget)?;

    let mut vertices: Vec<Vertex> = Vec::new();
    let mut faces: Vec<Face> = Vec::new();
    let (vp, fp) = (Parser::<Vertex>::new(), Parser::<Face>::new());
    let skip = Parser::<Skip>::new();
    for el in header.elements.values() {
        match el.name.as_str() {
            "vertex" => vp
                .read_payload_for_element(&mut cur, el, &header)
                .map(|v| vertices = v),
            "face" => fp
                .read_payload_for_element(&mut cur, el, &header)
                .map(|f| faces = f),
            _ => skip
                .read_payload_for_element(&mut cur, el, &header)
                .map(|_| ()),
        }
        .map_err(|e| {
            Error::parse(
                path,
                None,
                format!("invalid PLY: element '{}': {e}", el.name),
            )
        })?;
    }
    if vertices.is_empty() {
        return Err(Error::parse(
            path,
            None,
            "the PLY file has no 'vertex' element",
        ));
    }
    if let Some(i) = vertices.iter().position(|v| v.seen & 0b111 != 0b111) {
        return Err(Error::parse(
            path,
            None,
            format!("vertex {} lacks one of x, y, z", i + 1),
        ));
    }
    let mut raw = RawMesh {
        positions: vertices.iter().map(|v| DVec3::from_array(v.p)).collect(),
        sources: vec![
            path.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "mesh".into()),
        ],
        ..RawMesh::default()
    };
    if vertices.iter().all(|v| v.seen & 0b111_000 == 0b111_000) {
        raw.normals = Some(vertices.iter().map(|v| DVec3::from_array(v.n)).collect());
    }
    if vertices.iter().all(|v| v.seen & 0b1100_0000 == 0b1100_0000) {
        raw.uv_sets.push(
            vertices
                .iter()
                .map(|v| [v.uv[0] as f32, 1.0 - v.uv[1] as f32])
                .collect(),
        );
    }
    let nv = vertices.len() as i64;
    for (f, face) in faces.iter().enumerate() {
        if face.bad {
            return Err(Error::parse(
                path,
                None,
                format!("face {} has a negative or non-integer vertex index", f + 1),
            ));
        }
        if let Some(&i) = face.idx.iter().find(|&&i| i >= nv) {
            return Err(Error::parse(
                path,
                None,
                format!(
                    "face {} refers to vertex {i} but the file has {nv} vertices (0-based)",
                    f + 1
                ),
            ));
        }
        // Fan triangulation; faces of fewer than three vertices add nothing.
        for k in 2..face.idx.len() {
            raw.triangles
                .push([face.idx[0], face.idx[k - 1], face.idx[k]].map(|i| i as u32));
            raw.tri_source.push(0);
        }
    }
    Ok(raw)
}

/// Elements we do not use, read past.
struct Skip;

impl PropertyAccess for Skip {
    fn new() -> Self {
        Skip
    }
}
