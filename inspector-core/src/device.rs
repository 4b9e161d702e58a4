//! Device selection (`--device cpu|cuda|cuda:N`).

use crate::error::{CoreError, Result};
use tch::Device;

/// Parses a device name; `cuda` fails with a clear message when no GPU is usable.
pub fn parse_device(name: &str) -> Result<Device> {
    let device = match name {
        "cpu" => Device::Cpu,
        "cuda" => Device::Cuda(0),
        other => match other.strip_prefix("cuda:").map(str::parse::<usize>) {
            Some(Ok(i)) => Device::Cuda(i),
            _ => {
                return Err(CoreError::Invalid(format!(
                    "unknown device `{other}` (expected cpu, cuda or cuda:N)"
                )))
            }
        },
    };
    if let Device::Cuda(i) = device {
        let n = tch::Cuda::device_count();
        if !tch::Cuda::is_available() || i as i64 >= n {
            return Err(CoreError::Invalid(format!(
                "device {name} requested but libtorch sees {n} CUDA device(s)"
            )));
        }
    }
    Ok(device)
}

/// The name [`parse_device`] accepts for a device.
pub fn device_name(device: Device) -> String {
    match device {
        Device::Cuda(0) => "cuda".into(),
        Device::Cuda(i) => format!("cuda:{i}"),
        _ => "cpu".into(),
    }
}
