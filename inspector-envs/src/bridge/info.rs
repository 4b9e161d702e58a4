//! What the worker reports about its env in answer to `hello`: id, spaces, time limit and the
//! physical state `set_state` takes.

use super::wire::ReplyReader;
use crate::{BoxSpace, EnvError};

/// What the worker reports about its env.
#[derive(Clone, Debug)]
pub struct EnvInfo {
    /// Gymnasium's spec id.
    pub id: String,
    /// The observation's shape (`[96, 96, 3]` for CarRacing); observations travel flattened.
    pub obs_shape: Vec<usize>,
    pub observation_space: BoxSpace,
    pub action_space: BoxSpace,
    /// The registry's `max_episode_steps` (Gymnasium's TimeLimit truncates there).
    pub max_episode_steps: Option<usize>,
    /// Names of the physical state [`super::GymBridge::set_state`] takes.
    pub state_names: &'static [&'static str],
    pub set_state_supported: bool,
    /// How exactly `set_state` restores a state (see docs/gym-bridge.md).
    pub set_state_note: String,
    /// Gymnasium and Python versions of the worker.
    pub versions: String,
}

impl EnvInfo {
    /// True when observations are RGB images (H × W × 3), which render as themselves.
    pub fn is_image(&self) -> bool {
        self.obs_shape.len() == 3 && self.obs_shape[2] == 3
    }

    /// Decodes the payload of the worker's answer to `hello` for env `env`.
    pub(super) fn from_hello(reply: &[u8], env: &str) -> Result<Self, EnvError> {
        let mut r = ReplyReader::new(reply, env);
        let _version = r.u32()?;
        let spec_id = r.string()?;
        let ndim = r.u32()? as usize;
        let obs_shape = (0..ndim).map(|_| r.u32().map(|d| d as usize)).collect::<Result<Vec<_>, _>>()?;
        let od: usize = obs_shape.iter().product();
        let (olo, ohi) = (r.f32s(od)?, r.f32s(od)?);
        let ad = r.u32()? as usize;
        let (alo, ahi) = (r.f32s(ad)?, r.f32s(ad)?);
        let mes = r.i64()?;
        let n_names = r.u32()? as usize;
        let names = (0..n_names).map(|_| r.string()).collect::<Result<Vec<_>, _>>()?;
        let set_state_supported = r.u8()? != 0;
        let set_state_note = r.string()?;
        let versions = r.string()?;
        // Leaked once per worker start: the Env trait hands out `&'static` state names.
        let names: Vec<&'static str> = names.into_iter().map(|s| &*Box::leak(s.into_boxed_str())).collect();
        Ok(Self {
            id: spec_id,
            obs_shape,
            // Unbounded Box dimensions (MuJoCo: ±inf) become ±f32::MAX, so the bounds stay
            // finite numbers in JSON checkpoint configs (serde_json writes inf as null).
            observation_space: BoxSpace::new(finite(olo), finite(ohi)),
            action_space: BoxSpace::new(alo, ahi),
            max_episode_steps: (mes >= 0).then_some(mes as usize),
            state_names: Box::leak(names.into_boxed_slice()),
            set_state_supported,
            set_state_note,
            versions,
        })
    }
}

fn finite(xs: Vec<f32>) -> Vec<f32> {
    xs.into_iter().map(|x| if x.is_nan() { 0.0 } else { x.clamp(f32::MIN, f32::MAX) }).collect()
}
