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

/// The width of PrusaSlicer's bridge flow for a 0.4 mm nozzle (its
/// diameter), mm: internal bridges narrower than three of it stay solid.
const BRIDGE_WIDTH: f64 = 0.4;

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
#[derive(Clone)]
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

    #[cfg(test)]
    fn get(&self, r: &Raster, x: usize, y: usize) -> bool {
        r.words[y * self.row_words + x / 64] >> (x % 64) & 1 == 1
    }

    /// The cells farther than `band` from any cell outside, in the chamfer
    /// distance (steps of 1 and √2 between neighbours, so an offset
    /// `(dx, dy)` is `max − min + √2·min` of `|dx|`, `|dy|` away): the
    /// raster eroded by the cells within `band`, row by row on whole words.
    /// Each row of that disc is a run of half-width `w(dy)`; a horizontal
    /// erosion by `w` is `w` one-bit shifts, then each row is the AND of the
    /// eroded rows `dy` away. Outside the grid is outside.
    fn erode(&self, r: &Raster, band: f64) -> Raster {
        let limit = band / self.px;
        let rw = self.row_words;
        let chamfer = |dx: usize, dy: usize| {
            let (a, b) = (dx.max(dy), dx.min(dy));
            (a - b) as f64 + b as f64 * std::f64::consts::SQRT_2
        };
        let reach = limit.max(0.0).floor() as usize;
        let width: Vec<usize> = (0..=reach)
            .map(|dy| {
                let mut w = 0;
                while chamfer(w + 1, dy) <= limit {
                    w += 1;
                }
                w
            })
            .collect();
        // across[w]: cells whose row neighbours within w are all inside.
        let mut across: Vec<Vec<u64>> = Vec::with_capacity(width[0] + 1);
        across.push(r.words.clone());
        for _ in 0..width[0] {
            let prev = across.last().unwrap();
            let next: Vec<u64> = (0..prev.len())
                .map(|i| {
                    let at = i % rw;
                    let left = prev[i] << 1 | if at > 0 { prev[i - 1] >> 63 } else { 0 };
                    let right = prev[i] >> 1 | if at + 1 < rw { prev[i + 1] << 63 } else { 0 };
                    prev[i] & left & right
                })
                .collect();
            across.push(next);
        }
        let mut out = self.empty();
        for y in reach..self.ny.saturating_sub(reach) {
            for i in 0..rw {
                let mut acc = across[width[0]][y * rw + i];
                for (dy, &w) in width.iter().enumerate().skip(1) {
                    if acc == 0 {
                        break;
                    }
                    acc &= across[w][(y - dy) * rw + i] & across[w][(y + dy) * rw + i];
                }
                out.words[y * rw + i] = acc;
            }
        }
        out
    }

    /// The connected parts (4-neighbours) of `words` (whole rows of this
    /// grid) smaller than `cells` cells: the rows' runs of set cells, joined
    /// (union-find) where runs of neighbouring rows share a column.
    fn small_parts(&self, words: &[u64], cells: usize) -> Vec<u64> {
        let rw = self.row_words;
        // (row, first cell, end cell) of each run, row by row.
        let mut runs: Vec<(usize, usize, usize)> = Vec::new();
        let mut row_start = Vec::with_capacity(words.len() / rw + 1);
        for (y, row) in words.chunks(rw).enumerate() {
            row_start.push(runs.len());
            let mut x = 0;
            let n = rw * 64;
            while x < n {
                // The next set cell from x, then the next clear one.
                let next = |from: usize, set: bool| -> usize {
                    let mut i = from;
                    while i < n {
                        let w = if set { row[i / 64] } else { !row[i / 64] } >> (i % 64);
                        if w != 0 {
                            return i + w.trailing_zeros() as usize;
                        }
                        i = (i / 64 + 1) * 64;
                    }
                    n
                };
                let a = next(x, true);
                if a >= n {
                    break;
                }
                let b = next(a, false);
                runs.push((y, a, b));
                x = b;
            }
        }
        row_start.push(runs.len());
        let mut parent: Vec<usize> = (0..runs.len()).collect();
        fn root(parent: &mut [usize], mut i: usize) -> usize {
            while parent[i] != i {
                parent[i] = parent[parent[i]];
                i = parent[i];
            }
            i
        }
        for y in 1..row_start.len() - 1 {
            let (prev, cur) = (
                row_start[y - 1]..row_start[y],
                row_start[y]..row_start[y + 1],
            );
            let mut i = prev.start;
            for j in cur {
                let (_, a, b) = runs[j];
                while i < prev.end && runs[i].2 <= a {
                    i += 1;
                }
                let mut k = i;
                while k < prev.end && runs[k].1 < b {
                    let (ra, rb) = (root(&mut parent, k), root(&mut parent, j));
                    parent[ra.max(rb)] = ra.min(rb);
                    k += 1;
                }
            }
        }
        let mut size = vec![0usize; runs.len()];
        for (i, &(_, a, b)) in runs.iter().enumerate() {
            let r = root(&mut parent, i);
            size[r] += b - a;
        }
        let mut out = vec![0u64; words.len()];
        for (i, &(y, a, b)) in runs.iter().enumerate() {
            if size[root(&mut parent, i)] < cells {
                for x in a..b {
                    out[y * rw + x / 64] |= 1 << (x % 64);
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
    // Both passes only where the region has cells (it is mostly empty).
    let core: Vec<u64> = (0..n)
        .map(|w| {
            if region[w] == 0 {
                return 0;
            }
            region[w]
                & shift(region, w, true)
                & shift(region, w, false)
                & up(region, w)
                & down(region, w)
        })
        .collect();
    (0..n)
        .map(|w| {
            if region[w] == 0 {
                return 0;
            }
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
    /// Layers thinner than this many steps share the shells of a band
    /// `layers` of them deep (see [`shell_table`]).
    pub reference: usize,
}

/// Every sample's section and infill region drawn on the grid, kept so that
/// a given stack's shells can be judged from its own layers
/// ([`Rasters::stack_areas`]) as well as tabulated ([`Rasters::table`]).
pub struct Rasters {
    grid: Grid,
    settings: ShellSettings,
    /// The section at each sample.
    sections: Vec<Raster>,
    /// Its infill region (the section eroded by the perimeters' band).
    fills: Vec<Raster>,
    /// Each infill region's rows (word range) and its small islands there,
    /// made when a stack first needs them.
    smalls: Vec<std::sync::OnceLock<SmallIslands>>,
}

/// How many layers `i + dir·j` (j = 1, 2, …) the shells of layer `i` look
/// at: while j is within `layers` or the layers so far are thinner than
/// `min`. `Err(j)` when layer `i + dir·j` is needed but off the stack (the
/// part is thinner than its shells there).
fn shell_window(
    bounds: &[(f64, f64)],
    i: usize,
    dir: isize,
    layers: f64,
    min: f64,
) -> Result<usize, usize> {
    let n = bounds.len();
    let mut j = 1usize;
    loop {
        let thick = match dir {
            1 => bounds[(i + j - 1).min(n - 1)].1 - bounds[i].1,
            _ => bounds[i].0 - bounds[i.saturating_sub(j - 1)].0,
        };
        if j as f64 > layers + 1e-9 && thick >= min - 1e-9 {
            return Ok(j - 1);
        }
        let l = i as isize + dir * j as isize;
        if l < 0 || l >= n as isize {
            return Err(j);
        }
        j += 1;
    }
}

/// Layers' areas already judged in one search, by what they depend on
/// ([`Rasters::stack_areas`]).
pub type AreasKept = std::sync::Mutex<std::collections::HashMap<Vec<u64>, StackAreas>>;

/// A sample's infill rows (a word range of the raster) and its small
/// islands there; none where the sample has no infill.
type SmallIslands = Option<(std::ops::Range<usize>, Vec<u64>)>;

impl std::fmt::Debug for Rasters {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Rasters")
            .field("samples", &self.sections.len())
            .field("cells", &(self.grid.nx * self.grid.ny))
            .finish()
    }
}

/// A layer's infill areas, mm²: judged from the stack's own layers
/// ([`Rasters::stack_areas`]) or, for a layer alone, from the table.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StackAreas {
    /// The infill region.
    pub fill: f64,
    /// Not covered by the next layer up: top solid infill.
    pub top: f64,
    /// Not covered by the next layer down: bridge infill (none on the bed).
    pub bottom: f64,
    /// Solid in all: shells both ways and small islands.
    pub solid: f64,
    /// Solid over the next layer down's sparse infill, which a slicer
    /// prints as an internal bridge (judged from a stack's own layers only).
    pub internal_bridge: f64,
}

/// The table: one [`ShellAreas`] per sample `k·STEP` (sections given at those heights).
#[cfg(test)]
pub fn shell_table(grid: &Grid, sections: &[Vec<Contour>], s: &ShellSettings) -> Vec<ShellAreas> {
    Rasters::new(grid.clone(), sections, *s).table()
}

impl Rasters {
    /// The sections (one per sample `k·STEP`) drawn on `grid`.
    pub fn new(grid: Grid, sections: &[Vec<Contour>], settings: ShellSettings) -> Rasters {
        // Each section's raster and its erosion are independent: on every core.
        let (sections, fills): (Vec<Raster>, Vec<Raster>) =
            crate::cores::in_order(sections.len(), |k| {
                let r = grid.fill(&sections[k]);
                let e = grid.erode(&r, settings.band);
                (r, e)
            })
            .into_iter()
            .unzip();
        let smalls = (0..sections.len()).map(|_| Default::default()).collect();
        Rasters {
            grid,
            settings,
            sections,
            fills,
            smalls,
        }
    }

    /// The shells of a stack's layers judged from its own layers, counted
    /// in layers as a slicer counts them: layer `i` (section at sample
    /// `samples[i]`, spanning `bounds[i]`) is solid where one of the next
    /// `top_layers` layers above, or of the `bottom_layers` below, does not
    /// cover it (more while they are thinner than the least thickness;
    /// nothing past the stack's ends covers, so the first layers over the
    /// bed and the last ones are solid), grown by the margin; its top is what
    /// the next layer does not cover, its bridge what the layer below does
    /// not (none on the bed).
    ///
    /// With `kept`, each layer's areas are kept there by what they depend
    /// on (its sample and those of the layers its shells look at, with
    /// their bounds): the stacks a time-budget search checks share most of
    /// their layers.
    pub fn stack_areas(
        &self,
        samples: &[usize],
        bounds: &[(f64, f64)],
        kept: Option<&AreasKept>,
    ) -> Vec<StackAreas> {
        let n = samples.len().min(bounds.len());
        let s = &self.settings;
        // The layers `i + dir·j` the shells of layer i look at, j up to
        // this (one past the stack's end when they run off it).
        let reach = |i: usize, dir: isize, layers: f64, min: f64| -> usize {
            shell_window(&bounds[..n], i, dir, layers, min).unwrap_or_else(|off| off)
        };
        let key = |i: usize| -> Vec<u64> {
            let mut up = reach(i, 1, s.top_layers, s.top_min).max(1);
            let mut down = reach(i, -1, s.bottom_layers, s.bottom_min).max(1);
            // The internal bridge looks at the next layer down's shells too.
            if i > 0 {
                up = up.max(reach(i - 1, 1, s.top_layers, s.top_min).saturating_sub(1));
                down = down.max(reach(i - 1, -1, s.bottom_layers, s.bottom_min) + 1);
            }
            let mut key = Vec::with_capacity(3 * (up + down + 1));
            for l in i as isize - down as isize..=i as isize + up as isize {
                if l < 0 || l >= n as isize {
                    key.push(u64::MAX);
                } else {
                    let l = l as usize;
                    key.extend([
                        samples[l] as u64,
                        bounds[l].0.to_bits(),
                        bounds[l].1.to_bits(),
                    ]);
                }
            }
            key
        };
        crate::cores::in_order(n, |i| {
            let Some(kept) = kept else {
                return self.layer_areas(samples, bounds, i);
            };
            let k = key(i);
            if let Some(a) = kept.lock().ok().and_then(|m| m.get(&k).copied()) {
                return a;
            }
            let a = self.layer_areas(samples, bounds, i);
            if let Ok(mut m) = kept.lock() {
                m.insert(k, a);
            }
            a
        })
    }

    /// Layer `i`'s areas of [`Rasters::stack_areas`].
    fn layer_areas(&self, samples: &[usize], bounds: &[(f64, f64)], i: usize) -> StackAreas {
        let n = samples.len().min(bounds.len());
        let s = &self.settings;
        let grid = &self.grid;
        let cell = grid.px * grid.px;
        let last = self.sections.len().saturating_sub(1);
        let mut a = StackAreas::default();
        let k = samples[i].min(last);
        let all = &self.fills[k].words;
        let Some((span, small)) = self.islands(k) else {
            return a;
        };
        let m = span.len();
        let fill = &all[span.clone()];
        let section = |l: usize| &self.sections[samples[l].min(last)].words[span.clone()];
        // Cells covered by every layer `i + dir·j` for j = 1, 2, … while
        // j is within `layers` or the layers so far are thinner than `min`.
        let covered = |i: usize, dir: isize, layers: f64, min: f64| -> Vec<u64> {
            let Ok(count) = shell_window(&bounds[..n], i, dir, layers, min) else {
                return vec![0; m];
            };
            let mut acc = vec![u64::MAX; m];
            for j in 1..=count {
                let r = section((i as isize + dir * j as isize) as usize);
                acc.iter_mut().zip(r).for_each(|(w, r)| *w &= r);
            }
            acc
        };
        let up = covered(i, 1, s.top_layers, s.top_min);
        let down = covered(i, -1, s.bottom_layers, s.bottom_min);
        let shell: Vec<u64> = (0..m)
            .map(|w| fill[w] & !(up[w] & down[w]) & !small[w])
            .collect();
        let small_area = count((0..m).map(|w| fill[w] & small[w])) * cell;
        a.fill = count(fill.iter().copied()) * cell;
        let shell = opened(grid, &shell);
        a.solid = (grown(grid, fill, &shell, s.margin) + small_area).min(a.fill);
        if i > 0 {
            a.internal_bridge = self.internal_bridge(
                span,
                fill,
                samples[i - 1].min(last),
                &shell,
                |dir, layers, min| covered(i - 1, dir, layers, min),
            );
        }
        let exposed = |l: Option<usize>| -> Vec<u64> {
            match l {
                Some(l) => {
                    let r = section(l);
                    (0..m).map(|w| fill[w] & !r[w]).collect()
                }
                None => fill.to_vec(),
            }
        };
        let top = exposed((i + 1 < n).then_some(i + 1));
        a.top = grown(grid, fill, &opened(grid, &top), s.margin);
        if i > 0 {
            let bottom = exposed(Some(i - 1));
            a.bottom = grown(grid, fill, &opened(grid, &bottom), s.margin);
        }
        a
    }

    /// The part of a layer's solid infill (its shells before the margin,
    /// `shell`, on the rows `span` of `fill`) that PrusaSlicer 2.5 prints as
    /// an internal bridge, mm²: the shells over the next layer down's sparse
    /// infill (that layer at sample `below`, `covered_below` its windows as
    /// in [`Rasters::stack_areas`]), less the parts narrower than three
    /// bridge lines (the slicer's opening by three widths of the bridge flow:
    /// a sloped top's ring a few cells wide stays solid infill), grown by the
    /// margin into the rest of both layers' infill that the layer below does
    /// not print solid.
    fn internal_bridge(
        &self,
        span: &std::ops::Range<usize>,
        fill: &[u64],
        below: usize,
        shell: &[u64],
        covered_below: impl Fn(isize, f64, f64) -> Vec<u64>,
    ) -> f64 {
        let s = &self.settings;
        let m = span.len();
        let below_fill = &self.fills[below].words[span.clone()];
        if (0..m).all(|w| shell[w] & below_fill[w] == 0) {
            return 0.0;
        }
        let small = self.islands(below);
        let small_at = |at: usize| match small {
            Some((rows, small)) if rows.contains(&at) => small[at - rows.start],
            _ => 0,
        };
        let up = covered_below(1, s.top_layers, s.top_min);
        let down = covered_below(-1, s.bottom_layers, s.bottom_min);
        // Both layers' infill where the layer below is sparse.
        let sparse: Vec<u64> = (0..m)
            .map(|w| fill[w] & below_fill[w] & up[w] & down[w] & !small_at(span.start + w))
            .collect();
        let mut candidate = self.grid.empty();
        let mut any = false;
        for w in 0..m {
            let c = shell[w] & sparse[w];
            candidate.words[span.start + w] = c;
            any |= c != 0;
        }
        if !any {
            return 0.0;
        }
        let half = 1.5 * BRIDGE_WIDTH;
        let core = self.grid.erode(&candidate, half);
        let core = &core.words[span.clone()];
        grown(&self.grid, &sparse, core, half + s.margin)
    }

    /// Sample `k`'s infill rows (whole rows of words) and its small islands
    /// there, found once and kept for every later stack.
    fn islands(&self, k: usize) -> &SmallIslands {
        self.smalls[k].get_or_init(|| {
            let (rw, all) = (self.grid.row_words, &self.fills[k].words);
            let first = all.iter().position(|&w| w != 0)?;
            let end = all.iter().rposition(|&w| w != 0)?;
            let span = (first / rw) * rw..(end / rw + 1) * rw;
            let cells = (self.settings.small_area / (self.grid.px * self.grid.px)).ceil() as usize;
            let small = self.grid.small_parts(&all[span.clone()], cells);
            Some((span, small))
        })
    }

    /// One [`ShellAreas`] per sample: the shells of each layer height from
    /// the sections alone (a layer's figures a function of its bottom and top).
    pub fn table(&self) -> Vec<ShellAreas> {
        let (grid, s) = (&self.grid, &self.settings);
        let (solid_raster, fills) = (&self.sections, &self.fills);
        let n = solid_raster.len();
        let cell = grid.px * grid.px;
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
            // Everything below lies inside the infill region: only its rows count
            // (rows past them are empty to `opened`, `grown` and `small_parts`).
            let all = &fills[k].words;
            let Some((span, small)) = self.islands(k) else {
                return a;
            };
            let m = span.len();
            let fill = &all[span.clone()];
            // up[j] = cells covered by every section in k+1..=k+j (none past the top).
            for (dir, acc) in [(1isize, &mut *up), (-1isize, &mut *down)] {
                acc[0][..m].iter_mut().for_each(|w| *w = u64::MAX);
                for j in 1..=deepest {
                    let i = k as isize + dir * j as isize;
                    let (prev, next) = acc.split_at_mut(j);
                    let (prev, next) = (&prev[j - 1][..m], &mut next[0][..m]);
                    if i < 0 || i >= n as isize {
                        next.iter_mut().for_each(|w| *w = 0);
                    } else {
                        let r = &solid_raster[i as usize].words[span.clone()];
                        for w in 0..m {
                            next[w] = prev[w] & r[w];
                        }
                    }
                }
            }
            a.fill = count(fill.iter().copied()) * cell;
            let small_area = count((0..m).map(|w| fill[w] & small[w])) * cell;
            // Layers thinner than the reference height: a slicer counts shells in
            // layers, so such a layer under thicker ones is solid farther from the
            // surface than `layers` of its own heights. It gets the share
            // `h / reference` of the cells within `layers` reference heights of
            // a surface: the thin layers over a cell column then share `layers`
            // solid layers whatever their heights (their shares add up to the
            // band's depth), and a layer's time stays a function of its bottom
            // and top. Where the part is thinner than the band both ways (a deck,
            // a roof) the own-height window decides, as for thicker layers. The
            // bed is no surface here: the layers over it are counted in layers
            // where the layer's time is made.
            let (tt, tb) = (
                reach(s.top_layers, s.top_min, s.reference),
                reach(s.bottom_layers, s.bottom_min, s.reference),
            );
            let exposed_up: Vec<u64> = (0..m)
                .map(|w| if tt > 0 { fill[w] & !up[tt][w] } else { 0 })
                .collect();
            let below = tb.min(k);
            let exposed_down: Vec<u64> = (0..m)
                .map(|w| {
                    if below > 0 {
                        fill[w] & !down[below][w]
                    } else {
                        0
                    }
                })
                .collect();
            let slab: Vec<u64> = (0..m).map(|w| exposed_up[w] & exposed_down[w]).collect();
            let band = |e: &[u64]| -> f64 {
                let only: Vec<u64> = (0..m).map(|w| e[w] & !slab[w] & !small[w]).collect();
                count(opened(grid, &only).into_iter()) * cell
            };
            let (band_top, band_bottom) = (band(&exposed_up), band(&exposed_down));
            for j in 1..=MAX_STEPS {
                let (jt, jb) = (
                    reach(s.top_layers, s.top_min, j),
                    reach(s.bottom_layers, s.bottom_min, j),
                );
                let top: Vec<u64> = (0..m).map(|w| fill[w] & !up[j][w]).collect();
                let bottom: Vec<u64> = (0..m).map(|w| fill[w] & !down[j][w]).collect();
                a.top[j - 1] = grown(grid, fill, &opened(grid, &top), s.margin);
                a.bottom[j - 1] = grown(grid, fill, &opened(grid, &bottom), s.margin);
                let shell: Vec<u64> = (0..m)
                    .map(|w| {
                        let t = if jt > 0 { !up[jt][w] } else { 0 };
                        let b = if jb > 0 { !down[jb][w] } else { 0 };
                        fill[w] & (t | b) & !small[w]
                    })
                    .collect();
                let own = opened(grid, &shell);
                let own_area = grown(grid, fill, &own, s.margin);
                a.solid[j - 1] = if j >= s.reference {
                    own_area + small_area
                } else {
                    // The own window's cells in a slab and its growth into the
                    // rest, and the layer's share of the bands.
                    let in_slab = count((0..m).map(|w| own[w] & slab[w])) * cell;
                    let growth = own_area - count(own.iter().copied()) * cell;
                    let share = |r: usize, t: usize| if t > 0 { r as f64 / t as f64 } else { 0.0 };
                    let banded = share(jt, tt) * band_top + share(jb, tb) * band_bottom;
                    (in_slab + growth + banded + small_area).min(a.fill)
                };
            }
            a
        })
    }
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
        reference: 4,
    };

    fn grid() -> Grid {
        Grid::new(DVec2::splat(-10.0), DVec2::splat(10.0), 40_000.0)
    }

    /// The chamfer distance transform, two passes over the cells: what
    /// `erode` must equal.
    fn chamfer_eroded(grid: &Grid, r: &Raster, band: f64) -> Vec<bool> {
        let (nx, ny) = (grid.nx, grid.ny);
        let mut d: Vec<f64> = (0..nx * ny)
            .map(|i| {
                if grid.get(r, i % nx, i / nx) {
                    f64::INFINITY
                } else {
                    0.0
                }
            })
            .collect();
        let g = std::f64::consts::SQRT_2;
        let at = |d: &[f64], x: isize, y: isize| {
            if x < 0 || y < 0 || x >= nx as isize || y >= ny as isize {
                0.0
            } else {
                d[y as usize * nx + x as usize]
            }
        };
        for y in 0..ny as isize {
            for x in 0..nx as isize {
                let v = [(-1, 0, 1.0), (0, -1, 1.0), (-1, -1, g), (1, -1, g)]
                    .iter()
                    .map(|&(dx, dy, w)| at(&d, x + dx, y + dy) + w)
                    .fold(d[y as usize * nx + x as usize], f64::min);
                d[y as usize * nx + x as usize] = v;
            }
        }
        for y in (0..ny as isize).rev() {
            for x in (0..nx as isize).rev() {
                let v = [(1, 0, 1.0), (0, 1, 1.0), (1, 1, g), (-1, 1, g)]
                    .iter()
                    .map(|&(dx, dy, w)| at(&d, x + dx, y + dy) + w)
                    .fold(d[y as usize * nx + x as usize], f64::min);
                d[y as usize * nx + x as usize] = v;
            }
        }
        d.iter().map(|&v| v > band / grid.px).collect()
    }

    #[test]
    fn erosion_is_the_chamfer_distance() {
        // A square with a hole and a thin arm, at bands around the perimeters'.
        let arm = Contour {
            points: vec![
                DVec2::new(-9.0, 4.0),
                DVec2::new(9.0, 4.0),
                DVec2::new(9.0, 4.9),
                DVec2::new(-9.0, 4.9),
            ],
            closed: true,
        };
        let shapes = [vec![square(7.3, false), square(3.1, true)], vec![arm]];
        let g = grid();
        for contours in &shapes {
            let r = g.fill(contours);
            for band in [0.0, 0.2, 0.45, 1.35, 2.0, 3.7] {
                let want = chamfer_eroded(&g, &r, band);
                let got = g.erode(&r, band);
                let differ = (0..g.nx * g.ny)
                    .filter(|&i| g.get(&got, i % g.nx, i / g.nx) != want[i])
                    .count();
                assert_eq!(differ, 0, "band {band}");
                assert!(want.iter().any(|&k| k) || band > 0.4);
            }
        }
    }

    #[test]
    fn small_parts_are_the_small_islands() {
        // A 12 mm square with a 4 mm square hole, a 2 mm square island in the
        // hole and a U shape whose arms meet only at its base.
        let at = |x0: f64, y0: f64, x1: f64, y1: f64| Contour {
            points: vec![
                DVec2::new(x0, y0),
                DVec2::new(x1, y0),
                DVec2::new(x1, y1),
                DVec2::new(x0, y1),
            ],
            closed: true,
        };
        let hole = |c: Contour| Contour {
            points: c.points.into_iter().rev().collect(),
            closed: true,
        };
        let u = Contour {
            points: [(4.0, 4.0), (9.0, 4.0), (9.0, 9.0), (8.0, 9.0), (8.0, 5.0)]
                .into_iter()
                .chain([(5.0, 5.0), (5.0, 9.0), (4.0, 9.0)])
                .map(|(x, y)| DVec2::new(x, y))
                .collect(),
            closed: true,
        };
        let g = grid();
        let r = g.fill(&[
            at(-9.0, -9.0, 3.0, 3.0),
            hole(at(-5.0, -5.0, -1.0, -1.0)),
            at(-4.0, -4.0, -2.0, -2.0),
            u,
        ]);
        let cell = g.px * g.px;
        let area = |w: &[u64]| count(w.iter().copied()) * cell;
        // Under 5 mm²: only the 4 mm² island; under 20 mm²: the U (13 mm²) too.
        let small = g.small_parts(&r.words, (5.0 / cell) as usize);
        assert!((area(&small) - 4.0).abs() < 0.3, "{}", area(&small));
        let small = g.small_parts(&r.words, (20.0 / cell) as usize);
        assert!((area(&small) - 17.0).abs() < 0.6, "{}", area(&small));
        let none = g.small_parts(&r.words, 1);
        assert_eq!(area(&none), 0.0);
    }

    #[test]
    fn thin_layers_share_the_shells_of_a_top() {
        // A 20 mm square block 4 mm tall (80 samples); layers summed down
        // from its top: whatever their heights, about three layers' worth of
        // the infill region is solid under the top (a slicer counts three).
        let sections: Vec<Vec<Contour>> = (0..80).map(|_| vec![square(10.0, false)]).collect();
        let t = shell_table(&grid(), &sections, &SETTINGS);
        let fill = t[40].fill;
        // Layers of `steps[i]` samples, from the top down; their solid areas summed.
        let solid = |steps: &[usize]| -> f64 {
            let mut top = 80;
            steps
                .iter()
                .map(|&j| {
                    let mid = top - j / 2 - 1;
                    top -= j;
                    t[mid].solid[j - 1]
                })
                .sum()
        };
        let uniform = solid(&[4; 12]) / fill;
        let thin = solid(&[2; 24]) / fill;
        // A thick top layer over thin ones: their own height's window (three
        // of 0.1 mm, from below a 0.3 mm layer) would leave them all sparse.
        let mixed = solid(&[6, 2, 2, 2, 2, 2, 2, 2, 2, 2, 2, 2, 2, 2, 2, 2, 2, 2]) / fill;
        for (name, n) in [("uniform", uniform), ("thin", thin)] {
            assert!((n - 3.0).abs() < 0.35, "{name}: {n} layers' worth");
        }
        // The thick layer counts once but takes its height out of the band
        // the thin ones share: 2.5 of the three (its own window alone: 1).
        assert!((2.2..3.35).contains(&mixed), "mixed: {mixed} layers' worth");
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
