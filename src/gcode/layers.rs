//! Pass one: find the layers of any slicer's G-code and the few settings the
//! file carries. Each layer's top is the highest Z at which it extrudes while
//! moving in XY — taken from the moves, never from comments, which carry more
//! decimals than the moves (PrusaSlicer writes `;Z:2.8455`, then `G1 Z2.846`).

use super::lexer::{
    comment_text, inert_command, lex_with, line_end, split_ending, tag_value, Lexed, Word,
};
use super::machine::{EModeRule, Machine, Step};
use super::GcodeError;

/// How the layers were found, in order of preference.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LayerMarker {
    /// `;LAYER_CHANGE` (PrusaSlicer, SuperSlicer, Orca for non-Bambu printers).
    LayerChange,
    /// `; CHANGE_LAYER` (BambuStudio, Orca for Bambu printers).
    ChangeLayer,
    /// `;LAYER:n` (Cura, negative for raft layers; ideaMaker).
    CuraLayer,
    /// `; layer n, Z = z` (Simplify3D).
    Simplify3d,
    /// `G1 Z… ; move to next layer (n)` (Slic3r and old PrusaSlicer with comments).
    MoveToNextLayer,
    /// No markers: a layer starts at the Z move before extrusion at a new Z.
    ExtrusionZ,
}

const MARKERS: [LayerMarker; 6] = [
    LayerMarker::LayerChange,
    LayerMarker::ChangeLayer,
    LayerMarker::CuraLayer,
    LayerMarker::Simplify3d,
    LayerMarker::MoveToNextLayer,
    LayerMarker::ExtrusionZ,
];

impl LayerMarker {
    /// A short name for reports.
    pub fn name(self) -> &'static str {
        match self {
            LayerMarker::LayerChange => ";LAYER_CHANGE",
            LayerMarker::ChangeLayer => "; CHANGE_LAYER",
            LayerMarker::CuraLayer => ";LAYER:n",
            LayerMarker::Simplify3d => "; layer n, Z =",
            LayerMarker::MoveToNextLayer => "; move to next layer",
            LayerMarker::ExtrusionZ => "extrusion Z (no markers)",
        }
    }
}

/// One layer region: from its start line to the next region's start.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct Region {
    /// 0-based line index where the region starts.
    pub start: u64,
    /// Highest Z of an extruding move in the region.
    pub top: Option<f64>,
    /// The slicer's first `;HEIGHT:`/`; LAYER_HEIGHT:` in the region.
    pub stated: Option<f64>,
    /// The first `;Z:`/`; Z_HEIGHT:` comment.
    pub comment_z: Option<f64>,
}

/// Settings found in the file's own config block (`; key = value`).
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct FileConfig {
    pub z_step: Option<f64>,
    pub z_offset: Option<f64>,
}

/// What pass one found.
#[derive(Clone, Debug)]
pub(crate) struct Analysis {
    pub marker: LayerMarker,
    pub regions: Vec<Region>,
    pub config: FileConfig,
    pub generator: Option<String>,
    /// 0-based index of the last extruding line: Z after it is end G-code.
    pub last_extrusion: u64,
    pub lines: u64,
}

/// Which marker, if any, a lexed line is.
pub(crate) fn marker_of(b: &[u8], lexed: &Lexed) -> Option<LayerMarker> {
    let text = comment_text(b, lexed)?;
    if lexed.code.is_some() {
        return (lexed.code.is_some_and(|c| c.is_g(1) || c.is_g(0))
            && text.starts_with(b"move to next layer"))
        .then_some(LayerMarker::MoveToNextLayer);
    }
    if lexed.comment != Some(b.len() - b.trim_ascii_start().len()) {
        return None;
    }
    if text == b"LAYER_CHANGE" {
        Some(LayerMarker::LayerChange)
    } else if text == b"CHANGE_LAYER" {
        Some(LayerMarker::ChangeLayer)
    } else if let Some(rest) = text.strip_prefix(b"LAYER:") {
        let rest = rest.strip_prefix(b"-").unwrap_or(rest);
        (!rest.is_empty() && rest.iter().all(u8::is_ascii_digit)).then_some(LayerMarker::CuraLayer)
    } else if text.starts_with(b"layer ")
        && text.get(6).is_some_and(u8::is_ascii_digit)
        && text.windows(5).any(|w| w == b", Z =")
    {
        Some(LayerMarker::Simplify3d)
    } else {
        None
    }
}

/// The layer's height comment (`;HEIGHT:`, `; LAYER_HEIGHT:`).
/// The first byte of a comment line's text (after `;` and blanks): a cheap
/// filter before the tag comparisons, which run on every comment line.
fn head(b: &[u8], lexed: &Lexed) -> u8 {
    match (lexed.code, lexed.comment) {
        (None, Some(c)) => b[c + 1..]
            .iter()
            .copied()
            .find(|&x| x != b' ' && x != b'\t')
            .unwrap_or(0),
        _ => 0,
    }
}

pub(crate) fn height_tag(
    b: &[u8],
    lexed: &Lexed,
) -> Option<(f64, usize, usize, super::lexer::Spelling)> {
    match head(b, lexed) {
        b'H' => tag_value(b, lexed, b"HEIGHT"),
        b'L' => tag_value(b, lexed, b"LAYER_HEIGHT"),
        _ => None,
    }
}

/// The layer's Z comment (`;Z:`, `; Z_HEIGHT:`).
pub(crate) fn z_tag(
    b: &[u8],
    lexed: &Lexed,
) -> Option<(f64, usize, usize, super::lexer::Spelling)> {
    if head(b, lexed) != b'Z' {
        return None;
    }
    tag_value(b, lexed, b"Z").or_else(|| tag_value(b, lexed, b"Z_HEIGHT"))
}

/// `;WIPE_START` (Some(true)) / `;WIPE_END` (Some(false)).
pub(crate) fn wipe_tag(b: &[u8], lexed: &Lexed) -> Option<bool> {
    if head(b, lexed) != b'W' {
        return None;
    }
    match comment_text(b, lexed)? {
        b"WIPE_START" => Some(true),
        b"WIPE_END" => Some(false),
        _ => None,
    }
}

/// Pass one over the lines of a file.
pub(crate) struct Analyzer {
    machine: Machine,
    words: Vec<Word>,
    tracks: [Vec<Region>; 6],
    line: u64,
    last_z_move: u64,
    in_wipe: bool,
    config: FileConfig,
    generator: Option<String>,
    last_extrusion: Option<u64>,
    /// See [`Analyzer::fast_line`].
    settled: bool,
    /// The last `;HEIGHT:`-style comment: (0-based line, value).
    last_height: Option<(u64, f64)>,
}

/// The state both passes share at the start of a line, as pass one saw it:
/// what pass two needs to start a chunk in the middle of a file. (The E
/// position is not here: pass one does not accumulate it on its fast path.)
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Checkpoint {
    /// 0-based index of the line.
    pub line: u64,
    /// G91 in force.
    pub g91: bool,
    /// M83 in force.
    pub m83: bool,
    /// Inside `;WIPE_START`..`;WIPE_END`.
    pub in_wipe: bool,
    /// Logical X, Y, Z (E is a placeholder).
    pub pos: [f64; 4],
    /// The last stated-height comment before the line.
    pub last_height: Option<(u64, f64)>,
}

/// A piece of a chunk as [`scan`] classified it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Piece {
    /// A line pass one must read: its content's byte range in the chunk.
    Line(usize, usize),
    /// Whole lines that a settled analyser passes over without reading:
    /// plain `G1` moves, comments that carry no tag and commands no pass acts
    /// on ([`super::lexer::inert_command`]). `last_extrusion` is
    /// the index (within the run) of the last move that extrudes on the
    /// fast path.
    Run {
        start: usize,
        end: usize,
        lines: u64,
        last_extrusion: Option<u64>,
    },
}

/// What [`scan`] found in one chunk.
#[derive(Clone, Debug, Default)]
pub(crate) struct Scan {
    pub pieces: Vec<Piece>,
    /// Chunk-local index of a line longer than [`super::MAX_LINE`]; the
    /// pieces stop before it.
    pub too_long: Option<u64>,
}

/// Whether the E number at `b[e + 1..]` of a plain `G1` is positive, without
/// parsing it: not negative and some digit is non-zero. Under relative E
/// only the sign matters to pass one. (`b` may run on past the line: the
/// number ends at its line ending.)
fn positive_e(b: &[u8], e: usize) -> bool {
    let rest = &b[e + 1..];
    if rest.first() == Some(&b'-') {
        return false;
    }
    // One pass over the number (`[0-9.+-]*`): some digit is non-zero.
    for &c in rest {
        match c {
            b'1'..=b'9' => return true,
            b'0' | b'.' | b'+' | b'-' => {}
            _ => return false,
        }
    }
    false
}

/// A comment line (`;` first) that neither pass reads: no marker, no tag,
/// no wipe and no `key = value`. A fifth of PrusaSlicer's lines are
/// `;WIDTH:`, `;TYPE:` and the like; this decides them without the lexer.
/// (Pass one also reads the generator comment near the top.)
pub(crate) fn quiet_comment(b: &[u8]) -> bool {
    if b.first() != Some(&b';') {
        return false;
    }
    let text = b[1..].trim_ascii();
    let no_setting = || memchr::memchr(b'=', text).is_none();
    match text.first() {
        None => true,
        Some(b'H' | b'L' | b'Z' | b'C' | b'l') => false,
        Some(b'W') => text != b"WIPE_START" && text != b"WIPE_END" && no_setting(),
        Some(_) => no_setting(),
    }
}

/// A line without a command that pass one ignores in every state: blank,
/// free text, or a comment that is no marker, tag or `key = value`. Lines
/// near the top (where the generator comment is looked for) never qualify;
/// `index` is a lower bound of the line's index in the file.
fn inert(b: &[u8], index: u64, words: &mut Vec<Word>) -> bool {
    if index < 40 {
        return false;
    }
    if quiet_comment(b) || inert_command(b) {
        return true;
    }
    // Any other command (or a line number) is never inert: no need to lex
    // its words.
    if b.trim_ascii_start()
        .first()
        .is_some_and(|c| matches!(c.to_ascii_uppercase(), b'G' | b'M' | b'T' | b'N'))
    {
        return false;
    }
    let lexed = lex_with(b, words, false);
    if lexed.code.is_some() {
        return false;
    }
    let Some(text) = comment_text(b, &lexed) else {
        return true;
    };
    marker_of(b, &lexed).is_none()
        && height_tag(b, &lexed).is_none()
        && z_tag(b, &lexed).is_none()
        && wipe_tag(b, &lexed).is_none()
        && memchr::memchr(b'=', text).is_none()
}

/// The part of pass one that needs no state, for one chunk of whole lines
/// (run on several threads): it finds the lines that only a settled
/// analyser's fast path would see, so that the ordered merge
/// ([`Analyzer::feed`], [`Analyzer::skip`]) reads only the rest.
/// `pieces` is a buffer to reuse.
pub(crate) fn scan(chunk: &[u8], pieces: Vec<Piece>) -> Scan {
    let mut out = Scan {
        pieces,
        too_long: None,
    };
    let mut words = Vec::new();
    // (start byte, lines, last extruding index)
    let mut run: Option<(usize, u64, Option<u64>)> = None;
    let flush = |run: &mut Option<(usize, u64, Option<u64>)>, end: usize, out: &mut Scan| {
        if let Some((start, lines, last_extrusion)) = run.take() {
            out.pieces.push(Piece::Run {
                start,
                end,
                lines,
                last_extrusion,
            });
        }
    };
    let mut start = 0;
    let mut index = 0u64;
    while start < chunk.len() {
        // A plain `G1` (nine lines in ten) is classified and its end found in
        // one walk; anything else is found by its line end.
        let g1 = chunk[start..]
            .starts_with(b"G1 ")
            .then(|| super::regrade::walk_g1(chunk, start))
            .flatten();
        let end = match g1 {
            Some((end, ..)) => end,
            None => line_end(chunk, start),
        };
        if end - start > super::MAX_LINE {
            out.too_long = Some(index);
            break;
        }
        let (c, _) = split_ending(&chunk[start..end]);
        let skippable = match g1 {
            Some((_, e, xy)) => Some(xy && e.is_some_and(|e| positive_e(chunk, e))),
            None => inert(c, index, &mut words).then_some(false),
        };
        match skippable {
            Some(extrudes) => {
                let r = run.get_or_insert((start, 0, None));
                if extrudes {
                    r.2 = Some(r.1);
                }
                r.1 += 1;
            }
            None => {
                flush(&mut run, start, &mut out);
                out.pieces.push(Piece::Line(start, start + c.len()));
            }
        }
        index += 1;
        start = end;
    }
    flush(&mut run, start, &mut out);
    out
}

impl Analyzer {
    /// A fresh analyzer.
    pub fn new(rule: EModeRule, relative_e: bool) -> Self {
        Analyzer {
            machine: Machine::new(rule, relative_e),
            words: Vec::new(),
            tracks: Default::default(),
            line: 0,
            last_z_move: 0,
            in_wipe: false,
            config: FileConfig::default(),
            generator: None,
            last_extrusion: None,
            settled: false,
            last_height: None,
        }
    }

    /// Lines fed so far.
    pub fn lines(&self) -> u64 {
        self.line
    }

    /// The state at the start of the next line.
    pub fn checkpoint(&self) -> Checkpoint {
        let (g91, m83) = self.machine.modes();
        Checkpoint {
            line: self.line,
            g91,
            m83,
            in_wipe: self.in_wipe,
            pos: self.machine.pos,
            last_height: self.last_height,
        }
    }

    /// Passes over a [`Piece::Run`] (`run` is its bytes) exactly as feeding
    /// its lines would: they are read only until the analyser settles, after
    /// which they can change nothing but the last extruding line.
    pub fn skip(
        &mut self,
        run: &[u8],
        lines: u64,
        last_extrusion: Option<u64>,
    ) -> Result<(), GcodeError> {
        let first = self.line;
        let mut start = 0;
        while !self.settled && self.line - first < lines {
            let end = line_end(run, start);
            self.feed(split_ending(&run[start..end]).0)?;
            start = end;
        }
        if let Some(i) = last_extrusion {
            if first + i >= self.line && !self.in_wipe {
                self.last_extrusion = Some(first + i);
            }
        }
        self.line = first + lines;
        Ok(())
    }

    /// [`Analyzer::feed`] as if the analyser had not settled: the line goes
    /// through the lexer unless it is a quiet comment (what the fast paths
    /// are checked against).
    #[cfg(test)]
    pub fn feed_through_the_lexer(&mut self, b: &[u8]) -> Result<(), GcodeError> {
        self.settled = false;
        self.feed(b)
    }

    /// Feeds one line (without its ending).
    pub fn feed(&mut self, b: &[u8]) -> Result<(), GcodeError> {
        if (self.settled && self.fast_line(b)) || (self.line >= 40 && quiet_comment(b)) {
            self.line += 1;
            return Ok(());
        }
        let was_settled = self.settled;
        self.settled = false;
        let lexed = lex_with(b, &mut self.words, self.machine.relative_xyz());
        let line = self.line;
        self.line += 1;
        let marker = marker_of(b, &lexed);
        if let Some(m) = marker {
            self.tracks[m as usize].push(Region {
                start: line,
                ..Region::default()
            });
        }
        if lexed.code.is_none() {
            if lexed.comment.is_some() {
                self.comment(b, &lexed, line);
                // A comment that starts no layer (`;TYPE:`, `;HEIGHT:`, a wipe)
                // changes nothing the fast path depends on: it reads the wipe
                // state itself, and the region has extruded at this Z whether
                // or not a wipe follows.
                self.settled = was_settled && marker.is_none();
            } else {
                self.settled = was_settled;
            }
            return Ok(());
        }
        let z_before = self.machine.z();
        let modes_before = self.machine.modes();
        let step: Step = self.machine.step(&lexed, &self.words);
        if step.inches {
            return Err(GcodeError::Inches { line: line + 1 });
        }
        if step.is_move && self.machine.z() != z_before {
            self.last_z_move = line;
        }
        if step.extrudes && !self.in_wipe {
            let z = self.machine.z();
            self.last_extrusion = Some(line);
            let fallback = &mut self.tracks[LayerMarker::ExtrusionZ as usize];
            if fallback
                .last()
                .and_then(|r| r.top)
                .is_none_or(|t| (t - z).abs() > 1e-9)
            {
                let start = fallback
                    .last()
                    .map_or(self.last_z_move, |r| self.last_z_move.max(r.start + 1));
                fallback.push(Region {
                    start,
                    ..Region::default()
                });
            }
            let last_z_move = self.last_z_move;
            for t in self.tracks.iter_mut() {
                // The first layer may extrude at a Z set before its marker (in
                // what would otherwise be start G-code): that Z move is the
                // layer's own, so the region starts there and the move is
                // mapped with it (else its E would be rescaled for a Z that
                // never moves, and every regrade would rescale it again).
                // Empty regions before it move back too, keeping the order.
                if t.iter().all(|r| r.top.is_none()) {
                    for r in t.iter_mut().filter(|r| r.start > last_z_move) {
                        r.start = last_z_move;
                    }
                }
                if let Some(r) = t.last_mut() {
                    r.top = Some(r.top.map_or(z, |t: f64| t.max(z)));
                }
            }
            self.settled = step.e_relative && !self.machine.relative_xyz();
        } else {
            // A command that moves no Z, changes no mode and starts no layer
            // (`M204`, `M106`, a travel with a comment, `G92 E0` under
            // relative E) leaves the fast path's premise as it was.
            self.settled = was_settled
                && marker.is_none()
                && self.machine.z() == z_before
                && self.machine.modes() == modes_before;
        }
        Ok(())
    }

    /// The fast path for the bulk of a layer: once the current region has
    /// extruded at the current Z with relative E, a plain `G1` line without
    /// Z, comment or lower-case letters can change nothing pass one records
    /// except the last extruding line, so it is not lexed. (Half of pass
    /// one's time on a 50 MB file.)
    fn fast_line(&mut self, b: &[u8]) -> bool {
        let Some((e, xy)) = super::regrade::plain_g1(b) else {
            return false;
        };
        // (The E position is not accumulated; pass one uses it only under
        // absolute E, after an M82 that is followed by G92 E in slicer output.)
        if let Some(i) = e {
            if xy && !self.in_wipe && positive_e(b, i) {
                self.last_extrusion = Some(self.line);
            }
        }
        true
    }

    fn comment(&mut self, b: &[u8], lexed: &Lexed, line: u64) {
        if let Some((h, ..)) = height_tag(b, lexed) {
            self.last_height = Some((line, h));
            for r in self.tracks.iter_mut().filter_map(|t| t.last_mut()) {
                r.stated.get_or_insert(h);
            }
        } else if let Some((z, ..)) = z_tag(b, lexed) {
            for r in self.tracks.iter_mut().filter_map(|t| t.last_mut()) {
                r.comment_z.get_or_insert(z);
            }
        } else if let Some(w) = wipe_tag(b, lexed) {
            self.in_wipe = w;
        } else if let Some(text) = comment_text(b, lexed) {
            if line < 40 && self.generator.is_none() {
                let t = String::from_utf8_lossy(text);
                if [
                    "generated by",
                    "Generated with",
                    "BambuStudio",
                    "OrcaSlicer",
                    "FLAVOR:",
                ]
                .iter()
                .any(|k| t.contains(k))
                {
                    self.generator = Some(t.chars().take(80).collect());
                }
            }
            if let Some(eq) = memchr::memchr(b'=', text)
                .is_some()
                .then(|| text.windows(3).position(|w| w == b" = "))
                .flatten()
            {
                let key = text[..eq].trim_ascii();
                let value = std::str::from_utf8(text[eq + 3..].trim_ascii())
                    .ok()
                    .and_then(|v| v.parse::<f64>().ok());
                match key {
                    b"z_step" => self.config.z_step = value.or(self.config.z_step),
                    b"z_offset" => self.config.z_offset = value.or(self.config.z_offset),
                    _ => {}
                }
            }
        }
    }

    /// Chooses the marker kind and returns the layers.
    pub fn finish(self) -> Result<Analysis, GcodeError> {
        let lines = self.line;
        let Some(last_extrusion) = self.last_extrusion else {
            return Err(GcodeError::NoLayers { lines });
        };
        let (marker, regions) = MARKERS
            .into_iter()
            .zip(self.tracks)
            .find(|(_, rs)| rs.iter().any(|r| r.top.is_some()))
            .ok_or(GcodeError::NoLayers { lines })?;
        Ok(Analysis {
            marker,
            regions,
            config: self.config,
            generator: self.generator,
            last_extrusion,
            lines,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn analyse(s: &str) -> Analysis {
        let mut a = Analyzer::new(EModeRule::Marlin, false);
        for l in s.lines() {
            a.feed(l.as_bytes()).unwrap();
        }
        a.finish().unwrap()
    }

    #[test]
    fn prusa_markers_and_tops_from_moves() {
        let g = "M83\n;LAYER_CHANGE\n;Z:0.2\n;HEIGHT:0.2\nG1 Z.2\nG1 X1 E1\n;LAYER_CHANGE\n;Z:2.8455\n;HEIGHT:0.0905\nG1 Z2.846\nG1 Z3.2 ; lift\nG1 X5\nG1 Z2.846\nG1 X2 E1\n";
        let a = analyse(g);
        assert_eq!(a.marker, LayerMarker::LayerChange);
        assert_eq!(a.regions.len(), 2);
        assert_eq!(a.regions[1].top, Some(2.846));
        assert_eq!(a.regions[1].stated, Some(0.0905));
        assert_eq!(a.regions[1].comment_z, Some(2.8455));
    }

    #[test]
    fn cura_layer_z_is_set_before_the_marker() {
        let g = "M82\n;LAYER:-1\nG0 X1 Y1 Z0.3\nG1 X2 E1\nG0 X3 Z0.5\n;LAYER:0\nG1 X4 E2\n";
        let a = analyse(g);
        assert_eq!(a.marker, LayerMarker::CuraLayer);
        let tops: Vec<_> = a.regions.iter().map(|r| r.top).collect();
        assert_eq!(tops, [Some(0.3), Some(0.5)]);
    }

    #[test]
    fn fallback_starts_layers_at_the_z_move() {
        let g = "M83\nG1 Z0.3\nG1 X1 E1\nG1 Z0.7\nG1 X2\nG1 Z0.6\nG1 X3 E1\n";
        let a = analyse(g);
        assert_eq!(a.marker, LayerMarker::ExtrusionZ);
        let starts: Vec<_> = a.regions.iter().map(|r| (r.start, r.top)).collect();
        assert_eq!(starts, [(1, Some(0.3)), (5, Some(0.6))]);
    }

    #[test]
    fn no_extrusion_is_no_layers() {
        let mut a = Analyzer::new(EModeRule::Marlin, false);
        a.feed(b"G1 Z1").unwrap();
        assert!(matches!(a.finish(), Err(GcodeError::NoLayers { .. })));
    }

    #[test]
    fn config_block_z_step() {
        let a = analyse("G1 Z.2\nG1 X1 E1\n; z_step = 0.005\n; z_offset = -0.1\n");
        assert_eq!(a.config.z_step, Some(0.005));
        assert_eq!(a.config.z_offset, Some(-0.1));
    }

    #[test]
    fn slic3r_move_comment_and_simplify3d() {
        let a = analyse("G1 Z0.200 F7800.000 ; move to next layer (0)\nG1 X1 E1\n");
        assert_eq!(a.marker, LayerMarker::MoveToNextLayer);
        let a = analyse("; layer 1, Z = 0.2\nG1 Z0.2\nG1 X1 E1\n");
        assert_eq!(a.marker, LayerMarker::Simplify3d);
    }
}
