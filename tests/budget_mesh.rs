//! Reads the one mesh object of a 3MF package for the budget tests and
//! benchmark, until the 3MF reader is merged: the zip entry `3D/3dmodel.model`
//! scanned for `<vertex x= y= z=>` and `<triangle v1= v2= v3=>`, with the
//! first build item's `transform` applied (for 3DBenchy a pure translation,
//! which dropping to the bed undoes; applied anyway so z is right in general).
#![allow(dead_code)]

use std::io::Read;
use std::path::Path;

use glam::DVec3;
use varilayer::Mesh;

fn attr<'a>(tag: &'a str, name: &str) -> Option<&'a str> {
    let key = format!(" {name}=\"");
    let start = tag.find(&key)? + key.len();
    let len = tag[start..].find('"')?;
    Some(&tag[start..start + len])
}

fn tags<'a>(text: &'a str, name: &str) -> Vec<&'a str> {
    let open = format!("<{name} ");
    text.match_indices(open.as_str())
        .map(|(i, _)| {
            let end = text[i..].find('>').map_or(text.len(), |e| i + e);
            &text[i..end]
        })
        .collect()
}

/// The mesh of a single-object 3MF, in millimetres, or an error message.
pub fn read_3mf_mesh(path: &Path) -> Result<Mesh, String> {
    let file = std::fs::File::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut zip = zip::ZipArchive::new(file).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut text = String::new();
    zip.by_name("3D/3dmodel.model")
        .map_err(|e| format!("{}: 3D/3dmodel.model: {e}", path.display()))?
        .read_to_string(&mut text)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    let num = |t: &str, n: &str| -> Result<f64, String> {
        attr(t, n)
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| format!("{}: bad {n} in {t}", path.display()))
    };
    let mut vertices = Vec::new();
    for t in tags(&text, "vertex") {
        vertices.push(DVec3::new(num(t, "x")?, num(t, "y")?, num(t, "z")?));
    }
    if let Some(tr) = tags(&text, "item")
        .into_iter()
        .find_map(|t| attr(t, "transform"))
    {
        let m: Vec<f64> = tr
            .split_whitespace()
            .filter_map(|v| v.parse().ok())
            .collect();
        if m.len() == 12 {
            for v in &mut vertices {
                *v = DVec3::new(
                    v.x * m[0] + v.y * m[3] + v.z * m[6] + m[9],
                    v.x * m[1] + v.y * m[4] + v.z * m[7] + m[10],
                    v.x * m[2] + v.y * m[5] + v.z * m[8] + m[11],
                );
            }
        }
    }
    let mut triangles = Vec::new();
    for t in tags(&text, "triangle") {
        let idx = |n: &str| -> Result<DVec3, String> {
            let i = num(t, n)? as usize;
            vertices
                .get(i)
                .copied()
                .ok_or_else(|| format!("{}: vertex {i} out of range", path.display()))
        };
        triangles.push([idx("v1")?, idx("v2")?, idx("v3")?]);
    }
    Ok(Mesh { triangles })
}
