//! Benchmarks (divan): `cargo bench --bench gcode`.
//!
//! The regrader's speed target: regrading a 50+ MB file on both cores takes at
//! most half as long as `sed -E 's/Z([0-9.]+)/Z\1/'` over the same file, to a
//! file and in place, measured in the same run (`*_one_thread` runs the
//! sequential passes, through `VARILAYER_THREADS=1`).
//! The file is the shared Benchy G-code concatenated 26 times (about 53 MB),
//! or, when the shared test data is absent, generated layered G-code of the
//! same size.
//!
//! Measured (52.6 MB, 2-core machine shared with other builds, load 3, one
//! run): CLI to a file 155 ms median (fastest 114) against sed to a file
//! 294 ms (fastest 252); CLI in place 242 ms (fastest 194) against sed -i
//! 318 ms. With the job's threads given a core whenever ready (`chrt -f 50`,
//! hyperfine, see docs/speed.md) the ratios are 0.48–0.49 to a file and
//! 0.42–0.48 in place. CPU time on both cores 206 ms, one thread 191 ms,
//! sed 259 ms (`perf stat -r 7`).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;

use varilayer::gcode::{regrade_bytes, RegradeOptions};
use varilayer::regrade_file;

#[path = "release_bin.rs"]
mod release_bin;
use release_bin::exe;

fn main() {
    divan::main();
    if let Some((p, _)) = BIG.get() {
        if let Some(dir) = p.parent() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

const TARGET: usize = 50 << 20;

fn synthetic() -> Vec<u8> {
    let mut g = String::from("M83\n");
    let mut z = 0.0;
    let mut layer = 0;
    while g.len() < 2 << 20 {
        layer += 1;
        let h = 0.07 + 0.01 * f64::from(layer % 20);
        z += h;
        g += &format!(";LAYER_CHANGE\n;Z:{z:.3}\n;HEIGHT:{h:.3}\nG1 Z{z:.3} F7800\n");
        for i in 0..200 {
            let a = f64::from(i) * 0.0314;
            g += &format!(
                "G1 X{:.3} Y{:.3} E{:.5}\n",
                100.0 + 20.0 * a.cos(),
                100.0 + 20.0 * a.sin(),
                0.0314 * h * 1.5
            );
        }
    }
    g.into_bytes()
}

/// The big input file (built once per run in a temp dir).
static BIG: OnceLock<(PathBuf, Vec<u8>)> = OnceLock::new();

fn big() -> &'static (PathBuf, Vec<u8>) {
    BIG.get_or_init(|| {
        let src = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/testdata/gcode/gcodepreview_benchy_prusaslicer261.gcode");
        let one = std::fs::read(&src).unwrap_or_else(|_| synthetic());
        let mut all = Vec::with_capacity(TARGET + one.len());
        while all.len() < TARGET {
            all.extend_from_slice(&one);
        }
        let dir = std::env::temp_dir().join(format!("varilayer-bench-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("big.gcode");
        std::fs::write(&p, &all).unwrap();
        eprintln!("bench input: {} ({} bytes)", p.display(), all.len());
        (p, all)
    })
}

fn opts() -> RegradeOptions {
    RegradeOptions {
        z_step: 0.04,
        ..RegradeOptions::default()
    }
}

/// The baseline: sed with one regex over every line, output discarded.
#[divan::bench(sample_count = 5, sample_size = 1)]
fn sed_z_regex() {
    let (p, _) = big();
    let st = Command::new("sed")
        .arg("-E")
        .arg(r"s/Z([0-9.]+)/Z\1/")
        .arg(p)
        .stdout(Stdio::null())
        .status()
        .expect("sed");
    assert!(st.success());
}

/// The like-for-like baseline of `regrade_file`: sed reading the file and
/// writing its result to another file.
#[divan::bench(sample_count = 5, sample_size = 1)]
fn sed_to_file() {
    let (p, _) = big();
    let out = std::fs::File::create(p.with_file_name("sed-out.gcode")).unwrap();
    let st = Command::new("sed")
        .arg("-E")
        .arg(r"s/Z([0-9.]+)/Z\1/")
        .arg(p)
        .stdout(out)
        .status()
        .expect("sed");
    assert!(st.success());
}

/// The baseline as a post-processor runs: `sed -i` on a copy (temp file + rename, like varilayer).
#[divan::bench(sample_count = 5, sample_size = 1)]
fn sed_in_place(b: divan::Bencher) {
    let (p, _) = big();
    let copy = p.with_file_name("sed-copy.gcode");
    b.with_inputs(|| std::fs::copy(p, &copy).unwrap())
        .bench_values(|_| {
            let st = Command::new("sed")
                .args(["-i", "-E", r"s/Z([0-9.]+)/Z\1/"])
                .arg(&copy)
                .status()
                .expect("sed");
            assert!(st.success());
        });
}

/// Both passes from disk, writing the result (temp file, fsync, rename).
#[divan::bench(sample_count = 5, sample_size = 1)]
fn regrade_file_50mb() {
    let (p, _) = big();
    let out = p.with_file_name("out.gcode");
    divan::black_box(regrade_file(p, &out, &opts()).unwrap());
}

/// Both passes in memory.
#[divan::bench(sample_count = 5, sample_size = 1)]
fn regrade_bytes_50mb() {
    let (_, bytes) = big();
    divan::black_box(regrade_bytes(bytes, &opts()).unwrap());
}

/// The varilayer binary as a slicer would run it, in place on a copy, with
/// `threads` worker threads (`None`: every core).
fn cli_in_place(b: divan::Bencher, threads: Option<&str>) {
    let (p, _) = big();
    let copy = p.with_file_name("copy.gcode");
    let Some(exe) = exe() else { return };
    b.with_inputs(|| std::fs::copy(p, &copy).unwrap())
        .bench_values(|_| release_bin::regrade(&exe, &copy, None, threads));
}

/// The varilayer binary writing to another file, as `sed_to_file` does.
fn cli_to_file(threads: Option<&str>) {
    let (p, _) = big();
    let Some(exe) = exe() else { return };
    release_bin::regrade(&exe, p, Some(&p.with_file_name("cli-out.gcode")), threads);
}

/// In place, every core.
#[divan::bench(sample_count = 5, sample_size = 1)]
fn regrade_cli_in_place_50mb(b: divan::Bencher) {
    cli_in_place(b, None);
}

/// In place, the sequential passes.
#[divan::bench(sample_count = 5, sample_size = 1)]
fn regrade_cli_in_place_50mb_one_thread(b: divan::Bencher) {
    cli_in_place(b, Some("1"));
}

/// To a file, every core.
#[divan::bench(sample_count = 5, sample_size = 1)]
fn regrade_cli_to_file_50mb() {
    cli_to_file(None);
}

/// To a file, the sequential passes.
#[divan::bench(sample_count = 5, sample_size = 1)]
fn regrade_cli_to_file_50mb_one_thread() {
    cli_to_file(Some("1"));
}

/// Linearity: `regrade_file` (every core) on the big input repeated to about
/// 64 MB, 256 MB and 1 GB (counter: bytes, so the MB/s should stay flat;
/// memory stays at the chunks in flight, see docs/speed.md for
/// `/usr/bin/time -v`).
/// Each file is written next to the big input and deleted afterwards.
#[divan::bench(args = [64, 256, 1024], sample_count = 2, sample_size = 1)]
fn regrade_file_scaling(b: divan::Bencher, mb: usize) {
    let (p, one) = big();
    let path = p.with_file_name(format!("scaled-{mb}.gcode"));
    let out = p.with_file_name(format!("scaled-{mb}-out.gcode"));
    let mut f = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    let mut n = 0;
    while n < mb << 20 {
        std::io::Write::write_all(&mut f, one).unwrap();
        n += one.len();
    }
    drop(f);
    b.counter(divan::counter::BytesCount::new(n))
        .bench(|| divan::black_box(regrade_file(&path, &out, &opts()).unwrap()));
    let _ = std::fs::remove_file(&path);
    let _ = std::fs::remove_file(&out);
}
