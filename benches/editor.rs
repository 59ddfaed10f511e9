//! Benchmarks (divan): `cargo bench --bench editor`.
//!
//! The layer editor's request handler on 3DBenchy (225k facets), as the page
//! calls it: `POST /api/stack` with a recipe, answered with the layers, the
//! curve samples and the report's figures as JSON. Targets: ≤ 16 ms for a
//! curve edit (one frame), ≤ 50 ms for a new Q (the sweep reruns).

#[path = "../tests/benchy_mesh.rs"]
mod benchy_mesh;

use std::sync::OnceLock;

use divan::{black_box, Bencher};
use serde_json::json;
use varilayer::editor::http::Request;
use varilayer::editor::Editor;

fn main() {
    divan::main();
}

/// The session on Benchy (mesh analyses cached, as after `varilayer edit`).
fn editor() -> Option<&'static Editor> {
    static ED: OnceLock<Option<Editor>> = OnceLock::new();
    ED.get_or_init(|| {
        let path = benchy_mesh::benchy_path()?;
        Some(Editor::open(&path, "bench".into()).expect("Benchy opens"))
    })
    .as_ref()
}

fn stack_request(quality: f64, edit_h: f64) -> Request {
    let recipe = json!({
        "metric": {"metric": "volumetric", "quality": quality},
        "uniform": null,
        "params": {"limits": {"min": 0.07, "max": 0.3}, "first_layer": 0.2},
        "smoothing": 0.0, "keep_bound": false, "z_step": null,
        "edits": [{"kind": "quadratic", "z": 42.0, "r": 3.0, "h": edit_h},
                  {"kind": "linear", "from": 2.0, "to": 8.0, "h": 0.25}]
    });
    Request {
        method: "POST".into(),
        path: "/api/stack".into(),
        body: json!({"object": 1, "recipe": recipe})
            .to_string()
            .into_bytes(),
        ..Request::default()
    }
}

/// Times the handler on requests taken in turn.
fn bench_requests(b: Bencher, reqs: Vec<Request>) {
    let Some(ed) = editor() else { return };
    let mut i = 0;
    b.bench_local(|| {
        i = (i + 1) % reqs.len();
        let r = ed.respond(black_box(&reqs[i]));
        assert_eq!(r.status, 200);
        r
    });
}

/// A drag step: the same Q, the dragged edit's height changes.
#[divan::bench]
fn stack_request_curve_edit(b: Bencher) {
    bench_requests(
        b,
        (0..16)
            .map(|i| stack_request(0.5, 0.1 + 0.01 * i as f64))
            .collect(),
    );
}

/// A slider step: a new Q with the same edits.
#[divan::bench]
fn stack_request_new_q(b: Bencher) {
    bench_requests(
        b,
        (0..16)
            .map(|i| stack_request(0.3 + 0.025 * i as f64, 0.1))
            .collect(),
    );
}
