//! Benchmarks (divan): `cargo bench --bench threemf`.

fn main() {
    divan::main();
}
