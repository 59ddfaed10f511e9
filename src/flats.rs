//! Flat faces: the horizontal regions of a surface (a ledge, a floor, the
//! underside of an overhang) and the layer tops that reproduce them.
//!
//! A flat face that falls inside a layer prints at that layer's top or
//! bottom, up to a layer height away from where the model has it; the bound
//! of eq. 4 is kept (`n_z = 1` allows the thickest layer) but the shape is
//! not. So every stack varilayer makes ends a layer exactly at each flat it can
//! reach, and the sweep, the curve, the budget lattice and the gradation all
//! take these heights as fixed layer tops ([`flat_targets`]).
//!
//! A facet is flat when `|n_z| ≥ 1 − FLAT_EPS` and its z-span is at most
//! [`FLAT_SPAN`]; flat facets whose heights lie within [`FLAT_SPAN`] of each
//! other form one flat, at their area-weighted mean height. Flats at the
//! object's bottom and top are not "inside" and are left out.
//!
//! ```
//! use varilayer::{flats, shapes, stack::Surface};
//! // A 10 mm block with a 5 mm block on top: its ledge at z = 10 is a flat.
//! let base = shapes::cuboid(20.0, 20.0, 10.0);
//! let mut top = shapes::cuboid(5.0, 5.0, 5.0);
//! for t in &mut top.triangles {
//!     for v in t {
//!         v.z += 10.0;
//!     }
//! }
//! let found = flats::find_flats(&Surface::new(&shapes::merge(&[base, top])));
//! assert!(found.iter().any(|f| (f.z - 10.0).abs() < 1e-9));
//! ```

use crate::stack::slicing::SliceParams;
use crate::stack::surface::Surface;
use crate::stack::LayerStack;

/// Tolerance on `|n_z|`: a flat facet is tilted less than
/// `acos(1 − FLAT_EPS)` ≈ 0.8° from horizontal.
pub const FLAT_EPS: f64 = 1e-4;

/// Largest z-span of a flat facet, and the gap below which flat facets join
/// one flat, mm.
pub const FLAT_SPAN: f64 = 1e-4;

/// One horizontal face region.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Flat {
    /// Its height above the object's bottom, mm.
    pub z: f64,
    /// Its area, mm².
    pub area: f64,
}

/// A facet's level, its mid z and its area, when it is flat (see the
/// module's comment).
#[inline]
pub(crate) fn level(f: &crate::stack::Facet) -> Option<(f64, f64)> {
    (f.n_z >= 1.0 - FLAT_EPS && f.z_max - f.z_min <= FLAT_SPAN)
        .then_some((0.5 * (f.z_min + f.z_max), f.area))
}

/// The flat faces strictly inside the object (above its bottom, below its
/// top), ascending.
pub fn find_flats(surface: &Surface) -> Vec<Flat> {
    let level_of = |facets: &[crate::stack::Facet]| -> Vec<(f64, f64)> {
        facets.iter().filter_map(level).collect()
    };
    // The scan is a pass over every facet record (7 MB for 3DBenchy): the
    // sort noted the levels on its last pass, else halves on two threads,
    // joined in order, give the same levels.
    let facets = &surface.facets;
    let mut levels = if let Some(noted) = surface.flat_levels() {
        noted.to_vec()
    } else if facets.len() > crate::stack::PARALLEL_FACETS {
        let (lo, hi) = facets.split_at(facets.len() / 2);
        let halves = [lo, hi];
        crate::cores::in_order(2, |k| level_of(halves[k])).concat()
    } else {
        level_of(facets)
    };
    levels.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    let mut flats: Vec<Flat> = Vec::new();
    // Running sums of the current group: area and area × z.
    let mut group: Option<(f64, f64, f64)> = None; // (last z, area, area·z)
    let close = |g: (f64, f64, f64), flats: &mut Vec<Flat>| {
        let z = if g.1 > 0.0 { g.2 / g.1 } else { g.0 };
        flats.push(Flat { z, area: g.1 });
    };
    for (z, a) in levels {
        group = Some(match group {
            Some((last, area, moment)) if z - last <= FLAT_SPAN => (z, area + a, moment + a * z),
            Some(g) => {
                close(g, &mut flats);
                (z, a, a * z)
            }
            None => (z, a, a * z),
        });
    }
    if let Some(g) = group {
        close(g, &mut flats);
    }
    flats.retain(|f| f.z > FLAT_SPAN && f.z < surface.height - FLAT_SPAN);
    flats
}

/// The layer tops a stack must have to reproduce the flats: each flat's
/// height (rounded to the printer's Z step when there is one, the nearest top
/// the printer can reach), kept when it is at least `h_min` above the first
/// layer's top and the previous target and at least `h_min` below the
/// object's top; a flat closer than that to one already kept shares its layer
/// boundary's neighbourhood and is left unmatched rather than make a layer
/// thinner than the printer allows.
pub fn flat_targets(
    flats: &[Flat],
    params: &SliceParams,
    height: f64,
    z_step: Option<f64>,
) -> Vec<f64> {
    let h_min = params.limits.min;
    // As tight as the budget lattice's height tolerance: a gap a hair under
    // h_min would be a layer no budget stack may have.
    let tol = 1e-9;
    let mut out: Vec<f64> = Vec::new();
    let mut last = params.first_layer;
    for f in flats {
        let z = match z_step {
            Some(s) if s > 0.0 => (f.z / s).round() * s,
            _ => f.z,
        };
        if z - last >= h_min - tol && height - z >= h_min - tol {
            out.push(z);
            last = z;
        }
    }
    out
}

/// How well a stack reproduces the flats.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct FlatFigures {
    /// Flat faces strictly inside the object.
    pub flats: usize,
    /// Flats with a layer top within 1e-6 mm of their height, or of their
    /// height rounded to the Z step (the nearest top the printer can reach).
    pub matched: usize,
    /// Largest distance from a flat to the nearest layer top (or the
    /// object's bottom), mm.
    pub worst_distance: f64,
}

/// Counts the flats a stack reproduces and the largest miss.
pub fn flat_figures(flats: &[Flat], stack: &LayerStack, z_step: Option<f64>) -> FlatFigures {
    let nearest = |z: f64| {
        let i = stack.tops.partition_point(|t| *t < z);
        let below = if i == 0 { 0.0 } else { stack.tops[i - 1] };
        let d = z - below;
        stack.tops.get(i).map_or(d, |t| d.min(t - z))
    };
    let mut figures = FlatFigures {
        flats: flats.len(),
        ..FlatFigures::default()
    };
    for f in flats {
        let d = nearest(f.z);
        let reachable = match z_step {
            Some(s) if s > 0.0 => nearest((f.z / s).round() * s),
            _ => d,
        };
        if reachable <= 1e-6 {
            figures.matched += 1;
        }
        figures.worst_distance = figures.worst_distance.max(d);
    }
    figures
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes;

    fn steps(levels: &[(f64, f64)]) -> crate::mesh::Mesh {
        // Boxes stacked like a staircase: (side, top z) per tier.
        let mut parts = Vec::new();
        let mut bottom = 0.0;
        for &(side, top) in levels {
            let mut b = shapes::cuboid(side, side, top - bottom);
            for t in &mut b.triangles {
                for v in t.iter_mut() {
                    v.z += bottom;
                }
            }
            parts.push(b);
            bottom = top;
        }
        shapes::merge(&parts)
    }

    #[test]
    fn stepped_pyramid_flats_are_the_ledges() {
        let mesh = steps(&[(30.0, 3.25), (20.0, 7.5), (10.0, 12.0)]);
        let flats = find_flats(&Surface::new(&mesh));
        let zs: Vec<f64> = flats.iter().map(|f| f.z).collect();
        assert_eq!(zs.len(), 2, "{zs:?}");
        assert!((zs[0] - 3.25).abs() < 1e-9 && (zs[1] - 7.5).abs() < 1e-9);
        // The boxes are merged, not united: the lower tier's whole top face
        // and the upper tier's bottom face share the ledge's z.
        assert!((flats[0].area - (900.0 + 400.0)).abs() < 1e-6);
    }

    #[test]
    fn sloped_faces_are_not_flats() {
        let mesh = shapes::cone(30.0, 10.0, 64);
        assert!(find_flats(&Surface::new(&mesh)).is_empty());
    }

    #[test]
    fn targets_skip_flats_too_close_to_keep_a_printable_layer() {
        let p = SliceParams::default(); // h_min 0.1, first layer 0.2
        let f = |z| Flat { z, area: 1.0 };
        let t = flat_targets(
            &[f(0.25), f(1.0), f(1.05), f(9.95), f(5.013)],
            &p,
            10.0,
            None,
        );
        assert_eq!(t, vec![1.0, 5.013]);
        let t = flat_targets(&[f(1.0), f(5.013)], &p, 10.0, Some(0.04));
        assert!((t[1] - 5.0).abs() < 1e-12, "{t:?}");
    }

    #[test]
    fn figures_measure_the_largest_miss() {
        let stack = LayerStack::from_tops(vec![0.2, 0.5, 0.8, 1.0]);
        let flats = [Flat { z: 0.5, area: 1.0 }, Flat { z: 0.7, area: 1.0 }];
        let fig = flat_figures(&flats, &stack, None);
        assert_eq!((fig.flats, fig.matched), (2, 1));
        assert!((fig.worst_distance - 0.1).abs() < 1e-12);
        // On a 0.4 mm step 0.7 rounds to 0.8, a top (matched), and 0.5 to
        // 0.4, which is none.
        let fig = flat_figures(&flats, &stack, Some(0.4));
        assert_eq!(fig.matched, 1);
    }
}
