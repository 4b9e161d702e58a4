//! `protosac`: train, evaluate, roll out, explain and serve ProtoSAC Inspector agents (the
//! benchmarks are the separate `protosac-bench` binary, crate `bench/`).
//!
//! Thin edge over inspector-core: parse flags, call the library, print. Errors become one
//! line on stderr and a non-zero exit status.

use clap::{Parser, Subcommand};
use protosac_cli::cli;

#[derive(Parser)]
#[command(name = "protosac", version, about = "Self-interpretable RL: train and inspect ProtoSAC agents")]
struct Cli {
    #[command(flatten)]
    threads: cli::args::Threads,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train an agent into a run directory.
    Train(cli::train::TrainArgs),
    /// Evaluate a checkpoint's deterministic policy.
    Eval(cli::eval::EvalArgs),
    /// Distil a SAC checkpoint into a Shared-PW-Net prototype model (imitation baseline).
    Distill(cli::distill::DistillArgs),
    /// Step an environment with a fixed action sequence, printing one JSON line per step.
    Rollout(cli::rollout::RolloutArgs),
    /// Print a checkpoint's config and tensor shapes as JSON.
    Inspect(cli::inspect::InspectArgs),
    /// Explain one state: prototype weights, Gaussians, action and counterfactual (JSON).
    Explain(cli::explain::ExplainArgs),
    /// Write the deterministic policy as ONNX with its explanation outputs (and a Hugging Face repo).
    Export(cli::export::ExportArgs),
    /// Convert a Stable-Baselines3 SAC zip (MlpPolicy, with or without gSDE) into a checkpoint.
    Import(cli::import::ImportArgs),
    /// Serve the explanation API and dashboard for a directory of checkpoints.
    Serve(cli::serve::ServeArgs),
    /// Batch fidelity report (HTML, JSON, Markdown) over checkpoints.
    Report(cli::report::ReportArgs),
    /// Train ProtoSAC and SAC for several seeds, then report beside the paper's numbers.
    Reproduce(cli::reproduce::ReproduceArgs),
    /// Run a grid of envs × algos × variants × seeds here, on Slurm or on Ray (resumable).
    // Boxed: its options are many times the other variants' size (clippy::large_enum_variant).
    Sweep(Box<cli::sweep::SweepArgs>),
    /// Write deterministic episodes as an annotated GIF or MP4: frame, most active prototype, weights.
    Video(cli::video::VideoArgs),
}

/// The command line as parsed: the derived tree, with negative numbers accepted everywhere.
#[cfg(test)]
fn command() -> clap::Command {
    use clap::CommandFactory;
    cli::args::accept_negative_values(Cli::command())
}

fn main() {
    inspector_core::runtime::tune_allocator();
    let cli: Cli = cli::args::parse();
    cli.threads.apply();
    let result = match cli.command {
        Command::Train(a) => cli::train::run(a),
        Command::Eval(a) => cli::eval::run(a),
        Command::Distill(a) => cli::distill::run(a),
        Command::Rollout(a) => cli::rollout::run(a),
        Command::Inspect(a) => cli::inspect::run(a),
        Command::Explain(a) => cli::explain::run(a),
        Command::Export(a) => cli::export::run(a),
        Command::Import(a) => cli::import::run(a),
        Command::Serve(a) => cli::serve::run(a),
        Command::Report(a) => cli::report::run(a),
        Command::Reproduce(a) => cli::reproduce::run(a),
        Command::Sweep(a) => cli::sweep::run(*a),
        Command::Video(a) => cli::video::run(a),
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::error::ErrorKind;
    use clap::FromArgMatches;

    #[test]
    fn every_number_and_vector_option_takes_negative_values() {
        let options = cli::args::numeric_options(&command(), &[]);
        // The options the issue names are found, so the check below cannot pass vacuously.
        for (path, long) in [("rollout", "state"), ("explain", "state"), ("train", "seed")] {
            assert!(
                options.iter().any(|o| o.path.join(" ") == path && o.long == long),
                "{path} --{long} not among {options:?}"
            );
        }
        assert!(options.len() >= 20, "{options:?}");
        let problems = cli::args::negative_value_problems(command);
        assert!(problems.is_empty(), "{problems:#?}");
    }

    #[test]
    fn the_issue_s_rollout_command_parses() {
        let argv =
            ["protosac", "rollout", "--env", "Pendulum-v1", "--state", "-0.5,1.0", "--actions", "a.json"];
        let cli = Cli::from_arg_matches(&command().try_get_matches_from(argv).expect("parses")).unwrap();
        let Command::Rollout(a) = cli.command else { panic!("not rollout") };
        assert_eq!(a.state, Some(cli::args::Vector(vec![-0.5, 1.0])));
        // A bad element is named, not reported as an unknown flag.
        let e = command()
            .try_get_matches_from(["protosac", "explain", "--model", "m", "--state", "-0.5,x"])
            .expect_err("refused");
        assert_eq!(e.kind(), ErrorKind::ValueValidation);
        assert!(e.to_string().contains("`x` is not a number"), "{e}");
    }

    #[test]
    fn benchmarks_are_not_a_subcommand() {
        let names: Vec<String> = command().get_subcommands().map(|s| s.get_name().to_string()).collect();
        assert!(names.iter().any(|n| n == "train"), "{names:?}");
        assert!(!names.iter().any(|n| n == "bench"), "{names:?}");
    }
}
