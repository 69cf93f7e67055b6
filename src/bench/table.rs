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
        "\nkernels (Mrays/s, up to {} rays per scene: 64 per origin, one origin per triangle \
         on smaller meshes; t_max = L_max)",
        r.kernel_rays_per_scene
    );
    let _ = writeln!(
        s,
        "{:<22} {:>9} {:<7} {:<8} {:<9} {:<6} {:>5} {:>7} {:>9} {:>6}",
        "scene",
        "triangles",
        "backend",
        "mode",
        "query",
        "api",
        "width",
        "threads",
        "Mrays/s",
        "hits"
    );
    for k in &r.kernels {
        let _ = writeln!(
            s,
            "{:<22} {:>9} {:<7} {:<8} {:<9} {:<6} {:>5} {:>7} {:>9.2} {:>6.3}",
            k.scene,
            k.triangles,
            k.backend,
            match (&k.preset, k.robust) {
                (Some(p), _) => p.as_str(),
                (None, true) => "robust",
                (None, false) => "fast",
            },
            k.query,
            k.api,
            k.width,
            k.threads,
            k.mrays_per_s,
            k.hit_fraction
        );
    }
    let _ = writeln!(
        s,
        "\nbvh vs embree (best call of each: any width and API; same rays, same run; ratio = bvh / embree; \
         vs best = against Embree's best row, robust or not)"
    );
    let _ = writeln!(
        s,
        "{:<18} {:<9} {:>7} {:>9} {:>9} {:>10} {:>6} {:>16} {:>6} {:>8}",
        "scene",
        "query",
        "threads",
        "bvh Mr/s",
        "embree",
        "call",
        "ratio",
        "non-robust",
        "ratio",
        "vs best"
    );
    for v in versus(r) {
        let ratio = |e: &KernelRow| v.bvh.mrays_per_s / e.mrays_per_s.max(1e-12);
        let (fast, fast_ratio) = v.embree_fast.map_or(("-".into(), "-".into()), |e| {
            (
                format!("{:.2} {}", e.mrays_per_s, call(e)),
                format!("{:.2}x", ratio(e)),
            )
        });
        let _ = writeln!(
            s,
            "{:<18} {:<9} {:>7} {:>9.2} {:>9.2} {:>10} {:>5.2}x {:>16} {:>6} {:>7.2}x",
            v.scene,
            v.query,
            v.threads,
            v.bvh.mrays_per_s,
            v.embree.mrays_per_s,
            call(v.embree),
            ratio(v.embree),
            fast,
            fast_ratio,
            v.ratio_to_best()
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
    let _ = writeln!(
        s,
        "\nagreement (bvh vs embree, ray by ray; leaks = rays the watertight bvh hits and embree misses)"
    );
    let _ = writeln!(
        s,
        "{:<22} {:<9} {:<10} {:>9} {:>8} {:>10} {:>10} {:>7} {:>10}",
        "scene", "query", "embree", "rays", "differ", "agreement", "max dt/L", "leaks", "leak rate"
    );
    for a in &r.agreement {
        let _ = writeln!(
            s,
            "{:<22} {:<9} {:<10} {:>9} {:>8} {:>9.5}% {:>10.2e} {:>7} {:>10.2e}",
            a.scene,
            a.query,
            if a.robust { "robust" } else { "non-robust" },
            a.rays,
            a.disagreements,
            100.0 * a.agreement,
            a.max_t_difference,
            a.leaks,
            a.leak_rate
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

/// A kernel row's call in a few characters: `stream64`, `packet16`, `single`, `batch64`.
fn call(k: &KernelRow) -> String {
    match k.api.as_str() {
        "single" => "single".into(),
        a => format!("{a}{}", k.width),
    }
}
