//! The backend contract, held by every backend of this build at every packet width
//! (`backend::REGISTRY`, each entry's `variants`): the interval `0 < t < t_max` is open at both
//! ends, `t` is in units of the ray's direction (which need not be unit length), and a batch
//! answers exactly what single rays answer. `t` is checked exactly for our BVH and to within
//! Embree's rounding for Embree ([`t_ulps`]).
//!
//! Each backend also answers as a two-level scene (`backend::instanced::build`): the squares as
//! receivers, and as occluder instances on top of them (identity) and far to the side.
//!
//! The scene is two axis-aligned squares at z = ±2, symmetric about the origin so the mesh's
//! re-centring shift is zero and every hit distance is exact in f32.

use glam::{DVec3, Vec3};
use obscurance::backend::instanced;
use obscurance::backend::{Backend, Hit, REGISTRY, Ray};
use obscurance::scene::{Mesh, Placed};
use std::sync::Arc;

fn two_squares() -> Mesh {
    let mut v = Vec::new();
    let mut t = Vec::new();
    for z in [-2.0, 2.0] {
        let b = v.len() as u32;
        v.extend([
            DVec3::new(-1.0, -1.0, z),
            DVec3::new(1.0, -1.0, z),
            DVec3::new(1.0, 1.0, z),
            DVec3::new(-1.0, 1.0, z),
        ]);
        t.extend([[b, b + 1, b + 2], [b, b + 2, b + 3]]);
    }
    let m = Mesh::from_triangles(v, t).expect("two squares");
    assert_eq!(m.shift, DVec3::ZERO, "the test relies on a zero shift");
    m
}

/// Every backend variant of this build, labelled.
fn variants(mesh: &Mesh) -> Vec<(String, Box<dyn Backend>)> {
    let mut all = Vec::new();
    for e in REGISTRY.iter().filter(|e| e.available) {
        all.extend((e.variants)(mesh).unwrap_or_else(|err| panic!("{}: {err}", e.name)));
    }
    let copy = Arc::new(mesh.clone());
    let occluders = [
        Placed {
            mesh: copy.clone(),
            transform: glam::DMat4::IDENTITY,
        },
        Placed {
            mesh: copy,
            transform: glam::DMat4::from_translation(DVec3::new(100.0, 0.0, 0.0)),
        },
    ];
    for e in REGISTRY.iter().filter(|e| e.available) {
        let two = instanced::build(e.kind, mesh, &occluders)
            .unwrap_or_else(|err| panic!("{} instanced: {err}", e.name));
        all.push((format!("{} instanced", e.name), two));
    }
    assert!(!all.is_empty());
    all
}

/// A ray from (0.25, 0.3, z0) along +z with direction length `len`.
fn up(z0: f32, len: f32) -> Ray {
    Ray {
        origin: Vec3::new(0.25, 0.3, z0),
        dir: Vec3::new(0.0, 0.0, len),
    }
}

fn next_up(x: f32) -> f32 {
    f32::from_bits(x.to_bits() + 1)
}

/// `x` moved by `ulps` units in the last place (both signs; `x` > 0).
fn ulps_from(x: f32, ulps: i32) -> f32 {
    f32::from_bits((x.to_bits() as i32 + ulps) as u32)
}

/// How far a backend's `t` may lie from the exact distance, in ulps. Our BVH's watertight test
/// is exact on these axis-aligned squares. Embree computes `t` with an approximate reciprocal
/// (on CPUs without AVX-512, `rcp` and one Newton step): a hit exactly 2 units away came back
/// as 1.9999999 on a Zen 3 EPYC, so there the ends of the interval hold only beyond its
/// rounding.
fn t_ulps(name: &str) -> i32 {
    if name.starts_with("embree") { 4 } else { 0 }
}

/// `t` within `ulps` of `want`.
fn near(t: Option<f32>, want: f32, ulps: i32) -> bool {
    t.is_some_and(|t| (t.to_bits() as i32 - want.to_bits() as i32).abs() <= ulps)
}

#[test]
fn interval_is_open_at_both_ends_on_every_backend() {
    let mesh = two_squares();
    for (name, b) in variants(&mesh) {
        let u = t_ulps(&name);
        // The square at z = 2 is 2 units away: t = 2 exactly. A t_max at the hit (or, for a
        // backend whose t is rounded, below the hit by its rounding) reports nothing.
        let r = up(0.0, 1.0);
        let below = ulps_from(2.0, -u);
        assert_eq!(
            b.closest(&r, below),
            None,
            "{name}: hit at t = t_max reported"
        );
        assert!(!b.occluded(&r, below), "{name}: occluded at t = t_max");
        let above = ulps_from(next_up(2.0), u);
        let h = b.closest(&r, above);
        assert!(
            near(h.map(|h| h.t), 2.0, u),
            "{name}: hit just inside t_max: {h:?}"
        );
        assert!(b.occluded(&r, above), "{name}");
        // A ray starting on the square at z = 2 (t = 0) does not hit it; it sees nothing
        // above.
        let on = up(2.0, 1.0);
        assert_eq!(b.closest(&on, 100.0), None, "{name}: hit at t = 0 reported");
        assert!(!b.occluded(&on, 100.0), "{name}: occluded at t = 0");
        // Behind the origin (t < 0): the square at z = -2 is not hit by a ray going up.
        let r = up(-1.0, 1.0);
        let h = b.closest(&r, 100.0).map(|h| h.t);
        assert!(near(h, 3.0, u), "{name}: {h:?}");
    }
}

#[test]
fn t_is_in_units_of_the_direction_on_every_backend() {
    let mesh = two_squares();
    for (name, b) in variants(&mesh) {
        let u = t_ulps(&name);
        for (len, want) in [(0.5f32, 4.0f32), (2.0, 1.0), (0.25, 8.0), (4.0, 0.5)] {
            let r = up(0.0, len);
            let h = b.closest(&r, 100.0).map(|h| h.t);
            assert!(near(h, want, u), "{name}: |dir| = {len}: {h:?}");
            // The interval is in the same units: t_max = want is just too short.
            let below = ulps_from(want, -u);
            assert_eq!(
                b.closest(&r, below),
                None,
                "{name}: |dir| = {len}, t_max = t"
            );
            assert!(!b.occluded(&r, below), "{name}: |dir| = {len}");
            assert!(
                b.occluded(&r, ulps_from(next_up(want), u)),
                "{name}: |dir| = {len}"
            );
        }
    }
}

/// Rays in every direction from points between the squares, some just reaching, some not.
fn mixed_rays(n: usize) -> Vec<Ray> {
    (0..n)
        .map(|i| {
            let a = i as f32 * 2.399_963; // golden angle: spread directions
            let z = 1.0 - 2.0 * ((i as f32 + 0.5) / n as f32);
            let s = (1.0 - z * z).sqrt();
            let len = [1.0, 0.5, 3.0][i % 3];
            Ray {
                origin: Vec3::new(0.1 * (i % 7) as f32 - 0.3, 0.05 * (i % 5) as f32, 0.0),
                dir: Vec3::new(s * a.cos(), s * a.sin(), z) * len,
            }
        })
        .collect()
}

#[test]
fn batch_equals_single_at_every_packet_width() {
    let mesh = two_squares();
    // 67 rays: full packets of every width plus a ragged tail.
    let rays = mixed_rays(67);
    for (name, b) in variants(&mesh) {
        for t_max in [1.5f32, 2.5, f32::INFINITY] {
            let single: Vec<Option<Hit>> = rays.iter().map(|r| b.closest(r, t_max)).collect();
            let mut batch = vec![None; rays.len()];
            b.closest_batch(&rays, t_max, &mut batch);
            assert_eq!(batch, single, "{name}, t_max {t_max}: closest");
            let single_occ: Vec<bool> = rays.iter().map(|r| b.occluded(r, t_max)).collect();
            let mut occ = vec![false; rays.len()];
            b.occluded_batch(&rays, t_max, &mut occ);
            assert_eq!(occ, single_occ, "{name}, t_max {t_max}: occluded");
            let implied: Vec<bool> = single.iter().map(|h| h.is_some()).collect();
            assert_eq!(occ, implied, "{name}, t_max {t_max}: occluded vs closest");
            let hits = implied.iter().filter(|&&h| h).count();
            assert!(
                hits > 0 && hits < rays.len(),
                "{name}: {hits} hits, a weak test"
            );
        }
    }
}
