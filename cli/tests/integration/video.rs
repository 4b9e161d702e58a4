//! `protosac video` through the real binary on tiny trained models: a GIF for Pendulum-v1
//! (ProtoSAC, native renderer) and for gym:Pendulum-v1 through the Gymnasium bridge (SAC, the
//! worker's rgb_array frames). Each checks the frame count and size, and that the decoded env
//! panel is the env's own image of that step's state; MP4 needs ffmpeg or says how to get it.

use crate::common::{fails, ok};
use inspector_core::envs::{make_env, RgbImage};
use inspector_core::explain::episode::rollout_episode;
use inspector_core::explain::video::{fit, read_gif, Composer, PANEL};
use inspector_core::explain::Model;
use std::path::Path;

/// A tiny run of `algo` on `env` (the cli tests' tiny network and batch).
fn tiny_model(dir: &Path, env: &str, algo: &str) -> std::path::PathBuf {
    let out = dir.join("run");
    #[rustfmt::skip]
    ok(&[
        "train", "--env", env, "--algo", algo, "--steps", "300", "--seed", "1",
        "--out", out.to_str().unwrap(), "--eval-episodes", "0", "--record", "none",
        "--hp", "learning_starts=100", "--hp", "batch_size=32",
        "--hp", "policy_kwargs=dict(net_arch=[32, 32])",
    ]);
    out.join("agent.safetensors")
}

/// The env panel of a video frame, as the composer placed it (the env frame fitted, centred).
fn env_panel(frame: &RgbImage, composer: &Composer, fitted: (u32, u32)) -> RgbImage {
    let r = composer.env_panel();
    let (ox, oy) = (r.x + (r.w - fitted.0) / 2, r.y + (r.h - fitted.1) / 2);
    let mut out = RgbImage::new(fitted.0, fitted.1, [0, 0, 0]);
    for y in 0..fitted.1 {
        for x in 0..fitted.0 {
            out.set(x as i64, y as i64, frame.get((ox + x) as i64, (oy + y) as i64).unwrap());
        }
    }
    out
}

/// Writes a 2-episode video of `model` and checks its frames against `render(state)`.
fn check_gif(model_path: &Path, dir: &Path, render: &dyn Fn(&[f32]) -> RgbImage) {
    let gif = dir.join("ep.gif");
    let m = model_path.to_str().unwrap();
    let stdout = ok(&[
        "video",
        "--model",
        m,
        "--seed",
        "4",
        "--episodes",
        "2",
        "--max-steps",
        "12",
        "--out",
        gif.to_str().unwrap(),
    ]);
    assert!(stdout.contains("24 frames"), "{stdout}");
    let model = Model::load(model_path).unwrap();
    let composer = Composer::new(&model);
    let frames = read_gif(&gif).unwrap();
    assert_eq!(frames.len(), 24, "2 episodes of 12 steps");
    let (w, h) = composer.size();
    assert!(frames.iter().all(|f| (f.width, f.height) == (w, h)), "frames are {w}×{h}");
    // Episode 2 is seeded seed + 1, as eval seeds its episodes.
    let (second, _) = rollout_episode(&model, 5, Some(12), false, None).unwrap();
    for t in [0usize, 11] {
        let direct = fit(&render(&second.steps[t].state), PANEL, PANEL);
        let shown = env_panel(&frames[12 + t], &composer, (direct.width, direct.height));
        let diff = shown.mean_abs_diff(&direct).unwrap();
        // GIF's 256-colour palette shifts the anti-aliased edges a little, nothing more.
        assert!(
            diff.iter().all(|d| *d < 3.0),
            "step {t}: env panel differs from the env's render by {diff:?}"
        );
        // And it is not a blank panel: the pendulum's red rod is there.
        let red = shown.data.chunks_exact(3).filter(|p| p[0] > 150 && p[1] < 120 && p[2] < 120).count();
        assert!(red > 100, "step {t}: only {red} red pixels in the env panel");
    }
    // Consecutive steps differ: the env moves.
    assert!(frames[0] != frames[11]);
}

#[test]
fn a_protosac_gif_of_pendulum_shows_the_env_the_prototype_and_the_weights() {
    let dir = tempfile::tempdir().unwrap();
    let model = tiny_model(dir.path(), "Pendulum-v1", "protosac");
    let env = make_env("Pendulum-v1").unwrap();
    check_gif(&model, dir.path(), &|s| env.render_obs(s).unwrap());
    let m = Model::load(&model).unwrap();
    let (w, _) = Composer::new(&m).size();
    assert!(w >= 3 * PANEL, "frame, prototype and weight panels side by side");

    // MP4 through ffmpeg when installed; else a message naming the package.
    let mp4 = dir.path().join("ep.mp4");
    let args =
        ["video", "--model", model.to_str().unwrap(), "--max-steps", "10", "--out", mp4.to_str().unwrap()];
    if std::process::Command::new("ffmpeg").arg("-version").output().is_ok() {
        ok(&args);
        let bytes = std::fs::read(&mp4).unwrap();
        assert_eq!(&bytes[4..8], b"ftyp", "an MP4 file");
    } else {
        assert!(fails(&args).contains("apt install ffmpeg"));
        assert!(!mp4.exists(), "nothing written");
    }
    // Bad input: one line, nothing written.
    assert!(fails(&["video", "--model", model.to_str().unwrap(), "--out", "x.avi"]).contains(".gif or .mp4"));
    let e = fails(&["video", "--model", model.to_str().unwrap(), "--max-steps", "0", "--out", "x.gif"]);
    assert!(e.contains("max_steps must be between 1 and 2000"), "{e}");
    let e = fails(&["video", "--model", model.to_str().unwrap(), "--episodes", "0", "--out", "x.gif"]);
    assert!(e.contains("episodes must be between 1 and 100"), "{e}");
    assert!(!Path::new("x.gif").exists());
}

#[test]
fn a_gif_of_a_bridged_env_uses_the_workers_frames() {
    let dir = tempfile::tempdir().unwrap();
    let model = tiny_model(dir.path(), "gym:Pendulum-v1", "sac");
    // Gymnasium's own rendering of the state, through the worker.
    let env = make_env("gym:Pendulum-v1").unwrap();
    check_gif(&model, dir.path(), &|s| env.render_obs(s).unwrap());
    let m = Model::load(&model).unwrap();
    assert_eq!(Composer::new(&m).size().0 % 2, 0);
}
