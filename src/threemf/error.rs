//! Errors reading and writing a 3MF, each naming the file, the entry and the place.

use std::path::{Path, PathBuf};

use super::model::ModelParseError;
use super::orca_rules::OrcaRuleError;

/// An error reading or writing a 3MF, naming the file, the entry and the place.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ThreeMfError {
    /// The file could not be opened or read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is not a zip archive.
    #[error("{path}: {detail}")]
    NotZip {
        /// The file.
        path: PathBuf,
        /// What was found.
        detail: String,
    },
    /// A zip-level problem with one entry.
    #[error("{path}: {entry}: {detail}")]
    Zip {
        /// The file.
        path: PathBuf,
        /// The entry.
        entry: String,
        /// What is wrong.
        detail: String,
    },
    /// An entry name that could escape a folder when extracted.
    #[error("{path}: entry \"{entry}\" {why}; refusing an archive with unsafe names")]
    UnsafeName {
        /// The file.
        path: PathBuf,
        /// The entry name as stored.
        entry: String,
        /// What makes it unsafe.
        why: &'static str,
    },
    /// An entry (or the archive) decompresses to more than the caps allow.
    #[error("{path}: {entry}: {what} exceeds the limit of {limit}; this looks like a zip bomb, not a 3MF project")]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// The entry.
        entry: String,
        /// The size found.
        what: String,
        /// The cap.
        limit: String,
    },
    /// The archive has no 3MF model part.
    #[error("{path}: no 3D model in the archive ({detail}); this zip is not a 3MF project")]
    NoModel {
        /// The file.
        path: PathBuf,
        /// What was looked for.
        detail: String,
    },
    /// Malformed XML or 3MF structure in an entry.
    #[error("{path}: {entry}: line {line}: {message}")]
    Xml {
        /// The file.
        path: PathBuf,
        /// The entry.
        entry: String,
        /// 1-based line (0 when unknown).
        line: usize,
        /// What is wrong and what to do.
        message: String,
    },
    /// A malformed existing layer-height profile.
    #[error("{path}: {entry}: line {line}: {message}")]
    Profile {
        /// The file.
        path: PathBuf,
        /// The entry.
        entry: String,
        /// 1-based line.
        line: usize,
        /// What is wrong and what to do.
        message: String,
    },
    /// A mesh file (STL/OBJ) given where a model was expected could not be read.
    #[error(transparent)]
    Mesh(#[from] crate::mesh::MeshError),
    /// The project holds no object, or more than one where one was needed.
    #[error("{path}: {message}")]
    Objects {
        /// The file.
        path: PathBuf,
        /// What was found and what to do.
        message: String,
    },
    /// A profile breaks a rule of the slicer that would read it, which would
    /// drop it without a word; nothing was written.
    #[error("{path}: object {index} ({name}): {rule}")]
    SlicerRule {
        /// The project.
        path: PathBuf,
        /// The object's 1-based slicer index.
        index: usize,
        /// The object's name.
        name: String,
        /// The rule and what to do.
        rule: Box<OrcaRuleError>,
    },
    /// The output could not be written (the input is untouched).
    #[error("{path}: cannot write: {detail}")]
    Write {
        /// The output file.
        path: PathBuf,
        /// What failed.
        detail: String,
    },
}

pub(super) fn xml_err(path: &Path, entry: &str, e: ModelParseError) -> ThreeMfError {
    ThreeMfError::Xml {
        path: path.to_path_buf(),
        entry: entry.to_string(),
        line: e.line,
        message: e.message,
    }
}
