//! Adaptive slicing from an in-memory mesh (surface analysis + the sweep of
//! section V): `cargo bench --bench slicing`. Targets: 3DBenchy ≤ 10 ms,
//! cost linear in facets (1M and 10M facets).

use std::sync::LazyLock;

use divan::Bencher;
use varilayer::stack::HeightLimits;
use varilayer::{adaptive_stack, shapes, Mesh, Metric, SliceParams, Surface};

#[path = "../tests/benchy_mesh.rs"]
mod benchy_mesh;

const P: SliceParams = SliceParams {
    limits: HeightLimits { min: 0.1, max: 0.3 },
    first_layer: 0.2,
};
const Q: Metric = Metric::Volumetric { quality: 0.5 };

static BENCHY: LazyLock<Option<Mesh>> = LazyLock::new(benchy_mesh::benchy);
/// A sphere of ~1M facets (500 rings × 1000 segments).
static M1: LazyLock<Mesh> = LazyLock::new(|| shapes::sphere(25.0, 500, 1000));
/// A sphere of ~10M facets.
static M10: LazyLock<Mesh> = LazyLock::new(|| shapes::sphere(25.0, 1581, 3162));
/// The same facets in a scrambled order: a generated sphere comes ring by
/// ring, nearly sorted by z already, which a file from a CAD export is not.
static M10_SCRAMBLED: LazyLock<Mesh> = LazyLock::new(|| {
    let t = &M10.triangles;
    let n = t.len();
    let gcd = |mut a: usize, mut b: usize| {
        while b != 0 {
            (a, b) = (b, a % b);
        }
        a
    };
    // A stride prime to n visits every facet once.
    let stride = (7_919_993..).find(|&s| gcd(s, n) == 1).unwrap();
    Mesh {
        triangles: (0..n).map(|i| t[(i * stride) % n]).collect(),
    }
});

fn main() {
    divan::main();
}

fn stack(mesh: &Mesh) -> usize {
    let s = Surface::new(mesh);
    adaptive_stack(&s, &Q, &P).len()
}

#[divan::bench]
fn benchy_stack(b: Bencher) {
    let Some(mesh) = BENCHY.as_ref() else { return };
    b.bench(|| stack(divan::black_box(mesh)));
}

#[divan::bench]
fn benchy_surface_only(b: Bencher) {
    let Some(mesh) = BENCHY.as_ref() else { return };
    b.bench(|| Surface::new(divan::black_box(mesh)).facets.len());
}

#[divan::bench]
fn benchy_sweep_only(b: Bencher) {
    let Some(mesh) = BENCHY.as_ref() else { return };
    let s = Surface::new(mesh);
    b.bench(|| adaptive_stack(divan::black_box(&s), &Q, &P).len());
}

/// The sweep alone on the 10M-facet sphere (its surface made once).
#[divan::bench(sample_count = 5)]
fn sphere_10m_sweep_only(b: Bencher) {
    let s = Surface::new(&M10);
    b.bench(|| adaptive_stack(divan::black_box(&s), &Q, &P).len());
}

#[divan::bench(sample_count = 10)]
fn sphere_1m(b: Bencher) {
    let m = &*M1;
    b.bench(|| stack(divan::black_box(m)));
}

#[divan::bench(sample_count = 3, sample_size = 1)]
fn sphere_10m(b: Bencher) {
    let m = &*M10;
    b.bench(|| stack(divan::black_box(m)));
}

#[divan::bench(sample_count = 3, sample_size = 1)]
fn sphere_10m_scrambled(b: Bencher) {
    let m = &*M10_SCRAMBLED;
    b.bench(|| stack(divan::black_box(m)));
}

/// The surface analysis and sort alone of the 10M-facet sphere (the rest of
/// `sphere_10m` is the sweep).
#[divan::bench(sample_count = 3, sample_size = 1)]
fn sphere_10m_surface_only(b: Bencher) {
    let m = &*M10;
    b.bench(|| Surface::new(divan::black_box(m)).facets.len());
}

static GANTRY: LazyLock<Option<Vec<u8>>> = LazyLock::new(|| {
    std::fs::read(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/testdata/stl/prusaslicer_xl_gantry.stl"),
    )
    .ok()
});

/// Reading a 4 MB binary STL (80k facets): varilayer's reader…
#[divan::bench]
fn read_stl_varilayer(b: Bencher) {
    let Some(bytes) = GANTRY.as_ref() else { return };
    b.bench(|| varilayer::mesh::parse_mesh(bytes, std::path::Path::new("g.stl")).map(|m| m.len()));
}

/// …and `stl_io::read_stl` on the same bytes (the baseline the reader is measured against).
#[divan::bench]
fn read_stl_stl_io(b: Bencher) {
    let Some(bytes) = GANTRY.as_ref() else { return };
    b.bench(|| stl_io::read_stl(&mut std::io::Cursor::new(bytes)).map(|m| m.faces.len()));
}
