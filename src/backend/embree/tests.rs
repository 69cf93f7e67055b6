//! Unit tests of the wrapper layers that the public API cannot reach: Embree's own errors come
//! back as `Error::Embree` with its message, never as a crash; masks, widths and units.

use super::device::Device;
use super::packet::{self, P4, P8, P16};
use super::scene::{Geometry, SceneBuilder};
use super::*;
use glam::{DVec3, Vec3};
use std::sync::Arc;

fn embree_message(r: Result<impl Sized, Error>) -> String {
    match r {
        Err(Error::Embree(m)) => m,
        Err(e) => panic!("expected an Embree error, got {e}"),
        Ok(_) => panic!("expected an Embree error, got Ok"),
    }
}

#[test]
fn unknown_device_property_is_an_error_with_embrees_message() {
    let d = Device::new(None).unwrap();
    let msg = embree_message(d.property(12345));
    assert!(
        msg.contains("rtcGetDeviceProperty") && msg.contains("invalid argument"),
        "{msg}"
    );
    assert!(msg.contains("unknown readable property"), "{msg}");
    // The error was consumed: the device keeps working.
    assert!(d.property(sys::RTC_DEVICE_PROPERTY_VERSION_MAJOR).unwrap() >= 3);
}

#[test]
fn invalid_vertex_buffer_slot_is_an_error() {
    let d = Device::new(None).unwrap();
    let mut g = Geometry::triangles(&d).unwrap();
    let pos: Arc<[[f32; 3]]> = vec![[0.0; 3]; 4].into();
    // A geometry without motion blur has one time step, so vertex slot 1 does not exist.
    let msg = embree_message(g.share_vertices(&d, 1, pos, 3));
    assert!(
        msg.contains("rtcSetSharedGeometryBuffer") && msg.contains("invalid"),
        "{msg}"
    );
}

#[test]
fn unpadded_or_out_of_range_buffers_are_refused_before_embree_sees_them() {
    let d = Device::new(None).unwrap();
    let mut g = Geometry::triangles(&d).unwrap();
    let unpadded: Arc<[[f32; 3]]> = vec![[0.0; 3]; 3].into();
    assert!(embree_message(g.share_vertices(&d, 0, unpadded, 3)).contains("padding"));
    let padded: Arc<[[f32; 3]]> = vec![[0.0; 3]; 4].into();
    g.share_vertices(&d, 0, padded, 3).unwrap();
    let bad: Arc<[[u32; 3]]> = vec![[0, 1, 3]].into();
    assert!(embree_message(g.share_indices(&d, bad)).contains("refers to a vertex"));
}

#[test]
fn geometry_from_another_device_is_refused() {
    let a = Device::new(None).unwrap();
    let b = Device::new(None).unwrap();
    let mut g = Geometry::triangles(&a).unwrap();
    let pos: Arc<[[f32; 3]]> =
        vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0; 3]].into();
    g.share_vertices(&a, 0, pos, 3).unwrap();
    g.share_indices(&a, vec![[0, 1, 2]].into()).unwrap();
    let mut builder = SceneBuilder::new(b, BuildQuality::Medium, true).unwrap();
    assert!(embree_message(builder.attach(g)).contains("another device"));
    drop(a); // the geometry's handle kept device `a` alive until here
    assert!(
        builder
            .device()
            .property(sys::RTC_DEVICE_PROPERTY_VERSION)
            .is_ok()
    );
}

#[test]
fn bad_device_config_is_an_error_not_a_crash() {
    // Embree either rejects an unknown option or ignores it; both are fine, a crash is not.
    match Device::new(Some("no_such_option=7,threads=banana")) {
        Ok(_) => eprintln!("embree ignored the unknown config"),
        Err(Error::Embree(m)) => {
            eprintln!("{m}");
            assert!(m.contains("rtcNewDevice"), "{m}")
        }
        Err(e) => panic!("unexpected error kind: {e}"),
    }
    assert!(matches!(
        Device::new(Some("a\0b")),
        Err(Error::InvalidArgument(_))
    ));
}

#[test]
fn mask_switches_off_the_lanes_past_the_batch() {
    let m = packet::mask(3);
    assert_eq!(&m.0[..5], &[-1, -1, -1, 0, 0]);
    assert!(packet::mask(16).0.iter().all(|&v| v == -1));
    assert!(packet::mask(0).0.iter().all(|&v| v == 0));
    assert_eq!(&m as *const _ as usize % 64, 0);
}

#[test]
fn auto_width_needs_both_cpu_and_library() {
    let all = [(4, true), (8, true), (16, true)];
    assert_eq!(auto_width(16, &all), 16);
    assert_eq!(auto_width(8, &all), 8);
    assert_eq!(auto_width(4, &all), 4);
    assert_eq!(auto_width(16, &[(4, true), (8, true), (16, false)]), 8);
    assert_eq!(auto_width(16, &[(4, false), (8, false), (16, false)]), 1);
    assert_eq!(auto_width(1, &all), 1);
}

/// One unit triangle in the plane z = 0.
fn triangle() -> Mesh {
    Mesh::from_triangles(
        vec![
            DVec3::new(-1.0, -1.0, 0.0),
            DVec3::new(2.0, -1.0, 0.0),
            DVec3::new(-1.0, 2.0, 0.0),
        ],
        vec![[0, 1, 2]],
    )
    .unwrap()
}

#[test]
fn t_is_in_units_of_dir_at_every_width_and_t_max_caps() {
    let mesh = triangle();
    for width in WIDTHS {
        let opts = EmbreeOptions {
            packet_width: Some(width),
            ..EmbreeOptions::default()
        };
        let b = EmbreeBackend::with_options(&mesh, &opts).unwrap();
        assert_eq!(b.packet_width(), width);
        // 37 rays: lengths that fill no width exactly. dir has length 2, origin 3 above.
        let rays: Vec<Ray> = (0..37)
            .map(|i| Ray {
                origin: Vec3::new(0.01 * i as f32 - 0.5, -0.2, 3.0 + 0.25 * (i % 3) as f32),
                dir: Vec3::new(0.0, 0.0, -2.0),
            })
            .collect();
        for t_max in [10.0f32, 1.6] {
            let mut out = vec![None; rays.len()];
            b.closest_batch(&rays, t_max, &mut out);
            let mut occ = vec![false; rays.len()];
            b.occluded_batch(&rays, t_max, &mut occ);
            for (i, (r, (h, o))) in rays.iter().zip(out.iter().zip(&occ)).enumerate() {
                let want = r.origin.z / 2.0;
                if want < t_max {
                    let h = h.unwrap_or_else(|| panic!("width {width} ray {i}: miss"));
                    assert!(
                        (h.t - want).abs() < 1e-6 && h.prim == 0,
                        "width {width} ray {i}: {h:?}"
                    );
                    assert!(*o);
                } else {
                    assert!(h.is_none() && !*o, "width {width} ray {i}: hit past t_max");
                }
                assert_eq!(*h, b.closest(r, t_max));
                assert_eq!(*o, b.occluded(r, t_max));
            }
        }
    }
}

#[test]
fn packet_widths_are_what_their_types_say() {
    assert_eq!(<P4 as packet::Packet>::WIDTH, 4);
    assert_eq!(<P8 as packet::Packet>::WIDTH, 8);
    assert_eq!(<P16 as packet::Packet>::WIDTH, 16);
}

#[test]
fn version_is_dotted_and_describe_names_the_width() {
    let v = version().unwrap();
    assert_eq!(v.split('.').count(), 3, "{v}");
    let b = EmbreeBackend::new(&triangle()).unwrap();
    let d = b.describe();
    assert!(d.starts_with(&format!("embree {v} (")), "{d}");
}

#[test]
fn invalid_packet_width_is_refused() {
    for w in [0, 2, 3, 32] {
        let opts = EmbreeOptions {
            packet_width: Some(w),
            ..EmbreeOptions::default()
        };
        assert!(matches!(
            EmbreeBackend::with_options(&triangle(), &opts),
            Err(Error::InvalidArgument(_))
        ));
    }
}

#[test]
fn streams_answer_as_single_rays_do_and_refused_rays_miss() {
    let mesh = triangle();
    for robust in [true, false] {
        for coherent in [false, true] {
            let opts = EmbreeOptions {
                api: Api::Stream,
                robust,
                coherent,
                ..EmbreeOptions::default()
            };
            let b = EmbreeBackend::with_options(&mesh, &opts).unwrap();
            assert_eq!(
                b.batch_api(true),
                if HAS_STREAMS { "stream" } else { "packet" }
            );
            // 150 rays: more than two streams of 64, the last one short; every 7th ray is one
            // Embree refuses (a NaN or huge origin), which must read back as a miss.
            let rays: Vec<Ray> = (0..150)
                .map(|i| {
                    let origin = match i % 7 {
                        3 => Vec3::new(f32::NAN, 0.0, 3.0),
                        5 => Vec3::new(0.0, 0.0, 3e19),
                        _ => Vec3::new(0.013 * i as f32 - 0.9, -0.2, 3.0),
                    };
                    Ray {
                        origin,
                        dir: Vec3::new(0.0, 0.0, -2.0),
                    }
                })
                .collect();
            let mut out = vec![None; rays.len()];
            b.closest_batch(&rays, 10.0, &mut out);
            let mut occ = vec![false; rays.len()];
            b.occluded_batch(&rays, 10.0, &mut occ);
            let hits = out.iter().filter(|h| h.is_some()).count();
            assert!(hits > 50, "{hits} hits");
            for (i, r) in rays.iter().enumerate() {
                assert_eq!(out[i], b.closest(r, 10.0), "ray {i}");
                assert_eq!(occ[i], b.occluded(r, 10.0), "ray {i}");
                if i % 7 == 3 || i % 7 == 5 {
                    assert!(out[i].is_none() && !occ[i], "refused ray {i} hit");
                }
            }
        }
    }
}

#[test]
fn auto_streams_occlusion_only_without_robust() {
    let auto = |robust| {
        let opts = EmbreeOptions {
            robust,
            ..EmbreeOptions::default()
        };
        let b = EmbreeBackend::with_options(&triangle(), &opts).unwrap();
        (b.batch_api(false), b.batch_api(true))
    };
    assert_eq!(auto(true), ("packet", "packet"));
    let fast = if HAS_STREAMS { "stream" } else { "packet" };
    assert_eq!(auto(false), ("packet", fast));
}

/// The shared-origin calls (`closest_from`, `distances_from`, `occluded_from`: the bake's),
/// which fill lanes straight from the directions, answer each direction as single rays do,
/// at its index, in every call shape: each packet width, streams, robust or not; lengths
/// around the widths; a reversed order; refused directions (NaN, huge) and refused origins
/// (NaN, beyond ±FLT_LARGE), which miss.
#[test]
fn shared_origin_calls_answer_each_direction_as_single_rays_do() {
    let mesh = triangle();
    let mut shapes: Vec<EmbreeOptions> = WIDTHS
        .iter()
        .map(|&w| EmbreeOptions {
            packet_width: Some(w),
            ..EmbreeOptions::default()
        })
        .collect();
    for robust in [true, false] {
        shapes.push(EmbreeOptions {
            api: Api::Stream,
            robust,
            ..EmbreeOptions::default()
        });
    }
    for opts in &shapes {
        let b = EmbreeBackend::with_options(&mesh, opts).unwrap();
        for (k, &len) in [1usize, 3, 4, 15, 16, 17, 63, 64, 65, 150]
            .iter()
            .enumerate()
        {
            let origin = match k {
                8 => Vec3::new(f32::NAN, 0.0, 3.0),
                9 => Vec3::new(0.0, 0.0, 3e19),
                // Inside the triangle's corner (the mesh is re-centred on its box).
                _ => Vec3::new(0.02 * k as f32 - 0.5, -0.5, 3.0),
            };
            let dirs: Vec<Vec3> = (0..len)
                .map(|i| match i % 11 {
                    4 => Vec3::new(f32::NAN, 0.0, -1.0),
                    7 => Vec3::new(0.0, 2e19, -1.0),
                    _ => Vec3::new(0.02 * (i % 13) as f32 - 0.1, 0.01 * (i % 5) as f32, -1.0),
                })
                .collect();
            let order: Vec<u16> = (0..len as u16).rev().collect();
            let (mut h, mut t, mut o) = (vec![None; len], vec![0.0f32; len], vec![false; len]);
            b.closest_from(origin, &dirs, &order, 10.0, &mut h);
            b.distances_from(origin, &dirs, &order, 10.0, &mut t);
            b.occluded_from(origin, &dirs, &order, 10.0, &mut o);
            let what = format!("{} len {len}", b.describe());
            let mut hits = 0;
            for (i, &dir) in dirs.iter().enumerate() {
                let ray = Ray { origin, dir };
                assert_eq!(h[i], b.closest(&ray, 10.0), "{what} dir {i}");
                let want_t = b.closest(&ray, 10.0).map_or(f32::INFINITY, |h| h.t);
                assert_eq!(t[i].to_bits(), want_t.to_bits(), "{what} dir {i}");
                assert_eq!(o[i], b.occluded(&ray, 10.0), "{what} dir {i}");
                hits += usize::from(h[i].is_some());
                if k >= 8 || i % 11 == 4 || i % 11 == 7 {
                    assert!(h[i].is_none() && !o[i], "{what}: refused ray {i} hit");
                }
            }
            if k < 8 {
                assert!(hits * 2 > len, "{what}: {hits} hits");
            }
        }
    }
}
