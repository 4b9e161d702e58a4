//! `protosac report` and `protosac reproduce` end to end: report.json's numbers are the
//! server's for the same model and seed (the real `protosac-serve` over HTTP), the HTML renders
//! in headless chromium with every image decoded, and `reproduce` trains, reuses finished runs
//! and reports beside the paper's numbers.

use crate::common::{get_json, ok_with_stderr as ok, post_json, read_json, repo, start_server, wait_until};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

fn fixtures() -> PathBuf {
    repo().join("tests/fixtures/models")
}

/// `protosac report` on the two fixture models (ProtoSAC, SAC) into `out`, with `extra` options.
fn report_on_fixtures(out: &Path, extra: &[&str]) -> String {
    let (proto, sac) = (
        fixtures().join("pendulum-protosac-seed0.safetensors"),
        fixtures().join("pendulum-sac-seed0.safetensors"),
    );
    let mut args = vec!["report", "--model", proto.to_str().unwrap(), "--model", sac.to_str().unwrap()];
    args.extend_from_slice(extra);
    args.extend(["--out", out.to_str().unwrap()]);
    ok(&args)
}

#[test]
fn report_json_equals_the_server() {
    let (episodes, seed) = (3, 11);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("report");
    let (e, s) = (episodes.to_string(), seed.to_string());
    let stdout = report_on_fixtures(&out, &["--episodes", &e, "--seed", &s]);
    assert!(stdout.contains("report on 2 model(s) in "), "{stdout}");
    for f in ["report.html", "report.json", "report.md"] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    let report = read_json(&out.join("report.json"));
    assert_eq!(report["format"], "protosac-report/1");
    let models = report["models"].as_array().unwrap();
    assert_eq!(models.len(), 2);
    let (rp, rs) = (&models[0], &models[1]);
    assert_eq!(rp["id"], "pendulum-protosac-seed0");
    assert_eq!(rs["id"], "pendulum-sac-seed0");
    assert!(rs["protosac"].is_null(), "SAC gets returns only");
    assert_eq!(rs["evaluation"]["returns"].as_array().unwrap().len(), episodes);

    let server = start_server(&fixtures(), &[]);
    let listed = get_json(&server.at("/api/models"));
    assert!(listed.as_array().unwrap().iter().any(|m| m["id"] == "pendulum-protosac-seed0"), "{listed}");

    // Fidelity: the whole FidelityReport, number for number.
    let fid = get_json(
        &server.at(&format!("/api/models/pendulum-protosac-seed0/fidelity?episodes={episodes}&seed={seed}")),
    );
    assert_eq!(rp["protosac"]["fidelity"], fid, "report.json fidelity differs from the server's");
    // The report's evaluation is the same episodes' return.
    assert_eq!(rp["evaluation"]["mean"], fid["return"]["mean"]);
    assert_eq!(rp["evaluation"]["std"], fid["return"]["std"]);

    // Pruning: submit, poll the job, compare the sweep.
    let body = format!("{{\"episodes\": {episodes}, \"seed\": {seed}}}");
    let (status, job) = post_json(&server.at("/api/models/pendulum-protosac-seed0/pruning"), &body);
    assert_eq!(status, 202, "{job}");
    let job: Value = serde_json::from_str(&job).unwrap();
    let id = job["id"].as_u64().unwrap();
    let mut job = Value::Null;
    wait_until("the pruning job", Duration::from_secs(120), || {
        job = get_json(&server.at(&format!("/api/jobs/{id}")));
        assert_ne!(job["status"], "failed", "pruning job failed: {job}");
        job["status"] == "done"
    });
    let sweep = job["result"].clone();
    assert_eq!(rp["protosac"]["pruning"], sweep, "report.json pruning sweep differs from the server's");
    assert!(sweep["smallest_kept_95"].as_u64().is_some());

    // Prototypes: the server's gallery (its image URL aside) is the report's, in the same order.
    let gallery = get_json(&server.at("/api/models/pendulum-protosac-seed0/prototypes"));
    let ours = rp["protosac"]["prototypes"].as_array().unwrap();
    let theirs =
        gallery.as_array().or_else(|| gallery["prototypes"].as_array()).expect("a list of prototypes");
    assert_eq!(ours.len(), theirs.len());
    for (a, b) in ours.iter().zip(theirs) {
        for key in ["index", "tau", "mu", "sigma", "drift", "source_step"] {
            assert_eq!(a[key], b[key], "prototype {} `{key}`", a["index"]);
        }
    }

    // The comparison table and the paper's Pendulum numbers.
    let cmp = report["comparison"].as_array().unwrap();
    assert_eq!(cmp.len(), 2);
    assert_eq!((cmp[0]["algo"].as_str(), cmp[1]["algo"].as_str()), (Some("sac"), Some("protosac")));
    assert_eq!(cmp[1]["fidelity_states"], fid["fidelity"]);
    assert_eq!(cmp[1]["return_episodes"]["mean"], fid["return"]["mean"]);
    assert_eq!(cmp[0]["paper_return"]["mean"], -141.79);
    assert_eq!(cmp[1]["paper_return"]["mean"], -152.24);
    assert_eq!(cmp[1]["paper_prototypes_sufficient"], 5);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("-152.24 ± 83.50") && md.contains("pendulum-protosac-seed0"), "{md}");
}

#[test]
fn report_html_renders_in_headless_chromium() {
    let node_modules = repo().join("tests/browser/node_modules/playwright-core");
    let node = Command::new("node").arg("--version").output();
    assert!(
        node.as_ref().is_ok_and(|o| o.status.success()) && Path::new("/usr/bin/chromium").exists() && node_modules.is_dir(),
        "the browser test needs node, /usr/bin/chromium and tests/browser/node_modules/playwright-core: run `make setup-test`"
    );
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("report");
    report_on_fixtures(&out, &["--episodes", "2", "--top", "4"]);
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    // Self-contained: nothing fetched from elsewhere.
    for needle in ["http://", "https://", "src=\"assets", "<script", "<link"] {
        let outside_svg_ns = html.replace("http://www.w3.org/2000/svg", "");
        assert!(!outside_svg_ns.contains(needle), "report.html contains `{needle}`");
    }
    assert_eq!(html.matches("<img src=\"data:image/png;base64,").count(), 4, "four top-τ source states");
    let shot = dir.path().join("report.png");
    let run = Command::new("node")
        .arg(repo().join("tests/browser/report.mjs"))
        .arg(out.join("report.html"))
        .arg(&shot)
        .output()
        .expect("run node");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "browser check failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let seen: Value = serde_json::from_str(stdout.lines().last().unwrap_or("{}")).unwrap();
    assert_eq!(seen["images"], 4, "{seen}");
    // Per ProtoSAC model: curves, pruning, τ, drift and one Gaussian per card.
    assert!(seen["svgs"].as_u64().unwrap() >= 8, "{seen}");
    let png = std::fs::read(&shot).unwrap();
    assert!(png.len() > 10_000 && png.starts_with(b"\x89PNG"), "screenshot of {} bytes", png.len());
}

#[test]
fn reproduce_trains_each_seed_and_reports_beside_the_paper() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("repro");
    #[rustfmt::skip]
    let args = [
        "reproduce", "--env", "Pendulum-v1", "--seeds", "0,1", "--steps", "200",
        "--hp", "learning_starts=100", "--hp", "batch_size=32", "--hp", "policy_kwargs=dict(net_arch=[32, 32])",
        "--hp", "warmup_updates=50", "--hp", "n_prototypes=6", "--record", "none",
        "--episodes", "2", "--pruning-episodes", "1", "--out", out.to_str().unwrap(),
        "--distill-hp", "states=300", "--distill-hp", "epochs=2", "--distill-hp", "head_epochs=1",
        "--distill-hp", "n_prototypes=3", "--distill-hp", "pool_size=6", "--distill-hp", "latent_dim=4",
    ];
    let first = ok(&args);
    for run in [
        "Pendulum-v1-protosac-seed0",
        "Pendulum-v1-sac-seed0",
        "Pendulum-v1-protosac-seed1",
        "Pendulum-v1-sac-seed1",
        "Pendulum-v1-shared_pw_net-seed0",
        "Pendulum-v1-shared_pw_net-seed1",
    ] {
        assert!(out.join(run).join("agent.safetensors").is_file(), "missing {run}\n{first}");
    }
    assert!(first.contains("trained 200 steps"), "{first}");
    let report = read_json(&out.join("report/report.json"));
    let cmp = report["comparison"].as_array().unwrap();
    assert_eq!(cmp.len(), 3, "{cmp:?}");
    let algos: Vec<&str> = cmp.iter().map(|r| r["algo"].as_str().unwrap()).collect();
    assert_eq!(algos, ["sac", "protosac", "shared_pw_net"]);
    for row in cmp {
        assert_eq!(row["seeds"], serde_json::json!([0, 1]));
        // A Shared-PW-Net's steps: its teacher's plus the 300 states it collected.
        let steps = if row["algo"] == "shared_pw_net" { 500 } else { 200 };
        assert_eq!(row["steps"], serde_json::json!([steps, steps]));
        // Two seeds: mean ± std across the seeds' means.
        let means: Vec<f64> = row["models"]
            .as_array()
            .unwrap()
            .iter()
            .map(|id| {
                let m = report["models"].as_array().unwrap().iter().find(|m| &m["id"] == id).unwrap();
                m["evaluation"]["mean"].as_f64().unwrap()
            })
            .collect();
        let mean = (means[0] + means[1]) / 2.0;
        assert!((row["return_across_seeds"]["mean"].as_f64().unwrap() - mean).abs() < 1e-9);
        assert!(
            (row["return_across_seeds"]["std"].as_f64().unwrap() - (means[0] - means[1]).abs() / 2.0).abs()
                < 1e-9
        );
    }
    assert_eq!(cmp[0]["paper_return"]["mean"], -141.79);
    assert_eq!(cmp[1]["paper_return"]["mean"], -152.24);
    assert_eq!(cmp[2]["paper_return"]["mean"], -524.33);
    assert_eq!(report["paper"][0]["return_shared_pw_net"]["mean"], -524.33);
    // Table 3 has both prototype methods: fidelity of each seed's model.
    assert!(
        cmp[1]["fidelity_across_seeds"]["mean"].is_f64() && cmp[2]["fidelity_across_seeds"]["mean"].is_f64()
    );
    // Each Shared-PW-Net was distilled from its own seed's SAC.
    for seed in [0, 1] {
        let c = inspector_core::checkpoint::read_config(
            &out.join(format!("Pendulum-v1-shared_pw_net-seed{seed}/agent.safetensors")),
        )
        .unwrap();
        let teacher = c.distill.unwrap().teacher;
        assert!(teacher.ends_with(&format!("Pendulum-v1-sac-seed{seed}/agent.safetensors")), "{teacher}");
    }
    // Table 5: both algorithms timed by the runs themselves, with the ratio and the CPU.
    let t5 = &report["training_times"][0];
    assert_eq!(t5["env"], "Pendulum-v1");
    assert_eq!((t5["sac_models"].as_u64(), t5["protosac_models"].as_u64()), (Some(2), Some(2)));
    let (sm, pm) =
        (t5["sac_minutes"]["mean"].as_f64().unwrap(), t5["protosac_minutes"]["mean"].as_f64().unwrap());
    assert!(sm > 0.0 && pm > 0.0 && (t5["ratio"].as_f64().unwrap() - pm / sm).abs() < 1e-9);
    assert_eq!(
        (t5["paper_sac_minutes"].as_f64(), t5["paper_protosac_minutes"].as_f64()),
        (Some(314.0), Some(490.0))
    );
    assert!(!t5["cpus"][0].as_str().unwrap().is_empty());
    let html = std::fs::read_to_string(out.join("report/report.html")).unwrap();
    assert!(html.contains("Paper return (Table 2)") && html.contains("-152.24 ± 83.50"));
    assert!(html.contains("Training time (paper Table 5)") && html.contains("-524.33 ± 386.99"));

    // A second run reuses the finished runs and reports the same numbers.
    let second = ok(&args);
    assert_eq!(second.matches("already trained").count(), 4, "{second}");
    assert_eq!(second.matches("already distilled").count(), 2, "{second}");
    let again = read_json(&out.join("report/report.json"));
    assert_eq!(again["comparison"], report["comparison"]);
}
