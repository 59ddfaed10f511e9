//! The release binary the whole-process benches run, shared by the bench
//! files through `#[path]` (each bench is its own crate).

use std::path::{Path, PathBuf};

/// `target/release/varilayer` (or under `CARGO_TARGET_DIR`), or `None` with
/// a printed reason when it is not built.
pub fn exe() -> Option<PathBuf> {
    let exe = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/release/varilayer");
    let exe = std::env::var_os("CARGO_TARGET_DIR")
        .map_or(exe, |d| PathBuf::from(d).join("release/varilayer"));
    if exe.is_file() {
        Some(exe)
    } else {
        eprintln!(
            "skipping: {} not built (cargo build --release)",
            exe.display()
        );
        None
    }
}
