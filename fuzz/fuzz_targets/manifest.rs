#![no_main]
use obscurance::job::shard::{parse_manifest, shard_ranges};
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(m) = parse_manifest(std::path::Path::new("shard-0-of-1.json"), data) {
        // What the merge computes from a manifest before comparing it with the others.
        let total = usize::try_from(m.patches_total).unwrap_or(usize::MAX);
        let _ = shard_ranges(total, m.tile_size, m.shard.count);
    }
});
