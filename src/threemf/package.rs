//! The 3MF container: a zip archive read with caps against zip bombs and unsafe
//! names, and rewritten as a pass-through where every untouched entry is a raw
//! copy (same compressed bytes, CRC, time and order) and only the entries
//! varilayer owns are new or replaced.
//!
//! The output is written to a temporary file in the destination's directory and
//! renamed over the destination only once it is complete and synced, so the
//! input is never damaged, even if the process is killed mid-write.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, Read, Seek, Write};
use std::path::{Path, PathBuf};

use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, DateTime, ZipArchive, ZipWriter};

use super::ThreeMfError;

/// Caps on what a 3MF may decompress to. The defaults allow the largest real
/// projects (a 225k-facet Benchy is 18 MB of model XML) with room to spare and
/// stop a zip bomb long before it fills memory.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Largest decompressed size of one entry, bytes.
    pub max_entry_bytes: u64,
    /// Largest decompressed size of all entries read, bytes.
    pub max_total_bytes: u64,
    /// Most entries in the archive.
    pub max_entries: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_entry_bytes: 1 << 30,
            max_total_bytes: 4 << 30,
            max_entries: 100_000,
        }
    }
}

/// One entry's directory data.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EntryInfo {
    /// The name as stored, `\` replaced by `/`.
    pub name: String,
    /// Declared decompressed size, bytes.
    pub size: u64,
    /// Stored (compressed) size, bytes.
    pub compressed_size: u64,
    /// CRC-32 of the decompressed data.
    pub crc32: u32,
    /// True for directory entries.
    pub is_dir: bool,
}

/// An open 3MF archive.
pub struct Package {
    path: PathBuf,
    archive: ZipArchive<BufReader<File>>,
    entries: Vec<EntryInfo>,
    by_name: HashMap<String, usize>,
    limits: Limits,
    read_total: u64,
}

/// Normalises an entry name for lookups: `\` → `/`, no leading `/`, lower
/// case (slicers match names case-insensitively).
pub fn name_key(name: &str) -> String {
    name.replace('\\', "/")
        .trim_start_matches('/')
        .to_ascii_lowercase()
}

/// Why an entry name is unsafe (`..` components, absolute paths, drive letters,
/// NUL bytes), or `None` when it is fine.
pub fn unsafe_name(name: &str) -> Option<&'static str> {
    let n = name.replace('\\', "/");
    if n.contains('\0') {
        return Some("contains a NUL byte");
    }
    if n.starts_with('/') {
        return Some("is an absolute path");
    }
    if n.len() >= 2 && n.as_bytes()[1] == b':' {
        return Some("starts with a drive letter");
    }
    if n.split('/').any(|c| c == "..") {
        return Some("contains a `..` component");
    }
    None
}

/// True when the file starts with a zip signature, as every 3MF project
/// does (the content decides, not the name); false when it cannot be read.
pub fn is_zip_file(path: &Path) -> bool {
    let mut magic = [0u8; 2];
    File::open(path)
        .and_then(|mut f| f.read_exact(&mut magic))
        .is_ok()
        && &magic == b"PK"
}

impl Package {
    /// Opens an archive with the default [`Limits`].
    pub fn open(path: &Path) -> Result<Package, ThreeMfError> {
        Package::open_with(path, Limits::default())
    }

    /// Opens an archive and checks every entry's name and declared size.
    pub fn open_with(path: &Path, limits: Limits) -> Result<Package, ThreeMfError> {
        let file = File::open(path).map_err(|source| ThreeMfError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut magic = [0u8; 4];
        let n = (&file).read(&mut magic).unwrap_or(0);
        if n < 4 || &magic[..2] != b"PK" {
            return Err(ThreeMfError::NotZip {
                path: path.to_path_buf(),
                detail: format!(
                    "the file does not start with a zip signature (first bytes {:02x?}); a 3MF is a zip archive, export the project again",
                    &magic[..n]
                ),
            });
        }
        let mut file = file;
        file.rewind().map_err(|source| ThreeMfError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut archive =
            ZipArchive::new(BufReader::new(file)).map_err(|e| ThreeMfError::NotZip {
                path: path.to_path_buf(),
                detail: format!(
                    "not a readable zip archive ({e}); the file is damaged or truncated"
                ),
            })?;
        if archive.len() > limits.max_entries {
            return Err(ThreeMfError::TooLarge {
                path: path.to_path_buf(),
                entry: "(archive)".into(),
                what: format!("{} entries", archive.len()),
                limit: format!("{} entries", limits.max_entries),
            });
        }
        let mut entries = Vec::with_capacity(archive.len());
        let mut by_name = HashMap::new();
        for i in 0..archive.len() {
            let f = archive.by_index_raw(i).map_err(|e| ThreeMfError::Zip {
                path: path.to_path_buf(),
                entry: format!("entry #{}", i + 1),
                detail: e.to_string(),
            })?;
            let raw = String::from_utf8_lossy(f.name_raw()).into_owned();
            if let Some(why) = unsafe_name(&raw) {
                return Err(ThreeMfError::UnsafeName {
                    path: path.to_path_buf(),
                    entry: raw,
                    why,
                });
            }
            let info = EntryInfo {
                name: raw.replace('\\', "/"),
                size: f.size(),
                compressed_size: f.compressed_size(),
                crc32: f.crc32(),
                is_dir: f.is_dir(),
            };
            if info.size > limits.max_entry_bytes {
                return Err(ThreeMfError::TooLarge {
                    path: path.to_path_buf(),
                    entry: info.name,
                    what: format!("{} bytes decompressed", info.size),
                    limit: format!("{} bytes per entry", limits.max_entry_bytes),
                });
            }
            let key = name_key(&info.name);
            if by_name.insert(key, i).is_some() {
                return Err(ThreeMfError::Zip {
                    path: path.to_path_buf(),
                    entry: info.name,
                    detail: "the archive holds two entries with this name; slicers would read either, so the project is ambiguous".into(),
                });
            }
            entries.push(info);
        }
        Ok(Package {
            path: path.to_path_buf(),
            archive,
            entries,
            by_name,
            limits,
            read_total: 0,
        })
    }

    /// The archive's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Entries in archive order.
    pub fn entries(&self) -> &[EntryInfo] {
        &self.entries
    }

    /// The stored name of the entry matching `name` (case-insensitive, `\` or `/`).
    pub fn find(&self, name: &str) -> Option<&str> {
        self.by_name
            .get(&name_key(name))
            .map(|&i| self.entries[i].name.as_str())
    }

    /// Reads an entry's decompressed bytes, enforcing the caps on the bytes
    /// actually produced (a declared size can lie). `Ok(None)` when absent.
    pub fn read(&mut self, name: &str) -> Result<Option<Vec<u8>>, ThreeMfError> {
        let Some(&i) = self.by_name.get(&name_key(name)) else {
            return Ok(None);
        };
        let entry = self.entries[i].name.clone();
        let zerr = |detail: String| ThreeMfError::Zip {
            path: self.path.clone(),
            entry: entry.clone(),
            detail,
        };
        let remaining_total = self.limits.max_total_bytes.saturating_sub(self.read_total);
        let cap = self.limits.max_entry_bytes.min(remaining_total);
        let f = self.archive.by_index(i).map_err(|e| zerr(e.to_string()))?;
        let declared = f.size();
        let mut buf = Vec::with_capacity(declared.min(cap).min(256 << 20) as usize);
        let n = f
            .take(cap + 1)
            .read_to_end(&mut buf)
            .map_err(|e| zerr(format!("cannot decompress: {e}")))?;
        if n as u64 > cap {
            let limit = if cap == self.limits.max_entry_bytes {
                format!("{} bytes per entry", self.limits.max_entry_bytes)
            } else {
                format!("{} bytes in total", self.limits.max_total_bytes)
            };
            return Err(ThreeMfError::TooLarge {
                path: self.path.clone(),
                entry,
                what: format!("more than {cap} bytes decompressed (declared {declared})"),
                limit,
            });
        }
        self.read_total += n as u64;
        Ok(Some(buf))
    }

    /// Reads an entry as UTF-8 text (a BOM is dropped).
    pub fn read_text(&mut self, name: &str) -> Result<Option<String>, ThreeMfError> {
        let Some(bytes) = self.read(name)? else {
            return Ok(None);
        };
        let entry = self.find(name).unwrap_or(name).to_string();
        let text = String::from_utf8(bytes).map_err(|e| ThreeMfError::Xml {
            path: self.path.clone(),
            entry,
            line: 0,
            message: format!(
                "byte {}: not UTF-8 text; re-save the project in the slicer",
                e.utf8_error().valid_up_to()
            ),
        })?;
        Ok(Some(match text.strip_prefix('\u{feff}') {
            Some(t) => t.to_string(),
            None => text,
        }))
    }

    /// The modification time of an entry, if recorded.
    fn modified(&mut self, i: usize) -> Option<DateTime> {
        self.archive.by_index_raw(i).ok()?.last_modified()
    }

    /// Writes a copy of the archive to `output` in which each entry named in
    /// `replace` gets the new content at its old position, each name in
    /// `remove` is left out, new names are appended in the given order, and
    /// every other entry is a raw copy. Atomic: temp file + rename.
    pub fn write_with(
        &mut self,
        output: &Path,
        replace: &[(String, Vec<u8>)],
        remove: &[String],
    ) -> Result<(), ThreeMfError> {
        // New entries get a fixed, reproducible time: the root model's time (the
        // project's save time), else the DOS epoch.
        let stamp = (0..self.entries.len())
            .find(|&i| {
                self.entries[i]
                    .name
                    .to_ascii_lowercase()
                    .ends_with(".model")
            })
            .and_then(|i| self.modified(i))
            .unwrap_or_default();
        let opts = SimpleFileOptions::default()
            .compression_method(CompressionMethod::Deflated)
            .last_modified_time(stamp)
            .unix_permissions(0o644);
        let mut pending: Vec<Option<&(String, Vec<u8>)>> = replace.iter().map(Some).collect();
        let removed: Vec<String> = remove.iter().map(|n| name_key(n)).collect();
        let src_path = self.path.clone();
        let archive = &mut self.archive;
        let entries = &self.entries;
        atomic_write(output, |file| {
            let mut w = ZipWriter::new(file);
            for (i, e) in entries.iter().enumerate() {
                let key = name_key(&e.name);
                if let Some(slot) = pending
                    .iter_mut()
                    .find(|p| p.is_some_and(|(n, _)| name_key(n) == key))
                {
                    let (_, data) = slot.take().expect("found above");
                    // Keep the stored spelling of the name so slicers that match
                    // case-sensitively still find it.
                    w.start_file(e.name.as_str(), opts)?;
                    w.write_all(data)?;
                } else if removed.contains(&key) {
                    continue;
                } else {
                    let f = archive.by_index_raw(i)?;
                    w.raw_copy_file(f)?;
                }
            }
            for (name, data) in pending.into_iter().flatten() {
                w.start_file(name.as_str(), opts)?;
                w.write_all(data)?;
            }
            w.finish()?;
            Ok(())
        })
        .map_err(|e| ThreeMfError::Write {
            path: output.to_path_buf(),
            detail: format!("{e} (input {} is unchanged)", src_path.display()),
        })
    }
}

/// Writes a new archive from scratch (used for projects made from a mesh).
pub fn write_new(output: &Path, entries: &[(&str, Vec<u8>)]) -> Result<(), ThreeMfError> {
    let opts = SimpleFileOptions::default()
        .compression_method(CompressionMethod::Deflated)
        .last_modified_time(DateTime::default())
        .unix_permissions(0o644);
    atomic_write(output, |file| {
        let mut w = ZipWriter::new(file);
        for (name, data) in entries {
            w.start_file(*name, opts)?;
            w.write_all(data)?;
        }
        w.finish()?;
        Ok(())
    })
    .map_err(|e| ThreeMfError::Write {
        path: output.to_path_buf(),
        detail: e.to_string(),
    })
}

/// Writes through `fill` into a temporary file next to `output`, syncs it and
/// renames it over `output`; on any error the temporary file is removed and
/// `output` is untouched.
fn atomic_write(
    output: &Path,
    fill: impl FnOnce(&mut File) -> Result<(), Box<dyn std::error::Error + Send + Sync>>,
) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let dir = match output.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let base = output
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "output.3mf".into());
    let mut tmp = None;
    for k in 0..1000u32 {
        let p = dir.join(format!(".{base}.varilayer-{}-{k}.tmp", std::process::id()));
        match std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create_new(true)
            .open(&p)
        {
            Ok(f) => {
                tmp = Some((p, f));
                break;
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => {
                return Err(
                    format!("cannot create a temporary file in {}: {e}", dir.display()).into(),
                )
            }
        }
    }
    let (tmp_path, mut file) = tmp.ok_or("cannot find a free temporary file name")?;
    // Rewriting in place keeps the file's permissions.
    if let Ok(meta) = std::fs::metadata(output) {
        let _ = file.set_permissions(meta.permissions());
    }
    let result = fill(&mut file)
        .and_then(|()| file.sync_all().map_err(Into::into))
        .and_then(|()| {
            drop(file);
            std::fs::rename(&tmp_path, output).map_err(Into::into)
        })
        .map(|()| {
            // Make the rename itself durable (best effort: not every
            // filesystem lets a directory be synced).
            if let Ok(d) = File::open(&dir) {
                let _ = d.sync_all();
            }
        });
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp_path);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unsafe_names() {
        assert!(unsafe_name("3D/3dmodel.model").is_none());
        assert!(unsafe_name("../evil").is_some());
        assert!(unsafe_name("a/../../evil").is_some());
        assert!(unsafe_name("a\\..\\evil").is_some());
        assert!(unsafe_name("/etc/passwd").is_some());
        assert!(unsafe_name("C:/x").is_some());
        assert!(unsafe_name("a..b/c").is_none());
    }

    #[test]
    fn keys_ignore_case_and_slashes() {
        assert_eq!(name_key("/3D\\3DModel.model"), "3d/3dmodel.model");
    }
}
