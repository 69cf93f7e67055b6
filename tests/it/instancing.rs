//! Instancing: a two-level scene traces the same hits as its flattening on every backend,
//! bakes the same obscurances, meets the ceiling's closed form with the ceiling instanced,
//! and `--targets` / `--exclude` pick the receivers by glTF node and OBJ object names (a
//! pattern matching nothing is an error naming it). Shards of a targeted instanced bake merge
//! to the single bake, and `relight` of a targeted bake's cache equals the targeted bake with
//! the lights (same receivers, shadow rays through the whole forest). The forests here have
//! a few hundred instances; the big one is a bench.

use crate::common::*;
use glam::{DQuat, DVec3};
use obscurance::backend::instanced::{self, Instanced};
use obscurance::backend::{Backend, BackendKind, Ray};
use obscurance::scene::{LoadOptions, Mesh, Placed, Scene, Targets};
use std::path::Path;

/// A test mesh: its name, positions and triangle indices.
type NamedMesh<'a> = (&'a str, Vec<[f32; 3]>, Vec<u32>);

/// A glTF document of `meshes` (name, positions, triangle indices), `nodes` and `extra`
/// float accessors (type, values) appended after the meshes' (accessor `2·meshes + k`).
fn gltf_doc(
    meshes: &[NamedMesh],
    nodes: serde_json::Value,
    roots: &[usize],
    extra: &[(&str, Vec<f32>)],
) -> String {
    use base64::Engine as _;
    let mut bytes: Vec<u8> = Vec::new();
    let mut views = Vec::new();
    let mut accessors = Vec::new();
    let mut json_meshes = Vec::new();
    let mut view = |bytes: &mut Vec<u8>, data: &[u8]| -> usize {
        let off = bytes.len();
        bytes.extend_from_slice(data);
        while !bytes.len().is_multiple_of(4) {
            bytes.push(0);
        }
        views.push(serde_json::json!({"buffer": 0, "byteOffset": off, "byteLength": data.len()}));
        views.len() - 1
    };
    for (name, pos, idx) in meshes {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        let mut data = Vec::new();
        for p in pos {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
                data.extend_from_slice(&p[k].to_le_bytes());
            }
        }
        let v = view(&mut bytes, &data);
        accessors.push(serde_json::json!({"bufferView": v, "componentType": 5126,
            "count": pos.len(), "type": "VEC3", "min": lo, "max": hi}));
        let data: Vec<u8> = idx.iter().flat_map(|i| i.to_le_bytes()).collect();
        let v = view(&mut bytes, &data);
        accessors.push(serde_json::json!({"bufferView": v, "componentType": 5125,
            "count": idx.len(), "type": "SCALAR"}));
        let a = accessors.len();
        json_meshes.push(serde_json::json!({"name": name, "primitives": [
            {"attributes": {"POSITION": a - 2}, "indices": a - 1, "mode": 4}]}));
    }
    for (ty, vals) in extra {
        let width = if *ty == "VEC4" { 4 } else { 3 };
        let data: Vec<u8> = vals.iter().flat_map(|f| f.to_le_bytes()).collect();
        let v = view(&mut bytes, &data);
        accessors.push(serde_json::json!({"bufferView": v, "componentType": 5126,
            "count": vals.len() / width, "type": ty}));
    }
    let uri = format!(
        "data:application/octet-stream;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(&bytes)
    );
    let mut doc = serde_json::json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": roots}],
        "nodes": nodes,
        "meshes": json_meshes,
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": bytes.len(), "uri": uri}]
    });
    if !extra.is_empty() {
        doc["extensionsUsed"] = serde_json::json!(["EXT_mesh_gpu_instancing"]);
    }
    serde_json::to_string_pretty(&doc).expect("glTF JSON")
}

/// A ground grid of `n × n` cells over [-s, s]² at z = 0, facing +z.
fn ground(n: usize, s: f32) -> (Vec<[f32; 3]>, Vec<u32>) {
    let mut pos = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            let x = -s + 2.0 * s * i as f32 / n as f32;
            let y = -s + 2.0 * s * j as f32 / n as f32;
            pos.push([x, y, 0.0]);
        }
    }
    let mut idx = Vec::new();
    let w = (n + 1) as u32;
    for j in 0..n as u32 {
        for i in 0..n as u32 {
            let a = j * w + i;
            idx.extend_from_slice(&[a, a + 1, a + w + 1, a, a + w + 1, a + w]);
        }
    }
    (pos, idx)
}

/// A "tree": a closed double cone (a trunk-less spruce) of `k` sides, 1 unit tall, its
/// base centre at the origin.
fn tree(k: usize) -> (Vec<[f32; 3]>, Vec<u32>) {
    let mut pos = vec![[0.0, 0.0, 1.0], [0.0, 0.0, 0.1]];
    for i in 0..k {
        let a = std::f32::consts::TAU * i as f32 / k as f32;
        pos.push([0.3 * a.cos(), 0.3 * a.sin(), 0.3]);
    }
    let mut idx = Vec::new();
    for i in 0..k as u32 {
        let (a, b) = (2 + i, 2 + (i + 1) % k as u32);
        idx.extend_from_slice(&[0, a, b, 1, b, a]);
    }
    (pos, idx)
}

/// A deterministic uniform sequence in [0, 1) (xorshift64).
fn uniform(mut x: u64) -> impl FnMut() -> f64 {
    move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Deterministic placements: (translation, rotation about z, scale).
fn placements(n: usize, s: f64) -> Vec<(DVec3, f64, DVec3)> {
    let mut next = uniform(0x2545_f491_4f6c_dd1d);
    (0..n)
        .map(|_| {
            let t = DVec3::new((2.0 * next() - 1.0) * s, (2.0 * next() - 1.0) * s, 0.0);
            let rot = next() * std::f64::consts::TAU;
            let sc = 0.5 + next();
            // Some anisotropic: the normal matrix and the ray map must not assume uniform scale.
            let scale = DVec3::new(sc, sc * (0.8 + 0.4 * next()), sc * (0.7 + 0.6 * next()));
            (t, rot, scale)
        })
        .collect()
}

/// A forest glTF: node "ground" (mesh "ground") and `n` nodes "tree-K" sharing mesh "tree";
/// with `ext`, one node "trees" holding all of them through EXT_mesh_gpu_instancing.
/// Everything shifted by `offset`.
fn write_forest(path: &Path, n: usize, ext: bool, offset: DVec3) {
    let (gp, gi) = ground(24, 10.0);
    let (tp, ti) = tree(12);
    let pl = placements(n, 9.0);
    let mut nodes = vec![serde_json::json!({"name": "ground", "mesh": 0,
        "translation": [offset.x, offset.y, offset.z]})];
    let mut extra = Vec::new();
    if ext {
        let (mut t, mut r, mut s) = (Vec::new(), Vec::new(), Vec::new());
        for (tr, rot, sc) in &pl {
            let q = DQuat::from_rotation_z(*rot);
            t.extend([tr.x as f32, tr.y as f32, tr.z as f32]);
            r.extend([q.x as f32, q.y as f32, q.z as f32, q.w as f32]);
            s.extend([sc.x as f32, sc.y as f32, sc.z as f32]);
        }
        extra = vec![("VEC3", t), ("VEC4", r), ("VEC3", s)];
        nodes.push(serde_json::json!({"name": "trees", "mesh": 1,
            "translation": [offset.x, offset.y, offset.z],
            "extensions": {"EXT_mesh_gpu_instancing": {"attributes":
                {"TRANSLATION": 4, "ROTATION": 5, "SCALE": 6}}}}));
    } else {
        for (k, (tr, rot, sc)) in pl.iter().enumerate() {
            let q = DQuat::from_rotation_z(*rot);
            // f32 as the EXT accessors hold them, so both forms describe the same trees.
            let f = |v: f64| f64::from(v as f32);
            nodes.push(serde_json::json!({"name": format!("tree-{k}"), "mesh": 1,
                "translation": [f(tr.x) + offset.x, f(tr.y) + offset.y, f(tr.z) + offset.z],
                "rotation": [f(q.x), f(q.y), f(q.z), f(q.w)],
                "scale": [f(sc.x), f(sc.y), f(sc.z)]}));
        }
    }
    let roots: Vec<usize> = (0..nodes.len()).collect();
    let text = gltf_doc(
        &[("ground", gp, gi), ("tree", tp, ti)],
        serde_json::Value::Array(nodes),
        &roots,
        &extra,
    );
    std::fs::write(path, text).expect("writing the forest");
}

fn targets(include: &[&str]) -> Targets {
    Targets {
        include: include.iter().map(|s| s.to_string()).collect(),
        exclude: Vec::new(),
    }
}

/// Every two-level tracer of `kind`: [`Instanced`] over the kind's per-mesh backends, and
/// the kind's own (Embree's instance geometries; the same `Instanced` for the BVH).
fn two_levels(kind: BackendKind, rx: &Mesh, occ: &[Placed]) -> Vec<(String, Box<dyn Backend>)> {
    vec![
        (
            format!("{kind:?} over per-mesh backends"),
            Box::new(Instanced::build(kind, rx, occ).expect("two-level")) as Box<dyn Backend>,
        ),
        (
            format!("{kind:?} native"),
            instanced::build(kind, rx, occ).expect("native two-level"),
        ),
    ]
}

/// Random rays over the scene in file coordinates: origins in its box, directions uniform.
fn file_rays(lo: DVec3, hi: DVec3, n: usize) -> Vec<(DVec3, DVec3)> {
    let mut next = uniform(0x9e37_79b9_7f4a_7c15);
    (0..n)
        .map(|i| {
            let o = lo + (hi - lo) * DVec3::new(next(), next(), next());
            // Every fourth ray starts just above the ground going up (the bake's rays).
            let o = if i % 4 == 0 {
                DVec3::new(o.x, o.y, lo.z + 1e-3)
            } else {
                o
            };
            let z = 2.0 * next() - 1.0;
            let z = if i % 4 == 0 { z.abs() } else { z };
            let a = std::f64::consts::TAU * next();
            let r = (1.0 - z * z).max(0.0).sqrt();
            (o, DVec3::new(r * a.cos(), r * a.sin(), z))
        })
        .collect()
}

/// One backend's hits on the two-level scene against the same backend on the flattened
/// scene, single and batched: the same rays hit or miss, at the same distance.
fn compare_hits(kind: &str, two: &dyn Backend, rx: &Mesh, flat: &dyn Backend, fm: &Mesh) {
    let lo = fm.to_file(fm.bounds_min);
    let hi = fm.to_file(fm.bounds_max);
    let diag = (hi - lo).length() as f32;
    let rays = file_rays(lo, hi, 4096);
    let r2: Vec<Ray> = rays
        .iter()
        .map(|&(o, d)| Ray {
            origin: rx.to_local(o),
            dir: d.as_vec3(),
        })
        .collect();
    let rf: Vec<Ray> = rays
        .iter()
        .map(|&(o, d)| Ray {
            origin: fm.to_local(o),
            dir: d.as_vec3(),
        })
        .collect();
    let mut b2 = vec![None; r2.len()];
    let mut bf = vec![None; rf.len()];
    two.closest_batch(&r2, diag, &mut b2);
    flat.closest_batch(&rf, diag, &mut bf);
    let mut o2 = vec![false; r2.len()];
    let mut of = vec![false; rf.len()];
    two.occluded_batch(&r2, diag, &mut o2);
    flat.occluded_batch(&rf, diag, &mut of);
    let (mut hits, mut mismatched) = (0, 0);
    let tol = 1e-4 * diag;
    for i in 0..rays.len() {
        let s2 = two.closest(&r2[i], diag);
        let sf = flat.closest(&rf[i], diag);
        for (what, a, b) in [("single", s2, sf), ("batch", b2[i], bf[i])] {
            match (a, b) {
                (Some(a), Some(b)) => {
                    hits += 1;
                    assert!(
                        (a.t - b.t).abs() <= tol,
                        "{kind:?} {what} ray {i}: two-level t {} vs flat {}",
                        a.t,
                        b.t
                    );
                }
                (None, None) => {}
                _ => mismatched += 1,
            }
        }
        if o2[i] != of[i] || o2[i] != s2.is_some() {
            mismatched += 1;
        }
    }
    // Rays grazing an edge may round to either side in the two frames: at most a few.
    assert!(
        hits > 1000,
        "{kind:?}: only {hits} hits, the test sees too little"
    );
    assert!(
        mismatched <= rays.len() / 500,
        "{kind:?}: {mismatched} of {} rays hit in one scene and miss in the other",
        rays.len()
    );
}

#[test]
fn two_level_hits_equal_flattened_hits_on_every_backend() {
    let dir = tempdir();
    for (ext, offset) in [
        (false, DVec3::ZERO),
        (true, DVec3::ZERO),
        (false, DVec3::new(1e6, -1e6, 1e6)),
    ] {
        let path = dir.path().join(format!("forest-{ext}.gltf"));
        write_forest(&path, 300, ext, offset);
        let scene = Scene::load_with(&path, &LoadOptions::default()).expect("forest");
        assert_eq!(scene.instances.len(), 301, "ground + 300 trees");
        assert_eq!(scene.protos.len(), 2, "two unique meshes");
        let sel = scene.select(&targets(&["ground"])).expect("select");
        let split = scene.split(&sel, false).expect("split");
        assert_eq!(split.occluders.len(), 300);
        assert_eq!(split.receivers.triangle_count(), 24 * 24 * 2);
        let flat_mesh = Mesh::load(&path).expect("flat");
        assert_eq!(
            flat_mesh.triangle_count() as u64,
            scene.instanced_triangles(),
            "flattening keeps every instance"
        );
        for kind in backends() {
            let two = Instanced::build(kind, &split.receivers, &split.occluders).expect("two");
            assert_eq!(two.instance_count(), 300);
            assert_eq!(two.unique_triangles, 24, "one tree stored once");
            let flat = obscurance::backend::build(kind, &flat_mesh).expect("flat");
            for (name, two) in two_levels(kind, &split.receivers, &split.occluders) {
                compare_hits(
                    &name,
                    two.as_ref(),
                    &split.receivers,
                    flat.as_ref(),
                    &flat_mesh,
                );
            }
        }
    }
}

#[test]
fn gpu_instancing_loads_the_same_trees_as_nodes() {
    let dir = tempdir();
    let (a, b) = (dir.path().join("nodes.gltf"), dir.path().join("ext.gltf"));
    write_forest(&a, 50, false, DVec3::ZERO);
    write_forest(&b, 50, true, DVec3::ZERO);
    let (ma, mb) = (Mesh::load(&a).expect("nodes"), Mesh::load(&b).expect("ext"));
    assert_eq!(ma.triangle_count(), mb.triangle_count());
    // Same triangles as sets of file-space centroids (the node walk's order differs).
    let cents = |m: &Mesh| {
        let mut v: Vec<[i64; 3]> = (0..m.triangle_count())
            .map(|t| {
                let [p, q, r] = m.triangle(t).map(|x| m.to_file(x));
                let c = (p + q + r) / 3.0;
                [c.x, c.y, c.z].map(|x| (x * 1e4).round() as i64)
            })
            .collect();
        v.sort_unstable();
        v
    };
    assert_eq!(cents(&ma), cents(&mb));
}

#[test]
fn instanced_ceiling_meets_the_closed_form_on_every_backend() {
    // The floor receives; the ceiling is two instances of the floor's own mesh (a unit
    // square), so the receivers and the occluders share a proto.
    let dir = tempdir();
    let (a, lmax) = (0.5, 1.0);
    let nodes = serde_json::json!([
        {"name": "floor", "mesh": 0, "scale": [4.0, 4.0, 1.0], "translation": [-2.0, -2.0, 0.0]},
        {"name": "ceiling", "translation": [0.0, 0.0, a * lmax], "children": [2, 3]},
        {"name": "west half", "mesh": 0,
         "matrix": [3.0, 0.0, 0.0, 0.0,  0.0, 6.0, 0.0, 0.0,  0.0, 0.0, 1.0, 0.0,  -3.0, -3.0, 0.0, 1.0]},
        {"name": "east half", "mesh": 0, "rotation": [0.0, 0.0, 1.0, 0.0],
         "scale": [3.0, 6.0, 1.0], "translation": [3.0, 3.0, 0.0]}
    ]);
    let path = dir.path().join("ceiling.gltf");
    std::fs::write(
        &path,
        gltf_json(&UNIT_SQUARE, &[0, 1, 2, 0, 2, 3], nodes, &[0, 1]),
    )
    .expect("write");
    let scene = Scene::load_with(&path, &LoadOptions::default()).expect("scene");
    assert_eq!(scene.protos.len(), 1);
    let split = scene
        .split(&scene.select(&targets(&["floor"])).expect("sel"), false)
        .expect("split");
    assert_eq!(
        split.receivers.triangle_count(),
        2,
        "the floor alone receives"
    );
    let points: Vec<(DVec3, DVec3)> = [(0.0, 0.0), (0.3, -0.2), (-0.4, 0.5)]
        .iter()
        .map(|&(x, y)| (DVec3::new(x, y, 0.0), DVec3::Z))
        .collect();
    let pts = patches(&split.receivers, &points);
    let mut checks = Checks::default();
    for (name, two) in backends()
        .into_iter()
        .flat_map(|kind| two_levels(kind, &split.receivers, &split.occluders))
    {
        for k in RHOS {
            let want = ceiling_reference(k, a);
            let est = obscurance::bake::trace_patches(
                two.as_ref(),
                &split.receivers,
                &pts,
                &params(k, lmax, KNOWN_SAMPLES, 0),
                &Default::default(),
            )
            .expect("trace");
            for (i, (p, _)) in points.iter().enumerate() {
                checks.close(
                    || format!("{name}: instanced ceiling at {p}, rho {}", k.name()),
                    want,
                    est.estimates[i].w,
                    TOL,
                );
            }
        }
    }
    checks.finish("instanced_ceiling_meets_the_closed_form_on_every_backend");
}

#[test]
fn instanced_and_flattened_occluders_bake_the_same_ground() {
    let dir = tempdir();
    let path = dir.path().join("forest.gltf");
    write_forest(&path, 300, false, DVec3::new(1e6, 0.0, 0.0));
    let scene = Scene::load_with(&path, &LoadOptions::default()).expect("forest");
    let sel = scene.select(&targets(&["ground"])).expect("sel");
    let inst = scene.split(&sel, false).expect("instanced");
    let flat = scene.split(&sel, true).expect("flattened");
    assert_eq!(flat.occluders.len(), 1, "one flattened occluder mesh");
    assert_eq!(inst.occluder_triangles, flat.occluder_triangles);
    let prepared =
        obscurance::patch::prepare(&inst.receivers, obscurance::patch::Target::Vertex, None)
            .expect("patches");
    let params = params(RhoKind::Linear, 3.0, 256, 7);
    for kind in backends() {
        let a = instanced::build(kind, &inst.receivers, &inst.occluders).expect("a");
        let b = instanced::build(kind, &flat.receivers, &flat.occluders).expect("b");
        let ctl = Default::default();
        let wa = obscurance::bake::trace_patches(
            a.as_ref(),
            &inst.receivers,
            &prepared.patches,
            &params,
            &ctl,
        )
        .expect("a");
        let wb = obscurance::bake::trace_patches(
            b.as_ref(),
            &flat.receivers,
            &prepared.patches,
            &params,
            &ctl,
        )
        .expect("b");
        let worst = wa
            .estimates
            .iter()
            .zip(&wb.estimates)
            .map(|(x, y)| (x.w - y.w).abs())
            .fold(0.0, f64::max);
        let shaded = wa.estimates.iter().filter(|e| e.w < 0.999).count();
        assert!(
            shaded > wa.estimates.len() / 4,
            "{kind:?}: the trees shade only {shaded} of {} ground vertices",
            wa.estimates.len()
        );
        // Same rays from the same origins: only hits rounding differently at an edge differ.
        assert!(worst <= 2.0 / 256.0, "{kind:?}: w differs by {worst}");
        assert_eq!(
            wa.stats.patches_skipped_open, 0,
            "no open-sky proof with occluders"
        );
    }
}

fn bake_cli(scene: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args: Vec<String> = vec![
        "bake".into(),
        scene.display().to_string(),
        "-o".into(),
        out.display().to_string(),
        "-q".into(),
        "--per-vertex".into(),
        "--no-preview".into(),
        "--samples".into(),
        "64".into(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    run_cli(&args)
}

/// vertices.csv rows: (x, y, z) → w.
fn rows(dir: &Path) -> Vec<([f64; 3], f64)> {
    let csv = std::fs::read_to_string(dir.join("vertices.csv")).expect("vertices.csv");
    csv.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|x| x.parse().expect("number")).collect();
            ([f[1], f[2], f[3]], f[7])
        })
        .collect()
}

fn ok(out: std::process::Output, what: &str) {
    assert!(
        out.status.success(),
        "{what} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn targets_pick_gltf_nodes_and_a_pattern_matching_nothing_is_an_error() {
    let dir = tempdir();
    let path = dir.path().join("forest.gltf");
    write_forest(&path, 200, false, DVec3::ZERO);
    let (full, ground_only) = (dir.path().join("full"), dir.path().join("ground"));
    ok(bake_cli(&path, &full, &["--lmax", "3"]), "full bake");
    ok(
        bake_cli(&path, &ground_only, &["--lmax", "3", "--targets", "gro*"]),
        "--targets gro*",
    );
    let (f, g) = (rows(&full), rows(&ground_only));
    assert_eq!(g.len(), 25 * 25, "only the ground's vertices are written");
    assert!(f.len() > g.len());
    // The full bake's ground rows (z = 0 and the ground's own vertices) agree within noise.
    let mut worst = 0.0f64;
    for (p, w) in &g {
        let (_, wf) = f
            .iter()
            .find(|(q, _)| q[2] == 0.0 && (0..3).all(|k| (q[k] - p[k]).abs() < 1e-5))
            .expect("the ground vertex in the full bake");
        worst = worst.max((w - wf).abs());
    }
    assert!(
        worst < 0.2,
        "targeted and full bakes differ by {worst} at a vertex"
    );
    assert!(
        g.iter().any(|(_, w)| *w < 0.9),
        "the trees occlude the ground"
    );
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(ground_only.join("report.json")).expect("report"),
    )
    .expect("json");
    let desc = report["backend"]["description"].as_str().unwrap_or("");
    assert!(desc.contains("two-level: 200 instances"), "{desc}");

    // --exclude takes the trees out of "everything" the same way.
    let ex = dir.path().join("ex");
    ok(
        bake_cli(&path, &ex, &["--lmax", "3", "--exclude", "tree-*"]),
        "--exclude",
    );
    assert_eq!(rows(&ex).len(), g.len());

    let bad = dir.path().join("bad");
    let out = bake_cli(&path, &bad, &["--targets", "ground,oak*"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "a pattern matching nothing must fail"
    );
    assert!(err.contains("'oak*'"), "the error names the pattern: {err}");
    assert!(!bad.join("vertices.csv").exists(), "no output on error");
}

#[test]
fn targets_pick_obj_objects() {
    let dir = tempdir();
    let path = dir.path().join("yard.obj");
    // A floor and a box standing on it, as named objects.
    let mut s = String::from("o floor\n");
    let (gp, gi) = ground(8, 2.0);
    for p in &gp {
        s += &format!("v {} {} {}\n", p[0], p[1], p[2]);
    }
    for t in gi.chunks(3) {
        s += &format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1);
    }
    s += "o box\n";
    let b = gp.len() as u32;
    for z in [0.0, 1.0] {
        for (x, y) in [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)] {
            s += &format!("v {x} {y} {z}\n");
        }
    }
    for f in [
        [0, 2, 1],
        [0, 3, 2],
        [4, 5, 6],
        [4, 6, 7],
        [0, 1, 5],
        [0, 5, 4],
        [1, 2, 6],
        [1, 6, 5],
        [2, 3, 7],
        [2, 7, 6],
        [3, 0, 4],
        [3, 4, 7],
    ] {
        s += &format!("f {} {} {}\n", f[0] + b + 1, f[1] + b + 1, f[2] + b + 1);
    }
    std::fs::write(&path, s).expect("write");
    let out = dir.path().join("floor");
    ok(
        bake_cli(&path, &out, &["--lmax", "1", "--targets", "floor"]),
        "--targets floor",
    );
    let r = rows(&out);
    assert_eq!(r.len(), gp.len(), "the floor's vertices only");
    // A floor vertex at the box's foot sees the box (w well below 1); a corner is open.
    let w_at = |x: f64, y: f64| {
        r.iter()
            .find(|(p, _)| (p[0] - x).abs() < 1e-6 && (p[1] - y).abs() < 1e-6)
            .map(|(_, w)| *w)
            .expect("vertex")
    };
    assert!(w_at(1.0, 0.0) < 0.97, "next to the box: {}", w_at(1.0, 0.0));
    assert!(w_at(-2.0, -2.0) > 0.999, "far corner: {}", w_at(-2.0, -2.0));
    // The same floor vertices in a bake of everything: the same w within the noise of 64
    // samples.
    let all = dir.path().join("all");
    ok(bake_cli(&path, &all, &["--lmax", "1"]), "full bake");
    let f = rows(&all);
    assert_eq!(f.len(), gp.len() + 8);
    for (p, w) in &r {
        let (_, wf) = f
            .iter()
            .find(|(q, _)| (0..3).all(|k| (q[k] - p[k]).abs() < 1e-6))
            .expect("the floor vertex in the full bake");
        assert!((w - wf).abs() < 0.15, "at {p:?}: targeted {w}, full {wf}");
    }
    let bad = dir.path().join("bad");
    let o = bake_cli(&path, &bad, &["--targets", "chair"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("'chair'"));
    // Colour bleeding reads the hit's material, which occluders traced as instances lack:
    // refused by name, nothing written.
    let tinted = dir.path().join("tinted");
    let o = bake_cli(&path, &tinted, &["--targets", "floor", "--albedo"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("albedo") && err.contains("--targets"), "{err}");
    assert!(!tinted.exists(), "no output for a refused bake");
}

#[test]
fn shards_of_a_targeted_instanced_bake_merge_to_the_single_bake() {
    let dir = tempdir();
    let path = dir.path().join("forest.gltf");
    write_forest(&path, 200, false, DVec3::ZERO);
    let full = dir.path().join("full");
    ok(bake_cli(&path, &full, &["--targets", "ground"]), "bake");
    let shards = dir.path().join("shards");
    for i in 0..2 {
        let spec = format!("{i}/2");
        ok(
            bake_cli(&path, &shards, &["--targets", "ground", "--shard", &spec]),
            "shard",
        );
    }
    let merged = dir.path().join("merged");
    ok(
        run_cli([
            "merge".as_ref(),
            shards.as_os_str(),
            "-o".as_ref(),
            merged.as_os_str(),
            "--no-preview".as_ref(),
        ]),
        "merge",
    );
    for f in ["vertices.csv", "vertices.ply"] {
        assert_eq!(
            std::fs::read(full.join(f)).expect("full"),
            std::fs::read(merged.join(f)).expect("merged"),
            "{f} of the merged shards equals the single bake's"
        );
    }
}

/// The JSON chunk of a GLB.
fn glb_json(path: &Path) -> serde_json::Value {
    let b = std::fs::read(path).expect("scene.glb");
    assert_eq!(&b[0..4], b"glTF");
    let len = u32::from_le_bytes([b[12], b[13], b[14], b[15]]) as usize;
    serde_json::from_slice(&b[20..20 + len]).expect("GLB JSON")
}

#[test]
fn the_glb_of_a_targeted_bake_changes_only_the_targets() {
    let dir = tempdir();
    let path = dir.path().join("forest.gltf");
    write_forest(&path, 20, false, DVec3::ZERO);
    let out = dir.path().join("o");
    ok(
        bake_cli(&path, &out, &["--targets", "ground,tree-0"]),
        "--targets ground,tree-0",
    );
    let before: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("gltf")).expect("json");
    let j = glb_json(&out.join("scene.glb"));
    let nodes = j["nodes"].as_array().expect("nodes");
    assert_eq!(nodes.len(), before["nodes"].as_array().map_or(0, Vec::len));
    let by_name = |n: &str| {
        nodes
            .iter()
            .find(|x| x["name"] == n)
            .unwrap_or_else(|| panic!("node {n}"))
    };
    let has_colour = |m: &serde_json::Value| {
        let k = m.as_u64().expect("mesh index") as usize;
        j["meshes"][k]["primitives"][0]["attributes"]
            .get("COLOR_0")
            .is_some()
    };
    assert!(
        has_colour(&by_name("ground")["mesh"]),
        "the ground is baked"
    );
    assert!(has_colour(&by_name("tree-0")["mesh"]), "tree-0 is baked");
    for k in 1..20 {
        let n = by_name(&format!("tree-{k}"));
        assert_eq!(n["mesh"], 1, "tree-{k} keeps the shared mesh");
        assert!(!has_colour(&n["mesh"]), "tree-{k} carries no bake");
        assert_eq!(n["translation"], before["nodes"][k + 1]["translation"]);
    }
    // Embree traces the same targeted bake through its own instances.
    if backends().contains(&BackendKind::Embree) {
        let e = dir.path().join("e");
        ok(
            bake_cli(&path, &e, &["--targets", "ground", "--backend", "embree"]),
            "embree",
        );
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(e.join("report.json")).expect("report"))
                .expect("json");
        let desc = report["backend"]["description"].as_str().unwrap_or("");
        assert!(desc.contains("instances: 20 of 1 meshes"), "{desc}");
    }
}

/// A point light above the forest, low enough that the trees shadow part of the ground.
const FOREST_LIGHTS: &str = "ambient = [0.2, 0.2, 0.2]\nbeta = 0.5\n[[light]]\nposition = [3.0, -2.0, 6.0]\nintensity = [40.0, 36.0, 30.0]\n";

fn relight_cli(cache: &Path, lights: &Path, out: &Path) -> std::process::Output {
    run_cli([
        "relight".as_ref(),
        cache.as_os_str(),
        "--lights".as_ref(),
        lights.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ])
}

/// The lit columns (r, g, b) of vertices.csv, by row.
fn lit_rows(dir: &Path) -> Vec<Vec<String>> {
    let csv = std::fs::read_to_string(dir.join("vertices.csv")).expect("vertices.csv");
    let mut lines = csv.lines();
    let head: Vec<&str> = lines.next().expect("header").split(',').collect();
    let cols: Vec<usize> = ["r", "g", "b"]
        .iter()
        .map(|c| head.iter().position(|h| h == c).expect("lit column"))
        .collect();
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            cols.iter().map(|&c| f[c].to_string()).collect()
        })
        .collect()
}

#[test]
fn relight_of_a_targeted_bake_equals_the_targeted_bake_with_lights() {
    let dir = tempdir();
    let path = dir.path().join("forest.gltf");
    write_forest(&path, 60, false, DVec3::ZERO);
    let lf = dir.path().join("lights.toml");
    std::fs::write(&lf, FOREST_LIGHTS).expect("lights");
    let lfs = lf.to_str().expect("utf-8 path");
    let (plain, lit, relit) = (
        dir.path().join("plain"),
        dir.path().join("lit"),
        dir.path().join("relit"),
    );
    let t = ["--lmax", "3", "--targets", "ground"];
    ok(bake_cli(&path, &plain, &t), "bake --targets ground");
    ok(
        bake_cli(&path, &lit, &[&t[..], &["--lights", lfs]].concat()),
        "bake --targets ground --lights",
    );
    ok(
        relight_cli(&plain.join("obscurance.cache"), &lf, &relit),
        "relight",
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(relit.join("report.json")).expect("report"))
            .expect("report.json parses");
    assert_eq!(r["rays_traced"], 0, "relight traces no obscurance rays");
    let names = |v: &serde_json::Value| -> Vec<String> {
        v["outputs"]
            .as_array()
            .expect("outputs")
            .iter()
            .map(|f| f.as_str().unwrap_or("").to_string())
            .collect()
    };
    let lit_report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(lit.join("report.json")).expect("report"))
            .expect("report.json parses");
    let files = names(&lit_report);
    // The same files, and the relight's previews (the bake here had none): the trees drawn
    // as occluders around the ground.
    let relit_files = names(&r);
    assert!(
        files.iter().all(|f| relit_files.contains(f))
            && relit_files
                .iter()
                .all(|f| files.contains(f) || f.ends_with(".png")),
        "relight writes what bake --lights writes, and previews: {files:?} vs {relit_files:?}"
    );
    assert!(relit.join("render-lit.png").exists(), "{relit_files:?}");
    assert!(files.iter().any(|f| f == "vertices.csv"));
    for f in files.iter().filter(|f| *f != "report.json") {
        assert!(
            std::fs::read(lit.join(f)).expect("lit file")
                == std::fs::read(relit.join(f)).expect("relit file"),
            "{f} differs between bake --targets --lights and relight of its cache"
        );
    }
    // The ground only: as many rows as its vertices (25 × 25), not the forest's.
    let w = rows(&relit);
    let lit_w = lit_rows(&relit);
    assert_eq!(w.len(), 25 * 25);
    // Eq. (5) by hand: I = (I_A + I_S)·w + I_S, I_S = δ·I·cos α / r², δ = 1 when the light is
    // seen, β = 0.5 when a tree hides it (visibility from a flat BVH over the whole forest).
    let scene = Scene::load_with(&path, &LoadOptions::default()).expect("forest");
    let flat = scene.flatten_all().expect("flatten");
    let bvh = obscurance::backend::build(BackendKind::Bvh, &flat).expect("bvh");
    let light = DVec3::new(3.0, -2.0, 6.0);
    let (mut shadowed, mut lit_count) = (0, 0);
    for ((p, w), rgb) in w.iter().zip(&lit_w) {
        let p = DVec3::from_array(*p);
        let d = light - p;
        let r = d.length();
        let ray = Ray {
            origin: flat.to_local(p + DVec3::Z * 1e-4),
            dir: (d / r).as_vec3(),
        };
        let hidden = bvh.occluded(&ray, (r - 1e-3) as f32);
        let delta = if hidden { 0.5 } else { 1.0 };
        if hidden {
            shadowed += 1;
        } else {
            lit_count += 1;
        }
        let cos = d.z / r;
        for (c, (i_a, i_j)) in [(0.2, 40.0), (0.2, 36.0), (0.2, 30.0)].iter().enumerate() {
            let i_s = delta * i_j * cos / (r * r);
            let want = (i_a + i_s) * w + i_s;
            let got: f64 = rgb[c].parse().expect("number");
            assert!(
                (got - want).abs() <= 1e-4 * want.max(1.0),
                "vertex {p}: channel {c} is {got}, eq. (5) with {} light gives {want}",
                if hidden { "a hidden" } else { "a visible" }
            );
        }
    }
    assert!(
        shadowed > 0 && lit_count > 0,
        "the trees shadow part of the ground ({shadowed} hidden, {lit_count} lit)"
    );
}

#[test]
fn relight_refuses_a_targeted_cache_that_does_not_record_its_targets() {
    let dir = tempdir();
    let path = dir.path().join("forest.gltf");
    write_forest(&path, 20, false, DVec3::ZERO);
    let plain = dir.path().join("plain");
    ok(
        bake_cli(&path, &plain, &["--lmax", "3", "--targets", "ground"]),
        "bake --targets ground",
    );
    let cache_path = plain.join("obscurance.cache");
    let mut c = obscurance::output::cache::read(&cache_path).expect("cache");
    assert_eq!(
        c.params["targets"]["include"][0], "ground",
        "the cache records the targets"
    );
    // What a build before the targets were recorded wrote.
    c.params.as_object_mut().expect("params").remove("targets");
    obscurance::output::cache::write(&cache_path, &c).expect("rewrite");
    let lf = dir.path().join("lights.toml");
    std::fs::write(&lf, FOREST_LIGHTS).expect("lights");
    let out = dir.path().join("relit");
    let o = relight_cli(&cache_path, &lf, &out);
    assert!(!o.status.success(), "a cache of other receivers is refused");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("obscurance.cache") && err.contains("other receivers"),
        "the error names the cache and why: {err}"
    );
    assert!(!out.join("vertices.csv").exists(), "nothing is written");
}

#[test]
fn a_gpu_instanced_textured_gltf_bakes_and_round_trips() {
    // Several EXT_mesh_gpu_instancing instances on one node share its mesh: the GLB carries
    // the first instance's bake (it once re-read a rewritten primitive and failed).
    let dir = tempdir();
    let scene = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/corpus/gltf/instanced-textured.gltf");
    for extra in [&[][..], &["--albedo"][..]] {
        let out = dir.path().join(format!("out{}", extra.len()));
        ok(
            bake_cli(&scene, &out, extra),
            "bake of the GPU-instanced glTF",
        );
        let glb = glb_json(&out.join("scene.glb"));
        assert!(glb["meshes"].as_array().is_some_and(|m| !m.is_empty()));
    }
}

/// A mirrored instance (a node whose transform has a negative determinant) is wound the
/// other way round, as glTF says: its faces, and so the normals made from them when the file
/// has none, stay on the outside, where a cube's own are. Inside out they would face the
/// cube's interior, every ray would hit, and the instance would bake black.
#[test]
fn a_mirrored_instance_keeps_its_faces_outward() {
    let pos: Vec<[f32; 3]> = (0..8)
        .map(|i| [(i & 1) as f32, ((i >> 1) & 1) as f32, ((i >> 2) & 1) as f32])
        .collect();
    let idx: Vec<u32> = obscurance::bench::scenes::BOX_QUADS
        .iter()
        .flat_map(|q| [q[0], q[1], q[2], q[0], q[2], q[3]])
        .collect();
    let nodes = serde_json::json!([
        {"name": "plain", "mesh": 0},
        {"name": "mirrored", "mesh": 0, "translation": [5.0, 0.0, 0.0], "scale": [-1.0, 1.0, 1.0]},
        {"name": "turned", "mesh": 0, "translation": [0.0, 5.0, 0.0], "scale": [1.0, -2.0, -1.0]},
    ]);
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("cubes.gltf");
    std::fs::write(
        &path,
        gltf_doc(&[("cube", pos, idx)], nodes, &[0, 1, 2], &[]),
    )
    .unwrap();
    let mesh = Mesh::load(&path).expect("loads");
    assert_eq!((mesh.vertex_count(), mesh.triangle_count()), (24, 36));
    let normals = obscurance::patch::vertex_normals(&mesh);
    for inst in 0..3 {
        let vs = inst * 8..inst * 8 + 8;
        let centre = vs
            .clone()
            .map(|v| mesh.vertex(v as u32))
            .sum::<glam::Vec3>()
            / 8.0;
        for t in inst * 12..inst * 12 + 12 {
            let [a, b, c] = mesh.triangle(t);
            let out = (b - a).cross(c - a).dot((a + b + c) / 3.0 - centre);
            assert!(
                out > 0.0,
                "instance {inst}, triangle {t} faces inward ({out})"
            );
        }
        for v in vs {
            let out = normals[v].dot(mesh.vertex(v as u32) - centre);
            assert!(
                out > 0.0,
                "instance {inst}, vertex {v}: normal inward ({out})"
            );
        }
    }
}
