//! Batch runs: one per-file command over many files and folders, on all cores.
//!
//! The commands (`apply`, `regrade`, `report`) keep their single-file body and
//! write through a [`Sink`]. Given one file, the sink passes straight through
//! to stdout and stderr, so single-file output is what it always was. Given
//! several files (or a folder), each worker collects its file's output and the
//! driver prints it whole, so files never interleave; a failure is one line
//! and the run goes on; a summary ends the run on stderr.

use std::fmt;
use std::io::{IsTerminal, Write};
use std::num::NonZeroUsize;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use anyhow::bail;
use clap::ValueEnum;
use serde_json::{Map, Value};
use varilayer::gcode::{is_hook_run, HookEnv};

/// Options every batch-capable command takes.
#[derive(Clone, Debug, clap::Args)]
pub struct BatchArgs {
    /// Search the folders given as inputs in their subfolders too.
    #[arg(long)]
    pub recursive: bool,
    /// Files worked on at once. Default: the number of cores.
    #[arg(short = 'j', long = "jobs", value_name = "N")]
    pub jobs: Option<NonZeroUsize>,
}

/// Output format of `apply` and `regrade`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// Lines for people (`text` is accepted too).
    #[value(alias = "text")]
    Table,
    /// A header, then one row per file (per object for `apply`): the JSON line's figures.
    Csv,
    /// One JSON object per file (JSON Lines).
    Json,
}

/// The columns of `--format csv`: paths into a file's JSON record (`a/b`),
/// or, with `rows`, into each element of that array (`*/x`), one row each.
pub struct CsvLayout {
    /// An array field whose elements each make a row (a file without it
    /// still gets one row).
    pub rows: Option<&'static str>,
    /// Column paths; the header is each path's last part.
    pub columns: &'static [&'static str],
}

impl CsvLayout {
    fn header(&self) -> String {
        self.columns
            .iter()
            .map(|c| c.rsplit('/').next().unwrap_or(c))
            .collect::<Vec<_>>()
            .join(",")
    }

    /// The rows of one file's record.
    fn rows(&self, record: &Value) -> String {
        let elements: Vec<&Value> = self
            .rows
            .and_then(|k| record[k].as_array())
            .map(|a| a.iter().collect())
            .filter(|a: &Vec<&Value>| !a.is_empty())
            .unwrap_or_else(|| vec![&Value::Null]);
        let mut out = String::new();
        for e in elements {
            let cells: Vec<String> = self
                .columns
                .iter()
                .map(|c| {
                    let v = match c.strip_prefix("*/") {
                        Some(rest) => e.pointer(&format!("/{rest}")),
                        None => record.pointer(&format!("/{c}")),
                    };
                    csv_cell(v)
                })
                .collect();
            out.push_str(&cells.join(","));
            out.push('\n');
        }
        out
    }
}

/// A JSON value as a CSV field (RFC 4180 quoting; arrays joined by `; `).
fn csv_cell(v: Option<&Value>) -> String {
    let text = match v {
        None | Some(Value::Null) => return String::new(),
        Some(Value::String(s)) => s.clone(),
        Some(Value::Array(a)) => a
            .iter()
            .map(|x| x.as_str().map_or_else(|| x.to_string(), str::to_string))
            .collect::<Vec<_>>()
            .join("; "),
        Some(other) => other.to_string(),
    };
    super::output::csv_field(&text)
}

/// Where a per-file command writes. Straight through for a single file;
/// collected for a batch, so the driver can print each file whole.
pub struct Sink {
    direct: bool,
    /// Direct, but stdout kept in `out` for an `-o` file.
    capture: bool,
    out: Vec<u8>,
    err: Vec<u8>,
    fields: Map<String, Value>,
}

/// A line on stdout through a [`Sink`], like `println!`.
macro_rules! outln {
    ($sink:expr, $($t:tt)*) => { $sink.out_line(format_args!($($t)*)) };
}
/// A line on stderr through a [`Sink`], like `eprintln!`.
macro_rules! errln {
    ($sink:expr, $($t:tt)*) => { $sink.err_line(format_args!($($t)*)) };
}
pub(crate) use {errln, outln};

impl Sink {
    fn new(direct: bool) -> Self {
        Sink {
            direct,
            capture: false,
            out: Vec::new(),
            err: Vec::new(),
            fields: Map::new(),
        }
    }

    /// Writes one line for stdout.
    pub fn out_line(&mut self, args: fmt::Arguments) {
        if self.direct && !self.capture {
            println!("{args}");
        } else {
            // Writing into a Vec cannot fail.
            let _ = writeln!(self.out, "{args}");
        }
    }

    /// Writes one line for stderr.
    pub fn err_line(&mut self, args: fmt::Arguments) {
        if super::quiet() {
            return;
        }
        if self.direct {
            eprintln!("{args}");
        } else {
            let _ = writeln!(self.err, "{args}");
        }
    }

    /// The stdout stream, for commands that write bytes or tables.
    pub fn stdout(&mut self) -> Box<dyn Write + '_> {
        if self.direct && !self.capture {
            Box::new(std::io::stdout().lock())
        } else {
            Box::new(&mut self.out)
        }
    }

    /// A command's JSON document for this file: printed as it is for a single
    /// file; in a batch its fields join the file's JSON line.
    pub fn json(&mut self, v: Value) -> std::io::Result<()> {
        if self.direct {
            if self.capture {
                writeln!(self.out, "{v}")
            } else {
                writeln!(std::io::stdout().lock(), "{v}")
            }
        } else {
            match v {
                Value::Object(m) => self.fields.extend(m),
                other => {
                    self.fields.insert("result".into(), other);
                }
            }
            Ok(())
        }
    }

    /// Sets one field of this file's JSON line (`--format json`).
    pub fn field(&mut self, key: &str, v: Value) {
        self.fields.insert(key.into(), v);
    }

    /// Appends to an array field of this file's JSON line.
    pub fn push(&mut self, key: &str, v: Value) {
        match self
            .fields
            .entry(key)
            .or_insert_with(|| Value::Array(Vec::new()))
        {
            Value::Array(a) => a.push(v),
            other => *other = Value::Array(vec![v]),
        }
    }
}

/// One batch run of a command.
pub struct Batch<'a> {
    /// Files and folders from the command line.
    pub inputs: &'a [PathBuf],
    /// `--recursive` and `-j`.
    pub args: &'a BatchArgs,
    /// File name endings searched for in folders (lower case, no dot).
    pub extensions: &'a [&'a str],
    /// `--format json`: one JSON object per file on stdout.
    pub json: bool,
    /// `--format csv`: one row per file (or per object) on stdout.
    pub csv: Option<CsvLayout>,
    /// The JSON document is the command's own (`report`): a single file
    /// prints it as it is instead of as a file record.
    pub own_json: bool,
    /// `-o FILE` of a command that prints data (`report`): what a single
    /// file prints goes there, written whole (temporary file, then rename).
    pub output: Option<&'a Path>,
}

/// Whether these inputs make a batch (several, or a folder) rather than one
/// file run exactly as before.
pub fn is_batch(inputs: &[PathBuf]) -> bool {
    inputs.len() != 1 || inputs[0].is_dir()
}

impl Batch<'_> {
    /// Runs `one` on every file. A single file runs as the command always
    /// did (its error is the command's error); a batch goes on past failures
    /// and exits 2 if any failed.
    pub fn run<F>(&self, one: F) -> anyhow::Result<ExitCode>
    where
        F: Fn(&Path, &[PathBuf], &mut Sink) -> anyhow::Result<()> + Sync,
    {
        let records = self.json || self.csv.is_some();
        if !is_batch(self.inputs) {
            let path = &self.inputs[0];
            if !records || self.own_json {
                let mut sink = Sink::new(true);
                sink.capture = self.output.is_some();
                one(path, self.inputs, &mut sink)?;
                if let Some(out) = self.output {
                    super::output::write_file(out, &sink.out)?;
                }
                return Ok(ExitCode::SUCCESS);
            }
            let mut sink = Sink::new(false);
            let result = one(path, self.inputs, &mut sink);
            std::io::stderr().write_all(&sink.err)?;
            let r = record(path, &sink, result.as_ref().err());
            match &self.csv {
                Some(layout) => print!("{}\n{}", layout.header(), layout.rows(&r)),
                None => println!("{r}"),
            }
            result?;
            return Ok(ExitCode::SUCCESS);
        }
        let files = discover(self.inputs, self.extensions, self.args.recursive)?;
        let jobs = self
            .args
            .jobs
            .map(NonZeroUsize::get)
            .or_else(|| std::thread::available_parallelism().ok().map(|n| n.get()))
            .unwrap_or(1)
            .min(files.len());
        let progress = std::io::stderr().is_terminal()
            && !is_hook_run(&HookEnv::from_process())
            && !super::quiet();
        let sizes: Vec<u64> = files
            .iter()
            .map(|f| std::fs::metadata(f).map_or(0, |m| m.len()))
            .collect();
        // Largest first: the last file to start is then a small one, so the
        // cores finish together.
        let mut order: Vec<usize> = (0..files.len()).collect();
        order.sort_by(|&a, &b| sizes[b].cmp(&sizes[a]).then(a.cmp(&b)));
        let start = Instant::now();
        if let Some(layout) = &self.csv {
            println!("{}", layout.header());
        }
        let state = Mutex::new(Printer {
            progress,
            json: records,
            csv: self.csv.as_ref(),
            total: files.len(),
            total_bytes: sizes.iter().sum(),
            done: 0,
            failed: 0,
            done_bytes: 0,
            running: Vec::new(),
            start,
            shown: false,
        });
        let next = AtomicUsize::new(0);
        std::thread::scope(|s| {
            for _ in 0..jobs {
                s.spawn(|| loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&i) = order.get(k) else { break };
                    let path = &files[i];
                    lock(&state).started(path);
                    let mut sink = Sink::new(false);
                    // A bug that panics on one file must not end the batch.
                    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        one(path, &files, &mut sink)
                    }))
                    .unwrap_or_else(|_| {
                        Err(anyhow::anyhow!(
                            "internal error (a panic, printed above); the file was left as it was; please report it"
                        ))
                    });
                    lock(&state).finished(path, sizes[i], &sink, result.err());
                });
            }
        });
        let p = lock(&state);
        p.clear();
        note!(
            "varilayer: {} done, {} failed, {}",
            p.done - p.failed,
            p.failed,
            seconds(start.elapsed())
        );
        Ok(if p.failed > 0 {
            ExitCode::from(2)
        } else {
            ExitCode::SUCCESS
        })
    }
}

fn lock<'a, 'b>(m: &'a Mutex<Printer<'b>>) -> std::sync::MutexGuard<'a, Printer<'b>> {
    // A worker that panicked leaves the counters usable.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// The files of a batch: files as given, folders searched for `extensions`
/// (hidden entries skipped, sorted), each file once.
pub fn discover(
    inputs: &[PathBuf],
    extensions: &[&str],
    recursive: bool,
) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for input in inputs {
        if input.as_os_str() == "-" {
            bail!("`-` (stdin) works only as the single input");
        }
        if input.is_dir() {
            let before = files.len();
            walk(input, extensions, recursive, &mut files)?;
            if files.len() == before {
                note!(
                    "varilayer: note: {}: no {} files{}",
                    input.display(),
                    extensions
                        .iter()
                        .map(|e| format!(".{e}"))
                        .collect::<Vec<_>>()
                        .join("/"),
                    if recursive {
                        ""
                    } else {
                        " (subfolders need --recursive)"
                    }
                );
            }
        } else {
            files.push(input.clone());
        }
    }
    let mut seen = std::collections::HashSet::new();
    files.retain(|f| seen.insert(std::fs::canonicalize(f).unwrap_or_else(|_| f.clone())));
    if files.is_empty() {
        bail!("no input files found");
    }
    Ok(files)
}

fn walk(dir: &Path, exts: &[&str], recursive: bool, out: &mut Vec<PathBuf>) -> anyhow::Result<()> {
    let entries = std::fs::read_dir(dir)
        .map_err(|e| anyhow::anyhow!("{}: cannot list the folder: {e}", dir.display()))?;
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .filter(|e| !e.file_name().to_string_lossy().starts_with('.'))
        .map(|e| e.path())
        .collect();
    paths.sort();
    for p in paths {
        // symlink_metadata: a link to a folder is not followed (no loops).
        let is_dir = std::fs::symlink_metadata(&p).is_ok_and(|m| m.is_dir());
        if is_dir {
            if recursive {
                walk(&p, exts, recursive, out)?;
            }
        } else if p.is_file() && has_extension(&p, exts) {
            out.push(p);
        }
    }
    Ok(())
}

fn has_extension(p: &Path, exts: &[&str]) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| exts.iter().any(|x| x.eq_ignore_ascii_case(e)))
}

/// The one-line reason of a failure, naming the file once.
fn failure_line(path: &Path, err: &anyhow::Error) -> String {
    let msg = format!("{err:#}");
    let name = path.display().to_string();
    if msg.contains(&name) {
        msg
    } else {
        format!("{name}: {msg}")
    }
}

/// A file's JSON line.
fn record(path: &Path, sink: &Sink, err: Option<&anyhow::Error>) -> Value {
    let mut m = Map::new();
    m.insert("file".into(), Value::String(path.display().to_string()));
    m.insert("ok".into(), Value::Bool(err.is_none()));
    if let Some(e) = err {
        m.insert("error".into(), Value::String(failure_line(path, e)));
    }
    for (key, text) in [("output", &sink.out), ("messages", &sink.err)] {
        let lines: Vec<Value> = String::from_utf8_lossy(text)
            .lines()
            .map(|l| Value::String(l.to_string()))
            .collect();
        if !lines.is_empty() {
            m.insert(key.into(), Value::Array(lines));
        }
    }
    for (k, v) in &sink.fields {
        m.insert(k.clone(), v.clone());
    }
    Value::Object(m)
}

/// The shared end of the workers: counters, the progress line, and whole
/// per-file output.
struct Printer<'a> {
    progress: bool,
    /// Records on stdout (JSON lines, or CSV rows with `csv`); messages in them.
    json: bool,
    csv: Option<&'a CsvLayout>,
    total: usize,
    total_bytes: u64,
    done: usize,
    failed: usize,
    done_bytes: u64,
    /// Files being worked on, in the order they started.
    running: Vec<PathBuf>,
    start: Instant,
    shown: bool,
}

impl Printer<'_> {
    fn started(&mut self, path: &Path) {
        self.running.push(path.to_path_buf());
        self.draw();
    }

    fn finished(&mut self, path: &Path, bytes: u64, sink: &Sink, err: Option<anyhow::Error>) {
        self.clear();
        self.done += 1;
        self.done_bytes += bytes;
        let name = path.display().to_string();
        // Messages name their file: a batch prints many.
        let mut messages = String::new();
        // With --format json the messages are in the file's JSON line.
        let text = if self.json { &[][..] } else { &sink.err[..] };
        for line in String::from_utf8_lossy(text).lines() {
            match line.strip_prefix("varilayer: ") {
                Some(rest) if !rest.contains(&name) => {
                    messages.push_str(&format!("varilayer: {name}: {rest}\n"))
                }
                _ => messages.push_str(&format!("{line}\n")),
            }
        }
        if let Some(e) = &err {
            self.failed += 1;
            messages.push_str(&format!("varilayer: failed: {}\n", failure_line(path, e)));
        }
        let mut stderr = std::io::stderr().lock();
        let _ = stderr.write_all(messages.as_bytes());
        let _ = stderr.flush();
        drop(stderr);
        let mut stdout = std::io::stdout().lock();
        // A closed pipe only loses the output; the files are still done.
        if self.json {
            let r = record(path, sink, err.as_ref());
            let _ = match self.csv {
                Some(layout) => write!(stdout, "{}", layout.rows(&r)),
                None => writeln!(stdout, "{r}"),
            };
        } else if !sink.out.is_empty() {
            let _ = writeln!(stdout, "{name}:");
            let _ = stdout.write_all(&sink.out);
        }
        let _ = stdout.flush();
        drop(stdout);
        self.running.retain(|p| p != path);
        self.draw();
    }

    fn draw(&mut self) {
        if !self.progress || self.done == self.total {
            return;
        }
        let elapsed = self.start.elapsed();
        let eta = if self.done_bytes > 0 {
            let rest = self.total_bytes.saturating_sub(self.done_bytes) as f64;
            format!(
                ", ETA {}",
                seconds(elapsed.mul_f64(rest / self.done_bytes as f64))
            )
        } else {
            String::new()
        };
        let failed = if self.failed > 0 {
            format!(", {} failed", self.failed)
        } else {
            String::new()
        };
        let current = self
            .running
            .last()
            .and_then(|p| p.file_name())
            .map(|n| format!(": {}", n.to_string_lossy()))
            .unwrap_or_default();
        let mut line = format!(
            "[{}/{}] {}{eta}{failed}{current}",
            self.done,
            self.total,
            seconds(elapsed)
        );
        // One terminal line: never wrap (a wrapped line cannot be cleared).
        line = line.chars().take(100).collect();
        eprint!("\r\x1b[2K{line}");
        self.shown = true;
    }

    fn clear(&self) {
        if self.shown {
            eprint!("\r\x1b[2K");
        }
    }
}

fn seconds(d: Duration) -> String {
    let s = d.as_secs_f64();
    if s < 60.0 {
        format!("{s:.1} s")
    } else {
        format!("{}:{:02} min", (s / 60.0) as u64, (s as u64) % 60)
    }
}
