//! Bent normals and colour-bleeding obscurances (`--bent-normals`, `--albedo`, issue #17),
//! against known answers computed here, on every backend, through the library and the CLI.
//!
//! - Under an infinite ceiling of reflectivity R at height a·L_max, every blocked direction
//!   sees R: W_c = w + R_c(1 − w), with w from the closed forms.
//! - A floor point at distance d from an infinite wall: the bent normal tilts away from the
//!   wall by the angle a hemisphere quadrature of Σ ρ·d gives (step and linear ρ).
//! - A ceiling with a fine two-colour texture: R is the texture's mean (sRGB-decoded, times
//!   baseColorFactor), so W_c = w + mean(R_c)(1 − w).
//! - With lights, eq. (5) per channel: I_c = (I_A,c + I_S,c)·W_c + I_S,c.

use crate::common::*;
use glam::DVec3;
use obscurance::backend::{self, BackendKind};
use obscurance::bake::{self, Control};
use obscurance::baked::BakeParams;
use obscurance::scene::Mesh;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

const LMAX: f64 = 1.0;
/// Half the side of the "infinite" planes: rays never reach past L_max, so anything wider
/// than L_max is infinite to them.
const FAR: f64 = 4.0;

/// An OBJ of axis-aligned rectangles, each an object with its own material (name, Kd), and
/// its `.mtl`; UVs `uv_scale·(u, v)` of the rectangle's in-plane coordinates.
fn write_obj(dir: &Path, name: &str, rects: &[(Rect, &str, [f64; 3])], shift: DVec3) -> PathBuf {
    let mut obj = format!("mtllib {name}.mtl\n");
    let mut mtl = String::new();
    let mut nv = 0;
    for (k, (r, mat, kd)) in rects.iter().enumerate() {
        let (ua, va) = ((r.axis + 1) % 3, (r.axis + 2) % 3);
        let _ = writeln!(obj, "o rect{k}\nusemtl {mat}");
        for (u, v) in [
            (r.lo[0], r.lo[1]),
            (r.hi[0], r.lo[1]),
            (r.hi[0], r.hi[1]),
            (r.lo[0], r.hi[1]),
        ] {
            let mut p = [0.0; 3];
            p[r.axis] = r.at;
            p[ua] = u;
            p[va] = v;
            let p = DVec3::from_array(p) + shift;
            let _ = writeln!(obj, "v {:?} {:?} {:?}", p.x, p.y, p.z);
        }
        let _ = writeln!(
            obj,
            "f {} {} {}\nf {} {} {}",
            nv + 1,
            nv + 2,
            nv + 3,
            nv + 1,
            nv + 3,
            nv + 4
        );
        nv += 4;
        let _ = writeln!(
            mtl,
            "newmtl {mat}\nKd {:?} {:?} {:?}\n",
            kd[0], kd[1], kd[2]
        );
    }
    let path = dir.join(format!("{name}.obj"));
    std::fs::write(&path, obj).expect("write obj");
    std::fs::write(dir.join(format!("{name}.mtl")), mtl).expect("write mtl");
    path
}

fn extras_params(kind: RhoKind) -> BakeParams {
    BakeParams {
        bent_normals: true,
        albedo: true,
        ..params(kind, LMAX, KNOWN_SAMPLES, 0)
    }
}

/// (w, bent normal, W_c) of one point.
type Extras = (f64, [f64; 3], [f64; 3]);

/// (w, bent, W_c) at each point, through the library.
fn trace_lib(
    backend: BackendKind,
    mesh: &Mesh,
    points: &[(DVec3, DVec3)],
    p: &BakeParams,
) -> Vec<Extras> {
    let tracer = backend::build(backend, mesh).expect("backend");
    let out = bake::trace_patches(
        tracer.as_ref(),
        mesh,
        &patches(mesh, points),
        p,
        &Control::default(),
    )
    .expect("trace");
    let extras = out.extras.expect("the extras path returns extras");
    out.estimates
        .iter()
        .zip(&extras)
        .map(|(e, x)| (e.w, x.bent.map(f64::from), x.albedo.map(f64::from)))
        .collect()
}

/// (w, bent, W_c) at each point, through `obscurance probe` (columns by name).
fn trace_cli(
    backend: BackendKind,
    scene: &Path,
    points: &[(DVec3, DVec3)],
    kind: RhoKind,
    extra: &[&str],
) -> (Vec<Extras>, String) {
    let dir = scene.parent().expect("scene folder");
    let pts = dir.join("points.csv");
    write_points(&pts, points);
    let mut args = kind.cli_args(LMAX);
    args.extend(
        [
            "--lmax",
            "1.0",
            "--samples",
            &KNOWN_SAMPLES.to_string(),
            "--bent-normals",
            "--albedo",
        ]
        .map(String::from),
    );
    args.extend(extra.iter().map(|s| s.to_string()));
    let out = probe_cli(scene, &pts, backend, &args);
    assert!(
        out.status.success(),
        "probe failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).expect("utf-8");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |n: &str| {
        header
            .iter()
            .position(|h| *h == n)
            .unwrap_or_else(|| panic!("no column {n} in {header:?}"))
    };
    let rows = lines
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|x| x.parse().expect("number")).collect();
            let get = |n: &str| f[col(n)];
            (
                get("w"),
                [get("bx"), get("by"), get("bz")],
                [get("wr"), get("wg"), get("wb")],
            )
        })
        .collect();
    (rows, header.join(","))
}

const R: [f64; 3] = [0.8, 0.45, 0.1];

#[test]
fn albedo_under_a_tinted_ceiling_is_w_plus_r_times_one_minus_w() {
    let a = 0.5;
    let dir = tempdir();
    for (label, shift) in [
        ("at the origin", DVec3::ZERO),
        ("translated by 1e6", DVec3::splat(1e6)),
    ] {
        let floor = Rect::new(2, 0.0, [-FAR, -FAR], [FAR, FAR]);
        let ceiling = Rect::new(2, a * LMAX, [-FAR, -FAR], [FAR, FAR]);
        let name = format!("ceiling{}", shift.x as u64);
        let scene = write_obj(
            dir.path(),
            &name,
            &[(floor, "black", [0.0; 3]), (ceiling, "tint", R)],
            shift,
        );
        let mesh = Mesh::load(&scene).expect("load");
        let points = [(shift, DVec3::Z)];
        // The same room scaled by 1e-3 and 1e3 (L_max with it), through the library.
        let scaled: Vec<(f64, Mesh)> = [1e-3, 1e3]
            .map(|k| {
                let r =
                    |r: Rect| Rect::new(r.axis, r.at * k, r.lo.map(|x| x * k), r.hi.map(|x| x * k));
                let f = write_obj(
                    dir.path(),
                    &format!("{name}-scaled{k}"),
                    &[(r(floor), "black", [0.0; 3]), (r(ceiling), "tint", R)],
                    shift,
                );
                (k, Mesh::load(&f).expect("load"))
            })
            .into();
        for backend in backends() {
            for kind in RHOS {
                let want_w = ceiling_reference(kind, a);
                let lib = trace_lib(backend, &mesh, &points, &extras_params(kind));
                let (cli, _) = trace_cli(backend, &scene, &points, kind, &[]);
                let mut runs = vec![("library", lib[0]), ("cli", cli[0])];
                for (k, m) in &scaled {
                    let p = BakeParams {
                        lmax: Some(LMAX * k),
                        rho: kind.rho(LMAX * k),
                        ..extras_params(kind)
                    };
                    runs.push(("library, scaled", trace_lib(backend, m, &points, &p)[0]));
                }
                for (via, (w, bent, wc)) in runs {
                    let ctx = format!("{label}, {backend:?}, {}, {via}", kind.name());
                    assert!((w - want_w).abs() < TOL, "{ctx}: w {w} vs {want_w}");
                    for c in 0..3 {
                        // Exact for the estimate (every hit sees R), and the closed form.
                        let same = w + R[c] * (1.0 - w);
                        let known = want_w + R[c] * (1.0 - want_w);
                        assert!(
                            (wc[c] - same).abs() < 1e-5,
                            "{ctx}: W_{c} {} vs {same}",
                            wc[c]
                        );
                        assert!(
                            (wc[c] - known).abs() < TOL,
                            "{ctx}: W_{c} {} vs {known}",
                            wc[c]
                        );
                    }
                    // Symmetric: the bent normal is the normal.
                    assert!(bent[2] > 0.9999, "{ctx}: bent {bent:?}");
                }
            }
        }
    }
}

#[test]
fn albedo_reduces_to_w_for_black_and_to_one_for_white_surroundings() {
    let dir = tempdir();
    for (mat, kd, want) in [("black", 0.0, None), ("white", 1.0, Some(1.0))] {
        let floor = Rect::new(2, 0.0, [-FAR, -FAR], [FAR, FAR]);
        let wall = Rect::new(0, 0.0, [-FAR, 0.0], [FAR, FAR]);
        let scene = write_obj(
            dir.path(),
            mat,
            &[(floor, mat, [kd; 3]), (wall, mat, [kd; 3])],
            DVec3::ZERO,
        );
        let mesh = Mesh::load(&scene).expect("load");
        let points = [(DVec3::new(0.0, 0.25, 0.0), DVec3::Z)];
        for backend in backends() {
            let (w, _, wc) = trace_lib(backend, &mesh, &points, &extras_params(RhoKind::Linear))[0];
            assert!(w < 0.95, "the wall obscures ({w})");
            for c in wc {
                let want = want.unwrap_or(w);
                assert!(
                    (c - want).abs() < 1e-6,
                    "{mat} {backend:?}: W {c} vs {want}"
                );
            }
        }
    }
}

/// The bent normal at `(d, 0, 0)` (normal +z) beside the wall x = 0, by the midpoint
/// quadrature of `∫ρ(L) d cos α dω`: its tilt away from the wall (toward +x), in degrees.
fn wall_tilt_reference(kind: RhoKind, d: f64) -> f64 {
    let v = hemisphere_quadrature(DVec3::Z, 600, 1200, |dir| {
        let l = if dir.x < 0.0 {
            d / -dir.x
        } else {
            f64::INFINITY
        };
        let rho = kind.reference(l / LMAX);
        [rho * dir.x, rho * dir.y, rho * dir.z, 0.0]
    });
    v[0].atan2(v[2]).to_degrees()
}

#[test]
fn bent_normal_beside_a_wall_tilts_away_by_the_quadrature_angle() {
    let dir = tempdir();
    let floor = Rect::new(2, 0.0, [0.0, -FAR], [FAR, FAR]);
    // The wall x = 0: in-plane axes are y (u) and z (v).
    let wall = Rect::new(0, 0.0, [-FAR, 0.0], [FAR, FAR]);
    let scene = write_obj(
        dir.path(),
        "wall",
        &[(floor, "white", [0.7; 3]), (wall, "red", [0.9, 0.1, 0.1])],
        DVec3::ZERO,
    );
    let mesh = Mesh::load(&scene).expect("load");
    let ds = [0.1, 0.3, 0.6];
    let points: Vec<(DVec3, DVec3)> = ds
        .iter()
        .map(|&d| (DVec3::new(d, 0.0, 0.0), DVec3::Z))
        .collect();
    for backend in backends() {
        for kind in [RhoKind::Step, RhoKind::Linear] {
            let lib = trace_lib(backend, &mesh, &points, &extras_params(kind));
            let (cli, _) = trace_cli(backend, &scene, &points, kind, &[]);
            for (k, &d) in ds.iter().enumerate() {
                let want = wall_tilt_reference(kind, d);
                assert!(want > 1.0, "the wall tilts the bent normal ({want}°)");
                for (via, (_, b, wc)) in [("library", lib[k]), ("cli", cli[k])] {
                    let ctx = format!("{backend:?}, {}, d = {d}, {via}", kind.name());
                    let len = (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt();
                    assert!((len - 1.0).abs() < 1e-5, "{ctx}: |b| = {len}");
                    let got = b[0].atan2(b[2]).to_degrees();
                    assert!((got - want).abs() < 0.5, "{ctx}: tilt {got}° vs {want}°");
                    assert!(b[1].abs() < 0.01, "{ctx}: b·y = {}", b[1]);
                    // The red wall reddens the floor beside it.
                    assert!(
                        wc[0] > wc[1] + 0.01 && (wc[1] - wc[2]).abs() < 1e-6,
                        "{ctx}: {wc:?}"
                    );
                }
            }
        }
    }
}

#[test]
fn a_closed_patch_keeps_its_normal_and_is_counted() {
    let dir = tempdir();
    // A closed box 0.2 on a side around the points: every direction is blocked within L_max.
    let h = 0.1;
    let rects = [
        Rect::new(2, -h, [-h, -h], [h, h]),
        Rect::new(2, h, [-h, -h], [h, h]),
        Rect::new(0, -h, [-h, -h], [h, h]),
        Rect::new(0, h, [-h, -h], [h, h]),
        Rect::new(1, -h, [-h, -h], [h, h]),
        Rect::new(1, h, [-h, -h], [h, h]),
    ]
    .map(|r| (r, "grey", [0.5; 3]));
    let scene = write_obj(dir.path(), "closed", &rects, DVec3::ZERO);
    let mesh = Mesh::load(&scene).expect("load");
    let n = DVec3::new(0.3, -0.2, 1.0).normalize();
    let points = [
        (DVec3::new(0.0, 0.0, -h), n),
        (DVec3::new(0.02, 0.0, -h), DVec3::Z),
    ];
    for backend in backends() {
        let tracer = backend::build(backend, &mesh).expect("backend");
        let out = bake::trace_patches(
            tracer.as_ref(),
            &mesh,
            &patches(&mesh, &points),
            &extras_params(RhoKind::Step),
            &Control::default(),
        )
        .expect("trace");
        assert_eq!(out.stats.patches_no_open_direction, 2, "{backend:?}");
        let x = out.extras.expect("extras");
        for (k, (_, normal)) in points.iter().enumerate() {
            let b = DVec3::from_array(x[k].bent.map(f64::from));
            assert!(
                (b - *normal).length() < 1e-6,
                "{backend:?}: {b} vs {normal}"
            );
            // Every ray hits grey 0.5 with ρ = 0.
            assert!(x[k].albedo.iter().all(|&c| (c - 0.5).abs() < 1e-6));
        }
    }
}

/// sRGB byte to linear, written out here independently of the library.
fn srgb(c: u8) -> f64 {
    let c = f64::from(c) / 255.0;
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// A glTF of a floor and a ceiling at `a`, the ceiling with `baseColorFactor` `factor` and a
/// `baseColorTexture`: the 2×1 PNG `texels`, tiled `tiles` times per unit along x (repeat).
fn write_textured_gltf(path: &Path, a: f64, factor: [f64; 3], texels: [[u8; 3]; 2], tiles: f64) {
    use base64::Engine as _;
    let b64 = |b: &[u8]| base64::engine::general_purpose::STANDARD.encode(b);
    let mut png_bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut png_bytes, 2, 1);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().expect("png header");
        w.write_image_data(&[texels[0], texels[1]].concat())
            .expect("png data");
    }
    let f = FAR as f32;
    let (z0, z1) = (0.0f32, a as f32);
    let pos: [[f32; 3]; 8] = [
        [-f, -f, z0],
        [f, -f, z0],
        [f, f, z0],
        [-f, f, z0],
        [-f, -f, z1],
        [f, -f, z1],
        [f, f, z1],
        [-f, f, z1],
    ];
    let t = (FAR * tiles) as f32;
    let uv: [[f32; 2]; 8] = [
        [0.0, 0.0],
        [0.0, 0.0],
        [0.0, 0.0],
        [0.0, 0.0],
        [-t, 0.25],
        [t, 0.25],
        [t, 0.75],
        [-t, 0.75],
    ];
    let idx: [u32; 12] = [0, 1, 2, 0, 2, 3, 4, 6, 5, 4, 7, 6];
    let mut bytes = Vec::new();
    for c in pos.iter().flatten() {
        bytes.extend_from_slice(&c.to_le_bytes());
    }
    for c in uv.iter().flatten() {
        bytes.extend_from_slice(&c.to_le_bytes());
    }
    for i in idx {
        bytes.extend_from_slice(&i.to_le_bytes());
    }
    let doc = serde_json::json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0, 1]}],
        "nodes": [{"mesh": 0}, {"mesh": 1}],
        "meshes": [
            {"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2, "material": 0}]},
            {"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 3, "material": 1}]}
        ],
        "materials": [
            {"pbrMetallicRoughness": {"baseColorFactor": [0.0, 0.0, 0.0, 1.0]}},
            {"pbrMetallicRoughness": {"baseColorFactor": [factor[0], factor[1], factor[2], 1.0],
                                      "baseColorTexture": {"index": 0}}}
        ],
        "textures": [{"source": 0, "sampler": 0}],
        "samplers": [{"wrapS": 10497, "wrapT": 33071}],
        "images": [{"uri": format!("data:image/png;base64,{}", b64(&png_bytes))}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 8, "type": "VEC3",
             "min": [-f, -f, z0], "max": [f, f, z1]},
            {"bufferView": 1, "componentType": 5126, "count": 8, "type": "VEC2"},
            {"bufferView": 2, "byteOffset": 0, "componentType": 5125, "count": 6, "type": "SCALAR"},
            {"bufferView": 2, "byteOffset": 24, "componentType": 5125, "count": 6, "type": "SCALAR"}
        ],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 96},
            {"buffer": 0, "byteOffset": 96, "byteLength": 64},
            {"buffer": 0, "byteOffset": 160, "byteLength": 48}
        ],
        "buffers": [{"byteLength": bytes.len(), "uri": format!("data:application/octet-stream;base64,{}", b64(&bytes))}]
    });
    std::fs::write(path, serde_json::to_string_pretty(&doc).expect("json")).expect("write gltf");
}

#[test]
fn textured_ceiling_gives_the_area_weighted_mix_of_its_colours() {
    let a = 0.5;
    let texels = [[200u8, 100, 50], [40, 160, 250]];
    let factor = [1.0, 0.8, 0.6];
    let dir = tempdir();
    let scene = dir.path().join("textured.gltf");
    // 64 texture periods per unit: the footprint within L_max holds ~110 of them.
    write_textured_gltf(&scene, a, factor, texels, 64.0);
    let mesh = Mesh::load(&scene).expect("load");
    let points = [(DVec3::ZERO, DVec3::Z)];
    for backend in backends() {
        for kind in [RhoKind::Step, RhoKind::Linear] {
            let want_w = ceiling_reference(kind, a);
            let lib = trace_lib(backend, &mesh, &points, &extras_params(kind));
            let (cli, _) = trace_cli(backend, &scene, &points, kind, &[]);
            for (via, (w, _, wc)) in [("library", lib[0]), ("cli", cli[0])] {
                for c in 0..3 {
                    // Bilinear over a repeating 2-texel row: the mean is the texels' mean.
                    let r = factor[c] * (srgb(texels[0][c]) + srgb(texels[1][c])) / 2.0;
                    let want = want_w + r * (1.0 - want_w);
                    let ctx = format!("{backend:?}, {}, {via}, channel {c}", kind.name());
                    assert!(
                        (wc[c] - want).abs() < TOL,
                        "{ctx}: W {} vs {want} (w {w})",
                        wc[c]
                    );
                }
            }
        }
    }
}

#[test]
fn lights_use_the_colour_bleeding_obscurance_per_channel_in_eq_5() {
    let a = 0.5;
    let dir = tempdir();
    let floor = Rect::new(2, 0.0, [-FAR, -FAR], [FAR, FAR]);
    let ceiling = Rect::new(2, a * LMAX, [-FAR, -FAR], [FAR, FAR]);
    let scene = write_obj(
        dir.path(),
        "lit",
        &[(floor, "black", [0.0; 3]), (ceiling, "tint", R)],
        DVec3::ZERO,
    );
    // A point light between floor and ceiling, visible from the probe point.
    let light = DVec3::new(0.3, 0.0, 0.25);
    let intensity = [2.0, 1.0, 0.5];
    let ambient = [0.2, 0.3, 0.4];
    let lights = dir.path().join("lights.toml");
    std::fs::write(
        &lights,
        format!(
            "ambient = {ambient:?}\nbeta = 0.0\n[[light]]\nposition = {:?}\nintensity = {intensity:?}\n",
            light.to_array()
        ),
    )
    .expect("write lights");
    let p = DVec3::ZERO;
    let to = light - p;
    let g = to.z / to.length() / to.length_squared();
    let points = [(p, DVec3::Z)];
    for backend in backends() {
        let lights_arg = lights.display().to_string();
        let (rows, _) = trace_cli(
            backend,
            &scene,
            &points,
            RhoKind::Linear,
            &["--lights", &lights_arg],
        );
        let out = probe_cli(
            &scene,
            &dir.path().join("points.csv"),
            backend,
            &[
                "--lmax",
                "1.0",
                "--rho",
                "linear",
                "--samples",
                &KNOWN_SAMPLES.to_string(),
                "--albedo",
                "--lights",
                &lights_arg,
            ]
            .map(String::from),
        );
        let csv = parse_probe_csv(&out.stdout).expect("probe csv");
        let rgb = csv.rgb.expect("lit columns")[0];
        let wc = rows[0].2;
        for c in 0..3 {
            let i_s = intensity[c] * g;
            let want = (ambient[c] + i_s) * wc[c] + i_s;
            assert!(
                (rgb[c] - want).abs() < 1e-5 * want.max(1.0),
                "{backend:?} channel {c}: I {} vs (I_A + I_S)·W_c + I_S = {want}",
                rgb[c]
            );
            // And not the plain-w result, which this tinted ceiling makes smaller.
            let plain = (ambient[c] + i_s) * csv.w[0] + i_s;
            assert!(
                rgb[c] > plain + 1e-3,
                "{backend:?} channel {c}: {} vs {plain}",
                rgb[c]
            );
        }
    }
}

/// `corner.obj`: a white floor (x in 0..2, y in −1..1) meeting a wall at x = 0 of material
/// `wall` (name, Kd).
fn corner(dir: &Path, wall: (&str, [f64; 3])) -> PathBuf {
    let floor = Rect::new(2, 0.0, [0.0, -1.0], [2.0, 1.0]);
    let side = Rect::new(0, 0.0, [-1.0, 0.0], [1.0, 2.0]);
    write_obj(
        dir,
        "corner",
        &[(floor, "white", [0.7; 3]), (side, wall.0, wall.1)],
        DVec3::ZERO,
    )
}

#[test]
fn bake_writes_the_extras_and_keeps_them_in_the_cache() {
    let dir = tempdir();
    let scene = corner(dir.path(), ("red", [0.9, 0.1, 0.1]));
    for backend in backends() {
        let out = dir.path().join(format!("out-{}", backend_name(backend)));
        let o = run_cli([
            "bake".as_ref(),
            scene.as_os_str(),
            "-o".as_ref(),
            out.as_os_str(),
            "--per-vertex".as_ref(),
            "--samples".as_ref(),
            "256".as_ref(),
            "--lmax".as_ref(),
            "1.0".as_ref(),
            "--bent-normals".as_ref(),
            "--albedo".as_ref(),
            "--backend".as_ref(),
            backend_name(backend).as_ref(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let csv = std::fs::read_to_string(out.join("vertices.csv")).expect("vertices.csv");
        let header = csv.lines().next().expect("header");
        assert_eq!(header, "index,x,y,z,nx,ny,nz,w,bx,by,bz,wr,wg,wb");
        let report: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("report.json")).expect("report"))
                .expect("json");
        assert!(report["bent_normals"]["patches_no_open_direction"].is_u64());
        assert!(report["albedo"][0]["mean"].as_f64().is_some());
        // The cache keeps them: relight writes the lit result from W_c.
        let cache = obscurance::output::cache::read(&out.join("obscurance.cache")).expect("cache");
        assert_eq!(cache.bent.len(), cache.patches());
        assert_eq!(cache.albedo.len(), cache.patches());
        // The CSV prints the stored f32 values exactly (shortest round-trip text).
        let rows: Vec<Vec<f32>> = csv
            .lines()
            .skip(1)
            .map(|l| {
                l.split(',')
                    .skip(8)
                    .map(|x| x.parse().expect("number"))
                    .collect()
            })
            .collect();
        assert_eq!(rows.len(), cache.patches());
        for (i, r) in rows.iter().enumerate() {
            assert_eq!(r[..3], cache.bent[i], "vertex {i}");
            assert_eq!(r[3..6], cache.albedo[i], "vertex {i}");
        }
        glb_has_extras(&out.join("scene.glb"));
    }
    // A glTF given back: every baked primitive carries them too.
    let gltf = dir.path().join("textured.gltf");
    write_textured_gltf(&gltf, 0.5, [1.0; 3], [[10, 20, 30], [200, 210, 220]], 4.0);
    let out = dir.path().join("out-gltf");
    let o = run_cli([
        "bake".as_ref(),
        gltf.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
        "--per-vertex".as_ref(),
        "--samples".as_ref(),
        "64".as_ref(),
        "--bent-normals".as_ref(),
        "--albedo".as_ref(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    glb_has_extras(&out.join("scene.glb"));
}

/// Every primitive of the GLB has the two extras attributes, float VEC3 with one per vertex.
fn glb_has_extras(path: &Path) {
    let bytes = std::fs::read(path).expect("scene.glb");
    let (json, _) = obscurance::scene::document::split_glb(path, &bytes).expect("glb");
    let j: serde_json::Value = serde_json::from_slice(json).expect("json");
    let mut prims = 0;
    for m in j["meshes"].as_array().expect("meshes") {
        for p in m["primitives"].as_array().expect("primitives") {
            let count = j["accessors"]
                [p["attributes"]["POSITION"].as_u64().expect("POSITION") as usize]["count"]
                .clone();
            for name in ["_BENT_NORMAL", "_ALBEDO_OBSCURANCE"] {
                let a = &j["accessors"][p["attributes"][name]
                    .as_u64()
                    .unwrap_or_else(|| panic!("{}: no {name}", path.display()))
                    as usize];
                assert_eq!(a["type"], "VEC3");
                assert_eq!(a["componentType"], 5126);
                assert_eq!(a["count"], count);
            }
            prims += 1;
        }
    }
    assert!(prims > 0);
    khronos_validate(path);
}

#[test]
fn hostile_textures_are_refused_naming_the_scene_and_material() {
    let dir = tempdir();
    // A real 1×1 PNG whose IHDR then claims 100000 × 100000 texels (CRC fixed), and garbage.
    let mut png_bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut png_bytes, 1, 1);
        enc.set_color(png::ColorType::Rgb);
        let mut w = enc.write_header().expect("png header");
        w.write_image_data(&[1, 2, 3]).expect("png data");
    }
    let mut huge = png_bytes.clone();
    huge[16..20].copy_from_slice(&100_000u32.to_be_bytes());
    huge[20..24].copy_from_slice(&100_000u32.to_be_bytes());
    let crc = crc32(&huge[12..29]);
    huge[29..33].copy_from_slice(&crc.to_be_bytes());
    for (name, bytes, says) in [
        ("huge", huge, "texels"),
        ("garbage", b"\x89PNG\r\n\x1a\nnot really".to_vec(), "PNG"),
    ] {
        let sub = dir.path().join(name);
        std::fs::create_dir_all(&sub).expect("dir");
        std::fs::write(sub.join("t.png"), &bytes).expect("png");
        std::fs::write(
            sub.join("s.obj"),
            "mtllib s.mtl\no q\nusemtl m\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 0 1\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n",
        )
        .expect("obj");
        std::fs::write(sub.join("s.mtl"), "newmtl m\nKd 1 1 1\nmap_Kd t.png\n").expect("mtl");
        let out = sub.join("out");
        let o = run_cli([
            "bake".as_ref(),
            sub.join("s.obj").as_os_str(),
            "-o".as_ref(),
            out.as_os_str(),
            "--albedo".as_ref(),
            "--per-vertex".as_ref(),
            "--samples".as_ref(),
            "16".as_ref(),
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success(),
            "{name}: a bad texture must fail the bake"
        );
        assert!(
            err.contains("s.obj") && err.contains("map_Kd of material 'm'") && err.contains(says),
            "{name}: {err}"
        );
        assert!(
            !out.join("vertices.csv").exists(),
            "{name}: no partial output"
        );
    }
}

#[test]
fn real_jpeg_base_colour_textures_decode() {
    let spider = Path::new("/usr/share/assimp/models/OBJ/spider.obj");
    if !spider.exists() {
        eprintln!("skipped: assimp-testmodels is not installed (scripts/setup installs it)");
        assert!(
            std::env::var_os("CI").is_none(),
            "CI installs assimp-testmodels"
        );
        return;
    }
    let mesh = Mesh::load(spider).expect("spider");
    let m = obscurance::scene::material::Materials::of(&mesh).expect("its JPEG textures decode");
    assert!(!m.textures.is_empty(), "the spider's map_Kd JPEGs are read");
    for t in &m.textures {
        assert_eq!(t.texels.len(), t.width * t.height);
        assert!(t.texels.iter().flatten().all(|c| (0.0..=1.0).contains(c)));
    }
}

#[test]
fn relight_and_update_keep_the_extras() {
    let dir = tempdir();
    let scene = corner(dir.path(), ("green", [0.1, 0.8, 0.2]));
    let lights = dir.path().join("lights.toml");
    std::fs::write(
        &lights,
        "ambient = [0.3, 0.3, 0.3]\nbeta = 0.0\n[[light]]\nposition = [1.0, 0.0, 1.5]\nintensity = [1.0, 1.0, 1.0]\n",
    )
    .expect("lights");
    let run = |args: &[&std::ffi::OsStr]| {
        let o = run_cli(args);
        assert!(
            o.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    };
    let (baked, relit, updated) = (
        dir.path().join("baked"),
        dir.path().join("relit"),
        dir.path().join("updated"),
    );
    let common = [
        "--per-vertex",
        "--samples",
        "128",
        "--lmax",
        "1.0",
        "--bent-normals",
        "--albedo",
    ];
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "bake".as_ref(),
        scene.as_os_str(),
        "-o".as_ref(),
        baked.as_os_str(),
    ];
    args.extend(common.iter().map(std::ffi::OsStr::new));
    args.extend(["--lights".as_ref(), lights.as_os_str()]);
    run(&args);
    run(&[
        "relight".as_ref(),
        baked.join("obscurance.cache").as_os_str(),
        "--lights".as_ref(),
        lights.as_os_str(),
        "-o".as_ref(),
        relit.as_os_str(),
    ]);
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "bake".as_ref(),
        scene.as_os_str(),
        "-o".as_ref(),
        updated.as_os_str(),
    ];
    args.extend(common.iter().map(std::ffi::OsStr::new));
    args.extend([
        "--lights".as_ref(),
        lights.as_os_str(),
        "--update".as_ref(),
        baked.as_os_str(),
    ]);
    run(&args);
    let csv = |d: &Path| std::fs::read_to_string(d.join("vertices.csv")).expect("vertices.csv");
    let header = csv(&baked).lines().next().map(str::to_owned);
    assert_eq!(
        header.as_deref(),
        Some("index,x,y,z,nx,ny,nz,w,r,g,b,bx,by,bz,wr,wg,wb")
    );
    // Relit from the cache: the lit columns come from the cached W_c, so all agree exactly.
    assert_eq!(csv(&relit), csv(&baked), "relight");
    assert_eq!(csv(&updated), csv(&baked), "update of an unchanged scene");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(updated.join("report.json")).expect("report"))
            .expect("json");
    assert_eq!(
        report["update"]["patches_retraced"], 0,
        "{}",
        report["update"]
    );
}

#[test]
fn the_extras_path_gives_the_plain_w_and_does_not_depend_on_threads() {
    let mesh = Mesh::load(&repo_scene("cornell-box.obj")).expect("cornell box");
    let points: Vec<(DVec3, DVec3)> = (0..40)
        .map(|i| {
            let x = -0.95 + 1.9 * f64::from(i) / 39.0;
            (
                DVec3::new(x, -1.0, 0.1 * (f64::from(i) * 0.7).sin()),
                DVec3::Y,
            )
        })
        .collect();
    let pts = patches(&mesh, &points);
    for backend in backends() {
        let tracer = backend::build(backend, &mesh).expect("backend");
        let run = |p: &BakeParams| {
            bake::trace_patches(tracer.as_ref(), &mesh, &pts, p, &Control::default())
                .expect("trace")
        };
        let plain = BakeParams {
            samples: 256,
            ..params(RhoKind::Linear, 0.5, 256, 3)
        };
        let a = run(&plain);
        let b = run(&BakeParams {
            bent_normals: true,
            albedo: true,
            threads: 1,
            tile_size: 3,
            ..plain.clone()
        });
        let c = run(&BakeParams {
            bent_normals: true,
            albedo: true,
            threads: 2,
            tile_size: 7,
            ..plain.clone()
        });
        // Same rays, same closest hits: w is bit-identical to the plain path's.
        assert_eq!(a.estimates, b.estimates, "{backend:?}");
        assert_eq!(b.estimates, c.estimates, "{backend:?}");
        assert_eq!(
            b.extras, c.extras,
            "{backend:?}: extras depend on threads or tiles"
        );
        assert!(a.extras.is_none());
        // The red wall is at x = −1, the green one at x = +1.
        let x = b.extras.expect("extras");
        let (first, last) = (x[0].albedo, x[39].albedo);
        assert!(
            first[0] > first[1] && last[1] > last[0],
            "{first:?} {last:?}"
        );
    }
}

fn repo_scene(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenes")
        .join(name)
}
