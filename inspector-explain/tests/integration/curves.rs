//! The sweep report's learning curves: the aggregation over seeds against values computed by
//! hand, the steps all seeds share when they differ, the strict evaluations.csv reader (every
//! bad input an error naming the file and line), and a sweep directory on disk read into cells,
//! models and curves.

use crate::common::fixture_model;
use inspector_explain::config::Algo;
use inspector_explain::evaluate::Evaluation;
use inspector_explain::report::evaluations_csv::{self, format_row, CSV_HEADER, EVALUATIONS_FILE};
use inspector_explain::report::{curves, read_sweeps, SeedCurve};
use inspector_explain::sweep::{
    cell_name, Cell, CellStatus, Grid, LatestEval, Sweep, FINISHED_FILE, SWEEP_VERSION,
};
use std::path::Path;

fn seed(seed: u64, points: &[(u64, f64)]) -> SeedCurve {
    SeedCurve { seed, run: format!("run{seed}"), points: points.to_vec() }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

#[test]
fn the_curve_is_the_mean_and_population_std_over_seeds_at_each_step() {
    let seeds = [
        seed(0, &[(100, -1000.0), (200, -500.0), (300, -200.0)]),
        seed(1, &[(100, -800.0), (200, -300.0), (300, -100.0)]),
        seed(2, &[(100, -600.0), (200, -400.0), (300, -300.0)]),
    ];
    let c = curves::aggregate("Pendulum-v1", Algo::Sac, "default", &seeds);
    assert_eq!(c.steps, [100, 200, 300]);
    // Step 100: (-1000, -800, -600): mean -800, std sqrt((200² + 0 + 200²) / 3) = sqrt(80000/3).
    // Step 200: (-500, -300, -400): mean -400, std sqrt((100² + 100² + 0) / 3) = sqrt(20000/3).
    // Step 300: (-200, -100, -300): mean -200, std sqrt(20000/3).
    let want_mean = [-800.0, -400.0, -200.0];
    let want_std = [(80000.0f64 / 3.0).sqrt(), (20000.0f64 / 3.0).sqrt(), (20000.0f64 / 3.0).sqrt()];
    for k in 0..3 {
        assert!(close(c.mean[k], want_mean[k]), "mean at {}: {}", c.steps[k], c.mean[k]);
        assert!(close(c.std[k], want_std[k]), "std at {}: {}", c.steps[k], c.std[k]);
    }
    assert_eq!(
        (c.n_seeds, c.seeds.as_slice(), c.evaluations_per_seed.as_slice()),
        (3, &[0, 1, 2][..], &[3, 3, 3][..])
    );
    assert_eq!(c.runs, ["run0", "run1", "run2"]);
    assert_eq!(c.note, None, "seeds with the same steps need no note");
    let (step, last) = c.last().unwrap();
    assert_eq!(step, 300);
    assert!(close(last.mean, -200.0));
    // One seed: its own values, std 0.
    let one = curves::aggregate("Pendulum-v1", Algo::Sac, "default", &seeds[..1]);
    assert_eq!((one.mean.as_slice(), one.std.as_slice()), (&[-1000.0, -500.0, -200.0][..], &[0.0; 3][..]));
}

#[test]
fn seeds_of_different_lengths_give_the_steps_all_share_and_say_so() {
    let seeds = [
        seed(0, &[(100, -1000.0), (200, -500.0), (300, -200.0), (400, -150.0)]),
        seed(1, &[(100, -800.0), (200, -300.0)]),
        // Evaluated at other steps too (another --eval-freq): only 200 is common to all three.
        seed(2, &[(150, -700.0), (200, -100.0), (300, -120.0)]),
    ];
    let c = curves::aggregate("Pendulum-v1", Algo::ProtoSac, "no-orth", &seeds);
    assert_eq!(c.steps, [200]);
    assert!(close(c.mean[0], -300.0), "{}", c.mean[0]);
    // (-500, -300, -100): std sqrt((200² + 0 + 200²) / 3).
    assert!(close(c.std[0], (80000.0f64 / 3.0).sqrt()));
    assert_eq!(c.evaluations_per_seed, [4, 2, 3]);
    let note = c.note.as_deref().expect("a note when the seeds differ");
    assert!(
        note.contains("seed 0: 4 (steps 100–400)") && note.contains("seed 1: 2 (steps 100–200)"),
        "{note}"
    );
    assert!(note.contains("the 1 steps all 3 seeds share"), "{note}");
    assert_eq!(c.label(), "ProtoSAC without L_orth");
}

#[test]
fn figures_6_and_7_appear_only_where_the_sweep_has_those_variants() {
    let s = [seed(0, &[(100, -1.0), (200, -0.5)])];
    let c = |algo, variant: &str| curves::aggregate("Pendulum-v1", algo, variant, &s);
    let only_methods = [c(Algo::Sac, "default"), c(Algo::ProtoSac, "default")];
    let f = curves::figures(&only_methods, &|_| None);
    assert_eq!(f.iter().map(|f| f.number).collect::<Vec<_>>(), [2]);
    assert_eq!(f[0].curves, [0, 1]);
    assert!(
        f[0].svg.starts_with("<svg") && f[0].svg.contains("SAC (n=1)") && f[0].svg.contains("ProtoSAC (n=1)")
    );
    let all = [
        c(Algo::Sac, "default"),
        c(Algo::ProtoSac, "default"),
        c(Algo::ProtoSac, "prototypes=20"),
        c(Algo::ProtoSac, "no-ent"),
        c(Algo::ProtoSac, "prototypes=5"),
    ];
    let f = curves::figures(&all, &|c| (c.variant == "default").then_some(10));
    assert_eq!(f.iter().map(|f| f.number).collect::<Vec<_>>(), [2, 6, 7]);
    // Figure 2: the methods' default variants; 6: ProtoSAC's default beside its ablation; 7: the
    // default then the counts by N.
    assert_eq!(
        (f[0].curves.as_slice(), f[1].curves.as_slice(), f[2].curves.as_slice()),
        (&[0, 1][..], &[1, 3][..], &[1, 4, 2][..])
    );
    assert_eq!(f[2].slug, "figure7-Pendulum-v1");
    // Legends say what differs from the default, short enough for the chart.
    assert!(f[1].svg.contains(">no L_ent (n=1)<") && f[1].svg.contains(">ProtoSAC (n=1)<"));
    assert!(f[2].svg.contains(">5 prototypes (n=1)<") && f[2].svg.contains(">default, 10 prototypes (n=1)<"));
}

/// Writes `text` as an evaluations.csv and reads it.
fn read_text(dir: &Path, name: &str, text: &str) -> Result<evaluations_csv::Evaluations, String> {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    evaluations_csv::read(&p).map_err(|e| e.to_string())
}

fn row(step: u64, returns: &[f64]) -> String {
    let (mean, std) = inspector_explain::evaluate::mean_std(returns);
    let e = Evaluation {
        step,
        mean,
        std,
        episodes: returns.len(),
        seed: 1_000_000,
        returns: returns.to_vec(),
        lengths: vec![200; returns.len()],
    };
    format_row(&e, step as f64 / 100.0, 0.5)
}

#[test]
fn bad_evaluations_are_errors_that_name_the_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let good = format!("{CSV_HEADER}\n{}\n{}\n", row(100, &[-900.0, -700.0]), row(200, &[-300.25, -100.5]));
    let ok = read_text(dir.path(), "good.csv", &good).unwrap();
    assert_eq!(
        ok.rows.iter().map(|r| (r.step, r.mean)).collect::<Vec<_>>(),
        [(100, -800.0), (200, -200.375)]
    );
    assert_eq!(
        (ok.rows[1].returns.as_slice(), ok.rows[1].lengths.as_slice()),
        (&[-300.25, -100.5][..], &[200, 200][..])
    );

    let cases: [(&str, String, &str); 7] = [
        // A row cut short at the last column: the file still ends with a newline.
        (
            "truncated.csv",
            format!("{CSV_HEADER}\n{}\n100,-800,100,2\n", row(50, &[-1.0])),
            "truncated.csv:3: 4 fields",
        ),
        // The last line without its newline (a write cut short): its last number may be a prefix.
        (
            "cut.csv",
            format!("{CSV_HEADER}\n{}\n{}", row(100, &[-1.0]), row(200, &[-2.0])),
            "cut.csv:3: the last line has no newline",
        ),
        ("word.csv", format!("{CSV_HEADER}\n100,abc,0,1,1.0,0.5,-1,200\n"), "word.csv:2: `mean` is `abc`"),
        (
            "nan.csv",
            format!("{CSV_HEADER}\n100,NaN,0,1,1.0,0.5,NaN,200\n"),
            "nan.csv:2: `mean` is `NaN`, not a finite number",
        ),
        (
            "count.csv",
            format!("{CSV_HEADER}\n100,-1,0,2,1.0,0.5,-1,200\n"),
            "count.csv:2: 2 episodes but 1 returns and 1 lengths",
        ),
        ("header.csv", "step,mean,std\n100,-1,0\n".to_string(), "header.csv:1: header `step,mean,std`"),
        (
            "mean.csv",
            format!("{CSV_HEADER}\n100,-5,0,2,1.0,0.5,-1 -1,200 200\n"),
            "mean.csv:2: `mean` is -5 but its returns average -1",
        ),
    ];
    for (name, text, want) in cases {
        let err = read_text(dir.path(), name, &text).expect_err(name);
        let path = dir.path().join(name).display().to_string();
        assert!(err.contains(&path), "{name}: the error names the file: {err}");
        assert!(err.contains(want), "{name}: want `{want}` in: {err}");
    }
    let empty = read_text(dir.path(), "empty.csv", "").unwrap_err();
    assert!(empty.contains("empty.csv:1: empty file"), "{empty}");
}

#[test]
fn a_resumed_runs_repeated_steps_replace_the_earlier_rows() {
    let dir = tempfile::tempdir().unwrap();
    // Evaluated at 100, 200, 300, then resumed from the step-150 checkpoint: 200 and 300 again.
    let text = format!(
        "{CSV_HEADER}\n{}\n{}\n{}\n{}\n{}\n",
        row(100, &[-1.0]),
        row(200, &[-2.0]),
        row(300, &[-3.0]),
        row(200, &[-20.0]),
        row(300, &[-30.0])
    );
    let e = read_text(dir.path(), "resumed.csv", &text).unwrap();
    assert_eq!(
        e.rows.iter().map(|r| (r.step, r.mean)).collect::<Vec<_>>(),
        [(100, -1.0), (200, -20.0), (300, -30.0)]
    );
    assert_eq!(e.superseded, 2);
}

fn cell(env: &str, algo: &str, variant: &str, seed: u64, status: CellStatus) -> Cell {
    let name = cell_name(env, algo, variant, seed);
    Cell {
        dir: format!("runs/{name}").into(),
        name,
        env: env.into(),
        algo: algo.into(),
        variant: variant.into(),
        seed,
        steps: Some(300),
        command: vec!["protosac".into(), "train".into()],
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

/// A finished run: evaluations (when given), finished.json and a real checkpoint as its model.
fn finished_run(root: &Path, c: &Cell, evals: Option<&[(u64, &[f64])]>) {
    let run = c.run_dir(root);
    std::fs::create_dir_all(&run).unwrap();
    if let Some(evals) = evals {
        let rows: Vec<String> = evals.iter().map(|(s, r)| row(*s, r)).collect();
        std::fs::write(run.join(EVALUATIONS_FILE), format!("{CSV_HEADER}\n{}\n", rows.join("\n"))).unwrap();
    }
    std::fs::write(run.join(FINISHED_FILE), "{}").unwrap();
    std::fs::copy(fixture_model("pendulum-sac-seed0.safetensors"), run.join("agent.safetensors")).unwrap();
}

#[test]
fn a_sweep_directory_gives_every_cell_the_done_models_and_their_curves() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let env = "Pendulum-v1";
    let mut cells = vec![
        cell(env, "sac", "default", 0, CellStatus::Done),
        // Finished, but sweep.json was not refreshed since.
        cell(env, "sac", "default", 1, CellStatus::Running),
        cell(env, "protosac", "default", 0, CellStatus::Failed),
        cell(env, "protosac", "default", 1, CellStatus::Running),
        cell(env, "protosac", "no-orth", 0, CellStatus::Done),
        cell(env, "shared_pw_net", "default", 0, CellStatus::Done),
    ];
    cells[3].latest_eval = Some(LatestEval { step: 100, mean: -700.0, std: 10.0 });
    finished_run(root, &cells[0], Some(&[(100, &[-1000.0]), (200, &[-500.0])]));
    finished_run(root, &cells[1], Some(&[(100, &[-800.0, -800.0]), (200, &[-300.0, -300.0])]));
    finished_run(root, &cells[4], Some(&[(100, &[-600.0])]));
    finished_run(root, &cells[5], None);
    let sweep = Sweep {
        version: SWEEP_VERSION,
        protosac_version: "test".into(),
        grid: Grid {
            envs: vec![env.into()],
            algos: vec!["sac".into(), "protosac".into(), "shared_pw_net".into()],
            seeds: vec![0, 1],
            variants: vec!["default".into(), "no-orth".into()],
            steps: Some("300".into()),
            hp: vec![],
        },
        backend: serde_json::json!({"kind": "local"}),
        cells,
    };
    sweep.write(root).unwrap();
    // The same directory twice is read once.
    let data = read_sweeps(&[root.to_path_buf(), root.to_path_buf()]).unwrap();
    assert_eq!(data.sweeps.len(), 1);
    let rows = &data.sweeps[0].cells;
    let status: Vec<&str> = rows.iter().map(|c| c.status.as_str()).collect();
    assert_eq!(status, ["done", "done", "failed", "running", "done", "done"]);
    assert!(rows[1].note.as_deref().unwrap().contains("sweep.json says running"), "{:?}", rows[1].note);
    assert_eq!(
        (rows[2].model.as_ref(), rows[3].model.as_ref()),
        (None, None),
        "no model for a cell not done"
    );
    assert_eq!(rows[3].latest_eval.as_ref().unwrap().mean, -700.0);
    assert!(rows[5].note.as_deref().unwrap().contains("distilled"));
    assert_eq!(data.sweeps[0].counts(), "4 done, 1 running, 1 failed");
    // The done cells' final models, with their variants, under the server's ids.
    let models: Vec<(&str, &str)> =
        data.models.iter().map(|m| (m.source.id.as_str(), m.variant.as_str())).collect();
    assert_eq!(
        models,
        [
            ("runs:Pendulum-v1-sac-default-seed0:agent", "default"),
            ("runs:Pendulum-v1-sac-default-seed1:agent", "default"),
            ("runs:Pendulum-v1-protosac-no-orth-seed0:agent", "no-orth"),
            ("runs:Pendulum-v1-shared_pw_net-default-seed0:agent", "default"),
        ]
    );
    // Curves: SAC over both seeds (-900, -400 ± 100), ProtoSAC's no-orth over its one seed; the
    // failed and running ProtoSAC defaults have none.
    assert_eq!(data.curves.len(), 2);
    let sac = &data.curves[0];
    assert_eq!((sac.algo, sac.variant.as_str(), sac.n_seeds), (Algo::Sac, "default", 2));
    assert_eq!(
        (sac.steps.as_slice(), sac.mean.as_slice(), sac.std.as_slice()),
        (&[100, 200][..], &[-900.0, -400.0][..], &[100.0, 100.0][..])
    );
    let abl = &data.curves[1];
    assert_eq!(
        (abl.algo, abl.variant.as_str(), abl.mean.as_slice()),
        (Algo::ProtoSac, "no-orth", &[-600.0][..])
    );

    // A malformed evaluations.csv of a done cell stops the report, naming the file and line.
    let csv = sweep.cells[4].run_dir(root).join(EVALUATIONS_FILE);
    std::fs::write(&csv, format!("{CSV_HEADER}\n100,-600,0,1,1.0,0.5,-600\n")).unwrap();
    let err = read_sweeps(&[root.to_path_buf()]).unwrap_err().to_string();
    assert!(err.contains(&format!("{}:2: 7 fields", csv.display())), "{err}");
    // A done cell without its final model is an error, not a missing row.
    std::fs::remove_file(sweep.cells[0].run_dir(root).join("agent.safetensors")).unwrap();
    let err = read_sweeps(&[root.to_path_buf()]).unwrap_err().to_string();
    assert!(err.contains("Pendulum-v1-sac-default-seed0 is done") && err.contains("is missing"), "{err}");
    // Not a sweep directory.
    let err = read_sweeps(&[root.join("runs")]).unwrap_err().to_string();
    assert!(err.contains("sweep.json"), "{err}");
}

#[test]
fn two_sweeps_with_the_same_seed_of_a_cell_are_refused_not_averaged_twice() {
    let dir = tempfile::tempdir().unwrap();
    let (slurm, ray) = (dir.path().join("slurm"), dir.path().join("ray"));
    let env = "Pendulum-v1";
    let cells = vec![
        cell(env, "sac", "default", 0, CellStatus::Done),
        cell(env, "sac", "default", 1, CellStatus::Done),
    ];
    for root in [&slurm, &ray] {
        finished_run(root, &cells[0], Some(&[(100, &[-1000.0])]));
        finished_run(root, &cells[1], Some(&[(100, &[-800.0])]));
        let sweep = Sweep {
            version: SWEEP_VERSION,
            protosac_version: "test".into(),
            grid: Grid {
                envs: vec![env.into()],
                algos: vec!["sac".into()],
                seeds: vec![0, 1],
                variants: vec!["default".into()],
                steps: Some("300".into()),
                hp: vec![],
            },
            backend: serde_json::json!({"kind": "local"}),
            cells: cells.clone(),
        };
        sweep.write(root).unwrap();
    }
    // Each on its own: 2 seeds.
    assert_eq!(read_sweeps(std::slice::from_ref(&slurm)).unwrap().curves[0].n_seeds, 2);
    // Together they would make 4 "seeds" of 2 runs each counted twice (a std too small).
    let err = read_sweeps(&[slurm.clone(), ray.clone()]).unwrap_err().to_string();
    assert!(err.contains("seed 0 of Pendulum-v1 sac default is in two cells"), "{err}");
    assert!(err.contains(&slurm.display().to_string()) && err.contains(&ray.display().to_string()), "{err}");
}
