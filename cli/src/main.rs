//! `protosac`: train, evaluate, roll out, explain, serve and benchmark ProtoSAC Inspector agents.
//!
//! Thin edge over inspector-core: parse flags, call the library, print. Errors become one
//! line on stderr and a non-zero exit status.

mod cli;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};

#[derive(Parser)]
#[command(name = "protosac", version, about = "Self-interpretable RL: train and inspect ProtoSAC agents")]
struct Cli {
    /// Torch intra-op threads (default: libtorch's choice).
    #[arg(long, global = true)]
    threads: Option<i32>,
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
    /// Benchmarks: training throughput and learning results.
    Bench(cli::bench::BenchArgs),
    /// Print a checkpoint's config and tensor shapes as JSON.
    Inspect(cli::inspect::InspectArgs),
    /// Explain one state: prototype weights, Gaussians, action and counterfactual (JSON).
    Explain(cli::explain::ExplainArgs),
    /// Serve the explanation API and dashboard for a directory of checkpoints.
    Serve(cli::serve::ServeArgs),
    /// Batch fidelity report (HTML, JSON, Markdown) over checkpoints.
    Report(cli::report::ReportArgs),
    /// Train ProtoSAC and SAC for several seeds, then report beside the paper's numbers.
    Reproduce(cli::reproduce::ReproduceArgs),
}

/// The command line as parsed: the derived tree, with negative numbers accepted everywhere.
fn command() -> clap::Command {
    cli::args::accept_negative_values(Cli::command())
}

fn main() {
    inspector_core::runtime::tune_allocator();
    let cli = match command().try_get_matches().and_then(|m| Cli::from_arg_matches(&m)) {
        Ok(cli) => cli,
        // A bad value is one line, as every other bad input (the option and why are in it).
        Err(e) if e.kind() == clap::error::ErrorKind::ValueValidation => {
            let text = e.render().to_string();
            eprintln!("{}", text.lines().next().unwrap_or("error: invalid value"));
            std::process::exit(2);
        }
        Err(e) => e.exit(),
    };
    if let Some(n) = cli.threads {
        if n < 1 {
            eprintln!("error: --threads must be at least 1");
            std::process::exit(2);
        }
        tch::set_num_threads(n);
    }
    let result = match cli.command {
        Command::Train(a) => cli::train::run(a),
        Command::Eval(a) => cli::eval::run(a),
        Command::Distill(a) => cli::distill::run(a),
        Command::Rollout(a) => cli::rollout::run(a),
        Command::Bench(a) => cli::bench::run(a),
        Command::Inspect(a) => cli::inspect::run(a),
        Command::Explain(a) => cli::explain::run(a),
        Command::Serve(a) => cli::serve::run(a),
        Command::Report(a) => cli::report::run(a),
        Command::Reproduce(a) => cli::reproduce::run(a),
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

    /// `argv` parsed with errors ignored: the leaf subcommand's raw values of `id`.
    fn raw_values(argv: &[String], path: &[String], id: &str) -> Vec<String> {
        let mut m = command().ignore_errors(true).try_get_matches_from(argv).expect("parses");
        for name in path {
            m = m.subcommand_matches(name).expect("subcommand").clone();
        }
        m.get_raw(id).map(|v| v.map(|s| s.to_string_lossy().into_owned()).collect()).unwrap_or_default()
    }

    #[test]
    fn every_number_and_vector_option_takes_negative_values() {
        let options = cli::args::numeric_options(&command(), &[]);
        // The options the issue names are found, so the loop below cannot pass vacuously.
        for (path, long) in [("rollout", "state"), ("explain", "state"), ("bench learn", "threshold")] {
            assert!(
                options.iter().any(|o| o.path.join(" ") == path && o.long == long),
                "{path} --{long} not among {options:?}"
            );
        }
        assert!(options.len() >= 20, "{options:?}");
        for o in &options {
            let value = if o.list { "-1,2" } else { "-1" };
            let mut argv = vec!["protosac".to_string()];
            argv.extend(o.path.iter().cloned());
            argv.extend([format!("--{}", o.long), value.to_string()]);
            match command().try_get_matches_from(&argv) {
                Ok(_) => {}
                // A required option left out, or an unsigned type refusing the value: both
                // mean the value reached the option.
                Err(e) => assert!(
                    matches!(
                        e.kind(),
                        ErrorKind::MissingRequiredArgument
                            | ErrorKind::MissingSubcommand
                            | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
                            | ErrorKind::ValueValidation
                    ) && (o.signed == (e.kind() != ErrorKind::ValueValidation)),
                    "{argv:?}: {e}"
                ),
            }
            if o.signed {
                // A delimited list arrives split at the commas, a vector whole.
                assert_eq!(raw_values(&argv, &o.path, &o.id).join(","), value, "{argv:?}");
            }
        }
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
}
