//! Benchmarks (divan): `cargo bench --bench bgcode`.
//!
//! Input: the shared 641 kB PrusaSlicer G-code put into the shared .bgcode's
//! container (heatshrink 12/4 + MeatPack with comments, as PrusaSlicer writes).
//! The `regrade_cli_*` benches put the Benchy G-code concatenated 26× (52.6 MB
//! of text) into the same container and regrade it with the release binary on
//! every core and on one thread (`VARILAYER_THREADS=1`); blocks are decoded
//! and encoded on every core. The baseline in the same run,
//! `libbgcode_sed_round_trip_52mb_text`, is the way round varilayer's binary
//! support: libbgcode's `from_binary_to_ascii`, the G-code bench's `sed`, and
//! `from_ascii_to_binary` back to heatshrink 12/4 + MeatPack with comments
//! (through the bindings `.ci/run` installs in `target/venv-bgcode`; skipped
//! when they are absent).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use varilayer::bgcode::{read_bgcode, BgCode};

#[path = "release_bin.rs"]
mod release_bin;
use release_bin::exe;

fn testdata(rel: &str) -> Option<Vec<u8>> {
    std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/testdata")
            .join(rel),
    )
    .ok()
}

/// File bytes, the parsed file, and its G-code text with every `G1 Z` changed.
type Input = (Vec<u8>, BgCode, Vec<u8>);

fn input() -> &'static Option<Input> {
    static INPUT: OnceLock<Option<Input>> = OnceLock::new();
    INPUT.get_or_init(|| {
        let shell = read_bgcode(&testdata("gcode/libbgcode_mini_cube_ps2.8.1.bgcode")?).ok()?;
        let text = testdata("gcode/libbgcode_mini_cube_a_prusaslicer260.gcode")?;
        let bg = shell.with_gcode(&text).ok()?;
        let bytes = bg.to_bytes();
        let bg = read_bgcode(&bytes).ok()?;
        let changed = String::from_utf8(bg.gcode_text())
            .ok()?
            .replace("G1 Z", "G1 Z1")
            .into_bytes();
        eprintln!(
            "bgcode bench input: {} bytes, {} blocks, {} bytes of G-code text",
            bytes.len(),
            bg.blocks.len(),
            bg.gcode_text().len()
        );
        Some((bytes, bg, changed))
    })
}

#[divan::bench]
fn read_verify_decompress() -> Option<usize> {
    let (bytes, _, _) = input().as_ref()?;
    Some(read_bgcode(divan::black_box(bytes)).ok()?.blocks.len())
}

#[divan::bench]
fn gcode_text_meatpack_decode() -> Option<usize> {
    let (_, bg, _) = input().as_ref()?;
    Some(divan::black_box(bg).gcode_text().len())
}

#[divan::bench]
fn with_gcode_all_blocks_changed() -> Option<usize> {
    let (_, bg, changed) = input().as_ref()?;
    Some(
        bg.with_gcode(divan::black_box(changed))
            .ok()?
            .to_bytes()
            .len(),
    )
}

#[divan::bench]
fn with_gcode_unchanged() -> Option<usize> {
    let (_, bg, _) = input().as_ref()?;
    let text = bg.gcode_text();
    Some(
        bg.with_gcode(divan::black_box(&text))
            .ok()?
            .to_bytes()
            .len(),
    )
}

/// The 52.6 MB text in a .bgcode in a temp dir, and the release binary.
static BIG: OnceLock<Option<(PathBuf, PathBuf)>> = OnceLock::new();

fn big() -> &'static Option<(PathBuf, PathBuf)> {
    BIG.get_or_init(|| {
        let exe = exe()?;
        let shell = read_bgcode(&testdata("gcode/libbgcode_mini_cube_ps2.8.1.bgcode")?).ok()?;
        let one = testdata("gcode/gcodepreview_benchy_prusaslicer261.gcode")?;
        let bytes = shell.with_gcode(&one.repeat(26)).ok()?.to_bytes();
        let dir = std::env::temp_dir().join(format!("varilayer-bgbench-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok()?;
        let p = dir.join("big.bgcode");
        std::fs::write(&p, &bytes).ok()?;
        eprintln!(
            "bgcode regrade input: {} ({} bytes)",
            p.display(),
            bytes.len()
        );
        Some((p, exe))
    })
}

fn regrade_big(threads: Option<&str>) {
    let Some((p, exe)) = big() else { return };
    release_bin::regrade(exe, p, Some(&p.with_file_name("out.bgcode")), threads);
}

/// The CLI on a 52.6 MB-of-text .bgcode, every core.
#[divan::bench(sample_count = 5, sample_size = 1)]
fn regrade_cli_52mb_text() {
    regrade_big(None);
}

/// The same on one thread (the sequential passes).
#[divan::bench(sample_count = 5, sample_size = 1)]
fn regrade_cli_52mb_text_one_thread() {
    regrade_big(Some("1"));
}

/// libbgcode binary → text → `sed` → binary, as three processes.
const ROUND_TRIP: &str = r#"
import sys, subprocess, pybgcode
from pybgcode import _bgcode as b
src, text, edited, dst = sys.argv[1:5]
i = pybgcode.open(src, "rb"); o = pybgcode.open(text, "w")
assert pybgcode.from_binary_to_ascii(i, o, True) == b.EResult.Success
pybgcode.close(i); pybgcode.close(o)
with open(edited, "wb") as out:
    subprocess.run(["sed", "-E", r"s/Z([0-9.]+)/Z\1/", text], stdout=out, check=True)
c = b.BinarizerConfig()
c.compression.gcode = b.CompressionType.Heatshrink_12_4
c.gcode_encoding = b.GCodeEncodingType.MeatPackComments
i = pybgcode.open(edited, "r"); o = pybgcode.open(dst, "wb")
assert pybgcode.from_ascii_to_binary(i, o, c) == b.EResult.Success
pybgcode.close(i); pybgcode.close(o)
"#;

/// The baseline: what a user without varilayer's binary support runs.
#[divan::bench(sample_count = 3, sample_size = 1)]
fn libbgcode_sed_round_trip_52mb_text() {
    let Some((p, _)) = big() else { return };
    let py = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/venv-bgcode/bin/python");
    if !py.is_file() {
        eprintln!("skipping: no libbgcode bindings at {}", py.display());
        return;
    }
    let at = |name: &str| p.with_file_name(name);
    let ok = std::process::Command::new(&py)
        .args(["-c", ROUND_TRIP])
        .args([
            p.clone(),
            at("text.gcode"),
            at("edited.gcode"),
            at("round.bgcode"),
        ])
        .status()
        .unwrap()
        .success();
    assert!(ok, "libbgcode's round trip failed");
}

fn main() {
    divan::main();
    if let Some(Some((p, _))) = BIG.get() {
        if let Some(dir) = p.parent() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}
