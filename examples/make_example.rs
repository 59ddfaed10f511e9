//! Regenerates the bundled example model `examples/tower.stl`:
//! `cargo run --example make_example`.
//!
//! The tower (base radius 10 mm, 12.3 mm tall) has a steep flank, a shallow
//! shoulder right above it (the paper's Fig. 6 configuration), a vertical neck
//! and a hemispherical dome, so one adaptive stack shows every case: h_max on
//! walls, thin layers under the shoulder and on the dome, a layer ending at
//! the shoulder's bottom.

fn main() {
    let mut profile = vec![(10.0, 0.0), (9.9, 3.45), (4.0, 4.25), (4.0, 8.0)];
    for i in 1..=24 {
        let a = std::f64::consts::FRAC_PI_2 * i as f64 / 24.0;
        let r = 4.0 * a.cos();
        profile.push((if i == 24 { 0.0 } else { r }, 8.0 + 4.3 * a.sin()));
    }
    let mesh = varilayer::shapes::revolve(&profile, 72);
    let bytes = varilayer::mesh::write_binary_stl(&mesh, "varilayer example tower");
    let out = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/tower.stl");
    std::fs::write(&out, bytes).expect("write examples/tower.stl");
    println!("{}: {} facets", out.display(), mesh.len());
}
