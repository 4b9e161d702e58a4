//! The CNN encoder's description in a checkpoint (`architecture.image_encoder`): SB3's
//! `NatureCNN` layout for H × W × C frames of 0–255 values. The forward pass is
//! [`crate::cnn`]'s; inspector-core trains the same network in tch.

use inspector_envs::{BoxSpace, Env, RgbImage};
use serde::{Deserialize, Serialize};

/// One unpadded convolution, followed by ReLU.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ConvSpec {
    pub out_channels: usize,
    pub kernel: usize,
    pub stride: usize,
}

/// The CNN encoder of image observations (`architecture.image_encoder` in checkpoint configs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImageEncoderSpec {
    /// The observation's layout: `height × width × channels`, flattened row-major (HWC).
    pub height: usize,
    pub width: usize,
    pub channels: usize,
    /// Pixels are multiplied by this before the first convolution (1/255).
    pub scale: f32,
    pub conv: Vec<ConvSpec>,
    /// Width of the linear layer (ReLU) after the flattened convolutions.
    pub features_dim: usize,
}

impl ImageEncoderSpec {
    /// SB3's NatureCNN for `height × width × channels` frames: 32 8×8/4, 64 4×4/2, 64 3×3/1,
    /// then 512 features.
    pub fn nature_cnn(height: usize, width: usize, channels: usize) -> Self {
        Self {
            height,
            width,
            channels,
            scale: 1.0 / 255.0,
            conv: vec![
                ConvSpec { out_channels: 32, kernel: 8, stride: 4 },
                ConvSpec { out_channels: 64, kernel: 4, stride: 2 },
                ConvSpec { out_channels: 64, kernel: 3, stride: 1 },
            ],
            features_dim: 512,
        }
    }

    /// An image observation space, as SB3's `is_image_space` decides it: three dimensions
    /// (H, W, C) with 1–4 channels and bounds exactly [0, 255]. Then NatureCNN, when the frame
    /// is big enough for it (36 × 36).
    pub fn detect(shape: &[usize], space: &BoxSpace) -> Option<Self> {
        let [h, w, c] = *shape else { return None };
        let pixel_bounds = space.low.iter().all(|&l| l == 0.0) && space.high.iter().all(|&u| u == 255.0);
        if !(1..=4).contains(&c) || !pixel_bounds || h * w * c != space.dim() {
            return None;
        }
        let spec = Self::nature_cnn(h, w, c);
        spec.validate().ok().map(|_| spec)
    }

    /// The CNN an env's observations get, if they are frames (see [`Self::detect`]).
    pub fn of_env(env: &dyn Env) -> Option<Self> {
        Self::detect(&env.observation_shape(), env.observation_space())
    }

    /// A frame of this shape as an RGB image.
    pub fn frame_to_rgb(&self, obs: &[f32]) -> RgbImage {
        RgbImage::from_frame(self.height, self.width, self.channels, obs)
    }

    pub fn obs_dim(&self) -> usize {
        self.height * self.width * self.channels
    }

    /// (channels, height, width) after each convolution.
    pub fn conv_shapes(&self) -> Vec<(usize, usize, usize)> {
        let (mut h, mut w) = (self.height, self.width);
        self.conv
            .iter()
            .map(|c| {
                h = (h.saturating_sub(c.kernel)) / c.stride.max(1) + 1;
                w = (w.saturating_sub(c.kernel)) / c.stride.max(1) + 1;
                (c.out_channels, h, w)
            })
            .collect()
    }

    /// Inputs of the linear layer: the last convolution's outputs, flattened.
    pub fn flat_dim(&self) -> usize {
        self.conv_shapes().last().map(|&(c, h, w)| c * h * w).unwrap_or(self.obs_dim())
    }

    /// Every layer must fit in what the previous one gives.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.height == 0 || self.width == 0 || self.channels == 0 || self.features_dim == 0 {
            return Err("image_encoder: height, width, channels and features_dim must be positive".into());
        }
        if !(self.scale.is_finite() && self.scale > 0.0) {
            return Err("image_encoder: scale must be finite and positive".into());
        }
        let (mut h, mut w) = (self.height, self.width);
        for (k, c) in self.conv.iter().enumerate() {
            if c.out_channels == 0 || c.kernel == 0 || c.stride == 0 {
                return Err(format!("image_encoder: convolution {k} has a zero size"));
            }
            if c.kernel > h || c.kernel > w {
                return Err(format!(
                    "image_encoder: convolution {k}'s {0}×{0} kernel exceeds its {h}×{w} input",
                    c.kernel
                ));
            }
            h = (h - c.kernel) / c.stride + 1;
            w = (w - c.kernel) / c.stride + 1;
        }
        Ok(())
    }
}
