//! Invariance: every known answer holds for the scene translated far from the origin, scaled by
//! 1e-3 and 1e3 (L_max and τ with it), rotated arbitrarily, and all at once, through the library
//! and the CLI (f64 text in, f64 shift, f32 mesh); and degenerate triangles mixed into a scene
//! are dropped, counted, and change nothing.

use crate::common::*;
use glam::DVec3;
use obscurance::scene::Mesh;
use std::fmt::Write as _;

/// Samples per point for the transformed scenes: a quarter of [`KNOWN_SAMPLES`] keeps the suite
/// fast, and the measured error (≲ 3e-3) is still far inside the 0.01 tolerance.
const INVARIANCE_SAMPLES: u32 = 4096;

fn invariance(via: Via) {
    let dir = tempdir();
    let mut checks = Checks::default();
    for kind in backends() {
        for case in known_cases() {
            let base = run_case(
                case,
                &Xf::identity(),
                kind,
                Via::Lib,
                INVARIANCE_SAMPLES,
                0,
                dir.path(),
            );
            for xf in transforms() {
                let got = run_case(case, &xf, kind, via, INVARIANCE_SAMPLES, 0, dir.path());
                let ctx = format!("{kind:?} {via:?} {}", xf.name);
                check_known(&mut checks, case, &got, &ctx);
                for ((probe, g), b) in case.probes.iter().zip(&got).zip(&base) {
                    for k in RHOS {
                        checks.close(
                            || {
                                format!(
                                    "{ctx} {} [{}] rho {} vs untransformed",
                                    case.name,
                                    probe.label,
                                    k.name()
                                )
                            },
                            b[k.index()].0,
                            g[k.index()].0,
                            TOL,
                        );
                    }
                }
            }
        }
    }
    checks.finish(&format!("invariance via {via:?}"));
}

#[test]
fn invariance_library() {
    invariance(Via::Lib);
}

#[test]
fn invariance_cli() {
    invariance(Via::Cli);
}

/// Far from the origin, tiny or huge, rotated: a point on the open plane still never re-hits
/// the floor it leaves.
#[test]
fn open_plane_has_no_self_hits_under_transforms() {
    let dir = tempdir();
    let mut checks = Checks::default();
    let case = known_cases()
        .iter()
        .find(|c| c.name == "open plane")
        .expect("the open-plane case exists");
    for kind in backends() {
        for xf in transforms() {
            for via in [Via::Lib, Via::Cli] {
                let got = run_case(case, &xf, kind, via, INVARIANCE_SAMPLES, 0, dir.path());
                for (probe, g) in case.probes.iter().zip(&got) {
                    for k in RHOS {
                        let what = || {
                            format!(
                                "{kind:?} {via:?} {} open plane [{}] rho {}",
                                xf.name,
                                probe.label,
                                k.name()
                            )
                        };
                        checks.close(what, 1.0, g[k.index()].0, 1e-12);
                    }
                }
            }
        }
    }
    checks.finish("open_plane_has_no_self_hits_under_transforms");
}

/// The corner scene's OBJ with degenerate faces interleaved (first, middle, last): a repeated
/// index, three collinear vertices, two distinct vertices at one position, and a quad of four
/// collinear vertices (two degenerate triangles after triangulation): 5 degenerate triangles.
const DEGENERATE_ADDED: usize = 5;

fn obj_with_degenerates(m: &MeshBuilder) -> String {
    let mut s = String::from("# the corner scene with degenerate faces mixed in\no test\n");
    for v in &m.verts {
        let _ = writeln!(s, "v {:?} {:?} {:?}", v.x, v.y, v.z);
    }
    let n = m.verts.len();
    // Extra vertices: three collinear on the floor, a copy of vertex 1, a fourth collinear one.
    for (x, y, z) in [(0.1, 0.1, 0.0), (0.2, 0.2, 0.0), (0.4, 0.4, 0.0)] {
        let _ = writeln!(s, "v {x:?} {y:?} {z:?}");
    }
    let v0 = m.verts[0];
    let _ = writeln!(s, "v {:?} {:?} {:?}", v0.x, v0.y, v0.z);
    let _ = writeln!(s, "v 0.8 0.8 0.0");
    let (c1, c2, c3, dup, c4) = (n + 1, n + 2, n + 3, n + 4, n + 5);
    let degenerate = [
        "f 1 1 2".to_string(),
        format!("f {c1} {c2} {c3}"),
        format!("f 1 {dup} 2"),
        format!("f {c1} {c2} {c3} {c4}"),
    ];
    let face = |t: &[u32; 3]| format!("f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1);
    let mid = m.tris.len() / 2;
    s.push_str(&degenerate[0]);
    s.push('\n');
    for (i, t) in m.tris.iter().enumerate() {
        if i == mid {
            s.push_str(&degenerate[1]);
            s.push('\n');
            s.push_str(&degenerate[2]);
            s.push('\n');
        }
        s.push_str(&face(t));
        s.push('\n');
    }
    s.push_str(&degenerate[3]);
    s.push('\n');
    s
}

#[test]
fn degenerate_triangles_are_dropped_counted_and_change_nothing() {
    let dir = tempdir();
    let mut checks = Checks::default();
    let case = known_cases()
        .iter()
        .find(|c| c.name == "corner")
        .expect("the corner case exists");
    let clean = dir.path().join("clean.obj");
    let dirty = dir.path().join("dirty.obj");
    case.mesh.write_obj(&clean);
    std::fs::write(&dirty, obj_with_degenerates(&case.mesh)).expect("writing dirty.obj");
    let points: Vec<(DVec3, DVec3)> = case.probes.iter().map(|p| (p.p, p.n)).collect();
    let csv = dir.path().join("points.csv");
    write_points(&csv, &points);

    // The library: same kept triangles (same corners, same order), same shift, 5 more dropped.
    let a = Mesh::load(&clean).unwrap_or_else(|e| panic!("{e}"));
    let b = Mesh::load(&dirty).unwrap_or_else(|e| panic!("{e}"));
    checks.truth(
        || {
            format!(
                "clean scene drops {} triangles, expected 0",
                a.stats.degenerate_dropped
            )
        },
        a.stats.degenerate_dropped == 0,
    );
    checks.truth(
        || {
            format!(
                "dirty scene drops {} triangles, expected {DEGENERATE_ADDED}",
                b.stats.degenerate_dropped
            )
        },
        b.stats.degenerate_dropped == DEGENERATE_ADDED,
    );
    checks.truth(
        || {
            format!(
                "triangles read: clean {}, dirty {}",
                a.stats.triangles_read, b.stats.triangles_read
            )
        },
        b.stats.triangles_read == a.stats.triangles_read + DEGENERATE_ADDED,
    );
    checks.truth(
        || {
            format!(
                "kept triangles: clean {}, dirty {}",
                a.triangle_count(),
                b.triangle_count()
            )
        },
        a.triangle_count() == b.triangle_count() && a.triangle_count() == case.mesh.tris.len(),
    );
    checks.truth(
        || format!("shift: clean {}, dirty {}", a.shift, b.shift),
        a.shift == b.shift,
    );
    if a.triangle_count() == b.triangle_count() {
        let same = (0..a.triangle_count()).all(|t| a.triangle(t) == b.triangle(t));
        checks.truth(
            || "kept triangles differ between clean and dirty scenes".into(),
            same,
        );
    }
    // In memory too.
    let mut soup = case.mesh.clone();
    let extra = [
        DVec3::new(0.1, 0.1, 0.0),
        DVec3::new(0.2, 0.2, 0.0),
        DVec3::new(0.4, 0.4, 0.0),
    ];
    let e: Vec<u32> = extra.iter().map(|&p| soup.vertex(p)).collect();
    let dup = soup.vertex(soup.verts[0]);
    soup.tri(0, 0, 1).tri(e[0], e[1], e[2]).tri(0, dup, 1);
    let m = soup.mesh();
    checks.truth(
        || {
            format!(
                "from_triangles drops {} triangles, expected 3",
                m.stats.degenerate_dropped
            )
        },
        m.stats.degenerate_dropped == 3 && m.triangle_count() == case.mesh.tris.len(),
    );

    for kind in backends() {
        for k in RHOS {
            let p = params(k, case.lmax, 1024, 3);
            let pa = patches(&a, &points);
            let pb = patches(&b, &points);
            let (ea, eb) = (trace(kind, &a, &pa, &p), trace(kind, &b, &pb, &p));
            checks.truth(
                || format!("{kind:?} lib rho {}: estimates differ with degenerate faces: {ea:?} vs {eb:?}", k.name()),
                ea == eb,
            );
            let mut extra = vec![
                "--lmax".to_string(),
                format!("{:?}", case.lmax),
                "--samples".into(),
                "1024".into(),
            ];
            extra.extend(k.cli_args(case.lmax));
            let (_, oa) = probe_cli_ok(&clean, &csv, kind, &extra);
            let (_, ob) = probe_cli_ok(&dirty, &csv, kind, &extra);
            checks.truth(
                || {
                    format!(
                        "{kind:?} CLI rho {}: stdout differs with degenerate faces:\n{}\nvs\n{}",
                        k.name(),
                        String::from_utf8_lossy(&oa.stdout),
                        String::from_utf8_lossy(&ob.stdout)
                    )
                },
                oa.stdout == ob.stdout,
            );
        }
    }
    checks.finish("degenerate_triangles_are_dropped_counted_and_change_nothing");
}
