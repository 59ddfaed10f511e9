//! How a stack was made: the parameters and the user's edits, stored in a 3MF
//! as varilayer's own metadata entry so `apply` can reproduce the profile and
//! stack new edits on the old ones.
//!
//! ```
//! use varilayer::recipe::{build_stack_for_mesh, Recipe};
//! use varilayer::shapes;
//! use varilayer::stack::{Metric, SliceParams};
//! let mut recipe = Recipe::adaptive(Metric::Volumetric { quality: 0.5 }, SliceParams::default());
//! recipe.z_step = Some(0.04);
//! let stack = build_stack_for_mesh(&shapes::cone(45.0, 10.0, 64), &recipe).unwrap();
//! assert!(stack.tops.iter().all(|z| (z / 0.04 - (z / 0.04).round()).abs() < 1e-9));
//! // A recipe is what varilayer stores in a 3MF: it reads back as it was.
//! let json = serde_json::to_string(&recipe).unwrap();
//! assert_eq!(serde_json::from_str::<Recipe>(&json).unwrap(), recipe);
//! ```

use serde::{Deserialize, Serialize};

use crate::curve::edit::Edit;
use crate::curve::grade::grade_through;
use crate::curve::{layers_from_curve_through, BoundCap, HeightCurve};
use crate::stack::metric::Metric;
use crate::stack::slicing::{adaptive_stack_proved, uniform_stack, SliceParams};
use crate::stack::surface::Surface;
use crate::stack::LayerStack;

/// Everything needed to recompute one object's stack.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Recipe {
    /// The metric for adaptive stacks; `None` with `uniform`.
    pub metric: Option<Metric>,
    /// Uniform layer height instead of adaptive, mm.
    pub uniform: Option<f64>,
    /// Printer limits and first layer.
    pub params: SliceParams,
    /// Spline smoothing strength (0 = interpolate the stack as is).
    #[serde(default)]
    pub smoothing: f64,
    /// Smoothing may only lower heights where it would exceed the bound.
    #[serde(default)]
    pub keep_bound: bool,
    /// Printer Z step for gradation, mm.
    #[serde(default)]
    pub z_step: Option<f64>,
    /// Edits in the order they apply.
    #[serde(default)]
    pub edits: Vec<Edit>,
    /// Budget mode: the stack is chosen on the lattice for the least
    /// mean volumetric error instead of greedily; edited regions keep their layers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub budget: Option<Budget>,
    /// Give every flat face inside the object a layer top at its height
    /// ([`crate::flats`]); adaptive and budget stacks only.
    #[serde(default = "yes")]
    pub match_flats: bool,
}

fn yes() -> bool {
    true
}

/// Which budget-mode stack a recipe asks for.
// A recipe holds one budget, so the time variant's print settings cost
// nothing worth a box (which would lose `Copy`).
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Budget {
    /// Exactly this many layers (first layer included), least mean error.
    Layers(usize),
    /// The fewest lattice layers that keep the metric's bound, least error among them.
    FewestLayers,
    /// The least mean error with an estimated print time of at most `seconds`
    /// under the print-time `model` ([`crate::print_time`]).
    Time {
        /// The time limit, s.
        seconds: f64,
        /// The print settings the time is estimated with.
        model: crate::print_time::PrintModel,
    },
}

/// Why a recipe cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum RecipeError {
    /// The metric's parameter is out of range.
    #[error("{0}")]
    Metric(String),
    /// Neither an adaptive metric nor a uniform height.
    #[error("the recipe has neither a metric nor a uniform layer height; give one")]
    NoBase,
    /// Keep-the-bound mode without a metric to bound by.
    #[error("keep-the-bound mode needs the adaptive metric's bound; it has none with a uniform stack (drop --keep-bound or --uniform)")]
    KeepBoundNeedsMetric,
    /// A bad edit.
    #[error("edit {index} ({edit}): {reason}")]
    Edit {
        /// 1-based position.
        index: usize,
        /// The edit in command-line syntax.
        edit: String,
        /// What is wrong.
        reason: String,
    },
    /// The curve cannot be built (e.g. a negative smoothing strength).
    #[error(transparent)]
    Curve(#[from] crate::curve::CurveError),
    /// Gradation is impossible with these limits.
    #[error(transparent)]
    Grade(#[from] crate::curve::grade::GradeError),
    /// No budget stack exists for these constraints.
    #[error(transparent)]
    Budget(#[from] crate::budget::BudgetError),
}

/// Every stage of a built recipe, for plots and reports.
#[derive(Clone, Debug)]
pub struct Build {
    /// The automatic stack (adaptive or uniform) the curve starts from.
    pub raw: LayerStack,
    /// The height curve: the raw stack's points, smoothed, with the edits.
    pub curve: HeightCurve,
    /// Layers read from the curve (the raw stack itself when there is
    /// neither smoothing nor an edit), before gradation.
    pub ungraded: LayerStack,
    /// The final stack: `ungraded` on the Z grid when the recipe has a step.
    pub stack: LayerStack,
    /// Whether the final stack is proved to keep the metric's bound: it is
    /// the sweep's own ([`Recipe::base_stack_only`]) and the sweep proved
    /// every layer ([`crate::stack::slicing::adaptive_stack_proved`]), so
    /// [`crate::stack::violations`] would count none.
    pub within_bound: bool,
}

/// A recipe's final stack on a mesh ([`build_for_mesh`]).
#[derive(Clone, Debug)]
pub struct Built {
    /// The final stack.
    pub stack: LayerStack,
    /// As [`Build::within_bound`]; false for a budget's stack.
    pub within_bound: bool,
    /// The mesh's surface the stack was built on, for the bound check.
    pub surface: Surface,
}

impl Recipe {
    /// The paper's adaptive stack under `metric`: no smoothing, edits, Z step
    /// or budget; flat faces matched (as `varilayer layers` does by default).
    pub fn adaptive(metric: Metric, params: SliceParams) -> Recipe {
        Recipe {
            metric: Some(metric),
            uniform: None,
            params,
            smoothing: 0.0,
            keep_bound: false,
            z_step: None,
            edits: Vec::new(),
            budget: None,
            match_flats: true,
        }
    }

    /// Whether the final stack is the base stack itself: no smoothing,
    /// edit, Z step or budget changes it (so the paper's stack keeps its
    /// metric's bound as the sweep made it).
    pub fn base_stack_only(&self) -> bool {
        self.smoothing == 0.0
            && self.edits.is_empty()
            && self.z_step.is_none()
            && self.budget.is_none()
    }

    /// The layer tops this recipe's stack must have for the surface's flat
    /// faces, on the Z step when it has one (none for a uniform stack or with
    /// flat matching off).
    pub fn flat_targets(&self, surface: &Surface) -> Vec<f64> {
        self.targets_of(&self.flats(surface), surface.height, self.z_step)
    }

    /// The flat faces this recipe matches (none for a uniform stack or with
    /// flat matching off).
    fn flats(&self, surface: &Surface) -> Vec<crate::flats::Flat> {
        if !self.match_flats || self.uniform.is_some() {
            return Vec::new();
        }
        crate::flats::find_flats(surface)
    }

    /// The layer tops for `flats`, on `z_step` when given.
    fn targets_of(
        &self,
        flats: &[crate::flats::Flat],
        height: f64,
        z_step: Option<f64>,
    ) -> Vec<f64> {
        crate::flats::flat_targets(flats, &self.params, height, z_step)
    }

    /// Checks the metric, the edits and the mode combination.
    pub fn validate(&self) -> Result<(), RecipeError> {
        if let Some(m) = &self.metric {
            m.validate().map_err(RecipeError::Metric)?;
        } else if self.uniform.is_none() {
            return Err(RecipeError::NoBase);
        }
        if self.keep_bound && (self.metric.is_none() || self.uniform.is_some()) {
            return Err(RecipeError::KeepBoundNeedsMetric);
        }
        for (i, e) in self.edits.iter().enumerate() {
            e.validate().map_err(|reason| RecipeError::Edit {
                index: i + 1,
                edit: e.to_string(),
                reason,
            })?;
        }
        Ok(())
    }
}

/// Computes a recipe's stack with every stage: adaptive or uniform stack →
/// height curve through its layers → smoothing → edits → layers from the
/// curve (capped by the bound in keep-the-bound mode) → gradation (rounding
/// tops down where the nearest grid top would break the bound, in
/// keep-the-bound mode).
pub fn build(surface: &Surface, recipe: &Recipe) -> Result<Build, RecipeError> {
    recipe.validate()?;
    let params = &recipe.params;
    // The sweep and the curve end layers at the flats' own heights (the
    // bound is judged there); gradation then moves them to the step.
    // One search for the flats serves both sets of targets.
    let flats = recipe.flats(surface);
    let targets = recipe.targets_of(&flats, surface.height, None);
    let graded_targets = match recipe.z_step {
        Some(_) => recipe.targets_of(&flats, surface.height, recipe.z_step),
        None => targets.clone(),
    };
    let (raw, raw_proved) = match (recipe.uniform, &recipe.metric) {
        (Some(h), _) => (uniform_stack(surface.height, h, params), false),
        (None, Some(m)) => adaptive_stack_proved(surface, m, params, &targets),
        (None, None) => return Err(RecipeError::NoBase),
    };
    let curve = HeightCurve::from_stack(&raw)?
        .smoothed(recipe.smoothing)?
        .with_edits(&recipe.edits);
    let cap = match (&recipe.metric, recipe.keep_bound) {
        (Some(m), true) => Some(BoundCap::new(surface, m, &params.limits).exempting(&recipe.edits)),
        _ => None,
    };
    // Without smoothing or edits the curve gives the raw stack back (up to
    // rounding); use it as is so plain stacks stay bit-identical.
    let ungraded = if recipe.smoothing == 0.0 && recipe.edits.is_empty() {
        raw.clone()
    } else {
        layers_from_curve_through(&curve, surface.height, params, cap.as_ref(), &targets)
    };
    let stack = match (recipe.z_step, &cap) {
        (Some(s), Some(cap)) => {
            grade_through(&ungraded, s, &params.limits, cap.checker(), &graded_targets)?
        }
        (Some(s), None) => {
            grade_through(&ungraded, s, &params.limits, |_, _| true, &graded_targets)?
        }
        (None, _) => ungraded.clone(),
    };
    Ok(Build {
        raw,
        curve,
        ungraded,
        stack,
        within_bound: recipe.base_stack_only() && raw_proved,
    })
}

/// The final stack of a recipe (see [`build`]).
pub fn build_stack(surface: &Surface, recipe: &Recipe) -> Result<LayerStack, RecipeError> {
    build(surface, recipe).map(|b| b.stack)
}

/// Runs a recipe on a mesh, budget mode included: the budget needs each
/// facet's exact area between two planes, so it takes the mesh, not only the
/// [`Surface`]. Without a budget this is [`build_stack`]. With edits, the
/// layers of the edited stack that overlap an edit's range are kept and the
/// budget is spent on the rest.
pub fn build_stack_for_mesh(
    mesh: &crate::mesh::Mesh,
    recipe: &Recipe,
) -> Result<LayerStack, RecipeError> {
    build_for_mesh(mesh, recipe).map(|b| b.stack)
}

/// [`build_stack_for_mesh`], with whether the stack is proved to keep the
/// bound ([`Build::within_bound`]).
pub fn build_for_mesh(mesh: &crate::mesh::Mesh, recipe: &Recipe) -> Result<Built, RecipeError> {
    build_on(mesh, Surface::new(mesh), recipe)
}

/// [`build_for_mesh`] on the mesh's surface made by the caller (who may
/// have read it straight from a file; without a budget the mesh itself is
/// not read).
pub fn build_on(
    mesh: &crate::mesh::Mesh,
    surface: Surface,
    recipe: &Recipe,
) -> Result<Built, RecipeError> {
    let Some(budget) = recipe.budget else {
        let b = build(&surface, recipe)?;
        return Ok(Built {
            stack: b.stack,
            within_bound: b.within_bound,
            surface,
        });
    };
    let metric = recipe.metric.ok_or(RecipeError::KeepBoundNeedsMetric)?;
    let fixed = if recipe.edits.is_empty() {
        Vec::new()
    } else {
        let edited = build_stack(
            &surface,
            &Recipe {
                budget: None,
                ..recipe.clone()
            },
        )?;
        let ranges: Vec<(f64, f64)> = recipe.edits.iter().map(|e| e.range()).collect();
        crate::budget::fixed_runs(&edited, &ranges)
    };
    let fixed = with_forced_tops(
        fixed,
        &recipe.flat_targets(&surface),
        recipe.params.limits.min,
    );
    let errors = crate::report::ErrorSurface::new(mesh);
    let lattice = crate::budget::Lattice::from_z_step(recipe.z_step);
    let stack = match budget {
        Budget::FewestLayers => {
            crate::budget::fewest_layers_stack(&errors, &recipe.params, &metric, lattice, &fixed)?
        }
        Budget::Layers(n) => {
            let bound = recipe.keep_bound.then_some(metric);
            crate::budget::budget_stack(&errors, &recipe.params, n, lattice, bound, &fixed)?
        }
        Budget::Time { seconds, model } => {
            let bound = recipe.keep_bound.then_some(metric);
            let profile =
                crate::print_time::TimeProfile::new(mesh, model, recipe.params.first_layer);
            let kept = crate::print_time::ShellsKept::default();
            crate::budget::time_budget_stack_checked(
                &errors,
                &recipe.params,
                seconds,
                crate::budget::StackTimes {
                    layer_time: &|b, t| profile.layer_time(b, t),
                    other_layer_times: &[&|b, t| profile.layer_time_without_shells(b, t)],
                    stack_time: &|s| profile.stack_time_kept(s, &kept),
                },
                lattice,
                bound,
                &fixed,
            )?
        }
    };
    Ok(Built {
        stack,
        within_bound: false,
        surface,
    })
}

/// Merges forced tops (flat faces) into the edited runs, in order; a target
/// inside an edited run, or nearer than `h_min` to one, is left to the run.
fn with_forced_tops(
    fixed: Vec<crate::budget::FixedRun>,
    targets: &[f64],
    h_min: f64,
) -> Vec<crate::budget::FixedRun> {
    use crate::budget::FixedRun;
    let clear = |t: f64| {
        fixed.iter().all(|r| {
            let end = r.tops.last().copied().unwrap_or(r.bottom);
            t < r.bottom - h_min + 1e-9 || t > end + h_min - 1e-9
        })
    };
    let mut all: Vec<FixedRun> = targets
        .iter()
        .filter(|&&t| clear(t))
        .map(|&t| FixedRun {
            bottom: t,
            tops: Vec::new(),
        })
        .chain(fixed.iter().cloned())
        .collect();
    all.sort_by(|a, b| a.bottom.total_cmp(&b.bottom));
    all
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_budget_round_trips_and_old_budgets_still_read() {
        let b = Budget::Time {
            seconds: 1234.5,
            model: crate::print_time::PrintModel::default(),
        };
        let text = serde_json::to_string(&b).unwrap();
        assert!(text.starts_with("{\"time\":{\"seconds\":1234.5,"), "{text}");
        assert_eq!(serde_json::from_str::<Budget>(&text).unwrap(), b);
        // The earlier forms read as before.
        assert_eq!(
            serde_json::from_str::<Budget>("{\"layers\":90}").unwrap(),
            Budget::Layers(90)
        );
        assert_eq!(
            serde_json::from_str::<Budget>("\"fewest_layers\"").unwrap(),
            Budget::FewestLayers
        );
    }

    #[test]
    fn a_time_budget_recipe_builds_within_its_limit() {
        let mesh = crate::shapes::fig6_tower(4.0, 1.5, 24);
        let model = crate::print_time::PrintModel::default();
        let profile = crate::print_time::TimeProfile::new(&mesh, model, 0.2);
        let base = Recipe {
            z_step: Some(0.02),
            edits: vec![Edit::Linear {
                from: 2.0,
                to: 3.0,
                h: 0.12,
            }],
            ..Recipe::adaptive(Metric::Volumetric { quality: 0.5 }, SliceParams::default())
        };
        let paper = build_stack_for_mesh(&mesh, &base).unwrap();
        let limit = profile.stack_time(&paper);
        let timed = build_stack_for_mesh(
            &mesh,
            &Recipe {
                budget: Some(Budget::Time {
                    seconds: limit,
                    model,
                }),
                ..base.clone()
            },
        )
        .unwrap();
        assert!(profile.stack_time(&timed) <= limit + 1e-6);
        // The edited layers are kept, the tops are on the Z step.
        for (b, t) in paper
            .layers()
            .filter(|&(b, t)| b < 3.0 && t > 2.0 && b > 0.0)
        {
            assert!(timed.tops.iter().any(|&x| (x - t).abs() < 1e-9), "{b}..{t}");
        }
        for t in &timed.tops[..timed.len() - 1] {
            let k = t / 0.02;
            assert!((k - k.round()).abs() < 1e-6, "{t}");
        }
        // The DP is exact over the additive time: at the paper stack's
        // additive time it has no more error. (Checked by the time with the
        // stack's own shells, its stacks may cost more than the paper's: the
        // limit holds, the error need not be smaller.)
        let es = crate::report::ErrorSurface::new(&mesh);
        let additive = crate::budget::time_budget_stack(
            &es,
            &base.params,
            profile.additive_time(&paper),
            &|b, t| profile.layer_time(b, t),
            crate::budget::Lattice::from_z_step(base.z_step),
            None,
            &crate::budget::fixed_runs(&paper, &[(2.0, 3.0)]),
        )
        .unwrap();
        assert!(profile.additive_time(&additive) <= profile.additive_time(&paper) + 1e-6);
        assert!(es.mean_error(&additive).unwrap() <= es.mean_error(&paper).unwrap() + 1e-12);
    }
}
