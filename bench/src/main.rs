//! `protosac-bench`: the benchmarks behind the README's and the issues' figures, apart from the
//! user's `protosac` command: training throughput, learning results over seeds, recordings on
//! vs off, the explanation server (and its soak under mixed load), and the Gymnasium bridge.
//! `make bench` runs them.
//!
//! Options follow `protosac`'s conventions (negative values, `--threads`, `--steps paper`,
//! `--hp`) through the same code, `protosac_cli::cli::args` and `train::hyperparams`.

mod anchor;
mod bridge;
mod serve;
mod soak;
mod throughput;
mod training;

use clap::{Parser, Subcommand};
use protosac_cli::cli::args;

#[derive(Parser)]
#[command(
    name = "protosac-bench",
    version,
    about = "ProtoSAC Inspector's benchmarks: training throughput, learning results, recordings, the server, the Gymnasium bridge"
)]
struct Cli {
    #[command(flatten)]
    threads: args::Threads,
    #[command(subcommand)]
    which: Which,
}

#[derive(Subcommand)]
enum Which {
    /// Explanation server: /explain throughput vs a bare route (wrk), fidelity and pruning
    /// times, RSS with ten models.
    Serve(serve::ServeBenchArgs),
    /// Explanation server soak: minutes of mixed load (explain, batch explain, fidelity,
    /// pruning jobs, state.png) with checkpoint reloads; RSS flat, no 5xx, no panic.
    Soak(soak::SoakArgs),
    /// Gymnasium bridge: Pendulum-v1 native vs bridged steps/s, cost per step vs one update,
    /// steps/s of the bridged paper envs.
    Bridge(bridge::BridgeBenchArgs),
    /// Training throughput (1 gradient step per env step) and where its time goes, then whole
    /// `protosac train` processes against Stable-Baselines3 SAC, interleaved.
    Throughput(throughput::ThroughputArgs),
    /// Learning results over seeds: train, then a deterministic evaluation per seed.
    Learn(training::LearnArgs),
    /// Training throughput with recording on (MCAP + Rerun) vs off, runs interleaved.
    Recording(training::RecordingArgs),
}

fn main() {
    inspector_core::runtime::tune_allocator();
    let cli: Cli = args::parse();
    cli.threads.apply();
    let result = match cli.which {
        Which::Serve(a) => serve::run(a),
        Which::Soak(a) => soak::run(a),
        Which::Bridge(a) => bridge::run(a),
        Which::Throughput(a) => throughput::throughput(a, cli.threads.threads),
        Which::Learn(a) => training::learn(a),
        Which::Recording(a) => training::recording(a),
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    fn command() -> clap::Command {
        args::accept_negative_values(Cli::command())
    }

    #[test]
    fn every_number_and_vector_option_takes_negative_values() {
        let options = args::numeric_options(&command(), &[]);
        // `make bench` passes `learn --threshold -200`; serve's state is a vector.
        for (path, long) in [("learn", "threshold"), ("serve", "state"), ("throughput", "steps")] {
            assert!(
                options.iter().any(|o| o.path.join(" ") == path && o.long == long),
                "{path} --{long} not among {options:?}"
            );
        }
        let problems = args::negative_value_problems(command);
        assert!(problems.is_empty(), "{problems:#?}");
    }

    #[test]
    fn throughput_options_apply_hp_after_the_fixed_settings() {
        let dir = std::env::temp_dir();
        let o = training::throughput_options("Pendulum-v1", "sac", 10, tch::Device::Cpu, dir.clone(), &[])
            .expect("options");
        assert_eq!(o.hyperparams.net_arch, vec![256, 256]);
        assert_eq!((o.hyperparams.batch_size, o.hyperparams.train_freq), (256, 1));
        assert_eq!(o.steps, o.hyperparams.learning_starts + 10);
        let extra = ["learning_starts=50".to_string(), "policy_kwargs=dict(net_arch=[64, 64])".into()];
        let o = training::throughput_options("Pendulum-v1", "sac", 10, tch::Device::Cpu, dir, &extra)
            .expect("options");
        assert_eq!((o.steps, o.hyperparams.net_arch.clone()), (60, vec![64, 64]));
    }
}
