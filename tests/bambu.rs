//! End-to-end tests with BambuStudio's own slicing engine (its `libslic3r`
//! through nommo-slicer, `../shared/tools/bambu-engine`): projects made by the
//! engine's client from the shared meshes, profiles written by `varilayer
//! apply`, layers and G-code made by the engine in a child process (it can
//! crash on bad projects). Multi-object and multi-plate projects are built
//! here by combining the client's one-object projects.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::Instant;

use crate::util::{bambu_engine, bin, testdata};
use varilayer::threemf::{
    format_profile_text, parse_profile_text, slicer_layers, ObjectProfile, ProfileLine,
    SlicerModel, SlicerTarget, ThreeMfError, ORCA_PROFILE,
};
use varilayer::{read_project, write_project};

/// The meshes of the layer matrix: round, tiny, flat, conical, overhanging, boxy.
const MESHES: [&str; 6] = [
    "prusaslicer_shape_sphere",
    "prusaslicer_shape_M3_hex_nut",
    "prusaslicer_shape_torus",
    "prusaslicer_shape_cone",
    "calibshapes_Overhang",
    "curaengine_testModel",
];

/// The stacks of the layer matrix.
const STACKS: [&str; 5] = [
    "adaptive",
    "smoothed+keep-bound",
    "graded-0.04",
    "edited",
    "budget",
];

/// Largest allowed difference between the engine's and varilayer's layer tops.
const TOL: f64 = 1e-4;

fn stack_args(stack: &str, height: f64) -> Vec<String> {
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    match stack {
        "adaptive" => s(&["-Q", "0.5"]),
        "smoothed+keep-bound" => s(&["-Q", "0.5", "--smooth", "4", "--keep-bound"]),
        "graded-0.04" => s(&["-Q", "0.5", "--z-step", "0.04"]),
        "edited" => vec![
            "-Q".into(),
            "0.5".into(),
            "--edit".into(),
            format!(
                "quadratic:z={:.3},r={:.3},h=0.1",
                0.7 * height,
                0.15 * height
            ),
            "--edit".into(),
            format!(
                "linear:from={:.3},to={:.3},h=0.24",
                0.2 * height,
                0.4 * height
            ),
        ],
        "budget" => s(&["--budget", "0.8", "--layer-height", "0.2"]),
        other => panic!("unknown stack {other}"),
    }
}

// ---------------------------------------------------------------------------
// The engine and varilayer as child processes.

fn tail(bytes: &[u8]) -> String {
    let t = String::from_utf8_lossy(bytes);
    let lines: Vec<&str> = t.lines().collect();
    lines[lines.len().saturating_sub(15)..].join("\n")
}

fn run(cmd: &mut Command) -> Output {
    let o = cmd.output().unwrap_or_else(|e| panic!("{cmd:?}: {e}"));
    assert!(
        o.status.success(),
        "{cmd:?} failed ({}):\n{}\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        tail(&o.stderr)
    );
    o
}

/// The engine's command. Its temporary files (a `nommo_3mf_*` folder per
/// project it loads, which it never removes) go to this process's own
/// folder, not the system's.
fn engine(script: &Path) -> Command {
    let mut c = Command::new("/usr/bin/python3");
    c.arg(script).env("TMPDIR", process_dir("bambu-engine-tmp"));
    c
}

/// A folder of this test process's own under the target's temporary
/// folder, made empty on first use; the folders of processes that have
/// ended are removed then. Per process, because test runners that run each
/// test in a process of its own (cargo-nextest) run several at once.
fn process_dir(kind: &str) -> PathBuf {
    static MADE: Mutex<Vec<String>> = Mutex::new(Vec::new());
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join(kind);
    let dir = root.join(std::process::id().to_string());
    let mut made = MADE.lock().unwrap();
    if !made.iter().any(|k| k == kind) {
        if let Ok(entries) = std::fs::read_dir(&root) {
            for e in entries.flatten() {
                let pid = e.file_name().to_string_lossy().into_owned();
                let alive = Path::new("/proc").join(&pid).exists();
                if !alive || pid == std::process::id().to_string() {
                    let _ = std::fs::remove_dir_all(e.path());
                }
            }
        }
        std::fs::create_dir_all(&dir).unwrap();
        made.push(kind.to_string());
    }
    dir
}

/// What the engine sliced: each object's name and layer tops, and the
/// G-code's time line when G-code was asked for.
struct Sliced {
    objects: Vec<(String, Vec<f64>)>,
    time: Option<String>,
}

impl Sliced {
    fn tops(&self, name: &str) -> &[f64] {
        &self
            .objects
            .iter()
            .find(|o| o.0 == name)
            .unwrap_or_else(|| panic!("the engine sliced no object {name:?}"))
            .1
    }
}

/// Slices plate 1 of a project; paths must be absolute (the engine resolves
/// the G-code's folder itself).
fn slice(script: &Path, project: &Path, gcode: Option<&Path>) -> Sliced {
    let mut c = engine(script);
    c.arg(project);
    if let Some(g) = gcode {
        c.arg("--gcode").arg(g);
    }
    let o = run(&mut c);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout)
        .unwrap_or_else(|e| panic!("{}: the client printed no JSON: {e}", project.display()));
    let objects = v["objects"]
        .as_array()
        .expect("objects")
        .iter()
        .map(|o| {
            let tops = o["layers"]
                .as_array()
                .expect("layers")
                .iter()
                .map(|l| l["print_z"].as_f64().expect("print_z"))
                .collect();
            (o["name"].as_str().expect("name").to_string(), tops)
        })
        .collect();
    let time = gcode.map(|g| {
        std::fs::read_to_string(g)
            .expect("the engine wrote G-code")
            .lines()
            .find(|l| l.contains("; model printing time"))
            .unwrap_or("no time line")
            .trim_start_matches("; ")
            .to_string()
    });
    Sliced { objects, time }
}

fn from_mesh(script: &Path, mesh: &Path, out: &Path) {
    run(engine(script).arg("--from-mesh").arg(mesh).arg(out));
}

/// `varilayer apply PROJECT --slicer orca ARGS…`; returns stderr.
fn apply(project: &Path, args: &[String]) -> String {
    let o = run(bin()
        .arg("apply")
        .arg(project)
        .args(["--slicer", "orca"])
        .args(args));
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// varilayer's tops for a one-object project: `varilayer layers` with the
/// project's own limits and first layer (the ones `apply` takes from it).
fn varilayer_tops(project: &Path, args: &[String]) -> Vec<f64> {
    let l = read_project(project)
        .unwrap()
        .slicer_limits()
        .expect("the client's projects carry settings");
    // --reset: a project `apply` wrote carries the recipe, which `layers`
    // would start from and add these options to again.
    let o = run(bin()
        .arg("layers")
        .arg(project)
        .arg("--reset")
        .args(args)
        .args(["--min-height", &l.min.to_string()])
        .args(["--max-height", &l.max.to_string()])
        .args(["--first-layer", &l.first_layer.to_string()])
        .args(["--format", "json"]));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("layers prints JSON");
    v["layers"]
        .as_array()
        .expect("layers")
        .iter()
        .map(|l| l["top"].as_f64().expect("top"))
        .collect()
}

/// The largest |Δ| between two layer lists, or why they differ.
fn worst(engine: &[f64], ours: &[f64]) -> Result<f64, String> {
    if engine.len() != ours.len() {
        return Err(format!(
            "engine {} layers, varilayer {}",
            engine.len(),
            ours.len()
        ));
    }
    let w = engine
        .iter()
        .zip(ours)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    if w > TOL {
        return Err(format!("tops differ by up to {w:.6} mm"));
    }
    Ok(w)
}

/// Uniform layers of the project's 0.2 mm default (the last may differ):
/// what the engine prints when it drops a profile.
fn is_uniform(tops: &[f64], h: f64) -> bool {
    let mut prev = 0.0;
    tops.iter().enumerate().all(|(i, &t)| {
        let ok = i + 1 == tops.len() || (t - prev - h).abs() < 1e-6;
        prev = t;
        ok
    })
}

/// Runs `f` over `items` on two threads (two engine processes at a time on
/// the 2-core CI box), results in input order.
fn two_at_a_time<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let next = AtomicUsize::new(0);
    let out: Mutex<Vec<Option<R>>> = Mutex::new((0..items.len()).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..2 {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::SeqCst);
                let Some(item) = items.get(i) else { break };
                let r = f(item);
                out.lock().unwrap()[i] = Some(r);
            });
        }
    });
    out.into_inner()
        .unwrap()
        .into_iter()
        .map(|r| r.expect("every item ran"))
        .collect()
}

/// The engine's one-object project of each matrix mesh, made once per test
/// run; `None` (skipped with a reason) without the engine or the meshes.
fn projects() -> Option<(PathBuf, &'static [PathBuf])> {
    let script = bambu_engine()?;
    let meshes: Vec<PathBuf> = MESHES
        .iter()
        .map(|m| testdata(&format!("stl/{m}.stl")))
        .collect::<Option<_>>()?;
    static MADE: OnceLock<Vec<PathBuf>> = OnceLock::new();
    let made = MADE.get_or_init(|| {
        let dir = process_dir("bambu-projects");
        let outs: Vec<PathBuf> = MESHES
            .iter()
            .map(|m| dir.join(format!("{m}.3mf")))
            .collect();
        let pairs: Vec<(&PathBuf, &PathBuf)> = meshes.iter().zip(&outs).collect();
        two_at_a_time(&pairs, |(mesh, out)| {
            from_mesh(&script, mesh, out);
            std::fs::copy(out, full_settings(out)).unwrap();
            lean(out);
        });
        outs
    });
    Some((script, made))
}

/// The client's project with its full settings, beside the lean one.
fn full_settings(project: &Path) -> PathBuf {
    project.with_extension("full.3mf")
}

/// What [`lean`] sets in a project's settings.
const LEAN: [(&str, &str); 4] = [
    ("wall_loops", "1"),
    ("sparse_infill_density", "0%"),
    ("top_shell_layers", "0"),
    ("bottom_shell_layers", "0"),
];

/// Settings that make the engine's slices cheap without moving a layer
/// ([`LEAN`]): the layers come from the height profile and the object
/// alone, and walls, infill and shells were most of each slice (the cone's
/// 125 layers the same either way, 0.29 s a slice instead of 1.24 s).
/// `engine_slices_varilayer_layers_for_every_mesh_and_stack` checks a mesh
/// both ways.
fn lean(project: &Path) {
    let mut entries = zip_entries(project);
    for (name, data) in &mut entries {
        if name == "Metadata/project_settings.config" {
            let mut v: serde_json::Value = serde_json::from_slice(data).unwrap();
            for (key, value) in LEAN {
                v[key] = value.into();
            }
            *data = serde_json::to_vec_pretty(&v).unwrap();
        }
    }
    write_zip(project, &entries);
}

fn copy_to(src: &Path, dir: &Path, name: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::copy(src, &p).unwrap();
    p
}

fn object_name(mesh: &str) -> String {
    format!("{mesh}.stl")
}

// ---------------------------------------------------------------------------
// Combining the client's projects (BambuStudio's package layout: a root model
// of component objects, one sub-model per object, model_settings.config with
// the objects, their parts and the plates).

fn zip_text(path: &Path, name: &str) -> Option<String> {
    let mut z = zip::ZipArchive::new(std::fs::File::open(path).unwrap()).unwrap();
    let mut e = z.by_name(name).ok()?;
    let mut s = String::new();
    e.read_to_string(&mut s).unwrap();
    Some(s)
}

fn zip_entries(path: &Path) -> Vec<(String, Vec<u8>)> {
    let mut z = zip::ZipArchive::new(std::fs::File::open(path).unwrap()).unwrap();
    (0..z.len())
        .map(|i| {
            let mut e = z.by_index(i).unwrap();
            let mut b = Vec::new();
            e.read_to_end(&mut b).unwrap();
            (e.name().unwrap().to_string(), b)
        })
        .collect()
}

fn write_zip(out: &Path, entries: &[(String, Vec<u8>)]) {
    let mut w = zip::ZipWriter::new(std::fs::File::create(out).unwrap());
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated);
    for (name, bytes) in entries {
        w.start_file(name.as_str(), opts).unwrap();
        w.write_all(bytes).unwrap();
    }
    w.finish().unwrap();
}

/// A copy of `src` with entries replaced or added.
fn rezip(src: &Path, out: &Path, replace: &[(&str, String)]) {
    let mut entries: Vec<(String, Vec<u8>)> = zip_entries(src)
        .into_iter()
        .filter(|(n, _)| replace.iter().all(|(r, _)| r != n))
        .collect();
    entries.extend(
        replace
            .iter()
            .map(|(n, t)| (n.to_string(), t.as_bytes().to_vec())),
    );
    write_zip(out, &entries);
}

/// The first `start…end` span of `s` (both included).
fn span<'a>(s: &'a str, start: &str, end: &str) -> &'a str {
    let i = s
        .find(start)
        .unwrap_or_else(|| panic!("no {start:?} in the client's project"));
    let j = s[i..].find(end).expect("closed") + i + end.len();
    &s[i..j]
}

/// Distinct UUIDs per piece: the client writes `0000…`/`0001…` prefixes.
fn uuids(s: &str, k: usize) -> String {
    s.replace("p:UUID=\"00", &format!("p:UUID=\"{k:02x}"))
}

/// One object of a combined project: the client's project and its plate.
struct Piece<'a> {
    project: &'a Path,
    plate: usize,
}

/// Writes a project holding the pieces' objects: resources in `pieces` order,
/// build items in `build` order (indices into `pieces`), each plate's objects
/// in a row on its own bed, and `extra` entries added.
fn combine(pieces: &[Piece], build: &[usize], extra: &[(&str, String)], out: &Path) {
    let first = pieces[0].project;
    let root0 = zip_text(first, "3D/3dmodel.model").unwrap();
    let mut objects = String::new();
    let mut items = vec![String::new(); pieces.len()];
    let mut rels = String::new();
    let mut settings_objects = String::new();
    let mut sub_models = Vec::new();
    let mut slots = std::collections::BTreeMap::<usize, usize>::new();
    for (i, piece) in pieces.iter().enumerate() {
        let k = i + 1;
        let (root_id, mesh_id) = (2 * k, 2 * k - 1);
        let root = zip_text(piece.project, "3D/3dmodel.model").unwrap();
        let obj = span(&root, "<object id=\"2\"", "</object>")
            .replace("<object id=\"2\"", &format!("<object id=\"{root_id}\""))
            .replace(
                "p:path=\"/3D/Objects/object_1.model\" objectid=\"1\"",
                &format!("p:path=\"/3D/Objects/object_{k}.model\" objectid=\"{mesh_id}\""),
            );
        objects += &format!("  {}\n", uuids(&obj, k));
        // Each plate's objects in a row; plate n's bed lies 1.2 bed widths
        // to the right of plate n-1's (BambuStudio's plate gap).
        let slot = slots.entry(piece.plate).or_default();
        let (dx, dy) = (
            (piece.plate - 1) as f64 * 256.0 * 1.2 + 45.0 + 60.0 * (*slot % 4) as f64 - 128.0,
            if *slot < 4 { -60.0 } else { 60.0 },
        );
        *slot += 1;
        let item = span(&root, "<item objectid=\"2\"", "/>").replace(
            "<item objectid=\"2\"",
            &format!("<item objectid=\"{root_id}\""),
        );
        let t0 = item.find("transform=\"").unwrap() + 11;
        let t1 = t0 + item[t0..].find('"').unwrap();
        let mut t: Vec<f64> = item[t0..t1]
            .split(' ')
            .map(|x| x.parse().unwrap())
            .collect();
        t[9] += dx;
        t[10] += dy;
        let t: Vec<String> = t.iter().map(|x| x.to_string()).collect();
        items[i] = uuids(&format!("{}{}{}", &item[..t0], t.join(" "), &item[t1..]), k);
        rels += &format!(" <Relationship Target=\"/3D/Objects/object_{k}.model\" Id=\"rel-{k}\" Type=\"http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel\"/>\n");
        let sub = zip_text(piece.project, "3D/Objects/object_1.model").unwrap();
        sub_models.push((
            format!("3D/Objects/object_{k}.model"),
            uuids(
                &sub.replacen("<object id=\"1\"", &format!("<object id=\"{mesh_id}\""), 1),
                k,
            ),
        ));
        let cfg = zip_text(piece.project, "Metadata/model_settings.config").unwrap();
        settings_objects += &format!(
            "  {}\n",
            span(&cfg, "<object id=\"2\">", "</object>")
                .replace("<object id=\"2\">", &format!("<object id=\"{root_id}\">"))
                .replace("<part id=\"1\"", &format!("<part id=\"{mesh_id}\""))
        );
    }
    let mut plates = String::new();
    for &plate in slots.keys() {
        plates += &format!("  <plate>\n    <metadata key=\"plater_id\" value=\"{plate}\"/>\n    <metadata key=\"plater_name\" value=\"\"/>\n    <metadata key=\"locked\" value=\"false\"/>\n");
        for (i, _) in pieces.iter().enumerate().filter(|(_, p)| p.plate == plate) {
            plates += &format!("    <model_instance>\n      <metadata key=\"object_id\" value=\"{}\"/>\n      <metadata key=\"instance_id\" value=\"0\"/>\n      <metadata key=\"identify_id\" value=\"{}\"/>\n    </model_instance>\n", 2 * (i + 1), 100 + i);
        }
        plates += "  </plate>\n";
    }
    let head = &root0[..root0.find("<resources>").unwrap()];
    let build_tag = span(&root0, "<build", ">");
    let build_items: String = build.iter().map(|&i| format!("  {}\n", items[i])).collect();
    let model = format!("{head}<resources>\n{objects} </resources>\n {build_tag}\n{build_items} </build>\n</model>\n");
    let mut entries = vec![
        (
            "[Content_Types].xml".to_string(),
            zip_text(first, "[Content_Types].xml").unwrap(),
        ),
        ("_rels/.rels".into(), zip_text(first, "_rels/.rels").unwrap()),
        ("3D/3dmodel.model".into(), model),
        ("3D/_rels/3dmodel.model.rels".into(), format!("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<Relationships xmlns=\"http://schemas.openxmlformats.org/package/2006/relationships\">\n{rels}</Relationships>")),
    ];
    entries.extend(sub_models);
    entries.push((
        "Metadata/model_settings.config".into(),
        format!("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<config>\n{settings_objects}{plates}  <assemble>\n  </assemble>\n</config>\n"),
    ));
    for name in [
        "Metadata/project_settings.config",
        "Metadata/slice_info.config",
    ] {
        entries.push((name.into(), zip_text(first, name).unwrap()));
    }
    entries.extend(extra.iter().map(|(n, t)| (n.to_string(), t.clone())));
    let entries: Vec<(String, Vec<u8>)> = entries
        .into_iter()
        .map(|(n, t)| (n, t.into_bytes()))
        .collect();
    write_zip(out, &entries);
}

/// The profile lines varilayer (or the test) left in the project.
fn orca_profile(project: &Path) -> Vec<ProfileLine> {
    parse_profile_text(&zip_text(project, ORCA_PROFILE).expect("a profile entry")).unwrap()
}

/// The engine's model of a written profile ([`slicer_layers`]), with the
/// client's printer (first layer 0.2, min 0.08 mm).
fn replay(points: &[(f64, f64)], height: f64) -> Vec<f64> {
    slicer_layers(
        points,
        &SlicerModel {
            first_layer: Some(0.2),
            min_layer_height: 0.08,
            object_height: height,
        },
    )
}

// ---------------------------------------------------------------------------
// The tests.

/// Every matrix mesh × stack: `apply` on the client's project, the engine
/// slices it: its layers are varilayer's, count and every top. (Layers
/// only: G-code made each slice four times as long, and the engine's
/// G-code is checked in `regrade_puts_the_engine_gcode_on_the_lattice`.)
#[test]
fn engine_slices_varilayer_layers_for_every_mesh_and_stack() {
    let Some((script, projects)) = projects() else {
        return;
    };
    let tmp = crate::util::tempdir();
    let started = Instant::now();
    let cases: Vec<(usize, &str)> = (0..MESHES.len())
        .flat_map(|m| STACKS.iter().map(move |s| (m, *s)))
        .collect();
    let rows = two_at_a_time(&cases, |&(m, stack)| {
        let case = format!("{}-{stack}", MESHES[m]);
        let p = copy_to(&projects[m], tmp.path(), &format!("{case}.3mf"));
        let height = read_project(&p).unwrap().objects[0].height;
        let args = stack_args(stack, height);
        apply(&p, &args);
        let ours = varilayer_tops(&p, &args);
        let t = Instant::now();
        let sliced = slice(&script, &p, None);
        let secs = t.elapsed().as_secs_f64();
        let engine = sliced.tops(&object_name(MESHES[m])).to_vec();
        (
            m,
            stack,
            ours.len(),
            engine.len(),
            worst(&engine, &ours),
            secs,
        )
    });
    println!(
        "{:<30} {:<20} {:>6} {:>6} {:>10} {:>6}",
        "mesh", "stack", "ours", "engine", "worst mm", "slice s"
    );
    let mut failures = Vec::new();
    for (m, stack, ours, engine, w, secs) in &rows {
        let shown = match w {
            Ok(w) => format!("{w:.1e}"),
            Err(e) => {
                failures.push(format!("{} {stack}: {e}", MESHES[*m]));
                "FAIL".into()
            }
        };
        println!(
            "{:<30} {:<20} {ours:>6} {engine:>6} {shown:>10} {secs:>6.1}",
            MESHES[*m], stack
        );
    }
    println!(
        "{} cases in {:.1} s",
        rows.len(),
        started.elapsed().as_secs_f64()
    );
    assert!(failures.is_empty(), "{failures:#?}");
    // The lean settings leave the layers where the client's own put them.
    let (lean_p, full_p) = (
        copy_to(&projects[0], tmp.path(), "lean.3mf"),
        copy_to(&full_settings(&projects[0]), tmp.path(), "full.3mf"),
    );
    let name = object_name(MESHES[0]);
    let tops: Vec<Vec<f64>> = [lean_p, full_p]
        .iter()
        .map(|p| {
            apply(p, &stack_args("adaptive", 0.0));
            slice(&script, p, None).tops(&name).to_vec()
        })
        .collect();
    assert!(tops[0].len() > 100 && tops[0] == tops[1], "{tops:?}");
}

/// Three objects whose build order differs from their resource order: the
/// engine numbers them in build order, as varilayer does, and slices each
/// with its own stack.
#[test]
fn multi_object_project_follows_the_engine_numbering() {
    let Some((script, projects)) = projects() else {
        return;
    };
    let tmp = crate::util::tempdir();
    let picks = [0usize, 1, 2]; // sphere, nut, torus
    let pieces: Vec<Piece> = picks
        .iter()
        .map(|&m| Piece {
            project: &projects[m],
            plate: 1,
        })
        .collect();
    let p = tmp.path().join("three.3mf");
    combine(&pieces, &[2, 0, 1], &[], &p);
    let project = read_project(&p).unwrap();
    let names: Vec<&str> = project.objects.iter().map(|o| o.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "prusaslicer_shape_torus.stl",
            "prusaslicer_shape_sphere.stl",
            "prusaslicer_shape_M3_hex_nut.stl"
        ],
        "build order"
    );
    // Object n gets stack n, so a profile on the wrong object shows.
    let mut expected = Vec::new();
    for (index, obj) in project.objects.iter().enumerate() {
        let args = stack_args(STACKS[index], obj.height);
        let mut a = vec!["--object".to_string(), (index + 1).to_string()];
        a.extend(args.iter().cloned());
        apply(&p, &a);
        let m = MESHES
            .iter()
            .position(|m| object_name(m) == obj.name)
            .unwrap();
        expected.push((obj.name.clone(), varilayer_tops(&projects[m], &args)));
    }
    assert_eq!(
        orca_profile(&p)
            .iter()
            .map(|l| l.object_id)
            .collect::<Vec<_>>(),
        [1, 2, 3]
    );
    let sliced = slice(&script, &p, None);
    assert_eq!(sliced.objects.len(), 3);
    for (name, ours) in &expected {
        let w = worst(sliced.tops(name), ours).unwrap_or_else(|e| panic!("{name}: {e}"));
        println!("{name}: {} layers, worst {w:.1e} mm", ours.len());
    }
}

/// Two plates: the engine slices plate 1 only, and an object's profile id
/// stays its index in the whole project, whichever plate it is on.
#[test]
fn multi_plate_project_keeps_global_object_ids() {
    let Some((script, projects)) = projects() else {
        return;
    };
    let tmp = crate::util::tempdir();
    let (sphere, nut, torus) = (&projects[0], &projects[1], &projects[2]);
    for (label, plates) in [
        ("sphere on plate 2", [2, 1, 1]),
        ("sphere on plate 1", [1, 2, 2]),
    ] {
        let pieces = [
            Piece {
                project: sphere,
                plate: plates[0],
            },
            Piece {
                project: nut,
                plate: plates[1],
            },
            Piece {
                project: torus,
                plate: plates[2],
            },
        ];
        let p = tmp.path().join(format!("plates-{}.3mf", plates[0]));
        combine(&pieces, &[0, 1, 2], &[], &p);
        let project = read_project(&p).unwrap();
        assert_eq!(project.objects.len(), 3, "{label}: every plate's objects");
        let mut expected = Vec::new();
        for (k, (obj, m)) in project.objects.iter().zip([0usize, 1, 2]).enumerate() {
            // Different stacks per object: a profile on the wrong object shows.
            let args = stack_args(STACKS[k + 2], obj.height);
            let mut a = vec!["--object".to_string(), (k + 1).to_string()];
            a.extend(args.iter().cloned());
            apply(&p, &a);
            if plates[k] == 1 {
                expected.push((obj.name.clone(), varilayer_tops(&projects[m], &args)));
            }
        }
        let sliced = slice(&script, &p, None);
        assert_eq!(
            sliced.objects.len(),
            expected.len(),
            "{label}: the engine slices plate 1's objects"
        );
        for (name, ours) in &expected {
            let w =
                worst(sliced.tops(name), ours).unwrap_or_else(|e| panic!("{label}: {name}: {e}"));
            println!("{label}: {name}: {} layers, worst {w:.1e} mm", ours.len());
        }
    }
}

/// A project that carries a profile (here uniform 0.12 mm, which the engine
/// follows): `apply` replaces it, and the engine follows the new one.
#[test]
fn apply_replaces_an_existing_profile_and_the_engine_follows() {
    let Some((script, projects)) = projects() else {
        return;
    };
    let tmp = crate::util::tempdir();
    let src = &projects[3]; // cone
    let h = read_project(src).unwrap().objects[0].height;
    let old = vec![(0.0, 0.2), (0.2, 0.2), (0.2, 0.12), (h, 0.12)];
    let p = tmp.path().join("with-profile.3mf");
    rezip(
        src,
        &p,
        &[(
            ORCA_PROFILE,
            format_profile_text(&[ProfileLine {
                object_id: 1,
                points: old.clone(),
            }]),
        )],
    );
    let name = object_name(MESHES[3]);
    let before = slice(&script, &p, None);
    worst(before.tops(&name), &replay(&old, h)).expect("the engine follows the old profile");
    let args = stack_args("adaptive", h);
    apply(&p, &args);
    let lines = orca_profile(&p);
    assert_eq!(lines.len(), 1, "one profile line, the old one replaced");
    assert_ne!(lines[0].points, old);
    let ours = varilayer_tops(&p, &args);
    let after = slice(&script, &p, None);
    let w = worst(after.tops(&name), &ours).unwrap();
    assert_ne!(before.tops(&name).len(), after.tops(&name).len());
    println!(
        "{name}: {} layers before, {} after apply, worst {w:.1e} mm",
        before.tops(&name).len(),
        ours.len()
    );
}

/// `regrade` on the engine's own G-code of adaptive stacks: every
/// `; Z_HEIGHT:` lands on the lattice and the invariant checker of the G-code
/// tests passes. (One object per print: two objects with different stacks,
/// printed by layer, interleave their tops 0.001 mm apart, and regrade
/// refuses a step larger than the thinnest layer.)
#[test]
fn regrade_puts_the_engine_gcode_on_the_lattice() {
    let Some((script, projects)) = projects() else {
        return;
    };
    let tmp = crate::util::tempdir();
    for m in [0, 4] {
        let p = copy_to(&projects[m], tmp.path(), &format!("{}.3mf", MESHES[m]));
        apply(&p, &stack_args("adaptive", 0.0));
        let old = p.with_extension("gcode");
        let sliced = slice(&script, &p, Some(&old));
        let new = p.with_extension("graded.gcode");
        run(bin()
            .arg("regrade")
            .arg(&old)
            .args(["--z-step", "0.04", "-o"])
            .arg(&new));
        let (o, n) = (
            std::fs::read_to_string(&old).unwrap(),
            std::fs::read_to_string(&new).unwrap(),
        );
        let z_heights = |t: &str| -> Vec<f64> {
            t.lines()
                .filter_map(|l| l.strip_prefix("; Z_HEIGHT:"))
                .map(|v| v.trim().parse().unwrap())
                .collect()
        };
        let on = |z: f64| ((z / 0.04) - (z / 0.04).round()).abs() < 1e-6;
        let (zo, zn) = (z_heights(&o), z_heights(&n));
        assert_eq!(zo.len(), zn.len());
        assert!(zo.len() > 100, "{} layers", zo.len());
        assert!(
            zo.iter().any(|&z| !on(z)),
            "the input already on the lattice"
        );
        let off: Vec<f64> = zn.iter().copied().filter(|&z| !on(z)).collect();
        assert!(off.is_empty(), "off the 0.04 mm lattice: {off:?}");
        let c = crate::gcode::check(&o, &n, 0.04, 0.0, false);
        assert!(c.extruding > 1000, "{} extrusions checked", c.extruding);
        println!(
            "{}: {} Z_HEIGHT layers graded, {} extrusion heights, {} extruding moves checked ({})",
            MESHES[m],
            zn.len(),
            c.layers,
            c.extruding,
            sliced.time.unwrap_or_default()
        );
    }
}

/// Each rule of the engine, broken by a hand-written profile on its own
/// object of one project: the engine drops every bad profile (uniform
/// 0.2 mm layers) and follows the good one beside them.
#[test]
fn the_engine_drops_each_kind_of_bad_profile() {
    let Some((script, projects)) = projects() else {
        return;
    };
    let tmp = crate::util::tempdir();
    let pieces: Vec<Piece> = projects
        .iter()
        .map(|p| Piece {
            project: p,
            plate: 1,
        })
        .collect();
    let order: Vec<usize> = (0..pieces.len()).collect();
    let plain = tmp.path().join("plain.3mf");
    combine(&pieces, &order, &[], &plain);
    let heights: Vec<f64> = read_project(&plain)
        .unwrap()
        .objects
        .iter()
        .map(|o| o.height)
        .collect();
    let h = |i: usize| heights[i];
    let cases: Vec<(&str, Vec<(f64, f64)>)> = vec![
        (
            "first height 0.3 mm, not the first-layer height 0.2 mm",
            vec![(0.0, 0.3), (0.3, 0.3), (0.3, 0.15), (h(0), 0.15)],
        ),
        (
            "last z 0.05 mm below the object's top",
            vec![(0.0, 0.2), (0.2, 0.2), (0.2, 0.15), (h(1) - 0.05, 0.15)],
        ),
        (
            "heights 0.06 mm, below min_layer_height 0.08 mm",
            vec![(0.0, 0.2), (0.2, 0.2), (0.2, 0.06), (h(2), 0.06)],
        ),
        (
            "heights 0.3 mm, above max_layer_height 0.28 mm",
            vec![(0.0, 0.2), (0.2, 0.2), (0.2, 0.3), (h(3), 0.3)],
        ),
        ("4 values", vec![(0.0, 0.2), (h(4), 0.28)]),
        (
            "a good profile (control)",
            vec![(0.0, 0.2), (0.2, 0.2), (0.2, 0.12), (h(5), 0.12)],
        ),
    ];
    let lines: Vec<ProfileLine> = cases
        .iter()
        .enumerate()
        .map(|(i, (_, pts))| ProfileLine {
            object_id: i + 1,
            points: pts.clone(),
        })
        .collect();
    let p = tmp.path().join("bad.3mf");
    combine(
        &pieces,
        &order,
        &[(ORCA_PROFILE, format_profile_text(&lines))],
        &p,
    );
    let sliced = slice(&script, &p, None);
    for (i, (what, pts)) in cases.iter().enumerate() {
        let tops = sliced.tops(&object_name(MESHES[i]));
        let honoured = replay(pts, h(i));
        if i + 1 < cases.len() {
            assert!(
                !is_uniform(&honoured, 0.2),
                "{what}: honoured, it would not be uniform"
            );
            assert!(
                is_uniform(tops, 0.2),
                "{what}: the engine followed the profile: {:?}",
                &tops[..tops.len().min(8)]
            );
            println!("{what}: dropped, {} uniform layers", tops.len());
        } else {
            let w = worst(tops, &honoured).expect("the engine follows the good profile");
            println!("{what}: followed, {} layers, worst {w:.1e} mm", tops.len());
        }
    }
}

/// varilayer never writes such a profile: the unfixable rules are refused
/// with a one-line error naming the rule and the object (nothing written),
/// the fixable ones are fixed with a warning, and the engine follows the
/// fixed profiles.
#[test]
fn varilayer_refuses_or_fixes_each_kind_of_bad_profile() {
    let Some((script, projects)) = projects() else {
        return;
    };
    let tmp = crate::util::tempdir();
    // First height: a stack with another first layer is refused, untouched.
    let p = copy_to(&projects[0], tmp.path(), "first.3mf");
    let before = std::fs::read(&p).unwrap();
    let o = bin()
        .args(["apply", "--slicer", "orca", "--first-layer", "0.3"])
        .arg(&p)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    let line = err.lines().last().unwrap();
    assert!(
        line.contains("object 1 (prusaslicer_shape_sphere.stl)")
            && line.contains("first-layer height"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(&p).unwrap(),
        before,
        "the project is untouched"
    );
    // Last z: a profile that stops short of the object's top is refused.
    let h = read_project(&p).unwrap().objects[0].height;
    let out = tmp.path().join("short.3mf");
    let e = write_project(
        &p,
        &out,
        &[ObjectProfile {
            index: 1,
            points: vec![(0.0, 0.2), (0.2, 0.2), (0.2, 0.15), (h - 0.05, 0.15)],
            recipe: None,
        }],
        SlicerTarget::Orca,
    )
    .unwrap_err();
    assert!(
        matches!(e, ThreeMfError::SlicerRule { index: 1, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("ends at z"), "{e}");
    assert!(!out.exists(), "nothing written");

    // Heights outside min/max are clamped (with a warning), and a 4-value
    // profile is padded; the engine then follows each one.
    let pieces = [
        Piece {
            project: &projects[2],
            plate: 1,
        },
        Piece {
            project: &projects[3],
            plate: 1,
        },
        Piece {
            project: &projects[4],
            plate: 1,
        },
    ];
    let p = tmp.path().join("fixed.3mf");
    combine(&pieces, &[0, 1, 2], &[], &p);
    let thin = apply(
        &p,
        &["--object", "1", "--min-height", "0.05", "-Q", "0.05"].map(String::from),
    );
    assert!(thin.contains("clamped"), "{thin}");
    let thick = apply(
        &p,
        &["--object", "2", "--max-height", "0.35", "-Q", "1"].map(String::from),
    );
    assert!(thick.contains("clamped"), "{thick}");
    let h3 = read_project(&p).unwrap().objects[2].height;
    write_project(
        &p,
        &p,
        &[ObjectProfile {
            index: 3,
            points: vec![(0.0, 0.2), (h3, 0.28)],
            recipe: None,
        }],
        SlicerTarget::Orca,
    )
    .unwrap();
    let project = read_project(&p).unwrap();
    let lines = orca_profile(&p);
    assert_eq!(lines[2].points.len(), 3, "padded to 6 values");
    let sliced = slice(&script, &p, None);
    for (line, obj) in lines.iter().zip(&project.objects) {
        assert!(
            line.points.iter().all(|p| (0.08..=0.28).contains(&p.1)),
            "{}: {:?}",
            obj.name,
            line.points
        );
        let tops = sliced.tops(&obj.name);
        assert!(
            !is_uniform(tops, 0.2),
            "{}: the engine dropped it",
            obj.name
        );
        let w = worst(tops, &replay(&line.points, obj.height))
            .unwrap_or_else(|e| panic!("{}: {e}", obj.name));
        println!(
            "{}: fixed profile followed, {} layers, worst {w:.1e} mm",
            obj.name,
            tops.len()
        );
    }
}
