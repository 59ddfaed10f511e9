//! # varilayer
//!
//! Variable layer heights for FDM printing, after *Adaptive Slicing for the FDM
//! Process Revisited* (Wasserfall, Hendrich, Zhang, CASE 2017).
//!
//! Data flows one way, and each step is a module you can point at in the paper:
//!
//! | step | module | paper |
//! |---|---|---|
//! | mesh in (STL, OBJ) | [`read_mesh`] (`mesh`) | — |
//! | surface analysis: z-span, \|n_z\|, area per facet | [`Surface`] (`surface`) | II, IV, V (pre-sorting) |
//! | metrics: volumetric error + Q, cusp, roughness | [`Metric`] (`metric`) | eq. 1-8 |
//! | accelerated adaptive slicing | [`adaptive_stack`] (`slicing`) | V, Fig. 6 |
//! | the layer stack and its bound check | [`LayerStack`], [`violations`] (`stack`) | — |
//!
//! ```
//! use varilayer::{adaptive_stack, shapes, Metric, SliceParams, Surface};
//! let mesh = shapes::cone(45.0, 10.0, 64);
//! let surface = Surface::new(&mesh);
//! let stack = adaptive_stack(&surface, &Metric::Volumetric { quality: 0.5 }, &SliceParams::default());
//! assert!((stack.top() - 10.0).abs() < 1e-9);
//! ```

// Binary G-code (.bgcode) reading and writing.
mod bgcode;
pub use bgcode::{
    is_bgcode, map_gcode, read_bgcode, BgCode, BgcodeError, Block, BlockKind, ChecksumType,
    Compression, GcodeEncoding,
};

mod mesh;
// Stack report and budget mode (issue 7).
mod budget;
mod metric;
pub mod numbers;
mod recipe;
mod report;
pub mod shapes;
mod slicing;
mod stack;
mod surface;
// 3MF projects (issue 3): read slicer projects, write layer-height profiles.
mod threemf;

pub use mesh::{
    detect_format, parse_mesh, read_mesh, write_binary_stl, Bounds, Mesh, MeshError, MeshFormat,
    MeshProblem,
};
pub use metric::{volumetric_delta, volumetric_error, HeightLimits, Metric, C_R, P_R};
pub use recipe::{Edit, Recipe};
pub use slicing::{adaptive_stack, uniform_stack, SliceParams};
pub use stack::{allowed_height, violations, LayerStack, Violations, TOUCH_EPS};
pub use surface::{Facet, Surface};
pub use threemf::{
    format_profile_text, load_model, parse_profile_text, profile_from_stack, read_project,
    read_project_with, slicer_layers, slicer_warnings, write_new_project_from_mesh, write_project,
    write_project_with, ExistingProfile, Limits, ObjectProfile, ProfileLine, Project,
    ProjectObject, Settings, SlicerKind, SlicerLimits, SlicerModel, SlicerTarget, ThreeMfError,
    WriteOptions, ORCA_PROFILE, PRUSA_PROFILE, VARILAYER_META,
};

// Height curve, edits, gradation, plot (issue 4, paper section VI).
mod curve;
mod edit;
mod grade;
mod plot;
pub use curve::{layers_from_curve, BoundCap, CurveError, HeightCurve};
pub use edit::{apply_to_points, parse_edit, parse_edits_json, read_edits_file, EditError};
pub use grade::{grade, grade_with, graded_limits, GradeError};
pub use plot::{plot_svg, silhouette, PlotInput, Silhouette};
pub use recipe::{build, build_stack, Build, RecipeError};

// G-code regrading (issue 5) and the Slic3r-family post-processing hook (issue 6).
mod gcode;
pub use gcode::{
    gcode_layers, is_hook_run, options_from_env, regrade_bytes, regrade_file, write_atomically,
    EModeRule, GcodeError, GcodeLayer, HookEnv, LayerMarker, RegradeOptions, RegradeSummary,
    BGCODE_MAGIC, MAX_LINE,
};

// Stack report and budget mode (issue 7).
pub use budget::{
    budget_layer_count, budget_stack, exact_budget_stack, fewest_layers_stack, fixed_runs,
    greedy_lattice_stack, BudgetError, FixedRun, Lattice, DEFAULT_LATTICE,
};
pub use report::{
    stack_figures, stack_report, uniform_with_count, AreaProfile, ErrorFacet, ErrorSurface,
    ReportError, StackFigures, StackReport, HORIZONTAL_EPS,
};
