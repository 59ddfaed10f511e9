//! `varilayer report INPUT…`: layer count, heights, bound violations and the
//! exact mean volumetric error of a stack, next to the uniform stack with the
//! same layer count.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::ValueEnum;
use serde_json::{json, Value};
use varilayer::numbers::fixed;
use varilayer::report::{ErrorSurface, StackFigures, StackReport};
use varilayer::{stack_report, LayerStack, Surface};

use super::batch::{Batch, BatchArgs, Sink};
use super::stack_args::{built, load_model, stored, warn_about, StackArgs};

/// Output format of `report`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// Aligned columns: the stack next to the uniform stack.
    Table,
    /// `figure,stack,uniform` per line: the table's rows.
    Csv,
    /// One JSON object.
    Json,
}

/// Arguments of `report`.
#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    /// The models: STL (binary or ASCII), OBJ, or 3MF projects with one object (its stored recipe and printer settings apply); folders are searched for .stl, .obj and .3mf.
    #[arg(required = true, value_name = "INPUT")]
    pub inputs: Vec<PathBuf>,
    /// The file this run works on (set per file from `inputs`).
    #[arg(skip)]
    pub input: PathBuf,
    #[command(flatten)]
    pub batch: BatchArgs,
    #[command(flatten)]
    pub stack: StackArgs,
    /// Report the layers of this G-code file (text or binary; one INPUT only) instead of a computed stack; its Z values must be in the model's frame (object on the bed, no raft, no z offset).
    #[arg(long, value_name = "FILE", conflicts_with = "from_profile")]
    pub gcode: Option<PathBuf>,
    /// Report the layers the slicer makes from the layer-height profile stored in the 3MF INPUT.
    #[arg(long)]
    pub from_profile: bool,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
    /// Write the report to this file (one INPUT only) instead of stdout.
    #[arg(short, long, value_name = "FILE")]
    pub output: Option<PathBuf>,
}

/// Runs `report` on every input.
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    if a.inputs.len() > 1 && a.gcode.is_some() {
        anyhow::bail!(
            "--gcode names the layers of one model, but {} inputs were given",
            a.inputs.len()
        );
    }
    if a.inputs.len() > 1 && a.output.is_some() {
        anyhow::bail!(
            "-o names one output file, but {} inputs were given; drop -o to print every report",
            a.inputs.len()
        );
    }
    let batch = Batch {
        inputs: &a.inputs,
        args: &a.batch,
        extensions: &["stl", "obj", "3mf"],
        json: a.format == Format::Json,
        csv: None,
        own_json: true,
        output: a.output.as_deref(),
    };
    batch.run(|path, _, sink| {
        let mut one = a.clone();
        one.input = path.to_path_buf();
        run_one(one, sink).map(|_| ())
    })
}

/// Runs `report` on one file.
fn run_one(a: Args, sink: &mut Sink) -> anyhow::Result<ExitCode> {
    let model = load_model(&a.input)?;
    let mesh = &model.mesh;
    let recipe = a
        .stack
        .recipe_with_print(mesh, stored(&model), model.settings.as_ref())?;
    let params = recipe.params;
    let metric = a.stack.bound_metric(&recipe)?;
    // A stack varilayer builds brings the surface it was built on, which
    // the bound warning and the report share.
    let (stack, surface) = if let Some(g) = &a.gcode {
        (gcode_stack(g)?, Surface::new(mesh))
    } else if a.from_profile {
        (profile_stack(&a.input, &params)?, Surface::new(mesh))
    } else {
        let b = built(mesh, &recipe)
            .with_context(|| format!("{}: computing the stack", a.input.display()))?;
        warn_about(
            &a.input.display().to_string(),
            &b.surface,
            &b.stack,
            &recipe,
            b.within_bound,
        );
        (b.stack, b.surface)
    };
    let errors = ErrorSurface::new(mesh);
    let report = stack_report(&errors, &surface, &stack, &metric, &params)?;
    let flats = varilayer::flats::flat_figures(
        &varilayer::flats::find_flats(&surface),
        &stack,
        recipe.z_step,
    );
    let times = time_figures(&a, &model, &recipe, &errors, &stack, &report)?;
    match a.format {
        Format::Table => {
            let mut out = std::io::BufWriter::new(sink.stdout());
            write_table(&mut out, &report)?;
            writeln!(out, "{}", flats_line(&flats, recipe.z_step))?;
            write_time(&mut out, &times)?;
            out.flush()?;
        }
        Format::Csv => {
            let mut out = std::io::BufWriter::new(sink.stdout());
            writeln!(out, "figure,stack,uniform")?;
            for (name, cell) in rows() {
                writeln!(
                    out,
                    "{name},{},{}",
                    cell(&report.stack),
                    cell(&report.uniform)
                )?;
            }
            writeln!(
                out,
                "print time (min),{},{}",
                fixed(times.stack / 60.0, 1),
                fixed(times.uniform / 60.0, 1)
            )?;
            out.flush()?;
        }
        Format::Json => {
            let mut v = to_json(&report);
            v["time"] = time_json(&times);
            v["flats"] = json!({
                "found": flats.flats,
                "matched": flats.matched,
                "worst_distance": round(flats.worst_distance),
                "z_step": recipe.z_step.map(round),
            });
            sink.json(v)?;
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The layers of a G-code file, from the Z of its moves.
fn gcode_stack(path: &std::path::Path) -> anyhow::Result<LayerStack> {
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let text = if varilayer::bgcode::is_bgcode(&bytes) {
        varilayer::bgcode::read_bgcode(&bytes)
            .with_context(|| format!("{}: binary G-code", path.display()))?
            .gcode_text()
    } else {
        bytes
    };
    let layers =
        varilayer::gcode::gcode_layers(&text).with_context(|| format!("{}", path.display()))?;
    let mut tops: Vec<f64> = layers.iter().map(|l| l.top).filter(|t| *t > 0.0).collect();
    tops.dedup_by(|b, a| *b <= *a);
    if tops.is_empty() {
        anyhow::bail!("{}: no layers found", path.display());
    }
    Ok(LayerStack::from_tops(tops))
}

/// The layers the slicer makes from the profile stored in a 3MF (first object).
fn profile_stack(
    path: &std::path::Path,
    params: &varilayer::SliceParams,
) -> anyhow::Result<LayerStack> {
    let project = varilayer::read_project(path).with_context(|| format!("{}", path.display()))?;
    let obj = project
        .objects
        .first()
        .with_context(|| format!("{}: the project has no object", path.display()))?;
    let profile = obj.profile.as_ref().with_context(|| {
        format!(
            "{}: object {} has no layer-height profile; write one with `varilayer apply`",
            path.display(),
            obj.index
        )
    })?;
    let model = varilayer::threemf::SlicerModel {
        first_layer: Some(params.first_layer),
        min_layer_height: params.limits.min,
        object_height: obj.height,
    };
    Ok(LayerStack::from_tops(varilayer::threemf::slicer_layers(
        profile, &model,
    )))
}

/// A table row: its label and how to print one stack's cell.
type Row = (&'static str, fn(&StackFigures) -> String);

/// The rows the table and the CSV share.
fn rows() -> [Row; 8] {
    [
        ("layers", |f| f.layers.to_string()),
        ("min height (mm)", |f| fixed(f.min_height, 4)),
        ("max height (mm)", |f| fixed(f.max_height, 4)),
        ("mean height (mm)", |f| fixed(f.mean_height, 4)),
        ("height covered (mm)", |f| fixed(f.height_covered, 4)),
        ("mean error (mm)", |f| fixed(f.mean_error, 5)),
        ("violations", |f| f.violations.pairs.to_string()),
        ("worst ratio", |f| fixed(f.violations.worst_ratio, 3)),
    ]
}

fn write_table(out: &mut impl Write, r: &StackReport) -> std::io::Result<()> {
    writeln!(out, "{:<22} {:>12} {:>12}", "", "stack", "uniform")?;
    for (name, cell) in rows() {
        writeln!(
            out,
            "{:<22} {:>12} {:>12}",
            name,
            cell(&r.stack),
            cell(&r.uniform)
        )?;
    }
    writeln!(
        out,
        "mean error {} % against uniform at the same layer count; object height {} mm, surface {} mm²; violations against {}",
        signed_percent(r.relative_difference),
        fixed(r.object_height, 4),
        fixed(r.surface_area, 2),
        metric_name(&r.metric)
    )
}

/// `flat faces: 3 inside the object, 3 on a layer top, worst distance 0.0000 mm`.
fn flats_line(f: &varilayer::flats::FlatFigures, z_step: Option<f64>) -> String {
    let at = match z_step {
        Some(s) => format!(
            " (at the nearest {} mm Z step the printer can reach)",
            varilayer::numbers::trimmed(s, 6)
        ),
        None => String::new(),
    };
    format!(
        "flat faces: {} inside the object, {} on a layer top{at}, worst distance from a flat to a top {} mm",
        f.flats,
        f.matched,
        fixed(f.worst_distance, 4)
    )
}

fn signed_percent(x: f64) -> String {
    let s = fixed(100.0 * x, 1);
    if s.starts_with('-') || s == "0.0" {
        s
    } else {
        format!("+{s}")
    }
}

fn metric_name(m: &varilayer::Metric) -> String {
    match *m {
        varilayer::Metric::Volumetric { quality } => format!("volumetric Q {}", fixed(quality, 3)),
        varilayer::Metric::Cusp { c_max } => format!("cusp {} mm", fixed(c_max, 4)),
        varilayer::Metric::Roughness { ra_um } => format!("roughness Ra {} µm", fixed(ra_um, 2)),
    }
}

/// Rounds to 1e-6 so JSON never carries float noise like 0.30000000000000004.
fn round(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}

fn figures_json(f: &StackFigures) -> Value {
    json!({
        "layers": f.layers,
        "min_height": round(f.min_height),
        "max_height": round(f.max_height),
        "mean_height": round(f.mean_height),
        "height_covered": round(f.height_covered),
        // More digits: the budget mode's gains are a few 1e-3 mm.
        "mean_error": (f.mean_error * 1e9).round() / 1e9,
        "violations": f.violations.pairs,
        "worst_ratio": round(f.violations.worst_ratio),
    })
}

fn to_json(r: &StackReport) -> Value {
    json!({
        "object_height": round(r.object_height),
        "surface_area": round(r.surface_area),
        "metric": r.metric,
        "stack": figures_json(&r.stack),
        "uniform": figures_json(&r.uniform),
        "relative_difference": round(r.relative_difference),
    })
}

/// The print-time figures of a report.
struct TimeFigures {
    /// Where the print settings came from.
    settings: String,
    /// The stack's estimated time, s.
    stack: f64,
    /// The uniform stack with the same layer count, s.
    uniform: f64,
    /// The uniform height whose mean error equals the stack's, its time and error.
    same_error: Option<(f64, f64, f64)>,
}

fn time_figures(
    a: &Args,
    model: &varilayer::threemf::ModelFile,
    recipe: &varilayer::Recipe,
    errors: &ErrorSurface,
    stack: &LayerStack,
    report: &StackReport,
) -> anyhow::Result<TimeFigures> {
    let (print, settings) = match (recipe.budget, &a.stack.print_settings, &model.settings) {
        (Some(varilayer::recipe::Budget::Time { model, .. }), _, _) => {
            (model, "the recipe's time budget".to_string())
        }
        (_, Some(p), _) => (a.stack.print_model(None)?, p.display().to_string()),
        (_, None, Some(s)) if s.source.is_some() => (
            varilayer::print_time::PrintModel::from_settings(s),
            "the project's settings".to_string(),
        ),
        _ => (
            varilayer::print_time::PrintModel::default(),
            "PrusaSlicer's defaults".to_string(),
        ),
    };
    let params = recipe.params;
    let profile = varilayer::print_time::TimeProfile::new(&model.mesh, print, params.first_layer);
    let uniform =
        varilayer::report::uniform_with_count(errors.height, stack.len(), params.first_layer);
    let target = report.stack.mean_error;
    let uniform_at = |h: f64| varilayer::stack::uniform_stack(errors.height, h, &params);
    let error_at = |h: f64| errors.mean_error(&uniform_at(h)).unwrap_or(f64::NAN);
    // The error of uniform layers grows with their height: bisect for the
    // height with the stack's error, within the printer's range. The height
    // is shown to 0.001 mm: 16 halvings of a 0.23 mm range leave 4e-6 mm
    // (each step is a pass over the facets).
    let (mut lo, mut hi) = (params.limits.min, params.limits.max);
    let same_error = if error_at(lo) <= target && target <= error_at(hi) {
        for _ in 0..16 {
            let mid = 0.5 * (lo + hi);
            if error_at(mid) <= target {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let h = (lo * 1000.0).round() / 1000.0;
        let s = uniform_at(h);
        Some((h, profile.stack_time(&s), error_at(h)))
    } else {
        None
    };
    Ok(TimeFigures {
        settings,
        stack: profile.stack_time(stack),
        uniform: profile.stack_time(&uniform),
        same_error,
    })
}

/// `print time (min)` as a row of the table, then the uniform stack with the same error.
fn write_time(out: &mut impl Write, t: &TimeFigures) -> std::io::Result<()> {
    writeln!(
        out,
        "{:<22} {:>12} {:>12}",
        "print time (min)",
        fixed(t.stack / 60.0, 1),
        fixed(t.uniform / 60.0, 1)
    )?;
    let same = match t.same_error {
        Some((h, s, _)) => format!(
            "same surface error as uniform {} mm: {} instead of {}",
            fixed(h, 3),
            varilayer::print_time::format_duration(t.stack),
            varilayer::print_time::format_duration(s)
        ),
        None => "no uniform height in the printer's range has the same surface error".to_string(),
    };
    writeln!(
        out,
        "{same}; times estimated from {} (docs/print-time.md)",
        t.settings
    )
}

fn time_json(t: &TimeFigures) -> Value {
    json!({
        "settings": t.settings,
        "stack_seconds": (t.stack * 10.0).round() / 10.0,
        "uniform_seconds": (t.uniform * 10.0).round() / 10.0,
        "same_error_uniform": t.same_error.map(|(h, s, e)| json!({
            "height": round(h),
            "seconds": (s * 10.0).round() / 10.0,
            "mean_error": (e * 1e9).round() / 1e9,
        })),
    })
}
