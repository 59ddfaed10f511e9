//! Printing numbers for G-code, 3MF profiles and tables: fixed decimals that
//! carry the needed precision, never a shortest-round-trip `0.30000000000000004`.
//!
//! ```
//! use varilayer::numbers::{fixed, trimmed};
//! assert_eq!(fixed(0.1 + 0.2, 3), "0.300");
//! assert_eq!(trimmed(0.1 + 0.2, 6), "0.3");
//! ```

/// Formats `x` with exactly `decimals` digits after the point; `-0.000` prints
/// as `0.000`.
pub fn fixed(x: f64, decimals: usize) -> String {
    let s = format!("{x:.decimals$}");
    if s.starts_with('-') && s[1..].bytes().all(|b| b == b'0' || b == b'.') {
        s[1..].to_string()
    } else {
        s
    }
}

/// Formats with up to `decimals` digits, dropping trailing zeros (and the
/// point), as slicers write their comments (`;Z:0.2`, `;HEIGHT:0.15`).
pub fn trimmed(x: f64, decimals: usize) -> String {
    let s = fixed(x, decimals);
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// The number of decimals that represents every multiple of `step` exactly:
/// 0.04 → 2, 0.0025 → 4, 0.001 → 3 (at most 9).
pub fn decimals_for_step(step: f64) -> usize {
    (0..=9)
        .find(|&d| {
            let scaled = step * 10f64.powi(d as i32);
            (scaled - scaled.round()).abs() < 1e-6 * scaled.max(1.0)
        })
        .unwrap_or(9)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_float_noise() {
        assert_eq!(fixed(0.1 + 0.2, 3), "0.300");
        assert_eq!(trimmed(0.1 + 0.2, 6), "0.3");
        assert_eq!(fixed(-0.0000001, 3), "0.000");
        assert_eq!(trimmed(2.0, 3), "2");
    }

    #[test]
    fn step_decimals() {
        assert_eq!(decimals_for_step(0.04), 2);
        assert_eq!(decimals_for_step(0.0025), 4);
        assert_eq!(decimals_for_step(0.001), 3);
        assert_eq!(decimals_for_step(1.0 / 400.0), 4);
        assert_eq!(decimals_for_step(0.1), 1);
    }
}
