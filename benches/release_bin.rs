//! The release binary the whole-process benches run, shared by the bench
//! files through `#[path]` (each bench is its own crate).

use std::path::{Path, PathBuf};
use std::process::Command;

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

/// Runs `varilayer regrade --z-step 0.04 -q INPUT` (in place, or to
/// `output`), with `VARILAYER_THREADS` set when `threads` is given, and
/// asserts it succeeds.
#[allow(dead_code)] // not every bench that includes this file regrades
pub fn regrade(exe: &Path, input: &Path, output: Option<&Path>, threads: Option<&str>) {
    let mut cmd = Command::new(exe);
    cmd.args(["regrade", "--z-step", "0.04", "-q"]).arg(input);
    if let Some(o) = output {
        cmd.arg("-o").arg(o);
    }
    if let Some(t) = threads {
        cmd.env("VARILAYER_THREADS", t);
    }
    assert!(cmd.status().unwrap().success());
}
