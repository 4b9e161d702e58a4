//! The whole-process half of `protosac-bench throughput`: `protosac train` as a subprocess
//! against Stable-Baselines3 2.9 SAC (scripts/sb3_sac.py in the project's venv) on the same
//! env, steps and hyperparameters, runs interleaved (ours, SB3, ours, SB3, ...) so that a drift
//! in the machine's load hits both alike; each process is timed from spawn to exit. With
//! `--concurrent K`, K copies of our run at once, each against its idle (alone) speed.

use anyhow::{bail, Context, Result};
use inspector_core::checkpoint::Algo;
use inspector_core::envs::bridge::{venv_dir, without_build_shim};
use inspector_core::hyperparams::{EntCoef, SacHyperparams};
use protosac_cli::cli::train::hyperparams;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::str::FromStr;
use std::time::Instant;

use crate::training::{median, tempdir};

/// The Stable-Baselines3 version the anchor is (scripts/requirements/bench.txt).
const SB3_VERSION: &str = "2.9.0";

/// One whole-process measurement: `algo` for `steps` env steps (`--whole sac=3000`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WholeRun {
    pub algo: Algo,
    pub steps: usize,
}

/// `--whole`: `ALGO=STEPS` comma-separated, or `none`.
#[derive(Clone, Debug, PartialEq)]
pub struct WholeRuns(pub Vec<WholeRun>);

impl FromStr for WholeRuns {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s.trim() == "none" {
            return Ok(Self(Vec::new()));
        }
        let one = |part: &str| -> Result<WholeRun, String> {
            let (algo, steps) = part
                .split_once('=')
                .ok_or_else(|| format!("`{part}`: expected ALGO=STEPS, e.g. sac=3000"))?;
            let algo: Algo = algo.trim().parse().map_err(|e| format!("`{part}`: {e}"))?;
            if !matches!(algo, Algo::Sac | Algo::ProtoSac) {
                return Err(format!("`{part}`: only sac and protosac are trained by RL"));
            }
            let steps = steps.trim().parse().map_err(|e| format!("`{part}`: steps: {e}"))?;
            Ok(WholeRun { algo, steps })
        };
        s.split(',').map(one).collect::<Result<_, _>>().map(Self)
    }
}

/// What a whole-process comparison needs beside its runs.
pub struct Settings<'a> {
    pub env: &'a str,
    pub device: &'a str,
    /// `--threads`, handed on to both sides when given.
    pub threads: Option<i32>,
    pub repeats: usize,
    pub concurrent: usize,
    /// The venv's Python with stable-baselines3 (`None`: `--no-anchor`).
    pub anchor: Option<PathBuf>,
}

/// SB3 `SAC(...)`'s settings from our SAC's hyperparameters on that env, under SB3's names, as
/// scripts/sb3_sac.py reads them.
pub fn sb3_hyperparams(hp: &SacHyperparams) -> Value {
    json!({
        "learning_rate": hp.learning_rate,
        "buffer_size": hp.buffer_size,
        "learning_starts": hp.learning_starts,
        "batch_size": hp.batch_size,
        "tau": hp.tau,
        "gamma": hp.gamma,
        "train_freq": hp.train_freq,
        "gradient_steps": hp.gradient_steps,
        // SB3 reads "auto_<init>" as a learned α starting from init.
        "ent_coef": match hp.ent_coef {
            EntCoef::Auto { init } => json!(format!("auto_{init}")),
            EntCoef::Fixed { value } => json!(value),
        },
        "target_entropy": hp.target_entropy.map_or(json!("auto"), |t| json!(t)),
        "target_update_interval": hp.target_update_interval,
        "net_arch": hp.net_arch,
        "use_sde": hp.use_sde,
        "log_std_init": hp.log_std_init,
        "full_std": hp.full_std,
        "sde_sample_freq": hp.sde_sample_freq,
        "use_sde_at_warmup": hp.use_sde_at_warmup,
    })
}

/// The venv's Python, once it imports stable_baselines3 (a different version is reported,
/// not refused).
pub fn find_anchor() -> Result<PathBuf> {
    let venv = venv_dir();
    let python = venv.join("bin/python");
    let mut cmd = Command::new(&python);
    cmd.args(["-c", "import stable_baselines3; print(stable_baselines3.__version__)"]);
    without_build_shim(&mut cmd);
    let out = cmd.stderr(Stdio::null()).output();
    let version = match out {
        Ok(o) if o.status.success() => String::from_utf8_lossy(&o.stdout).trim().to_string(),
        _ => bail!(
            "stable_baselines3 is not importable by {}: run scripts/setup-venv.sh --bench (installs stable-baselines3=={SB3_VERSION} into {}), or pass --no-anchor",
            python.display(),
            venv.display()
        ),
    };
    if version != SB3_VERSION {
        eprintln!("warning: the anchor is stable-baselines3 {version}, not {SB3_VERSION}");
    }
    Ok(python)
}

/// A process's wall time from spawn to exit, and its stdout.
struct Finished {
    wall: f64,
    stdout: String,
}

fn run_timed(mut cmd: Command, what: &str) -> Result<Finished> {
    let t = Instant::now();
    let child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {what}"))?;
    let out = child.wait_with_output().with_context(|| format!("waiting for {what}"))?;
    let wall = t.elapsed().as_secs_f64();
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let tail: Vec<&str> = err.lines().rev().take(15).collect();
        let tail: Vec<&str> = tail.into_iter().rev().collect();
        bail!("{what} failed ({}):\n{}", out.status, tail.join("\n"));
    }
    Ok(Finished { wall, stdout: String::from_utf8_lossy(&out.stdout).into_owned() })
}

/// `protosac train` beside this executable.
fn protosac_binary() -> Result<PathBuf> {
    let bin = std::env::current_exe()?.with_file_name("protosac");
    if !bin.is_file() {
        bail!("{} not found: build the workspace (cargo build --release)", bin.display());
    }
    Ok(bin)
}

fn ours(bin: &Path, s: &Settings, run: WholeRun, seed: u64, out: &Path) -> Command {
    let mut cmd = Command::new(bin);
    cmd.args(["train", "--env", s.env, "--algo", run.algo.as_str(), "--device", s.device])
        .args(["--steps", &run.steps.to_string(), "--eval-episodes", "0", "--seed", &seed.to_string()])
        .arg("--out")
        .arg(out);
    if let Some(n) = s.threads {
        cmd.args(["--threads", &n.to_string()]);
    }
    cmd
}

/// Env steps/s of the training loop, from `train`'s "(N env steps/s of training)".
fn loop_rate(stdout: &str) -> Option<f64> {
    let (before, _) = stdout.split_once(" env steps/s of training")?;
    before.rsplit('(').next()?.trim().parse().ok()
}

fn sb3(python: &Path, s: &Settings, steps: usize, seed: u64, hp: &Value) -> Command {
    let mut cmd = Command::new(python);
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/sb3_sac.py");
    let env = s.env.strip_prefix("gym:").unwrap_or(s.env);
    cmd.args([script, "--env", env, "--steps", &steps.to_string(), "--seed", &seed.to_string()]).args([
        "--device",
        s.device,
        "--hp",
        &hp.to_string(),
    ]);
    if let Some(n) = s.threads {
        cmd.args(["--threads", &n.to_string()]);
    }
    without_build_shim(&mut cmd);
    cmd
}

/// The script's JSON line (its last line on stdout).
fn sb3_report(stdout: &str) -> Result<Value> {
    let line = stdout.lines().rev().find(|l| l.starts_with('{')).context("sb3_sac.py printed no JSON")?;
    serde_json::from_str(line).context("sb3_sac.py's JSON line")
}

/// Runs the comparison and prints each run, the medians and the ratios.
pub fn whole_process(s: &Settings, runs: &[WholeRun]) -> Result<()> {
    if runs.is_empty() {
        return Ok(());
    }
    let bin = protosac_binary()?;
    let (hp, _) = hyperparams(s.env, Algo::Sac, None, &[])?;
    let hp = sb3_hyperparams(&hp);
    let anchor = match &s.anchor {
        Some(_) => "Stable-Baselines3 SAC with our SAC's hyperparameters",
        None => "no anchor (--no-anchor)",
    };
    println!(
        "whole process: `protosac train --eval-episodes 0` (default recordings) against {anchor}, repeats {} interleaved, wall time from spawn to exit",
        s.repeats
    );
    let dir = tempdir()?;
    // Per run: our walls; per step count: SB3's walls (shared by runs of the same length).
    let mut our_walls = vec![Vec::new(); runs.len()];
    let mut sb3_walls: Vec<(usize, Vec<f64>)> = Vec::new();
    let mut versions_shown = false;
    for r in 0..s.repeats.max(1) {
        let mut sb3_done = Vec::new();
        for (i, &run) in runs.iter().enumerate() {
            let out = dir.join(format!("whole-{}-{r}", run.algo));
            let f = run_timed(ours(&bin, s, run, r as u64, &out), "protosac train")?;
            let _ = std::fs::remove_dir_all(&out);
            let rate = loop_rate(&f.stdout).map(|x| format!(", loop {x:.0} env steps/s")).unwrap_or_default();
            println!(
                "  repeat {r}: ours {:>8} {:>6} steps: {:7.2} s, {:6.1} env steps/s{rate}",
                run.algo.as_str(),
                run.steps,
                f.wall,
                run.steps as f64 / f.wall
            );
            our_walls[i].push(f.wall);
            let Some(python) = &s.anchor else { continue };
            if sb3_done.contains(&run.steps) {
                continue;
            }
            sb3_done.push(run.steps);
            let f = run_timed(sb3(python, s, run.steps, r as u64, &hp), "scripts/sb3_sac.py")?;
            let rep = sb3_report(&f.stdout)?;
            if !versions_shown {
                println!("  SB3 side: {} torch threads, versions {}", rep["torch_threads"], rep["versions"]);
                versions_shown = true;
            }
            println!(
                "  repeat {r}: SB3  {:>8} {:>6} steps: {:7.2} s, {:6.1} env steps/s, learn() {:.2} s",
                "sac",
                run.steps,
                f.wall,
                run.steps as f64 / f.wall,
                rep["learn_seconds"].as_f64().unwrap_or(f64::NAN)
            );
            match sb3_walls.iter_mut().find(|(n, _)| *n == run.steps) {
                Some((_, w)) => w.push(f.wall),
                None => sb3_walls.push((run.steps, vec![f.wall])),
            }
        }
    }
    let mut idle = Vec::new();
    for (run, walls) in runs.iter().zip(our_walls) {
        let ours = median(walls);
        idle.push(run.steps as f64 / ours);
        let sb3 = sb3_walls.iter().find(|(n, _)| *n == run.steps).map(|(_, w)| median(w.clone()));
        let vs = sb3
            .map(|w| {
                format!(
                    "; SB3 SAC {w:.2} s ({:.1} env steps/s): SB3 wall / ours wall {:.2}x",
                    run.steps as f64 / w,
                    w / ours
                )
            })
            .unwrap_or_default();
        println!(
            "  median {:>8} {:>6} steps: ours {ours:.2} s ({:.1} env steps/s){vs}",
            run.algo.as_str(),
            run.steps,
            run.steps as f64 / ours
        );
    }
    if s.concurrent > 1 {
        concurrent(s, &bin, runs, &idle, &dir)?;
    }
    Ok(())
}

/// K copies of each run at once (seeds 100, 101, ...): each copy's env steps/s against the
/// same run's idle median.
fn concurrent(s: &Settings, bin: &Path, runs: &[WholeRun], idle: &[f64], dir: &Path) -> Result<()> {
    let k = s.concurrent;
    println!("concurrent: {k} copies of our run at once, each against its idle median above");
    for (&run, &idle_sps) in runs.iter().zip(idle) {
        let results: Vec<Result<Finished>> = std::thread::scope(|scope| {
            let handles: Vec<_> = (0..k)
                .map(|c| {
                    let out = dir.join(format!("concurrent-{}-{c}", run.algo));
                    let cmd = ours(bin, s, run, 100 + c as u64, &out);
                    scope.spawn(move || {
                        let f = run_timed(cmd, "protosac train");
                        let _ = std::fs::remove_dir_all(&out);
                        f
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().expect("a run's thread")).collect()
        });
        let mut kept = Vec::new();
        for (c, f) in results.into_iter().enumerate() {
            let f = f?;
            let sps = run.steps as f64 / f.wall;
            kept.push(100.0 * sps / idle_sps);
            println!(
                "  copy {c}: {:>8} {:>6} steps: {:7.2} s, {:6.1} env steps/s = {:.0}% of idle ({idle_sps:.1})",
                run.algo.as_str(),
                run.steps,
                f.wall,
                sps,
                100.0 * sps / idle_sps
            );
        }
        let least = kept.iter().copied().fold(f64::INFINITY, f64::min);
        println!("  {} with {k} at once: the slowest copy kept {least:.0}% of idle", run.algo.as_str());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn whole_parses_algo_steps_pairs_and_none() {
        let w: WholeRuns = "sac=3000,protosac=8000".parse().expect("parses");
        let want =
            [WholeRun { algo: Algo::Sac, steps: 3000 }, WholeRun { algo: Algo::ProtoSac, steps: 8000 }];
        assert_eq!(w.0, want);
        assert_eq!("none".parse::<WholeRuns>().expect("none").0, vec![]);
        for bad in ["sac", "sac=x", "shared_pw_net=10", "dqn=5"] {
            assert!(bad.parse::<WholeRuns>().is_err(), "{bad}");
        }
    }

    #[test]
    fn sb3_settings_are_our_sacs_on_pendulum() {
        let (hp, _) = hyperparams("Pendulum-v1", Algo::Sac, None, &[]).expect("hp");
        let v = sb3_hyperparams(&hp);
        let keys = [
            "learning_rate",
            "buffer_size",
            "learning_starts",
            "batch_size",
            "tau",
            "gamma",
            "train_freq",
            "gradient_steps",
            "ent_coef",
            "target_entropy",
            "target_update_interval",
            "net_arch",
            "use_sde",
            "log_std_init",
            "full_std",
            "sde_sample_freq",
            "use_sde_at_warmup",
        ];
        let obj = v.as_object().expect("an object");
        let mut have: Vec<&str> = obj.keys().map(String::as_str).collect();
        have.sort();
        let mut want = keys.to_vec();
        want.sort();
        assert_eq!(have, want);
        assert_eq!(v["learning_rate"], json!(hp.learning_rate));
        assert_eq!(v["learning_rate"], json!(1e-3));
        assert_eq!(v["learning_starts"], json!(100));
        assert_eq!(v["buffer_size"], json!(hp.buffer_size));
        assert_eq!((v["batch_size"].clone(), v["train_freq"].clone()), (json!(256), json!(1)));
        assert_eq!((v["tau"].clone(), v["gamma"].clone()), (json!(hp.tau), json!(hp.gamma)));
        assert_eq!(v["gradient_steps"], json!(hp.gradient_steps));
        assert_eq!(v["ent_coef"], json!("auto_1"));
        assert_eq!(v["target_entropy"], json!("auto"));
        assert_eq!(v["target_update_interval"], json!(hp.target_update_interval));
        assert_eq!(v["net_arch"], json!([256, 256]));
        assert_eq!(v["log_std_init"], json!(hp.log_std_init));
        assert_eq!(v["use_sde"], json!(false));
        assert_eq!(v["sde_sample_freq"], json!(hp.sde_sample_freq));
        assert_eq!(v["use_sde_at_warmup"], json!(hp.use_sde_at_warmup));
        // A fixed α and a set target entropy go as numbers.
        let (hp, _) = hyperparams("MountainCarContinuous-v0", Algo::Sac, None, &["target_entropy=-2".into()])
            .expect("hp");
        let v = sb3_hyperparams(&hp);
        assert_eq!((v["ent_coef"].clone(), v["target_entropy"].clone()), (json!(0.1), json!(-2.0)));
        assert_eq!(v["use_sde"], json!(true));
    }

    #[test]
    fn loop_rate_reads_trains_summary_line() {
        let s = "training sac ...\ntrained 600 steps, 3 episodes in 4.1 s (147 env steps/s of training); checkpoint x\n";
        assert_eq!(loop_rate(s), Some(147.0));
        assert_eq!(loop_rate("nothing"), None);
    }
}
