//! Subcommands, one file each; shared stack options in `stack_args`.

mod apply;
mod batch;
mod budget_args;
mod edit;
mod layers;
mod plot;
mod regrade;
mod report;
mod show;
mod stack_args;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Variable layer heights for FDM printing (Wasserfall et al., "Adaptive Slicing for the FDM Process Revisited").
#[derive(Debug, Parser)]
#[command(name = "varilayer", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Compute the layer stack of a model and print each layer's top and height.
    Layers(layers::Args),
    /// Write a variable layer-height profile per object into a 3MF project (or a new project from a mesh).
    Apply(apply::Args),
    /// Show a 3MF project's objects, heights, existing profiles, source slicer and settings.
    Show(show::Args),
    /// Plot layer height against z as SVG (paper Fig. 9): layers, height curve, edits, silhouette.
    Plot(plot::Args),
    /// Put every layer of finished G-code on the printer's Z step and rescale extrusion (in place without -o).
    Regrade(regrade::Args),
    /// Report a stack: layer count, heights, bound violations and the exact mean volumetric error, next to a uniform stack with the same layer count.
    Report(report::Args),
    /// Edit layer heights interactively in a local web page (paper Fig. 9): 3D preview, height plot, drag edits, Save.
    Edit(edit::Args),
}

/// Runs the parsed command.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.cmd {
        Cmd::Layers(a) => layers::run(a),
        Cmd::Apply(a) => apply::run(a),
        Cmd::Show(a) => show::run(a),
        Cmd::Plot(a) => plot::run(a),
        Cmd::Regrade(a) => regrade::run(a),
        Cmd::Report(a) => report::run(a),
        Cmd::Edit(a) => edit::run(a),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn clap_definition_is_consistent() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }
}
