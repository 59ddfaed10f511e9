//! The layer stack: the tops of the layers from the bed up, and the checks every
//! stack must pass (monotone, within limits, ends at the object's top, respects
//! the metric's bound).
//!
//! Surface analysis ([`surface`]), the metrics ([`metric`], eq. 1-8) and the
//! accelerated slicing of section V ([`slicing`]) live here too, with their
//! main items re-exported.
//!
//! ```
//! use varilayer::shapes;
//! use varilayer::stack::{adaptive_stack, violations, Metric, SliceParams, Surface};
//! let surface = Surface::new(&shapes::sphere(10.0, 48, 96));
//! let metric = Metric::Volumetric { quality: 0.5 };
//! let params = SliceParams::default();
//! let stack = adaptive_stack(&surface, &metric, &params);
//! // Thin layers near the poles, thick ones at the equator.
//! let (thinnest, thickest) = stack.min_max_height();
//! assert!(thinnest < 0.15 && thickest > 0.25);
//! // The paper's bound holds on every facet the stack crosses.
//! assert_eq!(violations(&surface, &stack, &metric, &params.limits).pairs, 0);
//! ```

pub mod metric;
pub mod slicing;
pub mod surface;

pub use metric::{HeightLimits, Metric};
pub use slicing::{adaptive_stack, uniform_stack, SliceParams};
pub use surface::{Facet, Surface};

use serde::Serialize;

/// Facets overlapping a layer by at most this much only touch it (10 nm).
pub const TOUCH_EPS: f64 = 1e-5;

/// A stack of layers, given by their tops; the first layer starts at z = 0.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct LayerStack {
    /// Layer tops, strictly increasing, mm. The last one is the object's top.
    pub tops: Vec<f64>,
}

impl LayerStack {
    /// Builds a stack from layer tops.
    pub fn from_tops(tops: Vec<f64>) -> Self {
        LayerStack { tops }
    }

    /// Builds a stack from layer heights.
    pub fn from_heights(heights: &[f64]) -> Self {
        let mut z = 0.0;
        LayerStack {
            tops: heights
                .iter()
                .map(|h| {
                    z += h;
                    z
                })
                .collect(),
        }
    }

    /// Number of layers.
    pub fn len(&self) -> usize {
        self.tops.len()
    }

    /// True for a stack without layers.
    pub fn is_empty(&self) -> bool {
        self.tops.is_empty()
    }

    /// Top of the last layer (0 for an empty stack).
    pub fn top(&self) -> f64 {
        self.tops.last().copied().unwrap_or(0.0)
    }

    /// `(bottom, top)` of each layer.
    pub fn layers(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.tops.iter().scan(0.0, |bottom, &top| {
            let b = *bottom;
            *bottom = top;
            Some((b, top))
        })
    }

    /// Height of each layer.
    pub fn heights(&self) -> Vec<f64> {
        self.layers().map(|(b, t)| t - b).collect()
    }

    /// Smallest and largest layer height, ignoring the first layer when there
    /// are others (the first layer has its own fixed height).
    pub fn min_max_height(&self) -> (f64, f64) {
        let h = self.heights();
        let rest = if h.len() > 1 { &h[1..] } else { &h[..] };
        rest.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &x| {
            (lo.min(x), hi.max(x))
        })
    }
}

/// Facet-layer pairs where a layer is thicker than the facet allows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Violations {
    /// Number of offending facet-layer pairs.
    pub pairs: usize,
    /// Largest ratio layer height / allowed height (1 when there are none).
    pub worst_ratio: f64,
}

/// The height a facet allows: the metric's limit clamped to the printer's range
/// (a limit below `h_min` allows `h_min`, as a thinner layer cannot be printed).
#[inline]
pub fn allowed_height(metric: &Metric, limits: &HeightLimits, n_z: f64) -> f64 {
    limits.clamp(metric.limit(n_z, limits))
}

/// Counts bound violations of a stack (first layer exempt); `tests` hold an
/// independent brute-force check. A facet takes part in the layers with
/// `z_min < top − TOUCH_EPS` and `z_max > bottom + TOUCH_EPS`: the first of
/// them only moves up as the facets (sorted by `z_min`) do, so one pointer
/// walks the layers once, and a layer no thicker than the facet allows
/// cannot break the bound, so the ratio is divided out only for the rare
/// pairs that do. Facet and layer heights are finite (the mesh readers
/// reject the rest), so `>=` is the negation of `<` here.
pub fn violations(
    surface: &Surface,
    stack: &LayerStack,
    metric: &Metric,
    limits: &HeightLimits,
) -> Violations {
    let layers: Vec<(f64, f64)> = stack.layers().collect();
    let facets = &surface.facets;
    // Each facet's count is its own, so halves give the same sum and the
    // same maximum (of ratios > 1, never NaN) as one pass.
    if facets.len() <= PARALLEL_FACETS {
        return facet_violations(facets, &layers, metric, limits);
    }
    let (lo, hi) = facets.split_at(facets.len() / 2);
    let (a, b) = crate::cores::join(
        || facet_violations(lo, &layers, metric, limits),
        || facet_violations(hi, &layers, metric, limits),
    );
    Violations {
        pairs: a.pairs + b.pairs,
        worst_ratio: a.worst_ratio.max(b.worst_ratio),
    }
}

/// Facet count above which per-facet passes over a surface use a second
/// thread (below it, spawning costs more than it saves).
pub(crate) const PARALLEL_FACETS: usize = 100_000;

/// [`violations`] for a run of facets sorted by `z_min`.
fn facet_violations(
    facets: &[surface::Facet],
    layers: &[(f64, f64)],
    metric: &Metric,
    limits: &HeightLimits,
) -> Violations {
    let mut v = Violations {
        pairs: 0,
        worst_ratio: 1.0,
    };
    let mut first = 0;
    for f in facets {
        while first < layers.len() && f.z_min >= layers[first].1 - TOUCH_EPS {
            first += 1;
        }
        let allowed = allowed_height(metric, limits, f.n_z);
        for &(b, t) in &layers[first.max(1).min(layers.len())..] {
            if f.z_max <= b + TOUCH_EPS {
                break;
            }
            let h = t - b;
            // h ≤ allowed gives h / allowed ≤ 1 (and a NaN ratio never counts).
            if h > allowed {
                let ratio = h / allowed;
                if ratio > 1.0 + 1e-9 {
                    v.pairs += 1;
                    v.worst_ratio = v.worst_ratio.max(ratio);
                }
            }
        }
    }
    v
}

/// Layers above the first outside the printer's height limits.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LimitBreaks {
    /// Layers thinner than `h_min`.
    pub below: usize,
    /// Layers thicker than `h_max`.
    pub above: usize,
    /// The largest distance from a layer height to the limits, mm.
    pub worst: f64,
}

/// Counts the layers (first layer exempt) outside `limits` by more than the
/// touch tolerance ([`TOUCH_EPS`]).
pub fn limit_breaks(stack: &LayerStack, limits: &HeightLimits) -> LimitBreaks {
    let mut out = LimitBreaks::default();
    for h in stack.heights().into_iter().skip(1) {
        if h < limits.min - TOUCH_EPS {
            out.below += 1;
            out.worst = out.worst.max(limits.min - h);
        } else if h > limits.max + TOUCH_EPS {
            out.above += 1;
            out.worst = out.worst.max(h - limits.max);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The active-set sweep the binary searches replaced: facets enter when a
    /// layer's top passes their `z_min` and leave when its bottom passes their `z_max`.
    fn sweep_violations(
        s: &Surface,
        stack: &LayerStack,
        m: &Metric,
        l: &HeightLimits,
    ) -> Violations {
        let mut v = Violations {
            pairs: 0,
            worst_ratio: 1.0,
        };
        let (mut active, mut next) = (Vec::new(), 0);
        for (i, (b, t)) in stack.layers().enumerate() {
            while next < s.facets.len() && s.facets[next].z_min < t - TOUCH_EPS {
                active.push(next);
                next += 1;
            }
            active.retain(|&k| s.facets[k].z_max > b + TOUCH_EPS);
            for &k in active.iter().filter(|_| i > 0) {
                let ratio = (t - b) / allowed_height(m, l, s.facets[k].n_z);
                if ratio > 1.0 + 1e-9 {
                    v.pairs += 1;
                    v.worst_ratio = v.worst_ratio.max(ratio);
                }
            }
        }
        v
    }

    #[test]
    fn two_thread_bound_check_equals_one_pass() {
        let s = Surface::new(&crate::shapes::sphere(10.0, 200, 300));
        assert!(s.facets.len() > PARALLEL_FACETS);
        let limits = HeightLimits {
            min: 0.05,
            max: 0.3,
        };
        let m = Metric::Volumetric { quality: 0.3 };
        let tops: Vec<f64> = (1..=100).map(|i| s.height * i as f64 / 100.0).collect();
        let stack = LayerStack { tops };
        let layers: Vec<(f64, f64)> = stack.layers().collect();
        let one = facet_violations(&s.facets, &layers, &m, &limits);
        assert!(one.pairs > 0, "the stack should break the bound");
        assert_eq!(violations(&s, &stack, &m, &limits), one);
        assert_eq!(sweep_violations(&s, &stack, &m, &limits), one);
    }

    #[test]
    fn binary_searches_count_what_the_sweep_counts() {
        let s = Surface::new(&crate::shapes::sphere(10.0, 60, 80));
        let limits = HeightLimits {
            min: 0.05,
            max: 0.3,
        };
        for (k, q) in [0.0, 0.3, 0.9].into_iter().enumerate() {
            let m = Metric::Volumetric { quality: q };
            // Uneven stacks: thick layers everywhere break the bound at the poles.
            let mut tops = vec![0.2];
            let mut i = 0;
            while *tops.last().unwrap() < s.height {
                i += 1;
                let h = 0.05 + 0.05 * ((i * (k + 3)) % 6) as f64;
                tops.push((tops.last().unwrap() + h).min(s.height));
            }
            let stack = LayerStack { tops };
            let want = sweep_violations(&s, &stack, &m, &limits);
            assert!(want.pairs > 0, "q {q}: the stack should break the bound");
            assert_eq!(violations(&s, &stack, &m, &limits), want, "q {q}");
        }
    }
}
