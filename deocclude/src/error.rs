//! The library's error type: every variant that touches a file names it, so a user sees
//! which artefact is at fault in a one-line message.

use std::path::{Path, PathBuf};

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    // The cause is part of the message and deliberately not a `#[source]`: binaries print
    // `{:#}`, which would repeat it.
    #[error("{}: {cause}", path.display())]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    /// A file exists but its content is not what the contract says.
    #[error("{}: {msg}", path.display())]
    Format { path: PathBuf, msg: String },
    /// A path inside a manifest or a glTF file that would leave its folder.
    #[error("{}: refusing path {found:?}: {why}", path.display())]
    UnsafePath {
        path: PathBuf,
        found: String,
        why: &'static str,
    },
    /// A limit that protects the machine (pixels, buffer sizes) was exceeded.
    #[error("{}: {what} exceeds the limit ({value} > {limit})", path.display())]
    Limit {
        path: PathBuf,
        what: &'static str,
        value: u64,
        limit: u64,
    },
    /// Bad parameters or inconsistent inputs that are not tied to one file.
    #[error("{0}")]
    Invalid(String),
}

impl Error {
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.as_ref().to_path_buf(),
            cause: source,
        }
    }

    pub fn format(path: impl AsRef<Path>, msg: impl std::fmt::Display) -> Self {
        Error::Format {
            path: path.as_ref().to_path_buf(),
            msg: msg.to_string(),
        }
    }

    pub fn invalid(msg: impl std::fmt::Display) -> Self {
        Error::Invalid(msg.to_string())
    }
}
