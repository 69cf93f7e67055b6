//! Bad inputs: broken scenes, broken point files and out-of-range options, through the real CLI
//! (non-zero exit, a message on stderr starting `error:` that names the file and, where it can,
//! the line; nothing at all on stdout) and through the library (a typed error with the same
//! message, never a panic), on every backend.

use crate::common::*;
use glam::DVec3;
use obscurance::backend::{self, BackendKind};
use obscurance::bake::BakeParams;
use obscurance::model::Rho;
use obscurance::patch::read_points_csv;
use obscurance::sampling::Sampler;
use obscurance::scene::Mesh;
use std::ffi::OsString;
use std::path::{Path, PathBuf};

/// Run the CLI and check that it failed cleanly, mentioning every string of `must`.
fn expect_cli_error(checks: &mut Checks, label: &str, args: Vec<OsString>, must: &[String]) {
    let out = run_cli(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    checks.truth(
        || {
            format!(
                "{label}: exit status should be non-zero, got {} (stderr {err:?})",
                out.status
            )
        },
        !out.status.success(),
    );
    checks.truth(
        || {
            format!(
                "{label}: stdout should be empty, got {:?}",
                String::from_utf8_lossy(&out.stdout)
            )
        },
        out.stdout.is_empty(),
    );
    checks.truth(
        || format!("{label}: stderr should start with 'error:', got {err:?}"),
        err.starts_with("error:"),
    );
    for m in must {
        checks.truth(
            || format!("{label}: stderr should mention {m:?}, got {err:?}"),
            err.contains(m.as_str()),
        );
    }
    // The cause is said once: an error that both prints and chains its source shows it twice.
    checks.truth(
        || format!("{label}: stderr repeats the OS error: {err:?}"),
        err.matches("(os error").count() <= 1,
    );
}

/// `probe SCENE --points POINTS --backend B --samples 64 <extra>`, where `extra` may override
/// `--backend` and `--samples`.
fn probe_args(scene: &Path, points: &Path, kind: BackendKind, extra: &[&str]) -> Vec<OsString> {
    let mut v: Vec<OsString> = vec![
        "probe".into(),
        scene.into(),
        "--points".into(),
        points.into(),
    ];
    if !extra.contains(&"--backend") {
        v.extend(["--backend".into(), backend_name(kind).into()]);
    }
    if !extra.contains(&"--samples") {
        v.extend(["--samples".into(), "64".into()]);
    }
    v.extend(extra.iter().map(OsString::from));
    v
}

/// Check that a library error mentions every string of `must`.
fn expect_lib_error<T: std::fmt::Debug>(
    checks: &mut Checks,
    label: &str,
    r: Result<T, obscurance::Error>,
    must: &[String],
) {
    match r {
        Ok(v) => checks.truth(|| format!("{label}: the library accepted it: {v:?}"), false),
        Err(e) => {
            let msg = e.to_string();
            for m in must {
                checks.truth(
                    || format!("{label}: library error should mention {m:?}, got {msg:?}"),
                    msg.contains(m.as_str()),
                );
            }
        }
    }
}

/// `n` bytes that are not UTF-8, JSON or glTF.
fn junk(n: usize, key: u64) -> Vec<u8> {
    let mut v = vec![0xff, 0xfe, 0x00, 0x81];
    v.extend((0..n).map(|i| (unit_hash(key, i as u64) * 256.0) as u8));
    v
}

/// A good scene and a good points file, so each bad input is the only thing wrong.
fn good_inputs(dir: &Path) -> (PathBuf, PathBuf) {
    let scene = dir.join("good.obj");
    ceiling_case(0.5).mesh.write_obj(&scene);
    let points = dir.join("good.csv");
    write_points(
        &points,
        &[
            (DVec3::ZERO, DVec3::Z),
            (DVec3::new(0.3, 0.1, 0.0), DVec3::Z),
        ],
    );
    (scene, points)
}

/// A broken scene file: its name, content (`None`: not created, or a directory if `directory`)
/// and what the message must mention besides the file name.
struct BadScene {
    name: &'static str,
    content: Option<Vec<u8>>,
    directory: bool,
    must: Vec<&'static str>,
}

fn bad_scenes() -> Vec<BadScene> {
    let text = |s: &str| Some(s.as_bytes().to_vec());
    let tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";
    let mut fake_glb = b"glTF".to_vec();
    fake_glb.extend_from_slice(&2u32.to_le_bytes());
    fake_glb.extend_from_slice(&1000u32.to_le_bytes());
    fake_glb.extend(junk(200, 3));
    let nan_gltf = gltf_json(
        &[
            [0.0, 0.0, 0.0],
            [f32::NAN, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
        ],
        &[0, 1, 2, 0, 2, 3],
        serde_json::json!([{"mesh": 0}]),
        &[0],
    );
    let index_gltf = gltf_json(
        &UNIT_SQUARE,
        &[0, 1, 2, 0, 2, 7],
        serde_json::json!([{"mesh": 0}]),
        &[0],
    );
    let b = |name, content, must| BadScene {
        name,
        content,
        directory: false,
        must,
    };
    vec![
        b("missing.obj", None, vec![]),
        BadScene {
            name: "a-directory.obj",
            content: None,
            directory: true,
            must: vec!["directory"],
        },
        b("scene.xyz", text(tri), vec!["xyz"]),
        b("garbage.obj", Some(junk(4096, 1)), vec![]),
        b("junk.glb", Some(junk(4096, 2)), vec![]),
        b("fake-header.glb", Some(fake_glb), vec![]),
        b("junk.gltf", text("{ \"asset\": not json"), vec![]),
        b("empty.obj", Some(Vec::new()), vec![]),
        b("comments-only.obj", text("# nothing here\n\n"), vec![]),
        b("no-faces.obj", text("v 0 0 0\nv 1 0 0\nv 0 1 0\n"), vec![]),
        b(
            "nan.obj",
            text("# a NaN vertex\nv 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n"),
            vec!["nan.obj:3:"],
        ),
        b(
            "inf.obj",
            text("# an infinite vertex\nv 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n"),
            vec!["inf.obj:3:"],
        ),
        b(
            "neg-inf.obj",
            text("v 0 0 0\nv 1 0 0\nv 0 -inf 0\nf 1 2 3\n"),
            vec!["neg-inf.obj:3:"],
        ),
        b(
            "huge.obj",
            text("v 0 0 0\nv 1e400 0 0\nv 0 1 0\nf 1 2 3\n"),
            vec!["huge.obj:2:"],
        ),
        b(
            "bad-index.obj",
            text("# 3 vertices\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"),
            vec!["bad-index.obj:5:", "9", "3 vertices"],
        ),
        b(
            "zero-index.obj",
            text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n"),
            vec!["zero-index.obj:4:"],
        ),
        b(
            "neg-index.obj",
            text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -1 -2 -7\n"),
            vec!["neg-index.obj:4:"],
        ),
        b(
            "short-vertex.obj",
            text("v 0 0 0\nv 1 0\nv 0 1 0\nf 1 2 3\n"),
            vec!["short-vertex.obj:2:"],
        ),
        b(
            "text-vertex.obj",
            text("v 0 0 0\nv 1 zero 0\nv 0 1 0\nf 1 2 3\n"),
            vec!["text-vertex.obj:2:"],
        ),
        b(
            "short-face.obj",
            text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf\n"),
            vec!["short-face.obj:4:"],
        ),
        // A two-vertex `f` is an edge (pybullet writes them): no triangle, so a scene of
        // edges only has none.
        b(
            "edge-only.obj",
            text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n"),
            vec!["edge-only.obj", "no triangles"],
        ),
        b(
            "only-degenerate.obj",
            text("v 0 0 0\nv 1 1 1\nv 2 2 2\nv 0 0 0\nf 1 2 3\nf 1 1 2\nf 1 4 2\n"),
            vec!["degenerate"],
        ),
        b("nan.gltf", Some(nan_gltf.into_bytes()), vec![]),
        b("bad-index.gltf", Some(index_gltf.into_bytes()), vec![]),
    ]
}

fn write_bad_scene(dir: &Path, s: &BadScene) -> PathBuf {
    let path = dir.join(s.name);
    if s.directory {
        std::fs::create_dir(&path).expect("creating a directory");
    } else if let Some(c) = &s.content {
        std::fs::write(&path, c).expect("writing a bad scene");
    }
    path
}

#[test]
fn bad_scenes_fail_cleanly() {
    let dir = tempdir();
    let (_, points) = good_inputs(dir.path());
    let mut checks = Checks::default();
    for s in bad_scenes() {
        let path = write_bad_scene(dir.path(), &s);
        let mut must: Vec<String> = vec![s.name.to_string()];
        must.extend(s.must.iter().map(|m| m.to_string()));
        expect_lib_error(
            &mut checks,
            &format!("library, scene {}", s.name),
            Mesh::load(&path),
            &must,
        );
        for kind in backends() {
            let label = format!("{kind:?} CLI, scene {}", s.name);
            expect_cli_error(
                &mut checks,
                &label,
                probe_args(&path, &points, kind, &["--lmax", "1"]),
                &must,
            );
        }
    }
    // In memory: no triangles, non-finite vertices, an index out of range, only degenerate.
    let tri = vec![DVec3::ZERO, DVec3::X, DVec3::Y];
    for (label, pos, tris) in [
        ("from_triangles: no triangles", tri.clone(), vec![]),
        (
            "from_triangles: NaN vertex",
            vec![DVec3::ZERO, DVec3::new(f64::NAN, 0.0, 0.0), DVec3::Y],
            vec![[0, 1, 2]],
        ),
        (
            "from_triangles: inf vertex",
            vec![DVec3::ZERO, DVec3::new(0.0, f64::INFINITY, 0.0), DVec3::Y],
            vec![[0, 1, 2]],
        ),
        (
            "from_triangles: index out of range",
            tri.clone(),
            vec![[0, 1, 9]],
        ),
        (
            "from_triangles: only degenerate",
            tri.clone(),
            vec![[0, 0, 1], [1, 2, 2]],
        ),
    ] {
        expect_lib_error(&mut checks, label, Mesh::from_triangles(pos, tris), &[]);
    }
    checks.finish("bad_scenes_fail_cleanly");
}

#[test]
fn bad_points_fail_cleanly() {
    let dir = tempdir();
    let (scene, _) = good_inputs(dir.path());
    let mesh = Mesh::load(&scene).unwrap_or_else(|e| panic!("{e}"));
    let h = "x,y,z,nx,ny,nz\n";
    let cases: Vec<(&str, Option<String>, Vec<&str>)> = vec![
        ("missing.csv", None, vec![]),
        (
            "nan.csv",
            Some(format!("{h}0,0,0,0,0,1\n0.1,nan,0,0,0,1\n")),
            vec!["nan.csv:3:"],
        ),
        (
            "inf.csv",
            Some(format!("{h}0,0,0,0,0,inf\n")),
            vec!["inf.csv:2:"],
        ),
        (
            "zero-normal.csv",
            Some(format!("{h}0,0,0,0,0,0\n")),
            vec!["zero-normal.csv:2:", "normal"],
        ),
        (
            "short-row.csv",
            Some(format!("{h}0,0,0,0,0,1\n0.1,0,0,0,0\n")),
            vec!["short-row.csv:3:"],
        ),
        (
            "text.csv",
            Some(format!("{h}0,zero,0,0,0,1\n")),
            vec!["text.csv:2:", "zero"],
        ),
        (
            "empty-field.csv",
            Some(format!("{h}0,,0,0,0,1\n")),
            vec!["empty-field.csv:2:"],
        ),
        (
            "no-nz.csv",
            Some("x,y,z,nx,ny\n0,0,0,0,0\n".to_string()),
            vec!["no-nz.csv:1:", "nz"],
        ),
        ("empty.csv", Some(String::new()), vec![]),
        ("header-only.csv", Some(h.to_string()), vec![]),
        (
            "binary.csv",
            Some(String::from_utf8_lossy(&junk(512, 9)).into_owned()),
            vec![],
        ),
    ];
    let mut checks = Checks::default();
    for (name, content, extra) in cases {
        let path = dir.path().join(name);
        if let Some(c) = content {
            std::fs::write(&path, c).expect("writing a bad points file");
        }
        let mut must = vec![name.to_string()];
        must.extend(extra.iter().map(|m| m.to_string()));
        expect_lib_error(
            &mut checks,
            &format!("library, points {name}"),
            read_points_csv(&path, &mesh),
            &must,
        );
        for kind in backends() {
            let label = format!("{kind:?} CLI, points {name}");
            expect_cli_error(
                &mut checks,
                &label,
                probe_args(&scene, &path, kind, &["--lmax", "1"]),
                &must,
            );
        }
    }
    // A directory as the points file.
    let d = dir.path().join("points-dir.csv");
    std::fs::create_dir(&d).expect("creating a directory");
    let must = vec!["points-dir.csv".to_string()];
    expect_lib_error(
        &mut checks,
        "library, points directory",
        read_points_csv(&d, &mesh),
        &must,
    );
    for kind in backends() {
        let label = format!("{kind:?} CLI, points directory");
        expect_cli_error(
            &mut checks,
            &label,
            probe_args(&scene, &d, kind, &["--lmax", "1"]),
            &must,
        );
    }
    checks.finish("bad_points_fail_cleanly");
}

#[test]
fn bad_options_fail_cleanly() {
    let dir = tempdir();
    let (scene, points) = good_inputs(dir.path());
    let mut checks = Checks::default();
    // (options, what the message must mention); an empty list: clap's own error suffices.
    let mut cases: Vec<(Vec<&str>, Vec<&str>)> = vec![
        (vec!["--lmax", "0"], vec!["--lmax"]),
        (vec!["--lmax=-1"], vec!["--lmax"]),
        (vec!["--lmax", "-1"], vec![]),
        (vec!["--lmax", "nan"], vec!["--lmax"]),
        (vec!["--lmax", "inf"], vec!["--lmax"]),
        (vec!["--lmax", "one"], vec!["one"]),
        (vec!["--lmax", "1", "--samples", "0"], vec!["--samples"]),
        (vec!["--lmax", "1", "--samples", "many"], vec!["many"]),
        (
            vec!["--lmax", "1", "--rho", "bogus"],
            vec!["--rho", "bogus"],
        ),
        (vec!["--lmax", "1", "--rho", "exp"], vec!["--tau"]),
        (
            vec!["--lmax", "1", "--rho", "exp", "--tau", "0"],
            vec!["--tau"],
        ),
        (
            vec!["--lmax", "1", "--rho", "exp", "--tau=-1"],
            vec!["--tau"],
        ),
        (
            vec!["--lmax", "1", "--rho", "exp", "--tau", "nan"],
            vec!["--tau"],
        ),
        (
            vec!["--lmax", "1", "--sampler", "bogus"],
            vec!["--sampler", "bogus"],
        ),
    ];
    if !backend::available().contains(&BackendKind::Embree) {
        cases.push((vec!["--lmax", "1", "--backend", "embree"], vec!["Embree"]));
    }
    for kind in backends() {
        for (opts, must) in &cases {
            let must: Vec<String> = must.iter().map(|m| m.to_string()).collect();
            let label = format!("{kind:?} CLI, options {opts:?}");
            expect_cli_error(
                &mut checks,
                &label,
                probe_args(&scene, &points, kind, opts),
                &must,
            );
        }
    }
    expect_cli_error(
        &mut checks,
        "CLI, --backend bogus",
        probe_args(
            &scene,
            &points,
            BackendKind::Bvh,
            &["--lmax", "1", "--backend", "bogus"],
        ),
        &["--backend".to_string(), "bogus".to_string()],
    );
    // Options are checked before any work: a bad option wins over a missing scene.
    let missing = dir.path().join("missing.obj");
    expect_cli_error(
        &mut checks,
        "CLI, --lmax 0 with a missing scene",
        probe_args(&missing, &points, BackendKind::Bvh, &["--lmax", "0"]),
        &["--lmax".to_string()],
    );

    // The library: the same checks are typed errors.
    let ok = BakeParams {
        lmax: Some(1.0),
        ..BakeParams::production()
    };
    checks.truth(
        || format!("valid params rejected: {:?}", ok.validate()),
        ok.validate().is_ok(),
    );
    for lmax in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let p = BakeParams {
            lmax: Some(lmax),
            ..ok.clone()
        };
        expect_lib_error(
            &mut checks,
            &format!("library lmax {lmax}"),
            p.validate(),
            &["lmax".to_string()],
        );
    }
    let p = BakeParams {
        samples: 0,
        ..ok.clone()
    };
    expect_lib_error(
        &mut checks,
        "library samples 0",
        p.validate(),
        &["samples".to_string()],
    );
    for tau in [0.0, -1.0, f64::NAN] {
        let p = BakeParams {
            rho: Rho::Exp { tau },
            ..ok.clone()
        };
        expect_lib_error(
            &mut checks,
            &format!("library tau {tau}"),
            p.validate(),
            &["tau".to_string()],
        );
        expect_lib_error(
            &mut checks,
            &format!("Rho::parse exp {tau}"),
            Rho::parse("exp", Some(tau)),
            &["tau".to_string()],
        );
    }
    expect_lib_error(
        &mut checks,
        "Rho::parse exp without tau",
        Rho::parse("exp", None),
        &["tau".to_string()],
    );
    expect_lib_error(
        &mut checks,
        "Rho::parse bogus",
        Rho::parse("bogus", None),
        &["bogus".to_string()],
    );
    expect_lib_error(
        &mut checks,
        "BackendKind::parse bogus",
        BackendKind::parse("bogus"),
        &["bogus".to_string()],
    );
    checks.truth(
        || "Sampler::parse accepted 'bogus'".into(),
        Sampler::parse("bogus").is_none(),
    );
    // trace_patches itself refuses invalid parameters (no panic, no result).
    let mesh = Mesh::load(&scene).unwrap_or_else(|e| panic!("{e}"));
    let pts = patches(&mesh, &[(DVec3::ZERO, DVec3::Z)]);
    for kind in backends() {
        let tracer = obscurance::backend::build(kind, &mesh).unwrap_or_else(|e| panic!("{e}"));
        for bad in [
            BakeParams {
                lmax: Some(0.0),
                ..ok.clone()
            },
            BakeParams {
                samples: 0,
                ..ok.clone()
            },
        ] {
            let r = obscurance::bake::trace_patches(
                tracer.as_ref(),
                &mesh,
                &pts,
                &bad,
                &Default::default(),
            )
            .map(|o| o.estimates);
            expect_lib_error(
                &mut checks,
                &format!("{kind:?} trace_patches with {bad:?}"),
                r,
                &[],
            );
        }
    }
    if !backend::available().contains(&BackendKind::Embree) {
        expect_lib_error(
            &mut checks,
            "building Embree in a build without it",
            obscurance::backend::build(BackendKind::Embree, &mesh).map(|b| b.name()),
            &["Embree".to_string()],
        );
    }
    checks.finish("bad_options_fail_cleanly");
}
