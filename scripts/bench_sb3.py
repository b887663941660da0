"""Stable-Baselines3 training-throughput benchmark on CartPole-v1 (16 envs, one thread).

What it measures
    Env steps per second of ``model.learn(total_timesteps=N)`` -- rollout
    collection *and* the gradient updates, i.e. end-to-end training speed --
    for SB3's A2C and/or PPO on ``CartPole-v1`` with 16 ``DummyVecEnv``
    environments (all in this one process), ``torch.set_num_threads(1)``,
    on the CPU.  It is the counterpart of pgrl's ``bench`` "train st/s"
    column for scripts/bench-configs/cartpole-{a2c,ppo}-16envs.json.

    Networks: MlpPolicy, separate actor and critic MLPs of [64, 64] with tanh
    (``net_arch=dict(pi=[64, 64], vf=[64, 64])``).  SB3 still uses ONE
    optimiser over both (shared loss with vf_coef), unlike pgrl's separate
    actor/critic optimisers.

    A2C: n_steps=5, every other setting SB3's default (lr 7e-4, RMSprop with
         alpha=0.99, eps=1e-5 -- SB3's default optimiser for A2C, not Adam --,
         gamma 0.99, gae_lambda 1.0, ent_coef 0, vf_coef 0.5, max_grad_norm 0.5).
    PPO: n_steps=128, batch_size=512 (= 16*128 / 4 minibatches), n_epochs=4,
         lr 3e-4 (Adam), gamma 0.99, gae_lambda 0.95, clip_range 0.2, other
         settings default.

    A short warm-up ``learn`` (default 2,000 steps, on the same model) runs
    first and is not timed, so imports, first-call allocations and torch's
    lazy initialisation are excluded.  The timed ``learn`` uses
    ``reset_num_timesteps=True``.  Note that SB3 rounds up to whole rollouts
    (n_envs * n_steps), so the number of steps actually taken
    (``model.num_timesteps``) is used for the rate.

How to run
    python3 -m venv venv && venv/bin/pip install stable-baselines3 gymnasium
    venv/bin/python scripts/bench_sb3.py --algo ppo --steps 50000
    venv/bin/python scripts/bench_sb3.py --algo a2c --steps 100000
    venv/bin/python scripts/bench_sb3.py            # both, default steps
    and, in turn on the same machine, the pgrl side:
    pgrl bench --device flex --steps 100000 \
        --config scripts/bench-configs/cartpole-ppo-16envs.json \
        --config scripts/bench-configs/cartpole-a2c-16envs.json
    add --json to print one JSON line per algorithm instead of text;
    add --a2c-optimizer adam to time A2C with Adam (lr 3e-4) instead of RMSprop.
"""

import argparse
import json
import os
import platform
import time

import gymnasium
import stable_baselines3
import torch
from stable_baselines3 import A2C, PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

N_ENVS = 16
DEFAULT_STEPS = {"a2c": 100_000, "ppo": 50_000}
def policy_kwargs() -> dict:
    # A fresh dict per model: SB3's A2C writes optimizer_class=RMSprop into the
    # policy_kwargs dict it is given, which would leak into a later PPO model.
    return dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=torch.nn.Tanh)


def make_model(algo: str, seed: int, a2c_optimizer: str = "rmsprop"):
    env = make_vec_env("CartPole-v1", n_envs=N_ENVS, vec_env_cls=DummyVecEnv, seed=seed)
    common = dict(policy_kwargs=policy_kwargs(), device="cpu", seed=seed, verbose=0)
    if algo == "a2c":
        if a2c_optimizer == "adam":
            # Side check only: Adam, lr 3e-4, like pgrl's A2C config.
            return A2C("MlpPolicy", env, n_steps=5, use_rms_prop=False, learning_rate=3e-4, **common)
        # Default optimiser: RMSprop (use_rms_prop=True), lr 7e-4.
        return A2C("MlpPolicy", env, n_steps=5, **common)
    if algo == "ppo":
        return PPO(
            "MlpPolicy",
            env,
            n_steps=128,
            batch_size=N_ENVS * 128 // 4,
            n_epochs=4,
            learning_rate=3e-4,
            gamma=0.99,
            gae_lambda=0.95,
            clip_range=0.2,
            **common,
        )
    raise ValueError(algo)


def bench(algo: str, steps: int, warmup: int, seed: int, a2c_optimizer: str = "rmsprop") -> dict:
    model = make_model(algo, seed, a2c_optimizer)
    if warmup > 0:
        model.learn(total_timesteps=warmup)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps, reset_num_timesteps=True)
    dt = time.perf_counter() - t0
    done = model.num_timesteps
    return {
        "algo": algo,
        "requested_steps": steps,
        "steps": done,
        "seconds": dt,
        "steps_per_s": done / dt,
        "optimizer": type(model.policy.optimizer).__name__,
        "torch_threads": torch.get_num_threads(),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--algo", choices=["a2c", "ppo", "both"], default="both")
    p.add_argument("--steps", type=int, default=None,
                   help="timed env steps (default: 100000 for A2C, 50000 for PPO)")
    p.add_argument("--warmup", type=int, default=2000, help="untimed warm-up env steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--a2c-optimizer", choices=["rmsprop", "adam"], default="rmsprop",
                   help="A2C optimiser: SB3's default RMSprop (lr 7e-4), or Adam lr 3e-4 as a side check")
    p.add_argument("--json", action="store_true", help="print one JSON line per algorithm")
    args = p.parse_args()

    torch.set_num_threads(1)
    algos = ["a2c", "ppo"] if args.algo == "both" else [args.algo]
    if not args.json:
        print(f"sb3 {stable_baselines3.__version__}, torch {torch.__version__}, "
              f"gymnasium {gymnasium.__version__}, python {platform.python_version()}, "
              f"threads {torch.get_num_threads()}, load {os.getloadavg()}")
    for algo in algos:
        steps = args.steps if args.steps is not None else DEFAULT_STEPS[algo]
        r = bench(algo, steps, args.warmup, args.seed, args.a2c_optimizer)
        if args.json:
            print(json.dumps(r), flush=True)
        else:
            print(f"{algo.upper():4s} {r['steps']:>8d} steps in {r['seconds']:7.2f} s = "
                  f"{r['steps_per_s']:8.0f} env steps/s  (optimizer {r['optimizer']})", flush=True)


if __name__ == "__main__":
    main()
