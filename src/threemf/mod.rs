//! 3MF projects of the mainstream slicers: read the objects (as the slicer
//! numbers and places them), the settings and existing layer-height profiles;
//! write a profile per object that the slicer loads as if painted in its
//! variable-layer-height tool, copying every other entry byte for byte.
//!
//! | piece | module |
//! |---|---|
//! | errors with file, entry and place | `error` |
//! | zip pass-through, caps, atomic write | `package` |
//! | streaming model XML (objects, components, build, unit, `p:path`) | `model` |
//! | model parts and the component graph | `parts` |
//! | the slicers' object numbering | `objects` |
//! | the project read, and one-object model files | `project` |
//! | slicer settings and model configs | `settings` |
//! | profile text and the stack → profile encoding | `profile` |
//! | OrcaSlicer/BambuStudio profile rules | `orca_rules` |
//! | writing profiles and recipes | `write` |
//!
//! Object numbering follows each slicer's loader (`3mf.cpp`, `bbs_3mf.cpp`):
//! PrusaSlicer/SuperSlicer make one object per mesh-carrying `<object>` of the
//! root model, in file order, and add an instance for every build item (or
//! component) that reaches it; OrcaSlicer/BambuStudio make one object per
//! distinct build-item object, in build order, whose parts are the meshes its
//! components reach. Heights are taken after the first instance's transform,
//! over printed parts only (modifiers and negative volumes excluded).
//!
//! ```
//! use varilayer::recipe::build_stack_for_mesh;
//! use varilayer::threemf::{profile_from_stack, read_project, write_new_project_from_mesh};
//! use varilayer::{shapes, Metric, Recipe, SliceParams};
//! let dir = std::env::temp_dir().join(format!("varilayer-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir).unwrap();
//! let path = dir.join("cone.3mf");
//! let mesh = shapes::cone(45.0, 10.0, 64);
//! let recipe = Recipe::adaptive(Metric::Volumetric { quality: 0.5 }, SliceParams::default());
//! let stack = build_stack_for_mesh(&mesh, &recipe).unwrap();
//! write_new_project_from_mesh(&mesh, "cone", &path, &profile_from_stack(&stack), &recipe.params, Some(&recipe)).unwrap();
//! // PrusaSlicer's view of the project: one object with the profile and the recipe.
//! let project = read_project(&path).unwrap();
//! assert_eq!(project.objects.len(), 1);
//! assert_eq!(project.objects[0].recipe.as_ref(), Some(&recipe));
//! assert!(project.objects[0].profile.is_some());
//! std::fs::remove_dir_all(&dir).unwrap();
//! ```

mod error;
mod model;
mod objects;
mod orca_rules;
mod package;
mod parts;
mod profile;
mod project;
mod settings;
mod write;

pub use error::ThreeMfError;
pub use project::{
    load_model, load_model_file, read_project, read_project_with, ExistingProfile, ModelFile,
    ObjectProfile, Project, ProjectObject, SlicerKind, SlicerTarget, WriteOptions,
};

pub use model::{parse_model, Content, ModelParseError, ModelPart};
pub use orca_rules::{check_orca_profile, OrcaChecked, OrcaObject, OrcaRuleError};
pub use package::{is_zip_file, EntryInfo, Limits, Package};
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
