//! The modal state both passes track identically: positioning and extrusion
//! modes, units, the logical position, and whether a move extrudes.

use super::lexer::{Lexed, Word};

/// How G90/G91 interact with the E mode set by M82/M83.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum EModeRule {
    /// Current Marlin (and Repetier, RepRapFirmware, Klipper): M83 survives G90;
    /// E is relative while either G91 or M83 is in force.
    #[default]
    Marlin,
    /// Smoothieware: G90/G91 also set the E mode.
    Smoothie,
}

/// What one line did, as far as Z and E are concerned.
#[derive(Clone, Copy, Debug, Default)]
pub struct Step {
    /// G0-G3.
    pub is_move: bool,
    /// Index (into the line's words) of an absolute Z word of a move.
    pub z_word: Option<usize>,
    /// Index of the E word of a move.
    pub e_word: Option<usize>,
    /// The move's E is relative.
    pub e_relative: bool,
    /// E change of the move (relative value, or absolute minus previous).
    pub e_delta: f64,
    /// The move extrudes while moving in XY (E > 0, XY motion).
    pub extrudes: bool,
    /// The line is `G92` with an E word.
    pub e_reset: bool,
    /// The line is G20 (inches).
    pub inches: bool,
    /// G10/G11 without P/S words: firmware retraction.
    pub firmware_retract: bool,
}

/// Positioning and extrusion modes and the logical position.
#[derive(Clone, Debug)]
pub struct Machine {
    rule: EModeRule,
    g91: bool,
    m83: bool,
    /// Logical X, Y, Z, E.
    pub pos: [f64; 4],
}

impl Machine {
    /// A machine after power-on: absolute everything, unless the slicer's
    /// settings say E starts relative (a question the G-code may leave open).
    pub fn new(rule: EModeRule, relative_e: bool) -> Self {
        Machine {
            rule,
            g91: false,
            m83: relative_e,
            pos: [0.0; 4],
        }
    }

    /// A machine in the given modes (G91, M83) at `pos`: the state pass one
    /// recorded where a chunk starts.
    pub fn resume(rule: EModeRule, g91: bool, m83: bool, pos: [f64; 4]) -> Self {
        Machine {
            rule,
            g91,
            m83,
            pos,
        }
    }

    /// The positioning and extrusion modes: (G91 in force, M83 in force).
    pub fn modes(&self) -> (bool, bool) {
        (self.g91, self.m83)
    }

    /// Whether E words are relative now.
    pub fn e_relative(&self) -> bool {
        self.m83 || self.g91
    }

    /// Current Z.
    pub fn z(&self) -> f64 {
        self.pos[2]
    }

    /// Whether X/Y words are relative (G91), so the lexer must parse them to
    /// tell motion from a zero move.
    pub fn relative_xyz(&self) -> bool {
        self.g91
    }

    /// Applies one lexed line.
    pub fn step(&mut self, lexed: &Lexed, words: &[Word]) -> Step {
        let mut s = Step::default();
        let Some(code) = lexed.code else { return s };
        if code.letter == b'G' && !code.sub {
            match code.number {
                0..=3 => self.motion(code.number >= 2, lexed.letters, words, &mut s),
                90 | 91 => {
                    self.g91 = code.number == 91;
                    if self.rule == EModeRule::Smoothie {
                        self.m83 = self.g91;
                    }
                }
                92 => {
                    for w in words {
                        if let Some(a) = axis(w.letter) {
                            self.pos[a] = w.value;
                            s.e_reset |= a == 3;
                        }
                    }
                }
                20 => s.inches = true,
                // G28 homes the named axes (all when none is named); only Z matters here.
                28 => self.pos[2] = 0.0,
                10 | 11 => {
                    let ps = 1 << (b'P' - b'A') | 1 << (b'S' - b'A');
                    s.firmware_retract = lexed.letters & ps == 0;
                }
                _ => {}
            }
        } else if code.is_m(82) {
            self.m83 = false;
        } else if code.is_m(83) {
            self.m83 = true;
        }
        s
    }

    fn motion(&mut self, arc: bool, letters: u32, words: &[Word], s: &mut Step) {
        s.is_move = true;
        s.e_relative = self.e_relative();
        // Absolute X/Y words are motion (slicers never repeat the position);
        // relative ones are parsed and must be non-zero.
        let xy_bits = 1 << (b'X' - b'A') | 1 << (b'Y' - b'A');
        let mut xy = arc || (!self.g91 && letters & xy_bits != 0);
        for (i, w) in words.iter().enumerate() {
            let Some(a) = axis(w.letter) else { continue };
            match a {
                3 => {
                    s.e_word = Some(i);
                    s.e_delta = if s.e_relative {
                        w.value
                    } else {
                        w.value - self.pos[3]
                    };
                    self.pos[3] += s.e_delta;
                }
                _ => {
                    let new = if self.g91 {
                        self.pos[a] + w.value
                    } else {
                        w.value
                    };
                    if a < 2 && new != self.pos[a] {
                        xy = true;
                    }
                    if a == 2 && !self.g91 {
                        s.z_word = Some(i);
                    }
                    self.pos[a] = new;
                }
            }
        }
        s.extrudes = xy && s.e_delta > 1e-12;
    }
}

fn axis(letter: u8) -> Option<usize> {
    match letter {
        b'X' => Some(0),
        b'Y' => Some(1),
        b'Z' => Some(2),
        b'E' => Some(3),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::super::lexer::lex_with;
    use super::*;

    fn run(m: &mut Machine, lines: &[&str]) -> Vec<Step> {
        let mut w = Vec::new();
        lines
            .iter()
            .map(|l| {
                let lx = lex_with(l.as_bytes(), &mut w, m.relative_xyz());
                m.step(&lx, &w)
            })
            .collect()
    }

    #[test]
    fn m83_survives_g90_in_marlin_not_smoothie() {
        let mut m = Machine::new(EModeRule::Marlin, false);
        let s = run(&mut m, &["M83", "G90", "G1 X1 E0.5"]);
        assert!(s[2].e_relative && s[2].extrudes);
        let mut m = Machine::new(EModeRule::Smoothie, false);
        let s = run(&mut m, &["M83", "G90", "G1 X1 E0.5"]);
        assert!(!s[2].e_relative);
    }

    #[test]
    fn absolute_e_deltas_and_resets() {
        let mut m = Machine::new(EModeRule::Marlin, false);
        let s = run(
            &mut m,
            &[
                "M82",
                "G1 X1 E1",
                "G1 X2 E0.5",
                "G92 E0",
                "G1 X3 E0.2",
                "G1 E0.4",
            ],
        );
        assert!(s[1].extrudes);
        assert!(!s[2].extrudes && (s[2].e_delta + 0.5).abs() < 1e-12);
        assert!(s[3].e_reset);
        assert!(s[4].extrudes && (s[4].e_delta - 0.2).abs() < 1e-12);
        assert!(!s[5].extrudes, "E-only moves never count as extrusion");
    }

    #[test]
    fn g10_with_p_or_s_is_a_temperature() {
        let mut m = Machine::new(EModeRule::Marlin, false);
        let s = run(&mut m, &["G10 P0 S200", "G10", "G11"]);
        assert!(!s[0].firmware_retract && s[1].firmware_retract && s[2].firmware_retract);
    }

    #[test]
    fn relative_z_is_not_a_z_word() {
        let mut m = Machine::new(EModeRule::Marlin, false);
        let s = run(&mut m, &["G1 Z1", "G91", "G1 Z0.5", "G90"]);
        assert!(s[0].z_word.is_some() && s[2].z_word.is_none());
        assert!((m.z() - 1.5).abs() < 1e-12);
    }
}
