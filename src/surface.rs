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
    /// Analyses a mesh. Cost: one pass over the facets plus a sort.
    pub fn new(mesh: &Mesh) -> Surface {
        let mut facets = Vec::with_capacity(mesh.len());
        let mut degenerate = 0;
        let mut top = f64::NEG_INFINITY;
        let mut bottom = f64::INFINITY;
        for t in &mesh.triangles {
            let [a, b, c] = *t;
            let z_min = a.z.min(b.z).min(c.z);
            let z_max = a.z.max(b.z).max(c.z);
            top = top.max(z_max);
            bottom = bottom.min(z_min);
            let n = (b - a).cross(c - a);
            let len = n.length();
            // Relative threshold: a sliver far from the origin still has a
            // meaningful normal as long as its cross product is not rounding noise.
            let scale = (b - a).length_squared().max((c - a).length_squared());
            if !(len > 1e-12 * scale) || len == 0.0 {
                degenerate += 1;
                continue;
            }
            facets.push(Facet {
                z_min,
                z_max,
                n_z: (n.z / len).abs(),
                area: 0.5 * len,
            });
        }
        facets.sort_unstable_by(|p, q| {
            p.z_min
                .total_cmp(&q.z_min)
                .then(p.z_max.total_cmp(&q.z_max))
        });
        // The stack is computed in the mesh's own frame with z = 0 at its
        // lowest vertex, whatever the file's origin.
        if bottom.is_finite() && bottom != 0.0 {
            for f in &mut facets {
                f.z_min -= bottom;
                f.z_max -= bottom;
            }
        }
        Surface {
            facets,
            height: if top.is_finite() { top - bottom } else { 0.0 },
            degenerate,
        }
    }

    /// Total surface area, mm².
    pub fn area(&self) -> f64 {
        self.facets.iter().map(|f| f.area).sum()
    }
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
}
