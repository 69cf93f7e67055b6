//! Options of the Embree backend. Plain data, shared verbatim by the real module and by
//! `embree_absent.rs`, so code that sets them compiles in builds with and without Embree.

/// How much effort Embree spends on the BVH (`RTCBuildQuality`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum BuildQuality {
    /// Fastest build (Morton codes).
    Low,
    /// Binned SAH: Embree's own default, and ours (see [`EmbreeOptions::default`]).
    #[default]
    Medium,
    /// SAH with spatial splits: slower build, meant for faster traversal.
    High,
}

/// Which Embree call the batch queries ([`closest_batch`], [`occluded_batch`]) make.
///
/// [`closest_batch`]: crate::backend::Backend::closest_batch
/// [`occluded_batch`]: crate::backend::Backend::occluded_batch
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Api {
    /// Per query, the call that measured fastest on the bake's rays where the library has it:
    /// on Embree 3 without [`EmbreeOptions::robust`], streams for occlusion and packets for
    /// closest hits; robust (streams then trace slower than packets), and on Embree 4 (no
    /// streams), packets for both. See [`EmbreeOptions::default`] for the figures.
    #[default]
    Auto,
    /// Packets of [`EmbreeOptions::packet_width`] rays (single rays at width 1).
    Packet,
    /// Streams (`rtcIntersect1M` / `rtcOccluded1M`, 64 rays a call) for both queries; where
    /// the library has no streams (Embree 4), packets as for [`Api::Packet`].
    Stream,
}

/// How to build and query the Embree scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EmbreeOptions {
    /// BVH build quality.
    pub quality: BuildQuality,
    /// `RTC_SCENE_FLAG_ROBUST`: avoid optimisations that lose accuracy, so rays through shared
    /// edges do not slip between triangles (the BVH backend is watertight too).
    pub robust: bool,
    /// Packet width of the batch queries: `None` picks the widest that both the CPU
    /// (AVX-512 → 16, AVX/AVX2 → 8, SSE → 4) and the library (`NATIVE_RAYn_SUPPORTED`) support,
    /// else single rays; `Some(1 | 4 | 8 | 16)` forces it. Any other value is an error.
    pub packet_width: Option<usize>,
    /// Packets or streams for the batch queries.
    pub api: Api,
    /// Streams only: `RTC_INTERSECT_CONTEXT_FLAG_COHERENT` instead of the incoherent default.
    pub coherent: bool,
}

impl Default for EmbreeOptions {
    /// Chosen by measurement on the project machine (Xeon with AVX-512, Debian 12's Embree
    /// 3.13.5, one thread, bake-like rays: 64 cosine directions from each of 256 surface
    /// points, batches of 64, t_max = L_max; best of 15 interleaved runs, Mrays/s):
    ///
    /// - `robust: true`. Rays aimed exactly at shared edges / vertices of a closed sphere
    ///   slip through 0 / 0.4% of the time robust, 4.7% / 12% without: a leak biases w upward.
    ///   It costs ~20%: chair closest 8.7 vs 11.3, occluded 18.4 vs 22.5 (width 16).
    /// - `quality: Medium`. High was never faster, robust closest Medium vs High: chair
    ///   8.67 vs 8.73 (width 8), oakChair (32k triangles) 5.05 vs 5.03 (width 8), table 7.85
    ///   vs 7.59 (width 16); builds take 1.6–6 ms either way.
    /// - `packet_width: None` (auto; 16 here). Occluded: width 16 beats 8 / 4 / 1 by 16% / 58%
    ///   / 110% on the chair (18.4 / 15.9 / 11.6 / 8.8). Closest is flatter: 8.2 / 8.7 / 8.2 /
    ///   7.6 for 16 / 8 / 4 / 1 on the chair, within 2% on the other meshes, so one width
    ///   serves both.
    ///
    /// Issue 20 (Embree 3.13.5 streams; a loaded machine, one thread, the bench's rays on
    /// table-and-chair / the bunny, Mrays/s; benches/README.md "Embree at its best"):
    ///
    /// - `api: Auto`. Non-robust occlusion streams (`rtcOccluded1M`, 64 rays) beat the best
    ///   packets on table-and-chair, 10.9 vs 8.9, not on the bunny (7.5 vs 9.2); robust
    ///   occlusion streams are 2–2.6× *slower* than robust packets (3.9 vs 7.8, 3.2 vs 8.5);
    ///   closest-hit streams are within noise of packets. So: streams for non-robust
    ///   occlusion only.
    /// - `coherent: false`. The coherent flag made streams 2.5× slower (3.9 vs 9.8).
    /// - `robust: true` still. On the bake's own rays neither mode leaks (0 in 3.3M rays per
    ///   query, the bench's agreement rows); the flag is for rays through edges and vertices
    ///   (above), which the watertightness contract covers.
    /// - `quality: Medium` still: High measured +3–9% in one loaded run, not re-checked.
    fn default() -> Self {
        EmbreeOptions {
            quality: BuildQuality::Medium,
            robust: true,
            packet_width: DEFAULT_PACKET_WIDTH,
            api: Api::Auto,
            coherent: false,
        }
    }
}

/// The default packet width (`None` = automatic).
pub const DEFAULT_PACKET_WIDTH: Option<usize> = None;
