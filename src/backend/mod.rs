//! Ray-query backends. A backend answers "what does this ray hit before `t_max`" and nothing
//! else: it never sees ρ, patches or threads (those belong to `model` and `bake`).
//!
//! One query is required ([`Backend::closest`]); occlusion and the packet forms have default
//! loops that a backend overrides where it is faster. Every query takes `t_max` explicitly:
//! obscurance rays pass `L_max`, shadow rays the distance to the light.
//!
//! May use: `scene` (the mesh it is built from, and a two-level scene's placements). Nothing
//! else.

pub mod bvh;
pub mod instanced;
// Only in a build that has Embree (cargo feature `embree`, and build.rs found the library):
// everything else reaches it through the [`REGISTRY`], which knows whether it is there.
#[cfg(embree)]
pub mod embree;

use crate::error::Error;
use crate::scene::Mesh;
use glam::Vec3;

/// A ray in the re-centred f32 frame of a [`Mesh`]. `dir` need not be unit length: `t` is in
/// units of `dir` (shadow rays use `dir = light − origin` and `t_max` just below 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    pub origin: Vec3,
    pub dir: Vec3,
}

/// The closest hit along a ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Ray parameter of the hit, in units of the ray's `dir`.
    pub t: f32,
    /// Index of the triangle hit, into [`Mesh::indices()`](crate::scene::Mesh::indices).
    pub prim: u32,
}

/// The widths Embree's packet API offers, and that `bench` reports.
pub const PACKET_WIDTHS: [usize; 3] = [4, 8, 16];

/// A ray-query engine built over one mesh.
///
/// Implementations must be `Send + Sync`: the bake shares one backend across threads.
pub trait Backend: Send + Sync {
    /// Short name for reports: `bvh` or `embree`.
    fn name(&self) -> &'static str;

    /// The closest hit with `0 < t < t_max`, if any.
    fn closest(&self, ray: &Ray, t_max: f32) -> Option<Hit>;

    /// Whether anything is hit with `0 < t < t_max`. Backends override this with an any-hit
    /// traversal that stops at the first hit.
    fn occluded(&self, ray: &Ray, t_max: f32) -> bool {
        self.closest(ray, t_max).is_some()
    }

    /// Closest hits for a batch of rays sharing one `t_max`. `out.len()` must equal
    /// `rays.len()`. Backends with packet kernels override this.
    fn closest_batch(&self, rays: &[Ray], t_max: f32, out: &mut [Option<Hit>]) {
        debug_assert_eq!(rays.len(), out.len());
        for (ray, o) in rays.iter().zip(out.iter_mut()) {
            *o = self.closest(ray, t_max);
        }
    }

    /// Occlusion for a batch of rays sharing one `t_max`.
    fn occluded_batch(&self, rays: &[Ray], t_max: f32, out: &mut [bool]) {
        debug_assert_eq!(rays.len(), out.len());
        for (ray, o) in rays.iter().zip(out.iter_mut()) {
            *o = self.occluded(ray, t_max);
        }
    }

    /// Closest hits for rays from one `origin` along `dirs` (one `t_max`), traced in `order`:
    /// a permutation of `0..dirs.len()` (the bake's coherent order, [`crate::sampling`]'s
    /// `trace_order`), which may change the speed but not the answers. `out[i]` answers
    /// `dirs[i]`; `order.len()` and `out.len()` must equal `dirs.len()`. The default builds
    /// the rays in that order, [`FROM_CHUNK`] at a time on the stack, and calls
    /// [`Backend::closest_batch`]; a backend that finds shared origins inside its batches
    /// overrides it to skip the rays and the search.
    fn closest_from(
        &self,
        origin: Vec3,
        dirs: &[Vec3],
        order: &[u16],
        t_max: f32,
        out: &mut [Option<Hit>],
    ) {
        via_batch(
            origin,
            dirs,
            order,
            out,
            |h| h,
            |rays, o| self.closest_batch(rays, t_max, o),
        );
    }

    /// The closest hits' distances for rays from one `origin`, as [`Backend::closest_from`]:
    /// `out[i]` is the hit's `t`, or +∞ where `dirs[i]` hits nothing short of `t_max`. What a
    /// ρ needs of a hit, without an `Option` per ray to branch on.
    fn distances_from(
        &self,
        origin: Vec3,
        dirs: &[Vec3],
        order: &[u16],
        t_max: f32,
        out: &mut [f32],
    ) {
        via_batch(origin, dirs, order, out, distance, |rays, o| {
            self.closest_batch(rays, t_max, o)
        });
    }

    /// Occlusion for rays from one `origin`, as [`Backend::closest_from`].
    fn occluded_from(
        &self,
        origin: Vec3,
        dirs: &[Vec3],
        order: &[u16],
        t_max: f32,
        out: &mut [bool],
    ) {
        via_batch(
            origin,
            dirs,
            order,
            out,
            |o| o,
            |rays, o| self.occluded_batch(rays, t_max, o),
        );
    }

    /// The packet width the batch methods use internally (1 where they loop over single rays).
    fn packet_width(&self) -> usize {
        1
    }

    /// What the batch calls run, for `occluded` or closest-hit batches, as bench.json's `api`
    /// field names it: `single` (a loop over the one-ray queries), `packet` (fixed-width
    /// packets), `stream` (a library's stream call) or `batch` (a traversal of the whole
    /// batch, like the BVH's).
    fn batch_api(&self, occluded: bool) -> &'static str {
        let _ = occluded;
        if self.packet_width() == 1 {
            "single"
        } else {
            "batch"
        }
    }

    /// A one-line description for logs, e.g. the library version.
    fn describe(&self) -> String {
        self.name().to_string()
    }

    /// For a backend that traces more than the mesh it was given (a two-level scene's
    /// occluders, [`instanced`]): a backend over that mesh alone, whose hits index it (for
    /// previews). `None` otherwise. While it is `Some`, what the mesh alone proves (patches
    /// with open sky) does not hold.
    fn mesh_only(&self) -> Option<&dyn Backend> {
        None
    }
}

/// Rays per batch call of the default [`Backend::closest_from`]: a multiple of every packet
/// width Embree offers, and few enough to build on the stack (6 KB).
pub const FROM_CHUNK: usize = 256;

/// The default [`Backend::closest_from`] / [`Backend::occluded_from`] /
/// [`Backend::distances_from`]: the rays built in trace order, [`FROM_CHUNK`] at a time on the
/// stack, answered by `batch(rays, answers)` (the backend's batch call) and each answer, as
/// `map` makes it, stored at its direction's index in `out`.
fn via_batch<T: Copy + Default, U>(
    origin: Vec3,
    dirs: &[Vec3],
    order: &[u16],
    out: &mut [U],
    map: impl Fn(T) -> U,
    mut batch: impl FnMut(&[Ray], &mut [T]),
) {
    assert!(dirs.len() == order.len() && out.len() == dirs.len());
    let mut rays = [Ray {
        origin,
        dir: Vec3::Z,
    }; FROM_CHUNK];
    let mut answers = [T::default(); FROM_CHUNK];
    for at in order.chunks(FROM_CHUNK) {
        let n = at.len();
        for (r, &k) in rays.iter_mut().zip(at) {
            r.dir = dirs[k as usize];
        }
        batch(&rays[..n], &mut answers[..n]);
        for (&a, &k) in answers.iter().zip(at) {
            out[k as usize] = map(a);
        }
    }
}

/// A hit's distance for [`Backend::distances_from`]: its `t`, or +∞ for none.
#[inline(always)]
pub fn distance(hit: Option<Hit>) -> f32 {
    hit.map_or(f32::INFINITY, |h| h.t)
}

/// Which backend to build. `Embree` stays one flag away.
///
/// `Auto` is the BVH for both queries. The rule, per query, by measurement (`obscurance
/// bench`, benches/README.md "Issue 20 on a quiet machine"): `Auto` takes the fastest
/// *watertight* kernel. On every bench scene that is the BVH for closest hits (1.43–2.26×
/// Embree's best call of any API and mode) and for occlusion (1.11–1.39× robust Embree's best
/// call, its packets; robust streams are 2–4× slower than robust packets), except the Cornell
/// box on 2 threads, where robust packets were 1.05× faster on the cheapest rays we have: too
/// small a gap on too small a scene to switch backends for. The one occlusion kernel that can
/// be faster, non-robust Embree streams (on table-and-chair 0.93–1.09× the BVH from run to
/// run, 1.05× in paired in-process rounds; slower on the other bench scenes), lets
/// rays aimed at shared edges through (tests/it/backends.rs; the bench's agreement rows count
/// leaks on the bake's own rays), which biases w upward, so `Auto` never picks it, nor mixes
/// backends; `--backend embree` is robust too (it then runs packets for both queries,
/// [`embree::Api::Auto`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendKind {
    #[default]
    Auto,
    Bvh,
    Embree,
}

/// One backend of the crate: its kind and name, whether this build has it, how to build it,
/// and every configuration the conformance tests cover (its packet widths).
pub struct Entry {
    pub kind: BackendKind,
    /// The `--backend` value and [`Backend::name`].
    pub name: &'static str,
    /// Compiled into this build.
    pub available: bool,
    /// How to get a build that has it (said when it is asked for and not [`available`](Self::available)).
    pub how_to_get: &'static str,
    pub build: fn(&Mesh) -> Result<Box<dyn Backend>, Error>,
    /// Each configuration that must hold the contract, labelled (e.g. `embree, width 8`).
    pub variants: fn(&Mesh) -> Result<Vec<Variant>, Error>,
}

/// A labelled backend configuration (see [`Entry::variants`]).
pub type Variant = (String, Box<dyn Backend>);

/// Every backend, the one list: parsing, building, `bench` and the conformance tests read it.
/// A new backend is a module plus one entry here (and a [`BackendKind`] variant).
pub const REGISTRY: &[Entry] = &[
    Entry {
        kind: BackendKind::Bvh,
        name: "bvh",
        available: true,
        how_to_get: "",
        build: |mesh| Ok(Box::new(bvh::Bvh::build(mesh))),
        variants: |mesh| {
            Ok(vec![(
                "bvh".into(),
                Box::new(bvh::Bvh::build(mesh)) as Box<dyn Backend>,
            )])
        },
    },
    Entry {
        kind: BackendKind::Embree,
        name: "embree",
        available: cfg!(embree),
        how_to_get: "install Embree and libclang (Debian 12: `apt-get install libembree-dev \
libclang-dev`; Debian 13 ships Embree 4 under the same package name), or point EMBREE_DIR at an \
Embree install prefix, then rebuild with the `embree` feature (on by default: `cargo build --release`)",
        build: embree_entry::build,
        variants: embree_entry::variants,
    },
];

/// The kinds this build can trace with, in [`REGISTRY`] order.
pub fn available() -> Vec<BackendKind> {
    REGISTRY
        .iter()
        .filter(|e| e.available)
        .map(|e| e.kind)
        .collect()
}

impl BackendKind {
    /// Parse `auto` or a [`REGISTRY`] name.
    pub fn parse(s: &str) -> Result<Self, Error> {
        if s == "auto" {
            return Ok(Self::Auto);
        }
        REGISTRY
            .iter()
            .find(|e| e.name == s)
            .map(|e| e.kind)
            .ok_or_else(|| {
                let names: Vec<&str> = REGISTRY.iter().map(|e| e.name).collect();
                Error::invalid(
                    "backend",
                    format!("'{s}' is unknown (expected auto, {})", names.join(" or ")),
                )
            })
    }

    /// The `--backend` value of this kind.
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            k => REGISTRY
                .iter()
                .find(|e| e.kind == k)
                .map_or("auto", |e| e.name),
        }
    }

    /// The concrete backend `Auto` resolves to.
    pub fn resolve(self) -> Self {
        match self {
            Self::Auto => Self::Bvh,
            k => k,
        }
    }
}

/// The registry entry `kind` resolves to, if this build has it; otherwise an error that says
/// how to get it ([`Error::Unavailable`]).
pub fn require(kind: BackendKind) -> Result<&'static Entry, Error> {
    let kind = kind.resolve();
    let e = REGISTRY
        .iter()
        .find(|e| e.kind == kind)
        .ok_or_else(|| Error::invalid("backend", format!("{kind:?} is not registered")))?;
    if !e.available {
        return Err(Error::Unavailable {
            backend: e.name,
            how_to_get: e.how_to_get,
        });
    }
    Ok(e)
}

/// Build the chosen backend over `mesh`.
pub fn build(kind: BackendKind, mesh: &Mesh) -> Result<Box<dyn Backend>, Error> {
    (require(kind)?.build)(mesh)
}

/// The Embree entry's functions: the real ones in a build with Embree, empty ones without
/// (never called for building: [`require`] refuses an unavailable backend first).
#[cfg(embree)]
mod embree_entry {
    use super::{Backend, Error, Mesh, Variant, embree};

    pub fn build(mesh: &Mesh) -> Result<Box<dyn Backend>, Error> {
        Ok(Box::new(embree::EmbreeBackend::new(mesh)?))
    }

    pub fn variants(mesh: &Mesh) -> Result<Vec<Variant>, Error> {
        let mut v: Vec<Variant> = [1, 4, 8, 16]
            .into_iter()
            .map(|w| {
                let opts = embree::EmbreeOptions {
                    packet_width: Some(w),
                    api: embree::Api::Packet,
                    ..embree::EmbreeOptions::default()
                };
                let b = embree::EmbreeBackend::with_options(mesh, &opts)?;
                Ok((
                    format!("embree, width {w}"),
                    Box::new(b) as Box<dyn Backend>,
                ))
            })
            .collect::<Result<_, Error>>()?;
        if embree::HAS_STREAMS {
            let opts = embree::EmbreeOptions {
                api: embree::Api::Stream,
                ..embree::EmbreeOptions::default()
            };
            let b = embree::EmbreeBackend::with_options(mesh, &opts)?;
            v.push(("embree, streams".into(), Box::new(b)));
        }
        Ok(v)
    }
}

#[cfg(not(embree))]
mod embree_entry {
    use super::{Backend, BackendKind, Error, Mesh, Variant, require};

    /// The entry is not available in this build, so `require` refuses it with the how-to-get.
    pub fn build(_mesh: &Mesh) -> Result<Box<dyn Backend>, Error> {
        Err(match require(BackendKind::Embree) {
            Err(e) => e,
            Ok(e) => Error::Unavailable {
                backend: e.name,
                how_to_get: e.how_to_get,
            },
        })
    }

    pub fn variants(_mesh: &Mesh) -> Result<Vec<Variant>, Error> {
        Ok(Vec::new())
    }
}

/// Move a point off its surface along the normal, far enough that a ray leaving it does not
/// re-hit the surface it lies on through rounding, yet scaled to the coordinates so the result
/// is the same for a scene translated or scaled (Wächter & Binder, Ray Tracing Gems ch. 6, with
/// the absolute floor taken relative to the scene instead of a fixed epsilon).
///
/// `scale` is the magnitude of the coordinates the surface was computed from: the mesh's
/// bounding radius is a safe choice (the scene is re-centred, so it bounds every vertex).
pub fn offset_origin(p: Vec3, n: Vec3, scale: f32) -> Vec3 {
    // The plane of a triangle with vertices of magnitude ≤ m is known to ~2 ulps of m, and a
    // point on it to half an ulp of |p|. 2^-20 relative (8 ulps of f32) clears both with margin
    // and biases w by about 1e-6·scale/L_max, far below the estimator's noise.
    const REL: f32 = 1.0 / 1_048_576.0;
    let m = p.abs().max_element().max(scale);
    p + n * (m * REL)
}
