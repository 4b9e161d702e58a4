//! The Rerun viewer layout (a blueprint) written into each `run.rrd`, so `rerun run.rrd` opens
//! ready to read instead of the viewer's heuristic layout over every entity: the training
//! curves, τ as a bar chart, a grid of the highest-τ prototypes' source images and the
//! prototype event log. What each view shows and when the sink sends it: docs/recordings.md,
//! "Blueprint".
//!
//! Built from the blueprint archetypes (containers, views, their properties) on a blueprint
//! stream of its own, as the SDKs' blueprint APIs do, rather than with `rerun::blueprint`:
//! the Rust API (0.36) cannot set a view's properties, and a time series view needs one, its
//! time axis over the whole run. Without it the viewer shows a sequence timeline longer than
//! 2000 steps as the cursor ± 1000 steps (`re_view_time_series` fallbacks), a sliver of a
//! training run.

use super::rerun_sink::entity;
use super::RecordError;
use rerun::blueprint::components::{
    AutoLayout, AutoViews, ColumnShare, ContainerKind, GridColumns, IncludedContent, PanelState, PlayState,
    QueryExpression, RootContainer, RowShare, TimelineName, ViewClass,
};
use rerun::datatypes::{TimeRange, Uuid};
use rerun::external::re_log_types::BlueprintActivationCommand;
use rerun::external::re_sdk_types::blueprint::archetypes::{
    ContainerBlueprint, PanelBlueprint, TimeAxis, TimePanelBlueprint, ViewBlueprint, ViewContents,
    ViewportBlueprint,
};
use rerun::{RecordingStream, RecordingStreamBuilder};
use std::collections::BTreeSet;

/// Source images in the grid at most. The paper finds that the few prototypes with the highest
/// τ explain the agent (sec. 5, "Sensitivity Analysis": 5 suffice on Pendulum, 10 on
/// LunarLander); 9 fill a 3 × 3 grid.
pub const TOP_PROTOTYPE_IMAGES: usize = 9;

/// Columns of the training-curve grid.
const CURVE_GRID_COLUMNS: u32 = 2;

/// Width shares of the two columns: training curves, prototypes (or the run's description).
const CURVES_SHARE: f32 = 3.0;
const SIDE_SHARE: f32 = 2.0;

/// Height shares in the prototype column: τ bar chart, image grid, event log.
const PROTOTYPE_ROW_SHARES: [f32; 3] = [1.0, 2.0, 1.0];

/// The viewer's view classes used here.
const TIME_SERIES: &str = "TimeSeries";
const BAR_CHART: &str = "BarChart";
const SPATIAL_2D: &str = "2D";
const TEXT_LOG: &str = "TextLog";
const TEXT_DOCUMENT: &str = "TextDocument";

/// What the layout shows.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Layout {
    /// An actor with prototypes: τ, L_τ / L_orth / L_ent and the prototype event log.
    pub prototypes: bool,
    /// Prototypes whose source images fill the grid, in this order (empty: no grid).
    pub images: Vec<usize>,
}

/// A container or a view of the layout.
#[derive(Clone, Debug, PartialEq)]
enum Node {
    View {
        class: &'static str,
        name: String,
        /// The space origin (`/` unless the view is over one entity's subtree).
        origin: String,
        /// Entity queries, `+ /path` or `$origin/**`.
        contents: Vec<String>,
    },
    Container {
        kind: ContainerKind,
        name: Option<String>,
        /// Column shares of a horizontal container, row shares of a vertical one.
        shares: Vec<f32>,
        grid_columns: Option<u32>,
        children: Vec<Node>,
    },
}

impl Node {
    /// A view of the given entities.
    fn view(class: &'static str, name: &str, entities: &[&str]) -> Node {
        let contents = entities.iter().map(|e| format!("+ /{e}")).collect();
        Node::View { class, name: name.into(), origin: "/".into(), contents }
    }

    fn container(kind: ContainerKind, name: Option<String>, children: Vec<Node>) -> Node {
        Node::Container { kind, name, shares: Vec::new(), grid_columns: None, children }
    }

    fn with_shares(mut self, new: Vec<f32>) -> Node {
        if let Node::Container { shares, .. } = &mut self {
            *shares = new;
        }
        self
    }

    fn with_grid_columns(mut self, n: u32) -> Node {
        if let Node::Container { grid_columns, .. } = &mut self {
            *grid_columns = Some(n);
        }
        self
    }
}

/// The `TOP_PROTOTYPE_IMAGES` prototypes with the highest τ (the earlier index on a tie) among
/// those with a recorded source image, highest first. A NaN τ ranks last.
pub fn top_by_tau(tau: &[f32], with_image: &BTreeSet<usize>) -> Vec<usize> {
    let mut ranked: Vec<usize> = (0..tau.len()).filter(|i| with_image.contains(i)).collect();
    let key = |i: usize| if tau[i].is_nan() { f32::NEG_INFINITY } else { tau[i] };
    // A stable sort keeps the earlier index first among equal τ.
    ranked.sort_by(|&a, &b| key(b).total_cmp(&key(a)));
    ranked.truncate(TOP_PROTOTYPE_IMAGES);
    ranked
}

/// The training curves: return, losses, α, entropy, episode length, and for prototype actors
/// the τ / orthogonality / entropy terms (eq. 13–15).
fn training_curves(prototypes: bool) -> Node {
    let mut views = vec![
        Node::view(TIME_SERIES, "Return", &[entity::EPISODE_RETURN, entity::EVAL_MEAN_RETURN]),
        Node::view(TIME_SERIES, "Losses", &[entity::CRITIC_LOSS, entity::ACTOR_LOSS]),
        Node::view(TIME_SERIES, "α", &[entity::ALPHA]),
        Node::view(TIME_SERIES, "Entropy −mean log π", &[entity::ENTROPY]),
    ];
    if prototypes {
        views.push(Node::view(
            TIME_SERIES,
            "L_τ, L_orth, L_ent (eq. 13–15)",
            &[entity::TAU_LOSS, entity::ORTH_LOSS, entity::ENT_LOSS],
        ));
    }
    views.push(Node::view(
        TIME_SERIES,
        "Episode length",
        &[entity::EPISODE_LENGTH, entity::EVAL_MEAN_LENGTH],
    ));
    Node::container(ContainerKind::Grid, Some("Training".into()), views).with_grid_columns(CURVE_GRID_COLUMNS)
}

/// Columns of a near-square grid of `n` images.
fn image_grid_columns(n: usize) -> u32 {
    (1..).find(|&c: &u32| (c as usize) * (c as usize) >= n).unwrap_or(1)
}

/// The layout's tree: curves on the left; on the right, for prototype actors, τ over the
/// prototypes (at the time cursor), the source images and the event log.
fn tree(layout: &Layout) -> Node {
    let run = Node::view(TEXT_DOCUMENT, "Run", &[entity::RUN]);
    let side = if layout.prototypes {
        let mut rows = vec![Node::view(BAR_CHART, "τ per prototype", &[entity::PROTOTYPE_TAU])];
        let mut shares = vec![PROTOTYPE_ROW_SHARES[0]];
        if !layout.images.is_empty() {
            let images = layout.images.iter().map(|&i| Node::View {
                class: SPATIAL_2D,
                // Short titles: a grid cell's title bar has room for a few characters.
                name: format!("p{i}"),
                origin: format!("/{}", entity::prototype_state(i)),
                contents: vec!["$origin/**".into()],
            });
            let name = format!("Top {} prototypes by τ: source states (p = index)", layout.images.len());
            let grid = Node::container(ContainerKind::Grid, Some(name), images.collect())
                .with_grid_columns(image_grid_columns(layout.images.len()));
            rows.push(grid);
            shares.push(PROTOTYPE_ROW_SHARES[1]);
        }
        let log = Node::view(TEXT_LOG, "Prototype events", &[entity::PROTOTYPE_EVENTS]);
        rows.push(Node::container(ContainerKind::Tabs, None, vec![log, run]));
        shares.push(PROTOTYPE_ROW_SHARES[2]);
        Node::container(ContainerKind::Vertical, Some("Prototypes".into()), rows).with_shares(shares)
    } else {
        run
    };
    Node::container(ContainerKind::Horizontal, None, vec![training_curves(layout.prototypes), side])
        .with_shares(vec![CURVES_SHARE, SIDE_SHARE])
}

fn rerun_err(e: impl std::fmt::Display) -> RecordError {
    RecordError::Rerun(format!("blueprint: {e}"))
}

/// Logs `node` and its children to the blueprint stream; returns its path (`view/ID` or
/// `container/ID`, the SDKs' conventions that the viewer reads) and id.
fn log_node(bp: &RecordingStream, node: &Node) -> Result<(String, Uuid), RecordError> {
    let id = Uuid::from(rerun::external::uuid::Uuid::new_v4());
    let uuid = rerun::external::uuid::Uuid::from(id);
    match node {
        Node::View { class, name, origin, contents } => {
            let path = format!("view/{uuid}");
            let queries = contents.iter().map(|q| QueryExpression(q.as_str().into()));
            bp.log(format!("{path}/ViewContents"), &ViewContents::new(queries)).map_err(rerun_err)?;
            let view = ViewBlueprint::new(ViewClass((*class).into()))
                .with_display_name(name.as_str())
                .with_space_origin(origin.as_str());
            bp.log(path.as_str(), &view).map_err(rerun_err)?;
            if *class == TIME_SERIES {
                // The whole run, not the cursor ± 1000 steps (see the module doc).
                let axis = TimeAxis::new().with_view_range(TimeRange::EVERYTHING);
                bp.log(format!("{path}/TimeAxis"), &axis).map_err(rerun_err)?;
            }
            Ok((path, id))
        }
        Node::Container { kind, name, shares, grid_columns, children } => {
            let mut paths = Vec::new();
            for child in children {
                paths.push(IncludedContent(log_node(bp, child)?.0.as_str().into()));
            }
            let mut c = ContainerBlueprint::new(*kind).with_contents(paths);
            if let Some(name) = name {
                c = c.with_display_name(name.as_str());
            }
            if !shares.is_empty() {
                c = match kind {
                    ContainerKind::Vertical => c.with_row_shares(shares.iter().map(|&s| RowShare(s.into()))),
                    _ => c.with_col_shares(shares.iter().map(|&s| ColumnShare(s.into()))),
                };
            }
            if let Some(n) = grid_columns {
                c = c.with_grid_columns(GridColumns((*n).into()));
            }
            let path = format!("container/{uuid}");
            bp.log(path.as_str(), &c).map_err(rerun_err)?;
            Ok((path, id))
        }
    }
}

/// Sends `layout` into the recording as a blueprint store of the same application, and makes
/// it the active and default layout: a later one replaces an earlier one when the viewer
/// reads the file.
pub fn send(rec: &RecordingStream, layout: &Layout) -> Result<(), RecordError> {
    let (bp, storage) = RecordingStreamBuilder::new("protosac")
        .blueprint()
        // `--record` decides, not the RERUN environment variable.
        .enabled(true)
        .memory()
        .map_err(rerun_err)?;
    // Blueprint data lives on this timeline (the viewer's convention).
    bp.set_time_sequence("blueprint", 0);
    let (_, root) = log_node(&bp, &tree(layout))?;
    let viewport = ViewportBlueprint::new()
        .with_root_container(RootContainer(root))
        // Only these views: no heuristic views for the other entities (they stay in the
        // streams panel, a drag away).
        .with_auto_layout(AutoLayout(false.into()))
        .with_auto_views(AutoViews(false.into()));
    bp.log("viewport", &viewport).map_err(rerun_err)?;
    // The selection panel starts collapsed, leaving its width to the views (the top bar's
    // panel toggle opens it).
    bp.log("selection_panel", &PanelBlueprint::new().with_state(PanelState::Collapsed)).map_err(rerun_err)?;
    // On the env-step timeline, the cursor following the end: the final τ and source images
    // show first (playing a long run from step 0 would take hours); scrub back from there.
    let time_panel = TimePanelBlueprint::new()
        .with_timeline(TimelineName("step".into()))
        .with_play_state(PlayState::Following);
    bp.log("time_panel", &time_panel).map_err(rerun_err)?;
    let blueprint_id = bp.store_info().ok_or_else(|| rerun_err("no blueprint store"))?.store_id.clone();
    let msgs = storage.take();
    rec.send_blueprint(
        msgs,
        BlueprintActivationCommand { blueprint_id, make_active: true, make_default: true },
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_holds_the_highest_tau_prototypes_with_images() {
        let tau = [0.5, 2.0, f32::NAN, 2.0, 1.0, 3.0];
        let all: BTreeSet<usize> = (0..6).collect();
        assert_eq!(top_by_tau(&tau, &all), vec![5, 1, 3, 4, 0, 2]);
        let some: BTreeSet<usize> = [0, 3, 4].into();
        assert_eq!(top_by_tau(&tau, &some), vec![3, 4, 0]);
        let many: Vec<f32> = (0..30).map(|i| i as f32).collect();
        let all: BTreeSet<usize> = (0..30).collect();
        assert_eq!(top_by_tau(&many, &all), (21..30).rev().collect::<Vec<_>>());
        // An image index past τ's length (a snapshot with fewer prototypes) is left out.
        assert_eq!(top_by_tau(&[1.0], &[0, 7].into()), vec![0]);
    }

    /// The views of a layout: (class, origin, contents).
    fn views(node: &Node, out: &mut Vec<(&'static str, String, Vec<String>)>) {
        match node {
            Node::View { class, origin, contents, .. } => out.push((class, origin.clone(), contents.clone())),
            Node::Container { children, .. } => children.iter().for_each(|c| views(c, out)),
        }
    }

    #[test]
    fn sac_has_curves_only_and_protosac_the_prototype_views() {
        let mut sac = Vec::new();
        views(&tree(&Layout { prototypes: false, images: vec![] }), &mut sac);
        assert!(sac.iter().all(|v| v.0 == TIME_SERIES || v.0 == TEXT_DOCUMENT), "{sac:?}");
        assert!(!sac.iter().any(|v| v.2.iter().any(|q| q.contains("tau"))));
        let mut proto = Vec::new();
        views(&tree(&Layout { prototypes: true, images: vec![4, 1] }), &mut proto);
        let images: Vec<&str> = proto.iter().filter(|v| v.0 == SPATIAL_2D).map(|v| v.1.as_str()).collect();
        assert_eq!(images, ["/prototypes/4/state", "/prototypes/1/state"]);
        assert!(proto.iter().any(|v| v.0 == BAR_CHART && v.2 == ["+ /prototypes/tau"]));
        assert!(proto.iter().any(|v| v.0 == TEXT_LOG && v.2 == ["+ /prototypes/events"]));
    }

    #[test]
    fn image_grids_are_near_square() {
        let cols: Vec<u32> = [1, 2, 4, 5, 6, 9].into_iter().map(image_grid_columns).collect();
        assert_eq!(cols, vec![1, 2, 2, 3, 3, 3]);
    }
}
