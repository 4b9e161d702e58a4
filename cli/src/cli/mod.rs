//! One module per subcommand.

pub mod bench;
pub mod bench_serve;
pub mod distill;
pub mod eval;
pub mod explain;
pub mod inspect;
pub mod report;
pub mod reproduce;
pub mod rollout;
pub mod serve;
pub mod train;

/// Parses `v1,v2,...` into finite numbers.
pub fn parse_vector(text: &str, what: &str) -> anyhow::Result<Vec<f64>> {
    let values = text
        .split(',')
        .map(|s| {
            let s = s.trim();
            let v: f64 = s.parse().map_err(|_| anyhow::anyhow!("{what}: `{s}` is not a number"))?;
            anyhow::ensure!(v.is_finite(), "{what}: `{s}` is not finite");
            Ok(v)
        })
        .collect::<anyhow::Result<Vec<f64>>>()?;
    anyhow::ensure!(!values.is_empty(), "{what} is empty");
    Ok(values)
}
