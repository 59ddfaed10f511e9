//! Integration tests: curve (height curve, edits, gradation, plot).

use std::process::Command;

use proptest::prelude::*;
use varilayer::curve::{grade, layers_from_curve, Edit, HeightCurve};
use varilayer::mesh::write_binary_stl;
use varilayer::numbers::fixed;
use varilayer::recipe::build;
use varilayer::stack::{violations, HeightLimits};
use varilayer::{adaptive_stack, shapes, LayerStack, Metric, Recipe, SliceParams, Surface};

use crate::util;

macro_rules! snap { ($name:expr, $v:expr) => {
    insta::with_settings!({ snapshot_path => concat!(env!("CARGO_MANIFEST_DIR"), "/snapshots"),
                            prepend_module_to_snapshot => false }, { insta::assert_snapshot!($name, $v); })
}; }

const Q05: Metric = Metric::Volumetric { quality: 0.5 };

fn recipe(smoothing: f64, keep_bound: bool, z_step: Option<f64>, edits: Vec<Edit>) -> Recipe {
    Recipe {
        smoothing,
        keep_bound,
        z_step,
        edits,
        ..Recipe::adaptive(Q05, SliceParams::default())
    }
}

#[test]
fn edit_at_10_radius_2_changes_nothing_below_8_or_above_12() {
    let mesh = shapes::sphere(10.0, 48, 64);
    let surface = Surface::new(&mesh);
    let stack = adaptive_stack(&surface, &Q05, &SliceParams::default());
    let base = HeightCurve::from_stack(&stack)
        .unwrap()
        .smoothed(1.5)
        .unwrap();
    let edit = Edit::Quadratic {
        z: 10.0,
        r: 2.0,
        h: 0.1,
    };
    let edited = base.with_edits(&[edit]);
    let mut changed = 0;
    for i in 0..=20_000 {
        let z = 20.0 * i as f64 / 20_000.0;
        if !(8.0..=12.0).contains(&z) {
            assert_eq!(edited.eval(z), base.eval(z), "z = {z}");
        } else if edited.eval(z) != base.eval(z) {
            changed += 1;
        }
    }
    assert!(
        changed > 3_900,
        "the edit must act inside (8, 12): {changed}"
    );
    // Layers below the edit are the same layers, bit for bit.
    let p = SliceParams::default();
    let a = layers_from_curve(&base, surface.height, &p, None);
    let b = layers_from_curve(&edited, surface.height, &p, None);
    let below: Vec<_> = a.tops.iter().take_while(|&&t| t < 8.0).collect();
    assert!(below.len() > 20);
    assert_eq!(&b.tops[..below.len()], &a.tops[..below.len()]);
    // At the centre the layers are the target height.
    let mid = b
        .layers()
        .find(|&(lo, hi)| lo <= 10.0 && hi > 10.0)
        .unwrap();
    assert!((mid.1 - mid.0 - 0.1).abs() < 2e-3, "{mid:?}");
}

#[test]
fn linear_edit_sets_the_range() {
    let surface = Surface::new(&shapes::prism(10.0, 30.0, 32));
    let b = build(
        &surface,
        &recipe(
            0.0,
            false,
            None,
            vec![Edit::Linear {
                from: 20.0,
                to: 25.0,
                h: 0.12,
            }],
        ),
    )
    .unwrap();
    // A prism's wall allows h_max everywhere; inside [20, 25) the layers are 0.12.
    for (lo, hi) in b.stack.layers() {
        let h = hi - lo;
        if lo >= 20.0 && hi < 25.0 {
            assert!((h - 0.12).abs() < 1e-9, "[{lo}, {hi}]");
        } else if hi <= 20.0 && lo > 0.5 {
            assert!((h - 0.3).abs() < 1e-9, "[{lo}, {hi}]");
        }
    }
    assert_eq!(b.stack.top(), surface.height);
}

#[test]
fn smoothing_zero_gives_the_adaptive_stack_back() {
    for mesh in [
        shapes::sphere(10.0, 32, 48),
        shapes::cone(30.0, 15.0, 48),
        shapes::fig6_tower(5.0, 1.0, 48),
    ] {
        let surface = Surface::new(&mesh);
        let p = SliceParams::default();
        let raw = adaptive_stack(&surface, &Q05, &p);
        let c = HeightCurve::from_stack(&raw).unwrap();
        let back = layers_from_curve(&c, surface.height, &p, None);
        assert_eq!(back.len(), raw.len());
        for (a, b) in back.tops.iter().zip(&raw.tops) {
            assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        }
    }
}

#[test]
fn keep_bound_removes_the_violations_smoothing_makes() {
    let surface = Surface::new(&shapes::sphere(10.0, 64, 64));
    let limits = SliceParams::default().limits;
    let smooth = build(&surface, &recipe(3.0, false, None, vec![])).unwrap();
    let kept = build(&surface, &recipe(3.0, true, None, vec![])).unwrap();
    let v_raw = violations(&surface, &smooth.raw, &Q05, &limits);
    let v_smooth = violations(&surface, &smooth.stack, &Q05, &limits);
    let v_kept = violations(&surface, &kept.stack, &Q05, &limits);
    assert_eq!(v_raw.pairs, 0);
    assert!(
        v_smooth.pairs > 0,
        "smoothing a sphere's stack must break the bound somewhere"
    );
    assert_eq!(v_kept.pairs, 0, "{v_kept:?}");
    assert_eq!(kept.stack.top(), surface.height);
}

#[test]
fn recipe_round_trips_through_json_and_rebuilds_the_same_stack() {
    let surface = Surface::new(&shapes::fig6_tower(5.0, 1.0, 48));
    let r = recipe(
        1.5,
        true,
        Some(0.025),
        vec![
            Edit::Quadratic {
                z: 3.0,
                r: 1.5,
                h: 0.25,
            },
            Edit::Linear {
                from: 6.5,
                to: 7.5,
                h: 0.15,
            },
        ],
    );
    let json = serde_json::to_string(&r).unwrap();
    let back: Recipe = serde_json::from_str(&json).unwrap();
    assert_eq!(back, r);
    assert_eq!(
        build(&surface, &back).unwrap().stack,
        build(&surface, &r).unwrap().stack
    );
    // New edits stack on the old ones.
    let mut more = back.clone();
    more.edits.push(Edit::Quadratic {
        z: 5.0,
        r: 0.5,
        h: 0.1,
    });
    let b = build(&surface, &more).unwrap();
    assert_eq!(b.curve.edits().len(), 3);
    assert_ne!(b.stack, build(&surface, &r).unwrap().stack);
}

#[test]
fn keep_bound_holds_on_many_shapes_and_yields_to_edits() {
    let limits = SliceParams::default().limits;
    let shapes = [
        shapes::sphere(8.0, 40, 40),
        shapes::cone(20.0, 12.0, 40),
        shapes::fig6_tower(4.0, 0.8, 40),
        shapes::merge(&[shapes::sphere(5.0, 24, 24), shapes::prism(3.0, 14.0, 24)]),
    ];
    for (i, mesh) in shapes.iter().enumerate() {
        let surface = Surface::new(mesh);
        for (s, step) in [
            (0.7, None),
            (2.5, None),
            (4.0, Some(0.02)),
            (1.0, Some(0.04)),
        ] {
            let b = build(&surface, &recipe(s, true, step, vec![])).unwrap();
            let v = violations(&surface, &b.stack, &Q05, &limits);
            assert_eq!(v.pairs, 0, "shape {i}, S={s}, step {step:?}: {v:?}");
        }
    }
    // Inside an edit's range the user's value wins over the bound.
    let surface = Surface::new(&shapes::sphere(10.0, 48, 48));
    let edit = Edit::Linear {
        from: 1.0,
        to: 3.0,
        h: 0.3,
    };
    let b = build(&surface, &recipe(2.0, true, None, vec![edit])).unwrap();
    let thick = b
        .stack
        .layers()
        .filter(|&(lo, hi)| lo >= 1.0 && hi < 3.0 && (hi - lo - 0.3).abs() < 1e-9)
        .count();
    assert!(thick >= 4, "{thick}");
    assert!(violations(&surface, &b.stack, &Q05, &limits).pairs > 0);
}

#[test]
fn graded_build_is_on_the_grid() {
    let surface = Surface::new(&shapes::sphere(10.0, 32, 48));
    let b = build(&surface, &recipe(2.0, true, Some(0.04), vec![])).unwrap();
    let s = &b.stack;
    assert_eq!(s.top(), 20.0);
    for &t in &s.tops {
        assert!(((t / 0.04).round() * 0.04 - t).abs() < 1e-12, "{t}");
    }
}

fn arb_stack() -> impl Strategy<Value = LayerStack> {
    (prop::collection::vec(0.1f64..=0.3, 1..300), 0.1f64..0.4).prop_map(|(mut h, first)| {
        h.insert(0, first);
        LayerStack::from_heights(&h)
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    #[test]
    fn gradation_properties(
        stack in arb_stack(),
        step in prop::sample::select(vec![0.0025, 0.01, 0.02, 0.025, 0.04, 0.05, 0.08]),
        (min, max) in prop::sample::select(vec![(0.1, 0.3), (0.05, 0.35), (0.07, 0.25), (0.1, 0.2)]),
    ) {
        let limits = HeightLimits { min, max };
        prop_assume!(stack.top() >= stack.tops[0] + 2.0 * max);
        let g = grade(&stack, step, &limits).unwrap();
        let (lo, hi) = varilayer::curve::grade::graded_limits(step, &limits).unwrap();
        prop_assert_eq!(g.top(), stack.top());
        for w in g.tops.windows(2) {
            prop_assert!(w[1] > w[0]);
        }
        for &t in &g.tops[..g.len() - 1] {
            let k = (t / step).round();
            prop_assert_eq!(k * step, t, "top {} off the grid", t);
        }
        let h = g.heights();
        let n = h.len();
        for (i, &x) in h.iter().enumerate().skip(1) {
            let (a, b) = if i == n - 1 { (step.max(min), max) } else { (lo as f64 * step, hi as f64 * step) };
            // With a single multiple inside the limits the top may be out of
            // reach; then only the last layer may miss them.
            if i == n - 1 && lo == hi {
                continue;
            }
            prop_assert!(x >= a - 1e-9 && x <= b + 1e-9, "layer {} of {}: {} not in [{}, {}]", i, n, x, a, b);
        }
        // No accumulation: every original top has a graded top within one
        // graded minimum layer (plus half a step of rounding).
        let reach = lo.max(1) as f64 * step + step / 2.0 + 1e-9;
        for &t in &stack.tops[..stack.len() - 1] {
            let k = g.tops.partition_point(|&x| x < t);
            let d = [k.saturating_sub(1), k.min(g.len() - 1)].iter().map(|&i| (g.tops[i] - t).abs()).fold(f64::INFINITY, f64::min);
            prop_assert!(d <= reach.max(hi as f64 * step), "original top {} is {} from the graded stack", t, d);
        }
    }

    #[test]
    fn curve_layers_stay_in_limits_and_end_at_the_top(
        pts in prop::collection::vec(0.05f64..0.5, 2..40),
        height in 1.0f64..30.0,
        s in 0.0f64..5.0,
    ) {
        let n = pts.len();
        let points: Vec<(f64, f64)> = pts.iter().enumerate().map(|(i, &h)| (height * (i as f64 + 0.5) / n as f64, h)).collect();
        let c = HeightCurve::from_points(&points).unwrap().smoothed(s).unwrap();
        let p = SliceParams::default();
        let stack = layers_from_curve(&c, height, &p, None);
        prop_assert_eq!(stack.top(), height);
        prop_assert_eq!(stack.tops[0], p.first_layer);
        for &h in &stack.heights()[1..] {
            prop_assert!(h >= p.limits.min - 1e-9 && h <= p.limits.max + 1e-9, "{}", h);
        }
    }
}

#[test]
fn cli_layers_with_edits_smoothing_and_grid() {
    let dir = util::tempdir();
    let stl = dir.path().join("sphere.stl");
    std::fs::write(
        &stl,
        write_binary_stl(&shapes::sphere(10.0, 32, 48), "sphere"),
    )
    .unwrap();
    let edits = dir.path().join("edits.json");
    std::fs::write(
        &edits,
        r#"{"edits": [{"kind": "linear", "from": 4, "to": 6, "h": 0.28}]}"#,
    )
    .unwrap();
    let out = util::bin()
        .args([
            "layers",
            "--format",
            "csv",
            "--smooth",
            "2",
            "--keep-bound",
            "--z-steps-per-mm",
            "25",
        ])
        .args(["--edit", "quadratic:z=12.5,r=3,h=0.12", "--edits"])
        .arg(&edits)
        .arg(&stl)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let rows: Vec<(f64, f64)> = text
        .lines()
        .skip(1)
        .map(|l| {
            let (t, h) = l.split_once(',').unwrap();
            (t.parse().unwrap(), h.parse().unwrap())
        })
        .collect();
    assert!((rows.last().unwrap().0 - 20.0).abs() < 1e-9);
    for (t, _) in &rows {
        assert!(((t / 0.04).round() * 0.04 - t).abs() < 1e-9, "{t}");
    }
    let in_linear = rows
        .iter()
        .filter(|(t, h)| *t > 4.4 && *t < 5.6 && (h - 0.28).abs() < 1e-9)
        .count();
    assert!(in_linear >= 3, "{text}");
    let at_quadratic = rows.iter().find(|(t, _)| *t >= 12.5).unwrap();
    assert!((at_quadratic.1 - 0.12).abs() < 0.0401, "{at_quadratic:?}");
}

#[test]
fn cli_bad_edits_are_one_line_errors() {
    let dir = util::tempdir();
    let stl = dir.path().join("cube.stl");
    std::fs::write(
        &stl,
        write_binary_stl(&shapes::cuboid(5.0, 5.0, 5.0), "cube"),
    )
    .unwrap();
    let bad = dir.path().join("bad.json");
    std::fs::write(
        &bad,
        "[{\"kind\": \"quadratic\", \"z\": 1, \"r\": -2, \"h\": 0.1}]",
    )
    .unwrap();
    for (args, want) in [
        (vec!["--edit", "quadratic:z=1,r=2"], "missing key `h`"),
        (vec!["--edits", bad.to_str().unwrap()], "bad.json: edit 1"),
        (vec!["--z-step", "0.5"], "no multiple of the Z step"),
        (vec!["--smooth=-1"], "--smooth"),
        (vec!["--keep-bound", "--uniform", "0.2"], "--keep-bound"),
    ] {
        let out = util::bin()
            .arg("layers")
            .args(&args)
            .arg(&stl)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8(out.stderr).unwrap();
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(err.trim_end().lines().count() <= 3, "{err}");
    }
}

/// The SVG's element skeleton: one line per element kind and class, with
/// counts, in document order of first appearance.
fn svg_structure(svg: &str) -> String {
    let tag = regex::Regex::new(r#"<([a-z]+)([^>]*?)(/?)>"#).unwrap();
    let class = regex::Regex::new(r#"(?:class|id)="([^"]+)""#).unwrap();
    let mut order: Vec<String> = Vec::new();
    let mut counts = std::collections::HashMap::new();
    for c in tag.captures_iter(svg) {
        let name = &c[1];
        let attrs = &c[2];
        let label = class
            .captures_iter(attrs)
            .map(|m| m[1].to_string())
            .collect::<Vec<_>>()
            .join(" ");
        let key = if label.is_empty() {
            name.to_string()
        } else {
            format!("{name}.{label}")
        };
        if !counts.contains_key(&key) {
            order.push(key.clone());
        }
        *counts.entry(key).or_insert(0) += 1;
    }
    order
        .iter()
        .map(|k| format!("{k} × {}\n", counts[k]))
        .collect()
}

#[test]
fn plot_renders_and_has_the_fig9_structure() {
    let dir = util::tempdir();
    let stl = dir.path().join("tower.stl");
    std::fs::write(
        &stl,
        write_binary_stl(&shapes::fig6_tower(5.0, 1.0, 48), "tower"),
    )
    .unwrap();
    let svg_path = dir.path().join("profile.svg");
    let out = util::bin()
        .args(["plot", "-o"])
        .arg(&svg_path)
        .args([
            "--edit",
            "quadratic:z=3,r=1.5,h=0.25",
            "--edit",
            "linear:from=6.5,to=7.5,h=0.15",
        ])
        .arg(&stl)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let svg = std::fs::read_to_string(&svg_path).unwrap();
    for needed in [
        "layer height (mm)",
        "z (mm)",
        "class=\"curve\"",
        "class=\"silhouette\"",
        "quadratic:z=3,r=1.5,h=0.25",
    ] {
        assert!(svg.contains(needed), "missing {needed}");
    }
    // One line per layer.
    let layers = util::bin()
        .args(["layers", "--format", "csv"])
        .args([
            "--edit",
            "quadratic:z=3,r=1.5,h=0.25",
            "--edit",
            "linear:from=6.5,to=7.5,h=0.15",
        ])
        .arg(&stl)
        .output()
        .unwrap();
    let n = String::from_utf8(layers.stdout).unwrap().lines().count() - 1;
    assert_eq!(svg.matches("class=\"layer\"").count(), n);
    snap!("curve_plot_structure", svg_structure(&svg));

    let Ok(rsvg) = Command::new("rsvg-convert").arg("--version").output() else {
        eprintln!("skipping the render check: rsvg-convert (Debian librsvg2-bin) is not installed");
        return;
    };
    assert!(rsvg.status.success());
    let png = dir.path().join("profile.png");
    let r = Command::new("rsvg-convert")
        .arg("-o")
        .arg(&png)
        .arg(&svg_path)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    assert_eq!((w, h), (640, 800));
}

#[test]
fn plot_output_error_names_the_file() {
    let dir = util::tempdir();
    let stl = dir.path().join("cube.stl");
    std::fs::write(
        &stl,
        write_binary_stl(&shapes::cuboid(5.0, 5.0, 5.0), "cube"),
    )
    .unwrap();
    let target = dir.path().join("no/such/dir/p.svg");
    let out = util::bin()
        .args(["plot", "-o"])
        .arg(&target)
        .arg(&stl)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("p.svg"), "{err}");
}

/// The closing numbers for 3DBenchy (Q 0.5, 0.1–0.3 mm, first layer
/// 0.2): printed with `--nocapture`; asserts the figures budget and smoothing promise.
#[test]
fn benchy_numbers() {
    let Some(mesh) = crate::util::benchy() else {
        return;
    };
    let surface = Surface::new(&mesh);
    assert!(surface.facets.len() > 200_000);
    // The mean volumetric error (area-weighted eq. 3) is the report's exact one.
    let errors = varilayer::report::ErrorSurface::new(&mesh);
    let limits = SliceParams::default().limits;
    let mut report = String::new();
    let mut row = |name: &str, s: &LayerStack| {
        let v = violations(&surface, s, &Q05, &limits);
        report.push_str(&format!(
            "{name:<34} {:>5} layers {:>7} violations (worst {}×)  mean Δ {} mm\n",
            s.len(),
            v.pairs,
            fixed(v.worst_ratio, 3),
            fixed(errors.mean_error(s).unwrap(), 5)
        ));
        v
    };
    let raw = build(&surface, &recipe(0.0, false, None, vec![])).unwrap();
    assert_eq!(row("raw", &raw.stack).pairs, 0);
    for s in [1.0, 2.0, 5.0] {
        let sm = build(&surface, &recipe(s, false, None, vec![])).unwrap();
        row(&format!("smoothed S={s}"), &sm.stack);
        let kb = build(&surface, &recipe(s, true, None, vec![])).unwrap();
        let v = row(&format!("smoothed S={s} keep-bound"), &kb.stack);
        assert_eq!(
            v.pairs, 0,
            "keep-the-bound must put no facet-layer pair over the bound"
        );
        let g = build(&surface, &recipe(s, true, Some(0.04), vec![])).unwrap();
        let v = row(&format!("smoothed S={s} keep-bound graded .04"), &g.stack);
        assert_eq!(
            v.pairs, 0,
            "keep-the-bound gradation rounds tops down where needed"
        );
    }
    let g = build(&surface, &recipe(0.0, false, Some(0.04), vec![])).unwrap();
    row("raw graded .04", &g.stack);
    let g = build(&surface, &recipe(2.0, false, Some(0.04), vec![])).unwrap();
    row("smoothed S=2 graded .04", &g.stack);
    eprintln!("3DBenchy, Q 0.5, 0.1-0.3 mm, first 0.2:\n{report}");
}
