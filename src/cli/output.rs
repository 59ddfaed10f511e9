//! Where a command's printed data goes: stdout, or with `-o FILE` a file
//! written whole through a temporary file and a rename, so a failed run never
//! leaves half a file.

use std::io::{BufWriter, StdoutLock, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;

/// Stdout, or the bytes for an `-o` file.
pub enum Output {
    Stdout(BufWriter<StdoutLock<'static>>),
    File(PathBuf, Vec<u8>),
}

impl Output {
    pub fn new(path: Option<&Path>) -> Output {
        match path {
            Some(p) => Output::File(p.to_path_buf(), Vec::new()),
            None => Output::Stdout(BufWriter::new(std::io::stdout().lock())),
        }
    }

    /// Flushes stdout, or writes the file.
    pub fn finish(self) -> anyhow::Result<()> {
        match self {
            Output::Stdout(mut w) => Ok(w.flush()?),
            Output::File(path, bytes) => write_file(&path, &bytes),
        }
    }
}

impl Write for Output {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match self {
            Output::Stdout(w) => w.write(buf),
            Output::File(_, v) => v.write(buf),
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        match self {
            Output::Stdout(w) => w.flush(),
            Output::File(..) => Ok(()),
        }
    }
}

/// Writes `bytes` to `path` through a temporary file and a rename.
pub fn write_file(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    varilayer::gcode::write_atomically(path, path, |w| {
        w.write_all(bytes)
            .map_err(|source| varilayer::gcode::GcodeError::Io {
                path: path.to_path_buf(),
                source,
            })
    })
    .with_context(|| format!("writing {}", path.display()))
}

/// A CSV field, quoted when it holds a comma, a quote or a line break (RFC 4180).
pub fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}
