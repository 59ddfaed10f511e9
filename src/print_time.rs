//! A print-time model for a layer stack: how long a slicer's G-code for the
//! stack takes, from the mesh's cross-sections ([`crate::section`]) and the
//! print settings, so layers can be chosen by time (paper section VII: parts
//! with a large surface and little volume spend their time on perimeters).
//!
//! ## The model
//! A layer `[b, t]` (height `h`) is judged by the mesh's section at its
//! mid-height (contour length `L`, area `A`) and by the sections around it.
//! With `P` perimeters of width `w`, each feature at its own speed as
//! PrusaSlicer names it:
//! - perimeters: `P` loops per contour, each inside it by half a width and
//!   its bead spacings, so shorter round an outline and longer round a hole
//!   (by `Σ 2·tan(θ/2)` over its corners' turns θ per mm inside), or `A/w`
//!   mm of path where that is less (a thin wall is filled by its
//!   perimeters); the outer loop at the external speed, the
//!   rest at the perimeter speed, each loop shorter than [`SMALL_PERIMETER`]
//!   at the small-perimeter speed (a slicer tests each loop's own length).
//!   A layer takes the contours of the sample on either side of its middle
//!   whose length is nearer its section's. Each contour is traced once by the motion
//!   planner a slicer's estimate runs (`motion`: junction speeds capped by
//!   the jerk per axis, acceleration, a backward and a forward pass), and
//!   the time that adds over length/speed is added once per perimeter loop;
//! - infill: the section less the perimeters' band, drawn on a grid
//!   (`shells`). The part that some section within the top (bottom) shell
//!   thickness `max(layers·h, min thickness)` above (below) does not cover is
//!   solid, grown 3 mm into the rest as PrusaSlicer 2.5 grows its surfaces
//!   (a layer thinner than 0.2 mm instead takes its share `h / 0.2 mm` of
//!   the cells within the shell thickness of 0.2 mm layers, so thin layers
//!   under a thick one share the slicer's shell count);
//!   the part not covered by the next layer is top solid infill (not covered
//!   by the one below: bridge infill; with a stack's own layers, also the
//!   solid infill over the layer below's sparse infill, which PrusaSlicer 2.5
//!   prints as an internal bridge); over the bed the shells are counted
//!   in layers (the first and the next `bottom_solid_layers − 1` are solid
//!   however thin); islands whose infill region is under
//!   `solid_infill_below_area` are solid. Solid infill is `A_solid/s` mm of
//!   path, `s = w − h·(1 − π/4)` the flow spacing at the layer's height (the
//!   top's with its own width), in lines about `π·A/L` long that start and
//!   end at the corner speed;
//!   sparse infill is `density · A_sparse / w` plus anchors, each line a
//!   straight run and a short move through its anchors;
//! - every speed is capped by the max volumetric speed: `v ≤ MVS / (w·h)`, so
//!   thick layers may print slower per mm of height than their count suggests;
//! - retracting travels ([`PrintModel::loop_overhead`] each):
//!   [`LOOP_TRAVELS`] per contour, one per [`THIN_PER_TRAVEL`] mm of thin
//!   wall (where the section is narrower than two perimeter bands, a
//!   slicer's walls break into open pieces) and per [`SPARSE_PER_TRAVEL`] mm
//!   of sparse infill, and [`LAYER_CHANGE`];
//! - a layer faster than the minimum layer time is slowed to it (not below
//!   the minimum print speed).
//!
//! A stack's time ([`TimeProfile::stack_time`], what `report` prints) judges
//! each layer's shells from the stack's own layers, counted in layers as
//! PrusaSlicer counts them ([`TimeProfile::stack_parts`]): solid where one
//! of the next `top_solid_layers` layers above, or `bottom_solid_layers`
//! below, does not cover it, whatever their heights, so thin layers under a
//! thick top are solid as in the slicer's G-code. A layer's time alone
//! ([`TimeProfile::layer_time`]) judges them from the mesh's sections over
//! the shell thickness instead (the rule of the list above): it depends
//! only on the layer's bottom and top, so its sum
//! ([`TimeProfile::additive_time`]) is what [`crate::budget`]'s time-budget
//! DP optimises exactly; the DP's stacks are then checked against the limit
//! by the stack's own time. The two agree on a smooth stack. The corner
//! times are taken at [`LOOP_STEP`] spacing at a 0.2 mm reference height.
//! Lengths and areas come from a table sampled every [`PROFILE_STEP`] mm and
//! interpolated linearly; the shells every 0.05 mm.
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

mod motion;
mod shells;

use crate::mesh::Mesh;
use crate::section::{section_contours, sections_at, Contour};
use crate::stack::LayerStack;
use crate::threemf::Settings;

/// Sampling step of the section table, mm.
pub const PROFILE_STEP: f64 = 0.02;

/// The print settings the time model uses. Speeds in mm/s, lengths in mm.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PrintModel {
    /// Number of perimeters (`perimeters`, Orca `wall_loops`).
    pub perimeters: f64,
    /// Extrusion width of perimeters and infill, mm.
    pub extrusion_width: f64,
    /// Extrusion width of top solid infill (`top_infill_extrusion_width`,
    /// Orca `top_surface_line_width`; PrusaSlicer's automatic width is the
    /// nozzle's), mm.
    pub top_infill_width: f64,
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
    /// Bridges over air (`bridge_speed`, Orca `bridge_speed`).
    pub bridge_speed: f64,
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
    /// The extruder's jerk, mm/s (`machine_max_jerk_e`): a move whose
    /// filament runs faster starts and stops at this speed (PrusaSlicer's
    /// planner takes the smallest jerk an axis exceeds as the move's safe
    /// speed, whatever the axis).
    pub jerk_e: f64,
    /// Filament diameter, mm (`filament_diameter`).
    pub filament_diameter: f64,
    /// Length of the anchor joining each sparse infill line to the perimeter, mm
    /// (`infill_anchor`, capped by `infill_anchor_max`).
    pub infill_anchor: f64,
    /// Perimeters of a section whose whole contour is shorter than
    /// [`SMALL_PERIMETER`] (`small_perimeter_speed`; Orca `small_perimeter_speed`).
    pub small_perimeter_speed: f64,
    /// An infill region smaller than this is solid, mm² (`solid_infill_below_area`,
    /// Orca `minimum_sparse_infill_area`).
    pub solid_infill_below_area: f64,
    /// Seconds per retracting travel (to each loop, and about every
    /// [`SPARSE_PER_TRAVEL`] mm of sparse infill): the retraction and its
    /// undo, `2·retract_length/retract_speed`, and a [`TRAVEL_LENGTH`] mm
    /// travel that never reaches full speed, `2·√(d/travel acceleration)`.
    pub loop_overhead: f64,
}

/// Seconds per layer for the layer change (the Z move and the travel to the
/// layer's start, past what the loops' travels count).
pub const LAYER_CHANGE: f64 = 0.1;

/// A typical retracting travel, mm (between islands, holes and infill
/// groups of the shared meshes' PrusaSlicer G-code).
pub const TRAVEL_LENGTH: f64 = 15.0;

/// Sparse infill path per retracting travel, mm: PrusaSlicer's stars
/// pattern breaks into groups that it reaches by travel. This and the two
/// below were fitted together, layer by layer, to the travel and retraction
/// time of PrusaSlicer 2.5's G-code of six shared meshes at uniform 0.2 mm
/// (docs/print-time.md).
pub const SPARSE_PER_TRAVEL: f64 = 155.0;

/// Retracting travels per contour loop: to the loop's perimeters and from
/// them into the infill.
pub const LOOP_TRAVELS: f64 = 1.5;

/// Thin-wall length per retracting travel, mm ([`LayerParts::thin_length`]):
/// PrusaSlicer's Arachne walls break into open pieces where a section is
/// narrower than two perimeter bands (3DBenchy's hull above the deck and its
/// cabin: 8–18 open pieces a layer).
pub const THIN_PER_TRAVEL: f64 = 2.5;

/// What a loop's corners and curvature add to the band's overlap with
/// itself, mm of contour per loop (a circle of any size: `π·band`), left out
/// of the thin-wall length.
pub const THIN_CORNERS: f64 = 6.0;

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
            top_infill_width: 0.4,
            perimeter_speed: 60.0,
            external_perimeter_speed: 30.0,
            infill_speed: 80.0,
            solid_infill_speed: 20.0,
            top_solid_infill_speed: 15.0,
            bridge_speed: 60.0,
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
            jerk_e: 2.5,
            filament_diameter: 1.75,
            infill_anchor: 2.7,
            small_perimeter_speed: 15.0,
            solid_infill_below_area: 70.0,
            // 2·0.8 mm / 40 mm/s + 2·√(15 mm / 1500 mm/s²) = 0.24 s, rounded
            // to a value JSON stores exactly (recipes keep the model).
            loop_overhead: 0.25,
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
        // A slicer's automatic top-infill width is the nozzle's.
        let top_infill_width = rel(
            &[
                "top_infill_extrusion_width",
                "top_surface_line_width",
                "extrusion_width",
                "line_width",
            ],
            nozzle,
        )
        .filter(|&w| w > 0.0)
        .or_else(|| rel(&["extrusion_width", "line_width"], nozzle).filter(|&w| w > 0.0))
        .unwrap_or(nozzle);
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
        // The travel's acceleration only sets the time per retracting travel.
        let travel_acceleration = if limits_used {
            num(&["machine_max_acceleration_travel"]).filter(|&a| a > 0.0)
        } else {
            None
        }
        .or(num(&["travel_acceleration"]).filter(|&a| a > 0.0))
        .unwrap_or(acceleration);
        PrintModel {
            perimeters: num(&["perimeters", "wall_loops"])
                .filter(|&p| p >= 0.0)
                .unwrap_or(d.perimeters),
            extrusion_width: width,
            top_infill_width,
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
            bridge_speed: num(&["bridge_speed"])
                .filter(|&v| v > 0.0)
                .unwrap_or(d.bridge_speed),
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
            jerk_e: if limits_used {
                num(&["machine_max_jerk_e"]).filter(|&j| j > 0.0)
            } else {
                None
            }
            .unwrap_or(d.jerk_e),
            filament_diameter: num(&["filament_diameter"])
                .filter(|&f| f > 0.0)
                .unwrap_or(d.filament_diameter),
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
                let travel = travel_acceleration;
                2.0 * len / speed + 2.0 * (TRAVEL_LENGTH / travel).sqrt()
            },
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

/// One layer's estimated time by feature, s (and the path lengths, mm).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LayerParts {
    /// Outer perimeters (not small ones).
    pub external_perimeter: f64,
    /// Inner perimeters (not small ones).
    pub perimeter: f64,
    /// Perimeters of loops shorter than [`SMALL_PERIMETER`].
    pub small_perimeter: f64,
    /// Solid infill under top and over bottom surfaces and in small regions.
    pub solid_infill: f64,
    /// Top solid infill.
    pub top_solid_infill: f64,
    /// Bridge infill (bottom surfaces over air).
    pub bridge_infill: f64,
    /// Sparse infill.
    pub sparse_infill: f64,
    /// Travel, retractions and the layer change.
    pub travel: f64,
    /// Time added by the minimum-layer-time slowdown.
    pub slowdown: f64,
    /// Perimeter path, mm.
    pub perimeter_length: f64,
    /// Solid infill path (top included), mm.
    pub solid_length: f64,
    /// Solid infill area (top and bridge included), mm².
    pub solid_area: f64,
    /// Sparse infill path, mm.
    pub sparse_length: f64,
    /// Contour loops of the layer's section (outlines and holes).
    pub loops: f64,
    /// Islands (outlines) of the layer's section.
    pub islands: f64,
    /// Contour length along which the perimeters' band overlaps itself
    /// (the section is narrower than two bands there), less
    /// [`THIN_CORNERS`] mm per loop, mm.
    pub thin_length: f64,
    /// The infill region (the section less the perimeters' band), mm².
    pub infill_area: f64,
}

impl LayerParts {
    /// The layer's time, s.
    pub fn total(&self) -> f64 {
        self.external_perimeter
            + self.perimeter
            + self.small_perimeter
            + self.solid_infill
            + self.top_solid_infill
            + self.bridge_infill
            + self.sparse_infill
            + self.travel
            + self.slowdown
    }
}

/// What the contours of one section add to its length and area.
#[derive(Clone, Copy, Debug, Default)]
struct ContourSample {
    /// The contours' length, mm.
    length: f64,
    /// Loops (outlines and holes).
    loops: f64,
    /// Outlines: each is an island with its own infill region.
    islands: f64,
    /// The perimeter loops' lengths per mm of contour: the outer loops
    /// longer and shorter than [`SMALL_PERIMETER`], and the same for one
    /// pass of the inner loops (their mean over the inner perimeters). Each
    /// loop lies inside its contour and is shorter than it round an outline,
    /// longer round a hole ([`inset_rate`]), and a slicer slows each loop
    /// under [`SMALL_PERIMETER`] on its own length.
    outer: f64,
    outer_small: f64,
    inner: f64,
    inner_small: f64,
    /// Seconds acceleration and corners add to one pass around the loops at
    /// the external, inner and small-perimeter speeds (the planner's time less
    /// length / speed): the outer loops, then one pass of the inner ones.
    external_extra: f64,
    outer_small_extra: f64,
    perimeter_extra: f64,
    inner_small_extra: f64,
    /// Infill area of islands whose infill region is under
    /// `solid_infill_below_area` (a slicer fills those solid), mm².
    small_island_infill: f64,
}

/// The layers' shells judged so far by [`TimeProfile::stack_time_kept`],
/// for one profile: make one per search.
#[derive(Debug, Default)]
pub struct ShellsKept(shells::AreasKept);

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
    /// The contours every [`LOOP_STEP`] mm.
    contours: Vec<ContourSample>,
    /// Infill, solid, top and bottom areas every [`shells::STEP`] mm.
    shells: Vec<shells::ShellAreas>,
    /// The sections every [`shells::STEP`] mm on the shell grid, for the
    /// shells of a given stack ([`TimeProfile::stack_parts`]).
    rasters: std::sync::Arc<shells::Rasters>,
    /// Gaps the section sweep closed.
    pub closed_gaps: usize,
}

/// The shells' and contours' sample heights are `k·STEP` plus this, mm:
/// meshes put vertices and flat faces at round heights, where a section
/// grazes them and its chained contours break (Benchy at 7.75 mm lost a
/// third of its infill region in one sample, which the shells then took for
/// a top and a bottom surface). A slicer's mid-layer planes seldom hit them.
const SAMPLE_OFFSET: f64 = 0.0007;

/// Sampling step of the contour analysis (loops, islands, corners), mm.
pub const LOOP_STEP: f64 = 0.1;

/// Cells of the grid the sections are drawn on for the shells (a cell is
/// about 0.2 mm on a 60 mm part).
const GRID_CELLS: f64 = 60_000.0;

/// How far a slicer grows top and bottom surfaces into the infill so their
/// solid infill anchors: PrusaSlicer 2.5's `EXTERNAL_INFILL_MARGIN`, mm.
const SURFACE_MARGIN: f64 = 3.0;

/// PrusaSlicer's G-code resolution (`gcode_resolution`): path points closer
/// than this are merged, mm.
const RESOLUTION: f64 = 0.0125;

/// Layer height at which the contour's corner times are taken, mm (the
/// extruder's jerk makes them depend a little on the height), and below
/// which a layer shares the shells of a band of layers this high.
const REFERENCE_HEIGHT: f64 = 0.2;

/// How much shorter a closed contour's loop gets per mm it lies inside the
/// contour (on the material's side, the left): `Σ 2·tan(θ/2)` over its
/// corners' signed turns θ, as mitred offsets shorten at convex corners and
/// lengthen at concave ones. `2π` for a round outline, 8 for a rectangle,
/// `−2π` for a round hole. Points closer than [`RESOLUTION`] are merged
/// and each corner's miter capped as a slicer's offsets cap it.
fn inset_rate(c: &Contour) -> f64 {
    // A miter up to 3 times the offset (Clipper's limit in a slicer's
    // offsets): turns up to 2·acos(1/3).
    const MAX_TAN: f64 = 2.828_427_124_746_19;
    let mut pts: Vec<glam::DVec2> = Vec::with_capacity(c.points.len());
    for &p in &c.points {
        if pts
            .last()
            .is_none_or(|&q: &glam::DVec2| (p - q).length() >= RESOLUTION)
        {
            pts.push(p);
        }
    }
    while pts.len() > 1 && (pts[0] - pts[pts.len() - 1]).length() < RESOLUTION {
        pts.pop();
    }
    let n = pts.len();
    if n < 3 {
        return 0.0;
    }
    (0..n)
        .map(|i| {
            let d1 = pts[i] - pts[(i + n - 1) % n];
            let d2 = pts[(i + 1) % n] - pts[i];
            let turn = d1.perp_dot(d2).atan2(d1.dot(d2));
            2.0 * (0.5 * turn).tan().clamp(-MAX_TAN, MAX_TAN)
        })
        .sum()
}

impl PrintModel {
    /// The bead's section at layer height `h`, mm² (PrusaSlicer's rounded
    /// rectangle `(w − h)·h + π·h²/4`).
    fn bead(&self, h: f64) -> f64 {
        let w = self.extrusion_width;
        (w - h).max(0.0) * h + std::f64::consts::PI * h * h / 4.0
    }

    /// The distance between neighbouring lines of solid infill `w` wide at
    /// layer height `h`, mm: PrusaSlicer's flow spacing `w − h·(1 − π/4)`
    /// (the beads' rounded sides overlap), so a thick layer lays more path
    /// per mm² of solid infill than a thin one.
    fn spacing(w: f64, h: f64) -> f64 {
        (w - h * (1.0 - std::f64::consts::FRAC_PI_4)).max(0.5 * w)
    }

    /// The planner's limits for extruding at `v` and layer height `h`.
    fn limits(&self, v: f64, h: f64) -> motion::Limits {
        let filament = std::f64::consts::PI * self.filament_diameter.powi(2) / 4.0;
        let mut safe = v.min(self.jerk);
        if self.jerk_e > 0.0 && v * self.bead(h) / filament > self.jerk_e {
            safe = safe.min(self.jerk_e);
        }
        motion::Limits {
            acceleration: self.acceleration,
            jerk: self.jerk,
            safe,
        }
    }
}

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
        let ns = (height / shells::STEP).ceil() as usize + 1;
        let zc: Vec<f64> = (0..ns)
            .map(|k| {
                (k as f64 * shells::STEP + SAMPLE_OFFSET).clamp(1e-4, (height - 1e-4).max(0.0))
            })
            .collect();
        let all = section_contours(mesh, &zc);
        let every = (LOOP_STEP / shells::STEP).round().max(1.0) as usize;
        let contours = all
            .iter()
            .step_by(every)
            .map(|cs| Self::analyse(&model, cs))
            .collect();
        let (lo, hi) = mesh.triangles.iter().flatten().fold(
            (
                glam::DVec2::splat(f64::INFINITY),
                glam::DVec2::splat(f64::NEG_INFINITY),
            ),
            |(lo, hi), v| (lo.min(v.truncate()), hi.max(v.truncate())),
        );
        let grid = shells::Grid::new(lo, hi, GRID_CELLS);
        let rasters = shells::Rasters::new(
            grid,
            &all,
            shells::ShellSettings {
                band: model.perimeters * model.extrusion_width,
                top_layers: model.top_solid_layers,
                bottom_layers: model.bottom_solid_layers,
                top_min: model.top_min_thickness,
                bottom_min: model.bottom_min_thickness,
                small_area: model.solid_infill_below_area,
                margin: SURFACE_MARGIN,
                reference: ((REFERENCE_HEIGHT / shells::STEP).round() as usize)
                    .clamp(1, shells::MAX_STEPS),
            },
        );
        let shells = rasters.table();
        TimeProfile {
            model,
            height,
            first_layer,
            lengths,
            mins,
            contours,
            shells,
            rasters: std::sync::Arc::new(rasters),
            closed_gaps: s.closed_gaps,
        }
    }

    /// One section's loops, islands and corner times.
    fn analyse(m: &PrintModel, contours: &[Contour]) -> ContourSample {
        let h = REFERENCE_HEIGHT;
        let extra = |c: &Contour, v: f64| {
            motion::polyline_time(&c.points, c.closed, v, &m.limits(v, h), RESOLUTION)
                - c.length() / v
        };
        let mut out = ContourSample::default();
        let mut total = 0.0;
        let band = m.perimeters * m.extrusion_width;
        let w = m.extrusion_width;
        // Loop k's centre lies half a width and k bead spacings inside.
        let spacing = w - h * (1.0 - std::f64::consts::FRAC_PI_4);
        let inner_loops = (m.perimeters.round() - 1.0).max(0.0) as usize;
        let (mut outer, mut outer_small, mut inner, mut inner_small) = (0.0, 0.0, 0.0, 0.0);
        for c in contours {
            let len = c.length();
            if len <= 0.0 {
                continue;
            }
            total += len;
            out.loops += 1.0;
            let rate = if c.closed { inset_rate(c) } else { 0.0 };
            let loop_len = |k: usize| (len - rate * (0.5 * w + k as f64 * spacing)).max(0.0);
            // The planner runs once per speed a contour's loops need.
            let mut small_extra = None;
            let mut small =
                |c: &Contour| *small_extra.get_or_insert_with(|| extra(c, m.small_perimeter_speed));
            let l0 = loop_len(0);
            if l0 <= SMALL_PERIMETER {
                outer_small += l0;
                out.outer_small_extra += small(c);
            } else {
                outer += l0;
                out.external_extra += extra(c, m.external_perimeter_speed);
            }
            let mut inner_extra = None;
            for k in 1..=inner_loops {
                let share = 1.0 / inner_loops as f64;
                let lk = loop_len(k);
                if lk <= SMALL_PERIMETER {
                    inner_small += share * lk;
                    out.inner_small_extra += share * small(c);
                } else {
                    inner += share * lk;
                    out.perimeter_extra +=
                        share * *inner_extra.get_or_insert_with(|| extra(c, m.perimeter_speed));
                }
            }
            let area = c.signed_area();
            if area > 0.0 {
                out.islands += 1.0;
                let infill = area - band * len;
                if infill > 0.0 && infill < m.solid_infill_below_area {
                    out.small_island_infill += infill;
                }
            }
        }
        out.length = total;
        if total > 0.0 {
            out.outer = outer / total;
            out.outer_small = outer_small / total;
            out.inner = inner / total;
            out.inner_small = inner_small / total;
        }
        out
    }

    fn sample(v: &[f64], z: f64) -> f64 {
        let x = (z / PROFILE_STEP).clamp(0.0, (v.len() - 1) as f64);
        let k = (x as usize).min(v.len().saturating_sub(2));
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

    /// The infill, solid, top and bottom areas of a layer at mid-height `z`,
    /// `h` thick (interpolated between the tabulated heights).
    fn shell_areas(&self, z: f64, h: f64) -> shells::StackAreas {
        let Some(s) = self.shells.get(self.shell_sample(z)) else {
            return shells::StackAreas::default();
        };
        let at = |v: &[f64; shells::MAX_STEPS], reach: f64| {
            let x = (reach / shells::STEP).clamp(1.0, shells::MAX_STEPS as f64);
            let i = (x as usize).clamp(1, shells::MAX_STEPS - 1);
            let f = (x - i as f64).clamp(0.0, 1.0);
            v[i - 1] * (1.0 - f) + v[i] * f
        };
        // A top (bridge) is what the next layer up (down) does not cover,
        // judged at that layer's middle. For a stack of one height that is
        // `h` from this one's middle; a layer thicker than the reference
        // height reaches only to the middle of a reference-height neighbour,
        // or a 0.3 mm layer over a 0.1 mm bridge layer would be taken for a
        // second bridge (testModel's time-budget stack).
        let next = h.min(0.5 * (h + REFERENCE_HEIGHT));
        shells::StackAreas {
            fill: s.fill,
            top: at(&s.top, next),
            bottom: at(&s.bottom, next),
            solid: at(&s.solid, h),
            internal_bridge: 0.0,
        }
    }

    /// Estimated time of the layer `[bottom, top]`, s.
    pub fn layer_time(&self, bottom: f64, top: f64) -> f64 {
        self.layer_parts(bottom, top).total()
    }

    /// Estimated time of the layer `[bottom, top]` by feature, its shells
    /// judged from the mesh's sections alone (a function of its bottom and
    /// top: what the time-budget DP optimises).
    pub fn layer_parts(&self, bottom: f64, top: f64) -> LayerParts {
        let z = 0.5 * (bottom + top);
        self.parts_with(bottom, top, self.shell_areas(z, top - bottom), false)
    }

    /// Estimated time of the layer `[bottom, top]` without its top, bottom
    /// and over-the-bed shells, s: only small islands are solid. A slicer
    /// prints a fixed count of shell layers at each surface whatever their
    /// heights, so the shells' total barely depends on the stack, and a
    /// layer's share of it, which [`TimeProfile::layer_time`] judges from
    /// the layer's own height, is what the DP gets wrong most where it puts
    /// thin layers next to a thick one at a surface. The second layer time
    /// the time-budget search optimises (its stacks checked by
    /// [`TimeProfile::stack_time`] like the others).
    pub fn layer_time_without_shells(&self, bottom: f64, top: f64) -> f64 {
        let z = 0.5 * (bottom + top);
        let fill = self
            .shells
            .get(self.shell_sample(z))
            .map_or(0.0, |s| s.fill);
        let small = self.contour_at(z, self.length_at(z)).small_island_infill;
        let shell = shells::StackAreas {
            fill,
            solid: small.min(fill),
            ..shells::StackAreas::default()
        };
        // `counted`: no layers over the bed made solid either.
        self.parts_with(bottom, top, shell, true).total()
    }

    /// The sample of the shell table nearest to `z`.
    fn shell_sample(&self, z: f64) -> usize {
        round_index(z / shells::STEP).min(self.shells.len().saturating_sub(1))
    }

    /// Each layer's time by feature, its shells judged from the stack's own
    /// neighbouring layers, counted in layers as a slicer counts them: solid
    /// where one of the next `top_solid_layers` layers above (or
    /// `bottom_solid_layers` below) does not cover it, whatever their
    /// heights (`shells::Rasters::stack_areas`).
    pub fn stack_parts(&self, stack: &LayerStack) -> Vec<LayerParts> {
        self.stack_parts_kept(stack, None)
    }

    /// [`TimeProfile::stack_time`], each layer's shells kept in `kept` for
    /// the next stacks timed with it (a search's stacks share most of their
    /// layers; the figures are the same).
    pub fn stack_time_kept(&self, stack: &LayerStack, kept: &ShellsKept) -> f64 {
        self.stack_parts_kept(stack, Some(kept))
            .iter()
            .map(LayerParts::total)
            .sum()
    }

    fn stack_parts_kept(&self, stack: &LayerStack, kept: Option<&ShellsKept>) -> Vec<LayerParts> {
        let bounds: Vec<(f64, f64)> = stack.layers().collect();
        let samples: Vec<usize> = bounds
            .iter()
            .map(|&(b, t)| self.shell_sample(0.5 * (b + t)))
            .collect();
        let areas = self
            .rasters
            .stack_areas(&samples, &bounds, kept.map(|k| &k.0));
        bounds
            .iter()
            .zip(areas)
            .map(|(&(b, t), shell)| self.parts_with(b, t, shell, true))
            .collect()
    }

    /// The contour sample for a layer at mid-height `z` whose section is `l`
    /// long.
    fn contour_at(&self, z: f64, l: f64) -> ContourSample {
        // Of the two samples around the layer's middle, the one whose
        // contours are as long as its section: across a flat face the
        // nearer one may lie beyond it (a thin layer under a top took the
        // small loops of the part above for its own).
        let last = self.contours.len().saturating_sub(1);
        let below = ((z / LOOP_STEP) as usize).min(last);
        let above = (below + 1).min(last);
        let k = match (self.contours.get(below), self.contours.get(above)) {
            (Some(lo), Some(hi)) => {
                let (dl, dh) = ((lo.length - l).abs(), (hi.length - l).abs());
                let nearer_above = z - below as f64 * LOOP_STEP > 0.5 * LOOP_STEP;
                if dh < dl || (dh == dl && nearer_above) {
                    above
                } else {
                    below
                }
            }
            _ => below,
        };
        self.contours.get(k).copied().unwrap_or(ContourSample {
            loops: 1.0,
            islands: 1.0,
            ..ContourSample::default()
        })
    }

    /// The layer `[bottom, top]` by feature with the infill areas `shell`;
    /// `counted`: the shells over the bed are already counted in `shell`.
    fn parts_with(
        &self,
        bottom: f64,
        top: f64,
        shell: shells::StackAreas,
        counted: bool,
    ) -> LayerParts {
        let m = &self.model;
        let h = top - bottom;
        let z = 0.5 * (bottom + top);
        let first = bottom <= 1e-9;
        let (l, a) = (self.length_at(z), self.area_at(z));
        let mut parts = LayerParts {
            travel: LAYER_CHANGE,
            ..LayerParts::default()
        };
        if a <= 0.0 && l <= 0.0 {
            return parts;
        }
        let c = self.contour_at(z, l);
        let w = m.extrusion_width;
        // The loops' length, or the section's area in beads where a thin
        // wall is all perimeters.
        let inner_passes = (round_index(m.perimeters) as f64 - 1.0).max(0.0);
        let loops_len = l * (c.outer + c.outer_small + inner_passes * (c.inner + c.inner_small));
        let perim_len = loops_len.min(a / w);
        let outer_len = (l * (c.outer + c.outer_small)).min(perim_len);
        // The grid's infill region: thin walls and islands told apart.
        let a_in = shell.fill;
        // A slicer counts bottom shells in layers: the first layer (whatever
        // its height) and the next `bottom_solid_layers − 1` are solid over
        // the bed. The section window below measures thickness, so thin
        // layers over a thick first layer would escape it. The layers between
        // this one and the first are counted as layers of this one's height,
        // rounded down: exact for layers of one height, and a thin layer over
        // a thicker second one (0.15 mm over 0.25 mm, which the time budget
        // chose on the cone) stays the solid third layer it is, where
        // rounding to the nearest took it for a fourth.
        let over_bed = !counted
            && !first
            && m.bottom_solid_layers >= 1.0
            && bottom - self.first_layer < (m.bottom_solid_layers - 1.0) * h - 1e-6;
        let solid = if over_bed {
            a_in
        } else {
            shell.solid.min(a_in)
        };
        let top_part = shell.top.min(solid);
        // Over air, and (PrusaSlicer 2.5, a stack's own shells) over the
        // layer below's sparse infill: both at the bridge speed and flow.
        let internal = if m.infill_density < 1.0 {
            shell.internal_bridge
        } else {
            0.0
        };
        let bridge_part = if first {
            0.0
        } else {
            (shell.bottom + internal).min(solid - top_part)
        };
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
        let solid_len = (solid - top_part - bridge_part) / PrintModel::spacing(w, h);
        let top_len = top_part / PrintModel::spacing(m.top_infill_width, h);
        let path = |len: f64, v: f64, seg: f64| {
            if len <= 0.0 {
                return 0.0;
            }
            if !seg.is_finite() {
                return len / sp(v);
            }
            len / seg.max(1e-3) * m.move_time(seg.max(1e-3), sp(v))
        };
        let inner_len = perim_len - outer_len;
        // Loops a thin wall leaves room for: the corner times scale with them.
        let passes = if loops_len > 0.0 {
            (1.0 + inner_passes) * perim_len / loops_len
        } else {
            0.0
        };
        let share = |big: f64, small: f64| {
            if big + small > 0.0 {
                small / (big + small)
            } else {
                0.0
            }
        };
        let (outer_small, inner_small) =
            (share(c.outer, c.outer_small), share(c.inner, c.inner_small));
        let (outer_pass, inner_pass) = (passes.min(1.0), (passes - 1.0).max(0.0));
        parts.external_perimeter = path(
            outer_len * (1.0 - outer_small),
            m.external_perimeter_speed,
            f64::INFINITY,
        ) + outer_pass * c.external_extra;
        parts.perimeter = path(
            inner_len * (1.0 - inner_small),
            m.perimeter_speed,
            f64::INFINITY,
        ) + inner_pass * c.perimeter_extra;
        parts.small_perimeter = path(
            outer_len * outer_small + inner_len * inner_small,
            m.small_perimeter_speed,
            f64::INFINITY,
        ) + outer_pass * c.outer_small_extra
            + inner_pass * c.inner_small_extra;
        parts.top_solid_infill = path(top_len, m.top_solid_infill_speed, chord);
        parts.solid_infill = path(solid_len, m.solid_infill_speed, chord);
        parts.bridge_infill = path(bridge_part / w, m.bridge_speed, chord);
        // Each line runs the chord straight (the pattern's crossings are
        // collinear joins, no slowdown) and turns into its anchors, a short
        // move between two corners.
        parts.sparse_infill = if sparse_len > 0.0 {
            let n_lines = m.infill_density * sparse / w / chord;
            let anchors = 2.0 * m.infill_anchor.min(0.5 * chord);
            let v = sp(m.infill_speed);
            n_lines * (m.move_time(chord, v) + m.move_time(anchors, v))
        } else {
            0.0
        };
        // Where the section is narrower than two perimeter bands, the band
        // overlaps itself: `band·L` exceeds the band's area `A − fill` by
        // about the overlap's length times the band. There PrusaSlicer's
        // Arachne walls break into open pieces, each reached by a travel.
        let band = m.perimeters * w;
        let thin = if band > 0.0 {
            ((band * l - (a - a_in)) / band - THIN_CORNERS * c.loops).max(0.0)
        } else {
            0.0
        };
        parts.travel +=
            (LOOP_TRAVELS * c.loops + thin / THIN_PER_TRAVEL + sparse_len / SPARSE_PER_TRAVEL)
                * m.loop_overhead;
        parts.perimeter_length = perim_len;
        parts.loops = c.loops;
        parts.islands = c.islands;
        parts.thin_length = thin;
        parts.infill_area = a_in;
        parts.solid_length = solid_len + top_len + bridge_part / w;
        parts.solid_area = solid;
        parts.sparse_length = sparse_len;
        let t = parts.total();
        if m.min_layer_time > 0.0 && t - LAYER_CHANGE < m.min_layer_time {
            // The slowdown stops at the minimum print speed.
            let slowest = (perim_len + parts.solid_length + m.infill_density * sparse / w)
                / m.min_print_speed;
            let t = t - LAYER_CHANGE;
            parts.slowdown = m.min_layer_time.min(slowest.max(t)) - t;
        }
        parts
    }

    /// The time of each layer of a stack, s, its shells judged from the
    /// stack's own layers ([`TimeProfile::stack_parts`]).
    pub fn layer_times(&self, stack: &LayerStack) -> Vec<f64> {
        self.stack_parts(stack)
            .iter()
            .map(LayerParts::total)
            .collect()
    }

    /// The estimated print time of a stack, s: what `report` prints, the
    /// shells judged from the stack's own layers.
    pub fn stack_time(&self, stack: &LayerStack) -> f64 {
        self.layer_times(stack).iter().sum()
    }

    /// The stack's time as the sum of [`TimeProfile::layer_time`], s: each
    /// layer's shells judged from the mesh's sections alone, the time the
    /// time-budget DP optimises.
    pub fn additive_time(&self, stack: &LayerStack) -> f64 {
        stack.layers().map(|(b, t)| self.layer_time(b, t)).sum()
    }
}

/// `x.round() as usize` without the library call `round` is on x86-64's
/// baseline (no rounding instruction there; with `floor` it was 2 % of the
/// time-budget DP). The same for every `x`: a cast truncates toward zero and
/// saturates (negatives and NaN give 0, as they do after `round`), and
/// `x − trunc(x)` is exact. (`x.floor() as usize` is plain `x as usize`.)
#[inline(always)]
fn round_index(x: f64) -> usize {
    let t = x as usize;
    if x - t as f64 >= 0.5 {
        t.saturating_add(1)
    } else {
        t
    }
}

/// `1 h 02 min`, `41 min`, `2 min 48 s`, `55 s`: a duration for people,
/// to the second below ten minutes (where a minute is a large share).
pub fn format_duration(seconds: f64) -> String {
    let s = seconds.max(0.0).round() as u64;
    match s {
        0..=59 => format!("{s} s"),
        60..=599 => format!("{} min {:02} s", s / 60, s % 60),
        600..=3599 => format!("{} min", (s + 30) / 60),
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
    fn loops_inside_a_contour_shorten_round_outlines_and_lengthen_round_holes() {
        use glam::DVec2;
        let circle = |r: f64, ccw: bool| Contour {
            points: (0..360)
                .map(|i| {
                    let a = i as f64 / 360.0 * std::f64::consts::TAU;
                    DVec2::new(r * a.cos(), if ccw { r } else { -r } * a.sin())
                })
                .collect(),
            closed: true,
        };
        let tau = std::f64::consts::TAU;
        assert!((inset_rate(&circle(10.0, true)) - tau).abs() < 1e-3);
        assert!((inset_rate(&circle(10.0, false)) + tau).abs() < 1e-3);
        let square = Contour {
            points: vec![
                DVec2::new(0.0, 0.0),
                DVec2::new(20.0, 0.0),
                DVec2::new(20.0, 20.0),
                DVec2::new(0.0, 20.0),
            ],
            closed: true,
        };
        assert!((inset_rate(&square) - 8.0).abs() < 1e-9);
    }

    #[test]
    fn a_box_takes_what_its_paths_take() {
        // A 20 mm cube, no acceleration, no travel, no slowdown: the time of
        // a middle layer is its perimeters plus its sparse infill.
        let model = PrintModel {
            acceleration: 0.0,
            infill_anchor: 0.0,
            loop_overhead: 0.0,
            min_layer_time: 0.0,
            ..PrintModel::default()
        };
        let p = TimeProfile::new(&shapes::cuboid(20.0, 20.0, 20.0), model, 0.2);
        let w = model.extrusion_width;
        // Each loop lies half a width and k bead spacings inside the
        // square's 80 mm, shorter by 8 mm per mm inside (its four corners).
        let spacing = w - 0.2 * (1.0 - std::f64::consts::FRAC_PI_4);
        let loop_len = |k: f64| 80.0 - 8.0 * (0.5 * w + k * spacing);
        // The infill region is the square offset inwards by the perimeters'
        // band, drawn on the shell grid (cells of about 0.08 mm here).
        let infill = (20.0 - 2.0 * 3.0 * w).powi(2);
        let want = loop_len(0.0) / 30.0
            + (loop_len(1.0) + loop_len(2.0)) / 60.0
            + 0.2 * infill / w / 80.0
            + LAYER_CHANGE;
        let got = p.layer_time(10.0, 10.2);
        assert!((got - want).abs() < 0.005 * want, "{got} vs {want}");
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
    fn bottom_shells_count_layers_over_a_thick_first_layer() {
        // Over a 0.2 mm first layer, the next two layers are solid however
        // thin or thick (three bottom layers), the third is not.
        let p = TimeProfile::new(
            &shapes::cuboid(20.0, 20.0, 20.0),
            PrintModel::default(),
            0.2,
        );
        let sparse = p.layer_time(10.0, 10.07);
        assert!(p.layer_time(0.2, 0.27) > 2.0 * sparse);
        assert!(p.layer_time(0.27, 0.34) > 2.0 * sparse);
        assert!(p.layer_time(0.34, 0.41) < 1.01 * sparse);
        // A thin third layer over a thick second one is still the third.
        assert!(p.layer_time(0.45, 0.6) > 2.0 * p.layer_time(10.0, 10.15));
        // Layers of one height: the fourth is sparse.
        assert!(p.layer_time(0.6, 0.8) < 1.01 * p.layer_time(10.0, 10.2));
        assert!(p.layer_time(0.4, 0.6) > 2.0 * p.layer_time(10.0, 10.2));
    }

    #[test]
    fn stack_shells_count_the_stack_layers() {
        // A 20 mm cube: 0.2 mm layers to 9.4 mm, three thin ones, and a
        // 0.28 mm layer at the top. A slicer prints the top layer and the
        // two under it solid whatever their heights, the next one sparse.
        let p = TimeProfile::new(
            &shapes::cuboid(20.0, 20.0, 10.0),
            PrintModel::default(),
            0.2,
        );
        let mut tops: Vec<f64> = (1..=47).map(|k| k as f64 * 0.2).collect();
        tops.extend([9.5, 9.6, 9.72, 10.0]);
        let stack = LayerStack::from_tops(tops);
        let parts = p.stack_parts(&stack);
        let n = parts.len();
        let solid = |l: &LayerParts| l.solid_area / l.infill_area;
        for (i, l) in parts.iter().enumerate() {
            let want = if i < 3 || i >= n - 3 { 1.0 } else { 0.0 };
            assert!((solid(l) - want).abs() < 0.02, "layer {i}: {}", solid(l));
        }
        assert!(parts[n - 1].top_solid_infill > 0.0 && parts[n - 2].top_solid_infill == 0.0);
        // Alone, the thin layers under the top take a share of a band of
        // 0.2 mm layers: less than two solid layers between them.
        let alone: f64 = stack
            .layers()
            .skip(n - 3)
            .take(2)
            .map(|(b, t)| solid(&p.layer_parts(b, t)))
            .sum();
        assert!(alone < 1.9, "{alone}");
        // Uniform layers: the same as layer by layer, to a few per mille,
        // but for the internal bridge (below), which only a stack's own
        // layers show.
        let u = crate::stack::uniform_stack(10.0, 0.2, &crate::stack::SliceParams::default());
        let own = p.stack_parts(&u);
        let bridged = own.len() - 3;
        let (a, b): (f64, f64) = u
            .layers()
            .zip(&own)
            .enumerate()
            .filter(|&(i, _)| i != bridged)
            .map(|(_, ((b, t), l))| (p.layer_time(b, t), l.total()))
            .fold((0.0, 0.0), |(x, y), (a, b)| (x + a, y + b));
        assert!((a - b).abs() < 0.005 * a, "{a} vs {b}");
        let (b, t) = u.layers().nth(bridged).unwrap();
        assert!(own[bridged].total() < p.layer_time(b, t) - 10.0);
    }

    #[test]
    fn solid_over_sparse_infill_is_an_internal_bridge() {
        // A 20 mm cube at 0.2 mm: the lowest of the three solid layers under
        // its top lies over sparse infill, which PrusaSlicer bridges; the
        // two over it and the solid layers over the bed lie over solid.
        let p = TimeProfile::new(
            &shapes::cuboid(20.0, 20.0, 10.0),
            PrintModel::default(),
            0.2,
        );
        let u = crate::stack::uniform_stack(10.0, 0.2, &crate::stack::SliceParams::default());
        let parts = p.stack_parts(&u);
        let n = parts.len();
        for (i, l) in parts.iter().enumerate() {
            assert_eq!(l.bridge_infill > 0.0, i == n - 3, "layer {i}: {l:?}");
        }
        // All of its infill at the bridge speed, faster than the solid layer
        // over it.
        let l = &parts[n - 3];
        assert!(l.solid_infill < 0.02 * l.bridge_infill, "{l:?}");
        assert!(l.bridge_infill < parts[n - 2].solid_infill, "{l:?}");
        // A 45° cone's shells step in by a layer's height a layer: the ring
        // over the sparse infill is narrower than three bridge lines.
        let cone = TimeProfile::new(&shapes::cone(45.0, 15.0, 64), PrintModel::default(), 0.2);
        let u = crate::stack::uniform_stack(15.0, 0.2, &crate::stack::SliceParams::default());
        let bridged: Vec<usize> = cone
            .stack_parts(&u)
            .iter()
            .enumerate()
            .filter(|(_, l)| l.bridge_infill > 0.0)
            .map(|(i, _)| i)
            .collect();
        assert!(bridged.is_empty(), "{bridged:?}");
    }

    #[test]
    fn kept_shells_give_the_same_times() {
        // Stacks that share layers, timed one after the other with one
        // keep: each the same as timed afresh.
        let p = TimeProfile::new(
            &shapes::cuboid(20.0, 20.0, 10.0),
            PrintModel::default(),
            0.2,
        );
        let kept = ShellsKept::default();
        let base: Vec<f64> = (1..=47).map(|k| k as f64 * 0.2).collect();
        for tail in [
            vec![9.5, 9.6, 9.72, 10.0],
            vec![9.6, 10.0],
            vec![9.5, 9.6, 9.72, 10.0],
            vec![9.5, 9.75, 10.0],
        ] {
            let mut tops = base.clone();
            tops.extend(tail);
            let stack = LayerStack::from_tops(tops);
            let (a, b) = (p.stack_time(&stack), p.stack_time_kept(&stack, &kept));
            assert_eq!(a, b);
        }
        assert!(!kept.0.lock().unwrap().is_empty());
    }

    #[test]
    fn small_layers_are_slowed_to_the_minimum_time() {
        // A thin pin: its layers take under 5 s at full speed.
        let pin = shapes::prism(2.0, 10.0, 64);
        let m = PrintModel {
            min_print_speed: 1.0,
            ..PrintModel::default()
        };
        let p = TimeProfile::new(&pin, m, 0.2);
        let t = p.layer_time(5.0, 5.2);
        assert!((t - m.min_layer_time - LAYER_CHANGE).abs() < 1e-9, "{t}");
        // The slowdown stops at the minimum print speed.
        let floor = TimeProfile::new(&pin, PrintModel::default(), 0.2).layer_time(5.0, 5.2);
        assert!(floor < t, "{floor} vs {t}");
        let uniform = crate::stack::uniform_stack(10.0, 0.2, &crate::stack::SliceParams::default());
        assert!(p.stack_time(&uniform) >= uniform.len() as f64 * m.min_layer_time);
    }

    #[test]
    fn round_index_is_round_then_cast() {
        let mut xs = vec![f64::NAN, f64::INFINITY, -f64::INFINITY, -0.0, 0.0];
        for k in -40..4000 {
            let x = k as f64 * 0.25;
            xs.extend([x, x + 1e-12, x - 1e-12, f64::from_bits(x.to_bits() + 1)]);
        }
        xs.extend([0.49999999999999994, 2.5, 1e15 + 0.5, 4503599627370495.5]);
        for x in xs {
            assert_eq!(round_index(x), x.round() as usize, "{x}");
            assert_eq!(x as usize, x.floor() as usize, "{x}");
        }
    }

    #[test]
    fn durations_read_like_a_slicer() {
        assert_eq!(format_duration(42.4), "42 s");
        assert_eq!(format_duration(168.4), "2 min 48 s");
        assert_eq!(format_duration(605.0), "10 min");
        assert_eq!(format_duration(41.0 * 60.0 + 10.0), "41 min");
        assert_eq!(format_duration(3720.0), "1 h 02 min");
    }
}
