//! The benchmark's scenes: bundled, shared, the Stanford bunny when installed, and a procedural
//! scene of a chosen size built in memory.

use super::BenchOptions;
use crate::error::Result;
use crate::sampling::hash3;
use crate::scene::Mesh;
use glam::DVec3;
use std::path::PathBuf;

/// Where Debian's glmark2-data puts the Stanford bunny.
pub const BUNNY: &str = "/usr/share/glmark2/models/bunny.obj";

/// A loaded scene and whether the convergence study uses it.
pub struct BenchScene {
    pub name: String,
    pub mesh: Mesh,
    pub convergence: bool,
}

/// Every scene found; missing optional ones become notes. A scene that exists but fails to
/// load is an error (it names the file).
pub(super) fn collect(
    opts: &BenchOptions,
    notes: &mut Vec<String>,
    log: &mut dyn FnMut(&str),
) -> Result<Vec<BenchScene>> {
    let shared = opts
        .shared
        .clone()
        .unwrap_or_else(|| default_shared(&opts.repo));
    // (name, path, used for convergence in full mode, in quick mode)
    let mut list: Vec<(String, PathBuf, bool, bool)> = vec![
        (
            "cornell-box".into(),
            opts.repo.join("scenes/cornell-box.obj"),
            true,
            true,
        ),
        (
            "table-and-chair".into(),
            opts.repo.join("scenes/table-and-chair.obj"),
            true,
            false,
        ),
    ];
    // The shared Cornell box is the bundled one's source: not measured twice.
    for (name, rel, conv) in [
        ("teapot", "teapot/teapot.obj", false),
        ("table", "table-and-chair/table/table.obj", false),
        ("chair", "table-and-chair/chair/chair.obj", true),
        ("oakChair", "table-and-chair/oakChair/oakChair.obj", false),
    ] {
        list.push((name.into(), shared.join(rel), conv, false));
    }
    list.push(("bunny".into(), PathBuf::from(BUNNY), false, false));
    let mut out = Vec::new();
    for (name, path, conv_full, conv_quick) in list {
        if !opts.wants(&name) {
            continue;
        }
        if !path.is_file() {
            let hint = if name == "bunny" {
                " (apt-get install glmark2-data)"
            } else {
                ""
            };
            notes.push(format!(
                "{name}: {} not found, skipped{hint}",
                path.display()
            ));
            continue;
        }
        log(&format!("loading {}", path.display()));
        out.push(BenchScene {
            name,
            mesh: Mesh::load(&path)?,
            convergence: if opts.quick { conv_quick } else { conv_full },
        });
    }
    let n = opts.procedural_triangles();
    if !opts.wants("procedural") {
        return Ok(out);
    }
    log(&format!("generating the procedural scene ({n} triangles)"));
    out.push(BenchScene {
        name: format!("procedural-{}k", n / 1000),
        mesh: procedural_scene(n)?,
        convergence: false,
    });
    Ok(out)
}

/// `shared/scenes` beside the repository (CI), else beside the nearest ancestor that has one
/// (a git worktree nested below the checkout's parent).
fn default_shared(repo: &std::path::Path) -> PathBuf {
    let beside = repo.join("../shared/scenes");
    if beside.is_dir() {
        return beside;
    }
    let abs = repo.canonicalize().unwrap_or_else(|_| repo.to_path_buf());
    abs.ancestors()
        .skip(1)
        .map(|a| a.join("shared/scenes"))
        .find(|p| p.is_dir())
        .unwrap_or(beside)
}

fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
}

/// Terrain height over the unit square: gentle waves plus a few dozen Gaussian bumps.
fn height(x: f64, y: f64) -> f64 {
    let mut h = 0.02 * (7.0 * x).sin() * (5.0 * y).cos();
    for k in 0..40u64 {
        let cx = unit(hash3(k, 1, 77));
        let cy = unit(hash3(k, 2, 77));
        let r = 0.02 + 0.06 * unit(hash3(k, 3, 77));
        let a = 0.03 + 0.12 * unit(hash3(k, 4, 77));
        let d2 = (x - cx).powi(2) + (y - cy).powi(2);
        h += a * (-d2 / (r * r)).exp();
    }
    h
}

/// About `triangles` triangles (at least a few hundred): a displaced grid terrain over the
/// unit square (z up) with ~5% of the triangles in boxes scattered on it, some floating, so
/// rays meet both smooth ground and small occluders. Deterministic.
pub fn procedural_scene(triangles: usize) -> Result<Mesh> {
    let triangles = triangles.max(400);
    let boxes = triangles / 20 / 12;
    let g = (((triangles - 12 * boxes) / 2) as f64)
        .sqrt()
        .floor()
        .max(2.0) as usize;
    let mut pos = Vec::with_capacity((g + 1) * (g + 1) + 8 * boxes);
    let mut tris = Vec::with_capacity(2 * g * g + 12 * boxes);
    for j in 0..=g {
        for i in 0..=g {
            let (x, y) = (i as f64 / g as f64, j as f64 / g as f64);
            pos.push(DVec3::new(x, y, height(x, y)));
        }
    }
    let v = |i: usize, j: usize| (j * (g + 1) + i) as u32;
    for j in 0..g {
        for i in 0..g {
            tris.push([v(i, j), v(i + 1, j), v(i + 1, j + 1)]);
            tris.push([v(i, j), v(i + 1, j + 1), v(i, j + 1)]);
        }
    }
    for b in 0..boxes as u64 {
        let cx = 0.05 + 0.9 * unit(hash3(b, 10, 5));
        let cy = 0.05 + 0.9 * unit(hash3(b, 11, 5));
        let s = 0.004 + 0.03 * unit(hash3(b, 12, 5));
        let lift = if hash3(b, 13, 5) % 4 == 0 {
            2.0 * s
        } else {
            0.0
        };
        let z0 = height(cx, cy) - 0.2 * s + lift;
        let base = pos.len() as u32;
        for k in 0..8 {
            let dx = if k & 1 == 0 { -s } else { s };
            let dy = if k & 2 == 0 { -s } else { s };
            let dz = if k & 4 == 0 { 0.0 } else { 2.0 * s };
            pos.push(DVec3::new(cx + dx, cy + dy, z0 + dz));
        }
        // Outward-wound quads of the cube (corner bits: x = 1, y = 2, z = 4).
        for [a, b2, c, d] in [
            [0, 2, 3, 1],
            [4, 5, 7, 6],
            [0, 1, 5, 4],
            [2, 6, 7, 3],
            [0, 4, 6, 2],
            [1, 3, 7, 5],
        ] {
            tris.push([base + a, base + b2, base + c]);
            tris.push([base + a, base + c, base + d]);
        }
    }
    Mesh::from_triangles(pos, tris)
}
