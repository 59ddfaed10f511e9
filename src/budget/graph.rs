//! The lattice graph of one budget problem: its nodes (the candidate layer
//! tops between the fixed ones), the allowed layers between them (height
//! window, keep-bound tables) and the shortest-path passes over it, ranked by
//! cost and layer count.

use super::{BudgetError, FixedRun, Lattice, END_GAP, HEIGHT_TOL};
use crate::report::{AreaProfile, ErrorSurface, Locator};
use crate::stack::metric::Metric;
use crate::stack::slicing::SliceParams;
use crate::stack::{allowed_height, LayerStack, TOUCH_EPS};

/// The path from the start node (1) to `last`, following each node's best
/// predecessor.
pub(super) fn back_from(prev: &[u32], last: usize) -> Vec<usize> {
    let mut nodes = vec![last];
    while *nodes.last().expect("never empty") != 1 {
        nodes.push(prev[*nodes.last().expect("never empty")] as usize);
    }
    nodes.reverse();
    nodes
}

/// How one DP pass ranks paths: by `(α·cost + β·count, γ·cost + δ·count)`,
/// lexicographically.
#[derive(Clone, Copy, Debug)]
pub(super) struct Rank {
    pub(super) alpha: f64,
    pub(super) beta: f64,
    pub(super) gamma: f64,
    pub(super) delta: f64,
}

impl Rank {
    /// `cost + λ·count`, ties to fewer layers.
    pub(super) fn lagrange(lambda: f64) -> Rank {
        Rank {
            alpha: 1.0,
            beta: lambda,
            gamma: 0.0,
            delta: 1.0,
        }
    }
    /// Fewest layers, then least cost.
    pub(super) const FEWEST: Rank = Rank {
        alpha: 0.0,
        beta: 1.0,
        gamma: 1.0,
        delta: 0.0,
    };
    /// Most layers, then least cost.
    pub(super) const MOST: Rank = Rank {
        alpha: 0.0,
        beta: -1.0,
        gamma: 1.0,
        delta: 0.0,
    };
}

/// What a node's incoming layers are.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Node {
    /// The first layer's top: the start of every path.
    Start,
    /// A top inside a fixed run: only the run's layer ending here.
    Fixed,
    /// A free node: layers from any node at or after `from` within the window.
    Free { from: usize },
}

/// The lattice graph of one problem.
pub(super) struct Graph {
    pub(super) profile: AreaProfile,
    pub(super) nodes: Vec<Node>,
    pub(super) h_min: f64,
    pub(super) h_max: f64,
    /// Per elementary interval `(p_k, p_k+1)`, the least allowed height of the
    /// facets crossing it; per node, of the facets touching it (keep-bound only).
    pub(super) bound: Option<(Vec<f64>, Vec<f64>)>,
}

/// A path: node indices from the start node to the last node.
#[derive(Clone, Debug)]
pub(super) struct Path {
    pub(super) nodes: Vec<usize>,
    pub(super) cost: f64,
}

impl Path {
    pub(super) fn count(&self) -> usize {
        self.nodes.len() - 1
    }
}

impl Graph {
    pub(super) fn build(
        surface: &ErrorSurface,
        params: &SliceParams,
        lattice: Lattice,
        keep_bound: Option<&Metric>,
        fixed: &[FixedRun],
    ) -> Result<Graph, BudgetError> {
        let step = lattice.step;
        if !(step >= 1e-4 && step.is_finite()) {
            return Err(BudgetError::BadLattice(step));
        }
        let flats = if lattice.features {
            flat_levels(surface)
        } else {
            Vec::new()
        };
        let top = surface.height;
        let first = params.first_layer;
        // As in the adaptive sweep, an object no taller than the first layer
        // plus one printable layer is a single layer.
        if top <= first + params.limits.min - TOUCH_EPS {
            return Ok(Graph {
                profile: surface.profile(vec![0.0, top]),
                nodes: vec![Node::Fixed, Node::Start],
                h_min: params.limits.min,
                h_max: params.limits.max,
                bound: None,
            });
        }
        let mut positions = vec![0.0, first];
        let mut nodes = vec![Node::Fixed, Node::Start];
        let mut cursor = first;
        let free_segment = |positions: &mut Vec<f64>, nodes: &mut Vec<Node>, a: f64, b: f64| {
            let from = positions.len() - 1;
            for z in candidates(a, b, lattice, &flats) {
                positions.push(z);
                nodes.push(Node::Free { from });
            }
            positions.push(b);
            nodes.push(Node::Free { from });
        };
        for (idx, run) in fixed.iter().enumerate() {
            let bad = |what: String| BudgetError::BadFixed {
                index: idx + 1,
                what,
            };
            if run.tops.is_empty() {
                // A forced top (a flat face's height): the free segment
                // below it ends there, and the next one starts there.
                if run.bottom <= cursor + TOUCH_EPS || run.bottom >= top - TOUCH_EPS {
                    return Err(bad(format!(
                        "the forced top {} mm is not between {} mm and the object's top {} mm",
                        run.bottom, cursor, top
                    )));
                }
                free_segment(&mut positions, &mut nodes, cursor, run.bottom);
                cursor = run.bottom;
                continue;
            }
            if run.bottom < cursor - TOUCH_EPS {
                return Err(bad(format!(
                    "it starts at {} mm, below the layer above it ({} mm)",
                    run.bottom, cursor
                )));
            }
            let mut below = run.bottom;
            for &t in &run.tops {
                if t.is_nan() || t <= below + TOUCH_EPS {
                    return Err(bad(format!("layer top {t} mm is not above {below} mm")));
                }
                below = t;
            }
            if below > top + TOUCH_EPS {
                return Err(bad(format!(
                    "it ends at {below} mm, above the object's top {top} mm"
                )));
            }
            if run.bottom > cursor + TOUCH_EPS {
                free_segment(&mut positions, &mut nodes, cursor, run.bottom);
            }
            for &t in &run.tops {
                positions.push(t);
                nodes.push(Node::Fixed);
            }
            cursor = below;
        }
        if top > cursor + TOUCH_EPS {
            free_segment(&mut positions, &mut nodes, cursor, top);
        }
        let bound = keep_bound.map(|metric| bound_tables(surface, &positions, metric, params));
        Ok(Graph {
            profile: surface.profile(positions),
            nodes,
            h_min: params.limits.min,
            h_max: params.limits.max,
            bound,
        })
    }

    pub(super) fn pos(&self, k: usize) -> f64 {
        self.profile.positions[k]
    }

    pub(super) fn last(&self) -> usize {
        self.nodes.len() - 1
    }

    /// Calls `f(i, cost)` for every allowed layer ending at node `j`.
    #[inline]
    pub(super) fn incoming(&self, j: usize, mut f: impl FnMut(usize, f64)) {
        match self.nodes[j] {
            Node::Start => {}
            Node::Fixed => f(j - 1, self.profile.layer_cost(j - 1, j)),
            Node::Free { from } => {
                let pj = self.pos(j);
                let mut lim = f64::INFINITY;
                let mut i = j;
                while i > from {
                    i -= 1;
                    let h = pj - self.pos(i);
                    if h > self.h_max + HEIGHT_TOL {
                        break;
                    }
                    if let Some((gaps, points)) = &self.bound {
                        lim = lim.min(gaps[i]);
                        if i + 1 < j {
                            lim = lim.min(points[i + 1]);
                        }
                        // Thicker layers only meet more facets: stop at the first miss.
                        if h > lim * (1.0 + 1e-9) {
                            break;
                        }
                    }
                    if h >= self.h_min - HEIGHT_TOL {
                        f(i, self.profile.layer_cost(i, j));
                    }
                }
            }
        }
    }

    /// The best path under `rank`, or `None` when no path reaches the top.
    pub(super) fn solve(&self, rank: Rank) -> Option<Path> {
        let n = self.nodes.len();
        let mut prim = vec![f64::INFINITY; n];
        let mut sec = vec![f64::INFINITY; n];
        let mut cost = vec![0.0; n];
        let mut count = vec![0u32; n];
        let mut prev = vec![u32::MAX; n];
        prim[1] = 0.0;
        sec[1] = 0.0;
        for j in 2..n {
            let (mut bp, mut bs, mut bi, mut bc) = (f64::INFINITY, f64::INFINITY, usize::MAX, 0.0);
            self.incoming(j, |i, c| {
                if prim[i] == f64::INFINITY {
                    return;
                }
                let p = prim[i] + rank.alpha * c + rank.beta;
                let s = sec[i] + rank.gamma * c + rank.delta;
                if p < bp || (p == bp && s < bs) {
                    (bp, bs, bi, bc) = (p, s, i, c);
                }
            });
            if bi != usize::MAX {
                prim[j] = bp;
                sec[j] = bs;
                cost[j] = cost[bi] + bc;
                count[j] = count[bi] + 1;
                prev[j] = bi as u32;
            }
        }
        let last = self.last();
        if prim[last] == f64::INFINITY {
            return None;
        }
        let nodes = back_from(&prev, last);
        Some(Path {
            nodes,
            cost: cost[last],
        })
    }

    /// The count-constrained DP: the least-cost path with exactly `layers`
    /// edges. O(layers × nodes × window) time, O(layers × nodes) memory.
    pub(super) fn solve_exact(&self, layers: usize) -> Option<Path> {
        let n = self.nodes.len();
        let mut best = vec![f64::INFINITY; n];
        best[1] = 0.0;
        let mut prev = vec![u32::MAX; (layers + 1) * n];
        for k in 1..=layers {
            let mut next = vec![f64::INFINITY; n];
            for (j, slot) in next.iter_mut().enumerate().skip(2) {
                let mut bi = u32::MAX;
                self.incoming(j, |i, c| {
                    let v = best[i] + c;
                    if v < *slot {
                        *slot = v;
                        bi = i as u32;
                    }
                });
                prev[k * n + j] = bi;
            }
            best = next;
        }
        let last = self.last();
        if best[last] == f64::INFINITY {
            return None;
        }
        let mut nodes = vec![last];
        for k in (1..=layers).rev() {
            nodes.push(prev[k * n + *nodes.last().unwrap()] as usize);
        }
        nodes.reverse();
        Some(Path {
            nodes,
            cost: best[last],
        })
    }

    /// The cost of a path, recomputed from its edges.
    pub(super) fn path_cost(&self, nodes: &[usize]) -> Option<f64> {
        let mut total = 0.0;
        for w in nodes.windows(2) {
            let mut found = None;
            self.incoming(w[1], |i, c| {
                if i == w[0] {
                    found = Some(c);
                }
            });
            total += found?;
        }
        Some(total)
    }

    /// A path with exactly `target` layers from `p` (fewer) and `q` (more),
    /// both optimal for the same multiplier (see the module docs).
    pub(super) fn splice(&self, p: &Path, q: &Path, target: usize) -> Option<Path> {
        let (a, d) = (p.count(), target - p.count());
        let (pn, qn) = (&p.nodes, &q.nodes);
        let i = (0..a).rev().find(|&i| qn[i + d] >= pn[i])?;
        let mut nodes: Vec<usize> = qn[..=i + d].to_vec();
        nodes.extend_from_slice(&pn[i + 1..]);
        let cost = self.path_cost(&nodes)?;
        Some(Path { nodes, cost })
    }

    pub(super) fn stack(&self, path: &Path) -> LayerStack {
        LayerStack::from_tops(path.nodes.iter().map(|&k| self.pos(k)).collect())
    }

    pub(super) fn no_stack(&self, step: f64) -> BudgetError {
        BudgetError::NoStack {
            h_min: self.h_min,
            h_max: self.h_max,
            step,
            bound: if self.bound.is_some() {
                " while keeping the quality bound"
            } else {
                ""
            },
        }
    }
}

/// The candidate tops strictly inside a free segment `(a, b)`, ascending:
/// multiples of the step; with `lattice.features` also the step counted down
/// from `b` (so a run of lattice-height layers can end exactly at the object's
/// top or an edited region) and the heights of flat faces. Candidates closer
/// than `2·TOUCH_EPS` to the one below, or than [`END_GAP`] to an end, are
/// dropped: no printable layer is that thin.
pub(super) fn candidates(a: f64, b: f64, lattice: Lattice, flats: &[f64]) -> Vec<f64> {
    let step = lattice.step;
    let (lo, hi) = (a + END_GAP, b - END_GAP);
    let k0 = ((lo / step).floor() as i64 + 1).max(1);
    let grid: Vec<f64> = (k0..)
        .map(|k| k as f64 * step)
        .take_while(|&z| z < hi)
        .filter(|&z| z > lo)
        .collect();
    if !lattice.features {
        return grid;
    }
    // A grid point within the touch tolerance already reproduces a flat or
    // stands for the top-anchored point, and it keeps lattice heights exact.
    let near_grid = |z: f64| {
        let k = grid.partition_point(|&g| g < z);
        (k < grid.len() && grid[k] - z <= 2.0 * TOUCH_EPS)
            || (k > 0 && z - grid[k - 1] <= 2.0 * TOUCH_EPS)
    };
    let mut extra: Vec<f64> = (1..)
        .map(|k| b - k as f64 * step)
        .take_while(|&z| z > lo)
        .filter(|&z| z < hi)
        .collect();
    extra.reverse();
    let f = flats.partition_point(|&z| z <= lo);
    extra.extend(flats[f..].iter().copied().take_while(|&z| z < hi));
    let mut all = grid.clone();
    all.extend(extra.into_iter().filter(|&z| !near_grid(z)));
    all.sort_unstable_by(f64::total_cmp);
    all.dedup_by(|z, p| *z - *p <= 2.0 * TOUCH_EPS);
    all
}

/// Heights of the horizontal facets, ascending, one per flat (within the touch tolerance).
pub(super) fn flat_levels(surface: &ErrorSurface) -> Vec<f64> {
    let mut levels: Vec<f64> = surface
        .facets
        .iter()
        .filter(|f| f.is_horizontal())
        .map(|f| f.level())
        .collect();
    levels.sort_unstable_by(f64::total_cmp);
    levels.dedup_by(|b, a| *b - *a <= 2.0 * TOUCH_EPS);
    levels
}

/// Least allowed height per elementary lattice interval and per lattice point,
/// with the touch rule of [`crate::stack::violations`]: a facet meets the layer
/// `(a, b)` when `z_min < b − ε` and `z_max > a + ε`, i.e. when it meets one of
/// the open gaps `(p_k + ε, p_k+1 − ε)` or closed points `[p_k − ε, p_k + ε]`
/// that tile `(a + ε, b − ε)`.
pub(super) fn bound_tables(
    surface: &ErrorSurface,
    positions: &[f64],
    metric: &Metric,
    params: &SliceParams,
) -> (Vec<f64>, Vec<f64>) {
    let m = positions.len();
    let mut gaps = vec![f64::INFINITY; m];
    let mut points = vec![f64::INFINITY; m];
    let eps = TOUCH_EPS;
    let find = Locator::new(positions);
    for f in &surface.facets {
        let allowed = allowed_height(metric, &params.limits, f.n_z);
        let (lo, hi) = (f.z[0], f.z[2]);
        // Gaps k with p_k+1 − ε > lo and p_k + ε < hi.
        let mut k = find.first_above(lo + eps).saturating_sub(1);
        while k + 1 < m && positions[k] + eps < hi {
            if positions[k + 1] - eps > lo {
                gaps[k] = gaps[k].min(allowed);
            }
            k += 1;
        }
        // Points with p_k + ε ≥ lo and p_k − ε ≤ hi.
        let mut k = find.first_at_or_above(lo - eps);
        while k < m && positions[k] - eps <= hi {
            points[k] = points[k].min(allowed);
            k += 1;
        }
    }
    (gaps, points)
}
