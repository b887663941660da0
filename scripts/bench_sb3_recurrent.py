"""sb3-contrib RecurrentPPO training-throughput benchmark: CartPole-v1 without its velocities, LSTM 64.

What it measures
    Env steps per second of ``model.learn(total_timesteps=N)`` -- rollout collection *and* the
    updates -- for sb3-contrib's ``RecurrentPPO`` (``MlpLstmPolicy``) on CartPole-v1 seen
    through [x, theta] (the velocities removed, as rl-baselines3-zoo's CartPoleNoVel-v1), 8
    ``DummyVecEnv`` envs in this one process, ``torch.set_num_threads(1)``, on the CPU.  It is
    the counterpart of ``pgrl bench``'s "train st/s" on
    scripts/bench-configs/cartpole-novel-ppo-lstm.json, which has the same sizes and settings:

    - an LSTM of 64 for the actor and another for the critic (``enable_critic_lstm=True``,
      ``shared_lstm=False``), then [64] ReLU layers each (``net_arch=dict(pi=[64], vf=[64])``);
    - n_steps 32 per env, batch_size 256 (the whole rollout: one minibatch), n_epochs 20,
      gamma 0.98, gae_lambda 0.8, clip_range 0.2, learning rate 1e-3 (Adam), ent_coef 0,
      observations normalised (``VecNormalize(norm_reward=False)``) -- the zoo's CartPoleNoVel
      settings with constant rates.

    sb3-contrib steps one optimiser over both networks (their losses summed); pgrl steps an
    optimiser per network.  A short untimed warm-up ``learn`` runs first.  The rate uses the
    steps actually taken (``model.num_timesteps``: whole rollouts).

How to run
    python3 -m venv venv && venv/bin/pip install sb3-contrib gymnasium
    venv/bin/python scripts/bench_sb3_recurrent.py --steps 20000
    and, in turn on the same machine, the pgrl side:
    pgrl bench --device flex --steps 20000 --config scripts/bench-configs/cartpole-novel-ppo-lstm.json
"""

import argparse
import json
import os
import platform
import time

import gymnasium
import numpy as np
import sb3_contrib
import torch
from gymnasium.wrappers import TransformObservation
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

N_ENVS = 8
KEEP = [0, 2]  # x and theta


def cartpole_no_velocity() -> gymnasium.Env:
    env = gymnasium.make("CartPole-v1")
    low, high = env.observation_space.low[KEEP], env.observation_space.high[KEEP]
    space = gymnasium.spaces.Box(low, high, dtype=np.float32)
    return TransformObservation(env, lambda o: o[KEEP].astype(np.float32), space)


def make_model(seed: int) -> RecurrentPPO:
    env = make_vec_env(cartpole_no_velocity, n_envs=N_ENVS, vec_env_cls=DummyVecEnv, seed=seed)
    env = VecNormalize(env, norm_obs=True, norm_reward=False)
    return RecurrentPPO(
        "MlpLstmPolicy",
        env,
        n_steps=32,
        batch_size=256,
        n_epochs=20,
        gamma=0.98,
        gae_lambda=0.8,
        clip_range=0.2,
        learning_rate=1e-3,
        ent_coef=0.0,
        policy_kwargs=dict(
            ortho_init=False,
            activation_fn=torch.nn.ReLU,
            lstm_hidden_size=64,
            enable_critic_lstm=True,
            shared_lstm=False,
            net_arch=dict(pi=[64], vf=[64]),
        ),
        device="cpu",
        seed=seed,
        verbose=0,
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=20_000, help="timed env steps")
    p.add_argument("--warmup", type=int, default=512, help="untimed warm-up env steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON line")
    args = p.parse_args()
    torch.set_num_threads(1)
    model = make_model(args.seed)
    if args.warmup > 0:
        model.learn(total_timesteps=args.warmup)
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.steps, reset_num_timesteps=True)
    dt = time.perf_counter() - t0
    r = {
        "algo": "recurrent-ppo",
        "steps": model.num_timesteps,
        "seconds": dt,
        "steps_per_s": model.num_timesteps / dt,
        "torch_threads": torch.get_num_threads(),
        "sb3_contrib": sb3_contrib.__version__,
        "torch": torch.__version__,
        "python": platform.python_version(),
        "load": os.getloadavg(),
    }
    if args.json:
        print(json.dumps(r), flush=True)
    else:
        print(f"RecurrentPPO {r['steps']} steps in {dt:.2f} s = {r['steps_per_s']:.0f} env steps/s "
              f"(sb3-contrib {r['sb3_contrib']}, torch {r['torch']}, 1 thread, load {r['load']})")


if __name__ == "__main__":
    main()
