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
mod metric;
pub mod numbers;
mod recipe;
pub mod shapes;
mod slicing;
mod stack;
mod surface;

pub use mesh::{
    detect_format, parse_mesh, read_mesh, write_binary_stl, Bounds, Mesh, MeshError, MeshFormat,
    MeshProblem,
};
pub use metric::{volumetric_delta, volumetric_error, HeightLimits, Metric, C_R, P_R};
pub use recipe::{Edit, Recipe};
pub use slicing::{adaptive_stack, uniform_stack, SliceParams};
pub use stack::{allowed_height, violations, LayerStack, Violations, TOUCH_EPS};
pub use surface::{Facet, Surface};
