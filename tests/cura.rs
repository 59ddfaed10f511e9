//! Integration tests: the Cura post-processing script `plugin/cura/VarilayerRegrade.py`,
//! loaded the way Cura's PostProcessingPlugin loads scripts, deriving from the
//! real `Script` class of Debian's `cura` package (with `python3-uranium`), run
//! on G-code that `CuraEngine` makes in the test.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::util;

/// Loads the script as `PostProcessingPlugin.loadScripts` does (module name
/// `PostProcessingPlugin.PostProcessingPlugin.<Script>`, so `..Script` is Cura's),
/// with the Uranium objects `Script.initialize()` needs, then runs one mode:
/// `info` prints the settings; `run CHUNKS_JSON EXE Z_STEP` executes it.
const HARNESS: &str = r#"
import importlib.util, json, os, sys, warnings
warnings.simplefilter("ignore")
sys.path.insert(0, os.environ["CURA_PLUGINS"])
import PostProcessingPlugin
from PostProcessingPlugin.Script import Script
from UM.Application import Application
from UM.VersionUpgradeManager import VersionUpgradeManager
from UM.Settings.ContainerRegistry import ContainerRegistry
import UM.Settings.InstanceContainer as instance_container

class HeadlessApp(Application):
    # Uranium's Application leaves event dispatch to the GUI subclass.
    def functionEvent(self, event):
        event.call()

app = HeadlessApp("cura", "4.13.0", "7.9.0")
VersionUpgradeManager(app)
registry = ContainerRegistry(app)
instance_container.setContainerRegistry(registry)

path = sys.argv[1]
name = os.path.splitext(os.path.basename(path))[0]
spec = importlib.util.spec_from_file_location("PostProcessingPlugin.PostProcessingPlugin." + name, path)
module = importlib.util.module_from_spec(spec)
spec.loader.exec_module(module)
cls = getattr(module, name)
script = cls()
script.initialize()
mode = sys.argv[2]
if mode == "info":
    data = script.getSettingData()
    print(json.dumps({
        "real_script_base": issubclass(cls, Script) and Script.__module__ == "PostProcessingPlugin.Script",
        "script_file": sys.modules["PostProcessingPlugin.Script"].__file__,
        "key": data["key"], "name": data["name"], "version": data["version"],
        "settings": list(data["settings"]),
        "z_step": script.getSettingValueByKey("z_step"),
    }))
else:
    chunks = json.load(open(sys.argv[3]))
    script._instance.setProperty("varilayer_path", "value", sys.argv[4])
    script._instance.setProperty("z_step", "value", float(sys.argv[5]))
    try:
        out = script.execute(list(chunks))
        print(json.dumps({"ok": True, "chunks": out}))
    except Exception as e:  # Cura logs the exception and keeps the G-code.
        print(json.dumps({"ok": False, "error": str(e), "type": type(e).__name__}))
"#;

struct Cura {
    python: PathBuf,
    plugins: PathBuf,
    fdmprinter: PathBuf,
    engine: PathBuf,
}

/// Cura's Python, plugins and printer definition plus CuraEngine, or None
/// (skip) with a reason; panics when `VARILAYER_REQUIRE_SLICERS=1`.
fn cura() -> Option<Cura> {
    let engine = util::slicer("CuraEngine")?;
    let env_or = |k: &str, d: &str| PathBuf::from(std::env::var_os(k).unwrap_or_else(|| d.into()));
    let c = Cura {
        python: env_or("VARILAYER_CURA_PYTHON", "/usr/bin/python3"),
        plugins: env_or("VARILAYER_CURA_PLUGINS", "/usr/lib/cura/plugins"),
        fdmprinter: env_or(
            "VARILAYER_CURA_FDMPRINTER",
            "/usr/share/cura/resources/definitions/fdmprinter.def.json",
        ),
        engine,
    };
    let script = c.plugins.join("PostProcessingPlugin/Script.py");
    let uranium = Command::new(&c.python)
        .args(["-c", "import UM.Settings.ContainerRegistry, PyQt5"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !script.is_file() || !c.fdmprinter.is_file() || !uranium {
        let why = format!(
            "Cura's PostProcessingPlugin ({}), fdmprinter.def.json ({}) or Uranium for {} is missing (apt-get install cura python3-uranium)",
            script.display(),
            c.fdmprinter.display(),
            c.python.display()
        );
        if std::env::var("VARILAYER_REQUIRE_SLICERS").as_deref() == Ok("1") {
            panic!("{why}");
        }
        eprintln!("skipping: {why}");
        return None;
    }
    Some(c)
}

fn plugin() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("plugin/cura/VarilayerRegrade.py")
}

fn harness(c: &Cura, dir: &Path, args: &[&str]) -> serde_json::Value {
    let h = dir.join("harness.py");
    std::fs::write(&h, HARNESS).unwrap();
    let out = Command::new(&c.python)
        .arg(&h)
        .arg(plugin())
        .args(args)
        .env("CURA_PLUGINS", &c.plugins)
        .env("QT_QPA_PLATFORM", "offscreen")
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "harness failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    serde_json::from_str(stdout.lines().last().unwrap_or(""))
        .unwrap_or_else(|e| panic!("{e}: {stdout}"))
}

/// G-code from CuraEngine with the shared adaptive-layer recipe, for a sphere.
fn engine_gcode(c: &Cura, dir: &Path) -> String {
    let stl = dir.join("sphere.stl");
    std::fs::write(
        &stl,
        varilayer::mesh::write_binary_stl(
            &varilayer::shapes::sphere(10.0, 24, 48),
            "varilayer cura test",
        ),
    )
    .unwrap();
    let recipe = util::testdata("generated_recipes/curaengine4130_args.txt")
        .map(|p| std::fs::read_to_string(p).unwrap())
        .unwrap_or_else(|| {
            "-s layer_height=0.2 -s layer_height_0=0.2 -s adaptive_layer_height_enabled=true".into()
        });
    let out = dir.join("cura.gcode");
    let run = Command::new(&c.engine)
        .arg("slice")
        .arg("-j")
        .arg(&c.fdmprinter)
        .args(recipe.split_whitespace())
        .arg("-l")
        .arg(&stl)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "CuraEngine failed: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    std::fs::read_to_string(out).unwrap()
}

/// Splits G-code into the list Cura's front end hands scripts: header, start
/// code, one chunk per `;LAYER:` and the end code.
fn cura_chunks(gcode: &str) -> Vec<String> {
    let mut chunks = vec![String::new()];
    let mut in_header = true;
    let mut last_elapsed = 0;
    for line in gcode.split_inclusive('\n') {
        if line.starts_with(";LAYER:") {
            chunks.push(String::new());
        }
        chunks.last_mut().unwrap().push_str(line);
        if in_header && line.starts_with(";Generated with Cura") {
            in_header = false;
            chunks.push(String::new());
        }
        if line.starts_with(";TIME_ELAPSED:") {
            last_elapsed = chunks.len();
        }
    }
    // The end code follows the last layer's ";TIME_ELAPSED:" line.
    let last = chunks.pop().unwrap();
    assert_eq!(last_elapsed, chunks.len() + 1, "the last chunk is a layer");
    let cut = last.rfind(";TIME_ELAPSED:").unwrap();
    let cut = cut + last[cut..].find('\n').unwrap() + 1;
    chunks.push(last[..cut].to_string());
    chunks.push(last[cut..].to_string());
    chunks
}

fn run_script(
    c: &Cura,
    dir: &Path,
    chunks: &[String],
    exe: &str,
    z_step: f64,
) -> serde_json::Value {
    let input = dir.join("chunks.json");
    std::fs::write(&input, serde_json::to_string(chunks).unwrap()).unwrap();
    harness(
        c,
        dir,
        &["run", input.to_str().unwrap(), exe, &z_step.to_string()],
    )
}

fn strings(v: &serde_json::Value) -> Vec<String> {
    v["chunks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap().to_string())
        .collect()
}

#[test]
fn cura_script_loads_on_the_real_script_class() {
    let Some(c) = cura() else { return };
    let dir = util::tempdir();
    let info = harness(&c, dir.path(), &["info"]);
    assert_eq!(info["real_script_base"], true, "{info}");
    assert!(info["script_file"]
        .as_str()
        .unwrap()
        .starts_with(c.plugins.to_str().unwrap()));
    // Cura requires the key to equal the class (and file) name.
    assert_eq!(info["key"], "VarilayerRegrade");
    assert_eq!(info["version"], 2);
    assert_eq!(
        info["settings"],
        serde_json::json!(["z_step", "varilayer_path", "extra_args"])
    );
    assert_eq!(info["z_step"], 0.04);
}

#[test]
fn cura_chunk_boundaries_survive_a_pass_through_tool() {
    // `true` leaves the joined file as it is, so any change is the plugin's.
    let Some(c) = cura() else { return };
    let Some(t) = util::slicer("true") else {
        return;
    };
    let dir = util::tempdir();
    let mut chunks = cura_chunks(&engine_gcode(&c, dir.path()));
    assert!(chunks.len() > 20, "{} chunks", chunks.len());
    chunks
        .last_mut()
        .unwrap()
        .push_str("M117 no newline at the end");
    chunks.insert(3, String::new());
    let r = run_script(&c, dir.path(), &chunks, t.to_str().unwrap(), 0.04);
    assert_eq!(r["ok"], true, "{r}");
    assert_eq!(strings(&r), chunks);
}

#[test]
fn cura_failures_keep_the_gcode_and_say_why() {
    let Some(c) = cura() else { return };
    let dir = util::tempdir();
    let chunks = vec![
        ";FLAVOR:Marlin\n".to_string(),
        ";LAYER:0\nG0 Z0.2\n".to_string(),
    ];
    if let Some(f) = util::slicer("false") {
        let r = run_script(&c, dir.path(), &chunks, f.to_str().unwrap(), 0.04);
        assert_eq!(r["ok"], false);
        assert!(
            r["error"].as_str().unwrap().contains("failed (exit 1)"),
            "{r}"
        );
    }
    let missing = dir.path().join("no-such-varilayer");
    let r = run_script(&c, dir.path(), &chunks, missing.to_str().unwrap(), 0.04);
    assert_eq!(r["ok"], false);
    let e = r["error"].as_str().unwrap();
    assert!(
        e.contains("not found") && e.contains("no-such-varilayer"),
        "{e}"
    );
}

/// Whether this build has `varilayer regrade` yet (it comes with the G-code area).
fn has_regrade() -> bool {
    let ok = util::bin()
        .args(["regrade", "--help"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        eprintln!("skipping: this varilayer build has no `regrade` subcommand yet, so the Cura script cannot regrade");
    }
    ok
}

#[test]
fn cura_regrade_keeps_layer_chunks_and_puts_layers_on_the_lattice() {
    let Some(c) = cura() else { return };
    if !has_regrade() {
        return;
    }
    let dir = util::tempdir();
    let gcode = engine_gcode(&c, dir.path());
    let chunks = cura_chunks(&gcode);
    let z_step = 0.04;
    let exe = env!("CARGO_BIN_EXE_varilayer");
    let r = run_script(&c, dir.path(), &chunks, exe, z_step);
    assert_eq!(r["ok"], true, "{r}");
    let out = strings(&r);
    assert_eq!(out.len(), chunks.len());
    // Chunks that start with a marker comment (";LAYER:n", ";FLAVOR:") still
    // do; G-code lines may legitimately change (absolute E is rescaled).
    for (a, b) in chunks.iter().zip(&out) {
        let first = a.lines().next().unwrap_or("");
        if first.starts_with(';') {
            assert_eq!(Some(first), b.lines().next(), "chunks start where they did");
        }
    }
    // Same result as running the hook command on the whole file.
    let direct = dir.path().join("direct.gcode");
    std::fs::write(&direct, &gcode).unwrap();
    let run = util::bin()
        .args(["regrade", "--z-step", "0.04"])
        .arg(&direct)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert_eq!(out.concat(), std::fs::read_to_string(&direct).unwrap());
    // Each layer's first Z is on the lattice.
    let mut layers = 0;
    for chunk in out.iter().filter(|c| c.starts_with(";LAYER:")) {
        let z = chunk
            .lines()
            .filter(|l| l.starts_with("G0") || l.starts_with("G1"))
            .find_map(|l| {
                l.split_whitespace()
                    .find_map(|w| w.strip_prefix('Z')?.parse::<f64>().ok())
            });
        if let Some(z) = z {
            let k = (z / z_step).round();
            assert!(
                (z - k * z_step).abs() < 1e-6,
                "layer Z {z} is not a multiple of {z_step}"
            );
            layers += 1;
        }
    }
    assert!(layers > 20, "{layers} layers checked");
}
