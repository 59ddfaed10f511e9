//! Benchmarks (divan): `cargo bench --bench slicing`.

fn main() {
    divan::main();
}
