//! The layer-height plot of paper Fig. 9 (right panel) as SVG: layer height
//! on x against z on y, one line per layer, the height curve through the
//! lines' ends, the edits marked, the printer limits dashed, and the object's
//! silhouette (its largest width at each z) beside it.
//!
//! The SVG is written as text: a handful of element kinds, coordinates with
//! two decimals (a hundredth of a pixel), so the output is deterministic.
//!
//! ```
//! use varilayer::plot::{plot_svg, PlotInput};
//! use varilayer::stack::{HeightLimits, LayerStack};
//! let stack = LayerStack::from_heights(&[0.2; 20]);
//! let svg = plot_svg(&PlotInput {
//!     stack: &stack, curve: None, edits: &[], silhouette: None,
//!     limits: HeightLimits { min: 0.1, max: 0.3 }, title: "20 layers".into(),
//! });
//! assert!(svg.starts_with("<svg") && svg.contains("20 layers"));
//! ```

use std::fmt::Write;

use crate::curve::edit::Edit;
use crate::curve::HeightCurve;
use crate::mesh::Mesh;
use crate::numbers::{fixed, trimmed};
use crate::stack::metric::HeightLimits;
use crate::stack::LayerStack;

/// The object's largest width at sampled heights: the larger of the x and y
/// extents of its cross-section, z measured from its lowest vertex.
#[derive(Clone, Debug, PartialEq)]
pub struct Silhouette {
    /// Sample heights, mm, increasing from 0 to the object's height.
    pub z: Vec<f64>,
    /// Width at each sample, mm (0 where the plane misses the object).
    pub width: Vec<f64>,
}

/// Samples a mesh's width at `samples` evenly spaced heights (at least 2).
/// Cost: each facet visits only the samples its z-span covers.
pub fn silhouette(mesh: &Mesh, samples: usize) -> Silhouette {
    let samples = samples.max(2);
    let (bottom, top) = mesh
        .triangles
        .iter()
        .flatten()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v.z), hi.max(v.z))
        });
    if !bottom.is_finite() {
        return Silhouette {
            z: vec![0.0; samples],
            width: vec![0.0; samples],
        };
    }
    let height = top - bottom;
    let dz = height / (samples - 1) as f64;
    let z: Vec<f64> = (0..samples).map(|i| dz * i as f64).collect();
    // Per sample: min x, max x, min y, max y.
    let mut ext = vec![
        [
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY
        ];
        samples
    ];
    for t in &mesh.triangles {
        let lo = t.iter().map(|v| v.z).fold(f64::INFINITY, f64::min) - bottom;
        let hi = t.iter().map(|v| v.z).fold(f64::NEG_INFINITY, f64::max) - bottom;
        let first = if dz > 0.0 {
            (lo / dz).ceil() as usize
        } else {
            0
        };
        let last = if dz > 0.0 {
            ((hi / dz).floor() as usize).min(samples - 1)
        } else {
            samples - 1
        };
        for (k, e) in ext.iter_mut().enumerate().take(last + 1).skip(first) {
            let zs = z[k] + bottom;
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                let (da, db) = (a.z - zs, b.z - zs);
                let mut add = |x: f64, y: f64| {
                    e[0] = e[0].min(x);
                    e[1] = e[1].max(x);
                    e[2] = e[2].min(y);
                    e[3] = e[3].max(y);
                };
                if da == 0.0 {
                    add(a.x, a.y);
                }
                if (da < 0.0 && db > 0.0) || (da > 0.0 && db < 0.0) {
                    let s = da / (da - db);
                    add(a.x + (b.x - a.x) * s, a.y + (b.y - a.y) * s);
                }
            }
        }
    }
    let width = ext
        .iter()
        .map(|e| {
            if e[0].is_finite() {
                (e[1] - e[0]).max(e[3] - e[2])
            } else {
                0.0
            }
        })
        .collect();
    Silhouette { z, width }
}

/// What to draw.
#[derive(Clone, Debug)]
pub struct PlotInput<'a> {
    /// The layers.
    pub stack: &'a LayerStack,
    /// The height curve (drawn over the layers' range of z).
    pub curve: Option<&'a HeightCurve>,
    /// Edits to mark.
    pub edits: &'a [Edit],
    /// The object's width per z, drawn on the left.
    pub silhouette: Option<&'a Silhouette>,
    /// The printer's limits, drawn dashed.
    pub limits: HeightLimits,
    /// A title line.
    pub title: String,
}

const W: f64 = 640.0;
const H: f64 = 800.0;
const TOP: f64 = 50.0;
const BOTTOM: f64 = 60.0;
const SIL_LEFT: f64 = 20.0;
const SIL_W: f64 = 150.0;
const PLOT_LEFT: f64 = 250.0;
const PLOT_RIGHT: f64 = 30.0;

/// Renders the plot as a standalone SVG document.
pub fn plot_svg(p: &PlotInput) -> String {
    let height = p.stack.top().max(1e-9);
    let heights = p.stack.heights();
    let h_top = heights
        .iter()
        .copied()
        .chain([p.limits.max])
        .fold(0.0, f64::max);
    let x_step = nice_step(h_top / 5.0);
    let x_max = (h_top / x_step).ceil() * x_step + x_step * 0.5;
    let plot_w = W - PLOT_LEFT - PLOT_RIGHT;
    let plot_h = H - TOP - BOTTOM;
    let px = |h: f64| PLOT_LEFT + h / x_max * plot_w;
    let py = |z: f64| TOP + (1.0 - z / height) * plot_h;
    let f = |x: f64| fixed(x, 2);

    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, "<title>{}</title>", escape(&p.title));
    let _ = writeln!(
        s,
        r#"<rect class="background" x="0" y="0" width="{W}" height="{H}" fill="white"/>"#
    );
    let _ = writeln!(
        s,
        r#"<text class="title" x="{}" y="24" font-size="14">{}</text>"#,
        f(SIL_LEFT),
        escape(&p.title)
    );

    // Silhouette: centred, half the widest width on each side.
    if let Some(sil) = p.silhouette {
        let w_max = sil.width.iter().copied().fold(0.0, f64::max).max(1e-9);
        let cx = SIL_LEFT + SIL_W / 2.0;
        let sx = |w: f64| w / w_max * SIL_W / 2.0;
        let sh = sil.z.last().copied().unwrap_or(0.0).max(1e-9);
        let sy = |z: f64| TOP + (1.0 - z / sh * (sh / height).min(1.0)) * plot_h;
        let mut pts = String::new();
        for (z, w) in sil.z.iter().zip(&sil.width) {
            let _ = write!(pts, "{},{} ", f(cx + sx(*w)), f(sy(*z)));
        }
        for (z, w) in sil.z.iter().zip(&sil.width).rev() {
            let _ = write!(pts, "{},{} ", f(cx - sx(*w)), f(sy(*z)));
        }
        let _ = writeln!(s, r#"<g id="silhouette">"#);
        let _ = writeln!(
            s,
            r##"<polygon class="silhouette" points="{}" fill="#d9d9d9" stroke="#808080" stroke-width="1"/>"##,
            pts.trim_end()
        );
        let _ = writeln!(
            s,
            r#"<text class="label" x="{}" y="{}" text-anchor="middle">object width (max {} mm)</text>"#,
            f(cx),
            f(H - BOTTOM + 40.0),
            trimmed(w_max, 1)
        );
        let _ = writeln!(s, "</g>");
    }

    // Axes, ticks, labels in mm.
    let _ = writeln!(s, r#"<g id="axes" stroke="black" stroke-width="1">"#);
    let _ = writeln!(
        s,
        r#"<line class="axis" x1="{0}" y1="{1}" x2="{2}" y2="{1}"/>"#,
        f(px(0.0)),
        f(py(0.0)),
        f(px(x_max))
    );
    let _ = writeln!(
        s,
        r#"<line class="axis" x1="{0}" y1="{1}" x2="{0}" y2="{2}"/>"#,
        f(px(0.0)),
        f(py(0.0)),
        f(py(height))
    );
    let xd = crate::numbers::decimals_for_step(x_step);
    let mut k = 0.0;
    while k * x_step <= x_max + 1e-12 {
        let x = px(k * x_step);
        let _ = writeln!(
            s,
            r#"<line class="tick" x1="{0}" y1="{1}" x2="{0}" y2="{2}"/><text class="tick-label" x="{0}" y="{3}" text-anchor="middle" stroke="none">{4}</text>"#,
            f(x),
            f(py(0.0)),
            f(py(0.0) + 5.0),
            f(py(0.0) + 19.0),
            fixed(k * x_step, xd)
        );
        k += 1.0;
    }
    let z_step = nice_step(height / 8.0);
    let zd = crate::numbers::decimals_for_step(z_step);
    let mut k = 0.0;
    while k * z_step <= height + 1e-9 {
        let y = py(k * z_step);
        let _ = writeln!(
            s,
            r#"<line class="tick" x1="{0}" y1="{1}" x2="{2}" y2="{1}"/><text class="tick-label" x="{3}" y="{4}" text-anchor="end" stroke="none">{5}</text>"#,
            f(px(0.0)),
            f(y),
            f(px(0.0) - 5.0),
            f(px(0.0) - 8.0),
            f(y + 4.0),
            fixed(k * z_step, zd)
        );
        k += 1.0;
    }
    let _ = writeln!(
        s,
        r#"<text class="axis-label" x="{}" y="{}" text-anchor="middle" stroke="none">layer height (mm)</text>"#,
        f(px(x_max / 2.0)),
        f(H - BOTTOM + 40.0)
    );
    let _ = writeln!(
        s,
        r#"<text class="axis-label" x="{0}" y="{1}" text-anchor="middle" stroke="none" transform="rotate(-90 {0} {1})">z (mm)</text>"#,
        f(PLOT_LEFT - 48.0),
        f(TOP + plot_h / 2.0)
    );
    let _ = writeln!(s, "</g>");

    // Printer limits.
    let _ = writeln!(
        s,
        r##"<g id="limits" stroke="#c00000" stroke-width="1" stroke-dasharray="4 3">"##
    );
    for (h, name) in [(p.limits.min, "h_min"), (p.limits.max, "h_max")] {
        let _ = writeln!(
            s,
            r#"<line class="limit" x1="{0}" y1="{1}" x2="{0}" y2="{2}"><title>{3} = {4} mm</title></line>"#,
            f(px(h)),
            f(py(0.0)),
            f(py(height)),
            name,
            trimmed(h, 4)
        );
    }
    let _ = writeln!(s, "</g>");

    // One line per layer, at the layer's top, from 0 to its height.
    let _ = writeln!(s, r##"<g id="layers" stroke="#1f5fbf" stroke-width="1">"##);
    for ((_, t), h) in p.stack.layers().zip(&heights) {
        let _ = writeln!(
            s,
            r#"<line class="layer" x1="{}" y1="{2}" x2="{}" y2="{2}"/>"#,
            f(px(0.0)),
            f(px(*h)),
            f(py(t))
        );
    }
    let _ = writeln!(s, "</g>");

    // The curve as the layers see it (clamped to the printer's limits),
    // sampled every pixel of z above the first layer.
    if let Some(c) = p.curve {
        let z0 = p.stack.tops.first().copied().unwrap_or(0.0).min(height);
        let n = plot_h.ceil() as usize;
        let mut pts = String::new();
        for i in 0..=n {
            let z = z0 + (height - z0) * i as f64 / n as f64;
            let _ = write!(pts, "{},{} ", f(px(p.limits.clamp(c.eval(z)))), f(py(z)));
        }
        let _ = writeln!(
            s,
            r##"<g id="curve"><polyline class="curve" points="{}" fill="none" stroke="#e07000" stroke-width="1.5"/></g>"##,
            pts.trim_end()
        );
    }

    // Edits: a bar over the quadratic edit's range with a dot at its centre,
    // a band over the linear edit's range.
    if !p.edits.is_empty() {
        let _ = writeln!(s, r#"<g id="edits">"#);
        for e in p.edits {
            let (lo, hi) = e.range();
            let (lo, hi) = (lo.max(0.0), hi.min(height));
            let t = e.target();
            match *e {
                Edit::Quadratic { z, .. } | Edit::Gaussian { z, .. } => {
                    let _ = writeln!(
                        s,
                        r##"<line class="edit-quadratic" x1="{0}" y1="{1}" x2="{0}" y2="{2}" stroke="#2a9d2a" stroke-width="3" opacity="0.6"/><circle class="edit-centre" cx="{0}" cy="{3}" r="4" fill="#2a9d2a"/>"##,
                        f(px(t)),
                        f(py(lo)),
                        f(py(hi)),
                        f(py(z.clamp(0.0, height)))
                    );
                }
                Edit::Linear { .. } => {
                    let _ = writeln!(
                        s,
                        r##"<rect class="edit-linear" x="{}" y="{}" width="{}" height="{}" fill="#2a9d2a" opacity="0.2"/>"##,
                        f(px(0.0)),
                        f(py(hi)),
                        f(px(t) - px(0.0)),
                        f((py(lo) - py(hi)).max(0.0))
                    );
                }
            }
            let _ = writeln!(
                s,
                r##"<text class="edit-label" x="{}" y="{}" fill="#2a9d2a">{}</text>"##,
                f(px(t) + 6.0),
                f(py((lo + hi) / 2.0) + 4.0),
                escape(&e.to_string())
            );
        }
        let _ = writeln!(s, "</g>");
    }
    s.push_str("</svg>\n");
    s
}

/// 1, 2 or 5 times a power of ten, at least `x`.
fn nice_step(x: f64) -> f64 {
    let x = x.max(1e-9);
    let p = 10f64.powf(x.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * p)
        .find(|&s| s >= x * (1.0 - 1e-9))
        .unwrap_or(10.0 * p)
}

fn escape(t: &str) -> String {
    t.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes;

    #[test]
    fn nice_steps() {
        assert_eq!(nice_step(0.06), 0.1);
        assert_eq!(nice_step(0.05), 0.05);
        assert_eq!(nice_step(3.1), 5.0);
        assert_eq!(nice_step(12.0), 20.0);
    }

    #[test]
    fn silhouette_of_a_cone_narrows_linearly() {
        let mesh = shapes::cone(45.0, 10.0, 256);
        let s = silhouette(&mesh, 11);
        assert_eq!(s.z.len(), 11);
        let w0 = s.width[0];
        for (z, w) in s.z.iter().zip(&s.width).take(10) {
            let want = w0 * (1.0 - z / 10.0);
            assert!((w - want).abs() < 0.01 * w0, "z={z}: {w} vs {want}");
        }
    }
}
