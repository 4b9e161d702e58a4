//! Training recordings read back with the formats' own readers: the Python `mcap` package and
//! rerun-sdk 0.36.3 (`rerun rrd verify`, `rerun.experimental.RrdReader`), both in the managed
//! venv (`scripts/setup-venv.sh --test`), through `scripts/read_recording.py`. Values are
//! checked against what the trainer reported: monitor.csv, prototype_events.jsonl, the final
//! checkpoint and the printed evaluation. Also: a killed run leaves readable files, Ctrl-C
//! finishes them, a failing sink never stops training, and recording leaves training unchanged.
//! The .rrd's viewer layout: `blueprint`.

mod blueprint;

use crate::common::{protosac_command, script, venv_command};
use serde_json::Value;
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The tiny ProtoSAC configuration: 6 prototypes, a short warm-up, a replacement every
/// episode.
#[rustfmt::skip]
const TINY_PROTOSAC: &[&str] = &[
    "--env", "Pendulum-v1", "--algo", "protosac", "--seed", "3", "--prototypes", "6",
    "--hp", "learning_starts=100", "--hp", "batch_size=32", "--hp", "warmup_updates=50",
    "--hp", "replace_every_episodes=1", "--hp", "encoder_arch=[32]", "--hp", "latent_dim=8",
    "--hp", "policy_kwargs=dict(net_arch=[32, 32])", "--hp", "candidate_pool=64",
];

/// `protosac --threads 1 train`; updates and prototypes are recorded every 20 updates unless
/// `extra` says otherwise.
fn train_command(out: &Path, steps: &str, config: &[&str], extra: &[&str]) -> Command {
    let mut c = protosac_command();
    c.args(["--threads", "1", "train", "--steps", steps, "--out", out.to_str().unwrap()]);
    c.args(config).args(extra);
    if !config.contains(&"--record-every") && !extra.contains(&"--record-every") {
        c.args(["--record-every", "20"]);
    }
    c
}

fn train(out: &Path, steps: &str, config: &[&str], extra: &[&str]) -> Output {
    let o = train_command(out, steps, config, extra).output().expect("run protosac");
    assert!(o.status.success(), "protosac train failed: {}", String::from_utf8_lossy(&o.stderr));
    o
}

/// `scripts/read_recording.py KIND FILE`: the file as its own reader sees it.
fn read(kind: &str, file: &Path) -> Value {
    let script = script("read_recording.py");
    let o = venv_command("python")
        .arg(&script)
        .args([kind, file.to_str().unwrap()])
        .output()
        .expect("run the venv's python (make setup-test installs mcap and rerun-sdk)");
    assert!(o.status.success(), "read_recording.py {kind}: {}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("JSON from read_recording.py")
}

/// `rerun rrd verify FILE`: (success, output).
fn rrd_verify(file: &Path) -> (bool, String) {
    let o = venv_command("rerun").args(["rrd", "verify", file.to_str().unwrap()]).output().expect("rerun");
    (
        o.status.success(),
        format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr)),
    )
}

/// monitor.csv rows: (return, length).
fn monitor(run: &Path) -> Vec<(f64, u64)> {
    let text = std::fs::read_to_string(run.join("monitor.csv")).unwrap();
    text.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].parse().unwrap(), f[1].parse().unwrap())
        })
        .collect()
}

fn events(run: &Path) -> Vec<Value> {
    let text = std::fs::read_to_string(run.join("prototype_events.jsonl")).unwrap_or_default();
    text.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

fn checkpoint_tensor(path: &Path, name: &str) -> Vec<f32> {
    let (_, t) = inspector_core::checkpoint::load(path).unwrap();
    Vec::<f32>::try_from(t.get(name).unwrap().flatten(0, -1)).unwrap()
}

/// A topic's messages (none when the file has no such topic).
fn messages<'a>(mcap: &'a Value, topic: &str) -> &'a Vec<Value> {
    static NONE: Vec<Value> = Vec::new();
    mcap["topics"][topic]["messages"].as_array().unwrap_or(&NONE)
}

fn rows<'a>(rrd: &'a Value, entity: &str) -> &'a Vec<Value> {
    rrd["entities"][entity].as_array().unwrap_or_else(|| panic!("no entity {entity}"))
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
}

/// Episode returns and lengths of `/train/episode` equal monitor.csv's (6 decimals there).
fn check_mcap_episodes(mcap: &Value, monitor: &[(f64, u64)]) {
    let eps = messages(mcap, "/train/episode");
    assert_eq!(eps.len(), monitor.len(), "episodes: mcap {} vs monitor.csv {}", eps.len(), monitor.len());
    let mut step = 0;
    for (m, (ret, len)) in eps.iter().zip(monitor) {
        assert!((m["return"].as_f64().unwrap() - ret).abs() < 1e-5, "{m} vs {ret}");
        assert_eq!(m["length"].as_u64().unwrap(), *len);
        step += len;
        assert_eq!(m["step"].as_u64().unwrap(), step, "{m}");
    }
}

fn check_rrd_episodes(rrd: &Value, monitor: &[(f64, u64)]) {
    let eps = rows(rrd, "/train/episode/return");
    assert_eq!(eps.len(), monitor.len());
    for (r, (ret, _)) in eps.iter().zip(monitor) {
        assert!((floats(&r["Scalars:scalars"])[0] - ret).abs() < 1e-5, "{r} vs {ret}");
    }
}

#[test]
fn protosac_recordings_hold_what_the_trainer_reported() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let out = train(&run, "600", TINY_PROTOSAC, &["--eval-episodes", "2"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let monitor = monitor(&run);
    assert_eq!(monitor.len(), 3);
    let events = events(&run);
    assert!(events.iter().any(|e| e["event"] == "prototypes_replaced"), "{events:?}");
    let tau: Vec<f64> =
        checkpoint_tensor(&run.join("agent.safetensors"), "actor.tau").into_iter().map(f64::from).collect();
    let mu = checkpoint_tensor(&run.join("agent.safetensors"), "actor.mu");
    // "eval: M ± S over 2 deterministic episodes"
    let eval_line = stdout.lines().find(|l| l.starts_with("eval: ")).expect("eval line");
    let nums: Vec<f64> = eval_line.split_whitespace().filter_map(|w| w.parse().ok()).collect();
    let (eval_mean, eval_std) = (nums[0], nums[1]);

    // MCAP, with the Python mcap reader.
    let mcap = read("mcap", &run.join("run.mcap"));
    assert_eq!(mcap["complete"], true, "summary and footer expected: {}", mcap["summary_error"]);
    assert!(mcap["error"].is_null(), "{}", mcap["error"]);
    let total: usize =
        mcap["topics"].as_object().unwrap().values().map(|t| t["messages"].as_array().unwrap().len()).sum();
    assert_eq!(mcap["summary_message_count"].as_u64().unwrap() as usize, total);
    assert_eq!(mcap["metadata"]["protosac_run"]["env_id"], "Pendulum-v1");
    for (topic, t) in mcap["topics"].as_object().unwrap() {
        assert_eq!(t["message_encoding"], "json", "{topic}");
        assert_eq!(t["schema_encoding"], "jsonschema", "{topic}");
    }
    check_mcap_episodes(&mcap, &monitor);
    let updates = messages(&mcap, "/train/update");
    assert!(updates.len() >= 20, "{}", updates.len());
    assert!(updates
        .iter()
        .all(|u| u["critic_loss"].as_f64().unwrap().is_finite() && u["ent_coef"].as_f64().unwrap() > 0.0));
    // The warm-up steps τ alone (from the actor's objective): its losses are recorded from the
    // first update, the actor loss only once the actor steps; the actor phase has them all.
    assert!(updates.first().unwrap()["tau_loss"].as_f64().is_some(), "{}", updates[0]);
    assert!(updates.first().unwrap()["actor_loss"].is_null(), "{}", updates[0]);
    let last_update = updates.last().unwrap();
    for k in ["actor_loss", "tau_loss", "orth_loss", "ent_loss", "entropy"] {
        assert!(last_update[k].as_f64().is_some(), "{k}: {last_update}");
    }
    let eval = messages(&mcap, "/eval");
    assert_eq!(eval.len(), 1);
    assert!((eval[0]["mean"].as_f64().unwrap() - eval_mean).abs() < 0.01, "{} vs {eval_line}", eval[0]);
    assert!((eval[0]["std"].as_f64().unwrap() - eval_std).abs() < 0.01, "{} vs {eval_line}", eval[0]);
    assert_eq!(eval[0]["step"], 600);
    // The last prototype snapshot is the final checkpoint's.
    let protos = messages(&mcap, "/prototypes");
    let last = protos.last().unwrap();
    assert_eq!(last["step"], 600);
    assert!(close(&floats(&last["tau"]), &tau, 1e-6), "{} vs {tau:?}", last["tau"]);
    let last_mu: Vec<f64> = last["mu"].as_array().unwrap().iter().flat_map(floats).collect();
    assert!(close(&last_mu, &mu.iter().map(|&v| v as f64).collect::<Vec<_>>(), 1e-6));
    for k in ["sigma", "mean_action", "source_states"] {
        assert_eq!(last[k].as_array().unwrap().len(), 6, "{k}");
    }
    let usage = floats(&last["usage"]);
    assert!((usage.iter().sum::<f64>() - 1.0).abs() < 1e-4, "usage is a mean of P: {usage:?}");
    assert_eq!(floats(&last["drift"]).len(), 6);
    assert!(last["mean_action"].as_array().unwrap().iter().all(|a| floats(a)[0].abs() <= 2.0));
    // Per-prototype topics: plain scalars, the same values.
    for (i, t) in tau.iter().enumerate() {
        let m = messages(&mcap, &format!("/prototypes/{i}")).last().unwrap();
        assert!((m["tau"].as_f64().unwrap() - t).abs() < 1e-6 && m["index"] == i, "{m}");
    }
    // One event message per prototype_events.jsonl line, with the same sources.
    let replaced = messages(&mcap, "/prototypes/replaced");
    assert_eq!(replaced.len(), events.len());
    for (m, e) in replaced.iter().zip(&events) {
        assert_eq!(m["step"], e["step"]);
        assert_eq!(m["changes"], e["changes"]);
        let idx: Vec<Value> = e["changes"].as_array().unwrap().iter().map(|c| c["index"].clone()).collect();
        assert_eq!(m["indices"].as_array().unwrap(), &idx);
    }
    // A PNG of every new source state, as foxglove.CompressedImage.
    let changes: usize = events.iter().map(|e| e["changes"].as_array().unwrap().len()).sum();
    let mut images = 0;
    for i in 0..6 {
        let topic = &mcap["topics"][format!("/prototypes/{i}/source_image")];
        assert_eq!(topic["schema"], "foxglove.CompressedImage");
        for m in topic["messages"].as_array().unwrap() {
            assert_eq!(m["format"], "png");
            assert_eq!(m["frame_id"], format!("prototype_{i}"));
            assert!(
                m["data"]["png"] == true && m["data"]["width"] == 500 && m["data"]["height"] == 500,
                "{m}"
            );
            assert!(m["timestamp"]["sec"].as_u64().unwrap() > 1_600_000_000);
            images += 1;
        }
    }
    assert_eq!(images, changes);

    // Rerun: the CLI's verifier, then the SDK's reader.
    let (ok, text) = rrd_verify(&run.join("run.rrd"));
    assert!(ok, "rerun rrd verify: {text}");
    let rrd = read("rrd", &run.join("run.rrd"));
    assert!(rrd["error"].is_null(), "{}", rrd["error"]);
    assert_eq!(rrd["recordings"], serde_json::json!(["protosac"]));
    check_rrd_episodes(&rrd, &monitor);
    let bars = rows(&rrd, "/prototypes/tau");
    let last_bar = bars.last().unwrap();
    assert_eq!(last_bar["step"], 600);
    assert!(close(&floats(&last_bar["BarChart:values"][0]), &tau, 1e-6), "{last_bar}");
    for (i, mu) in mu.iter().enumerate() {
        let mu_i = rows(&rrd, &format!("/prototypes/{i}/mu")).last().unwrap();
        assert!((floats(&mu_i["Scalars:scalars"])[0] - *mu as f64).abs() < 1e-6);
        assert!(rows(&rrd, &format!("/prototypes/{i}/sigma")).last().unwrap()["step"] == 600);
        for r in rows(&rrd, &format!("/prototypes/{i}/state")) {
            assert_eq!(r["EncodedImage:media_type"], "image/png");
            assert_eq!(r["EncodedImage:blob"][0]["png"], true);
        }
    }
    let images: usize = (0..6).map(|i| rows(&rrd, &format!("/prototypes/{i}/state")).len()).sum();
    assert_eq!(images, changes);
    let logs = rows(&rrd, "/prototypes/events");
    assert_eq!(logs.len(), events.len());
    assert!(logs.iter().any(|l| l["TextLog:text"].as_str().unwrap().contains("replaced")));
    for name in ["critic_loss", "actor_loss", "alpha", "entropy", "tau_loss", "orth_loss", "ent_loss"] {
        assert!(!rows(&rrd, &format!("/train/update/{name}")).is_empty(), "{name}");
    }
    let mean = rows(&rrd, "/train/eval/mean_return");
    assert!((floats(&mean[0]["Scalars:scalars"])[0] - eval_mean).abs() < 0.01);

    // The layout: a first one at the start, the final one with every prototype's image (all
    // 6 have one) by the final τ, highest first (the earlier index on a tie).
    assert!((0..6).all(|i| !rows(&rrd, &format!("/prototypes/{i}/state")).is_empty()));
    let mut by_tau: Vec<usize> = (0..tau.len()).collect();
    by_tau.sort_by(|&a, &b| tau[b].total_cmp(&tau[a]));
    let layout = read("blueprint", &run.join("run.rrd"));
    let expected = blueprint::Expected { prototypes: true, images: &by_tau, activations: 2 };
    blueprint::check(&layout, Some(&rrd), &expected);
}

#[test]
fn sac_recordings_hold_episodes_updates_and_eval() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    #[rustfmt::skip]
    let sac = ["--env", "Pendulum-v1", "--algo", "sac", "--seed", "2", "--hp", "learning_starts=100",
        "--hp", "batch_size=32", "--hp", "policy_kwargs=dict(net_arch=[32, 32])", "--record-every", "50"];
    train(&run, "400", &sac, &["--eval-episodes", "1"]);
    let monitor = monitor(&run);
    let mcap = read("mcap", &run.join("run.mcap"));
    assert_eq!(mcap["complete"], true);
    check_mcap_episodes(&mcap, &monitor);
    let updates = messages(&mcap, "/train/update");
    // 300 updates: every 50th, then the final state.
    assert_eq!(updates.len(), 7, "{updates:?}");
    assert!(updates.iter().all(|u| u["actor_loss"].as_f64().is_some() && u["tau_loss"].is_null()));
    assert_eq!(messages(&mcap, "/eval").len(), 1);
    // SAC has no prototypes.
    for topic in ["/prototypes", "/prototypes/replaced"] {
        assert!(messages(&mcap, topic).is_empty(), "{topic}");
    }
    assert!(rrd_verify(&run.join("run.rrd")).0);
    let rrd = read("rrd", &run.join("run.rrd"));
    check_rrd_episodes(&rrd, &monitor);
    assert_eq!(rows(&rrd, "/train/update/critic_loss").len(), 7);
    assert!(rrd["entities"].get("/prototypes/tau").is_none());
    // The layout: training curves only, sent once.
    let layout = read("blueprint", &run.join("run.rrd"));
    let expected = blueprint::Expected { prototypes: false, images: &[], activations: 1 };
    blueprint::check(&layout, Some(&rrd), &expected);
}

#[test]
fn recording_leaves_training_unchanged_and_none_writes_no_files() {
    let dir = tempfile::tempdir().unwrap();
    let (on, off) = (dir.path().join("on"), dir.path().join("off"));
    train(&on, "400", TINY_PROTOSAC, &["--eval-episodes", "0"]);
    train(&off, "400", TINY_PROTOSAC, &["--eval-episodes", "0", "--record", "none"]);
    assert!(on.join("run.mcap").is_file() && on.join("run.rrd").is_file());
    assert!(!off.join("run.mcap").exists() && !off.join("run.rrd").exists());
    let (_, a) = inspector_core::checkpoint::load(&on.join("agent.safetensors")).unwrap();
    let (_, b) = inspector_core::checkpoint::load(&off.join("agent.safetensors")).unwrap();
    for name in
        ["actor.tau", "actor.mu", "actor.sigma", "actor.prototypes", "actor.drift", "encoder.0.weight"]
    {
        let (x, y) = (a.get(name).unwrap(), b.get(name).unwrap());
        assert!(x.equal(y), "{name} differs with recording on");
    }
    assert_eq!(monitor(&on), monitor(&off));
}

fn wait_for(what: &str, child: &mut Child, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("training exited ({status}) before {what}");
        }
        assert!(start.elapsed() < Duration::from_secs(180), "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Episodes in monitor.csv so far.
fn episodes_logged(run: &Path) -> usize {
    std::fs::read_to_string(run.join("monitor.csv")).map(|t| t.lines().count().saturating_sub(1)).unwrap_or(0)
}

fn size(p: &Path) -> u64 {
    std::fs::metadata(p).map(|m| m.len()).unwrap_or(0)
}

#[test]
fn sigkill_leaves_readable_partial_recordings() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut child = train_command(&run, "100000", TINY_PROTOSAC, &["--record-flush-secs", "0.3"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Three episodes done, then both files grow twice (they grow only when flushed), so a
    // flush after the third episode has reached both.
    wait_for("3 episodes", &mut child, || episodes_logged(&run) >= 3);
    let files = [run.join("run.mcap"), run.join("run.rrd")];
    let mut sizes = files.each_ref().map(|f| vec![size(f)]);
    wait_for("two flushes", &mut child, || {
        for (f, seen) in files.iter().zip(&mut sizes) {
            if *seen.last().unwrap() != size(f) {
                seen.push(size(f));
            }
        }
        sizes.iter().all(|s| s.len() >= 3)
    });
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let monitor = monitor(&run);

    let mcap = read("mcap", &run.join("run.mcap"));
    assert_eq!(mcap["complete"], false, "a killed writer leaves no footer");
    let eps = messages(&mcap, "/train/episode");
    assert!(
        eps.len() >= 3 && eps.len() <= monitor.len(),
        "{} episodes read, {} run",
        eps.len(),
        monitor.len()
    );
    check_mcap_episodes(
        &serde_json::json!({"topics": {"/train/episode": {"messages": eps}}}),
        &monitor[..eps.len()],
    );
    assert!(!messages(&mcap, "/prototypes").is_empty());

    let rrd = read("rrd", &run.join("run.rrd"));
    let eps = rows(&rrd, "/train/episode/return");
    assert!(
        eps.len() >= 3 && eps.len() <= monitor.len(),
        "{} episodes read, {} run: {}",
        eps.len(),
        monitor.len(),
        rrd["error"]
    );
    check_rrd_episodes(
        &serde_json::json!({"entities": {"/train/episode/return": eps}}),
        &monitor[..eps.len()],
    );
    // The layout sent at the start is in the file, without the image grid of the end.
    let layout = read("blueprint", &run.join("run.rrd"));
    blueprint::check(&layout, None, &blueprint::Expected { prototypes: true, images: &[], activations: 1 });
}

#[test]
fn ctrl_c_finishes_the_recordings_and_writes_the_final_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut child = train_command(&run, "100000", TINY_PROTOSAC, &[])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for("2 episodes", &mut child, || episodes_logged(&run) >= 2);
    let st = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(st.success());
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", out.status);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("stopped early"), "{stdout}");
    let monitor = monitor(&run);

    let mcap = read("mcap", &run.join("run.mcap"));
    assert_eq!(mcap["complete"], true, "{}", mcap["summary_error"]);
    check_mcap_episodes(&mcap, &monitor);
    let tau: Vec<f64> =
        checkpoint_tensor(&run.join("agent.safetensors"), "actor.tau").into_iter().map(f64::from).collect();
    let last = messages(&mcap, "/prototypes").last().unwrap().clone();
    assert!(close(&floats(&last["tau"]), &tau, 1e-6), "{} vs {tau:?}", last["tau"]);
    assert!(messages(&mcap, "/eval").is_empty(), "no evaluation after a stop");

    let (ok, text) = rrd_verify(&run.join("run.rrd"));
    assert!(ok, "{text}");
    let rrd = read("rrd", &run.join("run.rrd"));
    check_rrd_episodes(&rrd, &monitor);
    let bars = rows(&rrd, "/prototypes/tau");
    assert!(close(&floats(&bars.last().unwrap()["BarChart:values"][0]), &tau, 1e-6));
}

#[test]
fn sinks_that_cannot_open_warn_once_and_training_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    std::fs::create_dir_all(&run).unwrap();
    // A full disk for the MCAP file, an unwritable path (a directory) for the .rrd.
    std::os::unix::fs::symlink("/dev/full", run.join("run.mcap")).unwrap();
    std::fs::create_dir(run.join("run.rrd")).unwrap();
    let out = train(&run, "300", TINY_PROTOSAC, &["--eval-episodes", "0"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let warnings: Vec<&str> = stderr.lines().filter(|l| l.starts_with("warning:")).collect();
    assert_eq!(warnings.len(), 2, "{stderr}");
    assert!(
        warnings.iter().any(|w| w.contains("run.mcap")) && warnings.iter().any(|w| w.contains("run.rrd"))
    );
    assert!(run.join("agent.safetensors").is_file());
    assert_eq!(monitor(&run).len(), 1);
    assert!(!String::from_utf8_lossy(&out.stdout).contains("recorded "));
}

#[test]
fn a_disk_filling_up_mid_run_stops_each_sink_with_one_warning() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    // At most 256 KiB per file: checkpoints (~75 KiB) fit, the recordings of every update
    // outgrow it. SIGXFSZ is ignored, so a write past the limit fails with EFBIG as on a full
    // disk.
    let extra = ["--eval-episodes", "0", "--record-flush-secs", "0.2", "--record-every", "1"];
    let cmd = train_command(&run, "600", TINY_PROTOSAC, &extra);
    let args: Vec<String> = cmd.get_args().map(|a| format!("'{}'", a.to_str().unwrap())).collect();
    let script = format!(
        "trap '' XFSZ; ulimit -f 256; exec '{}' {}",
        cmd.get_program().to_str().unwrap(),
        args.join(" ")
    );
    let out = Command::new("bash").args(["-c", &script]).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let warnings: Vec<&str> = stderr.lines().filter(|l| l.starts_with("warning:")).collect();
    assert_eq!(warnings.len(), 2, "one warning per sink expected: {stderr}");
    assert!(warnings.iter().all(|w| w.contains("stopped recording")), "{stderr}");
    assert!(
        warnings.iter().any(|w| w.contains("run.mcap")) && warnings.iter().any(|w| w.contains("run.rrd"))
    );
    assert_eq!(monitor(&run).len(), 3, "training went on to the end");
    assert!(run.join("agent.safetensors").is_file());
}
