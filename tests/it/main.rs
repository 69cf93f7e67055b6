//! The integration tests: one binary, a module per concern. Each runs on every backend this
//! build has (`common::backends()`), through the library and through the real CLI.

mod analytic;
mod cli;
mod common;
mod determinism;
mod outputs;
mod stability;
mod lights;
mod bake;
mod convergence;
