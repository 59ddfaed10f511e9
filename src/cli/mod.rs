//! Subcommands, one file each; shared stack options in `stack_args`.

mod layers;
mod regrade;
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
    /// Put every layer of finished G-code on the printer's Z step and rescale extrusion (in place without -o).
    Regrade(regrade::Args),
}

/// Runs the parsed command.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.cmd {
        Cmd::Layers(a) => layers::run(a),
        Cmd::Regrade(a) => regrade::run(a),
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
