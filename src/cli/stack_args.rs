//! Options that choose a layer stack, shared by every subcommand that makes one.

use std::path::Path;

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use varilayer::{
    adaptive_stack, uniform_stack, HeightLimits, LayerStack, Mesh, Metric, SliceParams, Surface,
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

    /// Computes the stack for a mesh.
    pub fn stack(&self, mesh: &Mesh, params: &SliceParams) -> anyhow::Result<LayerStack> {
        let surface = Surface::new(mesh);
        Ok(match self.uniform {
            Some(h) => uniform_stack(surface.height, h, params),
            None => adaptive_stack(&surface, &self.metric()?, params),
        })
    }
}

/// Reads a model file (STL or OBJ).
pub fn load_mesh(path: &Path) -> anyhow::Result<Mesh> {
    varilayer::read_mesh(path).context("reading the model")
}
