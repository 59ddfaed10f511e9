//! Benchmarks (divan): `cargo bench --bench batch`.
//!
//! Batch throughput of the release CLI over every shared G-code file
//! (`regrade --z-step 0.04`, in place) and every shared 3MF project (`apply`,
//! in place), with `-j 1` (one file at a time), `-j 2` (both cores of the
//! build machine), and, for comparison, one `varilayer` process per file as a
//! shell loop runs it. Each sample starts from fresh copies (copying is not
//! timed). Files the command refuses (a non-planar vase, projects without a
//! mesh) are in the set too: a batch meets them as well.
//!
//! Measured (medians of 10, release, the shared 2-core machine with a load
//! average of 4-5 from other jobs; 19 G-code files = 19.2 MB, 30 projects =
//! 10.8 MB):
//!
//! | run | `-j 1` | `-j 2` | one process per file |
//! |---|---|---|---|
//! | regrade G-code | 154 ms: 123 files/s, 125 MB/s | 96 ms: 199 files/s, 201 MB/s | 240 ms: 79 files/s, 80 MB/s |
//! | apply 3MF | 623 ms: 48 files/s, 17 MB/s | 321 ms: 93 files/s, 34 MB/s | 851 ms: 35 files/s, 13 MB/s |
//!
//! `-j 2` against `-j 1`: 1.6× for regrade (its work is close to reading and
//! writing memory; the other jobs share the bus), 1.9× for apply (compute).
//! An earlier run while a build was compiling on the same cores measured
//! apply at 2.67 s / 1.21 s and regrade at 190 / 132 ms: the ratio holds, the
//! absolute times do not.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;

use divan::counter::{BytesCount, ItemsCount};
use divan::Bencher;

fn main() {
    divan::main();
    let _ = std::fs::remove_dir_all(work_root());
}

/// This run's copies, removed at the end.
fn work_root() -> PathBuf {
    std::env::temp_dir().join(format!("varilayer-bench-batch-{}", std::process::id()))
}

/// A set of input files, copied to a work folder before each sample.
struct Set {
    originals: Vec<PathBuf>,
    work: PathBuf,
    bytes: u64,
}

fn set(name: &str, exts: &[&str]) -> &'static Set {
    static SETS: OnceLock<std::sync::Mutex<Vec<(String, &'static Set)>>> = OnceLock::new();
    let sets = SETS.get_or_init(Default::default);
    let mut sets = sets.lock().unwrap();
    if let Some((_, s)) = sets.iter().find(|(n, _)| n == name) {
        return s;
    }
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/testdata")
        .join(name);
    let mut originals: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map(|d| {
            d.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.extension()
                        .and_then(|e| e.to_str())
                        .is_some_and(|e| exts.contains(&e))
                })
                .collect()
        })
        .unwrap_or_else(|_| {
            eprintln!("{} is absent: nothing to measure", dir.display());
            Vec::new()
        });
    originals.sort();
    let bytes = originals
        .iter()
        .map(|p| std::fs::metadata(p).unwrap().len())
        .sum();
    let work = work_root().join(name);
    std::fs::create_dir_all(&work).unwrap();
    let s: &'static Set = Box::leak(Box::new(Set {
        originals,
        work,
        bytes,
    }));
    sets.push((name.to_string(), s));
    s
}

impl Set {
    /// Fresh writable copies; returns their paths.
    fn fresh(&self) -> Vec<PathBuf> {
        self.originals
            .iter()
            .map(|p| {
                let q = self.work.join(p.file_name().unwrap());
                std::fs::write(&q, std::fs::read(p).unwrap()).unwrap();
                q
            })
            .collect()
    }
}

fn varilayer() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_varilayer"));
    c.stdout(Stdio::null()).stderr(Stdio::null());
    c
}

fn batch(bencher: Bencher, s: &Set, args: &[&str], jobs: usize) {
    bencher
        .counter(ItemsCount::new(s.originals.len()))
        .counter(BytesCount::new(s.bytes))
        .with_inputs(|| s.fresh())
        .bench_local_values(|files| {
            varilayer()
                .args(args)
                .args(["-j", &jobs.to_string()])
                .args(&files)
                .status()
                .unwrap()
        });
}

fn one_process_per_file(bencher: Bencher, s: &Set, args: &[&str]) {
    bencher
        .counter(ItemsCount::new(s.originals.len()))
        .counter(BytesCount::new(s.bytes))
        .with_inputs(|| s.fresh())
        .bench_local_values(|files| {
            for f in files {
                varilayer().args(args).arg(f).status().unwrap();
            }
        });
}

const REGRADE: &[&str] = &["regrade", "--z-step", "0.04"];

#[divan::bench(args = [1, 2], sample_count = 10, sample_size = 1)]
fn regrade_gcode(bencher: Bencher, jobs: usize) {
    batch(bencher, set("gcode", &["gcode", "bgcode"]), REGRADE, jobs);
}

#[divan::bench(sample_count = 10, sample_size = 1)]
fn regrade_gcode_process_per_file(bencher: Bencher) {
    one_process_per_file(bencher, set("gcode", &["gcode", "bgcode"]), REGRADE);
}

#[divan::bench(args = [1, 2], sample_count = 10, sample_size = 1)]
fn apply_3mf(bencher: Bencher, jobs: usize) {
    batch(bencher, set("3mf", &["3mf"]), &["apply"], jobs);
}

#[divan::bench(sample_count = 10, sample_size = 1)]
fn apply_3mf_process_per_file(bencher: Bencher) {
    one_process_per_file(bencher, set("3mf", &["3mf"]), &["apply"]);
}
