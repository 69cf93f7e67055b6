//! `obscurance bench --quick` through the real binary: bench.json has the contract fields other
//! tools read, with sane values, and the plots are written. No timing is asserted (only that
//! timings are positive and finite): the machine may be loaded.

use crate::common::{backend_name, backends, bin, tempdir};
use serde_json::Value;
use std::collections::BTreeSet;

fn num(v: &Value, key: &str, ctx: &str) -> f64 {
    v.get(key)
        .and_then(Value::as_f64)
        .unwrap_or_else(|| panic!("{ctx}: missing number '{key}' in {v}"))
}

fn text<'a>(v: &'a Value, key: &str, ctx: &str) -> &'a str {
    v.get(key)
        .and_then(Value::as_str)
        .unwrap_or_else(|| panic!("{ctx}: missing string '{key}' in {v}"))
}

fn list<'a>(v: &'a Value, key: &str) -> &'a Vec<Value> {
    v.get(key)
        .and_then(Value::as_array)
        .unwrap_or_else(|| panic!("bench.json: missing list '{key}'"))
}

#[test]
fn quick_bench_writes_the_contract() {
    let dir = tempdir();
    let out = std::process::Command::new(bin())
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["bench", "--quick", "--triangles", "20000", "-o"])
        .arg(dir.path())
        .output()
        .unwrap_or_else(|e| panic!("running obscurance bench: {e}"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "bench failed: {stderr}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("kernels") && stdout.contains("convergence"),
        "no table on stdout: {stdout}"
    );

    let path = dir.path().join("bench.json");
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let j: Value = serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("bench.json: {e}"));
    assert!(!text(&j, "cpu", "top").is_empty());
    // The hypervisor's share of the run's CPU time: a fraction, or null where the kernel
    // does not report it (Linux reports it since 2.6.11).
    match j.get("cpu_steal_fraction") {
        Some(Value::Null) if cfg!(target_os = "linux") => panic!("no steal figure on Linux"),
        Some(Value::Null) => {}
        Some(v) => {
            let f = v.as_f64().expect("cpu_steal_fraction: a number");
            assert!((0.0..=1.0).contains(&f), "cpu_steal_fraction {f}");
        }
        None => panic!("bench.json: no cpu_steal_fraction"),
    }
    assert!(
        j.get("embree_version").is_some(),
        "bench.json: no embree_version"
    );

    // Kernels: every backend of this build, both queries, legal widths, both scenes bundled.
    let kernels = list(&j, "kernels");
    let mut seen_backends = BTreeSet::new();
    let mut seen_scenes = BTreeSet::new();
    for k in kernels {
        let ctx = "kernels";
        let scene = text(k, "scene", ctx);
        seen_scenes.insert(scene.to_string());
        seen_backends.insert(text(k, "backend", ctx).to_string());
        let q = text(k, "query", ctx);
        assert!(q == "closest" || q == "occluded", "query {q}");
        let w = num(k, "width", ctx) as u64;
        assert!([1, 4, 8, 16, 64].contains(&w), "width {w}");
        let api = text(k, "api", ctx);
        assert!(
            ["single", "packet", "stream", "batch"].contains(&api),
            "api {api} in {k}"
        );
        assert!(
            k.get("robust").and_then(Value::as_bool).is_some(),
            "robust in {k}"
        );
        assert!(num(k, "threads", ctx) >= 1.0);
        assert!(num(k, "triangles", ctx) > 0.0);
        assert!(num(k, "rays", ctx) > 0.0);
        let m = num(k, "mrays_per_s", ctx);
        assert!(m.is_finite() && m > 0.0, "mrays_per_s {m} in {k}");
        let h = num(k, "hit_fraction", ctx);
        assert!((0.0..=1.0).contains(&h), "hit_fraction {h}");
    }
    for kind in backends() {
        assert!(
            seen_backends.contains(backend_name(kind)),
            "no kernel rows for {}",
            backend_name(kind)
        );
    }
    for s in ["cornell-box", "table-and-chair"] {
        assert!(seen_scenes.contains(s), "no kernel rows for {s}");
    }
    // The same rays must hit the same amount whatever backend, width or query traces them
    // (up to a few grazing rays): the timed work is the same work.
    for s in &seen_scenes {
        let hits: Vec<f64> = kernels
            .iter()
            .filter(|k| text(k, "scene", "") == s)
            .map(|k| num(k, "hit_fraction", ""))
            .collect();
        let (lo, hi) = hits
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(a, b), &h| (a.min(h), b.max(h)));
        assert!(
            hi - lo < 2e-3,
            "{s}: hit fractions differ across kernels: {lo} .. {hi}"
        );
        assert!(hi > 0.0, "{s}: no ray hits anything");
    }

    // Builds: every BVH preset with its memory, and Embree's default build where present.
    let builds = list(&j, "builds");
    for s in &seen_scenes {
        for preset in ["fast", "balanced", "quality"] {
            let b = builds
                .iter()
                .find(|b| {
                    text(b, "scene", "") == s
                        && text(b, "backend", "") == "bvh"
                        && text(b, "preset", "") == preset
                })
                .unwrap_or_else(|| panic!("{s}: no bvh {preset} build row"));
            assert!(num(b, "build_seconds", "builds") > 0.0);
            let bpt = num(b, "bytes_per_triangle", "builds");
            assert!(
                (20.0..400.0).contains(&bpt),
                "{s} {preset}: {bpt} bytes/triangle"
            );
        }
    }
    // Agreement: the BVH and Embree hit the same rays (the bar: 99.99 %).
    let agreement = list(&j, "agreement");
    if backends().len() > 1 {
        // Closest and occluded, against robust and non-robust Embree.
        assert_eq!(agreement.len(), 4 * seen_scenes.len(), "agreement rows");
        assert!(
            builds.iter().any(|b| text(b, "backend", "") == "embree"),
            "no embree build rows"
        );
    }
    for a in agreement {
        let ag = num(a, "agreement", "agreement");
        assert!(ag >= 0.9999, "agreement {ag} in {a}");
        let leaks = num(a, "leaks", "agreement");
        assert!(leaks <= num(a, "disagreements", "agreement"), "{a}");
        let dt = num(a, "max_t_difference", "agreement");
        assert!(dt < 1e-3, "max_t_difference {dt} in {a}");
    }

    // Pipeline: one row per scene and backend, on the kernel set's origins at
    // samples_per_patch each (the kernel set has 64 per origin); ρ linear needs closest hits.
    let pipeline = list(&j, "pipeline");
    assert_eq!(pipeline.len(), seen_scenes.len() * backends().len());
    for p in pipeline {
        for key in ["bake_mrays_per_s", "kernel_mrays_per_s"] {
            let v = num(p, key, "pipeline");
            assert!(v.is_finite() && v > 0.0, "{key} {v}");
        }
        let scene = text(p, "scene", "pipeline");
        assert_eq!(text(p, "query", "pipeline"), "closest", "{scene}");
        let origins = kernels
            .iter()
            .find(|k| text(k, "scene", "") == scene)
            .map(|k| num(k, "rays", "") / 64.0)
            .unwrap_or(0.0);
        assert_eq!(
            num(p, "patches", "pipeline"),
            origins,
            "{scene}: pipeline patches"
        );
        let per = num(p, "samples_per_patch", "pipeline");
        assert!(per >= 256.0, "{scene}: {per} samples per patch");
        assert_eq!(
            num(p, "rays", "pipeline"),
            origins * per,
            "{scene}: the pipeline traced another ray count than its patches × samples"
        );
    }

    // Convergence: every backend × sampler; Sobol's error falls with samples.
    let conv = list(&j, "convergence");
    for c in conv {
        let ctx = "convergence";
        text(c, "scene", ctx);
        text(c, "backend", ctx);
        let s = text(c, "sampler", ctx);
        assert!(["random", "sobol", "adaptive"].contains(&s), "sampler {s}");
        assert!(num(c, "samples", ctx) > 0.0);
        assert!(num(c, "seconds", ctx) >= 0.0);
        let (rmse, max) = (num(c, "rmse", ctx), num(c, "max_error", ctx));
        assert!(
            rmse.is_finite() && rmse >= 0.0 && max >= rmse,
            "rmse {rmse} max {max}"
        );
    }
    for kind in backends() {
        for sampler in ["random", "sobol", "adaptive"] {
            let mut rows: Vec<(f64, f64)> = conv
                .iter()
                .filter(|c| {
                    text(c, "backend", "") == backend_name(kind)
                        && text(c, "sampler", "") == sampler
                })
                .map(|c| (num(c, "samples", ""), num(c, "rmse", "")))
                .collect();
            assert!(
                rows.len() >= 2,
                "{} {sampler}: {} convergence rows",
                backend_name(kind),
                rows.len()
            );
            rows.sort_by(|a, b| a.0.total_cmp(&b.0));
            if sampler == "sobol" {
                let (first, last) = (rows[0], rows[rows.len() - 1]);
                assert!(
                    last.0 >= 16.0 * first.0,
                    "sobol: samples {first:?} .. {last:?}"
                );
                // At 64× the samples Sobol's error falls far more than 4× (random's 1/√n rate).
                assert!(last.1 < first.1 / 4.0, "sobol rmse does not fall: {rows:?}");
                assert!(
                    last.1 < 0.01,
                    "sobol rmse at {} samples is {}",
                    last.0,
                    last.1
                );
            }
        }
    }

    // Relight against a full bake.
    let relight = list(&j, "relight");
    assert_eq!(relight.len(), 1);
    for r in relight {
        assert_eq!(text(r, "scene", "relight"), "table-and-chair");
        for key in ["bake_seconds", "relight_seconds", "ratio"] {
            let v = num(r, key, "relight");
            assert!(v.is_finite() && v > 0.0, "relight {key} {v}");
        }
    }

    // An incremental update against a full bake: the bundled room's chair moved 40 cm with
    // L_max = 50 re-traces a fraction of the rays and writes the full bake's bytes.
    let update = list(&j, "update");
    let room = update
        .iter()
        .find(|u| text(u, "scene", "update") == "table-and-chair")
        .unwrap_or_else(|| panic!("no update row for the room: {update:?}"));
    assert_eq!(text(room, "object", "update"), "chair");
    assert_eq!(num(room, "lmax", "update"), 50.0);
    assert_eq!(room.get("identical"), Some(&Value::Bool(true)), "{room}");
    let (full, upd) = (num(room, "full_rays", ""), num(room, "update_rays", ""));
    assert!(upd > 0.0 && upd < 0.5 * full, "update rays {upd} of {full}");
    assert!(num(room, "triangles_changed", "") > 0.0);

    for name in ["convergence.png", "convergence.svg"] {
        let p = dir.path().join(name);
        let meta = std::fs::metadata(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert!(meta.len() > 1000, "{name} is only {} bytes", meta.len());
    }
    let png = std::fs::read(dir.path().join("convergence.png")).unwrap_or_default();
    assert_eq!(
        &png[..8],
        b"\x89PNG\r\n\x1a\n",
        "convergence.png is not a PNG"
    );
    let svg = std::fs::read_to_string(dir.path().join("convergence.svg")).unwrap_or_default();
    assert!(
        svg.contains("<svg") && svg.contains("<polyline"),
        "convergence.svg has no curves"
    );
    // The reference is cached: a second quick run would reuse it.
    let cache = std::fs::read_dir(dir.path().join(".bench-cache"))
        .map(|d| d.count())
        .unwrap_or(0);
    assert!(cache >= 1, "no reference in .bench-cache");
}

/// `--only` and `--scenes` restrict the run; an unknown part is a clear error.
#[test]
fn bench_runs_only_what_is_asked() {
    let dir = tempdir();
    let out = std::process::Command::new(bin())
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "bench",
            "--quick",
            "--only",
            "kernels",
            "--scenes",
            "cornell-box",
            "-o",
        ])
        .arg(dir.path())
        .output()
        .unwrap_or_else(|e| panic!("running obscurance bench: {e}"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "bench failed: {stderr}");
    let path = dir.path().join("bench.json");
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let j: Value = serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("bench.json: {e}"));
    let kernels = list(&j, "kernels");
    assert!(!kernels.is_empty());
    assert!(
        kernels
            .iter()
            .all(|k| text(k, "scene", "kernels") == "cornell-box"),
        "other scenes measured"
    );
    for key in ["pipeline", "convergence", "relight", "update"] {
        assert!(list(&j, key).is_empty(), "{key} ran though not asked for");
    }

    let out = std::process::Command::new(bin())
        .args(["bench", "--quick", "--only", "kernals", "-o"])
        .arg(dir.path())
        .output()
        .unwrap_or_else(|e| panic!("running obscurance bench: {e}"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("kernals") && stderr.contains("convergence"),
        "unclear error: {stderr}"
    );
}

/// The Stanford bunny (Debian glmark2-data, installed by scripts/setup): a mesh the project
/// does not ship.
const BUNNY: &str = "/usr/share/glmark2/models/bunny.obj";

fn run_bench(args: &[&std::ffi::OsStr]) -> std::process::Output {
    std::process::Command::new(bin())
        .arg("bench")
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("running obscurance bench: {e}"))
}

#[test]
fn bench_measures_a_users_scene_in_every_part_with_a_report_and_compare() {
    assert!(
        std::path::Path::new(BUNNY).is_file(),
        "{BUNNY} missing: run scripts/setup (apt-get install glmark2-data)"
    );
    // The scene under a name of the user's, given as a folder: rows are named by file stem.
    let dir = tempdir();
    let scenes = dir.path().join("mine");
    std::fs::create_dir_all(&scenes).unwrap();
    let scene = scenes.join("my-bunny.obj");
    std::fs::copy(BUNNY, &scene).unwrap();
    let out_dir = dir.path().join("out");
    let out = run_bench(&[
        "--quick".as_ref(),
        scenes.as_os_str(),
        "-o".as_ref(),
        out_dir.as_os_str(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "bench failed: {stderr}");
    assert!(
        stderr.contains("step 1/") && stderr.contains("s left"),
        "no progress lines (part, step, time left): {stderr}"
    );
    let json = out_dir.join("bench.json");
    let j: Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let mut sections = vec!["kernels", "builds", "pipeline", "convergence", "relight"];
    if backends().len() > 1 {
        sections.push("agreement");
    }
    for section in sections {
        let rows = list(&j, section);
        assert!(!rows.is_empty(), "{section}: no rows");
        for r in rows {
            assert_eq!(text(r, "scene", section), "my-bunny", "{section}: {r}");
            let path = text(r, "scene_path", section);
            assert!(
                path.ends_with("my-bunny.obj"),
                "{section}: scene_path {path}"
            );
        }
    }
    // No bundled or procedural scene slipped in.
    assert!(
        list(&j, "kernels")
            .iter()
            .all(|k| text(k, "scene", "") == "my-bunny")
    );
    // Convergence: Owen-Sobol, random and adaptive on every backend, against a reference kept
    // as an ordinary obscurance cache.
    let conv = list(&j, "convergence");
    for kind in backends() {
        for sampler in ["random", "sobol", "adaptive"] {
            assert!(
                conv.iter()
                    .any(|c| text(c, "backend", "") == backend_name(kind)
                        && text(c, "sampler", "") == sampler),
                "no {sampler} convergence rows for {}",
                backend_name(kind)
            );
        }
    }
    let cache: Vec<_> = std::fs::read_dir(out_dir.join(".bench-cache"))
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    assert_eq!(cache.len(), 1, "reference cache: {cache:?}");
    let head = std::fs::read(&cache[0]).unwrap();
    assert_eq!(
        &head[..8],
        b"\x89OBSCACH",
        "reference is not an obscurance cache"
    );

    // report.html: one self-contained page naming the scene, with inline SVG plots.
    let html = std::fs::read_to_string(out_dir.join("report.html")).unwrap();
    assert!(
        html.contains("my-bunny"),
        "report.html does not name the scene"
    );
    assert!(
        html.matches("<svg").count() >= 2,
        "report.html: expected the width bars and the error-against-time plot inline"
    );
    for needle in ["<script", "<link", "<img", "src=", "url(", "@import"] {
        assert!(
            !html.contains(needle),
            "report.html is not self-contained: {needle}"
        );
    }
    for heading in [
        "Kernels",
        "Builds",
        "Pipeline efficiency",
        "Error against time",
        "CPU",
    ] {
        assert!(html.contains(heading), "report.html: no {heading}");
    }
    assert!(html.contains("How to read this"));

    // compare: against itself nothing regressed; a copy with one kernel row twice as slow
    // (and one build row dropped) fails and says which.
    let same = run_bench(&["compare".as_ref(), json.as_os_str(), json.as_os_str()]);
    assert!(
        same.status.success(),
        "compare against itself: {}",
        String::from_utf8_lossy(&same.stdout)
    );
    let mut slow = j.clone();
    let k0 = &mut slow["kernels"][0];
    let m = k0["mrays_per_s"].as_f64().unwrap();
    k0["mrays_per_s"] = serde_json::json!(m / 2.0);
    slow["builds"].as_array_mut().unwrap().pop();
    let slow_path = dir.path().join("slow.json");
    std::fs::write(&slow_path, serde_json::to_vec(&slow).unwrap()).unwrap();
    let cmp = run_bench(&["compare".as_ref(), json.as_os_str(), slow_path.as_os_str()]);
    let stdout = String::from_utf8_lossy(&cmp.stdout);
    assert!(
        !cmp.status.success(),
        "a slowed row passed compare: {stdout}"
    );
    assert_eq!(stdout.matches("SLOWER").count(), 1, "{stdout}");
    assert!(stdout.contains("only in old: builds"), "{stdout}");
    // A generous threshold lets the halved row pass.
    let lax = run_bench(&[
        "compare".as_ref(),
        json.as_os_str(),
        slow_path.as_os_str(),
        "--threshold".as_ref(),
        "0.6".as_ref(),
    ]);
    assert!(
        lax.status.success(),
        "{}",
        String::from_utf8_lossy(&lax.stdout)
    );

    // A second run reads the cached reference back and judges against the same values.
    let again = run_bench(&[
        "--quick".as_ref(),
        "--only".as_ref(),
        "convergence".as_ref(),
        scene.as_os_str(),
        "-o".as_ref(),
        out_dir.as_os_str(),
    ]);
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(again.status.success(), "{stderr}");
    assert!(
        stderr.contains("reference from"),
        "reference not reused: {stderr}"
    );
    let j2: Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let rmse = |j: &Value| -> Vec<(String, f64)> {
        list(j, "convergence")
            .iter()
            .filter(|c| text(c, "sampler", "") != "adaptive")
            .map(|c| {
                let key = format!(
                    "{} {} {}",
                    text(c, "backend", ""),
                    text(c, "sampler", ""),
                    num(c, "samples", "")
                );
                (key, num(c, "rmse", ""))
            })
            .collect()
    };
    assert_eq!(
        rmse(&j),
        rmse(&j2),
        "errors against the cached reference differ"
    );
}

#[test]
fn bench_refuses_an_unknown_scene_name_or_a_missing_path() {
    let dir = tempdir();
    let out = run_bench(&[
        "--quick".as_ref(),
        "--scenes".as_ref(),
        "mything".as_ref(),
        "-o".as_ref(),
        dir.path().as_os_str(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "unknown scene accepted: {stderr}");
    assert!(
        stderr.contains("mything"),
        "error does not name it: {stderr}"
    );
    let missing = dir.path().join("not-here.obj");
    let out = run_bench(&[
        "--quick".as_ref(),
        missing.as_os_str(),
        "-o".as_ref(),
        dir.path().as_os_str(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "missing path accepted: {stderr}");
    assert!(
        stderr.contains("not-here.obj"),
        "error does not name it: {stderr}"
    );
    assert!(
        !dir.path().join("bench.json").exists(),
        "bench.json written for a failed run"
    );
}

/// A bundled scene named while the bundled scenes cannot be found (a binary copied out of the
/// tree) is refused with that reason, not mistaken for a shared scene.
#[test]
fn bench_says_when_the_bundled_scenes_are_not_found() {
    let dir = tempdir();
    let exe = dir.path().join("obscurance");
    std::fs::copy(bin(), &exe).unwrap();
    let out = std::process::Command::new(&exe)
        .args([
            "bench",
            "--quick",
            "--only",
            "pipeline",
            "--scenes",
            "cornell-box",
            "-o",
        ])
        .arg(dir.path())
        .current_dir(dir.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "accepted without its folder: {stderr}"
    );
    assert!(
        stderr.contains("cornell-box") && stderr.contains("bundled scenes were not found"),
        "error does not say why: {stderr}"
    );
    assert!(!stderr.contains("--shared"), "sent to --shared: {stderr}");
}
