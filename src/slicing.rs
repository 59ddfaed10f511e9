//! Accelerated adaptive slicing (paper section V) and the uniform stack.
//!
//! Facets come sorted by their lowest z ([`Surface`]). A sweep keeps the
//! facets that cross the current layer bottom in an active list (the paper's
//! "moving reference": a facet enters once when the sweep passes its bottom and
//! leaves once the sweep passes its top), so each layer only looks at facets
//! near it, and the cost is linear in facets plus facet-layer overlaps.
//!
//! Each layer then takes the two passes of Fig. 6:
//! 1. the height is the smallest limit over the facets crossing the layer bottom;
//! 2. every facet that starts inside the candidate layer is checked; where its
//!    limit `c` would make the layer end below that facet's bottom, the layer
//!    ends at the facet's bottom instead (`max(c, z_min)`), otherwise it shrinks
//!    to `c`.
//!
//! The result is clamped to `[h_min, h_max]`. The first layer has its own fixed
//! height and is exempt. The stack ends exactly at the object's top: when the
//! greedy step would leave a remainder thinner than `h_min`, the layer is
//! shortened so the remainder is printable, and where even that fails the last
//! layers are re-spread (see [`finish_at_top`]).

use serde::{Deserialize, Serialize};

use crate::metric::{HeightLimits, Metric};
use crate::stack::{allowed_height, LayerStack, TOUCH_EPS};
use crate::surface::{Facet, Surface};

/// The printer-side parameters of a stack.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SliceParams {
    /// Thinnest and thickest layer.
    pub limits: HeightLimits,
    /// Height of the first layer, exempt from the metric (slicers fix it).
    pub first_layer: f64,
}

impl Default for SliceParams {
    fn default() -> Self {
        SliceParams {
            limits: HeightLimits { min: 0.1, max: 0.3 },
            first_layer: 0.2,
        }
    }
}

/// The paper's adaptive stack for a surface under a metric.
pub fn adaptive_stack(surface: &Surface, metric: &Metric, params: &SliceParams) -> LayerStack {
    let allowed: Vec<f64> = surface
        .facets
        .iter()
        .map(|f| allowed_height(metric, &params.limits, f.n_z))
        .collect();
    sweep(surface.height, &surface.facets, &allowed, params)
}

/// A uniform stack: the first layer, then layers of `layer_height` up to the
/// top, with the same top handling as [`adaptive_stack`] (the limits' `max` is
/// replaced by `layer_height`).
pub fn uniform_stack(object_height: f64, layer_height: f64, params: &SliceParams) -> LayerStack {
    let p = SliceParams {
        limits: HeightLimits {
            min: params.limits.min.min(layer_height),
            max: layer_height,
        },
        first_layer: params.first_layer,
    };
    sweep(object_height, &[], &[], &p)
}

fn sweep(height: f64, facets: &[Facet], allowed: &[f64], params: &SliceParams) -> LayerStack {
    let HeightLimits {
        min: h_min,
        max: h_max,
    } = params.limits;
    // An object no taller than the first layer plus one printable layer is a
    // single (exempt) layer.
    if height <= params.first_layer + h_min - TOUCH_EPS {
        return LayerStack::from_tops(vec![height]);
    }
    let mut tops = vec![params.first_layer];
    let mut z = params.first_layer;
    let mut active: Vec<usize> = Vec::new();
    let mut next = 0;
    while height - z > TOUCH_EPS {
        // Pass 1: facets crossing the layer bottom.
        while next < facets.len() && facets[next].z_min <= z {
            if facets[next].z_max > z + TOUCH_EPS {
                active.push(next);
            }
            next += 1;
        }
        active.retain(|&k| facets[k].z_max > z + TOUCH_EPS);
        let mut h = h_max;
        for &k in &active {
            h = h.min(allowed[k]);
        }
        // Pass 2: facets starting inside the candidate layer (Fig. 6).
        let mut j = next;
        while j < facets.len() && facets[j].z_min < z + h - TOUCH_EPS {
            let c = allowed[j];
            if c < h {
                h = c.max(facets[j].z_min - z);
            }
            j += 1;
        }
        h = h.max(h_min);

        let remaining = height - z;
        if remaining <= h + TOUCH_EPS {
            if remaining < h_min - TOUCH_EPS {
                return finish_at_top(tops, height, facets, allowed, params);
            }
            tops.push(height);
            break;
        }
        if remaining - h < h_min {
            // Leave a printable remainder: a thinner layer never breaks the bound.
            let shorter = remaining - h_min;
            if shorter >= h_min {
                h = shorter;
            } else {
                return finish_at_top(tops, height, facets, allowed, params);
            }
        }
        z += h;
        tops.push(z);
    }
    LayerStack::from_tops(tops)
}

/// Ends a stack whose remainder below the top cannot be one printable layer:
/// drops the last layers one by one (never the first) and spreads the freed
/// span evenly over the fewest layers that stay within `[h_min, h_max]` and
/// respect every facet's bound. Falls back to the thinnest spread if no span
/// works (only possible when the bound itself forces sub-`h_min` layers).
fn finish_at_top(
    mut tops: Vec<f64>,
    height: f64,
    facets: &[Facet],
    allowed: &[f64],
    params: &SliceParams,
) -> LayerStack {
    let HeightLimits {
        min: h_min,
        max: h_max,
    } = params.limits;
    let ok = |a: f64, b: f64| -> bool {
        let h = b - a;
        facets.iter().zip(allowed).all(|(f, &c)| {
            let overlaps = f.z_min < b - TOUCH_EPS && f.z_max > a + TOUCH_EPS;
            !overlaps || h <= c + 1e-12
        })
    };
    let spread = |tops: &[f64], base: f64, m: usize| -> Vec<f64> {
        let h = (height - base) / m as f64;
        let mut t = tops.to_vec();
        t.extend((1..m).map(|i| base + h * i as f64));
        t.push(height);
        t
    };
    let mut fallback: Option<Vec<f64>> = None;
    loop {
        let base = *tops.last().expect("the first layer is never dropped");
        let span = height - base;
        let m_lo = ((span / h_max) - 1e-9).ceil().max(1.0) as usize;
        let m_hi = ((span / h_min) + 1e-9).floor() as usize;
        for m in m_lo..=m_hi {
            let h = span / m as f64;
            if (0..m).all(|i| ok(base + h * i as f64, base + h * (i + 1) as f64)) {
                return LayerStack::from_tops(spread(&tops, base, m));
            }
        }
        if m_hi >= m_lo && fallback.is_none() {
            fallback = Some(spread(&tops, base, m_hi));
        }
        if tops.len() == 1 {
            break;
        }
        tops.pop();
    }
    LayerStack::from_tops(fallback.unwrap_or_else(|| {
        tops.push(height);
        tops
    }))
}
