//! Subcommands, one file each; shared stack options in `stack_args`.

/// `eprintln!` for notes, warnings and summaries: silent under `--quiet`.
/// Errors are not notes: they reach stderr through `main` either way.
macro_rules! note {
    ($($t:tt)*) => {
        if !$crate::cli::quiet() {
            eprintln!($($t)*)
        }
    };
}

pub mod alloc;
mod apply;
mod batch;
mod budget_args;
mod edit;
mod layers;
mod output;
mod plot;
mod regrade;
mod report;
mod show;
mod stack_args;

use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::{Parser, Subcommand};

/// Variable layer heights for FDM printing (Wasserfall et al., "Adaptive Slicing for the FDM Process Revisited").
#[derive(Debug, Parser)]
#[command(name = "varilayer", version, about, long_about = None, after_help = EXIT_CODES)]
pub struct Cli {
    /// Print nothing on stderr but errors: no notes, warnings, summaries or progress.
    #[arg(short, long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    cmd: Cmd,
}

static QUIET: AtomicBool = AtomicBool::new(false);

/// True under `-q/--quiet`: notes, warnings, summaries and progress are not printed.
pub(crate) fn quiet() -> bool {
    QUIET.load(Ordering::Relaxed)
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
    /// Print a shell completion script (bash, zsh, fish, elvish, powershell) to stdout.
    Completions {
        /// The shell.
        shell: clap_complete::Shell,
    },
    /// Print the man page (roff) to stdout: `varilayer man > varilayer.1`.
    Man,
}

/// The exit codes, the same for every command.
const EXIT_CODES: &str = "Exit codes: 0 done; 2 an error (one line on stderr naming the file and the place), in a batch any file failed, or a usage error from the argument parser.";

/// Runs the parsed command.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    QUIET.store(cli.quiet, Ordering::Relaxed);
    match cli.cmd {
        Cmd::Layers(a) => layers::run(a),
        Cmd::Apply(a) => apply::run(a),
        Cmd::Show(a) => show::run(a),
        Cmd::Plot(a) => plot::run(a),
        Cmd::Regrade(a) => regrade::run(a),
        Cmd::Report(a) => report::run(a),
        Cmd::Edit(a) => edit::run(a),
        Cmd::Completions { shell } => {
            use clap::CommandFactory;
            let mut cmd = Cli::command();
            clap_complete::generate(shell, &mut cmd, "varilayer", &mut std::io::stdout());
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Man => {
            use clap::CommandFactory;
            clap_mangen::Man::new(Cli::command()).render(&mut std::io::stdout())?;
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// The CLI reference (`docs/cli.md`): every command's `--help`, generated
/// from the clap definitions so it cannot drift from them (a test compares).
#[cfg(test)]
fn reference() -> String {
    use clap::CommandFactory;
    let mut cmd = Cli::command();
    let mut out = String::from(
        "# CLI reference\n\nEvery command's `--help`, generated from the clap definitions (a test fails when this file drifts from them; `UPDATE_CLI_REFERENCE=1 cargo test --bin varilayer` rewrites it). Back to the [README](../README.md).\n\n## varilayer\n\n```text\n",
    );
    out.push_str(cmd.render_long_help().to_string().trim_end());
    out.push_str("\n```\n");
    let names: Vec<String> = cmd
        .get_subcommands()
        .map(|c| c.get_name().to_string())
        .filter(|n| n != "help")
        .collect();
    for name in names {
        let sub = cmd.find_subcommand_mut(&name).expect("listed");
        out.push_str(&format!("\n## varilayer {name}\n\n```text\n"));
        out.push_str(sub.render_long_help().to_string().trim_end());
        out.push_str("\n```\n");
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn cli_reference_matches_the_clap_definitions() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/docs/cli.md");
        let want = super::reference();
        if std::env::var("UPDATE_CLI_REFERENCE").as_deref() == Ok("1") {
            std::fs::write(path, &want).unwrap();
        }
        let have = std::fs::read_to_string(path).unwrap_or_default();
        assert!(
            have == want,
            "docs/cli.md drifted from the clap definitions: run `UPDATE_CLI_REFERENCE=1 cargo test --bin varilayer`"
        );
    }

    #[test]
    fn completions_and_man_page_render() {
        use clap::CommandFactory;
        let mut man = Vec::new();
        clap_mangen::Man::new(super::Cli::command())
            .render(&mut man)
            .unwrap();
        let man = String::from_utf8(man).unwrap();
        assert!(
            man.contains(".TH varilayer") && man.contains("regrade"),
            "{man}"
        );
        for shell in [
            clap_complete::Shell::Bash,
            clap_complete::Shell::Zsh,
            clap_complete::Shell::Fish,
        ] {
            let mut out = Vec::new();
            clap_complete::generate(shell, &mut super::Cli::command(), "varilayer", &mut out);
            let text = String::from_utf8(out).unwrap();
            assert!(
                text.contains("regrade") && text.contains("--z-step"),
                "{shell}"
            );
        }
    }

    #[test]
    fn clap_definition_is_consistent() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }
}
