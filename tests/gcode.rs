//! Integration tests: the G-code regrader and the Slic3r-family
//! post-processing hook.
//!
//! The invariant checker here is written independently of the rewriter: its
//! own tokenizer (whitespace words), its own modal tracking and its own idea
//! of the expected ratio (new stated height / old stated height, or the ratio
//! of Z gaps between distinct extrusion heights).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::util::{bin, slicer, tempdir, testdata, REAR_SEAMS};
use varilayer::gcode::{regrade_bytes, RegradeOptions};

macro_rules! snap {
    ($name:expr, $v:expr) => {
        insta::with_settings!({ snapshot_path => concat!(env!("CARGO_MANIFEST_DIR"), "/snapshots"),
                                prepend_module_to_snapshot => false }, { insta::assert_snapshot!($name, $v); })
    };
}

// ---------------------------------------------------------------------------
// The independent invariant checker.

/// A move as the checker sees it.
#[derive(Debug, Default, Clone)]
struct Mv {
    code: String,
    words: Vec<(char, String)>,
}

fn split_comment(line: &str) -> (&str, &str) {
    match line.find(';') {
        Some(i) => (&line[..i], &line[i..]),
        None => (line, ""),
    }
}

fn parse_move(code_part: &str) -> Option<Mv> {
    let mut it = code_part.split_ascii_whitespace();
    let code = it.next()?.to_ascii_uppercase();
    if !matches!(
        code.as_str(),
        "G0" | "G1" | "G2" | "G3" | "G92" | "G00" | "G01" | "G02" | "G03"
    ) {
        return None;
    }
    let words = it
        .filter_map(|w| {
            let mut c = w.chars();
            let l = c.next()?.to_ascii_uppercase();
            Some((l, c.as_str().to_string()))
        })
        .collect();
    Some(Mv { code, words })
}

fn word(m: &Mv, l: char) -> Option<f64> {
    m.words
        .iter()
        .find(|(c, _)| *c == l)
        .and_then(|(_, v)| v.parse().ok())
}

const TAGS: [&str; 4] = [";Z:", ";HEIGHT:", "; Z_HEIGHT:", "; LAYER_HEIGHT:"];

fn tag_of(line: &str) -> Option<(&'static str, f64)> {
    let t = line.trim_ascii_start();
    TAGS.iter()
        .find(|p| t.starts_with(**p))
        .and_then(|p| t[p.len()..].trim_ascii().parse().ok().map(|v| (*p, v)))
}

#[derive(Default)]
struct Side {
    rel_pos: bool,
    rel_e: bool,
    pos: [f64; 4],
    stated: Option<f64>,
}

impl Side {
    /// Returns (z, e delta, xy moved) for a motion line.
    fn apply(&mut self, line: &str) -> Option<(f64, Option<f64>, bool)> {
        let (code, comment) = split_comment(line);
        if code.trim_ascii().is_empty() {
            if let Some((t, v)) = tag_of(comment) {
                if t.contains("HEIGHT") {
                    self.stated = Some(v);
                }
            }
            return None;
        }
        let first = code
            .split_ascii_whitespace()
            .next()
            .unwrap_or("")
            .to_ascii_uppercase();
        match first.as_str() {
            "G90" => self.rel_pos = false,
            "G91" => self.rel_pos = true,
            "M82" => self.rel_e = false,
            "M83" => self.rel_e = true,
            _ => {}
        }
        let m = parse_move(code)?;
        if m.code == "G92" {
            for (i, l) in ['X', 'Y', 'Z', 'E'].into_iter().enumerate() {
                if let Some(v) = word(&m, l) {
                    self.pos[i] = v;
                }
            }
            return None;
        }
        let mut xy = m.code.ends_with('2') || m.code.ends_with('3');
        for (i, l) in ['X', 'Y', 'Z'].into_iter().enumerate() {
            if let Some(v) = word(&m, l) {
                let new = if self.rel_pos { self.pos[i] + v } else { v };
                if i < 2 && new != self.pos[i] {
                    xy = true;
                }
                self.pos[i] = new;
            }
        }
        let de = word(&m, 'E').map(|e| {
            let d = if self.rel_e || self.rel_pos {
                e
            } else {
                e - self.pos[3]
            };
            self.pos[3] += d;
            d
        });
        Some((self.pos[2], de, xy))
    }
}

fn strip_ze(code: &str) -> String {
    code.split_ascii_whitespace()
        .filter(|w| !matches!(w.chars().next(), Some('Z' | 'z' | 'E' | 'e')))
        .collect::<Vec<_>>()
        .join(" ")
}

fn on_lattice(z: f64, step: f64, origin: f64) -> bool {
    let k = (z - origin) / step;
    (k - k.round()).abs() < 1e-6
}

#[derive(Debug, Default)]
pub(crate) struct Checked {
    pub(crate) extruding: usize,
    retractions: usize,
    pub(crate) layers: usize,
    e_old: f64,
    e_new: f64,
}

/// Checks every invariant of a regrade between `old` and `new`.
/// `continuous`: spiral-vase G-code, whose Z rises within layers (only the
/// order and the bounded shift are checked for Z).
pub(crate) fn check(old: &str, new: &str, step: f64, origin: f64, continuous: bool) -> Checked {
    let (ol, nl): (Vec<&str>, Vec<&str>) = (old.lines().collect(), new.lines().collect());
    assert_eq!(ol.len(), nl.len(), "same number of lines");
    let (mut a, mut b) = (Side::default(), Side::default());
    // Start G-code (before the first layer marker) is left alone: its moves keep ratio 1.
    let is_marker = |l: &str| {
        let t = l.trim_ascii();
        t == ";LAYER_CHANGE"
            || t == "; CHANGE_LAYER"
            || t.starts_with(";LAYER:")
            || t.contains("; move to next layer")
    };
    let first_layer = ol.iter().position(|l| is_marker(l)).unwrap_or(0);
    let mut region = 0usize;
    let mut region_tops: BTreeMap<usize, (f64, f64)> = BTreeMap::new();
    let mut extrusions = Vec::new(); // (line, old z, new z, old de, new de, old stated, new stated)
    let mut out = Checked::default();
    for (i, (o, n)) in ol.iter().zip(&nl).enumerate() {
        let (oc, ocm) = split_comment(o);
        let (nc, ncm) = split_comment(n);
        assert!(
            oc == nc || strip_ze(oc) == strip_ze(nc),
            "line {}: same command and same X/Y/I/J/R/F words: {oc:?} -> {nc:?}",
            i + 1
        );
        if ocm != ncm {
            let (ot, nt) = (tag_of(ocm), tag_of(ncm));
            assert!(
                ot.is_some() && nt.map(|t| t.0) == ot.map(|t| t.0),
                "line {}: only layer tags may change: {o:?} -> {n:?}",
                i + 1
            );
        }
        region += usize::from(is_marker(o));
        let (ra, rb) = (a.apply(o), b.apply(n));
        let (Some((oz, ode, oxy)), Some((nz, nde, _))) = (ra, rb) else {
            continue;
        };
        match (ode, nde) {
            (Some(od), Some(nd)) if oxy && od > 1e-12 => {
                extrusions.push((i, oz, nz, od, nd, a.stated, b.stated, region));
                let t = region_tops.entry(region).or_insert((oz, nz));
                *t = (t.0.max(oz), t.1.max(nz));
            }
            (Some(od), Some(nd)) => {
                out.retractions += 1;
                assert!(
                    (od - nd).abs() < 2e-5,
                    "line {}: retraction/non-extruding E changed {od} -> {nd}",
                    i + 1
                );
            }
            (None, None) => {}
            _ => panic!("line {}: E word appeared or vanished", i + 1),
        }
    }
    // Distinct extrusion heights, old → new, for the Z-gap ratio and the lattice check.
    let mut heights: BTreeMap<i64, f64> = BTreeMap::new();
    let key = |z: f64| (z * 1e6).round() as i64;
    for &(i, oz, nz, ..) in &extrusions {
        if i < first_layer {
            continue;
        }
        let prev = heights.insert(key(oz), nz);
        if !continuous {
            assert!(
                prev.is_none_or(|p| (p - nz).abs() < 1e-9),
                "line {}: Z {oz} maps to two heights",
                i + 1
            );
            assert!(
                on_lattice(nz, step, origin),
                "line {}: extruding Z {nz} (was {oz}) is off the lattice",
                i + 1
            );
        }
        assert!(
            (nz - oz).abs() <= step + 1e-9,
            "line {}: Z moved more than a step: {oz} -> {nz}",
            i + 1
        );
    }
    let olds: Vec<(f64, f64)> = heights.iter().map(|(k, v)| (*k as f64 / 1e6, *v)).collect();
    for w in olds.windows(2) {
        assert!(
            w[1].1 >= w[0].1 - 1e-9,
            "order of heights preserved: {:?}",
            w
        );
    }
    out.layers = olds.len();
    for &(i, oz, nz, od, nd, os, ns, reg) in &extrusions {
        let ratio = if i < first_layer {
            1.0
        } else {
            match (os, ns) {
                (Some(os), Some(ns)) => ns / os,
                _ if continuous => {
                    // Spiral vase: Z rises within a layer; the layer's ratio is
                    // that of its top above the previous layer's top.
                    let (to, tn) = region_tops[&reg];
                    let (po, pn) = region_tops
                        .range(..reg)
                        .next_back()
                        .map_or((origin, origin), |(_, v)| *v);
                    (tn - pn) / (to - po)
                }
                _ => {
                    let j = olds.partition_point(|p| p.0 < oz - 1e-7);
                    let (po, pn) = if j == 0 {
                        (origin, origin)
                    } else {
                        olds[j - 1]
                    };
                    (nz - pn) / (oz - po)
                }
            }
        };
        let tol = 1e-5 + 1e-9 * od.abs();
        assert!(
            (nd - od * ratio).abs() <= tol,
            "line {}: E {nd} != {od} x {ratio} (Z {oz} -> {nz})",
            i + 1
        );
        out.extruding += 1;
        out.e_old += od;
        out.e_new += nd;
    }
    // Total volume follows Σ ratio × layer volume.
    let mut per_layer: BTreeMap<i64, (f64, f64)> = BTreeMap::new();
    for &(_, oz, _, od, nd, ..) in &extrusions {
        let e = per_layer.entry(key(oz)).or_default();
        e.0 += od;
        e.1 += nd;
    }
    let total_new: f64 = per_layer.values().map(|v| v.1).sum();
    assert!((total_new - out.e_new).abs() < 1e-6 * out.e_new.max(1.0));
    out
}

fn opts(step: f64) -> RegradeOptions {
    RegradeOptions {
        z_step: step,
        ..RegradeOptions::default()
    }
}

pub(crate) fn is_vase(name: &str, text: &str) -> bool {
    name.contains("spiral") || name.contains("vase") || text.contains("; spiral_vase = 1")
}

/// Regrades, checks the invariants and idempotence; returns the output.
fn regrade_and_check(
    name: &str,
    old: &[u8],
    step: f64,
) -> (String, varilayer::gcode::RegradeSummary) {
    let (new, summary) = regrade_bytes(old, &opts(step)).unwrap_or_else(|e| panic!("{name}: {e}"));
    let (o, n) = (
        String::from_utf8_lossy(old),
        String::from_utf8_lossy(&new).into_owned(),
    );
    let c = check(&o, &n, step, 0.0, is_vase(name, &o));
    assert!(c.extruding > 0, "{name}: nothing checked");
    let (again, s2) = regrade_bytes(&new, &opts(step)).unwrap();
    assert!(
        again == new,
        "{name}: regrading a graded file changed it ({} lines)",
        s2.lines_changed
    );
    (n, summary)
}

/// The snapshot text: the summary, then the first changed lines as old → new.
fn excerpt(old: &str, new: &str, summary: &varilayer::gcode::RegradeSummary, max: usize) -> String {
    let mut s = format!("{}\n", summary.report());
    let mut n = 0;
    for (i, (o, w)) in old.lines().zip(new.lines()).enumerate() {
        if o != w {
            s += &format!("{:>6}- {o}\n{:>6}+ {w}\n", i + 1, i + 1);
            n += 1;
            if n == max {
                break;
            }
        }
    }
    s
}

const FILES: [&str; 18] = [
    "gcode/bambustudio_25_reference_plate_1.gcode",
    "gcode/duet_Cura.gcode",
    "gcode/duet_PrusaSlicer.gcode",
    "gcode/duet_Slic3r.gcode",
    "gcode/gcodepreview_benchy_prusaslicer261.gcode",
    "gcode/gcodepreview_duplo_tracks_slic3rpe1362.gcode",
    "gcode/gcodepreview_plant-sign_prusaslicer274_arcs.gcode",
    "gcode/gcodepreview_puzzle_all_cura231.gcode",
    "gcode/gcodepreview_ripple_vase_fullcontrol.gcode",
    "gcode/gcodepreview_screw_prusaslicer274_arcs.gcode",
    "gcode/gcodepreview_vase_prusaslicer274_spiral.gcode",
    "gcode/generated_curaengine4130_sphere_adaptive_absE.gcode",
    "gcode/generated_prusaslicer250_sphere_vlh_marlin2_relE.gcode",
    "gcode/generated_prusaslicer250_sphere_vlh_rrf_relE_fwretract.gcode",
    "gcode/generated_slic3r130_sphere_adaptive_fwretract_absE.gcode",
    "gcode/libbgcode_mini_cube_a_prusaslicer260.gcode",
    "gcode/printrun_testgeometry_prusaslicer291_arcs.gcode",
    "gcode/superslicer_test_4113_fan_mover.gcode",
];

#[test]
fn every_testdata_file_snapshot_invariants_idempotence() {
    for rel in FILES {
        let Some(p) = testdata(rel) else { continue };
        let name = Path::new(rel)
            .file_stem()
            .unwrap()
            .to_string_lossy()
            .into_owned();
        let old = std::fs::read(&p).unwrap();
        let snap_name = format!("gcode_{}", name.replace(['-', '.'], "_"));
        if name.contains("ripple") {
            // FullControl's non-planar vase has continuous Z: refused, not mangled.
            let err = regrade_bytes(&old, &opts(0.04)).unwrap_err().to_string();
            snap!(snap_name, err);
            continue;
        }
        // 0.04 (a full step of an 8 mm lead screw) and a fine 0.0025 (4 decimals).
        let (new, summary) = regrade_and_check(&name, &old, 0.04);
        snap!(
            snap_name,
            excerpt(&String::from_utf8_lossy(&old), &new, &summary, 30)
        );
        let (_, fine) = regrade_and_check(&name, &old, 0.0025);
        assert!(
            fine.max_abs_dz <= 0.00125 + 1e-9,
            "{name}: fine step moved a layer by {}",
            fine.max_abs_dz
        );
    }
}

#[test]
fn binary_gcode_is_regraded_in_place() {
    let Some(p) = testdata("gcode/libbgcode_mini_cube_ps2.8.1.bgcode") else {
        return;
    };
    let before = std::fs::read(&p).unwrap();
    // The text API refuses binary input; the CLI decodes it.
    let err = regrade_bytes(&before, &opts(0.04)).unwrap_err();
    assert!(matches!(err, varilayer::gcode::GcodeError::Binary));
    let dir = tempdir();
    // PrusaSlicer's temporary name ends in .gcode even for binary output.
    let q = dir.path().join("cube.gcode");
    std::fs::write(&q, &before).unwrap();
    let o = bin()
        .args(["regrade", "--z-step", "0.03"])
        .arg(&q)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let after = std::fs::read(&q).unwrap();
    assert_ne!(after, before, "the layers were moved");
    let (old, new) = (
        varilayer::bgcode::read_bgcode(&before).unwrap(),
        varilayer::bgcode::read_bgcode(&after).unwrap(),
    );
    // Metadata and thumbnails byte for byte; G-code blocks keep their parameters.
    let kinds = |b: &varilayer::bgcode::BgCode| -> Vec<_> {
        b.blocks
            .iter()
            .map(|x| (x.kind, x.compression, x.params.clone()))
            .collect()
    };
    assert_eq!(kinds(&old), kinds(&new));
    for (x, y) in old.blocks.iter().zip(&new.blocks) {
        if x.kind != varilayer::bgcode::BlockKind::Gcode {
            assert_eq!(x.payload, y.payload, "{:?} block changed", x.kind);
        }
    }
    // The regraded text passes the same invariant check as text G-code.
    let (ot, nt) = (old.gcode_text(), new.gcode_text());
    check(
        &String::from_utf8_lossy(&ot),
        &String::from_utf8_lossy(&nt),
        0.03,
        0.0,
        false,
    );
    // Idempotent: a second run changes nothing.
    let o = bin()
        .args(["regrade", "--z-step", "0.03"])
        .arg(&q)
        .output()
        .unwrap();
    assert!(o.status.success());
    assert_eq!(std::fs::read(&q).unwrap(), after);
}

// ---------------------------------------------------------------------------
// G-code made here with the real slicers.

fn run_ok(cmd: &mut Command) {
    let o = cmd.output().unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
    assert!(
        o.status.success(),
        "{cmd:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Regrades a file a slicer made in this run. Its snapshot holds only what
/// the slicer repeats exactly (PrusaSlicer's CLI varies fan lines between
/// runs): the layer table old top → new top and stated heights, and the ratio range.
fn regrade_generated(name: &str, gcode: &Path, step: f64) -> String {
    let old = std::fs::read(gcode).unwrap();
    let (new, summary) = regrade_and_check(name, &old, step);
    assert!(summary.layers > 5, "{name}: {} layers", summary.layers);
    let (lo, ln) = (
        varilayer::gcode::gcode_layers(&old).unwrap(),
        varilayer::gcode::gcode_layers(new.as_bytes()).unwrap(),
    );
    assert_eq!(lo.len(), ln.len());
    let mut s = format!(
        "{name}: {} layers by {}, {} changed, largest |dZ| {:.4}, E ratio {:.4}..{:.4}\n",
        summary.layers,
        summary.marker,
        summary.layers_changed,
        summary.max_abs_dz,
        summary.min_ratio,
        summary.max_ratio
    );
    for (o, n) in lo.iter().zip(&ln).take(12) {
        let h = |l: &varilayer::gcode::GcodeLayer| {
            l.stated_height.map_or("-".to_string(), |h| format!("{h}"))
        };
        s += &format!(
            "  top {} -> {}  stated {} -> {}\n",
            o.top,
            n.top,
            h(o),
            h(n)
        );
    }
    s
}

#[test]
fn prusa_slicer_generated_variants() {
    let (Some(ps), Some(ini), Some(vlh), Some(sphere)) = (
        slicer("prusa-slicer"),
        testdata("generated_recipes/ps_marlin2_relE.ini"),
        testdata("3mf/generated_prusaslicer250_sphere_variable_layer_height.3mf"),
        testdata("stl/prusaslicer_shape_sphere.stl"),
    ) else {
        return;
    };
    let fw = testdata("generated_recipes/ps_rrf_relE_fwretract.ini").unwrap();
    let dir = tempdir();
    let cone = testdata("stl/prusaslicer_shape_cone.stl").unwrap();
    let variants: [(&str, &Path, &Path, &[&str]); 5] = [
        ("ps_vlh_relE", &ini, &vlh, &[]),
        (
            "ps_vlh_absE_lift",
            &ini,
            &vlh,
            &[
                "--use-relative-e-distances=0",
                "--before-layer-gcode=",
                "--retract-lift=0.4",
            ],
        ),
        ("ps_vlh_fwretract", &fw, &vlh, &[]),
        (
            "ps_vase_cone",
            &ini,
            &cone,
            &[
                "--spiral-vase",
                "--perimeters=1",
                "--top-solid-layers=0",
                "--fill-density=0",
                "--layer-height=0.15",
            ],
        ),
        (
            "ps_uniform013_lift",
            &ini,
            &sphere,
            &["--layer-height=0.13", "--retract-lift=0.6"],
        ),
    ];
    let mut all = String::new();
    for (name, cfg, model, extra) in variants {
        let out = dir.path().join(format!("{name}.gcode"));
        run_ok(
            Command::new(&ps)
                .arg("--load")
                .arg(cfg)
                .args(extra)
                .args(REAR_SEAMS)
                .args(["--center", "125,105", "--export-gcode", "-o"])
                .arg(&out)
                .arg(model),
        );
        all += &regrade_generated(name, &out, 0.04);
        all += "\n";
    }
    snap!("gcode_generated_prusaslicer", all);
}

#[test]
fn slic3r_generated_adaptive_fwretract_abs_e() {
    let (Some(s3), Some(ini), Some(stl)) = (
        slicer("slic3r"),
        testdata("generated_recipes/slic3r130_adaptive.ini"),
        testdata("stl/calibshapes_Overhang.stl"),
    ) else {
        return;
    };
    let dir = tempdir();
    let mut all = String::new();
    for (name, extra) in [
        ("slic3r_adaptive_absE_fw", &[][..]),
        (
            "slic3r_adaptive_relE_nocomments",
            &["--use-relative-e-distances", "--no-gcode-comments"][..],
        ),
    ] {
        let out = dir.path().join(format!("{name}.gcode"));
        run_ok(
            Command::new(&s3)
                .arg("--load")
                .arg(&ini)
                .args(extra)
                .arg("--no-gui")
                .arg("-o")
                .arg(&out)
                .arg(&stl),
        );
        all += &regrade_generated(name, &out, 0.04);
        all += "\n";
    }
    snap!("gcode_generated_slic3r", all);
}

/// `fdmprinter.def.json` for CuraEngine: the system copy, `$VARILAYER_CURA_DEFINITIONS`,
/// or Debian's `cura` package fetched with `apt-get download` and unpacked with `dpkg -x`.
fn cura_definitions(tmp: &Path) -> Option<PathBuf> {
    let candidates = [
        std::env::var_os("VARILAYER_CURA_DEFINITIONS").map(PathBuf::from),
        Some(PathBuf::from("/usr/share/cura/resources/definitions")),
    ];
    for c in candidates.into_iter().flatten() {
        if c.join("fdmprinter.def.json").is_file() {
            return Some(c.join("fdmprinter.def.json"));
        }
    }
    let ok = Command::new("apt-get")
        .arg("download")
        .arg("cura")
        .current_dir(tmp)
        .output()
        .is_ok_and(|o| o.status.success());
    let deb = std::fs::read_dir(tmp)
        .ok()?
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|e| e == "deb"));
    if let (true, Some(deb)) = (ok, deb) {
        let x = tmp.join("cura");
        if Command::new("dpkg")
            .arg("-x")
            .arg(&deb)
            .arg(&x)
            .status()
            .is_ok_and(|s| s.success())
        {
            let p = x.join("usr/share/cura/resources/definitions/fdmprinter.def.json");
            if p.is_file() {
                return Some(p);
            }
        }
    }
    if std::env::var("VARILAYER_REQUIRE_SLICERS").as_deref() == Ok("1") {
        panic!("fdmprinter.def.json not found (install Debian's `cura` package or set VARILAYER_CURA_DEFINITIONS)");
    }
    eprintln!("skipping: no fdmprinter.def.json (set VARILAYER_CURA_DEFINITIONS)");
    None
}

#[test]
fn cura_engine_generated_adaptive_abs_and_rel_e_vase_fwretract() {
    let (Some(ce), Some(args), Some(stl)) = (
        slicer("CuraEngine"),
        testdata("generated_recipes/curaengine4130_args.txt"),
        testdata("stl/prusaslicer_shape_sphere.stl"),
    ) else {
        return;
    };
    let dir = tempdir();
    let Some(defs) = cura_definitions(dir.path()) else {
        return;
    };
    let base: Vec<String> = std::fs::read_to_string(args)
        .unwrap()
        .split_whitespace()
        .map(String::from)
        .collect();
    let mut all = String::new();
    for (name, extra) in [
        ("cura_adaptive_absE", &[][..]),
        (
            "cura_adaptive_relE_fwretract",
            &[
                "-s",
                "relative_extrusion=true",
                "-s",
                "machine_firmware_retract=true",
            ][..],
        ),
        (
            "cura_vase",
            &[
                "-s",
                "magic_spiralize=true",
                "-s",
                "adaptive_layer_height_enabled=false",
            ][..],
        ),
        (
            "cura_raft_hop",
            &[
                "-s",
                "adhesion_type=raft",
                "-s",
                "retraction_hop_enabled=true",
                "-s",
                "layer_height=0.15",
            ][..],
        ),
    ] {
        let out = dir.path().join(format!("{name}.gcode"));
        let mut cmd = Command::new(&ce);
        cmd.args(["slice", "-j"])
            .arg(&defs)
            .args(&base)
            .args(extra)
            .arg("-l")
            .arg(&stl)
            .arg("-o")
            .arg(&out);
        run_ok(&mut cmd);
        all += &regrade_generated(name, &out, 0.04);
        all += "\n";
    }
    snap!("gcode_generated_curaengine", all);
}

// ---------------------------------------------------------------------------
// The CLI, bad input and the hook.

const SMALL: &str = "M83\n;LAYER_CHANGE\n;Z:0.2\n;HEIGHT:0.2\nG1 Z.2\nG1 X1 Y1 E.5\n;LAYER_CHANGE\n;Z:0.29\n;HEIGHT:0.09\nG1 Z.29\nG1 X2 Y2 E.09\n";

fn write(dir: &Path, name: &str, body: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, body).unwrap();
    p
}

fn regrade_cli(args: &[&str], path: &Path) -> std::process::Output {
    bin()
        .arg("regrade")
        .args(args)
        .arg(path)
        .env_remove("SLIC3R_PP_HOST")
        .env_remove("SLIC3R_PP_OUTPUT_NAME")
        .output()
        .unwrap()
}

#[test]
fn cli_in_place_by_default_summary_on_stderr() {
    let dir = tempdir();
    // A hook's temp name: `.gcode.pp`, or no extension at all (upload path).
    for name in ["x.gcode.pp", ".PrusaSlicer.upload.1a2b-3c4d"] {
        let p = write(dir.path(), name, SMALL.as_bytes());
        let o = regrade_cli(&["--z-step", "0.04"], &p);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(o.stdout.is_empty());
        assert!(String::from_utf8_lossy(&o.stderr).contains("regraded 1 of 2 layers"));
        let got = std::fs::read_to_string(&p).unwrap();
        assert!(got.contains("G1 Z.28\nG1 X2 Y2 E.08\n"), "{got}");
    }
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .flatten()
        .map(|e| e.file_name())
        .collect();
    assert_eq!(names.len(), 2, "no temp files left: {names:?}");
}

#[test]
fn cli_output_and_steps_per_mm() {
    let dir = tempdir();
    let p = write(dir.path(), "in.gcode", SMALL.as_bytes());
    let out = dir.path().join("out.gcode");
    let o = bin()
        .args(["regrade", "--z-steps-per-mm", "25", "-o"])
        .arg(&out)
        .arg(&p)
        .output()
        .unwrap();
    assert!(o.status.success());
    assert_eq!(
        std::fs::read_to_string(&p).unwrap(),
        SMALL,
        "input untouched with -o"
    );
    assert!(std::fs::read_to_string(&out)
        .unwrap()
        .contains(";Z:0.28\n;HEIGHT:0.08\n"));
    // stdin → stdout
    let mut child = bin()
        .args(["regrade", "--z-step", "0.04", "-"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    use std::io::Write;
    child
        .stdin
        .take()
        .unwrap()
        .write_all(SMALL.as_bytes())
        .unwrap();
    let o = child.wait_with_output().unwrap();
    assert!(String::from_utf8_lossy(&o.stdout).contains("G1 Z.28"));
}

#[test]
fn hook_run_is_quiet_and_reads_environment() {
    let dir = tempdir();
    let body = SMALL.replace("M83\n", ""); // E mode left open: settled by SLIC3R_USE_RELATIVE_E_DISTANCES
    let p = write(dir.path(), "h.gcode.pp", body.as_bytes());
    let o = bin()
        .arg("regrade")
        .arg(&p)
        .env("SLIC3R_PP_HOST", "File")
        .env("SLIC3R_PP_OUTPUT_NAME", dir.path().join("h.gcode"))
        .env("SLIC3R_Z_STEP", "0.04")
        .env("SLIC3R_USE_RELATIVE_E_DISTANCES", "1")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        o.stderr.is_empty() && o.stdout.is_empty(),
        "quiet on success as a hook"
    );
    assert!(std::fs::read_to_string(&p)
        .unwrap()
        .contains("G1 X2 Y2 E.08"));
}

fn assert_fails_untouched(
    args: &[&str],
    name: &str,
    body: &[u8],
    needle: &str,
    env: &[(&str, &str)],
) {
    let dir = tempdir();
    let p = write(dir.path(), name, body);
    let mut cmd = bin();
    cmd.arg("regrade")
        .args(args)
        .arg(&p)
        .env_remove("SLIC3R_PP_HOST");
    for (k, v) in env {
        cmd.env(k, v);
    }
    let o = cmd.output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{name}: should fail");
    assert!(err.contains(needle), "{name}: {err:?} lacks {needle:?}");
    assert_eq!(err.trim().lines().count(), 1, "one-line error: {err}");
    assert!(
        err.contains(&*p.to_string_lossy()) || needle.contains("--"),
        "names the file: {err}"
    );
    assert_eq!(std::fs::read(&p).unwrap(), body, "{name}: file untouched");
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        1,
        "{name}: no temp file left"
    );
}

#[test]
fn bad_input_fails_clearly_and_leaves_file_untouched() {
    let s = ["--z-step", "0.04"];
    assert_fails_untouched(&s, "empty.gcode", b"", "empty", &[]);
    assert_fails_untouched(
        &s,
        "b.gcode",
        b"GCDE\x01\x00\x00\x00\x01\x00",
        "binary G-code",
        &[],
    );
    assert_fails_untouched(
        &s,
        "nolayers.gcode",
        b"G28\nG1 Z5 F600\nM84\n",
        "no layers found",
        &[],
    );
    assert_fails_untouched(
        &["--z-step", "0.5"],
        "big.gcode",
        SMALL.as_bytes(),
        "larger than the smallest layer",
        &[],
    );
    assert_fails_untouched(
        &["--z-step", "0"],
        "zero.gcode",
        SMALL.as_bytes(),
        "--z-step",
        &[],
    );
    assert_fails_untouched(
        &["--z-step", "-0.04"],
        "neg.gcode",
        SMALL.as_bytes(),
        "--z-step",
        &[],
    );
    let long = format!("{SMALL};{}\n", "x".repeat(varilayer::gcode::MAX_LINE + 10));
    assert_fails_untouched(&s, "long.gcode", long.as_bytes(), "longer than 1 MB", &[]);
    assert_fails_untouched(
        &s,
        "inch.gcode",
        format!("G20\n{SMALL}").as_bytes(),
        "G20",
        &[],
    );
    assert_fails_untouched(&[], "nostep.gcode", SMALL.as_bytes(), "no Z step", &[]);
    assert_fails_untouched(
        &[],
        "env.gcode",
        SMALL.as_bytes(),
        "SLIC3R_Z_STEP",
        &[("SLIC3R_Z_STEP", "fast")],
    );
    assert_fails_untouched(
        &s,
        "env2.gcode",
        SMALL.as_bytes(),
        "SLIC3R_Z_OFFSET",
        &[("SLIC3R_Z_OFFSET", "0,2mm")],
    );
}

#[test]
fn invalid_utf8_passes_through() {
    let dir = tempdir();
    let mut body = SMALL.as_bytes().to_vec();
    body.extend_from_slice(b"; name \xff\xfe\x80\r\nM117 \xc3\x28\n");
    let p = write(dir.path(), "u.gcode", &body);
    let o = regrade_cli(&["--z-step", "0.04"], &p);
    assert!(o.status.success());
    let got = std::fs::read(&p).unwrap();
    assert!(got.ends_with(b"; name \xff\xfe\x80\r\nM117 \xc3\x28\n"));
}

#[test]
fn read_only_missing_and_no_path() {
    let dir = tempdir();
    let p = write(dir.path(), "ro.gcode", SMALL.as_bytes());
    let mut perm = std::fs::metadata(&p).unwrap().permissions();
    perm.set_readonly(true);
    std::fs::set_permissions(&p, perm).unwrap();
    let o = regrade_cli(&["--z-step", "0.04"], &p);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("read-only"));
    assert_eq!(std::fs::read_to_string(&p).unwrap(), SMALL);
    let o = regrade_cli(&["--z-step", "0.04"], &dir.path().join("missing.gcode"));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing.gcode"));
    // A hook line whose slicer appended no path.
    let o = bin()
        .args(["regrade", "--z-step", "0.04"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("INPUT"));
}

#[test]
fn klipper_m486_checksums_and_arcs_are_preserved() {
    let body = "M83\n;LAYER_CHANGE\n;Z:0.3\n;HEIGHT:0.3\nEXCLUDE_OBJECT_DEFINE NAME='a E1 Z9' CENTER=1,1 POLYGON=[[0,0],[1,1]]\nM486 S0 AZ.5\nG1 Z.3\nEXCLUDE_OBJECT_START NAME='a E1 Z9'\nG1 X1 Y1 E.3\nG2 X2 Y2 I1 J0 Z.3 E.3\nN7 G1 X3 Y3 E0.3*0\nEXCLUDE_OBJECT_END NAME='a E1 Z9'\n";
    let (out, _) = regrade_bytes(body.as_bytes(), &opts(0.04)).unwrap();
    let out = String::from_utf8(out).unwrap();
    for keep in [
        "EXCLUDE_OBJECT_DEFINE NAME='a E1 Z9' CENTER=1,1 POLYGON=[[0,0],[1,1]]",
        "M486 S0 AZ.5",
        "EXCLUDE_OBJECT_END NAME='a E1 Z9'",
    ] {
        assert!(out.contains(keep), "{keep} lost:\n{out}");
    }
    assert!(
        out.contains("G1 Z.32\n") && out.contains("G2 X2 Y2 I1 J0 Z.32 E.32\n"),
        "{out}"
    );
    let numbered = out.lines().find(|l| l.starts_with("N7")).unwrap();
    let (pre, sum) = numbered.split_once('*').unwrap();
    assert_eq!(pre, "N7 G1 X3 Y3 E0.32");
    assert_eq!(
        sum.parse::<u8>().unwrap(),
        pre.bytes().fold(0, |a, b| a ^ b)
    );
}

/// The hook: the real PrusaSlicer runs `varilayer regrade --z-step 0.04` as its
/// post-processing script, and the exported layers are on the lattice.
#[test]
fn prusa_slicer_post_process_hook_end_to_end() {
    let (Some(ps), Some(ini), Some(vlh)) = (
        slicer("prusa-slicer"),
        testdata("generated_recipes/ps_marlin2_relE.ini"),
        testdata("3mf/generated_prusaslicer250_sphere_variable_layer_height.3mf"),
    ) else {
        return;
    };
    let dir = tempdir();
    let line = format!("{} regrade --z-step 0.04", env!("CARGO_BIN_EXE_varilayer"));
    let cfg = std::fs::read_to_string(&ini)
        .unwrap()
        .replace("post_process = \n", &format!("post_process = {line}\n"));
    assert!(cfg.contains(&line));
    let cfg_path = write(dir.path(), "hook.ini", cfg.as_bytes());
    let graded = dir.path().join("graded.gcode");
    run_ok(
        Command::new(&ps)
            .arg("--load")
            .arg(&cfg_path)
            .args(REAR_SEAMS)
            .args(["--center", "125,105", "--export-gcode", "-o"])
            .arg(&graded)
            .arg(&vlh),
    );
    let layers = varilayer::gcode::gcode_layers(&std::fs::read(&graded).unwrap()).unwrap();
    assert!(layers.len() > 200);
    for l in &layers {
        assert!(
            on_lattice(l.top, 0.04, 0.0),
            "layer at line {} has top {}",
            l.line,
            l.top
        );
    }
    // The same slice without the hook: PrusaSlicer's CLI is not byte-for-byte
    // repeatable (its fan commands vary between runs), so compare layer tops only.
    let plain = dir.path().join("plain.gcode");
    run_ok(
        Command::new(&ps)
            .arg("--load")
            .arg(&ini)
            .args(REAR_SEAMS)
            .args(["--center", "125,105", "--export-gcode", "-o"])
            .arg(&plain)
            .arg(&vlh),
    );
    let before = varilayer::gcode::gcode_layers(&std::fs::read(&plain).unwrap()).unwrap();
    assert_eq!(before.len(), layers.len());
    assert!(
        before
            .iter()
            .filter(|l| !on_lattice(l.top, 0.04, 0.0))
            .count()
            > 100,
        "the plain slice was off the lattice"
    );
    for (b, a) in before.iter().zip(&layers) {
        assert!(
            (b.top - a.top).abs() <= 0.02 + 1e-9,
            "top {} -> {}",
            b.top,
            a.top
        );
    }
    let g = std::fs::read(&graded).unwrap();
    assert_eq!(
        regrade_bytes(&g, &opts(0.04)).unwrap().0,
        g,
        "the hook's output is a fixed point"
    );
}

/// Bad binary G-code through the hook command: a bad CRC
/// is a one-line error naming the block, exit 2, the file untouched.
#[test]
fn binary_gcode_with_a_bad_crc_is_refused_untouched() {
    let Some(p) = testdata("gcode/libbgcode_mini_cube_ps2.8.1.bgcode") else {
        return;
    };
    let mut bytes = std::fs::read(&p).unwrap();
    let n = bytes.len();
    bytes[n - 10] ^= 0x55; // inside the last block's payload
    let dir = tempdir();
    let q = dir.path().join(".1234_0.gcode.pp");
    std::fs::write(&q, &bytes).unwrap();
    let o = bin()
        .args(["regrade", "--z-step", "0.04"])
        .arg(&q)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("block") && err.contains("CRC"), "{err}");
    assert_eq!(std::fs::read(&q).unwrap(), bytes, "file untouched");
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        1,
        "no temp file left"
    );
}

/// The CLI on every core (and on more threads than cores) writes byte for
/// byte what the sequential passes (`VARILAYER_THREADS=1`) write, with the
/// same summary, to a file and in place; for every slicer's file and for a
/// file of many chunks with absolute E.
#[test]
fn every_core_matches_the_sequential_passes() {
    let Some(files) = crate::util::testdata_files("gcode", &["gcode"]) else {
        return;
    };
    let dir = tempdir();
    // Several copies of an absolute-E file: about 6 MB, two dozen chunks.
    let abs_e = files
        .iter()
        .find(|p| p.to_string_lossy().contains("absE"))
        .expect("an absolute-E file in the test data");
    let one = std::fs::read(abs_e).unwrap();
    let big = write(dir.path(), "big-abs-e.gcode", &one.repeat(3));
    let run = |input: &Path, threads: &str, out: Option<&Path>| {
        let mut cmd = bin();
        cmd.args(["regrade", "--z-step", "0.04"])
            .arg(input)
            .env("VARILAYER_THREADS", threads)
            .env_remove("SLIC3R_PP_HOST")
            .env_remove("SLIC3R_PP_OUTPUT_NAME");
        if let Some(o) = out {
            cmd.arg("-o").arg(o);
        }
        cmd.output().unwrap()
    };
    let mut compared = 0;
    for (i, f) in files.iter().chain([&big]).enumerate() {
        // The outputs take the inputs' (read-only) permissions: new names.
        let want_path = dir.path().join(format!("want-{i}.gcode"));
        let want = run(f, "1", Some(&want_path));
        for threads in ["2", "5"] {
            let got_path = dir.path().join(format!("got-{i}-{threads}.gcode"));
            let got = run(f, threads, Some(&got_path));
            assert_eq!(
                got.status.code(),
                want.status.code(),
                "{}: {}",
                f.display(),
                String::from_utf8_lossy(&got.stderr)
            );
            assert_eq!(
                String::from_utf8_lossy(&got.stderr),
                String::from_utf8_lossy(&want.stderr),
                "{} on {threads} threads",
                f.display()
            );
            if want.status.success() {
                let (g, w) = (
                    std::fs::read(&got_path).unwrap(),
                    std::fs::read(&want_path).unwrap(),
                );
                assert!(
                    g == w,
                    "{} on {threads} threads: output differs",
                    f.display()
                );
                compared += 1;
            }
        }
        if want.status.success() {
            let copy = write(
                dir.path(),
                &format!("copy-{i}.gcode"),
                &std::fs::read(f).unwrap(),
            );
            let got = run(&copy, "2", None);
            assert!(got.status.success());
            assert!(std::fs::read(&copy).unwrap() == std::fs::read(&want_path).unwrap());
        }
    }
    assert!(compared >= 10, "only {compared} files regraded");
}
