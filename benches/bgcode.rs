//! Benchmarks (divan): `cargo bench --bench bgcode`.
//!
//! Input: the shared 641 kB PrusaSlicer G-code put into the shared .bgcode's
//! container (heatshrink 12/4 + MeatPack with comments, as PrusaSlicer writes).

use std::path::Path;
use std::sync::OnceLock;

use varilayer::bgcode::{read_bgcode, BgCode};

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

fn main() {
    divan::main();
}
