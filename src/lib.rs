//! # varilayer
//!
//! Variable layer heights for FDM printing, after *Adaptive Slicing for the FDM
//! Process Revisited* (Wasserfall, Hendrich, Zhang, CASE 2017).
//!
//! Data flows one way — mesh → surface analysis → layer stack → height curve →
//! outputs — and each step is a module you can point at in the paper. I/O
//! lives only in the edge modules (`mesh`, `threemf`, `gcode`, `bgcode`);
//! everything between is pure functions.
//!
//! | step | module | paper |
//! |---|---|---|
//! | mesh in (STL, OBJ) | `mesh`: [`read_mesh`] | — |
//! | 3MF projects in and out | `threemf`: [`read_project`], [`write_project`], [`load_model`] | — |
//! | surface analysis: z-span, \|n_z\|, area per facet | `surface`: [`Surface`] | II, IV, V (pre-sorting) |
//! | metrics: volumetric error + Q, cusp, roughness | `metric`: [`Metric`] | eq. 1-8 |
//! | accelerated adaptive slicing | `slicing`: [`adaptive_stack`] | V, Fig. 6 |
//! | flat faces on layer tops | [`flats`] | — |
//! | the layer stack and its bound check | `stack`: [`LayerStack`], [`violations`] | — |
//! | B-spline height curve, smoothing | `curve`: [`HeightCurve`] | VI-A |
//! | quadratic and linear edits | `edit`: [`Edit`] | VI, Fig. 9 |
//! | Z gradation | `grade`: [`grade`] | VI-B |
//! | recipe: parameters + edits → stack | `recipe`: [`Recipe`], [`build_stack_for_mesh`] | — |
//! | report and budget mode (least error for N layers) | `report`, `budget`: [`stack_report`], [`budget_stack`] | eq. 3 |
//! | plot (Fig. 9 right panel) | `plot`: [`plot_svg`] | Fig. 9 |
//! | G-code regrading, slicer hook | `gcode`: [`regrade_file`] | VI-B applied to G-code |
//! | binary G-code | `bgcode`: [`read_bgcode`], [`map_gcode`] | — |
//!
//! ```
//! use varilayer::{adaptive_stack, shapes, Metric, SliceParams, Surface};
//! let mesh = shapes::cone(45.0, 10.0, 64);
//! let surface = Surface::new(&mesh);
//! let stack = adaptive_stack(&surface, &Metric::Volumetric { quality: 0.5 }, &SliceParams::default());
//! assert!((stack.top() - 10.0).abs() < 1e-9);
//! ```

#![warn(missing_docs)]

// Core: mesh → surface → metric → stack.
mod mesh;
mod metric;
mod slicing;
mod stack;
mod surface;
pub use mesh::{
    detect_format, parse_mesh, read_mesh, read_surface, write_binary_stl, Bounds, Mesh, MeshError,
    MeshFormat, MeshProblem,
};
pub use metric::{volumetric_delta, volumetric_error, HeightLimits, Metric, C_R, P_R};
pub use slicing::{adaptive_stack, adaptive_stack_through, uniform_stack, SliceParams};
pub use stack::{
    allowed_height, limit_breaks, violations, LayerStack, LimitBreaks, Violations, TOUCH_EPS,
};
pub use surface::{Facet, Surface};

// Flat faces and the layer tops that reproduce them.
pub mod flats;

// Shared helpers: number printing, generated meshes.
pub mod numbers;
pub mod shapes;

// Height curve, edits, gradation, plot, recipes (paper section VI).
mod curve;
mod edit;
mod grade;
mod plot;
mod recipe;
pub use curve::{layers_from_curve, BoundCap, CurveError, HeightCurve};
pub use edit::{apply_to_points, parse_edit, parse_edits_json, read_edits_file, EditError};
pub use grade::{grade, grade_with, graded_limits, GradeError};
pub use plot::{plot_svg, silhouette, PlotInput, Silhouette};
pub use recipe::{
    build, build_stack, build_stack_for_mesh, Budget, Build, Edit, Recipe, RecipeError,
};

// Stack report and budget mode.
mod budget;
mod report;
pub use budget::{
    budget_layer_count, budget_stack, exact_budget_stack, fewest_layers_stack, fixed_runs,
    greedy_lattice_stack, time_budget_stack, BudgetError, FixedRun, Lattice, DEFAULT_LATTICE,
};
pub use report::{
    stack_figures, stack_report, uniform_with_count, AreaProfile, ErrorFacet, ErrorSurface,
    ReportError, StackFigures, StackReport, HORIZONTAL_EPS,
};

// The interactive layer editor: a local web page and its server (paper Fig. 9).
pub mod editor;
// Cross-sections and the print-time model.
mod print_time;
mod section;
pub use print_time::*;
pub use section::{
    loop_stats, sections_at, sections_with_tolerance, stack_sections, LoopStats, Section, Sections,
    GAP_TOLERANCE,
};

// 3MF projects: read slicer projects, write layer-height profiles.
mod threemf;
pub use threemf::{check_orca_profile, OrcaChecked, OrcaObject, OrcaRuleError};
pub use threemf::{
    format_profile_text, load_model, load_model_file, parse_model, parse_profile_text,
    profile_from_stack, read_project, read_project_with, slicer_layers, slicer_warnings,
    write_new_project_from_mesh, write_project, write_project_with, EntryInfo, ExistingProfile,
    Limits, ModelFile, ObjectProfile, Package, ProfileLine, Project, ProjectObject, Settings,
    SlicerKind, SlicerLimits, SlicerModel, SlicerTarget, ThreeMfError, WriteOptions, ORCA_PROFILE,
    PRUSA_PROFILE, VARILAYER_META,
};

// G-code regrading and the Slic3r-family post-processing hook.
mod gcode;
pub use gcode::{
    gcode_layers, is_hook_run, options_from_env, regrade_bytes, regrade_file, write_atomically,
    EModeRule, GcodeError, GcodeLayer, HookEnv, LayerMarker, RegradeOptions, RegradeSummary,
    BGCODE_MAGIC, MAX_LINE,
};

// Binary G-code (.bgcode).
mod bgcode;
pub use bgcode::{
    is_bgcode, map_gcode, read_bgcode, BgCode, BgcodeError, Block, BlockKind, ChecksumType,
    Compression, GcodeEncoding,
};
