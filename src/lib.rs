//! # obscurance
//!
//! Bakes ambient *obscurances* (Zhukov, Iones, Kronin 1998): for a surface point P with normal
//! n, `w(P) = (1/π) ∫ ρ(L(P,x)) cos α dx` over the hemisphere, where L is the distance to the
//! first hit capped at L_max and ρ maps it to the light arriving from that direction.
//!
//! Data flows one way: [`scene`] (load, validate, re-centre) → [`patch`] (points to evaluate)
//! → [`bake`] (tiles on threads; [`sampling`] gives directions, a [`backend`] traces them,
//! [`model`] turns distances into w; the result is one [`baked::Baked`]) → [`output`]
//! (writers over plain data, files written atomically). [`job`] holds the workflows (bake a
//! scene, relight, shard and merge) that compose them; the CLI only parses and calls them.
//!
//! Import order, no arrow back up (`scripts/check-layers`): model → scene → patch → sampling →
//! baked → backend → bake → output → job → bench → CLI.
//!
//! ```no_run
//! use obscurance::{backend, bake, scene::Mesh, patch::read_points_csv};
//! # fn main() -> Result<(), obscurance::Error> {
//! let mesh = Mesh::load("scenes/cornell-box.obj".as_ref())?;
//! let points = read_points_csv("points.csv".as_ref(), &mesh)?;
//! let tracer = backend::build(backend::BackendKind::Auto, &mesh)?;
//! let params = bake::BakeParams::preview();
//! let out = bake::trace_patches(tracer.as_ref(), &mesh, &points, &params, &Default::default())?;
//! println!("w at the first point: {}", out.estimates[0].w);
//! # Ok(()) }
//! ```

// Validation is written `!(x >= lo)` on purpose, so that NaN (every comparison with it is false)
// is rejected too; the flipped `x < lo` the lint steers towards would let NaN through.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod backend;
pub mod bake;
pub mod baked;
// `bench` (cargo feature `bench`, default on) also needs Embree in the build for now: it
// compares against it directly.
#[cfg(all(feature = "bench", embree))]
pub mod bench;
pub mod error;
pub mod job;
pub mod model;
pub mod output;
pub mod patch;
pub mod sampling;
pub mod scene;

pub use error::{Error, Result};
