//! Incremental updates (`bake EDITED --update PREV`): for every kind of edit the files are
//! byte-identical to a full bake of the edited scene (all but report.json), the re-traced rays
//! plus the reused ones are exactly the full bake's rays, and a local edit traces fewer; an
//! unchanged scene traces none. A damaged or foreign PREV is an error, and `relight` still
//! works after the output folder and the scene moved together.

use crate::common::{run_cli, tempdir};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Small bakes: vertex mode, few samples, a short L_max so an edit stays local.
const VERTEX: [&str; 7] = [
    "--samples",
    "16",
    "--per-vertex",
    "--no-preview",
    "--lmax",
    "1.5",
    "-q",
];

/// A box of the test scene: name, centre (x, z) and height.
#[derive(Clone)]
struct Obj {
    name: String,
    verts: Vec<[f64; 3]>,
    faces: Vec<[usize; 3]>,
}

fn floor() -> Obj {
    let n = 12;
    let mut verts = Vec::new();
    let mut faces = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            verts.push([-6.0 + i as f64, 0.0, -6.0 + j as f64]);
        }
    }
    for j in 0..n {
        for i in 0..n {
            let a = j * (n + 1) + i;
            let (b, c, d) = (a + 1, a + n + 1, a + n + 2);
            faces.push([a, c, b]);
            faces.push([b, c, d]);
        }
    }
    Obj {
        name: "floor".into(),
        verts,
        faces,
    }
}

/// A closed box of half-size 0.5 standing on the floor at (x, z), outward-facing.
fn cube(name: &str, x: f64, z: f64, h: f64) -> Obj {
    let mut verts = Vec::new();
    for k in 0..8 {
        verts.push([
            x + if k & 1 == 0 { -0.5 } else { 0.5 },
            0.02 + if k & 2 == 0 { 0.0 } else { h },
            z + if k & 4 == 0 { -0.5 } else { 0.5 },
        ]);
    }
    let mut faces = Vec::new();
    for q in obscurance::bench::scenes::BOX_QUADS.map(|q| q.map(|i| i as usize)) {
        faces.push([q[0], q[1], q[2]]);
        faces.push([q[0], q[2], q[3]]);
    }
    Obj {
        name: name.into(),
        verts,
        faces,
    }
}

/// An OBJ with global (1-based) vertex indices: deleting an object shifts every later index.
fn obj_text(objs: &[Obj]) -> String {
    obj_text_with(objs, false)
}

/// [`obj_text`] with UV seams everywhere: corner k of every face takes UV k, so a vertex that
/// is a different corner of two faces is split into two, whose patches are twins.
fn seamed_text(objs: &[Obj]) -> String {
    obj_text_with(objs, true)
}

fn obj_text_with(objs: &[Obj], seams: bool) -> String {
    let mut s = String::from("# update test scene\n");
    if seams {
        s.push_str("vt 0 0\nvt 1 0\nvt 0 1\n");
    }
    let mut base = 1;
    for o in objs {
        writeln!(s, "o {}", o.name).unwrap();
        for v in &o.verts {
            writeln!(s, "v {:.6} {:.6} {:.6}", v[0], v[1], v[2]).unwrap();
        }
        for f in &o.faces {
            let (a, b, c) = (f[0] + base, f[1] + base, f[2] + base);
            if seams {
                writeln!(s, "f {a}/1 {b}/2 {c}/3").unwrap();
            } else {
                writeln!(s, "f {a} {b} {c}").unwrap();
            }
        }
        base += o.verts.len();
    }
    s
}

fn scene() -> Vec<Obj> {
    vec![
        floor(),
        cube("a", -3.5, -3.5, 1.0),
        cube("b", -0.5, 0.5, 1.0),
        cube("c", 2.5, -2.5, 0.8),
        // The tallest: the others' edits leave the bounds (and so the frame) alone.
        cube("d", 3.5, 3.5, 1.5),
    ]
}

fn ok(out: std::process::Output, what: &str) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{what} failed: {err}");
    err
}

fn bake(scene: &Path, out: &Path, extra: &[&str], opts: &[&str]) {
    let mut args: Vec<String> = vec![
        "bake".into(),
        scene.display().to_string(),
        "-o".into(),
        out.display().to_string(),
    ];
    args.extend(opts.iter().map(|s| s.to_string()));
    args.extend(extra.iter().map(|s| s.to_string()));
    ok(run_cli(&args), &format!("bake {args:?}"));
}

fn report(dir: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(dir.join("report.json")).unwrap()).unwrap()
}

/// Every file of `full` but report.json is in `upd` with the same bytes; returns how many.
fn same_files(full: &Path, upd: &Path) -> usize {
    let mut n = 0;
    for e in std::fs::read_dir(full).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        if name == "report.json" {
            continue;
        }
        let a = std::fs::read(&p).unwrap();
        let b = std::fs::read(upd.join(&name))
            .unwrap_or_else(|e| panic!("{name} missing from the update: {e}"));
        assert!(
            a == b,
            "{name} differs between the full bake and the update"
        );
        n += 1;
    }
    n
}

/// Bake `before`, update it to `after`, and bake `after` in full: the files must agree and
/// the rays add up. Returns the update's `update` record and the full bake's rays.
fn check_update(
    dir: &Path,
    tag: &str,
    before: &str,
    after: &str,
    ext: &str,
    opts: &[&str],
) -> (serde_json::Value, u64) {
    let (s0, s1) = (
        dir.join(format!("{tag}-before.{ext}")),
        dir.join(format!("{tag}-after.{ext}")),
    );
    std::fs::write(&s0, before).unwrap();
    std::fs::write(&s1, after).unwrap();
    let (prev, full, upd) = (
        dir.join(format!("{tag}-prev")),
        dir.join(format!("{tag}-full")),
        dir.join(format!("{tag}-upd")),
    );
    bake(&s0, &prev, &[], opts);
    bake(&s1, &full, &[], opts);
    bake(&s1, &upd, &["--update", prev.to_str().unwrap()], opts);
    let files = same_files(&full, &upd);
    assert!(files >= 2, "{tag}: compared only {files} files");
    let (rf, ru) = (report(&full), report(&upd));
    // The scenes' boxes have no normals in the file: wound inward, they would bake black
    // from the inside, and an edit could not reach them.
    assert_eq!(rf["inside_out_parts"], 0, "{tag}: {}", rf["warnings"]);
    let u = ru["update"].clone();
    assert!(u.is_object(), "{tag}: report.json has no update: {ru}");
    let full_rays = rf["rays_traced"].as_u64().unwrap();
    let traced = u["rays_traced"].as_u64().unwrap();
    assert_eq!(traced, ru["rays_traced"].as_u64().unwrap(), "{tag}");
    assert_eq!(
        traced + u["rays_saved"].as_u64().unwrap(),
        full_rays,
        "{tag}: traced + saved rays are the full bake's rays ({u})"
    );
    assert_eq!(
        u["patches_reused"].as_u64().unwrap() + u["patches_retraced"].as_u64().unwrap(),
        rf["patches"].as_u64().unwrap(),
        "{tag}"
    );
    (u, full_rays)
}

fn local(u: &serde_json::Value, full: u64, tag: &str) {
    let traced = u["rays_traced"].as_u64().unwrap();
    assert_eq!(u["frame_changed"], false, "{tag}: {u}");
    assert!(
        traced > 0 && traced < full,
        "{tag}: a local edit re-traces a part: {traced} of {full} rays ({u})"
    );
    assert!(u["triangles_changed"].as_u64().unwrap() > 0, "{tag}: {u}");
}

#[test]
fn update_after_moving_one_object_matches_a_full_bake() {
    let dir = tempdir();
    let mut after = scene();
    after[2] = cube("b", 0.0, 1.0, 1.0);
    let (u, full) = check_update(
        dir.path(),
        "moved",
        &obj_text(&scene()),
        &obj_text(&after),
        "obj",
        &VERTEX,
    );
    local(&u, full, "moved");
    assert_eq!(u["triangles_added"], 12);
    assert_eq!(u["triangles_removed"], 12);
    assert_eq!(u["objects_changed"], serde_json::json!(["b"]));
}

/// Object "b" moved in the scene written by `text`, baked with `opts`: the update's files and
/// rays agree with a full bake's (`check_update`), whose `skipped[counter]` must be positive
/// (the case under test is present).
fn moved_b_counts(tag: &str, text: fn(&[Obj]) -> String, opts: &[&str], counter: &str) {
    let dir = tempdir();
    let mut after = scene();
    after[2] = cube("b", 0.0, 1.0, 1.0);
    let (u, full) = check_update(dir.path(), tag, &text(&scene()), &text(&after), "obj", opts);
    local(&u, full, tag);
    let skipped = &report(&dir.path().join(format!("{tag}-full")))["skipped"];
    assert!(
        skipped[counter].as_u64().unwrap() > 0,
        "{tag}: the scene must have {counter} to count: {skipped}"
    );
}

/// Above one batch of samples an open patch traces its first batch before the open-sky test
/// skips the rest (and reports no samples): an update that reuses it saved those rays, so
/// traced + saved is still the full bake's rays.
#[test]
fn update_above_one_batch_counts_the_first_batch_of_reused_open_patches() {
    let mut opts = VERTEX;
    opts[1] = "128";
    moved_b_counts("open128", obj_text, &opts, "patches_open");
}

/// With UV seams the split vertices are twins, traced once per group: an update counts the
/// rays of each reused group once, as the full bake traced them.
#[test]
fn update_of_a_scene_with_uv_seams_counts_each_twin_group_once() {
    moved_b_counts("seams", seamed_text, &VERTEX, "patches_twin");
}

#[test]
fn update_after_deleting_an_object_from_the_middle_matches_a_full_bake() {
    // Every vertex index after "b" shifts by 8; "c" and "d" must keep their samples.
    let dir = tempdir();
    let mut after = scene();
    after.remove(2);
    let (u, full) = check_update(
        dir.path(),
        "deleted",
        &obj_text(&scene()),
        &obj_text(&after),
        "obj",
        &VERTEX,
    );
    local(&u, full, "deleted");
    assert_eq!(u["triangles_added"], 0);
    assert_eq!(u["triangles_removed"], 12);
    assert_eq!(u["patches_new"], 0, "no patch is new after a deletion: {u}");
}

#[test]
fn update_after_adding_an_object_matches_a_full_bake() {
    let dir = tempdir();
    let mut after = scene();
    after.insert(3, cube("e", -3.5, 3.5, 0.7));
    let (u, full) = check_update(
        dir.path(),
        "added",
        &obj_text(&scene()),
        &obj_text(&after),
        "obj",
        &VERTEX,
    );
    local(&u, full, "added");
    assert_eq!(u["triangles_added"], 12);
    assert_eq!(u["triangles_removed"], 0);
    assert_eq!(u["objects_changed"], serde_json::json!(["e"]));
}

#[test]
fn update_after_editing_vertices_of_one_object_matches_a_full_bake() {
    let dir = tempdir();
    let mut after = scene();
    after[3].verts[7][1] += 0.3;
    after[3].verts[6][0] -= 0.1;
    let (u, full) = check_update(
        dir.path(),
        "edited",
        &obj_text(&scene()),
        &obj_text(&after),
        "obj",
        &VERTEX,
    );
    local(&u, full, "edited");
    assert_eq!(u["objects_changed"], serde_json::json!(["c"]));
}

#[test]
fn update_of_an_unchanged_or_reordered_scene_traces_no_rays() {
    let dir = tempdir();
    let text = obj_text(&scene());
    let (u, full) = check_update(dir.path(), "same", &text, &text, "obj", &VERTEX);
    assert!(full > 0);
    assert_eq!(u["rays_traced"], 0, "{u}");
    assert_eq!(u["patches_retraced"], 0, "{u}");
    assert_eq!(u["triangles_changed"], 0, "{u}");
    // The same objects in another order: other vertex indices, the same geometry.
    let mut shuffled = scene();
    shuffled.reverse();
    let (u, _) = check_update(
        dir.path(),
        "reordered",
        &text,
        &obj_text(&shuffled),
        "obj",
        &VERTEX,
    );
    assert_eq!(u["rays_traced"], 0, "{u}");
    assert_eq!(u["triangles_changed"], 0, "{u}");
}

#[test]
fn update_that_grows_the_bounds_retraces_everything_and_still_matches() {
    // A new object outside the box moves the re-centring shift: every coordinate changes.
    let dir = tempdir();
    let mut after = scene();
    after.push(cube("far", 9.0, 0.0, 1.0));
    let (u, full) = check_update(
        dir.path(),
        "grown",
        &obj_text(&scene()),
        &obj_text(&after),
        "obj",
        &VERTEX,
    );
    assert_eq!(u["frame_changed"], true, "{u}");
    assert_eq!(u["rays_traced"].as_u64().unwrap(), full, "{u}");
}

/// The Cornell box (one UV chart per face) with the objects named in `moves` shifted by dx.
fn cornell_edit(moves: &[(&str, f64)], delete: &[&str]) -> String {
    let text = std::fs::read_to_string(repo().join("scenes/cornell-box.obj")).unwrap();
    let mut out = String::new();
    let mut obj = String::new();
    // The file uses global indices: a deleted object's v/vt lines stay (unused), its faces go.
    for line in text.lines() {
        if let Some(n) = line.strip_prefix("o ") {
            obj = n.to_string();
        }
        let dx = moves.iter().find(|m| m.0 == obj).map(|m| m.1);
        if let (Some(dx), Some(rest)) = (dx, line.strip_prefix("v ")) {
            let c: Vec<f64> = rest
                .split_whitespace()
                .map(|x| x.parse().unwrap())
                .collect();
            writeln!(out, "v {:.6} {:.6} {:.6}", c[0] + dx, c[1], c[2]).unwrap();
            continue;
        }
        if delete.contains(&obj.as_str()) && line.starts_with("f ") {
            continue;
        }
        out.push_str(line);
        out.push('\n');
    }
    out
}

const LIGHTMAP: [&str; 6] = ["--samples", "16", "--lightmap", "32", "--lmax", "0.4"];

#[test]
fn update_in_lightmap_mode_matches_a_full_bake() {
    let dir = tempdir();
    let before = cornell_edit(&[], &[]);
    let blocks = [
        "short_block_top",
        "short_block_front",
        "short_block_back",
        "short_block_left",
        "short_block_right",
    ];
    let moved: Vec<(&str, f64)> = blocks.iter().map(|b| (*b, 0.05)).collect();
    let opts: Vec<&str> = LIGHTMAP.iter().copied().chain(["-q"]).collect();
    let (u, full) = check_update(
        dir.path(),
        "lm-moved",
        &before,
        &cornell_edit(&moved, &[]),
        "obj",
        &opts,
    );
    local(&u, full, "lm-moved");
    assert_eq!(u["layout_changed"], false, "{u}");
    assert!(dir.path().join("lm-moved-upd/lightmap.exr").exists());
    let (u, full) = check_update(
        dir.path(),
        "lm-deleted",
        &before,
        &cornell_edit(&[], &["tall_block_front"]),
        "obj",
        &opts,
    );
    local(&u, full, "lm-deleted");
    let (u, _) = check_update(dir.path(), "lm-same", &before, &before, "obj", &opts);
    assert_eq!(u["rays_traced"], 0, "{u}");
}

#[test]
fn update_with_lights_relights_and_matches_a_full_bake() {
    let dir = tempdir();
    let lights = dir.path().join("lights.toml");
    std::fs::write(
        &lights,
        "ambient = [0.2, 0.2, 0.2]\n[[light]]\nposition = [0.0, 5.0, 0.0]\nintensity = [40.0, 40.0, 40.0]\n",
    )
    .unwrap();
    let mut opts: Vec<&str> = VERTEX.to_vec();
    opts.extend(["--lights", lights.to_str().unwrap()]);
    let mut after = scene();
    after[2] = cube("b", 0.0, 1.0, 1.0);
    let (u, full) = check_update(
        dir.path(),
        "lit",
        &obj_text(&scene()),
        &obj_text(&after),
        "obj",
        &opts,
    );
    local(&u, full, "lit");
    assert_eq!(u["relit_all"], true);
}

fn failure(out: std::process::Output, what: &str) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{what} should fail, stderr: {err}");
    err
}

fn update_cli(scene: &Path, out: &Path, prev: &Path, opts: &[&str]) -> std::process::Output {
    let mut args: Vec<String> = vec![
        "bake".into(),
        scene.display().to_string(),
        "-o".into(),
        out.display().to_string(),
        "--update".into(),
        prev.display().to_string(),
    ];
    args.extend(opts.iter().map(|s| s.to_string()));
    run_cli(&args)
}

#[test]
fn damaged_foreign_or_mismatched_prev_is_an_error_not_a_full_bake() {
    let dir = tempdir();
    let s = dir.path().join("s.obj");
    std::fs::write(&s, obj_text(&scene())).unwrap();
    let prev = dir.path().join("prev");
    bake(&s, &prev, &[], &VERTEX);
    let cache = prev.join("obscurance.cache");
    let good = std::fs::read(&cache).unwrap();
    let out = dir.path().join("out");

    // A flipped byte: the checksum catches it, naming the file.
    let bad = dir.path().join("bad.cache");
    let mut b = good.clone();
    let at = b.len() - 30;
    b[at] ^= 0x10;
    std::fs::write(&bad, &b).unwrap();
    let err = failure(update_cli(&s, &out, &bad, &VERTEX), "damaged prev");
    assert!(
        err.contains("bad.cache") && err.contains("checksum"),
        "{err}"
    );
    // Truncated.
    std::fs::write(&bad, &good[..good.len() / 2]).unwrap();
    let err = failure(update_cli(&s, &out, &bad, &VERTEX), "truncated prev");
    assert!(err.contains("truncated"), "{err}");
    // Not a cache at all, and a folder with none.
    std::fs::write(&bad, b"v 0 0 0\n").unwrap();
    let err = failure(update_cli(&s, &out, &bad, &VERTEX), "foreign prev");
    assert!(err.contains("not an obscurance cache"), "{err}");
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let err = failure(update_cli(&s, &out, &empty, &VERTEX), "empty prev dir");
    assert!(err.contains("obscurance.cache"), "{err}");
    // Another sample count: the first differing parameter is named.
    let mut other: Vec<&str> = VERTEX.to_vec();
    other[1] = "32";
    let err = failure(update_cli(&s, &out, &prev, &other), "other samples");
    assert!(err.contains("samples"), "{err}");
    // A shard's partial cache is not a whole bake.
    let shards = dir.path().join("shards");
    bake(&s, &shards, &["--shard", "0/2"], &VERTEX);
    let err = failure(
        update_cli(&s, &out, &shards.join("shard-0-of-2.cache"), &VERTEX),
        "partial prev",
    );
    assert!(err.contains("shard"), "{err}");
    assert!(
        !out.join("obscurance.cache").exists(),
        "no output after errors"
    );
}

#[test]
fn relight_works_after_the_folder_and_scene_move_together() {
    let dir = tempdir();
    let a = dir.path().join("project");
    std::fs::create_dir_all(a.join("scenes")).unwrap();
    let s = a.join("scenes/s.obj");
    std::fs::write(&s, obj_text(&scene())).unwrap();
    let lights = a.join("lights.toml");
    std::fs::write(
        &lights,
        "ambient = [0.3, 0.3, 0.3]\n[[light]]\nposition = [1.0, 4.0, 0.0]\nintensity = [20.0, 20.0, 20.0]\n",
    )
    .unwrap();
    bake(&s, &a.join("out"), &[], &VERTEX);
    let moved = dir.path().join("elsewhere/project-2");
    std::fs::create_dir_all(moved.parent().unwrap()).unwrap();
    std::fs::rename(&a, &moved).unwrap();
    let relight = |extra: &[String]| {
        let mut args: Vec<String> = vec![
            "relight".into(),
            moved.join("out/obscurance.cache").display().to_string(),
            "--lights".into(),
            moved.join("lights.toml").display().to_string(),
            "-o".into(),
            moved.join("relit").display().to_string(),
            "--no-preview".into(),
        ];
        args.extend(extra.iter().cloned());
        run_cli(&args)
    };
    ok(relight(&[]), "relight after the move");
    assert!(moved.join("relit/vertices.csv").exists());
    // The scene moved away from the folder: --scene points to it.
    let s2 = dir.path().join("s-copy.obj");
    std::fs::rename(moved.join("scenes/s.obj"), &s2).unwrap();
    let err = failure(relight(&[]), "relight without its scene");
    assert!(err.contains("s.obj"), "{err}");
    ok(
        relight(&["--scene".into(), s2.display().to_string()]),
        "relight --scene",
    );
}

#[test]
fn sharded_update_merges_to_a_full_bake() {
    let dir = tempdir();
    let (s0, s1) = (dir.path().join("s0.obj"), dir.path().join("s1.obj"));
    std::fs::write(&s0, obj_text(&scene())).unwrap();
    let mut after = scene();
    after[2] = cube("b", 0.0, 1.0, 1.0);
    std::fs::write(&s1, obj_text(&after)).unwrap();
    let (prev, full, shards, merged) = (
        dir.path().join("prev"),
        dir.path().join("full"),
        dir.path().join("shards"),
        dir.path().join("merged"),
    );
    bake(&s0, &prev, &[], &VERTEX);
    bake(&s1, &full, &[], &VERTEX);
    let mut reused = 0;
    for i in 0..3 {
        let spec = format!("{i}/3");
        bake(
            &s1,
            &shards,
            &["--shard", &spec, "--update", prev.to_str().unwrap()],
            &VERTEX,
        );
        let m: serde_json::Value = serde_json::from_slice(
            &std::fs::read(shards.join(format!("shard-{i}-of-3.json"))).unwrap(),
        )
        .unwrap();
        reused += m["update"]["patches_reused"].as_u64().unwrap();
    }
    ok(
        run_cli([
            "merge",
            shards.to_str().unwrap(),
            "-o",
            merged.to_str().unwrap(),
        ]),
        "merge",
    );
    assert!(same_files(&full, &merged) >= 2);
    assert!(reused > 0, "the shards reused estimates");
    let (rf, rm) = (report(&full), report(&merged));
    assert!(rm["rays_traced"].as_u64().unwrap() < rf["rays_traced"].as_u64().unwrap());
}

#[test]
fn twins_share_a_key_and_equal_geometry_on_another_triangle_gets_a_distinct_counted_one() {
    use obscurance::patch::{Patch, patch_keys, twins};
    let mesh = obscurance::scene::Mesh::from_triangles(
        vec![
            glam::DVec3::new(0.0, 0.0, 0.0),
            glam::DVec3::new(1.0, 0.0, 0.0),
            glam::DVec3::new(0.0, 1.0, 0.0),
            glam::DVec3::new(0.0, 0.0, 1.0),
        ],
        vec![[0, 1, 2], [0, 1, 3]],
    )
    .unwrap();
    let p = |x: f32, tri: u32| Patch {
        position: glam::Vec3::new(x, 0.1, 0.0),
        normal: glam::Vec3::Z,
        tri: Some(tri),
    };
    // A twin of patch 0 (a UV seam's split vertex: same triangle), and the same two points
    // again on the other triangle (overlapping texels), one of them twice.
    let patches = [
        p(0.1, 0),
        p(0.2, 0),
        p(0.1, 0),
        p(0.1, 1),
        p(0.2, 1),
        p(0.1, 1),
    ];
    let k = patch_keys(&mesh, &patches);
    assert_eq!(
        k.collisions, 2,
        "the two on the other triangle are re-keyed"
    );
    let key = &k.keys;
    assert_eq!((key[2], key[5]), (key[0], key[3]), "twins share a key");
    let mut distinct = vec![key[0], key[1], key[3], key[4]];
    distinct.sort();
    distinct.dedup();
    assert_eq!(distinct.len(), 4, "different rays, different keys");
    assert_eq!(twins(&patches, key), Some(vec![0, 1, 0, 3, 4, 3]));
    assert_eq!(twins(&patches[..2], &key[..2]), None);
    // Deterministic, and the first of each group keeps its plain key (an unrelated patch
    // removed elsewhere leaves it alone).
    assert_eq!(patch_keys(&mesh, &patches), k);
    let alone = patch_keys(&mesh, &patches[..2]);
    assert_eq!(alone.keys, k.keys[..2]);
    assert_eq!(alone.collisions, 0);
}

#[test]
fn twins_name_the_first_patch_of_each_key_with_the_same_geometry_as_a_map_of_first_ones_does() {
    use obscurance::patch::{Patch, twins};
    use std::collections::HashMap;
    // Keys from a small set (so runs of equal keys are long) over geometry from a small set
    // (so equal keys sometimes carry different geometry, as a 64-bit collision would), in a
    // scrambled order; the reference is the definition: the first index with the key, when
    // that patch's position, normal and triangle are this one's.
    let mut s = 0x2545_f491_4f6c_dd1du64;
    let mut next = |m: u64| {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s % m
    };
    let n = 20_000;
    let (patches, keys): (Vec<Patch>, Vec<u64>) = (0..n)
        .map(|_| {
            let g = next(5) as f32;
            let p = Patch {
                position: glam::Vec3::new(g, 0.5 * g, 1.0),
                normal: if next(4) == 0 {
                    glam::Vec3::X
                } else {
                    glam::Vec3::Z
                },
                tri: Some(next(3) as u32),
            };
            (p, next(700))
        })
        .unzip();
    let mut first: HashMap<u64, usize> = HashMap::new();
    let want: Vec<u32> = (0..n)
        .map(|i| {
            let j = *first.entry(keys[i]).or_insert(i);
            let (a, b) = (&patches[i], &patches[j]);
            let same = a.position == b.position && a.normal == b.normal && a.tri == b.tri;
            if same { j as u32 } else { i as u32 }
        })
        .collect();
    assert!(want.iter().enumerate().any(|(i, &j)| j as usize != i));
    assert!(
        want.iter()
            .enumerate()
            .any(|(i, &j)| j as usize == i && first[&keys[i]] != i),
        "some equal keys carry other geometry"
    );
    assert_eq!(twins(&patches, &keys), Some(want));
    let distinct: Vec<u64> = (0..n as u64).collect();
    assert_eq!(twins(&patches, &distinct), None, "no equal keys, no twins");
}
