//! The model parts of a package and the component graph between them:
//! the root part, `p:path` references, and the mesh objects a chain of
//! components reaches with its accumulated transform.

use std::collections::HashMap;
use std::path::Path;

use glam::{DAffine3, DVec3};

use super::error::xml_err;
use super::model::{self, parse_model, Content, ModelPart};
use super::package::Package;
use super::{ThreeMfError, MAX_DEPTH, MODEL_REL, ROOT_MODEL};
use crate::mesh::Mesh;

/// Finds the root model part: the 3D-model relationship of `_rels/.rels`,
/// else PrusaSlicer's fixed name.
fn root_model_name(pkg: &mut Package) -> Result<String, ThreeMfError> {
    let path = pkg.path().to_path_buf();
    if let Some(rels) = pkg.read_text("_rels/.rels")? {
        let mut r = quick_xml::Reader::from_str(&rels);
        loop {
            match r.read_event() {
                Ok(quick_xml::events::Event::Empty(e)) | Ok(quick_xml::events::Event::Start(e))
                    if e.name().0.rsplit(':').next() == Some("Relationship") =>
                {
                    let mut target = None;
                    let mut ty = None;
                    for a in e.attributes().flatten() {
                        match a.key.0 {
                            "Target" => target = Some(a.value.to_string()),
                            "Type" => ty = Some(a.value.to_string()),
                            _ => {}
                        }
                    }
                    if ty.as_deref() == Some(MODEL_REL) {
                        if let Some(t) = target {
                            let name = t.trim_start_matches('/').to_string();
                            if pkg.find(&name).is_some() {
                                return Ok(name);
                            }
                            return Err(ThreeMfError::NoModel {
                                path,
                                detail: format!(
                                    "_rels/.rels points at {t}, which is not in the archive"
                                ),
                            });
                        }
                    }
                }
                Ok(quick_xml::events::Event::Eof) => break,
                Err(e) => {
                    return Err(ThreeMfError::Xml {
                        path,
                        entry: "_rels/.rels".into(),
                        line: 1 + rels.as_bytes()[..(r.error_position() as usize).min(rels.len())]
                            .iter()
                            .filter(|&&c| c == b'\n')
                            .count(),
                        message: format!("malformed XML: {e}"),
                    })
                }
                _ => {}
            }
        }
    }
    if pkg.find(ROOT_MODEL).is_some() {
        return Ok(ROOT_MODEL.to_string());
    }
    Err(ThreeMfError::NoModel {
        path,
        detail: "no 3D-model relationship in _rels/.rels and no 3D/3dmodel.model".into(),
    })
}

/// All model parts, keyed by normalised entry name, with the root's key.
pub(super) struct Parts {
    pub(super) root: String,
    pub(super) parts: HashMap<String, (String, ModelPart)>,
}

/// The part a component or build item refers to: its `p:path` (production
/// extension), or else the part it is written in.
pub(super) fn referenced_part(path: Option<&str>, current: &str) -> String {
    path.map_or_else(|| current.to_string(), part_key)
}

fn part_key(p: &str) -> String {
    p.trim_start_matches('/')
        .replace('\\', "/")
        .to_ascii_lowercase()
}

pub(super) fn load_parts(pkg: &mut Package) -> Result<Parts, ThreeMfError> {
    let path = pkg.path().to_path_buf();
    let root = root_model_name(pkg)?;
    let mut parts = HashMap::new();
    let mut queue = vec![(root.clone(), None::<(String, usize)>)];
    while let Some((name, from)) = queue.pop() {
        let key = part_key(&name);
        if parts.contains_key(&key) {
            continue;
        }
        let Some(text) = pkg.read_text(&name)? else {
            let (entry, line) = from.unwrap_or_default();
            return Err(ThreeMfError::Xml {
                path,
                entry,
                line,
                message: format!(
                    "a component points at model part {name}, which is not in the archive"
                ),
            });
        };
        let stored = pkg.find(&name).unwrap_or(&name).to_string();
        let part = parse_model(&text).map_err(|e| xml_err(&path, &stored, e))?;
        let mut refs: Vec<(String, usize)> = Vec::new();
        for o in &part.objects {
            if let Content::Components(cs) = &o.content {
                refs.extend(
                    cs.iter()
                        .filter_map(|c| c.path.clone().map(|p| (p, c.line))),
                );
            }
        }
        refs.extend(
            part.build
                .iter()
                .filter_map(|b| b.path.clone().map(|p| (p, b.line))),
        );
        for (p, line) in refs {
            if !parts.contains_key(&part_key(&p)) {
                queue.push((
                    p.trim_start_matches('/').to_string(),
                    Some((stored.clone(), line)),
                ));
            }
        }
        parts.insert(key, (stored, part));
    }
    Ok(Parts {
        root: part_key(&root),
        parts,
    })
}

/// A mesh object reached through a chain of components.
pub(super) struct Leaf {
    pub(super) part: String,
    pub(super) id: u32,
    pub(super) transform: DAffine3,
}

impl Parts {
    pub(super) fn root_part(&self) -> &ModelPart {
        &self.parts[&self.root].1
    }

    pub(super) fn get(&self, part: &str, id: u32) -> Option<(&str, &model::ObjectRes)> {
        let (name, p) = self.parts.get(part)?;
        Some((name.as_str(), p.object(id)?))
    }

    /// Collects the mesh leaves under an object, following components
    /// (also across parts), rejecting cycles and dangling references.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn leaves(
        &self,
        path: &Path,
        part: &str,
        id: u32,
        transform: DAffine3,
        at: (&str, usize),
        visiting: &mut Vec<(String, u32)>,
        out: &mut Vec<Leaf>,
    ) -> Result<(), ThreeMfError> {
        let err = |message: String| ThreeMfError::Xml {
            path: path.to_path_buf(),
            entry: at.0.to_string(),
            line: at.1,
            message,
        };
        let Some((entry, obj)) = self.get(part, id) else {
            return Err(err(format!(
                "refers to object id {id}, which is not defined in {}; the project is damaged",
                self.parts.get(part).map(|p| p.0.as_str()).unwrap_or(part)
            )));
        };
        if visiting.iter().any(|(p, i)| p == part && *i == id) {
            return Err(err(format!(
                "object {id} contains itself through its components (a cycle); the project is damaged"
            )));
        }
        if visiting.len() >= MAX_DEPTH {
            return Err(err(format!(
                "components nest deeper than {MAX_DEPTH} levels"
            )));
        }
        match &obj.content {
            Content::Mesh { .. } => out.push(Leaf {
                part: part.to_string(),
                id,
                transform,
            }),
            Content::Components(cs) => {
                visiting.push((part.to_string(), id));
                for c in cs {
                    let p = referenced_part(c.path.as_deref(), part);
                    self.leaves(
                        path,
                        &p,
                        c.object_id,
                        transform * c.transform,
                        (entry, c.line),
                        visiting,
                        out,
                    )?;
                }
                visiting.pop();
            }
            Content::Empty { .. } => {}
        }
        Ok(())
    }
}

pub(super) fn transformed(
    vertices: &[DVec3],
    triangles: &[[u32; 3]],
    t: &DAffine3,
    keep: impl Fn(usize) -> bool,
    out: &mut Mesh,
) {
    for (k, tri) in triangles.iter().enumerate() {
        if keep(k) {
            out.triangles
                .push(tri.map(|i| t.transform_point3(vertices[i as usize])));
        }
    }
}
