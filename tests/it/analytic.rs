//! Known answers: ceilings (closed forms), domes (w = ρ(R)), an open plane, a closed box, a wall
//! and a corner (2-D quadrature), for every ρ and every backend, through the library and the
//! real CLI; and a glTF scene whose instanced, transformed copies must form the ceiling.

use crate::common::*;
use glam::DVec3;
use obscurance::scene::Mesh;

/// The references themselves: the 2-D quadrature against the ceiling's closed forms, and the
/// 1-D quadrature against them too, so a wrong reference cannot hide a wrong baker.
#[test]
fn references_agree_with_closed_forms() {
    let mut checks = Checks::default();
    for a in [0.3, 0.5, 0.8] {
        // Wide enough to be infinite for a point at the origin.
        let ceiling = Rect::new(2, a, [-5.0, -5.0], [5.0, 5.0]);
        let quad = rects_reference(DVec3::ZERO, DVec3::Z, &[ceiling], 1.0);
        for k in RHOS {
            let closed = ceiling_reference(k, a);
            checks.close(
                || format!("2-D quadrature, ceiling a={a}, rho {}", k.name()),
                closed,
                quad[k.index()],
                1e-3,
            );
            if k != RhoKind::Exp {
                checks.close(
                    || format!("1-D quadrature, ceiling a={a}, rho {}", k.name()),
                    closed,
                    ceiling_1d(k, a),
                    1e-5,
                );
            }
        }
    }
    // A wall has no closed form, but its limits are known: at d → 0 it blocks half the
    // (cosine-weighted) hemisphere at L → 0, so w(step) → 1/2; at d = L_max nothing counts.
    let near = rects_reference(
        DVec3::ZERO,
        DVec3::Z,
        &[Rect::new(0, 1e-9, [-5.0, 0.0], [5.0, 5.0])],
        1.0,
    );
    checks.close(|| "wall at d→0, step".into(), 0.5, near[0], 1e-3);
    let far = rects_reference(
        DVec3::ZERO,
        DVec3::Z,
        &[Rect::new(0, 1.0, [-5.0, 0.0], [5.0, 5.0])],
        1.0,
    );
    checks.close(|| "wall at d=L_max, step".into(), 1.0, far[0], 1e-9);
    // The wall, corner and box references are converged: halving the grid moves them little.
    for c in known_cases().iter().filter(|c| !c.rects.is_empty()) {
        for p in &c.probes {
            let coarse = rects_quadrature(p.p, p.n, &c.rects, c.lmax, 400, 800);
            for k in RHOS {
                let what = || {
                    format!(
                        "{} [{}] rho {}: 400×800 vs 800×1600 quadrature",
                        c.name,
                        p.label,
                        k.name()
                    )
                };
                checks.close(what, p.expected[k.index()], coarse[k.index()], 5e-4);
            }
        }
    }
    checks.finish("references_agree_with_closed_forms");
}

fn known_answers(via: Via) {
    let dir = tempdir();
    let mut checks = Checks::default();
    for kind in backends() {
        for case in known_cases() {
            let got = run_case(
                case,
                &Xf::identity(),
                kind,
                via,
                KNOWN_SAMPLES,
                0,
                dir.path(),
            );
            check_known(&mut checks, case, &got, &format!("{kind:?} {via:?}"));
        }
    }
    checks.finish(&format!("known answers via {via:?}"));
}

#[test]
fn known_answers_library() {
    known_answers(Via::Lib);
}

#[test]
fn known_answers_cli() {
    known_answers(Via::Cli);
}

/// An open plane has no hit at all: any ray re-hitting the floor it leaves (a point on a
/// vertex or a shared edge is the hard case) would show as w < 1.
#[test]
fn open_plane_has_no_self_hits() {
    let dir = tempdir();
    let mut checks = Checks::default();
    let case = known_cases()
        .iter()
        .find(|c| c.name == "open plane")
        .expect("the open-plane case exists");
    for kind in backends() {
        for via in [Via::Lib, Via::Cli] {
            let got = run_case(
                case,
                &Xf::identity(),
                kind,
                via,
                KNOWN_SAMPLES,
                0,
                dir.path(),
            );
            for (probe, g) in case.probes.iter().zip(&got) {
                for k in RHOS {
                    let (w, se) = g[k.index()];
                    checks.close(
                        || {
                            format!(
                                "{kind:?} {via:?} open plane [{}] rho {}",
                                probe.label,
                                k.name()
                            )
                        },
                        1.0,
                        w,
                        1e-12,
                    );
                    checks.close(
                        || {
                            format!(
                                "{kind:?} {via:?} open plane [{}] rho {} stderr",
                                probe.label,
                                k.name()
                            )
                        },
                        0.0,
                        se,
                        1e-12,
                    );
                }
            }
        }
    }
    checks.finish("open_plane_has_no_self_hits");
}

/// A .gltf with one unit-square mesh instanced three times: once scaled into the floor, twice
/// (a matrix node and a TRS node with a rotation) as the two halves of a ceiling, under a parent
/// node whose translation alone lifts them to height h.
fn write_instanced_gltf(path: &std::path::Path, h: f64) {
    let nodes = serde_json::json!([
        {"name": "floor", "mesh": 0, "scale": [4.0, 4.0, 1.0], "translation": [-2.0, -2.0, 0.0]},
        {"name": "ceiling", "translation": [0.0, 0.0, h], "children": [2, 3]},
        {"name": "west half", "mesh": 0,
         "matrix": [3.0, 0.0, 0.0, 0.0,  0.0, 6.0, 0.0, 0.0,  0.0, 0.0, 1.0, 0.0,  -3.0, -3.0, 0.0, 1.0]},
        {"name": "east half", "mesh": 0, "rotation": [0.0, 0.0, 1.0, 0.0],
         "scale": [3.0, 6.0, 1.0], "translation": [3.0, 3.0, 0.0]}
    ]);
    let text = gltf_json(&UNIT_SQUARE, &[0, 1, 2, 0, 2, 3], nodes, &[0, 1]);
    std::fs::write(path, text).unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
}

#[test]
fn gltf_instances_and_node_transforms_occlude() {
    let dir = tempdir();
    let a = 0.5;
    let lmax = 1.0;
    let scene = dir.path().join("instanced.gltf");
    write_instanced_gltf(&scene, a * lmax);
    let points: Vec<(DVec3, DVec3)> = [(0.0, 0.0), (0.3, -0.2), (-0.4, 0.5)]
        .iter()
        .map(|&(x, y)| (DVec3::new(x, y, 0.0), DVec3::Z))
        .collect();
    let csv = dir.path().join("points.csv");
    write_points(&csv, &points);

    let mut checks = Checks::default();
    let mesh = Mesh::load(&scene).unwrap_or_else(|e| panic!("loading the instanced glTF: {e}"));
    checks.truth(
        || {
            format!(
                "3 instances × 2 triangles expected, got {}",
                mesh.triangle_count()
            )
        },
        mesh.triangle_count() == 6,
    );
    let lo = mesh.to_file(mesh.bounds_min);
    let hi = mesh.to_file(mesh.bounds_max);
    for (what, got, want) in [
        ("min x", lo.x, -3.0),
        ("max x", hi.x, 3.0),
        ("min y", lo.y, -3.0),
        ("max y", hi.y, 3.0),
        ("min z", lo.z, 0.0),
        ("max z", hi.z, a * lmax),
    ] {
        checks.close(|| format!("glTF bounds {what}"), want, got, 1e-6);
    }
    let pts = patches(&mesh, &points);
    for kind in backends() {
        for k in RHOS {
            let want = ceiling_reference(k, a);
            let est = trace(kind, &mesh, &pts, &params(k, lmax, KNOWN_SAMPLES, 0));
            let mut extra = vec![
                "--lmax".to_string(),
                format!("{lmax:?}"),
                "--samples".into(),
                KNOWN_SAMPLES.to_string(),
            ];
            extra.extend(k.cli_args(lmax));
            let (cli, _) = probe_cli_ok(&scene, &csv, kind, &extra);
            for (i, (p, _)) in points.iter().enumerate() {
                checks.close(
                    || format!("{kind:?} lib glTF ceiling at {p}, rho {}", k.name()),
                    want,
                    est[i].w,
                    TOL,
                );
                checks.close(
                    || format!("{kind:?} CLI glTF ceiling at {p}, rho {}", k.name()),
                    want,
                    cli.w[i],
                    TOL,
                );
            }
        }
    }
    checks.finish("gltf_instances_and_node_transforms_occlude");
}
