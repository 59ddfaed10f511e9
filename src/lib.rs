//! # varilayer
//!
//! Variable layer heights for FDM printing, after *Adaptive Slicing for the FDM
//! Process Revisited* (Wasserfall, Hendrich, Zhang, CASE 2017).
//!
//! Data flows one way — mesh → surface analysis → layer stack → height curve →
//! outputs — and each step is a module you can point at in the paper. I/O
//! lives only in the edge modules (`mesh`, `threemf`, `gcode`, `bgcode`,
//! `editor`); everything between is pure functions.
//!
//! | step | module | paper |
//! |---|---|---|
//! | mesh in (STL, OBJ) | [`mesh`] | — |
//! | surface analysis: z-span, \|n_z\|, area per facet | [`stack::surface`] | II, IV, V (pre-sorting) |
//! | metrics: volumetric error + Q, cusp, roughness | [`stack::metric`] | eq. 1-8 |
//! | accelerated adaptive slicing | [`stack::slicing`] | V, Fig. 6 |
//! | the layer stack and its bound check | [`stack`] | — |
//! | flat faces on layer tops | [`flats`] | — |
//! | B-spline height curve, smoothing | [`curve`] | VI-A |
//! | quadratic, linear and Gaussian edits | [`curve::edit`] | VI, Fig. 9 |
//! | Z gradation | [`curve::grade`](mod@curve::grade) | VI-B |
//! | recipe: parameters + edits → stack | [`recipe`] | — |
//! | budget mode: least error for N layers or a print time | [`budget`] | eq. 3 |
//! | report: error, bound, time against uniform | [`report`] | eq. 1-3 |
//! | cross-sections and the print-time model | [`section`], [`print_time`] | VII |
//! | plot (Fig. 9 right panel) | [`plot`] | Fig. 9 |
//! | 3MF projects in and out | [`threemf`] | — |
//! | G-code regrading, slicer hook | [`gcode`] | VI-B applied to G-code |
//! | binary G-code | [`bgcode`] | — |
//! | the interactive editor's server | [`editor`] | VI, Fig. 9 |
//!
//! The crate root keeps the entry points most programs start from: read a
//! mesh or a project, make a stack from a recipe, report it, write it.
//!
//! ```
//! use varilayer::{adaptive_stack, shapes, Metric, SliceParams, Surface};
//! let mesh = shapes::cone(45.0, 10.0, 64);
//! let surface = Surface::new(&mesh);
//! let stack = adaptive_stack(&surface, &Metric::Volumetric { quality: 0.5 }, &SliceParams::default());
//! assert!((stack.top() - 10.0).abs() < 1e-9);
//! ```

#![warn(missing_docs)]

pub mod mesh;
pub mod stack;

pub mod flats;

pub mod curve;
pub mod recipe;

pub mod budget;
pub mod print_time;
pub mod report;
pub mod section;

pub mod plot;

pub mod bgcode;
pub mod editor;
pub mod gcode;
pub mod threemf;

pub mod numbers;
pub mod shapes;

mod cores;
mod memory;

pub use gcode::regrade_file;
pub use mesh::{read_mesh, read_surface, Mesh};
pub use recipe::{build_stack_for_mesh, Recipe};
pub use report::stack_report;
pub use stack::{adaptive_stack, LayerStack, Metric, SliceParams, Surface};
pub use threemf::{load_model_file, read_project, write_project};

/// The README's and the guides' code blocks: Rust ones run as doctests, so
/// an example in the docs cannot stop compiling or stop being true (the shell
/// ones run in the integration tests).
#[cfg(doctest)]
mod guides {
    macro_rules! guide {
        ($($name:ident = $file:literal),* $(,)?) => {
            $(#[doc = include_str!(concat!("../", $file))] struct $name;)*
        };
    }
    guide! {
        Readme = "README.md", Batch = "docs/batch.md", Cli = "docs/cli.md", Cura = "docs/cura.md",
        Developers = "docs/developers.md", Editor = "docs/editor.md", Formats = "docs/formats.md",
        Limits = "docs/limits.md", Method = "docs/method.md", Octoprint = "docs/octoprint.md",
        Orca = "docs/orcaslicer-bambustudio.md", PrintTime = "docs/print-time.md",
        Prusa = "docs/prusaslicer.md", Speed = "docs/speed.md", Troubleshooting = "docs/troubleshooting.md",
    }
}
