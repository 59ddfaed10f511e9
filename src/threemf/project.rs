//! A project as its slicer sees it: the slicer, its objects, settings,
//! existing profiles and varilayer's recipes; and the one-object model file
//! the single-model commands take.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::model::{Content, ModelPart};
use super::objects::{bambu_objects, prusa_objects};
use super::orca_rules::OrcaObject;
use super::package::{is_zip_file, EntryInfo, Limits, Package};
use super::parts::load_parts;
use super::profile::{parse_profile_text, ProfileLine, ProfileParseError};
use super::settings::{
    parse_json_config, parse_model_config, parse_prusa_config, Settings, SlicerLimits,
};
use super::{ThreeMfError, ORCA_PROFILE, PRUSA_PROFILE, VARILAYER_META};
use crate::mesh::Mesh;
use crate::recipe::Recipe;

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
    pub(super) fn entries(self) -> &'static [&'static str] {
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
    /// The profile points ([`super::profile_from_stack`]).
    pub points: Vec<(f64, f64)>,
    /// The recipe to store in varilayer's metadata entry.
    pub recipe: Option<Recipe>,
}

/// Options of [`super::write_project_with`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WriteOptions {
    /// Replace an existing profile entry even if it is malformed (otherwise
    /// that is an error, so a damaged profile is reported, never lost silently).
    pub replace_malformed: bool,
}

#[derive(Debug, Default, Serialize, Deserialize)]
pub(super) struct VarilayerMeta {
    pub(super) version: u32,
    pub(super) objects: Vec<MetaObject>,
}

#[derive(Debug, Serialize, Deserialize)]
pub(super) struct MetaObject {
    pub(super) object_id: usize,
    pub(super) recipe: Recipe,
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

/// Reads a model for `layers`: STL and OBJ through [`crate::mesh::read_mesh`], a 3MF
/// with exactly one object as that object (in its first instance's frame).
pub fn load_model(path: &Path) -> Result<Mesh, ThreeMfError> {
    load_model_file(path).map(|m| m.mesh)
}

/// Reads a model file as [`load_model`] does, keeping a 3MF object's stored
/// recipe and the project's settings.
pub fn load_model_file(path: &Path) -> Result<ModelFile, ThreeMfError> {
    if !is_zip_file(path) {
        return Ok(ModelFile {
            mesh: crate::mesh::read_mesh(path)?,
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
