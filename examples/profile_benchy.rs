//! Runs the Benchy stack once, for `valgrind --tool=callgrind` instruction
//! counts (repeatable on a loaded machine, unlike wall time).
#[path = "../tests/benchy_mesh.rs"]
mod benchy_mesh;

fn main() {
    let Some(mesh) = benchy_mesh::benchy() else {
        return;
    };
    let t = std::time::Instant::now();
    let s = varilayer::Surface::new(&mesh);
    let st = varilayer::adaptive_stack(
        &s,
        &varilayer::Metric::Volumetric { quality: 0.5 },
        &varilayer::SliceParams::default(),
    );
    eprintln!("{} layers in {:?}", st.len(), t.elapsed());
}
