//! The integration tests: one binary, a module per concern. Each runs on every backend this
//! build has (`common::backends()`), through the library and through the real CLI.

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
