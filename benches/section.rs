//! Cross-sections and time-budget mode on 3DBenchy (`cargo bench --bench section`):
//! the 257 mid-layer sections of a 257-layer stack, the time table, and the
//! time-budget DP at the estimated time of the 257-layer budget stack.

use std::sync::OnceLock;

use varilayer::budget::{budget_stack, time_budget_stack_checked, Lattice, StackTimes};
use varilayer::print_time::{PrintModel, TimeProfile};
use varilayer::report::{uniform_with_count, ErrorSurface};
use varilayer::section::stack_sections;
use varilayer::{Mesh, SliceParams};

#[path = "../tests/benchy_mesh.rs"]
mod benchy_mesh;

const PARAMS: SliceParams = SliceParams {
    limits: varilayer::stack::HeightLimits { min: 0.1, max: 0.3 },
    first_layer: 0.2,
};

fn benchy() -> Option<&'static Mesh> {
    static MESH: OnceLock<Option<Mesh>> = OnceLock::new();
    MESH.get_or_init(benchy_mesh::benchy).as_ref()
}

fn main() {
    if let Some(mesh) = benchy() {
        let es = ErrorSurface::new(mesh);
        let profile = TimeProfile::new(mesh, PrintModel::default(), PARAMS.first_layer);
        let b = budget_stack(&es, &PARAMS, 257, Lattice::default(), None, &[]).unwrap();
        let limit = profile.stack_time(&b);
        let t = time_budget_stack_checked(
            &es,
            &PARAMS,
            limit,
            StackTimes {
                layer_time: &|lo, hi| profile.layer_time(lo, hi),
                other_layer_times: &[&|lo, hi| profile.layer_time_without_shells(lo, hi)],
                stack_time: &|s| profile.stack_time(s),
            },
            Lattice::default(),
            None,
            &[],
        )
        .unwrap();
        let s = stack_sections(mesh, &b);
        println!(
            "3DBenchy, 257-layer budget stack: {:.1} min, error {:.5} mm; time budget at that time: {} layers, {:.1} min, error {:.5} mm; sections closed {} gaps, {} open ends",
            limit / 60.0,
            es.mean_error(&b).unwrap(),
            t.len(),
            profile.stack_time(&t) / 60.0,
            es.mean_error(&t).unwrap(),
            s.closed_gaps,
            s.open_ends
        );
    } else {
        println!("skipping 3DBenchy: ../shared/testdata is absent");
    }
    divan::main();
}

/// The sections at the 257 mid-layer heights of a uniform 257-layer stack.
#[divan::bench]
fn sections_benchy_257(bencher: divan::Bencher) {
    let Some(mesh) = benchy() else { return };
    let stack = uniform_with_count(mesh.height(), 257, PARAMS.first_layer);
    bencher.bench(|| stack_sections(mesh, &stack));
}

/// The time table (a section every 0.02 mm).
#[divan::bench]
fn time_profile_benchy(bencher: divan::Bencher) {
    let Some(mesh) = benchy() else { return };
    bencher.bench(|| TimeProfile::new(mesh, PrintModel::default(), PARAMS.first_layer));
}

/// The time-budget DP, facets analysed and the time table made: the edge
/// times, the multiplier search and the paths, and each candidate stack's
/// time with its own shells (the limit's check), for the layer time with
/// shells and the one without, and by count.
#[divan::bench]
fn time_budget_benchy_solve(bencher: divan::Bencher) {
    solve(bencher, true);
}

/// [`time_budget_benchy_solve`] with only the layer time with shells and
/// the count searched: the baseline of the second layer time's cost.
#[divan::bench]
fn time_budget_benchy_solve_one_layer_time(bencher: divan::Bencher) {
    solve(bencher, false);
}

fn solve(bencher: divan::Bencher, both: bool) {
    let Some(mesh) = benchy() else { return };
    let es = ErrorSurface::new(mesh);
    let profile = TimeProfile::new(mesh, PrintModel::default(), PARAMS.first_layer);
    let b = budget_stack(&es, &PARAMS, 257, Lattice::default(), None, &[]).unwrap();
    let limit = profile.stack_time(&b);
    let without = |lo: f64, hi: f64| profile.layer_time_without_shells(lo, hi);
    let others: &[&(dyn Fn(f64, f64) -> f64 + Sync)] = if both { &[&without] } else { &[] };
    bencher.bench(|| {
        // One search's kept shells, as `apply --time` makes them.
        let kept = varilayer::print_time::ShellsKept::default();
        time_budget_stack_checked(
            &es,
            &PARAMS,
            limit,
            StackTimes {
                layer_time: &|lo, hi| profile.layer_time(lo, hi),
                other_layer_times: others,
                stack_time: &|s| profile.stack_time_kept(s, &kept),
            },
            Lattice::default(),
            None,
            &[],
        )
        .unwrap()
    });
}
