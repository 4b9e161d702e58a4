//! Sweep directories under `--models`: a real sweep directory (a sweep.json written through
//! inspector_explain::sweep, run directories holding copies of the fixture checkpoints,
//! evaluations.csv, finished.json, a resume sidecar) listed by `GET /api/sweeps` grouped by
//! cell, with each model's sweep and cell in `/api/models`; a rewritten sweep.json and a new
//! evaluation show up on the next scan without a restart; a malformed sweep.json is reported
//! in the listing and the server goes on serving; a sweep.json that is a FIFO, a symlink to
//! `/dev/zero` or over the size cap is refused without being read, at startup and while
//! serving (issue 19). The registry is driven directly (its scan is what the watcher runs) and
//! through a real `protosac-serve`.

use crate::common::{fixtures, get_status, http, Launch, Server, MODELS};
use inspector_explain::sweep::{cell_name, Cell, CellStatus, Grid, LatestEval, Sweep, SWEEP_VERSION};
use protosac_server::registry::Registry;
use serde_json::Value;
use std::path::Path;
use std::time::{Duration, Instant};

pub const EVAL_HEADER: &str = "step,mean,std,episodes,time,eval_seconds,returns,lengths\n";
/// Where the sweep sits under the models directory, beside a model of no sweep.
pub const SWEEP_SUBDIR: &str = "ablation";
pub const PROTO_CELL: &str = "Pendulum-v1-protosac-default-seed0";
pub const SAC_CELL: &str = "Pendulum-v1-sac-default-seed0";
pub const PENDING_CELL: &str = "Pendulum-v1-protosac-no-orth-seed0";

pub fn cell(algo: &str, variant: &str, seed: u64, status: CellStatus) -> Cell {
    let name = cell_name("Pendulum-v1", algo, variant, seed);
    Cell {
        dir: format!("runs/{name}").into(),
        command: vec!["protosac".into(), "train".into(), "--resume".into(), "auto".into()],
        name,
        env: "Pendulum-v1".into(),
        algo: algo.into(),
        variant: variant.into(),
        seed,
        steps: Some(1500),
        depends_on: None,
        job_id: None,
        status,
        attempts: u32::from(status != CellStatus::Pending),
        exit_code: None,
        latest_eval: None,
        started: None,
        finished: None,
    }
}

/// The sweep.json the tests start from: SAC recorded `running` (its run has finished.json, so
/// it shows as done), ProtoSAC running, ProtoSAC no-orth pending with no run directory yet.
pub fn initial_sweep() -> Sweep {
    Sweep {
        version: SWEEP_VERSION,
        protosac_version: "0.1.0".into(),
        grid: Grid {
            envs: vec!["Pendulum-v1".into()],
            algos: vec!["protosac".into(), "sac".into()],
            seeds: vec![0],
            variants: vec!["default".into(), "no-orth".into()],
            steps: Some("1500".into()),
            hp: vec![],
        },
        backend: serde_json::json!({"kind": "local", "jobs": 2}),
        cells: vec![
            cell("protosac", "default", 0, CellStatus::Running),
            cell("sac", "default", 0, CellStatus::Running),
            cell("protosac", "no-orth", 0, CellStatus::Pending),
        ],
    }
}

fn copy(model: &str, to: &Path) {
    std::fs::create_dir_all(to.parent().unwrap()).unwrap();
    std::fs::copy(fixtures().join(format!("{model}.safetensors")), to).unwrap();
}

/// A models directory holding one loose model and the sweep `ablation/` (see [`initial_sweep`]).
pub fn sweep_models_dir() -> tempfile::TempDir {
    let root = tempfile::Builder::new().prefix("protosac-sweep-serve-").tempdir().unwrap();
    copy(MODELS[0], &root.path().join(format!("{}.safetensors", MODELS[0])));
    let sweep = root.path().join(SWEEP_SUBDIR);
    std::fs::create_dir_all(&sweep).unwrap();
    initial_sweep().write(&sweep).unwrap();
    let proto = sweep.join("runs").join(PROTO_CELL);
    copy(MODELS[0], &proto.join("agent.safetensors"));
    copy(MODELS[0], &proto.join("checkpoints/step_1000.safetensors"));
    copy(MODELS[0], &proto.join("checkpoints/step_500.safetensors"));
    // A resume sidecar (replay buffer, RNG states) is not a model: never loaded, never a failure.
    std::fs::write(proto.join("checkpoints/step_1000.state.safetensors"), b"not a model").unwrap();
    // One evaluation, and the next one still being written (no newline yet).
    let rows = format!("{EVAL_HEADER}500,-1250.5,40.25,2,1.0,0.1,-1210.25 -1290.75,200 200\n1000,-9");
    std::fs::write(proto.join("evaluations.csv"), rows).unwrap();
    let sac = sweep.join("runs").join(SAC_CELL);
    copy(MODELS[1], &sac.join("agent.safetensors"));
    copy(MODELS[1], &sac.join("best.safetensors"));
    let rows = format!(
        "{EVAL_HEADER}500,-1100,20,2,1.0,0.1,-1080 -1120,200 200\n1500,-160.5,12.5,2,3.0,0.1,-148 -173,200 200\n"
    );
    std::fs::write(sac.join("evaluations.csv"), rows).unwrap();
    std::fs::write(sac.join("finished.json"), r#"{"step": 1500, "target_steps": 1500}"#).unwrap();
    root
}

/// Completes the ProtoSAC run's half-written evaluations.csv row ("1000,-9…"): step 1000,
/// mean −950.25, std 7.5.
pub fn finish_the_row_being_written(sweep_dir: &Path) {
    let csv = sweep_dir.join("runs").join(PROTO_CELL).join("evaluations.csv");
    let mut f = std::fs::OpenOptions::new().append(true).open(&csv).unwrap();
    std::io::Write::write_all(&mut f, b"50.25,7.5,2,2.0,0.1,-942.75 -957.75,200 200\n").unwrap();
}

fn listing(registry: &Registry) -> Value {
    serde_json::to_value(registry.sweeps()).unwrap()
}

fn cell_of<'a>(sweep: &'a Value, name: &str) -> &'a Value {
    sweep["cells"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == name)
        .unwrap_or_else(|| panic!("no cell {name}: {sweep}"))
}

fn id(cell: &str, file: &str) -> String {
    format!("{SWEEP_SUBDIR}:runs:{cell}:{file}")
}

#[test]
fn a_sweep_is_listed_by_cell_with_status_latest_evaluation_and_models() {
    let dir = sweep_models_dir();
    let registry = Registry::new(dir.path().to_path_buf());
    registry.refresh();
    assert!(
        registry.failures().is_empty(),
        "the resume sidecar was read as a model: {:?}",
        registry.failures()
    );
    assert_eq!(registry.list().len(), 6);
    let all = listing(&registry);
    assert_eq!(all.as_array().unwrap().len(), 1, "{all}");
    let s = &all[0];
    assert_eq!(
        (s["dir"].as_str(), &s["error"], &s["serving_previous"]),
        (Some(SWEEP_SUBDIR), &Value::Null, &Value::Bool(false))
    );
    assert_eq!(s["backend"]["kind"], "local");
    assert_eq!(s["counts"], serde_json::json!({"done": 1, "running": 1, "pending": 1}));
    let names: Vec<&str> =
        s["cells"].as_array().unwrap().iter().map(|c| c["name"].as_str().unwrap()).collect();
    assert_eq!(names, [PROTO_CELL, SAC_CELL, PENDING_CELL], "sweep.json's order");

    let sac = cell_of(s, SAC_CELL);
    assert_eq!(
        (sac["status"].as_str(), sac["recorded_status"].as_str()),
        (Some("done"), Some("running")),
        "finished.json makes it done"
    );
    assert_eq!(sac["finished_file"], true);
    assert_eq!(sac["latest_eval"], serde_json::json!({"step": 1500, "mean": -160.5, "std": 12.5}));
    assert_eq!(sac["latest_eval_source"], "evaluations.csv");
    assert_eq!(
        sac["models"],
        serde_json::json!({"final": id(SAC_CELL, "agent"), "best": id(SAC_CELL, "best"), "checkpoints": []})
    );

    let proto = cell_of(s, PROTO_CELL);
    assert_eq!(proto["status"], "running");
    assert_eq!(
        proto["latest_eval"],
        serde_json::json!({"step": 500, "mean": -1250.5, "std": 40.25}),
        "the row being written is not read"
    );
    assert_eq!(proto["models"]["final"], id(PROTO_CELL, "agent"));
    assert_eq!(proto["models"]["best"], Value::Null);
    assert_eq!(
        proto["models"]["checkpoints"],
        serde_json::json!([id(PROTO_CELL, "checkpoints:step_500"), id(PROTO_CELL, "checkpoints:step_1000")]),
        "by step, not by name"
    );

    let pending = cell_of(s, PENDING_CELL);
    assert_eq!(
        (pending["status"].as_str(), &pending["latest_eval"], &pending["error"]),
        (Some("pending"), &Value::Null, &Value::Null)
    );
    assert_eq!(pending["models"]["checkpoints"], serde_json::json!([]));

    let m = registry.membership(&id(PROTO_CELL, "checkpoints:step_500")).expect("a sweep model");
    assert_eq!((m.sweep.as_str(), m.cell.as_str()), (SWEEP_SUBDIR, PROTO_CELL));
    assert_eq!(registry.membership(MODELS[0]), None, "the loose model is in no sweep");
}

#[test]
fn a_rewritten_sweep_json_and_a_new_evaluation_show_up_on_the_next_scan() {
    let dir = sweep_models_dir();
    let sweep_dir = dir.path().join(SWEEP_SUBDIR);
    let registry = Registry::new(dir.path().to_path_buf());
    registry.refresh();
    let mut sweep = initial_sweep();
    sweep.cells[2].status = CellStatus::Failed;
    sweep.cells[2].exit_code = Some(1);
    sweep.cells[2].latest_eval = Some(LatestEval { step: 0, mean: -1500.0, std: 1.0 });
    sweep.write(&sweep_dir).unwrap();
    finish_the_row_being_written(&sweep_dir);
    registry.refresh();
    let s = &listing(&registry)[0];
    let failed = cell_of(s, PENDING_CELL);
    assert_eq!((failed["status"].as_str(), failed["exit_code"].as_i64()), (Some("failed"), Some(1)));
    assert_eq!(failed["latest_eval_source"], "sweep.json", "no evaluations.csv: sweep.json's latest_eval");
    assert_eq!(
        cell_of(s, PROTO_CELL)["latest_eval"],
        serde_json::json!({"step": 1000, "mean": -950.25, "std": 7.5})
    );
    assert_eq!(s["counts"], serde_json::json!({"done": 1, "running": 1, "failed": 1}));
}

#[test]
fn a_malformed_sweep_json_is_reported_and_the_last_good_one_kept() {
    let dir = sweep_models_dir();
    let sweep_dir = dir.path().join(SWEEP_SUBDIR);
    let registry = Registry::new(dir.path().to_path_buf());
    registry.refresh();
    std::fs::write(sweep_dir.join("sweep.json"), "{\"version\": 1, \"cells\": [").unwrap();
    registry.refresh();
    let s = &listing(&registry)[0];
    let error = s["error"].as_str().unwrap();
    assert!(error.contains("not a sweep file") && error.starts_with("ablation/sweep.json"), "{s}");
    assert_eq!(s["serving_previous"], true);
    assert_eq!(s["cells"].as_array().unwrap().len(), 3, "the last good version is still shown");
    assert_eq!(registry.list().len(), 6, "the models are still served");

    // Read malformed from the start: reported, no cells. Another schema version says which.
    let fresh = Registry::new(dir.path().to_path_buf());
    fresh.refresh();
    let s = &listing(&fresh)[0];
    assert_eq!((s["serving_previous"].as_bool(), s["cells"].as_array().unwrap().len()), (Some(false), 0));
    let mut v2 = serde_json::to_value(initial_sweep()).unwrap();
    v2["version"] = 2.into();
    std::fs::write(sweep_dir.join("sweep.json"), v2.to_string()).unwrap();
    fresh.refresh();
    assert!(listing(&fresh)[0]["error"].as_str().unwrap().contains("version 2"));

    // A malformed evaluations.csv row is that cell's error; the other cells are unaffected.
    let csv = sweep_dir.join("runs").join(SAC_CELL).join("evaluations.csv");
    std::fs::write(&csv, format!("{EVAL_HEADER}1500,-160.5,12.5\n")).unwrap();
    initial_sweep().write(&sweep_dir).unwrap();
    fresh.refresh();
    let s = &listing(&fresh)[0];
    let sac = cell_of(s, SAC_CELL);
    assert!(sac["error"].as_str().unwrap().contains("3 fields"), "{sac}");
    assert_eq!((&sac["latest_eval"], sac["status"].as_str()), (&Value::Null, Some("done")));
    assert_eq!(cell_of(s, PROTO_CELL)["error"], Value::Null);

    // A cell whose dir leaves the sweep directory is reported and its files not read.
    let mut escaping = initial_sweep();
    escaping.cells[0].dir = "../../outside".into();
    escaping.write(&sweep_dir).unwrap();
    fresh.refresh();
    let s = &listing(&fresh)[0];
    assert_eq!(s["error"], Value::Null);
    let c = cell_of(s, PROTO_CELL);
    assert!(c["error"].as_str().unwrap().contains("not a path inside the sweep directory"), "{c}");
    assert_eq!(c["models"]["final"], Value::Null);
}

fn get_json(url: &str) -> Value {
    let mut res = http().get(url).call().unwrap_or_else(|e| panic!("GET {url}: {e}"));
    let status = res.status().as_u16();
    let body = res.body_mut().read_to_string().unwrap();
    assert_eq!(status, 200, "GET {url}: {body}");
    serde_json::from_str(&body).unwrap()
}

/// Polls `GET url` until `done` holds (the watcher scans every 500 ms); the deadline only
/// bounds a hung test.
fn wait_for(url: &str, what: &str, done: impl Fn(&Value) -> bool) -> Value {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let v = get_json(url);
        if done(&v) {
            return v;
        }
        assert!(Instant::now() < deadline, "{what} never showed: {v}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn the_real_server_follows_a_sweep_while_it_runs() {
    let dir = sweep_models_dir();
    let sweep_dir = dir.path().join(SWEEP_SUBDIR);
    let server = Server::on_dir(None, dir);
    let sweeps = format!("{}/api/sweeps", server.url);
    let s = get_json(&sweeps);
    assert_eq!(cell_of(&s[0], SAC_CELL)["status"], "done");
    let models = get_json(&format!("{}/api/models", server.url));
    let m = models
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["id"] == id(PROTO_CELL, "agent"))
        .expect("the cell's model");
    assert_eq!((m["sweep"].as_str(), m["cell"].as_str()), (Some(SWEEP_SUBDIR), Some(PROTO_CELL)));
    let loose = models.as_array().unwrap().iter().find(|m| m["id"] == MODELS[0]).unwrap();
    assert_eq!((&loose["sweep"], &loose["cell"]), (&Value::Null, &Value::Null));
    let one = get_json(&format!("{}/api/models/{}", server.url, id(SAC_CELL, "best")));
    assert_eq!(one["cell"], SAC_CELL);

    let mut sweep = initial_sweep();
    sweep.cells[2].status = CellStatus::Running;
    sweep.write(&sweep_dir).unwrap();
    wait_for(&sweeps, "the rewritten sweep.json", |s| cell_of(&s[0], PENDING_CELL)["status"] == "running");

    std::fs::write(sweep_dir.join("sweep.json"), "not json").unwrap();
    let s = wait_for(&sweeps, "the malformed sweep.json's error", |s| s[0]["error"].is_string());
    assert_eq!(cell_of(&s[0], PENDING_CELL)["status"], "running", "the last good version");
    assert_eq!(get_status(&format!("{}/api/models", server.url)), Some(200));
    assert_eq!(get_status(&format!("{}/readyz", server.url)), Some(200));
    assert!(!server.log().contains("panicked"), "{}", server.log());
}

fn mkfifo(path: &Path) {
    let ok = std::process::Command::new("mkfifo").arg(path).status().unwrap().success();
    assert!(ok, "mkfifo {}", path.display());
}

/// Puts a FIFO at `dir/sweep.json` the way a writer would replace the file: made beside it and
/// renamed over it, so a scan never sees the sweep without a sweep.json.
fn fifo_over(dir: &Path) {
    let tmp = dir.join(".sweep.json.fifo");
    mkfifo(&tmp);
    std::fs::rename(&tmp, dir.join("sweep.json")).unwrap();
}

/// Three more sweep directories beside `ablation/`: `fifo/` whose sweep.json is a FIFO (a plain
/// read blocks until a writer opens it: forever), `zero/` whose sweep.json is a symlink to
/// `/dev/zero` (a plain read grows until memory runs out) and `big/` whose sweep.json is a
/// sparse file over the 16 MiB cap.
fn hostile_sweeps(root: &Path) {
    for d in ["fifo", "zero", "big"] {
        std::fs::create_dir_all(root.join(d)).unwrap();
    }
    mkfifo(&root.join("fifo/sweep.json"));
    std::os::unix::fs::symlink("/dev/zero", root.join("zero/sweep.json")).unwrap();
    let big = std::fs::File::create(root.join("big/sweep.json")).unwrap();
    big.set_len(protosac_server::sweeps::MAX_SWEEP_FILE_BYTES + 1).unwrap();
}

fn sweep_named<'a>(all: &'a Value, dir: &str) -> &'a Value {
    all.as_array()
        .unwrap()
        .iter()
        .find(|s| s["dir"] == dir)
        .unwrap_or_else(|| panic!("no sweep {dir}: {all}"))
}

fn assert_refused(all: &Value) {
    for (dir, why) in [
        ("fifo", "not a regular file"),
        ("zero", "not a regular file"),
        ("big", "over the limit of 16 MiB for a sweep file"),
    ] {
        let s = sweep_named(all, dir);
        let error = s["error"].as_str().unwrap_or_else(|| panic!("{dir}: no error: {s}"));
        assert!(error.starts_with(&format!("{dir}/sweep.json: ")) && error.contains(why), "{dir}: {s}");
        assert_eq!(s["cells"], serde_json::json!([]), "{dir}: {s}");
    }
}

#[test]
fn a_sweep_json_that_is_a_fifo_dev_zero_or_too_big_is_refused_unread() {
    let dir = sweep_models_dir();
    hostile_sweeps(dir.path());
    let registry = std::sync::Arc::new(Registry::new(dir.path().to_path_buf()));
    // The scan runs on a thread of its own so that a read that blocks fails the test with a
    // message instead of hanging it; the deadline only bounds a hung scan.
    let (done, scanned) = std::sync::mpsc::channel();
    let r = registry.clone();
    std::thread::spawn(move || {
        r.refresh();
        let _ = done.send(());
    });
    scanned.recv_timeout(Duration::from_secs(60)).expect("the scan blocked on a sweep.json");
    let all = listing(&registry);
    assert_refused(&all);
    assert_eq!(cell_of(sweep_named(&all, SWEEP_SUBDIR), SAC_CELL)["status"], "done", "the good sweep");
    assert_eq!(registry.list().len(), 6, "the models are still served");
}

#[test]
fn a_hostile_sweep_json_neither_stops_the_real_server_starting_nor_freezes_its_watcher() {
    let dir = sweep_models_dir();
    let root = dir.path().to_path_buf();
    hostile_sweeps(&root);
    // At startup: the server becomes ready (Server::launch waits for /readyz 200).
    let mut server = Server::launch(Launch { models: dir, ..Default::default() });
    let sweeps = format!("{}/api/sweeps", server.url);
    assert_refused(&get_json(&sweeps));

    // While serving: the good sweep's sweep.json becomes a FIFO. The watcher reports it, keeps
    // the last good cells and still picks up what changes next.
    let sweep_dir = root.join(SWEEP_SUBDIR);
    fifo_over(&sweep_dir);
    let s = wait_for(&sweeps, "the FIFO's error", |all| sweep_named(all, SWEEP_SUBDIR)["error"].is_string());
    let s = sweep_named(&s, SWEEP_SUBDIR);
    assert!(s["error"].as_str().unwrap().contains("not a regular file"), "{s}");
    assert_eq!((s["serving_previous"].as_bool(), s["cells"].as_array().unwrap().len()), (Some(true), 3));
    copy(MODELS[1], &root.join("later.safetensors"));
    wait_for(&format!("{}/api/models", server.url), "a model added after the FIFO", |m| {
        m.as_array().unwrap().iter().any(|m| m["id"] == "later")
    });
    // A good sweep.json again is read again.
    std::fs::remove_file(sweep_dir.join("sweep.json")).unwrap();
    initial_sweep().write(&sweep_dir).unwrap();
    wait_for(&sweeps, "the good sweep.json again", |all| sweep_named(all, SWEEP_SUBDIR)["error"].is_null());
    assert!(!server.log().contains("panicked"), "{}", server.log());

    // SIGTERM still ends it beside the FIFOs.
    fifo_over(&sweep_dir);
    let pid = server.process().child.id().to_string();
    assert!(std::process::Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    server
        .process()
        .wait_exit("protosac-serve after SIGTERM beside a FIFO sweep.json", Duration::from_secs(15));
}
