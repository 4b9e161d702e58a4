//! `protosac`: train, evaluate, roll out, explain, serve and benchmark ProtoSAC Inspector agents.
//!
//! Thin edge over inspector-core: parse flags, call the library, print. Errors become one
//! line on stderr and a non-zero exit status.

mod cli;

use clap::{Parser, Subcommand};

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

fn main() {
    inspector_core::runtime::tune_allocator();
    let cli = Cli::parse();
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
