//! `--backend local`: the cells as child processes of this command, `--jobs N` at a time, each
//! with cores / N torch threads, a Shared-PW-Net cell once its SAC cell is done. Each child has
//! its own process group, so a terminal's Ctrl-C reaches only the sweep, which then stops the
//! children with SIGTERM (they checkpoint and exit 75) and leaves the sweep resumable. A cell
//! still running from an earlier sweep process (killed without that) is found again by its pid.

use anyhow::{Context, Result};
use inspector_core::explain::sweep::{CellStatus, Sweep};
use std::collections::HashMap;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use super::state;

/// The exit status of a run stopped by a signal and resumable (EX_TEMPFAIL), as `train` exits.
const EXIT_INTERRUPTED: i32 = 75;

pub struct Local {
    jobs: usize,
    threads: u32,
    root: PathBuf,
    /// This process's children, by cell name.
    children: HashMap<String, Child>,
}

impl Local {
    pub fn new(a: &super::BackendArgs, root: &Path) -> Result<Local> {
        let jobs = a.jobs.unwrap_or(1);
        anyhow::ensure!(jobs >= 1, "--jobs must be at least 1");
        let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
        let threads = (cores / jobs).max(1) as u32;
        Ok(Local { jobs, threads, root: root.to_path_buf(), children: HashMap::new() })
    }

    fn spawn(&mut self, sweep: &mut Sweep, k: usize) -> Result<()> {
        let c = &mut sweep.cells[k];
        let dir = c.run_dir(&self.root);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let log = |name: &str| {
            let path = dir.join(name);
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .with_context(|| format!("opening {}", path.display()))
        };
        let child = Command::new(&c.command[0])
            .args(&c.command[1..])
            .stdin(Stdio::null())
            .stdout(log("stdout.log")?)
            .stderr(log("stderr.log")?)
            .process_group(0)
            .spawn()
            .with_context(|| format!("starting {} for cell {}", c.command[0], c.name))?;
        c.job_id = Some(child.id().to_string());
        c.status = CellStatus::Running;
        c.attempts += 1;
        c.exit_code = None;
        c.started = Some(state::now());
        c.finished = None;
        self.children.insert(c.name.clone(), child);
        Ok(())
    }

    /// Running cells this process did not start: from an earlier sweep process, still alive.
    fn adopted(&self, sweep: &Sweep) -> usize {
        sweep
            .cells
            .iter()
            .filter(|c| c.status == CellStatus::Running && !self.children.contains_key(&c.name))
            .count()
    }
}

/// Whether `pid` is alive and is `cell_dir`'s command (a pid can be reused).
fn runs_cell(pid: &str, cell_dir: &Path) -> bool {
    let Ok(cmdline) = std::fs::read(format!("/proc/{pid}/cmdline")) else { return false };
    let want = cell_dir.display().to_string();
    cmdline.split(|b| *b == 0).any(|arg| arg == want.as_bytes())
}

fn exit_code(status: std::process::ExitStatus) -> i32 {
    use std::os::unix::process::ExitStatusExt;
    status.code().unwrap_or_else(|| 128 + status.signal().unwrap_or(0))
}

impl super::Backend for Local {
    fn threads_per_cell(&self) -> u32 {
        self.threads
    }

    fn options(&self) -> serde_json::Value {
        serde_json::json!({"kind": "local", "jobs": self.jobs, "threads": self.threads})
    }

    fn submit(&mut self, sweep: &mut Sweep) -> Result<()> {
        let mut busy = self.children.len() + self.adopted(sweep);
        for k in 0..sweep.cells.len() {
            if busy >= self.jobs {
                break;
            }
            let c = &sweep.cells[k];
            if c.status == CellStatus::Pending && state::dependency_done(sweep, c) {
                self.spawn(sweep, k)?;
                busy += 1;
            }
        }
        Ok(())
    }

    fn poll(&mut self, sweep: &mut Sweep) -> Result<()> {
        let root = self.root.clone();
        for c in &mut sweep.cells {
            if let Some(child) = self.children.get_mut(&c.name) {
                if let Some(status) = child.try_wait()? {
                    self.children.remove(&c.name);
                    state::job_ended(c, &root, Some(exit_code(status)))?;
                }
            } else if matches!(c.status, CellStatus::Running | CellStatus::Queued) {
                let alive = c.job_id.as_deref().is_some_and(|pid| runs_cell(pid, &c.run_dir(&root)));
                if !alive {
                    state::job_ended(c, &root, None)?;
                }
            }
        }
        Ok(())
    }

    fn needs_waiting_to_submit(&self, _sweep: &Sweep) -> bool {
        true
    }

    fn interrupt(&mut self, sweep: &mut Sweep) -> Result<()> {
        eprintln!("stopping {} running cells (each checkpoints and exits 75)…", self.children.len());
        for child in self.children.values() {
            // SAFETY: kill(2) on our own child's pid.
            unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
        }
        let root = self.root.clone();
        for (name, mut child) in self.children.drain() {
            let code = exit_code(child.wait()?);
            if let Some(c) = sweep.cells.iter_mut().find(|c| c.name == name) {
                state::job_ended(c, &root, Some(code))?;
                if code == EXIT_INTERRUPTED && c.status == CellStatus::Failed {
                    c.status = CellStatus::Pending;
                }
            }
        }
        Ok(())
    }

    fn interrupted_note(&self, root: &Path) -> String {
        format!(
            "stopped; the same command continues the sweep in {} (each cell resumes from its checkpoint)",
            root.display()
        )
    }
}
