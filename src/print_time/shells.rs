//! Where a layer's infill is solid, from the sections drawn on a pixel grid:
//! the infill region is the section less the perimeters' band (a distance
//! transform), and the part of it that some layer within the top (bottom)
//! shell thickness above (below) does not cover is solid, as a slicer's
//! shell propagation makes it; so is an island whose infill region is under
//! the small-area limit. Area differences alone cannot tell a sloped wall
//! (the uncovered ring lies under the perimeters) from a deck under thin
//! walls (all of it is uncovered); the grid can.
//!
//! The table holds, for every sample height and every layer height in
//! sample steps, the top, bottom and solid areas, so a layer's figures stay
//! a function of its bottom and top (the time-budget DP needs that).

use glam::DVec2;

use crate::section::Contour;

/// Vertical sample step of the shell table, mm.
pub const STEP: f64 = 0.05;

/// Layer heights tabulated, in sample steps (up to `MAX_STEPS · STEP`).
pub const MAX_STEPS: usize = 8;

/// One row of bits per grid line.
#[derive(Clone)]
struct Raster {
    words: Vec<u64>,
}

/// A layer's infill areas at one sample, for `j` = 1..=`MAX_STEPS` steps of height.
#[derive(Clone, Copy, Debug, Default)]
pub struct ShellAreas {
    /// The infill region (inside the perimeters), mm².
    pub fill: f64,
    /// Not covered by the layer above: top solid infill, mm².
    pub top: [f64; MAX_STEPS],
    /// Not covered by the layer below: bottom (bridge) infill, mm².
    pub bottom: [f64; MAX_STEPS],
    /// Solid in all (shells both ways and small islands), mm².
    pub solid: [f64; MAX_STEPS],
}

/// The grid the sections are drawn on.
pub struct Grid {
    origin: DVec2,
    px: f64,
    nx: usize,
    ny: usize,
    row_words: usize,
}

impl Grid {
    /// A grid over the mesh's footprint with about `cells` cells.
    pub fn new(lo: DVec2, hi: DVec2, cells: f64) -> Grid {
        let size = (hi - lo).max(DVec2::splat(1e-3));
        let px = (size.x * size.y / cells).sqrt().max(0.05);
        let nx = (size.x / px).ceil() as usize + 2;
        let ny = (size.y / px).ceil() as usize + 2;
        Grid {
            origin: lo - DVec2::splat(px),
            px,
            nx,
            ny,
            row_words: nx.div_ceil(64),
        }
    }

    fn empty(&self) -> Raster {
        Raster {
            words: vec![0; self.row_words * self.ny],
        }
    }

    /// Cells whose centre is inside the contours (even-odd).
    fn fill(&self, contours: &[Contour]) -> Raster {
        let mut rows: Vec<Vec<f64>> = vec![Vec::new(); self.ny];
        for c in contours {
            let n = c.points.len();
            if n < 3 {
                continue;
            }
            for i in 0..n {
                let (p, q) = (c.points[i], c.points[(i + 1) % n]);
                let (a, b) = ((p - self.origin) / self.px, (q - self.origin) / self.px);
                let (lo, hi) = (a.y.min(b.y), a.y.max(b.y));
                // Rows whose centre r + 0.5 lies in [lo, hi).
                let first = (lo - 0.5).ceil().max(0.0) as usize;
                let last = ((hi - 0.5).ceil() as isize - 1).min(self.ny as isize - 1);
                for r in first as isize..=last {
                    let y = r as f64 + 0.5;
                    let t = (y - a.y) / (b.y - a.y);
                    rows[r as usize].push(a.x + t * (b.x - a.x));
                }
            }
        }
        let mut out = self.empty();
        for (r, xs) in rows.iter_mut().enumerate() {
            xs.sort_by(f64::total_cmp);
            for pair in xs.chunks_exact(2) {
                let from = (pair[0] - 0.5).ceil().max(0.0) as usize;
                let to = ((pair[1] - 0.5).ceil().max(0.0) as usize).min(self.nx);
                for x in from..to {
                    out.words[r * self.row_words + x / 64] |= 1 << (x % 64);
                }
            }
        }
        out
    }

    fn get(&self, r: &Raster, x: usize, y: usize) -> bool {
        r.words[y * self.row_words + x / 64] >> (x % 64) & 1 == 1
    }

    /// The cells farther than `band` from any cell outside (chamfer distance).
    fn erode(&self, r: &Raster, band: f64) -> Raster {
        let (nx, ny) = (self.nx, self.ny);
        let big = f64::INFINITY;
        let mut d: Vec<f64> = (0..nx * ny)
            .map(|i| {
                if self.get(r, i % nx, i / nx) {
                    big
                } else {
                    0.0
                }
            })
            .collect();
        let (s, g) = (1.0, std::f64::consts::SQRT_2);
        for y in 0..ny {
            for x in 0..nx {
                let i = y * nx + x;
                let mut v = d[i];
                if x > 0 {
                    v = v.min(d[i - 1] + s);
                } else {
                    v = v.min(s);
                }
                if y > 0 {
                    v = v.min(d[i - nx] + s);
                    if x > 0 {
                        v = v.min(d[i - nx - 1] + g);
                    }
                    if x + 1 < nx {
                        v = v.min(d[i - nx + 1] + g);
                    }
                } else {
                    v = v.min(s);
                }
                d[i] = v;
            }
        }
        for y in (0..ny).rev() {
            for x in (0..nx).rev() {
                let i = y * nx + x;
                let mut v = d[i];
                if x + 1 < nx {
                    v = v.min(d[i + 1] + s);
                }
                if y + 1 < ny {
                    v = v.min(d[i + nx] + s);
                    if x + 1 < nx {
                        v = v.min(d[i + nx + 1] + g);
                    }
                    if x > 0 {
                        v = v.min(d[i + nx - 1] + g);
                    }
                }
                d[i] = v;
            }
        }
        let limit = band / self.px;
        let mut out = self.empty();
        for (i, &v) in d.iter().enumerate() {
            if v > limit {
                out.words[(i / nx) * self.row_words + (i % nx) / 64] |= 1 << ((i % nx) % 64);
            }
        }
        out
    }

    /// The connected parts (4-neighbours) of `r` smaller than `cells` cells.
    fn small_parts(&self, r: &Raster, cells: usize) -> Raster {
        let (nx, ny) = (self.nx, self.ny);
        let mut seen = vec![false; nx * ny];
        let mut out = self.empty();
        let mut stack = Vec::new();
        let mut part = Vec::new();
        for start in 0..nx * ny {
            if seen[start] || !self.get(r, start % nx, start / nx) {
                continue;
            }
            part.clear();
            stack.push(start);
            seen[start] = true;
            while let Some(i) = stack.pop() {
                part.push(i);
                let (x, y) = (i % nx, i / nx);
                let mut visit = |j: usize| {
                    if !seen[j] && self.get(r, j % nx, j / nx) {
                        seen[j] = true;
                        stack.push(j);
                    }
                };
                if x > 0 {
                    visit(i - 1);
                }
                if x + 1 < nx {
                    visit(i + 1);
                }
                if y > 0 {
                    visit(i - nx);
                }
                if y + 1 < ny {
                    visit(i + nx);
                }
            }
            if part.len() < cells {
                for &i in &part {
                    out.words[(i / nx) * self.row_words + (i % nx) / 64] |= 1 << ((i % nx) % 64);
                }
            }
        }
        out
    }
}

/// `region` less its parts a cell thin (an erosion and a dilation by one
/// cell, 4-neighbours): a slicer drops slivers of top and bottom surface
/// narrower than a fraction of the extrusion width before it grows them,
/// and on the grid such slivers are cells where the section only grazes.
fn opened(grid: &Grid, region: &[u64]) -> Vec<u64> {
    let rw = grid.row_words;
    let n = region.len();
    let shift = |r: &[u64], w: usize, left: bool| -> u64 {
        if left {
            r[w] << 1
                | if !w.is_multiple_of(rw) {
                    r[w - 1] >> 63
                } else {
                    0
                }
        } else {
            r[w] >> 1 | if w % rw + 1 < rw { r[w + 1] << 63 } else { 0 }
        }
    };
    let up = |r: &[u64], w: usize| if w >= rw { r[w - rw] } else { 0 };
    let down = |r: &[u64], w: usize| if w + rw < n { r[w + rw] } else { 0 };
    let core: Vec<u64> = (0..n)
        .map(|w| {
            region[w]
                & shift(region, w, true)
                & shift(region, w, false)
                & up(region, w)
                & down(region, w)
        })
        .collect();
    (0..n)
        .map(|w| {
            region[w]
                & (core[w]
                    | shift(&core, w, true)
                    | shift(&core, w, false)
                    | up(&core, w)
                    | down(&core, w))
        })
        .collect()
}

/// The area `region` (inside `fill`) covers once grown by `margin` into the
/// rest of `fill`, mm²: its own cells plus `margin` times the length of its
/// border with the rest (cells of the rest next to it, 4-neighbours), capped
/// by the rest. A slicer grows top and bottom surfaces so that their infill
/// anchors (PrusaSlicer 2.5: 3 mm); the border-length form keeps the table
/// cheap, it is exact for a straight border.
fn grown(grid: &Grid, fill: &[u64], region: &[u64], margin: f64) -> f64 {
    let rw = grid.row_words;
    let cell = grid.px * grid.px;
    let own = count(region.iter().copied());
    if own == 0.0 || margin <= 0.0 {
        return own * cell;
    }
    let rest: Vec<u64> = fill.iter().zip(region).map(|(f, r)| f & !r).collect();
    let mut border = 0.0;
    for (w, &r) in rest.iter().enumerate() {
        if r == 0 {
            continue;
        }
        let mut near = region[w] << 1 | region[w] >> 1;
        if !w.is_multiple_of(rw) {
            near |= region[w - 1] >> 63;
        }
        if w % rw + 1 < rw {
            near |= region[w + 1] << 63;
        }
        if w >= rw {
            near |= region[w - rw];
        }
        if w + rw < region.len() {
            near |= region[w + rw];
        }
        border += (r & near).count_ones() as f64;
    }
    let rest_area = count(rest.iter().copied()) * cell;
    own * cell + (border * grid.px * margin).min(rest_area)
}

fn count(words: impl Iterator<Item = u64>) -> f64 {
    words.map(|w| w.count_ones() as f64).sum()
}

/// The shell settings the table needs.
#[derive(Clone, Copy, Debug)]
pub struct ShellSettings {
    /// The perimeters' band, mm.
    pub band: f64,
    /// Top and bottom solid layers.
    pub top_layers: f64,
    /// Bottom solid layers.
    pub bottom_layers: f64,
    /// Least top and bottom shell thickness, mm.
    pub top_min: f64,
    /// Least bottom shell thickness, mm.
    pub bottom_min: f64,
    /// Infill regions under this are solid, mm².
    pub small_area: f64,
    /// How far top and bottom surfaces grow into the infill, mm.
    pub margin: f64,
}

/// The table: one [`ShellAreas`] per sample `k·STEP` (sections given at those heights).
pub fn shell_table(grid: &Grid, sections: &[Vec<Contour>], s: &ShellSettings) -> Vec<ShellAreas> {
    let n = sections.len();
    let cell = grid.px * grid.px;
    // Each section's raster and its erosion are independent: on every core.
    let (solid_raster, fills): (Vec<Raster>, Vec<Raster>) = crate::cores::in_order(n, |k| {
        let r = grid.fill(&sections[k]);
        let e = grid.erode(&r, s.band);
        (r, e)
    })
    .into_iter()
    .unzip();
    let small_cells = (s.small_area / cell).ceil() as usize;
    let words = grid.row_words * grid.ny;
    let reach = |layers: f64, min: f64, j: usize| -> usize {
        ((layers * j as f64).round() as usize).max((min / STEP).round() as usize)
    };
    let deepest = (1..=MAX_STEPS)
        .map(|j| {
            reach(s.top_layers, s.top_min, j)
                .max(reach(s.bottom_layers, s.bottom_min, j))
                .max(j)
        })
        .max()
        .unwrap_or(1);
    // Each section's areas depend only on the rasters: on every core, each
    // run with its own running intersections `up` and `down`.
    let scratch = || {
        (
            vec![vec![0u64; words]; deepest + 1],
            vec![vec![0u64; words]; deepest + 1],
        )
    };
    crate::cores::in_order_with(n, scratch, |(up, down), k| {
        let mut a = ShellAreas::default();
        let fill = &fills[k].words;
        let small = grid.small_parts(&fills[k], small_cells);
        // up[j] = cells covered by every section in k+1..=k+j (none past the top).
        for (dir, acc) in [(1isize, &mut *up), (-1isize, &mut *down)] {
            acc[0].iter_mut().for_each(|w| *w = u64::MAX);
            for j in 1..=deepest {
                let i = k as isize + dir * j as isize;
                let (prev, next) = acc.split_at_mut(j);
                let (prev, next) = (&prev[j - 1], &mut next[0]);
                if i < 0 || i >= n as isize {
                    next.iter_mut().for_each(|w| *w = 0);
                } else {
                    let r = &solid_raster[i as usize].words;
                    for w in 0..words {
                        next[w] = prev[w] & r[w];
                    }
                }
            }
        }
        a.fill = count(fill.iter().copied()) * cell;
        for j in 1..=MAX_STEPS {
            let (jt, jb) = (
                reach(s.top_layers, s.top_min, j),
                reach(s.bottom_layers, s.bottom_min, j),
            );
            let top: Vec<u64> = (0..words).map(|w| fill[w] & !up[j][w]).collect();
            let bottom: Vec<u64> = (0..words).map(|w| fill[w] & !down[j][w]).collect();
            a.top[j - 1] = grown(grid, fill, &opened(grid, &top), s.margin);
            a.bottom[j - 1] = grown(grid, fill, &opened(grid, &bottom), s.margin);
            let shell: Vec<u64> = (0..words)
                .map(|w| {
                    let t = if jt > 0 { !up[jt][w] } else { 0 };
                    let b = if jb > 0 { !down[jb][w] } else { 0 };
                    fill[w] & (t | b) & !small.words[w]
                })
                .collect();
            let small_area = count((0..words).map(|w| fill[w] & small.words[w])) * cell;
            a.solid[j - 1] = grown(grid, fill, &opened(grid, &shell), s.margin) + small_area;
        }
        a
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(half: f64, hole: bool) -> Contour {
        let mut points = vec![
            DVec2::new(-half, -half),
            DVec2::new(half, -half),
            DVec2::new(half, half),
            DVec2::new(-half, half),
        ];
        if hole {
            points.reverse();
        }
        Contour {
            points,
            closed: true,
        }
    }

    const SETTINGS: ShellSettings = ShellSettings {
        band: 1.35,
        top_layers: 3.0,
        bottom_layers: 3.0,
        top_min: 0.0,
        bottom_min: 0.0,
        small_area: 70.0,
        margin: 3.0,
    };

    fn grid() -> Grid {
        Grid::new(DVec2::splat(-10.0), DVec2::splat(10.0), 40_000.0)
    }

    #[test]
    fn a_deck_under_thin_walls_is_solid() {
        // A 20 mm square slab, then walls 0.5 mm thick (under the perimeters).
        let mut sections: Vec<Vec<Contour>> = (0..40).map(|_| vec![square(10.0, false)]).collect();
        sections.extend((0..40).map(|_| vec![square(10.0, false), square(9.5, true)]));
        let t = shell_table(&grid(), &sections, &SETTINGS);
        let fill = (20.0f64 - 2.0 * 1.35).powi(2);
        let j = 4; // 0.2 mm layers
        let below = &t[38];
        assert!((below.fill - fill).abs() < 0.03 * fill, "{}", below.fill);
        // Every layer within three of the deck's top is solid all over; the
        // area difference less the band (400 − 39 − 108 mm²) would leave
        // 15 % of it sparse.
        assert!(below.solid[j - 1] > 0.97 * below.fill, "{:?}", below);
        // The last slab layer is the top surface; the walls have no infill.
        assert!(t[39].top[j - 1] > 0.97 * t[39].fill);
        assert_eq!(t[60].fill, 0.0);
        // Far below the deck: sparse.
        assert!(t[20].solid[j - 1] < 0.01 * fill);
    }

    #[test]
    fn a_gentle_slope_stays_sparse() {
        // A pyramid shrinking 0.02 mm per 0.05 mm step: the uncovered ring of
        // three 0.2 mm layers (0.24 mm) lies under the 1.35 mm perimeters.
        let sections: Vec<Vec<Contour>> = (0..200)
            .map(|k| vec![square(10.0 - 0.02 * k as f64, false)])
            .collect();
        let t = shell_table(&grid(), &sections, &SETTINGS);
        let mid = &t[100];
        assert!(mid.fill > 100.0);
        assert!(mid.solid[3] < 0.02 * mid.fill, "{:?}", mid);
        // A steep step does uncover infill: 1 mm per sample.
        let steps: Vec<Vec<Contour>> = (0..10)
            .map(|k| vec![square(10.0 - 1.0 * k as f64, false)])
            .collect();
        let s = shell_table(&grid(), &steps, &SETTINGS);
        assert!(s[3].solid[3] > 0.5 * s[3].fill, "{:?}", s[3]);
    }
}
