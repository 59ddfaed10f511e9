//! Object numbering as each slicer's loader does it: PrusaSlicer's one
//! object per mesh `<object>`, Orca/Bambu's one object per build item.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use glam::DAffine3;

use super::model::Content;
use super::parts::{referenced_part, transformed, Parts};
use super::project::{ProjectObject, SlicerKind};
use super::settings::{ObjectConfig, VolumeConfig};
use super::ThreeMfError;
use crate::mesh::Mesh;
use crate::numbers::fixed;

#[allow(clippy::too_many_arguments)]
fn finish_object(
    path: &Path,
    entry: &str,
    line: usize,
    index: usize,
    resource_id: u32,
    name: String,
    mut mesh: Mesh,
    instances: usize,
    check_bed: bool,
    notes: &mut Vec<String>,
) -> Result<Option<ProjectObject>, ThreeMfError> {
    if mesh.is_empty() {
        return Ok(None);
    }
    if let Err(problem) = mesh.validate() {
        // A flat label or a degenerate part: nothing to slice, not fatal.
        notes.push(format!(
            "{}: {entry}: line {line}: object {resource_id} ({name}): {problem}; skipped",
            path.display()
        ));
        return Ok(None);
    }
    if let Some(b) = mesh.bounds() {
        if check_bed && b.min.z.abs() > 1e-3 {
            notes.push(format!(
                "object {index} ({name}) sits {} mm {} the bed in the project; the slicer measures profiles from the bed, varilayer from the object's bottom: place it on the bed in the slicer and save again",
                fixed(b.min.z.abs(), 3),
                if b.min.z > 0.0 { "above" } else { "below" }
            ));
        }
    }
    mesh.drop_to_bed();
    let height = mesh.height();
    Ok(Some(ProjectObject {
        index,
        resource_id,
        name,
        mesh,
        height,
        instances,
        profile: None,
        recipe: None,
    }))
}

/// PrusaSlicer's view: one object per mesh `<object>` of the root part.
pub(super) fn prusa_objects(
    path: &Path,
    parts: &Parts,
    root_entry: &str,
    cfg: &BTreeMap<u32, ObjectConfig>,
    slicer: &SlicerKind,
    notes: &mut Vec<String>,
) -> Result<Vec<ProjectObject>, ThreeMfError> {
    let root = parts.root_part();
    // Instances in build order: (object id, transform).
    let mut instances: HashMap<u32, Vec<DAffine3>> = HashMap::new();
    for item in &root.build {
        let p = referenced_part(item.path.as_deref(), &parts.root);
        let mut leaves = Vec::new();
        parts.leaves(
            path,
            &p,
            item.object_id,
            item.transform,
            (root_entry, item.line),
            &mut Vec::new(),
            &mut leaves,
        )?;
        for l in leaves {
            if l.part == parts.root {
                instances.entry(l.id).or_default().push(l.transform);
            } else {
                notes.push(format!(
                    "{root_entry}: line {}: the build item reaches a mesh in another model part (production extension), which PrusaSlicer does not load",
                    item.line
                ));
            }
        }
    }
    let mut out = Vec::new();
    let mut index = 0;
    for o in &root.objects {
        let Content::Mesh {
            vertices,
            triangles,
        } = &o.content
        else {
            continue;
        };
        if o.kind != "model" {
            notes.push(format!(
                "{root_entry}: line {}: object {} has type \"{}\"; PrusaSlicer only loads type \"model\", skipped",
                o.line, o.id, o.kind
            ));
            continue;
        }
        index += 1;
        let Some(inst) = instances.get(&o.id) else {
            notes.push(format!(
                "{root_entry}: line {}: object {} is not placed by any build item; PrusaSlicer drops it",
                o.line, o.id
            ));
            continue;
        };
        let conf = cfg.get(&o.id);
        let volumes: Vec<&VolumeConfig> =
            conf.map(|c| c.volumes.iter().collect()).unwrap_or_default();
        let keep = |k: usize| {
            volumes.iter().all(|v| {
                let inside = v.first_triangle.is_some_and(|f| k as u32 >= f)
                    && v.last_triangle.is_some_and(|l| k as u32 <= l);
                !inside || v.model_part
            })
        };
        let mut mesh = Mesh::default();
        transformed(vertices, triangles, &inst[0], keep, &mut mesh);
        let name = conf
            .and_then(|c| c.name.clone())
            .or_else(|| o.name.clone())
            .unwrap_or_else(|| format!("Object {index}"));
        if inst.len() > 1 && matches!(slicer, SlicerKind::Other(_)) {
            notes.push(format!(
                "object {index} ({name}) has {} instances in a file not written by PrusaSlicer; PrusaSlicer splits them into separate objects that keep the first instance's profile",
                inst.len()
            ));
        }
        let check_bed = !matches!(slicer, SlicerKind::Other(_));
        if let Some(obj) = finish_object(
            path,
            root_entry,
            o.line,
            index,
            o.id,
            name,
            mesh,
            inst.len(),
            check_bed,
            notes,
        )? {
            out.push(obj);
        }
    }
    Ok(out)
}

/// Orca/Bambu's view: one object per distinct build-item object, in build order.
pub(super) fn bambu_objects(
    path: &Path,
    parts: &Parts,
    root_entry: &str,
    cfg: &BTreeMap<u32, ObjectConfig>,
    notes: &mut Vec<String>,
) -> Result<Vec<ProjectObject>, ThreeMfError> {
    let root = parts.root_part();
    let mut order: Vec<(String, u32, DAffine3, usize, usize)> = Vec::new();
    for item in &root.build {
        let p = referenced_part(item.path.as_deref(), &parts.root);
        match order
            .iter_mut()
            .find(|(q, id, ..)| *q == p && *id == item.object_id)
        {
            Some(o) => o.3 += 1,
            None => order.push((p, item.object_id, item.transform, 1, item.line)),
        }
    }
    let mut out = Vec::new();
    for (k, (p, id, transform, count, line)) in order.into_iter().enumerate() {
        let index = k + 1;
        let mut leaves = Vec::new();
        parts.leaves(
            path,
            &p,
            id,
            transform,
            (root_entry, line),
            &mut Vec::new(),
            &mut leaves,
        )?;
        let conf = cfg.get(&id);
        let mut mesh = Mesh::default();
        for l in &leaves {
            let (_, obj) = parts.get(&l.part, l.id).expect("leaves exist");
            let Content::Mesh {
                vertices,
                triangles,
            } = &obj.content
            else {
                continue;
            };
            let part_cfg = conf.and_then(|c| c.volumes.iter().find(|v| v.part_id == Some(l.id)));
            let printed = part_cfg.map_or(obj.kind == "model", |v| v.model_part);
            if printed {
                transformed(vertices, triangles, &l.transform, |_| true, &mut mesh);
            }
        }
        let (_, top) = parts.get(&p, id).expect("resolved above");
        let name = conf
            .and_then(|c| c.name.clone())
            .or_else(|| top.name.clone())
            .unwrap_or_else(|| format!("Object {index}"));
        if count > 1 && parts.root_part().meta("BambuStudio:3mfVersion").is_none() {
            notes.push(format!(
                "object {index} ({name}) has {count} instances in a file not written by BambuStudio/OrcaSlicer; they split it into separate objects"
            ));
        }
        if let Some(obj) = finish_object(
            path, root_entry, line, index, id, name, mesh, count, true, notes,
        )? {
            out.push(obj);
        }
    }
    Ok(out)
}
