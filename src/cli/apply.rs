//! `varilayer apply INPUT… [-o OUT]`: write a variable layer-height profile per
//! object into a 3MF project (or make a new project from a mesh).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};
use clap::ValueEnum;
use varilayer::numbers::fixed;
use varilayer::threemf::{
    is_zip_file, profile_from_stack, slicer_layers, slicer_warnings, write_new_project_from_mesh,
    write_project_with, ObjectProfile, SlicerModel, SlicerTarget, WriteOptions,
};
use varilayer::{read_project, LayerStack};

use super::batch::{errln, outln, Batch, BatchArgs, CsvLayout, Format, Sink};
use super::stack_args::{built, stack, warn_about, StackArgs, Stored};

/// Which slicer's profile file to write.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SlicerArg {
    /// PrusaSlicer and SuperSlicer: Metadata/Slic3r_PE_layer_heights_profile.txt.
    Prusa,
    /// OrcaSlicer and BambuStudio: Metadata/layer_heights_profile.txt.
    Orca,
    /// Both files.
    Both,
}

/// Arguments of `apply`.
#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    /// 3MF projects (PrusaSlicer, SuperSlicer, OrcaSlicer, BambuStudio, other), or STL/OBJ meshes to make new PrusaSlicer projects from; folders are searched for .3mf, .stl and .obj.
    #[arg(required = true, value_name = "INPUT")]
    pub inputs: Vec<PathBuf>,
    /// The file this run works on (set per file from `inputs`).
    #[arg(skip)]
    pub input: PathBuf,
    #[command(flatten)]
    pub batch: BatchArgs,
    /// Output format (json: one object per file).
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
    /// Output file (one input only). Default: the 3MF is rewritten in place (through a temporary file and a rename); a mesh gives MESH.3mf.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    #[command(flatten)]
    pub stack: StackArgs,
    /// Only this object (1-based index in the slicer's list, or its name); repeatable. Default: every object.
    #[arg(long = "object", value_name = "N|NAME")]
    pub objects: Vec<String>,
    /// The profile file to write. Default: the one the slicer that wrote the project reads.
    #[arg(long, value_enum)]
    pub slicer: Option<SlicerArg>,
    /// Overwrite an existing profile entry that is malformed (otherwise that is an error).
    #[arg(long)]
    pub replace_malformed: bool,
}

fn summary(index: usize, name: &str, stack: &LayerStack) -> String {
    let (lo, hi) = stack.min_max_height();
    format!(
        "object {index} ({name}): {} mm, {} layers, {}..{} mm",
        fixed(stack.top(), 3),
        stack.len(),
        fixed(lo.min(hi), 3),
        fixed(hi, 3)
    )
}

/// An object's line of `--format json`.
fn object_json(index: usize, name: &str, stack: &LayerStack) -> serde_json::Value {
    let (lo, hi) = stack.min_max_height();
    let mm = |x: f64| (x * 1e6).round() / 1e6;
    serde_json::json!({
        "index": index,
        "name": name,
        "height": mm(stack.top()),
        "layers": stack.len(),
        "min_height": mm(lo.min(hi)),
        "max_height": mm(hi),
    })
}

/// Runs `apply` on every input.
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    if a.inputs.len() > 1 && a.output.is_some() {
        bail!(
            "-o names one output file, but {} inputs were given; drop -o to change each 3MF in place",
            a.inputs.len()
        );
    }
    let batch = Batch {
        inputs: &a.inputs,
        args: &a.batch,
        extensions: &["3mf", "stl", "obj"],
        json: a.format == Format::Json,
        csv: (a.format == Format::Csv).then_some(CsvLayout {
            rows: Some("objects"),
            columns: &[
                "file",
                "ok",
                "error",
                "written",
                "*/index",
                "*/name",
                "*/height",
                "*/layers",
                "*/min_height",
                "*/max_height",
                "messages",
            ],
        }),
        own_json: false,
        output: None,
    };
    batch.run(|path, all, sink| {
        let mut one = a.clone();
        one.input = path.to_path_buf();
        refuse_output_clash(&one, all)?;
        run_one(one, sink).map(|_| ())
    })
}

/// In a batch, a mesh's new project must not overwrite another input.
fn refuse_output_clash(a: &Args, all: &[PathBuf]) -> anyhow::Result<()> {
    let named_3mf = a
        .input
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("3mf"));
    if all.len() > 1 && !named_3mf && !is_zip_file(&a.input) {
        let out = a.input.with_extension("3mf");
        if all.contains(&out) {
            bail!(
                "{}: its new project {} is also an input; apply the mesh on its own with -o",
                a.input.display(),
                out.display()
            );
        }
    }
    Ok(())
}

/// Runs `apply` on one file.
fn run_one(a: Args, sink: &mut Sink) -> anyhow::Result<ExitCode> {
    let named_3mf = a
        .input
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("3mf"));
    if !named_3mf && !is_zip_file(&a.input) {
        return from_mesh(a, sink);
    }
    let project = read_project(&a.input)?;
    for n in &project.notes {
        errln!(sink, "varilayer: note: {n}");
    }
    let target = match a.slicer {
        Some(SlicerArg::Prusa) => SlicerTarget::Prusa,
        Some(SlicerArg::Orca) => SlicerTarget::Orca,
        Some(SlicerArg::Both) => SlicerTarget::Both,
        None => project.default_target(),
    };
    let chosen: Vec<_> = if a.objects.is_empty() {
        project.objects.iter().collect()
    } else {
        let mut v = Vec::new();
        for sel in &a.objects {
            let found = project.select(sel);
            if found.is_empty() {
                bail!(
                    "{}: no object {sel:?}; the objects are: {}",
                    a.input.display(),
                    project
                        .objects
                        .iter()
                        .map(|o| format!("{} {:?}", o.index, o.name))
                        .collect::<Vec<_>>()
                        .join(", ")
                );
            }
            v.extend(found);
        }
        v
    };
    if chosen.is_empty() {
        bail!(
            "{}: the project has no object with a mesh",
            a.input.display()
        );
    }
    // SuperSlicer projects carry the printer's Z step: grade to it unless the
    // command line or a stored recipe chose a step.
    let project_z_step = project.settings.z_step();
    let project_params = project.settings.slice_params();
    let params = a.stack.params(project_params)?;
    let limits = project.slicer_limits();
    if limits.is_none() {
        errln!(sink,
            "varilayer: warning: the project carries no print settings, so the slicer prints the first layer of whatever print profile is selected when it is opened; the profile assumes {} mm (PrusaSlicer's own default is 0.35 mm; set it with --first-layer)",
            fixed(params.first_layer, 3)
        );
    }
    // A time budget estimates with the project's own print settings, as
    // `report` does (`--print-settings` overrides them).
    let print_settings = (!project.settings.values.is_empty()).then_some(&project.settings);
    let mut profiles = Vec::new();
    for obj in chosen {
        let context = || format!("{}: object {} ({})", a.input.display(), obj.index, obj.name);
        let stored = Stored {
            recipe: obj.recipe.as_ref(),
            printer: project_params,
            z_step: project_z_step,
        };
        let recipe = a
            .stack
            .recipe_with_print(&obj.mesh, stored, print_settings)
            .with_context(context)?;
        if let (Some(step), None) = (project_z_step, a.stack.given_z_step()?) {
            if recipe.z_step == Some(step) && stored.recipe.is_none_or(|r| r.z_step.is_none()) {
                errln!(sink,
                    "varilayer: note: using the printer's z_step {} mm from the project (SuperSlicer rounds every layer to it)",
                    fixed(step, 4)
                );
            }
        }
        if obj.recipe.is_some() && !a.stack.reset {
            errln!(sink,
                "varilayer: note: object {} ({}): starting from the recipe stored in the project ({} edit(s)); --reset starts over",
                obj.index,
                obj.name,
                obj.recipe.as_ref().map_or(0, |r| r.edits.len())
            );
        }
        let params = recipe.params;
        let built = built(&obj.mesh, &recipe)
            .with_context(|| format!("{}: computing the stack", context()))?;
        warn_about(
            &context(),
            &built.surface,
            &built.stack,
            &recipe,
            built.within_bound,
        );
        let stack = built.stack;
        let points = profile_from_stack(&stack);
        for w in slicer_warnings(&project, obj, &stack) {
            errln!(sink, "varilayer: warning: {w}");
        }
        // Replay the slicer's profile-to-layers step as a last check.
        let model = SlicerModel {
            first_layer: Some(limits.map_or(params.first_layer, |l| l.first_layer)),
            min_layer_height: limits.map_or(params.limits.min, |l| l.min),
            object_height: obj.height,
        };
        let replay = slicer_layers(&points, &model);
        let worst = replay
            .iter()
            .zip(&stack.tops)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        if replay.len() != stack.len() || worst > 1e-3 {
            errln!(sink,
                "varilayer: warning: object {} ({}): the slicer will make {} layers from this profile, not {} (largest shift {} mm)",
                obj.index,
                obj.name,
                replay.len(),
                stack.len(),
                fixed(worst, 4)
            );
        }
        outln!(sink, "{}", summary(obj.index, &obj.name, &stack));
        sink.push("objects", object_json(obj.index, &obj.name, &stack));
        profiles.push(ObjectProfile {
            index: obj.index,
            points,
            recipe: Some(recipe),
        });
    }
    let output = a.output.clone().unwrap_or_else(|| a.input.clone());
    write_project_with(
        &a.input,
        &output,
        &profiles,
        target,
        WriteOptions {
            replace_malformed: a.replace_malformed,
        },
    )?;
    let entries = match target {
        SlicerTarget::Prusa => varilayer::threemf::PRUSA_PROFILE.to_string(),
        SlicerTarget::Orca => varilayer::threemf::ORCA_PROFILE.to_string(),
        SlicerTarget::Both => format!(
            "{} and {}",
            varilayer::threemf::PRUSA_PROFILE,
            varilayer::threemf::ORCA_PROFILE
        ),
    };
    outln!(sink, "wrote {} ({entries})", output.display());
    sink.field("written", output.display().to_string().into());
    Ok(ExitCode::SUCCESS)
}

fn from_mesh(a: Args, sink: &mut Sink) -> anyhow::Result<ExitCode> {
    if !a.objects.is_empty() {
        bail!(
            "--object applies to 3MF projects; {} is a mesh",
            a.input.display()
        );
    }
    if matches!(a.slicer, Some(SlicerArg::Orca)) {
        bail!("a project made from a mesh is a PrusaSlicer project; --slicer orca needs an Orca/Bambu 3MF as input");
    }
    let mesh = varilayer::read_mesh(&a.input).context("reading the model")?;
    let r = a.stack.recipe(&mesh, Stored::default())?;
    let params = r.params;
    let stack =
        stack(&mesh, &r).with_context(|| format!("{}: computing the stack", a.input.display()))?;
    let points = profile_from_stack(&stack);
    let name = a
        .input
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "object".into());
    let output = a
        .output
        .clone()
        .unwrap_or_else(|| a.input.with_extension("3mf"));
    if output == a.input {
        bail!(
            "the output {} would overwrite the mesh; give -o OUT.3mf",
            output.display()
        );
    }
    write_new_project_from_mesh(&mesh, &name, &output, &points, &params, Some(&r))?;
    outln!(sink, "{}", summary(1, &name, &stack));
    sink.push("objects", object_json(1, &name, &stack));
    sink.field("written", output.display().to_string().into());
    outln!(
        sink,
        "wrote {} ({})",
        output.display(),
        varilayer::threemf::PRUSA_PROFILE
    );
    Ok(ExitCode::SUCCESS)
}
