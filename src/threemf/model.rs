//! Streaming reader of 3MF model parts (`3D/3dmodel.model` and, with the
//! production extension, `3D/Objects/*.model`): objects with their meshes or
//! components, build items, the unit, metadata. Events come from quick-xml's
//! plain `Reader` (BambuStudio writes undeclared prefixes, so names are matched
//! by their local part) and only vertices and triangle indices are kept, never a
//! tree of the document.

use glam::{DAffine3, DVec3};
use quick_xml::events::{BytesStart, Event};
use quick_xml::Reader;

/// A parse problem inside one model part: the line and what is wrong.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ModelParseError {
    /// 1-based line of the problem.
    pub line: usize,
    /// What is wrong and what to do.
    pub message: String,
}

/// The length unit of a model part, as a factor to millimetres.
pub fn unit_factor(unit: &str) -> Option<f64> {
    Some(match unit {
        "micron" => 0.001,
        "millimeter" => 1.0,
        "centimeter" => 10.0,
        "inch" => 25.4,
        "foot" => 304.8,
        "meter" => 1000.0,
        _ => return None,
    })
}

/// One `<component>`: a reference to another object, maybe in another part.
#[derive(Clone, Debug, PartialEq)]
pub struct ComponentRef {
    /// `p:path` of the part holding the object (`None`: the same part).
    pub path: Option<String>,
    /// The referenced object's resource id.
    pub object_id: u32,
    /// Placement of the component in the parent object's frame.
    pub transform: DAffine3,
    /// 1-based line, for messages.
    pub line: usize,
}

/// What an object is made of.
#[derive(Clone, Debug, PartialEq)]
pub enum Content {
    /// A triangle mesh: vertices in millimetres and vertex-index triples.
    Mesh {
        /// Vertices, already scaled by the part's unit.
        vertices: Vec<DVec3>,
        /// Triangles as indices into `vertices` (validated).
        triangles: Vec<[u32; 3]>,
    },
    /// Other objects placed by transforms.
    Components(Vec<ComponentRef>),
    /// No printable geometry (a beam lattice or slice stack only, or nothing).
    Empty {
        /// Why there is nothing to slice.
        reason: String,
    },
}

/// One `<object>` resource.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectRes {
    /// Resource id, unique within its part.
    pub id: u32,
    /// `name` attribute.
    pub name: Option<String>,
    /// `type` attribute (`model` when absent).
    pub kind: String,
    /// Mesh, components or nothing.
    pub content: Content,
    /// 1-based line of the `<object>` tag.
    pub line: usize,
}

/// One `<item>` of the `<build>`.
#[derive(Clone, Debug, PartialEq)]
pub struct BuildItem {
    /// `p:path` of the part holding the object (`None`: the root part).
    pub path: Option<String>,
    /// The object's resource id.
    pub object_id: u32,
    /// Placement on the plate.
    pub transform: DAffine3,
    /// 1-based line.
    pub line: usize,
}

/// A parsed model part.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ModelPart {
    /// Millimetres per file unit.
    pub unit: f64,
    /// Objects in file order.
    pub objects: Vec<ObjectRes>,
    /// Build items in file order (only the root part has them).
    pub build: Vec<BuildItem>,
    /// `<metadata name=…>` values of the model.
    pub metadata: Vec<(String, String)>,
    /// Bytes of XML read.
    pub xml_bytes: usize,
}

impl ModelPart {
    /// The value of a model metadata entry.
    pub fn meta(&self, name: &str) -> Option<&str> {
        self.metadata
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }

    /// The object with a resource id.
    pub fn object(&self, id: u32) -> Option<&ObjectRes> {
        self.objects.iter().find(|o| o.id == id)
    }
}

/// Parses a 3MF transform attribute: twelve numbers, the 3MF row-vector
/// convention `(x y z 1)·M`, which is glam's column layout one to one.
pub fn parse_transform(s: &str) -> Result<DAffine3, String> {
    let mut m = [0.0f64; 12];
    let mut n = 0;
    for tok in s.split_ascii_whitespace() {
        if n == 12 {
            return Err(format!("transform \"{s}\" has more than 12 numbers"));
        }
        m[n] = tok
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("transform \"{s}\": \"{tok}\" is not a finite number"))?;
        n += 1;
    }
    if n != 12 {
        return Err(format!(
            "transform \"{s}\" has {n} numbers; 3MF needs 12 (a 3×4 matrix)"
        ));
    }
    Ok(DAffine3::from_cols_array(&m))
}

fn local(name: &str) -> &str {
    name.rsplit(':').next().unwrap_or(name)
}

fn line_at(text: &str, pos: usize) -> usize {
    let pos = pos.min(text.len());
    1 + memchr_count(&text.as_bytes()[..pos])
}

fn memchr_count(b: &[u8]) -> usize {
    memchr::memchr_iter(b'\n', b).count()
}

/// Tracks line numbers lazily: counts newlines only up to the positions asked
/// for, moving forward, so the cost stays linear in the document.
struct Lines<'a> {
    text: &'a [u8],
    pos: usize,
    line: usize,
}

impl<'a> Lines<'a> {
    fn at(&mut self, pos: usize) -> usize {
        let pos = pos.min(self.text.len());
        if pos < self.pos {
            return 1 + memchr_count(&self.text[..pos]);
        }
        self.line += memchr_count(&self.text[self.pos..pos]);
        self.pos = pos;
        self.line
    }
}

/// The attributes of a tag as (local name, raw value) pairs; duplicate
/// attributes and malformed ones are errors.
fn attrs<'a>(e: &'a BytesStart<'a>) -> Result<Vec<(&'a str, std::borrow::Cow<'a, str>)>, String> {
    let mut out: Vec<(&str, std::borrow::Cow<str>)> = Vec::with_capacity(4);
    for a in e.attributes() {
        let a = a.map_err(|err| format!("malformed attribute in <{}>: {err}", e.name().0))?;
        let value = if a.value.contains('&') {
            std::borrow::Cow::Owned(
                a.normalized_value(quick_xml::XmlVersion::Implicit1_0)
                    .map_err(|err| format!("bad escape in attribute {}: {err}", a.key.0))?
                    .into_owned(),
            )
        } else {
            a.value
        };
        out.push((a.key.0, value));
    }
    Ok(out)
}

fn get<'b>(attrs: &'b [(&str, std::borrow::Cow<str>)], key: &str) -> Option<&'b str> {
    attrs
        .iter()
        .find(|(k, _)| *k == key)
        .map(|(_, v)| v.as_ref())
}

/// Like [`get`], but matches the local part of prefixed keys (`p:path`).
fn get_local<'b>(attrs: &'b [(&str, std::borrow::Cow<str>)], key: &str) -> Option<&'b str> {
    attrs
        .iter()
        .find(|(k, _)| local(k) == key && k.contains(':'))
        .map(|(_, v)| v.as_ref())
}

fn num(attrs: &[(&str, std::borrow::Cow<str>)], key: &str, tag: &str) -> Result<f64, String> {
    let v = get(attrs, key).ok_or_else(|| format!("<{tag}> has no {key} attribute"))?;
    v.trim()
        .parse::<f64>()
        .ok()
        .filter(|x| x.is_finite())
        .ok_or_else(|| format!("<{tag}> {key}=\"{v}\" is not a finite number"))
}

fn id(attrs: &[(&str, std::borrow::Cow<str>)], key: &str, tag: &str) -> Result<u32, String> {
    let v = get(attrs, key).ok_or_else(|| format!("<{tag}> has no {key} attribute"))?;
    v.trim()
        .parse::<u32>()
        .map_err(|_| format!("<{tag}> {key}=\"{v}\" is not a non-negative integer id"))
}

/// Splits a tag's raw attribute text into `(key, value)` pairs without
/// allocating; `None` for anything unusual (escapes, odd quoting), which the
/// caller then parses the careful way. Vertices and triangles are nearly all of
/// a model's bytes, so this is the reader's hot path.
fn raw_pairs(raw: &str, mut f: impl FnMut(&str, &str) -> Option<()>) -> Option<()> {
    let b = raw.as_bytes();
    let mut i = 0;
    loop {
        while i < b.len() && b[i].is_ascii_whitespace() {
            i += 1;
        }
        if i == b.len() {
            return Some(());
        }
        let k0 = i;
        while i < b.len() && b[i] != b'=' && !b[i].is_ascii_whitespace() {
            i += 1;
        }
        let key = &raw[k0..i];
        if i + 1 >= b.len() || b[i] != b'=' || (b[i + 1] != b'"' && b[i + 1] != b'\'') {
            return None;
        }
        let q = b[i + 1];
        let v0 = i + 2;
        let len = b[v0..].iter().position(|&c| c == q)?;
        let value = &raw[v0..v0 + len];
        if value.contains('&') {
            return None;
        }
        f(key, value)?;
        i = v0 + len + 1;
    }
}

/// `v.trim()`, skipped when `v` starts and ends with a visible ASCII
/// character (nearly every number in a model): `str::trim` walks chars.
fn trim(v: &str) -> &str {
    let b = v.as_bytes();
    match (b.first(), b.last()) {
        (Some(f), Some(l)) if f.is_ascii_graphic() && l.is_ascii_graphic() => v,
        _ => v.trim(),
    }
}

/// A plain decimal index of at most nine digits (no sign, no spaces), the
/// same value `str::parse::<u32>` gives; `None` for anything else.
fn digits(v: &str) -> Option<u32> {
    let b = v.as_bytes();
    if b.is_empty() || b.len() > 9 {
        return None;
    }
    let mut n = 0u32;
    for &c in b {
        let d = c.wrapping_sub(b'0');
        if d > 9 {
            return None;
        }
        n = n * 10 + u32::from(d);
    }
    Some(n)
}

fn fast_numbers(raw: &str, keys: [&str; 3]) -> Option<[f64; 3]> {
    let mut out = [f64::NAN; 3];
    let mut seen = [false; 3];
    raw_pairs(raw, |k, v| {
        if let Some(j) = keys.iter().position(|&x| x == k) {
            if seen[j] {
                return None;
            }
            seen[j] = true;
            out[j] = trim(v).parse::<f64>().ok().filter(|x| x.is_finite())?;
        }
        Some(())
    })?;
    seen.iter().all(|&s| s).then_some(out)
}

fn fast_ids(raw: &str) -> Option<[u32; 3]> {
    let mut out = [0u32; 3];
    let mut seen = [false; 3];
    raw_pairs(raw, |k, v| {
        let j = match k {
            "v1" => 0,
            "v2" => 1,
            "v3" => 2,
            _ => return Some(()),
        };
        if seen[j] {
            return None;
        }
        seen[j] = true;
        out[j] = digits(v).or_else(|| v.trim().parse::<u32>().ok())?;
        Some(())
    })?;
    seen.iter().all(|&s| s).then_some(out)
}

/// A run of `<vertex …/>` or `<triangle …/>` elements read without the XML
/// reader, on two threads for long runs: `Some(value)` per element, and the
/// bytes used (up to the end of the last element taken). The run stops
/// before the first element that is not plain (another tag, `>` or `<` or an
/// escape in a value, a missing or repeated attribute, a bad number or
/// index): the reader then takes it from there and reports it the careful
/// way, so results and errors are those of the element-by-element path.
fn bulk_run<T: Send>(
    rest: &str,
    close: &str,
    elem: &str,
    parse: impl Fn(&str) -> Option<T> + Sync,
) -> (Vec<T>, usize) {
    // Only the run before the closing tag is scanned (found with SIMD search).
    let end = memchr::memmem::find(rest.as_bytes(), close.as_bytes()).unwrap_or(rest.len());
    let scan = |from: usize, to: usize| bulk_scan(&rest[from..to], elem, &parse);
    let half = end / 2;
    let split = rest.as_bytes()[half..end]
        .iter()
        .position(|&c| c == b'<')
        .map(|i| half + i);
    match split {
        Some(mid) if end > BULK_PARALLEL => {
            let ((mut a, used_a, whole_a), (b, used_b, _)) =
                crate::cores::join(|| scan(0, mid), || scan(mid, end));
            if !whole_a {
                return (a, used_a);
            }
            a.extend(b);
            (a, mid + used_b)
        }
        _ => {
            let (v, used, _) = scan(0, end);
            (v, used)
        }
    }
}

/// Long runs (bytes) are split between two threads.
const BULK_PARALLEL: usize = 1 << 16;

/// [`bulk_run`] over one slice: the values, the bytes used, and whether the
/// slice held nothing but plain elements and whitespace.
fn bulk_scan<T>(
    text: &str,
    elem: &str,
    parse: &impl Fn(&str) -> Option<T>,
) -> (Vec<T>, usize, bool) {
    let b = text.as_bytes();
    let mut out = Vec::with_capacity(b.len() / 48);
    let mut used = 0;
    let mut i = 0;
    loop {
        while i < b.len() && b[i].is_ascii_whitespace() {
            i += 1;
        }
        if i == b.len() {
            return (out, used, true);
        }
        let Some(after) = b[i..]
            .strip_prefix(b"<")
            .and_then(|r| r.strip_prefix(elem.as_bytes()))
        else {
            return (out, used, false);
        };
        let a0 = i + 1 + elem.len();
        if !after.first().is_some_and(|c| c.is_ascii_whitespace()) {
            return (out, used, false);
        }
        let Some(gt) = memchr::memchr2(b'>', b'<', &b[a0..]) else {
            return (out, used, false);
        };
        let close = a0 + gt;
        if b[close] != b'>' || b[close - 1] != b'/' {
            return (out, used, false);
        }
        let Some(v) = parse(&text[a0..close - 1]) else {
            return (out, used, false);
        };
        out.push(v);
        i = close + 1;
        used = i;
    }
}

#[derive(Default)]
struct CurObject {
    id: u32,
    name: Option<String>,
    kind: String,
    line: usize,
    vertices: Vec<DVec3>,
    triangles: Vec<[u32; 3]>,
    has_mesh: bool,
    components: Vec<ComponentRef>,
    has_components: bool,
    beams: bool,
    slices: bool,
}

/// Parses one model part. `text` is the whole XML document (decompressed into
/// memory, capped by the package reader); nothing but the vertices, indices,
/// components and items is kept.
pub fn parse_model(text: &str) -> Result<ModelPart, ModelParseError> {
    let mut reader = Reader::from_str(text);
    reader.config_mut().check_end_names = true;
    let mut lines = Lines {
        text: text.as_bytes(),
        pos: 0,
        line: 1,
    };
    let mut part = ModelPart {
        unit: 1.0,
        xml_bytes: text.len(),
        ..ModelPart::default()
    };
    let mut stack: Vec<String> = Vec::new();
    let mut cur: Option<CurObject> = None;
    let mut meta_name: Option<String> = None;
    let mut meta_text = String::new();
    let mut seen_model = false;
    let mut ids = std::collections::HashMap::new();

    loop {
        let pos = reader.buffer_position() as usize;
        let ev = match reader.read_event() {
            Ok(ev) => ev,
            Err(e) => {
                let at = reader.error_position() as usize;
                return Err(ModelParseError {
                    line: line_at(text, at),
                    message: format!("malformed XML: {e}; the file is damaged, re-export it"),
                });
            }
        };
        let fail = |lines: &mut Lines, message: String| ModelParseError {
            line: lines.at(pos),
            message,
        };
        match ev {
            Event::Start(ref e) | Event::Empty(ref e) => {
                let is_empty = matches!(ev, Event::Empty(_));
                let qname = e.name().0;
                // Core elements are unprefixed; extension elements that reuse
                // core names (`s:vertex` in a slice stack) must not match.
                let tag = if qname.contains(':') { "" } else { qname };
                let parent = match stack.last() {
                    Some(p) if p.contains(':') => ":",
                    Some(p) => p.as_str(),
                    None => "",
                };
                if local(qname) == "beamlattice" {
                    if let Some(c) = cur.as_mut() {
                        c.beams = true;
                    }
                }
                match (parent, tag) {
                    ("", "model") => {
                        seen_model = true;
                        let a = attrs(e).map_err(|m| fail(&mut lines, m))?;
                        if let Some(u) = get(&a, "unit") {
                            part.unit = unit_factor(u).ok_or_else(|| {
                                fail(
                                    &mut lines,
                                    format!("unknown unit \"{u}\"; 3MF allows micron, millimeter, centimeter, inch, foot, meter"),
                                )
                            })?;
                        }
                    }
                    ("", _) => {
                        return Err(fail(
                            &mut lines,
                            format!("the root element is <{qname}>, not <model>; this is not a 3MF model part"),
                        ))
                    }
                    ("model", "metadata") => {
                        let a = attrs(e).map_err(|m| fail(&mut lines, m))?;
                        meta_name = get(&a, "name").map(str::to_string);
                        meta_text.clear();
                        if is_empty {
                            if let Some(n) = meta_name.take() {
                                part.metadata.push((n, String::new()));
                            }
                        }
                    }
                    ("resources", "object") => {
                        let a = attrs(e).map_err(|m| fail(&mut lines, m))?;
                        let oid = id(&a, "id", "object").map_err(|m| fail(&mut lines, m))?;
                        let line = lines.at(pos);
                        if let Some(prev) = ids.insert(oid, line) {
                            return Err(ModelParseError {
                                line,
                                message: format!(
                                    "duplicate object id {oid} (first used on line {prev}); ids must be unique, re-export the project"
                                ),
                            });
                        }
                        cur = Some(CurObject {
                            id: oid,
                            name: get(&a, "name").map(str::to_string),
                            kind: get(&a, "type").unwrap_or("model").to_string(),
                            line,
                            slices: get_local(&a, "slicestackid").is_some(),
                            ..CurObject::default()
                        });
                    }
                    ("object", "mesh") => {
                        if let Some(c) = cur.as_mut() {
                            c.has_mesh = true;
                        }
                    }
                    ("vertices", "vertex") => {
                        let [x, y, z] = match fast_numbers(e.attributes_raw(), ["x", "y", "z"]) {
                            Some(v) => v,
                            None => {
                                let a = attrs(e).map_err(|m| fail(&mut lines, m))?;
                                [
                                    num(&a, "x", "vertex").map_err(|m| fail(&mut lines, m))?,
                                    num(&a, "y", "vertex").map_err(|m| fail(&mut lines, m))?,
                                    num(&a, "z", "vertex").map_err(|m| fail(&mut lines, m))?,
                                ]
                            }
                        };
                        if let Some(c) = cur.as_mut() {
                            c.vertices.push(DVec3::new(x, y, z) * part.unit);
                        }
                    }
                    ("triangles", "triangle") => {
                        let t = match fast_ids(e.attributes_raw()) {
                            Some(t) => t,
                            None => {
                                let a = attrs(e).map_err(|m| fail(&mut lines, m))?;
                                let mut t = [0u32; 3];
                                for (k, key) in ["v1", "v2", "v3"].iter().enumerate() {
                                    t[k] = id(&a, key, "triangle").map_err(|m| fail(&mut lines, m))?;
                                }
                                t
                            }
                        };
                        if let Some(c) = cur.as_mut() {
                            let n = c.vertices.len() as u32;
                            if let Some(bad) = t.iter().find(|&&v| v >= n) {
                                return Err(fail(
                                    &mut lines,
                                    format!(
                                        "triangle {} uses vertex index {bad}, but object {} has only {n} vertices (0..{}); the mesh is damaged, re-export it",
                                        c.triangles.len() + 1,
                                        c.id,
                                        n.saturating_sub(1)
                                    ),
                                ));
                            }
                            c.triangles.push(t);
                        }
                    }
                    ("object", "components") => {
                        if let Some(c) = cur.as_mut() {
                            c.has_components = true;
                        }
                    }
                    ("components", "component") => {
                        let a = attrs(e).map_err(|m| fail(&mut lines, m))?;
                        let oid = id(&a, "objectid", "component").map_err(|m| fail(&mut lines, m))?;
                        let transform = match get(&a, "transform") {
                            Some(t) => parse_transform(t).map_err(|m| fail(&mut lines, m))?,
                            None => DAffine3::IDENTITY,
                        };
                        let line = lines.at(pos);
                        if let Some(c) = cur.as_mut() {
                            c.components.push(ComponentRef {
                                path: get_local(&a, "path").map(str::to_string),
                                object_id: oid,
                                transform,
                                line,
                            });
                        }
                    }
                    ("build", "item") => {
                        let a = attrs(e).map_err(|m| fail(&mut lines, m))?;
                        let oid = id(&a, "objectid", "item").map_err(|m| fail(&mut lines, m))?;
                        let transform = match get(&a, "transform") {
                            Some(t) => parse_transform(t).map_err(|m| fail(&mut lines, m))?,
                            None => DAffine3::IDENTITY,
                        };
                        let line = lines.at(pos);
                        part.build.push(BuildItem {
                            path: get_local(&a, "path").map(str::to_string),
                            object_id: oid,
                            transform,
                            line,
                        });
                    }
                    _ => {}
                }
                if !is_empty {
                    stack.push(qname.to_string());
                    // The bulk of a model: its vertex and triangle runs.
                    if let Some(c) = cur.as_mut() {
                        // The reader's input is the rest of `text` from its position.
                        let rest = text.get(reader.buffer_position() as usize..).unwrap_or("");
                        debug_assert_eq!(rest.len(), reader.get_ref().len());
                        let used = match tag {
                            "vertices" => {
                                let unit = part.unit;
                                let (v, used) = bulk_run(rest, "</vertices", "vertex", |raw| {
                                    fast_numbers(raw, ["x", "y", "z"])
                                        .map(|[x, y, z]| DVec3::new(x, y, z) * unit)
                                });
                                c.vertices.extend(v);
                                used
                            }
                            "triangles" => {
                                let n = c.vertices.len() as u32;
                                let (t, used) = bulk_run(rest, "</triangles", "triangle", |raw| {
                                    fast_ids(raw).filter(|t| t.iter().all(|&v| v < n))
                                });
                                c.triangles.extend(t);
                                used
                            }
                            _ => 0,
                        };
                        std::io::BufRead::consume(&mut reader.stream(), used);
                    }
                } else if tag == "object" && parent == "resources" {
                    finish_object(&mut cur, &mut part);
                }
            }
            Event::End(ref e) => {
                let tag = e.name().0.to_string();
                stack.pop();
                match tag.as_str() {
                    "object" => finish_object(&mut cur, &mut part),
                    "metadata" if stack.last().map(String::as_str) == Some("model") => {
                        if let Some(n) = meta_name.take() {
                            part.metadata.push((n, std::mem::take(&mut meta_text)));
                        }
                    }
                    _ => {}
                }
            }
            Event::Text(t) if meta_name.is_some() => {
                meta_text.push_str(&t.xml_content(quick_xml::XmlVersion::Implicit1_0));
            }
            Event::GeneralRef(r) if meta_name.is_some() => {
                if let Ok(Some(c)) = r.resolve_char_ref() {
                    meta_text.push(c);
                }
                let name: &str = &r;
                meta_text.push_str(match name {
                    "amp" => "&",
                    "lt" => "<",
                    "gt" => ">",
                    "quot" => "\"",
                    "apos" => "'",
                    _ => "",
                });
            }
            Event::Eof => break,
            _ => {}
        }
    }
    if !stack.is_empty() {
        return Err(ModelParseError {
            line: line_at(text, text.len()),
            message: format!(
                "the XML ends inside <{}>: the file is truncated; re-export it",
                stack.last().map(String::as_str).unwrap_or("?")
            ),
        });
    }
    if !seen_model {
        return Err(ModelParseError {
            line: 1,
            message: "no <model> element: the part is empty or not 3MF XML".into(),
        });
    }
    Ok(part)
}

fn finish_object(cur: &mut Option<CurObject>, part: &mut ModelPart) {
    let Some(c) = cur.take() else { return };
    let content = if c.has_mesh && !c.triangles.is_empty() {
        Content::Mesh {
            vertices: c.vertices,
            triangles: c.triangles,
        }
    } else if c.has_components && !c.components.is_empty() {
        Content::Components(c.components)
    } else {
        let reason = if c.beams {
            "a beam lattice only (no triangles)"
        } else if c.slices {
            "a slice stack only (no triangles)"
        } else if c.has_mesh {
            "an empty mesh"
        } else {
            "neither a mesh nor components"
        };
        Content::Empty {
            reason: reason.into(),
        }
    };
    part.objects.push(ObjectRes {
        id: c.id,
        name: c.name,
        kind: c.kind,
        content,
        line: c.line,
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    const CUBE: &str = r#"<?xml version="1.0" encoding="UTF-8"?>
<model unit="centimeter" xmlns="http://schemas.microsoft.com/3dmanufacturing/core/2015/02">
 <metadata name="Application">Test &amp; Co</metadata>
 <resources>
  <object id="1" type="model" name="tri">
   <mesh><vertices>
     <vertex x="0" y="0" z="0"/><vertex x="1" y="0" z="0"/><vertex x="0" y="1" z="2"/>
   </vertices><triangles><triangle v1="0" v2="1" v3="2"/></triangles></mesh>
  </object>
  <object id="2"><components><component objectid="1" transform="1 0 0 0 1 0 0 0 1 0 0 5"/></components></object>
 </resources>
 <build><item objectid="2" transform="2 0 0 0 2 0 0 0 2 0 0 0"/></build>
</model>"#;

    #[test]
    fn reads_objects_components_items_and_units() {
        let p = parse_model(CUBE).unwrap();
        assert_eq!(p.unit, 10.0);
        assert_eq!(p.meta("Application"), Some("Test & Co"));
        assert_eq!(p.objects.len(), 2);
        match &p.objects[0].content {
            Content::Mesh {
                vertices,
                triangles,
            } => {
                assert_eq!(vertices[2], DVec3::new(0.0, 10.0, 20.0));
                assert_eq!(triangles.len(), 1);
            }
            other => panic!("{other:?}"),
        }
        match &p.objects[1].content {
            Content::Components(c) => assert_eq!(c[0].transform.translation.z, 5.0),
            other => panic!("{other:?}"),
        }
        assert_eq!(p.build[0].transform.matrix3.x_axis.x, 2.0);
    }

    /// A model with long vertex and triangle runs; `odd` adds irregular
    /// elements (a comment, an entity, spaces, a non-self-closing vertex).
    fn big_model(n: usize, odd: bool, bad_index_at: Option<usize>) -> String {
        let mut t = String::from("<?xml version=\"1.0\"?>\n<model unit=\"millimeter\"><resources><object id=\"1\" type=\"model\"><mesh>\n<vertices>\n");
        for i in 0..n {
            if odd && i == n / 2 + 3 {
                t += "<!-- half way -->\n<vertex x = \"1\" y=\"&#50;\" z=\"3\"></vertex>\n";
            }
            t += &format!(
                "  <vertex x=\"{}.{i}\" y='-{i}.25' z=\"{}e-1\"/>\n",
                i % 7,
                i % 100
            );
        }
        t += "</vertices>\n<triangles>\n";
        for i in 0..n - 2 {
            let v3 = if bad_index_at == Some(i) {
                10 * n
            } else {
                i + 2
            };
            t += &format!("  <triangle v1=\"{i}\" v2=\"{}\" v3=\"{v3}\"/>\n", i + 1);
        }
        t += "</triangles>\n</mesh></object></resources><build><item objectid=\"1\"/></build></model>\n";
        t
    }

    /// The same text, with a comment first in each run, so the XML reader
    /// takes every element the careful way.
    fn careful(text: &str) -> String {
        text.replace("<vertices>", "<vertices><!-- -->")
            .replace("<triangles>", "<triangles><!-- -->")
    }

    #[test]
    fn bulk_runs_agree_with_the_xml_reader() {
        for odd in [false, true] {
            let text = big_model(5000, odd, None);
            assert!(text.len() > 2 * BULK_PARALLEL);
            let bulk = parse_model(&text).unwrap();
            let mut slow = parse_model(&careful(&text)).unwrap();
            slow.xml_bytes = bulk.xml_bytes;
            assert_eq!(bulk, slow, "odd {odd}");
        }
        for at in [10, 4000] {
            let text = big_model(5000, true, Some(at));
            let bulk = parse_model(&text).unwrap_err();
            let slow = parse_model(&careful(&text)).unwrap_err();
            assert_eq!(bulk, slow, "bad index at {at}");
        }
    }

    #[test]
    fn fast_path_agrees_with_the_careful_one() {
        assert_eq!(
            fast_numbers(r#" x="1.5" y='-2' z="3e-1""#, ["x", "y", "z"]),
            Some([1.5, -2.0, 0.3])
        );
        assert_eq!(fast_numbers(r#" x="1" y="2""#, ["x", "y", "z"]), None);
        assert_eq!(
            fast_numbers(r#" x="1" x="2" y="2" z="3""#, ["x", "y", "z"]),
            None
        );
        assert_eq!(
            fast_numbers(r#" x="&#49;" y="2" z="3""#, ["x", "y", "z"]),
            None
        );
        assert_eq!(fast_ids(r#" v1="0" v2="1" v3="2" p1="5""#), Some([0, 1, 2]));
        assert_eq!(fast_ids(r#" v1="0" v2="-1" v3="2""#), None);
        let mut r = Reader::from_str(r#"<vertex x="1" y="2" z="3"/>"#);
        match r.read_event().unwrap() {
            Event::Empty(e) => assert_eq!(
                fast_numbers(e.attributes_raw(), ["x", "y", "z"]),
                Some([1.0, 2.0, 3.0])
            ),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn transform_layout_matches_3mf() {
        // Rotation of 90° about z: x → y.
        let t = parse_transform("0 1 0 -1 0 0 0 0 1 10 20 30").unwrap();
        let p = t.transform_point3(DVec3::new(1.0, 0.0, 0.0));
        assert!((p - DVec3::new(10.0, 21.0, 30.0)).length() < 1e-12);
        assert!(parse_transform("1 0 0").is_err());
        assert!(parse_transform("1 0 0 0 1 0 0 0 1 0 0 nan").is_err());
    }

    #[test]
    fn errors_name_the_line() {
        let bad = CUBE.replace("v3=\"2\"", "v3=\"7\"");
        let e = parse_model(&bad).unwrap_err();
        assert_eq!(e.line, 8);
        assert!(e.message.contains("vertex index 7"), "{}", e.message);
        let trunc = &CUBE[..CUBE.len() / 2];
        assert!(parse_model(trunc).is_err());
        let dup = CUBE.replace("object id=\"2\"", "object id=\"1\"");
        assert!(parse_model(&dup)
            .unwrap_err()
            .message
            .contains("duplicate object id 1"));
    }
}
