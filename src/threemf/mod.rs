//! 3MF projects of the mainstream slicers: read the objects (as the slicer
//! numbers and places them), the settings and existing layer-height profiles;
//! write a profile per object that the slicer loads as if painted in its
//! variable-layer-height tool, copying every other entry byte for byte.
//!
//! | piece | module |
//! |---|---|
//! | zip pass-through, caps, atomic write | `package` |
//! | streaming model XML (objects, components, build, unit, `p:path`) | `model` |
//! | slicer settings and model configs | `settings` |
//! | profile text and the stack → profile encoding | `profile` |
//!
//! Object numbering follows each slicer's loader (`3mf.cpp`, `bbs_3mf.cpp`):
//! PrusaSlicer/SuperSlicer make one object per mesh-carrying `<object>` of the
//! root model, in file order, and add an instance for every build item (or
//! component) that reaches it; OrcaSlicer/BambuStudio make one object per
//! distinct build-item object, in build order, whose parts are the meshes its
//! components reach. Heights are taken after the first instance's transform,
//! over printed parts only (modifiers and negative volumes excluded).

mod model;
mod orca_rules;
mod package;
mod profile;
mod settings;
mod write;

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use glam::{DAffine3, DVec3};
use serde::{Deserialize, Serialize};

use crate::numbers::{fixed, trimmed};
use crate::{LayerStack, Mesh, Recipe, SliceParams};

pub use model::{parse_model, Content, ModelParseError, ModelPart};
pub use orca_rules::{check_orca_profile, OrcaChecked, OrcaObject, OrcaRuleError};
pub use package::{EntryInfo, Limits, Package};
pub use profile::{
    format_profile_text, parse_profile_text, profile_from_stack, slicer_layers, ProfileLine,
    ProfileParseError, SlicerModel,
};
pub use settings::{
    parse_json_config, parse_model_config, parse_prusa_config, ObjectConfig, Settings,
    SlicerLimits, VolumeConfig,
};
pub use write::{slicer_warnings, write_new_project_from_mesh, write_project, write_project_with};

/// PrusaSlicer's and SuperSlicer's profile entry.
pub const PRUSA_PROFILE: &str = "Metadata/Slic3r_PE_layer_heights_profile.txt";
/// OrcaSlicer's and BambuStudio's profile entry.
pub const ORCA_PROFILE: &str = "Metadata/layer_heights_profile.txt";
/// varilayer's own metadata: the recipe of each object's profile.
pub const VARILAYER_META: &str = "Metadata/varilayer.json";
const ROOT_MODEL: &str = "3D/3dmodel.model";
const MODEL_REL: &str = "http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel";
/// Deepest component nesting followed (PrusaSlicer stops at 10).
const MAX_DEPTH: usize = 32;

/// An error reading or writing a 3MF, naming the file, the entry and the place.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ThreeMfError {
    /// The file could not be opened or read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is not a zip archive.
    #[error("{path}: {detail}")]
    NotZip {
        /// The file.
        path: PathBuf,
        /// What was found.
        detail: String,
    },
    /// A zip-level problem with one entry.
    #[error("{path}: {entry}: {detail}")]
    Zip {
        /// The file.
        path: PathBuf,
        /// The entry.
        entry: String,
        /// What is wrong.
        detail: String,
    },
    /// An entry name that could escape a folder when extracted.
    #[error("{path}: entry \"{entry}\" {why}; refusing an archive with unsafe names")]
    UnsafeName {
        /// The file.
        path: PathBuf,
        /// The entry name as stored.
        entry: String,
        /// What makes it unsafe.
        why: &'static str,
    },
    /// An entry (or the archive) decompresses to more than the caps allow.
    #[error("{path}: {entry}: {what} exceeds the limit of {limit}; this looks like a zip bomb, not a 3MF project")]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// The entry.
        entry: String,
        /// The size found.
        what: String,
        /// The cap.
        limit: String,
    },
    /// The archive has no 3MF model part.
    #[error("{path}: no 3D model in the archive ({detail}); this zip is not a 3MF project")]
    NoModel {
        /// The file.
        path: PathBuf,
        /// What was looked for.
        detail: String,
    },
    /// Malformed XML or 3MF structure in an entry.
    #[error("{path}: {entry}: line {line}: {message}")]
    Xml {
        /// The file.
        path: PathBuf,
        /// The entry.
        entry: String,
        /// 1-based line (0 when unknown).
        line: usize,
        /// What is wrong and what to do.
        message: String,
    },
    /// A malformed existing layer-height profile.
    #[error("{path}: {entry}: line {line}: {message}")]
    Profile {
        /// The file.
        path: PathBuf,
        /// The entry.
        entry: String,
        /// 1-based line.
        line: usize,
        /// What is wrong and what to do.
        message: String,
    },
    /// A mesh file (STL/OBJ) given where a model was expected could not be read.
    #[error(transparent)]
    Mesh(#[from] crate::MeshError),
    /// The project holds no object, or more than one where one was needed.
    #[error("{path}: {message}")]
    Objects {
        /// The file.
        path: PathBuf,
        /// What was found and what to do.
        message: String,
    },
    /// A profile breaks a rule of the slicer that would read it, which would
    /// drop it without a word; nothing was written.
    #[error("{path}: object {index} ({name}): {rule}")]
    SlicerRule {
        /// The project.
        path: PathBuf,
        /// The object's 1-based slicer index.
        index: usize,
        /// The object's name.
        name: String,
        /// The rule and what to do.
        rule: Box<OrcaRuleError>,
    },
    /// The output could not be written (the input is untouched).
    #[error("{path}: cannot write: {detail}")]
    Write {
        /// The output file.
        path: PathBuf,
        /// What failed.
        detail: String,
    },
}

/// The slicer that wrote a project.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub enum SlicerKind {
    /// PrusaSlicer.
    PrusaSlicer,
    /// SuperSlicer.
    SuperSlicer,
    /// OrcaSlicer.
    OrcaSlicer,
    /// BambuStudio.
    BambuStudio,
    /// Another producer (the `Application` metadata), or none recorded.
    Other(Option<String>),
}

impl SlicerKind {
    /// The profile file this slicer reads.
    pub fn default_target(&self) -> SlicerTarget {
        match self {
            SlicerKind::OrcaSlicer | SlicerKind::BambuStudio => SlicerTarget::Orca,
            _ => SlicerTarget::Prusa,
        }
    }

    /// A short display name.
    pub fn label(&self) -> String {
        match self {
            SlicerKind::PrusaSlicer => "PrusaSlicer".into(),
            SlicerKind::SuperSlicer => "SuperSlicer".into(),
            SlicerKind::OrcaSlicer => "OrcaSlicer".into(),
            SlicerKind::BambuStudio => "BambuStudio".into(),
            SlicerKind::Other(Some(a)) => format!("other ({a})"),
            SlicerKind::Other(None) => "unknown (no Application metadata)".into(),
        }
    }
}

/// Which slicer family's profile file to write.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum SlicerTarget {
    /// PrusaSlicer and SuperSlicer (`Slic3r_PE_layer_heights_profile.txt`).
    Prusa,
    /// OrcaSlicer and BambuStudio (`layer_heights_profile.txt`).
    Orca,
    /// Both files.
    Both,
}

impl SlicerTarget {
    fn entries(self) -> &'static [&'static str] {
        match self {
            SlicerTarget::Prusa => &[PRUSA_PROFILE],
            SlicerTarget::Orca => &[ORCA_PROFILE],
            SlicerTarget::Both => &[PRUSA_PROFILE, ORCA_PROFILE],
        }
    }
}

/// One object as the slicer sees it.
#[derive(Clone, Debug, PartialEq)]
pub struct ProjectObject {
    /// 1-based index in the slicer's object list: the `object_id` of profiles.
    pub index: usize,
    /// The 3MF resource id of the object.
    pub resource_id: u32,
    /// The object's name (model config, `name` attribute, or `Object N`).
    pub name: String,
    /// Printed parts after the first instance's transform, dropped to z = 0.
    pub mesh: Mesh,
    /// The object's height: the profile's last z must equal it.
    pub height: f64,
    /// Number of instances (all share the first instance's profile).
    pub instances: usize,
    /// The existing layer-height profile for this object, if any.
    pub profile: Option<Vec<(f64, f64)>>,
    /// The recipe varilayer stored for this object, if any.
    pub recipe: Option<Recipe>,
}

/// An existing profile entry and what was found in it.
#[derive(Clone, Debug, PartialEq)]
pub struct ExistingProfile {
    /// The entry name.
    pub entry: String,
    /// Its lines, or why it is malformed.
    pub lines: Result<Vec<ProfileLine>, ProfileParseError>,
}

/// A project read from a 3MF.
#[derive(Clone, Debug)]
pub struct Project {
    /// The file.
    pub path: PathBuf,
    /// The slicer that wrote it.
    pub slicer: SlicerKind,
    /// The model's `Application` metadata.
    pub application: Option<String>,
    /// Objects in the slicer's order.
    pub objects: Vec<ProjectObject>,
    /// The print settings found (empty when the project carries none).
    pub settings: Settings,
    /// Existing profile entries.
    pub profiles: Vec<ExistingProfile>,
    /// Problems that are not fatal (objects without a mesh, unplaced objects).
    pub notes: Vec<String>,
    /// Bytes of model XML parsed (all parts).
    pub model_xml_bytes: usize,
    /// The archive's entries in order.
    pub entries: Vec<EntryInfo>,
}

impl Project {
    /// What BambuStudio/OrcaSlicer check a profile of this object against.
    pub fn orca_object(&self, object: &ProjectObject) -> OrcaObject {
        OrcaObject {
            height: object.height,
            limits: self.slicer_limits(),
            raft: self
                .settings
                .floats("raft_layers")
                .is_some_and(|r| r.iter().any(|&n| n > 0.0)),
        }
    }

    /// The profile file varilayer writes by default for this project.
    pub fn default_target(&self) -> SlicerTarget {
        self.slicer.default_target()
    }

    /// The slicer's layer limits from the project settings.
    pub fn slicer_limits(&self) -> Option<SlicerLimits> {
        self.settings.slicer_limits()
    }

    /// Finds objects by 1-based index or by name.
    pub fn select(&self, selector: &str) -> Vec<&ProjectObject> {
        if let Ok(n) = selector.parse::<usize>() {
            return self.objects.iter().filter(|o| o.index == n).collect();
        }
        self.objects.iter().filter(|o| o.name == selector).collect()
    }
}

/// What to write for one object.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectProfile {
    /// The object's 1-based slicer index.
    pub index: usize,
    /// The profile points ([`profile_from_stack`]).
    pub points: Vec<(f64, f64)>,
    /// The recipe to store in varilayer's metadata entry.
    pub recipe: Option<Recipe>,
}

/// Options of [`write_project_with`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WriteOptions {
    /// Replace an existing profile entry even if it is malformed (otherwise
    /// that is an error, so a damaged profile is reported, never lost silently).
    pub replace_malformed: bool,
}

#[derive(Debug, Default, Serialize, Deserialize)]
struct VarilayerMeta {
    version: u32,
    objects: Vec<MetaObject>,
}

#[derive(Debug, Serialize, Deserialize)]
struct MetaObject {
    object_id: usize,
    recipe: Recipe,
}

fn xml_err(path: &Path, entry: &str, e: ModelParseError) -> ThreeMfError {
    ThreeMfError::Xml {
        path: path.to_path_buf(),
        entry: entry.to_string(),
        line: e.line,
        message: e.message,
    }
}

/// Finds the root model part: the 3D-model relationship of `_rels/.rels`,
/// else PrusaSlicer's fixed name.
fn root_model_name(pkg: &mut Package) -> Result<String, ThreeMfError> {
    let path = pkg.path().to_path_buf();
    if let Some(rels) = pkg.read_text("_rels/.rels")? {
        let mut r = quick_xml::Reader::from_str(&rels);
        loop {
            match r.read_event() {
                Ok(quick_xml::events::Event::Empty(e)) | Ok(quick_xml::events::Event::Start(e))
                    if e.name().0.rsplit(':').next() == Some("Relationship") =>
                {
                    let mut target = None;
                    let mut ty = None;
                    for a in e.attributes().flatten() {
                        match a.key.0 {
                            "Target" => target = Some(a.value.to_string()),
                            "Type" => ty = Some(a.value.to_string()),
                            _ => {}
                        }
                    }
                    if ty.as_deref() == Some(MODEL_REL) {
                        if let Some(t) = target {
                            let name = t.trim_start_matches('/').to_string();
                            if pkg.find(&name).is_some() {
                                return Ok(name);
                            }
                            return Err(ThreeMfError::NoModel {
                                path,
                                detail: format!(
                                    "_rels/.rels points at {t}, which is not in the archive"
                                ),
                            });
                        }
                    }
                }
                Ok(quick_xml::events::Event::Eof) => break,
                Err(e) => {
                    return Err(ThreeMfError::Xml {
                        path,
                        entry: "_rels/.rels".into(),
                        line: 1 + rels.as_bytes()[..(r.error_position() as usize).min(rels.len())]
                            .iter()
                            .filter(|&&c| c == b'\n')
                            .count(),
                        message: format!("malformed XML: {e}"),
                    })
                }
                _ => {}
            }
        }
    }
    if pkg.find(ROOT_MODEL).is_some() {
        return Ok(ROOT_MODEL.to_string());
    }
    Err(ThreeMfError::NoModel {
        path,
        detail: "no 3D-model relationship in _rels/.rels and no 3D/3dmodel.model".into(),
    })
}

/// All model parts, keyed by normalised entry name, with the root's key.
struct Parts {
    root: String,
    parts: HashMap<String, (String, ModelPart)>,
}

/// The part a component or build item refers to: its `p:path` (production
/// extension), or else the part it is written in.
fn referenced_part(path: Option<&str>, current: &str) -> String {
    path.map_or_else(|| current.to_string(), part_key)
}

fn part_key(p: &str) -> String {
    p.trim_start_matches('/')
        .replace('\\', "/")
        .to_ascii_lowercase()
}

fn load_parts(pkg: &mut Package) -> Result<Parts, ThreeMfError> {
    let path = pkg.path().to_path_buf();
    let root = root_model_name(pkg)?;
    let mut parts = HashMap::new();
    let mut queue = vec![(root.clone(), None::<(String, usize)>)];
    while let Some((name, from)) = queue.pop() {
        let key = part_key(&name);
        if parts.contains_key(&key) {
            continue;
        }
        let Some(text) = pkg.read_text(&name)? else {
            let (entry, line) = from.unwrap_or_default();
            return Err(ThreeMfError::Xml {
                path,
                entry,
                line,
                message: format!(
                    "a component points at model part {name}, which is not in the archive"
                ),
            });
        };
        let stored = pkg.find(&name).unwrap_or(&name).to_string();
        let part = parse_model(&text).map_err(|e| xml_err(&path, &stored, e))?;
        let mut refs: Vec<(String, usize)> = Vec::new();
        for o in &part.objects {
            if let Content::Components(cs) = &o.content {
                refs.extend(
                    cs.iter()
                        .filter_map(|c| c.path.clone().map(|p| (p, c.line))),
                );
            }
        }
        refs.extend(
            part.build
                .iter()
                .filter_map(|b| b.path.clone().map(|p| (p, b.line))),
        );
        for (p, line) in refs {
            if !parts.contains_key(&part_key(&p)) {
                queue.push((
                    p.trim_start_matches('/').to_string(),
                    Some((stored.clone(), line)),
                ));
            }
        }
        parts.insert(key, (stored, part));
    }
    Ok(Parts {
        root: part_key(&root),
        parts,
    })
}

/// A mesh object reached through a chain of components.
struct Leaf {
    part: String,
    id: u32,
    transform: DAffine3,
}

impl Parts {
    fn root_part(&self) -> &ModelPart {
        &self.parts[&self.root].1
    }

    fn get(&self, part: &str, id: u32) -> Option<(&str, &model::ObjectRes)> {
        let (name, p) = self.parts.get(part)?;
        Some((name.as_str(), p.object(id)?))
    }

    /// Collects the mesh leaves under an object, following components
    /// (also across parts), rejecting cycles and dangling references.
    #[allow(clippy::too_many_arguments)]
    fn leaves(
        &self,
        path: &Path,
        part: &str,
        id: u32,
        transform: DAffine3,
        at: (&str, usize),
        visiting: &mut Vec<(String, u32)>,
        out: &mut Vec<Leaf>,
    ) -> Result<(), ThreeMfError> {
        let err = |message: String| ThreeMfError::Xml {
            path: path.to_path_buf(),
            entry: at.0.to_string(),
            line: at.1,
            message,
        };
        let Some((entry, obj)) = self.get(part, id) else {
            return Err(err(format!(
                "refers to object id {id}, which is not defined in {}; the project is damaged",
                self.parts.get(part).map(|p| p.0.as_str()).unwrap_or(part)
            )));
        };
        if visiting.iter().any(|(p, i)| p == part && *i == id) {
            return Err(err(format!(
                "object {id} contains itself through its components (a cycle); the project is damaged"
            )));
        }
        if visiting.len() >= MAX_DEPTH {
            return Err(err(format!(
                "components nest deeper than {MAX_DEPTH} levels"
            )));
        }
        match &obj.content {
            Content::Mesh { .. } => out.push(Leaf {
                part: part.to_string(),
                id,
                transform,
            }),
            Content::Components(cs) => {
                visiting.push((part.to_string(), id));
                for c in cs {
                    let p = referenced_part(c.path.as_deref(), part);
                    self.leaves(
                        path,
                        &p,
                        c.object_id,
                        transform * c.transform,
                        (entry, c.line),
                        visiting,
                        out,
                    )?;
                }
                visiting.pop();
            }
            Content::Empty { .. } => {}
        }
        Ok(())
    }
}

fn transformed(
    vertices: &[DVec3],
    triangles: &[[u32; 3]],
    t: &DAffine3,
    keep: impl Fn(usize) -> bool,
    out: &mut Mesh,
) {
    for (k, tri) in triangles.iter().enumerate() {
        if keep(k) {
            out.triangles
                .push(tri.map(|i| t.transform_point3(vertices[i as usize])));
        }
    }
}

fn detect_slicer(root: &ModelPart, prusa_cfg: Option<&Settings>) -> SlicerKind {
    let app = root.meta("Application").map(str::to_string);
    let a = app.as_deref().unwrap_or("").to_ascii_lowercase();
    let header = prusa_cfg
        .and_then(|s| s.header.as_deref())
        .unwrap_or("")
        .to_ascii_lowercase();
    if a.starts_with("superslicer") || header.contains("superslicer") {
        SlicerKind::SuperSlicer
    } else if a.starts_with("prusaslicer") || header.contains("prusaslicer") {
        SlicerKind::PrusaSlicer
    } else if a.starts_with("orcaslicer") {
        SlicerKind::OrcaSlicer
    } else if a.starts_with("bambustudio") || root.meta("BambuStudio:3mfVersion").is_some() {
        SlicerKind::BambuStudio
    } else if root.meta("slic3rpe:Version3mf").is_some() {
        SlicerKind::PrusaSlicer
    } else {
        SlicerKind::Other(app)
    }
}

/// Reads a 3MF project with the default [`Limits`].
pub fn read_project(path: &Path) -> Result<Project, ThreeMfError> {
    read_project_with(path, Limits::default())
}

/// Reads a 3MF project: objects as the detected slicer numbers them, their
/// meshes and heights, existing profiles, varilayer's recipes and settings.
pub fn read_project_with(path: &Path, limits: Limits) -> Result<Project, ThreeMfError> {
    let mut pkg = Package::open_with(path, limits)?;
    let parts = load_parts(&mut pkg)?;
    let model_xml_bytes = parts.parts.values().map(|(_, p)| p.xml_bytes).sum();

    // Settings: the detected slicer's own file first.
    let mut prusa_cfg = None;
    for name in ["Metadata/SuperSlicer.config", "Metadata/Slic3r_PE.config"] {
        if prusa_cfg.is_none() {
            if let Some(t) = pkg.read_text(name)? {
                let stored = pkg.find(name).unwrap_or(name).to_string();
                prusa_cfg = Some(parse_prusa_config(&t, &stored));
            }
        }
    }
    let root = parts.root_part();
    let slicer = detect_slicer(root, prusa_cfg.as_ref());
    let bambu_view = slicer.default_target() == SlicerTarget::Orca;
    let settings = if let Some(s) = prusa_cfg.filter(|_| !bambu_view) {
        s
    } else if let Some(t) = pkg.read_text("Metadata/project_settings.config")? {
        let stored = pkg
            .find("Metadata/project_settings.config")
            .unwrap_or("Metadata/project_settings.config")
            .to_string();
        parse_json_config(&t, &stored).map_err(|m| ThreeMfError::Xml {
            path: path.to_path_buf(),
            entry: stored.clone(),
            line: 0,
            message: m,
        })?
    } else {
        Settings::default()
    };
    let config_name = if bambu_view {
        "Metadata/model_settings.config"
    } else {
        "Metadata/Slic3r_PE_model.config"
    };
    let model_cfg = match pkg.read_text(config_name)? {
        Some(t) => parse_model_config(&t).map_err(|m| ThreeMfError::Xml {
            path: path.to_path_buf(),
            entry: config_name.into(),
            line: 0,
            message: m,
        })?,
        None => BTreeMap::new(),
    };

    let mut notes = Vec::new();
    for (name, p) in parts.parts.values() {
        for o in &p.objects {
            if let Content::Empty { reason } = &o.content {
                notes.push(format!(
                    "{name}: line {}: object {} has {reason}; nothing to slice, skipped",
                    o.line, o.id
                ));
            }
        }
    }
    let root_entry = parts.parts[&parts.root].0.clone();
    let mut objects = if bambu_view {
        bambu_objects(path, &parts, &root_entry, &model_cfg, &mut notes)?
    } else {
        prusa_objects(path, &parts, &root_entry, &model_cfg, &slicer, &mut notes)?
    };

    // Existing profiles, and varilayer's recipes.
    let mut profiles = Vec::new();
    for name in [PRUSA_PROFILE, ORCA_PROFILE] {
        if let Some(t) = pkg.read_text(name)? {
            profiles.push(ExistingProfile {
                entry: pkg.find(name).unwrap_or(name).to_string(),
                lines: parse_profile_text(&t),
            });
        }
    }
    let own = slicer.default_target().entries()[0];
    if let Some(ExistingProfile {
        lines: Ok(lines), ..
    }) = profiles.iter().find(|p| p.entry.eq_ignore_ascii_case(own))
    {
        for l in lines {
            match objects.iter_mut().find(|o| o.index == l.object_id) {
                Some(o) => o.profile = Some(l.points.clone()),
                None => notes.push(format!(
                    "{own}: a profile for object {} but the project has {} objects; the slicer ignores it",
                    l.object_id,
                    objects.len()
                )),
            }
        }
    }
    if let Some(t) = pkg.read_text(VARILAYER_META)? {
        match serde_json::from_str::<VarilayerMeta>(&t) {
            Ok(meta) => {
                for m in meta.objects {
                    if let Some(o) = objects.iter_mut().find(|o| o.index == m.object_id) {
                        o.recipe = Some(m.recipe);
                    }
                }
            }
            Err(e) => notes.push(format!(
                "{VARILAYER_META}: line {}: unreadable ({e}); it will be rewritten",
                e.line()
            )),
        }
    }
    Ok(Project {
        path: path.to_path_buf(),
        application: root.meta("Application").map(str::to_string),
        slicer,
        objects,
        settings,
        profiles,
        notes,
        model_xml_bytes,
        entries: pkg.entries().to_vec(),
    })
}

#[allow(clippy::too_many_arguments)]
fn finish_object(
    path: &Path,
    entry: &str,
    line: usize,
    index: usize,
    resource_id: u32,
    name: String,
    mut mesh: Mesh,
    instances: usize,
    check_bed: bool,
    notes: &mut Vec<String>,
) -> Result<Option<ProjectObject>, ThreeMfError> {
    if mesh.is_empty() {
        return Ok(None);
    }
    if let Err(problem) = mesh.validate() {
        // A flat label or a degenerate part: nothing to slice, not fatal.
        notes.push(format!(
            "{}: {entry}: line {line}: object {resource_id} ({name}): {problem}; skipped",
            path.display()
        ));
        return Ok(None);
    }
    if let Some(b) = mesh.bounds() {
        if check_bed && b.min.z.abs() > 1e-3 {
            notes.push(format!(
                "object {index} ({name}) sits {} mm {} the bed in the project; the slicer measures profiles from the bed, varilayer from the object's bottom: place it on the bed in the slicer and save again",
                fixed(b.min.z.abs(), 3),
                if b.min.z > 0.0 { "above" } else { "below" }
            ));
        }
    }
    mesh.drop_to_bed();
    let height = mesh.height();
    Ok(Some(ProjectObject {
        index,
        resource_id,
        name,
        mesh,
        height,
        instances,
        profile: None,
        recipe: None,
    }))
}

/// PrusaSlicer's view: one object per mesh `<object>` of the root part.
fn prusa_objects(
    path: &Path,
    parts: &Parts,
    root_entry: &str,
    cfg: &BTreeMap<u32, ObjectConfig>,
    slicer: &SlicerKind,
    notes: &mut Vec<String>,
) -> Result<Vec<ProjectObject>, ThreeMfError> {
    let root = parts.root_part();
    // Instances in build order: (object id, transform).
    let mut instances: HashMap<u32, Vec<DAffine3>> = HashMap::new();
    for item in &root.build {
        let p = referenced_part(item.path.as_deref(), &parts.root);
        let mut leaves = Vec::new();
        parts.leaves(
            path,
            &p,
            item.object_id,
            item.transform,
            (root_entry, item.line),
            &mut Vec::new(),
            &mut leaves,
        )?;
        for l in leaves {
            if l.part == parts.root {
                instances.entry(l.id).or_default().push(l.transform);
            } else {
                notes.push(format!(
                    "{root_entry}: line {}: the build item reaches a mesh in another model part (production extension), which PrusaSlicer does not load",
                    item.line
                ));
            }
        }
    }
    let mut out = Vec::new();
    let mut index = 0;
    for o in &root.objects {
        let Content::Mesh {
            vertices,
            triangles,
        } = &o.content
        else {
            continue;
        };
        if o.kind != "model" {
            notes.push(format!(
                "{root_entry}: line {}: object {} has type \"{}\"; PrusaSlicer only loads type \"model\", skipped",
                o.line, o.id, o.kind
            ));
            continue;
        }
        index += 1;
        let Some(inst) = instances.get(&o.id) else {
            notes.push(format!(
                "{root_entry}: line {}: object {} is not placed by any build item; PrusaSlicer drops it",
                o.line, o.id
            ));
            continue;
        };
        let conf = cfg.get(&o.id);
        let volumes: Vec<&VolumeConfig> =
            conf.map(|c| c.volumes.iter().collect()).unwrap_or_default();
        let keep = |k: usize| {
            volumes.iter().all(|v| {
                let inside = v.first_triangle.is_some_and(|f| k as u32 >= f)
                    && v.last_triangle.is_some_and(|l| k as u32 <= l);
                !inside || v.model_part
            })
        };
        let mut mesh = Mesh::default();
        transformed(vertices, triangles, &inst[0], keep, &mut mesh);
        let name = conf
            .and_then(|c| c.name.clone())
            .or_else(|| o.name.clone())
            .unwrap_or_else(|| format!("Object {index}"));
        if inst.len() > 1 && matches!(slicer, SlicerKind::Other(_)) {
            notes.push(format!(
                "object {index} ({name}) has {} instances in a file not written by PrusaSlicer; PrusaSlicer splits them into separate objects that keep the first instance's profile",
                inst.len()
            ));
        }
        let check_bed = !matches!(slicer, SlicerKind::Other(_));
        if let Some(obj) = finish_object(
            path,
            root_entry,
            o.line,
            index,
            o.id,
            name,
            mesh,
            inst.len(),
            check_bed,
            notes,
        )? {
            out.push(obj);
        }
    }
    Ok(out)
}

/// Orca/Bambu's view: one object per distinct build-item object, in build order.
fn bambu_objects(
    path: &Path,
    parts: &Parts,
    root_entry: &str,
    cfg: &BTreeMap<u32, ObjectConfig>,
    notes: &mut Vec<String>,
) -> Result<Vec<ProjectObject>, ThreeMfError> {
    let root = parts.root_part();
    let mut order: Vec<(String, u32, DAffine3, usize, usize)> = Vec::new();
    for item in &root.build {
        let p = referenced_part(item.path.as_deref(), &parts.root);
        match order
            .iter_mut()
            .find(|(q, id, ..)| *q == p && *id == item.object_id)
        {
            Some(o) => o.3 += 1,
            None => order.push((p, item.object_id, item.transform, 1, item.line)),
        }
    }
    let mut out = Vec::new();
    for (k, (p, id, transform, count, line)) in order.into_iter().enumerate() {
        let index = k + 1;
        let mut leaves = Vec::new();
        parts.leaves(
            path,
            &p,
            id,
            transform,
            (root_entry, line),
            &mut Vec::new(),
            &mut leaves,
        )?;
        let conf = cfg.get(&id);
        let mut mesh = Mesh::default();
        for l in &leaves {
            let (_, obj) = parts.get(&l.part, l.id).expect("leaves exist");
            let Content::Mesh {
                vertices,
                triangles,
            } = &obj.content
            else {
                continue;
            };
            let part_cfg = conf.and_then(|c| c.volumes.iter().find(|v| v.part_id == Some(l.id)));
            let printed = part_cfg.map_or(obj.kind == "model", |v| v.model_part);
            if printed {
                transformed(vertices, triangles, &l.transform, |_| true, &mut mesh);
            }
        }
        let (_, top) = parts.get(&p, id).expect("resolved above");
        let name = conf
            .and_then(|c| c.name.clone())
            .or_else(|| top.name.clone())
            .unwrap_or_else(|| format!("Object {index}"));
        if count > 1 && parts.root_part().meta("BambuStudio:3mfVersion").is_none() {
            notes.push(format!(
                "object {index} ({name}) has {count} instances in a file not written by BambuStudio/OrcaSlicer; they split it into separate objects"
            ));
        }
        if let Some(obj) = finish_object(
            path, root_entry, line, index, id, name, mesh, count, true, notes,
        )? {
            out.push(obj);
        }
    }
    Ok(out)
}

/// A model file for the commands that take one object: its mesh and, for a
/// 3MF project, the recipe varilayer stored for the object and the project's
/// settings.
#[derive(Clone, Debug)]
pub struct ModelFile {
    /// The mesh (a 3MF object in its first instance's frame).
    pub mesh: Mesh,
    /// The object's stored recipe (`Metadata/varilayer.json`).
    pub recipe: Option<Recipe>,
    /// The project's print settings; `None` for a mesh file.
    pub settings: Option<Settings>,
}

/// Reads a model for `layers`: STL and OBJ through [`crate::read_mesh`], a 3MF
/// with exactly one object as that object (in its first instance's frame).
pub fn load_model(path: &Path) -> Result<Mesh, ThreeMfError> {
    load_model_file(path).map(|m| m.mesh)
}

/// Reads a model file as [`load_model`] does, keeping a 3MF object's stored
/// recipe and the project's settings.
pub fn load_model_file(path: &Path) -> Result<ModelFile, ThreeMfError> {
    let mut magic = [0u8; 2];
    let is_zip = std::fs::File::open(path)
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut magic))
        .is_ok()
        && &magic == b"PK";
    if !is_zip {
        return Ok(ModelFile {
            mesh: crate::read_mesh(path)?,
            recipe: None,
            settings: None,
        });
    }
    let project = read_project(path)?;
    let message = match project.objects.len() {
        1 => {
            let obj = project.objects.into_iter().next().expect("one");
            return Ok(ModelFile {
                mesh: obj.mesh,
                recipe: obj.recipe,
                settings: Some(project.settings),
            });
        }
        0 => "the project has no object with a mesh".to_string(),
        n => format!(
            "the project has {n} objects ({}); `varilayer apply --object N|NAME` works per object",
            project
                .objects
                .iter()
                .map(|o| format!("{} {}", o.index, o.name))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    Err(ThreeMfError::Objects {
        path: path.to_path_buf(),
        message,
    })
}
