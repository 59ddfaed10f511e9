//! The README and the guides say what varilayer does by example: every
//! `varilayer` line of their `sh` blocks runs (through `sh`, as a user types
//! it) on fixtures made here, and every `console` transcript prints what it
//! shows. The Rust blocks run as doctests (`src/lib.rs`, `guides`).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use crate::util::{benchy, copy_writable, prusa_gcode, slicer, tempdir, testdata, REAR_SEAMS};
use varilayer::mesh::write_binary_stl;
use varilayer::shapes;

/// A code block of a Markdown file: its tag, first line number and lines.
struct Block {
    file: String,
    tag: String,
    line: usize,
    lines: Vec<String>,
}

fn blocks() -> Vec<Block> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = vec![root.join("README.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root.join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    docs.sort();
    files.extend(docs);
    let mut out = Vec::new();
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        let name = f.strip_prefix(root).unwrap().display().to_string();
        let mut open: Option<Block> = None;
        for (i, l) in text.lines().enumerate() {
            if let Some(tag) = l.trim_start().strip_prefix("```") {
                match open.take() {
                    Some(b) => out.push(b),
                    None => {
                        open = Some(Block {
                            file: name.clone(),
                            tag: tag.trim().to_string(),
                            line: i + 1,
                            lines: Vec::new(),
                        })
                    }
                }
            } else if let Some(b) = &mut open {
                b.lines.push(l.to_string());
            }
        }
        assert!(open.is_none(), "{name}: a code block is not closed");
    }
    out
}

/// Every code block says what it is: a bare fence would be compiled as Rust
/// by the doctests and read as nothing here.
#[test]
fn every_code_block_has_a_tag() {
    let known = ["sh", "console", "text", "rust", "json", "yaml", "toml"];
    for b in blocks() {
        assert!(
            known.contains(&b.tag.as_str()),
            "{}:{}: code block tagged {:?}; use one of {known:?}",
            b.file,
            b.line,
            b.tag
        );
    }
}

/// The folder every example runs in, with the files the examples name.
struct Fixtures {
    _dir: tempfile::TempDir,
    path: PathBuf,
    bin_dir: PathBuf,
}

fn fixtures() -> Option<Fixtures> {
    let ps = slicer("prusa-slicer")?;
    let mesh = benchy()?;
    let chess = testdata("3mf/prusaslicer_xs_chess.3mf")?;
    let orca = testdata("3mf/orca_handy_Voron_Design_Cube_v7.3mf")?;
    let stl = testdata("stl")?;
    let recipes = testdata("generated_recipes")?;
    let dir = tempdir();
    let d = dir.path().to_path_buf();
    std::fs::write(d.join("benchy.stl"), write_binary_stl(&mesh, "3DBenchy")).unwrap();
    // Tall enough for the guides' edits at z = 12.5 and 20..25.
    let part = shapes::sphere(15.0, 48, 96);
    std::fs::write(d.join("part.stl"), write_binary_stl(&part, "part")).unwrap();
    copy_writable(&chess, &d.join("project.3mf"));
    copy_writable(&orca, &d.join("orca.3mf"));
    std::os::unix::fs::symlink(&stl, d.join("stl")).unwrap();
    std::os::unix::fs::symlink(&recipes, d.join("generated_recipes")).unwrap();
    std::fs::create_dir(d.join("examples")).unwrap();
    let tower = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/tower.stl");
    std::fs::copy(&tower, d.join("examples/tower.stl")).unwrap();
    // Finished G-code from a real slicer, alone and in folders.
    let gcode = prusa_gcode(
        &ps,
        &d.join("part.stl"),
        // The docs show the G-code's layers, not where loops start.
        &[
            "--layer-height".as_ref(),
            "0.15".as_ref(),
            REAR_SEAMS[0].as_ref(),
            REAR_SEAMS[1].as_ref(),
        ],
        &d.join("print.gcode"),
    );
    for sub in ["prints", "prints/old"] {
        std::fs::create_dir_all(d.join(sub)).unwrap();
        std::fs::copy(&gcode, d.join(sub).join("a.gcode")).unwrap();
    }
    for sub in ["projects", "models"] {
        std::fs::create_dir(d.join(sub)).unwrap();
        std::fs::copy(d.join("part.stl"), d.join(sub).join("part.stl")).unwrap();
    }
    copy_writable(&chess, &d.join("projects/chess.3mf"));
    let bin_dir = Path::new(env!("CARGO_BIN_EXE_varilayer"))
        .parent()
        .unwrap()
        .to_path_buf();
    Some(Fixtures {
        _dir: dir,
        path: d,
        bin_dir,
    })
}

/// Runs one documented line through `sh` in the fixtures, with the built
/// binary first on PATH and HOME there (for `~/prints`). The editor is told
/// not to open a browser and stops when its stdin pipe closes.
fn run_line(fx: &Fixtures, line: &str) -> (bool, String) {
    let mut cmd = line.to_string();
    if let Some(rest) = cmd.strip_prefix("cargo run --release -- ") {
        cmd = format!("varilayer {rest}");
    }
    if cmd.starts_with("varilayer edit ") && !cmd.contains("--no-open") {
        cmd = format!("{cmd} --no-open");
    }
    let path = format!(
        "{}:{}",
        fx.bin_dir.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let out = Command::new("sh")
        .arg("-c")
        .arg(&cmd)
        .current_dir(&fx.path)
        .env("PATH", path)
        .env("HOME", &fx.path)
        .stdin(Stdio::piped())
        .output()
        .expect("run sh");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

/// A shell line without its trailing `# comment`.
fn command_of(line: &str) -> Option<String> {
    let l = line.trim();
    let l = l.split(" #").next().unwrap().trim();
    (l.starts_with("varilayer ") || l.starts_with("cargo run --release -- ")).then(|| l.to_string())
}

#[test]
fn every_documented_command_runs() {
    let Some(fx) = fixtures() else { return };
    let mut ran = 0;
    for b in blocks().iter().filter(|b| b.tag == "sh") {
        for (k, l) in b.lines.iter().enumerate() {
            let Some(cmd) = command_of(l) else { continue };
            let (ok, text) = run_line(&fx, &cmd);
            assert!(ok, "{}:{}: `{cmd}` failed:\n{text}", b.file, b.line + 1 + k);
            ran += 1;
        }
    }
    eprintln!("ran {ran} documented commands");
    assert!(ran >= 20, "only {ran} documented commands found");
}

/// Whitespace-insensitive form of an output line.
fn squeeze(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

#[test]
fn every_documented_transcript_prints_what_it_shows() {
    let Some(fx) = fixtures() else { return };
    let mut checked = 0;
    for b in blocks().iter().filter(|b| b.tag == "console") {
        let mut i = 0;
        while i < b.lines.len() {
            let Some(cmd) = b.lines[i].strip_prefix("$ ") else {
                panic!(
                    "{}:{}: a transcript starts with `$ `",
                    b.file,
                    b.line + 1 + i
                );
            };
            let (ok, text) = run_line(&fx, cmd);
            assert!(ok, "{}: `{cmd}` failed:\n{text}", b.file);
            let got: Vec<String> = text.lines().map(squeeze).collect();
            i += 1;
            while i < b.lines.len() && !b.lines[i].starts_with("$ ") {
                let shown = squeeze(&b.lines[i]);
                if shown != "..." && !shown.is_empty() {
                    assert!(
                        got.contains(&shown),
                        "{}:{}: `{cmd}` does not print `{shown}`; it prints:\n{text}",
                        b.file,
                        b.line + 1 + i
                    );
                    checked += 1;
                }
                i += 1;
            }
        }
    }
    assert!(checked >= 5, "only {checked} transcript lines checked");
}
