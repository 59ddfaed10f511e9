//! `varilayer plot MODEL -o profile.svg`: the layer-height plot of paper
//! Fig. 9 (right panel).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use varilayer::plot::{plot_svg, silhouette, PlotInput};
use varilayer::recipe::build;
use varilayer::{build_stack_for_mesh, Surface};

use super::stack_args::{load_model, stored, warn_about, StackArgs};

/// Arguments of `plot`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The model: STL (binary or ASCII), OBJ, or a 3MF project with one object (its stored recipe and printer settings apply).
    pub model: PathBuf,
    /// Where to write the SVG.
    #[arg(long, short = 'o')]
    pub output: PathBuf,
    #[command(flatten)]
    pub stack: StackArgs,
    /// Heights at which the silhouette is sampled.
    #[arg(long, default_value_t = 400)]
    pub silhouette_samples: usize,
}

/// Runs `plot`.
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let model = load_model(&a.model)?;
    let mesh = &model.mesh;
    let recipe = a.stack.recipe(mesh, stored(&model))?;
    let params = recipe.params;
    let surface = Surface::new(mesh);
    let context = || format!("{}: computing the stack", a.model.display());
    let mut b = build(&surface, &recipe).with_context(context)?;
    // A budget stack is chosen on the lattice, not read from the curve: plot
    // its layers, and the curve through them.
    if recipe.budget.is_some() {
        b.stack = build_stack_for_mesh(mesh, &recipe).with_context(context)?;
        b.curve = varilayer::curve::HeightCurve::from_stack(&b.stack).with_context(context)?;
    }
    warn_about(
        &a.model.display().to_string(),
        &surface,
        &b.stack,
        &recipe,
        b.within_bound,
    );
    let sil = silhouette(mesh, a.silhouette_samples);
    let name = a
        .model
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let svg = plot_svg(&PlotInput {
        stack: &b.stack,
        curve: Some(&b.curve),
        edits: &recipe.edits,
        silhouette: Some(&sil),
        limits: params.limits,
        title: title(&name, &recipe, b.stack.len()),
    });
    write_atomically(&a.output, svg.as_bytes())
        .with_context(|| format!("writing {}", a.output.display()))?;
    Ok(ExitCode::SUCCESS)
}

/// `name: N layers (Q 0.5, 0.1–0.3 mm, smooth 2 mm, keep bound, Z step 0.04 mm)`.
fn title(name: &str, r: &varilayer::Recipe, layers: usize) -> String {
    use varilayer::numbers::trimmed;
    let mut parts = vec![match (r.uniform, &r.metric) {
        (Some(h), _) => format!("uniform {} mm", trimmed(h, 4)),
        (None, Some(varilayer::Metric::Volumetric { quality })) => {
            format!("Q {}", trimmed(*quality, 3))
        }
        (None, Some(varilayer::Metric::Cusp { c_max })) => {
            format!("cusp {} mm", trimmed(*c_max, 4))
        }
        (None, Some(varilayer::Metric::Roughness { ra_um })) => {
            format!("Ra {} µm", trimmed(*ra_um, 2))
        }
        (None, None) => String::new(),
    }];
    let l = r.params.limits;
    parts.push(format!("{}–{} mm", trimmed(l.min, 4), trimmed(l.max, 4)));
    if r.smoothing > 0.0 {
        parts.push(format!("smooth {} mm", trimmed(r.smoothing, 3)));
    }
    if r.keep_bound {
        parts.push("keep bound".into());
    }
    if let Some(s) = r.z_step {
        parts.push(format!("Z step {} mm", trimmed(s, 6)));
    }
    format!("{name}: {layers} layers ({})", parts.join(", "))
}

/// Writes a temporary file next to `path`, then renames it over `path`, so a
/// failed write never leaves a damaged file.
fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let file = path.file_name().unwrap_or_default().to_string_lossy();
    let tmp = dir.join(format!(".{file}.varilayer-{}.tmp", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}
