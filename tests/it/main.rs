//! The integration tests: one binary, a module per concern. Each runs on every backend this
//! build has (`common::backends()`), through the library and through the real CLI.

// Checks are written `!(x >= lo)` on purpose, so that NaN (every comparison with it is false)
// is rejected too; the flipped `x < lo` the lint steers towards would let NaN through.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

mod analytic;
mod backends;
mod bake;
mod bench;
mod cli;
mod cluster;
mod common;
mod conformance;
mod convergence;
mod determinism;
mod extras;
mod hostile;
mod instancing;
mod lights;
mod outputs;
mod progress;
mod realscenes;
mod regression;
mod stability;
mod update;
mod viewer;
