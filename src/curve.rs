//! The height curve h(z) of paper section VI-A: a cubic spline through
//! spatially stable interpolation points, smoothing, edits, and the layers read
//! back from it.
//!
//! ## Interpolation points
//! A stack's layers become points `(z_i, h_i)`: each layer above the fixed
//! first one gives its top `z_i` and its height `h_i` ([`HeightCurve::from_stack`]).
//! Edits change the values, never the positions. Reading the layers back
//! (see [`layers_from_curve`]) asks the curve for a layer's height at that
//! layer's own top, so with no smoothing and no edits the curve gives back the
//! stack it was made from.
//!
//! ## The spline
//! The curve is the cubic spline through the (smoothed) values with zero slope
//! at both ends, as Slic3r 1.3's `LayerHeightSpline` (BC_ZERO_FIRST). With
//! knots at the interpolation points this is the one interpolating element of
//! the cubic B-spline space on those knots; it is stored in its
//! piecewise-polynomial form (values and second derivatives at the knots),
//! which evaluates in `O(log n)` without de Boor's recursion. Outside the
//! points the curve keeps its end values (zero slope continued).
//!
//! ## Smoothing
//! Strength `S` (mm) is a cutoff wavelength: the values are replaced by the
//! minimiser of `Σ w_i (g_i − h_i)² + λ ∫ g''² dz` (Reinsch's smoothing spline)
//! with `w_i` the z-extent each point stands for and `λ = (S/2π)⁴`. With these
//! weights the objective approximates `∫ (g − h)² dz + λ ∫ g''² dz`, whose
//! frequency response is `1/(1 + λ k⁴)`: ripples of wavelength `S` are halved,
//! longer ones pass, shorter ones vanish, independently of how many layers
//! there are. `S = 0` keeps the values as they are. The smoothed values are
//! then interpolated with zero-slope ends like unsmoothed ones.
//!
//! ## Edits
//! Edits ([`Edit`]) apply in order to the curve's value at every z:
//! `h ← h + (t − h)·w(z)` with the edit's weight `w`. At each interpolation
//! point that is exactly the modifier's formula on `h_i`. Applying the weight to
//! the curve, instead of re-fitting a spline through the edited values, keeps
//! an edit exactly local: a re-fitted interpolating cubic ripples outward over
//! the whole object (each knot passes roughly a quarter of a change on), while
//! here nothing outside the edit's range moves.
//!
//! ## Keep the bound
//! Smoothing raises thin layers next to thick ones and so breaks the
//! volumetric bound (Slic3r 1.3 does this to 3DBenchy). With a [`BoundCap`],
//! each layer read from the curve is lowered to the largest height the facets
//! it crosses allow, wherever the curve asks for more, except inside an
//! edit's range, where the user's value wins.
//!
//! ```
//! use varilayer::curve::{layers_from_curve, parse_edit, HeightCurve};
//! use varilayer::stack::{LayerStack, SliceParams};
//! let params = SliceParams::default();
//! let stack = LayerStack::from_heights(&[0.2; 50]); // 10 mm of 0.2 mm layers
//! let curve = HeightCurve::from_stack(&stack).unwrap();
//! // Fig. 9's linear modifier: 0.1 mm layers from z = 4 to z = 6.
//! let edited = curve.with_edits(&[parse_edit("linear:from=4,to=6,h=0.1").unwrap()]);
//! let layers = layers_from_curve(&edited, 10.0, &params, None);
//! assert_eq!(layers.len(), 60);
//! assert!((layers.top() - 10.0).abs() < 1e-9);
//! ```

pub mod edit;
pub mod grade;

pub use edit::{parse_edit, Edit, EditError};
pub use grade::{grade, GradeError};

use crate::stack::metric::{HeightLimits, Metric};
use crate::stack::slicing::SliceParams;
use crate::stack::surface::{Facet, Surface};
use crate::stack::{allowed_height, LayerStack, TOUCH_EPS};

/// A height curve h(z): cubic spline with zero-slope ends through fixed
/// interpolation points, optionally smoothed, with edits on top.
#[derive(Clone, Debug, PartialEq)]
pub struct HeightCurve {
    /// Positions of the interpolation points, strictly increasing, mm.
    z: Vec<f64>,
    /// Values at the points after smoothing (before edits), mm.
    v: Vec<f64>,
    /// Second derivatives of the spline at the points.
    m: Vec<f64>,
    /// The values the curve was made from (before smoothing).
    raw: Vec<f64>,
    /// Edits, in the order they apply.
    edits: Vec<Edit>,
}

/// Why a curve cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CurveError {
    /// No interpolation points.
    #[error("a height curve needs at least one interpolation point")]
    Empty,
    /// Positions not strictly increasing.
    #[error("interpolation point {index} at z = {z} mm is not above the previous one; give points in increasing z")]
    NotIncreasing {
        /// Index of the offending point.
        index: usize,
        /// Its z.
        z: f64,
    },
    /// A value that is not a positive finite number.
    #[error("interpolation point {index} has height {h}; heights must be positive numbers of mm")]
    BadHeight {
        /// Index of the offending point.
        index: usize,
        /// Its height.
        h: f64,
    },
    /// A negative or non-finite smoothing strength.
    #[error("smoothing strength {0} must be a number of mm ≥ 0")]
    BadStrength(f64),
}

impl HeightCurve {
    /// Interpolation points from a stack: one per layer above the first, at
    /// the layer's top, carrying its height. A stack of just a first layer
    /// gives one point carrying the first layer's height.
    pub fn from_stack(stack: &LayerStack) -> Result<HeightCurve, CurveError> {
        let pts: Vec<(f64, f64)> = stack.layers().skip(1).map(|(b, t)| (t, t - b)).collect();
        if pts.is_empty() {
            let (b, t) = stack.layers().next().ok_or(CurveError::Empty)?;
            return HeightCurve::from_points(&[(t, t - b)]);
        }
        HeightCurve::from_points(&pts)
    }

    /// A curve through `(z, h)` points (z strictly increasing, h > 0).
    pub fn from_points(points: &[(f64, f64)]) -> Result<HeightCurve, CurveError> {
        if points.is_empty() {
            return Err(CurveError::Empty);
        }
        for (i, &(z, h)) in points.iter().enumerate() {
            if !(h > 0.0 && h.is_finite()) {
                return Err(CurveError::BadHeight { index: i, h });
            }
            if !z.is_finite() || (i > 0 && z <= points[i - 1].0) {
                return Err(CurveError::NotIncreasing { index: i, z });
            }
        }
        let z: Vec<f64> = points.iter().map(|p| p.0).collect();
        let v: Vec<f64> = points.iter().map(|p| p.1).collect();
        let m = clamped_moments(&z, &v);
        Ok(HeightCurve {
            z,
            raw: v.clone(),
            v,
            m,
            edits: Vec::new(),
        })
    }

    /// The same points smoothed with strength `s` (cutoff wavelength, mm; see
    /// the module docs). Replaces any earlier smoothing; keeps the edits.
    pub fn smoothed(&self, s: f64) -> Result<HeightCurve, CurveError> {
        if !(s >= 0.0 && s.is_finite()) {
            return Err(CurveError::BadStrength(s));
        }
        let v = if s == 0.0 {
            self.raw.clone()
        } else {
            smooth_values(
                &self.z,
                &self.raw,
                (s / (2.0 * std::f64::consts::PI)).powi(4),
            )
        };
        let m = clamped_moments(&self.z, &v);
        Ok(HeightCurve {
            z: self.z.clone(),
            raw: self.raw.clone(),
            v,
            m,
            edits: self.edits.clone(),
        })
    }

    /// The curve with `edits` applied after the ones it already has.
    pub fn with_edits(&self, edits: &[Edit]) -> HeightCurve {
        let mut c = self.clone();
        c.edits.extend_from_slice(edits);
        c
    }

    /// The edits, in order.
    pub fn edits(&self) -> &[Edit] {
        &self.edits
    }

    /// The interpolation points with their current values (smoothing and
    /// edits applied): the values an editor shows and a profile stores.
    pub fn points(&self) -> Vec<(f64, f64)> {
        self.z.iter().map(|&z| (z, self.eval(z))).collect()
    }

    /// The range of z the points cover.
    pub fn span(&self) -> (f64, f64) {
        (self.z[0], self.z[self.z.len() - 1])
    }

    /// The spline before edits at `z` (constant outside the points).
    pub fn base(&self, z: f64) -> f64 {
        self.base_with_deriv(z).0
    }

    /// h(z): the spline with every edit applied in order.
    pub fn eval(&self, z: f64) -> f64 {
        let mut h = self.base(z);
        for e in &self.edits {
            h = e.apply(h, z);
        }
        h
    }

    /// dh/dz, the exact derivative of [`eval`](Self::eval) (one-sided from
    /// above where an edit's weight has a kink or a step).
    pub fn deriv(&self, z: f64) -> f64 {
        let (mut h, mut d) = self.base_with_deriv(z);
        for e in &self.edits {
            let (w, dw) = e.weight_with_deriv(z);
            let t = e.target();
            // d/dz [h + (t − h)·w] = h'(1 − w) + (t − h)·w'
            d = d * (1.0 - w) + (t - h) * dw;
            h += (t - h) * w;
        }
        d
    }

    fn base_with_deriv(&self, z: f64) -> (f64, f64) {
        let n = self.z.len();
        if n == 1 || z <= self.z[0] {
            return (self.v[0], 0.0);
        }
        if z >= self.z[n - 1] {
            return (self.v[n - 1], 0.0);
        }
        // Interval i with z_i <= z < z_{i+1}.
        let i = self.z.partition_point(|&k| k <= z) - 1;
        let (z0, z1) = (self.z[i], self.z[i + 1]);
        let (y0, y1) = (self.v[i], self.v[i + 1]);
        let (m0, m1) = (self.m[i], self.m[i + 1]);
        let d = z1 - z0;
        let a = z1 - z;
        let b = z - z0;
        let c0 = y0 / d - m0 * d / 6.0;
        let c1 = y1 / d - m1 * d / 6.0;
        let h = m0 * a * a * a / (6.0 * d) + m1 * b * b * b / (6.0 * d) + c0 * a + c1 * b;
        let dh = -m0 * a * a / (2.0 * d) + m1 * b * b / (2.0 * d) - c0 + c1;
        (h, dh)
    }
}

/// Second derivatives of the cubic spline through `(z, y)` with zero slope at
/// both ends (tridiagonal system, Thomas algorithm; diagonally dominant, so no
/// pivoting is needed).
fn clamped_moments(z: &[f64], y: &[f64]) -> Vec<f64> {
    let n = z.len();
    if n < 2 {
        return vec![0.0; n];
    }
    let d: Vec<f64> = z.windows(2).map(|w| w[1] - w[0]).collect();
    let s: Vec<f64> = (0..n - 1).map(|i| (y[i + 1] - y[i]) / d[i]).collect();
    let mut sub = vec![0.0; n];
    let mut diag = vec![0.0; n];
    let mut sup = vec![0.0; n];
    let mut rhs = vec![0.0; n];
    diag[0] = 2.0 * d[0];
    sup[0] = d[0];
    rhs[0] = 6.0 * s[0];
    for i in 1..n - 1 {
        sub[i] = d[i - 1];
        diag[i] = 2.0 * (d[i - 1] + d[i]);
        sup[i] = d[i];
        rhs[i] = 6.0 * (s[i] - s[i - 1]);
    }
    sub[n - 1] = d[n - 2];
    diag[n - 1] = 2.0 * d[n - 2];
    rhs[n - 1] = -6.0 * s[n - 2];
    for i in 1..n {
        let f = sub[i] / diag[i - 1];
        diag[i] -= f * sup[i - 1];
        rhs[i] -= f * rhs[i - 1];
    }
    let mut m = vec![0.0; n];
    m[n - 1] = rhs[n - 1] / diag[n - 1];
    for i in (0..n - 1).rev() {
        m[i] = (rhs[i] - sup[i] * m[i + 1]) / diag[i];
    }
    m
}

/// Reinsch's smoothing spline values: minimise `Σ w_i (g_i − y_i)² + λ ∫ g''²`
/// with `w_i` the z-extent point i stands for. Solves the pentadiagonal
/// `(R + λ Qᵀ W⁻¹ Q) γ = Qᵀ y` and returns `g = y − λ W⁻¹ Q γ`.
fn smooth_values(z: &[f64], y: &[f64], lambda: f64) -> Vec<f64> {
    let n = z.len();
    if n < 3 || lambda == 0.0 {
        return y.to_vec();
    }
    let d: Vec<f64> = z.windows(2).map(|w| w[1] - w[0]).collect();
    let w: Vec<f64> = (0..n)
        .map(|i| {
            let lo = if i > 0 { d[i - 1] } else { 0.0 };
            let hi = if i + 1 < n { d[i] } else { 0.0 };
            0.5 * (lo + hi)
        })
        .collect();
    let k = n - 2;
    // Column j of Q (interior knot j+1) has entries at rows j, j+1, j+2.
    let q: Vec<[f64; 3]> = (0..k)
        .map(|j| [1.0 / d[j], -1.0 / d[j] - 1.0 / d[j + 1], 1.0 / d[j + 1]])
        .collect();
    // Symmetric band: a0 = diagonal, a1 = first, a2 = second off-diagonal.
    let mut a0 = vec![0.0; k];
    let mut a1 = vec![0.0; k];
    let mut a2 = vec![0.0; k];
    for j in 0..k {
        a0[j] = (d[j] + d[j + 1]) / 3.0
            + lambda * (0..3).map(|r| q[j][r] * q[j][r] / w[j + r]).sum::<f64>();
        if j + 1 < k {
            // Rows shared by columns j and j+1: j+1, j+2.
            a1[j] = d[j + 1] / 6.0
                + lambda * (q[j][1] * q[j + 1][0] / w[j + 1] + q[j][2] * q[j + 1][1] / w[j + 2]);
        }
        if j + 2 < k {
            a2[j] = lambda * q[j][2] * q[j + 2][0] / w[j + 2];
        }
    }
    let mut rhs: Vec<f64> = (0..k)
        .map(|j| q[j][0] * y[j] + q[j][1] * y[j + 1] + q[j][2] * y[j + 2])
        .collect();
    // Banded LDLᵀ (bandwidth 2), in place: l1[j] = L[j+1][j], l2[j] = L[j+2][j].
    let mut dd = vec![0.0; k];
    let mut l1 = vec![0.0; k];
    let mut l2 = vec![0.0; k];
    for j in 0..k {
        let mut dj = a0[j];
        if j >= 1 {
            dj -= l1[j - 1] * l1[j - 1] * dd[j - 1];
        }
        if j >= 2 {
            dj -= l2[j - 2] * l2[j - 2] * dd[j - 2];
        }
        dd[j] = dj;
        if j + 1 < k {
            let mut x = a1[j];
            if j >= 1 {
                x -= l2[j - 1] * l1[j - 1] * dd[j - 1];
            }
            l1[j] = x / dj;
        }
        if j + 2 < k {
            l2[j] = a2[j] / dj;
        }
    }
    for j in 0..k {
        if j >= 1 {
            rhs[j] -= l1[j - 1] * rhs[j - 1];
        }
        if j >= 2 {
            rhs[j] -= l2[j - 2] * rhs[j - 2];
        }
    }
    for x in rhs.iter_mut().zip(&dd) {
        *x.0 /= x.1;
    }
    for j in (0..k).rev() {
        if j + 1 < k {
            rhs[j] -= l1[j] * rhs[j + 1];
        }
        if j + 2 < k {
            rhs[j] -= l2[j] * rhs[j + 2];
        }
    }
    let gamma = rhs;
    let mut g = y.to_vec();
    for j in 0..k {
        for r in 0..3 {
            g[j + r] -= lambda * q[j][r] * gamma[j] / w[j + r];
        }
    }
    g
}

/// The volumetric bound as a cap on layers read from a curve (keep-the-bound
/// mode): for a layer starting at `z`, the largest height such that every
/// facet it crosses allows it. Inside the `exempt` ranges (the edits') no cap
/// applies.
#[derive(Clone, Debug)]
pub struct BoundCap<'a> {
    /// The surface's facets, sorted by `z_min`.
    facets: &'a [Facet],
    /// Each facet's allowed height.
    allowed: Vec<f64>,
    h_max: f64,
    exempt: Vec<(f64, f64)>,
}

impl<'a> BoundCap<'a> {
    /// The cap for a surface under a metric (facet limits clamped to the
    /// printer's range, as [`allowed_height`] and [`crate::stack::violations`] do).
    pub fn new(surface: &'a Surface, metric: &Metric, limits: &HeightLimits) -> BoundCap<'a> {
        BoundCap {
            facets: &surface.facets,
            allowed: surface
                .facets
                .iter()
                .map(|f| allowed_height(metric, limits, f.n_z))
                .collect(),
            h_max: limits.max,
            exempt: Vec::new(),
        }
    }

    /// Leaves layers that reach into the edits' ranges uncapped.
    pub fn exempting(mut self, edits: &[Edit]) -> BoundCap<'a> {
        self.exempt = edits.iter().map(|e| e.range()).collect();
        self
    }

    fn is_exempt(&self, b: f64, t: f64) -> bool {
        self.exempt.iter().any(|&(lo, hi)| b < hi && t > lo)
    }

    /// A check "does the layer `[b, t]` respect the bound (or reach into an
    /// exempt range)", for [`crate::curve::grade::grade_with`]. Layers asked about bottom
    /// to top are checked with a sweep; a layer below the sweep with a scan.
    pub fn checker(&self) -> impl FnMut(f64, f64) -> bool + '_ {
        let mut sweep = CapSweep::new(self);
        let mut at = f64::NEG_INFINITY;
        move |b, t| {
            if self.is_exempt(b, t) {
                return true;
            }
            if b >= at {
                sweep.advance(b);
                at = b;
                sweep.fits(b, t)
            } else {
                let h = t - b;
                self.facets
                    .iter()
                    .zip(&self.allowed)
                    .take_while(|(f, _)| f.z_min < t - TOUCH_EPS)
                    .all(|(f, &a)| f.z_max <= b + TOUCH_EPS || h <= a * (1.0 + 1e-12))
            }
        }
    }
}

/// A sweep over a [`BoundCap`]'s facets for layers that start at
/// non-decreasing z (the active-list idea of paper section V).
struct CapSweep<'c, 'a> {
    cap: &'c BoundCap<'a>,
    next: usize,
    /// `(z_max, allowed)` of the facets crossing the sweep's z, kept by value
    /// so the per-layer passes read one contiguous array.
    active: Vec<(f64, f64)>,
}

impl<'c, 'a> CapSweep<'c, 'a> {
    fn new(cap: &'c BoundCap<'a>) -> Self {
        CapSweep {
            cap,
            next: 0,
            active: Vec::new(),
        }
    }

    /// Largest height of a layer starting at `z` that respects every facet it
    /// crosses: `min(h_max, min_f max(allowed_f, z_min_f − z))` over facets
    /// that reach above `z` and start below `z + h_max`. A facet starting above
    /// `z` only limits layers that reach into it.
    fn largest_from(&mut self, z: f64) -> f64 {
        self.advance(z);
        let (f, allowed) = (self.cap.facets, &self.cap.allowed);
        let mut h = self.cap.h_max;
        for &(_, a) in &self.active {
            h = h.min(a);
        }
        // Half the touch tolerance: a layer ending there still only touches.
        let mut j = self.next;
        while j < f.len() && f[j].z_min < z + h - TOUCH_EPS {
            if f[j].z_max > z + TOUCH_EPS {
                h = h.min(allowed[j].max(f[j].z_min - z + 0.5 * TOUCH_EPS));
            }
            j += 1;
        }
        h
    }

    /// Moves the sweep to layers starting at `z`: the active facets are
    /// those starting at or below `z` and ending above it.
    fn advance(&mut self, z: f64) {
        let (f, allowed) = (self.cap.facets, &self.cap.allowed);
        while self.next < f.len() && f[self.next].z_min <= z {
            if f[self.next].z_max > z + TOUCH_EPS {
                self.active.push((f[self.next].z_max, allowed[self.next]));
            }
            self.next += 1;
        }
        self.active.retain(|&(z_max, _)| z_max > z + TOUCH_EPS);
    }

    /// Whether the layer `[b, t]` respects every facet it crosses; the sweep
    /// must have been advanced to `b`.
    fn fits(&self, b: f64, t: f64) -> bool {
        let (f, allowed) = (self.cap.facets, &self.cap.allowed);
        let h = t - b;
        let fits = |a: f64| h <= a * (1.0 + 1e-12);
        // Active facets start at or below b and end above it: they cross
        // [b, t] unless the layer is thinner than the touch tolerance.
        (t - b <= TOUCH_EPS || self.active.iter().all(|&(_, a)| fits(a)))
            && (self.next..f.len())
                .take_while(|&k| f[k].z_min < t - TOUCH_EPS)
                .all(|k| f[k].z_max <= b + TOUCH_EPS || fits(allowed[k]))
    }
}

/// Reads layers from a curve (paper section VI-A): above the fixed first
/// layer, each layer's height is the curve's value at that layer's own top,
/// `h = curve(z + h)`, clamped to `[h_min, h_max]`, and with a cap lowered to
/// the bound. The stack ends exactly at `height` as the core's does: where
/// the next layer would leave less than `h_min` below the top, the last span
/// is split evenly into the count of layers nearest the curve's height.
pub fn layers_from_curve(
    curve: &HeightCurve,
    height: f64,
    params: &SliceParams,
    cap: Option<&BoundCap>,
) -> LayerStack {
    layers_from_curve_through(curve, height, params, cap, &[])
}

/// [`layers_from_curve`] with a layer top at each of `targets` (ascending,
/// at least `h_min` apart, above the first layer and below the top; the flat
/// faces of [`crate::flats::flat_targets`]): each run up to a target ends
/// there exactly, as the stack ends at the top.
pub fn layers_from_curve_through(
    curve: &HeightCurve,
    height: f64,
    params: &SliceParams,
    cap: Option<&BoundCap>,
    targets: &[f64],
) -> LayerStack {
    let HeightLimits { min: lo, max: hi } = params.limits;
    if height <= params.first_layer + lo - TOUCH_EPS {
        return LayerStack::from_tops(vec![height]);
    }
    let mut sweep = cap.map(CapSweep::new);
    let mut tops = vec![params.first_layer];
    let mut z = params.first_layer;
    let mut h = curve.eval(z).clamp(lo, hi);
    let ends = targets
        .iter()
        .copied()
        .filter(|&t| t > params.first_layer && t < height)
        .chain([height]);
    'runs: for end in ends {
        loop {
            let remaining = end - z;
            if remaining <= TOUCH_EPS {
                if let Some(last) = tops.last_mut() {
                    *last = end;
                }
                break;
            }
            h = solve_layer(curve, z, h, lo, hi);
            if let Some(s) = sweep.as_mut() {
                let limit = s.largest_from(z);
                if h > limit && !s.cap.is_exempt(z, z + h) {
                    h = limit;
                }
            }
            // Within rounding noise of one layer: that layer ends at the run's
            // end. A looser tolerance would let the last layer exceed h (and h_max).
            if remaining <= h + 1e-9 {
                tops.push(end);
                break;
            }
            if remaining - h < lo {
                // At a flat (not the top) a split that breaks the bound is
                // refused: the flat stays inside a layer and the run goes on.
                let strict = end < height;
                match finish(z, end, h, &params.limits, sweep.as_ref(), strict) {
                    Some(split) => {
                        tops.extend(split);
                        break;
                    }
                    None => {
                        z += h;
                        tops.push(z);
                        continue 'runs;
                    }
                }
            }
            z += h;
            tops.push(z);
        }
        z = end;
    }
    LayerStack::from_tops(tops)
}

/// Splits the span `[z, height]` (shorter than `h + h_min`) into the layer
/// count nearest `span / h` that stays in the limits and, with a cap, fits;
/// returns the new tops. When no count fits, `strict` gives `None`, else the
/// nearest count.
fn finish(
    z: f64,
    height: f64,
    h: f64,
    limits: &HeightLimits,
    sweep: Option<&CapSweep>,
    strict: bool,
) -> Option<Vec<f64>> {
    let span = height - z;
    let m_lo = ((span / limits.max) - 1e-9).ceil().max(1.0) as usize;
    let m_hi = (((span / limits.min) + 1e-9).floor() as usize).max(m_lo);
    let want = (span / h).round().clamp(m_lo as f64, m_hi as f64) as usize;
    let fits = |m: usize| {
        let step = span / m as f64;
        sweep.is_none_or(|s| {
            s.cap.is_exempt(z, height)
                || (0..m).all(|i| s.fits(z + step * i as f64, z + step * (i + 1) as f64))
        })
    };
    let m = match (want..=m_hi).find(|&m| fits(m)) {
        Some(m) => m,
        None if strict => return None,
        None => want,
    };
    let step = span / m as f64;
    let mut tops: Vec<f64> = (1..m).map(|i| z + step * i as f64).collect();
    tops.push(height);
    Some(tops)
}

/// Solves `h = clamp(curve(z + h))` on `[lo, hi]`: Newton's method from the
/// guess, kept inside a bracket that always holds a sign change of
/// `φ(h) = clamp(curve(z + h)) − h` (`φ(lo) ≥ 0 ≥ φ(hi)` by the clamp), with
/// bisection where Newton leaves it. Where the curve steps down across the
/// fixed point (an edit's edge) there is no root; the lower side of the step
/// is returned, a layer no thicker than the curve asks for.
fn solve_layer(curve: &HeightCurve, z: f64, guess: f64, lo: f64, hi: f64) -> f64 {
    let phi = |h: f64| curve.eval(z + h).clamp(lo, hi) - h;
    let mut a = lo;
    let mut b = hi;
    if phi(b) >= 0.0 {
        return hi;
    }
    let mut h = curve.eval(z + guess).clamp(lo, hi);
    for _ in 0..100 {
        let f = phi(h);
        if f.abs() <= 1e-13 {
            return h;
        }
        if f > 0.0 {
            a = h;
        } else {
            b = h;
        }
        if b - a <= 1e-13 {
            return a;
        }
        let c = curve.eval(z + h);
        let slope = if c > lo && c < hi {
            curve.deriv(z + h) - 1.0
        } else {
            -1.0
        };
        let newton = h - f / slope;
        h = if slope < 0.0 && newton > a && newton < b {
            newton
        } else {
            0.5 * (a + b)
        };
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn curve_of(f: impl Fn(f64) -> f64, a: f64, b: f64, n: usize) -> HeightCurve {
        let pts: Vec<(f64, f64)> = (0..=n)
            .map(|i| {
                let z = a + (b - a) * i as f64 / n as f64;
                (z, f(z))
            })
            .collect();
        HeightCurve::from_points(&pts).unwrap()
    }

    #[test]
    fn reproduces_a_cubic_with_flat_ends_exactly() {
        // 3t² − 2t³ has zero slope at both ends: the clamped spline is exact.
        let f = |z: f64| 0.1 + 0.2 * (3.0 * z * z - 2.0 * z * z * z);
        let c = curve_of(f, 0.0, 1.0, 7);
        for i in 0..=1000 {
            let z = i as f64 / 1000.0;
            assert!((c.eval(z) - f(z)).abs() < 1e-14, "z={z}");
            let df = 0.2 * (6.0 * z - 6.0 * z * z);
            assert!((c.deriv(z) - df).abs() < 1e-13, "z={z}");
        }
    }

    #[test]
    fn converges_at_fourth_order_on_cosine() {
        // cos has zero slope at 0 and π; the clamped cubic spline's error is
        // at most 5/384·max|f''''|·Δ⁴ (Hall & Meyer), its slope's 1/24·Δ³.
        let f = |z: f64| 0.2 + 0.05 * z.cos();
        for k in 2..9 {
            let n = 1usize << k;
            let d = PI / n as f64;
            let c = curve_of(f, 0.0, PI, n);
            let mut err = 0.0f64;
            let mut derr = 0.0f64;
            for i in 0..=4000 {
                let z = PI * i as f64 / 4000.0;
                err = err.max((c.eval(z) - f(z)).abs());
                derr = derr.max((c.deriv(z) + 0.05 * z.sin()).abs());
            }
            let bound = 5.0 / 384.0 * 0.05 * d.powi(4);
            assert!(err <= bound + 1e-15, "n={n}: {err} > {bound}");
            assert!(derr <= 0.05 * d.powi(3) / 24.0 + 1e-14, "n={n}: {derr}");
        }
    }

    #[test]
    fn derivative_matches_finite_differences_at_shrinking_steps() {
        let pts = [(0.3, 0.1), (0.5, 0.25), (0.9, 0.12), (1.0, 0.3), (1.6, 0.2)];
        let c = HeightCurve::from_points(&pts)
            .unwrap()
            .with_edits(&[Edit::Quadratic {
                z: 1.2,
                r: 0.5,
                h: 0.15,
            }]);
        for i in 1..40 {
            let z = 0.3 + 1.3 * i as f64 / 40.0 + 1e-3;
            if (z - 0.7).abs() < 0.02 || (z - 1.7).abs() < 0.02 {
                continue;
            }
            for k in 2..6 {
                let e = 10f64.powi(-k);
                let fd = (c.eval(z + e) - c.eval(z - e)) / (2.0 * e);
                // Central differences err by O(e²) with a constant bounded by
                // the third derivative (a few hundred here).
                assert!((fd - c.deriv(z)).abs() < 1e3 * e * e, "z={z} e={e}");
            }
        }
    }

    #[test]
    fn zero_slope_and_constant_outside() {
        let c = HeightCurve::from_points(&[(1.0, 0.1), (2.0, 0.3), (3.0, 0.2)]).unwrap();
        assert!(c.deriv(1.0).abs() < 1e-15);
        assert!(c.deriv(3.0 - 1e-12).abs() < 1e-9);
        assert_eq!(c.eval(0.0), 0.1);
        assert_eq!(c.eval(9.0), 0.2);
        for (z, h) in [(1.0, 0.1), (2.0, 0.3), (3.0, 0.2)] {
            assert!((c.eval(z) - h).abs() < 1e-15);
        }
    }

    #[test]
    fn smoothing_keeps_lines_and_flattens_with_strength() {
        let z: Vec<f64> = (0..50)
            .map(|i| 0.2 + 0.17 * i as f64 + 0.01 * (i % 3) as f64)
            .collect();
        let line: Vec<(f64, f64)> = z.iter().map(|&z| (z, 0.1 + 0.02 * z)).collect();
        let c = HeightCurve::from_points(&line)
            .unwrap()
            .smoothed(3.0)
            .unwrap();
        for (p, q) in c.points().iter().zip(&line) {
            assert!((p.1 - q.1).abs() < 1e-12);
        }
        // An alternating pattern loses more of its amplitude the stronger the smoothing.
        let zig: Vec<(f64, f64)> = z
            .iter()
            .enumerate()
            .map(|(i, &z)| (z, if i % 2 == 0 { 0.1 } else { 0.3 }))
            .collect();
        let raw = HeightCurve::from_points(&zig).unwrap();
        let amp = |c: &HeightCurve| {
            let p = c.points();
            p[20..30]
                .iter()
                .map(|x| (x.1 - 0.2).abs())
                .fold(0.0, f64::max)
        };
        assert!((amp(&raw) - 0.1).abs() < 1e-15);
        let mut prev = 0.1;
        for s in [0.2, 0.5, 1.0, 3.0] {
            let a = amp(&raw.smoothed(s).unwrap());
            assert!(a < prev, "s={s}: {a} !< {prev}");
            prev = a;
        }
        assert!(prev < 1e-3);
        assert_eq!(raw.smoothed(0.0).unwrap(), raw);
    }

    #[test]
    #[allow(clippy::needless_range_loop)] // dense linear algebra reads best indexed
    fn smoothing_matches_a_dense_solve() {
        // The banded solve against Gaussian elimination on the full matrix.
        let z = [0.0, 0.3, 0.5, 1.0, 1.1, 1.7, 2.0];
        let y = [0.1, 0.3, 0.1, 0.25, 0.12, 0.2, 0.3];
        let lambda = 0.37;
        let g = smooth_values(&z, &y, lambda);
        let n = z.len();
        let d: Vec<f64> = z.windows(2).map(|w| w[1] - w[0]).collect();
        let w: Vec<f64> = (0..n)
            .map(|i| {
                0.5 * (if i > 0 { d[i - 1] } else { 0.0 } + if i + 1 < n { d[i] } else { 0.0 })
            })
            .collect();
        let k = n - 2;
        let mut q = vec![vec![0.0; k]; n];
        let mut r = vec![vec![0.0; k]; k];
        for j in 0..k {
            q[j][j] = 1.0 / d[j];
            q[j + 1][j] = -1.0 / d[j] - 1.0 / d[j + 1];
            q[j + 2][j] = 1.0 / d[j + 1];
            r[j][j] = (d[j] + d[j + 1]) / 3.0;
            if j + 1 < k {
                r[j][j + 1] = d[j + 1] / 6.0;
                r[j + 1][j] = d[j + 1] / 6.0;
            }
        }
        let mut a = vec![vec![0.0; k + 1]; k];
        for i in 0..k {
            for j in 0..k {
                a[i][j] = r[i][j] + lambda * (0..n).map(|m| q[m][i] * q[m][j] / w[m]).sum::<f64>();
            }
            a[i][k] = (0..n).map(|m| q[m][i] * y[m]).sum();
        }
        for c in 0..k {
            for rr in c + 1..k {
                let f = a[rr][c] / a[c][c];
                for cc in c..=k {
                    a[rr][cc] -= f * a[c][cc];
                }
            }
        }
        let mut gamma = vec![0.0; k];
        for i in (0..k).rev() {
            gamma[i] = (a[i][k] - (i + 1..k).map(|j| a[i][j] * gamma[j]).sum::<f64>()) / a[i][i];
        }
        for m in 0..n {
            let want = y[m] - lambda * (0..k).map(|j| q[m][j] * gamma[j]).sum::<f64>() / w[m];
            assert!((g[m] - want).abs() < 1e-13, "{m}: {} vs {want}", g[m]);
        }
    }

    #[test]
    fn solver_finds_the_height_at_the_layer_top() {
        // The smoothstep cubic is reproduced exactly, so the solution must
        // satisfy h = f(z + h) for the analytic f.
        let f = |z: f64| {
            let u = z / 10.0;
            0.1 + 0.2 * (3.0 * u * u - 2.0 * u * u * u)
        };
        let c = curve_of(f, 0.0, 10.0, 20);
        for k in 0..48 {
            let z = 0.2 * k as f64;
            let h = solve_layer(&c, z, 0.2, 0.05, 0.5);
            assert!((h - f(z + h)).abs() < 1e-12, "z={z}");
        }
    }

    #[test]
    fn curve_from_a_stack_gives_it_back() {
        let params = SliceParams::default();
        let stack = LayerStack::from_heights(&[0.2, 0.1, 0.1, 0.25, 0.3, 0.3, 0.12, 0.2, 0.15]);
        let c = HeightCurve::from_stack(&stack).unwrap();
        let back = layers_from_curve(&c, stack.top(), &params, None);
        assert_eq!(back.len(), stack.len());
        for (a, b) in back.tops.iter().zip(&stack.tops) {
            assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        }
    }

    #[test]
    fn layers_end_exactly_at_the_top() {
        let params = SliceParams::default();
        let c = HeightCurve::from_points(&[(0.0, 0.27)]).unwrap();
        for k in 0..40 {
            let height = 0.5 + 0.0731 * k as f64;
            let s = layers_from_curve(&c, height, &params, None);
            assert_eq!(s.top(), height);
            for h in &s.heights()[1..] {
                assert!(*h >= 0.1 - 1e-12 && *h <= 0.3 + 1e-12, "{height}: {h}");
            }
        }
    }
}
