//! The stack report: how much surface error a layer stack leaves, computed
//! exactly from the facets, and how that compares with a uniform stack of the
//! same layer count.
//!
//! ## The mean volumetric error
//! The paper's volumetric error Δ (eq. 3) of a layer of height `h` on a facet
//! with `|n_z| = sin θ` is `(|n_z|/2 + C_r)·h` per unit of surface. Over a whole
//! stack, the area-weighted mean is
//!
//! ```text
//! E = Σ_facets Σ_layers (|n_z|/2 + C_r) · h_layer · A(facet ∩ layer) / A_total
//! ```
//!
//! where `A(facet ∩ layer)` is the part of the facet between the layer's two
//! planes. For a triangle with vertex heights `z0 ≤ z1 ≤ z2` that area grows
//! quadratically in `z` on `[z0, z1]` and on `[z1, z2]` (the cut is a segment
//! whose length is linear in `z`, peaking at `z1`), so the area below any plane
//! has a closed form ([`ErrorFacet::area_below`]) and the sum is exact.
//!
//! A horizontal facet (z-span at most [`HORIZONTAL_EPS`]) is a point mass in
//! z: on a layer boundary it adds nothing, because the layer's flat top or
//! bottom reproduces it; strictly inside a layer it adds its full area. The
//! first layer counts like any other. Surface above the stack's top is not
//! covered by any layer and adds nothing.
//!
//! Everything reduces to one prefix function of z (the weighted area below a
//! plane, [`AreaProfile`]), so a layer's error is O(1) once the profile is
//! tabulated at the layer boundaries; the budget mode (`budget`) builds on it.
//!
//! ```
//! use varilayer::report::{stack_report, ErrorSurface};
//! use varilayer::{adaptive_stack, shapes, Metric, SliceParams, Surface};
//! let mesh = shapes::sphere(10.0, 48, 96);
//! let (surface, errors) = (Surface::new(&mesh), ErrorSurface::new(&mesh));
//! let (metric, params) = (Metric::Volumetric { quality: 0.5 }, SliceParams::default());
//! let stack = adaptive_stack(&surface, &metric, &params);
//! let report = stack_report(&errors, &surface, &stack, &metric, &params).unwrap();
//! // The adaptive stack leaves less error than uniform layers of the same count.
//! assert_eq!(report.uniform.layers, report.stack.layers);
//! assert!(report.stack.mean_error < report.uniform.mean_error);
//! ```

use serde::Serialize;
use thiserror::Error;

use crate::mesh::Mesh;
use crate::stack::metric::{volumetric_error, Metric};
use crate::stack::slicing::SliceParams;
use crate::stack::surface::Surface;
use crate::stack::{violations, LayerStack, Violations, TOUCH_EPS};

/// A facet whose z-span is at most this is horizontal: a point mass in z
/// (the same tolerance as a facet "touching" a layer, 10 nm).
pub const HORIZONTAL_EPS: f64 = TOUCH_EPS;

/// One facet as the exact error needs it: all three vertex heights.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ErrorFacet {
    /// Vertex heights, sorted ascending, mm (the mesh's lowest vertex at 0).
    pub z: [f64; 3],
    /// `|n_z|` of the unit normal (`sin θ`).
    pub n_z: f64,
    /// Facet area, mm².
    pub area: f64,
}

impl ErrorFacet {
    /// The facet's Δ per mm of layer height and mm² of surface, `|n_z|/2 + C_r` (eq. 3).
    pub fn weight(&self) -> f64 {
        volumetric_error(self.n_z, 1.0)
    }

    /// True when the facet lies in one horizontal plane (within [`HORIZONTAL_EPS`]).
    pub fn is_horizontal(&self) -> bool {
        self.z[2] - self.z[0] <= HORIZONTAL_EPS
    }

    /// The height of a horizontal facet (mean of its vertex heights).
    pub fn level(&self) -> f64 {
        (self.z[0] + self.z[1] + self.z[2]) / 3.0
    }

    /// Area of the part of a non-horizontal facet below the plane at `z`, mm²:
    /// `A·(z−z0)²/((z2−z0)(z1−z0))` up to `z1`, then
    /// `A − A·(z2−z)²/((z2−z0)(z2−z1))`.
    pub fn area_below(&self, z: f64) -> f64 {
        let [z0, z1, z2] = self.z;
        if z <= z0 {
            0.0
        } else if z >= z2 {
            self.area
        } else if z <= z1 {
            // z0 < z ≤ z1 implies z1 > z0: no division by zero.
            self.area * (z - z0) * (z - z0) / ((z2 - z0) * (z1 - z0))
        } else {
            self.area - self.area * (z2 - z) * (z2 - z) / ((z2 - z0) * (z2 - z1))
        }
    }
}

/// The facets of a mesh with their vertex heights, for the exact mean error.
/// Zero-area facets are dropped by the same rule as [`Surface::new`].
#[derive(Clone, Debug, Default)]
pub struct ErrorSurface {
    /// The non-degenerate facets, in mesh order.
    pub facets: Vec<ErrorFacet>,
    /// Height of the mesh, mm.
    pub height: f64,
    /// Total surface area, mm² (the denominator of the mean).
    pub area: f64,
}

impl ErrorSurface {
    /// Analyses a mesh: one pass over the facets, no sort.
    pub fn new(mesh: &Mesh) -> ErrorSurface {
        let bottom = mesh.bounds().map_or(0.0, |b| b.min.z);
        let mut facets = Vec::with_capacity(mesh.len());
        let mut area = 0.0;
        for t in &mesh.triangles {
            let [a, b, c] = *t;
            let n = (b - a).cross(c - a);
            let len = n.length();
            let scale = (b - a).length_squared().max((c - a).length_squared());
            if len.is_nan() || len <= 1e-12 * scale || len == 0.0 {
                continue;
            }
            let mut z = [a.z - bottom, b.z - bottom, c.z - bottom];
            z.sort_unstable_by(f64::total_cmp);
            let f = ErrorFacet {
                z,
                n_z: (n.z / len).abs(),
                area: 0.5 * len,
            };
            area += f.area;
            facets.push(f);
        }
        ErrorSurface {
            facets,
            height: mesh.height(),
            area,
        }
    }

    /// Tabulates the weighted area below each of the ascending `positions`.
    /// Cost: one binary search per facet plus the positions each facet spans.
    pub fn profile(&self, positions: Vec<f64>) -> AreaProfile {
        let m = positions.len();
        let find = Locator::new(&positions);
        // `below`/`through` differ only by horizontal facets lying on a
        // position. Above `PARALLEL_FACETS` each half of the facets is
        // summed on its own (on two cores where there are two) and the
        // halves added, on one core too, so the sums depend on the mesh,
        // never on the machine.
        let tally = |facets: &[ErrorFacet]| {
            let mut below = vec![0.0; m + 1];
            let mut through = vec![0.0; m + 1];
            let mut partial = vec![0.0; m];
            for f in facets {
                let w = f.weight();
                if f.is_horizontal() {
                    let z = f.level();
                    let mass = w * f.area;
                    below[find.first_above(z + HORIZONTAL_EPS)] += mass;
                    through[find.first_at_or_above(z - HORIZONTAL_EPS)] += mass;
                    continue;
                }
                // `area_below`'s two pieces in loops of their own (the same
                // arithmetic, so the same sums to the bit): no branch per
                // position between them.
                let [z0, z1, z2] = f.z;
                let a = f.area;
                let mut k = find.first_above(z0);
                let (lower, upper) = ((z2 - z0) * (z1 - z0), (z2 - z0) * (z2 - z1));
                while k < m && positions[k] < z2 && positions[k] <= z1 {
                    let z = positions[k];
                    partial[k] += w * (a * (z - z0) * (z - z0) / lower);
                    k += 1;
                }
                while k < m && positions[k] < z2 {
                    let z = positions[k];
                    partial[k] += w * (a - a * (z2 - z) * (z2 - z) / upper);
                    k += 1;
                }
                // From the first position at or above the facet's top it is all below.
                below[k] += w * f.area;
                through[k] += w * f.area;
            }
            (below, through, partial)
        };
        let (mut below, mut through, partial) =
            if self.facets.len() <= crate::stack::PARALLEL_FACETS {
                tally(&self.facets)
            } else {
                let (lo, hi) = self.facets.split_at(self.facets.len() / 2);
                let ((mut b, mut t, mut p), (b2, t2, p2)) =
                    crate::cores::join(|| tally(lo), || tally(hi));
                for (sum, half) in [(&mut b, b2), (&mut t, t2), (&mut p, p2)] {
                    sum.iter_mut().zip(&half).for_each(|(x, y)| *x += y);
                }
                (b, t, p)
            };
        let (mut acc_b, mut acc_t) = (0.0, 0.0);
        for k in 0..m {
            acc_b += below[k];
            acc_t += through[k];
            below[k] = acc_b + partial[k];
            through[k] = acc_t + partial[k];
        }
        below.truncate(m);
        through.truncate(m);
        AreaProfile {
            positions,
            below,
            through,
        }
    }

    /// The exact mean volumetric error of a stack, mm (see the module docs).
    pub fn mean_error(&self, stack: &LayerStack) -> Result<f64, ReportError> {
        check_stack(stack)?;
        if self.area <= 0.0 {
            return Ok(0.0);
        }
        let mut positions = Vec::with_capacity(stack.len() + 1);
        positions.push(0.0);
        positions.extend_from_slice(&stack.tops);
        let p = self.profile(positions);
        let total: f64 = (1..p.positions.len()).map(|j| p.layer_cost(j - 1, j)).sum();
        Ok(total / self.area)
    }
}

/// Finds where a height falls among ascending positions in O(1) expected
/// time: a bucket table over z gives a start index, a short scan the rest.
/// (A binary search per facet mispredicts a branch at every step; on 225k
/// facets it made the profile 5× slower.)
pub(crate) struct Locator<'a> {
    positions: &'a [f64],
    start: Vec<u32>,
    origin: f64,
    inv: f64,
}

impl<'a> Locator<'a> {
    /// Indexes ascending `positions`.
    pub(crate) fn new(positions: &'a [f64]) -> Self {
        let (origin, end) = match (positions.first(), positions.last()) {
            (Some(&a), Some(&b)) if b > a => (a, b),
            _ => {
                return Locator {
                    positions,
                    start: vec![0],
                    origin: 0.0,
                    inv: 0.0,
                }
            }
        };
        let cells = 2 * positions.len() + 1;
        let inv = cells as f64 / (end - origin);
        let mut start = Vec::with_capacity(cells + 1);
        let mut k = 0;
        for c in 0..=cells {
            let z = origin + c as f64 / inv;
            while k < positions.len() && positions[k] < z {
                k += 1;
            }
            start.push(k as u32);
        }
        Locator {
            positions,
            start,
            origin,
            inv,
        }
    }

    fn cell_start(&self, z: f64) -> usize {
        let c = ((z - self.origin) * self.inv).floor();
        if c.is_nan() || c <= 0.0 {
            return 0;
        }
        let c = (c as usize).min(self.start.len() - 1);
        // The cell's start may be past z when rounding put a position on its edge.
        let mut k = self.start[c] as usize;
        while k > 0 && self.positions[k - 1] >= z {
            k -= 1;
        }
        k
    }

    /// Index of the first position `≥ z` (`len` when none).
    pub(crate) fn first_at_or_above(&self, z: f64) -> usize {
        let mut k = self.cell_start(z);
        while k < self.positions.len() && self.positions[k] < z {
            k += 1;
        }
        k
    }

    /// Index of the first position `> z` (`len` when none).
    pub(crate) fn first_above(&self, z: f64) -> usize {
        let mut k = self.cell_start(z);
        while k < self.positions.len() && self.positions[k] <= z {
            k += 1;
        }
        k
    }
}

/// The weighted surface area `Σ (|n_z|/2 + C_r)·A` below each of a list of
/// heights, from which the error of any layer between two of them is O(1).
#[derive(Clone, Debug)]
pub struct AreaProfile {
    /// The heights, ascending, mm.
    pub positions: Vec<f64>,
    /// Weighted area strictly below each height: horizontal facets lying on it are excluded.
    below: Vec<f64>,
    /// Weighted area below or on each height: horizontal facets lying on it are included.
    through: Vec<f64>,
}

impl AreaProfile {
    /// Weighted area inside the layer between positions `i < j` (horizontal
    /// facets on either boundary excluded), mm².
    pub fn between(&self, i: usize, j: usize) -> f64 {
        (self.below[j] - self.through[i]).max(0.0)
    }

    /// The layer's share of the summed error: `h · weighted area`, mm³.
    pub fn layer_cost(&self, i: usize, j: usize) -> f64 {
        (self.positions[j] - self.positions[i]) * self.between(i, j)
    }
}

/// What is wrong with a stack handed to the report.
#[derive(Debug, Error, PartialEq)]
pub enum ReportError {
    /// No layers at all.
    #[error("the layer stack is empty; give a stack with at least one layer")]
    Empty,
    /// A layer top at or below the one before it.
    #[error("layer {layer} has its top at {top} mm, not above the layer below ({below} mm); layer tops must increase")]
    NotIncreasing {
        /// 1-based layer number.
        layer: usize,
        /// Its top, mm.
        top: f64,
        /// The top of the layer below (0 for the first), mm.
        below: f64,
    },
}

fn check_stack(stack: &LayerStack) -> Result<(), ReportError> {
    if stack.is_empty() {
        return Err(ReportError::Empty);
    }
    let mut below = 0.0;
    for (i, &top) in stack.tops.iter().enumerate() {
        if top.is_nan() || top <= below {
            return Err(ReportError::NotIncreasing {
                layer: i + 1,
                top,
                below,
            });
        }
        below = top;
    }
    Ok(())
}

/// The figures of one stack.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StackFigures {
    /// Number of layers, the first included.
    pub layers: usize,
    /// Thinnest layer after the first, mm (the first when it is the only one).
    pub min_height: f64,
    /// Thickest layer after the first, mm.
    pub max_height: f64,
    /// Mean height of the layers after the first, mm.
    pub mean_height: f64,
    /// Top of the last layer, mm.
    pub height_covered: f64,
    /// Exact area-weighted mean of Δ (eq. 3) over the surface, mm.
    pub mean_error: f64,
    /// Bound violations against the report's metric (first layer exempt).
    pub violations: Violations,
}

/// A stack's report next to the uniform stack with the same layer count.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StackReport {
    /// Height of the object, mm.
    pub object_height: f64,
    /// Total surface area, mm².
    pub surface_area: f64,
    /// The metric the violations are counted against.
    pub metric: Metric,
    /// The stack's figures.
    pub stack: StackFigures,
    /// The figures of [`uniform_with_count`] for the same layer count.
    pub uniform: StackFigures,
    /// `(stack − uniform) / uniform` of the mean error (negative = better than uniform).
    pub relative_difference: f64,
}

/// The figures of one stack: counts, heights, exact mean error and violations.
pub fn stack_figures(
    errors: &ErrorSurface,
    surface: &Surface,
    stack: &LayerStack,
    metric: &Metric,
    params: &SliceParams,
) -> Result<StackFigures, ReportError> {
    let mean_error = errors.mean_error(stack)?;
    let (min_height, max_height) = stack.min_max_height();
    let heights = stack.heights();
    let rest = if heights.len() > 1 {
        &heights[1..]
    } else {
        &heights[..]
    };
    Ok(StackFigures {
        layers: stack.len(),
        min_height,
        max_height,
        mean_height: rest.iter().sum::<f64>() / rest.len() as f64,
        height_covered: stack.top(),
        mean_error,
        violations: violations(surface, stack, metric, &params.limits),
    })
}

/// The uniform stack with `count` layers up to `height`: the first layer, then
/// `count − 1` equal layers (heights need not lie within the printer's range;
/// this is the reference at equal print time, not a printable proposal).
pub fn uniform_with_count(height: f64, count: usize, first_layer: f64) -> LayerStack {
    if count <= 1 || height <= first_layer {
        return LayerStack::from_tops(vec![height]);
    }
    let n = count - 1;
    let h = (height - first_layer) / n as f64;
    let mut tops: Vec<f64> = (0..n).map(|i| first_layer + h * i as f64).collect();
    tops.push(height);
    LayerStack::from_tops(tops)
}

/// The full report of a stack: its figures, those of the uniform stack with
/// the same layer count (and the same first layer) and the relative difference.
pub fn stack_report(
    errors: &ErrorSurface,
    surface: &Surface,
    stack: &LayerStack,
    metric: &Metric,
    params: &SliceParams,
) -> Result<StackReport, ReportError> {
    let own = stack_figures(errors, surface, stack, metric, params)?;
    let first = stack.tops[0];
    let uniform = uniform_with_count(errors.height, stack.len(), first);
    let uni = stack_figures(errors, surface, &uniform, metric, params)?;
    let relative_difference = if uni.mean_error > 0.0 {
        (own.mean_error - uni.mean_error) / uni.mean_error
    } else {
        0.0
    };
    Ok(StackReport {
        object_height: errors.height,
        surface_area: errors.area,
        metric: *metric,
        stack: own,
        uniform: uni,
        relative_difference,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes;
    use crate::stack::metric::C_R;
    use glam::DVec3;

    /// Area of a triangle clipped to `lo ≤ z ≤ hi` by polygon clipping: an
    /// independent route to `A(facet ∩ layer)`.
    fn clipped_area(t: [DVec3; 3], lo: f64, hi: f64) -> f64 {
        let clip = |poly: Vec<DVec3>, keep: &dyn Fn(DVec3) -> f64| -> Vec<DVec3> {
            let mut out = Vec::new();
            for i in 0..poly.len() {
                let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
                let (da, db) = (keep(a), keep(b));
                if da >= 0.0 {
                    out.push(a);
                }
                if (da >= 0.0) != (db >= 0.0) {
                    out.push(a + (b - a) * (da / (da - db)));
                }
            }
            out
        };
        let p = clip(t.to_vec(), &|v| v.z - lo);
        let p = clip(p, &|v| hi - v.z);
        if p.len() < 3 {
            return 0.0;
        }
        let mut s = DVec3::ZERO;
        for i in 1..p.len() - 1 {
            s += (p[i] - p[0]).cross(p[i + 1] - p[0]);
        }
        0.5 * s.length()
    }

    /// Brute force: every facet against every layer, by clipping.
    fn brute_mean_error(mesh: &Mesh, stack: &LayerStack) -> f64 {
        let bottom = mesh.bounds().unwrap().min.z;
        let (mut sum, mut area) = (0.0, 0.0);
        for t in &mesh.triangles {
            let t = t.map(|v| v - DVec3::new(0.0, 0.0, bottom));
            let n = (t[1] - t[0]).cross(t[2] - t[0]);
            if n.length() == 0.0 {
                continue;
            }
            let nz = (n.z / n.length()).abs();
            let a = 0.5 * n.length();
            area += a;
            let zs = [t[0].z, t[1].z, t[2].z];
            let flat = zs.iter().cloned().fold(f64::MIN, f64::max)
                - zs.iter().cloned().fold(f64::MAX, f64::min)
                <= HORIZONTAL_EPS;
            for (b, top) in stack.layers() {
                let inside = if flat {
                    let z = (zs[0] + zs[1] + zs[2]) / 3.0;
                    if z > b + HORIZONTAL_EPS && z < top - HORIZONTAL_EPS {
                        a
                    } else {
                        0.0
                    }
                } else {
                    clipped_area(t, b, top)
                };
                sum += (nz / 2.0 + C_R) * (top - b) * inside;
            }
        }
        sum / area
    }

    fn assert_close(a: f64, b: f64) {
        assert!((a - b).abs() <= 1e-9 * b.abs().max(1e-3), "{a} vs {b}");
    }

    #[test]
    fn exact_error_matches_clipping_brute_force() {
        let meshes = [
            shapes::sphere(10.0, 12, 16),
            shapes::cone(30.0, 7.0, 9),
            shapes::cuboid(3.0, 2.0, 1.0),
            shapes::fig6_tower(3.0, 0.4, 7),
        ];
        for mesh in &meshes {
            let es = ErrorSurface::new(mesh);
            let h = es.height;
            // An irregular stack with boundaries both on and off vertex heights.
            let mut tops = vec![0.2];
            let mut z = 0.2;
            let mut k = 0;
            while z < h - 0.35 {
                z += [0.1, 0.27, 0.3, 0.13, 0.21][k % 5];
                k += 1;
                tops.push(z);
            }
            tops.push(h);
            let stack = LayerStack::from_tops(tops);
            assert_close(
                es.mean_error(&stack).unwrap(),
                brute_mean_error(mesh, &stack),
            );
        }
    }

    #[test]
    fn horizontal_facets_on_boundaries_add_nothing() {
        // A 1 mm cube: top and bottom faces are horizontal (weight 1/2 + C_r),
        // the four walls vertical (weight C_r, area 4 mm²).
        let es = ErrorSurface::new(&shapes::cuboid(1.0, 1.0, 1.0));
        let on = LayerStack::from_heights(&[0.2, 0.4, 0.4]);
        let expected = C_R * (0.2 * 0.2 + 0.4 * 0.4 + 0.4 * 0.4) * 4.0 / 6.0;
        assert_close(es.mean_error(&on).unwrap(), expected);
        // A stack ending below the top leaves the top face inside no layer...
        let short = LayerStack::from_heights(&[0.5]);
        assert_close(es.mean_error(&short).unwrap(), C_R * 0.5 * 0.5 * 4.0 / 6.0);
        // ...and a shifted cube puts its bottom face inside the first layer.
        let mut m = shapes::cuboid(1.0, 1.0, 1.0);
        m.triangles.extend(
            shapes::cuboid(1.0, 1.0, 0.5)
                .triangles
                .iter()
                .map(|t| t.map(|v| v + DVec3::new(2.0, 0.0, 0.25))),
        );
        let es = ErrorSurface::new(&m);
        let stack = LayerStack::from_heights(&[0.5, 0.5]);
        let brute = brute_mean_error(&m, &stack);
        assert_close(es.mean_error(&stack).unwrap(), brute);
        assert!(brute > 0.0);
    }

    #[test]
    fn area_below_integrates_to_the_area() {
        let f = ErrorFacet {
            z: [0.0, 0.3, 1.0],
            n_z: 0.5,
            area: 2.0,
        };
        assert_eq!(f.area_below(-1.0), 0.0);
        assert_eq!(f.area_below(2.0), 2.0);
        // Continuous at the middle vertex, monotone everywhere.
        let eps = 1e-12;
        assert!((f.area_below(0.3 - eps) - f.area_below(0.3 + eps)).abs() < 1e-9);
        let mut prev = 0.0;
        for i in 0..=100 {
            let a = f.area_below(i as f64 / 100.0);
            assert!(a >= prev);
            prev = a;
        }
    }

    #[test]
    fn locator_agrees_with_binary_search() {
        let positions: Vec<f64> = (0..50).map(|k| (k as f64 * 0.37).powf(1.3)).collect();
        let find = Locator::new(&positions);
        for i in -20i32..400 {
            let z = i as f64 * 0.0613;
            for z in [z, positions[(i.unsigned_abs() as usize) % 50]] {
                assert_eq!(find.first_above(z), positions.partition_point(|&p| p <= z));
                assert_eq!(
                    find.first_at_or_above(z),
                    positions.partition_point(|&p| p < z)
                );
            }
        }
    }

    #[test]
    fn uniform_with_count_spreads_evenly() {
        let s = uniform_with_count(10.2, 51, 0.2);
        assert_eq!(s.len(), 51);
        assert!((s.top() - 10.2).abs() < 1e-12);
        let (lo, hi) = s.min_max_height();
        assert!((lo - 0.2).abs() < 1e-9 && (hi - 0.2).abs() < 1e-9);
        assert_eq!(uniform_with_count(0.15, 3, 0.2).len(), 1);
    }

    #[test]
    fn bad_stacks_are_rejected() {
        let es = ErrorSurface::new(&shapes::cuboid(1.0, 1.0, 1.0));
        assert_eq!(
            es.mean_error(&LayerStack::default()),
            Err(ReportError::Empty)
        );
        assert!(matches!(
            es.mean_error(&LayerStack::from_tops(vec![0.2, 0.2, 1.0])),
            Err(ReportError::NotIncreasing { layer: 2, .. })
        ));
    }
}
