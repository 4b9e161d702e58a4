//! The Rerun viewer layout (a blueprint) written into each `run.rrd`, so `rerun run.rrd` opens
//! ready to read instead of the viewer's heuristic layout over every entity: the training
//! curves, τ as a bar chart, a grid of the highest-τ prototypes' source images and the
//! prototype event log. Built with the Rust SDK's blueprint API (rerun 0.36); what each view
//! shows and when the sink sends it: docs/recordings.md, "Blueprint".

use super::rerun_sink::entity;
use super::RecordError;
use rerun::blueprint::components::PanelState;
use rerun::blueprint::{
    BarChartView, Blueprint, BlueprintActivation, ContainerLike, Grid, Horizontal, SelectionPanel,
    Spatial2DView, Tabs, TextDocumentView, TextLogView, TimePanel, TimeSeriesView, Vertical,
};
use rerun::RecordingStream;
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

/// What the layout shows.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Layout {
    /// An actor with prototypes: τ, L_τ / L_orth / L_ent and the prototype event log.
    pub prototypes: bool,
    /// Prototypes whose source images fill the grid, in this order (empty: no grid).
    pub images: Vec<usize>,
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

/// A time series view of the given entities.
fn series(name: &str, entities: &[&str]) -> ContainerLike {
    TimeSeriesView::new(name).with_contents(entities.iter().map(|e| format!("+ /{e}"))).into()
}

/// The training curves: return, losses, α, entropy, episode length, and for prototype actors
/// the τ / orthogonality / entropy terms (eq. 13–15).
fn training_curves(prototypes: bool) -> ContainerLike {
    let mut views = vec![
        series("Return", &[entity::EPISODE_RETURN, entity::EVAL_MEAN_RETURN]),
        series("Losses", &[entity::CRITIC_LOSS, entity::ACTOR_LOSS]),
        series("α", &[entity::ALPHA]),
        series("Entropy −mean log π", &[entity::ENTROPY]),
    ];
    if prototypes {
        views.push(series(
            "L_τ, L_orth, L_ent (eq. 13–15)",
            &[entity::TAU_LOSS, entity::ORTH_LOSS, entity::ENT_LOSS],
        ));
    }
    views.push(series("Episode length", &[entity::EPISODE_LENGTH, entity::EVAL_MEAN_LENGTH]));
    Grid::new(views).with_name("Training").with_grid_columns(CURVE_GRID_COLUMNS).into()
}

/// Columns of a near-square grid of `n` images.
fn image_grid_columns(n: usize) -> u32 {
    (1..).find(|&c: &u32| (c as usize) * (c as usize) >= n).unwrap_or(1)
}

fn run_description() -> ContainerLike {
    TextDocumentView::new("Run").with_contents([format!("+ /{}", entity::RUN)]).into()
}

/// The blueprint for `layout`: curves on the left; on the right, for prototype actors, τ over
/// the prototypes (at the time cursor), the source images and the event log.
pub fn blueprint(layout: &Layout) -> Blueprint {
    let side: ContainerLike = if layout.prototypes {
        let mut rows = vec![ContainerLike::from(
            BarChartView::new("τ per prototype").with_contents([format!("+ /{}", entity::PROTOTYPE_TAU)]),
        )];
        let mut shares = vec![PROTOTYPE_ROW_SHARES[0]];
        if !layout.images.is_empty() {
            let images = layout.images.iter().map(|&i| {
                let path = entity::prototype_state(i);
                // Short titles: a grid cell's title bar has room for a few characters.
                ContainerLike::from(Spatial2DView::new(format!("p{i}")).with_origin(path))
            });
            let name = format!("Top {} prototypes by τ: source states (p = index)", layout.images.len());
            rows.push(
                Grid::new(images.collect::<Vec<_>>())
                    .with_name(name)
                    .with_grid_columns(image_grid_columns(layout.images.len()))
                    .into(),
            );
            shares.push(PROTOTYPE_ROW_SHARES[1]);
        }
        let log =
            TextLogView::new("Prototype events").with_contents([format!("+ /{}", entity::PROTOTYPE_EVENTS)]);
        rows.push(Tabs::new([log.into(), run_description()]).into());
        shares.push(PROTOTYPE_ROW_SHARES[2]);
        Vertical::new(rows).with_name("Prototypes").with_row_shares(shares).into()
    } else {
        run_description()
    };
    let root = Horizontal::new([training_curves(layout.prototypes), side])
        .with_column_shares(vec![CURVES_SHARE, SIDE_SHARE]);
    // Only the views above: the viewer adds no heuristic views for the other entities (they
    // stay in the streams panel, a drag away). The selection panel starts collapsed, leaving
    // its width to the views (the top bar's panel toggle opens it).
    Blueprint::new(root)
        .with_auto_layout(false)
        .with_auto_views(false)
        .with_selection_panel(SelectionPanel::new().with_state(PanelState::Collapsed))
        .with_time_panel(TimePanel::new().with_timeline("step"))
}

/// Sends `layout` into the recording and makes it the active and default layout: a later one
/// replaces an earlier one when the viewer reads the file.
pub fn send(rec: &RecordingStream, layout: &Layout) -> Result<(), RecordError> {
    let activation = BlueprintActivation { make_active: true, make_default: true };
    blueprint(layout).send(rec, activation).map_err(|e| RecordError::Rerun(format!("blueprint: {e}")))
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

    #[test]
    fn image_grids_are_near_square() {
        let cols: Vec<u32> = [1, 2, 4, 5, 6, 9].into_iter().map(image_grid_columns).collect();
        assert_eq!(cols, vec![1, 2, 2, 3, 3, 3]);
    }
}
