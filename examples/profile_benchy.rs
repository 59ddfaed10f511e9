//! Runs the Benchy stack repeatedly, for profilers: `perf record` (wall time)
//! or `valgrind --tool=callgrind` (instruction counts, repeatable on a loaded
//! machine). `cargo run --release --example profile_benchy [ROUNDS]`.
#[path = "../tests/benchy_mesh.rs"]
mod benchy_mesh;

fn main() {
    let Some(mesh) = benchy_mesh::benchy() else {
        return;
    };
    let rounds: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(1);
    let t = std::time::Instant::now();
    let mut layers = 0;
    for _ in 0..rounds {
        let s = varilayer::Surface::new(&mesh);
        layers = varilayer::adaptive_stack(
            &s,
            &varilayer::Metric::Volumetric { quality: 0.5 },
            &varilayer::SliceParams::default(),
        )
        .len();
    }
    eprintln!(
        "{layers} layers, {:?} per stack",
        t.elapsed() / rounds as u32
    );
}
