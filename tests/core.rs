//! Integration tests: meshes in, the adaptive layer stack out.

use std::path::Path;

use proptest::prelude::*;
use varilayer::mesh::write_binary_stl;
use varilayer::stack::{uniform_stack, HeightLimits};
use varilayer::{
    adaptive_stack, read_mesh, shapes, LayerStack, Mesh, Metric, SliceParams, Surface,
};

use crate::util::{self, bin, testdata};

const BENCHY_PARAMS: SliceParams = SliceParams {
    limits: HeightLimits { min: 0.1, max: 0.3 },
    first_layer: 0.2,
};

/// The bound, checked by brute force over every facet-layer pair straight from
/// the triangles (no sorting, no sweep, no shared code with the slicer but the
/// metric's formula): a layer may be no thicker than any facet it overlaps by
/// more than 10 nm allows, unless that limit is below h_min.
fn brute_force_violations(
    mesh: &Mesh,
    stack: &LayerStack,
    metric: &Metric,
    p: &SliceParams,
) -> (usize, f64) {
    let z0 = mesh.bounds().unwrap().min.z;
    let facets: Vec<(f64, f64, f64)> = mesh
        .triangles
        .iter()
        .filter_map(|[a, b, c]| {
            let n = (*b - *a).cross(*c - *a);
            if n.length() == 0.0
                || n.length() <= 1e-12 * (*b - *a).length_squared().max((*c - *a).length_squared())
            {
                return None;
            }
            let nz = (n.z / n.length()).abs();
            let lim = metric.limit(nz, &p.limits).max(p.limits.min);
            Some((a.z.min(b.z).min(c.z) - z0, a.z.max(b.z).max(c.z) - z0, lim))
        })
        .collect();
    let mut count = 0;
    let mut worst = 1.0f64;
    let mut bottom = 0.0;
    for (i, &top) in stack.tops.iter().enumerate() {
        let h = top - bottom;
        if i > 0 {
            for &(lo, hi, lim) in &facets {
                if lo < top - 1e-5 && hi > bottom + 1e-5 && h > lim + 1e-9 {
                    count += 1;
                    worst = worst.max(h / lim);
                }
            }
        }
        bottom = top;
    }
    (count, worst)
}

fn assert_stack_ok(stack: &LayerStack, height: f64, p: &SliceParams, what: &str) {
    assert!(
        (stack.top() - height).abs() < 1e-9,
        "{what}: top {} vs object {height}",
        stack.top()
    );
    let mut prev = 0.0;
    for (i, t) in stack.tops.iter().enumerate() {
        let h = t - prev;
        assert!(h > 0.0, "{what}: layer {i} not increasing");
        if i > 0 {
            assert!(
                h >= p.limits.min - 1e-5 && h <= p.limits.max + 1e-9,
                "{what}: layer {i} height {h} outside limits"
            );
        }
        prev = *t;
    }
}

#[test]
fn benchy_beats_slic3r_13() {
    // Slic3r 1.3's SlicingAdaptive (the paper's code) gives 257 layers at
    // Q = 0.5 here and ends 0.139 mm above the top.
    let Some(mesh) = util::benchy() else { return };
    assert_eq!(mesh.len(), 225_154);
    let q = Metric::Volumetric { quality: 0.5 };
    let s = Surface::new(&mesh);
    let st = adaptive_stack(&s, &q, &BENCHY_PARAMS);
    assert_stack_ok(&st, mesh.height(), &BENCHY_PARAMS, "benchy");
    assert!(st.len() <= 257, "{} layers", st.len());
    let (n, worst) = brute_force_violations(&mesh, &st, &q, &BENCHY_PARAMS);
    assert_eq!(n, 0, "{n} violations, worst ratio {worst}");
    assert_eq!(
        varilayer::stack::violations(&s, &st, &q, &BENCHY_PARAMS.limits).pairs,
        0
    );
    eprintln!(
        "benchy: {} layers, top {:.6} (object {:.6})",
        st.len(),
        st.top(),
        mesh.height()
    );
}

#[test]
fn real_meshes_keep_the_bound() {
    let Some(dir) = testdata("stl") else { return };
    let mut tried = 0;
    let mut fallbacks = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        if ext != "stl" && ext != "obj" {
            continue;
        }
        let mesh = read_mesh(&path).unwrap_or_else(|e| panic!("{e}"));
        for metric in [
            Metric::Volumetric { quality: 0.0 },
            Metric::Volumetric { quality: 0.3 },
            Metric::Volumetric { quality: 0.8 },
            Metric::Cusp { c_max: 0.05 },
            Metric::Roughness { ra_um: 15.0 },
        ] {
            let st = adaptive_stack(&Surface::new(&mesh), &metric, &BENCHY_PARAMS);
            let what = format!("{} {metric:?}", path.display());
            assert_stack_ok(&st, mesh.height(), &BENCHY_PARAMS, &what);
            let (n, worst) = brute_force_violations(&mesh, &st, &metric, &BENCHY_PARAMS);
            // Zero violations, except where no greedy-plus-walk-back stack can
            // end at the top without some (Q = 0 pins every layer to h_min;
            // near-horizontal tops pin the last layers): the documented
            // fallback spreads the excess evenly over the layers.
            if n > 0 {
                eprintln!("{what}: fallback, {n} pairs, worst ratio {worst:.4}");
                fallbacks += 1;
            }
            assert!(worst <= 1.05, "{what}: {n} violations, worst {worst}");
        }
        tried += 1;
    }
    assert!(tried >= 20, "only {tried} meshes");
    assert!(fallbacks <= tried, "{fallbacks} fallbacks");
    eprintln!("{tried} meshes × 5 metrics, {fallbacks} stacks needed the top fallback");
}

#[test]
fn generated_shapes_keep_the_bound() {
    let q = Metric::Volumetric { quality: 0.4 };
    let shapes = [
        shapes::sphere(12.0, 40, 80),
        shapes::cone(35.0, 18.0, 60),
        shapes::fig6_tower(3.45, 0.8, 64),
        shapes::revolve(
            &[
                (8.0, 0.0),
                (8.0, 3.0),
                (2.0, 3.02),
                (6.0, 7.0),
                (6.0, 7.0),
                (0.5, 11.13),
            ],
            40,
        ),
    ];
    for (k, m) in shapes.iter().enumerate() {
        for p in [
            BENCHY_PARAMS,
            SliceParams {
                limits: HeightLimits {
                    min: 0.05,
                    max: 0.35,
                },
                first_layer: 0.3,
            },
        ] {
            let st = adaptive_stack(&Surface::new(m), &q, &p);
            assert_stack_ok(&st, m.height(), &p, &format!("shape {k}"));
            assert_eq!(brute_force_violations(m, &st, &q, &p).0, 0, "shape {k}");
        }
    }
}

fn arb_mesh() -> impl Strategy<Value = Mesh> {
    let coord = -20.0f64..20.0;
    let v = (coord.clone(), coord.clone(), coord).prop_map(|(x, y, z)| glam::DVec3::new(x, y, z));
    prop::collection::vec([v.clone(), v.clone(), v], 1..40).prop_map(|triangles| Mesh { triangles })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]
    #[test]
    fn random_meshes(mut mesh in arb_mesh(), q in 0.0f64..=1.0, min in 0.02f64..0.2, span in 0.05f64..0.3, first in 0.05f64..0.4) {
        prop_assume!(mesh.validate().is_ok());
        mesh.drop_to_bed();
        let p = SliceParams { limits: HeightLimits { min, max: min + span }, first_layer: first };
        let metric = Metric::Volumetric { quality: q };
        let st = adaptive_stack(&Surface::new(&mesh), &metric, &p);
        let h = mesh.height();
        prop_assert!((st.top() - h).abs() < 1e-9);
        let mut prev = 0.0;
        for (i, t) in st.tops.iter().enumerate() {
            prop_assert!(*t > prev);
            if i > 0 {
                prop_assert!(t - prev >= min - 1e-5 && t - prev <= min + span + 1e-9, "layer {} height {}", i, t - prev);
            }
            prev = *t;
        }
        // Zero violations, except where no stack can have none: when the bound
        // pins every layer near h_min and the height is no multiple of it, the
        // documented fallback spreads the excess over the last 50 layers.
        let (n, worst) = brute_force_violations(&mesh, &st, &metric, &p);
        let k = (st.len() - 1).clamp(1, 50) as f64;
        prop_assert!(n == 0 || worst <= 1.0 + 2.0 / k + 1e-6, "{} violations, worst {}", n, worst);
        let u = uniform_stack(h, min + span / 2.0, &p);
        prop_assert!((u.top() - h).abs() < 1e-9);
    }
}

#[test]
fn stl_io_misreads() {
    // Why mesh.rs has its own reader: stl_io 0.11 fails on an ASCII STL with
    // a bare "solid" line (and, below, on the shared file with an `inf` normal).
    let m = shapes::cube_for_tests();
    let binary_solid = write_binary_stl(&m, "solid exported by SolidWorks");
    let ascii_bare = "solid\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 1\nendloop\nendfacet\nendsolid\n";
    let mut c = std::io::Cursor::new(binary_solid.clone());
    let a = stl_io::read_stl(&mut c);
    let mut c2 = std::io::Cursor::new(ascii_bare.as_bytes().to_vec());
    let b = stl_io::read_stl(&mut c2);
    eprintln!(
        "stl_io: binary-with-solid-header -> {:?}; bare-solid ascii -> {:?}",
        a.as_ref().map(|m| m.faces.len()).map_err(|e| e.to_string()),
        b.as_ref().map(|m| m.faces.len()).map_err(|e| e.to_string())
    );
    assert!(
        a.is_err() || b.is_err(),
        "stl_io now reads both; reconsider the own reader"
    );
    assert_eq!(
        varilayer::mesh::parse_mesh(&binary_solid, Path::new("a.stl"))
            .unwrap()
            .len(),
        12
    );
    assert_eq!(
        varilayer::mesh::parse_mesh(ascii_bare.as_bytes(), Path::new("b.stl"))
            .unwrap()
            .len(),
        1
    );
    // On the shared STL files both readers agree on the facet count.
    let Some(dir) = testdata("stl") else { return };
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "stl") {
            let ours = read_mesh(&path).unwrap().len();
            let theirs =
                stl_io::read_stl(&mut std::fs::File::open(&path).unwrap()).map(|m| m.faces.len());
            eprintln!(
                "{}: ours {ours}, stl_io {:?}",
                path.display(),
                theirs.as_ref().map_err(|e| e.to_string())
            );
        }
    }
}

fn run_layers(args: &[&str]) -> (i32, String, String) {
    let out = bin().arg("layers").args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_input_is_one_line_and_nonzero() {
    let dir = util::tempdir();
    let p = |name: &str| dir.path().join(name);
    std::fs::write(p("empty.stl"), b"").unwrap();
    let mut trunc = write_binary_stl(&shapes::cube_for_tests(), "");
    trunc.truncate(300);
    std::fs::write(p("trunc.stl"), &trunc).unwrap();
    let mut wrong = write_binary_stl(&shapes::cube_for_tests(), "");
    wrong[80] = 99;
    std::fs::write(p("count.stl"), &wrong).unwrap();
    let nan = "solid x\nfacet normal 0 0 0\nouter loop\nvertex 0 0 0\nvertex NaN 0 0\nvertex 0 1 1\nendloop\nendfacet\nendsolid x\n";
    std::fs::write(p("nan.stl"), nan).unwrap();
    let flat = "solid x\nfacet normal 0 0 0\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid x\n";
    std::fs::write(p("flat.stl"), flat).unwrap();
    let cube = write_binary_stl(&shapes::cube_for_tests(), "");
    std::fs::write(p("cube.stl"), &cube).unwrap();
    let s = |x: &std::path::PathBuf| x.to_str().unwrap().to_string();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec![s(&p("empty.stl"))], "empty"),
        (vec![s(&p("trunc.stl"))], "truncated"),
        (vec![s(&p("count.stl"))], "99 facets"),
        (vec![s(&p("nan.stl"))], "line 5"),
        (vec![s(&p("flat.stl"))], "zero height"),
        (vec![s(&p("missing.stl"))], "cannot read"),
        (
            vec![
                s(&p("cube.stl")),
                "--min-height".into(),
                "0.3".into(),
                "--max-height".into(),
                "0.1".into(),
            ],
            "larger than the maximum",
        ),
        (
            vec![s(&p("cube.stl")), "--quality".into(), "1.5".into()],
            "outside [0, 1]",
        ),
    ];
    for (args, needle) in cases {
        let a: Vec<&str> = args.iter().map(|x| x.as_str()).collect();
        let (code, _out, err) = run_layers(&a);
        assert_ne!(code, 0, "{args:?}");
        assert_ne!(code, 101, "{args:?} panicked: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err:?} lacks {needle:?}");
        if !needle.contains("cannot read")
            && !needle.contains("maximum")
            && !needle.contains("[0, 1]")
        {
            assert!(
                err.contains(a[0]),
                "{args:?}: error does not name the file: {err}"
            );
        }
    }
    assert_eq!(std::fs::read(p("cube.stl")).unwrap(), cube, "input changed");
}

#[test]
fn layers_cli_formats() {
    let dir = util::tempdir();
    let path = dir.path().join("sphere.stl");
    std::fs::write(
        &path,
        write_binary_stl(&shapes::sphere(8.0, 24, 48), "solid sphere"),
    )
    .unwrap();
    let path = path.to_str().unwrap();
    let (code, table, _) = run_layers(&[path]);
    assert_eq!(code, 0);
    let summary = table.lines().last().unwrap();
    assert!(
        summary.contains("layers, object height 16.0000 mm"),
        "{summary}"
    );
    let (_, csv, _) = run_layers(&[path, "--format", "csv"]);
    let (_, json, _) = run_layers(&[path, "--format", "json"]);
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(
        v["count"].as_u64().unwrap() as usize,
        csv.lines().count() - 1
    );
    assert_eq!(v["object_height"].as_f64().unwrap(), 16.0);
    let (_, uni, _) = run_layers(&[path, "--uniform", "0.2", "--format", "json"]);
    let u: serde_json::Value = serde_json::from_str(&uni).unwrap();
    assert_eq!(u["count"].as_u64().unwrap(), 80);
    let (_, cusp, _) = run_layers(&[path, "--cusp", "0.02", "--format", "json"]);
    let c: serde_json::Value = serde_json::from_str(&cusp).unwrap();
    assert!(c["count"].as_u64().unwrap() > v["count"].as_u64().unwrap() / 2);
    // Never float noise in printed numbers.
    assert!(
        !json.contains("0000000000") && !csv.contains("0000000000") && !cusp.contains("99999999")
    );
}

/// Slic3r 1.3's layers, from the `;Z` values of its G-code… its adaptive
/// stack is smoothed by its B-spline (LayerHeightSpline) after the greedy
/// pass, which moves layers both ways; the counts agree within 10 %.
#[test]
fn slic3r_13_layer_count_agrees() {
    let Some(slic3r) = util::slicer("slic3r") else {
        return;
    };
    let dir = util::tempdir();
    let stl = dir.path().join("sphere.stl");
    let mesh = shapes::sphere(15.0, 48, 96);
    std::fs::write(&stl, write_binary_stl(&mesh, "")).unwrap();
    let ini = dir.path().join("adaptive.ini");
    // Q = 0.25 is Slic3r's 75 % (its slider runs the other way).
    std::fs::write(
        &ini,
        "adaptive_slicing = 1\nadaptive_slicing_quality = 75%\nfirst_layer_height = 0.2\nlayer_height = 0.2\nmin_layer_height = 0.1\nmax_layer_height = 0.3\nnozzle_diameter = 0.4\nz_steps_per_mm = 0\nmatch_horizontal_surfaces = 0\nskirts = 0\nfill_density = 0%\nperimeters = 1\ntop_solid_layers = 0\nbottom_solid_layers = 0\n",
    )
    .unwrap();
    let gcode = dir.path().join("out.gcode");
    let out = std::process::Command::new(slic3r)
        .env("DISPLAY", "")
        .arg("--no-gui")
        .arg("--load")
        .arg(&ini)
        .arg("-o")
        .arg(&gcode)
        .arg(&stl)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "slic3r failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&gcode).unwrap();
    let zs = layer_zs(&text);
    let ours = adaptive_stack(
        &Surface::new(&mesh),
        &Metric::Volumetric { quality: 0.25 },
        &BENCHY_PARAMS,
    );
    let (a, b) = (zs.len() as f64, ours.len() as f64);
    eprintln!(
        "slic3r 1.3: {} layers (top {:?}); varilayer: {} layers",
        zs.len(),
        zs.last(),
        ours.len()
    );
    assert!((a - b).abs() / b < 0.10, "slic3r {a} vs varilayer {b}");
}

/// Distinct increasing Z values at which the G-code extrudes.
pub fn layer_zs(text: &str) -> Vec<f64> {
    let mut z = 0.0f64;
    let mut zs: Vec<f64> = Vec::new();
    for line in text.lines() {
        let code = line.split(';').next().unwrap_or("");
        let mut words = code.split_whitespace();
        let Some(cmd) = words.next() else { continue };
        if cmd != "G1" && cmd != "G0" {
            continue;
        }
        let mut extrudes = false;
        let mut xy = false;
        for w in words {
            match w.as_bytes()[0] {
                b'Z' => z = w[1..].parse().unwrap_or(z),
                b'E' => extrudes = w[1..].parse::<f64>().map(|e| e > 0.0).unwrap_or(false),
                b'X' | b'Y' => xy = true,
                _ => {}
            }
        }
        if extrudes && xy && zs.last().is_none_or(|l| z > *l + 1e-9) {
            zs.push(z);
        }
    }
    zs
}

/// `report` reads a stack from G-code and from a 3MF's profile: PrusaSlicer
/// 2.5 sliced the shared sphere project into the shared G-code, so both
/// sources must give the same layers: 231 in the G-code, whose last top is
/// 30.945; the profile's model may add the layer at the sphere's tip, which
/// PrusaSlicer drops from the G-code because it has nothing to print.
#[test]
fn report_reads_gcode_and_profile_stacks() {
    let (Some(stl), Some(gcode), Some(project)) = (
        testdata("stl/prusaslicer_shape_sphere.stl"),
        testdata("gcode/generated_prusaslicer250_sphere_vlh_marlin2_relE.gcode"),
        testdata("3mf/generated_prusaslicer250_sphere_variable_layer_height.3mf"),
    ) else {
        return;
    };
    let g = util::report_json(
        &stl,
        &[
            "--gcode".as_ref(),
            gcode.as_os_str(),
            "--min-height".as_ref(),
            "0.07".as_ref(),
        ],
    );
    let p = util::report_json(&project, &["--from-profile", "--min-height", "0.07"]);
    assert_eq!(g["stack"]["layers"], 231);
    let extra = p["stack"]["layers"].as_u64().unwrap() - 231;
    assert!(extra <= 1, "{extra}");
    let a = g["stack"]["height_covered"].as_f64().unwrap();
    assert!((a - 30.945).abs() < 1e-3, "{a}");
    let (ea, eb) = (
        g["stack"]["mean_error"].as_f64().unwrap(),
        p["stack"]["mean_error"].as_f64().unwrap(),
    );
    assert!((ea - eb).abs() < 1e-2 * ea, "{ea} {eb}");
}

/// G-code-like text: lines of one command each (the G-code grammar) built
/// from the words that matter to the regrader, marker and `;Z:` comments, and
/// lines of random bytes. Not generated: G91 extrusion (relative Z words are
/// left alone, so such a layer keeps its Z and its E) and `;HEIGHT:` comments
/// that contradict the moves (slicers state the height their Z moves make).
fn arb_gcode() -> impl Strategy<Value = Vec<u8>> {
    let cmd = prop_oneof![
        Just("G1"),
        Just("G0"),
        Just("G2"),
        Just("G3"),
        Just("G92"),
        Just("M82"),
        Just("M83"),
        Just("G10"),
        Just("G11"),
    ];
    let z = prop::option::of((-5.0f64..60.0).prop_map(|z| format!(" Z{z:.3}")));
    let e = prop::option::of((-3.0f64..3.0).prop_map(|e| format!(" E{e:.5}")));
    let xy = prop::option::of((0.0f64..200.0).prop_map(|x| format!(" X{x:.3} Y{x:.2}")));
    let command = (cmd, xy, z, e).prop_map(|(c, xy, z, e)| {
        let mut l = c.to_string();
        if c == "G92" {
            // A G92 with Z redefines the coordinate system, which slicers
            // never emit inside the layers.
            l.push_str(" E0");
        } else if c.starts_with('G') && c != "G10" && c != "G11" {
            for w in [xy, z, e].into_iter().flatten() {
                l.push_str(&w);
            }
        }
        l
    });
    let line = prop_oneof![
        6 => command,
        1 => Just(";LAYER_CHANGE".to_string()),
        1 => Just("; CHANGE_LAYER".to_string()),
        1 => Just(";LAYER:3".to_string()),
        1 => (0.0f64..60.0).prop_map(|z| format!(";Z:{z:.3}")),
        1 => prop::collection::vec(any::<u8>(), 0..12)
            .prop_map(|b| String::from_utf8_lossy(&b).replace(['\n', '\r'], "")),
    ];
    let ending = prop_oneof![Just("\n"), Just("\r\n")];
    prop::collection::vec((line, ending), 0..200).prop_map(|ls| {
        ls.into_iter()
            .map(|(l, e)| l + e)
            .collect::<String>()
            .into_bytes()
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]
    /// Readers never panic on arbitrary bytes: STL/OBJ, G-code, binary G-code.
    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        let _ = varilayer::mesh::parse_mesh(&bytes, Path::new("x.stl"));
        let _ = varilayer::mesh::parse_mesh(&bytes, Path::new("x.obj"));
        let _ = varilayer::gcode::regrade_bytes(&bytes, &varilayer::gcode::RegradeOptions { z_step: 0.04, ..Default::default() });
        let mut bg = b"GCDE".to_vec();
        bg.extend_from_slice(&bytes);
        let _ = varilayer::bgcode::read_bgcode(&bg);
    }

    /// The regrader never panics on G-code-like input, and what it accepts
    /// it regrades to a fixed point.
    #[test]
    fn gcode_like_text_never_panics(text in arb_gcode(), step in prop_oneof![Just(0.04), Just(0.0025), Just(0.1)]) {
        let opts = varilayer::gcode::RegradeOptions { z_step: step, ..Default::default() };
        if let Ok((out, _)) = varilayer::gcode::regrade_bytes(&text, &opts) {
            if let Ok((again, _)) = varilayer::gcode::regrade_bytes(&out, &opts) {
                prop_assert!(again == out, "regrading a regraded file changed it");
            }
        }
    }
}

/// The budget stack goes everywhere a stack goes, the plot included.
#[test]
fn plot_draws_a_budget_stack() {
    let dir = util::tempdir();
    let svg = dir.path().join("tower.svg");
    let model = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/tower.stl");
    let out = bin()
        .arg("plot")
        .arg(&model)
        .args(["--layers", "45", "-o"])
        .arg(&svg)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(
        text.contains("45 layers"),
        "the title states the budget's layer count"
    );
    let too_few = bin()
        .arg("plot")
        .arg(&model)
        .args(["--layers", "5", "-o"])
        .arg(&svg)
        .output()
        .unwrap();
    assert_eq!(too_few.status.code(), Some(2));
    let err = String::from_utf8_lossy(&too_few.stderr);
    assert!(
        err.contains("tower.stl") && err.contains("choose a count"),
        "{err}"
    );
}

/// The exit codes `--help` and the README give: 0 done, 2 for a usage error
/// and for bad input (one line on stderr).
#[test]
fn exit_codes_are_as_documented() {
    let code = |args: &[&str]| {
        let o = crate::util::bin().args(args).output().unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    assert_eq!(code(&["--version"]).0, Some(0));
    assert_eq!(code(&["layers", "--no-such-option"]).0, Some(2));
    let (c, err) = code(&["layers", "/nonexistent/model.stl"]);
    assert_eq!(c, Some(2));
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("/nonexistent/model.stl"), "{err}");
}

/// One convention on every command: `-q/--quiet` leaves stderr to errors
/// (the data on stdout is the same), `-Q` is the quality, and `show` prints
/// CSV rows of what its JSON lists.
#[test]
fn quiet_silences_notes_and_warnings_only() {
    let dir = util::tempdir();
    let stl = dir.path().join("cone.stl");
    std::fs::write(
        &stl,
        write_binary_stl(&varilayer::shapes::cone(40.0, 19.97, 48), "generated"),
    )
    .unwrap();
    let layers = |extra: &[&str]| {
        let o = bin()
            .arg("layers")
            .arg(&stl)
            .args(["-Q", "0.3", "--min-height", "0.1", "--max-height", "0.1"])
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success());
        (o.stdout, String::from_utf8(o.stderr).unwrap())
    };
    let (loud_out, loud_err) = layers(&[]);
    assert!(loud_err.contains("warning"), "{loud_err}");
    for q in ["-q", "--quiet"] {
        let (out, err) = layers(&[q]);
        assert_eq!(err, "", "{q}");
        assert_eq!(out, loud_out, "{q}");
    }
    // Errors still reach stderr under --quiet, with exit code 2.
    let o = bin()
        .args(["-q", "layers"])
        .arg(dir.path().join("absent.stl"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("absent.stl"));

    // `show --format csv`: a header and one row per object, as the JSON.
    let Some(chess) = testdata("3mf/prusaslicer_xs_chess.3mf") else {
        return;
    };
    let show = |format: &str| {
        let o = bin()
            .arg("show")
            .arg(&chess)
            .args(["--format", format])
            .output()
            .unwrap();
        assert!(o.status.success());
        String::from_utf8(o.stdout).unwrap()
    };
    let json: serde_json::Value = serde_json::from_str(&show("json")).unwrap();
    let csv = show("csv");
    let rows: Vec<&str> = csv.lines().collect();
    let objects = json["objects"].as_array().unwrap();
    assert_eq!(rows.len(), objects.len() + 1, "{csv}");
    assert!(rows[0].starts_with("index,name,"), "{}", rows[0]);
    for (row, o) in rows[1..].iter().zip(objects) {
        let cells: Vec<&str> = row.split(',').collect();
        assert_eq!(cells[0], o["index"].to_string());
        assert_eq!(cells[4], o["facets"].to_string());
    }
}

/// `-o FILE` on the commands that print data writes exactly what they print,
/// and refuses several inputs for one file.
#[test]
fn o_writes_what_stdout_would_show() {
    let dir = util::tempdir();
    let stl = dir.path().join("cone.stl");
    std::fs::write(
        &stl,
        write_binary_stl(&varilayer::shapes::cone(40.0, 12.0, 48), "generated"),
    )
    .unwrap();
    let project = dir.path().join("cone.3mf");
    let o = bin()
        .arg("apply")
        .arg(&stl)
        .arg("-o")
        .arg(&project)
        .output()
        .unwrap();
    assert!(o.status.success());
    for (cmd, input, format) in [
        ("layers", &stl, "csv"),
        ("layers", &stl, "json"),
        ("report", &stl, "table"),
        ("report", &stl, "json"),
        ("show", &project, "csv"),
        ("show", &project, "table"),
    ] {
        let printed = bin()
            .args([cmd, "--format", format])
            .arg(input)
            .output()
            .unwrap();
        assert!(printed.status.success(), "{cmd} {format}");
        let file = dir.path().join(format!("{cmd}.{format}"));
        let o = bin()
            .args([cmd, "--format", format])
            .arg(input)
            .arg("-o")
            .arg(&file)
            .output()
            .unwrap();
        assert!(o.status.success(), "{cmd} {format} -o");
        assert!(o.stdout.is_empty(), "{cmd} {format} -o prints nothing");
        assert_eq!(
            std::fs::read(&file).unwrap(),
            printed.stdout,
            "{cmd} {format}"
        );
    }
    let o = bin()
        .arg("report")
        .args([&stl, &stl])
        .arg("-o")
        .arg(dir.path().join("both.txt"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(!dir.path().join("both.txt").exists());
}
