//! Benchmarks (divan): `cargo bench --bench curve`.
//!
//! Curve construction + layer generation for 3DBenchy (target ≤ 5 ms), from
//! its adaptive stack at Q 0.5, 0.1–0.3 mm, first layer 0.2 (the adaptive
//! stack itself is the core's benchmark and is computed once here).

#[path = "../tests/benchy_mesh.rs"]
mod benchy_mesh;

use std::sync::OnceLock;

use divan::{black_box, Bencher};
use varilayer::curve::{grade, layers_from_curve, BoundCap, Edit, HeightCurve};
use varilayer::{adaptive_stack, shapes, LayerStack, Metric, SliceParams, Surface};

const Q05: Metric = Metric::Volumetric { quality: 0.5 };

fn main() {
    divan::main();
}

/// Benchy (or, without the test data, a finely tessellated sphere of similar
/// size) and its adaptive stack.
fn setup() -> &'static (Surface, LayerStack) {
    static DATA: OnceLock<(Surface, LayerStack)> = OnceLock::new();
    DATA.get_or_init(|| {
        let mesh = match benchy_mesh::benchy() {
            Some(m) => m,
            None => {
                eprintln!("Benchy 3MF absent: benchmarking a 225k-facet sphere instead");
                shapes::sphere(24.0, 336, 336)
            }
        };
        let surface = Surface::new(&mesh);
        let stack = adaptive_stack(&surface, &Q05, &SliceParams::default());
        (surface, stack)
    })
}

const EDIT: Edit = Edit::Quadratic {
    z: 20.0,
    r: 3.0,
    h: 0.12,
};

/// Curve through the stack, one edit, layers read back.
#[divan::bench]
fn curve_edit_layers(b: Bencher) {
    let (surface, stack) = setup();
    let p = SliceParams::default();
    b.bench(|| {
        let c = HeightCurve::from_stack(black_box(stack))
            .unwrap()
            .with_edits(&[EDIT]);
        layers_from_curve(&c, surface.height, &p, None)
    });
}

/// Curve, smoothing (S = 2 mm), layers.
#[divan::bench]
fn curve_smooth_layers(b: Bencher) {
    let (surface, stack) = setup();
    let p = SliceParams::default();
    b.bench(|| {
        let c = HeightCurve::from_stack(black_box(stack))
            .unwrap()
            .smoothed(2.0)
            .unwrap();
        layers_from_curve(&c, surface.height, &p, None)
    });
}

/// Curve, smoothing, keep-the-bound layers (the cap's per-facet limits for
/// all 225k facets included).
#[divan::bench]
fn curve_smooth_keep_bound_layers(b: Bencher) {
    let (surface, stack) = setup();
    let p = SliceParams::default();
    b.bench(|| {
        let c = HeightCurve::from_stack(black_box(stack))
            .unwrap()
            .smoothed(2.0)
            .unwrap();
        let cap = BoundCap::new(surface, &Q05, &p.limits);
        layers_from_curve(&c, surface.height, &p, Some(&cap))
    });
}

/// Gradation of the adaptive stack to a 0.04 mm grid.
#[divan::bench]
fn grade_to_0_04(b: Bencher) {
    let (_, stack) = setup();
    let p = SliceParams::default();
    b.bench(|| grade(black_box(stack), 0.04, &p.limits).unwrap());
}

/// The keep-the-bound cap alone: each facet's allowed height.
#[divan::bench]
fn bound_cap_new(b: Bencher) {
    let (surface, _) = setup();
    let p = SliceParams::default();
    b.bench(|| BoundCap::new(black_box(surface), &Q05, &p.limits));
}
