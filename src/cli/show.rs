//! `varilayer show PROJECT`: the objects of a 3MF project as the slicer sees
//! them, their heights, existing profiles and recipes, the source slicer and
//! the settings found.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use varilayer::numbers::{fixed, trimmed};
use varilayer::read_project;

use super::output::{csv_field, Output};

/// Output format of `show`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// Text, one section per object.
    Table,
    /// One row per object: `index,name,resource_id,height,facets,instances,profile_points,recipe`.
    Csv,
    /// One JSON object.
    Json,
}

/// Arguments of `show`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The 3MF project.
    pub project: PathBuf,
    /// Output format, as on every command that prints data.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
    /// Write to this file instead of stdout.
    #[arg(short, long, value_name = "FILE")]
    pub output: Option<PathBuf>,
    /// The same as `--format json` (kept for scripts written before `--format`).
    #[arg(long, hide = true)]
    pub json: bool,
}

fn json(p: &varilayer::threemf::Project) -> serde_json::Value {
    let r = |x: f64| (x * 1e6).round() / 1e6;
    serde_json::json!({
        "project": p.path,
        "slicer": p.slicer.label(),
        "application": p.application,
        "settings": { "source": p.settings.source, "values": p.settings.values },
        "limits": p.slicer_limits().map(|l| serde_json::json!({
            "min": r(l.min), "max": r(l.max), "first_layer": r(l.first_layer), "layer_height": r(l.layer_height)
        })),
        "objects": p.objects.iter().map(|o| serde_json::json!({
            "index": o.index,
            "name": o.name,
            "resource_id": o.resource_id,
            "height": r(o.height),
            "facets": o.mesh.len(),
            "instances": o.instances,
            "profile": o.profile.as_ref().map(|pr| pr.iter().map(|(z, h)| [r(*z), r(*h)]).collect::<Vec<_>>()),
            "recipe": o.recipe,
        })).collect::<Vec<_>>(),
        "profile_entries": p.profiles.iter().map(|e| match &e.lines {
            Ok(l) => serde_json::json!({"entry": e.entry, "lines": l.len()}),
            Err(err) => serde_json::json!({"entry": e.entry, "error": {"line": err.line, "message": err.message}}),
        }).collect::<Vec<_>>(),
        "notes": p.notes,
    })
}

fn profile_summary(p: &[(f64, f64)]) -> String {
    let (lo, hi) = p.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &(_, h)| {
        (lo.min(h), hi.max(h))
    });
    format!(
        "{} points, z 0..{}, h {}..{}",
        p.len(),
        trimmed(p.last().map_or(0.0, |x| x.0), 4),
        trimmed(lo, 4),
        trimmed(hi, 4)
    )
}

/// Runs `show`.
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let p = read_project(&a.project)?;
    let mut out = Output::new(a.output.as_deref());
    if a.json || a.format == Format::Json {
        writeln!(out, "{}", json(&p))?;
        out.finish()?;
        return Ok(ExitCode::SUCCESS);
    }
    if a.format == Format::Csv {
        writeln!(
            out,
            "index,name,resource_id,height,facets,instances,profile_points,recipe"
        )?;
        for o in &p.objects {
            writeln!(
                out,
                "{},{},{},{},{},{},{},{}",
                o.index,
                csv_field(&o.name),
                o.resource_id,
                fixed(o.height, 6),
                o.mesh.len(),
                o.instances,
                o.profile.as_ref().map_or(0, Vec::len),
                o.recipe.is_some()
            )?;
        }
        out.finish()?;
        return Ok(ExitCode::SUCCESS);
    }
    writeln!(out, "project: {}", a.project.display())?;
    let unpacked: u64 = p.entries.iter().map(|e| e.size).sum();
    writeln!(
        out,
        "archive: {} entries, {} bytes unpacked ({} bytes of model XML)",
        p.entries.iter().filter(|e| !e.is_dir).count(),
        unpacked,
        p.model_xml_bytes
    )?;
    writeln!(
        out,
        "slicer: {}{}",
        p.slicer.label(),
        p.application
            .as_deref()
            .map(|x| format!(" (Application {x})"))
            .unwrap_or_default()
    )?;
    match &p.settings.source {
        Some(src) => {
            writeln!(out, "settings: {src}")?;
            for key in [
                "layer_height",
                "first_layer_height",
                "initial_layer_print_height",
                "min_layer_height",
                "max_layer_height",
                "nozzle_diameter",
                "variable_layer_height",
                "z_step",
                "raft_layers",
            ] {
                if let Some(v) = p.settings.get(key) {
                    writeln!(out, "  {key} = {v}")?;
                }
            }
            if let Some(l) = p.slicer_limits() {
                writeln!(
                    out,
                    "  -> layers {}..{} mm, first layer {} mm, default {} mm",
                    trimmed(l.min, 4),
                    trimmed(l.max, 4),
                    trimmed(l.first_layer, 4),
                    trimmed(l.layer_height, 4)
                )?;
            }
        }
        None => writeln!(
            out,
            "settings: none in the project (varilayer's defaults apply)"
        )?,
    }
    writeln!(out, "objects: {}", p.objects.len())?;
    for o in &p.objects {
        writeln!(
            out,
            "  {} {:?}: id {}, height {} mm, {} facets, {} instance{}",
            o.index,
            o.name,
            o.resource_id,
            fixed(o.height, 4),
            o.mesh.len(),
            o.instances,
            if o.instances == 1 { "" } else { "s" }
        )?;
        match &o.profile {
            Some(pr) => {
                let stale = pr.last().is_some_and(|l| (l.0 - o.height).abs() > 1e-3);
                writeln!(
                    out,
                    "    profile: {}{}",
                    profile_summary(pr),
                    if stale {
                        " (ends away from the object top: the slicer ignores it)"
                    } else {
                        ""
                    }
                )?;
            }
            None => writeln!(out, "    profile: none")?,
        }
        if let Some(r) = &o.recipe {
            writeln!(out, "    recipe: {}", serde_json::to_string(r)?)?;
        }
    }
    for e in &p.profiles {
        match &e.lines {
            Ok(lines) => writeln!(out, "profile entry {}: {} line(s)", e.entry, lines.len())?,
            Err(err) => writeln!(
                out,
                "profile entry {}: MALFORMED at line {}: {}",
                e.entry, err.line, err.message
            )?,
        }
    }
    for n in &p.notes {
        writeln!(out, "note: {n}")?;
    }
    out.finish()?;
    Ok(ExitCode::SUCCESS)
}
