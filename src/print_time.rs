//! A print-time model for a layer stack: how long a slicer's G-code for the
//! stack takes, from the mesh's cross-sections ([`crate::section`]) and the
//! print settings, so layers can be chosen by time (paper section VII: parts
//! with a large surface and little volume spend their time on perimeters).
//!
//! ## The model
//! A layer `[b, t]` (height `h`) has the section at its mid-height: contour
//! length `L`, area `A`. With `P` perimeters of width `w`:
//! - perimeters: `min(P·L, A/w)` mm of path (a thin wall is filled by its
//!   perimeters), the outer loop at the external speed, the rest at the
//!   perimeter speed;
//! - infill region `A_in = max(0, A − P·w·L)`, of which the part within the
//!   top (bottom) solid thickness `max(layers·h, min thickness)` of a top
//!   (bottom) surface is solid: `A(z) − min A over [z, z + T_top]`, less the
//!   perimeters' band `P·w·L` (on a slope the uncovered ring lies mostly under
//!   the perimeters), plus the same downwards, capped at `A_in`. Solid infill is `A_solid/w` mm of path,
//!   sparse infill `density · A_sparse / w`;
//! - every speed is capped by the max volumetric speed: `v ≤ MVS / (w·h)`, so
//!   thick layers may print slower per mm of height than their count suggests;
//! - acceleration: each straight infill line (about `π·A/L` long) starts and
//!   ends at rest: `v/a` extra seconds each; perimeter corners are ignored;
//! - loops shorter than [`SMALL_PERIMETER`] (holes, thin pins) get the
//!   small-perimeter speed, and every loop costs a travel and a retraction
//!   (loops counted every [`LOOP_STEP`] mm by [`crate::section::loop_stats`]);
//!   an infill region under `solid_infill_below_area` is solid (judged on the
//!   whole section: islands are not told apart);
//! - a layer faster than the minimum layer time is slowed to it (not below
//!   the minimum print speed);
//! - a fixed overhead per layer (layer change, retractions, travel to the
//!   next island).
//!
//! The time of a layer depends only on its bottom and top, so the time of a
//! stack is additive over its layers: [`crate::budget`]'s time-budget mode
//! relies on that. Sections come from a table sampled every
//! [`PROFILE_STEP`] mm and interpolated linearly.
//!
//! ```
//! use varilayer::print_time::{PrintModel, TimeProfile};
//! use varilayer::{shapes, stack::uniform_stack, SliceParams};
//! let mesh = shapes::cuboid(20.0, 20.0, 10.0);
//! let times = TimeProfile::new(&mesh, PrintModel::default(), 0.2);
//! let params = SliceParams::default();
//! let fine = times.stack_time(&uniform_stack(10.0, 0.1, &params));
//! let coarse = times.stack_time(&uniform_stack(10.0, 0.3, &params));
//! assert!(coarse < fine);
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::mesh::Mesh;
use crate::section::sections_at;
use crate::stack::LayerStack;
use crate::threemf::Settings;

/// Sampling step of the section table, mm.
pub const PROFILE_STEP: f64 = 0.02;

/// The print settings the time model uses. Speeds in mm/s, lengths in mm.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PrintModel {
    /// Number of perimeters (`perimeters`, Orca `wall_loops`).
    pub perimeters: f64,
    /// Extrusion width of perimeters and infill, mm.
    pub extrusion_width: f64,
    /// Inner perimeters (`perimeter_speed`, Orca `inner_wall_speed`).
    pub perimeter_speed: f64,
    /// Outer perimeter (`external_perimeter_speed`, Orca `outer_wall_speed`).
    pub external_perimeter_speed: f64,
    /// Sparse infill (`infill_speed`, Orca `sparse_infill_speed`).
    pub infill_speed: f64,
    /// Solid infill (`solid_infill_speed`, Orca `internal_solid_infill_speed`).
    pub solid_infill_speed: f64,
    /// Top solid infill (`top_solid_infill_speed`, Orca `top_surface_speed`).
    pub top_solid_infill_speed: f64,
    /// Travel (`travel_speed`).
    pub travel_speed: f64,
    /// First-layer speed (`first_layer_speed`, Orca `initial_layer_speed`).
    pub first_layer_speed: f64,
    /// Sparse infill density, 0..1 (`fill_density`, Orca `sparse_infill_density`).
    pub infill_density: f64,
    /// Top solid layers (`top_solid_layers`, Orca `top_shell_layers`).
    pub top_solid_layers: f64,
    /// Bottom solid layers (`bottom_solid_layers`, Orca `bottom_shell_layers`).
    pub bottom_solid_layers: f64,
    /// Least top shell thickness, mm (`top_solid_min_thickness`).
    pub top_min_thickness: f64,
    /// Least bottom shell thickness, mm (`bottom_solid_min_thickness`).
    pub bottom_min_thickness: f64,
    /// Max volumetric speed, mm³/s; 0 = none (`max_volumetric_speed`,
    /// `filament_max_volumetric_speed`, the smaller non-zero one).
    pub max_volumetric_speed: f64,
    /// Minimum layer time, s (`slowdown_below_layer_time`, Orca `slow_down_layer_time`); 0 = none.
    pub min_layer_time: f64,
    /// Slowest print speed the slowdown may use (`min_print_speed`, Orca `slow_down_min_speed`).
    pub min_print_speed: f64,
    /// Printing acceleration, mm/s²; 0 = instantaneous.
    pub acceleration: f64,
    /// Speed at a sharp corner, mm/s (`machine_max_jerk_x`): moves start and end there.
    pub jerk: f64,
    /// Length of the anchor joining each sparse infill line to the perimeter, mm
    /// (`infill_anchor`, capped by `infill_anchor_max`).
    pub infill_anchor: f64,
    /// Perimeters of a section whose whole contour is shorter than
    /// [`SMALL_PERIMETER`] (`small_perimeter_speed`; Orca `small_perimeter_speed`).
    pub small_perimeter_speed: f64,
    /// An infill region smaller than this is solid, mm² (`solid_infill_below_area`,
    /// Orca `minimum_sparse_infill_area`).
    pub solid_infill_below_area: f64,
    /// Seconds per loop of the section for the travel to it and a retraction
    /// (`2·retract_length/retract_speed + 10 mm/travel_speed`).
    pub loop_overhead: f64,
    /// Seconds per layer for layer change, retractions and travel.
    pub layer_overhead: f64,
}

/// PrusaSlicer's small-perimeter length: a loop of radius 6.5 mm, mm.
pub const SMALL_PERIMETER: f64 = 2.0 * std::f64::consts::PI * 6.5;

impl Default for PrintModel {
    /// PrusaSlicer 2.5's defaults for a 0.4 mm nozzle (FFF print profile
    /// defaults, Marlin 2 machine limits), with an overhead calibrated against
    /// its estimates (docs/print-time.md).
    fn default() -> Self {
        PrintModel {
            perimeters: 3.0,
            extrusion_width: 0.45,
            perimeter_speed: 60.0,
            external_perimeter_speed: 30.0,
            infill_speed: 80.0,
            solid_infill_speed: 20.0,
            top_solid_infill_speed: 15.0,
            travel_speed: 130.0,
            first_layer_speed: 30.0,
            infill_density: 0.2,
            top_solid_layers: 3.0,
            bottom_solid_layers: 3.0,
            top_min_thickness: 0.0,
            bottom_min_thickness: 0.0,
            max_volumetric_speed: 0.0,
            min_layer_time: 5.0,
            min_print_speed: 10.0,
            acceleration: 1500.0,
            jerk: 10.0,
            infill_anchor: 2.7,
            small_perimeter_speed: 15.0,
            solid_infill_below_area: 70.0,
            loop_overhead: 2.0 * 0.8 / 40.0 + 10.0 / 130.0,
            layer_overhead: 0.5,
        }
    }
}

/// Why print settings cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum PrintTimeError {
    /// The file cannot be read.
    #[error("{path}: cannot read the print settings: {source}")]
    Read {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A setting is present but not a number.
    #[error("{path}: line {line}: {key} = {value} is not a number; fix or remove it")]
    Value {
        /// The file.
        path: String,
        /// 1-based line.
        line: usize,
        /// The key.
        key: String,
        /// Its value.
        value: String,
    },
    /// A JSON config that does not parse.
    #[error("{path}: {reason}")]
    Json {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
}

/// The numeric keys [`PrintModel::from_settings`] reads, checked by [`read_print_settings`].
const NUMERIC_KEYS: &[&str] = &[
    "perimeters",
    "wall_loops",
    "perimeter_speed",
    "infill_speed",
    "travel_speed",
    "top_solid_layers",
    "bottom_solid_layers",
    "slowdown_below_layer_time",
    "min_print_speed",
    "nozzle_diameter",
];

/// Reads a slicer's exported config: PrusaSlicer/SuperSlicer `.ini`
/// (`key = value` lines, `#` comments; `; key = value` G-code-comment lines
/// too) or an Orca/Bambu JSON config.
pub fn read_print_settings(path: &Path) -> Result<Settings, PrintTimeError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| PrintTimeError::Read {
        path: name.clone(),
        source,
    })?;
    if text.trim_start().starts_with('{') {
        return crate::threemf::parse_json_config(&text, &name).map_err(|reason| {
            PrintTimeError::Json {
                path: name.clone(),
                reason,
            }
        });
    }
    let mut s = Settings {
        source: Some(name.clone()),
        ..Settings::default()
    };
    for (i, line) in text.lines().enumerate() {
        let line = line.trim_start();
        let line = line.strip_prefix(';').unwrap_or(line);
        if line.trim_start().starts_with('#') {
            if i == 0 {
                s.header = Some(line.trim_start_matches(['#', ' ']).trim().to_string());
            }
            continue;
        }
        let Some((k, v)) = line.split_once('=') else {
            continue;
        };
        let (k, v) = (k.trim(), v.trim());
        if NUMERIC_KEYS.contains(&k)
            && v.split(',')
                .any(|x| x.trim().trim_end_matches('%').parse::<f64>().is_err())
        {
            return Err(PrintTimeError::Value {
                path: name,
                line: i + 1,
                key: k.to_string(),
                value: v.to_string(),
            });
        }
        s.values.insert(k.to_string(), v.to_string());
    }
    Ok(s)
}

impl PrintModel {
    /// The model from a project's or an exported config's settings: each
    /// value the settings carry (PrusaSlicer/SuperSlicer or Orca/Bambu
    /// names), the defaults for the rest.
    pub fn from_settings(s: &Settings) -> PrintModel {
        let d = PrintModel::default();
        let num = |keys: &[&str]| -> Option<f64> {
            keys.iter().find_map(|k| {
                let v = s.get(k)?.split(',').next()?.trim();
                v.parse::<f64>().ok().filter(|x| x.is_finite())
            })
        };
        // A value or a percentage of `base`.
        let rel = |keys: &[&str], base: f64| -> Option<f64> {
            keys.iter().find_map(|k| {
                let v = s.get(k)?.split(',').next()?.trim();
                match v.strip_suffix('%') {
                    Some(p) => p.trim().parse::<f64>().ok().map(|p| p / 100.0 * base),
                    None => v.parse::<f64>().ok(),
                }
                .filter(|x| x.is_finite() && *x >= 0.0)
            })
        };
        let nozzle = num(&["nozzle_diameter"])
            .filter(|&n| n > 0.0)
            .unwrap_or(0.4);
        // PrusaSlicer's automatic width is 1.125 × nozzle; percentages are of the nozzle.
        let width = rel(
            &[
                "perimeter_extrusion_width",
                "inner_wall_line_width",
                "extrusion_width",
                "line_width",
            ],
            nozzle,
        )
        .filter(|&w| w > 0.0)
        .or_else(|| rel(&["extrusion_width", "line_width"], nozzle).filter(|&w| w > 0.0))
        .unwrap_or(1.125 * nozzle);
        let perimeter_speed = num(&["perimeter_speed", "inner_wall_speed"])
            .filter(|&v| v > 0.0)
            .unwrap_or(d.perimeter_speed);
        let infill_speed = num(&["infill_speed", "sparse_infill_speed"])
            .filter(|&v| v > 0.0)
            .unwrap_or(d.infill_speed);
        let solid_infill_speed = rel(
            &["solid_infill_speed", "internal_solid_infill_speed"],
            infill_speed,
        )
        .filter(|&v| v > 0.0)
        .unwrap_or(d.solid_infill_speed);
        let mvs = [
            num(&["max_volumetric_speed"]),
            num(&["filament_max_volumetric_speed"]),
        ]
        .into_iter()
        .flatten()
        .filter(|&v| v > 0.0)
        .fold(0.0, |a: f64, v| if a == 0.0 { v } else { a.min(v) });
        let density = s
            .get("fill_density")
            .or(s.get("sparse_infill_density"))
            .and_then(|v| {
                let v = v.trim();
                match v.strip_suffix('%') {
                    Some(p) => p.trim().parse::<f64>().ok().map(|p| p / 100.0),
                    None => v.parse::<f64>().ok(),
                }
            })
            .filter(|x| (0.0..=1.0).contains(x))
            .unwrap_or(d.infill_density);
        // PrusaSlicer uses the machine limits for its estimate unless told to ignore them.
        let limits_used = s
            .get("machine_limits_usage")
            .is_none_or(|u| u.trim() != "ignore");
        let acceleration = num(&["default_acceleration"])
            .filter(|&a| a > 0.0)
            .or(if limits_used {
                num(&["machine_max_acceleration_extruding"]).filter(|&a| a > 0.0)
            } else {
                None
            })
            .unwrap_or(d.acceleration);
        PrintModel {
            perimeters: num(&["perimeters", "wall_loops"])
                .filter(|&p| p >= 0.0)
                .unwrap_or(d.perimeters),
            extrusion_width: width,
            perimeter_speed,
            external_perimeter_speed: rel(
                &["external_perimeter_speed", "outer_wall_speed"],
                perimeter_speed,
            )
            .filter(|&v| v > 0.0)
            .unwrap_or(0.5 * perimeter_speed),
            infill_speed,
            solid_infill_speed,
            top_solid_infill_speed: rel(
                &["top_solid_infill_speed", "top_surface_speed"],
                solid_infill_speed,
            )
            .filter(|&v| v > 0.0)
            .unwrap_or(d.top_solid_infill_speed),
            travel_speed: num(&["travel_speed"])
                .filter(|&v| v > 0.0)
                .unwrap_or(d.travel_speed),
            first_layer_speed: rel(
                &["first_layer_speed", "initial_layer_speed"],
                perimeter_speed,
            )
            .filter(|&v| v > 0.0)
            .unwrap_or(d.first_layer_speed),
            infill_density: density,
            top_solid_layers: num(&["top_solid_layers", "top_shell_layers"])
                .filter(|&v| v >= 0.0)
                .unwrap_or(d.top_solid_layers),
            bottom_solid_layers: num(&["bottom_solid_layers", "bottom_shell_layers"])
                .filter(|&v| v >= 0.0)
                .unwrap_or(d.bottom_solid_layers),
            top_min_thickness: num(&["top_solid_min_thickness", "top_shell_thickness"])
                .filter(|&v| v >= 0.0)
                .unwrap_or(0.0),
            bottom_min_thickness: num(&["bottom_solid_min_thickness", "bottom_shell_thickness"])
                .filter(|&v| v >= 0.0)
                .unwrap_or(0.0),
            max_volumetric_speed: mvs,
            min_layer_time: num(&["slowdown_below_layer_time", "slow_down_layer_time"])
                .filter(|&v| v >= 0.0)
                .unwrap_or(d.min_layer_time),
            min_print_speed: num(&["min_print_speed", "slow_down_min_speed"])
                .filter(|&v| v > 0.0)
                .unwrap_or(d.min_print_speed),
            acceleration,
            jerk: if limits_used {
                num(&["machine_max_jerk_x"]).filter(|&j| j >= 0.0)
            } else {
                None
            }
            .unwrap_or(d.jerk),
            infill_anchor: rel(&["infill_anchor", "sparse_infill_anchor"], width)
                .map(|a| {
                    a.min(
                        num(&["infill_anchor_max", "sparse_infill_anchor_max"])
                            .unwrap_or(f64::INFINITY),
                    )
                })
                .unwrap_or(d.infill_anchor),
            small_perimeter_speed: rel(&["small_perimeter_speed"], perimeter_speed)
                .filter(|&v| v > 0.0)
                .unwrap_or(d.small_perimeter_speed),
            solid_infill_below_area: num(&[
                "solid_infill_below_area",
                "minimum_sparse_infill_area",
            ])
            .filter(|&v| v >= 0.0)
            .unwrap_or(d.solid_infill_below_area),
            loop_overhead: {
                let len = num(&["retract_length", "retraction_length"]).unwrap_or(0.8);
                let speed = num(&["retract_speed", "retraction_speed"])
                    .filter(|&v| v > 0.0)
                    .unwrap_or(40.0);
                let travel = num(&["travel_speed"])
                    .filter(|&v| v > 0.0)
                    .unwrap_or(d.travel_speed);
                2.0 * len / speed + 10.0 / travel
            },
            layer_overhead: d.layer_overhead,
        }
    }

    /// The time of a straight move of length `s` at speed `v` that starts and
    /// ends at the corner speed (trapezoidal profile; triangular when short).
    fn move_time(&self, s: f64, v: f64) -> f64 {
        let (a, j) = (self.acceleration, self.jerk.min(v));
        if a <= 0.0 {
            return s / v;
        }
        let ramp = (v * v - j * j) / a;
        if s >= ramp {
            s / v + (v - j) * (v - j) / (a * v)
        } else {
            2.0 * ((j * j + a * s).sqrt() - j) / a
        }
    }

    /// A speed capped by the max volumetric speed at layer height `h`.
    fn capped(&self, v: f64, h: f64) -> f64 {
        if self.max_volumetric_speed > 0.0 {
            v.min(self.max_volumetric_speed / (self.extrusion_width * h))
        } else {
            v
        }
    }
}

/// A mesh's sections tabulated for the time model: any layer's time in O(1).
#[derive(Clone, Debug)]
pub struct TimeProfile {
    /// The print settings.
    pub model: PrintModel,
    /// The object's height, mm.
    pub height: f64,
    /// The first layer's top, mm (printed at the first-layer speed).
    pub first_layer: f64,
    /// Contour length at `k·PROFILE_STEP`, mm.
    lengths: Vec<f64>,
    /// Area at `k·PROFILE_STEP`, mm²; `mins[j][k]` is the least area of the 2^j samples from k.
    mins: Vec<Vec<f64>>,
    /// Loops per section every [`LOOP_STEP`] mm, and the share of the contour
    /// in loops shorter than [`SMALL_PERIMETER`].
    loops: Vec<(f64, f64)>,
    /// Gaps the section sweep closed.
    pub closed_gaps: usize,
}

/// Sampling step of the loop counts, mm.
pub const LOOP_STEP: f64 = 0.2;

impl TimeProfile {
    /// Tabulates the mesh's sections.
    pub fn new(mesh: &Mesh, model: PrintModel, first_layer: f64) -> TimeProfile {
        let height = mesh.height();
        let n = (height / PROFILE_STEP).ceil() as usize + 1;
        // Samples just inside the solid at both ends, as a slicer's first and last layers see it.
        let zs: Vec<f64> = (0..n)
            .map(|k| (k as f64 * PROFILE_STEP).clamp(1e-4, (height - 1e-4).max(0.0)))
            .collect();
        let s = sections_at(mesh, &zs);
        let lengths = s.lengths();
        let mut mins = vec![s.areas()];
        let mut span = 1;
        while 2 * span <= n {
            let prev = mins.last().unwrap();
            let next: Vec<f64> = (0..=n - 2 * span)
                .map(|k| prev[k].min(prev[k + span]))
                .collect();
            mins.push(next);
            span *= 2;
        }
        let nl = (height / LOOP_STEP).ceil() as usize + 1;
        let zl: Vec<f64> = (0..nl)
            .map(|k| (k as f64 * LOOP_STEP).clamp(1e-4, (height - 1e-4).max(0.0)))
            .collect();
        let loops = crate::section::loop_stats(mesh, &zl, SMALL_PERIMETER)
            .iter()
            .zip(&zl)
            .map(|(l, &z)| {
                let total = Self::sample(&lengths, z);
                let share = if total > 0.0 {
                    (l.short_length / total).min(1.0)
                } else {
                    0.0
                };
                (l.loops as f64, share)
            })
            .collect();
        TimeProfile {
            model,
            height,
            first_layer,
            lengths,
            mins,
            loops,
            closed_gaps: s.closed_gaps,
        }
    }

    fn sample(v: &[f64], z: f64) -> f64 {
        let x = (z / PROFILE_STEP).clamp(0.0, (v.len() - 1) as f64);
        let k = (x.floor() as usize).min(v.len().saturating_sub(2));
        let f = x - k as f64;
        if v.len() < 2 {
            return v.first().copied().unwrap_or(0.0);
        }
        v[k] * (1.0 - f) + v[k + 1] * f
    }

    /// Contour length at `z`, mm.
    pub fn length_at(&self, z: f64) -> f64 {
        Self::sample(&self.lengths, z)
    }

    /// Area at `z`, mm².
    pub fn area_at(&self, z: f64) -> f64 {
        Self::sample(&self.mins[0], z)
    }

    /// The least area over `[lo, hi]` (0 outside the object).
    fn min_area(&self, lo: f64, hi: f64) -> f64 {
        if lo < 0.0 || hi > self.height {
            return 0.0;
        }
        let a = self.mins[0].len();
        let i = ((lo / PROFILE_STEP).round() as usize).min(a - 1);
        let j = ((hi / PROFILE_STEP).round() as usize).clamp(i, a - 1);
        let len = j - i + 1;
        let lvl = (usize::BITS - 1 - len.leading_zeros()) as usize;
        let t = &self.mins[lvl];
        t[i].min(t[j + 1 - (1 << lvl)])
    }

    /// Estimated time of the layer `[bottom, top]`, s.
    pub fn layer_time(&self, bottom: f64, top: f64) -> f64 {
        let m = &self.model;
        let h = top - bottom;
        let z = 0.5 * (bottom + top);
        let first = bottom <= 1e-9;
        let (l, a) = (self.length_at(z), self.area_at(z));
        if a <= 0.0 && l <= 0.0 {
            return m.layer_overhead;
        }
        let w = m.extrusion_width;
        let perim_area = (m.perimeters * w * l).min(a);
        let perim_len = perim_area / w;
        let outer_len = l.min(perim_len);
        let a_in = (a - perim_area).max(0.0);
        let t_top = (m.top_solid_layers * h).max(m.top_min_thickness);
        let t_bot = (m.bottom_solid_layers * h).max(m.bottom_min_thickness);
        // The uncovered ring `ΔA` is about `L·d` wide `d`; its inner part,
        // past the perimeters, is solid infill: `ΔA − P·w·L` (a flat top: `A_in`).
        let band = m.perimeters * w * l;
        let top_solid = if m.top_solid_layers > 0.0 {
            (a - self.min_area(z, z + t_top) - band).max(0.0)
        } else {
            0.0
        };
        let bottom_solid = if m.bottom_solid_layers > 0.0 {
            (a - self.min_area(z - t_bot, z) - band).max(0.0)
        } else {
            0.0
        };
        let solid = if a_in < m.solid_infill_below_area {
            a_in
        } else {
            (top_solid + bottom_solid).min(a_in)
        };
        let top_part = top_solid.min(solid);
        let sparse = a_in - solid;
        let sp = |v: f64| {
            let v = if first { v.min(m.first_layer_speed) } else { v };
            m.capped(v, h).max(1e-3)
        };
        // Sparse lines are about `π·A/L` long, each with two anchors; a move
        // of the pattern runs between crossings, about 2.2·w/density long
        // (measured on PrusaSlicer's stars and grid G-code).
        let chord = if l > 0.0 {
            (std::f64::consts::PI * a / l).max(2.0 * w)
        } else {
            2.0 * w
        };
        let sparse_len = if m.infill_density > 0.0 {
            let lines = m.infill_density * sparse / w;
            lines * (1.0 + 2.0 * m.infill_anchor.min(0.5 * chord) / chord)
        } else {
            0.0
        };
        let sparse_move = (2.2 * w / m.infill_density.max(1e-3)).min(chord);
        let solid_len = (solid - top_part) / w;
        let top_len = top_part / w;
        let path = |len: f64, v: f64, seg: f64| {
            if len <= 0.0 {
                return 0.0;
            }
            if !seg.is_finite() {
                return len / sp(v);
            }
            len / seg.max(1e-3) * m.move_time(seg.max(1e-3), sp(v))
        };
        let k = ((z / LOOP_STEP).round() as usize).min(self.loops.len().saturating_sub(1));
        let (loops, small) = self.loops.get(k).copied().unwrap_or((1.0, 0.0));
        let inner_len = perim_len - outer_len;
        let mut t = path(
            outer_len * (1.0 - small),
            m.external_perimeter_speed,
            f64::INFINITY,
        ) + path(inner_len * (1.0 - small), m.perimeter_speed, f64::INFINITY)
            + path(perim_len * small, m.small_perimeter_speed, f64::INFINITY)
            + loops * m.loop_overhead
            + path(top_len, m.top_solid_infill_speed, chord)
            + path(solid_len, m.solid_infill_speed, chord)
            + path(sparse_len, m.infill_speed, sparse_move);
        if m.min_layer_time > 0.0 && t < m.min_layer_time {
            // The slowdown stops at the minimum print speed.
            let slowest =
                (perim_len + solid / w + m.infill_density * sparse / w) / m.min_print_speed;
            t = m.min_layer_time.min(slowest.max(t));
        }
        t + m.layer_overhead
    }

    /// The time of each layer of a stack, s.
    pub fn layer_times(&self, stack: &LayerStack) -> Vec<f64> {
        stack.layers().map(|(b, t)| self.layer_time(b, t)).collect()
    }

    /// The estimated print time of a stack, s.
    pub fn stack_time(&self, stack: &LayerStack) -> f64 {
        self.layer_times(stack).iter().sum()
    }
}

/// `1 h 02 min`, `41 min`, `55 s`: a duration for people.
pub fn format_duration(seconds: f64) -> String {
    let s = seconds.max(0.0).round() as u64;
    match s {
        0..=59 => format!("{s} s"),
        60..=3599 => format!("{} min", (s + 30) / 60),
        _ => {
            let m = (s + 30) / 60;
            format!("{} h {:02} min", m / 60, m % 60)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes;

    #[test]
    fn settings_override_the_defaults() {
        let mut s = Settings::default();
        for (k, v) in [
            ("perimeters", "2"),
            ("perimeter_speed", "40"),
            ("external_perimeter_speed", "50%"),
            ("fill_density", "15%"),
            ("max_volumetric_speed", "0"),
            ("filament_max_volumetric_speed", "8"),
        ] {
            s.values.insert(k.into(), v.into());
        }
        let m = PrintModel::from_settings(&s);
        assert_eq!(m.perimeters, 2.0);
        assert_eq!(m.external_perimeter_speed, 20.0);
        assert!((m.infill_density - 0.15).abs() < 1e-12);
        assert_eq!(m.max_volumetric_speed, 8.0);
        assert_eq!(m.infill_speed, PrintModel::default().infill_speed);
        // Orca names.
        let mut o = Settings::default();
        o.values.insert("wall_loops".into(), "4".into());
        o.values
            .insert("sparse_infill_density".into(), "25%".into());
        let m = PrintModel::from_settings(&o);
        assert_eq!((m.perimeters, m.infill_density), (4.0, 0.25));
    }

    #[test]
    fn a_box_takes_what_its_paths_take() {
        // A 20 mm cube, no acceleration, no overhead, no slowdown: the time of
        // a middle layer is its perimeters plus its sparse infill.
        let model = PrintModel {
            acceleration: 0.0,
            infill_anchor: 0.0,
            loop_overhead: 0.0,
            layer_overhead: 0.0,
            min_layer_time: 0.0,
            ..PrintModel::default()
        };
        let p = TimeProfile::new(&shapes::cuboid(20.0, 20.0, 20.0), model, 0.2);
        let w = model.extrusion_width;
        let perim = 80.0 * 3.0;
        let infill = 400.0 - 3.0 * w * 80.0;
        let want = 80.0 / 30.0 + (perim - 80.0) / 60.0 + 0.2 * infill / w / 80.0;
        let got = p.layer_time(10.0, 10.2);
        assert!((got - want).abs() < 1e-9 * want, "{got} vs {want}");
        // Near the top the layer is solid infill, slower.
        assert!(p.layer_time(19.8, 20.0) > 2.0 * got);
        // Thicker layers print faster per mm only without a volumetric cap.
        let capped = PrintModel {
            max_volumetric_speed: 2.0,
            ..model
        };
        let c = TimeProfile::new(&shapes::cuboid(20.0, 20.0, 20.0), capped, 0.2);
        let per_mm = |p: &TimeProfile, h: f64| p.layer_time(10.0, 10.0 + h) / h;
        assert!(per_mm(&p, 0.3) < per_mm(&p, 0.1) * 0.5);
        assert!((per_mm(&c, 0.3) - per_mm(&c, 0.15)).abs() < 0.01 * per_mm(&c, 0.15));
    }

    #[test]
    fn small_layers_are_slowed_to_the_minimum_time() {
        let p = TimeProfile::new(&shapes::prism(3.0, 10.0, 64), PrintModel::default(), 0.2);
        let t = p.layer_time(5.0, 5.2);
        let m = PrintModel::default();
        assert!(
            (t - m.min_layer_time - m.layer_overhead).abs() < 1e-9,
            "{t}"
        );
        let uniform = crate::stack::uniform_stack(10.0, 0.2, &crate::stack::SliceParams::default());
        assert!(p.stack_time(&uniform) >= uniform.len() as f64 * m.min_layer_time);
    }

    #[test]
    fn durations_read_like_a_slicer() {
        assert_eq!(format_duration(42.4), "42 s");
        assert_eq!(format_duration(41.0 * 60.0 + 10.0), "41 min");
        assert_eq!(format_duration(3720.0), "1 h 02 min");
    }
}
