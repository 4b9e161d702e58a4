//! The viewer layout (blueprint) in `run.rrd`, read back with rerun-sdk 0.36.3 through
//! `scripts/read_recording.py blueprint` (the blueprint stores with
//! `rerun.experimental.RrdReader`, their activation order with `rerun rrd print`): the views
//! docs/recordings.md ("Blueprint") promises, each over entities the recording has. The
//! recordings tests call it on their runs, so it trains nothing of its own.

use serde_json::Value;
use std::collections::BTreeSet;

/// What the layout the viewer opens must show.
pub struct Expected<'a> {
    /// τ, the prototype losses, the event log.
    pub prototypes: bool,
    /// The image grid's prototypes, in order (empty: no grid).
    pub images: &'a [usize],
    /// Layouts sent (one at the start, one more at the end when there is an image grid).
    pub activations: usize,
}

/// A view of the layout: (class, name, origin, the entities it shows).
type View = (String, String, String, Vec<String>);

fn text(v: &Value) -> String {
    v.as_str().unwrap_or_default().to_string()
}

/// The entities a view shows: its `+ /path` queries, or its origin for `$origin/**`.
fn view_entities(node: &Value) -> Vec<String> {
    let origin = text(&node["origin"]);
    let queries = node["contents"].as_array().unwrap();
    queries
        .iter()
        .map(|q| {
            let q = text(q);
            if q == "$origin/**" {
                origin.clone()
            } else {
                q.strip_prefix("+ ").unwrap_or_else(|| panic!("an include query expected: {q}")).to_string()
            }
        })
        .collect()
}

fn views(node: &Value, out: &mut Vec<View>) {
    if let Some(children) = node.get("container").and(node["contents"].as_array()) {
        for c in children {
            views(c, out);
        }
    } else {
        let class = text(&node["view"]);
        out.push((class, text(&node["name"]), text(&node["origin"]), view_entities(node)));
    }
}

/// The views of class `class` under `node`.
fn nodes_of<'a>(node: &'a Value, class: &str, out: &mut Vec<&'a Value>) {
    match node["contents"].as_array() {
        Some(children) if node.get("container").is_some() => {
            children.iter().for_each(|c| nodes_of(c, class, out));
        }
        _ if node["view"] == class => out.push(node),
        _ => {}
    }
}

/// The containers of kind `kind` under `node`.
fn containers<'a>(node: &'a Value, kind: &str, out: &mut Vec<&'a Value>) {
    if node.get("container").is_some() {
        if node["container"] == kind {
            out.push(node);
        }
        for c in node["contents"].as_array().unwrap() {
            containers(c, kind, out);
        }
    }
}

/// Checks the layout the viewer opens (the last one made active) against `expected`; with
/// `rrd` (the file as `read_recording.py rrd` reads it), also that every entity a view shows
/// is in the recording.
pub fn check(blueprint: &Value, rrd: Option<&Value>, expected: &Expected) {
    assert!(blueprint["error"].is_null(), "{}", blueprint["error"]);
    let activations = blueprint["activations"].as_array().unwrap();
    assert_eq!(activations.len(), expected.activations, "{activations:?}");
    assert!(activations.iter().all(|a| a["make_active"] == true && a["make_default"] == true));
    let active = activations.last().unwrap()["blueprint"].as_str().unwrap();
    let layout = &blueprint["blueprints"][active];
    assert_eq!(layout["application_id"], "protosac", "{layout}");
    // Only our views, on the env-step timeline.
    assert_eq!(layout["auto_views"], false);
    assert_eq!(layout["auto_layout"], false);
    assert_eq!(layout["timeline"], "step");

    let mut all = Vec::new();
    views(&layout["root"], &mut all);
    let of_class = |class: &str| -> Vec<&View> { all.iter().filter(|v| v.0 == class).collect() };
    // Time series over the whole run (unbounded both ends), not the viewer's default of the
    // cursor ± 1000 steps on longer timelines.
    let mut series = Vec::new();
    nodes_of(&layout["root"], "TimeSeries", &mut series);
    assert!(!series.is_empty());
    for s in &series {
        assert_eq!(s["time_range"], serde_json::json!({"start": null, "end": null}), "{s}");
    }
    let plotted: BTreeSet<&str> =
        of_class("TimeSeries").iter().flat_map(|v| v.3.iter().map(String::as_str)).collect();
    let mut curves = vec!["return", "critic_loss", "actor_loss", "alpha"];
    let losses = ["tau_loss", "orth_loss", "ent_loss"];
    if expected.prototypes {
        curves.extend(losses);
    } else {
        assert!(losses.iter().all(|l| !plotted.iter().any(|p| p.ends_with(l))), "{plotted:?}");
    }
    for c in curves {
        let path =
            if c == "return" { "/train/episode/return".to_string() } else { format!("/train/update/{c}") };
        assert!(plotted.contains(path.as_str()), "no time series of {path}: {plotted:?}");
    }
    let bars = of_class("BarChart");
    let logs = of_class("TextLog");
    let images = of_class("2D");
    if expected.prototypes {
        assert!(bars.len() == 1 && bars[0].3 == ["/prototypes/tau"], "{bars:?}");
        assert!(logs.len() == 1 && logs[0].3 == ["/prototypes/events"], "{logs:?}");
    } else {
        assert!(bars.is_empty() && logs.is_empty(), "{all:?}");
    }
    // The image grid: one 2D view per prototype, origin its source-state image, in τ order.
    let origins: Vec<String> = images.iter().map(|v| v.2.clone()).collect();
    let want: Vec<String> = expected.images.iter().map(|i| format!("/prototypes/{i}/state")).collect();
    assert_eq!(origins, want);
    let mut grids = Vec::new();
    containers(&layout["root"], "Grid", &mut grids);
    if !want.is_empty() {
        let grid = grids.iter().find(|g| g["contents"][0]["view"] == "2D").expect("an image grid");
        assert_eq!(grid["contents"].as_array().unwrap().len(), want.len(), "{grid}");
        assert!(grid["grid_columns"].as_u64().unwrap() >= 1);
    }
    if let Some(rrd) = rrd {
        for (class, name, _, entities) in &all {
            for e in entities {
                assert!(rrd["entities"].get(e).is_some(), "view {name} ({class}) shows {e}, not recorded");
            }
        }
    }
}
