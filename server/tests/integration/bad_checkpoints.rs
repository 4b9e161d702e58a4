//! Overflow and broken checkpoints against the real `protosac-serve` (issue 19, part 3): a state
//! whose computation overflows gets a 4xx naming the quantity, never nulls or made-up numbers;
//! checkpoints with NaN/inf tensors or an inconsistent config are refused at startup and while
//! serving (listed under `/readyz` failures, the previous version kept serving).

use crate::common::{fixtures, heavy, http, Launch, Server};
use serde_json::Value;
use std::path::Path;
use std::time::{Duration, Instant};

// The broken variants are shared with the CLI's tests (`protosac explain/eval/report` refuse the
// same files with the same messages).
#[path = "../../../tests/support/broken_checkpoints.rs"]
mod broken_checkpoints;
pub use broken_checkpoints::with_config;
use broken_checkpoints::{broken, PROTO};

pub fn get_json(url: &str) -> (u16, Value) {
    let mut res = http().get(url).call().unwrap();
    let status = res.status().as_u16();
    let text = res.body_mut().read_to_string().unwrap();
    (status, serde_json::from_str(&text).unwrap_or_else(|e| panic!("{url}: not JSON ({e}): {text}")))
}

fn copy_fixture(dir: &Path, name: &str) {
    std::fs::copy(fixtures().join(format!("{name}.safetensors")), dir.join(format!("{name}.safetensors")))
        .unwrap();
}

#[test]
fn an_overflowing_state_gets_a_4xx_that_names_the_quantity() {
    let _g = heavy();
    let models = tempfile::tempdir().unwrap();
    copy_fixture(models.path(), PROTO);
    copy_fixture(models.path(), "pendulum-sac-seed0");
    let s = Server::launch(Launch { models, ..Default::default() });
    let (status, v) = get_json(&format!("{}/explain?model={PROTO}&state=1e38,0,0", s.url));
    assert_eq!(status, 422, "{v}");
    let err = v["error"].as_str().unwrap();
    assert!(err.contains("latent z") && err.contains("f32"), "{err}");
    // The batch route says which state.
    let mut res = http()
        .post(&format!("{}/api/models/{PROTO}/explain", s.url))
        .header("content-type", "application/json")
        .send(r#"{"states": [[1, 0, 0], [1e38, 0, 0]]}"#)
        .unwrap();
    assert_eq!(res.status().as_u16(), 422);
    let body = res.body_mut().read_to_string().unwrap();
    assert!(body.contains("states[1]") && body.contains("latent z"), "{body}");
    // SAC at 1e38: an error or a finite answer, never a null where a number belongs.
    let (status, v) = get_json(&format!("{}/explain?model=pendulum-sac-seed0&state=1e38,0,0", s.url));
    let numbers_are_numbers = ["latent", "action", "mean", "std"]
        .iter()
        .all(|k| v[k].as_array().is_some_and(|xs| xs.iter().all(|x| x.as_f64().is_some_and(f64::is_finite))));
    assert!(status == 422 || (status == 200 && numbers_are_numbers), "{status} {v}");
    // Ordinary states still answer.
    assert_eq!(get_json(&format!("{}/explain?model={PROTO}&state=1,0,0", s.url)).0, 200);
}

#[test]
fn broken_checkpoints_are_refused_at_startup_and_listed_under_readyz() {
    let _g = heavy();
    let models = tempfile::tempdir().unwrap();
    copy_fixture(models.path(), PROTO);
    let cases = broken();
    for (stem, bytes, _) in &cases {
        std::fs::write(models.path().join(format!("{stem}.safetensors")), bytes).unwrap();
    }
    let s = Server::launch(Launch { models, ..Default::default() });
    let (_, ready) = get_json(&format!("{}/readyz", s.url));
    assert_eq!(ready["models"], 1, "{ready}");
    let failures = ready["failures"].as_array().unwrap();
    for (stem, _, says) in &cases {
        let f = failures
            .iter()
            .find(|f| f["id"] == *stem)
            .unwrap_or_else(|| panic!("{stem} not listed under failures: {ready}"));
        let err = f["error"].as_str().unwrap();
        assert!(err.contains(says), "{stem}: `{err}` does not say `{says}`");
        assert!(err.starts_with(&format!("{stem}.safetensors: ")), "{stem}: {err}");
        assert_eq!(f["serving_previous"], false);
    }
    assert!(!ready.to_string().contains("/tmp/"), "an absolute path in /readyz: {ready}");
}

#[test]
fn a_broken_reload_keeps_the_previous_version_serving() {
    let _g = heavy();
    let models = tempfile::tempdir().unwrap();
    copy_fixture(models.path(), PROTO);
    let dir = models.path().to_path_buf();
    let s = Server::launch(Launch { models, ..Default::default() });
    let explain = format!("{}/explain?model={PROTO}&state=1,0,0", s.url);
    let (_, before) = get_json(&explain);
    for (stem, bytes, says) in broken() {
        // An atomic replace, as the trainer writes.
        let tmp = dir.join(format!(".{stem}.tmp"));
        std::fs::write(&tmp, &bytes).unwrap();
        std::fs::rename(&tmp, dir.join(format!("{PROTO}.safetensors"))).unwrap();
        let deadline = Instant::now() + Duration::from_secs(30);
        let failure = loop {
            let (_, ready) = get_json(&format!("{}/readyz", s.url));
            let found = ready["failures"]
                .as_array()
                .unwrap()
                .iter()
                .find(|f| f["id"] == PROTO && f["error"].as_str().is_some_and(|e| e.contains(says)))
                .cloned();
            if let Some(f) = found {
                break f;
            }
            assert!(Instant::now() < deadline, "{stem}: never reported under /readyz: {ready}");
            std::thread::sleep(Duration::from_millis(100));
        };
        assert_eq!(failure["serving_previous"], true, "{stem}: {failure}");
        let (status, now) = get_json(&explain);
        assert_eq!(status, 200, "{stem}: {now}");
        assert_eq!(now, before, "{stem}: the previous version must keep answering the same");
    }
}
