#!/usr/bin/env python3
"""Stable-Baselines3 SAC, the anchor of `protosac-bench throughput` (bench/src/anchor.rs).

Trains SB3 2.9 SAC on a Gymnasium env for --steps env steps with the hyperparameters the
bench passes as JSON (built by protosac's own builder, so both sides run the same settings),
then prints one JSON line on stdout: steps, learn seconds, torch threads and versions. The
bench times the whole process from spawn to exit; `learn_seconds` is `model.learn` alone.

    python scripts/sb3_sac.py --env Pendulum-v1 --steps 3000 --seed 0 --hp '{"learning_rate": 0.001, ...}'
"""

import argparse
import json
import platform
import sys
import time


def sac_kwargs(hp):
    """SB3 `SAC(...)` keyword arguments from the bench's hyperparameter JSON."""
    policy_kwargs = {"net_arch": list(hp["net_arch"]), "log_std_init": hp["log_std_init"]}
    if hp["use_sde"]:
        policy_kwargs["full_std"] = hp["full_std"]
    return {
        "learning_rate": hp["learning_rate"],
        "buffer_size": hp["buffer_size"],
        "learning_starts": hp["learning_starts"],
        "batch_size": hp["batch_size"],
        "tau": hp["tau"],
        "gamma": hp["gamma"],
        "train_freq": hp["train_freq"],
        "gradient_steps": hp["gradient_steps"],
        # "auto_<init>" (learned, from init) or a number (fixed).
        "ent_coef": hp["ent_coef"],
        # "auto" (-dim(A)) or a number.
        "target_entropy": hp["target_entropy"],
        "target_update_interval": hp["target_update_interval"],
        "use_sde": hp["use_sde"],
        "sde_sample_freq": hp["sde_sample_freq"],
        "use_sde_at_warmup": hp["use_sde_at_warmup"],
        "policy_kwargs": policy_kwargs,
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", required=True)
    p.add_argument("--steps", type=int, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--hp", required=True, help="hyperparameters as JSON")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    a = p.parse_args()

    import gymnasium as gym
    import numpy as np
    import stable_baselines3
    import torch
    from stable_baselines3 import SAC

    if a.threads is not None:
        torch.set_num_threads(a.threads)
    env = gym.make(a.env)
    model = SAC("MlpPolicy", env, seed=a.seed, device=a.device, verbose=0, **sac_kwargs(json.loads(a.hp)))
    t = time.perf_counter()
    model.learn(total_timesteps=a.steps)
    learn_seconds = time.perf_counter() - t
    out = {
        "steps": int(model.num_timesteps),
        "learn_seconds": learn_seconds,
        "torch_threads": torch.get_num_threads(),
        "versions": {
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
            "gymnasium": gym.__version__,
            "numpy": np.__version__,
            "python": platform.python_version(),
        },
    }
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    sys.exit(main())
