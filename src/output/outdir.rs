//! The output directory as a transaction: nothing lost, nothing stale.
//!
//! A command writes into a staging directory beside OUT ([`Staged::begin`]); only when it has
//! succeeded are the files moved into OUT ([`Staged::commit`]), which is created then if it did
//! not exist. A failed or cancelled command drops the staging directory and every directory it
//! created, so OUT is left exactly as it was. On commit, files of our own set (the names in the
//! earlier `report.json`'s `outputs`, [`OWN_FILES`] and their pages [`is_own_page`]) that this run did not write are
//! removed, so a bake of another mode leaves no stale results beside the new ones; other files
//! in OUT are never touched. The names removed are added to the new report.json as
//! `stale_removed`.
//!
//! May use: `error`, `output::write_atomic`.

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// Every file name a bake, relight or merge may write into its output directory.
pub const OWN_FILES: &[&str] = &[
    "lightmap.exr",
    "lightmap.png",
    "lightmap-lit.png",
    "render.png",
    "render-lit.png",
    "scene.glb",
    "vertices.csv",
    "vertices.ply",
    "obscurance.cache",
    "report.json",
];

/// The files of [`OWN_FILES`] that a multi-page lightmap writes once per page K as
/// `stem-K.ext` (`lightmap-0.exr`, `lightmap-lit-1.png`, …); those names are ours too.
pub const OWN_PAGED_FILES: &[&str] = &["lightmap.exr", "lightmap.png", "lightmap-lit.png"];

/// Whether `name` is a page file of [`OWN_PAGED_FILES`]: `stem-K.ext`, K decimal digits.
pub fn is_own_page(name: &str) -> bool {
    OWN_PAGED_FILES.iter().any(|f| {
        let Some((stem, ext)) = f.rsplit_once('.') else {
            return false;
        };
        name.strip_suffix(ext)
            .and_then(|n| n.strip_suffix('.'))
            .and_then(|n| n.strip_prefix(stem))
            .and_then(|n| n.strip_prefix('-'))
            .is_some_and(|k| !k.is_empty() && k.bytes().all(|b| b.is_ascii_digit()))
    })
}

/// Why `out` cannot be an output directory, checked without creating anything: it is a file,
/// or its nearest existing ancestor is not a writable directory.
pub fn check(out: &Path) -> Result<()> {
    if out.exists() && !out.is_dir() {
        return Err(Error::InvalidArgument(format!(
            "-o {}: this is an existing file, not a directory; the outputs are several files, so give a directory (new or existing)",
            out.display()
        )));
    }
    let mut probe_dir = out.to_path_buf();
    while !probe_dir.exists() {
        match probe_dir.parent() {
            Some(p) if !p.as_os_str().is_empty() => probe_dir = p.to_path_buf(),
            _ => {
                probe_dir = PathBuf::from(".");
                break;
            }
        }
    }
    if !probe_dir.is_dir() {
        return Err(Error::InvalidArgument(format!(
            "-o {}: {} is a file, so the output directory cannot be created",
            out.display(),
            probe_dir.display()
        )));
    }
    let probe = probe_dir.join(format!(".obscurance-write-test.{}", std::process::id()));
    std::fs::write(&probe, b"").map_err(|e| Error::io(&probe_dir, e))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// A staging directory for one command's outputs into `out`. Dropped without
/// [`Staged::commit`], it removes itself and every directory it created.
#[derive(Debug)]
pub struct Staged {
    out: PathBuf,
    stage: PathBuf,
    /// Directories created for the staging area (OUT's missing ancestors), outermost first.
    created: Vec<PathBuf>,
    done: bool,
}

impl Staged {
    /// Check `out` ([`check`]) and create the staging directory beside it.
    pub fn begin(out: &Path) -> Result<Staged> {
        check(out)?;
        let name = out
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "out".into());
        let parent = match out.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let mut created = Vec::new();
        let mut missing = Vec::new();
        let mut p = parent.clone();
        while !p.exists() {
            missing.push(p.clone());
            match p.parent() {
                Some(q) if !q.as_os_str().is_empty() => p = q.to_path_buf(),
                _ => break,
            }
        }
        let mut staged = Staged {
            out: out.to_path_buf(),
            stage: parent.join(format!(".{name}.obscurance-staging.{}", std::process::id())),
            created: Vec::new(),
            done: false,
        };
        for d in missing.into_iter().rev() {
            std::fs::create_dir(&d).map_err(|e| Error::io(&d, e))?;
            created.push(d);
            staged.created = created.clone();
        }
        if staged.stage.exists() {
            // Left by an earlier run of this process id that was killed: ours to clear.
            let _ = std::fs::remove_dir_all(&staged.stage);
        }
        std::fs::create_dir(&staged.stage).map_err(|e| Error::io(&staged.stage, e))?;
        Ok(staged)
    }

    /// Where the command writes.
    pub fn path(&self) -> &Path {
        &self.stage
    }

    /// Move the files `written` (names relative to the staging directory) into OUT, creating
    /// it if needed; then remove the stale files of our own set. Returns the names removed.
    pub fn commit(mut self, written: &[String]) -> Result<Vec<String>> {
        let previous = previous_outputs(&self.out);
        if !self.out.exists() {
            std::fs::create_dir(&self.out).map_err(|e| Error::io(&self.out, e))?;
        }
        // report.json last: it describes the others.
        let mut order: Vec<&String> = written.iter().filter(|n| *n != "report.json").collect();
        order.extend(written.iter().filter(|n| *n == "report.json"));
        for name in order {
            let from = self.stage.join(name);
            if from.is_file() {
                let to = self.out.join(name);
                std::fs::rename(&from, &to).map_err(|e| Error::io(&to, e))?;
            }
        }
        let mut removed = Vec::new();
        // Page files of an earlier multi-page bake, found by name even without its report.
        let pages: Vec<String> = std::fs::read_dir(&self.out)
            .into_iter()
            .flatten()
            .filter_map(|e| e.ok()?.file_name().into_string().ok())
            .filter(|n| is_own_page(n))
            .collect();
        for name in previous
            .iter()
            .map(String::as_str)
            .chain(OWN_FILES.iter().copied())
            .chain(pages.iter().map(String::as_str))
        {
            if written.iter().any(|w| w == name) || removed.iter().any(|r| r == name) {
                continue;
            }
            let p = self.out.join(name);
            let is_file = std::fs::symlink_metadata(&p).is_ok_and(|m| m.is_file());
            if is_file && std::fs::remove_file(&p).is_ok() {
                removed.push(name.to_string());
            }
        }
        if !removed.is_empty() {
            note_removed(&self.out.join("report.json"), &removed)?;
        }
        self.done = true;
        let _ = std::fs::remove_dir_all(&self.stage);
        Ok(removed)
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.stage);
        if !self.done {
            for d in self.created.iter().rev() {
                // Only if still empty: never remove what someone else put there meanwhile.
                let _ = std::fs::remove_dir(d);
            }
        }
    }
}

/// The `outputs` of the report.json an earlier run left in `out`: plain file names only (a
/// report is a file like any other; a name with a path in it is not ours to delete).
fn previous_outputs(out: &Path) -> Vec<String> {
    let Ok(bytes) = std::fs::read(out.join("report.json")) else {
        return Vec::new();
    };
    let Ok(v) = serde_json::from_slice::<serde_json::Value>(&bytes) else {
        return Vec::new();
    };
    v.get("outputs")
        .and_then(|o| o.as_array())
        .map(|a| {
            a.iter()
                .filter_map(|s| s.as_str())
                .filter(|s| {
                    !s.is_empty()
                        && *s != "."
                        && *s != ".."
                        && !s.contains('/')
                        && !s.contains('\\')
                })
                .map(String::from)
                .collect()
        })
        .unwrap_or_default()
}

/// Add `stale_removed` to the report just committed.
fn note_removed(report: &Path, removed: &[String]) -> Result<()> {
    let Ok(bytes) = std::fs::read(report) else {
        return Ok(());
    };
    let Ok(mut v) = serde_json::from_slice::<serde_json::Value>(&bytes) else {
        return Ok(());
    };
    if let Some(o) = v.as_object_mut() {
        o.insert("stale_removed".into(), serde_json::json!(removed));
    }
    let text =
        serde_json::to_string_pretty(&v).map_err(|e| Error::parse(report, None, e.to_string()))?;
    super::write_atomic(report, text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::is_own_page;

    #[test]
    fn page_files_of_a_multi_page_lightmap_are_ours() {
        for n in ["lightmap-0.exr", "lightmap-12.png", "lightmap-lit-3.png"] {
            assert!(is_own_page(n), "{n}");
        }
        for n in [
            "lightmap.exr",
            "lightmap-.png",
            "lightmap-x.png",
            "notes-0.png",
            "lightmap-0.exr.bak",
            "lightmap-lit.png",
        ] {
            assert!(!is_own_page(n), "{n}");
        }
    }
}
