//! Surface analysis (paper sections II, IV and the pre-sorting of section V):
//! per facet its z-span, `|n_z|` and area, computed from the vertices (stored
//! STL normals are never trusted), sorted by the facet's lowest z.

use crate::mesh::Mesh;

/// What adaptive slicing needs to know about one facet.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Facet {
    /// Lowest z of the facet's vertices, mm.
    pub z_min: f64,
    /// Highest z of the facet's vertices, mm.
    pub z_max: f64,
    /// `|n_z|` of the unit normal (`sin θ` in the paper): 0 vertical, 1 horizontal.
    pub n_z: f64,
    /// Facet area, mm².
    pub area: f64,
}

/// The facets of a mesh, sorted by `z_min` (ties by `z_max`), with zero-area
/// facets left out: they have no normal and no surface to protect.
#[derive(Clone, Debug, Default)]
pub struct Surface {
    /// Sorted facets.
    pub facets: Vec<Facet>,
    /// Height of the mesh; facet z values are shifted so the lowest vertex is at 0.
    pub height: f64,
    /// Number of zero-area facets that were dropped.
    pub degenerate: usize,
}

impl Surface {
    /// Analyses a mesh. Cost: one pass over the facets plus a sort; above
    /// 100k facets the two halves are analysed and sorted on two threads and
    /// merged (the order is a total order, so the result does not depend on
    /// the split).
    pub fn new(mesh: &Mesh) -> Surface {
        let tris = &mesh.triangles;
        let (bottom, top) = tris
            .iter()
            .flatten()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v.z), hi.max(v.z))
            });
        if !bottom.is_finite() {
            return Surface::default();
        }
        let (facets, degenerate) = if tris.len() > 100_000 {
            let (a, b) = tris.split_at(tris.len() / 2);
            let ((fa, da), (fb, db)) = std::thread::scope(|sc| {
                let h = sc.spawn(|| analyse_sorted(a, bottom, top - bottom));
                let rb = analyse_sorted(b, bottom, top - bottom);
                (h.join().expect("analysis thread"), rb)
            });
            (merge_sorted(fa, fb), da + db)
        } else {
            analyse_sorted(tris, bottom, top - bottom)
        };
        Surface {
            facets,
            height: top - bottom,
            degenerate,
        }
    }

    /// Total surface area, mm².
    pub fn area(&self) -> f64 {
        self.facets.iter().map(|f| f.area).sum()
    }
}

/// Facets of `tris` relative to `bottom` (so z = 0 is the mesh's lowest
/// vertex, whatever the file's origin), zero-area ones dropped, sorted.
fn analyse_sorted(tris: &[[glam::DVec3; 3]], bottom: f64, span: f64) -> (Vec<Facet>, usize) {
    let mut facets = Vec::with_capacity(tris.len());
    let mut degenerate = 0;
    for &[a, b, c] in tris {
        let n = (b - a).cross(c - a);
        let len = n.length();
        // Relative threshold: a sliver far from the origin still has a
        // meaningful normal as long as its cross product is not rounding noise.
        let scale = (b - a).length_squared().max((c - a).length_squared());
        if len.is_nan() || len <= 1e-12 * scale || len == 0.0 {
            degenerate += 1;
            continue;
        }
        facets.push(Facet {
            z_min: a.z.min(b.z).min(c.z) - bottom,
            z_max: a.z.max(b.z).max(c.z) - bottom,
            n_z: (n.z / len).abs(),
            area: 0.5 * len,
        });
    }
    (bucket_sort(facets, span), degenerate)
}

/// Sorts facets by [`order`]: a counting sort into about one bucket per four
/// facets by `z_min`, then a comparison sort inside each bucket. Linear for
/// meshes whose facets spread over z, which all real ones do; a comparison
/// sort of the whole array cost 4× more instructions on 3DBenchy.
fn bucket_sort(facets: Vec<Facet>, span: f64) -> Vec<Facet> {
    let n = facets.len();
    if n < 64 || span.is_nan() || span <= 0.0 {
        let mut f = facets;
        f.sort_unstable_by(order);
        return f;
    }
    let buckets = n / 4;
    let scale = buckets as f64 / span;
    let bucket = |f: &Facet| ((f.z_min * scale) as usize).min(buckets - 1);
    let mut start = vec![0usize; buckets + 1];
    for f in &facets {
        start[bucket(f) + 1] += 1;
    }
    for i in 0..buckets {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut out = vec![
        Facet {
            z_min: 0.0,
            z_max: 0.0,
            n_z: 0.0,
            area: 0.0
        };
        n
    ];
    for f in facets {
        let b = bucket(&f);
        out[fill[b]] = f;
        fill[b] += 1;
    }
    for w in start.windows(2) {
        if w[1] - w[0] > 1 {
            out[w[0]..w[1]].sort_unstable_by(order);
        }
    }
    out
}

/// The total order facets are sorted in: by `z_min`, then the other fields.
/// All fields are ≥ +0.0 here, so their bit patterns order like the values
/// and an integer compare does (the sort is the analysis's hot spot).
fn order(p: &Facet, q: &Facet) -> std::cmp::Ordering {
    let key = |f: &Facet| (f.z_min.to_bits(), f.z_max.to_bits());
    key(p)
        .cmp(&key(q))
        .then_with(|| (p.n_z.to_bits(), p.area.to_bits()).cmp(&(q.n_z.to_bits(), q.area.to_bits())))
}

fn merge_sorted(a: Vec<Facet>, b: Vec<Facet>) -> Vec<Facet> {
    let mut out = Vec::with_capacity(a.len() + b.len());
    let (mut i, mut j) = (0, 0);
    while i < a.len() && j < b.len() {
        if order(&a[i], &b[j]).is_le() {
            out.push(a[i]);
            i += 1;
        } else {
            out.push(b[j]);
            j += 1;
        }
    }
    out.extend_from_slice(&a[i..]);
    out.extend_from_slice(&b[j..]);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    #[test]
    fn normal_from_vertices_not_stored() {
        // A 45° facet: |n_z| = sin 45°.
        let m = Mesh {
            triangles: vec![
                [
                    DVec3::new(0.0, 0.0, 0.0),
                    DVec3::new(1.0, 0.0, 0.0),
                    DVec3::new(0.0, 1.0, 1.0),
                ],
                // zero-area sliver (collinear)
                [
                    DVec3::new(0.0, 0.0, 0.0),
                    DVec3::new(1.0, 1.0, 1.0),
                    DVec3::new(2.0, 2.0, 2.0),
                ],
            ],
        };
        let s = Surface::new(&m);
        assert_eq!(s.facets.len(), 1);
        assert_eq!(s.degenerate, 1);
        assert!((s.facets[0].n_z - 0.5f64.sqrt()).abs() < 1e-15);
        assert!((s.facets[0].area - 0.5 * 2f64.sqrt()).abs() < 1e-15);
        assert_eq!(s.height, 2.0);
    }

    #[test]
    fn two_thread_split_equals_one_pass() {
        let mesh = crate::shapes::sphere(5.0, 200, 300);
        assert!(mesh.len() > 100_000);
        let s = Surface::new(&mesh);
        let (one, deg) = analyse_sorted(&mesh.triangles, 0.0, 10.0);
        assert_eq!(s.facets, one);
        assert_eq!(s.degenerate, deg);
    }
}
