//! The benchmark's scenes: the user's (files or folders given on the command line), else the
//! bundled ones (found beside the executable, never through a build-time path), the shared
//! ones when `--shared DIR` names them, the Stanford bunny when installed, and a procedural
//! scene of a chosen size built in memory.

use super::BenchOptions;
use crate::bake::BakeParams;
use crate::error::{Error, Result};
use crate::sampling::hash3;
use crate::scene::Mesh;
use glam::DVec3;
use std::path::{Path, PathBuf};

/// The six faces of a box as quads wound counter-clockwise seen from outside, for the box
/// whose corner `i` has x from bit 0 of `i`, y from bit 1 and z from bit 2 (0: low, 1: high):
/// the procedural scene's boxes (and the tests' closed boxes).
pub const BOX_QUADS: [[u32; 4]; 6] = [
    [0, 2, 3, 1],
    [4, 5, 7, 6],
    [0, 1, 5, 4],
    [2, 6, 7, 3],
    [0, 4, 6, 2],
    [1, 3, 7, 5],
];

/// Where Debian's glmark2-data puts the Stanford bunny.
pub const BUNNY: &str = "/usr/share/glmark2/models/bunny.obj";

/// The extensions `Mesh::load` reads: what a folder given to `bench` is searched for.
const SCENE_EXTENSIONS: [&str; 3] = ["obj", "gltf", "glb"];

/// The bundled scenes, relative to the bundled folder.
const BUNDLED: [(&str, &str); 2] = [
    ("cornell-box", "cornell-box.obj"),
    ("table-and-chair", "table-and-chair.obj"),
];

/// The shared scenes, relative to `--shared DIR`. The shared Cornell box is the bundled one's
/// source: not measured twice.
const SHARED: [(&str, &str); 4] = [
    ("teapot", "teapot/teapot.obj"),
    ("table", "table-and-chair/table/table.obj"),
    ("chair", "table-and-chair/chair/chair.obj"),
    ("oakChair", "table-and-chair/oakChair/oakChair.obj"),
];

/// A loaded scene and which parts use it.
pub struct BenchScene {
    /// The file stem (or `procedural-<N/1000>k`).
    pub name: String,
    /// The file, absolute when it resolves; `None` for the procedural scene.
    pub path: Option<String>,
    pub mesh: Mesh,
    /// L_max and ρ of every trace (the options' parameters).
    pub params: BakeParams,
    /// The convergence study measures it.
    pub convergence: bool,
    /// The relight part measures it.
    pub relight: bool,
}

impl BenchScene {
    /// L_max of this scene as the kernels trace it (f32): the bake's, from the same params.
    pub fn t_max(&self) -> f32 {
        self.params.lmax_for(&self.mesh) as f32
    }
}

/// The bundled scenes' folder: `<exe dir>/../share/obscurance/scenes` (an install), else the
/// `scenes/` of the nearest ancestor of the executable that has `scenes/cornell-box.obj` (a
/// checkout's `target/<profile>/obscurance`).
pub fn bundled_dir() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let exe = exe.canonicalize().unwrap_or(exe);
    let dir = exe.parent()?;
    let installed = dir.join("../share/obscurance/scenes");
    if installed.join(BUNDLED[0].1).is_file() {
        return Some(installed);
    }
    dir.ancestors()
        .map(|a| a.join("scenes"))
        .find(|s| s.join(BUNDLED[0].1).is_file())
}

/// The scene files under `path`: itself if a file, else the scene files directly in the
/// folder (sorted). A path that does not exist, or a folder without scenes, is an error.
fn expand(path: &Path) -> Result<Vec<PathBuf>> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if !meta.is_dir() {
        return Ok(vec![path.to_path_buf()]);
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(path)
        .map_err(|e| Error::io(path, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| SCENE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(Error::io(
            path,
            std::io::Error::other(format!(
                "no scene files ({}) in this folder",
                SCENE_EXTENSIONS.map(|e| format!(".{e}")).join(", ")
            )),
        ));
    }
    Ok(files)
}

fn stem(path: &Path) -> String {
    path.file_stem().map_or_else(
        || path.display().to_string(),
        |s| s.to_string_lossy().into_owned(),
    )
}

/// A candidate scene: name, file (`None`: the procedural scene), whether it must exist (given
/// by the user), convergence in full mode, in quick mode, relight.
struct Candidate {
    name: String,
    path: Option<PathBuf>,
    required: bool,
    conv: [bool; 2],
    relight: bool,
}

/// Every scene selected, loaded. The user's paths must exist and load; a name in
/// `--scenes` must name a candidate (else the error lists them) that exists; optional scenes
/// that are missing become notes.
pub(super) fn collect(
    opts: &BenchOptions,
    notes: &mut Vec<String>,
    log: &mut dyn FnMut(&str),
) -> Result<Vec<BenchScene>> {
    let mut list: Vec<Candidate> = Vec::new();
    if !opts.paths.is_empty() {
        for p in &opts.paths {
            for f in expand(p)? {
                list.push(Candidate {
                    name: stem(&f),
                    path: Some(f),
                    required: true,
                    conv: [true, true],
                    relight: true,
                });
            }
        }
    } else {
        let bundled = opts.bundled.clone().or_else(bundled_dir);
        match &bundled {
            Some(dir) => {
                for (i, (name, rel)) in BUNDLED.iter().enumerate() {
                    list.push(Candidate {
                        name: (*name).into(),
                        path: Some(dir.join(rel)),
                        required: false,
                        conv: [true, i == 0],
                        relight: *name == "table-and-chair",
                    });
                }
            }
            None => notes.push(
                "bundled scenes not found (looked in <exe>/../share/obscurance/scenes and the \
                 executable's ancestors' scenes/)"
                    .into(),
            ),
        }
        if let Some(shared) = &opts.shared {
            for (name, rel) in SHARED {
                list.push(Candidate {
                    name: name.into(),
                    path: Some(shared.join(rel)),
                    required: false,
                    conv: [name == "chair", false],
                    relight: false,
                });
            }
        }
        list.push(Candidate {
            name: "bunny".into(),
            path: Some(PathBuf::from(BUNNY)),
            required: false,
            conv: [false, false],
            relight: false,
        });
        list.push(Candidate {
            name: "procedural".into(),
            path: None,
            required: false,
            conv: [false, false],
            relight: false,
        });
    }
    if let Some(names) = &opts.scenes {
        let known: Vec<&str> = list.iter().map(|c| c.name.as_str()).collect();
        let mut all: Vec<&str> = known.clone();
        if opts.paths.is_empty() {
            // Named in the error even when their folder was not given or found.
            for n in BUNDLED.map(|b| b.0).into_iter().chain(SHARED.map(|s| s.0)) {
                if !all.contains(&n) {
                    all.push(n);
                }
            }
        }
        if let Some(bad) = names.iter().find(|n| !known.contains(&n.as_str())) {
            // Why a name we know of is missing: its folder was not found, or not given.
            let hint = if BUNDLED.iter().any(|b| b.0 == bad.as_str()) {
                " (a bundled scene, but the bundled scenes were not found: run the binary from \
                 the source tree, or install them as <exe>/../share/obscurance/scenes)"
            } else if all.contains(&bad.as_str()) && opts.shared.is_none() {
                " (a shared scene: give --shared DIR)"
            } else {
                ""
            };
            return Err(Error::InvalidArgument(format!(
                "unknown bench scene `{bad}`{hint}: expected one of {} (or give scene files as arguments)",
                all.join(", ")
            )));
        }
        list.retain(|c| names.contains(&c.name));
        for c in &mut list {
            c.required = true;
        }
    }
    let mut out = Vec::new();
    let quick = usize::from(opts.quick);
    for c in list {
        let Some(path) = c.path else {
            let n = opts.procedural_triangles();
            log(&format!("generating the procedural scene ({n} triangles)"));
            out.push(BenchScene {
                name: format!("procedural-{}k", n / 1000),
                path: None,
                mesh: procedural_scene(n)?,
                params: opts.params.clone(),
                convergence: false,
                relight: false,
            });
            continue;
        };
        if !path.is_file() {
            if c.required {
                // Mesh::load names the path and says why (not found, a folder, ...).
                Mesh::load(&path)?;
            }
            let hint = if c.name == "bunny" {
                " (apt-get install glmark2-data)"
            } else {
                ""
            };
            notes.push(format!(
                "{}: {} not found, skipped{hint}",
                c.name,
                path.display()
            ));
            continue;
        }
        log(&format!("loading {}", path.display()));
        let mesh = Mesh::load(&path)?;
        let abs = path.canonicalize().unwrap_or_else(|_| path.clone());
        out.push(BenchScene {
            name: c.name,
            path: Some(abs.display().to_string()),
            mesh,
            params: opts.params.clone(),
            convergence: c.conv[quick],
            relight: c.relight,
        });
    }
    if out.is_empty() {
        return Err(Error::InvalidArgument(format!(
            "bench: no scene to measure ({})",
            notes.join("; ")
        )));
    }
    Ok(out)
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
        let lift = if hash3(b, 13, 5).is_multiple_of(4) {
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
        for [a, b2, c, d] in BOX_QUADS {
            tris.push([base + a, base + b2, base + c]);
            tris.push([base + a, base + c, base + d]);
        }
    }
    Mesh::from_triangles(pos, tris)
}
