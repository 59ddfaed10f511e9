//! Budget-mode options (issue 7): a clap `Args` group meant to be flattened
//! into the shared stack options.

use anyhow::{bail, Context};
use clap::Args;
use varilayer::{
    budget_layer_count, budget_stack, fewest_layers_stack, uniform_stack, ErrorSurface, FixedRun,
    Lattice, LayerStack, Mesh, Metric, SliceParams,
};

/// Budget mode: the least mean volumetric error for a layer count, or the
/// fewest layers that keep the quality bound.
#[derive(Clone, Debug, Default, Args)]
pub struct BudgetArgs {
    /// Budget mode: the stack of exactly N layers (first layer included) with the least mean volumetric error; tops on the --z-step lattice, else 0.01 mm.
    #[arg(long, value_name = "N", conflicts_with_all = ["budget", "fewest_layers"])]
    pub layers: Option<usize>,
    /// Budget mode with N = R × the layer count of a uniform stack at --layer-height (0.8 = 20 % fewer layers).
    #[arg(
        long,
        value_name = "R",
        requires = "layer_height",
        conflicts_with = "fewest_layers"
    )]
    pub budget: Option<f64>,
    /// The uniform layer height that --budget is measured against, mm.
    #[arg(long, value_name = "MM", requires = "budget")]
    pub layer_height: Option<f64>,
    /// The fewest layers on the lattice that keep the quality bound everywhere (least error among those).
    #[arg(long)]
    pub fewest_layers: bool,
}

impl BudgetArgs {
    /// True when a budget option selects the stack.
    pub fn is_set(&self) -> bool {
        self.layers.is_some() || self.budget.is_some() || self.fewest_layers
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

    /// The budget stack, or `None` when no budget option is given. `keep_bound`
    /// restricts every layer to what `metric` allows; `z_step` is the lattice
    /// (default 0.01 mm); `fixed` are edited layers to keep.
    pub fn stack(
        &self,
        mesh: &Mesh,
        params: &SliceParams,
        metric: &Metric,
        keep_bound: bool,
        z_step: Option<f64>,
        fixed: &[FixedRun],
    ) -> anyhow::Result<Option<LayerStack>> {
        if !self.is_set() {
            return Ok(None);
        }
        let surface = ErrorSurface::new(mesh);
        let lattice = Lattice::from_z_step(z_step);
        let stack = if self.fewest_layers {
            fewest_layers_stack(&surface, params, metric, lattice, fixed)?
        } else {
            let n = self
                .layer_count(surface.height, params)?
                .expect("a budget option is set");
            let bound = keep_bound.then_some(*metric);
            budget_stack(&surface, params, n, lattice, bound, fixed)?
        };
        Ok(Some(stack))
    }
}
