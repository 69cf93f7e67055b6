//! Stand-in for the Embree backend in a build where `build.rs` found no Embree. It compiles
//! everywhere and turns `--backend embree` into an error that says how to get it.

use crate::backend::{Backend, Hit, Ray};
use crate::error::Error;
use crate::scene::Mesh;

// The options are plain data: one definition, shared with the real module.
#[path = "embree/options.rs"]
mod options;
pub use options::{BuildQuality, DEFAULT_PACKET_WIDTH, EmbreeOptions};

/// Whether this build has the Embree backend.
pub const AVAILABLE: bool = false;

/// How to get a build with Embree.
pub const HOW_TO_GET: &str = "this build of obscurance has no Embree backend: install Embree and \
libclang (Debian 12: `apt-get install libembree-dev libclang-dev`; Debian 13 ships Embree 4 under \
the same package name), or point EMBREE_DIR at an Embree install prefix, then rebuild \
(`cargo build --release`)";

/// Never constructed in this build. The uninhabited field is private, so callers' code after
/// `EmbreeBackend::new(..)?` is not flagged unreachable in this build and compiles the same in
/// both.
pub struct EmbreeBackend {
    never: Never,
}

enum Never {}

impl EmbreeBackend {
    pub fn new(_mesh: &Mesh) -> Result<EmbreeBackend, Error> {
        Err(Error::Embree(HOW_TO_GET.to_string()))
    }

    pub fn with_options(_mesh: &Mesh, _opts: &EmbreeOptions) -> Result<EmbreeBackend, Error> {
        Err(Error::Embree(HOW_TO_GET.to_string()))
    }
}

impl Backend for EmbreeBackend {
    fn name(&self) -> &'static str {
        match self.never {}
    }
    fn closest(&self, _ray: &Ray, _t_max: f32) -> Option<Hit> {
        match self.never {}
    }
}

/// The Embree library version, when present.
pub fn version() -> Option<String> {
    None
}
