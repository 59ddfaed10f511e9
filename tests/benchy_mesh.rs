//! Test and benchmark support: the 3DBenchy mesh from the shared test data.
#![allow(dead_code)]

use std::path::Path;

/// The 3DBenchy mesh (225,154 facets) from the PrusaSlicer 3MF in the shared
/// test data, extracted with a minimal scan of its model XML, dropped to z = 0
/// (the build item only translates it). `None` when the data is absent.
pub fn benchy() -> Option<varilayer::Mesh> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/testdata/3mf/prusaslicer_seam_test_object_benchy.3mf");
    if !path.exists() {
        eprintln!("skipping: {} is absent", path.display());
        return None;
    }
    Some(mesh_from_3mf_model(&path))
}

/// Reads `3D/3dmodel.model` of a single-mesh 3MF with a regex scan (test-only).
pub fn mesh_from_3mf_model(path: &Path) -> varilayer::Mesh {
    use std::io::Read;
    let f = std::fs::File::open(path).unwrap();
    let mut zip = zip::ZipArchive::new(f).unwrap();
    let mut xml = String::new();
    zip.by_name("3D/3dmodel.model")
        .unwrap()
        .read_to_string(&mut xml)
        .unwrap();
    let num = r#""([-+0-9.eE]+)""#;
    let vre = regex::Regex::new(&format!(r"<vertex x={num} y={num} z={num}")).unwrap();
    let tre = regex::Regex::new(r#"<triangle v1="(\d+)" v2="(\d+)" v3="(\d+)""#).unwrap();
    let verts: Vec<glam::DVec3> = vre
        .captures_iter(&xml)
        .map(|c| {
            glam::DVec3::new(
                c[1].parse().unwrap(),
                c[2].parse().unwrap(),
                c[3].parse().unwrap(),
            )
        })
        .collect();
    let triangles = tre
        .captures_iter(&xml)
        .map(|c| {
            let i = |k: usize| verts[c[k].parse::<usize>().unwrap()];
            [i(1), i(2), i(3)]
        })
        .collect();
    let mut m = varilayer::Mesh { triangles };
    m.drop_to_bed();
    m
}
