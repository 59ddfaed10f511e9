//! Test and benchmark support: the 3DBenchy mesh (the paper's 225,154-facet
//! benchmark) from the PrusaSlicer 3MF in the shared test data, read with
//! varilayer's own 3MF reader (after the build item's transform, on the bed).
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// The Benchy 3MF, or `None` (with a printed reason) when the data is absent.
pub fn benchy_path() -> Option<PathBuf> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/testdata/3mf/prusaslicer_seam_test_object_benchy.3mf");
    if path.exists() {
        Some(path)
    } else {
        eprintln!("skipping: {} is absent", path.display());
        None
    }
}

/// The Benchy mesh, `None` when the data is absent.
pub fn benchy() -> Option<varilayer::Mesh> {
    let path = benchy_path()?;
    Some(varilayer::threemf::load_model(&path).expect("the Benchy 3MF reads"))
}
