//! Options that choose a layer stack, shared by every subcommand that makes one.

use std::path::Path;

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use varilayer::curve::edit::read_edits_file;
use varilayer::curve::Edit;
use varilayer::numbers::fixed;
use varilayer::print_time::{read_print_settings, PrintModel, TimeProfile};
use varilayer::recipe::Budget;
use varilayer::stack::HeightLimits;
use varilayer::threemf::{ModelFile, Settings};
use varilayer::{build_stack_for_mesh, LayerStack, Mesh, Metric, Recipe, SliceParams};

use super::budget_args::BudgetArgs;

/// Which error metric limits the layer height.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum MetricName {
    /// The paper's volumetric error (eq. 3-8), set with --quality.
    Volumetric,
    /// Cusp height (eq. 1), set with --cusp.
    Cusp,
    /// Roughness Ra (eq. 2), set with --roughness.
    Roughness,
}

/// Stack options. On a 3MF project that carries varilayer's recipe for the
/// object, these start from that recipe: options given here override its
/// values, `--edit`s are appended to its edits, and `--reset` starts over.
#[derive(Clone, Debug, Args)]
pub struct StackArgs {
    /// Error metric [default: volumetric].
    #[arg(long, value_enum)]
    pub metric: Option<MetricName>,
    /// Quality Q for the volumetric metric: 0 = finest, 1 = coarsest (every layer at --max-height where the object's height allows). At Q = 0 every layer is --min-height and the bound holds on vertical walls only: a sloped facet asks for less than any printable layer, and a warning says so. Slic3r 1.3's "quality 75 %" is Q = 0.25. [default: 0.5]
    #[arg(long, short = 'Q')]
    pub quality: Option<f64>,
    /// Largest cusp height C_max in mm (implies --metric cusp).
    #[arg(long)]
    pub cusp: Option<f64>,
    /// Largest roughness Ra in µm (implies --metric roughness).
    #[arg(long)]
    pub roughness: Option<f64>,
    /// Thinnest layer the printer can print, mm [default: the project's, else 0.1].
    #[arg(long)]
    pub min_height: Option<f64>,
    /// Thickest layer the printer can print, mm [default: the project's, else 0.3].
    #[arg(long)]
    pub max_height: Option<f64>,
    /// Height of the first layer, mm (exempt from the metric) [default: the project's, else 0.2].
    #[arg(long)]
    pub first_layer: Option<f64>,
    /// Uniform layers of this height instead of adaptive ones, mm.
    #[arg(long)]
    pub uniform: Option<f64>,
    #[command(flatten)]
    pub budget: BudgetArgs,
    /// Edit the height curve (repeatable, applied in order, after the project's stored edits): `quadratic:z=Z,r=R,h=H` (left-drag: pull heights within R of Z toward H with a quadratic falloff) or `linear:from=A,to=B,h=H` (right-drag: heights in [A, B) set to H) or `gaussian:z=Z,sigma=S,h=H` (a Gaussian pull toward H, cut at 3 S); all in mm.
    #[arg(long = "edit", value_name = "EDIT", value_parser = parse_edit_arg)]
    pub edits: Vec<Edit>,
    /// JSON file of edits, applied before the --edit ones: `[{"kind":"quadratic","z":12.5,"r":3,"h":0.1}, {"kind":"linear","from":20,"to":25,"h":0.28}]`.
    #[arg(long = "edits", value_name = "FILE")]
    pub edits_file: Option<std::path::PathBuf>,
    /// Smooth the height curve: strength = cutoff wavelength in mm (ripples that long are halved, shorter ones flattened); 0 keeps the stack as is [default: 0].
    #[arg(long = "smooth", value_name = "S")]
    pub smooth: Option<f64>,
    /// With --smooth or --edit: lower layers where the smoothed curve would exceed the metric's bound (layers inside an edit's range keep the user's value).
    #[arg(long)]
    pub keep_bound: bool,
    /// Printer Z step in mm: every layer top becomes a multiple of it (section VI-B).
    #[arg(long, value_name = "S", conflicts_with = "z_steps_per_mm")]
    pub z_step: Option<f64>,
    /// Printer Z steps per mm (the Z step is 1/N mm).
    #[arg(long, value_name = "N")]
    pub z_steps_per_mm: Option<f64>,
    /// Let flat faces fall inside layers: by default every horizontal face inside the object (a ledge, a floor, an overhang's underside) gets a layer top at its height, rounded to --z-step when one is given.
    #[arg(long)]
    pub no_match_flats: bool,
    /// Ignore the recipe stored in the project (its edits, options and budget) and start from these options alone.
    #[arg(long)]
    pub reset: bool,
    /// Print settings for the time estimate: a slicer's exported config (PrusaSlicer/SuperSlicer .ini, Orca/Bambu .json) [default: the project's settings, else PrusaSlicer's defaults; docs/print-time.md].
    #[arg(long, value_name = "FILE")]
    pub print_settings: Option<std::path::PathBuf>,
}

fn parse_edit_arg(s: &str) -> Result<Edit, String> {
    varilayer::curve::parse_edit(s).map_err(|e| e.to_string())
}

/// Defaults when neither the command line nor a project sets a value.
pub const DEFAULT_MIN: f64 = 0.1;
/// Default thickest layer (0.75 × a 0.4 mm nozzle, as PrusaSlicer derives it).
pub const DEFAULT_MAX: f64 = 0.3;
/// Default first layer.
pub const DEFAULT_FIRST: f64 = 0.2;
/// Default quality Q of the volumetric metric.
pub const DEFAULT_QUALITY: f64 = 0.5;

/// What a model brings besides its mesh: the recipe varilayer stored for it
/// and the printer settings of its project.
#[derive(Clone, Copy, Debug, Default)]
pub struct Stored<'a> {
    /// The object's recipe from `Metadata/varilayer.json`.
    pub recipe: Option<&'a Recipe>,
    /// The project's printer limits and first layer.
    pub printer: Option<SliceParams>,
    /// The project's printer Z step (SuperSlicer's `z_step`).
    pub z_step: Option<f64>,
}

impl StackArgs {
    /// The metric the options name, if they name one; a volumetric metric
    /// named without `--quality` keeps the stored quality.
    fn given_metric(&self, stored: Option<&Metric>) -> anyhow::Result<Option<Metric>> {
        let m = match (self.cusp, self.roughness, self.metric) {
            (Some(_), Some(_), _) => bail!("give either --cusp or --roughness, not both"),
            (Some(c), None, _) => Metric::Cusp { c_max: c },
            (None, Some(r), _) => Metric::Roughness { ra_um: r },
            (None, None, Some(MetricName::Cusp)) => bail!("--metric cusp needs --cusp C (mm)"),
            (None, None, Some(MetricName::Roughness)) => {
                bail!("--metric roughness needs --roughness RA (µm)")
            }
            (None, None, Some(MetricName::Volumetric)) | (None, None, None) => {
                let stored_q = match stored {
                    Some(Metric::Volumetric { quality }) => Some(*quality),
                    _ => None,
                };
                match (self.quality, self.metric, stored_q) {
                    (Some(q), _, _) => Metric::Volumetric { quality: q },
                    (None, Some(_), q) => Metric::Volumetric {
                        quality: q.unwrap_or(DEFAULT_QUALITY),
                    },
                    (None, None, _) => return Ok(None),
                }
            }
        };
        m.validate().map_err(anyhow::Error::msg)?;
        Ok(Some(m))
    }

    /// The metric the options select (the default volumetric Q when they
    /// name none), validated.
    pub fn metric(&self) -> anyhow::Result<Metric> {
        Ok(self.given_metric(None)?.unwrap_or(Metric::Volumetric {
            quality: DEFAULT_QUALITY,
        }))
    }

    /// The metric a report checks the bound against: the recipe's, else the
    /// one the options select.
    pub fn bound_metric(&self, recipe: &Recipe) -> anyhow::Result<Metric> {
        match recipe.metric {
            Some(m) => Ok(m),
            None => self.metric(),
        }
    }

    /// The printer parameters: the options over `fallback` (else the defaults).
    pub fn params(&self, fallback: Option<SliceParams>) -> anyhow::Result<SliceParams> {
        let fb = fallback.unwrap_or(SliceParams {
            limits: HeightLimits {
                min: DEFAULT_MIN,
                max: DEFAULT_MAX,
            },
            first_layer: DEFAULT_FIRST,
        });
        let limits = HeightLimits::new(
            self.min_height.unwrap_or(fb.limits.min),
            self.max_height.unwrap_or(fb.limits.max),
        )
        .map_err(anyhow::Error::msg)?;
        let first_layer = self.first_layer.unwrap_or(fb.first_layer);
        if !(first_layer > 0.0 && first_layer.is_finite()) {
            bail!("--first-layer {first_layer} must be a positive number of mm");
        }
        if let Some(u) = self.uniform {
            if !(u > 0.0 && u.is_finite()) {
                bail!("--uniform {u} must be a positive number of mm");
            }
        }
        Ok(SliceParams {
            limits,
            first_layer,
        })
    }

    /// The Z step the options give, if any.
    pub fn given_z_step(&self) -> anyhow::Result<Option<f64>> {
        Ok(match (self.z_step, self.z_steps_per_mm) {
            (Some(s), _) if !(s > 0.0 && s.is_finite()) => {
                bail!("--z-step {s} must be a positive number of mm")
            }
            (_, Some(n)) if !(n > 0.0 && n.is_finite()) => {
                bail!("--z-steps-per-mm {n} must be a positive number")
            }
            (Some(s), _) => Some(s),
            (None, Some(n)) => Some(1.0 / n),
            (None, None) => None,
        })
    }

    /// The recipe for a mesh: the stored recipe (unless `--reset`) with the
    /// options over it, or the options alone. Stored edits come first, then
    /// the edits file, then the `--edit`s; printer limits come from the
    /// options, else the stored recipe, else the project, else the defaults.
    pub fn recipe(&self, mesh: &Mesh, stored: Stored<'_>) -> anyhow::Result<Recipe> {
        self.recipe_with_print(mesh, stored, None)
    }

    /// The print-time model: `--print-settings`, else the project's
    /// settings, else the defaults.
    pub fn print_model(&self, project: Option<&Settings>) -> anyhow::Result<PrintModel> {
        if let Some(p) = &self.print_settings {
            return Ok(PrintModel::from_settings(&read_print_settings(p)?));
        }
        Ok(project.map_or_else(PrintModel::default, PrintModel::from_settings))
    }

    /// [`StackArgs::recipe`] with the project's print settings for a time budget.
    pub fn recipe_with_print(
        &self,
        mesh: &Mesh,
        stored: Stored<'_>,
        project: Option<&Settings>,
    ) -> anyhow::Result<Recipe> {
        let old = if self.reset { None } else { stored.recipe };
        let params = self.params(old.map(|r| r.params).or(stored.printer))?;
        let given = self.given_metric(old.and_then(|r| r.metric.as_ref()))?;
        let (metric, uniform) = match (self.uniform, given, old) {
            (Some(u), _, _) => (None, Some(u)),
            (None, Some(m), _) => (Some(m), None),
            (None, None, Some(r)) => (r.metric, r.uniform),
            (None, None, None) => (Some(self.metric()?), None),
        };
        let mut edits = old.map(|r| r.edits.clone()).unwrap_or_default();
        if let Some(p) = &self.edits_file {
            edits.extend(read_edits_file(p)?);
        }
        edits.extend_from_slice(&self.edits);
        let smoothing = self.smooth.or(old.map(|r| r.smoothing)).unwrap_or(0.0);
        if !(smoothing >= 0.0 && smoothing.is_finite()) {
            bail!("--smooth {smoothing} must be a number of mm ≥ 0");
        }
        if self.keep_bound && uniform.is_some() {
            bail!("--keep-bound needs the adaptive metric's bound; drop it or --uniform");
        }
        let keep_bound = self.keep_bound || (metric.is_some() && old.is_some_and(|r| r.keep_bound));
        let z_step = self
            .given_z_step()?
            .or(old.and_then(|r| r.z_step))
            .or(stored.z_step);
        let budget = if self.budget.is_set() {
            if uniform.is_some() {
                bail!("--uniform and the budget options (--layers, --budget, --fewest-layers, --time, --time-budget) choose different stacks; give one");
            }
            self.budget_choice(mesh, &params, project)?
        } else if metric.is_some() {
            old.and_then(|r| r.budget)
        } else {
            None
        };
        Ok(Recipe {
            metric,
            uniform,
            params,
            smoothing,
            keep_bound,
            z_step,
            edits,
            budget,
            match_flats: !self.no_match_flats && old.is_none_or(|r| r.match_flats),
        })
    }

    /// The budget-mode choice, with `--budget R` resolved against the uniform
    /// stack of this mesh.
    fn budget_choice(
        &self,
        mesh: &Mesh,
        params: &SliceParams,
        project: Option<&Settings>,
    ) -> anyhow::Result<Option<Budget>> {
        if self.budget.fewest_layers {
            return Ok(Some(Budget::FewestLayers));
        }
        if self.budget.time.is_some() || self.budget.time_budget.is_some() {
            let model = self.print_model(project)?;
            let profile = TimeProfile::new(mesh, model, params.first_layer);
            let seconds = self
                .budget
                .time_limit(mesh.height(), params, |s| profile.stack_time(s))?
                .expect("a time option is set");
            return Ok(Some(Budget::Time { seconds, model }));
        }
        Ok(self
            .budget
            .layer_count(mesh.height(), params)?
            .map(Budget::Layers))
    }
}

/// Computes a recipe's stack for a mesh (adaptive or uniform, then the curve,
/// smoothing, edits and gradation it asks for, or a budget stack).
pub fn stack(mesh: &Mesh, recipe: &Recipe) -> anyhow::Result<LayerStack> {
    Ok(build_stack_for_mesh(mesh, recipe)?)
}

/// [`stack`], with the surface it was built on and whether it is proved to
/// keep the bound.
pub fn built(mesh: &Mesh, recipe: &Recipe) -> anyhow::Result<varilayer::recipe::Built> {
    Ok(varilayer::recipe::build_for_mesh(mesh, recipe)?)
}

/// A model file for the commands that take one object: STL, OBJ, or a 3MF
/// project with one object, with that object's stored recipe and the
/// project's printer settings.
pub fn load_model(path: &Path) -> anyhow::Result<ModelFile> {
    varilayer::load_model_file(path).context("reading the model")
}

/// What [`Stored`] a loaded model file carries.
pub fn stored(m: &ModelFile) -> Stored<'_> {
    Stored {
        recipe: m.recipe.as_ref(),
        printer: m.settings.as_ref().and_then(|s| s.slice_params()),
        z_step: m.settings.as_ref().and_then(|s| s.z_step()),
    }
}

/// Prints a one-line warning for each thing a stack could not keep: layers
/// outside the printer's limits (only where the object's height leaves no
/// other way), and the metric's bound where the recipe is meant to keep it
/// (checked on `surface`, the mesh's, unless `within_bound`: the sweep
/// proved it while building).
pub fn warn_about(
    label: &str,
    surface: &varilayer::Surface,
    stack: &LayerStack,
    recipe: &Recipe,
    within_bound: bool,
) {
    let limits = recipe.params.limits;
    let b = varilayer::stack::limit_breaks(stack, &limits);
    if b.below + b.above > 0 {
        note!(
            "varilayer: warning: {label}: {} layer(s) outside {}..{} mm ({} thinner, {} thicker, by up to {} mm): no stack of printable layers ends at the object's height {} mm",
            b.below + b.above,
            fixed(limits.min, 4),
            fixed(limits.max, 4),
            b.below,
            b.above,
            fixed(b.worst, 6),
            fixed(stack.top(), 4)
        );
    }
    let Some(metric) = recipe.metric else {
        return;
    };
    let keeps = recipe.keep_bound
        || recipe.budget == Some(Budget::FewestLayers)
        || recipe.base_stack_only();
    // The check finds nothing in a stack the sweep proved (1.4 ms of
    // `layers` on 3DBenchy's 225k facets).
    if !keeps || within_bound {
        return;
    }
    let v = varilayer::stack::violations(surface, stack, &metric, &limits);
    if v.pairs > 0 {
        let why = match metric {
            Metric::Volumetric { quality: 0.0 } => {
                " (at Q 0 only vertical walls allow a --min-height layer; every sloped facet asks for less)"
            }
            _ => "",
        };
        note!(
            "varilayer: warning: {label}: {} facet-layer pairs exceed the metric's bound (worst {}×): no layer of at least {} mm meets it there{why}",
            v.pairs,
            fixed(v.worst_ratio, 4),
            fixed(limits.min, 4)
        );
    }
}
