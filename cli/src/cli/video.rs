//! `protosac video`: deterministic episodes of a checkpoint as an annotated GIF or MP4 (the env
//! frame, the most active prototype's source frame, the weights P; step, return and actions as
//! captions), as rl-zoo3's `record_video` / `enjoy --gif` but with the explanation in the
//! picture. The frames are composed by inspector-explain's `video` module; this is the edge.

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use inspector_core::explain::video::{write_episode_video, VideoOptions, VideoProgress, DEFAULT_FPS};
use inspector_core::explain::Model;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct VideoArgs {
    /// A checkpoint (.safetensors).
    #[arg(long)]
    model: PathBuf,
    /// Episode k is reset with seed + k (as `protosac eval`).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Episodes, one after another in the video (at most 100).
    #[arg(long, default_value_t = 1)]
    episodes: usize,
    /// Steps per episode at most (default: the env's time limit; at most 2000).
    #[arg(long)]
    max_steps: Option<usize>,
    /// Frames per second.
    #[arg(long, default_value_t = DEFAULT_FPS)]
    fps: u32,
    /// The video: .gif (written here) or .mp4 (through ffmpeg, which must be installed).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: VideoArgs) -> Result<()> {
    let model = Model::load(&a.model)?;
    let opts = VideoOptions { seed: a.seed, episodes: a.episodes, max_steps: a.max_steps, fps: a.fps };
    let bar = ProgressBar::new(0).with_style(
        ProgressStyle::with_template("{spinner} [{bar:30}] {pos}/{len} {msg}  ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_message("episodes rolled out");
    let summary = write_episode_video(&model, &opts, &a.out, |p| match p {
        VideoProgress::RolledOut { episode, of } => {
            bar.set_length(of as u64);
            bar.set_position(episode as u64);
        }
        VideoProgress::Frames { done, of } => {
            if done == 1 {
                bar.set_message("frames");
                bar.set_length(of as u64);
            }
            bar.set_position(done as u64);
        }
    });
    bar.finish_and_clear();
    let summary = summary?;
    let returns: Vec<String> = summary.episodes.iter().map(|(_, _, r)| format!("{r:.2}")).collect();
    println!(
        "wrote {}: {} frames, {}×{} at {} fps; episode returns {}",
        summary.path.display(),
        summary.frames,
        summary.width,
        summary.height,
        summary.fps,
        returns.join(", ")
    );
    Ok(())
}
