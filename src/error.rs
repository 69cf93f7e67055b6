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
    /// A parameter or option is out of range.
    #[error("{0}")]
    InvalidArgument(String),
    /// The Embree backend is missing from this build or failed.
    #[error("embree: {0}")]
    Embree(String),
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

    pub fn parse(path: &Path, line: Option<usize>, message: impl Into<String>) -> Self {
        Error::Parse {
            path: path.to_path_buf(),
            line,
            message: message.into(),
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
