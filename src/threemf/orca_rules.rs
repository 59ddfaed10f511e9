//! The rules BambuStudio's engine applies to a layer-height profile before it
//! slices with it (OrcaSlicer shares the code: `PrintObject::
//! update_layer_height_profile` and the 3MF loader). A profile that breaks one
//! is dropped without a word and the object is printed with uniform layers, so
//! varilayer checks every Orca/Bambu profile before writing it: it fixes what
//! can be fixed (and says so) and refuses the rest, naming the rule.
//!
//! | rule | engine | varilayer |
//! |---|---|---|
//! | more than 4 values | loader drops the line | pads a 2-point profile with its midpoint |
//! | last z = object height (±0.001 mm) | profile cleared | refuses |
//! | every height within min/max layer height (±1e-4 mm) | profile cleared | clamps, with a warning |
//! | first height = first-layer height (exactly, no raft) | profile replaced | refuses |

use crate::numbers::{fixed, trimmed};

use super::SlicerLimits;

/// The engine's tolerance on the last z (`> 1e-3` clears the profile).
pub const TOP_TOLERANCE: f64 = 1e-3;
/// The engine's tolerance on the height limits (libslic3r's `EPSILON`).
pub const LIMIT_TOLERANCE: f64 = 1e-4;

/// What the engine knows about the object and the project when it reads a profile.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrcaObject {
    /// The object's height, mm (the profile's last z must equal it).
    pub height: f64,
    /// The project's layer limits and first layer, when its settings give them.
    pub limits: Option<SlicerLimits>,
    /// The project prints a raft (then the engine does not fix the first layer).
    pub raft: bool,
}

/// A profile the engine would use: the points to write and what was changed.
#[derive(Clone, Debug, PartialEq)]
pub struct OrcaChecked {
    /// The profile points, fixed where needed.
    pub points: Vec<(f64, f64)>,
    /// One sentence per fix (empty when the profile was already good).
    pub fixes: Vec<String>,
}

/// A rule the profile breaks that cannot be fixed without changing the stack.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum OrcaRuleError {
    /// Fewer than two points: nothing to pad.
    #[error("the profile has {values} values; BambuStudio/OrcaSlicer drop a profile of 4 values or fewer")]
    TooFewValues {
        /// Number of values (2 per point).
        values: usize,
    },
    /// The last z is not the object's height.
    #[error("the profile ends at z = {last} mm but the object is {height} mm tall; BambuStudio/OrcaSlicer drop a profile whose last z is more than 0.001 mm from the object's height")]
    LastZ {
        /// The last z, formatted.
        last: String,
        /// The object height, formatted.
        height: String,
    },
    /// The first height is not the project's first-layer height.
    #[error("the first layer is {first} mm but the project's first-layer height (initial_layer_print_height) is {project} mm; BambuStudio/OrcaSlicer drop a profile whose first height differs: pass --first-layer {project}")]
    FirstHeight {
        /// The profile's first height, formatted.
        first: String,
        /// The project's first-layer height, formatted.
        project: String,
    },
    /// The project's first-layer height itself lies outside its min/max, so
    /// no profile can satisfy both rules.
    #[error("the project's first-layer height {first} mm lies outside its min/max layer height {min}..{max} mm; BambuStudio/OrcaSlicer drop every profile of such a project: change the printer's limits")]
    FirstOutsideLimits {
        /// First-layer height, formatted.
        first: String,
        /// Minimum, formatted.
        min: String,
        /// Maximum, formatted.
        max: String,
    },
}

/// The value the engine reads back from the file's 6-decimal `%f`.
fn as_written(x: f64) -> f64 {
    fixed(x, 6).parse().unwrap_or(x)
}

/// Checks a profile against the engine's rules (see the module docs) and
/// returns the points to write, or the rule it breaks.
pub fn check_orca_profile(
    points: &[(f64, f64)],
    object: &OrcaObject,
) -> Result<OrcaChecked, OrcaRuleError> {
    let mut pts = points.to_vec();
    let mut fixes = Vec::new();
    if pts.len() < 2 {
        return Err(OrcaRuleError::TooFewValues {
            values: 2 * pts.len(),
        });
    }
    if pts.len() == 2 {
        // The midpoint of the one segment leaves the height curve unchanged.
        let ((z0, h0), (z1, h1)) = (pts[0], pts[1]);
        pts.insert(1, ((z0 + z1) / 2.0, (h0 + h1) / 2.0));
        fixes.push(
            "padded the 2-point profile with its midpoint (BambuStudio/OrcaSlicer drop a profile of 4 values or fewer)"
                .to_string(),
        );
    }
    let last = pts.last().expect("at least 3 points").0;
    if (as_written(last) - object.height).abs() > TOP_TOLERANCE {
        return Err(OrcaRuleError::LastZ {
            last: trimmed(last, 6),
            height: trimmed(object.height, 6),
        });
    }
    let Some(l) = object.limits else {
        return Ok(OrcaChecked { points: pts, fixes });
    };
    let outside = |h: f64| h < l.min - LIMIT_TOLERANCE || h > l.max + LIMIT_TOLERANCE;
    if !object.raft {
        if outside(l.first_layer) {
            return Err(OrcaRuleError::FirstOutsideLimits {
                first: trimmed(l.first_layer, 6),
                min: trimmed(l.min, 6),
                max: trimmed(l.max, 6),
            });
        }
        if as_written(pts[0].1) != l.first_layer {
            return Err(OrcaRuleError::FirstHeight {
                first: trimmed(pts[0].1, 6),
                project: trimmed(l.first_layer, 6),
            });
        }
    }
    let bad: Vec<f64> = pts
        .iter()
        .map(|p| as_written(p.1))
        .filter(|&h| outside(h))
        .collect();
    if !bad.is_empty() {
        let lo = bad.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = bad.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        for p in &mut pts {
            p.1 = p.1.clamp(l.min, l.max);
        }
        fixes.push(format!(
            "the heights of {} profile points ({}..{} mm) clamped to the project's min/max layer height {}..{} mm (BambuStudio/OrcaSlicer drop a profile with a height outside them); the slicer's layers differ from the stack there",
            bad.len(),
            trimmed(lo, 4),
            trimmed(hi, 4),
            trimmed(l.min, 4),
            trimmed(l.max, 4)
        ));
    }
    Ok(OrcaChecked { points: pts, fixes })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bambu(height: f64) -> OrcaObject {
        OrcaObject {
            height,
            limits: Some(SlicerLimits {
                min: 0.08,
                max: 0.28,
                first_layer: 0.2,
                layer_height: 0.2,
            }),
            raft: false,
        }
    }

    #[test]
    fn a_good_profile_passes_unchanged() {
        let p = vec![(0.0, 0.2), (0.2, 0.2), (0.2, 0.1), (10.0, 0.1)];
        let c = check_orca_profile(&p, &bambu(10.0)).unwrap();
        assert_eq!(c.points, p);
        assert!(c.fixes.is_empty());
    }

    #[test]
    fn each_rule() {
        let o = bambu(10.0);
        let two = check_orca_profile(&[(0.0, 0.2), (10.0, 0.2)], &o).unwrap();
        assert_eq!(two.points.len(), 3);
        assert_eq!(two.points[1], (5.0, 0.2));
        assert!(matches!(
            check_orca_profile(&[(0.0, 0.2)], &o),
            Err(OrcaRuleError::TooFewValues { values: 2 })
        ));
        let e = check_orca_profile(&[(0.0, 0.2), (0.2, 0.2), (9.99, 0.2)], &o).unwrap_err();
        assert!(e.to_string().contains("ends at z = 9.99"), "{e}");
        let e = check_orca_profile(&[(0.0, 0.3), (0.3, 0.2), (10.0, 0.2)], &o).unwrap_err();
        assert!(matches!(e, OrcaRuleError::FirstHeight { .. }), "{e}");
        let c = check_orca_profile(
            &[
                (0.0, 0.2),
                (0.2, 0.2),
                (0.2, 0.05),
                (5.0, 0.05),
                (5.0, 0.3),
                (10.0, 0.3),
            ],
            &o,
        )
        .unwrap();
        assert!(c.points.iter().all(|p| (0.08..=0.28).contains(&p.1)));
        assert!(c.fixes[0].contains("clamped"), "{:?}", c.fixes);
    }

    #[test]
    fn within_the_engine_tolerance_is_not_changed() {
        let o = bambu(10.0);
        let p = vec![(0.0, 0.2), (0.2, 0.2), (0.2, 0.28005), (10.0005, 0.28005)];
        assert_eq!(check_orca_profile(&p, &o).unwrap().points, p);
    }

    #[test]
    fn a_first_layer_outside_the_limits_is_refused() {
        let mut o = bambu(10.0);
        o.limits.as_mut().unwrap().first_layer = 0.3;
        let e =
            check_orca_profile(&[(0.0, 0.3), (0.3, 0.3), (0.3, 0.2), (10.0, 0.2)], &o).unwrap_err();
        assert!(matches!(e, OrcaRuleError::FirstOutsideLimits { .. }), "{e}");
    }

    #[test]
    fn raft_exempts_the_first_height() {
        let o = OrcaObject {
            raft: true,
            ..bambu(10.0)
        };
        assert!(check_orca_profile(&[(0.0, 0.15), (0.15, 0.15), (10.0, 0.15)], &o).is_ok());
    }
}
