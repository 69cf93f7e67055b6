//! Cluster bakes: `bake --shard I/N` + `merge` give byte-identical files to one bake, shard
//! specs from the schedulers' environments, the split, merge errors naming the shard, and the
//! real path through a single-node Slurm (deploy/slurm/ on scripts/slurm-local), with one
//! failed shard resubmitted. The Kubernetes manifests are checked for their required fields
//! only: no cluster runs them here.

use crate::common::{bin, run_cli, tempdir};
use obscurance::job::shard::{ShardSpec, shard_ranges};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn table() -> PathBuf {
    repo().join("scenes/table-and-chair.obj")
}

/// The options of every bake here: small, per-vertex.
const VERTEX: [&str; 4] = ["--samples", "16", "--per-vertex", "--no-preview"];

fn ok(out: std::process::Output, what: &str) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{what} failed: {err}");
    err
}

fn failure(out: std::process::Output, what: &str) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{what} should fail, stderr: {err}");
    err
}

fn bake(scene: &Path, out: &Path, extra: &[&str]) {
    let mut args = vec![
        "bake".to_string(),
        scene.display().to_string(),
        "-o".into(),
        out.display().to_string(),
        "-q".into(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    ok(run_cli(&args), &format!("bake {extra:?}"));
}

fn bake_shards(scene: &Path, dir: &Path, n: u32, extra: &[&str]) {
    for i in 0..n {
        let spec = format!("{i}/{n}");
        let mut e = extra.to_vec();
        e.extend(["--shard", &spec]);
        bake(scene, dir, &e);
    }
}

fn merge(dir: &Path, out: &Path) -> std::process::Output {
    run_cli([
        "merge".as_ref(),
        dir.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ])
}

/// Every file of `a` except report.json is in `b` with the same bytes; returns how many.
fn assert_same_files(a: &Path, b: &Path) -> usize {
    let mut n = 0;
    let mut names: Vec<_> = std::fs::read_dir(a)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .collect();
    names.sort();
    for p in names {
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        if name == "report.json" {
            continue;
        }
        let want = std::fs::read(&p).unwrap();
        let got = std::fs::read(b.join(&name))
            .unwrap_or_else(|e| panic!("{name} missing from {}: {e}", b.display()));
        assert!(
            want == got,
            "{name} differs between {} and {}",
            a.display(),
            b.display()
        );
        n += 1;
    }
    n
}

fn report(dir: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(dir.join("report.json")).unwrap()).unwrap()
}

#[test]
fn shard_specs_from_flags_and_environments() {
    let none = |_: &str| None;
    assert_eq!(
        ShardSpec::resolve(Some("2/4"), None, none).unwrap(),
        ShardSpec { index: 2, count: 4 }
    );
    assert_eq!(
        ShardSpec::resolve(Some("0/1"), Some(1), none).unwrap(),
        ShardSpec { index: 0, count: 1 }
    );
    for bad in ["4/4", "1/0", "x/2", "3", "-1/2", "1/2/3"] {
        assert!(
            ShardSpec::resolve(Some(bad), None, none).is_err(),
            "{bad} accepted"
        );
    }
    assert!(
        ShardSpec::resolve(Some("1/4"), Some(3), none).is_err(),
        "--shard and --shards disagree"
    );
    let slurm = |k: &str| match k {
        "SLURM_ARRAY_TASK_ID" => Some("3".to_string()),
        "SLURM_ARRAY_TASK_COUNT" => Some("5".to_string()),
        _ => None,
    };
    assert_eq!(
        ShardSpec::resolve(Some("auto"), None, slurm).unwrap(),
        ShardSpec { index: 3, count: 5 }
    );
    // A retried Slurm task (--array=3) sees a count of 1: --shards wins.
    let retry = |k: &str| match k {
        "SLURM_ARRAY_TASK_ID" => Some("3".to_string()),
        "SLURM_ARRAY_TASK_COUNT" => Some("1".to_string()),
        _ => None,
    };
    assert_eq!(
        ShardSpec::resolve(Some("auto"), Some(5), retry).unwrap(),
        ShardSpec { index: 3, count: 5 }
    );
    assert!(
        ShardSpec::resolve(Some("auto"), None, retry).is_err(),
        "index 3 of 1 accepted"
    );
    let k8s = |k: &str| (k == "JOB_COMPLETION_INDEX").then(|| "1".to_string());
    assert_eq!(
        ShardSpec::resolve(None, Some(2), k8s).unwrap(),
        ShardSpec { index: 1, count: 2 }
    );
    let e = ShardSpec::resolve(None, None, k8s).unwrap_err().to_string();
    assert!(e.contains("--shards"), "{e}");
    let e = ShardSpec::resolve(Some("auto"), Some(2), none)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("SLURM_ARRAY_TASK_ID") && e.contains("JOB_COMPLETION_INDEX"),
        "{e}"
    );
    let garbage = |k: &str| (k == "SLURM_ARRAY_TASK_ID").then(|| "two".to_string());
    assert!(ShardSpec::resolve(None, Some(2), garbage).is_err());
}

#[test]
fn shards_tile_the_order_on_tile_edges_balanced() {
    for (patches, tile, n) in [
        (35695usize, 64usize, 4u32),
        (1000, 64, 3),
        (10, 64, 4),
        (0, 64, 2),
        (640, 64, 10),
        (641, 1, 7),
    ] {
        let r = shard_ranges(patches, tile, n);
        assert_eq!(r.len(), n as usize);
        assert_eq!(r[0].start, 0);
        assert_eq!(r[r.len() - 1].end, patches);
        for w in r.windows(2) {
            assert_eq!(w[0].end, w[1].start, "{patches} {tile} {n}: not contiguous");
        }
        for s in &r[..r.len() - 1] {
            assert!(
                s.end % tile == 0 || s.end == patches,
                "{patches} {tile} {n}: {s:?} splits a tile"
            );
        }
        let (lo, hi) = (
            r.iter().map(|s| s.len()).min().unwrap(),
            r.iter().map(|s| s.len()).max().unwrap(),
        );
        let ideal = patches / n as usize;
        if ideal >= tile {
            assert!(hi - lo <= tile, "{patches} {tile} {n}: sizes {lo}..{hi}");
        }
    }
}

#[test]
fn merged_shards_equal_one_bake_byte_for_byte() {
    let t = tempdir();
    let full = t.path().join("full");
    bake(&table(), &full, &["--samples", "16", "--per-vertex"]);
    for n in [1u32, 3, 5] {
        let shards = t.path().join(format!("shards{n}"));
        bake_shards(&table(), &shards, n, &["--samples", "16", "--per-vertex"]);
        let merged = t.path().join(format!("merged{n}"));
        ok(merge(&shards, &merged), "merge");
        let files = assert_same_files(&full, &merged);
        assert_eq!(files, 5, "cache, csv, ply, glb, render");
        let (a, b) = (report(&full), report(&merged));
        assert_eq!(a["rays_traced"], b["rays_traced"]);
        assert_eq!(a["patches"], b["patches"]);
        assert_eq!(a["skipped"], b["skipped"]);
        assert_eq!(b["params"]["cluster"]["shards"], n);
        // Summed timings: at least the sum of the shards' traces.
        let per: f64 = b["params"]["cluster"]["per_shard"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["timings"]["trace"].as_f64().unwrap())
            .sum();
        assert!((b["timings"]["trace"].as_f64().unwrap() - per).abs() < 1e-9);
        let rays: u64 = b["params"]["cluster"]["per_shard"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["rays_traced"].as_u64().unwrap())
            .sum();
        assert_eq!(Some(rays), a["rays_traced"].as_u64());
    }
    // A lightmap bake, adaptive sampling on, with more shards than make sense.
    let cornell = repo().join("scenes/cornell-box.obj");
    let lm = [
        "--samples",
        "64",
        "--error",
        "0.02",
        "--min-samples",
        "16",
        "--lightmap",
        "48",
    ];
    let full = t.path().join("lm-full");
    bake(&cornell, &full, &lm);
    let shards = t.path().join("lm-shards");
    bake_shards(&cornell, &shards, 4, &lm);
    let merged = t.path().join("lm-merged");
    ok(merge(&shards, &merged), "merge lightmap");
    assert!(
        assert_same_files(&full, &merged) >= 5,
        "exr, glb, cache, pngs"
    );
}

#[test]
fn merge_errors_name_the_shard() {
    let t = tempdir();
    let dir = t.path().join("shards");
    bake_shards(&table(), &dir, 4, &VERTEX);
    let out = t.path().join("out");
    let full = t.path().join("full");
    bake(&table(), &full, &VERTEX);

    // Missing.
    let m2 = dir.join("shard-2-of-4.json");
    let saved = std::fs::read(&m2).unwrap();
    std::fs::remove_file(&m2).unwrap();
    let e = failure(merge(&dir, &out), "merge without shard 2");
    assert!(e.contains("missing shard 2/4"), "{e}");
    std::fs::write(&m2, &saved).unwrap();

    // Duplicated.
    let copy = dir.join("shard-2-of-4-copy.json");
    std::fs::copy(&m2, &copy).unwrap();
    let e = failure(merge(&dir, &out), "merge with a duplicate");
    assert!(
        e.contains("duplicate shard") && e.contains("shard 2/4"),
        "{e}"
    );
    std::fs::remove_file(&copy).unwrap();

    // Overlapping: a manifest claiming more patches than its split.
    let text = String::from_utf8(saved.clone()).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let start = v["range"][0].as_u64().unwrap();
    v["range"][0] = (start - 64).into();
    std::fs::write(&m2, serde_json::to_vec(&v).unwrap()).unwrap();
    let e = failure(merge(&dir, &out), "merge with overlapping shards");
    assert!(e.contains("shard 2/4") && e.contains("overlaps"), "{e}");
    std::fs::write(&m2, &saved).unwrap();

    // Another shard count.
    let other = t.path().join("other");
    bake(
        &table(),
        &other,
        &[
            "--samples",
            "16",
            "--per-vertex",
            "--no-preview",
            "--shard",
            "1/2",
        ],
    );
    std::fs::copy(
        other.join("shard-1-of-2.json"),
        dir.join("shard-1-of-2.json"),
    )
    .unwrap();
    let e = failure(merge(&dir, &out), "merge with a shard of another split");
    assert!(e.contains("shard 1/2") && e.contains("shard count"), "{e}");
    std::fs::remove_file(dir.join("shard-1-of-2.json")).unwrap();

    // Mismatched parameters: shard 3 re-baked with another sample count.
    let m3 = dir.join("shard-3-of-4.json");
    let saved3 = std::fs::read(&m3).unwrap();
    let saved3c = std::fs::read(dir.join("shard-3-of-4.cache")).unwrap();
    bake(
        &table(),
        &dir,
        &[
            "--samples",
            "32",
            "--per-vertex",
            "--no-preview",
            "--shard",
            "3/4",
        ],
    );
    let e = failure(merge(&dir, &out), "merge with mismatched parameters");
    assert!(
        e.contains("shard 3/4") && e.contains("samples 32 vs 16"),
        "{e}"
    );

    // Mismatched scene hash.
    let mut v: serde_json::Value = serde_json::from_slice(&saved3).unwrap();
    v["scene_hash"] = "0123456789abcdef".into();
    std::fs::write(&m3, serde_json::to_vec(&v).unwrap()).unwrap();
    std::fs::write(dir.join("shard-3-of-4.cache"), &saved3c).unwrap();
    let e = failure(merge(&dir, &out), "merge with another scene's shard");
    assert!(e.contains("shard 3/4") && e.contains("scene hash"), "{e}");
    std::fs::write(&m3, &saved3).unwrap();

    // Corrupt partial: one flipped bit.
    let c1 = dir.join("shard-1-of-4.cache");
    let mut bytes = std::fs::read(&c1).unwrap();
    let k = bytes.len() / 2;
    bytes[k] ^= 0x10;
    std::fs::write(&c1, &bytes).unwrap();
    let e = failure(merge(&dir, &out), "merge with a corrupt partial");
    assert!(
        e.contains("corrupt partial of shard 1/4") && e.contains("shard-1-of-4.cache"),
        "{e}"
    );
    // A missing partial.
    std::fs::remove_file(&c1).unwrap();
    let e = failure(merge(&dir, &out), "merge with a missing partial");
    assert!(
        e.contains("shard-1-of-4.cache") && e.contains("partial of shard 1/4"),
        "{e}"
    );
    assert!(
        !out.join("scene.glb").exists(),
        "a failed merge wrote outputs"
    );

    // Re-running the broken shard repairs the merge.
    bake(
        &table(),
        &dir,
        &[
            "--samples",
            "16",
            "--per-vertex",
            "--no-preview",
            "--shard",
            "1/4",
        ],
    );
    ok(merge(&dir, &out), "merge after re-running shard 1");
    assert_eq!(assert_same_files(&full, &out), 4);

    // Bad invocations.
    let e = failure(
        run_cli([
            "merge",
            t.path().join("nothing-here").to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ]),
        "merge of a missing dir",
    );
    assert!(e.contains("nothing-here"), "{e}");
    let empty = t.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let e = failure(merge(&empty, &out), "merge of an empty dir");
    assert!(e.contains("no shard manifests"), "{e}");
    let lights = t.path().join("l.toml");
    std::fs::write(&lights, "ambient = [0.1, 0.1, 0.1]\nbeta = 0.5\n[[light]]\nposition = [0.0, 5.0, 0.0]\nintensity = [1.0, 1.0, 1.0]\n").unwrap();
    let e = failure(
        run_cli([
            "bake",
            table().to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--shard",
            "0/2",
            "--lights",
            lights.to_str().unwrap(),
        ]),
        "sharded bake with lights",
    );
    assert!(e.contains("--lights cannot be sharded"), "{e}");
    let e = failure(
        run_cli([
            "bake",
            table().to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--shard",
            "4/4",
        ]),
        "shard 4/4",
    );
    assert!(e.contains("out of range"), "{e}");
}

// ---------------------------------------------------------------------------------------------
// Kubernetes manifests: parsed, not run.
// ---------------------------------------------------------------------------------------------

#[test]
fn k8s_manifests_have_the_required_fields() {
    let dir = repo().join("deploy/k8s");
    let bake = std::fs::read_to_string(dir.join("bake-indexed-job.yaml")).unwrap();
    let merge = std::fs::read_to_string(dir.join("merge-job.yaml")).unwrap();
    for (name, text) in [("bake", &bake), ("merge", &merge)] {
        for key in [
            "apiVersion: batch/v1",
            "kind: Job",
            "restartPolicy: Never",
            "persistentVolumeClaim:",
            "claimName:",
            "mountPath: /data",
        ] {
            assert!(text.contains(key), "{name} job lacks '{key}'");
        }
        assert!(!text.contains('\t'), "{name}: tabs in YAML");
    }
    for key in [
        "completionMode: Indexed",
        "completions: 4",
        "parallelism:",
        "--shards",
        "\"4\"",
        "backoffLimitPerIndex:",
    ] {
        assert!(bake.contains(key), "bake job lacks '{key}'");
    }
    assert!(merge.contains("merge"), "merge job does not merge");
    // The bake job's container arguments are a valid bake --shards invocation of this CLI.
    let args: Vec<String> = bake
        .lines()
        .skip_while(|l| !l.trim_start().starts_with("args:"))
        .skip(1)
        .take_while(|l| l.trim_start().starts_with("- "))
        .map(|l| l.trim_start()[2..].trim().trim_matches('"').to_string())
        .collect();
    assert!(
        args.first().is_some_and(|a| a == "bake") && args.iter().any(|a| a == "--shards"),
        "{args:?}"
    );
}

// ---------------------------------------------------------------------------------------------
// Slurm, for real.
// ---------------------------------------------------------------------------------------------

/// A single-node Slurm from scripts/slurm-local, stopped on drop (every exit path, panics too).
struct Slurm {
    dir: tempfile::TempDir,
    conf: PathBuf,
}

impl Slurm {
    /// Start it; `None` (with a clear message) when that is impossible and not required.
    fn start() -> Option<Slurm> {
        let required = std::env::var("OBSCURANCE_REQUIRE_SLURM").is_ok_and(|v| v == "1");
        let dir = tempdir();
        let script = repo().join("scripts/slurm-local");
        let out = Command::new(&script).arg("start").arg(dir.path()).output();
        let why = match out {
            Ok(o) if o.status.success() => {
                let conf = dir.path().join("slurm.conf");
                return Some(Slurm { dir, conf });
            }
            Ok(o) => format!(
                "{}{}",
                String::from_utf8_lossy(&o.stdout),
                String::from_utf8_lossy(&o.stderr)
            ),
            Err(e) => format!("cannot run {}: {e}", script.display()),
        };
        // A failed start stops what it started; make sure.
        let _ = Command::new(&script).arg("stop").arg(dir.path()).status();
        if required {
            panic!("OBSCURANCE_REQUIRE_SLURM=1 but Slurm could not be started: {why}");
        }
        eprintln!(
            "SKIPPED: cluster Slurm test: cannot start a local Slurm (scripts/slurm-local start; needs root and `scripts/slurm-local install`): {why}"
        );
        None
    }

    fn cmd(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf)
            .env("OBSCURANCE_BIN", bin())
            .env_remove("OBSCURANCE_FAIL_SHARD");
        c
    }

    /// `deploy/slurm/submit ARGS`, returning (array job id, merge job id).
    fn submit(&self, fail_shard: Option<u32>, args: &[&str]) -> (String, String) {
        let mut c = self.cmd(repo().join("deploy/slurm/submit"));
        c.args(args);
        if let Some(k) = fail_shard {
            c.env("OBSCURANCE_FAIL_SHARD", k.to_string());
        }
        let out = c.output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(
            out.status.success(),
            "submit failed: {text}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let id = |what: &str| {
            text.lines()
                .find_map(|l| l.strip_prefix(what).map(|s| s.trim().to_string()))
                .unwrap_or_else(|| panic!("no '{what}' in {text}"))
        };
        (id("bake "), id("merge "))
    }

    /// Wait until every task of `job` has ended; returns their states (no accounting: from
    /// `scontrol show job`).
    fn wait(&self, job: &str) -> Vec<String> {
        let start = Instant::now();
        loop {
            let out = self
                .cmd("scontrol")
                .args(["show", "job", job])
                .output()
                .unwrap();
            let text = String::from_utf8_lossy(&out.stdout).into_owned();
            let states: Vec<String> = text
                .split_whitespace()
                .filter_map(|w| w.strip_prefix("JobState="))
                .map(String::from)
                .collect();
            let running = states.is_empty()
                || states.iter().any(|s| {
                    matches!(
                        s.as_str(),
                        "PENDING" | "RUNNING" | "CONFIGURING" | "COMPLETING" | "SUSPENDED"
                    )
                });
            if !running {
                return states;
            }
            assert!(
                start.elapsed() < Duration::from_secs(300),
                "job {job} did not finish in 5 min: {text}\nlogs in {}",
                self.dir.path().display()
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}

impl Drop for Slurm {
    fn drop(&mut self) {
        let _ = Command::new(repo().join("scripts/slurm-local"))
            .arg("stop")
            .arg(self.dir.path())
            .status();
    }
}

#[test]
fn slurm_array_bake_with_a_failed_shard_resubmitted() {
    let Some(slurm) = Slurm::start() else { return };
    let t = tempdir();
    let full = t.path().join("full");
    bake(&table(), &full, &["--samples", "16", "--per-vertex"]);
    let out = t.path().join("cluster");
    let scene = table();
    let args = [
        scene.to_str().unwrap(),
        out.to_str().unwrap(),
        "4",
        "--samples",
        "16",
        "--per-vertex",
    ];

    // Shard 2 fails: the merge job must be cancelled, not left pending (kill-on-invalid-dep).
    let (bake_job, merge_job) = slurm.submit(Some(2), &args);
    let states = slurm.wait(&bake_job);
    assert_eq!(states.len(), 4, "{states:?}");
    assert_eq!(
        states.iter().filter(|s| *s == "COMPLETED").count(),
        3,
        "{states:?}"
    );
    assert_eq!(
        states.iter().filter(|s| *s == "FAILED").count(),
        1,
        "{states:?}"
    );
    let m = slurm.wait(&merge_job);
    assert_eq!(m, ["CANCELLED"], "merge job after a failed shard");
    assert!(!out.join("shards/shard-2-of-4.json").exists());
    assert!(!out.join("scene.glb").exists());
    let e = failure(
        merge(&out.join("shards"), &t.path().join("early")),
        "merge with shard 2 missing",
    );
    assert!(e.contains("missing shard 2/4"), "{e}");

    // Resubmit just shard 2 (it sees SLURM_ARRAY_TASK_COUNT=1; the script passes N), and merge.
    let mut retry = vec!["--array", "2"];
    retry.extend(args);
    let (bake_job, merge_job) = slurm.submit(None, &retry);
    assert_eq!(slurm.wait(&bake_job), ["COMPLETED"]);
    let m = slurm.wait(&merge_job);
    let logs: String = std::fs::read_dir(out.join("logs"))
        .unwrap()
        .filter_map(|e| std::fs::read_to_string(e.unwrap().path()).ok())
        .collect();
    assert_eq!(m, ["COMPLETED"], "merge job; logs:\n{logs}");
    assert!(
        logs.contains("shard 2/4 -> ") && logs.contains("merged "),
        "{logs}"
    );
    assert_eq!(assert_same_files(&full, &out), 5);
    let r = report(&out);
    assert_eq!(r["rays_traced"], report(&full)["rays_traced"]);
    assert_eq!(r["params"]["cluster"]["shards"], 4);
}

/// Skipping open patches never changes w, so it is not result-defining: shards baked with and
/// without `--no-skip` merge, into the same w files as one bake (only the cache, which keeps
/// each patch's sample count, and the report's counts tell them apart).
#[test]
fn shards_with_and_without_skipping_merge_into_the_same_w() {
    // More samples than one batch: the open-sky test only skips where rays remain to save.
    let vertex = ["--samples", "128", "--per-vertex", "--no-preview"];
    let t = tempdir();
    let full = t.path().join("full");
    bake(&table(), &full, &vertex);
    let shards = t.path().join("shards");
    bake(
        &table(),
        &shards,
        &[&vertex[..], &["--shard", "0/3"]].concat(),
    );
    bake(
        &table(),
        &shards,
        &[&vertex[..], &["--shard", "1/3", "--no-skip"]].concat(),
    );
    bake(
        &table(),
        &shards,
        &[&vertex[..], &["--shard", "2/3"]].concat(),
    );
    let merged = t.path().join("merged");
    ok(merge(&shards, &merged), "merge of mixed --no-skip shards");
    for name in ["vertices.csv", "vertices.ply", "scene.glb"] {
        let a = std::fs::read(full.join(name)).unwrap();
        let b = std::fs::read(merged.join(name)).unwrap();
        assert!(a == b, "{name} differs from the single bake");
    }
    let (a, b) = (report(&full), report(&merged));
    let open = |r: &serde_json::Value| r["skipped"]["patches_open"].as_u64().unwrap();
    assert!(
        open(&a) > 0,
        "the scene has open patches, or the test proves nothing"
    );
    assert!(
        open(&b) < open(&a),
        "shard 1 traced its open patches: {} vs {}",
        open(&b),
        open(&a)
    );
}
