"""Gymnasium's own vectorised stepping with random actions: the yardstick of pgrl's rollouts
through the bridge (issue 37).

What it measures
    Env steps per second of N copies of one Gymnasium env stepped together with uniformly
    random actions (`action_space.sample()`, autoreset), no policy: `AsyncVectorEnv` (one
    process per env, Gymnasium's parallel form) and `SyncVectorEnv` (all in this process). A
    warm-up of 100 steps is not timed.

    pgrl's counterpart is a rollout through the bridge with the policy's forwards included:
    `pgrl bench --config C --set env.workers=W` gives train steps/s and the update's share s
    of training time, so the rollout alone runs at train / (1 - s) env steps/s.

How to run
    python3 -m venv venv && venv/bin/pip install "gymnasium[box2d,mujoco]"
    venv/bin/python scripts/bench_async_vector.py --id LunarLander-v3 --envs 16 --steps 100000
"""

import argparse
import json
import os
import time

import gymnasium


def rate(kind: str, env_id: str, envs: int, steps: int) -> float:
    make = [lambda: gymnasium.make(env_id)] * envs
    vec = (gymnasium.vector.AsyncVectorEnv if kind == "async" else gymnasium.vector.SyncVectorEnv)(make)
    vec.reset(seed=0)
    vec.action_space.seed(0)
    for _ in range(100):
        vec.step(vec.action_space.sample())
    start = time.perf_counter()
    for _ in range(steps // envs):
        vec.step(vec.action_space.sample())
    seconds = time.perf_counter() - start
    vec.close()
    return (steps // envs) * envs / seconds


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--id", default="LunarLander-v3")
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--steps", type=int, default=100_000)
    args = ap.parse_args()
    out = {"id": args.id, "envs": args.envs, "cores": os.cpu_count()}
    for kind in ("async", "sync"):
        out[f"{kind}_steps_per_s"] = rate(kind, args.id, args.envs, args.steps)
    out["gymnasium"] = gymnasium.__version__
    out["load"] = os.getloadavg()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
