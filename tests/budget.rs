//! Integration tests: the stack report and budget mode, through the
//! real binary and on real meshes.

use std::path::{Path, PathBuf};

use serde_json::Value;
use varilayer::budget::{budget_layer_count, budget_stack, fewest_layers_stack, Lattice};
use varilayer::mesh::write_binary_stl;
use varilayer::report::ErrorSurface;
use varilayer::stack::uniform_stack;
use varilayer::{adaptive_stack, shapes, Mesh, Metric, SliceParams, Surface};

use crate::util::report_json;
use crate::util::{bin, tempdir, testdata};

macro_rules! snap { ($name:expr, $v:expr) => {
    insta::with_settings!({ snapshot_path => concat!(env!("CARGO_MANIFEST_DIR"), "/snapshots"),
                            prepend_module_to_snapshot => false }, { insta::assert_snapshot!($name, $v); })
}; }

const PARAMS: SliceParams = SliceParams {
    limits: varilayer::stack::HeightLimits { min: 0.1, max: 0.3 },
    first_layer: 0.2,
};

/// A solid with vertical, steep and shallow parts, written as binary STL.
fn tower(dir: &Path) -> (PathBuf, Mesh) {
    let mesh = shapes::fig6_tower(4.0, 1.5, 48);
    let path = dir.join("tower.stl");
    std::fs::write(&path, write_binary_stl(&mesh, "tower")).unwrap();
    (path, mesh)
}

fn f(v: &Value, path: &[&str]) -> f64 {
    let mut v = v;
    for p in path {
        v = &v[p];
    }
    v.as_f64().unwrap_or_else(|| panic!("{path:?} in {v}"))
}

#[test]
fn report_of_the_adaptive_stack_matches_the_library() {
    let dir = tempdir();
    let (path, mesh) = tower(dir.path());
    let r = report_json(&path, &["-Q", "0.4"]);
    let metric = Metric::Volumetric { quality: 0.4 };
    let stack = adaptive_stack(&Surface::new(&mesh), &metric, &PARAMS);
    let es = ErrorSurface::new(&mesh);
    assert_eq!(f(&r, &["stack", "layers"]) as usize, stack.len());
    assert_eq!(f(&r, &["uniform", "layers"]) as usize, stack.len());
    let e = es.mean_error(&stack).unwrap();
    assert!((f(&r, &["stack", "mean_error"]) - e).abs() < 2e-9);
    // The paper's stack keeps its own bound; the uniform one at equal count does not.
    assert_eq!(f(&r, &["stack", "violations"]), 0.0);
    assert!(f(&r, &["uniform", "violations"]) > 0.0);
    let (s, u) = (
        f(&r, &["stack", "mean_error"]),
        f(&r, &["uniform", "mean_error"]),
    );
    assert!((f(&r, &["relative_difference"]) - (s - u) / u).abs() < 1e-5);
    assert!((f(&r, &["stack", "height_covered"]) - mesh.height()).abs() < 1e-6);
}

#[test]
fn budget_layers_beats_the_paper_and_uniform_at_equal_count() {
    let dir = tempdir();
    let (path, _) = tower(dir.path());
    let paper = report_json(&path, &["-Q", "0.5"]);
    let n = f(&paper, &["stack", "layers"]) as usize;
    let budget = report_json(&path, &["--layers", &n.to_string()]);
    assert_eq!(f(&budget, &["stack", "layers"]) as usize, n);
    let eb = f(&budget, &["stack", "mean_error"]);
    assert!(eb <= f(&paper, &["stack", "mean_error"]) + 1e-9);
    assert!(eb < f(&budget, &["uniform", "mean_error"]));
    assert!(f(&budget, &["stack", "min_height"]) >= 0.1 - 1e-9);
    assert!(f(&budget, &["stack", "max_height"]) <= 0.3 + 1e-9);
}

#[test]
fn budget_ratio_counts_against_the_uniform_stack() {
    let dir = tempdir();
    let (path, mesh) = tower(dir.path());
    let r = report_json(&path, &["--budget", "0.8", "--layer-height", "0.2"]);
    let uniform = uniform_stack(mesh.height(), 0.2, &PARAMS).len();
    assert_eq!(
        f(&r, &["stack", "layers"]) as usize,
        budget_layer_count(0.8, uniform)
    );
}

#[test]
fn fewest_layers_keeps_the_bound() {
    let dir = tempdir();
    let (path, mesh) = tower(dir.path());
    let r = report_json(&path, &["--fewest-layers", "-Q", "0.3"]);
    let metric = Metric::Volumetric { quality: 0.3 };
    let few = fewest_layers_stack(
        &ErrorSurface::new(&mesh),
        &PARAMS,
        &metric,
        Lattice::default(),
        &[],
    )
    .unwrap();
    assert_eq!(f(&r, &["stack", "layers"]) as usize, few.len());
    assert_eq!(f(&r, &["stack", "violations"]), 0.0);
}

#[test]
fn impossible_budgets_fail_with_one_line() {
    let dir = tempdir();
    let (path, _) = tower(dir.path());
    let out = bin()
        .args(["report", path.to_str().unwrap(), "--layers", "5"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.contains("tower.stl") && err.contains("choose a count"),
        "{err}"
    );
    // --budget without the uniform height it is measured against.
    let out = bin()
        .args(["report", path.to_str().unwrap(), "--budget", "0.8"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--layer-height"));
}

#[test]
fn report_table_snapshot() {
    let dir = tempdir();
    let mesh = shapes::cone(40.0, 6.0, 32);
    let path = dir.path().join("cone.stl");
    std::fs::write(&path, write_binary_stl(&mesh, "cone")).unwrap();
    let out = bin()
        .args(["report", path.to_str().unwrap(), "--layers", "30"])
        .output()
        .unwrap();
    assert!(out.status.success());
    snap!(
        "budget_report_cone_30_layers",
        String::from_utf8(out.stdout).unwrap()
    );
}

#[test]
fn report_on_real_meshes() {
    for name in [
        "prusaslicer_shape_sphere.stl",
        "curaengine_testModel.stl",
        "uranium_sphere.obj",
    ] {
        let Some(path) = testdata(&format!("stl/{name}")) else {
            return;
        };
        let mesh = varilayer::read_mesh(&path).unwrap();
        let paper = report_json::<&str>(&path, &[]);
        let n = f(&paper, &["stack", "layers"]) as usize;
        // The command's stack is the paper's sweep with a top at every flat face.
        let surface = Surface::new(&mesh);
        let targets = varilayer::flats::flat_targets(
            &varilayer::flats::find_flats(&surface),
            &PARAMS,
            surface.height,
            None,
        );
        assert_eq!(
            n,
            varilayer::stack::slicing::adaptive_stack_through(
                &surface,
                &Metric::Volumetric { quality: 0.5 },
                &PARAMS,
                &targets
            )
            .len()
        );
        let budget = report_json(&path, &["--layers", &n.to_string()]);
        let eb = f(&budget, &["stack", "mean_error"]);
        assert!(eb <= f(&paper, &["stack", "mean_error"]) + 1e-9, "{name}");
        assert!(
            eb <= f(&budget, &["uniform", "mean_error"]) + 1e-9,
            "{name}"
        );
    }
}

/// 3DBenchy (extracted from the 3MF at run time): at the paper stack's layer
/// count the budget stack beats both the paper's stack and uniform.
#[test]
fn benchy_budget_beats_paper_and_uniform() {
    let Some(mesh) = crate::util::benchy() else {
        return;
    };
    assert_eq!(mesh.len(), 225_154);
    let es = ErrorSurface::new(&mesh);
    assert!((es.height - 48.0).abs() < 0.01, "{}", es.height);
    let paper = adaptive_stack(
        &Surface::new(&mesh),
        &Metric::Volumetric { quality: 0.5 },
        &PARAMS,
    );
    let n = paper.len();
    let budget = budget_stack(&es, &PARAMS, n, Lattice::default(), None, &[]).unwrap();
    assert_eq!(budget.len(), n);
    let uniform = varilayer::report::uniform_with_count(es.height, n, 0.2);
    let (eb, ep, eu) = (
        es.mean_error(&budget).unwrap(),
        es.mean_error(&paper).unwrap(),
        es.mean_error(&uniform).unwrap(),
    );
    eprintln!("3DBenchy at {n} layers: budget {eb:.5}, paper {ep:.5}, uniform {eu:.5}");
    assert!(eb < ep && ep < eu);
    // Budget mode's claim: at least 21 % below uniform.
    assert!(eb < 0.79 * eu, "{eb} vs {eu}");
}

/// The fewest lattice layers that keep the bound beat the paper's greedy rule
/// applied on the same lattice; the unrounded greedy stack (free to use any
/// height) can still need fewer layers than any 0.01 mm lattice stack, so it
/// is reported, not compared.
#[test]
fn fewest_layers_beat_the_greedy_stack() {
    let Some(path) = testdata("stl/prusaslicer_shape_sphere.stl") else {
        return;
    };
    let mesh = varilayer::read_mesh(&path).unwrap();
    let metric = Metric::Volumetric { quality: 0.25 };
    let surface = Surface::new(&mesh);
    let paper = adaptive_stack(&surface, &metric, &PARAMS);
    let es = ErrorSurface::new(&mesh);
    let few = fewest_layers_stack(&es, &PARAMS, &metric, Lattice::default(), &[]).unwrap();
    let greedy =
        varilayer::budget::greedy_lattice_stack(&es, &PARAMS, &metric, Lattice::default(), &[])
            .unwrap();
    let v = |s| varilayer::stack::violations(&surface, s, &metric, &PARAMS.limits).pairs;
    assert_eq!(v(&paper), 0);
    assert_eq!(v(&few), 0);
    assert_eq!(v(&greedy), 0);
    eprintln!(
        "sphere Q 0.25: paper {} layers (any height), greedy on the lattice {}, fewest on the lattice {}",
        paper.len(),
        greedy.len(),
        few.len()
    );
    assert!(few.len() <= greedy.len());
}

/// `report --format csv` carries the table's rows, with the same numbers as
/// the JSON.
#[test]
fn report_csv_has_the_table_rows() {
    let dir = crate::util::tempdir();
    let stl = dir.path().join("cone.stl");
    std::fs::write(
        &stl,
        varilayer::mesh::write_binary_stl(&varilayer::shapes::cone(30.0, 6.0, 48), "generated"),
    )
    .unwrap();
    let o = crate::util::bin()
        .arg("report")
        .arg(&stl)
        .args(["--format", "csv"])
        .output()
        .unwrap();
    assert!(o.status.success());
    let csv = String::from_utf8(o.stdout).unwrap();
    let cell = |row: &str, col: usize| -> String {
        csv.lines()
            .find(|l| l.split(',').next() == Some(row))
            .unwrap_or_else(|| panic!("no row {row} in {csv}"))
            .split(',')
            .nth(col)
            .unwrap()
            .to_string()
    };
    assert_eq!(csv.lines().next(), Some("figure,stack,uniform"));
    let json = report_json::<&str>(&stl, &[]);
    assert_eq!(cell("layers", 1), json["stack"]["layers"].to_string());
    assert_eq!(
        cell("violations", 2),
        json["uniform"]["violations"].to_string()
    );
    let e: f64 = cell("mean error (mm)", 1).parse().unwrap();
    assert!((e - json["stack"]["mean_error"].as_f64().unwrap()).abs() < 1e-5);
    assert!(csv.lines().any(|l| l.starts_with("print time (min),")));
}
