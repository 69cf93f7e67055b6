//! The library's typed errors. Every message names the file (and the line where known) so a
//! user can act on it without a backtrace; the CLI prints them and exits non-zero.

use std::path::{Path, PathBuf};

/// Everything the library can fail with.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The file could not be opened or read. The cause is part of the message, not a
    /// `source`, so `{:#}` chains (anyhow) do not print it twice.
    #[error("{}: {cause}", path.display())]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    /// The file was read but its content is not acceptable.
    #[error("{}{}: {message}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
    Parse {
        path: PathBuf,
        line: Option<usize>,
        message: String,
    },
    /// A parameter is out of range. `param` is the library's name for it (a field of
    /// [`BakeParams`](crate::baked::BakeParams) or an argument), never a command-line flag:
    /// the CLI maps names to flags. Displayed as `param reason`.
    #[error("{param} {reason}")]
    Invalid { param: &'static str, reason: String },
    /// Data handed to a function does not fit together (lengths, layouts).
    #[error("{0}")]
    InvalidArgument(String),
    /// A result could not be encoded into `format` for `path`.
    #[error("{}: cannot encode {format}: {reason}", path.display())]
    Encode {
        path: PathBuf,
        format: &'static str,
        reason: String,
    },
    /// `path` was made from another version of an input (a scene that changed since).
    #[error("{}: {what} changed since it was written (hash {found}, it has {expected}); bake it again", path.display())]
    Stale {
        path: PathBuf,
        /// What changed, e.g. `the scene /x/y.obj`.
        what: String,
        expected: String,
        found: String,
    },
    /// The worker threads could not be started.
    #[error("cannot start {threads} worker threads: {cause}")]
    ThreadPool { threads: usize, cause: String },
    /// The Embree backend is missing from this build or failed.
    #[error("embree: {0}")]
    Embree(String),

    /// A backend that exists but is not compiled into this build (e.g. Embree without the
    /// `embree` feature or without the library at build time).
    #[error("this build of obscurance has no {backend} backend: {how_to_get}")]
    Unavailable {
        backend: &'static str,
        how_to_get: &'static str,
    },
    /// The bake was cancelled (Ctrl-C); no output was written.
    #[error("cancelled")]
    Cancelled,
}

impl Error {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Error::Io {
            path: path.to_path_buf(),
            cause: source,
        }
    }

    /// [`Error::Invalid`].
    pub fn invalid(param: &'static str, reason: impl Into<String>) -> Self {
        Error::Invalid {
            param,
            reason: reason.into(),
        }
    }

    pub fn parse(path: &Path, line: Option<usize>, message: impl Into<String>) -> Self {
        Error::Parse {
            path: path.to_path_buf(),
            line,
            message: message.into(),
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
