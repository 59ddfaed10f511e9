//! How a stack was made: the parameters and the user's edits, stored in a 3MF
//! as varilayer's own metadata entry so `apply` can reproduce the profile and
//! stack new edits on the old ones.

use serde::{Deserialize, Serialize};

use crate::metric::Metric;
use crate::slicing::SliceParams;

/// A user edit of the height curve (paper section VI, Fig. 9).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Edit {
    /// Quadratic modifier (left-drag): `h_i += (t − h_i)·max(0, 1 − ((z_i − z)/r)²)`.
    Quadratic {
        /// Centre z, mm.
        z: f64,
        /// Radius r, mm.
        r: f64,
        /// Target height t, mm.
        h: f64,
    },
    /// Linear modifier (right-drag): every point in `[from, to)` set to `h`.
    Linear {
        /// Range start z, mm.
        from: f64,
        /// Range end z (exclusive), mm.
        to: f64,
        /// Target height, mm.
        h: f64,
    },
}

/// Everything needed to recompute one object's stack.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Recipe {
    /// The metric for adaptive stacks; `None` with `uniform`.
    pub metric: Option<Metric>,
    /// Uniform layer height instead of adaptive, mm.
    pub uniform: Option<f64>,
    /// Printer limits and first layer.
    pub params: SliceParams,
    /// Spline smoothing strength (0 = interpolate the stack as is).
    #[serde(default)]
    pub smoothing: f64,
    /// Smoothing may only lower heights where it would exceed the bound.
    #[serde(default)]
    pub keep_bound: bool,
    /// Printer Z step for gradation, mm.
    #[serde(default)]
    pub z_step: Option<f64>,
    /// Edits in the order they apply.
    #[serde(default)]
    pub edits: Vec<Edit>,
}
