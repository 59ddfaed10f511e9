//! A lossless G-code line lexer: it finds the command, the words and the
//! comment of one line and remembers each number's byte span and spelling, so
//! the rewriter can replace exactly the digits it changes and copy every
//! other byte as it was.

/// How a number was spelled, so a rewritten number looks like its neighbours
/// (`.2` stays without a leading zero, `0.200` keeps its fixed decimals).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Spelling {
    /// Digits after the point.
    pub decimals: u8,
    /// `0.2` rather than `.2` (only meaningful for |x| < 1).
    pub leading_zero: bool,
    /// The last decimal digit is `0` (`0.200`): the writer used fixed decimals.
    pub fixed: bool,
}

/// One `<letter><number>` word with the span of its number.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Word {
    /// Upper-cased letter.
    pub letter: u8,
    /// The value.
    pub value: f64,
    /// Byte span of the number within the line.
    pub start: usize,
    /// End (exclusive) of the number.
    pub end: usize,
    /// How the number was spelled.
    pub spelling: Spelling,
}

/// The command of a line: `G1` is `Code { letter: b'G', number: 1, sub: false }`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Code {
    /// Upper-cased command letter (G, M or T).
    pub letter: u8,
    /// Command number.
    pub number: u32,
    /// A dotted subcode (`M622.1`): never one of ours.
    pub sub: bool,
}

/// What the lexer found on one line (the words go to a reused buffer).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Lexed {
    /// Bit `letter - 'A'` is set for every word letter present.
    pub letters: u32,
    /// The command, if the line has one.
    pub code: Option<Code>,
    /// Byte offset of the `;` that starts the trailing comment.
    pub comment: Option<usize>,
    /// Byte offset of the `*` of a checksum.
    pub star: Option<usize>,
    /// The line starts with an `N` line number.
    pub numbered: bool,
}

impl Code {
    /// Whether this is `G<n>`.
    pub fn is_g(&self, n: u32) -> bool {
        self.letter == b'G' && self.number == n && !self.sub
    }
    /// Whether this is `M<n>`.
    pub fn is_m(&self, n: u32) -> bool {
        self.letter == b'M' && self.number == n && !self.sub
    }
    /// A motion command whose words we read (G0-G3) or G92.
    fn wants_words(&self) -> bool {
        self.letter == b'G' && !self.sub && matches!(self.number, 0..=3 | 10 | 92)
    }
}

/// Powers of ten up to 10^18: a table lookup instead of `powi` (a libcall
/// that took 8 % of a regrade's time).
pub const POW10: [f64; 19] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18,
];

fn skip_blank(b: &[u8], mut i: usize) -> usize {
    while i < b.len() && (b[i] == b' ' || b[i] == b'\t') {
        i += 1;
    }
    i
}

/// Parses `[+-]?(digits[.digits]|.digits)` at `i`; returns the value, the end
/// and the spelling. The mantissa is accumulated as an integer and divided
/// once by a power of ten, which is correctly rounded for the ≤ 15 significant
/// digits G-code carries and several times faster than `str::parse`.
// Inlined into the rewriter's loop over plain lines, which parses every
// E number of a print.
#[inline(always)]
pub fn parse_number(b: &[u8], i: usize) -> Option<(f64, usize, Spelling)> {
    // Fast path for ≤ 18 digits (every number a slicer writes): one integer
    // mantissa, one division.
    let (neg, mut j) = sign(b, i);
    let int_start = j;
    let mut mant: u64 = 0;
    while let Some(d) = b.get(j).map(|c| c.wrapping_sub(b'0')).filter(|d| *d <= 9) {
        mant = mant.wrapping_mul(10).wrapping_add(u64::from(d));
        j += 1;
    }
    let int_digits = j - int_start;
    let mut decimals = 0;
    let mut last = b'0';
    if b.get(j) == Some(&b'.') {
        j += 1;
        let frac_start = j;
        while let Some(&c) = b.get(j).filter(|c| c.is_ascii_digit()) {
            mant = mant.wrapping_mul(10).wrapping_add(u64::from(c - b'0'));
            last = c;
            j += 1;
        }
        decimals = j - frac_start;
    }
    if int_digits + decimals == 0 {
        return None;
    }
    if int_digits + decimals > 18 {
        return parse_number_long(b, i);
    }
    let v = mant as f64 / POW10[decimals];
    let spelling = Spelling {
        decimals: decimals as u8,
        leading_zero: int_digits > 0,
        fixed: decimals > 0 && last == b'0',
    };
    Some((if neg { -v } else { v }, j, spelling))
}

/// An optional sign at `i`: whether it is `-`, and where the digits start.
#[inline]
fn sign(b: &[u8], i: usize) -> (bool, usize) {
    match b.get(i) {
        Some(b'-') => (true, i + 1),
        Some(b'+') => (false, i + 1),
        _ => (false, i),
    }
}

/// [`parse_number`] for more than 18 digits: the first 18 are kept.
fn parse_number_long(b: &[u8], i: usize) -> Option<(f64, usize, Spelling)> {
    let (neg, mut j) = sign(b, i);
    let int_start = j;
    let mut mant: u64 = 0;
    let mut digits = 0u32;
    while j < b.len() && b[j].is_ascii_digit() {
        if digits < 18 {
            mant = mant * 10 + u64::from(b[j] - b'0');
        }
        digits += 1;
        j += 1;
    }
    let int_digits = j - int_start;
    let mut decimals = 0u8;
    let mut last = b'0';
    if j < b.len() && b[j] == b'.' {
        j += 1;
        while j < b.len() && b[j].is_ascii_digit() {
            if digits < 18 {
                mant = mant * 10 + u64::from(b[j] - b'0');
                decimals = decimals.saturating_add(1);
            }
            digits += 1;
            last = b[j];
            j += 1;
        }
    }
    if digits == 0 {
        return None;
    }
    let mut v = mant as f64;
    if int_digits > 18 {
        v *= POW10[(int_digits - 18).min(18)];
    }
    if decimals > 0 {
        v /= POW10[usize::from(decimals.min(18))];
    }
    let spelling = Spelling {
        decimals,
        leading_zero: int_digits > 0,
        fixed: decimals > 0 && last == b'0',
    };
    Some((if neg { -v } else { v }, j, spelling))
}

/// Lexes one line (without its line ending). Words are read only for G0-G3,
/// G10 and G92; every other command (M486 names, Klipper `NAME=VALUE`
/// commands) is left opaque, so free text is never mistaken for words.
/// Only Z and E numbers are parsed (X and Y too when `xy`, for relative
/// positioning); other words are only noted in [`Lexed::letters`], which
/// keeps the lexer near memory speed.
#[cfg(test)]
pub fn lex(b: &[u8], words: &mut Vec<Word>) -> Lexed {
    lex_with(b, words, false)
}

/// [`lex`], also parsing X and Y when `xy`.
pub fn lex_with(b: &[u8], words: &mut Vec<Word>, xy: bool) -> Lexed {
    words.clear();
    let mut out = Lexed::default();
    let mut i = skip_blank(b, 0);
    if i < b.len() && (b[i] == b'N' || b[i] == b'n') && b.get(i + 1).is_some_and(u8::is_ascii_digit)
    {
        out.numbered = true;
        i += 1;
        while i < b.len() && b[i].is_ascii_digit() {
            i += 1;
        }
        i = skip_blank(b, i);
    }
    if i >= b.len() {
        return out;
    }
    let c = b[i].to_ascii_uppercase();
    if matches!(c, b'G' | b'M' | b'T') && b.get(i + 1).is_some_and(u8::is_ascii_digit) {
        let mut j = i + 1;
        let mut n: u32 = 0;
        while j < b.len() && b[j].is_ascii_digit() {
            n = n.saturating_mul(10).saturating_add(u32::from(b[j] - b'0'));
            j += 1;
        }
        let mut sub = false;
        if j < b.len() && b[j] == b'.' {
            sub = true;
            j += 1;
            while j < b.len() && b[j].is_ascii_digit() {
                j += 1;
            }
        }
        // `G1X5` is legal; `G10abc` is not a command we touch.
        let code = Code {
            letter: c,
            number: n,
            sub,
        };
        out.code = Some(code);
        if code.wants_words() {
            words_from(b, j, words, &mut out, xy || code.number == 92);
        } else {
            out.comment = find_comment(b, j);
            out.star = find_star(b, j, out.comment);
        }
    } else if b[i] == b';' {
        out.comment = Some(i);
    } else {
        out.comment = find_comment(b, i);
    }
    out
}

fn find_comment(b: &[u8], from: usize) -> Option<usize> {
    memchr::memchr(b';', &b[from..]).map(|p| p + from)
}

fn find_star(b: &[u8], from: usize, comment: Option<usize>) -> Option<usize> {
    let end = comment.unwrap_or(b.len());
    b[from..end]
        .iter()
        .rposition(|&c| c == b'*')
        .map(|p| p + from)
}

fn words_from(b: &[u8], mut i: usize, words: &mut Vec<Word>, out: &mut Lexed, xy: bool) {
    while i < b.len() {
        let c = b[i];
        match c {
            b' ' | b'\t' => i += 1,
            b';' => {
                out.comment = Some(i);
                return;
            }
            b'(' => {
                i = b[i..]
                    .iter()
                    .position(|&c| c == b')')
                    .map_or(b.len(), |p| i + p + 1);
            }
            b'*' => {
                out.star = Some(i);
                out.comment = find_comment(b, i);
                return;
            }
            _ if c.is_ascii_alphabetic() => {
                let letter = c.to_ascii_uppercase();
                out.letters |= 1 << (letter - b'A');
                let k = skip_blank(b, i + 1);
                if matches!(letter, b'Z' | b'E') || (xy && matches!(letter, b'X' | b'Y')) {
                    if let Some((value, end, spelling)) = parse_number(b, k) {
                        words.push(Word {
                            letter,
                            value,
                            start: k,
                            end,
                            spelling,
                        });
                        i = end;
                    } else {
                        i += 1;
                    }
                } else {
                    i = k;
                    while i < b.len() && matches!(b[i], b'0'..=b'9' | b'.' | b'-' | b'+') {
                        i += 1;
                    }
                }
            }
            _ => i += 1,
        }
    }
}

/// The comment text after `;`, trimmed of blanks at both ends.
pub fn comment_text<'a>(b: &'a [u8], lexed: &Lexed) -> Option<&'a [u8]> {
    lexed.comment.map(|c| b[c + 1..].trim_ascii())
}

/// The value of a tag comment like `;Z:0.2` or `; LAYER_HEIGHT: 0.2` (`tag`
/// without the `;` and without the `:`), with its span in the line.
pub fn tag_value(b: &[u8], lexed: &Lexed, tag: &[u8]) -> Option<(f64, usize, usize, Spelling)> {
    let c = lexed.comment?;
    let mut i = skip_blank(b, c + 1);
    if !b[i..].starts_with(tag) {
        return None;
    }
    i += tag.len();
    if b.get(i) != Some(&b':') {
        return None;
    }
    let k = skip_blank(b, i + 1);
    let (v, end, sp) = parse_number(b, k)?;
    (b[end..].trim_ascii().is_empty()).then_some((v, k, end, sp))
}

/// A command line that neither pass acts on in any state: `M<n>` other than
/// M82/M83, or `T<n>`, without a subcode (`M204 P800`, `M106 S255`,
/// `M73 P5`). The lexer would see a command whose words it never reads, and
/// the machine would change nothing. Only the upper-case, unnumbered
/// spelling is taken; anything else goes through the lexer as before.
#[inline]
pub fn inert_command(b: &[u8]) -> bool {
    let (Some(&letter), Some(d)) = (b.first(), b.get(1)) else {
        return false;
    };
    if !matches!(letter, b'M' | b'T') || !d.is_ascii_digit() {
        return false;
    }
    let digits = b[1..].iter().take_while(|c| c.is_ascii_digit()).count();
    if b.get(1 + digits) == Some(&b'.') {
        return false;
    }
    letter == b'T' || !matches!(&b[1..1 + digits], b"82" | b"83")
}

/// Where the line that starts at `b[from..]` ends: the byte after its `\n`,
/// or the end of `b`. (`memchr`: a loop over eight bytes at a time in a
/// register took 4 % more CPU time on a regrade.)
#[inline]
pub fn line_end(b: &[u8], from: usize) -> usize {
    memchr::memchr(b'\n', &b[from..]).map_or(b.len(), |p| from + p + 1)
}

/// Splits the line ending off: `(content, ending)` with `\r\n`, `\n` or none.
pub fn split_ending(line: &[u8]) -> (&[u8], &[u8]) {
    let n = line.len();
    if line.ends_with(b"\r\n") {
        line.split_at(n - 2)
    } else if line.ends_with(b"\n") || line.ends_with(b"\r") {
        line.split_at(n - 1)
    } else {
        (line, &[])
    }
}

/// The host checksum of a numbered line: XOR of every byte before `*`.
pub fn checksum(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0, |a, &b| a ^ b)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn words(s: &str) -> (Lexed, Vec<Word>) {
        let mut w = Vec::new();
        let l = lex(s.as_bytes(), &mut w);
        (l, w)
    }

    #[test]
    fn numbers_and_spelling() {
        let (v, end, sp) = parse_number(b"-.8 ", 0).unwrap();
        assert_eq!((v, end), (-0.8, 3));
        assert_eq!(
            sp,
            Spelling {
                decimals: 1,
                leading_zero: false,
                fixed: false
            }
        );
        let (v, _, sp) = parse_number(b"0.200", 0).unwrap();
        assert_eq!(v, 0.2);
        assert!(sp.fixed && sp.leading_zero && sp.decimals == 3);
        assert_eq!(parse_number(b"+1", 0).unwrap().0, 1.0);
        assert!(parse_number(b"-.", 0).is_none());
        assert_eq!(parse_number(b"2.846", 0).unwrap().0, 2.846);
        let long = parse_number(b"1234567890.1234567890123", 0).unwrap();
        assert!((long.0 - 1234567890.1234567).abs() < 1e-6 && long.1 == 24);
    }

    #[test]
    fn move_words_spans_and_comment() {
        let s = "G1 X1.5 y-2 Z.2 E.01509 F1800 ; lift";
        let (l, w) = words(s);
        assert_eq!(
            l.code,
            Some(Code {
                letter: b'G',
                number: 1,
                sub: false
            })
        );
        let letters: Vec<u8> = w.iter().map(|w| w.letter).collect();
        assert_eq!(letters, b"ZE", "only Z and E are parsed");
        for c in b"XYZEF" {
            assert!(l.letters & (1 << (c - b'A')) != 0);
        }
        let z = w[0];
        assert_eq!(&s[z.start..z.end], ".2");
        assert_eq!(comment_text(s.as_bytes(), &l), Some(&b"lift"[..]));
    }

    #[test]
    fn opaque_commands_are_not_words() {
        let (l, w) = words("EXCLUDE_OBJECT_START NAME='cube E1'");
        assert!(l.code.is_none() && w.is_empty());
        let (l, w) = words("M486 AZ.2 ; name");
        assert!(l.code.unwrap().is_m(486) && w.is_empty());
        let (l, _) = words("M622.1 S1");
        assert!(l.code.unwrap().sub);
    }

    #[test]
    fn numbered_line_with_checksum() {
        let s = "N12 G1 Z0.3*85";
        let (l, w) = words(s);
        assert!(l.numbered);
        assert_eq!(l.star, Some(s.find('*').unwrap()));
        assert_eq!(w.len(), 1);
    }

    #[test]
    fn inline_paren_comment_is_skipped() {
        let (_, w) = words("G1 (Z9 here) Z1");
        assert_eq!(w.len(), 1);
        assert_eq!(w[0].value, 1.0);
    }

    #[test]
    fn tags() {
        let mut w = Vec::new();
        let b = b"; Z_HEIGHT: 0.2";
        let l = lex(b, &mut w);
        assert_eq!(tag_value(b, &l, b"Z_HEIGHT").map(|t| t.0), Some(0.2));
        let b = b";Z:2.8455";
        let l = lex(b, &mut w);
        assert_eq!(tag_value(b, &l, b"Z").map(|t| t.0), Some(2.8455));
        let b = b";HEIGHT:0.2 extra";
        let l = lex(b, &mut w);
        assert!(tag_value(b, &l, b"HEIGHT").is_none());
    }

    #[test]
    fn endings() {
        assert_eq!(split_ending(b"G1\r\n"), (&b"G1"[..], &b"\r\n"[..]));
        assert_eq!(split_ending(b"G1"), (&b"G1"[..], &b""[..]));
    }
}
