//! Image observations end to end, on CarRacing-v3 through the Gymnasium bridge: tiny SAC and
//! ProtoSAC runs train NatureCNN encoders into checkpoints; the torch-free forward (what the
//! server and reports run) equals tch on real frames; `protosac explain --state-file` reads a
//! PNG frame; the real server explains a frame over POST, says how to when a GET is too long,
//! and serves a prototype's source frame as its image.

use crate::common::{close, protosac_command, repo, script, start_server, venv_command, Kill};
use inspector_core::envs::{make_env, RgbImage};
use inspector_core::eval::{load_policy, Policy, ProtoPolicy};
use inspector_core::explain::Model;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::Duration;
use tch::{Device, Tensor};

const ENV: &str = "CarRacing-v3";
const OBS: usize = 96 * 96 * 3;

fn train(algo: &str, out: &Path) -> PathBuf {
    let status = protosac_command()
        .args(["train", "--env", ENV, "--algo", algo, "--steps", "140", "--seed", "3", "--threads", "1"])
        .args(["--out", out.to_str().unwrap(), "--eval-episodes", "0", "--record", "none"])
        .args(["--prototypes", "4", "--hp", "learning_starts=100", "--hp", "batch_size=8"])
        .args(["--hp", "buffer_size=500", "--hp", "policy_kwargs=dict(net_arch=[32, 32])"])
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success(), "protosac train --env {ENV} --algo {algo} failed");
    out.join("agent.safetensors")
}

/// Real frames: the first steps of two tracks, driving with some gas and steering.
fn frames() -> Vec<f32> {
    let mut env = make_env(ENV).unwrap();
    let mut out = Vec::new();
    for seed in [5, 6] {
        env.reset(Some(seed)).unwrap();
        for k in 0..60 {
            let step = env.step(&[((k as f32) * 0.3).sin(), 0.6, 0.0]).unwrap();
            if k % 20 == 19 {
                out.extend(step.obs);
            }
        }
    }
    out
}

#[test]
fn carracing_cnn_models_train_explain_and_serve() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    let proto_path = train("protosac", &models.join("proto"));
    let sac_path = train("sac", &models.join("sac"));
    let obs = frames();
    let n = obs.len() / OBS;
    assert_eq!(n, 6);

    // The checkpoint says what the CNN is; its tensors carry SB3's names.
    let proto = Model::load(&proto_path).unwrap();
    let spec = proto.image_encoder().expect("a CNN encoder").clone();
    assert_eq!((spec.height, spec.width, spec.channels, spec.features_dim), (96, 96, 3, 512));
    let net = proto.proto().unwrap();

    // Torch-free vs tch, ProtoSAC: latents, weights and actions on real frames.
    let tch_proto = ProtoPolicy::load(&proto_path, Device::Cpu).unwrap();
    let x = Tensor::from_slice(&obs).view([n as i64, OBS as i64]);
    let z = Vec::<f32>::try_from(tch_proto.encode(&x).flatten(0, -1)).unwrap();
    let w = Vec::<f32>::try_from(tch_proto.forward(&x, None).weights.flatten(0, -1)).unwrap();
    let h = net.latent_dim;
    for i in 0..n {
        let zi = net.latent(&obs[i * OBS..(i + 1) * OBS]);
        close(&zi, &z[i * h..(i + 1) * h], 1e-4, "latent");
        let mix = net.output(&net.similarities(&zi), None);
        close(&mix.weights, &w[i * net.n..(i + 1) * net.n], 1e-4, "weights");
    }
    close(
        &proto.deterministic_actions(&obs, n),
        &tch_proto.deterministic_actions(&obs, n),
        1e-4,
        "protosac action",
    );
    // Source states are raw frames (whole numbers 0–255, the replay buffer keeps bytes).
    let src = net.source_states.as_ref().expect("source states");
    assert!(src[..OBS].iter().all(|v| v.fract() == 0.0 && (0.0..=255.0).contains(v)));

    // SAC: the actor's own CNN.
    let sac = Model::load(&sac_path).unwrap();
    assert!(sac.image_encoder().is_some());
    let tch_sac = load_policy(&sac_path, Device::Cpu).unwrap();
    close(&sac.deterministic_actions(&obs, n), &tch_sac.deterministic_actions(&obs, n), 1e-4, "sac action");

    // docs/checkpoint-format.md's NumPy recipe (scripts/numpy_policy.py) on both checkpoints.
    let obs_file = dir.path().join("frames.json");
    let two: Vec<&[f32]> = obs.chunks(OBS).take(2).collect();
    std::fs::write(&obs_file, serde_json::to_string(&two).unwrap()).unwrap();
    for (path, model) in [(&proto_path, &proto), (&sac_path, &sac)] {
        let out = venv_command("python")
            .arg(script("numpy_policy.py"))
            .args([path.to_str().unwrap(), obs_file.to_str().unwrap()])
            .output()
            .expect("the venv's python (make setup creates it)");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let numpy: Vec<Vec<f32>> = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(numpy.len(), two.len(), "one NumPy action per frame");
        for (k, a) in numpy.iter().enumerate() {
            let ours = model.info.action_space.unscale(&model.deterministic_actions(two[k], 1));
            close(a, &ours, 1e-4, "numpy action");
        }
    }

    // `protosac explain --state-file frame.png` explains the frame the PNG holds.
    let frame = &obs[..OBS];
    let img = RgbImage { width: 96, height: 96, data: frame.iter().map(|&v| v as u8).collect() };
    let png = dir.path().join("frame.png");
    std::fs::write(&png, img.to_png()).unwrap();
    let out = protosac_command()
        .args(["explain", "--model", proto_path.to_str().unwrap(), "--state-file", png.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let e: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let action: Vec<f32> =
        e["action"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
    // `action` is in env units: CarRacing's gas and brake live in [0, 1].
    let want = proto.info.action_space.unscale(&proto.deterministic_actions(frame, 1));
    close(&action, &want, 1e-5, "explain --state-file action");
    let bad = dir.path().join("small.png");
    std::fs::write(&bad, RgbImage { width: 4, height: 4, data: vec![0; 48] }.to_png()).unwrap();
    let out = protosac_command()
        .args(["explain", "--model", proto_path.to_str().unwrap(), "--state-file", bad.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("48 values"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // The real server on both runs.
    let server = start_server(&models, &[]);
    let base = server.url.clone();
    let agent = crate::common::http();
    let body = serde_json::json!({ "states": [frame] }).to_string();
    let mut r = agent
        .post(&format!("{base}/api/models/proto:agent/explain"))
        .header("content-type", "application/json")
        .send(body.as_bytes())
        .unwrap();
    let text = r.body_mut().read_to_string().unwrap();
    assert_eq!(r.status().as_u16(), 200, "{text}");
    let served: serde_json::Value = serde_json::from_str(&text).unwrap();
    let served_action: Vec<f32> =
        served[0]["action"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
    close(&served_action, &action, 1e-6, "served action");
    assert_eq!(served[0]["prototypes"].as_array().unwrap().len(), 4);

    // A frame does not fit in a GET query: 414, saying to POST (a sixth of one is enough; a
    // whole one is beyond what the HTTP client itself sends).
    let q: Vec<String> = frame[..OBS / 6].iter().map(|v| v.to_string()).collect();
    let mut r = agent.get(&format!("{base}/explain?model=proto:agent&state={}", q.join(","))).call().unwrap();
    assert_eq!(r.status().as_u16(), 414);
    assert!(r.body_mut().read_to_string().unwrap().contains("POST /api/models/{id}/explain"));

    // A prototype's image is its source frame, pixel for pixel.
    let mut r = agent.get(&format!("{base}/api/models/proto:agent/prototypes/0/state.png")).call().unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let img = RgbImage::from_png(&r.body_mut().read_to_vec().unwrap()).unwrap();
    assert_eq!((img.width, img.height), (96, 96));
    let want: Vec<u8> = src[..OBS].iter().map(|&v| v as u8).collect();
    assert!(img.data == want, "state.png differs from the source frame");

    // The dashboard in chromium: a canvas instead of 27,648 sliders, frames explained over POST.
    let root = repo();
    assert!(
        root.join("tests/browser/node_modules/playwright-core/package.json").exists(),
        "tests/browser/node_modules/playwright-core is missing: run `make setup-test`"
    );
    let mut node = Kill(
        std::process::Command::new("node")
            .args(["tests/browser/image_model.mjs", &base, "proto:agent"])
            .current_dir(&root)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("node (run `make setup-test`)"),
    );
    let status = node.wait_exit("the browser check", Duration::from_secs(150));
    let mut text = String::new();
    use std::io::Read;
    node.0.stdout.take().unwrap().read_to_string(&mut text).unwrap();
    node.0.stderr.take().unwrap().read_to_string(&mut text).unwrap();
    assert!(status.success() && text.contains("PASS: image model dashboard"), "{text}");
}
