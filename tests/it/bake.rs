//! `obscurance bake` through the real binary on real files: the lightmap agrees with `probe`
//! at the same points and seed, dilation fills the ring it should, per-vertex files have a row
//! per vertex, the GLB carries the bake and validates, the cache round-trips, threads change no
//! byte, batches survive a bad scene, and errors come before any tracing.

use crate::common::{
    MeshBuilder, Rect, backend_name, backends, khronos_validate, parse_probe_csv, run_cli,
    write_points,
};
use glam::{DVec3, Vec3};
use obscurance::output::cache::{self, CacheLayout};
use obscurance::output::exr;
use obscurance::scene::Mesh;
use std::path::{Path, PathBuf};
use std::process::Output;

pub(crate) fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

pub(crate) fn bake(scenes: &[&Path], out: &Path, extra: &[&str]) -> Output {
    let mut args: Vec<std::ffi::OsString> = vec!["bake".into()];
    args.extend(scenes.iter().map(|s| s.as_os_str().to_owned()));
    args.extend(["-o".into(), out.as_os_str().to_owned(), "--quiet".into()]);
    args.extend(extra.iter().map(|s| s.into()));
    run_cli(args)
}

fn bake_ok(scene: &Path, out: &Path, extra: &[&str]) {
    let o = bake(&[scene], out, extra);
    assert!(
        o.status.success(),
        "bake {} {extra:?}:\n{}",
        scene.display(),
        String::from_utf8_lossy(&o.stderr)
    );
}

pub(crate) fn report(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).expect("report.json"))
        .expect("JSON")
}

/// The cache's patches as probe points in file coordinates, in patch order (so probe ids are
/// the bake's patch ids).
fn cache_points(c: &cache::Cache) -> Vec<(DVec3, DVec3)> {
    let shift = DVec3::from_array(c.shift);
    c.positions
        .iter()
        .zip(&c.normals)
        .map(|(p, n)| {
            (
                Vec3::from_array(*p).as_dvec3() + shift,
                Vec3::from_array(*n).as_dvec3(),
            )
        })
        .collect()
}

#[test]
fn lightmap_texels_equal_probe_at_the_same_points_and_seed() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = repo("scenes/cornell-box.obj");
    for kind in backends() {
        let out = dir.path().join(backend_name(kind));
        let common = [
            "--samples",
            "64",
            "--seed",
            "7",
            "--lmax",
            "0.5",
            "--backend",
            backend_name(kind),
        ];
        bake_ok(&scene, &out, &[&["--lightmap", "40"][..], &common].concat());
        let map = exr::read_lightmap(&out.join("lightmap.exr")).expect("EXR reads back");
        assert_eq!((map.width, map.height), (40, 40));
        let c = cache::read(&out.join("obscurance.cache")).expect("cache");
        let CacheLayout::Lightmap { width, texel, .. } = &c.layout else {
            panic!("lightmap layout")
        };
        assert_eq!(*width, 40);
        assert_eq!(texel.len(), c.w.len());
        let covered = map.coverage.iter().filter(|&&a| a > 0.0).count();
        assert_eq!(
            covered,
            texel.len(),
            "coverage marks exactly the baked texels"
        );
        let pts = dir.path().join("pts.csv");
        write_points(&pts, &cache_points(&c));
        let o = run_cli(
            [
                &[
                    "probe",
                    scene.to_str().expect("utf-8"),
                    "--points",
                    pts.to_str().expect("utf-8"),
                ][..],
                &common,
            ]
            .concat(),
        );
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let probe = parse_probe_csv(&o.stdout).expect("probe CSV");
        // Identical rays give identical values. A texel point on an edge shared by two
        // triangles may be assigned the other one by probe (which finds the triangle a point
        // lies on itself, the lower index on a tie): its rays then start a rounding error away,
        // so its w may differ in the last digits, never more.
        let mut exact = 0;
        for (i, &k) in texel.iter().enumerate() {
            let (a, b) = (map.w[k as usize], probe.w[i] as f32);
            assert!(
                (a - b).abs() <= 1e-5,
                "{kind:?}: texel {k} = {a} vs probe point {i} = {b}"
            );
            exact += usize::from(a == b);
            assert_eq!(c.w[i], map.w[k as usize]);
        }
        // On this map about one texel in eight sits exactly on a cell diagonal of the floor grid.
        eprintln!(
            "{kind:?}: {exact} of {} texels bit-identical to probe",
            texel.len()
        );
        assert!(
            exact * 100 >= texel.len() * 80,
            "{kind:?}: only {exact} of {} texels match probe exactly",
            texel.len()
        );
    }
}

#[test]
fn dilation_fills_exactly_the_ring_it_should() {
    let dir = tempfile::tempdir().expect("tempdir");
    for rings in [0u32, 1, 3] {
        let out = dir.path().join(format!("d{rings}"));
        let r = rings.to_string();
        bake_ok(
            &repo("scenes/cornell-box.obj"),
            &out,
            &[
                "--lightmap",
                "64",
                "--samples",
                "16",
                "--dilate",
                &r,
                "--no-preview",
            ],
        );
        let map = exr::read_lightmap(&out.join("lightmap.exr")).expect("EXR");
        let (w, h) = (map.width as i64, map.height as i64);
        let covered = |x: i64, y: i64| map.coverage[(y * w + x) as usize] > 0.0;
        for y in 0..h {
            for x in 0..w {
                let k = (y * w + x) as usize;
                if covered(x, y) {
                    assert!(map.w[k] > 0.0);
                    continue;
                }
                // Chebyshev distance to the nearest covered texel, up to rings + 1.
                let mut d = i64::MAX;
                for r in 1..=i64::from(rings) + 1 {
                    let near = (-r..=r).any(|dy| {
                        (-r..=r).any(|dx| {
                            let (xx, yy) = (x + dx, y + dy);
                            (0..w).contains(&xx) && (0..h).contains(&yy) && covered(xx, yy)
                        })
                    });
                    if near {
                        d = r;
                        break;
                    }
                }
                let filled = map.w[k] != 0.0;
                assert_eq!(
                    filled,
                    d <= i64::from(rings),
                    "rings {rings}: texel ({x},{y}) at distance {d}"
                );
            }
        }
    }
}

#[test]
fn per_vertex_outputs_have_one_row_per_vertex() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = dir.path().join("room.obj");
    let mut m = MeshBuilder::new();
    m.rect(Rect::new(2, 0.0, [-1.0, -1.0], [1.0, 1.0]), [6, 6]);
    m.rect(Rect::new(0, 0.7, [-1.0, 0.0], [1.0, 1.0]), [4, 2]);
    m.write_obj(&scene);
    let out = dir.path().join("o");
    // --per-vertex: a scene without UVs now bakes to a lightmap by default (generated UVs).
    bake_ok(&scene, &out, &["--samples", "32", "--per-vertex"]);
    let mesh = Mesh::load(&scene).expect("scene");
    let csv = std::fs::read_to_string(out.join("vertices.csv")).expect("csv");
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("index,x,y,z,nx,ny,nz,w"));
    assert_eq!(lines.count(), mesh.vertex_count());
    let ply = std::fs::read(out.join("vertices.ply")).expect("ply");
    let head = String::from_utf8_lossy(&ply[..ply.len().min(400)]).into_owned();
    assert!(
        head.contains(&format!("element vertex {}", mesh.vertex_count())),
        "{head}"
    );
    assert_eq!(report(&out)["mode"], "vertex");
}

#[test]
fn glb_carries_the_bake_and_passes_the_khronos_validator() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = repo("scenes/cornell-box.obj");
    for (mode, extra) in [
        ("lightmap", &["--lightmap", "32"][..]),
        ("vertex", &["--per-vertex"][..]),
    ] {
        let out = dir.path().join(mode);
        bake_ok(
            &scene,
            &out,
            &[extra, &["--samples", "16", "--no-preview"]].concat(),
        );
        let glb = out.join("scene.glb");
        let doc = gltf::Gltf::from_slice(&std::fs::read(&glb).expect("glb"))
            .expect("the gltf crate parses it");
        let prim = doc
            .meshes()
            .next()
            .expect("mesh")
            .primitives()
            .next()
            .expect("primitive");
        match mode {
            "lightmap" => {
                let occ = prim
                    .material()
                    .occlusion_texture()
                    .expect("occlusionTexture");
                assert_eq!(
                    occ.tex_coord(),
                    report(&out)["lightmap"]["uv_set"].as_u64().expect("uv_set") as u32
                );
            }
            _ => assert!(prim.get(&gltf::Semantic::Colors(0)).is_some(), "COLOR_0"),
        }
        khronos_validate(&glb);
    }
}

#[test]
fn cache_round_trips_and_a_damaged_one_is_a_clear_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("o");
    bake_ok(
        &repo("scenes/cornell-box.obj"),
        &out,
        &["--per-vertex", "--samples", "16", "--no-preview"],
    );
    let path = out.join("obscurance.cache");
    let c = cache::read(&path).expect("cache");
    let csv = std::fs::read_to_string(out.join("vertices.csv")).expect("csv");
    let w_csv: Vec<f32> = csv
        .lines()
        .skip(1)
        .map(|l| {
            l.rsplit(',')
                .next()
                .and_then(|v| v.parse().ok())
                .expect("w")
        })
        .collect();
    assert_eq!(c.w, w_csv, "the cache holds the values the CSV shows");
    assert_eq!(cache::read(&path).expect("again").w, c.w);
    let bytes = std::fs::read(&path).expect("bytes");
    for (name, data) in [
        ("truncated", bytes[..bytes.len() - 9].to_vec()),
        ("flipped", {
            let mut b = bytes.clone();
            let k = b.len() / 3;
            b[k] ^= 1;
            b
        }),
    ] {
        let p = dir.path().join(format!("{name}.cache"));
        std::fs::write(&p, data).expect("write");
        let e = cache::read(&p)
            .expect_err("a damaged cache must not load")
            .to_string();
        assert!(e.contains(&format!("{name}.cache")), "{e}");
    }
}

#[test]
fn thread_count_changes_no_output_byte() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scene = repo("scenes/cornell-box.obj");
    for mode in [&["--lightmap", "32"][..], &["--per-vertex"][..]] {
        let mut outs = Vec::new();
        for t in ["1", "2"] {
            let out = dir
                .path()
                .join(format!("{}-{t}", mode[0].trim_start_matches('-')));
            bake_ok(
                &scene,
                &out,
                &[mode, &["--samples", "32", "--threads", t]].concat(),
            );
            outs.push(out);
        }
        let files = report(&outs[0])["outputs"]
            .as_array()
            .expect("outputs")
            .clone();
        assert!(files.len() >= 4);
        for f in files
            .iter()
            .filter_map(|v| v.as_str())
            .filter(|f| *f != "report.json")
        {
            let a = std::fs::read(outs[0].join(f)).expect("file");
            let b = std::fs::read(outs[1].join(f)).expect("file");
            assert!(a == b, "{mode:?}: {f} differs between --threads 1 and 2");
        }
    }
}

#[test]
fn report_json_says_what_was_done() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("o");
    bake_ok(
        &repo("scenes/cornell-box.obj"),
        &out,
        &["--lightmap", "32", "--samples", "256", "--lmax", "0.3"],
    );
    let r = report(&out);
    let patches = r["patches"].as_u64().expect("patches");
    let open = r["skipped"]["patches_open"].as_u64().expect("patches_open");
    assert!(patches > 0 && open > 0 && open < patches, "{r:#}");
    // An open patch traces one batch of 64 before the exact test skips its other 192.
    assert_eq!(
        r["rays_traced"].as_u64(),
        Some((patches - open) * 256 + open * 64)
    );
    assert_eq!(r["skipped"]["rays_skipped_open"].as_u64(), Some(open * 192));
    assert_eq!(r["params"]["lmax_used"], 0.3);
    assert_eq!(r["params"]["bake"]["samples"], 256);
    for k in [
        "load", "build", "patches", "trace", "light", "write", "total",
    ] {
        assert!(
            r["timings"][k].as_f64().is_some_and(|t| t >= 0.0),
            "timings.{k}"
        );
    }
    assert!(r["mrays_per_s"].as_f64().is_some_and(|m| m > 0.0));
    assert!(["bvh", "embree"].contains(&r["backend"]["name"].as_str().expect("backend")));
    assert_eq!(r["samples_per_patch"]["max"], 256);
    assert_eq!(
        r["samples_per_patch"]["min"], 0,
        "open patches take no rays"
    );
}

#[test]
fn batch_bakes_every_scene_and_reports_the_one_that_fails() {
    let dir = tempfile::tempdir().expect("tempdir");
    let scenes = dir.path().join("scenes");
    std::fs::create_dir(&scenes).expect("mkdir");
    let mut m = MeshBuilder::new();
    m.rect(Rect::new(2, 0.0, [-1.0, -1.0], [1.0, 1.0]), [2, 2]);
    m.write_obj(&scenes.join("a_good.obj"));
    std::fs::write(scenes.join("b_bad.obj"), "v 0 0 0\nv 1 0 0\nf 1 2 7\n").expect("write");
    m.write_obj(&scenes.join("c_good.obj"));
    let out = dir.path().join("out");
    let o = bake(&[&scenes], &out, &["--samples", "8"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "one scene failed, so the run fails");
    assert!(err.contains("b_bad.obj:3"), "{err}");
    assert!(err.contains("2 of 3 scenes baked"), "{err}");
    for good in ["a_good", "c_good"] {
        assert!(
            out.join(good).join("report.json").exists(),
            "{good} was baked"
        );
    }
    assert!(!out.join("b_bad").join("report.json").exists());
}

#[test]
fn errors_come_before_tracing_and_leave_nothing_behind() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("not-a-dir");
    std::fs::write(&file, "x").expect("write");
    // An output directory that cannot exist (inside a file).
    let o = bake(
        &[&repo("scenes/cornell-box.obj")],
        &file.join("out"),
        &["--samples", "8"],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("not-a-dir"), "{err}");
    assert!(!err.contains("rays"), "nothing was traced: {err}");
    // A scene without UVs asked for a lightmap in a file UV set (without --uv-set it gets
    // generated UVs).
    let mut m = MeshBuilder::new();
    m.rect(Rect::new(2, 0.0, [-1.0, -1.0], [1.0, 1.0]), [2, 2]);
    let scene = dir.path().join("nouv.obj");
    m.write_obj(&scene);
    let out = dir.path().join("o");
    let o = bake(&[&scene], &out, &["--lightmap", "64", "--uv-set", "0"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("--per-vertex") && err.contains("nouv.obj"),
        "{err}"
    );
    let left: Vec<_> = std::fs::read_dir(&out)
        .map(|d| d.filter_map(|e| e.ok()).collect())
        .unwrap_or_default();
    assert!(
        left.is_empty(),
        "no output files after a failed bake: {left:?}"
    );
}

#[test]
fn ctrl_c_stops_cleanly_and_leaves_no_partial_output() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("o");
    let child = std::process::Command::new(crate::common::bin())
        .args(["bake", "--quiet", "-o"])
        .arg(&out)
        .arg(repo("scenes/cornell-box.obj"))
        .args(["--samples", "100000", "--per-vertex"])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn");
    // Let it load and start tracing (the bake takes minutes at this sample count).
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let pid = child.id().to_string();
    let k = std::process::Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .expect("kill");
    assert!(k.success());
    let o = child.wait_with_output().expect("wait");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        o.status.code(),
        Some(130),
        "exit status after Ctrl-C: {err}"
    );
    assert!(err.contains("cancelled"), "{err}");
    let left: Vec<_> = std::fs::read_dir(&out)
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.file_name()).collect())
        .unwrap_or_default();
    assert!(left.is_empty(), "partial output after Ctrl-C: {left:?}");
}

/// A floor (a 4 × 4 grid with a gentle bump, no normals in the file) before a wall; with
/// `seam`, the floor's middle column is split by a UV seam (its vertices get a second `vt` on
/// the right half), as an exporter writes a mesh whose UV charts meet there.
fn seam_scene(seam: bool) -> String {
    let mut s = String::new();
    let n = 4;
    for j in 0..=n {
        for i in 0..=n {
            let (x, y) = (i as f64, j as f64);
            let z = 0.15 * (x * 0.9).sin() * (y * 0.7).cos();
            s += &format!("v {x} {y} {z}\n");
        }
    }
    let floor = (n + 1) * (n + 1);
    for [x, z] in [[0.0, 0.0], [4.0, 0.0], [4.0, 2.0], [0.0, 2.0]] {
        s += &format!("v {x} 4.5 {z}\n");
    }
    for j in 0..=n {
        for i in 0..=n {
            s += &format!("vt {} {}\n", i as f64 / 8.0, j as f64 / 4.0);
        }
    }
    // The right chart's copy of the seam column, elsewhere in UV space.
    for j in 0..=n {
        s += &format!("vt 0.75 {}\n", j as f64 / 4.0);
    }
    let corner = |i: usize, j: usize, right: bool| {
        let v = j * (n + 1) + i + 1;
        let t = if seam && right && i == 2 {
            floor + j + 1
        } else {
            v
        };
        if seam {
            format!("{v}/{t}")
        } else {
            format!("{v}")
        }
    };
    for j in 0..n {
        for i in 0..n {
            let right = i >= 2;
            let (a, b, c, d) = (
                corner(i, j, right),
                corner(i + 1, j, right),
                corner(i + 1, j + 1, right),
                corner(i, j + 1, right),
            );
            s += &format!("f {a} {b} {c}\nf {a} {c} {d}\n");
        }
    }
    // The wall faces the floor (−y).
    let w = |k: usize| {
        let v = floor + 1 + k;
        if seam {
            format!("{v}/1")
        } else {
            format!("{v}")
        }
    };
    s += &format!(
        "f {} {} {}\nf {} {} {}\n",
        w(0),
        w(2),
        w(1),
        w(0),
        w(3),
        w(2)
    );
    s
}

/// A UV seam splits vertices (one `v`, two `vt`). Without file normals the split vertices get
/// the normal of all the triangles at their position; they are one patch, traced once (the
/// report counts the twins and their rays), and each w is bit for bit the w of the same mesh
/// without the seam, where every position is one vertex.
#[test]
fn uv_seam_twins_trace_once_and_equal_the_welded_mesh() {
    let dir = tempfile::tempdir().expect("tempdir");
    let args = [
        "--per-vertex",
        "--samples",
        "256",
        "--lmax",
        "10",
        "--no-preview",
    ];
    let mut w_of = Vec::new();
    let mut traced = serde_json::Value::Null;
    for seam in [false, true] {
        let scene = dir.path().join(format!("seam-{seam}.obj"));
        std::fs::write(&scene, seam_scene(seam)).expect("write");
        let out = dir.path().join(format!("out-{seam}"));
        bake_ok(&scene, &out, &args);
        let csv = std::fs::read_to_string(out.join("vertices.csv")).expect("csv");
        let rows: Vec<(String, String)> = csv
            .lines()
            .skip(1)
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                (f[1..4].join(","), f[7].to_string())
            })
            .collect();
        let r = report(&out);
        let twins = r["skipped"]["patches_twin"].as_u64().expect("patches_twin");
        let skipped = r["skipped"]["rays_skipped_twin"].as_u64().expect("rays");
        if seam {
            assert_eq!(rows.len(), 25 + 5 + 4, "the seam splits its 5 vertices");
            assert_eq!(twins, 5, "{r}");
            assert_eq!(skipped, 5 * 256);
            assert_eq!(r["rays_traced"], traced, "the seam costs no rays");
        } else {
            assert_eq!((rows.len(), twins, skipped), (29, 0, 0));
            traced = r["rays_traced"].clone();
        }
        w_of.push(rows);
    }
    let welded: std::collections::HashMap<&String, &String> =
        w_of[0].iter().map(|(p, w)| (p, w)).collect();
    let mut varied = std::collections::HashSet::new();
    for (p, w) in &w_of[1] {
        assert_eq!(Some(&w), welded.get(p), "w at {p}");
        varied.insert(w);
    }
    assert!(varied.len() > 10, "the wall occludes the floor unevenly");
}
