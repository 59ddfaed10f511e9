//! Whole jobs as a user runs them, each process beside its baseline in the
//! same run (divan): `cargo build --release && cargo bench --bench jobs`.
//! docs/speed.md has the figures and the targets.
//!
//! - `layers` on Benchy as a binary STL (made from the shared Benchy 3MF with
//!   `load_model` + `write_binary_stl` in a temp dir), beside
//!   `prusa-slicer --info` on the same file;
//! - the same mesh as ASCII STL and as OBJ (counter: file bytes, so divan
//!   prints MB/s);
//! - `apply` on Benchy's 3MF.
//!
//! Peak memory is not a divan figure: `/usr/bin/time -v` prints it (see
//! docs/speed.md for the command).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;

use divan::counter::BytesCount;
use divan::Bencher;

#[path = "release_bin.rs"]
mod release_bin;
use release_bin::exe;

fn main() {
    divan::main();
    if let Some(f) = FILES.get().and_then(Option::as_ref) {
        let _ = std::fs::remove_dir_all(&f.dir);
    }
}

fn benchy_3mf() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/testdata/3mf/prusaslicer_seam_test_object_benchy.3mf")
}

/// The Benchy mesh written as binary STL, ASCII STL and OBJ into a temp dir
/// (never into the repository).
struct Files {
    dir: PathBuf,
    binary: PathBuf,
    ascii: PathBuf,
    obj: PathBuf,
}

static FILES: OnceLock<Option<Files>> = OnceLock::new();

fn files() -> Option<&'static Files> {
    FILES
        .get_or_init(|| {
            let src = benchy_3mf();
            let Ok(mesh) = varilayer::threemf::load_model(&src) else {
                eprintln!("skipping: {} is absent", src.display());
                return None;
            };
            let dir = std::env::temp_dir().join(format!("varilayer-jobs-{}", std::process::id()));
            std::fs::create_dir_all(&dir).unwrap();
            let binary = dir.join("benchy.stl");
            std::fs::write(&binary, varilayer::mesh::write_binary_stl(&mesh, "benchy")).unwrap();
            // ASCII and OBJ from the f32 values the binary file holds, as an
            // exporter would print them.
            let mesh = varilayer::read_mesh(&binary).unwrap();
            let (mut stl, mut obj) = (String::from("solid benchy\n"), String::new());
            for t in &mesh.triangles {
                stl += " facet normal 0 0 0\n  outer loop\n";
                for v in t {
                    let (x, y, z) = (v.x as f32, v.y as f32, v.z as f32);
                    writeln!(stl, "   vertex {x:e} {y:e} {z:e}").unwrap();
                    writeln!(obj, "v {x} {y} {z}").unwrap();
                }
                stl += "  endloop\n endfacet\n";
            }
            stl += "endsolid benchy\n";
            for i in 0..mesh.len() {
                writeln!(obj, "f {} {} {}", 3 * i + 1, 3 * i + 2, 3 * i + 3).unwrap();
            }
            let ascii = dir.join("benchy-ascii.stl");
            let objp = dir.join("benchy.obj");
            std::fs::write(&ascii, stl).unwrap();
            std::fs::write(&objp, obj).unwrap();
            eprintln!("bench inputs in {}", dir.display());
            Some(Files {
                dir,
                binary,
                ascii,
                obj: objp,
            })
        })
        .as_ref()
}

fn run(cmd: &mut Command) {
    let st = cmd.stdout(Stdio::null()).stderr(Stdio::null()).status();
    assert!(st.is_ok_and(|s| s.success()), "{cmd:?} failed");
}

fn layers(b: Bencher, file: impl Fn(&Files) -> &PathBuf) {
    let (Some(exe), Some(f)) = (exe(), files()) else {
        return;
    };
    let p = file(f);
    let bytes = std::fs::metadata(p).unwrap().len();
    b.counter(BytesCount::new(bytes))
        .bench(|| run(Command::new(&exe).arg("layers").arg(p)));
}

/// `varilayer layers benchy.stl` (binary, 11 MB), the whole process.
#[divan::bench(sample_count = 30, sample_size = 1)]
fn layers_binary_stl(b: Bencher) {
    layers(b, |f| &f.binary);
}

/// The baseline: `prusa-slicer --info` on the same file.
#[divan::bench(sample_count = 10, sample_size = 1)]
fn prusa_slicer_info(b: Bencher) {
    let Some(f) = files() else { return };
    if Command::new("prusa-slicer").arg("--help").output().is_err() {
        eprintln!("skipping: prusa-slicer is not installed");
        return;
    }
    b.bench(|| run(Command::new("prusa-slicer").arg("--info").arg(&f.binary)));
}

/// `layers` on the same mesh as ASCII STL.
#[divan::bench(sample_count = 10, sample_size = 1)]
fn layers_ascii_stl(b: Bencher) {
    layers(b, |f| &f.ascii);
}

/// `layers` on the same mesh as OBJ.
#[divan::bench(sample_count = 10, sample_size = 1)]
fn layers_obj(b: Bencher) {
    layers(b, |f| &f.obj);
}

/// `varilayer apply` on Benchy's 3MF, written to a temp file.
#[divan::bench(sample_count = 10, sample_size = 1)]
fn apply_benchy_3mf(b: Bencher) {
    let (Some(exe), Some(f)) = (exe(), files()) else {
        return;
    };
    let out = f.dir.join("out.3mf");
    b.bench(|| {
        run(Command::new(&exe)
            .arg("apply")
            .arg(benchy_3mf())
            .arg("-o")
            .arg(&out))
    });
}
