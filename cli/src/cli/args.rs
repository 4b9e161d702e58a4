//! Conventions every subcommand's options share, in `protosac` and in `protosac-bench`: a
//! number or a vector may be negative in the plain `--opt -1` / `--opt -0.5,1` form. clap reads
//! a leading `-` as a flag unless the option says otherwise, so [`accept_negative_values`] says
//! so for every numeric and [`Vector`] option of the command tree, and each binary's test walks
//! its tree with [`negative_value_problems`]. Also the pieces both binaries' `main` share:
//! [`parse`], [`Threads`] and [`Steps`].

use clap::builder::Command;
use clap::error::ErrorKind;
use std::any::TypeId;
use std::str::FromStr;

/// A comma-separated vector option, e.g. `--state -0.5,1.0`: finite numbers, at least one.
#[derive(Clone, Debug, PartialEq)]
pub struct Vector(pub Vec<f64>);

impl Vector {
    pub fn as_f32(&self) -> Vec<f32> {
        self.0.iter().map(|&v| v as f32).collect()
    }
}

impl FromStr for Vector {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        let values = text
            .split(',')
            .map(|s| {
                let s = s.trim();
                let v: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
                if v.is_finite() {
                    Ok(v)
                } else {
                    Err(format!("`{s}` is not finite"))
                }
            })
            .collect::<Result<Vec<f64>, String>>()?;
        Ok(Vector(values))
    }
}

impl std::fmt::Display for Vector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let parts: Vec<String> = self.0.iter().map(f64::to_string).collect();
        f.write_str(&parts.join(","))
    }
}

/// `--steps`: a number of env steps, or `paper` for the paper's Table 4 budget of the env.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Steps {
    N(usize),
    Paper,
}

impl FromStr for Steps {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        match text.trim() {
            "paper" => Ok(Steps::Paper),
            n => n
                .parse()
                .map(Steps::N)
                .map_err(|_| format!("`{n}`: expected a number of env steps or `paper`")),
        }
    }
}

impl Steps {
    /// The env steps for `env`: `None` (no `--steps`) gives `default`, the env's
    /// `n_timesteps`.
    pub fn resolve(steps: Option<Steps>, env: &str, default: usize) -> anyhow::Result<usize> {
        match steps {
            None => Ok(default),
            Some(Steps::N(n)) => Ok(n),
            Some(Steps::Paper) => {
                let base = env.strip_prefix("gym:").unwrap_or(env);
                inspector_core::explain::report::paper::timesteps(base).ok_or_else(|| {
                    anyhow::anyhow!("--steps paper: the paper's Table 4 has no timesteps for {env}")
                })
            }
        }
    }
}

/// Number types that can be negative.
fn signed_numbers() -> [TypeId; 4] {
    [TypeId::of::<f64>(), TypeId::of::<f32>(), TypeId::of::<i64>(), TypeId::of::<i32>()]
}

/// The value types that are numbers, negative or not: an unsigned option given `-1` should
/// say the value is invalid, not that `-1` is an unknown flag.
fn is_number(t: clap::builder::ValueParser) -> bool {
    let unsigned = [TypeId::of::<u64>(), TypeId::of::<u32>(), TypeId::of::<usize>()];
    signed_numbers().iter().chain(&unsigned).any(|n| t.type_id() == *n)
}

fn is_vector(t: clap::builder::ValueParser) -> bool {
    t.type_id() == TypeId::of::<Vector>()
}

/// Lets every number and vector option in `cmd` and its subcommands take a value starting
/// with `-`. A scalar accepts only what clap recognises as a negative number (so `--steps
/// --seed 1` still reports the missing value); a vector or a comma-delimited list accepts any
/// leading hyphen, and its own parser then names a bad element.
pub fn accept_negative_values(cmd: Command) -> Command {
    let cmd = cmd.mut_args(|arg| {
        let parser = arg.get_value_parser().clone();
        let delimited = arg.get_value_delimiter().is_some();
        if is_vector(parser.clone()) || (delimited && is_number(parser.clone())) {
            arg.allow_hyphen_values(true)
        } else if is_number(parser) {
            arg.allow_negative_numbers(true)
        } else {
            arg
        }
    });
    let names: Vec<String> = cmd.get_subcommands().map(|s| s.get_name().to_string()).collect();
    names.iter().fold(cmd, |cmd, name| cmd.mut_subcommand(name, accept_negative_values))
}

/// The process's arguments parsed into `P`, negative values accepted everywhere. A bad value
/// exits with one line (the option and why are in it, as for every other bad input) and status
/// 2; help, version and other errors exit as clap prints them.
pub fn parse<P: clap::Parser>() -> P {
    match accept_negative_values(P::command()).try_get_matches().and_then(|m| P::from_arg_matches(&m)) {
        Ok(p) => p,
        Err(e) if e.kind() == ErrorKind::ValueValidation => {
            let text = e.render().to_string();
            eprintln!("{}", text.lines().next().unwrap_or("error: invalid value"));
            std::process::exit(2);
        }
        Err(e) => e.exit(),
    }
}

/// `--threads`, global to every subcommand (flattened into each binary's top-level options).
#[derive(clap::Args)]
pub struct Threads {
    /// Torch intra-op threads (default: libtorch's choice).
    #[arg(long, global = true)]
    pub threads: Option<i32>,
}

impl Threads {
    /// Hands the count to torch; below 1 exits with status 2, as a bad flag value does.
    pub fn apply(&self) {
        if let Some(n) = self.threads {
            if n < 1 {
                eprintln!("error: --threads must be at least 1");
                std::process::exit(2);
            }
            tch::set_num_threads(n);
        }
    }
}

/// One option that [`accept_negative_values`] covers.
#[derive(Debug)]
pub struct NumericOption {
    /// Subcommands leading to it, e.g. `["learn"]` in `protosac-bench`.
    pub path: Vec<String>,
    pub id: String,
    pub long: String,
    /// A vector or a comma-delimited list.
    pub list: bool,
    /// Its type can hold a negative value.
    pub signed: bool,
}

/// Every option of `cmd`'s tree that [`accept_negative_values`] covers.
pub fn numeric_options(cmd: &Command, path: &[String]) -> Vec<NumericOption> {
    let signed = |p: &clap::builder::ValueParser| {
        is_vector(p.clone()) || signed_numbers().iter().any(|n| p.type_id() == *n)
    };
    let mut out = Vec::new();
    for arg in cmd.get_arguments() {
        let (Some(long), p) = (arg.get_long(), arg.get_value_parser().clone()) else { continue };
        if is_number(p.clone()) || is_vector(p.clone()) {
            out.push(NumericOption {
                path: path.to_vec(),
                id: arg.get_id().to_string(),
                long: long.to_string(),
                list: is_vector(p.clone()) || arg.get_value_delimiter().is_some(),
                signed: signed(&p),
            });
        }
    }
    for sub in cmd.get_subcommands() {
        let mut p = path.to_vec();
        p.push(sub.get_name().to_string());
        out.extend(numeric_options(sub, &p));
    }
    out
}

/// Gives each of `command()`'s number and vector options `-1` (a list `-1,2`) and returns what
/// went wrong: a signed option must take the value whole (a list split at its commas), an
/// unsigned one must refuse it as an invalid value, never as an unknown flag. Each binary's
/// test asserts this is empty for its own tree.
pub fn negative_value_problems(command: impl Fn() -> Command) -> Vec<String> {
    let cmd = command();
    let mut problems = Vec::new();
    for o in numeric_options(&cmd, &[]) {
        let value = if o.list { "-1,2" } else { "-1" };
        let mut argv = vec![cmd.get_name().to_string()];
        argv.extend(o.path.iter().cloned());
        argv.extend([format!("--{}", o.long), value.to_string()]);
        match command().try_get_matches_from(&argv) {
            Ok(_) => {}
            // A required option left out, or an unsigned type refusing the value: both mean
            // the value reached the option.
            Err(e) => {
                let reached = matches!(
                    e.kind(),
                    ErrorKind::MissingRequiredArgument
                        | ErrorKind::MissingSubcommand
                        | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
                        | ErrorKind::ValueValidation
                );
                if !reached || o.signed != (e.kind() != ErrorKind::ValueValidation) {
                    problems.push(format!("{argv:?}: {e}"));
                }
            }
        }
        if o.signed {
            // A delimited list arrives split at the commas, a vector whole.
            let got = raw_values(&command(), &argv, &o.path, &o.id).join(",");
            if got != value {
                problems.push(format!("{argv:?}: --{} received `{got}`", o.long));
            }
        }
    }
    problems
}

/// `argv` parsed with errors ignored: the leaf subcommand's raw values of `id`.
fn raw_values(cmd: &Command, argv: &[String], path: &[String], id: &str) -> Vec<String> {
    let Ok(mut m) = cmd.clone().ignore_errors(true).try_get_matches_from(argv) else { return Vec::new() };
    for name in path {
        let Some(sub) = m.subcommand_matches(name) else { return Vec::new() };
        m = sub.clone();
    }
    m.get_raw(id).map(|v| v.map(|s| s.to_string_lossy().into_owned()).collect()).unwrap_or_default()
}
