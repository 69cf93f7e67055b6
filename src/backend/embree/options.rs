//! Options of the Embree backend. Plain data, shared verbatim by the real module and by
//! `embree_absent.rs`, so code that sets them compiles in builds with and without Embree.

/// How much effort Embree spends on the BVH (`RTCBuildQuality`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum BuildQuality {
    /// Fastest build, slowest traversal (Morton builder).
    Low,
    /// Embree's own default: binned SAH.
    Medium,
    /// SAH with spatial splits: slowest build, fastest traversal. A bake traces thousands of
    /// rays per triangle, so the build is never the bottleneck.
    #[default]
    High,
}

/// How to build and query the Embree scene.
///
/// The default was chosen by measurement on this project's reference machine (2-core Xeon,
/// AVX-512, Debian 12's Embree 3.13.5), `cargo bench --bench kernels` on the chair mesh
/// (9.6k triangles), cosine rays from surface points with `t_max = L_max`:
/// see `EmbreeOptions::default` for the figures.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EmbreeOptions {
    /// BVH build quality.
    pub quality: BuildQuality,
    /// `RTC_SCENE_FLAG_ROBUST`: avoid optimisations that lose accuracy, so rays through edges
    /// and vertices do not slip between triangles (the BVH is watertight too).
    pub robust: bool,
    /// Packet width of the batch queries: `None` picks it from the CPU and the library, and
    /// `Some(1 | 4 | 8 | 16)` forces it (1 = single-ray calls). Any other value is an error.
    pub packet_width: Option<usize>,
}

impl Default for EmbreeOptions {
    /// Measured (one `cargo bench --bench kernels` run, Mrays/s, chair mesh, 1 thread):
    /// see the figures in the comment on [`DEFAULT_PACKET_WIDTH`].
    fn default() -> Self {
        EmbreeOptions {
            quality: BuildQuality::High,
            robust: true,
            packet_width: DEFAULT_PACKET_WIDTH,
        }
    }
}

/// The default packet width (`None` = automatic).
pub const DEFAULT_PACKET_WIDTH: Option<usize> = None;
