//! The explanation server's API through tower `oneshot` (the real router, no socket): every
//! route's shape, the malformed-input battery (4xx with a message, never 5xx or a hang), auth,
//! and hot reload through the registry.

use crate::common::{fixtures, MODELS};
use axum::body::Body;
use axum::http::{Request, StatusCode};
use http_body_util::BodyExt;
use protosac_server::registry::Registry;
use protosac_server::{app, AppState};
use serde_json::Value;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tower::ServiceExt;

const PROTO: &str = MODELS[0];
const SAC: &str = MODELS[1];

fn models_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for f in [PROTO, SAC] {
        std::fs::copy(
            fixtures().join(format!("{f}.safetensors")),
            dir.path().join(format!("{f}.safetensors")),
        )
        .unwrap();
    }
    dir
}

fn state_for(dir: &Path, token: Option<&str>) -> AppState {
    let registry = Arc::new(Registry::new(dir.to_path_buf()));
    registry.refresh();
    AppState::new(registry, token.map(String::from))
}

struct Reply {
    status: StatusCode,
    content_type: String,
    body: Vec<u8>,
}

impl Reply {
    fn json(&self) -> Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&self.body)))
    }
    fn error(&self) -> String {
        self.json()["error"]
            .as_str()
            .unwrap_or_else(|| panic!("no error message: {}", String::from_utf8_lossy(&self.body)))
            .to_string()
    }
}

async fn send(
    state: &AppState,
    method: &str,
    uri: &str,
    body: Option<(&str, Vec<u8>)>,
    auth: Option<&str>,
) -> Reply {
    let mut req = Request::builder().method(method).uri(uri);
    if let Some(t) = auth {
        req = req.header("authorization", format!("Bearer {t}"));
    }
    let req = match body {
        Some((ct, b)) => req.header("content-type", ct).body(Body::from(b)).unwrap(),
        None => req.body(Body::empty()).unwrap(),
    };
    let res = app(state.clone()).oneshot(req).await.unwrap();
    let status = res.status();
    let content_type =
        res.headers().get("content-type").and_then(|v| v.to_str().ok()).unwrap_or("").to_string();
    let body = res.into_body().collect().await.unwrap().to_bytes().to_vec();
    Reply { status, content_type, body }
}

async fn get(state: &AppState, uri: &str) -> Reply {
    send(state, "GET", uri, None, None).await
}

async fn post_json(state: &AppState, uri: &str, body: &str) -> Reply {
    send(state, "POST", uri, Some(("application/json", body.as_bytes().to_vec())), None).await
}

#[tokio::test]
async fn routes_answer_with_the_documented_shapes() {
    let dir = models_dir();
    let s = state_for(dir.path(), None);

    assert_eq!(get(&s, "/healthz").await.json()["status"], "ok");
    let ready = get(&s, "/readyz").await;
    assert_eq!((ready.status, ready.json()["models"].as_u64()), (StatusCode::OK, Some(2)));
    let page = get(&s, "/").await;
    assert!(page.content_type.starts_with("text/html") && page.body.len() > 100);

    let models = get(&s, "/api/models").await.json();
    let ids: Vec<&str> = models.as_array().unwrap().iter().map(|m| m["id"].as_str().unwrap()).collect();
    assert_eq!(ids, [PROTO, SAC]);
    let m = &models[0];
    assert_eq!(
        (m["env"].as_str(), m["algo"].as_str(), m["n_prototypes"].as_u64()),
        (Some("Pendulum-v1"), Some("protosac"), Some(30))
    );
    assert_eq!(
        (m["obs_dim"].as_u64(), m["act_dim"].as_u64(), m["step"].as_u64()),
        (Some(3), Some(1), Some(30000))
    );
    let full = get(&s, &format!("/api/models/{PROTO}")).await.json();
    assert_eq!(full["config"]["algo"], "protosac");
    assert_eq!(full["config"]["sim_eps"], 1e-4);

    let protos = get(&s, &format!("/api/models/{PROTO}/prototypes?top=4")).await.json();
    let protos = protos.as_array().unwrap();
    assert_eq!(protos.len(), 4);
    assert!(protos.windows(2).all(|w| w[0]["tau"].as_f64() >= w[1]["tau"].as_f64()), "sorted by τ");
    for p in protos {
        for key in [
            "index",
            "tau",
            "mu",
            "sigma",
            "action_mode",
            "source_state",
            "source_step",
            "drift",
            "image_url",
        ] {
            assert!(p.get(key).is_some(), "prototype entry lacks {key}: {p}");
        }
        let png = get(&s, p["image_url"].as_str().unwrap()).await;
        assert_eq!((png.status, png.content_type.as_str()), (StatusCode::OK, "image/png"));
        assert_eq!(&png.body[..8], b"\x89PNG\r\n\x1a\n");
        let svg = get(&s, p["gaussian_url"].as_str().unwrap()).await;
        assert!(
            svg.content_type.starts_with("image/svg+xml")
                && String::from_utf8_lossy(&svg.body).contains("<polyline")
        );
    }
    let tau = get(&s, &format!("/api/models/{PROTO}/tau.svg")).await;
    assert_eq!(String::from_utf8_lossy(&tau.body).matches("<rect x=").count(), 30);

    // /explain equals the library's breakdown for the same state.
    let e = get(&s, &format!("/explain?state=0.3,-0.95,2.5&model={PROTO}&top=5")).await.json();
    let model = inspector_explain::Model::load(&dir.path().join(format!("{PROTO}.safetensors"))).unwrap();
    let want: Value = serde_json::from_str(
        &serde_json::to_string(
            &inspector_explain::explain(&model, PROTO, &[0.3, -0.95, 2.5], Some(5)).unwrap(),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(e, want);
    assert_eq!(e["prototypes"].as_array().unwrap().len(), 5);
    for key in [
        "model",
        "state",
        "latent",
        "action",
        "mean",
        "std",
        "most_active",
        "action_without_most_active",
        "deviation",
    ] {
        assert!(e.get(key).is_some(), "explanation lacks {key}");
    }
    let sac = get(&s, &format!("/explain?state=0.3,-0.95,2.5&model={SAC}")).await.json();
    assert!(sac["most_active"].is_null() && sac["action"].as_array().unwrap().len() == 1);

    let batch = post_json(
        &s,
        &format!("/api/models/{PROTO}/explain"),
        r#"{"states": [[1,0,0],[0.3,-0.95,2.5]], "top": 5}"#,
    )
    .await;
    assert_eq!(batch.status, StatusCode::OK);
    assert_eq!(batch.json()[1], want);

    let fid = get(&s, &format!("/api/models/{PROTO}/fidelity?episodes=2&seed=3")).await.json();
    assert_eq!((fid["episodes"].as_u64(), fid["n_states"].as_u64()), (Some(2), Some(400)));
    assert!(fid["fidelity"]["mean"].as_f64().unwrap() > 0.0);
    // The served report is the library's for the same model, episodes and seed (whose metrics
    // inspector-explain's tests check against hand-derived values); both through JSON text,
    // as serde_json's parser may round the last bit.
    let direct = inspector_explain::fidelity::fidelity(&model, 2, 3).unwrap();
    assert_eq!(fid, serde_json::from_str::<Value>(&serde_json::to_string(&direct).unwrap()).unwrap());
    assert_eq!(fid["deletion"]["k"].as_array().unwrap().len(), 31);

    // Pruning: 202 + job; poll until done; the cached job comes back for the same request.
    let sub = post_json(
        &s,
        &format!("/api/models/{PROTO}/pruning"),
        r#"{"episodes": 2, "seed": 1, "ks": [0, 10, 29]}"#,
    )
    .await;
    assert_eq!(sub.status, StatusCode::ACCEPTED, "{}", String::from_utf8_lossy(&sub.body));
    let job = sub.json()["id"].as_u64().unwrap();
    let deadline = Instant::now() + Duration::from_secs(300);
    let view = loop {
        let view = get(&s, &format!("/api/jobs/{job}")).await.json();
        if view["status"] == "done" || view["status"] == "failed" || Instant::now() > deadline {
            break view;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert_eq!(view["status"], "done", "{view}");
    let points = view["result"]["points"].as_array().unwrap();
    assert_eq!(points.iter().map(|p| p["kept"].as_u64().unwrap()).collect::<Vec<_>>(), [30, 20, 1]);
    assert_eq!(view["progress"]["done"], 3);
    let again = post_json(
        &s,
        &format!("/api/models/{PROTO}/pruning"),
        r#"{"episodes": 2, "seed": 1, "ks": [29, 0, 10]}"#,
    )
    .await;
    assert_eq!(again.json()["id"].as_u64(), Some(job), "same sweep → same (cached) job");
    let svg = get(&s, &format!("/api/models/{PROTO}/pruning.svg")).await;
    assert_eq!(svg.status, StatusCode::OK);
    let latest = get(&s, &format!("/api/models/{PROTO}/pruning")).await.json();
    assert_eq!(latest, view["result"]);

    // Metrics count requests per route template; the OpenAPI document lists every route.
    let metrics = String::from_utf8(get(&s, "/metrics").await.body).unwrap();
    assert!(metrics.contains(r#"protosac_http_requests_total{route="/api/models/{id}/prototypes/{i}/state.png",status="200"} 4"#), "{metrics}");
    assert!(
        metrics.contains(r#"protosac_http_request_duration_seconds_bucket{route="/explain",le="+Inf"} 2"#),
        "{metrics}"
    );
    let doc = get(&s, "/openapi.json").await.json();
    assert!(doc["openapi"].as_str().unwrap().starts_with("3."));
    let mut documented = protosac_server::openapi::paths();
    documented.sort();
    let mut routes: Vec<String> = protosac_server::ROUTES.iter().map(|r| r.to_string()).collect();
    routes.sort();
    assert_eq!(documented, routes);
}

#[tokio::test]
async fn malformed_input_gets_a_4xx_with_a_message() {
    let dir = models_dir();
    let s = state_for(dir.path(), None);
    let p = format!("/api/models/{PROTO}");
    let huge_query = format!("/explain?state={}", "1,".repeat(6000));
    // (method, URI, (content type, body), expected status, part of the expected message)
    type Case<'a> = (&'a str, String, Option<(&'a str, Vec<u8>)>, u16, &'a str);
    let cases: Vec<Case> = vec![
        ("GET", format!("/explain?state=1,0&model={PROTO}"), None, 400, "state has 2 values"),
        ("GET", format!("/explain?state=1,0,0,0&model={PROTO}"), None, 400, "state has 4 values"),
        ("GET", format!("/explain?state=1,NaN,0&model={PROTO}"), None, 400, "not a finite number"),
        ("GET", format!("/explain?state=1,inf,0&model={PROTO}"), None, 400, "not a finite number"),
        ("GET", format!("/explain?state=1,1e39,0&model={PROTO}"), None, 400, "not a finite number"),
        ("GET", format!("/explain?state=1,abc,0&model={PROTO}"), None, 400, "is not a number"),
        ("GET", format!("/explain?state=1,,0&model={PROTO}"), None, 400, "is not a number"),
        ("GET", format!("/explain?state=&model={PROTO}"), None, 400, "is empty"),
        ("GET", format!("/explain?model={PROTO}"), None, 400, "`state` is required"),
        ("GET", format!("/explain?state=1,0,0&state=1,0,0&model={PROTO}"), None, 400, "more than once"),
        (
            "GET",
            format!("/explain?state=1,0,0&model={PROTO}&colour=red"),
            None,
            400,
            "unknown query parameter `colour`",
        ),
        ("GET", format!("/explain?state=1,0,0&model={PROTO}&top=0"), None, 400, "at least 1"),
        ("GET", format!("/explain?state=1,0,0&model={PROTO}&top=-3"), None, 400, "whole number"),
        ("GET", huge_query, None, 414, "limit is 8192"),
        ("GET", "/explain?state=1,0,0".into(), None, 400, "`model` is required"),
        ("GET", "/explain?state=1,0,0&model=nope".into(), None, 404, "no model `nope`"),
        ("GET", "/api/models/..%2F..%2Fetc%2Fpasswd".into(), None, 400, "is not a model id"),
        ("GET", "/api/models/%2Fetc%2Fpasswd/tau.svg".into(), None, 400, "is not a model id"),
        ("GET", "/api/models/nope".into(), None, 404, "no model"),
        ("GET", format!("{p}/prototypes/30/state.png"), None, 404, "prototype 30 does not exist"),
        ("GET", format!("{p}/prototypes/99999999999999999999/gaussian.svg"), None, 400, "whole number"),
        ("GET", format!("{p}/prototypes/-1/gaussian.svg"), None, 400, "whole number"),
        ("GET", format!("{p}/prototypes?top=0"), None, 400, "between 1 and 1048576"),
        ("GET", format!("{p}/prototypes?top=2000000"), None, 400, "between 1 and 1048576"),
        ("GET", format!("/api/models/{SAC}/prototypes"), None, 400, "has no prototypes"),
        ("GET", format!("{p}/fidelity?episodes=201"), None, 400, "between 1 and 200"),
        ("GET", format!("{p}/fidelity?episodes=0"), None, 400, "between 1 and 200"),
        ("GET", format!("{p}/fidelity?episodes=1.5"), None, 400, "whole number"),
        ("GET", format!("{p}/fidelity?seed=-1"), None, 400, "whole number"),
        ("GET", format!("/api/models/{SAC}/fidelity"), None, 400, "has no prototypes"),
        (
            "POST",
            format!("{p}/pruning"),
            Some(("application/json", br#"{"episodes": 101}"#.to_vec())),
            400,
            "between 1 and 100",
        ),
        (
            "POST",
            format!("{p}/pruning"),
            Some(("application/json", br#"{"ks": [30]}"#.to_vec())),
            400,
            "remove every prototype",
        ),
        (
            "POST",
            format!("{p}/pruning"),
            Some(("application/json", br#"{"ks": []}"#.to_vec())),
            400,
            "`ks` is empty",
        ),
        (
            "POST",
            format!("{p}/pruning"),
            Some(("application/json", br#"{"episodes": "ten"}"#.to_vec())),
            422,
            "invalid JSON body",
        ),
        (
            "POST",
            format!("{p}/pruning"),
            Some(("application/json", br#"{"episodes": 3, "extra": 1}"#.to_vec())),
            422,
            "unknown field",
        ),
        (
            "POST",
            format!("{p}/pruning"),
            Some(("application/json", b"{not json".to_vec())),
            400,
            "invalid JSON body",
        ),
        ("POST", format!("{p}/pruning"), Some(("text/plain", b"{}".to_vec())), 415, "invalid JSON body"),
        (
            "POST",
            format!("{p}/explain"),
            Some(("application/json", br#"{"states": []}"#.to_vec())),
            400,
            "`states` is empty",
        ),
        (
            "POST",
            format!("{p}/explain"),
            Some(("application/json", br#"{"states": [[1, 0]]}"#.to_vec())),
            400,
            "states[0]: state has 2 values",
        ),
        (
            "POST",
            format!("{p}/explain"),
            Some(("application/json", br#"{"states": [[1, 0, "x"]]}"#.to_vec())),
            422,
            "invalid JSON body",
        ),
        (
            "POST",
            format!("{p}/explain"),
            Some(("application/json", br#"{"states": [[1, 0, 1e400]]}"#.to_vec())),
            400,
            "invalid JSON body",
        ),
        (
            "POST",
            format!("{p}/explain"),
            Some(("application/json", br#"[1, 2, 3]"#.to_vec())),
            422,
            "invalid JSON body",
        ),
        (
            "POST",
            format!("{p}/explain"),
            Some((
                "application/json",
                format!("{{\"states\": [{}]}}", vec!["[1,0,0]"; 1025].join(",")).into_bytes(),
            )),
            413,
            "limit is 1024",
        ),
        (
            "POST",
            format!("{p}/explain"),
            Some(("application/json", vec![b' '; 2 << 20])),
            413,
            "invalid JSON body",
        ),
        (
            "POST",
            format!("{p}/explain"),
            Some(("application/json", "[".repeat(100_000).into_bytes())),
            422,
            "invalid JSON body",
        ),
        ("DELETE", p.clone(), None, 405, "not allowed"),
        ("GET", "/api/jobs/12345".into(), None, 404, "no job 12345"),
        ("GET", "/api/jobs/abc".into(), None, 400, "whole number"),
        ("GET", format!("{p}/pruning.svg"), None, 404, "no finished pruning sweep"),
        ("GET", format!("{p}/pruning"), None, 404, "no finished pruning sweep"),
        ("GET", "/no/such/route".into(), None, 404, "no route GET /no/such/route"),
        ("GET", "/api/models?x=1".into(), None, 400, "unknown query parameter"),
    ];
    for (method, uri, body, status, needle) in cases {
        let r = send(&s, method, &uri, body, None).await;
        let shown = if uri.len() > 80 { format!("{}…", &uri[..80]) } else { uri.clone() };
        assert_eq!(r.status.as_u16(), status, "{method} {shown}: {}", String::from_utf8_lossy(&r.body));
        let msg = r.error();
        assert!(msg.contains(needle), "{method} {shown}: message `{msg}` should contain `{needle}`");
    }
}

#[tokio::test]
async fn token_guards_api_and_explain_only() {
    let dir = models_dir();
    let s = state_for(dir.path(), Some("s3cret"));
    let uri = format!("/explain?state=1,0,0&model={PROTO}");
    let none = send(&s, "GET", &uri, None, None).await;
    assert_eq!(none.status, StatusCode::UNAUTHORIZED);
    assert!(none.error().contains("Bearer"));
    assert_eq!(send(&s, "GET", &uri, None, Some("wrong")).await.status, StatusCode::UNAUTHORIZED);
    assert_eq!(send(&s, "GET", "/api/models", None, None).await.status, StatusCode::UNAUTHORIZED);
    assert_eq!(send(&s, "GET", &uri, None, Some("s3cret")).await.status, StatusCode::OK);
    assert_eq!(send(&s, "GET", "/api/models", None, Some("s3cret")).await.status, StatusCode::OK);
    for open in ["/", "/healthz", "/metrics", "/openapi.json"] {
        assert_eq!(send(&s, "GET", open, None, None).await.status, StatusCode::OK, "{open}");
    }
    // /readyz lists load failures (file names): behind the token when there is one.
    assert_eq!(send(&s, "GET", "/readyz", None, None).await.status, StatusCode::UNAUTHORIZED);
    assert_eq!(send(&s, "GET", "/readyz", None, Some("s3cret")).await.status, StatusCode::OK);
    // Non-loopback without a token is refused before binding.
    let o = protosac_server::ServeOptions {
        models: dir.path().into(),
        addr: "0.0.0.0:0".parse().unwrap(),
        token: None,
        poll: Duration::from_secs(1),
        limits: Default::default(),
        allow_hosts: Vec::new(),
        allow_remote: false,
        max_checkpoint_bytes: 1 << 20,
        heavy: Default::default(),
    };
    let err = protosac_server::check_options(&o).unwrap_err().to_string();
    assert!(err.contains("needs --token"), "{err}");
}

#[tokio::test]
async fn registry_reloads_new_changed_and_broken_files() {
    let dir = tempfile::tempdir().unwrap();
    let s = state_for(dir.path(), None);
    assert_eq!(get(&s, "/api/models").await.json(), serde_json::json!([]));

    // A new run appears (in a sub-directory, as `protosac train --out` writes it).
    std::fs::create_dir_all(dir.path().join("run/checkpoints")).unwrap();
    std::fs::copy(fixtures().join(format!("{PROTO}.safetensors")), dir.path().join("run/agent.safetensors"))
        .unwrap();
    std::fs::copy(
        fixtures().join(format!("{SAC}.safetensors")),
        dir.path().join("run/checkpoints/step_100.safetensors"),
    )
    .unwrap();
    std::fs::write(dir.path().join("run/.agent.safetensors.tmp-1"), b"half written").unwrap();
    assert_eq!(s.registry.refresh(), ["run:agent", "run:checkpoints:step_100"]);
    let listed = get(&s, "/api/models").await.json();
    assert_eq!(listed.as_array().unwrap().len(), 2, "temp files are not models: {listed}");
    let before = get(&s, "/explain?state=1,0,0&model=run:agent").await.json();
    assert_eq!(before["model"], "run:agent");

    // Unchanged files are not reloaded.
    assert!(s.registry.refresh().is_empty());

    // A broken replacement keeps the previous version serving, and says why.
    std::fs::write(
        dir.path().join("run/agent.safetensors"),
        b"\x10\x00\x00\x00\x00\x00\x00\x00{not a header}",
    )
    .unwrap();
    assert!(s.registry.refresh().is_empty());
    let ready = get(&s, "/readyz").await.json();
    let failure = &ready["failures"][0];
    assert_eq!(
        (failure["id"].as_str(), failure["serving_previous"].as_bool()),
        (Some("run:agent"), Some(true))
    );
    assert!(failure["error"].as_str().unwrap().contains("truncated or corrupt"), "{failure}");
    assert_eq!(get(&s, "/explain?state=1,0,0&model=run:agent").await.json(), before);

    // A good replacement (here: the SAC file) is swapped in with a new version.
    std::fs::copy(fixtures().join(format!("{SAC}.safetensors")), dir.path().join("run/agent.safetensors"))
        .unwrap();
    assert_eq!(s.registry.refresh(), ["run:agent"]);
    let m = get(&s, "/api/models/run:agent").await.json();
    assert_eq!((m["algo"].as_str(), m["version"].as_u64()), (Some("sac"), Some(2)));
    assert!(get(&s, "/readyz").await.json()["failures"].as_array().unwrap().is_empty());

    // A deleted file is dropped.
    std::fs::remove_file(dir.path().join("run/checkpoints/step_100.safetensors")).unwrap();
    s.registry.refresh();
    assert_eq!(get(&s, "/api/models/run:checkpoints:step_100").await.status, StatusCode::NOT_FOUND);
}
