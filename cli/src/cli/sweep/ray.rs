//! `--backend ray`: each cell a job on an existing Ray cluster through its Jobs REST API (the
//! dashboard's `POST /api/jobs/`, `GET /api/jobs/{id}`, `GET /api/jobs/{id}/logs`), with the
//! CPUs and GPUs it reserves. The submission id is derived from the sweep directory, the cell
//! and the attempt, so a sweep that died between submitting and writing sweep.json submits
//! the same id again and Ray answers that it has it: nothing runs twice. A Shared-PW-Net cell
//! is submitted once its SAC cell is done. The cluster needs the `protosac` binary at the same
//! path on every node and the sweep directory on a filesystem they all share (docs/sweeps.md).

use anyhow::{Context, Result};
use inspector_core::explain::sweep::{Cell, CellStatus, Sweep};
use std::path::{Path, PathBuf};
use std::time::Duration;

use super::state;

/// How long one request to the dashboard may take.
const HTTP_TIMEOUT: Duration = Duration::from_secs(30);
/// The run-directory file a job's logs (Ray merges stdout and stderr) are copied into.
const LOG_FILE: &str = "ray.log";

pub struct Ray {
    root: PathBuf,
    address: String,
    num_cpus: f64,
    num_gpus: f64,
    agent: ureq::Agent,
    /// Whether the dashboard's last failure was already reported (once until it answers).
    warned: bool,
}

impl Ray {
    pub fn new(a: &super::BackendArgs, root: &Path) -> Result<Ray> {
        let address = a
            .ray_address
            .clone()
            .context("--backend ray needs --ray-address http://HEAD:8265 (the cluster's dashboard)")?;
        anyhow::ensure!(
            address.starts_with("http://") || address.starts_with("https://"),
            "--ray-address `{address}`: expected the dashboard's URL, e.g. http://HEAD:8265"
        );
        anyhow::ensure!(
            a.ray_num_cpus >= 0.0 && a.ray_num_gpus >= 0.0,
            "--ray-num-cpus/--ray-num-gpus: not negative"
        );
        let agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(HTTP_TIMEOUT))
            .build()
            .into();
        Ok(Ray {
            root: root.to_path_buf(),
            address: address.trim_end_matches('/').to_string(),
            num_cpus: a.ray_num_cpus,
            num_gpus: a.ray_num_gpus,
            agent,
            warned: false,
        })
    }

    fn request(&self, method: &str, path: &str, body: Option<&serde_json::Value>) -> Result<(u16, String)> {
        let url = format!("{}{path}", self.address);
        let response = match body {
            Some(b) => self.agent.post(&url).header("content-type", "application/json").send(b.to_string()),
            None if method == "GET" => self.agent.get(&url).call(),
            None => anyhow::bail!("unsupported request {method} {path}"),
        };
        let mut r = response.with_context(|| format!("{method} {url} (is the Ray dashboard there?)"))?;
        let status = r.status().as_u16();
        Ok((status, r.body_mut().read_to_string().unwrap_or_default()))
    }

    /// The cell's submission id for its next attempt: stable for the same sweep directory,
    /// cell and attempt.
    fn submission_id(&self, c: &Cell) -> String {
        // FNV-1a of the directory: short, stable, and no new dependency.
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in self.root.display().to_string().bytes() {
            h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
        format!("protosac-{:08x}-{}-{}", h as u32, c.name, c.attempts + 1)
    }

    fn submit_cell(&self, c: &mut Cell) -> Result<()> {
        let id = self.submission_id(c);
        let body = serde_json::json!({
            "entrypoint": state::shell_line(&c.command),
            "submission_id": id,
            "entrypoint_num_cpus": self.num_cpus,
            "entrypoint_num_gpus": self.num_gpus,
            "metadata": {"protosac_sweep": self.root.display().to_string(), "cell": c.name},
        });
        let (status, text) = self.request("POST", "/api/jobs/", Some(&body))?;
        // An id Ray already has: this very submission went through before sweep.json said so.
        let known = text.contains(&format!("submission_id {id} already exists"));
        anyhow::ensure!(
            (200..300).contains(&status) || known,
            "Ray refused cell {} (HTTP {status}): {}",
            c.name,
            text.trim()
        );
        c.job_id = Some(id);
        c.status = CellStatus::Queued;
        c.attempts += 1;
        c.exit_code = None;
        c.started = None;
        c.finished = None;
        Ok(())
    }

    fn warn(&mut self, what: String) {
        if !self.warned {
            eprintln!("warning: {what} (the cells keep their status; asking again)");
            self.warned = true;
        }
    }

    /// Copies a job's logs into its run directory.
    fn save_logs(&self, c: &Cell, id: &str) -> Result<()> {
        let (status, text) = self.request("GET", &format!("/api/jobs/{id}/logs"), None)?;
        if status != 200 {
            return Ok(());
        }
        let logs: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
        if let Some(l) = logs.get("logs").and_then(|l| l.as_str()) {
            let dir = c.run_dir(&self.root);
            std::fs::create_dir_all(&dir)?;
            state::write_atomic(&dir.join(LOG_FILE), l)?;
        }
        Ok(())
    }
}

impl super::Backend for Ray {
    fn threads_per_cell(&self) -> u32 {
        (self.num_cpus.floor() as u32).max(1)
    }

    fn options(&self) -> serde_json::Value {
        serde_json::json!({"kind": "ray", "address": self.address, "num_cpus": self.num_cpus, "num_gpus": self.num_gpus})
    }

    fn submit(&mut self, sweep: &mut Sweep) -> Result<()> {
        for k in 0..sweep.cells.len() {
            let c = &sweep.cells[k];
            if c.status == CellStatus::Pending && state::dependency_done(sweep, c) {
                self.submit_cell(&mut sweep.cells[k])?;
            }
        }
        Ok(())
    }

    fn poll(&mut self, sweep: &mut Sweep) -> Result<()> {
        for c in &mut sweep.cells {
            if !matches!(c.status, CellStatus::Queued | CellStatus::Running) {
                continue;
            }
            let Some(id) = c.job_id.clone() else { continue };
            // A dashboard that does not answer now (restarting, overloaded, a network blip)
            // leaves the cell as it was: the jobs go on, and the next look asks again.
            let job: serde_json::Value = match self.request("GET", &format!("/api/jobs/{id}"), None) {
                Ok((200, text)) => match serde_json::from_str(&text) {
                    Ok(job) => job,
                    Err(e) => {
                        self.warn(format!("GET /api/jobs/{id}: not the Jobs API's answer ({e})"));
                        continue;
                    }
                },
                Ok((404, _)) => {
                    // The cluster does not know the job (restarted head): it ran nowhere.
                    state::job_ended(c, &self.root, None)?;
                    continue;
                }
                Ok((status, text)) => {
                    self.warn(format!("GET /api/jobs/{id}: HTTP {status}: {}", text.trim()));
                    continue;
                }
                Err(e) => {
                    self.warn(format!("{e:#}"));
                    continue;
                }
            };
            self.warned = false;
            let exit = job.get("driver_exit_code").and_then(|x| x.as_i64()).map(|x| x as i32);
            match job.get("status").and_then(|s| s.as_str()).unwrap_or("") {
                "PENDING" => c.status = CellStatus::Queued,
                "RUNNING" => {
                    if c.status != CellStatus::Running {
                        c.started = Some(state::now());
                    }
                    c.status = CellStatus::Running;
                }
                "SUCCEEDED" => {
                    self.save_logs(c, &id)?;
                    state::job_ended(c, &self.root, Some(exit.unwrap_or(0)))?;
                }
                _ => {
                    // FAILED or STOPPED.
                    self.save_logs(c, &id)?;
                    state::job_ended(c, &self.root, exit)?;
                }
            }
        }
        Ok(())
    }

    fn needs_waiting_to_submit(&self, sweep: &Sweep) -> bool {
        sweep.cells.iter().any(|c| c.status == CellStatus::Pending)
    }

    fn interrupt(&mut self, _sweep: &mut Sweep) -> Result<()> {
        Ok(())
    }

    fn interrupted_note(&self, root: &Path) -> String {
        format!(
            "stopped waiting; the jobs go on in Ray (`protosac sweep status {}`); cells not submitted \
             yet (Shared-PW-Net waiting for SAC) are submitted by the same command again",
            root.display()
        )
    }
}
