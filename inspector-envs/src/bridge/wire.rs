//! The wire codec: request op codes, the length-prefixed frame, the reply's status byte, the
//! little-endian field reader and writers, and the worker's error kinds as [`EnvError`]s.
//! `scripts/gym_worker.py` is the other end; both must change together.

use super::options::venv_dir;
use super::{bridge_err, PIP_REQUIREMENT};
use crate::render::RgbImage;
use crate::EnvError;

pub(super) const OP_HELLO: u8 = 1;
pub(super) const OP_RESET: u8 = 2;
pub(super) const OP_STEP: u8 = 3;
pub(super) const OP_RENDER: u8 = 4;
pub(super) const OP_SET_STATE: u8 = 5;
pub(super) const OP_STATE_FROM_OBS: u8 = 6;
pub(super) const OP_RENDER_STATE: u8 = 7;
pub(super) const OP_ADD: u8 = 8;
pub(super) const OP_REMOVE: u8 = 9;
pub(super) const OP_SNAPSHOT: u8 = 11;
pub(super) const OP_RESTORE: u8 = 12;
pub(super) const OP_DEBUG: u8 = 250;

const ERR_EXCEPTION: u8 = 0;
const ERR_MISSING_PACKAGE: u8 = 1;
const ERR_UNKNOWN_ENV: u8 = 2;
const ERR_UNSUPPORTED: u8 = 4;

/// A request body as one frame: its length (u32 LE), then the body.
pub(super) fn frame(body: &[u8]) -> Vec<u8> {
    let mut frame = Vec::with_capacity(4 + body.len());
    frame.extend_from_slice(&(body.len() as u32).to_le_bytes());
    frame.extend_from_slice(body);
    frame
}

/// What a reply frame says: status 0 is a payload, 1 the worker's own error (it stays alive).
pub(super) enum Reply {
    Payload(Vec<u8>),
    WorkerError { kind: u8, text: String },
    Malformed,
}

impl Reply {
    pub(super) fn decode(frame: &[u8]) -> Self {
        match frame.first() {
            Some(0) => Reply::Payload(frame[1..].to_vec()),
            Some(1) if frame.len() >= 2 => {
                Reply::WorkerError { kind: frame[1], text: String::from_utf8_lossy(&frame[2..]).into_owned() }
            }
            _ => Reply::Malformed,
        }
    }
}

/// Reads a reply payload field by field (little-endian); a short payload is an error naming
/// the env, never a panic.
pub(super) struct ReplyReader<'a> {
    bytes: &'a [u8],
    env: &'a str,
}

impl<'a> ReplyReader<'a> {
    pub(super) fn new(bytes: &'a [u8], env: &'a str) -> Self {
        Self { bytes, env }
    }
    pub(super) fn take(&mut self, n: usize) -> Result<&'a [u8], EnvError> {
        if self.bytes.len() < n {
            return Err(bridge_err(self.env, "truncated reply from the worker"));
        }
        let (head, tail) = self.bytes.split_at(n);
        self.bytes = tail;
        Ok(head)
    }
    fn array<const N: usize>(&mut self) -> Result<[u8; N], EnvError> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(N)?);
        Ok(out)
    }
    pub(super) fn u8(&mut self) -> Result<u8, EnvError> {
        Ok(self.take(1)?[0])
    }
    pub(super) fn u32(&mut self) -> Result<u32, EnvError> {
        self.array().map(u32::from_le_bytes)
    }
    pub(super) fn i64(&mut self) -> Result<i64, EnvError> {
        self.array().map(i64::from_le_bytes)
    }
    pub(super) fn string(&mut self) -> Result<String, EnvError> {
        let n = self.u32()? as usize;
        Ok(String::from_utf8_lossy(self.take(n)?).into_owned())
    }
    pub(super) fn f32s(&mut self, n: usize) -> Result<Vec<f32>, EnvError> {
        let b = self.take(4 * n)?;
        Ok(b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
    }
    pub(super) fn f64s(&mut self, n: usize) -> Result<Vec<f64>, EnvError> {
        let b = self.take(8 * n)?;
        Ok(b.chunks_exact(8).map(|c| f64::from_le_bytes(std::array::from_fn(|i| c[i]))).collect())
    }
    pub(super) fn image(&mut self) -> Result<RgbImage, EnvError> {
        let h = self.u32()?;
        let w = self.u32()?;
        let data = self.take(h as usize * w as usize * 3)?.to_vec();
        Ok(RgbImage { width: w, height: h, data })
    }
}

pub(super) fn put_u32(b: &mut Vec<u8>, x: u32) {
    b.extend_from_slice(&x.to_le_bytes());
}
pub(super) fn put_f32s(b: &mut Vec<u8>, xs: &[f32]) {
    xs.iter().for_each(|x| b.extend_from_slice(&x.to_le_bytes()));
}
pub(super) fn put_f64s(b: &mut Vec<u8>, xs: &[f64]) {
    xs.iter().for_each(|x| b.extend_from_slice(&x.to_le_bytes()));
}

/// The worker's own error (`kind`, `text`) for request `what`, as the error users see.
pub(super) fn worker_error(env: &str, kind: u8, text: String, what: &str) -> EnvError {
    match kind {
        ERR_UNKNOWN_ENV => EnvError::UnknownEnv(env.to_string()),
        ERR_UNSUPPORTED => EnvError::Unsupported { env: env.to_string(), reason: text },
        ERR_MISSING_PACKAGE => bridge_err(
            env,
            format!(
                "a Python package is missing in {venv}: {first}\nInstall it with `make setup`, or: \
                 {venv}/bin/pip install '{PIP_REQUIREMENT}'\n{text}",
                venv = venv_dir().display(),
                first = text.lines().next().unwrap_or(""),
            ),
        ),
        ERR_EXCEPTION => {
            bridge_err(env, format!("Python raised while answering `{what}`:\n{}", text.trim_end()))
        }
        _ => bridge_err(env, format!("worker rejected `{what}`: {text}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reader_decodes_fields_and_rejects_short_replies() {
        let mut b = Vec::new();
        put_u32(&mut b, 2);
        b.extend_from_slice(b"hi");
        put_f32s(&mut b, &[1.5, -2.0]);
        put_f64s(&mut b, &[0.25]);
        b.extend_from_slice(&(-7i64).to_le_bytes());
        let mut r = ReplyReader::new(&b, "E-v0");
        assert_eq!(r.string().unwrap(), "hi");
        assert_eq!(r.f32s(2).unwrap(), vec![1.5, -2.0]);
        assert_eq!(r.f64s(1).unwrap(), vec![0.25]);
        assert_eq!(r.i64().unwrap(), -7);
        let e = r.u8().unwrap_err().to_string();
        assert!(e.contains("E-v0") && e.contains("truncated reply"), "{e}");
    }

    #[test]
    fn reply_status_byte() {
        assert!(matches!(Reply::decode(&[0, 9]), Reply::Payload(p) if p == [9]));
        assert!(
            matches!(Reply::decode(&[1, 2, b'x']), Reply::WorkerError { kind: 2, ref text } if text == "x")
        );
        assert!(matches!(Reply::decode(&[1]), Reply::Malformed));
        assert!(matches!(Reply::decode(&[]), Reply::Malformed));
        assert_eq!(frame(&[7, 8]), vec![2, 0, 0, 0, 7, 8]);
    }
}
