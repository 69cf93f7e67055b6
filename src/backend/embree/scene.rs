//! Scenes and triangle geometry, as RAII types with a type-state: a [`SceneBuilder`] takes
//! geometries and is consumed by [`SceneBuilder::commit`], which returns the only type that
//! can be queried, [`CommittedScene`].
//!
//! Triangle geometry *shares* the mesh's buffers (`rtcSetSharedGeometryBuffer`), so the `Arc`s
//! travel with the geometry into the scene and are dropped only after the scene is released.

use super::BuildQuality;
use super::compat;
use super::device::Device;
use super::packet::{self, Packet};
use super::sys;
use super::sys::Aligned;
use crate::backend::{Hit, Ray};
use crate::error::Error;
use glam::Vec3;
use std::sync::Arc;

/// A buffer Embree reads from but does not own.
enum Shared {
    Positions(#[allow(dead_code)] Arc<[[f32; 3]]>),
    Indices(#[allow(dead_code)] Arc<[[u32; 3]]>),
}

/// An owned triangle geometry that is not attached yet. Released on drop (after attaching,
/// the scene holds its own reference).
pub(super) struct Geometry {
    raw: sys::RTCGeometry,
    /// The device it was made on (kept alive by this handle); attaching to another device's
    /// scene is refused.
    device: Device,
    shared: Vec<Shared>,
    vertex_count: Option<usize>,
    has_indices: bool,
}

impl Geometry {
    /// `rtcNewGeometry(device, RTC_GEOMETRY_TYPE_TRIANGLE)`.
    pub(super) fn triangles(device: &Device) -> Result<Geometry, Error> {
        device.clear();
        // SAFETY: the device is live.
        let raw = unsafe { sys::rtcNewGeometry(device.raw(), sys::RTC_GEOMETRY_TYPE_TRIANGLE) };
        device.check("rtcNewGeometry")?;
        if raw.is_null() {
            return Err(Error::Embree("rtcNewGeometry returned no geometry".into()));
        }
        Ok(Geometry {
            raw,
            device: device.clone(),
            shared: Vec::new(),
            vertex_count: None,
            has_indices: false,
        })
    }

    /// Share `positions` as vertex buffer `slot`, using its first `count` vertices. Embree reads
    /// 16 bytes at the last float3, so `positions` must hold at least one vertex more than
    /// `count` (the mesh's padded storage does).
    pub(super) fn share_vertices(
        &mut self,
        device: &Device,
        slot: u32,
        positions: Arc<[[f32; 3]]>,
        count: usize,
    ) -> Result<(), Error> {
        if count == 0 || positions.len() < count + 1 {
            return Err(Error::Embree(format!(
                "vertex buffer of {} float3 cannot share {count} vertices (one padding vertex needed)",
                positions.len()
            )));
        }
        device.clear();
        // SAFETY: `positions` holds `count + 1` float3 of 12 bytes, so `count` items at stride
        // 12 plus Embree's 4-byte over-read stay inside it; the Arc is kept in `self.shared`
        // and then in the scene, so the memory outlives every read. The data is never written.
        unsafe {
            sys::rtcSetSharedGeometryBuffer(
                self.raw,
                sys::RTC_BUFFER_TYPE_VERTEX,
                slot,
                sys::RTC_FORMAT_FLOAT3,
                positions.as_ptr().cast(),
                0,
                12,
                count,
            )
        };
        device.check("rtcSetSharedGeometryBuffer (vertices)")?;
        self.shared.push(Shared::Positions(positions));
        self.vertex_count = Some(count);
        Ok(())
    }

    /// Share `indices` as the index buffer. Every index must refer to a shared vertex: Embree
    /// does not check, and would read out of bounds.
    pub(super) fn share_indices(
        &mut self,
        device: &Device,
        indices: Arc<[[u32; 3]]>,
    ) -> Result<(), Error> {
        let Some(nv) = self.vertex_count else {
            return Err(Error::Embree(
                "index buffer set before the vertex buffer".into(),
            ));
        };
        if let Some((t, _)) = indices
            .iter()
            .enumerate()
            .find(|(_, tri)| tri.iter().any(|&i| i as usize >= nv))
        {
            return Err(Error::Embree(format!(
                "triangle {t} refers to a vertex past the {nv} shared"
            )));
        }
        device.clear();
        // SAFETY: `indices` holds `len` UINT3 of 12 bytes; all indices are < the shared vertex
        // count (checked above); the Arc is kept alive as for the vertices.
        unsafe {
            sys::rtcSetSharedGeometryBuffer(
                self.raw,
                sys::RTC_BUFFER_TYPE_INDEX,
                0,
                sys::RTC_FORMAT_UINT3,
                indices.as_ptr().cast(),
                0,
                12,
                indices.len(),
            )
        };
        device.check("rtcSetSharedGeometryBuffer (indices)")?;
        self.shared.push(Shared::Indices(indices));
        self.has_indices = true;
        Ok(())
    }

    /// `rtcCommitGeometry`.
    fn commit(&mut self, device: &Device) -> Result<(), Error> {
        if self.vertex_count.is_none() || !self.has_indices {
            return Err(Error::Embree(
                "triangle geometry needs a vertex and an index buffer".into(),
            ));
        }
        device.clear();
        // SAFETY: the geometry is live and its buffers are alive (held in `self.shared`).
        unsafe { sys::rtcCommitGeometry(self.raw) };
        device.check("rtcCommitGeometry")
    }
}

impl Drop for Geometry {
    fn drop(&mut self) {
        // SAFETY: we own one reference to `raw`; a scene it was attached to holds its own.
        unsafe { sys::rtcReleaseGeometry(self.raw) };
    }
}

/// A scene handle with what must outlive it: the scene is released in `Drop::drop`, before any
/// field (the buffers, the device handle) is dropped.
struct Scene {
    raw: sys::RTCScene,
    shared: Vec<Shared>,
    device: Device,
}

impl Drop for Scene {
    fn drop(&mut self) {
        // SAFETY: we own the only reference to `raw`; releasing it releases the attached
        // geometries, so Embree reads none of `shared` after this.
        unsafe { sys::rtcReleaseScene(self.raw) };
    }
}

/// A scene that takes geometries. Cannot be queried.
pub(super) struct SceneBuilder {
    scene: Scene,
}

impl SceneBuilder {
    /// `rtcNewScene` with the build quality and, if `robust`, `RTC_SCENE_FLAG_ROBUST`.
    pub(super) fn new(
        device: Device,
        quality: BuildQuality,
        robust: bool,
    ) -> Result<SceneBuilder, Error> {
        device.clear();
        // SAFETY: the device is live.
        let raw = unsafe { sys::rtcNewScene(device.raw()) };
        device.check("rtcNewScene")?;
        if raw.is_null() {
            return Err(Error::Embree("rtcNewScene returned no scene".into()));
        }
        let scene = Scene {
            raw,
            shared: Vec::new(),
            device,
        };
        let q = match quality {
            BuildQuality::Low => sys::RTC_BUILD_QUALITY_LOW,
            BuildQuality::Medium => sys::RTC_BUILD_QUALITY_MEDIUM,
            BuildQuality::High => sys::RTC_BUILD_QUALITY_HIGH,
        };
        // SAFETY: the scene is live and not yet shared with any other thread.
        unsafe { sys::rtcSetSceneBuildQuality(raw, q) };
        scene.device.check("rtcSetSceneBuildQuality")?;
        let flags = if robust {
            sys::RTC_SCENE_FLAG_ROBUST
        } else {
            sys::RTC_SCENE_FLAG_NONE
        };
        // SAFETY: as above.
        unsafe { sys::rtcSetSceneFlags(raw, flags) };
        scene.device.check("rtcSetSceneFlags")?;
        Ok(SceneBuilder { scene })
    }

    #[cfg(test)]
    pub(super) fn device(&self) -> &Device {
        &self.scene.device
    }

    /// Commit `geometry` and attach it; returns its geometry id. The scene keeps the shared
    /// buffers alive from here on.
    pub(super) fn attach(&mut self, mut geometry: Geometry) -> Result<u32, Error> {
        let device = &self.scene.device;
        if !geometry.device.same(device) {
            return Err(Error::Embree("geometry belongs to another device".into()));
        }
        geometry.commit(device)?;
        // From here the scene may reference the buffers: it keeps them, even if attaching fails.
        self.scene.shared.append(&mut geometry.shared);
        device.clear();
        // SAFETY: scene and geometry are live and of the same device.
        let id = unsafe { sys::rtcAttachGeometry(self.scene.raw, geometry.raw) };
        device.check("rtcAttachGeometry")?;
        Ok(id)
        // `geometry` drops here, releasing our reference; the scene holds its own.
    }

    /// `rtcCommitScene`: builds the BVH. Only the result can be queried.
    pub(super) fn commit(self) -> Result<CommittedScene, Error> {
        let scene = self.scene;
        scene.device.clear();
        // SAFETY: the scene is live, every attached geometry is committed and its buffers are
        // held in `scene.shared`.
        unsafe { sys::rtcCommitScene(scene.raw) };
        scene.device.check("rtcCommitScene")?;
        Ok(CommittedScene { scene })
    }
}

/// A committed, immutable scene: the only type that answers ray queries.
pub(super) struct CommittedScene {
    scene: Scene,
}

// SAFETY (Send, Sync): Embree documents ray queries (rtcIntersect*/rtcOccluded*) on a committed
// scene as thread-safe, and this type offers nothing else through `&self`: no method modifies
// the scene, its geometries or its device after commit. The shared buffers are `Arc<[..]>` of
// plain numbers that nobody writes. The device is touched again only by `Drop`, which needs
// ownership, and its error sink is a Mutex written from any thread anyway. Embree objects are
// not bound to the thread that created them, so moving the whole value to another thread is
// fine too.
unsafe impl Send for CommittedScene {}
unsafe impl Sync for CommittedScene {}

impl CommittedScene {
    /// The scene handle, for instancing it in another scene of the same device
    /// (`instance.rs`); the caller keeps `self` alive as long as that scene.
    pub(super) fn raw(&self) -> sys::RTCScene {
        self.scene.raw
    }

    /// The closest hit with `0 ≤ t ≤ t_max` (Embree's segment is closed; `t` in units of dir).
    #[inline]
    pub(super) fn intersect1(&self, ray: &Ray, t_max: f32) -> Option<Hit> {
        if !packet::accepts(ray, t_max) {
            return None;
        }
        let mut rh = packet::rayhit1(ray, t_max);
        // SAFETY: the scene is committed and alive as long as `self`; its buffers too.
        unsafe { compat::intersect1(self.scene.raw, &mut rh) };
        (rh.hit.geomID != compat::INVALID_ID).then_some(Hit {
            t: rh.ray.tfar,
            prim: rh.hit.primID,
        })
    }

    #[inline]
    pub(super) fn occluded1(&self, ray: &Ray, t_max: f32) -> bool {
        if !packet::accepts(ray, t_max) {
            return false;
        }
        let mut r = packet::ray1(ray, t_max);
        // SAFETY: as for `intersect1`.
        unsafe { compat::occluded1(self.scene.raw, &mut r) };
        r.tfar == f32::NEG_INFINITY
    }

    /// Closest hits for `rays` in packets of `P::WIDTH`; the last packet masks its empty
    /// lanes. `put(slot, hit)` takes each answer ([`Rays::slot`]).
    pub(super) fn intersect_packets<P: Packet>(
        &self,
        rays: Rays,
        t_max: f32,
        mut put: impl FnMut(usize, Option<Hit>),
    ) {
        let mut p = Aligned(P::RayHit::default());
        if !rays.prepare(
            t_max,
            |lane, o| P::set_origin_rayhit(&mut p.0, lane, o),
            P::WIDTH,
        ) {
            // No ray can hit (and a NaN bound is one Embree refuses even in masked lanes).
            return (0..rays.len()).for_each(|i| put(rays.slot(i), None));
        }
        for start in (0..rays.len()).step_by(P::WIDTH) {
            let m = P::WIDTH.min(rays.len() - start);
            let valid = rays.fill(start, m, t_max, &mut p.0, P::set_rayhit, P::set_dir_rayhit);
            // SAFETY: as for `intersect1`; mask and packet are 64-byte aligned.
            unsafe { P::intersect(&valid, self.scene.raw, &mut p) };
            for lane in 0..m {
                put(rays.slot(start + lane), P::hit(&p.0, lane));
            }
        }
    }

    /// Occlusion for `rays` in packets of `P::WIDTH` (see [`Self::intersect_packets`]).
    pub(super) fn occluded_packets<P: Packet>(
        &self,
        rays: Rays,
        t_max: f32,
        mut put: impl FnMut(usize, bool),
    ) {
        let mut p = Aligned(P::Ray::default());
        if !rays.prepare(
            t_max,
            |lane, o| P::set_origin_ray(&mut p.0, lane, o),
            P::WIDTH,
        ) {
            return (0..rays.len()).for_each(|i| put(rays.slot(i), false));
        }
        for start in (0..rays.len()).step_by(P::WIDTH) {
            let m = P::WIDTH.min(rays.len() - start);
            let valid = rays.fill(start, m, t_max, &mut p.0, P::set_ray, P::set_dir_ray);
            // SAFETY: as for `intersect1`; mask and packet are 64-byte aligned.
            unsafe { P::occluded(&valid, self.scene.raw, &mut p) };
            for lane in 0..m {
                put(rays.slot(start + lane), P::is_occluded(&p.0, lane));
            }
        }
    }

    /// Closest hits for `rays` through the stream call, [`STREAM`] rays per call. A ray
    /// Embree would refuse is sent as an inert ray with an empty segment and reads back as
    /// no hit.
    pub(super) fn intersect_stream(
        &self,
        rays: Rays,
        t_max: f32,
        mut put: impl FnMut(usize, Option<Hit>),
        coherent: bool,
    ) {
        if !(t_max >= packet::T_NEAR) {
            return (0..rays.len()).for_each(|i| put(rays.slot(i), None));
        }
        let mut buf = [sys::RTCRayHit::default(); STREAM];
        let mut ok = [false; STREAM];
        for start in (0..rays.len()).step_by(STREAM) {
            let m = STREAM.min(rays.len() - start);
            for (i, (rh, ok)) in buf[..m].iter_mut().zip(&mut ok).enumerate() {
                let ray = rays.ray(start + i);
                *ok = packet::accepts(&ray, t_max);
                *rh = packet::rayhit1(&ray, t_max);
                if !*ok {
                    rh.ray = packet::inert1();
                }
            }
            // SAFETY: as for `intersect1`; `buf` is an exclusive array of ray/hits.
            unsafe { compat::intersect1m(self.scene.raw, &mut buf[..m], coherent) };
            for (i, (rh, &ok)) in buf[..m].iter().zip(&ok).enumerate() {
                let hit = (ok && rh.hit.geomID != compat::INVALID_ID).then_some(Hit {
                    t: rh.ray.tfar,
                    prim: rh.hit.primID,
                });
                put(rays.slot(start + i), hit);
            }
        }
    }

    /// Occlusion for `rays` through the stream call (see [`Self::intersect_stream`]).
    pub(super) fn occluded_stream(
        &self,
        rays: Rays,
        t_max: f32,
        mut put: impl FnMut(usize, bool),
        coherent: bool,
    ) {
        if !(t_max >= packet::T_NEAR) {
            return (0..rays.len()).for_each(|i| put(rays.slot(i), false));
        }
        let mut buf = [sys::RTCRay::default(); STREAM];
        let mut ok = [false; STREAM];
        for start in (0..rays.len()).step_by(STREAM) {
            let m = STREAM.min(rays.len() - start);
            for (i, (r, ok)) in buf[..m].iter_mut().zip(&mut ok).enumerate() {
                let ray = rays.ray(start + i);
                *ok = packet::accepts(&ray, t_max);
                *r = if *ok {
                    packet::ray1(&ray, t_max)
                } else {
                    packet::inert1()
                };
            }
            // SAFETY: as for `intersect1`; `buf` is an exclusive array of rays.
            unsafe { compat::occluded1m(self.scene.raw, &mut buf[..m], coherent) };
            for (i, (r, &ok)) in buf[..m].iter().zip(&ok).enumerate() {
                put(rays.slot(start + i), ok && r.tfar == f32::NEG_INFINITY);
            }
        }
    }
}

/// The rays of one batch call: each given whole, or one origin along directions taken in a
/// trace order (the bake's `*_from` calls), whose lanes need only their direction filled.
#[derive(Clone, Copy)]
pub(super) enum Rays<'a> {
    Each(&'a [Ray]),
    From {
        origin: Vec3,
        dirs: &'a [Vec3],
        order: &'a [u16],
    },
}

impl<'a> Rays<'a> {
    /// One origin's rays for a `*_from` call answering into `answers` slots (the trait's
    /// contract: as many directions, trace positions and answers).
    pub(super) fn from_origin(
        origin: Vec3,
        dirs: &'a [Vec3],
        order: &'a [u16],
        answers: usize,
    ) -> Rays<'a> {
        assert!(dirs.len() == order.len() && answers == dirs.len());
        Rays::From {
            origin,
            dirs,
            order,
        }
    }

    pub(super) fn len(&self) -> usize {
        match self {
            Rays::Each(r) => r.len(),
            Rays::From { order, .. } => order.len(),
        }
    }

    /// Where the `i`-th traced ray's answer goes: `i`, or the index of its direction.
    #[inline(always)]
    pub(super) fn slot(&self, i: usize) -> usize {
        match self {
            Rays::Each(_) => i,
            Rays::From { order, .. } => order[i] as usize,
        }
    }

    /// The `i`-th traced ray.
    #[inline(always)]
    pub(super) fn ray(&self, i: usize) -> Ray {
        match *self {
            Rays::Each(r) => r[i],
            Rays::From {
                origin,
                dirs,
                order,
            } => Ray {
                origin,
                dir: dirs[order[i] as usize],
            },
        }
    }

    /// The valid mask of packet `p` holding rays `start..start + m`, whose lanes `whole` (a
    /// ray each) or `dir` (one origin: the direction only) fill; a ray Embree would refuse
    /// is masked off and replaced by [`packet::INERT`].
    #[inline(always)]
    fn fill<T>(
        &self,
        start: usize,
        m: usize,
        t_max: f32,
        p: &mut T,
        whole: impl Fn(&mut T, usize, &Ray, f32),
        dir: impl Fn(&mut T, usize, Vec3, f32),
    ) -> sys::ValidMask {
        let mut valid = packet::mask(m);
        for lane in 0..m {
            match *self {
                Rays::Each(r) => {
                    let ray = &r[start + lane];
                    if packet::accepts(ray, t_max) {
                        whole(p, lane, ray, t_max);
                    } else {
                        valid.0[lane] = 0;
                        whole(p, lane, &packet::INERT, t_max);
                    }
                }
                Rays::From { dirs, order, .. } => {
                    let d = dirs[order[start + lane] as usize];
                    if packet::in_range(d) {
                        dir(p, lane, d, t_max);
                    } else {
                        valid.0[lane] = 0;
                        dir(p, lane, packet::INERT.dir, t_max);
                    }
                }
            }
        }
        valid
    }

    /// Whether any ray can be traced: `t_max` is one Embree takes and, for one origin, the
    /// origin is too; then the origin goes into every one of the `width` lanes (`set`),
    /// once for the whole call.
    fn prepare(&self, t_max: f32, mut set: impl FnMut(usize, Vec3), width: usize) -> bool {
        if !(t_max >= packet::T_NEAR) {
            return false;
        }
        match *self {
            Rays::Each(_) => true,
            Rays::From { origin, .. } => {
                if !packet::in_range(origin) {
                    return false;
                }
                (0..width).for_each(|lane| set(lane, origin));
                true
            }
        }
    }
}

/// Rays per stream call: the bake's batch (64 rays of one patch). Longer streams measured no
/// faster (benches/README.md).
pub(super) const STREAM: usize = 64;
