//! Writing results in users' formats. Every file is written to a temporary sibling and renamed
//! into place, so a failed or cancelled run never leaves a partial file.
//!
//! Writers over plain data: a new format is one file here plus one entry in
//! [`crate::job::WRITERS`].
//!
//! May use: `error`, `scene` (the mesh the outputs describe), `patch` (the layout) and `model`
//! (estimates, counters); never `bake` or `job`.

pub mod cache;
pub mod decimal;
pub mod exr;
pub mod glb;
pub mod lightmap;
pub mod outdir;
pub mod png;
pub mod probe;
pub mod report;
pub mod vertices;
pub mod viewer;

use crate::error::{Error, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Write `bytes` to `path` atomically: a temporary file in the same directory, then a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |f| f.write_all(bytes))
}

/// [`write_atomic`] of what `fill` writes into the temporary file (for a writer that streams or
/// computes while it writes): synced, then renamed into place; on any error removed.
pub fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut std::fs::File) -> std::io::Result<()>,
) -> Result<()> {
    let tmp = temp_path(path);
    let res = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        fill(&mut f)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    res.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path, e)
    })
}

fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}
