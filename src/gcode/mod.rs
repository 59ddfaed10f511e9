//! G-code regrading: every layer's top on the printer's Z lattice
//! (`origin + k·step`), each layer's extrusion scaled by new height / old
//! height, every other byte copied as it was.
//!
//! Two passes over the lines: `layers` finds the layers and their tops from
//! the moves; `regrade` plans the new tops and rewrites only the numeric
//! Z/E words and the `;Z:`/`;HEIGHT:`/`; Z_HEIGHT:`/`; LAYER_HEIGHT:`
//! comments. Memory is bounded by the number of layers, not the file size.
//!
//! Both passes run on every core ([`Parallelism`]) with the output of the
//! sequential passes, byte for byte.
//!
//! ```
//! use varilayer::gcode::{regrade_bytes, RegradeOptions};
//! let gcode = b"M83\nG1 Z0.2\nG1 X10 E1\nG1 Z0.45\nG1 X20 E1\n";
//! let opts = RegradeOptions { z_step: 0.04, ..Default::default() };
//! let (out, summary) = regrade_bytes(gcode, &opts).unwrap();
//! // 0.45 is not on the 0.04 mm lattice: the layer's top moves to 0.44 and
//! // its extrusion scales by 0.24 / 0.25.
//! assert_eq!(String::from_utf8(out).unwrap(), "M83\nG1 Z0.2\nG1 X10 E1\nG1 Z0.44\nG1 X20 E0.96\n");
//! assert_eq!(summary.layers_changed, 1);
//! ```

mod hook;
mod layers;
mod lexer;
mod machine;
mod parallel;
mod regrade;

use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

pub use hook::{is_hook_run, options_from_env, write_atomically, HookEnv};
pub use layers::LayerMarker;
pub use machine::EModeRule;
pub use parallel::Parallelism;

use layers::{Analysis, Analyzer};
use parallel::Source;
use regrade::{ERunning, Plan, RegradeCounts, Rewriter};

/// Lines longer than this are refused: no slicer writes them, and a reader
/// that accepted them would need unbounded memory.
pub const MAX_LINE: usize = 1 << 20;

/// The magic of Prusa binary G-code (`.bgcode`).
pub const BGCODE_MAGIC: &[u8; 4] = b"GCDE";

/// Errors of the G-code regrader. Each says where and what to do.
#[derive(Debug, thiserror::Error)]
pub enum GcodeError {
    /// The input is Prusa binary G-code.
    #[error("this is binary G-code (starts with GCDE); turn off \"Use binary G-code when the printer supports it\" in PrusaSlicer's preferences, or convert it with `bgcode` first")]
    Binary,
    /// The input is empty.
    #[error("the G-code is empty")]
    Empty,
    /// No extruding moves, so no layers.
    #[error("no layers found in {lines} lines (no move extrudes while moving in X/Y); the file was left untouched")]
    NoLayers {
        /// Lines read.
        lines: u64,
    },
    /// The Z step is not a positive number.
    #[error("Z step {step} is not usable: {reason}")]
    BadStep {
        /// The step given.
        step: f64,
        /// Why.
        reason: &'static str,
    },
    /// No Z step was given and the file has none.
    #[error("no Z step: pass --z-step S (mm) or --z-steps-per-mm N")]
    NoStep,
    /// The Z step is larger than the smallest layer.
    #[error("Z step {step} mm is larger than the smallest layer ({smallest:.4} mm, the layer with top Z {z:.4}); use a smaller step (continuous-Z G-code such as non-planar prints has no layers to grade)")]
    StepTooLarge {
        /// The step.
        step: f64,
        /// The smallest layer height.
        smallest: f64,
        /// That layer's top.
        z: f64,
    },
    /// A line is longer than [`MAX_LINE`].
    #[error("line {line} is longer than 1 MB; this is not G-code a slicer wrote")]
    LineTooLong {
        /// 1-based line number.
        line: u64,
    },
    /// G20 (inches).
    #[error("line {line}: G20 switches to inches; varilayer regrades millimetre G-code only (re-slice with G21)")]
    Inches {
        /// 1-based line number.
        line: u64,
    },
    /// The output file is read-only.
    #[error("{path} is read-only; make it writable or pass -o OUT")]
    ReadOnly {
        /// The file.
        path: PathBuf,
    },
    /// An environment variable set by the slicer does not parse.
    #[error("environment variable {var}={value:?} is not {expected}")]
    Env {
        /// Its name.
        var: &'static str,
        /// Its value.
        value: String,
        /// What was expected.
        expected: &'static str,
    },
    /// Reading or writing failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// How to regrade.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RegradeOptions {
    /// The Z lattice step in mm (full step: lead / steps per revolution, e.g.
    /// 8 mm / 200 = 0.04). `0.0` means "take `; z_step =` from the file's own
    /// config block" (SuperSlicer writes one).
    pub z_step: f64,
    /// The lattice origin: tops become `z_offset + k·z_step`. `None` takes
    /// `; z_offset =` from the file, else 0.
    pub z_offset: Option<f64>,
    /// Whether E is relative before the G-code says M82/M83
    /// (`SLIC3R_USE_RELATIVE_E_DISTANCES`); `None` is the firmware default,
    /// absolute.
    pub relative_e: Option<bool>,
    /// How G90/G91 affect the E mode.
    pub e_mode_rule: EModeRule,
}

/// What a regrade did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RegradeSummary {
    /// The step used.
    pub z_step: f64,
    /// The lattice origin used.
    pub z_origin: f64,
    /// How the layers were found.
    pub marker: String,
    /// The generator comment, if any.
    pub generator: Option<String>,
    /// Layers that extrude.
    pub layers: usize,
    /// Layers whose top moved.
    pub layers_changed: usize,
    /// Largest |new top − old top|.
    pub max_abs_dz: f64,
    /// Smallest E ratio (new height / old height).
    pub min_ratio: f64,
    /// Largest E ratio.
    pub max_ratio: f64,
    /// Total E of extruding moves before.
    pub e_before: f64,
    /// Total E of extruding moves after.
    pub e_after: f64,
    /// Extruding moves whose E was scaled.
    pub moves_scaled: u64,
    /// Extruding moves kept because their stated height is not the layer's (bridges).
    pub moves_kept: u64,
    /// Firmware retractions (G10/G11 without P/S) seen.
    pub firmware_retractions: u64,
    /// Lines read.
    pub lines: u64,
    /// Lines rewritten.
    pub lines_changed: u64,
}

impl RegradeSummary {
    /// One human-readable paragraph for stderr.
    pub fn report(&self) -> String {
        use crate::numbers::{fixed, trimmed};
        format!(
            "regraded {} of {} layers onto Z step {} mm (layers found by {}); largest |dZ| {} mm; E ratio {}..{}; total E {} -> {} ({} moves scaled, {} bridge moves kept); {} of {} lines changed",
            self.layers_changed,
            self.layers,
            trimmed(self.z_step, 6),
            self.marker,
            fixed(self.max_abs_dz, 4),
            fixed(self.min_ratio, 4),
            fixed(self.max_ratio, 4),
            fixed(self.e_before, 3),
            fixed(self.e_after, 3),
            self.moves_scaled,
            self.moves_kept,
            self.lines_changed,
            self.lines
        )
    }
}

/// A layer as found in G-code, for reports.
#[derive(Clone, Debug, PartialEq)]
pub struct GcodeLayer {
    /// 1-based line where the layer starts (its marker or its Z move).
    pub line: u64,
    /// The layer's top: the highest Z at which it extrudes (from the moves).
    pub top: f64,
    /// Its height: the stated height where the slicer states one, else the Z
    /// difference to the next lower top.
    pub height: f64,
    /// The slicer's stated height (`;HEIGHT:`, `; LAYER_HEIGHT:`).
    pub stated_height: Option<f64>,
    /// The slicer's Z comment (`;Z:`, `; Z_HEIGHT:`).
    pub comment_z: Option<f64>,
}

fn check_start(input: &[u8]) -> Result<(), GcodeError> {
    if input.starts_with(BGCODE_MAGIC) {
        return Err(GcodeError::Binary);
    }
    if input.is_empty() {
        return Err(GcodeError::Empty);
    }
    Ok(())
}

/// Calls `f(content, ending)` for each line of `input`; `line` counts lines
/// across calls (for error positions).
fn each_line(
    input: &[u8],
    line: &mut u64,
    mut f: impl FnMut(&[u8], &[u8]) -> Result<(), GcodeError>,
) -> Result<(), GcodeError> {
    let mut start = 0;
    while start < input.len() {
        let end = lexer::line_end(input, start);
        *line += 1;
        if end - start > MAX_LINE {
            return Err(GcodeError::LineTooLong { line: *line });
        }
        let (c, e) = lexer::split_ending(&input[start..end]);
        f(c, e)?;
        start = end;
    }
    Ok(())
}

/// Pass two over a block of whole lines, appended to `out`: unchanged lines
/// are copied in runs, so most bytes are copied once.
fn rewrite_block(
    rw: &mut Rewriter,
    block: &[u8],
    line: &mut u64,
    out: &mut Vec<u8>,
) -> Result<(), GcodeError> {
    let mut run = 0;
    let mut start = 0;
    while start < block.len() {
        *line += rw.fast_lines(block, &mut start, &mut run, out);
        if start >= block.len() {
            break;
        }
        let end = lexer::line_end(block, start);
        *line += 1;
        if end - start > MAX_LINE {
            return Err(GcodeError::LineTooLong { line: *line });
        }
        let (c, _) = lexer::split_ending(&block[start..end]);
        if let Some(new) = rw.feed(c) {
            out.extend_from_slice(&block[run..start]);
            out.extend_from_slice(new);
            // The line ending goes out with the next run.
            run = start + c.len();
        }
        start = end;
    }
    out.extend_from_slice(&block[run..]);
    Ok(())
}

/// Reads `path` in blocks of whole lines (the last may lack its ending), so
/// memory stays at two megabytes whatever the file size. `f` returns the
/// number of lines seen so far (for the position of a too-long line).
fn each_block(
    path: &Path,
    mut f: impl FnMut(&[u8]) -> Result<u64, GcodeError>,
) -> Result<(), GcodeError> {
    const BLOCK: usize = 1 << 20;
    let io = |source| GcodeError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut file = File::open(path).map_err(io)?;
    let mut buf = vec![0u8; BLOCK + MAX_LINE + 2];
    let mut keep = 0;
    let mut lines = 0u64;
    loop {
        let mut filled = keep;
        while filled < buf.len() {
            match file.read(&mut buf[filled..]) {
                Ok(0) => break,
                Ok(n) => filled += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(io(e)),
            }
            if filled >= BLOCK {
                break;
            }
        }
        if filled == keep {
            if keep > MAX_LINE {
                return Err(GcodeError::LineTooLong { line: lines + 1 });
            }
            return if keep > 0 {
                f(&buf[..keep]).map(drop)
            } else {
                Ok(())
            };
        }
        match memchr::memrchr(b'\n', &buf[..filled]) {
            Some(i) => {
                lines = f(&buf[..=i])?;
                buf.copy_within(i + 1..filled, 0);
                keep = filled - i - 1;
            }
            None if filled > MAX_LINE => return Err(GcodeError::LineTooLong { line: lines + 1 }),
            None => keep = filled,
        }
    }
}

fn start_mode(opts: &RegradeOptions) -> (EModeRule, bool) {
    (opts.e_mode_rule, opts.relative_e.unwrap_or(false))
}

fn plan(a: &Analysis, opts: &RegradeOptions) -> Result<Plan, GcodeError> {
    let step = if opts.z_step == 0.0 {
        a.config.z_step.ok_or(GcodeError::NoStep)?
    } else {
        opts.z_step
    };
    let origin = opts.z_offset.or(a.config.z_offset).unwrap_or(0.0);
    Plan::new(a, step, origin)
}

/// Pass one on several threads, and the plan.
fn analyse_parallel(
    src: &Source,
    opts: &RegradeOptions,
    par: Parallelism,
    pools: &parallel::Pools,
) -> Result<(Analysis, Plan, parallel::Checkpoints), GcodeError> {
    let (rule, rel) = start_mode(opts);
    let mut an = Analyzer::new(rule, rel);
    let checkpoints = parallel::analyse(src, par, pools, &mut an)?;
    let a = an.finish()?;
    let p = plan(&a, opts)?;
    Ok((a, p, checkpoints))
}

/// The summary of a parallel pass two: the plan's part as the sequential
/// rewriter starts it, the chunks' counts and the replayed E totals.
fn parallel_summary(
    a: &Analysis,
    p: &Plan,
    opts: &RegradeOptions,
    counts: RegradeCounts,
    e: ERunning,
) -> RegradeSummary {
    let (rule, rel) = start_mode(opts);
    let mut rw = Rewriter::new(p, rule, rel);
    counts.write_to(&mut rw.summary);
    rw.summary.e_before = e.e_before;
    rw.summary.e_after = e.e_after;
    summary(a, rw)
}

fn summary(a: &Analysis, rw: Rewriter) -> RegradeSummary {
    let mut s = rw.finish();
    s.marker = a.marker.name().to_string();
    s.generator = a.generator.clone();
    s.lines = a.lines;
    s
}

/// Regrades G-code held in memory: returns the new G-code and a summary.
/// Fails without output on binary G-code, empty input, no layers, a bad step.
/// Runs on every core ([`Parallelism::available`]).
pub fn regrade_bytes(
    input: &[u8],
    opts: &RegradeOptions,
) -> Result<(Vec<u8>, RegradeSummary), GcodeError> {
    regrade_bytes_with(input, opts, Parallelism::available())
}

/// [`regrade_bytes`] with the work spread as `par` says; one thread runs the
/// sequential passes, which every other setting matches byte for byte.
pub fn regrade_bytes_with(
    input: &[u8],
    opts: &RegradeOptions,
    par: Parallelism,
) -> Result<(Vec<u8>, RegradeSummary), GcodeError> {
    check_start(input)?;
    if par.threads > 1 {
        let src = Source::Bytes(input);
        let pools = parallel::Pools::new();
        let (a, p, cps) = analyse_parallel(&src, opts, par, &pools)?;
        let mut out = Vec::with_capacity(input.len() + input.len() / 64);
        let (counts, e) = parallel::rewrite(&src, par, &pools, &p, opts.e_mode_rule, &cps, |b| {
            out.extend_from_slice(b);
            Ok(())
        })?;
        return Ok((out, parallel_summary(&a, &p, opts, counts, e)));
    }
    let (rule, rel) = start_mode(opts);
    let mut an = Analyzer::new(rule, rel);
    each_line(input, &mut 0, |c, _| an.feed(c))?;
    let a = an.finish()?;
    let p = plan(&a, opts)?;
    let mut rw = Rewriter::new(&p, rule, rel);
    let mut out = Vec::with_capacity(input.len() + input.len() / 64);
    rewrite_block(&mut rw, input, &mut 0, &mut out)?;
    Ok((out, summary(&a, rw)))
}

fn sniff(path: &Path) -> Result<(), GcodeError> {
    let mut head = [0u8; 4];
    let mut f = File::open(path).map_err(|source| GcodeError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let n = f.read(&mut head).map_err(|source| GcodeError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    check_start(&head[..n])
}

/// Regrades a file in two streaming passes. `output` may equal `input` (in
/// place): the result goes to a temporary file in the output's directory
/// that is renamed over it only after everything succeeded, so the original
/// is intact on any failure. Runs on every core
/// ([`Parallelism::available`]); memory is the plan (O(layers)) plus a
/// bounded number of chunks in flight (six of 256 kB on two cores).
pub fn regrade_file(
    input: &Path,
    output: &Path,
    opts: &RegradeOptions,
) -> Result<RegradeSummary, GcodeError> {
    regrade_file_with(input, output, opts, Parallelism::available())
}

/// [`regrade_file`] with the work spread as `par` says; one thread runs the
/// sequential passes, which every other setting matches byte for byte.
pub fn regrade_file_with(
    input: &Path,
    output: &Path,
    opts: &RegradeOptions,
    par: Parallelism,
) -> Result<RegradeSummary, GcodeError> {
    sniff(input)?;
    if par.threads > 1 {
        let src = Source::File(input);
        let pools = parallel::Pools::new();
        let (a, p, cps) = analyse_parallel(&src, opts, par, &pools)?;
        let mut result = None;
        write_atomically(output, input, |w| {
            result = Some(parallel::rewrite(
                &src,
                par,
                &pools,
                &p,
                opts.e_mode_rule,
                &cps,
                |bytes| {
                    w.write_all(bytes).map_err(|source| GcodeError::Io {
                        path: output.to_path_buf(),
                        source,
                    })
                },
            )?);
            Ok(())
        })?;
        let (counts, e) = result.unwrap_or_default();
        return Ok(parallel_summary(&a, &p, opts, counts, e));
    }
    let (rule, rel) = start_mode(opts);
    let mut an = Analyzer::new(rule, rel);
    let mut line = 0;
    each_block(input, |b| {
        each_line(b, &mut line, |c, _| an.feed(c)).map(|_| line)
    })?;
    let a = an.finish()?;
    let p = plan(&a, opts)?;
    let mut rw = Rewriter::new(&p, rule, rel);
    write_atomically(output, input, |w| {
        let mut line = 0;
        let mut out = Vec::new();
        each_block(input, |b| {
            out.clear();
            rewrite_block(&mut rw, b, &mut line, &mut out)?;
            w.write_all(&out).map_err(|source| GcodeError::Io {
                path: output.to_path_buf(),
                source,
            })?;
            Ok(line)
        })
    })?;
    Ok(summary(&a, rw))
}

/// The layers of text G-code: each layer's top Z from its moves and its
/// stated height.
pub fn gcode_layers(input: &[u8]) -> Result<Vec<GcodeLayer>, GcodeError> {
    check_start(input)?;
    let mut an = Analyzer::new(EModeRule::Marlin, false);
    each_line(input, &mut 0, |c, _| an.feed(c))?;
    let a = an.finish()?;
    let mut tops: Vec<f64> = a.regions.iter().filter_map(|r| r.top).collect();
    tops.sort_by(f64::total_cmp);
    tops.dedup();
    Ok(a.regions
        .iter()
        .filter_map(|r| {
            let top = r.top?;
            let i = tops.partition_point(|&t| t < top);
            let below = if i == 0 { 0.0 } else { tops[i - 1] };
            Some(GcodeLayer {
                line: r.start + 1,
                top,
                height: r.stated.unwrap_or(top - below),
                stated_height: r.stated,
                comment_z: r.comment_z,
            })
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Options with only the Z step set.
    pub(super) fn opts(step: f64) -> RegradeOptions {
        RegradeOptions {
            z_step: step,
            ..RegradeOptions::default()
        }
    }

    const PRUSA: &str = "M83\n;LAYER_CHANGE\n;Z:0.2\n;HEIGHT:0.2\nG1 Z.2 F7800\nG1 E-.8\nG1 X1 Y1 E.5\n;LAYER_CHANGE\n;Z:0.29\n;HEIGHT:0.09\nG1 Z.29\nG1 Z.69 ; lift\nG1 X2 Y2\nG1 Z.29\nG1 X3 Y3 E.09\n;HEIGHT:0.4\nG1 X4 Y4 E.4\n;HEIGHT:0.09\nG1 X5 Y5 E.09\nG1 Z10\n";

    #[test]
    fn rewrites_only_z_e_and_tags() {
        let (out, s) = regrade_bytes(PRUSA.as_bytes(), &opts(0.04)).unwrap();
        let out = String::from_utf8(out).unwrap();
        let want = PRUSA
            .replace(";Z:0.29", ";Z:0.28")
            .replace(";HEIGHT:0.09", ";HEIGHT:0.08")
            .replace("G1 Z.29", "G1 Z.28")
            .replace("Z.69", "Z.68")
            .replace("X3 Y3 E.09", "X3 Y3 E.08")
            .replace("X5 Y5 E.09", "X5 Y5 E.08");
        assert_eq!(out, want);
        assert_eq!((s.layers, s.layers_changed, s.moves_kept), (2, 1, 1));
        let (again, s2) = regrade_bytes(out.as_bytes(), &opts(0.04)).unwrap();
        assert_eq!(String::from_utf8(again).unwrap(), out, "idempotent");
        assert_eq!(s2.lines_changed, 0);
    }

    #[test]
    fn absolute_e_is_reaccumulated() {
        let g =
            "M82\nG92 E0\nG1 Z0.2\nG1 X1 E1\nG1 Z0.3\nG1 X2 E1.1\nG1 E0.1\nG1 E1.1\nG1 X3 E1.2\n";
        let (out, _) = regrade_bytes(g.as_bytes(), &opts(0.04)).unwrap();
        let out = String::from_utf8(out).unwrap();
        // 0.3 -> 0.32: height 0.1 -> 0.12, ratio 1.2; the retraction keeps its -1.
        assert!(
            out.contains("G1 Z0.32\nG1 X2 E1.12\nG1 E0.12\nG1 E1.12\nG1 X3 E1.24\n"),
            "{out}"
        );
    }

    #[test]
    fn checksums_are_recomputed() {
        let body = "N3 G1 Z0.3 ";
        let sum = lexer::checksum(body.trim_end().as_bytes());
        let g = format!(
            "M83\nG1 Z0.2\nG1 X1 E1\n{}*{sum}\nG1 X2 E1\n",
            body.trim_end()
        );
        let (out, _) = regrade_bytes(g.as_bytes(), &opts(0.04)).unwrap();
        let out = String::from_utf8(out).unwrap();
        let line = out.lines().nth(3).unwrap();
        let (pre, cs) = line.split_once('*').unwrap();
        assert_eq!(pre, "N3 G1 Z0.32");
        assert_eq!(cs.parse::<u8>().unwrap(), lexer::checksum(pre.as_bytes()));
    }

    #[test]
    fn bad_inputs() {
        assert!(matches!(
            regrade_bytes(b"GCDE\x01\0\0\0", &opts(0.04)),
            Err(GcodeError::Binary)
        ));
        assert!(matches!(
            regrade_bytes(b"", &opts(0.04)),
            Err(GcodeError::Empty)
        ));
        assert!(matches!(
            regrade_bytes(b"G28\nG1 Z5\n", &opts(0.04)),
            Err(GcodeError::NoLayers { .. })
        ));
        assert!(matches!(
            regrade_bytes(PRUSA.as_bytes(), &opts(-1.0)),
            Err(GcodeError::BadStep { .. })
        ));
        assert!(matches!(
            regrade_bytes(PRUSA.as_bytes(), &opts(0.1)),
            Err(GcodeError::StepTooLarge { .. })
        ));
        assert!(matches!(
            regrade_bytes(PRUSA.as_bytes(), &opts(0.0)),
            Err(GcodeError::NoStep)
        ));
        assert!(matches!(
            regrade_bytes(b"G20\nG1 Z1\nG1 X1 E1\n", &opts(0.04)),
            Err(GcodeError::Inches { line: 1 })
        ));
        let long = format!("M83\nG1 Z0.2\nG1 X1 E1\n;{}\n", "x".repeat(MAX_LINE + 1));
        assert!(matches!(
            regrade_bytes(long.as_bytes(), &opts(0.04)),
            Err(GcodeError::LineTooLong { line: 4 })
        ));
    }

    #[test]
    fn invalid_utf8_and_crlf_pass_through() {
        let g = b"M83\r\n;\xff\xfe name\r\nG1 Z0.3\r\nG1 X1 E1\r\n";
        let (out, _) = regrade_bytes(g, &opts(0.04)).unwrap();
        assert_eq!(
            out,
            b"M83\r\n;\xff\xfe name\r\nG1 Z0.32\r\nG1 X1 E1.06667\r\n"
        );
    }

    #[test]
    fn file_step_from_config_block() {
        let g = format!("{PRUSA}; z_step = 0.04\n");
        let (_, s) = regrade_bytes(g.as_bytes(), &opts(0.0)).unwrap();
        assert_eq!(s.z_step, 0.04);
    }

    #[test]
    fn fast_paths_agree_with_the_lexer() {
        // A trailing comment sends every line through the full lexer; the
        // results must match the fast path's line for line.
        let fast = "M83\n;LAYER_CHANGE\n;HEIGHT:0.2\nG1 Z.2\nG1 X1 Y1 E.5\nG1 X2 Y1 E-.8\nG1 X3 Y1 F1200\nG1 E.8\nG1 X4 Y2 E.25\n;LAYER_CHANGE\n;HEIGHT:0.09\nG1 Z.29\nG1 X1 Y1 E.09\nG1 X2 Y2 E-.8\nG1 X3 Y3 E.09\nM82\nG92 E0\nG1 X4 Y4 E.09\nG1 X5 Y5 E.18\n";
        let slow: String = fast
            .lines()
            .map(|l| {
                if l.starts_with("G1 ") {
                    format!("{l} ;c\n")
                } else {
                    format!("{l}\n")
                }
            })
            .collect();
        let (a, sa) = regrade_bytes(fast.as_bytes(), &opts(0.04)).unwrap();
        let (b, sb) = regrade_bytes(slow.as_bytes(), &opts(0.04)).unwrap();
        let b: String = String::from_utf8(b)
            .unwrap()
            .lines()
            .map(|l| format!("{}\n", l.trim_end_matches(" ;c")))
            .collect();
        assert_eq!(String::from_utf8(a).unwrap(), b);
        assert!(
            (sa.e_before - sb.e_before).abs() < 1e-12 && (sa.e_after - sb.e_after).abs() < 1e-12
        );
        assert_eq!(sa.moves_scaled, sb.moves_scaled);
        assert!(sa.moves_scaled >= 4);
    }

    #[test]
    fn plain_g1_classification() {
        assert_eq!(
            regrade::plain_g1(b"G1 X1 Y2 E.5 F300"),
            Some((Some(9), true))
        );
        assert_eq!(regrade::plain_g1(b"G1 F300"), Some((None, false)));
        for l in [
            &b"G1 X1 Z2"[..],
            b"G1 X1 ;c",
            b"G1 x1 e1",
            b"N1 G1 X1*3",
            b"G1 (c) X1",
            b"G0 X1",
            b"G1 X1 E1 E2",
        ] {
            assert_eq!(regrade::plain_g1(l), None, "{}", String::from_utf8_lossy(l));
        }
    }

    #[test]
    fn the_walk_classifies_as_plain_g1_does() {
        let lines: [&[u8]; 15] = [
            b"G1 X1 Y2 E.5 F300",
            b"G1 X65.079 Y84.259 E.0046",
            b"G1 F300",
            b"G1 E-.8 F2100",
            b"G1 X1 Z2",
            b"G1 X1 ;c",
            b"G1 x1 e1",
            b"G1 (c) X1",
            b"G1 X1 E1*3",
            b"G1 X1\tE1.25\t",
            b"G1 X1 \xc3\xa9 E2",
            b"G1 X123456789012.345678 Y-0.000001 E+12345678901234567",
            b"G1 X1 E2\r",
            b"G1 X1 E1 E2",
            b"G1 ",
        ];
        for l in lines {
            let want = regrade::plain_g1(l);
            for end in [&b""[..], b"\n", b"\nG1 Z5\n"] {
                let block = [l, end].concat();
                let got = regrade::walk_g1(&block, 0);
                let next = if end.is_empty() { l.len() } else { l.len() + 1 };
                assert_eq!(
                    got,
                    want.map(|(e, xy)| (next, e, xy)),
                    "{}",
                    String::from_utf8_lossy(l)
                );
            }
        }
    }

    #[test]
    fn inert_commands() {
        for l in ["M204 P800", "M106 S255 ; fan", "T0", "M73 P5 R10", "M8"] {
            assert!(lexer::inert_command(l.as_bytes()), "{l}");
        }
        for l in [
            "M82",
            "M83 ; relative",
            "M622.1 S1",
            "m204 P800",
            " M204",
            "N1 M204*5",
            "MX",
            "G92 E0",
            "M",
        ] {
            assert!(!lexer::inert_command(l.as_bytes()), "{l}");
        }
    }

    #[test]
    fn layers_report() {
        let l = gcode_layers(PRUSA.as_bytes()).unwrap();
        assert_eq!(l.len(), 2);
        assert_eq!(
            (l[1].top, l[1].stated_height, l[1].line),
            (0.29, Some(0.09), 8)
        );
    }
}
