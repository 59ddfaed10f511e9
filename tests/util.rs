//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// The shared test data folder, or `None` (with a printed reason) when absent.
pub fn testdata(rel: &str) -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/testdata")
        .join(rel);
    if p.exists() {
        Some(p)
    } else {
        eprintln!("skipping: {} is absent", p.display());
        None
    }
}

/// The built `varilayer` binary.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_varilayer"))
}

/// Finds a slicer executable; skips (None) with a reason, or panics when
/// `VARILAYER_REQUIRE_SLICERS=1`.
pub fn slicer(name: &str) -> Option<PathBuf> {
    let found = std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|d| d.join(name))
            .find(|p| p.is_file())
    });
    if found.is_none() {
        if std::env::var("VARILAYER_REQUIRE_SLICERS").as_deref() == Ok("1") {
            panic!("{name} is required (VARILAYER_REQUIRE_SLICERS=1) but not on PATH");
        }
        eprintln!("skipping: {name} is not installed");
    }
    found
}

/// Runs `varilayer report MODEL ARGS… --format json`, asserting success, and
/// parses its output.
pub fn report_json<S: AsRef<std::ffi::OsStr>>(model: &Path, args: &[S]) -> serde_json::Value {
    let out = bin()
        .arg("report")
        .arg(model)
        .args(args)
        .args(["--format", "json"])
        .output()
        .expect("run varilayer report");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("report prints JSON")
}

/// A fresh temporary directory.
pub fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

#[path = "benchy_mesh.rs"]
mod benchy_mesh;
pub use benchy_mesh::*;

/// BambuStudio's slicing engine: the client `../shared/tools/bambu-engine/slice_layers.py`
/// run by Debian's `/usr/bin/python3`, checked once by importing the engine
/// (its runtime libraries must be installed). `None` with a printed reason when
/// it is absent or does not import; panics under `VARILAYER_REQUIRE_SLICERS=1`.
pub fn bambu_engine() -> Option<PathBuf> {
    static FOUND: std::sync::OnceLock<Result<PathBuf, String>> = std::sync::OnceLock::new();
    let found = FOUND.get_or_init(|| {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/tools/bambu-engine");
        let script = dir.join("slice_layers.py");
        let python = Path::new("/usr/bin/python3");
        if !script.is_file() || !python.is_file() {
            return Err(format!(
                "{} or {} is absent",
                script.display(),
                python.display()
            ));
        }
        let out = Command::new(python)
            .arg("-c")
            .arg("import sys; sys.path.insert(0, sys.argv[1]); from nommo_slicer import _nommo_native")
            .arg(&dir)
            .output()
            .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
        if !out.status.success() {
            let err = String::from_utf8_lossy(&out.stderr);
            return Err(format!(
                "the engine does not import (runtime packages missing? see {}/README.md): {}",
                dir.display(),
                err.lines().last().unwrap_or("")
            ));
        }
        Ok(script)
    });
    match found {
        Ok(p) => Some(p.clone()),
        Err(why) => {
            if std::env::var("VARILAYER_REQUIRE_SLICERS").as_deref() == Ok("1") {
                panic!("BambuStudio's engine is required (VARILAYER_REQUIRE_SLICERS=1): {why}");
            }
            eprintln!("skipping: BambuStudio's engine: {why}");
            None
        }
    }
}

/// Copies a (possibly read-only) test data file to `dst`, writable, as
/// commands that change files in place need.
pub fn copy_writable(src: &Path, dst: &Path) {
    std::fs::copy(src, dst).unwrap_or_else(|e| panic!("copy {}: {e}", src.display()));
    let mut perm = std::fs::metadata(dst).unwrap().permissions();
    #[allow(clippy::permissions_set_readonly_false)]
    perm.set_readonly(false);
    std::fs::set_permissions(dst, perm).unwrap();
}

/// The files directly in the shared test data folder `rel` whose names end
/// in one of `exts` (sorted), or `None` (with a printed reason) when absent.
pub fn testdata_files(rel: &str, exts: &[&str]) -> Option<Vec<PathBuf>> {
    let dir = testdata(rel)?;
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| exts.contains(&e))
        })
        .collect();
    v.sort();
    Some(v)
}

/// Layered G-code in inches (G20): varilayer regrades millimetres only, so it
/// must refuse this and leave it untouched.
pub const INCH_GCODE: &[u8] =
    b"G20\nG90\nM83\n;LAYER:0\nG1 Z0.01\nG1 X1 Y1 E0.1\n;LAYER:1\nG1 Z0.02\nG1 X2 Y1 E0.1\n";

/// PrusaSlicer's seams at the rear, for the tests that check a slice's
/// layers and extrusion heights, not where each loop starts: the aligned
/// and nearest seams' visibility ray casting is most of a slice (the chess
/// piece 4.4 s, rear 1.3 s; its 227 `;Z:` lines the same with every seam
/// position).
pub const REAR_SEAMS: [&str; 2] = ["--seam-position", "rear"];

/// Runs `prusa-slicer --export-gcode ARGS… -o OUT INPUT` and returns OUT,
/// asserting that the slicer wrote it (its messages, without trace lines, in
/// the panic).
pub fn prusa_gcode(slicer: &Path, input: &Path, args: &[&std::ffi::OsStr], out: &Path) -> PathBuf {
    let o = Command::new(slicer)
        .arg("--export-gcode")
        .args(args)
        .arg("-o")
        .arg(out)
        .arg(input)
        .output()
        .expect("run prusa-slicer");
    assert!(
        out.exists(),
        "prusa-slicer failed on {}: {}",
        input.display(),
        String::from_utf8_lossy(&o.stdout)
            .lines()
            .chain(String::from_utf8_lossy(&o.stderr).lines())
            .filter(|l| !l.contains("[trace]"))
            .collect::<Vec<_>>()
            .join("\n")
    );
    out.to_path_buf()
}

/// PrusaSlicer's own estimate in a G-code file, `; estimated printing time
/// (normal mode) = 1d 2h 3m 4s`, in seconds.
pub fn prusa_estimate(gcode: &Path) -> Option<f64> {
    let text = std::fs::read_to_string(gcode).ok()?;
    let line = text
        .lines()
        .rev()
        .find(|l| l.starts_with("; estimated printing time (normal mode)"))?;
    let value = line.split('=').nth(1)?;
    let mut total = 0.0;
    for part in value.split_whitespace() {
        let (n, unit) = part.split_at(part.len() - 1);
        let n: f64 = n.parse().ok()?;
        total += n * match unit {
            "d" => 86400.0,
            "h" => 3600.0,
            "m" => 60.0,
            "s" => 1.0,
            _ => return None,
        };
    }
    Some(total)
}
