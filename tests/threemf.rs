//! Integration tests: 3MF projects. The real PrusaSlicer 2.5 CLI slices
//! varilayer's output and its `;Z:` values must equal varilayer's layer tops;
//! Orca/Bambu projects round-trip with every other entry byte-identical; bad
//! input gives a one-line error and leaves the input untouched.

use std::io::{Read, Write};
use std::path::Path;
use std::process::Output;

use varilayer::mesh::write_binary_stl;
use varilayer::threemf::{
    parse_profile_text, read_project_with, Limits, Project, ThreeMfError, ORCA_PROFILE,
    PRUSA_PROFILE, VARILAYER_META,
};
use varilayer::{read_project, shapes, LayerStack, Mesh};

use crate::util::{bin, slicer, tempdir, testdata, REAR_SEAMS};

macro_rules! snap { ($name:expr, $v:expr) => {
    insta::with_settings!({ snapshot_path => concat!(env!("CARGO_MANIFEST_DIR"), "/snapshots"),
                            prepend_module_to_snapshot => false }, { insta::assert_snapshot!($name, $v); })
}; }

// ---------- helpers ----------

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("run varilayer")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn p(path: &Path) -> &str {
    path.to_str().expect("utf-8 path")
}

/// A zip with the given entries (deflated), written with the zip crate.
fn make_zip(path: &Path, entries: &[(&str, &[u8])]) {
    let f = std::fs::File::create(path).unwrap();
    let mut w = zip::ZipWriter::new(f);
    let o = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated);
    for (n, d) in entries {
        w.start_file(*n, o).unwrap();
        w.write_all(d).unwrap();
    }
    w.finish().unwrap();
}

const RELS: &str = r#"<?xml version="1.0" encoding="UTF-8"?>
<Relationships xmlns="http://schemas.openxmlformats.org/package/2006/relationships">
 <Relationship Target="/3D/3dmodel.model" Id="rel-1" Type="http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel"/>
</Relationships>"#;
const TYPES: &str = r#"<?xml version="1.0" encoding="UTF-8"?>
<Types xmlns="http://schemas.openxmlformats.org/package/2006/content-types">
 <Default Extension="rels" ContentType="application/vnd.openxmlformats-package.relationships+xml"/>
 <Default Extension="model" ContentType="application/vnd.ms-package.3dmanufacturing-3dmodel+xml"/>
</Types>"#;

/// `<object>` XML for a mesh, vertices shared (slicers need a connected mesh).
fn object_xml(id: u32, name: &str, mesh: &Mesh) -> String {
    let mut index = std::collections::HashMap::new();
    let mut verts: Vec<String> = Vec::new();
    let tris: Vec<[usize; 3]> = mesh
        .triangles
        .iter()
        .map(|t| {
            t.map(|v| {
                let key = format!("x=\"{:.6}\" y=\"{:.6}\" z=\"{:.6}\"", v.x, v.y, v.z);
                *index.entry(key.clone()).or_insert_with(|| {
                    verts.push(key);
                    verts.len() - 1
                })
            })
        })
        .collect();
    let mut s = format!(
        "  <object id=\"{id}\" name=\"{name}\" type=\"model\">\n   <mesh>\n    <vertices>\n"
    );
    for v in &verts {
        s.push_str(&format!("     <vertex {v}/>\n"));
    }
    s.push_str("    </vertices>\n    <triangles>\n");
    for t in &tris {
        s.push_str(&format!(
            "     <triangle v1=\"{}\" v2=\"{}\" v3=\"{}\"/>\n",
            t[0], t[1], t[2]
        ));
    }
    s.push_str("    </triangles>\n   </mesh>\n  </object>\n");
    s
}

/// A PrusaSlicer-style model with the given objects and build items.
fn model_xml(objects: &str, items: &str) -> String {
    format!(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<model unit=\"millimeter\" xml:lang=\"en-US\" xmlns=\"http://schemas.microsoft.com/3dmanufacturing/core/2015/02\" xmlns:slic3rpe=\"http://schemas.slic3r.org/3mf/2017/06\">\n <metadata name=\"slic3rpe:Version3mf\">1</metadata>\n <metadata name=\"Application\">PrusaSlicer-2.5.0</metadata>\n <resources>\n{objects} </resources>\n <build>\n{items} </build>\n</model>\n"
    )
}

fn make_project(path: &Path, model: &str, extra: &[(&str, &[u8])]) {
    let mut e: Vec<(&str, &[u8])> = vec![
        ("[Content_Types].xml", TYPES.as_bytes()),
        ("_rels/.rels", RELS.as_bytes()),
        ("3D/3dmodel.model", model.as_bytes()),
    ];
    e.extend_from_slice(extra);
    make_zip(path, &e);
}

fn cube_project(path: &Path) {
    let m = model_xml(
        &object_xml(1, "cube", &shapes::cuboid(10.0, 10.0, 10.0)),
        "  <item objectid=\"1\" transform=\"1 0 0 0 1 0 0 0 1 100 100 0\" printable=\"1\"/>\n",
    );
    make_project(path, &m, &[]);
}

/// `;Z:` values of a G-code file.
fn gcode_z(path: &Path) -> Vec<f64> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter_map(|l| l.strip_prefix(";Z:"))
        .map(|z| z.trim().parse().unwrap())
        .collect()
}

/// Slices a project with PrusaSlicer's CLI and returns its layers' `;Z:`;
/// custom G-code is blanked because 2.8 projects use macros 2.5 cannot
/// parse. Seams go to the rear ([`REAR_SEAMS`]).
pub(crate) fn prusa_slice(slicer: &Path, project: &Path, extra: &[&str]) -> Vec<f64> {
    let blanks = [
        "--before-layer-gcode",
        "",
        "--layer-gcode",
        "G92 E0",
        "--use-relative-e-distances",
        "--start-gcode",
        "",
        "--end-gcode",
        "",
    ];
    let args: Vec<&std::ffi::OsStr> = blanks
        .iter()
        .chain(&REAR_SEAMS)
        .chain(extra)
        .map(std::ffi::OsStr::new)
        .collect();
    let out = project.with_extension("gcode");
    gcode_z(&crate::util::prusa_gcode(slicer, project, &args, &out))
}

/// Each object's stack recomputed from the recipe stored in the project.
fn stacks_from_recipes(project: &Project) -> Vec<LayerStack> {
    project
        .objects
        .iter()
        .map(|o| {
            let r = o.recipe.as_ref().expect("apply stores a recipe");
            varilayer::build_stack_for_mesh(&o.mesh, r).unwrap()
        })
        .collect()
}

/// Every G-code Z equals an expected top and every expected top appears
/// (within 1e-3 mm); returns the largest difference.
pub(crate) fn assert_same_layers(gcode: &[f64], stacks: &[LayerStack]) -> f64 {
    let mut want: Vec<f64> = stacks.iter().flat_map(|s| s.tops.iter().copied()).collect();
    want.sort_by(f64::total_cmp);
    let near = |x: f64, set: &[f64]| {
        set.iter()
            .map(|y| (x - y).abs())
            .fold(f64::INFINITY, f64::min)
    };
    let mut worst = 0.0f64;
    for &z in gcode {
        let d = near(z, &want);
        assert!(
            d < 1e-3,
            "slicer layer at z = {z} is {d} mm from every varilayer top"
        );
        worst = worst.max(d);
    }
    // The slicer leaves out layers with nothing to print; that happens at an
    // object's tip (a chess piece's point), so only a last top may be missing.
    let lasts: Vec<f64> = stacks.iter().map(|s| s.top()).collect();
    for &t in &want {
        let d = near(t, gcode);
        if d >= 1e-3 && lasts.contains(&t) {
            eprintln!("note: the top layer at {t} is empty in the slicer's G-code");
            continue;
        }
        assert!(
            d < 1e-3,
            "varilayer top {t} is missing from the G-code ({d} mm away)"
        );
        worst = worst.max(d);
    }
    if stacks.len() == 1 {
        assert_eq!(gcode.len(), stacks[0].len(), "layer count");
    }
    worst
}

fn raw_entries(path: &Path) -> Vec<(String, u32, Vec<u8>)> {
    let mut a = zip::ZipArchive::new(std::fs::File::open(path).unwrap()).unwrap();
    (0..a.len())
        .map(|i| {
            let mut f = a.by_index_raw(i).unwrap();
            let name = String::from_utf8_lossy(f.name_raw()).into_owned();
            let crc = f.crc32();
            let mut data = Vec::new();
            f.read_to_end(&mut data).unwrap();
            (name, crc, data)
        })
        .collect()
}

/// All input entries appear in the output in the same order with identical
/// compressed bytes and CRC, except `changed`; returns the names the output added.
pub(crate) fn assert_raw_copies(input: &Path, output: &Path, changed: &[&str]) -> Vec<String> {
    let a = raw_entries(input);
    let b = raw_entries(output);
    let is_changed = |n: &str| {
        n.eq_ignore_ascii_case(VARILAYER_META) || changed.iter().any(|c| c.eq_ignore_ascii_case(n))
    };
    let kept_a: Vec<_> = a.iter().filter(|e| !is_changed(&e.0)).collect();
    let kept_b: Vec<_> = b.iter().filter(|e| !is_changed(&e.0)).collect();
    assert_eq!(
        kept_a.len(),
        kept_b.len(),
        "entry count of {}",
        output.display()
    );
    for (x, y) in kept_a.iter().zip(&kept_b) {
        assert_eq!(x.0, y.0, "entry order");
        assert_eq!(x.1, y.1, "CRC of {}", x.0);
        assert!(x.2 == y.2, "compressed bytes of {} differ", x.0);
    }
    b.iter()
        .filter(|e| !a.iter().any(|x| x.0 == e.0))
        .map(|e| e.0.clone())
        .collect()
}

fn entry_text(path: &Path, name: &str) -> Option<String> {
    let mut a = zip::ZipArchive::new(std::fs::File::open(path).unwrap()).unwrap();
    let mut f = a.by_name(name).ok()?;
    let mut s = String::new();
    f.read_to_string(&mut s).unwrap();
    Some(s)
}

// ---------- end to end with PrusaSlicer ----------

#[test]
fn prusa_reproduces_a_project_made_from_a_generated_mesh() {
    let Some(ps) = slicer("prusa-slicer") else {
        return;
    };
    let dir = tempdir();
    let stl = dir.path().join("cone_sphere.stl");
    let mesh = shapes::merge(&[shapes::sphere(12.0, 40, 48), shapes::cone(30.0, 8.0, 48)]);
    std::fs::write(&stl, write_binary_stl(&mesh, "generated")).unwrap();
    let out = dir.path().join("cone_sphere.3mf");
    let o = run(&["apply", p(&stl), "-o", p(&out), "--quality", "0.3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let project = read_project(&out).unwrap();
    let stacks = stacks_from_recipes(&project);
    assert!(
        stacks[0]
            .heights()
            .windows(2)
            .any(|w| (w[0] - w[1]).abs() > 1e-3),
        "variable"
    );
    // No --first-layer-height: the project's own config must carry it.
    let z = prusa_slice(&ps, &out, &[]);
    let worst = assert_same_layers(&z, &stacks);
    eprintln!(
        "generated mesh: {} layers, worst |dz| {worst:.2e} mm",
        z.len()
    );
}

/// The curve's proof: a graded (0.04 mm), smoothed, edited stack written into a
/// 3MF comes back layer for layer from PrusaSlicer, every top on the grid;
/// and budget mode's: so does a budget stack of exactly 90 layers.
#[test]
fn prusa_reproduces_graded_and_edited_stacks() {
    let Some(ps) = slicer("prusa-slicer") else {
        return;
    };
    let dir = tempdir();
    let stl = dir.path().join("tower.stl");
    let mesh = shapes::merge(&[shapes::sphere(8.02, 40, 48), shapes::cone(30.0, 8.0, 48)]);
    std::fs::write(&stl, write_binary_stl(&mesh, "generated")).unwrap();
    for (k, extra) in [
        vec!["--z-step", "0.04"],
        vec!["--z-step", "0.04", "--smooth", "2", "--keep-bound"],
        vec![
            "--z-step",
            "0.04",
            "--edit",
            "quadratic:z=6,r=2,h=0.12",
            "--edit",
            "linear:from=10,to=12,h=0.28",
        ],
        // The budget stack goes everywhere a stack goes.
        vec!["--z-step", "0.04", "--layers", "90"],
    ]
    .iter()
    .enumerate()
    {
        let out = dir.path().join(format!("graded{k}.3mf"));
        let mut args = vec!["apply", p(&stl), "-o", p(&out), "--quality", "0.4"];
        args.extend(extra.iter().copied());
        let o = run(&args);
        assert!(o.status.success(), "{extra:?}: {}", stderr(&o));
        let project = read_project(&out).unwrap();
        let stacks = stacks_from_recipes(&project);
        // The last top is the object's height (f32 in the STL: 16.040001),
        // which the profile must end at; every other top is on the grid.
        let tops = &stacks[0].tops;
        assert!((tops[tops.len() - 1] - project.objects[0].height).abs() < 1e-9);
        for t in &tops[..tops.len() - 1] {
            let steps = t / 0.04;
            assert!(
                (steps - steps.round()).abs() < 1e-6,
                "{extra:?}: top {t} off the grid"
            );
        }
        let z = prusa_slice(&ps, &out, &[]);
        let worst = assert_same_layers(&z, &stacks);
        eprintln!(
            "graded {extra:?}: {} layers, worst |dz| {worst:.2e} mm",
            z.len()
        );
    }
}

#[test]
fn prusa_reproduces_each_prusaslicer_and_superslicer_project() {
    let Some(ps) = slicer("prusa-slicer") else {
        return;
    };
    let dir = tempdir();
    for name in [
        "generated_prusaslicer250_sphere_variable_layer_height.3mf",
        "superslicer_IDEX_Calibration.3mf",
        "prusaslicer_seam_test_object_benchy.3mf",
        "prusaslicer_xs_chess.3mf",
    ] {
        let Some(input) = testdata(&format!("3mf/{name}")) else {
            continue;
        };
        let out = dir.path().join(name);
        let o = run(&["apply", p(&input), "-o", p(&out)]);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        if name.starts_with("superslicer") {
            // SuperSlicer rounds heights to its printer's z_step (0.005 mm
            // here): the project's step becomes the gradation step.
            assert!(stderr(&o).contains("z_step 0.005"), "{}", stderr(&o));
            assert!(!stderr(&o).contains("not multiples"), "{}", stderr(&o));
        }
        let added = assert_raw_copies(&input, &out, &[PRUSA_PROFILE]);
        assert!(
            added
                .iter()
                .all(|n| n == PRUSA_PROFILE || n == VARILAYER_META),
            "{added:?}"
        );
        let project = read_project(&out).unwrap();
        let stacks = stacks_from_recipes(&project);
        if let Some(step) = project.settings.z_step() {
            assert_eq!(
                project.objects[0].recipe.as_ref().unwrap().z_step,
                Some(step)
            );
            for h in stacks[0].heights() {
                assert!(
                    ((h / step).round() * step - h).abs() < 1e-6,
                    "{h} is off the {step} grid"
                );
            }
        }
        // Projects without a print config slice with PrusaSlicer's defaults, whose
        // first layer (0.35) is not varilayer's default (0.2).
        let extra: &[&str] = if project.settings.source.is_none() {
            &["--first-layer-height", "0.2"]
        } else {
            &[]
        };
        let z = prusa_slice(&ps, &out, extra);
        let worst = assert_same_layers(&z, &stacks);
        eprintln!(
            "{name}: {} objects, {} G-code layers, worst |dz| {worst:.2e} mm",
            stacks.len(),
            z.len()
        );
    }
}

#[test]
fn prusa_reproduces_several_objects_with_a_rotated_scaled_instance() {
    let Some(ps) = slicer("prusa-slicer") else {
        return;
    };
    let dir = tempdir();
    // Object 1: a 10×20×30 box, placed rotated 90° about x and scaled 1.5
    // (height 1.5·20 = 30), plus a second, unrotated instance. Object 2: a ball.
    let objects = object_xml(1, "box", &shapes::cuboid(10.0, 20.0, 30.0))
        + &object_xml(2, "ball", &shapes::sphere(6.0, 24, 32))
        + "  <object id=\"3\" type=\"model\">\n   <components>\n    <component objectid=\"1\"/>\n   </components>\n  </object>\n";
    let items = "  <item objectid=\"1\" transform=\"1.5 0 0 0 0 1.5 0 -1.5 0 80 80 0\" printable=\"1\"/>\n  <item objectid=\"2\" transform=\"1 0 0 0 1 0 0 0 1 130 100 0\" printable=\"1\"/>\n  <item objectid=\"3\" transform=\"1 0 0 0 1 0 0 0 1 60 130 0\" printable=\"1\"/>\n";
    let input = dir.path().join("multi.3mf");
    make_project(&input, &model_xml(&objects, items), &[]);
    let project = read_project(&input).unwrap();
    assert_eq!(project.objects.len(), 2);
    assert!(
        (project.objects[0].height - 30.0).abs() < 1e-9,
        "{}",
        project.objects[0].height
    );
    assert_eq!(project.objects[0].instances, 2);
    assert!(
        (project.objects[1].height - 12.0).abs() < 1e-6,
        "{}",
        project.objects[1].height
    );

    let out = dir.path().join("multi_out.3mf");
    let o = run(&["apply", p(&input), "-o", p(&out), "--quality", "0.7"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = entry_text(&out, PRUSA_PROFILE).unwrap();
    let lines = parse_profile_text(&text).unwrap();
    assert_eq!(
        lines.iter().map(|l| l.object_id).collect::<Vec<_>>(),
        [1, 2]
    );
    let written = read_project(&out).unwrap();
    let stacks = stacks_from_recipes(&written);
    let z = prusa_slice(&ps, &out, &["--first-layer-height", "0.2"]);
    let worst = assert_same_layers(&z, &stacks);
    eprintln!(
        "multi-object: {} G-code layers, worst |dz| {worst:.2e} mm",
        z.len()
    );
}

// ---------- Orca/Bambu ----------

#[test]
fn orca_and_bambu_projects_round_trip_byte_identical() {
    let dir = tempdir();
    let mut done = 0;
    for name in [
        "orca_handy_3DBenchy.3mf",
        "orca_handy_OrcaCube_v2.3mf",
        "orca_handy_Voron_Design_Cube_v7.3mf",
        "orca_calib_pa_pattern.3mf",
    ] {
        let Some(input) = testdata(&format!("3mf/{name}")) else {
            continue;
        };
        let before = std::fs::read(&input).unwrap();
        let out = dir.path().join(name);
        let o = run(&["apply", p(&input), "-o", p(&out)]);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        assert_eq!(std::fs::read(&input).unwrap(), before, "input untouched");
        let added = assert_raw_copies(&input, &out, &[ORCA_PROFILE]);
        assert_eq!(added, [ORCA_PROFILE, VARILAYER_META], "{name}");
        // The profile as Orca's loader reads it: one line per object, object_id
        // the 1-based build-order index, an even count of more than 4 values,
        // the last z at the object's height (the 1e-3 check).
        let project = read_project(&out).unwrap();
        let text = entry_text(&out, ORCA_PROFILE).unwrap();
        assert!(text.ends_with('\n') && !text.contains("\r"));
        let lines = parse_profile_text(&text).unwrap();
        assert_eq!(lines.len(), project.objects.len());
        for (l, obj) in lines.iter().zip(&project.objects) {
            assert_eq!(l.object_id, obj.index);
            let last = l.points.last().unwrap();
            assert!(
                (last.0 - obj.height).abs() < 1e-3,
                "{name}: {} vs {}",
                last.0,
                obj.height
            );
            assert_eq!(l.points[0].0, 0.0);
            assert!(obj.profile.is_some(), "read back");
        }
        // Every number is printf %f: exactly 6 decimals.
        let body = text.lines().next().unwrap().split('|').nth(1).unwrap();
        assert!(body
            .split(';')
            .all(|v| v.split('.').nth(1).is_some_and(|d| d.len() == 6)));
        done += 1;
    }
    eprintln!("{done} Orca/Bambu projects round-tripped");
}

#[test]
fn orca_numbering_follows_build_order() {
    let Some(input) = testdata("3mf/orca_handy_OrcaCube_v2.3mf") else {
        return;
    };
    let project = read_project(&input).unwrap();
    let names: Vec<&str> = project.objects.iter().map(|o| o.name.as_str()).collect();
    assert_eq!(names, ["OrcaCube", "OrcaPlug"]);
    assert_eq!(project.objects[0].resource_id, 2);
    assert_eq!(
        project.default_target(),
        varilayer::threemf::SlicerTarget::Orca
    );
    let dir = tempdir();
    let out = dir.path().join("plug.3mf");
    let o = run(&[
        "apply",
        p(&input),
        "-o",
        p(&out),
        "--object",
        "OrcaPlug",
        "--slicer",
        "both",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for entry in [ORCA_PROFILE, PRUSA_PROFILE] {
        let lines = parse_profile_text(&entry_text(&out, entry).unwrap()).unwrap();
        assert_eq!(lines.len(), 1);
        assert_eq!(lines[0].object_id, 2, "{entry}");
    }
}

// ---------- behaviour ----------

#[test]
fn in_place_apply_replaces_the_profile_and_keeps_other_objects_lines() {
    let dir = tempdir();
    let path = dir.path().join("two.3mf");
    let objects = object_xml(1, "a", &shapes::cuboid(10.0, 10.0, 6.0))
        + &object_xml(2, "b", &shapes::cuboid(10.0, 10.0, 4.0));
    let items = "  <item objectid=\"1\"/>\n  <item objectid=\"2\"/>\n";
    make_project(&path, &model_xml(&objects, items), &[]);
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
    let o = run(&["apply", p(&path), "--uniform", "0.2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600, "in-place rewrite keeps the permissions");
    let o = run(&["apply", p(&path), "--object", "2", "--uniform", "0.1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let lines = parse_profile_text(&entry_text(&path, PRUSA_PROFILE).unwrap()).unwrap();
    assert_eq!(lines.len(), 2);
    assert!(
        (lines[0].points.last().unwrap().1 - 0.2).abs() < 1e-9,
        "{:?}",
        lines[0].points
    );
    assert!(
        (lines[1].points.last().unwrap().1 - 0.1).abs() < 1e-9,
        "{:?}",
        lines[1].points
    );
    let project = read_project(&path).unwrap();
    assert_eq!(
        project.objects[1].recipe.as_ref().unwrap().uniform,
        Some(0.1)
    );
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    let o = run(&["apply", p(&path), "--object", "zebra"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("no object \"zebra\""), "{}", stderr(&o));
}

#[test]
fn warns_where_the_slicer_would_ignore_the_profile() {
    let dir = tempdir();
    let path = dir.path().join("vlh_off.3mf");
    let config = b"; generated by PrusaSlicer 2.5.0\n\n; first_layer_height = 0.3\n; layer_height = 0.2\n; min_layer_height = 0.07\n; max_layer_height = 0.25\n; nozzle_diameter = 0.4\n; variable_layer_height = 0\n";
    let stale = b"object_id=1|0.000000;0.200000;5.000000;0.200000;8.000000;0.200000\n";
    let m = model_xml(
        &object_xml(1, "cube", &shapes::cuboid(10.0, 10.0, 10.0)),
        "  <item objectid=\"1\"/>\n",
    );
    make_project(
        &path,
        &m,
        &[
            ("Metadata/Slic3r_PE.config", config),
            (PRUSA_PROFILE, stale),
        ],
    );
    let show = run(&["show", p(&path)]);
    assert!(show.status.success());
    assert!(
        stdout(&show).contains("ends away from the object top"),
        "{}",
        stdout(&show)
    );
    let o = run(&[
        "apply",
        p(&path),
        "--first-layer",
        "0.2",
        "--max-height",
        "0.3",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let e = stderr(&o);
    for needle in [
        "variable_layer_height = 0",
        "first_layer_height is 0.3",
        "outside the printer's",
        "#1808",
    ] {
        assert!(e.contains(needle), "missing {needle:?} in:\n{e}");
    }
}

#[test]
fn show_lists_objects_settings_and_profiles() {
    let dir = tempdir();
    let stl = dir.path().join("tower.stl");
    std::fs::write(
        &stl,
        write_binary_stl(&shapes::fig6_tower(6.0, 3.0, 24), "t"),
    )
    .unwrap();
    let out = dir.path().join("tower.3mf");
    let o = run(&[
        "apply",
        p(&stl),
        "-o",
        p(&out),
        "--min-height",
        "0.08",
        "--max-height",
        "0.28",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let show = run(&["show", p(&out)]);
    assert!(show.status.success(), "{}", stderr(&show));
    let text = stdout(&show)
        .replace(p(&out), "OUT.3mf")
        .replace(env!("CARGO_PKG_VERSION"), "VERSION");
    snap!("threemf_show_tower", text);
    let js = run(&["show", "--format", "json", p(&out)]);
    assert_eq!(js.stdout, run(&["show", "--json", p(&out)]).stdout);
    let v: serde_json::Value =
        serde_json::from_slice(&js.stdout).expect("show --format json prints JSON");
    assert_eq!(v["objects"][0]["index"], 1);
    let prof = v["objects"][0]["profile"].as_array().unwrap();
    assert_eq!(
        prof.last().unwrap()[0].as_f64().unwrap(),
        v["objects"][0]["height"].as_f64().unwrap()
    );
}

#[test]
fn layers_reads_a_single_object_3mf() {
    let dir = tempdir();
    let path = dir.path().join("cube.3mf");
    cube_project(&path);
    let mesh = varilayer::threemf::load_model(&path).unwrap();
    assert!((mesh.height() - 10.0).abs() < 1e-9);
    let Some(chess) = testdata("3mf/prusaslicer_xs_chess.3mf") else {
        return;
    };
    let e = varilayer::threemf::load_model(&chess)
        .unwrap_err()
        .to_string();
    assert!(e.contains("16 objects"), "{e}");
}

// ---------- bad input ----------

fn expect_error(args: &[&str], input: &Path, needles: &[&str]) {
    let before = std::fs::read(input).ok();
    let o = run(args);
    let e = stderr(&o);
    assert!(!o.status.success(), "{args:?} succeeded");
    let errors: Vec<&str> = e
        .lines()
        .filter(|l| !l.starts_with("varilayer: warning:") && !l.starts_with("varilayer: note:"))
        .collect();
    assert_eq!(errors.len(), 1, "one error line: {e}");
    for n in needles {
        assert!(e.contains(n), "{args:?}: missing {n:?} in {e}");
    }
    assert!(!e.contains("panicked"), "{e}");
    assert_eq!(std::fs::read(input).ok(), before, "input changed");
}

#[test]
fn bad_input_gives_one_line_errors_and_leaves_the_input() {
    let dir = tempdir();
    let d = |n: &str| dir.path().join(n);
    let cube = shapes::cuboid(10.0, 10.0, 10.0);
    let good_obj = object_xml(1, "cube", &cube);
    let item1 = "  <item objectid=\"1\"/>\n";

    std::fs::write(d("notzip.3mf"), b"solid x\nendsolid x\n").unwrap();
    // Not a zip (named .3mf but text: read as a mesh, which then fails).
    let o = run(&["show", p(&d("notzip.3mf"))]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("zip"), "{}", stderr(&o));
    expect_error(
        &["apply", p(&d("notzip.3mf"))],
        &d("notzip.3mf"),
        &["notzip.3mf", "zip signature"],
    );

    make_zip(&d("nomodel.3mf"), &[("hello.txt", b"hi")]);
    expect_error(
        &["apply", p(&d("nomodel.3mf"))],
        &d("nomodel.3mf"),
        &["no 3D model"],
    );

    make_project(
        &d("malformed.3mf"),
        &model_xml(&good_obj, item1).replace("</vertices>", "</vertixes>"),
        &[],
    );
    expect_error(
        &["apply", p(&d("malformed.3mf"))],
        &d("malformed.3mf"),
        &["3D/3dmodel.model", "line "],
    );

    let full = model_xml(&good_obj, item1);
    make_project(&d("truncated.3mf"), &full[..full.len() * 2 / 3], &[]);
    expect_error(
        &["apply", p(&d("truncated.3mf"))],
        &d("truncated.3mf"),
        &["3D/3dmodel.model", "truncated"],
    );

    let missing = good_obj.clone()
        + "  <object id=\"2\"><components><component p:path=\"/3D/Objects/gone.model\" objectid=\"1\"/></components></object>\n";
    make_project(
        &d("missing.3mf"),
        &model_xml(&missing, "  <item objectid=\"2\"/>\n"),
        &[],
    );
    expect_error(
        &["apply", p(&d("missing.3mf"))],
        &d("missing.3mf"),
        &["gone.model", "line "],
    );

    let cycle = good_obj.clone()
        + "  <object id=\"2\"><components><component objectid=\"3\"/></components></object>\n  <object id=\"3\"><components><component objectid=\"2\"/></components></object>\n";
    make_project(
        &d("cycle.3mf"),
        &model_xml(&cycle, "  <item objectid=\"2\"/>\n"),
        &[],
    );
    expect_error(
        &["apply", p(&d("cycle.3mf"))],
        &d("cycle.3mf"),
        &["cycle", "line "],
    );

    let selfref = good_obj.clone()
        + "  <object id=\"2\"><components><component objectid=\"2\"/></components></object>\n";
    make_project(
        &d("self.3mf"),
        &model_xml(&selfref, "  <item objectid=\"2\"/>\n"),
        &[],
    );
    expect_error(&["apply", p(&d("self.3mf"))], &d("self.3mf"), &["itself"]);

    let dangling = good_obj.clone()
        + "  <object id=\"2\"><components><component objectid=\"9\"/></components></object>\n";
    make_project(
        &d("dangling.3mf"),
        &model_xml(&dangling, "  <item objectid=\"2\"/>\n"),
        &[],
    );
    expect_error(
        &["apply", p(&d("dangling.3mf"))],
        &d("dangling.3mf"),
        &["object id 9"],
    );

    let bad_index = model_xml(&good_obj, item1).replacen("v3=\"2\"", "v3=\"999\"", 1);
    make_project(&d("index.3mf"), &bad_index, &[]);
    expect_error(
        &["apply", p(&d("index.3mf"))],
        &d("index.3mf"),
        &["vertex index 999", "line "],
    );

    let dup = good_obj.clone() + &object_xml(1, "again", &cube);
    make_project(&d("dup.3mf"), &model_xml(&dup, item1), &[]);
    expect_error(
        &["apply", p(&d("dup.3mf"))],
        &d("dup.3mf"),
        &["duplicate object id 1"],
    );

    for (file, name) in [("dotdot.3mf", "../evil.txt"), ("abs.3mf", "/etc/evil.txt")] {
        let m = model_xml(&good_obj, item1);
        make_project(&d(file), &m, &[(name, b"x")]);
        expect_error(&["apply", p(&d(file))], &d(file), &[name, "unsafe"]);
    }

    // A zip bomb: the directory claims 4 GiB for the model.
    let bomb = d("bomb.3mf");
    make_project(&bomb, &model_xml(&good_obj, item1), &[]);
    let mut bytes = std::fs::read(&bomb).unwrap();
    let name = b"3D/3dmodel.model";
    let cd = (0..bytes.len() - 46)
        .find(|&i| bytes[i..i + 4] == [0x50, 0x4b, 0x01, 0x02] && bytes[i + 46..].starts_with(name))
        .expect("central directory entry");
    bytes[cd + 24..cd + 28].copy_from_slice(&0xFFFF_FFF0u32.to_le_bytes());
    std::fs::write(&bomb, &bytes).unwrap();
    expect_error(
        &["apply", p(&bomb)],
        &bomb,
        &["3D/3dmodel.model", "zip bomb"],
    );

    // An unwritable destination: an error, and no damage anywhere.
    let good = d("good.3mf");
    cube_project(&good);
    let nowhere = d("no/such/dir/out.3mf");
    expect_error(
        &["apply", p(&good), "-o", p(&nowhere)],
        &good,
        &["cannot write", "unchanged"],
    );

    let bad_profile = b"object_id=1|0.0;0.2;oops;0.2;10.0;0.2\n";
    make_project(
        &d("badprofile.3mf"),
        &model_xml(&good_obj, item1),
        &[(PRUSA_PROFILE, bad_profile)],
    );
    expect_error(
        &["apply", p(&d("badprofile.3mf"))],
        &d("badprofile.3mf"),
        &[PRUSA_PROFILE, "line 1", "--replace-malformed"],
    );
    let show = run(&["show", p(&d("badprofile.3mf"))]);
    assert!(
        stdout(&show).contains("MALFORMED at line 1"),
        "{}",
        stdout(&show)
    );
    let o = run(&["apply", p(&d("badprofile.3mf")), "--replace-malformed"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(parse_profile_text(&entry_text(&d("badprofile.3mf"), PRUSA_PROFILE).unwrap()).is_ok());
}

#[test]
fn decompression_caps_count_real_bytes() {
    let dir = tempdir();
    let path = dir.path().join("cube.3mf");
    cube_project(&path);
    let small = Limits {
        max_entry_bytes: 1000,
        ..Limits::default()
    };
    match read_project_with(&path, small) {
        Err(ThreeMfError::TooLarge { entry, .. }) => assert_eq!(entry, "3D/3dmodel.model"),
        other => panic!("{other:?}"),
    }
    let total = Limits {
        max_total_bytes: 1200,
        ..Limits::default()
    };
    let e = read_project_with(&path, total).unwrap_err().to_string();
    assert!(e.contains("in total"), "{e}");
    assert!(read_project(&path).is_ok());
}

// ---------- fuzzing the reader ----------

fn small_archive() -> Vec<u8> {
    let dir = tempdir();
    let path = dir.path().join("f.3mf");
    let objects = object_xml(1, "c", &shapes::cuboid(3.0, 3.0, 3.0))
        + "  <object id=\"2\"><components><component objectid=\"1\" transform=\"1 0 0 0 1 0 0 0 1 0 0 1\"/></components></object>\n";
    make_project(
        &path,
        &model_xml(&objects, "  <item objectid=\"2\"/>\n"),
        &[(PRUSA_PROFILE, b"object_id=1|0;0.2;0.2;0.2;3;0.2\n")],
    );
    std::fs::read(path).unwrap()
}

proptest::proptest! {
    // 300 cases by default; PROPTEST_CASES=N for a longer fuzzing run.
    #![proptest_config(proptest::prelude::ProptestConfig {
        cases: std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(300),
        ..Default::default()
    })]

    #[test]
    fn mutated_archives_never_panic(flips in proptest::collection::vec((0usize..4000, 0u8..=255), 1..8), cut in 0usize..4000) {
        let mut bytes = small_archive();
        for (at, v) in flips {
            let n = bytes.len();
            bytes[at % n] = v;
        }
        if cut % 3 == 0 {
            let n = bytes.len();
            bytes.truncate(cut % n);
        }
        let dir = tempdir();
        let path = dir.path().join("m.3mf");
        std::fs::write(&path, &bytes).unwrap();
        let _ = read_project(&path).map(|p| p.objects.len());
    }

    #[test]
    fn mutated_model_xml_never_panics(edits in proptest::collection::vec((0usize..3000, proptest::sample::select(vec!["<", ">", "\"", "/", "&", "-1", "99999", "x", "", "<object id=\"1\">", "</mesh>", "p:path=\"/a\""])), 1..6)) {
        let objects = object_xml(1, "c", &shapes::cuboid(3.0, 3.0, 3.0))
            + "  <object id=\"2\"><components><component objectid=\"1\"/></components></object>\n";
        let mut xml = model_xml(&objects, "  <item objectid=\"2\"/>\n");
        for (at, s) in edits {
            let mut k = at % xml.len();
            while !xml.is_char_boundary(k) { k -= 1; }
            xml.replace_range(k..(k + 1).min(xml.len()), s);
        }
        let dir = tempdir();
        let path = dir.path().join("x.3mf");
        make_project(&path, &xml, &[]);
        if let Ok(p) = read_project(&path) {
            for o in &p.objects {
                proptest::prop_assert!(o.height > 0.0);
            }
        }
    }
}

#[test]
fn stored_recipes_are_honoured_by_later_runs() {
    let dir = tempdir();
    let stl = dir.path().join("tower.stl");
    let mesh = shapes::merge(&[shapes::sphere(8.02, 40, 48), shapes::cone(30.0, 8.0, 48)]);
    std::fs::write(&stl, write_binary_stl(&mesh, "generated")).unwrap();
    let (edit_a, edit_b) = ("quadratic:z=6,r=2,h=0.12", "linear:from=10,to=12,h=0.28");
    // Two runs: the second adds an edit to the project the first wrote.
    let twice = dir.path().join("twice.3mf");
    let first = ["apply", p(&stl), "-o", p(&twice), "--quality", "0.4"];
    let o = run(&[&first[..], &["--z-step", "0.04", "--edit", edit_a]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let o = run(&["apply", p(&twice), "--edit", edit_b]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("starting from the recipe stored"),
        "{}",
        stderr(&o)
    );
    // One run with both edits.
    let once = dir.path().join("once.3mf");
    let both = [
        "--quality",
        "0.4",
        "--z-step",
        "0.04",
        "--edit",
        edit_a,
        "--edit",
        edit_b,
    ];
    let o = run(&[&["apply", p(&stl), "-o", p(&once)][..], &both].concat());
    assert!(o.status.success(), "{}", stderr(&o));

    let recipe = |path: &Path| {
        read_project(path).unwrap().objects[0]
            .recipe
            .clone()
            .expect("apply stores a recipe")
    };
    let r = recipe(&twice);
    assert_eq!(r, recipe(&once));
    assert_eq!(r.edits.len(), 2);
    assert_eq!(r.z_step, Some(0.04));
    assert_eq!(
        r.metric,
        Some(varilayer::Metric::Volumetric { quality: 0.4 })
    );
    assert_eq!(
        entry_text(&twice, PRUSA_PROFILE),
        entry_text(&once, PRUSA_PROFILE)
    );

    // layers and report on the project use its recipe.
    let layers = |path: &Path, extra: &[&str]| {
        let o = run(&[&["layers", p(path), "--format", "csv"][..], extra].concat());
        assert!(o.status.success(), "{}", stderr(&o));
        stdout(&o)
    };
    let from_stl = layers(&stl, &both);
    assert_eq!(layers(&twice, &[]), from_stl);
    assert_ne!(layers(&twice, &["--reset"]), from_stl);
    let rep = crate::util::report_json(&twice, &[] as &[&str]);
    let rep_stl = crate::util::report_json(&stl, &both);
    // The project's mesh sits on the bed (translated, f32 again), so the
    // ratios may differ in the last printed digit.
    for key in ["layers", "violations", "mean_height"] {
        assert_eq!(rep["stack"][key], rep_stl["stack"][key], "{key}");
    }
    for key in ["worst_ratio", "mean_error"] {
        let x = |r: &serde_json::Value| r["stack"][key].as_f64().unwrap();
        assert!((x(&rep) - x(&rep_stl)).abs() < 1e-5, "{key}");
    }

    // Options given override the stored ones; --reset starts over.
    let over = dir.path().join("over.3mf");
    let o = run(&["apply", p(&twice), "-o", p(&over), "--quality", "0.6"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = recipe(&over);
    assert_eq!(r.edits.len(), 2);
    assert_eq!(r.z_step, Some(0.04));
    assert_eq!(
        r.metric,
        Some(varilayer::Metric::Volumetric { quality: 0.6 })
    );
    let reset = dir.path().join("reset.3mf");
    let o = run(&["apply", p(&twice), "-o", p(&reset), "--reset"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = recipe(&reset);
    assert!(r.edits.is_empty() && r.z_step.is_none(), "{r:?}");
    assert_eq!(
        r.metric,
        Some(varilayer::Metric::Volumetric { quality: 0.5 })
    );

    // The slicer makes exactly the layers of the single run.
    let Some(ps) = slicer("prusa-slicer") else {
        return;
    };
    let z_twice = prusa_slice(&ps, &twice, &[]);
    let z_once = prusa_slice(&ps, &once, &[]);
    assert_eq!(z_twice.len(), z_once.len());
    for (a, b) in z_twice.iter().zip(&z_once) {
        assert!((a - b).abs() < 1e-6, "{a} != {b}");
    }
    let stacks = stacks_from_recipes(&read_project(&twice).unwrap());
    let worst = assert_same_layers(&z_twice, &stacks);
    eprintln!(
        "two runs, one edit each: {} layers in PrusaSlicer, worst |dz| {worst:.2e} mm",
        z_twice.len()
    );
}
