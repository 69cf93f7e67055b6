//! Determinism: a result is keyed by (patch id, sample index, seed) only, so thread count and
//! tile size never change a bit of it, the same seed reproduces it exactly, a different seed
//! gives a different but still correct one, and the CLI prints exactly what the library
//! computes, on every backend.

use crate::common::*;
use glam::DVec3;
use obscurance::bake::BakeParams;
use obscurance::model::Estimate;
use obscurance::patch::read_points_csv;
use obscurance::sampling::Sampler;
use obscurance::scene::Mesh;

fn corner() -> &'static Case {
    known_cases()
        .iter()
        .find(|c| c.name == "corner")
        .expect("the corner case exists")
}

/// `n` points scattered over the corner scene: on the floor (normal +z) and on the wall
/// x = 0.5 (normal −x), so neighbouring patches land in different tiles and threads.
fn scattered(n: usize) -> Vec<(DVec3, DVec3)> {
    (0..n)
        .map(|i| {
            let (u, v) = (unit_hash(i as u64, 1), unit_hash(i as u64, 2));
            if i % 4 == 3 {
                (DVec3::new(0.5, -2.0 + 2.4 * u, 1.5 * v), DVec3::NEG_X)
            } else {
                (DVec3::new(-2.0 + 2.5 * u, -2.0 + 2.4 * v, 0.0), DVec3::Z)
            }
        })
        .collect()
}

fn bits(e: &[Estimate]) -> Vec<(u64, u64, u32)> {
    e.iter()
        .map(|e| (e.w.to_bits(), e.stderr.to_bits(), e.samples))
        .collect()
}

#[test]
fn library_results_do_not_depend_on_threads_or_tiles() {
    let case = corner();
    let mesh = case.mesh.mesh();
    let pts = patches(&mesh, &scattered(300));
    let mut checks = Checks::default();
    for kind in backends() {
        for sampler in [Sampler::Sobol, Sampler::Random] {
            for k in [RhoKind::Step, RhoKind::Linear] {
                let base = BakeParams {
                    sampler,
                    threads: 1,
                    tile_size: 64,
                    ..params(k, case.lmax, 256, 9)
                };
                let reference = bits(&trace(kind, &mesh, &pts, &base));
                for (threads, tile_size) in [(2, 64), (0, 64), (2, 1), (2, 7), (1, 1000), (2, 1000)]
                {
                    let p = BakeParams {
                        threads,
                        tile_size,
                        ..base.clone()
                    };
                    let got = bits(&trace(kind, &mesh, &pts, &p));
                    let differ = got.iter().zip(&reference).filter(|(a, b)| a != b).count();
                    checks.truth(
                        || {
                            format!(
                                "{kind:?} {sampler:?} rho {}: threads {threads}, tiles of {tile_size}: {differ} of {} patches differ from threads 1, tiles of 64",
                                k.name(),
                                pts.len()
                            )
                        },
                        differ == 0 && got.len() == reference.len(),
                    );
                }
            }
        }
    }
    checks.finish("library_results_do_not_depend_on_threads_or_tiles");
}

#[test]
fn library_seeds_reproduce_and_differ() {
    let case = corner();
    let mesh = case.mesh.mesh();
    let many = patches(&mesh, &scattered(300));
    let probes: Vec<(DVec3, DVec3)> = case.probes.iter().map(|p| (p.p, p.n)).collect();
    let known = patches(&mesh, &probes);
    let mut checks = Checks::default();
    for kind in backends() {
        for sampler in [Sampler::Sobol, Sampler::Random] {
            let p = |seed| BakeParams {
                sampler,
                ..params(RhoKind::Linear, case.lmax, 256, seed)
            };
            let a = bits(&trace(kind, &mesh, &many, &p(5)));
            let b = bits(&trace(kind, &mesh, &many, &p(5)));
            let c = bits(&trace(kind, &mesh, &many, &p(6)));
            checks.truth(
                || format!("{kind:?} {sampler:?}: seed 5 twice differs"),
                a == b,
            );
            // Points on the open part of the floor are 1 for every seed; the others move.
            let differ = a.iter().zip(&c).filter(|(x, y)| x != y).count();
            checks.truth(
                || {
                    format!(
                        "{kind:?} {sampler:?}: seeds 5 and 6 give the same w at {} of 300 points",
                        300 - differ
                    )
                },
                differ >= 100,
            );
        }
        // A different seed is still correct.
        for k in RHOS {
            let e1 = trace(kind, &mesh, &known, &params(k, case.lmax, KNOWN_SAMPLES, 1));
            let e2 = trace(kind, &mesh, &known, &params(k, case.lmax, KNOWN_SAMPLES, 2));
            for (i, probe) in case.probes.iter().enumerate() {
                let want = probe.expected[k.index()];
                for (seed, e) in [(1, &e1[i]), (2, &e2[i])] {
                    checks.close(
                        || {
                            format!(
                                "{kind:?} seed {seed} corner [{}] rho {}",
                                probe.label,
                                k.name()
                            )
                        },
                        want,
                        e.w,
                        TOL,
                    );
                }
            }
            if k != RhoKind::Step {
                checks.truth(
                    || format!("{kind:?} rho {}: seeds 1 and 2 agree bit for bit", k.name()),
                    bits(&e1) != bits(&e2),
                );
            }
        }
    }
    checks.finish("library_seeds_reproduce_and_differ");
}

fn cli_args(k: RhoKind, lmax: f64, samples: u32, more: &[&str]) -> Vec<String> {
    let mut v = vec![
        "--lmax".to_string(),
        format!("{lmax:?}"),
        "--samples".into(),
        samples.to_string(),
    ];
    v.extend(k.cli_args(lmax));
    v.extend(more.iter().map(|s| s.to_string()));
    v
}

#[test]
fn cli_output_is_byte_identical_across_threads_and_runs() {
    let dir = tempdir();
    let case = corner();
    let scene = dir.path().join("corner.obj");
    case.mesh.write_obj(&scene);
    let csv = dir.path().join("scattered.csv");
    write_points(&csv, &scattered(300));
    let mut checks = Checks::default();
    for kind in backends() {
        for sampler in ["sobol", "random"] {
            for k in [RhoKind::Step, RhoKind::Sqrt] {
                let run = |threads: &str, seed: &str| {
                    let args = cli_args(
                        k,
                        case.lmax,
                        256,
                        &["--sampler", sampler, "--threads", threads, "--seed", seed],
                    );
                    probe_cli_ok(&scene, &csv, kind, &args).1.stdout
                };
                let ctx = format!("{kind:?} {sampler} rho {}", k.name());
                let one = run("1", "1");
                let rows = parse_probe_csv(&one).map(|c| c.w.len());
                checks.truth(
                    || format!("{ctx}: {rows:?} rows, expected 300"),
                    rows == Ok(300),
                );
                for threads in ["2", "0", "2"] {
                    checks.truth(
                        || format!("{ctx}: --threads {threads} output differs from --threads 1"),
                        run(threads, "1") == one,
                    );
                }
                checks.truth(
                    || format!("{ctx}: --seed 1 twice differs"),
                    run("1", "1") == one,
                );
                checks.truth(
                    || format!("{ctx}: --seed 1 and --seed 2 print the same"),
                    run("2", "2") != one,
                );
            }
        }
    }
    checks.finish("cli_output_is_byte_identical_across_threads_and_runs");
}

#[test]
fn cli_other_seed_is_still_correct() {
    let dir = tempdir();
    let case = corner();
    let scene = dir.path().join("corner.obj");
    case.mesh.write_obj(&scene);
    let csv = dir.path().join("probes.csv");
    write_points(
        &csv,
        &case.probes.iter().map(|p| (p.p, p.n)).collect::<Vec<_>>(),
    );
    let mut checks = Checks::default();
    for kind in backends() {
        for k in RHOS {
            let (a, _) = probe_cli_ok(
                &scene,
                &csv,
                kind,
                &cli_args(k, case.lmax, KNOWN_SAMPLES, &["--seed", "11"]),
            );
            let (b, _) = probe_cli_ok(
                &scene,
                &csv,
                kind,
                &cli_args(k, case.lmax, KNOWN_SAMPLES, &["--seed", "12"]),
            );
            for (i, probe) in case.probes.iter().enumerate() {
                let want = probe.expected[k.index()];
                checks.close(
                    || format!("{kind:?} CLI seed 11 [{}] rho {}", probe.label, k.name()),
                    want,
                    a.w[i],
                    TOL,
                );
                checks.close(
                    || format!("{kind:?} CLI seed 12 [{}] rho {}", probe.label, k.name()),
                    want,
                    b.w[i],
                    TOL,
                );
            }
            if k != RhoKind::Step {
                checks.truth(
                    || {
                        format!(
                            "{kind:?} CLI rho {}: seeds 11 and 12 agree exactly",
                            k.name()
                        )
                    },
                    a.w != b.w,
                );
            }
        }
    }
    checks.finish("cli_other_seed_is_still_correct");
}

/// What the CLI prints is what the library computes from the same files, bit for bit (the f64
/// text round-trips), in input order; and a mesh built in memory from the same f64 vertices
/// gives the same bits as the OBJ written from them.
#[test]
fn cli_prints_what_the_library_computes() {
    let dir = tempdir();
    let case = corner();
    let scene = dir.path().join("corner.obj");
    case.mesh.write_obj(&scene);
    let csv = dir.path().join("scattered.csv");
    let points = scattered(120);
    write_points(&csv, &points);
    let loaded = Mesh::load(&scene).unwrap_or_else(|e| panic!("{e}"));
    let from_csv = read_points_csv(&csv, &loaded).unwrap_or_else(|e| panic!("{e}"));
    let memory = case.mesh.mesh();
    let in_memory = patches(&memory, &points);
    let mut checks = Checks::default();
    checks.truth(
        || "read_points_csv and in-memory patches differ".into(),
        from_csv == in_memory,
    );
    for kind in backends() {
        for k in RHOS {
            let p = params(k, case.lmax, 512, 4);
            let lib = trace(kind, &loaded, &from_csv, &p);
            let mem = trace(kind, &memory, &in_memory, &p);
            checks.truth(
                || {
                    format!(
                        "{kind:?} rho {}: OBJ-loaded and in-memory meshes differ",
                        k.name()
                    )
                },
                bits(&lib) == bits(&mem),
            );
            let (cli, _) = probe_cli_ok(
                &scene,
                &csv,
                kind,
                &cli_args(k, case.lmax, 512, &["--seed", "4"]),
            );
            let same = cli.w.len() == lib.len()
                && cli
                    .w
                    .iter()
                    .zip(&lib)
                    .all(|(w, e)| w.to_bits() == e.w.to_bits())
                && cli
                    .stderr
                    .iter()
                    .zip(&lib)
                    .all(|(s, e)| s.to_bits() == e.stderr.to_bits());
            checks.truth(
                || {
                    format!(
                        "{kind:?} rho {}: CLI output differs from the library's estimates",
                        k.name()
                    )
                },
                same,
            );
        }
    }
    checks.finish("cli_prints_what_the_library_computes");
}
