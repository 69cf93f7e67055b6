//! The file writers of `bake`, through the library: lightmap dilation, EXR, PNG, CSV, PLY, GLB
//! (parsed back with the `gltf` crate and checked by the Khronos validator) and the cache.

use crate::common::{khronos_validate, run_validator};
use glam::{DVec3, Vec3};
use obscurance::Error;
use obscurance::output::cache::{self, Cache, CacheLayout};
use obscurance::output::glb::{GlbBake, write_glb};
use obscurance::output::lightmap::{DEFAULT_DILATE, Lightmap, dilate};
use obscurance::output::{exr, png as opng, vertices};
use obscurance::scene::{Mesh, RawMesh, fnv1a};
use std::path::Path;

// ---------------------------------------------------------------- helpers

/// An L of two unit quads (floor z = 0, wall x = 0), 8 vertices, 4 triangles, with normals and
/// two UV sets (set 1 packs the quads side by side, as a lightmap atlas would), all moved by
/// `offset` in file coordinates.
fn l_mesh(offset: DVec3, with_normals: bool) -> Mesh {
    let p = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [1.0, 1.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 1.0, 1.0],
        [0.0, 0.0, 1.0],
    ];
    let n = [[0.0, 0.0, 1.0]; 4].into_iter().chain([[1.0, 0.0, 0.0]; 4]);
    let uv0 = [[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]].repeat(2);
    let uv1 = vec![
        [0.05, 0.95],
        [0.45, 0.95],
        [0.45, 0.05],
        [0.05, 0.05],
        [0.55, 0.95],
        [0.95, 0.95],
        [0.95, 0.05],
        [0.55, 0.05],
    ];
    let raw = RawMesh {
        positions: p.iter().map(|&q| DVec3::from_array(q) + offset).collect(),
        normals: with_normals.then(|| n.map(DVec3::from_array).collect()),
        uv_sets: vec![uv0, uv1],
        triangles: vec![[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]],
        tri_source: vec![0, 0, 1, 1],
        sources: vec!["floor".into(), "wall".into()],
        vertex_lines: None,
        document: None,
    };
    Mesh::from_raw(Path::new("l-shape.obj"), raw).expect("valid test mesh")
}

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

/// A map with deterministic, distinct values on a covered region (every texel with
/// `(x + 2y) % 3 != 0` is covered), rgb optional.
fn patterned_map(width: u32, height: u32, rgb: bool) -> Lightmap {
    let mut m = Lightmap::new(width, height);
    let mut lit = Vec::new();
    for y in 0..height {
        for x in 0..width {
            let i = m.index(x, y);
            let covered = (x + 2 * y) % 3 != 0;
            if covered {
                m.coverage[i] = 1.0;
                m.w[i] = (i as f32 * 0.137).fract();
            }
            lit.push(if covered {
                [m.w[i] * 2.0, m.w[i], i as f32 / 1000.0]
            } else {
                [0.0; 3]
            });
        }
    }
    if rgb {
        m.rgb = Some(lit);
    }
    m
}

fn decode_png(
    path: &Path,
) -> (
    ::png::OutputInfo,
    Vec<u8>,
    Option<::png::SrgbRenderingIntent>,
) {
    let bytes = std::fs::read(path).expect("read png");
    let dec = ::png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = dec.read_info().expect("png header");
    let srgb = reader.info().srgb;
    let mut buf = vec![0; reader.output_buffer_size().expect("buffer size")];
    let info = reader.next_frame(&mut buf).expect("png frame");
    buf.truncate(info.buffer_size());
    (info, buf, srgb)
}

// ---------------------------------------------------------------- dilation

#[test]
fn dilate_one_texel_grows_a_5x5_block_in_two_rings() {
    let mut m = Lightmap::new(9, 9);
    let c = m.index(4, 4);
    m.coverage[c] = 1.0;
    m.w[c] = 0.625;
    m.rgb = Some(vec![[0.0; 3]; 81]);
    if let Some(rgb) = &mut m.rgb {
        rgb[c] = [0.25, 0.5, 0.75];
    }
    let before = m.coverage.clone();
    dilate(&mut m, DEFAULT_DILATE);
    assert_eq!(DEFAULT_DILATE, 2);
    assert_eq!(m.coverage, before, "coverage must not change");
    let rgb = m.rgb.as_ref().unwrap();
    for y in 0..9u32 {
        for x in 0..9u32 {
            let i = m.index(x, y);
            let inside = x.abs_diff(4) <= 2 && y.abs_diff(4) <= 2;
            if inside {
                assert_eq!(m.w[i], 0.625, "w at ({x},{y})");
                assert_eq!(rgb[i], [0.25, 0.5, 0.75], "rgb at ({x},{y})");
                assert!(m.is_filled(i));
            } else {
                assert_eq!(
                    m.w[i], 0.0,
                    "({x},{y}) is beyond ring 2 and must stay empty"
                );
                assert_eq!(rgb[i], [0.0; 3]);
                assert!(!m.is_filled(i));
            }
        }
    }
}

#[test]
fn dilate_averages_filled_neighbours() {
    // 5×3, covered (1,1) = 0.0 and (3,1) = 1.0: one ring fills everything.
    let mut m = Lightmap::new(5, 3);
    let (a, b) = (m.index(1, 1), m.index(3, 1));
    m.coverage[a] = 1.0;
    m.coverage[b] = 1.0;
    m.w[b] = 1.0;
    dilate(&mut m, 1);
    let w = |x, y| m.w[m.index(x, y)];
    // Middle column sees both covered texels: (0 + 1) / 2.
    for y in 0..3 {
        assert_eq!(w(2, y), 0.5, "(2,{y})");
    }
    // Outer columns see only one of them.
    for y in 0..3 {
        assert_eq!(w(0, y), 0.0);
        assert_eq!(w(4, y), 1.0);
    }
    assert_eq!(w(1, 0), 0.0);
    assert_eq!(w(3, 2), 1.0);

    // Ring 2 averages ring-1 values: 7×1, covered (0) = 1.0; ring 1 = (1) ← 1.0; ring 2 = (2)
    // ← mean of (1) only = 1.0. With two sources: covered (0) = 0 and (6) = 1 in 7×1, ring 1
    // fills (1) = 0 and (5) = 1, ring 2 fills (2) = 0 and (4) = 1, (3) stays empty.
    let mut m = Lightmap::new(7, 1);
    m.coverage[0] = 1.0;
    m.coverage[6] = 1.0;
    m.w[6] = 1.0;
    dilate(&mut m, 2);
    assert_eq!(m.w, vec![0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
    assert!(!m.is_filled(3));
    dilate(&mut m, 3);
    assert_eq!(m.w[3], 0.5, "ring 3 meets both fronts: (0 + 1) / 2");
}

#[test]
fn dilate_ring_k_is_exactly_chebyshev_distance_k() {
    // An irregular covered set; brute-force Chebyshev distances are the reference.
    let (wd, ht) = (23u32, 17u32);
    let covered: Vec<(u32, u32)> =
        vec![(3, 3), (4, 3), (10, 8), (11, 9), (20, 2), (0, 16), (15, 15)];
    let dist = |x: u32, y: u32| {
        covered
            .iter()
            .map(|&(cx, cy)| x.abs_diff(cx).max(y.abs_diff(cy)))
            .min()
            .unwrap()
    };
    for rings in 0..=4 {
        let mut m = Lightmap::new(wd, ht);
        for &(x, y) in &covered {
            let i = m.index(x, y);
            m.coverage[i] = 1.0;
            m.w[i] = 0.5 + 0.01 * x as f32; // non-zero, so filled texels are non-zero
        }
        dilate(&mut m, rings);
        for y in 0..ht {
            for x in 0..wd {
                let i = m.index(x, y);
                let d = dist(x, y);
                assert_eq!(
                    m.is_filled(i),
                    d <= rings,
                    "({x},{y}) at distance {d} after {rings} rings"
                );
                assert_eq!(m.coverage[i] > 0.0, d == 0);
            }
        }
    }
}

#[test]
fn dilate_is_deterministic() {
    let mut a = patterned_map(31, 19, true);
    // Punch a hole so dilation has work beyond the pattern's own gaps.
    for y in 5..12 {
        for x in 8..20 {
            let i = a.index(x, y);
            a.coverage[i] = 0.0;
            a.w[i] = 0.0;
            a.rgb.as_mut().unwrap()[i] = [0.0; 3];
        }
    }
    let mut b = a.clone();
    dilate(&mut a, 3);
    dilate(&mut b, 3);
    assert_eq!(a, b);
}

// ---------------------------------------------------------------- EXR

#[test]
fn exr_round_trip_with_and_without_rgb() {
    let dir = tmp();
    for rgb in [false, true] {
        let mut m = patterned_map(13, 7, rgb);
        dilate(&mut m, 2);
        let path = dir.path().join(format!("map-{rgb}.exr"));
        exr::write_lightmap(&path, &m).unwrap();
        let back = exr::read_lightmap(&path).unwrap();
        assert_eq!((back.width, back.height), (13, 7));
        assert_eq!(back.w, m.w, "Y = w, bit for bit");
        assert_eq!(back.coverage, m.coverage, "A = coverage");
        assert_eq!(back.rgb, m.rgb);

        // The channel names are the documented contract.
        let image = ::exr::prelude::read_all_data_from_file(&path).unwrap();
        let names: Vec<String> = image.layer_data[0]
            .channel_data
            .list
            .iter()
            .map(|c| c.name.to_string())
            .collect();
        let want: Vec<&str> = if rgb {
            vec!["A", "B", "G", "R", "Y"]
        } else {
            vec!["A", "Y"]
        };
        assert_eq!(names, want);
        assert!(
            !std::fs::read_dir(dir.path()).unwrap().any(|e| e
                .unwrap()
                .file_name()
                .to_string_lossy()
                .ends_with(".tmp")),
            "no temp file left behind"
        );
    }
}

#[test]
fn exr_errors_name_the_file() {
    let dir = tmp();
    let path = dir.path().join("not-an.exr");
    std::fs::write(&path, b"hello").unwrap();
    let e = exr::read_lightmap(&path).unwrap_err();
    assert!(matches!(e, Error::Parse { .. }), "{e}");
    assert!(e.to_string().contains("not-an.exr"), "{e}");

    let bad = Lightmap {
        width: 4,
        height: 4,
        w: vec![0.0; 15],
        coverage: vec![0.0; 16],
        rgb: None,
    };
    let e = exr::write_lightmap(&dir.path().join("bad.exr"), &bad).unwrap_err();
    assert!(matches!(e, Error::InvalidArgument(_)), "{e}");
    assert!(!dir.path().join("bad.exr").exists());
}

// ---------------------------------------------------------------- PNG

#[test]
fn srgb_oetf_known_values() {
    // 0.5 → 1.055·0.5^(1/2.4) − 0.055 = 0.735357 → 187.52 → 188.
    assert_eq!(opng::srgb_encode(0.5), 188);
    // 0.18 (mid grey) → 0.461356 → 117.65 → 118.
    assert_eq!(opng::srgb_encode(0.18), 118);
    // Linear segment: 0.001 · 12.92 · 255 = 3.29 → 3.
    assert_eq!(opng::srgb_encode(0.001), 3);
    assert_eq!(opng::srgb_encode(0.0), 0);
    assert_eq!(opng::srgb_encode(1.0), 255);
    assert_eq!(opng::srgb_encode(-1.0), 0);
    assert_eq!(opng::srgb_encode(7.0), 255);
    assert_eq!(opng::srgb_encode(f32::NAN), 0);
    for c in 0..=255u8 {
        assert_eq!(
            opng::srgb_encode(opng::srgb_decode(c)),
            c,
            "decode/encode round trip of {c}"
        );
    }
}

#[test]
fn png_lightmap_is_w_as_its_value_16_bit_linear_with_empty_texels_transparent() {
    let dir = tmp();
    let mut m = Lightmap::new(6, 4);
    let vals = [
        (0, 0, 0.5f32),
        (1, 0, 0.18),
        (2, 0, 1.0),
        (3, 0, 0.0),
        (4, 0, 0.001),
    ];
    for &(x, y, w) in &vals {
        let i = m.index(x, y);
        m.coverage[i] = 1.0;
        m.w[i] = w;
    }
    dilate(&mut m, 1); // fills row 1; (5,0) gets w(4,0); rows 2..3 stay empty
    let path = dir.path().join("preview.png");
    opng::write_lightmap_preview(&path, &m).unwrap();
    let (info, px, srgb) = decode_png(&path);
    assert_eq!((info.width, info.height), (6, 4));
    assert_eq!(info.color_type, ::png::ColorType::GrayscaleAlpha);
    assert_eq!(info.bit_depth, ::png::BitDepth::Sixteen);
    assert!(srgb.is_none(), "an AO map is data: no sRGB chunk");
    // (grey, alpha), big-endian 16-bit.
    let at = |x: usize, y: usize| {
        let k = (y * 6 + x) * 4;
        (
            u16::from_be_bytes([px[k], px[k + 1]]),
            u16::from_be_bytes([px[k + 2], px[k + 3]]),
        )
    };
    // The code is round(65535·w): 0.5 → 32767.5 → 32768; 0.18 → 11796.3 → 11796.
    assert_eq!(at(0, 0), (32768, 65535));
    assert_eq!(at(1, 0), (11796, 65535));
    assert_eq!(at(2, 0), (65535, 65535));
    assert_eq!(
        at(3, 0),
        (0, 65535),
        "covered w = 0 is opaque black, not empty"
    );
    assert_eq!(at(4, 0), (66, 65535), "0.001 → 65.5 → 66");
    assert_eq!(at(5, 0), (66, 65535), "dilated from (4,0)");
    // (0,1) is dilated from (0,0) and (1,0): (0.5 + 0.18) / 2 = 0.34 → 22281.9 → 22282.
    assert_eq!(at(0, 1), (22282, 65535));
    for x in 0..6 {
        assert_eq!(at(x, 2), (0, 0), "({x},2) is empty: transparent");
        assert_eq!(at(x, 3), (0, 0));
    }
    // Read back as an engine would (value / 65535), w comes back within half a code.
    for &(x, y, w) in &vals {
        let back = f32::from(at(x as usize, y as usize).0) / 65535.0;
        assert!(
            (back - w).abs() <= 0.5 / 65535.0 + 1e-7,
            "({x},{y}): {back} vs {w}"
        );
    }
}

#[test]
fn png_lit_preview_and_rgb8() {
    let dir = tmp();
    let mut m = Lightmap::new(3, 1);
    m.coverage = vec![1.0, 1.0, 0.0];
    m.w = vec![1.0, 1.0, 0.0];
    m.rgb = Some(vec![[0.5, 0.18, 2.0], [0.0, 1.0, -1.0], [0.0; 3]]);
    let path = dir.path().join("lit.png");
    opng::write_lit_preview(&path, &m).unwrap();
    let (_, px, _) = decode_png(&path);
    assert_eq!(&px[0..3], &[188, 118, 255], "clamped above 1");
    assert_eq!(&px[3..6], &[0, 255, 0], "clamped below 0");
    assert_eq!(&px[6..9], &opng::BACKGROUND);
    // One stop up doubles linear values: 0.25 → 0.5.
    m.rgb = Some(vec![[0.25, 0.09, 0.0], [0.0; 3], [0.0; 3]]);
    opng::write_lit_preview_exposed(&path, &m, 1.0).unwrap();
    let (_, px, _) = decode_png(&path);
    assert_eq!(&px[0..3], &[188, 118, 0]);

    let no_rgb = Lightmap::new(2, 2);
    assert!(matches!(
        opng::write_lit_preview(&dir.path().join("x.png"), &no_rgb),
        Err(Error::InvalidArgument(_))
    ));

    let path = dir.path().join("rgb8.png");
    let pixels: Vec<u8> = (0..2 * 3 * 3).map(|i| i as u8 * 10).collect();
    opng::write_rgb8(&path, 3, 2, &pixels).unwrap();
    let (info, px, _) = decode_png(&path);
    assert_eq!((info.width, info.height), (3, 2));
    assert_eq!(px, pixels);
    assert!(matches!(
        opng::write_rgb8(&path, 3, 3, &pixels),
        Err(Error::InvalidArgument(_))
    ));
}

// ---------------------------------------------------------------- CSV / PLY

fn vertex_results(mesh: &Mesh) -> (Vec<Vec3>, Vec<f32>, Vec<[f32; 3]>) {
    let nv = mesh.vertex_count();
    let normals: Vec<Vec3> = mesh.normals.clone().unwrap_or_else(|| vec![Vec3::Z; nv]);
    let w: Vec<f32> = (0..nv).map(|i| 0.1 + 0.1 * i as f32).collect();
    let rgb: Vec<[f32; 3]> = w.iter().map(|&w| [w, w * 0.5, 1.0 - w]).collect();
    (normals, w, rgb)
}

#[test]
fn csv_header_rows_and_file_coordinates_far_from_origin() {
    let dir = tmp();
    let offset = DVec3::new(1e6, -2e6, 1e6);
    let mesh = l_mesh(offset, true);
    let (normals, w, rgb) = vertex_results(&mesh);
    let path = dir.path().join("v.csv");
    vertices::write_csv(&path, &mesh, &normals, &w, None).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "index,x,y,z,nx,ny,nz,w");
    assert_eq!(lines.len(), 1 + mesh.vertex_count());
    // The quad corners are multiples of 1/2 around a shift of 1e6 + 1/2: exact in f32, so the
    // file coordinates come back exactly (an f32 of 1e6 + 0.5 alone would already be exact,
    // but the y = −2e6 + 1 … tell the shift was applied in f64).
    let ref_pos = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [1.0, 1.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 1.0, 1.0],
        [0.0, 0.0, 1.0],
    ];
    for (i, line) in lines[1..].iter().enumerate() {
        let f: Vec<f64> = line.split(',').map(|s| s.parse().unwrap()).collect();
        assert_eq!(f.len(), 8);
        assert_eq!(f[0], i as f64);
        let want = DVec3::from_array(ref_pos[i]) + offset;
        assert_eq!(DVec3::new(f[1], f[2], f[3]), want, "row {i}");
        assert_eq!(
            [f[4] as f32, f[5] as f32, f[6] as f32],
            normals[i].to_array()
        );
        assert_eq!(f[7] as f32, w[i]);
    }

    // With rgb: three more columns.
    vertices::write_csv(&path, &mesh, &normals, &w, Some(&rgb)).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "index,x,y,z,nx,ny,nz,w,r,g,b");
    let last: Vec<f32> = lines[8].split(',').map(|s| s.parse().unwrap()).collect();
    assert_eq!(&last[8..], &rgb[7]);

    // Non-dyadic coordinates far out: within f32 rounding of the *local* value, where a plain
    // f32 of the file coordinate would be off by up to 1/16.
    let raw = RawMesh {
        positions: vec![
            DVec3::new(1e6 + 0.1, 1e6, 0.0),
            DVec3::new(1e6 + 1.3, 1e6, 0.0),
            DVec3::new(1e6 + 0.1, 1e6 + 0.7, 0.0),
        ],
        triangles: vec![[0, 1, 2]],
        tri_source: vec![0],
        sources: vec!["t".into()],
        ..RawMesh::default()
    };
    let tri = Mesh::from_raw(Path::new("t.obj"), raw.clone()).unwrap();
    vertices::write_csv(&path, &tri, &[Vec3::Z; 3], &[1.0; 3], None).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    for (line, p) in text.lines().skip(1).zip(&raw.positions) {
        let f: Vec<f64> = line.split(',').map(|s| s.parse().unwrap()).collect();
        let err = (DVec3::new(f[1], f[2], f[3]) - *p).abs().max_element();
        assert!(err < 1e-6, "{line}: error {err}");
    }

    let e = vertices::write_csv(&path, &mesh, &normals, &w[..3], None).unwrap_err();
    assert!(matches!(e, Error::InvalidArgument(_)), "{e}");
}

/// A tiny PLY reader for what `write_ply` writes: header, then binary little-endian records.
struct Ply {
    vertex_props: Vec<(String, String)>,
    vertices: Vec<Vec<f64>>,
    faces: Vec<Vec<u32>>,
}

fn read_ply(bytes: &[u8]) -> Ply {
    let end = b"end_header\n";
    let hlen = bytes
        .windows(end.len())
        .position(|w| w == end)
        .expect("end_header")
        + end.len();
    let header = std::str::from_utf8(&bytes[..hlen]).unwrap();
    let mut lines = header.lines();
    assert_eq!(lines.next(), Some("ply"));
    assert_eq!(lines.next(), Some("format binary_little_endian 1.0"));
    let (mut nv, mut nf) = (0usize, 0usize);
    let mut props = Vec::new();
    let mut current = "";
    for l in lines {
        let t: Vec<&str> = l.split_whitespace().collect();
        match t.as_slice() {
            ["element", "vertex", n] => {
                nv = n.parse().unwrap();
                current = "vertex";
            }
            ["element", "face", n] => {
                nf = n.parse().unwrap();
                current = "face";
            }
            ["property", "list", "uchar", "uint", "vertex_indices"] => assert_eq!(current, "face"),
            ["property", ty, name] => {
                assert_eq!(current, "vertex");
                props.push((ty.to_string(), name.to_string()));
            }
            ["comment", ..] | ["end_header"] => {}
            other => panic!("unexpected header line {other:?}"),
        }
    }
    let mut at = hlen;
    let mut take = |n: usize| {
        let s = &bytes[at..at + n];
        at += n;
        s
    };
    let mut vertices = Vec::new();
    for _ in 0..nv {
        let mut v = Vec::new();
        for (ty, _) in &props {
            v.push(match ty.as_str() {
                "double" => f64::from_le_bytes(take(8).try_into().unwrap()),
                "float" => f64::from(f32::from_le_bytes(take(4).try_into().unwrap())),
                "uchar" => f64::from(take(1)[0]),
                t => panic!("type {t}"),
            });
        }
        vertices.push(v);
    }
    let mut faces = Vec::new();
    for _ in 0..nf {
        let k = take(1)[0] as usize;
        faces.push(
            (0..k)
                .map(|_| u32::from_le_bytes(take(4).try_into().unwrap()))
                .collect(),
        );
    }
    assert_eq!(at, bytes.len(), "no trailing bytes");
    Ply {
        vertex_props: props,
        vertices,
        faces,
    }
}

#[test]
fn ply_parses_back_with_counts_positions_colours() {
    let dir = tmp();
    let offset = DVec3::new(-3e5, 1e6, 2.5);
    let mesh = l_mesh(offset, true);
    let (normals, w, rgb) = vertex_results(&mesh);
    let path = dir.path().join("v.ply");
    for lit in [false, true] {
        vertices::write_ply(&path, &mesh, &normals, &w, lit.then_some(rgb.as_slice())).unwrap();
        let ply = read_ply(&std::fs::read(&path).unwrap());
        let names: Vec<&str> = ply.vertex_props.iter().map(|(_, n)| n.as_str()).collect();
        assert_eq!(
            names,
            ["x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "w"]
        );
        assert_eq!(ply.vertex_props[0].0, "double");
        assert_eq!(ply.vertices.len(), mesh.vertex_count());
        assert_eq!(ply.faces.len(), mesh.triangle_count());
        for (f, t) in ply.faces.iter().zip(mesh.indices()) {
            assert_eq!(f.as_slice(), t.as_slice());
        }
        for (i, v) in ply.vertices.iter().enumerate() {
            let file = mesh.to_file(Vec3::from_array(mesh.positions()[i]));
            assert_eq!([v[0], v[1], v[2]], file.to_array());
            assert!((file - offset).abs().max_element() <= 1.0 + 1e-9);
            assert_eq!(
                [v[3] as f32, v[4] as f32, v[5] as f32],
                normals[i].to_array()
            );
            let want = if lit {
                rgb[i].map(opng::srgb_encode)
            } else {
                [opng::srgb_encode(w[i]); 3]
            };
            assert_eq!([v[6] as u8, v[7] as u8, v[8] as u8], want);
            assert_eq!(v[9] as f32, w[i]);
        }
    }
}

// ---------------------------------------------------------------- GLB

/// The GLB's JSON chunk, parsed with serde_json (f64 values, as written).
fn glb_json(bytes: &[u8]) -> serde_json::Value {
    assert_eq!(&bytes[0..4], b"glTF");
    assert_eq!(u32::from_le_bytes(bytes[4..8].try_into().unwrap()), 2);
    assert_eq!(
        u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize,
        bytes.len()
    );
    let jlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    assert_eq!(&bytes[16..20], b"JSON");
    assert_eq!(jlen % 4, 0, "JSON chunk is 4-byte aligned");
    let blen_at = 20 + jlen;
    let blen = u32::from_le_bytes(bytes[blen_at..blen_at + 4].try_into().unwrap()) as usize;
    assert_eq!(&bytes[blen_at + 4..blen_at + 8], b"BIN\0");
    assert_eq!(blen % 4, 0, "BIN chunk is 4-byte aligned");
    assert_eq!(blen_at + 8 + blen, bytes.len());
    serde_json::from_slice(&bytes[20..20 + jlen]).unwrap()
}

#[test]
fn validator_script_rejects_a_broken_glb() {
    // Proves the check above is live: a GLB whose POSITION min is wrong must fail.
    let dir = tmp();
    let mesh = l_mesh(DVec3::ZERO, true);
    let (normals, w, _) = vertex_results(&mesh);
    let bytes = obscurance::output::glb::encode_glb(
        Path::new("x.glb"),
        &mesh,
        &GlbBake::Vertex {
            w: &w,
            normals: &normals,
            rgb: None,
        },
    )
    .unwrap();
    let mut json = glb_json(&bytes);
    json["accessors"][0]["min"][0] = serde_json::json!(-5.0);
    let mut j = serde_json::to_vec(&json).unwrap();
    j.resize(j.len().next_multiple_of(4), b' ');
    let jlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let bin = &bytes[20 + jlen..];
    let mut out = Vec::new();
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&((12 + 8 + j.len() + bin.len()) as u32).to_le_bytes());
    out.extend_from_slice(&(j.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&j);
    out.extend_from_slice(bin);
    let path = dir.path().join("broken.glb");
    std::fs::write(&path, &out).unwrap();
    let Some((ok, report)) = run_validator(&path) else {
        return;
    };
    assert!(!ok, "the script must exit non-zero on errors");
    let codes: Vec<&str> = report["issues"]["messages"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|m| m["severity"] == 0)
        .map(|m| m["code"].as_str().unwrap())
        .collect();
    assert_eq!(codes, ["ACCESSOR_MIN_MISMATCH"]);
}

#[test]
fn glb_lightmap_parses_and_validates() {
    let dir = tmp();
    let offset = DVec3::new(1e6 + 0.25, -7.0, 3e5);
    let mesh = l_mesh(offset, true);
    let mut map = patterned_map(16, 8, false);
    dilate(&mut map, DEFAULT_DILATE);
    let path = dir.path().join("lm.glb");
    write_glb(
        &path,
        &mesh,
        &GlbBake::Lightmap {
            map: &map,
            uv_set: 1,
        },
    )
    .unwrap();
    let bytes = std::fs::read(&path).unwrap();

    // Node translation = shift, in f64 as written.
    let json = glb_json(&bytes);
    let t: Vec<f64> = json["nodes"][0]["translation"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(t, mesh.shift.to_array());
    assert_eq!(json["samplers"][0]["magFilter"], 9729);
    assert_eq!(json["samplers"][0]["minFilter"], 9729);
    assert_eq!(json["samplers"][0]["wrapS"], 33071);
    assert_eq!(json["samplers"][0]["wrapT"], 33071);
    for v in json["bufferViews"].as_array().unwrap() {
        assert_eq!(v["byteOffset"].as_u64().unwrap() % 4, 0);
    }

    let gltf = gltf::Gltf::from_slice(&bytes).expect("gltf crate accepts it");
    let blob = gltf.blob.clone().expect("binary chunk");
    let prim = gltf.meshes().next().unwrap().primitives().next().unwrap();
    let occ = prim
        .material()
        .occlusion_texture()
        .expect("occlusionTexture");
    assert_eq!(occ.tex_coord(), 1);
    assert_eq!(occ.texture().index(), 0);
    let reader = prim.reader(|_| Some(&blob[..]));
    let pos: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
    assert_eq!(pos, mesh.positions());
    let nrm: Vec<[f32; 3]> = reader.read_normals().unwrap().collect();
    assert_eq!(nrm.len(), mesh.vertex_count());
    for (s, set) in mesh.uv_sets.iter().enumerate() {
        let uv: Vec<[f32; 2]> = reader
            .read_tex_coords(s as u32)
            .unwrap()
            .into_f32()
            .collect();
        assert_eq!(&uv, set);
    }
    let idx: Vec<u32> = reader.read_indices().unwrap().into_u32().collect();
    assert_eq!(
        idx,
        mesh.indices().iter().flatten().copied().collect::<Vec<_>>()
    );
    let acc = prim.get(&gltf::Semantic::Positions).unwrap();
    assert!(acc.min().is_some() && acc.max().is_some());

    // The embedded PNG holds w quantised linearly.
    let image = gltf.images().next().unwrap();
    let gltf::image::Source::View { view, mime_type } = image.source() else {
        panic!("image must be in a buffer view");
    };
    assert_eq!(mime_type, "image/png");
    let png_bytes = &blob[view.offset()..view.offset() + view.length()];
    let mut reader = ::png::Decoder::new(std::io::Cursor::new(png_bytes))
        .read_info()
        .unwrap();
    assert!(
        reader.info().srgb.is_none(),
        "occlusion data is linear, no sRGB tag"
    );
    let mut px = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut px).unwrap();
    assert_eq!((info.width, info.height), (16, 8));
    assert_eq!(info.color_type, ::png::ColorType::Grayscale);
    let want: Vec<u8> = map.w.iter().map(|&w| opng::linear_encode(w)).collect();
    assert_eq!(&px[..info.buffer_size()], &want[..]);
    assert_eq!(opng::linear_encode(0.5), 128);

    khronos_validate(&path);

    // Without normals in the mesh: NORMAL is omitted (clients compute flat normals).
    let bare = l_mesh(offset, false);
    let path2 = dir.path().join("lm-bare.glb");
    write_glb(
        &path2,
        &bare,
        &GlbBake::Lightmap {
            map: &map,
            uv_set: 0,
        },
    )
    .unwrap();
    let json = glb_json(&std::fs::read(&path2).unwrap());
    assert!(
        json["meshes"][0]["primitives"][0]["attributes"]
            .get("NORMAL")
            .is_none()
    );
    assert_eq!(json["materials"][0]["occlusionTexture"]["texCoord"], 0);
    khronos_validate(&path2);

    // A UV set the mesh does not have is refused.
    let e = write_glb(
        &dir.path().join("x.glb"),
        &mesh,
        &GlbBake::Lightmap {
            map: &map,
            uv_set: 2,
        },
    )
    .unwrap_err();
    assert!(matches!(e, Error::InvalidArgument(_)), "{e}");
}

#[test]
fn glb_vertex_colours_parse_and_validate() {
    let dir = tmp();
    let offset = DVec3::new(-5e5, 2e6, 1e6);
    let mesh = l_mesh(offset, true);
    let (mut normals, w, rgb) = vertex_results(&mesh);
    normals[3] = Vec3::ZERO; // must be repaired, the validator rejects non-unit normals
    normals[5] *= 3.0;
    for lit in [false, true] {
        let path = dir.path().join(format!("v-{lit}.glb"));
        let bake = GlbBake::Vertex {
            w: &w,
            normals: &normals,
            rgb: lit.then_some(rgb.as_slice()),
        };
        write_glb(&path, &mesh, &bake).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let json = glb_json(&bytes);
        let t: Vec<f64> = json["nodes"][0]["translation"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(t, mesh.shift.to_array());
        assert!(json.get("images").is_none());

        let gltf = gltf::Gltf::from_slice(&bytes).unwrap();
        let blob = gltf.blob.clone().unwrap();
        let prim = gltf.meshes().next().unwrap().primitives().next().unwrap();
        assert!(prim.material().occlusion_texture().is_none());
        let reader = prim.reader(|_| Some(&blob[..]));
        let colours: Vec<[f32; 3]> = reader
            .read_colors(0)
            .expect("COLOR_0")
            .into_rgb_f32()
            .collect();
        for (i, c) in colours.iter().enumerate() {
            let want = if lit {
                rgb[i].map(|v| v.clamp(0.0, 1.0))
            } else {
                [w[i].min(1.0); 3]
            };
            assert_eq!(*c, want, "vertex {i}");
        }
        let nrm: Vec<[f32; 3]> = reader.read_normals().unwrap().collect();
        assert_eq!(nrm[0], [0.0, 0.0, 1.0]);
        assert_eq!(
            nrm[3],
            [0.0, 0.0, 1.0],
            "zero normal replaced by its face normal"
        );
        assert_eq!(nrm[5], [1.0, 0.0, 0.0], "renormalised");
        khronos_validate(&path);
    }
    let e = write_glb(
        &dir.path().join("x.glb"),
        &mesh,
        &GlbBake::Vertex {
            w: &w[..2],
            normals: &normals,
            rgb: None,
        },
    )
    .unwrap_err();
    assert!(matches!(e, Error::InvalidArgument(_)), "{e}");
}

// ---------------------------------------------------------------- cache

fn sample_cache(lightmap: bool) -> Cache {
    let n = 37usize;
    let layout = if lightmap {
        CacheLayout::Lightmap {
            width: 8,
            height: 8,
            uv_set: 1,
            texel: (0..n as u32).map(|i| (i * 7) % 64).collect(),
        }
    } else {
        CacheLayout::Vertex { vertices: n as u32 }
    };
    Cache {
        scene_path: "scenes/cornell box ü.obj".into(),
        scene_hash: 0xfedc_ba98_7654_3210,
        shift: [1e6 + 1.0 / 3.0, 0.1 + 0.2, -2.5e-300],
        params: serde_json::json!({"l_max": 0.1 + 0.2, "rho": "exp", "tau": 1.0 / 3.0, "samples": 256, "seed": u64::MAX}),
        layout,
        positions: (0..n)
            .map(|i| [i as f32 / 3.0, -(i as f32).sqrt(), 1e-30 * i as f32])
            .collect(),
        normals: (0..n)
            .map(|i| [(i as f32).sin(), (i as f32).cos(), 0.0])
            .collect(),
        tris: (0..n as u32)
            .map(|i| if i % 5 == 0 { u32::MAX } else { i * 3 })
            .collect(),
        w: (0..n).map(|i| (i as f32 * 0.618).fract()).collect(),
        stderr: (0..n).map(|i| 1.0 / (i as f32 + 1.0)).collect(),
        samples: (0..n as u32).map(|i| 64 << (i % 4)).collect(),
        keys: (0..n as u64)
            .map(|i| i.wrapping_mul(0x9e37_79b9_7f4a_7c15))
            .collect(),
        rays: (0..n as u64).map(|i| u64::MAX - i).collect(),
        tri_hash: (0..5u64).map(|i| i << 60 | i).collect(),
        tri_corners: (0..5)
            .map(|i| std::array::from_fn(|k| i as f32 + k as f32 / 9.0))
            .collect(),
        objects: vec![cache::ObjectRecord {
            name: "box ü".into(),
            triangles: 5,
            hash: "00000000deadbeef".into(),
        }],
        bent: Vec::new(),
        albedo: Vec::new(),
    }
}

#[test]
fn cache_round_trips_exactly() {
    let dir = tmp();
    for lightmap in [false, true] {
        let c = sample_cache(lightmap);
        let path = dir.path().join("bake.cache");
        cache::write(&path, &c).unwrap();
        let back = cache::read(&path).unwrap();
        assert_eq!(back, c);
        assert_eq!(back.shift.map(f64::to_bits), c.shift.map(f64::to_bits));
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(
            bytes,
            cache::encode(&c).unwrap(),
            "the file is encode's bytes"
        );
        assert_eq!(&bytes[..8], &cache::MAGIC);
        assert_eq!(
            u32::from_le_bytes(bytes[8..12].try_into().unwrap()),
            cache::VERSION
        );
    }
    // Empty bakes are legal.
    let mut c = sample_cache(false);
    c.layout = CacheLayout::Vertex { vertices: 0 };
    for v in [&mut c.tris, &mut c.samples] {
        v.clear();
    }
    c.positions.clear();
    c.normals.clear();
    c.w.clear();
    c.stderr.clear();
    c.keys.clear();
    c.rays.clear();
    c.tri_hash.clear();
    c.tri_corners.clear();
    let path = dir.path().join("empty.cache");
    cache::write(&path, &c).unwrap();
    assert_eq!(cache::read(&path).unwrap(), c);
}

fn expect_parse_error(path: &Path, needle: &str) {
    match cache::read(path) {
        Err(e @ Error::Parse { .. }) => {
            let s = e.to_string();
            assert!(
                s.contains(&path.display().to_string()),
                "error names the file: {s}"
            );
            assert!(s.contains(needle), "expected '{needle}' in: {s}");
        }
        other => panic!("expected a parse error containing '{needle}', got {other:?}"),
    }
}

/// Re-seal `bytes` with a valid checksum (to test the checks behind it).
fn reseal(bytes: &mut [u8]) {
    let n = bytes.len();
    let sum = fnv1a(&bytes[..n - 8]);
    bytes[n - 8..].copy_from_slice(&sum.to_le_bytes());
}

#[test]
fn cache_corruption_is_a_clear_error() {
    let dir = tmp();
    let good_path = dir.path().join("good.cache");
    cache::write(&good_path, &sample_cache(true)).unwrap();
    let good = std::fs::read(&good_path).unwrap();
    let path = dir.path().join("bad.cache");
    let hlen = u32::from_le_bytes(good[12..16].try_into().unwrap()) as usize;

    // Truncated anywhere: at the end, in the arrays, in the header, inside the prefix, empty.
    for cut in [
        good.len() - 1,
        good.len() - 9,
        good.len() / 2,
        16 + hlen / 2,
        10,
        0,
    ] {
        std::fs::write(&path, &good[..cut]).unwrap();
        expect_parse_error(&path, "truncated");
    }
    // A flipped byte in the arrays, and in the header's scene path.
    for at in [good.len() - 20, 16 + hlen / 2, 17] {
        let mut b = good.clone();
        b[at] ^= 0x40;
        std::fs::write(&path, &b).unwrap();
        match cache::read(&path) {
            Err(Error::Parse { .. }) => {}
            other => panic!("flip at {at}: {other:?}"),
        }
    }
    let mut b = good.clone();
    b[good.len() - 20] ^= 1;
    std::fs::write(&path, &b).unwrap();
    expect_parse_error(&path, "checksum mismatch");
    // Wrong magic.
    let mut b = good.clone();
    b[1] = b'X';
    std::fs::write(&path, &b).unwrap();
    expect_parse_error(&path, "wrong magic");
    std::fs::write(&path, b"# a text file, not a cache\n").unwrap();
    expect_parse_error(&path, "wrong magic");
    // A newer version (checksum re-sealed, so only the version is wrong).
    let mut b = good.clone();
    b[8..12].copy_from_slice(&(cache::VERSION + 1).to_le_bytes());
    reseal(&mut b);
    std::fs::write(&path, &b).unwrap();
    expect_parse_error(&path, &format!("version {}", cache::VERSION + 1));
    // An older version: its samples were keyed by patch index, so it is refused clearly.
    let mut b = good.clone();
    b[8..12].copy_from_slice(&1u32.to_le_bytes());
    reseal(&mut b);
    std::fs::write(&path, &b).unwrap();
    expect_parse_error(&path, "predates patch keys");
    // A header length beyond the file.
    let mut b = good.clone();
    b[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
    std::fs::write(&path, &b).unwrap();
    expect_parse_error(&path, "header length");
}

#[test]
fn cache_inconsistent_lengths_are_errors_without_allocating() {
    let dir = tmp();
    let path = dir.path().join("bad.cache");
    // Hand-built files with a valid checksum whose header lies about the contents.
    let build = |header: serde_json::Value, payload: &[u8]| {
        let json = serde_json::to_vec(&header).unwrap();
        let mut b = Vec::new();
        b.extend_from_slice(&cache::MAGIC);
        b.extend_from_slice(&cache::VERSION.to_le_bytes());
        b.extend_from_slice(&(json.len() as u32).to_le_bytes());
        b.extend_from_slice(&json);
        b.resize(b.len().next_multiple_of(8), 0);
        b.extend_from_slice(payload);
        b.extend_from_slice(&[0; 8]);
        reseal(&mut b);
        b
    };
    let header = |patches: u64, layout: serde_json::Value, lightmap: bool| {
        let mut arrays = vec![
            "positions:f32x3",
            "normals:f32x3",
            "tris:u32",
            "w:f32",
            "stderr:f32",
            "samples:u32",
        ];
        if lightmap {
            arrays.push("texel:u32");
        }
        arrays.extend(["keys:u64", "rays:u64", "tri_hash:u64", "tri_corners:f32x9"]);
        serde_json::json!({
            "scene_path": "s.obj", "scene_hash": "00000000000000ff", "shift": [0.0, 0.0, 0.0],
            "params": {}, "layout": layout, "patches": patches, "triangles": 0, "objects": [],
            "arrays": arrays,
        })
    };
    // A huge patch count: rejected by the size check, nothing allocated from it.
    let b = build(
        header(
            u64::MAX / 2,
            serde_json::json!({"kind": "vertex", "vertices": 1}),
            false,
        ),
        &[0; 56],
    );
    std::fs::write(&path, &b).unwrap();
    expect_parse_error(&path, "describes");
    // Two patches of payload but the vertex layout claims 3 vertices.
    let b = build(
        header(
            2,
            serde_json::json!({"kind": "vertex", "vertices": 3}),
            false,
        ),
        &[0; 112],
    );
    std::fs::write(&path, &b).unwrap();
    expect_parse_error(&path, "inconsistent");
    // A texel outside the lightmap.
    let mut payload = vec![0u8; 60];
    payload[40..44].copy_from_slice(&16u32.to_le_bytes());
    let lm = serde_json::json!({"kind": "lightmap", "width": 4, "height": 4, "uv_set": 0});
    let b = build(header(1, lm.clone(), true), &payload);
    std::fs::write(&path, &b).unwrap();
    expect_parse_error(&path, "outside the 4x4 lightmap");
    // The same file with texel 15 is fine: the builder above is faithful to the format.
    payload[40..44].copy_from_slice(&15u32.to_le_bytes());
    std::fs::write(&path, build(header(1, lm, true), &payload)).unwrap();
    let c = cache::read(&path).unwrap();
    assert_eq!(c.scene_hash, 0xff);
    assert_eq!(
        c.layout,
        CacheLayout::Lightmap {
            width: 4,
            height: 4,
            uv_set: 0,
            texel: vec![15]
        }
    );
    // An unknown layout kind.
    let b = build(header(0, serde_json::json!({"kind": "voxels"}), false), &[]);
    std::fs::write(&path, &b).unwrap();
    expect_parse_error(&path, "bad cache header");

    // The writer refuses inconsistent input rather than writing a file it could not read.
    let mut c = sample_cache(false);
    c.stderr.pop();
    let e = cache::write(&path, &c).unwrap_err();
    assert!(matches!(e, Error::InvalidArgument(_)), "{e}");
}

/// A cube [-1, 1]³ with its own four vertices per face (so each vertex's normal is its face's)
/// and outward, counter-clockwise faces.
fn cube_obj() -> String {
    let mut s = String::new();
    let mut f = String::new();
    let mut k = 1;
    for axis in 0..3 {
        for sign in [1.0f64, -1.0] {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            // Corners in (u, v), counter-clockwise seen from outside on the + side.
            let quad = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)];
            for &(a, b) in &quad {
                let mut p = [0.0; 3];
                p[axis] = sign;
                p[u] = a;
                p[v] = b * sign;
                s += &format!("v {} {} {}\n", p[0], p[1], p[2]);
            }
            f += &format!("f {} {} {}\nf {} {} {}\n", k, k + 1, k + 2, k, k + 2, k + 3);
            k += 4;
        }
    }
    s + &f
}

/// `render.png` (320 × 240) of a per-vertex bake of `text` saved as `name`, with an L_max so
/// small that every vertex is open (w = 1): its pixels show the key light alone.
fn preview_of_open_scene(name: &str, text: &str) -> (::png::OutputInfo, Vec<u8>) {
    let dir = tmp();
    let scene = dir.path().join(name);
    std::fs::write(&scene, text).unwrap();
    let out = dir.path().join("out");
    let o = crate::bake::bake(
        &[&scene],
        &out,
        &[
            "--per-vertex",
            "--lmax",
            "0.001",
            "--samples",
            "16",
            "--preview-size",
            "320x240",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (info, px, _) = decode_png(&out.join("render.png"));
    (info, px)
}

/// The preview's key light direction, recomputed: normalize(0.4 right + up + 0.6 toward the
/// camera) of the camera that looks along −(0.55, 0.5, 1).
fn preview_key() -> DVec3 {
    let view = DVec3::new(0.55, 0.5, 1.0).normalize();
    let right = (-view).cross(DVec3::Y).normalize();
    let up = right.cross(-view);
    (right * 0.4 + up + view * 0.6).normalize()
}

#[test]
fn render_png_tells_faces_of_equal_w_apart_by_a_soft_key_light() {
    // Every face of a lone cube is open (w = 1 within a tiny L_max), so shaded by w alone the
    // three visible faces were one flat white. With the key light each shows as its own grey,
    // 255·(0.6 + 0.4·max(0, n·key)) with key = normalize(0.4 right + up + 0.6 toward camera)
    // of the preview camera (which looks along −(0.55, 0.5, 1)): recomputed here.
    let (info, px) = preview_of_open_scene("cube.obj", &cube_obj());
    assert_eq!((info.width, info.height), (320, 240));
    let key = preview_key();
    let n = (info.width * info.height) as f64;
    for face in [glam::DVec3::X, glam::DVec3::Y, glam::DVec3::Z] {
        let code = (255.0 * (0.6 + 0.4 * face.dot(key).max(0.0))).round() as i32;
        let share = px
            .chunks(3)
            .filter(|c| c.iter().all(|&v| (i32::from(v) - code).abs() <= 2))
            .count() as f64
            / n;
        assert!(
            share > 0.03,
            "face {face}: grey {code} covers only {share:.4} of the image"
        );
    }
    // And the codes differ between faces (the shapes read).
    let codes: Vec<i32> = [glam::DVec3::X, glam::DVec3::Y, glam::DVec3::Z]
        .map(|f| (255.0 * (0.6 + 0.4 * f.dot(key).max(0.0))).round() as i32)
        .to_vec();
    assert!(
        codes.windows(2).all(|w| (w[0] - w[1]).abs() > 8),
        "{codes:?}"
    );
}

/// `cube_obj` moved by `dx` along x, as object `name`, its faces reversed when `inward`;
/// `skip` leaves out that many of its last triangles (an open box).
fn cube_part(name: &str, dx: f64, inward: bool, skip: usize, base: usize) -> (String, String) {
    let cube = cube_obj();
    let mut v = String::new();
    let mut f = format!("o {name}\n");
    for line in cube.lines().filter(|l| l.starts_with("v ")) {
        let t: Vec<&str> = line.split_whitespace().collect();
        let x: f64 = t[1].parse().unwrap();
        v += &format!("v {} {} {}\n", x + dx, t[2], t[3]);
    }
    let faces: Vec<&str> = cube.lines().filter(|l| l.starts_with("f ")).collect();
    for line in &faces[..faces.len() - skip] {
        let mut idx: Vec<usize> = line[2..]
            .split_whitespace()
            .map(|i| i.parse::<usize>().unwrap() + base)
            .collect();
        if inward {
            idx.reverse();
        }
        f += &format!("f {} {} {}\n", idx[0], idx[1], idx[2]);
    }
    (v, f)
}

#[test]
fn closed_parts_wound_inside_out_are_named_when_the_file_gives_no_normals() {
    // An outward cube, an inward one, an inward box with one face missing (open: its inside
    // is not known), and a two-sided square (closed, no volume): only the inward cube is
    // inside out.
    let mut verts = String::new();
    let mut faces = String::new();
    for (k, (name, inward, skip)) in [
        ("outward", false, 0),
        ("inward", true, 0),
        ("open_box", true, 2),
    ]
    .into_iter()
    .enumerate()
    {
        let (v, f) = cube_part(name, 3.0 * k as f64, inward, skip, 24 * k);
        verts += &v;
        faces += &f;
    }
    verts += "v 10 0 0\nv 11 0 0\nv 11 1 0\nv 10 1 0\n";
    faces += "o sheet\nf 73 74 75\nf 73 75 76\nf 73 75 74\nf 73 76 75\n";
    let dir = tmp();
    let bake = |scene: &Path| -> serde_json::Value {
        let out = dir.path().join("out");
        let _ = std::fs::remove_dir_all(&out);
        let o = crate::bake::bake(
            &[scene],
            &out,
            &["--per-vertex", "--samples", "4", "--outputs", "csv"],
        );
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let report = crate::bake::report(&out);
        let said = String::from_utf8_lossy(&o.stderr).contains("inside out");
        assert_eq!(said, report["inside_out_parts"] != 0, "{report}");
        report
    };
    let scene = dir.path().join("parts.obj");
    std::fs::write(&scene, format!("{verts}{faces}")).unwrap();
    let r = bake(&scene);
    assert_eq!(r["inside_out_parts"], 1, "{r}");
    let warning = r["warnings"][0].as_str().unwrap();
    assert!(
        warning.contains("1 closed part (12 triangles, the first in `inward`)"),
        "{warning}"
    );
    // With normals in the file the winding says nothing: no warning.
    let with_normals = dir.path().join("normals.obj");
    let vn = "vn 0 0 1\n";
    let faces_n: String = faces
        .lines()
        .map(|l| match l.strip_prefix("f ") {
            Some(idx) => {
                let c: Vec<String> = idx.split_whitespace().map(|i| format!("{i}//1")).collect();
                format!("f {}\n", c.join(" "))
            }
            None => format!("{l}\n"),
        })
        .collect();
    std::fs::write(&with_normals, format!("{verts}{vn}{faces_n}")).unwrap();
    let r = bake(&with_normals);
    assert_eq!(r["inside_out_parts"], 0, "{r}");
    // A real scene nobody here made: the shared chair's two mirrored legs.
    let r = bake(&crate::common::scene_path(
        "table-and-chair/chair/chair.obj",
    ));
    assert_eq!(r["inside_out_parts"], 2, "{r}");
    assert!(
        r["warnings"][0].as_str().unwrap().contains("168 triangles"),
        "{r}"
    );
}

/// Where a world point lands in `render.png` (pixels, x right and y down), from the preview
/// camera's rules recomputed here: it looks along −(0.55, 0.5, 1) at the bounds' centre, 40°
/// vertically, from the nearest distance that keeps all eight corners in the frame (with 4 %
/// to spare).
fn preview_pixel(lo: DVec3, hi: DVec3, size: (f64, f64), p: DVec3) -> (f64, f64) {
    let view = DVec3::new(0.55, 0.5, 1.0).normalize();
    let fwd = -view;
    let right = fwd.cross(DVec3::Y).normalize();
    let up = right.cross(fwd);
    let (aspect, tan) = (size.0 / size.1, 20f64.to_radians().tan());
    let centre = (lo + hi) * 0.5;
    let mut dist = 0f64;
    for k in 0..8 {
        let c = DVec3::new(
            if k & 1 == 0 { lo.x } else { hi.x },
            if k & 2 == 0 { lo.y } else { hi.y },
            if k & 4 == 0 { lo.z } else { hi.z },
        ) - centre;
        let need = (c.dot(right).abs() / (tan * aspect)).max(c.dot(up).abs() / tan);
        dist = dist.max(c.dot(view) + need * 1.04);
    }
    let d = p - (centre + view * dist);
    let (sx, sy) = (
        d.dot(right) / d.dot(fwd) / (tan * aspect),
        d.dot(up) / d.dot(fwd) / tan,
    );
    ((sx + 1.0) * 0.5 * size.0, (1.0 - sy) * 0.5 * size.1)
}

#[test]
fn render_png_shows_a_slit_thinner_than_a_pixel_as_an_unbroken_line_and_smooths_edges() {
    // A floor [-1, 1]² in two boards with a slit between them that the preview shows 0.4 px
    // wide, the backdrop seen through it. One ray per pixel centre catches it only in the
    // columns where a centre falls inside it (a dotted line, as the bundled table's two boards
    // showed); with sub-samples at the edges every column along the slit shows it darker.
    let size = (320.0, 240.0);
    let (lo, hi) = (DVec3::new(-1.0, 0.0, -1.0), DVec3::new(1.0, 0.0, 1.0));
    let at = |p: DVec3| preview_pixel(lo, hi, size, p);
    let per_z = (at(DVec3::new(0.0, 0.0, 1e-3)).1 - at(DVec3::ZERO).1).abs() / 1e-3;
    let gap = 0.4 / per_z;
    let mut obj = String::new();
    for (z0, z1) in [(-1.0, -gap / 2.0), (gap / 2.0, 1.0)] {
        for (x, z) in [(-1.0, z1), (1.0, z1), (1.0, z0), (-1.0, z0)] {
            obj += &format!("v {x} 0 {z}\n");
        }
    }
    obj += "f 1 2 3\nf 1 3 4\nf 5 6 7\nf 5 7 8\n";
    let (info, px) = preview_of_open_scene("boards.obj", &obj);
    let red = |x: i64, y: i64| i32::from(px[3 * (y as usize * info.width as usize + x as usize)]);
    // Open everywhere (w = 1) and flat: one grey, from the key light (as the test above).
    let key = preview_key();
    let floor = (255.0 * (0.6 + 0.4 * DVec3::Y.dot(key).max(0.0))).round() as i32;
    let (backdrop, centre) = (20, at(DVec3::new(0.0, 0.0, 0.5)));
    assert!((red(centre.0 as i64, centre.1 as i64) - floor).abs() <= 1);
    // Along the middle of the slit, every column shows it within two rows of its line.
    let (a, b) = (
        at(DVec3::new(-0.6, 0.0, 0.0)),
        at(DVec3::new(0.6, 0.0, 0.0)),
    );
    let mut columns = 0;
    for x in a.0.ceil() as i64..=b.0.floor() as i64 {
        let y = a.1 + (b.1 - a.1) * (x as f64 - a.0) / (b.0 - a.0);
        let darkest = (y.round() as i64 - 2..=y.round() as i64 + 2)
            .map(|y| red(x, y))
            .min()
            .unwrap();
        assert!(
            darkest <= floor - 15,
            "column {x}: the slit does not show (darkest {darkest}, floor {floor})"
        );
        // Partly covered, not a hole: a 0.4 px slit cannot make a pixel backdrop-dark.
        assert!(darkest > backdrop + 20, "column {x}: {darkest}");
        columns += 1;
    }
    assert!(columns > 100, "{columns} columns");
    // The floor's outline is anti-aliased: pixels between backdrop and floor.
    let between = px
        .chunks(3)
        .filter(|c| (backdrop + 15..floor - 15).contains(&i32::from(c[0])))
        .count();
    assert!(
        between > 400,
        "{between} edge pixels between backdrop and floor"
    );
}
// ---------------------------------------------------------------- golden bytes

/// The probe CSV (a contract) byte for byte: header, shortest round-trip floats, rgb columns
/// only with lights.
#[test]
fn probe_csv_is_golden() {
    use obscurance::model::Estimate;
    let est = [
        Estimate {
            w: 0.5,
            stderr: 0.125,
            samples: 64,
        },
        Estimate {
            w: 1.0,
            stderr: 0.0,
            samples: 0,
        },
    ];
    assert_eq!(
        obscurance::output::probe::csv(&est, None),
        "index,w,w_stderr,samples\n0,0.5,0.125,64\n1,1,0,0\n"
    );
    let rgb = [[0.25f32, 0.5, 1.0], [2.0, 0.0, 0.1]];
    assert_eq!(
        obscurance::output::probe::csv(&est, Some(&rgb)),
        "index,w,w_stderr,samples,r,g,b\n0,0.5,0.125,64,0.25,0.5,1\n1,1,0,0,2,0,0.1\n"
    );
}

/// vertices.csv and vertices.ply of a fixed L-shaped mesh far from the origin, pinned by their
/// FNV-1a 64 hashes: any change to either format's bytes shows here.
#[test]
fn vertex_files_are_golden() {
    let dir = tmp();
    let mesh = l_mesh(DVec3::new(1e6, -2e6, 1e6), true);
    let (normals, w, rgb) = vertex_results(&mesh);
    let mut got = Vec::new();
    for lit in [false, true] {
        let rgb = lit.then_some(rgb.as_slice());
        let csv = dir.path().join("v.csv");
        vertices::write_csv(&csv, &mesh, &normals, &w, rgb).unwrap();
        let ply = dir.path().join("v.ply");
        vertices::write_ply(&ply, &mesh, &normals, &w, rgb).unwrap();
        got.push(format!("{:016x}", fnv1a(&std::fs::read(&csv).unwrap())));
        got.push(format!("{:016x}", fnv1a(&std::fs::read(&ply).unwrap())));
    }
    let want = [
        "37406cd76e28e617",
        "10ef618db12624e8",
        "e067cc524984d44e",
        "8a3ac3914a62301a",
    ];
    assert_eq!(got, want, "csv, ply, lit csv, lit ply");
}
