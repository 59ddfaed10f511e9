//! The interactive layer editor (paper section VI, Fig. 9) as a local web
//! page: this module holds the session (the opened file, each object's mesh
//! and its analyses, cached once) and answers the page's JSON API; `http`
//! is the small server underneath, `assets/` the page compiled in.
//!
//! The server does all of the paper's math: the page sends a [`Recipe`], the
//! server answers with the layers, the height curve and the report's figures
//! ([`crate::report::stack_report`]). Saving writes exactly what `varilayer apply` writes
//! for the same recipes ([`write_project_with`] into the opened project with
//! its slicer's profile, or [`write_new_project_from_mesh`] for a mesh), and
//! always atomically.
//!
//! ## Security
//! The server binds 127.0.0.1 only. Every request must carry the session's
//! random token (query `token=` or header `X-Varilayer-Token`), a `Host` of
//! `127.0.0.1:PORT` or `localhost:PORT` (against DNS rebinding) and no
//! foreign `Origin` (against cross-site requests); otherwise 403. Bodies are
//! capped at [`http::MAX_BODY`] (413, unread). The page never names a path:
//! Save writes the opened file, Save as a bare file name in its folder.
//!
//! ```
//! use varilayer::editor::Editor;
//! use varilayer::mesh::write_binary_stl;
//! let dir = std::env::temp_dir().join(format!("varilayer-editor-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir).unwrap();
//! let stl = dir.join("cube.stl");
//! std::fs::write(&stl, write_binary_stl(&varilayer::shapes::cuboid(10.0, 10.0, 10.0), "")).unwrap();
//! // An STL is saved as a new project beside it.
//! let editor = Editor::open(&stl, "secret-token".into()).unwrap();
//! assert_eq!(editor.save_target(), dir.join("cube.3mf"));
//! std::fs::remove_dir_all(&dir).unwrap();
//! ```

pub mod http;

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Instant;

use serde::Deserialize;
use serde_json::{json, Value};

use crate::mesh::{read_mesh, Mesh};
use crate::plot::silhouette;
use crate::recipe::{build, build_stack_for_mesh, Recipe};
use crate::report::{stack_figures, uniform_with_count, ErrorSurface, StackFigures, StackReport};
use crate::stack::{HeightLimits, LayerStack, Metric, SliceParams, Surface};
use crate::threemf::{
    profile_from_stack, read_project, slicer_warnings, write_new_project_from_mesh,
    write_project_with, ObjectProfile, Project, SlicerTarget, WriteOptions,
};
use http::{HeadCheck, Request, Response, Stopper};

/// The page: HTML with the style sheet and the script put in at start-up.
const PAGE_HTML: &str = include_str!("assets/index.html");
const PAGE_CSS: &str = include_str!("assets/editor.css");
const PAGE_JS: &str = include_str!("assets/editor.js");

/// Most layers a recipe may ask for (a guard against a 1 nm minimum height).
const MAX_LAYERS: f64 = 200_000.0;
/// Most edits in one recipe.
const MAX_EDITS: usize = 2_000;
/// Silhouette samples sent to the page.
const SILHOUETTE_SAMPLES: usize = 400;
/// Curve samples sent to the page for drawing.
const CURVE_SAMPLES: usize = 600;

/// Why the editor cannot open a file.
#[derive(Debug, thiserror::Error)]
pub enum EditorError {
    /// The 3MF project cannot be read.
    #[error(transparent)]
    Project(#[from] crate::threemf::ThreeMfError),
    /// The mesh cannot be read.
    #[error(transparent)]
    Mesh(#[from] crate::mesh::MeshError),
    /// Nothing to edit.
    #[error("{}: the project has no object with a mesh", .0.display())]
    NoObjects(PathBuf),
    /// The server cannot bind.
    #[error("cannot listen on 127.0.0.1:{port}: {source}")]
    Bind {
        /// The port asked for.
        port: u16,
        /// The cause.
        source: std::io::Error,
    },
}

/// One object as the editor keeps it: the mesh and its analyses, computed once.
struct EditObject {
    index: usize,
    name: String,
    mesh: Mesh,
    surface: Surface,
    errors: ErrorSurface,
    silhouette: crate::plot::Silhouette,
    /// The recipe the page opens on: the stored one, else apply's defaults.
    initial: Recipe,
    /// True when the recipe came from the project's varilayer metadata.
    stored: bool,
    /// Figures of recent uniform reference stacks, by what they depend on.
    uniform_cache: Mutex<Vec<(UniformKey, StackFigures)>>,
}

/// What the uniform reference stack's figures depend on: layer count, first
/// layer, metric and limits (bit patterns, so equal inputs hit exactly).
type UniformKey = (usize, u64, String, u64, u64);

/// Uniform figures kept per object (a drag revisits a handful of counts).
const UNIFORM_CACHE: usize = 64;

/// Where Save writes and what it writes from.
enum Source {
    /// A 3MF project: saved as a copy of itself with new profiles.
    Project(Box<Project>),
    /// A mesh: saved as a new PrusaSlicer project.
    Mesh,
}

struct FileState {
    /// The file Save writes (for a mesh: the project made from it).
    target: PathBuf,
    /// The file saves copy from (the project; unused for a mesh).
    input: PathBuf,
    saves: usize,
}

/// An editing session: the opened file and its objects.
pub struct Editor {
    opened: PathBuf,
    source: Source,
    objects: Vec<EditObject>,
    file: Mutex<FileState>,
    token: String,
    port: OnceLock<u16>,
    stopper: OnceLock<Stopper>,
    notes: Vec<String>,
}

/// The body of `POST /api/stack`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StackRequest {
    object: usize,
    recipe: Recipe,
}

/// The body of `POST /api/save`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SaveRequest {
    /// The recipe per object index; objects not named keep their opening recipe.
    #[serde(default)]
    recipes: Vec<StackRequest>,
    /// "Save as": a bare file name in the opened file's folder.
    #[serde(default)]
    name: Option<String>,
}

fn default_recipe(params: SliceParams, z_step: Option<f64>) -> Recipe {
    Recipe {
        z_step,
        ..Recipe::adaptive(Metric::Volumetric { quality: 0.5 }, params)
    }
}

fn is_3mf(path: &Path) -> bool {
    let named = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("3mf"));
    named || crate::threemf::is_zip_file(path)
}

impl EditObject {
    /// [`stack_report`]'s figures, the same numbers: the stack's and the
    /// uniform reference's computed side by side, the latter cached.
    fn report(
        &self,
        stack: &LayerStack,
        metric: &Metric,
        params: &SliceParams,
    ) -> Result<StackReport, crate::report::ReportError> {
        let first = stack.tops.first().copied().unwrap_or(0.0);
        let key: UniformKey = (
            stack.len(),
            first.to_bits(),
            serde_json::to_string(metric).unwrap_or_default(),
            params.limits.min.to_bits(),
            params.limits.max.to_bits(),
        );
        let cached = self
            .uniform_cache
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .find(|(k, _)| *k == key)
            .map(|(_, f)| *f);
        let (own, uni) = std::thread::scope(|s| {
            let uni = cached.map(Ok);
            let worker = uni.is_none().then(|| {
                s.spawn(|| {
                    let u = uniform_with_count(self.errors.height, stack.len(), first);
                    stack_figures(&self.errors, &self.surface, &u, metric, params)
                })
            });
            let own = stack_figures(&self.errors, &self.surface, stack, metric, params);
            let uni = match (uni, worker) {
                (Some(u), _) => u,
                // A panic there goes on to `handle`'s catch (a 500).
                (None, Some(w)) => w.join().unwrap_or_else(|p| std::panic::resume_unwind(p)),
                (None, None) => unreachable!("a worker runs whenever nothing is cached"),
            };
            (own, uni)
        });
        let (own, uni) = (own?, uni?);
        if cached.is_none() {
            let mut c = self.uniform_cache.lock().unwrap_or_else(|e| e.into_inner());
            if c.len() >= UNIFORM_CACHE {
                c.remove(0);
            }
            c.push((key, uni));
        }
        let relative_difference = if uni.mean_error > 0.0 {
            (own.mean_error - uni.mean_error) / uni.mean_error
        } else {
            0.0
        };
        Ok(StackReport {
            object_height: self.errors.height,
            surface_area: self.errors.area,
            metric: *metric,
            stack: own,
            uniform: uni,
            relative_difference,
        })
    }

    fn new(index: usize, name: String, mesh: Mesh, initial: Recipe, stored: bool) -> EditObject {
        EditObject {
            index,
            name,
            surface: Surface::new(&mesh),
            errors: ErrorSurface::new(&mesh),
            silhouette: silhouette(&mesh, SILHOUETTE_SAMPLES),
            mesh,
            initial,
            stored,
            uniform_cache: Mutex::new(Vec::new()),
        }
    }
}

/// A random token: 16 bytes from the system's generator as hex.
pub fn random_token() -> std::io::Result<String> {
    let mut b = [0u8; 16];
    std::io::Read::read_exact(&mut std::fs::File::open("/dev/urandom")?, &mut b)?;
    Ok(b.iter().map(|x| format!("{x:02x}")).collect())
}

impl Editor {
    /// Opens a 3MF project (each object starts from its stored recipe, else
    /// from `apply`'s defaults with the project's printer limits and Z step)
    /// or an STL/OBJ mesh (saved as `MESH.3mf` beside it).
    pub fn open(path: &Path, token: String) -> Result<Editor, EditorError> {
        let mut notes = Vec::new();
        let (source, objects, target) = if is_3mf(path) {
            let project = read_project(path)?;
            notes.extend(project.notes.iter().cloned());
            let params = project.settings.slice_params().unwrap_or_default();
            let z_step = project.settings.z_step();
            if z_step.is_some() {
                notes.push(format!(
                    "using the printer's z_step {} mm from the project (SuperSlicer rounds every layer to it)",
                    crate::numbers::fixed(z_step.unwrap_or(0.0), 4)
                ));
            }
            if project.slicer_limits().is_none() {
                notes.push(format!(
                    "the project carries no print settings, so the slicer prints the first layer of whatever print profile is selected when it is opened; the profile assumes {} mm",
                    crate::numbers::fixed(params.first_layer, 3)
                ));
            }
            let objects: Vec<EditObject> = project
                .objects
                .iter()
                .map(|o| {
                    let (initial, stored) = match &o.recipe {
                        Some(r) => (r.clone(), true),
                        None => (default_recipe(params, z_step), false),
                    };
                    EditObject::new(o.index, o.name.clone(), o.mesh.clone(), initial, stored)
                })
                .collect();
            (
                Source::Project(Box::new(project)),
                objects,
                path.to_path_buf(),
            )
        } else {
            let mesh = read_mesh(path)?;
            let name = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "object".into());
            let obj = EditObject::new(
                1,
                name,
                mesh,
                default_recipe(SliceParams::default(), None),
                false,
            );
            (Source::Mesh, vec![obj], path.with_extension("3mf"))
        };
        if objects.is_empty() {
            return Err(EditorError::NoObjects(path.to_path_buf()));
        }
        Ok(Editor {
            opened: path.to_path_buf(),
            source,
            objects,
            file: Mutex::new(FileState {
                input: path.to_path_buf(),
                target,
                saves: 0,
            }),
            token,
            port: OnceLock::new(),
            stopper: OnceLock::new(),
            notes,
        })
    }

    /// Notes about the opened file (settings taken from it, missing settings).
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// The file Save writes now.
    pub fn save_target(&self) -> PathBuf {
        self.file_state().target.clone()
    }

    fn file_state(&self) -> std::sync::MutexGuard<'_, FileState> {
        // A panic while holding the lock cannot leave the paths half-written.
        self.file.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn object(&self, index: usize) -> Result<&EditObject, Response> {
        self.objects
            .iter()
            .find(|o| o.index == index)
            .ok_or_else(|| {
                Response::error(
                    400,
                    format!(
                        "no object {index}; the objects are {}",
                        self.objects
                            .iter()
                            .map(|o| o.index.to_string())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                )
            })
    }

    /// Checks what serde cannot: the printer numbers and the sizes.
    fn check_recipe(obj: &EditObject, r: &Recipe) -> Result<(), String> {
        HeightLimits::new(r.params.limits.min, r.params.limits.max)?;
        let first = r.params.first_layer;
        if !(first > 0.0 && first.is_finite()) {
            return Err(format!(
                "first layer {first} must be a positive number of mm"
            ));
        }
        if let Some(u) = r.uniform {
            if !(u > 0.0 && u.is_finite()) || obj.surface.height / u > MAX_LAYERS {
                return Err(format!("uniform height {u} must be a positive number of mm, at most {MAX_LAYERS} layers"));
            }
        }
        if obj.surface.height / r.params.limits.min > MAX_LAYERS {
            return Err(format!(
                "a minimum height of {} mm gives more than {MAX_LAYERS} layers",
                r.params.limits.min
            ));
        }
        if let Some(s) = r.z_step {
            if !(s > 0.0 && s.is_finite()) {
                return Err(format!("Z step {s} must be a positive number of mm"));
            }
        }
        if !(r.smoothing >= 0.0 && r.smoothing.is_finite()) {
            return Err(format!(
                "smoothing {} must be a number of mm ≥ 0",
                r.smoothing
            ));
        }
        if r.edits.len() > MAX_EDITS {
            return Err(format!("{} edits; at most {MAX_EDITS}", r.edits.len()));
        }
        if let Some(crate::recipe::Budget::Layers(n)) = r.budget {
            if n as f64 > MAX_LAYERS {
                return Err(format!("a budget of {n} layers; at most {MAX_LAYERS}"));
            }
        }
        r.validate().map_err(|e| e.to_string())
    }

    /// The stack a recipe gives, as `apply` computes it.
    fn stack_of(
        obj: &EditObject,
        r: &Recipe,
    ) -> Result<(crate::recipe::Build, crate::stack::LayerStack), String> {
        Self::check_recipe(obj, r)?;
        let staged = build(
            &obj.surface,
            &Recipe {
                budget: None,
                ..r.clone()
            },
        )
        .map_err(|e| e.to_string())?;
        let stack = if r.budget.is_some() {
            build_stack_for_mesh(&obj.mesh, r).map_err(|e| e.to_string())?
        } else {
            staged.stack.clone()
        };
        Ok((staged, stack))
    }

    fn warnings(&self, obj: &EditObject, stack: &crate::stack::LayerStack) -> Vec<String> {
        match &self.source {
            Source::Project(p) => p
                .objects
                .iter()
                .find(|o| o.index == obj.index)
                .map(|po| slicer_warnings(p, po, stack))
                .unwrap_or_default(),
            Source::Mesh => Vec::new(),
        }
    }

    /// `POST /api/stack`: the stack, curve and figures for one object's recipe.
    fn api_stack(&self, body: &[u8]) -> Response {
        let t0 = Instant::now();
        let req: StackRequest = match parse_body(body) {
            Ok(r) => r,
            Err(resp) => return resp,
        };
        let obj = match self.object(req.object) {
            Ok(o) => o,
            Err(resp) => return resp,
        };
        let (staged, stack) = match Self::stack_of(obj, &req.recipe) {
            Ok(s) => s,
            Err(e) => return Response::error(400, format!("object {}: {e}", obj.index)),
        };
        let r = &req.recipe;
        let metric = r.metric.unwrap_or(Metric::Volumetric { quality: 0.5 });
        let report = match obj.report(&stack, &metric, &r.params) {
            Ok(rep) => rep,
            Err(e) => return Response::error(400, format!("object {}: {e}", obj.index)),
        };
        let (lo, hi) = staged.curve.span();
        let limits = r.params.limits;
        let samples: Vec<[f64; 2]> = (0..CURVE_SAMPLES)
            .map(|i| {
                let z = lo + (hi - lo) * i as f64 / (CURVE_SAMPLES - 1) as f64;
                [z, limits.clamp(staged.curve.eval(z))]
            })
            .collect();
        let points: Vec<[f64; 2]> = staged.curve.points().iter().map(|&(z, h)| [z, h]).collect();
        let warnings = self.warnings(obj, &stack);
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        Response::json(
            200,
            &json!({
                "object": obj.index,
                "tops": stack.tops,
                "points": points,
                "samples": samples,
                "report": report,
                "warnings": warnings,
                "compute_ms": ms,
            }),
        )
    }

    fn api_session(&self) -> Response {
        let f = self.file_state();
        let name = |p: &Path| p.file_name().map(|s| s.to_string_lossy().into_owned());
        let (slicer, target) = match &self.source {
            Source::Project(p) => (p.slicer.label(), target_label(p.default_target())),
            Source::Mesh => (
                "none (a mesh)".to_string(),
                target_label(SlicerTarget::Prusa),
            ),
        };
        let objects: Vec<Value> = self
            .objects
            .iter()
            .map(|o| {
                json!({
                    "index": o.index,
                    "name": o.name,
                    "height": o.surface.height,
                    "triangles": o.mesh.len(),
                    "recipe": o.initial,
                    "stored_recipe": o.stored,
                    "silhouette": {"z": o.silhouette.z, "width": o.silhouette.width},
                })
            })
            .collect();
        Response::json(
            200,
            &json!({
                "opened": name(&self.opened),
                "save_target": name(&f.target),
                "from_mesh": matches!(self.source, Source::Mesh),
                "slicer": slicer,
                "profile": target,
                "objects": objects,
                "notes": self.notes,
            }),
        )
    }

    /// `GET /api/mesh?object=N`: little-endian f32 triangle vertices, 9 per facet.
    fn api_mesh(&self, req: &Request) -> Response {
        let index = req
            .param("object")
            .and_then(|s| s.parse().ok())
            .unwrap_or(1);
        let obj = match self.object(index) {
            Ok(o) => o,
            Err(resp) => return resp,
        };
        let bottom = obj.mesh.bounds().map_or(0.0, |b| b.min.z);
        let mut body = Vec::with_capacity(obj.mesh.len() * 36);
        for t in &obj.mesh.triangles {
            for v in t {
                for c in [v.x, v.y, v.z - bottom] {
                    body.extend_from_slice(&(c as f32).to_le_bytes());
                }
            }
        }
        Response {
            status: 200,
            content_type: "application/octet-stream",
            body,
        }
    }

    /// `POST /api/save`: writes every object with its recipe, as `apply` would.
    fn api_save(&self, body: &[u8]) -> Response {
        let req: SaveRequest = match parse_body(body) {
            Ok(r) => r,
            Err(resp) => return resp,
        };
        let mut f = self.file_state();
        let folder = f.target.parent().map(Path::to_path_buf).unwrap_or_default();
        let target = match &req.name {
            None => f.target.clone(),
            Some(n) => match check_file_name(n) {
                Ok(()) => folder.join(n),
                Err(e) => return Response::error(400, e),
            },
        };
        if let Some(r) = req.recipes.iter().find(|r| self.object(r.object).is_err()) {
            return Response::error(400, format!("no object {}", r.object));
        }
        let mut profiles = Vec::new();
        let mut stacks = Vec::new();
        for obj in &self.objects {
            let recipe = req
                .recipes
                .iter()
                .find(|r| r.object == obj.index)
                .map_or_else(|| obj.initial.clone(), |r| r.recipe.clone());
            let stack = match Self::stack_of(obj, &recipe) {
                Ok((_, s)) => s,
                Err(e) => return Response::error(400, format!("object {}: {e}", obj.index)),
            };
            profiles.push(ObjectProfile {
                index: obj.index,
                points: profile_from_stack(&stack),
                recipe: Some(recipe),
            });
            stacks.push(stack);
        }
        let written = match &self.source {
            Source::Project(p) => write_project_with(
                &f.input,
                &target,
                &profiles,
                p.default_target(),
                WriteOptions::default(),
            ),
            Source::Mesh => {
                let obj = &self.objects[0];
                let p = &profiles[0];
                let recipe = p.recipe.as_ref().expect("set above");
                write_new_project_from_mesh(
                    &obj.mesh,
                    &obj.name,
                    &target,
                    &p.points,
                    &recipe.params,
                    Some(recipe),
                )
            }
        };
        if let Err(e) = written {
            return Response::error(500, e.to_string());
        }
        if matches!(self.source, Source::Project(_)) {
            f.input = target.clone();
        }
        f.target = target.clone();
        f.saves += 1;
        let warnings: Vec<String> = self
            .objects
            .iter()
            .zip(&stacks)
            .flat_map(|(o, s)| self.warnings(o, s))
            .collect();
        Response::json(
            200,
            &json!({
                "saved": target.file_name().map(|s| s.to_string_lossy().into_owned()),
                "layers": stacks.iter().map(|s| s.len()).collect::<Vec<_>>(),
                "warnings": warnings,
            }),
        )
    }

    fn page(&self) -> Response {
        let html = PAGE_HTML
            .replace("/*STYLE*/", PAGE_CSS)
            .replace("/*SCRIPT*/", PAGE_JS);
        Response {
            status: 200,
            content_type: "text/html; charset=utf-8",
            body: html.into_bytes(),
        }
    }

    fn port(&self) -> u16 {
        self.port.get().copied().unwrap_or(0)
    }

    /// Host and Origin must name this server; anything else is another site.
    fn same_origin(&self, req: &Request) -> Result<(), String> {
        let port = self.port();
        let ok_host =
            |h: &str| h == format!("127.0.0.1:{port}") || h == format!("localhost:{port}");
        match req.header("host") {
            Some(h) if ok_host(h) => {}
            Some(h) => return Err(format!("Host `{h}` is not this server")),
            None => return Err("no Host header".into()),
        }
        if let Some(o) = req.header("origin") {
            let host = o.strip_prefix("http://").unwrap_or("");
            if !ok_host(host) {
                return Err(format!("Origin `{o}` is another site"));
            }
        }
        if req.header("sec-fetch-site") == Some("cross-site") {
            return Err("a cross-site request".into());
        }
        Ok(())
    }

    fn token_ok(&self, req: &Request) -> bool {
        let given = req
            .header("x-varilayer-token")
            .or_else(|| req.param("token"))
            .unwrap_or("");
        // Compare every byte so the time does not tell how much matched.
        given.len() == self.token.len()
            && given
                .bytes()
                .zip(self.token.bytes())
                .fold(0u8, |acc, (a, b)| acc | (a ^ b))
                == 0
    }

    /// Answers one request whose head passed [`http::Handler::check`]; public so
    /// benchmarks can time the handler without a socket.
    pub fn respond(&self, req: &Request) -> Response {
        match (req.method.as_str(), req.path.as_str()) {
            ("GET", "/") => self.page(),
            ("GET", "/api/session") => self.api_session(),
            ("GET", "/api/mesh") => self.api_mesh(req),
            ("POST", "/api/stack") => self.api_stack(&req.body),
            ("POST", "/api/save") => self.api_save(&req.body),
            // The server stops once this answer is out (see `replied`).
            ("POST", "/api/done") => Response::json(200, &json!({"stopped": true})),
            (_, "/" | "/api/session" | "/api/mesh" | "/api/stack" | "/api/save" | "/api/done") => {
                Response::error(
                    405,
                    format!("{} is not allowed on {}", req.method, req.path),
                )
            }
            _ => Response::error(404, format!("no such page: {}", req.path)),
        }
    }
}

fn target_label(t: SlicerTarget) -> String {
    match t {
        SlicerTarget::Prusa => crate::threemf::PRUSA_PROFILE.to_string(),
        SlicerTarget::Orca => crate::threemf::ORCA_PROFILE.to_string(),
        SlicerTarget::Both => format!(
            "{} and {}",
            crate::threemf::PRUSA_PROFILE,
            crate::threemf::ORCA_PROFILE
        ),
    }
}

/// A "Save as" name: one plain `.3mf` file name, nothing that leaves the folder.
pub fn check_file_name(name: &str) -> Result<(), String> {
    let bad = |why: &str| {
        Err(format!(
            "file name {name:?} {why}; give a plain name like part-edited.3mf"
        ))
    };
    if name.is_empty() || name.len() > 200 {
        return bad("must have 1 to 200 characters");
    }
    if name.contains(['/', '\\', ':']) || name.contains("..") {
        return bad("must not contain a path (/, \\, :, ..)");
    }
    if name.starts_with('.') || name.chars().any(char::is_control) {
        return bad("must not start with a dot or hold control characters");
    }
    if !name.to_ascii_lowercase().ends_with(".3mf") || name.len() <= 4 {
        return bad("must end in .3mf");
    }
    Ok(())
}

fn parse_body<T: serde::de::DeserializeOwned>(body: &[u8]) -> Result<T, Response> {
    serde_json::from_slice(body).map_err(|e| {
        Response::error(
            400,
            format!("bad JSON at line {}, column {}: {e}", e.line(), e.column()),
        )
    })
}

impl http::Handler for Editor {
    fn check(&self, req: &Request) -> HeadCheck {
        if let Err(why) = self.same_origin(req) {
            return HeadCheck::Refuse(Response::error(403, why));
        }
        if !self.token_ok(req) {
            return HeadCheck::Refuse(Response::error(
                403,
                "missing or wrong token; open the URL varilayer edit printed",
            ));
        }
        HeadCheck::Accept
    }

    fn replied(&self, req: &Request) {
        if req.method == "POST" && req.path == "/api/done" {
            self.stop();
        }
    }

    fn handle(&self, req: &Request) -> Response {
        // A bug in a handler answers 500 instead of dropping the connection.
        match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.respond(req))) {
            Ok(r) => r,
            Err(_) => Response::error(500, "internal error while answering this request"),
        }
    }
}

/// A started editor server.
pub struct Running {
    /// The page's URL with the token.
    pub url: String,
    /// The bound port.
    pub port: u16,
    server: http::Server,
    editor: Arc<Editor>,
}

impl Running {
    /// Serves until the page's Done button (or [`Editor::stop`]).
    pub fn run(self) {
        let h: Arc<dyn http::Handler> = self.editor.clone();
        self.server.run(h);
    }

    /// The session.
    pub fn editor(&self) -> Arc<Editor> {
        self.editor.clone()
    }
}

impl Editor {
    /// Binds 127.0.0.1:`port` (0 = any free port) for this session.
    pub fn bind(self, port: u16) -> Result<Running, EditorError> {
        let server =
            http::Server::bind(port).map_err(|source| EditorError::Bind { port, source })?;
        let port = server.port();
        let _ = self.port.set(port);
        let _ = self.stopper.set(server.stopper());
        let url = format!("http://127.0.0.1:{port}/?token={}", self.token);
        Ok(Running {
            url,
            port,
            server,
            editor: Arc::new(self),
        })
    }

    /// Stops the server (as the Done button does).
    pub fn stop(&self) {
        if let Some(s) = self.stopper.get() {
            s.stop();
        }
    }

    /// Number of successful saves so far.
    pub fn saves(&self) -> usize {
        self.file_state().saves
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_editors_figures_are_the_reports() {
        let mesh = crate::shapes::merge(&[
            crate::shapes::sphere(8.0, 24, 32),
            crate::shapes::cone(30.0, 8.0, 32),
        ]);
        let obj = EditObject::new(
            1,
            "t".into(),
            mesh,
            default_recipe(SliceParams::default(), None),
            false,
        );
        let m = Metric::Volumetric { quality: 0.4 };
        let p = SliceParams::default();
        for q in [0.4, 0.7, 0.4] {
            let metric = Metric::Volumetric { quality: q };
            let stack = crate::stack::adaptive_stack(&obj.surface, &metric, &p);
            let want =
                crate::report::stack_report(&obj.errors, &obj.surface, &stack, &m, &p).unwrap();
            // Twice: computed, then from the cache.
            for _ in 0..2 {
                assert_eq!(obj.report(&stack, &m, &p).unwrap(), want);
            }
        }
        assert_eq!(obj.uniform_cache.lock().unwrap().len(), 2);
    }

    #[test]
    fn save_as_names_stay_in_the_folder() {
        for ok in ["a.3mf", "Benchy edited.3MF", "x-1_2.3mf"] {
            assert!(check_file_name(ok).is_ok(), "{ok}");
        }
        for bad in [
            "",
            "../a.3mf",
            "a/b.3mf",
            "..3mf",
            ".hidden.3mf",
            "a.stl",
            ".3mf",
            "C:x.3mf",
            "a\\b.3mf",
            "a\n.3mf",
        ] {
            assert!(check_file_name(bad).is_err(), "{bad:?}");
        }
    }
}
