//! `report.html`: one self-contained page over a [`Report`] (no scripts, no network, no
//! external assets): the machine, the scenes, the kernel table, Mrays/s per width as inline
//! SVG bars, builds, agreement, the pipeline's efficiency, the error-against-time curves (the
//! [`plot`] SVG, inlined) and relighting, each with a short "how to read this".

use super::{KernelRow, Report, plot};
use crate::error::{Error, Result};
use std::fmt::Write;

/// Text for HTML element content and attribute values.
fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn load(l: Option<[f64; 3]>) -> String {
    l.map_or("unknown".into(), |[a, b, c]| {
        format!("{a:.2} {b:.2} {c:.2}")
    })
}

fn mode(k: &KernelRow) -> String {
    match (&k.preset, k.robust) {
        (Some(p), _) => p.clone(),
        (None, true) => "robust".into(),
        (None, false) => "non-robust".into(),
    }
}

/// A table: header cells, then rows of cells (already escaped).
fn table(out: &mut String, head: &[&str], rows: &[Vec<String>]) {
    out.push_str("<table><tr>");
    for h in head {
        let _ = write!(out, "<th>{}</th>", esc(h));
    }
    out.push_str("</tr>\n");
    for r in rows {
        out.push_str("<tr>");
        for c in r {
            let _ = write!(out, "<td>{c}</td>");
        }
        out.push_str("</tr>\n");
    }
    out.push_str("</table>\n");
}

fn how(out: &mut String, text: &str) {
    let _ = writeln!(
        out,
        "<p class=\"how\"><b>How to read this:</b> {}</p>",
        esc(text)
    );
}

/// Horizontal bars of Mrays/s, one per kernel configuration of `scene` (closest query, the
/// most threads measured), longest = the fastest.
fn width_bars(r: &Report, scene: &str) -> String {
    let threads = r
        .kernels
        .iter()
        .filter(|k| k.scene == scene)
        .map(|k| k.threads)
        .max()
        .unwrap_or(1);
    let rows: Vec<&KernelRow> = r
        .kernels
        .iter()
        .filter(|k| k.scene == scene && k.query == "closest" && k.threads == threads)
        .collect();
    let max = rows
        .iter()
        .map(|k| k.mrays_per_s)
        .fold(0.0f64, f64::max)
        .max(1e-12);
    let (label_w, bar_w, row_h) = (230.0, 420.0, 20.0);
    let h = row_h * rows.len() as f64 + 30.0;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" font-family=\"sans-serif\" font-size=\"12\">",
        w = label_w + bar_w + 90.0
    );
    let _ = writeln!(
        s,
        "<text x=\"0\" y=\"14\" font-weight=\"bold\">{}: closest, {threads} thread(s), Mrays/s</text>",
        esc(scene)
    );
    for (i, k) in rows.iter().enumerate() {
        let y = 22.0 + row_h * i as f64;
        let len = bar_w * k.mrays_per_s / max;
        let color = if k.backend == "bvh" {
            "#3b75af"
        } else if k.robust {
            "#ef8636"
        } else {
            "#c5a26b"
        };
        let _ = writeln!(
            s,
            "<text x=\"{lx}\" y=\"{ty}\" text-anchor=\"end\">{} {} {} {}</text>\
             <rect x=\"{label_w}\" y=\"{y}\" width=\"{len:.1}\" height=\"{bh}\" fill=\"{color}\"/>\
             <text x=\"{vx:.1}\" y=\"{ty}\">{:.2}</text>",
            esc(&k.backend),
            esc(&mode(k)),
            esc(&k.api),
            k.width,
            k.mrays_per_s,
            lx = label_w - 6.0,
            ty = y + 13.0,
            bh = row_h - 4.0,
            vx = label_w + len + 4.0,
        );
    }
    s.push_str("</svg>\n");
    s
}

const STYLE: &str = "body{font-family:sans-serif;margin:2em;max-width:80em;color:#222}\
table{border-collapse:collapse;margin:.5em 0 1em}\
td,th{border:1px solid #bbb;padding:2px 8px;text-align:right;font-size:13px}\
th{background:#eee}td:first-child{text-align:left}\
.how{background:#f4f7fb;border-left:4px solid #3b75af;padding:.4em .8em;font-size:14px}\
svg{display:block;margin:.5em 0}";

/// The whole page.
pub fn page(r: &Report) -> Result<String> {
    let mut o = String::new();
    let mut scenes: Vec<(&str, Option<&str>)> = Vec::new();
    for k in &r.kernels {
        if !scenes.iter().any(|s| s.0 == k.scene) {
            scenes.push((&k.scene, k.scene_path.as_deref()));
        }
    }
    for c in &r.convergence {
        if !scenes.iter().any(|s| s.0 == c.scene) {
            scenes.push((&c.scene, c.scene_path.as_deref()));
        }
    }
    let title = format!(
        "obscurance bench: {}",
        scenes.iter().map(|s| s.0).collect::<Vec<_>>().join(", ")
    );
    let _ = writeln!(
        o,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title><style>{STYLE}</style></head><body>",
        esc(&title)
    );
    let _ = writeln!(o, "<h1>{}</h1>", esc(&title));

    o.push_str("<h2>Machine and run</h2>\n");
    table(
        &mut o,
        &["what", "value"],
        &[
            vec!["CPU".into(), esc(&r.cpu)],
            vec!["threads".into(), r.threads.to_string()],
            vec![
                "load average at start (1, 5, 15 min)".into(),
                load(r.load_average_start),
            ],
            vec!["load average at end".into(), load(r.load_average_end)],
            vec![
                "CPU time stolen by the hypervisor".into(),
                r.cpu_steal_fraction
                    .map_or("unknown".into(), |f| format!("{:.1} %", 100.0 * f)),
            ],
            vec![
                "Embree".into(),
                esc(r.embree_version.as_deref().unwrap_or("absent")),
            ],
            vec![
                "mode".into(),
                format!("{} (obscurance {})", esc(&r.mode), esc(&r.version)),
            ],
            vec!["timings".into(), esc(&r.timing)],
            vec!["run time".into(), format!("{:.1} s", r.seconds)],
        ],
    );
    how(
        &mut o,
        "every timing below is the best of a few repetitions. A load average near or above the \
         thread count means other work shared the machine: compare such runs with care.",
    );
    o.push_str("<h2>Scenes</h2>\n");
    table(
        &mut o,
        &["scene", "file"],
        &scenes
            .iter()
            .map(|(n, p)| vec![esc(n), esc(p.unwrap_or("(procedural, in memory)"))])
            .collect::<Vec<_>>(),
    );

    let _ = writeln!(
        o,
        "<h2>Kernels</h2>\n<p>Up to {} rays per scene (64 per origin; one origin per \
         triangle on smaller meshes: each row's ray count is in bench.json), t_max = L_max.</p>",
        r.kernel_rays_per_scene
    );
    table(
        &mut o,
        &[
            "scene",
            "triangles",
            "backend",
            "mode",
            "query",
            "api",
            "width",
            "threads",
            "Mrays/s",
            "hit fraction",
        ],
        &r.kernels
            .iter()
            .map(|k| {
                vec![
                    esc(&k.scene),
                    k.triangles.to_string(),
                    esc(&k.backend),
                    esc(&mode(k)),
                    esc(&k.query),
                    esc(&k.api),
                    k.width.to_string(),
                    k.threads.to_string(),
                    format!("{:.2}", k.mrays_per_s),
                    format!("{:.4}", k.hit_fraction),
                ]
            })
            .collect::<Vec<_>>(),
    );
    how(
        &mut o,
        "millions of rays per second on one fixed ray set per scene; higher is faster. Width 1 \
         is one ray per call (api single), 4/8/16 are Embree packets, 64 the BVH's batch call \
         (api batch) or an Embree 3 stream of 64 rays (api stream). The hit \
         fraction should agree across rows of a scene: every kernel did the same work.",
    );
    o.push_str("<h3>Mrays/s per width</h3>\n");
    for (s, _) in &scenes {
        if r.kernels.iter().any(|k| k.scene == *s) {
            o.push_str(&width_bars(r, s));
        }
    }
    how(
        &mut o,
        "one bar per backend, mode and width on the closest-hit query with the most threads; \
         blue = BVH, orange = robust Embree (what the Embree backend runs), tan = non-robust \
         Embree. The longest bar is the fastest configuration for this scene on this machine.",
    );

    o.push_str("<h2>Builds</h2>\n");
    table(
        &mut o,
        &[
            "scene",
            "triangles",
            "backend",
            "preset",
            "threads",
            "seconds",
            "bytes/triangle",
        ],
        &r.builds
            .iter()
            .map(|b| {
                vec![
                    esc(&b.scene),
                    b.triangles.to_string(),
                    esc(&b.backend),
                    esc(&b.preset),
                    b.threads.to_string(),
                    format!("{:.4}", b.build_seconds),
                    b.bytes_per_triangle
                        .map_or("-".into(), |x| format!("{x:.1}")),
                ]
            })
            .collect::<Vec<_>>(),
    );
    how(
        &mut o,
        "seconds to build the acceleration structure once; lower is faster. A slower, better \
         build pays off when the bake traces many rays per triangle.",
    );

    o.push_str("<h2>Agreement (BVH against Embree, ray by ray)</h2>\n");
    table(
        &mut o,
        &[
            "scene",
            "query",
            "embree",
            "rays",
            "differ",
            "agreement",
            "max |dt| / L_max",
            "leaks",
            "leak rate",
        ],
        &r.agreement
            .iter()
            .map(|a| {
                vec![
                    esc(&a.scene),
                    esc(&a.query),
                    if a.robust { "robust" } else { "non-robust" }.into(),
                    a.rays.to_string(),
                    a.disagreements.to_string(),
                    format!("{:.5} %", 100.0 * a.agreement),
                    format!("{:.2e}", a.max_t_difference),
                    a.leaks.to_string(),
                    format!("{:.2e}", a.leak_rate),
                ]
            })
            .collect::<Vec<_>>(),
    );
    how(
        &mut o,
        "the two backends on the same rays: rays where one hits and the other misses, and the \
         largest hit-distance difference. Near 100 % and tiny differences mean both trace the \
         same scene; a few grazing rays may differ. Leaks are rays the watertight BVH hits \
         and Embree misses (slipping between triangles), against Embree robust (what its \
         backend runs) and non-robust.",
    );

    o.push_str("<h2>Pipeline efficiency</h2>\n");
    table(
        &mut o,
        &[
            "scene",
            "backend",
            "threads",
            "rays",
            "bake Mrays/s",
            "kernel Mrays/s",
            "efficiency",
        ],
        &r.pipeline
            .iter()
            .map(|p| {
                vec![
                    esc(&p.scene),
                    esc(&p.backend),
                    p.threads.to_string(),
                    p.rays.to_string(),
                    format!("{:.2}", p.bake_mrays_per_s),
                    format!("{:.2}", p.kernel_mrays_per_s),
                    format!("{:.2}", p.efficiency),
                ]
            })
            .collect::<Vec<_>>(),
    );
    how(
        &mut o,
        "the whole bake loop (sampling, tiling, ρ, accumulation) against the bare kernel on \
         exactly the same rays. Efficiency 1 means the pipeline adds no cost; 0.5 means half \
         the time goes outside the ray kernel.",
    );

    let _ = writeln!(
        o,
        "<h2>Error against time</h2>\n<p>RMS error of w against a {}-sample Sobol reference.</p>",
        r.reference_samples
    );
    if r.convergence.is_empty() {
        o.push_str("<p>(convergence not measured in this run)</p>\n");
    } else {
        let svg = plot::convergence_svg(&r.convergence).map_err(|e| {
            Error::io(
                std::path::Path::new("report.html"),
                std::io::Error::other(format!("drawing the plot: {e}")),
            )
        })?;
        let svg = svg.trim_start_matches(|c| c != '<');
        let svg = match svg.find("<svg") {
            Some(i) => &svg[i..],
            None => svg,
        };
        o.push_str(svg);
        o.push('\n');
        table(
            &mut o,
            &[
                "scene",
                "backend",
                "sampler",
                "target error",
                "samples",
                "seconds",
                "RMS error",
                "max error",
            ],
            &r.convergence
                .iter()
                .map(|c| {
                    vec![
                        esc(&c.scene),
                        esc(&c.backend),
                        esc(&c.sampler),
                        c.error_target.map_or("-".into(), |e| format!("{e}")),
                        format!("{:.0}", c.samples),
                        format!("{:.4}", c.seconds),
                        format!("{:.2e}", c.rmse),
                        format!("{:.2e}", c.max_error),
                    ]
                })
                .collect::<Vec<_>>(),
        );
    }
    how(
        &mut o,
        "log-log, one curve per backend and sampler: trace seconds across, RMS error of w up. \
         Lower and further left is better. Random sampling falls as 1/√time; Owen-Sobol \
         falls faster; adaptive (--error) spends rays where the error is and should reach a \
         given error soonest. Pick the cheapest point below the error you can see.",
    );

    o.push_str("<h2>Relight</h2>\n");
    table(
        &mut o,
        &[
            "scene",
            "patches",
            "samples",
            "bake seconds",
            "relight seconds",
            "bake / relight",
            "shadow rays",
        ],
        &r.relight
            .iter()
            .map(|x| {
                vec![
                    esc(&x.scene),
                    x.patches.to_string(),
                    x.samples.to_string(),
                    format!("{:.3}", x.bake_seconds),
                    format!("{:.4}", x.relight_seconds),
                    format!("{:.1}", x.ratio),
                    x.shadow_rays.to_string(),
                ]
            })
            .collect::<Vec<_>>(),
    );
    how(
        &mut o,
        "a full bake (trace and light) against relighting its stored w with moved lights: how \
         much moving a light costs compared with baking again.",
    );
    o.push_str("<h2>Incremental update</h2>\n");
    table(
        &mut o,
        &[
            "scene",
            "object moved",
            "L_max",
            "patches",
            "full rays",
            "update rays",
            "patches re-traced",
            "full seconds",
            "update seconds",
            "speed-up",
            "identical",
        ],
        &r.update
            .iter()
            .map(|x| {
                vec![
                    esc(&x.scene),
                    format!("{} by {:.3}", esc(&x.object), x.moved_by),
                    format!("{:.3}", x.lmax),
                    x.patches.to_string(),
                    x.full_rays.to_string(),
                    x.update_rays.to_string(),
                    x.patches_retraced.to_string(),
                    format!("{:.3}", x.full_seconds),
                    format!("{:.3}", x.update_seconds),
                    format!("{:.1}", x.speedup),
                    x.identical.to_string(),
                ]
            })
            .collect::<Vec<_>>(),
    );
    how(
        &mut o,
        "one object moved, then the edited scene baked in full and as an update of the bake \
         before the edit (bake --update): only patches within L_max of a changed triangle are \
         traced again. Both times include loading, building and writing; identical says the \
         update's files equal the full bake's byte for byte.",
    );
    if !r.notes.is_empty() {
        o.push_str("<h2>Notes</h2>\n<ul>\n");
        for n in &r.notes {
            let _ = writeln!(o, "<li>{}</li>", esc(n));
        }
        o.push_str("</ul>\n");
    }
    o.push_str("</body></html>\n");
    Ok(o)
}
