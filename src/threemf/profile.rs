//! Layer-height profiles: the `object_id=N|z0;h0;z1;h1;…` text that
//! PrusaSlicer, SuperSlicer, OrcaSlicer and BambuStudio store in a 3MF, and the
//! encoding of a [`LayerStack`] as a profile the slicer turns back into exactly
//! the same layers.
//!
//! How the slicers turn a profile into layers (`generate_object_layers` in
//! their `Slicing.cpp`): after the fixed first layer, each next layer's height
//! is the profile's piecewise-linear h(z) evaluated at `print_z + h_min/2`
//! (the layer bottom plus half the slicer's minimum layer height); layers stop
//! once the next layer's mid-plane would reach the object top. So a stack is
//! written as a step function: every layer `[b, t]` of height `h` contributes
//! the points `(b, h)` and `(t, h)`; at a layer boundary two points share one z
//! (a step), and the lookup at `b + h_min/2` always lands inside the layer's
//! own flat segment. Runs of equal heights share one segment. All z are
//! rounded to the 6 decimals of the slicers' `%f` first and each height is the
//! difference of two rounded tops, so the slicer's running sum of heights
//! reproduces the rounded tops.

use crate::numbers::fixed;
use crate::stack::LayerStack;

/// One line of a profile file.
#[derive(Clone, Debug, PartialEq)]
pub struct ProfileLine {
    /// The 1-based index of the object in the slicer's object list.
    pub object_id: usize,
    /// `(z, h)` pairs, z from 0 at the object's bottom to its top.
    pub points: Vec<(f64, f64)>,
}

/// A malformed profile line: the 1-based line and what is wrong.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ProfileParseError {
    /// 1-based line.
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

/// Parses a profile file. Checks what the slicers check (`|` and `=`
/// structure, id ≠ 0, no duplicate id, an even number of more than 4 values)
/// and, stricter than their `atof`, that every value is a finite number and z
/// does not decrease, so a damaged profile is reported instead of silently
/// misread.
pub fn parse_profile_text(text: &str) -> Result<Vec<ProfileLine>, ProfileParseError> {
    let mut out: Vec<ProfileLine> = Vec::new();
    let body = text.strip_suffix('\n').unwrap_or(text);
    if body.trim().is_empty() {
        return Ok(out);
    }
    for (i, raw) in body.split('\n').enumerate() {
        let line = i + 1;
        let err = |message: String| ProfileParseError { line, message };
        let l = raw.trim_end_matches('\r');
        let (head, values) = l
            .split_once('|')
            .filter(|(_, v)| !v.contains('|'))
            .ok_or_else(|| err("expected `object_id=N|z;h;…` with exactly one `|`".into()))?;
        let id_text = head
            .strip_prefix("object_id=")
            .ok_or_else(|| err(format!("expected `object_id=N` before `|`, found `{head}`")))?;
        let object_id: usize = id_text
            .trim()
            .parse()
            .ok()
            .filter(|&n| n > 0)
            .ok_or_else(|| err(format!("object id `{id_text}` is not a positive integer")))?;
        if out.iter().any(|p| p.object_id == object_id) {
            return Err(err(format!(
                "a second profile for object {object_id}; the slicer ignores it"
            )));
        }
        let nums: Vec<f64> = values
            .split(';')
            .enumerate()
            .map(|(k, v)| {
                v.trim()
                    .parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| err(format!("value {} `{v}` is not a number", k + 1)))
            })
            .collect::<Result<_, _>>()?;
        if nums.len() <= 4 || !nums.len().is_multiple_of(2) {
            return Err(err(format!(
                "{} values; the slicers need an even number of more than 4 (z;h pairs) and drop this line",
                nums.len()
            )));
        }
        let points: Vec<(f64, f64)> = nums.chunks(2).map(|c| (c[0], c[1])).collect();
        if let Some(k) = points.windows(2).position(|w| w[1].0 < w[0].0) {
            return Err(err(format!(
                "z decreases from {} to {} at pair {}",
                points[k].0,
                points[k + 1].0,
                k + 2
            )));
        }
        out.push(ProfileLine { object_id, points });
    }
    Ok(out)
}

/// Formats profile lines the way the slicers write them: `%f` (6 decimals),
/// one line per object, each ending in `\n`, ordered by object id.
pub fn format_profile_text(lines: &[ProfileLine]) -> String {
    let mut sorted: Vec<&ProfileLine> = lines.iter().collect();
    sorted.sort_by_key(|l| l.object_id);
    let mut s = String::new();
    for l in sorted {
        s.push_str(&format!("object_id={}|", l.object_id));
        for (k, (z, h)) in l.points.iter().enumerate() {
            if k > 0 {
                s.push(';');
            }
            s.push_str(&fixed(*z, 6));
            s.push(';');
            s.push_str(&fixed(*h, 6));
        }
        s.push('\n');
    }
    s
}

fn round6(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}

/// Encodes a stack as profile points that make the slicers reproduce its
/// layers exactly (see the module docs): a step function with one flat segment
/// per run of equal heights, z and h rounded to the 6 decimals the file keeps.
/// The last point sits at the stack's top, which the slicer requires to match
/// the object height within 1e-3 mm. Always at least 3 points, because the
/// loaders drop profiles of 4 or fewer values.
pub fn profile_from_stack(stack: &LayerStack) -> Vec<(f64, f64)> {
    let tops: Vec<f64> = stack.tops.iter().map(|&t| round6(t)).collect();
    let mut pts: Vec<(f64, f64)> = Vec::with_capacity(2 * tops.len());
    let mut bottom = 0.0;
    for &top in &tops {
        let h = round6(top - bottom);
        match pts.last_mut() {
            // Extend the previous segment when the height repeats.
            Some(last) if last.1 == h && last.0 == bottom => last.0 = top,
            _ => {
                pts.push((bottom, h));
                pts.push((top, h));
            }
        }
        bottom = top;
    }
    if pts.len() == 2 {
        let (z, h) = pts[1];
        pts.insert(1, (round6(z / 2.0), h));
    }
    pts
}

/// What the slicer's profile-to-layers step needs to know about the object.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SlicerModel {
    /// The fixed first layer, if the slicer fixes one (no raft): the slicer
    /// prints it at this height whatever the profile says.
    pub first_layer: Option<f64>,
    /// The slicer's minimum layer height (sets where it samples the profile).
    pub min_layer_height: f64,
    /// The object height as the slicer measures it.
    pub object_height: f64,
}

/// The layer tops a slicer makes from a profile: an independent model of the
/// behaviour described in the module docs, used to check an encoding before it
/// is written and in tests.
pub fn slicer_layers(profile: &[(f64, f64)], m: &SlicerModel) -> Vec<f64> {
    let mut tops = Vec::new();
    let mut print_z = 0.0;
    if let Some(f) = m.first_layer {
        print_z = f;
        tops.push(f);
    }
    if profile.is_empty() {
        return tops;
    }
    let mut seg = 0usize;
    let mut sample = print_z + 0.5 * m.min_layer_height;
    while sample < m.object_height {
        // The last point at or below the sample (a step's upper point wins).
        while seg + 1 < profile.len() && sample >= profile[seg + 1].0 {
            seg += 1;
        }
        let (z1, h1) = profile[seg];
        let h = match profile.get(seg + 1) {
            Some(&(z2, h2)) if z2 > z1 => h1 + (h2 - h1) * (sample - z1) / (z2 - z1),
            _ => h1,
        };
        if print_z + 0.5 * h >= m.object_height || h <= 0.0 {
            break;
        }
        print_z += h;
        tops.push(print_z);
        sample = print_z + 0.5 * m.min_layer_height;
    }
    tops
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(stack: &LayerStack, min: f64) -> SlicerModel {
        SlicerModel {
            first_layer: Some(stack.tops[0]),
            min_layer_height: min,
            object_height: stack.top(),
        }
    }

    #[test]
    fn text_round_trip() {
        let lines = vec![ProfileLine {
            object_id: 2,
            points: vec![(0.0, 0.2), (0.2, 0.2), (0.2, 0.15), (20.0, 0.15)],
        }];
        let t = format_profile_text(&lines);
        assert_eq!(
            t,
            "object_id=2|0.000000;0.200000;0.200000;0.200000;0.200000;0.150000;20.000000;0.150000\n"
        );
        assert_eq!(parse_profile_text(&t).unwrap(), lines);
    }

    #[test]
    fn rejects_what_slicers_drop() {
        for (text, what) in [
            ("object_id=1|0;0.2;10;0.2\n", "values"),
            ("object_id=0|0;0.2;1;0.2;10;0.2\n", "positive"),
            ("object_id=1|0;0.2;1;0.2;10\n", "values"),
            ("object_id=1;0;0.2;1;0.2;10;0.2\n", "|"),
            ("object_id=1|0;0.2;x;0.2;10;0.2\n", "not a number"),
            ("object_id=1|0;0.2;5;0.2;4;0.2\n", "decreases"),
            (
                "object_id=1|0;0.2;1;0.2;10;0.2\nobject_id=1|0;0.2;1;0.2;10;0.2\n",
                "second",
            ),
        ] {
            let e = parse_profile_text(text).unwrap_err();
            assert!(e.message.contains(what), "{text:?}: {}", e.message);
        }
        assert_eq!(
            parse_profile_text("object_id=1|0;0.2;1;0.2;10;0.2\nobject_id=1|")
                .unwrap_err()
                .line,
            2
        );
        assert!(parse_profile_text("").unwrap().is_empty());
    }

    #[test]
    fn uniform_runs_share_a_segment() {
        let s = LayerStack::from_heights(&[0.2, 0.1, 0.1, 0.1, 0.3, 0.3]);
        let p = profile_from_stack(&s);
        assert_eq!(p.len(), 6, "{p:?}");
        assert_eq!(slicer_layers(&p, &model(&s, 0.07)).len(), s.len());
    }

    #[test]
    fn single_layer_is_padded() {
        let s = LayerStack::from_tops(vec![0.25]);
        let p = profile_from_stack(&s);
        assert_eq!(p.len(), 3);
        let text = format_profile_text(&[ProfileLine {
            object_id: 1,
            points: p,
        }]);
        assert!(parse_profile_text(&text).is_ok());
    }

    #[test]
    fn slicer_reproduces_an_adaptive_stack() {
        use crate::shapes;
        use crate::stack::{adaptive_stack, Metric, SliceParams, Surface};
        let mesh = shapes::sphere(15.0, 48, 48);
        let mut m = mesh.clone();
        m.drop_to_bed();
        let st = adaptive_stack(
            &Surface::new(&m),
            &Metric::Volumetric { quality: 0.3 },
            &SliceParams::default(),
        );
        let p = profile_from_stack(&st);
        let text = format_profile_text(&[ProfileLine {
            object_id: 1,
            points: p,
        }]);
        let parsed = &parse_profile_text(&text).unwrap()[0].points;
        let got = slicer_layers(parsed, &model(&st, 0.07));
        assert_eq!(got.len(), st.len());
        for (a, b) in got.iter().zip(&st.tops) {
            assert!((a - b).abs() < 2e-6, "{a} vs {b}");
        }
    }

    proptest::proptest! {
        #[test]
        fn any_stack_round_trips(heights in proptest::collection::vec(0.05f64..0.4, 1..200), min in 0.02f64..0.1) {
            // Every layer at least the slicer's min: the condition apply checks.
            let hs: Vec<f64> = heights.iter().map(|h| h.max(min)).collect();
            let st = LayerStack::from_heights(&hs);
            let p = profile_from_stack(&st);
            let text = format_profile_text(&[ProfileLine { object_id: 1, points: p }]);
            let parsed = &parse_profile_text(&text).unwrap()[0].points;
            let got = slicer_layers(parsed, &model(&st, min));
            proptest::prop_assert_eq!(got.len(), st.len());
            for (a, b) in got.iter().zip(&st.tops) {
                proptest::prop_assert!((a - b).abs() < 1e-5, "{} vs {}", a, b);
            }
        }
    }
}
