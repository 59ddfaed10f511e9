//! The print-time model against PrusaSlicer 2.5's own estimate, and the
//! time-budget mode against the other stacks at equal time.

use std::collections::HashMap;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use crate::util::{bin, prusa_estimate, prusa_gcode, report_json, slicer, tempdir, testdata};

/// The shared meshes of the estimate comparison.
const MESHES: &[&str] = &[
    "stl/prusaslicer_shape_cylinder.stl",
    "stl/prusaslicer_shape_sphere.stl",
    "stl/prusaslicer_shape_cone.stl",
    "stl/calibshapes_CalibrationCube.stl",
    "stl/calibshapes_Overhang.stl",
    "stl/curaengine_testModel.stl",
];

/// The meshes of the equal-time comparison besides 3DBenchy.
const EQUAL_TIME: &[&str] = &[
    "stl/prusaslicer_shape_sphere.stl",
    "stl/prusaslicer_shape_cone.stl",
    "stl/calibshapes_Overhang.stl",
    "stl/curaengine_testModel.stl",
];

const INI: &str = "generated_recipes/ps_marlin2_relE.ini";

/// One stack written into a project and sliced.
#[derive(Clone, Debug)]
struct Case {
    mesh: String,
    stack: String,
    layers: usize,
    /// PrusaSlicer's estimate, s (NaN where the stack was not sliced).
    real: f64,
    /// varilayer's, s.
    model: f64,
    /// The stack's mean volumetric error, mm.
    error: f64,
    /// The object's height, mm.
    height: f64,
}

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

/// The cases sliced so far in this run, by mesh and arguments: the tests
/// share the stacks they both slice (a slice is seconds of PrusaSlicer).
type Sliced = Mutex<HashMap<(PathBuf, Vec<String>), Arc<OnceLock<Case>>>>;

/// Writes the stack `args` chooses into a project, slices it with the shared
/// settings and reads both estimates and the error (once per mesh and
/// arguments in a test run; the files go when the figures are read).
fn run_case(ps: &Path, ini: &Path, mesh: &Path, label: &str, args: &[&str]) -> Case {
    static SLICED: OnceLock<Sliced> = OnceLock::new();
    let key = (
        PathBuf::from(mesh.file_name().unwrap()),
        args.iter().map(|a| a.to_string()).collect(),
    );
    let cell = SLICED
        .get_or_init(Default::default)
        .lock()
        .unwrap()
        .entry(key)
        .or_default()
        .clone();
    let mut case = cell
        .get_or_init(|| {
            let dir = tempdir();
            let name = mesh.file_stem().unwrap().to_string_lossy().to_string();
            let p = dir.path().join(format!("{name}.3mf"));
            apply(mesh, &p, args);
            let g = prusa_gcode(
                ps,
                &p,
                &[OsStr::new("--load"), ini.as_os_str()],
                &p.with_extension("gcode"),
            );
            let r = report_json(&p, &[OsStr::new("--print-settings"), ini.as_os_str()]);
            Case {
                mesh: name,
                stack: String::new(),
                layers: r["stack"]["layers"].as_u64().unwrap() as usize,
                real: prusa_estimate(&g).expect("PrusaSlicer writes its estimate"),
                model: r["time"]["stack_seconds"].as_f64().unwrap(),
                error: r["stack"]["mean_error"].as_f64().unwrap(),
                height: r["object_height"].as_f64().unwrap(),
            }
        })
        .clone();
    case.stack = label.to_string();
    case
}

fn print_cases(title: &str, cases: &[Case]) {
    eprintln!("{title}");
    eprintln!(
        "| mesh | stack | layers | PrusaSlicer (s) | varilayer (s) | difference | mean error (mm) |"
    );
    eprintln!("|---|---|---|---|---|---|---|");
    for c in cases {
        let (real, off) = if c.real.is_nan() {
            ("—".to_string(), "—".to_string())
        } else {
            (
                format!("{:.0}", c.real),
                format!("{:+.1} %", 100.0 * (c.model / c.real - 1.0)),
            )
        };
        eprintln!(
            "| {} | {} | {} | {real} | {:.0} | {off} | {:.5} |",
            c.mesh, c.stack, c.layers, c.model, c.error
        );
    }
}

/// The 3DBenchy mesh as an STL (its 2.8 project's custom G-code does not
/// parse in PrusaSlicer 2.5).
fn benchy_stl(dir: &Path) -> Option<PathBuf> {
    let mesh = crate::util::benchy()?;
    let p = dir.join("benchy.stl");
    std::fs::write(&p, varilayer::mesh::write_binary_stl(&mesh, "benchy")).unwrap();
    Some(p)
}

/// For 6 meshes × 3 stacks and 3DBenchy at uniform 0.2 mm: varilayer's
/// estimate within ±8 % of PrusaSlicer's (the model reaches ±5.6 %), and the
/// saving of each stack over uniform 0.2 mm within ±25 % of PrusaSlicer's
/// saving or 5 % of the uniform time, whichever is larger (a saving is the
/// difference of two estimates, so its error is theirs). Prints the whole
/// table.
#[test]
fn estimates_follow_prusaslicer() {
    let Some(ps) = slicer("prusa-slicer") else {
        return;
    };
    let Some(ini) = testdata(INI) else { return };
    let dir = tempdir();
    let mut cases = Vec::new();
    let mut savings = Vec::new();
    for rel in MESHES {
        let Some(mesh) = testdata(rel) else { return };
        let u = run_case(&ps, &ini, &mesh, "uniform 0.2", &["--uniform", "0.2"]);
        let q = run_case(&ps, &ini, &mesh, "Q 0.5", &with_lo(&["-Q", "0.5"]));
        let n = q.layers.to_string();
        let b = run_case(&ps, &ini, &mesh, "budget", &with_lo(&["--layers", &n]));
        for other in [&q, &b] {
            savings.push((
                u.mesh.clone(),
                other.stack.clone(),
                u.real - other.real,
                u.model - other.model,
                u.real,
            ));
        }
        cases.extend([u, q, b]);
    }
    if let Some(benchy) = benchy_stl(dir.path()) {
        cases.push(run_case(
            &ps,
            &ini,
            &benchy,
            "uniform 0.2",
            &["--uniform", "0.2"],
        ));
    }
    print_cases("estimates", &cases);
    eprintln!(
        "\n| mesh | uniform 0.2 → | PrusaSlicer saving (s) | varilayer saving (s) | difference |"
    );
    eprintln!("|---|---|---|---|---|");
    for (m, s, real, model, _) in &savings {
        eprintln!(
            "| {m} | {s} | {real:.0} | {model:.0} | {:+.1} % |",
            100.0 * (model / real - 1.0)
        );
    }
    for c in &cases {
        let d = c.model / c.real - 1.0;
        assert!(
            d.abs() <= 0.08,
            "{} {}: {:+.1} %",
            c.mesh,
            c.stack,
            100.0 * d
        );
    }
    for (m, s, real, model, uniform) in &savings {
        assert!(
            (model - real).abs() <= (0.25 * real.abs()).max(0.05 * uniform),
            "{m} {s}: saving {model:.0} s against PrusaSlicer's {real:.0} s"
        );
    }
}

/// `args` after PrusaSlicer's thinnest layer in the shared settings (the
/// flat faces of the 32-bit Benchy STL need layers under 0.1 mm to land on a
/// top); both tests slice their Q and layer-budget stacks with it, so they
/// share them.
fn with_lo<'a>(args: &[&'a str]) -> Vec<&'a str> {
    ["--min-height", "0.07"]
        .iter()
        .chain(args)
        .copied()
        .collect()
}

/// The equal-time meshes: 3DBenchy (written into `dir`) and [`EQUAL_TIME`].
fn equal_time_meshes(dir: &Path) -> Option<Vec<PathBuf>> {
    let mut meshes: Vec<PathBuf> = benchy_stl(dir).into_iter().collect();
    for rel in EQUAL_TIME {
        meshes.push(testdata(rel)?);
    }
    Some(meshes)
}

/// What both equal-time comparisons start from: PrusaSlicer, the shared
/// settings, a folder (which holds Benchy's STL) and the meshes; `None`
/// (skipped, with the reason printed) when one is absent.
fn equal_time_setup() -> Option<(PathBuf, PathBuf, tempfile::TempDir, Vec<PathBuf>)> {
    let ps = slicer("prusa-slicer")?;
    let ini = testdata(INI)?;
    let dir = tempdir();
    let meshes = equal_time_meshes(dir.path())?;
    Some((ps, ini, dir, meshes))
}

/// The model's figures of the stack `args` chooses, without a slice: the
/// stack written into a project by `apply` and read back by `report` with
/// the shared settings, as [`run_case`] does after slicing (`real` is NaN).
fn model_case(ini: &Path, mesh: &Path, label: &str, args: &[&str]) -> Case {
    let dir = tempdir();
    let name = mesh.file_stem().unwrap().to_string_lossy().to_string();
    let p = dir.path().join(format!("{name}.3mf"));
    apply(mesh, &p, args);
    let r = report_json(&p, &[OsStr::new("--print-settings"), ini.as_os_str()]);
    Case {
        mesh: name,
        stack: label.to_string(),
        layers: r["stack"]["layers"].as_u64().unwrap() as usize,
        real: f64::NAN,
        model: r["time"]["stack_seconds"].as_f64().unwrap(),
        error: r["stack"]["mean_error"].as_f64().unwrap(),
        height: r["object_height"].as_f64().unwrap(),
    }
}

/// Benchy and 4 more meshes at the time of the paper's Q 0.5 stack: the
/// time-budget stack against uniform, the Q stack and the layer budget. The
/// time budget gets the model's time of the Q stack as its limit; where the
/// layer budget's model time is no larger, the time budget's error must not
/// be larger (the DP's optimality). Those are the model's figures, so they
/// come from `report` alone; PrusaSlicer slices only the time-budget stacks
/// of the small meshes, to check end to end that it takes them and that the
/// model's time of them is within the estimates' ±8 %. The comparison at
/// equal real time (PrusaSlicer's) is [`time_budget_at_equal_real_time`].
#[test]
fn time_budget_at_equal_time() {
    let Some((ps, ini, _dir, meshes)) = equal_time_setup() else {
        return;
    };
    let ini_s = ini.to_str().unwrap();
    let mut cases = Vec::new();
    for mesh in &meshes {
        let q = model_case(&ini, mesh, "Q 0.5", &with_lo(&["-Q", "0.5"]));
        let n = q.layers.to_string();
        let minutes = format!("{:.4}", q.model / 60.0);
        let uh = format!("{:.4}", (q.height - 0.2) / (q.layers - 1) as f64);
        let u = model_case(&ini, mesh, "uniform", &["--uniform", &uh]);
        let b = model_case(&ini, mesh, "layer budget", &with_lo(&["--layers", &n]));
        let t_args = with_lo(&["-Q", "0.5", "--time", &minutes, "--print-settings", ini_s]);
        let t = if q.mesh == "benchy" {
            model_case(&ini, mesh, "time budget", &t_args)
        } else {
            let t = run_case(&ps, &ini, mesh, "time budget", &t_args);
            let d = t.model / t.real - 1.0;
            assert!(
                d.abs() <= 0.08,
                "{}: the time budget's stack {:+.1} % off",
                t.mesh,
                100.0 * d
            );
            t
        };
        assert!(t.model <= q.model + 0.5, "{}: the limit holds", t.mesh);
        if b.model <= t.model {
            assert!(
                t.error <= b.error + 1e-9,
                "{}: {} > {}",
                t.mesh,
                t.error,
                b.error
            );
        }
        cases.extend([u, q, b, t]);
    }
    print_cases(
        "equal time (time budget at the model's time of Q 0.5; PrusaSlicer's time where sliced)",
        &cases,
    );
    eprintln!("\n| mesh | time budget vs layer budget: error | model time |");
    eprintln!("|---|---|---|");
    for w in cases.chunks(4) {
        eprintln!(
            "| {} | {:+.1} % | {:+.1} % |",
            w[0].mesh,
            100.0 * (w[3].error / w[2].error - 1.0),
            100.0 * (w[3].model / w[2].model - 1.0)
        );
    }
}

/// The error at PrusaSlicer's time `target` along a family of stacks
/// (`case(x)` for a time limit or a layer count `x`): secant steps on `x`
/// from `x0` until the real time is within 0.5 % of `target` (at most
/// `steps` slices past the first), then the error interpolated linearly in
/// real time between the two closest slices. Returns that error and the
/// slices.
fn at_real_time(
    target: f64,
    x0: f64,
    steps: usize,
    round: impl Fn(f64) -> f64,
    case: impl Fn(f64) -> Case,
) -> (f64, Vec<(f64, Case)>) {
    let mut seen = vec![(x0, case(x0))];
    // The first step assumes real time ∝ x.
    let mut x = round(x0 * target / seen[0].1.real);
    for _ in 0..steps {
        if seen.iter().any(|(s, _)| *s == x) {
            break;
        }
        let c = case(x);
        let done = (c.real / target - 1.0).abs() < 0.005;
        seen.push((x, c));
        if done {
            break;
        }
        let n = seen.len();
        let ((x1, c1), (x2, c2)) = (&seen[n - 2], &seen[n - 1]);
        if (c2.real - c1.real).abs() < 1e-9 {
            break;
        }
        x = round(x2 + (target - c2.real) * (x2 - x1) / (c2.real - c1.real));
    }
    let mut by = seen.clone();
    by.sort_by(|a, b| {
        (a.1.real - target)
            .abs()
            .total_cmp(&(b.1.real - target).abs())
    });
    let error = match by.as_slice() {
        [(_, a), (_, b), ..] if (a.real - b.real).abs() > 1e-9 => {
            a.error + (target - a.real) * (b.error - a.error) / (b.real - a.real)
        }
        [(_, a), ..] => a.error,
        [] => f64::NAN,
    };
    (error, seen)
}

/// Measurement, not a check of CI (a few minutes of slicing): the time budget
/// against the layer budget at equal REAL time. For Benchy and
/// [`EQUAL_TIME`], the `--time` limit whose time-budget stack PrusaSlicer
/// times equal to the Q 0.5 stack, and the `--layers` count whose layer
/// budget does, found by secant steps (each a slice); their errors at that
/// time compared. `cargo test --test integration
/// print_time::time_budget_at_equal_real_time -- --ignored --nocapture`.
#[test]
#[ignore]
fn time_budget_at_equal_real_time() {
    let Some((ps, ini, _dir, meshes)) = equal_time_setup() else {
        return;
    };
    let ini_s = ini.to_str().unwrap();
    let mut rows = Vec::new();
    for mesh in &meshes {
        let q = run_case(&ps, &ini, mesh, "Q 0.5", &with_lo(&["-Q", "0.5"]));
        let (time_error, by_time) = at_real_time(
            q.real,
            q.model / 60.0,
            3,
            |m| (m * 1e4).round() / 1e4,
            |m| {
                let minutes = format!("{m:.4}");
                run_case(
                    &ps,
                    &ini,
                    mesh,
                    "time budget",
                    &with_lo(&["-Q", "0.5", "--time", &minutes, "--print-settings", ini_s]),
                )
            },
        );
        let (layer_error, by_count) = at_real_time(q.real, q.layers as f64, 3, f64::round, |n| {
            let n = format!("{n:.0}");
            run_case(&ps, &ini, mesh, "layer budget", &with_lo(&["--layers", &n]))
        });
        for (x, c) in by_time.iter().chain(&by_count) {
            eprintln!(
                "{} {} {x}: {} layers, PrusaSlicer {:.0} s (Q 0.5: {:.0} s), model {:.0} s, error {:.5} mm",
                c.mesh, c.stack, c.layers, c.real, q.real, c.model, c.error
            );
        }
        rows.push((q, time_error, layer_error));
    }
    eprintln!("\n| mesh | PrusaSlicer time of Q 0.5 (s) | Q 0.5 error | layer budget error | time budget error | time vs layer budget |");
    eprintln!("|---|---|---|---|---|---|");
    for (q, t, l) in &rows {
        eprintln!(
            "| {} | {:.0} | {:.5} | {l:.5} | {t:.5} | {:+.1} % |",
            q.mesh,
            q.real,
            q.error,
            100.0 * (t / l - 1.0)
        );
    }
    // The goals: at equal real time the time budget is no worse than the
    // layer budget beyond PrusaSlicer's second-to-second jitter (0.5 %; it
    // was at most 0.1 % worse, testModel's slices bracketing the layer
    // budget's own stack) and at least 5 % better on Benchy (5.4 %).
    for (q, t, l) in &rows {
        assert!(t <= &(l * 1.005), "{}: {t} against {l}", q.mesh);
        if q.mesh == "benchy" {
            assert!(t <= &(l * 0.95), "benchy: {t} against {l}");
        }
    }
}

/// Without a slicer: the report's time keys, `--time` keeps its limit and
/// beats uniform layers of its error, `--time-budget` needs `--layer-height`, and a
/// bad settings file is a one-line error naming it.
#[test]
fn report_and_time_budget_from_the_command_line() {
    let dir = tempdir();
    let stl = dir.path().join("tower.stl");
    let mesh = varilayer::shapes::fig6_tower(4.0, 1.5, 48);
    std::fs::write(&stl, varilayer::mesh::write_binary_stl(&mesh, "tower")).unwrap();
    let q = report_json(&stl, &["-Q", "0.5"]);
    let t = &q["time"];
    let stack_s = t["stack_seconds"].as_f64().unwrap();
    assert!(stack_s > 0.0 && t["uniform_seconds"].as_f64().unwrap() > 0.0);
    assert_eq!(t["settings"], "PrusaSlicer's defaults");
    // The old keys are all there.
    for k in [
        "object_height",
        "surface_area",
        "stack",
        "uniform",
        "relative_difference",
        "flats",
    ] {
        assert!(q.get(k).is_some(), "{k}");
    }
    let minutes = format!("{:.4}", stack_s / 60.0);
    let tb = report_json(&stl, &["-Q", "0.5", "--time", &minutes]);
    let tb_s = tb["time"]["stack_seconds"].as_f64().unwrap();
    assert!(tb_s <= stack_s + 0.1, "{tb_s} > {stack_s}");
    // It beats uniform layers: those with its error take longer. (The Q
    // stack itself is no bound: the DP is exact over each layer's time
    // alone and the limit is checked with the stack's own shells; on this
    // tower the best stack it finds within the Q stack's time has 3 % more
    // error than the Q stack.)
    let same = tb["time"]["same_error_uniform"]["seconds"]
        .as_f64()
        .unwrap();
    assert!(tb_s < same, "{tb_s} against uniform {same}");
    assert_eq!(tb["time"]["settings"], "the recipe's time budget");
    let out = bin()
        .arg("report")
        .arg(&stl)
        .args(["--time-budget", "0.8"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let bad = dir.path().join("bad.ini");
    std::fs::write(&bad, "perimeters = three\n").unwrap();
    let out = bin()
        .arg("report")
        .arg(&stl)
        .arg("--print-settings")
        .arg(&bad)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.ini") && err.contains("line 1"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

/// Development aid, not a check: writes the 3DBenchy mesh as an STL to
/// `$VARILAYER_BENCHY_STL` for slicing by hand.
#[test]
#[ignore]
fn write_benchy_stl() {
    let Ok(out) = std::env::var("VARILAYER_BENCHY_STL") else {
        return;
    };
    let Some(mesh) = crate::util::benchy() else {
        return;
    };
    std::fs::write(out, varilayer::mesh::write_binary_stl(&mesh, "benchy")).unwrap();
}

/// Development aid, not a check: the model's time by feature for each model
/// in `$VARILAYER_PARTS` (paths separated by `:`; a project's stored recipe,
/// a mesh at uniform 0.2 mm), with the shared settings, to set beside a
/// G-code's feature sums. Writes each layer's figures to `PATH.parts`, and
/// its time with the stack's own shells and alone to `PATH.alone`.
#[test]
#[ignore]
fn model_parts_by_feature() {
    let Ok(list) = std::env::var("VARILAYER_PARTS") else {
        return;
    };
    let Some(ini) = testdata(INI) else { return };
    let settings = varilayer::print_time::read_print_settings(&ini).unwrap();
    let model = varilayer::print_time::PrintModel::from_settings(&settings);
    for path in list.split(':') {
        // A project's stored recipe, else uniform 0.2 mm.
        let file = varilayer::load_model_file(Path::new(path)).unwrap();
        let mesh = file.mesh;
        let stack = match &file.recipe {
            Some(r) => varilayer::build_stack_for_mesh(&mesh, r).unwrap(),
            None => varilayer::stack::uniform_stack(
                mesh.height(),
                0.2,
                &varilayer::SliceParams::default(),
            ),
        };
        let p = varilayer::print_time::TimeProfile::new(&mesh, model, 0.2);
        let mut sum = varilayer::print_time::LayerParts::default();
        let mut rows = String::new();
        for ((b, t), l) in stack.layers().zip(p.stack_parts(&stack)) {
            rows += &format!(
                "{t:.3} {:.2} {:.2} {:.2} {:.2} {:.2} {:.2} {:.2} {:.2} {:.2} {:.1} {:.1} {:.1} {:.2} {:.2} {} {} {:.2} {:.2}\n",
                l.external_perimeter,
                l.perimeter,
                l.small_perimeter,
                l.solid_infill,
                l.top_solid_infill,
                l.bridge_infill,
                l.sparse_infill,
                l.travel,
                l.slowdown,
                l.perimeter_length,
                l.solid_length,
                l.sparse_length,
                p.area_at(0.5 * (b + t)),
                p.length_at(0.5 * (b + t)),
                l.loops,
                l.islands,
                l.infill_area,
                l.thin_length,
            );
            sum.external_perimeter += l.external_perimeter;
            sum.perimeter += l.perimeter;
            sum.small_perimeter += l.small_perimeter;
            sum.solid_infill += l.solid_infill;
            sum.top_solid_infill += l.top_solid_infill;
            sum.bridge_infill += l.bridge_infill;
            sum.sparse_infill += l.sparse_infill;
            sum.travel += l.travel;
            sum.slowdown += l.slowdown;
            sum.perimeter_length += l.perimeter_length;
            sum.solid_length += l.solid_length;
            sum.sparse_length += l.sparse_length;
        }
        std::fs::write(format!("{path}.parts"), rows).unwrap();
        // Each layer's time with its shells from its own stack and alone
        // (what the time-budget DP optimises), side by side.
        let alone: String = stack
            .layers()
            .zip(p.layer_times(&stack))
            .map(|((b, t), own)| format!("{b:.3} {t:.3} {own:.2} {:.2}\n", p.layer_time(b, t)))
            .collect();
        std::fs::write(format!("{path}.alone"), alone).unwrap();
        eprintln!(
            "{path}: {} layers, total {:.1} min\n  {sum:.0?}",
            stack.len(),
            sum.total() / 60.0
        );
    }
}

/// A copy of the project `src` whose `Slic3r_PE.config` has `lines` added.
fn with_project_settings(src: &Path, out: &Path, lines: &str) {
    use std::io::{Read, Write};
    let mut z = zip::ZipArchive::new(std::fs::File::open(src).unwrap()).unwrap();
    let mut w = zip::ZipWriter::new(std::fs::File::create(out).unwrap());
    let opts = zip::write::SimpleFileOptions::default();
    for i in 0..z.len() {
        let mut e = z.by_index(i).unwrap();
        let name = e.name().unwrap().to_string();
        let mut bytes = Vec::new();
        e.read_to_end(&mut bytes).unwrap();
        if name == "Metadata/Slic3r_PE.config" {
            bytes.extend_from_slice(lines.as_bytes());
        }
        w.start_file(name.as_str(), opts).unwrap();
        w.write_all(&bytes).unwrap();
    }
    w.finish().unwrap();
}

/// `apply --time` on a project estimates with the project's own print
/// settings, as `report` does, and `--print-settings` overrides them.
#[test]
fn apply_time_reads_the_project_settings() {
    let Some(mesh) = testdata("stl/prusaslicer_shape_cone.stl") else {
        return;
    };
    let dir = tempdir();
    let base = dir.path().join("base.3mf");
    apply(&mesh, &base, &["--uniform", "0.2"]);
    // The project prints slowly: five perimeters, slow perimeters and infill.
    let slow = [
        ("perimeters", "5"),
        ("perimeter_speed", "25"),
        ("infill_speed", "30"),
    ];
    let project = dir.path().join("slow.3mf");
    let lines: String = slow.iter().map(|(k, v)| format!("; {k} = {v}\n")).collect();
    with_project_settings(&base, &project, &lines);
    let ini = dir.path().join("slow.ini");
    let ini_text: String = slow.iter().map(|(k, v)| format!("{k} = {v}\n")).collect();
    std::fs::write(&ini, ini_text).unwrap();
    let defaults = dir.path().join("empty.ini");
    std::fs::write(&defaults, "").unwrap();
    let q = report_json(&project, &["-Q", "0.5"]);
    assert_eq!(q["time"]["settings"], "the project's settings");
    let limit = q["time"]["stack_seconds"].as_f64().unwrap();
    let minutes = format!("{:.4}", limit / 60.0);
    let run = |name: &str, extra: &[&OsStr]| {
        let out = dir.path().join(name);
        let mut args: Vec<&OsStr> = ["-Q", "0.5", "--time", minutes.as_str()]
            .into_iter()
            .map(OsStr::new)
            .collect();
        args.extend_from_slice(extra);
        let o = bin()
            .arg("apply")
            .arg(&project)
            .arg("-o")
            .arg(&out)
            .args(&args)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        report_json(&out, &[] as &[&str])
    };
    let own = run("own.3mf", &[]);
    let given = run(
        "given.3mf",
        &[OsStr::new("--print-settings"), ini.as_os_str()],
    );
    let default = run(
        "default.3mf",
        &[OsStr::new("--print-settings"), defaults.as_os_str()],
    );
    let layers = |r: &serde_json::Value| r["stack"]["layers"].as_u64().unwrap();
    let seconds = |r: &serde_json::Value| r["time"]["stack_seconds"].as_f64().unwrap();
    eprintln!(
        "limit {limit:.0} s: project's settings {} layers {:.0} s, the same as an ini {} layers, defaults {} layers",
        layers(&own),
        seconds(&own),
        layers(&given),
        layers(&default)
    );
    // The project's settings and the same values from a file choose one stack.
    assert_eq!(layers(&own), layers(&given));
    assert_eq!(own["stack"]["mean_error"], given["stack"]["mean_error"]);
    assert!(seconds(&own) <= limit + 0.5, "{} > {limit}", seconds(&own));
    // PrusaSlicer's defaults print faster, so the same minutes buy more layers.
    assert!(
        layers(&default) > layers(&own),
        "{} vs {}",
        layers(&default),
        layers(&own)
    );
}
