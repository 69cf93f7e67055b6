//! The probe's input: a CSV with header `x,y,z,nx,ny,nz` (scene coordinates, f64 text). This
//! format is a contract other tools write.

use super::Patch;
use crate::error::{Error, Result};
use crate::scene::Mesh;
use glam::DVec3;
use std::path::Path;

const COLUMNS: [&str; 6] = ["x", "y", "z", "nx", "ny", "nz"];

/// Read probe points, mapping each into `mesh`'s re-centred frame. Every problem is an error
/// naming the file and line; no partial result is returned.
pub fn read_points_csv(path: &Path, mesh: &Mesh) -> Result<Vec<Patch>> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.is_dir() {
        return Err(Error::parse(
            path,
            None,
            "is a directory, expected a CSV file",
        ));
    }
    if !meta.is_file() {
        return Err(Error::parse(
            path,
            None,
            "is not a regular file (a device, FIFO or socket), expected a CSV file",
        ));
    }
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_points_csv(path, &bytes, mesh)
}

/// [`read_points_csv`] over the file's bytes (`path` is for messages).
pub fn parse_points_csv(path: &Path, bytes: &[u8], mesh: &Mesh) -> Result<Vec<Patch>> {
    let text =
        std::str::from_utf8(bytes).map_err(|_| Error::parse(path, None, "not UTF-8 text"))?;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let Some((hline, header)) = lines.next() else {
        return Err(Error::parse(
            path,
            None,
            "empty file: expected a header x,y,z,nx,ny,nz",
        ));
    };
    let names: Vec<&str> = header.split(',').map(|s| s.trim()).collect();
    // Columns may come in any order and extra columns are ignored.
    let mut col = [0usize; 6];
    for (k, want) in COLUMNS.iter().enumerate() {
        col[k] = names
            .iter()
            .position(|n| n.eq_ignore_ascii_case(want))
            .ok_or_else(|| {
                Error::parse(
                    path,
                    Some(hline + 1),
                    format!("header lacks column '{want}' (expected x,y,z,nx,ny,nz)"),
                )
            })?;
    }
    let mut out = Vec::new();
    for (i, line) in lines {
        let ln = Some(i + 1);
        let fields: Vec<&str> = line.split(',').map(|s| s.trim()).collect();
        if fields.len() < names.len() {
            return Err(Error::parse(
                path,
                ln,
                format!(
                    "row has {} fields, the header has {}",
                    fields.len(),
                    names.len()
                ),
            ));
        }
        let mut v = [0f64; 6];
        for k in 0..6 {
            let f = fields[col[k]];
            v[k] = f.parse().map_err(|_| {
                Error::parse(path, ln, format!("{} = '{f}' is not a number", COLUMNS[k]))
            })?;
            if !v[k].is_finite() {
                return Err(Error::parse(
                    path,
                    ln,
                    format!("{} = '{f}' is not finite", COLUMNS[k]),
                ));
            }
        }
        let p = DVec3::new(v[0], v[1], v[2]);
        let n = DVec3::new(v[3], v[4], v[5]);
        let len = n.length();
        if !(len > 0.0) {
            return Err(Error::parse(path, ln, "the normal is zero"));
        }
        out.push(Patch {
            position: mesh.to_local(p),
            normal: (n / len).as_vec3(),
            tri: None,
        });
    }
    if out.is_empty() {
        return Err(Error::parse(path, None, "no points after the header"));
    }
    Ok(out)
}
