//! The full model, eq. (5)–(6), on scenes whose w is known, so I(P) is exact: through the
//! library and `probe --lights`, on every backend. Also relighting from the cache, the skips,
//! and bad light files.

use crate::common::{MeshBuilder, Rect, backend_name, backends, run_cli, write_points};
use glam::DVec3;
use obscurance::backend::{self, BackendKind};
use obscurance::bake::{self, BakeParams, Control};
use obscurance::model::Rho;
use obscurance::model::light::{Light, LightKind, Lights};
use std::path::{Path, PathBuf};

const P: DVec3 = DVec3::new(0.3, 0.2, 0.0);
const LMAX: f64 = 1.0;

/// An open floor ([-50, 50]², far wider than L_max and than the lights' offsets), with an
/// optional small square occluder at height `z` above P.
fn floor(occluder_at: Option<f64>) -> MeshBuilder {
    let mut m = MeshBuilder::new();
    m.rect(Rect::new(2, 0.0, [-50.0, -50.0], [50.0, 50.0]), [4, 4]);
    if let Some(z) = occluder_at {
        m.rect(
            Rect::new(2, z, [P.x - 0.1, P.y - 0.1], [P.x + 0.1, P.y + 0.1]),
            [1, 1],
        );
    }
    m
}

fn point(pos: DVec3, i: [f64; 3]) -> Light {
    Light {
        kind: LightKind::Point(pos),
        intensity: i,
    }
}

fn toml(l: &Lights) -> String {
    let mut s = format!("ambient = {:?}\nbeta = {:?}\n", l.ambient, l.beta);
    for light in &l.lights {
        match light.kind {
            LightKind::Point(p) => {
                s += &format!(
                    "[[light]]\nposition = {:?}\nintensity = {:?}\n",
                    p.to_array(),
                    light.intensity
                )
            }
            LightKind::Directional(d) => {
                s += &format!(
                    "[[light]]\ntype = \"directional\"\ndirection = {:?}\nintensity = {:?}\n",
                    d.to_array(),
                    light.intensity
                )
            }
        }
    }
    s
}

/// I(P) by eq. (5)–(6) with w = 1 and the given visibility δ per light.
fn expected(l: &Lights, delta: &[f64]) -> [f64; 3] {
    let mut i_s = [0.0; 3];
    for (light, d) in l.lights.iter().zip(delta) {
        let LightKind::Point(pos) = light.kind else {
            unreachable!()
        };
        let v = pos - P;
        let cos = v.z / v.length();
        if cos <= 0.0 {
            continue;
        }
        for (i, &ic) in i_s.iter_mut().zip(&light.intensity) {
            *i += d * ic * cos / v.length_squared();
        }
    }
    [0, 1, 2].map(|c| (l.ambient[c] + i_s[c]) + i_s[c])
}

/// The lit result at P through the library and through `probe --lights`, for one backend.
fn lit(
    mesh_b: &MeshBuilder,
    lights: &Lights,
    kind: BackendKind,
    dir: &Path,
) -> ([f64; 3], [f64; 3], f64) {
    let mesh = mesh_b.mesh();
    let params = BakeParams {
        lmax: Some(LMAX),
        rho: Rho::Linear,
        samples: 256,
        ..BakeParams::production()
    };
    let patches = vec![obscurance::patch::Patch {
        position: mesh.to_local(P),
        normal: glam::Vec3::Z,
        tri: None,
    }];
    let tracer = backend::build(kind, &mesh).expect("backend");
    let c = Control::default();
    let traced = bake::trace_patches(tracer.as_ref(), &mesh, &patches, &params, &c).expect("trace");
    let w: Vec<f32> = traced.estimates.iter().map(|e| e.w as f32).collect();
    let (rgb, _) = bake::light_patches(tracer.as_ref(), &mesh, &patches, &w, lights, &params, &c)
        .expect("light");
    let scene = dir.join("scene.obj");
    mesh_b.write_obj(&scene);
    let pts = dir.join("p.csv");
    write_points(&pts, &[(P, DVec3::Z)]);
    let lf = dir.join("lights.toml");
    std::fs::write(&lf, toml(lights)).expect("write lights");
    let out = run_cli([
        "probe".into(),
        scene.into_os_string(),
        "--points".into(),
        pts.into_os_string(),
        "--lights".into(),
        lf.into_os_string(),
        "--lmax".into(),
        "1".into(),
        "--samples".into(),
        "256".into(),
        "--backend".into(),
        backend_name(kind).into(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let csv = crate::common::parse_probe_csv(&out.stdout).expect("csv");
    let cli = csv.rgb.expect("probe --lights prints r,g,b")[0];
    (rgb[0].map(f64::from), cli, traced.estimates[0].w)
}

fn check(name: &str, mesh: &MeshBuilder, lights: &Lights, delta: &[f64]) {
    let want = expected(lights, delta);
    for kind in backends() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (lib, cli, w) = lit(mesh, lights, kind, dir.path());
        assert_eq!(
            w, 1.0,
            "{name} on {kind:?}: the open floor must have w = 1 exactly"
        );
        for c in 0..3 {
            let tol = 1e-5 * want[c].abs().max(1e-3);
            assert!(
                (lib[c] - want[c]).abs() <= tol,
                "{name} on {kind:?}, channel {c}: library {} vs {}",
                lib[c],
                want[c]
            );
            assert!(
                (cli[c] - want[c]).abs() <= tol,
                "{name} on {kind:?}, channel {c}: CLI {} vs {}",
                cli[c],
                want[c]
            );
        }
    }
}

#[test]
fn overhead_light_on_an_open_floor() {
    let h = 2.0;
    let lights = Lights {
        ambient: [0.2, 0.1, 0.05],
        beta: 0.0,
        lights: vec![point(P + DVec3::Z * h, [4.0, 2.0, 1.0])],
    };
    // I = (I_A + I/H²) + I/H².
    let want = expected(&lights, &[1.0]);
    for (c, &want_c) in want.iter().enumerate() {
        let i = lights.lights[0].intensity[c] / (h * h);
        assert!((want_c - ((lights.ambient[c] + i) + i)).abs() < 1e-12);
    }
    check("overhead", &floor(None), &lights, &[1.0]);
}

#[test]
fn light_offset_sideways() {
    // cos α = H/r, r² = x² + H².
    let lights = Lights {
        ambient: [0.1; 3],
        beta: 0.0,
        lights: vec![point(P + DVec3::new(1.5, 0.0, 2.0), [5.0; 3])],
    };
    let (x, h): (f64, f64) = (1.5, 2.0);
    let r2 = x * x + h * h;
    let i = 5.0 * (h / r2.sqrt()) / r2;
    assert!((expected(&lights, &[1.0])[0] - (0.1 + 2.0 * i)).abs() < 1e-12);
    check("sideways", &floor(None), &lights, &[1.0]);
}

#[test]
fn occluder_above_lmax_shadows_the_light_but_not_w() {
    // The occluder at 2 L_max cannot change w = 1, but it hides the light at 3 L_max.
    for beta in [0.0, 0.3] {
        let lights = Lights {
            ambient: [0.2; 3],
            beta,
            lights: vec![point(P + DVec3::Z * 3.0, [9.0, 4.5, 1.0])],
        };
        check(
            &format!("occluded, beta {beta}"),
            &floor(Some(2.0 * LMAX)),
            &lights,
            &[beta],
        );
    }
}

#[test]
fn two_coloured_lights_add_per_channel() {
    let lights = Lights {
        ambient: [0.0; 3],
        beta: 0.0,
        lights: vec![
            point(P + DVec3::new(0.0, 0.0, 1.0), [1.0, 0.0, 0.0]),
            point(P + DVec3::new(-1.0, 0.5, 2.0), [0.0, 0.0, 2.0]),
        ],
    };
    let want = expected(&lights, &[1.0, 1.0]);
    assert!(want[0] > 0.0 && want[1] == 0.0 && want[2] > 0.0);
    check("two lights", &floor(None), &lights, &[1.0, 1.0]);
}

#[test]
fn light_below_the_floor_contributes_nothing() {
    let lights = Lights {
        ambient: [0.25, 0.5, 0.75],
        beta: 0.5,
        lights: vec![point(P - DVec3::Z, [100.0; 3])],
    };
    assert_eq!(expected(&lights, &[1.0]), [0.25, 0.5, 0.75]);
    check("below", &floor(None), &lights, &[1.0]);
}

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

fn bake_cli(scene: &Path, out: &Path, extra: &[&str]) {
    let mut args = vec![
        "bake".into(),
        scene.as_os_str().to_owned(),
        "-o".into(),
        out.as_os_str().to_owned(),
        "--quiet".into(),
    ];
    args.extend(extra.iter().map(|s| s.into()));
    let o = run_cli(args);
    assert!(
        o.status.success(),
        "bake {extra:?} failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

fn report(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("report.json")).expect("report.json");
    serde_json::from_str(&text).expect("report.json parses")
}

const CORNELL_LIGHTS: &str = "ambient = [0.2, 0.2, 0.2]\nbeta = 0.3\n[[light]]\nposition = [0.0, 0.9, 0.0]\nintensity = [0.5, 0.45, 0.4]\n[[light]]\nposition = [-0.8, 0.3, 0.9]\nintensity = [0.1, 0.1, 0.3]\n";

#[test]
fn relight_from_the_cache_equals_bake_with_lights() {
    let dir = tempfile::tempdir().expect("tempdir");
    let lf = dir.path().join("lights.toml");
    std::fs::write(&lf, CORNELL_LIGHTS).expect("lights");
    let lfs = lf.to_str().expect("utf-8 path");
    for (scene, mode) in [
        ("scenes/cornell-box.obj", &["--lightmap", "32"][..]),
        ("scenes/cornell-box.obj", &["--per-vertex"][..]),
    ] {
        let (lit, plain, relit) = (
            dir.path().join("lit"),
            dir.path().join("plain"),
            dir.path().join("relit"),
        );
        let common = [mode, &["--samples", "32", "--lmax", "0.5"]].concat();
        bake_cli(
            &repo(scene),
            &lit,
            &[&common[..], &["--lights", lfs]].concat(),
        );
        bake_cli(&repo(scene), &plain, &common);
        let o = run_cli([
            "relight".into(),
            plain.join("obscurance.cache").into_os_string(),
            "--lights".into(),
            lf.clone().into_os_string(),
            "-o".into(),
            relit.clone().into_os_string(),
        ]);
        assert!(
            o.status.success(),
            "relight: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let r = report(&relit);
        assert_eq!(r["rays_traced"], 0, "relight traces no obscurance rays");
        assert!(r["shadow"]["shadow_rays"].as_u64().unwrap_or(0) > 0);
        let files: Vec<String> = report(&lit)["outputs"]
            .as_array()
            .expect("outputs")
            .iter()
            .map(|v| v.as_str().unwrap_or("").to_string())
            .collect();
        assert_eq!(
            files,
            r["outputs"]
                .as_array()
                .expect("outputs")
                .iter()
                .map(|v| v.as_str().unwrap_or("").to_string())
                .collect::<Vec<_>>()
        );
        for f in files.iter().filter(|f| *f != "report.json") {
            let a = std::fs::read(lit.join(f)).expect("lit file");
            let b = std::fs::read(relit.join(f)).expect("relit file");
            assert!(
                a == b,
                "{scene} {mode:?}: {f} differs between bake --lights and relight"
            );
        }
        for f in ["lightmap.exr", "vertices.csv"] {
            if lit.join(f).exists() {
                assert!(
                    std::fs::read(lit.join(f)).expect("f")
                        != std::fs::read(plain.join(f)).expect("f"),
                    "{f} must carry the lit result"
                );
            }
        }
    }
}

#[test]
fn relight_refuses_a_changed_scene_and_a_corrupt_cache() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = dir.path().join("s.obj");
    floor(Some(0.5)).write_obj(&scene);
    let out = dir.path().join("o");
    bake_cli(&scene, &out, &["--per-vertex", "--samples", "16"]);
    let lf = dir.path().join("l.toml");
    std::fs::write(&lf, CORNELL_LIGHTS).expect("lights");
    let relight = |cache: &Path| {
        run_cli([
            "relight".into(),
            cache.as_os_str().to_owned(),
            "--lights".into(),
            lf.clone().into_os_string(),
            "-o".into(),
            dir.path().join("r").into_os_string(),
        ])
    };
    let cache = out.join("obscurance.cache");
    let mut bytes = std::fs::read(&cache).expect("cache");
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    let bad = dir.path().join("bad.cache");
    std::fs::write(&bad, &bytes).expect("write");
    let o = relight(&bad);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("bad.cache"), "{err}");
    std::fs::write(&bad, &bytes[..mid]).expect("write");
    let o = relight(&bad);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("bad.cache"));
    // Change the scene file: the cache's hash no longer matches.
    let mut text = std::fs::read_to_string(&scene).expect("scene");
    text.push_str("# edited\n");
    std::fs::write(&scene, text).expect("write");
    let o = relight(&cache);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("changed"), "{err}");
    assert!(
        !dir.path().join("r").join("report.json").exists(),
        "no output after an error"
    );
}

#[test]
fn skips_are_counted_and_change_nothing() {
    let mesh = floor(Some(0.5)).mesh();
    let params = BakeParams {
        lmax: Some(LMAX),
        samples: 64,
        tile_size: 4,
        ..BakeParams::production()
    };
    let patches: Vec<_> = (0..40)
        .map(|i| obscurance::patch::Patch {
            position: mesh.to_local(DVec3::new(-10.0 + i as f64 * 0.5, 0.2, 0.0)),
            normal: glam::Vec3::Z,
            tri: None,
        })
        .collect();
    let w = vec![1.0f32; patches.len()];
    let c = Control::default();
    for kind in backends() {
        let tracer = backend::build(kind, &mesh).expect("backend");
        let run = |l: &Lights| {
            bake::light_patches(tracer.as_ref(), &mesh, &patches, &w, l, &params, &c)
                .expect("light")
        };
        // No lights: no shadow rays at all.
        let (rgb, s) = run(&Lights {
            ambient: [0.3; 3],
            beta: 0.0,
            lights: vec![],
        });
        assert_eq!((s.shadow_rays, s.rays_skipped()), (0, 0));
        assert!(rgb.iter().all(|c| *c == [0.3f32; 3]));
        // β = 1: visibility cannot matter, so nothing is traced, and the result is unshadowed.
        let above = point(DVec3::new(0.0, 0.2, 2.0), [3.0; 3]);
        let (one, s) = run(&Lights {
            ambient: [0.1; 3],
            beta: 1.0,
            lights: vec![above],
        });
        assert_eq!(s.shadow_rays, 0, "{kind:?}");
        assert_eq!(s.skipped_beta_one, patches.len() as u64);
        let (traced, s2) = run(&Lights {
            ambient: [0.1; 3],
            beta: 0.999_999,
            lights: vec![above],
        });
        assert_eq!(s2.shadow_rays, patches.len() as u64);
        for (a, b) in one.iter().zip(&traced) {
            assert!((a[0] - b[0]).abs() <= 1e-5 * a[0].abs(), "{a:?} vs {b:?}");
        }
        // A light under the floor is behind every patch of every tile: whole tiles are skipped.
        let (rgb, s) = run(&Lights {
            ambient: [0.1; 3],
            beta: 0.0,
            lights: vec![point(DVec3::new(0.0, 0.0, -1.0), [5.0; 3])],
        });
        assert_eq!(s.shadow_rays, 0);
        assert_eq!(s.tiles_skipped, patches.len().div_ceil(4) as u64);
        assert!(rgb.iter().all(|c| *c == [0.1f32; 3]));
    }
    // The report carries the counts.
    let dir = tempfile::tempdir().expect("tempdir");
    let lf = dir.path().join("l.toml");
    std::fs::write(
        &lf,
        "beta = 1.0\n[[light]]\nposition = [0.0, 0.0, 3.0]\nintensity = [1.0, 1.0, 1.0]\n",
    )
    .expect("lights");
    let scene = dir.path().join("s.obj");
    floor(None).write_obj(&scene);
    bake_cli(
        &scene,
        &dir.path().join("o"),
        &[
            "--per-vertex",
            "--samples",
            "16",
            "--lights",
            lf.to_str().expect("utf-8"),
        ],
    );
    let r = report(&dir.path().join("o"));
    assert_eq!(r["shadow"]["shadow_rays"], 0);
    assert!(
        r["skipped"]["shadow_rays_skipped"].as_u64().unwrap_or(0) > 0,
        "{r:#}"
    );
}

#[test]
fn bad_light_files_name_the_file_and_key() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = dir.path().join("s.obj");
    floor(None).write_obj(&scene);
    let pts = dir.path().join("p.csv");
    write_points(&pts, &[(P, DVec3::Z)]);
    for (i, (text, key)) in [
        ("[[light]]\nintensity = [1.0, 1.0, 1.0]\n", "position"),
        ("[[light]]\nposition = [0.0, 0.0, 1.0]\n", "intensity"),
        (
            "[[light]]\nposition = [0.0, 0.0, 1.0]\nintensity = [1.0, -2.0, 1.0]\n",
            "intensity",
        ),
        ("beta = 1.5\n", "beta"),
        ("beta = -0.1\n", "beta"),
        (
            "[[light]]\nposition = [nan, 0.0, 1.0]\nintensity = [1.0, 1.0, 1.0]\n",
            "position",
        ),
        ("ambient = [0.1, 0.1, 0.1]\ncolour = 3\n", "colour"),
        (
            "[[light]]\nposition = [0.0, 0.0, 1.0]\nintensity = [1.0, 1.0, 1.0]\nradius = 2.0\n",
            "radius",
        ),
    ]
    .iter()
    .enumerate()
    {
        let lf = dir.path().join(format!("bad{i}.toml"));
        std::fs::write(&lf, text).expect("write");
        let o = run_cli([
            "probe".into(),
            scene.clone().into_os_string(),
            "--points".into(),
            pts.clone().into_os_string(),
            "--lights".into(),
            lf.into_os_string(),
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{text:?} was accepted");
        assert!(o.stdout.is_empty(), "{text:?}: stdout must stay empty");
        assert!(
            err.contains(&format!("bad{i}.toml")) && err.contains(key),
            "{text:?}: message {err:?} must name the file and '{key}'"
        );
    }
}

/// A light of intensity [i; 3] at height 2 above the centre vertex of the open floor, and
/// ambient 0.2: the report's terms have a closed form at that vertex, where w = 1 and
/// I_S = i·cos 0 / 2² = i/4, so the direct term I_S·(1 + w) peaks at i/2 (every other vertex
/// is 25 units away or more) and the ambient term I_A·w is 0.2 everywhere.
fn bake_floor_with_light(i: f64) -> (serde_json::Value, String) {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("floor.obj");
    floor(None).write_obj(&scene);
    let lights = Lights {
        ambient: [0.2; 3],
        beta: 0.0,
        lights: vec![point(DVec3::new(0.0, 0.0, 2.0), [i; 3])],
    };
    let lfile = dir.path().join("lights.toml");
    std::fs::write(&lfile, toml(&lights)).unwrap();
    let out = dir.path().join("out");
    let o = run_cli(vec![
        "bake".into(),
        scene.into_os_string(),
        "-o".into(),
        out.clone().into_os_string(),
        "--quiet".into(),
        "--per-vertex".into(),
        "--lmax".into(),
        "1".into(),
        "--samples".into(),
        "64".into(),
        "--lights".into(),
        lfile.into_os_string(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    (
        report(&out),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn report_gives_the_ambient_and_direct_terms_in_scene_units_with_inverse_square_falloff() {
    let (r, stderr) = bake_floor_with_light(4.0);
    let l = &r["lighting"];
    for c in 0..3 {
        let d = l["direct_term"]["max"][c].as_f64().unwrap();
        assert!(
            (d - 2.0).abs() < 1e-5,
            "direct term max {d}, expected 4/2² · 2 = 2"
        );
        for k in ["min", "max"] {
            let a = l["ambient_term"][k][c].as_f64().unwrap();
            assert!(
                (a - 0.2).abs() < 1e-6,
                "ambient term {k} {a}, expected 0.2 · w = 0.2"
            );
        }
    }
    let ratio = l["direct_over_ambient_max"].as_f64().unwrap();
    assert!((ratio - 10.0).abs() < 1e-4, "{ratio}");
    // The lit preview's exposure is stated, as a factor and in stops.
    let e = l["preview_exposure"].as_f64().unwrap();
    let stops = l["preview_exposure_stops"].as_f64().unwrap();
    assert!(e > 0.0 && (stops - e.log2()).abs() < 1e-9);
    assert!(!stderr.contains("add at most"), "{stderr}");
    assert!(
        r["warnings"].as_array().unwrap().is_empty(),
        "{}",
        r["warnings"]
    );
    // w's range is reported too: the open floor is unoccluded.
    assert_eq!(r["w"]["min"].as_f64(), Some(1.0));
}

#[test]
fn lights_adding_under_one_percent_to_the_ambient_term_are_warned_about() {
    // i = 1e-3: direct term at most 1e-3 / 2 = 5e-4, 0.25% of the ambient 0.2.
    let (r, stderr) = bake_floor_with_light(1e-3);
    let ratio = r["lighting"]["direct_over_ambient_max"].as_f64().unwrap();
    assert!((ratio - 0.0025).abs() < 1e-6, "{ratio}");
    assert!(
        stderr.contains("warning:") && stderr.contains("add at most 0.250%"),
        "{stderr}"
    );
    assert!(
        stderr.contains("1/r²"),
        "the warning states the unit: {stderr}"
    );
    let w = r["warnings"].as_array().unwrap();
    assert!(
        w.iter().any(|s| s.as_str().unwrap().contains("1/r²")),
        "{w:?}"
    );
}
