//! `varilayer edit FILE`: the interactive layer editor (paper Fig. 9) as a
//! local web page; the server is `varilayer::editor`.

use std::io::Read;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use varilayer::editor::{random_token, Editor};

/// Arguments of `edit`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A 3MF project, or an STL/OBJ mesh (Save makes MESH.3mf beside it).
    pub input: PathBuf,
    /// Port on 127.0.0.1 (0 = any free port).
    #[arg(long, default_value_t = 0)]
    pub port: u16,
    /// Print the URL only; do not open the default browser.
    #[arg(long)]
    pub no_open: bool,
}

/// Runs `edit`: serves until the page's Done button, or until stdin closes
/// when it is not a terminal (Ctrl-C ends the process; the file only ever
/// changes by an atomic Save).
pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let token = random_token().context("reading /dev/urandom for the session token")?;
    let editor = Editor::open(&a.input, token)?;
    for n in editor.notes() {
        note!("varilayer: note: {n}");
    }
    let running = editor.bind(a.port)?;
    println!("varilayer edit: {}", running.url);
    println!(
        "press Done in the page (or Ctrl-C) to stop; Save writes {}",
        running.editor().save_target().display()
    );
    if !a.no_open {
        match std::process::Command::new("xdg-open")
            .arg(&running.url)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status()
        {
            Ok(s) if s.success() => {}
            _ => note!("varilayer: note: could not open a browser (xdg-open); open the URL above"),
        }
    }
    if stdin_is_pipe() {
        // A parent that closes the pipe on our stdin (a test harness, a GUI)
        // stops the editor; a terminal or /dev/null does not.
        let ed = running.editor();
        std::thread::spawn(move || {
            let mut sink = [0u8; 256];
            while matches!(std::io::stdin().read(&mut sink), Ok(n) if n > 0) {}
            ed.stop();
        });
    }
    let ed = running.editor();
    running.run();
    println!("varilayer edit: stopped after {} save(s)", ed.saves());
    Ok(ExitCode::SUCCESS)
}

#[cfg(unix)]
fn stdin_is_pipe() -> bool {
    use std::os::unix::fs::FileTypeExt;
    std::fs::metadata("/dev/stdin").is_ok_and(|m| m.file_type().is_fifo())
}

#[cfg(not(unix))]
fn stdin_is_pipe() -> bool {
    false
}
