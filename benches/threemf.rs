//! Benchmarks (divan): `cargo bench --bench threemf`.
//!
//! The target: the 225k-facet Benchy project in, the project with a
//! profile out, in at most 0.25 s (PrusaSlicer 2.5 needs 2.1 s to load and
//! re-save it). Reading speed is reported in bytes of model XML per second.

use std::path::{Path, PathBuf};

use divan::counter::BytesCount;
use divan::Bencher;
use varilayer::recipe::build_stack;
use varilayer::threemf::{profile_from_stack, ObjectProfile, SlicerTarget};
use varilayer::{read_project, write_project, Metric, Recipe, Surface};

fn main() {
    divan::main();
}

fn benchy() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/testdata/3mf/prusaslicer_seam_test_object_benchy.3mf");
    if p.exists() {
        Some(p)
    } else {
        eprintln!("skipping: {} is absent", p.display());
        None
    }
}

/// Unzip and parse the model XML into the object's mesh (counter: XML bytes).
#[divan::bench(sample_count = 10)]
fn read_benchy(b: Bencher) {
    let Some(p) = benchy() else { return };
    let xml = read_project(&p).unwrap().model_xml_bytes;
    b.counter(BytesCount::new(xml))
        .bench(|| read_project(&p).unwrap().objects.len());
}

/// Only the decompression of the model entry (counter: XML bytes).
#[divan::bench(sample_count = 10)]
fn inflate_benchy(b: Bencher) {
    let Some(p) = benchy() else { return };
    b.bench(|| {
        let mut pkg = varilayer::threemf::Package::open(&p).unwrap();
        pkg.read("3D/3dmodel.model").unwrap().unwrap().len()
    });
}

/// Only the XML parse of the decompressed model (counter: XML bytes).
#[divan::bench(sample_count = 10)]
fn parse_benchy(b: Bencher) {
    let Some(p) = benchy() else { return };
    let mut pkg = varilayer::threemf::Package::open(&p).unwrap();
    let text = pkg.read_text("3D/3dmodel.model").unwrap().unwrap();
    b.counter(BytesCount::new(text.len())).bench(|| {
        varilayer::threemf::parse_model(&text)
            .unwrap()
            .objects
            .len()
    });
}

/// The whole `apply`: read, adaptive stack, profile, write with raw copies.
#[divan::bench(sample_count = 10)]
fn apply_benchy(b: Bencher) {
    let Some(p) = benchy() else { return };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("benchy.3mf");
    b.bench(|| {
        let project = read_project(&p).unwrap();
        let params = project.settings.slice_params().unwrap_or_default();
        let profiles: Vec<ObjectProfile> = project
            .objects
            .iter()
            .map(|o| {
                // What `apply` runs with default options.
                let recipe = Recipe::adaptive(Metric::Volumetric { quality: 0.5 }, params);
                let stack = build_stack(&Surface::new(&o.mesh), &recipe).unwrap();
                ObjectProfile {
                    index: o.index,
                    points: profile_from_stack(&stack),
                    recipe: None,
                }
            })
            .collect();
        write_project(&p, &out, &profiles, SlicerTarget::Prusa).unwrap();
    });
}

/// Only the pass-through write (raw copies of 2.5 MB plus the profile entry).
#[divan::bench(sample_count = 10)]
fn write_benchy(b: Bencher) {
    let Some(p) = benchy() else { return };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("benchy.3mf");
    let profiles = [ObjectProfile {
        index: 1,
        points: vec![(0.0, 0.2), (0.2, 0.2), (0.2, 0.15), (48.0, 0.15)],
        recipe: None,
    }];
    b.bench(|| write_project(&p, &out, &profiles, SlicerTarget::Prusa).unwrap());
}
