//! Progress for logs: when stderr is not a terminal (a pipe here, as under a scheduler), the
//! bake prints one plain line every --progress-every seconds naming the phase, the patches
//! done, the throughput and the time left; `--quiet` prints none.

use crate::common::bin;
use std::path::Path;
use std::process::Command;

fn bake(extra: &[&str]) -> String {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(bin())
        .arg("bake")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/table-and-chair.obj"))
        .arg("-o")
        .arg(dir.path().join("out"))
        // Per-vertex (35 695 patches): the room otherwise bakes a generated lightmap.
        .args([
            "--samples",
            "256",
            "--threads",
            "1",
            "--lmax",
            "200",
            "--per-vertex",
        ])
        .args(extra)
        .output()
        .unwrap();
    assert!(out.status.success());
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_log_gets_plain_progress_lines_naming_phase_patches_rays_and_time_left() {
    let err = bake(&["--progress-every", "0.05"]);
    let lines: Vec<&str> = err
        .lines()
        .filter(|l| l.starts_with("obscurance: tracing: "))
        .collect();
    assert!(!lines.is_empty(), "no tracing progress lines in:\n{err}");
    for l in &lines {
        // obscurance: tracing: D/T patches (P%), R Mrays/s, H:MM:SS left (E s)
        let rest = &l["obscurance: tracing: ".len()..];
        let (counts, rest) = rest.split_once(" patches (").expect(l);
        let (done, total) = counts.split_once('/').expect(l);
        let (done, total): (u64, u64) = (done.parse().expect(l), total.parse().expect(l));
        assert!(done <= total && total == 35695, "{l}");
        assert!(
            rest.contains(" Mrays/s, ") && rest.contains(" left ("),
            "{l}"
        );
        assert!(
            !l.contains('\r') && !l.contains('\x1b'),
            "plain text only: {l:?}"
        );
    }
    // The patch count only grows from line to line.
    let done: Vec<u64> = lines
        .iter()
        .map(|l| {
            l["obscurance: tracing: ".len()..]
                .split('/')
                .next()
                .unwrap()
                .parse()
                .unwrap()
        })
        .collect();
    assert!(done.windows(2).all(|w| w[0] <= w[1]), "{done:?}");
    // No progress bar debris: nothing but whole lines.
    assert!(!err.contains("0/0 patches"), "{err}");
}

#[test]
fn quiet_prints_no_progress() {
    let err = bake(&["--progress-every", "0.05", "--quiet"]);
    assert!(!err.contains("tracing:"), "{err}");
}
