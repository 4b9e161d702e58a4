//! `protosac report` and `protosac reproduce` end to end: report.json's numbers are the
//! server's for the same model and seed (the real `protosac-serve` over HTTP), the HTML renders
//! in headless chromium with every image decoded, and `reproduce` trains, reuses finished runs
//! and reports beside the paper's numbers, and `report --sweep` on a sweep directory of real runs
//! has their learning curves, every cell and the tables by variant.

use crate::common::{
    fails, get_json, ok_with_stderr as ok, post_json, read_json, repo, start_server, wait_until,
};
use inspector_core::explain::sweep::{cell_name, Cell, CellStatus, LatestEval, Sweep};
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

/// A cell added to the test sweep's sweep.json (the schema's own type).
fn sweep_cell(algo: &str, variant: &str, seed: u64, status: CellStatus, command: Vec<String>) -> Cell {
    let name = cell_name("Pendulum-v1", algo, variant, seed);
    Cell {
        dir: format!("runs/{name}").into(),
        name,
        env: "Pendulum-v1".into(),
        algo: algo.into(),
        variant: variant.into(),
        seed,
        steps: Some(300),
        command,
        depends_on: None,
        job_id: None,
        status,
        attempts: 1,
        exit_code: None,
        latest_eval: None,
        started: None,
        finished: None,
    }
}

/// The (step, mean) rows of an evaluations.csv, read here by plain splitting so that the test
/// does not check the report's reader against itself.
fn eval_means(csv: &Path) -> Vec<(u64, f64)> {
    let text = std::fs::read_to_string(csv).unwrap();
    text.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].parse().unwrap(), f[1].parse().unwrap())
        })
        .collect()
}

#[test]
fn report_on_a_sweep_has_learning_curves_figures_every_cell_and_tables_by_variant() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("sweep");
    // A real sweep of real runs: 2 seeds × SAC and ProtoSAC, and ProtoSAC without L_orth
    // (Figure 6) and with 4 prototypes (Figure 7).
    #[rustfmt::skip]
    let sweep_args = ["sweep", "--env", "Pendulum-v1", "--algos", "protosac,sac", "--seeds", "0,1",
        "--variants", "default,no-orth,prototypes=4", "--steps", "300", "--eval-freq", "100",
        "--eval-episodes", "2", "--record", "none", "--jobs", "2", "--out", d.to_str().unwrap(),
        "--hp", "learning_starts=100", "--hp", "batch_size=32", "--hp", "policy_kwargs=dict(net_arch=[32, 32])",
        "--hp", "warmup_updates=50"];
    ok(&sweep_args);
    // A cell still training (no run directory yet) and one that failed: listed, never dropped.
    let mut sweep = Sweep::read(&d).unwrap();
    assert_eq!(sweep.cells.len(), 8);
    let mut running = sweep_cell("sac", "default", 2, CellStatus::Running, vec!["protosac".into()]);
    running.latest_eval = Some(LatestEval { step: 100, mean: -1234.5, std: 1.0 });
    sweep.cells.push(running);
    sweep.cells.push(sweep_cell("protosac", "default", 2, CellStatus::Failed, vec!["protosac".into()]));
    sweep.write(&d).unwrap();

    let out = dir.path().join("report");
    #[rustfmt::skip]
    let args = ["report", "--sweep", d.to_str().unwrap(), "--episodes", "2", "--no-pruning", "--top", "2",
        "--out", out.to_str().unwrap()];
    let printed = ok(&args);
    assert!(printed.contains("report on 8 model(s)"), "{printed}");
    assert!(printed.contains("8 done, 1 running, 1 failed"), "{printed}");
    assert!(printed.contains("Pendulum-v1-sac-default-seed2 is running: not in the report"), "{printed}");
    let report = read_json(&out.join("report.json"));

    // learning_curves: mean ± std (population) over the seeds of each evaluation's mean.
    let curves = report["learning_curves"].as_array().unwrap();
    let keys: Vec<(&str, &str, u64)> = curves
        .iter()
        .map(|c| {
            (c["algo"].as_str().unwrap(), c["variant"].as_str().unwrap(), c["n_seeds"].as_u64().unwrap())
        })
        .collect();
    assert_eq!(
        keys,
        [
            ("sac", "default", 2),
            ("protosac", "default", 2),
            ("protosac", "no-orth", 2),
            ("protosac", "prototypes=4", 2)
        ]
    );
    for c in curves {
        assert_eq!(c["env"], "Pendulum-v1");
        assert_eq!(c["steps"], serde_json::json!([100, 200, 300]), "{c}");
        let runs: Vec<Vec<(u64, f64)>> = c["runs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| eval_means(&d.join("runs").join(r.as_str().unwrap()).join("evaluations.csv")))
            .collect();
        for (k, step) in [100u64, 200, 300].into_iter().enumerate() {
            let at: Vec<f64> = runs.iter().map(|r| r.iter().find(|p| p.0 == step).unwrap().1).collect();
            let mean = at.iter().sum::<f64>() / at.len() as f64;
            let std = (at.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / at.len() as f64).sqrt();
            assert!((c["mean"][k].as_f64().unwrap() - mean).abs() < 1e-9, "{c}");
            assert!((c["std"][k].as_f64().unwrap() - std).abs() < 1e-9, "{c}");
        }
    }
    assert!(curves[0]["std"][2].as_f64().unwrap() > 0.0, "two seeds that differ have a spread");

    // Tables 2, 3: one row per (algo, variant); the paper's numbers only beside the default.
    let cmp = report["comparison"].as_array().unwrap();
    let rows: Vec<(&str, &str, Value)> = cmp
        .iter()
        .map(|r| (r["algo"].as_str().unwrap(), r["variant"].as_str().unwrap(), r["seeds"].clone()))
        .collect();
    assert_eq!(
        rows,
        [
            ("sac", "default", serde_json::json!([0, 1])),
            ("protosac", "default", serde_json::json!([0, 1])),
            ("protosac", "no-orth", serde_json::json!([0, 1])),
            ("protosac", "prototypes=4", serde_json::json!([0, 1])),
        ]
    );
    assert_eq!(cmp[1]["paper_return"]["mean"], -152.24);
    assert!(
        cmp[2]["paper_return"].is_null() && cmp[3]["paper_return"].is_null(),
        "no paper value for an ablation"
    );
    assert_eq!(cmp[3]["n_prototypes"], serde_json::json!([4, 4]));
    let default_count = cmp[1]["n_prototypes"][0].as_u64().unwrap();
    assert!(cmp[1]["fidelity_across_seeds"]["mean"].is_f64());
    // Table 5: the two default methods' runs only.
    let t5 = &report["training_times"][0];
    assert_eq!((t5["sac_models"].as_u64(), t5["protosac_models"].as_u64()), (Some(2), Some(2)));

    // Every cell listed, the ones not done with their status and no model.
    let listed = report["sweeps"][0]["cells"].as_array().unwrap();
    assert_eq!(listed.len(), 10);
    let cell = |name: &str| listed.iter().find(|c| c["name"] == name).unwrap_or_else(|| panic!("{name}"));
    let (running, failed) =
        (cell("Pendulum-v1-sac-default-seed2"), cell("Pendulum-v1-protosac-default-seed2"));
    assert_eq!((running["status"].as_str(), failed["status"].as_str()), (Some("running"), Some("failed")));
    assert!(
        running["model"].is_null() && failed["model"].is_null() && running["latest_eval"]["mean"] == -1234.5
    );
    let done = cell("Pendulum-v1-sac-default-seed0");
    assert_eq!((done["status"].as_str(), done["evaluations"].as_u64()), (Some("done"), Some(3)));
    assert_eq!(done["model"], "runs:Pendulum-v1-sac-default-seed0:agent");

    // The figures: inline SVG in the HTML, files beside report.md, the numbers in both.
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    for (id, title) in [
        ("figure2-Pendulum-v1", "Pendulum-v1: learning curves (Figure 2)"),
        ("figure6-Pendulum-v1", "Pendulum-v1: loss ablations (Figure 6)"),
        ("figure7-Pendulum-v1", "Pendulum-v1: prototype counts (Figure 7)"),
    ] {
        let at = html
            .find(&format!("<h3 id=\"{id}\">{title}</h3><div class=\"figs\"><svg"))
            .unwrap_or_else(|| panic!("{id} missing"));
        assert!(html[at..].contains("</svg>"));
        assert!(out.join(format!("assets/figures/{id}.svg")).is_file(), "{id}.svg");
    }
    assert!(html.contains(">no L_orth (n=2)<") && html.contains(">4 prototypes (n=2)<"));
    assert!(
        html.contains(&format!(">default, {default_count} prototypes (n=2)<")),
        "Figure 7's default with its count"
    );
    assert!(html.contains("Pendulum-v1-protosac-default-seed2") && html.contains(">failed<"));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains("![Pendulum-v1: learning curves (Figure 2)](assets/figures/figure2-Pendulum-v1.svg)"),
        "{md}"
    );
    let (m, s) = (curves[0]["mean"][2].as_f64().unwrap(), curves[0]["std"][2].as_f64().unwrap());
    assert!(md.contains(&format!("| 300 | {m:.2} ± {s:.2} (n=2) |")), "Figure 2's table in report.md:\n{md}");

    // The HTML with its new figures renders in headless chromium (when the browser tools are
    // there: report_html_renders_in_headless_chromium requires them).
    if repo().join("tests/browser/node_modules/playwright-core").is_dir() {
        let run = Command::new("node")
            .arg(repo().join("tests/browser/report.mjs"))
            .arg(out.join("report.html"))
            .arg(dir.path().join("sweep.png"))
            .output()
            .expect("run node");
        let stdout = String::from_utf8_lossy(&run.stdout);
        assert!(
            run.status.success(),
            "browser check failed:\n{stdout}\n{}",
            String::from_utf8_lossy(&run.stderr)
        );
    }

    // A done cell's evaluations.csv with a truncated row stops the report with file and line.
    let csv = d.join("runs/Pendulum-v1-sac-default-seed1/evaluations.csv");
    let text = std::fs::read_to_string(&csv).unwrap();
    let cut = text.trim_end().rsplit_once(',').unwrap().0.to_string() + "\n";
    std::fs::write(&csv, &cut).unwrap();
    let err = fails(&args);
    assert!(err.contains(&format!("{}:4: 7 fields", csv.display())), "{err}");
}
