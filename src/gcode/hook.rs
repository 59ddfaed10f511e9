//! Running as a slicer's post-processing script (PrusaSlicer, SuperSlicer,
//! OrcaSlicer, BambuStudio): the G-code path is the last argument, the file
//! must change in place, every setting arrives as `SLIC3R_<KEY>`, and stderr
//! is what the slicer shows on failure. Also the atomic write every in-place
//! edit goes through.

use std::fs::{self, File, OpenOptions};
use std::io::BufWriter;
use std::path::Path;

use super::{EModeRule, GcodeError, RegradeOptions};

/// The `SLIC3R_*` variables varilayer reads.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct HookEnv {
    /// `SLIC3R_Z_STEP` (SuperSlicer's printer option, mm).
    pub z_step: Option<String>,
    /// `SLIC3R_Z_OFFSET` (mm; the lattice origin).
    pub z_offset: Option<String>,
    /// `SLIC3R_USE_RELATIVE_E_DISTANCES` (`0`/`1`).
    pub relative_e: Option<String>,
    /// `SLIC3R_GCODE_FLAVOR` (`smoothie` changes the G90/G91 rule for E).
    pub gcode_flavor: Option<String>,
    /// `SLIC3R_PP_HOST` (`File`, `PrusaLink`, `OctoPrint`, …): set only when a slicer runs us.
    pub pp_host: Option<String>,
    /// `SLIC3R_PP_OUTPUT_NAME`: the final name of the exported file.
    pub pp_output_name: Option<String>,
}

impl HookEnv {
    /// Reads the variables through `get` (the process environment in the binary).
    pub fn from_fn(get: impl Fn(&str) -> Option<String>) -> Self {
        HookEnv {
            z_step: get("SLIC3R_Z_STEP"),
            z_offset: get("SLIC3R_Z_OFFSET"),
            relative_e: get("SLIC3R_USE_RELATIVE_E_DISTANCES"),
            gcode_flavor: get("SLIC3R_GCODE_FLAVOR"),
            pp_host: get("SLIC3R_PP_HOST"),
            pp_output_name: get("SLIC3R_PP_OUTPUT_NAME"),
        }
    }

    /// Reads the process environment.
    pub fn from_process() -> Self {
        Self::from_fn(|k| std::env::var(k).ok())
    }
}

/// Whether a Slic3r-family slicer runs us (it sets `SLIC3R_PP_HOST` and
/// `SLIC3R_PP_OUTPUT_NAME` only for post-processing scripts).
pub fn is_hook_run(env: &HookEnv) -> bool {
    env.pp_host.is_some() || env.pp_output_name.is_some()
}

fn number(var: &'static str, v: &Option<String>) -> Result<Option<f64>, GcodeError> {
    v.as_deref()
        .map(|s| {
            s.trim()
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| GcodeError::Env {
                    var,
                    value: s.to_string(),
                    expected: "a number (mm)",
                })
        })
        .transpose()
}

/// Combines command-line choices (which win) with the environment.
/// `cli_step` of `None` falls back to `SLIC3R_Z_STEP`, then to the file's own
/// `; z_step =`.
pub fn options_from_env(
    env: &HookEnv,
    cli_step: Option<f64>,
    cli_offset: Option<f64>,
) -> Result<RegradeOptions, GcodeError> {
    let z_step = match cli_step {
        Some(s) => s,
        None => number("SLIC3R_Z_STEP", &env.z_step)?.unwrap_or(0.0),
    };
    let z_offset = match cli_offset {
        Some(o) => Some(o),
        None => number("SLIC3R_Z_OFFSET", &env.z_offset)?,
    };
    let relative_e = match env.relative_e.as_deref().map(str::trim) {
        None => None,
        Some("1" | "true") => Some(true),
        Some("0" | "false") => Some(false),
        Some(other) => {
            return Err(GcodeError::Env {
                var: "SLIC3R_USE_RELATIVE_E_DISTANCES",
                value: other.to_string(),
                expected: "0 or 1",
            })
        }
    };
    let e_mode_rule = match env.gcode_flavor.as_deref().map(str::trim) {
        Some("smoothie") => EModeRule::Smoothie,
        _ => EModeRule::Marlin,
    };
    Ok(RegradeOptions {
        z_step,
        z_offset,
        relative_e,
        e_mode_rule,
    })
}

/// Writes `output` through a temporary file in its own directory and a
/// rename, so a reader (or the slicer) never sees a half-written file and the
/// old file survives any failure. The new file gets the permissions of the
/// file it replaces (or of `like`). A read-only `output` is refused rather
/// than silently replaced.
pub fn write_atomically(
    output: &Path,
    like: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> Result<(), GcodeError>,
) -> Result<(), GcodeError> {
    let io = |source| GcodeError::Io {
        path: output.to_path_buf(),
        source,
    };
    let old = fs::metadata(output).ok();
    if old.as_ref().is_some_and(|m| m.permissions().readonly()) {
        return Err(GcodeError::ReadOnly {
            path: output.to_path_buf(),
        });
    }
    let dir = output
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = output
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.varilayer-{}.tmp", std::process::id()));
    let file = OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&tmp)
        .map_err(io)?;
    let result = (|| {
        let mut w = BufWriter::with_capacity(1 << 16, file);
        write(&mut w)?;
        let file = w.into_inner().map_err(|e| io(e.into_error()))?;
        if let Some(m) = old.or_else(|| fs::metadata(like).ok()) {
            file.set_permissions(m.permissions()).map_err(io)?;
        }
        // No fsync: the rename is atomic for every reader (the slicer copies the
        // file right after), as with `sed -i` and the slicers' own G-code
        // export; fsync doubled the wall time of a 50 MB regrade.
        drop(file);
        fs::rename(&tmp, output).map_err(io)
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn env(pairs: &[(&str, &str)]) -> HookEnv {
        HookEnv::from_fn(|k| {
            pairs
                .iter()
                .find(|(n, _)| *n == k)
                .map(|(_, v)| v.to_string())
        })
    }

    #[test]
    fn cli_wins_then_env() {
        let e = env(&[
            ("SLIC3R_Z_STEP", "0.005"),
            ("SLIC3R_Z_OFFSET", "0.1"),
            ("SLIC3R_PP_HOST", "File"),
        ]);
        assert!(is_hook_run(&e));
        let o = options_from_env(&e, Some(0.04), None).unwrap();
        assert_eq!((o.z_step, o.z_offset), (0.04, Some(0.1)));
        let o = options_from_env(&e, None, Some(0.0)).unwrap();
        assert_eq!((o.z_step, o.z_offset), (0.005, Some(0.0)));
        assert!(!is_hook_run(&env(&[])));
    }

    #[test]
    fn bad_env_values_are_named() {
        let e = env(&[("SLIC3R_Z_OFFSET", "abc")]);
        let err = options_from_env(&e, Some(0.04), None)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("SLIC3R_Z_OFFSET") && err.contains("abc"),
            "{err}"
        );
        let e = env(&[("SLIC3R_USE_RELATIVE_E_DISTANCES", "maybe")]);
        assert!(options_from_env(&e, Some(0.04), None).is_err());
        let e = env(&[
            ("SLIC3R_USE_RELATIVE_E_DISTANCES", "1"),
            ("SLIC3R_GCODE_FLAVOR", "smoothie"),
        ]);
        let o = options_from_env(&e, Some(0.04), None).unwrap();
        assert_eq!(
            (o.relative_e, o.e_mode_rule),
            (Some(true), EModeRule::Smoothie)
        );
    }

    #[test]
    fn atomic_write_keeps_original_on_failure() {
        let dir = std::env::temp_dir().join(format!("varilayer-hook-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let p = dir.join("x.gcode.pp");
        fs::write(&p, "old").unwrap();
        let r = write_atomically(&p, &p, |w| {
            w.write_all(b"half").unwrap();
            Err(GcodeError::Empty)
        });
        assert!(r.is_err());
        assert_eq!(fs::read_to_string(&p).unwrap(), "old");
        assert_eq!(fs::read_dir(&dir).unwrap().count(), 1, "temp file removed");
        write_atomically(&p, &p, |w| {
            w.write_all(b"new").map_err(|_| GcodeError::Empty)
        })
        .unwrap();
        assert_eq!(fs::read_to_string(&p).unwrap(), "new");
        fs::remove_dir_all(&dir).unwrap();
    }
}
