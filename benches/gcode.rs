//! Benchmarks (divan): `cargo bench --bench gcode`.

fn main() {
    divan::main();
}
