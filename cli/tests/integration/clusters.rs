//! Real clusters for the sweep tests, started once per test binary: a single-node Slurm
//! (munged, slurmctld, slurmd with a slurm.conf, key, state and ports of its own under a temp
//! directory; no accounting) and a Ray head (`ray start --head --block` from the venv). Each
//! is stopped at the binary's exit by the pids it was started with, never by a name.
//! Missing software fails the test with the command that installs it.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, OnceLock};
use std::time::Duration;

const SETUP: &str = "run `scripts/setup-cluster.sh` (or `make setup-test`)";
/// How long a daemon gets to come up.
const START_DEADLINE: Duration = Duration::from_secs(90);

/// What this binary started, stopped in reverse order at exit.
static STARTED: Mutex<Vec<Started>> = Mutex::new(Vec::new());

struct Started {
    child: Child,
    /// Also signal its process group (a Ray head's processes share it).
    group: bool,
}

/// The temp directories the clusters live in, removed at exit.
static DIRS: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

extern "C" fn stop_all() {
    let Ok(mut started) = STARTED.lock() else { return };
    while let Some(mut s) = started.pop() {
        let pid = s.child.id() as libc::pid_t;
        // SAFETY: signals to processes this binary started (and, for a group leader, its group).
        unsafe { libc::kill(pid, libc::SIGTERM) };
        let mut stopped = false;
        for _ in 0..200 {
            if s.child.try_wait().ok().flatten().is_some() {
                stopped = true;
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        if !stopped {
            let _ = s.child.kill();
            let _ = s.child.wait();
        }
        if s.group {
            // SAFETY: as above; whatever of the group outlived its leader.
            unsafe { libc::kill(-pid, libc::SIGKILL) };
        }
    }
    if let Ok(dirs) = DIRS.lock() {
        for d in dirs.iter() {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}

fn remember(child: Child, group: bool) {
    static AT_EXIT: OnceLock<()> = OnceLock::new();
    AT_EXIT.get_or_init(|| {
        // SAFETY: registers a plain extern "C" function, run once at exit.
        unsafe { libc::atexit(stop_all) };
    });
    STARTED.lock().unwrap().push(Started { child, group });
}

fn temp_dir(prefix: &str) -> PathBuf {
    let dir = tempfile::Builder::new().prefix(prefix).tempdir().unwrap().keep();
    DIRS.lock().unwrap().push(dir.clone());
    dir
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn find(program: &str) -> PathBuf {
    for dir in ["/usr/sbin", "/usr/bin", "/usr/local/sbin", "/usr/local/bin"] {
        let p = Path::new(dir).join(program);
        if p.is_file() {
            return p;
        }
    }
    panic!("{program} is not installed: {SETUP}");
}

fn wait_for(what: &str, mut ready: impl FnMut() -> bool, logs: &[&Path]) {
    let start = std::time::Instant::now();
    while !ready() {
        if start.elapsed() > START_DEADLINE {
            let tails: Vec<String> = logs
                .iter()
                .map(|l| format!("{}:\n{}", l.display(), std::fs::read_to_string(l).unwrap_or_default()))
                .collect();
            panic!("{what} did not come up in {START_DEADLINE:?}\n{}", tails.join("\n"));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// A single-node Slurm cluster on this host.
pub struct Slurm {
    /// `SLURM_CONF` for every client command (sbatch, squeue, scontrol, the sweep).
    pub conf: PathBuf,
}

impl Slurm {
    /// A Slurm client command (sbatch, squeue, scontrol, sacct) talking to this cluster.
    pub fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        c
    }
}

/// The binary's Slurm cluster, started on first use.
pub fn slurm() -> &'static Slurm {
    static SLURM: OnceLock<Slurm> = OnceLock::new();
    SLURM.get_or_init(start_slurm)
}

fn start_slurm() -> Slurm {
    let (munged, slurmctld, slurmd) = (find("munged"), find("slurmctld"), find("slurmd"));
    for client in ["sbatch", "squeue", "scontrol", "sinfo"] {
        find(client);
    }
    let dir = temp_dir("protosac-slurm-");
    let munge = dir.join("munge");
    for d in ["munge", "state", "spool", "log"] {
        std::fs::create_dir_all(dir.join(d)).unwrap();
    }
    use std::os::unix::fs::PermissionsExt;
    // munged refuses a key others can read and wants the socket's directory searchable.
    std::fs::set_permissions(&munge, std::fs::Permissions::from_mode(0o711)).unwrap();
    let mut key = vec![0u8; 1024];
    std::io::Read::read_exact(&mut std::fs::File::open("/dev/urandom").unwrap(), &mut key).unwrap();
    let key_file = munge.join("munge.key");
    std::fs::write(&key_file, &key).unwrap();
    std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o400)).unwrap();
    let socket = munge.join("munge.sock");
    let munged_log = munge.join("munged.log");
    let child = Command::new(munged)
        .arg("--foreground")
        .arg("--force")
        .arg(format!("--socket={}", socket.display()))
        .arg(format!("--key-file={}", key_file.display()))
        .arg(format!("--pid-file={}", munge.join("munged.pid").display()))
        .arg(format!("--log-file={}", munged_log.display()))
        .arg(format!("--seed-file={}", munge.join("munged.seed").display()))
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("log/munged.out")).unwrap())
        .spawn()
        .expect("start munged");
    remember(child, false);
    wait_for("munged", || socket.exists(), &[&dir.join("log/munged.out")]);

    let host = String::from_utf8(Command::new("hostname").arg("-s").output().unwrap().stdout).unwrap();
    let host = host.trim();
    let cpus = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let d = dir.display();
    let conf = dir.join("slurm.conf");
    std::fs::write(
        &conf,
        format!(
            "ClusterName=protosac-test\n\
             SlurmctldHost={host}(127.0.0.1)\n\
             SlurmctldPort={ctld}\nSlurmdPort={slurmd_port}\n\
             AuthType=auth/munge\nCredType=cred/munge\nAuthInfo=socket={sock}\n\
             SlurmUser=root\nSlurmdUser=root\n\
             StateSaveLocation={d}/state\nSlurmdSpoolDir={d}/spool\n\
             SlurmctldPidFile={d}/slurmctld.pid\nSlurmdPidFile={d}/slurmd.pid\n\
             SlurmctldLogFile={d}/log/slurmctld.log\nSlurmdLogFile={d}/log/slurmd.log\n\
             ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\n\
             SchedulerType=sched/backfill\nSelectType=select/cons_tres\nSelectTypeParameters=CR_CPU\n\
             AccountingStorageType=accounting_storage/none\nJobAcctGatherType=jobacct_gather/none\n\
             ReturnToService=2\nMpiDefault=none\n\
             KillWait=30\nMinJobAge=300\n\
             NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} State=UNKNOWN\n\
             PartitionName=debug Nodes={host} Default=YES MaxTime=INFINITE State=UP\n",
            ctld = free_port(),
            slurmd_port = free_port(),
            sock = socket.display(),
        ),
    )
    .unwrap();
    for (program, log) in [(slurmctld, "log/slurmctld.out"), (slurmd, "log/slurmd.out")] {
        let child = Command::new(&program)
            .arg("-D")
            .arg("-f")
            .arg(&conf)
            .env("SLURM_CONF", &conf)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(dir.join(log)).unwrap())
            .spawn()
            .unwrap_or_else(|e| panic!("start {}: {e}", program.display()));
        remember(child, false);
    }
    let cluster = Slurm { conf };
    let logs = [dir.join("log/slurmctld.log"), dir.join("log/slurmd.log"), dir.join("log/slurmctld.out")];
    wait_for(
        "the Slurm node",
        || {
            let out = cluster.command("sinfo").args(["-h", "-o", "%T"]).output().unwrap();
            String::from_utf8_lossy(&out.stdout).trim() == "idle"
        },
        &logs.iter().map(PathBuf::as_path).collect::<Vec<_>>(),
    );
    cluster
}

/// A Ray head on this host.
pub struct RayHead {
    /// The dashboard, e.g. `http://127.0.0.1:PORT`.
    pub address: String,
}

/// The binary's Ray head, started on first use.
pub fn ray() -> &'static RayHead {
    static RAY: OnceLock<RayHead> = OnceLock::new();
    RAY.get_or_init(start_ray)
}

fn start_ray() -> RayHead {
    let ray = super::common::venv().join("bin/ray");
    assert!(ray.is_file(), "{} is missing: {SETUP}", ray.display());
    let dir = temp_dir("protosac-ray-");
    let port = free_port();
    let log = dir.join("ray-start.log");
    use std::os::unix::process::CommandExt;
    // Ports apart from Ray's worker range (10002-19999) and its fixed defaults, so that it
    // neither collides with itself nor with another Ray on the machine.
    let child = Command::new(&ray)
        .args(["start", "--head", "--block", "--disable-usage-stats", "--dashboard-host", "127.0.0.1"])
        .args(["--dashboard-port", &port.to_string(), "--port", &free_port().to_string()])
        .args(["--ray-client-server-port", &free_port().to_string()])
        .args(["--dashboard-agent-listen-port", &free_port().to_string()])
        .args(["--num-cpus", &std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1).to_string()])
        .arg("--temp-dir")
        .arg(dir.join("tmp"))
        .env("RAY_USAGE_STATS_ENABLED", "0")
        .stdout(std::fs::File::create(&log).unwrap())
        .stderr(std::fs::File::create(dir.join("ray-start.err")).unwrap())
        // Its own process group: `ray start --block` stops its processes on SIGTERM, and the
        // group is what is left to signal if it does not.
        .process_group(0)
        .spawn()
        .expect("start ray");
    remember(child, true);
    let address = format!("http://127.0.0.1:{port}");
    let url = format!("{address}/api/version");
    wait_for(
        "the Ray dashboard",
        || super::common::http().get(&url).call().is_ok_and(|r| r.status() == 200),
        &[&log, &dir.join("ray-start.err")],
    );
    RayHead { address }
}
