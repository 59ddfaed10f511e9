//! User edits of the height curve (paper section VI, Fig. 9): what each does
//! to a height, and how they are written on the command line and in a JSON
//! edits file.
//!
//! ## Command-line syntax
//! ```text
//! quadratic:z=12.5,r=3,h=0.1      centre z, radius r, target height h (mm)
//! linear:from=20,to=25,h=0.28     every z in [from, to) set to h (mm)
//! gaussian:z=12.5,sigma=1,h=0.1   centre z, standard deviation sigma, target h (mm)
//! ```
//! Keys may come in any order; each is required once. [`Edit`]'s `Display`
//! writes the same syntax, so a printed edit parses back to itself.
//!
//! ## Edits file
//! JSON, either a list or an object with an `edits` list, each entry tagged by
//! `kind`:
//! ```json
//! {"edits": [{"kind": "quadratic", "z": 12.5, "r": 3, "h": 0.1},
//!            {"kind": "linear", "from": 20, "to": 25, "h": 0.28},
//!            {"kind": "gaussian", "z": 5, "sigma": 1, "h": 0.2}]}
//! ```

use std::fmt;
use std::path::{Path, PathBuf};

use crate::numbers::trimmed;
use serde::{Deserialize, Serialize};

/// A user edit of the height curve (paper section VI, Fig. 9).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Edit {
    /// Quadratic modifier (left-drag): `h_i += (t − h_i)·max(0, 1 − ((z_i − z)/r)²)`.
    Quadratic {
        /// Centre z, mm.
        z: f64,
        /// Radius r, mm.
        r: f64,
        /// Target height t, mm.
        h: f64,
    },
    /// Linear modifier (right-drag): every point in `[from, to)` set to `h`.
    Linear {
        /// Range start z, mm.
        from: f64,
        /// Range end z (exclusive), mm.
        to: f64,
        /// Target height, mm.
        h: f64,
    },
    /// Gaussian modifier (the paper's future work): `h_i += (t − h_i)·w`, with
    /// `w = (e^(−u²/2) − e^(−9/2)) / (1 − e^(−9/2))`, `u = (z_i − z)/σ`, for
    /// `|u| < 3` (cut at 3σ, rescaled to reach 0 there), else 0.
    Gaussian {
        /// Centre z, mm.
        z: f64,
        /// Standard deviation σ, mm.
        sigma: f64,
        /// Target height t, mm.
        h: f64,
    },
}

/// A bad edit, on the command line or in a file.
#[derive(Debug, thiserror::Error)]
pub enum EditError {
    /// A command-line edit that does not parse.
    #[error("edit `{text}`: {reason}; write e.g. quadratic:z=12.5,r=3,h=0.1, linear:from=20,to=25,h=0.28 or gaussian:z=12.5,sigma=1,h=0.1")]
    Syntax {
        /// The text as given.
        text: String,
        /// What is wrong with it.
        reason: String,
    },
    /// An edits file that is not valid JSON of the expected shape.
    #[error("{}: line {line}, column {column}: {msg}; expected a list of {{\"kind\": \"quadratic\", \"z\", \"r\", \"h\"}} or {{\"kind\": \"linear\", \"from\", \"to\", \"h\"}} objects", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// The parser's message.
        msg: String,
    },
    /// An entry of an edits file with bad values.
    #[error("{}: edit {index} ({edit}): {reason}", path.display())]
    Entry {
        /// The file.
        path: PathBuf,
        /// 1-based position of the entry.
        index: usize,
        /// The entry, in command-line syntax.
        edit: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The file cannot be read.
    #[error("{}: cannot read the edits file: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

impl Edit {
    /// The target height `t`.
    pub fn target(&self) -> f64 {
        match *self {
            Edit::Quadratic { h, .. } | Edit::Linear { h, .. } | Edit::Gaussian { h, .. } => h,
        }
    }

    /// The z range outside which the edit changes nothing: `(z − r, z + r)`,
    /// `[from, to)` or `(z − 3σ, z + 3σ)`.
    pub fn range(&self) -> (f64, f64) {
        match *self {
            Edit::Quadratic { z, r, .. } => (z - r, z + r),
            Edit::Gaussian { z, sigma, .. } => (z - GAUSS_CUT * sigma, z + GAUSS_CUT * sigma),
            Edit::Linear { from, to, .. } => (from, to),
        }
    }

    /// The edit's weight `w(z)` ∈ [0, 1] and its derivative: the quadratic
    /// falloff `max(0, 1 − ((z − z_c)/r)²)`, 1 inside `[from, to)`, or the
    /// Gaussian cut at 3σ (see [`Edit::Gaussian`]).
    pub fn weight_with_deriv(&self, at: f64) -> (f64, f64) {
        match *self {
            Edit::Quadratic { z, r, .. } => {
                let u = (at - z) / r;
                if u.abs() < 1.0 {
                    (1.0 - u * u, -2.0 * u / r)
                } else {
                    (0.0, 0.0)
                }
            }
            Edit::Linear { from, to, .. } => {
                if at >= from && at < to {
                    (1.0, 0.0)
                } else {
                    (0.0, 0.0)
                }
            }
            Edit::Gaussian { z, sigma, .. } => {
                let u = (at - z) / sigma;
                if u.abs() < GAUSS_CUT {
                    let floor = (-0.5 * GAUSS_CUT * GAUSS_CUT).exp();
                    let g = (-0.5 * u * u).exp();
                    let scale = 1.0 / (1.0 - floor);
                    ((g - floor) * scale, -u / sigma * g * scale)
                } else {
                    (0.0, 0.0)
                }
            }
        }
    }

    /// The height `h` at `z` after this edit: `h + (t − h)·w(z)`. Exactly `h`
    /// outside [`range`](Self::range).
    pub fn apply(&self, h: f64, z: f64) -> f64 {
        let (w, _) = self.weight_with_deriv(z);
        if w == 0.0 {
            h
        } else {
            h + (self.target() - h) * w
        }
    }

    /// Checks the numbers: finite, positive target, radius and σ, `from < to`.
    pub fn validate(&self) -> Result<(), String> {
        let finite = |x: f64, what: &str| {
            if x.is_finite() {
                Ok(())
            } else {
                Err(format!("{what} = {x} is not a number of mm"))
            }
        };
        match *self {
            Edit::Quadratic { z, r, h } => {
                finite(z, "z")?;
                if !(r > 0.0 && r.is_finite()) {
                    return Err(format!("radius r = {r} must be a positive number of mm"));
                }
                positive_height(h)
            }
            Edit::Gaussian { z, sigma, h } => {
                finite(z, "z")?;
                if !(sigma > 0.0 && sigma.is_finite()) {
                    return Err(format!("sigma = {sigma} must be a positive number of mm"));
                }
                positive_height(h)
            }
            Edit::Linear { from, to, h } => {
                finite(from, "from")?;
                finite(to, "to")?;
                if from >= to {
                    return Err(format!("from = {from} must be below to = {to}"));
                }
                positive_height(h)
            }
        }
    }
}

/// Where the Gaussian edit is cut, in standard deviations.
const GAUSS_CUT: f64 = 3.0;

fn positive_height(h: f64) -> Result<(), String> {
    if h > 0.0 && h.is_finite() {
        Ok(())
    } else {
        Err(format!(
            "target height h = {h} must be a positive number of mm"
        ))
    }
}

impl fmt::Display for Edit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let n = |x: f64| trimmed(x, 6);
        match *self {
            Edit::Quadratic { z, r, h } => write!(f, "quadratic:z={},r={},h={}", n(z), n(r), n(h)),
            Edit::Linear { from, to, h } => {
                write!(f, "linear:from={},to={},h={}", n(from), n(to), n(h))
            }
            Edit::Gaussian { z, sigma, h } => {
                write!(f, "gaussian:z={},sigma={},h={}", n(z), n(sigma), n(h))
            }
        }
    }
}

impl std::str::FromStr for Edit {
    type Err = EditError;
    fn from_str(s: &str) -> Result<Edit, EditError> {
        parse_edit(s)
    }
}

/// Parses one command-line edit (syntax in the module docs) and validates it.
pub fn parse_edit(text: &str) -> Result<Edit, EditError> {
    let err = |reason: String| EditError::Syntax {
        text: text.to_string(),
        reason,
    };
    let (kind, rest) = text
        .trim()
        .split_once(':')
        .ok_or_else(|| err("missing `kind:` before the values".into()))?;
    let keys: &[&str] = match kind.trim() {
        "quadratic" => &["z", "r", "h"],
        "linear" => &["from", "to", "h"],
        "gaussian" => &["z", "sigma", "h"],
        k => {
            return Err(err(format!(
                "unknown kind `{k}` (use quadratic, linear or gaussian)"
            )))
        }
    };
    let mut vals: [Option<f64>; 3] = [None; 3];
    for part in rest.split(',') {
        let (k, v) = part
            .split_once('=')
            .ok_or_else(|| err(format!("`{part}` is not key=value")))?;
        let (k, v) = (k.trim(), v.trim());
        let slot = keys.iter().position(|&want| want == k).ok_or_else(|| {
            err(format!(
                "unknown key `{k}` (a {kind} edit takes {})",
                keys.join(", ")
            ))
        })?;
        if vals[slot].is_some() {
            return Err(err(format!("key `{k}` given twice")));
        }
        let x: f64 = v
            .parse()
            .map_err(|_| err(format!("`{v}` (for {k}) is not a number")))?;
        vals[slot] = Some(x);
    }
    let get = |i: usize| vals[i].ok_or_else(|| err(format!("missing key `{}`", keys[i])));
    let e = if kind.trim() == "quadratic" {
        Edit::Quadratic {
            z: get(0)?,
            r: get(1)?,
            h: get(2)?,
        }
    } else if kind.trim() == "gaussian" {
        Edit::Gaussian {
            z: get(0)?,
            sigma: get(1)?,
            h: get(2)?,
        }
    } else {
        Edit::Linear {
            from: get(0)?,
            to: get(1)?,
            h: get(2)?,
        }
    };
    e.validate().map_err(err)?;
    Ok(e)
}

/// Parses the text of an edits file (shape in the module docs); `path` only
/// names the file in errors.
pub fn parse_edits_json(text: &str, path: &Path) -> Result<Vec<Edit>, EditError> {
    #[derive(serde::Deserialize)]
    #[serde(untagged)]
    enum File {
        List(Vec<Edit>),
        Object { edits: Vec<Edit> },
    }
    let edits = match serde_json::from_str::<File>(text) {
        Ok(File::List(e)) | Ok(File::Object { edits: e }) => e,
        Err(e) => {
            // Untagged enums hide the inner error; retry as a plain list for a
            // message that points at the bad entry.
            let inner = serde_json::from_str::<Vec<Edit>>(text).err().unwrap_or(e);
            return Err(EditError::Json {
                path: path.to_path_buf(),
                line: inner.line(),
                column: inner.column(),
                msg: inner.to_string(),
            });
        }
    };
    for (i, e) in edits.iter().enumerate() {
        e.validate().map_err(|reason| EditError::Entry {
            path: path.to_path_buf(),
            index: i + 1,
            edit: e.to_string(),
            reason,
        })?;
    }
    Ok(edits)
}

/// Reads and parses an edits file.
pub fn read_edits_file(path: &Path) -> Result<Vec<Edit>, EditError> {
    let text = std::fs::read_to_string(path).map_err(|source| EditError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_edits_json(&text, path)
}

/// Applies edits in order to interpolation points' values, `(z_i, h_i)`,
/// positions untouched.
pub fn apply_to_points(points: &[(f64, f64)], edits: &[Edit]) -> Vec<(f64, f64)> {
    points
        .iter()
        .map(|&(z, h)| (z, edits.iter().fold(h, |h, e| e.apply(h, z))))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_prints_both_kinds() {
        let q = parse_edit("quadratic:z=12.5,r=3,h=0.1").unwrap();
        assert_eq!(
            q,
            Edit::Quadratic {
                z: 12.5,
                r: 3.0,
                h: 0.1
            }
        );
        let l = parse_edit(" linear:h=0.28, to=25 ,from=20").unwrap();
        assert_eq!(
            l,
            Edit::Linear {
                from: 20.0,
                to: 25.0,
                h: 0.28
            }
        );
        for e in [q, l] {
            assert_eq!(parse_edit(&e.to_string()).unwrap(), e);
        }
        assert_eq!(q.to_string(), "quadratic:z=12.5,r=3,h=0.1");
    }

    #[test]
    fn rejects_bad_edits_with_the_reason() {
        for (text, why) in [
            ("quadratic z=1,r=2,h=0.1", "missing `kind:`"),
            ("cubic:z=1,r=2,h=0.1", "unknown kind"),
            ("quadratic:z=1,r=2", "missing key `h`"),
            ("quadratic:z=1,r=2,h=0.1,z=3", "given twice"),
            ("quadratic:z=1,r=0,h=0.1", "radius"),
            ("quadratic:z=1,r=2,h=abc", "not a number"),
            ("linear:from=5,to=4,h=0.1", "below"),
            ("linear:from=5,to=6,h=-1", "positive"),
            ("linear:from=5,to=6,x=1", "unknown key `x`"),
        ] {
            let e = parse_edit(text).unwrap_err().to_string();
            assert!(e.contains(why), "{text}: {e}");
            assert!(e.contains(text.trim()), "{e}");
        }
    }

    #[test]
    fn json_file_shapes_and_errors() {
        let p = Path::new("edits.json");
        let a = parse_edits_json(r#"[{"kind":"quadratic","z":1,"r":2,"h":0.1}]"#, p).unwrap();
        let b = parse_edits_json(
            r#"{"edits":[{"kind":"quadratic","z":1,"r":2,"h":0.1},{"kind":"linear","from":3,"to":4,"h":0.2}]}"#,
            p,
        )
        .unwrap();
        assert_eq!(a[0], b[0]);
        assert_eq!(b.len(), 2);
        let e = parse_edits_json("[\n{\"kind\":\"quadratic\",\"z\":1}\n]", p).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.starts_with("edits.json: line 3") && msg.contains("missing field `r`"),
            "{msg}"
        );
        let e = parse_edits_json(r#"[{"kind":"linear","from":3,"to":1,"h":0.2}]"#, p).unwrap_err();
        assert!(
            e.to_string().contains("edit 1 (linear:from=3,to=1,h=0.2)"),
            "{e}"
        );
    }

    #[test]
    fn formulas_of_the_issue() {
        let q = Edit::Quadratic {
            z: 10.0,
            r: 2.0,
            h: 0.1,
        };
        // h_i + (t − h_i)·max(0, 1 − ((z_i − z)/r)²)
        assert_eq!(q.apply(0.3, 10.0), 0.1);
        assert!((q.apply(0.3, 11.0) - (0.3 + (0.1 - 0.3) * 0.75)).abs() < 1e-15);
        assert_eq!(q.apply(0.3, 12.0), 0.3);
        assert_eq!(q.apply(0.3, 7.9), 0.3);
        let l = Edit::Linear {
            from: 20.0,
            to: 25.0,
            h: 0.28,
        };
        assert_eq!(l.apply(0.1, 20.0), 0.28);
        assert_eq!(l.apply(0.1, 24.999), 0.28);
        assert_eq!(l.apply(0.1, 25.0), 0.1);
        let pts = apply_to_points(&[(19.0, 0.1), (21.0, 0.1), (10.0, 0.2)], &[l, q]);
        assert_eq!(pts, vec![(19.0, 0.1), (21.0, 0.28), (10.0, 0.1)]);
    }

    #[test]
    fn gaussian_edit_parses_and_has_its_analytic_weight() {
        let g = parse_edit("gaussian:z=10,sigma=2,h=0.1").unwrap();
        assert_eq!(
            g,
            Edit::Gaussian {
                z: 10.0,
                sigma: 2.0,
                h: 0.1
            }
        );
        assert_eq!(parse_edit(&g.to_string()).unwrap(), g);
        assert_eq!(g.range(), (4.0, 16.0));
        let floor = (-4.5f64).exp();
        // Full weight at the centre, zero from 3σ on.
        assert!((g.apply(0.3, 10.0) - 0.1).abs() < 1e-15);
        assert_eq!(g.apply(0.3, 16.0), 0.3);
        assert_eq!(g.apply(0.3, 3.0), 0.3);
        // One σ away: w = (e^(−1/2) − e^(−9/2)) / (1 − e^(−9/2)).
        let w1 = ((-0.5f64).exp() - floor) / (1.0 - floor);
        assert!((g.apply(0.3, 12.0) - (0.3 + (0.1 - 0.3) * w1)).abs() < 1e-15);
        assert!((g.apply(0.3, 8.0) - g.apply(0.3, 12.0)).abs() < 1e-15);
        // The derivative is the analytic one: dw/dz = −u/σ · e^(−u²/2) / (1 − e^(−9/2)).
        let (_, dw) = g.weight_with_deriv(12.0);
        assert!((dw - (-0.5 * (-0.5f64).exp() / (1.0 - floor))).abs() < 1e-15);
        // And it agrees with a central difference.
        let (a, _) = g.weight_with_deriv(12.0 - 1e-6);
        let (b, _) = g.weight_with_deriv(12.0 + 1e-6);
        assert!(((b - a) / 2e-6 - dw).abs() < 1e-8);
        for (text, why) in [
            ("gaussian:z=1,sigma=0,h=0.1", "sigma"),
            ("gaussian:z=1,r=1,h=0.1", "unknown key `r`"),
            ("gaussian:z=1,sigma=1", "missing key `h`"),
        ] {
            let e = parse_edit(text).unwrap_err().to_string();
            assert!(e.contains(why), "{text}: {e}");
        }
        let j = parse_edits_json(
            r#"[{"kind":"gaussian","z":5,"sigma":1,"h":0.2}]"#,
            Path::new("e.json"),
        )
        .unwrap();
        assert_eq!(
            j,
            vec![Edit::Gaussian {
                z: 5.0,
                sigma: 1.0,
                h: 0.2
            }]
        );
    }
}
