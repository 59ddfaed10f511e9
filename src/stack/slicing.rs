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
//! layers are re-spread (see `finish_at_top`).
//!
//! With flat faces as targets the sweep is a chain of runs, each ending
//! exactly at its target, and a run needs nothing from the runs below but
//! that target: on large meshes the runs above a middle target are swept on
//! a second thread, and swept again after the lower runs in the rare case
//! that those do not end there (the result is always the one-thread stack).

use serde::{Deserialize, Serialize};

use crate::stack::metric::{HeightLimits, Metric};
use crate::stack::surface::{Facet, Surface};
use crate::stack::{allowed_height, LayerStack, TOUCH_EPS};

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
    adaptive_stack_through(surface, metric, params, &[])
}

/// [`adaptive_stack`] with a layer top at each of `targets` (ascending, each
/// at least `h_min` above the first layer's top and the previous target, and
/// below the top; [`crate::flats::flat_targets`] makes them): the sweep runs
/// from target to target and ends each run exactly there, with the same top
/// handling as at the object's top, so the bound and the limits hold in each run.
pub fn adaptive_stack_through(
    surface: &Surface,
    metric: &Metric,
    params: &SliceParams,
    targets: &[f64],
) -> LayerStack {
    adaptive_stack_proved(surface, metric, params, targets).0
}

/// [`adaptive_stack_through`], and whether the sweep proved every layer
/// (but the exempt first) within every facet's allowed height, so that
/// [`crate::stack::violations`] counts none: true unless a layer had to be
/// thickened past what the sweep checked (the spread over the last layers
/// at Q 0, a run's last layer stretched to its end). A caller that would
/// run that check only for its warning can skip it then.
pub fn adaptive_stack_proved(
    surface: &Surface,
    metric: &Metric,
    params: &SliceParams,
    targets: &[f64],
) -> (LayerStack, bool) {
    // Each facet's allowed height is worked out where the sweep looks at the
    // facet (its record is in cache then) rather than kept in an array: on
    // 10M facets that array was 80 MB of fresh memory and a pass of its own.
    let limits = params.limits;
    let allowed = |f: &Facet| allowed_height(metric, &limits, f.n_z);
    sweep(surface.height, &surface.facets, allowed, params, targets)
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
    sweep(object_height, &[], |_| f64::INFINITY, &p, &[]).0
}

/// The allowed height of a facet (the metric's limit, clamped).
trait Allowed: Fn(&Facet) -> f64 + Copy {}
impl<F: Fn(&Facet) -> f64 + Copy> Allowed for F {}

/// The stack, and whether every layer is proved within the bound (see
/// [`adaptive_stack_proved`]).
fn sweep(
    height: f64,
    facets: &[Facet],
    allowed: impl Allowed + Sync,
    params: &SliceParams,
    targets: &[f64],
) -> (LayerStack, bool) {
    // An object no taller than the first layer plus one printable layer is a
    // single (exempt) layer.
    if height <= params.first_layer + params.limits.min - TOUCH_EPS {
        return (LayerStack::from_tops(vec![height]), true);
    }
    let ends: Vec<f64> = targets
        .iter()
        .copied()
        .filter(|&t| t > params.first_layer && t < height)
        .chain([height])
        .collect();
    let runs = |from: f64, ends: &[f64]| sweep_runs(height, facets, allowed, params, from, ends);
    // A run that ends at its target leaves the next run nothing but that
    // target (see `sweep_runs`): the runs above a target in the middle are
    // swept on a second thread from there, and kept if the runs below do
    // end there (else they are swept again after them, as on one thread).
    let split = (facets.len() > crate::stack::PARALLEL_FACETS && SPLIT_SWEEP.get())
        .then(|| middle_end(facets, &ends))
        .flatten();
    let Some(k) = split else {
        let (tops, proved) = runs(params.first_layer, &ends);
        return (LayerStack::from_tops(tops), proved);
    };
    let (below, above) = ends.split_at(k + 1);
    let at = ends[k];
    let ((mut tops, low_proved), (high, high_proved)) =
        crate::cores::join(|| runs(params.first_layer, below), || runs(at, above));
    // The last top is where the lower runs stopped: `at` unless the run
    // ending there could not end there.
    let proved = if tops.last() == Some(&at) {
        tops.extend_from_slice(&high[1..]);
        low_proved && high_proved
    } else {
        // Sweep on from where the lower runs stopped: the tops so far stay.
        let last = tops.len() - 1;
        let (rest, rest_proved) = runs(tops[last], above);
        tops.truncate(last);
        tops.extend(rest);
        low_proved && rest_proved
    };
    (LayerStack::from_tops(tops), proved)
}

thread_local! {
    /// Whether a sweep may split at a target; tests turn it off to compare
    /// with one thread.
    static SPLIT_SWEEP: std::cell::Cell<bool> = const { std::cell::Cell::new(true) };
}

/// The index of the run end (not the last) nearest the median facet's
/// bottom, where the two threads' shares of the sweep are about equal.
fn middle_end(facets: &[Facet], ends: &[f64]) -> Option<usize> {
    let mid = facets.get(facets.len() / 2)?.z_min;
    let inner = &ends[..ends.len().saturating_sub(1)];
    (0..inner.len()).min_by(|&i, &j| (inner[i] - mid).abs().total_cmp(&(inner[j] - mid).abs()))
}

/// Sweeps the runs ending at `ends` (ascending, the last the object's
/// `height` or a target) from a stack whose last top is `from`, with no facet
/// seen yet: the first layer pushes every facet crossing `from` into the
/// active list. Returns the tops from `from` on; the last is where the
/// sweep stopped (the last end, unless a run could not end at its target).
///
/// After a run that ends at its target `t` the rest of the sweep goes as
/// from `t` with no facet seen: the next layer's first pass leaves exactly
/// the facets crossing `t` active either way (a set: only their least
/// allowed height is read), and the layers above read nothing else of what
/// came before.
///
/// Also returns whether every layer is proved within the bound: each layer
/// the two passes make is no thicker than any facet it overlaps allows, and
/// so is each of `finish_at_top`'s but its last resort (the spread); a
/// layer made thicker than what was checked clears the proof.
fn sweep_runs(
    height: f64,
    facets: &[Facet],
    allowed: impl Allowed,
    params: &SliceParams,
    from: f64,
    ends: &[f64],
) -> (Vec<f64>, bool) {
    let HeightLimits {
        min: h_min,
        max: h_max,
    } = params.limits;
    let mut tops = vec![from];
    let mut proved = true;
    let mut z = from;
    let mut active: Vec<usize> = Vec::new();
    let mut near: Vec<usize> = Vec::new();
    let mut near_at = (f64::NAN, 0);
    let mut next = 0;
    for &end in ends {
        // The run [anchor, end]: its first top is never moved.
        let anchor = tops.len() - 1;
        let mut finished = false;
        while end - z > TOUCH_EPS {
            // Near the run's end, where this layer may be the last the
            // sweep makes, note the facets still active from the layer below
            // and where the unseen ones start: with those above, they are
            // all that can reach above that layer's bottom (`finish_at_top`).
            if end - z < 2.0 * h_min + TOUCH_EPS {
                near.clear();
                near.extend_from_slice(&active);
                near_at = (z, next);
            }
            // Pass 1: facets crossing the layer bottom.
            while next < facets.len() && facets[next].z_min <= z {
                let f = &facets[next];
                if f.z_max > z + TOUCH_EPS {
                    active.push(next);
                }
                next += 1;
            }
            active.retain(|&k| facets[k].z_max > z + TOUCH_EPS);
            let mut h = h_max;
            for &k in &active {
                h = h.min(allowed(&facets[k]));
            }
            // Pass 2: facets starting inside the candidate layer (Fig. 6).
            let mut j = next;
            while j < facets.len() && facets[j].z_min < z + h - TOUCH_EPS {
                let c = allowed(&facets[j]);
                if c < h {
                    h = c.max(facets[j].z_min - z);
                }
                j += 1;
            }
            // Allowed heights are clamped to h_min and up, so this raises no
            // layer past what its facets allow unless a limit is below it.
            proved &= h >= h_min;
            h = h.max(h_min);

            let remaining = end - z;
            if remaining <= h + 1e-9 {
                if remaining < h_min - TOUCH_EPS {
                    break;
                }
                proved &= remaining <= h;
                tops.push(end);
                finished = true;
                break;
            }
            if remaining - h < h_min - TOUCH_EPS {
                // Leave a printable remainder: a thinner layer never breaks the bound.
                let shorter = remaining - h_min;
                if shorter >= h_min - TOUCH_EPS {
                    h = shorter;
                } else {
                    break;
                }
            }
            z += h;
            tops.push(z);
        }
        if !finished && end - z > TOUCH_EPS {
            // Only facets starting below the run's end can meet its layers.
            let upto = facets.partition_point(|f| f.z_min < end);
            let run = tops.split_off(anchor);
            let last_run = end >= height;
            // Every facet below the run's end that reaches above the bottom
            // of the layer below the last: those noted at the last layer's
            // bottom and those starting above it (else, if the note is not
            // from there, all of them).
            let (noted, from) = if near_at.0 == z {
                (&near[..], near_at.1)
            } else {
                (&[][..], 0)
            };
            let ends = FinishAt {
                facets: &facets[..upto],
                near: noted.iter().copied().chain(from..upto),
            };
            match finish_at_top(run.clone(), end, ends, allowed, params, last_run) {
                Some((fitted, checked)) => {
                    proved &= checked;
                    tops.extend(fitted.tops)
                }
                None => {
                    // No run of printable layers that keeps the bound ends at
                    // this flat: leave it inside a layer and sweep on.
                    tops.extend(run);
                    continue;
                }
            }
        }
        // The loop stops within 10 nm of the run's end; the run ends exactly there.
        if let Some(last) = tops.last_mut() {
            proved &= *last >= end;
            *last = end;
        }
        z = end;
    }
    (tops, proved)
}

/// The facets [`finish_at_top`] works with: all that start below the run's
/// end, and among them (by index) every one that reaches above the run's
/// second-to-last top, with perhaps some that do not.
struct FinishAt<'a, I> {
    facets: &'a [Facet],
    near: I,
}

/// Ends a stack whose uncovered remainder `[z, top]` (z = the last top) is not
/// one printable layer the bound allows. In order of preference:
/// 1. the remainder as one layer, if it is at least `h_min` and allowed;
/// 2. the last layer stretched to the top, if that is allowed and ≤ `h_max`;
/// 3. a walk back from the top in steps of `h_min`: the last layers become
///    exactly `h_min` thick (always allowed) and the old layer in which the walk
///    stops is cut short, so it stays a subset of itself (still allowed). This
///    adds about one layer.
///
/// 4. an exact search on a lattice of h_min/10 anchored at the top, over the
///    layers pinned at h_min below the top plus 4 mm: the fewest layers from some old top to the top that respect
///    the limits and the bound (see [`lattice_tail`]).
///
/// Only when the bound itself forces every layer to `h_min` (Q = 0) and the
/// height is no multiple of it does no stack satisfy both the limits and the
/// bound; then the excess is spread evenly over the last (up to 1000) layers,
/// which keeps the worst ratio near 1 + h_min / (remaining height).
fn finish_at_top(
    mut tops: Vec<f64>,
    height: f64,
    at: FinishAt<'_, impl Iterator<Item = usize>>,
    allowed: impl Allowed,
    params: &SliceParams,
    spread: bool,
) -> Option<(LayerStack, bool)> {
    let HeightLimits {
        min: h_min,
        max: h_max,
    } = params.limits;
    let facets = at.facets;
    // Every layer tried below starts at or above the first layer's top; only
    // facets reaching above the second-to-last top can overlap the first
    // candidates, and the walk back extends that set only when it has to.
    // The sweep names the few that can (`FinishAt::near`); the order does
    // not matter, every check below is over all of them.
    let reach = tops.len().saturating_sub(2);
    let tail: Vec<(f64, f64, f64)> = at
        .near
        .map(|k| &facets[k])
        .filter(|f| f.z_max > tops[reach] + TOUCH_EPS)
        .map(|f| (f.z_min, f.z_max, allowed(f)))
        .collect();
    #[cfg(test)]
    {
        // The facets the sweep named are all that reach that high.
        let key = |t: &(f64, f64, f64)| (t.0.to_bits(), t.1.to_bits(), t.2.to_bits());
        let mut want: Vec<_> = facets
            .iter()
            .filter(|f| f.z_max > tops[reach] + TOUCH_EPS)
            .map(|f| key(&(f.z_min, f.z_max, allowed(f))))
            .collect();
        let mut got: Vec<_> = tail.iter().map(key).collect();
        want.sort_unstable();
        got.sort_unstable();
        assert_eq!(got, want, "the tail near the top");
    }
    let ok = |a: f64, b: f64| -> bool {
        let h = b - a;
        let fits = |&(lo, hi, c): &(f64, f64, f64)| {
            let overlaps = lo < b - TOUCH_EPS && hi > a + TOUCH_EPS;
            !overlaps || h <= c + 1e-12
        };
        h >= h_min - TOUCH_EPS
            && h <= h_max + 1e-12
            && if a >= tops[reach] {
                tail.iter().all(fits)
            } else {
                facets
                    .iter()
                    .map(|f| (f.z_min, f.z_max, allowed(f)))
                    .all(|t| fits(&t))
            }
    };
    let z = *tops.last().expect("the first layer is always there");
    if ok(z, height) {
        tops.push(height);
        return Some((LayerStack::from_tops(tops), true));
    }
    if tops.len() >= 2 && ok(tops[tops.len() - 2], height) {
        *tops.last_mut().unwrap() = height;
        return Some((LayerStack::from_tops(tops), true));
    }
    let steps_at_top = |tops: &mut Vec<f64>, p: f64, m: usize| {
        tops.push(p);
        tops.extend((1..m).map(|i| height - (m - i) as f64 * h_min));
        tops.push(height);
    };
    for m in 1.. {
        let p = height - m as f64 * h_min;
        if p >= z {
            if p - z >= h_min - TOUCH_EPS && ok(z, p) {
                steps_at_top(&mut tops, p, m);
                return Some((LayerStack::from_tops(tops), true));
            }
            continue;
        }
        // The old layer (index j) that contains p; never the first layer.
        let j = tops.partition_point(|t| *t < p);
        if j == 0 {
            break;
        }
        if p - tops[j - 1] >= h_min - TOUCH_EPS {
            // A part of an old layer overlaps a subset of its facets, and
            // the h_min layers above are allowed everywhere.
            tops.truncate(j);
            steps_at_top(&mut tops, p, m);
            return Some((LayerStack::from_tops(tops), true));
        }
    }
    if let Some(t) = lattice_tail(&tops, height, facets, allowed, params) {
        return Some((LayerStack::from_tops(t), true));
    }
    if !spread {
        return None;
    }
    // Spread over the last k layers, as many layers as fit at ≥ h_min (the
    // thinnest spread exceeds the pinned bound least).
    let k = (tops.len() - 1).min(1000);
    let base = tops[tops.len() - 1 - k];
    tops.truncate(tops.len() - k);
    let span = height - base;
    let m_lo = ((span / h_max) - 1e-9).ceil().max(1.0) as usize;
    let m_hi = ((span / h_min) + 1e-9).floor().max(1.0) as usize;
    let m = m_hi.max(m_lo);
    let h = span / m as f64;
    tops.extend((1..m).map(|i| base + h * i as f64));
    tops.push(height);
    Some((LayerStack::from_tops(tops), false))
}

/// Finds the fewest layers from one of the last old tops (below the layers
/// pinned at h_min, plus 4 mm; at most 30,000 lattice nodes) to the top, with every new top on the lattice `top − i·δ`, δ = h_min/10,
/// each layer within the limits and the bound. A backward dynamic program:
/// `best[i]` is the fewest layers from lattice node i to the top.
fn lattice_tail(
    tops: &[f64],
    height: f64,
    facets: &[Facet],
    allowed: impl Allowed,
    params: &SliceParams,
) -> Option<Vec<f64>> {
    let HeightLimits {
        min: h_min,
        max: h_max,
    } = params.limits;
    // Layers pinned at h_min near the top cannot move; the search must reach
    // below them, into layers with slack, plus a margin.
    let mut rigid = tops.len() - 1;
    while rigid > 0 && tops[rigid] - tops[rigid - 1] <= h_min + TOUCH_EPS {
        rigid -= 1;
    }
    let region = (height - tops[rigid] + 4.0f64.max(3.0 * h_max)).min(30_000.0 * h_min / 10.0);
    let lowest = tops
        .iter()
        .copied()
        .filter(|t| *t >= height - region)
        .fold(height, f64::min)
        .max(tops[0]);
    // Only facets reaching above the region's bottom can overlap a new layer.
    let tail: Vec<(f64, f64, f64)> = facets
        .iter()
        .filter(|f| f.z_max > lowest + TOUCH_EPS)
        .map(|f| (f.z_min, f.z_max, allowed(f)))
        .collect();
    let ok = |a: f64, b: f64| {
        let h = b - a;
        h >= h_min - TOUCH_EPS
            && h <= h_max + 1e-12
            && tail
                .iter()
                .all(|&(lo, hi, c)| lo >= b - TOUCH_EPS || hi <= a + TOUCH_EPS || h <= c + 1e-12)
    };
    let delta = h_min / 10.0;
    let nodes = ((height - lowest) / delta).floor() as usize;
    let pos = |i: usize| height - i as f64 * delta;
    let (k_lo, k_hi) = (10usize, (h_max / delta + 1e-9).floor() as usize);
    let mut best = vec![usize::MAX; nodes + 1];
    best[0] = 0;
    for i in 1..=nodes {
        for k in k_lo..=k_hi.min(i) {
            let j = i - k;
            if best[j] != usize::MAX && best[j] + 1 < best[i] && ok(pos(i), pos(j)) {
                best[i] = best[j] + 1;
            }
        }
    }
    // Join: keep old tops up to t, then one layer from t to a lattice node.
    let mut choice: Option<(usize, usize, usize)> = None; // (total, old index, node)
    for (idx, &t) in tops.iter().enumerate().rev() {
        if t < lowest - 1e-12 {
            break;
        }
        for (i, &b) in best.iter().enumerate() {
            let p = pos(i);
            if b == usize::MAX || p <= t {
                continue;
            }
            let total = idx + 1 + 1 + b;
            if choice.is_none_or(|c| total < c.0) && ok(t, p) {
                choice = Some((total, idx, i));
            }
        }
    }
    let (_, idx, mut i) = choice?;
    let mut out = tops[..=idx].to_vec();
    while i > 0 {
        out.push(pos(i));
        // Follow any successor that keeps the count optimal.
        let next = (k_lo..=k_hi.min(i))
            .map(|k| i - k)
            .find(|&j| best[j] != usize::MAX && best[j] + 1 == best[i] && ok(pos(i), pos(j)))?;
        i = next;
    }
    out.push(height);
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The stack both ways: split at a middle target, and on one thread.
    fn split_and_not(
        s: &Surface,
        m: &Metric,
        p: &SliceParams,
        targets: &[f64],
    ) -> (LayerStack, LayerStack) {
        let split = adaptive_stack_through(s, m, p, targets);
        SPLIT_SWEEP.set(false);
        let one = adaptive_stack_through(s, m, p, targets);
        SPLIT_SWEEP.set(true);
        (split, one)
    }

    #[test]
    fn a_sweep_split_at_a_target_equals_one_thread() {
        let s = Surface::new(&crate::shapes::sphere(10.0, 300, 400));
        assert!(s.facets.len() > crate::stack::PARALLEL_FACETS);
        let p = SliceParams::default();
        for q in [0.2, 0.5, 1.0] {
            let m = Metric::Volumetric { quality: q };
            for targets in [&[][..], &[10.0][..], &[3.05, 9.87, 10.0, 14.2][..]] {
                let (split, one) = split_and_not(&s, &m, &p, targets);
                assert_eq!(split.tops, one.tops, "Q {q}, targets {targets:?}");
            }
        }
        // Every layer h_min and a target off the 0.1 mm grid: the run below
        // it cannot end there, so the runs above are swept again after it.
        let m = Metric::Volumetric { quality: 0.0 };
        let (split, one) = split_and_not(&s, &m, &p, &[10.05]);
        assert_eq!(split.tops, one.tops);
        assert!(!split.tops.iter().any(|&t| (t - 10.05).abs() < 1e-9));
    }
    use crate::shapes;
    use crate::stack::violations;

    /// What the sweep proves, the bound check finds: no pair where it proved
    /// every layer, on shapes, metrics, targets and heights that take each
    /// way to the top, the split sweep included; and the spread at Q 0,
    /// which breaks the bound, is never proved.
    #[test]
    fn a_proved_stack_has_no_violations() {
        let meshes = [
            shapes::sphere(10.0, 300, 400),
            shapes::sphere(7.33, 40, 60),
            shapes::cone(30.0, 9.87, 48),
            shapes::cone(75.0, 4.03, 48),
            shapes::fig6_tower(3.3, 0.05, 32),
            shapes::merge(&[
                shapes::cuboid(10.0, 10.0, 5.05),
                shapes::cone(60.0, 7.77, 40),
            ]),
        ];
        let metrics = [
            Metric::Volumetric { quality: 0.0 },
            Metric::Volumetric { quality: 0.3 },
            Q5,
            Metric::Volumetric { quality: 1.0 },
            Metric::Cusp { c_max: 0.02 },
            Metric::Cusp { c_max: 0.1 },
        ];
        let (mut proved, mut not) = (0, 0);
        for mesh in &meshes {
            let s = Surface::new(mesh);
            let mid = 0.5 * s.height;
            for m in &metrics {
                for targets in [vec![], vec![mid], vec![0.61, mid + 0.137]] {
                    let (stack, ok) = adaptive_stack_proved(&s, m, &P, &targets);
                    assert_eq!(stack.tops, adaptive_stack_through(&s, m, &P, &targets).tops);
                    let v = violations(&s, &stack, m, &P.limits);
                    if ok {
                        proved += 1;
                        assert_eq!(v.pairs, 0, "{m:?}, targets {targets:?}: proved, yet {v:?}");
                    } else {
                        not += 1;
                    }
                }
            }
        }
        // Both outcomes occur (Q 0 on heights off the h_min grid spreads).
        assert!(proved > 50 && not > 0, "proved {proved}, not {not}");
        let s = Surface::new(&shapes::cone(45.0, 5.05, 32));
        let q0 = Metric::Volumetric { quality: 0.0 };
        let (stack, ok) = adaptive_stack_proved(&s, &q0, &P, &[]);
        assert!(violations(&s, &stack, &q0, &P.limits).pairs > 0);
        assert!(!ok);
    }

    const P: SliceParams = SliceParams {
        limits: HeightLimits { min: 0.1, max: 0.3 },
        first_layer: 0.2,
    };
    const Q5: Metric = Metric::Volumetric { quality: 0.5 };

    fn check_invariants(stack: &LayerStack, height: f64, p: &SliceParams) {
        assert!(
            (stack.top() - height).abs() < 1e-9,
            "top {} vs {height}",
            stack.top()
        );
        let h = stack.heights();
        assert!((h[0] - p.first_layer.min(height)).abs() < 1e-12);
        for (i, x) in h.iter().enumerate().skip(1) {
            assert!(
                *x >= p.limits.min - 1e-9 && *x <= p.limits.max + 1e-9,
                "layer {i} height {x}"
            );
        }
    }

    #[test]
    fn vertical_prism_is_all_h_max() {
        // Walls have n_z = 0: at Q = 0.5 they allow Δ/C_r > h_max.
        let mesh = shapes::prism(5.0, 20.3, 32);
        let s = Surface::new(&mesh);
        let st = adaptive_stack(&s, &Q5, &P);
        check_invariants(&st, 20.3, &P);
        for h in &st.heights()[1..] {
            assert!((h - 0.3).abs() < 1e-9, "{h}");
        }
        assert_eq!(st.len(), 1 + 67);
    }

    #[test]
    fn horizontal_step_inside_a_layer_gets_the_n_z_1_bound() {
        // A box on a wider box: the step's horizontal face (n_z = 1) sits at
        // z = 5.05. Either a layer ends exactly there (it reproduces the face),
        // or the layer containing it is no thicker than the n_z = 1 limit.
        let lower = shapes::cuboid(20.0, 20.0, 5.05);
        let mut upper = shapes::cuboid(10.0, 10.0, 5.0);
        for t in &mut upper.triangles {
            for v in t.iter_mut() {
                v.z += 5.05;
            }
        }
        let mesh = shapes::merge(&[lower, upper]);
        let s = Surface::new(&mesh);
        let st = adaptive_stack(&s, &Q5, &P);
        check_invariants(&st, 10.05, &P);
        let bound = Q5.limit(1.0, &P.limits);
        let zs = 5.05;
        let on_boundary = st.tops.iter().any(|t| (t - zs).abs() < 1e-9);
        let containing = st.layers().find(|(b, t)| *b < zs && *t > zs);
        assert!(
            on_boundary || containing.is_some_and(|(b, t)| t - b <= bound + 1e-12),
            "{:?}",
            containing
        );
        assert_eq!(violations(&s, &st, &Q5, &P.limits).pairs, 0);
    }

    #[test]
    fn cone_flank_follows_eq4_exactly() {
        for &angle in &[10.0, 30.0, 45.0, 60.0, 80.0] {
            let height = 15.0;
            let mesh = shapes::cone(angle, height, 48);
            let s = Surface::new(&mesh);
            // All flank facets share one |n_z| (the faceted cone's exact value).
            let flank_nz = s
                .facets
                .iter()
                .filter(|f| f.z_max > f.z_min)
                .map(|f| f.n_z)
                .fold(0.0f64, f64::max);
            let expect = P.limits.clamp(Q5.limit(flank_nz, &P.limits));
            let st = adaptive_stack(&s, &Q5, &P);
            check_invariants(&st, height, &P);
            let hs = st.heights();
            // Every layer but the first and the last two (top adjustment) is the eq. 4 height.
            for (i, h) in hs.iter().enumerate().take(hs.len() - 2).skip(1) {
                assert!(
                    (h - expect).abs() < 1e-12,
                    "angle {angle}: layer {i} = {h}, eq. 4 gives {expect}"
                );
            }
        }
    }

    #[test]
    fn sphere_heights_follow_latitude_at_shrinking_tolerance() {
        // Analytic: at height z on a sphere of radius R, |n_z| = |z − R| / R;
        // a layer [b, t] is as thick as its worst point allows.
        let r = 10.0;
        let analytic = |b: f64, t: f64| {
            let nz = ((b - r).abs().max((t - r).abs()) / r).min(1.0);
            P.limits.clamp(Q5.limit(nz, &P.limits))
        };
        let mut prev_err = f64::INFINITY;
        for &rings in &[16usize, 64, 256] {
            let s = Surface::new(&shapes::sphere(r, rings, 4 * rings));
            let st = adaptive_stack(&s, &Q5, &P);
            check_invariants(&st, 2.0 * r, &P);
            let n = st.len();
            let err = st
                .layers()
                .enumerate()
                .filter(|(i, _)| *i > 0 && *i + 2 < n)
                .map(|(_, (b, t))| ((t - b) - analytic(b, t)).abs())
                .fold(0.0f64, f64::max);
            let tol = 3.0 * std::f64::consts::PI * r / rings as f64 * 0.01;
            assert!(err < tol, "rings {rings}: max error {err} ≥ {tol}");
            assert!(err < prev_err);
            prev_err = err;
        }
    }

    #[test]
    fn fig6_layer_ends_at_the_shallow_facets_bottom() {
        // Steep flank below z = 3.45, shallow shoulder above. Below, layers
        // are 0.3 (bottoms 0.2, 0.5, …, 3.2); the layer from 3.2 would be 0.3
        // but the shoulder allows only ~0.17, which would end the layer at
        // ~3.37, below the shoulder: the layer ends at the shoulder (3.45).
        let mesh = shapes::fig6_tower(3.45, 0.8, 64);
        let s = Surface::new(&mesh);
        let st = adaptive_stack(&s, &Q5, &P);
        assert!(
            st.tops.iter().any(|t| (t - 3.45).abs() < 1e-9),
            "{:?}",
            &st.tops[..14]
        );
        let i = st
            .tops
            .iter()
            .position(|t| (t - 3.45).abs() < 1e-9)
            .unwrap();
        assert!((st.tops[i - 1] - 3.2).abs() < 1e-9);
        assert_eq!(violations(&s, &st, &Q5, &P.limits).pairs, 0);
    }

    #[test]
    fn uniform_ends_at_the_top() {
        let st = uniform_stack(10.05, 0.2, &P);
        check_invariants(&st, 10.05, &P);
        // 0.2 + 49 × 0.2 = 10.0 leaves 0.05 < h_min: the tail is re-spread.
        assert!(st
            .heights()
            .iter()
            .skip(1)
            .all(|h| *h <= 0.2 + 1e-12 && *h >= 0.1 - 1e-12));
        let st = uniform_stack(10.0, 0.2, &P);
        assert_eq!(st.len(), 50);
    }

    #[test]
    fn tiny_objects() {
        let st = uniform_stack(0.15, 0.2, &P);
        assert_eq!(st.tops, vec![0.15]);
        let st = uniform_stack(0.25, 0.2, &P);
        assert_eq!(st.tops, vec![0.25]);
        let st = uniform_stack(0.3, 0.2, &P);
        assert_eq!(st.len(), 2);
    }

    #[test]
    fn lattice_tail_finds_a_valid_end() {
        // A band of facets allowing only 0.12 mm between z = 2 and 3.03, the
        // greedy layers below it at 0.3; the top at 3.03 must be reached.
        let facets: Vec<Facet> = (0..20)
            .map(|i| Facet {
                z_min: 2.0 + i as f64 * 0.05,
                z_max: 2.0 + i as f64 * 0.05 + 0.06,
                n_z: 0.7,
                area: 1.0,
            })
            .collect();
        let allowed = |_: &Facet| 0.12;
        let tops = vec![
            0.2, 0.5, 0.8, 1.1, 1.4, 1.7, 2.0, 2.12, 2.24, 2.36, 2.48, 2.6, 2.72, 2.84, 2.96,
        ];
        let t = lattice_tail(&tops, 3.03, &facets, allowed, &P).expect("a tail exists");
        assert_eq!(*t.last().unwrap(), 3.03);
        let st = LayerStack::from_tops(t);
        for (i, (b, top)) in st.layers().enumerate().skip(1) {
            let h = top - b;
            assert!((0.1 - 1e-5..=0.3 + 1e-9).contains(&h), "layer {i}: {h}");
            for f in &facets {
                if f.z_min < top - TOUCH_EPS && f.z_max > b + TOUCH_EPS {
                    assert!(h <= 0.12 + 1e-9, "layer {i} [{b}, {top}] = {h}");
                }
            }
        }
    }
}
