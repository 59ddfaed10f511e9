//! Cross-sections of a mesh at given heights: the contour length and the
//! enclosed area at each layer's mid-height (where slicers take the layer's
//! outline), the inputs of the print-time model ([`crate::print_time`]).
//!
//! ## One pass over the facets
//! A facet crosses the plane `z = c` when one of its vertices lies below
//! (`z < c`) and one at or above (`z ≥ c`); the heights it crosses are found
//! by two binary searches in the sorted heights, and its segment is added to
//! each of those sections. So every facet is visited once, whatever the number
//! of sections, and the work is the number of facet-section crossings: the
//! sweep over z-sorted facets without the sort.
//!
//! Each segment is oriented by the facet's normal (material on its left seen
//! from above), so the shoelace sum over the segments is the enclosed area,
//! holes subtracted, without chaining segments into loops. The point where a
//! mesh edge meets the plane is computed from the edge's vertices in a fixed
//! order, so the two facets sharing the edge produce bit-identical points.
//!
//! ## Slightly open meshes
//! On a closed mesh every segment end is another segment's start. Each section
//! keeps an exact integer checksum (hashes of the ends minus hashes of the
//! starts); a section whose checksum is not zero has open contour ends. Only
//! for those sections are the segments collected (a second pass over the
//! facets) and each dangling end joined to the nearest dangling start within
//! the gap tolerance by a straight segment, which adds to both the length and
//! the area: the contour a slicer's gap closing would make. [`Sections::closed_gaps`]
//! counts the joins, [`Sections::open_ends`] the ends left open (farther than
//! the tolerance; their section's figures then miss the missing piece).
//!
//! ```
//! use varilayer::{section::sections_at, shapes};
//! let s = sections_at(&shapes::cuboid(20.0, 10.0, 5.0), &[2.5]);
//! assert!((s.sections[0].length - 60.0).abs() < 1e-9);
//! assert!((s.sections[0].area - 200.0).abs() < 1e-9);
//! ```

use glam::{DVec2, DVec3};

use crate::mesh::Mesh;
use crate::stack::LayerStack;

/// Gaps up to this wide are closed by default, mm (PrusaSlicer closes
/// slice gaps up to its `slice_closing_radius` 0.049 mm; a missing facet on a
/// fine mesh leaves gaps up to the facet's size, so this is wider).
pub const GAP_TOLERANCE: f64 = 2.0;

/// One cross-section.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Section {
    /// Height of the plane above the mesh's lowest point, mm.
    pub z: f64,
    /// Total contour length (outer outlines and holes), mm.
    pub length: f64,
    /// Enclosed area (holes subtracted), mm².
    pub area: f64,
}

/// The sections at a list of heights, with what was done about open contours.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Sections {
    /// One section per height, in the order the heights were given.
    pub sections: Vec<Section>,
    /// Gaps in the contours that were closed by a straight segment.
    pub closed_gaps: usize,
    /// Dangling contour ends with no partner within the gap tolerance.
    pub open_ends: usize,
}

impl Sections {
    /// The contour lengths, mm.
    pub fn lengths(&self) -> Vec<f64> {
        self.sections.iter().map(|s| s.length).collect()
    }
    /// The areas, mm².
    pub fn areas(&self) -> Vec<f64> {
        self.sections.iter().map(|s| s.area).collect()
    }
}

/// Sections of `mesh` at heights measured from its lowest vertex (any order),
/// closing gaps up to [`GAP_TOLERANCE`].
pub fn sections_at(mesh: &Mesh, heights: &[f64]) -> Sections {
    sections_with_tolerance(mesh, heights, GAP_TOLERANCE)
}

/// The section at each layer's mid-height.
pub fn stack_sections(mesh: &Mesh, stack: &LayerStack) -> Sections {
    let mids: Vec<f64> = stack.layers().map(|(b, t)| 0.5 * (b + t)).collect();
    sections_at(mesh, &mids)
}

/// The closed contours (loops) of one section.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LoopStats {
    /// Height of the plane above the mesh's lowest point, mm.
    pub z: f64,
    /// Number of loops (outlines and holes; an open chain counts as one).
    pub loops: usize,
    /// Total length of the loops no longer than the given limit, mm.
    pub short_length: f64,
}

/// The heights (above the mesh's lowest vertex) as planes in the mesh's own
/// frame, ascending, with the order that sorts them.
fn planes_for(mesh: &Mesh, heights: &[f64]) -> (Vec<usize>, Vec<f64>) {
    let bottom = mesh
        .triangles
        .iter()
        .flatten()
        .map(|v| v.z)
        .fold(f64::INFINITY, f64::min);
    let mut order: Vec<usize> = (0..heights.len()).collect();
    order.sort_by(|&a, &b| heights[a].total_cmp(&heights[b]));
    let planes: Vec<f64> = order.iter().map(|&i| heights[i] + bottom).collect();
    (order, planes)
}

/// One contour of a section, chained from the facets' segments.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Contour {
    /// The segments' start points in order; a closed contour returns to the first.
    pub points: Vec<DVec2>,
    /// Whether the last segment ends at the first point.
    pub closed: bool,
}

impl Contour {
    /// Length along the points (and back to the first when closed), mm.
    pub fn length(&self) -> f64 {
        let open: f64 = self.points.windows(2).map(|w| (w[1] - w[0]).length()).sum();
        match (self.closed, self.points.first(), self.points.last()) {
            (true, Some(&a), Some(&b)) => open + (a - b).length(),
            _ => open,
        }
    }

    /// Signed enclosed area (positive counter-clockwise: an outline; negative:
    /// a hole), mm²; an open chain is closed by a straight segment.
    pub fn signed_area(&self) -> f64 {
        let n = self.points.len();
        0.5 * (0..n)
            .map(|i| self.points[i].perp_dot(self.points[(i + 1) % n]))
            .sum::<f64>()
    }
}

/// Chains each section's segments into contours (matching exact end and
/// start points, as the facets of a closed mesh give them): what the contour
/// length alone cannot tell, such as how many islands and small holes a layer
/// has and where its corners are. Slower than [`sections_at`] (it keeps the
/// segments), so meant for a few hundred heights.
pub fn section_contours(mesh: &Mesh, heights: &[f64]) -> Vec<Vec<Contour>> {
    let (order, planes) = planes_for(mesh, heights);
    let mut segments: Vec<Vec<(DVec2, DVec2)>> = vec![Vec::new(); planes.len()];
    for tri in &mesh.triangles {
        for_each_crossing(tri, &planes, |k, p, q| segments[k].push((p, q)));
    }
    // Each section chains on its own: on every core.
    let chained = crate::cores::in_order(segments.len(), |k| chain(&segments[k]));
    let mut out = vec![Vec::new(); heights.len()];
    for (k, contours) in chained.into_iter().enumerate() {
        out[order[k]] = contours;
    }
    out
}

/// A point's exact bits (+0.0 for −0.0: the same point).
fn point_key(p: DVec2) -> (u64, u64) {
    ((p.x + 0.0).to_bits(), (p.y + 0.0).to_bits())
}

/// Hashes the exact-bits point keys with [`point_hash`]'s mix: the keys are
/// not chosen by anyone, so a keyed hash buys nothing (SipHash was a quarter
/// of the chaining).
#[derive(Default)]
struct PointHasher(u64);

impl std::hash::Hasher for PointHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(b as u64);
        }
    }
    fn write_u64(&mut self, x: u64) {
        self.0 = mix64(self.0 ^ x);
    }
}

type PointMap<V> =
    std::collections::HashMap<(u64, u64), V, std::hash::BuildHasherDefault<PointHasher>>;

/// One section's segments chained into contours.
fn chain(segs: &[(DVec2, DVec2)]) -> Vec<Contour> {
    let mut starts: PointMap<usize> = PointMap::default();
    starts.reserve(segs.len());
    for (i, s) in segs.iter().enumerate() {
        starts.insert(point_key(s.0), i);
    }
    let mut is_end: PointMap<()> = PointMap::default();
    is_end.reserve(segs.len());
    for s in segs {
        is_end.insert(point_key(s.1), ());
    }
    let mut seen = vec![false; segs.len()];
    let mut contours = Vec::new();
    // Open chains from their first segment, then the closed loops.
    let (open, closed): (Vec<usize>, Vec<usize>) =
        (0..segs.len()).partition(|&i| !is_end.contains_key(&point_key(segs[i].0)));
    for i in open.into_iter().chain(closed) {
        if seen[i] {
            continue;
        }
        let mut c = Contour::default();
        let mut j = i;
        loop {
            seen[j] = true;
            c.points.push(segs[j].0);
            match starts.get(&point_key(segs[j].1)) {
                Some(&n) if n == i => {
                    c.closed = true;
                    break;
                }
                Some(&n) if !seen[n] => j = n,
                _ => {
                    c.points.push(segs[j].1);
                    break;
                }
            }
        }
        contours.push(c);
    }
    contours
}

/// Counts each section's loops (outlines and holes; an open chain counts as
/// one) and the length of those no longer than `short`, from
/// [`section_contours`].
pub fn loop_stats(mesh: &Mesh, heights: &[f64], short: f64) -> Vec<LoopStats> {
    section_contours(mesh, heights)
        .iter()
        .zip(heights)
        .map(|(cs, &z)| LoopStats {
            z,
            loops: cs.len(),
            short_length: cs.iter().map(Contour::length).filter(|&l| l <= short).sum(),
        })
        .collect()
}

/// Per-section running sums.
#[derive(Clone, Copy, Default)]
struct Acc {
    length: f64,
    /// Twice the signed area.
    area2: f64,
    /// Σ hash(end) − Σ hash(start), wrapping: zero on closed contours.
    check: u64,
}

/// [`sections_at`] with a chosen gap tolerance (mm; 0 closes nothing).
pub fn sections_with_tolerance(mesh: &Mesh, heights: &[f64], tolerance: f64) -> Sections {
    let (order, planes) = planes_for(mesh, heights);
    let mut acc = vec![Acc::default(); planes.len()];
    for tri in &mesh.triangles {
        for_each_crossing(tri, &planes, |k, p, q| {
            let a = &mut acc[k];
            a.length += (q - p).length();
            a.area2 += p.perp_dot(q);
            a.check = a
                .check
                .wrapping_add(point_hash(q))
                .wrapping_sub(point_hash(p));
        });
    }
    let open: Vec<usize> = (0..planes.len()).filter(|&k| acc[k].check != 0).collect();
    let mut out = Sections::default();
    if !open.is_empty() {
        let mut slot = vec![usize::MAX; planes.len()];
        for (s, &k) in open.iter().enumerate() {
            slot[k] = s;
        }
        let mut segments: Vec<Vec<(DVec2, DVec2)>> = vec![Vec::new(); open.len()];
        for tri in &mesh.triangles {
            for_each_crossing(tri, &planes, |k, p, q| {
                if slot[k] != usize::MAX {
                    segments[slot[k]].push((p, q));
                }
            });
        }
        for (s, &k) in open.iter().enumerate() {
            let (joins, left) = close_gaps(&segments[s], tolerance);
            for (e, st) in &joins {
                acc[k].length += (*st - *e).length();
                acc[k].area2 += e.perp_dot(*st);
            }
            out.closed_gaps += joins.len();
            out.open_ends += left;
        }
    }
    let mut sections = vec![Section::default(); heights.len()];
    for (k, &i) in order.iter().enumerate() {
        sections[i] = Section {
            z: heights[i],
            length: acc[k].length,
            // An inside-out mesh gives the negative area.
            area: 0.5 * acc[k].area2.abs(),
        };
    }
    out.sections = sections;
    out
}

/// Calls `f(k, p, q)` for each plane `k` the facet crosses, with its segment
/// oriented so that the material is on the left seen from above.
#[inline]
fn for_each_crossing(tri: &[DVec3; 3], planes: &[f64], mut f: impl FnMut(usize, DVec2, DVec2)) {
    let [a, b, c] = *tri;
    let lo = a.z.min(b.z).min(c.z);
    let hi = a.z.max(b.z).max(c.z);
    // Planes c with lo < c ≤ hi.
    let first = planes.partition_point(|&z| z <= lo);
    if first >= planes.len() || planes[first] > hi {
        return;
    }
    let n = (b - a).cross(c - a);
    // The contour's direction: e_z × n (counter-clockwise around material).
    let tangent = DVec2::new(-n.y, n.x);
    for (k, &z) in planes.iter().enumerate().skip(first) {
        if z > hi {
            break;
        }
        let below = [a.z < z, b.z < z, c.z < z];
        let mut pts = [DVec2::ZERO; 2];
        let mut m = 0;
        for (i, j) in [(0, 1), (1, 2), (2, 0)] {
            if below[i] != below[j] && m < 2 {
                pts[m] = edge_point(tri[i], tri[j], z);
                m += 1;
            }
        }
        if m < 2 {
            continue;
        }
        let (p, q) = if (pts[1] - pts[0]).dot(tangent) >= 0.0 {
            (pts[0], pts[1])
        } else {
            (pts[1], pts[0])
        };
        if p != q {
            f(k, p, q);
        }
    }
}

/// Where the edge meets the plane, from its vertices in a fixed order so both
/// facets of the edge get the same bits.
#[inline]
fn edge_point(u: DVec3, v: DVec3, z: f64) -> DVec2 {
    let (p, q) = if (u.z, u.x, u.y) <= (v.z, v.x, v.y) {
        (u, v)
    } else {
        (v, u)
    };
    let t = (z - p.z) / (q.z - p.z);
    DVec2::new(p.x + t * (q.x - p.x), p.y + t * (q.y - p.y))
}

/// A 64-bit mix of a point's exact bits (splitmix64 finaliser).
#[inline]
fn point_hash(p: DVec2) -> u64 {
    // +0.0 for −0.0: the same point.
    let bits = |x: f64| (x + 0.0).to_bits();
    mix64(bits(p.x) ^ mix64(bits(p.y)))
}

/// The splitmix64 finaliser.
#[inline]
fn mix64(mut x: u64) -> u64 {
    x ^= x >> 30;
    x = x.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x ^= x >> 27;
    x = x.wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// The joins `(end, start)` that close a section's gaps (nearest pairs first,
/// each at most `tolerance` long) and the number of ends left open.
fn close_gaps(segments: &[(DVec2, DVec2)], tolerance: f64) -> (Vec<(DVec2, DVec2)>, usize) {
    use std::collections::HashMap;
    let key = |p: DVec2| ((p.x + 0.0).to_bits(), (p.y + 0.0).to_bits());
    // Net count per point: +1 per segment end, −1 per start.
    let mut net: HashMap<(u64, u64), (DVec2, i32)> = HashMap::new();
    for &(p, q) in segments {
        net.entry(key(q)).or_insert((q, 0)).1 += 1;
        net.entry(key(p)).or_insert((p, 0)).1 -= 1;
    }
    let mut ends = Vec::new();
    let mut starts = Vec::new();
    for &(p, c) in net.values() {
        for _ in 0..c.max(0) {
            ends.push(p);
        }
        for _ in 0..(-c).max(0) {
            starts.push(p);
        }
    }
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, e) in ends.iter().enumerate() {
        for (j, s) in starts.iter().enumerate() {
            let d = (*s - *e).length();
            if d <= tolerance {
                pairs.push((d, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut used_e = vec![false; ends.len()];
    let mut used_s = vec![false; starts.len()];
    let mut joins = Vec::new();
    for (_, i, j) in pairs {
        if !used_e[i] && !used_s[j] {
            used_e[i] = true;
            used_s[j] = true;
            joins.push((ends[i], starts[j]));
        }
    }
    let left = ends.len() + starts.len() - 2 * joins.len();
    (joins, left)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes;
    use std::f64::consts::PI;

    fn close(a: f64, b: f64, tol: f64) {
        assert!(
            (a - b).abs() <= tol * b.abs().max(1.0),
            "{a} vs {b} (tol {tol})"
        );
    }

    #[test]
    fn box_sections_are_exact() {
        let m = shapes::cuboid(20.0, 10.0, 5.0);
        let s = sections_at(&m, &[0.1, 2.5, 4.9, 3.0]);
        for sec in &s.sections {
            close(sec.length, 60.0, 1e-12);
            close(sec.area, 200.0, 1e-12);
        }
        assert_eq!(s.sections[3].z, 3.0);
        assert_eq!((s.closed_gaps, s.open_ends), (0, 0));
        // Outside the solid: nothing.
        let out = sections_at(&m, &[5.5]);
        assert_eq!(out.sections[0].area, 0.0);
    }

    #[test]
    fn prism_converges_to_the_circle() {
        let r = 10.0;
        let mut last = f64::INFINITY;
        for n in [16, 64, 256, 1024] {
            let s = sections_at(&shapes::prism(r, 5.0, n), &[2.5]).sections[0];
            // The inscribed polygon, exactly.
            let nn = n as f64;
            close(s.area, 0.5 * nn * r * r * (2.0 * PI / nn).sin(), 1e-12);
            close(s.length, 2.0 * nn * r * (PI / nn).sin(), 1e-12);
            // And the circle, at a tolerance that shrinks like 1/n².
            let err = (s.area - PI * r * r).abs() / (PI * r * r);
            assert!(err < 7.0 / (nn * nn), "n {n}: {err}");
            assert!(err < last);
            last = err;
        }
    }

    #[test]
    fn sphere_converges_to_the_analytic_section() {
        let r = 10.0;
        for (rings, segs, tol) in [(16, 32, 0.05), (64, 128, 4e-3), (256, 512, 3e-4)] {
            let m = shapes::sphere(r, rings, segs);
            let zs: Vec<f64> = (1..20).map(|i| i as f64).collect();
            let s = sections_at(&m, &zs);
            for sec in &s.sections {
                let rz2 = r * r - (sec.z - r).powi(2);
                close(sec.area, PI * rz2, tol * 10.0);
                close(sec.length, 2.0 * PI * rz2.sqrt(), tol * 10.0);
            }
            // The seam's vertices (angle 0 and 2π) differ in the last bits:
            // those hairline gaps are closed, none is left open.
            assert_eq!(s.open_ends, 0);
        }
    }

    #[test]
    fn holes_subtract_and_open_meshes_are_closed() {
        // A tube: outer prism minus an inner, inverted prism.
        let outer = shapes::prism(10.0, 5.0, 256);
        let mut inner = shapes::prism(5.0, 5.0, 256);
        for t in &mut inner.triangles {
            t.swap(1, 2);
        }
        let tube = shapes::merge(&[outer.clone(), inner]);
        let s = sections_at(&tube, &[2.0]).sections[0];
        let want = sections_at(&outer, &[2.0]).sections[0].area * 0.75;
        close(s.area, want, 1e-9);
        // Drop two wall facets: the gap is closed by a chord, as the facet was flat.
        let mut open = outer.clone();
        let whole = sections_at(&open, &[2.0]);
        let full = whole.sections[0];
        open.triangles.retain(|t| {
            let c = (t[0] + t[1] + t[2]) / 3.0;
            !(c.z > 0.1 && c.z < 4.9 && c.y > 9.0 && c.x > 0.0 && c.x < 0.2)
        });
        assert!(open.triangles.len() < outer.triangles.len());
        let s = sections_at(&open, &[2.0]);
        // One more than the seam's hairline gap.
        assert_eq!(s.closed_gaps, whole.closed_gaps + 1);
        assert_eq!(s.open_ends, 0);
        close(s.sections[0].area, full.area, 1e-9);
        close(s.sections[0].length, full.length, 1e-9);
        // With no tolerance the gap stays open and is counted.
        let s = sections_with_tolerance(&open, &[2.0], 0.0);
        assert_eq!(s.closed_gaps, 0);
        assert_eq!(s.open_ends, 2 * (whole.closed_gaps + 1));
    }

    #[test]
    fn loops_are_counted_and_measured() {
        let big = shapes::prism(10.0, 5.0, 64);
        let mut small = shapes::prism(2.0, 5.0, 64);
        for t in &mut small.triangles {
            for v in t.iter_mut() {
                v.x += 20.0;
            }
        }
        let both = shapes::merge(&[big, small]);
        let l = loop_stats(&both, &[2.5, 7.0], 20.0);
        assert_eq!(l[0].loops, 2);
        let small_len = sections_at(&shapes::prism(2.0, 5.0, 64), &[2.5]).sections[0].length;
        // The seam's hairline gap splits no loop's length.
        close(l[0].short_length, small_len, 1e-9);
        assert_eq!((l[1].loops, l[1].short_length), (0, 0.0));
    }

    #[test]
    fn vertex_on_the_plane_is_counted_once() {
        // The cube's vertices lie at z = 0 and z = 10; a plane through the
        // mid-edges of a subdivided cube meets vertices exactly.
        let m = shapes::subdivide(&shapes::cube_for_tests(), 2);
        let s = sections_at(&m, &[5.0, 2.5]);
        for sec in &s.sections {
            close(sec.area, 100.0, 1e-12);
            close(sec.length, 40.0, 1e-12);
        }
        assert_eq!(s.open_ends, 0);
    }
}
