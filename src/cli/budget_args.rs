//! Budget-mode options: a clap `Args` group meant to be flattened
//! into the shared stack options.

use anyhow::{bail, Context};
use clap::Args;
use varilayer::budget::budget_layer_count;
use varilayer::stack::uniform_stack;
use varilayer::SliceParams;

/// Budget mode: the least mean volumetric error for a layer count, or the
/// fewest layers that keep the quality bound.
#[derive(Clone, Debug, Default, Args)]
pub struct BudgetArgs {
    /// Budget mode: the stack of exactly N layers (first layer included) with the least mean volumetric error; tops on the --z-step lattice, else 0.01 mm.
    #[arg(long, value_name = "N", conflicts_with_all = ["budget", "fewest_layers", "time", "time_budget"])]
    pub layers: Option<usize>,
    /// Budget mode with N = R × the layer count of a uniform stack at --layer-height (0.8 = 20 % fewer layers).
    #[arg(
        long,
        value_name = "R",
        requires = "layer_height",
        conflicts_with_all = ["fewest_layers", "time", "time_budget"]
    )]
    pub budget: Option<f64>,
    /// The uniform layer height that --budget or --time-budget is measured against, mm.
    #[arg(long, value_name = "MM")]
    pub layer_height: Option<f64>,
    /// The fewest layers on the lattice that keep the quality bound everywhere (least error among those).
    #[arg(long)]
    pub fewest_layers: bool,
    /// Time-budget mode: the least mean volumetric error whose estimated print time (docs/print-time.md; settings from --print-settings) is at most MINUTES.
    #[arg(long, value_name = "MINUTES", conflicts_with_all = ["fewest_layers", "time_budget"])]
    pub time: Option<f64>,
    /// Time-budget mode with the limit R × the estimated time of a uniform stack at --layer-height (0.8 = 20 % faster).
    #[arg(
        long,
        value_name = "R",
        requires = "layer_height",
        conflicts_with = "fewest_layers"
    )]
    pub time_budget: Option<f64>,
}

impl BudgetArgs {
    /// True when a budget option selects the stack.
    pub fn is_set(&self) -> bool {
        self.layers.is_some()
            || self.budget.is_some()
            || self.fewest_layers
            || self.time.is_some()
            || self.time_budget.is_some()
    }

    /// The time limit of time-budget mode, s: `--time MINUTES`, or
    /// `--time-budget R` × the estimated time of the uniform stack at
    /// `--layer-height` (`uniform_time` gives a uniform stack's time).
    pub fn time_limit(
        &self,
        height: f64,
        params: &SliceParams,
        uniform_time: impl Fn(&varilayer::LayerStack) -> f64,
    ) -> anyhow::Result<Option<f64>> {
        if let Some(m) = self.time {
            if !(m > 0.0 && m.is_finite()) {
                bail!("--time {m} must be a positive number of minutes");
            }
            return Ok(Some(60.0 * m));
        }
        let Some(r) = self.time_budget else {
            return Ok(None);
        };
        if !(r > 0.0 && r.is_finite()) {
            bail!("--time-budget {r} must be a positive ratio, e.g. 0.8 for 20 % less time than uniform");
        }
        let lh = self
            .layer_height
            .context("--time-budget needs --layer-height MM")?;
        if !(lh > 0.0 && lh.is_finite()) {
            bail!("--layer-height {lh} must be a positive number of mm");
        }
        Ok(Some(r * uniform_time(&uniform_stack(height, lh, params))))
    }

    /// The requested layer count: `--layers N`, or `--budget R` against the
    /// uniform stack at `--layer-height` for an object of `height`.
    pub fn layer_count(&self, height: f64, params: &SliceParams) -> anyhow::Result<Option<usize>> {
        if let Some(n) = self.layers {
            if n == 0 {
                bail!("--layers 0: a stack needs at least one layer");
            }
            return Ok(Some(n));
        }
        let Some(r) = self.budget else {
            if self.layer_height.is_some() && self.time_budget.is_none() {
                bail!("--layer-height is the reference of --budget R or --time-budget R; give one of them or drop it");
            }
            return Ok(None);
        };
        if !(r > 0.0 && r.is_finite()) {
            bail!("--budget {r} must be a positive ratio, e.g. 0.8 for 20 % fewer layers than uniform");
        }
        let lh = self
            .layer_height
            .context("--budget needs --layer-height MM")?;
        if !(lh > 0.0 && lh.is_finite()) {
            bail!("--layer-height {lh} must be a positive number of mm");
        }
        let uniform = uniform_stack(height, lh, params).len();
        Ok(Some(budget_layer_count(r, uniform)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use varilayer::recipe::Budget;
    use varilayer::report::ErrorSurface;
    use varilayer::stack::violations;
    use varilayer::{build_stack_for_mesh, shapes, Metric, Recipe, Surface};

    fn recipe(budget: Budget, keep_bound: bool) -> Recipe {
        Recipe {
            keep_bound,
            z_step: Some(0.05),
            budget: Some(budget),
            ..Recipe::adaptive(Metric::Volumetric { quality: 0.5 }, SliceParams::default())
        }
    }

    #[test]
    fn keep_bound_and_z_step_reach_the_solver() {
        let mesh = shapes::fig6_tower(4.0, 1.5, 24);
        let few = build_stack_for_mesh(&mesh, &recipe(Budget::FewestLayers, false)).unwrap();
        let n = few.len() + 3;
        let s = build_stack_for_mesh(&mesh, &recipe(Budget::Layers(n), true)).unwrap();
        assert_eq!(s.len(), n);
        let surface = Surface::new(&mesh);
        let limits = SliceParams::default().limits;
        let metric = Metric::Volumetric { quality: 0.5 };
        assert_eq!(violations(&surface, &s, &metric, &limits).pairs, 0);
        for t in &s.tops[..s.len() - 1] {
            let k = t / 0.05;
            assert!(
                (k - k.round()).abs() < 1e-6,
                "top {t} is off the 0.05 mm step"
            );
        }
        // Without the bound the same count spends layers differently and may break it.
        let free = build_stack_for_mesh(&mesh, &recipe(Budget::Layers(n), false)).unwrap();
        let es = ErrorSurface::new(&mesh);
        assert!(es.mean_error(&free).unwrap() <= es.mean_error(&s).unwrap() + 1e-12);
    }

    #[test]
    fn budget_ratio_needs_a_layer_height() {
        let params = SliceParams::default();
        let a = BudgetArgs {
            budget: Some(0.5),
            ..Default::default()
        };
        assert!(a.layer_count(10.0, &params).is_err());
        let a = BudgetArgs {
            budget: Some(0.5),
            layer_height: Some(0.2),
            ..Default::default()
        };
        // 1 + 49 layers of 0.2 mm above the 0.2 mm first layer.
        assert_eq!(a.layer_count(10.0, &params).unwrap(), Some(25));
        assert!(!BudgetArgs::default().is_set());
    }
}
