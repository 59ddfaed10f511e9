//! Integration tests: batch runs of `apply`, `regrade` and `report` over many
//! files and folders. Every good file must end as the single-file command
//! leaves it, every bad one byte-identical, and the run must go on past
//! failures and say so.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Output;

use crate::util::{bin, copy_writable, tempdir, testdata, testdata_files, INCH_GCODE};

fn run(args: &[&str], inputs: &[&Path]) -> Output {
    bin()
        .args(args)
        .args(inputs)
        .output()
        .expect("run varilayer")
}

/// The last stderr line's counts: `varilayer: N done, M failed, T`.
fn summary_counts(stderr: &str) -> (usize, usize) {
    let last = stderr.trim_end().lines().last().unwrap_or_default();
    let rest = last
        .strip_prefix("varilayer: ")
        .unwrap_or_else(|| panic!("no summary line: {stderr}"));
    let words: Vec<&str> = rest.split([' ', ',']).filter(|w| !w.is_empty()).collect();
    assert_eq!(
        (words[1], words[3]),
        ("done", "failed"),
        "summary line: {last}"
    );
    (words[0].parse().unwrap(), words[2].parse().unwrap())
}

/// What the single-file command leaves: `Some(bytes)` on success, `None`
/// when it refuses the file (which it must then leave untouched).
fn single(args: &[&str], original: &Path, scratch: &Path) -> Option<Vec<u8>> {
    let copy = scratch.join(original.file_name().unwrap());
    std::fs::write(&copy, std::fs::read(original).unwrap()).unwrap();
    let o = run(args, &[&copy]);
    let after = std::fs::read(&copy).unwrap();
    if o.status.success() {
        Some(after)
    } else {
        assert_eq!(
            o.status.code(),
            Some(2),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert_eq!(
            after,
            std::fs::read(original).unwrap(),
            "{}: failed but changed",
            copy.display()
        );
        None
    }
}

/// Damaged files: a truncated 3MF zip, inch G-code, binary junk named
/// .gcode, and binary G-code with a bad CRC.
fn damaged(dir3mf: &Path, dirgcode: &Path) -> Vec<PathBuf> {
    let mut made = Vec::new();
    if let Some(p) = testdata("3mf/3mfsamples_sphere.3mf") {
        let bytes = std::fs::read(p).unwrap();
        let q = dir3mf.join("damaged_truncated.3mf");
        std::fs::write(&q, &bytes[..bytes.len() / 2]).unwrap();
        made.push(q);
    }
    let q = dirgcode.join("damaged_inches.gcode");
    std::fs::write(&q, INCH_GCODE).unwrap();
    made.push(q);
    let q = dirgcode.join("damaged_junk.gcode");
    // Deterministic noise: no RNG dependency, the same bytes on every run.
    let junk: Vec<u8> = (0u32..4096)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    std::fs::write(&q, junk).unwrap();
    made.push(q);
    if let Some(p) = testdata("gcode/libbgcode_mini_cube_ps2.8.1.bgcode") {
        let mut bytes = std::fs::read(p).unwrap();
        let n = bytes.len();
        bytes[n - 10] ^= 0x55;
        let sub = dirgcode.join("more");
        std::fs::create_dir_all(&sub).unwrap();
        let q = sub.join("damaged_crc.bgcode");
        std::fs::write(&q, bytes).unwrap();
        made.push(q);
    }
    made
}

/// Checks a finished batch: every file as the single-file command left it
/// (or untouched when that refused it), the failures named on stderr, the
/// summary's counts.
fn check_batch(
    o: &Output,
    expected: &BTreeMap<PathBuf, (Vec<u8>, Option<Vec<u8>>)>,
) -> BTreeMap<PathBuf, bool> {
    let stderr = String::from_utf8_lossy(&o.stderr);
    let mut ok = BTreeMap::new();
    for (path, (original, want)) in expected {
        let now = std::fs::read(path).unwrap();
        match want {
            Some(w) => assert!(
                &now == w,
                "{}: differs from the single-file run",
                path.display()
            ),
            None => {
                assert!(&now == original, "{}: bad file changed", path.display());
                let name = path.display().to_string();
                let lines: Vec<&str> = stderr
                    .lines()
                    .filter(|l| l.contains("failed:") && l.contains(&name))
                    .collect();
                assert_eq!(lines.len(), 1, "{name}: one failure line\n{stderr}");
            }
        }
        ok.insert(path.clone(), want.is_some());
    }
    let failed = ok.values().filter(|v| !**v).count();
    assert_eq!(
        summary_counts(&stderr),
        (ok.len() - failed, failed),
        "{stderr}"
    );
    assert_eq!(o.status.code(), Some(if failed > 0 { 2 } else { 0 }));
    ok
}

#[test]
fn batch_over_every_shared_3mf_and_gcode_with_damaged_files() {
    let Some(projects) = testdata_files("3mf", &["3mf"]) else {
        return;
    };
    let Some(gcodes) = testdata_files("gcode", &["gcode", "bgcode"]) else {
        return;
    };
    let (work, scratch) = (tempdir(), tempdir());
    let (d3, dg) = (work.path().join("3mf"), work.path().join("gcode"));
    std::fs::create_dir_all(&d3).unwrap();
    std::fs::create_dir_all(&dg).unwrap();
    let mut inputs3 = Vec::new();
    for p in &projects {
        let q = d3.join(p.file_name().unwrap());
        copy_writable(p, &q);
        inputs3.push(q);
    }
    let mut inputsg = Vec::new();
    for p in &gcodes {
        let q = dg.join(p.file_name().unwrap());
        copy_writable(p, &q);
        inputsg.push(q);
    }
    let bad = damaged(&d3, &dg);
    for d in bad.iter().cloned() {
        if d.starts_with(&d3) {
            inputs3.push(d)
        } else {
            inputsg.push(d)
        }
    }
    let expect = |args: &[&str], files: &[PathBuf]| {
        files
            .iter()
            .map(|f| {
                let original = std::fs::read(f).unwrap();
                (f.clone(), (original, single(args, f, scratch.path())))
            })
            .collect::<BTreeMap<_, _>>()
    };

    // apply over the folder, two at a time, text output.
    let want3 = expect(&["apply"], &inputs3);
    let o = run(&["apply", "-j", "2"], &[&d3]);
    let ok = check_batch(&o, &want3);
    eprintln!(
        "apply: {} of {} files done",
        ok.values().filter(|v| **v).count(),
        ok.len()
    );
    assert!(
        ok.values().filter(|v| **v).count() >= projects.len() / 2,
        "{ok:?}"
    );
    // Notes and warnings name their file.
    let stderr = String::from_utf8_lossy(&o.stderr);
    let warnings: Vec<&str> = stderr.lines().filter(|l| l.contains("warning:")).collect();
    assert!(!warnings.is_empty());
    for w in warnings {
        assert!(
            ok.keys().any(|p| w.contains(&p.display().to_string())),
            "{w}"
        );
    }
    let stdout = String::from_utf8_lossy(&o.stdout);
    for (path, good) in &ok {
        let header = format!("{}:", path.display());
        assert_eq!(
            stdout.lines().any(|l| l == header),
            *good,
            "{header}\n{stdout}"
        );
    }

    // regrade over the folder and its subfolder, all cores, JSON lines.
    let args = ["regrade", "--z-step", "0.04"];
    let wantg = expect(&args, &inputsg);
    let o = bin()
        .args(args)
        .args(["--recursive", "--format", "json"])
        .arg(&dg)
        .output()
        .unwrap();
    let ok = check_batch(&o, &wantg);
    eprintln!(
        "regrade: {} of {} files done",
        ok.values().filter(|v| **v).count(),
        ok.len()
    );
    for d in &bad {
        assert!(
            wantg.get(d).or(want3.get(d)).unwrap().1.is_none(),
            "{}: damaged, yet the single-file command took it",
            d.display()
        );
    }
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    assert_eq!(lines.len(), ok.len());
    for v in &lines {
        let file = PathBuf::from(v["file"].as_str().unwrap());
        assert_eq!(v["ok"].as_bool(), ok.get(&file).copied(), "{v}");
        if v["ok"] == true {
            assert!(v["regrade"]["layers"].as_u64().unwrap() > 0, "{v}");
        } else {
            assert!(
                v["error"]
                    .as_str()
                    .unwrap()
                    .contains(&*file.to_string_lossy()),
                "{v}"
            );
        }
    }
}

#[test]
fn folders_skip_subfolders_without_recursive_and_hidden_files() {
    let Some(small) = testdata("gcode/superslicer_test_4113_fan_mover.gcode") else {
        return;
    };
    let dir = tempdir();
    let sub = dir.path().join("sub");
    std::fs::create_dir_all(&sub).unwrap();
    for q in [
        dir.path().join("a.gcode"),
        dir.path().join("B.GCODE"),
        dir.path().join(".hidden.gcode"),
        sub.join("c.gcode"),
    ] {
        copy_writable(&small, &q);
    }
    std::fs::write(dir.path().join("notes.txt"), "not G-code").unwrap();
    let files = |extra: &[&str]| {
        let o = bin()
            .args(["regrade", "--z-step", "0.04", "--format", "json"])
            .args(extra)
            .arg(dir.path())
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let mut names: Vec<String> = String::from_utf8_lossy(&o.stdout)
            .lines()
            .map(|l| {
                let v: serde_json::Value = serde_json::from_str(l).unwrap();
                let p = PathBuf::from(v["file"].as_str().unwrap());
                p.strip_prefix(dir.path()).unwrap().display().to_string()
            })
            .collect();
        names.sort();
        names
    };
    assert_eq!(files(&[]), ["B.GCODE", "a.gcode"]);
    assert_eq!(
        files(&["--recursive"]),
        ["B.GCODE", "a.gcode", "sub/c.gcode"]
    );
    // The same file twice is worked on once.
    let a = dir.path().join("a.gcode");
    let o = run(
        &["regrade", "--z-step", "0.04"],
        &[&a, &a, &dir.path().join("./a.gcode")],
    );
    assert_eq!(summary_counts(&String::from_utf8_lossy(&o.stderr)), (1, 0));
}

#[test]
fn o_with_several_inputs_is_refused_and_nothing_changes() {
    let Some(small) = testdata("gcode/superslicer_test_4113_fan_mover.gcode") else {
        return;
    };
    let dir = tempdir();
    let (a, b) = (dir.path().join("a.gcode"), dir.path().join("b.gcode"));
    copy_writable(&small, &a);
    copy_writable(&small, &b);
    let out = dir.path().join("out.gcode");
    let o = bin()
        .args(["regrade", "--z-step", "0.04", "-o"])
        .arg(&out)
        .args([&a, &b])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("-o") && err.contains("2 inputs"), "{err}");
    assert!(!out.exists());
    let o = bin()
        .args(["report", "--gcode"])
        .args([&a, &a, &b])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--gcode names the layers of one model"));
    let orig = std::fs::read(&small).unwrap();
    assert_eq!(std::fs::read(&a).unwrap(), orig);
    assert_eq!(std::fs::read(&b).unwrap(), orig);
}

#[test]
fn report_batch_lines_equal_single_reports() {
    let Some(models) = testdata_files("stl", &["stl"]) else {
        return;
    };
    let models: Vec<&PathBuf> = models.iter().take(3).collect();
    let missing = PathBuf::from("/nonexistent/model.stl");
    let mut inputs: Vec<&Path> = models.iter().map(|p| p.as_path()).collect();
    inputs.push(&missing);
    let o = run(&["report", "--format", "json", "-j", "1"], &inputs);
    assert_eq!(o.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(summary_counts(&stderr), (models.len(), 1), "{stderr}");
    let mut seen = 0;
    for line in String::from_utf8_lossy(&o.stdout).lines() {
        let mut v: serde_json::Value = serde_json::from_str(line).unwrap();
        let m = v.as_object_mut().unwrap();
        let file = PathBuf::from(m.remove("file").unwrap().as_str().unwrap());
        let ok = m.remove("ok").unwrap();
        if file == missing {
            assert_eq!(ok, false);
            assert!(m["error"].as_str().unwrap().contains("model.stl"), "{line}");
            continue;
        }
        assert_eq!(ok, true);
        assert_eq!(
            v,
            crate::util::report_json(&file, &[] as &[&str]),
            "{}",
            file.display()
        );
        seen += 1;
    }
    assert_eq!(seen, models.len());
}

#[test]
fn a_mesh_whose_new_project_is_also_an_input_is_refused() {
    let (Some(stl), Some(project)) = (
        testdata("stl/prusaslicer_shape_box.stl"),
        testdata("3mf/3mfsamples_box.3mf"),
    ) else {
        return;
    };
    let dir = tempdir();
    let (mesh, proj) = (dir.path().join("box.stl"), dir.path().join("box.3mf"));
    copy_writable(&stl, &mesh);
    copy_writable(&project, &proj);
    let o = run(&["apply"], &[dir.path()]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(summary_counts(&err), (1, 1), "{err}");
    assert!(
        err.contains("box.stl") && err.contains("also an input"),
        "{err}"
    );
    assert_ne!(
        std::fs::read(&proj).unwrap(),
        std::fs::read(&project).unwrap(),
        "the project itself was applied"
    );
}

#[test]
fn progress_line_only_on_a_terminal_and_never_under_a_slicer_hook() {
    let Some(small) = testdata("gcode/superslicer_test_4113_fan_mover.gcode") else {
        return;
    };
    // `script` (util-linux) runs the command on a pseudo-terminal.
    let Some(script) = std::env::split_paths(&std::env::var_os("PATH").unwrap_or_default())
        .map(|d| d.join("script"))
        .find(|p| p.is_file())
    else {
        eprintln!("skipping: `script` is not installed");
        return;
    };
    let dir = tempdir();
    for n in ["a", "b", "c"] {
        copy_writable(&small, &dir.path().join(format!("{n}.gcode")));
    }
    let cmd = format!(
        "{} regrade --z-step 0.04 -j 1 {}",
        env!("CARGO_BIN_EXE_varilayer"),
        dir.path().display()
    );
    let on_tty = |hook: bool| {
        let mut c = std::process::Command::new(&script);
        c.args(["-qec", &cmd, "/dev/null"]);
        if hook {
            c.env("SLIC3R_PP_HOST", "File");
        }
        let o = c.output().unwrap();
        assert!(o.status.success());
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let tty = on_tty(false);
    assert!(
        tty.contains("\x1b[2K[0/3]") && tty.contains("[2/3]"),
        "{tty:?}"
    );
    assert!(tty.contains("ETA") && tty.contains("c.gcode"), "{tty:?}");
    assert!(tty.contains("3 done, 0 failed"), "{tty:?}");
    let hook = on_tty(true);
    assert!(
        !hook.contains('\x1b') && hook.contains("3 done, 0 failed"),
        "{hook:?}"
    );
    // On a pipe: each file's line and the summary, no progress; with
    // --quiet nothing at all.
    let o = run(&["regrade", "--z-step", "0.04"], &[dir.path()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.lines().count(), 4, "{err}");
    assert!(
        !err.contains('\x1b') && err.contains("3 done, 0 failed"),
        "{err}"
    );
    let o = run(&["regrade", "--z-step", "0.04", "-q"], &[dir.path()]);
    assert!(o.stderr.is_empty() && o.stdout.is_empty());
}

/// `--format csv` carries the JSON lines' figures: one row per file for
/// `regrade`, one per object for `apply`, failures as rows with their error.
#[test]
fn csv_rows_carry_the_json_figures() {
    let (Some(gcode), Some(chess)) = (
        testdata("gcode/duet_PrusaSlicer.gcode"),
        testdata("3mf/prusaslicer_xs_chess.3mf"),
    ) else {
        return;
    };
    let dir = tempdir();
    let (json_dir, csv_dir) = (dir.path().join("json"), dir.path().join("csv"));
    for d in [&json_dir, &csv_dir] {
        std::fs::create_dir(d).unwrap();
        copy_writable(&gcode, &d.join("a.gcode"));
        std::fs::write(d.join("inch.gcode"), INCH_GCODE).unwrap();
    }
    let o = run(
        &["regrade", "--z-step", "0.04", "--format", "json"],
        &[&json_dir],
    );
    let mut json: BTreeMap<String, serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            let name = Path::new(v["file"].as_str().unwrap()).file_name().unwrap();
            (name.to_string_lossy().into_owned(), v)
        })
        .collect();
    let o = run(
        &["regrade", "--z-step", "0.04", "--format", "csv"],
        &[&csv_dir],
    );
    assert_eq!(o.status.code(), Some(2), "the inch file fails");
    let text = String::from_utf8(o.stdout).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(&header[..4], ["file", "ok", "error", "layers"]);
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 2, "{text}");
    for row in rows {
        let cells: Vec<&str> = row.split(',').collect();
        let name = Path::new(cells[0]).file_name().unwrap().to_string_lossy();
        let j = json.remove(name.as_ref()).unwrap();
        assert_eq!(cells[col("ok")], j["ok"].to_string(), "{row}");
        if j["ok"] == true {
            for k in ["layers", "layers_changed", "lines_changed"] {
                assert_eq!(cells[col(k)], j["regrade"][k].to_string(), "{k}: {row}");
            }
        } else {
            assert!(row.contains("inches"), "{row}");
        }
    }
    // apply: a row per object of the 16-object chess set, and one for a mesh.
    copy_writable(&chess, &dir.path().join("chess.3mf"));
    std::fs::write(
        dir.path().join("cone.stl"),
        varilayer::mesh::write_binary_stl(&varilayer::shapes::cone(45.0, 10.0, 48), "cone"),
    )
    .unwrap();
    let o = run(&["apply", "--format", "csv"], &[dir.path()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8(o.stdout).unwrap();
    let rows: Vec<&str> = text.lines().skip(1).collect();
    assert_eq!(
        rows.iter().filter(|r| r.contains("chess.3mf")).count(),
        16,
        "{text}"
    );
    assert_eq!(
        rows.iter().filter(|r| r.contains("cone.stl")).count(),
        1,
        "{text}"
    );
}
