//! Triangle meshes and the readers for STL (binary and ASCII) and Wavefront OBJ.
//!
//! A [`Mesh`] is a triangle soup in f64: adaptive slicing only needs each facet's
//! z-extent, normal and area, so no vertex indexing is built (indexing is what
//! makes `stl_io::read_stl` slow, see below).
//!
//! Why not `stl_io`: measured on this project's test data and on generated
//! files (`tests/core.rs::stl_io_misreads`), `stl_io` 0.11 rejects
//! `prusaslicer_20mmbox_ascii_nonstandard.stl` ("expected finite f32, got
//! inf": it validates the stored normal, which slicing never uses), detects an
//! ASCII file that begins with a bare `solid` line as binary ("failed to fill
//! whole buffer"), reads f32 only, and takes 10.6 ms for the 4 MB XL gantry
//! STL where this reader takes 1.6 ms (`cargo bench --bench slicing read_stl`).
//! Our reader decides binary vs. ASCII by the size rule `84 + 50·n` first
//! (so a binary header that starts with `solid` is read right) and only then
//! by the `solid` keyword.
//! ```
//! use varilayer::mesh::{parse_mesh, write_binary_stl, MeshFormat, detect_format};
//! use varilayer::shapes;
//! use std::path::Path;
//! // Any mesh round-trips through binary STL; the format is told by content.
//! let cube = shapes::cuboid(20.0, 10.0, 5.0);
//! let bytes = write_binary_stl(&cube, "example");
//! assert_eq!(detect_format(&bytes, Path::new("cube.stl")), Some(MeshFormat::BinaryStl));
//! let back = parse_mesh(&bytes, Path::new("cube.stl")).unwrap();
//! assert_eq!(back.len(), cube.len());
//! assert!((back.height() - 5.0).abs() < 1e-6);
//! ```

use std::fmt;
use std::path::{Path, PathBuf};

use glam::DVec3;

use crate::stack::surface::{RecordsError, Surface};

/// A triangle soup with f64 coordinates in millimetres.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// The facets, each as three vertices in file order.
    pub triangles: Vec<[DVec3; 3]>,
}

/// Axis-aligned bounds of a mesh.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    /// Smallest coordinate on each axis.
    pub min: DVec3,
    /// Largest coordinate on each axis.
    pub max: DVec3,
}

impl Mesh {
    /// Number of facets.
    pub fn len(&self) -> usize {
        self.triangles.len()
    }

    /// True when the mesh has no facets.
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// Bounds over all vertices, `None` for an empty mesh.
    pub fn bounds(&self) -> Option<Bounds> {
        let first = self.triangles.first()?[0];
        let mut b = Bounds {
            min: first,
            max: first,
        };
        for t in &self.triangles {
            for v in t {
                b.min = b.min.min(*v);
                b.max = b.max.max(*v);
            }
        }
        Some(b)
    }

    /// Height of the mesh along z (0 for an empty mesh).
    pub fn height(&self) -> f64 {
        self.bounds().map_or(0.0, |b| b.max.z - b.min.z)
    }

    /// Moves the mesh so its lowest vertex sits at z = 0: the frame every
    /// layer stack and slicer profile is expressed in.
    pub fn drop_to_bed(&mut self) {
        if let Some(b) = self.bounds() {
            let dz = DVec3::new(0.0, 0.0, b.min.z);
            for t in &mut self.triangles {
                for v in t.iter_mut() {
                    *v -= dz;
                }
            }
        }
    }

    /// Checks that the mesh can be sliced: at least one facet, finite
    /// coordinates and a positive height.
    pub fn validate(&self) -> Result<(), MeshProblem> {
        if self.triangles.is_empty() {
            return Err(MeshProblem::Empty);
        }
        for (i, t) in self.triangles.iter().enumerate() {
            if t.iter().any(|v| !v.is_finite()) {
                return Err(MeshProblem::NonFinite { facet: i });
            }
        }
        if self.height() <= 1e-9 {
            return Err(MeshProblem::ZeroHeight);
        }
        Ok(())
    }
}

/// What makes a mesh unusable for slicing (see [`Mesh::validate`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum MeshProblem {
    /// No facets at all.
    Empty,
    /// A vertex of this facet (0-based) is NaN or infinite.
    NonFinite {
        /// 0-based facet index.
        facet: usize,
    },
    /// All vertices lie in one horizontal plane.
    ZeroHeight,
}

impl fmt::Display for MeshProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MeshProblem::Empty => write!(f, "the mesh has no facets; export the model again"),
            MeshProblem::NonFinite { facet } => write!(
                f,
                "facet {} has a NaN or infinite coordinate; repair the mesh (e.g. in the slicer's 'Fix model')",
                facet + 1
            ),
            MeshProblem::ZeroHeight => write!(
                f,
                "the mesh has zero height (all vertices at one z); nothing to slice"
            ),
        }
    }
}

/// An error reading a mesh file, with the file and the place in it.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    /// The file could not be opened or read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file's content is not a valid mesh; `place` says where (line, byte, facet).
    #[error("{path}: {place}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// Where in the file, e.g. `line 12` or `byte 84`.
        place: String,
        /// What is wrong and what to do.
        message: String,
    },
    /// The mesh was read but cannot be sliced.
    #[error("{path}: {problem}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: MeshProblem,
    },
}

/// Formats the mesh file types this module reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MeshFormat {
    /// Binary STL (size 84 + 50·n).
    BinaryStl,
    /// ASCII STL (`solid … facet … vertex …`).
    AsciiStl,
    /// Wavefront OBJ.
    Obj,
}

/// Reads an STL or OBJ file (chosen by content, not by name), validates it and
/// drops it to the bed (lowest vertex at z = 0).
pub fn read_mesh(path: &Path) -> Result<Mesh, MeshError> {
    let bytes = std::fs::read(path).map_err(|source| MeshError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut mesh = parse_mesh(&bytes, path)?;
    mesh.validate().map_err(|problem| MeshError::Invalid {
        path: path.to_path_buf(),
        problem,
    })?;
    mesh.drop_to_bed();
    Ok(mesh)
}

/// Parses mesh bytes; `path` is only used in error messages and to recognise
/// `.obj` when the content is ambiguous.
pub fn parse_mesh(bytes: &[u8], path: &Path) -> Result<Mesh, MeshError> {
    let err = |place: String, message: String| MeshError::Parse {
        path: path.to_path_buf(),
        place,
        message,
    };
    match detect_format(bytes, path) {
        Some(MeshFormat::BinaryStl) => parse_binary_stl(bytes).map_err(|(p, m)| err(p, m)),
        Some(MeshFormat::AsciiStl) => parse_ascii_stl(bytes).map_err(|(p, m)| err(p, m)),
        Some(MeshFormat::Obj) => parse_obj(bytes).map_err(|(p, m)| err(p, m)),
        None if bytes.is_empty() => Err(err(
            "byte 0".into(),
            "the file is empty; export the model again".into(),
        )),
        None if bytes.len() >= 84 => {
            let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as u64;
            Err(err(
                "byte 80".into(),
                format!(
                    "binary STL header says {n} facets ({} bytes) but the file has {} bytes; the file is truncated or not an STL",
                    84 + 50 * n,
                    bytes.len()
                ),
            ))
        }
        None => Err(err(
            "byte 0".into(),
            format!(
                "{} bytes is neither a binary STL (at least 84 bytes), an ASCII STL nor an OBJ",
                bytes.len()
            ),
        )),
    }
}

/// Decides the format from content: the binary size rule wins over a `solid`
/// header, because many exporters write `solid` into binary headers.
pub fn detect_format(bytes: &[u8], path: &Path) -> Option<MeshFormat> {
    if bytes.len() >= 84 {
        let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as u64;
        if bytes.len() as u64 == 84 + 50 * n {
            return Some(MeshFormat::BinaryStl);
        }
    }
    let head = &bytes[..bytes.len().min(4096)];
    let text = String::from_utf8_lossy(head);
    let trimmed = text.trim_start();
    if trimmed
        .as_bytes()
        .get(..5)
        .is_some_and(|h| h.eq_ignore_ascii_case(b"solid"))
    {
        let lower = text.to_ascii_lowercase();
        if lower.contains("facet") || lower.contains("endsolid") || bytes.len() < 84 {
            return Some(MeshFormat::AsciiStl);
        }
    }
    let is_obj_name = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("obj"));
    let looks_obj = text
        .lines()
        .any(|l| l.starts_with("v ") || l.starts_with("f ") || l.starts_with("v\t"));
    if is_obj_name || (looks_obj && !bytes.is_empty()) {
        return Some(MeshFormat::Obj);
    }
    None
}

type ParseResult = Result<Mesh, (String, String)>;

fn parse_binary_stl(bytes: &[u8]) -> ParseResult {
    let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize;
    let mut triangles = Vec::with_capacity(n);
    for (i, rec) in bytes[84..].chunks_exact(STL_RECORD).enumerate() {
        triangles.push(stl_facet(rec).ok_or_else(|| non_finite_facet(i))?);
    }
    Ok(Mesh { triangles })
}

/// Bytes per binary STL facet record.
const STL_RECORD: usize = 50;

/// The three vertices of one 50-byte binary STL record, `None` when a
/// coordinate is NaN or infinite. Bytes 0..12 hold the stored normal, which
/// exporters often get wrong: normals are recomputed from the vertices in
/// `surface`.
#[inline(always)]
fn stl_facet(rec: &[u8]) -> Option<[DVec3; 3]> {
    let t = stl_vertices(rec);
    t.iter().all(|v| v.is_finite()).then_some(t)
}

/// The three vertices of a binary STL record (at least 48 bytes), finite or not.
#[inline(always)]
fn stl_vertices(rec: &[u8]) -> [DVec3; 3] {
    let rec: &[u8; 48] = rec[..48].try_into().expect("a record is 50 bytes");
    let mut c = [0f32; 9];
    for (k, slot) in c.iter_mut().enumerate() {
        let o = 12 + 4 * k;
        *slot = f32::from_le_bytes([rec[o], rec[o + 1], rec[o + 2], rec[o + 3]]);
    }
    let v = |k: usize| DVec3::new(c[3 * k] as f64, c[3 * k + 1] as f64, c[3 * k + 2] as f64);
    [v(0), v(1), v(2)]
}

fn non_finite_facet(i: usize) -> (String, String) {
    (
        format!("facet {} (byte {})", i + 1, 84 + STL_RECORD * i),
        "a vertex coordinate is NaN or infinite; repair the mesh".into(),
    )
}

/// Reads a mesh file straight into its [`Surface`], the same surface as
/// `Surface::new(&read_mesh(path)?)` with the same errors. A binary STL's
/// facets are never held as a mesh or as records in file order: each
/// record is read twice, a run at a time on two cores, once for its sort
/// key and once into its sorted place (`Surface::from_records`). ASCII STL
/// and OBJ go through [`read_mesh`].
///
/// The surface is the same because every coordinate of a binary STL is an
/// f32, so dropping the mesh to the bed (z − z_min in f64) is exact and the
/// normals and areas come out bit for bit as from the dropped mesh.
pub fn read_surface(path: &Path) -> Result<Surface, MeshError> {
    use std::io::Read;
    let io = |source| MeshError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut file = std::fs::File::open(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    let mut head = [0u8; 84];
    let n = if len >= 84 && file.read_exact(&mut head).is_ok() {
        u32::from_le_bytes([head[80], head[81], head[82], head[83]]) as u64
    } else {
        u64::MAX
    };
    if n == u64::MAX || len != 84 + STL_RECORD as u64 * n || n == 0 {
        return Ok(Surface::new(&read_mesh(path)?));
    }
    let at = |facet: usize| 84 + (STL_RECORD * facet) as u64;
    #[cfg(unix)]
    let read = |facets: std::ops::Range<usize>, buf: &mut [u8]| {
        std::os::unix::fs::FileExt::read_exact_at(&file, buf, at(facets.start))
    };
    #[cfg(not(unix))]
    let read = {
        let bytes = std::fs::read(path).map_err(io)?;
        move |facets: std::ops::Range<usize>, buf: &mut [u8]| -> std::io::Result<()> {
            let from = at(facets.start) as usize;
            buf.copy_from_slice(&bytes[from..from + buf.len()]);
            Ok(())
        }
    };
    let surface =
        Surface::from_records(n as usize, STL_RECORD, read, stl_vertices).map_err(|e| match e {
            RecordsError::Read(source) => io(source),
            RecordsError::NonFinite(i) => {
                let (place, message) = non_finite_facet(i);
                MeshError::Parse {
                    path: path.to_path_buf(),
                    place,
                    message,
                }
            }
        })?;
    if surface.height <= 1e-9 {
        return Err(MeshError::Invalid {
            path: path.to_path_buf(),
            problem: MeshProblem::ZeroHeight,
        });
    }
    Ok(surface)
}

/// The text of a mesh file, borrowed when it is valid UTF-8 (the usual
/// case: checking is much cheaper than `from_utf8_lossy`'s walk, which
/// was 17 % of reading an ASCII STL).
fn text_of(bytes: &[u8]) -> std::borrow::Cow<'_, str> {
    match std::str::from_utf8(bytes) {
        Ok(s) => s.into(),
        Err(_) => String::from_utf8_lossy(bytes),
    }
}

/// Text below this size is parsed in one piece (threads cost more).
const PIECE_MIN: usize = 4 << 20;

/// Where to cut `text` into one piece per core: byte offsets from 0 to
/// `text.len()`, each cut at the start of a line that `starts_piece`
/// accepts. Just `[0, len]` for small text or one core.
fn line_pieces(text: &str, starts_piece: impl Fn(&str) -> bool) -> Vec<usize> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut cuts = vec![0];
    if text.len() >= PIECE_MIN && cores > 1 {
        let bytes = text.as_bytes();
        for k in 1..cores {
            let mut at = (text.len() * k / cores).max(*cuts.last().unwrap());
            // The next line start at or after `at` that may start a piece.
            loop {
                let Some(nl) = memchr::memchr(b'\n', &bytes[at..]) else {
                    at = text.len();
                    break;
                };
                at += nl + 1;
                let end = memchr::memchr(b'\n', &bytes[at..]).map_or(text.len(), |e| at + e);
                if at >= text.len() || starts_piece(&text[at..end]) {
                    break;
                }
            }
            if at < text.len() && at > *cuts.last().unwrap() {
                cuts.push(at);
            }
        }
    }
    cuts.push(text.len());
    cuts
}

/// ASCII STL: on every core for a large file (pieces cut where a `facet`
/// line starts), else, and whenever a piece fails, one pass over the whole
/// text, which is the reference and gives the error its file-wide line.
fn parse_ascii_stl(bytes: &[u8]) -> ParseResult {
    let text = text_of(bytes);
    let cuts = line_pieces(&text, |line| {
        line.split_ascii_whitespace()
            .next()
            .is_some_and(|t| t.eq_ignore_ascii_case("facet"))
    });
    if cuts.len() > 2 {
        let pieces = crate::cores::in_order(cuts.len() - 1, |k| {
            ascii_stl_triangles(&text[cuts[k]..cuts[k + 1]])
        });
        if let Ok(meshes) = pieces.into_iter().collect::<Result<Vec<Mesh>, _>>() {
            let triangles = meshes.into_iter().flat_map(|m| m.triangles).collect();
            return Ok(Mesh { triangles });
        }
    }
    ascii_stl_triangles(&text)
}

/// One pass of ASCII STL text. A piece that starts at a `facet` line
/// starts in the state a pass over the whole file is in there (no vertices
/// pending), so pieces that each parse cleanly give its triangles.
fn ascii_stl_triangles(text: &str) -> ParseResult {
    // About 250 bytes of text per facet: room up front, not regrowth.
    let mut triangles = Vec::with_capacity(text.len() / 200);
    let mut pending: Vec<DVec3> = Vec::with_capacity(3);
    let mut facet_line = 0usize;
    for (ln, line) in text.lines().enumerate() {
        let lineno = ln + 1;
        let mut tok = line.split_ascii_whitespace();
        let Some(first) = tok.next() else { continue };
        if first.eq_ignore_ascii_case("facet") {
            if !pending.is_empty() {
                return Err((
                    format!("line {lineno}"),
                    format!(
                        "facet starting at line {facet_line} has {} vertices, expected 3",
                        pending.len()
                    ),
                ));
            }
            facet_line = lineno;
        } else if first.eq_ignore_ascii_case("vertex") {
            let mut c = [0.0f64; 3];
            for slot in &mut c {
                let Some(s) = tok.next() else {
                    return Err((
                        format!("line {lineno}"),
                        "a vertex needs three coordinates".into(),
                    ));
                };
                let v: f64 = s.parse().map_err(|_| {
                    (
                        format!("line {lineno}"),
                        format!("vertex coordinate {s:?} is not a number"),
                    )
                })?;
                if !v.is_finite() {
                    return Err((
                        format!("line {lineno}"),
                        format!("vertex coordinate {s} is not finite; repair the mesh"),
                    ));
                }
                *slot = v;
            }
            pending.push(DVec3::from_array(c));
            if pending.len() > 3 {
                return Err((
                    format!("line {lineno}"),
                    format!("facet starting at line {facet_line} has more than 3 vertices"),
                ));
            }
        } else if first.eq_ignore_ascii_case("endloop") || first.eq_ignore_ascii_case("endfacet") {
            if pending.len() == 3 {
                triangles.push([pending[0], pending[1], pending[2]]);
                pending.clear();
            } else if !pending.is_empty() {
                return Err((
                    format!("line {lineno}"),
                    format!(
                        "facet starting at line {facet_line} has {} vertices, expected 3",
                        pending.len()
                    ),
                ));
            }
        }
        // Other tokens (`solid NAME`, `normal …` with odd values, `outer loop`,
        // `endsolid vcg`) carry nothing slicing needs; they are skipped.
    }
    if !pending.is_empty() {
        return Err((
            format!("line {facet_line}"),
            "the last facet is incomplete: the file is truncated".into(),
        ));
    }
    Ok(Mesh { triangles })
}

/// Wavefront OBJ: on every core for a large file, else, and whenever a
/// piece fails, one pass over the whole text (the reference, and the error
/// with its file-wide line). Pieces keep their vertices and their faces'
/// indices as written; once every piece's vertex count is known the faces
/// are resolved against the vertices defined before them, as one pass does.
fn parse_obj(bytes: &[u8]) -> ParseResult {
    let text = text_of(bytes);
    let cuts = line_pieces(&text, |_| true);
    if cuts.len() > 2 {
        let pieces =
            crate::cores::in_order(cuts.len() - 1, |k| obj_piece(&text[cuts[k]..cuts[k + 1]]));
        if let Some(mesh) = join_obj_pieces(&pieces) {
            return Ok(mesh);
        }
    }
    obj_triangles(&text)
}

/// The vertices of an OBJ piece and its fan-triangulated faces as written:
/// the three indices and how many of the piece's vertices precede the face.
struct ObjPiece {
    verts: Vec<DVec3>,
    faces: Vec<([i64; 3], usize)>,
}

/// An OBJ piece, `None` where one pass would report an error (or might:
/// an index 0, a bad number, a face of fewer than three vertices).
fn obj_piece(text: &str) -> Option<ObjPiece> {
    let mut piece = ObjPiece {
        verts: Vec::with_capacity(text.len() / 60),
        faces: Vec::with_capacity(text.len() / 60),
    };
    let mut idx: Vec<i64> = Vec::new();
    for line in text.lines() {
        let mut tok = line.split_ascii_whitespace();
        match tok.next() {
            Some("v") => {
                let mut c = [0.0f64; 3];
                for slot in &mut c {
                    *slot = tok.next()?.parse().ok().filter(|v: &f64| v.is_finite())?;
                }
                piece.verts.push(DVec3::from_array(c));
            }
            Some("f") => {
                idx.clear();
                for t in tok {
                    let i: i64 = t.split('/').next().unwrap_or("").parse().ok()?;
                    if i == 0 {
                        return None;
                    }
                    idx.push(i);
                }
                if idx.len() < 3 {
                    return None;
                }
                for k in 1..idx.len() - 1 {
                    piece
                        .faces
                        .push(([idx[0], idx[k], idx[k + 1]], piece.verts.len()));
                }
            }
            _ => {}
        }
    }
    Some(piece)
}

/// The mesh of OBJ pieces in file order, `None` if a piece failed or an
/// index is out of range (one pass then reports it).
fn join_obj_pieces(pieces: &[Option<ObjPiece>]) -> Option<Mesh> {
    let mut bases = Vec::with_capacity(pieces.len());
    let mut total = 0;
    for p in pieces {
        bases.push(total);
        total += p.as_ref()?.verts.len();
    }
    let vertex = |g: usize| {
        let k = bases.partition_point(|&b| b <= g) - 1;
        pieces[k].as_ref().map(|p| p.verts[g - bases[k]])
    };
    let resolved = crate::cores::in_order(pieces.len(), |k| {
        let p = pieces[k].as_ref()?;
        let mut out = Vec::with_capacity(p.faces.len());
        for &(ix, before) in &p.faces {
            let so_far = (bases[k] + before) as i64;
            let mut t = [DVec3::ZERO; 3];
            for (v, i) in t.iter_mut().zip(ix) {
                let r = if i > 0 { i - 1 } else { so_far + i };
                if r < 0 || r >= so_far {
                    return None;
                }
                *v = vertex(r as usize)?;
            }
            out.push(t);
        }
        Some(out)
    });
    let mut triangles = Vec::with_capacity(resolved.iter().flatten().map(Vec::len).sum());
    for r in resolved {
        triangles.extend_from_slice(&r?);
    }
    Some(Mesh { triangles })
}

/// One pass of OBJ text.
fn obj_triangles(text: &str) -> ParseResult {
    let mut verts: Vec<DVec3> = Vec::new();
    let mut triangles = Vec::new();
    let mut idx: Vec<usize> = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let lineno = ln + 1;
        let mut tok = line.split_ascii_whitespace();
        match tok.next() {
            Some("v") => {
                let mut c = [0.0f64; 3];
                for slot in &mut c {
                    let s = tok.next().ok_or_else(|| {
                        (
                            format!("line {lineno}"),
                            "a vertex needs three coordinates".to_string(),
                        )
                    })?;
                    *slot = s.parse().map_err(|_| {
                        (
                            format!("line {lineno}"),
                            format!("vertex coordinate {s:?} is not a number"),
                        )
                    })?;
                    if !slot.is_finite() {
                        return Err((
                            format!("line {lineno}"),
                            format!("vertex coordinate {s} is not finite; repair the mesh"),
                        ));
                    }
                }
                verts.push(DVec3::from_array(c));
            }
            Some("f") => {
                idx.clear();
                for t in tok {
                    let s = t.split('/').next().unwrap_or("");
                    let i: i64 = s.parse().map_err(|_| {
                        (
                            format!("line {lineno}"),
                            format!("face index {t:?} is not an integer"),
                        )
                    })?;
                    // OBJ indices are 1-based; negative ones count back from the last vertex.
                    let resolved = if i > 0 { i - 1 } else { verts.len() as i64 + i };
                    if i == 0 || resolved < 0 || resolved >= verts.len() as i64 {
                        return Err((
                            format!("line {lineno}"),
                            format!(
                                "face index {i} is out of range ({} vertices so far)",
                                verts.len()
                            ),
                        ));
                    }
                    idx.push(resolved as usize);
                }
                if idx.len() < 3 {
                    return Err((
                        format!("line {lineno}"),
                        "a face needs at least three vertices".into(),
                    ));
                }
                // Fan triangulation: exact for the convex polygons OBJ exporters write.
                for k in 1..idx.len() - 1 {
                    triangles.push([verts[idx[0]], verts[idx[k]], verts[idx[k + 1]]]);
                }
            }
            _ => {}
        }
    }
    Ok(Mesh { triangles })
}

/// Writes a binary STL (used for generated fixtures and the bundled example).
pub fn write_binary_stl(mesh: &Mesh, header: &str) -> Vec<u8> {
    let mut out = Vec::with_capacity(84 + 50 * mesh.len());
    let mut h = [0u8; 80];
    let hb = header.as_bytes();
    h[..hb.len().min(80)].copy_from_slice(&hb[..hb.len().min(80)]);
    out.extend_from_slice(&h);
    out.extend_from_slice(&(mesh.len() as u32).to_le_bytes());
    for t in &mesh.triangles {
        let n = (t[1] - t[0]).cross(t[2] - t[0]).normalize_or_zero();
        for v in std::iter::once(&n).chain(t.iter()) {
            for c in v.to_array() {
                out.extend_from_slice(&(c as f32).to_le_bytes());
            }
        }
        out.extend_from_slice(&[0, 0]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetra() -> Mesh {
        let a = DVec3::new(0.0, 0.0, 0.0);
        let b = DVec3::new(1.0, 0.0, 0.0);
        let c = DVec3::new(0.0, 1.0, 0.0);
        let d = DVec3::new(0.0, 0.0, 1.0);
        Mesh {
            triangles: vec![[a, c, b], [a, b, d], [b, c, d], [c, a, d]],
        }
    }

    #[test]
    fn binary_with_solid_header_reads_as_binary() {
        let bytes = write_binary_stl(&tetra(), "solid exported by a CAD tool");
        let m = parse_mesh(&bytes, Path::new("x.stl")).unwrap();
        assert_eq!(m.len(), 4);
        assert_eq!(
            detect_format(&bytes, Path::new("x.stl")),
            Some(MeshFormat::BinaryStl)
        );
    }

    #[test]
    fn ascii_bare_solid_crlf() {
        let s = "solid\r\n facet normal 0 0 0\r\n  outer loop\r\n   vertex 0 0 0\r\n   vertex 1 0 0\r\n   vertex 0 1 1\r\n  endloop\r\n endfacet\r\nendsolid\r\n";
        let m = parse_mesh(s.as_bytes(), Path::new("a.stl")).unwrap();
        assert_eq!(m.len(), 1);
        assert_eq!(m.triangles[0][2], DVec3::new(0.0, 1.0, 1.0));
    }

    #[test]
    fn truncated_binary_is_an_error_naming_the_byte() {
        let mut bytes = write_binary_stl(&tetra(), "");
        bytes.truncate(bytes.len() - 7);
        let e = parse_mesh(&bytes, Path::new("t.stl"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("byte 80") && e.contains("4 facets"), "{e}");
    }

    #[test]
    fn obj_polygons_fan_and_negative_indices() {
        let s = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 2\nf 1 2 3 4\nf -1 -2 -3\n";
        let m = parse_mesh(s.as_bytes(), Path::new("q.obj")).unwrap();
        assert_eq!(m.len(), 3);
    }

    /// Text above [`PIECE_MIN`], as exporters write it: `crlf` line ends,
    /// OBJ faces that point back across the middle (negative indices too).
    fn big_texts(crlf: bool) -> (String, String) {
        let nl = if crlf { "\r\n" } else { "\n" };
        let (mut stl, mut obj) = (format!("solid big{nl}"), String::new());
        let mut i = 0;
        while stl.len() < PIECE_MIN + PIECE_MIN / 2 {
            let z = (i % 977) as f64 * 0.01;
            let v = [[0.0, 0.0, z], [1.0 + z, 0.0, z + 0.3], [0.0, 1.0, z + 0.7]];
            stl += &format!(" facet normal 0 0 0{nl}  outer loop{nl}");
            for [x, y, z] in v {
                stl += &format!("   vertex {x:e} {y} {z}{nl}");
                obj += &format!("v {x} {y} {z}{nl}");
            }
            stl += &format!("  endloop{nl} endfacet{nl}");
            // Every face uses one vertex from far back in the file.
            obj += &format!("f {} -2 -1 {}{nl}", 1 + i / 2, 3 * i + 1);
            i += 1;
        }
        stl += &format!("endsolid big{nl}");
        (stl, obj)
    }

    #[test]
    fn pieces_on_every_core_equal_one_pass() {
        for crlf in [false, true] {
            let (stl, obj) = big_texts(crlf);
            assert!(
                line_pieces(&stl, |_| true).len() > 2
                    || std::thread::available_parallelism().map_or(1, |n| n.get()) == 1
            );
            let one = ascii_stl_triangles(&stl).unwrap();
            let all = parse_mesh(stl.as_bytes(), Path::new("big.stl")).unwrap();
            assert_eq!(all.triangles, one.triangles);
            let one = obj_triangles(&obj).unwrap();
            let all = parse_mesh(obj.as_bytes(), Path::new("big.obj")).unwrap();
            assert!(one.len() > 2 * (stl.len() / 400));
            assert_eq!(all.triangles, one.triangles);
        }
    }

    /// An error in the second piece names its line in the whole file.
    #[test]
    fn errors_in_a_later_piece_name_the_file_line() {
        let (stl, obj) = big_texts(false);
        let lines = stl.lines().count();
        let cut = |text: &str, at: usize, with: &str| -> String {
            let mut l: Vec<&str> = text.lines().collect();
            l[at] = with;
            l.join("\n") + "\n"
        };
        // A bad coordinate, a facet with two vertices, a truncated end.
        let bad = [
            cut(&stl, lines - 40, "   vertex 1 nope 0"),
            cut(&stl, lines - 41, "  outer loop"),
            stl[..stl.len() - 40].to_string(),
        ];
        for text in bad {
            let got = parse_mesh(text.as_bytes(), Path::new("b.stl"))
                .unwrap_err()
                .to_string();
            let want = ascii_stl_triangles(&text).unwrap_err();
            assert!(got.contains(&format!("{}: {}", want.0, want.1)), "{got}");
            assert!(
                want.0.starts_with("line ") && want.0 != "line 1",
                "{want:?}"
            );
        }
        let olines = obj.lines().count();
        for text in [
            cut(&obj, olines - 3, "f 1 2 0"),
            cut(&obj, olines - 3, "f 1 2 99999999"),
            cut(&obj, olines - 5, "v 1 x 2"),
        ] {
            let got = parse_mesh(text.as_bytes(), Path::new("b.obj"))
                .unwrap_err()
                .to_string();
            let want = obj_triangles(&text).unwrap_err();
            assert!(got.contains(&format!("{}: {}", want.0, want.1)), "{got}");
        }
    }

    #[test]
    fn obj_index_out_of_range() {
        let s = "v 0 0 0\nv 1 0 0\nf 1 2 9\n";
        let e = parse_mesh(s.as_bytes(), Path::new("q.obj"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 3") && e.contains("out of range"), "{e}");
    }

    #[test]
    fn validate_rejects_flat_and_nan() {
        let mut m = tetra();
        for t in &mut m.triangles {
            for v in t.iter_mut() {
                v.z = 0.0;
            }
        }
        assert_eq!(m.validate(), Err(MeshProblem::ZeroHeight));
        m.triangles[1][0].x = f64::NAN;
        assert_eq!(m.validate(), Err(MeshProblem::NonFinite { facet: 1 }));
    }
}

#[cfg(test)]
mod surface_reader_tests {
    use super::*;

    fn temp(name: &str, bytes: &[u8]) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("varilayer-mesh-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    }

    #[test]
    fn read_surface_equals_the_surface_of_read_mesh() {
        // Above two chunks, so both reader threads run; lifted off the bed so
        // the drop to z = 0 is exercised.
        let mut sphere = crate::shapes::sphere(7.5, 300, 400);
        for t in &mut sphere.triangles {
            for v in t.iter_mut() {
                v.z += 3.25;
            }
        }
        assert!(sphere.len() > 100_000);
        for (name, mesh) in [
            ("big.stl", sphere),
            ("small.stl", crate::shapes::cone(30.0, 4.0, 16)),
        ] {
            let p = temp(name, &write_binary_stl(&mesh, "solid binary"));
            let want = Surface::new(&read_mesh(&p).unwrap());
            let got = read_surface(&p).unwrap();
            assert_eq!(got.facets, want.facets, "{name}");
            assert_eq!(
                (got.height, got.degenerate),
                (want.height, want.degenerate),
                "{name}"
            );
        }
    }

    #[test]
    fn read_surface_errors_match_read_mesh() {
        let sphere = crate::shapes::sphere(5.0, 90, 120);
        let mut bytes = write_binary_stl(&sphere, "");
        // NaN in a facet of the second reader's half, and a later one.
        for facet in [sphere.len() - 10, sphere.len() * 3 / 4] {
            let at = 84 + STL_RECORD * facet + 12 + 8;
            bytes[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        }
        let mut flat = crate::shapes::cuboid(2.0, 2.0, 1.0);
        for t in &mut flat.triangles {
            for v in t.iter_mut() {
                v.z = 1.0;
            }
        }
        let cases = [
            ("nan.stl", bytes),
            ("flat.stl", write_binary_stl(&flat, "")),
            ("empty.stl", write_binary_stl(&Mesh::default(), "")),
            (
                "ascii.stl",
                b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\n".to_vec(),
            ),
        ];
        for (name, b) in cases {
            let p = temp(name, &b);
            let want = read_mesh(&p).unwrap_err().to_string();
            assert_eq!(read_surface(&p).unwrap_err().to_string(), want, "{name}");
        }
    }
}
