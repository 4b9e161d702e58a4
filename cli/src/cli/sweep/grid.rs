//! The grid as cells: every env × algo × variant × seed becomes a cell with a stable name, a
//! run directory and the exact command that trains it (`protosac train … --resume auto`, so
//! the same command continues an interrupted run) or distils it (`protosac distill` from its
//! seed's SAC cell). Everything a cell's command takes is checked here, before anything is
//! submitted: the hyperparameters through `train`'s own builder, the distillation settings
//! through `reproduce`'s. [`merge`] joins a new grid with a directory's existing sweep.

use anyhow::{Context, Result};
use inspector_core::checkpoint::Algo;
use inspector_core::explain::sweep::{cell_name, Cell, CellStatus, Grid, Sweep, SWEEP_VERSION};
use std::path::Path;

use super::{BackendKind, GridArgs};

/// One ProtoSAC variant of `--variants`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variant {
    Default,
    /// Without L_orth (eq. 14; Figure 6).
    NoOrth,
    /// Without L_ent (eq. 15; Figure 6).
    NoEnt,
    /// N prototypes (Figure 7).
    Prototypes(i64),
}

impl Variant {
    pub fn parse(text: &str) -> Result<Variant> {
        Ok(match text.trim() {
            "default" => Variant::Default,
            "no-orth" => Variant::NoOrth,
            "no-ent" => Variant::NoEnt,
            other => match other.strip_prefix("prototypes=").map(str::parse::<i64>) {
                Some(Ok(n)) if n > 0 => Variant::Prototypes(n),
                _ => anyhow::bail!(
                    "--variants: `{other}` is not a variant (default, no-orth, no-ent, prototypes=N with N > 0)"
                ),
            },
        })
    }

    /// As sweep.json writes it.
    pub fn label(self) -> String {
        match self {
            Variant::Default => "default".into(),
            Variant::NoOrth => "no-orth".into(),
            Variant::NoEnt => "no-ent".into(),
            Variant::Prototypes(n) => format!("prototypes={n}"),
        }
    }

    /// `protosac train`'s flags for it.
    fn train_flags(self) -> Vec<String> {
        match self {
            Variant::Default => vec![],
            Variant::NoOrth => vec!["--no-orth-loss".into()],
            Variant::NoEnt => vec!["--no-ent-loss".into()],
            Variant::Prototypes(n) => vec!["--prototypes".into(), n.to_string()],
        }
    }
}

/// The grid part of sweep.json, as given.
pub fn grid_of(a: &GridArgs) -> Grid {
    Grid {
        envs: unique(&a.env),
        algos: unique(&a.algos).iter().map(|a| a.to_string()).collect(),
        seeds: unique(&a.seeds),
        variants: unique(&a.variants.iter().map(|v| v.trim().to_string()).collect::<Vec<_>>()),
        steps: a.steps.map(|s| match s {
            super::super::args::Steps::N(n) => n.to_string(),
            super::super::args::Steps::Paper => "paper".into(),
        }),
        hp: a.overrides.clone(),
    }
}

/// The cells of `a`'s grid under the sweep directory `root` (absolute), each command running
/// `binary` with `threads` torch threads. Refuses a bad hyperparameter, variant, env budget or
/// distillation setting before anything runs.
pub fn expand(a: &GridArgs, root: &Path, binary: &Path, threads: u32) -> Result<Vec<Cell>> {
    anyhow::ensure!(!a.env.is_empty(), "--env is empty");
    anyhow::ensure!(!a.seeds.is_empty(), "--seeds is empty");
    for algo in &a.algos {
        anyhow::ensure!(
            matches!(algo, Algo::Sac | Algo::ProtoSac | Algo::SharedPwNet),
            "--algos: `{algo}` is not one of the paper's methods (protosac, sac, shared_pw_net)"
        );
    }
    let variants: Vec<Variant> = a.variants.iter().map(|v| Variant::parse(v)).collect::<Result<_>>()?;
    // A value given twice (`--seeds 0,0`, `prototypes=10,prototypes=010`) would make two cells
    // of one name: two processes training into one run directory. Each cell once.
    let (envs, algos, seeds, variants) =
        (unique(&a.env), unique(&a.algos), unique(&a.seeds), unique(&variants));
    // Checked as `reproduce` checks them; the cells pass the overrides on as `distill --hp`.
    super::super::reproduce::paper_distill_hyperparams(&a.distill_overrides)?;
    let base = vec![binary.display().to_string(), "--threads".to_string(), threads.to_string()];
    let mut cells = Vec::new();
    for env in &envs {
        for &algo in algos.iter().filter(|a| **a != Algo::SharedPwNet) {
            let (hp, proto) = super::super::train::hyperparams(env, algo, None, &a.overrides)
                .with_context(|| format!("--hp for {env} {algo}"))?;
            let steps = super::super::args::Steps::resolve(a.steps, env, hp.n_timesteps)?;
            anyhow::ensure!(steps > 0, "--steps must be at least 1");
            for &variant in &variants {
                if algo != Algo::ProtoSac && variant != Variant::Default {
                    continue; // the variants are ProtoSAC's
                }
                let mut p = proto.clone();
                match variant {
                    Variant::Default => {}
                    Variant::NoOrth => p.orth_loss = false,
                    Variant::NoEnt => p.ent_loss = false,
                    Variant::Prototypes(n) => p.n_prototypes = n,
                }
                p.validate().with_context(|| format!("{env} protosac {}", variant.label()))?;
                for &seed in &seeds {
                    let name = cell_name(env, algo.as_str(), &variant.label(), seed);
                    let dir = Path::new("runs").join(&name);
                    let every = a.checkpoint_every.unwrap_or((steps / 10).max(1));
                    let mut command = base.clone();
                    command.extend(strings(&["train", "--env", env, "--algo", algo.as_str()]));
                    command.extend(strings(&["--seed", &seed.to_string(), "--steps", &steps.to_string()]));
                    command.extend(strings(&["--out", &root.join(&dir).display().to_string()]));
                    // Every command continues its own run: a requeue, a resubmission or a
                    // second sweep runs the same argv.
                    command.extend(strings(&["--resume", "auto", "--save-replay-buffer"]));
                    command.extend(strings(&["--checkpoint-every", &every.to_string()]));
                    command.extend(variant.train_flags());
                    for kv in &a.overrides {
                        command.extend(strings(&["--hp", kv]));
                    }
                    command.extend(pass_through(a, true));
                    if let Some(r) = &a.record {
                        command.extend(strings(&["--record", r]));
                    }
                    cells.push(new_cell(
                        name,
                        env,
                        algo,
                        variant,
                        seed,
                        dir,
                        Some(steps as u64),
                        command,
                        None,
                    ));
                }
            }
        }
        if algos.contains(&Algo::SharedPwNet) && variants.contains(&Variant::Default) {
            for &seed in &seeds {
                let teacher = cell_name(env, Algo::Sac.as_str(), "default", seed);
                let name = cell_name(env, Algo::SharedPwNet.as_str(), "default", seed);
                let dir = Path::new("runs").join(&name);
                let mut command = base.clone();
                let teacher_model = root.join("runs").join(&teacher).join("agent.safetensors");
                command.extend(strings(&["distill", "--teacher", &teacher_model.display().to_string()]));
                command.extend(strings(&["--out", &root.join(&dir).display().to_string()]));
                command.extend(strings(&["--seed", &seed.to_string()]));
                for kv in &a.distill_overrides {
                    command.extend(strings(&["--hp", kv]));
                }
                command.extend(pass_through(a, false));
                cells.push(new_cell(
                    name,
                    env,
                    Algo::SharedPwNet,
                    Variant::Default,
                    seed,
                    dir,
                    None,
                    command,
                    Some(teacher),
                ));
            }
        }
    }
    anyhow::ensure!(
        !cells.is_empty(),
        "the grid has no cells (the variants are ProtoSAC's: add protosac to --algos)"
    );
    Ok(cells)
}

/// `values` in their first order, each once.
fn unique<T: PartialEq + Clone>(values: &[T]) -> Vec<T> {
    let mut out: Vec<T> = Vec::with_capacity(values.len());
    for v in values {
        if !out.contains(v) {
            out.push(v.clone());
        }
    }
    out
}

/// The options `train` and `distill` both take, and (`train`) `--eval-freq`.
fn pass_through(a: &GridArgs, train: bool) -> Vec<String> {
    let mut out = Vec::new();
    if let (Some(f), true) = (a.eval_freq, train) {
        out.extend(strings(&["--eval-freq", &f.to_string()]));
    }
    if let Some(n) = a.eval_episodes {
        out.extend(strings(&["--eval-episodes", &n.to_string()]));
    }
    if let Some(d) = &a.device {
        out.extend(strings(&["--device", d]));
    }
    out
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

#[allow(clippy::too_many_arguments)]
fn new_cell(
    name: String,
    env: &str,
    algo: Algo,
    variant: Variant,
    seed: u64,
    dir: std::path::PathBuf,
    steps: Option<u64>,
    command: Vec<String>,
    depends_on: Option<String>,
) -> Cell {
    Cell {
        name,
        env: env.to_string(),
        algo: algo.as_str().to_string(),
        variant: variant.label(),
        seed,
        dir,
        steps,
        command,
        depends_on,
        job_id: None,
        status: CellStatus::Pending,
        attempts: 0,
        exit_code: None,
        latest_eval: None,
        started: None,
        finished: None,
    }
}

/// What makes two commands the same run: everything but the binary's path and `--threads`
/// (how many cores a cell gets is the backend's business, not the run's).
fn identity(command: &[String]) -> Vec<&str> {
    let mut out = Vec::new();
    let mut it = command.iter().skip(1);
    while let Some(arg) = it.next() {
        if arg == "--threads" {
            it.next();
        } else {
            out.push(arg.as_str());
        }
    }
    out
}

/// The sweep to run: `new_cells` joined with the directory's `previous` sweep. Cells already
/// there keep their state (a finished run is never touched); new ones are added. A grid that
/// would change an existing cell's run (other steps, hyperparameters, evaluation) is refused.
pub fn merge(
    previous: Option<Sweep>,
    grid: Grid,
    backend: serde_json::Value,
    new_cells: Vec<Cell>,
    kind: BackendKind,
) -> Result<Sweep> {
    let Some(mut sweep) = previous else {
        let sweep = Sweep {
            version: SWEEP_VERSION,
            protosac_version: env!("CARGO_PKG_VERSION").to_string(),
            grid,
            backend,
            cells: new_cells,
        };
        check_dependencies(&sweep)?;
        return Ok(sweep);
    };
    let refuse = |what: String| {
        anyhow::anyhow!(
            "{what}: this directory's sweep.json was made with other settings; give another --out"
        )
    };
    if sweep.grid.steps != grid.steps {
        return Err(refuse(format!(
            "--steps {} (the sweep has {})",
            grid.steps.as_deref().unwrap_or("(env default)"),
            sweep.grid.steps.as_deref().unwrap_or("(env default)")
        )));
    }
    if sweep.grid.hp != grid.hp {
        return Err(refuse(format!("--hp {:?} (the sweep has {:?})", grid.hp, sweep.grid.hp)));
    }
    let old_kind = sweep.backend.get("kind").and_then(|k| k.as_str()).unwrap_or("local").to_string();
    if old_kind != kind.as_str() {
        if let Some(c) =
            sweep.cells.iter().find(|c| matches!(c.status, CellStatus::Queued | CellStatus::Running))
        {
            anyhow::bail!(
                "cell {} is still {} on the {old_kind} backend (job {}); wait for it or cancel it before \
                 switching this sweep to --backend {}",
                c.name,
                c.status.as_str(),
                c.job_id.as_deref().unwrap_or("?"),
                kind.as_str()
            );
        }
    }
    for new in new_cells {
        match sweep.cells.iter_mut().find(|c| c.name == new.name) {
            Some(old) => {
                let (a, b) = (identity(&old.command), identity(&new.command));
                if a != b {
                    let k = a.iter().zip(&b).position(|(x, y)| x != y).unwrap_or(a.len().min(b.len()));
                    // The option the differing value belongs to, where it is one.
                    let word = |cmd: &[&str]| match (k.checked_sub(1).map(|j| cmd[j]), cmd.get(k)) {
                        (Some(o), Some(v)) if o.starts_with("--") => format!("{o} {v}"),
                        (_, Some(v)) => v.to_string(),
                        (_, None) => "(end)".into(),
                    };
                    return Err(refuse(format!(
                        "cell {}: its command would have `{}` where sweep.json has `{}`",
                        new.name,
                        word(&b),
                        word(&a)
                    )));
                }
                if old.status != CellStatus::Done {
                    old.command = new.command;
                }
            }
            None => sweep.cells.push(new),
        }
    }
    fn union<T: PartialEq + Clone>(into: &mut Vec<T>, from: &[T]) {
        for x in from {
            if !into.contains(x) {
                into.push(x.clone());
            }
        }
    }
    union(&mut sweep.grid.envs, &grid.envs);
    union(&mut sweep.grid.algos, &grid.algos);
    union(&mut sweep.grid.seeds, &grid.seeds);
    union(&mut sweep.grid.variants, &grid.variants);
    sweep.backend = backend;
    sweep.protosac_version = env!("CARGO_PKG_VERSION").to_string();
    check_dependencies(&sweep)?;
    Ok(sweep)
}

/// Every distilled cell's SAC cell is in the sweep.
fn check_dependencies(sweep: &Sweep) -> Result<()> {
    for c in &sweep.cells {
        if let Some(d) = &c.depends_on {
            anyhow::ensure!(
                sweep.cell(d).is_some(),
                "cell {} is distilled from {d}, which is not in the sweep: add sac to --algos",
                c.name
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(envs: &[&str], algos: &[Algo], seeds: &[u64], variants: &[&str]) -> GridArgs {
        GridArgs {
            env: envs.iter().map(|e| e.to_string()).collect(),
            algos: algos.to_vec(),
            seeds: seeds.to_vec(),
            variants: variants.iter().map(|v| v.to_string()).collect(),
            steps: Some(crate::cli::args::Steps::N(200)),
            overrides: vec![],
            distill_overrides: vec![],
            out: None,
            checkpoint_every: None,
            eval_freq: None,
            eval_episodes: None,
            record: None,
            device: None,
            binary: None,
        }
    }

    #[test]
    fn a_value_given_twice_makes_each_cell_once() {
        let a = args(
            &["Pendulum-v1", "Pendulum-v1"],
            &[Algo::ProtoSac, Algo::Sac, Algo::Sac, Algo::SharedPwNet],
            &[0, 1, 0],
            &["default", "prototypes=10", "prototypes=010", "default"],
        );
        let cells = expand(&a, Path::new("/sweep"), Path::new("/bin/protosac"), 1).unwrap();
        let mut names: Vec<&str> = cells.iter().map(|c| c.name.as_str()).collect();
        // 2 seeds x (protosac default + prototypes=10, sac, shared_pw_net).
        assert_eq!(names.len(), 8, "{names:?}");
        names.sort();
        names.dedup();
        assert_eq!(names.len(), 8, "two cells of one name");
        let grid = grid_of(&a);
        assert_eq!((grid.envs.len(), grid.algos.len(), grid.seeds), (1, 3, vec![0, 1]));
    }
}
