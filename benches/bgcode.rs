//! Benchmarks (divan): `cargo bench --bench bgcode`.
//!
//! Input: the shared 641 kB PrusaSlicer G-code put into the shared .bgcode's
//! container (heatshrink 12/4 + MeatPack with comments, as PrusaSlicer writes).
//! The `regrade_cli_*` benches put the Benchy G-code concatenated 26× (52.6 MB
//! of text) into the same container and regrade it with the release binary on
//! every core and on one thread (`VARILAYER_THREADS=1`): the text regrade runs
//! in parallel, decoding and encoding the blocks do not.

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

fn main() {
    divan::main();
    if let Some(Some((p, _))) = BIG.get() {
        if let Some(dir) = p.parent() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}
