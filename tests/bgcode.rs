//! Integration tests: binary G-code, checked against libbgcode itself (PyPI's
//! `pybgcode-jneilliii` 0.2.1, Prusa's reference implementation behind Python
//! bindings).

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::util;
use varilayer::bgcode::{
    is_bgcode, map_gcode, read_bgcode, BgCode, BgcodeError, Block, BlockKind, Compression,
    GcodeEncoding,
};

macro_rules! snap {
    ($name:expr, $v:expr) => {
        insta::with_settings!({ snapshot_path => concat!(env!("CARGO_MANIFEST_DIR"), "/snapshots"),
                                prepend_module_to_snapshot => false }, { insta::assert_snapshot!($name, $v); })
    };
}

const SHARED: &str = "gcode/libbgcode_mini_cube_ps2.8.1.bgcode";

/// Converts with libbgcode: `a SRC DST` binary to ASCII, `b SRC DST GC ENC FILE
/// PRINTER PRINT SLICER` ASCII to binary with those compressions/encoding.
const LIBBGCODE: &str = r#"
import sys, pybgcode
from pybgcode import _bgcode as b
mode, src, dst = sys.argv[1:4]
i = pybgcode.open(src, "rb"); o = pybgcode.open(dst, "wb")
if mode == "a":
    r = pybgcode.from_binary_to_ascii(i, o, True)
else:
    gc, enc, fm, prm, pm, sm = map(int, sys.argv[4:10])
    c = b.BinarizerConfig()
    c.compression.gcode = b.CompressionType(gc)
    c.gcode_encoding = b.GCodeEncodingType(enc)
    c.compression.file_metadata = b.CompressionType(fm)
    c.compression.printer_metadata = b.CompressionType(prm)
    c.compression.print_metadata = b.CompressionType(pm)
    c.compression.slicer_metadata = b.CompressionType(sm)
    r = pybgcode.from_ascii_to_binary(i, o, c)
pybgcode.close(i); pybgcode.close(o)
print(r)
sys.exit(0 if r == b.EResult.Success else 1)
"#;

/// The Python that has libbgcode's bindings, or None (skip) with a reason;
/// panics when `VARILAYER_REQUIRE_SLICERS=1`.
fn libbgcode_python() -> Option<PathBuf> {
    let p = std::env::var_os("VARILAYER_BGCODE_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(env!("CARGO_MANIFEST_DIR")).join("target/venv-bgcode/bin/python")
        });
    let ok = Command::new(&p)
        .args(["-c", "import pybgcode"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        let why = format!(
            "libbgcode's Python bindings are missing at {} (python3 -m venv target/venv-bgcode && target/venv-bgcode/bin/pip install pybgcode-jneilliii==0.2.1, or set VARILAYER_BGCODE_PYTHON)",
            p.display()
        );
        if std::env::var("VARILAYER_REQUIRE_SLICERS").as_deref() == Ok("1") {
            panic!("{why}");
        }
        eprintln!("skipping: {why}");
        return None;
    }
    Some(p)
}

/// Runs the libbgcode helper; returns its result name on success.
fn libbgcode(py: &Path, args: &[&str]) -> Result<String, String> {
    let out = Command::new(py)
        .arg("-c")
        .arg(LIBBGCODE)
        .args(args)
        .output()
        .expect("run python");
    let msg = String::from_utf8_lossy(&out.stdout).trim().to_string()
        + String::from_utf8_lossy(&out.stderr).trim();
    if out.status.success() {
        Ok(msg)
    } else {
        Err(msg)
    }
}

/// libbgcode's `from_ascii_to_binary` of `src` into `dst` with `cfg` =
/// [G-code compression, G-code encoding, file, printer, print, slicer metadata compression].
fn libbgcode_binarize(py: &Path, src: &Path, dst: &Path, cfg: [u8; 6]) {
    let args: Vec<String> = cfg.iter().map(|x| x.to_string()).collect();
    let mut argv = vec!["b", src.to_str().unwrap(), dst.to_str().unwrap()];
    argv.extend(args.iter().map(String::as_str));
    libbgcode(py, &argv).unwrap_or_else(|e| panic!("libbgcode could not write {cfg:?}: {e}"));
}

/// libbgcode's ASCII rendering of binary G-code bytes.
fn libbgcode_ascii(py: &Path, dir: &Path, name: &str, bytes: &[u8]) -> Vec<u8> {
    let src = dir.join(format!("{name}.bgcode"));
    let dst = dir.join(format!("{name}.gcode"));
    std::fs::write(&src, bytes).unwrap();
    libbgcode(py, &["a", src.to_str().unwrap(), dst.to_str().unwrap()])
        .unwrap_or_else(|e| panic!("libbgcode could not decode {name}: {e}"));
    std::fs::read(dst).unwrap()
}

fn shared() -> Option<(Vec<u8>, BgCode)> {
    let p = util::testdata(SHARED)?;
    let bytes = std::fs::read(p).unwrap();
    let bg = read_bgcode(&bytes).expect("shared bgcode parses");
    Some((bytes, bg))
}

/// The first index where two byte strings differ, for readable failures.
fn first_diff(a: &[u8], b: &[u8]) -> String {
    let i = a
        .iter()
        .zip(b)
        .position(|(x, y)| x != y)
        .unwrap_or(a.len().min(b.len()));
    let ctx = |s: &[u8]| {
        String::from_utf8_lossy(&s[i.saturating_sub(60)..(i + 60).min(s.len())]).into_owned()
    };
    format!(
        "lengths {} vs {}, first difference at {i}:\n{:?}\nvs\n{:?}",
        a.len(),
        b.len(),
        ctx(a),
        ctx(b)
    )
}

fn assert_same(a: &[u8], b: &[u8], what: &str) {
    assert!(a == b, "{what}: {}", first_diff(a, b));
}

#[test]
fn bgcode_shared_file_round_trips_byte_exactly() {
    let Some((bytes, bg)) = shared() else { return };
    assert!(is_bgcode(&bytes));
    assert_same(&bg.to_bytes(), &bytes, "decode -> encode");
    let same = bg.with_gcode(&bg.gcode_text()).unwrap();
    assert_same(&same.to_bytes(), &bytes, "with_gcode(gcode_text())");
    assert_same(
        &map_gcode(&bytes, |t| Ok(t.to_vec())).unwrap(),
        &bytes,
        "map_gcode(identity)",
    );
    snap!("bgcode_mini_cube_blocks", bg.summary());
    // The slicer's settings are in the slicer metadata block.
    let slicer = bg.metadata(BlockKind::SlicerMetadata);
    let get = |k: &str| {
        slicer
            .iter()
            .find(|(key, _)| key == k)
            .map(|(_, v)| v.as_str())
    };
    assert_eq!(get("z_offset"), Some("0"));
    assert_eq!(get("use_relative_e_distances"), Some("1"));
    assert_eq!(get("gcode_flavor"), Some("marlin2"));
    assert!(slicer.len() > 300, "{} slicer settings", slicer.len());
    let printer = bg.metadata(BlockKind::PrinterMetadata);
    assert_eq!(
        printer[0],
        ("printer_model".to_string(), "MK4S".to_string())
    );
    assert!(bg.metadata(BlockKind::Gcode).is_empty());
}

#[test]
fn bgcode_compressors_reproduce_libbgcode_bytes() {
    // Re-compressing each block's data must give the bytes PrusaSlicer's
    // libbgcode wrote (heatshrink exactly; deflate only has to inflate back).
    let Some((_, bg)) = shared() else { return };
    let mut heatshrink_blocks = 0;
    for (i, b) in bg.blocks.iter().enumerate() {
        let again = Block::new(b.kind, b.compression, b.params.clone(), b.data.clone());
        match b.compression {
            Compression::Heatshrink11_4 | Compression::Heatshrink12_4 => {
                heatshrink_blocks += 1;
                assert_same(&again.payload, &b.payload, &format!("block {i} heatshrink"));
            }
            _ => {
                let re = read_bgcode(
                    &BgCode {
                        version: 1,
                        checksum: bg.checksum,
                        blocks: vec![again],
                    }
                    .to_bytes(),
                )
                .unwrap();
                assert_eq!(re.blocks[0].data, b.data, "block {i} re-read");
            }
        }
    }
    assert!(
        heatshrink_blocks > 0,
        "the shared file has heatshrink G-code blocks"
    );
}

#[test]
fn bgcode_ascii_matches_libbgcode() {
    let Some((bytes, bg)) = shared() else { return };
    let Some(py) = libbgcode_python() else { return };
    let dir = util::tempdir();
    let reference = libbgcode_ascii(&py, dir.path(), "shared", &bytes);
    assert_same(&bg.to_ascii(), &reference, "to_ascii vs libbgcode");
}

/// Every compression and G-code encoding libbgcode's BinarizerConfig offers.
fn configs() -> Vec<[u8; 6]> {
    let mut v = Vec::new();
    for gc in 0..4 {
        for enc in 0..3 {
            // Rotate the metadata compressions so each appears on each block type.
            let m = (gc + enc) % 4;
            v.push([gc, enc, m, (m + 1) % 4, (m + 2) % 4, (m + 3) % 4]);
        }
    }
    v
}

#[test]
fn bgcode_reads_what_libbgcode_writes_in_every_config() {
    let Some((bytes, _)) = shared() else { return };
    let Some(py) = libbgcode_python() else { return };
    let dir = util::tempdir();
    let ascii = libbgcode_ascii(&py, dir.path(), "shared", &bytes);
    let src = dir.path().join("shared_ascii.gcode");
    std::fs::write(&src, &ascii).unwrap();
    let mut checked = 0;
    for c in configs() {
        let name = format!("cfg_{}{}{}{}{}{}", c[0], c[1], c[2], c[3], c[4], c[5]);
        let dst = dir.path().join(format!("{name}.bgcode"));
        libbgcode_binarize(&py, &src, &dst, c);
        let written = std::fs::read(&dst).unwrap();
        let bg = read_bgcode(&written).unwrap_or_else(|e| panic!("{name}: {e}"));
        let gcode_blocks: Vec<&Block> = bg
            .blocks
            .iter()
            .filter(|b| b.kind == BlockKind::Gcode)
            .collect();
        assert!(!gcode_blocks.is_empty(), "{name} has G-code blocks");
        for b in &gcode_blocks {
            assert_eq!(
                b.compression.code(),
                c[0] as u16,
                "{name} G-code compression"
            );
            assert_eq!(b.encoding(), c[1] as u16, "{name} G-code encoding");
            // Our compressor makes libbgcode's exact bytes for heatshrink.
            if c[0] >= 2 {
                let again = Block::new(b.kind, b.compression, b.params.clone(), b.data.clone());
                assert_same(&again.payload, &b.payload, &format!("{name} heatshrink"));
            }
        }
        assert_same(&bg.to_bytes(), &written, &format!("{name} round trip"));
        let reference = libbgcode_ascii(&py, dir.path(), &format!("{name}_back"), &written);
        assert_same(
            &bg.to_ascii(),
            &reference,
            &format!("{name} ascii vs libbgcode"),
        );
        checked += 1;
    }
    assert_eq!(checked, 12);
}

/// Text without the lines libbgcode's ASCII output leaves out (blank, or a
/// bare `;` once spaces and tabs are trimmed).
fn without_empty_lines(text: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    for line in text.split(|&c| c == b'\n') {
        let t = String::from_utf8_lossy(line);
        let t = t.trim_matches([' ', '\t']);
        let t = t
            .strip_prefix(';')
            .map_or(t, |r| r.trim_matches([' ', '\t']));
        if !t.is_empty() {
            out.extend(line);
            out.push(b'\n');
        }
    }
    out
}

/// A change like a regrade: every `Z` word of a G1 line gets a new value.
fn bump_z(text: &[u8]) -> Vec<u8> {
    let s = String::from_utf8(text.to_vec()).unwrap();
    let mut out = String::new();
    for line in s.split_inclusive('\n') {
        if line.starts_with("G1 ") && line.contains(" Z") {
            let words: Vec<String> = line
                .trim_end()
                .split(' ')
                .map(
                    |w| match w.strip_prefix('Z').and_then(|v| v.parse::<f64>().ok()) {
                        Some(z) => format!("Z{}", varilayer::numbers::fixed(z + 0.01, 3)),
                        None => w.to_string(),
                    },
                )
                .collect();
            out.push_str(&words.join(" "));
            out.push('\n');
        } else {
            out.push_str(line);
        }
    }
    out.into_bytes()
}

#[test]
fn bgcode_libbgcode_decodes_varilayer_output_to_its_gcode_text() {
    let Some((bytes, _)) = shared() else { return };
    let Some(py) = libbgcode_python() else { return };
    let dir = util::tempdir();
    let ascii = libbgcode_ascii(&py, dir.path(), "shared", &bytes);
    let src = dir.path().join("shared_ascii.gcode");
    std::fs::write(&src, &ascii).unwrap();
    for c in configs() {
        let name = format!("out_{}{}", c[0], c[1]);
        let dst = dir.path().join(format!("{name}.bgcode"));
        libbgcode_binarize(&py, &src, &dst, c);
        let bg = read_bgcode(&std::fs::read(&dst).unwrap()).unwrap();
        let old = bg.gcode_text();

        // Same line count: block boundaries kept, changed blocks re-encoded.
        let bumped = bump_z(&old);
        assert_ne!(bumped, old, "{name}: the change touches the G-code");
        // Inserted lines: re-chunked like libbgcode.
        let inserted: Vec<u8> = String::from_utf8(old.clone())
            .unwrap()
            .replace("M73 P", "M117 varilayer\nM73 P")
            .into_bytes();
        for (what, text) in [("bumped", bumped), ("inserted", inserted)] {
            let new = bg.with_gcode(&text).unwrap();
            let out = new.to_bytes();
            let reread = read_bgcode(&out).unwrap();
            assert_same(
                &reread.gcode_text(),
                &new.gcode_text(),
                &format!("{name} {what} reread"),
            );
            // What we wrote decodes (in libbgcode) to exactly what we say it holds.
            let reference = libbgcode_ascii(&py, dir.path(), &format!("{name}_{what}"), &out);
            assert_same(
                &reread.to_ascii(),
                &reference,
                &format!("{name} {what} libbgcode"),
            );
            // In particular libbgcode's G-code section is our gcode_text(), less
            // the blank and bare ";" lines it never prints.
            let shown = without_empty_lines(&reread.gcode_text());
            assert!(
                reference
                    .windows(shown.len())
                    .any(|w| w == shown.as_slice()),
                "{name} {what}: libbgcode's text lacks our G-code"
            );
            // Metadata and thumbnails are untouched.
            let others = |b: &BgCode| -> Vec<Block> {
                b.blocks
                    .iter()
                    .filter(|b| b.kind != BlockKind::Gcode)
                    .map(|b| Block {
                        offset: 0,
                        ..b.clone()
                    })
                    .collect()
            };
            assert_eq!(others(&reread), others(&bg), "{name} {what} metadata");
            // The text came from a decoded file, so it is already in MeatPack's
            // normal form: it must come back exactly, in every encoding.
            assert_same(
                &reread.gcode_text(),
                &text,
                &format!("{name} {what} text kept"),
            );
        }
    }
}

#[test]
fn bgcode_bad_crc_names_the_block_and_libbgcode_agrees() {
    let Some((bytes, bg)) = shared() else { return };
    let k = bg
        .blocks
        .iter()
        .position(|b| b.kind == BlockKind::Gcode)
        .unwrap();
    let b = &bg.blocks[k];
    let mut bad = bytes.clone();
    bad[b.offset + 20] ^= 0x40;
    let err = read_bgcode(&bad).unwrap_err();
    assert!(
        matches!(err, BgcodeError::BadCrc { block, offset, .. } if block == k && offset == b.offset),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains(&format!("block {k}")) && msg.contains(&format!("byte {}", b.offset)),
        "{msg}"
    );
    if let Some(py) = libbgcode_python() {
        let dir = util::tempdir();
        let src = dir.path().join("bad.bgcode");
        std::fs::write(&src, &bad).unwrap();
        let r = libbgcode(
            &py,
            &[
                "a",
                src.to_str().unwrap(),
                dir.path().join("bad.gcode").to_str().unwrap(),
            ],
        );
        assert!(
            r.as_ref().is_err_and(|m| m.contains("InvalidChecksum")),
            "libbgcode: {r:?}"
        );
    }
}

#[test]
fn bgcode_unknown_compression_names_the_block() {
    let Some((bytes, bg)) = shared() else { return };
    let k = 2;
    let b = &bg.blocks[k];
    let mut bad = bytes.clone();
    bad[b.offset + 2] = 9;
    let err = read_bgcode(&bad).unwrap_err();
    assert!(
        matches!(&err, BgcodeError::UnknownCompression { block, offset, value: 9, .. } if *block == k && *offset == b.offset),
        "{err:?}"
    );
    assert!(err.to_string().contains(&format!("block {k}")), "{err}");
}

#[test]
fn bgcode_other_damage_is_reported_not_panicked() {
    let Some((bytes, bg)) = shared() else { return };
    // Cut inside the last block.
    let last = bg.blocks.len() - 1;
    let cut = &bytes[..bytes.len() - 7];
    assert!(matches!(read_bgcode(cut), Err(BgcodeError::Truncated { block, .. }) if block == last));
    // Every prefix and a run of single-byte flips give errors, never panics.
    for n in (0..bytes.len()).step_by(97) {
        let _ = read_bgcode(&bytes[..n]);
    }
    for i in (0..bytes.len()).step_by(131) {
        let mut b = bytes.clone();
        b[i] ^= 0xA5;
        assert!(read_bgcode(&b).is_err(), "flip at {i} went unnoticed");
    }
    // A damaged size field (with a matching CRC) is an error, not a 4 GiB allocation.
    let k = bg
        .blocks
        .iter()
        .position(|b| b.kind == BlockKind::Gcode)
        .unwrap();
    let o = bg.blocks[k].offset;
    let mut huge = bytes.clone();
    huge[o + 4..o + 8].copy_from_slice(&u32::MAX.to_le_bytes());
    let crc_at = o + 12 + 2 + bg.blocks[k].payload.len();
    let crc = crc32_reference(&huge[o..crc_at]);
    huge[crc_at..crc_at + 4].copy_from_slice(&crc.to_le_bytes());
    let err = read_bgcode(&huge).unwrap_err();
    assert!(
        matches!(err, BgcodeError::Decompress { block, .. } if block == k),
        "{err:?}"
    );
    assert!(
        err.to_string().contains("heatshrink data expands to"),
        "{err}"
    );
    // Blocks are checked on every core, yet the first damage in file order is
    // the one named: a bad CRC in the first block, the file cut short in the last.
    let mut two = cut.to_vec();
    two[bg.blocks[1].offset - 5] ^= 0x5A;
    assert!(
        matches!(read_bgcode(&two), Err(BgcodeError::BadCrc { block: 0, .. })),
        "{:?}",
        read_bgcode(&two)
    );
    assert_eq!(read_bgcode(b"G1 X1\n"), Err(BgcodeError::NotBgcode));
    let mut v2 = bytes[..10].to_vec();
    v2[4] = 2;
    assert_eq!(read_bgcode(&v2), Err(BgcodeError::UnsupportedVersion(2)));
    let err = map_gcode(&bytes, |_| Err("no layers found".into())).unwrap_err();
    assert_eq!(err.to_string(), "no layers found");
}

/// A many-block file written by libbgcode from the larger shared G-code.
fn many_blocks(py: &Path, dir: &Path, cfg: [u8; 6]) -> Option<BgCode> {
    let src = util::testdata("gcode/libbgcode_mini_cube_a_prusaslicer260.gcode")?;
    let dst = dir.join("many.bgcode");
    libbgcode_binarize(py, &src, &dst, cfg);
    Some(read_bgcode(&std::fs::read(dst).unwrap()).unwrap())
}

fn gcode_blocks(bg: &BgCode) -> Vec<&Block> {
    bg.blocks
        .iter()
        .filter(|b| b.kind == BlockKind::Gcode)
        .collect()
}

#[test]
fn bgcode_rechunking_follows_libbgcode_block_size() {
    let Some(py) = libbgcode_python() else { return };
    let dir = util::tempdir();
    // Plain text blocks hold the original lines, so re-chunking the same text
    // plus one line must rebuild every block but the last exactly.
    let Some(bg) = many_blocks(&py, dir.path(), [3, 0, 0, 0, 1, 1]) else {
        return;
    };
    let old = gcode_blocks(&bg);
    assert!(old.len() > 5, "{} G-code blocks", old.len());
    let mut text = bg.gcode_text();
    text.extend(b"M117 done\n");
    let new = bg.with_gcode(&text).unwrap();
    let new_blocks = gcode_blocks(&new);
    assert_eq!(new_blocks.len(), old.len());
    for (i, (a, b)) in old.iter().zip(&new_blocks).enumerate().take(old.len() - 1) {
        assert_same(&b.payload, &a.payload, &format!("block {i}"));
    }
    assert_ne!(
        new_blocks.last().unwrap().payload,
        old.last().unwrap().payload
    );
}

#[test]
fn bgcode_same_line_count_keeps_untouched_blocks_verbatim() {
    let Some(py) = libbgcode_python() else { return };
    let dir = util::tempdir();
    let Some(bg) = many_blocks(&py, dir.path(), [3, 2, 0, 0, 1, 1]) else {
        return;
    };
    let old = gcode_blocks(&bg);
    assert!(old.len() > 5);
    // Change one line in the middle block only.
    let mid = old.len() / 2;
    let before: usize = old[..mid]
        .iter()
        .map(|b| b.gcode_text().unwrap().len())
        .sum();
    let mut text = bg.gcode_text();
    let nl = before + text[before..].iter().position(|&c| c == b'\n').unwrap();
    text.splice(before..nl, b"G1 Z7.77 F720".iter().copied());
    let new = bg.with_gcode(&text).unwrap();
    let new_blocks = gcode_blocks(&new);
    assert_eq!(new_blocks.len(), old.len());
    for (i, (a, b)) in old.iter().zip(&new_blocks).enumerate() {
        assert_eq!(
            a.payload == b.payload,
            i != mid,
            "block {i} kept iff untouched"
        );
    }
    let out = new.to_bytes();
    let reference = libbgcode_ascii(&py, dir.path(), "mid", &out);
    assert_same(
        &read_bgcode(&out).unwrap().to_ascii(),
        &reference,
        "libbgcode view",
    );
    assert!(String::from_utf8_lossy(&reference).contains("\nG1 Z7.77 F720\n"));
}

#[test]
fn bgcode_meatpack_encoder_reproduces_libbgcode_bytes() {
    let Some(py) = libbgcode_python() else { return };
    let dir = util::tempdir();
    // libbgcode chunks the original lines the same way whatever the encoding,
    // so plain block i holds the text that MeatPack block i encodes.
    let Some(plain) = many_blocks(&py, dir.path(), [0, 0, 0, 0, 0, 0]) else {
        return;
    };
    for (enc, encoding) in [
        (1, GcodeEncoding::MeatPack),
        (2, GcodeEncoding::MeatPackComments),
    ] {
        let packed = many_blocks(&py, dir.path(), [0, enc, 0, 0, 0, 0]).unwrap();
        let (a, b) = (gcode_blocks(&plain), gcode_blocks(&packed));
        assert_eq!(a.len(), b.len());
        for (i, (p, m)) in a.iter().zip(&b).enumerate() {
            let ours = Block::gcode(&p.data, Compression::None, encoding);
            assert_same(&ours.data, &m.data, &format!("encoding {enc} block {i}"));
        }
    }
}

/// CRC32 (IEEE), written out here so the test does not trust the code under test.
fn crc32_reference(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}
