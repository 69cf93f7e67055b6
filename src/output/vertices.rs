//! Per-vertex bakes as CSV (for scripts and spreadsheets) and PLY (for DCC tools and point
//! viewers).
//!
//! Positions are written in the scene file's own coordinates (`mesh.to_file`, f64), so a bake
//! lines up with the input however far from the origin it lies.
//!
//! May use: `error`, `scene::Mesh`, `output::png::srgb_encode`, `output::write_atomic`.

use super::decimal;
use super::png::srgb_encode;
use crate::error::{Error, Result};
use crate::scene::Mesh;
use glam::Vec3;
use std::fmt::Write as _;
use std::path::Path;

/// The CSV header without the lit columns. With rgb the header is this followed by `,r,g,b`.
/// This is a contract: scripts key on these names.
pub const CSV_HEADER: &str = "index,x,y,z,nx,ny,nz,w";

/// The extra per-vertex columns (`--bent-normals`: `bx,by,bz`; `--albedo`: `wr,wg,wb`).
#[derive(Clone, Copy, Debug, Default)]
pub struct Extras<'a> {
    pub bent: Option<&'a [[f32; 3]]>,
    pub albedo: Option<&'a [[f32; 3]]>,
}

impl<'a> Extras<'a> {
    /// The columns present, with their names, in file order.
    fn columns(&self) -> impl Iterator<Item = (&'a [[f32; 3]], [&'static str; 3])> {
        [
            self.bent.map(|b| (b, ["bx", "by", "bz"])),
            self.albedo.map(|a| (a, ["wr", "wg", "wb"])),
        ]
        .into_iter()
        .flatten()
    }
}

/// Write one row per mesh vertex: `index,x,y,z,nx,ny,nz,w[,r,g,b]`, positions in file
/// coordinates (f64), every number printed with the shortest text that reads back to the same
/// value (Rust's `{}` for floats), so nothing is lost.
pub fn write_csv(
    path: &Path,
    mesh: &Mesh,
    normals: &[Vec3],
    w: &[f32],
    rgb: Option<&[[f32; 3]]>,
) -> Result<()> {
    write_csv_with(path, mesh, normals, w, rgb, &Extras::default())
}

/// [`write_csv`] with the `extras` columns after the others: `[,bx,by,bz][,wr,wg,wb]`.
pub fn write_csv_with(
    path: &Path,
    mesh: &Mesh,
    normals: &[Vec3],
    w: &[f32],
    rgb: Option<&[[f32; 3]]>,
    extras: &Extras,
) -> Result<()> {
    check_lengths(path, mesh, normals, w, rgb)?;
    check_extras(path, mesh, extras)?;
    let mut s = String::with_capacity(mesh.vertex_count() * 96 + 64);
    s.push_str(CSV_HEADER);
    if rgb.is_some() {
        s.push_str(",r,g,b");
    }
    for (_, names) in extras.columns() {
        for n in names {
            s.push(',');
            s.push_str(n);
        }
    }
    s.push('\n');
    // Each number as `{}` prints it ([`super::decimal`], the same text faster).
    let f32s = |s: &mut String, c: [f32; 3]| {
        for v in c {
            s.push(',');
            decimal::push_f32(s, v);
        }
    };
    for (i, p) in mesh.positions().iter().enumerate() {
        let f = mesh.to_file(Vec3::from_array(*p));
        let n = normals[i];
        // Writing to a String cannot fail.
        let _ = write!(s, "{i}");
        for v in [f.x, f.y, f.z] {
            s.push(',');
            decimal::push_f64(&mut s, v);
        }
        f32s(&mut s, n.to_array());
        s.push(',');
        decimal::push_f32(&mut s, w[i]);
        if let Some(rgb) = rgb {
            f32s(&mut s, rgb[i]);
        }
        for (values, _) in extras.columns() {
            f32s(&mut s, values[i]);
        }
        s.push('\n');
    }
    super::write_atomic(path, s.as_bytes())
}

/// Write a binary little-endian PLY: per vertex `double x,y,z` (file coordinates), `float
/// nx,ny,nz`, `uchar red,green,blue` (the sRGB-encoded grey of w, or the sRGB-encoded lit rgb
/// clamped to [0, 1] when given) and `float w`; then the faces as `list uchar uint
/// vertex_indices`.
pub fn write_ply(
    path: &Path,
    mesh: &Mesh,
    normals: &[Vec3],
    w: &[f32],
    rgb: Option<&[[f32; 3]]>,
) -> Result<()> {
    write_ply_with(path, mesh, normals, w, rgb, &Extras::default())
}

/// [`write_ply`] with the `extras` as `float` properties after `w`: `bx,by,bz` (bent normal),
/// `wr,wg,wb` (W_c).
pub fn write_ply_with(
    path: &Path,
    mesh: &Mesh,
    normals: &[Vec3],
    w: &[f32],
    rgb: Option<&[[f32; 3]]>,
    extras: &Extras,
) -> Result<()> {
    check_lengths(path, mesh, normals, w, rgb)?;
    check_extras(path, mesh, extras)?;
    let extra_props: String = extras
        .columns()
        .flat_map(|(_, names)| names)
        .map(|n| format!("property float {n}\n"))
        .collect();
    let nv = mesh.vertex_count();
    let nf = mesh.triangle_count();
    let colour = if rgb.is_some() {
        "red/green/blue = lit rgb (sRGB-encoded, clamped)"
    } else {
        "red/green/blue = w (sRGB-encoded grey)"
    };
    let header = format!(
        "ply\nformat binary_little_endian 1.0\n\
         comment obscurance {}: positions in file coordinates, w = obscurance (linear)\n\
         comment {colour}\n\
         element vertex {nv}\n\
         property double x\nproperty double y\nproperty double z\n\
         property float nx\nproperty float ny\nproperty float nz\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\n\
         property float w\n\
         {extra_props}\
         element face {nf}\n\
         property list uchar uint vertex_indices\n\
         end_header\n",
        env!("CARGO_PKG_VERSION")
    );
    let extra_bytes = 12 * extras.columns().count();
    let mut b = Vec::with_capacity(header.len() + nv * (VERTEX_BYTES + extra_bytes) + nf * 13);
    b.extend_from_slice(header.as_bytes());
    for (i, p) in mesh.positions().iter().enumerate() {
        let f = mesh.to_file(Vec3::from_array(*p));
        for v in [f.x, f.y, f.z] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        for v in normals[i].to_array() {
            b.extend_from_slice(&v.to_le_bytes());
        }
        let c = match rgb {
            Some(rgb) => rgb[i].map(srgb_encode),
            None => [srgb_encode(w[i]); 3],
        };
        b.extend_from_slice(&c);
        b.extend_from_slice(&w[i].to_le_bytes());
        for (values, _) in extras.columns() {
            for v in values[i] {
                b.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    for t in mesh.indices() {
        b.push(3);
        for &i in t {
            b.extend_from_slice(&i.to_le_bytes());
        }
    }
    super::write_atomic(path, &b)
}

/// Bytes per PLY vertex record: 3 doubles, 3 floats, 3 uchars, 1 float.
const VERTEX_BYTES: usize = 3 * 8 + 3 * 4 + 3 + 4;

fn check_extras(path: &Path, mesh: &Mesh, extras: &Extras) -> Result<()> {
    let nv = mesh.vertex_count();
    for (values, names) in extras.columns() {
        if values.len() != nv {
            return Err(Error::InvalidArgument(format!(
                "{}: {} {} values for a mesh of {nv} vertices",
                path.display(),
                values.len(),
                names.join(",")
            )));
        }
    }
    Ok(())
}

fn check_lengths(
    path: &Path,
    mesh: &Mesh,
    normals: &[Vec3],
    w: &[f32],
    rgb: Option<&[[f32; 3]]>,
) -> Result<()> {
    let nv = mesh.vertex_count();
    let bad = |what: &str, len: usize| {
        Err(Error::InvalidArgument(format!(
            "{}: {len} {what} for a mesh of {nv} vertices",
            path.display()
        )))
    };
    if normals.len() != nv {
        return bad("normals", normals.len());
    }
    if w.len() != nv {
        return bad("w values", w.len());
    }
    if let Some(rgb) = rgb
        && rgb.len() != nv
    {
        return bad("rgb values", rgb.len());
    }
    Ok(())
}
