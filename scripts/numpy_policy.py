"""Recomputes a checkpoint's deterministic actions with NumPy only (docs/checkpoint-format.md).

usage: numpy_policy.py CHECKPOINT OBS_JSON [--explain]
  -> a JSON list of env-unit actions, or with --explain (prototype models) one object per
     observation: action, mean, similarity, weights, contribution, most_active,
     action_without_most_active (the fields of `protosac explain` / GET /explain).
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


def latent(config, t, obs):
    """f_s: the encoder layers of architecture.encoder."""
    z = features(config, t, obs, "encoder.features_extractor")
    for k, layer in enumerate(config["architecture"]["encoder"]):
        z = z @ t[f"encoder.{k}.weight"].T + t[f"encoder.{k}.bias"]
        if layer["activation"] == "relu":
            z = np.maximum(z, 0)
        elif layer["activation"] == "layernorm_tanh":
            z = np.tanh((z - z.mean()) / np.sqrt(z.var() + 1e-5))
    return z


def prediction(config, t, sim, keep):
    """The prediction layer over the kept prototypes, before tanh: (weights, mean, contributions).

    Shared-PW-Net (eq. 9): mean_j = sum_i W_ji sim_i with W = actor.prediction.weight [A, N];
    weights are sim_i / sum sim. ProtoSAC (eq. 10-11): P = softmax(tau * sim) over the kept
    prototypes, mean = P @ mu (sigma_z = P @ sigma)."""
    if "actor.prediction.weight" in t:
        w = t["actor.prediction.weight"]
        s = np.where(keep, sim, 0.0)
        contributions = (w * s[None, :]).T  # [N, A]
        return s / s.sum(), contributions.sum(axis=0), contributions
    logits = np.where(keep, t["actor.tau"] * sim, -np.inf)
    p = np.exp(logits - logits.max())
    p /= p.sum()  # eq. 10
    contributions = p[:, None] * t["actor.mu"]
    return p, contributions.sum(axis=0), contributions  # eq. 11


def to_env(config, a):
    low = np.array(config["action_space"]["low"], dtype=np.float32)
    high = np.array(config["action_space"]["high"], dtype=np.float32)
    return low + 0.5 * (a + 1.0) * (high - low)


def prototype_explanation(config, t, obs):
    """Eq. 8 and the prediction layer, and the action without the most active prototype."""
    z = latent(config, t, obs)
    d = np.linalg.norm(z[None, :] - t["actor.prototypes"], axis=1)  # distance to each prototype
    sim = np.log((d + 1) / (d + config["sim_eps"]))  # eq. 8
    keep = np.ones(len(sim), dtype=bool)
    weights, mean, contributions = prediction(config, t, sim, keep)
    top = int(np.argmax(weights))  # the largest P_i, or the largest similarity (eq. 9)
    keep[top] = False
    _, mean_without, _ = prediction(config, t, sim, keep)
    return {
        "action": to_env(config, np.tanh(mean)).tolist(),
        "mean": mean.tolist(),
        "similarity": sim.tolist(),
        "weights": weights.tolist(),
        "contribution": contributions.tolist(),
        "most_active": top,
        "action_without_most_active": to_env(config, np.tanh(mean_without)).tolist(),
    }


def deterministic_action(config, t, obs):
    if "actor.prototypes" in t:
        return np.array(prototype_explanation(config, t, obs)["action"])
    h = features(config, t, obs, "actor.features_extractor")
    for k in range(len(config["architecture"]["actor_net_arch"])):
        h = np.maximum(h @ t[f"actor.latent_pi.{2 * k}.weight"].T + t[f"actor.latent_pi.{2 * k}.bias"], 0)
    mean = h @ t["actor.mu.weight"].T + t["actor.mu.bias"]
    if config["hyperparams"]["use_sde"]:
        mean = np.clip(mean, -2.0, 2.0)  # SB3's clip_mean with gSDE
    return to_env(config, np.tanh(mean))


if __name__ == "__main__":
    config, tensors = read(sys.argv[1])
    observations = json.load(open(sys.argv[2]))
    if "--explain" in sys.argv[3:]:
        print(json.dumps([prototype_explanation(config, tensors, o) for o in observations]))
    else:
        print(json.dumps([deterministic_action(config, tensors, o).tolist() for o in observations]))
