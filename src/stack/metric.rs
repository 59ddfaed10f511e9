//! The error metrics that turn a facet's slope into a largest allowed layer
//! height (paper sections II and IV).
//!
//! All three sit behind one interface, [`Metric::limit`]: given `|n_z|` (the z
//! component of the facet's unit normal, `sin θ` in the paper, 0 for a vertical
//! wall and 1 for a horizontal face) it returns the largest layer height the
//! metric allows, before clamping to the printer's `[h_min, h_max]`.
//!
//! ## The quality Q (eq. 5-7)
//! In the paper **Q = 0 is the finest stack** (every layer `h_min`) and **Q = 1
//! the coarsest** (every layer `h_max`). Slic3r 1.3 shows the same value as a
//! percentage with the opposite direction, "100 % = highest quality"
//! (`quality_factor = 1 - percent/100` in its `SlicingAdaptive.cpp`), so
//! Slic3r's `adaptive_slicing_quality = 75%` is `Q = 0.25` here.
//! PrusaSlicer's "Quality / Speed" slider runs in the paper's direction
//! (0 = quality) but uses a different formula.
//!
//! ```
//! use varilayer::stack::metric::{volumetric_error, HeightLimits, Metric};
//! let limits = HeightLimits { min: 0.1, max: 0.3 };
//! let q = Metric::Volumetric { quality: 0.5 };
//! // A vertical wall (|n_z| = 0) may take the thickest layer, a flat-ish
//! // slope only what its error bound allows (eq. 3-8).
//! assert_eq!(limits.clamp(q.limit(0.0, &limits)), 0.3);
//! let h = limits.clamp(q.limit(0.9, &limits));
//! assert!(h < 0.3 && h >= 0.1);
//! assert!(volumetric_error(0.9, h) <= volumetric_error(0.9, 0.3));
//! ```

use serde::{Deserialize, Serialize};

/// The roughness constant `C_r = (8 − π) / (8·P_r)` of eq. 8 with `P_r = 3.3`.
pub const C_R: f64 = (8.0 - std::f64::consts::PI) / (8.0 * P_R);

/// The measured ratio layer height / profile height of an extruded thread (section IV-A).
pub const P_R: f64 = 3.3;

/// The constant of the roughness limit, eq. 2 (`h = R_a cos θ / 70.82`, `R_a` in µm, h in mm).
pub const ROUGHNESS_CONST: f64 = 70.82;

/// The printer's layer-height range.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeightLimits {
    /// Thinnest printable layer, mm.
    pub min: f64,
    /// Thickest printable layer, mm.
    pub max: f64,
}

impl HeightLimits {
    /// Creates the limits, checking `0 < min <= max`.
    pub fn new(min: f64, max: f64) -> Result<Self, String> {
        if !(min.is_finite() && max.is_finite()) || min <= 0.0 {
            return Err(format!(
                "minimum layer height {min} must be a positive number of mm"
            ));
        }
        if min > max {
            return Err(format!(
                "minimum layer height {min} is larger than the maximum {max}; swap them"
            ));
        }
        Ok(HeightLimits { min, max })
    }

    /// Clamps a height into the range.
    pub fn clamp(&self, h: f64) -> f64 {
        h.clamp(self.min, self.max)
    }
}

/// An error metric with its control parameter.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "metric", rename_all = "lowercase")]
pub enum Metric {
    /// The paper's volumetric error Δ (eq. 3), controlled by the quality Q ∈ [0, 1] (eq. 7).
    Volumetric {
        /// Quality, 0 = finest, 1 = coarsest.
        quality: f64,
    },
    /// Cusp height (eq. 1), `h = C_max / |n_z|`.
    Cusp {
        /// Largest allowed cusp, mm.
        c_max: f64,
    },
    /// Surface roughness (eq. 2), `h = R_a · cos θ / 70.82`.
    Roughness {
        /// Largest allowed roughness R_a, µm.
        ra_um: f64,
    },
}

impl Metric {
    /// Checks the control parameter (Q in [0, 1], positive cusp and roughness).
    pub fn validate(&self) -> Result<(), String> {
        match *self {
            Metric::Volumetric { quality } if !(0.0..=1.0).contains(&quality) => Err(format!(
                "quality {quality} is outside [0, 1] (0 = finest layers, 1 = coarsest)"
            )),
            Metric::Cusp { c_max } if !(c_max > 0.0 && c_max.is_finite()) => Err(format!(
                "cusp height {c_max} must be a positive number of mm"
            )),
            Metric::Roughness { ra_um } if !(ra_um > 0.0 && ra_um.is_finite()) => {
                Err(format!("roughness {ra_um} must be a positive number of µm"))
            }
            _ => Ok(()),
        }
    }

    /// The largest layer height this metric allows on a facet with the given
    /// `|n_z|` (unclamped; `f64::INFINITY` where the metric sets no limit).
    #[inline]
    pub fn limit(&self, n_z_abs: f64, limits: &HeightLimits) -> f64 {
        let nz = n_z_abs.clamp(0.0, 1.0);
        match *self {
            Metric::Volumetric { quality } => {
                volumetric_delta(quality, limits) / (nz / 2.0 + C_R) // eq. 4
            }
            Metric::Cusp { c_max } => {
                if nz > 0.0 {
                    c_max / nz // eq. 1
                } else {
                    f64::INFINITY
                }
            }
            Metric::Roughness { ra_um } => {
                let cos_theta = (1.0 - nz * nz).max(0.0).sqrt();
                ra_um * cos_theta / ROUGHNESS_CONST // eq. 2
            }
        }
    }
}

/// The scaled quality `Q_s` of eq. 7: the allowed volumetric error Δ for `Q`,
/// between `Δ_min = C_r·h_min` (eq. 5) and `Δ_max = h_max/2 + C_r·h_max` (eq. 6).
pub fn volumetric_delta(quality: f64, limits: &HeightLimits) -> f64 {
    let d_min = C_R * limits.min;
    let d_max = limits.max / 2.0 + C_R * limits.max;
    quality * (d_max - d_min) + d_min
}

/// The volumetric error Δ of eq. 3 for a layer of height `h` on a facet with `|n_z|`.
pub fn volumetric_error(n_z_abs: f64, h: f64) -> f64 {
    (n_z_abs / 2.0 + C_R) * h
}

#[cfg(test)]
mod tests {
    use super::*;

    const L: HeightLimits = HeightLimits { min: 0.1, max: 0.3 };

    #[test]
    fn c_r_matches_the_paper() {
        assert!((C_R - 0.18403).abs() < 5e-6, "{C_R}");
    }

    #[test]
    fn q_endpoints_reach_the_printer_limits() {
        // Q = 0 on a vertical wall gives exactly h_min (eq. 5), Q = 1 on a
        // horizontal face exactly h_max (eq. 6).
        let fine = Metric::Volumetric { quality: 0.0 };
        let coarse = Metric::Volumetric { quality: 1.0 };
        assert!((fine.limit(0.0, &L) - 0.1).abs() < 1e-15);
        assert!((coarse.limit(1.0, &L) - 0.3).abs() < 1e-15);
        // Finer for steeper-to-horizontal faces, monotone in |n_z|.
        let mid = Metric::Volumetric { quality: 0.5 };
        let mut prev = f64::INFINITY;
        for i in 0..=100 {
            let h = mid.limit(i as f64 / 100.0, &L);
            assert!(h < prev);
            prev = h;
        }
    }

    #[test]
    fn eq4_inverts_eq3() {
        let m = Metric::Volumetric { quality: 0.37 };
        for i in 0..=20 {
            let nz = i as f64 / 20.0;
            let h = m.limit(nz, &L);
            let delta = volumetric_error(nz, h);
            assert!((delta - volumetric_delta(0.37, &L)).abs() < 1e-14);
        }
    }

    #[test]
    fn cusp_and_roughness() {
        let c = Metric::Cusp { c_max: 0.05 };
        assert_eq!(c.limit(0.0, &L), f64::INFINITY);
        assert!((c.limit(0.5, &L) - 0.1).abs() < 1e-15);
        let r = Metric::Roughness { ra_um: 21.246 };
        assert!((r.limit(0.0, &L) - 0.3).abs() < 1e-12);
        assert!(r.limit(1.0, &L).abs() < 1e-15);
        let nz = 0.6f64;
        assert!((r.limit(nz, &L) - 21.246 * 0.8 / 70.82).abs() < 1e-12);
    }

    #[test]
    fn validation() {
        assert!(Metric::Volumetric { quality: 1.1 }.validate().is_err());
        assert!(Metric::Volumetric { quality: -0.1 }.validate().is_err());
        assert!(Metric::Cusp { c_max: 0.0 }.validate().is_err());
        assert!(HeightLimits::new(0.3, 0.1).is_err());
        assert!(HeightLimits::new(0.0, 0.1).is_err());
    }
}
