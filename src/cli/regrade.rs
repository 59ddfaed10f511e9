//! `varilayer regrade INPUT… [-o OUT | --in-place] (--z-step S | --z-steps-per-mm N)`:
//! put every layer of finished G-code on the Z lattice and rescale extrusion.
//!
//! With only INPUT the file is changed in place, which is how PrusaSlicer,
//! SuperSlicer, OrcaSlicer and BambuStudio call post-processing scripts (the
//! path is appended as the last argument), so the line
//! `varilayer regrade --z-step 0.04` works unchanged there. The summary goes to
//! stderr, except when a slicer runs us (`SLIC3R_PP_HOST` is set) or with
//! `--quiet`: then success is silent and only errors are printed.

use std::io::{Read, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};
use varilayer::gcode::{is_hook_run, options_from_env, regrade_bytes, HookEnv};
use varilayer::regrade_file;

use super::batch::{errln, Batch, BatchArgs, CsvLayout, Format, Sink};

/// Arguments of `regrade`.
#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    /// G-code files (text or binary), changed in place unless -o is given;
    /// folders are searched for .gcode and .bgcode. `-` reads stdin (held in
    /// memory) and writes stdout.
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
    /// Write the result here instead of changing INPUT (one input only).
    #[arg(short, long, conflicts_with = "in_place")]
    pub output: Option<PathBuf>,
    /// Change INPUT in place (the default when -o is absent; accepted for clarity).
    #[arg(long)]
    pub in_place: bool,
    /// Z lattice step in mm, e.g. 0.04 for an 8 mm lead screw and a 200-step motor.
    /// Default: SLIC3R_Z_STEP, then the file's own `; z_step =`.
    #[arg(long, conflicts_with = "z_steps_per_mm", allow_hyphen_values = true)]
    pub z_step: Option<f64>,
    /// Z full steps per mm (the step is 1/N), Slic3r's `z_steps_per_mm`.
    #[arg(long, allow_hyphen_values = true)]
    pub z_steps_per_mm: Option<f64>,
    /// Lattice origin in mm (tops become OFFSET + k*STEP). Default:
    /// SLIC3R_Z_OFFSET, then the file's `; z_offset =`, then 0.
    #[arg(long, allow_hyphen_values = true)]
    pub z_offset: Option<f64>,
}

/// Runs `regrade` on every input.
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    if a.inputs.len() > 1 && a.output.is_some() {
        bail!(
            "-o names one output file, but {} inputs were given; drop -o to regrade each file in place",
            a.inputs.len()
        );
    }
    if a.format != Format::Table && a.inputs.iter().any(|p| p.as_os_str() == "-") {
        bail!("--format json and csv need files: `-` writes the G-code itself to stdout");
    }
    let batch = Batch {
        inputs: &a.inputs,
        args: &a.batch,
        extensions: &["gcode", "bgcode"],
        json: a.format == Format::Json,
        csv: (a.format == Format::Csv).then_some(CsvLayout {
            rows: None,
            columns: &[
                "file",
                "ok",
                "error",
                "regrade/layers",
                "regrade/layers_changed",
                "regrade/max_abs_dz",
                "regrade/z_step",
                "regrade/z_origin",
                "regrade/e_before",
                "regrade/e_after",
                "regrade/moves_scaled",
                "regrade/lines",
                "regrade/lines_changed",
                "regrade/marker",
                "regrade/generator",
                "messages",
            ],
        }),
        own_json: false,
        output: None,
    };
    batch.run(|path, _, sink| {
        let mut one = a.clone();
        one.input = path.to_path_buf();
        run_one(one, sink).map(|_| ())
    })
}

/// The fields of a regrade's `--format json` line.
fn summary_json(s: &varilayer::gcode::RegradeSummary) -> serde_json::Value {
    serde_json::json!({
        "z_step": s.z_step,
        "z_origin": s.z_origin,
        "marker": s.marker,
        "generator": s.generator,
        "layers": s.layers,
        "layers_changed": s.layers_changed,
        "max_abs_dz": (s.max_abs_dz * 1e6).round() / 1e6,
        "e_before": (s.e_before * 1e5).round() / 1e5,
        "e_after": (s.e_after * 1e5).round() / 1e5,
        "moves_scaled": s.moves_scaled,
        "lines": s.lines,
        "lines_changed": s.lines_changed,
    })
}

/// Runs `regrade` on one file.
fn run_one(a: Args, sink: &mut Sink) -> anyhow::Result<ExitCode> {
    let step = match (a.z_step, a.z_steps_per_mm) {
        (Some(s), _) => {
            if !(s.is_finite() && s > 0.0) {
                bail!("--z-step {s}: must be a positive number of millimetres");
            }
            Some(s)
        }
        (None, Some(n)) => {
            if !(n.is_finite() && n > 0.0) {
                bail!("--z-steps-per-mm {n}: must be a positive number");
            }
            Some(1.0 / n)
        }
        (None, None) => None,
    };
    let env = HookEnv::from_process();
    // A slicer's hook is silent on success; `--quiet` is the sink's business.
    let hook = is_hook_run(&env);
    let opts = options_from_env(&env, step, a.z_offset)
        .with_context(|| format!("regrade {}", a.input.display()))?;
    let summary = if a.input.as_os_str() == "-" {
        let mut input = Vec::new();
        std::io::stdin()
            .lock()
            .read_to_end(&mut input)
            .context("reading stdin")?;
        let (out, summary) = regrade_bytes(&input, &opts).context("regrade <stdin>")?;
        match &a.output {
            Some(p) => varilayer::gcode::write_atomically(p, p, |w| {
                w.write_all(&out)
                    .map_err(|source| varilayer::gcode::GcodeError::Io {
                        path: p.clone(),
                        source,
                    })
            })
            .with_context(|| format!("regrade <stdin> -> {}", p.display()))?,
            None => sink.stdout().write_all(&out)?,
        }
        summary
    } else if starts_with_bgcode_magic(&a.input) {
        regrade_binary(&a.input, a.output.as_deref(), &opts)?
    } else {
        let output = a.output.clone().unwrap_or_else(|| a.input.clone());
        regrade_file(&a.input, &output, &opts)
            .with_context(|| format!("regrade {}", a.input.display()))?
    };
    sink.field("regrade", summary_json(&summary));
    if !hook {
        errln!(sink, "varilayer: {}", summary.report());
    }
    Ok(ExitCode::SUCCESS)
}

/// True when the file starts with binary G-code's `GCDE` magic. PrusaSlicer
/// 2.7+ hands binary files to scripts under a `.gcode` name, so the content
/// decides, never the name.
fn starts_with_bgcode_magic(path: &std::path::Path) -> bool {
    let mut magic = [0u8; 4];
    std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut magic))
        .is_ok()
        && varilayer::bgcode::is_bgcode(&magic)
}

/// Regrades binary G-code: its G-code blocks are decoded, regraded as text and
/// written back with the same compression and encoding; metadata and
/// thumbnail blocks are copied as they are. Held in memory (these files are a
/// few MB: the text is compressed).
fn regrade_binary(
    input: &std::path::Path,
    output: Option<&std::path::Path>,
    opts: &varilayer::gcode::RegradeOptions,
) -> anyhow::Result<varilayer::gcode::RegradeSummary> {
    let bytes =
        std::fs::read(input).with_context(|| format!("{}: cannot read", input.display()))?;
    let mut summary = None;
    let out = varilayer::bgcode::map_gcode(&bytes, |text| {
        let (new, s) = regrade_bytes(text, opts).map_err(|e| e.to_string())?;
        summary = Some(s);
        Ok(new)
    })
    .with_context(|| format!("regrade {} (binary G-code)", input.display()))?;
    let target = output.unwrap_or(input);
    varilayer::gcode::write_atomically(target, input, |w| {
        w.write_all(&out)
            .map_err(|source| varilayer::gcode::GcodeError::Io {
                path: target.to_path_buf(),
                source,
            })
    })
    .with_context(|| format!("regrade {} -> {}", input.display(), target.display()))?;
    Ok(summary.expect("map_gcode ran the regrade"))
}
