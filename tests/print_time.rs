//! The print-time model against PrusaSlicer 2.5's own estimate.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};

use crate::util::{bin, prusa_estimate, prusa_gcode, slicer, tempdir, testdata};

/// The shared meshes of the comparison.
const MESHES: &[&str] = &[
    "stl/prusaslicer_shape_cylinder.stl",
    "stl/prusaslicer_shape_sphere.stl",
    "stl/prusaslicer_shape_cone.stl",
    "stl/calibshapes_CalibrationCube.stl",
    "stl/calibshapes_Overhang.stl",
    "stl/curaengine_testModel.stl",
];

fn apply(mesh: &Path, out: &Path, args: &[&str]) {
    let o = bin()
        .arg("apply")
        .arg(mesh)
        .arg("-o")
        .arg(out)
        .args(args)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn layer_count(mesh: &Path, args: &[&str]) -> usize {
    crate::util::report_json(mesh, args)["stack"]["layers"]
        .as_u64()
        .unwrap() as usize
}

/// Model estimate of the layers PrusaSlicer printed.
fn model_estimate(mesh: &Path, gcode: &Path, ini: &Path) -> f64 {
    let m = varilayer::load_model(mesh).unwrap();
    let settings = varilayer::read_print_settings(ini).unwrap();
    let model = varilayer::PrintModel::from_settings(&settings);
    let text = std::fs::read(gcode).unwrap();
    let mut tops: Vec<f64> = varilayer::gcode_layers(&text)
        .unwrap()
        .iter()
        .map(|l| l.top)
        .filter(|t| *t > 0.0)
        .collect();
    tops.dedup_by(|b, a| *b <= *a);
    let stack = varilayer::LayerStack::from_tops(tops);
    varilayer::TimeProfile::new(&m, model, 0.2).stack_time(&stack)
}

#[test]
fn estimates_follow_prusaslicer() {
    let Some(ps) = slicer("prusa-slicer") else {
        return;
    };
    let Some(ini) = testdata("generated_recipes/ps_marlin2_relE.ini") else {
        return;
    };
    let dir = tempdir();
    let mut rows = Vec::new();
    for rel in MESHES {
        let Some(mesh) = testdata(rel) else { continue };
        let name = Path::new(rel)
            .file_stem()
            .unwrap()
            .to_string_lossy()
            .to_string();
        let n = layer_count(&mesh, &["-q", "0.5"]);
        let n_s = n.to_string();
        for (label, args) in [
            ("uniform 0.2", vec!["--uniform", "0.2"]),
            ("Q 0.5", vec!["-q", "0.5"]),
            ("budget", vec!["--layers", n_s.as_str()]),
        ] {
            let p = dir
                .path()
                .join(format!("{name}-{}.3mf", label.replace(' ', "_")));
            apply(&mesh, &p, &args);
            let g = prusa_gcode(
                &ps,
                &p,
                &[OsStr::new("--load"), ini.as_os_str()],
                &p.with_extension("gcode"),
            );
            let real = prusa_estimate(&g).unwrap();
            let est = model_estimate(&mesh, &g, &ini);
            rows.push((name.clone(), label, real, est));
        }
    }
    for (n, l, r, e) in &rows {
        eprintln!(
            "{n:<30} {l:<12} ps {r:>8.0} s  model {e:>8.0} s  {:+.1} %",
            100.0 * (e / r - 1.0)
        );
    }
    let _: Option<PathBuf> = None;
}
