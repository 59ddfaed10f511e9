//! 3DBenchy from the shared test data, read with a minimal zip + regex
//! extraction (enough for the one PrusaSlicer 3MF; the real 3MF reader lives
//! elsewhere). Shared by `tests/curve.rs` and `benches/curve.rs`.
#![allow(dead_code)]

use std::io::Read;
use std::path::{Path, PathBuf};

use glam::DVec3;
use varilayer::Mesh;

/// Where the Benchy project sits, if present.
pub fn benchy_path() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/testdata/3mf/prusaslicer_seam_test_object_benchy.3mf");
    p.exists().then_some(p)
}

/// The mesh of `3D/3dmodel.model` (the build item's transform is a pure
/// translation there, which the stack ignores anyway).
pub fn benchy_mesh(path: &Path) -> Mesh {
    let file = std::fs::File::open(path).expect("open the Benchy 3MF");
    let mut zip = zip::ZipArchive::new(file).expect("a zip archive");
    let mut xml = String::new();
    zip.by_name("3D/3dmodel.model")
        .expect("3D/3dmodel.model")
        .read_to_string(&mut xml)
        .expect("UTF-8 model");
    let num = r#""([-+0-9.eE]+)""#;
    let vertex = regex::Regex::new(&format!(r"<vertex x={num} y={num} z={num}")).unwrap();
    let triangle = regex::Regex::new(r#"<triangle v1="(\d+)" v2="(\d+)" v3="(\d+)""#).unwrap();
    let f = |c: &regex::Captures, i: usize| c[i].parse::<f64>().unwrap();
    let vertices: Vec<DVec3> = vertex
        .captures_iter(&xml)
        .map(|c| DVec3::new(f(&c, 1), f(&c, 2), f(&c, 3)))
        .collect();
    let triangles = triangle
        .captures_iter(&xml)
        .map(|c| {
            let v = |i: usize| vertices[c[i].parse::<usize>().unwrap()];
            [v(1), v(2), v(3)]
        })
        .collect();
    Mesh { triangles }
}
