//! Layer height gradation (paper section VI-B): every layer top on the
//! printer's Z grid, so every layer height is a whole number of Z steps.
//!
//! Tops are rounded, not heights: rounding each height would carry its error
//! into every top above it (0.15 mm layers on a 0.04 mm grid would all become
//! 0.16 mm and the stack would drift 1 mm every 15 mm). Rounding the tops keeps
//! each graded top within half a step of an original one wherever the limits
//! allow.
//!
//! Limits: each layer above the first is at least one step and at least
//! `h_min`, at most `h_max`; limits that are not multiples of the step are
//! replaced by the nearest multiples inside them (`h_min` 0.1 on a 0.04 grid
//! is 0.12, `h_max` 0.3 is 0.28). Where a rounded top would make a layer too
//! thin the original top is merged into the next layer; where it would make
//! one too thick the span is split evenly. The last top is the object's top:
//! when that is off the grid (the object's height is not a whole number of
//! steps) it is the one top off it, and the last layer is held within the
//! true limits instead.
//!
//! ```
//! use varilayer::curve::grade;
//! use varilayer::stack::{HeightLimits, LayerStack};
//! let stack = LayerStack::from_heights(&[0.2, 0.13, 0.17, 0.21, 0.29]);
//! let graded = grade(&stack, 0.04, &HeightLimits { min: 0.04, max: 0.32 }).unwrap();
//! // Every top is a multiple of the 0.04 mm step.
//! for z in &graded.tops {
//!     assert!((z / 0.04 - (z / 0.04).round()).abs() < 1e-9);
//! }
//! ```

use crate::stack::metric::HeightLimits;
use crate::stack::LayerStack;

/// Why a stack cannot be graded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GradeError {
    /// The step is not a positive number.
    #[error("Z step {0} must be a positive number of mm (or give --z-steps-per-mm N > 0)")]
    BadStep(f64),
    /// No multiple of the step lies inside the height limits.
    #[error("no multiple of the Z step {step} mm lies between the layer limits {min} and {max} mm; widen --min-height/--max-height or use a finer step")]
    NoMultiple {
        /// The step.
        step: f64,
        /// h_min.
        min: f64,
        /// h_max.
        max: f64,
    },
}

/// The limits in whole steps: `(⌈h_min/s⌉ at least 1, ⌊h_max/s⌋)`.
pub fn graded_limits(step: f64, limits: &HeightLimits) -> Result<(i64, i64), GradeError> {
    if !(step > 0.0 && step.is_finite()) {
        return Err(GradeError::BadStep(step));
    }
    let lo = ((limits.min / step) - 1e-9).ceil().max(1.0) as i64;
    let hi = ((limits.max / step) + 1e-9).floor() as i64;
    if hi < lo {
        return Err(GradeError::NoMultiple {
            step,
            min: limits.min,
            max: limits.max,
        });
    }
    Ok((lo, hi))
}

/// Grades any stack (adaptive, edited, uniform) to the Z grid of `step` mm.
pub fn grade(
    stack: &LayerStack,
    step: f64,
    limits: &HeightLimits,
) -> Result<LayerStack, GradeError> {
    grade_with(stack, step, limits, |_, _| true)
}

/// [`grade`] that rounds a top down, by whole steps as far as the limits
/// allow, wherever the nearest grid top would give a layer `[b, t]` that
/// `fits(b, t)` rejects (keep-the-bound mode passes the volumetric bound,
/// [`crate::curve::BoundCap::checker`]). The last layers, fitted to the object's
/// top, take the split nearest the original layer count that fits.
pub fn grade_with(
    stack: &LayerStack,
    step: f64,
    limits: &HeightLimits,
    fits: impl FnMut(f64, f64) -> bool,
) -> Result<LayerStack, GradeError> {
    grade_through(stack, step, limits, fits, &[])
}

/// [`grade_with`] that keeps each of `targets` (heights on the grid, such as
/// the flat faces of [`crate::flats::flat_targets`]) that is a top of the
/// stack as a graded top: the stack is graded run by run between them, each
/// run fitted to its end as the stack is fitted to the object's top.
pub fn grade_through(
    stack: &LayerStack,
    step: f64,
    limits: &HeightLimits,
    mut fits: impl FnMut(f64, f64) -> bool,
    targets: &[f64],
) -> Result<LayerStack, GradeError> {
    graded_limits(step, limits)?;
    let n = stack.len();
    // Each target claims the interior top nearest it within half a step; the
    // graded run ends at the target itself.
    let mut anchors: Vec<(usize, f64)> = Vec::new();
    for &t in targets {
        let i = stack.tops.partition_point(|x| *x < t);
        let near = [i.saturating_sub(1), i]
            .into_iter()
            .filter(|&k| k >= 1 && k + 1 < n)
            .min_by(|&a, &b| {
                (stack.tops[a] - t)
                    .abs()
                    .total_cmp(&(stack.tops[b] - t).abs())
            });
        if let Some(k) = near {
            if (stack.tops[k] - t).abs() <= 0.5 * step + 1e-9
                && anchors.last().is_none_or(|&(j, _)| j < k)
            {
                anchors.push((k, t));
            }
        }
    }
    anchors.push((n.saturating_sub(1), stack.top()));
    let run_of = |start: usize, end: (usize, f64)| {
        let mut tops = stack.tops[start..=end.0].to_vec();
        *tops.last_mut().expect("a run has tops") = end.1;
        if start > 0 {
            // The previous run ended at its target.
            tops[0] = anchors
                .iter()
                .find(|a| a.0 == start)
                .map_or(tops[0], |a| a.1);
        }
        LayerStack::from_tops(tops)
    };
    let mut tops: Vec<f64> = Vec::with_capacity(n);
    let mut start = 0;
    let last = anchors.len() - 1;
    for k in 0..=last {
        let (graded, fitted) = grade_run(&run_of(start, anchors[k]), step, limits, &mut fits)?;
        if !fitted && k < last {
            // No graded run that fits ends at this target: it joins the next
            // run if that one fits; where neither does, the target is kept.
            let (_, next_fits) =
                grade_run(&run_of(start, anchors[k + 1]), step, limits, &mut fits)?;
            if next_fits {
                continue;
            }
        }
        // The run's first top is the previous run's last.
        let skip = usize::from(start > 0);
        tops.extend_from_slice(&graded.tops[skip..]);
        start = anchors[k].0;
    }
    Ok(LayerStack::from_tops(tops))
}

/// Grades one run: its first top is rounded to the grid (and kept, when it is
/// a previous run's end, which is on the grid already), its last is kept.
/// Also says whether every graded layer passes `fits`.
fn grade_run(
    stack: &LayerStack,
    step: f64,
    limits: &HeightLimits,
    mut fits: impl FnMut(f64, f64) -> bool,
) -> Result<(LayerStack, bool), GradeError> {
    let (lo, hi) = graded_limits(step, limits)?;
    let top = stack.top();
    let n = stack.len();
    if n <= 1 {
        return Ok((stack.clone(), true));
    }
    let grid = |t: f64| (t / step).round() as i64;
    let first = grid(stack.tops[0]).max(1);
    if first as f64 * step >= top {
        return Ok((LayerStack::from_tops(vec![top]), true));
    }
    let mut g = vec![first];
    for (i, &t) in stack.tops[1..n - 1].iter().enumerate() {
        let d = grid(t);
        // The next original layer is at least the thickest multiple: what a
        // clamped layer leaves over rides along into it.
        let next_thick = stack.tops[i + 2] - t >= hi as f64 * step - 1e-9;
        // Reach the rounded top in one layer; a top closer than one thinnest
        // layer to the previous one is merged into the next layer.
        let mut clamped = false;
        loop {
            let prev = *g.last().expect("never empty");
            let span = d - prev;
            if span < lo || (clamped && next_thick && span < hi) {
                break;
            }
            // A span wider than the thickest multiple takes one thickest
            // layer, and what is left joins the next layer: splitting it
            // evenly would add a layer where one covers it.
            let mut c = d.min(prev + hi);
            while c > prev + lo && !fits(prev as f64 * step, c as f64 * step) {
                c -= 1;
            }
            g.push(c);
            if c == d {
                break;
            }
            clamped = true;
        }
    }
    let f_min = step.max(limits.min) - 1e-9;
    let f_max = limits.max + 1e-9;
    // Fit the last layers to the top: the split nearest the original layer
    // count that stays in the limits and fits, popping graded tops (never the
    // first) until one does. If none fits within a few pops, the first split
    // within the limits is taken.
    let kept = g.clone();
    let mut fallback: Option<Vec<i64>> = None;
    let mut chosen: Option<Vec<i64>> = None;
    let mut pops = 0;
    'search: loop {
        let base = *g.last().expect("never empty");
        let rest = top - base as f64 * step;
        // The layer count the original layers above the base ask for, at
        // their mean height held to the thickest multiple: counting the
        // original tops instead would split what one graded layer covers.
        let above = stack
            .tops
            .partition_point(|&t| t <= base as f64 * step + 1e-9);
        let original = if above >= 1 && above < n {
            let mean = (top - stack.tops[above - 1]) / (n - above) as f64;
            ((rest / mean.min(hi as f64 * step)).round() as usize).max(1)
        } else {
            n - above
        };
        for (m, p) in last_spans(rest, step, lo, hi, f_min, f_max, original) {
            let mut cand = g.clone();
            if m > 1 {
                push_split(&mut cand, p, m - 1);
            }
            let from = g.len() - 1;
            let ok = cand[from..]
                .iter()
                .map(|&k| k as f64 * step)
                .chain([top])
                .collect::<Vec<f64>>()
                .windows(2)
                .all(|w| fits(w[0], w[1]));
            if ok {
                chosen = Some(cand);
                break 'search;
            }
            fallback.get_or_insert(cand);
        }
        if g.len() == 1 || (fallback.is_some() && pops >= 20) {
            break;
        }
        g.pop();
        pops += 1;
    }
    let fitted = chosen.is_some();
    let g = chosen.or(fallback).unwrap_or_else(|| {
        // No split fits anywhere: only possible when h_min and h_max share a
        // single multiple (every layer that one height) and the object's
        // height is not reachable with it. Keep the tops and make the last
        // layer as close to the limits as the grid allows.
        let mut g = kept;
        let base = *g.last().expect("never empty");
        let (m, p) = closest_last_span(top - base as f64 * step, step, lo, hi, f_min, f_max);
        if m > 1 {
            push_split(&mut g, p, m - 1);
        }
        g
    });
    let mut tops: Vec<f64> = g.iter().map(|&k| k as f64 * step).collect();
    tops.push(top);
    let fitted = fitted && tops.windows(2).all(|w| fits(w[0], w[1]));
    Ok((LayerStack::from_tops(tops), fitted))
}

/// Splits `span` steps into `m` whole-step parts as evenly as possible and
/// appends the tops.
fn push_split(g: &mut Vec<i64>, span: i64, m: i64) {
    let base = *g.last().expect("never empty");
    for i in 1..=m {
        g.push(base + span * i / m);
    }
}

/// Candidate splits of the span `rest` (mm) below the top, best first: layer
/// count `m` and whole steps `p` of the first `m − 1` layers, the last layer
/// being `rest − p·step` in `[f_min, f_max]`; counts nearest the original one
/// first.
fn last_spans(
    rest: f64,
    step: f64,
    lo: i64,
    hi: i64,
    f_min: f64,
    f_max: f64,
    original: usize,
) -> Vec<(i64, i64)> {
    let m_max = ((rest / step) as i64 / lo + 1).max(1);
    let mut order: Vec<i64> = (1..=m_max).collect();
    order.sort_by_key(|&m| ((m - original as i64).abs(), m));
    order
        .into_iter()
        .filter_map(|m| {
            let p_lo = ((m - 1) * lo).max(((rest - f_max) / step).ceil() as i64);
            let p_hi = ((m - 1) * hi).min(((rest - f_min) / step).floor() as i64);
            if p_lo > p_hi {
                return None;
            }
            let even = ((m - 1) as f64 / m as f64 * rest / step).round() as i64;
            Some((m, even.clamp(p_lo, p_hi)))
        })
        .collect()
}

/// Like [`last_spans`] when nothing fits: the split whose last layer is
/// nearest `[f_min, f_max]`.
fn closest_last_span(rest: f64, step: f64, lo: i64, hi: i64, f_min: f64, f_max: f64) -> (i64, i64) {
    let m_max = ((rest / step) as i64 / lo + 2).max(1);
    let mid = 0.5 * (f_min + f_max);
    (1..=m_max)
        .map(|m| {
            let p = (((rest - mid) / step).round() as i64).clamp((m - 1) * lo, (m - 1) * hi);
            let f = rest - p as f64 * step;
            let miss = (f_min - f).max(f - f_max).max(0.0);
            (miss, m, p)
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, m, p)| (m, p))
        .unwrap_or((1, 0))
}

#[cfg(test)]
mod tests {
    use super::*;

    const L: HeightLimits = HeightLimits { min: 0.1, max: 0.3 };

    #[test]
    fn limits_move_inside_to_multiples() {
        assert_eq!(graded_limits(0.04, &L), Ok((3, 7)));
        assert_eq!(graded_limits(0.05, &L), Ok((2, 6)));
        assert_eq!(
            graded_limits(0.5, &L).unwrap_err(),
            GradeError::NoMultiple {
                step: 0.5,
                min: 0.1,
                max: 0.3
            }
        );
        assert!(graded_limits(0.0, &L).is_err());
        // A step above h_min: one step is the thinnest layer.
        assert_eq!(graded_limits(0.15, &L), Ok((1, 2)));
    }

    #[test]
    fn uniform_stack_does_not_drift() {
        // 0.15 mm layers on a 0.04 grid: rounding heights would give 0.16 each
        // (+0.01 per layer, 13 mm over 200 mm); rounding tops stays within s/2.
        let stack = LayerStack::from_heights(&vec![0.15; 1334]);
        let g = grade(&stack, 0.04, &L).unwrap();
        assert_eq!(g.top(), stack.top());
        let mut worst = 0.0f64;
        for &t in &g.tops[..g.len() - 1] {
            let k = stack.tops.partition_point(|&x| x < t);
            let near = [k.saturating_sub(1), k.min(stack.len() - 1)]
                .iter()
                .map(|&i| (stack.tops[i] - t).abs())
                .fold(f64::INFINITY, f64::min);
            worst = worst.max(near);
        }
        assert!(worst <= 0.02 + 1e-9, "{worst}");
        // 200.1 mm is off the grid: the last layer alone is off it, within
        // the true limits.
        let h = g.heights();
        for h in &h[1..h.len() - 1] {
            let k = h / 0.04;
            assert!(
                (k - k.round()).abs() < 1e-6 && (0.12 - 1e-9..=0.28 + 1e-9).contains(h),
                "{h}"
            );
        }
        assert!((0.1..=0.3).contains(&h[h.len() - 1]));
    }

    #[test]
    fn thin_layers_become_the_nearest_multiple_inside() {
        let stack = LayerStack::from_heights(&[0.2, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]);
        let g = grade(&stack, 0.04, &L).unwrap();
        assert_eq!(g.top(), stack.top());
        for h in &g.heights()[1..] {
            assert!(*h >= 0.12 - 1e-9, "{h}");
        }
    }
}
