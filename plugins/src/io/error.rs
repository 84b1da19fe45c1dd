//! The error type of every reader and writer in [`crate::io`].

use std::fmt;
use std::path::PathBuf;

/// Where in a file a problem was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum At {
    /// Nowhere in particular (the file as a whole).
    File,
    /// A 1-based line number (header lines, text data).
    Line(usize),
    /// A byte offset from the start of the file.
    Byte(usize),
}

impl fmt::Display for At {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            At::File => Ok(()),
            At::Line(n) => write!(f, " line {n}:"),
            At::Byte(n) => write!(f, " byte {n}:"),
        }
    }
}

/// A failure to read, parse or write a point-cloud file.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// The operating system refused to read or write the file.
    #[error("{}: {source}", path.display())]
    Os {
        /// The file concerned.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The file's content is malformed or lies about its size.
    #[error("{file}:{at} {message}")]
    Malformed {
        /// The file name given to the parser.
        file: String,
        /// Where the problem is.
        at: At,
        /// What was found and what was expected.
        message: String,
    },
    /// The request cannot be carried out (unknown output extension, inconsistent cloud).
    #[error("{file}: {message}")]
    Unsupported {
        /// The file name concerned.
        file: String,
        /// What is not supported.
        message: String,
    },
}

impl IoError {
    /// A [`IoError::Malformed`] error.
    pub(crate) fn malformed(file: &str, at: At, message: impl Into<String>) -> IoError {
        IoError::Malformed {
            file: file.to_string(),
            at,
            message: message.into(),
        }
    }

    /// An [`IoError::Os`] error for `path`.
    pub(crate) fn os(path: &std::path::Path, source: std::io::Error) -> IoError {
        IoError::Os {
            path: path.to_path_buf(),
            source,
        }
    }

    /// An [`IoError::Unsupported`] error.
    pub(crate) fn unsupported(file: &str, message: impl Into<String>) -> IoError {
        IoError::Unsupported {
            file: file.to_string(),
            message: message.into(),
        }
    }
}
