"""pgrl's Gymnasium bridge: runs N copies of one Gymnasium env in this process for pgrl.

pgrl starts it as `python -c <this file> ENV_ID KWARGS_JSON N [frames] [keys=JSON]` (or
with `--probe` as the only argument, which only checks that gymnasium imports) and talks
over stdin/stdout. With `frames` the envs are made with `render_mode="rgb_array"` (unless
KWARGS_JSON names a render_mode) and answer b"f". With `keys=["a", "b"]` a Dict
observation is cut down to those keys, flattened in that order.
Everything else this process or the env prints goes to stderr, never into the protocol.

Handshake: one line of JSON on stdout, then the binary loop below.
  {"ok": true, "obs_dim": N, "num_actions": A, "max_episode_steps": M or null,
   "reward_threshold": R or null, "gymnasium": VERSION}
  with a Box action space of D components (any shape, flattened in C order, floating
  dtype), "num_actions" is 0 and two more fields give its bounds, each the D float32
  values little-endian in hex (exact, infinities included):
   "action_low": HEX, "action_high": HEX
  with a MultiDiscrete action space, "num_actions" is 0 and "action_nvec" lists its
  component sizes (flattened in C order).
  {"ok": false, "kind": "no_gymnasium" | "unknown_id" | "make_failed" | "action_space"
   | "observation_space" | "observation_keys", "message": "...", "python": sys.executable}

Requests (little-endian): one command byte, a u64 and the u32 index of the env it is for
(13 bytes), then for b"a" a payload.
  b"b" + count    a batch: `count` requests follow; their replies are written together, in
                  order, once all are answered (the index is ignored)
  b"r" + seed     reset(seed=seed) -> b"k" + obs
                  (an env that refuses a seed >= 2**32, as numpy's legacy RandomState
                  does, gets seed % 2**32 instead: see reset())
  b"f"            render()         -> b"i" + u32 height + u32 width + height*width*3 bytes
                                      (the RGB frame, uint8, row by row; a float frame is
                                      taken as [0, 1] if no value is above 1, else as
                                      [0, 255])
  b"s" + action   step(action)     -> b"k" + obs + reward f64 + terminated u8 + truncated u8
                                      + mask (Discrete action spaces)
  b"a" + D + D float32 values      -> the same reply as b"s": step(array) with the values
                                      reshaped to the Box's shape, in its dtype (Box spaces;
                                      the values are not clipped here: the env does that)
  b"m" + K + K u32 values          -> the same reply: step(array) of the K choices (from 0;
                                      the space's start is added) in nvec's shape
                                      (MultiDiscrete spaces)
  A reset's reply b"k" + obs is followed by the mask too.
  obs is N float32 values: a Box observation flattened (C order), a Discrete one one-hot,
  any other space as gymnasium.spaces.flatten gives it (Dict keys in the space's order,
  Tuple entries in order, MultiBinary as 0/1, MultiDiscrete one-hot per component).
  mask is b"\x00" (the env gives none), or b"\x01" + u32 length L + L bytes 0/1: the
  state's allowed actions, from info["action_mask"] (Gymnasium's convention, Taxi's), else
  from the env's action_masks() method (sb3-contrib's), a tuple of per-component masks
  concatenated.
  An exception in the env (or a request that does not fit the action space, its payload
  read all the same) replies b"e" + u32 length + UTF-8 message; the env stays up.
EOF on stdin ends the process.
"""

import json
import os
import signal
import struct
import sys
import warnings

# Ctrl-C (and SIGTERM from `timeout` or systemd) reaches the whole process group: pgrl
# handles it by finishing the episode and checkpointing, which needs this child alive. The
# child's life is tied to its stdin instead: it exits when pgrl closes the pipe or dies.
signal.signal(signal.SIGINT, signal.SIG_IGN)
signal.signal(signal.SIGTERM, signal.SIG_IGN)
# `-c` puts the working directory first on sys.path: a stray gymnasium.py there must not
# shadow the real package, yet a user's own env module there must be found
# ("gymnasium": "my_module:MyEnv-v0"): the working directory goes last.
if sys.path and sys.path[0] in ("", os.getcwd()):
    sys.path.append(sys.path.pop(0))

# The protocol gets a private copy of stdout; fd 1 (print, C extensions) goes to stderr.
out = os.fdopen(os.dup(1), "wb")
os.dup2(2, 1)
sys.stdout = sys.stderr
# One line per warning (no source line), so that the last stderr line pgrl quotes says what.
warnings.formatwarning = lambda message, category, *_: f"{category.__name__}: {message}\n"
inp = sys.stdin.buffer


def handshake(**fields):
    out.write((json.dumps(fields) + "\n").encode())
    out.flush()


def fail(kind, message):
    handshake(ok=False, kind=kind, message=message, python=sys.executable)
    sys.exit(0)


def one_line(exc):
    text = " ".join(str(exc).split())[:1000]
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


try:
    import numpy as np
    import gymnasium as gym
    from gymnasium import spaces
except ImportError as e:
    fail("no_gymnasium", one_line(e))

if sys.argv[1:] == ["--probe"]:
    handshake(ok=True, gymnasium=gym.__version__)
    sys.exit(0)

if sys.argv[1:2] == ["--time"] and len(sys.argv) == 4:
    # `--time ENV_ID KWARGS_JSON`: the mean CPU time of one step of a throwaway copy, reset
    # with seed 0 and stepped with its action space's own seeded samples for up to 0.2 s of
    # wall time (500 steps at most), in this separate process: how pgrl chooses env.workers
    # when it is unset. CPU time, not wall time: on a busy machine the wall time of a step
    # counts the waits for a core too. No env of a run is touched.
    import time
    try:
        probe = gym.make(sys.argv[2], **json.loads(sys.argv[3]))
        probe.reset(seed=0)
        probe.action_space.seed(0)
        steps, start, cpu = 0, time.perf_counter(), time.process_time()
        while steps < 500 and time.perf_counter() - start < 0.2:
            *_, terminated, truncated, _ = probe.step(probe.action_space.sample())
            steps += 1
            if terminated or truncated:
                probe.reset()
        handshake(ok=True, step_us=(time.process_time() - cpu) / steps * 1e6)
    except Exception as e:
        fail("make_failed", one_line(e))
    sys.exit(0)

env_id, kwargs, copies = sys.argv[1], json.loads(sys.argv[2]), int(sys.argv[3])
flags = sys.argv[4:]
keys = next((json.loads(f[5:]) for f in flags if f.startswith("keys=")), None)
if "frames" in flags:
    kwargs.setdefault("render_mode", "rgb_array")
    # MuJoCo draws through GLFW unless MUJOCO_GL says otherwise, which needs a display:
    # without one, a headless backend (EGL, else OSMesa) that this machine has.
    if not any(os.environ.get(v) for v in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")):
        import ctypes.util
        headless = [gl for gl, lib in (("egl", "EGL"), ("osmesa", "OSMesa"))
                    if ctypes.util.find_library(lib)]
        os.environ["MUJOCO_GL"] = (headless or ["egl"])[0]
try:
    envs = [gym.make(env_id, **kwargs) for _ in range(copies)]
    env = envs[0]
except (gym.error.UnregisteredEnv, gym.error.DeprecatedEnv) as e:
    fail("unknown_id", one_line(e))
except Exception as e:
    fail("make_failed", one_line(e))

act, obs_space = env.action_space, env.observation_space
if isinstance(act, spaces.Discrete):
    act_start, act_dim, act_fields = int(act.start), 0, {"num_actions": int(act.n)}
elif (isinstance(act, spaces.Box) and np.issubdtype(act.dtype, np.floating)
      and int(np.prod(act.shape)) > 0):
    act_start, act_dim = 0, int(np.prod(act.shape))

    def hex32(bound):
        return np.asarray(bound, dtype="<f4").reshape(-1).tobytes().hex()

    act_fields = {"num_actions": 0, "action_low": hex32(act.low),
                  "action_high": hex32(act.high)}
elif isinstance(act, spaces.MultiDiscrete):
    act_start, act_dim = np.asarray(act.start).reshape(-1), 0
    act_fields = {"num_actions": 0, "action_nvec": [int(n) for n in act.nvec.reshape(-1)]}
else:
    fail("action_space", str(act))


def unflattenable(space, path):
    """The first subspace spaces.flatten cannot take, as "path (Space)", or None."""
    if isinstance(space, (spaces.Box, spaces.Discrete, spaces.MultiBinary,
                          spaces.MultiDiscrete)):
        return None
    if isinstance(space, spaces.Tuple):
        subs = [(f"{path}[{i}]", s) for i, s in enumerate(space.spaces)]
    elif isinstance(space, spaces.Dict):
        subs = [(f"{path}.{k}" if path else str(k), s) for k, s in space.spaces.items()]
    else:
        return f"{path or 'the observation'} ({type(space).__name__})"
    return next((bad for bad in (unflattenable(s, p) for p, s in subs) if bad), None)


if keys is not None:
    if not isinstance(obs_space, spaces.Dict):
        fail("observation_keys", f"the observation space {obs_space} is not a Dict")
    missing = [k for k in keys if k not in obs_space.spaces]
    if missing:
        fail("observation_keys", f"the observation has no key {missing[0]!r} (its keys: "
             + ", ".join(map(str, obs_space.spaces)) + ")")
    bad = next((b for b in (unflattenable(obs_space[k], k) for k in keys) if b), None)
    if bad:
        fail("observation_space", f"{bad} cannot be flattened")
    obs_dim = sum(int(spaces.flatdim(obs_space[k])) for k in keys)

    def encode(obs):
        return np.concatenate([np.asarray(spaces.flatten(obs_space[k], obs[k]), dtype="<f4")
                               .reshape(-1) for k in keys]).tobytes()

elif isinstance(obs_space, spaces.Box):
    obs_dim = int(np.prod(obs_space.shape))

    def encode(obs):
        return np.asarray(obs, dtype="<f4").tobytes()

elif isinstance(obs_space, spaces.Discrete):
    obs_dim, obs_start = int(obs_space.n), int(obs_space.start)

    def encode(obs):
        a = np.asarray(obs)
        if a.shape != () or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(
                f"observation {obs!r} is not one integer (observation space {obs_space})"
            )
        i = int(a) - obs_start
        if not 0 <= i < obs_dim:
            raise ValueError(f"observation {int(a)} is outside {obs_space}")
        v = np.zeros(obs_dim, dtype="<f4")
        v[i] = 1.0
        return v.tobytes()

else:
    bad = unflattenable(obs_space, "")
    if bad:
        hint = (": select the keys to keep with env.observation_keys"
                if isinstance(obs_space, spaces.Dict) else "")
        fail("observation_space", f"{bad} cannot be flattened{hint}")
    obs_dim = int(spaces.flatdim(obs_space))

    def encode(obs):
        return np.asarray(spaces.flatten(obs_space, obs), dtype="<f4").reshape(-1).tobytes()

def threshold(spec):
    """The registered reward_threshold as a finite float, else None."""
    try:
        value = float(spec.reward_threshold)
    except (AttributeError, TypeError, ValueError):
        return None
    return value if np.isfinite(value) else None


obs_bytes = 4 * obs_dim
request = struct.Struct("<cQI")
step_tail = struct.Struct("<dBB")
handshake(
    ok=True,
    obs_dim=obs_dim,
    **act_fields,
    max_episode_steps=env.spec.max_episode_steps if env.spec else None,
    reward_threshold=threshold(env.spec),
    gymnasium=gym.__version__,
)


def checked(obs):
    b = encode(obs)
    if len(b) != obs_bytes:
        raise ValueError(f"observation has {len(b) // 4} values, expected {obs_dim}")
    return b


# Set once an env here has refused a seed of 2**32 or more: every later reset gets the
# seed's low 32 bits at once (the same seed the refusal would lead to).
small_seeds = False


def masks_method(e):
    """The env's action_masks() (sb3-contrib's convention), through its wrappers, or None."""
    try:
        method = e.get_wrapper_attr("action_masks")
    except AttributeError:
        return None
    return method if callable(method) else None


methods = [masks_method(e) for e in envs]


def mask_bytes(index, info):
    """The state's action mask as the protocol sends it (see the top)."""
    mask = info.get("action_mask") if isinstance(info, dict) else None
    if mask is None and methods[index] is not None:
        mask = methods[index]()
    if mask is None:
        return b"\x00"
    if isinstance(mask, (tuple, list)):
        flat = np.concatenate([np.asarray(m).reshape(-1) for m in mask])
    else:
        flat = np.asarray(mask).reshape(-1)
    flat = (flat != 0).astype(np.uint8)
    return b"\x01" + struct.pack("<I", len(flat)) + flat.tobytes()


def reset(index, seed):
    """envs[index].reset(seed=seed)'s observation and info. An env that refuses a seed of 2**32 or
    more (numpy's legacy RandomState, which MinAtar seeds) gets its low 32 bits instead:
    every seed an env accepts reaches it unchanged, so no result of such an env moves. The
    copy that refused is made afresh first: a failed first reset leaves Gymnasium's
    PassiveEnvChecker half-set, and its first step would fail."""
    global small_seeds
    if small_seeds:
        seed &= 0xFFFFFFFF
    try:
        return envs[index].reset(seed=seed)
    except Exception:
        if seed < 1 << 32:
            raise
    try:
        envs[index].close()
    except Exception:
        pass
    envs[index] = gym.make(env_id, **kwargs)
    methods[index] = masks_method(envs[index])
    reply = envs[index].reset(seed=seed & 0xFFFFFFFF)
    small_seeds = True
    return reply


def rgb_frame(frame):
    """render()'s picture as height x width x 3 uint8: float frames in [0, 1] (no value
    above 1) or [0, 255] are scaled and rounded; anything else is refused in one line."""
    if frame is None:
        raise ValueError("render() gave None: the env draws no picture (make it with "
                         "render_mode=\"rgb_array\", which pgrl does unless kwargs name "
                         "another render_mode)")
    frame = np.asarray(frame)
    if np.issubdtype(frame.dtype, np.floating) and frame.ndim == 3:
        if not np.isfinite(frame).all():
            raise ValueError(f"render() gave a {frame.dtype} frame with non-finite values")
        scale = 255.0 if frame.size and frame.max() <= 1.0 else 1.0
        frame = np.clip(np.rint(frame * scale), 0, 255).astype(np.uint8)
    if (frame.ndim != 3 or frame.shape[2] not in (3, 4) or frame.dtype != np.uint8
            or not 0 < frame.shape[0] <= 4096 or not 0 < frame.shape[1] <= 4096):
        raise ValueError(
            f"render() gave {frame.dtype} {frame.shape}, not an RGB(A) picture: height x "
            f"width x 3 or 4 (each at most 4096) of uint8, or of floats in [0, 1] or "
            f"[0, 255]")
    return np.ascontiguousarray(frame[:, :, :3])


def read_request():
    """The next request (cmd, arg, index, payload), or None at the end of stdin."""
    msg = inp.read(request.size)
    if len(msg) < request.size:
        return None
    cmd, arg, index = request.unpack(msg)
    payload = None
    if cmd == b"a" or cmd == b"m":
        payload = inp.read(4 * arg) if arg <= 1 << 24 else b""
        if len(payload) < 4 * arg:
            return None
    return cmd, arg, index, payload


def answer(cmd, arg, index, payload):
    try:
        if index >= len(envs):
            raise ValueError(f"env {index} of {len(envs)}")
        env = envs[index]
        if cmd in (b"s", b"a", b"m"):
            multi = isinstance(act, spaces.MultiDiscrete)
            if cmd == b"s" and (act_dim or multi):
                raise ValueError(f"a discrete action {arg} for the action space {act}")
            if cmd == b"s":
                action = act_start + arg
            elif cmd == b"m":
                if not multi or arg != act.nvec.size:
                    raise ValueError(f"a multi-discrete action of {arg} values for the "
                                     f"action space {act}")
                choices = np.frombuffer(payload, dtype="<u4").astype(act.dtype)
                action = (choices + act_start).reshape(act.nvec.shape)
            elif not act_dim or arg != act_dim:
                raise ValueError(f"an action of {arg} values for the action space {act}")
            else:
                action = np.frombuffer(payload, dtype="<f4").reshape(act.shape)
                if action.dtype != act.dtype:
                    action = action.astype(act.dtype)
            obs, reward, terminated, truncated, info = env.step(action)
            tail = step_tail.pack(float(reward), bool(terminated), bool(truncated))
            return b"k" + checked(obs) + tail + mask_bytes(index, info)
        elif cmd == b"r":
            obs, info = reset(index, arg)
            return b"k" + checked(obs) + mask_bytes(index, info)
        elif cmd == b"f":
            frame = rgb_frame(env.render())
            return (b"i" + struct.pack("<II", frame.shape[0], frame.shape[1])
                    + frame.tobytes())
        else:
            raise ValueError(f"unknown command {cmd!r}")
    except Exception as e:
        text = one_line(e).encode()
        return b"e" + struct.pack("<I", len(text)) + text


while True:
    req = read_request()
    if req is None:
        break
    if req[0] == b"b":
        replies = []
        for _ in range(min(req[1], 1 << 20)):
            one = read_request()
            if one is None:
                sys.exit(0)
            replies.append(answer(*one))
        out.write(b"".join(replies))
    else:
        out.write(answer(*req))
    out.flush()
