//! The plan (old tops → new tops, each layer's E ratio) and pass two, which
//! rewrites only the numeric Z/E words and the layer comments.

use super::layers::{height_tag, wipe_tag, z_tag, Analysis, Checkpoint, Region};
use super::lexer::{checksum, lex_with, Spelling, Word, POW10};
use super::machine::{EModeRule, Machine};
use super::{GcodeError, RegradeSummary};
use crate::numbers::decimals_for_step;
#[cfg(test)]
use crate::numbers::fixed;

/// Two Z words closer than this are the same height (they were printed from
/// the same number; moves carry ≤ 6 decimals).
const SAME_Z: f64 = 1e-7;

/// A layer's stated bottom (top − stated height) snaps to an existing top
/// within this: moves are rounded to 3 decimals, the stated height is not,
/// so top − height misses the previous move's Z by up to 0.001.
const BOTTOM_SNAP: f64 = 0.0011;

/// Ratios and stated heights closer than this are equal (see `Plan::region`).
const RATIO_NOISE: f64 = 1e-4;

/// One region's part of the plan.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct RegionPlan {
    pub start: u64,
    /// Old and new top, when the region extrudes.
    pub top: Option<(f64, f64)>,
    /// The slicer's stated height and its replacement.
    pub stated: Option<(f64, f64)>,
    /// Old and new height (stated or Z difference).
    pub height: (f64, f64),
    /// E scale: new height / old height.
    pub ratio: f64,
}

/// The whole rewrite, computed from pass one.
#[derive(Clone, Debug)]
pub(crate) struct Plan {
    pub step: f64,
    pub origin: f64,
    pub zdec: usize,
    /// Anchors: origin, then the sorted distinct old tops; and their images.
    pub old: Vec<f64>,
    pub new: Vec<f64>,
    pub regions: Vec<RegionPlan>,
    pub last_extrusion: u64,
}

impl Plan {
    /// Rounds each distinct top (not each height) to the lattice
    /// `origin + k·step`, so rounding error never accumulates, and keeps tops
    /// at least one step apart.
    pub fn new(a: &Analysis, step: f64, origin: f64) -> Result<Plan, GcodeError> {
        if !(step.is_finite() && step > 0.0) {
            return Err(GcodeError::BadStep {
                step,
                reason: "it must be a positive number of millimetres",
            });
        }
        let mut tops: Vec<f64> = a.regions.iter().filter_map(|r| r.top).collect();
        tops.sort_by(f64::total_cmp);
        tops.dedup_by(|b, a| (*b - *a).abs() < SAME_Z);
        let mut old = vec![origin];
        old.extend(tops.iter().copied().filter(|&t| t > origin + SAME_Z));
        if old.len() < 2 {
            return Err(GcodeError::NoLayers { lines: a.lines });
        }
        let (gap, at) = old
            .windows(2)
            .map(|w| (w[1] - w[0], w[1]))
            .min_by(|x, y| x.0.total_cmp(&y.0))
            .unwrap();
        if step > gap + 1e-9 {
            return Err(GcodeError::StepTooLarge {
                step,
                smallest: gap,
                z: at,
            });
        }
        let mut new = vec![origin];
        let mut k_prev = 0i64;
        for &t in &old[1..] {
            let k = (((t - origin) / step).round() as i64).max(k_prev + 1);
            new.push(origin + k as f64 * step);
            k_prev = k;
        }
        let zdec = decimals_for_step(step).max(decimals_for_step(origin.abs().max(step)));
        let mut plan = Plan {
            step,
            origin,
            zdec,
            old,
            new,
            regions: Vec::new(),
            last_extrusion: a.last_extrusion,
        };
        plan.regions = a.regions.iter().map(|r| plan.region(r)).collect();
        Ok(plan)
    }

    fn anchor(&self, z: f64, tol: f64) -> Option<usize> {
        let i = self.old.partition_point(|&t| t < z);
        [i.wrapping_sub(1), i]
            .into_iter()
            .filter(|&j| j < self.old.len())
            .min_by(|&a, &b| (self.old[a] - z).abs().total_cmp(&(self.old[b] - z).abs()))
            .filter(|&j| (self.old[j] - z).abs() <= tol)
    }

    /// The piecewise-linear map old tops → new tops (identity below the bed,
    /// a shift above the last top).
    pub fn map(&self, z: f64) -> f64 {
        let n = self.old.len();
        if z <= self.old[0] {
            return z;
        }
        if z >= self.old[n - 1] {
            return z + self.new[n - 1] - self.old[n - 1];
        }
        let i = self.old.partition_point(|&t| t <= z);
        let (a, b) = (self.old[i - 1], self.old[i]);
        let (na, nb) = (self.new[i - 1], self.new[i]);
        na + (z - a) * (nb - na) / (b - a)
    }

    fn region(&self, r: &Region) -> RegionPlan {
        let Some(top) = r.top.filter(|&t| t > self.origin + SAME_Z) else {
            return RegionPlan {
                start: r.start,
                top: None,
                stated: None,
                height: (0.0, 0.0),
                ratio: 1.0,
            };
        };
        // Every top is an anchor (deduplicated within SAME_Z); the fallback
        // only keeps this total.
        let i = self.anchor(top, SAME_Z).unwrap_or_else(|| {
            self.old
                .partition_point(|&t| t < top)
                .clamp(1, self.old.len() - 1)
        });
        let new_top = self.new[i];
        let old_h = r
            .stated
            .filter(|&h| h > 0.0)
            .unwrap_or(top - self.old[i - 1]);
        let bottom = top - old_h;
        let new_bottom = match self.anchor(bottom, BOTTOM_SNAP) {
            Some(j) if j < i => self.new[j],
            _ => self.map(bottom),
        };
        let mut new_h = new_top - new_bottom;
        let mut ratio = new_h / old_h;
        // A genuine change is at least one 0.001 mm step in ≤ 1 mm; anything
        // closer to 1 is float noise in the slicer's comment (Bambu writes
        // `; LAYER_HEIGHT: 0.200001`), and keeping it makes a graded file a
        // fixed point.
        if (ratio - 1.0).abs() < RATIO_NOISE {
            ratio = 1.0;
            new_h = old_h;
        }
        RegionPlan {
            start: r.start,
            top: Some((top, new_top)),
            stated: r.stated.map(|h| (h, new_h)),
            height: (old_h, new_h),
            ratio,
        }
    }

    /// Where a Z word of a move in `region` goes: a layer top to its new top;
    /// a lift above the region's top keeps its offset above the layer;
    /// anything else (ramps, spiral-vase Z) through the piecewise-linear map.
    pub fn map_z(&self, z: f64, region: Option<&RegionPlan>) -> f64 {
        if let Some(j) = self.anchor(z, SAME_Z) {
            return self.new[j];
        }
        match region.and_then(|r| r.top) {
            Some((old, new)) if z > old => z + new - old,
            _ => self.map(z),
        }
    }
}

/// `"00"`, `"01"`, … `"99"` back to back.
const DIGIT_PAIRS: [u8; 200] = {
    let mut t = [0u8; 200];
    let mut n = 0;
    while n < 100 {
        t[2 * n] = b'0' + (n / 10) as u8;
        t[2 * n + 1] = b'0' + (n % 10) as u8;
        n += 1;
    }
    t
};

/// Appends `x` in the style of the number it replaces, with at least
/// `min_decimals` digits. Integer arithmetic on `round(|x|·10^d)`, several
/// times faster than `format!` and free of float noise.
pub(crate) fn push_like(out: &mut Vec<u8>, x: f64, sp: Spelling, min_decimals: usize) {
    let d = usize::from(sp.decimals).max(min_decimals).min(18);
    let scaled = x.abs() * POW10[d] + 0.5;
    if !scaled.is_finite() || scaled >= 1.8e19 {
        out.extend_from_slice(crate::numbers::trimmed(x, d).as_bytes());
        return;
    }
    // Truncating after + 0.5 rounds half up in one instruction; `f64::round`
    // is a libm call on baseline x86-64.
    let n = scaled as u64;
    // Digits are written right to left into a stack buffer, then copied once.
    let mut buf = [0u8; 48];
    let mut i = buf.len();
    let mut rest = n;
    let mut frac_digits = d;
    if !sp.fixed {
        while frac_digits > 0 && rest.is_multiple_of(10) {
            rest /= 10;
            frac_digits -= 1;
        }
    }
    // Two digits per division (a table of "00".."99"): E numbers have five
    // decimals, and every rescaled move writes one.
    let mut left = frac_digits;
    while left >= 2 {
        let r = usize::try_from(rest % 100).unwrap_or(0) * 2;
        rest /= 100;
        i -= 2;
        buf[i] = DIGIT_PAIRS[r];
        buf[i + 1] = DIGIT_PAIRS[r + 1];
        left -= 2;
    }
    if left == 1 {
        i -= 1;
        buf[i] = b'0' + (rest % 10) as u8;
        rest /= 10;
    }
    if frac_digits > 0 {
        i -= 1;
        buf[i] = b'.';
    }
    if rest != 0 || sp.leading_zero || frac_digits == 0 {
        loop {
            i -= 1;
            buf[i] = b'0' + (rest % 10) as u8;
            rest /= 10;
            if rest == 0 {
                break;
            }
        }
    }
    if x < 0.0 && n != 0 {
        i -= 1;
        buf[i] = b'-';
    }
    out.extend_from_slice(&buf[i..]);
}

fn push_u64(out: &mut Vec<u8>, mut n: u64) {
    let mut buf = [0u8; 20];
    let mut i = buf.len();
    loop {
        i -= 1;
        buf[i] = b'0' + (n % 10) as u8;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    out.extend_from_slice(&buf[i..]);
}

#[cfg(test)]
fn format_like(x: f64, sp: Spelling, min_decimals: usize) -> String {
    let mut v = Vec::new();
    push_like(&mut v, x, sp, min_decimals);
    String::from_utf8(v).unwrap()
}

/// Whether `new` differs from `old` at the printed precision: equal values
/// keep their original bytes, so an already-graded file comes out byte for
/// byte the same.
fn differs(old: f64, new: f64, sp: Spelling, min_decimals: usize) -> bool {
    let d = usize::from(sp.decimals).max(min_decimals).min(18);
    (new - old).abs() >= HALF_UNIT[d]
}

/// `0.5 / 10^d`, divided once at compile time (the same IEEE quotient) rather
/// than on every rescaled move.
const HALF_UNIT: [f64; 19] = {
    let mut t = [0.0; 19];
    let mut d = 0;
    while d < 19 {
        t[d] = 0.5 / POW10[d];
        d += 1;
    }
    t
};

/// Byte classes for [`plain_g1`]: 1 = needs the lexer, 2 = `E`, 3 = `X`/`Y`.
const CLASS: [u8; 256] = {
    let mut t = [0u8; 256];
    let mut c = b'a';
    while c <= b'z' {
        t[c as usize] = 1;
        c += 1;
    }
    t[b'Z' as usize] = 1;
    t[b';' as usize] = 1;
    t[b'*' as usize] = 1;
    t[b'(' as usize] = 1;
    t[b'E' as usize] = 2;
    t[b'X' as usize] = 3;
    t[b'Y' as usize] = 3;
    t
};

/// A `G1` line whose words are only X, Y, E, F and the like — no Z, comment,
/// checksum, lower case or second E: `Some((position of E, has X or Y))`. One table
/// pass, cheaper on 25-byte lines than several `memchr` calls.
pub(crate) fn plain_g1(b: &[u8]) -> Option<(Option<usize>, bool)> {
    if !b.starts_with(b"G1 ") {
        return None;
    }
    let mut e = None;
    let mut xy = false;
    for (i, &c) in b.iter().enumerate().skip(3) {
        match CLASS[c as usize] {
            0 => {}
            1 => return None,
            2 if e.is_some() => return None,
            2 => e = Some(i),
            _ => xy = true,
        }
    }
    Some((e, xy))
}

/// [`CLASS`], and 4 = the end of the line.
const LINE_CLASS: [u8; 256] = {
    let mut t = CLASS;
    t[b'\n' as usize] = 4;
    t
};

/// Bit 7 of each byte of the result is set where the byte of `w` is none of
/// `-./0123456789` and not a blank: the bytes of a move that
/// [`walk_g1`] must look up ([`LINE_CLASS`] puts all of those in class 0).
/// Each byte is computed on its own low seven bits, so no carry crosses
/// from one byte into the next.
#[inline]
fn unusual_bytes(w: u64) -> u64 {
    const LO: u64 = 0x0101_0101_0101_0101;
    const HI: u64 = 0x8080_8080_8080_8080;
    let low = w & !HI;
    let from_minus = low + (0x80 - u64::from(b'-')) * LO;
    let past_nine = low + (0x80 - u64::from(b'9') - 1) * LO;
    let x = w ^ (u64::from(b' ') * LO);
    let not_blank = ((x & !HI) + 0x7F * LO) | x;
    let usual = (!w & from_minus & !past_nine) | !not_blank;
    !usual & HI
}

/// [`plain_g1`] on the line that starts at `block[from..]` (which starts
/// with `G1 `), finding its end in the same pass: `Some((the byte after its
/// `\n` or the block's end, position of E, has X or Y))`. A `memchr` per line
/// cost more than this walk on 25-byte lines. A `\r` before the `\n` is
/// class 0, so the answer is [`plain_g1`]'s on the line's content.
#[inline]
pub(crate) fn walk_g1(block: &[u8], from: usize) -> Option<(usize, Option<usize>, bool)> {
    let mut e = None;
    let mut xy = false;
    let mut i = from + 3;
    loop {
        // Eight bytes at a time past the digits, points, signs and blanks
        // that make up most of a move; the rest go through the table.
        while let Some(w) = block.get(i..i + 8) {
            let w = u64::from_le_bytes([w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7]]);
            let m = unusual_bytes(w);
            if m != 0 {
                i += (m.trailing_zeros() / 8) as usize;
                break;
            }
            i += 8;
        }
        let Some(&c) = block.get(i) else {
            return Some((block.len(), e, xy));
        };
        match LINE_CLASS[usize::from(c)] {
            0 => {}
            1 => return None,
            // A second E word: the lexer's path applies both.
            2 if e.is_some() => return None,
            2 => e = Some(i),
            3 => xy = true,
            _ => return Some((i + 1, e, xy)),
        }
        i += 1;
    }
}

/// E keeps at least PrusaSlicer's 5 decimals once it is rescaled.
const E_DECIMALS: usize = 5;

/// One change to the E position, in file order: what a chunk rewritten
/// without knowing the E position it starts at leaves for the ordered merge,
/// which replays them with the same float operations as the sequential pass.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum EEvent {
    /// A move's E word: its change of the E position (`raw`), whether it went
    /// through the lexer (position after − before) or the fast path (the
    /// word itself), its scale and whether it extrudes.
    Move {
        raw: f64,
        slow: bool,
        scale: f64,
        extrudes: bool,
    },
    /// `G92 E`: the position is set.
    Reset(f64),
}

/// The float state that runs through the whole file: the E position before
/// and after the rewrite and the summary's E totals.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct ERunning {
    pub pos: f64,
    pub new_e: f64,
    pub e_before: f64,
    pub e_after: f64,
}

impl ERunning {
    /// Applies a chunk's events, exactly as the sequential rewriter would.
    pub fn replay(&mut self, events: &[EEvent]) {
        for ev in events {
            match *ev {
                EEvent::Move {
                    raw,
                    slow,
                    scale,
                    extrudes,
                } => {
                    let delta = if slow {
                        let before = self.pos;
                        self.pos += raw;
                        self.pos - before
                    } else {
                        self.pos += raw;
                        raw
                    };
                    if extrudes {
                        self.e_before += delta;
                        self.e_after += delta * scale;
                    }
                    self.new_e += delta * scale;
                }
                EEvent::Reset(v) => {
                    self.pos = v;
                    self.new_e = v;
                }
            }
        }
    }
}

/// The integer parts of a [`RegradeSummary`] that chunks add up.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct RegradeCounts {
    pub moves_scaled: u64,
    pub moves_kept: u64,
    pub firmware_retractions: u64,
    pub lines_changed: u64,
}

impl RegradeCounts {
    /// The counts of `s`.
    pub fn of(s: &RegradeSummary) -> Self {
        RegradeCounts {
            moves_scaled: s.moves_scaled,
            moves_kept: s.moves_kept,
            firmware_retractions: s.firmware_retractions,
            lines_changed: s.lines_changed,
        }
    }

    /// Adds `o`.
    pub fn add(&mut self, o: &Self) {
        self.moves_scaled += o.moves_scaled;
        self.moves_kept += o.moves_kept;
        self.firmware_retractions += o.firmware_retractions;
        self.lines_changed += o.lines_changed;
    }

    /// The counts added since `earlier`.
    pub fn since(&self, earlier: &Self) -> Self {
        RegradeCounts {
            moves_scaled: self.moves_scaled - earlier.moves_scaled,
            moves_kept: self.moves_kept - earlier.moves_kept,
            firmware_retractions: self.firmware_retractions - earlier.firmware_retractions,
            lines_changed: self.lines_changed - earlier.lines_changed,
        }
    }

    /// Writes the counts into `s`.
    pub fn write_to(&self, s: &mut RegradeSummary) {
        s.moves_scaled = self.moves_scaled;
        s.moves_kept = self.moves_kept;
        s.firmware_retractions = self.firmware_retractions;
        s.lines_changed = self.lines_changed;
    }
}

/// A rewriter that starts in the middle of the file without the E position
/// (see [`Rewriter::resume`]).
#[derive(Debug, Default)]
pub(crate) struct Speculation {
    /// The E position is known (from the start of the file or a `G92 E`).
    known: bool,
    /// The chunk must be redone whole (a second [`Blind`] stretch).
    pub dirty: bool,
    pub events: Vec<EEvent>,
    /// The stretch whose output needs the E position, if any.
    pub blind: Option<Blind>,
}

/// Lines a speculating rewriter cannot write: from the first move whose
/// output needs the unknown E position (absolute E before any `G92 E`, or
/// two E words, which one event cannot replay) to the next `G92 E`. The
/// rewriter goes on through them to keep its modal state, and the merge
/// redoes them once the position is known.
#[derive(Clone, Debug)]
pub(crate) struct Blind {
    /// The rewriter at the start of the first such line.
    pub state: Snapshot,
    /// Events and counts recorded before it.
    pub events: usize,
    pub counts: RegradeCounts,
    /// The counts when the `G92 E` that ends the stretch was read (the
    /// events from `events` on start with that reset).
    pub end: Option<RegradeCounts>,
}

/// Where a speculating rewriter stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Phase {
    /// Writing lines.
    Open,
    /// Inside a [`Blind`] stretch.
    Blind,
    /// Writing again after it.
    Resumed,
    /// Given up: the chunk is redone whole.
    Dirty,
}

/// A rewriter's state at the start of a line, apart from the E position.
#[derive(Clone, Debug)]
pub(crate) struct Snapshot {
    machine: Machine,
    fast: bool,
    pub line: u64,
    next_region: usize,
    region: Option<usize>,
    path_height: Option<f64>,
    in_wipe: bool,
}

/// One E word of a move as the rewriter sees it.
#[derive(Clone, Copy)]
struct EMove {
    /// Change of the logical E position.
    delta: f64,
    /// The machine's own E delta (see [`EEvent::Move`]).
    raw: f64,
    slow: bool,
    extrudes: bool,
    relative: bool,
}

/// Pass two: rewrites line by line.
pub(crate) struct Rewriter<'p> {
    plan: &'p Plan,
    machine: Machine,
    words: Vec<Word>,
    /// (start, end) in the line → (start, end) in `arena`.
    edits: Vec<(usize, usize, usize, usize)>,
    arena: Vec<u8>,
    line_out: Vec<u8>,
    /// Relative E and absolute XYZ: plain `G1` lines take [`Rewriter::fast_line`].
    fast: bool,
    line: u64,
    next_region: usize,
    region: Option<usize>,
    path_height: Option<f64>,
    in_wipe: bool,
    new_e: f64,
    pub summary: RegradeSummary,
    spec: Option<Speculation>,
}

impl<'p> Rewriter<'p> {
    /// A rewriter for `plan`.
    pub fn new(plan: &'p Plan, rule: EModeRule, relative_e: bool) -> Self {
        let mut summary = RegradeSummary {
            z_step: plan.step,
            z_origin: plan.origin,
            ..RegradeSummary::default()
        };
        summary.min_ratio = f64::INFINITY;
        summary.max_ratio = f64::NEG_INFINITY;
        for r in &plan.regions {
            if let Some((old, new)) = r.top {
                summary.layers += 1;
                if (new - old).abs() > 1e-9 {
                    summary.layers_changed += 1;
                }
                summary.max_abs_dz = summary.max_abs_dz.max((new - old).abs());
                summary.min_ratio = summary.min_ratio.min(r.ratio);
                summary.max_ratio = summary.max_ratio.max(r.ratio);
            }
        }
        Rewriter {
            plan,
            machine: Machine::new(rule, relative_e),
            words: Vec::new(),
            edits: Vec::new(),
            arena: Vec::new(),
            line_out: Vec::new(),
            fast: false,
            line: 0,
            next_region: 0,
            region: None,
            path_height: None,
            in_wipe: false,
            new_e: 0.0,
            summary,
            spec: None,
        }
    }

    /// A rewriter that starts at the line `cp` describes, for one chunk of a
    /// file rewritten in parallel. `prefix_max[i]` is the largest start of
    /// regions `0..=i`. With `e` (the exact running E state) it continues
    /// exactly; without, it speculates: the E position is unknown until a
    /// `G92 E`, its changes are recorded as [`EEvent`]s for the merge, and
    /// output that needs it marks the chunk dirty. The summary counts only
    /// this chunk (its E totals only when `e` is given).
    pub fn resume(
        plan: &'p Plan,
        rule: EModeRule,
        cp: &Checkpoint,
        prefix_max: &[u64],
        e: Option<ERunning>,
    ) -> Self {
        let (next_region, region_since) = match cp.line.checked_sub(1) {
            // The region loop of `feed` has seen thresholds 0..=line-1; with
            // those increasing, it stopped at the first region whose start is
            // beyond the last one, and it entered its current region on the
            // line that is the largest start so far.
            Some(last) => {
                let n = prefix_max.partition_point(|&m| m <= last);
                (n, n.checked_sub(1).map(|i| prefix_max[i]))
            }
            None => (0, None),
        };
        let path_height = cp
            .last_height
            .and_then(|(line, h)| region_since.is_none_or(|since| line >= since).then_some(h));
        let snap = Snapshot {
            machine: Machine::resume(rule, cp.g91, cp.m83, cp.pos),
            // Every line so far went through the lexer at least once (the
            // first always does), and modes change only there.
            fast: cp.line > 0 && cp.m83 && !cp.g91,
            line: cp.line,
            next_region,
            region: next_region.checked_sub(1),
            path_height,
            in_wipe: cp.in_wipe,
        };
        let mut rw = Rewriter::from_snapshot(plan, &snap, e.unwrap_or_default());
        rw.spec = e.is_none().then(|| Speculation {
            known: cp.line == 0,
            ..Speculation::default()
        });
        rw
    }

    /// An exact rewriter from `snap` with the running E state `e`; its
    /// summary counts only what it is fed.
    pub fn from_snapshot(plan: &'p Plan, snap: &Snapshot, e: ERunning) -> Self {
        let mut machine = snap.machine.clone();
        machine.pos[3] = e.pos;
        Rewriter {
            plan,
            machine,
            words: Vec::new(),
            edits: Vec::new(),
            arena: Vec::new(),
            line_out: Vec::new(),
            fast: snap.fast,
            line: snap.line,
            next_region: snap.next_region,
            region: snap.region,
            path_height: snap.path_height,
            in_wipe: snap.in_wipe,
            new_e: e.new_e,
            summary: RegradeSummary {
                e_before: e.e_before,
                e_after: e.e_after,
                ..RegradeSummary::default()
            },
            spec: None,
        }
    }

    /// Where a speculating rewriter stands (`Open` for an exact one).
    pub fn phase(&self) -> Phase {
        match &self.spec {
            Some(sp) if sp.dirty => Phase::Dirty,
            Some(Speculation { blind: Some(b), .. }) => match b.end {
                None => Phase::Blind,
                Some(_) => Phase::Resumed,
            },
            _ => Phase::Open,
        }
    }

    /// The running E state after the lines fed (exact unless speculating).
    pub fn running(&self) -> ERunning {
        ERunning {
            pos: self.machine.pos[3],
            new_e: self.new_e,
            e_before: self.summary.e_before,
            e_after: self.summary.e_after,
        }
    }

    /// Gives a speculating rewriter an empty buffer to record its events in.
    pub fn recycle_events(&mut self, events: Vec<EEvent>) {
        if let Some(sp) = &mut self.spec {
            sp.events = events;
        }
    }

    /// The speculation's record, taken out.
    pub fn take_speculation(&mut self) -> Option<Speculation> {
        self.spec.take()
    }

    /// Rewrites one line (content without its ending): `None` when the line
    /// stays as it is (the caller copies runs of such lines in one go), else
    /// the new content. Inside a [`Blind`] stretch nothing is written.
    pub fn feed(&mut self, b: &[u8]) -> Option<&[u8]> {
        let changed = self.feed_line(b).is_some();
        (changed && self.phase() != Phase::Blind).then_some(&self.line_out[..])
    }

    /// Rewrites whole lines of `block` from `*start` on, as [`Rewriter::feed`]
    /// would one by one, for as long as they are plain `G1` lines, quiet
    /// comments and inert commands ([`super::lexer::inert_command`]) in one
    /// region under relative E (the bulk of a print), and
    /// returns how many it took. A changed line goes to `out` as the bytes
    /// from `*run` to its E number, then the new number; `*run` moves past
    /// the old one (the caller copies the rest). It stops before the first
    /// line that needs the lexer, a region's start, or the end of the print,
    /// so everything [`Rewriter::feed_line`] decides per line is fixed here
    /// once: the region, whether it is in the print, the E scale.
    pub fn fast_lines(
        &mut self,
        block: &[u8],
        start: &mut usize,
        run: &mut usize,
        out: &mut Vec<u8>,
    ) -> u64 {
        if !self.fast || !matches!(self.phase(), Phase::Open | Phase::Resumed) {
            return 0;
        }
        let plan = self.plan;
        self.enter_regions();
        let in_print = self.region.is_some() && self.line <= plan.last_extrusion;
        let mut bound = plan
            .regions
            .get(self.next_region)
            .map_or(u64::MAX, |r| r.start);
        if in_print {
            bound = bound.min(plan.last_extrusion + 1);
        }
        let region = self
            .region
            .map(|i| &plan.regions[i])
            .filter(|r| r.top.is_some());
        // `e_word`'s choices, which depend on nothing a plain line changes.
        let stated_differs = match (region.and_then(|r| r.stated), self.path_height) {
            (Some((layer, _)), Some(path)) => (layer - path).abs() > RATIO_NOISE,
            _ => false,
        };
        let scale = match region {
            Some(r) if in_print && !self.in_wipe && !stated_differs => r.ratio,
            _ => 1.0,
        };
        let first = self.line;
        while self.line < bound && *start < block.len() {
            let s = *start;
            let rest = &block[s..];
            let next = if rest.starts_with(b"G1 ") {
                let Some((next, e, xy)) = walk_g1(block, s) else {
                    break;
                };
                if next - s > super::MAX_LINE {
                    break;
                }
                if let Some((i, (value, end, sp))) =
                    e.and_then(|i| Some((i, super::lexer::parse_number(block, i + 1)?)))
                {
                    self.fast_e(value, xy, scale, stated_differs);
                    let s = if value > 1e-12 && xy { scale } else { 1.0 };
                    let new = value * s;
                    if s != 1.0 && differs(value, new, sp, E_DECIMALS) {
                        self.summary.lines_changed += 1;
                        out.extend_from_slice(&block[*run..=i]);
                        push_like(out, new, sp, E_DECIMALS);
                        *run = end;
                    }
                }
                next
            } else if matches!(rest.first(), Some(b';' | b'M' | b'T')) {
                let next = super::lexer::line_end(block, s);
                let c = super::lexer::split_ending(&block[s..next]).0;
                if next - s > super::MAX_LINE
                    || !(super::layers::quiet_comment(c) || super::lexer::inert_command(c))
                {
                    break;
                }
                next
            } else {
                break;
            };
            self.line += 1;
            *start = next;
        }
        self.line - first
    }

    /// The E bookkeeping of one plain `G1` E word in [`Rewriter::fast_lines`],
    /// with the same float operations as [`Rewriter::fast_line`] and
    /// [`Rewriter::e_word`].
    #[inline]
    fn fast_e(&mut self, value: f64, xy: bool, scale: f64, stated_differs: bool) {
        self.machine.pos[3] += value;
        let extrudes = value > 1e-12 && xy;
        let scale = if extrudes { scale } else { 1.0 };
        self.count_move(value, false, value, scale, extrudes, stated_differs);
    }

    /// Records one E move (`raw` as written, `delta` its relative amount):
    /// the event for the merge's replay, the summary's E totals and move
    /// counts, and the new E position, tracked in both modes (a file may
    /// switch from M83 to M82, and its next absolute E must continue from
    /// the rescaled total).
    #[inline(always)]
    fn count_move(
        &mut self,
        raw: f64,
        slow: bool,
        delta: f64,
        scale: f64,
        extrudes: bool,
        stated_differs: bool,
    ) {
        if let Some(sp) = &mut self.spec {
            sp.events.push(EEvent::Move {
                raw,
                slow,
                scale,
                extrudes,
            });
        }
        if extrudes {
            self.summary.e_before += delta;
            self.summary.e_after += delta * scale;
            if scale != 1.0 {
                self.summary.moves_scaled += 1;
            } else if stated_differs {
                self.summary.moves_kept += 1;
            }
        }
        self.new_e += delta * scale;
    }

    /// Moves into every plan region that starts at or before the current
    /// line (a new region forgets the height of the last path).
    #[inline(always)]
    fn enter_regions(&mut self) {
        let plan = self.plan;
        while plan
            .regions
            .get(self.next_region)
            .is_some_and(|r| r.start <= self.line)
        {
            self.region = Some(self.next_region);
            self.next_region += 1;
            self.path_height = None;
        }
    }

    fn feed_line(&mut self, b: &[u8]) -> Option<&[u8]> {
        let plan = self.plan;
        self.enter_regions();
        let in_print = self.region.is_some() && self.line <= plan.last_extrusion;
        let region = self
            .region
            .map(|i| &plan.regions[i])
            .filter(|r| r.top.is_some());
        self.line += 1;
        self.edits.clear();
        self.arena.clear();
        if super::layers::quiet_comment(b) {
            // What the lexer's path would do with it: nothing but this.
            self.fast = self.machine.e_relative() && !self.machine.relative_xyz();
            return None;
        }
        if self.fast {
            if let Some((e, xy)) = plain_g1(b) {
                return self.fast_line(b, e, xy, region, in_print);
            }
        }
        let lexed = lex_with(b, &mut self.words, self.machine.relative_xyz());
        if lexed.code.is_none() && lexed.comment.is_some() {
            self.comment(b, &lexed, region);
        }
        if self.spec.is_some() {
            self.watch_e(&lexed);
        }
        let e_before = self.machine.pos[3];
        let step = self.machine.step(&lexed, &self.words);
        self.fast = self.machine.e_relative() && !self.machine.relative_xyz();
        if step.firmware_retract {
            self.summary.firmware_retractions += 1;
        }
        if step.e_reset {
            self.new_e = self.machine.pos[3];
        }
        if let Some(sp) = &mut self.spec {
            if step.e_reset {
                sp.known = true;
                if let Some(b) = sp.blind.as_mut().filter(|b| b.end.is_none()) {
                    sp.events.truncate(b.events);
                    b.end = Some(RegradeCounts::of(&self.summary));
                }
                sp.events.push(EEvent::Reset(self.machine.pos[3]));
            }
        }
        if step.is_move {
            if let (Some(i), true) = (step.z_word, in_print) {
                let w = self.words[i];
                self.edit(
                    w.start,
                    w.end,
                    w.value,
                    plan.map_z(w.value, region),
                    w.spelling,
                    plan.zdec,
                );
            }
            if let Some(i) = step.e_word {
                let w = self.words[i];
                let m = EMove {
                    delta: self.machine.pos[3] - e_before,
                    raw: step.e_delta,
                    slow: true,
                    extrudes: step.extrudes,
                    relative: step.e_relative,
                };
                if let Some(new) = self.e_word(w, m, region, in_print) {
                    self.edit(w.start, w.end, w.value, new, w.spelling, E_DECIMALS);
                }
            }
        }
        self.emit(b, &lexed)
    }

    /// Before a speculating rewriter steps a line (after the region loop, so
    /// the snapshot redoes the line exactly): starts a [`Blind`] stretch at a
    /// move whose output needs the unknown E position.
    fn watch_e(&mut self, lexed: &super::lexer::Lexed) {
        let Some(sp) = &mut self.spec else { return };
        if sp.dirty || sp.blind.as_ref().is_some_and(|b| b.end.is_none()) {
            return;
        }
        let motion = lexed
            .code
            .is_some_and(|c| c.letter == b'G' && !c.sub && c.number <= 3);
        if !motion {
            return;
        }
        let e_words = self.words.iter().filter(|w| w.letter == b'E').count();
        let reads_position = e_words > 0 && !sp.known && !self.machine.e_relative();
        if !reads_position && e_words < 2 {
            return;
        }
        if sp.blind.is_some() {
            sp.dirty = true;
            return;
        }
        sp.blind = Some(Blind {
            state: Snapshot {
                machine: self.machine.clone(),
                fast: self.fast,
                line: self.line - 1,
                next_region: self.next_region,
                region: self.region,
                path_height: self.path_height,
                in_wipe: self.in_wipe,
            },
            events: sp.events.len(),
            counts: RegradeCounts::of(&self.summary),
            end: None,
        });
    }

    /// The bulk of a print: `G1` with X/Y/E/F only (no Z, comment, checksum
    /// or lower case) under relative E, which needs only its E word.
    fn fast_line(
        &mut self,
        b: &[u8],
        e: Option<usize>,
        xy: bool,
        region: Option<&RegionPlan>,
        in_print: bool,
    ) -> Option<&[u8]> {
        let i = e?;
        let (value, end, spelling) = super::lexer::parse_number(b, i + 1)?;
        self.machine.pos[3] += value;
        let extrudes = value > 1e-12 && xy;
        let w = Word {
            letter: b'E',
            value,
            start: i + 1,
            end,
            spelling,
        };
        let m = EMove {
            delta: value,
            raw: value,
            slow: false,
            extrudes,
            relative: true,
        };
        let new = self.e_word(w, m, region, in_print)?;
        if !differs(w.value, new, w.spelling, E_DECIMALS) {
            return None;
        }
        // One edit and no checksum: write the line directly.
        self.summary.lines_changed += 1;
        self.line_out.clear();
        self.line_out.extend_from_slice(&b[..w.start]);
        push_like(&mut self.line_out, new, w.spelling, E_DECIMALS);
        self.line_out.extend_from_slice(&b[w.end..]);
        Some(&self.line_out)
    }

    fn e_word(
        &mut self,
        w: Word,
        m: EMove,
        region: Option<&RegionPlan>,
        in_print: bool,
    ) -> Option<f64> {
        let EMove {
            delta,
            extrudes,
            relative,
            ..
        } = m;
        let stated_differs = match (region.and_then(|r| r.stated), self.path_height) {
            (Some((layer, _)), Some(path)) => (layer - path).abs() > RATIO_NOISE,
            _ => false,
        };
        // Under G91 the Z words are offsets and are not moved, so the layer
        // keeps its height and its extrusion keeps its E.
        let z_moves = !self.machine.relative_xyz();
        let scale = match region {
            Some(r) if in_print && extrudes && !self.in_wipe && !stated_differs && z_moves => {
                r.ratio
            }
            _ => 1.0,
        };
        self.count_move(m.raw, m.slow, delta, scale, extrudes, stated_differs);
        let new = if relative {
            w.value * scale
        } else {
            self.new_e
        };
        (!relative || scale != 1.0).then_some(new)
    }

    fn edit(
        &mut self,
        start: usize,
        end: usize,
        old: f64,
        new: f64,
        sp: Spelling,
        min_decimals: usize,
    ) {
        if differs(old, new, sp, min_decimals) {
            let at = self.arena.len();
            push_like(&mut self.arena, new, sp, min_decimals);
            self.edits.push((start, end, at, self.arena.len()));
        }
    }

    fn comment(&mut self, b: &[u8], lexed: &super::lexer::Lexed, region: Option<&RegionPlan>) {
        if let Some((h, s, e, sp)) = height_tag(b, lexed) {
            self.path_height = Some(h);
            if let Some((old, new)) = region.and_then(|r| r.stated) {
                if (old - h).abs() <= RATIO_NOISE {
                    self.edit(s, e, h, new, sp, self.plan.zdec);
                }
            }
        } else if let Some((z, s, e, sp)) = z_tag(b, lexed) {
            if let Some((old, new)) = region.and_then(|r| r.top) {
                // BambuStudio states the top with 6 decimals but moves with 3
                // (`; Z_HEIGHT: 0.351849`, `G1 Z.352`): the tag is that top,
                // so it goes to the new top, on the lattice.
                let to = if (z - old).abs() <= BOTTOM_SNAP {
                    new
                } else {
                    z + new - old
                };
                self.edit(s, e, z, to, sp, self.plan.zdec);
            }
        } else if let Some(w) = wipe_tag(b, lexed) {
            self.in_wipe = w;
        }
    }

    fn emit(&mut self, b: &[u8], lexed: &super::lexer::Lexed) -> Option<&[u8]> {
        if self.edits.is_empty() {
            return None;
        }
        self.summary.lines_changed += 1;
        self.edits.sort_unstable_by_key(|e| e.0);
        let out = &mut self.line_out;
        out.clear();
        let mut at = 0;
        for &(s, e, a0, a1) in &self.edits {
            out.extend_from_slice(&b[at..s]);
            out.extend_from_slice(&self.arena[a0..a1]);
            at = e;
        }
        match lexed.star.filter(|_| lexed.numbered) {
            Some(st) if st >= at => {
                out.extend_from_slice(&b[at..st]);
                let sum = checksum(out);
                let digits_end = b[st + 1..]
                    .iter()
                    .position(|c| !c.is_ascii_digit())
                    .map_or(b.len(), |p| st + 1 + p);
                out.push(b'*');
                push_u64(out, u64::from(sum));
                out.extend_from_slice(&b[digits_end..]);
            }
            _ => out.extend_from_slice(&b[at..]),
        }
        Some(&self.line_out)
    }

    /// Closes the summary.
    pub fn finish(mut self) -> RegradeSummary {
        if self.summary.layers == 0 {
            self.summary.min_ratio = 1.0;
            self.summary.max_ratio = 1.0;
        }
        self.summary
    }
}

#[cfg(test)]
mod tests {
    use super::super::layers::LayerMarker;
    use super::*;

    fn analysis(tops: &[f64], stated: &[Option<f64>]) -> Analysis {
        Analysis {
            marker: LayerMarker::LayerChange,
            regions: tops
                .iter()
                .zip(stated)
                .enumerate()
                .map(|(i, (&t, &s))| Region {
                    start: i as u64,
                    top: Some(t),
                    stated: s,
                    comment_z: None,
                })
                .collect(),
            config: Default::default(),
            generator: None,
            last_extrusion: 1000,
            lines: 1000,
        }
    }

    #[test]
    fn tops_round_not_heights_and_stay_distinct() {
        let a = analysis(&[0.2, 0.29, 0.33, 0.37, 0.45], &[None; 5]);
        let p = Plan::new(&a, 0.04, 0.0).unwrap();
        let got: Vec<String> = p.new[1..].iter().map(|z| fixed(*z, 2)).collect();
        assert_eq!(got, ["0.20", "0.28", "0.32", "0.36", "0.44"]);
        for (o, n) in p.old.iter().zip(&p.new) {
            assert!((o - n).abs() <= 0.02 + 1e-9);
        }
    }

    #[test]
    fn forced_distinct_tops() {
        let a = analysis(&[0.2, 0.24, 0.26], &[None; 3]);
        // 0.26 would round to 0.24 (taken): it moves up one step.
        let p = Plan::new(&a, 0.02, 0.0).unwrap();
        assert_eq!(
            p.new[1..].iter().map(|z| fixed(*z, 2)).collect::<Vec<_>>(),
            ["0.20", "0.24", "0.26"]
        );
        let p = Plan::new(&analysis(&[0.2, 0.23, 0.25], &[None; 3]), 0.02, 0.0).unwrap();
        assert_eq!(
            p.new[1..].iter().map(|z| fixed(*z, 2)).collect::<Vec<_>>(),
            ["0.20", "0.24", "0.26"]
        );
    }

    #[test]
    fn ratio_uses_stated_height_and_snaps_bottom() {
        let a = analysis(
            &[0.2, 2.756, 2.846],
            &[Some(0.2), Some(2.556), Some(0.0905)],
        );
        let p = Plan::new(&a, 0.04, 0.0).unwrap();
        let r = &p.regions[2];
        let (_, new_top) = r.top.unwrap();
        assert_eq!(fixed(new_top, 2), "2.84");
        assert_eq!(fixed(r.height.1, 2), "0.08");
        assert!((r.ratio - 0.08 / 0.0905).abs() < 1e-9);
    }

    #[test]
    fn step_errors() {
        let a = analysis(&[0.2, 0.25], &[None; 2]);
        assert!(matches!(
            Plan::new(&a, 0.0, 0.0),
            Err(GcodeError::BadStep { .. })
        ));
        assert!(matches!(
            Plan::new(&a, 0.06, 0.0),
            Err(GcodeError::StepTooLarge { .. })
        ));
    }

    #[test]
    fn map_is_identity_on_lattice_and_shifts_lifts() {
        let a = analysis(&[0.2, 0.29], &[None; 2]);
        let p = Plan::new(&a, 0.04, 0.0).unwrap();
        let r = &p.regions[1];
        assert!(
            (p.map_z(0.69, Some(r)) - 0.68).abs() < 1e-12,
            "lift keeps its 0.4 offset"
        );
        assert!(
            (p.map_z(0.245, Some(r)) - 0.24).abs() < 1e-12,
            "ramp is linear between tops"
        );
        assert!((p.map_z(0.29, None) - 0.28).abs() < 1e-12);
    }

    #[test]
    fn unusual_bytes_flags_all_but_number_bytes_and_blanks() {
        for b in 0..=255u8 {
            let usual = b == b' ' || (b'-'..=b'9').contains(&b);
            for lane in 0..8 {
                let mut w = [b'5'; 8];
                w[lane] = b;
                let m = unusual_bytes(u64::from_le_bytes(w));
                let want = if usual { 0 } else { 0x80u64 << (8 * lane) };
                assert_eq!(m, want, "byte {b:#x} in lane {lane}");
            }
        }
    }

    #[test]
    fn half_units_are_the_quotients() {
        for (d, h) in HALF_UNIT.iter().enumerate() {
            assert_eq!(
                h.to_bits(),
                (0.5 / std::hint::black_box(POW10[d])).to_bits()
            );
        }
    }

    #[test]
    fn formatting_keeps_style() {
        let sp = |d, l, f| Spelling {
            decimals: d,
            leading_zero: l,
            fixed: f,
        };
        assert_eq!(format_like(0.28, sp(2, false, false), 2), ".28");
        assert_eq!(format_like(0.28, sp(3, true, true), 2), "0.280");
        assert_eq!(format_like(0.0324, sp(3, false, false), 5), ".0324");
        assert_eq!(format_like(-0.8, sp(1, false, false), 0), "-.8");
        assert_eq!(format_like(4.96, sp(0, true, false), 2), "4.96");
        assert!(!differs(0.2, 0.2000000001, sp(1, false, false), 2));
        assert_eq!(format_like(0.0, sp(1, false, false), 2), "0");
        assert_eq!(format_like(-0.0001, sp(2, true, true), 2), "0.00");
        assert_eq!(format_like(12.5, sp(5, true, false), 5), "12.5");
    }
}
