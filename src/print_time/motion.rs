//! The motion planner a slicer's time estimate runs (PrusaSlicer's
//! `GCodeProcessor`, after Marlin's classic-jerk planner), applied to a
//! contour traced at one speed: each junction's speed is capped so that no
//! axis changes its speed by more than its jerk, every move accelerates and
//! brakes at the machine's acceleration, and a backward and a forward pass
//! make the speeds reachable.

use glam::DVec2;

/// The machine's motion limits for one kind of move.
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Acceleration, mm/s².
    pub acceleration: f64,
    /// Jerk of the X and Y axes, mm/s.
    pub jerk: f64,
    /// The speed a move starts and stops at alone (a travel or a stop
    /// before it), mm/s: `min(v, jerk)`, lower when the extruder's own
    /// jerk binds (its speed `v·e` over its jerk).
    pub safe: f64,
}

/// Speed at the junction of two moves at `v` in directions `d1`, `d2` (unit):
/// the largest speed whose change on each axis is within the jerk (an axis
/// that reverses counts its larger side), and never below the safe speed.
fn junction(d1: DVec2, d2: DVec2, v: f64, l: &Limits) -> f64 {
    let axis = |a: f64, b: f64| {
        let (exit, entry) = (v * a, v * b);
        if exit * entry >= 0.0 {
            (exit - entry).abs()
        } else {
            exit.abs().max(entry.abs())
        }
    };
    let worst = axis(d1.x, d2.x).max(axis(d1.y, d2.y));
    let vj = if worst > l.jerk {
        v * l.jerk / worst
    } else {
        v
    };
    vj.max(l.safe.min(v))
}

/// Time of a move of length `s` from `v0` to `v1` cruising at `v`.
fn trapezoid(s: f64, v0: f64, v1: f64, v: f64, a: f64) -> f64 {
    let up = (v * v - v0 * v0) / (2.0 * a);
    let down = (v * v - v1 * v1) / (2.0 * a);
    if up + down <= s {
        (v - v0) / a + (v - v1) / a + (s - up - down) / v
    } else {
        let peak = (0.5 * (2.0 * a * s + v0 * v0 + v1 * v1))
            .sqrt()
            .max(v0.max(v1));
        (peak - v0) / a + (peak - v1) / a
    }
}

/// Seconds to trace `points` (closed: back to the first) at cruise speed `v`,
/// starting and ending at the safe speed. Points closer than `resolution`
/// to the last kept one are dropped, as a slicer's G-code resolution does.
pub fn polyline_time(points: &[DVec2], closed: bool, v: f64, l: &Limits, resolution: f64) -> f64 {
    let mut pts: Vec<DVec2> = Vec::with_capacity(points.len() + 1);
    for &p in points {
        if pts
            .last()
            .is_none_or(|&q: &DVec2| (p - q).length() >= resolution)
        {
            pts.push(p);
        }
    }
    if closed && pts.len() > 1 {
        pts.push(pts[0]);
    }
    let n = pts.len();
    if n < 2 || v <= 0.0 {
        return 0.0;
    }
    let a = l.acceleration;
    let seg: Vec<(f64, DVec2)> = pts
        .windows(2)
        .map(|w| {
            let d = w[1] - w[0];
            let len = d.length();
            (len, if len > 0.0 { d / len } else { DVec2::X })
        })
        .collect();
    if a <= 0.0 {
        return seg.iter().map(|s| s.0).sum::<f64>() / v;
    }
    let start = l.safe.min(v);
    // Speed at each point: the junction's cap, then reachable both ways.
    let mut at: Vec<f64> = (0..n)
        .map(|i| {
            if i == 0 || i == n - 1 {
                start
            } else {
                junction(seg[i - 1].1, seg[i].1, v, l)
            }
        })
        .collect();
    for i in (0..n - 1).rev() {
        at[i] = at[i].min((at[i + 1] * at[i + 1] + 2.0 * a * seg[i].0).sqrt());
    }
    for i in 0..n - 1 {
        at[i + 1] = at[i + 1].min((at[i] * at[i] + 2.0 * a * seg[i].0).sqrt());
    }
    seg.iter()
        .enumerate()
        .map(|(i, &(s, _))| trapezoid(s, at[i], at[i + 1], v, a))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    const L: Limits = Limits {
        acceleration: 1000.0,
        jerk: 10.0,
        safe: 10.0,
    };

    #[test]
    fn a_square_stops_at_its_corners() {
        let sq = [
            DVec2::new(0.0, 0.0),
            DVec2::new(20.0, 0.0),
            DVec2::new(20.0, 20.0),
            DVec2::new(0.0, 20.0),
        ];
        let t = polyline_time(&sq, true, 50.0, &L, 0.01);
        // Each side: 10 → 50 → 10 mm/s at 1000 mm/s²: 1.2 mm each ramp, 0.04 s each.
        let side = 2.0 * 0.04 + (20.0 - 2.0 * 1.2) / 50.0;
        assert!((t - 4.0 * side).abs() < 1e-9, "{t} vs {}", 4.0 * side);
    }

    #[test]
    fn a_fine_circle_runs_at_full_speed() {
        let n = 720;
        let r = 20.0;
        let pts: Vec<DVec2> = (0..n)
            .map(|i| {
                let a = i as f64 / n as f64 * std::f64::consts::TAU;
                DVec2::new(r * a.cos(), r * a.sin())
            })
            .collect();
        let len = std::f64::consts::TAU * r;
        let t = polyline_time(&pts, true, 50.0, &L, 0.01);
        // Only the start and the stop cost time: 2 × 0.04 s − 2.4 mm at 50 mm/s.
        assert!((t - len / 50.0 - (0.08 - 2.4 / 50.0)).abs() < 1e-3, "{t}");
    }
}
