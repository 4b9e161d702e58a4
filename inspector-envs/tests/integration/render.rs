//! The native renderers against Gymnasium's own `rgb_array` frames (PNG fixtures from
//! `scripts/gym_parity_fixture.py`).
//!
//! Two figures per frame: the mean absolute difference per channel over the whole image
//! (mostly white background, so small even for a wrong picture) and the mean absolute
//! difference over the "ink" (pixels that are not background in either image), which is what
//! tells a right drawing from a wrong one. A negative control checks that rendering the wrong
//! state fails both bounds, so the test can fail.
//!
//! Set `INSPECTOR_RENDER_DUMP=/some/dir` to write the native frames there for inspection.

use inspector_envs::pendulum::Pendulum;
use inspector_envs::{make_env, RgbImage};

use crate::common;

/// Bound on the whole-image mean absolute difference, per channel (0..255).
const MAX_MEAN_DIFF: f64 = 0.5;
/// Bound on the mean absolute difference over ink pixels, averaged over channels.
const MAX_INK_DIFF: f64 = 8.0;

fn render(r: &common::Render) -> RgbImage {
    match r.last_u {
        Some(u) => Pendulum::new().render_state_with_torque(&r.state, Some(u)).unwrap(),
        None => make_env(&r.env_id).unwrap().render_state(&r.state).unwrap(),
    }
}

fn reference(r: &common::Render) -> RgbImage {
    let bytes = std::fs::read(common::fixture_dir().join(&r.file)).unwrap();
    RgbImage::from_png(&bytes).unwrap()
}

/// Mean absolute difference over pixels that are not white in either image.
fn ink_diff(a: &RgbImage, b: &RgbImage) -> f64 {
    let (mut sum, mut n) = (0u64, 0u64);
    for (pa, pb) in a.data.chunks_exact(3).zip(b.data.chunks_exact(3)) {
        if pa != [255; 3] || pb != [255; 3] {
            sum += pa.iter().zip(pb).map(|(x, y)| x.abs_diff(*y) as u64).sum::<u64>();
            n += 3;
        }
    }
    sum as f64 / n.max(1) as f64
}

#[test]
fn frames_match_gymnasium_rgb_array() {
    let fixture = common::load();
    assert!(fixture.renders.len() >= 4);
    let dump = std::env::var_os("INSPECTOR_RENDER_DUMP").map(std::path::PathBuf::from);
    let mut failures = Vec::new();
    for r in &fixture.renders {
        let ours = render(r);
        let want = reference(r);
        assert_eq!((ours.width, ours.height), (want.width, want.height), "{}", r.file);
        if let Some(dir) = &dump {
            std::fs::create_dir_all(dir).unwrap();
            std::fs::write(dir.join(format!("native_{}", r.file)), ours.to_png()).unwrap();
        }
        let mean = ours.mean_abs_diff(&want).unwrap();
        let ink = ink_diff(&ours, &want);
        println!(
            "{}: mean |diff| per channel R {:.3} G {:.3} B {:.3}, ink |diff| {ink:.2}",
            r.file, mean[0], mean[1], mean[2]
        );
        if mean.iter().any(|&m| m > MAX_MEAN_DIFF) || ink > MAX_INK_DIFF {
            failures.push(r.file.clone());
        }
    }
    assert!(failures.is_empty(), "frames differ from Gymnasium: {failures:?}");
}

#[test]
fn wrong_state_fails_the_comparison() {
    let fixture = common::load();
    for r in fixture.renders.iter().filter(|r| r.last_u.is_none()) {
        let mut moved = r.clone();
        moved.state[0] += 0.3;
        let ours = render(&moved);
        let want = reference(r);
        let mean = ours.mean_abs_diff(&want).unwrap();
        let ink = ink_diff(&ours, &want);
        println!("negative control {}: mean G {:.3}, ink {ink:.2}", r.file, mean[1]);
        assert!(ink > 3.0 * MAX_INK_DIFF, "{}: a shifted state still matches", r.file);
        assert!(mean[1] > MAX_MEAN_DIFF, "{}: a shifted state still matches", r.file);
    }
}
