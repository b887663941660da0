#!/usr/bin/env python3
"""Generate golden trajectory fixtures for pgrl from the real Gymnasium.

Drives Gymnasium's CartPole-v1, Acrobot-v1, MountainCar-v0, Pendulum-v1 and
MountainCarContinuous-v0 (the pinned versions in scripts/requirements.txt) and
writes

    tests/fixtures/cartpole.json
    tests/fixtures/acrobot.json
    tests/fixtures/numpy_f32_trig.json   (auxiliary, see below)
    tests/fixtures/mountaincar.json
    tests/fixtures/pendulum.json
    tests/fixtures/mountaincar_continuous.json

relative to the repository root (computed from this file's location).

How to run (from the repository root):

    python -m venv .venv && .venv/bin/pip install -r scripts/requirements.txt \
        && .venv/bin/python scripts/make_fixtures.py

(any venv location works, e.g. /tmp/fixvenv instead of .venv). Naming envs
writes only theirs, e.g. `scripts/make_fixtures.py mountaincar` (`acrobot`
also writes numpy_f32_trig.json).

Everything is deterministic: environment resets use fixed seeds, actions and
random states come from numpy Generators with fixed seeds. Re-running with the
same pinned versions on the same kind of machine reproduces the files byte for
byte.

File format (cartpole.json / acrobot.json / mountaincar.json):

    {
      "gymnasium_version": "1.4.0",
      "numpy_version": "...",
      "env_id": "CartPole-v1" | "Acrobot-v1" | "MountainCar-v0",
      "max_episode_steps": 500 (200 for MountainCar-v0),
      "episodes": [
        {"description": str,
         "initial_state": [f64...],        # env.unwrapped.state after reset / after setting it
         "initial_observation": [float...],
         "steps": [{"action": int, "state": [f64...], "observation": [float...],
                    "reward": float, "terminated": bool, "truncated": bool}]}
      ],
      "one_step": [
        {"state": [f64...], "action": int, "next_state": [f64...],
         "observation": [float...], "reward": float, "terminated": bool}
      ]
    }

mountaincar.json also has

      "goal_velocity_episodes": {"goal_velocity": 0.05, "episodes": [...]}

(episodes as above, from gymnasium.make("MountainCar-v0", goal_velocity=0.05)).

pendulum.json and mountaincar_continuous.json (Box(1,) action spaces) have the
same format with "action" a list of one float: the float32 action, widened
exactly (env.step gets np.array([a], dtype=np.float32)). pendulum.json also has
"g_episodes": {"g": 9.81, "episodes": [...]}, mountaincar_continuous.json
"goal_velocity_episodes" as mountaincar.json. Their one_step entries start from
float64 states, except MountainCarContinuous's, whose "state_dtype" ("float32",
as after a step, or "float64", as after reset) says which array was set.
MountainCarContinuous episodes from set states start from float64 states, as
after reset. Actions outside the box (+-3, the bounds and one float32 ulp either
side, +-1e30) are included: Pendulum clips with np.clip, MountainCarContinuous
with min/max (a clipped force is then a Python float) and charges the unclipped
action.

Episodes are produced through gymnasium.make(...) (so with the TimeLimit
wrapper, 500 steps; 200 for MountainCar-v0); one_step entries call
env.unwrapped.step directly.
All floats are Python floats serialised with repr (json.dumps), i.e. the exact
float64 value round-trips. Observations are float32 in Gymnasium; they are
widened exactly to float64.

Notes for consumers:
* CartPole reset() draws a float64 state (not cast to float32); the
  observation is that state cast to float32.
* Acrobot reset() casts the drawn state to float32 and stores the float32
  array as env.state. The reset observation is therefore computed with
  numpy's *float32* cos/sin (numpy's own SIMD Cody-Waite + polynomial
  implementation on AVX2/FMA3 machines), which is not bit-identical to
  libm cosf/sinf nor to (cos(f64) as f32) in a small fraction of cases.
  numpy_f32_trig.json records numpy's float32 cos/sin on sample inputs in
  the reset range so that a port of that algorithm can be checked. All
  states after a step are float64 and observations after a step are
  float32(cos/sin computed in float64), which matches libm.
* Acrobot's _dsdt uses `**2` on numpy float64 scalars, which calls C pow(),
  and glibc pow(x, 2.0) differs from x*x in ~0.1% of inputs.
* Pendulum's state is float64 but the clipped action is a float32 scalar:
  `3.0 * u` and `0.001 * (u**2)` are float32 (NEP 50), `u**2` is C powf.
* MountainCarContinuous's state is float64 after reset and float32 after a
  step: then float32 op Python float is float32, comparisons included
  (`position >= 0.45` compares against float32(0.45)).
* MountainCar reset() draws a float64 position (velocity 0) and keeps it
  float64; the observation is the state cast to float32. step() uses
  math.cos (C cos) on float64 and np.clip; at the left wall the velocity
  becomes the Python int 0 (recorded as 0.0).
"""

import json
import math
import os
import sys
import warnings

import numpy as np

import gymnasium as gym
from gymnasium.envs.classic_control import acrobot as acrobot_mod

warnings.filterwarnings("ignore")
gym.logger.min_level = 50  # silence gymnasium's logger (step after terminated etc.)

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIXTURE_DIR = os.path.join(REPO_ROOT, "tests", "fixtures")

MAX_EPISODE_STEPS = 500


# ----------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------
def f64list(a):
    """float64 list from a state array (float32 or float64), exact."""
    return [float(v) for v in np.asarray(a).tolist()]


def obslist(obs):
    """Observation (np.float32 array) -> list of exact Python floats."""
    obs = np.asarray(obs)
    assert obs.dtype == np.float32, obs.dtype
    return [float(v) for v in obs]


def check_finite(xs):
    for v in xs:
        assert math.isfinite(v), xs


# ----------------------------------------------------------------------------
# episode runner (through the TimeLimit-wrapped env)
# ----------------------------------------------------------------------------
def run_episode(env, description, seed, policy, initial_state=None,
                initial_obs_fn=None, extra_after_done=0, extra_after_trunc=0,
                max_len=10_000, post_policy=None, box=False, state_dtype=np.float64):
    """Run one episode.

    policy(step_index, unwrapped_state) -> action (int; with box=True a float, made
    float32 and sent as a Box(1,) action, recorded as a list of one float)
    Stops when terminated or truncated, then continues extra_after_done more
    steps if it was terminated (or extra_after_trunc if truncated), using
    post_policy (if given) instead of policy for those extra steps. A set
    initial_state is stored with state_dtype.
    """
    obs, _ = env.reset(seed=seed)
    if initial_state is not None:
        env.unwrapped.state = np.array(initial_state, dtype=state_dtype)
        obs = initial_obs_fn(env)
    init_state = f64list(env.unwrapped.state)
    init_obs = obslist(obs)
    steps = []
    done_at = None
    extra = 0
    i = 0
    while i < max_len:
        pol = post_policy if (done_at is not None and post_policy is not None) else policy
        a = pol(i, np.array(env.unwrapped.state, dtype=np.float64))
        if box:
            a = F32(a)
            obs, reward, terminated, truncated, _ = env.step(np.array([a], dtype=np.float32))
            recorded = [float(a)]
        else:
            a = int(a)
            obs, reward, terminated, truncated, _ = env.step(a)
            recorded = a
        st = f64list(env.unwrapped.state)
        check_finite(st)
        steps.append({
            "action": recorded,
            "state": st,
            "observation": obslist(obs),
            "reward": float(reward),
            "terminated": bool(terminated),
            "truncated": bool(truncated),
        })
        i += 1
        if done_at is None and (terminated or truncated):
            done_at = i
            extra = extra_after_done if terminated else extra_after_trunc
        if done_at is not None and i >= done_at + extra:
            break
    first_term = next((j for j, x in enumerate(steps) if x["terminated"]), None)
    first_trunc = next((j for j, x in enumerate(steps) if x["truncated"]), None)
    outcome = [f"{len(steps)} steps"]
    if first_term is not None:
        outcome.append(f"first terminated at step {first_term + 1}")
        n_back = sum(1 for j in range(first_term + 1, len(steps))
                     if not steps[j]["terminated"] and steps[j - 1]["terminated"])
        if n_back:
            outcome.append(f"back to non-terminal {n_back} time(s) after that")
    if first_trunc is not None:
        outcome.append(f"truncated from step {first_trunc + 1}")
    return {
        "description": description + " [" + "; ".join(outcome) + "]",
        "initial_state": init_state,
        "initial_observation": init_obs,
        "steps": steps,
    }


def random_policy(seed, n_actions):
    rng = np.random.default_rng(seed)
    return lambda i, s: int(rng.integers(0, n_actions))


def scripted_policy(actions, then=None):
    """Fixed action list; after it, `then` policy (or repeat last)."""
    def pol(i, s):
        if i < len(actions):
            return actions[i]
        if then is not None:
            return then(i, s)
        return actions[-1]
    return pol


# ----------------------------------------------------------------------------
# CartPole
# ----------------------------------------------------------------------------
CP_THETA = 12 * 2 * math.pi / 360  # same expression as gymnasium
CP_X = 2.4


def cp_obs_from_state(env):
    return np.array(env.unwrapped.state, dtype=np.float32)


def cp_balance(i, s):
    x, x_dot, theta, theta_dot = s
    return 1 if theta + 0.3 * theta_dot + 0.05 * x + 0.2 * x_dot > 0 else 0


def make_cartpole():
    env = gym.make("CartPole-v1")
    assert env.spec.max_episode_steps == MAX_EPISODE_STEPS
    episodes = []

    # 1) random actions from reset(seed=k)
    for k in range(15):
        episodes.append(run_episode(
            env, f"reset seed {k}, uniformly random actions (rng seed {1000 + k}) until done",
            k, random_policy(1000 + k, 2)))

    # 2) balancing controller, truncated at 500 (two with 3 extra steps)
    for j, k in enumerate(range(100, 108)):
        extra = 3 if j in (0, 1) else 0
        d = f"reset seed {k}, balancing controller, truncated at step 500"
        if extra:
            d += f", then {extra} extra steps after truncation"
        episodes.append(run_episode(env, d, k, cp_balance, extra_after_trunc=extra))

    # 3) stepping after termination
    for k, extra in [(20, 10), (21, 20), (22, 30)]:
        episodes.append(run_episode(
            env, f"reset seed {k}, random actions (rng seed {2000 + k}), then {extra} more random steps after termination",
            k, random_policy(2000 + k, 2), extra_after_done=extra))
    episodes.append(run_episode(
        env, "set state [2.395, 0.3, 0, 0], push left (action 0) for 40 steps: "
             "terminated (x>2.4), comes back inside (reward 1, terminated False), then terminated again on theta",
        30, lambda i, s: 0, initial_state=[2.395, 0.3, 0.0, 0.0],
        initial_obs_fn=cp_obs_from_state, extra_after_done=39))
    # back and forth across the right edge: right, left x5, right x6, left...
    episodes.append(run_episode(
        env, "set state [2.395, 0.3, 0, 0], actions 0,0,0,1,1,1 repeated for 40 steps: back and forth "
             "across x=2.4, terminated -> not terminated -> terminated several times",
        31, scripted_policy(([0, 0, 0, 1, 1, 1] * 7)[:40]),
        initial_state=[2.395, 0.3, 0.0, 0.0], initial_obs_fn=cp_obs_from_state,
        extra_after_done=39))
    episodes.append(run_episode(
        env, "set state [-2.39, -0.4, 0.05, 0.1], random actions (rng seed 3032) then 25 steps after termination",
        32, random_policy(3032, 2), initial_state=[-2.39, -0.4, 0.05, 0.1],
        initial_obs_fn=cp_obs_from_state, extra_after_done=25))

    # 4) set states near the thresholds
    near = [
        ([2.39, 0.5, 0.0, 0.0], "x near +2.4 moving right"),
        ([-2.39, -0.5, 0.0, 0.0], "x near -2.4 moving left"),
        ([0.0, 0.0, 0.2094, 0.1], "theta near +threshold rotating away"),
        ([0.0, 0.0, -0.2094, -0.1], "theta near -threshold rotating away"),
        ([0.1, 0.0, 0.2, 0.0], "theta 0.2, controller"),
        ([2.3, 0.0, 0.0, 0.0], "x 2.3 at rest, controller"),
        ([0.0, 0.0, CP_THETA, 0.0], "theta exactly at threshold, at rest"),
        ([CP_X, 0.0, 0.0, 0.0], "x exactly 2.4 at rest"),
    ]
    for n, (st, what) in enumerate(near):
        pol = cp_balance if "controller" in what else random_policy(4000 + n, 2)
        episodes.append(run_episode(
            env, f"set state {st} ({what}), " +
                 ("balancing controller" if pol is cp_balance else f"random actions (rng seed {4000 + n})") +
                 ", until done (5 extra steps if terminated)",
            40 + n, pol, initial_state=st, initial_obs_fn=cp_obs_from_state,
            extra_after_done=5))

    # one_step list (unwrapped)
    u = gym.make("CartPole-v1").unwrapped
    rng = np.random.default_rng(12345)
    one = []

    def do_one(state, action):
        u.reset(seed=0)
        state = np.array(state, dtype=np.float64)
        u.state = state.copy()
        obs, reward, terminated, truncated, _ = u.step(int(action))
        assert truncated is False
        one.append({
            "state": f64list(state),
            "action": int(action),
            "next_state": f64list(u.state),
            "observation": obslist(obs),
            "reward": float(reward),
            "terminated": bool(terminated),
        })

    for _ in range(1900):
        s = [rng.uniform(-2.4, 2.4), rng.uniform(-3, 3),
             rng.uniform(-0.25, 0.25), rng.uniform(-3.5, 3.5)]
        do_one(s, rng.integers(0, 2))
    # exact thresholds: with x_dot = 0 the next x equals x exactly, with
    # theta_dot = 0 the next theta equals theta exactly.
    xs = []
    for xv in (CP_X, -CP_X):
        xs += [xv, float(np.nextafter(xv, np.inf)), float(np.nextafter(xv, -np.inf))]
    ths = []
    for tv in (CP_THETA, -CP_THETA):
        ths += [tv, float(np.nextafter(tv, np.inf)), float(np.nextafter(tv, -np.inf))]
    for xv in xs:
        for a in (0, 1):
            do_one([xv, 0.0, float(rng.uniform(-0.1, 0.1)), float(rng.uniform(-1, 1))], a)
            do_one([xv, 0.0, 0.0, 0.0], a)
    for tv in ths:
        for a in (0, 1):
            do_one([float(rng.uniform(-1, 1)), float(rng.uniform(-1, 1)), tv, 0.0], a)
            do_one([0.0, 0.0, tv, 0.0], a)
    for xv in xs:
        for tv in ths:
            do_one([xv, 0.0, tv, 0.0], int(rng.integers(0, 2)))
    # crossing the threshold from inside by one step
    for _ in range(20):
        do_one([2.39, rng.uniform(0.0, 1.0), rng.uniform(-0.2, 0.2), rng.uniform(-1, 1)],
               rng.integers(0, 2))
        do_one([rng.uniform(-1, 1), rng.uniform(-1, 1), 0.205, rng.uniform(0.0, 0.5)],
               rng.integers(0, 2))

    return {
        "gymnasium_version": gym.__version__,
        "numpy_version": np.__version__,
        "env_id": "CartPole-v1",
        "max_episode_steps": MAX_EPISODE_STEPS,
        "episodes": episodes,
        "one_step": one,
    }


# ----------------------------------------------------------------------------
# Acrobot
# ----------------------------------------------------------------------------
PI = math.pi
MAX_VEL_1 = 4 * PI
MAX_VEL_2 = 9 * PI


def ac_obs_from_state(env):
    return env.unwrapped._get_ob()


def ac_pump_d2(i, s):
    return 2 if s[3] > 0 else 0


def ac_pump_d1neg(i, s):
    return 0 if s[2] > 0 else 2


def ac_pump_sum(i, s):
    return 2 if s[2] + s[3] > 0 else 0


def make_acrobot():
    env = gym.make("Acrobot-v1")
    assert env.spec.max_episode_steps == MAX_EPISODE_STEPS
    episodes = []

    # 1) random actions from reset(seed=k)
    for k in range(10):
        episodes.append(run_episode(
            env, f"reset seed {k} (float32-cast reset state), uniformly random actions (rng seed {5000 + k}) until done",
            k, random_policy(5000 + k, 3)))

    # 2) energy pumping until termination, then 5-20 extra steps
    pumps = [("action = 2 if dtheta2 > 0 else 0", ac_pump_d2, list(range(200, 206))),
             ("action = 0 if dtheta1 > 0 else 2", ac_pump_d1neg, list(range(210, 213))),
             ("action = 2 if dtheta1 + dtheta2 > 0 else 0", ac_pump_sum, [200, 202, 203])]
    n = 0
    for what, pol, seeds in pumps:
        for k in seeds:
            extra = 5 + (n * 7) % 16
            n += 1
            ep = run_episode(env, (f"reset seed {k}, energy pumping ({what}) until termination, "
                                   f"then {extra} random actions (rng seed {6000 + k}) after termination"),
                             k, pol, extra_after_done=extra, post_policy=random_policy(6000 + k, 3))
            assert any(x["terminated"] for x in ep["steps"]), ep["description"]
            episodes.append(ep)

    # 3) set states with big velocities (clipping) / angles near +-pi (wrapping)
    sets = [
        [PI - 0.01, -PI + 0.02, 12.0, 27.0],
        [-PI + 0.01, PI - 0.01, -12.3, -27.5],
        [3.0, -3.0, 4 * PI, 9 * PI],
        [-3.1, 3.1, -4 * PI, -9 * PI],
        [0.5, 2.5, 14.0, 30.0],
        [PI, -PI, 10.0, -25.0],
        [-PI, PI, -11.0, 26.0],
        [2.0, 1.0, 20.0, 40.0],
        [3.0, 0.1, -13.0, -29.0],
        [0.0, -PI, -12.6, 29.0],
    ]
    for n, st in enumerate(sets):
        ep = run_episode(env, "", 300 + n, random_policy(7000 + n, 3), initial_state=st,
                         initial_obs_fn=ac_obs_from_state, extra_after_done=10, max_len=60)
        clip = sum(1 for s in ep["steps"]
                   if abs(s["state"][2]) == MAX_VEL_1 or abs(s["state"][3]) == MAX_VEL_2)
        ev = count_acrobot_events(ep)
        assert clip > 0, st
        ep["description"] = (f"set state {st}, random actions (rng seed {7000 + n}), at most 60 steps "
                             f"(10 after termination); velocity clipping in {clip} recorded states "
                             f"(|dtheta1|==4pi or |dtheta2|==9pi), angle wrapping in {ev['wrap']} steps"
                             + ep["description"])
        episodes.append(ep)

    # one_step list (unwrapped)
    u = gym.make("Acrobot-v1").unwrapped
    rng = np.random.default_rng(54321)
    one = []

    def do_one(state, action):
        u.reset(seed=0)
        state = np.array(state, dtype=np.float64)
        u.state = state.copy()
        obs, reward, terminated, truncated, _ = u.step(int(action))
        assert truncated is False
        one.append({
            "state": f64list(state),
            "action": int(action),
            "next_state": f64list(u.state),
            "observation": obslist(obs),
            "reward": float(reward),
            "terminated": bool(terminated),
        })

    for _ in range(2600):
        s = [rng.uniform(-PI, PI), rng.uniform(-PI, PI),
             rng.uniform(-MAX_VEL_1, MAX_VEL_1), rng.uniform(-MAX_VEL_2, MAX_VEL_2)]
        do_one(s, rng.integers(0, 3))
    # edge cases: angles exactly +-pi (and one ulp around), velocities at / beyond clip limits
    angs = [PI, -PI, float(np.nextafter(PI, np.inf)), float(np.nextafter(-PI, -np.inf)),
            float(np.nextafter(PI, 0)), float(np.nextafter(-PI, 0)), 0.0]
    v1s = [MAX_VEL_1, -MAX_VEL_1, float(np.nextafter(MAX_VEL_1, 0)), 1.5 * MAX_VEL_1,
           -1.5 * MAX_VEL_1, 0.0]
    v2s = [MAX_VEL_2, -MAX_VEL_2, float(np.nextafter(-MAX_VEL_2, 0)), 1.2 * MAX_VEL_2,
           -1.2 * MAX_VEL_2, 0.0]
    for _ in range(320):
        s = [angs[rng.integers(len(angs))], angs[rng.integers(len(angs))],
             v1s[rng.integers(len(v1s))], v2s[rng.integers(len(v2s))]]
        # mix in some random components
        for j in range(4):
            if rng.random() < 0.25:
                s[j] = float(rng.uniform(-PI, PI)) if j < 2 else float(
                    rng.uniform(-MAX_VEL_1, MAX_VEL_1) if j == 2 else rng.uniform(-MAX_VEL_2, MAX_VEL_2))
        do_one(s, rng.integers(0, 3))
    # near the goal (termination boundary): theta1 ~ pi, theta2 ~ 0 etc
    for _ in range(100):
        s = [rng.uniform(2.0, PI) * (1 if rng.random() < 0.5 else -1),
             rng.uniform(-1.0, 1.0), rng.uniform(-2, 2), rng.uniform(-2, 2)]
        do_one(s, rng.integers(0, 3))

    return {
        "gymnasium_version": gym.__version__,
        "numpy_version": np.__version__,
        "env_id": "Acrobot-v1",
        "max_episode_steps": MAX_EPISODE_STEPS,
        "episodes": episodes,
        "one_step": one,
    }


def acrobot_raw_step(state, action):
    """Gymnasium's own rk4 + _dsdt, before wrap/clip (for event counting)."""
    e = acrobot_mod.AcrobotEnv()
    torque = e.AVAIL_TORQUE[action]
    s_aug = np.append(np.asarray(state), torque)
    return acrobot_mod.rk4(e._dsdt, s_aug, [0, e.dt])


def count_acrobot_events(ep):
    ev = {"wrap": 0, "multi_wrap": 0, "clip1": 0, "clip2": 0}
    # (after reset gymnasium's state is float32, but np.append(state, torque)
    # promotes it to float64 exactly, so float64 here is equivalent)
    prev = np.array(ep["initial_state"], dtype=np.float64)
    for s in ep["steps"]:
        raw = acrobot_raw_step(prev, s["action"])
        for j in (0, 1):
            if raw[j] > PI or raw[j] < -PI:
                ev["wrap"] += 1
                if raw[j] > 3 * PI or raw[j] < -3 * PI:
                    ev["multi_wrap"] += 1
        if abs(raw[2]) > MAX_VEL_1:
            ev["clip1"] += 1
        if abs(raw[3]) > MAX_VEL_2:
            ev["clip2"] += 1
        prev = np.array(s["state"], dtype=np.float64)
    return ev


# ----------------------------------------------------------------------------
# MountainCar
# ----------------------------------------------------------------------------
MC_MAX_EPISODE_STEPS = 200
MC_MIN_POSITION = -1.2
MC_MAX_POSITION = 0.6
MC_MAX_SPEED = 0.07
MC_GOAL_POSITION = 0.5


def mc_obs_from_state(env):
    return np.array(env.unwrapped.state, dtype=np.float32)


def mc_pump(i, s):
    """Push in the direction of the velocity: reaches the flag in ~120 steps."""
    return 2 if s[1] >= 0 else 0


def mc_pump_left(i, s):
    """Push left while moving left, coast otherwise: hits the left wall, never the flag."""
    return 0 if s[1] < 0 else 1


def mc_raw_step(state, action):
    """MountainCarEnv.step's arithmetic before the clips (for event counting)."""
    position, velocity = (float(v) for v in state)
    velocity += (action - 1) * 0.001 + math.cos(3 * position) * (-0.0025)
    raw_v = velocity
    velocity = float(np.clip(velocity, -MC_MAX_SPEED, MC_MAX_SPEED))
    raw_p = position + velocity
    return raw_p, raw_v


def count_mc_events(ep):
    ev = {"wall": 0, "velocity_clip": 0, "right_clip": 0}
    prev = ep["initial_state"]
    for s in ep["steps"]:
        raw_p, raw_v = mc_raw_step(prev, s["action"])
        if raw_p < MC_MIN_POSITION:
            ev["wall"] += 1
        if raw_p > MC_MAX_POSITION:
            ev["right_clip"] += 1
        if abs(raw_v) > MC_MAX_SPEED:
            ev["velocity_clip"] += 1
        prev = s["state"]
    return ev


def mc_describe(ep):
    ev = count_mc_events(ep)
    notes = []
    if ev["wall"]:
        notes.append(f"left wall hit {ev['wall']} time(s): position clipped to -1.2, velocity set to 0")
    if ev["velocity_clip"]:
        notes.append(f"velocity clipped {ev['velocity_clip']} time(s)")
    if ev["right_clip"]:
        notes.append(f"position clipped to 0.6 {ev['right_clip']} time(s)")
    if notes:
        ep["description"] += " (" + "; ".join(notes) + ")"
    return ep


def mc_episodes(env, goal_velocity=None):
    """The episodes of mountaincar.json (with goal_velocity: a few of them, for that variant)."""
    episodes = []
    tag = "" if goal_velocity is None else f"goal_velocity={goal_velocity}, "
    if goal_velocity is None:
        # 1) random actions from reset(seed=k): truncated at 200
        for k in range(8):
            episodes.append(run_episode(
                env, f"reset seed {k}, uniformly random actions (rng seed {8000 + k}) until done",
                k, random_policy(8000 + k, 3)))
        # 2) doing nothing: the car rocks in the valley until truncation, then 3 more steps
        episodes.append(run_episode(
            env, "reset seed 50, action 1 (no push) throughout, 3 extra steps after truncation",
            50, lambda i, s: 1, extra_after_trunc=3))
        # 3) pushing left only while moving left: the car hits the left wall, truncated
        for k in range(60, 64):
            episodes.append(run_episode(
                env, "reset seed %d, push left while moving left, else no push (action 0 if "
                     "velocity < 0 else 1), until truncation" % k,
                k, mc_pump_left))
    # 4) energy pumping: reaches the flag (terminated), then random steps after it
    seeds = range(100, 110) if goal_velocity is None else range(120, 124)
    for n, k in enumerate(seeds):
        extra = 3 + (n * 5) % 13
        ep = run_episode(
            env, f"{tag}reset seed {k}, energy pumping (action 2 if velocity >= 0 else 0) until "
                 f"done, then {extra} random actions (rng seed {8100 + k}) after termination",
            k, mc_pump, extra_after_done=extra, post_policy=random_policy(8100 + k, 3))
        episodes.append(ep)
    # 5) set states: at / near the walls, the flag and the speed limits
    sets = [
        ([-1.19, -0.06], "near the left wall moving left", random_policy(8200, 3)),
        ([-1.2, -0.07], "at the left wall, full speed left", lambda i, s: 0),
        ([-1.2, 0.0], "at the left wall at rest", mc_pump),
        ([-1.15, -0.07], "approaching the left wall at full speed", mc_pump_left),
        ([0.49, 0.02], "just below the flag moving right", random_policy(8204, 3)),
        ([0.5, 0.0], "exactly at the flag at rest", random_policy(8205, 3)),
        ([0.49, -0.001], "just below the flag moving left", lambda i, s: 0),
        ([0.58, 0.07], "near the right end at full speed", lambda i, s: 2),
        ([-0.5, 0.07], "valley floor at full speed right", lambda i, s: 2),
        ([-0.3, -0.07], "full speed left", lambda i, s: 0),
        ([0.45, 0.069], "near the flag at nearly full speed", mc_pump),
        ([-0.9, 0.0], "left slope at rest", mc_pump),
    ]
    for n, (st, what, pol) in enumerate(sets):
        ep = run_episode(
            env, f"{tag}set state {st} ({what}), until done (5 extra steps if terminated)",
            400 + n, pol, initial_state=st, initial_obs_fn=mc_obs_from_state,
            extra_after_done=5)
        episodes.append(ep)
    return [mc_describe(ep) for ep in episodes]


def make_mountaincar():
    env = gym.make("MountainCar-v0")
    assert env.spec.max_episode_steps == MC_MAX_EPISODE_STEPS
    assert env.spec.reward_threshold == -110.0
    episodes = mc_episodes(env)
    gv = 0.05
    gv_episodes = mc_episodes(gym.make("MountainCar-v0", goal_velocity=gv), goal_velocity=gv)

    # one_step list (unwrapped)
    u = gym.make("MountainCar-v0").unwrapped
    rng = np.random.default_rng(24680)
    one = []

    def do_one(state, action):
        u.reset(seed=0)
        state = np.array(state, dtype=np.float64)
        u.state = state.copy()
        obs, reward, terminated, truncated, _ = u.step(int(action))
        assert truncated is False
        one.append({
            "state": f64list(state),
            "action": int(action),
            "next_state": f64list(u.state),
            "observation": obslist(obs),
            "reward": float(reward),
            "terminated": bool(terminated),
        })

    for _ in range(2000):
        s = [rng.uniform(MC_MIN_POSITION, MC_MAX_POSITION), rng.uniform(-MC_MAX_SPEED, MC_MAX_SPEED)]
        do_one(s, rng.integers(0, 3))
    # the walls, the flag and the speed limits, exactly and one ulp around
    def around(v):
        return [v, float(np.nextafter(v, np.inf)), float(np.nextafter(v, -np.inf))]
    poss = (around(MC_MIN_POSITION) + around(MC_MAX_POSITION) + around(MC_GOAL_POSITION)
            + [-1.19, 0.49, 0.0, -0.5235987755982988])
    vels = around(MC_MAX_SPEED) + around(-MC_MAX_SPEED) + [0.0, -0.0, 5e-324, -5e-324, 0.001,
                                                           -0.001, 0.01, -0.01]
    for p in poss:
        for v in vels:
            for a in (0, 1, 2):
                do_one([p, v], a)
    # one step away from the flag or the left wall
    for _ in range(200):
        v = float(rng.uniform(-MC_MAX_SPEED, MC_MAX_SPEED))
        p = float(rng.choice([MC_MIN_POSITION, MC_GOAL_POSITION])) - v
        do_one([p, v], rng.integers(0, 3))

    return {
        "gymnasium_version": gym.__version__,
        "numpy_version": np.__version__,
        "env_id": "MountainCar-v0",
        "max_episode_steps": MC_MAX_EPISODE_STEPS,
        "episodes": episodes,
        "one_step": one,
        "goal_velocity_episodes": {"goal_velocity": gv, "episodes": gv_episodes},
    }


def mountaincar_checks(data):
    ev = {"wall": 0, "velocity_clip": 0, "right_clip": 0}
    for e in data["episodes"] + data["goal_velocity_episodes"]["episodes"]:
        for k, v in count_mc_events(e).items():
            ev[k] += v
        for x in e["steps"]:
            assert x["reward"] == -1.0
    terminated = [e for e in data["episodes"] if any(x["terminated"] for x in e["steps"])]
    truncated = [e for e in data["episodes"] if any(x["truncated"] for x in e["steps"])]
    walls = [e for e in data["episodes"] if count_mc_events(e)["wall"]]
    os_ev = {"wall": 0, "velocity_clip": 0, "right_clip": 0, "terminated": 0}
    for o in data["one_step"]:
        raw_p, raw_v = mc_raw_step(o["state"], o["action"])
        os_ev["wall"] += int(raw_p < MC_MIN_POSITION)
        os_ev["right_clip"] += int(raw_p > MC_MAX_POSITION)
        os_ev["velocity_clip"] += int(abs(raw_v) > MC_MAX_SPEED)
        os_ev["terminated"] += int(o["terminated"])
        p, v = o["next_state"]
        assert o["terminated"] == (p >= MC_GOAL_POSITION and v >= 0)
        assert o["reward"] == -1.0
    return {"episodes_terminated": len(terminated), "episodes_truncated": len(truncated),
            "episodes_hitting_the_left_wall": len(walls),
            "episode_wall_events": ev["wall"], "episode_velocity_clips": ev["velocity_clip"],
            "episode_right_clips": ev["right_clip"],
            "goal_velocity_episodes": len(data["goal_velocity_episodes"]["episodes"]),
            **{f"one_step_{k}": v for k, v in os_ev.items()}}


# ----------------------------------------------------------------------------
# box-action envs: Pendulum-v1 and MountainCarContinuous-v0
# ----------------------------------------------------------------------------
F32 = np.float32


def f32_up(x):
    return F32(np.nextafter(F32(x), F32(np.inf)))


def f32_down(x):
    return F32(np.nextafter(F32(x), F32(-np.inf)))


def run_box_episode(env, description, seed, policy, obs_fn=None, **kw):
    """run_episode for a Box(1,) action space (policy(i, state) -> a float)."""
    return run_episode(env, description, seed, policy, initial_obs_fn=obs_fn, box=True, **kw)


def box_random(seed, low, high):
    rng = np.random.default_rng(seed)
    return lambda i, s: F32(rng.uniform(low, high))


def box_cycle(actions):
    return lambda i, s: actions[i % len(actions)]


# Pendulum -------------------------------------------------------------------
PD_MAX_EPISODE_STEPS = 200
# actions at and around the clipping boundary (float32), and outside the box
PD_EDGE_ACTIONS = [F32(3.0), F32(-3.0), F32(2.5), F32(-2.5), F32(2.0), F32(-2.0), f32_up(2.0),
                   f32_down(-2.0), f32_down(2.0), f32_up(-2.0), F32(0.0), F32(-0.0), F32(1e30),
                   F32(-1e30), F32(0.1), F32(-1.7)]


def pd_obs_from_state(env):
    return env.unwrapped._get_obs()


def pd_pump(i, s):
    return 2.0 if s[1] >= 0 else -2.0


def pendulum_episodes(env, g=None):
    tag = "" if g is None else f"g={g}, "
    episodes = []
    if g is None:
        for k in range(5):
            episodes.append(run_box_episode(
                env, f"reset seed {k}, uniformly random float32 actions in [-2, 2] (rng seed {9000 + k})",
                k, box_random(9000 + k, -2.0, 2.0), extra_after_trunc=3 if k == 0 else 0))
        for k in range(5, 8):
            episodes.append(run_box_episode(
                env, f"reset seed {k}, uniformly random float32 actions in [-4, 4] (rng seed {9000 + k}): "
                     "about half clipped", k, box_random(9000 + k, -4.0, 4.0)))
        episodes.append(run_box_episode(
            env, "reset seed 8, actions cycling through the clipping edges "
                 "(+-3, +-2.5, +-2, one float32 ulp beyond and inside +-2, +-0, +-1e30, 0.1, -1.7)",
            8, box_cycle(PD_EDGE_ACTIONS)))
    seeds = (20, 21) if g is None else (30,)
    for k in seeds:
        episodes.append(run_box_episode(
            env, f"{tag}reset seed {k}, energy pumping (2 if thetadot >= 0 else -2): swings up and "
                 "spins at the speed limit 8", k, pd_pump))
    sets = [
        ([np.pi, 0.0], "hanging down exactly at pi, at rest", box_cycle(PD_EDGE_ACTIONS)),
        ([-np.pi, 0.0], "exactly at -pi, at rest", pd_pump),
        ([float(np.nextafter(np.pi, 0)), 8.0], "just below pi at the speed limit", lambda i, s: 2.0),
        ([float(np.nextafter(-np.pi, 0)), -8.0], "just above -pi at -8", lambda i, s: -2.0),
        ([3.1, 7.99], "near pi near the speed limit", box_random(9100, -3.0, 3.0)),
        ([25.0, -6.0], "theta far outside [-pi, pi]", box_random(9101, -2.0, 2.0)),
        ([0.0, 0.0], "upright at rest", lambda i, s: 0.0),
    ]
    if g is not None:
        sets = sets[:2]
    for n, (st, what, pol) in enumerate(sets):
        episodes.append(run_box_episode(
            env, f"{tag}set state {st} ({what})", 500 + n, pol, initial_state=st,
            obs_fn=pd_obs_from_state, max_len=60 if n >= 2 else 10_000))
    return episodes


def make_pendulum():
    env = gym.make("Pendulum-v1")
    assert env.spec.max_episode_steps == PD_MAX_EPISODE_STEPS
    assert env.spec.reward_threshold is None
    episodes = pendulum_episodes(env)
    g = 9.81
    g_episodes = pendulum_episodes(gym.make("Pendulum-v1", g=g), g=g)
    u = gym.make("Pendulum-v1").unwrapped
    rng = np.random.default_rng(97531)
    one = []

    def do_one(state, action):
        u.reset(seed=0)
        state = np.array(state, dtype=np.float64)
        u.state = state.copy()
        obs, reward, terminated, truncated, _ = u.step(np.array([action], dtype=np.float32))
        assert not terminated and not truncated
        one.append({"state": f64list(state), "action": [float(F32(action))],
                    "next_state": f64list(u.state), "observation": obslist(obs),
                    "reward": float(reward), "terminated": bool(terminated)})

    for _ in range(2500):
        do_one([rng.uniform(-4 * np.pi, 4 * np.pi), rng.uniform(-8, 8)], F32(rng.uniform(-3, 3)))
    for a in PD_EDGE_ACTIONS:
        for _ in range(8):
            do_one([rng.uniform(-np.pi, np.pi), rng.uniform(-8, 8)], a)
    for th in (np.pi, -np.pi, float(np.nextafter(np.pi, 0)), float(np.nextafter(-np.pi, 0)),
               float(np.nextafter(np.pi, 4)), 3 * np.pi, -3 * np.pi, 0.0, -0.0):
        for v in (8.0, -8.0, 0.0, 7.9, -7.9):
            do_one([th, v], F32(rng.uniform(-2.5, 2.5)))
    return {
        "gymnasium_version": gym.__version__,
        "numpy_version": np.__version__,
        "env_id": "Pendulum-v1",
        "max_episode_steps": PD_MAX_EPISODE_STEPS,
        "episodes": episodes,
        "one_step": one,
        "g_episodes": {"g": g, "episodes": g_episodes},
    }


def pendulum_checks(data):
    clipped = sum(1 for e in data["episodes"] for x in e["steps"] if abs(x["action"][0]) > 2.0)
    at_speed_limit = sum(1 for e in data["episodes"] for x in e["steps"]
                         if abs(x["state"][1]) == 8.0)
    for e in data["episodes"] + data["g_episodes"]["episodes"]:
        for x in e["steps"]:
            assert not x["terminated"] and -16.2736045 <= x["reward"] <= 0.0
    return {"episode_steps_with_clipped_action": clipped,
            "episode_states_at_speed_limit": at_speed_limit,
            "g_episodes": len(data["g_episodes"]["episodes"])}


# MountainCarContinuous ------------------------------------------------------
MCC_MAX_EPISODE_STEPS = 999
MCC_GOAL_POSITION = 0.45
MCC_EDGE_ACTIONS = [F32(3.0), F32(-3.0), F32(1.5), F32(-1.5), F32(1.0), F32(-1.0), f32_up(1.0),
                    f32_down(-1.0), f32_down(1.0), f32_up(-1.0), F32(0.0), F32(-0.0), F32(0.3),
                    F32(-0.7)]


def mcc_obs_from_state(env):
    return np.array(env.unwrapped.state, dtype=np.float32)


def mcc_pump(scale):
    return lambda i, s: scale if s[1] >= 0 else -scale


def mcc_pump_left(scale):
    return lambda i, s: -scale if s[1] < 0 else 0.0


def mcc_episodes(env, goal_velocity=None):
    tag = "" if goal_velocity is None else f"goal_velocity={goal_velocity}, "
    episodes = []
    if goal_velocity is None:
        episodes.append(run_box_episode(
            env, "reset seed 0, uniformly random float32 actions in [-1, 1] (rng seed 9500), "
                 "3 extra steps after truncation",
            0, box_random(9500, -1.0, 1.0), extra_after_trunc=3))
        episodes.append(run_box_episode(
            env, "reset seed 1, actions cycling through the clipping edges (+-3, +-1.5, +-1, one "
                 "float32 ulp beyond and inside +-1, +-0, 0.3, -0.7), until truncation",
            1, box_cycle(MCC_EDGE_ACTIONS)))
        for n, k in enumerate(range(60, 63)):
            scale = [1.0, 1.5, 0.9][n]
            episodes.append(run_box_episode(
                env, f"reset seed {k}, push left ({-scale}) while moving left, else 0, for 150 "
                     f"steps, then energy pumping with {scale} to the flag",
                k, lambda i, s, sc=scale: (mcc_pump_left(sc) if i < 150 else mcc_pump(sc))(i, s),
                extra_after_done=4))
    pumps = [1.0, 3.0, 0.8, float(f32_up(1.0)), 0.6, 2.0] if goal_velocity is None else [1.0, 0.75]
    for n, scale in enumerate(pumps):
        k = 100 + n if goal_velocity is None else 120 + n
        extra = 3 + (n * 5) % 11
        episodes.append(run_box_episode(
            env, f"{tag}reset seed {k}, energy pumping (+-{scale} by the velocity's sign) until done, "
                 f"then {extra} random actions in [-2, 2] (rng seed {9600 + k})",
            k, mcc_pump(scale), extra_after_done=extra, post_policy=box_random(9600 + k, -2.0, 2.0)))
    sets = [
        ([-1.19, -0.06], "near the left wall moving left", lambda i, s: -1.0),
        ([-1.2, -0.07], "at the left wall, full speed left", box_cycle(MCC_EDGE_ACTIONS)),
        ([0.44, 0.02], "just below the flag moving right", lambda i, s: 0.0),
        ([0.45, 0.0], "exactly at the flag at rest", lambda i, s: 1.0),
        ([0.58, 0.07], "near the right end at full speed", lambda i, s: 3.0),
        ([-0.5, 0.07], "valley floor at full speed right", lambda i, s: 1.0),
    ]
    if goal_velocity is not None:
        sets = sets[2:4]
    for n, (st, what, pol) in enumerate(sets):
        episodes.append(run_box_episode(
            env, f"{tag}set state {st} (float64, as after reset; {what}), at most 80 steps",
            400 + n, pol, initial_state=st, obs_fn=mcc_obs_from_state, extra_after_done=5,
            max_len=80))
    return episodes


def make_mountaincar_continuous():
    env = gym.make("MountainCarContinuous-v0")
    assert env.spec.max_episode_steps == MCC_MAX_EPISODE_STEPS
    assert env.spec.reward_threshold == 90.0
    episodes = mcc_episodes(env)
    gv = 0.05
    gv_episodes = mcc_episodes(gym.make("MountainCarContinuous-v0", goal_velocity=gv),
                               goal_velocity=gv)
    u = gym.make("MountainCarContinuous-v0").unwrapped
    rng = np.random.default_rng(13579)
    one = []

    def do_one(state, action, dtype=np.float32):
        u.reset(seed=0)
        state = np.array(state, dtype=dtype)
        u.state = state.copy()
        obs, reward, terminated, truncated, _ = u.step(np.array([action], dtype=np.float32))
        assert truncated is False
        one.append({"state": f64list(state),
                    "state_dtype": np.dtype(dtype).name, "action": [float(F32(action))],
                    "next_state": f64list(u.state), "observation": obslist(obs),
                    "reward": float(reward), "terminated": bool(terminated)})

    for n in range(1600):
        s = [rng.uniform(-1.2, 0.6), rng.uniform(-0.07, 0.07)]
        do_one(s, F32(rng.uniform(-2, 2)), np.float32 if n % 4 else np.float64)

    def around32(v):
        return [float(F32(v)), float(f32_up(v)), float(f32_down(v))]

    poss = around32(-1.2) + around32(0.6) + around32(0.45) + [-1.2, 0.6, 0.45, -1.19, 0.44, 0.0]
    vels = around32(0.07) + around32(-0.07) + [0.07, -0.07, 0.0, -0.0, 0.001, -0.001]
    for p in poss:
        for v in vels:
            for a in (MCC_EDGE_ACTIONS[n % len(MCC_EDGE_ACTIONS)] for n in range(3)):
                do_one([p, v], F32(rng.choice(MCC_EDGE_ACTIONS)))
                do_one([p, v], F32(rng.choice(MCC_EDGE_ACTIONS)), np.float64)
    # one step away from the flag or the left wall
    for _ in range(300):
        v = float(F32(rng.uniform(-0.07, 0.07)))
        p = float(rng.choice([-1.2, 0.45])) - v
        do_one([p, v], F32(rng.uniform(-1.2, 1.2)), np.float32 if rng.integers(2) else np.float64)
    return {
        "gymnasium_version": gym.__version__,
        "numpy_version": np.__version__,
        "env_id": "MountainCarContinuous-v0",
        "max_episode_steps": MCC_MAX_EPISODE_STEPS,
        "episodes": episodes,
        "one_step": one,
        "goal_velocity_episodes": {"goal_velocity": gv, "episodes": gv_episodes},
    }


def mountaincar_continuous_checks(data):
    eps = data["episodes"]
    walls = 0
    for e in eps:
        prev = e["initial_state"]
        for x in e["steps"]:
            walls += int(x["state"][1] == 0.0 and prev[1] < 0 and abs(x["state"][0] + 1.2) < 1e-6)
            prev = x["state"]
    flagged = [e for e in eps if any(x["terminated"] for x in e["steps"])]
    clipped = sum(1 for e in eps for x in e["steps"] if abs(x["action"][0]) > 1.0)
    return {"episodes_reaching_the_flag": len(flagged), "left_wall_hits": walls,
            "episode_steps_with_clipped_action": clipped,
            "one_step_terminated_float32": sum(1 for o in data["one_step"]
                                               if o["terminated"] and o["state_dtype"] == "float32")}


# ----------------------------------------------------------------------------
# auxiliary: numpy float32 trig (used by Acrobot's reset observation)
# ----------------------------------------------------------------------------
def make_f32_trig(acro):
    rng = np.random.default_rng(777)
    xs = [np.float32(v) for v in rng.uniform(-0.1, 0.1, 1500).astype(np.float32)]
    for ep in acro["episodes"]:
        if ep["description"].startswith("reset seed"):  # float32 reset states
            xs += [np.float32(v) for v in ep["initial_state"][:2]]
    xs += [np.float32(v) for v in (0.0, -0.0, 0.1, -0.1, 1e-8, -1e-8)]
    return {
        "numpy_version": np.__version__,
        "description": "numpy float32 scalar cos/sin (np.cos(np.float32(x))) as used by "
                       "Acrobot's _get_ob right after reset, when env.state is float32",
        "samples": [{"x": float(x), "cos": float(np.cos(x)), "sin": float(np.sin(x))} for x in xs],
    }


# ----------------------------------------------------------------------------
# verification / summary
# ----------------------------------------------------------------------------
def summarize(data):
    cap = data["max_episode_steps"]
    eps = data["episodes"]
    s = {
        "episodes": len(eps),
        "steps": sum(len(e["steps"]) for e in eps),
        f"truncated_at_{cap}": 0,
        "terminated_episodes": 0,
        "post_termination_steps": 0,
        "post_truncation_steps": 0,
        "reentered_after_termination": 0,
        "one_step": len(data["one_step"]),
        "one_step_terminated": sum(1 for o in data["one_step"] if o["terminated"]),
    }
    for e in eps:
        st = e["steps"]
        first_term = next((i for i, x in enumerate(st) if x["terminated"]), None)
        first_trunc = next((i for i, x in enumerate(st) if x["truncated"]), None)
        if first_trunc is not None:
            assert first_trunc == cap - 1, first_trunc
            assert all(x["truncated"] for x in st[first_trunc:])
            if first_term is None or first_term >= first_trunc:
                s[f"truncated_at_{cap}"] += 1
                s["post_truncation_steps"] += len(st) - 1 - first_trunc
        else:
            assert len(st) < cap
        if first_term is not None:
            s["terminated_episodes"] += 1
            s["post_termination_steps"] += len(st) - 1 - first_term
            tail = [x["terminated"] for x in st[first_term:]]
            if False in tail and True in tail[tail.index(False):]:
                # terminated -> not terminated -> terminated again
                s["reentered_after_termination"] += 1
    return s


def cartpole_checks(data):
    # reward: 1.0 while not terminated and on the first terminating step,
    # 0.0 on terminated steps after an earlier termination
    for e in data["episodes"]:
        seen = False
        for x in e["steps"]:
            if not x["terminated"]:
                assert x["reward"] == 1.0
            elif not seen:
                assert x["reward"] == 1.0
                seen = True
            else:
                assert x["reward"] == 0.0
    for o in data["one_step"]:
        assert o["reward"] == 1.0
    # strict threshold checks
    n_exact = 0
    for o in data["one_step"]:
        x, _, th, _ = o["next_state"]
        exp = x < -CP_X or x > CP_X or th < -CP_THETA or th > CP_THETA
        assert exp == o["terminated"]
        if abs(x) == CP_X or abs(th) == CP_THETA:
            n_exact += 1
    return {"one_step_next_state_exactly_at_threshold": n_exact}


def acrobot_checks(data):
    ev = {"wrap": 0, "multi_wrap": 0, "clip1": 0, "clip2": 0}
    for e in data["episodes"]:
        for k, v in count_acrobot_events(e).items():
            ev[k] += v
        for x in e["steps"]:
            assert x["reward"] == (0.0 if x["terminated"] else -1.0)
    rec_clip = sum(1 for e in data["episodes"] for x in e["steps"]
                   if abs(x["state"][2]) == MAX_VEL_1 or abs(x["state"][3]) == MAX_VEL_2)
    os_ev = {"wrap": 0, "clip1": 0, "clip2": 0}
    for o in data["one_step"]:
        raw = acrobot_raw_step(np.array(o["state"]), o["action"])
        assert np.array_equal(
            np.array([acrobot_mod.wrap(raw[0], -PI, PI), acrobot_mod.wrap(raw[1], -PI, PI),
                      acrobot_mod.bound(raw[2], -MAX_VEL_1, MAX_VEL_1),
                      acrobot_mod.bound(raw[3], -MAX_VEL_2, MAX_VEL_2)]),
            np.array(o["next_state"]))
        os_ev["wrap"] += sum(1 for j in (0, 1) if raw[j] > PI or raw[j] < -PI)
        os_ev["clip1"] += int(abs(raw[2]) > MAX_VEL_1)
        os_ev["clip2"] += int(abs(raw[3]) > MAX_VEL_2)
        assert o["reward"] == (0.0 if o["terminated"] else -1.0)
    return {"episode_wrap_events": ev["wrap"], "episode_multi_wrap_events": ev["multi_wrap"],
            "episode_clip_dtheta1_events": ev["clip1"], "episode_clip_dtheta2_events": ev["clip2"],
            "episode_states_at_clip_limit": rec_clip,
            "one_step_wrap_events": os_ev["wrap"], "one_step_clip_dtheta1_events": os_ev["clip1"],
            "one_step_clip_dtheta2_events": os_ev["clip2"]}


def write_json(name, data):
    os.makedirs(FIXTURE_DIR, exist_ok=True)
    path = os.path.join(FIXTURE_DIR, name)
    text = json.dumps(data, allow_nan=False, separators=(",", ":"))
    # one episode step / one_step entry per line keeps diffs readable
    text = text.replace('},{"action"', '},\n{"action"').replace('},{"state"', '},\n{"state"')
    with open(path, "w") as f:
        f.write(text)
        f.write("\n")
    # round-trip check
    with open(path) as f:
        assert json.load(f) == data
    return path


ENVS = ("cartpole", "acrobot", "mountaincar", "pendulum", "mountaincar-continuous")


def main():
    if gym.__version__ != "1.4.0":
        print(f"warning: expected gymnasium 1.4.0, got {gym.__version__}", file=sys.stderr)
    wanted = sys.argv[1:] or list(ENVS)
    unknown = [w for w in wanted if w not in ENVS]
    if unknown:
        sys.exit(f"make_fixtures.py: unknown env {unknown[0]!r} (valid: {', '.join(ENVS)})")
    outputs = []
    if "cartpole" in wanted:
        cp = make_cartpole()
        cp_sum = summarize(cp)
        cp_sum.update(cartpole_checks(cp))
        assert cp_sum["truncated_at_500"] >= 5, cp_sum
        assert cp_sum["reentered_after_termination"] >= 1, cp_sum
        outputs.append(("cartpole.json", cp, cp_sum))
    if "acrobot" in wanted:
        ac = make_acrobot()
        ac_sum = summarize(ac)
        ac_sum.update(acrobot_checks(ac))
        assert ac_sum["episode_states_at_clip_limit"] > 0, ac_sum
        outputs.append(("acrobot.json", ac, ac_sum))
    if "mountaincar" in wanted:
        mc = make_mountaincar()
        mc_sum = summarize(mc)
        mc_sum.update(mountaincar_checks(mc))
        assert mc_sum["truncated_at_200"] >= 5, mc_sum
        assert mc_sum["episodes_terminated"] >= 5 and mc_sum["post_termination_steps"] > 0, mc_sum
        assert mc_sum["episodes_hitting_the_left_wall"] >= 3, mc_sum
        assert mc_sum["episode_velocity_clips"] > 0 and mc_sum["episode_right_clips"] > 0, mc_sum
        outputs.append(("mountaincar.json", mc, mc_sum))
    if "pendulum" in wanted:
        pd = make_pendulum()
        pd_sum = summarize(pd)
        pd_sum.update(pendulum_checks(pd))
        assert pd_sum["truncated_at_200"] >= 5 and pd_sum["episode_states_at_speed_limit"] > 0, pd_sum
        assert pd_sum["episode_steps_with_clipped_action"] > 100, pd_sum
        outputs.append(("pendulum.json", pd, pd_sum))
    if "mountaincar-continuous" in wanted:
        mcc = make_mountaincar_continuous()
        mcc_sum = summarize(mcc)
        mcc_sum.update(mountaincar_continuous_checks(mcc))
        assert mcc_sum["episodes_reaching_the_flag"] >= 5 and mcc_sum["left_wall_hits"] >= 2, mcc_sum
        assert mcc_sum["truncated_at_999"] >= 1, mcc_sum
        outputs.append(("mountaincar_continuous.json", mcc, mcc_sum))
    for name, data, summ in outputs:
        path = write_json(name, data)
        print(f"{path}: {os.path.getsize(path)} bytes")
        for k, v in summ.items():
            print(f"  {k}: {v}")
    if "acrobot" in wanted:
        path = write_json("numpy_f32_trig.json", make_f32_trig(ac))
        print(f"{path}: {os.path.getsize(path)} bytes")
    print(f"gymnasium {gym.__version__}, numpy {np.__version__}")


if __name__ == "__main__":
    main()
