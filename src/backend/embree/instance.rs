//! Embree's own two-level scenes: one committed scene per unique mesh (sharing the mesh's
//! buffers, as [`EmbreeBackend`](super::EmbreeBackend) does), each placed by
//! `RTC_GEOMETRY_TYPE_INSTANCE` geometries in a top-level scene; the receivers are the
//! identity instance 0. Embree maps the rays into instance space itself; a hit names the
//! instance (`instID`) and the triangle in it (`primID`), numbered as
//! [`crate::backend::instanced`] numbers them (the flattened scene's order).
//!
//! Queries are single rays (`rtcIntersect1` / `rtcOccluded1`); the packet kernels
//! (`packet.rs`) report no instance id.

use super::compat::{self, INVALID_ID};
use super::device::Device;
use super::scene::CommittedScene;
use super::{EmbreeBackend, EmbreeOptions, packet, sys};
use crate::backend::instanced::{check_numbering, placement};
use crate::backend::{Backend, Hit, Ray};
use crate::error::Error;
use crate::scene::{Mesh, Placed};
use std::collections::HashMap;
use std::sync::Arc;

/// The top-level scene and what it instances: released first (its `Drop`), then the instanced
/// scenes (fields), then the device.
struct Top {
    raw: sys::RTCScene,
    blas: Vec<CommittedScene>,
    device: Device,
}

impl Drop for Top {
    fn drop(&mut self) {
        // SAFETY: we own the only reference to `raw`; releasing it releases the instance
        // geometries, so Embree reads none of `blas` after this.
        unsafe { sys::rtcReleaseScene(self.raw) };
    }
}

// SAFETY (Send, Sync): as for `CommittedScene`: after `new` the top scene is committed and
// only queried (thread-safe in Embree); nothing writes it, its geometries or the instanced
// scenes through `&self`, and `Drop` needs ownership.
unsafe impl Send for Top {}
unsafe impl Sync for Top {}

/// Receivers and occluder instances in one Embree top-level scene.
pub struct EmbreeInstanced {
    top: Top,
    /// Per top-level geometry id: the hit index of its first triangle.
    prim_base: Vec<u32>,
    /// The receivers alone, for previews ([`Backend::mesh_only`]).
    receivers: EmbreeBackend,
    instances: usize,
    unique: u64,
    instanced: u64,
    version: String,
}

impl EmbreeInstanced {
    /// Build over `receivers` (in its own frame) and the `occluders` placed around it.
    pub fn new(receivers: &Mesh, occluders: &[Placed]) -> Result<EmbreeInstanced, Error> {
        let opts = EmbreeOptions::default();
        let device = Device::new(None)?;
        let version = device.version()?;
        let mut blas = vec![super::committed(&device, receivers, &opts)?];
        let mut blas_of: HashMap<usize, usize> = HashMap::new();
        // (blas, column-major 3×4 transform, prim base), receivers first.
        let mut placed: Vec<(usize, [f32; 12], u32)> = vec![(
            0,
            [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
            0,
        )];
        let mut base = receivers.triangle_count() as u64;
        let mut unique = 0u64;
        for pl in occluders {
            let Some((a, off)) = placement(receivers.shift, pl) else {
                continue;
            };
            let key = Arc::as_ptr(&pl.mesh) as usize;
            let b = match blas_of.get(&key) {
                Some(&b) => b,
                None => {
                    blas.push(super::committed(&device, &pl.mesh, &opts)?);
                    unique += pl.mesh.triangle_count() as u64;
                    blas_of.insert(key, blas.len() - 1);
                    blas.len() - 1
                }
            };
            let (a, off) = (a.as_mat3(), off.as_vec3());
            let mut x = [0f32; 12];
            x[0..3].copy_from_slice(&a.x_axis.to_array());
            x[3..6].copy_from_slice(&a.y_axis.to_array());
            x[6..9].copy_from_slice(&a.z_axis.to_array());
            x[9..12].copy_from_slice(&off.to_array());
            let tris = pl.mesh.triangle_count() as u64;
            check_numbering(base + tris)?;
            placed.push((b, x, base as u32));
            base += tris;
        }
        device.clear();
        // SAFETY: the device is live.
        let raw = unsafe { sys::rtcNewScene(device.raw()) };
        device.check("rtcNewScene (top level)")?;
        if raw.is_null() {
            return Err(Error::Embree("rtcNewScene returned no scene".into()));
        }
        let top = Top { raw, blas, device };
        let mut prim_base = Vec::with_capacity(placed.len());
        for (b, x, pb) in &placed {
            let d = &top.device;
            // SAFETY: the device is live; the new geometry is ours until released below.
            let g = unsafe { sys::rtcNewGeometry(d.raw(), sys::RTC_GEOMETRY_TYPE_INSTANCE) };
            d.check("rtcNewGeometry (instance)")?;
            if g.is_null() {
                return Err(Error::Embree("rtcNewGeometry returned no geometry".into()));
            }
            // SAFETY: `g` is live; the instanced scene is committed and outlives the top scene
            // (a field of `top`, dropped after it); `x` is 12 floats, read during the call.
            let id = unsafe {
                sys::rtcSetGeometryInstancedScene(g, top.blas[*b].raw());
                sys::rtcSetGeometryTransform(
                    g,
                    0,
                    sys::RTC_FORMAT_FLOAT3X4_COLUMN_MAJOR,
                    x.as_ptr().cast(),
                );
                sys::rtcCommitGeometry(g);
                let id = sys::rtcAttachGeometry(top.raw, g);
                sys::rtcReleaseGeometry(g);
                id
            };
            d.check("instance geometry")?;
            let id = id as usize;
            if prim_base.len() <= id {
                prim_base.resize(id + 1, 0);
            }
            prim_base[id] = *pb;
        }
        top.device.clear();
        // SAFETY: the top scene is live and every attached geometry committed.
        unsafe { sys::rtcCommitScene(top.raw) };
        top.device.check("rtcCommitScene (top level)")?;
        Ok(EmbreeInstanced {
            top,
            prim_base,
            receivers: EmbreeBackend::new(receivers)?,
            instances: placed.len() - 1,
            unique,
            instanced: base - receivers.triangle_count() as u64,
            version,
        })
    }
}

impl Backend for EmbreeInstanced {
    fn name(&self) -> &'static str {
        "embree"
    }

    fn closest(&self, ray: &Ray, t_max: f32) -> Option<Hit> {
        if !packet::accepts(ray, t_max) {
            return None;
        }
        let mut rh = packet::rayhit1(ray, t_max);
        // SAFETY: the top scene is committed and alive as long as `self`, its instanced scenes
        // and their buffers too.
        unsafe { compat::intersect1(self.top.raw, &mut rh) };
        if rh.hit.geomID == INVALID_ID {
            return None;
        }
        let base = self
            .prim_base
            .get(rh.hit.instID[0] as usize)
            .copied()
            .unwrap_or(0);
        Some(Hit {
            t: rh.ray.tfar,
            prim: base + rh.hit.primID,
        })
    }

    fn occluded(&self, ray: &Ray, t_max: f32) -> bool {
        if !packet::accepts(ray, t_max) {
            return false;
        }
        let mut r = packet::ray1(ray, t_max);
        // SAFETY: as for `closest`.
        unsafe { compat::occluded1(self.top.raw, &mut r) };
        r.tfar == f32::NEG_INFINITY
    }

    fn describe(&self) -> String {
        format!(
            "embree {} (single rays), instances: {} of {} meshes ({} unique, {} instanced triangles)",
            self.version,
            self.instances,
            self.top.blas.len() - 1,
            self.unique,
            self.instanced
        )
    }

    fn mesh_only(&self) -> Option<&dyn Backend> {
        Some(&self.receivers)
    }
}
