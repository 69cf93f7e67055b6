//! Files from strangers: every class of hostile input is refused with a clear error naming the
//! file (and the URI and the rule), through the real binary, and nothing of a file outside the
//! scene's folder reaches any output. Also the regression inputs the fuzzers found
//! (fuzz/README.md).

use crate::common::*;
use obscurance::scene::{Mesh, confine::Resources};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Run the binary, killing it (and failing) if it takes longer than `limit`: a device named as
/// a buffer used to make it read forever.
fn run_limited(args: &[&std::ffi::OsStr], limit: Duration) -> Output {
    let mut child = Command::new(bin())
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("running {}: {e}", bin().display()));
    let t0 = Instant::now();
    loop {
        if child.try_wait().expect("waiting for the binary").is_some() {
            return child.wait_with_output().expect("collecting output");
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            let out = child.wait_with_output().expect("collecting output");
            panic!(
                "obscurance {args:?} still running after {limit:?} (stderr: {})",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Three vertices no real scene has: if any output holds "4242.5", the outside file leaked.
const SECRET: [[f32; 3]; 3] = [[4242.5, 0.0, 0.0], [0.0, 4242.5, 0.0], [0.0, 0.0, 4242.5]];

fn secret_bytes() -> Vec<u8> {
    SECRET
        .iter()
        .flatten()
        .flat_map(|c| c.to_le_bytes())
        .collect()
}

/// A .gltf naming `uri` as its one buffer of `len` bytes: three positions, no indices.
fn gltf_with_buffer(uri: &str, len: usize) -> String {
    serde_json::to_string_pretty(&serde_json::json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "mode": 4}]}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                       "min": [0.0, 0.0, 0.0], "max": [4242.5, 4242.5, 4242.5]}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": len}],
        "buffers": [{"byteLength": len, "uri": uri}]
    }))
    .expect("serialising glTF")
}

/// `root/scene/` (the scene's folder) and `root/outside/secret.bin` beside it.
struct Layout {
    _tmp: tempfile::TempDir,
    root: PathBuf,
    scene_dir: PathBuf,
    secret: PathBuf,
}

fn layout() -> Layout {
    let tmp = tempdir();
    let root = tmp.path().canonicalize().expect("temp dir");
    let scene_dir = root.join("scene");
    let outside = root.join("outside");
    std::fs::create_dir_all(&scene_dir).unwrap();
    std::fs::create_dir_all(&outside).unwrap();
    let secret = outside.join("secret.bin");
    std::fs::write(&secret, secret_bytes()).unwrap();
    Layout {
        _tmp: tmp,
        root,
        scene_dir,
        secret,
    }
}

/// Every file under `dir` that mentions the secret coordinates (as text or as f32 bytes).
fn leaks(dir: &Path) -> Vec<PathBuf> {
    let needle_bin = 4242.5f32.to_le_bytes();
    let mut out = Vec::new();
    let Ok(rd) = std::fs::read_dir(dir) else {
        return out;
    };
    for e in rd.flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(leaks(&p));
        } else if let Ok(b) = std::fs::read(&p) {
            let text = String::from_utf8_lossy(&b);
            if text.contains("4242.5") || b.windows(4).any(|w| w == needle_bin) {
                out.push(p);
            }
        }
    }
    out
}

/// Bake `scene` into `root/out` with `extra` flags, no previews; returns the output and
/// `root/out`.
fn bake(l: &Layout, scene: &Path, extra: &[&str]) -> (Output, PathBuf) {
    let out = l.root.join("out");
    let mut flags = vec!["--no-preview"];
    flags.extend_from_slice(extra);
    (bake_into(&out, scene, &flags), out)
}

/// The bake of a .gltf naming `uri` is refused: non-zero exit, the message names the file,
/// the URI and `rule`, nothing was written, nothing panicked.
fn assert_refused(l: &Layout, uri: &str, len: usize, rule: &str, extra: &[&str]) {
    let scene = l.scene_dir.join("scene.gltf");
    std::fs::write(&scene, gltf_with_buffer(uri, len)).unwrap();
    let (o, out) = bake(l, &scene, extra);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "URI {uri} was accepted: {err}");
    assert!(!err.contains("panicked"), "URI {uri}: {err}");
    assert!(
        err.contains("scene.gltf") && err.contains(uri) && err.contains(rule),
        "URI {uri}: expected the file, the URI and '{rule}' in: {err}"
    );
    assert!(leaks(&l.root.join("out")).is_empty(), "{uri} leaked");
    assert!(
        !out.exists(),
        "a refused bake left {} behind",
        out.display()
    );
}

#[test]
fn a_buffer_uri_climbing_out_of_the_scene_folder_is_refused() {
    let l = layout();
    assert_refused(
        &l,
        "../outside/secret.bin",
        36,
        "outside the scene's folder",
        &[],
    );
    assert_refused(
        &l,
        "sub/../../outside/secret.bin",
        36,
        "outside the scene's folder",
        &[],
    );
    // Percent-encoded dots are still dots once decoded.
    assert_refused(
        &l,
        "%2e%2e/outside/secret.bin",
        36,
        "outside the scene's folder",
        &[],
    );
}

#[test]
fn an_absolute_buffer_path_outside_the_scene_folder_is_refused() {
    let l = layout();
    let abs = l.secret.to_string_lossy().into_owned();
    assert_refused(&l, &abs, 36, "outside the scene's folder", &[]);
}

#[test]
fn a_symlink_inside_the_folder_pointing_outside_is_refused() {
    let l = layout();
    std::os::unix::fs::symlink(&l.secret, l.scene_dir.join("link.bin")).unwrap();
    assert_refused(&l, "link.bin", 36, "through a symlink", &[]);
    // A symlinked directory inside the folder is the same escape.
    std::os::unix::fs::symlink(l.secret.parent().unwrap(), l.scene_dir.join("dir")).unwrap();
    assert_refused(&l, "dir/secret.bin", 36, "through a symlink", &[]);
}

#[test]
fn devices_are_refused_without_hanging() {
    let l = layout();
    for dev in ["/dev/zero", "/dev/urandom"] {
        // By path: outside the folder.
        assert_refused(&l, dev, 36, "outside the scene's folder", &[]);
        // Trusted folder, still a device: only regular files are read.
        assert_refused(&l, dev, 36, "not a regular file", &["--allow-path", "/dev"]);
        // Through a symlink in the folder.
        let link = l.scene_dir.join("dev.bin");
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink(dev, &link).unwrap();
        assert_refused(&l, "dev.bin", 36, "through a symlink", &[]);
    }
}

#[test]
fn a_fifo_inside_the_folder_is_refused_without_blocking() {
    let l = layout();
    let fifo = l.scene_dir.join("pipe.bin");
    let ok = Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .is_ok_and(|s| s.success());
    assert!(ok, "mkfifo failed");
    assert_refused(&l, "pipe.bin", 36, "not a regular file", &[]);
}

#[test]
fn uri_schemes_other_than_file_are_refused() {
    let l = layout();
    for uri in [
        "http://example.com/secret.bin",
        "https://example.com/secret.bin",
        "ftp://example.com/secret.bin",
        "smb://server/share/secret.bin",
        "javascript:alert(1)",
    ] {
        assert_refused(&l, uri, 36, "is not allowed", &[]);
    }
}

#[test]
fn file_uris_follow_the_same_rule() {
    let l = layout();
    let outside = format!("file://{}", l.secret.display());
    assert_refused(&l, &outside, 36, "outside the scene's folder", &[]);
    assert_refused(
        &l,
        "file://otherhost/etc/passwd",
        36,
        "must name a local file",
        &[],
    );
    // Inside the folder a file:// URI is read like a relative one.
    std::fs::write(l.scene_dir.join("inside.bin"), secret_bytes()).unwrap();
    let inside = format!("file://{}", l.scene_dir.join("inside.bin").display());
    let scene = l.scene_dir.join("scene.gltf");
    std::fs::write(&scene, gltf_with_buffer(&inside, 36)).unwrap();
    let (o, out) = bake(&l, &scene, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!leaks(&out).is_empty(), "the inside buffer was not baked");
}

#[test]
fn allow_path_trusts_another_folder() {
    let l = layout();
    let scene = l.scene_dir.join("scene.gltf");
    std::fs::write(&scene, gltf_with_buffer("../outside/secret.bin", 36)).unwrap();
    let outside = l.secret.parent().unwrap().to_string_lossy().into_owned();
    let (o, out) = bake(&l, &scene, &["--allow-path", &outside]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!leaks(&out).is_empty(), "the trusted buffer was not baked");
}

#[test]
fn no_more_bytes_than_the_declared_byte_length_are_read() {
    // The library reader: a 36-byte buffer declared as 12 bytes yields 12 bytes.
    let l = layout();
    std::fs::write(l.scene_dir.join("b.bin"), secret_bytes()).unwrap();
    let res = Resources::new(&l.scene_dir.join("s.gltf"), &[]);
    assert_eq!(res.read("b.bin", Some(12)).unwrap().len(), 12);
    assert_eq!(res.read("b.bin", None).unwrap().len(), 36);
}

// ---------------------------------------------------------------------------------------------
// Extreme coordinates
// ---------------------------------------------------------------------------------------------

/// An OBJ: a unit tetrahedron with one vertex moved to `far`.
fn tetra_obj(far: &str) -> String {
    format!("v 0 0 0\nv 1 0 0\nv 0 1 0\nv {far} 1 1\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 5\nf 2 3 5\n")
}

#[test]
fn coordinates_beyond_the_supported_range_are_refused_before_the_bvh_is_built() {
    // 1e38 made the BVH index out of bounds during the preview render (issue 14).
    let l = layout();
    for far in ["1e38", "-3.4e38", "1e300", "2e18"] {
        let scene = l.scene_dir.join("far.obj");
        std::fs::write(&scene, tetra_obj(far)).unwrap();
        for backend in backends() {
            let (o, out) = bake(&l, &scene, &["--backend", backend_name(backend)]);
            let err = String::from_utf8_lossy(&o.stderr);
            assert!(!o.status.success(), "{far}: accepted");
            assert!(!err.contains("panicked"), "{far}: {err}");
            assert!(
                err.contains("far.obj") && err.contains("2^60") && err.contains("f32"),
                "{far}: the message should give the range and why: {err}"
            );
            assert!(!out.exists());
        }
    }
}

#[test]
fn large_but_supported_coordinates_bake_on_every_backend_with_the_preview() {
    let l = layout();
    for far in ["1e11", "-1e15"] {
        let scene = l.scene_dir.join("far.obj");
        std::fs::write(&scene, tetra_obj(far)).unwrap();
        for backend in backends() {
            let out = l.root.join("out");
            let o = run_limited(
                &[
                    "bake".as_ref(),
                    scene.as_os_str(),
                    "-o".as_ref(),
                    out.as_os_str(),
                    "--samples".as_ref(),
                    "16".as_ref(),
                    // Per-vertex, as an OBJ without UVs baked before generated lightmap UVs:
                    // a 1e11-long sliver gets no texel of a generated atlas.
                    "--per-vertex".as_ref(),
                    "--backend".as_ref(),
                    backend_name(backend).as_ref(),
                ],
                Duration::from_secs(120),
            );
            let err = String::from_utf8_lossy(&o.stderr);
            assert!(o.status.success(), "{far} on {backend:?}: {err}");
            assert!(out.join("render.png").is_file());
            std::fs::remove_dir_all(&out).unwrap();
        }
    }
}

#[test]
fn a_scene_too_small_for_f32_is_refused() {
    let obj = "v 0 0 0\nv 1e-20 0 0\nv 0 1e-20 0\nf 1 2 3\n";
    let m = parse("tiny.obj", obj.as_bytes(), None)
        .expect_err("a scene 1.4e-20 across is below the supported range");
    assert!(m.contains("tiny.obj") && m.contains("2^-60"), "{m}");
}

/// A one- or two-vertex `f` (an edge some exporters write as a face, as pybullet's
/// samurai_monastry.obj does) adds no triangle; its indices are still checked, and a face with
/// no vertex at all is still an error naming the line.
#[test]
fn obj_point_and_edge_faces_add_no_triangle_but_are_checked() {
    let tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";
    let m = parse("edges.obj", format!("{tri}f 1 2\nf 3\n").as_bytes(), None)
        .expect("edges and points are not surfaces");
    assert_eq!(m.triangle_count(), 1);
    let e = parse("bad.obj", format!("{tri}f 1 9\n").as_bytes(), None)
        .expect_err("an edge's out-of-range index");
    assert!(
        e.contains("bad.obj") && e.contains(":5") && e.contains("out of range"),
        "{e}"
    );
    let e = parse("empty.obj", format!("{tri}f\n").as_bytes(), None).expect_err("empty face");
    assert!(e.contains("empty.obj") && e.contains("at least 3"), "{e}");
}

#[test]
fn coordinates_far_from_the_origin_but_compact_still_bake() {
    // The shift is f64: 1e200 away from the origin is fine when the scene itself is small,
    // and (lo + hi) / 2 must not overflow near f64's maximum.
    for base in [1e200, 1.7e308, -1.7e308] {
        let obj = format!("v {base} 0 0\nv {base} 1 0\nv {base} 0 1\nf 1 2 3\n");
        // The triangle's x extent collapses, but y and z keep their unit size.
        let mesh = parse("far.obj", obj.as_bytes(), None).unwrap_or_else(|e| panic!("{base}: {e}"));
        assert!(mesh.shift.x.is_finite() && mesh.diagonal() > 1.0, "{base}");
    }
}

// ---------------------------------------------------------------------------------------------
// Third-party parsers and declared sizes
// ---------------------------------------------------------------------------------------------

fn parse(name: &str, bytes: &[u8], budget: Option<u64>) -> Result<Mesh, String> {
    Mesh::parse(
        Path::new(name),
        bytes,
        &Resources::none(Path::new(name)),
        budget,
    )
    .map_err(|e| e.to_string())
}

/// A valid .gltf: one triangle of the unit square, u32 indices, a data-URI buffer.
fn one_triangle_gltf() -> String {
    gltf_json(
        &UNIT_SQUARE,
        &[0, 1, 2],
        serde_json::json!([{"mesh": 0}]),
        &[0],
    )
}

#[test]
fn a_position_accessor_index_out_of_range_is_an_error_not_a_panic() {
    // gltf-json 1.4's validation indexes `accessors[POSITION]` unchecked (mesh.rs:151).
    let doc = one_triangle_gltf();
    let doc = doc.replace("\"POSITION\": 0", "\"POSITION\": 99");
    let m = parse("bad.gltf", doc.as_bytes(), None).expect_err("accepted");
    assert!(m.contains("bad.gltf") && m.contains("accessor 99"), "{m}");
}

#[test]
fn accessors_larger_than_their_buffers_are_refused_before_reading() {
    let doc = one_triangle_gltf();
    for (from, to, want) in [
        ("\"count\": 4", "\"count\": 4000000000", "declares"),
        ("\"count\": 4", "\"count\": 5", "needs"),
        ("\"count\": 4", "\"count\": 0", "count 0"),
        ("\"type\": \"VEC3\"", "\"type\": \"VEC2\"", "cannot be"),
    ] {
        let bad = doc.replacen(from, to, 1);
        assert_ne!(bad, doc, "{from}");
        let m = parse("bad.gltf", bad.as_bytes(), None).expect_err(to);
        assert!(m.contains("bad.gltf") && m.contains(want), "{to}: {m}");
    }
}

#[test]
fn the_memory_budget_refuses_before_building_with_the_estimate() {
    // 2.4 MiB of OBJ, 35 695 vertices: the estimate (tens of MiB) is over 8 MiB, the file not.
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/table-and-chair.obj");
    let l = layout();
    let (o, out) = bake(&l, &scene, &["--max-memory", "8M"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("table-and-chair.obj")
            && err.contains("35695 vertices")
            && err.contains("estimated")
            && err.contains("8.0 MiB")
            && err.contains("--max-memory"),
        "{err}"
    );
    assert!(!out.exists());
    // A file larger than the budget is refused before it is read.
    let (o, _) = bake(&l, &scene, &["--max-memory", "1M"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("the file is 2.4 MiB") && err.contains("1.0 MiB"),
        "{err}"
    );
    // A budget that fits bakes.
    let (o, _) = bake(&l, &cornell(), &["--max-memory", "4G"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // A bad size is a clear error.
    let (o, _) = bake(&l, &cornell(), &["--max-memory", "lots"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("--max-memory"));
}

#[test]
fn obj_statement_counts_are_checked_against_the_budget_before_parsing() {
    let mut obj = String::new();
    for i in 0..20_000 {
        obj.push_str(&format!("v {i} 0 0\nv {i} 1 0\nv {i} 0 1\nf -3 -2 -1\n"));
    }
    let m = parse("many.obj", obj.as_bytes(), Some(1 << 20)).expect_err("over budget");
    assert!(
        m.contains("many.obj") && m.contains("60000 vertices") && m.contains("estimated"),
        "{m}"
    );
    assert!(parse("many.obj", obj.as_bytes(), Some(1 << 30)).is_ok());
}

// ---------------------------------------------------------------------------------------------
// Outputs: nothing lost, nothing stale
// ---------------------------------------------------------------------------------------------

fn cornell() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/cornell-box.obj")
}

/// Names and contents of the files directly in `dir`.
fn snapshot(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.flatten()
                .map(|e| {
                    (
                        e.file_name().to_string_lossy().into_owned(),
                        std::fs::read(e.path()).unwrap_or_default(),
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

fn bake_into(out: &Path, scene: &Path, extra: &[&str]) -> Output {
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "bake".as_ref(),
        scene.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
        "--samples".as_ref(),
        "4".as_ref(),
    ];
    args.extend(extra.iter().map(|s| std::ffi::OsStr::new(*s)));
    run_limited(&args, Duration::from_secs(180))
}

#[test]
fn a_failed_bake_creates_no_output_directory() {
    let l = layout();
    let scene = l.scene_dir.join("bad.obj");
    std::fs::write(&scene, "v 0 0 0\nf 1 2 3\n").unwrap();
    let out = l.root.join("new/deeper/out");
    let o = bake_into(&out, &scene, &[]);
    assert!(!o.status.success());
    assert!(
        !l.root.join("new").exists(),
        "a failed bake left directories behind"
    );
    // Nor a staging directory beside it.
    assert_eq!(
        snapshot(&l.root)
            .iter()
            .map(|(n, _)| n.as_str())
            .collect::<Vec<_>>(),
        ["outside", "scene"]
    );
}

#[test]
fn a_failed_bake_leaves_an_existing_output_directory_as_it_was() {
    let l = layout();
    let out = l.root.join("out");
    let o = bake_into(&out, &cornell(), &["--per-vertex"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    let before = snapshot(&out);
    let bad = l.scene_dir.join("bad.obj");
    std::fs::write(&bad, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n").unwrap();
    let o = bake_into(&out, &bad, &["--per-vertex"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("bad.obj"));
    assert!(
        snapshot(&out) == before,
        "the failed bake changed the output directory"
    );
}

#[test]
fn a_bake_of_another_mode_removes_the_stale_files_of_the_earlier_one_and_nothing_else() {
    let l = layout();
    let out = l.root.join("out");
    let o = bake_into(&out, &cornell(), &["--lightmap", "32"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.join("lightmap.exr").is_file());
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    std::fs::write(out.join("lightmap.exr.bak"), "mine too").unwrap();
    let o = bake_into(&out, &cornell(), &["--per-vertex"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let names: Vec<String> = snapshot(&out).into_iter().map(|(n, _)| n).collect();
    for stale in ["lightmap.exr", "lightmap.png"] {
        assert!(
            !names.contains(&stale.to_string()),
            "{stale} is stale: {names:?}"
        );
    }
    for kept in [
        "notes.txt",
        "lightmap.exr.bak",
        "vertices.csv",
        "report.json",
    ] {
        assert!(
            names.contains(&kept.to_string()),
            "{kept} missing: {names:?}"
        );
    }
    // The report lists what this bake wrote, each of which exists, and what it removed.
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let outputs: Vec<&str> = report["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|v| v.as_str())
        .collect();
    for f in &outputs {
        assert!(out.join(f).is_file(), "{f} listed but missing");
    }
    let removed: Vec<&str> = report["stale_removed"]
        .as_array()
        .expect("stale_removed in report.json")
        .iter()
        .filter_map(|v| v.as_str())
        .collect();
    assert!(removed.contains(&"lightmap.exr"), "{removed:?}");
}

#[test]
fn an_output_path_that_is_a_file_gets_a_clear_message() {
    let l = layout();
    let file = l.root.join("out.txt");
    std::fs::write(&file, "keep me").unwrap();
    let o = bake_into(&file, &cornell(), &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("out.txt") && err.contains("existing file, not a directory"),
        "{err}"
    );
    assert!(!err.contains("os error"), "{err}");
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep me");
    // Below a file: also named, nothing created.
    let o = bake_into(&file.join("sub"), &cornell(), &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("out.txt") && err.contains("is a file"),
        "{err}"
    );
}

/// The traversals never index out of bounds, whatever the ray: a non-finite ray (what an
/// overflowing camera made of the 1e38 scene) used to pass the box test for empty child slots
/// and index the leaf blocks with the empty marker (src/backend/bvh/mod.rs:268).
#[test]
fn non_finite_rays_do_not_panic_on_any_backend() {
    use obscurance::backend::{self, Ray};
    let mesh = Mesh::load(&cornell()).unwrap();
    let inf = f32::INFINITY;
    let nan = f32::NAN;
    let vals = [
        0.0,
        -0.0,
        1.0,
        -1.0,
        1e38,
        -1e38,
        inf,
        -inf,
        nan,
        f32::MIN_POSITIVE,
    ];
    let mut rays = Vec::new();
    for (i, &a) in vals.iter().enumerate() {
        for &b in &vals {
            let c = vals[(i * 7 + 3) % vals.len()];
            rays.push(Ray {
                origin: glam::Vec3::new(a, b, c),
                dir: glam::Vec3::new(b, c, a),
            });
            rays.push(Ray {
                origin: glam::Vec3::new(0.1, 0.2, 0.3),
                dir: glam::Vec3::new(a, b, c),
            });
        }
    }
    for kind in backends() {
        let b = backend::build(kind, &mesh).unwrap();
        for t_max in [1.0, inf, nan, 0.0, -1.0] {
            for r in &rays {
                let _ = b.closest(r, t_max);
                let _ = b.occluded(r, t_max);
            }
            for chunk in rays.chunks(64) {
                let mut hits = vec![None; chunk.len()];
                b.closest_batch(chunk, t_max, &mut hits);
                let mut occ = vec![false; chunk.len()];
                b.occluded_batch(chunk, t_max, &mut occ);
            }
        }
        // A finite ray still hits as before.
        let r = Ray {
            origin: glam::Vec3::ZERO,
            dir: glam::Vec3::NEG_Y,
        };
        assert!(b.closest(&r, inf).is_some(), "{kind:?}");
    }
}

/// Found by the gltf fuzz target: on a scene 1e12 across the preview's barycentrics multiplied
/// four lengths in f32, overflowed to ∞ − ∞ = NaN and `clamp` panicked (src/job/render.rs).
/// They are computed in f64 now; such a scene renders, one beyond the range is refused.
#[test]
fn a_scene_whose_preview_overflowed_f32_renders_and_one_beyond_the_range_is_refused() {
    let l = layout();
    for (scale, ok) in [(1e12f32, true), (1e16, true), (1e19, false)] {
        let pos: Vec<[f32; 3]> = UNIT_SQUARE
            .iter()
            .map(|p| [p[0] * scale, p[1] * scale * 1e-3, p[2] + p[0]])
            .collect();
        let doc = gltf_json(
            &pos,
            &[0, 1, 2, 0, 2, 3],
            serde_json::json!([{"mesh": 0}]),
            &[0],
        );
        let scene = l.scene_dir.join("wide.gltf");
        std::fs::write(&scene, doc).unwrap();
        let out = l.root.join("out");
        let o = bake_into(&out, &scene, &[]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!err.contains("panicked"), "{scale}: {err}");
        assert_eq!(o.status.success(), ok, "{scale}: {err}");
        if ok {
            assert!(out.join("render.png").is_file());
            std::fs::remove_dir_all(&out).unwrap();
        } else {
            assert!(err.contains("2^60") && !out.exists(), "{scale}: {err}");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// OBJ materials go through the same confinement as glTF buffers
// ---------------------------------------------------------------------------------------------

/// A tetrahedron OBJ naming `mtllib` (when given) in the scene's folder.
fn obj_with_mtllib(l: &Layout, mtllib: &str) -> PathBuf {
    let scene = l.scene_dir.join("scene.obj");
    std::fs::write(
        &scene,
        format!(
            "mtllib {mtllib}\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nusemtl m\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
        ),
    )
    .unwrap();
    scene
}

/// The bake of `scene` is refused: non-zero exit, the message names the OBJ, the URI and
/// `rule`, nothing was written.
fn assert_obj_refused(l: &Layout, scene: &Path, uri: &str, rule: &str) {
    let (o, out) = bake(l, scene, &["--per-vertex"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{uri} was accepted: {err}");
    assert!(!err.contains("panicked"), "{uri}: {err}");
    assert!(
        err.contains("scene.obj") && err.contains(uri) && err.contains(rule),
        "{uri}: expected the file, the URI and '{rule}' in: {err}"
    );
    assert!(
        !out.exists(),
        "a refused bake left {} behind",
        out.display()
    );
}

#[test]
fn an_mtl_library_outside_the_scene_folder_is_refused_like_a_buffer() {
    let l = layout();
    let mtl = l.root.join("outside/secret.mtl");
    std::fs::write(&mtl, "newmtl m\nKd 0.5 0.5 0.5\n").unwrap();
    let scene = obj_with_mtllib(&l, "../outside/secret.mtl");
    assert_obj_refused(
        &l,
        &scene,
        "../outside/secret.mtl",
        "outside the scene's folder",
    );
    let abs = mtl.to_string_lossy().into_owned();
    let scene = obj_with_mtllib(&l, &abs);
    assert_obj_refused(&l, &scene, &abs, "outside the scene's folder");
    std::os::unix::fs::symlink(&mtl, l.scene_dir.join("link.mtl")).unwrap();
    let scene = obj_with_mtllib(&l, "link.mtl");
    assert_obj_refused(&l, &scene, "link.mtl", "through a symlink");
    // --allow-path trusts the other folder; a missing library is still no error.
    let scene = obj_with_mtllib(&l, "../outside/secret.mtl");
    let outside = l.root.join("outside");
    let (o, _) = bake(
        &l,
        &scene,
        &["--per-vertex", "--allow-path", outside.to_str().unwrap()],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let scene = obj_with_mtllib(&l, "missing.mtl");
    let (o, _) = bake(&l, &scene, &["--per-vertex"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn a_map_kd_image_outside_the_scene_folder_is_refused_like_a_buffer() {
    let l = layout();
    // The secret's bytes stand in for an image: were it read, the GLB would embed them.
    let scene = obj_with_mtllib(&l, "scene.mtl");
    let abs = l.secret.to_string_lossy().into_owned();
    std::os::unix::fs::symlink(&l.secret, l.scene_dir.join("link.png")).unwrap();
    for (uri, rule) in [
        ("../outside/secret.bin", "outside the scene's folder"),
        (abs.as_str(), "outside the scene's folder"),
        ("link.png", "through a symlink"),
    ] {
        std::fs::write(
            l.scene_dir.join("scene.mtl"),
            format!("newmtl m\nKd 0.5 0.5 0.5\nmap_Kd {uri}\n"),
        )
        .unwrap();
        assert_obj_refused(&l, &scene, uri, rule);
        assert!(leaks(&l.root.join("out")).is_empty(), "{uri} leaked");
    }
}

#[test]
fn stale_lightmap_pages_of_a_multi_page_bake_are_removed() {
    let l = layout();
    let out = l.root.join("out");
    let o = bake_into(
        &out,
        &cornell(),
        &[
            "--no-preview",
            "--uv-set",
            "generate",
            "--lightmap",
            "128",
            "--texel-size",
            "0.02",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let pages = report["lightmap"]["pages"].as_u64().unwrap();
    assert!(pages > 1, "{}", report["lightmap"]);
    assert!(out.join("lightmap-1.exr").is_file());
    // Even without the earlier report, the page files are known as ours by their names.
    std::fs::remove_file(out.join("report.json")).unwrap();
    std::fs::write(out.join("lightmap-notes.txt"), "mine").unwrap();
    let o = bake_into(&out, &cornell(), &["--no-preview", "--per-vertex"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let names: Vec<String> = snapshot(&out).into_iter().map(|(n, _)| n).collect();
    assert!(
        !names
            .iter()
            .any(|n| n.starts_with("lightmap-") && n != "lightmap-notes.txt"),
        "stale pages: {names:?}"
    );
    assert!(
        names.contains(&"lightmap-notes.txt".to_string()),
        "{names:?}"
    );
}

// ---------------------------------------------------------------------------------------------
// Instancing (EXT_mesh_gpu_instancing, shared meshes, node hierarchies)
// ---------------------------------------------------------------------------------------------

/// A .gltf of one triangle (mesh 0) and `nodes`; after the mesh's two accessors come the
/// float accessors `extra` (VEC3 or VEC4 rows, by their length), numbered from 2, each in its
/// own buffer view of one data-URI buffer.
fn instanced_gltf(nodes: serde_json::Value, roots: &[usize], extra: &[Vec<Vec<f32>>]) -> String {
    use base64::Engine as _;
    let mut bytes: Vec<u8> = Vec::new();
    let mut views = Vec::new();
    let mut accessors = Vec::new();
    let mut push = |data: Vec<u8>| {
        views.push(
            serde_json::json!({"buffer": 0, "byteOffset": bytes.len(), "byteLength": data.len()}),
        );
        bytes.extend(data);
        views.len() - 1
    };
    let pos: Vec<u8> = [[0f32, 0., 0.], [1., 0., 0.], [0., 1., 0.]]
        .iter()
        .flatten()
        .flat_map(|c| c.to_le_bytes())
        .collect();
    let v = push(pos);
    accessors.push(
        serde_json::json!({"bufferView": v, "componentType": 5126, "count": 3,
        "type": "VEC3", "min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 0.0]}),
    );
    let v = push([0u32, 1, 2].iter().flat_map(|i| i.to_le_bytes()).collect());
    accessors.push(
        serde_json::json!({"bufferView": v, "componentType": 5125, "count": 3, "type": "SCALAR"}),
    );
    for rows in extra {
        let dims = rows.first().map_or(3, Vec::len);
        let data = rows
            .iter()
            .flatten()
            .flat_map(|c| c.to_le_bytes())
            .collect();
        let v = push(data);
        accessors.push(serde_json::json!({"bufferView": v, "componentType": 5126,
            "count": rows.len(), "type": if dims == 4 { "VEC4" } else { "VEC3" }}));
    }
    let uri = format!(
        "data:application/octet-stream;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(&bytes)
    );
    let doc = serde_json::json!({
        "asset": {"version": "2.0"},
        "extensionsUsed": ["EXT_mesh_gpu_instancing"],
        "scene": 0,
        "scenes": [{"nodes": roots}],
        "nodes": nodes,
        "meshes": [{"name": "tri", "primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": bytes.len(), "uri": uri}]
    });
    serde_json::to_string(&doc).unwrap_or_else(|e| panic!("serialising glTF JSON: {e}"))
}

/// One node of mesh 0 with `EXT_mesh_gpu_instancing` attributes `attrs` (accessor indices).
fn instancing_node(attrs: serde_json::Value) -> serde_json::Value {
    serde_json::json!([{"name": "trees", "mesh": 0,
        "extensions": {"EXT_mesh_gpu_instancing": {"attributes": attrs}}}])
}

fn rows(n: usize, v: &[f32]) -> Vec<Vec<f32>> {
    vec![v.to_vec(); n]
}

#[test]
fn instancing_with_non_finite_or_zero_length_transforms_is_refused_naming_the_file() {
    let (t, r, s) = (
        rows(3, &[1.0, 2.0, 3.0]),
        rows(3, &[0.0, 0.0, 0.0, 1.0]),
        rows(3, &[1.0; 3]),
    );
    let attrs = serde_json::json!({"TRANSLATION": 2, "ROTATION": 3, "SCALE": 4});
    let good = instanced_gltf(
        instancing_node(attrs.clone()),
        &[0],
        &[t.clone(), r.clone(), s.clone()],
    );
    let m = parse("inst.gltf", good.as_bytes(), None).expect("the valid file loads");
    assert_eq!(m.triangle_count(), 3);
    for (which, bad_row, want) in [
        (
            "TRANSLATION",
            vec![f32::NAN, 0.0, 0.0],
            "TRANSLATION of instance 1 is not finite",
        ),
        (
            "TRANSLATION",
            vec![0.0, f32::INFINITY, 0.0],
            "TRANSLATION of instance 1 is not finite",
        ),
        (
            "ROTATION",
            vec![0.0, f32::NAN, 0.0, 1.0],
            "ROTATION of instance 1 is not finite",
        ),
        (
            "ROTATION",
            vec![0.0, 0.0, 0.0, 0.0],
            "ROTATION of instance 1 ([0.0, 0.0, 0.0, 0.0]) is not a rotation",
        ),
        (
            "SCALE",
            vec![1.0, f32::NEG_INFINITY, 1.0],
            "SCALE of instance 1 is not finite",
        ),
    ] {
        let (mut t, mut r, mut s) = (t.clone(), r.clone(), s.clone());
        match which {
            "TRANSLATION" => t[1] = bad_row,
            "ROTATION" => r[1] = bad_row,
            _ => s[1] = bad_row,
        }
        let doc = instanced_gltf(instancing_node(attrs.clone()), &[0], &[t, r, s]);
        let e = parse("inst.gltf", doc.as_bytes(), None).expect_err(want);
        assert!(
            e.contains("inst.gltf")
                && e.contains("nodes[0] EXT_mesh_gpu_instancing")
                && e.contains(want),
            "{which}: {e}"
        );
    }
    // A finite translation that overflows f32 once composed with the node's scale.
    let nodes = serde_json::json!([{"name": "trees", "mesh": 0, "scale": [1e38, 1e38, 1e38],
        "extensions": {"EXT_mesh_gpu_instancing": {"attributes": {"SCALE": 2}}}}]);
    let doc = instanced_gltf(nodes, &[0], &[rows(2, &[1e38; 3])]);
    let e = parse("inst.gltf", doc.as_bytes(), None).expect_err("huge composed scale");
    assert!(e.contains("inst.gltf") && !e.contains("panicked"), "{e}");
}

#[test]
fn instancing_attributes_whose_counts_disagree_are_refused() {
    let attrs = serde_json::json!({"TRANSLATION": 2, "SCALE": 3});
    let doc = instanced_gltf(
        instancing_node(attrs),
        &[0],
        &[rows(3, &[0.0; 3]), rows(2, &[1.0; 3])],
    );
    let e = parse("inst.gltf", doc.as_bytes(), None).expect_err("counts 3 and 2");
    assert!(
        e.contains("inst.gltf") && e.contains("different counts"),
        "{e}"
    );
}

#[test]
fn declared_instance_counts_over_the_budget_or_the_hit_index_range_are_refused_before_reading() {
    // 2000 nodes (a few bytes each) share one instancing accessor of 4096 translations: 8.2
    // million instances declared by a 200 KB file, refused from the counts before any is read.
    let nodes: Vec<serde_json::Value> = (0..2000)
        .map(|_| {
            serde_json::json!({"mesh": 0,
            "extensions": {"EXT_mesh_gpu_instancing": {"attributes": {"TRANSLATION": 2}}}})
        })
        .collect();
    let roots: Vec<usize> = (0..2000).collect();
    let t: Vec<Vec<f32>> = (0..4096).map(|i| vec![i as f32, 0.0, 0.0]).collect();
    let doc = instanced_gltf(serde_json::Value::Array(nodes), &roots, &[t]);
    let e = parse("forest.gltf", doc.as_bytes(), Some(64 << 20)).expect_err("over the budget");
    assert!(
        e.contains("forest.gltf")
            && e.contains("declares 8192000 instances")
            && e.contains("memory budget of 64.0 MiB")
            && e.contains("--max-memory"),
        "{e}"
    );
    // Without a budget, the instanced triangles must still fit u32 hit indices: the same
    // instances of a mesh whose index accessor declares 600 triangles (over the bytes of the
    // translations: refused before they are read as indices), 4.9e9 in all.
    let mut big: serde_json::Value = serde_json::from_str(&doc).unwrap();
    big["accessors"][1] = serde_json::json!({"bufferView": 2, "componentType": 5125, "count": 1800, "type": "SCALAR"});
    let e = parse("forest.gltf", big.to_string().as_bytes(), None).expect_err("over u32");
    assert!(
        e.contains("forest.gltf") && e.contains("instanced triangles") && e.contains("4294967295"),
        "{e}"
    );
}

#[test]
fn a_node_hierarchy_cycle_is_refused_naming_the_file() {
    let nodes = serde_json::json!([
        {"name": "a", "mesh": 0, "children": [1]},
        {"name": "b", "mesh": 0, "children": [0]}
    ]);
    let doc = instanced_gltf(nodes, &[0], &[]);
    let e = parse("loop.gltf", doc.as_bytes(), Some(1 << 30)).expect_err("a cycle");
    assert!(e.contains("loop.gltf") && e.contains("cycle"), "{e}");
}

#[test]
fn a_zero_scale_instance_is_dropped_as_degenerate_and_a_scene_of_only_those_is_refused() {
    // Documented in scene/gltf.rs `read`: a singular instance has no area, its triangles are
    // dropped like any degenerate triangle (counted in the load stats).
    let attrs = serde_json::json!({"SCALE": 2});
    let doc = instanced_gltf(
        instancing_node(attrs.clone()),
        &[0],
        &[vec![vec![1.0; 3], vec![0.0; 3], vec![2.0, 2.0, 2.0]]],
    );
    let m = parse("inst.gltf", doc.as_bytes(), None).expect("one degenerate instance of three");
    assert_eq!(m.triangle_count(), 2);
    assert_eq!(m.stats.degenerate_dropped, 1);
    let doc = instanced_gltf(instancing_node(attrs), &[0], &[rows(2, &[0.0; 3])]);
    let e = parse("inst.gltf", doc.as_bytes(), None).expect_err("nothing left");
    assert!(e.contains("inst.gltf") && !e.contains("panicked"), "{e}");
}

/// A PNG whose header declares `w`×`h` (valid CRC) and whose data is one empty IDAT.
fn png_claiming(w: u32, h: u32) -> Vec<u8> {
    let chunk = |out: &mut Vec<u8>, kind: &[u8], data: &[u8]| {
        out.extend((data.len() as u32).to_be_bytes());
        let mut body = kind.to_vec();
        body.extend(data);
        out.extend(&body);
        out.extend(crc32(&body).to_be_bytes());
    };
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend(w.to_be_bytes());
    ihdr.extend(h.to_be_bytes());
    ihdr.extend([8, 2, 0, 0, 0]); // 8-bit RGB
    chunk(&mut out, b"IHDR", &ihdr);
    chunk(
        &mut out,
        b"IDAT",
        &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
    );
    chunk(&mut out, b"IEND", &[]);
    out
}

#[test]
fn a_gltf_base_color_texture_declaring_huge_dimensions_is_refused_under_albedo() {
    use base64::Engine as _;
    let dir = tempdir();
    let png = png_claiming(1 << 20, 1 << 20);
    let mut doc: serde_json::Value = serde_json::from_str(&instanced_gltf(
        serde_json::json!([{"name": "floor", "mesh": 0}]),
        &[0],
        &[],
    ))
    .unwrap();
    doc["meshes"][0]["primitives"][0]["material"] = 0.into();
    doc["materials"] =
        serde_json::json!([{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]);
    doc["textures"] = serde_json::json!([{"source": 0}]);
    doc["images"] = serde_json::json!([{"mimeType": "image/png", "uri": format!(
        "data:image/png;base64,{}", base64::engine::general_purpose::STANDARD.encode(&png))}]);
    let scene = dir.path().join("huge-texture.gltf");
    std::fs::write(&scene, doc.to_string()).unwrap();
    let out = dir.path().join("out");
    let o = run_cli([
        "bake".as_ref(),
        scene.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
        "--per-vertex".as_ref(),
        "--samples".as_ref(),
        "16".as_ref(),
        "--albedo".as_ref(),
        "--no-preview".as_ref(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "accepted: {err}");
    assert!(
        err.contains("huge-texture.gltf")
            && err.contains("baseColorTexture of material 0")
            && err.contains("1048576×1048576")
            && err.contains("texels")
            && !err.contains("panicked"),
        "{err}"
    );
    assert!(
        !out.exists(),
        "a refused bake left {} behind",
        out.display()
    );
}

#[test]
fn a_texture_header_claiming_more_texels_than_its_bytes_can_hold_is_refused_before_decoding() {
    use obscurance::scene::material::{MAX_TEXELS, decode_texture};
    // 4096×4096 is within MAX_TEXELS, but 70 bytes cannot encode it: refused from the header,
    // before the 64 MiB output buffer (and 200 MiB of texels) would be allocated.
    let png = png_claiming(4096, 4096);
    const { assert!(4096 * 4096 <= MAX_TEXELS) }
    let e = decode_texture(Path::new("scene.gltf"), &png)
        .expect_err("accepted")
        .to_string();
    assert!(
        e.contains("scene.gltf")
            && e.contains("4096×4096")
            && e.contains("more texels than the file can hold"),
        "{e}"
    );
    // A header that its data can pay for gets as far as the decoder (which finds no data).
    let e = decode_texture(Path::new("scene.gltf"), &png_claiming(8, 8))
        .expect_err("no image data")
        .to_string();
    assert!(
        e.contains("scene.gltf") && e.contains("not a readable PNG"),
        "{e}"
    );
}
