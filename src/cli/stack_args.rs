//! Options that choose a layer stack, shared by every subcommand that makes one.

use std::path::Path;

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use varilayer::{
    build_stack, read_edits_file, Edit, HeightLimits, LayerStack, Mesh, Metric, Recipe,
    SliceParams, Surface,
};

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

/// Stack options.
#[derive(Clone, Debug, Args)]
pub struct StackArgs {
    /// Error metric.
    #[arg(long, value_enum, default_value_t = MetricName::Volumetric)]
    pub metric: MetricName,
    /// Quality Q for the volumetric metric: 0 = finest (all layers --min-height), 1 = coarsest (all --max-height). Slic3r 1.3's "quality 75 %" is Q = 0.25.
    #[arg(long, short = 'q', default_value_t = 0.5)]
    pub quality: f64,
    /// Largest cusp height C_max in mm (implies --metric cusp).
    #[arg(long)]
    pub cusp: Option<f64>,
    /// Largest roughness Ra in µm (implies --metric roughness).
    #[arg(long)]
    pub roughness: Option<f64>,
    /// Thinnest layer the printer can print, mm.
    #[arg(long)]
    pub min_height: Option<f64>,
    /// Thickest layer the printer can print, mm.
    #[arg(long)]
    pub max_height: Option<f64>,
    /// Height of the first layer, mm (exempt from the metric).
    #[arg(long)]
    pub first_layer: Option<f64>,
    /// Uniform layers of this height instead of adaptive ones, mm.
    #[arg(long)]
    pub uniform: Option<f64>,
    /// Edit the height curve (repeatable, applied in order): `quadratic:z=Z,r=R,h=H` (left-drag: pull heights within R of Z toward H with a quadratic falloff) or `linear:from=A,to=B,h=H` (right-drag: heights in [A, B) set to H); all in mm.
    #[arg(long = "edit", value_name = "EDIT", value_parser = parse_edit_arg)]
    pub edits: Vec<Edit>,
    /// JSON file of edits, applied before the --edit ones: `[{"kind":"quadratic","z":12.5,"r":3,"h":0.1}, {"kind":"linear","from":20,"to":25,"h":0.28}]`.
    #[arg(long = "edits", value_name = "FILE")]
    pub edits_file: Option<std::path::PathBuf>,
    /// Smooth the height curve: strength = cutoff wavelength in mm (ripples that long are halved, shorter ones flattened); 0 keeps the stack as is.
    #[arg(long = "smooth", value_name = "S", default_value_t = 0.0)]
    pub smooth: f64,
    /// With --smooth or --edit: lower layers where the smoothed curve would exceed the metric's bound (layers inside an edit's range keep the user's value).
    #[arg(long)]
    pub keep_bound: bool,
    /// Printer Z step in mm: every layer top becomes a multiple of it (section VI-B).
    #[arg(long, value_name = "S", conflicts_with = "z_steps_per_mm")]
    pub z_step: Option<f64>,
    /// Printer Z steps per mm (the Z step is 1/N mm).
    #[arg(long, value_name = "N")]
    pub z_steps_per_mm: Option<f64>,
}

fn parse_edit_arg(s: &str) -> Result<Edit, String> {
    varilayer::parse_edit(s).map_err(|e| e.to_string())
}

/// Defaults when neither the command line nor a project sets a value.
pub const DEFAULT_MIN: f64 = 0.1;
/// Default thickest layer (0.75 × a 0.4 mm nozzle, as PrusaSlicer derives it).
pub const DEFAULT_MAX: f64 = 0.3;
/// Default first layer.
pub const DEFAULT_FIRST: f64 = 0.2;

impl StackArgs {
    /// The metric the options select, validated.
    pub fn metric(&self) -> anyhow::Result<Metric> {
        let m = match (self.cusp, self.roughness, self.metric) {
            (Some(_), Some(_), _) => bail!("give either --cusp or --roughness, not both"),
            (Some(c), None, _) => Metric::Cusp { c_max: c },
            (None, Some(r), _) => Metric::Roughness { ra_um: r },
            (None, None, MetricName::Volumetric) => Metric::Volumetric {
                quality: self.quality,
            },
            (None, None, MetricName::Cusp) => bail!("--metric cusp needs --cusp C (mm)"),
            (None, None, MetricName::Roughness) => {
                bail!("--metric roughness needs --roughness RA (µm)")
            }
        };
        m.validate().map_err(anyhow::Error::msg)?;
        Ok(m)
    }

    /// The printer parameters, from the options or the given fallbacks.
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

    /// The recipe the options describe, for the given printer parameters
    /// (reads the edits file).
    pub fn recipe(&self, params: &SliceParams) -> anyhow::Result<Recipe> {
        let mut edits = match &self.edits_file {
            Some(p) => read_edits_file(p)?,
            None => Vec::new(),
        };
        edits.extend_from_slice(&self.edits);
        if !(self.smooth >= 0.0 && self.smooth.is_finite()) {
            bail!("--smooth {} must be a number of mm ≥ 0", self.smooth);
        }
        let z_step = match (self.z_step, self.z_steps_per_mm) {
            (Some(s), _) if !(s > 0.0 && s.is_finite()) => {
                bail!("--z-step {s} must be a positive number of mm")
            }
            (_, Some(n)) if !(n > 0.0 && n.is_finite()) => {
                bail!("--z-steps-per-mm {n} must be a positive number")
            }
            (Some(s), _) => Some(s),
            (None, Some(n)) => Some(1.0 / n),
            (None, None) => None,
        };
        if self.keep_bound && self.uniform.is_some() {
            bail!("--keep-bound needs the adaptive metric's bound; drop it or --uniform");
        }
        Ok(Recipe {
            metric: match self.uniform {
                Some(_) => None,
                None => Some(self.metric()?),
            },
            uniform: self.uniform,
            params: *params,
            smoothing: self.smooth,
            keep_bound: self.keep_bound,
            z_step,
            edits,
        })
    }

    /// Computes the stack for a mesh (adaptive or uniform, then the curve,
    /// smoothing, edits and gradation the options ask for).
    pub fn stack(&self, mesh: &Mesh, params: &SliceParams) -> anyhow::Result<LayerStack> {
        let surface = Surface::new(mesh);
        Ok(build_stack(&surface, &self.recipe(params)?)?)
    }
}

/// Reads a model file (STL or OBJ).
pub fn load_mesh(path: &Path) -> anyhow::Result<Mesh> {
    varilayer::read_mesh(path).context("reading the model")
}
