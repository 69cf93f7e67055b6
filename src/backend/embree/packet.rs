//! Ray packets of 4, 8 and 16 lanes: filling lanes from our [`Ray`]s, reading hits back, and
//! the aligned storage Embree requires.
//!
//! Embree reads the valid mask and the packet with aligned SIMD loads (16, 32, 64 bytes for
//! 4, 8, 16 lanes). bindgen's `*const c_int` for the mask says nothing about alignment and an
//! unaligned mask segfaulted in our trial, so both travel in [`Aligned`](sys::Aligned) (64 bytes, enough for
//! every width). Lanes past the end of a batch are switched off in the mask (0), never filled
//! with made-up rays.

use super::compat::{self, INVALID_ID, RAY_MASK};
use super::sys::{self, Aligned, ValidMask};
use crate::backend::{Hit, Ray};
use glam::Vec3;

/// Embree accepts hits with `tnear ≤ t ≤ tfar` (both ends closed); the [`Backend`] contract
/// is `0 < t < t_max` (both open). The nearest normal f32 inside each end makes them the same
/// set: `tnear` is the smallest normal positive value (not a subnormal, which a DAZ mode would
/// read as 0), `tfar` the largest value below `t_max`.
///
/// [`Backend`]: crate::backend::Backend
pub(super) const T_NEAR: f32 = f32::MIN_POSITIVE;

/// `tfar` for the open interval ending at `t_max` (see [`T_NEAR`]).
#[inline(always)]
pub(super) fn t_far(t_max: f32) -> f32 {
    if t_max > 0.0 && t_max.is_finite() {
        f32::from_bits(t_max.to_bits() - 1)
    } else {
        t_max
    }
}

/// The mask for a packet whose first `active` lanes hold rays.
#[inline]
pub(super) fn mask(active: usize) -> ValidMask {
    let mut m = Aligned([0; 16]);
    for v in &mut m.0[..active.min(16)] {
        *v = -1;
    }
    m
}

/// One packet width: its Embree structs, how lanes are filled and read, and its calls.
pub(super) trait Packet {
    const WIDTH: usize;
    type RayHit: Default;
    type Ray: Default;

    /// Fill lane `lane` of a closest-hit packet: the open interval `(0, t_max)` ([`T_NEAR`], [`t_far`]), no hit yet.
    fn set_rayhit(p: &mut Self::RayHit, lane: usize, ray: &Ray, t_max: f32) {
        Self::set_origin_rayhit(p, lane, ray.origin);
        Self::set_dir_rayhit(p, lane, ray.dir, t_max);
    }
    /// The part of [`Packet::set_rayhit`] that stays when only the direction changes.
    fn set_origin_rayhit(p: &mut Self::RayHit, lane: usize, origin: Vec3);
    /// The rest of [`Packet::set_rayhit`]: direction, segment end, no hit yet.
    fn set_dir_rayhit(p: &mut Self::RayHit, lane: usize, dir: Vec3, t_max: f32);
    /// The hit of lane `lane` after the query. `t` is Embree's, in units of `ray.dir`.
    fn hit(p: &Self::RayHit, lane: usize) -> Option<Hit>;
    /// Fill lane `lane` of an occlusion packet.
    fn set_ray(p: &mut Self::Ray, lane: usize, ray: &Ray, t_max: f32) {
        Self::set_origin_ray(p, lane, ray.origin);
        Self::set_dir_ray(p, lane, ray.dir, t_max);
    }
    /// The part of [`Packet::set_ray`] that stays when only the direction changes.
    fn set_origin_ray(p: &mut Self::Ray, lane: usize, origin: Vec3);
    /// The rest of [`Packet::set_ray`].
    fn set_dir_ray(p: &mut Self::Ray, lane: usize, dir: Vec3, t_max: f32);
    /// Whether lane `lane` was found occluded (Embree sets its `tfar` to −∞).
    fn is_occluded(p: &Self::Ray, lane: usize) -> bool;

    /// # Safety
    /// `scene` must be a live, committed scene handle whose buffers are alive.
    unsafe fn intersect(valid: &ValidMask, scene: sys::RTCScene, p: &mut Aligned<Self::RayHit>);
    /// # Safety
    /// `scene` must be a live, committed scene handle whose buffers are alive.
    unsafe fn occluded(valid: &ValidMask, scene: sys::RTCScene, p: &mut Aligned<Self::Ray>);
}

/// Whether Embree takes the ray at all: its `ray.valid()` (an assertion in Debian's build,
/// undefined otherwise) wants origin and direction within ±`FLT_LARGE` and no NaN bound. A
/// ray it would refuse hits nothing, as in the BVH (a non-finite ray finds no hit there).
#[inline(always)]
pub(super) fn accepts(ray: &Ray, t_max: f32) -> bool {
    in_range(ray.origin) && in_range(ray.dir) && t_max >= T_NEAR
}

/// One vector of [`accepts`]: finite and within ±`FLT_LARGE`.
#[inline(always)]
pub(super) fn in_range(v: Vec3) -> bool {
    // `cmple`, not `max_element`: a NaN lane must compare false (`f32::max` skips NaN).
    v.abs().cmple(Vec3::splat(super::EMBREE_COORD_LIMIT)).all()
}

/// What a lane Embree would refuse is filled with instead (and masked off).
pub(super) const INERT: Ray = Ray {
    origin: glam::Vec3::ZERO,
    dir: glam::Vec3::X,
};

/// Fill the fields of one lane of an SoA `RTCRayN` that no query writes: the origin,
/// `tnear`, time, mask, id and flags. Rays from one origin set them once per call.
macro_rules! fill_origin {
    ($r:expr, $lane:expr, $origin:expr) => {{
        let (r, l, o) = (&mut $r, $lane, $origin);
        r.org_x[l] = o.x;
        r.org_y[l] = o.y;
        r.org_z[l] = o.z;
        r.tnear[l] = T_NEAR;
        r.time[l] = 0.0;
        r.mask[l] = RAY_MASK;
        r.id[l] = l as u32;
        r.flags[l] = 0;
    }};
}

/// Fill the rest of one lane: the direction and `tfar` (which a query overwrites).
macro_rules! fill_dir {
    ($r:expr, $lane:expr, $dir:expr, $t_max:expr) => {{
        let (r, l, d) = (&mut $r, $lane, $dir);
        r.dir_x[l] = d.x;
        r.dir_y[l] = d.y;
        r.dir_z[l] = d.z;
        r.tfar[l] = t_far($t_max);
    }};
}

macro_rules! packet {
    ($name:ident, $width:expr, $rayhit:ty, $ray:ty, $intersect:path, $occluded:path) => {
        pub(super) struct $name;

        impl Packet for $name {
            const WIDTH: usize = $width;
            type RayHit = $rayhit;
            type Ray = $ray;

            #[inline(always)]
            fn set_origin_rayhit(p: &mut $rayhit, lane: usize, origin: Vec3) {
                fill_origin!(p.ray, lane, origin);
            }

            #[inline(always)]
            fn set_dir_rayhit(p: &mut $rayhit, lane: usize, dir: Vec3, t_max: f32) {
                fill_dir!(p.ray, lane, dir, t_max);
                p.hit.geomID[lane] = INVALID_ID;
                for level in p.hit.instID.iter_mut() {
                    level[lane] = INVALID_ID;
                }
            }

            #[inline(always)]
            fn hit(p: &$rayhit, lane: usize) -> Option<Hit> {
                (p.hit.geomID[lane] != INVALID_ID).then(|| Hit {
                    t: p.ray.tfar[lane],
                    prim: p.hit.primID[lane],
                })
            }

            #[inline(always)]
            fn set_origin_ray(p: &mut $ray, lane: usize, origin: Vec3) {
                fill_origin!(*p, lane, origin);
            }

            #[inline(always)]
            fn set_dir_ray(p: &mut $ray, lane: usize, dir: Vec3, t_max: f32) {
                fill_dir!(*p, lane, dir, t_max);
            }

            #[inline(always)]
            fn is_occluded(p: &$ray, lane: usize) -> bool {
                p.tfar[lane] == f32::NEG_INFINITY
            }

            #[inline(always)]
            unsafe fn intersect(valid: &ValidMask, scene: sys::RTCScene, p: &mut Aligned<$rayhit>) {
                // SAFETY: forwarded from the caller's contract.
                unsafe { $intersect(valid, scene, p) }
            }

            #[inline(always)]
            unsafe fn occluded(valid: &ValidMask, scene: sys::RTCScene, p: &mut Aligned<$ray>) {
                // SAFETY: forwarded from the caller's contract.
                unsafe { $occluded(valid, scene, p) }
            }
        }

        const _: () = assert!(<$name as Packet>::WIDTH <= 16);
    };
}

packet!(
    P4,
    4,
    sys::RTCRayHit4,
    sys::RTCRay4,
    compat::intersect4,
    compat::occluded4
);
packet!(
    P8,
    8,
    sys::RTCRayHit8,
    sys::RTCRay8,
    compat::intersect8,
    compat::occluded8
);
packet!(
    P16,
    16,
    sys::RTCRayHit16,
    sys::RTCRay16,
    compat::intersect16,
    compat::occluded16
);

/// A single ray/hit for `rtcIntersect1`.
#[inline(always)]
pub(super) fn rayhit1(ray: &Ray, t_max: f32) -> sys::RTCRayHit {
    sys::RTCRayHit {
        ray: ray1(ray, t_max),
        hit: sys::RTCHit {
            geomID: INVALID_ID,
            instID: [INVALID_ID; sys::RTC_MAX_INSTANCE_LEVEL_COUNT as usize],
            ..Default::default()
        },
    }
}

/// A single ray for `rtcOccluded1`.
#[inline(always)]
pub(super) fn ray1(ray: &Ray, t_max: f32) -> sys::RTCRay {
    sys::RTCRay {
        org_x: ray.origin.x,
        org_y: ray.origin.y,
        org_z: ray.origin.z,
        tnear: T_NEAR,
        dir_x: ray.dir.x,
        dir_y: ray.dir.y,
        dir_z: ray.dir.z,
        time: 0.0,
        tfar: t_far(t_max),
        mask: RAY_MASK,
        id: 0,
        flags: 0,
    }
}

/// A ray no query hits and Embree still accepts: finite, with an empty segment
/// (`tnear > tfar`), which Embree treats as inactive. Its answer is never read: callers
/// report "no hit" for the ray it stands in for.
#[inline(always)]
pub(super) fn inert1() -> sys::RTCRay {
    let mut r = ray1(&INERT, 1.0);
    r.tnear = 1.0;
    r.tfar = 0.5;
    r
}
