//! `varilayer layers MODEL`: print the layer stack.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::ValueEnum;
use varilayer::numbers::fixed;

use super::output::Output;
use super::stack_args::{load_model, stored, warn_about, StackArgs, Stored};

/// Output format of `layers`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// Aligned columns.
    Table,
    /// `top,height` per line.
    Csv,
    /// One JSON object.
    Json,
}

/// Arguments of `layers`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The model: STL (binary or ASCII), OBJ, or a 3MF project with one object (its stored recipe and printer settings apply).
    pub model: PathBuf,
    #[command(flatten)]
    pub stack: StackArgs,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
    /// Write the layers to this file instead of stdout.
    #[arg(short, long, value_name = "FILE")]
    pub output: Option<PathBuf>,
}

/// Runs `layers`.
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    // A mesh file without a budget needs only its surface (a budget needs
    // the triangles, a 3MF its stored recipe): read the file straight into it.
    let surface_only = !a.stack.budget.is_set() && !varilayer::threemf::is_zip_file(&a.model);
    let (model, surface) = if surface_only {
        let s = varilayer::read_surface(&a.model).context("reading the model")?;
        (None, s)
    } else {
        let m = load_model(&a.model)?;
        let s = varilayer::Surface::new(&m.mesh);
        (Some(m), s)
    };
    let no_mesh = varilayer::Mesh::default();
    let (mesh, st) = match &model {
        Some(m) => (&m.mesh, stored(m)),
        None => (&no_mesh, Stored::default()),
    };
    let recipe = a.stack.recipe(mesh, st)?;
    // One surface serves the stack (a budget's too) and the bound check.
    let built = varilayer::recipe::build_on(mesh, surface, &recipe)
        .with_context(|| format!("{}: computing the stack", a.model.display()))?;
    warn_about(
        &a.model.display().to_string(),
        &built.surface,
        &built.stack,
        &recipe,
        built.within_bound,
    );
    let stack = built.stack;
    let heights = stack.heights();
    let (lo, hi) = stack.min_max_height();
    let mut out = Output::new(a.output.as_deref());
    match a.format {
        Format::Table => {
            writeln!(out, "{:>6} {:>10} {:>8}", "layer", "top_mm", "height")?;
            for (i, (t, h)) in stack.tops.iter().zip(&heights).enumerate() {
                writeln!(out, "{:>6} {:>10} {:>8}", i + 1, fixed(*t, 4), fixed(*h, 4))?;
            }
            writeln!(
                out,
                "{} layers, object height {} mm, layer height {}..{} mm (first layer {})",
                stack.len(),
                fixed(stack.top(), 4),
                fixed(lo, 4),
                fixed(hi, 4),
                fixed(heights[0], 4)
            )?;
        }
        Format::Csv => {
            writeln!(out, "top_mm,height_mm")?;
            for (t, h) in stack.tops.iter().zip(&heights) {
                writeln!(out, "{},{}", fixed(*t, 6), fixed(*h, 6))?;
            }
        }
        Format::Json => {
            let round = |x: f64| (x * 1e6).round() / 1e6;
            let v = serde_json::json!({
                "layers": stack.tops.iter().zip(&heights)
                    .map(|(t, h)| serde_json::json!({"top": round(*t), "height": round(*h)}))
                    .collect::<Vec<_>>(),
                "count": stack.len(),
                "object_height": round(stack.top()),
                "min_height": round(lo),
                "max_height": round(hi),
            });
            writeln!(out, "{v}")?;
        }
    }
    out.finish()?;
    Ok(ExitCode::SUCCESS)
}
