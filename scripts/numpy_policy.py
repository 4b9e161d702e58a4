"""Recomputes a checkpoint's deterministic actions with NumPy only (docs/checkpoint-format.md).

usage: numpy_policy.py CHECKPOINT OBS_JSON   ->  prints a JSON list of env-unit actions
OBS_JSON is a JSON list of observations. The test suite compares this to the Rust policy.
"""
import json
import struct
import sys

import numpy as np


def read(path):
    raw = open(path, "rb").read()
    n = struct.unpack("<Q", raw[:8])[0]
    header = json.loads(raw[8 : 8 + n])
    meta = header.pop("__metadata__")
    data = raw[8 + n :]
    tensors = {
        k: np.frombuffer(data[v["data_offsets"][0] : v["data_offsets"][1]], dtype="<f4").reshape(v["shape"])
        for k, v in header.items()
    }
    return json.loads(meta["config"]), tensors


def cnn(obs, t, spec, prefix):
    """The image encoder (architecture.image_encoder): HWC frame -> CHW * scale -> unpadded
    convolutions with ReLU -> flatten (C, H, W) -> linear + ReLU."""
    x = np.asarray(obs, dtype=np.float32).reshape(spec["height"], spec["width"], spec["channels"])
    x = x.transpose(2, 0, 1) * np.float32(spec["scale"])
    for k, c in enumerate(spec["conv"]):
        w, b = t[f"{prefix}.cnn.{2 * k}.weight"], t[f"{prefix}.cnn.{2 * k}.bias"]
        s, kk = c["stride"], c["kernel"]
        oh, ow = (x.shape[1] - kk) // s + 1, (x.shape[2] - kk) // s + 1
        patches = np.stack([x[:, i * s : i * s + kk, j * s : j * s + kk].ravel() for i in range(oh) for j in range(ow)])
        x = np.maximum(patches @ w.reshape(w.shape[0], -1).T + b, 0).T.reshape(-1, oh, ow)
    return np.maximum(x.ravel() @ t[f"{prefix}.linear.0.weight"].T + t[f"{prefix}.linear.0.bias"], 0)


def features(config, t, obs, prefix):
    spec = config["architecture"].get("image_encoder")
    return cnn(obs, t, spec, prefix) if spec else np.asarray(obs, dtype=np.float32)


def protosac_action(config, t, obs):
    """Eq. 8-11 from the interpretable tensors, then tanh and the rescale to env units."""
    z = features(config, t, obs, "encoder.features_extractor")
    for k, layer in enumerate(config["architecture"]["encoder"]):
        z = z @ t[f"encoder.{k}.weight"].T + t[f"encoder.{k}.bias"]
        if layer["activation"] == "relu":
            z = np.maximum(z, 0)
        elif layer["activation"] == "layernorm_tanh":
            z = np.tanh((z - z.mean()) / np.sqrt(z.var() + 1e-5))
    d = np.linalg.norm(z[None, :] - t["actor.prototypes"], axis=1)  # distance to each prototype
    sim = np.log((d + 1) / (d + config["sim_eps"]))  # eq. 8
    logits = t["actor.tau"] * sim
    p = np.exp(logits - logits.max())
    p /= p.sum()  # eq. 10
    mean = p @ t["actor.mu"]  # eq. 11 (sigma_z = p @ t["actor.sigma"])
    a = np.tanh(mean)
    low = np.array(config["action_space"]["low"], dtype=np.float32)
    high = np.array(config["action_space"]["high"], dtype=np.float32)
    return low + 0.5 * (a + 1.0) * (high - low)


def deterministic_action(config, t, obs):
    if config["algo"] == "protosac":
        return protosac_action(config, t, obs)
    h = features(config, t, obs, "actor.features_extractor")
    for k in range(len(config["architecture"]["actor_net_arch"])):
        h = np.maximum(h @ t[f"actor.latent_pi.{2 * k}.weight"].T + t[f"actor.latent_pi.{2 * k}.bias"], 0)
    mean = h @ t["actor.mu.weight"].T + t["actor.mu.bias"]
    if config["hyperparams"]["use_sde"]:
        mean = np.clip(mean, -2.0, 2.0)  # SB3's clip_mean with gSDE
    a = np.tanh(mean)
    low = np.array(config["action_space"]["low"], dtype=np.float32)
    high = np.array(config["action_space"]["high"], dtype=np.float32)
    return low + 0.5 * (a + 1.0) * (high - low)


if __name__ == "__main__":
    config, tensors = read(sys.argv[1])
    observations = json.load(open(sys.argv[2]))
    print(json.dumps([deterministic_action(config, tensors, o).tolist() for o in observations]))
