//! Writing projects: the profile entries and varilayer's recipe entry into a
//! copy of the project (every other entry a raw copy), or a new minimal
//! PrusaSlicer project from a mesh; and the warnings about what the slicer
//! would ignore.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;

use glam::DVec3;

use super::orca_rules::check_orca_profile;
use super::package::{self, Package};
use super::profile::{format_profile_text, parse_profile_text, ProfileLine};
use super::project::{
    read_project, MetaObject, ObjectProfile, Project, ProjectObject, SlicerTarget, VarilayerMeta,
    WriteOptions,
};
use super::{ThreeMfError, ORCA_PROFILE, PRUSA_PROFILE, ROOT_MODEL, VARILAYER_META};
use crate::mesh::Mesh;
use crate::numbers::{fixed, trimmed};
use crate::recipe::Recipe;
use crate::stack::{LayerStack, SliceParams};

/// Writes `output` as a copy of the project `input` with the given profiles;
/// see [`write_project_with`].
pub fn write_project(
    input: &Path,
    output: &Path,
    profiles: &[ObjectProfile],
    target: SlicerTarget,
) -> Result<(), ThreeMfError> {
    write_project_with(input, output, profiles, target, WriteOptions::default())
}

/// Writes `output` (may equal `input`) as a copy of `input` in which the
/// target's profile entry carries the given profiles (other objects' existing
/// lines are kept) and `Metadata/varilayer.json` their recipes. Every other
/// entry is a raw copy; the write is atomic.
pub fn write_project_with(
    input: &Path,
    output: &Path,
    profiles: &[ObjectProfile],
    target: SlicerTarget,
    opts: WriteOptions,
) -> Result<(), ThreeMfError> {
    let orca_points = orca_checked(input, profiles, target)?;
    let mut pkg = Package::open(input)?;
    let mut replace = Vec::new();
    for &entry in target.entries() {
        let mut lines = match pkg.read_text(entry)? {
            Some(t) => match parse_profile_text(&t) {
                Ok(l) => l,
                Err(_) if opts.replace_malformed => Vec::new(),
                Err(e) => {
                    return Err(ThreeMfError::Profile {
                        path: input.to_path_buf(),
                        entry: pkg.find(entry).unwrap_or(entry).to_string(),
                        line: e.line,
                        message: format!(
                            "{}; the existing profile is malformed, pass --replace-malformed to overwrite it",
                            e.message
                        ),
                    })
                }
            },
            None => Vec::new(),
        };
        for (k, p) in profiles.iter().enumerate() {
            lines.retain(|l| l.object_id != p.index);
            let points = match (&orca_points, entry == ORCA_PROFILE) {
                (Some(checked), true) => checked[k].clone(),
                _ => p.points.clone(),
            };
            lines.push(ProfileLine {
                object_id: p.index,
                points,
            });
        }
        replace.push((entry.to_string(), format_profile_text(&lines).into_bytes()));
    }
    let mut meta: VarilayerMeta = pkg
        .read_text(VARILAYER_META)?
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    meta.version = 1;
    let mut any_recipe = false;
    for p in profiles {
        meta.objects.retain(|m| m.object_id != p.index);
        if let Some(r) = &p.recipe {
            any_recipe = true;
            meta.objects.push(MetaObject {
                object_id: p.index,
                recipe: r.clone(),
            });
        }
    }
    meta.objects.sort_by_key(|m| m.object_id);
    if any_recipe || pkg.find(VARILAYER_META).is_some() {
        let json = serde_json::to_string_pretty(&meta).expect("plain data serialises");
        replace.push((VARILAYER_META.to_string(), json.into_bytes()));
    }
    pkg.write_with(output, &replace, &[])
}

/// Profile points, `(z, h)`.
type Points = Vec<(f64, f64)>;

/// For an Orca/Bambu target: each profile checked against the engine's rules
/// ([`check_orca_profile`]), fixes reported on stderr; the first rule that
/// cannot be fixed is an error, before anything is written.
fn orca_checked(
    input: &Path,
    profiles: &[ObjectProfile],
    target: SlicerTarget,
) -> Result<Option<Vec<Points>>, ThreeMfError> {
    if !target.entries().contains(&ORCA_PROFILE) || profiles.is_empty() {
        return Ok(None);
    }
    let project = read_project(input)?;
    let mut out = Vec::with_capacity(profiles.len());
    for p in profiles {
        let Some(object) = project.objects.iter().find(|o| o.index == p.index) else {
            return Err(ThreeMfError::Objects {
                path: input.to_path_buf(),
                message: format!(
                    "a profile for object {} but the project has {} objects; BambuStudio/OrcaSlicer would ignore it",
                    p.index,
                    project.objects.len()
                ),
            });
        };
        let checked =
            check_orca_profile(&p.points, &project.orca_object(object)).map_err(|rule| {
                ThreeMfError::SlicerRule {
                    path: input.to_path_buf(),
                    index: object.index,
                    name: object.name.clone(),
                    rule: Box::new(rule),
                }
            })?;
        for f in &checked.fixes {
            eprintln!(
                "varilayer: warning: object {} ({}): {f}",
                object.index, object.name
            );
        }
        out.push(checked.points);
    }
    Ok(Some(out))
}

/// Warnings where the slicer would silently not reproduce the stack: a
/// disabled variable layer height, a first layer that differs from the
/// slicer's, heights outside the slicer's limits (or so thin that its
/// `h_min/2` sampling skips them), heights off SuperSlicer's `z_step` grid,
/// and a final z away from the object height.
pub fn slicer_warnings(
    project: &Project,
    object: &ProjectObject,
    stack: &LayerStack,
) -> Vec<String> {
    let mut w = Vec::new();
    let who = project.slicer.label();
    let tag = format!("object {} ({})", object.index, object.name);
    if project.settings.variable_layer_height() == Some(false) {
        w.push(format!(
            "the project's printer has variable_layer_height = 0: {who} ignores every layer-height profile (PrusaSlicer #12446); enable \"Variable layer height\" in the printer settings"
        ));
    }
    if (stack.top() - object.height).abs() > 1e-3 {
        w.push(format!(
            "{tag}: the stack ends at {} mm but the object is {} mm tall; the slicer discards such a profile",
            fixed(stack.top(), 4),
            fixed(object.height, 4)
        ));
    }
    if let Some(l) = project.slicer_limits() {
        let heights = stack.heights();
        if let Some(&h0) = heights.first() {
            if (h0 - l.first_layer).abs() > 1e-6 && heights.len() > 1 {
                w.push(format!(
                    "{tag}: first layer {} mm, but the project's first_layer_height is {} mm; the slicer prints its own first layer and the layers above shift",
                    trimmed(h0, 4),
                    trimmed(l.first_layer, 4)
                ));
            }
        }
        let rest = if heights.len() > 1 {
            &heights[1..]
        } else {
            &heights[..0]
        };
        let lo = rest.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = rest.iter().copied().fold(0.0, f64::max);
        if lo < l.min - 1e-9 || hi > l.max + 1e-9 {
            w.push(format!(
                "{tag}: layer heights {}..{} mm fall outside the printer's {}..{} mm; the slicer may clamp them (use --min-height/--max-height within the printer's range)",
                trimmed(lo, 4),
                trimmed(hi, 4),
                trimmed(l.min, 4),
                trimmed(l.max, 4)
            ));
        }
        if lo < 0.5 * l.min {
            w.push(format!(
                "{tag}: a {} mm layer is thinner than half the slicer's minimum ({} mm): the slicer samples the profile {} mm above each layer bottom and will skip it",
                trimmed(lo, 4),
                trimmed(l.min, 4),
                trimmed(l.min / 2.0, 4)
            ));
        }
    }
    if let Some(step) = project.settings.z_step() {
        let off = stack
            .heights()
            .iter()
            .any(|h| ((h / step).round() * step - h).abs() > 1e-6);
        if off {
            w.push(format!(
                "{tag}: layer heights are not multiples of the printer's z_step {} mm; SuperSlicer rounds each one",
                trimmed(step, 4)
            ));
        }
    }
    if let Some(p) = &object.profile {
        if let Some(&(z, _)) = p.last() {
            if (z - object.height).abs() > 1e-3 {
                w.push(format!(
                    "{tag}: the existing profile ends at z = {} but the object is {} mm tall (PrusaSlicer #1808): the slicer ignores that profile; it is replaced",
                    trimmed(z, 6),
                    trimmed(object.height, 6)
                ));
            }
        }
    }
    w
}

/// Writes a new minimal PrusaSlicer project holding one mesh and its profile:
/// content types, relationships, the model (vertices at 6 decimals), the
/// profile, a print config with the stack's first layer and limits (so the
/// slicer's first layer matches), and varilayer's recipe when given.
pub fn write_new_project_from_mesh(
    mesh: &Mesh,
    name: &str,
    output: &Path,
    points: &[(f64, f64)],
    params: &SliceParams,
    recipe: Option<&Recipe>,
) -> Result<(), ThreeMfError> {
    let mut m = mesh.clone();
    m.drop_to_bed();
    let model = model_xml(&m, name);
    let profile = format_profile_text(&[ProfileLine {
        object_id: 1,
        points: points.to_vec(),
    }]);
    let layer_height = params.limits.max.min(0.2).max(params.limits.min);
    let config = format!(
        "; generated by varilayer {}\n\n; first_layer_height = {}\n; layer_height = {}\n; max_layer_height = {}\n; min_layer_height = {}\n; variable_layer_height = 1\n",
        env!("CARGO_PKG_VERSION"),
        trimmed(params.first_layer, 6),
        trimmed(layer_height, 6),
        trimmed(params.limits.max, 6),
        trimmed(params.limits.min, 6),
    );
    let model_config = format!(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<config>\n <object id=\"1\" instances_count=\"1\">\n  <metadata type=\"object\" key=\"name\" value=\"{}\"/>\n  <volume firstid=\"0\" lastid=\"{}\">\n   <metadata type=\"volume\" key=\"name\" value=\"{}\"/>\n   <metadata type=\"volume\" key=\"volume_type\" value=\"ModelPart\"/>\n  </volume>\n </object>\n</config>\n",
        xml_escape(name),
        m.len().saturating_sub(1),
        xml_escape(name)
    );
    let mut entries: Vec<(&str, Vec<u8>)> = vec![
        ("[Content_Types].xml", CONTENT_TYPES.as_bytes().to_vec()),
        ("_rels/.rels", RELS.as_bytes().to_vec()),
        (ROOT_MODEL, model.into_bytes()),
        ("Metadata/Slic3r_PE.config", config.into_bytes()),
        ("Metadata/Slic3r_PE_model.config", model_config.into_bytes()),
        (PRUSA_PROFILE, profile.into_bytes()),
    ];
    if let Some(r) = recipe {
        let meta = VarilayerMeta {
            version: 1,
            objects: vec![MetaObject {
                object_id: 1,
                recipe: r.clone(),
            }],
        };
        entries.push((
            VARILAYER_META,
            serde_json::to_string_pretty(&meta)
                .expect("plain data")
                .into_bytes(),
        ));
    }
    package::write_new(output, &entries)
}

const CONTENT_TYPES: &str = "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<Types xmlns=\"http://schemas.openxmlformats.org/package/2006/content-types\">\n <Default Extension=\"rels\" ContentType=\"application/vnd.openxmlformats-package.relationships+xml\"/>\n <Default Extension=\"model\" ContentType=\"application/vnd.ms-package.3dmanufacturing-3dmodel+xml\"/>\n <Default Extension=\"png\" ContentType=\"image/png\"/>\n</Types>";
const RELS: &str = "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<Relationships xmlns=\"http://schemas.openxmlformats.org/package/2006/relationships\">\n <Relationship Target=\"/3D/3dmodel.model\" Id=\"rel-1\" Type=\"http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel\"/>\n</Relationships>";

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn model_xml(mesh: &Mesh, name: &str) -> String {
    let mut index: HashMap<[u64; 3], u32> = HashMap::new();
    let mut verts: Vec<DVec3> = Vec::new();
    let mut tris: Vec<[u32; 3]> = Vec::with_capacity(mesh.len());
    for t in &mesh.triangles {
        tris.push(t.map(|v| {
            let key = [v.x.to_bits(), v.y.to_bits(), v.z.to_bits()];
            *index.entry(key).or_insert_with(|| {
                verts.push(v);
                verts.len() as u32 - 1
            })
        }));
    }
    let mut s = String::with_capacity(64 * (verts.len() + tris.len()) + 1024);
    s.push_str("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<model unit=\"millimeter\" xml:lang=\"en-US\" xmlns=\"http://schemas.microsoft.com/3dmanufacturing/core/2015/02\" xmlns:slic3rpe=\"http://schemas.slic3r.org/3mf/2017/06\">\n");
    s.push_str(" <metadata name=\"slic3rpe:Version3mf\">1</metadata>\n");
    let _ = writeln!(
        s,
        " <metadata name=\"Title\">{}</metadata>",
        xml_escape(name)
    );
    let _ = writeln!(
        s,
        " <metadata name=\"Application\">varilayer-{}</metadata>",
        env!("CARGO_PKG_VERSION")
    );
    s.push_str(" <resources>\n  <object id=\"1\" type=\"model\">\n   <mesh>\n    <vertices>\n");
    for v in &verts {
        let _ = writeln!(
            s,
            "     <vertex x=\"{}\" y=\"{}\" z=\"{}\"/>",
            trimmed(v.x, 6),
            trimmed(v.y, 6),
            trimmed(v.z, 6)
        );
    }
    s.push_str("    </vertices>\n    <triangles>\n");
    for t in &tris {
        let _ = writeln!(
            s,
            "     <triangle v1=\"{}\" v2=\"{}\" v3=\"{}\"/>",
            t[0], t[1], t[2]
        );
    }
    s.push_str("    </triangles>\n   </mesh>\n  </object>\n </resources>\n <build>\n  <item objectid=\"1\" printable=\"1\"/>\n </build>\n</model>\n");
    s
}
