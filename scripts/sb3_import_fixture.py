#!/usr/bin/env python3
"""Stable-Baselines3 zips for the `protosac import --sb3` test (cli/tests/integration/import_sb3.rs).

Trains SB3 2.9 SAC `MlpPolicy` on Pendulum-v1 twice (plain, and with gSDE plus SB3's
`use_expln` and separate actor / critic sizes), saves both zips and, for each, a few hundred
states with `model.predict(obs, deterministic=True)` on them (the actions protosac must
reproduce) and, for gSDE, the std SB3's distribution has at the first states. Then saves,
untrained, the zips the import must refuse: PPO, TD3, SAC `CnnPolicy` (CarRacing-v3) and
SAC with a Tanh activation, gSDE SAC with clip_mean=0, and an importable SAC [64, 64] for the other refusals.

    python scripts/sb3_import_fixture.py --out DIR [--steps 2000] [--seed 0] [--only trained|untrained]

Writes DIR/{sac,sac_sde}.zip, DIR/{sac,sac_sde}.json (trained) and
DIR/{ppo,td3,sac_cnn,sac_tanh,sac_sde_noclip,sac_untrained}.zip (untrained); the JSON files hold
`{"states": [[...]], "actions": [[...]], "std_states": k, "std": [[...]]}`. Prints one
JSON line with the seconds each part took.
"""

import argparse
import json
import time

import numpy as np
import torch
from stable_baselines3 import PPO, SAC, TD3

ENV_ID = "Pendulum-v1"
# States to compare on: visited ones from the replay buffer, and uniform ones over the
# observation box (off the circle cos² + sin² = 1, so the mean clip and tanh's tails show).
N_BUFFER_STATES = 200
N_UNIFORM_STATES = 100
# Random actions before learning: half the steps, so that a 2000-step fixture does 1000
# gradient steps per model (the test's time is mostly these) and still learns from real data.
LEARNING_STARTS = 1000
# gSDE std checked on the first states only (it needs a distribution per batch, not per state).
N_STD_STATES = 20


def states_and_actions(model, rng):
    buffer = model.replay_buffer
    n = buffer.buffer_size if buffer.full else buffer.pos
    visited = buffer.observations[rng.choice(n, N_BUFFER_STATES, replace=False), 0]
    space = model.observation_space
    uniform = rng.uniform(space.low, space.high, size=(N_UNIFORM_STATES, space.shape[0]))
    states = np.concatenate([visited, uniform]).astype(np.float32)
    actions, _ = model.predict(states, deterministic=True)
    out = {"states": states.tolist(), "actions": np.asarray(actions, dtype=np.float32).tolist()}
    if model.use_sde:
        with torch.no_grad():
            obs = torch.as_tensor(states[:N_STD_STATES])
            mean, log_std, kwargs = model.actor.get_action_dist_params(obs)
            dist = model.actor.action_dist.proba_distribution(mean, log_std, **kwargs)
            out["std_states"] = N_STD_STATES
            out["std"] = dist.distribution.stddev.numpy().astype(np.float32).tolist()
    return out


def train(out, name, steps, seed, **kwargs):
    t0 = time.perf_counter()
    model = SAC("MlpPolicy", ENV_ID, seed=seed, buffer_size=steps, learning_starts=LEARNING_STARTS, **kwargs)
    model.learn(steps)
    model.save(f"{out}/{name}.zip")
    with open(f"{out}/{name}.json", "w") as f:
        json.dump(states_and_actions(model, np.random.default_rng(seed)), f)
    return time.perf_counter() - t0


def trained(out, steps, seed):
    return {
        # rl-zoo3's Pendulum-v1 learning rate; [64, 64] rather than SB3's default [256, 256]
        # keeps the test within a minute on two shared cores (the mapping is the same).
        "sac": train(out, "sac", steps, seed, learning_rate=1e-3, policy_kwargs=dict(net_arch=[64, 64])),
        # gSDE with expln, its own actor / critic sizes, and a fixed entropy coefficient
        # (SB3 then saves `ent_coef_tensor` instead of `log_ent_coef`).
        "sac_sde": train(
            out,
            "sac_sde",
            steps,
            seed,
            learning_rate=1e-3,
            use_sde=True,
            ent_coef=0.05,
            policy_kwargs=dict(net_arch=dict(pi=[64, 32], qf=[32, 32]), use_expln=True, log_std_init=-2),
        ),
    }


def untrained(out, seed):
    """Zips saved untrained, which is all a refusal reads (and one importable SAC beside them)."""
    t0 = time.perf_counter()
    PPO("MlpPolicy", ENV_ID, n_steps=64, batch_size=64, seed=seed).save(f"{out}/ppo.zip")
    TD3("MlpPolicy", ENV_ID, buffer_size=1, seed=seed).save(f"{out}/td3.zip")
    SAC("CnnPolicy", "CarRacing-v3", buffer_size=1, seed=seed).save(f"{out}/sac_cnn.zip")
    tanh = dict(activation_fn=torch.nn.Tanh)
    SAC("MlpPolicy", ENV_ID, buffer_size=1, seed=seed, policy_kwargs=tanh).save(f"{out}/sac_tanh.zip")
    # gSDE without SB3's mean clip (clip_mean=0: `actor.mu` a plain Linear).
    no_clip = dict(clip_mean=0.0)
    SAC("MlpPolicy", ENV_ID, buffer_size=1, seed=seed, use_sde=True, policy_kwargs=no_clip).save(f"{out}/sac_sde_noclip.zip")
    SAC("MlpPolicy", ENV_ID, buffer_size=1, seed=seed, policy_kwargs=dict(net_arch=[64, 64])).save(f"{out}/sac_untrained.zip")
    return {"untrained": time.perf_counter() - t0}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--only", choices=["trained", "untrained"], help="make one half only (the test's two tests)")
    a = p.parse_args()
    # One thread: the test machine's cores are shared with builds and other tests.
    torch.set_num_threads(1)
    seconds = {}
    if a.only != "untrained":
        seconds.update(trained(a.out, a.steps, a.seed))
    if a.only != "trained":
        seconds.update(untrained(a.out, a.seed))
    print(json.dumps({"seconds": seconds}))


if __name__ == "__main__":
    main()
