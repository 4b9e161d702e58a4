//! Videos of explained episodes (`protosac video`, and the replay GIF of `protosac export
//! --hub`): each video frame shows the env frame, the most active prototype's source frame
//! (the gallery's image of its source state) and a bar strip of the weights P over all
//! prototypes, with the episode, step, return so far, the action and the action without the
//! most active prototype as captions. SAC models get the env frame and the action.
//! [`Composer`] lays out one frame; [`write_episode_gif`] (the `image` crate) and
//! [`write_episode_video`] (GIF, or MP4 through Debian's `ffmpeg`) write whole videos, to a
//! temporary file renamed into place at the end, so a failure never leaves half a video.

mod font;

use crate::episode::{rollout_episode, Episode, EpisodeFrames, EpisodeStep};
use crate::error::{ExplainError, Result};
use crate::gallery;
use crate::model::Model;
use font::{draw_text, text_width, GLYPH_H};
use inspector_envs::render::Rgb;
use inspector_envs::RgbImage;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Side of the square box each image panel is fitted into (env frames are 400–600 px; 256
/// keeps a 1000-frame GIF in the tens of MB).
pub const PANEL: u32 = 256;
/// Space between and around panels.
const GAP: u32 = 8;
/// Captions: the font's pixels drawn 2 × 2.
const TEXT_SCALE: u32 = 2;
const LINE_H: u32 = GLYPH_H * TEXT_SCALE + 6;
/// A SAC frame is at least this wide, so its caption line fits.
const MIN_WIDTH: u32 = 2 * PANEL + 2 * GAP;
/// The most episodes one video holds.
pub const MAX_VIDEO_EPISODES: usize = 100;
/// Frames per second when none is given: Pendulum's dt is 0.05 s, so 20 fps is real time there.
pub const DEFAULT_FPS: u32 = 20;
/// The GIF encoder's colour quantisation speed (1 best … 30 fastest; the `gif` crate's
/// default is 10): 10 draws each 800 × 350 frame's palette in a few ms here.
const GIF_SPEED: i32 = 10;

const BACKGROUND: Rgb = [236, 236, 236];
const PANEL_BG: Rgb = [255, 255, 255];
const TEXT: Rgb = [20, 20, 20];
const BAR: Rgb = [70, 110, 180];
const BAR_ACTIVE: Rgb = [214, 39, 40];
const GRID: Rgb = [200, 200, 200];

/// What to roll out and how fast to play it.
#[derive(Clone, Debug)]
pub struct VideoOptions {
    /// Episode k is reset with `seed + k`, as evaluation seeds its episodes.
    pub seed: u64,
    pub episodes: usize,
    /// Per episode (default the env's time limit, at most [`crate::episode::MAX_EPISODE_STEPS`]).
    pub max_steps: Option<usize>,
    pub fps: u32,
}

/// What a written video holds.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct VideoSummary {
    pub path: PathBuf,
    pub frames: usize,
    pub width: u32,
    pub height: u32,
    pub fps: u32,
    /// Per episode: (seed, length, return).
    pub episodes: Vec<(u64, usize, f64)>,
}

/// A rectangle of a video frame: x, y, width, height.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rect {
    pub x: u32,
    pub y: u32,
    pub w: u32,
    pub h: u32,
}

/// Lays out the frames of one model's video; the prototypes' source frames are rendered once.
pub struct Composer<'a> {
    model: &'a Model,
    /// Per prototype: its source frame fitted to the panel, rendered on first use.
    sources: Vec<Option<Option<RgbImage>>>,
}

impl<'a> Composer<'a> {
    pub fn new(model: &'a Model) -> Self {
        Self { model, sources: vec![None; model.n_prototypes()] }
    }

    fn has_prototypes(&self) -> bool {
        self.model.n_prototypes() > 0
    }

    /// The frame size (even, as H.264's yuv420p needs).
    pub fn size(&self) -> (u32, u32) {
        let panels = if self.has_prototypes() { 3 } else { 1 };
        let w = (panels * PANEL + (panels + 1) * GAP).max(MIN_WIDTH);
        let captions = if self.has_prototypes() { 3 } else { 2 };
        let h = GAP + LINE_H + LINE_H + PANEL + GAP + captions * LINE_H;
        (w + w % 2, h + h % 2)
    }

    /// Where the env frame's panel is (the frame is fitted into it, centred).
    pub fn env_panel(&self) -> Rect {
        Rect { x: GAP, y: GAP + 2 * LINE_H, w: PANEL, h: PANEL }
    }

    fn panel(&self, k: u32) -> Rect {
        let r = self.env_panel();
        Rect { x: r.x + k * (PANEL + GAP), ..r }
    }

    /// Prototype `i`'s source frame fitted to the panel (None when the checkpoint has no
    /// state for it).
    fn source(&mut self, i: usize) -> Result<Option<&RgbImage>> {
        if self.sources[i].is_none() {
            let img = match gallery::state_png(self.model, i)? {
                Some(png) => Some(fit(
                    &RgbImage::from_png(&png)
                        .map_err(|e| ExplainError::invalid(format!("prototype {i}: {e}")))?,
                    PANEL,
                    PANEL,
                )),
                None => None,
            };
            self.sources[i] = Some(img);
        }
        Ok(self.sources[i].as_ref().and_then(|s| s.as_ref()))
    }

    /// One video frame: episode `episode_index` of `episodes`, at `step`, over `env_frame`.
    pub fn compose(
        &mut self,
        env_frame: &RgbImage,
        episode: &Episode,
        step: &EpisodeStep,
        episode_index: usize,
        episodes: usize,
    ) -> Result<RgbImage> {
        let (w, h) = self.size();
        let mut img = RgbImage::new(w, h, BACKGROUND);
        let (x0, y0) = (GAP as i64, GAP as i64);
        let header = format!(
            "EP {}/{}  STEP {}/{}  RETURN {:.1}",
            episode_index + 1,
            episodes,
            step.t + 1,
            episode.length,
            step.return_so_far
        );
        draw_text(&mut img, x0, y0, &header, TEXT_SCALE, TEXT);
        let env = self.panel(0);
        caption_above(&mut img, env, &format!("ENV {}", episode.env_id));
        blit_fitted(&mut img, env, env_frame);
        let mut line = (env.y + env.h + GAP) as i64;
        draw_text(&mut img, x0, line, &format!("ACTION {}", numbers(&step.action)), TEXT_SCALE, TEXT);
        line += LINE_H as i64;
        if let (Some(top), Some(weights)) = (step.most_active, &step.weights) {
            let src = self.panel(1);
            caption_above(&mut img, src, &format!("PROTOTYPE #{top} SOURCE"));
            match self.source(top)? {
                Some(s) => {
                    let s = s.clone();
                    blit_fitted(&mut img, src, &s);
                }
                None => {
                    fill(&mut img, src, PANEL_BG);
                    draw_text(&mut img, (src.x + 8) as i64, (src.y + 8) as i64, "NO SOURCE STATE", 1, TEXT);
                }
            }
            let bars = self.panel(2);
            // One scale for the whole episode (its largest weight), so bars compare across
            // frames and 60 near-uniform weights of 0.02 are still visible.
            let scale = episode
                .steps
                .iter()
                .filter_map(|s| s.weights.as_ref())
                .flatten()
                .fold(0.0f32, |m, &w| m.max(w))
                .max(f32::MIN_POSITIVE);
            caption_above(&mut img, bars, &format!("P 0-{scale:.2} ({})", weights.len()));
            weight_bars(&mut img, bars, weights, top, scale);
            let without = step.action_without_most_active.as_deref().unwrap_or(&[]);
            draw_text(&mut img, x0, line, &format!("WITHOUT #{top} {}", numbers(without)), TEXT_SCALE, TEXT);
            line += LINE_H as i64;
            let p = weights.get(top).copied().unwrap_or(f32::NAN);
            draw_text(&mut img, x0, line, &format!("MOST ACTIVE #{top}  P {p:.2}"), TEXT_SCALE, TEXT);
        } else {
            draw_text(
                &mut img,
                x0,
                line,
                &format!("{} (NO PROTOTYPES)", self.model.info.algo),
                TEXT_SCALE,
                TEXT,
            );
        }
        Ok(img)
    }
}

fn numbers(v: &[f32]) -> String {
    v.iter().map(|x| format!("{x:.2}")).collect::<Vec<_>>().join(" ")
}

fn caption_above(img: &mut RgbImage, r: Rect, text: &str) {
    // Clipped to the panel's width: a long env id must not run into the next caption.
    let max_chars = (r.w / text_width("X", TEXT_SCALE)) as usize;
    let text: String = text.chars().take(max_chars).collect();
    draw_text(img, r.x as i64, (r.y - LINE_H) as i64, &text, TEXT_SCALE, TEXT);
}

fn fill(img: &mut RgbImage, r: Rect, color: Rgb) {
    for y in r.y..r.y + r.h {
        for x in r.x..r.x + r.w {
            img.set(x as i64, y as i64, color);
        }
    }
}

/// Draws `src` fitted into `r` (aspect kept, centred on the panel's background).
fn blit_fitted(img: &mut RgbImage, r: Rect, src: &RgbImage) {
    fill(img, r, PANEL_BG);
    let f = fit(src, r.w, r.h);
    let (ox, oy) = (r.x + (r.w - f.width) / 2, r.y + (r.h - f.height) / 2);
    for y in 0..f.height {
        for x in 0..f.width {
            if let Some(c) = f.get(x as i64, y as i64) {
                img.set((ox + x) as i64, (oy + y) as i64, c);
            }
        }
    }
}

/// `src` scaled to fit a `w` × `h` box, aspect kept: each output pixel the mean of the source
/// pixels under it (nearest when enlarging).
pub fn fit(src: &RgbImage, w: u32, h: u32) -> RgbImage {
    if src.width == 0 || src.height == 0 {
        return RgbImage::new(1, 1, PANEL_BG);
    }
    let s = (w as f64 / src.width as f64).min(h as f64 / src.height as f64);
    let (ow, oh) =
        (((src.width as f64 * s).round() as u32).max(1), ((src.height as f64 * s).round() as u32).max(1));
    let mut out = RgbImage::new(ow, oh, PANEL_BG);
    let span = |o: u32, n_out: u32, n_in: u32| {
        let a = (o as u64 * n_in as u64 / n_out as u64) as u32;
        let b = (((o + 1) as u64 * n_in as u64).div_ceil(n_out as u64) as u32).max(a + 1).min(n_in);
        (a, b)
    };
    for oy in 0..oh {
        let (y0, y1) = span(oy, oh, src.height);
        for ox in 0..ow {
            let (x0, x1) = span(ox, ow, src.width);
            let mut sum = [0u64; 3];
            let mut n = 0u64;
            for y in y0..y1 {
                for x in x0..x1 {
                    if let Some(c) = src.get(x as i64, y as i64) {
                        for (s, v) in sum.iter_mut().zip(c) {
                            *s += v as u64;
                        }
                        n += 1;
                    }
                }
            }
            // A hand-built image shorter than its size has no pixels there: keep the background.
            if let Some(mean) =
                [0, 1, 2].map(|k| sum[k].checked_div(n)).into_iter().collect::<Option<Vec<u64>>>()
            {
                out.set(ox as i64, oy as i64, [mean[0] as u8, mean[1] as u8, mean[2] as u8]);
            }
        }
    }
    out
}

/// One bar per prototype, height P_i / `scale` of the panel (grid lines at quarters of it), the
/// most active in red.
fn weight_bars(img: &mut RgbImage, r: Rect, weights: &[f32], top: usize, scale: f32) {
    fill(img, r, PANEL_BG);
    const PAD: u32 = 6;
    let inner_h = r.h - 2 * PAD;
    let bottom = r.y + r.h - PAD;
    for q in 1..4 {
        let y = bottom - inner_h * q / 4;
        for x in r.x..r.x + r.w {
            img.set(x as i64, y as i64, GRID);
        }
    }
    let k = weights.len().max(1) as u32;
    let slot = ((r.w - 2 * PAD) / k).max(1);
    let bar_w = if slot > 3 { slot - slot / 4 } else { slot };
    for (i, &p) in weights.iter().enumerate() {
        let x = r.x + PAD + i as u32 * slot;
        if x + bar_w > r.x + r.w {
            break;
        }
        let bh = ((p / scale).clamp(0.0, 1.0) * inner_h as f32).round() as u32;
        let color = if i == top { BAR_ACTIVE } else { BAR };
        fill(img, Rect { x, y: bottom - bh, w: bar_w, h: bh }, color);
    }
}

/// The container a video is written as, from the output's extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VideoFormat {
    Gif,
    Mp4,
}

impl VideoFormat {
    pub fn of(path: &Path) -> Result<Self> {
        match path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref() {
            Some("gif") => Ok(VideoFormat::Gif),
            Some("mp4") => Ok(VideoFormat::Mp4),
            _ => {
                Err(ExplainError::invalid(format!("{}: the output must end in .gif or .mp4", path.display())))
            }
        }
    }
}

/// Where frames go.
trait FrameSink {
    fn push(&mut self, frame: &RgbImage) -> Result<()>;
    fn finish(self: Box<Self>) -> Result<()>;
}

struct GifSink {
    encoder: image::codecs::gif::GifEncoder<SharedFile>,
    file: std::rc::Rc<std::cell::RefCell<std::io::BufWriter<std::fs::File>>>,
    delay: image::Delay,
    path: PathBuf,
}

/// The GIF encoder writes its trailer when dropped and has no `into_inner`: it writes through
/// this handle, so that the file can still be flushed, and its errors seen, afterwards.
struct SharedFile(std::rc::Rc<std::cell::RefCell<std::io::BufWriter<std::fs::File>>>);

impl Write for SharedFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.borrow_mut().write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.0.borrow_mut().flush()
    }
}

fn encode_err(path: &Path, e: impl std::fmt::Display) -> ExplainError {
    ExplainError::invalid(format!("writing {}: {e}", path.display()))
}

impl GifSink {
    fn create(path: &Path, fps: u32) -> Result<Self> {
        let file = std::fs::File::create(path).map_err(|e| ExplainError::io(path, e))?;
        let file = std::rc::Rc::new(std::cell::RefCell::new(std::io::BufWriter::new(file)));
        let mut encoder = image::codecs::gif::GifEncoder::new_with_speed(SharedFile(file.clone()), GIF_SPEED);
        encoder.set_repeat(image::codecs::gif::Repeat::Infinite).map_err(|e| encode_err(path, e))?;
        let delay = image::Delay::from_numer_denom_ms(1000, fps);
        Ok(Self { encoder, file, delay, path: path.to_path_buf() })
    }
}

impl FrameSink for GifSink {
    fn push(&mut self, frame: &RgbImage) -> Result<()> {
        let rgba: Vec<u8> = frame.data.chunks_exact(3).flat_map(|p| [p[0], p[1], p[2], 255]).collect();
        let buf = image::RgbaImage::from_raw(frame.width, frame.height, rgba)
            .ok_or_else(|| encode_err(&self.path, "a frame of the wrong size"))?;
        self.encoder
            .encode_frame(image::Frame::from_parts(buf, 0, 0, self.delay))
            .map_err(|e| encode_err(&self.path, e))
    }
    fn finish(self: Box<Self>) -> Result<()> {
        let GifSink { encoder, file, path, .. } = *self;
        drop(encoder);
        let mut file = file.borrow_mut();
        file.flush().map_err(|e| ExplainError::io(&path, e))?;
        file.get_ref().sync_all().map_err(|e| ExplainError::io(&path, e))
    }
}

/// MP4 (H.264, yuv420p) through `ffmpeg`, raw RGB frames on its stdin.
struct Mp4Sink {
    child: std::process::Child,
    path: PathBuf,
}

/// What to install when `ffmpeg` is missing.
pub const FFMPEG_MISSING: &str =
    "writing MP4 needs `ffmpeg`, which is not installed: `apt install ffmpeg` (Debian), or write a .gif";

impl Mp4Sink {
    fn create(path: &Path, fps: u32, (w, h): (u32, u32)) -> Result<Self> {
        let child = std::process::Command::new("ffmpeg")
            .args(["-hide_banner", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24"])
            .args(["-s", &format!("{w}x{h}"), "-r", &fps.to_string(), "-i", "-"])
            .args(["-c:v", "libx264", "-pix_fmt", "yuv420p", "-movflags", "+faststart", "-f", "mp4"])
            .arg(path)
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .map_err(|e| match e.kind() {
                std::io::ErrorKind::NotFound => ExplainError::invalid(FFMPEG_MISSING),
                _ => ExplainError::invalid(format!("starting ffmpeg: {e}")),
            })?;
        Ok(Self { child, path: path.to_path_buf() })
    }
}

impl FrameSink for Mp4Sink {
    fn push(&mut self, frame: &RgbImage) -> Result<()> {
        let stdin =
            self.child.stdin.as_mut().ok_or_else(|| encode_err(&self.path, "ffmpeg's stdin is closed"))?;
        stdin
            .write_all(&frame.data)
            .map_err(|e| encode_err(&self.path, format!("ffmpeg stopped reading: {e}")))
    }
    fn finish(mut self: Box<Self>) -> Result<()> {
        drop(self.child.stdin.take());
        let out = self.child.wait_with_output().map_err(|e| encode_err(&self.path, e))?;
        if !out.status.success() {
            return Err(encode_err(
                &self.path,
                format!("ffmpeg failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr).trim()),
            ));
        }
        Ok(())
    }
}

/// Progress of a video being written.
#[derive(Clone, Copy, Debug)]
pub enum VideoProgress {
    /// Episode k of n rolled out (its frames not drawn yet).
    RolledOut { episode: usize, of: usize },
    /// Frames drawn and written so far, of all.
    Frames { done: usize, of: usize },
}

/// Rolls out the episodes and writes them as one video, GIF or MP4 by `path`'s extension.
pub fn write_episode_video(
    model: &Model,
    opts: &VideoOptions,
    path: &Path,
    progress: impl FnMut(VideoProgress),
) -> Result<VideoSummary> {
    write_as(model, opts, path, VideoFormat::of(path)?, progress)
}

/// Rolls out the episodes and writes them as an animated GIF at `path` (whatever its
/// extension), e.g. the replay GIF of a Hugging Face model card.
pub fn write_episode_gif(
    model: &Model,
    opts: &VideoOptions,
    path: &Path,
    progress: impl FnMut(VideoProgress),
) -> Result<VideoSummary> {
    write_as(model, opts, path, VideoFormat::Gif, progress)
}

fn write_as(
    model: &Model,
    opts: &VideoOptions,
    path: &Path,
    format: VideoFormat,
    mut progress: impl FnMut(VideoProgress),
) -> Result<VideoSummary> {
    crate::evaluate::check_episodes(opts.episodes, MAX_VIDEO_EPISODES)?;
    if opts.fps == 0 || opts.fps > 100 {
        return Err(ExplainError::invalid(format!("fps must be between 1 and 100, got {}", opts.fps)));
    }
    let mut rolled: Vec<(Episode, EpisodeFrames)> = Vec::with_capacity(opts.episodes);
    for k in 0..opts.episodes {
        rolled.push(rollout_episode(model, opts.seed + k as u64, opts.max_steps, true, None)?);
        progress(VideoProgress::RolledOut { episode: k + 1, of: opts.episodes });
    }
    let total: usize = rolled.iter().map(|(e, _)| e.length).sum();
    let mut composer = Composer::new(model);
    let size = composer.size();
    let tmp = temporary_path(path);
    let result = (|| -> Result<()> {
        let mut sink: Box<dyn FrameSink> = match format {
            VideoFormat::Gif => Box::new(GifSink::create(&tmp, opts.fps)?),
            VideoFormat::Mp4 => Box::new(Mp4Sink::create(&tmp, opts.fps, size)?),
        };
        let mut done = 0;
        for (k, (episode, frames)) in rolled.iter().enumerate() {
            for step in &episode.steps {
                let env_frame = frames.frame(episode, step.t)?;
                sink.push(&composer.compose(&env_frame, episode, step, k, opts.episodes)?)?;
                done += 1;
                progress(VideoProgress::Frames { done, of: total });
            }
        }
        sink.finish()?;
        std::fs::rename(&tmp, path).map_err(|e| ExplainError::io(path, e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result?;
    Ok(VideoSummary {
        path: path.to_path_buf(),
        frames: total,
        width: size.0,
        height: size.1,
        fps: opts.fps,
        episodes: rolled.iter().map(|(e, _)| (e.seed, e.length, e.episode_return)).collect(),
    })
}

/// A name beside `path` (same directory, so the rename is atomic) for the video being written.
fn temporary_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.partial", std::process::id()))
}

/// The frames of a GIF (for tests and checks of what was written).
pub fn read_gif(path: &Path) -> Result<Vec<RgbImage>> {
    use image::AnimationDecoder;
    let bad = |e: &dyn std::fmt::Display| ExplainError::invalid(format!("reading {}: {e}", path.display()));
    let file = std::fs::File::open(path).map_err(|e| ExplainError::io(path, e))?;
    let decoder = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(file)).map_err(|e| bad(&e))?;
    let mut out = Vec::new();
    for frame in decoder.into_frames() {
        let buf = frame.map_err(|e| bad(&e))?.into_buffer();
        let (width, height) = buf.dimensions();
        let data = buf.into_raw().chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect();
        out.push(RgbImage { width, height, data });
    }
    Ok(out)
}
