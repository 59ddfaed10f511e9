//! MeatPack, the G-code encoding of binary G-code blocks (encoding 1: comments
//! dropped; encoding 2: comment lines kept), with libbgcode's conventions.
//!
//! Two characters share a byte as 4-bit codes for the 15 most common G-code
//! characters; a code of 0b1111 means "a full byte follows". libbgcode always
//! turns on the "no spaces" mode: spaces are removed from G lines and code
//! 0b1011 stands for `E` instead of a space. Its decoder puts a space back before
//! each parameter letter of a G line, so decoding gives the normalised text
//! libbgcode's `from_binary_to_ascii` prints, not the slicer's original bytes
//! (inline comments are gone, `G1 X1 ;c` comes back as `G1 X1`). Both
//! directions below follow libbgcode's behaviour byte for byte, because the
//! printer firmware and PrusaSlicer's viewer use that decoder.

const SIGNAL: u8 = 0xFF;
const ENABLE_PACKING: u8 = 251;
const DISABLE_PACKING: u8 = 250;
const RESET_ALL: u8 = 249;
const ENABLE_NO_SPACES: u8 = 247;
const DISABLE_NO_SPACES: u8 = 246;
/// The 4-bit code meaning "this character is sent as a full byte".
const FULL: u8 = 0b1111;

/// The 4-bit code of `c` in no-spaces mode, if it has one.
fn code(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'.' => Some(0b1010),
        b'E' => Some(0b1011),
        b'\n' => Some(0b1100),
        b'G' => Some(0b1101),
        b'X' => Some(0b1110),
        _ => None,
    }
}

/// The character of a 4-bit code (`FULL` is handled by the caller).
fn char_of(code: u8, no_spaces: bool) -> u8 {
    match code {
        0..=9 => b'0' + code,
        0b1010 => b'.',
        0b1011 => {
            if no_spaces {
                b'E'
            } else {
                b' '
            }
        }
        0b1100 => b'\n',
        0b1101 => b'G',
        _ => b'X',
    }
}

/// Trims spaces and tabs at both ends (libbgcode's `trim`; `\r` and `\n` stay).
fn trim(s: &[u8]) -> &[u8] {
    let ws = |c: &u8| *c == b' ' || *c == b'\t';
    let start = s.iter().position(|c| !ws(c)).unwrap_or(s.len());
    let end = s.iter().rposition(|c| !ws(c)).map_or(start, |e| e + 1);
    &s[start..end.max(start)]
}

/// Normalises a G line as libbgcode does before packing: upper-case `e`, `x`
/// and `g`, drop spaces, recompute a `*` checksum, end with a newline.
fn normalise_g_line(line: &[u8]) -> Vec<u8> {
    let is_g_line = line
        .iter()
        .position(|&c| c == b'G')
        .is_some_and(|g| line.get(g + 1).is_some_and(u8::is_ascii_digit));
    if !is_g_line {
        return line.to_vec();
    }
    let mut r: Vec<u8> = line
        .iter()
        .filter(|&&c| c != b' ')
        .map(|&c| match c {
            b'e' => b'E',
            b'x' => b'X',
            b'g' => b'G',
            c => c,
        })
        .collect();
    if r.contains(&b'*') {
        r.retain(|&c| c != b'*');
        let sum = r.iter().fold(0u8, |a, &c| a ^ c);
        r.push(b'*');
        r.extend(sum.to_string().bytes());
    }
    // libbgcode appends this newline even when the line already ends with one;
    // the decoder folds the doubled newline away again.
    r.push(b'\n');
    r
}

fn command(out: &mut Vec<u8>, cmd: u8) {
    out.extend([SIGNAL, SIGNAL, cmd]);
}

/// Encodes G-code text; `keep_comments` selects encoding 2 (comment lines kept)
/// over encoding 1 (comments dropped).
pub(crate) fn encode(text: &[u8], keep_comments: bool) -> Vec<u8> {
    let mut out = Vec::with_capacity(text.len() / 2);
    command(&mut out, ENABLE_PACKING);
    command(&mut out, ENABLE_NO_SPACES);
    let mut packing = true;
    for line in text.split_inclusive(|&c| c == b'\n') {
        if keep_comments && line[0] == b';' {
            if packing {
                command(&mut out, DISABLE_PACKING);
                packing = false;
            }
            out.extend_from_slice(line);
            continue;
        }
        if matches!(line[0], b';' | b'\n' | b'\r') || line.len() < 2 {
            continue;
        }
        let code_part = match line.iter().position(|&c| c == b';') {
            Some(i) => &line[..i],
            None => line,
        };
        let trimmed = trim(code_part);
        if trimmed.is_empty() {
            continue;
        }
        let mut m = normalise_g_line(trimmed);
        if m.last() != Some(&b'\n') {
            m.push(b'\n');
        }
        let mut packed = Vec::with_capacity(m.len());
        for pair in m.chunks(2) {
            let c1 = pair[0];
            // An odd-length line is padded with a newline, which the decoder drops.
            let c2 = pair.get(1).copied().unwrap_or(b'\n');
            match (code(c1), code(c2)) {
                (Some(a), Some(b)) => packed.push(b << 4 | a),
                (Some(a), None) => packed.extend([FULL << 4 | a, c2]),
                (None, Some(b)) => packed.extend([b << 4 | FULL, c1]),
                (None, None) => packed.extend([0xFF, c1, c2]),
            }
        }
        if !packing && !packed.is_empty() {
            command(&mut out, ENABLE_PACKING);
            packing = true;
        }
        out.extend_from_slice(&packed);
    }
    if !keep_comments {
        command(&mut out, RESET_ALL);
    }
    out
}

/// The parameter letters before which libbgcode's decoder re-inserts a space
/// on G lines.
fn is_g_parameter(c: u8) -> bool {
    matches!(
        c,
        b'X' | b'Y'
            | b'Z'
            | b'E'
            | b'F'
            | b'I'
            | b'J'
            | b'R'
            | b'G'
            | b'P'
            | b'W'
            | b'H'
            | b'C'
            | b'A'
    )
}

/// Decodes MeatPack data into the text libbgcode prints for it.
pub(crate) fn decode(src: &[u8]) -> Vec<u8> {
    let mut raw = Rawer::default();
    let mut out: Vec<u8> = Vec::with_capacity(src.len() * 2);
    let mut tidy = Tidy {
        last: None,
        add_space: false,
    };
    let mut signals = 0usize;
    let mut cmd_active = false;
    for &b in src {
        let mut chars = Chars::default();
        if b == SIGNAL {
            if signals > 0 {
                cmd_active = true;
                signals = 0;
            } else {
                signals += 1;
            }
        } else if cmd_active {
            raw.command(b);
            cmd_active = false;
        } else {
            if signals > 0 {
                raw.rx(SIGNAL, &mut chars);
                signals = 0;
            }
            raw.rx(b, &mut chars);
        }
        for &c in chars.as_slice() {
            tidy.push(c, &mut out);
        }
    }
    out
}

/// libbgcode's clean-up of decoded characters: spaces back before G-line
/// parameters, runs of newlines folded into one.
struct Tidy {
    /// The last character written (None at the start).
    last: Option<u8>,
    /// Whether this is a G line (its parameters get their spaces back).
    add_space: bool,
}

impl Tidy {
    #[inline]
    fn push(&mut self, c: u8, out: &mut Vec<u8>) {
        let at_line_start = self.last.is_none_or(|p| p == b'\n');
        let mut new_line = false;
        if c == b'G' && at_line_start {
            self.add_space = true;
            new_line = true;
        } else if c == b'\n' {
            self.add_space = false;
        }
        if !new_line && self.add_space && self.last != Some(b' ') && is_g_parameter(c) {
            out.push(b' ');
            self.last = Some(b' ');
        }
        if c != b'\n' || self.last != Some(b'\n') {
            out.push(c);
            self.last = Some(c);
        }
    }
}

/// Up to two characters produced by one input byte.
#[derive(Default)]
struct Chars {
    buf: [u8; 2],
    n: usize,
}

impl Chars {
    fn push(&mut self, c: u8) {
        self.buf[self.n] = c;
        self.n += 1;
    }

    fn as_slice(&self) -> &[u8] {
        &self.buf[..self.n]
    }
}

/// The byte-level MeatPack state machine (before the space/newline clean-up).
#[derive(Default)]
struct Rawer {
    packing: bool,
    no_spaces: bool,
    /// Full bytes still expected after a packed byte with a 0b1111 half.
    full_pending: usize,
    /// A packed character that must follow the next full byte.
    held: Option<u8>,
}

impl Rawer {
    fn command(&mut self, cmd: u8) {
        match cmd {
            ENABLE_PACKING => self.packing = true,
            DISABLE_PACKING | RESET_ALL => self.packing = false,
            ENABLE_NO_SPACES => self.no_spaces = true,
            DISABLE_NO_SPACES => self.no_spaces = false,
            _ => {}
        }
    }

    fn rx(&mut self, b: u8, out: &mut Chars) {
        if !self.packing {
            out.push(b);
            return;
        }
        if self.full_pending > 0 {
            out.push(b);
            if let Some(h) = self.held.take() {
                out.push(h);
            }
            self.full_pending -= 1;
            return;
        }
        let low = b & 0xF;
        let high = b >> 4;
        if low == FULL {
            self.full_pending += 1;
            if high == FULL {
                self.full_pending += 1;
            } else {
                self.held = Some(char_of(high, self.no_spaces));
            }
        } else {
            let first = char_of(low, self.no_spaces);
            out.push(first);
            if first != b'\n' {
                if high == FULL {
                    self.full_pending += 1;
                } else {
                    out.push(char_of(high, self.no_spaces));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn g_lines_lose_spaces_and_get_them_back() {
        let text = b"G1 X10.5 Y-3 E.25 F1200\nM104 S215\n;TYPE:Perimeter\nG28 W\n";
        let enc = encode(text, true);
        assert!(enc.len() < text.len());
        assert_eq!(decode(&enc), text.to_vec());
    }

    #[test]
    fn inline_comments_and_blank_lines_are_dropped() {
        let text = b"G1 Z.2 F720 ; lift\n\n   \nM107 ; fan off\n";
        assert_eq!(decode(&encode(text, true)), b"G1 Z.2 F720\nM107\n".to_vec());
    }

    #[test]
    fn encoding_1_drops_comment_lines() {
        let text = b";LAYER_CHANGE\nG1 X1\n;Z:0.2\nG1 Y2\n";
        assert_eq!(decode(&encode(text, false)), b"G1 X1\nG1 Y2\n".to_vec());
        assert_eq!(
            decode(&encode(text, true)),
            b";LAYER_CHANGE\nG1 X1\n;Z:0.2\nG1 Y2\n".to_vec()
        );
    }

    #[test]
    fn parameters_without_a_space_rule_stay_joined() {
        // libbgcode re-inserts spaces only before its list of G parameters.
        assert_eq!(decode(&encode(b"G4 S0\n", true)), b"G4S0\n".to_vec());
    }

    #[test]
    fn decoding_is_idempotent_under_reencoding() {
        let text = b"G1 X1 Y2 ;c\nG92 E0\nM73 P0 R3\n;comment\nG1 E-.8 F2100\n";
        let once = decode(&encode(text, true));
        assert_eq!(decode(&encode(&once, true)), once);
    }

    proptest::proptest! {
        #[test]
        fn normal_form_is_a_fixed_point(
            // Lines start with a word: a whitespace-only first line decodes to a
            // lone newline (libbgcode does the same), which re-encoding drops.
            lines in proptest::collection::vec("(G1|G0|M104|;|G92|T0)[ XYZEFSxe0-9.;-]{0,30}", 0..40),
            keep in proptest::bool::ANY,
        ) {
            let text: String = lines.iter().map(|l| format!("{l}\n")).collect();
            let once = decode(&encode(text.as_bytes(), keep));
            proptest::prop_assert_eq!(decode(&encode(&once, keep)), once);
        }
    }
}
