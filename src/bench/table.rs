//! The report as plain-text tables for the terminal.

use super::*;

/// The report as plain-text tables for the terminal.
pub fn table(r: &Report) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "cpu: {} ({} threads); embree {}; timings: {}",
        r.cpu,
        r.threads,
        r.embree_version.as_deref().unwrap_or("absent"),
        r.timing
    );
    let _ = writeln!(
        s,
        "\nkernels (Mrays/s, {} rays per scene, t_max = L_max)",
        r.kernel_rays_per_scene
    );
    let _ = writeln!(
        s,
        "{:<22} {:>9} {:<7} {:<8} {:<9} {:>5} {:>7} {:>9} {:>6}",
        "scene", "triangles", "backend", "mode", "query", "width", "threads", "Mrays/s", "hits"
    );
    for k in &r.kernels {
        let _ = writeln!(
            s,
            "{:<22} {:>9} {:<7} {:<8} {:<9} {:>5} {:>7} {:>9.2} {:>6.3}",
            k.scene,
            k.triangles,
            k.backend,
            match (&k.preset, k.robust) {
                (Some(p), _) => p.as_str(),
                (None, true) => "robust",
                (None, false) => "fast",
            },
            k.query,
            k.width,
            k.threads,
            k.mrays_per_s,
            k.hit_fraction
        );
    }
    let _ = writeln!(
        s,
        "\nbvh vs embree (best width of each, same rays, same run; ratio = bvh / embree)"
    );
    let _ = writeln!(
        s,
        "{:<18} {:<9} {:>7} {:>9} {:>5} {:>9} {:>5} {:>6} {:>11} {:>6}",
        "scene",
        "query",
        "threads",
        "bvh Mr/s",
        "width",
        "embree",
        "width",
        "ratio",
        "non-robust",
        "ratio"
    );
    for v in versus(r) {
        let ratio = |e: &KernelRow| v.bvh.mrays_per_s / e.mrays_per_s.max(1e-12);
        let (fast, fast_ratio) = v.embree_fast.map_or(("-".into(), "-".into()), |e| {
            (
                format!("{:.2} w{}", e.mrays_per_s, e.width),
                format!("{:.2}x", ratio(e)),
            )
        });
        let _ = writeln!(
            s,
            "{:<18} {:<9} {:>7} {:>9.2} {:>5} {:>9.2} {:>5} {:>5.2}x {:>11} {:>6}",
            v.scene,
            v.query,
            v.threads,
            v.bvh.mrays_per_s,
            v.bvh.width,
            v.embree.mrays_per_s,
            v.embree.width,
            ratio(v.embree),
            fast,
            fast_ratio
        );
    }
    let _ = writeln!(s, "\nbuilds (all threads, best of the repetitions)");
    let _ = writeln!(
        s,
        "{:<22} {:>9} {:<7} {:<9} {:>9} {:>8}",
        "scene", "triangles", "backend", "preset", "seconds", "B/tri"
    );
    for b in &r.builds {
        let _ = writeln!(
            s,
            "{:<22} {:>9} {:<7} {:<9} {:>9.4} {:>8}",
            b.scene,
            b.triangles,
            b.backend,
            b.preset,
            b.build_seconds,
            b.bytes_per_triangle
                .map_or("-".to_string(), |x| format!("{x:.1}"))
        );
    }
    let _ = writeln!(s, "\nagreement (bvh vs embree, ray by ray)");
    let _ = writeln!(
        s,
        "{:<22} {:<9} {:>9} {:>8} {:>10} {:>10}",
        "scene", "query", "rays", "differ", "agreement", "max dt/L"
    );
    for a in &r.agreement {
        let _ = writeln!(
            s,
            "{:<22} {:<9} {:>9} {:>8} {:>9.5}% {:>10.2e}",
            a.scene,
            a.query,
            a.rays,
            a.disagreements,
            100.0 * a.agreement,
            a.max_t_difference
        );
    }
    let _ = writeln!(
        s,
        "\npipeline (trace_patches vs the raw batch kernel on the same rays, all threads)"
    );
    let _ = writeln!(
        s,
        "{:<22} {:<7} {:>12} {:>12} {:>6}",
        "scene", "backend", "bake Mr/s", "kernel Mr/s", "ratio"
    );
    for p in &r.pipeline {
        let _ = writeln!(
            s,
            "{:<22} {:<7} {:>12.2} {:>12.2} {:>6.2}",
            p.scene, p.backend, p.bake_mrays_per_s, p.kernel_mrays_per_s, p.efficiency
        );
    }
    let _ = writeln!(
        s,
        "\nconvergence (error of w against {} Sobol samples)",
        r.reference_samples
    );
    let _ = writeln!(
        s,
        "{:<22} {:<7} {:<9} {:>8} {:>9} {:>10} {:>10}",
        "scene", "backend", "sampler", "samples", "seconds", "rmse", "max"
    );
    for c in &r.convergence {
        let _ = writeln!(
            s,
            "{:<22} {:<7} {:<9} {:>8.0} {:>9.3} {:>10.2e} {:>10.2e}",
            c.scene, c.backend, c.sampler, c.samples, c.seconds, c.rmse, c.max_error
        );
    }
    for x in &r.relight {
        let _ = writeln!(
            s,
            "\nrelight: {} ({} patches, {} samples): bake {:.2} s, relight {:.3} s, {:.0}x faster",
            x.scene, x.patches, x.samples, x.bake_seconds, x.relight_seconds, x.ratio
        );
    }
    for n in &r.notes {
        let _ = writeln!(s, "note: {n}");
    }
    s
}
