//! The explained-episode API through the real router in-process (tower `oneshot`): the JSON
//! shape of `GET /api/models/{id}/episode`, determinism for a seed, the frame PNGs, the errors.

use crate::common::{fixture_dir, MODELS};
use axum::body::Body;
use axum::http::{Request, StatusCode};
use http_body_util::BodyExt;
use inspector_envs::RgbImage;
use protosac_server::registry::Registry;
use protosac_server::{app, AppState};
use serde_json::Value;
use std::sync::Arc;
use tower::ServiceExt;

const PROTO: &str = MODELS[0];
const SAC: &str = MODELS[1];

async fn get(state: &AppState, uri: &str) -> (StatusCode, String, Vec<u8>) {
    let req = Request::builder().uri(uri).body(Body::empty()).unwrap();
    let res = app(state.clone()).oneshot(req).await.unwrap();
    let status = res.status();
    let ct = res.headers().get("content-type").and_then(|v| v.to_str().ok()).unwrap_or("").to_string();
    (status, ct, res.into_body().collect().await.unwrap().to_bytes().to_vec())
}

async fn get_json(state: &AppState, uri: &str) -> (StatusCode, Value) {
    let (status, _, body) = get(state, uri).await;
    let v = serde_json::from_slice(&body)
        .unwrap_or_else(|e| panic!("{uri}: not JSON ({e}): {}", String::from_utf8_lossy(&body)));
    (status, v)
}

fn serving() -> (tempfile::TempDir, AppState) {
    let dir = fixture_dir();
    let registry = Arc::new(Registry::new(dir.path().to_path_buf()));
    registry.refresh();
    (dir, AppState::new(registry, None))
}

#[tokio::test]
async fn an_episode_has_every_step_explained_and_is_the_same_for_a_seed() {
    let (_dir, s) = serving();
    let (status, ep) = get_json(&s, &format!("/api/models/{PROTO}/episode?seed=5")).await;
    assert_eq!(status, StatusCode::OK, "{ep}");
    assert_eq!(ep["model"], PROTO);
    assert_eq!(ep["version"], 1);
    assert_eq!(ep["env_id"], "Pendulum-v1");
    assert_eq!(ep["seed"], 5);
    // Pendulum's time limit is the default budget, and it truncates.
    assert_eq!(ep["length"], 200);
    assert_eq!((ep["terminated"].as_bool(), ep["truncated"].as_bool()), (Some(false), Some(true)));
    let k = ep["n_prototypes"].as_u64().unwrap() as usize;
    assert!(k > 0);
    assert_eq!(ep["frames"], true);
    assert_eq!(ep["frame_url"], format!("/api/models/{PROTO}/episode/frames/{{t}}.png?seed=5"));
    let steps = ep["steps"].as_array().unwrap();
    assert_eq!(steps.len(), 200);
    let mut sum = 0.0;
    for (t, st) in steps.iter().enumerate() {
        assert_eq!(st["t"], t as u64);
        assert_eq!(st["state"].as_array().unwrap().len(), 3);
        assert_eq!(st["action"].as_array().unwrap().len(), 1);
        sum += st["reward"].as_f64().unwrap();
        assert!((st["return_so_far"].as_f64().unwrap() - sum).abs() < 1e-6);
        let w: Vec<f64> = st["weights"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert_eq!(w.len(), k);
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-4);
        let top = st["most_active"].as_u64().unwrap() as usize;
        assert!(w.iter().all(|&x| x <= w[top]));
        assert_eq!(st["action_without_most_active"].as_array().unwrap().len(), 1);
    }
    assert!((ep["return"].as_f64().unwrap() - sum).abs() < 1e-6);
    // Step 7's numbers are /explain's for its state.
    let state: Vec<String> =
        steps[7]["state"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap().to_string()).collect();
    let (_, e) = get_json(&s, &format!("/explain?model={PROTO}&state={}", state.join(","))).await;
    assert_eq!(e["action"], steps[7]["action"]);
    assert_eq!(e["most_active"], steps[7]["most_active"]);
    assert_eq!(e["action_without_most_active"], steps[7]["action_without_most_active"]);

    // The same seed gives the same episode (from a fresh server too: not only the cache),
    // another seed another one.
    let (_dir2, fresh) = serving();
    let (_, again) = get_json(&fresh, &format!("/api/models/{PROTO}/episode?seed=5")).await;
    assert_eq!(again, ep);
    let (_, other) = get_json(&s, &format!("/api/models/{PROTO}/episode?seed=6")).await;
    assert_ne!(other["steps"][0]["state"], ep["steps"][0]["state"]);
    // A budget cuts the episode to a prefix of the same one; its frame URL carries the budget.
    let (_, short) = get_json(&s, &format!("/api/models/{PROTO}/episode?seed=5&max_steps=12")).await;
    assert_eq!((short["length"].as_u64(), short["truncated"].as_bool()), (Some(12), Some(true)));
    assert_eq!(short["steps"].as_array().unwrap()[..], steps[..12]);
    assert_eq!(
        short["frame_url"],
        format!("/api/models/{PROTO}/episode/frames/{{t}}.png?seed=5&max_steps=12")
    );
}

#[tokio::test]
async fn a_frame_is_the_env_render_of_that_step() {
    let (_dir, s) = serving();
    let (_, ep) = get_json(&s, &format!("/api/models/{PROTO}/episode?seed=2")).await;
    for t in [0usize, 199] {
        let url = ep["frame_url"].as_str().unwrap().replace("{t}", &t.to_string());
        let (status, ct, png) = get(&s, &url).await;
        assert_eq!((status, ct.as_str()), (StatusCode::OK, "image/png"), "{}", String::from_utf8_lossy(&png));
        let img = RgbImage::from_png(&png).unwrap();
        assert_eq!((img.width, img.height), (500, 500));
        // The native renderer's frame of that step's state.
        let state: Vec<f32> =
            ep["steps"][t]["state"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
        let direct = inspector_envs::make_env("Pendulum-v1").unwrap().render_obs(&state).unwrap();
        assert!(img == direct, "frame {t} is not the render of its state");
    }
    let (status, _, _) = get(&s, &format!("/api/models/{PROTO}/episode/frames/3.png?seed=2")).await;
    assert_eq!(status, StatusCode::OK);
}

#[tokio::test]
async fn a_sac_episode_has_null_prototype_fields() {
    let (_dir, s) = serving();
    let (status, ep) = get_json(&s, &format!("/api/models/{SAC}/episode?seed=0&max_steps=20")).await;
    assert_eq!(status, StatusCode::OK, "{ep}");
    assert_eq!(ep["n_prototypes"], 0);
    assert_eq!(ep["length"], 20);
    for st in ep["steps"].as_array().unwrap() {
        assert!(st["weights"].is_null() && st["most_active"].is_null());
        assert!(st["action_without_most_active"].is_null());
    }
}

#[tokio::test]
async fn bad_episode_requests_get_a_json_error() {
    let (_dir, s) = serving();
    let p = format!("/api/models/{PROTO}");
    let cases: Vec<(String, u16, &str)> = vec![
        ("/api/models/nope/episode?seed=0".into(), 404, "no model `nope`"),
        ("/api/models/nope/episode/frames/0.png?seed=0".into(), 404, "no model `nope`"),
        (format!("{p}/episode"), 400, "`seed` is required"),
        (format!("{p}/episode?seed=-1"), 400, "`seed` must be a whole number"),
        (format!("{p}/episode?seed=abc"), 400, "`seed` must be a whole number"),
        (format!("{p}/episode?seed=4294967296"), 400, "`seed` must be between 0 and 4294967295"),
        (format!("{p}/episode?seed=0&max_steps=0"), 400, "`max_steps` must be between 1 and 2000"),
        (format!("{p}/episode?seed=0&max_steps=2001"), 400, "`max_steps` must be between 1 and 2000"),
        (format!("{p}/episode?seed=0&steps=3"), 400, "unknown query parameter `steps`"),
        (format!("{p}/episode/frames/200.png?seed=0"), 404, "step 200 is out of range"),
        (format!("{p}/episode/frames/10.png?seed=0&max_steps=10"), 404, "step 10 is out of range"),
        (format!("{p}/episode/frames/x.png?seed=0"), 400, "`step t` must be a whole number"),
        (format!("{p}/episode/frames/3?seed=0"), 404, "frames are PNG images"),
        (format!("{p}/episode/frames/3.png"), 400, "`seed` is required"),
    ];
    for (uri, want, message) in cases {
        let (status, body) = get_json(&s, &uri).await;
        assert_eq!(status.as_u16(), want, "{uri}: {body}");
        let got = body["error"].as_str().unwrap_or_else(|| panic!("{uri}: no error: {body}"));
        assert!(got.contains(message), "{uri}: `{got}` lacks `{message}`");
    }
}
