#!/usr/bin/env python3
"""Writes the Gymnasium 1.4.0 reference data that inspector-envs' parity tests replay.

Drives the real Gymnasium envs (``gymnasium.make(id)``) from explicit initial states through
fixed action sequences and records every step's observation, reward and flags in
``inspector-envs/tests/fixtures/gym_parity.json``. It also renders a few states with
``render_mode="rgb_array"`` (pygame) and saves them as PNGs next to it, for the renderer tests.

The cases are chosen to exercise the edges of the dynamics: actions outside the bounds
(torque clipping; MountainCar's penalty uses the unclipped action), Pendulum's max_speed clip
and 200-step truncation, MountainCar reaching the goal, its 999-step truncation, the position
clips at both ends (with the velocity reset at the left wall) and the velocity clip.

Run from the repository root with the project venv:
    ~/.cache/protosac/torch-2.13.0/bin/python scripts/gym_parity_fixture.py
Needs gymnasium==1.4.0, numpy and pygame.
"""

import json
import os
import struct
import sys
import zlib
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # rgb_array rendering needs no display

import gymnasium as gym
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
OUT_DIR = ROOT / "inspector-envs" / "tests" / "fixtures"
EXPECTED_GYMNASIUM = "1.4.0"


def sig(x, digits=9):
    """Rounds to `digits` significant digits: enough to round-trip a float32 exactly."""
    return float(f"{float(x):.{digits}g}")


def f32(x):
    return np.float32(x)


# ---------------------------------------------------------------- cases


def run_case(env_id, name, initial_state, policy, n_steps, stop_on_termination=True):
    """Steps `env_id` from `initial_state`; `policy(t, obs)` gives the float32 action."""
    env = gym.make(env_id)
    env.reset(seed=0)
    # A float64 array, as the envs' own reset() creates (matters for MountainCar's first step).
    env.unwrapped.state = np.array(initial_state, dtype=np.float64)
    if env_id == "Pendulum-v1":
        obs = env.unwrapped._get_obs()
    else:
        obs = np.array(env.unwrapped.state, dtype=np.float32)
    case = {
        "env_id": env_id,
        "name": name,
        # Full precision: the replay must start from exactly the same float64 state.
        "initial_state": [float(v) for v in initial_state],
        "initial_obs": [sig(v) for v in obs],
        "actions": [],
        "obs": [],
        "rewards": [],
        "terminated": [],
        "truncated": [],
    }
    raw_states = []
    for t in range(n_steps):
        action = np.array([policy(t, obs)], dtype=np.float32)
        obs, reward, terminated, truncated, _ = env.step(action)
        case["actions"].append([sig(action[0])])
        case["obs"].append([sig(v) for v in obs])
        case["rewards"].append(sig(reward, 12))
        case["terminated"].append(bool(terminated))
        case["truncated"].append(bool(truncated))
        raw_states.append(np.array(env.unwrapped.state, dtype=np.float64))
        if (terminated and stop_on_termination) or truncated:
            break
    env.close()
    return case, np.array(raw_states)


def pendulum_cases():
    rng = np.random.default_rng(1)
    wide = rng.uniform(-4.0, 4.0, size=200).astype(np.float32)
    cycle = [2.0, -2.0, 0.0, f32(2.0000002), f32(-2.0000002), 1.25, -7.5, 0.5]

    def pump(t, obs):
        # Energy pumping with an out-of-bounds magnitude: spins up until θdot clips at 8.
        return 2.5 if obs[2] >= 0 else -2.5

    cases = []
    case, states = run_case("Pendulum-v1", "pump_to_max_speed", [np.pi, 0.0], pump, 200)
    assert np.isclose(np.abs(states[:, 1]).max(), 8.0), "max_speed never reached"
    cases.append(case)
    cases.append(run_case("Pendulum-v1", "wide_random_torques", [0.5, -0.3],
                          lambda t, o: wide[t], 200)[0])
    cases.append(run_case("Pendulum-v1", "falls_from_near_top", [0.01, 0.0],
                          lambda t, o: 0.0, 200)[0])
    cases.append(run_case("Pendulum-v1", "large_angles_boundary_torques", [12.5, -7.9],
                          lambda t, o: cycle[t % len(cycle)], 80)[0])
    env = gym.make("Pendulum-v1")
    env.reset(seed=123)
    start = [float(v) for v in env.unwrapped.state]
    cases.append(run_case("Pendulum-v1", "from_gym_reset_seed_123", start,
                          lambda t, o: 1.9 * np.sin(t / 9.0), 200)[0])
    return cases


def mountain_car_cases():
    rng = np.random.default_rng(2)
    small = rng.uniform(-0.3, 0.3, size=999).astype(np.float32)
    env_id = "MountainCarContinuous-v0"

    def pump(magnitude):
        return lambda t, obs: magnitude if obs[1] >= 0 else -magnitude

    cases = []
    case, _ = run_case(env_id, "pump_out_of_bounds_to_goal", [-0.5, 0.0], pump(1.7), 999)
    assert case["terminated"][-1], "goal not reached"
    cases.append(case)
    case, _ = run_case(env_id, "pump_in_bounds_to_goal", [-0.42, 0.0], pump(0.9), 999)
    assert case["terminated"][-1], "goal not reached"
    cases.append(case)
    case, _ = run_case(env_id, "zero_action_truncation", [-0.5, 0.0], lambda t, o: 0.0, 999)
    assert case["truncated"][-1] and len(case["rewards"]) == 999 and not any(case["terminated"])
    cases.append(case)
    case, _ = run_case(env_id, "small_random_truncation", [-0.45, 0.01],
                       lambda t, o: small[t], 999)
    assert case["truncated"][-1] and not any(case["terminated"])
    cases.append(case)

    def left_then_right(t, obs):
        return -2.5 if t < 40 else (1.0 if t % 3 else 1.5)

    case, states = run_case(env_id, "left_wall", [-1.15, -0.06], left_then_right, 150)
    assert ((states[:, 0] == np.float32(-1.2)) & (states[:, 1] == 0)).any(), "wall not hit"
    cases.append(case)
    case, states = run_case(env_id, "velocity_clip", [-0.5236, 0.0695], lambda t, o: 1.0, 300)
    assert np.isclose(states[:, 1].max(), 0.07), "max_speed not reached"
    cases.append(case)
    case, _ = run_case(env_id, "position_clip_at_max", [0.59, 0.05], lambda t, o: 0.5, 10)
    assert case["terminated"][0] and case["obs"][0][0] == sig(np.float32(0.6))
    cases.append(case)
    # Past the goal position but moving left: not terminated, rolls back down.
    case, _ = run_case(env_id, "right_side_moving_left", [0.5, -0.01], lambda t, o: -0.3, 120)
    assert not case["terminated"][0]
    cases.append(case)
    env = gym.make(env_id)
    env.reset(seed=7)
    start = [float(v) for v in env.unwrapped.state]
    cases.append(run_case(env_id, "from_gym_reset_seed_7", start, pump(0.8), 999)[0])
    return cases


# ---------------------------------------------------------------- renders


def write_png(path, rgb):
    """A minimal RGB8 PNG writer (no Pillow in the venv)."""
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[y].tobytes() for y in range(h))

    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    png = b"\x89PNG\r\n\x1a\n"
    png += chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 9))
    png += chunk(b"IEND", b"")
    path.write_bytes(png)


RENDERS = [
    # (env id, state, last_u for the Pendulum torque arrow, file name)
    ("Pendulum-v1", [0.3, 0.0], None, "render_pendulum_0.png"),
    ("Pendulum-v1", [-2.2, 1.0], None, "render_pendulum_1.png"),
    ("Pendulum-v1", [1.0, 0.0], -1.3, "render_pendulum_torque.png"),
    ("MountainCarContinuous-v0", [-0.5, 0.0], None, "render_mountain_car_0.png"),
    ("MountainCarContinuous-v0", [0.3, 0.02], None, "render_mountain_car_1.png"),
]


def renders():
    out = []
    for env_id, state, last_u, fname in RENDERS:
        env = gym.make(env_id, render_mode="rgb_array")
        env.reset(seed=0)
        env.unwrapped.state = np.array(state, dtype=np.float64)
        if last_u is not None:
            env.unwrapped.last_u = np.float32(last_u)
        frame = env.render()
        env.close()
        write_png(OUT_DIR / fname, np.ascontiguousarray(frame, dtype=np.uint8))
        out.append({"env_id": env_id, "state": state, "last_u": last_u, "file": fname})
    return out


def main():
    if gym.__version__ != EXPECTED_GYMNASIUM:
        sys.exit(f"need gymnasium=={EXPECTED_GYMNASIUM}, found {gym.__version__}")
    try:
        import pygame  # noqa: F401
    except ImportError:
        sys.exit("pygame is needed for the render fixtures: pip install pygame")
    OUT_DIR.mkdir(parents=True, exist_ok=True)
    fixture = {
        "generator": "scripts/gym_parity_fixture.py",
        "gymnasium_version": gym.__version__,
        "numpy_version": np.__version__,
        "cases": pendulum_cases() + mountain_car_cases(),
        "renders": renders(),
    }
    path = OUT_DIR / "gym_parity.json"
    path.write_text(json.dumps(fixture, separators=(",", ":")) + "\n")
    steps = sum(len(c["rewards"]) for c in fixture["cases"])
    print(f"wrote {path} ({path.stat().st_size} bytes, {len(fixture['cases'])} cases, "
          f"{steps} steps) and {len(fixture['renders'])} renders")


if __name__ == "__main__":
    main()
