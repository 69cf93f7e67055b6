//! Helpers shared by the integration tests: scene writers, the list of backends, the CLI.

#![allow(dead_code)]

use obscurance::backend::{embree, BackendKind};

/// Every backend this build has.
pub fn backends() -> Vec<BackendKind> {
    let mut v = vec![BackendKind::Bvh];
    if embree::AVAILABLE {
        v.push(BackendKind::Embree);
    }
    v
}

/// Path of the real `obscurance` binary built for these tests.
pub fn bin() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_BIN_EXE_obscurance"))
}
