//! Integration tests: the interactive layer editor (`varilayer edit`) in a
//! real browser. Debian's chromium is driven through chromedriver with the
//! W3C WebDriver protocol (a tiny HTTP client below); every gesture is real
//! input from the Actions API (pointer down/move/up on the plot, the right
//! button for the linear edit, keys on the Q slider), and the page's state is
//! read back from the DOM only. What the page saves must be what `apply`
//! writes, what `layers` and `report` describe, and what PrusaSlicer slices.
//! The security tests talk plain HTTP to the server.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use serde_json::{json, Value};
use varilayer::curve::Edit;
use varilayer::mesh::write_binary_stl;
use varilayer::{read_project, shapes, Metric, Recipe};

use crate::threemf::{assert_raw_copies, assert_same_layers, prusa_slice};
use crate::util::{bin, report_json, slicer, tempdir, testdata};
use crate::webdriver::{self, Browser, Reply};

/// One request to the editor's server (a panic when it does not answer).
fn http(port: u16, method: &str, path: &str, headers: &[(&str, &str)], body: &[u8]) -> Reply {
    webdriver::http(port, method, path, headers, body).expect("the editor answers")
}

// ---------- the editor process ----------

/// `varilayer edit FILE --no-open`, stopped by closing its stdin.
struct EditorProc {
    child: Child,
    url: String,
    port: u16,
    token: String,
}

impl EditorProc {
    fn start(file: &Path) -> EditorProc {
        let mut child = bin()
            .arg("edit")
            .arg(file)
            .arg("--no-open")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .expect("start varilayer edit");
        let mut out = BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        out.read_line(&mut line).unwrap();
        let url = line
            .split_whitespace()
            .find(|w| w.starts_with("http://"))
            .unwrap_or_else(|| panic!("no URL in {line:?}"))
            .to_string();
        let port = url["http://127.0.0.1:".len()..]
            .split('/')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        let token = url.split("token=").nth(1).unwrap().to_string();
        // Keep reading stdout so the child never blocks on a full pipe.
        std::thread::spawn(move || for _ in out.lines() {});
        EditorProc {
            child,
            url,
            port,
            token,
        }
    }

    /// Waits for the process to end by itself (after Done).
    fn wait_exit(&mut self, within: Duration) -> bool {
        let end = Instant::now() + within;
        while Instant::now() < end {
            if let Ok(Some(_)) = self.child.try_wait() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        false
    }
}

impl Drop for EditorProc {
    fn drop(&mut self) {
        drop(self.child.stdin.take());
        if !self.wait_exit(Duration::from_secs(5)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

// ---------- WebDriver ----------

/// The editor's page in a browser: CSS-addressed helpers over the shared
/// WebDriver client, and the page's own state (`#state`'s counters).
struct Driver {
    browser: Browser,
    shots: PathBuf,
    shot_no: usize,
}

impl Driver {
    /// `None` (skipped with a reason) without chromium and chromedriver.
    fn start(shots: PathBuf) -> Option<Driver> {
        let browser = Browser::start()?;
        std::fs::create_dir_all(&shots).unwrap();
        Some(Driver {
            browser,
            shots,
            shot_no: 0,
        })
    }

    fn cmd(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        self.browser.cmd(method, path, body)
    }

    fn goto(&self, url: &str) {
        self.browser.goto(url);
    }

    fn find(&self, css: &str) -> String {
        self.browser.find(css)
    }

    fn rect(&self, css: &str) -> (f64, f64, f64, f64) {
        self.browser.rect(&self.find(css))
    }

    fn property(&self, css: &str, name: &str) -> Value {
        self.browser.property(&self.find(css), name)
    }

    /// `textContent`: the page keeps its state in hidden elements, which
    /// WebDriver's rendered text leaves empty.
    fn text(&self, css: &str) -> String {
        self.property(css, "textContent")
            .as_str()
            .unwrap_or("")
            .to_string()
    }

    fn attr(&self, css: &str, name: &str) -> String {
        self.browser.attribute(&self.find(css), name)
    }

    fn click(&self, css: &str) {
        self.browser.click(&self.find(css));
    }

    fn type_into(&self, css: &str, text: &str) {
        let id = self.find(css);
        self.browser.clear(&id);
        self.browser.type_into(&id, text);
    }

    fn drag(&self, button: u8, from: (f64, f64), to: (f64, f64)) {
        self.browser.drag(button, from, to, None);
    }

    fn drag_with(&self, button: u8, from: (f64, f64), to: (f64, f64), key: Option<&str>) {
        self.browser.drag(button, from, to, key);
    }

    fn keys(&self, key: &str, times: usize) {
        self.browser.keys(key, times);
    }

    fn actions(&self, sources: Value) {
        self.browser.actions(sources);
    }

    /// Clicks Save or Save as and waits for the page to report the save.
    fn save_with(&self, button: &str) {
        let before: usize = self.attr("#state", "data-saves").parse().unwrap();
        self.click(button);
        let end = Instant::now() + Duration::from_secs(120);
        while self.attr("#state", "data-saves").parse::<usize>().unwrap() == before {
            let status = self.text("#status");
            assert!(!self.attr("#status", "class").contains("error"), "{status}");
            assert!(Instant::now() < end, "no save: {status}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// The edits the page's recipe holds now.
    fn edit_kinds(&self) -> Vec<String> {
        let r: Value = serde_json::from_str(&self.text("#recipe-json")).unwrap();
        r["edits"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["kind"].as_str().unwrap().to_string())
            .collect()
    }

    /// Waits until the page has answered at least `after + 1` stack requests
    /// and nothing is in flight.
    fn settle(&self, after: usize) -> usize {
        let end = Instant::now() + Duration::from_secs(120);
        loop {
            let n: usize = self.attr("#state", "data-responses").parse().unwrap_or(0);
            if n > after && self.attr("#state", "data-busy") == "0" {
                std::thread::sleep(Duration::from_millis(100));
                if self.attr("#state", "data-busy") == "0" {
                    return self.attr("#state", "data-responses").parse().unwrap_or(n);
                }
            }
            let status = self.text("#status");
            assert!(
                !self.attr("#status", "class").contains("error"),
                "the page shows an error: {status}"
            );
            assert!(Instant::now() < end, "the page did not settle: {status}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn screenshot(&mut self, name: &str) -> PathBuf {
        self.shot_no += 1;
        let path = self.shots.join(format!("{:02}-{name}.png", self.shot_no));
        std::fs::write(&path, self.browser.screenshot()).unwrap();
        eprintln!("screenshot {}", path.display());
        path
    }
}

// ---------- the plot's geometry, read from the page ----------

/// Maps (layer height, z) to viewport pixels on the plot, from the canvas's
/// rectangle and the axis data the page publishes on it.
struct PlotMap {
    x0: f64,
    y0: f64,
    left: f64,
    right: f64,
    top: f64,
    bottom: f64,
    zlo: f64,
    zhi: f64,
    hmax: f64,
}

impl PlotMap {
    fn read(d: &Driver) -> PlotMap {
        let (x0, y0, _, _) = d.rect("#plot");
        let a = |k: &str| -> f64 { d.attr("#plot", &format!("data-{k}")).parse().unwrap() };
        PlotMap {
            x0,
            y0,
            left: a("left"),
            right: a("right"),
            top: a("top"),
            bottom: a("bottom"),
            zlo: a("zlo"),
            zhi: a("zhi"),
            hmax: a("hmax"),
        }
    }
    fn at(&self, h: f64, z: f64) -> (f64, f64) {
        (
            self.x0 + self.left + h / self.hmax * (self.right - self.left),
            self.y0
                + self.top
                + (1.0 - (z - self.zlo) / (self.zhi - self.zlo)) * (self.bottom - self.top),
        )
    }
}

// ---------- checks shared by the tests ----------

fn page_tops(d: &Driver) -> Vec<f64> {
    serde_json::from_str(&d.text("#stack-json")).expect("the page's stack as JSON")
}

fn page_report(d: &Driver) -> Value {
    serde_json::from_str(&d.text("#report-json")).expect("the page's report as JSON")
}

/// The page's figures equal `varilayer report`'s (which rounds to 1e-6, the
/// mean error to 1e-9).
fn assert_same_figures(page: &Value, cli: &Value) {
    for part in ["stack", "uniform"] {
        let (p, c) = (&page[part], &cli[part]);
        assert_eq!(p["layers"], c["layers"], "{part} layers");
        assert_eq!(
            p["violations"]["pairs"], c["violations"],
            "{part} violations"
        );
        for (k, tol) in [
            ("mean_error", 1e-9),
            ("mean_height", 1e-6),
            ("max_height", 1e-6),
        ] {
            let (a, b) = (p[k].as_f64().unwrap(), c[k].as_f64().unwrap());
            assert!((a - b).abs() <= tol, "{part} {k}: page {a}, report {b}");
        }
    }
    let (a, b) = (
        page["relative_difference"].as_f64().unwrap(),
        cli["relative_difference"].as_f64().unwrap(),
    );
    assert!((a - b).abs() <= 1e-6, "relative difference {a} vs {b}");
}

/// `varilayer layers FILE --format json` tops.
fn cli_tops(file: &Path) -> Vec<f64> {
    let o = bin()
        .arg("layers")
        .arg(file)
        .args(["--format", "json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    v["layers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["top"].as_f64().unwrap())
        .collect()
}

fn assert_close_tops(a: &[f64], b: &[f64], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: layer count");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= tol, "{what}: layer {}: {x} vs {y}", i + 1);
    }
}

/// Applies the same recipe with `apply` to a pristine copy and asserts the
/// result is byte for byte the file the page saved.
fn assert_apply_writes_the_same(pristine: &Path, saved: &Path, recipe: &Recipe, dir: &Path) {
    let edits = dir.join("edits.json");
    std::fs::write(&edits, serde_json::to_string(&recipe.edits).unwrap()).unwrap();
    let out = dir.join("applied.3mf");
    let mut args: Vec<String> = vec!["apply".into(), pristine.display().to_string()];
    args.extend(["-o".into(), out.display().to_string()]);
    match recipe.metric {
        Some(Metric::Volumetric { quality }) => {
            args.extend(["--quality".into(), quality.to_string()])
        }
        Some(Metric::Cusp { c_max }) => args.extend(["--cusp".into(), c_max.to_string()]),
        Some(Metric::Roughness { ra_um }) => args.extend(["--roughness".into(), ra_um.to_string()]),
        None => {}
    }
    let p = &recipe.params;
    for (flag, v) in [
        ("--min-height", p.limits.min),
        ("--max-height", p.limits.max),
        ("--first-layer", p.first_layer),
    ] {
        args.extend([flag.into(), v.to_string()]);
    }
    if let Some(s) = recipe.z_step {
        args.extend(["--z-step".into(), s.to_string()]);
    }
    args.extend(["--edits".into(), edits.display().to_string()]);
    let o = bin().args(&args).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        std::fs::read(&out).unwrap() == std::fs::read(saved).unwrap(),
        "the editor's Save differs from `varilayer {}`",
        args.join(" ")
    );
}

fn shots_dir(name: &str) -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("editor")
        .join(name)
}

fn timings(d: &Driver) -> Value {
    serde_json::from_str(&d.text("#timings")).unwrap_or(json!({}))
}

fn median(v: &Value) -> f64 {
    let mut x: Vec<f64> = v
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_f64).collect())
        .unwrap_or_default();
    if x.is_empty() {
        return f64::NAN;
    }
    x.sort_by(f64::total_cmp);
    x[x.len() / 2]
}

// ---------- the browser tests ----------

/// Benchy: a quadratic edit dragged at the chimney, a linear one (right
/// button) at the hull, the Q slider moved, Save; the saved project holds the
/// edits, `layers` and PrusaSlicer give the page's last stack, `report` the
/// page's figures, and `apply` with the same recipe writes the same bytes.
#[test]
fn browser_edits_benchy_and_saves_what_apply_writes() {
    let Some(benchy) = testdata("3mf/prusaslicer_seam_test_object_benchy.3mf") else {
        return;
    };
    let dir = tempdir();
    let file = dir.path().join("benchy.3mf");
    let pristine = dir.path().join("pristine.3mf");
    std::fs::copy(&benchy, &file).unwrap();
    std::fs::copy(&benchy, &pristine).unwrap();
    let ed = EditorProc::start(&file);
    let Some(mut d) = Driver::start(shots_dir("benchy")) else {
        return;
    };
    d.goto(&ed.url);
    let mut n = d.settle(0);
    d.screenshot("opened");
    // The page opens on the stack `report` describes for the file.
    assert_same_figures(&page_report(&d), &report_json(&file, &[] as &[&str]));

    // Quadratic at the chimney (z 42): pull the layers to 0.1 mm, widen upward.
    let m = PlotMap::read(&d);
    d.drag(0, m.at(0.2, 42.0), m.at(0.1, 42.0).min_y(-30.0));
    n = d.settle(n);
    d.screenshot("quadratic-at-the-chimney");
    // Linear at the hull (z 5), right button: 0.25 mm layers.
    let m = PlotMap::read(&d);
    d.drag(2, m.at(0.15, 5.0), m.at(0.25, 5.0).min_y(-10.0));
    n = d.settle(n);
    d.screenshot("linear-at-the-hull");
    // Q slider: a click on it, then three arrow keys.
    let (x, y, w, h) = d.rect("#quality");
    d.actions(json!([{"type": "pointer", "id": "mouse", "parameters": {"pointerType": "mouse"}, "actions": [
        {"type": "pointerMove", "duration": 0, "origin": "viewport", "x": (x + 0.7 * w).round() as i64, "y": (y + h / 2.0).round() as i64},
        {"type": "pointerDown", "button": 0}, {"type": "pointerUp", "button": 0}]}]));
    d.keys("\u{E014}", 3);
    n = d.settle(n);
    let q: f64 = d
        .property("#quality", "value")
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!(q > 0.55, "the slider moved right of 0.5: {q}");
    d.screenshot("quality-moved");
    let tops = page_tops(&d);
    let figures = page_report(&d);
    let before = std::fs::read(&file).unwrap();
    d.save_with("#save");
    d.screenshot("saved");
    assert_ne!(std::fs::read(&file).unwrap(), before, "Save wrote the file");
    let t = timings(&d);
    eprintln!(
        "browser timings (ms, median): drag → redrawn {:.1} (server {:.1}), Q → redrawn {:.1} (server {:.1}); {} responses; all: {t}",
        median(&t["drag"]),
        median(&t["server_drag"]),
        median(&t["q"]),
        median(&t["server_q"]),
        n
    );

    // The saved recipe holds both edits and the slider's Q.
    let project = read_project(&file).unwrap();
    let obj = &project.objects[0];
    let recipe = obj
        .recipe
        .clone()
        .expect("the saved project carries the recipe");
    assert_eq!(recipe.metric, Some(Metric::Volumetric { quality: q }));
    assert_eq!(recipe.edits.len(), 2, "{:?}", recipe.edits);
    match recipe.edits[0] {
        Edit::Quadratic { z, r, h } => {
            assert!((z - 42.0).abs() < 0.3, "quadratic centre {z}");
            assert!((h - 0.1).abs() < 0.01, "quadratic target {h}");
            assert!(r > 0.5, "radius {r}");
        }
        e => panic!("first edit {e:?}, want a quadratic one"),
    }
    match recipe.edits[1] {
        Edit::Linear { from, to, h } => {
            assert!(from < 5.0 && to > 5.0, "linear range {from}..{to}");
            assert!((h - 0.25).abs() < 0.01, "linear target {h}");
        }
        e => panic!("second edit {e:?}, want a linear one"),
    }
    // The page's last stack is the recipe's stack, exactly, and `layers`'s.
    let built = varilayer::build_stack_for_mesh(&obj.mesh, &recipe).unwrap();
    assert_close_tops(&tops, &built.tops, 1e-12, "page vs the recipe");
    assert_close_tops(&tops, &cli_tops(&file), 1e-6, "page vs varilayer layers");
    // The live figures are `report`'s.
    assert_same_figures(&figures, &report_json(&file, &[] as &[&str]));
    // Everything but the profile and the recipe is a raw copy, and `apply`
    // with the same recipe writes the very same bytes.
    assert_raw_copies(&pristine, &file, &[varilayer::threemf::PRUSA_PROFILE]);
    assert_apply_writes_the_same(&pristine, &file, &recipe, dir.path());
    // Opened again, the page starts from the stored recipe: the same edits,
    // the same stack and figures.
    drop(ed);
    let again = EditorProc::start(&file);
    d.goto(&again.url);
    d.settle(0);
    let r: Recipe = serde_json::from_str(&d.text("#recipe-json")).unwrap();
    assert_eq!(r, recipe, "the reopened page's recipe");
    assert_close_tops(&page_tops(&d), &tops, 0.0, "reopened page");
    assert_eq!(page_report(&d), figures, "the reopened page's figures");
    d.screenshot("reopened");
    // PrusaSlicer slices the saved project into exactly those layers.
    if let Some(ps) = slicer("prusa-slicer") {
        let z = prusa_slice(&ps, &file, &[]);
        let worst = assert_same_layers(&z, &[built]);
        eprintln!(
            "prusa-slicer: {} layers, worst |dz| {worst:.2e} mm",
            z.len()
        );
    }
}

trait MinY {
    fn min_y(self, dy: f64) -> Self;
}
impl MinY for (f64, f64) {
    /// The point moved `dy` pixels down (negative = up).
    fn min_y(self, dy: f64) -> Self {
        (self.0, self.1 + dy)
    }
}

/// An Orca/Bambu project (its own profile file) and a plain STL (a new
/// project on Save as); Done stops the server.
#[test]
fn browser_edits_an_orca_project_and_an_stl() {
    let dir = tempdir();
    let Some(mut d) = Driver::start(shots_dir("orca-and-stl")) else {
        return;
    };
    if let Some(orca) = testdata("3mf/orca_handy_Voron_Design_Cube_v7.3mf") {
        let file = dir.path().join("voron.3mf");
        let pristine = dir.path().join("voron-pristine.3mf");
        std::fs::copy(&orca, &file).unwrap();
        std::fs::copy(&orca, &pristine).unwrap();
        let ed = EditorProc::start(&file);
        d.goto(&ed.url);
        let n = d.settle(0);
        assert!(
            d.text("#file")
                .contains("Metadata/layer_heights_profile.txt"),
            "{}",
            d.text("#file")
        );
        let height = read_project(&file).unwrap().objects[0].height;
        let m = PlotMap::read(&d);
        d.drag(
            0,
            m.at(0.2, height * 0.6),
            m.at(0.12, height * 0.6).min_y(-20.0),
        );
        d.settle(n);
        d.screenshot("orca-edited");
        let tops = page_tops(&d);
        d.save_with("#save");
        let project = read_project(&file).unwrap();
        let recipe = project.objects[0].recipe.clone().unwrap();
        assert!(
            matches!(recipe.edits[..], [Edit::Quadratic { .. }]),
            "{:?}",
            recipe.edits
        );
        let built = varilayer::build_stack_for_mesh(&project.objects[0].mesh, &recipe).unwrap();
        assert_close_tops(&tops, &built.tops, 1e-12, "Orca: page vs recipe");
        assert_raw_copies(&pristine, &file, &[varilayer::threemf::ORCA_PROFILE]);
        assert_apply_writes_the_same(&pristine, &file, &recipe, dir.path());
        drop(ed);
    }

    // A plain STL: Save as writes NAME.3mf beside it, a PrusaSlicer project.
    let stl = dir.path().join("tower.stl");
    let mesh = shapes::merge(&[shapes::sphere(8.02, 40, 48), shapes::cone(30.0, 8.0, 48)]);
    std::fs::write(&stl, write_binary_stl(&mesh, "generated")).unwrap();
    let mut ed = EditorProc::start(&stl);
    d.goto(&ed.url);
    let n = d.settle(0);
    let m = PlotMap::read(&d);
    let mid = mesh.height() / 2.0;
    d.drag(2, m.at(0.15, mid), m.at(0.28, mid));
    let n = d.settle(n);
    // Shift + left-drag: a Gaussian edit; Undo takes it back, Redo restores it.
    d.drag_with(
        0,
        m.at(0.2, mid * 0.4),
        m.at(0.12, mid * 0.4),
        Some("\u{E008}"),
    );
    let n = d.settle(n);
    assert_eq!(d.edit_kinds(), ["linear", "gaussian"]);
    d.click("#undo");
    let n = d.settle(n);
    assert_eq!(d.edit_kinds(), ["linear"]);
    d.click("#redo");
    d.settle(n);
    assert_eq!(d.edit_kinds(), ["linear", "gaussian"]);
    // The wheel zooms the plot along z.
    let (x, y) = m.at(0.1, mid);
    d.actions(json!([{"type": "wheel", "id": "wheel", "actions": [
        {"type": "scroll", "origin": "viewport", "x": x.round() as i64, "y": y.round() as i64, "deltaX": 0, "deltaY": -240, "duration": 0}]}]));
    let z = PlotMap::read(&d);
    assert!(
        z.zhi - z.zlo < 0.9 * mesh.height(),
        "zoomed to {}..{}",
        z.zlo,
        z.zhi
    );
    d.screenshot("stl-gaussian-zoomed");
    d.type_into("#saveas-name", "tower-edited.3mf");
    d.save_with("#saveas");
    d.screenshot("stl-saved-as");
    let saved = dir.path().join("tower-edited.3mf");
    let project = read_project(&saved).unwrap();
    let recipe = project.objects[0].recipe.clone().unwrap();
    assert!(
        matches!(
            recipe.edits[..],
            [Edit::Linear { .. }, Edit::Gaussian { .. }]
        ),
        "{:?}",
        recipe.edits
    );
    let tops = page_tops(&d);
    // The project stores the STL's vertices with 6 decimals, so its mesh
    // (and `layers`'s stack of it) is the STL's within a micron.
    assert_close_tops(
        &tops,
        &cli_tops(&saved),
        1e-5,
        "STL: page vs varilayer layers",
    );
    // `apply` on the STL with the same recipe writes the same project.
    let edits = dir.path().join("stl-edits.json");
    std::fs::write(&edits, serde_json::to_string(&recipe.edits).unwrap()).unwrap();
    let applied = dir.path().join("tower-applied.3mf");
    let o = bin()
        .arg("apply")
        .arg(&stl)
        .arg("-o")
        .arg(&applied)
        .arg("--edits")
        .arg(&edits)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        std::fs::read(&applied).unwrap() == std::fs::read(&saved).unwrap(),
        "STL: Save as differs from apply"
    );
    if let Some(ps) = slicer("prusa-slicer") {
        let z = prusa_slice(&ps, &saved, &[]);
        assert_same_layers(&z, &[varilayer::LayerStack::from_tops(tops)]);
    }
    // Done stops the server and the process.
    d.click("#done");
    assert!(
        ed.wait_exit(Duration::from_secs(10)),
        "Done did not stop varilayer edit"
    );
    assert!(
        d.text("#status").contains("stopped"),
        "{}",
        d.text("#status")
    );
}

/// A project with 16 objects (PrusaSlicer's chess set): the object picker
/// switches the plot to another object; Save writes every object, the edited
/// one with its edit and the others with the recipe they opened on.
#[test]
fn browser_picks_an_object_of_a_multi_object_project() {
    let Some(chess) = testdata("3mf/prusaslicer_xs_chess.3mf") else {
        return;
    };
    let dir = tempdir();
    let file = dir.path().join("chess.3mf");
    std::fs::copy(&chess, &file).unwrap();
    let ed = EditorProc::start(&file);
    let Some(mut d) = Driver::start(shots_dir("chess")) else {
        return;
    };
    d.goto(&ed.url);
    let n = d.settle(0);
    let options = d.cmd(
        "POST",
        "/elements",
        Some(json!({"using": "css selector", "value": "#object option"})),
    );
    assert_eq!(
        options.as_array().unwrap().len(),
        16,
        "one entry per object"
    );
    d.click("#object");
    d.click("#object option[value='3']");
    let n = d.settle(n);
    let height = read_project(&file).unwrap().objects[2].height;
    let m = PlotMap::read(&d);
    assert!((m.zhi - height).abs() < 1e-9, "the plot shows object 3");
    d.drag(0, m.at(0.2, height * 0.5), m.at(0.1, height * 0.5));
    d.settle(n);
    d.screenshot("object-3-edited");
    let tops = page_tops(&d);
    d.save_with("#save");
    let project = read_project(&file).unwrap();
    for o in &project.objects {
        let r = o.recipe.as_ref().expect("every object gets a recipe");
        let want = if o.index == 3 { 1 } else { 0 };
        assert_eq!(r.edits.len(), want, "object {}", o.index);
    }
    let stacks: Vec<varilayer::LayerStack> = project
        .objects
        .iter()
        .map(|o| varilayer::build_stack_for_mesh(&o.mesh, o.recipe.as_ref().unwrap()).unwrap())
        .collect();
    assert_close_tops(&tops, &stacks[2].tops, 1e-12, "object 3: page vs recipe");
    if let Some(ps) = slicer("prusa-slicer") {
        // The project has no print config: PrusaSlicer's own first layer
        // (0.35) is not the 0.2 the editor (like apply) assumed and warned of.
        let z = prusa_slice(&ps, &file, &["--first-layer-height", "0.2"]);
        assert_same_layers(&z, &stacks);
    }
}

/// The controls reach the recipe: a Z step puts every top on its grid,
/// budget mode gives exactly N layers, uniform layers are uniform, the metric
/// picker and smoothing are stored, and Reset goes back to the opening recipe.
#[test]
fn browser_controls_change_the_recipe() {
    let dir = tempdir();
    let stl = dir.path().join("tower.stl");
    let mesh = shapes::merge(&[shapes::sphere(8.02, 40, 48), shapes::cone(30.0, 8.0, 48)]);
    std::fs::write(&stl, write_binary_stl(&mesh, "generated")).unwrap();
    let ed = EditorProc::start(&stl);
    let Some(mut d) = Driver::start(shots_dir("controls")) else {
        return;
    };
    d.goto(&ed.url);
    let mut n = d.settle(0);
    let opening: Value = serde_json::from_str(&d.text("#recipe-json")).unwrap();
    let recipe = |d: &Driver| -> Recipe { serde_json::from_str(&d.text("#recipe-json")).unwrap() };
    let tab = "\u{E004}";
    // Z step: typed, committed with Tab.
    d.type_into("#zstep", &format!("0.04{tab}"));
    n = d.settle(n);
    assert_eq!(recipe(&d).z_step, Some(0.04));
    let tops = page_tops(&d);
    for t in &tops[..tops.len() - 1] {
        let k = t / 0.04;
        assert!((k - k.round()).abs() < 1e-6, "top {t} off the 0.04 grid");
    }
    // Smoothing and keep-the-bound.
    d.type_into("#smooth", &format!("2{tab}"));
    n = d.settle(n);
    d.click("#keep-bound");
    n = d.settle(n);
    let r = recipe(&d);
    assert!(r.smoothing == 2.0 && r.keep_bound, "{r:?}");
    // Budget mode: exactly 100 layers.
    d.type_into("#budget-n", &format!("100{tab}"));
    n = d.settle(n);
    d.click("#budget");
    n = d.settle(n);
    assert_eq!(
        recipe(&d).budget,
        Some(varilayer::recipe::Budget::Layers(100))
    );
    assert_eq!(page_tops(&d).len(), 100);
    assert_eq!(page_report(&d)["stack"]["layers"], 100);
    d.screenshot("budget-100");
    // The metric picker: cusp height.
    d.click("#budget");
    n = d.settle(n);
    d.click("#metric");
    d.click("#metric option[value='cusp']");
    n = d.settle(n);
    assert!(
        matches!(recipe(&d).metric, Some(Metric::Cusp { .. })),
        "{:?}",
        recipe(&d).metric
    );
    // Uniform layers of 0.25 mm, without a grid or smoothing.
    d.type_into("#zstep", tab);
    n = d.settle(n);
    d.type_into("#smooth", &format!("0{tab}"));
    n = d.settle(n);
    d.type_into("#uniform", &format!("0.25{tab}"));
    n = d.settle(n);
    d.click("#start-uniform");
    n = d.settle(n);
    let r = recipe(&d);
    assert_eq!(
        (r.uniform, r.metric, r.keep_bound),
        (Some(0.25), None, false)
    );
    let h = LayerHeights(page_tops(&d));
    assert!(
        h.middle().all(|x| (x - 0.25).abs() < 1e-9),
        "uniform heights: {:?}",
        h.0
    );
    d.screenshot("uniform");
    // Reset: the opening recipe again, the same as the file opened with.
    d.click("#reset");
    d.settle(n);
    let back: Value = serde_json::from_str(&d.text("#recipe-json")).unwrap();
    assert_eq!(back, opening);
}

/// Layer tops, and the heights between them except the first layer and the
/// last two (where the uniform stack shares out the remainder to the top).
struct LayerHeights(Vec<f64>);

impl LayerHeights {
    fn middle(&self) -> impl Iterator<Item = f64> + '_ {
        let t = &self.0;
        (2..t.len().saturating_sub(2)).map(move |i| t[i] - t[i - 1])
    }
}

// ---------- security, plain HTTP ----------

/// `part.3mf` in `dir`, made by `varilayer apply` from the mesh with `args`.
fn project_from_mesh(dir: &Path, mesh: &varilayer::Mesh, args: &[&str]) -> PathBuf {
    let stl = dir.join("part.stl");
    std::fs::write(&stl, write_binary_stl(mesh, "generated")).unwrap();
    let file = dir.join("part.3mf");
    let o = bin()
        .arg("apply")
        .arg(&stl)
        .arg("-o")
        .arg(&file)
        .args(args)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    file
}

/// Without the token, with a foreign Host or Origin, with a path in the
/// Save-as name, with bad JSON or a 100 MB body, the server refuses and the
/// file stays as it was.
#[test]
fn editor_server_refuses_foreign_and_oversized_requests() {
    let dir = tempdir();
    let file = project_from_mesh(dir.path(), &shapes::cone(20.0, 10.0, 32), &[]);
    let original = std::fs::read(&file).unwrap();
    let ed = EditorProc::start(&file);
    let (port, tok) = (ed.port, ed.token.clone());
    let auth = ("X-Varilayer-Token", tok.as_str());
    let listing = || {
        let mut v: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        v.sort();
        v
    };
    let files = listing();

    // The control case: with the token the session answers.
    let r = http(port, "GET", "/api/session", &[auth], b"");
    assert_eq!(r.status, 200);
    let recipe = r.json()["objects"][0]["recipe"].clone();
    let ok = http(port, "GET", &format!("/?token={tok}"), &[], b"");
    assert_eq!(ok.status, 200, "the page with ?token=");

    let save = json!({"recipes": [{"object": 1, "recipe": recipe}]}).to_string();
    let cases: Vec<(&str, Vec<(&str, &str)>)> = vec![
        ("no token", vec![]),
        (
            "wrong token",
            vec![("X-Varilayer-Token", "0123456789abcdef0123456789abcdef")],
        ),
        ("foreign Host", vec![auth, ("Host", "evil.example:80")]),
        ("rebound Host", vec![auth, ("Host", "evil.example")]),
        (
            "foreign Origin",
            vec![auth, ("Origin", "http://evil.example")],
        ),
        (
            "other port Origin",
            vec![auth, ("Origin", "http://127.0.0.1:1")],
        ),
    ];
    for (what, headers) in &cases {
        let r = http(port, "POST", "/api/save", headers, save.as_bytes());
        assert_eq!(
            r.status,
            403,
            "{what}: {}",
            String::from_utf8_lossy(&r.body)
        );
        assert_eq!(
            std::fs::read(&file).unwrap(),
            original,
            "{what}: the file changed"
        );
    }
    let local = format!("localhost:{port}");
    let r = http(
        port,
        "GET",
        "/api/session",
        &[auth, ("Host", local.as_str())],
        b"",
    );
    assert_eq!(r.status, 200, "Host localhost:PORT is this server");
    // Paths in the Save-as name.
    for name in [
        "../escape.3mf",
        "sub/x.3mf",
        "/tmp/abs.3mf",
        "..",
        "a\\b.3mf",
        "x.stl",
    ] {
        let body = json!({"recipes": [], "name": name}).to_string();
        let r = http(port, "POST", "/api/save", &[auth], body.as_bytes());
        assert_eq!(r.status, 400, "{name}");
        assert!(
            r.json()["error"].as_str().unwrap().contains("file name"),
            "{name}"
        );
    }
    assert!(!dir.path().parent().unwrap().join("escape.3mf").exists());
    // Bad JSON: 400 with the place.
    let r = http(
        port,
        "POST",
        "/api/stack",
        &[auth],
        b"{\"object\": 1, \"recipe\": ",
    );
    assert_eq!(r.status, 400);
    assert!(
        r.json()["error"].as_str().unwrap().contains("line 1"),
        "{:?}",
        r.json()
    );
    let r = http(
        port,
        "POST",
        "/api/stack",
        &[auth],
        b"{\"object\": 7, \"recipe\": {}}",
    );
    assert_eq!(r.status, 400);
    // A 100 MB body: 413 after the head and a little of the body; closed unread.
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let head = format!(
        "POST /api/save HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nX-Varilayer-Token: {tok}\r\nContent-Length: {}\r\n\r\n",
        100 * 1024 * 1024
    );
    s.write_all(head.as_bytes()).unwrap();
    let _ = s.write_all(&vec![b'x'; 64 * 1024]);
    let r = webdriver::read_reply(&mut s).expect("a 413 reply");
    assert_eq!(r.status, 413, "{}", String::from_utf8_lossy(&r.body));
    // The server closed: more body is refused (reset) or a read gives EOF.
    let mut closed = false;
    for _ in 0..50 {
        if s.write_all(&vec![b'x'; 64 * 1024]).is_err() {
            closed = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(closed, "the server kept reading a 100 MB body");
    assert_eq!(std::fs::read(&file).unwrap(), original, "the file changed");
    assert_eq!(listing(), files, "a file appeared or vanished");
    // Still serving after all that.
    assert_eq!(http(port, "GET", "/api/session", &[auth], b"").status, 200);
}

/// The Gaussian edit on the command line: stored in the recipe, and it thins
/// the layers at its centre.
#[test]
fn gaussian_edit_from_the_command_line() {
    let dir = tempdir();
    let out = project_from_mesh(
        dir.path(),
        &shapes::cuboid(10.0, 10.0, 20.0),
        &["--edit", "gaussian:z=10,sigma=1.5,h=0.1"],
    );
    let p = read_project(&out).unwrap();
    let r = p.objects[0].recipe.clone().unwrap();
    assert_eq!(
        r.edits,
        [Edit::Gaussian {
            z: 10.0,
            sigma: 1.5,
            h: 0.1
        }]
    );
    let stack = varilayer::build_stack_for_mesh(&p.objects[0].mesh, &r).unwrap();
    let at = |z: f64| {
        stack
            .layers()
            .find(|&(lo, hi)| lo <= z && z < hi)
            .map(|(lo, hi)| hi - lo)
            .unwrap()
    };
    assert!(at(10.0) < 0.12, "centre layer {}", at(10.0));
    assert!(at(17.0) > 0.25, "far layer {}", at(17.0));
}
