//! Budget mode: the stack with the least mean volumetric error for a given
//! number of layers, and the fewest layers that respect a quality bound, both
//! solved exactly on a lattice of layer tops.
//!
//! ## The problem
//! Layer tops lie on a lattice ([`Lattice`]: multiples of `step` from the
//! object's bottom, by default also the step counted down from the object's
//! top and the heights of flat faces; always the fixed first-layer top and the
//! object's top); every layer after the
//! first is `h_min ≤ h ≤ h_max`; the stack ends at the object's top. The cost of
//! a layer `[a, b]` is `(b − a) · W(a, b)`, where `W` is the weighted surface area
//! `Σ (|n_z|/2 + C_r)·A` between the planes ([`crate::report`]); the stack's
//! cost over the total area is its exact mean volumetric error. With the
//! weighted area tabulated at the lattice points ([`crate::report::AreaProfile`]) every layer
//! cost is O(1), and a shortest path over lattice points (a DAG whose edges are
//! the allowed layers) finds the best stack in O(points × window).
//!
//! ## Exactly N layers
//! A Lagrange multiplier λ on the layer count turns "exactly N" into an
//! unconstrained path: minimise `cost + λ·count`. The layer cost is a
//! *Monge* function: `cost(a,c) + cost(b,d) ≤ cost(a,d) + cost(b,c)` for
//! `a ≤ b ≤ c ≤ d`, because `cost(a,b)` is the measure of the square `[a,b]²`
//! under `dz × dW` and `[a,d]²` contains `[a,c]² ∪ [b,d]²` with intersection
//! `[b,c]²`. The height window and the keep-bound restriction preserve it (a
//! sub-interval of an allowed layer that is at least `h_min` thick is allowed).
//! Monge implies that the least cost as a function of the count is convex, so
//! the multiplier search never meets a true gap: the exact breakpoint
//! `λ = (cost_P − cost_Q)/(count_Q − count_P)` between a stack `P` with fewer
//! and `Q` with more than N layers (both optimal for their counts) is found by
//! the Eisner–Severance iteration in a handful of DP passes, and at that λ the
//! two are spliced into an N-layer stack: with `d = N − count_P`, take the
//! largest `i` with `q[i+d] ≥ p[i]`; then `q[i+d+1] ≤ p[i+1]`, and
//! `q[0..=i+d] ++ p[i+1..]` has N layers and, by the Monge inequality, a
//! Lagrangian value no worse than P's and Q's, hence optimal. An O(N × points ×
//! window) count-constrained DP ([`exact_budget_stack`]) is the fallback and the
//! tests' reference; the tests also enumerate every lattice stack on small
//! cases.
//!
//! ## Edits
//! Layers the user edited are passed as [`FixedRun`]s: they are kept as given
//! (their tops become forced path nodes), they count towards N, and the budget
//! is spent on the free segments between them.
//!
//! ```
//! use varilayer::budget::{budget_stack, Lattice};
//! use varilayer::report::ErrorSurface;
//! use varilayer::shapes;
//! use varilayer::stack::SliceParams;
//! let errors = ErrorSurface::new(&shapes::sphere(10.0, 32, 64));
//! let params = SliceParams::default();
//! // The least mean volumetric error for exactly 120 layers.
//! let stack = budget_stack(&errors, &params, 120, Lattice::default(), None, &[]).unwrap();
//! assert_eq!(stack.len(), 120);
//! let uniform = varilayer::report::uniform_with_count(20.0, 120, params.first_layer);
//! assert!(errors.mean_error(&stack).unwrap() < errors.mean_error(&uniform).unwrap());
//! ```

use thiserror::Error;

use crate::report::ErrorSurface;
use crate::stack::metric::Metric;
use crate::stack::slicing::SliceParams;
use crate::stack::{LayerStack, TOUCH_EPS};

mod graph;
use graph::{back_from, Graph, Path, Rank};

/// The default lattice step when no printer Z step is given, mm.
pub const DEFAULT_LATTICE: f64 = 0.01;

/// Where layer tops may lie.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lattice {
    /// Tops on multiples of this, mm (from the object's bottom).
    pub step: f64,
    /// Also allow tops at the step counted down from the object's top (and
    /// from each edited region), so layers of lattice heights can end there
    /// exactly, and at the height of every horizontal facet, so a layer
    /// boundary can reproduce a flat face (as the paper's sweep does by ending
    /// layers at facet bottoms). Off for a printer Z step, whose grid is a
    /// hard constraint.
    pub features: bool,
}

impl Default for Lattice {
    /// The 0.01 mm lattice with its features.
    fn default() -> Self {
        Lattice {
            step: DEFAULT_LATTICE,
            features: true,
        }
    }
}

impl Lattice {
    /// A printer's Z step as the lattice: multiples of `step` only.
    pub fn z_step(step: f64) -> Self {
        Lattice {
            step,
            features: false,
        }
    }

    /// The given z-step, or the default lattice with its features.
    pub fn from_z_step(z_step: Option<f64>) -> Self {
        z_step.map_or_else(Lattice::default, Lattice::z_step)
    }
}

/// Lattice points closer than this to a fixed top are dropped: they would
/// only make layers thinner than any printer's `h_min`.
const END_GAP: f64 = 3.0 * TOUCH_EPS;

/// Tolerance on `[h_min, h_max]`, for lattice points computed as `k · step`.
const HEIGHT_TOL: f64 = 1e-9;

/// A run of consecutive layers that the budget keeps as given (an edited
/// region): the layers `[bottom, tops[0]], [tops[0], tops[1]], …`. A run
/// without layers is a forced layer top at `bottom` (a flat face's height):
/// the budget's layers may end there but not cross it.
#[derive(Clone, Debug, PartialEq)]
pub struct FixedRun {
    /// Bottom of the run's first layer, mm.
    pub bottom: f64,
    /// Tops of the run's layers, ascending, mm.
    pub tops: Vec<f64>,
}

/// Why no budget stack could be made.
#[derive(Debug, Error, PartialEq)]
pub enum BudgetError {
    /// The lattice step is not a positive number.
    #[error("lattice step {0} mm must be a positive number of at least 0.0001 mm; give a --z-step like 0.0025 or leave it out for 0.01")]
    BadLattice(f64),
    /// N is outside what the lattice and the height range allow.
    #[error("no stack with exactly {wanted} layers fits: with the first layer, heights in [{h_min}, {h_max}] mm and tops on a {step} mm lattice, this object takes between {min} and {max} layers; choose a count in that range")]
    Count {
        /// Requested layer count.
        wanted: usize,
        /// Fewest possible.
        min: usize,
        /// Most possible.
        max: usize,
        /// Thinnest layer, mm.
        h_min: f64,
        /// Thickest layer, mm.
        h_max: f64,
        /// Lattice step, mm.
        step: f64,
    },
    /// No lattice stack at all (with the bound, if one is kept).
    #[error("no stack with heights in [{h_min}, {h_max}] mm and tops on a {step} mm lattice reaches the object's top{bound}; widen the height range or use a finer lattice")]
    NoStack {
        /// Thinnest layer, mm.
        h_min: f64,
        /// Thickest layer, mm.
        h_max: f64,
        /// Lattice step, mm.
        step: f64,
        /// " while keeping the quality bound" when one is kept.
        bound: &'static str,
    },
    /// The time limit is below the fastest stack.
    #[error("no stack prints in {wanted:.0} s: the fastest one on the lattice takes {fastest:.0} s; allow more time")]
    Time {
        /// The limit, s.
        wanted: f64,
        /// The fastest stack's estimated time, s.
        fastest: f64,
    },
    /// A fixed run is out of order, outside the object or overlaps another.
    #[error("edited layers {index}: {what}; edited regions must lie above the first layer, below the object's top, and not overlap")]
    BadFixed {
        /// 1-based run number.
        index: usize,
        /// What is wrong.
        what: String,
    },
}

/// The budget stack: least mean volumetric error among all stacks with exactly
/// `layers` layers (the first and any fixed ones included), the fixed first
/// layer, every other height in `[h_min, h_max]`, tops on multiples of
/// `lattice` (plus the first-layer top, fixed tops and the object's top), ending
/// at the object's top. With `keep_bound`, only layers that respect the
/// metric's bound on every facet they meet are allowed; `fixed` runs are kept as
/// given and the rest of the budget is spent around them.
pub fn budget_stack(
    surface: &ErrorSurface,
    params: &SliceParams,
    layers: usize,
    lattice: Lattice,
    keep_bound: Option<Metric>,
    fixed: &[FixedRun],
) -> Result<LayerStack, BudgetError> {
    let g = Graph::build(surface, params, lattice, keep_bound.as_ref(), fixed)?;
    if g.nodes.len() == 2 {
        return single_layer(&g, layers, lattice.step);
    }
    let mut p = g
        .solve(Rank::FEWEST)
        .ok_or_else(|| g.no_stack(lattice.step))?;
    let mut q = g
        .solve(Rank::MOST)
        .ok_or_else(|| g.no_stack(lattice.step))?;
    let wanted = layers.saturating_sub(1);
    if wanted < p.count() || wanted > q.count() {
        return Err(count_error(
            &g,
            layers,
            p.count() + 1,
            q.count() + 1,
            lattice.step,
        ));
    }
    for _ in 0..200 {
        if p.count() == wanted {
            return Ok(g.stack(&p));
        }
        if q.count() == wanted {
            return Ok(g.stack(&q));
        }
        let lambda = (p.cost - q.cost) / (q.count() - p.count()) as f64;
        let r = g.solve(Rank::lagrange(lambda)).expect("feasible above");
        let line = p.cost + lambda * p.count() as f64;
        let value = r.cost + lambda * r.count() as f64;
        let tie = value >= line - 1e-12 * line.abs().max(1.0);
        if r.count() == wanted {
            return Ok(g.stack(&r));
        }
        if tie || r.count() <= p.count() || r.count() >= q.count() {
            // P and Q are both optimal at this λ: splice them.
            if let Some(s) = g.splice(&p, &q, wanted) {
                #[cfg(test)]
                tests::SPLICES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                return Ok(g.stack(&s));
            }
            break;
        }
        if r.count() < wanted {
            p = r;
        } else {
            q = r;
        }
    }
    // Not reached on Monge costs; kept so a rounding surprise degrades to slow, not wrong.
    #[cfg(test)]
    tests::FALLBACKS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let path = g
        .solve_exact(wanted)
        .ok_or_else(|| g.no_stack(lattice.step))?;
    Ok(g.stack(&path))
}

/// The same problem as [`budget_stack`] solved by the count-constrained DP,
/// O(layers × lattice points × window): the reference for the fast path.
pub fn exact_budget_stack(
    surface: &ErrorSurface,
    params: &SliceParams,
    layers: usize,
    lattice: Lattice,
    keep_bound: Option<Metric>,
    fixed: &[FixedRun],
) -> Result<LayerStack, BudgetError> {
    let g = Graph::build(surface, params, lattice, keep_bound.as_ref(), fixed)?;
    if g.nodes.len() == 2 {
        return single_layer(&g, layers, lattice.step);
    }
    let path = g.solve_exact(layers.saturating_sub(1)).ok_or_else(|| {
        match (g.solve(Rank::FEWEST), g.solve(Rank::MOST)) {
            (Some(p), Some(q)) => {
                count_error(&g, layers, p.count() + 1, q.count() + 1, lattice.step)
            }
            _ => g.no_stack(lattice.step),
        }
    })?;
    Ok(g.stack(&path))
}

/// The stack with the fewest layers on the lattice that respects the metric's
/// bound on every facet (first layer exempt, limits below `h_min` allow
/// `h_min`), and among those the least mean error. The paper's greedy stack
/// rounded to the lattice can need more layers; this one cannot be beaten on
/// the lattice.
pub fn fewest_layers_stack(
    surface: &ErrorSurface,
    params: &SliceParams,
    metric: &Metric,
    lattice: Lattice,
    fixed: &[FixedRun],
) -> Result<LayerStack, BudgetError> {
    let g = Graph::build(surface, params, lattice, Some(metric), fixed)?;
    if g.nodes.len() == 2 {
        return Ok(LayerStack::from_tops(vec![g.pos(1)]));
    }
    let p = g
        .solve(Rank::FEWEST)
        .ok_or_else(|| g.no_stack(lattice.step))?;
    Ok(g.stack(&p))
}

/// The paper's greedy rule on the lattice, as a baseline for
/// [`fewest_layers_stack`]: from each top, the thickest lattice layer the
/// bound allows, among those from which the object's top stays reachable.
pub fn greedy_lattice_stack(
    surface: &ErrorSurface,
    params: &SliceParams,
    metric: &Metric,
    lattice: Lattice,
    fixed: &[FixedRun],
) -> Result<LayerStack, BudgetError> {
    let g = Graph::build(surface, params, lattice, Some(metric), fixed)?;
    if g.nodes.len() == 2 {
        return Ok(LayerStack::from_tops(vec![g.pos(1)]));
    }
    let last = g.last();
    let mut reach = vec![false; last + 1];
    let mut farthest = vec![usize::MAX; last + 1];
    reach[last] = true;
    for j in (2..=last).rev() {
        if reach[j] {
            g.incoming(j, |i, _| {
                reach[i] = true;
                // Tops come in descending order: the first one seen is the thickest layer.
                if farthest[i] == usize::MAX {
                    farthest[i] = j;
                }
            });
        }
    }
    if !reach[1] {
        return Err(g.no_stack(lattice.step));
    }
    let mut nodes = vec![1];
    while *nodes.last().unwrap() != last {
        nodes.push(farthest[*nodes.last().unwrap()]);
    }
    let path = Path { nodes, cost: 0.0 };
    Ok(g.stack(&path))
}

/// Every allowed layer of a graph, in the order [`Graph::incoming`] yields
/// them, with its error cost: the edges each solve of the time budget
/// walks, listed once (a solve then reads three arrays instead of working
/// out each layer's limits and cost again).
struct Edges {
    /// `offsets[j]..offsets[j + 1]` index the layers ending at node `j`.
    offsets: Vec<usize>,
    /// The node each layer starts at.
    from: Vec<u32>,
    /// Each layer's error cost.
    costs: Vec<f64>,
}

/// The time of every layer of [`Edges`], in its order: the edge weights of
/// the time budget for one layer time.
struct EdgeTimes<'a> {
    edges: &'a Edges,
    times: Vec<f64>,
}

/// A layer's time from its bottom and top, s.
type LayerTime<'a> = &'a (dyn Fn(f64, f64) -> f64 + Sync);

/// A path's time under `et`, summed along it from the first layer's top as
/// [`Graph::solve_timed`] sums it (the same figure, to the bit, as a solve
/// that found the path).
fn et_path_time(et: &EdgeTimes<'_>, nodes: &[usize]) -> f64 {
    let Edges { offsets, from, .. } = et.edges;
    nodes.windows(2).fold(0.0, |time, w| {
        let (i, j) = (w[0], w[1]);
        let e = (offsets[j]..offsets[j + 1])
            .find(|&e| from[e] as usize == i)
            .expect("each layer of a path is an edge of its graph");
        time + et.times[e]
    })
}

/// A path ranked by `α·cost + β·time`, ties to the lower cost.
#[derive(Clone, Debug)]
struct TimedPath {
    path: Path,
    time: f64,
}

impl Graph {
    /// The graph's edges and their times under each of `layer_times`, in
    /// one pass over the nodes on every core.
    fn timed_edges(&self, layer_times: &[LayerTime<'_>]) -> (Edges, Vec<Vec<f64>>) {
        let per_node = crate::cores::in_order(self.nodes.len(), |j| {
            let mut from = Vec::new();
            let mut costs = Vec::new();
            // Nodes 0 and 1 (the bed and the first layer's top) have no layers ending there.
            if j >= 2 {
                self.incoming(j, |i, c| {
                    from.push(i as u32);
                    costs.push(c);
                });
            }
            let pj = self.pos(j);
            let times: Vec<Vec<f64>> = layer_times
                .iter()
                .map(|f| from.iter().map(|&i| f(self.pos(i as usize), pj)).collect())
                .collect();
            (from, costs, times)
        });
        let total = per_node.iter().map(|(f, _, _)| f.len()).sum();
        let mut edges = Edges {
            offsets: vec![0; self.nodes.len() + 1],
            from: Vec::with_capacity(total),
            costs: Vec::with_capacity(total),
        };
        let mut times = vec![Vec::with_capacity(total); layer_times.len()];
        for (j, (f, c, t)) in per_node.into_iter().enumerate() {
            edges.from.extend(f);
            edges.costs.extend(c);
            edges.offsets[j + 1] = edges.from.len();
            for (all, t) in times.iter_mut().zip(t) {
                all.extend(t);
            }
        }
        (edges, times)
    }

    /// The best path under `α·cost + β·time` (ties to lower cost).
    fn solve_timed(&self, et: &EdgeTimes<'_>, alpha: f64, beta: f64) -> Option<TimedPath> {
        let n = self.nodes.len();
        let Edges {
            offsets,
            from,
            costs,
        } = et.edges;
        let mut prim = vec![f64::INFINITY; n];
        let mut cost = vec![0.0; n];
        let mut time = vec![0.0; n];
        let mut prev = vec![u32::MAX; n];
        prim[1] = 0.0;
        for j in 2..n {
            let (mut bp, mut bc, mut bt, mut bi) = (f64::INFINITY, f64::INFINITY, 0.0, usize::MAX);
            let range = offsets[j]..offsets[j + 1];
            for ((&i, &c), &t) in from[range.clone()]
                .iter()
                .zip(&costs[range.clone()])
                .zip(&et.times[range])
            {
                let i = i as usize;
                if prim[i] == f64::INFINITY {
                    continue;
                }
                let p = prim[i] + alpha * c + beta * t;
                let total = cost[i] + c;
                if p < bp || (p == bp && total < bc) {
                    (bp, bc, bt, bi) = (p, total, time[i] + t, i);
                }
            }
            if bi != usize::MAX {
                prim[j] = bp;
                cost[j] = bc;
                time[j] = bt;
                prev[j] = bi as u32;
            }
        }
        let last = self.last();
        if prim[last] == f64::INFINITY {
            return None;
        }
        let nodes = back_from(&prev, last);
        Some(TimedPath {
            path: Path {
                nodes,
                cost: cost[last],
            },
            time: time[last],
        })
    }
}

/// Time-budget mode: the stack with the least mean volumetric error whose
/// estimated print time is at most `seconds`, where `layer_time(bottom, top)`
/// is a layer's time (the first layer's included; a time additive over layers,
/// as [`crate::print_time::TimeProfile::layer_time`]). Same lattice, limits, bound and
/// fixed runs as [`budget_stack`].
///
/// A multiplier λ on time makes the layer cost `error + λ·time`, still a
/// shortest path; the search over λ (the Eisner–Severance iteration, as for
/// the layer count) ends at the slowest stack within the limit among those
/// optimal for some λ, i.e. on the lower convex hull of (time, error). A stack
/// between two hull points may do a little better; the hull's step there is
/// the most that can be missed.
pub fn time_budget_stack(
    surface: &ErrorSurface,
    params: &SliceParams,
    seconds: f64,
    layer_time: &(dyn Fn(f64, f64) -> f64 + Sync),
    lattice: Lattice,
    keep_bound: Option<Metric>,
    fixed: &[FixedRun],
) -> Result<LayerStack, BudgetError> {
    let g = Graph::build(surface, params, lattice, keep_bound.as_ref(), fixed)?;
    let first = layer_time(0.0, g.pos(1));
    if g.nodes.len() == 2 {
        return Ok(LayerStack::from_tops(vec![g.pos(1)]));
    }
    let (edges, mut times) = g.timed_edges(&[layer_time]);
    let et = EdgeTimes {
        edges: &edges,
        times: times.pop().expect("one layer time"),
    };
    let mut hull = Hull::new(&g, &et, lattice.step)?;
    match hull.within(seconds - first) {
        Some(p) => Ok(g.stack(&p.path)),
        None => Err(BudgetError::Time {
            wanted: seconds,
            fastest: hull.fastest().time + first,
        }),
    }
}

/// The two times of [`time_budget_stack_checked`].
#[derive(Clone, Copy)]
pub struct StackTimes<'a> {
    /// A layer's time from its bottom and top alone: what the DP optimises.
    pub layer_time: &'a (dyn Fn(f64, f64) -> f64 + Sync),
    /// More layer times, each searched as `layer_time` is: their DP's
    /// stacks are candidates too, checked by `stack_time` the same way.
    pub other_layer_times: &'a [&'a (dyn Fn(f64, f64) -> f64 + Sync)],
    /// A whole stack's time: what the limit is checked against.
    pub stack_time: &'a (dyn Fn(&LayerStack) -> f64 + Sync),
}

/// [`time_budget_stack`] with the limit checked by `stack_time`, a stack's
/// time that need not be additive over its layers (the print-time model's
/// shells judged from the stack's own layers,
/// [`crate::print_time::TimeProfile::stack_time`]). The DP stays exact over
/// the additive `layer_time`; the limit it is given is searched (secant
/// steps, then halving the bracket) for the slowest of its stacks whose
/// `stack_time` is at most `seconds`, so the limit holds under
/// `stack_time`, the model `report` prints. The layer budget's stacks (least
/// error for a count, [`budget_stack`]'s) are searched the same way, side by
/// side, from the least-error stack's count scaled to the limit by its
/// additive time, and the one with less error is returned: where the
/// additive time errs, the DP's stacks are the ones it errs on. Each of
/// `other_layer_times` is searched as `layer_time` is, from the limit
/// scaled by its time of the least-error stack, and its stack is returned
/// instead only with less error by 1 % (`OTHER_MARGIN`). The searches run side
/// by side on every core, over edges listed once. An error if even the
/// fastest stack is over `seconds` under `stack_time`.
pub fn time_budget_stack_checked(
    surface: &ErrorSurface,
    params: &SliceParams,
    seconds: f64,
    times: StackTimes<'_>,
    lattice: Lattice,
    keep_bound: Option<Metric>,
    fixed: &[FixedRun],
) -> Result<LayerStack, BudgetError> {
    let StackTimes {
        layer_time,
        other_layer_times,
        stack_time,
    } = times;
    let g = Graph::build(surface, params, lattice, keep_bound.as_ref(), fixed)?;
    if g.nodes.len() == 2 {
        return Ok(LayerStack::from_tops(vec![g.pos(1)]));
    }
    let first = layer_time(0.0, g.pos(1));
    let all: Vec<LayerTime<'_>> = [layer_time]
        .into_iter()
        .chain(other_layer_times.iter().copied())
        .collect();
    let (edges, times) = g.timed_edges(&all);
    let mut times = times.into_iter().map(|times| EdgeTimes {
        edges: &edges,
        times,
    });
    let et = times.next().expect("the first layer time");
    let others: Vec<EdgeTimes> = times.collect();
    // The layer budget's stacks (every layer costs 1) are checked the same
    // way: the DP's layer time cannot see what the stack's own shells
    // cost, and where it errs the least error for a count may be the
    // better stack within the limit. The searches are independent; the
    // count search starts from the least-error path's count scaled to the
    // limit by its additive time.
    let ones = EdgeTimes {
        edges: &edges,
        times: vec![1.0; et.times.len()],
    };
    let least = g
        .solve_timed(&et, 1.0, 0.0)
        .ok_or_else(|| g.no_stack(lattice.step))?;
    let layers = g.stack(&least.path).len().saturating_sub(1) as f64;
    let least_time = least.time;
    // Every search starts from the same least-error path (its ties are
    // broken by cost alone), timed by its own edge times.
    let from_least = |et| {
        let least = TimedPath {
            time: et_path_time(et, &least.path.nodes),
            path: least.path.clone(),
        };
        Hull::with_least_error(&g, et, least, lattice.step)
    };
    // A search over a layer time's DP: the first one's (`scale` 1) or
    // another's, from the limit scaled by its time of the least-error
    // path against the first one's (the shells left out, it is far below
    // the checked time).
    let timed_search = |et| {
        from_least(et).map(|hull| {
            let scale = if least_time > 0.0 {
                hull.slowest().time / least_time
            } else {
                1.0
            };
            checked_within(
                &g,
                hull,
                (seconds - first) * scale,
                seconds,
                stack_time,
                CHECK_TOLERANCE * seconds * scale,
            )
        })
    };
    let counted_search = || {
        from_least(&ones).map(|hull| {
            // The count whose additive time is the limit, between the
            // fewest layers' path and the least-error one (a stack's
            // time is about linear in its count, not proportional).
            let fewest = hull.fastest();
            let n = fewest.time;
            let t = g
                .stack(&fewest.path)
                .layers()
                .skip(1)
                .map(|(b, t)| layer_time(b, t))
                .sum::<f64>();
            let start = if least_time > t + 1e-9 && layers > n {
                n + (layers - n) * (seconds - first - t) / (least_time - t)
            } else {
                layers * (seconds - first) / least_time.max(1e-9)
            };
            let start = start.clamp(n.max(1.0), layers.max(1.0)).round();
            checked_within(&g, hull, start, seconds, stack_time, 1.0)
        })
    };
    // Side by side, in this order: the first layer time's search, the
    // count's, then the other layer times' (so on two cores the first two
    // share one and the third has the other). The first layer time's
    // stack wins a tie with the count's; another layer time's stack is
    // taken only if it has less error by a margin.
    let found = crate::cores::in_order(others.len() + 2, |k| match k {
        0 => timed_search(&et),
        1 => counted_search(),
        k => timed_search(&others[k - 2]),
    });
    let mut fastest_timed = None;
    let mut best: Option<(LayerStack, f64)> = None;
    for (k, r) in found.into_iter().enumerate() {
        let (within, fastest) = r?;
        if k == 0 {
            fastest_timed = Some(fastest);
        }
        let margin = if k >= 2 { OTHER_MARGIN } else { 0.0 };
        if let Some((stack, cost)) = within {
            if best.as_ref().is_none_or(|b| cost < b.1 * (1.0 - margin)) {
                best = Some((stack, cost));
            }
        }
    }
    match best {
        Some((stack, _)) => Ok(stack),
        None => {
            let fastest = fastest_timed.expect("the first layer time's search ran");
            match stack_time(&fastest) {
                t if t <= seconds => Ok(fastest),
                t => Err(BudgetError::Time {
                    wanted: seconds,
                    fastest: t,
                }),
            }
        }
    }
}

/// The slowest path of the DP over the hull's edge times found within the
/// limit under `stack_time` (with its error cost), starting from the
/// limit `start` on the edge times and stopping when a limit within and
/// one over are `resolution` apart, and the path fastest in them. The limit
/// on the edge times is searched by secant steps on the checked time (proportional at
/// first), kept inside the bracket of the limits tried, else halving it.
fn checked_within(
    g: &Graph,
    mut hull: Hull<'_>,
    start: f64,
    seconds: f64,
    stack_time: &(dyn Fn(&LayerStack) -> f64 + Sync),
    resolution: f64,
) -> (Option<(LayerStack, f64)>, LayerStack) {
    // The limits tried: the largest whose stack is within `seconds` (with
    // that stack and its cost), the least whose stack is over.
    let mut within: Option<(f64, LayerStack, f64)> = None;
    let mut over: Option<f64> = None;
    // (limit, checked time) of each try, and each path's checked time.
    let mut tries: Vec<(f64, f64)> = Vec::new();
    let mut timed: Vec<(f64, f64)> = Vec::new();
    let mut limit = start;
    for _ in 0..MAX_CHECKS {
        let Some(p) = hull.within(limit) else {
            // Below the fastest path: try that one, once.
            let fastest = hull.fastest().time;
            if tries.iter().any(|&(l, _)| l == fastest) {
                break;
            }
            limit = fastest;
            continue;
        };
        let stack = g.stack(&p.path);
        let t = match timed.iter().find(|x| x.0 == p.time) {
            Some(&(_, t)) => t,
            None => {
                let t = stack_time(&stack);
                timed.push((p.time, t));
                t
            }
        };
        tries.push((limit, t));
        let least_error = p.time >= hull.slowest().time;
        if t <= seconds {
            if within.as_ref().is_none_or(|w| limit > w.0) {
                within = Some((limit, stack, p.path.cost));
            }
            // The least-error stack, or one close enough under the limit.
            if least_error || t >= seconds * (1.0 - CHECK_TOLERANCE) {
                break;
            }
        } else if over.is_none_or(|o| limit < o) {
            over = Some(limit);
        }
        let slope = match tries.as_slice() {
            [.., (a1, t1), (a2, t2)] if (a2 - a1).abs() > 1e-9 && t2 != t1 => {
                ((t2 - t1) / (a2 - a1)).max(1e-3 * t2 / a2.abs().max(1e-9))
            }
            _ => t / limit.abs().max(1e-9),
        };
        // Aimed inside the tolerance under the limit, where the search stops.
        let aim = seconds * (1.0 - 0.5 * CHECK_TOLERANCE);
        let mut next = limit + (aim - t) / slope;
        if let (Some(a), Some(b)) = (within.as_ref().map(|w| w.0), over) {
            if b - a <= resolution {
                break;
            }
            if !(next > a && next < b) {
                next = 0.5 * (a + b);
            }
        }
        limit = next;
    }
    let fastest = g.stack(&hull.fastest().path);
    (within.map(|(_, s, c)| (s, c)), fastest)
}

/// How close, as a share of the limit, [`time_budget_stack_checked`] gets:
/// it stops at a stack within the limit by less than this, or when the
/// additive limits of a stack within it and one over it are this close (a
/// tenth of the model's own error against a slicer, well over its
/// second-to-second spread).
const CHECK_TOLERANCE: f64 = 1e-3;

/// How much less error, as a share, a stack of another layer time than
/// the first ([`StackTimes::other_layer_times`]) must have to be taken over
/// the first one's and the count's. Their stacks differ most where the
/// model's shells are least sure (thin layers next to a thick one at a
/// surface), and there the model's time of two stacks of one mesh can be
/// 0.3 % apart where PrusaSlicer's is the same (testModel: 1455 and 1460 s
/// in the model, both 1545 s sliced), worth 0.7 % of error at that limit;
/// 3DBenchy's stacks without shells gain 1.4–1.5 %.
const OTHER_MARGIN: f64 = 0.01;

/// The checks of [`time_budget_stack_checked`]: each a stack of the DP
/// timed by the non-additive model.
const MAX_CHECKS: usize = 12;

/// The paths optimal for some multiplier λ on time found so far (points of
/// the lower convex hull of (time, cost)), in order of time; each search
/// for a limit starts from the two found nearest to it.
struct Hull<'a> {
    g: &'a Graph,
    et: &'a EdgeTimes<'a>,
    points: Vec<TimedPath>,
}

impl<'a> Hull<'a> {
    fn new(g: &'a Graph, et: &'a EdgeTimes<'a>, step: f64) -> Result<Hull<'a>, BudgetError> {
        let least_error = g
            .solve_timed(et, 1.0, 0.0)
            .ok_or_else(|| g.no_stack(step))?;
        Hull::with_least_error(g, et, least_error, step)
    }

    /// [`Hull::new`] from the least-error path over `et`, already solved.
    fn with_least_error(
        g: &'a Graph,
        et: &'a EdgeTimes<'a>,
        least_error: TimedPath,
        step: f64,
    ) -> Result<Hull<'a>, BudgetError> {
        let fastest = g
            .solve_timed(et, 0.0, 1.0)
            .ok_or_else(|| g.no_stack(step))?;
        let mut points = vec![fastest, least_error];
        points.sort_by(|a, b| a.time.total_cmp(&b.time));
        Ok(Hull { g, et, points })
    }

    fn fastest(&self) -> &TimedPath {
        &self.points[0]
    }

    fn slowest(&self) -> &TimedPath {
        self.points.last().expect("two points at least")
    }

    /// The slowest hull path within `limit` (the Eisner–Severance search
    /// between the known points around it); `None` if even the fastest is over.
    fn within(&mut self, limit: f64) -> Option<TimedPath> {
        let last = self.points.last()?;
        if last.time <= limit {
            return Some(last.clone());
        }
        if self.points[0].time > limit * (1.0 + 1e-12) {
            return None;
        }
        // The known points around the limit: q within it, p over it.
        let at = self.points.partition_point(|p| p.time <= limit);
        let (mut q, mut p) = (
            self.points[at.max(1) - 1].clone(),
            self.points[at.min(self.points.len() - 1)].clone(),
        );
        for _ in 0..200 {
            let lambda = (q.path.cost - p.path.cost) / (p.time - q.time);
            if !(lambda.is_finite() && lambda > 0.0) {
                break;
            }
            let r = self
                .g
                .solve_timed(self.et, 1.0, lambda)
                .expect("feasible above");
            let line = p.path.cost + lambda * p.time;
            let value = r.path.cost + lambda * r.time;
            if value >= line - 1e-12 * line.abs().max(1.0) {
                break;
            }
            let i = self.points.partition_point(|x| x.time < r.time);
            self.points.insert(i, r.clone());
            if r.time <= limit {
                q = r;
            } else {
                p = r;
            }
        }
        Some(q)
    }
}

/// The layer count of `--budget R`: `R` times the layer count of the uniform
/// stack `uniform_layers`, rounded to the nearest integer (at least 1).
pub fn budget_layer_count(ratio: f64, uniform_layers: usize) -> usize {
    ((ratio * uniform_layers as f64).round() as usize).max(1)
}

/// The layers of `stack` that overlap any of the z-ranges (first layer
/// excluded: it is always fixed), merged into runs of consecutive layers: the
/// hook that turns edited regions of an edited stack into [`FixedRun`]s.
pub fn fixed_runs(stack: &LayerStack, ranges: &[(f64, f64)]) -> Vec<FixedRun> {
    let mut runs: Vec<FixedRun> = Vec::new();
    let mut open = false;
    for (i, (b, t)) in stack.layers().enumerate() {
        let hit = i > 0
            && ranges
                .iter()
                .any(|&(lo, hi)| b < hi.max(lo) - TOUCH_EPS && t > lo.min(hi) + TOUCH_EPS);
        match (hit, open) {
            (true, true) => runs.last_mut().expect("open run").tops.push(t),
            (true, false) => runs.push(FixedRun {
                bottom: b,
                tops: vec![t],
            }),
            _ => {}
        }
        open = hit;
    }
    runs
}

/// A stack of one layer (object no taller than the first layer) exists only for N = 1.
fn single_layer(g: &Graph, layers: usize, step: f64) -> Result<LayerStack, BudgetError> {
    if layers == 1 {
        Ok(LayerStack::from_tops(vec![g.pos(1)]))
    } else {
        Err(count_error(g, layers, 1, 1, step))
    }
}

/// `layers` is not a count the graph's stacks can have: they have `min..=max`.
fn count_error(g: &Graph, layers: usize, min: usize, max: usize, step: f64) -> BudgetError {
    BudgetError::Count {
        wanted: layers,
        min,
        max,
        h_min: g.h_min,
        h_max: g.h_max,
        step,
    }
}

#[cfg(test)]
mod tests {
    use super::graph::{candidates, flat_levels};
    use super::*;
    use crate::mesh::Mesh;
    use crate::shapes;
    use crate::stack::metric::HeightLimits;
    use crate::stack::surface::Surface;
    use crate::stack::violations;

    const PARAMS: SliceParams = SliceParams {
        limits: HeightLimits { min: 0.1, max: 0.3 },
        first_layer: 0.2,
    };
    const STEP: f64 = 0.05;
    const LAT: Lattice = Lattice {
        step: STEP,
        features: true,
    };

    /// How often [`budget_stack`] fell back to the count-constrained DP.
    pub(super) static FALLBACKS: std::sync::atomic::AtomicUsize =
        std::sync::atomic::AtomicUsize::new(0);
    static GREEDY_EXTRA: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    pub(super) static SPLICES: std::sync::atomic::AtomicUsize =
        std::sync::atomic::AtomicUsize::new(0);
    const Q: Metric = Metric::Volumetric { quality: 0.6 };

    /// Small solids with steep, shallow and flat parts, flats on and off the lattice.
    fn meshes() -> Vec<Mesh> {
        vec![
            shapes::revolve(
                &[(3.0, 0.0), (2.9, 0.4), (1.0, 0.7), (1.0, 1.0), (0.0, 1.33)],
                6,
            ),
            shapes::revolve(&[(3.0, 0.0), (3.0, 0.6), (1.5, 0.6), (1.2, 1.22)], 5),
            shapes::revolve(&[(3.0, 0.0), (3.0, 0.62), (1.5, 0.62), (0.5, 1.3)], 5),
            shapes::sphere(0.64, 6, 6),
            // Vertical walls only: the least cost is piecewise linear in the
            // count, so the multiplier meets ties and the splice is needed.
            shapes::prism(2.0, 1.3, 6),
        ]
    }

    /// Every lattice stack, by depth-first search: tops on multiples of STEP
    /// (and the object's top), heights in range, the `run` kept as given.
    fn all_stacks(height: f64, flats: &[f64], run: Option<&FixedRun>) -> Vec<Vec<f64>> {
        // The candidate set is the problem's definition, shared with the solver.
        let mut cands = match run {
            None => candidates(PARAMS.first_layer, height, LAT, flats),
            Some(r) => {
                let mut c = candidates(PARAMS.first_layer, r.bottom, LAT, flats);
                c.push(r.bottom);
                c.extend(candidates(*r.tops.last().unwrap(), height, LAT, flats));
                c
            }
        };
        cands.push(height);
        let mut out = Vec::new();
        let mut tops = vec![PARAMS.first_layer];
        fn dfs(
            tops: &mut Vec<f64>,
            cands: &[f64],
            height: f64,
            run: Option<&FixedRun>,
            out: &mut Vec<Vec<f64>>,
        ) {
            let cur = *tops.last().unwrap();
            if (cur - height).abs() < 1e-12 {
                out.push(tops.clone());
                return;
            }
            if let Some(r) = run {
                if (cur - r.bottom).abs() < 1e-9 {
                    let n = tops.len();
                    tops.extend_from_slice(&r.tops);
                    dfs(tops, cands, height, run, out);
                    tops.truncate(n);
                    return;
                }
            }
            for &z in cands {
                let h = z - cur;
                if h < PARAMS.limits.min - 1e-9 {
                    continue;
                }
                if h > PARAMS.limits.max + 1e-9 {
                    break;
                }
                if run.is_some_and(|r| cur < r.bottom - 1e-9 && z > r.bottom + 1e-9) {
                    continue;
                }
                tops.push(z);
                dfs(tops, cands, height, run, out);
                tops.pop();
            }
        }
        dfs(&mut tops, &cands, height, run, &mut out);
        out
    }

    /// Per layer count: the least error over all stacks, and over those that
    /// also keep the bound (fixed layers exempt).
    fn brute(mesh: &Mesh, run: Option<&FixedRun>) -> (Vec<f64>, Vec<f64>) {
        let es = ErrorSurface::new(mesh);
        let s = Surface::new(mesh);
        let mut any = vec![f64::INFINITY; 64];
        let mut bounded = vec![f64::INFINITY; 64];
        for tops in all_stacks(es.height, &flat_levels(&es), run) {
            let stack = LayerStack::from_tops(tops);
            let e = es.mean_error(&stack).unwrap();
            let n = stack.len();
            any[n] = any[n].min(e);
            let fixed_tops = run.map_or(&[][..], |r| &r.tops[..]);
            let ok = stack.layers().skip(1).all(|(b, t)| {
                fixed_tops.iter().any(|&f| (f - t).abs() < 1e-12)
                    || violations(&s, &LayerStack::from_tops(vec![b, t]), &Q, &PARAMS.limits).pairs
                        == 0
            });
            if ok {
                bounded[n] = bounded[n].min(e);
            }
        }
        (any, bounded)
    }

    // `n` is a layer count handed to the solvers, not just an index.
    #[allow(clippy::needless_range_loop)]
    fn check(mesh: &Mesh, run: Option<FixedRun>) {
        let es = ErrorSurface::new(mesh);
        let fixed: Vec<FixedRun> = run.iter().cloned().collect();
        let (any, bounded) = brute(mesh, run.as_ref());
        let feasible: Vec<usize> = (0..64).filter(|&n| any[n].is_finite()).collect();
        eprintln!(
            "counts {:?}, with the bound {:?}",
            feasible,
            (0..64)
                .filter(|&n| bounded[n].is_finite())
                .collect::<Vec<_>>()
        );
        assert!(feasible.len() >= 3, "test case too small: {feasible:?}");
        for (table, bound) in [(&any, None), (&bounded, Some(Q))] {
            let Some(lo) = (0..64).find(|&n| table[n].is_finite()) else {
                assert!(matches!(
                    budget_stack(&es, &PARAMS, feasible[0], LAT, bound, &fixed),
                    Err(BudgetError::NoStack { .. })
                ));
                continue;
            };
            let hi = (0..64).rev().find(|&n| table[n].is_finite()).unwrap();
            for n in lo.saturating_sub(1)..=hi + 1 {
                let fast = budget_stack(&es, &PARAMS, n, LAT, bound, &fixed);
                let slow = exact_budget_stack(&es, &PARAMS, n, LAT, bound, &fixed);
                if !table[n].is_finite() {
                    assert!(
                        matches!(fast, Err(BudgetError::Count { min, max, .. }) if min == lo && max == hi),
                        "n={n}: {fast:?}"
                    );
                    assert!(slow.is_err());
                    continue;
                }
                let (fast, slow) = (fast.unwrap(), slow.unwrap());
                assert_eq!(fast.len(), n);
                assert_eq!(slow.len(), n);
                for s in [&fast, &slow] {
                    let e = es.mean_error(s).unwrap();
                    assert!(
                        (e - table[n]).abs() <= 1e-12 * table[n],
                        "n={n} bound={bound:?}: {e} vs brute force {}",
                        table[n]
                    );
                    for r in &fixed {
                        for t in &r.tops {
                            assert!(s.tops.iter().any(|x| x == t), "fixed top {t} lost");
                        }
                    }
                }
            }
            if bound.is_some() {
                let few = fewest_layers_stack(&es, &PARAMS, &Q, LAT, &fixed).unwrap();
                assert_eq!(few.len(), lo, "fewest layers");
                let greedy = greedy_lattice_stack(&es, &PARAMS, &Q, LAT, &fixed).unwrap();
                assert!(greedy.len() >= lo);
                GREEDY_EXTRA.fetch_add(greedy.len() - lo, std::sync::atomic::Ordering::Relaxed);
                let e = es.mean_error(&few).unwrap();
                assert!((e - table[lo]).abs() <= 1e-12 * table[lo]);
            }
        }
    }

    #[test]
    fn budget_is_optimal_against_brute_force() {
        for m in meshes() {
            check(&m, None);
        }
        assert_eq!(FALLBACKS.load(std::sync::atomic::Ordering::Relaxed), 0);
        eprintln!(
            "greedy extra layers: {}",
            GREEDY_EXTRA.load(std::sync::atomic::Ordering::Relaxed)
        );
        // The prism's ties made the multiplier search splice at least once.
        assert!(SPLICES.load(std::sync::atomic::Ordering::Relaxed) > 0);
    }

    #[test]
    fn budget_with_fixed_layers_is_optimal_against_brute_force() {
        let run = FixedRun {
            bottom: 0.6,
            tops: vec![0.67, 0.74, 0.81],
        };
        for m in meshes() {
            check(&m, Some(run.clone()));
        }
    }

    #[test]
    fn fixed_runs_pick_the_edited_layers() {
        let stack = LayerStack::from_heights(&[0.2, 0.1, 0.1, 0.3, 0.3, 0.15, 0.15]);
        let runs = fixed_runs(&stack, &[(0.25, 0.45), (1.0, 1.25)]);
        assert_eq!(runs.len(), 2);
        assert!((runs[0].bottom - 0.2).abs() < 1e-12);
        assert_eq!(runs[0].tops.len(), 3);
        assert_eq!(runs[1].tops.len(), 2);
        assert!((runs[1].tops[1] - 1.3).abs() < 1e-12);
        // The first layer is never part of a run.
        assert!(fixed_runs(&stack, &[(0.0, 0.15)]).is_empty());
    }

    #[test]
    fn bad_input_is_reported() {
        let es = ErrorSurface::new(&shapes::cuboid(2.0, 2.0, 2.0));
        assert_eq!(
            budget_stack(&es, &PARAMS, 10, Lattice::z_step(0.0), None, &[]),
            Err(BudgetError::BadLattice(0.0))
        );
        let overlap = [
            FixedRun {
                bottom: 0.5,
                tops: vec![0.7],
            },
            FixedRun {
                bottom: 0.6,
                tops: vec![0.8],
            },
        ];
        assert!(matches!(
            budget_stack(&es, &PARAMS, 10, Lattice::default(), None, &overlap),
            Err(BudgetError::BadFixed { index: 2, .. })
        ));
        // A 0.25 mm object is one layer.
        let flat = ErrorSurface::new(&shapes::cuboid(2.0, 2.0, 0.25));
        assert_eq!(
            budget_stack(&flat, &PARAMS, 1, Lattice::default(), None, &[])
                .unwrap()
                .len(),
            1
        );
        assert!(budget_stack(&flat, &PARAMS, 2, Lattice::default(), None, &[]).is_err());
        assert_eq!(budget_layer_count(0.5, 101), 51);
    }

    #[test]
    fn budget_beats_uniform_at_equal_count() {
        let mesh = shapes::sphere(10.0, 48, 48);
        let es = ErrorSurface::new(&mesh);
        for n in [80, 120, 180] {
            let b = budget_stack(&es, &PARAMS, n, Lattice::default(), None, &[]).unwrap();
            let u = crate::report::uniform_with_count(es.height, n, 0.2);
            let (eb, eu) = (es.mean_error(&b).unwrap(), es.mean_error(&u).unwrap());
            assert_eq!(b.len(), n);
            assert!(eb < eu, "n={n}: budget {eb} uniform {eu}");
        }
    }
    /// A layer's time that grows with its section and shrinks with height,
    /// like the print-time model's: a made-up but position-dependent cost.
    fn toy_time(b: f64, t: f64) -> f64 {
        let z = 0.5 * (b + t);
        1.0 + (3.0 - z) * 2.0 + 0.5 / (t - b)
    }

    #[test]
    fn time_budget_is_optimal_for_its_time() {
        for mesh in meshes() {
            let es = ErrorSurface::new(&mesh);
            let all: Vec<(f64, f64)> = all_stacks(es.height, &flat_levels(&es), None)
                .into_iter()
                .map(|tops| {
                    let s = LayerStack::from_tops(tops);
                    let time: f64 = s.layers().map(|(b, t)| toy_time(b, t)).sum();
                    (time, es.mean_error(&s).unwrap())
                })
                .collect();
            let fastest = all.iter().map(|a| a.0).fold(f64::INFINITY, f64::min);
            let slowest = all.iter().map(|a| a.0).fold(0.0, f64::max);
            for f in [0.0, 0.2, 0.5, 0.8, 1.0] {
                let limit = fastest + f * (slowest - fastest);
                let s = time_budget_stack(&es, &PARAMS, limit, &toy_time, LAT, None, &[]).unwrap();
                let time: f64 = s.layers().map(|(b, t)| toy_time(b, t)).sum();
                let err = es.mean_error(&s).unwrap();
                assert!(time <= limit + 1e-9, "{time} > {limit}");
                // No stack as fast or faster has less error (hull optimality).
                for &(t, e) in &all {
                    if t <= time + 1e-12 {
                        assert!(e >= err - 1e-12, "a stack of {t} s has {e} < {err}");
                    }
                }
            }
            let none = time_budget_stack(&es, &PARAMS, fastest * 0.99, &toy_time, LAT, None, &[]);
            assert!(matches!(none, Err(BudgetError::Time { .. })));
        }
    }

    #[test]
    fn a_checked_time_budget_keeps_the_checked_limit() {
        // A stack's time that is not additive: each layer thinner than half
        // the one above it costs 2 s more (as thin layers under a thick top
        // are solid in a slicer's G-code).
        let checked = |s: &LayerStack| -> f64 {
            let layers: Vec<(f64, f64)> = s.layers().collect();
            let extra = layers
                .windows(2)
                .filter(|w| w[0].1 - w[0].0 < 0.5 * (w[1].1 - w[1].0))
                .count();
            layers.iter().map(|&(b, t)| toy_time(b, t)).sum::<f64>() + 2.0 * extra as f64
        };
        let additive = |s: &LayerStack| s.layers().map(|(b, t)| toy_time(b, t)).sum::<f64>();
        for mesh in meshes() {
            let es = ErrorSurface::new(&mesh);
            let Err(BudgetError::Time { fastest, .. }) =
                time_budget_stack(&es, &PARAMS, 0.0, &toy_time, LAT, None, &[])
            else {
                panic!("no stack prints in no time");
            };
            let mut kept = 0;
            for limit in [1.1, 1.5, 3.0].map(|f| f * fastest) {
                let times = StackTimes {
                    layer_time: &toy_time,
                    other_layer_times: &[],
                    stack_time: &checked,
                };
                let Ok(s) = time_budget_stack_checked(&es, &PARAMS, limit, times, LAT, None, &[])
                else {
                    continue;
                };
                assert!(checked(&s) <= limit + 1e-9, "{} > {limit}", checked(&s));
                kept += 1;
                // With a second layer time its stacks are candidates too:
                // still within the limit, and never more error.
                let alt = |b: f64, t: f64| 1.0 + 2.0 * (b + t) + 0.5 / (t - b);
                let both = StackTimes {
                    other_layer_times: &[&alt],
                    ..times
                };
                let s2 = time_budget_stack_checked(&es, &PARAMS, limit, both, LAT, None, &[])
                    .expect("the first layer time's stack is still there");
                assert!(checked(&s2) <= limit + 1e-9);
                let (e1, e2) = (es.mean_error(&s).unwrap(), es.mean_error(&s2).unwrap());
                assert!(e2 <= e1 + 1e-12, "{e2} > {e1}");
                // Checked by the additive time itself, it is the plain time budget.
                let same = StackTimes {
                    layer_time: &toy_time,
                    other_layer_times: &[],
                    stack_time: &additive,
                };
                let a =
                    time_budget_stack_checked(&es, &PARAMS, limit, same, LAT, None, &[]).unwrap();
                let b = time_budget_stack(&es, &PARAMS, limit, &toy_time, LAT, None, &[]).unwrap();
                // Within the search's tolerance of the limit, and with no
                // more error than the plain time budget's (or no more than
                // the hull's step to it).
                let (ea, eb) = (es.mean_error(&a).unwrap(), es.mean_error(&b).unwrap());
                assert!(additive(&a) <= limit + 1e-9);
                assert!(
                    ea <= eb + 1e-12 || additive(&a) >= limit * (1.0 - CHECK_TOLERANCE),
                    "{ea} > {eb}"
                );
            }
            assert!(kept >= 2, "{kept} limits kept");
            // Below the fastest stack's checked time: an error, not a stack.
            let times = StackTimes {
                layer_time: &toy_time,
                other_layer_times: &[],
                stack_time: &checked,
            };
            let none = time_budget_stack_checked(&es, &PARAMS, 0.5, times, LAT, None, &[]);
            assert!(matches!(none, Err(BudgetError::Time { .. })), "{none:?}");
        }
    }

    #[test]
    fn a_second_layer_time_adds_its_stacks() {
        // Checked by the second layer time's own sum, the search finds that
        // time's plain time-budget stack (or one as good), which the first
        // layer time's and the count's searches miss at some limits.
        let alt = |b: f64, t: f64| 1.0 + 2.0 * (b + t) + 0.5 / (t - b);
        let alt_sum = |s: &LayerStack| s.layers().map(|(b, t)| alt(b, t)).sum::<f64>();
        let with = StackTimes {
            layer_time: &toy_time,
            other_layer_times: &[&alt],
            stack_time: &alt_sum,
        };
        let without = StackTimes {
            other_layer_times: &[],
            ..with
        };
        let mut better = 0;
        for mesh in [
            shapes::fig6_tower(4.0, 1.5, 24),
            shapes::sphere(4.0, 12, 12),
        ] {
            let es = ErrorSurface::new(&mesh);
            let fastest = fewest_layers_stack(&es, &PARAMS, &Q, LAT, &[])
                .map(|s| alt_sum(&s))
                .unwrap();
            for f in [1.2, 1.5, 2.0, 3.0] {
                let limit = f * fastest;
                let plain = time_budget_stack(&es, &PARAMS, limit, &alt, LAT, None, &[]).unwrap();
                let a =
                    time_budget_stack_checked(&es, &PARAMS, limit, with, LAT, None, &[]).unwrap();
                let b = time_budget_stack_checked(&es, &PARAMS, limit, without, LAT, None, &[])
                    .unwrap();
                let (ea, eb, ep) = (
                    es.mean_error(&a).unwrap(),
                    es.mean_error(&b).unwrap(),
                    es.mean_error(&plain).unwrap(),
                );
                assert!(alt_sum(&a) <= limit + 1e-9 && alt_sum(&b) <= limit + 1e-9);
                assert!(
                    ea <= ep + 1e-12 || alt_sum(&a) >= limit * (1.0 - CHECK_TOLERANCE),
                    "{ea} > {ep}"
                );
                assert!(ea <= eb + 1e-12, "{ea} > {eb}");
                if ea < eb - 1e-9 {
                    better += 1;
                }
            }
        }
        assert!(
            better > 0,
            "the second layer time never found a better stack"
        );
    }

    #[test]
    fn constant_layer_time_is_the_layer_budget() {
        let mesh = shapes::fig6_tower(4.0, 1.5, 24);
        let es = ErrorSurface::new(&mesh);
        let lat = Lattice::default();
        for n in [40, 55, 70] {
            let by_count = budget_stack(&es, &PARAMS, n, lat, None, &[]).unwrap();
            let by_time =
                time_budget_stack(&es, &PARAMS, n as f64 + 0.5, &|_, _| 1.0, lat, None, &[])
                    .unwrap();
            assert_eq!(by_time.len(), n);
            let (a, b) = (
                es.mean_error(&by_count).unwrap(),
                es.mean_error(&by_time).unwrap(),
            );
            assert!((a - b).abs() <= 1e-12 * a, "{a} vs {b}");
        }
    }
}
