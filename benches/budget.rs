//! Budget mode on 3DBenchy (`cargo bench --bench budget`): the least mean
//! volumetric error at 406, 257 and 192 layers, against the uniform and the
//! paper's adaptive stack at the same counts. Before timing, prints that
//! comparison for 3DBenchy and every mesh in `../shared/testdata/stl/`.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Instant;

use varilayer::budget::{budget_stack, fewest_layers_stack, greedy_lattice_stack, Lattice};
use varilayer::report::{uniform_with_count, ErrorSurface};
use varilayer::{adaptive_stack, LayerStack, Mesh, Metric, SliceParams, Surface};

#[path = "../tests/benchy_mesh.rs"]
mod benchy_mesh;

/// The adaptive qualities whose layer counts the comparison uses.
const QUALITIES: &[f64] = &[0.25, 0.5, 0.75];

const PARAMS: SliceParams = SliceParams {
    limits: varilayer::stack::HeightLimits { min: 0.1, max: 0.3 },
    first_layer: 0.2,
};

fn testdata(rel: &str) -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/testdata")
        .join(rel);
    p.exists().then_some(p)
}

fn benchy() -> Option<&'static Mesh> {
    static MESH: OnceLock<Option<Mesh>> = OnceLock::new();
    MESH.get_or_init(benchy_mesh::benchy).as_ref()
}

fn err(es: &ErrorSurface, s: &LayerStack) -> f64 {
    es.mean_error(s).expect("valid stack")
}

/// One comparison row per adaptive quality: paper stack, uniform and budget
/// at the paper stack's layer count.
fn compare(name: &str, mesh: &Mesh, qualities: &[f64]) {
    let es = ErrorSurface::new(mesh);
    let surface = Surface::new(mesh);
    for &q in qualities {
        let metric = Metric::Volumetric { quality: q };
        let paper = adaptive_stack(&surface, &metric, &PARAMS);
        let n = paper.len();
        let uni = uniform_with_count(es.height, n, PARAMS.first_layer);
        let t = Instant::now();
        let budget = budget_stack(&es, &PARAMS, n, Lattice::default(), None, &[]);
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let count = |s: Result<LayerStack, _>| s.map_or("-".to_string(), |s| s.len().to_string());
        let few = count(fewest_layers_stack(
            &es,
            &PARAMS,
            &metric,
            Lattice::default(),
            &[],
        ));
        let greedy = count(greedy_lattice_stack(
            &es,
            &PARAMS,
            &metric,
            Lattice::default(),
            &[],
        ));
        let kept = budget_stack(&es, &PARAMS, n, Lattice::default(), Some(metric), &[])
            .map_or("-".to_string(), |s| format!("{:.4}", err(&es, &s)));
        let (eu, ep) = (err(&es, &uni), err(&es, &paper));
        let eb = budget.as_ref().map_or(f64::NAN, |b| err(&es, b));
        println!(
            "| {name} | {q:.2} | {n} | {eu:.4} | {ep:.4} ({:+.1} %) | {eb:.4} ({:+.1} %) | {ms:.1} | {kept} | {greedy} | {few} |",
            100.0 * (ep - eu) / eu,
            100.0 * (eb - eu) / eu,
        );
    }
}

fn main() {
    if let Some(mesh) = benchy() {
        let es = ErrorSurface::new(mesh);
        println!(
            "3DBenchy: {} facets, height {:.3} mm, area {:.1} mm²",
            es.facets.len(),
            es.height,
            es.area
        );
        let surface = Surface::new(mesh);
        for q in [0.2, 0.25, 0.3, 0.5, 0.7, 0.75, 0.8] {
            let s = adaptive_stack(&surface, &Metric::Volumetric { quality: q }, &PARAMS);
            print!("Q {q}: {}  ", s.len());
        }
        println!();
        for n in [406, 257, 192] {
            let b = budget_stack(&es, &PARAMS, n, Lattice::default(), None, &[]).unwrap();
            let u = uniform_with_count(es.height, n, PARAMS.first_layer);
            // The paper's stack with this layer count: bisect Q (count falls as Q grows).
            let (mut lo, mut hi) = (0.0, 1.0);
            let mut paper = None;
            for _ in 0..40 {
                let q = 0.5 * (lo + hi);
                let s = adaptive_stack(&surface, &Metric::Volumetric { quality: q }, &PARAMS);
                if s.len() == n {
                    paper = Some((q, err(&es, &s)));
                    break;
                }
                if s.len() > n {
                    lo = q;
                } else {
                    hi = q;
                }
            }
            println!(
                "3DBenchy at {n} layers: budget {:.5}, uniform {:.5}, paper {}",
                err(&es, &b),
                err(&es, &u),
                paper.map_or("(no Q gives this count)".into(), |(q, e)| format!(
                    "{e:.5} at Q {q:.4}"
                ))
            );
        }
        println!("| mesh | Q | layers | uniform | paper | budget | budget ms | budget+keep-bound | greedy lattice layers | fewest lattice layers |");
        println!("|---|---|---|---|---|---|---|---|---|---|");
        compare("3DBenchy", mesh, QUALITIES);
    } else {
        println!("skipping 3DBenchy: ../shared/testdata is absent");
    }
    if let Some(dir) = testdata("stl") {
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        files.sort();
        for f in files {
            match varilayer::read_mesh(&f) {
                Ok(m) => compare(f.file_name().unwrap().to_str().unwrap(), &m, QUALITIES),
                Err(e) => println!("{}: {e}", f.display()),
            }
        }
    }
    divan::main();
}

/// Budget mode on 3DBenchy from the mesh: surface analysis, lattice profile,
/// multiplier search and splice.
#[divan::bench(args = [406, 257, 192])]
fn budget_benchy(bencher: divan::Bencher, n: usize) {
    let Some(mesh) = benchy() else { return };
    bencher.bench(|| {
        let es = ErrorSurface::new(mesh);
        budget_stack(&es, &PARAMS, n, Lattice::default(), None, &[]).unwrap()
    });
}

/// The same with the facets already analysed.
#[divan::bench(args = [406, 257, 192])]
fn budget_benchy_solve(bencher: divan::Bencher, n: usize) {
    let Some(mesh) = benchy() else { return };
    let es = ErrorSurface::new(mesh);
    bencher.bench(|| budget_stack(&es, &PARAMS, n, Lattice::default(), None, &[]).unwrap());
}

/// Budget mode that also keeps the Q 0.5 bound.
#[divan::bench(args = [406])]
fn budget_benchy_keep_bound(bencher: divan::Bencher, n: usize) {
    let Some(mesh) = benchy() else { return };
    let es = ErrorSurface::new(mesh);
    let q = Some(Metric::Volumetric { quality: 0.5 });
    bencher.bench(|| budget_stack(&es, &PARAMS, n, Lattice::default(), q, &[]));
}

/// The exact mean error of the paper's stack (the report's main figure).
#[divan::bench]
fn mean_error_benchy(bencher: divan::Bencher) {
    let Some(mesh) = benchy() else { return };
    let es = ErrorSurface::new(mesh);
    let s = adaptive_stack(
        &Surface::new(mesh),
        &Metric::Volumetric { quality: 0.5 },
        &PARAMS,
    );
    bencher.bench(|| es.mean_error(&s).unwrap());
}
