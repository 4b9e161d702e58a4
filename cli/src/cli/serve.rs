//! `protosac serve`: hands over to the `protosac-serve` binary installed beside this one (as
//! `git` and `cargo` run their subcommands). The server is a separate binary because a process
//! that links libtorch starts hundreds of MB larger (docs/server.md, "Why a second binary"); the
//! server needs none of it.

use anyhow::{Context, Result};
use std::ffi::OsString;

#[derive(clap::Args)]
#[command(disable_help_flag = true)]
pub struct ServeArgs {
    /// Arguments for protosac-serve: --models DIR [--addr A] [--token-file F | --token T]
    /// [--poll-ms N] [--allow-host NAME] [--allow-remote] [--max-connections N]
    /// [--header-timeout-secs S] [--shutdown-grace-secs S] [--max-checkpoint-mib N]
    /// [--heavy-workers N] [--heavy-queue N] [--max-batch-states N] [--answer-budget-mib N]
    /// (`protosac-serve --help`)
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, num_args = 0..)]
    args: Vec<OsString>,
}

pub fn run(a: ServeArgs) -> Result<()> {
    let me = std::env::current_exe().context("locating the protosac binary")?;
    let server = me.with_file_name("protosac-serve");
    anyhow::ensure!(
        server.exists(),
        "{} not found: build it with `cargo build --release` (it is part of this workspace)",
        server.display()
    );
    let mut cmd = std::process::Command::new(&server);
    cmd.args(&a.args);
    #[cfg(unix)]
    {
        use std::os::unix::process::CommandExt;
        let e = cmd.exec(); // only returns on failure
        Err(anyhow::anyhow!("running {}: {e}", server.display()))
    }
    #[cfg(not(unix))]
    {
        let status = cmd.status().with_context(|| format!("running {}", server.display()))?;
        std::process::exit(status.code().unwrap_or(1));
    }
}
