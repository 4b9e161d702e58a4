//! `protosac sweep`: the paper's grid (env × algo × variant × seed) handed to a scheduler that
//! exists already (Slurm job arrays, a Ray cluster's Jobs API) or run here as child processes
//! (the default). The directory's `sweep.json` (schema: `inspector_core::explain::sweep`) holds
//! every cell's exact command, its backend job id and its status, so running the same command
//! again skips finished cells, picks up running ones and resubmits failed ones, and every cell's
//! command is itself resumable (`train --resume auto`). The flow: [`grid`] expands the options
//! into cells and merges them with an existing sweep, [`state`] reads what the run directories
//! say, a backend ([`local`], [`slurm`], [`ray`]) submits and tracks, [`display`] shows it.
//! User documentation: docs/sweeps.md.

mod display;
mod grid;
mod local;
mod ray;
mod slurm;
mod state;

use anyhow::{Context, Result};
use inspector_core::explain::sweep::{CellStatus, Sweep};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SweepArgs {
    #[command(subcommand)]
    pub view: Option<SweepView>,
    #[command(flatten)]
    pub grid: GridArgs,
    #[command(flatten)]
    pub backend: BackendArgs,
    /// Return once the cells are submitted (slurm, ray); `protosac sweep status DIR` shows them
    /// later, and the same command again waits for them.
    #[arg(long)]
    pub no_wait: bool,
}

#[derive(clap::Subcommand)]
pub enum SweepView {
    /// Print a sweep directory's table (asks the backend where its cells stand first).
    Status {
        /// The sweep directory (`--out` of the sweep).
        dir: PathBuf,
    },
}

/// What to run: the grid and the options every cell's command gets.
#[derive(clap::Args, Clone)]
pub struct GridArgs {
    /// Env ids, comma-separated.
    #[arg(long, value_delimiter = ',', required = true)]
    pub env: Vec<String>,
    /// Methods: `protosac`, `sac`, `shared_pw_net` (distilled from the same seed's SAC cell).
    #[arg(long, value_delimiter = ',', default_value = "protosac,sac")]
    pub algos: Vec<inspector_core::checkpoint::Algo>,
    #[arg(long, value_delimiter = ',', default_value = "0,1,2")]
    pub seeds: Vec<u64>,
    /// ProtoSAC variants: `default`, `no-orth` (without L_orth, Figure 6), `no-ent` (without
    /// L_ent), `prototypes=N` (Figure 7). SAC and Shared-PW-Net cells exist for `default` only.
    #[arg(long, value_delimiter = ',', default_value = "default")]
    pub variants: Vec<String>,
    /// Env steps per training cell, or `paper` for Table 4's (default: the env's `n_timesteps`).
    #[arg(long)]
    pub steps: Option<super::args::Steps>,
    /// Override one hyperparameter of every training cell, as `train --hp` (repeatable).
    #[arg(long = "hp", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// A Shared-PW-Net setting, as `distill --hp` and `reproduce --distill-hp` (repeatable).
    #[arg(long = "distill-hp", value_name = "KEY=VALUE")]
    pub distill_overrides: Vec<String>,
    /// The sweep directory: sweep.json, runs/<cell>/ (one run directory per cell).
    #[arg(long, required = true)]
    pub out: Option<PathBuf>,
    /// Checkpoint (with the replay buffer, for an exact resume) every N env steps (default:
    /// a tenth of the cell's steps).
    #[arg(long)]
    pub checkpoint_every: Option<usize>,
    /// As `train --eval-freq` (default: train's).
    #[arg(long)]
    pub eval_freq: Option<usize>,
    /// As `train --eval-episodes` and `distill --eval-episodes` (default: theirs).
    #[arg(long)]
    pub eval_episodes: Option<usize>,
    /// As `train --record` (default: train's, `mcap,rrd`).
    #[arg(long)]
    pub record: Option<String>,
    /// As `train --device`.
    #[arg(long)]
    pub device: Option<String>,
    /// The `protosac` binary the cells run; on a cluster it must exist at this path on every
    /// node (default: this executable).
    #[arg(long)]
    pub binary: Option<PathBuf>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum BackendKind {
    Local,
    Slurm,
    Ray,
}

impl BackendKind {
    pub fn as_str(self) -> &'static str {
        match self {
            BackendKind::Local => "local",
            BackendKind::Slurm => "slurm",
            BackendKind::Ray => "ray",
        }
    }
}

/// Where the cells run.
#[derive(clap::Args, Clone)]
pub struct BackendArgs {
    #[arg(long, value_enum, default_value_t = BackendKind::Local)]
    pub backend: BackendKind,
    /// Cells at a time: local (default 1; each gets cores / N torch threads), slurm (the
    /// array's `%N` throttle; default unthrottled); Ray schedules by --ray-num-cpus instead.
    #[arg(long)]
    pub jobs: Option<usize>,
    #[arg(long)]
    pub slurm_partition: Option<String>,
    /// `--time` of each array task, e.g. `04:00:00`.
    #[arg(long)]
    pub slurm_time: Option<String>,
    /// CPUs per array task (also the cell's torch threads; default 1).
    #[arg(long)]
    pub slurm_cpus_per_task: Option<u32>,
    /// GPUs per array task (`--gpus-per-task`).
    #[arg(long)]
    pub slurm_gpus: Option<u32>,
    #[arg(long)]
    pub slurm_account: Option<String>,
    /// An extra line for the job script's header, e.g. `'#SBATCH --qos=long'` (repeatable).
    #[arg(long, value_name = "LINE")]
    pub slurm_extra: Vec<String>,
    /// A file whose lines go after the generated `#SBATCH` lines and before the cell runs
    /// (your own `#SBATCH` lines, which take precedence, `module load`, environment setup).
    #[arg(long, value_name = "FILE")]
    pub slurm_template: Option<PathBuf>,
    /// Seconds before the time limit that Slurm signals the task (`--signal=B:USR1@S`): the
    /// cell checkpoints and the task requeues itself.
    #[arg(long, default_value_t = 120)]
    pub slurm_signal_lead: u32,
    /// The Ray cluster's dashboard, e.g. `http://HEAD:8265`.
    #[arg(long)]
    pub ray_address: Option<String>,
    /// CPUs each Ray job reserves (`entrypoint_num_cpus`; also the cell's torch threads).
    #[arg(long, default_value_t = 1.0)]
    pub ray_num_cpus: f64,
    /// GPUs each Ray job reserves (`entrypoint_num_gpus`).
    #[arg(long, default_value_t = 0.0)]
    pub ray_num_gpus: f64,
}

/// Seconds between looks at the backend while waiting.
const POLL_LOCAL: Duration = Duration::from_millis(500);
const POLL_CLUSTER: Duration = Duration::from_secs(2);

pub fn run(a: SweepArgs) -> Result<()> {
    if let Some(SweepView::Status { dir }) = a.view {
        return status(&dir);
    }
    let out = a.grid.out.clone().expect("clap requires --out");
    // Absolute: the cells run from other working directories (a Slurm node, a Ray worker).
    let root = std::path::absolute(&out).with_context(|| format!("--out {}", out.display()))?;
    if a.no_wait && a.backend.backend == BackendKind::Local {
        anyhow::bail!(
            "--no-wait needs a cluster backend (--backend slurm|ray): the local backend's cells are \
             this command's children (run it under nohup or tmux instead)"
        );
    }
    // Everything is checked before the directory is made.
    let mut backend = backend(&a.backend, &root)?;
    let binary = match &a.grid.binary {
        Some(b) => b.clone(),
        None => std::env::current_exe().context("finding the protosac executable")?,
    };
    let threads = backend.threads_per_cell();
    let new_cells = grid::expand(&a.grid, &root, &binary, threads)?;
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let _lock = state::Lock::take(&root)?
        .with_context(|| format!("another `protosac sweep` is working on {}", root.display()))?;
    let previous =
        if inspector_core::explain::sweep::is_sweep_dir(&root) { Some(Sweep::read(&root)?) } else { None };
    let mut sweep =
        grid::merge(previous, grid::grid_of(&a.grid), backend.options(), new_cells, a.backend.backend)?;
    // What the run directories say first (a cell may have finished while nobody watched),
    // then what the backend says about the cells it holds.
    state::refresh_from_disk(&mut sweep, &root)?;
    backend.poll(&mut sweep)?;
    state::refresh_from_disk(&mut sweep, &root)?;
    // Failed cells are submitted again: their commands resume.
    for c in sweep.cells.iter_mut().filter(|c| c.status == CellStatus::Failed) {
        c.status = CellStatus::Pending;
        c.job_id = None;
    }
    sweep.write(&root)?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        let _ = ctrlc::set_handler(move || {
            if stop.swap(true, Ordering::SeqCst) {
                std::process::exit(130);
            }
        });
    }
    let mut view = display::Progress::new(&sweep, &root);
    // Written when something changed: the dashboard reloads the directory on every write.
    let mut written = sweep.clone();
    loop {
        state::fail_broken_dependencies(&mut sweep);
        backend.submit(&mut sweep)?;
        if sweep != written {
            sweep.write(&root)?;
            written = sweep.clone();
        }
        view.update(&sweep);
        let active = sweep.cells.iter().any(|c| !matches!(c.status, CellStatus::Done | CellStatus::Failed));
        if !active {
            break;
        }
        if a.no_wait {
            view.finish();
            if backend.needs_waiting_to_submit(&sweep) {
                println!("cells waiting for the cell they depend on are submitted by the same command again");
            }
            println!(
                "submitted; `protosac sweep status {}` shows the cells, the same command again waits for them",
                root.display()
            );
            // A cell that failed already (at submission, or earlier and again) is an error
            // now, not only when somebody waits for it.
            return fail_if_any_failed(&sweep, &root);
        }
        if stop.load(Ordering::SeqCst) {
            view.finish();
            backend.interrupt(&mut sweep)?;
            state::refresh_from_disk(&mut sweep, &root)?;
            sweep.write(&root)?;
            eprintln!("{}", backend.interrupted_note(&root));
            std::process::exit(130);
        }
        std::thread::sleep(if a.backend.backend == BackendKind::Local { POLL_LOCAL } else { POLL_CLUSTER });
        backend.poll(&mut sweep)?;
        state::refresh_from_disk(&mut sweep, &root)?;
    }
    view.finish();
    print!("{}", display::table(&sweep));
    fail_if_any_failed(&sweep, &root)?;
    println!("all {} cells done: {}", sweep.cells.len(), root.display());
    Ok(())
}

/// An error that lists the failed cells with where to look, if there are any.
fn fail_if_any_failed(sweep: &Sweep, root: &Path) -> Result<()> {
    let failed: Vec<_> = sweep.cells.iter().filter(|c| c.status == CellStatus::Failed).collect();
    if failed.is_empty() {
        return Ok(());
    }
    let lines: Vec<String> = failed.iter().map(|c| state::failure_line(c, root)).collect();
    anyhow::bail!(
        "{} of {} cells failed (the same command again resubmits them; they resume):\n{}",
        failed.len(),
        sweep.cells.len(),
        lines.join("\n")
    )
}

/// `protosac sweep status DIR`: the table, after asking the backend (when no other sweep
/// process holds the directory: then its file is current).
fn status(dir: &Path) -> Result<()> {
    let root = std::path::absolute(dir).with_context(|| format!("{}", dir.display()))?;
    let mut sweep = Sweep::read(&root)?;
    if let Some(_lock) = state::Lock::take(&root)? {
        let args = BackendArgs::from_json(&sweep.backend)?;
        // Local cells are found again by pid: one still marked running whose process is gone
        // ended with the sweep that ran it.
        backend(&args, &root)?.poll(&mut sweep)?;
        state::refresh_from_disk(&mut sweep, &root)?;
        sweep.write(&root)?;
    }
    print!("{}", display::table(&sweep));
    Ok(())
}

/// What every backend does for the loop above.
trait Backend {
    /// Torch threads each cell's command gets.
    fn threads_per_cell(&self) -> u32;
    /// The backend's part of sweep.json (`kind` and its options).
    fn options(&self) -> serde_json::Value;
    /// Submits the pending cells it can (a dependent cell once its dependency allows).
    fn submit(&mut self, sweep: &mut Sweep) -> Result<()>;
    /// Updates queued and running cells from the backend.
    fn poll(&mut self, sweep: &mut Sweep) -> Result<()>;
    /// Whether some pending cell can only be submitted later, by a sweep that waits.
    fn needs_waiting_to_submit(&self, sweep: &Sweep) -> bool;
    /// Ctrl-C: the local backend stops its children (they checkpoint and exit 75).
    fn interrupt(&mut self, sweep: &mut Sweep) -> Result<()>;
    fn interrupted_note(&self, root: &Path) -> String;
}

fn backend(a: &BackendArgs, root: &Path) -> Result<Box<dyn Backend>> {
    Ok(match a.backend {
        BackendKind::Local => Box::new(local::Local::new(a, root)?),
        BackendKind::Slurm => Box::new(slurm::Slurm::new(a, root)?),
        BackendKind::Ray => Box::new(ray::Ray::new(a, root)?),
    })
}

impl BackendArgs {
    /// The options a sweep.json's `backend` recorded (for `status`).
    fn from_json(v: &serde_json::Value) -> Result<BackendArgs> {
        let s = |k: &str| v.get(k).and_then(|x| x.as_str()).map(str::to_string);
        let n = |k: &str| v.get(k).and_then(|x| x.as_u64());
        let f = |k: &str| v.get(k).and_then(|x| x.as_f64());
        let backend = match s("kind").as_deref() {
            Some("slurm") => BackendKind::Slurm,
            Some("ray") => BackendKind::Ray,
            _ => BackendKind::Local,
        };
        Ok(BackendArgs {
            backend,
            jobs: n("jobs").map(|j| j as usize),
            slurm_partition: s("partition"),
            slurm_time: s("time"),
            slurm_cpus_per_task: n("cpus_per_task").map(|c| c as u32),
            slurm_gpus: n("gpus").map(|g| g as u32),
            slurm_account: s("account"),
            slurm_extra: Vec::new(),
            slurm_template: None,
            slurm_signal_lead: n("signal_lead").unwrap_or(120) as u32,
            ray_address: s("address"),
            ray_num_cpus: f("num_cpus").unwrap_or(1.0),
            ray_num_gpus: f("num_gpus").unwrap_or(0.0),
        })
    }
}
