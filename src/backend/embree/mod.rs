//! The Embree backend: Intel Embree (3 or 4, whichever `build.rs` found and bound) behind the
//! [`Backend`] trait, with packet queries of 4, 8 or 16 rays.
//!
//! Owns all of the crate's `unsafe` FFI. Layers, bottom up:
//! - `sys`: bindgen's bindings of the installed headers;
//! - `compat`: the only place that knows Embree 3 from Embree 4;
//! - `device`, `scene`, `packet`: RAII handles, the error callback, the type-state that lets
//!   only a committed scene be queried, and aligned ray packets;
//! - this file: [`EmbreeBackend`], choosing the packet width.
//!
//! May use: `scene` (the mesh), `error`, the `backend` trait and types. The module exists only
//! in a build with Embree (`cfg(embree)`, set by `build.rs` under the `embree` feature); code
//! that must compile without it goes through [`backend::REGISTRY`](crate::backend::REGISTRY).

mod compat;
mod device;
mod instance;
mod options;
mod packet;
mod scene;
mod sys;
#[cfg(test)]
mod tests;

pub use instance::EmbreeInstanced;
pub use options::{Api, BuildQuality, DEFAULT_PACKET_WIDTH, EmbreeOptions};

use crate::backend::{Backend, Hit, Ray, distance};
use crate::error::Error;
use crate::scene::Mesh;
use device::Device;
use glam::Vec3;
use packet::{P4, P8, P16};
use scene::{CommittedScene, Geometry, Rays, SceneBuilder};
use std::sync::OnceLock;

/// Always true where this module exists (`src/bench` still reads it; others ask the registry).
pub const AVAILABLE: bool = true;

/// Whether this Embree has the stream API (Embree 3; Embree 4 dropped it): [`Api::Stream`]
/// falls back to packets where it is false.
pub const HAS_STREAMS: bool = compat::HAS_STREAMS;

/// Embree's valid vertex range (`FLT_LARGE` in its sources, documented for triangle meshes).
const EMBREE_COORD_LIMIT: f32 = 1.844e18;

/// The packet widths a caller may force through [`EmbreeOptions::packet_width`].
const WIDTHS: [usize; 4] = [1, 4, 8, 16];

/// The Embree library version, e.g. `3.13.5`, or `None` if no device can be created (for
/// example on a CPU Embree does not support).
pub fn version() -> Option<String> {
    static VERSION: OnceLock<Option<String>> = OnceLock::new();
    VERSION
        .get_or_init(|| Device::new(None).and_then(|d| d.version()).ok())
        .clone()
}

/// A committed Embree scene over one mesh, sharing the mesh's buffers.
pub struct EmbreeBackend {
    scene: CommittedScene,
    width: usize,
    /// Closest-hit batches go through the stream call.
    stream_closest: bool,
    /// Occlusion batches go through the stream call.
    stream_occluded: bool,
    coherent: bool,
    version: String,
}

impl EmbreeBackend {
    /// Build with [`EmbreeOptions::default`].
    pub fn new(mesh: &Mesh) -> Result<Self, Error> {
        Self::with_options(mesh, &EmbreeOptions::default())
    }

    /// Build with explicit options. Fails with `Error::InvalidArgument` for a packet width other
    /// than 1, 4, 8 or 16, and with `Error::Embree` (Embree's own message) when Embree does.
    pub fn with_options(mesh: &Mesh, opts: &EmbreeOptions) -> Result<Self, Error> {
        if let Some(w) = opts.packet_width
            && !WIDTHS.contains(&w)
        {
            return Err(Error::InvalidArgument(format!(
                "embree packet width must be 1, 4, 8 or 16, got {w}"
            )));
        }
        let device = Device::new(None)?;
        let version = device.version()?;
        let native = |p| device.property(p).map(|v| v != 0);
        let library = [
            (4, native(sys::RTC_DEVICE_PROPERTY_NATIVE_RAY4_SUPPORTED)?),
            (8, native(sys::RTC_DEVICE_PROPERTY_NATIVE_RAY8_SUPPORTED)?),
            (16, native(sys::RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED)?),
        ];
        let width = opts
            .packet_width
            .unwrap_or_else(|| auto_width(cpu_width(), &library));

        let scene = committed(&device, mesh, opts)?;
        let streams = compat::HAS_STREAMS;
        let (stream_closest, stream_occluded) = match opts.api {
            // Measured (EmbreeOptions::default): streams win occlusion only without
            // RTC_SCENE_FLAG_ROBUST; robust streams trace slower than robust packets.
            Api::Auto => (false, streams && !opts.robust),
            Api::Packet => (false, false),
            Api::Stream => (streams, streams),
        };
        Ok(EmbreeBackend {
            scene,
            width,
            stream_closest,
            stream_occluded,
            coherent: opts.coherent,
            version,
        })
    }
}

/// A committed scene of `mesh` on `device`, sharing the mesh's buffers.
impl EmbreeBackend {
    /// Closest hits through the call this backend was built for (streams, packets of its
    /// width, or single rays); `put(slot, hit)` takes each answer ([`Rays::slot`]).
    fn closest_into(&self, rays: Rays, t_max: f32, mut put: impl FnMut(usize, Option<Hit>)) {
        if self.stream_closest {
            return self.scene.intersect_stream(rays, t_max, put, self.coherent);
        }
        match self.width {
            16 => self.scene.intersect_packets::<P16>(rays, t_max, put),
            8 => self.scene.intersect_packets::<P8>(rays, t_max, put),
            4 => self.scene.intersect_packets::<P4>(rays, t_max, put),
            _ => (0..rays.len())
                .for_each(|i| put(rays.slot(i), self.scene.intersect1(&rays.ray(i), t_max))),
        }
    }

    /// Occlusion, as [`Self::closest_into`].
    fn occluded_into(&self, rays: Rays, t_max: f32, mut put: impl FnMut(usize, bool)) {
        if self.stream_occluded {
            return self.scene.occluded_stream(rays, t_max, put, self.coherent);
        }
        match self.width {
            16 => self.scene.occluded_packets::<P16>(rays, t_max, put),
            8 => self.scene.occluded_packets::<P8>(rays, t_max, put),
            4 => self.scene.occluded_packets::<P4>(rays, t_max, put),
            _ => (0..rays.len())
                .for_each(|i| put(rays.slot(i), self.scene.occluded1(&rays.ray(i), t_max))),
        }
    }
}

fn committed(device: &Device, mesh: &Mesh, opts: &EmbreeOptions) -> Result<CommittedScene, Error> {
    // Embree treats a triangle with a coordinate outside ±1.844e18 as invalid and skips it
    // without an error; refuse the mesh rather than silently miss hits.
    let reach = mesh
        .bounds_min
        .abs()
        .max(mesh.bounds_max.abs())
        .max_element();
    if !(reach < EMBREE_COORD_LIMIT) {
        return Err(Error::Embree(format!(
            "{}: coordinates reach {reach:e} after re-centring, beyond the ±1.8e18 Embree \
                 accepts; scale the scene down or use the bvh backend (`--backend bvh`)",
            mesh.path.display()
        )));
    }
    let (positions, indices) = mesh.shared_buffers();
    let mut geometry = Geometry::triangles(device)?;
    geometry.share_vertices(device, 0, positions, mesh.vertex_count())?;
    geometry.share_indices(device, indices)?;
    let mut builder = SceneBuilder::new(device.clone(), opts.quality, opts.robust)?;
    builder.attach(geometry)?;
    builder.commit()
}

/// The widest packet the CPU's vector units fill: 16 lanes with AVX-512, 8 with AVX/AVX2,
/// 4 with SSE (and on other architectures, whose SIMD Embree maps to 4 lanes).
fn cpu_width() -> usize {
    #[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            16
        } else if std::arch::is_x86_feature_detected!("avx2")
            || std::arch::is_x86_feature_detected!("avx")
        {
            8
        } else if std::arch::is_x86_feature_detected!("sse2") {
            4
        } else {
            1
        }
    }
    #[cfg(not(any(target_arch = "x86", target_arch = "x86_64")))]
    {
        4
    }
}

/// The widest packet both the CPU fills and the library traces natively; single rays if none.
fn auto_width(cpu: usize, library: &[(usize, bool)]) -> usize {
    library
        .iter()
        .filter(|&&(w, native)| native && w <= cpu)
        .map(|&(w, _)| w)
        .max()
        .unwrap_or(1)
}

impl Backend for EmbreeBackend {
    fn name(&self) -> &'static str {
        "embree"
    }

    fn closest(&self, ray: &Ray, t_max: f32) -> Option<Hit> {
        self.scene.intersect1(ray, t_max)
    }

    fn occluded(&self, ray: &Ray, t_max: f32) -> bool {
        self.scene.occluded1(ray, t_max)
    }

    fn closest_batch(&self, rays: &[Ray], t_max: f32, out: &mut [Option<Hit>]) {
        debug_assert_eq!(rays.len(), out.len());
        self.closest_into(Rays::Each(rays), t_max, |i, h| out[i] = h);
    }

    fn occluded_batch(&self, rays: &[Ray], t_max: f32, out: &mut [bool]) {
        debug_assert_eq!(rays.len(), out.len());
        self.occluded_into(Rays::Each(rays), t_max, |i, o| out[i] = o);
    }

    // The `*_from` calls fill each packet's lanes straight from the directions, the origin
    // once per call, and write answers where they belong: no ray array built first, no
    // `Option<Hit>` array read back (the trait's defaults do both).
    fn closest_from(
        &self,
        origin: Vec3,
        dirs: &[Vec3],
        order: &[u16],
        t_max: f32,
        out: &mut [Option<Hit>],
    ) {
        let rays = Rays::from_origin(origin, dirs, order, out.len());
        self.closest_into(rays, t_max, |k, h| out[k] = h);
    }

    fn distances_from(
        &self,
        origin: Vec3,
        dirs: &[Vec3],
        order: &[u16],
        t_max: f32,
        out: &mut [f32],
    ) {
        let rays = Rays::from_origin(origin, dirs, order, out.len());
        self.closest_into(rays, t_max, |k, h| out[k] = distance(h));
    }

    fn occluded_from(
        &self,
        origin: Vec3,
        dirs: &[Vec3],
        order: &[u16],
        t_max: f32,
        out: &mut [bool],
    ) {
        let rays = Rays::from_origin(origin, dirs, order, out.len());
        self.occluded_into(rays, t_max, |k, o| out[k] = o);
    }

    fn packet_width(&self) -> usize {
        self.width
    }

    fn describe(&self) -> String {
        let packets = match self.width {
            1 => "single rays".to_string(),
            w => format!("ray{w} packets"),
        };
        let calls = match (self.stream_closest, self.stream_occluded) {
            (false, false) => packets,
            (true, true) => "streams of 64".to_string(),
            (false, true) => format!("{packets}, occlusion in streams of 64"),
            (true, false) => format!("streams of 64, occlusion in {packets}"),
        };
        format!("embree {} ({calls})", self.version)
    }

    fn batch_api(&self, occluded: bool) -> &'static str {
        let stream = if occluded {
            self.stream_occluded
        } else {
            self.stream_closest
        };
        match (stream, self.width) {
            (true, _) => "stream",
            (false, 1) => "single",
            (false, _) => "packet",
        }
    }
}
