//! Subcommands, one file each; shared stack options in `stack_args`.

// Stack report and budget options (issue 7).
mod budget_args;
mod layers;
mod report;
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
    /// Report a stack: layer count, heights, bound violations and the exact mean volumetric error, next to a uniform stack with the same layer count.
    Report(report::Args),
}

/// Runs the parsed command.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.cmd {
        Cmd::Layers(a) => layers::run(a),
        Cmd::Report(a) => report::run(a),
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
