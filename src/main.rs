//! The `varilayer` command line: clap parses, `cli::run` does the work, and
//! errors become one line on stderr with a non-zero exit code.

mod cli;

use std::process::ExitCode;

use clap::Parser;

/// Big blocks in whole huge pages (see `cli::alloc`).
#[global_allocator]
static ALLOCATOR: cli::alloc::HugeBlocks = cli::alloc::HugeBlocks;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(code) => code,
        Err(err) => {
            for cause in err.chain() {
                if let Some(io) = cause.downcast_ref::<std::io::Error>() {
                    if io.kind() == std::io::ErrorKind::BrokenPipe {
                        return ExitCode::SUCCESS;
                    }
                }
            }
            eprintln!("varilayer: {err:#}");
            ExitCode::from(2)
        }
    }
}
