//! Regressions: golden values that must not drift, and promises between files (the bundled
//! scenes are what `scenes/compose.py` makes; CI runs the README's test command).

use crate::common::{backend_name, backends, parse_probe_csv, run_cli};
use std::path::{Path, PathBuf};

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// Probe values of the bundled Cornell box recorded on 2026-12-13 (4096 Sobol samples, seed 1,
/// L_max 0.5). A change of more than a few standard errors means the numbers changed: if that
/// is intended (a new sampler, say), record the new values and say why in the commit.
const GOLDEN: [(&str, [f64; 6], [f64; 2]); 5] = [
    (
        "floor centre",
        [0.0, -1.0, 0.0, 0.0, 1.0, 0.0],
        [0.503662109375, 0.7167295010658563],
    ),
    (
        "left wall",
        [-0.99, 0.0, 0.0, 1.0, 0.0, 0.0],
        [0.717041015625, 0.9643846945109544],
    ),
    (
        "floor, front",
        [0.5, -1.0, 0.9, 0.0, 1.0, 0.0],
        [0.85693359375, 0.9413278538777377],
    ),
    (
        "ceiling corner",
        [-0.9, 0.99, -0.9, 0.0, -1.0, 0.0],
        [0.388671875, 0.6430369753616105],
    ),
    (
        "top of the short block",
        [0.33, -0.4, 0.37, 0.0, 1.0, 0.0],
        [1.0, 1.0],
    ),
];

#[test]
fn cornell_box_probe_values_do_not_drift() {
    let dir = tempfile::tempdir().expect("tempdir");
    let pts = dir.path().join("golden.csv");
    let mut text = String::from("x,y,z,nx,ny,nz\n");
    for (_, p, _) in GOLDEN {
        text += &format!("{},{},{},{},{},{}\n", p[0], p[1], p[2], p[3], p[4], p[5]);
    }
    std::fs::write(&pts, text).expect("write points");
    for kind in backends() {
        for (k, rho) in ["step", "linear"].iter().enumerate() {
            let o = run_cli([
                "probe",
                repo("scenes/cornell-box.obj").to_str().expect("utf-8"),
                "--points",
                pts.to_str().expect("utf-8"),
                "--rho",
                rho,
                "--lmax",
                "0.5",
                "--samples",
                "4096",
                "--seed",
                "1",
                "--backend",
                backend_name(kind),
            ]);
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            let got = parse_probe_csv(&o.stdout).expect("probe CSV");
            for (i, (name, _, want)) in GOLDEN.iter().enumerate() {
                let tol = 4.0 * got.stderr[i] + 1e-6;
                assert!(
                    (got.w[i] - want[k]).abs() <= tol,
                    "{kind:?} {rho}: {name}: w = {} drifted from {} (tolerance {tol})",
                    got.w[i],
                    want[k]
                );
            }
        }
    }
}

#[test]
fn bundled_scenes_are_what_compose_py_makes() {
    let shared = repo("../shared/scenes");
    let shared = if shared.exists() {
        shared
    } else {
        PathBuf::from("/work/shared/scenes")
    };
    let have_python = std::process::Command::new("python3")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !have_python || !shared.join("table-and-chair").exists() {
        eprintln!("skipped: python3 or ../shared/scenes is not available");
        assert!(
            std::env::var_os("CI").is_none(),
            "CI has python3 and shared/: this check must run there"
        );
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let o = std::process::Command::new("python3")
        .arg(repo("scenes/compose.py"))
        .arg("--shared")
        .arg(&shared)
        .arg("--out")
        .arg(dir.path())
        .output()
        .expect("run compose.py");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["cornell-box.obj", "cornell-box.mtl", "table-and-chair.obj"] {
        let made = std::fs::read(dir.path().join(f)).expect("generated");
        let committed = std::fs::read(repo(&format!("scenes/{f}"))).expect("committed");
        assert!(
            made == committed,
            "scenes/{f} differs from what scenes/compose.py generates: regenerate and commit it"
        );
    }
}

#[test]
fn ci_runs_the_readme_test_command() {
    let readme = std::fs::read_to_string(repo("README.md")).expect("README.md");
    let ci = std::fs::read_to_string(repo(".ci/run")).expect(".ci/run");
    // The README's second command block is the test command.
    let blocks: Vec<&str> = readme
        .split("```sh\n")
        .skip(1)
        .map(|b| b.split("```").next().unwrap_or("").trim())
        .collect();
    assert!(blocks.len() >= 2, "README has the two newcomer commands");
    let test_cmd = blocks[1];
    assert!(
        ci.lines().any(|l| l.trim() == test_cmd),
        ".ci/run must run the README's test command `{test_cmd}` verbatim"
    );
    assert!(
        blocks[0].contains("scripts/setup") && ci.contains("scripts/setup"),
        "both set up with scripts/setup"
    );
}
