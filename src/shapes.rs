//! Generated meshes with known analytic answers: the fixtures of the tests, the
//! benchmarks and the bundled example. Every solid is closed and outward-facing.
//!
//! ```
//! let cone = varilayer::shapes::cone(45.0, 10.0, 64);
//! assert!(cone.validate().is_ok());
//! assert!((cone.height() - 10.0).abs() < 1e-9);
//! ```

use std::f64::consts::PI;

use glam::DVec3;

use crate::mesh::Mesh;

/// An axis-aligned box `[0, sx] × [0, sy] × [0, sz]` (12 facets).
pub fn cuboid(sx: f64, sy: f64, sz: f64) -> Mesh {
    let p = |x: f64, y: f64, z: f64| DVec3::new(x * sx, y * sy, z * sz);
    let c = [
        p(0., 0., 0.),
        p(1., 0., 0.),
        p(1., 1., 0.),
        p(0., 1., 0.),
        p(0., 0., 1.),
        p(1., 0., 1.),
        p(1., 1., 1.),
        p(0., 1., 1.),
    ];
    let quads = [
        [0, 3, 2, 1],
        [4, 5, 6, 7],
        [0, 1, 5, 4],
        [1, 2, 6, 5],
        [2, 3, 7, 6],
        [3, 0, 4, 7],
    ];
    let mut triangles = Vec::with_capacity(12);
    for q in quads {
        triangles.push([c[q[0]], c[q[1]], c[q[2]]]);
        triangles.push([c[q[0]], c[q[2]], c[q[3]]]);
    }
    Mesh { triangles }
}

/// A surface of revolution around the z axis through the profile points
/// `(radius, z)` from bottom to top, with `segments` around; flat caps close
/// the ends where the radius is not zero.
pub fn revolve(profile: &[(f64, f64)], segments: usize) -> Mesh {
    let ring = |r: f64, z: f64, k: usize| {
        let a = 2.0 * PI * k as f64 / segments as f64;
        DVec3::new(r * a.cos(), r * a.sin(), z)
    };
    let mut triangles = Vec::new();
    for w in profile.windows(2) {
        let ((r0, z0), (r1, z1)) = (w[0], w[1]);
        for k in 0..segments {
            let (a0, a1) = (ring(r0, z0, k), ring(r0, z0, k + 1));
            let (b0, b1) = (ring(r1, z1, k), ring(r1, z1, k + 1));
            // A quad between two rings; where a ring is the axis (an apex)
            // the quad is one triangle.
            if r0 > 0.0 {
                triangles.push([a0, a1, b1]);
            }
            if r1 > 0.0 {
                triangles.push([a0, b1, b0]);
            }
        }
    }
    let (rb, zb) = profile[0];
    let (rt, zt) = profile[profile.len() - 1];
    for k in 0..segments {
        if rb > 0.0 {
            triangles.push([
                DVec3::new(0.0, 0.0, zb),
                ring(rb, zb, k + 1),
                ring(rb, zb, k),
            ]);
        }
        if rt > 0.0 {
            triangles.push([
                DVec3::new(0.0, 0.0, zt),
                ring(rt, zt, k),
                ring(rt, zt, k + 1),
            ]);
        }
    }
    triangles.retain(|t| (t[1] - t[0]).cross(t[2] - t[0]).length() > 0.0);
    Mesh { triangles }
}

/// A vertical prism (cylinder) of radius `r` and height `h`: walls with n_z = 0.
pub fn prism(r: f64, h: f64, segments: usize) -> Mesh {
    revolve(&[(r, 0.0), (r, h)], segments)
}

/// A cone standing on its base, whose flank makes `half_angle_deg` with the
/// axis, so the flank's `|n_z| = sin(half_angle)`.
pub fn cone(half_angle_deg: f64, height: f64, segments: usize) -> Mesh {
    let r = height * half_angle_deg.to_radians().tan();
    revolve(&[(r, 0.0), (0.0, height)], segments)
}

/// A UV sphere of radius `r` centred at `(0, 0, r)`.
pub fn sphere(r: f64, rings: usize, segments: usize) -> Mesh {
    let profile: Vec<(f64, f64)> = (0..=rings)
        .map(|i| {
            let phi = PI * i as f64 / rings as f64; // 0 at the bottom pole
            (r * phi.sin(), r - r * phi.cos())
        })
        .map(|(rr, z)| (if rr.abs() < 1e-12 { 0.0 } else { rr }, z))
        .collect();
    revolve(&profile, segments)
}

/// A stepped tower: a steep lower flank, a shallow shoulder, then a vertical
/// wall, the Fig. 6 configuration (a shallow facet right above a steep one).
/// Profile points `(radius, z)`: base radius 10, steep flank up to `z_break`,
/// then a shallow flank of `shallow_rise` over 8 mm of radius, then vertical.
pub fn fig6_tower(z_break: f64, shallow_rise: f64, segments: usize) -> Mesh {
    revolve(
        &[
            (10.0, 0.0),
            (9.9, z_break),
            (1.9, z_break + shallow_rise),
            (1.9, z_break + shallow_rise + 2.0),
        ],
        segments,
    )
}

/// Concatenates meshes (no welding), e.g. to tile a mesh for benchmarks.
pub fn merge(meshes: &[Mesh]) -> Mesh {
    Mesh {
        triangles: meshes
            .iter()
            .flat_map(|m| m.triangles.iter().copied())
            .collect(),
    }
}

/// Splits every facet into four by its edge midpoints, `levels` times
/// (4^levels × the facets, same surface): million-facet benchmark meshes.
pub fn subdivide(mesh: &Mesh, levels: u32) -> Mesh {
    let mut tris = mesh.triangles.clone();
    for _ in 0..levels {
        let mut next = Vec::with_capacity(tris.len() * 4);
        for [a, b, c] in tris {
            let (ab, bc, ca) = ((a + b) * 0.5, (b + c) * 0.5, (c + a) * 0.5);
            next.extend([[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]);
        }
        tris = next;
    }
    Mesh { triangles: tris }
}

/// A 10 mm cube (12 facets), the smallest closed fixture.
pub fn cube_for_tests() -> Mesh {
    cuboid(10.0, 10.0, 10.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    /// Every directed edge once and its reverse once: a closed, consistently
    /// oriented surface with no facet twice.
    fn assert_closed(mesh: &Mesh, what: &str) {
        let key = |p: DVec3| (p * 1e9).round().to_array().map(|c| c as i64);
        let mut edges: HashMap<_, usize> = HashMap::new();
        for t in &mesh.triangles {
            for i in 0..3 {
                *edges.entry((key(t[i]), key(t[(i + 1) % 3]))).or_default() += 1;
            }
        }
        for (&(a, b), &n) in &edges {
            assert_eq!(n, 1, "{what}: edge {a:?}→{b:?} used {n} times");
            assert_eq!(
                edges.get(&(b, a)),
                Some(&1),
                "{what}: edge {a:?}→{b:?} unpaired"
            );
        }
    }

    #[test]
    fn solids_of_revolution_are_closed_with_no_facet_twice() {
        assert_closed(&cone(30.0, 20.0, 48), "cone");
        assert_closed(&sphere(10.0, 24, 48), "sphere");
        assert_closed(&prism(5.0, 10.0, 48), "prism");
        assert_closed(
            &revolve(&[(0.0, 0.0), (4.0, 3.0), (0.0, 6.0)], 32),
            "double cone",
        );
    }
}
