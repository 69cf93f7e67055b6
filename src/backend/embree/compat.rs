//! The one place that knows Embree 3 and Embree 4 differ. Everything else in the wrapper calls
//! these functions and never writes `#[cfg(embree4)]`.
//!
//! - Embree 3 queries take an `RTCIntersectContext`, initialised by the header's inline
//!   `rtcInitIntersectContext` (which bindgen cannot bind, so it is re-done here), and its
//!   packet calls are `rtcIntersect16(valid, scene, context, rayhit)`.
//! - Embree 4 dropped that context for an optional trailing `RTCIntersectArguments*` /
//!   `RTCOccludedArguments*`: `rtcIntersect16(valid, scene, rayhit, args)`. Passing null means
//!   "defaults" (the library then initialises its own arguments and ray-query context).
//! - A geometry's default mask is `0xFFFF_FFFF` in Embree 3 but `0x1` in Embree 4: rays carry
//!   [`RAY_MASK`] = all ones, which passes both.

use super::sys::{self, Aligned, ValidMask};

/// `RTC_INVALID_GEOMETRY_ID` (`(unsigned)-1`, a cast bindgen does not translate).
pub(super) const INVALID_ID: u32 = u32::MAX;

/// Ray mask that every geometry mask matches, in Embree 3 and 4 alike.
pub(super) const RAY_MASK: u32 = u32::MAX;

/// Whether the library has the stream calls (`rtcIntersect1M`, `rtcOccluded1M`): Embree 3
/// does, Embree 4 dropped them. Where it is false, [`intersect1m`] and [`occluded1m`] loop
/// over single rays (correct, never chosen for speed).
pub(super) const HAS_STREAMS: bool = cfg!(not(embree4));

/// What `rtcInitIntersectContext` does: no flags (incoherent), no filter, empty instance
/// stack. Taking every other field from the zeroed default also covers the fields that only
/// exist in some configurations (`instStackSize`, `minWidthDistanceFactor`).
#[cfg(not(embree4))]
#[inline(always)]
fn context() -> sys::RTCIntersectContext {
    sys::RTCIntersectContext {
        instID: [INVALID_ID; sys::RTC_MAX_INSTANCE_LEVEL_COUNT as usize],
        ..Default::default()
    }
}

/// [`context`] with `RTC_INTERSECT_CONTEXT_FLAG_COHERENT` if `coherent` (else the incoherent
/// default): the flag only changes how Embree 3 schedules a stream.
#[cfg(not(embree4))]
#[inline(always)]
fn stream_context(coherent: bool) -> sys::RTCIntersectContext {
    let mut ctx = context();
    ctx.flags = if coherent {
        sys::RTC_INTERSECT_CONTEXT_FLAG_COHERENT
    } else {
        sys::RTC_INTERSECT_CONTEXT_FLAG_INCOHERENT
    };
    ctx
}

/// `rtcIntersect1M` over `rh` (a stream of AoS ray/hits); single rays on Embree 4.
///
/// # Safety
/// `scene` must be a live, committed scene handle whose buffers are alive.
#[inline(always)]
pub(super) unsafe fn intersect1m(scene: sys::RTCScene, rh: &mut [sys::RTCRayHit], coherent: bool) {
    #[cfg(not(embree4))]
    {
        let mut ctx = stream_context(coherent);
        // SAFETY: the caller guarantees `scene`; `rh` is a valid, exclusive array of
        // `rh.len()` ray/hits (16-byte aligned, as bindgen took from the header) at their
        // own size as stride.
        unsafe {
            sys::rtcIntersect1M(
                scene,
                &mut ctx,
                rh.as_mut_ptr(),
                rh.len() as u32,
                std::mem::size_of::<sys::RTCRayHit>(),
            )
        }
    }
    #[cfg(embree4)]
    {
        let _ = coherent;
        for r in rh {
            // SAFETY: forwarded from the caller's contract.
            unsafe { intersect1(scene, r) }
        }
    }
}

/// `rtcOccluded1M` over `rays` (a stream of AoS rays); single rays on Embree 4. Sets `tfar`
/// to −∞ for each ray that is occluded.
///
/// # Safety
/// `scene` must be a live, committed scene handle whose buffers are alive.
#[inline(always)]
pub(super) unsafe fn occluded1m(scene: sys::RTCScene, rays: &mut [sys::RTCRay], coherent: bool) {
    #[cfg(not(embree4))]
    {
        let mut ctx = stream_context(coherent);
        // SAFETY: as for `intersect1m`, with rays instead of ray/hits.
        unsafe {
            sys::rtcOccluded1M(
                scene,
                &mut ctx,
                rays.as_mut_ptr(),
                rays.len() as u32,
                std::mem::size_of::<sys::RTCRay>(),
            )
        }
    }
    #[cfg(embree4)]
    {
        let _ = coherent;
        for r in rays {
            // SAFETY: forwarded from the caller's contract.
            unsafe { occluded1(scene, r) }
        }
    }
}

/// `rtcIntersect1` over one ray/hit.
///
/// # Safety
/// `scene` must be a live, committed scene handle whose buffers are alive.
#[inline(always)]
pub(super) unsafe fn intersect1(scene: sys::RTCScene, rh: &mut sys::RTCRayHit) {
    #[cfg(not(embree4))]
    {
        let mut ctx = context();
        // SAFETY: the caller guarantees `scene`; `ctx` and `rh` are valid, exclusive, and
        // `RTCRayHit` carries the 16-byte alignment bindgen took from the header.
        unsafe { sys::rtcIntersect1(scene, &mut ctx, rh) }
    }
    #[cfg(embree4)]
    {
        // SAFETY: as above; a null `args` asks for the default arguments.
        unsafe { sys::rtcIntersect1(scene, rh, std::ptr::null_mut()) }
    }
}

/// `rtcOccluded1` over one ray; sets `tfar` to −∞ when something is hit.
///
/// # Safety
/// `scene` must be a live, committed scene handle whose buffers are alive.
#[inline(always)]
pub(super) unsafe fn occluded1(scene: sys::RTCScene, ray: &mut sys::RTCRay) {
    #[cfg(not(embree4))]
    {
        let mut ctx = context();
        // SAFETY: the caller guarantees `scene`; `ctx` and `ray` are valid and exclusive.
        unsafe { sys::rtcOccluded1(scene, &mut ctx, ray) }
    }
    #[cfg(embree4)]
    {
        // SAFETY: as above; a null `args` asks for the default arguments.
        unsafe { sys::rtcOccluded1(scene, ray, std::ptr::null_mut()) }
    }
}

/// The packet calls of one width. `valid` and the packet are `Aligned` (64 bytes), which
/// satisfies every width's alignment rule (16, 32, 64 bytes).
macro_rules! packet_calls {
    ($intersect:ident, $occluded:ident, $sys_intersect:ident, $sys_occluded:ident, $rayhit:ty, $ray:ty) => {
        /// # Safety
        /// `scene` must be a live, committed scene handle whose buffers are alive.
        #[inline(always)]
        pub(super) unsafe fn $intersect(
            valid: &ValidMask,
            scene: sys::RTCScene,
            rh: &mut Aligned<$rayhit>,
        ) {
            #[cfg(not(embree4))]
            {
                let mut ctx = context();
                // SAFETY: the caller guarantees `scene`; the mask and packet are valid,
                // 64-byte aligned, and the mask holds at least as many lanes as the packet.
                unsafe { sys::$sys_intersect(valid.0.as_ptr(), scene, &mut ctx, &mut rh.0) }
            }
            #[cfg(embree4)]
            {
                // SAFETY: as above; a null `args` asks for the default arguments.
                unsafe {
                    sys::$sys_intersect(valid.0.as_ptr(), scene, &mut rh.0, std::ptr::null_mut())
                }
            }
        }

        /// # Safety
        /// `scene` must be a live, committed scene handle whose buffers are alive.
        #[inline(always)]
        pub(super) unsafe fn $occluded(
            valid: &ValidMask,
            scene: sys::RTCScene,
            ray: &mut Aligned<$ray>,
        ) {
            #[cfg(not(embree4))]
            {
                let mut ctx = context();
                // SAFETY: as for the intersect call of this width.
                unsafe { sys::$sys_occluded(valid.0.as_ptr(), scene, &mut ctx, &mut ray.0) }
            }
            #[cfg(embree4)]
            {
                // SAFETY: as above; a null `args` asks for the default arguments.
                unsafe {
                    sys::$sys_occluded(valid.0.as_ptr(), scene, &mut ray.0, std::ptr::null_mut())
                }
            }
        }
    };
}

packet_calls!(
    intersect4,
    occluded4,
    rtcIntersect4,
    rtcOccluded4,
    sys::RTCRayHit4,
    sys::RTCRay4
);
packet_calls!(
    intersect8,
    occluded8,
    rtcIntersect8,
    rtcOccluded8,
    sys::RTCRayHit8,
    sys::RTCRay8
);
packet_calls!(
    intersect16,
    occluded16,
    rtcIntersect16,
    rtcOccluded16,
    sys::RTCRayHit16,
    sys::RTCRay16
);
