//! Benchmarks (divan): `cargo bench --bench curve`.

fn main() {
    divan::main();
}
