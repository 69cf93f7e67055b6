//! Confinement of the external files a scene refers to (glTF buffers and images, OBJ `mtllib`
//! and texture maps): scenes come from strangers, so a reference must not reach any file the
//! user did not hand over.
//!
//! The rule, checked by [`Resources::read`] for every reference:
//! - a URI resolves relative to the scene file's folder; `file://` URIs (empty or `localhost`
//!   authority) name an absolute path; every other scheme is refused (`data:` URIs are the
//!   caller's, they name no file);
//! - the resolved path, both as written (`..` removed lexically) and after following every
//!   symlink (canonicalised), must lie inside the scene file's folder tree or inside a root the
//!   user trusts (`--allow-path DIR`);
//! - only regular files are read (no devices, FIFOs, sockets, directories), and never more than
//!   the number of bytes the scene declares for the resource.
//!
//! May use: `error`.

use crate::error::{Error, Result};
use std::io::Read;
use std::path::{Component, Path, PathBuf};

/// The folders a scene's references may reach, and the scene they belong to (for messages).
#[derive(Clone, Debug)]
pub struct Resources {
    scene: PathBuf,
    /// Absolute, lexically normalised roots (scene folder first) and their canonical forms.
    roots: Vec<(PathBuf, Option<PathBuf>)>,
}

impl Resources {
    /// The references of `scene` may reach its folder and every directory of `allow`.
    pub fn new(scene: &Path, allow: &[PathBuf]) -> Resources {
        let folder = match scene.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let roots = std::iter::once(&folder)
            .chain(allow)
            .map(|r| {
                let abs = absolute(r);
                let canon = std::fs::canonicalize(&abs).ok();
                (abs, canon)
            })
            .collect();
        Resources {
            scene: scene.to_path_buf(),
            roots,
        }
    }

    /// A scene held only in memory (fuzzing, tests): no reference resolves.
    pub fn none(scene: &Path) -> Resources {
        Resources {
            scene: scene.to_path_buf(),
            roots: Vec::new(),
        }
    }

    fn refuse(&self, uri: &str, rule: impl std::fmt::Display) -> Error {
        Error::parse(
            &self.scene,
            None,
            format!("refused to read the resource '{uri}': {rule}"),
        )
    }

    /// Where `uri` points, if the rule allows it (see the module docs); the file is not opened.
    pub fn resolve(&self, uri: &str) -> Result<PathBuf> {
        let written = match scheme(uri) {
            Some(s) if s.eq_ignore_ascii_case("file") => {
                let rest = &uri[s.len() + 1..];
                let path = match rest.strip_prefix("//") {
                    Some(after) => {
                        let (host, path) = after.split_at(after.find('/').unwrap_or(after.len()));
                        if !(host.is_empty() || host.eq_ignore_ascii_case("localhost")) {
                            return Err(self.refuse(
                                uri,
                                format!("file:// URIs must name a local file, not host '{host}'"),
                            ));
                        }
                        path
                    }
                    None => rest,
                };
                PathBuf::from(percent_decode(path))
            }
            Some(s) => {
                return Err(self.refuse(
                    uri,
                    format!(
                        "the URI scheme '{s}:' is not allowed; only files inside the scene's folder are read (relative paths or file://)"
                    ),
                ));
            }
            None => PathBuf::from(percent_decode(uri)),
        };
        if written.as_os_str().is_empty() {
            return Err(self.refuse(uri, "the URI is empty"));
        }
        let Some((folder, _)) = self.roots.first() else {
            return Err(self.refuse(
                uri,
                "the scene was given as bytes, without a folder its resources could lie in",
            ));
        };
        let joined = normalise(&folder.join(&written));
        let outside = |p: &Path, canonical: bool| {
            !self.roots.iter().any(|(abs, canon)| {
                if canonical {
                    canon.as_deref().is_some_and(|c| p.starts_with(c))
                } else {
                    p.starts_with(abs)
                }
            })
        };
        if outside(&joined, false) {
            return Err(self.refuse(
                uri,
                format!(
                    "{} lies outside the scene's folder {} (resources must stay inside it; --allow-path DIR trusts another folder)",
                    joined.display(),
                    folder.display()
                ),
            ));
        }
        let canon = std::fs::canonicalize(&joined).map_err(|e| Error::io(&joined, e))?;
        if outside(&canon, true) {
            return Err(self.refuse(
                uri,
                format!(
                    "{} leads outside the scene's folder {} through a symlink (to {}); resources must stay inside it (--allow-path DIR trusts another folder)",
                    joined.display(),
                    folder.display(),
                    canon.display()
                ),
            ));
        }
        Ok(canon)
    }

    /// Read the resource `uri` names, at most `max_len` bytes (what the scene declares):
    /// `None` reads the whole file. Refused as [`Resources::resolve`] says, and for anything
    /// but a regular file.
    pub fn read(&self, uri: &str, max_len: Option<u64>) -> Result<Vec<u8>> {
        let path = self.resolve(uri)?;
        let not_regular = || {
            self.refuse(
                uri,
                format!(
                    "{} is not a regular file (devices, FIFOs, sockets and directories are never read)",
                    path.display()
                ),
            )
        };
        let meta = std::fs::metadata(&path).map_err(|e| Error::io(&path, e))?;
        if !meta.is_file() {
            return Err(not_regular());
        }
        let mut open = std::fs::OpenOptions::new();
        open.read(true);
        #[cfg(target_os = "linux")]
        {
            use std::os::unix::fs::OpenOptionsExt;
            // O_NONBLOCK: a FIFO swapped in after the check above must not block the open.
            open.custom_flags(0o4000);
        }
        let file = open.open(&path).map_err(|e| Error::io(&path, e))?;
        // The open file itself, not the name, decides (the name may have changed meanwhile).
        let meta = file.metadata().map_err(|e| Error::io(&path, e))?;
        if !meta.is_file() {
            return Err(not_regular());
        }
        let len = max_len.map_or(meta.len(), |m| m.min(meta.len()));
        let mut out = Vec::new();
        out.try_reserve_exact(len as usize)
            .map_err(|_| self.refuse(uri, format!("{len} bytes do not fit in memory")))?;
        file.take(len)
            .read_to_end(&mut out)
            .map_err(|e| Error::io(&path, e))?;
        Ok(out)
    }
}

/// The scheme of `uri` (RFC 3986: a letter, then letters, digits, `+`, `-`, `.`, then `:`).
pub fn scheme(uri: &str) -> Option<&str> {
    let colon = uri.find(':')?;
    let s = &uri[..colon];
    let mut chars = s.chars();
    let first = chars.next()?;
    (first.is_ascii_alphabetic()
        && chars.all(|c| c.is_ascii_alphanumeric() || matches!(c, '+' | '-' | '.')))
    .then_some(s)
}

fn absolute(p: &Path) -> PathBuf {
    let abs = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir()
            .map(|d| d.join(p))
            .unwrap_or_else(|_| p.to_path_buf())
    };
    normalise(&abs)
}

/// `.` and `..` removed without touching the filesystem (`..` at the root stays at the root).
fn normalise(p: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            other => out.push(other),
        }
    }
    out
}

/// `%XX` escapes decoded (URIs in glTF are percent-encoded); invalid escapes stay as written.
pub fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let hex = |c: u8| (c as char).to_digit(16).map(|d| d as u8);
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%'
            && i + 2 < b.len()
            && let (Some(h), Some(l)) = (hex(b[i + 1]), hex(b[i + 2]))
        {
            out.push(h * 16 + l);
            i += 3;
            continue;
        }
        out.push(b[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schemes_are_recognised_and_relative_paths_have_none() {
        assert_eq!(scheme("http://x/y"), Some("http"));
        assert_eq!(scheme("file:///a"), Some("file"));
        assert_eq!(scheme("a+b.c-d:x"), Some("a+b.c-d"));
        assert_eq!(scheme("mesh.bin"), None);
        assert_eq!(scheme("dir/a:b.bin"), None);
        assert_eq!(scheme(":x"), None);
    }

    #[test]
    fn percent_escapes_decode_and_the_last_two_characters_count() {
        assert_eq!(percent_decode("a%20b"), "a b");
        assert_eq!(percent_decode("a%2"), "a%2");
        assert_eq!(percent_decode("%41%42"), "AB");
        assert_eq!(percent_decode("%zz"), "%zz");
    }

    #[test]
    fn dot_dot_is_removed_lexically() {
        assert_eq!(
            normalise(Path::new("/a/b/../c/./d")),
            PathBuf::from("/a/c/d")
        );
        assert_eq!(normalise(Path::new("/../x")), PathBuf::from("/x"));
    }

    #[test]
    fn an_in_memory_scene_reaches_no_file() {
        let r = Resources::none(Path::new("<fuzz>.gltf"));
        assert!(r.read("x.bin", None).is_err());
    }
}
