#!/usr/bin/env python3
"""Gymnasium worker for ProtoSAC Inspector's bridge (inspector-envs/src/bridge/).

Runs K copies of one Gymnasium 1.4.0 environment and answers requests from its parent over
stdin/stdout with a small length-prefixed binary protocol (docs/gym-bridge.md):

    frame   = u32 length (little-endian) + payload
    request = u8 opcode + fields
    reply   = u8 status (0 ok, 1 error) + fields; an error is u8 kind + UTF-8 text

Numbers are little-endian: u32/u64 integers, f32 observations and actions, f64 rewards and
physical states, strings as u32 length + UTF-8. stdout carries nothing but frames (fd 1 is
pointed at stderr after start-up so library prints cannot corrupt it); stderr carries Python
tracebacks and warnings. The worker exits when stdin closes, and within a second of its
parent's death even while busy (it watches for being re-parented); it ignores SIGTERM and
SIGINT, which a job scheduler or a terminal sends its parent's whole process group.
"""

import os
import signal
import struct
import sys
import time
import traceback

PROTOCOL_VERSION = 1

OP_HELLO, OP_RESET, OP_STEP, OP_RENDER, OP_SET_STATE = 1, 2, 3, 4, 5
OP_STATE_FROM_OBS, OP_RENDER_STATE, OP_ADD, OP_REMOVE, OP_CLOSE = 6, 7, 8, 9, 10
OP_SNAPSHOT, OP_RESTORE = 11, 12
OP_DEBUG = 250  # test hooks: 0 raise, 1 hang, 2 hard exit

ERR_EXCEPTION, ERR_MISSING_PACKAGE, ERR_UNKNOWN_ENV, ERR_BAD_REQUEST, ERR_UNSUPPORTED = 0, 1, 2, 3, 4

# Offscreen MuJoCo rendering without a display: EGL (Mesa) unless the user chose otherwise.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")


class BridgeError(Exception):
    def __init__(self, kind, text):
        super().__init__(text)
        self.kind = kind
        self.text = text


def die_with_parent():
    """Exit when the parent process goes, even while busy (stdin EOF is only seen between
    requests): a daemon thread watches for re-parenting. (PR_SET_PDEATHSIG is not used: it
    fires when the *thread* that spawned the worker exits, which a live parent's short-lived
    threads do.)"""
    import threading

    parent = os.getppid()

    def watch():
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(0)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


class Reader:
    def __init__(self, buf):
        self.buf, self.pos = buf, 0

    def take(self, n):
        if self.pos + n > len(self.buf):
            raise BridgeError(ERR_BAD_REQUEST, "truncated request")
        b = self.buf[self.pos : self.pos + n]
        self.pos += n
        return b

    def u8(self):
        return self.take(1)[0]

    def u32(self):
        return struct.unpack("<I", self.take(4))[0]

    def u64(self):
        return struct.unpack("<Q", self.take(8))[0]

    def string(self):
        return self.take(self.u32()).decode("utf-8")

    def f32s(self, n):
        return np.frombuffer(self.take(4 * n), dtype="<f4").copy()

    def f64s(self, n):
        return np.frombuffer(self.take(8 * n), dtype="<f8").copy()


def p_u32(x):
    return struct.pack("<I", x)


def p_str(s):
    b = s.encode("utf-8")
    return p_u32(len(b)) + b


def p_f32s(a):
    return np.ascontiguousarray(a, dtype="<f4").tobytes()


def p_f64s(a):
    return np.ascontiguousarray(a, dtype="<f8").tobytes()


# --- physical state per family -------------------------------------------------------------

# LunarLander constants (gymnasium/envs/box2d/lunar_lander.py).
LL_FPS, LL_SCALE, LL_VW, LL_VH, LL_LEG_DOWN = 50, 30.0, 600, 400, 18


class StateAdapter:
    """Maps observations to the physical state the bridge calls `state`, and restores it."""

    names = []
    note = "set_state is not supported for this environment"
    supported = False

    def __init__(self, env):
        self.env = env

    def state_from_obs(self, obs):
        raise BridgeError(ERR_UNSUPPORTED, self.note)

    def set_state(self, env, state):
        raise BridgeError(ERR_UNSUPPORTED, self.note)


class PendulumState(StateAdapter):
    names = ["theta", "thetadot"]
    note = "exact: state = (theta, thetadot), theta = atan2(sin, cos) of the observation"
    supported = True

    def state_from_obs(self, obs):
        return np.array([np.arctan2(obs[1], obs[0]), obs[2]], dtype=np.float64)

    def set_state(self, env, state):
        u = env.unwrapped
        u.state = np.array(state, dtype=np.float64)
        u.last_u = None
        return u._get_obs()


class MountainCarState(StateAdapter):
    names = ["position", "velocity"]
    note = "exact: state = observation (position, velocity)"
    supported = True

    def state_from_obs(self, obs):
        return np.array(obs, dtype=np.float64)

    def set_state(self, env, state):
        u = env.unwrapped
        u.state = np.array(state, dtype=np.float64)
        return np.array(u.state, dtype=np.float32)


class LunarLanderState(StateAdapter):
    names = ["x", "y", "vx", "vy", "angle", "angular_velocity"]
    note = (
        "approximate: state = the first six observation entries (normalised position, velocity,"
        " angle, angular velocity); the lander body is moved there and the legs rigidly with it;"
        " leg contacts, terrain and particles stay as they are"
    )
    supported = True

    def state_from_obs(self, obs):
        return np.array(obs[:6], dtype=np.float64)

    def set_state(self, env, state):
        u = env.unwrapped
        x, y, vx, vy, angle, avel = [float(v) for v in state]
        hw, hh = LL_VW / LL_SCALE / 2, LL_VH / LL_SCALE / 2
        px = x * hw + hw
        py = y * hh + (u.helipad_y + LL_LEG_DOWN / LL_SCALE)
        lander = u.lander
        old_pos, old_angle = lander.position.copy(), lander.angle
        d = angle - old_angle
        c, s = np.cos(d), np.sin(d)
        lander.position = (px, py)
        lander.angle = angle
        lander.linearVelocity = (vx / (hw / LL_FPS), vy / (hh / LL_FPS))
        lander.angularVelocity = avel / (20.0 / LL_FPS)
        for leg in u.legs:
            rx, ry = leg.position[0] - old_pos[0], leg.position[1] - old_pos[1]
            leg.position = (px + c * rx - s * ry, py + s * rx + c * ry)
            leg.angle = leg.angle + d
            leg.linearVelocity = lander.linearVelocity
            leg.angularVelocity = lander.angularVelocity
            leg.ground_contact = False
        return self.obs_now(u)

    def obs_now(self, u):
        pos, vel = u.lander.position, u.lander.linearVelocity
        hw, hh = LL_VW / LL_SCALE / 2, LL_VH / LL_SCALE / 2
        return np.array(
            [
                (pos.x - hw) / hw,
                (pos.y - (u.helipad_y + LL_LEG_DOWN / LL_SCALE)) / hh,
                vel.x * hw / LL_FPS,
                vel.y * hh / LL_FPS,
                u.lander.angle,
                20.0 * u.lander.angularVelocity / LL_FPS,
                1.0 if u.legs[0].ground_contact else 0.0,
                1.0 if u.legs[1].ground_contact else 0.0,
            ],
            dtype=np.float32,
        )


class MujocoState(StateAdapter):
    """state = qpos ++ qvel. Observations of the v5 locomotion envs start with qpos[skip:] and
    qvel (Hopper clips qvel to ±10); the `skip` excluded root coordinates are not in the
    observation and are restored to the model's initial qpos."""

    supported = True

    def __init__(self, env):
        super().__init__(env)
        u = env.unwrapped
        self.nq, self.nv = u.model.nq, u.model.nv
        self.names = [f"qpos[{i}]" for i in range(self.nq)] + [f"qvel[{i}]" for i in range(self.nv)]
        obs = np.asarray(u._get_obs(), dtype=np.float64)
        qpos, qvel = u.data.qpos.copy(), u.data.qvel.copy()
        self.skip = None
        for k in range(0, 3):
            n = self.nq - k
            if obs.size >= n + self.nv and np.allclose(obs[:n], qpos[k:], atol=1e-6) and np.allclose(
                obs[n : n + self.nv], np.clip(qvel, -10, 10), atol=1e-6
            ):
                self.skip = k
                break
        if self.skip is None:
            self.supported = False
            self.note = "set_state unsupported: the observation does not start with qpos/qvel"
        else:
            extra = obs.size - (self.nq - self.skip + self.nv)
            self.note = (
                f"approximate: state = qpos ({self.nq}) ++ qvel ({self.nv}); the observation holds"
                f" qpos[{self.skip}:] and qvel, the first {self.skip} root coordinates come from"
                " init_qpos"
                + ("; qvel beyond ±10 is clipped in Hopper's observation" if "Hopper" in env.spec.id else "")
                + (
                    f"; the {extra} derived entries (cinert, cvel, qfrc_actuator, cfrc_ext) are"
                    " recomputed by mj_forward, not taken from the observation"
                    if extra > 0
                    else ""
                )
            )

    def state_from_obs(self, obs):
        if not self.supported:
            raise BridgeError(ERR_UNSUPPORTED, self.note)
        u = self.env.unwrapped
        n = self.nq - self.skip
        obs = np.asarray(obs, dtype=np.float64)
        if obs.size < n + self.nv:
            raise BridgeError(ERR_BAD_REQUEST, f"observation has {obs.size} values, need {n + self.nv}")
        qpos = np.concatenate([u.init_qpos[: self.skip], obs[:n]])
        return np.concatenate([qpos, obs[n : n + self.nv]])

    def set_state(self, env, state):
        if not self.supported:
            raise BridgeError(ERR_UNSUPPORTED, self.note)
        u = env.unwrapped
        u.set_state(np.asarray(state[: self.nq]), np.asarray(state[self.nq :]))  # runs mj_forward
        return u._get_obs()


def state_adapter(env):
    from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

    u = env.unwrapped
    name = type(u).__name__
    if isinstance(u, MujocoEnv):
        return MujocoState(env)
    if name == "PendulumEnv":
        return PendulumState(env)
    if name == "Continuous_MountainCarEnv":
        return MountainCarState(env)
    if name == "LunarLander":
        return LunarLanderState(env)
    return StateAdapter(env)


def time_limit(env):
    """The TimeLimit wrapper in `env`'s stack, or None."""
    e = env
    while e is not None:
        if hasattr(e, "_elapsed_steps"):
            return e
        e = getattr(e, "env", None)
    return None


def reset_time_limit(env):
    """After set_state the episode restarts, as the native TimeLimit does."""
    e = env
    while e is not None:
        if hasattr(e, "_elapsed_steps"):
            e._elapsed_steps = 0
        e = getattr(e, "env", None)


# --- the worker ----------------------------------------------------------------------------


class Worker:
    def __init__(self):
        self.env_id = None
        self.envs = {}
        self.next_index = 0
        self.scratch = None
        self.adapter = None

    def make(self):
        env = gym.make(self.env_id, render_mode="rgb_array")
        env.reset()
        return env

    def hello(self, r):
        self.env_id = r.string()
        k = r.u32()
        try:
            first = self.make()
        except gym.error.DependencyNotInstalled as e:
            raise BridgeError(ERR_MISSING_PACKAGE, f"{e}\n{traceback.format_exc()}")
        except ModuleNotFoundError as e:
            raise BridgeError(ERR_MISSING_PACKAGE, f"{e}\n{traceback.format_exc()}")
        except (gym.error.NameNotFound, gym.error.VersionNotFound, gym.error.NamespaceNotFound) as e:
            raise BridgeError(ERR_UNKNOWN_ENV, str(e))
        except gym.error.DeprecatedEnv as e:
            raise BridgeError(ERR_UNKNOWN_ENV, str(e))
        from gymnasium.spaces import Box

        if not isinstance(first.action_space, Box):
            raise BridgeError(
                ERR_UNSUPPORTED,
                f"{self.env_id} has a {type(first.action_space).__name__} action space;"
                " the bridge (and SAC) need a Box action space",
            )
        if not isinstance(first.observation_space, Box):
            raise BridgeError(
                ERR_UNSUPPORTED,
                f"{self.env_id} has a {type(first.observation_space).__name__} observation space;"
                " the bridge needs a Box",
            )
        self.envs = {0: first}
        for i in range(1, k):
            self.envs[i] = self.make()
        self.next_index = k
        self.adapter = state_adapter(first)
        obs_sp, act_sp = first.observation_space, first.action_space
        spec = first.spec
        out = bytearray()
        out += p_u32(PROTOCOL_VERSION)
        out += p_str(spec.id)
        out += p_u32(len(obs_sp.shape)) + b"".join(p_u32(d) for d in obs_sp.shape)
        out += p_f32s(np.broadcast_to(obs_sp.low, obs_sp.shape).reshape(-1))
        out += p_f32s(np.broadcast_to(obs_sp.high, obs_sp.shape).reshape(-1))
        out += p_u32(act_sp.shape[0] if act_sp.shape else 1)
        out += p_f32s(np.asarray(act_sp.low).reshape(-1))
        out += p_f32s(np.asarray(act_sp.high).reshape(-1))
        mes = spec.max_episode_steps
        out += struct.pack("<q", -1 if mes is None else int(mes))
        out += p_u32(len(self.adapter.names)) + b"".join(p_str(n) for n in self.adapter.names)
        out += bytes([1 if self.adapter.supported else 0]) + p_str(self.adapter.note)
        out += p_str(f"gymnasium {gym.__version__}, python {sys.version.split()[0]}")
        self.obs_dim = int(np.prod(obs_sp.shape))
        self.act_dim = int(np.prod(act_sp.shape))
        return bytes(out)

    def env(self, i):
        try:
            return self.envs[i]
        except KeyError:
            raise BridgeError(ERR_BAD_REQUEST, f"no env copy {i} (copies: {sorted(self.envs)})")

    def obs_bytes(self, obs):
        return p_f32s(np.asarray(obs, dtype=np.float32).reshape(-1))

    def reset(self, r):
        n = r.u32()
        out = bytearray()
        for _ in range(n):
            i = r.u32()
            has_seed = r.u8()
            seed = r.u64()
            obs, _ = self.env(i).reset(seed=seed if has_seed else None)
            out += self.obs_bytes(obs)
        return bytes(out)

    def step(self, r):
        n = r.u32()
        idx = [r.u32() for _ in range(n)]
        acts = r.f32s(n * self.act_dim).reshape(n, self.act_dim)
        obs_out, rew, term, trunc = bytearray(), [], bytearray(), bytearray()
        for k, i in enumerate(idx):
            obs, reward, te, tr, _ = self.env(i).step(acts[k])
            obs_out += self.obs_bytes(obs)
            rew.append(float(reward))
            term.append(1 if te else 0)
            trunc.append(1 if tr else 0)
        return bytes(obs_out) + p_f64s(np.array(rew)) + bytes(term) + bytes(trunc)

    def image(self, frame):
        frame = np.ascontiguousarray(frame, dtype=np.uint8)
        h, w = frame.shape[:2]
        return p_u32(h) + p_u32(w) + frame[:, :, :3].tobytes()

    def render(self, r):
        return self.image(self.env(r.u32()).render())

    def set_state(self, r):
        i = r.u32()
        state = r.f64s(r.u32())
        return self.obs_bytes(self.restore(self.env(i), state))

    def restore(self, env, state):
        if len(state) != len(self.adapter.names):
            raise BridgeError(
                ERR_BAD_REQUEST,
                f"state has {len(state)} values, expected {len(self.adapter.names)}",
            )
        obs = self.adapter.set_state(env, state)
        reset_time_limit(env)
        return obs

    def state_from_obs(self, r):
        obs = r.f32s(r.u32())
        s = self.adapter.state_from_obs(obs)
        return p_u32(len(s)) + p_f64s(s)

    def render_state(self, r):
        state = r.f64s(r.u32())
        if self.scratch is None:
            self.scratch = self.make()
        self.restore(self.scratch, state)
        return self.image(self.scratch.render())

    def snapshot(self, r):
        """Copy i's whole state, pickled, for an exact resume. MuJoCo envs pickle by their
        constructor arguments (EzPickle), so their MjData goes instead (restored with
        mj_copyData: the derived quantities a step reads, e.g. Ant's xpos, come back too),
        with np_random's state and TimeLimit's count; other envs are pickled whole (classic
        control); Box2D's cannot be and are unsupported."""
        import pickle

        env = self.env(r.u32())
        u = env.unwrapped
        limit = time_limit(env)
        if hasattr(u, "model") and hasattr(u, "data") and type(u.data).__name__ == "MjData":
            state = {
                "kind": "mujoco",
                "data": u.data,
                "np_random": u.np_random.bit_generator.state,
                "elapsed": limit._elapsed_steps if limit is not None else None,
            }
        else:
            state = {"kind": "pickle", "env": env}
        try:
            return pickle.dumps(state)
        except Exception as e:
            raise BridgeError(ERR_UNSUPPORTED, f"{self.env_id}'s state cannot be saved ({type(e).__name__}: {e})")

    def restore_snapshot(self, r):
        import pickle

        i = r.u32()
        env = self.env(i)
        state = pickle.loads(r.take(r.u32()))
        if state["kind"] == "mujoco":
            import mujoco

            u = env.unwrapped
            mujoco.mj_copyData(u.data, u.model, state["data"])
            u.np_random.bit_generator.state = state["np_random"]
            limit = time_limit(env)
            if limit is not None and state["elapsed"] is not None:
                limit._elapsed_steps = state["elapsed"]
        else:
            env.close()
            self.envs[i] = state["env"]
        return b""

    def add(self, r):
        k = r.u32()
        first = self.next_index
        for i in range(k):
            self.envs[first + i] = self.make()
        self.next_index += k
        return p_u32(first)

    def remove(self, r):
        e = self.envs.pop(r.u32(), None)
        if e is not None:
            e.close()
        return b""

    def debug(self, r):
        kind = r.u8()
        if kind == 0:
            raise RuntimeError("debug: raised on request")
        if kind == 1:
            while True:
                time.sleep(3600)
        if kind == 2:
            sys.stderr.write("debug: exiting hard\n")
            sys.stderr.flush()
            os._exit(3)
        return b""


def main():
    global gym, np
    # The parent decides when this worker ends (stdin closed, or its death: die_with_parent).
    # Slurm (scancel, scontrol requeue, preemption) and Ray (job stop) send SIGTERM to every
    # process of the job, and a terminal's Ctrl-C reaches the whole foreground group: the
    # parent stops after the current step and writes its checkpoint with this env's
    # snapshot, which needs the worker alive until then.
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent()
    stdin = sys.stdin.buffer
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # anything else printed to fd 1 (pygame banners, C libraries) goes to stderr
    sys.stdout = sys.stderr

    def send(payload):
        out.write(struct.pack("<I", len(payload)) + payload)
        out.flush()

    def send_error(kind, text):
        send(bytes([1, kind]) + text.encode("utf-8", "replace"))

    import_error = None
    try:
        import numpy as np
        import gymnasium as gym
    except ImportError as e:
        import_error = f"{e}\n{traceback.format_exc()}"

    w = None
    handlers = {}
    while True:
        head = stdin.read(4)
        if len(head) < 4:
            break  # parent closed stdin (or died): exit
        (n,) = struct.unpack("<I", head)
        body = stdin.read(n)
        if len(body) < n:
            break
        if import_error is not None:
            send_error(ERR_MISSING_PACKAGE, import_error)
            continue
        if w is None:
            w = Worker()
            handlers = {
                OP_HELLO: w.hello,
                OP_RESET: w.reset,
                OP_STEP: w.step,
                OP_RENDER: w.render,
                OP_SET_STATE: w.set_state,
                OP_STATE_FROM_OBS: w.state_from_obs,
                OP_RENDER_STATE: w.render_state,
                OP_ADD: w.add,
                OP_REMOVE: w.remove,
                OP_SNAPSHOT: w.snapshot,
                OP_RESTORE: w.restore_snapshot,
                OP_DEBUG: w.debug,
            }
        op = body[0] if body else 0
        if op == OP_CLOSE:
            send(b"\x00")
            break
        try:
            if op != OP_HELLO and w.env_id is None and op != OP_DEBUG:
                raise BridgeError(ERR_BAD_REQUEST, "hello must come first")
            h = handlers.get(op)
            if h is None:
                raise BridgeError(ERR_BAD_REQUEST, f"unknown opcode {op}")
            send(b"\x00" + h(Reader(body[1:])))
        except BridgeError as e:
            if e.kind in (ERR_EXCEPTION, ERR_MISSING_PACKAGE):
                sys.stderr.write(e.text + "\n")
            send_error(e.kind, e.text)
        except Exception:
            tb = traceback.format_exc()
            sys.stderr.write(tb)
            sys.stderr.flush()
            send_error(ERR_EXCEPTION, tb)
    for e in (w.envs.values() if w else []):
        try:
            e.close()
        except Exception:
            pass


if __name__ == "__main__":
    main()
