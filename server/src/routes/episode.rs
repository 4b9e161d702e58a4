//! Explained episodes: `GET /api/models/{id}/episode?seed=S[&max_steps=N]` rolls out one
//! deterministic episode (inspector_explain::episode) and answers every step's state, action,
//! reward, weights P, most active prototype and action without it;
//! `GET /api/models/{id}/episode/frames/{t}.png?seed=S` is step t's env frame. Rollouts run on
//! the server's bounded heavy pool (crate::heavy: identical requests in flight share one, a
//! rollout nobody waits for any more is cancelled) and are cached per (model, version, seed,
//! max_steps); a new version of a model drops its old entries.

use super::model;
use crate::error::{ApiError, ApiResult};
use crate::params::{check_range, parse_int, Query};
use crate::registry::{Loaded, Registry};
use crate::AppState;
use axum::extract::{Path, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use inspector_explain::episode::{rollout_episode, Episode, EpisodeFrames, MAX_EPISODE_STEPS};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::sync::{Arc, Mutex, Weak};

/// Episodes kept in the cache (a bridged env's episode holds its frames as PNG, tens of MB for
/// 1000 MuJoCo steps); the oldest goes first.
pub const MAX_CACHED_EPISODES: usize = 16;

/// (model id, model version, seed, max_steps as asked).
pub type EpisodeKey = (String, u64, u64, Option<usize>);

/// A rolled-out episode, its frames, and its JSON answer (serialised once).
pub struct CachedEpisode {
    pub episode: Episode,
    pub frames: EpisodeFrames,
    pub json: Vec<u8>,
}

/// The episode cache, in insertion order, bounded. Entries belong to the registry that served
/// the model (so two servers in one process, as the tests run them, never share one); it lives
/// here rather than in the `Caches` of lib.rs, which another change is reworking.
struct EpisodeCache {
    entries: VecDeque<(Weak<Registry>, EpisodeKey, Arc<CachedEpisode>)>,
}

static CACHE: Mutex<EpisodeCache> = Mutex::new(EpisodeCache { entries: VecDeque::new() });

impl EpisodeCache {
    fn get(&self, registry: &Arc<Registry>, key: &EpisodeKey) -> Option<Arc<CachedEpisode>> {
        let me = Arc::downgrade(registry);
        self.entries.iter().find(|(r, k, _)| r.ptr_eq(&me) && k == key).map(|(_, _, e)| e.clone())
    }

    /// Inserts, first dropping the entries whose registry is gone or no longer serves their
    /// model version, then the oldest beyond [`MAX_CACHED_EPISODES`].
    fn insert(&mut self, registry: &Arc<Registry>, key: EpisodeKey, entry: Arc<CachedEpisode>) {
        self.entries
            .retain(|(r, k, _)| r.upgrade().is_some_and(|r| r.get(&k.0).is_some_and(|l| l.version == k.1)));
        let me = Arc::downgrade(registry);
        self.entries.retain(|(r, k, _)| !(r.ptr_eq(&me) && k == &key));
        self.entries.push_back((me, key, entry));
        while self.entries.len() > MAX_CACHED_EPISODES {
            self.entries.pop_front();
        }
    }
}

fn cached(registry: &Arc<Registry>, key: &EpisodeKey) -> Option<Arc<CachedEpisode>> {
    CACHE.lock().unwrap_or_else(|p| p.into_inner()).get(registry, key)
}

/// `?seed=S&max_steps=N` (S in 0..=2³²−1, required; N in 1..=2000, default the env's time limit).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeQuery {
    seed: u64,
    max_steps: Option<u64>,
}

/// The answer of `GET /api/models/{id}/episode`.
#[derive(Serialize)]
struct EpisodeAnswer<'a> {
    model: &'a str,
    version: u64,
    #[serde(flatten)]
    episode: &'a Episode,
    /// Whether `frame_url` serves frames.
    frames: bool,
    /// The frame route with a literal `{t}` for the step.
    frame_url: Option<String>,
}

fn parse_query(q: &EpisodeQuery) -> ApiResult<(u64, Option<usize>)> {
    let seed = check_range(q.seed, "seed", 0, u32::MAX as u64)?;
    let max_steps =
        q.max_steps.map(|n| check_range(n, "max_steps", 1, MAX_EPISODE_STEPS as u64)).transpose()?;
    Ok((seed, max_steps.map(|n| n as usize)))
}

/// The cached episode for this model version, seed and budget, rolled out when missing.
async fn episode_of(
    state: &AppState,
    l: &Arc<Loaded>,
    seed: u64,
    max_steps: Option<usize>,
) -> ApiResult<Arc<CachedEpisode>> {
    let key = (l.id.clone(), l.version, seed, max_steps);
    if let Some(e) = cached(&state.registry, &key) {
        return Ok(e);
    }
    let (id, version, model) = (l.id.clone(), l.version, l.model.clone());
    // The key names everything the episode depends on: identical requests share one rollout.
    let job = format!("episode|{id}|{version}|{seed}|{max_steps:?}");
    let entry: Arc<CachedEpisode> = state
        .heavy
        .run("episode", Some(job), move |cancel| {
            let (episode, frames) = rollout_episode(&model, seed, max_steps, true, Some(cancel))?;
            let frame_url = frames.available().then(|| {
                let budget = max_steps.map(|n| format!("&max_steps={n}")).unwrap_or_default();
                format!("/api/models/{id}/episode/frames/{{t}}.png?seed={seed}{budget}")
            });
            let answer = EpisodeAnswer {
                model: &id,
                version,
                episode: &episode,
                frames: frames.available(),
                frame_url,
            };
            let json = serde_json::to_vec(&answer).map_err(|e| ApiError::Internal(e.to_string()))?;
            Ok(CachedEpisode { episode, frames, json })
        })
        .await?;
    CACHE.lock().unwrap_or_else(|p| p.into_inner()).insert(&state.registry, key, entry.clone());
    Ok(entry)
}

/// `GET /api/models/{id}/episode?seed=S[&max_steps=N]`.
pub async fn episode(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<EpisodeQuery>,
) -> ApiResult<Response> {
    let (seed, max_steps) = parse_query(&q)?;
    let l = model(&state, &id)?;
    let e = episode_of(&state, &l, seed, max_steps).await?;
    Ok(([(header::CONTENT_TYPE, "application/json")], e.json.clone()).into_response())
}

/// `GET /api/models/{id}/episode/frames/{t}.png?seed=S[&max_steps=N]`: step t's env frame.
pub async fn frame(
    State(state): State<AppState>,
    Path((id, t)): Path<(String, String)>,
    Query(q): Query<EpisodeQuery>,
) -> ApiResult<Response> {
    let (seed, max_steps) = parse_query(&q)?;
    let Some(t) = t.strip_suffix(".png") else {
        return Err(ApiError::NotFound(format!(
            "frames are PNG images: /api/models/{id}/episode/frames/{{t}}.png, not `{t}`"
        )));
    };
    let t = parse_int(t, "step t", 0, u64::MAX)?;
    let l = model(&state, &id)?;
    let e = episode_of(&state, &l, seed, max_steps).await?;
    if t >= e.episode.length as u64 {
        return Err(ApiError::NotFound(format!(
            "step {t} is out of range: the episode of `{id}` with seed {seed} has {} steps (0..{})",
            e.episode.length,
            e.episode.length.saturating_sub(1)
        )));
    }
    if !e.frames.available() {
        return Err(ApiError::NotFound(format!("the episode of `{id}` has no frames")));
    }
    let entry = e.clone();
    let job = format!("episode-frame|{}|{}|{seed}|{max_steps:?}|{t}", l.id, l.version);
    let png: Arc<Vec<u8>> = state
        .heavy
        .run("episode_frame", Some(job), move |_| Ok(entry.frames.frame_png(&entry.episode, t as usize)?))
        .await?;
    Ok(([(header::CONTENT_TYPE, "image/png")], png.as_ref().clone()).into_response())
}
